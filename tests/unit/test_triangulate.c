/* SPDX-License-Identifier: MIT */
/* Triangulation: exact recovery, optimal vs linear, degenerate input, batch vs single calls. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rigcal/triangulate.h"

#define W 1280
#define H 960

static const rigcal_triangulate_method_t methods[] = {
    RIGCAL_TRIANGULATE_LINEAR, RIGCAL_TRIANGULATE_OPTIMAL, RIGCAL_TRIANGULATE_MIDPOINT};
static const char *const method_names[] = {"linear", "optimal", "midpoint"};
#define N_METHODS 3
static const char *const rig_names[] = {"pinhole", "distorted", "rectified"};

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

/* Box-Muller. */
static double rng_gauss(rng_t *rng)
{
    double u = rng_uniform(rng, 0x1.0p-53, 1), v = rng_uniform(rng, 0, 1);
    return sqrt(-2 * log(u)) * cos(2 * 3.14159265358979323846 * v);
}

/* Kinds of rig besides 0 (pinhole) and 1 (distorted). */
#define RECTIFIED 2

/* Two identical pinhole cameras with fx = fy side by side, 120 mm apart, no rotation: both
 * depths are equal, so the linear method's algebraic error is nearly the pixel error and LINEAR
 * comes closest to OPTIMAL. */
static rigcal_rig_t make_rectified_rig(void)
{
    rigcal_rig_t rig;
    memset(&rig, 0, sizeof rig);
    assert_int_equal(
        rigcal_camera_init(&rig.left, RIGCAL_MODEL_PINHOLE, W, H, 1100, 1100, 639.5, 479.5),
        RIGCAL_STATUS_OK);
    rig.right = rig.left;
    rig.rt_right_left[3] = -120;
    return rig;
}

/* The rig every test uses: 1280x960, baseline about 120 mm along -x with a small rotation, two
 * different cameras with fx != fy (so a pixel metric differs from a normalised one); with
 * `distorted`, barrel lenses with decentring terms. */
static rigcal_rig_t make_rig(int distorted)
{
    if (distorted == RECTIFIED)
        return make_rectified_rig();
    rigcal_rig_t rig;
    memset(&rig, 0, sizeof rig);
    const rigcal_model_t model = distorted ? RIGCAL_MODEL_BROWN5 : RIGCAL_MODEL_PINHOLE;
    assert_int_equal(rigcal_camera_init(&rig.left, model, W, H, 1100, 1080, 641.5, 478.25),
                     RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_camera_init(&rig.right, model, W, H, 1180, 1195, 632.0, 486.5),
                     RIGCAL_STATUS_OK);
    rig.left.skew = 0.4;
    if (distorted) {
        const double dl[5] = {-0.25, 0.08, 0.0012, -0.0007, -0.01};
        const double dr[5] = {-0.18, 0.05, -0.0009, 0.0004, 0.005};
        memcpy(rig.left.dist, dl, sizeof dl);
        memcpy(rig.right.dist, dr, sizeof dr);
    }
    const double rt[6] = {0.012, -0.045, 0.006, -119.5, 1.8, -2.4};
    memcpy(rig.rt_right_left, rt, sizeof rt);
    return rig;
}

static rigcal_triangulator_t make_tri(int distorted)
{
    rigcal_rig_t rig = make_rig(distorted);
    rigcal_triangulator_t tri;
    assert_int_equal(rigcal_triangulator_init(&tri, &rig), RIGCAL_STATUS_OK);
    assert_int_equal(tri.distorted != 0, distorted == 1);
    return tri;
}

/* A random point 0.3-3 m in front of the rig that both cameras see inside their images, and its
 * exact pixels. */
static void random_point(double xyz[3], double uv_l[2], double uv_r[2], rng_t *rng,
                         const rigcal_triangulator_t *tri)
{
    for (;;) {
        const double z = rng_uniform(rng, 300, 3000);
        xyz[0] = z * rng_uniform(rng, -0.5, 0.5);
        xyz[1] = z * rng_uniform(rng, -0.4, 0.4);
        xyz[2] = z;
        double pr[3];
        rigcal_pose_transform(pr, NULL, NULL, tri->rt_right_left, xyz);
        if (rigcal_camera_project(uv_l, NULL, NULL, &tri->left, xyz) != RIGCAL_STATUS_OK ||
            rigcal_camera_project(uv_r, NULL, NULL, &tri->right, pr) != RIGCAL_STATUS_OK)
            continue;
        if (uv_l[0] >= 0 && uv_l[0] <= W - 1 && uv_l[1] >= 0 && uv_l[1] <= H - 1 && uv_r[0] >= 0 &&
            uv_r[0] <= W - 1 && uv_r[1] >= 0 && uv_r[1] <= H - 1)
            return;
    }
}

/* Pixels of the direction `dir` (a point at infinity) in both cameras: parallel rays. */
static void direction_pixels(double uv_l[2], double uv_r[2], const rigcal_triangulator_t *tri,
                             const double dir[3])
{
    const double rot[6] = {
        tri->rt_right_left[0], tri->rt_right_left[1], tri->rt_right_left[2], 0, 0, 0};
    double dr[3];
    rigcal_pose_transform(dr, NULL, NULL, rot, dir);
    assert_int_equal(rigcal_camera_project(uv_l, NULL, NULL, &tri->left, dir), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_camera_project(uv_r, NULL, NULL, &tri->right, dr), RIGCAL_STATUS_OK);
}

static void assert_nan3(const double xyz[3])
{
    assert_true(isnan(xyz[0]) && isnan(xyz[1]) && isnan(xyz[2]));
}

/* ---- init ---------------------------------------------------------------------------------- */

static void test_triangulate_init_essential_and_checks(void **state)
{
    (void)state;
    rigcal_triangulator_t tri = make_tri(1);
    /* E = [t]x R: x_r^T E x_l = 0 for the normalised images of any point. */
    rng_t rng = {0x5eed01};
    for (int k = 0; k < 100; ++k) {
        double p[3], ul[2], ur[2], xl[2], xr[2];
        random_point(p, ul, ur, &rng, &tri);
        assert_int_equal(rigcal_camera_unproject(xl, NULL, &tri.left, ul), RIGCAL_STATUS_OK);
        assert_int_equal(rigcal_camera_unproject(xr, NULL, &tri.right, ur), RIGCAL_STATUS_OK);
        const double hl[3] = {xl[0], xl[1], 1}, hr[3] = {xr[0], xr[1], 1};
        double res = 0;
        for (int i = 0; i < 3; ++i)
            for (int j = 0; j < 3; ++j)
                res += hr[i] * tri.essential[3 * i + j] * hl[j];
        assert_true(fabs(res) < 1e-10 * 120);
    }
    rigcal_rig_t rig = make_rig(0);
    assert_int_equal(rigcal_triangulator_init(NULL, &rig), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_triangulator_init(&tri, NULL), RIGCAL_STATUS_INVAL);
    /* A bad camera or pose is INVAL, a zero baseline DEGENERATE; `tri` is untouched. */
    rigcal_triangulator_t before = make_tri(1), after = before;
    rig.right.fy = -1;
    assert_int_equal(rigcal_triangulator_init(&after, &rig), RIGCAL_STATUS_INVAL);
    rig = make_rig(0);
    rig.rt_right_left[1] = NAN;
    assert_int_equal(rigcal_triangulator_init(&after, &rig), RIGCAL_STATUS_INVAL);
    rig = make_rig(0);
    rig.rt_right_left[3] = rig.rt_right_left[4] = rig.rt_right_left[5] = 0;
    assert_int_equal(rigcal_triangulator_init(&after, &rig), RIGCAL_STATUS_DEGENERATE);
    assert_memory_equal(&before, &after, sizeof before);
    /* A brown5 model whose coefficients are all zero takes the undistorted path. */
    rig = make_rig(0);
    rig.left.model = rig.right.model = RIGCAL_MODEL_BROWN5;
    assert_int_equal(rigcal_triangulator_init(&tri, &rig), RIGCAL_STATUS_OK);
    assert_int_equal(tri.distorted, 0);
}

/* ---- exact recovery -------------------------------------------------------------------------- */

/* Noise-free pixels give the point back for every method. Tolerances: pixels are exact to about
 * 1e-13 px and undistortion to about 1e-15 (normalised); depth error is that times
 * Z^2 / (baseline f), at most about 1e-11 mm here without distortion. 1e-8 mm (pinhole) and
 * 1e-6 mm (with distortion, whose undistortion is only promised to 1e-12) leave room for
 * rounding, and are still a million times below any method error. */
static void check_exact_recovery(int distorted, double tol_mm)
{
    rigcal_triangulator_t tri = make_tri(distorted);
    rng_t rng = {0xabc123u + (uint64_t)distorted};
    for (int m = 0; m < N_METHODS; ++m) {
        double worst = 0, worst_px = 0;
        for (int k = 0; k < 2000; ++k) {
            double p[3], ul[2], ur[2], xyz[3], err;
            random_point(p, ul, ur, &rng, &tri);
            assert_int_equal(rigcal_triangulate(xyz, &err, &tri, methods[m], ul, ur),
                             RIGCAL_STATUS_OK);
            const double d =
                sqrt((xyz[0] - p[0]) * (xyz[0] - p[0]) + (xyz[1] - p[1]) * (xyz[1] - p[1]) +
                     (xyz[2] - p[2]) * (xyz[2] - p[2]));
            worst = fmax(worst, d);
            worst_px = fmax(worst_px, err);
        }
        printf("  %s %s: worst 3-D error %.3g mm, worst reprojection %.3g px\n",
               distorted ? "distorted" : "pinhole", method_names[m], worst, worst_px);
        assert_true(worst < tol_mm);
        assert_true(worst_px < 1e-6);
    }
}

static void test_triangulate_exact_recovery_pinhole(void **state)
{
    (void)state;
    check_exact_recovery(0, 1e-8);
}

static void test_triangulate_exact_recovery_distorted(void **state)
{
    (void)state;
    check_exact_recovery(1, 1e-6);
}

/* The undistorted fast path (no Newton iteration, inline pinhole) gives what the general path
 * through rigcal_camera_unproject / rigcal_camera_project gives for the same cameras, to
 * rounding (the general path differs only in its order of operations). */
static void test_triangulate_fast_path_matches_general(void **state)
{
    (void)state;
    rigcal_triangulator_t fast = make_tri(0), general = fast;
    general.distorted = 1;
    rng_t rng = {0xfa57u};
    for (int m = 0; m < N_METHODS; ++m) {
        for (int k = 0; k < 500; ++k) {
            double p[3], ul[2], ur[2], xf[3], xg[3], ef, eg;
            random_point(p, ul, ur, &rng, &fast);
            ul[0] += rng_gauss(&rng);
            ur[1] += rng_gauss(&rng);
            assert_int_equal(rigcal_triangulate(xf, &ef, &fast, methods[m], ul, ur),
                             RIGCAL_STATUS_OK);
            assert_int_equal(rigcal_triangulate(xg, &eg, &general, methods[m], ul, ur),
                             RIGCAL_STATUS_OK);
            for (int j = 0; j < 3; ++j)
                assert_true(fabs(xf[j] - xg[j]) <= 1e-9 * p[2]);
            assert_true(fabs(ef - eg) <= 1e-9);
        }
    }
}

/* ---- optimal vs linear ----------------------------------------------------------------------- */

/* Over many noisy correspondences (Gaussian pixel noise, 0.1 to 3 px), OPTIMAL's reprojection
 * error never exceeds LINEAR's (or MIDPOINT's) beyond rounding, and it is smaller on average.
 * The slack 1e-9 px relative is rounding of errors of a pixel, not a margin. */
static void check_optimal_never_worse(int distorted)
{
    rigcal_triangulator_t tri = make_tri(distorted);
    rng_t rng = {0x0971a1u + (uint64_t)distorted};
    double sum[N_METHODS] = {0};
    int n = 0, worse = 0;
    double worst_excess = -INFINITY;
    for (int k = 0; k < 20000; ++k) {
        double p[3], ul[2], ur[2], xyz[3], err[N_METHODS];
        random_point(p, ul, ur, &rng, &tri);
        const double sigma = rng_uniform(&rng, 0.1, 3);
        ul[0] += sigma * rng_gauss(&rng);
        ul[1] += sigma * rng_gauss(&rng);
        ur[0] += sigma * rng_gauss(&rng);
        ur[1] += sigma * rng_gauss(&rng);
        int ok = 1;
        for (int m = 0; m < N_METHODS; ++m)
            ok &= rigcal_triangulate(xyz, &err[m], &tri, methods[m], ul, ur) == RIGCAL_STATUS_OK;
        if (!ok)
            continue; /* noise can push a far point behind the rig; all methods agree on most */
        ++n;
        for (int m = 0; m < N_METHODS; ++m)
            sum[m] += err[m];
        const double lin = err[0], opt = err[1], mid = err[2];
        worst_excess = fmax(worst_excess, (opt - fmin(lin, mid)) / fmin(lin, mid));
        if (opt > lin * (1 + 1e-9) || opt > mid * (1 + 1e-9))
            ++worse;
    }
    printf("  %s: %d correspondences, mean error linear %.6f optimal %.6f midpoint %.6f px, "
           "optimal worse in %d, largest relative excess %.3g\n",
           rig_names[distorted], n, sum[0] / n, sum[1] / n, sum[2] / n, worse, worst_excess);
    assert_true(n > 19000);
    assert_int_equal(worse, 0);
    assert_true(sum[1] < sum[0] && sum[1] < sum[2]);
}

static void test_triangulate_optimal_never_worse_pinhole(void **state)
{
    (void)state;
    check_optimal_never_worse(0);
}

static void test_triangulate_optimal_never_worse_distorted(void **state)
{
    (void)state;
    check_optimal_never_worse(1);
}

static void test_triangulate_optimal_never_worse_rectified(void **state)
{
    (void)state;
    check_optimal_never_worse(RECTIFIED);
}

/* ---- LINEAR is the DLT ------------------------------------------------------------------------
 */

/* The eigenvector of the smallest eigenvalue of a symmetric 4x4 matrix by cyclic Jacobi
 * rotations (Golub & Van Loan 8.5), the reference the fast solver is checked against. */
static void smallest_eigenvector(double v[4], double m[16])
{
    double q[16] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1};
    for (int sweep = 0; sweep < 50; ++sweep) {
        for (int p = 0; p < 3; ++p) {
            for (int r = p + 1; r < 4; ++r) {
                if (m[4 * p + r] == 0)
                    continue;
                const double theta = (m[4 * r + r] - m[4 * p + p]) / (2 * m[4 * p + r]);
                const double t = (theta >= 0 ? 1 : -1) / (fabs(theta) + sqrt(theta * theta + 1));
                const double c = 1 / sqrt(t * t + 1), sn = t * c;
                for (int k = 0; k < 4; ++k) { /* m <- m J */
                    const double a = m[4 * k + p], b = m[4 * k + r];
                    m[4 * k + p] = c * a - sn * b;
                    m[4 * k + r] = sn * a + c * b;
                }
                for (int k = 0; k < 4; ++k) { /* m <- J^T m */
                    const double a = m[4 * p + k], b = m[4 * r + k];
                    m[4 * p + k] = c * a - sn * b;
                    m[4 * r + k] = sn * a + c * b;
                }
                for (int k = 0; k < 4; ++k) {
                    const double a = q[4 * k + p], b = q[4 * k + r];
                    q[4 * k + p] = c * a - sn * b;
                    q[4 * k + r] = sn * a + c * b;
                }
            }
        }
    }
    int best = 0;
    for (int i = 1; i < 4; ++i) {
        if (m[5 * i] < m[5 * best])
            best = i;
    }
    for (int i = 0; i < 4; ++i)
        v[i] = q[4 * i + best];
}

/* LINEAR returns the DLT solution: the smallest right singular vector of the 4x4 system (rows
 * x P3 - P1, y P3 - P2 of P_l = [I | 0], P_r = [R | t/|t|]), here the smallest eigenvector of
 * A^T A by Jacobi, for noise from 0.1 to 20 px. Agreement to 1e-9 relative: the reference
 * squares the condition number (A^T A), the solver does not, so this bounds the reference's
 * rounding, not a method error. */
static void test_triangulate_linear_is_dlt(void **state)
{
    (void)state;
    for (int distorted = 0; distorted < 2; ++distorted) {
        rigcal_triangulator_t tri = make_tri(distorted);
        rng_t rng = {0xd17u + (uint64_t)distorted};
        const double *r = tri.rotation, *tm = tri.rt_right_left + 3;
        const double b = sqrt(tm[0] * tm[0] + tm[1] * tm[1] + tm[2] * tm[2]);
        const double t[3] = {tm[0] / b, tm[1] / b, tm[2] / b};
        double worst = 0;
        for (int k = 0; k < 2000; ++k) {
            double p[3], ul[2], ur[2], xl[2], xr[2], xyz[3];
            random_point(p, ul, ur, &rng, &tri);
            const double sigma = exp(rng_uniform(&rng, log(0.1), log(20)));
            for (int j = 0; j < 2; ++j) {
                ul[j] += sigma * rng_gauss(&rng);
                ur[j] += sigma * rng_gauss(&rng);
            }
            if (rigcal_triangulate(xyz, NULL, &tri, RIGCAL_TRIANGULATE_LINEAR, ul, ur) !=
                RIGCAL_STATUS_OK)
                continue;
            assert_int_equal(rigcal_camera_unproject(xl, NULL, &tri.left, ul), RIGCAL_STATUS_OK);
            assert_int_equal(rigcal_camera_unproject(xr, NULL, &tri.right, ur), RIGCAL_STATUS_OK);
            double a[16] = {-1, 0, xl[0], 0, 0, -1, xl[1], 0};
            for (int j = 0; j < 3; ++j) {
                a[8 + j] = xr[0] * r[6 + j] - r[j];
                a[12 + j] = xr[1] * r[6 + j] - r[3 + j];
            }
            a[11] = xr[0] * t[2] - t[0];
            a[15] = xr[1] * t[2] - t[1];
            double m[16], v[4];
            for (int i = 0; i < 4; ++i)
                for (int j = 0; j < 4; ++j) {
                    m[4 * i + j] = 0;
                    for (int l = 0; l < 4; ++l)
                        m[4 * i + j] += a[4 * l + i] * a[4 * l + j];
                }
            smallest_eigenvector(v, m);
            double d = 0, n = 0;
            for (int j = 0; j < 3; ++j) {
                const double ref = v[j] / v[3] * b;
                d += (xyz[j] - ref) * (xyz[j] - ref);
                n += ref * ref;
            }
            worst = fmax(worst, sqrt(d / n));
        }
        printf("  %s: largest relative difference from the Jacobi DLT %.3g\n", rig_names[distorted],
               worst);
        assert_true(worst < 1e-9);
    }
}

/* ---- OPTIMAL is the least-squares optimum ------------------------------------------------------
 */

/* Sum of squared pixel errors of left-frame point `p` through the full models, with its gradient
 * `g` and Gauss-Newton matrix `h` (3x3), or -1 if it does not project. */
static double pixel_cost(double g[3], double h[9], const rigcal_triangulator_t *tri,
                         const double p[3], const double ul[2], const double ur[2])
{
    double rot[9], pr[3], uv[2], jl[6], jr[6], dpr[9];
    rigcal_rotation_from_rvec(rot, NULL, tri->rt_right_left);
    rigcal_pose_transform(pr, NULL, dpr, tri->rt_right_left, p);
    double cost = 0;
    memset(g, 0, 3 * sizeof *g);
    memset(h, 0, 9 * sizeof *h);
    for (int cam = 0; cam < 2; ++cam) {
        const rigcal_camera_t *c = cam ? &tri->right : &tri->left;
        double *j = cam ? jr : jl;
        if (rigcal_camera_project(uv, j, NULL, c, cam ? pr : p) != RIGCAL_STATUS_OK)
            return -1;
        if (cam) { /* d uv / d p = d uv / d pr * R */
            double t[6];
            for (int r = 0; r < 2; ++r)
                for (int k = 0; k < 3; ++k)
                    t[3 * r + k] =
                        j[3 * r] * dpr[k] + j[3 * r + 1] * dpr[3 + k] + j[3 * r + 2] * dpr[6 + k];
            memcpy(j, t, sizeof t);
        }
        const double *obs = cam ? ur : ul;
        const double e[2] = {uv[0] - obs[0], uv[1] - obs[1]};
        cost += e[0] * e[0] + e[1] * e[1];
        for (int a = 0; a < 3; ++a) {
            g[a] += j[a] * e[0] + j[3 + a] * e[1];
            for (int b = 0; b < 3; ++b)
                h[3 * a + b] += j[a] * j[b] + j[3 + a] * j[3 + b];
        }
    }
    return cost;
}

/* Solves the 3x3 system h x = g by Cramer's rule. */
static void solve3(double x[3], const double h[9], const double g[3])
{
    const double det = h[0] * (h[4] * h[8] - h[5] * h[7]) - h[1] * (h[3] * h[8] - h[5] * h[6]) +
                       h[2] * (h[3] * h[7] - h[4] * h[6]);
    for (int c = 0; c < 3; ++c) {
        double m[9];
        memcpy(m, h, sizeof m);
        for (int r = 0; r < 3; ++r)
            m[3 * r + c] = g[r];
        x[c] = (m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6]) +
                m[2] * (m[3] * m[7] - m[4] * m[6])) /
               det;
    }
}

/* OPTIMAL's reprojection error is the minimum of the pixel error over all points: Gauss-Newton
 * through the full models, started from it, lowers it by at most 1e-8 relative (1e-8 px on a
 * pixel of error), with and without distortion. Without the final Gauss-Newton step of the
 * distorted case, niter2 in the measured pixels' metric alone stays up to about 1e-5 above. */
static void check_optimal_is_optimum(int distorted, double tol)
{
    rigcal_triangulator_t tri = make_tri(distorted);
    rng_t rng = {0x0b7u + (uint64_t)distorted};
    double worst = 0;
    int n = 0;
    for (int k = 0; k < 2000; ++k) {
        double p[3], ul[2], ur[2], xyz[3], err;
        random_point(p, ul, ur, &rng, &tri);
        const double sigma = rng_uniform(&rng, 0.1, 3);
        for (int j = 0; j < 2; ++j) {
            ul[j] += sigma * rng_gauss(&rng);
            ur[j] += sigma * rng_gauss(&rng);
        }
        if (rigcal_triangulate(xyz, &err, &tri, RIGCAL_TRIANGULATE_OPTIMAL, ul, ur) !=
            RIGCAL_STATUS_OK)
            continue;
        double q[3] = {xyz[0], xyz[1], xyz[2]}, g[3], h[9], best = INFINITY;
        for (int it = 0; it < 20; ++it) {
            const double cost = pixel_cost(g, h, &tri, q, ul, ur);
            if (cost < 0)
                break;
            best = fmin(best, cost);
            double step[3];
            solve3(step, h, g);
            for (int j = 0; j < 3; ++j)
                q[j] -= step[j];
        }
        const double min_err = sqrt(0.5 * best);
        worst = fmax(worst, (err - min_err) / min_err);
        ++n;
    }
    printf("  %s: %d points, OPTIMAL's error above the Gauss-Newton minimum by at most %.3g "
           "relative\n",
           rig_names[distorted], n, worst);
    assert_true(n > 1900);
    assert_true(worst <= tol);
}

static void test_triangulate_optimal_is_optimum_pinhole(void **state)
{
    (void)state;
    check_optimal_is_optimum(0, 1e-8);
}

static void test_triangulate_optimal_is_optimum_distorted(void **state)
{
    (void)state;
    check_optimal_is_optimum(1, 1e-8);
}

/* ---- degenerate and bad input ---------------------------------------------------------------- */

/* Every method refuses the correspondence as DEGENERATE, with NaNs out. */
static void assert_degenerate_every_method(const rigcal_triangulator_t *tri, const double ul[2],
                                           const double ur[2])
{
    for (int m = 0; m < N_METHODS; ++m) {
        double xyz[3], err = 0;
        assert_int_equal(rigcal_triangulate(xyz, &err, tri, methods[m], ul, ur),
                         RIGCAL_STATUS_DEGENERATE);
        assert_nan3(xyz);
        assert_true(isnan(err));
    }
}

static void test_triangulate_parallel_rays_degenerate(void **state)
{
    (void)state;
    for (int distorted = 0; distorted < 2; ++distorted) {
        rigcal_triangulator_t tri = make_tri(distorted);
        const double dir[3] = {0.1, -0.05, 1};
        double ul[2], ur[2];
        direction_pixels(ul, ur, &tri, dir);
        assert_degenerate_every_method(&tri, ul, ur);
    }
}

/* A point behind the rig: its pixels are those of the mirrored rays; every method finds the
 * intersection behind the cameras and refuses it. Also a point in front of the left camera but
 * behind the right one. */
static void test_triangulate_point_behind_degenerate(void **state)
{
    (void)state;
    rigcal_triangulator_t tri = make_tri(0);
    const double behind[2][3] = {{150, -80, -1200}, {-100, 10, 1}};
    for (int c = 0; c < 2; ++c) {
        double pr[3], xl[2], xr[2], ul[2], ur[2];
        rigcal_pose_transform(pr, NULL, NULL, tri.rt_right_left, behind[c]);
        assert_true(pr[2] < 0);
        xl[0] = behind[c][0] / behind[c][2];
        xl[1] = behind[c][1] / behind[c][2];
        xr[0] = pr[0] / pr[2];
        xr[1] = pr[1] / pr[2];
        rigcal_camera_pinhole(ul, &tri.left, xl);
        rigcal_camera_pinhole(ur, &tri.right, xr);
        assert_degenerate_every_method(&tri, ul, ur);
    }
}

static void test_triangulate_bad_input(void **state)
{
    (void)state;
    rigcal_triangulator_t tri = make_tri(1);
    const double ul[2] = {600, 500}, ur[2] = {500, 500};
    double xyz[3], err;
    const double bad[] = {NAN, INFINITY, -INFINITY};
    for (int m = 0; m < N_METHODS; ++m) {
        for (int b = 0; b < 3; ++b) {
            for (int i = 0; i < 4; ++i) {
                double l[2] = {ul[0], ul[1]}, r[2] = {ur[0], ur[1]};
                (i < 2 ? l : r)[i % 2] = bad[b];
                err = 0;
                assert_int_equal(rigcal_triangulate(xyz, &err, &tri, methods[m], l, r),
                                 RIGCAL_STATUS_INVAL);
                assert_nan3(xyz);
                assert_true(isnan(err));
            }
        }
        assert_int_equal(rigcal_triangulate(NULL, &err, &tri, methods[m], ul, ur),
                         RIGCAL_STATUS_INVAL);
        assert_int_equal(rigcal_triangulate(xyz, &err, NULL, methods[m], ul, ur),
                         RIGCAL_STATUS_INVAL);
        assert_int_equal(rigcal_triangulate(xyz, &err, &tri, methods[m], NULL, ur),
                         RIGCAL_STATUS_INVAL);
        assert_int_equal(rigcal_triangulate(xyz, &err, &tri, methods[m], ul, NULL),
                         RIGCAL_STATUS_INVAL);
        /* A pixel beyond the lens model's fold-over cannot be undistorted, in either image. */
        const double far[2] = {3000, 478.25};
        double n[2];
        assert_int_equal(rigcal_camera_unproject(n, NULL, &tri.left, far),
                         RIGCAL_STATUS_NOCONVERGE);
        err = 0;
        assert_int_equal(rigcal_triangulate(xyz, &err, &tri, methods[m], far, ur),
                         RIGCAL_STATUS_NOCONVERGE);
        assert_nan3(xyz);
        assert_true(isnan(err));
        rigcal_rig_t rig = make_rig(1);
        rig.right = rig.left;
        rigcal_triangulator_t tri2;
        assert_int_equal(rigcal_triangulator_init(&tri2, &rig), RIGCAL_STATUS_OK);
        assert_int_equal(rigcal_triangulate(xyz, NULL, &tri2, methods[m], ul, far),
                         RIGCAL_STATUS_NOCONVERGE);
        assert_nan3(xyz);
    }
    assert_int_equal(rigcal_triangulate(xyz, &err, &tri, (rigcal_triangulate_method_t)3, ul, ur),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_triangulate(xyz, &err, &tri, (rigcal_triangulate_method_t)-1, ul, ur),
                     RIGCAL_STATUS_INVAL);
    /* The error is optional. */
    assert_int_equal(rigcal_triangulate(xyz, NULL, &tri, RIGCAL_TRIANGULATE_OPTIMAL, ul, ur),
                     RIGCAL_STATUS_OK);
}

/* ---- batch ----------------------------------------------------------------------------------- */

/* Runs the batch over `n` pairs into `xb`, `eb` and checks that it gives one call per point's
 * bits (failures' NaNs included) and counts the failures; returns that count. */
static size_t batch_check_bits(double (*xb)[3], double *eb, const rigcal_triangulator_t *tri,
                               rigcal_triangulate_method_t method, const double (*ul)[2],
                               const double (*ur)[2], int n)
{
    double(*xs)[3] = malloc((size_t)n * sizeof *xs);
    double *es = malloc((size_t)n * sizeof *es);
    assert_non_null(xs);
    assert_non_null(es);
    size_t failed = 12345, expect_failed = 0;
    for (int i = 0; i < n; ++i)
        expect_failed +=
            rigcal_triangulate(xs[i], &es[i], tri, method, ul[i], ur[i]) != RIGCAL_STATUS_OK;
    assert_int_equal(rigcal_triangulate_batch(&xb[0][0], eb, &failed, tri, method, &ul[0][0],
                                              &ur[0][0], (size_t)n),
                     RIGCAL_STATUS_OK);
    assert_int_equal(failed, expect_failed);
    assert_memory_equal(xb, xs, (size_t)n * sizeof *xs);
    assert_memory_equal(eb, es, (size_t)n * sizeof *es);
    free(xs);
    free(es);
    return failed;
}

#define BATCH_N 500

/* The batch gives the same bits as one call per point, failures (NaNs) included, and counts
 * them. */
static void test_triangulate_batch_equals_single(void **state)
{
    (void)state;
    static double ul[BATCH_N][2], ur[BATCH_N][2], xb[BATCH_N][3], eb[BATCH_N], xn[BATCH_N][3];
    /* 0: pinhole; 1: lenses with decentring terms; 2: radial-only lenses (the batch undistorts
     * these by blocks). */
    for (int distorted = 0; distorted < 3; ++distorted) {
        rigcal_triangulator_t tri = make_tri(distorted == 1);
        if (distorted == 2) {
            rigcal_rig_t rig = make_rig(1);
            rig.left.dist[2] = rig.left.dist[3] = rig.right.dist[2] = rig.right.dist[3] = 0;
            assert_int_equal(rigcal_triangulator_init(&tri, &rig), RIGCAL_STATUS_OK);
        }
        rng_t rng = {0xba7c4u + (uint64_t)distorted};
        for (int i = 0; i < BATCH_N; ++i) {
            double p[3];
            random_point(p, ul[i], ur[i], &rng, &tri);
            for (int j = 0; j < 2; ++j) {
                ul[i][j] += rng_gauss(&rng);
                ur[i][j] += rng_gauss(&rng);
            }
        }
        /* Failures of each kind: non-finite, parallel rays, beyond the lens's fold (distorted). */
        ul[7][0] = NAN;
        ur[19][1] = INFINITY;
        const double dir[3] = {-0.2, 0.15, 1};
        direction_pixels(ul[23], ur[23], &tri, dir);
        ul[31][0] = 3000;
        ul[31][1] = 478.25;
        for (int m = 0; m < N_METHODS; ++m) {
            assert_true(batch_check_bits(xb, eb, &tri, methods[m], (const double(*)[2])ul,
                                         (const double(*)[2])ur, BATCH_N) >= 2);
            /* Without errors or a failure count: the same points. */
            assert_int_equal(rigcal_triangulate_batch(&xn[0][0], NULL, NULL, &tri, methods[m],
                                                      &ul[0][0], &ur[0][0], BATCH_N),
                             RIGCAL_STATUS_OK);
            assert_memory_equal(xn, xb, sizeof xn);
        }
        assert_true(isnan(xb[7][0]) && isnan(xb[19][2]) && isnan(eb[7]));
    }
    rigcal_triangulator_t tri = make_tri(0);
    size_t failed = 9;
    double x[3], e;
    const double l[2] = {1, 2}, r[2] = {3, 4};
    assert_int_equal(rigcal_triangulate_batch(NULL, NULL, &failed, &tri, RIGCAL_TRIANGULATE_LINEAR,
                                              NULL, NULL, 0),
                     RIGCAL_STATUS_OK);
    assert_int_equal(failed, 0);
    assert_int_equal(
        rigcal_triangulate_batch(NULL, &e, NULL, &tri, RIGCAL_TRIANGULATE_LINEAR, l, r, 1),
        RIGCAL_STATUS_INVAL);
    assert_int_equal(
        rigcal_triangulate_batch(x, &e, NULL, &tri, RIGCAL_TRIANGULATE_LINEAR, NULL, r, 1),
        RIGCAL_STATUS_INVAL);
    assert_int_equal(
        rigcal_triangulate_batch(x, &e, NULL, &tri, RIGCAL_TRIANGULATE_LINEAR, l, NULL, 1),
        RIGCAL_STATUS_INVAL);
    assert_int_equal(
        rigcal_triangulate_batch(x, &e, NULL, NULL, RIGCAL_TRIANGULATE_LINEAR, l, r, 1),
        RIGCAL_STATUS_INVAL);
    assert_int_equal(
        rigcal_triangulate_batch(x, &e, NULL, &tri, (rigcal_triangulate_method_t)7, l, r, 1),
        RIGCAL_STATUS_INVAL);
}

/* Every lens model through the batch's undistortion blocks, with points at the image corners where
 * the distortion is strongest: strong barrel radial-only brown5 (its Halley block), brown5 with
 * large decentring terms and a wide-angle rational8 (the Newton block from the series start).
 * The right camera's pixel may lie off its image (up to 300 px, where its lens still inverts).
 * The batch gives one call per point's bits, and without noise every method recovers the point
 * (so the blocks are right, not merely consistent). */
static void test_triangulate_batch_every_model_corners(void **state)
{
    (void)state;
    enum { N = 403 };
    static double ul[N][2], ur[N][2], truth[N][3], xb[N][3], eb[N];
    static const double lenses[3][8] = {
        {-0.38, 0.16, 0, 0, -0.03},
        {-0.27, 0.09, 0.004, -0.003, -0.01},
        {0.3, -0.05, 0.002, -0.0015, 0.004, 0.62, -0.09, 0.02},
    };
    for (int lens = 0; lens < 3; ++lens) {
        rigcal_rig_t rig = make_rig(1);
        const rigcal_model_t model = lens == 2 ? RIGCAL_MODEL_RATIONAL8 : RIGCAL_MODEL_BROWN5;
        rig.left.model = rig.right.model = model;
        memcpy(rig.left.dist, lenses[lens], sizeof lenses[lens]);
        memcpy(rig.right.dist, lenses[lens], sizeof lenses[lens]);
        rig.right.dist[0] *= 0.9;
        rig.right.dist[2] = -rig.right.dist[2];
        rigcal_triangulator_t tri;
        assert_int_equal(rigcal_triangulator_init(&tri, &rig), RIGCAL_STATUS_OK);
        rng_t rng = {0xc0e7u + (uint64_t)lens};
        for (int i = 0; i < N; ++i) {
            /* A left pixel within 60 px of a corner, its ray out to 0.4-3 m. */
            for (int tries = 0;; ++tries) {
                if (tries == 10000)
                    fail_msg("lens %d: no corner point %d seen by the right camera", lens, i);
                const double u = rng_uniform(&rng, 0, 60), v = rng_uniform(&rng, 0, 60);
                const double uv[2] = {i % 2 ? W - 1 - u : u, (i / 2) % 2 ? H - 1 - v : v};
                double x[2], pr[3], xr[2];
                assert_int_equal(rigcal_camera_unproject(x, NULL, &tri.left, uv), RIGCAL_STATUS_OK);
                const double z = rng_uniform(&rng, 400, 3000);
                const double p[3] = {x[0] * z, x[1] * z, z};
                rigcal_pose_transform(pr, NULL, NULL, tri.rt_right_left, p);
                if (rigcal_camera_project(ul[i], NULL, NULL, &tri.left, p) != RIGCAL_STATUS_OK ||
                    rigcal_camera_project(ur[i], NULL, NULL, &tri.right, pr) != RIGCAL_STATUS_OK ||
                    !(ur[i][0] > -300 && ur[i][0] < W + 300 && ur[i][1] > -300 &&
                      ur[i][1] < H + 300) ||
                    rigcal_camera_unproject(xr, NULL, &tri.right, ur[i]) != RIGCAL_STATUS_OK)
                    continue;
                memcpy(truth[i], p, sizeof p);
                break;
            }
        }
        for (int noisy = 0; noisy < 2; ++noisy) {
            for (int m = 0; m < N_METHODS; ++m) {
                const size_t failed = batch_check_bits(xb, eb, &tri, methods[m],
                                                       (const double(*)[2])ul,
                                                       (const double(*)[2])ur, N);
                if (noisy)
                    continue;
                /* Noise-free: the point to 1e-6 relative, the reprojection error below 1e-6 px. */
                double worst = 0, worst_px = 0;
                for (int i = 0; i < N; ++i) {
                    const double d = sqrt((xb[i][0] - truth[i][0]) * (xb[i][0] - truth[i][0]) +
                                          (xb[i][1] - truth[i][1]) * (xb[i][1] - truth[i][1]) +
                                          (xb[i][2] - truth[i][2]) * (xb[i][2] - truth[i][2]));
                    worst = fmax(worst, d / truth[i][2]);
                    worst_px = fmax(worst_px, eb[i]);
                }
                if (!(worst < 1e-6 && worst_px < 1e-6))
                    fail_msg("lens %d %s: relative 3-D error %.3g, reprojection %.3g px", lens,
                             method_names[m], worst, worst_px);
                assert_int_equal(failed, 0);
            }
            for (int i = 0; i < N; ++i) {
                for (int j = 0; j < 2; ++j) {
                    ul[i][j] += 0.5 * rng_gauss(&rng);
                    ur[i][j] += 0.5 * rng_gauss(&rng);
                }
            }
        }
    }
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_triangulate_init_essential_and_checks),
        cmocka_unit_test(test_triangulate_exact_recovery_pinhole),
        cmocka_unit_test(test_triangulate_exact_recovery_distorted),
        cmocka_unit_test(test_triangulate_fast_path_matches_general),
        cmocka_unit_test(test_triangulate_optimal_never_worse_pinhole),
        cmocka_unit_test(test_triangulate_optimal_never_worse_distorted),
        cmocka_unit_test(test_triangulate_optimal_never_worse_rectified),
        cmocka_unit_test(test_triangulate_linear_is_dlt),
        cmocka_unit_test(test_triangulate_optimal_is_optimum_pinhole),
        cmocka_unit_test(test_triangulate_optimal_is_optimum_distorted),
        cmocka_unit_test(test_triangulate_parallel_rays_degenerate),
        cmocka_unit_test(test_triangulate_point_behind_degenerate),
        cmocka_unit_test(test_triangulate_bad_input),
        cmocka_unit_test(test_triangulate_batch_equals_single),
        cmocka_unit_test(test_triangulate_batch_every_model_corners),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
