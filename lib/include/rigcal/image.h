/* SPDX-License-Identifier: MIT */
/* The one image type: a non-owning view of 8- or 16-bit grey pixels with its stride in bytes. */
#ifndef RIGCAL_IMAGE_H
#define RIGCAL_IMAGE_H

#include <stddef.h>
#include <stdint.h>

#include "rigcal/export.h"
#include "rigcal/status.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef enum {
    RIGCAL_IMAGE_GREY8 = 1,  /* uint8_t per pixel */
    RIGCAL_IMAGE_GREY16 = 2, /* uint16_t per pixel, host byte order, `bits` significant low bits */
} rigcal_image_format_t;

/* Largest image any rigcal call accepts: 2^28 pixels (e.g. 16384 x 16384). */
#define RIGCAL_IMAGE_MAX_PIXELS (1u << 28)

/* A view of pixels. Row y starts at (uint8_t *)data + y * stride_bytes. The view never owns
 * `data` unless it came from rigcal_image_alloc. Pixel (0,0) is the top-left pixel, whose centre
 * is the image coordinate (0,0) (OpenCV's convention). */
typedef struct {
    int32_t width;
    int32_t height;
    size_t stride_bytes; /* >= width * bytes per pixel */
    rigcal_image_format_t format;
    int32_t bits; /* significant bits: 8 for GREY8, 1..16 for GREY16 (Y10 = 10) */
    void *data;
} rigcal_image_t;

/* Bytes per pixel of `format`: 1, 2, or 0 for an unknown format. */
RIGCAL_API size_t rigcal_image_format_bytes(rigcal_image_format_t format);

/* Fills `out` as a view over caller memory; nothing is copied or allocated. `bits` 0 means the
 * format's full depth. Returns INVAL for NULL arguments, a non-positive size, an unknown format,
 * a stride smaller than a row, bits out of range, or more than RIGCAL_IMAGE_MAX_PIXELS. */
RIGCAL_API rigcal_status_t rigcal_image_wrap(rigcal_image_t *out, void *data, int32_t width,
                                             int32_t height, size_t stride_bytes,
                                             rigcal_image_format_t format, int32_t bits);

/* Allocates an owned, zeroed image with a tight stride (width * bytes per pixel). Release it with
 * rigcal_image_free. Returns INVAL for bad sizes (as rigcal_image_wrap), NOMEM. On failure `out`
 * is zeroed. */
RIGCAL_API rigcal_status_t rigcal_image_alloc(rigcal_image_t *out, int32_t width, int32_t height,
                                              rigcal_image_format_t format);

/* Frees the pixels of an image from rigcal_image_alloc and zeroes the struct. NULL and zeroed
 * images are accepted. Never call it on a view from rigcal_image_wrap. */
RIGCAL_API void rigcal_image_free(rigcal_image_t *image);

/* Checks that `image` is a consistent view (as rigcal_image_wrap would accept). */
RIGCAL_API rigcal_status_t rigcal_image_check(const rigcal_image_t *image);

/* Start of row `y` (no bounds check: 0 <= y < height). */
static inline void *rigcal_image_row(const rigcal_image_t *image, int32_t y)
{
    return (uint8_t *)image->data + (size_t)y * image->stride_bytes;
}

#ifdef __cplusplus
}
#endif

#endif
