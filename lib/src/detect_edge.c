/* SPDX-License-Identifier: MIT */
/* Detection stage 4: sub-pixel edge points of a blob from the grey levels along normal rays. */
#include "rigcal/detect.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "detect_internal.h"

/* Longest profile: (in + out) / step + 1 samples. */
#define EDGE_STEP 0.5

static double sample_bilinear(const rigcal_image_t *im, double x, double y)
{
    const double fx = floor(x), fy = floor(y);
    const int32_t x0 = (int32_t)fx, y0 = (int32_t)fy;
    const double ax = x - fx, ay = y - fy;
    const uint8_t *r0 = rigcal_image_row(im, y0);
    const uint8_t *r1 = rigcal_image_row(im, y0 + 1);
    double p00, p01, p10, p11;
    if (im->format == RIGCAL_IMAGE_GREY8) {
        p00 = r0[x0];
        p01 = r0[x0 + 1];
        p10 = r1[x0];
        p11 = r1[x0 + 1];
    } else {
        const uint16_t *s0 = (const uint16_t *)(const void *)r0;
        const uint16_t *s1 = (const uint16_t *)(const void *)r1;
        p00 = s0[x0];
        p01 = s0[x0 + 1];
        p10 = s1[x0];
        p11 = s1[x0 + 1];
    }
    const double top = p00 + ax * (p01 - p00), bot = p10 + ax * (p11 - p10);
    return top + ay * (bot - top);
}

typedef struct {
    double px, py;   /* point on the approximate ellipse */
    double nx, ny;   /* outward unit normal */
    double cth, sth; /* direction of the point from the centre, for the level model */
} ray_t;

/* The ray at ellipse parameter t, given (cos t, sin t). */
static void ray_at(ray_t *r, const double centre[2], double a, double b, double cphi, double sphi,
                   double ct, double st)
{
    const double ex = a * ct, ey = b * st;
    r->px = centre[0] + cphi * ex - sphi * ey;
    r->py = centre[1] + sphi * ex + cphi * ey;
    double nx = b * ct, ny = a * st;
    const double nn = sqrt(nx * nx + ny * ny);
    nx /= nn;
    ny /= nn;
    r->nx = cphi * nx - sphi * ny;
    r->ny = sphi * nx + cphi * ny;
    const double dx = r->px - centre[0], dy = r->py - centre[1], dd = sqrt(dx * dx + dy * dy);
    r->cth = dd > 0 ? dx / dd : 1;
    r->sth = dd > 0 ? dy / dd : 0;
}

/* Samples the profile along a ray, as "dark inside" (negated for light blobs). False if it
 * leaves the image. */
static int profile(float *v, int ns, const rigcal_image_t *im, const ray_t *r, double s0,
                   double sign)
{
    const double xa = r->px + s0 * r->nx, ya = r->py + s0 * r->ny;
    const double len = (ns - 1) * EDGE_STEP;
    const double xb = xa + len * r->nx, yb = ya + len * r->ny;
    const double lo = 0, hx = im->width - 1.000001, hy = im->height - 1.000001;
    if (!(xa >= lo && xb >= lo && ya >= lo && yb >= lo && xa < hx && xb < hx && ya < hy && yb < hy))
        return 0;
    const double sx = EDGE_STEP * r->nx, sy = EDGE_STEP * r->ny;
    if (im->format == RIGCAL_IMAGE_GREY8) {
        const uint8_t *base = im->data;
        const size_t stride = im->stride_bytes;
        for (int k = 0; k < ns; k++) {
            const double x = xa + k * sx, y = ya + k * sy;
            const int32_t x0 = (int32_t)x, y0 = (int32_t)y; /* >= 0: truncation is floor */
            const float ax = (float)(x - x0), ay = (float)(y - y0);
            const uint8_t *p = base + (size_t)y0 * stride + x0;
            const float top = p[0] + ax * (float)(p[1] - p[0]);
            const float bot = p[stride] + ax * (float)(p[stride + 1] - p[stride]);
            v[k] = (float)sign * (top + ay * (bot - top));
        }
    } else {
        for (int k = 0; k < ns; k++)
            v[k] = (float)(sign * sample_bilinear(im, xa + k * sx, ya + k * sy));
    }
    return 1;
}

/* Ink = lowest sample of the inner part, paper = highest of the outer part: robust to a
 * neighbouring circle entering the far end of a ray. Min and max are biased by the noise by the
 * same amount in opposite directions, so their mean is not. */
static void levels(double *ink, double *paper, const float *v, int ns, int k_edge)
{
    float lo = v[0], hi = v[ns - 1];
    for (int k = 0; k <= k_edge; k++)
        lo = v[k] < lo ? v[k] : lo;
    for (int k = k_edge; k < ns; k++)
        hi = v[k] > hi ? v[k] : hi;
    *ink = lo;
    *paper = hi;
}

/* A neighbouring circle's ink in the outer part of the profile: after its highest sample the
 * profile falls again by more than 10% of the local range (noise of a few grey levels does not
 * reach that; a neighbour within the window falls by ~50%). Its blurred tail would pull the mid
 * level crossing towards it, so such rays are dropped. */
static int contaminated(const float *v, int ns, int k_edge)
{
    int k_hi = k_edge;
    float hi = v[k_edge], lo = v[0];
    for (int k = 0; k < ns; k++)
        lo = v[k] < lo ? v[k] : lo;
    for (int k = k_edge; k < ns; k++)
        if (v[k] > hi) {
            hi = v[k];
            k_hi = k;
        }
    float after = hi;
    for (int k = k_hi + 1; k < ns; k++)
        after = v[k] < after ? v[k] : after;
    return hi - after > 0.1f * (hi - lo);
}

/* Solves the 3x3 normal equations of a first-harmonic model c0 + c1 cos + c2 sin. */
static int solve3(double c[3], const double m[9], const double r[3])
{
    const double det = m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6]) +
                       m[2] * (m[3] * m[7] - m[4] * m[6]);
    if (!(fabs(det) > 1e-12))
        return 0;
    for (int i = 0; i < 3; i++) {
        double mm[9];
        memcpy(mm, m, sizeof mm);
        mm[i] = r[0];
        mm[3 + i] = r[1];
        mm[6 + i] = r[2];
        c[i] = (mm[0] * (mm[4] * mm[8] - mm[5] * mm[7]) - mm[1] * (mm[3] * mm[8] - mm[5] * mm[6]) +
                mm[2] * (mm[3] * mm[7] - mm[4] * mm[6])) /
               det;
    }
    return 1;
}

rigcal_status_t rigcal_detect_edges(double *points_xy, size_t capacity, size_t *count,
                                    double *contrast, const rigcal_image_t *image,
                                    const double centre[2], const double axes[2], double angle,
                                    int32_t dark_inside, double search_px)
{
    if (count)
        *count = 0;
    if (!points_xy || !count || !image || !centre || !axes || capacity < 6 ||
        rigcal_image_check(image) != RIGCAL_STATUS_OK || !isfinite(centre[0]) ||
        !isfinite(centre[1]) || !(axes[0] > 0) || !(axes[1] > 0) || !isfinite(axes[0]) ||
        !isfinite(axes[1]) || !isfinite(angle) || !(search_px >= 0) || !isfinite(search_px))
        return RIGCAL_STATUS_INVAL;
    const size_t n_rays = edge_ray_count(axes, capacity);
    float *ws = malloc(n_rays * EDGE_MAX_SAMPLES * sizeof *ws);
    if (!ws)
        return RIGCAL_STATUS_NOMEM;
    rigcal_status_t st = detect_edges_impl(points_xy, capacity, count, contrast, ws, image, centre,
                                           axes, angle, dark_inside, search_px);
    free(ws);
    return st;
}

size_t edge_ray_count(const double axes[2], size_t capacity)
{
    /* About one ray per pixel of perimeter (Ramanujan's approximation), at least 24. */
    const double a = axes[0], b = axes[1];
    const double perim = M_PI * (3 * (a + b) - sqrt((3 * a + b) * (a + 3 * b)));
    const double n = fmax(24.0, ceil(perim));
    return n < (double)capacity ? (size_t)n : capacity;
}

rigcal_status_t detect_edges_impl(double *points_xy, size_t capacity, size_t *count,
                                  double *contrast, float *ws, const rigcal_image_t *image,
                                  const double centre[2], const double axes[2], double angle,
                                  int32_t dark_inside, double search_px)
{
    const double a = axes[0], b = axes[1];
    const double cphi = cos(angle), sphi = sin(angle);
    const double sign = dark_inside ? 1.0 : -1.0;
    /* Search window: outward 3 blur sigmas (1.5 px) beyond the edge, so a neighbouring circle
     * whose edge lies outside the window moves ours by under 0.15% of the contrast (< 0.005 px),
     * and one inside it shows as a fall after the plate level (see contaminated()); inward never
     * past 70% of the minor axis. */
    const double w_out = search_px > 0 ? search_px : 4.5;
    double w_in = fmin(w_out, 0.7 * b);
    int ns = (int)floor((w_in + w_out) / EDGE_STEP) + 1;
    if (ns > EDGE_MAX_SAMPLES) {
        ns = EDGE_MAX_SAMPLES;
        w_in = fmin(w_in, (ns - 1) * EDGE_STEP / 2);
    }
    if (ns < 5)
        return RIGCAL_STATUS_NOTFOUND;
    const int k_edge = (int)lround(w_in / EDGE_STEP);
    const size_t n_rays = edge_ray_count(axes, capacity);

    /* Pass 1: sample and keep every profile; ink and paper levels per ray -> first-harmonic
     * models, which follow a linear illumination gradient across the blob without the per-ray
     * noise. */
    double mi[9] = {0}, ri[3] = {0}, rp[3] = {0};
    size_t n_ok = 0;
    /* Ray parameters t_i = 2 pi i / n by rotation: no trigonometry per ray (the recurrence's
     * rounding drift over 4096 steps is ~1e-13). */
    const double cd = cos(2 * M_PI / (double)n_rays), sd = sin(2 * M_PI / (double)n_rays);
    double ct = 1, st = 0;
    for (size_t i = 0; i < n_rays; i++) {
        float *v = ws + i * EDGE_MAX_SAMPLES;
        ray_t r;
        ray_at(&r, centre, a, b, cphi, sphi, ct, st);
        const double ct1 = ct * cd - st * sd;
        st = st * cd + ct * sd;
        ct = ct1;
        if (!profile(v, ns, image, &r, -w_in, sign) || contaminated(v, ns, k_edge)) {
            v[0] = NAN;
            continue;
        }
        double ink, paper;
        levels(&ink, &paper, v, ns, k_edge);
        const double f[3] = {1, r.cth, r.sth};
        for (int p = 0; p < 3; p++) {
            for (int q = 0; q < 3; q++)
                mi[3 * p + q] += f[p] * f[q];
            ri[p] += f[p] * ink;
            rp[p] += f[p] * paper;
        }
        n_ok++;
    }
    if (n_ok < 6)
        return RIGCAL_STATUS_NOTFOUND;
    double ci[3], cp[3];
    if (!solve3(ci, mi, ri) || !solve3(cp, mi, rp)) {
        /* Rays from one side only: constant levels. */
        ci[0] = ri[0] / mi[0];
        cp[0] = rp[0] / mi[0];
        ci[1] = ci[2] = cp[1] = cp[2] = 0;
    }
    const double mean_contrast = cp[0] - ci[0];
    if (contrast)
        *contrast = mean_contrast;
    if (!(mean_contrast > 0))
        return RIGCAL_STATUS_NOTFOUND;

    /* Pass 2: the crossing of the mid level nearest the paper side, linearly interpolated. */
    size_t n = 0;
    ct = 1;
    st = 0;
    for (size_t i = 0; i < n_rays; i++) {
        const float *v = ws + i * EDGE_MAX_SAMPLES;
        const double cti = ct, sti = st;
        const double ct1 = ct * cd - st * sd;
        st = st * cd + ct * sd;
        ct = ct1;
        if (isnan(v[0]))
            continue;
        ray_t r;
        ray_at(&r, centre, a, b, cphi, sphi, cti, sti);
        const double ink = ci[0] + ci[1] * r.cth + ci[2] * r.sth;
        const double paper = cp[0] + cp[1] * r.cth + cp[2] * r.sth;
        const double mid = 0.5 * (ink + paper);
        /* A clear edge: the profile spans most of the blob's contrast. */
        double lo = v[0], hi = v[0];
        int k_hi = 0;
        for (int k = 1; k < ns; k++) {
            lo = v[k] < lo ? v[k] : lo;
            if (v[k] > hi) {
                hi = v[k];
                k_hi = k;
            }
        }
        if (hi - lo < 0.6 * mean_contrast || hi <= mid)
            continue;
        int k = k_hi;
        while (k > 0 && v[k - 1] >= mid)
            k--;
        if (k == 0)
            continue; /* no dark side before the light one */
        const double t = (mid - v[k - 1]) / (v[k] - v[k - 1]);
        const double s = -w_in + ((k - 1) + t) * EDGE_STEP;
        points_xy[2 * n] = r.px + s * r.nx;
        points_xy[2 * n + 1] = r.py + s * r.ny;
        n++;
    }
    *count = n;
    return n ? RIGCAL_STATUS_OK : RIGCAL_STATUS_NOTFOUND;
}
