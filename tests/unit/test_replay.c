/* SPDX-License-Identifier: MIT */
/* Replay and recorder: bit-exact round trips, bad recordings reported in order, drops, pacing. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "rigcal/capture.h"
#include "rigcal/recording.h"

#include "test_tmpdir.h"

typedef test_tmpdir_fixture_t fixture_t;

static int setup(void **state)
{
    return test_tmpdir_fixture_setup(state, "replay");
}

static int teardown(void **state)
{
    return test_tmpdir_fixture_teardown(state);
}

/* A fresh folder name under the fixture's root for each recording. */
static const char *new_dir(fixture_t *f)
{
    snprintf(f->path, sizeof f->path, "%s/rec%u", f->root, f->n++);
    return f->path;
}

static void write_bytes(const char *dir, const char *name, const char *bytes, size_t n)
{
    char p[256];
    snprintf(p, sizeof p, "%s/%s", dir, name);
    FILE *fp = fopen(p, "wb");
    assert_non_null(fp);
    assert_int_equal(fwrite(bytes, 1, n, fp), n);
    fclose(fp);
}

/* String literals, which may hold NUL bytes: their size, not strlen, is the file's length. */
#define write_text(dir, name, literal) write_bytes(dir, name, literal, sizeof(literal) - 1)

/* Deterministic pixels that differ per frame and per pixel, covering every bit of the depth. */
static void fill(rigcal_image_t *im, uint32_t seed)
{
    uint32_t x = seed * 2654435761u + 12345u;
    for (int32_t y = 0; y < im->height; y++) {
        uint8_t *row = rigcal_image_row(im, y);
        for (int32_t u = 0; u < im->width; u++) {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            if (im->format == RIGCAL_IMAGE_GREY8)
                row[u] = (uint8_t)x;
            else
                ((uint16_t *)(void *)row)[u] = (uint16_t)(x & ((1u << im->bits) - 1));
        }
    }
}

static int same_pixels(const rigcal_image_t *a, const rigcal_image_t *b)
{
    if (a->width != b->width || a->height != b->height || a->format != b->format ||
        a->bits != b->bits)
        return 0;
    size_t row = (size_t)a->width * rigcal_image_format_bytes(a->format);
    for (int32_t y = 0; y < a->height; y++)
        if (memcmp(rigcal_image_row(a, y), rigcal_image_row(b, y), row) != 0)
            return 0;
    return 1;
}

static rigcal_source_t *open_replay(const char *dir, const rigcal_replay_params_t *p,
                                    uint32_t buffers)
{
    rigcal_source_t *s = NULL;
    assert_int_equal(rigcal_replay_source_create(&s, dir, p), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_OK);
    rigcal_capture_config_t cfg = {0};
    cfg.buffer_count = buffers;
    assert_int_equal(rigcal_source_configure(s, &cfg, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_start(s), RIGCAL_STATUS_OK);
    return s;
}

static void round_trip(fixture_t *f, rigcal_image_format_t format, int32_t bits)
{
    const char *dir = new_dir(f);
    rigcal_recorder_t *rec;
    assert_int_equal(rigcal_recorder_create(&rec, dir, NULL), RIGCAL_STATUS_OK);
    enum { N = 12, W = 37, H = 11 };
    size_t bpp = rigcal_image_format_bytes(format);
    size_t stride = W * bpp + 6; /* a padded stride, as V4L2 buffers have */
    static uint8_t pix[2][N][H * (W * 2 + 6)];
    rigcal_image_t truth[2][N];
    /* Sequence gaps every 5th frame: the recording keeps them, replay reports them. */
    for (int i = 0; i < N; i++)
        for (int cam = 0; cam < 2; cam++) {
            rigcal_frame_t fr = {0};
            assert_int_equal(rigcal_image_wrap(&fr.image, pix[cam][i], W, H, stride, format, bits),
                             RIGCAL_STATUS_OK);
            fill(&fr.image, (uint32_t)(i * 2 + cam));
            truth[cam][i] = fr.image;
            fr.camera = cam;
            fr.sequence = (uint64_t)(i + i / 5);
            fr.timestamp_ns = 5000000000 + (int64_t)fr.sequence * 33333333 + cam * 250000;
            assert_int_equal(rigcal_recorder_write(rec, &fr), RIGCAL_STATUS_OK);
        }
    assert_int_equal(rigcal_recorder_frames(rec), 2 * N);
    rigcal_recorder_destroy(rec);

    for (int cam = 0; cam < 2; cam++) {
        rigcal_replay_params_t p;
        rigcal_replay_params_init(&p);
        p.camera = cam;
        rigcal_source_t *s = open_replay(dir, &p, 2);
        for (int i = 0; i < N; i++) {
            rigcal_frame_t fr;
            assert_int_equal(rigcal_source_dequeue(s, &fr, 0), RIGCAL_STATUS_OK);
            assert_int_equal(fr.camera, cam);
            assert_int_equal(fr.sequence, (uint64_t)(i + i / 5));
            assert_int_equal(fr.timestamp_ns,
                             5000000000 + (int64_t)fr.sequence * 33333333 + cam * 250000);
            assert_int_equal(fr.dropped_before, (i > 0 && i % 5 == 0) ? 1 : 0);
            assert_true(same_pixels(&fr.image, &truth[cam][i]));
            assert_int_equal(rigcal_source_requeue(s, &fr), RIGCAL_STATUS_OK);
        }
        rigcal_frame_t fr;
        assert_int_equal(rigcal_source_dequeue(s, &fr, 0), RIGCAL_STATUS_NODEV);
        rigcal_source_destroy(s);
    }
}

static void test_replay_record_then_replay_is_bit_exact_8bit(void **state)
{
    round_trip(*state, RIGCAL_IMAGE_GREY8, 8);
}

static void test_replay_record_then_replay_is_bit_exact_10bit(void **state)
{
    round_trip(*state, RIGCAL_IMAGE_GREY16, 10);
}

static void test_replay_record_then_replay_is_bit_exact_16bit(void **state)
{
    round_trip(*state, RIGCAL_IMAGE_GREY16, 16);
}

static void test_replay_config_is_the_recordings(void **state)
{
    fixture_t *f = *state;
    const char *dir = new_dir(f);
    mkdir(dir, 0777);
    write_text(dir, "a.pgm", "P5\n# a comment\n3 2\n1023\n\0\1\0\2\0\3\3\377\0\4\0\5");
    write_text(dir, "frames.csv", "camera,sequence,timestamp_ns,file\r\n0,1,10,a.pgm\r\n");
    rigcal_source_t *s;
    assert_int_equal(rigcal_replay_source_create(&s, dir, NULL), RIGCAL_STATUS_OK);
    rigcal_source_info_t info;
    assert_int_equal(rigcal_source_probe(s, &info), RIGCAL_STATUS_OK);
    assert_string_equal(info.backend, "replay");
    assert_int_equal(info.frames, 1);
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_OK);
    rigcal_capture_config_t cfg = {640, 480, RIGCAL_CAPTURE_PIXFMT_YUYV, 3, 0};
    rigcal_capture_config_result_t res;
    assert_int_equal(rigcal_source_try_config(s, &cfg, &res), RIGCAL_STATUS_OK);
    assert_int_equal(res, RIGCAL_CAPTURE_CONFIG_ADJUSTED);
    assert_int_equal(cfg.width, 3);
    assert_int_equal(cfg.height, 2);
    assert_int_equal(cfg.pixfmt, RIGCAL_CAPTURE_PIXFMT_Y10);
    assert_int_equal(cfg.stride_bytes, 6);
    assert_int_equal(rigcal_source_configure(s, &cfg, &res), RIGCAL_STATUS_OK);
    assert_int_equal(res, RIGCAL_CAPTURE_CONFIG_VALID);
    assert_int_equal(rigcal_source_start(s), RIGCAL_STATUS_OK);
    rigcal_frame_t fr;
    assert_int_equal(rigcal_source_dequeue(s, &fr, 0), RIGCAL_STATUS_OK);
    assert_int_equal(fr.image.format, RIGCAL_IMAGE_GREY16);
    assert_int_equal(fr.image.bits, 10);
    const uint16_t *px = fr.image.data;
    assert_int_equal(px[0], 1);
    assert_int_equal(px[3], 0x3ff);
    assert_int_equal(px[5], 5);
    rigcal_source_destroy(s);
}

/* Every kind of bad input, each reported at its place in the stream with its file and line, and
 * the good frames around them still delivered. */
static void test_replay_bad_input_reported_in_order_and_skipped(void **state)
{
    fixture_t *f = *state;
    const char *dir = new_dir(f);
    mkdir(dir, 0777);
#define GOOD "P5 2 2 255 abcd"
    write_text(dir, "g1.pgm", GOOD);
    write_text(dir, "g2.pgm", GOOD);
    write_text(dir, "g3.pgm", GOOD);
    write_text(dir, "g4.pgm", GOOD);
    write_text(dir, "other.pgm", GOOD);
    write_text(dir, "bad_magic.pgm", "P2 2 2 255 1 2 3 4");
    write_text(dir, "short.pgm", "P5 2 2 255 abc");
    write_text(dir, "long.pgm", "P5 2 2 255 abcde");
    write_text(dir, "big.pgm", "P5 3 2 255 abcdef");
    write_text(dir, "over.pgm",
               "P5 2 2 100 a\x7f"
               "cd");
    write_text(dir, "frames.csv",
               "camera,sequence,timestamp_ns,file\n"
               "0,0,100,g1.pgm\n"         /* 2 */
               "1,0,100,other.pgm\n"      /* 3: other camera */
               "0,1,200\n"                /* 4: 3 fields */
               "0,2,300,missing.pgm\n"    /* 5 */
               "0,3,400,bad_magic.pgm\n"  /* 6 */
               "0,4,500,g2.pgm\n"         /* 7 */
               "0,4,600,g2.pgm\n"         /* 8: duplicate */
               "0,3,700,g2.pgm\n"         /* 9: goes back */
               "0,5,450,g2.pgm\n"         /* 10: time goes back */
               "x,6,800,g2.pgm\n"         /* 11: camera not a number */
               "0,7,900,../g2.pgm\n"      /* 12: escapes the folder */
               "0,8,1000,short.pgm\n"     /* 13 */
               "0,9,1100,long.pgm\n"      /* 14 */
               "0,10,1200,big.pgm\n"      /* 15: another size */
               "0,11,1300,over.pgm\n"     /* 16: sample > maxval */
               "0,-12,1400,g3.pgm\n"      /* 17: negative */
               "0,13,1500,g3.pgm\n"       /* 18 */
               "0,14,1600,g4.pgm,extra\n" /* 19: 5 fields */
               "0,15,1700,g4.pgm");       /* 20: no newline */
    struct {
        rigcal_status_t st;
        const char *detail;
        uint64_t sequence;
        uint32_t dropped;
    } want[] = {
        {RIGCAL_STATUS_OK, NULL, 0, 0},
        {RIGCAL_STATUS_FORMAT, "frames.csv:4: expected 4 fields", 0, 0},
        {RIGCAL_STATUS_NOTFOUND, "frames.csv:5: ", 0, 0},
        {RIGCAL_STATUS_FORMAT, "frames.csv:6: ", 0, 0},
        {RIGCAL_STATUS_OK, NULL, 4, 3},
        {RIGCAL_STATUS_FORMAT, "frames.csv:8: duplicate sequence 4", 0, 0},
        {RIGCAL_STATUS_FORMAT, "frames.csv:9: sequence 3 goes back", 0, 0},
        {RIGCAL_STATUS_FORMAT, "frames.csv:10: timestamp 450 goes back", 0, 0},
        {RIGCAL_STATUS_FORMAT, "frames.csv:11: camera is not", 0, 0},
        {RIGCAL_STATUS_FORMAT, "frames.csv:12: file must be", 0, 0},
        {RIGCAL_STATUS_FORMAT, "frames.csv:13: ", 0, 0},
        {RIGCAL_STATUS_FORMAT, "frames.csv:14: ", 0, 0},
        {RIGCAL_STATUS_FORMAT, "frames.csv:15: ", 0, 0},
        {RIGCAL_STATUS_FORMAT, "frames.csv:16: ", 0, 0},
        {RIGCAL_STATUS_FORMAT, "frames.csv:17: sequence is not", 0, 0},
        {RIGCAL_STATUS_OK, NULL, 13, 8},
        {RIGCAL_STATUS_FORMAT, "frames.csv:19: expected 4 fields", 0, 0},
        {RIGCAL_STATUS_FORMAT, "frames.csv:20: truncated", 0, 0},
        {RIGCAL_STATUS_NODEV, "end of recording", 0, 0},
    };
    rigcal_source_t *s = open_replay(dir, NULL, 1);
    for (size_t i = 0; i < sizeof want / sizeof want[0]; i++) {
        rigcal_frame_t fr;
        rigcal_status_t st = rigcal_source_dequeue(s, &fr, 0);
        assert_int_equal(st, want[i].st);
        if (want[i].detail)
            assert_non_null(strstr(rigcal_source_error(s), want[i].detail));
        if (st == RIGCAL_STATUS_OK) {
            assert_int_equal(fr.sequence, want[i].sequence);
            assert_int_equal(fr.dropped_before, want[i].dropped);
            assert_memory_equal(fr.image.data, "abcd", 4);
            assert_int_equal(rigcal_source_requeue(s, &fr), RIGCAL_STATUS_OK);
        }
    }
    rigcal_source_destroy(s);
}

static void test_replay_open_fails_on_a_bad_recording(void **state)
{
    fixture_t *f = *state;
    rigcal_source_t *s;
    const char *dir = new_dir(f);
    assert_int_equal(rigcal_replay_source_create(&s, dir, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_NOTFOUND); /* no folder */
    assert_non_null(strstr(rigcal_source_error(s), "frames.csv"));
    mkdir(dir, 0777);
    write_text(dir, "frames.csv", "cam,seq,ts,file\n0,0,1,a.pgm\n");
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_FORMAT);
    assert_non_null(strstr(rigcal_source_error(s), "frames.csv:1: header"));
    write_text(dir, "frames.csv", "");
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_FORMAT);
    write_text(dir, "frames.csv", "camera,sequence,timestamp_ns,file\n1,0,1,a.pgm\n");
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_NOTFOUND); /* no camera 0 */
    assert_non_null(strstr(rigcal_source_error(s), "no frames of camera 0"));
    write_text(dir, "frames.csv", "camera,sequence,timestamp_ns,file\n0,0,1,a.pgm\n");
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_NOTFOUND); /* no readable frame */
    write_text(dir, "a.pgm", "P5 1 1 255 z");
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_OK);
    assert_string_equal(rigcal_source_state_name(s), "open");
    rigcal_source_destroy(s);

    rigcal_replay_params_t p;
    rigcal_replay_params_init(&p);
    p.drop_rate = 1.5;
    assert_int_equal(rigcal_replay_source_create(&s, dir, &p), RIGCAL_STATUS_INVAL);
    rigcal_replay_params_init(&p);
    p.camera = 16;
    assert_int_equal(rigcal_replay_source_create(&s, dir, &p), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_replay_source_create(&s, NULL, NULL), RIGCAL_STATUS_INVAL);
}

/* Writes a one-camera recording of `n` 4x4 frames, 10 ms apart, sequence = index. */
static void write_plain(const char *dir, int n)
{
    rigcal_recorder_t *rec;
    rigcal_recorder_params_t rp;
    rigcal_recorder_params_init(&rp);
    rp.durable = 0; /* the crash test below needs no power-loss guarantee */
    assert_int_equal(rigcal_recorder_create(&rec, dir, &rp), RIGCAL_STATUS_OK);
    uint8_t px[16];
    for (int i = 0; i < n; i++) {
        rigcal_frame_t fr = {0};
        memset(px, i, sizeof px);
        assert_int_equal(rigcal_image_wrap(&fr.image, px, 4, 4, 4, RIGCAL_IMAGE_GREY8, 8),
                         RIGCAL_STATUS_OK);
        fr.sequence = (uint64_t)i;
        fr.timestamp_ns = 1000000000 + (int64_t)i * 10000000;
        assert_int_equal(rigcal_recorder_write(rec, &fr), RIGCAL_STATUS_OK);
    }
    rigcal_recorder_destroy(rec);
}

typedef struct {
    int n;
    uint64_t seq[1000];
    int64_t ts[1000];
    uint64_t dropped;
} played_t;

static void play(const char *dir, const rigcal_replay_params_t *p, played_t *out)
{
    memset(out, 0, sizeof *out);
    rigcal_source_t *s = open_replay(dir, p, 4);
    rigcal_frame_t fr;
    rigcal_status_t st;
    while ((st = rigcal_source_dequeue(s, &fr, 0)) == RIGCAL_STATUS_OK) {
        assert_int_equal(((uint8_t *)fr.image.data)[0], (uint8_t)fr.sequence);
        out->seq[out->n] = fr.sequence;
        out->ts[out->n++] = fr.timestamp_ns;
        out->dropped += fr.dropped_before;
        assert_int_equal(rigcal_source_requeue(s, &fr), RIGCAL_STATUS_OK);
    }
    assert_int_equal(st, RIGCAL_STATUS_NODEV);
    rigcal_source_destroy(s);
}

static void test_replay_drops_and_jitter_are_seeded(void **state)
{
    fixture_t *f = *state;
    const char *dir = new_dir(f);
    write_plain(dir, 1000);
    rigcal_replay_params_t p;
    rigcal_replay_params_init(&p);
    p.drop_rate = 0.05;
    p.jitter_ns = 2000000;
    p.seed = 42;
    static played_t a, b, c;
    play(dir, &p, &a);
    play(dir, &p, &b);
    p.seed = 43;
    play(dir, &p, &c);
    assert_int_equal(a.n, b.n);
    assert_memory_equal(a.seq, b.seq, sizeof a.seq);
    assert_memory_equal(a.ts, b.ts, sizeof a.ts);
    assert_true(memcmp(a.seq, c.seq, sizeof a.seq) != 0);
    /* 5 % of 1000: binomial sd 6.9, so 20..80 is beyond 4 sd either side. */
    assert_in_range(1000 - a.n, 20, 80);
    assert_int_equal(a.dropped + (uint64_t)a.n, a.seq[a.n - 1] + 1);
    int64_t max_dev = 0, sum = 0;
    for (int i = 0; i < a.n; i++) {
        int64_t d = a.ts[i] - (1000000000 + (int64_t)a.seq[i] * 10000000);
        assert_in_range(d + 2000000, 0, 4000000);
        max_dev = d < 0 ? (-d > max_dev ? -d : max_dev) : (d > max_dev ? d : max_dev);
        sum += d;
    }
    assert_true(max_dev > 1800000); /* it does jitter, over the whole range */
    assert_true(llabs(sum / a.n) < 200000);
}

static void test_replay_paced_follows_the_timestamps(void **state)
{
    fixture_t *f = *state;
    const char *dir = new_dir(f);
    write_plain(dir, 6); /* 50 ms from first to last */
    rigcal_replay_params_t p;
    rigcal_replay_params_init(&p);
    p.paced = 1;
    rigcal_source_t *s = open_replay(dir, &p, 2);
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    rigcal_frame_t fr;
    assert_int_equal(rigcal_source_dequeue(s, &fr, 0), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_requeue(s, &fr), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_dequeue(s, &fr, 0), RIGCAL_STATUS_TIMEOUT); /* not yet due */
    for (int i = 1; i < 6; i++) {
        assert_int_equal(rigcal_source_dequeue(s, &fr, 1000), RIGCAL_STATUS_OK);
        assert_int_equal(fr.sequence, (uint64_t)i);
        assert_int_equal(rigcal_source_requeue(s, &fr), RIGCAL_STATUS_OK);
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    double ms = (double)(t1.tv_sec - t0.tv_sec) * 1e3 + (double)(t1.tv_nsec - t0.tv_nsec) * 1e-6;
    assert_true(ms >= 49.0);
    assert_true(ms < 1000.0);
    rigcal_source_destroy(s);
}

static void test_replay_recorder_refuses_bad_writes(void **state)
{
    fixture_t *f = *state;
    const char *dir = new_dir(f);
    rigcal_recorder_t *rec;
    assert_int_equal(rigcal_recorder_create(&rec, dir, NULL), RIGCAL_STATUS_OK);
    rigcal_recorder_t *again;
    assert_int_equal(rigcal_recorder_create(&again, dir, NULL), RIGCAL_STATUS_STATE);
    uint16_t px[4] = {1, 2, 3, 4};
    rigcal_frame_t fr = {0};
    assert_int_equal(rigcal_image_wrap(&fr.image, px, 2, 2, 4, RIGCAL_IMAGE_GREY16, 12),
                     RIGCAL_STATUS_OK);
    fr.sequence = 5;
    assert_int_equal(rigcal_recorder_write(rec, &fr), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_recorder_write(rec, &fr), RIGCAL_STATUS_INVAL); /* same sequence */
    fr.sequence = 6;
    fr.camera = 16;
    assert_int_equal(rigcal_recorder_write(rec, &fr), RIGCAL_STATUS_INVAL);
    fr.camera = 1;
    fr.image.bits = 8; /* would read back as an 8-bit frame */
    assert_int_equal(rigcal_recorder_write(rec, &fr), RIGCAL_STATUS_INVAL);
    fr.image.bits = 12;
    px[3] = 4096; /* above 12 bits: the file would not read back */
    assert_int_equal(rigcal_recorder_write(rec, &fr), RIGCAL_STATUS_INVAL);
    px[3] = 4095;
    fr.image.stride_bytes = 1;
    assert_int_equal(rigcal_recorder_write(rec, &fr), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_recorder_frames(rec), 1);
    rigcal_recorder_destroy(rec);
    rigcal_recorder_destroy(NULL);
    char p[256];
    snprintf(p, sizeof p, "%s/nope/deeper", f->root);
    assert_int_equal(rigcal_recorder_create(&rec, p, NULL), RIGCAL_STATUS_IO);
}

/* What a crash mid-append leaves: complete lines, then part of one. Replay delivers every
 * complete frame, reports the torn line, and ends. No temporary file is ever named. */
static void test_replay_crash_leaves_a_valid_prefix(void **state)
{
    fixture_t *f = *state;
    const char *dir = new_dir(f);
    write_plain(dir, 3);
    char p[256];
    snprintf(p, sizeof p, "%s/frames.csv", dir);
    FILE *fp = fopen(p, "ab");
    assert_non_null(fp);
    fputs("0,3,10300", fp);
    fclose(fp);
    snprintf(p, sizeof p, "%s/.cam0_0000000003.pgm.tmp", dir);
    fp = fopen(p, "wb"); /* a frame file that was never renamed into place */
    assert_non_null(fp);
    fputs("P5 4 4 255 abc", fp);
    fclose(fp);
    rigcal_source_t *s = open_replay(dir, NULL, 1);
    rigcal_frame_t fr;
    for (int i = 0; i < 3; i++) {
        assert_int_equal(rigcal_source_dequeue(s, &fr, 0), RIGCAL_STATUS_OK);
        assert_int_equal(rigcal_source_requeue(s, &fr), RIGCAL_STATUS_OK);
    }
    assert_int_equal(rigcal_source_dequeue(s, &fr, 0), RIGCAL_STATUS_FORMAT);
    assert_non_null(strstr(rigcal_source_error(s), "frames.csv:5: truncated"));
    assert_int_equal(rigcal_source_dequeue(s, &fr, 0), RIGCAL_STATUS_NODEV);
    rigcal_source_destroy(s);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_replay_record_then_replay_is_bit_exact_8bit),
        cmocka_unit_test(test_replay_record_then_replay_is_bit_exact_10bit),
        cmocka_unit_test(test_replay_record_then_replay_is_bit_exact_16bit),
        cmocka_unit_test(test_replay_config_is_the_recordings),
        cmocka_unit_test(test_replay_bad_input_reported_in_order_and_skipped),
        cmocka_unit_test(test_replay_open_fails_on_a_bad_recording),
        cmocka_unit_test(test_replay_drops_and_jitter_are_seeded),
        cmocka_unit_test(test_replay_paced_follows_the_timestamps),
        cmocka_unit_test(test_replay_recorder_refuses_bad_writes),
        cmocka_unit_test(test_replay_crash_leaves_a_valid_prefix),
    };
    return cmocka_run_group_tests(tests, setup, teardown);
}
