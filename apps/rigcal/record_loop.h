/* SPDX-License-Identifier: MIT */
/* The loop behind `rigcal record`: live frames of one source, or synchronised pairs of two, into
 * a recording. Plain C over the capture API, so the real-kernel VM test runs the same code. */
#ifndef RIGCAL_RECORD_LOOP_H
#define RIGCAL_RECORD_LOOP_H

#include <signal.h>
#include <stdint.h>

#include "rigcal/capture.h"
#include "rigcal/recording.h"
#include "rigcal/sync.h"

typedef struct {
    uint64_t max_frames;         /* frames (one source) or pairs (two) to record; 0: no limit */
    int64_t max_duration_ns;     /* stop after this long; 0: no limit */
    int idle_timeout_ms;         /* a source silent this long is an error (TIMEOUT); default 3000 */
    rigcal_sync_params_t sync;   /* pairing of two sources */
    int measure_offset;          /* two free-running sources: measure their phase from the first
                                  * frames and use it as sync.timestamp_offset_ns */
    volatile sig_atomic_t *stop; /* set (by a signal handler) to end the recording; may be NULL */
    /* Called for every frame written, after it was written (e.g. to check it); may be NULL. */
    void (*on_frame)(void *user, const rigcal_frame_t *frame);
    void *user;
} record_params_t;

typedef struct {
    uint64_t frames;        /* frames written */
    uint64_t pairs;         /* pairs written (two sources) */
    uint64_t stream_errors; /* frames a source could not deliver (skipped, the stream went on) */
    rigcal_sync_stats_t sync;
    int64_t offset_ns; /* the timestamp offset used for pairing */
    int ended;         /* 1: the input ended (NODEV from a source, e.g. a replay's end) */
    int failed_source; /* the source whose error ended the recording, -1 if none */
    char error[320];   /* what ended it when not OK */
} record_result_t;

/* Fills `params` with the defaults (no limits, 3 s idle timeout, default sync). */
void record_params_init(record_params_t *params);

/* Records from `n` (1 or 2) STREAMING sources into `recorder` until a limit, `*params->stop`, or
 * the end of an input. Frames carry camera index 0 (and 1) by their position in `sources`.
 * Returns OK (also when an input ended: result->ended), or the status that stopped it: NODEV (a
 * camera is gone: result->ended, failed_source), TIMEOUT (no frame within idle_timeout_ms), IO
 * from the recorder, INVAL. What was written stays a valid recording whatever the status. */
rigcal_status_t record_run(rigcal_source_t *const *sources, int n, rigcal_recorder_t *recorder,
                           const record_params_t *params, record_result_t *result);

#endif
