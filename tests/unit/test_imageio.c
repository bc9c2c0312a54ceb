/* SPDX-License-Identifier: MIT */
/* Tests of apps/imageio: round trips, luma, every rejection, truncations, atomic writes. */
#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <ftw.h>
#include <setjmp.h>
#include <signal.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmocka.h>

#include "imageio.h"
#include "rigcal/rigfile.h"

#define CORPUS RIGCAL_FIXTURES "/../fuzz/corpus"
#define BAD_DIR RIGCAL_FIXTURES "/../unit/imageio_bad"

/* ---- helpers ---------------------------------------------------------------------------- */

typedef struct {
    uint8_t *p;
    size_t n, cap;
} buf_t;

static void buf_put(buf_t *b, const void *data, size_t n)
{
    if (b->n + n > b->cap) {
        b->cap = (b->n + n) * 2 + 64;
        b->p = realloc(b->p, b->cap);
        assert_non_null(b->p);
    }
    if (n)
        memcpy(b->p + b->n, data, n);
    b->n += n;
}

static void buf_printf(buf_t *b, const char *fmt, ...)
{
    char tmp[512];
    va_list ap;
    va_start(ap, fmt);
    int n = vsnprintf(tmp, sizeof tmp, fmt, ap);
    va_end(ap);
    assert_true(n >= 0 && (size_t)n < sizeof tmp);
    buf_put(b, tmp, (size_t)n);
}

static void buf_be32(buf_t *b, uint32_t v)
{
    uint8_t x[4] = {(uint8_t)(v >> 24), (uint8_t)(v >> 16), (uint8_t)(v >> 8), (uint8_t)v};
    buf_put(b, x, 4);
}

static uint32_t lcg_state = 12345;

static uint32_t lcg(void)
{
    lcg_state = lcg_state * 1664525u + 1013904223u;
    return lcg_state >> 8;
}

static uint32_t expected_luma(uint32_t r, uint32_t g, uint32_t b)
{
    return (299u * r + 587u * g + 114u * b + 500u) / 1000u;
}

static uint32_t pixel(const rigcal_image_t *img, int32_t x, int32_t y)
{
    const uint8_t *row = rigcal_image_row(img, y);
    if (img->format == RIGCAL_IMAGE_GREY8)
        return row[x];
    uint16_t v;
    memcpy(&v, row + 2 * x, 2);
    return v;
}

static void assert_same_pixels(const rigcal_image_t *a, const rigcal_image_t *b)
{
    assert_int_equal(a->width, b->width);
    assert_int_equal(a->height, b->height);
    assert_int_equal(a->format, b->format);
    assert_int_equal(a->bits, b->bits);
    for (int32_t y = 0; y < a->height; y++)
        for (int32_t x = 0; x < a->width; x++)
            assert_int_equal(pixel(a, x, y), pixel(b, x, y));
}

/* A failed decode: the status, an empty image and a message. */
static void assert_failed_cleanly(rigcal_status_t st, const rigcal_image_t *img, const char *msg)
{
    assert_int_not_equal(st, RIGCAL_STATUS_OK);
    assert_null(img->data);
    assert_int_equal(img->width, 0);
    assert_int_equal(img->height, 0);
    assert_true(msg[0] != '\0');
}

static rigcal_status_t decode(rigcal_image_t *img, const buf_t *b, char *msg, size_t msg_size)
{
    return rigcal_imageio_decode(img, b->p, b->n, NULL, msg, msg_size);
}

static void expect_reject(const buf_t *b, rigcal_status_t want, const char *msg_part)
{
    rigcal_image_t img;
    char msg[256];
    rigcal_status_t st = decode(&img, b, msg, sizeof msg);
    assert_int_equal(st, want);
    assert_failed_cleanly(st, &img, msg);
    if (msg_part && !strstr(msg, msg_part))
        fail_msg("message \"%s\" does not contain \"%s\"", msg, msg_part);
}

static int load_file(const char *path, buf_t *b)
{
    FILE *f = fopen(path, "rb");
    if (!f)
        return -1;
    uint8_t chunk[4096];
    size_t n;
    while ((n = fread(chunk, 1, sizeof chunk, f)) > 0)
        buf_put(b, chunk, n);
    fclose(f);
    return 0;
}

static void save_file(const char *path, const void *data, size_t n)
{
    FILE *f = fopen(path, "wb");
    assert_non_null(f);
    assert_int_equal(fwrite(data, 1, n, f), n);
    assert_int_equal(fclose(f), 0);
}

/* A GREY8 or GREY16 image of random pixels below 2^bits, in a view with a padded stride. */
static void random_image(rigcal_image_t *view, void **storage, int32_t w, int32_t h,
                         rigcal_image_format_t format, int32_t bits)
{
    size_t bpp = rigcal_image_format_bytes(format);
    size_t stride = (size_t)w * bpp + 7;
    uint8_t *p = calloc(stride, (size_t)h);
    assert_non_null(p);
    for (int32_t y = 0; y < h; y++)
        for (int32_t x = 0; x < w; x++) {
            uint32_t v = lcg() & ((1u << bits) - 1u);
            if (bpp == 1) {
                p[(size_t)y * stride + (size_t)x] = (uint8_t)v;
            } else {
                uint16_t v16 = (uint16_t)v;
                memcpy(p + (size_t)y * stride + 2 * (size_t)x, &v16, 2);
            }
        }
    assert_int_equal(rigcal_image_wrap(view, p, w, h, stride, format, bits), RIGCAL_STATUS_OK);
    *storage = p;
}

/* ---- hand-made PNGs (independent of the encoder under test) ------------------------------ */

static uint32_t crc32_of(const uint8_t *p, size_t n)
{
    uint32_t c = 0xffffffffu;
    for (size_t i = 0; i < n; i++) {
        c ^= p[i];
        for (int k = 0; k < 8; k++)
            c = (c >> 1) ^ (0xedb88320u & (0u - (c & 1u)));
    }
    return c ^ 0xffffffffu;
}

static void png_chunk(buf_t *b, const char *type, const void *data, size_t n)
{
    buf_t c = {0};
    buf_put(&c, type, 4);
    buf_put(&c, data, n);
    buf_be32(b, (uint32_t)n);
    buf_put(b, c.p, c.n);
    buf_be32(b, crc32_of(c.p, c.n));
    free(c.p);
}

/* zlib stream of stored (uncompressed) deflate blocks. */
static void zlib_stored(buf_t *z, const uint8_t *raw, size_t n)
{
    const uint8_t head[2] = {0x78, 0x01};
    buf_put(z, head, 2);
    size_t off = 0;
    do {
        size_t len = n - off > 65535 ? 65535 : n - off;
        uint8_t h[5] = {(uint8_t)(off + len == n), (uint8_t)len, (uint8_t)(len >> 8), (uint8_t)~len,
                        (uint8_t)(~len >> 8)};
        buf_put(z, h, 5);
        buf_put(z, raw + off, len);
        off += len;
    } while (off < n);
    uint32_t a = 1, s = 0;
    for (size_t i = 0; i < n; i++) {
        a = (a + raw[i]) % 65521u;
        s = (s + a) % 65521u;
    }
    buf_be32(z, s << 16 | a);
}

typedef struct {
    uint32_t width, height;
    uint8_t depth, color, interlace;
    const uint8_t *plte; /* palette entries * 3 */
    size_t plte_n;
    const uint8_t *trns;
    size_t trns_n;
    int gamma; /* add a gAMA chunk of 1/2.2 */
    int sbit;  /* add an sBIT chunk with this value for each channel (0: none) */
} png_spec_t;

static unsigned png_channels(uint8_t color)
{
    switch (color) {
    case 0:
    case 3:
        return 1;
    case 2:
        return 3;
    case 4:
        return 2;
    default:
        return 4;
    }
}

static void png_header(buf_t *b, const png_spec_t *s)
{
    static const uint8_t sig[8] = {0x89, 'P', 'N', 'G', '\r', '\n', 0x1a, '\n'};
    buf_put(b, sig, 8);
    buf_t ihdr = {0};
    buf_be32(&ihdr, s->width);
    buf_be32(&ihdr, s->height);
    uint8_t rest[5] = {s->depth, s->color, 0, 0, s->interlace};
    buf_put(&ihdr, rest, 5);
    png_chunk(b, "IHDR", ihdr.p, ihdr.n);
    free(ihdr.p);
    if (s->gamma) {
        buf_t g = {0};
        buf_be32(&g, 45455);
        png_chunk(b, "gAMA", g.p, g.n);
        free(g.p);
    }
    if (s->sbit) {
        uint8_t v[4] = {(uint8_t)s->sbit, (uint8_t)s->sbit, (uint8_t)s->sbit, (uint8_t)s->sbit};
        png_chunk(b, "sBIT", v, (s->color & 2) ? 3 : 1);
    }
    if (s->plte)
        png_chunk(b, "PLTE", s->plte, s->plte_n * 3);
    if (s->trns)
        png_chunk(b, "tRNS", s->trns, s->trns_n);
}

/* A PNG from packed pixel bytes (rows of width * channels * depth / 8 bytes, depth >= 8), with
 * filter type 0, Adam7-interlaced when the spec says so. */
static void png_build(buf_t *b, const png_spec_t *s, const uint8_t *pixels)
{
    const size_t bpp = png_channels(s->color) * s->depth / 8;
    const size_t rowbytes = s->width * bpp;
    buf_t raw = {0};
    static const int sx[7] = {0, 4, 0, 2, 0, 1, 0}, sy[7] = {0, 0, 4, 0, 2, 0, 1};
    static const int dx[7] = {8, 8, 4, 4, 2, 2, 1}, dy[7] = {8, 8, 8, 4, 4, 2, 2};
    const uint8_t zero = 0;
    if (!s->interlace) {
        for (uint32_t y = 0; y < s->height; y++) {
            buf_put(&raw, &zero, 1);
            buf_put(&raw, pixels + y * rowbytes, rowbytes);
        }
    } else {
        for (int p = 0; p < 7; p++) {
            if ((uint32_t)sx[p] >= s->width)
                continue;
            for (uint32_t y = (uint32_t)sy[p]; y < s->height; y += (uint32_t)dy[p]) {
                buf_put(&raw, &zero, 1);
                for (uint32_t x = (uint32_t)sx[p]; x < s->width; x += (uint32_t)dx[p])
                    buf_put(&raw, pixels + y * rowbytes + x * bpp, bpp);
            }
        }
    }
    png_header(b, s);
    buf_t z = {0};
    zlib_stored(&z, raw.p, raw.n);
    png_chunk(b, "IDAT", z.p, z.n);
    png_chunk(b, "IEND", NULL, 0);
    free(z.p);
    free(raw.p);
}

/* ---- group state: a scratch folder ------------------------------------------------------- */

static char scratch[64];

static int remove_entry(const char *path, const struct stat *sb, int flag, struct FTW *ftw)
{
    (void)sb;
    (void)flag;
    (void)ftw;
    return remove(path);
}

static int group_setup(void **state)
{
    (void)state;
    snprintf(scratch, sizeof scratch, "/tmp/rigcal-imageio-XXXXXX");
    return mkdtemp(scratch) ? 0 : -1;
}

static int group_teardown(void **state)
{
    (void)state;
    chmod(scratch, 0700);
    return nftw(scratch, remove_entry, 16, FTW_DEPTH | FTW_PHYS);
}

/* A fresh empty folder under the scratch folder. */
static void fresh_dir(char *out, size_t n, const char *name)
{
    snprintf(out, n, "%s/%s", scratch, name);
    assert_int_equal(mkdir(out, 0755), 0);
}

static int count_entries(const char *dir)
{
    DIR *d = opendir(dir);
    assert_non_null(d);
    int n = 0;
    struct dirent *e;
    while ((e = readdir(d)))
        if (strcmp(e->d_name, ".") != 0 && strcmp(e->d_name, "..") != 0)
            n++;
    closedir(d);
    return n;
}

/* ---- round trips ------------------------------------------------------------------------ */

static void round_trip(rigcal_image_format_t format, int32_t bits, int png)
{
    rigcal_image_t in, out;
    void *storage;
    random_image(&in, &storage, 37, 23, format, bits);
    void *file;
    size_t size;
    char msg[256];
    rigcal_status_t st = png ? rigcal_imageio_encode_png(&file, &size, &in, msg, sizeof msg)
                             : rigcal_imageio_encode_pgm(&file, &size, &in, msg, sizeof msg);
    assert_int_equal(st, RIGCAL_STATUS_OK);
    assert_string_equal(msg, "");
    assert_int_equal(rigcal_imageio_detect(file, size),
                     png ? RIGCAL_IMAGEIO_PNG : RIGCAL_IMAGEIO_PNM);
    assert_int_equal(rigcal_imageio_decode(&out, file, size, NULL, msg, sizeof msg),
                     RIGCAL_STATUS_OK);
    assert_string_equal(msg, "");
    assert_same_pixels(&in, &out);
    assert_int_equal(out.stride_bytes, (size_t)out.width * rigcal_image_format_bytes(out.format));
    rigcal_image_free(&out);

    /* The same through files. */
    char path[128];
    snprintf(path, sizeof path, "%s/rt-%d-%d.%s", scratch, (int)format, bits, png ? "png" : "pgm");
    st = png ? rigcal_imageio_write_png(path, &in, msg, sizeof msg)
             : rigcal_imageio_write_pgm(path, &in, msg, sizeof msg);
    assert_int_equal(st, RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_imageio_read(&out, path, NULL, msg, sizeof msg), RIGCAL_STATUS_OK);
    assert_same_pixels(&in, &out);
    rigcal_image_free(&out);
    free(file);
    free(storage);
}

static void test_imageio_pgm8_round_trip(void **state)
{
    (void)state;
    round_trip(RIGCAL_IMAGE_GREY8, 8, 0);
}

static void test_imageio_pgm16_round_trip(void **state)
{
    (void)state;
    round_trip(RIGCAL_IMAGE_GREY16, 16, 0);
    round_trip(RIGCAL_IMAGE_GREY16, 12, 0);
    round_trip(RIGCAL_IMAGE_GREY16, 10, 0);
    round_trip(RIGCAL_IMAGE_GREY16, 9, 0);
}

static void test_imageio_png8_round_trip(void **state)
{
    (void)state;
    round_trip(RIGCAL_IMAGE_GREY8, 8, 1);
}

static void test_imageio_png16_round_trip(void **state)
{
    (void)state;
    round_trip(RIGCAL_IMAGE_GREY16, 16, 1);
    round_trip(RIGCAL_IMAGE_GREY16, 12, 1);
    round_trip(RIGCAL_IMAGE_GREY16, 10, 1);
    round_trip(RIGCAL_IMAGE_GREY16, 9, 1);
}

/* The PGM header says what it should: maxval 2^bits - 1, big-endian samples. */
static void test_imageio_pgm16_file_layout(void **state)
{
    (void)state;
    uint16_t px[2] = {0x0123, 0x03ff};
    rigcal_image_t img;
    assert_int_equal(rigcal_image_wrap(&img, px, 2, 1, 4, RIGCAL_IMAGE_GREY16, 10),
                     RIGCAL_STATUS_OK);
    void *file;
    size_t size;
    assert_int_equal(rigcal_imageio_encode_pgm(&file, &size, &img, NULL, 0), RIGCAL_STATUS_OK);
    const char want[] = "P5\n2 1\n1023\n\x01\x23\x03\xff";
    assert_int_equal(size, sizeof want - 1);
    assert_memory_equal(file, want, size);
    free(file);
}

/* GREY16 with <= 8 bits is 1-byte PGM (Netpbm's rule) and reads back as full-scale GREY8. */
static void test_imageio_pgm16_few_bits_reads_as_grey8(void **state)
{
    (void)state;
    uint16_t px[3] = {0, 7, 15};
    rigcal_image_t img, out;
    assert_int_equal(rigcal_image_wrap(&img, px, 3, 1, 6, RIGCAL_IMAGE_GREY16, 4),
                     RIGCAL_STATUS_OK);
    void *file;
    size_t size;
    assert_int_equal(rigcal_imageio_encode_pgm(&file, &size, &img, NULL, 0), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_imageio_decode(&out, file, size, NULL, NULL, 0), RIGCAL_STATUS_OK);
    assert_int_equal(out.format, RIGCAL_IMAGE_GREY8);
    assert_int_equal(pixel(&out, 0, 0), 0);
    assert_int_equal(pixel(&out, 1, 0), 119); /* round(7 * 255 / 15) */
    assert_int_equal(pixel(&out, 2, 0), 255);
    rigcal_image_free(&out);
    free(file);
}

static void test_imageio_pgm_maxval_bits_and_rescale(void **state)
{
    (void)state;
    buf_t b = {0};
    buf_printf(&b, "P5 3 1 15\n");
    const uint8_t s[3] = {0, 1, 15};
    buf_put(&b, s, 3);
    rigcal_image_t out;
    assert_int_equal(decode(&out, &b, NULL, 0), RIGCAL_STATUS_OK);
    assert_int_equal(out.format, RIGCAL_IMAGE_GREY8);
    assert_int_equal(pixel(&out, 1, 0), 17);
    assert_int_equal(pixel(&out, 2, 0), 255);
    rigcal_image_free(&out);
    free(b.p);

    /* 16-bit maxval 1000: not rescaled, 10 significant bits. */
    b = (buf_t){0};
    buf_printf(&b, "P5 2 1 1000\n");
    const uint8_t w[4] = {0x03, 0xe8, 0x00, 0x2a};
    buf_put(&b, w, 4);
    assert_int_equal(decode(&out, &b, NULL, 0), RIGCAL_STATUS_OK);
    assert_int_equal(out.format, RIGCAL_IMAGE_GREY16);
    assert_int_equal(out.bits, 10);
    assert_int_equal(pixel(&out, 0, 0), 1000);
    assert_int_equal(pixel(&out, 1, 0), 42);
    rigcal_image_free(&out);
    free(b.p);
}

/* ---- colour to luma --------------------------------------------------------------------- */

static const uint8_t colours[][3] = {
    {255, 0, 0}, {0, 255, 0},   {0, 0, 255},     {200, 100, 50}, {1, 2, 3},     {255, 255, 255},
    {0, 0, 0},   {17, 240, 99}, {128, 128, 128}, {3, 250, 1},    {90, 10, 200}, {66, 66, 67}};
#define N_COLOURS (sizeof colours / sizeof colours[0])

static void assert_luma_row(const rigcal_image_t *out, int wide)
{
    assert_int_equal(out->width, (int32_t)N_COLOURS);
    assert_int_equal(out->height, 1);
    for (size_t i = 0; i < N_COLOURS; i++) {
        uint32_t k = wide ? 257u : 1u;
        uint32_t want = expected_luma(colours[i][0] * k, colours[i][1] * k, colours[i][2] * k);
        assert_int_equal(pixel(out, (int32_t)i, 0), want);
    }
}

static void test_imageio_ppm_colour_to_luma(void **state)
{
    (void)state;
    rigcal_image_t out;
    buf_t b = {0};
    buf_printf(&b, "P6\n%zu 1\n255\n", N_COLOURS);
    buf_put(&b, colours, sizeof colours);
    assert_int_equal(decode(&out, &b, NULL, 0), RIGCAL_STATUS_OK);
    assert_int_equal(out.format, RIGCAL_IMAGE_GREY8);
    assert_luma_row(&out, 0);
    /* Pure primaries give the BT.601 weights themselves. */
    assert_int_equal(pixel(&out, 0, 0), 76);  /* 0.299 * 255 = 76.2 */
    assert_int_equal(pixel(&out, 1, 0), 150); /* 0.587 * 255 = 149.7 */
    assert_int_equal(pixel(&out, 2, 0), 29);  /* 0.114 * 255 = 29.1 */
    rigcal_image_free(&out);
    free(b.p);

    b = (buf_t){0};
    buf_printf(&b, "P3 %zu 1 255\n", N_COLOURS);
    for (size_t i = 0; i < N_COLOURS; i++)
        buf_printf(&b, "%d %d %d\n", colours[i][0], colours[i][1], colours[i][2]);
    assert_int_equal(decode(&out, &b, NULL, 0), RIGCAL_STATUS_OK);
    assert_luma_row(&out, 0);
    rigcal_image_free(&out);
    free(b.p);

    b = (buf_t){0};
    buf_printf(&b, "P6 %zu 1 65535\n", N_COLOURS);
    for (size_t i = 0; i < N_COLOURS; i++)
        for (int c = 0; c < 3; c++) {
            uint8_t v[2] = {colours[i][c], colours[i][c]}; /* v * 257, big-endian */
            buf_put(&b, v, 2);
        }
    assert_int_equal(decode(&out, &b, NULL, 0), RIGCAL_STATUS_OK);
    assert_int_equal(out.format, RIGCAL_IMAGE_GREY16);
    assert_int_equal(out.bits, 16);
    assert_luma_row(&out, 1);
    rigcal_image_free(&out);
    free(b.p);
}

static void decode_png_spec(rigcal_image_t *out, const png_spec_t *s, const uint8_t *pixels)
{
    buf_t b = {0};
    png_build(&b, s, pixels);
    char msg[256];
    rigcal_status_t st = decode(out, &b, msg, sizeof msg);
    if (st != RIGCAL_STATUS_OK)
        fail_msg("PNG colour %d depth %d: %s", s->color, s->depth, msg);
    free(b.p);
}

static void test_imageio_png_colour_to_luma(void **state)
{
    (void)state;
    rigcal_image_t out;
    uint8_t px[N_COLOURS * 8];
    png_spec_t s = {.width = N_COLOURS, .height = 1, .depth = 8, .color = 2, .gamma = 1};

    /* RGB 8 (a gAMA chunk must not change the stored values used). */
    memcpy(px, colours, sizeof colours);
    decode_png_spec(&out, &s, px);
    assert_int_equal(out.format, RIGCAL_IMAGE_GREY8);
    assert_luma_row(&out, 0);
    rigcal_image_free(&out);

    /* RGBA 8: alpha dropped. */
    s.color = 6;
    for (size_t i = 0; i < N_COLOURS; i++) {
        memcpy(px + 4 * i, colours[i], 3);
        px[4 * i + 3] = (uint8_t)(i * 20);
    }
    decode_png_spec(&out, &s, px);
    assert_luma_row(&out, 0);
    rigcal_image_free(&out);

    /* RGB 16. */
    s.color = 2;
    s.depth = 16;
    for (size_t i = 0; i < N_COLOURS; i++)
        for (int c = 0; c < 3; c++)
            px[6 * i + 2 * (size_t)c] = px[6 * i + 2 * (size_t)c + 1] = colours[i][c];
    decode_png_spec(&out, &s, px);
    assert_int_equal(out.format, RIGCAL_IMAGE_GREY16);
    assert_int_equal(out.bits, 16);
    assert_luma_row(&out, 1);
    rigcal_image_free(&out);

    /* Palette with transparency: looked up, alpha dropped. */
    s = (png_spec_t){.width = N_COLOURS, .height = 1, .depth = 8, .color = 3};
    s.plte = &colours[0][0];
    s.plte_n = N_COLOURS;
    const uint8_t trns[2] = {0, 10};
    s.trns = trns;
    s.trns_n = 2;
    for (size_t i = 0; i < N_COLOURS; i++)
        px[i] = (uint8_t)i;
    decode_png_spec(&out, &s, px);
    assert_int_equal(out.format, RIGCAL_IMAGE_GREY8);
    assert_luma_row(&out, 0);
    rigcal_image_free(&out);

    /* Grey + alpha: the grey. */
    s = (png_spec_t){.width = 3, .height = 1, .depth = 8, .color = 4};
    const uint8_t ga[6] = {10, 255, 20, 0, 250, 7};
    decode_png_spec(&out, &s, ga);
    assert_int_equal(pixel(&out, 0, 0), 10);
    assert_int_equal(pixel(&out, 1, 0), 20);
    assert_int_equal(pixel(&out, 2, 0), 250);
    rigcal_image_free(&out);
}

/* Interlaced colour takes another path (whole RGB image kept): it must give the same pixels. */
static void test_imageio_png_adam7_matches_progressive(void **state)
{
    (void)state;
    enum { W = 11, H = 9 };
    uint8_t px[W * H * 6];
    for (size_t i = 0; i < sizeof px; i++)
        px[i] = (uint8_t)lcg();
    for (uint8_t depth = 8; depth <= 16; depth += 8) {
        for (uint8_t color = 0; color <= 2; color += 2) {
            png_spec_t s = {.width = W, .height = H, .depth = depth, .color = color};
            rigcal_image_t flat, adam7;
            decode_png_spec(&flat, &s, px);
            s.interlace = 1;
            decode_png_spec(&adam7, &s, px);
            assert_same_pixels(&flat, &adam7);
            if (color == 2 && depth == 8)
                assert_int_equal(pixel(&adam7, 4, 3),
                                 expected_luma(px[(3 * W + 4) * 3], px[(3 * W + 4) * 3 + 1],
                                               px[(3 * W + 4) * 3 + 2]));
            rigcal_image_free(&flat);
            rigcal_image_free(&adam7);
        }
    }
}

static void test_imageio_png_sbit_gives_bits(void **state)
{
    (void)state;
    /* 10-bit samples scaled to 16 bits by bit replication (PNG's rule), sBIT 10. */
    const uint16_t v10[3] = {0, 0x155, 0x3ff};
    uint8_t px[6];
    for (int i = 0; i < 3; i++) {
        uint16_t s16 = (uint16_t)(v10[i] << 6 | v10[i] >> 4);
        px[2 * i] = (uint8_t)(s16 >> 8);
        px[2 * i + 1] = (uint8_t)s16;
    }
    png_spec_t s = {.width = 3, .height = 1, .depth = 16, .color = 0, .sbit = 10};
    rigcal_image_t out;
    decode_png_spec(&out, &s, px);
    assert_int_equal(out.format, RIGCAL_IMAGE_GREY16);
    assert_int_equal(out.bits, 10);
    for (int i = 0; i < 3; i++)
        assert_int_equal(pixel(&out, i, 0), v10[i]);
    rigcal_image_free(&out);
}

static void test_imageio_jpeg_colour_to_luma(void **state)
{
    (void)state;
    rigcal_image_t out;
    char msg[256];
    assert_int_equal(
        rigcal_imageio_read(&out, CORPUS "/jpeg/uniform_200_100_50.jpg", NULL, msg, sizeof msg),
        RIGCAL_STATUS_OK);
    assert_int_equal(out.format, RIGCAL_IMAGE_GREY8);
    assert_int_equal(out.width, 16);
    assert_int_equal(out.height, 16);
    const int want = (int)expected_luma(200, 100, 50); /* 124 */
    for (int32_t y = 0; y < out.height; y++)
        for (int32_t x = 0; x < out.width; x++) {
            int v = (int)pixel(&out, x, y);
            assert_true(v >= want - 1 && v <= want + 1); /* quantisation of a quality-100 file */
        }
    rigcal_image_free(&out);
}

/* ---- corpus, magic bytes ---------------------------------------------------------------- */

typedef void (*file_fn)(const char *path, const buf_t *content);

static int for_each_file(const char *dir, file_fn fn)
{
    DIR *d = opendir(dir);
    if (!d)
        return 0;
    int n = 0;
    struct dirent *e;
    while ((e = readdir(d))) {
        if (e->d_name[0] == '.')
            continue;
        char path[512];
        snprintf(path, sizeof path, "%s/%s", dir, e->d_name);
        buf_t b = {0};
        assert_int_equal(load_file(path, &b), 0);
        fn(path, &b);
        free(b.p);
        n++;
    }
    closedir(d);
    return n;
}

static void corpus_decodes(const char *path, const buf_t *b)
{
    (void)b;
    rigcal_image_t out;
    char msg[256];
    rigcal_status_t st = rigcal_imageio_read(&out, path, NULL, msg, sizeof msg);
    if (st != RIGCAL_STATUS_OK)
        fail_msg("%s", msg);
    assert_int_equal(rigcal_image_check(&out), RIGCAL_STATUS_OK);
    rigcal_image_free(&out);
}

static void test_imageio_corpus_decodes(void **state)
{
    (void)state;
    assert_true(for_each_file(CORPUS "/pnm", corpus_decodes) >= 6);
    assert_true(for_each_file(CORPUS "/png", corpus_decodes) >= 10);
    assert_true(for_each_file(CORPUS "/jpeg", corpus_decodes) >= 5);
}

static void test_imageio_format_by_magic_not_extension(void **state)
{
    (void)state;
    buf_t png = {0};
    assert_int_equal(load_file(CORPUS "/png/rgb8.png", &png), 0);
    char path[128];
    snprintf(path, sizeof path, "%s/really-a-png.jpg", scratch);
    save_file(path, png.p, png.n);
    rigcal_image_t out;
    assert_int_equal(rigcal_imageio_read(&out, path, NULL, NULL, 0), RIGCAL_STATUS_OK);
    rigcal_image_free(&out);
    assert_int_equal(rigcal_imageio_detect(png.p, png.n), RIGCAL_IMAGEIO_PNG);
    assert_int_equal(rigcal_imageio_detect("P5", 2), RIGCAL_IMAGEIO_PNM);
    assert_int_equal(rigcal_imageio_detect("\xff\xd8\xff", 3), RIGCAL_IMAGEIO_JPEG);
    assert_int_equal(rigcal_imageio_detect("P4", 2), RIGCAL_IMAGEIO_UNKNOWN);
    assert_int_equal(rigcal_imageio_detect(png.p, 7), RIGCAL_IMAGEIO_UNKNOWN);
    assert_int_equal(rigcal_imageio_detect(NULL, 0), RIGCAL_IMAGEIO_UNKNOWN);
    assert_string_equal(rigcal_imageio_format_name(RIGCAL_IMAGEIO_JPEG), "JPEG");
    assert_string_equal(rigcal_imageio_format_name((rigcal_imageio_format_t)99), "unknown");
    free(png.p);
}

/* ---- rejections: PNM -------------------------------------------------------------------- */

static void test_imageio_reject_truncated_pgm(void **state)
{
    (void)state;
    buf_t b = {0};
    buf_printf(&b, "P5\n1024 768\n255\n");
    uint8_t zeros[1000] = {0};
    buf_put(&b, zeros, sizeof zeros);
    expect_reject(&b, RIGCAL_STATUS_FORMAT,
                  "truncated PGM: expected 786432 bytes of pixels, got 1000");
    free(b.p);
    b = (buf_t){0};
    buf_printf(&b, "P2 3 1 255\n1 2");
    expect_reject(&b, RIGCAL_STATUS_FORMAT, "truncated PGM");
    free(b.p);
}

static void test_imageio_reject_pgm_bad_maxval(void **state)
{
    (void)state;
    buf_t b = {0};
    buf_printf(&b, "P5 1 1 0\n\x01");
    expect_reject(&b, RIGCAL_STATUS_FORMAT, "PGM maxval 0 out of range");
    free(b.p);
    b = (buf_t){0};
    buf_printf(&b, "P6 1 1 65536\n123456");
    expect_reject(&b, RIGCAL_STATUS_FORMAT, "PPM maxval 65536 out of range");
    free(b.p);
}

static void test_imageio_reject_pnm_sample_above_maxval(void **state)
{
    (void)state;
    buf_t b = {0};
    buf_printf(&b, "P2 2 1 100\n50 101\n");
    expect_reject(&b, RIGCAL_STATUS_FORMAT, "above maxval 100");
    free(b.p);
    b = (buf_t){0};
    buf_printf(&b, "P5 1 1 1000\n");
    buf_put(&b, "\x03\xe9", 2);
    expect_reject(&b, RIGCAL_STATUS_FORMAT, "above maxval 1000");
    free(b.p);
}

static void test_imageio_reject_oversize_pnm(void **state)
{
    (void)state;
    buf_t b = {0};
    buf_printf(&b, "P5\n100000 100000\n255\n");
    expect_reject(&b, RIGCAL_STATUS_RANGE, "image 100000x100000 exceeds 2^28 pixels");
    free(b.p);
    /* Would overflow 32-bit arithmetic. */
    b = (buf_t){0};
    buf_printf(&b, "P6 4294967297 4294967297 255\n");
    expect_reject(&b, RIGCAL_STATUS_RANGE, "side longer than 2^24");
    free(b.p);
    b = (buf_t){0};
    buf_printf(&b, "P2 99999999999999999999999 1 255\n");
    expect_reject(&b, RIGCAL_STATUS_RANGE, NULL);
    free(b.p);
    /* Within the limits but a tiny plain file: rejected before allocating 2^28 pixels. */
    b = (buf_t){0};
    buf_printf(&b, "P2 16384 16384 255\n1 2 3\n");
    expect_reject(&b, RIGCAL_STATUS_FORMAT, "truncated PGM");
    free(b.p);
}

static void test_imageio_reject_pnm_zero_size(void **state)
{
    (void)state;
    buf_t b = {0};
    buf_printf(&b, "P5 0 10 255\n");
    expect_reject(&b, RIGCAL_STATUS_FORMAT, "no pixels");
    free(b.p);
}

static void test_imageio_reject_pnm_malformed_header(void **state)
{
    (void)state;
    static const char *const bad[] = {"P5",
                                      "P5 ",
                                      "P5 12",
                                      "P5 12 x 255\n",
                                      "P512 12 255\n",
                                      "P5 -1 2 255\n",
                                      "P5 2 2 255x1234",
                                      "P4 1 1\n\x01"};
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        buf_t b = {0};
        buf_put(&b, bad[i], strlen(bad[i]));
        expect_reject(&b, RIGCAL_STATUS_FORMAT, NULL);
        free(b.p);
    }
}

static void test_imageio_reject_pnm_trailing_garbage(void **state)
{
    (void)state;
    buf_t b = {0};
    buf_printf(&b, "P5 2 1 255\n\x10\x20junk");
    expect_reject(&b, RIGCAL_STATUS_FORMAT, "trailing data after PGM raster: 4 bytes");
    free(b.p);
    b = (buf_t){0};
    buf_printf(&b, "P3 1 1 255\n1 2 3 4\n");
    expect_reject(&b, RIGCAL_STATUS_FORMAT, "trailing data after PPM raster");
    free(b.p);
}

static void test_imageio_reject_concatenated_pnm(void **state)
{
    (void)state;
    buf_t b = {0};
    buf_printf(&b, "P5 2 1 255\n\x10\x20\nP5 2 1 255\n\x30\x40");
    expect_reject(&b, RIGCAL_STATUS_FORMAT, "a second image");
    free(b.p);
}

static void test_imageio_accept_pnm_trailing_whitespace(void **state)
{
    (void)state;
    rigcal_image_t out;
    buf_t b = {0};
    buf_printf(&b, "P5 2 1 255\n\x10\x20\n \t\r\n");
    assert_int_equal(decode(&out, &b, NULL, 0), RIGCAL_STATUS_OK);
    assert_int_equal(pixel(&out, 1, 0), 0x20);
    rigcal_image_free(&out);
    free(b.p);
    b = (buf_t){0};
    buf_printf(&b, "P2 2 1 255 # header\n7 # in the raster\n8\n# at the end\n");
    assert_int_equal(decode(&out, &b, NULL, 0), RIGCAL_STATUS_OK);
    assert_int_equal(pixel(&out, 0, 0), 7);
    assert_int_equal(pixel(&out, 1, 0), 8);
    rigcal_image_free(&out);
    free(b.p);
    /* A comment before the single whitespace that ends a binary header. */
    b = (buf_t){0};
    buf_printf(&b, "P5 1 1 255# note\n\x41");
    assert_int_equal(decode(&out, &b, NULL, 0), RIGCAL_STATUS_OK);
    assert_int_equal(pixel(&out, 0, 0), 0x41);
    rigcal_image_free(&out);
    free(b.p);
}

/* ---- rejections: PNG -------------------------------------------------------------------- */

static void small_png(buf_t *b)
{
    const uint8_t px[6] = {1, 2, 3, 4, 5, 6};
    png_spec_t s = {.width = 3, .height = 2, .depth = 8, .color = 0};
    png_build(b, &s, px);
}

static void test_imageio_reject_png_trailing_data(void **state)
{
    (void)state;
    buf_t b = {0};
    small_png(&b);
    rigcal_image_t out;
    assert_int_equal(decode(&out, &b, NULL, 0), RIGCAL_STATUS_OK);
    rigcal_image_free(&out);
    buf_put(&b, "\0", 1);
    expect_reject(&b, RIGCAL_STATUS_FORMAT, "trailing data after PNG IEND: 1 bytes");
    free(b.p);
}

static void test_imageio_reject_png_bad_crc(void **state)
{
    (void)state;
    /* Critical chunk (IDAT): its CRC is the 4 bytes before IEND's 12. */
    buf_t b = {0};
    small_png(&b);
    b.p[b.n - 13] ^= 0x01;
    expect_reject(&b, RIGCAL_STATUS_FORMAT, "CRC");
    free(b.p);

    /* Ancillary chunk: libpng would only warn and skip it; still a corrupt file. */
    b = (buf_t){0};
    const uint8_t px[1] = {9};
    png_spec_t s = {.width = 1, .height = 1, .depth = 8, .color = 0, .gamma = 1};
    png_build(&b, &s, px);
    b.p[8 + 25 + 4 + 4 + 4] ^= 0x01; /* gAMA follows the signature and IHDR; flip its CRC */
    expect_reject(&b, RIGCAL_STATUS_FORMAT, "CRC");
    free(b.p);
}

static void test_imageio_reject_oversize_png(void **state)
{
    (void)state;
    buf_t b = {0};
    png_spec_t s = {.width = 100000, .height = 100000, .depth = 8, .color = 0};
    png_header(&b, &s);
    png_chunk(&b, "IEND", NULL, 0);
    expect_reject(&b, RIGCAL_STATUS_RANGE, "image 100000x100000 exceeds 2^28 pixels");
    free(b.p);
    b = (buf_t){0};
    s.width = 1u << 25;
    s.height = 1;
    png_header(&b, &s);
    expect_reject(&b, RIGCAL_STATUS_RANGE, "side longer than 2^24");
    free(b.p);
}

static void test_imageio_reject_png_extra_image_data(void **state)
{
    (void)state;
    /* One more scanline than the header declares: libpng's "benign" error. */
    const uint8_t px[9] = {1, 2, 3, 4, 5, 6, 7, 8, 9};
    png_spec_t big = {.width = 3, .height = 3, .depth = 8, .color = 0};
    buf_t full = {0};
    png_build(&full, &big, px);
    /* Rewrite the IHDR height to 2 (and its CRC). */
    full.p[8 + 8 + 7] = 2;
    uint32_t crc = crc32_of(full.p + 12, 17);
    full.p[29] = (uint8_t)(crc >> 24);
    full.p[30] = (uint8_t)(crc >> 16);
    full.p[31] = (uint8_t)(crc >> 8);
    full.p[32] = (uint8_t)crc;
    expect_reject(&full, RIGCAL_STATUS_FORMAT, "Too much image data");
    free(full.p);
}

static void test_imageio_reject_png_unknown_critical_chunk(void **state)
{
    (void)state;
    buf_t b = {0};
    png_spec_t s = {.width = 1, .height = 1, .depth = 8, .color = 0};
    png_header(&b, &s);
    png_chunk(&b, "XYZW", "abc", 3);
    expect_reject(&b, RIGCAL_STATUS_FORMAT, "unhandled critical chunk");
    free(b.p);
}

/* ---- rejections: JPEG ------------------------------------------------------------------- */

static void load_jpeg(buf_t *b)
{
    assert_int_equal(load_file(CORPUS "/jpeg/grey.jpg", b), 0);
    assert_true(b->n > 4 && b->p[b->n - 2] == 0xff && b->p[b->n - 1] == 0xd9);
}

static void test_imageio_reject_jpeg_trailing_data(void **state)
{
    (void)state;
    buf_t b = {0};
    load_jpeg(&b);
    buf_put(&b, "\xff\xd8\xff\xe0 second", 11);
    expect_reject(&b, RIGCAL_STATUS_FORMAT, "trailing data after JPEG EOI: 11 bytes");
    free(b.p);
}

static void test_imageio_accept_jpeg_padding(void **state)
{
    (void)state;
    buf_t b = {0};
    load_jpeg(&b);
    uint8_t pad[300];
    memset(pad, 0, 200);
    memset(pad + 200, 0xff, 100);
    buf_put(&b, pad, sizeof pad);
    rigcal_image_t out;
    char msg[256];
    assert_int_equal(decode(&out, &b, msg, sizeof msg), RIGCAL_STATUS_OK);
    assert_string_equal(msg, "");
    rigcal_image_free(&out);
    free(b.p);
}

static void test_imageio_reject_corrupt_jpeg(void **state)
{
    (void)state;
    /* Junk between the entropy-coded data and EOI: libjpeg warns "Corrupt JPEG data". */
    buf_t b = {0};
    load_jpeg(&b);
    buf_t c = {0};
    buf_put(&c, b.p, b.n - 2);
    buf_put(&c, "\x12\x34\x56", 3);
    buf_put(&c, "\xff\xd9", 2);
    expect_reject(&c, RIGCAL_STATUS_FORMAT, "Corrupt JPEG data");
    free(c.p);
    free(b.p);
}

static void test_imageio_reject_oversize_jpeg(void **state)
{
    (void)state;
    buf_t b = {0};
    load_jpeg(&b);
    size_t sof = 0;
    for (size_t i = 2; i + 9 < b.n; i++)
        if (b.p[i] == 0xff && b.p[i + 1] == 0xc0) {
            sof = i;
            break;
        }
    assert_true(sof > 0);
    b.p[sof + 5] = 0xff; /* height 65500 */
    b.p[sof + 6] = 0xdc;
    b.p[sof + 7] = 0xff; /* width 65500 */
    b.p[sof + 8] = 0xdc;
    expect_reject(&b, RIGCAL_STATUS_RANGE, "image 65500x65500 exceeds 2^28 pixels");
    free(b.p);
}

static void test_imageio_reject_unknown_or_empty(void **state)
{
    (void)state;
    buf_t b = {0};
    buf_put(&b, "GIF89a....", 10);
    expect_reject(&b, RIGCAL_STATUS_FORMAT, "unknown image format");
    b.n = 0;
    expect_reject(&b, RIGCAL_STATUS_FORMAT, "unknown image format");
    free(b.p);
    /* The explicit decoders on the wrong data. */
    rigcal_image_t out;
    char msg[128];
    assert_int_equal(rigcal_imageio_decode_png(&out, "P5 1 1 255\n\x01", 12, NULL, msg, sizeof msg),
                     RIGCAL_STATUS_FORMAT);
    assert_failed_cleanly(RIGCAL_STATUS_FORMAT, &out, msg);
    assert_int_equal(
        rigcal_imageio_decode_jpeg(&out, "P5 1 1 255\n\x01", 12, NULL, msg, sizeof msg),
        RIGCAL_STATUS_FORMAT);
    assert_failed_cleanly(RIGCAL_STATUS_FORMAT, &out, msg);
    assert_int_equal(rigcal_imageio_decode_jpeg(&out, "", 0, NULL, msg, sizeof msg),
                     RIGCAL_STATUS_FORMAT);
    assert_int_equal(rigcal_imageio_decode_pnm(&out, "\x89PNG", 4, NULL, msg, sizeof msg),
                     RIGCAL_STATUS_FORMAT);
}

/* ---- truncation at every offset --------------------------------------------------------- */

/* Where the last token of a plain PNM starts: cuts at or after it may still parse (a shorter
 * last number), which the format cannot reveal. */
static size_t plain_pnm_safe_prefix(const buf_t *b)
{
    if (b->n < 2 || b->p[0] != 'P' || (b->p[1] != '2' && b->p[1] != '3'))
        return b->n;
    size_t i = b->n;
    while (i > 0 && (b->p[i - 1] == ' ' || b->p[i - 1] == '\n' || b->p[i - 1] == '\r' ||
                     b->p[i - 1] == '\t'))
        i--;
    while (i > 0 && b->p[i - 1] >= '0' && b->p[i - 1] <= '9')
        i--;
    return i + 1;
}

static void truncations_fail(const char *path, const buf_t *b)
{
    size_t limit = plain_pnm_safe_prefix(b);
    for (size_t len = 0; len < limit; len++) {
        rigcal_image_t out;
        char msg[256] = "unset";
        rigcal_status_t st = rigcal_imageio_decode(&out, b->p, len, NULL, msg, sizeof msg);
        if (st == RIGCAL_STATUS_OK)
            fail_msg("%s cut to %zu of %zu bytes decoded as OK", path, len, b->n);
        assert_failed_cleanly(st, &out, msg);
        assert_true(st == RIGCAL_STATUS_FORMAT);
    }
}

static void test_imageio_truncations_fail_cleanly(void **state)
{
    (void)state;
    assert_true(for_each_file(CORPUS "/pnm", truncations_fail) > 0);
    assert_true(for_each_file(CORPUS "/png", truncations_fail) > 0);
    assert_true(for_each_file(CORPUS "/jpeg", truncations_fail) > 0);
    /* And our own encoders' output. */
    rigcal_image_t in;
    void *storage, *file;
    size_t size;
    random_image(&in, &storage, 13, 7, RIGCAL_IMAGE_GREY16, 12);
    for (int png = 0; png < 2; png++) {
        if (png)
            assert_int_equal(rigcal_imageio_encode_png(&file, &size, &in, NULL, 0),
                             RIGCAL_STATUS_OK);
        else
            assert_int_equal(rigcal_imageio_encode_pgm(&file, &size, &in, NULL, 0),
                             RIGCAL_STATUS_OK);
        buf_t b = {file, size, size};
        truncations_fail(png ? "encoded PNG" : "encoded PGM", &b);
        free(file);
    }
    free(storage);
    /* Through a file, the message names it. */
    buf_t jpg = {0};
    load_jpeg(&jpg);
    char path[128], msg[256];
    snprintf(path, sizeof path, "%s/cut.jpg", scratch);
    save_file(path, jpg.p, jpg.n / 2);
    rigcal_image_t out;
    assert_int_equal(rigcal_imageio_read(&out, path, NULL, msg, sizeof msg), RIGCAL_STATUS_FORMAT);
    assert_non_null(strstr(msg, path));
    assert_non_null(strstr(msg, "Premature end of JPEG file"));
    free(jpg.p);
}

/* ---- arguments and messages ------------------------------------------------------------- */

static void test_imageio_null_arguments(void **state)
{
    (void)state;
    rigcal_image_t out;
    char msg[64];
    assert_int_equal(rigcal_imageio_decode(NULL, "P5", 2, NULL, msg, sizeof msg),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_imageio_decode(&out, NULL, 5, NULL, msg, sizeof msg),
                     RIGCAL_STATUS_INVAL);
    assert_null(out.data);
    assert_int_equal(rigcal_imageio_read(&out, NULL, NULL, msg, sizeof msg), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_imageio_read(NULL, "x", NULL, msg, sizeof msg), RIGCAL_STATUS_INVAL);
    void *file = (void *)1;
    size_t size = 1;
    assert_int_equal(rigcal_imageio_encode_pgm(&file, &size, NULL, msg, sizeof msg),
                     RIGCAL_STATUS_INVAL);
    assert_null(file);
    assert_int_equal(size, 0);
    assert_int_equal(rigcal_imageio_write_pgm(NULL, NULL, msg, sizeof msg), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_file_write_atomic("", "x", 1, msg, sizeof msg), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_file_write_atomic("dir/", "x", 1, msg, sizeof msg),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_file_write_atomic("x", NULL, 1, msg, sizeof msg), RIGCAL_STATUS_INVAL);
    /* No message buffer, or a tiny one, is fine. */
    assert_int_equal(rigcal_imageio_decode(&out, "P5 1 1 0\n", 9, NULL, NULL, 0),
                     RIGCAL_STATUS_FORMAT);
    char tiny[8];
    assert_int_equal(rigcal_imageio_decode(&out, "P5 1 1 0\n", 9, NULL, tiny, sizeof tiny),
                     RIGCAL_STATUS_FORMAT);
    assert_string_equal(tiny, "PGM max");
}

static void test_imageio_reject_inconsistent_image_to_write(void **state)
{
    (void)state;
    uint16_t px[2] = {1023, 1024};
    rigcal_image_t img;
    assert_int_equal(rigcal_image_wrap(&img, px, 2, 1, 4, RIGCAL_IMAGE_GREY16, 10),
                     RIGCAL_STATUS_OK);
    void *file;
    size_t size;
    char msg[128];
    assert_int_equal(rigcal_imageio_encode_png(&file, &size, &img, msg, sizeof msg),
                     RIGCAL_STATUS_INVAL);
    assert_non_null(strstr(msg, "pixel (1, 0) is 1024"));
    img.stride_bytes = 1;
    assert_int_equal(rigcal_imageio_encode_pgm(&file, &size, &img, msg, sizeof msg),
                     RIGCAL_STATUS_INVAL);
}

static void test_imageio_read_errors_name_the_file(void **state)
{
    (void)state;
    rigcal_image_t out;
    char msg[256], path[128];
    snprintf(path, sizeof path, "%s/does-not-exist.pgm", scratch);
    assert_int_equal(rigcal_imageio_read(&out, path, NULL, msg, sizeof msg), RIGCAL_STATUS_IO);
    assert_non_null(strstr(msg, path));
    assert_non_null(strstr(msg, "No such file"));
    assert_null(out.data);
    assert_int_equal(rigcal_imageio_read(&out, scratch, NULL, msg, sizeof msg), RIGCAL_STATUS_IO);
    assert_non_null(strstr(msg, scratch));
}

static void test_imageio_params_max_pixels(void **state)
{
    (void)state;
    rigcal_imageio_params_t params;
    rigcal_imageio_params_init(&params);
    assert_int_equal(params.max_pixels, RIGCAL_IMAGE_MAX_PIXELS);
    const char *const files[] = {CORPUS "/pnm/grey8.pgm", CORPUS "/png/rgb8_adam7.png",
                                 CORPUS "/jpeg/rgb444_prog.jpg"};
    for (size_t i = 0; i < 3; i++) {
        rigcal_image_t out;
        char msg[256];
        params.max_pixels = 34; /* every file above has more */
        rigcal_status_t st = rigcal_imageio_read(&out, files[i], &params, msg, sizeof msg);
        assert_int_equal(st, RIGCAL_STATUS_RANGE);
        assert_failed_cleanly(st, &out, msg);
        assert_non_null(strstr(msg, "exceeds the limit of 34 pixels"));
        params.max_pixels = 1 << 16;
        assert_int_equal(rigcal_imageio_read(&out, files[i], &params, msg, sizeof msg),
                         RIGCAL_STATUS_OK);
        rigcal_image_free(&out);
        params.max_pixels = 0;
        assert_int_equal(rigcal_imageio_read(&out, files[i], &params, msg, sizeof msg),
                         RIGCAL_STATUS_INVAL);
    }
}

/* ---- atomic writes ---------------------------------------------------------------------- */

static void small_image(rigcal_image_t *img, uint8_t *px, int32_t w, int32_t h)
{
    for (int32_t i = 0; i < w * h; i++)
        px[i] = (uint8_t)i;
    assert_int_equal(rigcal_image_wrap(img, px, w, h, (size_t)w, RIGCAL_IMAGE_GREY8, 8),
                     RIGCAL_STATUS_OK);
}

static void test_imageio_write_leaves_no_temp_file(void **state)
{
    (void)state;
    char dir[128], path[192];
    fresh_dir(dir, sizeof dir, "atomic");
    snprintf(path, sizeof path, "%s/frame.pgm", dir);
    uint8_t px[64];
    rigcal_image_t img;
    small_image(&img, px, 8, 8);
    mode_t old_mask = umask(022);
    for (int i = 0; i < 3; i++) {
        px[0] = (uint8_t)i;
        assert_int_equal(rigcal_imageio_write_pgm(path, &img, NULL, 0), RIGCAL_STATUS_OK);
        assert_int_equal(count_entries(dir), 1);
        rigcal_image_t out;
        assert_int_equal(rigcal_imageio_read(&out, path, NULL, NULL, 0), RIGCAL_STATUS_OK);
        assert_int_equal(pixel(&out, 0, 0), i);
        rigcal_image_free(&out);
    }
    umask(old_mask);
    struct stat sb;
    assert_int_equal(stat(path, &sb), 0);
    assert_int_equal(sb.st_mode & 0777, 0644); /* 0666 & ~umask, not mkstemp's 0600 */
    /* A relative path (no folder part) works too. */
    char cwd[256];
    assert_non_null(getcwd(cwd, sizeof cwd));
    assert_int_equal(chdir(dir), 0);
    assert_int_equal(rigcal_imageio_write_png("rel.png", &img, NULL, 0), RIGCAL_STATUS_OK);
    assert_int_equal(chdir(cwd), 0);
    assert_int_equal(count_entries(dir), 2);
}

static void test_imageio_write_into_missing_folder_fails(void **state)
{
    (void)state;
    char dir[128], path[192], msg[256];
    fresh_dir(dir, sizeof dir, "missing");
    snprintf(path, sizeof path, "%s/no/such/folder/x.pgm", dir);
    uint8_t px[4];
    rigcal_image_t img;
    small_image(&img, px, 2, 2);
    assert_int_equal(rigcal_imageio_write_pgm(path, &img, msg, sizeof msg), RIGCAL_STATUS_IO);
    assert_non_null(strstr(msg, "No such file"));
    assert_int_equal(count_entries(dir), 0);
}

static void test_imageio_write_onto_directory_fails(void **state)
{
    (void)state;
    char dir[128], target[192], msg[256];
    fresh_dir(dir, sizeof dir, "ontodir");
    snprintf(target, sizeof target, "%s/taken", dir);
    assert_int_equal(mkdir(target, 0755), 0);
    uint8_t px[4];
    rigcal_image_t img;
    small_image(&img, px, 2, 2);
    /* The temporary file is written and synced; the rename fails; it must be gone. */
    assert_int_equal(rigcal_imageio_write_png(target, &img, msg, sizeof msg), RIGCAL_STATUS_IO);
    assert_non_null(strstr(msg, "rename"));
    assert_int_equal(count_entries(dir), 1);
    struct stat sb;
    assert_int_equal(stat(target, &sb), 0);
    assert_true(S_ISDIR(sb.st_mode));
}

static void test_imageio_write_failure_keeps_existing_file(void **state)
{
    (void)state;
    char dir[128], path[192], msg[256];
    fresh_dir(dir, sizeof dir, "keep");
    snprintf(path, sizeof path, "%s/old.pgm", dir);
    save_file(path, "old content", 11);
    rigcal_image_t img;
    uint8_t px[64 * 64];
    small_image(&img, px, 64, 64);

    /* A file size limit makes the write of the temporary file fail half-way (EFBIG). */
    struct rlimit saved, small;
    assert_int_equal(getrlimit(RLIMIT_FSIZE, &saved), 0);
    small = saved;
    small.rlim_cur = 1000;
    void (*old_handler)(int) = signal(SIGXFSZ, SIG_IGN);
    assert_int_equal(setrlimit(RLIMIT_FSIZE, &small), 0);
    rigcal_status_t st = rigcal_imageio_write_pgm(path, &img, msg, sizeof msg);
    assert_int_equal(setrlimit(RLIMIT_FSIZE, &saved), 0);
    signal(SIGXFSZ, old_handler);
    assert_int_equal(st, RIGCAL_STATUS_IO);
    assert_non_null(strstr(msg, "cannot write"));

    buf_t b = {0};
    assert_int_equal(load_file(path, &b), 0);
    assert_int_equal(b.n, 11);
    assert_memory_equal(b.p, "old content", 11);
    free(b.p);
    assert_int_equal(count_entries(dir), 1);

    /* An image that cannot be encoded never reaches the file either. */
    img.stride_bytes = 0;
    assert_int_equal(rigcal_imageio_write_png(path, &img, msg, sizeof msg), RIGCAL_STATUS_INVAL);
    b = (buf_t){0};
    assert_int_equal(load_file(path, &b), 0);
    assert_memory_equal(b.p, "old content", 11);
    free(b.p);
    assert_int_equal(count_entries(dir), 1);
}

/* Runs the write in a child that is not root when we are (root writes through any mode bits),
 * so the permission check is real. Returns the child's verdict: 0 when the write failed with
 * IO for want of permission. */
static int write_without_permission(const char *path, const rigcal_image_t *img)
{
    pid_t pid = fork();
    assert_true(pid >= 0);
    if (pid == 0) {
        if (geteuid() == 0 && (setgid(65534) != 0 || setuid(65534) != 0))
            _exit(3);
        char msg[256];
        rigcal_status_t st = rigcal_imageio_write_pgm(path, img, msg, sizeof msg);
        _exit(st == RIGCAL_STATUS_IO && strstr(msg, "Permission denied") ? 0 : 1);
    }
    int status;
    assert_int_equal(waitpid(pid, &status, 0), pid);
    assert_true(WIFEXITED(status));
    return WEXITSTATUS(status);
}

static void test_imageio_write_into_unwritable_folder_fails(void **state)
{
    (void)state;
    char dir[128], path[192];
    assert_int_equal(chmod(scratch, 0755), 0);
    fresh_dir(dir, sizeof dir, "readonly");
    snprintf(path, sizeof path, "%s/x.pgm", dir);
    save_file(path, "old", 3);
    assert_int_equal(chmod(path, 0666), 0);
    assert_int_equal(chmod(dir, 0555), 0);
    uint8_t px[4];
    rigcal_image_t img;
    small_image(&img, px, 2, 2);
    int verdict = write_without_permission(path, &img);
    assert_int_equal(chmod(dir, 0755), 0);
    assert_int_equal(chmod(scratch, 0700), 0);
    assert_int_equal(verdict, 0);
    buf_t b = {0};
    assert_int_equal(load_file(path, &b), 0);
    assert_int_equal(b.n, 3);
    assert_memory_equal(b.p, "old", 3);
    free(b.p);
    assert_int_equal(count_entries(dir), 1);
}

/* ---- fuzzer findings -------------------------------------------------------------------- */

/* Inputs the fuzzers flagged (crash, hang, slow or huge unit), kept in tests/unit/imageio_bad/:
 * decoded with the fuzzers' pixel limit (tests/fuzz/fuzz_*.c), each must fail cleanly. */
static void bad_input_fails(const char *path, const buf_t *b)
{
    rigcal_imageio_params_t params;
    rigcal_imageio_params_init(&params);
    params.max_pixels = 1 << 20;
    rigcal_image_t out;
    char msg[256];
    rigcal_status_t st = rigcal_imageio_decode(&out, b->p, b->n, &params, msg, sizeof msg);
    if (st == RIGCAL_STATUS_OK)
        fail_msg("%s decoded as OK", path);
    assert_failed_cleanly(st, &out, msg);
}

static void test_imageio_fuzzer_findings_fail_cleanly(void **state)
{
    (void)state;
    assert_true(for_each_file(BAD_DIR, bad_input_fails) > 0);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_imageio_pgm8_round_trip),
        cmocka_unit_test(test_imageio_pgm16_round_trip),
        cmocka_unit_test(test_imageio_png8_round_trip),
        cmocka_unit_test(test_imageio_png16_round_trip),
        cmocka_unit_test(test_imageio_pgm16_file_layout),
        cmocka_unit_test(test_imageio_pgm16_few_bits_reads_as_grey8),
        cmocka_unit_test(test_imageio_pgm_maxval_bits_and_rescale),
        cmocka_unit_test(test_imageio_ppm_colour_to_luma),
        cmocka_unit_test(test_imageio_png_colour_to_luma),
        cmocka_unit_test(test_imageio_png_adam7_matches_progressive),
        cmocka_unit_test(test_imageio_png_sbit_gives_bits),
        cmocka_unit_test(test_imageio_jpeg_colour_to_luma),
        cmocka_unit_test(test_imageio_corpus_decodes),
        cmocka_unit_test(test_imageio_format_by_magic_not_extension),
        cmocka_unit_test(test_imageio_reject_truncated_pgm),
        cmocka_unit_test(test_imageio_reject_pgm_bad_maxval),
        cmocka_unit_test(test_imageio_reject_pnm_sample_above_maxval),
        cmocka_unit_test(test_imageio_reject_oversize_pnm),
        cmocka_unit_test(test_imageio_reject_pnm_zero_size),
        cmocka_unit_test(test_imageio_reject_pnm_malformed_header),
        cmocka_unit_test(test_imageio_reject_pnm_trailing_garbage),
        cmocka_unit_test(test_imageio_reject_concatenated_pnm),
        cmocka_unit_test(test_imageio_accept_pnm_trailing_whitespace),
        cmocka_unit_test(test_imageio_reject_png_trailing_data),
        cmocka_unit_test(test_imageio_reject_png_bad_crc),
        cmocka_unit_test(test_imageio_reject_oversize_png),
        cmocka_unit_test(test_imageio_reject_png_extra_image_data),
        cmocka_unit_test(test_imageio_reject_png_unknown_critical_chunk),
        cmocka_unit_test(test_imageio_reject_jpeg_trailing_data),
        cmocka_unit_test(test_imageio_accept_jpeg_padding),
        cmocka_unit_test(test_imageio_reject_corrupt_jpeg),
        cmocka_unit_test(test_imageio_reject_oversize_jpeg),
        cmocka_unit_test(test_imageio_reject_unknown_or_empty),
        cmocka_unit_test(test_imageio_truncations_fail_cleanly),
        cmocka_unit_test(test_imageio_null_arguments),
        cmocka_unit_test(test_imageio_reject_inconsistent_image_to_write),
        cmocka_unit_test(test_imageio_read_errors_name_the_file),
        cmocka_unit_test(test_imageio_params_max_pixels),
        cmocka_unit_test(test_imageio_write_leaves_no_temp_file),
        cmocka_unit_test(test_imageio_write_into_missing_folder_fails),
        cmocka_unit_test(test_imageio_write_onto_directory_fails),
        cmocka_unit_test(test_imageio_write_failure_keeps_existing_file),
        cmocka_unit_test(test_imageio_write_into_unwritable_folder_fails),
        cmocka_unit_test(test_imageio_fuzzer_findings_fail_cleanly),
    };
    return cmocka_run_group_tests(tests, group_setup, group_teardown);
}
