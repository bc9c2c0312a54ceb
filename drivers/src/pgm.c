/* SPDX-License-Identifier: MIT */
/* Strict binary PGM (P5) reading and writing, so drivers/ needs no image library. */
#include "pgm.h"

#include <errno.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>

static rigcal_status_t why_(char *why, size_t cap, rigcal_status_t st, const char *fmt, ...)
{
    if (why && cap) {
        va_list ap;
        va_start(ap, fmt);
        vsnprintf(why, cap, fmt, ap);
        va_end(ap);
    }
    return st;
}

static int is_pnm_space(int c)
{
    return c == ' ' || c == '\t' || c == '\n' || c == '\r' || c == '\v' || c == '\f';
}

/* Skips whitespace and '#' comments (netpbm allows them anywhere before the maxval's single
 * terminating whitespace), then reads an unsigned decimal no larger than `max`. */
static int read_number(FILE *f, long max, long *value)
{
    int c = fgetc(f);
    for (;;) {
        if (c == '#') {
            while (c != EOF && c != '\n' && c != '\r')
                c = fgetc(f);
        } else if (is_pnm_space(c)) {
            c = fgetc(f);
        } else {
            break;
        }
    }
    if (c < '0' || c > '9')
        return -1;
    long v = 0;
    while (c >= '0' && c <= '9') {
        v = v * 10 + (c - '0');
        if (v > max)
            return -1;
        c = fgetc(f);
    }
    /* The token must end in whitespace; the one after maxval is the last header byte. */
    if (!is_pnm_space(c))
        return -1;
    *value = v;
    return 0;
}

static rigcal_status_t open_file(const char *path, FILE **out, char *why, size_t cap)
{
    FILE *f = fopen(path, "rb");
    if (!f) {
        if (errno == ENOENT || errno == ENOTDIR)
            return why_(why, cap, RIGCAL_STATUS_NOTFOUND, "%s: no such file", path);
        return why_(why, cap, RIGCAL_STATUS_IO, "%s: %s", path, strerror(errno));
    }
    *out = f;
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t read_header(FILE *f, const char *path, rigcal_pgm_header_t *h, char *why,
                                   size_t cap)
{
    char magic[2];
    if (fread(magic, 1, 2, f) != 2 || magic[0] != 'P' || magic[1] != '5')
        return why_(why, cap, RIGCAL_STATUS_FORMAT, "%s: not a binary PGM (P5) file", path);
    long w, hgt, maxval;
    if (read_number(f, 1L << 20, &w) || read_number(f, 1L << 20, &hgt) ||
        read_number(f, 65535, &maxval) || w < 1 || hgt < 1 || maxval < 1)
        return why_(why, cap, RIGCAL_STATUS_FORMAT, "%s: malformed PGM header", path);
    if ((uint64_t)w * (uint64_t)hgt > RIGCAL_IMAGE_MAX_PIXELS)
        return why_(why, cap, RIGCAL_STATUS_FORMAT, "%s: %ldx%ld is too large", path, w, hgt);
    h->width = (int32_t)w;
    h->height = (int32_t)hgt;
    h->maxval = (int32_t)maxval;
    if (maxval < 256) {
        h->format = RIGCAL_IMAGE_GREY8;
        h->bits = 8;
    } else {
        h->format = RIGCAL_IMAGE_GREY16;
        int32_t bits = 9;
        while ((1L << bits) - 1 < maxval)
            bits++;
        h->bits = bits;
    }
    return RIGCAL_STATUS_OK;
}

rigcal_status_t rigcal_pgm_probe_(const char *path, rigcal_pgm_header_t *header, char *why,
                                  size_t why_cap)
{
    FILE *f = NULL;
    rigcal_status_t st = open_file(path, &f, why, why_cap);
    if (st != RIGCAL_STATUS_OK)
        return st;
    st = read_header(f, path, header, why, why_cap);
    fclose(f);
    return st;
}

rigcal_status_t rigcal_pgm_load_(const char *path, const rigcal_image_t *dst, char *why,
                                 size_t why_cap)
{
    FILE *f = NULL;
    rigcal_status_t st = open_file(path, &f, why, why_cap);
    if (st != RIGCAL_STATUS_OK)
        return st;
    rigcal_pgm_header_t h = {0};
    st = read_header(f, path, &h, why, why_cap);
    if (st == RIGCAL_STATUS_OK && (h.width != dst->width || h.height != dst->height ||
                                   h.format != dst->format || h.bits != dst->bits))
        st = why_(why, why_cap, RIGCAL_STATUS_FORMAT,
                  "%s: %dx%d %d-bit differs from the stream's %dx%d %d-bit", path, (int)h.width,
                  (int)h.height, (int)h.bits, (int)dst->width, (int)dst->height, (int)dst->bits);
    size_t bpp = rigcal_image_format_bytes(h.format);
    size_t row_bytes = (size_t)h.width * bpp;
    for (int32_t y = 0; st == RIGCAL_STATUS_OK && y < h.height; y++) {
        uint8_t *row = rigcal_image_row(dst, y);
        if (fread(row, 1, row_bytes, f) != row_bytes) {
            st = why_(why, why_cap, ferror(f) ? RIGCAL_STATUS_IO : RIGCAL_STATUS_FORMAT,
                      "%s: truncated at row %d of %d", path, (int)y, (int)h.height);
            break;
        }
        if (bpp == 2) {
            uint16_t *px = (uint16_t *)(void *)row;
            for (int32_t x = 0; x < h.width; x++) {
                uint16_t v = (uint16_t)(row[2 * x] << 8 | row[2 * x + 1]);
                if (v > h.maxval) {
                    st = why_(why, why_cap, RIGCAL_STATUS_FORMAT,
                              "%s: sample %u at (%d,%d) exceeds maxval %d", path, (unsigned)v,
                              (int)x, (int)y, (int)h.maxval);
                    break;
                }
                px[x] = v; /* in place: sample x only reads bytes 2x and 2x+1 */
            }
        } else if (h.maxval < 255) {
            for (int32_t x = 0; x < h.width; x++)
                if (row[x] > h.maxval) {
                    st = why_(why, why_cap, RIGCAL_STATUS_FORMAT,
                              "%s: sample %u at (%d,%d) exceeds maxval %d", path, (unsigned)row[x],
                              (int)x, (int)y, (int)h.maxval);
                    break;
                }
        }
    }
    if (st == RIGCAL_STATUS_OK && fgetc(f) != EOF)
        st = why_(why, why_cap, RIGCAL_STATUS_FORMAT, "%s: trailing bytes after the raster", path);
    fclose(f);
    return st;
}

rigcal_status_t rigcal_pgm_write_(FILE *out, const rigcal_image_t *image)
{
    if (rigcal_image_check(image) != RIGCAL_STATUS_OK)
        return RIGCAL_STATUS_INVAL;
    size_t bpp = rigcal_image_format_bytes(image->format);
    /* A 16-bit image of <= 8 significant bits would read back as 8-bit: not a round trip. */
    if (bpp == 2 && image->bits < 9)
        return RIGCAL_STATUS_INVAL;
    long maxval = (1L << image->bits) - 1;
    if (fprintf(out, "P5\n%d %d\n%ld\n", (int)image->width, (int)image->height, maxval) < 0)
        return RIGCAL_STATUS_IO;
    size_t row_bytes = (size_t)image->width * bpp;
    uint8_t *be = NULL;
    if (bpp == 2) {
        be = malloc(row_bytes);
        if (!be)
            return RIGCAL_STATUS_NOMEM;
    }
    rigcal_status_t st = RIGCAL_STATUS_OK;
    for (int32_t y = 0; y < image->height; y++) {
        const uint8_t *row = rigcal_image_row(image, y);
        if (be) {
            const uint16_t *px = (const uint16_t *)(const void *)row;
            for (int32_t x = 0; x < image->width; x++) {
                if (px[x] > maxval) {
                    st = RIGCAL_STATUS_INVAL; /* the file would not read back */
                    break;
                }
                be[2 * x] = (uint8_t)(px[x] >> 8);
                be[2 * x + 1] = (uint8_t)(px[x] & 0xff);
            }
            if (st != RIGCAL_STATUS_OK)
                break;
            row = be;
        }
        if (fwrite(row, 1, row_bytes, out) != row_bytes) {
            st = RIGCAL_STATUS_IO;
            break;
        }
    }
    free(be);
    return st;
}
