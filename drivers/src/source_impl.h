/* SPDX-License-Identifier: MIT */
/* What a capture backend implements: the ops table behind rigcal_source_t, and helpers for it. */
#ifndef RIGCAL_SOURCE_IMPL_H
#define RIGCAL_SOURCE_IMPL_H

#include <stdint.h>

#include "rigcal/capture.h"

/* Most buffers a source may cycle; V4L2's own limit (VIDEO_MAX_FRAME) is 32 as well. */
#define RIGCAL_SOURCE_MAX_BUFFERS 32u

/* Each op is called by the public wrapper only in the states the wrapper documents, with
 * non-NULL arguments, so backends do not repeat those checks. Ops report details through
 * rigcal_source_fail_. `close` must be safe after any partial open/configure. */
typedef struct {
    const char *name;
    rigcal_status_t (*probe)(rigcal_source_t *s, rigcal_source_info_t *info);
    rigcal_status_t (*open)(rigcal_source_t *s);
    rigcal_status_t (*try_config)(rigcal_source_t *s, rigcal_capture_config_t *config,
                                  rigcal_capture_config_result_t *result);
    /* On OK, config->buffer_count is what was granted (1..RIGCAL_SOURCE_MAX_BUFFERS). `result`
     * INVALID means nothing changed (the previous configuration, if any, still holds); any
     * other failure must leave no buffers allocated. */
    rigcal_status_t (*configure)(rigcal_source_t *s, rigcal_capture_config_t *config,
                                 rigcal_capture_config_result_t *result);
    rigcal_status_t (*start)(rigcal_source_t *s);
    /* The wrapper has checked that at least one buffer is not held by the caller. */
    rigcal_status_t (*dequeue)(rigcal_source_t *s, rigcal_frame_t *frame, int timeout_ms);
    rigcal_status_t (*requeue)(rigcal_source_t *s, const rigcal_frame_t *frame);
    rigcal_status_t (*stop)(rigcal_source_t *s);
    void (*close)(rigcal_source_t *s);
    void (*destroy)(void *priv);
} rigcal_source_ops_t;

/* Creates a CLOSED source that owns `priv` (freed by ops->destroy, also when this fails). */
rigcal_status_t rigcal_source_new_(rigcal_source_t **out, const rigcal_source_ops_t *ops,
                                   void *priv, int32_t camera, const rigcal_log_t *log);

void *rigcal_source_priv_(const rigcal_source_t *s);
int32_t rigcal_source_camera_(const rigcal_source_t *s);
const rigcal_log_t *rigcal_source_log_(const rigcal_source_t *s);

/* Records `fmt` as the source's error detail, logs it at `level` and returns `status`. */
rigcal_status_t rigcal_source_fail_(rigcal_source_t *s, rigcal_log_level_t level,
                                    rigcal_status_t status, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 4, 5)))
#endif
    ;

/* CLOCK_MONOTONIC now, in nanoseconds. */
int64_t rigcal_source_now_ns_(void);

#endif
