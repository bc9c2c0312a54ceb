/* SPDX-License-Identifier: MIT */
/* Image files: PNM by hand, PNG through libpng, JPEG through libjpeg-turbo; atomic writes. */
#include "imageio.h"

#include "rigcal/rigfile.h"

#include <errno.h>
#include <fcntl.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include <jpeglib.h>
#include <jerror.h>
#include <png.h>

#define ERR_CAP 256

static void set_msg(char *msg, size_t msg_size, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

static void set_msg(char *msg, size_t msg_size, const char *fmt, ...)
{
    if (!msg || msg_size == 0)
        return;
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, msg_size, fmt, ap);
    va_end(ap);
}

static int host_is_little_endian(void)
{
    const uint16_t one = 1;
    uint8_t first;
    memcpy(&first, &one, 1);
    return first == 1;
}

/* ITU-R BT.601 luma on the stored values, exact: round(0.299 R + 0.587 G + 0.114 B), halves up.
 * The weights sum to 1, so grey stays grey. 65535 * 1000 + 500 fits in 32 bits. */
static uint32_t luma(uint32_t r, uint32_t g, uint32_t b)
{
    return (299u * r + 587u * g + 114u * b + 500u) / 1000u;
}

/* Bits needed to hold `maxval` (1..65535). */
static int32_t bits_for(uint32_t maxval)
{
    int32_t bits = 0;
    while (maxval) {
        bits++;
        maxval >>= 1;
    }
    return bits;
}

/* The size limits shared by all decoders, checked from the header before allocating. */
static rigcal_status_t check_size(uint64_t width, uint64_t height, uint64_t max_pixels, char *msg,
                                  size_t msg_size)
{
    if (width == 0 || height == 0) {
        set_msg(msg, msg_size, "image %llux%llu has no pixels", (unsigned long long)width,
                (unsigned long long)height);
        return RIGCAL_STATUS_FORMAT;
    }
    if (width > RIGCAL_IMAGEIO_MAX_SIDE || height > RIGCAL_IMAGEIO_MAX_SIDE) {
        set_msg(msg, msg_size, "image %llux%llu has a side longer than 2^24 pixels",
                (unsigned long long)width, (unsigned long long)height);
        return RIGCAL_STATUS_RANGE;
    }
    if (width * height > max_pixels) {
        if (max_pixels == RIGCAL_IMAGE_MAX_PIXELS)
            set_msg(msg, msg_size, "image %llux%llu exceeds 2^28 pixels", (unsigned long long)width,
                    (unsigned long long)height);
        else
            set_msg(msg, msg_size, "image %llux%llu exceeds the limit of %llu pixels",
                    (unsigned long long)width, (unsigned long long)height,
                    (unsigned long long)max_pixels);
        return RIGCAL_STATUS_RANGE;
    }
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t alloc_image(rigcal_image_t *out, uint64_t width, uint64_t height,
                                   rigcal_image_format_t format, char *msg, size_t msg_size)
{
    rigcal_status_t st = rigcal_image_alloc(out, (int32_t)width, (int32_t)height, format);
    if (st == RIGCAL_STATUS_NOMEM)
        set_msg(msg, msg_size, "out of memory for a %llux%llu image", (unsigned long long)width,
                (unsigned long long)height);
    else if (st != RIGCAL_STATUS_OK)
        set_msg(msg, msg_size, "cannot allocate a %llux%llu image: %s", (unsigned long long)width,
                (unsigned long long)height, rigcal_strerror(st));
    return st;
}

/* ---- format detection ------------------------------------------------------------------- */

rigcal_imageio_format_t rigcal_imageio_detect(const void *data, size_t size)
{
    static const uint8_t png_sig[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
    const uint8_t *p = data;
    if (!p)
        return RIGCAL_IMAGEIO_UNKNOWN;
    if (size >= 2 && p[0] == 'P' && (p[1] == '2' || p[1] == '3' || p[1] == '5' || p[1] == '6'))
        return RIGCAL_IMAGEIO_PNM;
    if (size >= 8 && memcmp(p, png_sig, 8) == 0)
        return RIGCAL_IMAGEIO_PNG;
    if (size >= 3 && p[0] == 0xff && p[1] == 0xd8 && p[2] == 0xff)
        return RIGCAL_IMAGEIO_JPEG;
    return RIGCAL_IMAGEIO_UNKNOWN;
}

const char *rigcal_imageio_format_name(rigcal_imageio_format_t format)
{
    switch (format) {
    case RIGCAL_IMAGEIO_PNM:
        return "PNM";
    case RIGCAL_IMAGEIO_PNG:
        return "PNG";
    case RIGCAL_IMAGEIO_JPEG:
        return "JPEG";
    case RIGCAL_IMAGEIO_UNKNOWN:
        break;
    }
    return "unknown";
}

/* Common argument checks of the decoders; zeroes `out` so failures never leave stale data. */
static rigcal_status_t decode_args(rigcal_image_t *out, const void *data, size_t size,
                                   const rigcal_imageio_params_t *params, uint64_t *max_pixels,
                                   char *msg, size_t msg_size)
{
    set_msg(msg, msg_size, "%s", "");
    if (out)
        memset(out, 0, sizeof *out);
    if (!out || (!data && size)) {
        set_msg(msg, msg_size, "%s", !out ? "no output image given" : "no input data given");
        return RIGCAL_STATUS_INVAL;
    }
    rigcal_imageio_params_t defaults;
    rigcal_imageio_params_init(&defaults);
    if (!params)
        params = &defaults;
    if (params->max_pixels < 1 || params->max_pixels > RIGCAL_IMAGE_MAX_PIXELS) {
        set_msg(msg, msg_size, "params->max_pixels %llu out of range (1..2^28)",
                (unsigned long long)params->max_pixels);
        return RIGCAL_STATUS_INVAL;
    }
    *max_pixels = params->max_pixels;
    return RIGCAL_STATUS_OK;
}

void rigcal_imageio_params_init(rigcal_imageio_params_t *params)
{
    if (params)
        params->max_pixels = RIGCAL_IMAGE_MAX_PIXELS;
}

rigcal_status_t rigcal_imageio_decode(rigcal_image_t *out, const void *data, size_t size,
                                      const rigcal_imageio_params_t *params, char *msg,
                                      size_t msg_size)
{
    uint64_t max_pixels;
    rigcal_status_t st = decode_args(out, data, size, params, &max_pixels, msg, msg_size);
    if (st != RIGCAL_STATUS_OK)
        return st;
    switch (rigcal_imageio_detect(data, size)) {
    case RIGCAL_IMAGEIO_PNM:
        return rigcal_imageio_decode_pnm(out, data, size, params, msg, msg_size);
    case RIGCAL_IMAGEIO_PNG:
        return rigcal_imageio_decode_png(out, data, size, params, msg, msg_size);
    case RIGCAL_IMAGEIO_JPEG:
        return rigcal_imageio_decode_jpeg(out, data, size, params, msg, msg_size);
    case RIGCAL_IMAGEIO_UNKNOWN:
        break;
    }
    set_msg(msg, msg_size, "unknown image format (%zu bytes; expected PGM/PPM, PNG or JPEG)", size);
    return RIGCAL_STATUS_FORMAT;
}

/* ---- PNM -------------------------------------------------------------------------------- */

typedef struct {
    const uint8_t *p;
    size_t size;
    size_t pos;
} cursor_t;

static int is_space(uint8_t c)
{
    return c == ' ' || c == '\t' || c == '\n' || c == '\v' || c == '\f' || c == '\r';
}

static void skip_space_and_comments(cursor_t *c)
{
    while (c->pos < c->size) {
        uint8_t ch = c->p[c->pos];
        if (is_space(ch)) {
            c->pos++;
        } else if (ch == '#') {
            while (c->pos < c->size && c->p[c->pos] != '\n' && c->p[c->pos] != '\r')
                c->pos++;
        } else {
            break;
        }
    }
}

/* An unsigned decimal after optional whitespace and comments. Saturates at 2^40 (any value that
 * large is out of range everywhere). Returns 0 when no digit is there. */
static int read_uint(cursor_t *c, uint64_t *value)
{
    skip_space_and_comments(c);
    size_t start = c->pos;
    uint64_t v = 0;
    while (c->pos < c->size && c->p[c->pos] >= '0' && c->p[c->pos] <= '9') {
        if (v < ((uint64_t)1 << 40))
            v = v * 10 + (uint64_t)(c->p[c->pos] - '0');
        c->pos++;
    }
    if (v > ((uint64_t)1 << 40))
        v = (uint64_t)1 << 40;
    *value = v;
    return c->pos > start;
}

/* Why read_uint found no number at the cursor, as a message. */
static void pnm_expected(const cursor_t *c, const char *name, const char *what, char *msg,
                         size_t msg_size)
{
    if (c->pos >= c->size)
        set_msg(msg, msg_size, "truncated %s header: expected %s", name, what);
    else
        set_msg(msg, msg_size, "malformed %s header: expected %s at byte %zu, found 0x%02x", name,
                what, c->pos, c->p[c->pos]);
}

typedef struct {
    const char *name; /* "PGM" or "PPM" */
    int plain;        /* P2/P3 */
    unsigned channels;
    uint64_t width, height;
    uint32_t maxval;
    unsigned bytes_per_sample; /* binary only */
} pnm_header_t;

static rigcal_status_t pnm_header(pnm_header_t *h, cursor_t *c, uint64_t max_pixels, char *msg,
                                  size_t msg_size)
{
    const uint8_t *p = c->p;
    if (c->size < 2 || p[0] != 'P' || (p[1] != '2' && p[1] != '3' && p[1] != '5' && p[1] != '6')) {
        set_msg(msg, msg_size, "not a PGM/PPM file: no P2, P3, P5 or P6 magic");
        return RIGCAL_STATUS_FORMAT;
    }
    h->plain = p[1] == '2' || p[1] == '3';
    h->channels = (p[1] == '3' || p[1] == '6') ? 3u : 1u;
    h->name = h->channels == 3 ? "PPM" : "PGM";
    c->pos = 2;
    if (c->pos < c->size && !is_space(p[c->pos]) && p[c->pos] != '#') {
        set_msg(msg, msg_size, "malformed %s header: no whitespace after the magic", h->name);
        return RIGCAL_STATUS_FORMAT;
    }
    uint64_t maxval;
    if (!read_uint(c, &h->width)) {
        pnm_expected(c, h->name, "the width", msg, msg_size);
        return RIGCAL_STATUS_FORMAT;
    }
    if (!read_uint(c, &h->height)) {
        pnm_expected(c, h->name, "the height", msg, msg_size);
        return RIGCAL_STATUS_FORMAT;
    }
    rigcal_status_t st = check_size(h->width, h->height, max_pixels, msg, msg_size);
    if (st != RIGCAL_STATUS_OK)
        return st;
    if (!read_uint(c, &maxval)) {
        pnm_expected(c, h->name, "the maxval", msg, msg_size);
        return RIGCAL_STATUS_FORMAT;
    }
    if (maxval < 1 || maxval > 65535) {
        set_msg(msg, msg_size, "%s maxval %llu out of range (1..65535)", h->name,
                (unsigned long long)maxval);
        return RIGCAL_STATUS_FORMAT;
    }
    h->maxval = (uint32_t)maxval;
    h->bytes_per_sample = maxval > 255 ? 2u : 1u;
    if (h->plain)
        return RIGCAL_STATUS_OK;
    /* Binary: exactly one whitespace character ends the header (a comment may come before it). */
    if (c->pos < c->size && p[c->pos] == '#') {
        while (c->pos < c->size && p[c->pos] != '\n' && p[c->pos] != '\r')
            c->pos++;
    }
    if (c->pos < c->size && !is_space(p[c->pos])) {
        set_msg(msg, msg_size, "malformed %s header: no whitespace after the maxval", h->name);
        return RIGCAL_STATUS_FORMAT;
    }
    if (c->pos < c->size)
        c->pos++;
    return RIGCAL_STATUS_OK;
}

/* After the raster: whitespace only (and comments in plain files). */
static rigcal_status_t pnm_trailer(const pnm_header_t *h, cursor_t *c, char *msg, size_t msg_size)
{
    if (h->plain) {
        skip_space_and_comments(c);
    } else {
        while (c->pos < c->size && is_space(c->p[c->pos]))
            c->pos++;
    }
    if (c->pos == c->size)
        return RIGCAL_STATUS_OK;
    size_t rest = c->size - c->pos;
    if (rest >= 2 && c->p[c->pos] == 'P' && c->p[c->pos + 1] >= '1' && c->p[c->pos + 1] <= '7')
        set_msg(msg, msg_size,
                "trailing data after %s raster: a second image at byte %zu (multi-image "
                "streams are not supported)",
                h->name, c->pos);
    else
        set_msg(msg, msg_size, "trailing data after %s raster: %zu bytes at byte %zu", h->name,
                rest, c->pos);
    return RIGCAL_STATUS_FORMAT;
}

static void pnm_store(rigcal_image_t *img, const pnm_header_t *h, uint64_t x, uint8_t *row,
                      const uint32_t *s)
{
    uint32_t v = h->channels == 3 ? luma(s[0], s[1], s[2]) : s[0];
    if (img->format == RIGCAL_IMAGE_GREY16) {
        uint16_t w = (uint16_t)v;
        memcpy(row + 2 * x, &w, 2);
    } else {
        if (h->maxval != 255)
            v = (v * 255u + h->maxval / 2u) / h->maxval;
        row[x] = (uint8_t)v;
    }
}

static rigcal_status_t pnm_raster(rigcal_image_t *img, const pnm_header_t *h, cursor_t *c,
                                  char *msg, size_t msg_size)
{
    const uint64_t samples = h->width * h->height * h->channels;
    uint64_t index = 0;
    for (uint64_t y = 0; y < h->height; y++) {
        uint8_t *row = rigcal_image_row(img, (int32_t)y);
        for (uint64_t x = 0; x < h->width; x++) {
            uint32_t s[3];
            for (unsigned k = 0; k < h->channels; k++, index++) {
                uint64_t v;
                if (h->plain) {
                    if (!read_uint(c, &v)) {
                        if (c->pos >= c->size)
                            set_msg(msg, msg_size, "truncated %s: expected %llu samples, got %llu",
                                    h->name, (unsigned long long)samples,
                                    (unsigned long long)index);
                        else
                            set_msg(msg, msg_size,
                                    "malformed %s sample %llu: unexpected byte 0x%02x at byte %zu",
                                    h->name, (unsigned long long)index, c->p[c->pos], c->pos);
                        return RIGCAL_STATUS_FORMAT;
                    }
                } else if (h->bytes_per_sample == 2) {
                    v = (uint64_t)c->p[c->pos] << 8 | c->p[c->pos + 1];
                    c->pos += 2;
                } else {
                    v = c->p[c->pos++];
                }
                if (v > h->maxval) {
                    set_msg(msg, msg_size, "%s sample %llu is %llu, above maxval %u", h->name,
                            (unsigned long long)index, (unsigned long long)v, h->maxval);
                    return RIGCAL_STATUS_FORMAT;
                }
                s[k] = (uint32_t)v;
            }
            pnm_store(img, h, x, row, s);
        }
    }
    return RIGCAL_STATUS_OK;
}

rigcal_status_t rigcal_imageio_decode_pnm(rigcal_image_t *out, const void *data, size_t size,
                                          const rigcal_imageio_params_t *params, char *msg,
                                          size_t msg_size)
{
    uint64_t max_pixels;
    rigcal_status_t st = decode_args(out, data, size, params, &max_pixels, msg, msg_size);
    if (st != RIGCAL_STATUS_OK)
        return st;
    cursor_t c = {data, size, 0};
    pnm_header_t h;
    st = pnm_header(&h, &c, max_pixels, msg, msg_size);
    if (st != RIGCAL_STATUS_OK)
        return st;
    const uint64_t samples = h.width * h.height * h.channels;
    const size_t have = size - c.pos;
    if (h.plain) {
        /* Each sample needs a digit and a separator before it: a cheap bound that keeps a tiny
         * file from allocating a huge image. */
        if ((uint64_t)have < 2 * samples) {
            set_msg(msg, msg_size, "truncated %s: %llu samples need at least %llu bytes, got %zu",
                    h.name, (unsigned long long)samples, (unsigned long long)(2 * samples), have);
            return RIGCAL_STATUS_FORMAT;
        }
    } else if ((uint64_t)have < samples * h.bytes_per_sample) {
        set_msg(msg, msg_size, "truncated %s: expected %llu bytes of pixels, got %zu", h.name,
                (unsigned long long)(samples * h.bytes_per_sample), have);
        return RIGCAL_STATUS_FORMAT;
    }
    const int wide = h.maxval > 255;
    st = alloc_image(out, h.width, h.height, wide ? RIGCAL_IMAGE_GREY16 : RIGCAL_IMAGE_GREY8, msg,
                     msg_size);
    if (st != RIGCAL_STATUS_OK)
        return st;
    if (wide)
        out->bits = bits_for(h.maxval);
    st = pnm_raster(out, &h, &c, msg, msg_size);
    if (st == RIGCAL_STATUS_OK)
        st = pnm_trailer(&h, &c, msg, msg_size);
    if (st != RIGCAL_STATUS_OK)
        rigcal_image_free(out);
    return st;
}

/* ---- PNG decoding ----------------------------------------------------------------------- */

/* Everything a PNG decode owns lives here, outside the function that calls setjmp, so nothing
 * the error path reads is an automatic variable changed after setjmp (C11 7.13.2.1). */
typedef struct {
    const uint8_t *data;
    size_t size;
    size_t pos;
    png_structp png;
    png_infop info;
    rigcal_image_t *out;
    uint64_t max_pixels;
    uint8_t *rows; /* RGB rows before luma */
    rigcal_status_t status;
    char err[ERR_CAP];
} png_dec_t;

static void png_dec_fail(png_dec_t *d, rigcal_status_t status, const char *what)
{
    if (!d->err[0]) {
        d->status = status;
        snprintf(d->err, sizeof d->err, "%s", what);
    }
}

static void png_on_error(png_structp png, png_const_charp message)
{
    png_dec_t *d = png_get_error_ptr(png);
    char text[ERR_CAP];
    snprintf(text, sizeof text, "malformed PNG: %s", message);
    png_dec_fail(d, RIGCAL_STATUS_FORMAT, text);
    png_longjmp(png, 1);
}

/* A warning means libpng found something wrong and worked around it: not a success here. */
static void png_on_warning(png_structp png, png_const_charp message)
{
    png_dec_t *d = png_get_error_ptr(png);
    char text[ERR_CAP];
    snprintf(text, sizeof text, "corrupt PNG: %s", message);
    png_dec_fail(d, RIGCAL_STATUS_FORMAT, text);
    png_longjmp(png, 1);
}

static png_voidp png_dec_malloc(png_structp png, png_alloc_size_t size)
{
    void *p = malloc(size);
    if (!p)
        png_dec_fail(png_get_mem_ptr(png), RIGCAL_STATUS_NOMEM, "out of memory decoding PNG");
    return p;
}

static void png_dec_free(png_structp png, png_voidp p)
{
    (void)png;
    free(p);
}

static void png_dec_read(png_structp png, png_bytep buf, size_t n)
{
    png_dec_t *d = png_get_io_ptr(png);
    if (n > d->size - d->pos) {
        char text[ERR_CAP];
        snprintf(text, sizeof text,
                 "truncated PNG: needed %zu bytes at byte %zu, file has %zu bytes", n, d->pos,
                 d->size);
        png_dec_fail(d, RIGCAL_STATUS_FORMAT, text);
        png_error(png, "truncated");
    }
    memcpy(buf, d->data + d->pos, n);
    d->pos += n;
}

static void rgb_rows_to_grey(rigcal_image_t *img, const uint8_t *rgb, size_t rgb_stride, int32_t y0,
                             int32_t count)
{
    for (int32_t y = y0; y < y0 + count; y++) {
        const uint8_t *src = rgb + (size_t)(y - y0) * rgb_stride;
        uint8_t *dst = rigcal_image_row(img, y);
        if (img->format == RIGCAL_IMAGE_GREY8) {
            for (int32_t x = 0; x < img->width; x++, src += 3)
                dst[x] = (uint8_t)luma(src[0], src[1], src[2]);
        } else {
            for (int32_t x = 0; x < img->width; x++, src += 6) {
                uint16_t rgb16[3];
                memcpy(rgb16, src, sizeof rgb16);
                uint16_t v = (uint16_t)luma(rgb16[0], rgb16[1], rgb16[2]);
                memcpy(dst + 2 * (size_t)x, &v, 2);
            }
        }
    }
}

/* The work of a PNG decode; any libpng error longjmps out of it to png_decode_guarded. */
static rigcal_status_t png_decode_body(png_dec_t *d)
{
    png_structp png = d->png;
    png_infop info = d->info;
    /* Sizes are ours to check (with our messages and status); libpng's own limit is the spec's. */
    png_set_user_limits(png, 0x7fffffff, 0x7fffffff);
    png_set_chunk_cache_max(png, 128);
    png_set_chunk_malloc_max(png, 8u << 20);
    png_set_benign_errors(png, 0);
    /* Skip every ancillary chunk (text, profiles, gamma: none changes the grey values we return)
     * except sBIT, which says how many bits of a 16-bit sample are real. */
    png_set_keep_unknown_chunks(png, PNG_HANDLE_CHUNK_NEVER, NULL, -1);
    png_set_keep_unknown_chunks(png, PNG_HANDLE_CHUNK_AS_DEFAULT, (png_const_bytep) "sBIT", 1);
    png_set_read_fn(png, d, png_dec_read);

    png_read_info(png, info);
    png_uint_32 width, height;
    int depth, color, interlace;
    png_get_IHDR(png, info, &width, &height, &depth, &color, &interlace, NULL, NULL);
    char text[ERR_CAP];
    rigcal_status_t st = check_size(width, height, d->max_pixels, text, sizeof text);
    if (st != RIGCAL_STATUS_OK) {
        png_dec_fail(d, st, text);
        return st;
    }
    if (color == PNG_COLOR_TYPE_PALETTE)
        png_set_palette_to_rgb(png);
    if (color == PNG_COLOR_TYPE_GRAY && depth < 8)
        png_set_expand_gray_1_2_4_to_8(png);
    png_set_strip_alpha(png);
    int32_t bits = depth == 16 ? 16 : 8;
    png_color_8p sig;
    if (depth == 16 && png_get_sBIT(png, info, &sig) & PNG_INFO_sBIT) {
        int grey = !(color & PNG_COLOR_MASK_COLOR);
        int sbits = grey ? sig->gray : sig->red;
        if (grey || (sig->red == sig->green && sig->green == sig->blue)) {
            if (sbits >= 9 && sbits < 16) {
                bits = sbits;
                png_set_shift(png, sig);
            }
        }
    }
    if (depth == 16 && host_is_little_endian())
        png_set_swap(png);
    int passes = png_set_interlace_handling(png);
    png_read_update_info(png, info);

    const size_t channels = png_get_channels(png, info);
    const size_t bytes = png_get_bit_depth(png, info) == 16 ? 2 : 1;
    const size_t rowbytes = png_get_rowbytes(png, info);
    if ((channels != 1 && channels != 3) || bytes != (depth == 16 ? 2u : 1u) ||
        rowbytes != (size_t)width * channels * bytes) {
        png_dec_fail(d, RIGCAL_STATUS_INTERNAL, "PNG transforms gave an unexpected row layout");
        return RIGCAL_STATUS_INTERNAL;
    }
    st = alloc_image(d->out, width, height, bytes == 2 ? RIGCAL_IMAGE_GREY16 : RIGCAL_IMAGE_GREY8,
                     text, sizeof text);
    if (st != RIGCAL_STATUS_OK) {
        png_dec_fail(d, st, text);
        return st;
    }
    d->out->bits = bits;
    if (channels == 1) {
        for (int pass = 0; pass < passes; pass++)
            for (png_uint_32 y = 0; y < height; y++)
                png_read_row(png, rigcal_image_row(d->out, (int32_t)y), NULL);
    } else if (passes == 1) {
        d->rows = malloc(rowbytes);
        if (!d->rows) {
            png_dec_fail(d, RIGCAL_STATUS_NOMEM, "out of memory for a PNG row");
            return RIGCAL_STATUS_NOMEM;
        }
        for (png_uint_32 y = 0; y < height; y++) {
            png_read_row(png, d->rows, NULL);
            rgb_rows_to_grey(d->out, d->rows, rowbytes, (int32_t)y, 1);
        }
    } else {
        /* Adam7 fills each row over seven passes: the whole RGB image must be kept. */
        if ((size_t)height > SIZE_MAX / rowbytes ||
            !(d->rows = malloc(rowbytes * (size_t)height))) {
            png_dec_fail(d, RIGCAL_STATUS_NOMEM, "out of memory for an interlaced PNG");
            return RIGCAL_STATUS_NOMEM;
        }
        for (int pass = 0; pass < passes; pass++)
            for (png_uint_32 y = 0; y < height; y++)
                png_read_row(png, d->rows + (size_t)y * rowbytes, NULL);
        rgb_rows_to_grey(d->out, d->rows, rowbytes, 0, (int32_t)height);
    }
    png_read_end(png, NULL);
    if (d->pos != d->size) {
        snprintf(text, sizeof text, "trailing data after PNG IEND: %zu bytes at byte %zu",
                 d->size - d->pos, d->pos);
        png_dec_fail(d, RIGCAL_STATUS_FORMAT, text);
        return RIGCAL_STATUS_FORMAT;
    }
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t png_decode_guarded(png_dec_t *d)
{
    if (setjmp(png_jmpbuf(d->png)))
        return d->status;
    return png_decode_body(d);
}

rigcal_status_t rigcal_imageio_decode_png(rigcal_image_t *out, const void *data, size_t size,
                                          const rigcal_imageio_params_t *params, char *msg,
                                          size_t msg_size)
{
    uint64_t max_pixels;
    rigcal_status_t st = decode_args(out, data, size, params, &max_pixels, msg, msg_size);
    if (st != RIGCAL_STATUS_OK)
        return st;
    /* IHDR must come first (PNG 11.2.2): check the size from it before libpng starts, since
     * png_read_info returns only after reading every chunk up to the first IDAT. */
    const uint8_t *p = data;
    if (size >= 24 && memcmp(p + 12, "IHDR", 4) == 0) {
        uint64_t w = (uint64_t)p[16] << 24 | (uint64_t)p[17] << 16 | (uint64_t)p[18] << 8 | p[19];
        uint64_t h = (uint64_t)p[20] << 24 | (uint64_t)p[21] << 16 | (uint64_t)p[22] << 8 | p[23];
        if (w && h && (st = check_size(w, h, max_pixels, msg, msg_size)) != RIGCAL_STATUS_OK)
            return st;
    }
    png_dec_t d = {.data = data,
                   .size = size,
                   .out = out,
                   .max_pixels = max_pixels,
                   .status = RIGCAL_STATUS_FORMAT};
    d.png = png_create_read_struct_2(PNG_LIBPNG_VER_STRING, &d, png_on_error, png_on_warning, &d,
                                     png_dec_malloc, png_dec_free);
    if (d.png)
        d.info = png_create_info_struct(d.png);
    if (!d.png || !d.info) {
        png_destroy_read_struct(d.png ? &d.png : NULL, NULL, NULL);
        set_msg(msg, msg_size, "out of memory starting libpng");
        return RIGCAL_STATUS_NOMEM;
    }
    st = png_decode_guarded(&d);
    png_destroy_read_struct(&d.png, &d.info, NULL);
    free(d.rows);
    if (st != RIGCAL_STATUS_OK) {
        rigcal_image_free(out);
        set_msg(msg, msg_size, "%s", d.err[0] ? d.err : "malformed PNG");
    }
    return st;
}

/* ---- JPEG decoding ---------------------------------------------------------------------- */

typedef struct {
    struct jpeg_error_mgr pub; /* first: libjpeg hands us a pointer to it */
    struct jpeg_progress_mgr progress;
    jmp_buf jump;
    struct jpeg_decompress_struct cinfo;
    const uint8_t *data;
    size_t size;
    rigcal_image_t *out;
    uint64_t max_pixels;
    rigcal_status_t status;
    char err[ERR_CAP];
} jpeg_dec_t;

static void jpeg_dec_fail(jpeg_dec_t *d, rigcal_status_t status, const char *what)
{
    if (!d->err[0]) {
        d->status = status;
        snprintf(d->err, sizeof d->err, "%s", what);
    }
}

/* Replaces libjpeg's error_exit, which would print and call exit(). */
static void jpeg_on_error(j_common_ptr cinfo)
{
    jpeg_dec_t *d = (jpeg_dec_t *)(void *)cinfo->err;
    char text[JMSG_LENGTH_MAX], line[ERR_CAP];
    cinfo->err->format_message(cinfo, text);
    rigcal_status_t st = RIGCAL_STATUS_FORMAT;
    if (cinfo->err->msg_code == JERR_OUT_OF_MEMORY) {
        st = RIGCAL_STATUS_NOMEM;
        snprintf(line, sizeof line, "out of memory decoding JPEG: %s", text);
    } else if (cinfo->err->msg_code == JERR_NO_BACKING_STORE) {
        st = RIGCAL_STATUS_RANGE;
        snprintf(line, sizeof line, "JPEG needs more than %ld MiB to decode",
                 (long)(RIGCAL_IMAGEIO_JPEG_MAX_MEMORY >> 20));
    } else {
        snprintf(line, sizeof line, "malformed JPEG: %s", text);
    }
    jpeg_dec_fail(d, st, line);
    longjmp(d->jump, 1);
}

/* Level -1 is a warning (corrupt data, premature end): an error here. Trace levels are dropped;
 * nothing is ever printed. */
static void jpeg_on_message(j_common_ptr cinfo, int level)
{
    if (level >= 0)
        return;
    jpeg_dec_t *d = (jpeg_dec_t *)(void *)cinfo->err;
    char text[JMSG_LENGTH_MAX], line[ERR_CAP];
    cinfo->err->format_message(cinfo, text);
    snprintf(line, sizeof line, "corrupt JPEG: %s", text);
    jpeg_dec_fail(d, RIGCAL_STATUS_FORMAT, line);
    longjmp(d->jump, 1);
}

static void jpeg_no_output(j_common_ptr cinfo)
{
    (void)cinfo;
}

/* Bounds the work a progressive file can cause: each scan is a pass over all coefficients. */
static void jpeg_on_progress(j_common_ptr cinfo)
{
    if (!cinfo->is_decompressor)
        return;
    jpeg_dec_t *d = (jpeg_dec_t *)(void *)cinfo->err;
    if (((j_decompress_ptr)cinfo)->input_scan_number > RIGCAL_IMAGEIO_JPEG_MAX_SCANS) {
        char line[ERR_CAP];
        snprintf(line, sizeof line, "malformed JPEG: more than %d scans",
                 RIGCAL_IMAGEIO_JPEG_MAX_SCANS);
        jpeg_dec_fail(d, RIGCAL_STATUS_FORMAT, line);
        longjmp(d->jump, 1);
    }
}

static rigcal_status_t jpeg_decode_body(jpeg_dec_t *d)
{
    j_decompress_ptr cinfo = &d->cinfo;
    jpeg_create_decompress(cinfo);
    cinfo->mem->max_memory_to_use = RIGCAL_IMAGEIO_JPEG_MAX_MEMORY;
    cinfo->progress = &d->progress;
    jpeg_mem_src(cinfo, d->data, (unsigned long)d->size);
    if (jpeg_read_header(cinfo, TRUE) != JPEG_HEADER_OK) {
        jpeg_dec_fail(d, RIGCAL_STATUS_FORMAT, "malformed JPEG: tables only, no image");
        return RIGCAL_STATUS_FORMAT;
    }
    char text[ERR_CAP];
    rigcal_status_t st =
        check_size(cinfo->image_width, cinfo->image_height, d->max_pixels, text, sizeof text);
    if (st != RIGCAL_STATUS_OK) {
        jpeg_dec_fail(d, st, text);
        return st;
    }
    cinfo->out_color_space = JCS_GRAYSCALE;
    cinfo->dct_method = JDCT_ISLOW;
    jpeg_start_decompress(cinfo);
    if (cinfo->output_components != 1 || cinfo->output_width != cinfo->image_width ||
        cinfo->output_height != cinfo->image_height) {
        jpeg_dec_fail(d, RIGCAL_STATUS_INTERNAL, "libjpeg gave an unexpected output layout");
        return RIGCAL_STATUS_INTERNAL;
    }
    st = alloc_image(d->out, cinfo->output_width, cinfo->output_height, RIGCAL_IMAGE_GREY8, text,
                     sizeof text);
    if (st != RIGCAL_STATUS_OK) {
        jpeg_dec_fail(d, st, text);
        return st;
    }
    while (cinfo->output_scanline < cinfo->output_height) {
        JSAMPROW row = rigcal_image_row(d->out, (int32_t)cinfo->output_scanline);
        if (jpeg_read_scanlines(cinfo, &row, 1) != 1) {
            jpeg_dec_fail(d, RIGCAL_STATUS_FORMAT, "malformed JPEG: no scanline returned");
            return RIGCAL_STATUS_FORMAT;
        }
    }
    jpeg_finish_decompress(cinfo);
    /* Padding after EOI is tolerated; anything else (a second image, junk) is not. */
    const uint8_t *rest = cinfo->src->next_input_byte;
    const size_t n = cinfo->src->bytes_in_buffer;
    for (size_t i = 0; i < n; i++) {
        if (rest[i] != 0x00 && rest[i] != 0xff) {
            snprintf(text, sizeof text,
                     "trailing data after JPEG EOI: %zu bytes at byte %zu, not padding", n,
                     d->size - n);
            jpeg_dec_fail(d, RIGCAL_STATUS_FORMAT, text);
            return RIGCAL_STATUS_FORMAT;
        }
    }
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t jpeg_decode_guarded(jpeg_dec_t *d)
{
    if (setjmp(d->jump))
        return d->status;
    return jpeg_decode_body(d);
}

rigcal_status_t rigcal_imageio_decode_jpeg(rigcal_image_t *out, const void *data, size_t size,
                                           const rigcal_imageio_params_t *params, char *msg,
                                           size_t msg_size)
{
    uint64_t max_pixels;
    rigcal_status_t st = decode_args(out, data, size, params, &max_pixels, msg, msg_size);
    if (st != RIGCAL_STATUS_OK)
        return st;
    jpeg_dec_t *d = calloc(1, sizeof *d);
    if (!d) {
        set_msg(msg, msg_size, "out of memory starting libjpeg");
        return RIGCAL_STATUS_NOMEM;
    }
    d->data = data;
    d->size = size;
    d->out = out;
    d->max_pixels = max_pixels;
    d->status = RIGCAL_STATUS_FORMAT;
    d->cinfo.err = jpeg_std_error(&d->pub);
    d->pub.error_exit = jpeg_on_error;
    d->pub.emit_message = jpeg_on_message;
    d->pub.output_message = jpeg_no_output;
    d->progress.progress_monitor = jpeg_on_progress;
    st = jpeg_decode_guarded(d);
    jpeg_destroy_decompress(&d->cinfo);
    if (st != RIGCAL_STATUS_OK) {
        rigcal_image_free(out);
        set_msg(msg, msg_size, "%s", d->err[0] ? d->err : "malformed JPEG");
    }
    free(d);
    return st;
}

/* ---- reading files ---------------------------------------------------------------------- */

static rigcal_status_t read_all(int fd, const char *path, uint8_t **out, size_t *out_size,
                                char *msg, size_t msg_size)
{
    struct stat sb;
    size_t cap = 1 << 16;
    if (fstat(fd, &sb) == 0 && S_ISREG(sb.st_mode)) {
        if ((uint64_t)sb.st_size > RIGCAL_IMAGEIO_MAX_FILE_BYTES) {
            set_msg(msg, msg_size, "'%s' is %lld bytes, more than the 2^31 an image may have", path,
                    (long long)sb.st_size);
            return RIGCAL_STATUS_RANGE;
        }
        cap = (size_t)sb.st_size + 1; /* + 1 sees the end without a second allocation */
    }
    uint8_t *buf = malloc(cap);
    size_t len = 0;
    if (!buf) {
        set_msg(msg, msg_size, "out of memory reading '%s'", path);
        return RIGCAL_STATUS_NOMEM;
    }
    for (;;) {
        if (len == cap) {
            if (cap > RIGCAL_IMAGEIO_MAX_FILE_BYTES) {
                free(buf);
                set_msg(msg, msg_size, "'%s' has more than the 2^31 bytes an image may have", path);
                return RIGCAL_STATUS_RANGE;
            }
            uint8_t *bigger = realloc(buf, 2 * cap);
            if (!bigger) {
                free(buf);
                set_msg(msg, msg_size, "out of memory reading '%s'", path);
                return RIGCAL_STATUS_NOMEM;
            }
            buf = bigger;
            cap *= 2;
        }
        ssize_t got = read(fd, buf + len, cap - len);
        if (got < 0 && errno == EINTR)
            continue;
        if (got < 0) {
            int e = errno;
            free(buf);
            set_msg(msg, msg_size, "cannot read '%s': %s", path, strerror(e));
            return RIGCAL_STATUS_IO;
        }
        if (got == 0)
            break;
        len += (size_t)got;
    }
    *out = buf;
    *out_size = len;
    return RIGCAL_STATUS_OK;
}

rigcal_status_t rigcal_imageio_read(rigcal_image_t *out, const char *path,
                                    const rigcal_imageio_params_t *params, char *msg,
                                    size_t msg_size)
{
    set_msg(msg, msg_size, "%s", "");
    if (out)
        memset(out, 0, sizeof *out);
    if (!out || !path) {
        set_msg(msg, msg_size, "%s", !out ? "no output image given" : "no path given");
        return RIGCAL_STATUS_INVAL;
    }
    int fd = open(path, O_RDONLY | O_CLOEXEC);
    if (fd < 0) {
        set_msg(msg, msg_size, "cannot open '%s': %s", path, strerror(errno));
        return RIGCAL_STATUS_IO;
    }
    uint8_t *buf = NULL;
    size_t len = 0;
    rigcal_status_t st = read_all(fd, path, &buf, &len, msg, msg_size);
    close(fd);
    if (st != RIGCAL_STATUS_OK)
        return st;
    st = rigcal_imageio_decode(out, buf, len, params, msg, msg_size);
    free(buf);
    if (st != RIGCAL_STATUS_OK && msg && msg_size > 0) {
        /* Name the file in front of the decoder's message. */
        char *inner = strdup(msg);
        if (inner) {
            set_msg(msg, msg_size, "%s: %s", path, inner);
            free(inner);
        }
    }
    return st;
}

/* ---- encoding --------------------------------------------------------------------------- */

static rigcal_status_t encode_args(void **out_data, size_t *out_size, const rigcal_image_t *image,
                                   char *msg, size_t msg_size)
{
    set_msg(msg, msg_size, "%s", "");
    if (out_data)
        *out_data = NULL;
    if (out_size)
        *out_size = 0;
    if (!out_data || !out_size || !image) {
        set_msg(msg, msg_size, "NULL output or image");
        return RIGCAL_STATUS_INVAL;
    }
    if (rigcal_image_check(image) != RIGCAL_STATUS_OK) {
        set_msg(msg, msg_size, "inconsistent image view (size, stride, format or bits)");
        return RIGCAL_STATUS_INVAL;
    }
    if (image->format == RIGCAL_IMAGE_GREY16 && image->bits < 16) {
        const uint32_t top = (1u << image->bits) - 1u;
        for (int32_t y = 0; y < image->height; y++) {
            const uint8_t *row = rigcal_image_row(image, y);
            for (int32_t x = 0; x < image->width; x++) {
                uint16_t v;
                memcpy(&v, row + 2 * (size_t)x, 2);
                if (v > top) {
                    set_msg(msg, msg_size, "pixel (%d, %d) is %u, above the image's %d bits", x, y,
                            v, image->bits);
                    return RIGCAL_STATUS_INVAL;
                }
            }
        }
    }
    return RIGCAL_STATUS_OK;
}

rigcal_status_t rigcal_imageio_encode_pgm(void **out_data, size_t *out_size,
                                          const rigcal_image_t *image, char *msg, size_t msg_size)
{
    rigcal_status_t st = encode_args(out_data, out_size, image, msg, msg_size);
    if (st != RIGCAL_STATUS_OK)
        return st;
    const int wide = image->format == RIGCAL_IMAGE_GREY16;
    const unsigned maxval = wide ? (1u << image->bits) - 1u : 255u;
    const size_t bps = maxval > 255 ? 2 : 1;
    char header[64];
    int hlen =
        snprintf(header, sizeof header, "P5\n%d %d\n%u\n", image->width, image->height, maxval);
    const size_t w = (size_t)image->width;
    const size_t size = (size_t)hlen + w * (size_t)image->height * bps;
    uint8_t *buf = malloc(size);
    if (!buf) {
        set_msg(msg, msg_size, "out of memory for a %zu-byte PGM", size);
        return RIGCAL_STATUS_NOMEM;
    }
    memcpy(buf, header, (size_t)hlen);
    uint8_t *p = buf + hlen;
    for (int32_t y = 0; y < image->height; y++) {
        const uint8_t *row = rigcal_image_row(image, y);
        if (!wide) {
            memcpy(p, row, w);
            p += w;
            continue;
        }
        for (size_t x = 0; x < w; x++) {
            uint16_t v;
            memcpy(&v, row + 2 * x, 2);
            if (bps == 2)
                *p++ = (uint8_t)(v >> 8);
            *p++ = (uint8_t)v;
        }
    }
    *out_data = buf;
    *out_size = size;
    return RIGCAL_STATUS_OK;
}

typedef struct {
    png_structp png;
    png_infop info;
    const rigcal_image_t *image;
    uint8_t *buf;
    size_t size, cap;
    rigcal_status_t status;
    char err[ERR_CAP];
} png_enc_t;

static void png_enc_fail(png_enc_t *e, rigcal_status_t status, const char *what)
{
    if (!e->err[0]) {
        e->status = status;
        snprintf(e->err, sizeof e->err, "%s", what);
    }
}

static void png_enc_on_error(png_structp png, png_const_charp message)
{
    char text[ERR_CAP];
    snprintf(text, sizeof text, "cannot encode PNG: %s", message);
    png_enc_fail(png_get_error_ptr(png), RIGCAL_STATUS_INTERNAL, text);
    png_longjmp(png, 1);
}

static void png_enc_on_warning(png_structp png, png_const_charp message)
{
    (void)png;
    (void)message;
}

static void png_enc_write(png_structp png, png_bytep data, size_t n)
{
    png_enc_t *e = png_get_io_ptr(png);
    if (n > e->cap - e->size) {
        size_t cap = e->cap ? e->cap : 4096;
        while (cap - e->size < n) {
            if (cap > SIZE_MAX / 2) {
                cap = 0;
                break;
            }
            cap *= 2;
        }
        uint8_t *bigger = cap ? realloc(e->buf, cap) : NULL;
        if (!bigger) {
            png_enc_fail(e, RIGCAL_STATUS_NOMEM, "out of memory encoding PNG");
            png_error(png, "out of memory");
        }
        e->buf = bigger;
        e->cap = cap;
    }
    memcpy(e->buf + e->size, data, n);
    e->size += n;
}

static void png_enc_flush(png_structp png)
{
    (void)png;
}

static rigcal_status_t png_encode_body(png_enc_t *e)
{
    const rigcal_image_t *img = e->image;
    const int wide = img->format == RIGCAL_IMAGE_GREY16;
    png_set_write_fn(e->png, e, png_enc_write, png_enc_flush);
    png_set_IHDR(e->png, e->info, (png_uint_32)img->width, (png_uint_32)img->height, wide ? 16 : 8,
                 PNG_COLOR_TYPE_GRAY, PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT,
                 PNG_FILTER_TYPE_DEFAULT);
    png_color_8 sig = {0};
    sig.gray = (png_byte)img->bits;
    if (wide && img->bits < 16)
        png_set_sBIT(e->png, e->info, &sig);
    png_write_info(e->png, e->info);
    if (wide && img->bits < 16)
        png_set_shift(e->png, &sig);
    if (wide && host_is_little_endian())
        png_set_swap(e->png);
    for (int32_t y = 0; y < img->height; y++)
        png_write_row(e->png, rigcal_image_row(img, y));
    png_write_end(e->png, NULL);
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t png_encode_guarded(png_enc_t *e)
{
    if (setjmp(png_jmpbuf(e->png)))
        return e->status;
    return png_encode_body(e);
}

rigcal_status_t rigcal_imageio_encode_png(void **out_data, size_t *out_size,
                                          const rigcal_image_t *image, char *msg, size_t msg_size)
{
    rigcal_status_t st = encode_args(out_data, out_size, image, msg, msg_size);
    if (st != RIGCAL_STATUS_OK)
        return st;
    png_enc_t e = {.image = image, .status = RIGCAL_STATUS_INTERNAL};
    e.png =
        png_create_write_struct(PNG_LIBPNG_VER_STRING, &e, png_enc_on_error, png_enc_on_warning);
    if (e.png)
        e.info = png_create_info_struct(e.png);
    if (!e.png || !e.info) {
        png_destroy_write_struct(e.png ? &e.png : NULL, NULL);
        set_msg(msg, msg_size, "out of memory starting libpng");
        return RIGCAL_STATUS_NOMEM;
    }
    st = png_encode_guarded(&e);
    png_destroy_write_struct(&e.png, &e.info);
    if (st != RIGCAL_STATUS_OK) {
        free(e.buf);
        set_msg(msg, msg_size, "%s", e.err[0] ? e.err : "cannot encode PNG");
        return st;
    }
    *out_data = e.buf;
    *out_size = e.size;
    return RIGCAL_STATUS_OK;
}

/* ---- atomic writes ---------------------------------------------------------------------- */

typedef rigcal_status_t (*encode_fn)(void **, size_t *, const rigcal_image_t *, char *, size_t);

static rigcal_status_t encode_and_write(encode_fn encode, const char *path,
                                        const rigcal_image_t *image, char *msg, size_t msg_size)
{
    if (!path) {
        set_msg(msg, msg_size, "no file name given");
        return RIGCAL_STATUS_INVAL;
    }
    void *buf;
    size_t size;
    rigcal_status_t st = encode(&buf, &size, image, msg, msg_size);
    if (st != RIGCAL_STATUS_OK)
        return st;
    st = rigcal_file_write_atomic(path, buf, size, msg, msg_size);
    free(buf);
    return st;
}

rigcal_status_t rigcal_imageio_write_pgm(const char *path, const rigcal_image_t *image, char *msg,
                                         size_t msg_size)
{
    return encode_and_write(rigcal_imageio_encode_pgm, path, image, msg, msg_size);
}

rigcal_status_t rigcal_imageio_write_png(const char *path, const rigcal_image_t *image, char *msg,
                                         size_t msg_size)
{
    return encode_and_write(rigcal_imageio_encode_png, path, image, msg, msg_size);
}
