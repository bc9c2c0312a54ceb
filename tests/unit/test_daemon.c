/* SPDX-License-Identifier: MIT */
/* The daemon's modules: view selection and hints, drift checks, status line, truth files. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "capture.h"
#include "drift.h"
#include "imageio.h"
#include "rigcal/camera.h"
#include "rigcal/target.h"
#include "rigtruth.h"
#include "status.h"
#include "test_tmpdir.h"
#include "views.h"

#define W 640
#define H 480

typedef struct {
    rigcal_target_t *target;
    const rigcal_circle_t *circles;
    size_t n;
    rigcal_camera_t left, right;
    double rt_right_left[6];
} scene_t;

static int setup(void **state)
{
    scene_t *s = calloc(1, sizeof *s);
    if (!s || rigcal_target_from_spec(&s->target, NULL, "agrid:9x6:25:7") != RIGCAL_STATUS_OK)
        return -1;
    s->circles = rigcal_target_circles(s->target, &s->n);
    rigcal_camera_init(&s->left, RIGCAL_MODEL_BROWN5, W, H, 560, 560.5, 320.8, 238.7);
    rigcal_camera_init(&s->right, RIGCAL_MODEL_BROWN5, W, H, 563, 562.6, 317.4, 242.1);
    s->left.dist[0] = -0.10;
    s->left.dist[1] = 0.04;
    s->right.dist[0] = -0.09;
    s->right.dist[1] = 0.035;
    const double rt[6] = {0.004, -0.035, 0.002, -120.0, 0.8, 1.5};
    memcpy(s->rt_right_left, rt, sizeof rt);
    *state = s;
    return 0;
}

static int teardown(void **state)
{
    scene_t *s = *state;
    rigcal_target_destroy(s->target);
    free(s);
    return 0;
}

/* The target (centre of its circles) at (x, y, z) mm in the left camera, tilted by `tilt_deg`
 * about the axis at `axis_deg` in its plane. */
static void pose(double rt[6], const scene_t *s, double x, double y, double z, double axis_deg,
                 double tilt_deg)
{
    double cx = 0, cy = 0;
    for (size_t i = 0; i < s->n; i++)
        cx += s->circles[i].x / (double)s->n, cy += s->circles[i].y / (double)s->n;
    double a = axis_deg * M_PI / 180, t = tilt_deg * M_PI / 180;
    double r0[6] = {cos(a) * t, sin(a) * t, 0, 0, 0, 0}, c[3] = {cx, cy, 0}, rc[3];
    rigcal_pose_transform(rc, NULL, NULL, r0, c);
    rt[0] = r0[0], rt[1] = r0[1], rt[2] = 0;
    rt[3] = x - rc[0], rt[4] = y - rc[1], rt[5] = z - rc[2];
}

/* Projects every circle centre into one camera (shifted by du px): the detections. */
static size_t project(rigcal_calib_point_t *out, const scene_t *s, const rigcal_camera_t *cam,
                      const double rt[6], double du)
{
    size_t k = 0;
    for (size_t i = 0; i < s->n; i++) {
        double X[3] = {s->circles[i].x, s->circles[i].y, 0}, uv[2];
        if (rigcal_camera_project_pose(uv, NULL, NULL, NULL, cam, rt, X) != RIGCAL_STATUS_OK)
            continue;
        if (uv[0] < 0 || uv[1] < 0 || uv[0] > W - 1 || uv[1] > H - 1)
            continue;
        out[k].id = s->circles[i].id;
        out[k].target[0] = s->circles[i].x;
        out[k].target[1] = s->circles[i].y;
        out[k].uv[0] = uv[0] + du;
        out[k].uv[1] = uv[1];
        k++;
    }
    return k;
}

/* Offers the stereo view of pose rt_left (the right side through the scene's rig). */
static daemon_offer_t offer(daemon_views_t *v, const scene_t *s, const double rt_left[6], double du,
                            int *tilt)
{
    rigcal_calib_point_t l[128], r[128];
    double rt_right[6];
    rigcal_pose_compose(rt_right, s->rt_right_left, rt_left);
    daemon_side_t sl = {l, project(l, s, &s->left, rt_left, du)};
    daemon_side_t sr = {r, project(r, s, &s->right, rt_right, du)};
    daemon_offer_t verdict;
    int size;
    assert_int_equal(daemon_views_offer(v, &verdict, tilt, &size, sl, sr, 0), RIGCAL_STATUS_OK);
    return verdict;
}

static void test_daemon_views_keep_only_still_views(void **state)
{
    scene_t *s = *state;
    daemon_views_t v;
    assert_int_equal(daemon_views_init(&v, NULL, W, H), RIGCAL_STATUS_OK);
    double rt[6];
    pose(rt, s, 60, 0, 700, 0, 0);
    /* The first pair has nothing to compare with: not known to be still. */
    assert_int_equal(offer(&v, s, rt, 0, NULL), DAEMON_OFFER_MOVING);
    /* 0.3 px of tremor is still (threshold 1 px). */
    assert_int_equal(offer(&v, s, rt, 0.3, NULL), DAEMON_OFFER_KEPT);
    assert_int_equal(v.n, 1);
    /* The same pose again adds nothing. */
    assert_int_equal(offer(&v, s, rt, 0.35, NULL), DAEMON_OFFER_REDUNDANT);
    /* Moving by 5 px between pairs is not still, even at a new place. */
    double moved[6];
    pose(moved, s, -40, 30, 650, 90, 30);
    assert_int_equal(offer(&v, s, moved, 0, NULL), DAEMON_OFFER_MOVING);
    assert_int_equal(offer(&v, s, moved, 5.0, NULL), DAEMON_OFFER_MOVING);
    assert_int_equal(offer(&v, s, moved, 5.2, NULL), DAEMON_OFFER_KEPT);
    assert_int_equal(v.n, 2);
    daemon_views_free(&v);
}

static void test_daemon_views_not_seen_in_both(void **state)
{
    scene_t *s = *state;
    daemon_views_t v;
    assert_int_equal(daemon_views_init(&v, NULL, W, H), RIGCAL_STATUS_OK);
    rigcal_calib_point_t l[128];
    double rt[6];
    pose(rt, s, 60, 0, 700, 0, 0);
    daemon_side_t sl = {l, project(l, s, &s->left, rt, 0)}, sr = {NULL, 0};
    daemon_offer_t verdict;
    for (int i = 0; i < 3; i++) {
        assert_int_equal(daemon_views_offer(&v, &verdict, NULL, NULL, sl, sr, 0), RIGCAL_STATUS_OK);
        assert_int_equal(verdict, DAEMON_OFFER_NOT_SEEN);
    }
    assert_int_equal(v.n, 0);
    daemon_views_free(&v);
}

/* Each kept view changes the hint to the next missing kind; the full set suffices. */
static void test_daemon_views_hints_follow_what_is_missing(void **state)
{
    scene_t *s = *state;
    daemon_views_t v;
    assert_int_equal(daemon_views_init(&v, NULL, W, H), RIGCAL_STATUS_OK);
    daemon_progress_t p;
    daemon_views_progress(&v, &p);
    assert_string_equal(p.hint, "hold the target facing the cameras");
    assert_false(p.sufficient);

    struct {
        double x, y, z, axis, tilt;
        int tilt_bin;
        const char *hint_after;
    } seq[] = {
        {60, 0, 700, 0, 0, DAEMON_TILT_FRONTAL, "closer"},
        {60, 0, 480, 45, 5, DAEMON_TILT_FRONTAL, "farther"},
        {60, 0, 1000, 30, 3, DAEMON_TILT_FRONTAL, "tilt the target left"},
        /* About the target's y axis: a positive angle takes its left edge away (x right, z away
         * from the camera). */
        {-50, -70, 650, 90, 28, DAEMON_TILT_LEFT, "tilt the target right"},
        {170, -70, 650, 90, -28, DAEMON_TILT_RIGHT, "tilt the target up"},
        {170, 70, 650, 0, -28, DAEMON_TILT_UP, "tilt the target down"},
        {-50, 70, 650, 0, 28, DAEMON_TILT_DOWN, NULL},
    };
    for (size_t i = 0; i < sizeof seq / sizeof seq[0]; i++) {
        double rt[6];
        int tilt;
        pose(rt, s, seq[i].x, seq[i].y, seq[i].z, seq[i].axis, seq[i].tilt);
        offer(&v, s, rt, 0, NULL);
        assert_int_equal(offer(&v, s, rt, 0.1, &tilt), DAEMON_OFFER_KEPT);
        assert_int_equal(tilt, seq[i].tilt_bin);
        daemon_views_progress(&v, &p);
        if (seq[i].hint_after)
            assert_string_equal(p.hint, seq[i].hint_after);
        assert_false(p.sufficient);
    }
    /* Strong tilts and the corners come next; after them the set suffices. */
    struct {
        double x, y, z, axis, tilt;
    } more[] = {{-80, -100, 820, 90, 42}, {200, -100, 820, 90, -42}, {200, 100, 820, 0, -42},
                {-80, 100, 820, 0, 42},   {-120, 0, 900, 0, 0},      {240, 0, 900, 0, 0},
                {60, -150, 900, 0, 0},    {60, 150, 900, 0, 0}};
    for (size_t i = 0; i < sizeof more / sizeof more[0] && !p.sufficient; i++) {
        double rt[6];
        pose(rt, s, more[i].x, more[i].y, more[i].z, more[i].axis, more[i].tilt);
        offer(&v, s, rt, 0, NULL);
        offer(&v, s, rt, 0.1, NULL);
        daemon_views_progress(&v, &p);
    }
    assert_true(p.sufficient);
    assert_string_equal(p.hint, "");
    assert_true(p.coverage[0] >= 0.5 && p.coverage[1] >= 0.5);
    assert_true(v.n >= 10);
    daemon_views_free(&v);
}

/* Views at a new place are kept for coverage alone; the set stops at max_views. */
static void test_daemon_views_full_at_max(void **state)
{
    scene_t *s = *state;
    daemon_views_params_t prm;
    daemon_views_params_init(&prm);
    prm.max_views = 2;
    prm.min_views = 2;
    daemon_views_t v;
    assert_int_equal(daemon_views_init(&v, &prm, W, H), RIGCAL_STATUS_OK);
    double a[6], b[6], c[6];
    pose(a, s, 60, 0, 700, 0, 0);
    pose(b, s, 0, -60, 800, 0, 0);
    pose(c, s, 120, 60, 800, 0, 0);
    offer(&v, s, a, 0, NULL);
    assert_int_equal(offer(&v, s, a, 0, NULL), DAEMON_OFFER_KEPT);
    offer(&v, s, b, 0, NULL);
    assert_int_equal(offer(&v, s, b, 0, NULL), DAEMON_OFFER_KEPT);
    offer(&v, s, c, 0, NULL);
    assert_int_equal(offer(&v, s, c, 0, NULL), DAEMON_OFFER_FULL);
    daemon_progress_t p;
    daemon_views_progress(&v, &p);
    assert_true(p.sufficient);
    daemon_views_reset(&v);
    assert_int_equal(v.n, 0);
    daemon_views_progress(&v, &p);
    assert_false(p.sufficient);
    daemon_views_free(&v);
}

static void check_view(daemon_view_check_t *c, const scene_t *s, const double rt_right_left[6],
                       const double rt[6])
{
    rigcal_calib_point_t l[128], r[128];
    double rt_right[6];
    rigcal_pose_compose(rt_right, s->rt_right_left, rt);
    size_t nl = project(l, s, &s->left, rt, 0), nr = project(r, s, &s->right, rt_right, 0);
    assert_int_equal(daemon_view_check(c, &s->left, &s->right, rt_right_left, l, nl, r, nr),
                     RIGCAL_STATUS_OK);
    assert_int_equal(c->n_common, s->n);
}

static void test_daemon_drift_true_rig_has_no_error(void **state)
{
    scene_t *s = *state;
    double rt[6];
    pose(rt, s, 40, 20, 700, 60, 25);
    daemon_view_check_t c;
    check_view(&c, s, s->rt_right_left, rt);
    assert_true(c.reprojection_rms_px < 1e-6);
    assert_true(c.epipolar_rms_px < 1e-6);
}

/* The case: a rig whose rotation is off by 0.1 degrees, about any axis, shows in one of
 * the two figures well above the noise floor of a good rig on the bundled recording (measured
 * there: see the report of `rigcal run`), at the fixture's geometry (f = 560 px, 120 mm). */
static void test_daemon_drift_sees_a_tenth_of_a_degree(void **state)
{
    scene_t *s = *state;
    double rt[6];
    pose(rt, s, 60, 0, 700, 30, 20);
    for (int axis = 0; axis < 3; axis++) {
        double d[6] = {0}, bad[6];
        d[axis] = 0.1 * M_PI / 180;
        rigcal_pose_compose(bad, d, s->rt_right_left);
        daemon_view_check_t c;
        check_view(&c, s, bad, rt);
        print_message("axis %d: reprojection %.3f px, epipolar %.3f px\n", axis,
                      c.reprojection_rms_px, c.epipolar_rms_px);
        assert_true(fmax(c.reprojection_rms_px, c.epipolar_rms_px) > 0.15);
    }
}

static void test_daemon_drift_monitor_flags_once(void **state)
{
    (void)state;
    daemon_drift_t d;
    daemon_drift_init(&d, 3, 0.25);
    daemon_view_check_t good = {0.05, 0.03, 40}, bad = {0.1, 0.5, 40};
    assert_false(daemon_drift_add(&d, &good, 0));
    assert_false(daemon_drift_add(&d, &bad, 100));
    assert_false(daemon_drift_add(&d, &good, 200));
    assert_true(daemon_drift_figure(&d) < 0.25);
    /* One bad view among good ones is not drift; two of three are. */
    assert_true(daemon_drift_add(&d, &bad, 300));
    assert_int_equal(d.flagged_at, 4);
    assert_int_equal(d.flagged_ns - d.first_ns, 300);
    assert_false(daemon_drift_add(&d, &bad, 400));
    daemon_drift_reset(&d);
    assert_false(d.flagged);
    assert_true(isnan(daemon_drift_reprojection(&d)));
}

static void test_daemon_status_line_has_every_field(void **state)
{
    (void)state;
    daemon_status_t st;
    daemon_status_init(&st);
    st.state = DAEMON_STATE_COLLECTING;
    st.kept = 3;
    st.wanted = 12;
    st.coverage[0] = 0.25;
    snprintf(st.hint, sizeof st.hint, "tilt the \"target\" left");
    char line[1024];
    daemon_status_line(line, sizeof line, &st);
    assert_non_null(strstr(line, "state=collecting "));
    assert_non_null(strstr(line, "kept=3/12 "));
    assert_non_null(strstr(line, "cover_left=25% "));
    assert_non_null(strstr(line, "rig=none "));
    assert_non_null(strstr(line, "drift=- "));
    /* Quotes inside a value cannot end the field early. */
    assert_non_null(strstr(line, "hint=\"tilt the 'target' left\""));
    st.have_rig = 1;
    st.rig_rms_px = 0.0412;
    st.drift_px = 0.5;
    st.reprojection_px = 0.3;
    st.epipolar_px = 0.5;
    st.drift_threshold_px = 0.25;
    st.drift_flagged = 1;
    daemon_status_line(line, sizeof line, &st);
    assert_non_null(strstr(line, "rig=rms=0.041px "));
    assert_non_null(strstr(
        line, "drift=0.500px reprojection=0.300px epipolar=0.500px threshold=0.250px DRIFT "));
}

static void test_daemon_truth_round_trip(void **state)
{
    scene_t *s = *state;
    daemon_rig_truth_t t, back;
    memset(&t, 0, sizeof t);
    snprintf(t.target, sizeof t.target, "agrid:9x6:25:7");
    t.fps = 10;
    t.frames = 126;
    t.left = s->left;
    t.right = s->right;
    memcpy(t.rt_right_left, s->rt_right_left, sizeof t.rt_right_left);
    char path[] = "/tmp/test_daemon_truth_XXXXXX";
    int fd = mkstemp(path);
    assert_true(fd >= 0);
    close(fd);
    char msg[256];
    assert_int_equal(daemon_rig_truth_write(path, &t, msg, sizeof msg), RIGCAL_STATUS_OK);
    assert_int_equal(daemon_rig_truth_read(&back, path, msg, sizeof msg), RIGCAL_STATUS_OK);
    assert_memory_equal(&back.left, &t.left, sizeof t.left);
    assert_memory_equal(back.rt_right_left, t.rt_right_left, sizeof t.rt_right_left);
    assert_string_equal(back.target, t.target);
    daemon_rig_error_t e;
    daemon_rig_error(&e, &back, &s->left, &s->right, s->rt_right_left);
    assert_true(e.rotation_deg < 1e-9 && e.translation_mm < 1e-9);
    /* A file with a key missing is refused, naming it. */
    FILE *f = fopen(path, "w");
    assert_non_null(f);
    fputs("{\"format\": \"rigcal-rig-truth\", \"version\": 1, \"target\": \"x\", \"fps\": 10, "
          "\"frames\": 1}\n",
          f);
    fclose(f);
    assert_int_equal(daemon_rig_truth_read(&back, path, msg, sizeof msg), RIGCAL_STATUS_FORMAT);
    assert_non_null(strstr(msg, "'left'"));
    unlink(path);
    assert_int_equal(daemon_rig_truth_read(&back, path, msg, sizeof msg), RIGCAL_STATUS_IO);
}

/* The bundled recording replays through the daemon's capture: its PNG frames decoded by the
 * replay's decode hook, every pair delivered, then the end. */
static void test_daemon_capture_replays_png_recording(void **state)
{
    (void)state;
    daemon_capture_params_t p;
    daemon_capture_params_init(&p);
    p.replay = RIGCAL_FIXTURES "/rig";
    daemon_capture_t *c = NULL;
    char msg[256];
    assert_int_equal(daemon_capture_open(&c, &p, msg, sizeof msg), RIGCAL_STATUS_OK);
    int32_t w, h;
    daemon_capture_size(c, &w, &h);
    assert_int_equal(w, W);
    assert_int_equal(h, H);
    int pairs = 0;
    rigcal_status_t st;
    daemon_pair_t pair;
    while ((st = daemon_capture_next(c, &pair, 0, msg, sizeof msg)) == RIGCAL_STATUS_OK) {
        assert_int_equal(pair.left.width, W);
        assert_int_equal(pair.right.format, RIGCAL_IMAGE_GREY8);
        daemon_capture_release(c, &pair);
        pairs++;
    }
    assert_int_equal(st, RIGCAL_STATUS_NODEV);
    assert_true(daemon_capture_ended(c));
    daemon_rig_truth_t t;
    assert_int_equal(daemon_rig_truth_read(&t, RIGCAL_FIXTURES "/rig/truth.json", msg, sizeof msg),
                     RIGCAL_STATUS_OK);
    assert_int_equal(pairs, t.frames);
    daemon_capture_destroy(c);
}

/* A decoded frame of the wrong size is one bad frame: reported with its line, then the stream
 * goes on. A missing recording fails open with a reason. */
static void test_daemon_capture_bad_png_frame_skipped(void **state)
{
    (void)state;
    char dir[64];
    assert_int_equal(test_tmpdir_make(dir, sizeof dir, "daemon_rec"), 0);
    rigcal_image_t a, b;
    assert_int_equal(rigcal_image_alloc(&a, 64, 48, RIGCAL_IMAGE_GREY8), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_image_alloc(&b, 32, 48, RIGCAL_IMAGE_GREY8), RIGCAL_STATUS_OK);
    char path[256], msg[256];
    const char *names[3] = {"f0.png", "f1.png", "f2.png"};
    for (int i = 0; i < 3; i++) {
        snprintf(path, sizeof path, "%s/%s", dir, names[i]);
        assert_int_equal(rigcal_imageio_write_png(path, i == 1 ? &b : &a, msg, sizeof msg),
                         RIGCAL_STATUS_OK);
    }
    snprintf(path, sizeof path, "%s/frames.csv", dir);
    FILE *f = fopen(path, "w");
    assert_non_null(f);
    fputs("camera,sequence,timestamp_ns,file\n", f);
    for (int i = 0; i < 3; i++)
        fprintf(f, "0,%d,%d000000,%s\n1,%d,%d000000,%s\n", i, 100 * i, names[i], i, 100 * i,
                names[i]);
    fclose(f);
    daemon_capture_params_t p;
    daemon_capture_params_init(&p);
    p.replay = dir;
    daemon_capture_t *c = NULL;
    assert_int_equal(daemon_capture_open(&c, &p, msg, sizeof msg), RIGCAL_STATUS_OK);
    daemon_pair_t pair;
    assert_int_equal(daemon_capture_next(c, &pair, 0, msg, sizeof msg), RIGCAL_STATUS_OK);
    daemon_capture_release(c, &pair);
    assert_int_equal(daemon_capture_next(c, &pair, 0, msg, sizeof msg), RIGCAL_STATUS_FORMAT);
    assert_non_null(strstr(msg, "f1.png"));
    assert_non_null(strstr(msg, "32x48"));
    rigcal_status_t st;
    int more = 0;
    while ((st = daemon_capture_next(c, &pair, 0, msg, sizeof msg)) != RIGCAL_STATUS_NODEV) {
        if (st == RIGCAL_STATUS_OK) {
            assert_int_equal(pair.sequence, 2);
            daemon_capture_release(c, &pair);
            more++;
        }
    }
    assert_int_equal(more, 1);
    daemon_capture_destroy(c);
    rigcal_image_free(&a);
    rigcal_image_free(&b);
    test_tmpdir_remove(dir);

    p.replay = "/nonexistent/recording";
    assert_int_not_equal(daemon_capture_open(&c, &p, msg, sizeof msg), RIGCAL_STATUS_OK);
    assert_null(c);
    assert_non_null(strstr(msg, "frames.csv"));
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_daemon_views_keep_only_still_views),
        cmocka_unit_test(test_daemon_views_not_seen_in_both),
        cmocka_unit_test(test_daemon_views_hints_follow_what_is_missing),
        cmocka_unit_test(test_daemon_views_full_at_max),
        cmocka_unit_test(test_daemon_drift_true_rig_has_no_error),
        cmocka_unit_test(test_daemon_drift_sees_a_tenth_of_a_degree),
        cmocka_unit_test(test_daemon_drift_monitor_flags_once),
        cmocka_unit_test(test_daemon_status_line_has_every_field),
        cmocka_unit_test(test_daemon_truth_round_trip),
        cmocka_unit_test(test_daemon_capture_replays_png_recording),
        cmocka_unit_test(test_daemon_capture_bad_png_frame_skipped),
    };
    return cmocka_run_group_tests(tests, setup, teardown);
}
