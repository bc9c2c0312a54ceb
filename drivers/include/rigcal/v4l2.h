/* SPDX-License-Identifier: MIT */
/* The V4L2 frame source: a /dev/video capture node behind the rigcal_source_t interface. */
#ifndef RIGCAL_V4L2_H
#define RIGCAL_V4L2_H

#include <stddef.h>
#include <stdint.h>

#include "rigcal/capture.h"
#include "rigcal/export.h"
#include "rigcal/status.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Fill with rigcal_v4l2_params_init. */
typedef struct {
    int32_t camera;   /* the index frames carry (0 left, 1 right); default 0 */
    rigcal_log_t log; /* default none */
} rigcal_v4l2_params_t;

/* Fills `params` with the defaults. NULL is ignored. */
RIGCAL_API void rigcal_v4l2_params_init(rigcal_v4l2_params_t *params);

/* Creates a CLOSED source for the capture node `device` (e.g. "/dev/video0"; copied). `params`
 * NULL means the defaults. Nothing is opened until probe or open. Returns INVAL, NOMEM.
 *
 * What the rigcal_source_* calls do, in the order of the kernel documentation's capture example:
 *   probe/open  open(O_RDWR | O_NONBLOCK) and VIDIOC_QUERYCAP. NOTFOUND: no such node; NODEV:
 *               the device is gone; UNSUPPORTED: the node is not a video capture device (single-
 *               or multi-planar) with streaming I/O; IO otherwise. rigcal_source_error says
 *               which capabilities were found.
 *   try_config  VIDIOC_TRY_FMT. Zero width/height/pixfmt ask for the current ones. INVALID when
 *               the driver answers with a layout rigcal cannot read (e.g. MJPEG).
 *   configure   VIDIOC_TRY_FMT (so INVALID changes nothing), then VIDIOC_S_FMT and VIDIOC_G_FMT
 *               to read back what the driver chose (ADJUSTED when it differs from the request),
 *               VIDIOC_REQBUFS (ADJUSTED with buffer_count updated when fewer are granted; one
 *               buffer works but the device then waits while the caller holds the frame),
 *               VIDIOC_QUERYBUF and mmap of every plane. FORMAT when a buffer is smaller than
 *               the format needs.
 *   start       VIDIOC_QBUF of every buffer, VIDIOC_STREAMON.
 *   dequeue     VIDIOC_DQBUF, and poll() for the remaining timeout while it says EAGAIN; EINTR
 *               is retried within the timeout. Frames: GREY, NV12 (its luma plane) and, on
 *               little-endian hosts, Y10/Y12/Y16 are views of the mmapped buffer (no copy); YUYV
 *               (and Y1x on big-endian hosts) are converted in one pass into a buffer of the
 *               source. Gaps in the driver's sequence counter give dropped_before;
 *               V4L2_BUF_FLAG_ERROR gives RIGCAL_FRAME_ERROR; fewer bytesused than the format
 *               needs gives RIGCAL_FRAME_SHORT. The timestamp is the driver's when it is
 *               CLOCK_MONOTONIC (ts_source from V4L2_BUF_FLAG_TSTAMP_SRC_SOE/EOF), else the
 *               time of dequeue with ts_source UNKNOWN. ENODEV (unplugged) returns NODEV and
 *               leaves the source FAILED: close it, and open it again when the device is back.
 *   requeue     VIDIOC_QBUF.   stop: VIDIOC_STREAMOFF.
 *   close       STREAMOFF, munmap, VIDIOC_REQBUFS(0), close(); safe after any partial setup. */
RIGCAL_API rigcal_status_t rigcal_v4l2_source_create(rigcal_source_t **out, const char *device,
                                                     const rigcal_v4l2_params_t *params);

/* Finds the capture node whose VIDIOC_QUERYCAP bus_info is `bus_info` (e.g.
 * "platform:vivid-000": stable, unlike node numbers) among /dev/video0../dev/video63 and writes
 * its path to `path` (capacity `cap`). Returns INVAL, NOTFOUND, RANGE when `cap` is too small. */
RIGCAL_API rigcal_status_t rigcal_v4l2_find(char *path, size_t cap, const char *bus_info);

#ifdef __cplusplus
}
#endif

#endif
