/* SPDX-License-Identifier: MIT */
/* The frame-source interface: one opaque handle, one state machine, for every capture backend. */
#ifndef RIGCAL_CAPTURE_H
#define RIGCAL_CAPTURE_H

#include <stddef.h>
#include <stdint.h>

#include "rigcal/export.h"
#include "rigcal/image.h"
#include "rigcal/status.h"

#ifdef __cplusplus
extern "C" {
#endif

/* A frame source: one camera of a V4L2 device or of libcamera, a replayed recording. Created by a
 * backend's own create function (rigcal_v4l2_source_create, rigcal_libcamera_source_create,
 * rigcal_replay_source_create), then driven only
 * through the rigcal_source_* calls below, which check the state the same way for every backend:
 *
 *   CLOSED --open--> OPEN --configure--> CONFIGURED --start--> STREAMING
 *     ^                 \_______________/  ^   \                 |  \
 *     |                        close       |    configure        |   dequeue/requeue
 *     +----------------------close---------+-----stop------------+
 *                                                                |
 *   CLOSED <--close-- FAILED (device gone: NODEV) <--dequeue----+
 *
 * A call made in a state not listed for it returns RIGCAL_STATUS_STATE and changes nothing. A
 * source is used from one thread at a time. */
typedef struct rigcal_source rigcal_source_t;

/* X(NAME, bits per luma sample, four-character code). The pixel layouts a source can deliver.
 * Every one becomes a grey image view: GREY and Y10/Y12/Y16 as they are (GREY8 / GREY16 with
 * `bits`), NV12 by its luma plane (no copy), YUYV by one pass that extracts the luma, RGB24
 * (bytes R, G, B) and BGR24 (B, G, R) by one pass computing BT.601 luma,
 * Y = (77 R + 150 G + 29 B + 128) / 256 (for colour cameras, e.g. libcamera's vimc). */
#define RIGCAL_CAPTURE_PIXFMT_LIST(X)                                                              \
    X(GREY, 8, "GREY")                                                                             \
    X(Y10, 10, "Y10 ")                                                                             \
    X(Y12, 12, "Y12 ")                                                                             \
    X(Y16, 16, "Y16 ")                                                                             \
    X(YUYV, 8, "YUYV")                                                                             \
    X(NV12, 8, "NV12")                                                                             \
    X(RGB24, 8, "RGB3")                                                                            \
    X(BGR24, 8, "BGR3")

typedef enum {
    RIGCAL_CAPTURE_PIXFMT_NONE = 0,
#define RIGCAL_CAPTURE_PIXFMT_ENUM_(name, bits, fourcc) RIGCAL_CAPTURE_PIXFMT_##name,
    RIGCAL_CAPTURE_PIXFMT_LIST(RIGCAL_CAPTURE_PIXFMT_ENUM_)
#undef RIGCAL_CAPTURE_PIXFMT_ENUM_
} rigcal_capture_pixfmt_t;

/* The short name of `pixfmt` ("GREY", "Y10", ...). Never NULL; unknown values give "NONE". */
RIGCAL_API const char *rigcal_capture_pixfmt_name(rigcal_capture_pixfmt_t pixfmt);

/* Significant bits per luma sample of `pixfmt` (8 for GREY, 10 for Y10, ...); 0 if unknown. */
RIGCAL_API int32_t rigcal_capture_pixfmt_bits(rigcal_capture_pixfmt_t pixfmt);

/* What a frame's timestamp marks. Equal timestamps prove equal exposure only when both cameras
 * stamp the same event, which is why rigcal_sync warns when two sources disagree.
 *   V4L2: SOE or EOF as the driver flags each buffer (V4L2_BUF_FLAG_TSTAMP_SRC_*); a driver whose
 *         timestamps are not CLOCK_MONOTONIC gives UNKNOWN with the time of dequeue instead.
 *   libcamera: START_OF_EXPOSURE from the request's SensorTimestamp, which libcamera defines as
 *         the start of exposure of the sensor's first row; UNKNOWN (with the buffer's timestamp)
 *         from a pipeline that does not report it.
 *   replay: what the recording says it was (UNKNOWN: frames.csv does not carry it). */
typedef enum {
    RIGCAL_CAPTURE_TS_UNKNOWN = 0,
    RIGCAL_CAPTURE_TS_START_OF_EXPOSURE = 1,
    RIGCAL_CAPTURE_TS_END_OF_FRAME = 2,
} rigcal_capture_ts_source_t;

/* The name of a timestamp source ("unknown", "start-of-exposure", "end-of-frame"). Never NULL. */
RIGCAL_API const char *rigcal_capture_ts_source_name(rigcal_capture_ts_source_t source);

/* Frame flags. */
#define RIGCAL_FRAME_ERROR 0x1u /* the device flagged the data as possibly corrupt */
#define RIGCAL_FRAME_SHORT 0x2u /* fewer bytes arrived than the format needs; rest is stale */

/* One dequeued frame. `image` is a view of memory the source owns; it, and the whole struct, stay
 * valid until the frame is given back with rigcal_source_requeue, or until stop or close. */
typedef struct {
    rigcal_image_t image;
    int32_t camera;                       /* the index given at create (0 left, 1 right) */
    uint64_t sequence;                    /* the device's frame counter, extended to 64 bits */
    int64_t timestamp_ns;                 /* CLOCK_MONOTONIC nanoseconds */
    rigcal_capture_ts_source_t ts_source; /* what the timestamp marks */
    uint32_t flags;                       /* RIGCAL_FRAME_* */
    uint32_t dropped_before;              /* frames lost since the previous delivered frame */
    uint32_t buffer;                      /* the source's buffer slot: hand the frame back as is */
} rigcal_frame_t;

/* A stream configuration, negotiated: the caller asks, the source says what it can do. */
typedef struct {
    int32_t width;                  /* pixels */
    int32_t height;                 /* pixels */
    rigcal_capture_pixfmt_t pixfmt; /* pixel layout delivered by the device */
    uint32_t buffer_count;          /* buffers to cycle; 0 asks for the backend's default (4) */
    size_t stride_bytes;            /* out only: bytes per row of the device's (luma) plane */
} rigcal_capture_config_t;

/* The outcome of negotiating a configuration. */
typedef enum {
    RIGCAL_CAPTURE_CONFIG_VALID = 0,    /* exactly as asked */
    RIGCAL_CAPTURE_CONFIG_ADJUSTED = 1, /* possible after changes, written back into the config */
    RIGCAL_CAPTURE_CONFIG_INVALID = 2,  /* nothing close to it is possible */
} rigcal_capture_config_result_t;

/* What probe finds out about a source without holding it. Strings are NUL-terminated. */
typedef struct {
    char backend[16];  /* "v4l2", "libcamera", "replay" */
    char driver[32];   /* V4L2 driver name; "libcamera"; "replay" for recordings */
    char card[64];     /* device name; libcamera's camera id; the recording folder for replay */
    char bus_info[64]; /* V4L2 bus_info (stable across reboots, e.g. "platform:vivid-000") */
    uint64_t frames;   /* replay: frames of this camera listed in the recording; V4L2: 0 */
} rigcal_source_info_t;

/* Fills `info` about the device or recording without opening it for streaming. State: CLOSED.
 * Returns NOTFOUND/NODEV when it does not exist, UNSUPPORTED when it is not a capture source
 * (rigcal_source_error says why), IO. */
RIGCAL_API rigcal_status_t rigcal_source_probe(rigcal_source_t *source, rigcal_source_info_t *info);

/* Acquires the device or recording. State: CLOSED -> OPEN. Errors as probe; on error the source
 * stays CLOSED and may be opened again (e.g. after a camera is plugged back in). */
RIGCAL_API rigcal_status_t rigcal_source_open(rigcal_source_t *source);

/* Asks whether `config` would work without changing anything. On OK, `*result` says VALID,
 * ADJUSTED (config now holds what would be used) or INVALID (config unchanged). State: OPEN or
 * CONFIGURED. Returns INVAL for NULL arguments, IO, NODEV. */
RIGCAL_API rigcal_status_t rigcal_source_try_config(rigcal_source_t *source,
                                                    rigcal_capture_config_t *config,
                                                    rigcal_capture_config_result_t *result);

/* Applies `config` and allocates the buffers: VALID or ADJUSTED (config updated to what the device
 * chose, buffer_count to what it granted) leave the source CONFIGURED. INVALID returns FORMAT and
 * leaves the state as it was. `result` may be NULL. State: OPEN or CONFIGURED -> CONFIGURED. A
 * failure after the device accepted the format (NOMEM, IO, a buffer smaller than the format)
 * leaves the source OPEN. */
RIGCAL_API rigcal_status_t rigcal_source_configure(rigcal_source_t *source,
                                                   rigcal_capture_config_t *config,
                                                   rigcal_capture_config_result_t *result);

/* Starts streaming: queues every buffer and switches the stream on. State: CONFIGURED ->
 * STREAMING. Returns IO, NODEV. */
RIGCAL_API rigcal_status_t rigcal_source_start(rigcal_source_t *source);

/* Waits up to `timeout_ms` (0: do not wait, < 0: forever) for the next frame and fills `frame`.
 * State: STREAMING. Returns
 *   OK        a frame; give it back with rigcal_source_requeue.
 *   TIMEOUT   nothing arrived in time.
 *   STATE     every buffer is held by the caller: requeue one first.
 *   NODEV     the device is gone (or, replay: the recording has ended). The source is FAILED
 *             until closed; a closed source may be opened again.
 *   FORMAT, NOTFOUND, IO   this frame could not be delivered (a corrupt or missing frame file, a
 *             bad line of the recording); rigcal_source_error names the file and line. The
 *             stream goes on: the next call returns the next frame. */
RIGCAL_API rigcal_status_t rigcal_source_dequeue(rigcal_source_t *source, rigcal_frame_t *frame,
                                                 int timeout_ms);

/* Gives a frame from rigcal_source_dequeue back to the source. State: STREAMING, or FAILED (then
 * only bookkeeping, returns OK). Returns INVAL for a frame this source does not hold, IO, NODEV. */
RIGCAL_API rigcal_status_t rigcal_source_requeue(rigcal_source_t *source,
                                                 const rigcal_frame_t *frame);

/* Stops streaming; every frame still held becomes invalid; the buffers stay allocated, so start
 * may follow. State: STREAMING -> CONFIGURED. A FAILED source can only be closed. */
RIGCAL_API rigcal_status_t rigcal_source_stop(rigcal_source_t *source);

/* Stops if needed, releases the buffers and the device. State: anything but CLOSED -> CLOSED. */
RIGCAL_API rigcal_status_t rigcal_source_close(rigcal_source_t *source);

/* Closes if needed and frees the source. NULL is accepted. */
RIGCAL_API void rigcal_source_destroy(rigcal_source_t *source);

/* The state's name ("closed", "open", "configured", "streaming", "failed"). Never NULL. */
RIGCAL_API const char *rigcal_source_state_name(const rigcal_source_t *source);

/* The detail of the last error this source returned (e.g. "rec/frames.csv:12: duplicate sequence
 * 41"), "" if none. Never NULL; valid until the next call on the source. */
RIGCAL_API const char *rigcal_source_error(const rigcal_source_t *source);

#ifdef __cplusplus
}
#endif

#endif
