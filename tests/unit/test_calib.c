/* SPDX-License-Identifier: MIT */
/* Calibration core: homography, Zhang, single-view pose, full fits against known truth, bad input.
 */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "rigcal/calib.h"
#include "rigcal/camera.h"

#include "test_calib_synth.h"

/* ---- helpers ----------------------------------------------------------------------------- */

static void params_for(rigcal_calib_params_t *p, rigcal_model_t model)
{
    rigcal_calib_params_init(p);
    p->model = model;
}

/* Every free parameter within 5 reported sigmas of the truth (a property of a correct
 * covariance, not a tuned bound: 5 sigma fails once in 1.7 million per parameter). */
static void assert_within_sigmas(const rigcal_calib_result_t *r, const rigcal_camera_t *truth,
                                 uint32_t fixed, double k)
{
    double est[RIGCAL_CAMERA_MAX_PARAMS], tru[RIGCAL_CAMERA_MAX_PARAMS];
    size_t n = 0;
    assert_int_equal(rigcal_camera_get_params(est, RIGCAL_CAMERA_MAX_PARAMS, &n, &r->camera), 0);
    assert_int_equal(rigcal_camera_get_params(tru, RIGCAL_CAMERA_MAX_PARAMS, &n, truth), 0);
    for (size_t i = 0; i < n; i++) {
        if (fixed & (1u << i))
            continue;
        double err = fabs(est[i] - tru[i]);
        if (!(r->sigma[i] > 0) || !(err < k * r->sigma[i]))
            fail_msg("%s: estimate %.9g truth %.9g error %.3g sigma %.3g",
                     rigcal_calib_param_name((int)i), est[i], tru[i], err, r->sigma[i]);
    }
}

/* ---- homography ---------------------------------------------------------------------------- */

static void test_calib_homography_exact_on_noise_free_data(void **state)
{
    (void)state;
    synth_problem_t *p = calloc(1, sizeof *p);
    synth_rng_t rng = {0x1234};
    rigcal_camera_init(&p->camera, RIGCAL_MODEL_PINHOLE, 1280, 960, 1100, 1100, 640, 480);
    synth_target_grid(p);
    synth_random_views(p, &rng, 10, 0.2, 1.2);
    synth_project(p, &rng, 0);
    for (size_t v = 0; v < p->n_views; v++) {
        size_t n = p->views[v].n_points;
        double xy[2 * SYNTH_MAX_POINTS], uv[2 * SYNTH_MAX_POINTS], h[9], rms = -1;
        for (size_t i = 0; i < n; i++) {
            memcpy(&xy[2 * i], p->points[v][i].target, sizeof(double[2]));
            memcpy(&uv[2 * i], p->points[v][i].uv, sizeof(double[2]));
        }
        assert_int_equal(rigcal_calib_homography(h, &rms, xy, uv, n), RIGCAL_STATUS_OK);
        assert_true(rms < 1e-9);
        /* Against the truth H = K [r1 r2 t] (scaled to h33 = 1). */
        double r[9], ht[9];
        rigcal_rotation_from_rvec(r, NULL, p->rt[v]);
        const rigcal_camera_t *c = &p->camera;
        for (int j = 0; j < 3; j++) { /* column j of [r1 r2 t], then K times it (zero skew) */
            double c0 = j < 2 ? r[j] : p->rt[v][3], c1 = j < 2 ? r[3 + j] : p->rt[v][4];
            double c2 = j < 2 ? r[6 + j] : p->rt[v][5];
            ht[j] = c->fx * c0 + c->cx * c2;
            ht[3 + j] = c->fy * c1 + c->cy * c2;
            ht[6 + j] = c2;
        }
        for (int i = 0; i < 9; i++)
            assert_true(fabs(h[i] - ht[i] / ht[8]) < 1e-9 * (1 + fabs(ht[i] / ht[8])));
    }
    free(p);
}

static void test_calib_homography_rejects_bad_input(void **state)
{
    (void)state;
    double xy[10] = {0, 0, 1, 1, 2, 2, 3, 3, 4, 4}, uv[10] = {0, 0, 1, 1, 2, 2, 3, 3, 4, 4};
    double h[9];
    assert_int_equal(rigcal_calib_homography(h, NULL, xy, uv, 5), RIGCAL_STATUS_DEGENERATE);
    assert_int_equal(rigcal_calib_homography(h, NULL, xy, uv, 3), RIGCAL_STATUS_INVAL);
    double sq[8] = {0, 0, 1, 0, 1, 1, 0, 1}, im[8] = {0, 0, 1, 0, 1, 1, 0, NAN};
    assert_int_equal(rigcal_calib_homography(h, NULL, sq, im, 4), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_calib_homography(NULL, NULL, sq, sq, 4), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_calib_homography(h, NULL, sq, sq, 4), RIGCAL_STATUS_OK);
}

/* ---- Zhang ------------------------------------------------------------------------------------
 */

static void zhang_homographies(double *hs, synth_problem_t *p)
{
    for (size_t v = 0; v < p->n_views; v++) {
        double xy[2 * SYNTH_MAX_POINTS], uv[2 * SYNTH_MAX_POINTS];
        size_t n = p->views[v].n_points;
        for (size_t i = 0; i < n; i++) {
            memcpy(&xy[2 * i], p->points[v][i].target, sizeof(double[2]));
            memcpy(&uv[2 * i], p->points[v][i].uv, sizeof(double[2]));
        }
        assert_int_equal(rigcal_calib_homography(&hs[9 * v], NULL, xy, uv, n), 0);
    }
}

static void test_calib_zhang_recovers_k_noise_free(void **state)
{
    (void)state;
    synth_problem_t *p = calloc(1, sizeof *p);
    synth_rng_t rng = {42};
    for (int skewed = 0; skewed < 2; skewed++) {
        rigcal_camera_init(&p->camera, RIGCAL_MODEL_PINHOLE, 1280, 960, 1100, 1090, 652, 471);
        p->camera.skew = skewed ? 2.5 : 0;
        synth_target_grid(p);
        synth_random_views(p, &rng, 6, 0.3, 1.0);
        synth_project(p, &rng, 0);
        double hs[9 * SYNTH_MAX_VIEWS];
        zhang_homographies(hs, p);
        rigcal_camera_t k;
        assert_int_equal(rigcal_calib_zhang(&k, hs, p->n_views, 1280, 960, !skewed), 0);
        assert_true(fabs(k.fx - p->camera.fx) < 1e-6);
        assert_true(fabs(k.fy - p->camera.fy) < 1e-6);
        assert_true(fabs(k.cx - p->camera.cx) < 1e-6);
        assert_true(fabs(k.cy - p->camera.cy) < 1e-6);
        assert_true(fabs(k.skew - p->camera.skew) < 1e-6);
    }
    free(p);
}

static void test_calib_zhang_parallel_views_degenerate(void **state)
{
    (void)state;
    synth_problem_t *p = calloc(1, sizeof *p);
    synth_rng_t rng = {7};
    rigcal_camera_init(&p->camera, RIGCAL_MODEL_PINHOLE, 1280, 960, 1100, 1100, 640, 480);
    synth_target_grid(p);
    p->n_views = 4;
    /* One orientation, several positions: parallel planes. */
    for (size_t v = 0; v < p->n_views; v++)
        synth_pose(p->rt[v], &p->camera, 500 + 80.0 * (double)v, 430 + 30.0 * (double)v,
                   400 + 60.0 * (double)v, 0.5, 0.3, 0.2);
    for (size_t v = 1; v < p->n_views; v++)
        memcpy(p->rt[v], p->rt[0], sizeof(double[3]));
    synth_project(p, &rng, 0);
    double hs[9 * SYNTH_MAX_VIEWS];
    zhang_homographies(hs, p);
    rigcal_camera_t k;
    assert_int_equal(rigcal_calib_zhang(&k, hs, p->n_views, 1280, 960, 1),
                     RIGCAL_STATUS_DEGENERATE);

    /* The full calibration says why, and writes nothing. */
    rigcal_calib_params_t prm;
    params_for(&prm, RIGCAL_MODEL_PINHOLE);
    rigcal_calib_result_t r;
    rigcal_calib_view_result_t vr[SYNTH_MAX_VIEWS];
    memset(vr, 0x5a, sizeof vr);
    assert_int_equal(rigcal_calibrate(&r, vr, NULL, 0, NULL, &prm, p->views, p->n_views),
                     RIGCAL_STATUS_DEGENERATE);
    assert_non_null(strstr(r.message, "focal length is unobservable"));
    assert_int_equal(((unsigned char *)vr)[0], 0x5a);
    assert_true(r.camera.fx == 0);
    free(p);
}

/* ---- single view, known focal length (the seed problem) -------------------------------------- */

static void seed_problem(synth_problem_t *p, double cx, double cy)
{
    rigcal_camera_init(&p->camera, RIGCAL_MODEL_PINHOLE, 1024, 768, 1577, 1577, cx, cy);
    const double abcde[5][2] = {{-50, 50}, {-20, 50}, {50, 50}, {50, -50}, {-50, -50}};
    p->n_target = 5;
    memcpy(p->target, abcde, sizeof abcde);
    p->n_views = 1;
    synth_pose(p->rt[0], &p->camera, 540, 360, 470, 0.45, 0.7, 0.1);
    synth_rng_t rng = {1};
    synth_project(p, &rng, 0);
    assert_int_equal(p->views[0].n_points, 5);
}

static void test_calib_seed_problem_single_view_known_focal(void **state)
{
    (void)state;
    synth_problem_t *p = calloc(1, sizeof *p);
    for (int free_pp = 0; free_pp < 2; free_pp++) {
        /* The truth's principal point is off the image centre: with it fixed at the truth the
         * pose is exact; freed, it starts at the image centre and must be found. */
        seed_problem(p, 515.2, 380.7);
        rigcal_camera_t init = p->camera;
        if (free_pp) {
            init.cx = 511.5;
            init.cy = 383.5;
        }
        rigcal_calib_params_t prm;
        params_for(&prm, RIGCAL_MODEL_PINHOLE);
        prm.initial = &init;
        prm.fixed = RIGCAL_CALIB_FIX_FOCAL | RIGCAL_CALIB_FIX_SKEW |
                    (free_pp ? 0 : RIGCAL_CALIB_FIX_PRINCIPAL);
        rigcal_calib_result_t r;
        rigcal_calib_view_result_t vr;
        rigcal_status_t st = rigcal_calibrate(&r, &vr, NULL, 0, NULL, &prm, p->views, 1);
        if (st != RIGCAL_STATUS_OK)
            fail_msg("free_pp %d: %s: %s", free_pp, rigcal_status_name(st), r.message);
        assert_true(r.camera.fx == 1577 && r.camera.fy == 1577);
        double worst = 0;
        for (size_t i = 0; i < 5; i++) {
            double x[3] = {p->target[i][0], p->target[i][1], 0}, uv[2];
            assert_int_equal(
                rigcal_camera_project_pose(uv, NULL, NULL, NULL, &r.camera, vr.rt_camera_target, x),
                0);
            worst = fmax(worst, hypot(uv[0] - p->clean[0][i].uv[0], uv[1] - p->clean[0][i].uv[1]));
        }
        assert_true(worst < 0.01);
        for (int k = 0; k < 3; k++)
            assert_true(fabs(vr.rt_camera_target[k] - p->rt[0][k]) < 1e-6);
        for (int k = 3; k < 6; k++)
            assert_true(fabs(vr.rt_camera_target[k] - p->rt[0][k]) < 1e-3);
        if (free_pp) {
            assert_true(fabs(r.camera.cx - 515.2) < 1e-3);
            assert_true(fabs(r.camera.cy - 380.7) < 1e-3);
        }
    }
    free(p);
}

static void test_calib_pose_from_known_camera(void **state)
{
    (void)state;
    synth_problem_t *p = calloc(1, sizeof *p);
    synth_rng_t rng = {99};
    synth_camera_brown5(&p->camera);
    synth_target_grid(p);
    synth_random_views(p, &rng, 5, 0.2, 1.1);
    synth_project(p, &rng, 0);
    for (size_t v = 0; v < p->n_views; v++) {
        double rt[6], rms;
        assert_int_equal(
            rigcal_calib_pose(rt, &rms, &p->camera, p->views[v].points, p->views[v].n_points), 0);
        assert_true(rms < 1e-8);
        for (int k = 0; k < 6; k++)
            assert_true(fabs(rt[k] - p->rt[v][k]) < 1e-7 * (1 + fabs(p->rt[v][k])));
    }
    free(p);
}

/* ---- full fits ---------------------------------------------------------------------------- */

static void fit_and_check(rigcal_model_t model, uint64_t seed)
{
    synth_problem_t *p = calloc(1, sizeof *p);
    synth_rng_t rng = {seed};
    if (model == RIGCAL_MODEL_BROWN5)
        synth_camera_brown5(&p->camera);
    else
        synth_camera_rational8(&p->camera);
    synth_target_grid(p);
    synth_random_views(p, &rng, 25, 0.2, 1.2);
    synth_project(p, &rng, 0.1);
    rigcal_calib_params_t prm;
    params_for(&prm, model);
    rigcal_calib_result_t r;
    double cov[13 * 13];
    rigcal_status_t st = rigcal_calibrate(&r, NULL, NULL, 0, cov, &prm, p->views, p->n_views);
    if (st != RIGCAL_STATUS_OK)
        fail_msg("%s: %s", rigcal_status_name(st), r.message);
    assert_within_sigmas(&r, &p->camera, prm.fixed, 5);
    /* The residual sigma the covariance assumes is the noise we put in. */
    assert_true(fabs(r.residual_sigma_px - 0.1) < 0.01);
    assert_int_equal(r.n_outliers, 0);
    /* The covariance's diagonal is the sigmas squared; fixed skew has zero rows. */
    int np = rigcal_model_param_count(model);
    for (int i = 0; i < np; i++)
        assert_true(fabs(cov[i * np + i] - r.sigma[i] * r.sigma[i]) <=
                    1e-12 * (1 + cov[i * np + i]));
    assert_true(cov[4 * np + 4] == 0 && cov[4 * np + 0] == 0);
    free(p);
}

static void test_calib_fit_recovers_brown5(void **state)
{
    (void)state;
    fit_and_check(RIGCAL_MODEL_BROWN5, 2024);
}

static void test_calib_fit_recovers_rational8(void **state)
{
    (void)state;
    fit_and_check(RIGCAL_MODEL_RATIONAL8, 77);
}

/* From no initial guess (no closed-form seed) the global stage must reach the basin of the
 * optimum the local stage finds from the truth. Every fifth problem has just two views, both near
 * fronto-parallel (tilt 10 to 20 degrees), where Zhang's seed is degenerate or useless. */
static void test_calib_global_converges_from_no_guess(void **state)
{
    (void)state;
    synth_problem_t *p = calloc(1, sizeof *p);
    synth_rng_t rng = {31337};
    int converged = 0, n = 50;
    for (int k = 0; k < n; k++) {
        rigcal_calib_params_t prm;
        synth_random_problem(p, &prm, &rng, k % 5 == 0);
        rigcal_calib_result_t r, ref;
        rigcal_status_t st = rigcal_calibrate(&r, NULL, NULL, 0, NULL, &prm, p->views, p->n_views);
        /* The reference: the local stage alone from the truth. */
        rigcal_calib_params_t pref = prm;
        pref.global = RIGCAL_CALIB_GLOBAL_NONE;
        pref.initial = &p->init;
        rigcal_status_t sref =
            rigcal_calibrate(&ref, NULL, NULL, 0, NULL, &pref, p->views, p->n_views);
        if (sref != RIGCAL_STATUS_OK)
            fail_msg("problem %d: reference fit failed: %s", k, ref.message);
        if (st == RIGCAL_STATUS_OK && synth_same_optimum(&r, &ref))
            converged++;
        else
            print_message("problem %d (%zu views): %s %s rms %.6f vs %.6f fx %.3f vs %.3f\n", k,
                          p->n_views, rigcal_status_name(st), r.message, r.rms_px, ref.rms_px,
                          r.camera.fx, ref.camera.fx);
    }
    assert_int_equal(converged, n);
    free(p);
}

static void test_calib_fixed_parameters_stay_fixed(void **state)
{
    (void)state;
    synth_problem_t *p = calloc(1, sizeof *p);
    synth_rng_t rng = {5};
    synth_camera_brown5(&p->camera);
    synth_target_grid(p);
    synth_random_views(p, &rng, 12, 0.2, 1.1);
    synth_project(p, &rng, 0.1);
    rigcal_camera_t init = p->camera;
    init.cx = 650; /* not the truth: a fixed value is kept, not fitted */
    init.dist[4] = 0.005;
    init.dist[2] = init.dist[3] = 0;
    rigcal_calib_params_t prm;
    params_for(&prm, RIGCAL_MODEL_BROWN5);
    prm.initial = &init;
    prm.fixed = RIGCAL_CALIB_FIX_SKEW | RIGCAL_CALIB_FIX_CX | RIGCAL_CALIB_FIX_K3 |
                RIGCAL_CALIB_FIX_P1 | RIGCAL_CALIB_FIX_P2;
    prm.equal_aspect = 1;
    rigcal_calib_result_t r;
    double cov[100];
    rigcal_status_t st = rigcal_calibrate(&r, NULL, NULL, 0, cov, &prm, p->views, p->n_views);
    if (st != RIGCAL_STATUS_OK)
        fail_msg("%s", r.message);
    assert_true(r.camera.cx == 650);
    assert_true(r.camera.dist[4] == 0.005);
    assert_true(r.camera.dist[2] == 0 && r.camera.dist[3] == 0 && r.camera.skew == 0);
    assert_true(r.camera.fx == r.camera.fy);
    assert_true(r.sigma[2] == 0 && r.sigma[4] == 0 && r.sigma[9] == 0);
    assert_true(r.sigma[0] > 0 && r.sigma[0] == r.sigma[1]);
    assert_true(cov[2 * 10 + 2] == 0 && cov[9 * 10 + 9] == 0);
    /* The fixed-name parser feeds the CLI's --fix. */
    uint32_t mask = 0;
    assert_int_equal(rigcal_calib_fix_from_names(&mask, "k3,skew,principal"), 0);
    assert_int_equal(mask,
                     RIGCAL_CALIB_FIX_K3 | RIGCAL_CALIB_FIX_SKEW | RIGCAL_CALIB_FIX_PRINCIPAL);
    assert_int_equal(rigcal_calib_fix_from_names(&mask, "k3,bogus"), RIGCAL_STATUS_NOTFOUND);
    free(p);
}

/* One view with a wrong identification: two circles' ids swapped. The robust loss must flag
 * both, and the fit must still be right. */
static void test_calib_wrong_identification_flagged(void **state)
{
    (void)state;
    synth_problem_t *p = calloc(1, sizeof *p);
    synth_rng_t rng = {8};
    synth_camera_brown5(&p->camera);
    synth_target_grid(p);
    synth_random_views(p, &rng, 15, 0.2, 1.1);
    synth_project(p, &rng, 0.1);
    const size_t bad_view = 6;
    rigcal_calib_point_t *a = &p->points[bad_view][3], *b = &p->points[bad_view][20];
    double tu = a->uv[0], tv = a->uv[1];
    a->uv[0] = b->uv[0];
    a->uv[1] = b->uv[1];
    b->uv[0] = tu;
    b->uv[1] = tv;
    rigcal_calib_params_t prm;
    params_for(&prm, RIGCAL_MODEL_BROWN5);
    rigcal_calib_result_t r;
    rigcal_calib_outlier_t out[8];
    rigcal_calib_view_result_t vr[SYNTH_MAX_VIEWS];
    rigcal_status_t st = rigcal_calibrate(&r, vr, out, 8, NULL, &prm, p->views, p->n_views);
    if (st != RIGCAL_STATUS_OK)
        fail_msg("%s", r.message);
    assert_int_equal(r.n_outliers, 2);
    int seen = 0;
    for (int i = 0; i < 2; i++) {
        assert_int_equal(out[i].view, (int)bad_view);
        seen |= out[i].id == a->id ? 1 : out[i].id == b->id ? 2 : 0;
        assert_true(out[i].residual_px > 5);
    }
    assert_int_equal(seen, 3);
    assert_int_equal(vr[bad_view].n_outliers, 2);
    assert_within_sigmas(&r, &p->camera, prm.fixed, 5);
    free(p);
}

/* The sigmas under heavy noise: uniform noise of sigma 2 px against the Huber loss of scale
 * 1 px, where most residuals sit in the loss's linear zone and the M-estimator is less
 * efficient than least squares (asymptotically its sigmas are 1.37 times the least-squares
 * ones here). The spread over 200 noise draws of every free intrinsic must agree with the mean
 * reported sigma within 20 % (issue 4's figure; the spread of 200 draws is itself known to about
 * 5 %). The least-squares covariance scaled by ssr / dof was 21-33 % low on such data. */
static void test_calib_covariance_huber_heavy_noise(void **state)
{
    (void)state;
    synth_problem_t *p = calloc(1, sizeof *p);
    synth_rng_t rng = {606};
    synth_camera_brown5(&p->camera);
    synth_target_grid(p);
    synth_random_views(p, &rng, 15, 0.2, 1.2);
    rigcal_calib_params_t prm;
    params_for(&prm, RIGCAL_MODEL_BROWN5);
    assert_true(prm.loss == RIGCAL_CALIB_LOSS_HUBER && prm.loss_scale_px == 1.0);
    enum { TRIALS = 200 };
    double sum[13] = {0}, sum2[13] = {0}, sig[13] = {0};
    for (int t = 0; t < TRIALS; t++) {
        synth_project(p, &rng, 0);
        for (size_t v = 0; v < p->n_views; v++)
            for (size_t i = 0; i < p->views[v].n_points; i++)
                for (int k = 0; k < 2; k++)
                    p->points[v][i].uv[k] += 2.0 * synth_uniform(&rng, -sqrt(3.0), sqrt(3.0));
        rigcal_calib_result_t r;
        rigcal_status_t st = rigcal_calibrate(&r, NULL, NULL, 0, NULL, &prm, p->views, p->n_views);
        if (st != RIGCAL_STATUS_OK)
            fail_msg("trial %d: %s: %s", t, rigcal_status_name(st), r.message);
        double v[13];
        size_t n;
        rigcal_camera_get_params(v, 13, &n, &r.camera);
        for (size_t k = 0; k < n; k++) {
            sum[k] += v[k];
            sum2[k] += v[k] * v[k];
            sig[k] += r.sigma[k];
        }
    }
    for (int k = 0; k < 10; k++) {
        if (prm.fixed & (1u << k))
            continue;
        const double m = sum[k] / TRIALS;
        const double sd = sqrt(fmax(0, sum2[k] / TRIALS - m * m) * TRIALS / (TRIALS - 1));
        const double ratio = sd / (sig[k] / TRIALS);
        if (!(fabs(ratio - 1) < 0.2))
            fail_msg("%s: spread %.4g, mean sigma %.4g, ratio %.3f", rigcal_calib_param_name(k),
                     sd, sig[k] / TRIALS, ratio);
    }
    free(p);
}

/* ---- bad input ------------------------------------------------------------------------------ */

static void test_calib_bad_input(void **state)
{
    (void)state;
    synth_problem_t *p = calloc(1, sizeof *p);
    synth_rng_t rng = {11};
    synth_camera_brown5(&p->camera);
    synth_target_grid(p);
    synth_random_views(p, &rng, 6, 0.3, 1.0);
    synth_project(p, &rng, 0.1);
    rigcal_calib_params_t prm;
    params_for(&prm, RIGCAL_MODEL_BROWN5);
    rigcal_calib_result_t r;
    rigcal_calib_view_result_t vr[SYNTH_MAX_VIEWS];
    memset(vr, 0x5a, sizeof vr);

    /* Too few views for the model: 4 free pinhole parameters, 1 view. */
    assert_int_equal(rigcal_calibrate(&r, vr, NULL, 0, NULL, &prm, p->views, 1),
                     RIGCAL_STATUS_DEGENERATE);
    assert_non_null(strstr(r.message, "too few views"));
    /* Too few points in a view. */
    p->views[2].n_points = 3;
    assert_int_equal(rigcal_calibrate(&r, vr, NULL, 0, NULL, &prm, p->views, p->n_views),
                     RIGCAL_STATUS_DEGENERATE);
    assert_non_null(strstr(r.message, "view 2 has 3 points"));
    synth_project(p, &rng, 0.1);
    /* A NaN detection. */
    p->points[4][7].uv[1] = NAN;
    assert_int_equal(rigcal_calibrate(&r, vr, NULL, 0, NULL, &prm, p->views, p->n_views),
                     RIGCAL_STATUS_INVAL);
    assert_non_null(strstr(r.message, "view 4, point 7"));
    synth_project(p, &rng, 0.1);
    /* Images of different sizes. */
    p->views[3].width = 640;
    assert_int_equal(rigcal_calibrate(&r, vr, NULL, 0, NULL, &prm, p->views, p->n_views),
                     RIGCAL_STATUS_INVAL);
    assert_non_null(strstr(r.message, "one size"));
    p->views[3].width = 1280;
    /* A fixed focal length without a value. */
    prm.fixed |= RIGCAL_CALIB_FIX_FOCAL;
    assert_int_equal(rigcal_calibrate(&r, vr, NULL, 0, NULL, &prm, p->views, p->n_views),
                     RIGCAL_STATUS_INVAL);
    prm.fixed = RIGCAL_CALIB_FIX_SKEW;
    /* NULLs. */
    assert_int_equal(rigcal_calibrate(NULL, vr, NULL, 0, NULL, &prm, p->views, p->n_views),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_calibrate(&r, vr, NULL, 0, NULL, &prm, NULL, 3), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_calibrate(&r, vr, NULL, 4, NULL, &prm, p->views, p->n_views),
                     RIGCAL_STATUS_INVAL);
    /* Nothing was written on any failure. */
    assert_int_equal(((unsigned char *)vr)[0], 0x5a);
    /* And the same data is fine. */
    assert_int_equal(rigcal_calibrate(&r, vr, NULL, 0, NULL, &prm, p->views, p->n_views), 0);
    free(p);
}

/* Too few points for the model: the rational model's 12 free intrinsics and 6 views of 4
 * points (48 residuals for 48 unknowns), though the view count would do. */
static void test_calib_too_few_points_for_model(void **state)
{
    (void)state;
    synth_problem_t *p = calloc(1, sizeof *p);
    synth_rng_t rng = {12};
    synth_camera_rational8(&p->camera);
    synth_target_grid(p);
    synth_random_views(p, &rng, 6, 0.3, 1.0);
    synth_project(p, &rng, 0.1);
    for (size_t v = 0; v < p->n_views; v++)
        p->views[v].n_points = 4;
    rigcal_calib_params_t prm;
    params_for(&prm, RIGCAL_MODEL_RATIONAL8);
    rigcal_calib_result_t r;
    assert_int_equal(rigcal_calibrate(&r, NULL, NULL, 0, NULL, &prm, p->views, p->n_views),
                     RIGCAL_STATUS_DEGENERATE);
    assert_non_null(strstr(r.message, "too few points"));
    assert_true(r.camera.fx == 0);
    free(p);
}

/* All views parallel, with noise on the detections: the vanishing lines then differ a little,
 * yet the focal length stays unobservable and must be reported, never fitted. */
static void test_calib_parallel_noisy_views_focal_reported(void **state)
{
    (void)state;
    synth_problem_t *p = calloc(1, sizeof *p);
    synth_rng_t rng = {17};
    synth_camera_brown5(&p->camera);
    synth_target_grid(p);
    p->n_views = 6;
    for (size_t v = 0; v < p->n_views; v++)
        synth_pose(p->rt[v], &p->camera, 420 + 90.0 * (double)v, 380 + 40.0 * (double)v,
                   p->camera.fx * 0.35 + 40.0 * (double)v, 0.5, 0.3, 0.2);
    for (size_t v = 1; v < p->n_views; v++)
        memcpy(p->rt[v], p->rt[0], sizeof(double[3]));
    synth_project(p, &rng, 0.3);
    rigcal_calib_params_t prm;
    params_for(&prm, RIGCAL_MODEL_BROWN5);
    rigcal_calib_result_t r;
    rigcal_calib_view_result_t vr[SYNTH_MAX_VIEWS];
    memset(vr, 0x5a, sizeof vr);
    rigcal_status_t st = rigcal_calibrate(&r, vr, NULL, 0, NULL, &prm, p->views, p->n_views);
    if (st != RIGCAL_STATUS_DEGENERATE)
        fail_msg("%s, fx %.2f (truth %.2f) sigma %.3g: %s", rigcal_status_name(st), r.camera.fx,
                 p->camera.fx, r.sigma[0], r.message);
    assert_true(strstr(r.message, "focal length is unobservable") ||
                ((r.undetermined_param == 0 || r.undetermined_param == 1) &&
                 strstr(r.message, "cannot be determined")));
    assert_int_equal(((unsigned char *)vr)[0], 0x5a);
    free(p);
}

/* A view whose identification is wrong throughout (its detections given in reverse order, so
 * every id names another circle): the status and message name the view; nothing is written. */
static void test_calib_wrongly_identified_view_named(void **state)
{
    (void)state;
    synth_problem_t *p = calloc(1, sizeof *p);
    synth_rng_t rng = {21};
    synth_camera_brown5(&p->camera);
    synth_target_grid(p);
    synth_random_views(p, &rng, 10, 0.3, 1.0);
    synth_project(p, &rng, 0.1);
    const size_t bad = 4, n = p->views[bad].n_points;
    for (size_t i = 0; i < n / 2; i++) {
        rigcal_calib_point_t *a = &p->points[bad][i], *b = &p->points[bad][n - 1 - i];
        const double u = a->uv[0], v = a->uv[1];
        a->uv[0] = b->uv[0];
        a->uv[1] = b->uv[1];
        b->uv[0] = u;
        b->uv[1] = v;
    }
    rigcal_calib_params_t prm;
    params_for(&prm, RIGCAL_MODEL_BROWN5);
    rigcal_calib_result_t r;
    rigcal_calib_view_result_t vr[SYNTH_MAX_VIEWS];
    memset(vr, 0x5a, sizeof vr);
    rigcal_status_t st = rigcal_calibrate(&r, vr, NULL, 0, NULL, &prm, p->views, p->n_views);
    if (st == RIGCAL_STATUS_OK)
        fail_msg("accepted: rms %.3f px, %zu outliers", r.rms_px, r.n_outliers);
    assert_non_null(strstr(r.message, "view 4"));
    assert_int_equal(((unsigned char *)vr)[0], 0x5a);
    free(p);
}

/* A parameter the data cannot determine: one fronto-parallel view with the principal point free
 * (a shift of the principal point equals a sideways shift of the target). */
static void test_calib_undetermined_parameter_named(void **state)
{
    (void)state;
    synth_problem_t *p = calloc(1, sizeof *p);
    synth_rng_t rng = {3};
    rigcal_camera_init(&p->camera, RIGCAL_MODEL_PINHOLE, 1280, 960, 1000, 1000, 640, 480);
    synth_target_grid(p);
    p->n_views = 1;
    synth_pose(p->rt[0], &p->camera, 640, 480, 500, 0.0, 0, 0.3);
    synth_project(p, &rng, 0.0);
    rigcal_calib_params_t prm;
    params_for(&prm, RIGCAL_MODEL_PINHOLE);
    rigcal_camera_t init = p->camera;
    init.cx += 3;
    prm.initial = &init;
    prm.fixed = RIGCAL_CALIB_FIX_FOCAL | RIGCAL_CALIB_FIX_SKEW;
    rigcal_calib_result_t r;
    assert_int_equal(rigcal_calibrate(&r, NULL, NULL, 0, NULL, &prm, p->views, 1),
                     RIGCAL_STATUS_DEGENERATE);
    assert_true(r.undetermined_param == 2 || r.undetermined_param == 3);
    assert_non_null(strstr(r.message, "cannot be determined"));
    /* Fixed, it is no longer a problem. */
    prm.fixed |= RIGCAL_CALIB_FIX_PRINCIPAL;
    assert_int_equal(rigcal_calibrate(&r, NULL, NULL, 0, NULL, &prm, p->views, 1), 0);
    free(p);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_calib_homography_exact_on_noise_free_data),
        cmocka_unit_test(test_calib_homography_rejects_bad_input),
        cmocka_unit_test(test_calib_zhang_recovers_k_noise_free),
        cmocka_unit_test(test_calib_zhang_parallel_views_degenerate),
        cmocka_unit_test(test_calib_seed_problem_single_view_known_focal),
        cmocka_unit_test(test_calib_pose_from_known_camera),
        cmocka_unit_test(test_calib_fit_recovers_brown5),
        cmocka_unit_test(test_calib_fit_recovers_rational8),
        cmocka_unit_test(test_calib_global_converges_from_no_guess),
        cmocka_unit_test(test_calib_fixed_parameters_stay_fixed),
        cmocka_unit_test(test_calib_wrong_identification_flagged),
        cmocka_unit_test(test_calib_bad_input),
        cmocka_unit_test(test_calib_undetermined_parameter_named),
        cmocka_unit_test(test_calib_covariance_huber_heavy_noise),
        cmocka_unit_test(test_calib_too_few_points_for_model),
        cmocka_unit_test(test_calib_parallel_noisy_views_focal_reported),
        cmocka_unit_test(test_calib_wrongly_identified_view_named),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
