/* SPDX-License-Identifier: MIT */
/* Camera intrinsics: model list, parameter vectors, OpenCV distortion, projection, Jacobians. */
#include "rigcal/camera.h"

#include "camera_internal.h"

#include <float.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

/* fx fy cx cy skew precede the distortion coefficients in every intrinsic vector. */
#define PINHOLE_PARAMS 5

/* Undistortion stops when the re-distorted point is this close (normalised units) or fails after
 * this many Newton steps; both are promised by camera.h. */
#define UNDISTORT_TOL 1e-12
#define UNDISTORT_MAX_STEPS 50

/* Indices into rigcal_camera_t.dist (OpenCV's order). */
enum { K1, K2, P1, P2, K3, K4, K5, K6, NDIST };

const char *rigcal_model_name(rigcal_model_t model)
{
    switch (model) {
#define RIGCAL_MODEL_NAME_(name, str, ndist)                                                       \
    case RIGCAL_MODEL_##name:                                                                      \
        return str;
        RIGCAL_MODEL_LIST(RIGCAL_MODEL_NAME_)
#undef RIGCAL_MODEL_NAME_
    default:
        break;
    }
    return "unknown";
}

rigcal_status_t rigcal_model_from_name(rigcal_model_t *model, const char *name)
{
    if (!model || !name)
        return RIGCAL_STATUS_INVAL;
    for (int m = 0; m < (int)RIGCAL_MODEL_COUNT_; ++m) {
        if (strcmp(name, rigcal_model_name((rigcal_model_t)m)) == 0) {
            *model = (rigcal_model_t)m;
            return RIGCAL_STATUS_OK;
        }
    }
    return RIGCAL_STATUS_NOTFOUND;
}

int rigcal_model_dist_count(rigcal_model_t model)
{
    switch (model) {
#define RIGCAL_MODEL_NDIST_(name, str, ndist)                                                      \
    case RIGCAL_MODEL_##name:                                                                      \
        return ndist;
        RIGCAL_MODEL_LIST(RIGCAL_MODEL_NDIST_)
#undef RIGCAL_MODEL_NDIST_
    default:
        break;
    }
    return 0;
}

static int model_is_valid(rigcal_model_t model)
{
    return (int)model >= 0 && (int)model < (int)RIGCAL_MODEL_COUNT_;
}

int rigcal_model_param_count(rigcal_model_t model)
{
    return model_is_valid(model) ? PINHOLE_PARAMS + rigcal_model_dist_count(model) : 0;
}

rigcal_status_t rigcal_camera_check(const rigcal_camera_t *camera)
{
    if (!camera || !model_is_valid(camera->model))
        return RIGCAL_STATUS_INVAL;
    if (camera->width < 0 || camera->height < 0)
        return RIGCAL_STATUS_INVAL;
    /* Written as !(x > 0) so NaN fails too. */
    if (!(camera->fx > 0) || !(camera->fy > 0))
        return RIGCAL_STATUS_INVAL;
    /* Every value finite at once (this runs on each projection): v - v is 0 for a finite v and
     * NaN for an infinite or NaN one, and NaN survives the sum. */
    const double *k = camera->dist;
    double zero = (camera->fx - camera->fx) + (camera->fy - camera->fy) +
                  (camera->cx - camera->cx) + (camera->cy - camera->cy) +
                  (camera->skew - camera->skew);
    for (int i = 0; i < NDIST; ++i)
        zero += k[i] - k[i];
    if (!(zero == 0))
        return RIGCAL_STATUS_INVAL;
    for (int i = rigcal_model_dist_count(camera->model); i < NDIST; ++i) {
        if (k[i] != 0.0)
            return RIGCAL_STATUS_INVAL;
    }
    return RIGCAL_STATUS_OK;
}

rigcal_status_t rigcal_camera_init(rigcal_camera_t *out, rigcal_model_t model, int32_t width,
                                   int32_t height, double fx, double fy, double cx, double cy)
{
    if (!out)
        return RIGCAL_STATUS_INVAL;
    rigcal_camera_t c;
    memset(&c, 0, sizeof c);
    c.model = model;
    c.width = width;
    c.height = height;
    c.fx = fx;
    c.fy = fy;
    c.cx = cx;
    c.cy = cy;
    rigcal_status_t st = rigcal_camera_check(&c);
    if (st != RIGCAL_STATUS_OK)
        return st;
    *out = c;
    return RIGCAL_STATUS_OK;
}

rigcal_status_t rigcal_camera_get_params(double *params, size_t capacity, size_t *count,
                                         const rigcal_camera_t *camera)
{
    if (rigcal_camera_check(camera) != RIGCAL_STATUS_OK || (!params && capacity > 0))
        return RIGCAL_STATUS_INVAL;
    size_t n = (size_t)rigcal_model_param_count(camera->model);
    if (count)
        *count = n;
    if (capacity < n)
        return RIGCAL_STATUS_RANGE;
    params[0] = camera->fx;
    params[1] = camera->fy;
    params[2] = camera->cx;
    params[3] = camera->cy;
    params[4] = camera->skew;
    for (size_t i = PINHOLE_PARAMS; i < n; ++i)
        params[i] = camera->dist[i - PINHOLE_PARAMS];
    return RIGCAL_STATUS_OK;
}

rigcal_status_t rigcal_camera_set_params(rigcal_camera_t *camera, const double *params,
                                         size_t count)
{
    if (!camera || !params || !model_is_valid(camera->model))
        return RIGCAL_STATUS_INVAL;
    if (count != (size_t)rigcal_model_param_count(camera->model))
        return RIGCAL_STATUS_INVAL;
    rigcal_camera_t c = *camera;
    c.fx = params[0];
    c.fy = params[1];
    c.cx = params[2];
    c.cy = params[3];
    c.skew = params[4];
    for (size_t i = PINHOLE_PARAMS; i < count; ++i)
        c.dist[i - PINHOLE_PARAMS] = params[i];
    rigcal_status_t st = rigcal_camera_check(&c);
    if (st != RIGCAL_STATUS_OK)
        return st;
    *camera = c;
    return RIGCAL_STATUS_OK;
}

/* The distortion at one normalised point and what the callers need of its derivatives. */
typedef struct {
    double xy[2];   /* (x'', y'') */
    double d_xy[4]; /* d(x'',y'')/d(x',y'), row-major */
    double radial;  /* the radial factor a/b */
    double slope;   /* d(r radial)/dr: the radial derivative of the distorted radius */
} distortion_t;

/* The distorted point from the radial factor at (x, y): OpenCV's radial and tangential terms. */
static inline void distort_apply(double out[2], const double k[NDIST], double x, double y,
                                 double r2, double radial)
{
    double xy = x * y;
    out[0] = x * radial + 2 * k[P1] * xy + k[P2] * (r2 + 2 * x * x);
    out[1] = y * radial + k[P1] * (r2 + 2 * y * y) + 2 * k[P2] * xy;
}

/* OpenCV's distortion (cv::projectPoints; the formulas in camera.h) at (x, y). `d_dist` (may be
 * NULL) receives d(x'',y'')/d(dist[]) as 2x8 row-major, all eight coefficients in OpenCV's order.
 * DEGENERATE where the rational denominator is zero to within its own rounding error. */
static rigcal_status_t distort_eval(distortion_t *out, double *d_dist, const double k[NDIST],
                                    double x, double y)
{
    double r2 = x * x + y * y;
    double a = 1 + r2 * (k[K1] + r2 * (k[K2] + r2 * k[K3]));
    double da = k[K1] + r2 * (2 * k[K2] + 3 * r2 * k[K3]); /* d a / d r2 */
    double ib = 1, radial = a, dradial = da;
    /* Without k4 k5 k6 (every brown5 camera) the denominator is exactly 1: its division and check
     * are skipped, for the same values (a / 1 = a, da - radial * 0 = da). */
    if (k[K4] != 0 || k[K5] != 0 || k[K6] != 0) {
        double b = 1 + r2 * (k[K4] + r2 * (k[K5] + r2 * k[K6]));
        double b_size = 1 + r2 * (fabs(k[K4]) + r2 * (fabs(k[K5]) + r2 * fabs(k[K6])));
        if (!(fabs(b) > 4 * DBL_EPSILON * b_size))
            return RIGCAL_STATUS_DEGENERATE;
        ib = 1 / b;
        double db = k[K4] + r2 * (2 * k[K5] + 3 * r2 * k[K6]);
        radial = a * ib;
        dradial = (da - radial * db) * ib; /* d radial / d r2, quotient rule */
    }
    double xy = x * y;

    distort_apply(out->xy, k, x, y, r2, radial);
    /* d r2/dx = 2x, d r2/dy = 2y. */
    out->d_xy[0] = radial + 2 * x * x * dradial + 2 * k[P1] * y + 6 * k[P2] * x;
    /* The two mixed partials coincide: the Jacobian is symmetric. */
    out->d_xy[1] = 2 * xy * dradial + 2 * k[P1] * x + 2 * k[P2] * y;
    out->d_xy[2] = out->d_xy[1];
    out->d_xy[3] = radial + 2 * y * y * dradial + 6 * k[P1] * y + 2 * k[P2] * x;
    out->radial = radial;
    /* r_d = r radial(r^2), so d r_d / d r = radial + 2 r^2 radial'. */
    out->slope = radial + 2 * r2 * dradial;

    if (d_dist) {
        double r4 = r2 * r2, r6 = r4 * r2;
        double *du = d_dist, *dv = d_dist + NDIST;
        du[K1] = x * r2 * ib;
        dv[K1] = y * r2 * ib;
        du[K2] = x * r4 * ib;
        dv[K2] = y * r4 * ib;
        du[K3] = x * r6 * ib;
        dv[K3] = y * r6 * ib;
        du[P1] = 2 * xy;
        dv[P1] = r2 + 2 * y * y;
        du[P2] = r2 + 2 * x * x;
        dv[P2] = 2 * xy;
        /* d(a/b)/d k4 = -(a/b) r2 / b, and likewise with r2^2, r2^3. */
        du[K4] = -x * radial * r2 * ib;
        dv[K4] = -y * radial * r2 * ib;
        du[K5] = -x * radial * r4 * ib;
        dv[K5] = -y * radial * r4 * ib;
        du[K6] = -x * radial * r6 * ib;
        dv[K6] = -y * radial * r6 * ib;
    }
    return RIGCAL_STATUS_OK;
}

rigcal_status_t rigcal_camera_distort(double distorted[2], double d_distorted[4],
                                      const rigcal_camera_t *camera, const double undistorted[2])
{
    if (!distorted || !undistorted || rigcal_camera_check(camera) != RIGCAL_STATUS_OK)
        return RIGCAL_STATUS_INVAL;
    if (!isfinite(undistorted[0]) || !isfinite(undistorted[1]))
        return RIGCAL_STATUS_INVAL;
    distortion_t d;
    rigcal_status_t st = distort_eval(&d, NULL, camera->dist, undistorted[0], undistorted[1]);
    if (st != RIGCAL_STATUS_OK)
        return st;
    distorted[0] = d.xy[0];
    distorted[1] = d.xy[1];
    if (d_distorted)
        memcpy(d_distorted, d.d_xy, sizeof d.d_xy);
    return RIGCAL_STATUS_OK;
}

static double det2(const double m[4])
{
    return m[0] * m[3] - m[1] * m[2];
}

/* A 2x2 determinant that is not zero to within its rounding error. */
static int det2_is_regular(const double m[4])
{
    double det = det2(m);
    return fabs(det) > 4 * DBL_EPSILON * (fabs(m[0] * m[3]) + fabs(m[1] * m[2]));
}

/* One Newton step for distort(p) = target: p - J^-1 (distort(p) - target). */
static void newton_step(double p[2], const distortion_t *d, const double target[2])
{
    double ex = d->xy[0] - target[0], ey = d->xy[1] - target[1];
    double idet = 1 / det2(d->d_xy);
    p[0] -= idet * (d->d_xy[3] * ex - d->d_xy[1] * ey);
    p[1] -= idet * (-d->d_xy[2] * ex + d->d_xy[0] * ey);
}

/* The squared distance of the re-distorted point from the target: compared against the squared
 * tolerance, which saves hypot's cost and gives the same decisions (residuals here are far from
 * underflow and overflow). */
static double residual2(const distortion_t *d, const double target[2])
{
    double ex = d->xy[0] - target[0], ey = d->xy[1] - target[1];
    return ex * ex + ey * ey;
}

/* distort_eval without the coefficient derivatives, for the Newton iteration. With `rational`
 * 0 (k4 = k5 = k6 = 0, every brown5 camera) the denominator is exactly 1 and its division and
 * check are skipped: the same values bit for bit, as a / 1 = a and da - radial * 0 = da. */
static inline rigcal_status_t distort_newton(distortion_t *out, const double k[NDIST], int rational,
                                             double x, double y)
{
    if (rational)
        return distort_eval(out, NULL, k, x, y);
    double r2 = x * x + y * y;
    double radial = 1 + r2 * (k[K1] + r2 * (k[K2] + r2 * k[K3]));
    double dradial = k[K1] + r2 * (2 * k[K2] + 3 * r2 * k[K3]);
    double xy = x * y;
    distort_apply(out->xy, k, x, y, r2, radial);
    out->d_xy[0] = radial + 2 * x * x * dradial + 2 * k[P1] * y + 6 * k[P2] * x;
    out->d_xy[1] = 2 * xy * dradial + 2 * k[P1] * x + 2 * k[P2] * y;
    out->d_xy[2] = out->d_xy[1];
    out->d_xy[3] = radial + 2 * y * y * dradial + 6 * k[P1] * y + 2 * k[P2] * x;
    out->radial = radial;
    out->slope = radial + 2 * r2 * dradial;
    return RIGCAL_STATUS_OK;
}

/* Radial-only brown5 (p1 = p2 = 0, no denominator): along the ray through the target the map is
 * the odd polynomial f(r) = r + k1 r^3 + k2 r^5 + k3 r^7, and Newton's method in the plane from
 * the target reduces exactly to Newton's method on f(r) = rho, rho = |target|, from r = rho.
 * This finds the same root from a much closer start: the series inverse of f (r = rho (1 + b1 s +
 * b2 s^2 + b3 s^3 + b4 s^4), s = rho^2, as in Drap & Lefevre 2016) polished by cheap 1-D Newton
 * steps. The start is used only where it is certified to give the root the iteration from the
 * target converges to: on the interval I between rho and the root r*, f' > 0 (checked at both ends;
 * f' is monotone on I because f'' keeps its sign there) and f'' has the sign that makes Newton from
 * rho converge monotonically to r* (f concave when rho < r*, convex when rho > r*: Fourier's
 * condition), so r* is the only root in I and the iteration from rho never leaves I. Returns 1 and
 * the start in `q`, or 0 where that cannot be certified (the caller then starts at the target, as
 * before: past the fold-over, for instance). */
#define RADIAL_START_STEPS 6
#define RADIAL_SLOPE_MIN 1e-2

static int radial_start(double q[2], const double k[NDIST], const double target[2])
{
    double s0 = target[0] * target[0] + target[1] * target[1];
    double k1 = k[K1], k2 = k[K2], k3 = k[K3], k11 = k1 * k1;
    if (!(s0 > 0) || !isfinite(s0) || (k1 == 0 && k2 == 0 && k3 == 0))
        return 0;
    double b1 = -k1, b2 = 3 * k11 - k2, b3 = -12 * k11 * k1 + 8 * k1 * k2 - k3;
    double b4 = 5 * (11 * k11 * k11 - 11 * k11 * k2 + 2 * k1 * k3 + k2 * k2);
    /* The unknown is the scale l = r / rho, so no square root is needed: h(l) = l radial(l^2 s0)
     * - 1 = 0, solved by Halley's method (cubic convergence) from the series. */
    double l = 1 + s0 * (b1 + s0 * (b2 + s0 * (b3 + s0 * b4)));
    int converged = 0;
    for (int i = 0; i < RADIAL_START_STEPS && !converged; ++i) {
        double u = l * l * s0;
        double radial = 1 + u * (k1 + u * (k2 + u * k3));
        double d1 = k1 + u * (2 * k2 + u * 3 * k3); /* d radial / d u */
        double d2 = 2 * k2 + u * 6 * k3;            /* d^2 radial / d u^2 */
        double h = l * radial - 1, h1 = radial + 2 * u * d1;
        double h2 = 2 * l * s0 * (3 * d1 + 2 * u * d2);
        if (!(h1 > RADIAL_SLOPE_MIN) || !(l > 0))
            return 0;
        double den = h1 * h1 - 0.5 * h * h2;
        if (!(den > 0))
            return 0;
        double dl = h * h1 / den;
        l -= dl;
        converged = fabs(dl) <= 1e-7 * l; /* then within ~1e-21: cubic convergence */
    }
    if (!converged || !isfinite(l) || !(l > 0))
        return 0;
    /* The certificate on I = [lo, hi] in s = r^2: f'(s) = 1 + 3 k1 s + 5 k2 s^2 + 7 k3 s^3,
     * f'' = r g(s) with g(s) = 6 k1 + 20 k2 s + 42 k3 s^2, monotone on I when g'(s) = 20 k2 +
     * 84 k3 s does not change sign there. Also the radial factor at rho must be positive (then it
     * is on all of I, so the Jacobian, with eigenvalues radial and f', stays regular). */
    double s1 = l * l * s0, lo = s0 < s1 ? s0 : s1, hi = s0 < s1 ? s1 : s0;
    double fp_lo = 1 + lo * (3 * k1 + lo * (5 * k2 + lo * 7 * k3));
    double fp_hi = 1 + hi * (3 * k1 + hi * (5 * k2 + hi * 7 * k3));
    double g_lo = 6 * k1 + lo * (20 * k2 + lo * 42 * k3);
    double g_hi = 6 * k1 + hi * (20 * k2 + hi * 42 * k3);
    double gp_lo = 20 * k2 + 84 * k3 * lo, gp_hi = 20 * k2 + 84 * k3 * hi;
    double radial0 = 1 + s0 * (k1 + s0 * (k2 + s0 * k3));
    if (!(fp_lo > RADIAL_SLOPE_MIN) || !(fp_hi > RADIAL_SLOPE_MIN) || !(radial0 > 0) ||
        !(gp_lo * gp_hi >= 0))
        return 0;
    if (s0 < s1 ? !(g_lo <= 0 && g_hi <= 0) : !(g_lo >= 0 && g_hi >= 0))
        return 0;
    q[0] = target[0] * l;
    q[1] = target[1] * l;
    return 1;
}

/* The series inverse of the radial part of any lens, for the start of the Newton iteration where
 * radial_start does not apply (decentring terms, a rational denominator). The radial factor's
 * Taylor series in s = r^2, radial = 1 + c1 s + c2 s^2 + c3 s^3 + c4 s^4 + ..., has c1 = k1 - k4,
 * c2 = k2 - k4 c1 - k5, c3 = k3 - k4 c2 - k5 c1 - k6, c4 = -(k4 c3 + k5 c2 + k6 c1) (from a = b
 * radial); the reversion of r_d = r radial(r^2) to fourth order (radial_start's b1..b4, with
 * -c4 added to b4, which radial_start's polynomial lacks) gives r = r_d l(r_d^2). */
static void radial_series(double b[4], const double k[NDIST])
{
    const double c1 = k[K1] - k[K4], c2 = k[K2] - k[K4] * c1 - k[K5];
    const double c3 = k[K3] - k[K4] * c2 - k[K5] * c1 - k[K6];
    const double c4 = -(k[K4] * c3 + k[K5] * c2 + k[K6] * c1), c11 = c1 * c1;
    b[0] = -c1;
    b[1] = 3 * c11 - c2;
    b[2] = -12 * c11 * c1 + 8 * c1 * c2 - c3;
    b[3] = 5 * (11 * c11 * c11 - 11 * c11 * c2 + 2 * c1 * c3 + c2 * c2) - c4;
}

/* The scale l(s0) of radial_series at the squared target radius `s0`; usable when > 0. */
static inline double series_scale(const double b[4], double s0)
{
    return 1 + s0 * (b[0] + s0 * (b[1] + s0 * (b[2] + s0 * b[3])));
}

/* Inverts the distortion by Newton's method from `q` (the start). `out` (may be NULL) receives
 * the distortion evaluated at the solution, whose Jacobian the caller may invert. Inlined into
 * undistort_core with `rational` constant, so each case gets its own loop. */
static inline rigcal_status_t undistort_from(double p[2], distortion_t *out, const double k[NDIST],
                                             int rational, const double target[2], double q[2],
                                             double polish_below)
{
    const double tol2 = UNDISTORT_TOL * UNDISTORT_TOL;
    distortion_t d;
    double e2;
    int steps = 0;
    for (;;) {
        if (distort_newton(&d, k, rational, q[0], q[1]) != RIGCAL_STATUS_OK)
            return RIGCAL_STATUS_NOCONVERGE;
        e2 = residual2(&d, target);
        if (e2 <= tol2)
            break;
        if (steps == UNDISTORT_MAX_STEPS || !det2_is_regular(d.d_xy))
            return RIGCAL_STATUS_NOCONVERGE;
        newton_step(q, &d, target);
        ++steps;
        if (!isfinite(q[0]) || !isfinite(q[1]))
            return RIGCAL_STATUS_NOCONVERGE;
    }
    /* Newton converges quadratically, so one more step from within 1e-12 lands at rounding level;
     * that keeps pixel round trips near 1e-13 px instead of up to f * 1e-12. Kept only if better.
     */
    if (steps < UNDISTORT_MAX_STEPS && e2 > polish_below && det2_is_regular(d.d_xy)) {
        double q2[2] = {q[0], q[1]};
        distortion_t d2;
        newton_step(q2, &d, target);
        if (distort_newton(&d2, k, rational, q2[0], q2[1]) == RIGCAL_STATUS_OK &&
            residual2(&d2, target) < e2) {
            q[0] = q2[0];
            q[1] = q2[1];
            d = d2;
        }
    }
    /* Past the fold-over radius the model maps a second, outer ring of points onto the same
     * distorted points; Newton can land there. That is not the lens's inverse: the inverse lives
     * where the distorted radius still grows with the radius (slope > 0), the point is not flipped
     * through the centre (radial > 0) and the map keeps its orientation (det > 0). */
    if (!(d.radial > 0) || !(d.slope > 0) || !(det2(d.d_xy) > 0))
        return RIGCAL_STATUS_NOCONVERGE;
    p[0] = q[0];
    p[1] = q[1];
    if (out)
        *out = d;
    return RIGCAL_STATUS_OK;
}

/* The series start's result is kept only where the lens is far from flattening out (the distorted
 * radius growing at least this fast with the radius): nearer its fold the iteration from the
 * distorted point may fail, and a faster start must not find inverses that iteration would not
 * (test_camera_undistort_matches_newton_from_target). */
#define SERIES_SLOPE_MIN 0.1

/* Inverts the distortion by Newton's method. A radial-only lens starts where radial_start
 * certifies, else at the distorted point itself (close for the moderate distortion of real
 * lenses). Any other lens starts at the series inverse of its radial part (radial_series; for
 * decentring terms of real size within about 1e-3 of the root, which saves Newton two or three of
 * its five or six steps from the distorted point), and only if that fails to converge, or lands
 * outside the invertible region or near the fold (SERIES_SLOPE_MIN), at the distorted point. */
/* The squared residual at rounding level for `target`, below which the polishing step cannot
 * help. */
static inline double rounding2(const double target[2])
{
    const double rounding = 4 * DBL_EPSILON * (1 + fabs(target[0]) + fabs(target[1]));
    return rounding * rounding;
}

static inline rigcal_status_t undistort_newton(double p[2], distortion_t *out,
                                               const double k[NDIST], int rational,
                                               const double target[2])
{
    double q[2] = {target[0], target[1]};
    if (!rational && k[P1] == 0 && k[P2] == 0) {
        /* From a certified radial start the residual is usually at rounding level already, where
         * the polishing step cannot help; elsewhere it runs whenever the residual is not 0. */
        double polish_below = 0;
        if (radial_start(q, k, target))
            polish_below = rounding2(target);
        return undistort_from(p, out, k, rational, target, q, polish_below);
    }
    double b[4];
    radial_series(b, k);
    const double l = series_scale(b, target[0] * target[0] + target[1] * target[1]);
    if (l > 0 && l <= DBL_MAX) {
        double ps[2];
        distortion_t d;
        q[0] = target[0] * l;
        q[1] = target[1] * l;
        /* Newton's last step from within 1e-6 or so of the root usually lands at rounding
         * level: no polish then, as after the radial start. */
        if (undistort_from(ps, &d, k, rational, target, q, rounding2(target)) ==
                RIGCAL_STATUS_OK &&
            d.slope > SERIES_SLOPE_MIN) {
            p[0] = ps[0];
            p[1] = ps[1];
            if (out)
                *out = d;
            return RIGCAL_STATUS_OK;
        }
        q[0] = target[0];
        q[1] = target[1];
    }
    return undistort_from(p, out, k, rational, target, q, 0);
}

static rigcal_status_t undistort_core(double p[2], distortion_t *out, const double k[NDIST],
                                      const double target[2])
{
    if (k[K4] != 0 || k[K5] != 0 || k[K6] != 0)
        return undistort_newton(p, out, k, 1, target);
    return undistort_newton(p, out, k, 0, target);
}

/* ---- Many pixels at once: the radial-only case in blocks ---------------------------------------
 * For a radial-only brown5 lens (the case radial_start certifies) the steps the scalar path takes
 * for almost every pixel are fixed: the series, one or two Halley steps, the certificate, one
 * evaluation of the distortion that shows the residual at rounding level (so no Newton step and
 * no polish) and the fold-over checks. UNPROJECT_BLOCK pixels go through exactly these steps side
 * by side, without branches (the compiler may vectorise them): a step the scalar path would not
 * take is masked out, so each result has the scalar path's bits. A pixel that needs anything else
 * (a third Halley step, no certificate, Newton steps, the polish, a failed check) is redone by the
 * scalar path. */
#define UNPROJECT_BLOCK 8

/* Pixels to the distorted normalised targets, the inverse of the upper-triangular K, as in
 * camera_unproject_checked. */
static void pixel_target(double target[2], const rigcal_camera_t *c, const double uv[2])
{
    target[1] = (uv[1] - c->cy) / c->fy;
    target[0] = (uv[0] - c->cx - c->skew * target[1]) / c->fx;
}

/* UNPROJECT_BLOCK pixels of a radial-only brown5 camera. Sets `slow[j]` for the pixels left to
 * the scalar path; the others get `xy` (block-major pairs). */
static void unproject_radial_block(double *xy, int64_t slow[UNPROJECT_BLOCK],
                                   const rigcal_camera_t *c, const double *uv)
{
    const double *k = c->dist;
    const double k1 = k[K1], k2 = k[K2], k3 = k[K3], k11 = k1 * k1;
    const double b1 = -k1, b2 = 3 * k11 - k2, b3 = -12 * k11 * k1 + 8 * k1 * k2 - k3;
    const double b4 = 5 * (11 * k11 * k11 - 11 * k11 * k2 + 2 * k1 * k3 + k2 * k2);
    const double tol2 = UNDISTORT_TOL * UNDISTORT_TOL;
    double tx[UNPROJECT_BLOCK], ty[UNPROJECT_BLOCK], s0[UNPROJECT_BLOCK], l[UNPROJECT_BLOCK];
    int64_t ok[UNPROJECT_BLOCK], conv[UNPROJECT_BLOCK];
    for (int j = 0; j < UNPROJECT_BLOCK; ++j) {
        double t[2];
        pixel_target(t, c, uv + 2 * j);
        tx[j] = t[0];
        ty[j] = t[1];
    }
    for (int j = 0; j < UNPROJECT_BLOCK; ++j) {
        s0[j] = tx[j] * tx[j] + ty[j] * ty[j];
        ok[j] = (s0[j] > 0) & (s0[j] <= DBL_MAX);
        l[j] = 1 + s0[j] * (b1 + s0[j] * (b2 + s0[j] * (b3 + s0[j] * b4)));
        conv[j] = 0;
    }
    /* radial_start's Halley steps; the scalar path stops at the first converged one. */
    for (int step = 0; step < 2; ++step) {
        for (int j = 0; j < UNPROJECT_BLOCK; ++j) {
            const double lj = l[j], u = lj * lj * s0[j];
            const double radial = 1 + u * (k1 + u * (k2 + u * k3));
            const double d1 = k1 + u * (2 * k2 + u * 3 * k3);
            const double d2 = 2 * k2 + u * 6 * k3;
            const double h = lj * radial - 1, h1 = radial + 2 * u * d1;
            const double h2 = 2 * lj * s0[j] * (3 * d1 + 2 * u * d2);
            const double den = h1 * h1 - 0.5 * h * h2;
            const int64_t good = (h1 > RADIAL_SLOPE_MIN) & (lj > 0) & (den > 0);
            const int64_t active = conv[j] == 0;
            const double dl = h * h1 / den, ln = lj - dl;
            ok[j] &= (active == 0) | good;
            l[j] = active & good ? ln : lj;
            conv[j] |= active & good & (fabs(dl) <= 1e-7 * ln);
        }
    }
    for (int j = 0; j < UNPROJECT_BLOCK; ++j) {
        const double lj = l[j];
        /* radial_start's certificate, as there. */
        const double s1 = lj * lj * s0[j], lo = s0[j] < s1 ? s0[j] : s1,
                     hi = s0[j] < s1 ? s1 : s0[j];
        const double fp_lo = 1 + lo * (3 * k1 + lo * (5 * k2 + lo * 7 * k3));
        const double fp_hi = 1 + hi * (3 * k1 + hi * (5 * k2 + hi * 7 * k3));
        const double g_lo = 6 * k1 + lo * (20 * k2 + lo * 42 * k3);
        const double g_hi = 6 * k1 + hi * (20 * k2 + hi * 42 * k3);
        const double gp_lo = 20 * k2 + 84 * k3 * lo, gp_hi = 20 * k2 + 84 * k3 * hi;
        const double radial0 = 1 + s0[j] * (k1 + s0[j] * (k2 + s0[j] * k3));
        const int64_t cert = (fp_lo > RADIAL_SLOPE_MIN) & (fp_hi > RADIAL_SLOPE_MIN) &
                             (radial0 > 0) & (gp_lo * gp_hi >= 0) &
                             (s0[j] < s1 ? (g_lo <= 0) & (g_hi <= 0) : (g_lo >= 0) & (g_hi >= 0));
        /* The distortion at the start (distort_newton without the zero tangential terms: the
         * same values), its residual and the fold-over checks. */
        const double x = tx[j] * lj, y = ty[j] * lj;
        const double r2 = x * x + y * y;
        const double radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3));
        const double dradial = k1 + r2 * (2 * k2 + 3 * r2 * k3);
        const double ex = x * radial - tx[j], ey = y * radial - ty[j], e2 = ex * ex + ey * ey;
        const double j00 = radial + 2 * x * x * dradial, j01 = 2 * (x * y) * dradial;
        const double j11 = radial + 2 * y * y * dradial, slope = radial + 2 * r2 * dradial;
        const double rounding = 4 * DBL_EPSILON * (1 + fabs(tx[j]) + fabs(ty[j]));
        const int64_t done = ok[j] & conv[j] & (lj > 0) & (lj <= DBL_MAX) & cert &
                             (e2 <= tol2) & (e2 <= rounding * rounding) & (radial > 0) &
                             (slope > 0) & (j00 * j11 - j01 * j01 > 0);
        slow[j] = !done;
        xy[2 * j] = x;
        xy[2 * j + 1] = y;
    }
}

/* Distortion evaluations the Newton block below takes side by side (about 3 for real lenses from
 * the series start: quadratic convergence to 1e-12); a pixel that has not converged by then is
 * left to the scalar path. */
#define NEWTON_BLOCK_EVALS 8

/* The lanes of the Newton block: with GCC and clang, vectors of NEWTON_LANES doubles (generic
 * vector extensions: one SSE2 register on x86-64, one NEON register on aarch64, scalar code where
 * the target has no double vectors, as armhf; 4 or 8 doubles were slower on x86-64, where they
 * spill and their compares are scalarised), whose arithmetic is the scalar arithmetic lane by lane
 * (IEEE operations written in the scalar path's order; GCC does not contract them into FMAs in ISO
 * C mode), so each lane has the scalar path's bits; elsewhere one lane of plain doubles. Masks are
 * 0 or all ones (vector comparisons give these; LANE_MASK makes them of scalar comparisons). */
#if defined(__GNUC__) && !defined(RIGCAL_NO_VECTOR_EXT)
#define NEWTON_LANES 2
typedef double lane_d __attribute__((vector_size(NEWTON_LANES * sizeof(double))));
typedef int64_t lane_m __attribute__((vector_size(NEWTON_LANES * sizeof(int64_t))));
#define LANE_MASK(c) ((lane_m)(c))
#define LANE_SEL(m, a, b) ((lane_d)(((m) & (lane_m)(a)) | (~(m) & (lane_m)(b))))
#define LANE_ABS(v) ((lane_d)((lane_m)(v) & INT64_MAX))
#define LANES_INLINE inline __attribute__((always_inline))
#else
#define NEWTON_LANES 1
typedef double lane_d;
typedef int64_t lane_m;
#define LANE_MASK(c) (-(int64_t)(c))
#define LANE_SEL(m, a, b) ((m) ? (a) : (b))
#define LANE_ABS(v) fabs(v)
#define LANES_INLINE inline
#endif

/* Nonzero where any of the block's lanes in `m` is set. */
static inline int lane_any(const int64_t m[UNPROJECT_BLOCK])
{
    int64_t any = 0;
    for (int j = 0; j < UNPROJECT_BLOCK; ++j)
        any |= m[j];
    return any != 0;
}

/* The Newton block's lane state: the point, what the fold-over checks need of the distortion
 * evaluated there (the symmetric Jacobian's j00 j01 j11, radial, slope) and the masks: still
 * iterating, failed (an evaluation, a singular Jacobian, a non-finite step). */
typedef struct {
    double qx[UNPROJECT_BLOCK], qy[UNPROJECT_BLOCK];
    double j00[UNPROJECT_BLOCK], j01[UNPROJECT_BLOCK], j11[UNPROJECT_BLOCK];
    double radial[UNPROJECT_BLOCK], slope[UNPROJECT_BLOCK];
    int64_t active[UNPROJECT_BLOCK], bad[UNPROJECT_BLOCK];
} newton_lanes_t;

/* distort_newton over lanes at (x, y), the same operations in the same order; `bad` gets the
 * lanes whose rational denominator distort_eval finds degenerate. */
typedef struct {
    lane_d dx, dy, j00, j01, j11, radial, slope;
} lane_distortion_t;

static LANES_INLINE void lanes_distort(lane_distortion_t *d, lane_m *bad, const double k[NDIST],
                                 int rational, const lane_d *xp, const lane_d *yp)
{
    const lane_d x = *xp, y = *yp;
    const double k1 = k[K1], k2 = k[K2], k3 = k[K3], p1 = k[P1], p2 = k[P2];
    const lane_d r2 = x * x + y * y;
    const lane_d a = 1 + r2 * (k1 + r2 * (k2 + r2 * k3));
    const lane_d da = k1 + r2 * (2 * k2 + 3 * r2 * k3);
    lane_d radial = a, dradial = da;
    if (rational) {
        const double k4 = k[K4], k5 = k[K5], k6 = k[K6];
        const lane_d b = 1 + r2 * (k4 + r2 * (k5 + r2 * k6));
        const lane_d b_size = 1 + r2 * (fabs(k4) + r2 * (fabs(k5) + r2 * fabs(k6)));
        *bad |= ~LANE_MASK(LANE_ABS(b) > 4 * DBL_EPSILON * b_size);
        const lane_d ib = 1 / b;
        const lane_d db = k4 + r2 * (2 * k5 + 3 * r2 * k6);
        radial = a * ib;
        dradial = (da - radial * db) * ib;
    }
    const lane_d xy = x * y;
    d->dx = x * radial + 2 * p1 * xy + p2 * (r2 + 2 * x * x);
    d->dy = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * xy;
    d->j00 = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x;
    d->j01 = 2 * xy * dradial + 2 * p1 * x + 2 * p2 * y;
    d->j11 = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x;
    d->radial = radial;
    d->slope = radial + 2 * r2 * dradial;
}

/* det2_is_regular of the lanes' Jacobians, with det2 in `det`. */
static LANES_INLINE void lanes_regular(lane_m *regular, lane_d *det, const lane_distortion_t *d)
{
    *det = d->j00 * d->j11 - d->j01 * d->j01;
    *regular = LANE_MASK(LANE_ABS(*det) > 4 * DBL_EPSILON * (LANE_ABS(d->j00 * d->j11) +
                                                              LANE_ABS(d->j01 * d->j01)));
}

/* The block's NEWTON_GROUPS groups of NEWTON_LANES lanes go through each step together, so that
 * their independent divisions overlap. */
#define NEWTON_GROUPS (UNPROJECT_BLOCK / NEWTON_LANES)

/* The block's lanes through undistort_from from the starts in `s` (qx, qy) towards the targets
 * (tx, ty): at most NEWTON_BLOCK_EVALS evaluations, then the polish (below rounding2 none, as
 * undistort_newton's series start), with distort_newton, residual2, det2_is_regular and
 * newton_step over lanes, the same operations in the same order. A lane stops where the scalar
 * path stops (its residual within the tolerance) and keeps its point while the others go on; a
 * converged lane is evaluated again at its unchanged point, which gives the same values. */
static inline void newton_lanes(newton_lanes_t *s, const double k[NDIST], int rational,
                                const double *txp, const double *typ)
{
    enum { G = NEWTON_GROUPS };
    const double tol2 = UNDISTORT_TOL * UNDISTORT_TOL;
    lane_d tx[G], ty[G], x[G], y[G], ex[G], ey[G], e2[G], det[G];
    lane_m active[G], bad[G], go[G], regular[G];
    lane_distortion_t d[G];
    int64_t any[UNPROJECT_BLOCK];
    memcpy(tx, txp, sizeof tx);
    memcpy(ty, typ, sizeof ty);
    memcpy(x, s->qx, sizeof x);
    memcpy(y, s->qy, sizeof y);
    memcpy(active, s->active, sizeof active);
    memcpy(bad, s->bad, sizeof bad);
    for (int it = 0; it < NEWTON_BLOCK_EVALS; ++it) {
        for (int g = 0; g < G; ++g) {
            lanes_distort(&d[g], &bad[g], k, rational, &x[g], &y[g]);
            ex[g] = d[g].dx - tx[g];
            ey[g] = d[g].dy - ty[g];
            e2[g] = ex[g] * ex[g] + ey[g] * ey[g];
            go[g] = active[g] & ~bad[g] & ~LANE_MASK(e2[g] <= tol2);
            active[g] = go[g];
        }
        memcpy(any, go, sizeof any);
        if (!lane_any(any))
            break;
        for (int g = 0; g < G; ++g) {
            lanes_regular(&regular[g], &det[g], &d[g]);
            bad[g] |= go[g] & ~regular[g];
            const lane_d idet = 1 / det[g];
            const lane_d sx = x[g] - idet * (d[g].j11 * ex[g] - d[g].j01 * ey[g]);
            const lane_d sy = y[g] - idet * (-d[g].j01 * ex[g] + d[g].j00 * ey[g]);
            const lane_m take = go[g] & regular[g];
            x[g] = LANE_SEL(take, sx, x[g]);
            y[g] = LANE_SEL(take, sy, y[g]);
            /* isfinite: v - v is 0 for finite v, NaN for infinities and NaN. */
            bad[g] |= take & ~(LANE_MASK(sx - sx == 0) & LANE_MASK(sy - sy == 0));
            active[g] = take;
        }
    }
    lane_m polish[G];
    for (int g = 0; g < G; ++g) {
        const lane_d rounding = 4 * DBL_EPSILON * (1 + LANE_ABS(tx[g]) + LANE_ABS(ty[g]));
        lanes_regular(&regular[g], &det[g], &d[g]);
        polish[g] =
            ~active[g] & ~bad[g] & LANE_MASK(e2[g] > rounding * rounding) & regular[g];
    }
    memcpy(any, polish, sizeof any);
    if (lane_any(any)) {
        for (int g = 0; g < G; ++g) {
            lane_m bad2 = bad[g];
            lane_distortion_t d2;
            const lane_d idet = 1 / det[g];
            const lane_d sx = x[g] - idet * (d[g].j11 * ex[g] - d[g].j01 * ey[g]);
            const lane_d sy = y[g] - idet * (-d[g].j01 * ex[g] + d[g].j00 * ey[g]);
            lanes_distort(&d2, &bad2, k, rational, &sx, &sy);
            const lane_d ex2 = d2.dx - tx[g], ey2 = d2.dy - ty[g];
            const lane_m take = polish[g] & ~bad2 & LANE_MASK(ex2 * ex2 + ey2 * ey2 < e2[g]);
            x[g] = LANE_SEL(take, sx, x[g]);
            y[g] = LANE_SEL(take, sy, y[g]);
            d[g].j00 = LANE_SEL(take, d2.j00, d[g].j00);
            d[g].j01 = LANE_SEL(take, d2.j01, d[g].j01);
            d[g].j11 = LANE_SEL(take, d2.j11, d[g].j11);
            d[g].radial = LANE_SEL(take, d2.radial, d[g].radial);
            d[g].slope = LANE_SEL(take, d2.slope, d[g].slope);
        }
    }
    memcpy(s->qx, x, sizeof x);
    memcpy(s->qy, y, sizeof y);
    for (int g = 0; g < G; ++g) {
        memcpy(s->j00 + g * NEWTON_LANES, &d[g].j00, sizeof d[g].j00);
        memcpy(s->j01 + g * NEWTON_LANES, &d[g].j01, sizeof d[g].j01);
        memcpy(s->j11 + g * NEWTON_LANES, &d[g].j11, sizeof d[g].j11);
        memcpy(s->radial + g * NEWTON_LANES, &d[g].radial, sizeof d[g].radial);
        memcpy(s->slope + g * NEWTON_LANES, &d[g].slope, sizeof d[g].slope);
    }
    memcpy(s->active, active, sizeof active);
    memcpy(s->bad, bad, sizeof bad);
}

/* UNPROJECT_BLOCK pixels of any other lens (decentring terms, a rational denominator): the
 * scalar path's Newton iteration from its first start (undistort_newton's series start) and its
 * polish by newton_lanes, the pixels side by side so that their independent iterations overlap
 * instead of waiting on each other's divisions, then its fold-over checks, so each result has the
 * scalar path's bits. Sets `slow[j]` for the pixels left to the scalar path (not converged within
 * NEWTON_BLOCK_EVALS, an evaluation or Jacobian failure, a failed check: the scalar path then
 * gives them their status); the others get `xy` (block-major pairs). */
static void unproject_newton_block(double *xy, int64_t slow[UNPROJECT_BLOCK],
                                   const rigcal_camera_t *c, int rational, const double *uv)
{
    const double *k = c->dist;
    double tx[UNPROJECT_BLOCK], ty[UNPROJECT_BLOCK], b[4];
    newton_lanes_t s;
    radial_series(b, k);
    for (int j = 0; j < UNPROJECT_BLOCK; ++j) {
        double t[2];
        pixel_target(t, c, uv + 2 * j);
        tx[j] = t[0];
        ty[j] = t[1];
        /* undistort_newton's first start; a pixel without it goes to the scalar path. */
        const double l = series_scale(b, t[0] * t[0] + t[1] * t[1]);
        s.qx[j] = t[0] * l;
        s.qy[j] = t[1] * l;
        s.active[j] = -1;
        s.bad[j] = -(int64_t)!(l > 0 && l <= DBL_MAX);
    }
    if (rational)
        newton_lanes(&s, k, 1, tx, ty);
    else
        newton_lanes(&s, k, 0, tx, ty);
    for (int j = 0; j < UNPROJECT_BLOCK; ++j) {
        /* undistort_from's checks. */
        const double det = s.j00[j] * s.j11[j] - s.j01[j] * s.j01[j];
        slow[j] = s.active[j] | s.bad[j] | !(s.radial[j] > 0) | !(s.slope[j] > SERIES_SLOPE_MIN) |
                  !(det > 0);
        xy[2 * j] = s.qx[j];
        xy[2 * j + 1] = s.qy[j];
    }
}

void camera_unproject_many(double *xy, rigcal_status_t *status, const rigcal_camera_t *camera,
                           const double *uv, size_t n)
{
    const double *k = camera->dist;
    const int rational = k[K4] != 0 || k[K5] != 0 || k[K6] != 0;
    const int distorted = rational || k[K1] != 0 || k[K2] != 0 || k[K3] != 0 || k[P1] != 0 ||
                          k[P2] != 0;
    const int radial = !rational && k[P1] == 0 && k[P2] == 0 && distorted;
    size_t i = 0;
    if (distorted) {
        for (; i + UNPROJECT_BLOCK <= n; i += UNPROJECT_BLOCK) {
            int64_t slow[UNPROJECT_BLOCK];
            if (radial)
                unproject_radial_block(xy + 2 * i, slow, camera, uv + 2 * i);
            else
                unproject_newton_block(xy + 2 * i, slow, camera, rational, uv + 2 * i);
            for (int j = 0; j < UNPROJECT_BLOCK; ++j) {
                status[i + j] = RIGCAL_STATUS_OK;
                if (slow[j])
                    status[i + j] =
                        camera_unproject_checked(xy + 2 * (i + j), NULL, camera, uv + 2 * (i + j));
            }
        }
    }
    for (; i < n; ++i)
        status[i] = camera_unproject_checked(xy + 2 * i, NULL, camera, uv + 2 * i);
}

rigcal_status_t rigcal_camera_undistort(double undistorted[2], const rigcal_camera_t *camera,
                                        const double distorted[2])
{
    if (!undistorted || !distorted || rigcal_camera_check(camera) != RIGCAL_STATUS_OK)
        return RIGCAL_STATUS_INVAL;
    if (!isfinite(distorted[0]) || !isfinite(distorted[1]))
        return RIGCAL_STATUS_INVAL;
    return undistort_core(undistorted, NULL, camera->dist, distorted);
}

/* Projection of a normalised undistorted point of an already checked camera. `d_xy` (2x2, may be
 * NULL) is d(u,v)/d(x',y'); `d_params` as rigcal_camera_project. */
static rigcal_status_t project_normalised(double uv[2], double d_xy[4], double *d_params,
                                          const rigcal_camera_t *c, double x, double y)
{
    distortion_t d;
    double d_dist[2 * NDIST], xd, yd;
    const double *k = c->dist;
    if (!d_xy && !d_params) {
        /* The point alone: distort_eval's values without its Jacobian (and without the rational
         * denominator when there is none). */
        double r2 = x * x + y * y, q[2];
        double radial = 1 + r2 * (k[K1] + r2 * (k[K2] + r2 * k[K3]));
        if (k[K4] != 0 || k[K5] != 0 || k[K6] != 0) {
            double b = 1 + r2 * (k[K4] + r2 * (k[K5] + r2 * k[K6]));
            double b_size = 1 + r2 * (fabs(k[K4]) + r2 * (fabs(k[K5]) + r2 * fabs(k[K6])));
            if (!(fabs(b) > 4 * DBL_EPSILON * b_size))
                return RIGCAL_STATUS_DEGENERATE;
            double ib = 1 / b;
            radial = radial * ib;
        }
        distort_apply(q, k, x, y, r2, radial);
        xd = q[0];
        yd = q[1];
    } else {
        rigcal_status_t st = distort_eval(&d, d_params ? d_dist : NULL, k, x, y);
        if (st != RIGCAL_STATUS_OK)
            return st;
        xd = d.xy[0];
        yd = d.xy[1];
    }
    double u = c->fx * xd + c->skew * yd + c->cx;
    double v = c->fy * yd + c->cy;
    /* Far off-axis points overflow; they are as unprojectable as points on the camera plane. */
    if (!isfinite(u) || !isfinite(v))
        return RIGCAL_STATUS_DEGENERATE;
    uv[0] = u;
    uv[1] = v;
    if (d_xy) {
        /* d(u,v)/d(x'',y'') is the upper-triangular K block [fx skew; 0 fy]. */
        d_xy[0] = c->fx * d.d_xy[0] + c->skew * d.d_xy[2];
        d_xy[1] = c->fx * d.d_xy[1] + c->skew * d.d_xy[3];
        d_xy[2] = c->fy * d.d_xy[2];
        d_xy[3] = c->fy * d.d_xy[3];
    }
    if (d_params) {
        int n = rigcal_model_param_count(c->model);
        double *du = d_params, *dv = d_params + n;
        /* fx fy cx cy skew */
        du[0] = xd;
        du[1] = 0;
        du[2] = 1;
        du[3] = 0;
        du[4] = yd;
        dv[0] = 0;
        dv[1] = yd;
        dv[2] = 0;
        dv[3] = 1;
        dv[4] = 0;
        for (int j = PINHOLE_PARAMS; j < n; ++j) {
            int i = j - PINHOLE_PARAMS;
            du[j] = c->fx * d_dist[i] + c->skew * d_dist[NDIST + i];
            dv[j] = c->fy * d_dist[NDIST + i];
        }
    }
    return RIGCAL_STATUS_OK;
}

rigcal_status_t camera_project_checked(double uv[2], double d_point[6], double *d_params,
                                       const rigcal_camera_t *camera, const double p[3])
{
    if (!(p[2] > 0))
        return RIGCAL_STATUS_DEGENERATE;
    double iz = 1 / p[2];
    double x = p[0] * iz, y = p[1] * iz;
    if (!isfinite(x) || !isfinite(y))
        return RIGCAL_STATUS_DEGENERATE;
    double d_xy[4];
    rigcal_status_t st = project_normalised(uv, d_point ? d_xy : NULL, d_params, camera, x, y);
    if (st != RIGCAL_STATUS_OK || !d_point)
        return st;
    /* d(x',y')/d(X,Y,Z) = [1/Z 0 -x'/Z; 0 1/Z -y'/Z]. */
    for (int r = 0; r < 2; ++r) {
        d_point[3 * r + 0] = d_xy[2 * r + 0] * iz;
        d_point[3 * r + 1] = d_xy[2 * r + 1] * iz;
        d_point[3 * r + 2] = -(d_xy[2 * r + 0] * x + d_xy[2 * r + 1] * y) * iz;
    }
    return RIGCAL_STATUS_OK;
}

static int all_finite(const double *v, int n)
{
    for (int i = 0; i < n; ++i) {
        if (!isfinite(v[i]))
            return 0;
    }
    return 1;
}

rigcal_status_t rigcal_camera_project(double uv[2], double d_point[6], double *d_params,
                                      const rigcal_camera_t *camera, const double point[3])
{
    if (!uv || !point || rigcal_camera_check(camera) != RIGCAL_STATUS_OK || !all_finite(point, 3))
        return RIGCAL_STATUS_INVAL;
    return camera_project_checked(uv, d_point, d_params, camera, point);
}

rigcal_status_t rigcal_camera_project_pose(double uv[2], double d_rt[12], double d_point[6],
                                           double *d_params, const rigcal_camera_t *camera,
                                           const double rt_camera_frame[6], const double point[3])
{
    if (!uv || !point || !rt_camera_frame || rigcal_camera_check(camera) != RIGCAL_STATUS_OK ||
        !all_finite(point, 3) || !all_finite(rt_camera_frame, 6))
        return RIGCAL_STATUS_INVAL;
    double pc[3], dpc_rt[18], dpc_point[9], duv_pc[6];
    int chain = d_rt || d_point;
    rigcal_pose_transform(pc, d_rt ? dpc_rt : NULL, d_point ? dpc_point : NULL, rt_camera_frame,
                          point);
    rigcal_status_t st = camera_project_checked(uv, chain ? duv_pc : NULL, d_params, camera, pc);
    if (st != RIGCAL_STATUS_OK)
        return st;
    /* Chain rule: d uv/d rt = d uv/d pc * d pc/d rt, and likewise for the point. */
    for (int r = 0; r < 2; ++r) {
        const double *g = duv_pc + 3 * r;
        if (d_rt) {
            for (int j = 0; j < 6; ++j)
                d_rt[6 * r + j] = g[0] * dpc_rt[j] + g[1] * dpc_rt[6 + j] + g[2] * dpc_rt[12 + j];
        }
        if (d_point) {
            for (int j = 0; j < 3; ++j)
                d_point[3 * r + j] =
                    g[0] * dpc_point[j] + g[1] * dpc_point[3 + j] + g[2] * dpc_point[6 + j];
        }
    }
    return RIGCAL_STATUS_OK;
}

rigcal_status_t rigcal_camera_unproject(double normalised[2], double d_uv[4],
                                        const rigcal_camera_t *camera, const double uv[2])
{
    if (!normalised || !uv || rigcal_camera_check(camera) != RIGCAL_STATUS_OK || !all_finite(uv, 2))
        return RIGCAL_STATUS_INVAL;
    return camera_unproject_checked(normalised, d_uv, camera, uv);
}

rigcal_status_t camera_unproject_checked(double normalised[2], double d_uv[4],
                                         const rigcal_camera_t *camera, const double uv[2])
{
    const rigcal_camera_t *c = camera;
    double target[2];
    pixel_target(target, c, uv);
    double p[2];
    distortion_t d;
    rigcal_status_t st = undistort_core(p, &d, c->dist, target);
    if (st != RIGCAL_STATUS_OK)
        return st;
    normalised[0] = p[0];
    normalised[1] = p[1];
    if (d_uv) {
        /* d(x',y')/d(u,v) = J^-1 * d(x'',y'')/d(u,v), J the distortion Jacobian at the solution
         * (inverse function theorem); undistort_core guarantees det J > 0. */
        double idet = 1 / det2(d.d_xy);
        double ji[4] = {d.d_xy[3] * idet, -d.d_xy[1] * idet, -d.d_xy[2] * idet, d.d_xy[0] * idet};
        double kx = 1 / c->fx, kxy = -c->skew / (c->fx * c->fy), ky = 1 / c->fy;
        d_uv[0] = ji[0] * kx;
        d_uv[1] = ji[0] * kxy + ji[1] * ky;
        d_uv[2] = ji[2] * kx;
        d_uv[3] = ji[2] * kxy + ji[3] * ky;
    }
    return RIGCAL_STATUS_OK;
}

void rigcal_camera_pinhole(double uv[2], const rigcal_camera_t *camera, const double normalised[2])
{
    double x = normalised[0], y = normalised[1];
    uv[0] = camera->fx * x + camera->skew * y + camera->cx;
    uv[1] = camera->fy * y + camera->cy;
}
