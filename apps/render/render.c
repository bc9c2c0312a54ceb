/* SPDX-License-Identifier: MIT */
/* The target renderer: coverage through the inverse camera model, shading, blur, noise, truth. */
#include "render.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

/* Bit-identical results need a*b+c rounded twice, as written; GCC in ISO C mode does not
 * contract, clang does unless told. */
#if defined(__clang__)
#pragma STDC FP_CONTRACT OFF
#endif

#define TILE 16
#define OUTLINE_POINTS 720
#define PI 3.14159265358979323846

/* ---- Arithmetic-only exp and log: the same bits on every IEEE-754 machine ------------------- */

static const double LN2 = 0x1.62e42fefa39efp-1;

/* log(x) for finite x > 0: x = m 2^e with m in [sqrt(1/2), sqrt(2)), log m = 2 atanh(s),
 * s = (m - 1) / (m + 1), |s| < 0.172, by its series to s^27 (error below 1e-17 relative). */
static double det_log(double x)
{
    int e = 0;
    double m = frexp(x, &e);
    if (m < 0x1.6a09e667f3bcdp-1) {
        m *= 2.0;
        e -= 1;
    }
    double s = (m - 1.0) / (m + 1.0);
    double s2 = s * s;
    double sum = 0.0;
    for (int k = 27; k >= 1; k -= 2)
        sum = sum * s2 + 1.0 / (double)k;
    return 2.0 * s * sum + (double)e * LN2;
}

/* exp(x) for x <= 0: x = n ln2 + r with |r| <= ln2 / 2, e^r by its Taylor series to r^20. */
static double det_exp(double x)
{
    if (x < -700.0)
        return 0.0;
    double n = floor(x / LN2 + 0.5);
    double r = x - n * LN2;
    double sum = 1.0;
    for (int k = 20; k >= 1; k--)
        sum = 1.0 + sum * r / (double)k;
    return ldexp(sum, (int)n);
}

/* ---- Noise: xoshiro256** (Blackman & Vigna 2018) seeded by splitmix64 ----------------------- */

typedef struct {
    uint64_t s[4];
    double spare;
    int has_spare;
} rng_t;

static uint64_t splitmix64(uint64_t *state)
{
    uint64_t z = (*state += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
}

static uint64_t rotl64(uint64_t x, int k)
{
    return (x << k) | (x >> (64 - k));
}

static uint64_t rng_next(rng_t *r)
{
    uint64_t *s = r->s;
    uint64_t result = rotl64(s[1] * 5, 7) * 9;
    uint64_t t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotl64(s[3], 45);
    return result;
}

static void rng_seed(rng_t *r, uint64_t seed)
{
    uint64_t state = seed;
    for (int i = 0; i < 4; i++)
        r->s[i] = splitmix64(&state);
    r->has_spare = 0;
    r->spare = 0.0;
}

/* A standard normal deviate, Marsaglia's polar method (pairs; the second is kept). */
static double rng_gauss(rng_t *r)
{
    if (r->has_spare) {
        r->has_spare = 0;
        return r->spare;
    }
    for (;;) {
        double u = (double)(rng_next(r) >> 11) * 0x1.0p-52 - 1.0;
        double v = (double)(rng_next(r) >> 11) * 0x1.0p-52 - 1.0;
        double s = u * u + v * v;
        if (s >= 1.0 || s == 0.0)
            continue;
        double f = sqrt(-2.0 * det_log(s) / s);
        r->spare = v * f;
        r->has_spare = 1;
        return u * f;
    }
}

uint64_t rigcal_render_right_seed(uint64_t seed)
{
    uint64_t state = seed ^ 0x9e3779b97f4a7c15ull;
    return splitmix64(&state);
}

/* ---- Parameters -------------------------------------------------------------------------- */

void rigcal_render_params_init(rigcal_render_params_t *params)
{
    memset(params, 0, sizeof *params);
    params->black = 30.0;
    params->white = 220.0;
    params->background = 90.0;
    params->seed = 1;
    params->samples = 16;
}

rigcal_status_t rigcal_render_params_check(const rigcal_render_params_t *p)
{
    if (!p)
        return RIGCAL_STATUS_INVAL;
    const double levels[3] = {p->black, p->white, p->background};
    for (int i = 0; i < 3; i++)
        if (!isfinite(levels[i]) || levels[i] < 0.0 || levels[i] > 255.0)
            return RIGCAL_STATUS_INVAL;
    if (!isfinite(p->blur) || p->blur < 0.0 || p->blur > 100.0)
        return RIGCAL_STATUS_INVAL;
    if (!isfinite(p->noise) || p->noise < 0.0 || p->noise > 255.0)
        return RIGCAL_STATUS_INVAL;
    if (!isfinite(p->vignetting) || p->vignetting < 0.0 || p->vignetting >= 1.0)
        return RIGCAL_STATUS_INVAL;
    if (!isfinite(p->gradient) || p->gradient <= -2.0 || p->gradient >= 2.0)
        return RIGCAL_STATUS_INVAL;
    if (!isfinite(p->gradient_angle))
        return RIGCAL_STATUS_INVAL;
    if (p->samples < 16 || p->samples > 256)
        return RIGCAL_STATUS_INVAL;
    return RIGCAL_STATUS_OK;
}

/* ---- Scene ---------------------------------------------------------------------------------- */

typedef struct {
    double x, y; /* centre, mm */
    double r;    /* radius, mm */
    double sign; /* +1 ink disc, -1 the light hole of a ring */
} disc_t;

/* A pixel corner (or sample) mapped to the plate. */
typedef struct {
    double x, y;   /* target plane, mm */
    double nx, ny; /* normalised undistorted camera coordinates (the next Newton start) */
    int ok;        /* the ray hits the plane in front of the camera */
} plate_point_t;

typedef struct {
    const rigcal_camera_t *camera;
    int distorted;
    double g[9]; /* normalised (x', y', 1) -> homogeneous target point, inverse of [r1 r2 t] */
    disc_t *discs;
    size_t ndiscs;
    double plate[4];
    double ink, paper, background;
    double gradient, gdir[2], gmin, gspan;
    double vign_inv_f2; /* 1 / f_v^2, 0 without vignetting */
    int samples;
    double margin;  /* relative safety margin of the edge-pixel bounds */
    double fold_r2; /* squared undistorted radius of the lens's fold-over (HUGE_VAL: none) */
    size_t failures;
} scene_t;

static int camera_distorted(const rigcal_camera_t *camera)
{
    for (int i = 0; i < 8; i++)
        if (camera->dist[i] != 0.0)
            return 1;
    return 0;
}

static int pose_finite(const double rt[6])
{
    for (int i = 0; i < 6; i++)
        if (!isfinite(rt[i]))
            return 0;
    return 1;
}

static rigcal_status_t check_camera(const rigcal_camera_t *camera)
{
    if (rigcal_camera_check(camera) != RIGCAL_STATUS_OK)
        return RIGCAL_STATUS_INVAL;
    if (camera->width <= 0 || camera->height <= 0 ||
        (uint64_t)camera->width * (uint64_t)camera->height > RIGCAL_IMAGE_MAX_PIXELS)
        return RIGCAL_STATUS_INVAL;
    return RIGCAL_STATUS_OK;
}

/* The homography [r1 r2 t] from target (x, y, 1) to camera coordinates, row-major. */
static void plane_homography(double h[9], const double rt[6])
{
    double rot[9];
    rigcal_rotation_from_rvec(rot, NULL, rt);
    for (int i = 0; i < 3; i++) {
        h[3 * i + 0] = rot[3 * i + 0];
        h[3 * i + 1] = rot[3 * i + 1];
        h[3 * i + 2] = rt[3 + i];
    }
}

static double det3(const double m[9])
{
    return m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6]) +
           m[2] * (m[3] * m[7] - m[4] * m[6]);
}

static void inverse3(double out[9], const double m[9], double det)
{
    out[0] = (m[4] * m[8] - m[5] * m[7]) / det;
    out[1] = (m[2] * m[7] - m[1] * m[8]) / det;
    out[2] = (m[1] * m[5] - m[2] * m[4]) / det;
    out[3] = (m[5] * m[6] - m[3] * m[8]) / det;
    out[4] = (m[0] * m[8] - m[2] * m[6]) / det;
    out[5] = (m[2] * m[3] - m[0] * m[5]) / det;
    out[6] = (m[3] * m[7] - m[4] * m[6]) / det;
    out[7] = (m[1] * m[6] - m[0] * m[7]) / det;
    out[8] = (m[0] * m[4] - m[1] * m[3]) / det;
}

/* The radial factor a/b of OpenCV's model at squared radius r2 and d(r a/b)/dr, the slope of the
 * distorted radius. */
static void radial_eval(const double k[8], double r2, double *radial, double *slope)
{
    double a = 1 + r2 * (k[0] + r2 * (k[1] + r2 * k[4]));
    double b = 1 + r2 * (k[5] + r2 * (k[6] + r2 * k[7]));
    double da = k[0] + r2 * (2 * k[1] + 3 * r2 * k[4]);
    double db = k[5] + r2 * (2 * k[6] + 3 * r2 * k[7]);
    *radial = a / b;
    *slope = *radial + 2 * r2 * (da - *radial * db) / b;
}

/* The squared undistorted radius where the lens folds over: the first radius at which the
 * distorted radius stops growing (slope <= 0) or the radial factor reaches zero. Beyond it the
 * model's roots are not the lens's inverse. Searched out to r = 20 (about 87 degrees off axis);
 * HUGE_VAL if the model does not fold over before. */
static double fold_radius2(const double k[8])
{
    const double rmax = 20.0, step = 1e-3;
    double radial, slope;
    for (double r = step; r <= rmax; r += step) {
        radial_eval(k, r * r, &radial, &slope);
        if (radial > 0.0 && slope > 0.0 && isfinite(radial) && isfinite(slope))
            continue;
        double lo = r - step, hi = r; /* good at lo, bad at hi */
        for (int it = 0; it < 60; it++) {
            double mid = 0.5 * (lo + hi);
            radial_eval(k, mid * mid, &radial, &slope);
            if (radial > 0.0 && slope > 0.0 && isfinite(radial) && isfinite(slope))
                lo = mid;
            else
                hi = mid;
        }
        return lo * lo;
    }
    return HUGE_VAL;
}

static rigcal_status_t scene_init(scene_t *s, const rigcal_render_params_t *params,
                                  const rigcal_camera_t *camera, const double rt[6],
                                  const rigcal_target_t *target)
{
    memset(s, 0, sizeof *s);
    if (!params || !camera || !rt || !target)
        return RIGCAL_STATUS_INVAL;
    if (rigcal_render_params_check(params) != RIGCAL_STATUS_OK ||
        check_camera(camera) != RIGCAL_STATUS_OK || !pose_finite(rt))
        return RIGCAL_STATUS_INVAL;
    rigcal_target_info_t info;
    if (rigcal_target_get_info(&info, target) != RIGCAL_STATUS_OK)
        return RIGCAL_STATUS_INVAL;
    size_t ncircles = 0;
    const rigcal_circle_t *circles = rigcal_target_circles(target, &ncircles);
    if (ncircles > 0 && !circles)
        return RIGCAL_STATUS_INVAL;

    s->camera = camera;
    s->distorted = camera_distorted(camera);
    s->samples = params->samples;
    s->margin = s->distorted ? 0.25 : 1e-6;
    s->fold_r2 = s->distorted ? fold_radius2(camera->dist) : HUGE_VAL;

    double h[9];
    plane_homography(h, rt);
    double det = det3(h);
    /* det [r1 r2 t] = r3 . t, the camera centre's signed distance from the plane. */
    double tnorm = sqrt(rt[3] * rt[3] + rt[4] * rt[4] + rt[5] * rt[5]);
    if (!(fabs(det) > 1e-9 * tnorm) || tnorm == 0.0)
        return RIGCAL_STATUS_DEGENERATE;
    inverse3(s->g, h, det);

    /* The plate: as the target says, or the circles' bounding box grown by the largest radius. */
    double xmin = HUGE_VAL, ymin = HUGE_VAL, xmax = -HUGE_VAL, ymax = -HUGE_VAL, rmax = 0.0;
    for (size_t i = 0; i < ncircles; i++) {
        xmin = fmin(xmin, circles[i].x - circles[i].radius);
        xmax = fmax(xmax, circles[i].x + circles[i].radius);
        ymin = fmin(ymin, circles[i].y - circles[i].radius);
        ymax = fmax(ymax, circles[i].y + circles[i].radius);
        rmax = fmax(rmax, circles[i].radius);
    }
    if (isfinite(info.plate[0]) && isfinite(info.plate[1]) && isfinite(info.plate[2]) &&
        isfinite(info.plate[3]) && info.plate[2] > info.plate[0] && info.plate[3] > info.plate[1]) {
        memcpy(s->plate, info.plate, sizeof s->plate);
    } else if (ncircles > 0) {
        s->plate[0] = xmin - rmax;
        s->plate[1] = ymin - rmax;
        s->plate[2] = xmax + rmax;
        s->plate[3] = ymax + rmax;
    } else {
        return RIGCAL_STATUS_INVAL;
    }
    /* Depth of the plate's corners: the plate must be at least partly in front of the camera. */
    int in_front = 0;
    for (int i = 0; i < 4; i++) {
        double x = s->plate[(i & 1) ? 2 : 0], y = s->plate[(i & 2) ? 3 : 1];
        if (h[6] * x + h[7] * y + h[8] > 0.0)
            in_front = 1;
    }
    if (!in_front)
        return RIGCAL_STATUS_DEGENERATE;

    if (info.light_on_dark) {
        s->ink = params->white;
        s->paper = params->black;
    } else {
        s->ink = params->black;
        s->paper = params->white;
    }
    s->background = params->background;

    s->gradient = params->gradient;
    if (params->gradient != 0.0) {
        s->gdir[0] = cos(params->gradient_angle);
        s->gdir[1] = sin(params->gradient_angle);
        double lo = HUGE_VAL, hi = -HUGE_VAL;
        for (int i = 0; i < 4; i++) {
            double x = s->plate[(i & 1) ? 2 : 0], y = s->plate[(i & 2) ? 3 : 1];
            double d = s->gdir[0] * x + s->gdir[1] * y;
            lo = fmin(lo, d);
            hi = fmax(hi, d);
        }
        s->gmin = lo;
        s->gspan = hi - lo;
    }

    if (params->vignetting > 0.0) {
        /* cos^4(theta_c) = 1 - V at the farthest corner: tan^2 theta_c = 1/sqrt(1 - V) - 1. */
        double rc2 = 0.0;
        for (int i = 0; i < 4; i++) {
            double u = (i & 1) ? camera->width - 0.5 : -0.5;
            double v = (i & 2) ? camera->height - 0.5 : -0.5;
            double du = u - camera->cx, dv = v - camera->cy;
            rc2 = fmax(rc2, du * du + dv * dv);
        }
        double tan2 = 1.0 / sqrt(1.0 - params->vignetting) - 1.0;
        s->vign_inv_f2 = tan2 / rc2;
    }

    size_t ndiscs = 0;
    for (size_t i = 0; i < ncircles; i++)
        ndiscs += circles[i].kind == RIGCAL_CIRCLE_RING ? 2 : 1;
    s->discs = calloc(ndiscs ? ndiscs : 1, sizeof *s->discs);
    if (!s->discs)
        return RIGCAL_STATUS_NOMEM;
    for (size_t i = 0; i < ncircles; i++) {
        const rigcal_circle_t *c = &circles[i];
        s->discs[s->ndiscs++] = (disc_t){c->x, c->y, c->radius, 1.0};
        if (c->kind == RIGCAL_CIRCLE_RING)
            s->discs[s->ndiscs++] = (disc_t){c->x, c->y, c->inner_radius, -1.0};
    }
    return RIGCAL_STATUS_OK;
}

static void scene_free(scene_t *s)
{
    free(s->discs);
    s->discs = NULL;
}

/* ---- Pixel to plate ------------------------------------------------------------------------- */

/* Inverts the lens distortion at distorted normalised `xd` by Newton's method from `guess` (a
 * neighbouring solution, so two or three steps suffice), to the library's tolerance. Fails for a
 * root past the fold-over radius (`fold_r2`, squared) or where the map flips orientation. */
static int undistort_from(double out[2], const rigcal_camera_t *camera, double fold_r2,
                          const double xd[2], const double guess[2])
{
    double x[2] = {guess[0], guess[1]};
    for (int it = 0; it < 50; it++) {
        double f[2], j[4];
        if (rigcal_camera_distort(f, j, camera, x) != RIGCAL_STATUS_OK)
            return 0;
        double ex = f[0] - xd[0], ey = f[1] - xd[1];
        if (fabs(ex) <= 1e-12 && fabs(ey) <= 1e-12) {
            /* A root past the fold-over (where a neighbour's start may lead) is not the inverse. */
            if (!(x[0] * x[0] + x[1] * x[1] < fold_r2) || !(j[0] * j[3] - j[1] * j[2] > 0.0))
                return 0;
            out[0] = x[0];
            out[1] = x[1];
            return 1;
        }
        double det = j[0] * j[3] - j[1] * j[2];
        if (!(fabs(det) > 1e-300) || !isfinite(det))
            return 0;
        x[0] -= (j[3] * ex - j[1] * ey) / det;
        x[1] -= (j[0] * ey - j[2] * ex) / det;
        if (!isfinite(x[0]) || !isfinite(x[1]))
            return 0;
    }
    return 0;
}

/* Maps pixel position (u, v) to the target plane. `p->nx, p->ny` on entry: a Newton start for
 * distorted cameras (a neighbour's solution); on exit the solution. */
static void map_to_plate(scene_t *s, plate_point_t *p, double u, double v)
{
    const rigcal_camera_t *c = s->camera;
    double yd = (v - c->cy) / c->fy;
    double xd = (u - c->cx - c->skew * yd) / c->fx;
    double n[2] = {xd, yd};
    p->ok = 0;
    if (s->distorted) {
        double d[2] = {xd, yd}, guess[2] = {p->nx, p->ny};
        if (!isfinite(guess[0]) || !isfinite(guess[1])) {
            guess[0] = xd;
            guess[1] = yd;
        }
        if (!undistort_from(n, c, s->fold_r2, d, guess)) {
            double uv[2] = {u, v};
            if (rigcal_camera_unproject(n, NULL, c, uv) != RIGCAL_STATUS_OK) {
                s->failures++;
                return;
            }
        }
    }
    p->nx = n[0];
    p->ny = n[1];
    const double *g = s->g;
    double w = g[6] * n[0] + g[7] * n[1] + g[8];
    if (!(w > 0.0))
        return;
    p->x = (g[0] * n[0] + g[1] * n[1] + g[2]) / w;
    p->y = (g[3] * n[0] + g[4] * n[1] + g[5]) / w;
    p->ok = isfinite(p->x) && isfinite(p->y);
}

/* ---- Coverage ------------------------------------------------------------------------------- */

/* The fraction of a square of side h centred at the origin on the side {w . d < D} of a line
 * with unit normal w = (wu, wv): the distribution of w . d over the square is the convolution
 * of two uniform densities of widths p = |wu| h and q = |wv| h, a trapezoid, whose CDF this is. */
static double square_cover(double dist, double wu, double wv, double h)
{
    double p = fabs(wu) * h, q = fabs(wv) * h;
    if (p < q) {
        double t = p;
        p = q;
        q = t;
    }
    double half = 0.5 * (p + q);
    if (dist >= half)
        return 1.0;
    if (dist <= -half)
        return 0.0;
    double lo = -fabs(dist);
    double cdf;
    if (lo < -0.5 * (p - q))
        cdf = (lo + half) * (lo + half) / (2.0 * p * q);
    else
        cdf = (lo + 0.5 * p) / p;
    return dist > 0.0 ? 1.0 - cdf : cdf;
}

/* The fraction of a sample's sub-square where phi > 0, phi(sample) = `phi` and its gradient with
 * respect to pixel coordinates (gu, gv). */
static double linear_cover(double phi, double gu, double gv, double h)
{
    double gn = sqrt(gu * gu + gv * gv);
    if (!(gn > 0.0))
        return phi > 0.0 ? 1.0 : 0.0;
    return square_cover(phi / gn, -gu / gn, -gv / gn, h);
}

/* The local Jacobian of the pixel-to-plate map: columns ju = d(x,y)/du, jv = d(x,y)/dv. */
typedef struct {
    double ju[2], jv[2];
    double half_extent; /* 0.5 h (|ju| + |jv|): a bound on a sub-square's reach, mm */
    int valid;
} jacobian_t;

static double disc_cover(const disc_t *d, const plate_point_t *p, const jacobian_t *j, double h)
{
    double dx = p->x - d->x, dy = p->y - d->y;
    double d2 = dx * dx + dy * dy;
    if (!j->valid)
        return d2 < d->r * d->r ? 1.0 : 0.0;
    double out = d->r + j->half_extent;
    if (d2 >= out * out)
        return 0.0;
    double in = d->r - j->half_extent;
    if (in > 0.0 && d2 <= in * in)
        return 1.0;
    double dist = sqrt(d2);
    if (!(dist > 0.0))
        return 1.0;
    double nx = dx / dist, ny = dy / dist;
    double gu = -(nx * j->ju[0] + ny * j->ju[1]);
    double gv = -(nx * j->jv[0] + ny * j->jv[1]);
    return linear_cover(d->r - dist, gu, gv, h);
}

static double plate_cover(const scene_t *s, const plate_point_t *p, const jacobian_t *j, double h)
{
    const double *r = s->plate;
    if (!j->valid)
        return (p->x > r[0] && p->x < r[2] && p->y > r[1] && p->y < r[3]) ? 1.0 : 0.0;
    double e = j->half_extent;
    if (p->x - r[0] >= e && r[2] - p->x >= e && p->y - r[1] >= e && r[3] - p->y >= e)
        return 1.0;
    if (p->x - r[0] <= -e || r[2] - p->x <= -e || p->y - r[1] <= -e || r[3] - p->y <= -e)
        return 0.0;
    /* Product of the four half-planes: exact wherever one edge crosses a sub-square. */
    double c = linear_cover(p->x - r[0], j->ju[0], j->jv[0], h);
    c *= linear_cover(r[2] - p->x, -j->ju[0], -j->jv[0], h);
    c *= linear_cover(p->y - r[1], j->ju[1], j->jv[1], h);
    c *= linear_cover(r[3] - p->y, -j->ju[1], -j->jv[1], h);
    return c;
}

/* A footprint: the mapped corners of a pixel or tile, their mean and reach. */
typedef struct {
    double px, py; /* mean of the corners */
    double reach;  /* largest corner distance from the mean */
    double m;      /* safety margin, mm */
    const plate_point_t *q[4];
} footprint_t;

static int footprint_init(footprint_t *f, const scene_t *s, const plate_point_t *q00,
                          const plate_point_t *q10, const plate_point_t *q01,
                          const plate_point_t *q11)
{
    f->q[0] = q00;
    f->q[1] = q10;
    f->q[2] = q01;
    f->q[3] = q11;
    f->px = f->py = f->reach = f->m = 0.0;
    if (!q00->ok || !q10->ok || !q01->ok || !q11->ok)
        return 0;
    f->px = 0.25 * (q00->x + q10->x + q01->x + q11->x);
    f->py = 0.25 * (q00->y + q10->y + q01->y + q11->y);
    double r2 = 0.0;
    for (int i = 0; i < 4; i++) {
        double dx = f->q[i]->x - f->px, dy = f->q[i]->y - f->py;
        r2 = fmax(r2, dx * dx + dy * dy);
    }
    f->reach = sqrt(r2);
    f->m = s->margin * f->reach;
    return 1;
}

enum { COVER_OUT = 0, COVER_IN = 1, COVER_EDGE = 2 };

/* Whether the footprint lies inside, outside or across the disc. Inside: the disc holds the
 * corners (so their convex hull); outside: the disc misses the circle about the mean that holds
 * the corners. Both carry the margin for bent edges. */
static int footprint_vs_disc(const footprint_t *f, const disc_t *d)
{
    double dx = f->px - d->x, dy = f->py - d->y;
    double out = d->r + f->reach + f->m;
    if (dx * dx + dy * dy > out * out)
        return COVER_OUT;
    double in = d->r - f->m;
    if (in <= 0.0)
        return COVER_EDGE;
    for (int i = 0; i < 4; i++) {
        double ex = f->q[i]->x - d->x, ey = f->q[i]->y - d->y;
        if (ex * ex + ey * ey >= in * in)
            return COVER_EDGE;
    }
    return COVER_IN;
}

static int footprint_vs_plate(const footprint_t *f, const double r[4])
{
    double ox = fmax(fmax(r[0] - f->px, f->px - r[2]), 0.0);
    double oy = fmax(fmax(r[1] - f->py, f->py - r[3]), 0.0);
    double out = f->reach + f->m;
    if (ox * ox + oy * oy > out * out)
        return COVER_OUT;
    for (int i = 0; i < 4; i++) {
        const plate_point_t *q = f->q[i];
        if (!(q->x > r[0] + f->m && q->x < r[2] - f->m && q->y > r[1] + f->m && q->y < r[3] - f->m))
            return COVER_EDGE;
    }
    return COVER_IN;
}

/* ---- The rasteriser ----------------------------------------------------------------------- */

typedef struct {
    double plate; /* fraction of the pixel on the plate */
    double ink;   /* fraction of the pixel on the plate and in ink */
    double x, y;  /* where the pixel centre falls on the plate (for the illumination) */
    int on_plate; /* x, y are valid */
} pixel_cover_t;

/* Supersamples an edge pixel: `edge` lists the discs that cross it, `known_ink` the sum of the
 * signs of the discs that contain it, `plate_state` its plate classification. */
static void supersample(scene_t *s, pixel_cover_t *out, double u, double v, const footprint_t *f,
                        int corners_ok, const size_t *edge, size_t nedge, double known_ink,
                        int plate_state)
{
    const int n = s->samples;
    const double h = 1.0 / (double)n;
    jacobian_t j = {{0, 0}, {0, 0}, 0, 0};
    if (corners_ok) {
        const plate_point_t *q00 = f->q[0], *q10 = f->q[1], *q01 = f->q[2], *q11 = f->q[3];
        j.ju[0] = 0.5 * ((q10->x - q00->x) + (q11->x - q01->x));
        j.ju[1] = 0.5 * ((q10->y - q00->y) + (q11->y - q01->y));
        j.jv[0] = 0.5 * ((q01->x - q00->x) + (q11->x - q10->x));
        j.jv[1] = 0.5 * ((q01->y - q00->y) + (q11->y - q10->y));
        j.half_extent = 0.5 * h *
                        (sqrt(j.ju[0] * j.ju[0] + j.ju[1] * j.ju[1]) +
                         sqrt(j.jv[0] * j.jv[0] + j.jv[1] * j.jv[1]));
        j.valid = 1;
    }
    double sum_plate = 0.0, sum_ink = 0.0;
    plate_point_t row_start = *f->q[0];
    for (int b = 0; b < n; b++) {
        double sv = v - 0.5 + ((double)b + 0.5) * h;
        plate_point_t p = row_start;
        for (int a = 0; a < n; a++) {
            double su = u - 0.5 + ((double)a + 0.5) * h;
            map_to_plate(s, &p, su, sv);
            if (a == 0)
                row_start = p;
            if (!p.ok)
                continue;
            double pc = plate_state == COVER_EDGE ? plate_cover(s, &p, &j, h)
                                                  : (plate_state == COVER_IN ? 1.0 : 0.0);
            if (pc == 0.0)
                continue;
            double ink = known_ink;
            for (size_t k = 0; k < nedge; k++) {
                const disc_t *d = &s->discs[edge[k]];
                ink += d->sign * disc_cover(d, &p, &j, h);
            }
            ink = fmin(fmax(ink, 0.0), 1.0);
            sum_plate += pc;
            sum_ink += pc * ink;
        }
    }
    double inv = 1.0 / ((double)n * (double)n);
    out->plate = sum_plate * inv;
    out->ink = sum_ink * inv;
}

static double shade(const scene_t *s, const pixel_cover_t *c, double u, double v)
{
    double illum = 1.0;
    if (s->gradient != 0.0 && c->on_plate) {
        double t = (s->gdir[0] * c->x + s->gdir[1] * c->y - s->gmin) / s->gspan;
        illum = 1.0 + s->gradient * (t - 0.5);
    }
    double lit = illum * (s->paper * (c->plate - c->ink) + s->ink * c->ink);
    double value = lit + s->background * (1.0 - c->plate);
    if (s->vign_inv_f2 > 0.0) {
        double du = u - s->camera->cx, dv = v - s->camera->cy;
        double k = 1.0 / (1.0 + (du * du + dv * dv) * s->vign_inv_f2);
        value *= k * k;
    }
    return value;
}

static rigcal_status_t rasterise(scene_t *s, float *pixels, size_t stride)
{
    const int32_t width = s->camera->width, height = s->camera->height;
    const size_t ncorner = (size_t)width + 1;
    plate_point_t *corners = malloc((size_t)(TILE + 1) * ncorner * sizeof *corners);
    size_t *cand = malloc((s->ndiscs ? s->ndiscs : 1) * sizeof *cand);
    size_t *edge = malloc((s->ndiscs ? s->ndiscs : 1) * sizeof *edge);
    if (!corners || !cand || !edge) {
        free(corners);
        free(cand);
        free(edge);
        return RIGCAL_STATUS_NOMEM;
    }
    /* Newton starts for the first corner of each row come from the row above. */
    plate_point_t seed = {0, 0, NAN, NAN, 0};
    for (int32_t y0 = 0; y0 < height; y0 += TILE) {
        int32_t rows = height - y0 < TILE ? height - y0 : TILE;
        int first = y0 == 0;
        /* The previous band's last corner row is this band's first. */
        if (!first)
            memcpy(corners, corners + (size_t)TILE * ncorner, ncorner * sizeof *corners);
        for (int32_t r = first ? 0 : 1; r <= rows; r++) {
            plate_point_t *row = corners + (size_t)r * ncorner;
            double v = (double)(y0 + r) - 0.5;
            for (size_t i = 0; i < ncorner; i++) {
                plate_point_t p = i == 0 ? seed : row[i - 1];
                if (r > 0 && i == 0)
                    p = corners[(size_t)(r - 1) * ncorner];
                map_to_plate(s, &p, (double)i - 0.5, v);
                row[i] = p;
            }
            seed = row[0];
        }
        for (int32_t x0 = 0; x0 < width; x0 += TILE) {
            int32_t cols = width - x0 < TILE ? width - x0 : TILE;
            footprint_t tf;
            int tile_ok = footprint_init(&tf, s, &corners[x0], &corners[x0 + cols],
                                         &corners[(size_t)rows * ncorner + x0],
                                         &corners[(size_t)rows * ncorner + x0 + cols]);
            size_t ncand = 0;
            int tile_plate = COVER_EDGE;
            if (tile_ok) {
                for (size_t k = 0; k < s->ndiscs; k++)
                    if (footprint_vs_disc(&tf, &s->discs[k]) != COVER_OUT)
                        cand[ncand++] = k;
                tile_plate = footprint_vs_plate(&tf, s->plate);
            } else {
                for (size_t k = 0; k < s->ndiscs; k++)
                    cand[ncand++] = k;
            }
            for (int32_t dy = 0; dy < rows; dy++) {
                const plate_point_t *top = corners + (size_t)dy * ncorner;
                const plate_point_t *bot = top + ncorner;
                float *out = pixels + (size_t)(y0 + dy) * stride;
                double v = (double)(y0 + dy);
                for (int32_t x = x0; x < x0 + cols; x++) {
                    double u = (double)x;
                    footprint_t f;
                    int ok = footprint_init(&f, s, &top[x], &top[x + 1], &bot[x], &bot[x + 1]);
                    pixel_cover_t c = {0.0, 0.0, f.px, f.py, ok};
                    int plate_state = tile_plate;
                    size_t nedge = 0;
                    double known_ink = 0.0;
                    if (ok) {
                        if (plate_state == COVER_EDGE)
                            plate_state = footprint_vs_plate(&f, s->plate);
                        for (size_t k = 0; k < ncand; k++) {
                            const disc_t *d = &s->discs[cand[k]];
                            int state = footprint_vs_disc(&f, d);
                            if (state == COVER_IN)
                                known_ink += d->sign;
                            else if (state == COVER_EDGE)
                                edge[nedge++] = cand[k];
                        }
                    } else {
                        plate_state = COVER_EDGE;
                        for (size_t k = 0; k < ncand; k++)
                            edge[nedge++] = cand[k];
                    }
                    if (plate_state == COVER_OUT) {
                        c.plate = 0.0;
                        c.ink = 0.0;
                    } else if (plate_state == COVER_IN && nedge == 0) {
                        c.plate = 1.0;
                        c.ink = fmin(fmax(known_ink, 0.0), 1.0);
                    } else {
                        supersample(s, &c, u, v, &f, ok, edge, nedge, known_ink, plate_state);
                    }
                    out[x] = (float)shade(s, &c, u, v);
                }
            }
        }
    }
    free(corners);
    free(cand);
    free(edge);
    return RIGCAL_STATUS_OK;
}

/* ---- Blur and noise ------------------------------------------------------------------------ */

static rigcal_status_t blur(float *pixels, size_t stride, int32_t width, int32_t height,
                            double sigma)
{
    int radius = (int)ceil(4.0 * sigma);
    if (radius < 1)
        return RIGCAL_STATUS_OK;
    size_t nk = 2 * (size_t)radius + 1;
    size_t longest = (size_t)(width > height ? width : height);
    double *kernel = malloc(nk * sizeof *kernel);
    double *line = malloc((longest + 2 * (size_t)radius) * sizeof *line);
    if (!kernel || !line) {
        free(kernel);
        free(line);
        return RIGCAL_STATUS_NOMEM;
    }
    double sum = 0.0;
    for (int k = -radius; k <= radius; k++) {
        kernel[k + radius] = det_exp(-(double)(k * k) / (2.0 * sigma * sigma));
        sum += kernel[k + radius];
    }
    for (size_t k = 0; k < nk; k++)
        kernel[k] /= sum;
    /* Rows, then columns; each line is copied out with its borders replicated. */
    for (int pass = 0; pass < 2; pass++) {
        int32_t nlines = pass == 0 ? height : width;
        int32_t len = pass == 0 ? width : height;
        for (int32_t l = 0; l < nlines; l++) {
            float *base = pass == 0 ? pixels + (size_t)l * stride : pixels + l;
            size_t step = pass == 0 ? 1 : stride;
            for (int32_t i = -radius; i < len + radius; i++) {
                int32_t c = i < 0 ? 0 : (i >= len ? len - 1 : i);
                line[i + radius] = base[(size_t)c * step];
            }
            for (int32_t i = 0; i < len; i++) {
                double acc = 0.0;
                const double *src = line + i;
                for (size_t k = 0; k < nk; k++)
                    acc += kernel[k] * src[k];
                base[(size_t)i * step] = (float)acc;
            }
        }
    }
    free(kernel);
    free(line);
    return RIGCAL_STATUS_OK;
}

static void add_noise(float *pixels, size_t stride, int32_t width, int32_t height, double sigma,
                      uint64_t seed)
{
    rng_t rng;
    rng_seed(&rng, seed);
    for (int32_t y = 0; y < height; y++) {
        float *row = pixels + (size_t)y * stride;
        for (int32_t x = 0; x < width; x++)
            row[x] = (float)((double)row[x] + sigma * rng_gauss(&rng));
    }
}

static rigcal_status_t render_float(float *pixels, size_t stride,
                                    const rigcal_render_params_t *params,
                                    const rigcal_camera_t *camera, const double rt[6],
                                    const rigcal_target_t *target, uint64_t seed)
{
    scene_t s;
    rigcal_status_t st = scene_init(&s, params, camera, rt, target);
    if (st != RIGCAL_STATUS_OK) {
        scene_free(&s);
        return st;
    }
    st = rasterise(&s, pixels, stride);
    if (st == RIGCAL_STATUS_OK && s.failures > 0)
        rigcal_log(&params->log, RIGCAL_LOG_WARN,
                   "render: %zu samples could not be unprojected (outside the lens model's "
                   "invertible region); they show background",
                   s.failures);
    scene_free(&s);
    if (st == RIGCAL_STATUS_OK && params->blur > 0.0)
        st = blur(pixels, stride, camera->width, camera->height, params->blur);
    if (st == RIGCAL_STATUS_OK && params->noise > 0.0)
        add_noise(pixels, stride, camera->width, camera->height, params->noise, seed);
    return st;
}

rigcal_status_t rigcal_render_float(float *pixels, size_t stride,
                                    const rigcal_render_params_t *params,
                                    const rigcal_camera_t *camera, const double rt_camera_target[6],
                                    const rigcal_target_t *target)
{
    if (!pixels || !params || !camera || !rt_camera_target || !target)
        return RIGCAL_STATUS_INVAL;
    if (check_camera(camera) != RIGCAL_STATUS_OK || stride < (size_t)camera->width)
        return RIGCAL_STATUS_INVAL;
    return render_float(pixels, stride, params, camera, rt_camera_target, target, params->seed);
}

static rigcal_status_t check_image(const rigcal_image_t *image, const rigcal_camera_t *camera)
{
    if (!image || rigcal_image_check(image) != RIGCAL_STATUS_OK)
        return RIGCAL_STATUS_INVAL;
    if (check_camera(camera) != RIGCAL_STATUS_OK)
        return RIGCAL_STATUS_INVAL;
    if (image->width != camera->width || image->height != camera->height)
        return RIGCAL_STATUS_INVAL;
    if (image->format != RIGCAL_IMAGE_GREY8 && image->format != RIGCAL_IMAGE_GREY16)
        return RIGCAL_STATUS_INVAL;
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t render_image(rigcal_image_t *image, const rigcal_render_params_t *params,
                                    const rigcal_camera_t *camera, const double rt[6],
                                    const rigcal_target_t *target, uint64_t seed)
{
    size_t w = (size_t)camera->width, h = (size_t)camera->height;
    float *buf = malloc(w * h * sizeof *buf);
    if (!buf)
        return RIGCAL_STATUS_NOMEM;
    rigcal_status_t st = render_float(buf, w, params, camera, rt, target, seed);
    if (st != RIGCAL_STATUS_OK) {
        free(buf);
        return st;
    }
    double top = image->format == RIGCAL_IMAGE_GREY8 ? 255.0 : ldexp(1.0, image->bits) - 1.0;
    double scale = top / 255.0;
    for (size_t y = 0; y < h; y++) {
        const float *src = buf + y * w;
        void *row = rigcal_image_row(image, (int32_t)y);
        for (size_t x = 0; x < w; x++) {
            double q = floor((double)src[x] * scale + 0.5);
            q = q < 0.0 ? 0.0 : (q > top ? top : q);
            if (image->format == RIGCAL_IMAGE_GREY8)
                ((uint8_t *)row)[x] = (uint8_t)q;
            else
                ((uint16_t *)row)[x] = (uint16_t)q;
        }
    }
    free(buf);
    return RIGCAL_STATUS_OK;
}

rigcal_status_t rigcal_render(rigcal_image_t *image, const rigcal_render_params_t *params,
                              const rigcal_camera_t *camera, const double rt_camera_target[6],
                              const rigcal_target_t *target)
{
    if (!image || !params || !camera || !rt_camera_target || !target)
        return RIGCAL_STATUS_INVAL;
    rigcal_status_t st = check_image(image, camera);
    if (st != RIGCAL_STATUS_OK)
        return st;
    return render_image(image, params, camera, rt_camera_target, target, params->seed);
}

void rigcal_render_rig_pose(double rt_right_target[6], const rigcal_render_rig_t *rig,
                            const double rt_left_target[6])
{
    rigcal_pose_compose(rt_right_target, rig->rt_right_left, rt_left_target);
}

rigcal_status_t rigcal_render_stereo(rigcal_image_t *left, rigcal_image_t *right,
                                     const rigcal_render_params_t *params,
                                     const rigcal_render_rig_t *rig, const double rt_left_target[6],
                                     const rigcal_target_t *target)
{
    if (!left || !right || !params || !rig || !rt_left_target || !target)
        return RIGCAL_STATUS_INVAL;
    if (!pose_finite(rig->rt_right_left) || !pose_finite(rt_left_target))
        return RIGCAL_STATUS_INVAL;
    rigcal_status_t st = check_image(left, &rig->left);
    if (st == RIGCAL_STATUS_OK)
        st = check_image(right, &rig->right);
    if (st != RIGCAL_STATUS_OK)
        return st;
    double rt_right[6];
    rigcal_render_rig_pose(rt_right, rig, rt_left_target);
    /* Both scenes must be valid before either image is written. */
    scene_t s;
    st = scene_init(&s, params, &rig->right, rt_right, target);
    scene_free(&s);
    if (st != RIGCAL_STATUS_OK)
        return st;
    st = render_image(left, params, &rig->left, rt_left_target, target, params->seed);
    if (st == RIGCAL_STATUS_OK)
        st = render_image(right, params, &rig->right, rt_right, target,
                          rigcal_render_right_seed(params->seed));
    return st;
}

/* ---- Ground truth -------------------------------------------------------------------------- */

static const char *const visibility_names[] = {"visible", "cut", "outside", "behind"};

const char *rigcal_render_visibility_name(rigcal_render_visibility_t visibility)
{
    if ((int)visibility < 0 || (size_t)visibility >= sizeof visibility_names / sizeof(char *))
        return "unknown";
    return visibility_names[visibility];
}

rigcal_status_t rigcal_render_visibility_from_name(rigcal_render_visibility_t *out,
                                                   const char *name)
{
    if (!out || !name)
        return RIGCAL_STATUS_INVAL;
    for (size_t i = 0; i < sizeof visibility_names / sizeof(char *); i++) {
        if (!strcmp(name, visibility_names[i])) {
            *out = (rigcal_render_visibility_t)i;
            return RIGCAL_STATUS_OK;
        }
    }
    return RIGCAL_STATUS_NOTFOUND;
}

/* Solves the n x n system a x = b (row-major, destroyed) by Gaussian elimination with partial
 * pivoting. Returns 0 if it is singular. */
static int solve(double *a, double *b, int n)
{
    for (int c = 0; c < n; c++) {
        int piv = c;
        for (int r = c + 1; r < n; r++)
            if (fabs(a[r * n + c]) > fabs(a[piv * n + c]))
                piv = r;
        if (!(fabs(a[piv * n + c]) > 1e-300))
            return 0;
        if (piv != c) {
            for (int k = 0; k < n; k++) {
                double t = a[c * n + k];
                a[c * n + k] = a[piv * n + k];
                a[piv * n + k] = t;
            }
            double t = b[c];
            b[c] = b[piv];
            b[piv] = t;
        }
        for (int r = c + 1; r < n; r++) {
            double f = a[r * n + c] / a[c * n + c];
            for (int k = c; k < n; k++)
                a[r * n + k] -= f * a[c * n + k];
            b[r] -= f * b[c];
        }
    }
    for (int r = n - 1; r >= 0; r--) {
        double acc = b[r];
        for (int k = r + 1; k < n; k++)
            acc -= a[r * n + k] * b[k];
        b[r] = acc / a[r * n + r];
    }
    return 1;
}

/* An ellipse: centre, semi-axes a (along angle theta) and b. */
typedef struct {
    double cx, cy, a, b, theta;
} ellipse_t;

/* Algebraic fit of a x^2 + b xy + c y^2 + d x + e y + f = 0 with a + c = 1 (a constraint
 * invariant to rotation and translation; it excludes only conics with a + c = 0, none of
 * them ellipses), least squares over the points. */
static int fit_algebraic(ellipse_t *e, const double *pts, size_t n)
{
    double ata[25] = {0}, atb[5] = {0};
    for (size_t i = 0; i < n; i++) {
        double x = pts[2 * i], y = pts[2 * i + 1];
        double row[5] = {x * x - y * y, x * y, x, y, 1.0};
        double rhs = -y * y;
        for (int r = 0; r < 5; r++) {
            for (int c = 0; c < 5; c++)
                ata[r * 5 + c] += row[r] * row[c];
            atb[r] += row[r] * rhs;
        }
    }
    if (!solve(ata, atb, 5))
        return 0;
    double a = atb[0], b = atb[1], c = 1.0 - atb[0], d = atb[2], ee = atb[3], f = atb[4];
    double det = 4.0 * a * c - b * b;
    if (!(det > 0.0))
        return 0;
    double x0 = (b * ee - 2.0 * c * d) / det, y0 = (b * d - 2.0 * a * ee) / det;
    double f0 = a * x0 * x0 + b * x0 * y0 + c * y0 * y0 + d * x0 + ee * y0 + f;
    double theta = 0.5 * atan2(b, a - c);
    double ct = cos(theta), st = sin(theta);
    double l1 = a * ct * ct + b * ct * st + c * st * st;
    double l2 = a * st * st - b * ct * st + c * ct * ct;
    if (!(-f0 / l1 > 0.0) || !(-f0 / l2 > 0.0))
        return 0;
    *e = (ellipse_t){x0, y0, sqrt(-f0 / l1), sqrt(-f0 / l2), theta};
    return 1;
}

/* Geometric (orthogonal distance) fit by Gauss-Newton from `e`: each point's foot on the ellipse
 * by Newton's method on its angle, residual the signed distance, derivatives at the foot
 * (envelope theorem: d dist / d params = -n . dE/dparams). */
static int fit_geometric(ellipse_t *e, const double *pts, size_t n)
{
    for (int it = 0; it < 50; it++) {
        double jtj[25] = {0}, jtr[5] = {0};
        double ct = cos(e->theta), st = sin(e->theta);
        for (size_t i = 0; i < n; i++) {
            double dx = pts[2 * i] - e->cx, dy = pts[2 * i + 1] - e->cy;
            double x = ct * dx + st * dy, y = -st * dx + ct * dy;
            double phi = atan2(e->a * y, e->b * x);
            double ab = e->a * e->a - e->b * e->b;
            for (int k = 0; k < 8; k++) {
                double s = sin(phi), c = cos(phi);
                double g = ab * s * c - x * e->a * s + y * e->b * c;
                double gp = ab * (c * c - s * s) - x * e->a * c - y * e->b * s;
                if (gp == 0.0)
                    break;
                phi -= g / gp;
            }
            double s = sin(phi), c = cos(phi);
            double ex = e->a * c, ey = e->b * s;
            double nx = e->b * c, ny = e->a * s;
            double nn = sqrt(nx * nx + ny * ny);
            nx /= nn;
            ny /= nn;
            double r = nx * (x - ex) + ny * (y - ey);
            /* The normal in image axes, for the centre derivatives. */
            double wx = ct * nx - st * ny, wy = st * nx + ct * ny;
            double jr[5] = {-wx, -wy, -nx * c, -ny * s, nx * ey - ny * ex};
            for (int p = 0; p < 5; p++) {
                for (int q = 0; q < 5; q++)
                    jtj[p * 5 + q] += jr[p] * jr[q];
                jtr[p] -= jr[p] * r;
            }
        }
        if (!solve(jtj, jtr, 5))
            return 0;
        e->cx += jtr[0];
        e->cy += jtr[1];
        e->a += jtr[2];
        e->b += jtr[3];
        e->theta += jtr[4];
        if (!(e->a > 0.0) || !(e->b > 0.0) || !isfinite(e->cx) || !isfinite(e->cy))
            return 0;
        double step = fabs(jtr[0]) + fabs(jtr[1]) + fabs(jtr[2]) + fabs(jtr[3]);
        if (step < 1e-13 * (e->a + e->b) && fabs(jtr[4]) < 1e-13)
            return 1;
    }
    return 1;
}

/* The centre of the ellipse fitted to `n` outline points (pixels); 0 if no ellipse fits. */
static int fit_ellipse_centre(double centre[2], const double *uv, size_t n, double *work)
{
    double mx = 0.0, my = 0.0;
    for (size_t i = 0; i < n; i++) {
        mx += uv[2 * i];
        my += uv[2 * i + 1];
    }
    mx /= (double)n;
    my /= (double)n;
    double ss = 0.0;
    for (size_t i = 0; i < n; i++) {
        double dx = uv[2 * i] - mx, dy = uv[2 * i + 1] - my;
        ss += dx * dx + dy * dy;
    }
    double scale = sqrt(ss / (double)n);
    if (!(scale > 0.0))
        return 0;
    for (size_t i = 0; i < n; i++) {
        work[2 * i] = (uv[2 * i] - mx) / scale;
        work[2 * i + 1] = (uv[2 * i + 1] - my) / scale;
    }
    ellipse_t e;
    if (!fit_algebraic(&e, work, n) || !fit_geometric(&e, work, n))
        return 0;
    centre[0] = mx + scale * e.cx;
    centre[1] = my + scale * e.cy;
    return 1;
}

/* The centre of the exact image of a circle under the pinhole: the pole of the line at infinity
 * with respect to the image conic, H C* H^T (0, 0, 1)^T (Hartley & Zisserman, 2nd ed., 8.3),
 * with C* ~ T diag(r^2, r^2, -1) T^T the circle's dual conic (T the translation to its centre). */
static void conic_centre(double centre[2], const double hp[9], double x, double y, double r)
{
    const double cs[9] = {r * r - x * x, -x * y, -x, -x * y, r * r - y * y, -y, -x, -y, -1.0};
    double ht3[3] = {hp[6], hp[7], hp[8]}; /* H^T e3 */
    double m[3];
    for (int i = 0; i < 3; i++)
        m[i] = cs[3 * i] * ht3[0] + cs[3 * i + 1] * ht3[1] + cs[3 * i + 2] * ht3[2];
    double c[3];
    for (int i = 0; i < 3; i++)
        c[i] = hp[3 * i] * m[0] + hp[3 * i + 1] * m[1] + hp[3 * i + 2] * m[2];
    centre[0] = c[0] / c[2];
    centre[1] = c[1] / c[2];
}

rigcal_status_t rigcal_render_truth(rigcal_render_truth_point_t *points, size_t capacity,
                                    size_t *count, const rigcal_camera_t *camera,
                                    const double rt_camera_target[6], const rigcal_target_t *target)
{
    if (!count || !camera || !rt_camera_target || !target || (capacity > 0 && !points))
        return RIGCAL_STATUS_INVAL;
    if (check_camera(camera) != RIGCAL_STATUS_OK || !pose_finite(rt_camera_target))
        return RIGCAL_STATUS_INVAL;
    size_t n = 0;
    const rigcal_circle_t *circles = rigcal_target_circles(target, &n);
    *count = n;
    if (n > 0 && !circles)
        return RIGCAL_STATUS_INVAL;
    if (capacity < n)
        return RIGCAL_STATUS_RANGE;

    double h[9], hp[9];
    plane_homography(h, rt_camera_target);
    const double k[9] = {camera->fx, camera->skew, camera->cx, 0, camera->fy, camera->cy, 0, 0, 1};
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            hp[3 * i + j] = k[3 * i] * h[j] + k[3 * i + 1] * h[3 + j] + k[3 * i + 2] * h[6 + j];
    const int distorted = camera_distorted(camera);
    double *outline = malloc(4 * OUTLINE_POINTS * sizeof *outline);
    if (!outline)
        return RIGCAL_STATUS_NOMEM;
    const double umax = camera->width - 0.5, vmax = camera->height - 0.5;
    const double tilt = sqrt(h[6] * h[6] + h[7] * h[7]);

    for (size_t i = 0; i < n; i++) {
        const rigcal_circle_t *c = &circles[i];
        rigcal_render_truth_point_t *p = &points[i];
        p->id = c->id;
        p->target[0] = c->x;
        p->target[1] = c->y;
        p->radius = c->radius;
        p->centre[0] = p->centre[1] = NAN;
        p->ellipse[0] = p->ellipse[1] = NAN;
        p->visibility = RIGCAL_RENDER_BEHIND;
        const double pt[3] = {c->x, c->y, 0.0};
        double uv[2];
        if (rigcal_camera_project_pose(uv, NULL, NULL, NULL, camera, rt_camera_target, pt) ==
            RIGCAL_STATUS_OK) {
            p->centre[0] = uv[0];
            p->centre[1] = uv[1];
        }
        /* Nearest depth of the circle: its centre's depth less r times the depth slope. */
        double depth = h[6] * c->x + h[7] * c->y + h[8];
        if (!(depth - c->radius * tilt > 0.0))
            continue;
        size_t inside = 0, ok = 1;
        for (size_t j = 0; j < OUTLINE_POINTS && ok; j++) {
            double a = 2.0 * PI * (double)j / OUTLINE_POINTS;
            const double q[3] = {c->x + c->radius * cos(a), c->y + c->radius * sin(a), 0.0};
            if (rigcal_camera_project_pose(outline + 2 * j, NULL, NULL, NULL, camera,
                                           rt_camera_target, q) != RIGCAL_STATUS_OK)
                ok = 0;
            double u = outline[2 * j], v = outline[2 * j + 1];
            if (u >= -0.5 && u <= umax && v >= -0.5 && v <= vmax)
                inside++;
        }
        if (!ok || !isfinite(p->centre[0]))
            continue;
        if (distorted) {
            if (!fit_ellipse_centre(p->ellipse, outline, OUTLINE_POINTS,
                                    outline + 2 * OUTLINE_POINTS))
                p->ellipse[0] = p->ellipse[1] = NAN;
        } else {
            conic_centre(p->ellipse, hp, c->x, c->y, c->radius);
        }
        int centre_in = p->centre[0] >= -0.5 && p->centre[0] <= umax && p->centre[1] >= -0.5 &&
                        p->centre[1] <= vmax;
        if (inside == OUTLINE_POINTS)
            p->visibility = RIGCAL_RENDER_VISIBLE;
        else if (inside > 0 || centre_in)
            p->visibility = RIGCAL_RENDER_CUT;
        else
            p->visibility = RIGCAL_RENDER_OUTSIDE;
    }
    free(outline);
    return RIGCAL_STATUS_OK;
}
