/* SPDX-License-Identifier: MIT */
/* What every live backend does to a device buffer: a grey view of its luma, sequence counting. */
#ifndef RIGCAL_DRIVERS_FRAME_VIEW_H
#define RIGCAL_DRIVERS_FRAME_VIEW_H

#include <stddef.h>
#include <stdint.h>

#include "rigcal/capture.h"
#include "rigcal/image.h"

/* Bytes per pixel in a device's first plane (YUYV interleaves 2 per pixel, RGB24/BGR24 3). */
uint32_t rigcal_frame_plane0_bpp_(rigcal_capture_pixfmt_t pixfmt);

/* Bytes of conversion buffer a frame of this layout needs on this host (0: frames are views of
 * the device buffer). YUYV, RGB24 and BGR24 always need one; Y10/Y12/Y16 (little-endian in V4L2
 * and libcamera) only on big-endian hosts. */
size_t rigcal_frame_convert_bytes_(rigcal_capture_pixfmt_t pixfmt, int32_t width, int32_t height);

/* Makes `image` the grey view of one frame whose luma plane starts at `base`, `stride` bytes per
 * row: GREY and NV12 (its luma plane) as GREY8 views, Y10/Y12/Y16 as GREY16 views with their
 * bits; YUYV's luma, RGB24/BGR24's BT.601 luma, and 16-bit samples when `convert` is not
 * NULL, go through one pass into `convert` (rigcal_frame_convert_bytes_ for YUYV and RGB;
 * width * height * 2 for 16-bit), which the view then shows. The caller has checked that the buffer
 * holds the frame. */
void rigcal_frame_view_(rigcal_image_t *image, rigcal_capture_pixfmt_t pixfmt, const uint8_t *base,
                        int32_t width, int32_t height, size_t stride, uint8_t *convert);

/* A device's 32-bit frame counter, extended to 64 bits; a gap is frames it dropped. */
typedef struct {
    int have;
    uint32_t last32;
    uint64_t last;
} rigcal_frame_counter_t;

/* Forgets the previous frame (at stream start). */
void rigcal_frame_counter_reset_(rigcal_frame_counter_t *counter);

/* Sets frame->sequence and frame->dropped_before from the device's counter `sequence32`. */
void rigcal_frame_counter_next_(rigcal_frame_counter_t *counter, uint32_t sequence32,
                                rigcal_frame_t *frame);

#endif
