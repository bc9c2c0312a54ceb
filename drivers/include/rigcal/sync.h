/* SPDX-License-Identifier: MIT */
/* Stereo sync: pairs the frames of a left and a right source by timestamp or by sequence. */
#ifndef RIGCAL_SYNC_H
#define RIGCAL_SYNC_H

#include <stdint.h>

#include "rigcal/capture.h"
#include "rigcal/export.h"
#include "rigcal/status.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef enum {
    /* Free-running or unsynchronised cameras: a pair is two frames whose timestamps differ by at
     * most tolerance_ns. Correct while the tolerance is below half the frame period minus the
     * timestamp jitter, so that no frame is within tolerance of two others. */
    RIGCAL_SYNC_BY_TIMESTAMP = 0,
    /* Hardware-triggered cameras whose counters started on the same trigger: a pair is two
     * frames with equal sequence numbers (after sequence_offset). */
    RIGCAL_SYNC_BY_SEQUENCE = 1,
} rigcal_sync_mode_t;

/* Fill with rigcal_sync_params_init. */
typedef struct {
    rigcal_sync_mode_t mode;     /* default BY_TIMESTAMP */
    int64_t tolerance_ns;        /* BY_TIMESTAMP: largest |t_left - t_right| of a pair; default
                                  * 1 ms, suited to hardware-triggered sensors; > 0 */
    int64_t timestamp_offset_ns; /* BY_TIMESTAMP: what t_right - t_left is for a true pair: a
                                  * known latency difference (one camera stamps end of frame,
                                  * the other start of exposure) or the phase of two
                                  * free-running cameras; a pair has
                                  * |t_right - t_left - offset| <= tolerance; default 0 */
    int64_t sequence_offset; /* BY_SEQUENCE: right sequence = left sequence + offset; default 0 */
    rigcal_log_t log;        /* warnings (timestamp sources that disagree); default none */
} rigcal_sync_params_t;

/* Fills `params` with the defaults above. NULL is ignored. */
RIGCAL_API void rigcal_sync_params_init(rigcal_sync_params_t *params);

/* A left/right pair. Both frames belong to their sources: give them back with
 * rigcal_sync_release (or rigcal_source_requeue on each) before they run out of buffers. */
typedef struct {
    rigcal_frame_t left;
    rigcal_frame_t right;
    int64_t skew_ns; /* right.timestamp_ns - left.timestamp_ns - timestamp_offset_ns */
} rigcal_frame_pair_t;

/* Counts since create. Skew statistics are over the pairs' skew_ns. */
typedef struct {
    uint64_t pairs;
    int64_t skew_mean_ns; /* mean of |skew| */
    int64_t skew_max_ns;  /* largest |skew| */
    uint64_t dropped[2];  /* frames each source reported lost (sum of dropped_before) */
    uint64_t unpaired[2]; /* frames that arrived but found no partner, given back unpaired */
} rigcal_sync_stats_t;

typedef struct rigcal_sync rigcal_sync_t;

/* Creates a pairer over two STREAMING sources, left and right, which it borrows (they must
 * outlive it; it does not start, stop or close them). `params` NULL means the defaults. Returns
 * INVAL for NULL sources, the same source twice, or params out of range; NOMEM. */
RIGCAL_API rigcal_status_t rigcal_sync_create(rigcal_sync_t **out, rigcal_source_t *left,
                                              rigcal_source_t *right,
                                              const rigcal_sync_params_t *params);

/* Waits up to `timeout_ms` in total (< 0: forever) for the next pair. Frames that cannot have a
 * partner (the other side dropped theirs) are requeued and counted as unpaired; a drop on either
 * side never shifts the pairing. Holds at most one unpaired frame per side between calls.
 * Returns OK with `pair` filled; TIMEOUT; or a status from either source's dequeue (FORMAT and
 * others that let the stream go on: call again; NODEV: that source has ended or failed). On any
 * failure `pair` is untouched. */
RIGCAL_API rigcal_status_t rigcal_sync_next(rigcal_sync_t *sync, rigcal_frame_pair_t *pair,
                                            int timeout_ms);

/* Requeues both frames of `pair` to their sources. Returns the first failing requeue status. */
RIGCAL_API rigcal_status_t rigcal_sync_release(rigcal_sync_t *sync,
                                               const rigcal_frame_pair_t *pair);

/* Copies the statistics so far. */
RIGCAL_API void rigcal_sync_stats(const rigcal_sync_t *sync, rigcal_sync_stats_t *stats);

/* Requeues any held frame (when its source still streams) and frees the pairer. NULL is
 * accepted. */
RIGCAL_API void rigcal_sync_destroy(rigcal_sync_t *sync);

#ifdef __cplusplus
}
#endif

#endif
