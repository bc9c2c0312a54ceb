/* SPDX-License-Identifier: MIT */
/* Rig files and the rig's derived matrices: E and F, rectification against OpenCV's
 * stereoRectify and its defining properties, round trip, truncation, corruption, a bad-file
 * corpus, and a writer killed at random moments while readers load. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <dirent.h>
#include <inttypes.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "rigcal/rigfile.h"
#include "rigcal/stereo.h"
#include "test_tmpdir.h"

/* Agreement with OpenCV's rectification in pixels, for lenses without and with distortion (see
 * test_rig_rectify_matches_opencv for why they differ). */
#define PIXEL_TOL 1e-4
#define PIXEL_TOL_DISTORTED 0.1

#define assert_near(a, b, tol)                                                                     \
    do {                                                                                           \
        double a_ = (a), b_ = (b);                                                                 \
        if (!(fabs(a_ - b_) <= (tol)))                                                             \
            fail_msg("%s = %.17g, %s = %.17g, differ by %g > %g", #a, a_, #b, b_, fabs(a_ - b_),   \
                     (double)(tol));                                                               \
    } while (0)

/* ---- Helpers ------------------------------------------------------------------------------- */

static uint64_t rng_state = 0x9E3779B97F4A7C15ull;

static double uniform(double lo, double hi)
{
    /* xorshift64*: reproducible across platforms. */
    rng_state ^= rng_state >> 12;
    rng_state ^= rng_state << 25;
    rng_state ^= rng_state >> 27;
    uint64_t r = rng_state * 2685821657736338717ull;
    return lo + (hi - lo) * (double)(r >> 11) / 9007199254740992.0;
}

static void mat3_vec(double out[3], const double m[9], const double v[3])
{
    for (int i = 0; i < 3; i++)
        out[i] = m[3 * i] * v[0] + m[3 * i + 1] * v[1] + m[3 * i + 2] * v[2];
}

static void mat34_vec(double out[3], const double p[12], const double v[3])
{
    for (int i = 0; i < 3; i++)
        out[i] = p[4 * i] * v[0] + p[4 * i + 1] * v[1] + p[4 * i + 2] * v[2] + p[4 * i + 3];
}

/* A 1280x960 rig with a 120 mm baseline, a slight rotation and lens distortion. */
static rigcal_rig_t make_rig(rigcal_model_t model, double baseline_mm)
{
    rigcal_rig_t rig;
    memset(&rig, 0, sizeof rig);
    rigcal_camera_init(&rig.left, model, 1280, 960, 1000.125, 1001.5, 639.5 + 1.0 / 3, 479.25);
    rigcal_camera_init(&rig.right, model, 1280, 960, 1002.75, 1003.25, 641.0 / 3 * 3, 478.5);
    rig.left.skew = model == RIGCAL_MODEL_PINHOLE ? 0 : 0.01 / 3;
    for (int i = 0; i < rigcal_model_dist_count(model); i++) {
        rig.left.dist[i] = (i % 2 ? 0.01 : -0.05) / (i + 1);
        rig.right.dist[i] = (i % 2 ? 0.012 : -0.045) / (i + 1);
    }
    const double rt[6] = {0.01, -0.02, 0.005, -baseline_mm, 1.5, -2.0 / 3};
    memcpy(rig.rt_right_left, rt, sizeof rt);
    rig.rms_px = 0.123456789;
    assert_int_equal(rigcal_rig_derive(&rig), RIGCAL_STATUS_OK);
    return rig;
}

static void full_info(rigcal_rig_info_t *info, const rigcal_rig_t *rig, int n_pairs)
{
    rigcal_rig_info_init(info);
    for (int i = 0; i < rigcal_model_param_count(rig->left.model); i++)
        info->sigma_left[i] = 1e-3 * (i + 1) / 3;
    for (int i = 0; i < rigcal_model_param_count(rig->right.model); i++)
        info->sigma_right[i] = 2e-3 * (i + 1) / 7;
    for (int i = 0; i < 6; i++)
        info->sigma_rt_right_left[i] = i < 3 ? 1e-5 * (i + 1) : 0.003 * i;
    info->rms_left_px = 0.11;
    info->rms_right_px = 0.13;
    info->epipolar_rms_px = 0.05 / 3;
    info->n_pairs = n_pairs;
    snprintf(info->source, sizeof info->source, "rigcal stereo: %d pairs of \"cumcm2008\"",
             n_pairs);
    snprintf(info->created, sizeof info->created, "2026-12-12T09:30:00Z");
}

static char tmpdir[64];

static int make_tmpdir(void **state)
{
    (void)state;
    return test_tmpdir_make(tmpdir, sizeof tmpdir, "rig");
}

static int remove_tmpdir(void **state)
{
    (void)state;
    test_tmpdir_remove(tmpdir);
    return 0;
}

/* Entries of `dir` whose names start with `prefix` ("" for all but . and ..). */
static int count_entries(const char *dir, const char *prefix)
{
    DIR *d = opendir(dir);
    int n = 0;
    struct dirent *e;
    while (d && (e = readdir(d)))
        n += strcmp(e->d_name, ".") && strcmp(e->d_name, "..") &&
             !strncmp(e->d_name, prefix, strlen(prefix));
    if (d)
        closedir(d);
    return n;
}

static size_t read_whole(char *buf, size_t cap, const char *path)
{
    FILE *f = fopen(path, "rb");
    assert_non_null(f);
    size_t n = fread(buf, 1, cap, f);
    fclose(f);
    assert_true(n < cap);
    return n;
}

/* ---- E and F ------------------------------------------------------------------------------- */

static void test_rig_essential_and_fundamental_hold_for_points(void **state)
{
    (void)state;
    rigcal_rig_t rig = make_rig(RIGCAL_MODEL_BROWN5, 120);
    double r[9];
    rigcal_rotation_from_rvec(r, NULL, rig.rt_right_left);
    /* E = [t]x R entry by entry. */
    const double *t = rig.rt_right_left + 3;
    const double tx[9] = {0, -t[2], t[1], t[2], 0, -t[0], -t[1], t[0], 0};
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            double s = 0;
            for (int k = 0; k < 3; k++)
                s += tx[3 * i + k] * r[3 * k + j];
            assert_near(rig.essential[3 * i + j], s, 1e-12 * 120);
        }
    double fmax = 0;
    for (int i = 0; i < 9; i++)
        fmax = fmax > fabs(rig.fundamental[i]) ? fmax : fabs(rig.fundamental[i]);
    assert_near(fmax, 1.0, 1e-15);
    /* x_r^T E x_l = 0 in normalised coordinates and u_r^T F u_l = 0 in pinhole pixels, for
     * points anywhere in front of both cameras. */
    for (int n = 0; n < 200; n++) {
        const double X[3] = {uniform(-800, 800), uniform(-600, 600), uniform(300, 3000)};
        double Xr[3];
        rigcal_pose_transform(Xr, NULL, NULL, rig.rt_right_left, X);
        const double xl[3] = {X[0] / X[2], X[1] / X[2], 1},
                     xr[3] = {Xr[0] / Xr[2], Xr[1] / Xr[2], 1};
        double ex[3], ul[2], ur[2], fx[3];
        mat3_vec(ex, rig.essential, xl);
        assert_near(xr[0] * ex[0] + xr[1] * ex[1] + ex[2], 0, 1e-11 * 120);
        rigcal_camera_pinhole(ul, &rig.left, xl);
        rigcal_camera_pinhole(ur, &rig.right, xr);
        const double hl[3] = {ul[0], ul[1], 1};
        mat3_vec(fx, rig.fundamental, hl);
        /* the distance of u_r to its epipolar line, px */
        double d = (ur[0] * fx[0] + ur[1] * fx[1] + fx[2]) / hypot(fx[0], fx[1]);
        assert_near(d, 0, 1e-8);
    }
}

/* ---- Rectification ------------------------------------------------------------------------- */

/* The rectified pixel (u, v) of a point X_l (left camera frame) seen by camera `k`. */
static void rectified_pixel(double uv[2], const rigcal_rig_t *rig, int k, const double X[3])
{
    double Xr[3], rect[3];
    if (k == 0) {
        mat3_vec(rect, rig->r1, X);
        /* P1 = [K' 0] */
        double h[3];
        mat34_vec(h, rig->p1, rect);
        uv[0] = h[0] / h[2];
        uv[1] = h[1] / h[2];
        return;
    }
    rigcal_pose_transform(Xr, NULL, NULL, rig->rt_right_left, X);
    mat3_vec(rect, rig->r2, Xr);
    /* the right camera's own rectified frame: K' of P2, no translation */
    const double *p = rig->p2;
    uv[0] = (p[0] * rect[0] + p[2] * rect[2]) / rect[2];
    uv[1] = (p[5] * rect[1] + p[6] * rect[2]) / rect[2];
}

static void assert_rotation(const double r[9])
{
    double rv[3];
    assert_int_equal(rigcal_rvec_from_rotation(rv, r), RIGCAL_STATUS_OK);
    double back[9];
    rigcal_rotation_from_rvec(back, NULL, rv);
    for (int i = 0; i < 9; i++)
        assert_near(back[i], r[i], 1e-12);
}

static void test_rig_rectified_rows_match_and_q_gives_depth(void **state)
{
    (void)state;
    const double baselines[] = {120, 60, 300};
    for (int b = 0; b < 3; b++)
        for (double alpha = -1; alpha <= 1; alpha += 0.5) {
            rigcal_rig_t rig = make_rig(RIGCAL_MODEL_RATIONAL8, baselines[b]);
            assert_int_equal(rigcal_stereo_rectify(rig.r1, rig.r2, rig.p1, rig.p2, rig.q, &rig.left,
                                                   &rig.right, rig.rt_right_left, alpha),
                             RIGCAL_STATUS_OK);
            assert_rotation(rig.r1);
            assert_rotation(rig.r2);
            /* the right camera's rectified frame is the left one's shifted along x */
            double t2[3];
            mat3_vec(t2, rig.r2, rig.rt_right_left + 3);
            assert_near(t2[1], 0, 1e-12 * baselines[b]);
            assert_near(t2[2], 0, 1e-12 * baselines[b]);
            assert_true(t2[0] < 0); /* right camera on the right: X_r = X_l + t, t_x < 0 */
            assert_near(rig.p2[3], rig.p2[0] * t2[0], 1e-9 * fabs(rig.p2[3]));
            for (int n = 0; n < 100; n++) {
                const double X[3] = {uniform(-500, 500), uniform(-400, 400), uniform(500, 2500)};
                double ul[2], ur[2];
                rectified_pixel(ul, &rig, 0, X);
                rectified_pixel(ur, &rig, 1, X);
                assert_near(ul[1], ur[1], 1e-9); /* same row */
                const double d = ul[0] - ur[0];
                assert_true(d > 0);
                /* Q (u, v, d, 1) is the point in the rectified left frame */
                const double in[4] = {ul[0], ul[1], d, 1};
                double out[4];
                for (int i = 0; i < 4; i++)
                    out[i] = rig.q[4 * i] * in[0] + rig.q[4 * i + 1] * in[1] +
                             rig.q[4 * i + 2] * in[2] + rig.q[4 * i + 3] * in[3];
                double rect[3];
                mat3_vec(rect, rig.r1, X);
                for (int i = 0; i < 3; i++)
                    assert_near(out[i] / out[3], rect[i], 1e-9 * rect[2]);
            }
        }
}

/* Maps a pixel of camera k's rectified image back to the source image. */
static int source_pixel(double uv[2], const rigcal_rig_t *rig, int k, const double rect_uv[2])
{
    const double *p = k == 0 ? rig->p1 : rig->p2, *r = k == 0 ? rig->r1 : rig->r2;
    const double ray[3] = {(rect_uv[0] - p[2]) / p[0], (rect_uv[1] - p[6]) / p[5], 1};
    double cam[3]; /* R^T ray */
    for (int i = 0; i < 3; i++)
        cam[i] = r[i] * ray[0] + r[3 + i] * ray[1] + r[6 + i] * ray[2];
    return rigcal_camera_project(uv, NULL, NULL, k == 0 ? &rig->left : &rig->right, cam) ==
           RIGCAL_STATUS_OK;
}

static void test_rig_rectify_alpha_zero_keeps_valid_pixels_one_keeps_all(void **state)
{
    (void)state;
    rigcal_rig_t rig = make_rig(RIGCAL_MODEL_BROWN5, 120);
    const double w = rig.left.width, h = rig.left.height;
    /* alpha 0: every pixel on the rectified image's border comes from inside both source
     * images. OpenCV bounds the valid region by a 9x9 grid, so the border may leave the
     * source by a fraction of a pixel between grid points. */
    rigcal_rig_t a0 = rig;
    assert_int_equal(rigcal_stereo_rectify(a0.r1, a0.r2, a0.p1, a0.p2, a0.q, &a0.left, &a0.right,
                                           a0.rt_right_left, 0),
                     RIGCAL_STATUS_OK);
    double worst_out = 0;
    for (int k = 0; k < 2; k++)
        for (int i = 0; i <= 200; i++) {
            const double border[4][2] = {{i * (w - 1) / 200, 0},
                                         {i * (w - 1) / 200, h - 1},
                                         {0, i * (h - 1) / 200},
                                         {w - 1, i * (h - 1) / 200}};
            for (int s = 0; s < 4; s++) {
                double uv[2];
                assert_true(source_pixel(uv, &a0, k, border[s]));
                double out = fmax(fmax(-uv[0], uv[0] - (w - 1)), fmax(-uv[1], uv[1] - (h - 1)));
                worst_out = fmax(worst_out, out);
            }
        }
    assert_true(worst_out < 0.5);
    /* alpha 1: every source pixel lands inside the rectified image (both images), and the
     * image is tight: some source border pixel lies on the rectified border. */
    rigcal_rig_t a1 = rig;
    assert_int_equal(rigcal_stereo_rectify(a1.r1, a1.r2, a1.p1, a1.p2, a1.q, &a1.left, &a1.right,
                                           a1.rt_right_left, 1),
                     RIGCAL_STATUS_OK);
    worst_out = -INFINITY;
    for (int k = 0; k < 2; k++)
        for (int i = 0; i <= 200; i++) {
            const double border[4][2] = {{i * (w - 1) / 200, 0},
                                         {i * (w - 1) / 200, h - 1},
                                         {0, i * (h - 1) / 200},
                                         {w - 1, i * (h - 1) / 200}};
            for (int s = 0; s < 4; s++) {
                double xy[2], X[3], uv[3];
                assert_int_equal(
                    rigcal_camera_unproject(xy, NULL, k == 0 ? &a1.left : &a1.right, border[s]),
                    RIGCAL_STATUS_OK);
                const double ray[3] = {xy[0], xy[1], 1};
                mat3_vec(X, k == 0 ? a1.r1 : a1.r2, ray);
                const double *p = k == 0 ? a1.p1 : a1.p2;
                uv[0] = p[0] * X[0] / X[2] + p[2];
                uv[1] = p[5] * X[1] / X[2] + p[6];
                double out = fmax(fmax(-uv[0], uv[0] - (w - 1)), fmax(-uv[1], uv[1] - (h - 1)));
                worst_out = fmax(worst_out, out);
            }
        }
    assert_true(worst_out < 0.5);
    assert_true(worst_out > -0.5);
    /* alpha -1: the mean vertical focal length, unscaled; alpha between scales linearly */
    assert_near(rig.p1[0], 0.5 * (rig.left.fy + rig.right.fy), 1e-12);
    rigcal_rig_t ah = rig;
    assert_int_equal(rigcal_stereo_rectify(ah.r1, ah.r2, ah.p1, ah.p2, ah.q, &ah.left, &ah.right,
                                           ah.rt_right_left, 0.5),
                     RIGCAL_STATUS_OK);
    assert_near(ah.p1[0], 0.5 * (a0.p1[0] + a1.p1[0]), 1e-9);
    assert_true(a1.p1[0] < a0.p1[0]); /* barrel distortion: keeping all pixels zooms out */
}

static void test_rig_rectify_parallel_rig_is_identity(void **state)
{
    (void)state;
    /* Identical pinhole cameras side by side: nothing to rotate, P = [K 0] and [K -bf],
     * Q[3][2] = 1/b (derivable by hand from OpenCV's definitions). */
    rigcal_camera_t c;
    rigcal_camera_init(&c, RIGCAL_MODEL_PINHOLE, 1024, 768, 1577, 1577, 500.25, 390.5);
    const double rt[6] = {0, 0, 0, -120, 0, 0};
    double r1[9], r2[9], p1[12], p2[12], q[16];
    assert_int_equal(rigcal_stereo_rectify(r1, r2, p1, p2, q, &c, &c, rt, -1), RIGCAL_STATUS_OK);
    const double eye[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
    const double p1_want[12] = {1577, 0, 500.25, 0, 0, 1577, 390.5, 0, 0, 0, 1, 0};
    const double p2_want[12] = {1577, 0, 500.25, -120 * 1577, 0, 1577, 390.5, 0, 0, 0, 1, 0};
    const double q_want[16] = {1, 0, 0, -500.25, 0, 1, 0,         -390.5,
                               0, 0, 0, 1577,    0, 0, 1.0 / 120, 0};
    for (int i = 0; i < 9; i++) {
        assert_near(r1[i], eye[i], 1e-15);
        assert_near(r2[i], eye[i], 1e-15);
    }
    for (int i = 0; i < 12; i++) {
        assert_near(p1[i], p1_want[i], 1e-9);
        assert_near(p2[i], p2_want[i], 1e-7);
    }
    for (int i = 0; i < 16; i++)
        assert_near(q[i], q_want[i], 1e-12);
    /* A zero baseline cannot be rectified. */
    const double zero[6] = {0.01, 0, 0, 0, 0, 0};
    assert_int_equal(rigcal_stereo_rectify(r1, r2, p1, p2, q, &c, &c, zero, -1),
                     RIGCAL_STATUS_DEGENERATE);
    rigcal_camera_t other = c;
    other.width = 640;
    assert_int_equal(rigcal_stereo_rectify(r1, r2, p1, p2, q, &c, &other, rt, -1),
                     RIGCAL_STATUS_INVAL);
}

static void test_rig_rectify_lens_folding_over_at_the_corners(void **state)
{
    (void)state;
    /* k1 = -0.5: the distorted radius peaks at 0.54 (r = 0.82), but the corners of this image
     * lie at distorted radius 1, which no point maps to. A lens fitted to the image centre
     * can be like that; the rectification must still come out (corners taken inward). */
    rigcal_rig_t rig = make_rig(RIGCAL_MODEL_BROWN5, 120);
    for (int s = 0; s < 2; s++) {
        rigcal_camera_t *c = s ? &rig.right : &rig.left;
        assert_int_equal(rigcal_camera_init(c, RIGCAL_MODEL_BROWN5, 640, 480, 400, 400, 320, 240),
                         RIGCAL_STATUS_OK);
        c->dist[0] = -0.5;
    }
    double xy[2];
    const double corner[2] = {0, 0};
    assert_int_not_equal(rigcal_camera_unproject(xy, NULL, &rig.left, corner), RIGCAL_STATUS_OK);
    for (double alpha = -1; alpha <= 1; alpha += 1) {
        assert_int_equal(rigcal_stereo_rectify(rig.r1, rig.r2, rig.p1, rig.p2, rig.q, &rig.left,
                                               &rig.right, rig.rt_right_left, alpha),
                         RIGCAL_STATUS_OK);
        assert_rotation(rig.r1);
        assert_rotation(rig.r2);
        assert_true(isfinite(rig.p1[0]) && rig.p1[0] > 0 && isfinite(rig.p1[2]) &&
                    isfinite(rig.p1[6]));
        const double X[3] = {50, -30, 800};
        double ul[2], ur[2];
        rectified_pixel(ul, &rig, 0, X);
        rectified_pixel(ur, &rig, 1, X);
        assert_near(ul[1], ur[1], 1e-9);
    }
    assert_int_equal(rigcal_rig_derive(&rig), RIGCAL_STATUS_OK);
}

typedef struct {
    const char *name;
    int width, height;
    double k1[4], d1[5], k2[4], d2[5]; /* fx fy cx cy; k1 k2 p1 p2 k3 */
    double rt[6];
    double alpha;
    double r1[9], r2[9], p1[12], p2[12], q[16];
} opencv_case_t;

/* Printed by a script calling cv2.stereoRectify(K1, D1, K2, D2, size, R, T,
 * flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha), R = cv2.Rodrigues(rt[0:3]). */
static const opencv_case_t opencv_cases[] = {
    {"horizontal",
     1280,
     960,
     {1000, 1001, 639.5, 479.5},
     {-0.20000000000000001, 0.050000000000000003, 0.001, -0.00050000000000000001, 0},
     {1002, 1003, 641, 478},
     {-0.20999999999999999, 0.059999999999999998, -0.001, 0.00040000000000000002, 0},
     {0.01, -0.02, 0.0050000000000000001, -120, 1.5, -2},
     -1,
     {0.99984302924115809, -0.017429176170917594, -0.0031844459279043854, 0.017412764149698706,
      0.99983532399231467, -0.0051108259459845123, 0.0032729990118537501, 0.0050545736898673877,
      0.99998186921677834},
     {0.99978305672811218, -0.012497288209097753, 0.016663050945466908, 0.012412425547664656,
      0.9999095113387928, 0.0051866006439961095, -0.016726361571368736, -0.0049786465666248796,
      0.9998477093572542},
     {1002, 0, 629.94678497314453, 0, 0, 1002, 478.50022888183594, 0, 0, 0, 1, 0},
     {1002, 0, 629.94678497314453, -120266.0909192612, 0, 1002, 478.50022888183594, 0, 0, 0, 1, 0},
     {1, 0, 0, -629.94678497314453, 0, 1, 0, -478.50022888183594, 0, 0, 0, 1002, 0, 0,
      0.0083315254727342677, -0}},
    {"horizontal",
     1280,
     960,
     {1000, 1001, 639.5, 479.5},
     {-0.20000000000000001, 0.050000000000000003, 0.001, -0.00050000000000000001, 0},
     {1002, 1003, 641, 478},
     {-0.20999999999999999, 0.059999999999999998, -0.001, 0.00040000000000000002, 0},
     {0.01, -0.02, 0.0050000000000000001, -120, 1.5, -2},
     0,
     {0.99984302924115809, -0.017429176170917594, -0.0031844459279043854, 0.017412764149698706,
      0.99983532399231467, -0.0051108259459845123, 0.0032729990118537501, 0.0050545736898673877,
      0.99998186921677834},
     {0.99978305672811218, -0.012497288209097753, 0.016663050945466908, 0.012412425547664656,
      0.9999095113387928, 0.0051866006439961095, -0.016726361571368736, -0.0049786465666248796,
      0.9998477093572542},
     {969.67192754931727, 0, 629.94678497314453, 0, 0, 969.67192754931727, 478.50022888183594, 0, 0,
      0, 1, 0},
     {969.67192754931727, 0, 629.94678497314453, -116385.88043962221, 0, 969.67192754931727,
      478.50022888183594, 0, 0, 0, 1, 0},
     {1, 0, 0, -629.94678497314453, 0, 1, 0, -478.50022888183594, 0, 0, 0, 969.67192754931727, 0, 0,
      0.0083315254727342677, -0}},
    {"horizontal",
     1280,
     960,
     {1000, 1001, 639.5, 479.5},
     {-0.20000000000000001, 0.050000000000000003, 0.001, -0.00050000000000000001, 0},
     {1002, 1003, 641, 478},
     {-0.20999999999999999, 0.059999999999999998, -0.001, 0.00040000000000000002, 0},
     {0.01, -0.02, 0.0050000000000000001, -120, 1.5, -2},
     0.5,
     {0.99984302924115809, -0.017429176170917594, -0.0031844459279043854, 0.017412764149698706,
      0.99983532399231467, -0.0051108259459845123, 0.0032729990118537501, 0.0050545736898673877,
      0.99998186921677834},
     {0.99978305672811218, -0.012497288209097753, 0.016663050945466908, 0.012412425547664656,
      0.9999095113387928, 0.0051866006439961095, -0.016726361571368736, -0.0049786465666248796,
      0.9998477093572542},
     {899.79160597379473, 0, 629.94678497314453, 0, 0, 899.79160597379473, 478.50022888183594, 0, 0,
      0, 1, 0},
     {899.79160597379473, 0, 629.94678497314453, -107998.42224793657, 0, 899.79160597379473,
      478.50022888183594, 0, 0, 0, 1, 0},
     {1, 0, 0, -629.94678497314453, 0, 1, 0, -478.50022888183594, 0, 0, 0, 899.79160597379473, 0, 0,
      0.0083315254727342677, -0}},
    {"horizontal",
     1280,
     960,
     {1000, 1001, 639.5, 479.5},
     {-0.20000000000000001, 0.050000000000000003, 0.001, -0.00050000000000000001, 0},
     {1002, 1003, 641, 478},
     {-0.20999999999999999, 0.059999999999999998, -0.001, 0.00040000000000000002, 0},
     {0.01, -0.02, 0.0050000000000000001, -120, 1.5, -2},
     1,
     {0.99984302924115809, -0.017429176170917594, -0.0031844459279043854, 0.017412764149698706,
      0.99983532399231467, -0.0051108259459845123, 0.0032729990118537501, 0.0050545736898673877,
      0.99998186921677834},
     {0.99978305672811218, -0.012497288209097753, 0.016663050945466908, 0.012412425547664656,
      0.9999095113387928, 0.0051866006439961095, -0.016726361571368736, -0.0049786465666248796,
      0.9998477093572542},
     {829.91128439827219, 0, 629.94678497314453, 0, 0, 829.91128439827219, 478.50022888183594, 0, 0,
      0, 1, 0},
     {829.91128439827219, 0, 629.94678497314453, -99610.964056250945, 0, 829.91128439827219,
      478.50022888183594, 0, 0, 0, 1, 0},
     {1, 0, 0, -629.94678497314453, 0, 1, 0, -478.50022888183594, 0, 0, 0, 829.91128439827219, 0, 0,
      0.0083315254727342677, -0}},
    {"vertical",
     640,
     480,
     {800, 800, 320, 240},
     {0, 0, 0, 0, 0},
     {810, 805, 322, 236},
     {0, 0, 0, 0, 0},
     {0.02, 0.01, -0.029999999999999999, 2, -90, 1},
     -1,
     {0.99863169182493072, 0.052129529197819095, 0.0041540665004558075, -0.051973667651279927,
      0.99815281451400517, -0.031459446095636098, -0.0057863592828980032, 0.031200497806664274,
      0.9994963966832825},
     {0.99974145246765489, 0.022159854670612371, -0.0050959845801303097, -0.022215366685355509,
      0.99969150084103142, -0.011107683342677727, 0.0048482678245722836, 0.011218020644629912,
      0.99992532236758458},
     {805, 0, 321.34567260742188, 0, 0, 805, 256.63920402526855, 0, 0, 0, 1, 0},
     {805, 0, 321.34567260742188, 0, 0, 805, 256.63920402526855, -72472.357661386995, 0, 0, 1, 0},
     {1, 0, 0, -321.34567260742188, 0, 1, 0, -256.63920402526855, 0, 0, 0, 805, 0, 0,
      0.011107683342678127, -0}},
    {"vertical",
     640,
     480,
     {800, 800, 320, 240},
     {0, 0, 0, 0, 0},
     {810, 805, 322, 236},
     {0, 0, 0, 0, 0},
     {0.02, 0.01, -0.029999999999999999, 2, -90, 1},
     0,
     {0.99863169182493072, 0.052129529197819095, 0.0041540665004558075, -0.051973667651279927,
      0.99815281451400517, -0.031459446095636098, -0.0057863592828980032, 0.031200497806664274,
      0.9994963966832825},
     {0.99974145246765489, 0.022159854670612371, -0.0050959845801303097, -0.022215366685355509,
      0.99969150084103142, -0.011107683342677727, 0.0048482678245722836, 0.011218020644629912,
      0.99992532236758458},
     {909.73777254429683, 0, 321.34567260742188, 0, 0, 909.73777254429683, 256.63920402526855, 0, 0,
      0, 1, 0},
     {909.73777254429683, 0, 321.34567260742188, 0, 0, 909.73777254429683, 256.63920402526855,
      -81901.666124104115, 0, 0, 1, 0},
     {1, 0, 0, -321.34567260742188, 0, 1, 0, -256.63920402526855, 0, 0, 0, 909.73777254429683, 0, 0,
      0.011107683342678127, -0}},
    {"vertical",
     640,
     480,
     {800, 800, 320, 240},
     {0, 0, 0, 0, 0},
     {810, 805, 322, 236},
     {0, 0, 0, 0, 0},
     {0.02, 0.01, -0.029999999999999999, 2, -90, 1},
     0.5,
     {0.99863169182493072, 0.052129529197819095, 0.0041540665004558075, -0.051973667651279927,
      0.99815281451400517, -0.031459446095636098, -0.0057863592828980032, 0.031200497806664274,
      0.9994963966832825},
     {0.99974145246765489, 0.022159854670612371, -0.0050959845801303097, -0.022215366685355509,
      0.99969150084103142, -0.011107683342677727, 0.0048482678245722836, 0.011218020644629912,
      0.99992532236758458},
     {815.35545325119654, 0, 321.34567260742188, 0, 0, 815.35545325119654, 256.63920402526855, 0, 0,
      0, 1, 0},
     {815.35545325119654, 0, 321.34567260742188, 0, 0, 815.35545325119654, 256.63920402526855,
      -73404.636061096928, 0, 0, 1, 0},
     {1, 0, 0, -321.34567260742188, 0, 1, 0, -256.63920402526855, 0, 0, 0, 815.35545325119654, 0, 0,
      0.011107683342678127, -0}},
    {"vertical",
     640,
     480,
     {800, 800, 320, 240},
     {0, 0, 0, 0, 0},
     {810, 805, 322, 236},
     {0, 0, 0, 0, 0},
     {0.02, 0.01, -0.029999999999999999, 2, -90, 1},
     1,
     {0.99863169182493072, 0.052129529197819095, 0.0041540665004558075, -0.051973667651279927,
      0.99815281451400517, -0.031459446095636098, -0.0057863592828980032, 0.031200497806664274,
      0.9994963966832825},
     {0.99974145246765489, 0.022159854670612371, -0.0050959845801303097, -0.022215366685355509,
      0.99969150084103142, -0.011107683342677727, 0.0048482678245722836, 0.011218020644629912,
      0.99992532236758458},
     {720.97313395809647, 0, 321.34567260742188, 0, 0, 720.97313395809647, 256.63920402526855, 0, 0,
      0, 1, 0},
     {720.97313395809647, 0, 321.34567260742188, 0, 0, 720.97313395809647, 256.63920402526855,
      -64907.605998089748, 0, 0, 1, 0},
     {1, 0, 0, -321.34567260742188, 0, 1, 0, -256.63920402526855, 0, 0, 0, 720.97313395809647, 0, 0,
      0.011107683342678127, -0}},
};

static void opencv_case_cameras(rigcal_camera_t *left, rigcal_camera_t *right,
                                const opencv_case_t *c)
{
    rigcal_camera_init(left, RIGCAL_MODEL_BROWN5, c->width, c->height, c->k1[0], c->k1[1], c->k1[2],
                       c->k1[3]);
    rigcal_camera_init(right, RIGCAL_MODEL_BROWN5, c->width, c->height, c->k2[0], c->k2[1],
                       c->k2[2], c->k2[3]);
    memcpy(left->dist, c->d1, sizeof c->d1);
    memcpy(right->dist, c->d2, sizeof c->d2);
}

static void test_rig_rectify_matches_opencv(void **state)
{
    (void)state;
    for (size_t n = 0; n < sizeof opencv_cases / sizeof opencv_cases[0]; n++) {
        const opencv_case_t *c = &opencv_cases[n];
        rigcal_camera_t left, right;
        opencv_case_cameras(&left, &right, c);
        double r1[9], r2[9], p1[12], p2[12], q[16];
        assert_int_equal(rigcal_stereo_rectify(r1, r2, p1, p2, q, &left, &right, c->rt, c->alpha),
                         RIGCAL_STATUS_OK);
        /* The rotations are the same computation in double precision. */
        for (int i = 0; i < 9; i++) {
            assert_near(r1[i], c->r1[i], 1e-12);
            assert_near(r2[i], c->r2[i], 1e-12);
        }
        /* OpenCV averages the image corners in single precision and undistorts them (and the
         * 9x9 grid for alpha >= 0) with cvUndistortPoints' default 5 fixed-point iterations,
         * which leave the corners of these lenses up to 0.07 px from the true inverse; rigcal
         * inverts the lens to 1e-12 (test_rig_rectify_matches_opencv_steps_with_exact_lens
         * inverse shows that this is the whole difference). So without distortion the two
         * agree to single precision, with it to what the iterations leave. */
        const int distorted = c->d1[0] != 0 || c->d2[0] != 0;
        const double tol_px = distorted ? PIXEL_TOL_DISTORTED : PIXEL_TOL;
        double worst = 0;
        for (int i = 0; i < 12; i++) {
            const int baseline_term = i == 3 || i == 7; /* f * Tx, relative */
            const double d1 = fabs(p1[i] - c->p1[i]);
            const double d2 = fabs(p2[i] - c->p2[i]) / (baseline_term ? fabs(c->rt[3 + i / 4]) : 1);
            worst = fmax(worst, fmax(d1, d2));
            if (d1 > tol_px || d2 > tol_px)
                fail_msg("%s alpha %g: P1[%d] %.9g (OpenCV %.9g), P2[%d] %.9g (OpenCV %.9g)",
                         c->name, c->alpha, i, p1[i], c->p1[i], i, p2[i], c->p2[i]);
        }
        for (int i = 0; i < 16; i++)
            assert_near(q[i], c->q[i], i >= 12 ? 1e-9 : tol_px);
        print_message("%s alpha %4.1f: P1, P2 within %.2g px of OpenCV's\n", c->name, c->alpha,
                      worst);
    }
}

/* OpenCV's stereoRectify steps redone in Python for the "horizontal" rig above with OpenCV's
 * own functions, but with its lens inverse run to convergence (cv2.undistortPoints with
 * criteria of 500 iterations and 1e-16): alpha, focal length, principal point. */
static const double exact_inverse_cases[][4] = {
    {-1, 1002.0, 629.945695976855, 478.50071885875485},
    {0, 969.6706907257216, 629.945695976855, 478.50071885875485},
    {1, 829.8575100414262, 629.945695976855, 478.50071885875485},
};

static void test_rig_rectify_matches_opencv_steps_with_exact_lens_inverse(void **state)
{
    (void)state;
    const opencv_case_t *c = &opencv_cases[0];
    assert_string_equal(c->name, "horizontal");
    rigcal_camera_t left, right;
    opencv_case_cameras(&left, &right, c);
    for (size_t n = 0; n < sizeof exact_inverse_cases / sizeof exact_inverse_cases[0]; n++) {
        const double *e = exact_inverse_cases[n];
        double p1[12], p2[12];
        assert_int_equal(
            rigcal_stereo_rectify(NULL, NULL, p1, p2, NULL, &left, &right, c->rt, e[0]),
            RIGCAL_STATUS_OK);
        assert_near(p1[0], e[1], 1e-8);
        assert_near(p1[2], e[2], 1e-8);
        assert_near(p1[6], e[3], 1e-8);
        assert_near(p2[2], e[2], 1e-8);
    }
}

/* ---- Rig files ----------------------------------------------------------------------------- */

static void assert_same_rig(const rigcal_rig_t *a, const rigcal_rig_t *b)
{
    assert_memory_equal(a, b, sizeof *a);
}

static void test_rig_round_trip_is_exact(void **state)
{
    (void)state;
    for (int m = 0; m < RIGCAL_MODEL_COUNT_; m++) {
        rigcal_rig_t rig = make_rig((rigcal_model_t)m, 120), back;
        rigcal_rig_info_t info, info_back;
        full_info(&info, &rig, 20);
        char path[128];
        snprintf(path, sizeof path, "%s/rig%d.yaml", tmpdir, m);
        rigcal_file_error_t err;
        assert_int_equal(rigcal_rig_save(&err, path, &rig, &info), RIGCAL_STATUS_OK);
        memset(&back, 0, sizeof back);
        assert_int_equal(rigcal_rig_load(&back, &info_back, &err, path), RIGCAL_STATUS_OK);
        assert_same_rig(&rig, &back);
        assert_memory_equal(&info, &info_back, sizeof info);
        /* Without info: the unknowns stay unknown, and `created` is filled in. */
        rigcal_rig_info_t none;
        assert_int_equal(rigcal_rig_save(&err, path, &rig, NULL), RIGCAL_STATUS_OK);
        assert_int_equal(rigcal_rig_load(&back, &none, &err, path), RIGCAL_STATUS_OK);
        assert_same_rig(&rig, &back);
        assert_true(isnan(none.sigma_left[0]) && isnan(none.rms_left_px) && none.n_pairs == 0);
        assert_int_equal(strlen(none.created), 20);
    }
    assert_int_equal(count_entries(tmpdir, ""), RIGCAL_MODEL_COUNT_); /* no temporary files */
}

static void test_rig_file_has_opencv_keys_and_units(void **state)
{
    (void)state;
    rigcal_rig_t rig = make_rig(RIGCAL_MODEL_BROWN5, 120);
    char path[128];
    snprintf(path, sizeof path, "%s/keys.yaml", tmpdir);
    rigcal_file_error_t err;
    assert_int_equal(rigcal_rig_save(&err, path, &rig, NULL), RIGCAL_STATUS_OK);
    static char text[16384];
    size_t n = read_whole(text, sizeof text, path);
    text[n] = '\0';
    static const char *const keys[] = {"\nK1: !!opencv-matrix",
                                       "\nD1: ",
                                       "\nK2: ",
                                       "\nD2: ",
                                       "\nR: ",
                                       "\nT: ",
                                       "\nE: ",
                                       "\nF: ",
                                       "\nR1: ",
                                       "\nR2: ",
                                       "\nP1: ",
                                       "\nP2: ",
                                       "\nQ: ",
                                       "\nimage_width: 1280\n",
                                       "\nimage_height: 960\n",
                                       "\nrms: "};
    for (size_t i = 0; i < sizeof keys / sizeof keys[0]; i++)
        if (!strstr(text, keys[i]))
            fail_msg("no '%s' in the rig file", keys[i] + 1);
    /* T in the target's units (mm) as given, a 3x1 column like stereoCalibrate's. */
    assert_non_null(strstr(text, "T: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n"
                                 "   data: [ -120., 1.5, "));
    assert_int_equal(strncmp(text, "%YAML:1.0\n---\nrigcal_format_version: 1\n", 39), 0);
    unlink(path);
}

static void test_rig_every_truncation_and_bit_flip_refused(void **state)
{
    (void)state;
    rigcal_rig_t rig = make_rig(RIGCAL_MODEL_RATIONAL8, 120), back;
    rigcal_rig_info_t info;
    full_info(&info, &rig, 15);
    char path[128];
    snprintf(path, sizeof path, "%s/cut.yaml", tmpdir);
    rigcal_file_error_t err;
    assert_int_equal(rigcal_rig_save(&err, path, &rig, &info), RIGCAL_STATUS_OK);
    static char text[16384];
    const size_t n = read_whole(text, sizeof text, path);
    unlink(path);
    assert_int_equal(rigcal_rig_file_parse(&back, NULL, &err, text, n, 0), RIGCAL_STATUS_OK);
    memset(&back, 0x5a, sizeof back);
    rigcal_rig_t untouched = back;
    /* Every prefix short of the final newline. */
    for (size_t len = 0; len + 1 < n; len++) {
        rigcal_status_t st = rigcal_rig_file_parse(&back, NULL, &err, text, len, 0);
        if (st != RIGCAL_STATUS_FORMAT || !err.message[0])
            fail_msg("prefix of %zu/%zu bytes: %s '%s'", len, n, rigcal_status_name(st),
                     err.message);
    }
    /* One flipped bit in every byte (bit i mod 8 of byte i). */
    for (size_t i = 0; i < n; i++) {
        text[i] = (char)(text[i] ^ (1 << (i % 8)));
        rigcal_status_t st = rigcal_rig_file_parse(&back, NULL, &err, text, n, 0);
        text[i] = (char)(text[i] ^ (1 << (i % 8)));
        if (st == RIGCAL_STATUS_OK || !err.message[0])
            fail_msg("bit %zu of byte %zu flipped: %s '%s'", i % 8, i, rigcal_status_name(st),
                     err.message);
    }
    assert_memory_equal(&back, &untouched, sizeof back);
    /* The untouched text still reads. */
    assert_int_equal(rigcal_rig_file_parse(&back, NULL, &err, text, n, 0), RIGCAL_STATUS_OK);
}

typedef struct {
    const char *file;
    rigcal_status_t status;
    const char *message; /* a fragment the error must contain */
} bad_case_t;

/* tests/unit/rig_bad/: rig files rigcal wrote, each edited in one way and (except where the
 * seal is the point) sealed again, so the check that must catch it is reached. */
static const bad_case_t bad_cases[] = {
    {"empty.yaml", RIGCAL_STATUS_FORMAT, "no 'rigcal_format_version'"},
    {"foreign.yaml", RIGCAL_STATUS_FORMAT, "no 'rigcal_format_version'"},
    {"future_version.yaml", RIGCAL_STATUS_UNSUPPORTED, "rigcal_format_version 2"},
    {"bad_checksum.yaml", RIGCAL_STATUS_FORMAT, "checksum mismatch"},
    {"no_checksum.yaml", RIGCAL_STATUS_FORMAT, "no rigcal_checksum line"},
    {"missing_T.yaml", RIGCAL_STATUS_FORMAT, "missing key 'T'"},
    {"missing_Q.yaml", RIGCAL_STATUS_FORMAT, "missing key 'Q'"},
    {"missing_model.yaml", RIGCAL_STATUS_FORMAT, "missing key 'rigcal_model_right'"},
    {"missing_width.yaml", RIGCAL_STATUS_FORMAT, "missing key 'image_width'"},
    {"unknown_model.yaml", RIGCAL_STATUS_UNSUPPORTED, "unknown rigcal_model_left 'fisheye'"},
    {"short_K2.yaml", RIGCAL_STATUS_FORMAT, "matrix 'K2' is 3x3 but holds 8 values"},
    {"T_2x1.yaml", RIGCAL_STATUS_FORMAT, "'T' must be 3x1"},
    {"R_not_rotation.yaml", RIGCAL_STATUS_FORMAT, "'R' is not a rotation matrix"},
    {"R_rvec_disagree.yaml", RIGCAL_STATUS_FORMAT, "'R' and 'rigcal_rvec' disagree"},
    {"zero_baseline.yaml", RIGCAL_STATUS_FORMAT, "'T' is zero"},
    {"E_mismatch.yaml", RIGCAL_STATUS_FORMAT, "'E' does not match"},
    {"F_mismatch.yaml", RIGCAL_STATUS_FORMAT, "'F' does not match"},
    {"R1_not_rectifying.yaml", RIGCAL_STATUS_FORMAT, "'R1' and 'R2' do not rectify"},
    {"P2_baseline.yaml", RIGCAL_STATUS_FORMAT, "'P2' does not match"},
    {"Q_mismatch.yaml", RIGCAL_STATUS_FORMAT, "'Q' does not match"},
    {"nan_rms.yaml", RIGCAL_STATUS_FORMAT, "'rms' is not a finite number"},
    {"sigma_length.yaml", RIGCAL_STATUS_FORMAT, "'rigcal_sigma_left' must be 1x10"},
    {"thin_prism.yaml", RIGCAL_STATUS_UNSUPPORTED, "D1: distortion terms beyond the model's"},
    {"negative_size.yaml", RIGCAL_STATUS_FORMAT, "image size -1280x960 is not positive"},
};

static void test_rig_bad_files_refused_with_reason(void **state)
{
    (void)state;
    const size_t n = sizeof bad_cases / sizeof bad_cases[0];
    for (size_t i = 0; i < n; i++) {
        char path[512];
        snprintf(path, sizeof path, "%s/rig_bad/%s", RIGCAL_TESTS_UNIT, bad_cases[i].file);
        rigcal_rig_t rig;
        memset(&rig, 0x5a, sizeof rig);
        rigcal_rig_t untouched = rig;
        rigcal_file_error_t err;
        rigcal_status_t st = rigcal_rig_load(&rig, NULL, &err, path);
        if (st != bad_cases[i].status || !strstr(err.message, bad_cases[i].message))
            fail_msg("%s: got %s '%s', want %s '%s'", bad_cases[i].file, rigcal_status_name(st),
                     err.message, rigcal_status_name(bad_cases[i].status), bad_cases[i].message);
        assert_memory_equal(&rig, &untouched, sizeof rig);
        assert_non_null(strstr(err.message, bad_cases[i].file)); /* names the file */
    }
    /* Every file in the corpus has a case above. */
    assert_int_equal(count_entries(RIGCAL_TESTS_UNIT "/rig_bad", ""), (int)n);
}

static void test_rig_reads_file_opencv_wrote_only_when_foreign(void **state)
{
    (void)state;
    /* rig_good/opencv5_stereo.yaml was written by cv::FileStorage (opencv-python 5.1.0): E, F
     * (F scaled to F[2][2] = 1) and cv2.stereoRectify's R1 R2 P1 P2 Q for its K, D, R, T. */
    static char text[16384];
    const size_t n =
        read_whole(text, sizeof text, RIGCAL_TESTS_UNIT "/rig_good/opencv5_stereo.yaml");
    rigcal_rig_t rig;
    rigcal_rig_info_t info;
    rigcal_file_error_t err;
    assert_int_equal(rigcal_rig_file_parse(&rig, &info, &err, text, n, 0), RIGCAL_STATUS_FORMAT);
    assert_non_null(strstr(err.message, "rigcal_format_version"));
    assert_int_equal(rigcal_rig_file_parse(&rig, &info, &err, text, n, RIGCAL_RIG_PARSE_FOREIGN),
                     RIGCAL_STATUS_OK);
    assert_int_equal(rig.left.model, RIGCAL_MODEL_BROWN5);
    assert_int_equal(rig.left.width, 1280);
    assert_int_equal(rig.right.height, 960);
    assert_true(rig.left.fx == 1000 && rig.right.fy == 1003 && rig.right.cx == 641);
    assert_true(rig.left.dist[0] == -0.2 && rig.right.dist[3] == 0.0004);
    assert_near(rig.rt_right_left[0], 0.01, 1e-12);
    assert_near(rig.rt_right_left[1], -0.02, 1e-12);
    assert_true(rig.rt_right_left[3] == -120 && rig.rt_right_left[4] == 1.5);
    assert_true(rig.rms_px == 0.2345);
    assert_true(isnan(info.rms_left_px) && info.n_pairs == 0);
    /* Its derived matrices are the ones rigcal computes (rectification as in the OpenCV
     * comparison above). */
    rigcal_rig_t mine = rig;
    assert_int_equal(rigcal_rig_derive(&mine), RIGCAL_STATUS_OK);
    for (int i = 0; i < 9; i++) {
        assert_near(mine.essential[i], rig.essential[i], 1e-9);
        assert_near(mine.r1[i], rig.r1[i], 1e-12);
    }
    for (int i = 0; i < 12; i++)
        assert_near(mine.p1[i], rig.p1[i], PIXEL_TOL_DISTORTED);
}

static void test_rig_save_refuses_inconsistent_rig_and_keeps_old_file(void **state)
{
    (void)state;
    rigcal_rig_t rig = make_rig(RIGCAL_MODEL_BROWN5, 120), back;
    char path[128];
    snprintf(path, sizeof path, "%s/keep.yaml", tmpdir);
    rigcal_file_error_t err;
    assert_int_equal(rigcal_rig_save(&err, path, &rig, NULL), RIGCAL_STATUS_OK);
    /* Derived matrices left stale after a change of pose: refused, the old file stays. */
    rigcal_rig_t stale = rig;
    stale.rt_right_left[3] = -130;
    assert_int_equal(rigcal_rig_save(&err, path, &stale, NULL), RIGCAL_STATUS_INVAL);
    assert_non_null(strstr(err.message, "'E' does not match"));
    /* Never derived at all. */
    rigcal_rig_t raw = rig;
    memset(raw.essential, 0,
           sizeof raw.essential + sizeof raw.fundamental + sizeof raw.r1 + sizeof raw.r2 +
               sizeof raw.p1 + sizeof raw.p2 + sizeof raw.q);
    assert_int_equal(rigcal_rig_save(&err, path, &raw, NULL), RIGCAL_STATUS_INVAL);
    /* Cameras of different sizes. */
    rigcal_rig_t sizes = rig;
    sizes.right.width = 640;
    assert_int_equal(rigcal_rig_save(&err, path, &sizes, NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_rig_derive(&sizes), RIGCAL_STATUS_INVAL);
    /* Zero baseline. */
    rigcal_rig_t zero = rig;
    memset(zero.rt_right_left + 3, 0, 3 * sizeof(double));
    assert_int_equal(rigcal_rig_derive(&zero), RIGCAL_STATUS_DEGENERATE);
    /* A folder that does not exist. */
    char bad[160];
    snprintf(bad, sizeof bad, "%s/no/such/rig.yaml", tmpdir);
    assert_int_equal(rigcal_rig_save(&err, bad, &rig, NULL), RIGCAL_STATUS_IO);
    assert_non_null(strstr(err.message, "no/such"));
    assert_int_equal(rigcal_rig_load(&back, NULL, &err, bad), RIGCAL_STATUS_IO);
    assert_int_equal(rigcal_rig_load(&back, NULL, &err, path), RIGCAL_STATUS_OK);
    assert_same_rig(&rig, &back);
    assert_int_equal(count_entries(tmpdir, ".keep.yaml"), 0); /* no temporary file left */
    unlink(path);
    /* Arguments. */
    assert_int_equal(rigcal_rig_save(&err, NULL, &rig, NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_rig_load(NULL, NULL, &err, path), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_rig_file_parse(&back, NULL, NULL, NULL, 5, 0), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_rig_file_parse(&back, NULL, NULL, "", 0, 0x80), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_rig_derive(NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_stereo_matrices(NULL, NULL, NULL, &rig.right, rig.rt_right_left),
                     RIGCAL_STATUS_INVAL);
}

/* ---- Killed writers ------------------------------------------------------------------------ */

#define KILL_ROUNDS 200

static double ms_between(const struct timespec *a, const struct timespec *b)
{
    return (double)(b->tv_sec - a->tv_sec) * 1e3 + (double)(b->tv_nsec - a->tv_nsec) * 1e-6;
}

static int same_rig(const rigcal_rig_t *a, const rigcal_rig_t *b)
{
    return memcmp(a, b, sizeof *a) == 0;
}

static void test_rig_killed_writer_leaves_old_or_new_rig(void **state)
{
    (void)state;
    /* Two rigs the writer alternates between; every load, while it writes and after it is
     * killed at a random moment, must give exactly one of them. */
    const rigcal_rig_t a = make_rig(RIGCAL_MODEL_BROWN5, 120);
    const rigcal_rig_t b = make_rig(RIGCAL_MODEL_RATIONAL8, 95);
    char path[128];
    snprintf(path, sizeof path, "%s/live.yaml", tmpdir);
    rigcal_file_error_t err;
    assert_int_equal(rigcal_rig_save(&err, path, &a, NULL), RIGCAL_STATUS_OK);
    /* The writer publishes how many saves it completed and how long the last one took, so
     * that the parent can kill it at a random phase of a save whatever the disk's speed. */
    typedef struct {
        volatile uint64_t saves;
        volatile double last_ms;
    } progress_t;
    progress_t *pr =
        mmap(NULL, sizeof *pr, PROT_READ | PROT_WRITE, MAP_SHARED | MAP_ANONYMOUS, -1, 0);
    assert_true(pr != MAP_FAILED);
    size_t loads = 0, seen_a = 0, seen_b = 0;
    uint64_t total_saves = 0;
    double save_ms = 1;
    int holds_a = 1;
    for (int round = 0; round < KILL_ROUNDS; round++) {
        pr->saves = 0;
        pid_t pid = fork();
        assert_true(pid >= 0);
        if (pid == 0) {
            /* First the rig the file does not hold, then alternately. */
            rigcal_file_error_t e;
            for (uint64_t k = 0;; k++) {
                struct timespec s0, s1;
                clock_gettime(CLOCK_MONOTONIC, &s0);
                if (rigcal_rig_save(&e, path, (k % 2 == 0) == holds_a ? &b : &a, NULL) !=
                    RIGCAL_STATUS_OK)
                    _exit(3);
                clock_gettime(CLOCK_MONOTONIC, &s1);
                pr->last_ms = ms_between(&s0, &s1);
                pr->saves++;
            }
        }
        /* Read while it writes: until it has completed 0, 1 or 2 saves, then for a random
         * part of one more save; then kill it. */
        const uint64_t wait_saves = (uint64_t)uniform(0, 3);
        double extra_ms = -1;
        struct timespec t0, now;
        clock_gettime(CLOCK_MONOTONIC, &t0);
        for (;;) {
            rigcal_rig_t got;
            rigcal_status_t st = rigcal_rig_load(&got, NULL, &err, path);
            if (st != RIGCAL_STATUS_OK || !(same_rig(&got, &a) || same_rig(&got, &b))) {
                kill(pid, SIGKILL);
                waitpid(pid, NULL, 0);
                fail_msg("round %d: a load during writing gave %s '%s'", round,
                         rigcal_status_name(st), err.message);
            }
            loads++;
            clock_gettime(CLOCK_MONOTONIC, &now);
            if (extra_ms < 0 && pr->saves >= wait_saves) {
                if (pr->saves > 0)
                    save_ms = pr->last_ms;
                extra_ms = uniform(0, 1.2 * save_ms);
                t0 = now;
            }
            if (extra_ms >= 0 && ms_between(&t0, &now) >= extra_ms)
                break;
            if (extra_ms < 0 && ms_between(&t0, &now) > 20000) {
                kill(pid, SIGKILL);
                waitpid(pid, NULL, 0);
                fail_msg("round %d: the writer made no progress for 20 s", round);
            }
        }
        kill(pid, SIGKILL);
        int status = 0;
        assert_int_equal(waitpid(pid, &status, 0), pid);
        assert_true(WIFSIGNALED(status)); /* killed, not failed */
        total_saves += pr->saves;
        rigcal_rig_t got;
        rigcal_status_t st = rigcal_rig_load(&got, NULL, &err, path);
        if (st != RIGCAL_STATUS_OK)
            fail_msg("round %d: after the kill: %s '%s'", round, rigcal_status_name(st),
                     err.message);
        if (same_rig(&got, &a))
            seen_a++, holds_a = 1;
        else if (same_rig(&got, &b))
            seen_b++, holds_a = 0;
        else
            fail_msg("round %d: after the kill the file holds neither rig", round);
    }
    /* The kills landed at different moments: both rigs were left behind, and some kills came
     * in the middle of a save, leaving its temporary file (".live.yaml.tmp-PID-N", which no
     * reader opens). The next save still works. */
    const int leftovers = count_entries(tmpdir, ".live.yaml.tmp-");
    print_message("%d kills (the last save took %.2f ms): %" PRIu64
                  " saves completed, %zu loads while "
                  "writing; left rig A %zu times, rig B %zu times, %d temporary files\n",
                  KILL_ROUNDS, save_ms, total_saves, loads, seen_a, seen_b, leftovers);
    assert_true(seen_a > 0 && seen_b > 0);
    assert_true(leftovers > 0 && leftovers <= KILL_ROUNDS);
    assert_int_equal(rigcal_rig_save(&err, path, &b, NULL), RIGCAL_STATUS_OK);
    rigcal_rig_t got;
    assert_int_equal(rigcal_rig_load(&got, NULL, &err, path), RIGCAL_STATUS_OK);
    assert_true(same_rig(&got, &b));
    munmap(pr, sizeof *pr);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_rig_essential_and_fundamental_hold_for_points),
        cmocka_unit_test(test_rig_rectified_rows_match_and_q_gives_depth),
        cmocka_unit_test(test_rig_rectify_alpha_zero_keeps_valid_pixels_one_keeps_all),
        cmocka_unit_test(test_rig_rectify_parallel_rig_is_identity),
        cmocka_unit_test(test_rig_rectify_lens_folding_over_at_the_corners),
        cmocka_unit_test(test_rig_rectify_matches_opencv),
        cmocka_unit_test(test_rig_rectify_matches_opencv_steps_with_exact_lens_inverse),
        cmocka_unit_test(test_rig_round_trip_is_exact),
        cmocka_unit_test(test_rig_file_has_opencv_keys_and_units),
        cmocka_unit_test(test_rig_every_truncation_and_bit_flip_refused),
        cmocka_unit_test(test_rig_bad_files_refused_with_reason),
        cmocka_unit_test(test_rig_reads_file_opencv_wrote_only_when_foreign),
        cmocka_unit_test(test_rig_save_refuses_inconsistent_rig_and_keeps_old_file),
        cmocka_unit_test(test_rig_killed_writer_leaves_old_or_new_rig),
    };
    return cmocka_run_group_tests(tests, make_tmpdir, remove_tmpdir);
}
