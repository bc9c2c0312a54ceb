/* SPDX-License-Identifier: MIT */
/* Detection stage 4: sub-pixel edge points of a blob from the grey levels along normal rays. */
#include "rigcal/detect.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "detect_internal.h"

/* Longest profile: (in + out) / step + 1 samples. */
#define EDGE_STEP 0.5
/* Arc length between rays, px: each ray's edge point comes from a strip of pixels this wide. */
#define EDGE_RAY_SPACING 2.0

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
    double px, py; /* point on the approximate ellipse */
    double nx, ny; /* outward unit normal */
} ray_t;

/* Ray parameters t_i = 2 pi i / n by rotation: no trigonometry per ray (the recurrence's
 * rounding drift over 4096 steps is ~1e-13). */
typedef struct {
    double ct, st, cd, sd;
} ray_iter_t;

static void ray_iter_start(ray_iter_t *it, size_t n_rays)
{
    it->ct = 1;
    it->st = 0;
    it->cd = cos(2 * M_PI / (double)n_rays);
    it->sd = sin(2 * M_PI / (double)n_rays);
}

/* (cos t, sin t) of the current ray, then on to the next. */
static void ray_iter_next(ray_iter_t *it, double *ct, double *st)
{
    *ct = it->ct;
    *st = it->st;
    const double ct1 = it->ct * it->cd - it->st * it->sd;
    it->st = it->st * it->cd + it->ct * it->sd;
    it->ct = ct1;
}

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
}

/* The next ray of `it` into r (with its cos t, sin t), unless its slot `v` marks it dropped
 * (v[0] NaN): false then. */
static int kept_ray(ray_t *r, double *ct, double *st, ray_iter_t *it, const float *v,
                    const double centre[2], double a, double b, double cphi, double sphi)
{
    ray_iter_next(it, ct, st);
    if (isnan(v[0]))
        return 0;
    ray_at(r, centre, a, b, cphi, sphi, *ct, *st);
    return 1;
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
static void levels(double *ink, double *paper, int *k_ink, int *k_paper, const float *v, int ns,
                   int k_edge)
{
    float lo = v[0], hi = v[ns - 1];
    int klo = 0, khi = ns - 1;
    for (int k = 0; k <= k_edge; k++)
        if (v[k] < lo) {
            lo = v[k];
            klo = k;
        }
    for (int k = k_edge; k < ns; k++)
        if (v[k] > hi) {
            hi = v[k];
            khi = k;
        }
    *ink = lo;
    *paper = hi;
    *k_ink = klo;
    *k_paper = khi;
}

/* A neighbouring circle's ink in the outer part of the profile: after its highest sample the
 * profile falls again by more than 10% of the local range (noise of a few grey levels does not
 * reach that; a neighbour within the window falls by ~50%). Its blurred tail would pull the mid
 * level crossing towards it, so such rays are dropped unless the caller asks for them
 * (detect_edges_impl's `crowded`). `k_peak` receives the index of that highest sample. */
static int contaminated(int *k_peak, const float *v, int ns, int k_edge)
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
    *k_peak = k_hi;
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

/* Inverse of the standard normal CDF on [0.025, 0.975]: the central rational approximation of
 * P. J. Acklam (2003, relative error < 1.2e-9 there). */
static double probit(double p)
{
    const double q = p - 0.5, r = q * q;
    return (((((-3.969683028665376e+01 * r + 2.209460984245205e+02) * r - 2.759285104469687e+02) *
                  r +
              1.383577518672690e+02) *
                 r -
             3.066479806614716e+01) *
                r +
            2.506628277459239e+00) *
           q /
           (((((-5.447609879822406e+01 * r + 1.615858368580409e+02) * r - 1.556989798598866e+02) *
                  r +
              6.680131188771972e+01) *
                 r -
             1.328068155288572e+01) *
                r +
            1);
}

/* The blurred-edge model on the pixels of one ray's strip: the pixels between offsets lo and hi
 * along the ray whose centres lie within hw (1 + kappa (d - s)) of the ray's line, a sector of
 * the outline's circle of curvature kappa there. The strips of neighbouring rays then tile the
 * annulus round the outline; strips of constant width overlapped inside a bend and left gaps
 * outside it (bench_detect --no-timing: cumcm2008 0.0075 -> 0.0074 px RMS, its circles under
 * 10 px 0.0098 -> 0.0096; agrid 11x4 0.0087 -> 0.0086, distorted 0.0080 -> 0.0078).
 * A straight edge blurred by a Gaussian (the pixel's box adds 1/12 px^2 to its variance, nearly
 * Gaussian too) has grey levels ink + (paper - ink) Phi((d - e) / sigma) at signed distance d:
 * the probit z = Phi^-1(F) of the normalised level F is linear in d, z = k (d - e),
 * k = 1 / sigma. The edge then follows from the pixels themselves, with no interpolation between
 * them (the mid level crossing of bilinearly interpolated samples is off by up to 0.04 px at
 * sigma 0.6, depending on the edge's phase on the pixel grid). Each pixel is weighted by the
 * inverse variance of its z, phi(z)^2 up to the common noise factor, taken at the model's
 * z = k0 d (`k0`: the blob's first estimate of k, d from the mid level crossing) rather than at
 * the pixel's own: weights from the pixel's own level follow its noise (a pixel pushed towards
 * the mid level weighs more, one pushed onto a plateau less), which cost the centres 5% of their
 * error (bench_detect --no-timing --set =cumcm2008: 0.0080 -> 0.0076 px RMS, 0.0103 -> 0.0098
 * for its circles under 10 px, 0.0072 -> 0.0068 for those of 10-20 px). sums: w, w d, w z,
 * w d^2, w d z, with d relative to s. */
static void strip_sums(double sums[5], const rigcal_image_t *im, const ray_t *r, double s,
                       double lo, double hi, double hw, double kappa, double sign, double ink,
                       double paper, double k0)
{
    /* Walk the strip along its dominant axis u: in each pixel column (or row) only the one or two
     * pixels within hw of the ray's line (v) are visited. dn = du nu + dv nv along the ray,
     * dt = dv nu - du nv across it (up to sign). */
    const int xmajor = fabs(r->nx) >= fabs(r->ny);
    const double pu = xmajor ? r->px : r->py, pv = xmajor ? r->py : r->px;
    const double nu = xmajor ? r->nx : r->ny, nv = xmajor ? r->ny : r->nx;
    const int32_t umax = xmajor ? im->width - 1 : im->height - 1;
    const int32_t vmax = xmajor ? im->height - 1 : im->width - 1;
    const double hw_max = hw * fmax(1 + kappa * (hi - s), 1);
    const double ua = pu + fmin(lo * nu, hi * nu) - hw_max * fabs(nv);
    const double ub = pu + fmax(lo * nu, hi * nu) + hw_max * fabs(nv);
    const int32_t u0 = (int32_t)fmax(ceil(ua), 0), u1 = (int32_t)fmin(floor(ub), umax);
    const double inv_c = 1 / (paper - ink), inv_nu = 1 / nu, span = fabs(hw_max * inv_nu);
    const double k02 = k0 * k0;
    double sw = 0, swd = 0, swz = 0, swdd = 0, swdz = 0;
    for (int32_t u = u0; u <= u1; u++) {
        const double du = u - pu, vc = pv + du * nv * inv_nu;
        const int32_t v0 = (int32_t)fmax(ceil(vc - span), 0),
                      v1 = (int32_t)fmin(floor(vc + span), vmax);
        for (int32_t v = v0; v <= v1; v++) {
            const double dn = du * nu + (v - pv) * nv;
            if (dn < lo || dn > hi || fabs((v - pv) * nu - du * nv) > hw * (1 + kappa * (dn - s)))
                continue;
            const int32_t x = xmajor ? u : v, y = xmajor ? v : u;
            const uint8_t *row = rigcal_image_row(im, y);
            const double g = im->format == RIGCAL_IMAGE_GREY8
                                 ? row[x]
                                 : ((const uint16_t *)(const void *)row)[x];
            const double f = (sign * g - ink) * inv_c;
            if (!(f >= 0.025 && f <= 0.975))
                continue; /* on the plateaus: no position information, z undefined */
            const double z = probit(f), d = dn - s;
            /* phi(k0 d)^2 ~ exp(-u), u = (k0 d)^2, as (1 - u / 8)^8, 0 from u = 8 (|z| 2.8): no
             * exp per pixel (bench_detect --timing, 1280x960: 1.49 -> 1.41 ms), and the tails'
             * probits, the noisiest, weigh less (every set's RMS the same or 0.0001 px lower) */
            const double t8 = 1 - 0.125 * k02 * d * d, t2 = t8 * t8, t4 = t2 * t2;
            const double w = t8 > 0 ? t4 * t4 : 0;
            sw += w;
            swd += w * d;
            swz += w * z;
            swdd += w * d * d;
            swdz += w * d * z;
        }
    }
    sums[0] = sw;
    sums[1] = swd;
    sums[2] = swz;
    sums[3] = swdd;
    sums[4] = swdz;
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
                                           axes, angle, dark_inside, search_px, 1, 0, NULL, NULL,
                                           NULL, NULL);
    free(ws);
    return st;
}

size_t edge_ray_count(const double axes[2], size_t capacity)
{
    /* One ray per EDGE_RAY_SPACING px of perimeter (Ramanujan's approximation), at least 24. */
    const double a = axes[0], b = axes[1];
    const double perim = M_PI * (3 * (a + b) - sqrt((3 * a + b) * (a + 3 * b)));
    const double n = fmax(24.0, ceil(perim / EDGE_RAY_SPACING));
    return n < (double)capacity ? (size_t)n : capacity;
}

rigcal_status_t detect_edges_impl(double *points_xy, size_t capacity, size_t *count,
                                  double *contrast, float *ws, const rigcal_image_t *image,
                                  const double centre[2], const double axes[2], double angle,
                                  int32_t dark_inside, double search_px, int32_t refine,
                                  int32_t crowded, size_t *n_crowded, double *weights,
                                  double levels_out[2], size_t *n_mirrored)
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
    const double w_end = -w_in + (ns - 1) * EDGE_STEP; /* the profile's outer end */
    const size_t n_rays = edge_ray_count(axes, capacity);

    /* Pass 1: sample and keep every profile; ink and paper levels per ray -> models linear in the
     * ray point's offset from the centre (in units of the major semi-axis), which follow a linear
     * illumination gradient across the blob without the per-ray noise. */
    double mi[9] = {0}, mp[9] = {0}, ri[3] = {0}, rp[3] = {0};
    size_t n_ok = 0;
    if (n_crowded)
        *n_crowded = 0;
    ray_iter_t it;
    ray_iter_start(&it, n_rays);
    for (size_t i = 0; i < n_rays; i++) {
        float *v = ws + i * EDGE_MAX_SAMPLES;
        double cti, sti;
        ray_iter_next(&it, &cti, &sti);
        ray_t r;
        ray_at(&r, centre, a, b, cphi, sphi, cti, sti);
        int k_peak = 0;
        if (!profile(v, ns, image, &r, -w_in, sign)) {
            v[0] = NAN;
            continue;
        }
        if (contaminated(&k_peak, v, ns, k_edge)) {
            if (!crowded) {
                if (n_crowded)
                    (*n_crowded)++;
                v[0] = NAN;
                continue;
            }
            /* The profile ends at its plate maximum: the neighbour's ink beyond is cut off. */
            for (int k = k_peak + 1; k < ns; k++)
                v[k] = v[k_peak];
        }
        double ink, paper;
        int k_ink, k_paper;
        levels(&ink, &paper, &k_ink, &k_paper, v, ns, k_edge);
        /* Each level belongs where it was sampled: the plate's maximum lies up to 4.5 px out,
         * and attributed to the edge it would inflate a gradient by (R + 4.5) / R. */
        const double s_ink = -w_in + k_ink * EDGE_STEP, s_paper = -w_in + k_paper * EDGE_STEP;
        const double fi[3] = {1, (r.px + s_ink * r.nx - centre[0]) / a,
                              (r.py + s_ink * r.ny - centre[1]) / a};
        const double fp[3] = {1, (r.px + s_paper * r.nx - centre[0]) / a,
                              (r.py + s_paper * r.ny - centre[1]) / a};
        for (int p = 0; p < 3; p++) {
            for (int q = 0; q < 3; q++) {
                mi[3 * p + q] += fi[p] * fi[q];
                mp[3 * p + q] += fp[p] * fp[q];
            }
            ri[p] += fi[p] * ink;
            rp[p] += fp[p] * paper;
        }
        n_ok++;
    }
    if (n_ok < 6)
        return RIGCAL_STATUS_NOTFOUND;
    double ci[3], cp[3];
    if (!solve3(ci, mi, ri) || !solve3(cp, mp, rp)) {
        /* Rays from one side only: constant levels. */
        ci[0] = ri[0] / mi[0];
        cp[0] = rp[0] / mp[0];
        ci[1] = ci[2] = cp[1] = cp[2] = 0;
    }
    const double mean_contrast = cp[0] - ci[0];
    if (contrast)
        *contrast = mean_contrast;
    if (!(mean_contrast > 0))
        return RIGCAL_STATUS_NOTFOUND;

    /* Pass 2: the crossing of the mid level nearest the paper side, linearly interpolated, and
     * the profile's slope there, pooled into the first estimate of the edge's steepness k0 (the
     * strips' weights). The ray's workspace slot keeps, past its samples: the crossing (v[0]),
     * its strip's bounds and levels (v[7] .. v[10]). */
    const double strip = refine ? 3.0 : 0.0;
    double slope_sum = 0;
    size_t n_slopes = 0;
    ray_iter_start(&it, n_rays);
    for (size_t i = 0; i < n_rays; i++) {
        float *v = ws + i * EDGE_MAX_SAMPLES;
        double cti, sti;
        ray_t r;
        if (!kept_ray(&r, &cti, &sti, &it, v, centre, a, b, cphi, sphi))
            continue;
        /* Illumination multiplies both levels: its variation across the blob is taken from the
         * brighter level's first harmonic, and the darker level follows in proportion (the dark
         * level's own harmonic, from a few dark samples near the centre, is noisy: on a 5 px
         * circle that noise alone costs 0.01 px of centre error). */
        const double ux = (r.px - centre[0]) / a, uy = (r.py - centre[1]) / a;
        double ink, paper;
        if (dark_inside) {
            paper = cp[0] + cp[1] * ux + cp[2] * uy;
            ink = ci[0] * paper / cp[0];
        } else {
            ink = ci[0] + ci[1] * ux + ci[2] * uy;
            paper = cp[0] * ink / ci[0];
        }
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
        int k = k_hi;
        while (k > 0 && v[k - 1] >= mid)
            k--;
        if (hi - lo < 0.6 * mean_contrast || hi <= mid || k == 0 || !(paper > ink)) {
            v[0] = NAN; /* no clear edge, or no dark side before the light one */
            continue;
        }
        const double t = (mid - v[k - 1]) / (v[k] - v[k - 1]);
        const double s = -w_in + ((k - 1) + t) * EDGE_STEP;
        slope_sum += (v[k] - v[k - 1]) / (EDGE_STEP * (paper - ink));
        n_slopes++;
        /* The ink's lowest sample inside the crossing (before v[0] is overwritten). */
        int k_lo = 0;
        for (int j = 1; refine && j < k; j++)
            k_lo = v[j] < v[k_lo] ? j : k_lo;
        /* Outwards only up to the plate's highest sample: past it the profile is flat or falls
         * towards a neighbouring circle, whose blurred edge would pull this one. Inwards only
         * down to the ink's lowest sample: a circle printed as a dark outline round a lighter
         * fill (OpenCV's test photos) rises again inside it, and those levels are no edge. */
        const double s_hi = -w_in + k_hi * EDGE_STEP, s_lo = -w_in + k_lo * EDGE_STEP;
        v[0] = (float)s;
        v[7] = (float)fmax(s - strip, s_lo);
        v[8] = (float)fmin(s + strip, fmin(s_hi, w_end));
        v[9] = (float)ink;
        v[10] = (float)paper;
    }
    /* Pass 3 (with `refine`): the pixels of each ray's strip fitted by the blurred-edge model,
     * weighted at k0: the normalised slope at the crossing is k phi(0), less the bilinear
     * samples' smoothing (k0 is then low on sharp edges, and the weights a little wide). The
     * slot's v[1] .. v[5] take the strip's sums. */
    const double k0 = n_slopes ? slope_sum / (double)n_slopes * 2.5066282746310002 : 0;
    double k_num = 0, k_den = 0;
    ray_iter_start(&it, n_rays);
    for (size_t i = 0; refine && i < n_rays; i++) {
        float *v = ws + i * EDGE_MAX_SAMPLES;
        double cti, sti;
        ray_t r;
        if (!kept_ray(&r, &cti, &sti, &it, v, centre, a, b, cphi, sphi))
            continue;
        /* Half the arc length to the neighbouring rays, and the curvature ab / q^3 there. */
        const double q_t = sqrt(a * a * sti * sti + b * b * cti * cti);
        const double hw = M_PI * q_t / (double)n_rays;
        const double kappa = a * b / (q_t * q_t * q_t);
        double sums[5];
        strip_sums(sums, image, &r, v[0], v[7], v[8], hw, kappa, sign, v[9], v[10], k0);
        for (int q = 0; q < 5; q++)
            v[1 + q] = (float)sums[q];
        if (sums[0] > 0) {
            k_num += sums[4] - sums[1] * sums[2] / sums[0];
            k_den += sums[3] - sums[1] * sums[1] / sums[0];
        }
    }
    /* Blur pulls each edge point inwards by an amount that grows with the outline's curvature
     * there (0.3-0.6 px at the ends of a narrow steep ellipse, semi-axes 16-35 x 5-8 px, blur
     * 1.1-1.5 px): the same at both ends of every diameter, so the points' inward pulls cancel in
     * the fitted centre only while the points come in mirror pairs through it. A ray lost on one
     * side (a neighbour's ink in its window) breaks that and moves the centre away from the lost
     * side, by up to 0.07 px for a neighbour a few px off the flank near one end: its mirror ray
     * goes too. The rays' centre is the blob's first estimate, within a fraction of a pixel of
     * the true one, close enough for the pulls to match. Not when that leaves fewer than half the
     * rays, nor on a blob of minor semi-axis under 4 px: crowded by steeply seen neighbours, its
     * shape from the fewer points is too noisy to identify it by (2 of 44 circles lost on a
     * rendered frame), and its ellipse comes from the intensity model later (detect.c).
     * Ray i's mirror lies at index i + n/2: the ray there, or (n odd) both rays beside it. Each
     * ray's slot keeps in v[6] whether the ray found its edge (its samples are spent). */
    for (size_t i = 0; i < n_rays; i++) {
        float *v = ws + i * EDGE_MAX_SAMPLES;
        v[6] = isnan(v[0]) ? 1.0f : 0.0f;
    }
    size_t n_lost = 0, n_kept = 0;
    for (int pass = 0; pass < 2; pass++) {
        for (size_t i = 0; i < n_rays; i++) {
            float *v = ws + i * EDGE_MAX_SAMPLES;
            const size_t j0 = (i + n_rays / 2) % n_rays, j1 = (i + (n_rays + 1) / 2) % n_rays;
            if (v[6] != 0)
                continue;
            const int lone =
                ws[j0 * EDGE_MAX_SAMPLES + 6] != 0 || ws[j1 * EDGE_MAX_SAMPLES + 6] != 0;
            if (pass == 0) {
                n_kept += !lone;
            } else if (lone) {
                v[0] = NAN;
                n_lost++;
            }
        }
        if (2 * n_kept < n_rays || b < 4.0)
            break;
    }
    if (n_mirrored)
        *n_mirrored = n_lost;
    /* The edge's steepness (1 / its blur sigma) pooled over the rays; each ray's offset is then
     * its strip's weighted mean of d - z / k. */
    const double kz = k_den > 0 ? k_num / k_den : 0;
    const int use_fit = refine && kz > 0 && isfinite(kz);
    if (levels_out) {
        levels_out[0] = sign * cp[0];
        levels_out[1] = use_fit ? 1 / kz : 0;
    }
    /* Blur moves an edge under an illumination gradient: the image is G * (L R) = L (G * R) +
     * sigma^2 grad L . grad (G * R) for reflectance R, illumination L linear across the blob and
     * a Gaussian G of variance sigma^2 (by G'(t) = -t G(t) / sigma^2), so the levels normalised
     * by L cross the mid level displaced by -sigma^2 grad L / L, towards the darker side: the
     * whole outline is translated (0.004 px at sigma 1 on a small plate lit with a 30% gradient).
     * sigma^2 = 1 / k^2 (the pixel's box is part of it, and of the displacement, alike). */
    double shift[2] = {0, 0};
    if (use_fit) {
        const double *lc = dark_inside ? cp : ci;
        shift[0] = lc[1] / (a * lc[0] * kz * kz);
        shift[1] = lc[2] / (a * lc[0] * kz * kz);
    }
    /* A refined point's variance is that of its strip's weighted mean, 1 / (k^2 sum w) up to the
     * common noise factor: its weight is its sum w, over the mean of those sums (points left at
     * their mid level crossing get the mean). */
    double w_sum = 0;
    size_t w_n = 0;
    for (size_t i = 0; use_fit && i < n_rays; i++) {
        const float *v = ws + i * EDGE_MAX_SAMPLES;
        if (!isnan(v[0]) && v[1] > 0) {
            w_sum += v[1];
            w_n++;
        }
    }
    const double w_mean = w_n ? w_sum / (double)w_n : 1.0;
    size_t n = 0;
    ray_iter_start(&it, n_rays);
    for (size_t i = 0; i < n_rays; i++) {
        const float *v = ws + i * EDGE_MAX_SAMPLES;
        double cti, sti;
        ray_t r;
        if (!kept_ray(&r, &cti, &sti, &it, v, centre, a, b, cphi, sphi))
            continue;
        double s = v[0], w = 1.0;
        if (use_fit && v[1] > 0) {
            const double ds = (v[2] - v[3] / kz) / v[1];
            if (fabs(ds) < strip) {
                s += ds;
                w = v[1] / w_mean;
            }
        }
        if (weights)
            weights[n] = w;
        points_xy[2 * n] = r.px + s * r.nx + shift[0];
        points_xy[2 * n + 1] = r.py + s * r.ny + shift[1];
        n++;
    }
    *count = n;
    return n ? RIGCAL_STATUS_OK : RIGCAL_STATUS_NOTFOUND;
}
