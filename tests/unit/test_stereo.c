/* SPDX-License-Identifier: MIT */
/* Stereo calibration: the two initial estimates, the joint fit against known truth, bad input. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "rigcal/stereo.h"

#include "test_calib_synth.h"

/* ---- A synthetic rig ----------------------------------------------------------------------- */

typedef struct {
    synth_problem_t side[2]; /* left, right: cameras, per-view poses and projected points */
    double rt_right_left[6];
    rigcal_stereo_pair_t pairs[SYNTH_MAX_VIEWS];
    size_t n_pairs;
} rig_t;

static void rig_cameras(rig_t *g, double tx)
{
    synth_camera_brown5(&g->side[0].camera);
    rigcal_camera_init(&g->side[1].camera, RIGCAL_MODEL_BROWN5, 1280, 960, 910.0, 908.0, 633.7,
                       486.2);
    const double d[5] = {-0.28, 0.09, -0.0006, 0.0011, -0.015};
    memcpy(g->side[1].camera.dist, d, sizeof d);
    const double rt[6] = {0.012, -0.031, 0.004, tx, -tx / 150, tx / 80};
    memcpy(g->rt_right_left, rt, sizeof rt);
    for (int s = 0; s < 2; s++) {
        synth_target_grid(&g->side[s]);
        g->side[s].init = g->side[s].camera;
    }
}

/* `n` pairs: the target between the two cameras at 300-450 mm, tilted 0.2-1.0 rad, three
 * quarters of it or more in both images; then both sides projected with noise `sigma`. */
static void rig_views(rig_t *g, synth_rng_t *rng, size_t n, double sigma)
{
    synth_problem_t *l = &g->side[0], *r = &g->side[1];
    const rigcal_camera_t *c = &l->camera;
    for (size_t v = 0; v < n; v++) {
        do {
            double dist = synth_uniform(rng, 300, 450);
            double u0 = c->cx - c->fx * 0.5 * g->rt_right_left[3] / dist;
            synth_pose(l->rt[v], c, u0 + synth_uniform(rng, -150, 150),
                       c->cy + synth_uniform(rng, -150, 150), dist, synth_uniform(rng, 0.2, 1.0),
                       synth_uniform(rng, 0, 2 * M_PI), synth_uniform(rng, -M_PI, M_PI));
            rigcal_pose_compose(r->rt[v], g->rt_right_left, l->rt[v]);
        } while (4 * synth_in_view(l, l->rt[v]) < 3 * l->n_target ||
                 4 * synth_in_view(r, r->rt[v]) < 3 * r->n_target);
    }
    l->n_views = r->n_views = n;
    synth_project(l, rng, sigma);
    synth_project(r, rng, sigma);
    for (size_t v = 0; v < n; v++) {
        g->pairs[v].left = l->views[v];
        g->pairs[v].right = r->views[v];
    }
    g->n_pairs = n;
}

static rig_t *rig_new(uint64_t seed, size_t n, double sigma, double tx)
{
    rig_t *g = calloc(1, sizeof *g);
    synth_rng_t rng = {seed};
    rig_cameras(g, tx);
    rig_views(g, &rng, n, sigma);
    return g;
}

/* The angle of Ra Rb^T, degrees, from atan2 of its sine and cosine (acos alone loses half the
 * digits near 0). */
static double angle_deg(const double a[3], const double b[3])
{
    double ra[9], rb[9], d[9];
    rigcal_rotation_from_rvec(ra, NULL, a);
    rigcal_rotation_from_rvec(rb, NULL, b);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            d[3 * i + j] = 0;
            for (int k = 0; k < 3; k++)
                d[3 * i + j] += ra[3 * i + k] * rb[3 * j + k];
        }
    double s = 0.5 * sqrt(pow(d[7] - d[5], 2) + pow(d[2] - d[6], 2) + pow(d[3] - d[1], 2));
    double c = 0.5 * (d[0] + d[4] + d[8] - 1);
    return atan2(s, c) * 180 / M_PI;
}

static double dist3(const double a[3], const double b[3])
{
    return sqrt((a[0] - b[0]) * (a[0] - b[0]) + (a[1] - b[1]) * (a[1] - b[1]) +
                (a[2] - b[2]) * (a[2] - b[2]));
}

static rigcal_status_t run(rigcal_stereo_result_t *r, rigcal_stereo_pair_result_t *pr,
                           const rigcal_stereo_params_t *prm, const rig_t *g)
{
    return rigcal_stereo_calibrate(r, pr, prm, g->pairs, g->n_pairs);
}

static void expect_ok(rigcal_status_t st, const rigcal_stereo_result_t *r)
{
    if (st != RIGCAL_STATUS_OK)
        fail_msg("%s: %s", rigcal_status_name(st), r->message);
}

static void expect_fail(rigcal_status_t st, rigcal_status_t want, const rigcal_stereo_result_t *r,
                        const char *word)
{
    if (st != want || !strstr(r->message, word))
        fail_msg("expected %s with \"%s\", got %s: %s", rigcal_status_name(want), word,
                 rigcal_status_name(st), r->message);
}

/* ---- Stages alone ------------------------------------------------------------------------- */

static void test_stereo_relative_from_poses_robust(void **state)
{
    (void)state;
    rig_t *g = rig_new(11, 12, 0, -120);
    double rl[12 * 6], rr[12 * 6], out[6], spread = -1;
    for (size_t v = 0; v < 12; v++) {
        memcpy(&rl[6 * v], g->side[0].rt[v], sizeof(double[6]));
        memcpy(&rr[6 * v], g->side[1].rt[v], sizeof(double[6]));
    }
    assert_int_equal(rigcal_stereo_relative_from_poses(out, &spread, rl, rr, 12), 0);
    assert_true(angle_deg(out, g->rt_right_left) < 1e-9);
    assert_true(dist3(&out[3], &g->rt_right_left[3]) < 1e-9);
    assert_true(spread < 1e-9);
    /* Three of twelve views wrong by a large rotation (a mislabelled symmetric target) and
     * translation: the robust average and median do not move. */
    for (size_t v = 0; v < 3; v++) {
        rr[6 * v] += 0.5;
        rr[6 * v + 3] += 40;
    }
    assert_int_equal(rigcal_stereo_relative_from_poses(out, &spread, rl, rr, 12), 0);
    assert_true(angle_deg(out, g->rt_right_left) < 1e-9);
    assert_true(dist3(&out[3], &g->rt_right_left[3]) < 1e-9);
    /* Bad input. */
    assert_int_equal(rigcal_stereo_relative_from_poses(out, NULL, rl, rr, 0),
                     RIGCAL_STATUS_DEGENERATE);
    assert_int_equal(rigcal_stereo_relative_from_poses(NULL, NULL, rl, rr, 12),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_stereo_relative_from_poses(out, NULL, NULL, rr, 12),
                     RIGCAL_STATUS_INVAL);
    rl[7] = NAN;
    assert_int_equal(rigcal_stereo_relative_from_poses(out, NULL, rl, rr, 12), RIGCAL_STATUS_INVAL);
    free(g);
}

/* Random points in front of both cameras, exact normalised images. */
static size_t essential_points(double *xl, double *xr, const double rt[6], synth_rng_t *rng,
                               size_t n, int planar)
{
    for (size_t i = 0; i < n; i++) {
        double x[3] = {synth_uniform(rng, -300, 300), synth_uniform(rng, -200, 200),
                       planar ? 800 : synth_uniform(rng, 500, 1500)},
               y[3];
        rigcal_pose_transform(y, NULL, NULL, rt, x);
        xl[2 * i] = x[0] / x[2];
        xl[2 * i + 1] = x[1] / x[2];
        xr[2 * i] = y[0] / y[2];
        xr[2 * i + 1] = y[1] / y[2];
    }
    return n;
}

static void test_stereo_essential_8point_exact(void **state)
{
    (void)state;
    const double rt[6] = {0.02, -0.05, 0.01, -120, 2, 5};
    double xl[2 * 50], xr[2 * 50], e[9];
    synth_rng_t rng = {5};
    essential_points(xl, xr, rt, &rng, 50, 0);
    assert_int_equal(rigcal_stereo_essential_8point(e, xl, xr, 50), 0);
    /* E ~ [t]x R up to scale and sign; the epipolar constraint holds for every point. */
    double r[9], t[3] = {rt[3], rt[4], rt[5]},
                 tx[9] = {0, -t[2], t[1], t[2], 0, -t[0], -t[1], t[0], 0};
    rigcal_rotation_from_rvec(r, NULL, rt);
    double et[9], ne = 0, nt = 0, dot = 0;
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            et[3 * i + j] = 0;
            for (int k = 0; k < 3; k++)
                et[3 * i + j] += tx[3 * i + k] * r[3 * k + j];
        }
    for (int i = 0; i < 9; i++) {
        ne += e[i] * e[i];
        nt += et[i] * et[i];
        dot += e[i] * et[i];
    }
    /* Singular values (1, 1, 0): Frobenius norm sqrt 2; parallel to the truth. */
    assert_true(fabs(ne - 2) < 1e-9);
    assert_true(fabs(fabs(dot) - sqrt(ne * nt)) < 1e-9 * sqrt(ne * nt));
    for (size_t i = 0; i < 50; i++) {
        double a[3] = {xl[2 * i], xl[2 * i + 1], 1}, b[3] = {xr[2 * i], xr[2 * i + 1], 1}, c = 0;
        for (int p = 0; p < 3; p++)
            for (int q = 0; q < 3; q++)
                c += b[p] * e[3 * p + q] * a[q];
        assert_true(fabs(c) < 1e-10);
    }
    /* All points on one plane without noise: a family of solutions. */
    essential_points(xl, xr, rt, &rng, 50, 1);
    assert_int_equal(rigcal_stereo_essential_8point(e, xl, xr, 50), RIGCAL_STATUS_DEGENERATE);
    assert_int_equal(rigcal_stereo_essential_8point(e, xl, xr, 7), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_stereo_essential_8point(NULL, xl, xr, 50), RIGCAL_STATUS_INVAL);
}

static void test_stereo_relative_from_essential_exact(void **state)
{
    (void)state;
    rig_t *g = rig_new(23, 10, 0, -120);
    double rt[6];
    assert_int_equal(rigcal_stereo_relative_from_essential(rt, &g->side[0].camera,
                                                           &g->side[1].camera, g->pairs, 10),
                     0);
    /* Noise-free: the direction exactly, the scale from the target's known distances. */
    assert_true(angle_deg(rt, g->rt_right_left) < 1e-7);
    assert_true(dist3(&rt[3], &g->rt_right_left[3]) < 1e-6);
    /* One pair: every point on one plane, E undetermined. */
    assert_int_equal(rigcal_stereo_relative_from_essential(rt, &g->side[0].camera,
                                                           &g->side[1].camera, g->pairs, 1),
                     RIGCAL_STATUS_DEGENERATE);
    assert_int_equal(
        rigcal_stereo_relative_from_essential(rt, NULL, &g->side[1].camera, g->pairs, 10),
        RIGCAL_STATUS_INVAL);
    free(g);
}

/* ---- The whole calibration ---------------------------------------------------------------- */

static void assert_intrinsics_close(const rigcal_camera_t *est, const rigcal_camera_t *truth,
                                    const double *sigma, double k, double abs_tol)
{
    double a[RIGCAL_CAMERA_MAX_PARAMS], b[RIGCAL_CAMERA_MAX_PARAMS];
    size_t n = 0;
    assert_int_equal(rigcal_camera_get_params(a, RIGCAL_CAMERA_MAX_PARAMS, &n, est), 0);
    assert_int_equal(rigcal_camera_get_params(b, RIGCAL_CAMERA_MAX_PARAMS, &n, truth), 0);
    for (size_t i = 0; i < n; i++) {
        double tol = sigma ? k * sigma[i] : abs_tol * (1 + fabs(b[i]));
        if (sigma && i == 4) /* skew fixed at 0 */
            tol = 0;
        if (!(fabs(a[i] - b[i]) <= tol))
            fail_msg("%s: %.9g vs truth %.9g (tolerance %.3g)", rigcal_calib_param_name((int)i),
                     a[i], b[i], tol);
    }
}

static void test_stereo_noise_free_exact(void **state)
{
    (void)state;
    rig_t *g = rig_new(101, 12, 0, -120);
    rigcal_stereo_result_t r;
    rigcal_stereo_pair_result_t pr[12];
    expect_ok(run(&r, pr, NULL, g), &r);
    assert_true(angle_deg(r.rt_right_left, g->rt_right_left) < 1e-7);
    assert_true(dist3(&r.rt_right_left[3], &g->rt_right_left[3]) < 1e-6);
    assert_intrinsics_close(&r.left, &g->side[0].camera, NULL, 0, 1e-7);
    assert_intrinsics_close(&r.right, &g->side[1].camera, NULL, 0, 1e-7);
    assert_true(r.rms_px < 1e-6 && r.rms_left_px < 1e-6 && r.rms_right_px < 1e-6);
    assert_true(r.epipolar_rms_px < 1e-6);
    /* Each initial estimate alone is exact on exact data. */
    assert_true(r.from_poses_ok && r.from_essential_ok);
    assert_true(angle_deg(r.rt_from_poses, g->rt_right_left) < 1e-6);
    assert_true(dist3(&r.rt_from_poses[3], &g->rt_right_left[3]) < 1e-5);
    assert_true(angle_deg(r.rt_from_essential, g->rt_right_left) < 1e-6);
    assert_true(dist3(&r.rt_from_essential[3], &g->rt_right_left[3]) < 1e-5);
    assert_true(r.initial_disagreement_deg < 1e-6 && r.initial_disagreement_mm < 1e-5);
    assert_int_equal(r.n_pairs, 12);
    assert_int_equal(r.n_pairs_used, 12);
    assert_int_equal(r.swapped_suspect, 0);
    assert_string_equal(r.message, "");
    for (size_t k = 0; k < 12; k++) {
        assert_true(pr[k].used);
        assert_string_equal(pr[k].reason, "");
        assert_int_equal(pr[k].n_left, g->pairs[k].left.n_points);
        assert_int_equal(pr[k].n_right, g->pairs[k].right.n_points);
        assert_true(pr[k].n_common >= 4 && pr[k].n_common <= pr[k].n_left &&
                    pr[k].n_common <= pr[k].n_right);
        assert_true(pr[k].rms_left_px < 1e-6 && pr[k].epipolar_rms_px < 1e-6);
        for (int i = 0; i < 6; i++)
            assert_true(fabs(pr[k].rt_left_target[i] - g->side[0].rt[k][i]) <
                        1e-6 * (1 + fabs(g->side[0].rt[k][i])));
    }
    free(g);
}

/* With noise: every estimated parameter within 5 of its reported sigmas of the truth (fails once
 * in 1.7 million per parameter for a correct covariance), and the sigmas of R and t consistent
 * with the per-component ones. */
static void test_stereo_noisy_within_sigmas(void **state)
{
    (void)state;
    rig_t *g = rig_new(2027, 15, 0.1, -120);
    rigcal_stereo_result_t r;
    expect_ok(run(&r, NULL, NULL, g), &r);
    double rv_err = angle_deg(r.rt_right_left, g->rt_right_left);
    for (int k = 0; k < 3; k++) {
        double e = fabs(r.rt_right_left[3 + k] - g->rt_right_left[3 + k]);
        if (!(r.sigma_rt_right_left[3 + k] > 0) || !(e < 5 * r.sigma_rt_right_left[3 + k]))
            fail_msg("t[%d]: error %.3g mm, sigma %.3g", k, e, r.sigma_rt_right_left[3 + k]);
        if (!(r.sigma_rt_right_left[k] > 0) ||
            !(fabs(r.rt_right_left[k] - g->rt_right_left[k]) < 5 * r.sigma_rt_right_left[k]))
            fail_msg("r[%d]: error %.3g rad, sigma %.3g", k,
                     fabs(r.rt_right_left[k] - g->rt_right_left[k]), r.sigma_rt_right_left[k]);
    }
    /* The worst-axis sigmas bound each component's. */
    for (int k = 0; k < 3; k++) {
        assert_true(r.sigma_rt_right_left[k] * 180 / M_PI <= r.sigma_rotation_deg * (1 + 1e-9));
        assert_true(r.sigma_rt_right_left[3 + k] <= r.sigma_translation_mm * (1 + 1e-9));
    }
    assert_true(rv_err < 5 * sqrt(3) * r.sigma_rotation_deg);
    assert_intrinsics_close(&r.left, &g->side[0].camera, r.sigma_left, 5, 0);
    assert_intrinsics_close(&r.right, &g->side[1].camera, r.sigma_right, 5, 0);
    /* The residuals are the noise put in: 2-D RMS of sigma 0.1 per coordinate is 0.141. */
    assert_true(fabs(r.rms_px - 0.1 * sqrt(2)) < 0.015);
    assert_int_equal(r.n_pairs_used, 15);
    free(g);
}

/* The global stage over the relative pose leads to the same optimum as the local fit alone. */
static void test_stereo_global_stage_same_optimum(void **state)
{
    (void)state;
    rig_t *g = rig_new(4242, 10, 0.1, -120);
    rigcal_stereo_params_t prm;
    rigcal_stereo_params_init(&prm);
    rigcal_stereo_result_t a, b;
    expect_ok(run(&a, NULL, &prm, g), &a);
    prm.global = RIGCAL_CALIB_GLOBAL_CRS2;
    expect_ok(run(&b, NULL, &prm, g), &b);
    assert_true(angle_deg(a.rt_right_left, b.rt_right_left) < 1e-3 * a.sigma_rotation_deg);
    assert_true(dist3(&a.rt_right_left[3], &b.rt_right_left[3]) < 1e-3 * a.sigma_translation_mm);
    assert_true(fabs(a.rms_px - b.rms_px) < 1e-9);
    free(g);
}

/* Gross errors in a few detections (5-8 px) are flagged and dropped; the rest is as good as the
 * clean fit's sigmas say. */
static void test_stereo_outliers_dropped(void **state)
{
    (void)state;
    rig_t *g = rig_new(777, 12, 0.1, -120);
    synth_rng_t rng = {9};
    for (size_t k = 0; k < 6; k++) {
        rigcal_calib_point_t *q = &g->side[k % 2].points[2 * k][3 + k];
        q->uv[0] += synth_uniform(&rng, 5, 8);
        q->uv[1] -= synth_uniform(&rng, 5, 8);
    }
    rigcal_stereo_result_t r;
    expect_ok(run(&r, NULL, NULL, g), &r);
    assert_true(r.n_outliers >= 6);
    for (int k = 0; k < 3; k++)
        assert_true(fabs(r.rt_right_left[3 + k] - g->rt_right_left[3 + k]) <
                    5 * r.sigma_rt_right_left[3 + k]);
    assert_true(angle_deg(r.rt_right_left, g->rt_right_left) < 5 * sqrt(3) * r.sigma_rotation_deg);
    /* Inliers only in the RMS: the noise put in, not the gross errors. */
    assert_true(r.rms_px < 0.16);
    free(g);
}

static void test_stereo_known_intrinsics_one_pair(void **state)
{
    (void)state;
    rig_t *g = rig_new(7, 1, 0, -120);
    rigcal_stereo_params_t prm;
    rigcal_stereo_params_init(&prm);
    prm.left_camera = &g->side[0].camera;
    prm.right_camera = &g->side[1].camera;
    prm.fix_intrinsics = 1;
    rigcal_stereo_result_t r;
    expect_ok(run(&r, NULL, &prm, g), &r);
    assert_true(angle_deg(r.rt_right_left, g->rt_right_left) < 1e-7);
    assert_true(dist3(&r.rt_right_left[3], &g->rt_right_left[3]) < 1e-6);
    assert_memory_equal(&r.left, &g->side[0].camera, sizeof r.left);
    assert_memory_equal(&r.right, &g->side[1].camera, sizeof r.right);
    assert_true(r.sigma_left[0] == 0 && r.sigma_right[5] == 0);
    /* One pair is planar: no estimate from the essential matrix, and it says so. */
    assert_int_equal(r.from_essential_ok, 0);
    assert_true(isnan(r.rt_from_essential[0]));
    /* Without the intrinsics one pair is not enough. */
    expect_fail(run(&r, NULL, NULL, g), RIGCAL_STATUS_DEGENERATE, &r, "at least 3");
    free(g);
}

/* One pair whose right view is of another target pose (a mislabel): dropped and reported, the
 * rest calibrates as before. */
static void test_stereo_inconsistent_pair_rejected(void **state)
{
    (void)state;
    rig_t *g = rig_new(55, 10, 0, -120);
    /* Pair 4's right side from pair 5's pose with pair 4's ids: its relative pose is wrong. */
    g->pairs[4].right = g->side[1].views[5];
    rigcal_stereo_result_t r;
    rigcal_stereo_pair_result_t pr[10];
    expect_ok(run(&r, pr, NULL, g), &r);
    assert_int_equal(r.n_pairs_used, 9);
    assert_int_equal(pr[4].used, 0);
    assert_true(strstr(pr[4].reason, "deg") != NULL);
    for (size_t k = 0; k < 10; k++)
        if (k != 4)
            assert_true(pr[k].used);
    assert_true(angle_deg(r.rt_right_left, g->rt_right_left) < 1e-7);
    assert_true(dist3(&r.rt_right_left[3], &g->rt_right_left[3]) < 1e-6);
    free(g);
}

static void test_stereo_swapped_reported(void **state)
{
    (void)state;
    rig_t *g = rig_new(99, 10, 0, -120);
    for (size_t k = 0; k < g->n_pairs; k++) {
        rigcal_calib_view_t t = g->pairs[k].left;
        g->pairs[k].left = g->pairs[k].right;
        g->pairs[k].right = t;
    }
    rigcal_stereo_result_t r;
    expect_ok(run(&r, NULL, NULL, g), &r);
    assert_true(r.swapped_suspect);
    assert_true(strstr(r.message, "swapped") != NULL);
    /* The pose found is the inverse of the rig's. */
    double inv[6];
    rigcal_pose_invert(inv, g->rt_right_left);
    assert_true(angle_deg(r.rt_right_left, inv) < 1e-7);
    assert_true(dist3(&r.rt_right_left[3], &inv[3]) < 1e-6);
    assert_true(r.rt_right_left[3] > 0);
    free(g);
}

static void test_stereo_bad_input(void **state)
{
    (void)state;
    rig_t *g = rig_new(314, 6, 0, -120);
    rigcal_stereo_result_t r;
    rigcal_stereo_pair_t saved = g->pairs[2];
    rigcal_calib_point_t pts[SYNTH_MAX_POINTS];

    /* The two sides' ids disagree: the same id names another circle on the right... */
    memcpy(pts, g->pairs[2].right.points, g->pairs[2].right.n_points * sizeof *pts);
    for (size_t i = 0; i < g->pairs[2].right.n_points; i++)
        pts[i].id = (int32_t)((pts[i].id + 1) % 44);
    g->pairs[2].right.points = pts;
    expect_fail(run(&r, NULL, NULL, g), RIGCAL_STATUS_INVAL, &r, "disagree");
    /* ... or the ids share nothing. */
    for (size_t i = 0; i < g->pairs[2].right.n_points; i++)
        pts[i].id += 1000;
    expect_fail(run(&r, NULL, NULL, g), RIGCAL_STATUS_DEGENERATE, &r, "share");
    /* A side lists an id twice. */
    memcpy(pts, saved.right.points, saved.right.n_points * sizeof *pts);
    pts[1].id = pts[0].id;
    expect_fail(run(&r, NULL, NULL, g), RIGCAL_STATUS_INVAL, &r, "twice");
    g->pairs[2] = saved;

    /* A view found in one camera only. */
    g->pairs[3].right.n_points = 0;
    expect_fail(run(&r, NULL, NULL, g), RIGCAL_STATUS_DEGENERATE, &r, "left camera only");
    g->pairs[3].right = g->side[1].views[3];

    /* Cameras of different resolutions. */
    for (size_t k = 0; k < g->n_pairs; k++)
        g->pairs[k].right.width = 1024;
    expect_fail(run(&r, NULL, NULL, g), RIGCAL_STATUS_INVAL, &r, "resolution");
    /* One camera's images of different sizes. */
    g->pairs[0].right.width = 1280;
    expect_fail(run(&r, NULL, NULL, g), RIGCAL_STATUS_INVAL, &r, "one size");
    for (size_t k = 0; k < g->n_pairs; k++)
        g->pairs[k].right.width = 1280;

    /* NaN detection. */
    memcpy(pts, saved.left.points, saved.left.n_points * sizeof *pts);
    pts[3].uv[1] = NAN;
    g->pairs[2].left.points = pts;
    expect_fail(run(&r, NULL, NULL, g), RIGCAL_STATUS_INVAL, &r, "non-finite");
    g->pairs[2] = saved;

    /* Arguments. */
    assert_int_equal(rigcal_stereo_calibrate(NULL, NULL, NULL, g->pairs, g->n_pairs),
                     RIGCAL_STATUS_INVAL);
    expect_fail(rigcal_stereo_calibrate(&r, NULL, NULL, NULL, 3), RIGCAL_STATUS_INVAL, &r,
                "no pairs");
    rigcal_stereo_params_t prm;
    rigcal_stereo_params_init(&prm);
    prm.pair_rejection_deg = 0;
    expect_fail(run(&r, NULL, &prm, g), RIGCAL_STATUS_INVAL, &r, "parameters");
    expect_fail(rigcal_stereo_calibrate(&r, NULL, NULL, g->pairs, 2), RIGCAL_STATUS_DEGENERATE, &r,
                "pairs");
    /* The sanity of the good input the cases above broke. */
    expect_ok(run(&r, NULL, NULL, g), &r);
    free(g);
}

static void test_stereo_near_zero_baseline(void **state)
{
    (void)state;
    rig_t *g = rig_new(8, 8, 0.05, -0.3);
    rigcal_stereo_result_t r;
    expect_fail(run(&r, NULL, NULL, g), RIGCAL_STATUS_DEGENERATE, &r, "baseline");
    /* Below a caller's own minimum too. */
    rig_t *h = rig_new(8, 8, 0.05, -20);
    rigcal_stereo_params_t prm;
    rigcal_stereo_params_init(&prm);
    prm.min_baseline_mm = 50;
    expect_fail(run(&r, NULL, &prm, h), RIGCAL_STATUS_DEGENERATE, &r, "baseline");
    free(g);
    free(h);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_stereo_relative_from_poses_robust),
        cmocka_unit_test(test_stereo_essential_8point_exact),
        cmocka_unit_test(test_stereo_relative_from_essential_exact),
        cmocka_unit_test(test_stereo_noise_free_exact),
        cmocka_unit_test(test_stereo_noisy_within_sigmas),
        cmocka_unit_test(test_stereo_global_stage_same_optimum),
        cmocka_unit_test(test_stereo_outliers_dropped),
        cmocka_unit_test(test_stereo_known_intrinsics_one_pair),
        cmocka_unit_test(test_stereo_inconsistent_pair_rejected),
        cmocka_unit_test(test_stereo_swapped_reported),
        cmocka_unit_test(test_stereo_bad_input),
        cmocka_unit_test(test_stereo_near_zero_baseline),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
