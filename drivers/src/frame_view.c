/* SPDX-License-Identifier: MIT */
/* Grey views of device buffers (no copy where the layout allows, else one pass), frame counters. */
#include "frame_view.h"

#include <string.h>

uint32_t rigcal_frame_plane0_bpp_(rigcal_capture_pixfmt_t pixfmt)
{
    switch (pixfmt) {
    case RIGCAL_CAPTURE_PIXFMT_Y10:
    case RIGCAL_CAPTURE_PIXFMT_Y12:
    case RIGCAL_CAPTURE_PIXFMT_Y16:
    case RIGCAL_CAPTURE_PIXFMT_YUYV:
        return 2;
    case RIGCAL_CAPTURE_PIXFMT_RGB24:
    case RIGCAL_CAPTURE_PIXFMT_BGR24:
        return 3;
    default:
        return 1;
    }
}

static int host_is_little_endian(void)
{
    const uint16_t one = 1;
    uint8_t first;
    memcpy(&first, &one, 1);
    return first == 1;
}

size_t rigcal_frame_convert_bytes_(rigcal_capture_pixfmt_t pixfmt, int32_t width, int32_t height)
{
    size_t pixels = (size_t)width * (size_t)height;
    if (pixfmt == RIGCAL_CAPTURE_PIXFMT_YUYV || rigcal_frame_plane0_bpp_(pixfmt) == 3)
        return pixels;
    if (rigcal_frame_plane0_bpp_(pixfmt) == 2 && !host_is_little_endian())
        return pixels * 2;
    return 0;
}

void rigcal_frame_view_(rigcal_image_t *image, rigcal_capture_pixfmt_t pixfmt, const uint8_t *base,
                        int32_t width, int32_t height, size_t stride, uint8_t *convert)
{
    int32_t w = width, h = height;
    if (pixfmt == RIGCAL_CAPTURE_PIXFMT_YUYV) {
        /* Y0 U Y1 V: luma is every even byte. The one pass the format costs. */
        for (int32_t y = 0; y < h; y++) {
            const uint8_t *row = base + (size_t)y * stride;
            uint8_t *dst = convert + (size_t)y * (size_t)w;
            for (int32_t x = 0; x < w; x++)
                dst[x] = row[2 * x];
        }
        rigcal_image_wrap(image, convert, w, h, (size_t)w, RIGCAL_IMAGE_GREY8, 8);
        return;
    }
    if (rigcal_frame_plane0_bpp_(pixfmt) == 3) {
        /* BT.601 luma in 8-bit fixed point (0.299, 0.587, 0.114 scaled by 256, summing to 256). */
        int r = pixfmt == RIGCAL_CAPTURE_PIXFMT_RGB24 ? 0 : 2, b = 2 - r;
        for (int32_t y = 0; y < h; y++) {
            const uint8_t *row = base + (size_t)y * stride;
            uint8_t *dst = convert + (size_t)y * (size_t)w;
            for (int32_t x = 0; x < w; x++) {
                const uint8_t *px = row + 3 * x;
                dst[x] = (uint8_t)((77u * px[r] + 150u * px[1] + 29u * px[b] + 128u) >> 8);
            }
        }
        rigcal_image_wrap(image, convert, w, h, (size_t)w, RIGCAL_IMAGE_GREY8, 8);
        return;
    }
    int32_t bits = rigcal_capture_pixfmt_bits(pixfmt);
    if (rigcal_frame_plane0_bpp_(pixfmt) == 2) {
        if (convert) {
            /* The samples are little-endian; a big-endian host puts them in its order once. */
            for (int32_t y = 0; y < h; y++) {
                const uint8_t *row = base + (size_t)y * stride;
                uint16_t *dst = (uint16_t *)(void *)(convert + (size_t)y * (size_t)w * 2);
                for (int32_t x = 0; x < w; x++)
                    dst[x] = (uint16_t)(row[2 * x] | row[2 * x + 1] << 8);
            }
            rigcal_image_wrap(image, convert, w, h, (size_t)w * 2, RIGCAL_IMAGE_GREY16, bits);
        } else {
            rigcal_image_wrap(image, (void *)base, w, h, stride, RIGCAL_IMAGE_GREY16, bits);
        }
        return;
    }
    /* GREY, and NV12 whose first plane (or first stride x height bytes) is the luma. */
    rigcal_image_wrap(image, (void *)base, w, h, stride, RIGCAL_IMAGE_GREY8, 8);
}

void rigcal_frame_counter_reset_(rigcal_frame_counter_t *counter)
{
    memset(counter, 0, sizeof *counter);
}

void rigcal_frame_counter_next_(rigcal_frame_counter_t *counter, uint32_t sequence32,
                                rigcal_frame_t *frame)
{
    if (counter->have) {
        uint32_t delta = sequence32 - counter->last32;
        frame->dropped_before = delta ? delta - 1 : 0;
        counter->last += delta;
    } else {
        counter->last = sequence32;
        frame->dropped_before = 0;
        counter->have = 1;
    }
    counter->last32 = sequence32;
    frame->sequence = counter->last;
}
