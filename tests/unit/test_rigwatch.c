/* SPDX-License-Identifier: MIT */
/* The rig watch: a replaced rig file is noticed and loaded between frames; a bad one is
 * reported once and the current rig kept; a writer replacing the file all the time never makes
 * a poll fail or return a mix. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <unistd.h>

#include "rigcal/rigfile.h"
#include "test_tmpdir.h"

typedef struct {
    char dir[64];
    char path[128];
    rigcal_rig_t a, b;
} fixture_t;

static void make_rig(rigcal_rig_t *rig, double baseline)
{
    memset(rig, 0, sizeof *rig);
    rigcal_camera_init(&rig->left, RIGCAL_MODEL_BROWN5, 640, 480, 560, 560, 320, 240);
    rigcal_camera_init(&rig->right, RIGCAL_MODEL_BROWN5, 640, 480, 562, 562, 318, 242);
    rig->left.dist[0] = -0.1;
    rig->right.dist[0] = -0.09;
    const double rt[6] = {0.004, -0.035, 0.002, -baseline, 0.8, 1.5};
    memcpy(rig->rt_right_left, rt, sizeof rt);
    rig->rms_px = 0.05;
    assert_int_equal(rigcal_rig_derive(rig), RIGCAL_STATUS_OK);
}

static int setup(void **state)
{
    fixture_t *f = calloc(1, sizeof *f);
    if (!f)
        return -1;
    if (test_tmpdir_make(f->dir, sizeof f->dir, "rigwatch"))
        return -1;
    snprintf(f->path, sizeof f->path, "%s/rig.yaml", f->dir);
    make_rig(&f->a, 120.0);
    make_rig(&f->b, 80.0);
    *state = f;
    return 0;
}

static int teardown(void **state)
{
    fixture_t *f = *state;
    test_tmpdir_remove(f->dir);
    free(f);
    return 0;
}

static void save(const fixture_t *f, const rigcal_rig_t *rig)
{
    rigcal_file_error_t err;
    assert_int_equal(rigcal_rig_save(&err, f->path, rig, NULL), RIGCAL_STATUS_OK);
}

static void test_rigwatch_notices_each_new_file(void **state)
{
    fixture_t *f = *state;
    unlink(f->path);
    rigcal_rig_watch_t *w = NULL;
    assert_int_equal(rigcal_rig_watch_create(&w, f->path), RIGCAL_STATUS_OK);
    rigcal_rig_t rig;
    memset(&rig, 0x5a, sizeof rig);
    rigcal_rig_t untouched = rig;
    rigcal_file_error_t err;
    int changed = -1;
    /* No file yet: reported once, then quietly unchanged. */
    assert_int_equal(rigcal_rig_watch_poll(w, &rig, NULL, &changed, &err), RIGCAL_STATUS_IO);
    assert_int_equal(changed, 0);
    assert_non_null(strstr(err.message, "rig.yaml"));
    assert_int_equal(rigcal_rig_watch_poll(w, &rig, NULL, &changed, &err), RIGCAL_STATUS_OK);
    assert_int_equal(changed, 0);
    assert_memory_equal(&rig, &untouched, sizeof rig);

    save(f, &f->a);
    assert_int_equal(rigcal_rig_watch_poll(w, &rig, NULL, &changed, &err), RIGCAL_STATUS_OK);
    assert_int_equal(changed, 1);
    assert_true(fabs(rig.rt_right_left[3] - f->a.rt_right_left[3]) < 1e-9);
    assert_int_equal(rigcal_rig_watch_poll(w, &rig, NULL, &changed, &err), RIGCAL_STATUS_OK);
    assert_int_equal(changed, 0);

    save(f, &f->b);
    rigcal_rig_info_t info;
    assert_int_equal(rigcal_rig_watch_poll(w, &rig, &info, &changed, &err), RIGCAL_STATUS_OK);
    assert_int_equal(changed, 1);
    assert_true(fabs(rig.rt_right_left[3] - f->b.rt_right_left[3]) < 1e-9);
    assert_true(info.created[0] != '\0');
    rigcal_rig_watch_destroy(w);
}

/* A file rewritten in place and cut short (not the daemon's way of writing) is refused with the
 * loader's reason, the caller keeps its rig, and the same file is not retried. */
static void test_rigwatch_bad_file_keeps_current_rig(void **state)
{
    fixture_t *f = *state;
    save(f, &f->a);
    rigcal_rig_watch_t *w = NULL;
    assert_int_equal(rigcal_rig_watch_create(&w, f->path), RIGCAL_STATUS_OK);
    rigcal_rig_t rig;
    rigcal_file_error_t err;
    int changed;
    assert_int_equal(rigcal_rig_watch_poll(w, &rig, NULL, &changed, &err), RIGCAL_STATUS_OK);
    assert_int_equal(changed, 1);
    rigcal_rig_t current = rig;

    FILE *in = fopen(f->path, "rb");
    assert_non_null(in);
    char buf[65536];
    size_t n = fread(buf, 1, sizeof buf, in);
    fclose(in);
    FILE *out = fopen(f->path, "wb");
    assert_non_null(out);
    assert_int_equal(fwrite(buf, 1, n / 2, out), n / 2);
    fclose(out);
    rigcal_status_t st = rigcal_rig_watch_poll(w, &rig, NULL, &changed, &err);
    assert_int_not_equal(st, RIGCAL_STATUS_OK);
    assert_int_equal(changed, 0);
    assert_true(err.message[0] != '\0');
    assert_memory_equal(&rig, &current, sizeof rig);
    assert_int_equal(rigcal_rig_watch_poll(w, &rig, NULL, &changed, &err), RIGCAL_STATUS_OK);
    assert_int_equal(changed, 0);

    save(f, &f->b);
    assert_int_equal(rigcal_rig_watch_poll(w, &rig, NULL, &changed, &err), RIGCAL_STATUS_OK);
    assert_int_equal(changed, 1);
    rigcal_rig_watch_destroy(w);
}

/* A writer replaces the file as fast as it can while the reader polls: every poll succeeds and
 * every rig read is A or B whole. */
static void test_rigwatch_concurrent_writer_never_seen_half_done(void **state)
{
    fixture_t *f = *state;
    save(f, &f->a);
    pid_t pid = fork();
    assert_true(pid >= 0);
    if (pid == 0) {
        for (int i = 0; i < 400; i++) {
            rigcal_file_error_t err;
            if (rigcal_rig_save(&err, f->path, i % 2 ? &f->a : &f->b, NULL) != RIGCAL_STATUS_OK)
                _exit(1);
        }
        _exit(0);
    }
    rigcal_rig_watch_t *w = NULL;
    assert_int_equal(rigcal_rig_watch_create(&w, f->path), RIGCAL_STATUS_OK);
    int status = 0, done = 0;
    size_t loads = 0;
    while (!done) {
        done = waitpid(pid, &status, WNOHANG) == pid;
        rigcal_rig_t rig;
        rigcal_file_error_t err;
        int changed;
        assert_int_equal(rigcal_rig_watch_poll(w, &rig, NULL, &changed, &err), RIGCAL_STATUS_OK);
        if (changed) {
            loads++;
            double b = rig.rt_right_left[3];
            assert_true(b == f->a.rt_right_left[3] || b == f->b.rt_right_left[3]);
            assert_true(rig.left.fx == f->a.left.fx);
        }
    }
    assert_true(WIFEXITED(status) && WEXITSTATUS(status) == 0);
    print_message("%zu rigs loaded during 400 rewrites\n", loads);
    assert_true(loads >= 1);
    rigcal_rig_watch_destroy(w);
}

static void test_rigwatch_arguments_checked(void **state)
{
    (void)state;
    rigcal_rig_watch_t *w = (rigcal_rig_watch_t *)1;
    assert_int_equal(rigcal_rig_watch_create(&w, ""), RIGCAL_STATUS_INVAL);
    assert_null(w);
    assert_int_equal(rigcal_rig_watch_create(&w, NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_rig_watch_create(NULL, "x"), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_rig_watch_poll(NULL, NULL, NULL, NULL, NULL), RIGCAL_STATUS_INVAL);
    rigcal_rig_watch_destroy(NULL);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_rigwatch_notices_each_new_file),
        cmocka_unit_test(test_rigwatch_bad_file_keeps_current_rig),
        cmocka_unit_test(test_rigwatch_concurrent_writer_never_seen_half_done),
        cmocka_unit_test(test_rigwatch_arguments_checked),
    };
    return cmocka_run_group_tests(tests, setup, teardown);
}
