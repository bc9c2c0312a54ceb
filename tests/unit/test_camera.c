/* SPDX-License-Identifier: MIT */
/* Camera model and poses: Jacobians against central differences, round trips, argument checks. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <float.h>
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "rigcal/camera.h"

#include "camera_internal.h"

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

#define W 1280
#define H 960
/* Analytic and numeric derivatives must agree to this, relative to max(1, |value|). */
#define JAC_TOL 1e-6

/* ---- helpers ----------------------------------------------------------------------------- */

/* xorshift64* (Vigna 2016): a fixed seed per test, so failures reproduce and nothing flakes. */
typedef struct {
    uint64_t s;
} rng_t;

static double rng_uniform(rng_t *rng, double lo, double hi)
{
    rng->s ^= rng->s >> 12;
    rng->s ^= rng->s << 25;
    rng->s ^= rng->s >> 27;
    uint64_t x = rng->s * 0x2545F4914F6CDD1DULL;
    return lo + (hi - lo) * ((double)(x >> 11) * 0x1.0p-53);
}

static void rng_unit_vector(rng_t *rng, double v[3])
{
    double n;
    do {
        for (int i = 0; i < 3; ++i)
            v[i] = rng_uniform(rng, -1, 1);
        n = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    } while (n < 0.1 || n > 1);
    for (int i = 0; i < 3; ++i)
        v[i] /= n;
}

static double jac_error(double analytic, double numeric)
{
    return fabs(analytic - numeric) / fmax(1.0, fabs(analytic));
}

static double norm3(const double v[3])
{
    return sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
}

#define assert_jac(err, what, index)                                                               \
    do {                                                                                           \
        if (!((err) <= JAC_TOL))                                                                   \
            fail_msg("%s: Jacobian entry %d off by %g (relative)", (what), (int)(index), (err));   \
    } while (0)

#define assert_near(a, b, tol)                                                                     \
    do {                                                                                           \
        double a_ = (a), b_ = (b);                                                                 \
        if (!(fabs(a_ - b_) <= (tol)))                                                             \
            fail_msg("%s = %.17g, %s = %.17g, differ by %g > %g", #a, a_, #b, b_, fabs(a_ - b_),   \
                     (double)(tol));                                                               \
    } while (0)

/* ---- the cameras under test -------------------------------------------------------------- */

typedef struct {
    const char *label;
    rigcal_camera_t camera;
} camera_case_t;

/* A 1280x960 camera with skew, and optionally distortion (OpenCV order k1 k2 p1 p2 k3 k4 k5 k6). */
static rigcal_camera_t make_camera(rigcal_model_t model, const double dist[8])
{
    rigcal_camera_t c;
    assert_int_equal(rigcal_camera_init(&c, model, W, H, 800.0, 790.0, 641.3, 478.2),
                     RIGCAL_STATUS_OK);
    c.skew = 0.8;
    if (dist)
        memcpy(c.dist, dist, sizeof c.dist);
    assert_int_equal(rigcal_camera_check(&c), RIGCAL_STATUS_OK);
    return c;
}

static const double strong_brown5[8] = {-0.35, 0.12, 1.2e-3, -8e-4, -0.01, 0, 0, 0};
/* A wide-angle rational calibration of the kind cv::CALIB_RATIONAL_MODEL yields. */
static const double strong_rational8[8] = {2.1, 0.55, -4e-4, 7e-4, 0.01, 2.45, 1.1, 0.12};

static camera_case_t case_pinhole, case_brown5, case_rational8;

static int setup_cases(void **state)
{
    (void)state;
    case_pinhole.label = "pinhole";
    case_pinhole.camera = make_camera(RIGCAL_MODEL_PINHOLE, NULL);
    case_brown5.label = "brown5";
    case_brown5.camera = make_camera(RIGCAL_MODEL_BROWN5, strong_brown5);
    case_rational8.label = "rational8";
    case_rational8.camera = make_camera(RIGCAL_MODEL_RATIONAL8, strong_rational8);
    return 0;
}

/* A camera-frame point that images at a random pixel of the whole 1280x960 frame, at a random
 * depth. */
static void random_point(rng_t *rng, const rigcal_camera_t *c, double point[3])
{
    double uv[2] = {rng_uniform(rng, 0, W - 1), rng_uniform(rng, 0, H - 1)}, n[2];
    assert_int_equal(rigcal_camera_unproject(n, NULL, c, uv), RIGCAL_STATUS_OK);
    double z = rng_uniform(rng, 0.3, 20);
    point[0] = n[0] * z;
    point[1] = n[1] * z;
    point[2] = z;
}

/* ---- the model list, init, check, parameter vectors --------------------------------------- */

static void test_camera_model_list(void **state)
{
    (void)state;
    static const int ndist[] = {0, 5, 8};
    for (int m = 0; m < (int)RIGCAL_MODEL_COUNT_; ++m) {
        rigcal_model_t model = (rigcal_model_t)m, back;
        const char *name = rigcal_model_name(model);
        assert_int_equal(rigcal_model_from_name(&back, name), RIGCAL_STATUS_OK);
        assert_int_equal(back, model);
        assert_int_equal(rigcal_model_dist_count(model), ndist[m]);
        assert_int_equal(rigcal_model_param_count(model), 5 + ndist[m]);
        assert_true(rigcal_model_param_count(model) <= RIGCAL_CAMERA_MAX_PARAMS);
    }
    assert_string_equal(rigcal_model_name(RIGCAL_MODEL_BROWN5), "brown5");
    assert_string_equal(rigcal_model_name(RIGCAL_MODEL_COUNT_), "unknown");
    assert_string_equal(rigcal_model_name((rigcal_model_t)-1), "unknown");
    assert_int_equal(rigcal_model_dist_count((rigcal_model_t)-1), 0);
    assert_int_equal(rigcal_model_param_count(RIGCAL_MODEL_COUNT_), 0);
    rigcal_model_t model = RIGCAL_MODEL_BROWN5;
    assert_int_equal(rigcal_model_from_name(&model, "fisheye"), RIGCAL_STATUS_NOTFOUND);
    assert_int_equal(rigcal_model_from_name(&model, "Brown5"), RIGCAL_STATUS_NOTFOUND);
    assert_int_equal(model, RIGCAL_MODEL_BROWN5);
    assert_int_equal(rigcal_model_from_name(NULL, "brown5"), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_model_from_name(&model, NULL), RIGCAL_STATUS_INVAL);
}

static void test_camera_init_and_check_reject_bad_values(void **state)
{
    (void)state;
    rigcal_camera_t c;
    memset(&c, 0x5a, sizeof c);
    assert_int_equal(rigcal_camera_init(&c, RIGCAL_MODEL_RATIONAL8, 0, 0, 500, 500, 320, 240),
                     RIGCAL_STATUS_OK);
    assert_int_equal(c.skew, 0);
    for (int i = 0; i < 8; ++i)
        assert_true(c.dist[i] == 0);
    rigcal_camera_t keep = c;
    assert_int_equal(rigcal_camera_init(NULL, RIGCAL_MODEL_PINHOLE, 1, 1, 1, 1, 0, 0),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_init(&c, RIGCAL_MODEL_COUNT_, 1, 1, 1, 1, 0, 0),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_init(&c, (rigcal_model_t)-1, 1, 1, 1, 1, 0, 0),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_init(&c, RIGCAL_MODEL_PINHOLE, -1, 1, 1, 1, 0, 0),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_init(&c, RIGCAL_MODEL_PINHOLE, 1, -1, 1, 1, 0, 0),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_init(&c, RIGCAL_MODEL_PINHOLE, 1, 1, 0, 1, 0, 0),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_init(&c, RIGCAL_MODEL_PINHOLE, 1, 1, 1, -2, 0, 0),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_init(&c, RIGCAL_MODEL_PINHOLE, 1, 1, NAN, 1, 0, 0),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_init(&c, RIGCAL_MODEL_PINHOLE, 1, 1, INFINITY, 1, 0, 0),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_init(&c, RIGCAL_MODEL_PINHOLE, 1, 1, 1, 1, NAN, 0),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_init(&c, RIGCAL_MODEL_PINHOLE, 1, 1, 1, 1, 0, INFINITY),
                     RIGCAL_STATUS_INVAL);
    assert_memory_equal(&c, &keep, sizeof c); /* failures leave `out` alone */

    assert_int_equal(rigcal_camera_check(NULL), RIGCAL_STATUS_INVAL);
    rigcal_camera_t b = make_camera(RIGCAL_MODEL_BROWN5, strong_brown5);
    b.dist[5] = 1e-9; /* k4 is not a brown5 coefficient */
    assert_int_equal(rigcal_camera_check(&b), RIGCAL_STATUS_INVAL);
    b = make_camera(RIGCAL_MODEL_BROWN5, strong_brown5);
    b.dist[4] = NAN;
    assert_int_equal(rigcal_camera_check(&b), RIGCAL_STATUS_INVAL);
    b = make_camera(RIGCAL_MODEL_BROWN5, strong_brown5);
    b.skew = INFINITY;
    assert_int_equal(rigcal_camera_check(&b), RIGCAL_STATUS_INVAL);
    rigcal_camera_t p = make_camera(RIGCAL_MODEL_PINHOLE, NULL);
    p.dist[0] = 0.1; /* pinhole has no distortion */
    assert_int_equal(rigcal_camera_check(&p), RIGCAL_STATUS_INVAL);
    p = make_camera(RIGCAL_MODEL_PINHOLE, NULL);
    p.model = (rigcal_model_t)3;
    assert_int_equal(rigcal_camera_check(&p), RIGCAL_STATUS_INVAL);
}

static void test_camera_params_round_trip_and_capacity(void **state)
{
    (void)state;
    rigcal_camera_t c = make_camera(RIGCAL_MODEL_RATIONAL8, strong_rational8);
    double p[RIGCAL_CAMERA_MAX_PARAMS + 1];
    size_t n = 0;
    assert_int_equal(rigcal_camera_get_params(p, 14, &n, &c), RIGCAL_STATUS_OK);
    assert_int_equal(n, 13);
    const double want[13] = {800,   790,  641.3, 478.2, 0.8, 2.1, 0.55,
                             -4e-4, 7e-4, 0.01,  2.45,  1.1, 0.12};
    for (int i = 0; i < 13; ++i)
        assert_true(p[i] == want[i]);

    rigcal_camera_t b = make_camera(RIGCAL_MODEL_BROWN5, strong_brown5);
    n = 0;
    assert_int_equal(rigcal_camera_get_params(p, 9, &n, &b), RIGCAL_STATUS_RANGE);
    assert_int_equal(n, 10);
    n = 0;
    assert_int_equal(rigcal_camera_get_params(NULL, 0, &n, &b), RIGCAL_STATUS_RANGE);
    assert_int_equal(n, 10); /* a size query */
    assert_int_equal(rigcal_camera_get_params(NULL, 10, &n, &b), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_get_params(p, 10, NULL, NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_get_params(p, 10, NULL, &b), RIGCAL_STATUS_OK);

    /* set_params(get_params(c)) is the identity; a changed vector lands in the right fields. */
    p[0] = 900;
    p[4] = -1.5;
    p[7] = 0.002; /* p1 */
    p[9] = 0.03;  /* k3 */
    assert_int_equal(rigcal_camera_set_params(&b, p, 10), RIGCAL_STATUS_OK);
    assert_true(b.fx == 900 && b.skew == -1.5 && b.dist[2] == 0.002 && b.dist[4] == 0.03);
    assert_true(b.dist[5] == 0 && b.width == W && b.model == RIGCAL_MODEL_BROWN5);

    rigcal_camera_t keep = b;
    assert_int_equal(rigcal_camera_set_params(&b, p, 13), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_set_params(&b, p, 5), RIGCAL_STATUS_INVAL);
    p[1] = -790;
    assert_int_equal(rigcal_camera_set_params(&b, p, 10), RIGCAL_STATUS_INVAL);
    p[1] = 790;
    p[6] = NAN;
    assert_int_equal(rigcal_camera_set_params(&b, p, 10), RIGCAL_STATUS_INVAL);
    assert_memory_equal(&b, &keep, sizeof b);
    assert_int_equal(rigcal_camera_set_params(NULL, p, 10), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_set_params(&b, NULL, 10), RIGCAL_STATUS_INVAL);
}

/* ---- argument checks of the projection functions ---------------------------------------- */

static void test_camera_project_rejects_bad_arguments(void **state)
{
    (void)state;
    rigcal_camera_t c = make_camera(RIGCAL_MODEL_BROWN5, strong_brown5);
    double uv[2], J[6], Jp[20], n[2], Jn[4];
    const double pt[3] = {0.1, -0.2, 2};
    assert_int_equal(rigcal_camera_project(uv, J, Jp, &c, pt), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_camera_project(NULL, NULL, NULL, &c, pt), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_project(uv, NULL, NULL, NULL, pt), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_project(uv, NULL, NULL, &c, NULL), RIGCAL_STATUS_INVAL);
    const double on_plane[3] = {0.1, 0.2, 0}, behind[3] = {0.1, 0.2, -1};
    const double tiny[3] = {1, 1, 1e-320}, nan_pt[3] = {NAN, 0, 1};
    assert_int_equal(rigcal_camera_project(uv, J, Jp, &c, on_plane), RIGCAL_STATUS_DEGENERATE);
    assert_int_equal(rigcal_camera_project(uv, J, Jp, &c, behind), RIGCAL_STATUS_DEGENERATE);
    assert_int_equal(rigcal_camera_project(uv, J, Jp, &c, tiny), RIGCAL_STATUS_DEGENERATE);
    assert_int_equal(rigcal_camera_project(uv, J, Jp, &c, nan_pt), RIGCAL_STATUS_INVAL);

    rigcal_camera_t bad = c;
    bad.model = RIGCAL_MODEL_COUNT_;
    assert_int_equal(rigcal_camera_project(uv, NULL, NULL, &bad, pt), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_distort(n, NULL, &bad, n), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_undistort(n, &bad, uv), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_unproject(n, NULL, &bad, uv), RIGCAL_STATUS_INVAL);
    bad = c;
    bad.fx = 0;
    assert_int_equal(rigcal_camera_project(uv, NULL, NULL, &bad, pt), RIGCAL_STATUS_INVAL);

    const double rt[6] = {0.1, 0.2, 0.3, 0, 0, 1};
    const double rt_behind[6] = {0, 0, 0, 0, 0, -5};
    assert_int_equal(rigcal_camera_project_pose(uv, NULL, NULL, NULL, &c, rt, pt),
                     RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_camera_project_pose(uv, NULL, NULL, NULL, &c, rt_behind, pt),
                     RIGCAL_STATUS_DEGENERATE);
    assert_int_equal(rigcal_camera_project_pose(NULL, NULL, NULL, NULL, &c, rt, pt),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_project_pose(uv, NULL, NULL, NULL, NULL, rt, pt),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_project_pose(uv, NULL, NULL, NULL, &c, NULL, pt),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_project_pose(uv, NULL, NULL, NULL, &c, rt, NULL),
                     RIGCAL_STATUS_INVAL);

    const double xy[2] = {0.1, 0.2}, nan_xy[2] = {0.1, NAN};
    assert_int_equal(rigcal_camera_distort(NULL, NULL, &c, xy), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_distort(n, NULL, NULL, xy), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_distort(n, NULL, &c, NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_distort(n, NULL, &c, nan_xy), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_undistort(NULL, &c, xy), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_undistort(n, NULL, xy), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_undistort(n, &c, NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_undistort(n, &c, nan_xy), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_unproject(NULL, Jn, &c, xy), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_unproject(n, Jn, NULL, xy), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_unproject(n, Jn, &c, NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_unproject(n, Jn, &c, nan_xy), RIGCAL_STATUS_INVAL);
}

/* A rational denominator 1 + k4 r2 that is exactly zero at r = 1. */
static void test_camera_distort_degenerate_denominator(void **state)
{
    (void)state;
    const double dist[8] = {0, 0, 0, 0, 0, -1, 0, 0};
    rigcal_camera_t c = make_camera(RIGCAL_MODEL_RATIONAL8, dist);
    double out[2], J[4], uv[2], Jp[26];
    const double at_pole[2] = {0.6, 0.8}, near[2] = {0.5, 0.5};
    assert_int_equal(rigcal_camera_distort(out, J, &c, at_pole), RIGCAL_STATUS_DEGENERATE);
    assert_int_equal(rigcal_camera_distort(out, J, &c, near), RIGCAL_STATUS_OK);
    assert_near(out[0], 0.5 / (1 - 0.5), 1e-15);
    const double pt[3] = {0.6 * 3, 0.8 * 3, 3};
    assert_int_equal(rigcal_camera_project(uv, NULL, Jp, &c, pt), RIGCAL_STATUS_DEGENERATE);
}

/* ---- Jacobians against central differences --------------------------------------------- */

/* Parameter classes of the intrinsic vector fx fy cx cy skew k1 k2 p1 p2 k3 k4 k5 k6. */
static const char *param_class(int j)
{
    static const char *classes[RIGCAL_CAMERA_MAX_PARAMS] = {
        "focal",    "focal",    "principal point", "principal point", "skew",
        "radial",   "radial",   "tangential",      "tangential",      "radial",
        "rational", "rational", "rational"};
    return classes[j];
}

static void test_camera_project_jacobians(void **state)
{
    const camera_case_t *cc = *state;
    const rigcal_camera_t *c = &cc->camera;
    rng_t rng = {0x9E3779B97F4A7C15ULL};
    int np = rigcal_model_param_count(c->model);
    double worst[RIGCAL_CAMERA_MAX_PARAMS] = {0}, worst_point = 0;
    double params[RIGCAL_CAMERA_MAX_PARAMS];
    size_t count;
    assert_int_equal(rigcal_camera_get_params(params, RIGCAL_CAMERA_MAX_PARAMS, &count, c),
                     RIGCAL_STATUS_OK);
    assert_int_equal(count, np);
    for (int trial = 0; trial < 400; ++trial) {
        double pt[3], uv[2], Jpt[6], Jpar[2 * RIGCAL_CAMERA_MAX_PARAMS];
        random_point(&rng, c, pt);
        assert_int_equal(rigcal_camera_project(uv, Jpt, Jpar, c, pt), RIGCAL_STATUS_OK);
        /* NULL Jacobians are skipped and change nothing else. */
        double uv0[2];
        assert_int_equal(rigcal_camera_project(uv0, NULL, NULL, c, pt), RIGCAL_STATUS_OK);
        assert_true(uv0[0] == uv[0] && uv0[1] == uv[1]);

        for (int j = 0; j < 3; ++j) {
            double h = 1e-5 * fmax(1, fabs(pt[j])), a[3], b[3], ua[2], ub[2];
            memcpy(a, pt, sizeof a);
            memcpy(b, pt, sizeof b);
            a[j] += h;
            b[j] -= h;
            assert_int_equal(rigcal_camera_project(ua, NULL, NULL, c, a), RIGCAL_STATUS_OK);
            assert_int_equal(rigcal_camera_project(ub, NULL, NULL, c, b), RIGCAL_STATUS_OK);
            for (int r = 0; r < 2; ++r) {
                double e = jac_error(Jpt[3 * r + j], (ua[r] - ub[r]) / (2 * h));
                assert_jac(e, "d uv/d point", 3 * r + j);
                worst_point = fmax(worst_point, e);
            }
        }
        for (int j = 0; j < np; ++j) {
            double h = 1e-5 * fmax(1, fabs(params[j])), pa[RIGCAL_CAMERA_MAX_PARAMS],
                   pb[RIGCAL_CAMERA_MAX_PARAMS], ua[2], ub[2];
            rigcal_camera_t ca = *c, cb = *c;
            memcpy(pa, params, sizeof pa);
            memcpy(pb, params, sizeof pb);
            pa[j] += h;
            pb[j] -= h;
            assert_int_equal(rigcal_camera_set_params(&ca, pa, count), RIGCAL_STATUS_OK);
            assert_int_equal(rigcal_camera_set_params(&cb, pb, count), RIGCAL_STATUS_OK);
            assert_int_equal(rigcal_camera_project(ua, NULL, NULL, &ca, pt), RIGCAL_STATUS_OK);
            assert_int_equal(rigcal_camera_project(ub, NULL, NULL, &cb, pt), RIGCAL_STATUS_OK);
            for (int r = 0; r < 2; ++r) {
                double e = jac_error(Jpar[np * r + j], (ua[r] - ub[r]) / (2 * h));
                if (!(e <= JAC_TOL))
                    fail_msg("%s: d uv/d %s (param %d, row %d) off by %g at (%g, %g, %g)",
                             cc->label, param_class(j), j, r, e, pt[0], pt[1], pt[2]);
                worst[j] = fmax(worst[j], e);
            }
        }
    }
    print_message("%s: worst relative error, point %.1e", cc->label, worst_point);
    for (int j = 0; j < np; ++j)
        print_message(", %s %.1e", param_class(j), worst[j]);
    print_message("\n");
}

static void test_camera_distort_jacobian(void **state)
{
    const camera_case_t *cc = *state;
    const rigcal_camera_t *c = &cc->camera;
    rng_t rng = {0xD1B54A32D192ED03ULL};
    for (int trial = 0; trial < 400; ++trial) {
        double pt[3];
        random_point(&rng, c, pt);
        double xy[2] = {pt[0] / pt[2], pt[1] / pt[2]}, d[2], J[4];
        assert_int_equal(rigcal_camera_distort(d, J, c, xy), RIGCAL_STATUS_OK);
        double d0[2];
        assert_int_equal(rigcal_camera_distort(d0, NULL, c, xy), RIGCAL_STATUS_OK);
        assert_true(d0[0] == d[0] && d0[1] == d[1]);
        for (int j = 0; j < 2; ++j) {
            double h = 1e-6, a[2] = {xy[0], xy[1]}, b[2] = {xy[0], xy[1]}, da[2], db[2];
            a[j] += h;
            b[j] -= h;
            assert_int_equal(rigcal_camera_distort(da, NULL, c, a), RIGCAL_STATUS_OK);
            assert_int_equal(rigcal_camera_distort(db, NULL, c, b), RIGCAL_STATUS_OK);
            for (int r = 0; r < 2; ++r)
                assert_jac(jac_error(J[2 * r + j], (da[r] - db[r]) / (2 * h)), cc->label,
                           2 * r + j);
        }
    }
}

/* d_uv is about 1/f; it is compared in units of 1/fx so the tolerance means the same. */
static void test_camera_unproject_jacobian(void **state)
{
    const camera_case_t *cc = *state;
    const rigcal_camera_t *c = &cc->camera;
    rng_t rng = {0x94D049BB133111EBULL};
    for (int trial = 0; trial < 400; ++trial) {
        double uv[2] = {rng_uniform(&rng, 0, W - 1), rng_uniform(&rng, 0, H - 1)}, n[2], J[4];
        assert_int_equal(rigcal_camera_unproject(n, J, c, uv), RIGCAL_STATUS_OK);
        for (int j = 0; j < 2; ++j) {
            double h = 1e-3, a[2] = {uv[0], uv[1]}, b[2] = {uv[0], uv[1]}, na[2], nb[2];
            a[j] += h;
            b[j] -= h;
            assert_int_equal(rigcal_camera_unproject(na, NULL, c, a), RIGCAL_STATUS_OK);
            assert_int_equal(rigcal_camera_unproject(nb, NULL, c, b), RIGCAL_STATUS_OK);
            for (int r = 0; r < 2; ++r)
                assert_jac(jac_error(c->fx * J[2 * r + j], c->fx * (na[r] - nb[r]) / (2 * h)),
                           cc->label, 2 * r + j);
        }
    }
}

/* A random pose whose rotation angle is anywhere in [0, pi). */
static void random_rt(rng_t *rng, double rt[6])
{
    double axis[3];
    rng_unit_vector(rng, axis);
    double angle = rng_uniform(rng, 0, M_PI);
    for (int i = 0; i < 3; ++i) {
        rt[i] = angle * axis[i];
        rt[3 + i] = rng_uniform(rng, -100, 100);
    }
}

static void check_rodrigues_jacobian(const double r[3])
{
    double R[9], J[27], R0[9];
    rigcal_rotation_from_rvec(R, J, r);
    rigcal_rotation_from_rvec(R0, NULL, r);
    assert_memory_equal(R, R0, sizeof R);
    for (int i = 0; i < 3; ++i) {
        double h = 1e-6, a[3] = {r[0], r[1], r[2]}, b[3] = {r[0], r[1], r[2]}, Ra[9], Rb[9];
        a[i] += h;
        b[i] -= h;
        rigcal_rotation_from_rvec(Ra, NULL, a);
        rigcal_rotation_from_rvec(Rb, NULL, b);
        for (int e = 0; e < 9; ++e) {
            double err = jac_error(J[3 * e + i], (Ra[e] - Rb[e]) / (2 * h));
            if (!(err <= JAC_TOL))
                fail_msg("dR[%d]/dr%d off by %g at |r| = %.17g", e, i, err, norm3(r));
        }
    }
}

static void test_camera_rodrigues_jacobian(void **state)
{
    (void)state;
    rng_t rng = {0xBF58476D1CE4E5B9ULL};
    double axis[3];
    for (int trial = 0; trial < 300; ++trial) {
        rng_unit_vector(&rng, axis);
        double angle = rng_uniform(&rng, 0, 2 * M_PI);
        double r[3] = {angle * axis[0], angle * axis[1], angle * axis[2]};
        check_rodrigues_jacobian(r);
    }
    /* Every decade from 1e-12 rad up, which crosses where the coefficients switch from series to
     * closed form, plus pi - 1e-9 and pi. */
    rng_unit_vector(&rng, axis);
    for (double angle = 1e-12; angle < 4; angle *= 1.7) {
        double r[3] = {angle * axis[0], angle * axis[1], angle * axis[2]};
        check_rodrigues_jacobian(r);
    }
    const double specials[] = {M_PI - 1e-9, M_PI};
    for (int k = 0; k < 2; ++k) {
        double r[3] = {specials[k] * axis[0], specials[k] * axis[1], specials[k] * axis[2]};
        check_rodrigues_jacobian(r);
    }
    /* At zero, R = I and dR/dr_i is the generator [e_i]x. */
    const double zero[3] = {0, 0, 0};
    double R[9], J[27];
    rigcal_rotation_from_rvec(R, J, zero);
    const double gen[27] = {0, 0,  0, 0, 0, -1, 0, 1, 0, 0, 0, 1, 0, 0,
                            0, -1, 0, 0, 0, -1, 0, 1, 0, 0, 0, 0, 0};
    for (int e = 0; e < 9; ++e)
        assert_true(R[e] == (e % 4 == 0 ? 1 : 0));
    for (int k = 0; k < 27; ++k)
        assert_true(J[k] == gen[k]);
}

/* The series and the closed form agree where the coefficients switch (|r|^2 = 0.1). */
static void test_camera_rodrigues_continuous_at_series_switch(void **state)
{
    (void)state;
    const double axis[3] = {0.48, -0.6, 0.64};
    double t = sqrt(0.1), R1[9], J1[27], R2[9], J2[27];
    double a[3], b[3];
    for (int i = 0; i < 3; ++i) {
        a[i] = nextafter(t, 0) * axis[i];
        b[i] = nextafter(t, 1) * axis[i];
    }
    rigcal_rotation_from_rvec(R1, J1, a);
    rigcal_rotation_from_rvec(R2, J2, b);
    for (int e = 0; e < 9; ++e)
        assert_near(R1[e], R2[e], 1e-15);
    for (int k = 0; k < 27; ++k)
        assert_near(J1[k], J2[k], 1e-13);
}

static double rotation_orthonormality_error(const double R[9])
{
    double worst = 0;
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) {
            double dot =
                R[3 * i] * R[3 * j] + R[3 * i + 1] * R[3 * j + 1] + R[3 * i + 2] * R[3 * j + 2];
            worst = fmax(worst, fabs(dot - (i == j)));
        }
    }
    return worst;
}

/* rvec -> R -> rvec, with the angle in [0, pi]; at exactly pi either sign is right. */
static void check_rvec_round_trip(const double r[3], double abs_tol)
{
    double R[9], back[3];
    rigcal_rotation_from_rvec(R, NULL, r);
    double ortho = rotation_orthonormality_error(R);
    if (!(ortho <= 2e-15))
        fail_msg("R(r) at angle %.17g is orthonormal only to %g", norm3(r), ortho);
    assert_int_equal(rigcal_rvec_from_rotation(back, R), RIGCAL_STATUS_OK);
    double angle = norm3(r), plus = 0, minus = 0;
    for (int i = 0; i < 3; ++i) {
        plus = fmax(plus, fabs(back[i] - r[i]));
        minus = fmax(minus, fabs(back[i] + r[i]));
    }
    if (angle < M_PI - 1e-6) {
        if (!(plus <= abs_tol))
            fail_msg("rvec round trip at angle %.17g off by %g", angle, plus);
    } else {
        if (!(fmin(plus, minus) <= abs_tol))
            fail_msg("rvec round trip at angle %.17g off by %g", angle, fmin(plus, minus));
        /* Off exact pi, the sign is determined. */
        if (angle <= M_PI - 1e-9 && !(plus <= abs_tol))
            fail_msg("rvec round trip at angle %.17g flipped the axis", angle);
    }
    assert_true(norm3(back) <= M_PI + 1e-15);
}

static void test_camera_rvec_round_trip(void **state)
{
    (void)state;
    rng_t rng = {0x2545F4914F6CDD1DULL};
    double axis[3];
    for (int trial = 0; trial < 2000; ++trial) {
        rng_unit_vector(&rng, axis);
        double angle = rng_uniform(&rng, 0, M_PI);
        double r[3] = {angle * axis[0], angle * axis[1], angle * axis[2]};
        check_rvec_round_trip(r, 1e-12);
    }
    for (int trial = 0; trial < 20; ++trial) {
        rng_unit_vector(&rng, axis);
        /* 1e-12 rad: relative precision must survive, not just the absolute 1e-12. */
        double r[3] = {1e-12 * axis[0], 1e-12 * axis[1], 1e-12 * axis[2]};
        check_rvec_round_trip(r, 1e-26);
        const double near_pi[] = {M_PI - 1e-9, M_PI - 1e-6, M_PI};
        for (int k = 0; k < 3; ++k) {
            double s[3] = {near_pi[k] * axis[0], near_pi[k] * axis[1], near_pi[k] * axis[2]};
            check_rvec_round_trip(s, 1e-12);
        }
    }
    /* Axis-aligned half turns, where two of the three axis components are exactly zero. */
    for (int i = 0; i < 3; ++i) {
        double r[3] = {0, 0, 0};
        r[i] = M_PI;
        check_rvec_round_trip(r, 1e-15);
        const double R_half[9] = {i == 0 ? 1 : -1, 0, 0, 0, i == 1 ? 1 : -1, 0, 0, 0,
                                  i == 2 ? 1 : -1};
        double back[3];
        assert_int_equal(rigcal_rvec_from_rotation(back, R_half), RIGCAL_STATUS_OK);
        for (int k = 0; k < 3; ++k)
            assert_true(fabs(back[k]) == (k == i ? M_PI : 0));
    }
    /* The identity gives exactly zero. */
    const double I[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
    double back[3];
    assert_int_equal(rigcal_rvec_from_rotation(back, I), RIGCAL_STATUS_OK);
    assert_true(back[0] == 0 && back[1] == 0 && back[2] == 0);
    /* Angles beyond pi come back as 2 pi - angle about the opposite axis. */
    const double r[3] = {0, 1.5 * M_PI, 0};
    double R[9];
    rigcal_rotation_from_rvec(R, NULL, r);
    assert_int_equal(rigcal_rvec_from_rotation(back, R), RIGCAL_STATUS_OK);
    assert_near(back[1], -0.5 * M_PI, 1e-14);
    assert_near(back[0], 0, 1e-15);
    assert_near(back[2], 0, 1e-15);
}

static void test_camera_rvec_rejects_non_rotations(void **state)
{
    (void)state;
    const double r[3] = {0.3, -0.2, 0.9};
    double R[9], back[3];
    rigcal_rotation_from_rvec(R, NULL, r);
    double M[9];
    memcpy(M, R, sizeof M);
    M[4] += 5e-7; /* within 1e-6 still counts */
    assert_int_equal(rigcal_rvec_from_rotation(back, M), RIGCAL_STATUS_OK);
    for (int i = 0; i < 3; ++i)
        assert_near(back[i], r[i], 1e-6);
    for (int e = 0; e < 9; ++e)
        M[e] = 1.001 * R[e];
    assert_int_equal(rigcal_rvec_from_rotation(back, M), RIGCAL_STATUS_INVAL);
    memcpy(M, R, sizeof M);
    for (int e = 6; e < 9; ++e)
        M[e] = -R[e]; /* a reflection: orthonormal, det -1 */
    assert_int_equal(rigcal_rvec_from_rotation(back, M), RIGCAL_STATUS_INVAL);
    memcpy(M, R, sizeof M);
    M[2] = NAN;
    assert_int_equal(rigcal_rvec_from_rotation(back, M), RIGCAL_STATUS_INVAL);
    const double zero[9] = {0};
    assert_int_equal(rigcal_rvec_from_rotation(back, zero), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_rvec_from_rotation(NULL, R), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_rvec_from_rotation(back, NULL), RIGCAL_STATUS_INVAL);
}

static void test_camera_pose_transform_jacobians(void **state)
{
    (void)state;
    rng_t rng = {0x5851F42D4C957F2DULL};
    for (int trial = 0; trial < 500; ++trial) {
        double rt[6], p[3], out[3], Jrt[18], Jp[9];
        random_rt(&rng, rt);
        for (int i = 0; i < 3; ++i)
            p[i] = rng_uniform(&rng, -100, 100);
        rigcal_pose_transform(out, Jrt, Jp, rt, p);
        double R[9];
        rigcal_rotation_from_rvec(R, NULL, rt);
        for (int j = 0; j < 9; ++j)
            assert_true(Jp[j] == R[j]);
        for (int j = 0; j < 6; ++j) {
            double h = 1e-6, a[6], b[6], oa[3], ob[3];
            memcpy(a, rt, sizeof a);
            memcpy(b, rt, sizeof b);
            a[j] += h;
            b[j] -= h;
            rigcal_pose_transform(oa, NULL, NULL, a, p);
            rigcal_pose_transform(ob, NULL, NULL, b, p);
            for (int r = 0; r < 3; ++r)
                assert_jac(jac_error(Jrt[6 * r + j], (oa[r] - ob[r]) / (2 * h)), "d out/d rt",
                           6 * r + j);
        }
        for (int j = 0; j < 3; ++j) {
            double h = 1e-4, a[3], b[3], oa[3], ob[3];
            memcpy(a, p, sizeof a);
            memcpy(b, p, sizeof b);
            a[j] += h;
            b[j] -= h;
            rigcal_pose_transform(oa, NULL, NULL, rt, a);
            rigcal_pose_transform(ob, NULL, NULL, rt, b);
            for (int r = 0; r < 3; ++r)
                assert_jac(jac_error(Jp[3 * r + j], (oa[r] - ob[r]) / (2 * h)), "d out/d point",
                           3 * r + j);
        }
        /* out may alias the point. */
        double q[3] = {p[0], p[1], p[2]};
        rigcal_pose_transform(q, NULL, NULL, rt, q);
        assert_memory_equal(q, out, sizeof q);
    }
}

static void test_camera_pose_compose_invert_identities(void **state)
{
    (void)state;
    rng_t rng = {0x61C8864680B583EBULL};
    const double identity[6] = {0};
    for (int trial = 0; trial < 1000; ++trial) {
        double cb[6], ba[6], ca[6], p[3], q1[3], q2[3], q3[3];
        random_rt(&rng, cb);
        random_rt(&rng, ba);
        for (int i = 0; i < 3; ++i)
            p[i] = rng_uniform(&rng, -100, 100);
        rigcal_pose_compose(ca, cb, ba);
        rigcal_pose_transform(q1, NULL, NULL, ca, p);
        rigcal_pose_transform(q2, NULL, NULL, ba, p);
        rigcal_pose_transform(q3, NULL, NULL, cb, q2);
        for (int i = 0; i < 3; ++i)
            assert_near(q1[i], q3[i], 1e-11);
        assert_true(norm3(ca) <= M_PI + 1e-15);

        /* inv(T) T = T inv(T) = identity, inv(inv(T)) = T. */
        double ab[6], e1[6], e2[6], back[6];
        rigcal_pose_invert(ab, ba);
        rigcal_pose_compose(e1, ab, ba);
        rigcal_pose_compose(e2, ba, ab);
        for (int i = 0; i < 6; ++i) {
            assert_near(e1[i], 0, i < 3 ? 1e-14 : 1e-12);
            assert_near(e2[i], 0, i < 3 ? 1e-14 : 1e-12);
        }
        rigcal_pose_invert(back, ab);
        for (int i = 0; i < 6; ++i)
            assert_near(back[i], ba[i], i < 3 ? 0 : 1e-12);
        rigcal_pose_transform(q1, NULL, NULL, ab, q2);
        for (int i = 0; i < 3; ++i)
            assert_near(q1[i], p[i], 1e-11);

        /* Identity on either side, and outputs that alias inputs. */
        rigcal_pose_compose(e1, identity, ba);
        rigcal_pose_compose(e2, ba, identity);
        for (int i = 0; i < 6; ++i) {
            assert_near(e1[i], ba[i], 1e-13);
            assert_near(e2[i], ba[i], 1e-13);
        }
        double alias[6];
        memcpy(alias, cb, sizeof alias);
        rigcal_pose_compose(alias, alias, ba);
        assert_memory_equal(alias, ca, sizeof alias);
        memcpy(alias, ba, sizeof alias);
        rigcal_pose_invert(alias, alias);
        assert_memory_equal(alias, ab, sizeof alias);
    }
    /* Non-finite input gives NaN, not a made-up pose. */
    const double bad[6] = {NAN, 0, 0, 0, 0, 0};
    double out[6];
    rigcal_pose_compose(out, bad, identity);
    assert_true(isnan(out[0]) && isnan(out[1]) && isnan(out[2]));
}

static void test_camera_project_pose_chain_rule(void **state)
{
    const camera_case_t *cc = *state;
    const rigcal_camera_t *c = &cc->camera;
    rng_t rng = {0x7F4A7C159E3779B9ULL};
    int np = rigcal_model_param_count(c->model);
    for (int trial = 0; trial < 300; ++trial) {
        /* A target point seen from a random pose, placed so it images inside the frame. */
        double rt[6], pc[3], p[3], rt_f_c[6];
        random_rt(&rng, rt);
        random_point(&rng, c, pc);
        rigcal_pose_invert(rt_f_c, rt);
        rigcal_pose_transform(p, NULL, NULL, rt_f_c, pc);

        double uv[2], Jrt[12], Jp[6], Jpar[2 * RIGCAL_CAMERA_MAX_PARAMS];
        assert_int_equal(rigcal_camera_project_pose(uv, Jrt, Jp, Jpar, c, rt, p), RIGCAL_STATUS_OK);
        /* Equals transform then project, Jacobians included. */
        double x[3], uv2[2], Jx[6], Jpar2[2 * RIGCAL_CAMERA_MAX_PARAMS], Jt[18], Jtp[9];
        rigcal_pose_transform(x, Jt, Jtp, rt, p);
        assert_int_equal(rigcal_camera_project(uv2, Jx, Jpar2, c, x), RIGCAL_STATUS_OK);
        /* To rounding only: the compiler may contract the two paths into FMAs differently. */
        assert_near(uv[0], uv2[0], 1e-12);
        assert_near(uv[1], uv2[1], 1e-12);
        for (int j = 0; j < 2 * np; ++j)
            assert_near(Jpar[j], Jpar2[j], 1e-12 * fmax(1, fabs(Jpar2[j])));
        for (int r = 0; r < 2; ++r) {
            for (int j = 0; j < 3; ++j) {
                double chain_p = 0;
                for (int k = 0; k < 3; ++k)
                    chain_p += Jx[3 * r + k] * Jtp[3 * k + j];
                assert_near(Jp[3 * r + j], chain_p, 1e-12 * fmax(1, fabs(chain_p)));
            }
            for (int j = 0; j < 6; ++j) {
                double chain_rt = 0;
                for (int k = 0; k < 3; ++k)
                    chain_rt += Jx[3 * r + k] * Jt[6 * k + j];
                assert_near(Jrt[6 * r + j], chain_rt, 1e-12 * fmax(1, fabs(chain_rt)));
            }
        }

        /* Steps relative to the depth in the camera, the scale projection varies on. */
        double depth = pc[2];
        for (int j = 0; j < 6; ++j) {
            double h = 1e-5 * depth / (j < 3 ? fmax(1, norm3(p)) : 1), a[6], b[6], ua[2], ub[2];
            memcpy(a, rt, sizeof a);
            memcpy(b, rt, sizeof b);
            a[j] += h;
            b[j] -= h;
            assert_int_equal(rigcal_camera_project_pose(ua, NULL, NULL, NULL, c, a, p),
                             RIGCAL_STATUS_OK);
            assert_int_equal(rigcal_camera_project_pose(ub, NULL, NULL, NULL, c, b, p),
                             RIGCAL_STATUS_OK);
            for (int r = 0; r < 2; ++r)
                assert_jac(jac_error(Jrt[6 * r + j], (ua[r] - ub[r]) / (2 * h)), "d uv/d rt",
                           6 * r + j);
        }
        for (int j = 0; j < 3; ++j) {
            double h = 1e-5 * depth, a[3], b[3], ua[2], ub[2];
            memcpy(a, p, sizeof a);
            memcpy(b, p, sizeof b);
            a[j] += h;
            b[j] -= h;
            assert_int_equal(rigcal_camera_project_pose(ua, NULL, NULL, NULL, c, rt, a),
                             RIGCAL_STATUS_OK);
            assert_int_equal(rigcal_camera_project_pose(ub, NULL, NULL, NULL, c, rt, b),
                             RIGCAL_STATUS_OK);
            for (int r = 0; r < 2; ++r)
                assert_jac(jac_error(Jp[3 * r + j], (ua[r] - ub[r]) / (2 * h)), "d uv/d point",
                           3 * r + j);
        }
        /* Each Jacobian alone gives the same values as all together. */
        double Jrt1[12], Jp1[6];
        assert_int_equal(rigcal_camera_project_pose(uv2, Jrt1, NULL, NULL, c, rt, p),
                         RIGCAL_STATUS_OK);
        assert_int_equal(rigcal_camera_project_pose(uv2, NULL, Jp1, NULL, c, rt, p),
                         RIGCAL_STATUS_OK);
        assert_memory_equal(Jrt1, Jrt, sizeof Jrt);
        assert_memory_equal(Jp1, Jp, sizeof Jp);
    }
}

/* ---- undistortion ------------------------------------------------------------------------ */

/* unproject then project, on a 4-pixel grid of the whole frame (edges included). */
static void test_camera_unproject_round_trip_dense_grid(void **state)
{
    const camera_case_t *cc = *state;
    const rigcal_camera_t *c = &cc->camera;
    double worst = 0;
    for (int v = 0; v <= H - 1 + 3; v += 4) {
        for (int u = 0; u <= W - 1 + 3; u += 4) {
            double uv[2] = {fmin(u, W - 1), fmin(v, H - 1)}, n[2], back[2];
            rigcal_status_t st = rigcal_camera_unproject(n, NULL, c, uv);
            if (st != RIGCAL_STATUS_OK)
                fail_msg("%s: unproject(%g, %g) = %s", cc->label, uv[0], uv[1],
                         rigcal_status_name(st));
            const double pt[3] = {n[0], n[1], 1};
            assert_int_equal(rigcal_camera_project(back, NULL, NULL, c, pt), RIGCAL_STATUS_OK);
            worst = fmax(worst, hypot(back[0] - uv[0], back[1] - uv[1]));
            /* undistort is the same inverse in normalised units. */
            double xd[2], un[2];
            assert_int_equal(rigcal_camera_distort(xd, NULL, c, n), RIGCAL_STATUS_OK);
            assert_int_equal(rigcal_camera_undistort(un, c, xd), RIGCAL_STATUS_OK);
            assert_near(un[0], n[0], 1e-12 * fmax(1, fabs(n[0])));
            assert_near(un[1], n[1], 1e-12 * fmax(1, fabs(n[1])));
        }
    }
    print_message("%s: worst round trip %.2e px\n", cc->label, worst);
    if (!(worst <= 1e-9))
        fail_msg("%s: round trip off by %g px", cc->label, worst);
}

/* The pinhole part alone matches a distortion-free projection and is undone by unproject. */
static void test_camera_pinhole_matches_project(void **state)
{
    (void)state;
    rigcal_camera_t c = make_camera(RIGCAL_MODEL_PINHOLE, NULL);
    const double n[2] = {0.31, -0.47}, pt[3] = {0.31 * 2, -0.47 * 2, 2};
    double a[2], b[2], back[2];
    rigcal_camera_pinhole(a, &c, n);
    assert_int_equal(rigcal_camera_project(b, NULL, NULL, &c, pt), RIGCAL_STATUS_OK);
    assert_near(a[0], b[0], 1e-12);
    assert_near(a[1], b[1], 1e-12);
    assert_near(a[0], 800 * 0.31 + 0.8 * -0.47 + 641.3, 1e-12);
    assert_int_equal(rigcal_camera_unproject(back, NULL, &c, a), RIGCAL_STATUS_OK);
    assert_near(back[0], n[0], 1e-15);
    assert_near(back[1], n[1], 1e-15);
}

/* r_d(r) = r (1 + k1 r^2 + k2 r^4) for a radial-only brown5 camera. */
static double distorted_radius(double r, double k1, double k2)
{
    return r * (1 + k1 * r * r + k2 * r * r * r * r);
}

/* Barrel k1 = -0.35 alone: r_d grows up to r = 1/sqrt(1.05), r_d = 2/3 of that, then falls, so
 * the outer part of the frame has no inverse at all. Inside, every point must come back; outside,
 * NOCONVERGE, never a point. */
static void test_camera_undistort_noconverge_beyond_fold(void **state)
{
    (void)state;
    const double dist[8] = {-0.35, 0, 0, 0, 0, 0, 0, 0};
    rigcal_camera_t c = make_camera(RIGCAL_MODEL_BROWN5, dist);
    c.skew = 0;
    const double r_fold = 1 / sqrt(1.05), rd_max = distorted_radius(r_fold, -0.35, 0);
    int inside = 0, outside = 0;
    for (int v = 0; v < H; v += 8) {
        for (int u = 0; u < W; u += 8) {
            const double uv[2] = {u, v};
            double xd[2] = {(u - c.cx) / c.fx, (v - c.cy) / c.fy}, n[2] = {NAN, NAN};
            double rd = hypot(xd[0], xd[1]);
            rigcal_status_t st = rigcal_camera_unproject(n, NULL, &c, uv);
            if (rd < 0.999 * rd_max) {
                assert_int_equal(st, RIGCAL_STATUS_OK);
                assert_true(hypot(n[0], n[1]) < r_fold);
                double back[2];
                const double pt[3] = {n[0], n[1], 1};
                assert_int_equal(rigcal_camera_project(back, NULL, NULL, &c, pt), RIGCAL_STATUS_OK);
                assert_near(back[0], uv[0], 1e-9);
                assert_near(back[1], uv[1], 1e-9);
                ++inside;
            } else if (rd > 1.001 * rd_max) {
                assert_int_equal(st, RIGCAL_STATUS_NOCONVERGE);
                assert_true(isnan(n[0]) && isnan(n[1])); /* untouched */
                ++outside;
            }
        }
    }
    assert_true(inside > 1000 && outside > 1000);
}

/* Pincushion that turns over, k1 = 0.5, k2 = -0.3: the fold is at r^2 = (1.5 + sqrt(8.25)) / 3.
 * From x'' = 1.3, beyond the fold, Newton converges to the outer root r ~ 1.26 where r_d falls
 * with r: a solution of distort(x') = x'' that is not the lens's inverse. It must be refused. */
static void test_camera_undistort_refuses_fold_over_root(void **state)
{
    (void)state;
    const double k1 = 0.5, k2 = -0.3;
    const double dist[8] = {k1, k2, 0, 0, 0, 0, 0, 0};
    rigcal_camera_t c = make_camera(RIGCAL_MODEL_BROWN5, dist);
    const double r_fold = sqrt((1.5 + sqrt(8.25)) / 3);
    const double target = 1.3;
    assert_true(target > r_fold && target < distorted_radius(r_fold, k1, k2));
    /* The outer root exists (bisection on the falling branch)... */
    double lo = r_fold, hi = 2;
    for (int i = 0; i < 200; ++i) {
        double mid = 0.5 * (lo + hi);
        if (distorted_radius(mid, k1, k2) > target)
            lo = mid;
        else
            hi = mid;
    }
    double outer[2] = {lo, 0}, re[2];
    assert_int_equal(rigcal_camera_distort(re, NULL, &c, outer), RIGCAL_STATUS_OK);
    assert_near(re[0], target, 1e-12);
    /* ...and is refused, along any direction. */
    for (int k = 0; k < 16; ++k) {
        double a = 2 * M_PI * k / 16, xd[2] = {target * cos(a), target * sin(a)}, n[2];
        assert_int_equal(rigcal_camera_undistort(n, &c, xd), RIGCAL_STATUS_NOCONVERGE);
    }
    /* Where the start is inside the fold, the inverse is found and lies inside it. */
    const double xd[2] = {1.0, 0.3};
    double n[2], back[2];
    assert_int_equal(rigcal_camera_undistort(n, &c, xd), RIGCAL_STATUS_OK);
    assert_true(hypot(n[0], n[1]) < r_fold);
    assert_int_equal(rigcal_camera_distort(back, NULL, &c, n), RIGCAL_STATUS_OK);
    assert_near(back[0], xd[0], 1e-12);
    assert_near(back[1], xd[1], 1e-12);
}

/* ---- undistortion properties up to the fold-over ------------------------------------------ */

typedef struct {
    const char *label;
    rigcal_model_t model;
    double dist[8];
} lens_case_t;

/* Strong and mild lenses of both models, with and without tangential terms (the radial-only
 * brown5 lenses take the certified series start, the others start at the distorted point). */
static const lens_case_t lens_cases[] = {
    {"brown5 strong barrel, radial only", RIGCAL_MODEL_BROWN5, {-0.35, 0.12, 0, 0, -0.01}},
    {"brown5 strong barrel, tangential", RIGCAL_MODEL_BROWN5, {-0.35, 0.12, 1.2e-3, -8e-4, -0.01}},
    {"brown5 k1 only (folds at r = 0.976)", RIGCAL_MODEL_BROWN5, {-0.35}},
    {"brown5 mild barrel, radial only", RIGCAL_MODEL_BROWN5, {-0.05, 0.01}},
    {"brown5 mild pincushion, radial only", RIGCAL_MODEL_BROWN5, {0.08, -0.02, 0, 0, 0.001}},
    {"brown5 mild, tangential", RIGCAL_MODEL_BROWN5, {-0.05, 0.01, 1e-4, -2e-4, 0}},
    {"rational8 strong wide-angle",
     RIGCAL_MODEL_RATIONAL8,
     {2.1, 0.55, -4e-4, 7e-4, 0.01, 2.45, 1.1, 0.12}},
    {"rational8 mild", RIGCAL_MODEL_RATIONAL8, {0.1, 0.01, 2e-4, -1e-4, 0, 0.08, 0.005, 0}},
    {"rational8 without denominator", RIGCAL_MODEL_RATIONAL8, {-0.2, 0.05, 0, 0, 0.002}},
};
#define N_LENS_CASES (sizeof lens_cases / sizeof lens_cases[0])

static rigcal_camera_t lens_camera(const lens_case_t *lc)
{
    return make_camera(lc->model, lc->dist);
}

/* The model stays invertible along the ray at angle `a` while the Jacobian keeps a positive
 * determinant and the distorted radius grows (camera.h's fold-over); the first radius where that
 * fails, scanning in steps of 1e-3 up to 3 (returned when it never fails). With `min_slope` > 0,
 * the first radius where the distorted radius grows slower than min_slope times the radius. */
static double fold_radius(const rigcal_camera_t *c, double a, double min_slope)
{
    double prev = 0;
    for (double r = 1e-3; r < 3; r += 1e-3) {
        const double x[2] = {r * cos(a), r * sin(a)};
        double xd[2], J[4];
        if (rigcal_camera_distort(xd, J, c, x) != RIGCAL_STATUS_OK)
            return r;
        double rd = hypot(xd[0], xd[1]);
        if (!(J[0] * J[3] - J[1] * J[2] > 0) || !(rd > prev + min_slope * 1e-3))
            return r;
        prev = rd;
    }
    return 3;
}

/* Where the distorted radius grows less than 1/20 as fast as the radius the lens is all but folded
 * (a wide-angle rational8 flattens out so beyond 70 degrees) and Newton's method from the
 * distorted point stops converging in 50 steps: that was so before the faster start too, and stays
 * so (test_camera_undistort_matches_newton_from_target). The round trip is promised short of it. */
#define NEAR_FOLD_SLOPE 0.05

/* distort then undistort on a dense polar grid up to 98 % of the fold radius of each ray: every
 * point comes back to 1e-12 (normalised) and re-distorts onto its distorted point to 1e-12. The
 * iteration starts at the distorted point, so points whose distorted point lies past the fold
 * radius themselves (a lens that turns from barrel to pincushion, r_d > r near its fold) are
 * outside the promise (test_camera_undistort_refuses_fold_over_root) and skipped. */
static void test_camera_undistort_round_trip_up_to_fold(void **state)
{
    (void)state;
    for (size_t li = 0; li < N_LENS_CASES; ++li) {
        const lens_case_t *lc = &lens_cases[li];
        rigcal_camera_t c = lens_camera(lc);
        double worst = 0, min_fold = 3;
        int n = 0, skipped = 0;
        for (int ia = 0; ia < 96; ++ia) {
            double a = 2 * M_PI * (ia + 0.25) / 96, rf = fold_radius(&c, a, NEAR_FOLD_SLOPE);
            min_fold = fmin(min_fold, rf);
            for (int ir = 1; ir <= 80; ++ir) {
                double r = 0.98 * rf * ir / 80;
                const double x[2] = {r * cos(a), r * sin(a)};
                double xd[2], un[2], back[2];
                assert_int_equal(rigcal_camera_distort(xd, NULL, &c, x), RIGCAL_STATUS_OK);
                if (!(hypot(xd[0], xd[1]) < 0.98 * rf)) {
                    ++skipped;
                    continue;
                }
                rigcal_status_t st = rigcal_camera_undistort(un, &c, xd);
                if (st != RIGCAL_STATUS_OK)
                    fail_msg("%s: undistort(distort(%.6f, %.6f)) = %s (fold at r = %.4f)",
                             lc->label, x[0], x[1], rigcal_status_name(st), rf);
                double e = hypot(un[0] - x[0], un[1] - x[1]);
                if (!(e <= 1e-12 * fmax(1, r)))
                    fail_msg("%s: (%.6f, %.6f) comes back off by %g", lc->label, x[0], x[1], e);
                worst = fmax(worst, e);
                assert_int_equal(rigcal_camera_distort(back, NULL, &c, un), RIGCAL_STATUS_OK);
                assert_true(hypot(back[0] - xd[0], back[1] - xd[1]) <= 1e-12);
                ++n;
            }
        }
        print_message("%s: %d points up to 0.98 of the fold (nearest fold r = %.3f; %d skipped, "
                      "distorted past it), worst %.1e\n",
                      lc->label, n, min_fold, skipped, worst);
        assert_true(n > 96 * 40);
    }
}

/* Points past the fold: their distorted image either has no inverse (NOCONVERGE, output
 * untouched) or has one inside the fold; the outer point itself is never returned. */
static void test_camera_undistort_never_returns_a_point_past_the_fold(void **state)
{
    (void)state;
    int refused = 0, inner = 0;
    for (size_t li = 0; li < N_LENS_CASES; ++li) {
        const lens_case_t *lc = &lens_cases[li];
        rigcal_camera_t c = lens_camera(lc);
        for (int ia = 0; ia < 48; ++ia) {
            double a = 2 * M_PI * (ia + 0.5) / 48, rf = fold_radius(&c, a, 0);
            if (rf >= 3)
                continue; /* no fold within reach on this ray */
            for (int ir = 1; ir <= 40; ++ir) {
                double r = rf * (1.02 + 0.5 * ir / 40);
                const double x[2] = {r * cos(a), r * sin(a)};
                double xd[2], un[2] = {NAN, NAN}, back[2];
                if (rigcal_camera_distort(xd, NULL, &c, x) != RIGCAL_STATUS_OK)
                    continue;
                rigcal_status_t st = rigcal_camera_undistort(un, &c, xd);
                if (st == RIGCAL_STATUS_NOCONVERGE) {
                    assert_true(isnan(un[0]) && isnan(un[1]));
                    ++refused;
                    continue;
                }
                assert_int_equal(st, RIGCAL_STATUS_OK);
                if (!(hypot(un[0], un[1]) < fold_radius(&c, atan2(un[1], un[0]), 0)))
                    fail_msg("%s: (%.6f, %.6f), past the fold, undistorted to (%.6f, %.6f), "
                             "also past it",
                             lc->label, x[0], x[1], un[0], un[1]);
                assert_int_equal(rigcal_camera_distort(back, NULL, &c, un), RIGCAL_STATUS_OK);
                assert_true(hypot(back[0] - xd[0], back[1] - xd[1]) <= 1e-12);
                ++inner;
            }
        }
    }
    print_message("past the fold: %d refused, %d undistorted to the inner root\n", refused, inner);
    assert_true(refused > 0 && inner > 0);
}

/* The reference: camera.h's iteration written out through the public distort and its Jacobian:
 * Newton's method from the distorted point until the re-distorted point is within 1e-12, one
 * more step kept if it lowers the residual, then the fold-over checks (radial factor, radial
 * slope and determinant positive). It follows the library's arithmetic step for step, so even
 * where Newton's path is chaotic (far outside any image) the two agree. */
static rigcal_status_t reference_undistort(double out[2], const rigcal_camera_t *c,
                                           const double xd[2])
{
    double q[2] = {xd[0], xd[1]}, d[2], J[4], e2 = 0;
    int steps = 0;
    for (;;) {
        if (rigcal_camera_distort(d, J, c, q) != RIGCAL_STATUS_OK)
            return RIGCAL_STATUS_NOCONVERGE;
        double ex = d[0] - xd[0], ey = d[1] - xd[1], det = J[0] * J[3] - J[1] * J[2];
        e2 = ex * ex + ey * ey;
        if (e2 <= 1e-24)
            break;
        if (steps == 50 || !(fabs(det) > 4 * DBL_EPSILON * (fabs(J[0] * J[3]) + fabs(J[1] * J[2]))))
            return RIGCAL_STATUS_NOCONVERGE;
        double idet = 1 / det;
        q[0] -= idet * (J[3] * ex - J[1] * ey);
        q[1] -= idet * (-J[2] * ex + J[0] * ey);
        ++steps;
        if (!isfinite(q[0]) || !isfinite(q[1]))
            return RIGCAL_STATUS_NOCONVERGE;
    }
    double det = J[0] * J[3] - J[1] * J[2];
    if (steps < 50 && e2 > 0 &&
        fabs(det) > 4 * DBL_EPSILON * (fabs(J[0] * J[3]) + fabs(J[1] * J[2]))) {
        double ex = d[0] - xd[0], ey = d[1] - xd[1], idet = 1 / det, q2[2], d2[2], J2[4];
        q2[0] = q[0] - idet * (J[3] * ex - J[1] * ey);
        q2[1] = q[1] - idet * (-J[2] * ex + J[0] * ey);
        if (rigcal_camera_distort(d2, J2, c, q2) == RIGCAL_STATUS_OK &&
            (d2[0] - xd[0]) * (d2[0] - xd[0]) + (d2[1] - xd[1]) * (d2[1] - xd[1]) < e2) {
            memcpy(q, q2, sizeof q);
            memcpy(J, J2, sizeof J);
        }
    }
    const double *k = c->dist;
    double s = q[0] * q[0] + q[1] * q[1];
    double num = 1 + s * (k[0] + s * (k[1] + s * k[4])),
           den = 1 + s * (k[5] + s * (k[6] + s * k[7]));
    double dnum = k[0] + s * (2 * k[1] + 3 * s * k[4]), dden = k[5] + s * (2 * k[6] + 3 * s * k[7]);
    double radial = num / den, slope = radial + 2 * s * (dnum - radial * dden) / den;
    if (!(radial > 0) || !(slope > 0) || !(J[0] * J[3] - J[1] * J[2] > 0))
        return RIGCAL_STATUS_NOCONVERGE;
    out[0] = q[0];
    out[1] = q[1];
    return RIGCAL_STATUS_OK;
}

/* Over a grid of distorted points reaching well past every lens's fold, undistort finds the root
 * the plain iteration from the distorted point finds (to 1e-12), and wherever it succeeds the
 * reference succeeds too: a faster start never invents an inverse the iteration would not reach.
 */
static void test_camera_undistort_matches_newton_from_target(void **state)
{
    (void)state;
    for (size_t li = 0; li < N_LENS_CASES; ++li) {
        const lens_case_t *lc = &lens_cases[li];
        rigcal_camera_t c = lens_camera(lc);
        int ok = 0;
        for (int iy = -60; iy <= 60; ++iy) {
            for (int ix = -60; ix <= 60; ++ix) {
                const double xd[2] = {ix * 0.025 + 0.003, iy * 0.025 - 0.002};
                double a[2], b[2] = {NAN, NAN};
                rigcal_status_t sa = rigcal_camera_undistort(a, &c, xd);
                rigcal_status_t sb = reference_undistort(b, &c, xd);
                if (sa != RIGCAL_STATUS_OK)
                    continue;
                if (sb != RIGCAL_STATUS_OK)
                    fail_msg("%s: (%g, %g) undistorted, the reference iteration fails", lc->label,
                             xd[0], xd[1]);
                assert_near(a[0], b[0], 1e-12 * fmax(1, fabs(b[0])));
                assert_near(a[1], b[1], 1e-12 * fmax(1, fabs(b[1])));
                ++ok;
            }
        }
        assert_true(ok > 1000);
    }
}

/* Random radial-only brown5 lenses, tame and wild (|k1|, |k2| up to 1, where the polynomial may
 * fold, rise again and have roots far outside the image): along a ray, undistort agrees with the
 * reference iteration from the distorted point. A start that skipped its certificate would land
 * on far roots the iteration from the distorted point never reaches (k1 0.63, k2 -0.66, k3 0.045:
 * r = 3.65 instead of 0.69 from x'' = 0.8) or invert points where it gives up. */
static void test_camera_undistort_radial_start_matches_newton_from_target(void **state)
{
    (void)state;
    rng_t rng = {0xA0761D6478BD642FULL};
    int ok = 0, refused = 0;
    for (int t = 0; t < 3000; ++t) {
        double scale = t % 3 == 0 ? 0.2 : 1;
        double dist[8] = {rng_uniform(&rng, -1, 1) * scale, rng_uniform(&rng, -1, 1) * scale, 0, 0,
                          t % 2 ? rng_uniform(&rng, -0.3, 0.3) * scale : 0};
        rigcal_camera_t c = make_camera(RIGCAL_MODEL_BROWN5, dist);
        double a = rng_uniform(&rng, 0, 2 * M_PI);
        for (int i = 1; i <= 50; ++i) {
            const double xd[2] = {0.05 * i * cos(a), 0.05 * i * sin(a)};
            double u[2], b[2] = {NAN, NAN};
            rigcal_status_t su = rigcal_camera_undistort(u, &c, xd);
            rigcal_status_t sb = reference_undistort(b, &c, xd);
            if (su != sb)
                fail_msg("k %.17g %.17g %.17g: undistort(%g, %g) = %s, the reference %s", dist[0],
                         dist[1], dist[4], xd[0], xd[1], rigcal_status_name(su),
                         rigcal_status_name(sb));
            if (su != RIGCAL_STATUS_OK) {
                refused++;
                continue;
            }
            if (!(hypot(u[0] - b[0], u[1] - b[1]) <= 1e-12 * fmax(1, hypot(b[0], b[1]))))
                fail_msg("k %.17g %.17g %.17g: (%g, %g) undistorted to (%.15g, %.15g), the "
                         "reference to (%.15g, %.15g)",
                         dist[0], dist[1], dist[4], xd[0], xd[1], u[0], u[1], b[0], b[1]);
            ok++;
        }
    }
    print_message("random radial lenses: %d points agree, %d refused\n", ok, refused);
    assert_true(ok > 50000 && refused > 1000);
}

/* camera_unproject_many gives the bits and statuses of one camera_unproject_checked call per
 * pixel: radial-only lenses of random strength (its radial block, fold-overs included: pixels far
 * outside the frame), lenses with random decentring terms, with and without a rational
 * denominator (the Newton block), and counts that are not a multiple of the block. */
static void test_camera_unproject_many_matches_single(void **state)
{
    (void)state;
    enum { N = 1003 };
    static double uv[N][2], many[N][2], one[N][2];
    static rigcal_status_t st_many[N];
    rng_t rng = {0x3a11u};
    int block_ok = 0, failed = 0, newton_ok = 0;
    for (int t = 0; t < 80; ++t) {
        double dist[8] = {rng_uniform(&rng, -0.6, 0.3), rng_uniform(&rng, -0.2, 0.3), 0, 0,
                          t % 2 ? rng_uniform(&rng, -0.1, 0.1) : 0};
        rigcal_model_t model = RIGCAL_MODEL_BROWN5;
        if (t == 57) {
            dist[2] = 0.001;
            dist[3] = -0.0007;
        } else if (t == 58) {
            model = RIGCAL_MODEL_RATIONAL8;
            dist[5] = 0.02;
        } else if (t == 59) {
            memset(dist, 0, sizeof dist);
        } else if (t >= 60) {
            /* Random decentring terms (the Newton block), half of them with a rational
             * denominator. */
            dist[2] = rng_uniform(&rng, -0.01, 0.01);
            dist[3] = rng_uniform(&rng, -0.01, 0.01);
            if (t >= 70) {
                model = RIGCAL_MODEL_RATIONAL8;
                dist[5] = rng_uniform(&rng, -0.2, 0.6);
                dist[6] = rng_uniform(&rng, -0.1, 0.1);
                dist[7] = rng_uniform(&rng, -0.02, 0.02);
            }
        }
        rigcal_camera_t c = make_camera(model, dist);
        const size_t n = N - (size_t)(t % 8);
        for (size_t i = 0; i < n; ++i) {
            uv[i][0] = rng_uniform(&rng, -2 * W, 3 * W);
            uv[i][1] = rng_uniform(&rng, -2 * H, 3 * H);
            if (i % 3) { /* mostly in the frame */
                uv[i][0] = rng_uniform(&rng, 0, W - 1);
                uv[i][1] = rng_uniform(&rng, 0, H - 1);
            }
        }
        memset(many, 0, sizeof many);
        camera_unproject_many(&many[0][0], st_many, &c, &uv[0][0], n);
        for (size_t i = 0; i < n; ++i) {
            rigcal_status_t st = camera_unproject_checked(one[i], NULL, &c, uv[i]);
            assert_int_equal(st_many[i], st);
            assert_int_equal(rigcal_camera_unproject(one[i], NULL, &c, uv[i]), st);
            if (st != RIGCAL_STATUS_OK) {
                failed++;
                continue;
            }
            assert_memory_equal(many[i], one[i], sizeof one[i]);
            block_ok += t < 57;
            newton_ok += t >= 60;
        }
    }
    print_message("unproject_many: %d radial pixels agree, %d decentring/rational pixels agree, "
                  "%d failures agree\n",
                  block_ok, newton_ok, failed);
    assert_true(block_ok > 30000 && newton_ok > 10000 && failed > 1000);
}

#define CASE_TEST(fn, cs)                                                                          \
    {                                                                                              \
#fn "_" #cs, fn, NULL, NULL, &case_##cs                                                    \
    }
#define CASE_TESTS(fn) CASE_TEST(fn, pinhole), CASE_TEST(fn, brown5), CASE_TEST(fn, rational8)

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_camera_model_list),
        cmocka_unit_test(test_camera_init_and_check_reject_bad_values),
        cmocka_unit_test(test_camera_params_round_trip_and_capacity),
        cmocka_unit_test(test_camera_project_rejects_bad_arguments),
        cmocka_unit_test(test_camera_distort_degenerate_denominator),
        CASE_TESTS(test_camera_project_jacobians),
        CASE_TESTS(test_camera_distort_jacobian),
        CASE_TESTS(test_camera_unproject_jacobian),
        CASE_TESTS(test_camera_project_pose_chain_rule),
        CASE_TESTS(test_camera_unproject_round_trip_dense_grid),
        cmocka_unit_test(test_camera_pinhole_matches_project),
        cmocka_unit_test(test_camera_undistort_noconverge_beyond_fold),
        cmocka_unit_test(test_camera_undistort_refuses_fold_over_root),
        cmocka_unit_test(test_camera_undistort_round_trip_up_to_fold),
        cmocka_unit_test(test_camera_undistort_never_returns_a_point_past_the_fold),
        cmocka_unit_test(test_camera_undistort_matches_newton_from_target),
        cmocka_unit_test(test_camera_undistort_radial_start_matches_newton_from_target),
        cmocka_unit_test(test_camera_unproject_many_matches_single),
        cmocka_unit_test(test_camera_rodrigues_jacobian),
        cmocka_unit_test(test_camera_rodrigues_continuous_at_series_switch),
        cmocka_unit_test(test_camera_rvec_round_trip),
        cmocka_unit_test(test_camera_rvec_rejects_non_rotations),
        cmocka_unit_test(test_camera_pose_transform_jacobians),
        cmocka_unit_test(test_camera_pose_compose_invert_identities),
    };
    return cmocka_run_group_tests(tests, setup_cases, NULL);
}
