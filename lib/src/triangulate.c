/* SPDX-License-Identifier: MIT */
/* Onboard triangulation: undistortion, linear (DLT), optimal (Lindstrom niter2) and midpoint. */
#include "rigcal/triangulate.h"

#include <math.h>
#include <string.h>

#include "camera_internal.h"

/* Rays closer to parallel than this (sine of the angle between them) meet, if at all, beyond
 * 1e9 baselines: no depth can be told there, so the point is DEGENERATE. */
#define PARALLEL_SIN 1e-9

/* A baseline this short (target units) is zero: the two cameras see along the same rays. */
#define MIN_BASELINE 1e-12

/* Inverse iteration for the DLT's smallest singular vector stops when the unit vector is
 * estimated to be within this of its limit, or after this many steps (each shrinks the other
 * components by (s4/s3)^2). */
#define DLT_TOL 1e-15
#define DLT_MAX_STEPS 64

static int all_finite(const double *v, int n)
{
    for (int i = 0; i < n; ++i) {
        if (!isfinite(v[i]))
            return 0;
    }
    return 1;
}

rigcal_status_t rigcal_triangulator_init(rigcal_triangulator_t *tri, const rigcal_rig_t *rig)
{
    if (!tri || !rig)
        return RIGCAL_STATUS_INVAL;
    if (rigcal_camera_check(&rig->left) != RIGCAL_STATUS_OK ||
        rigcal_camera_check(&rig->right) != RIGCAL_STATUS_OK || !all_finite(rig->rt_right_left, 6))
        return RIGCAL_STATUS_INVAL;
    const double *t = rig->rt_right_left + 3;
    if (!(sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]) > MIN_BASELINE))
        return RIGCAL_STATUS_DEGENERATE;
    rigcal_triangulator_t out;
    memset(&out, 0, sizeof out);
    out.left = rig->left;
    out.right = rig->right;
    memcpy(out.rt_right_left, rig->rt_right_left, sizeof out.rt_right_left);
    rigcal_rotation_from_rvec(out.rotation, NULL, rig->rt_right_left);
    /* E = [t]x R, so that x_r^T E x_l = 0 for normalised homogeneous points (t in target units,
     * like OpenCV's stereoCalibrate E). */
    const double *r = out.rotation;
    for (int j = 0; j < 3; ++j) {
        out.essential[0 + j] = -t[2] * r[3 + j] + t[1] * r[6 + j];
        out.essential[3 + j] = t[2] * r[0 + j] - t[0] * r[6 + j];
        out.essential[6 + j] = -t[1] * r[0 + j] + t[0] * r[3 + j];
    }
    for (int i = 0; i < 8; ++i)
        out.distorted |= rig->left.dist[i] != 0.0 || rig->right.dist[i] != 0.0;
    *tri = out;
    return RIGCAL_STATUS_OK;
}

/* Inline every call in the function (where the compiler can): the batch's per-point helpers. */
#if defined(__GNUC__)
#define FLATTEN __attribute__((flatten))
#else
#define FLATTEN
#endif

/* ---- Small vector helpers -------------------------------------------------------------------- */

static double dot3(const double a[3], const double b[3])
{
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
}

static void cross3(double out[3], const double a[3], const double b[3])
{
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}

/* out = R^T v */
static void mul_rt(double out[3], const double r[9], const double v[3])
{
    out[0] = r[0] * v[0] + r[3] * v[1] + r[6] * v[2];
    out[1] = r[1] * v[0] + r[4] * v[1] + r[7] * v[2];
    out[2] = r[2] * v[0] + r[5] * v[1] + r[8] * v[2];
}

/* out = R v */
static void mul_r(double out[3], const double r[9], const double v[3])
{
    out[0] = r[0] * v[0] + r[1] * v[1] + r[2] * v[2];
    out[1] = r[3] * v[0] + r[4] * v[1] + r[5] * v[2];
    out[2] = r[6] * v[0] + r[7] * v[1] + r[8] * v[2];
}

/* out = R v + t */
static void transform(double out[3], const double r[9], const double t[3], const double v[3])
{
    out[0] = r[0] * v[0] + r[1] * v[1] + r[2] * v[2] + t[0];
    out[1] = r[3] * v[0] + r[4] * v[1] + r[5] * v[2] + t[1];
    out[2] = r[6] * v[0] + r[7] * v[1] + r[8] * v[2] + t[2];
}

static double max_abs4(const double v[4])
{
    const double a = fabs(v[0]) > fabs(v[1]) ? fabs(v[0]) : fabs(v[1]);
    const double b = fabs(v[2]) > fabs(v[3]) ? fabs(v[2]) : fabs(v[3]);
    return a > b ? a : b;
}

/* ---- What every point of a call needs, derived once per call from the triangulator ---------- */

typedef struct {
    const rigcal_triangulator_t *tri;
    double baseline;  /* |t| */
    double t_unit[3]; /* t / |t| */
} rig_consts_t;

static void rig_consts_init(rig_consts_t *rc, const rigcal_triangulator_t *tri)
{
    const double *tm = tri->rt_right_left + 3;
    rc->tri = tri;
    rc->baseline = sqrt(dot3(tm, tm));
    const double ib = 1 / rc->baseline;
    for (int i = 0; i < 3; ++i)
        rc->t_unit[i] = tm[i] * ib;
}

/* ---- Pixels to normalised coordinates and back ----------------------------------------------- */

/* Normalised undistorted coordinates of a pixel and, if `d_uv` is not NULL, their derivative with
 * respect to the pixel (row-major 2x2). Without distortion the pinhole is inverted here, the
 * same arithmetic as rigcal_camera_unproject, without its checks and Newton iteration. */
static rigcal_status_t normalise(double xy[2], double d_uv[4], const rigcal_camera_t *c,
                                 int distorted, const double uv[2])
{
    if (distorted)
        return camera_unproject_checked(xy, d_uv, c, uv);
    xy[1] = (uv[1] - c->cy) / c->fy;
    xy[0] = (uv[0] - c->cx - c->skew * xy[1]) / c->fx;
    if (d_uv) {
        d_uv[0] = 1 / c->fx;
        d_uv[1] = -c->skew / (c->fx * c->fy);
        d_uv[2] = 0;
        d_uv[3] = 1 / c->fy;
    }
    return RIGCAL_STATUS_OK;
}

/* Squared pixel distance between `uv` and the projection of camera-frame point `p` (Z > 0). */
static rigcal_status_t reprojection_sq(double *err2, const rigcal_camera_t *c, int distorted,
                                       const double p[3], const double uv[2])
{
    double q[2];
    if (distorted) {
        rigcal_status_t st = camera_project_checked(q, NULL, NULL, c, p);
        if (st != RIGCAL_STATUS_OK)
            return st;
    } else {
        const double n[2] = {p[0] / p[2], p[1] / p[2]};
        rigcal_camera_pinhole(q, c, n);
    }
    const double du = q[0] - uv[0], dv = q[1] - uv[1];
    *err2 = du * du + dv * dv;
    return isfinite(*err2) ? RIGCAL_STATUS_OK : RIGCAL_STATUS_DEGENERATE;
}

/* Nonzero when rays along d1 and d2 are parallel to within PARALLEL_SIN. */
static int rays_parallel(const double d1[3], const double d2[3])
{
    double c[3];
    cross3(c, d1, d2);
    return !(dot3(c, c) > PARALLEL_SIN * PARALLEL_SIN * dot3(d1, d1) * dot3(d2, d2));
}

/* ---- LINEAR: the DLT system's smallest singular vector ----------------------------------------
 * A (4x4) holds the rows x1 P1_3 - P1_1, y1 P1_3 - P1_2, x2 P2_3 - P2_1, y2 P2_3 - P2_2 of
 * P1 = [I | 0], P2 = [R | t/|t|] (Hartley & Zisserman, 12.2), the fourth homogeneous coordinate
 * in baseline units so the system's conditioning does not depend on the target's units. The
 * smallest right singular vector of A is the dominant eigenvector of (A^T A)^-1 = C C^T / det^2,
 * C = adj(A). For exact data A is singular and every column of C is that vector (C = sigma1
 * sigma2 sigma3 v4 u4^T); with noise a column carries the other vectors at relative size
 * sigma4/sigma_i, and each inverse-iteration step v <- C C^T v shrinks them by (sigma4/sigma_i)^2,
 * so a few steps reach rounding level. No square roots of A^T A's eigenvalues, no SVD sweeps. */
/* The inverse iteration's state for one correspondence. */
typedef struct {
    double cm[16];      /* C = adj(A), row-major */
    double v0[4], v[4]; /* C's largest column as it is, and scaled to a largest component of 1 */
    double last_change;
    int raw_start;
} dlt_t;

/* Builds A's adjugate and the start; DEGENERATE when A has rank 2 or less. */
static rigcal_status_t dlt_setup(dlt_t *s, const rig_consts_t *rc, const double x1[2],
                                 const double x2[2])
{
    const double *r = rc->tri->rotation, *t = rc->t_unit;
    /* Rows 0 and 1 are (-1, 0, x1, 0) and (0, -1, y1, 0); rows 2 and 3 follow. The adjugate is
     * Eberly's Laplace expansion by 2x2 minors ("The Laplace Expansion Theorem", Geometric Tools,
     * 2008); rows 0 and 1's minors are 1, -y1, 0, x1, 0, 0. */
    double a2[4], a3[4];
    for (int j = 0; j < 3; ++j) {
        a2[j] = x2[0] * r[6 + j] - r[j];
        a3[j] = x2[1] * r[6 + j] - r[3 + j];
    }
    a2[3] = x2[0] * t[2] - t[0];
    a3[3] = x2[1] * t[2] - t[1];
    const double c5 = a2[2] * a3[3] - a3[2] * a2[3];
    const double c4 = a2[1] * a3[3] - a3[1] * a2[3];
    const double c3 = a2[1] * a3[2] - a3[1] * a2[2];
    const double c2 = a2[0] * a3[3] - a3[0] * a2[3];
    const double c1 = a2[0] * a3[2] - a3[0] * a2[2];
    const double c0 = a2[0] * a3[1] - a3[0] * a2[1];
    /* C = adj(A), row-major: Eberly's cofactors with a00 = a11 = -1, a02 = x1, a12 = y1 and the
     * other entries of rows 0 and 1 zero. */
    const double x = x1[0], y = x1[1];
    /* clang-format off */
    const double cm[16] = {
        -c5 - y * c4, x * c4,       a3[3] * x,                      -a2[3] * x,
        y * c2,       -c5 - x * c2, a3[3] * y,                      -a2[3] * y,
        c2,           c4,           a3[3],                          -a2[3],
        -c1 - y * c0, -c3 + x * c0, -a3[0] * x - a3[1] * y - a3[2], a2[0] * x + a2[1] * y + a2[2],
    };
    /* clang-format on */
    memcpy(s->cm, cm, sizeof cm);
    /* Start from C's largest column. */
    int best = 0;
    double best_n2 = -1;
    for (int j = 0; j < 4; ++j) {
        const double n2 =
            cm[j] * cm[j] + cm[4 + j] * cm[4 + j] + cm[8 + j] * cm[8 + j] + cm[12 + j] * cm[12 + j];
        if (n2 > best_n2) {
            best_n2 = n2;
            best = j;
        }
    }
    if (!(best_n2 > 0) || !isfinite(best_n2))
        return RIGCAL_STATUS_DEGENERATE; /* A of rank 2 or less: no unique solution */
    /* The vectors are scaled to a largest component of 1 (one division, no square root); the
     * direction, all that is sought, is the same. */
    /* The first step multiplies the column as it is, so that its scaling is not on the way to
     * the step, when C C^T times it (about |C|^3) can neither overflow nor underflow. */
    s->raw_start = best_n2 > 1e-200 && best_n2 < 1e200;
    for (int i = 0; i < 4; ++i)
        s->v0[i] = cm[4 * i + best];
    const double inv = 1 / max_abs4(s->v0);
    for (int i = 0; i < 4; ++i)
        s->v[i] = s->v0[i] * inv;
    s->last_change = 1;
    return RIGCAL_STATUS_OK;
}

/* Inverse-iteration step `step`; returns nonzero when the iteration is done. */
static inline int dlt_step(dlt_t *st, int step)
{
    const double *cm = st->cm, *s = step == 0 && st->raw_start ? st->v0 : st->v;
    double w[4], u[4];
    for (int j = 0; j < 4; ++j)
        w[j] = cm[j] * s[0] + cm[4 + j] * s[1] + cm[8 + j] * s[2] + cm[12 + j] * s[3];
    for (int i = 0; i < 4; ++i)
        u[i] = cm[4 * i] * w[0] + cm[4 * i + 1] * w[1] + cm[4 * i + 2] * w[2] +
               cm[4 * i + 3] * w[3];
    const double m = max_abs4(u);
    if (!(m > 0) || !isfinite(m))
        return 1;
    const double inv = 1 / m;
    /* The eigenvector's sign is free; C C^T is positive semi-definite, so u keeps v's. */
    double change = 0;
    for (int i = 0; i < 4; ++i) {
        u[i] *= inv;
        const double d = fabs(u[i] - st->v[i]);
        change = d > change ? d : change;
        st->v[i] = u[i];
    }
    /* Each step shrinks the error by about the same factor, change / last_change, so what is
     * left after this one is about change^2 / last_change: stop when that (or the step itself)
     * is below the tolerance, without a step just to confirm it. */
    if (change <= DLT_TOL || change * change <= DLT_TOL * st->last_change)
        return 1;
    st->last_change = change;
    return step + 1 == DLT_MAX_STEPS;
}

/* The point from the iteration's vector. */
static rigcal_status_t dlt_finish(double xyz[3], const rig_consts_t *rc, dlt_t *s)
{
    double *v = s->v;
    /* The vector's sign is free: take W > 0, so that a point behind the cameras shows as a
     * negative depth in the caller's test. W near 0 is a point at infinity. */
    if (v[3] < 0) {
        for (int i = 0; i < 4; ++i)
            v[i] = -v[i];
    }
    const double nx2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
    if (!(v[3] > 0) || !(v[3] * v[3] > PARALLEL_SIN * PARALLEL_SIN * nx2))
        return RIGCAL_STATUS_DEGENERATE;
    const double scale = rc->baseline / v[3];
    xyz[0] = v[0] * scale;
    xyz[1] = v[1] * scale;
    xyz[2] = v[2] * scale;
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t solve_linear(double xyz[3], const rig_consts_t *rc, const double x1[2],
                                    const double x2[2])
{
    dlt_t s;
    if (dlt_setup(&s, rc, x1, x2) != RIGCAL_STATUS_OK)
        return RIGCAL_STATUS_DEGENERATE;
    for (int step = 0; !dlt_step(&s, step); ++step) {
    }
    return dlt_finish(xyz, rc, &s);
}

/* ---- OPTIMAL: Lindstrom's niter2 in a pixel metric --------------------------------------------
 * Optimal triangulation minimises the squared pixel distances of the two corrected points under
 * the epipolar constraint. Lindstrom's niter2 ("Triangulation made easy", CVPR 2010, listing 3)
 * solves that for any bilinear constraint x^T F x' = 0 in the metric of the coordinates it is
 * given, so it runs here in pixel units, not in normalised ones (where fx != fy, or different
 * focal lengths left and right, would weight the two axes and the two images wrongly). Each
 * image's normalised point is written as an affine function of the pixel displacement d from the
 * measured pixel, x = x0 + D d, D = d(x', y')/d(u, v) (the pinhole's K^-1 block, and with
 * distortion the undistortion's Jacobian at the measured pixel). Then x_r^T E x_l = 0 becomes
 * [d_r 1] F [d_l 1]^T = 0 with F = T_r^T E T_l, T = [D x0; 0 1], the measured point is d = 0,
 * and niter2's corrections are pixel displacements. Without distortion this is exactly niter2
 * on the pixel fundamental matrix; with distortion, the lens's change of scale across a
 * correction is the only approximation, and polish_pixel() removes it. The corrected points
 * satisfy the constraint and are intersected exactly. */
static rigcal_status_t solve_optimal(double xyz[3], const rigcal_triangulator_t *tri,
                                     const double x1[2], const double d1[4], const double x2[2],
                                     const double d2[4])
{
    const double *e = tri->essential, *r = tri->rotation, *t = tri->rt_right_left + 3;
    const double h1[3] = {x1[0], x1[1], 1}, h2[3] = {x2[0], x2[1], 1};
    double el[3], er[3]; /* E x_l, E^T x_r */
    for (int i = 0; i < 3; ++i) {
        el[i] = e[3 * i] * h1[0] + e[3 * i + 1] * h1[1] + e[3 * i + 2];
        er[i] = e[i] * h2[0] + e[3 + i] * h2[1] + e[6 + i];
    }
    /* In niter2's notation x is the right point and x' the left: n = S F x', n' = S F^T x,
     * F~ = S F S^T, c = x^T F x' at d = 0. */
    const double c = dot3(h2, el);
    double n[2] = {d2[0] * el[0] + d2[2] * el[1], d2[1] * el[0] + d2[3] * el[1]};
    double np[2] = {d1[0] * er[0] + d1[2] * er[1], d1[1] * er[0] + d1[3] * er[1]};
    /* F~ = D_r^T E22 D_l. */
    double ed[4];
    for (int i = 0; i < 2; ++i) {
        ed[2 * i] = e[3 * i] * d1[0] + e[3 * i + 1] * d1[2];
        ed[2 * i + 1] = e[3 * i] * d1[1] + e[3 * i + 1] * d1[3];
    }
    const double f[4] = {d2[0] * ed[0] + d2[2] * ed[2], d2[0] * ed[1] + d2[2] * ed[3],
                         d2[1] * ed[0] + d2[3] * ed[2], d2[1] * ed[1] + d2[3] * ed[3]};
    const double a = n[0] * (f[0] * np[0] + f[1] * np[1]) + n[1] * (f[2] * np[0] + f[3] * np[1]);
    const double b = 0.5 * (n[0] * n[0] + n[1] * n[1] + np[0] * np[0] + np[1] * np[1]);
    const double disc = b * b - a * c;
    if (!(b > 0) || !(disc >= 0))
        return RIGCAL_STATUS_DEGENERATE; /* both points at their epipoles */
    const double d = sqrt(disc);
    double lambda = c / (b + d);
    double dx[2] = {lambda * n[0], lambda * n[1]}, dxp[2] = {lambda * np[0], lambda * np[1]};
    n[0] -= f[0] * dxp[0] + f[1] * dxp[1];
    n[1] -= f[2] * dxp[0] + f[3] * dxp[1];
    np[0] -= f[0] * dx[0] + f[2] * dx[1];
    np[1] -= f[1] * dx[0] + f[3] * dx[1];
    lambda *= 2 * d / (n[0] * n[0] + n[1] * n[1] + np[0] * np[0] + np[1] * np[1]);
    dx[0] = lambda * n[0];
    dx[1] = lambda * n[1];
    dxp[0] = lambda * np[0];
    dxp[1] = lambda * np[1];
    /* Corrected normalised points: x0 - D (pixel correction). */
    const double q1[3] = {x1[0] - (d1[0] * dxp[0] + d1[1] * dxp[1]),
                          x1[1] - (d1[2] * dxp[0] + d1[3] * dxp[1]), 1};
    const double q2[3] = {x2[0] - (d2[0] * dx[0] + d2[1] * dx[1]),
                          x2[1] - (d2[2] * dx[0] + d2[3] * dx[1]), 1};
    if (!all_finite(q1, 2) || !all_finite(q2, 2))
        return RIGCAL_STATUS_DEGENERATE;
    /* s_r q_r = s_l R q_l + t; crossing with q_r: s_l (q_r x R q_l) = -(q_r x t). */
    double rq1[3], z[3], qt[3];
    mul_r(rq1, r, q1);
    cross3(z, q2, rq1);
    cross3(qt, q2, t);
    const double zz = dot3(z, z);
    if (!(zz > PARALLEL_SIN * PARALLEL_SIN * dot3(q1, q1) * dot3(q2, q2)))
        return RIGCAL_STATUS_DEGENERATE;
    const double s = -dot3(z, qt) / zz;
    xyz[0] = s * q1[0];
    xyz[1] = s * q1[1];
    xyz[2] = s;
    return RIGCAL_STATUS_OK;
}

/* Solves h s = g for a symmetric positive definite 3x3 `h` (row-major) by Cholesky. Returns
 * -1 if `h` is not positive definite to working precision. */
static int solve_spd3(double s[3], const double h[9], const double g[3])
{
    const double a00 = h[0];
    if (!(a00 > 0))
        return -1;
    const double l00 = sqrt(a00), l10 = h[3] / l00, l20 = h[6] / l00;
    const double a11 = h[4] - l10 * l10;
    if (!(a11 > 0))
        return -1;
    const double l11 = sqrt(a11), l21 = (h[7] - l20 * l10) / l11;
    const double a22 = h[8] - l20 * l20 - l21 * l21;
    if (!(a22 > 0))
        return -1;
    const double l22 = sqrt(a22);
    const double y0 = g[0] / l00, y1 = (g[1] - l10 * y0) / l11;
    const double y2 = (g[2] - l20 * y0 - l21 * y1) / l22;
    s[2] = y2 / l22;
    s[1] = (y1 - l21 * s[2]) / l11;
    s[0] = (y0 - l10 * s[1] - l20 * s[2]) / l00;
    return 0;
}

/* With distortion, niter2's pixel metric is the undistortion's Jacobian at the measured pixels;
 * across the correction (pixels) the lens's scale changes, which leaves the point about 1e-5
 * (relative) above the least pixel error. One Gauss-Newton step on the pixel error through the
 * full models, from that nearly optimal start, closes the gap; it is kept only if it lowers
 * the error. `p` and `pr` (the point in the left and right frames) are updated and `*cost`
 * receives the sum of squared pixel errors of the point returned. DEGENERATE if the point does
 * not project. */
static rigcal_status_t polish_pixel(double p[3], double pr[3], double *cost,
                                    const rigcal_triangulator_t *tri, const double uv_l[2],
                                    const double uv_r[2])
{
    const double *r = tri->rotation, *t = tri->rt_right_left + 3;
    double ql[2], qr[2], jl[6], jr[6];
    if (camera_project_checked(ql, jl, NULL, &tri->left, p) != RIGCAL_STATUS_OK ||
        camera_project_checked(qr, jr, NULL, &tri->right, pr) != RIGCAL_STATUS_OK)
        return RIGCAL_STATUS_DEGENERATE;
    /* Rows of d(residual)/d(p): the left image's directly, the right's through R. */
    double j[12];
    memcpy(j, jl, sizeof jl);
    for (int row = 0; row < 2; ++row) {
        for (int k = 0; k < 3; ++k)
            j[6 + 3 * row + k] =
                jr[3 * row] * r[k] + jr[3 * row + 1] * r[3 + k] + jr[3 * row + 2] * r[6 + k];
    }
    const double e[4] = {ql[0] - uv_l[0], ql[1] - uv_l[1], qr[0] - uv_r[0], qr[1] - uv_r[1]};
    *cost = e[0] * e[0] + e[1] * e[1] + e[2] * e[2] + e[3] * e[3];
    double h[9], g[3], step[3];
    for (int a = 0; a < 3; ++a) {
        g[a] = 0;
        for (int row = 0; row < 4; ++row)
            g[a] += j[3 * row + a] * e[row];
        for (int b = 0; b < 3; ++b) {
            h[3 * a + b] = 0;
            for (int row = 0; row < 4; ++row)
                h[3 * a + b] += j[3 * row + a] * j[3 * row + b];
        }
    }
    if (solve_spd3(step, h, g) != 0)
        return RIGCAL_STATUS_OK;
    const double q[3] = {p[0] - step[0], p[1] - step[1], p[2] - step[2]};
    double qrt[3], c1, c2;
    transform(qrt, r, t, q);
    if (!all_finite(q, 3) || !all_finite(qrt, 3) || !(q[2] > 0) || !(qrt[2] > 0) ||
        reprojection_sq(&c1, &tri->left, 1, q, uv_l) != RIGCAL_STATUS_OK ||
        reprojection_sq(&c2, &tri->right, 1, qrt, uv_r) != RIGCAL_STATUS_OK || !(c1 + c2 < *cost))
        return RIGCAL_STATUS_OK;
    memcpy(p, q, sizeof q);
    memcpy(pr, qrt, sizeof qrt);
    *cost = c1 + c2;
    return RIGCAL_STATUS_OK;
}

/* ---- MIDPOINT -----------------------------------------------------------------------------------
 * The left ray s1 x_l from the origin, the right ray c + s2 R^T x_r from the right camera's
 * centre c = -R^T t; the closest points of the two lines (Hartley & Sturm, "Triangulation",
 * 1997, section 5.3) and their midpoint. */
static rigcal_status_t solve_midpoint(double xyz[3], const rigcal_triangulator_t *tri,
                                      const double x1[2], const double x2[2])
{
    const double *r = tri->rotation, *t = tri->rt_right_left + 3;
    const double h1[3] = {x1[0], x1[1], 1}, h2[3] = {x2[0], x2[1], 1};
    double d2[3], c[3];
    mul_rt(d2, r, h2);
    mul_rt(c, r, t);
    c[0] = -c[0];
    c[1] = -c[1];
    c[2] = -c[2];
    /* Minimise |s1 d1 - c - s2 d2|^2: the 2x2 normal equations. */
    const double a = dot3(h1, h1), b = dot3(h1, d2), cc = dot3(d2, d2);
    const double p = dot3(h1, c), q = dot3(d2, c);
    const double den = a * cc - b * b;
    if (!(den > PARALLEL_SIN * PARALLEL_SIN * a * cc))
        return RIGCAL_STATUS_DEGENERATE;
    const double s1 = (cc * p - b * q) / den, s2 = (b * p - a * q) / den;
    for (int i = 0; i < 3; ++i)
        xyz[i] = 0.5 * (s1 * h1[i] + c[i] + s2 * d2[i]);
    return RIGCAL_STATUS_OK;
}

/* ---- One correspondence ---------------------------------------------------------------------- */

static void set_nan(double xyz[3], double *error_px)
{
    xyz[0] = xyz[1] = xyz[2] = NAN;
    if (error_px)
        *error_px = NAN;
}

/* The first part of one correspondence, up to the solve: the input checks, the normalised points
 * (from `pre`, the batch's undistortion with status `pre_st`, when not NULL) and, for OPTIMAL,
 * their derivatives, and the parallel-ray test. On failure `xyz` and the error are NaN. */
static inline rigcal_status_t prepare_one(double x1[2], double x2[2], double d1[4], double d2[4],
                                          double xyz[3], double *error_px, const rig_consts_t *rc,
                                          rigcal_triangulate_method_t method, const double uv_l[2],
                                          const double uv_r[2], const double *pre,
                                          rigcal_status_t pre_st)
{
    const rigcal_triangulator_t *tri = rc->tri;
    if (!isfinite(uv_l[0]) || !isfinite(uv_l[1]) || !isfinite(uv_r[0]) || !isfinite(uv_r[1])) {
        set_nan(xyz, error_px);
        return RIGCAL_STATUS_INVAL;
    }
    const int distorted = tri->distorted != 0;
    const int want_d = method == RIGCAL_TRIANGULATE_OPTIMAL;
    rigcal_status_t st = pre_st;
    if (pre) {
        x1[0] = pre[0];
        x1[1] = pre[1];
        x2[0] = pre[2];
        x2[1] = pre[3];
    } else {
        st = normalise(x1, want_d ? d1 : NULL, &tri->left, distorted, uv_l);
        if (st == RIGCAL_STATUS_OK)
            st = normalise(x2, want_d ? d2 : NULL, &tri->right, distorted, uv_r);
    }
    if (st != RIGCAL_STATUS_OK) {
        set_nan(xyz, error_px);
        return st == RIGCAL_STATUS_INVAL ? RIGCAL_STATUS_INVAL : RIGCAL_STATUS_NOCONVERGE;
    }
    double ray_r[3];
    const double h1[3] = {x1[0], x1[1], 1}, h2[3] = {x2[0], x2[1], 1};
    mul_rt(ray_r, tri->rotation, h2);
    if (rays_parallel(h1, ray_r)) {
        set_nan(xyz, error_px);
        return RIGCAL_STATUS_DEGENERATE;
    }
    return RIGCAL_STATUS_OK;
}

/* The rest of one correspondence from the solved point `p` (status `st` of the solve): in front
 * of both cameras, OPTIMAL's pixel polish, the reprojection error. */
static inline rigcal_status_t finish_one(double xyz[3], double *error_px, const rig_consts_t *rc,
                                         rigcal_triangulate_method_t method, const double uv_l[2],
                                         const double uv_r[2], double p[3], rigcal_status_t st)
{
    const rigcal_triangulator_t *tri = rc->tri;
    const int distorted = tri->distorted != 0;
    double pr[3];
    if (st == RIGCAL_STATUS_OK) {
        transform(pr, tri->rotation, tri->rt_right_left + 3, p);
        /* In front of both cameras (NaN fails too). */
        if (!(p[2] > 0) || !(pr[2] > 0) || !all_finite(p, 3))
            st = RIGCAL_STATUS_DEGENERATE;
    }
    double cost = -1; /* sum of squared pixel errors; < 0: not computed */
    if (st == RIGCAL_STATUS_OK && method == RIGCAL_TRIANGULATE_OPTIMAL && distorted)
        st = polish_pixel(p, pr, &cost, tri, uv_l, uv_r);
    if (st == RIGCAL_STATUS_OK && error_px && cost < 0) {
        double e1 = 0, e2 = 0;
        st = reprojection_sq(&e1, &tri->left, distorted, p, uv_l);
        if (st == RIGCAL_STATUS_OK)
            st = reprojection_sq(&e2, &tri->right, distorted, pr, uv_r);
        if (st != RIGCAL_STATUS_OK)
            st = RIGCAL_STATUS_DEGENERATE;
        cost = e1 + e2;
    }
    if (st != RIGCAL_STATUS_OK) {
        set_nan(xyz, error_px);
        return st;
    }
    xyz[0] = p[0];
    xyz[1] = p[1];
    xyz[2] = p[2];
    if (error_px)
        *error_px = sqrt(0.5 * cost);
    return RIGCAL_STATUS_OK;
}

/* Everything but the argument checks of rigcal_triangulate (shared with the batch, so the two
 * give the same bits). Inlined into the batch's loop per method. */
static inline rigcal_status_t triangulate_one(double xyz[3], double *error_px,
                                              const rig_consts_t *rc,
                                              rigcal_triangulate_method_t method,
                                              const double uv_l[2], const double uv_r[2],
                                              const double *pre, rigcal_status_t pre_st)
{
    const rigcal_triangulator_t *tri = rc->tri;
    double x1[2], x2[2], d1[4], d2[4];
    rigcal_status_t st =
        prepare_one(x1, x2, d1, d2, xyz, error_px, rc, method, uv_l, uv_r, pre, pre_st);
    if (st != RIGCAL_STATUS_OK)
        return st;
    double p[3];
    switch (method) {
    case RIGCAL_TRIANGULATE_LINEAR:
        st = solve_linear(p, rc, x1, x2);
        break;
    case RIGCAL_TRIANGULATE_OPTIMAL:
        st = solve_optimal(p, tri, x1, d1, x2, d2);
        break;
    case RIGCAL_TRIANGULATE_MIDPOINT:
        st = solve_midpoint(p, tri, x1, x2);
        break;
    default:
        st = RIGCAL_STATUS_INVAL;
        break;
    }
    return finish_one(xyz, error_px, rc, method, uv_l, uv_r, p, st);
}

static int method_is_valid(rigcal_triangulate_method_t method)
{
    return method == RIGCAL_TRIANGULATE_LINEAR || method == RIGCAL_TRIANGULATE_OPTIMAL ||
           method == RIGCAL_TRIANGULATE_MIDPOINT;
}

rigcal_status_t rigcal_triangulate(double xyz[3], double *error_px,
                                   const rigcal_triangulator_t *tri,
                                   rigcal_triangulate_method_t method, const double uv_left[2],
                                   const double uv_right[2])
{
    if (!xyz)
        return RIGCAL_STATUS_INVAL;
    if (!tri || !uv_left || !uv_right || !method_is_valid(method)) {
        set_nan(xyz, error_px);
        return RIGCAL_STATUS_INVAL;
    }
    rig_consts_t rc;
    rig_consts_init(&rc, tri);
    return triangulate_one(xyz, error_px, &rc, method, uv_left, uv_right, NULL,
                           RIGCAL_STATUS_OK);
}

/* The batch loop for one method, so the per-point code is specialised for it. */
#define BATCH_LOOP(METHOD)                                                                         \
    for (size_t i = 0; i < n; ++i) {                                                               \
        if (triangulate_one(xyz + 3 * i, error_px ? error_px + i : NULL, &rc, METHOD,              \
                            uv_left + 2 * i, uv_right + 2 * i, NULL,                               \
                            RIGCAL_STATUS_OK) != RIGCAL_STATUS_OK)                                 \
            ++failed;                                                                              \
    }

/* Points per block of the batch's undistortion. */
#define BATCH_BLOCK 64

/* Correspondences whose DLT iterations run side by side. */
#define DLT_LANES 8

/* LINEAR for `m` undistorted correspondences (xl, xr: m x 2, their statuses sl, sr; the other
 * arrays start at the block): triangulate_one's steps, with the inverse iterations of DLT_LANES
 * points interleaved, each stopping where it would alone, so that their divisions overlap
 * instead of waiting on each other. The same bits as one call per point. Returns the failures. */
static size_t linear_lanes(double *xyz, double *error_px, const rig_consts_t *rc,
                           const double *uv_left, const double *uv_right, const double *xl,
                           const double *xr, const rigcal_status_t *sl,
                           const rigcal_status_t *sr, size_t m)
{
    size_t failed = 0;
    for (size_t j0 = 0; j0 < m; j0 += DLT_LANES) {
        const size_t nl = m - j0 < DLT_LANES ? m - j0 : DLT_LANES;
        dlt_t s[DLT_LANES];
        rigcal_status_t st[DLT_LANES];
        int prepared[DLT_LANES], active[DLT_LANES], any = 0;
        for (size_t l = 0; l < nl; ++l) {
            const size_t j = j0 + l;
            const double pre[4] = {xl[2 * j], xl[2 * j + 1], xr[2 * j], xr[2 * j + 1]};
            double x1[2], x2[2], d1[4], d2[4];
            st[l] = prepare_one(x1, x2, d1, d2, xyz + 3 * j, error_px ? error_px + j : NULL, rc,
                                RIGCAL_TRIANGULATE_LINEAR, uv_left + 2 * j, uv_right + 2 * j, pre,
                                sl[j] != RIGCAL_STATUS_OK ? sl[j] : sr[j]);
            prepared[l] = st[l] == RIGCAL_STATUS_OK;
            if (prepared[l])
                st[l] = dlt_setup(&s[l], rc, x1, x2);
            active[l] = st[l] == RIGCAL_STATUS_OK;
            any |= active[l];
        }
        for (int step = 0; any; ++step) {
            any = 0;
            for (size_t l = 0; l < nl; ++l) {
                if (active[l]) {
                    active[l] = !dlt_step(&s[l], step);
                    any |= active[l];
                }
            }
        }
        for (size_t l = 0; l < nl; ++l) {
            const size_t j = j0 + l;
            if (!prepared[l]) {
                ++failed; /* prepare_one set the NaNs */
                continue;
            }
            double p[3];
            if (st[l] == RIGCAL_STATUS_OK)
                st[l] = dlt_finish(p, rc, &s[l]);
            failed += finish_one(xyz + 3 * j, error_px ? error_px + j : NULL, rc,
                                 RIGCAL_TRIANGULATE_LINEAR, uv_left + 2 * j, uv_right + 2 * j, p,
                                 st[l]) != RIGCAL_STATUS_OK;
        }
    }
    return failed;
}

/* The batch for a method that needs no undistortion Jacobian (MIDPOINT with distortion, LINEAR
 * always): a block of points is normalised at a time (with distortion camera_unproject_many: the
 * bits of one call per point), then each is triangulated (LINEAR's by linear_lanes). */
FLATTEN static size_t batch_normalised_first(double *xyz, double *error_px,
                                             const rig_consts_t *rc,
                                             rigcal_triangulate_method_t method,
                                             const double *uv_left, const double *uv_right,
                                             size_t n)
{
    size_t failed = 0;
    for (size_t i0 = 0; i0 < n; i0 += BATCH_BLOCK) {
        const size_t m = n - i0 < BATCH_BLOCK ? n - i0 : BATCH_BLOCK;
        double xl[2 * BATCH_BLOCK], xr[2 * BATCH_BLOCK];
        rigcal_status_t sl[BATCH_BLOCK], sr[BATCH_BLOCK];
        if (rc->tri->distorted) {
            camera_unproject_many(xl, sl, &rc->tri->left, uv_left + 2 * i0, m);
            camera_unproject_many(xr, sr, &rc->tri->right, uv_right + 2 * i0, m);
        } else {
            for (size_t j = 0; j < m; ++j) {
                sl[j] = normalise(xl + 2 * j, NULL, &rc->tri->left, 0, uv_left + 2 * (i0 + j));
                sr[j] = normalise(xr + 2 * j, NULL, &rc->tri->right, 0, uv_right + 2 * (i0 + j));
            }
        }
        if (method == RIGCAL_TRIANGULATE_LINEAR) {
            failed += linear_lanes(xyz + 3 * i0, error_px ? error_px + i0 : NULL, rc,
                                   uv_left + 2 * i0, uv_right + 2 * i0, xl, xr, sl, sr, m);
            continue;
        }
        for (size_t j = 0; j < m; ++j) {
            const size_t i = i0 + j;
            const double pre[4] = {xl[2 * j], xl[2 * j + 1], xr[2 * j], xr[2 * j + 1]};
            const rigcal_status_t st = sl[j] != RIGCAL_STATUS_OK ? sl[j] : sr[j];
            failed += triangulate_one(xyz + 3 * i, error_px ? error_px + i : NULL, rc,
                                      RIGCAL_TRIANGULATE_MIDPOINT, uv_left + 2 * i,
                                      uv_right + 2 * i, pre, st) != RIGCAL_STATUS_OK;
        }
    }
    return failed;
}

rigcal_status_t rigcal_triangulate_batch(double *xyz, double *error_px, size_t *n_failed,
                                         const rigcal_triangulator_t *tri,
                                         rigcal_triangulate_method_t method, const double *uv_left,
                                         const double *uv_right, size_t n)
{
    if (!tri || !method_is_valid(method) || (n > 0 && (!xyz || !uv_left || !uv_right)))
        return RIGCAL_STATUS_INVAL;
    rig_consts_t rc;
    rig_consts_init(&rc, tri);
    size_t failed = 0;
    if ((tri->distorted && method != RIGCAL_TRIANGULATE_OPTIMAL) ||
        method == RIGCAL_TRIANGULATE_LINEAR) {
        failed = batch_normalised_first(xyz, error_px, &rc, method, uv_left, uv_right, n);
    } else {
        switch (method) {
        case RIGCAL_TRIANGULATE_LINEAR: /* batch_normalised_first */
            break;
        case RIGCAL_TRIANGULATE_OPTIMAL:
            BATCH_LOOP(RIGCAL_TRIANGULATE_OPTIMAL)
            break;
        case RIGCAL_TRIANGULATE_MIDPOINT:
            BATCH_LOOP(RIGCAL_TRIANGULATE_MIDPOINT)
            break;
        }
    }
    if (n_failed)
        *n_failed = failed;
    return RIGCAL_STATUS_OK;
}
