/* SPDX-License-Identifier: MIT */
/* The libcamera frame source: cameras without a plain V4L2 node, behind rigcal_source_t. */
#ifndef RIGCAL_LIBCAMERA_H
#define RIGCAL_LIBCAMERA_H

#include <stddef.h>
#include <stdint.h>

#include "rigcal/capture.h"
#include "rigcal/export.h"
#include "rigcal/status.h"

#ifdef __cplusplus
extern "C" {
#endif

/* A running libcamera camera manager: its thread, and the cameras it found. libcamera allows one
 * per process, so every libcamera source (both cameras of a rig) borrows the same one. */
typedef struct rigcal_libcamera rigcal_libcamera_t;

/* Starts libcamera's camera manager. `log` (copied) may be NULL. Returns INVAL for a NULL `out`,
 * STATE when this process already has one (libcamera would abort on a second), IO when libcamera
 * cannot start (its message is logged), NOMEM. */
RIGCAL_API rigcal_status_t rigcal_libcamera_create(rigcal_libcamera_t **out,
                                                   const rigcal_log_t *log);

/* Stops the camera manager. Every source made from it must have been destroyed. NULL accepted. */
RIGCAL_API void rigcal_libcamera_destroy(rigcal_libcamera_t *manager);

/* The libcamera version the manager runs (e.g. "0.0.3"); "" for NULL. Never NULL. */
RIGCAL_API const char *rigcal_libcamera_version(const rigcal_libcamera_t *manager);

/* Number of cameras libcamera sees now (0 for NULL). */
RIGCAL_API size_t rigcal_libcamera_count(const rigcal_libcamera_t *manager);

/* Writes the id of camera `index` (0..count-1, libcamera's order) to `id` (capacity `cap`).
 * Returns INVAL for NULL arguments, NOTFOUND for an index past the end, RANGE when `cap` is too
 * small. */
RIGCAL_API rigcal_status_t rigcal_libcamera_id(const rigcal_libcamera_t *manager, size_t index,
                                               char *id, size_t cap);

/* Fill with rigcal_libcamera_params_init. */
typedef struct {
    int32_t camera;   /* the index frames carry (0 left, 1 right); default 0 */
    rigcal_log_t log; /* default none */
} rigcal_libcamera_params_t;

/* Fills `params` with the defaults. NULL is ignored. */
RIGCAL_API void rigcal_libcamera_params_init(rigcal_libcamera_params_t *params);

/* Creates a CLOSED source for the libcamera camera `camera_id` (copied; see rigcal_libcamera_id)
 * of `manager`, which it borrows: the manager must outlive the source. `params` NULL means the
 * defaults. Returns INVAL, NOMEM. One stream (role "raw" when the camera offers a grey format,
 * else "viewfinder"); what the rigcal_source_* calls do:
 *   probe/open  finds the camera (NOTFOUND when libcamera has no such id) and, for open,
 *               acquires it (STATE-like failures of libcamera, e.g. held by another process,
 *               are IO with libcamera's errno in rigcal_source_error).
 *   try_config  CameraConfiguration::validate: Valid, Adjusted (the config is rewritten with what
 *               libcamera would use), Invalid; INVALID also when libcamera answers with a layout
 *               rigcal cannot read (R8 is GREY, R10/R12 are Y10/Y12 in 16-bit little-endian
 *               containers, YUYV, NV12, and RGB888/BGR888 are BGR24/RGB24; packed raw, Bayer
 *               and other colour formats are not). Y16 has no libcamera format: asking for it
 *               leaves the camera's choice (ADJUSTED).
 *   configure   validate, Camera::configure, FrameBufferAllocator and mmap of the buffers (the
 *               granted count is libcamera's bufferCount), one Request per buffer.
 *   start       Camera::start and every request queued.
 *   dequeue     waits up to the timeout for a completed request. GREY, NV12 (luma plane) and,
 *               on little-endian hosts, Y10/Y12 are views of the mapped buffer (no copy); YUYV
 *               and RGB take one pass. The sequence is the buffer's FrameMetadata::sequence,
 * extended to 64 bits (gaps give dropped_before). The timestamp is the request's
 *               controls::SensorTimestamp, which libcamera defines as the start of exposure of
 *               the sensor's first row: ts_source START_OF_EXPOSURE. A pipeline that does not
 *               report it gives the buffer's FrameMetadata::timestamp with ts_source UNKNOWN.
 *               FrameError gives RIGCAL_FRAME_ERROR, fewer bytesused than the format needs
 *               RIGCAL_FRAME_SHORT. A camera that disappears (Camera::disconnected, or a request
 *               refused with ENODEV) gives NODEV and leaves the source FAILED: close it, and open
 *               it again when libcamera lists the camera again.
 *   requeue     Request::reuse(ReuseBuffers) and Camera::queueRequest.
 *   stop        Camera::stop (completes every queued request as cancelled).
 *   close       stop, frees requests, unmaps and frees the buffers, Camera::release. */
RIGCAL_API rigcal_status_t rigcal_libcamera_source_create(rigcal_source_t **out,
                                                          rigcal_libcamera_t *manager,
                                                          const char *camera_id,
                                                          const rigcal_libcamera_params_t *params);

#ifdef __cplusplus
}
#endif

#endif
