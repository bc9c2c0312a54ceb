/* SPDX-License-Identifier: MIT */
/* The loop behind `rigcal record`: frames or synchronised pairs into a recording. */
#include "record_loop.h"

#include <stdio.h>
#include <string.h>
#include <time.h>

/* Each wait is short so a stop request or a time limit is noticed within this many ms. */
#define SLICE_MS 100

void record_params_init(record_params_t *params)
{
    if (!params)
        return;
    memset(params, 0, sizeof *params);
    params->idle_timeout_ms = 3000;
    rigcal_sync_params_init(&params->sync);
}

static int64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

/* Whether a limit or a stop request ends the recording now. */
static int done(const record_params_t *p, const record_result_t *r, uint64_t count, int64_t t0)
{
    if (p->stop && *p->stop)
        return 1;
    if (p->max_frames && count >= p->max_frames)
        return 1;
    (void)r;
    return p->max_duration_ns > 0 && now_ns() - t0 >= p->max_duration_ns;
}

static rigcal_status_t fail(record_result_t *r, rigcal_status_t st, int source, const char *what,
                            const char *detail)
{
    r->failed_source = source;
    r->ended = st == RIGCAL_STATUS_NODEV;
    snprintf(r->error, sizeof r->error, "%s: %s%s%s", what, rigcal_status_name(st),
             detail && *detail ? ": " : "", detail ? detail : "");
    return st;
}

/* Whether a dequeue status leaves the stream going (one bad frame) rather than ending it. */
static int stream_goes_on(rigcal_status_t st)
{
    return st == RIGCAL_STATUS_FORMAT || st == RIGCAL_STATUS_NOTFOUND || st == RIGCAL_STATUS_IO;
}

static rigcal_status_t write_frame(rigcal_recorder_t *rec, const record_params_t *p,
                                   record_result_t *r, const rigcal_frame_t *frame, int camera)
{
    rigcal_frame_t f = *frame;
    f.camera = camera;
    rigcal_status_t st = rigcal_recorder_write(rec, &f);
    if (st != RIGCAL_STATUS_OK)
        return fail(r, st, -1, "recorder", "writing a frame failed (the recording so far is kept)");
    r->frames++;
    if (p->on_frame)
        p->on_frame(p->user, &f);
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t run_single(rigcal_source_t *s, rigcal_recorder_t *rec,
                                  const record_params_t *p, record_result_t *r)
{
    int64_t t0 = now_ns(), last = t0;
    while (!done(p, r, r->frames, t0)) {
        rigcal_frame_t fr;
        rigcal_status_t st = rigcal_source_dequeue(s, &fr, SLICE_MS);
        if (st == RIGCAL_STATUS_TIMEOUT) {
            if (now_ns() - last > (int64_t)p->idle_timeout_ms * 1000000)
                return fail(r, st, 0, "camera 0", "no frame arrived in time");
            continue;
        }
        if (stream_goes_on(st)) {
            r->stream_errors++;
            continue;
        }
        if (st != RIGCAL_STATUS_OK)
            return fail(r, st, 0, "camera 0", rigcal_source_error(s));
        last = now_ns();
        st = write_frame(rec, p, r, &fr, 0);
        rigcal_status_t rq = rigcal_source_requeue(s, &fr);
        if (st != RIGCAL_STATUS_OK)
            return st;
        if (rq != RIGCAL_STATUS_OK)
            return fail(r, rq, 0, "camera 0", rigcal_source_error(s));
    }
    return RIGCAL_STATUS_OK;
}

/* Two free-running cameras keep a constant phase: the period from two left frames, the phase
 * from a right one, folded into (-period/2, period/2]. */
static rigcal_status_t measure_offset(rigcal_source_t *l, rigcal_source_t *rt, int timeout_ms,
                                      int64_t *offset, record_result_t *r)
{
    rigcal_frame_t a, b, c;
    rigcal_status_t st = rigcal_source_dequeue(l, &a, timeout_ms);
    if (st != RIGCAL_STATUS_OK)
        return fail(r, st, 0, "camera 0", rigcal_source_error(l));
    st = rigcal_source_dequeue(l, &b, timeout_ms);
    if (st != RIGCAL_STATUS_OK) {
        rigcal_source_requeue(l, &a);
        return fail(r, st, 0, "camera 0", rigcal_source_error(l));
    }
    st = rigcal_source_dequeue(rt, &c, timeout_ms);
    if (st != RIGCAL_STATUS_OK) {
        rigcal_source_requeue(l, &a);
        rigcal_source_requeue(l, &b);
        return fail(r, st, 1, "camera 1", rigcal_source_error(rt));
    }
    int64_t period = b.sequence > a.sequence && b.timestamp_ns > a.timestamp_ns
                         ? (b.timestamp_ns - a.timestamp_ns) / (int64_t)(b.sequence - a.sequence)
                         : 0;
    rigcal_source_requeue(l, &a);
    rigcal_source_requeue(l, &b);
    rigcal_source_requeue(rt, &c);
    if (period <= 0)
        return fail(r, RIGCAL_STATUS_DEGENERATE, 0, "camera 0",
                    "cannot measure the frame period to find the cameras' phase");
    int64_t phase = (c.timestamp_ns - b.timestamp_ns) % period;
    if (phase > period / 2)
        phase -= period;
    if (phase <= -period / 2)
        phase += period;
    *offset = phase;
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t run_pairs(rigcal_source_t *l, rigcal_source_t *rt, rigcal_recorder_t *rec,
                                 const record_params_t *p, record_result_t *r)
{
    rigcal_sync_params_t sp = p->sync;
    if (p->measure_offset) {
        rigcal_status_t st = measure_offset(l, rt, p->idle_timeout_ms, &sp.timestamp_offset_ns, r);
        if (st != RIGCAL_STATUS_OK)
            return st;
    }
    r->offset_ns = sp.timestamp_offset_ns;
    rigcal_sync_t *sync = NULL;
    rigcal_status_t st = rigcal_sync_create(&sync, l, rt, &sp);
    if (st != RIGCAL_STATUS_OK)
        return fail(r, st, -1, "sync", "bad pairing parameters");
    int64_t t0 = now_ns(), last = t0;
    while (st == RIGCAL_STATUS_OK && !done(p, r, r->pairs, t0)) {
        rigcal_frame_pair_t pair;
        rigcal_status_t got = rigcal_sync_next(sync, &pair, SLICE_MS);
        if (got == RIGCAL_STATUS_TIMEOUT) {
            if (now_ns() - last > (int64_t)p->idle_timeout_ms * 1000000)
                st = fail(r, got, -1, "sync", "no pair arrived in time");
            continue;
        }
        if (stream_goes_on(got)) {
            r->stream_errors++;
            continue;
        }
        if (got != RIGCAL_STATUS_OK) {
            /* The source that failed is the one with an error detail (each call clears it). */
            int which = *rigcal_source_error(l) ? 0 : 1;
            st = fail(r, got, which, which ? "camera 1" : "camera 0",
                      rigcal_source_error(which ? rt : l));
            continue;
        }
        last = now_ns();
        st = write_frame(rec, p, r, &pair.left, 0);
        if (st == RIGCAL_STATUS_OK)
            st = write_frame(rec, p, r, &pair.right, 1);
        if (st == RIGCAL_STATUS_OK)
            r->pairs++;
        rigcal_status_t rq = rigcal_sync_release(sync, &pair);
        if (st == RIGCAL_STATUS_OK && rq != RIGCAL_STATUS_OK)
            st = fail(r, rq, -1, "sync", "requeue failed");
    }
    rigcal_sync_stats(sync, &r->sync);
    rigcal_sync_destroy(sync);
    return st;
}

rigcal_status_t record_run(rigcal_source_t *const *sources, int n, rigcal_recorder_t *recorder,
                           const record_params_t *params, record_result_t *result)
{
    if (!sources || !recorder || !params || !result || n < 1 || n > 2 || !sources[0] ||
        (n == 2 && (!sources[1] || sources[1] == sources[0])))
        return RIGCAL_STATUS_INVAL;
    memset(result, 0, sizeof *result);
    result->failed_source = -1;
    if (n == 1)
        return run_single(sources[0], recorder, params, result);
    return run_pairs(sources[0], sources[1], recorder, params, result);
}
