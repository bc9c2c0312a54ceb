/* SPDX-License-Identifier: MIT */
/* Small plane-geometry helpers for identification: homographies, circle conics, ellipses. */
#include "identify_geom.h"

#include <math.h>
#include <string.h>

int ig_solve(double *a, double *b, int n)
{
    for (int col = 0; col < n; col++) {
        int piv = col;
        for (int r = col + 1; r < n; r++)
            if (fabs(a[r * n + col]) > fabs(a[piv * n + col]))
                piv = r;
        double scale = 0.0;
        for (int k = 0; k < n; k++)
            scale = fmax(scale, fabs(a[col * n + k]));
        if (!(fabs(a[piv * n + col]) > 1e-14 * fmax(scale, 1e-300)))
            return -1;
        if (piv != col) {
            for (int k = 0; k < n; k++) {
                double t = a[col * n + k];
                a[col * n + k] = a[piv * n + k];
                a[piv * n + k] = t;
            }
            double t = b[col];
            b[col] = b[piv];
            b[piv] = t;
        }
        for (int r = col + 1; r < n; r++) {
            double f = a[r * n + col] / a[col * n + col];
            if (f == 0.0)
                continue;
            for (int k = col; k < n; k++)
                a[r * n + k] -= f * a[col * n + k];
            b[r] -= f * b[col];
        }
    }
    for (int r = n - 1; r >= 0; r--) {
        double s = b[r];
        for (int k = r + 1; k < n; k++)
            s -= a[r * n + k] * b[k];
        b[r] = s / a[r * n + r];
        if (!isfinite(b[r]))
            return -1;
    }
    return 0;
}

int ig_inv3(double out[9], const double m[9])
{
    double c0 = m[4] * m[8] - m[5] * m[7];
    double c1 = m[5] * m[6] - m[3] * m[8];
    double c2 = m[3] * m[7] - m[4] * m[6];
    double det = m[0] * c0 + m[1] * c1 + m[2] * c2;
    double norm = 0.0;
    for (int k = 0; k < 9; k++)
        norm = fmax(norm, fabs(m[k]));
    if (!(fabs(det) > 1e-300) || !(fabs(det) > 1e-15 * norm * norm * norm))
        return -1;
    double id = 1.0 / det;
    out[0] = c0 * id;
    out[1] = (m[2] * m[7] - m[1] * m[8]) * id;
    out[2] = (m[1] * m[5] - m[2] * m[4]) * id;
    out[3] = c1 * id;
    out[4] = (m[0] * m[8] - m[2] * m[6]) * id;
    out[5] = (m[2] * m[3] - m[0] * m[5]) * id;
    out[6] = c2 * id;
    out[7] = (m[1] * m[6] - m[0] * m[7]) * id;
    out[8] = (m[0] * m[4] - m[1] * m[3]) * id;
    return 0;
}

void ig_mul3(double out[9], const double a[9], const double b[9])
{
    double t[9];
    for (int r = 0; r < 3; r++)
        for (int c = 0; c < 3; c++)
            t[r * 3 + c] = a[r * 3] * b[c] + a[r * 3 + 1] * b[3 + c] + a[r * 3 + 2] * b[6 + c];
    memcpy(out, t, sizeof t);
}

/* Hartley's normalisation: centroid to the origin, mean distance sqrt(2). */
static int normaliser(double t[9], const double (*p)[2], const double *w, size_t n)
{
    double sw = 0.0, mx = 0.0, my = 0.0;
    for (size_t k = 0; k < n; k++) {
        double wk = w ? w[k] : 1.0;
        sw += wk;
        mx += wk * p[k][0];
        my += wk * p[k][1];
    }
    if (!(sw > 0.0))
        return -1;
    mx /= sw;
    my /= sw;
    double md = 0.0;
    for (size_t k = 0; k < n; k++)
        md += (w ? w[k] : 1.0) * ig_len(p[k][0] - mx, p[k][1] - my);
    md /= sw;
    if (!(md > 0.0) || !isfinite(md))
        return -1;
    double s = sqrt(2.0) / md;
    double tt[9] = {s, 0, -s * mx, 0, s, -s * my, 0, 0, 1};
    memcpy(t, tt, sizeof tt);
    return 0;
}

int ig_homography_fit(double h[9], const double (*src)[2], const double (*dst)[2], const double *w,
                      size_t n)
{
    if (n < 4)
        return -1;
    double ts[9], td[9];
    if (normaliser(ts, src, w, n) || normaliser(td, dst, w, n))
        return -1;
    double ata[64] = {0}, atb[8] = {0};
    for (size_t k = 0; k < n; k++) {
        double wk = w ? w[k] : 1.0;
        double x = ts[0] * src[k][0] + ts[2], y = ts[4] * src[k][1] + ts[5];
        double u = td[0] * dst[k][0] + td[2], v = td[4] * dst[k][1] + td[5];
        double r1[8] = {x, y, 1, 0, 0, 0, -x * u, -y * u};
        double r2[8] = {0, 0, 0, x, y, 1, -x * v, -y * v};
        for (int i = 0; i < 8; i++) {
            for (int j = i; j < 8; j++)
                ata[i * 8 + j] += wk * (r1[i] * r1[j] + r2[i] * r2[j]);
            atb[i] += wk * (r1[i] * u + r2[i] * v);
        }
    }
    for (int i = 0; i < 8; i++)
        for (int j = 0; j < i; j++)
            ata[i * 8 + j] = ata[j * 8 + i];
    if (ig_solve(ata, atb, 8))
        return -1;
    double hn[9] = {atb[0], atb[1], atb[2], atb[3], atb[4], atb[5], atb[6], atb[7], 1.0};
    double tdi[9];
    if (ig_inv3(tdi, td))
        return -1;
    ig_mul3(h, tdi, hn);
    ig_mul3(h, h, ts);
    if (!(fabs(h[8]) > 1e-300))
        return -1;
    double s = 1.0 / h[8];
    for (int k = 0; k < 9; k++) {
        h[k] *= s;
        if (!isfinite(h[k]))
            return -1;
    }
    return 0;
}

int ig_homography_apply(double out[2], const double h[9], double x, double y)
{
    double wz = h[6] * x + h[7] * y + h[8];
    if (!(fabs(wz) > 1e-300))
        return -1;
    out[0] = (h[0] * x + h[1] * y + h[2]) / wz;
    out[1] = (h[3] * x + h[4] * y + h[5]) / wz;
    return isfinite(out[0]) && isfinite(out[1]) ? 0 : -1;
}

int ig_homography_jacobian(double jac[4], const double h[9], double x, double y)
{
    double wz = h[6] * x + h[7] * y + h[8];
    if (!(fabs(wz) > 1e-300))
        return -1;
    double u = (h[0] * x + h[1] * y + h[2]) / wz;
    double v = (h[3] * x + h[4] * y + h[5]) / wz;
    jac[0] = (h[0] - u * h[6]) / wz;
    jac[1] = (h[1] - u * h[7]) / wz;
    jac[2] = (h[3] - v * h[6]) / wz;
    jac[3] = (h[4] - v * h[7]) / wz;
    return 0;
}

int ig_circle_image(ig_ellipse_t *out, const double h[9], double x, double y, double r)
{
    double hi[9];
    if (ig_inv3(hi, h))
        return -1;
    double c[9] = {1, 0, -x, 0, 1, -y, -x, -y, x * x + y * y - r * r};
    /* Q = H^-T C H^-1 */
    double t[9], q[9], hit[9];
    ig_mul3(t, c, hi);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            hit[i * 3 + j] = hi[j * 3 + i];
    ig_mul3(q, hit, t);
    double det2 = q[0] * q[4] - q[1] * q[3];
    if (!(fabs(det2) > 0.0))
        return -1;
    double a01 = 0.5 * (q[1] + q[3]);
    double b0 = 0.5 * (q[2] + q[6]), b1 = 0.5 * (q[5] + q[7]);
    double cx = -(q[4] * b0 - a01 * b1) / det2;
    double cy = -(q[0] * b1 - a01 * b0) / det2;
    double f = b0 * cx + b1 * cy + q[8];
    if (!(f != 0.0))
        return -1;
    /* (p - c)^T S (p - c) = 1 with S = Q2 / -f; E = S^-1. */
    double s0 = q[0] / -f, s1 = a01 / -f, s2 = q[4] / -f;
    double ds = s0 * s2 - s1 * s1;
    if (!(s0 > 0.0) || !(ds > 0.0))
        return -1;
    out->c[0] = cx;
    out->c[1] = cy;
    out->e[0] = s2 / ds;
    out->e[1] = -s1 / ds;
    out->e[2] = s0 / ds;
    return isfinite(out->e[0]) && isfinite(out->e[2]) && isfinite(cx) && isfinite(cy) ? 0 : -1;
}

int ig_shape_compare(double *size, double *aniso, const double a[3], const double b[3])
{
    double da = a[0] * a[2] - a[1] * a[1];
    double db = b[0] * b[2] - b[1] * b[1];
    if (!(da > 0.0) || !(db > 0.0))
        return -1;
    /* a^-1 b: trace = (a2 b0 - 2 a1 b1 + a0 b2) / da, det = db / da. */
    double tr = (a[2] * b[0] - 2.0 * a[1] * b[1] + a[0] * b[2]) / da;
    double det = db / da;
    double disc = sqrt(fmax(0.0, 0.25 * tr * tr - det));
    double l1 = 0.5 * tr + disc, l2 = 0.5 * tr - disc;
    if (!(l2 > 0.0))
        return -1;
    *size = sqrt(sqrt(det));
    *aniso = sqrt(l1 / l2);
    return 0;
}

void ig_sqrt2(double out[3], const double m[3])
{
    double sd = sqrt(fmax(0.0, m[0] * m[2] - m[1] * m[1]));
    double t = sqrt(m[0] + m[2] + 2.0 * sd);
    out[0] = (m[0] + sd) / t;
    out[1] = m[1] / t;
    out[2] = (m[2] + sd) / t;
}

void ig_invsqrt2(double out[3], const double m[3])
{
    double s[3];
    ig_sqrt2(s, m);
    double d = s[0] * s[2] - s[1] * s[1];
    out[0] = s[2] / d;
    out[1] = -s[1] / d;
    out[2] = s[0] / d;
}

/* The residuals f (2n, normalised units) of the homography fitted from src to the points dst
 * (normalised) undistorted by p = (cx, cy, lambda); u receives the undistorted points. */
static int radial_eval(double *f, double (*u)[2], const double p[3], const double (*src)[2],
                       const double (*dst)[2], size_t n)
{
    for (size_t k = 0; k < n; k++) {
        double dx = dst[k][0] - p[0], dy = dst[k][1] - p[1];
        double q = p[2] * (dx * dx + dy * dy);
        /* beyond these the model folds over (its radial magnification changes sign) */
        if (!(1.0 + q > 0.0) || !(1.0 - q > 0.0))
            return -1;
        u[k][0] = p[0] + dx / (1.0 + q);
        u[k][1] = p[1] + dy / (1.0 + q);
    }
    double h[9];
    if (ig_homography_fit(h, src, (const double(*)[2])u, NULL, n))
        return -1;
    for (size_t k = 0; k < n; k++) {
        double pr[2];
        if (ig_homography_apply(pr, h, src[k][0], src[k][1]))
            return -1;
        f[2 * k] = pr[0] - u[k][0];
        f[2 * k + 1] = pr[1] - u[k][1];
    }
    return 0;
}

static double sum_sq(const double *f, size_t m)
{
    double s = 0.0;
    for (size_t k = 0; k < m; k++)
        s += f[k] * f[k];
    return s;
}

/* Centroid `m` and RMS distance `s` from it of n points; nonzero when they coincide. */
static int normalise_points(double m[2], double *s, const double (*p)[2], size_t n)
{
    m[0] = m[1] = 0.0;
    for (size_t k = 0; k < n; k++) {
        m[0] += p[k][0];
        m[1] += p[k][1];
    }
    m[0] /= (double)n;
    m[1] /= (double)n;
    double v = 0.0;
    for (size_t k = 0; k < n; k++)
        v += (p[k][0] - m[0]) * (p[k][0] - m[0]) + (p[k][1] - m[1]) * (p[k][1] - m[1]);
    *s = sqrt(v / (double)n);
    return !(*s > 0.0) || !isfinite(*s);
}

/* The division model's inverse: the distorted point `out` that undistorts to u (both normalised
 * image units), the root continuous with lambda = 0 of lambda r_u r_d^2 - r_d + r_u = 0, written
 * so that it stays exact as lambda r_u^2 -> 0. Returns -1 where u has no distorted point (a
 * pincushion model beyond its rim). */
static int radial_distort(double out[2], const double c[2], double lambda, const double u[2])
{
    double dx = u[0] - c[0], dy = u[1] - c[1];
    double disc = 1.0 - 4.0 * lambda * (dx * dx + dy * dy);
    if (!(disc >= 0.0))
        return -1;
    double sc = 2.0 / (1.0 + sqrt(disc));
    out[0] = c[0] + sc * dx;
    out[1] = c[1] + sc * dy;
    return 0;
}

/* The model x = (h0..h7, cx, cy, lambda) applied to the normalised target point s. */
static int radial_model(double out[2], const double *x, const double s[2])
{
    double w = x[6] * s[0] + x[7] * s[1] + 1.0;
    if (!(fabs(w) > 1e-12))
        return -1;
    const double u[2] = {(x[0] * s[0] + x[1] * s[1] + x[2]) / w,
                         (x[3] * s[0] + x[4] * s[1] + x[5]) / w};
    return radial_distort(out, x + 8, x[10], u);
}

/* The weighted image residuals f (2n) of the model x at the normalised points sn -> d. */
static int radial_pixel_eval(double *f, const double *x, const double (*sn)[2],
                             const double (*d)[2], const double *w, size_t n)
{
    for (size_t k = 0; k < n; k++) {
        double p[2];
        if (radial_model(p, x, sn[k]))
            return -1;
        const double wk = w ? w[k] : 1.0;
        f[2 * k] = wk * (p[0] - d[k][0]);
        f[2 * k + 1] = wk * (p[1] - d[k][1]);
    }
    return 0;
}

/* A least-squares problem for lm_minimise: `eval` writes the m residuals at x (nonzero where x
 * is outside the model's domain), `step` the forward-difference step for parameter a at x. */
typedef struct {
    int (*eval)(double *f, const double *x, const void *ctx);
    double (*step)(int a, const double *x);
    const void *ctx;
    int np; /* parameters, <= LM_MAX_PARAMS */
    size_t m;
} lm_problem_t;

#define LM_MAX_PARAMS 11

/* Levenberg-Marquardt from x, forward-difference Jacobian, at most `iters` iterations; stops at a
 * relative gain under 1e-12. `f` holds the residuals at x on entry and on return; scratch: m
 * (np + 1) doubles. Returns the final cost (sum of squares). */
static double lm_minimise(double *x, double *f, const lm_problem_t *pb, int iters, double *scratch)
{
    const int np = pb->np;
    const size_t m = pb->m;
    double *ft = scratch, *jc = scratch + m; /* jc: np x m */
    double cost = sum_sq(f, m), mu = -1.0;
    for (int it = 0; it < iters; it++) {
        int ok = 1;
        for (int a = 0; a < np && ok; a++) {
            double xa[LM_MAX_PARAMS];
            memcpy(xa, x, (size_t)np * sizeof *xa);
            const double step = pb->step(a, x);
            xa[a] += step;
            ok = pb->eval(ft, xa, pb->ctx) == 0;
            for (size_t k = 0; ok && k < m; k++)
                jc[(size_t)a * m + k] = (ft[k] - f[k]) / step;
        }
        if (!ok)
            break;
        double ata[LM_MAX_PARAMS * LM_MAX_PARAMS], atb[LM_MAX_PARAMS], tr = 0.0;
        for (int a = 0; a < np; a++) {
            for (int b = a; b < np; b++) {
                double sab = 0.0;
                for (size_t k = 0; k < m; k++)
                    sab += jc[(size_t)a * m + k] * jc[(size_t)b * m + k];
                ata[a * np + b] = ata[b * np + a] = sab;
            }
            double sa = 0.0;
            for (size_t k = 0; k < m; k++)
                sa -= jc[(size_t)a * m + k] * f[k];
            atb[a] = sa;
            tr += ata[a * (np + 1)];
        }
        if (mu < 0.0)
            mu = 1e-3 * tr / np;
        int improved = 0;
        for (int tries = 0; tries < 12 && !improved; tries++) {
            double a2[LM_MAX_PARAMS * LM_MAX_PARAMS], b2[LM_MAX_PARAMS];
            memcpy(a2, ata, (size_t)(np * np) * sizeof *a2);
            memcpy(b2, atb, (size_t)np * sizeof *b2);
            /* floored: a parameter without effect (the centre at lambda = 0) has a zero column */
            for (int a = 0; a < np; a++)
                a2[a * (np + 1)] += mu * fmax(ata[a * (np + 1)], fmax(1e-9 * tr / np, 1e-300));
            if (ig_solve(a2, b2, np))
                break;
            double xt[LM_MAX_PARAMS];
            for (int a = 0; a < np; a++)
                xt[a] = x[a] + b2[a];
            double cost_t = INFINITY;
            if (pb->eval(ft, xt, pb->ctx) == 0 && (cost_t = sum_sq(ft, m)) < cost) {
                const double gain = cost - cost_t;
                memcpy(x, xt, (size_t)np * sizeof *x);
                memcpy(f, ft, m * sizeof *f);
                cost = cost_t;
                mu /= 3.0;
                improved = 1;
                if (gain < 1e-12 * cost)
                    it = iters;
            } else {
                mu *= 4.0;
            }
        }
        if (!improved)
            break;
    }
    return cost;
}

/* The seed's problem: (cx, cy, lambda) for radial_eval's residuals. */
typedef struct {
    double (*u)[2];
    const double (*src)[2], (*dst)[2];
    size_t n;
} seed_ctx_t;

static int seed_eval(double *f, const double *x, const void *ctx)
{
    const seed_ctx_t *c = ctx;
    return radial_eval(f, c->u, x, c->src, c->dst, c->n);
}

static double seed_step(int a, const double *x)
{
    return 1e-6 * (a < 2 ? 1.0 : fmax(fabs(x[2]), 0.01));
}

/* The refinement's problem: all 11 parameters for radial_pixel_eval's residuals. */
typedef struct {
    const double (*sn)[2], (*d)[2];
    const double *w;
    size_t n;
} pixel_ctx_t;

static int pixel_eval(double *f, const double *x, const void *ctx)
{
    const pixel_ctx_t *c = ctx;
    return radial_pixel_eval(f, x, c->sn, c->d, c->w, c->n);
}

static double pixel_step(int a, const double *x)
{
    return 1e-7 * (1.0 + fabs(x[a]));
}

int ig_radial_fit(ig_radial_t *out, const double (*src)[2], const double (*dst)[2], const double *w,
                  size_t n, double *scratch)
{
    if (n < 6)
        return -1;
    /* normalised target and image points: centroid at 0, RMS distance 1 */
    if (normalise_points(out->tm, &out->ts, src, n) || normalise_points(out->im, &out->is, dst, n))
        return -1;
    double(*sn)[2] = (double(*)[2])scratch;
    double(*d)[2] = (double(*)[2])(scratch + 2 * n);
    double(*u)[2] = (double(*)[2])(scratch + 4 * n);
    double *f = scratch + 6 * n, *lm = scratch + 8 * n; /* lm: up to 24 n */
    for (size_t k = 0; k < n; k++) {
        sn[k][0] = (src[k][0] - out->tm[0]) / out->ts;
        sn[k][1] = (src[k][1] - out->tm[1]) / out->ts;
        d[k][0] = (dst[k][0] - out->im[0]) / out->is;
        d[k][1] = (dst[k][1] - out->im[1]) / out->is;
    }
    const double(*sc)[2] = (const double(*)[2])sn;
    const double(*dc)[2] = (const double(*)[2])d;
    /* The seed: the centre and lambda minimising the homography's algebraic residuals in
     * undistorted coordinates. Starts: no distortion, and barrel distortion of two strengths
     * about the points' centroid (at lambda = 0 the centre has no effect, so Gauss-Newton could
     * not move it from there). */
    const seed_ctx_t sctx = {u, sc, dc, n};
    const lm_problem_t seed = {seed_eval, seed_step, &sctx, 3, 2 * n};
    const double starts[3] = {0.0, -0.05, -0.2};
    double best[3] = {0.0, 0.0, 0.0}, best_cost = INFINITY;
    for (int st = 0; st < 3; st++) {
        double p[3] = {0.0, 0.0, starts[st]};
        if (radial_eval(f, u, p, sc, dc, n))
            continue;
        const double cost = st > 0 ? lm_minimise(p, f, &seed, 60, lm) : sum_sq(f, 2 * n);
        if (cost < best_cost) {
            best_cost = cost;
            memcpy(best, p, sizeof best);
        }
    }
    if (!isfinite(best_cost) || radial_eval(f, u, best, sc, dc, n) ||
        ig_homography_fit(out->h, sc, (const double(*)[2])u, NULL, n))
        return -1;
    /* The refinement: all 11 parameters for the image residuals, each weighted as the caller's
     * check will weigh it. The algebraic seed weighs each point by the division model's local
     * magnification squared (undistortion stretches a fisheye's rim the most), not as the check
     * does: image04 of regular_fisheye, worst circle 2.24 px off at a 2.08 px tolerance from the
     * seed, worst 1.76 px at 2.18 after. Refined too from no distortion (the plain homography):
     * without a lens the algebraic fit may leave lambda near 0 with the centre far off, where
     * the image residuals hardly depend on either and Levenberg-Marquardt stalls (soak_identify,
     * agrid 4x11 beside a second target: 2.3 px off at a 1.5 px tolerance; from the plain
     * homography 0.05 px). The lower weighted cost is kept. */
    double seeds[2][11];
    if (ig_homography_fit(seeds[1], sc, dc, NULL, n))
        return -1;
    memcpy(seeds[0], out->h, 8 * sizeof **seeds);
    seeds[0][8] = best[0];
    seeds[0][9] = best[1];
    seeds[0][10] = best[2];
    seeds[1][8] = seeds[1][9] = seeds[1][10] = 0.0;
    const pixel_ctx_t pctx = {sc, dc, w, n};
    const lm_problem_t pixel = {pixel_eval, pixel_step, &pctx, 11, 2 * n};
    double x[11], xbest[11], cbest = INFINITY;
    for (int sd = 0; sd < 2; sd++) {
        memcpy(x, seeds[sd], sizeof x);
        if (radial_pixel_eval(f, x, sc, dc, w, n))
            continue;
        const double cost = lm_minimise(x, f, &pixel, 50, lm);
        if (cost < cbest) {
            cbest = cost;
            memcpy(xbest, x, sizeof x);
        }
    }
    if (!isfinite(cbest))
        return -1;
    memcpy(out->h, xbest, 8 * sizeof *xbest);
    out->h[8] = 1.0;
    out->c[0] = xbest[8];
    out->c[1] = xbest[9];
    out->lambda = xbest[10];
    return 0;
}

int ig_radial_apply(double out[2], const ig_radial_t *r, double x, double y)
{
    const double s[2] = {(x - r->tm[0]) / r->ts, (y - r->tm[1]) / r->ts};
    double p[11], d[2];
    memcpy(p, r->h, 8 * sizeof *p);
    p[8] = r->c[0];
    p[9] = r->c[1];
    p[10] = r->lambda;
    if (radial_model(d, p, s))
        return -1;
    out[0] = r->im[0] + r->is * d[0];
    out[1] = r->im[1] + r->is * d[1];
    return 0;
}

int ig_radial_homography_residuals(double *res, const double (*src)[2], const double (*dst)[2],
                                   const double *w, size_t n, double *scratch)
{
    ig_radial_t r;
    if (ig_radial_fit(&r, src, dst, w, n, scratch))
        return -1;
    for (size_t k = 0; k < n; k++) {
        double p[2];
        if (ig_radial_apply(p, &r, src[k][0], src[k][1]))
            return -1;
        res[k] = ig_len(p[0] - dst[k][0], p[1] - dst[k][1]);
    }
    return 0;
}
