/* SPDX-License-Identifier: MIT */
/* Image views and owned images. */
#include "rigcal/image.h"

#include <stdlib.h>
#include <string.h>

size_t rigcal_image_format_bytes(rigcal_image_format_t format)
{
    switch (format) {
    case RIGCAL_IMAGE_GREY8:
        return 1;
    case RIGCAL_IMAGE_GREY16:
        return 2;
    }
    return 0;
}

static rigcal_status_t check_geometry(int32_t width, int32_t height, size_t stride_bytes,
                                      rigcal_image_format_t format, int32_t bits)
{
    size_t bpp = rigcal_image_format_bytes(format);
    if (bpp == 0 || width <= 0 || height <= 0)
        return RIGCAL_STATUS_INVAL;
    if ((uint64_t)width * (uint64_t)height > RIGCAL_IMAGE_MAX_PIXELS)
        return RIGCAL_STATUS_INVAL;
    if (stride_bytes < (size_t)width * bpp)
        return RIGCAL_STATUS_INVAL;
    if (bits < 1 || bits > (int32_t)(8 * bpp) || (format == RIGCAL_IMAGE_GREY8 && bits != 8))
        return RIGCAL_STATUS_INVAL;
    return RIGCAL_STATUS_OK;
}

rigcal_status_t rigcal_image_wrap(rigcal_image_t *out, void *data, int32_t width, int32_t height,
                                  size_t stride_bytes, rigcal_image_format_t format, int32_t bits)
{
    if (!out || !data)
        return RIGCAL_STATUS_INVAL;
    if (bits == 0)
        bits = (int32_t)(8 * rigcal_image_format_bytes(format));
    rigcal_status_t st = check_geometry(width, height, stride_bytes, format, bits);
    if (st != RIGCAL_STATUS_OK)
        return st;
    out->width = width;
    out->height = height;
    out->stride_bytes = stride_bytes;
    out->format = format;
    out->bits = bits;
    out->data = data;
    return RIGCAL_STATUS_OK;
}

rigcal_status_t rigcal_image_alloc(rigcal_image_t *out, int32_t width, int32_t height,
                                   rigcal_image_format_t format)
{
    if (!out)
        return RIGCAL_STATUS_INVAL;
    memset(out, 0, sizeof *out);
    size_t bpp = rigcal_image_format_bytes(format);
    int32_t bits = (int32_t)(8 * bpp);
    if (bpp == 0)
        return RIGCAL_STATUS_INVAL;
    rigcal_status_t st = check_geometry(width, height, (size_t)width * bpp, format, bits);
    if (st != RIGCAL_STATUS_OK)
        return st;
    void *data = calloc((size_t)width * (size_t)height, bpp);
    if (!data)
        return RIGCAL_STATUS_NOMEM;
    return rigcal_image_wrap(out, data, width, height, (size_t)width * bpp, format, bits);
}

void rigcal_image_free(rigcal_image_t *image)
{
    if (!image)
        return;
    free(image->data);
    memset(image, 0, sizeof *image);
}

rigcal_status_t rigcal_image_check(const rigcal_image_t *image)
{
    if (!image || !image->data)
        return RIGCAL_STATUS_INVAL;
    return check_geometry(image->width, image->height, image->stride_bytes, image->format,
                          image->bits);
}
