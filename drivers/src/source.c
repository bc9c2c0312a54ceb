/* SPDX-License-Identifier: MIT */
/* The public frame-source wrappers: one state machine and one set of checks for every backend. */
#include "rigcal/capture.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "source_impl.h"

typedef enum {
    STATE_CLOSED,
    STATE_OPEN,
    STATE_CONFIGURED,
    STATE_STREAMING,
    STATE_FAILED,
} source_state_t;

struct rigcal_source {
    const rigcal_source_ops_t *ops;
    void *priv;
    source_state_t state;
    int32_t camera;
    rigcal_log_t log;
    uint32_t buffer_count;
    uint64_t held; /* bit i: buffer i is with the caller */
    char error[320];
};

const char *rigcal_capture_pixfmt_name(rigcal_capture_pixfmt_t pixfmt)
{
    switch (pixfmt) {
#define NAME_(name, bits, fourcc)                                                                  \
    case RIGCAL_CAPTURE_PIXFMT_##name:                                                             \
        return #name;
        RIGCAL_CAPTURE_PIXFMT_LIST(NAME_)
#undef NAME_
    case RIGCAL_CAPTURE_PIXFMT_NONE:
        break;
    }
    return "NONE";
}

int32_t rigcal_capture_pixfmt_bits(rigcal_capture_pixfmt_t pixfmt)
{
    switch (pixfmt) {
#define BITS_(name, bits, fourcc)                                                                  \
    case RIGCAL_CAPTURE_PIXFMT_##name:                                                             \
        return bits;
        RIGCAL_CAPTURE_PIXFMT_LIST(BITS_)
#undef BITS_
    case RIGCAL_CAPTURE_PIXFMT_NONE:
        break;
    }
    return 0;
}

const char *rigcal_capture_ts_source_name(rigcal_capture_ts_source_t source)
{
    switch (source) {
    case RIGCAL_CAPTURE_TS_START_OF_EXPOSURE:
        return "start-of-exposure";
    case RIGCAL_CAPTURE_TS_END_OF_FRAME:
        return "end-of-frame";
    case RIGCAL_CAPTURE_TS_UNKNOWN:
        break;
    }
    return "unknown";
}

rigcal_status_t rigcal_source_new_(rigcal_source_t **out, const rigcal_source_ops_t *ops,
                                   void *priv, int32_t camera, const rigcal_log_t *log)
{
    rigcal_source_t *s = calloc(1, sizeof *s);
    if (!s) {
        ops->destroy(priv);
        return RIGCAL_STATUS_NOMEM;
    }
    s->ops = ops;
    s->priv = priv;
    s->state = STATE_CLOSED;
    s->camera = camera;
    if (log)
        s->log = *log;
    *out = s;
    return RIGCAL_STATUS_OK;
}

void *rigcal_source_priv_(const rigcal_source_t *s)
{
    return s->priv;
}

int32_t rigcal_source_camera_(const rigcal_source_t *s)
{
    return s->camera;
}

const rigcal_log_t *rigcal_source_log_(const rigcal_source_t *s)
{
    return &s->log;
}

rigcal_status_t rigcal_source_fail_(rigcal_source_t *s, rigcal_log_level_t level,
                                    rigcal_status_t status, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(s->error, sizeof s->error, fmt, ap);
    va_end(ap);
    rigcal_log(&s->log, level, "%s camera %d: %s", s->ops->name, (int)s->camera, s->error);
    return status;
}

int64_t rigcal_source_now_ns_(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

/* The wrappers' shared prologue: a NULL source is INVAL, a wrong state is STATE (with a detail
 * naming both, because "wrong state" alone rarely tells a caller which call was early). */
static rigcal_status_t check_state(rigcal_source_t *s, const char *call, unsigned allowed)
{
    if (!s)
        return RIGCAL_STATUS_INVAL;
    if (!(allowed & (1u << s->state)))
        return rigcal_source_fail_(s, RIGCAL_LOG_DEBUG, RIGCAL_STATUS_STATE,
                                   "%s is not valid in state %s", call,
                                   rigcal_source_state_name(s));
    s->error[0] = '\0';
    return RIGCAL_STATUS_OK;
}

#define IN(st) (1u << (st))

/* A device that vanished under any call leaves the source FAILED: only close helps. */
static rigcal_status_t after(rigcal_source_t *s, rigcal_status_t st)
{
    if (st == RIGCAL_STATUS_NODEV && s->state != STATE_CLOSED)
        s->state = STATE_FAILED;
    return st;
}

rigcal_status_t rigcal_source_probe(rigcal_source_t *source, rigcal_source_info_t *info)
{
    rigcal_status_t st = check_state(source, "probe", IN(STATE_CLOSED));
    if (st != RIGCAL_STATUS_OK)
        return st;
    if (!info)
        return RIGCAL_STATUS_INVAL;
    memset(info, 0, sizeof *info);
    snprintf(info->backend, sizeof info->backend, "%s", source->ops->name);
    return source->ops->probe(source, info);
}

rigcal_status_t rigcal_source_open(rigcal_source_t *source)
{
    rigcal_status_t st = check_state(source, "open", IN(STATE_CLOSED));
    if (st != RIGCAL_STATUS_OK)
        return st;
    st = source->ops->open(source);
    if (st != RIGCAL_STATUS_OK) {
        source->ops->close(source);
        return st;
    }
    source->state = STATE_OPEN;
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t check_config(const rigcal_capture_config_t *config)
{
    if (config->buffer_count > RIGCAL_SOURCE_MAX_BUFFERS)
        return RIGCAL_STATUS_INVAL;
    if (config->width < 0 || config->height < 0)
        return RIGCAL_STATUS_INVAL;
    return RIGCAL_STATUS_OK;
}

rigcal_status_t rigcal_source_try_config(rigcal_source_t *source, rigcal_capture_config_t *config,
                                         rigcal_capture_config_result_t *result)
{
    rigcal_status_t st = check_state(source, "try_config", IN(STATE_OPEN) | IN(STATE_CONFIGURED));
    if (st != RIGCAL_STATUS_OK)
        return st;
    if (!config || !result || check_config(config) != RIGCAL_STATUS_OK)
        return RIGCAL_STATUS_INVAL;
    rigcal_capture_config_t trial = *config;
    st = after(source, source->ops->try_config(source, &trial, result));
    if (st == RIGCAL_STATUS_OK && *result != RIGCAL_CAPTURE_CONFIG_INVALID)
        *config = trial;
    return st;
}

rigcal_status_t rigcal_source_configure(rigcal_source_t *source, rigcal_capture_config_t *config,
                                        rigcal_capture_config_result_t *result)
{
    rigcal_status_t st = check_state(source, "configure", IN(STATE_OPEN) | IN(STATE_CONFIGURED));
    if (st != RIGCAL_STATUS_OK)
        return st;
    if (!config || check_config(config) != RIGCAL_STATUS_OK)
        return RIGCAL_STATUS_INVAL;
    rigcal_capture_config_result_t res = RIGCAL_CAPTURE_CONFIG_INVALID;
    rigcal_capture_config_t trial = *config;
    if (trial.buffer_count == 0)
        trial.buffer_count = 4;
    st = source->ops->configure(source, &trial, &res);
    if (result)
        *result = res;
    if (st == RIGCAL_STATUS_OK && res == RIGCAL_CAPTURE_CONFIG_INVALID)
        st = RIGCAL_STATUS_FORMAT; /* the backend kept its previous configuration */
    if (st != RIGCAL_STATUS_OK) {
        /* INVALID changes nothing; a failure past negotiation has released the old buffers. */
        if (res != RIGCAL_CAPTURE_CONFIG_INVALID)
            source->state = STATE_OPEN;
        return after(source, st);
    }
    *config = trial;
    source->buffer_count = trial.buffer_count;
    source->held = 0;
    source->state = STATE_CONFIGURED;
    return RIGCAL_STATUS_OK;
}

rigcal_status_t rigcal_source_start(rigcal_source_t *source)
{
    rigcal_status_t st = check_state(source, "start", IN(STATE_CONFIGURED));
    if (st != RIGCAL_STATUS_OK)
        return st;
    st = source->ops->start(source);
    if (st == RIGCAL_STATUS_OK) {
        source->held = 0;
        source->state = STATE_STREAMING;
    }
    return after(source, st);
}

rigcal_status_t rigcal_source_dequeue(rigcal_source_t *source, rigcal_frame_t *frame,
                                      int timeout_ms)
{
    rigcal_status_t st = check_state(source, "dequeue", IN(STATE_STREAMING));
    if (st != RIGCAL_STATUS_OK) {
        if (source && source->state == STATE_FAILED)
            return rigcal_source_fail_(source, RIGCAL_LOG_DEBUG, RIGCAL_STATUS_NODEV,
                                       "the source has failed; close it");
        return st;
    }
    if (!frame)
        return RIGCAL_STATUS_INVAL;
    uint64_t all = source->buffer_count >= 64 ? ~0ull : (1ull << source->buffer_count) - 1;
    if ((source->held & all) == all)
        return rigcal_source_fail_(source, RIGCAL_LOG_DEBUG, RIGCAL_STATUS_STATE,
                                   "all %u buffers are held by the caller",
                                   (unsigned)source->buffer_count);
    memset(frame, 0, sizeof *frame);
    st = after(source, source->ops->dequeue(source, frame, timeout_ms));
    if (st != RIGCAL_STATUS_OK)
        return st;
    /* An internal invariant of every backend, not a caller error. */
    if (frame->buffer >= source->buffer_count || (source->held >> frame->buffer) & 1u)
        return rigcal_source_fail_(source, RIGCAL_LOG_ERROR, RIGCAL_STATUS_INTERNAL,
                                   "backend returned buffer %u twice", (unsigned)frame->buffer);
    frame->camera = source->camera;
    source->held |= 1ull << frame->buffer;
    return RIGCAL_STATUS_OK;
}

rigcal_status_t rigcal_source_requeue(rigcal_source_t *source, const rigcal_frame_t *frame)
{
    rigcal_status_t st = check_state(source, "requeue", IN(STATE_STREAMING) | IN(STATE_FAILED));
    if (st != RIGCAL_STATUS_OK)
        return st;
    if (!frame || frame->buffer >= source->buffer_count || !((source->held >> frame->buffer) & 1u))
        return rigcal_source_fail_(source, RIGCAL_LOG_DEBUG, RIGCAL_STATUS_INVAL,
                                   "requeue of a frame this source does not hold");
    source->held &= ~(1ull << frame->buffer);
    if (source->state == STATE_FAILED)
        return RIGCAL_STATUS_OK;
    return after(source, source->ops->requeue(source, frame));
}

rigcal_status_t rigcal_source_stop(rigcal_source_t *source)
{
    rigcal_status_t st = check_state(source, "stop", IN(STATE_STREAMING));
    if (st != RIGCAL_STATUS_OK)
        return st;
    st = source->ops->stop(source);
    source->held = 0;
    /* Even when STREAMOFF fails the buffers are ours again: the kernel drops them on close. */
    source->state = STATE_CONFIGURED;
    return after(source, st);
}

rigcal_status_t rigcal_source_close(rigcal_source_t *source)
{
    rigcal_status_t st =
        check_state(source, "close",
                    IN(STATE_OPEN) | IN(STATE_CONFIGURED) | IN(STATE_STREAMING) | IN(STATE_FAILED));
    if (st != RIGCAL_STATUS_OK)
        return st;
    if (source->state == STATE_STREAMING)
        (void)source->ops->stop(source);
    source->ops->close(source);
    source->held = 0;
    source->buffer_count = 0;
    source->state = STATE_CLOSED;
    return RIGCAL_STATUS_OK;
}

void rigcal_source_destroy(rigcal_source_t *source)
{
    if (!source)
        return;
    if (source->state != STATE_CLOSED)
        (void)rigcal_source_close(source);
    source->ops->destroy(source->priv);
    free(source);
}

const char *rigcal_source_state_name(const rigcal_source_t *source)
{
    if (!source)
        return "none";
    switch (source->state) {
    case STATE_CLOSED:
        return "closed";
    case STATE_OPEN:
        return "open";
    case STATE_CONFIGURED:
        return "configured";
    case STATE_STREAMING:
        return "streaming";
    case STATE_FAILED:
        return "failed";
    }
    return "unknown";
}

const char *rigcal_source_error(const rigcal_source_t *source)
{
    return source ? source->error : "";
}
