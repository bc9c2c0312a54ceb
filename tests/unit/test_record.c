/* SPDX-License-Identifier: MIT */
/* rigcal record: replay -> record -> replay bit for bit, limits, clean stop on SIGTERM, errors
 * that name the device; and the record loop itself (the code the VM test runs on vivid). */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <fcntl.h>
#include <signal.h>
#include <spawn.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "record_loop.h"
#include "rigcal/capture.h"
#include "rigcal/recording.h"

#include "test_tmpdir.h"

extern char **environ;

typedef test_tmpdir_fixture_t fixture_t;

static int setup(void **state)
{
    return test_tmpdir_fixture_setup(state, "record");
}

static int teardown(void **state)
{
    return test_tmpdir_fixture_teardown(state);
}

static char *new_dir(fixture_t *f, char *out, size_t cap)
{
    snprintf(out, cap, "%s/rec%u", f->root, f->n++);
    return out;
}

/* A two-camera recording of `n` pairs, frame content a function of (camera, index), sequence
 * gaps every 4th frame on both sides, right 0.2 ms after left. */
static void make_recording(const char *dir, int n, rigcal_image_format_t format, int32_t bits,
                           int64_t period_ns)
{
    rigcal_recorder_t *rec;
    assert_int_equal(rigcal_recorder_create(&rec, dir, NULL), RIGCAL_STATUS_OK);
    enum { W = 29, H = 7 };
    for (int i = 0; i < n; i++)
        for (int cam = 0; cam < 2; cam++) {
            rigcal_image_t im;
            assert_int_equal(rigcal_image_alloc(&im, W, H, format), RIGCAL_STATUS_OK);
            im.bits = bits;
            uint32_t x = (uint32_t)(i * 2 + cam) * 2654435761u + 1u;
            for (int32_t y = 0; y < H; y++)
                for (int32_t u = 0; u < W; u++) {
                    x ^= x << 13;
                    x ^= x >> 17;
                    x ^= x << 5;
                    uint8_t *row = rigcal_image_row(&im, y);
                    if (format == RIGCAL_IMAGE_GREY8)
                        row[u] = (uint8_t)x;
                    else
                        ((uint16_t *)(void *)row)[u] = (uint16_t)(x & ((1u << bits) - 1));
                }
            rigcal_frame_t fr = {0};
            fr.image = im;
            fr.camera = cam;
            fr.sequence = (uint64_t)(i + i / 4);
            fr.timestamp_ns = 1000000000 + (int64_t)fr.sequence * period_ns + cam * 200000;
            assert_int_equal(rigcal_recorder_write(rec, &fr), RIGCAL_STATUS_OK);
            rigcal_image_free(&im);
        }
    rigcal_recorder_destroy(rec);
}

/* The whole content of `dir`/`name`; *n its size. */
static char *slurp(const char *dir, const char *name, size_t *n)
{
    char p[320];
    snprintf(p, sizeof p, "%s/%s", dir, name);
    FILE *f = fopen(p, "rb");
    if (!f)
        return NULL;
    fseek(f, 0, SEEK_END);
    long len = ftell(f);
    fseek(f, 0, SEEK_SET);
    char *buf = malloc((size_t)len + 1);
    assert_non_null(buf);
    assert_int_equal(fread(buf, 1, (size_t)len, f), (size_t)len);
    buf[len] = '\0';
    fclose(f);
    *n = (size_t)len;
    return buf;
}

/* frames.csv and every frame file it names are the same bytes in both recordings. */
static void assert_same_recording(const char *a, const char *b)
{
    size_t na, nb;
    char *ca = slurp(a, "frames.csv", &na), *cb = slurp(b, "frames.csv", &nb);
    assert_non_null(ca);
    assert_non_null(cb);
    assert_int_equal(na, nb);
    assert_memory_equal(ca, cb, na);
    char *save = NULL;
    int files = 0;
    for (char *line = strtok_r(ca, "\n", &save); line; line = strtok_r(NULL, "\n", &save)) {
        char *file = strrchr(line, ',');
        if (files++ == 0 || !file)
            continue; /* the header */
        size_t fa, fb;
        char *pa = slurp(a, file + 1, &fa), *pb = slurp(b, file + 1, &fb);
        assert_non_null(pa);
        assert_non_null(pb);
        assert_int_equal(fa, fb);
        assert_memory_equal(pa, pb, fa);
        free(pa);
        free(pb);
    }
    assert_true(files > 1);
    free(ca);
    free(cb);
}

typedef struct {
    int status;
    char out[4096];
    char err[4096];
} run_t;

/* The number of frames `dir`/frames.csv lists so far (lines after the header). */
static int frames_listed(const char *dir)
{
    size_t n;
    char *csv = slurp(dir, "frames.csv", &n);
    if (!csv)
        return 0;
    int lines = 0;
    for (size_t i = 0; i < n; i++)
        lines += csv[i] == '\n';
    free(csv);
    return lines > 1 ? lines - 1 : 0;
}

/* Runs rigcal with `args`, under the cross build's emulator (RIGCAL_EXE_PREFIX, words split at
 * spaces) when there is one. With `term_dir`, sends SIGTERM `term_after_ms` after the first
 * frame shows in the recording being written there: counted from the program's first frame,
 * not from its start, so a slow start (an emulator, a loaded machine) cannot turn the clean stop
 * into a kill before the program has set up its handler. */
static void run_rigcal(run_t *r, const char *const *args, const char *term_dir, int term_after_ms)
{
    char outp[] = "/tmp/rigcal_rec_out_XXXXXX", errp[] = "/tmp/rigcal_rec_err_XXXXXX";
    int fo = mkstemp(outp), fe = mkstemp(errp);
    assert_true(fo >= 0 && fe >= 0);
    posix_spawn_file_actions_t fa;
    posix_spawn_file_actions_init(&fa);
    posix_spawn_file_actions_adddup2(&fa, fo, 1);
    posix_spawn_file_actions_adddup2(&fa, fe, 2);
    posix_spawn_file_actions_addopen(&fa, 0, "/dev/null", O_RDONLY, 0);
    char prefix[] = RIGCAL_EXE_PREFIX, *save = NULL;
    char *argv[24];
    int n = 0;
    for (char *w = strtok_r(prefix, " ", &save); w && n < 8; w = strtok_r(NULL, " ", &save))
        argv[n++] = w;
    argv[n++] = (char *)RIGCAL_EXE;
    for (const char *const *a = args; *a && n < 23; a++)
        argv[n++] = (char *)*a;
    argv[n] = NULL;
    pid_t pid;
    assert_int_equal(posix_spawn(&pid, argv[0], &fa, NULL, argv, environ), 0);
    posix_spawn_file_actions_destroy(&fa);
    if (term_dir) {
        const struct timespec tick = {0, 10000000};
        int st;
        for (int waited = 0; frames_listed(term_dir) == 0; waited += 10) {
            /* Gone before its first frame, or none within a minute: fail, do not hang. */
            assert_int_equal(waitpid(pid, &st, WNOHANG), 0);
            assert_true(waited < 60000);
            nanosleep(&tick, NULL);
        }
        struct timespec ts = {term_after_ms / 1000, (long)(term_after_ms % 1000) * 1000000};
        nanosleep(&ts, NULL);
        kill(pid, SIGTERM);
    }
    int st;
    assert_int_equal(waitpid(pid, &st, 0), pid);
    assert_true(WIFEXITED(st)); /* a signal must not kill it: it stops cleanly */
    r->status = WEXITSTATUS(st);
    ssize_t got = pread(fo, r->out, sizeof r->out - 1, 0);
    r->out[got > 0 ? got : 0] = '\0';
    got = pread(fe, r->err, sizeof r->err - 1, 0);
    r->err[got > 0 ? got : 0] = '\0';
    close(fo);
    close(fe);
    remove(outp);
    remove(errp);
}

static void round_trip(fixture_t *f, rigcal_image_format_t format, int32_t bits)
{
    char in[160], out[160], in_spec[180];
    new_dir(f, in, sizeof in);
    new_dir(f, out, sizeof out);
    make_recording(in, 10, format, bits, 33333333);
    snprintf(in_spec, sizeof in_spec, "replay:%s", in);
    run_t r;
    const char *args[] = {"record", out, in_spec, in_spec, NULL};
    run_rigcal(&r, args, NULL, 0);
    assert_int_equal(r.status, 0);
    assert_non_null(strstr(r.out, "recorded 20 frames (10 pairs;"));
    assert_non_null(strstr(r.out, "(input ended)"));
    assert_same_recording(in, out);

    /* And what replay shows of the re-recording is what the original shows, pixel for pixel. */
    for (int cam = 0; cam < 2; cam++) {
        rigcal_replay_params_t p;
        rigcal_replay_params_init(&p);
        p.camera = cam;
        rigcal_source_t *a, *b;
        assert_int_equal(rigcal_replay_source_create(&a, in, &p), RIGCAL_STATUS_OK);
        assert_int_equal(rigcal_replay_source_create(&b, out, &p), RIGCAL_STATUS_OK);
        rigcal_source_t *both[2] = {a, b};
        for (int k = 0; k < 2; k++) {
            rigcal_capture_config_t cfg = {0};
            assert_int_equal(rigcal_source_open(both[k]), RIGCAL_STATUS_OK);
            assert_int_equal(rigcal_source_configure(both[k], &cfg, NULL), RIGCAL_STATUS_OK);
            assert_int_equal(rigcal_source_start(both[k]), RIGCAL_STATUS_OK);
        }
        int frames = 0;
        for (;;) {
            rigcal_frame_t fa, fb;
            rigcal_status_t sa = rigcal_source_dequeue(a, &fa, 0);
            rigcal_status_t sb = rigcal_source_dequeue(b, &fb, 0);
            assert_int_equal(sa, sb);
            if (sa != RIGCAL_STATUS_OK)
                break;
            frames++;
            assert_int_equal(fa.sequence, fb.sequence);
            assert_int_equal(fa.timestamp_ns, fb.timestamp_ns);
            assert_int_equal(fa.dropped_before, fb.dropped_before);
            assert_int_equal(fa.image.format, fb.image.format);
            assert_int_equal(fa.image.bits, fb.image.bits);
            size_t row = (size_t)fa.image.width * rigcal_image_format_bytes(fa.image.format);
            for (int32_t y = 0; y < fa.image.height; y++)
                assert_memory_equal(rigcal_image_row(&fa.image, y), rigcal_image_row(&fb.image, y),
                                    row);
            rigcal_source_requeue(a, &fa);
            rigcal_source_requeue(b, &fb);
        }
        assert_int_equal(frames, 10);
        rigcal_source_destroy(a);
        rigcal_source_destroy(b);
    }
}

static void test_record_replay_record_replay_is_bit_exact_8bit(void **state)
{
    round_trip(*state, RIGCAL_IMAGE_GREY8, 8);
}

static void test_record_replay_record_replay_is_bit_exact_12bit(void **state)
{
    round_trip(*state, RIGCAL_IMAGE_GREY16, 12);
}

static void test_record_frames_limit_and_one_device(void **state)
{
    fixture_t *f = *state;
    char in[160], out[160], out1[160], spec[180];
    new_dir(f, in, sizeof in);
    new_dir(f, out, sizeof out);
    new_dir(f, out1, sizeof out1);
    make_recording(in, 10, RIGCAL_IMAGE_GREY8, 8, 33333333);
    snprintf(spec, sizeof spec, "replay:%s", in);
    run_t r;
    const char *pairs[] = {"record", "--frames", "3", out, spec, spec, NULL};
    run_rigcal(&r, pairs, NULL, 0);
    assert_int_equal(r.status, 0);
    assert_non_null(strstr(r.out, "recorded 6 frames (3 pairs;"));
    size_t n;
    char *csv = slurp(out, "frames.csv", &n);
    assert_non_null(csv);
    int lines = 0;
    for (size_t i = 0; i < n; i++)
        lines += csv[i] == '\n';
    assert_int_equal(lines, 1 + 6);
    free(csv);
    const char *one[] = {"record", out1, spec, NULL};
    run_rigcal(&r, one, NULL, 0);
    assert_int_equal(r.status, 0);
    assert_non_null(strstr(r.out, "recorded 10 frames of 29x7 GREY"));
}

/* SIGTERM in the middle of a paced recording: exit 0, the frames so far form a valid recording. */
static void test_record_sigterm_stops_cleanly(void **state)
{
    fixture_t *f = *state;
    char in[160], out[160], spec[180];
    new_dir(f, in, sizeof in);
    new_dir(f, out, sizeof out);
    make_recording(in, 8, RIGCAL_IMAGE_GREY8, 8, 1000000000); /* one pair a second */
    snprintf(spec, sizeof spec, "replay:%s", in);
    run_t r;
    const char *args[] = {"record", "--paced", out, spec, spec, NULL};
    run_rigcal(&r, args, out, 500);
    assert_int_equal(r.status, 0);
    assert_non_null(strstr(r.out, "(stopped by a signal)"));
    rigcal_source_t *s;
    assert_int_equal(rigcal_replay_source_create(&s, out, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_OK);
    rigcal_capture_config_t cfg = {0};
    assert_int_equal(rigcal_source_configure(s, &cfg, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_start(s), RIGCAL_STATUS_OK);
    int frames = 0;
    rigcal_frame_t fr;
    rigcal_status_t st;
    while ((st = rigcal_source_dequeue(s, &fr, 0)) == RIGCAL_STATUS_OK) {
        frames++;
        rigcal_source_requeue(s, &fr);
    }
    assert_int_equal(st, RIGCAL_STATUS_NODEV); /* the end, not a torn line or missing file */
    /* Paced from the first frame: stopped 0.5 s after it, so the pairs of t = 0 and perhaps 1 s
     * are in, not all 8 (unpaced, all 8 are written well within those 0.5 s). */
    assert_true(frames >= 1 && frames < 8);
    rigcal_source_destroy(s);
}

static void test_record_bad_input_is_named(void **state)
{
    fixture_t *f = *state;
    char in[160], out[160], spec[180];
    new_dir(f, in, sizeof in);
    new_dir(f, out, sizeof out);
    run_t r;
    const char *missing[] = {"record", out, "/dev/rigcal-no-such-video", NULL};
    run_rigcal(&r, missing, NULL, 0);
    assert_int_equal(r.status, 3);
    assert_non_null(strstr(r.err, "/dev/rigcal-no-such-video"));
    /* A device node that is not V4L2 at all. */
    const char *not_capture[] = {"record", out, "/dev/null", NULL};
    run_rigcal(&r, not_capture, NULL, 0);
    assert_int_equal(r.status, 3);
    assert_non_null(strstr(r.err, "/dev/null: not a V4L2 device"));
    const char *bus[] = {"record", out, "v4l2:platform:rigcal-none", NULL};
    run_rigcal(&r, bus, NULL, 0);
    assert_int_equal(r.status, 3);
    assert_non_null(strstr(r.err, "no V4L2 capture node has bus_info 'platform:rigcal-none'"));
    const char *fmt[] = {"record", "--format", "MJPG", out, "/dev/null", NULL};
    run_rigcal(&r, fmt, NULL, 0);
    assert_int_equal(r.status, 2);
    assert_non_null(strstr(r.err, "'MJPG'"));
    const char *three[] = {"record", out, "/dev/null", "/dev/null", "/dev/null", NULL};
    run_rigcal(&r, three, NULL, 0);
    assert_int_equal(r.status, 2);
    /* No recording was started by any of these. */
    struct stat sb;
    assert_int_not_equal(stat(out, &sb), 0);

    /* An existing recording is never overwritten. */
    make_recording(in, 6, RIGCAL_IMAGE_GREY8, 8, 33333333); /* sequences 0 1 2 3 5 6 */
    snprintf(spec, sizeof spec, "replay:%s", in);
    const char *again[] = {"record", in, spec, NULL};
    size_t n0, n1;
    char *before = slurp(in, "frames.csv", &n0);
    run_rigcal(&r, again, NULL, 0);
    assert_int_equal(r.status, 3);
    assert_non_null(strstr(r.err, "already holds a recording"));
    char *after = slurp(in, "frames.csv", &n1);
    assert_int_equal(n0, n1);
    assert_memory_equal(before, after, n0);
    free(before);
    free(after);

    /* Bad frames of an input are skipped, each named, and the rest is recorded: a missing frame
     * file, a corrupt one, a duplicate sequence number and one that goes back. */
    char p[320];
    snprintf(p, sizeof p, "%s/cam0_0000000001.pgm", in);
    assert_int_equal(remove(p), 0);
    FILE *fp;
    snprintf(p, sizeof p, "%s/cam0_0000000002.pgm", in);
    assert_non_null(fp = fopen(p, "wb"));
    fputs("P5 29 7 255 not enough bytes", fp);
    fclose(fp);
    snprintf(p, sizeof p, "%s/frames.csv", in);
    assert_non_null(fp = fopen(p, "ab"));
    fputs("0,6,9000000000,cam0_0000000006.pgm\n0,4,9000000001,cam0_0000000003.pgm\n", fp);
    fclose(fp);
    const char *holes[] = {"record", out, spec, NULL};
    run_rigcal(&r, holes, NULL, 0);
    assert_int_equal(r.status, 0);
    assert_non_null(strstr(r.out, "recorded 4 frames"));
    assert_non_null(strstr(r.out, "4 bad frames or lines of the input were skipped"));
    assert_non_null(strstr(r.err, "cam0_0000000001.pgm"));
    assert_non_null(strstr(r.err, "frames.csv:14: duplicate sequence 6"));
    assert_non_null(strstr(r.err, "frames.csv:15: sequence 4 goes back"));
    size_t nc;
    char *csv = slurp(out, "frames.csv", &nc);
    assert_non_null(csv);
    assert_non_null(strstr(csv, "\n0,0,"));
    assert_null(strstr(csv, "\n0,1,"));
    assert_null(strstr(csv, "\n0,2,"));
    assert_non_null(strstr(csv, "\n0,6,"));
    free(csv);
    /* A recording whose frames.csv is gone cannot be opened: named, exit 3. */
    snprintf(p, sizeof p, "%s/frames.csv", in);
    assert_int_equal(remove(p), 0);
    char out2[160];
    new_dir(f, out2, sizeof out2);
    const char *gone[] = {"record", out2, spec, NULL};
    run_rigcal(&r, gone, NULL, 0);
    assert_int_equal(r.status, 3);
    assert_non_null(strstr(r.err, "frames.csv"));
}

/* The loop: a stop request ends it after the current frame, with everything written. */
static void stop_after_three(void *user, const rigcal_frame_t *frame)
{
    (void)frame;
    record_params_t *p = user;
    static int seen;
    if (++seen == 3)
        *p->stop = 1;
}

static void test_record_loop_stop_limits_and_end(void **state)
{
    fixture_t *f = *state;
    char in[160], out[160], out2[160];
    new_dir(f, in, sizeof in);
    new_dir(f, out, sizeof out);
    new_dir(f, out2, sizeof out2);
    make_recording(in, 6, RIGCAL_IMAGE_GREY8, 8, 33333333);
    rigcal_source_t *src;
    assert_int_equal(rigcal_replay_source_create(&src, in, NULL), RIGCAL_STATUS_OK);
    rigcal_capture_config_t cfg = {0};
    assert_int_equal(rigcal_source_open(src), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_configure(src, &cfg, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_start(src), RIGCAL_STATUS_OK);
    rigcal_recorder_t *rec;
    assert_int_equal(rigcal_recorder_create(&rec, out, NULL), RIGCAL_STATUS_OK);
    volatile sig_atomic_t stop = 0;
    record_params_t p;
    record_params_init(&p);
    p.stop = &stop;
    p.on_frame = stop_after_three;
    p.user = &p;
    record_result_t res;
    assert_int_equal(record_run(&src, 1, rec, &p, &res), RIGCAL_STATUS_OK);
    assert_int_equal(res.frames, 3);
    assert_int_equal(rigcal_recorder_frames(rec), 3);
    rigcal_recorder_destroy(rec);
    /* Going on to the end: the rest, then NODEV from the source that ended. */
    assert_int_equal(rigcal_recorder_create(&rec, out2, NULL), RIGCAL_STATUS_OK);
    stop = 0;
    p.on_frame = NULL;
    assert_int_equal(record_run(&src, 1, rec, &p, &res), RIGCAL_STATUS_NODEV);
    assert_int_equal(res.frames, 3);
    assert_int_equal(res.ended, 1);
    assert_int_equal(res.failed_source, 0);
    assert_non_null(strstr(res.error, "end of recording"));
    rigcal_source_t *one[2] = {src, NULL}, *same[2] = {src, src};
    assert_int_equal(record_run(one, 2, rec, &p, &res), RIGCAL_STATUS_INVAL);
    assert_int_equal(record_run(same, 2, rec, &p, &res), RIGCAL_STATUS_INVAL);
    assert_int_equal(record_run(one, 3, rec, &p, &res), RIGCAL_STATUS_INVAL);
    assert_int_equal(record_run(one, 1, NULL, &p, &res), RIGCAL_STATUS_INVAL);
    rigcal_recorder_destroy(rec);
    rigcal_source_destroy(src);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_record_replay_record_replay_is_bit_exact_8bit),
        cmocka_unit_test(test_record_replay_record_replay_is_bit_exact_12bit),
        cmocka_unit_test(test_record_frames_limit_and_one_device),
        cmocka_unit_test(test_record_sigterm_stops_cleanly),
        cmocka_unit_test(test_record_bad_input_is_named),
        cmocka_unit_test(test_record_loop_stop_limits_and_end),
    };
    return cmocka_run_group_tests(tests, setup, teardown);
}
