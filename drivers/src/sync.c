/* SPDX-License-Identifier: MIT */
/* Stereo pairing: a two-queue merge that discards whichever head cannot have a partner. */
#include "rigcal/sync.h"

#include <stdlib.h>
#include <string.h>

#include "source_impl.h"

struct rigcal_sync {
    rigcal_source_t *src[2];
    rigcal_sync_params_t params;
    rigcal_frame_t held[2];
    int have[2];
    int seen_ts_source[2];
    rigcal_capture_ts_source_t ts_source[2];
    int warned_ts;
    rigcal_sync_stats_t stats;
    int64_t skew_sum_ns; /* |skew| summed, for the mean */
};

void rigcal_sync_params_init(rigcal_sync_params_t *params)
{
    if (!params)
        return;
    memset(params, 0, sizeof *params);
    params->mode = RIGCAL_SYNC_BY_TIMESTAMP;
    params->tolerance_ns = 1000000;
}

rigcal_status_t rigcal_sync_create(rigcal_sync_t **out, rigcal_source_t *left,
                                   rigcal_source_t *right, const rigcal_sync_params_t *params)
{
    if (!out)
        return RIGCAL_STATUS_INVAL;
    *out = NULL;
    rigcal_sync_params_t p;
    rigcal_sync_params_init(&p);
    if (params)
        p = *params;
    if (!left || !right || left == right || p.tolerance_ns <= 0 ||
        (p.mode != RIGCAL_SYNC_BY_TIMESTAMP && p.mode != RIGCAL_SYNC_BY_SEQUENCE))
        return RIGCAL_STATUS_INVAL;
    rigcal_sync_t *s = calloc(1, sizeof *s);
    if (!s)
        return RIGCAL_STATUS_NOMEM;
    s->src[0] = left;
    s->src[1] = right;
    s->params = p;
    *out = s;
    return RIGCAL_STATUS_OK;
}

static void note_ts_source(rigcal_sync_t *s, int side, rigcal_capture_ts_source_t src)
{
    if (s->seen_ts_source[side] && s->ts_source[side] == src)
        return;
    s->seen_ts_source[side] = 1;
    s->ts_source[side] = src;
    if (s->seen_ts_source[0] && s->seen_ts_source[1] && s->ts_source[0] != s->ts_source[1] &&
        !s->warned_ts) {
        /* Equal timestamps then do not mean equal exposure: a start-of-exposure stamp and an
         * end-of-frame stamp differ by the exposure plus the readout time. */
        s->warned_ts = 1;
        rigcal_log(&s->params.log, RIGCAL_LOG_WARN,
                   "sync: left timestamps mark %s, right ones %s; pairs may be offset by "
                   "exposure and readout time",
                   rigcal_capture_ts_source_name(s->ts_source[0]),
                   rigcal_capture_ts_source_name(s->ts_source[1]));
    }
}

static void give_back_unpaired(rigcal_sync_t *s, int side)
{
    (void)rigcal_source_requeue(s->src[side], &s->held[side]);
    s->have[side] = 0;
    s->stats.unpaired[side]++;
}

/* < 0: left is older (cannot pair with this right or any later one), > 0: right is older,
 * 0: a pair. */
static int compare(const rigcal_sync_t *s, const rigcal_frame_t *l, const rigcal_frame_t *r)
{
    if (s->params.mode == RIGCAL_SYNC_BY_SEQUENCE) {
        int64_t want = (int64_t)l->sequence + s->params.sequence_offset;
        int64_t got = (int64_t)r->sequence;
        return want < got ? -1 : want > got ? 1 : 0;
    }
    int64_t d = r->timestamp_ns - l->timestamp_ns - s->params.timestamp_offset_ns;
    if (d > s->params.tolerance_ns)
        return -1;
    if (d < -s->params.tolerance_ns)
        return 1;
    return 0;
}

rigcal_status_t rigcal_sync_next(rigcal_sync_t *sync, rigcal_frame_pair_t *pair, int timeout_ms)
{
    if (!sync || !pair)
        return RIGCAL_STATUS_INVAL;
    int64_t deadline =
        timeout_ms < 0 ? INT64_MAX : rigcal_source_now_ns_() + (int64_t)timeout_ms * 1000000;
    for (;;) {
        for (int side = 0; side < 2; side++) {
            if (sync->have[side])
                continue;
            int wait_ms = -1;
            if (deadline != INT64_MAX) {
                int64_t left_ns = deadline - rigcal_source_now_ns_();
                wait_ms = left_ns <= 0 ? 0 : (int)((left_ns + 999999) / 1000000);
            }
            rigcal_status_t st = rigcal_source_dequeue(sync->src[side], &sync->held[side], wait_ms);
            if (st != RIGCAL_STATUS_OK)
                return st;
            sync->have[side] = 1;
            sync->stats.dropped[side] += sync->held[side].dropped_before;
            note_ts_source(sync, side, sync->held[side].ts_source);
        }
        int c = compare(sync, &sync->held[0], &sync->held[1]);
        if (c < 0) {
            give_back_unpaired(sync, 0);
            continue;
        }
        if (c > 0) {
            give_back_unpaired(sync, 1);
            continue;
        }
        pair->left = sync->held[0];
        pair->right = sync->held[1];
        pair->skew_ns =
            pair->right.timestamp_ns - pair->left.timestamp_ns - sync->params.timestamp_offset_ns;
        sync->have[0] = sync->have[1] = 0;
        int64_t a = pair->skew_ns < 0 ? -pair->skew_ns : pair->skew_ns;
        sync->stats.pairs++;
        sync->skew_sum_ns += a;
        if (a > sync->stats.skew_max_ns)
            sync->stats.skew_max_ns = a;
        sync->stats.skew_mean_ns = sync->skew_sum_ns / (int64_t)sync->stats.pairs;
        return RIGCAL_STATUS_OK;
    }
}

rigcal_status_t rigcal_sync_release(rigcal_sync_t *sync, const rigcal_frame_pair_t *pair)
{
    if (!sync || !pair)
        return RIGCAL_STATUS_INVAL;
    rigcal_status_t a = rigcal_source_requeue(sync->src[0], &pair->left);
    rigcal_status_t b = rigcal_source_requeue(sync->src[1], &pair->right);
    return a != RIGCAL_STATUS_OK ? a : b;
}

void rigcal_sync_stats(const rigcal_sync_t *sync, rigcal_sync_stats_t *stats)
{
    if (!sync || !stats)
        return;
    *stats = sync->stats;
}

void rigcal_sync_destroy(rigcal_sync_t *sync)
{
    if (!sync)
        return;
    for (int side = 0; side < 2; side++)
        if (sync->have[side])
            (void)rigcal_source_requeue(sync->src[side], &sync->held[side]);
    free(sync);
}
