/* SPDX-License-Identifier: MIT */
/* Detection stage 5b: a small blob's ellipse refined by a blurred-ellipse intensity model fitted
 * to its pixels. */
#include <math.h>
#include <string.h>

#include "detect_internal.h"

/* Parameters: centre, semi-axes, angle; paper level, contrast, blur sigma; illumination slope. */
enum { P_CX, P_CY, P_A, P_B, P_PHI, P_PAPER, P_CON, P_S, P_GX, P_GY, NP };

/* Standard normal CDF of -t and density at t (both under 1e-14 beyond t = 8: the paper). */
static inline void phi_pair(double t, double *cdf_neg, double *pdf)
{
    if (t > 8) {
        *cdf_neg = *pdf = 0;
        return;
    }
    *cdf_neg = 0.5 * erfc(t * M_SQRT1_2);
    *pdf = 0.3989422804014327 * exp(-0.5 * t * t);
}

/* Signed distance (positive outside) of (qx, qy), in the ellipse's own frame, to the ellipse of
 * semi-axes a, b, with rho the normalised radius sqrt(u^2 + v^2) (u = qx / a, v = qy / b) and
 * g = |(qx / a^2, qy / b^2)|. Outside, d = rho (rho - 1) / g: exact on the axes and for circles.
 * Inside, Sampson's (rho^2 - 1) / (2 g), which joins it smoothly (C1) at the outline and tends
 * to -infinity at the centre: the model stays smooth there (a finite limit would depend on the
 * direction, a step that the pixel grid would alias into a centre error on narrow ellipses).
 * This is the window's and the mask's test, which fixes which pixels are fitted. */
static inline double ellipse_distance_only(double qx, double qy, double a, double b)
{
    const double u = qx / a, v = qy / b;
    const double rho = sqrt(u * u + v * v);
    const double g2 = u * u / (a * a) + v * v / (b * b);
    if (!(rho > 1e-9) || !(g2 > 0))
        return -1e9;
    const int out = rho > 1;
    const double h = out ? rho * (rho - 1) : rho * rho - 1;
    return (out ? 1 : 0.5) * h / sqrt(g2);
}

/* The model's ellipse_distance_only, given ia = 1 / a and ib = 1 / b, with d(d)/d(qx, qy, a, b)
 * in `dd`. Every pass of the fit evaluates it at every pixel: by reciprocals it takes two
 * divisions rather than seventeen (a division costs several multiplications' time, more on
 * small ARM cores); rounding moved the fitted centres by 7e-13 px at most (rigcal detect --json,
 * tests/fixtures/rig's 244 frames). */
static inline double ellipse_distance(double dd[4], double qx, double qy, double ia, double ib)
{
    const double u = qx * ia, v = qy * ib;
    const double rho = sqrt(u * u + v * v);
    const double g2 = u * u * (ia * ia) + v * v * (ib * ib);
    if (!(rho > 1e-9) || !(g2 > 0)) {
        dd[0] = dd[1] = dd[2] = dd[3] = 0;
        return -1e9;
    }
    const double g = sqrt(g2), ig = 1 / g, irho = 1 / rho;
    const int out = rho > 1;
    const double h = out ? rho * (rho - 1) : rho * rho - 1, hp = out ? 2 * rho - 1 : 2 * rho;
    const double k = out ? 1 : 0.5;
    /* 1 / (a rho), 1 / (b rho); 1 / (a^3 g), 1 / (b^3 g) */
    const double ra = ia * irho, rb = ib * irho;
    const double ga = ia * ia * ia * ig, gb = ib * ib * ib * ig;
    const double drho[4] = {u * ra, v * rb, -u * u * ra, -v * v * rb};
    const double dg[4] = {u * ga, v * gb, -2 * u * u * ga, -2 * v * v * gb};
    const double kg = k * ig * ig;
    for (int i = 0; i < 4; i++)
        dd[i] = kg * (hp * drho[i] * g - h * dg[i]);
    return k * h * ig;
}

/* Cholesky solve of the n x n SPD system m x = r (m row-major, overwritten). */
static int chol_solve(double *x, double *m, const double *r, int n)
{
    for (int j = 0; j < n; j++) {
        double s = m[j * n + j];
        for (int k = 0; k < j; k++)
            s -= m[j * n + k] * m[j * n + k];
        if (!(s > 0))
            return 0;
        const double l = sqrt(s);
        m[j * n + j] = l;
        for (int i = j + 1; i < n; i++) {
            double t = m[i * n + j];
            for (int k = 0; k < j; k++)
                t -= m[i * n + k] * m[j * n + k];
            m[i * n + j] = t / l;
        }
    }
    for (int i = 0; i < n; i++) {
        double t = r[i];
        for (int k = 0; k < i; k++)
            t -= m[i * n + k] * x[k];
        x[i] = t / m[i * n + i];
    }
    for (int i = n - 1; i >= 0; i--) {
        double t = x[i];
        for (int k = i + 1; k < n; k++)
            t -= m[k * n + i] * x[k];
        x[i] = t / m[i * n + i];
    }
    return 1;
}

static inline double grey(const rigcal_image_t *im, int32_t x, int32_t y)
{
    const uint8_t *row = rigcal_image_row(im, y);
    return im->format == RIGCAL_IMAGE_GREY8 ? row[x] : ((const uint16_t *)(const void *)row)[x];
}

/* The pixels fitted: those within `w` px outside the window's ellipse (and all inside it), less
 * those the mask excludes (near something foreign) or whose mirror image through the window's
 * centre it excludes. The mask covers the pixels x0 .. x0 + mw - 1, y0 .. y0 + mh - 1. The
 * window's pixels, listed once per window (window_pixels) as offsets from the mask's corner in
 * raster order, are what every pass of the fit goes over. */
typedef struct {
    double cx, cy, a, b, cs, sn, w;
    const uint8_t *mask;
    int32_t mx0, my0, mw, mh;
    int any_masked;
    int16_t (*px)[2];
    size_t n_px;
} window_t;

static inline int masked(const window_t *win, double x, double y)
{
    const int32_t i = (int32_t)lround(x) - win->mx0, j = (int32_t)lround(y) - win->my0;
    return i < 0 || j < 0 || i >= win->mw || j >= win->mh || win->mask[j * win->mw + i];
}

typedef struct {
    double jtj[NP * NP], jtr[NP], ssr;
    size_t n;
} normal_t;

/* Lists the window's pixels (win->px, which has room for the mask's). RANGE if the window leaves
 * the image. */
static rigcal_status_t window_pixels(window_t *win, const rigcal_image_t *im)
{
    /* Bounding box of the window's ellipse grown by w. */
    const double ex = sqrt(win->a * win->a * win->cs * win->cs + win->b * win->b * win->sn * win->sn);
    const double ey = sqrt(win->a * win->a * win->sn * win->sn + win->b * win->b * win->cs * win->cs);
    const int32_t xa = (int32_t)ceil(win->cx - ex - win->w), xb = (int32_t)floor(win->cx + ex + win->w);
    const int32_t ya = (int32_t)ceil(win->cy - ey - win->w), yb = (int32_t)floor(win->cy + ey + win->w);
    if (xa < 0 || ya < 0 || xb > im->width - 1 || yb > im->height - 1)
        return RIGCAL_STATUS_RANGE;
    /* Pixels plainly inside the outline (normalised radius squared under 1 - 1e-9, by
     * reciprocals) are in, as ellipse_distance_only has them below 0; those plainly beyond
     * 1 + w / min(a, b) are out, as d >= (rho - 1) min(a, b) (g <= rho / min(a, b)). The
     * divisions of ellipse_distance_only decide the rest, so the pixels are those it picks. */
    const double ia = 1 / win->a, ib = 1 / win->b, m = fmin(win->a, win->b);
    const double far2 = (1 + win->w / m) * (1 + win->w / m) * (1 + 1e-9);
    win->n_px = 0;
    for (int32_t y = ya; y <= yb; y++) {
        for (int32_t x = xa; x <= xb; x++) {
            const double dx = x - win->cx, dy = y - win->cy;
            const double qx = win->cs * dx + win->sn * dy, qy = -win->sn * dx + win->cs * dy;
            const double r2 = qx * ia * (qx * ia) + qy * ib * (qy * ib);
            if (!(r2 < 1 - 1e-9) &&
                (r2 > far2 || !(ellipse_distance_only(qx, qy, win->a, win->b) <= win->w)))
                continue; /* the whole inside: no edge to alias at the centre */
            /* Excluded with its mirror image through the centre: the window stays
             * point-symmetric, so symmetric model errors cannot move the centre. */
            if (masked(win, x, y) || (win->any_masked && masked(win, 2 * win->cx - x, 2 * win->cy - y)))
                continue;
            /* Unmasked: inside the mask, so the offsets fit and there is room. */
            win->px[win->n_px][0] = (int16_t)(x - win->mx0);
            win->px[win->n_px][1] = (int16_t)(y - win->my0);
            win->n_px++;
        }
    }
    return RIGCAL_STATUS_OK;
}

/* One pass over the window's pixels: the normal equations of the model `p` (x0, y0, sc: the
 * illumination slope's origin and scale). The sums are locals, which no other pointer aliases
 * (summed through `ne`, each update was reloaded and stored back). */
static void accumulate(normal_t *ne, const double p[NP], const window_t *win,
                       const rigcal_image_t *im, double x0, double y0, double sc)
{
    const double cs = cos(p[P_PHI]), sn = sin(p[P_PHI]);
    const double ia = 1 / p[P_A], ib = 1 / p[P_B], s = p[P_S];
    double jtj[NP * NP] = {0}, jtr[NP] = {0}, ssr = 0;
    for (size_t i = 0; i < win->n_px; i++) {
        const int32_t x = win->mx0 + win->px[i][0], y = win->my0 + win->px[i][1];
        double dd[4];
        const double dx = x - p[P_CX], dy = y - p[P_CY];
        const double qx = cs * dx + sn * dy, qy = -sn * dx + cs * dy;
        const double d = ellipse_distance(dd, qx, qy, ia, ib);
        double psi, ph;
        phi_pair(d / s, &psi, &ph);
        const double lx = (x - x0) * sc, ly = (y - y0) * sc;
        const double L = 1 + p[P_GX] * lx + p[P_GY] * ly;
        const double base = p[P_PAPER] - p[P_CON] * psi;
        const double r = grey(im, x, y) - L * base;
        /* dI/dd = L C phi(d/s) / s */
        const double gd = L * p[P_CON] * ph / s;
        double j[NP];
        j[P_CX] = gd * (-cs * dd[0] + sn * dd[1]);
        j[P_CY] = gd * (-sn * dd[0] - cs * dd[1]);
        j[P_A] = gd * dd[2];
        j[P_B] = gd * dd[3];
        j[P_PHI] = gd * (qy * dd[0] - qx * dd[1]);
        j[P_PAPER] = L;
        j[P_CON] = -L * psi;
        j[P_S] = -gd * d / s;
        j[P_GX] = lx * base;
        j[P_GY] = ly * base;
        /* The lower triangle in pairs of columns (row q up to column q | 1, one past the
         * diagonal on even rows), which the compiler can pair into vector operations. */
        for (int q = 0; q < NP; q++) {
            jtr[q] += j[q] * r;
            for (int k = 0; k <= (q | 1); k += 2) {
                jtj[q * NP + k] += j[q] * j[k];
                jtj[q * NP + k + 1] += j[q] * j[k + 1];
            }
        }
        ssr += r * r;
    }
    for (int q = 0; q < NP; q++)
        for (int k = q + 1; k < NP; k++)
            jtj[q * NP + k] = jtj[k * NP + q];
    memcpy(ne->jtj, jtj, sizeof jtj);
    memcpy(ne->jtr, jtr, sizeof jtr);
    ne->ssr = ssr;
    ne->n = win->n_px;
}

/* The window reaches this many mean radii of paper beyond the edge's 3 blur sigmas: the
 * illumination slope, odd like the centre, is then fixed by the paper rather than by the edge
 * (bench_detect --no-timing, r 0-10 px bin RMS: agrid 11x4 0.0101 -> 0.0098, cumcm2008 distorted
 * 0.0100 -> 0.0097). */
#define PAPER_RADII 0.5

static void window_at(window_t *win, const double p[NP]) /* keeps the mask */
{
    win->cx = p[P_CX];
    win->cy = p[P_CY];
    win->a = p[P_A];
    win->b = p[P_B];
    win->cs = cos(p[P_PHI]);
    win->sn = sin(p[P_PHI]);
    win->w = 3 * p[P_S] + 0.5 + PAPER_RADII * sqrt(p[P_A] * p[P_B]);
}

/* Marks the mask's pixels within 3 blur + 1 px of anything foreign: a pixel more than 1 px
 * outside the seed's outline on the blob's side of the mid level (a neighbouring circle, the
 * plate's edge, a mark), whose blurred edge would otherwise pull the fit. Returns whether any. */
static int build_mask(uint8_t *mask, const window_t *win, const rigcal_image_t *im,
                      const double p[NP])
{
    const double mid = p[P_PAPER] - 0.5 * p[P_CON];
    const int dark = p[P_CON] > 0;
    const int32_t rad = (int32_t)ceil(3 * p[P_S] + 1);
    const double rad2 = (3 * p[P_S] + 1) * (3 * p[P_S] + 1);
    memset(mask, 0, (size_t)win->mw * (size_t)win->mh);
    int any = 0;
    for (int32_t j = 0; j < win->mh; j++) {
        const int32_t y = win->my0 + j;
        for (int32_t i = 0; i < win->mw; i++) {
            const int32_t x = win->mx0 + i;
            const double g = grey(im, x, y);
            if (dark ? !(g < mid) : !(g > mid))
                continue;
            const double dx = x - win->cx, dy = y - win->cy;
            const double qx = win->cs * dx + win->sn * dy, qy = -win->sn * dx + win->cs * dy;
            if (!(ellipse_distance_only(qx, qy, win->a, win->b) > 1))
                continue;
            any = 1;
            for (int32_t v = j - rad; v <= j + rad; v++)
                for (int32_t u = i - rad; u <= i + rad; u++)
                    if (u >= 0 && v >= 0 && u < win->mw && v < win->mh &&
                        (double)((u - i) * (u - i) + (v - j) * (v - j)) <= rad2)
                        mask[v * win->mw + u] |= 1;
        }
    }
    return any;
}

rigcal_status_t detect_fit_area(area_fit_t *out, area_ws_t *ws, const rigcal_image_t *im,
                                const double centre[2], const double axes[2], double angle,
                                double paper, double contrast, double blur)
{
    double p[NP] = {centre[0], centre[1], axes[0], axes[1], angle, paper, contrast, blur, 0, 0};
    const double x0 = centre[0], y0 = centre[1], sc = 1 / axes[0];
    window_t win = {0};
    window_at(&win, p);
    /* The mask spans the seed's window with room for the fit to move by a pixel. */
    {
        const double ex = sqrt(win.a * win.a * win.cs * win.cs + win.b * win.b * win.sn * win.sn);
        const double ey = sqrt(win.a * win.a * win.sn * win.sn + win.b * win.b * win.cs * win.cs);
        win.mx0 = (int32_t)floor(win.cx - ex - win.w - 2);
        win.my0 = (int32_t)floor(win.cy - ey - win.w - 2);
        win.mw = (int32_t)ceil(win.cx + ex + win.w + 2) - win.mx0 + 1;
        win.mh = (int32_t)ceil(win.cy + ey + win.w + 2) - win.my0 + 1;
        if (win.mx0 < 0 || win.my0 < 0 || win.mx0 + win.mw > im->width ||
            win.my0 + win.mh > im->height)
            return RIGCAL_STATUS_RANGE;
        if ((size_t)win.mw * (size_t)win.mh > sizeof ws->mask)
            return RIGCAL_STATUS_RANGE;
        win.mask = ws->mask;
        win.px = ws->pixels;
        win.any_masked = build_mask(ws->mask, &win, im, p);
    }
    normal_t ne, ne2;
    double m[NP * NP], step[NP], p2[NP];
    rigcal_status_t st = window_pixels(&win, im);
    if (st != RIGCAL_STATUS_OK)
        return st;
    accumulate(&ne, p, &win, im, x0, y0, sc);
    double lambda = 1e-3;
    int converged = 0, rewindowed = 0;
    for (int it = 0; it < 30 && !converged; it++) {
        if (ne.n < 4 * NP)
            return RIGCAL_STATUS_NOTFOUND;
        memcpy(m, ne.jtj, sizeof m);
        for (int q = 0; q < NP; q++)
            m[q * NP + q] *= 1 + lambda;
        if (!chol_solve(step, m, ne.jtr, NP))
            return RIGCAL_STATUS_DEGENERATE;
        const double move = fmax(fmax(fabs(step[P_CX]), fabs(step[P_CY])),
                                 fmax(fabs(step[P_A]), fabs(step[P_B])));
        if (move < 1e-4) {
            /* Converged in this window: once more in the window of the estimate itself, whose
             * centre the window's symmetry must be about. */
            if (rewindowed)
                converged = 1;
            else {
                rewindowed = 1;
                window_at(&win, p);
                if ((st = window_pixels(&win, im)) != RIGCAL_STATUS_OK)
                    return st;
                accumulate(&ne, p, &win, im, x0, y0, sc);
            }
            continue;
        }
        for (int q = 0; q < NP; q++)
            p2[q] = p[q] + step[q];
        if (!(p2[P_A] > 0.5 && p2[P_B] > 0.5 && p2[P_S] > 0.2 && p2[P_S] < 4) ||
            (accumulate(&ne2, p2, &win, im, x0, y0, sc), !(ne2.ssr <= ne.ssr))) {
            lambda *= 10;
            if (lambda > 1e6)
                return RIGCAL_STATUS_NOCONVERGE;
            continue;
        }
        memcpy(p, p2, sizeof p);
        ne = ne2;
        lambda = fmax(lambda / 10, 1e-7);
    }
    if (!converged)
        return RIGCAL_STATUS_NOCONVERGE;
    /* Covariance of the centre: the 2x2 block of (J^T J)^-1 s^2, by solving for its columns. */
    const double s2 = ne.ssr / (double)(ne.n - NP);
    double e[NP], col[NP];
    for (int c = 0; c < 2; c++) {
        memset(e, 0, sizeof e);
        e[c] = 1;
        memcpy(m, ne.jtj, sizeof m);
        if (!chol_solve(col, m, e, NP))
            return RIGCAL_STATUS_DEGENERATE;
        out->cov[c] = col[0] * s2;
        out->cov[2 + c] = col[1] * s2;
    }
    double a = p[P_A], b = p[P_B], phi = p[P_PHI];
    if (b > a) {
        const double t = a;
        a = b;
        b = t;
        phi += M_PI / 2;
    }
    out->centre[0] = p[P_CX];
    out->centre[1] = p[P_CY];
    out->axes[0] = a;
    out->axes[1] = b;
    out->angle = remainder(phi, M_PI);
    out->blur = p[P_S];
    out->paper = p[P_PAPER];
    out->contrast = p[P_CON];
    out->noise = sqrt(s2);
    out->n_pixels = ne.n;
    return RIGCAL_STATUS_OK;
}
