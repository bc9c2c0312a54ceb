/* SPDX-License-Identifier: MIT */
/* Stereo sync over replayed recordings with injected drops and jitter, against known truth. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "rigcal/capture.h"
#include "rigcal/recording.h"
#include "rigcal/sync.h"

#include "test_tmpdir.h"

enum { N_FRAMES = 600, W = 16, H = 8 };
#define PERIOD_NS 33333333ll
#define RIGHT_OFFSET_NS 300000ll /* the right camera runs 0.3 ms late: unsynchronised sensors */
#define T0_NS 7000000000ll

typedef struct {
    char root[64];
    char rec[128];
} fixture_t;

/* The frame index is written into the pixels, so a pairing can be checked against the truth
 * without trusting sequence numbers or timestamps. */
static uint32_t frame_index(const rigcal_frame_t *fr)
{
    uint32_t v;
    memcpy(&v, fr->image.data, sizeof v);
    return v;
}

/* One recording of 2 x 600 frames, built once for the group: the costly shared input. */
static int setup(void **state)
{
    fixture_t *f = calloc(1, sizeof *f);
    if (!f)
        return -1;
    if (test_tmpdir_make(f->root, sizeof f->root, "sync"))
        return -1;
    snprintf(f->rec, sizeof f->rec, "%s/stereo", f->root);
    rigcal_recorder_t *rec;
    rigcal_recorder_params_t rp;
    rigcal_recorder_params_init(&rp);
    rp.durable = 0; /* 1200 fsyncs would test the disk, not the pairing */
    if (rigcal_recorder_create(&rec, f->rec, &rp) != RIGCAL_STATUS_OK)
        return -1;
    uint8_t px[W * H];
    for (uint32_t i = 0; i < N_FRAMES; i++)
        for (int cam = 0; cam < 2; cam++) {
            rigcal_frame_t fr = {0};
            memset(px, (int)(cam * 100 + i % 100), sizeof px);
            memcpy(px, &i, sizeof i);
            rigcal_image_wrap(&fr.image, px, W, H, W, RIGCAL_IMAGE_GREY8, 8);
            fr.camera = cam;
            /* The two counters started apart, as two free-running cameras' do. */
            fr.sequence = i + (cam ? 1000u : 0u);
            fr.timestamp_ns = T0_NS + (int64_t)i * PERIOD_NS + (cam ? RIGHT_OFFSET_NS : 0);
            if (rigcal_recorder_write(rec, &fr) != RIGCAL_STATUS_OK)
                return -1;
        }
    rigcal_recorder_destroy(rec);
    *state = f;
    return 0;
}

static int teardown(void **state)
{
    fixture_t *f = *state;
    test_tmpdir_remove(f->root);
    free(f);
    return 0;
}

static rigcal_source_t *open_side(const char *dir, int camera, double drop, int64_t jitter,
                                  uint64_t seed, rigcal_capture_ts_source_t ts)
{
    rigcal_replay_params_t p;
    rigcal_replay_params_init(&p);
    p.camera = camera;
    p.drop_rate = drop;
    p.jitter_ns = jitter;
    p.seed = seed;
    p.ts_source = ts;
    rigcal_source_t *s;
    assert_int_equal(rigcal_replay_source_create(&s, dir, &p), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_OK);
    rigcal_capture_config_t cfg = {0};
    assert_int_equal(rigcal_source_configure(s, &cfg, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_start(s), RIGCAL_STATUS_OK);
    return s;
}

/* Which frame indices a source configured this way delivers: the truth of the drops. */
static int delivered(const char *dir, int camera, uint64_t seed, uint8_t *got)
{
    rigcal_source_t *s = open_side(dir, camera, 0.05, 2000000, seed, RIGCAL_CAPTURE_TS_UNKNOWN);
    memset(got, 0, N_FRAMES);
    int n = 0;
    rigcal_frame_t fr;
    while (rigcal_source_dequeue(s, &fr, 0) == RIGCAL_STATUS_OK) {
        got[frame_index(&fr)] = 1;
        n++;
        rigcal_source_requeue(s, &fr);
    }
    rigcal_source_destroy(s);
    return n;
}

typedef struct {
    uint64_t pairs, mispaired, missed, pairable;
    rigcal_sync_stats_t stats;
    int n_left, n_right;
} outcome_t;

static void run_sync(const fixture_t *f, const rigcal_sync_params_t *sp, outcome_t *o)
{
    static uint8_t got_l[N_FRAMES], got_r[N_FRAMES], paired[N_FRAMES];
    memset(o, 0, sizeof *o);
    memset(paired, 0, sizeof paired);
    o->n_left = delivered(f->rec, 0, 11, got_l);
    o->n_right = delivered(f->rec, 1, 12, got_r);
    rigcal_source_t *l = open_side(f->rec, 0, 0.05, 2000000, 11, RIGCAL_CAPTURE_TS_UNKNOWN);
    rigcal_source_t *r = open_side(f->rec, 1, 0.05, 2000000, 12, RIGCAL_CAPTURE_TS_UNKNOWN);
    rigcal_sync_t *sync;
    assert_int_equal(rigcal_sync_create(&sync, l, r, sp), RIGCAL_STATUS_OK);
    rigcal_frame_pair_t pair;
    rigcal_status_t st;
    while ((st = rigcal_sync_next(sync, &pair, 0)) == RIGCAL_STATUS_OK) {
        uint32_t li = frame_index(&pair.left), ri = frame_index(&pair.right);
        o->pairs++;
        if (li != ri)
            o->mispaired++;
        else
            paired[li] = 1;
        assert_int_equal(pair.skew_ns, pair.right.timestamp_ns - pair.left.timestamp_ns -
                                           sp->timestamp_offset_ns);
        assert_int_equal(rigcal_sync_release(sync, &pair), RIGCAL_STATUS_OK);
    }
    assert_int_equal(st, RIGCAL_STATUS_NODEV); /* a recording ended */
    rigcal_sync_stats(sync, &o->stats);
    /* When either side ends, every frame of it has met its partner, so no end effect. */
    for (uint32_t i = 0; i < N_FRAMES; i++)
        if (got_l[i] && got_r[i]) {
            o->pairable++;
            if (!paired[i])
                o->missed++;
        }
    rigcal_sync_destroy(sync);
    rigcal_source_destroy(l);
    rigcal_source_destroy(r);
}

/* The figure of issue 6: 5 % drops and 2 ms jitter on each side, zero mis-paired frames, every
 * pairable frame paired. The tolerance must cover 2 x 2 ms of jitter plus the 0.3 ms offset and
 * stay below half the 33 ms period. */
static void test_sync_timestamp_pairs_every_pairable_frame(void **state)
{
    const fixture_t *f = *state;
    rigcal_sync_params_t sp;
    rigcal_sync_params_init(&sp);
    sp.tolerance_ns = 5000000;
    outcome_t o;
    run_sync(f, &sp, &o);
    print_message("sync by timestamp: %d left / %d right delivered of %d, %llu pairable, "
                  "%llu paired, %llu mis-paired, %llu missed; skew mean %.3f ms max %.3f ms; "
                  "dropped %llu/%llu, unpaired %llu/%llu\n",
                  o.n_left, o.n_right, N_FRAMES, (unsigned long long)o.pairable,
                  (unsigned long long)o.pairs, (unsigned long long)o.mispaired,
                  (unsigned long long)o.missed, (double)o.stats.skew_mean_ns * 1e-6,
                  (double)o.stats.skew_max_ns * 1e-6, (unsigned long long)o.stats.dropped[0],
                  (unsigned long long)o.stats.dropped[1], (unsigned long long)o.stats.unpaired[0],
                  (unsigned long long)o.stats.unpaired[1]);
    /* The drops really happened on both sides, at about 5 %. */
    assert_in_range(N_FRAMES - o.n_left, 12, 60);
    assert_in_range(N_FRAMES - o.n_right, 12, 60);
    assert_int_equal(o.mispaired, 0);
    assert_int_equal(o.missed, 0);
    assert_int_equal(o.pairs, o.pairable);
    assert_int_equal(o.stats.pairs, o.pairs);
    assert_true(o.stats.skew_max_ns <= 4000000 + RIGHT_OFFSET_NS);
    assert_true(o.stats.skew_max_ns > 2000000); /* the jitter is there */
    assert_true(o.stats.skew_mean_ns > 0 && o.stats.skew_mean_ns < o.stats.skew_max_ns);
    /* Every delivered frame is either paired or counted unpaired (up to the one held at the
     * end), and every lost one is counted dropped. */
    assert_in_range((int64_t)o.stats.unpaired[0] + (int64_t)o.pairs, o.n_left - 2, o.n_left);
    assert_in_range((int64_t)o.stats.unpaired[1] + (int64_t)o.pairs, o.n_right - 2, o.n_right);
    assert_true(o.stats.dropped[0] > 0 && o.stats.dropped[1] > 0);
    assert_true(o.stats.dropped[0] <= (uint64_t)(N_FRAMES - o.n_left));
}

/* Trigger mode: pairs by sequence number, whatever the timestamps say. */
static void test_sync_sequence_pairs_every_pairable_frame(void **state)
{
    const fixture_t *f = *state;
    rigcal_sync_params_t sp;
    rigcal_sync_params_init(&sp);
    sp.mode = RIGCAL_SYNC_BY_SEQUENCE;
    sp.sequence_offset = 1000;
    outcome_t o;
    run_sync(f, &sp, &o);
    print_message("sync by sequence: %llu pairable, %llu paired, %llu mis-paired, %llu missed\n",
                  (unsigned long long)o.pairable, (unsigned long long)o.pairs,
                  (unsigned long long)o.mispaired, (unsigned long long)o.missed);
    assert_true(o.pairable > 500);
    assert_int_equal(o.mispaired, 0);
    assert_int_equal(o.missed, 0);
    assert_int_equal(o.pairs, o.pairable);
}

/* The check above can fail: a tolerance tighter than the jitter misses pairs (and still never
 * mis-pairs, since 1 ms is far below half a period). */
static void test_sync_tight_tolerance_misses_jittered_pairs(void **state)
{
    const fixture_t *f = *state;
    rigcal_sync_params_t sp;
    rigcal_sync_params_init(&sp);
    assert_int_equal(sp.tolerance_ns, 1000000);
    outcome_t o;
    run_sync(f, &sp, &o);
    assert_int_equal(o.mispaired, 0);
    assert_true(o.missed > 50);
    assert_true(o.stats.skew_max_ns <= 1000000);
}

/* A known offset between the cameras (here the 0.3 ms the right one runs late) is taken out
 * before the tolerance applies, and out of the reported skew. */
static void test_sync_timestamp_offset_is_taken_out(void **state)
{
    const fixture_t *f = *state;
    rigcal_sync_params_t sp;
    rigcal_sync_params_init(&sp);
    sp.tolerance_ns = 100000; /* tighter than the 0.3 ms offset */
    for (int with_offset = 0; with_offset < 2; with_offset++) {
        sp.timestamp_offset_ns = with_offset ? RIGHT_OFFSET_NS : 0;
        rigcal_source_t *l = open_side(f->rec, 0, 0, 0, 1, RIGCAL_CAPTURE_TS_UNKNOWN);
        rigcal_source_t *r = open_side(f->rec, 1, 0, 0, 1, RIGCAL_CAPTURE_TS_UNKNOWN);
        rigcal_sync_t *sync;
        assert_int_equal(rigcal_sync_create(&sync, l, r, &sp), RIGCAL_STATUS_OK);
        rigcal_frame_pair_t pair;
        int pairs = 0;
        while (rigcal_sync_next(sync, &pair, 0) == RIGCAL_STATUS_OK) {
            assert_int_equal(frame_index(&pair.left), frame_index(&pair.right));
            assert_int_equal(pair.skew_ns, 0);
            pairs++;
            rigcal_sync_release(sync, &pair);
        }
        assert_int_equal(pairs, with_offset ? N_FRAMES : 0);
        rigcal_sync_destroy(sync);
        rigcal_source_destroy(l);
        rigcal_source_destroy(r);
    }
}

typedef struct {
    int warnings;
    char last[512];
} sink_t;

static void collect(void *user, rigcal_log_level_t level, const char *message)
{
    sink_t *s = user;
    if (level == RIGCAL_LOG_WARN)
        s->warnings++;
    snprintf(s->last, sizeof s->last, "%s", message);
}

static void test_sync_warns_when_timestamp_sources_disagree(void **state)
{
    const fixture_t *f = *state;
    sink_t sink = {0};
    rigcal_sync_params_t sp;
    rigcal_sync_params_init(&sp);
    sp.tolerance_ns = 5000000;
    sp.log = (rigcal_log_t){collect, &sink, RIGCAL_LOG_DEBUG};
    for (int disagree = 0; disagree < 2; disagree++) {
        rigcal_source_t *l = open_side(f->rec, 0, 0, 0, 1, RIGCAL_CAPTURE_TS_START_OF_EXPOSURE);
        rigcal_source_t *r = open_side(f->rec, 1, 0, 0, 1,
                                       disagree ? RIGCAL_CAPTURE_TS_END_OF_FRAME
                                                : RIGCAL_CAPTURE_TS_START_OF_EXPOSURE);
        rigcal_sync_t *sync;
        assert_int_equal(rigcal_sync_create(&sync, l, r, &sp), RIGCAL_STATUS_OK);
        for (int i = 0; i < 10; i++) {
            rigcal_frame_pair_t pair;
            assert_int_equal(rigcal_sync_next(sync, &pair, 0), RIGCAL_STATUS_OK);
            assert_int_equal(frame_index(&pair.left), (uint32_t)i);
            assert_int_equal(rigcal_sync_release(sync, &pair), RIGCAL_STATUS_OK);
        }
        rigcal_sync_destroy(sync);
        rigcal_source_destroy(l);
        rigcal_source_destroy(r);
        assert_int_equal(sink.warnings, disagree); /* once, not once per frame */
    }
    assert_non_null(strstr(sink.last, "start-of-exposure"));
    assert_non_null(strstr(sink.last, "end-of-frame"));
}

/* A stream error on one side comes out of next() and the pairing carries on unshifted. */
static void test_sync_passes_stream_errors_and_goes_on(void **state)
{
    const fixture_t *f = *state;
    char dir[160];
    snprintf(dir, sizeof dir, "%s/torn", f->root);
    mkdir(dir, 0777);
    char p[256];
    snprintf(p, sizeof p, "%s/frames.csv", dir);
    FILE *fp = fopen(p, "wb");
    assert_non_null(fp);
    fputs("camera,sequence,timestamp_ns,file\n", fp);
    for (int i = 0; i < 6; i++) {
        /* frame 2 of the right camera is corrupt: frames.csv itself is not a PGM */
        fprintf(fp, "1,%d,%lld,%s\n", 1000 + i, T0_NS + i * PERIOD_NS + RIGHT_OFFSET_NS,
                i == 2 ? "frames.csv" : "r.pgm");
    }
    fclose(fp);
    rigcal_sync_params_t sp;
    rigcal_sync_params_init(&sp);
    rigcal_source_t *l, *r;
    l = open_side(f->rec, 0, 0, 0, 1, RIGCAL_CAPTURE_TS_UNKNOWN);
    snprintf(p, sizeof p, "%s/r.pgm", dir);
    fp = fopen(p, "wb");
    assert_non_null(fp);
    fprintf(fp, "P5 %d %d 255 ", W, H);
    for (int i = 0; i < W * H; i++)
        fputc(7, fp);
    fclose(fp);
    r = open_side(dir, 1, 0, 0, 1, RIGCAL_CAPTURE_TS_UNKNOWN);
    rigcal_sync_t *sync;
    assert_int_equal(rigcal_sync_create(&sync, l, r, &sp), RIGCAL_STATUS_OK);
    rigcal_frame_pair_t pair;
    int seen_error = 0;
    uint32_t lefts[8];
    int n = 0;
    rigcal_status_t st;
    while ((st = rigcal_sync_next(sync, &pair, 0)) != RIGCAL_STATUS_NODEV) {
        if (st == RIGCAL_STATUS_FORMAT) {
            seen_error++;
            continue;
        }
        assert_int_equal(st, RIGCAL_STATUS_OK);
        assert_int_equal(pair.right.sequence - 1000, frame_index(&pair.left));
        lefts[n++] = frame_index(&pair.left);
        rigcal_sync_release(sync, &pair);
    }
    assert_int_equal(seen_error, 1);
    assert_int_equal(n, 5);
    assert_int_equal(lefts[2], 3); /* frame 2 unpaired, the rest in step */
    rigcal_sync_stats_t stats;
    rigcal_sync_stats(sync, &stats);
    assert_int_equal(stats.unpaired[0], 1);
    assert_int_equal(stats.dropped[1], 1);
    rigcal_sync_destroy(sync);
    rigcal_source_destroy(l);
    rigcal_source_destroy(r);
}

static void test_sync_create_checks_arguments(void **state)
{
    const fixture_t *f = *state;
    rigcal_source_t *l = open_side(f->rec, 0, 0, 0, 1, RIGCAL_CAPTURE_TS_UNKNOWN);
    rigcal_sync_t *sync;
    rigcal_sync_params_t sp;
    rigcal_sync_params_init(&sp);
    assert_int_equal(rigcal_sync_create(&sync, l, l, &sp), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_sync_create(&sync, l, NULL, &sp), RIGCAL_STATUS_INVAL);
    sp.tolerance_ns = 0;
    rigcal_source_t *r = open_side(f->rec, 1, 0, 0, 1, RIGCAL_CAPTURE_TS_UNKNOWN);
    assert_int_equal(rigcal_sync_create(&sync, l, r, &sp), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_sync_next(NULL, NULL, 0), RIGCAL_STATUS_INVAL);
    rigcal_sync_destroy(NULL);
    rigcal_source_destroy(l);
    rigcal_source_destroy(r);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_sync_timestamp_pairs_every_pairable_frame),
        cmocka_unit_test(test_sync_sequence_pairs_every_pairable_frame),
        cmocka_unit_test(test_sync_tight_tolerance_misses_jittered_pairs),
        cmocka_unit_test(test_sync_timestamp_offset_is_taken_out),
        cmocka_unit_test(test_sync_warns_when_timestamp_sources_disagree),
        cmocka_unit_test(test_sync_passes_stream_errors_and_goes_on),
        cmocka_unit_test(test_sync_create_checks_arguments),
    };
    return cmocka_run_group_tests(tests, setup, teardown);
}
