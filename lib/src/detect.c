/* SPDX-License-Identifier: MIT */
/* Detection pipeline: local threshold, run-length components, blob filters, orchestration. */
#include "rigcal/detect.h"

#include <float.h>
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "detect_internal.h"

#if defined(__SSE2__)
#include <emmintrin.h>
#elif defined(__ARM_NEON)
#include <arm_neon.h>
#endif

/* Threshold tiles are 8x8 so one tile row is one byte of the row bit mask. */
#define TILE 8
#define MAX_EDGE_POINTS 4096

typedef struct {
    int32_t x0, x1, y; /* pixels x0 .. x1-1 of row y */
    int32_t parent;
} fg_run_t;

typedef struct {
    int32_t x0, x1, y;
    int32_t parent;
    int32_t left, right; /* fg runs beside it in its row, -1 at the image border */
} bg_run_t;

/* Sums over a component's pixels. */
typedef struct {
    double n, sx, sy, sxx, sxy, syy;
    int32_t bbox[4];
    int32_t owner; /* bg: the one fg component around it, -1 none yet, -2 several/border */
    int32_t n_holes;
    int32_t best_hole; /* bg component index of the largest hole, -1 */
} sums_t;

struct rigcal_detector {
    rigcal_detect_params_t params;
    const rigcal_target_t *target;
    int32_t light; /* polarity from params or target */
    int32_t crowded; /* crowded edge rays as a fallback (params' crowded_edges or target) */
    /* Threshold workspace: per tile. */
    int32_t *tmin, *tmax, *thr, *tdist;
    size_t tmin_cap, tmax_cap, thr_cap, tdist_cap;
    int32_t *hmin, *hmax; /* tile min/max over each tile's row neighbours (3 x 1) */
    size_t hmin_cap, hmax_cap;
    uint8_t *colbuf; /* column min/max of one tile row */
    size_t colbuf_cap;
    uint8_t *bits; /* one row's foreground bits, one byte per tile column */
    size_t bits_cap;
    fg_run_t *fg;
    size_t fg_cap;
    bg_run_t *bg;
    size_t bg_cap;
    size_t n_fg; /* fg runs of the last components_run */
    int32_t *fg_label, *bg_label;
    size_t fg_label_cap, bg_label_cap;
    int32_t *hull_rows; /* component_hull's workspace: per row leftmost, rightmost pixel */
    size_t hull_rows_cap;
    double *hull_xy; /* and its corners and hull */
    size_t hull_xy_cap;
    sums_t *fg_sums, *bg_sums;
    size_t fg_sums_cap, bg_sums_cap;
    rigcal_component_t *comps;
    size_t comps_cap;
    size_t n_comps;
    rigcal_blob_t *blobs;
    size_t blobs_cap;
    size_t n_blobs;
    rigcal_blob_t *ublobs; /* the blobs in the camera's undistorted pinhole image */
    size_t ublobs_cap;
    double *lens_scratch; /* 10 per circle: detect_lens_labels_ok */
    int32_t *blob_comp;   /* component of each blob */
    size_t blob_comp_cap;
    double *blob_levels; /* per blob: plate grey level at its centre, edge blur sigma */
    size_t blob_levels_cap;
    uint8_t *blob_fit; /* per blob: how its ellipse was fitted, BLOB_FIT_* bits */
    size_t blob_fit_cap;
    area_ws_t area_ws; /* detect_fit_area's workspace */
    double edges[2 * MAX_EDGE_POINTS];
    double edge_w[MAX_EDGE_POINTS]; /* each edge point's relative precision */
    /* Grey levels along the rays in single precision (half the workspace): positions stay double,
     * and with double profiles bench_detect prints the same figures to 1e-4 px (agrid 11x4 sets,
     * 30 frames, BENCH_FRAMES=30 bench_detect --no-timing --set "agrid 11x4"). */
    float profiles[MAX_EDGE_POINTS * EDGE_MAX_SAMPLES];
    int32_t *blob_of_circle;
    double *centres, *targets, *conics, *ncentres;
    double *ecentres; /* the ellipse centres in the conics' coordinates (true-centre start) */
    int32_t *which;
    size_t circles_cap;
    int32_t gw, gh; /* tile grid of the last threshold */
    rigcal_identify_workspace_t *identify_ws;
};

static double now_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

/* Grows `*p` to hold `need` elements of `size` bytes (doubling), keeping its contents. */
static int reserve(void **p, size_t *cap, size_t need, size_t size)
{
    if (need <= *cap)
        return 1;
    size_t n = *cap ? *cap : 64;
    while (n < need) {
        if (n > SIZE_MAX / 2 / size)
            return 0;
        n *= 2;
    }
    void *q = realloc(*p, n * size);
    if (!q)
        return 0;
    *p = q;
    *cap = n;
    return 1;
}
#define RESERVE(d, field, capfield, need)                                                          \
    reserve((void **)&(d)->field, &(d)->capfield, (need), sizeof *(d)->field)

void rigcal_detect_params_init(rigcal_detect_params_t *p)
{
    if (!p)
        return;
    memset(p, 0, sizeof *p);
    p->light_blobs = -1;
    p->min_contrast = 30;
    p->min_radius_px = 2;
    p->max_radius_px = 0;
    p->min_axis_ratio = 0.2;
    p->min_fill = 0.85;
    p->max_residual_px = 0.3;
    p->max_residual_rel = 0.015;
    p->border_margin_px = 2;
    p->max_blobs = 4096;
    p->crowded_edges = -1;
    p->centre_tolerance_px = 1e-6;
    p->centre_max_iterations = 10;
    p->true_centre = 1;
    rigcal_identify_params_init(&p->identify);
}

static int params_ok(const rigcal_detect_params_t *p)
{
    return p->light_blobs >= -1 && p->light_blobs <= 1 && isfinite(p->min_contrast) &&
           p->min_contrast >= 0 && p->min_radius_px > 0 && p->max_radius_px >= 0 &&
           (p->max_radius_px == 0 || p->max_radius_px >= p->min_radius_px) &&
           isfinite(p->max_radius_px) && p->min_axis_ratio > 0 && p->min_axis_ratio <= 1 &&
           p->min_fill > 0 && p->min_fill <= 1 && p->max_residual_px > 0 &&
           isfinite(p->max_residual_px) && p->max_residual_rel >= 0 &&
           isfinite(p->max_residual_rel) && p->border_margin_px >= 0 &&
           isfinite(p->border_margin_px) && p->max_blobs > 0 && p->crowded_edges >= -1 &&
           p->crowded_edges <= 1 && p->centre_tolerance_px >= 0 &&
           isfinite(p->centre_tolerance_px) && p->centre_max_iterations >= 0;
}

/* Whether most of the target's circles have a neighbour closer than one radius of the smaller
 * (edge to edge): a lattice packed so tightly that most edge rays of a circle reach a
 * neighbour's ink (a hexagonal lattice's gap is 0.4 of the radius; cumcm2008's A and B, 0.5, are
 * two of five). */
static int32_t target_is_crowded(const rigcal_target_t *target)
{
    size_t n = 0, n_close = 0;
    const rigcal_circle_t *c = rigcal_target_circles(target, &n);
    for (size_t i = 0; i < n; i++)
        for (size_t j = 0; j < n; j++) {
            const double gap = hypot(c[i].x - c[j].x, c[i].y - c[j].y) - c[i].radius - c[j].radius;
            if (j != i && gap < fmin(c[i].radius, c[j].radius)) {
                n_close++;
                break;
            }
        }
    return 2 * n_close > n;
}

rigcal_status_t rigcal_detector_create(rigcal_detector_t **out, const rigcal_target_t *target,
                                       const rigcal_detect_params_t *params)
{
    if (!out)
        return RIGCAL_STATUS_INVAL;
    *out = NULL;
    if (!target)
        return RIGCAL_STATUS_INVAL;
    rigcal_detect_params_t p;
    if (params)
        p = *params;
    else
        rigcal_detect_params_init(&p);
    if (!params_ok(&p))
        return RIGCAL_STATUS_INVAL;
    rigcal_target_info_t info;
    rigcal_status_t st = rigcal_target_get_info(&info, target);
    if (st != RIGCAL_STATUS_OK)
        return st;
    size_t n_circles = 0;
    rigcal_target_circles(target, &n_circles);
    if (n_circles == 0)
        return RIGCAL_STATUS_INVAL;
    rigcal_detector_t *d = calloc(1, sizeof *d);
    if (!d)
        return RIGCAL_STATUS_NOMEM;
    d->params = p;
    d->target = target;
    d->light = p.light_blobs >= 0 ? p.light_blobs : (info.light_on_dark != 0);
    d->crowded = p.crowded_edges >= 0 ? p.crowded_edges : target_is_crowded(target);
    d->circles_cap = n_circles;
    d->blob_of_circle = malloc(n_circles * sizeof *d->blob_of_circle);
    d->which = malloc(n_circles * sizeof *d->which);
    d->centres = malloc(2 * n_circles * sizeof *d->centres);
    d->ncentres = malloc(2 * n_circles * sizeof *d->ncentres);
    d->ecentres = malloc(2 * n_circles * sizeof *d->ecentres);
    d->targets = malloc(2 * n_circles * sizeof *d->targets);
    d->conics = malloc(6 * n_circles * sizeof *d->conics);
    d->lens_scratch = malloc(10 * n_circles * sizeof *d->lens_scratch);
    if (!d->blob_of_circle || !d->which || !d->centres || !d->ncentres || !d->ecentres ||
        !d->targets || !d->conics || !d->lens_scratch ||
        rigcal_identify_workspace_create(&d->identify_ws) != RIGCAL_STATUS_OK) {
        rigcal_detector_destroy(d);
        return RIGCAL_STATUS_NOMEM;
    }
    *out = d;
    return RIGCAL_STATUS_OK;
}

void rigcal_detector_destroy(rigcal_detector_t *d)
{
    if (!d)
        return;
    rigcal_identify_workspace_destroy(d->identify_ws);
    free(d->tmin);
    free(d->tmax);
    free(d->thr);
    free(d->tdist);
    free(d->hmin);
    free(d->hmax);
    free(d->bits);
    free(d->colbuf);
    free(d->fg);
    free(d->bg);
    free(d->fg_label);
    free(d->hull_rows);
    free(d->hull_xy);
    free(d->bg_label);
    free(d->fg_sums);
    free(d->bg_sums);
    free(d->comps);
    free(d->blobs);
    free(d->ublobs);
    free(d->lens_scratch);
    free(d->blob_comp);
    free(d->blob_levels);
    free(d->blob_fit);
    free(d->blob_of_circle);
    free(d->which);
    free(d->centres);
    free(d->ncentres);
    free(d->ecentres);
    free(d->targets);
    free(d->conics);
    free(d);
}

const rigcal_blob_t *rigcal_detector_blobs(const rigcal_detector_t *d, size_t *count)
{
    if (count)
        *count = d ? d->n_blobs : 0;
    return d ? d->blobs : NULL;
}

/* ---- Stage 1: threshold -------------------------------------------------------------------- */

static inline uint32_t pix(const rigcal_image_t *im, const void *row, int32_t x)
{
    return im->format == RIGCAL_IMAGE_GREY8 ? ((const uint8_t *)row)[x]
                                            : ((const uint16_t *)row)[x];
}

/* cmin = min(cmin, r), cmax = max(cmax, r) element-wise over w bytes. */
static void colminmax_u8(uint8_t *restrict cmin, uint8_t *restrict cmax, const uint8_t *restrict r,
                         int32_t w)
{
    int32_t x = 0;
#if defined(__SSE2__)
    for (; x + 16 <= w; x += 16) {
        const __m128i v = _mm_loadu_si128((const __m128i *)(const void *)(r + x));
        __m128i *pmin = (__m128i *)(void *)(cmin + x), *pmax = (__m128i *)(void *)(cmax + x);
        _mm_storeu_si128(pmin, _mm_min_epu8(_mm_loadu_si128(pmin), v));
        _mm_storeu_si128(pmax, _mm_max_epu8(_mm_loadu_si128(pmax), v));
    }
#elif defined(__ARM_NEON)
    for (; x + 16 <= w; x += 16) {
        const uint8x16_t v = vld1q_u8(r + x);
        vst1q_u8(cmin + x, vminq_u8(vld1q_u8(cmin + x), v));
        vst1q_u8(cmax + x, vmaxq_u8(vld1q_u8(cmax + x), v));
    }
#endif
    for (; x < w; x++) {
        cmin[x] = r[x] < cmin[x] ? r[x] : cmin[x];
        cmax[x] = r[x] > cmax[x] ? r[x] : cmax[x];
    }
}

/* The largest circle radius for `im`: max_radius_px, or when that is 0 (automatic) the larger of
 * 320 px and an eighth of the image's shorter side (a 4 x 3 grid of pitch three radii spans 8
 * radii across its 3 columns: a phone close-up that fills a 3024 px wide view with it images
 * circles of r = 378 px). */
static double max_radius(const rigcal_detect_params_t *p, const rigcal_image_t *im)
{
    const int32_t side = im->width < im->height ? im->width : im->height;
    return p->max_radius_px > 0 ? p->max_radius_px : fmax(320.0, side / 8.0);
}

/* Per-tile min/max, then (min + max) / 2 over each 3x3 tile neighbourhood where the range
 * reaches the contrast floor (the tile min/max scheme of AprilTag 2: Wang & Olson, IROS 2016,
 * sec. III-B); low-contrast tiles take the nearest contrasted tile's threshold by a two-pass
 * chamfer propagation (Borgefors 1986), so the inside of a circle of any size follows the
 * threshold of its own edge. */
static rigcal_status_t threshold_tiles(rigcal_detector_t *d, const rigcal_image_t *im)
{
    const int32_t w = im->width, h = im->height;
    const int32_t gw = (w + TILE - 1) / TILE, gh = (h + TILE - 1) / TILE;
    const size_t nt = (size_t)gw * (size_t)gh;
    if (!RESERVE(d, tmin, tmin_cap, nt) || !RESERVE(d, tmax, tmax_cap, nt) ||
        !RESERVE(d, thr, thr_cap, nt) || !RESERVE(d, tdist, tdist_cap, nt))
        return RIGCAL_STATUS_NOMEM;
    if (!RESERVE(d, bits, bits_cap, (size_t)gw + 1))
        return RIGCAL_STATUS_NOMEM;
    d->gw = gw;
    d->gh = gh;
    int32_t *tmin = d->tmin, *tmax = d->tmax, *thr = d->thr, *dist = d->tdist;
    /* Column-wise min/max over the tile's rows first (element-wise over whole rows, which the
     * compiler vectorises), then over each tile's 8 columns. */
    if (!RESERVE(d, colbuf, colbuf_cap, 4 * (size_t)gw * TILE))
        return RIGCAL_STATUS_NOMEM;
    for (int32_t ty = 0; ty < gh; ty++) {
        int32_t *mn = tmin + (size_t)ty * gw, *mx = tmax + (size_t)ty * gw;
        const int32_t y0 = ty * TILE, y1 = y0 + TILE < h ? y0 + TILE : h;
        if (im->format == RIGCAL_IMAGE_GREY8) {
            uint8_t *restrict cmin = d->colbuf, *restrict cmax = d->colbuf + (size_t)gw * TILE;
            memcpy(cmin, rigcal_image_row(im, y0), (size_t)w);
            memcpy(cmax, rigcal_image_row(im, y0), (size_t)w);
            for (int32_t y = y0 + 1; y < y1; y++)
                colminmax_u8(cmin, cmax, rigcal_image_row(im, y), w);
            int32_t tx = 0;
#if defined(__SSE2__)
            /* Two tiles per 16 bytes: fold each 8-byte lane onto its first byte. */
            for (; (tx + 2) * TILE <= w; tx += 2) {
                __m128i lo = _mm_loadu_si128((const __m128i *)(const void *)(cmin + tx * TILE));
                __m128i hi = _mm_loadu_si128((const __m128i *)(const void *)(cmax + tx * TILE));
                lo = _mm_min_epu8(lo, _mm_srli_epi64(lo, 32));
                hi = _mm_max_epu8(hi, _mm_srli_epi64(hi, 32));
                lo = _mm_min_epu8(lo, _mm_srli_epi64(lo, 16));
                hi = _mm_max_epu8(hi, _mm_srli_epi64(hi, 16));
                lo = _mm_min_epu8(lo, _mm_srli_epi64(lo, 8));
                hi = _mm_max_epu8(hi, _mm_srli_epi64(hi, 8));
                mn[tx] = _mm_extract_epi16(lo, 0) & 0xFF;
                mn[tx + 1] = _mm_extract_epi16(lo, 4) & 0xFF;
                mx[tx] = _mm_extract_epi16(hi, 0) & 0xFF;
                mx[tx + 1] = _mm_extract_epi16(hi, 4) & 0xFF;
            }
#endif
            for (; tx < gw; tx++) {
                const int32_t x0 = tx * TILE, x1 = x0 + TILE < w ? x0 + TILE : w;
                uint8_t lo = cmin[x0], hi = cmax[x0];
                for (int32_t x = x0 + 1; x < x1; x++) {
                    lo = cmin[x] < lo ? cmin[x] : lo;
                    hi = cmax[x] > hi ? cmax[x] : hi;
                }
                mn[tx] = lo;
                mx[tx] = hi;
            }
        } else {
            uint16_t *restrict cmin = (uint16_t *)(void *)d->colbuf;
            uint16_t *restrict cmax = cmin + (size_t)gw * TILE;
            memcpy(cmin, rigcal_image_row(im, y0), 2 * (size_t)w);
            memcpy(cmax, rigcal_image_row(im, y0), 2 * (size_t)w);
            for (int32_t y = y0 + 1; y < y1; y++) {
                const uint16_t *restrict r = rigcal_image_row(im, y);
                for (int32_t x = 0; x < w; x++) {
                    cmin[x] = r[x] < cmin[x] ? r[x] : cmin[x];
                    cmax[x] = r[x] > cmax[x] ? r[x] : cmax[x];
                }
            }
            for (int32_t tx = 0; tx < gw; tx++) {
                const int32_t x0 = tx * TILE, x1 = x0 + TILE < w ? x0 + TILE : w;
                uint16_t lo = cmin[x0], hi = cmax[x0];
                for (int32_t x = x0 + 1; x < x1; x++) {
                    lo = cmin[x] < lo ? cmin[x] : lo;
                    hi = cmax[x] > hi ? cmax[x] : hi;
                }
                mn[tx] = lo;
                mx[tx] = hi;
            }
        }
    }
    const double scale = im->format == RIGCAL_IMAGE_GREY16 ? ldexp(1.0, im->bits - 8) : 1.0;
    const int32_t floor_c = (int32_t)ceil(d->params.min_contrast * scale);
    /* The 3x3 tile neighbourhood's min/max, separably: along rows, then down columns. */
    if (!RESERVE(d, hmin, hmin_cap, nt) || !RESERVE(d, hmax, hmax_cap, nt))
        return RIGCAL_STATUS_NOMEM;
    int32_t *hmin = d->hmin, *hmax = d->hmax;
    for (int32_t ty = 0; ty < gh; ty++) {
        const size_t r0 = (size_t)ty * gw;
        for (int32_t tx = 0; tx < gw; tx++) {
            const size_t k = r0 + tx;
            int32_t lo = tmin[k], hi = tmax[k];
            if (tx > 0) {
                lo = tmin[k - 1] < lo ? tmin[k - 1] : lo;
                hi = tmax[k - 1] > hi ? tmax[k - 1] : hi;
            }
            if (tx + 1 < gw) {
                lo = tmin[k + 1] < lo ? tmin[k + 1] : lo;
                hi = tmax[k + 1] > hi ? tmax[k + 1] : hi;
            }
            hmin[k] = lo;
            hmax[k] = hi;
        }
    }
    /* Unreached tiles' distance: large, yet far from overflowing when a step is added. */
    const int32_t far = INT32_MAX / 2;
    int any = 0;
    for (int32_t ty = 0; ty < gh; ty++) {
        const int32_t *lo_up = hmin + (size_t)(ty > 0 ? ty - 1 : ty) * gw;
        const int32_t *hi_up = hmax + (size_t)(ty > 0 ? ty - 1 : ty) * gw;
        const int32_t *lo_dn = hmin + (size_t)(ty + 1 < gh ? ty + 1 : ty) * gw;
        const int32_t *hi_dn = hmax + (size_t)(ty + 1 < gh ? ty + 1 : ty) * gw;
        const int32_t *lo_c = hmin + (size_t)ty * gw, *hi_c = hmax + (size_t)ty * gw;
        for (int32_t tx = 0; tx < gw; tx++) {
            int32_t lo = lo_c[tx], hi = hi_c[tx];
            lo = lo_up[tx] < lo ? lo_up[tx] : lo;
            lo = lo_dn[tx] < lo ? lo_dn[tx] : lo;
            hi = hi_up[tx] > hi ? hi_up[tx] : hi;
            hi = hi_dn[tx] > hi ? hi_dn[tx] : hi;
            const size_t k = (size_t)ty * gw + tx;
            if (hi - lo >= floor_c && hi - lo > 0) {
                /* The pixel is foreground below thr (dark) or above it (light): round so that a
                 * two-level image splits its levels. A candidate until compared with the
                 * contrast around it (below): its contrast, negated. */
                thr[k] = (lo + hi + 1) / 2;
                dist[k] = lo - hi;
            } else {
                dist[k] = far;
            }
        }
    }
    /* A tile's own threshold needs a quarter of the strongest contrast within the largest circle
     * radius (blocks of 8 x 8 tiles, enough blocks either side to reach at least max_radius px),
     * else it takes the nearest contrasted tile's: the ink of a large circle (a 12 Mpx phone
     * photo's r = 150-330 px) has JPEG texture of over 30 grey levels, whose own thresholds split
     * the circle into pieces where its outline is out of reach (ValidationBoof's regular_large
     * image03: semi-axes 364 x 293 px, split at a reach of 256 px). hmin and hmax are
     * free again: block maxima, then their neighbourhood's, separably (along block rows into
     * hmax, then down its columns back into hmin). */
    const int32_t reach = (int32_t)ceil(max_radius(&d->params, im) / (8 * TILE));
    const int32_t bw = (gw + 7) / 8, bh = (gh + 7) / 8;
    int32_t *bmax = hmin, *brow = hmax;
    for (int32_t b = 0; b < bw * bh; b++)
        bmax[b] = 0;
    for (int32_t ty = 0; ty < gh; ty++) {
        const int32_t *dr = dist + (size_t)ty * gw;
        int32_t *br = bmax + (size_t)(ty / 8) * bw;
        for (int32_t tx = 0; tx < gw; tx++)
            br[tx / 8] = -dr[tx] > br[tx / 8] ? -dr[tx] : br[tx / 8];
    }
    for (int32_t by = 0; by < bh; by++) {
        const int32_t *row = bmax + (size_t)by * bw;
        for (int32_t bx = 0; bx < bw; bx++) {
            int32_t m = 0;
            for (int32_t xx = bx > reach ? bx - reach : 0; xx <= bx + reach && xx < bw; xx++)
                m = row[xx] > m ? row[xx] : m;
            brow[(size_t)by * bw + bx] = m;
        }
    }
    for (int32_t by = 0; by < bh; by++)
        for (int32_t bx = 0; bx < bw; bx++) {
            int32_t m = 0;
            for (int32_t yy = by > reach ? by - reach : 0; yy <= by + reach && yy < bh; yy++)
                m = brow[(size_t)yy * bw + bx] > m ? brow[(size_t)yy * bw + bx] : m;
            bmax[(size_t)by * bw + bx] = m;
        }
    for (int32_t ty = 0; ty < gh; ty++) {
        int32_t *dr = dist + (size_t)ty * gw;
        const int32_t *br = bmax + (size_t)(ty / 8) * bw;
        for (int32_t tx = 0; tx < gw; tx++) {
            if (dr[tx] >= 0)
                continue;
            const int keep = -4 * dr[tx] >= br[tx / 8];
            dr[tx] = keep ? 0 : far;
            any |= keep;
        }
    }
    if (!any) {
        /* No contrast anywhere: nothing is foreground. */
        const int32_t none = d->light ? INT32_MAX : INT32_MIN;
        for (size_t k = 0; k < nt; k++)
            thr[k] = none;
        return RIGCAL_STATUS_OK;
    }
    /* Chamfer 3-4 propagation of the nearest threshold, forward then backward. */
#define CHAMFER_TRY(kk, step)                                                                      \
    do {                                                                                           \
        const int32_t dd_ = dist[kk] + (step);                                                     \
        val = dd_ < best ? thr[kk] : val;                                                          \
        best = dd_ < best ? dd_ : best;                                                            \
    } while (0)
    for (int32_t ty = 0; ty < gh; ty++) {
        for (int32_t tx = 0; tx < gw; tx++) {
            const size_t k = (size_t)ty * gw + tx;
            int32_t best = dist[k];
            if (best == 0)
                continue; /* a contrasted tile keeps its own threshold */
            int32_t val = thr[k];
            if (tx > 0)
                CHAMFER_TRY(k - 1, 3);
            if (ty > 0) {
                if (tx > 0)
                    CHAMFER_TRY(k - gw - 1, 4);
                CHAMFER_TRY(k - gw, 3);
                if (tx + 1 < gw)
                    CHAMFER_TRY(k - gw + 1, 4);
            }
            dist[k] = best;
            thr[k] = val;
        }
    }
    for (int32_t ty = gh - 1; ty >= 0; ty--) {
        for (int32_t tx = gw - 1; tx >= 0; tx--) {
            const size_t k = (size_t)ty * gw + tx;
            int32_t best = dist[k];
            if (best == 0)
                continue;
            int32_t val = thr[k];
            if (tx + 1 < gw)
                CHAMFER_TRY(k + 1, 3);
            if (ty + 1 < gh) {
                if (tx + 1 < gw)
                    CHAMFER_TRY(k + gw + 1, 4);
                CHAMFER_TRY(k + gw, 3);
                if (tx > 0)
                    CHAMFER_TRY(k + gw - 1, 4);
            }
            dist[k] = best;
            thr[k] = val;
        }
    }
#undef CHAMFER_TRY
    return RIGCAL_STATUS_OK;
}

/* Foreground bits of row y: bit i of bits[tx] is pixel tx * 8 + i. Bits past the width are 0. */
static void threshold_row(rigcal_detector_t *d, const rigcal_image_t *im, int32_t y)
{
    const int32_t w = im->width, gw = d->gw;
    const size_t trow = (size_t)(y / TILE) * gw;
    const int32_t *thr = d->thr + trow;
    const int32_t *tmin = d->tmin + trow, *tmax = d->tmax + trow;
    uint8_t *bits = d->bits;
    const void *row = rigcal_image_row(im, y);
    if (im->format == RIGCAL_IMAGE_GREY8) {
        const uint8_t *r = row;
        int32_t tx = 0;
        for (; (tx + 1) * TILE <= w; tx++) {
            const uint8_t *p = r + tx * TILE;
            const int32_t t = thr[tx];
            /* Most tiles lie wholly on one side of their threshold (plate, insides of circles):
             * their 8x8 min/max decide without reading the pixels again. */
            if (d->light ? tmin[tx] > t : tmax[tx] < t) {
                bits[tx] = 0xFF;
                continue;
            }
            if (d->light ? tmax[tx] <= t : tmin[tx] >= t) {
                bits[tx] = 0;
                continue;
            }
            /* dark: p < t  <=>  p <= t - 1;  light: p > t  <=>  p >= t + 1. */
            const int32_t edge = d->light ? t + 1 : t - 1;
            if (edge < 0 || edge > 255) {
                const int all = d->light ? edge < 0 : edge > 255;
                bits[tx] = all ? 0xFF : 0;
                continue;
            }
#if defined(__SSE2__)
            const __m128i v = _mm_loadl_epi64((const __m128i *)(const void *)p);
            const __m128i e = _mm_set1_epi8((char)(uint8_t)edge);
            const __m128i hit = d->light ? _mm_cmpeq_epi8(_mm_max_epu8(v, e), v)
                                         : _mm_cmpeq_epi8(_mm_min_epu8(v, e), v);
            bits[tx] = (uint8_t)(_mm_movemask_epi8(hit) & 0xFF);
#else
            unsigned b = 0;
            if (d->light) {
                for (int k = 0; k < TILE; k++)
                    b |= (unsigned)(p[k] >= edge) << k;
            } else {
                for (int k = 0; k < TILE; k++)
                    b |= (unsigned)(p[k] <= edge) << k;
            }
            bits[tx] = (uint8_t)b;
#endif
        }
        if (tx < gw) {
            unsigned b = 0;
            const int32_t t = thr[tx];
            for (int32_t x = tx * TILE; x < w; x++) {
                const int f = d->light ? r[x] > t : r[x] < t;
                b |= (unsigned)f << (x - tx * TILE);
            }
            bits[tx] = (uint8_t)b;
        }
    } else {
        for (int32_t tx = 0; tx < gw; tx++) {
            unsigned b = 0;
            const int64_t t = thr[tx];
            for (int32_t x = tx * TILE; x < w && x < (tx + 1) * TILE; x++) {
                const int64_t v = pix(im, row, x);
                const int f = d->light ? v > t : v < t;
                b |= (unsigned)f << (x - tx * TILE);
            }
            bits[tx] = (uint8_t)b;
        }
    }
}

rigcal_status_t rigcal_detect_threshold(uint8_t *mask, size_t mask_stride, rigcal_detector_t *d,
                                        const rigcal_image_t *image, int32_t light)
{
    if (!mask || !d || !image || rigcal_image_check(image) != RIGCAL_STATUS_OK ||
        mask_stride < (size_t)image->width)
        return RIGCAL_STATUS_INVAL;
    const int32_t saved = d->light;
    d->light = light != 0;
    rigcal_status_t st = threshold_tiles(d, image);
    if (st == RIGCAL_STATUS_OK) {
        for (int32_t y = 0; y < image->height; y++) {
            threshold_row(d, image, y);
            uint8_t *m = mask + (size_t)y * mask_stride;
            for (int32_t x = 0; x < image->width; x++)
                m[x] = (uint8_t)((d->bits[x / TILE] >> (x % TILE)) & 1);
        }
    }
    d->light = saved;
    return st;
}

/* ---- Stage 2: run-length connected components ----------------------------------------------- */

static inline int32_t find_root(int32_t *parent_of, size_t stride_ints, int32_t i)
{
    /* Path halving over the `parent` field of an array of run structs. */
    while (parent_of[(size_t)i * stride_ints] != i) {
        const int32_t p = parent_of[(size_t)i * stride_ints];
        const int32_t gp = parent_of[(size_t)p * stride_ints];
        parent_of[(size_t)i * stride_ints] = gp;
        i = gp;
    }
    return i;
}

#define FG_STRIDE (sizeof(fg_run_t) / sizeof(int32_t))
#define BG_STRIDE (sizeof(bg_run_t) / sizeof(int32_t))

static void unite(int32_t *parent_of, size_t stride, int32_t a, int32_t b)
{
    a = find_root(parent_of, stride, a);
    b = find_root(parent_of, stride, b);
    /* The smaller index is the root: a component's root is its first run in raster order. */
    if (a < b)
        parent_of[(size_t)b * stride] = a;
    else if (b < a)
        parent_of[(size_t)a * stride] = b;
}

typedef struct {
    size_t n_fg, n_bg;
    size_t fg_prev, fg_cur; /* first fg run of the previous / current row */
    size_t bg_prev, bg_cur;
} runs_state_t;

/* Appends the runs of the current bits row y and unites them with the previous row's. */
static rigcal_status_t runs_row(rigcal_detector_t *d, runs_state_t *s, int32_t y, int32_t w)
{
    const int32_t gw = d->gw;
    /* Worst case: alternating pixels. Reserve once per row for the row's maximum. */
    const size_t most = (size_t)w / 2 + 2;
    if (!RESERVE(d, fg, fg_cap, s->n_fg + most) || !RESERVE(d, bg, bg_cap, s->n_bg + most))
        return RIGCAL_STATUS_NOMEM;
    s->fg_prev = s->fg_cur;
    s->bg_prev = s->bg_cur;
    s->fg_cur = s->n_fg;
    s->bg_cur = s->n_bg;
    int in_fg = 0;
    int32_t start = 0;
    for (int32_t tx = 0; tx < gw; tx++) {
        const unsigned b = d->bits[tx];
        if (b == (in_fg ? 0xFFu : 0u))
            continue;
        for (int k = 0; k < TILE; k++) {
            const int f = (b >> k) & 1;
            if (f == in_fg)
                continue;
            const int32_t x = tx * TILE + k;
            if (x >= w)
                break;
            if (f) { /* background run [start, x) ends, fg starts */
                if (x > start) {
                    bg_run_t *r = &d->bg[s->n_bg];
                    r->x0 = start;
                    r->x1 = x;
                    r->y = y;
                    r->parent = (int32_t)s->n_bg;
                    r->left = s->n_fg > s->fg_cur ? (int32_t)(s->n_fg - 1) : -1;
                    r->right = (int32_t)s->n_fg;
                    s->n_bg++;
                }
            } else {
                fg_run_t *r = &d->fg[s->n_fg];
                r->x0 = start;
                r->x1 = x;
                r->y = y;
                r->parent = (int32_t)s->n_fg;
                s->n_fg++;
            }
            start = x;
            in_fg = f;
        }
    }
    if (in_fg) {
        fg_run_t *r = &d->fg[s->n_fg];
        r->x0 = start;
        r->x1 = w;
        r->y = y;
        r->parent = (int32_t)s->n_fg;
        s->n_fg++;
    } else if (w > start) {
        bg_run_t *r = &d->bg[s->n_bg];
        r->x0 = start;
        r->x1 = w;
        r->y = y;
        r->parent = (int32_t)s->n_bg;
        r->left = s->n_fg > s->fg_cur ? (int32_t)(s->n_fg - 1) : -1;
        r->right = -1;
        s->n_bg++;
    }
    if (y > 0) {
        /* 4-connectivity: runs of consecutive rows that share a column. */
        size_t i = s->fg_prev, j = s->fg_cur;
        while (i < s->fg_cur && j < s->n_fg) {
            const fg_run_t *a = &d->fg[i], *b = &d->fg[j];
            if (a->x0 < b->x1 && b->x0 < a->x1)
                unite(&d->fg[0].parent, FG_STRIDE, (int32_t)i, (int32_t)j);
            if (a->x1 < b->x1)
                i++;
            else
                j++;
        }
        i = s->bg_prev;
        j = s->bg_cur;
        while (i < s->bg_cur && j < s->n_bg) {
            const bg_run_t *a = &d->bg[i], *b = &d->bg[j];
            if (a->x0 < b->x1 && b->x0 < a->x1)
                unite(&d->bg[0].parent, BG_STRIDE, (int32_t)i, (int32_t)j);
            if (a->x1 < b->x1)
                i++;
            else
                j++;
        }
    }
    return RIGCAL_STATUS_OK;
}

static void sums_add(sums_t *s, int32_t x0, int32_t x1, int32_t y)
{
    const double n = x1 - x0, a = x0, b = x1 - 1;
    const double sx = n * (a + b) / 2;
    /* sum of x^2 for x = a..b */
    const double sxx = (b * (b + 1) * (2 * b + 1) - (a - 1) * a * (2 * a - 1)) / 6;
    s->n += n;
    s->sx += sx;
    s->sy += n * y;
    s->sxx += sxx;
    s->sxy += sx * y;
    s->syy += n * (double)y * y;
    if (x0 < s->bbox[0])
        s->bbox[0] = x0;
    if (x1 - 1 > s->bbox[2])
        s->bbox[2] = x1 - 1;
    if (y < s->bbox[1])
        s->bbox[1] = y;
    if (y > s->bbox[3])
        s->bbox[3] = y;
}

static void sums_init(sums_t *s)
{
    memset(s, 0, sizeof *s);
    s->bbox[0] = s->bbox[1] = INT32_MAX;
    s->bbox[2] = s->bbox[3] = -1;
    s->owner = -1;
    s->best_hole = -1;
}

static void moments_of(double c[2], double m[3], const sums_t *s)
{
    c[0] = s->sx / s->n;
    c[1] = s->sy / s->n;
    /* +1/12: each pixel is a unit square, not a point (keeps tiny blobs' axes right). */
    m[0] = s->sxx / s->n - c[0] * c[0] + 1.0 / 12;
    m[1] = s->sxy / s->n - c[0] * c[1];
    m[2] = s->syy / s->n - c[1] * c[1] + 1.0 / 12;
}

/* Labels the runs, sums the components and their holes, fills d->comps. */
static rigcal_status_t label_components(rigcal_detector_t *d, const runs_state_t *s, int32_t h)
{
    if (!RESERVE(d, fg_label, fg_label_cap, s->n_fg + 1) ||
        !RESERVE(d, bg_label, bg_label_cap, s->n_bg + 1))
        return RIGCAL_STATUS_NOMEM;
    size_t nc = 0, nb = 0;
    for (size_t i = 0; i < s->n_fg; i++) {
        const int32_t r = find_root(&d->fg[0].parent, FG_STRIDE, (int32_t)i);
        d->fg_label[i] = (size_t)r == i ? (int32_t)nc++ : d->fg_label[r];
    }
    for (size_t i = 0; i < s->n_bg; i++) {
        const int32_t r = find_root(&d->bg[0].parent, BG_STRIDE, (int32_t)i);
        d->bg_label[i] = (size_t)r == i ? (int32_t)nb++ : d->bg_label[r];
    }
    if (!RESERVE(d, fg_sums, fg_sums_cap, nc + 1) || !RESERVE(d, bg_sums, bg_sums_cap, nb + 1) ||
        !RESERVE(d, comps, comps_cap, nc + 1))
        return RIGCAL_STATUS_NOMEM;
    for (size_t k = 0; k < nc; k++)
        sums_init(&d->fg_sums[k]);
    for (size_t k = 0; k < nb; k++)
        sums_init(&d->bg_sums[k]);
    for (size_t i = 0; i < s->n_fg; i++) {
        const fg_run_t *r = &d->fg[i];
        sums_add(&d->fg_sums[d->fg_label[i]], r->x0, r->x1, r->y);
    }
    for (size_t i = 0; i < s->n_bg; i++) {
        const bg_run_t *r = &d->bg[i];
        sums_t *b = &d->bg_sums[d->bg_label[i]];
        sums_add(b, r->x0, r->x1, r->y);
        /* A hole has exactly one fg component beside it and never touches the border. */
        const int32_t side[2] = {r->left, r->right};
        for (int k = 0; k < 2; k++) {
            const int32_t o = side[k] < 0 ? -2 : d->fg_label[side[k]];
            if (b->owner == -1)
                b->owner = o;
            else if (b->owner != o)
                b->owner = -2;
        }
        if (r->y == 0 || r->y == h - 1)
            b->owner = -2;
    }
    for (size_t k = 0; k < nb; k++) {
        const sums_t *b = &d->bg_sums[k];
        if (b->owner < 0)
            continue;
        sums_t *f = &d->fg_sums[b->owner];
        f->n_holes++;
        if (f->best_hole < 0 || d->bg_sums[f->best_hole].n < b->n)
            f->best_hole = (int32_t)k;
    }
    for (size_t k = 0; k < nc; k++) {
        sums_t filled = d->fg_sums[k];
        rigcal_component_t *c = &d->comps[k];
        memset(c, 0, sizeof *c);
        c->area = filled.n;
        c->filled_area = filled.n;
        memcpy(c->bbox, filled.bbox, sizeof c->bbox);
        c->n_holes = filled.n_holes;
        if (filled.n_holes) {
            /* Filled moments: add every hole back. Holes are few; scan them per blob only when
             * there are holes. */
            for (size_t j = 0; j < nb; j++) {
                const sums_t *b = &d->bg_sums[j];
                if (b->owner != (int32_t)k)
                    continue;
                filled.n += b->n;
                filled.sx += b->sx;
                filled.sy += b->sy;
                filled.sxx += b->sxx;
                filled.sxy += b->sxy;
                filled.syy += b->syy;
            }
            c->filled_area = filled.n;
            const sums_t *hb = &d->bg_sums[filled.best_hole];
            c->hole_area = hb->n;
            moments_of(c->hole_centroid, c->hole_moments, hb);
        }
        moments_of(c->centroid, c->moments, &filled);
    }
    d->n_comps = nc;
    return RIGCAL_STATUS_OK;
}

/* Components of the bits rows that fill_row produces for each y. */
typedef void (*fill_row_fn)(rigcal_detector_t *d, const void *src, int32_t y);

static rigcal_status_t components_run(rigcal_detector_t *d, fill_row_fn fill, const void *src,
                                      int32_t w, int32_t h, size_t *n_runs)
{
    runs_state_t s = {0};
    for (int32_t y = 0; y < h; y++) {
        fill(d, src, y);
        rigcal_status_t st = runs_row(d, &s, y, w);
        if (st != RIGCAL_STATUS_OK)
            return st;
    }
    if (n_runs)
        *n_runs = s.n_fg;
    d->n_fg = s.n_fg;
    return label_components(d, &s, h);
}

typedef struct {
    const uint8_t *mask;
    size_t stride;
    int32_t w;
} mask_src_t;

static void fill_from_mask(rigcal_detector_t *d, const void *src, int32_t y)
{
    const mask_src_t *m = src;
    const uint8_t *row = m->mask + (size_t)y * m->stride;
    memset(d->bits, 0, (size_t)d->gw);
    for (int32_t x = 0; x < m->w; x++)
        if (row[x])
            d->bits[x / TILE] |= (uint8_t)(1u << (x % TILE));
}

static void fill_from_image(rigcal_detector_t *d, const void *src, int32_t y)
{
    threshold_row(d, src, y);
}

rigcal_status_t rigcal_detect_components(rigcal_component_t *components, size_t capacity,
                                         size_t *count, rigcal_detector_t *d, const uint8_t *mask,
                                         size_t mask_stride, int32_t width, int32_t height)
{
    if (count)
        *count = 0;
    if (!count || !d || !mask || (capacity && !components) || width <= 0 || height <= 0 ||
        (uint64_t)width * (uint64_t)height > RIGCAL_IMAGE_MAX_PIXELS || mask_stride < (size_t)width)
        return RIGCAL_STATUS_INVAL;
    d->gw = (width + TILE - 1) / TILE;
    if (!RESERVE(d, bits, bits_cap, (size_t)d->gw + 1))
        return RIGCAL_STATUS_NOMEM;
    const mask_src_t m = {mask, mask_stride, width};
    rigcal_status_t st = components_run(d, fill_from_mask, &m, width, height, NULL);
    if (st != RIGCAL_STATUS_OK)
        return st;
    *count = d->n_comps;
    const size_t n = d->n_comps < capacity ? d->n_comps : capacity;
    if (n)
        memcpy(components, d->comps, n * sizeof *components);
    return d->n_comps <= capacity ? RIGCAL_STATUS_OK : RIGCAL_STATUS_RANGE;
}

/* ---- Stage 3-5: filters, edges and fits per component -------------------------------------- */

/* Moment ellipse of a filled region: a uniform ellipse with semi-axes a, b has second moments
 * a^2/4, b^2/4 along its axes. */
static void moment_ellipse(double axes[2], double *angle, const double m[3])
{
    const double tr = m[0] + m[2], df = m[0] - m[2];
    const double root = sqrt(df * df + 4 * m[1] * m[1]);
    const double l1 = 0.5 * (tr + root), l2 = 0.5 * (tr - root);
    axes[0] = 2 * sqrt(l1 > 0 ? l1 : 0);
    axes[1] = 2 * sqrt(l2 > 0 ? l2 : 0);
    *angle = 0.5 * atan2(2 * m[1], df);
}

/* blob_fit bits: the ellipse was refined by the intensity model (refine_blob); its edges came
 * with the crowded rays (fit_boundary). */
#define BLOB_FIT_AREA 1u
#define BLOB_FIT_CROWDED 2u

/* The ellipse of a fit that failed the quality filters yet is the blob's: fit_boundary casts the
 * rays again from it. n_edges 0: none yet. */
typedef struct {
    double centre[2], axes[2], angle;
    int32_t n_edges;
} recast_seed_t;

/* Edges + conic fit of one ellipse-like boundary; 1 if it is a good ellipse. The residual limit
 * relative to size uses `r_rel` px (0: the fitted ellipse's own radius; a ring's hole passes its
 * outline's, as the print's texture is that of the whole disc). `refine`, `crowded` and
 * `n_crowded`: as detect_edges_impl. `recast` (may be NULL) keeps the fitted ellipse with the
 * most edge points among the calls whose fit is the blob's. */
static int fit_boundary_once(rigcal_detector_t *d, rigcal_blob_t *blob, double levels[2],
                             const rigcal_image_t *im, const double centre[2],
                             const double axes[2], double angle, int32_t dark_inside, double r_rel,
                             int32_t refine, int32_t crowded, size_t *n_crowded,
                             recast_seed_t *recast)
{
    size_t n = 0, n_mirrored = 0;
    double contrast = 0;
    /* Rays from the moment ellipse: each edge point comes from the pixels of its own strip
     * (detect_edges_impl), so the rays need only cross the outline near-normally; a second cast
     * from a first fit moves the centres by under 0.002 px RMS on rendered frames. */
    if (detect_edges_impl(d->edges, MAX_EDGE_POINTS, &n, &contrast, d->profiles, im, centre, axes,
                          angle, dark_inside, 0, refine, crowded, n_crowded, d->edge_w, levels,
                          &n_mirrored) != RIGCAL_STATUS_OK ||
        n < 6 || detect_fit_conic_weighted(blob, d->edges, refine ? d->edge_w : NULL, n) !=
                     RIGCAL_STATUS_OK)
        return 0;
    blob->contrast = dark_inside ? contrast : -contrast;
    /* The fitted ellipse must be the blob's, not something the rays wandered to. */
    const double ra = blob->axes[0] / axes[0], rb = blob->axes[1] / axes[1];
    const double dc = hypot(blob->ellipse[0] - centre[0], blob->ellipse[1] - centre[1]);
    if (!(ra > 0.7 && ra < 1.4 && rb > 0.7 && rb < 1.4 && dc < 0.25 * axes[1] + 1.0))
        return 0;
    if (recast && blob->n_edges > recast->n_edges) {
        memcpy(recast->centre, blob->ellipse, sizeof recast->centre);
        memcpy(recast->axes, blob->axes, sizeof recast->axes);
        recast->angle = blob->angle;
        recast->n_edges = blob->n_edges;
    }
    /* Most rays must find the edge (their mirrors, dropped for symmetry alone, count as found). */
    if (10 * ((size_t)blob->n_edges + n_mirrored) < 7 * edge_ray_count(blob->axes, MAX_EDGE_POINTS))
        return 0;
    const double r_fit = r_rel > 0 ? r_rel : sqrt(blob->axes[0] * blob->axes[1]);
    return blob->residual_px <= fmax(d->params.max_residual_px, d->params.max_residual_rel * r_fit);
}

#define CROWDED_MIN_RADIUS_PX 10.0 /* see fit_boundary */
#define RECAST_MIN_OFF_PX 1.5 /* see fit_boundary */

/* fit_boundary_once with the blurred-edge model, else with the mid-level crossings alone: an
 * edge that is no blurred step (a camera's sharpening halo, a circle printed with a dark outline,
 * JPEG ringing) misleads the model's per-pixel fit, while its mid-level crossing still lies on
 * the outline (OpenCV's and ValidationBoof's photos). Both first without the rays that see a
 * neighbour's ink; when those left too few edge points and the params or the target allow it
 * (crowded_edges), both again with them (a circle among
 * close neighbours: a hexagonal lattice's gaps are 0.4 of the radius, so most of its rays reach
 * one of its six neighbours within the window; each is then cut at its plate maximum, where a
 * neighbour 3 px away at a blur sigma of 1 px adds under 0.1% of the contrast to the edge).
 * The fallback is for blobs of mean radius CROWDED_MIN_RADIUS_PX or more (glare or clutter on a
 * close-up's neighbourhood: ValidationBoof's asym_large and regular_large photos), or any blob on
 * a packed target (crowded_edges): on a small blob the cut profiles keep a pixel or two of edge,
 * and its centre was off by up to 0.12 px on bench_detect's cumcm2008 set (A and B merging at
 * steep tilt), better not found.
 * Returns 0 (no good ellipse), 1, or 2 when the crowded rays were needed. `recast` (may be
 * NULL): as fit_boundary_once. */
static int fit_boundary_from(rigcal_detector_t *d, rigcal_blob_t *blob, double levels[2],
                             const rigcal_image_t *im, const double centre[2],
                             const double axes[2], double angle, int32_t dark_inside, double r_rel,
                             recast_seed_t *recast)
{
    size_t n_crowded = 0;
    if (fit_boundary_once(d, blob, levels, im, centre, axes, angle, dark_inside, r_rel, 1, 0,
                          &n_crowded, recast) ||
        fit_boundary_once(d, blob, levels, im, centre, axes, angle, dark_inside, r_rel, 0, 0, NULL,
                          recast))
        return 1;
    if (n_crowded == 0 || !(d->crowded || sqrt(axes[0] * axes[1]) >= CROWDED_MIN_RADIUS_PX))
        return 0;
    return fit_boundary_once(d, blob, levels, im, centre, axes, angle, dark_inside, r_rel, 1, 1,
                             NULL, recast) ||
                   fit_boundary_once(d, blob, levels, im, centre, axes, angle, dark_inside, r_rel,
                                     0, 1, NULL, recast)
               ? 2
               : 0;
}

/* fit_boundary_from the moment ellipse, then, when that fails on a blob of mean radius
 * CROWDED_MIN_RADIUS_PX or more, once more from the ellipse its edges did fit if that lies over
 * RECAST_MIN_OFF_PX from the moment ellipse: the rays search only +-4.5 px about their ellipse,
 * and a flaw of a large blob's component moves its moment ellipse farther (glare bitten out of a
 * close-up's glossy ink at the outline, ValidationBoof's regular_large image01: 5-11 px, so most
 * rays see ink or paper alone), while the rays that did cross the outline fit it. */
static int fit_boundary(rigcal_detector_t *d, rigcal_blob_t *blob, double levels[2],
                        const rigcal_image_t *im, const double centre[2], const double axes[2],
                        double angle, int32_t dark_inside, double r_rel)
{
    recast_seed_t seed = {{0, 0}, {0, 0}, 0, 0};
    const int large = sqrt(axes[0] * axes[1]) >= CROWDED_MIN_RADIUS_PX;
    const int fitted = fit_boundary_from(d, blob, levels, im, centre, axes, angle, dark_inside,
                                         r_rel, large ? &seed : NULL);
    if (fitted || seed.n_edges == 0)
        return fitted;
    const double off = hypot(seed.centre[0] - centre[0], seed.centre[1] - centre[1]) +
                       fmax(fabs(seed.axes[0] - axes[0]), fabs(seed.axes[1] - axes[1]));
    return off > RECAST_MIN_OFF_PX ? fit_boundary_from(d, blob, levels, im, seed.centre,
                                                       seed.axes, seed.angle, dark_inside, r_rel,
                                                       NULL)
                                   : 0;
}

/* Whether a ring blob's hole, whose edges could not be fitted, has the outline's shape: the
 * moment ellipse (semi-axes `haxes`, angle `hangle`) of the hole's pixels (already checked
 * concentric) with the fitted outline's axis ratio within 0.1 and, unless both are near circles,
 * its direction within 0.2 rad: a concentric circle's image under perspective has nearly the
 * outline's shape, unlike glare or a print flaw. */
static int hole_like_outline(const double haxes[2], double hangle, const rigcal_blob_t *b)
{
    if (!(haxes[1] > 0) || !(b->axes[0] > 0))
        return 0;
    const double rh = haxes[1] / haxes[0], ro = b->axes[1] / b->axes[0];
    double da = fmod(fabs(hangle - b->angle), M_PI);
    da = fmin(da, M_PI - da);
    return fabs(rh - ro) < 0.1 && (fmax(rh, ro) > 0.85 || da < 0.2);
}

typedef struct {
    size_t rejected_size, rejected_fill, border, rejected_fit, rings;
} filter_counts_t;

/* The convex hull of component `k` (the pixels' squares): its centroid `centre`, moment
 * ellipse (`axes`, `angle`) and fill (area over the moment ellipse's), for a component that
 * fails the fill test but could be a circle whose inside the threshold lost in part: a circle
 * printed with a dark outline and a grey fill that straddles the threshold (OpenCV's
 * circles2.png) leaves its outline, broken where the outline is faint, so the inside joins the
 * plate and is no hole. NOTFOUND unless the component covers at least 0.4 of its hull (that
 * outline, 2 px wide at r = 6 px, covers 0.6): the edge fit then decides whether the hull's
 * outline is an ellipse. Andrew's monotone chain (Andrew, IPL 9, 1979) over the rows' extreme
 * pixel corners, which come sorted; area and moments by Green's theorem over the polygon. */
static rigcal_status_t component_hull(rigcal_detector_t *d, size_t k, const rigcal_component_t *c,
                                      double centre[2], double axes[2], double *angle,
                                      double *fill)
{
    const int32_t y0 = c->bbox[1], rows = c->bbox[3] - c->bbox[1] + 1;
    if (rows < 2)
        return RIGCAL_STATUS_NOTFOUND;
    if (!RESERVE(d, hull_rows, hull_rows_cap, 2 * (size_t)rows) ||
        !RESERVE(d, hull_xy, hull_xy_cap, 2 * (4 * (size_t)rows + 4) + 2))
        return RIGCAL_STATUS_NOMEM;
    int32_t *xl = d->hull_rows, *xr = d->hull_rows + rows;
    for (int32_t r = 0; r < rows; r++) {
        xl[r] = INT32_MAX;
        xr[r] = INT32_MIN;
    }
    /* The runs are in raster order: the first of row y0 by bisection. */
    size_t lo = 0, hi = d->n_fg;
    while (lo < hi) {
        const size_t mid = lo + (hi - lo) / 2;
        if (d->fg[mid].y < y0)
            lo = mid + 1;
        else
            hi = mid;
    }
    for (size_t i = lo; i < d->n_fg && d->fg[i].y <= c->bbox[3]; i++) {
        if (d->fg_label[i] != (int32_t)k)
            continue;
        const int32_t r = d->fg[i].y - y0;
        xl[r] = d->fg[i].x0 < xl[r] ? d->fg[i].x0 : xl[r];
        xr[r] = d->fg[i].x1 > xr[r] ? d->fg[i].x1 : xr[r];
    }
    /* Corner levels y0 - 1/2 .. y1 + 1/2: the leftmost and rightmost corner of the rows above
     * and below, as (v, u) pairs sorted by v then u. */
    double *pt = d->hull_xy;
    size_t n = 0;
    for (int32_t l = 0; l <= rows; l++) {
        int32_t a = INT32_MAX, b = INT32_MIN;
        for (int32_t r = l - 1; r <= l; r++)
            if (r >= 0 && r < rows) {
                a = xl[r] < a ? xl[r] : a;
                b = xr[r] > b ? xr[r] : b;
            }
        if (a > b)
            return RIGCAL_STATUS_NOTFOUND; /* a row without runs: not one 4-connected piece */
        const double v = y0 + l - 0.5;
        pt[2 * n] = v;
        pt[2 * n + 1] = a - 0.5;
        pt[2 * n + 2] = v;
        pt[2 * n + 3] = b - 0.5;
        n += 2;
    }
    double *h = pt + 2 * n;
    size_t m = 0;
#define HULL_CROSS(o, a, b)                                                                        \
    (((a)[0] - (o)[0]) * ((b)[1] - (o)[1]) - ((a)[1] - (o)[1]) * ((b)[0] - (o)[0]))
    for (size_t pass = 0; pass < 2; pass++) {
        const size_t start = m;
        for (size_t j = 0; j < n; j++) {
            const double *q = pt + 2 * (pass ? n - 1 - j : j);
            while (m >= start + 2 && HULL_CROSS(h + 2 * (m - 2), h + 2 * (m - 1), q) <= 0)
                m--;
            h[2 * m] = q[0];
            h[2 * m + 1] = q[1];
            m++;
        }
        m--; /* the last point of each chain starts the other */
    }
#undef HULL_CROSS
    if (m < 3)
        return RIGCAL_STATUS_NOTFOUND;
    /* Green's theorem, with (v, u) as the polygon's coordinates. */
    double A = 0, sv = 0, su = 0, svv = 0, suu = 0, suv = 0;
    for (size_t j = 0; j < m; j++) {
        const double *p0 = h + 2 * j, *p1 = h + 2 * ((j + 1) % m);
        const double cr = p0[0] * p1[1] - p1[0] * p0[1];
        A += cr;
        sv += (p0[0] + p1[0]) * cr;
        su += (p0[1] + p1[1]) * cr;
        svv += (p0[0] * p0[0] + p0[0] * p1[0] + p1[0] * p1[0]) * cr;
        suu += (p0[1] * p0[1] + p0[1] * p1[1] + p1[1] * p1[1]) * cr;
        suv += (p0[0] * p1[1] + 2 * p0[0] * p0[1] + 2 * p1[0] * p1[1] + p1[0] * p0[1]) * cr;
    }
    A *= 0.5;
    if (!(fabs(A) > 0) || c->area < 0.4 * fabs(A))
        return RIGCAL_STATUS_NOTFOUND;
    centre[1] = sv / (6 * A);
    centre[0] = su / (6 * A);
    const double mom[3] = {suu / (12 * A) - centre[0] * centre[0],
                           suv / (24 * A) - centre[0] * centre[1],
                           svv / (12 * A) - centre[1] * centre[1]};
    moment_ellipse(axes, angle, mom);
    *fill = fabs(A) / (M_PI * axes[0] * axes[1]);
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t make_blobs(rigcal_detector_t *d, const rigcal_image_t *im,
                                  filter_counts_t *fc, double *edges_ms)
{
    const rigcal_detect_params_t *p = &d->params;
    d->n_blobs = 0;
    const double t0 = now_ms();
    const double margin = p->border_margin_px, r_max = max_radius(p, im);
    for (size_t k = 0; k < d->n_comps; k++) {
        const rigcal_component_t *c = &d->comps[k];
        const double filled = c->filled_area;
        const double r_eq = sqrt(filled / M_PI);
        if (r_eq < p->min_radius_px || r_eq > r_max || c->area < 12) {
            fc->rejected_size++;
            continue;
        }
        if (c->bbox[0] < margin || c->bbox[1] < margin || c->bbox[2] > im->width - 1 - margin ||
            c->bbox[3] > im->height - 1 - margin) {
            fc->border++;
            continue;
        }
        double axes[2], angle;
        const double *seed = c->centroid;
        moment_ellipse(axes, &angle, c->moments);
        /* Filled area over the moment ellipse's: 1 for an ellipse, less for other shapes. */
        double fill = filled / (M_PI * axes[0] * axes[1]);
        int hull = 0;
        double hc[2];
        if (fill < p->min_fill && axes[1] > 0) {
            const rigcal_status_t hs = component_hull(d, k, c, hc, axes, &angle, &fill);
            if (hs == RIGCAL_STATUS_NOMEM)
                return hs;
            hull = hs == RIGCAL_STATUS_OK;
            seed = hull ? hc : seed;
        }
        if (!(axes[1] > 0) || axes[1] < p->min_axis_ratio * 0.8 * axes[0] || fill < p->min_fill ||
            fill > 1 / p->min_fill) {
            fc->rejected_fill++;
            continue;
        }
        int ring_hole = 0;
        if (!hull && c->n_holes && c->hole_area > 0) {
            /* Holes are small, or one concentric hole (a ring), or speckle: a grey-filled circle
             * with a dark outline (OpenCV's circles2.png) whose fill straddles the threshold has
             * holes scattered over its inside, none over a tenth of the disc, the largest off
             * the centre or under half of all hole pixels; its outline is the circle. */
            const double hole_frac = c->hole_area / filled;
            if (hole_frac > 0.02) {
                const double dh = hypot(c->hole_centroid[0] - c->centroid[0],
                                        c->hole_centroid[1] - c->centroid[1]);
                const int off = dh > 0.15 * axes[1] + 1;
                const int speckle =
                    hole_frac <= 0.1 && (off || 2 * c->hole_area < filled - c->area);
                if (off && !speckle) {
                    fc->rejected_fill++;
                    continue;
                }
                ring_hole = !speckle;
            }
        }
        if (d->n_blobs >= (size_t)p->max_blobs)
            break;
        if (!RESERVE(d, blobs, blobs_cap, d->n_blobs + 1) ||
            !RESERVE(d, blob_comp, blob_comp_cap, d->n_blobs + 1) ||
            !RESERVE(d, blob_levels, blob_levels_cap, 2 * (d->n_blobs + 1)) ||
            !RESERVE(d, blob_fit, blob_fit_cap, d->n_blobs + 1))
            return RIGCAL_STATUS_NOMEM;
        rigcal_blob_t *b = &d->blobs[d->n_blobs];
        memset(b, 0, sizeof *b);
        const int fitted = fit_boundary(d, b, d->blob_levels + 2 * d->n_blobs, im, seed, axes,
                                        angle, !d->light, 0);
        if (!fitted) {
            fc->rejected_fit++;
            continue;
        }
        b->area_px = hull ? fill * M_PI * axes[0] * axes[1] : filled;
        if (ring_hole) {
            /* Ring: the hole's edge is the inverse polarity. */
            double haxes[2], hangle;
            moment_ellipse(haxes, &hangle, c->hole_moments);
            rigcal_blob_t inner;
            memset(&inner, 0, sizeof inner);
            double ilevels[2];
            if (haxes[1] >= 2 && fit_boundary(d, &inner, ilevels, im, c->hole_centroid, haxes,
                                              hangle, d->light, sqrt(b->axes[0] * b->axes[1]))) {
                const double dc =
                    hypot(inner.ellipse[0] - b->ellipse[0], inner.ellipse[1] - b->ellipse[1]);
                if (dc < 0.1 * b->axes[1] + 0.5) {
                    b->ring = 1;
                    b->inner_ratio =
                        sqrt(inner.axes[0] * inner.axes[1] / (b->axes[0] * b->axes[1]));
                    fc->rings++;
                }
            } else if (hole_like_outline(haxes, hangle, b)) {
                /* A steeply seen ring's hole is a few pixels across: its rays along the minor
                 * axis reach the outline's edge and find none, or the hole is too thin to cast
                 * from. Its pixels still say ring, and the inner ratio from their moments. */
                b->ring = 1;
                b->inner_ratio = sqrt(haxes[0] * haxes[1] / (b->axes[0] * b->axes[1]));
                fc->rings++;
            }
        }
        d->blob_comp[d->n_blobs] = (int32_t)k;
        d->blob_fit[d->n_blobs] = fitted == 2 ? BLOB_FIT_CROWDED : 0;
        d->n_blobs++;
    }
    *edges_ms = now_ms() - t0;
    return RIGCAL_STATUS_OK;
}

/* ---- The pipeline ---------------------------------------------------------------------------- */

static void append_reason(char *buf, size_t cap, const char *text)
{
    const size_t len = strlen(buf);
    if (len + 3 >= cap)
        return;
    snprintf(buf + len, cap - len, "%s%s", len ? "; " : "", text);
}

/* Blobs whose minor semi-axis is below this many edge blur sigmas or AREA_MAX_MINOR_PX (and
 * mean radius below
 * AREA_MAX_RADIUS px) get their ellipse refined by the intensity model: there the strips along
 * the rays hold the fewest pixels and the opposite edges' blur overlaps. The model costs about
 * 0.25 ms per blob, so wider blobs keep the edge fit. */
#define AREA_MAX_MINOR_SIGMAS 3.0
#define AREA_MAX_MINOR_PX 4.5 /* and at least up to this minor semi-axis, whatever the blur */
#define AREA_MAX_RADIUS 16.0

/* Blobs of mean radius up to AREA_MAX_RADIUS whose outline bends tighter than this many blur
 * sigmas at the ends of the major axis (radius of curvature b^2 / a) get the intensity model too:
 * there the edge profile along a ray is no straight step within its own +-3 sigmas, and the strips
 * of neighbouring rays, fanning out round the bend, share their inner pixels and those pixels'
 * noise while the weights count them once per strip. The centre's error along the major axis
 * was then up to 14x the noise bound (bench_detect --set =cumcm2008 --frame 39, id 3: semi-axes
 * 29 x 6.6 px at 68 deg tilt, blur 1.15: 0.061 px, 0.015 px with the model). */
#define AREA_THIN_SIGMAS 3.0

/* Blobs that bend so (AREA_THIN_SIGMAS) and are larger, up to this mean radius, get the model
 * too when no lens distortion is given: at the ends of a long thin ellipse the strips fan out
 * round a bend of a few px radius, and the edge fit's centre was off by up to 9 times the noise
 * bound (bench_detect --set "=cumcm2008 close" --worst 6: semi-axes 37 x 8 and 48 x 12 px at
 * 63-69 deg tilt, 0.031 and 0.028 px). With the model that set's circles of 10-20 px mean radius
 * went from 0.0100 to 0.0072 px RMS and its max from 0.0311 to 0.0143 px. Through a given lens
 * the outline of so long a blob is no ellipse in the image (the same set distorted, with the
 * model: 0.0067 -> 0.0078 px RMS, max 0.0108 -> 0.0158 px), and the edge points are undistorted
 * instead. */
#define AREA_THIN_MAX_RADIUS 32.0

/* Blobs of mean radius under AREA_CROWDED_RADIUS px whose outline comes within this many blur
 * sigmas plus AREA_CROWDED_PX of another blob's get the intensity model too, whatever their
 * minor axis: the model leaves out the neighbour's blurred edge (detect_fit_area's mask), which
 * the edge strips of so small a blob take in. */
#define AREA_CROWDED_RADIUS 10.0
#define AREA_CROWDED_SIGMAS 3.0
#define AREA_CROWDED_PX 3.0

/* Radius of blob `b`'s ellipse in the direction (dx, dy). */
static double radius_along(const rigcal_blob_t *b, double dx, double dy)
{
    const double n = hypot(dx, dy), c = cos(b->angle), s = sin(b->angle);
    const double u = (c * dx + s * dy) / n, v = (-s * dx + c * dy) / n;
    return b->axes[0] * b->axes[1] / hypot(b->axes[1] * u, b->axes[0] * v);
}

/* Whether another blob's outline comes within `reach` px of blob `bi`'s, along the line between
 * their centres. */
static int near_outline(const rigcal_detector_t *d, size_t bi, double reach)
{
    const rigcal_blob_t *b = &d->blobs[bi];
    for (size_t k = 0; k < d->n_blobs; k++) {
        const rigcal_blob_t *o = &d->blobs[k];
        const double dx = o->ellipse[0] - b->ellipse[0], dy = o->ellipse[1] - b->ellipse[1];
        const double far = b->axes[0] + o->axes[0] + reach, d2 = dx * dx + dy * dy;
        if (k == bi || !(d2 > 0) || d2 > far * far)
            continue;
        if (sqrt(d2) - radius_along(b, dx, dy) - radius_along(o, dx, dy) < reach)
            return 1;
    }
    return 0;
}

/* The ellipse of blob `bi` refined by the blurred-ellipse intensity model (detect_fit_area); the
 * edge fit stands if that fails. On rendered frames with no noise, the model's fit over the whole
 * pixel neighbourhood removes most of the strips' systematic error on small and narrow blobs
 * (r < 10 px: p99 0.026 -> 0.012 px), whose rays see only a pixel or two of edge each. */
static rigcal_status_t refine_blob(rigcal_detector_t *d, const rigcal_image_t *im, size_t bi,
                                   int lens)
{
    rigcal_blob_t *b = &d->blobs[bi];
    const double *lv = d->blob_levels + 2 * bi;
    const double r = sqrt(b->axes[0] * b->axes[1]);
    const int thin = b->axes[1] * b->axes[1] < AREA_THIN_SIGMAS * lv[1] * b->axes[0];
    const int narrow = b->axes[1] <= fmax(AREA_MAX_MINOR_SIGMAS * lv[1], AREA_MAX_MINOR_PX) || thin;
    if (b->ring || !(lv[1] > 0) ||
        (!(narrow && r <= AREA_MAX_RADIUS) && !(thin && !lens && r <= AREA_THIN_MAX_RADIUS) &&
         !(r < AREA_CROWDED_RADIUS &&
           near_outline(d, bi, AREA_CROWDED_SIGMAS * lv[1] + AREA_CROWDED_PX))))
        return RIGCAL_STATUS_OK;
    area_fit_t af;
    if (detect_fit_area(&af, &d->area_ws, im, b->ellipse, b->axes, b->angle, lv[0], b->contrast,
                        lv[1]) != RIGCAL_STATUS_OK)
        return RIGCAL_STATUS_OK;
    /* A fit that wandered off (another blob's pixels, a failed seed): the edge fit stands. */
    if (hypot(af.centre[0] - b->ellipse[0], af.centre[1] - b->ellipse[1]) > 0.1 * b->axes[1] + 0.5 ||
        fabs(af.axes[0] / b->axes[0] - 1) > 0.2 || fabs(af.axes[1] / b->axes[1] - 1) > 0.2)
        return RIGCAL_STATUS_OK;
    b->ellipse[0] = af.centre[0];
    b->ellipse[1] = af.centre[1];
    b->axes[0] = af.axes[0];
    b->axes[1] = af.axes[1];
    b->angle = af.angle;
    memcpy(b->cov, af.cov, sizeof b->cov);
    detect_conic_of_ellipse(b->conic, b->ellipse, b->axes, b->angle);
    d->blob_fit[bi] |= BLOB_FIT_AREA;
    return RIGCAL_STATUS_OK;
}

/* Conic of a blob refitted in undistorted normalised coordinates (edges unprojected). */
static rigcal_status_t normalised_conic(rigcal_detector_t *d, double conic[6], double centre[2],
                                        const rigcal_image_t *im, const rigcal_blob_t *b,
                                        const rigcal_camera_t *cam)
{
    size_t n = 0;
    rigcal_status_t st = RIGCAL_STATUS_OK;
    const unsigned fit = d->blob_fit[b - d->blobs];
    if (fit & BLOB_FIT_AREA) {
        /* The intensity model's ellipse: points along it (no edges to re-measure). */
        n = 64;
        const double cs = cos(b->angle), sn = sin(b->angle);
        for (size_t i = 0; i < n; i++) {
            const double t = 2 * M_PI * (double)i / (double)n;
            const double ex = b->axes[0] * cos(t), ey = b->axes[1] * sin(t);
            d->edges[2 * i] = b->ellipse[0] + cs * ex - sn * ey;
            d->edges[2 * i + 1] = b->ellipse[1] + sn * ex + cs * ey;
            d->edge_w[i] = 1;
        }
    } else {
        st = detect_edges_impl(d->edges, MAX_EDGE_POINTS, &n, NULL, d->profiles, im, b->ellipse,
                               b->axes, b->angle, !d->light, 0, 1, (fit & BLOB_FIT_CROWDED) != 0,
                               NULL, d->edge_w, NULL, NULL);
        if (st != RIGCAL_STATUS_OK)
            return st;
    }
    for (size_t i = 0; i < n; i++) {
        double xn[2];
        st = rigcal_camera_unproject(xn, NULL, cam, d->edges + 2 * i);
        if (st != RIGCAL_STATUS_OK)
            return st;
        d->edges[2 * i] = xn[0];
        d->edges[2 * i + 1] = xn[1];
    }
    rigcal_blob_t nb;
    memset(&nb, 0, sizeof nb);
    st = detect_fit_conic_weighted(&nb, d->edges, d->edge_w, n);
    if (st != RIGCAL_STATUS_OK)
        return st;
    memcpy(conic, nb.conic, sizeof nb.conic);
    centre[0] = nb.ellipse[0];
    centre[1] = nb.ellipse[1];
    return RIGCAL_STATUS_OK;
}

/* out = a b (3 x 3, row-major). */
static void mat3_mul(double out[9], const double a[9], const double b[9])
{
    for (int i = 0; i < 9; i++)
        out[i] = a[i / 3 * 3] * b[i % 3] + a[i / 3 * 3 + 1] * b[3 + i % 3] +
                 a[i / 3 * 3 + 2] * b[6 + i % 3];
}

/* The conic, centred on `centre`, of the shape that the homography `h` (target mm -> the conics'
 * coordinates) gives circle `c`: H^-T C H^-1 (Hartley & Zisserman, Multiple View Geometry, 2nd
 * ed., result 2.13), translated. The intensity model's outline of a blob whose minor axis is a
 * blur sigma or two is off by tenths of a pixel (the model's edges are straight steps, which such
 * a blob's overlapping edges are not), and the pole of the vanishing line scales with the
 * conic's axes squared; the homography of all the circles gives the shape to a part in 1e4. 0 if
 * the shape is no ellipse. */
static int conic_of_homography(double conic[6], const double h[9], const rigcal_circle_t *c,
                               const double centre[2])
{
    const double det = h[0] * (h[4] * h[8] - h[5] * h[7]) - h[1] * (h[3] * h[8] - h[5] * h[6]) +
                       h[2] * (h[3] * h[7] - h[4] * h[6]);
    if (!(fabs(det) > 0))
        return 0;
    /* hi = adj(H) / det; the conic's scale does not matter. */
    const double hi[9] = {h[4] * h[8] - h[5] * h[7], h[2] * h[7] - h[1] * h[8],
                          h[1] * h[5] - h[2] * h[4], h[5] * h[6] - h[3] * h[8],
                          h[0] * h[8] - h[2] * h[6], h[2] * h[3] - h[0] * h[5],
                          h[3] * h[7] - h[4] * h[6], h[1] * h[6] - h[0] * h[7],
                          h[0] * h[4] - h[1] * h[3]};
    const double x = c->x, y = c->y;
    const double cc[9] = {1, 0, -x, 0, 1, -y, -x, -y, x * x + y * y - c->radius * c->radius};
    double hit[9], t[9], q[9];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            hit[3 * i + j] = hi[3 * j + i];
    mat3_mul(t, cc, hi);
    mat3_mul(q, hit, t);
    const double a11 = q[0], a12 = q[1], a22 = q[4], b1 = q[2], b2 = q[5];
    const double da = a11 * a22 - a12 * a12;
    if (!(da > 0))
        return 0;
    const double u0 = -(a22 * b1 - a12 * b2) / da, v0 = -(a11 * b2 - a12 * b1) / da;
    const double f0 = q[8] + b1 * u0 + b2 * v0;
    if (!(f0 * a11 < 0))
        return 0;
    const double cx = centre[0], cy = centre[1];
    const double k[6] = {a11,
                         2 * a12,
                         a22,
                         -2 * (a11 * cx + a12 * cy),
                         -2 * (a12 * cx + a22 * cy),
                         a11 * cx * cx + 2 * a12 * cx * cy + a22 * cy * cy + f0};
    double n2 = 0;
    for (int i = 0; i < 6; i++)
        n2 += k[i] * k[i];
    const double inv = 1 / sqrt(n2);
    for (int i = 0; i < 6; i++)
        conic[i] = k[i] * inv;
    return 1;
}

/* Stage 6 with a camera: the blobs identified in the lens's undistorted pinhole image, the
 * labels checked there (detect_lens_labels_ok); when they fail the check, or nothing is
 * identified, the blobs are identified in the image as without a camera. */
static rigcal_status_t identify_through_lens(rigcal_detector_t *d, rigcal_identify_result_t *ir,
                                             const rigcal_camera_t *camera)
{
    const rigcal_detect_params_t *p = &d->params;
    size_t n_circles = 0;
    const rigcal_circle_t *circles = rigcal_target_circles(d->target, &n_circles);
    if (!RESERVE(d, ublobs, ublobs_cap, d->n_blobs))
        return RIGCAL_STATUS_NOMEM;
    size_t n_failed = 0;
    rigcal_status_t st = rigcal_blobs_undistort(d->ublobs, &n_failed, d->blobs, d->n_blobs, camera);
    if (st == RIGCAL_STATUS_OK)
        st = rigcal_identify_ws(d->identify_ws, d->blob_of_circle, n_circles, ir, d->ublobs,
                                d->n_blobs, d->target, &p->identify);
    if (st != RIGCAL_STATUS_OK && st != RIGCAL_STATUS_NOTFOUND)
        return st;
    char why[120];
    double worst = 0;
    if (st == RIGCAL_STATUS_OK && detect_lens_labels_ok(&worst, d->ublobs, d->blob_of_circle,
                                                        circles, n_circles, d->lens_scratch))
        return RIGCAL_STATUS_OK;
    if (st == RIGCAL_STATUS_OK)
        snprintf(why, sizeof why,
                 "through the lens: %zu labels off one homography (up to %.1fx the tolerance: "
                 "the lens does not fit)",
                 ir->n_identified, fmin(worst, 1e6));
    else
        snprintf(why, sizeof why, "through the lens: %.100s", ir->reason);
    rigcal_log(&p->log, RIGCAL_LOG_DEBUG,
               "detect: %s (%zu blobs not undistorted); identifying in the image", why, n_failed);
    /* As without a camera; the labels through the lens are dropped. */
    memset(ir, 0, sizeof *ir);
    for (size_t k = 0; k < n_circles; k++)
        d->blob_of_circle[k] = -1;
    st = rigcal_identify_ws(d->identify_ws, d->blob_of_circle, n_circles, ir, d->blobs,
                            d->n_blobs, d->target, &p->identify);
    if ((st == RIGCAL_STATUS_OK && !ir->complete) || st == RIGCAL_STATUS_NOTFOUND)
        append_reason(ir->reason, sizeof ir->reason, why);
    return st;
}

rigcal_status_t rigcal_detect(rigcal_detect_point_t *points, size_t capacity,
                              rigcal_detect_result_t *result, rigcal_detector_t *d,
                              const rigcal_image_t *image, const rigcal_camera_t *camera,
                              rigcal_detect_stats_t *stats)
{
    if (!result || !d || !image || (capacity && !points))
        return RIGCAL_STATUS_INVAL;
    memset(result, 0, sizeof *result);
    d->n_blobs = 0;
    if (stats)
        memset(stats, 0, sizeof *stats);
    if (rigcal_image_check(image) != RIGCAL_STATUS_OK) {
        snprintf(result->reason, sizeof result->reason, "invalid or too large image");
        return RIGCAL_STATUS_INVAL;
    }
    if (camera && rigcal_camera_check(camera) != RIGCAL_STATUS_OK) {
        snprintf(result->reason, sizeof result->reason, "invalid camera");
        return RIGCAL_STATUS_INVAL;
    }
    const rigcal_detect_params_t *p = &d->params;
    size_t n_circles = 0;
    const rigcal_circle_t *circles = rigcal_target_circles(d->target, &n_circles);
    result->n_circles = n_circles;
    rigcal_detect_stats_t local;
    rigcal_detect_stats_t *S = stats ? stats : &local;
    memset(S, 0, sizeof *S);
    const double t_start = now_ms();

    rigcal_status_t st = threshold_tiles(d, image);
    if (st != RIGCAL_STATUS_OK)
        return st;
    const double t1 = now_ms();
    S->threshold_ms = t1 - t_start;
    st = components_run(d, fill_from_image, image, image->width, image->height, &S->n_runs);
    if (st != RIGCAL_STATUS_OK)
        return st;
    const double t2 = now_ms();
    S->components_ms = t2 - t1;
    S->n_components = d->n_comps;

    filter_counts_t fc = {0};
    double edges_ms = 0;
    st = make_blobs(d, image, &fc, &edges_ms);
    if (st != RIGCAL_STATUS_OK)
        return st;
    const double t3 = now_ms();
    /* Edges and fits interleave per blob; one figure for both. */
    S->edges_ms = edges_ms;
    S->fit_ms = 0;
    S->n_rejected_size = fc.rejected_size;
    S->n_rejected_fill = fc.rejected_fill;
    S->n_border = fc.border;
    S->n_rejected_fit = fc.rejected_fit;
    S->n_blobs = d->n_blobs;
    S->n_rings = fc.rings;
    rigcal_log(&p->log, RIGCAL_LOG_DEBUG,
               "detect: %zu runs, %zu components, %zu blobs (rejected: %zu size, %zu shape, %zu "
               "border, %zu fit)",
               S->n_runs, S->n_components, S->n_blobs, fc.rejected_size, fc.rejected_fill,
               fc.border, fc.rejected_fit);

    for (size_t k = 0; k < n_circles; k++)
        d->blob_of_circle[k] = -1;
    rigcal_identify_result_t ir;
    memset(&ir, 0, sizeof ir);
    if (d->n_blobs == 0) {
        snprintf(result->reason, sizeof result->reason, "no circle-like blobs in the image");
    } else {
        if (p->identify_fn)
            st = p->identify_fn(p->identify_user, d->blob_of_circle, n_circles, &ir, d->blobs,
                                d->n_blobs, d->target, &p->identify);
        else if (camera)
            st = identify_through_lens(d, &ir, camera);
        else
            st = rigcal_identify_ws(d->identify_ws, d->blob_of_circle, n_circles, &ir, d->blobs,
                                    d->n_blobs, d->target, &p->identify);
        if (st != RIGCAL_STATUS_OK && st != RIGCAL_STATUS_NOTFOUND) {
            rigcal_log(&p->log, RIGCAL_LOG_ERROR, "detect: identification failed: %s",
                       rigcal_strerror(st));
            return st == RIGCAL_STATUS_NOMEM ? st : RIGCAL_STATUS_INTERNAL;
        }
        if (st == RIGCAL_STATUS_NOTFOUND)
            for (size_t k = 0; k < n_circles; k++)
                d->blob_of_circle[k] = -1;
        snprintf(result->reason, sizeof result->reason, "%s",
                 ir.reason[0] ? ir.reason
                              : (st == RIGCAL_STATUS_NOTFOUND ? "target not identified" : ""));
    }
    const double t4 = now_ms();
    S->identify_ms = t4 - t3;

    /* Identified circles in target order; validate the identifier's indices. */
    int lens = 0;
    for (int q = 0; camera && q < 8; q++)
        lens |= camera->dist[q] != 0;
    for (size_t k = 0; k < n_circles; k++) {
        const int32_t bi = d->blob_of_circle[k];
        if (bi >= 0 && (size_t)bi < d->n_blobs && !(d->blob_fit[bi] & BLOB_FIT_AREA) &&
            (st = refine_blob(d, image, (size_t)bi, lens)) != RIGCAL_STATUS_OK)
            return st;
    }
    size_t m = 0;
    for (size_t k = 0; k < n_circles; k++) {
        const int32_t bi = d->blob_of_circle[k];
        if (bi < 0 || (size_t)bi >= d->n_blobs)
            continue;
        d->which[m] = (int32_t)k;
        const rigcal_blob_t *b = &d->blobs[bi];
        d->targets[2 * m] = circles[k].x;
        d->targets[2 * m + 1] = circles[k].y;
        d->centres[2 * m] = b->ellipse[0];
        d->centres[2 * m + 1] = b->ellipse[1];
        memcpy(d->conics + 6 * m, b->conic, sizeof b->conic);
        m++;
    }
    int corrected = 0;
    if (p->true_centre && m >= 4) {
        int ok = 1;
        if (camera) {
            for (size_t j = 0; j < m && ok; j++) {
                const rigcal_blob_t *b = &d->blobs[d->blob_of_circle[d->which[j]]];
                if (normalised_conic(d, d->conics + 6 * j, d->ncentres + 2 * j, image, b, camera) !=
                    RIGCAL_STATUS_OK)
                    ok = 0;
            }
        } else {
            memcpy(d->ncentres, d->centres, 2 * m * sizeof *d->centres);
        }
        int32_t iters = 0;
        const double tol = p->centre_tolerance_px / (camera ? camera->fx : 1.0);
        if (ok)
            memcpy(d->ecentres, d->ncentres, 2 * m * sizeof *d->ncentres);
        ok = ok && rigcal_detect_true_centres(d->ncentres, result->homography, &iters, d->conics,
                                              d->targets, m, tol,
                                              p->centre_max_iterations) == RIGCAL_STATUS_OK;
        /* The intensity model's blobs again, with the outlines' shapes from that homography. */
        int reshaped = 0;
        for (size_t j = 0; ok && j < m; j++)
            if ((d->blob_fit[d->blob_of_circle[d->which[j]]] & BLOB_FIT_AREA) &&
                conic_of_homography(d->conics + 6 * j, result->homography,
                                    &circles[d->which[j]], d->ecentres + 2 * j))
                reshaped = 1;
        if (reshaped) {
            int32_t it2 = 0;
            memcpy(d->ncentres, d->ecentres, 2 * m * sizeof *d->ncentres);
            ok = rigcal_detect_true_centres(d->ncentres, result->homography, &it2, d->conics,
                                            d->targets, m, tol,
                                            p->centre_max_iterations) == RIGCAL_STATUS_OK;
            iters += it2;
        }
        if (ok) {
            S->centre_iterations = iters;
            result->homography_normalised = camera != NULL;
            corrected = 1;
            if (camera) {
                for (size_t j = 0; j < m; j++) {
                    const double X[3] = {d->ncentres[2 * j], d->ncentres[2 * j + 1], 1};
                    if (rigcal_camera_project(d->centres + 2 * j, NULL, NULL, camera, X) !=
                        RIGCAL_STATUS_OK) {
                        corrected = 0;
                        break;
                    }
                }
            } else {
                memcpy(d->centres, d->ncentres, 2 * m * sizeof *d->centres);
            }
        }
        if (!corrected) {
            /* Fall back to the ellipse centres, and say so. */
            for (size_t j = 0; j < m; j++) {
                const rigcal_blob_t *b = &d->blobs[d->blob_of_circle[d->which[j]]];
                d->centres[2 * j] = b->ellipse[0];
                d->centres[2 * j + 1] = b->ellipse[1];
            }
            memset(result->homography, 0, sizeof result->homography);
            append_reason(result->reason, sizeof result->reason,
                          "true-centre correction failed: ellipse centres reported");
            rigcal_log(&p->log, RIGCAL_LOG_WARN, "detect: true-centre correction failed");
        }
    } else if (p->true_centre && m > 0) {
        append_reason(result->reason, sizeof result->reason,
                      "fewer than 4 circles: ellipse centres reported uncorrected");
    }
    if (!corrected && m >= 4) {
        /* Still report a homography, from whatever centres there are. */
        double tmp[9];
        int32_t it0;
        memcpy(d->ncentres, d->centres, 2 * m * sizeof *d->centres);
        if (rigcal_detect_true_centres(d->ncentres, tmp, &it0, d->conics, d->targets, m, 0, 0) ==
            RIGCAL_STATUS_OK)
            memcpy(result->homography, tmp, sizeof tmp);
    }
    if (fc.border) {
        char note[96];
        snprintf(note, sizeof note, "%zu blob%s cut by the image border excluded", fc.border,
                 fc.border == 1 ? "" : "s");
        if (m < n_circles)
            append_reason(result->reason, sizeof result->reason, note);
    }
    const double t5 = now_ms();
    S->centre_ms = t5 - t4;

    result->n_needed = m;
    result->orientation_by_convention = m > 0 && ir.orientation_by_convention;
    result->symmetry_order = m == 0 ? 0 : ir.orientation_by_convention ? ir.symmetry_order : 1;
    result->outcome = m == 0           ? RIGCAL_DETECT_NOT_FOUND
                      : m == n_circles ? RIGCAL_DETECT_FOUND
                                       : RIGCAL_DETECT_PARTIAL;
    if (result->outcome == RIGCAL_DETECT_FOUND && p->true_centre && !corrected) {
        /* Every circle identified, but reported uncorrected: keep the reason. */
    } else if (result->outcome == RIGCAL_DETECT_FOUND) {
        result->reason[0] = '\0';
    }
    const size_t n_out = m < capacity ? m : capacity;
    for (size_t j = 0; j < n_out; j++) {
        const size_t k = (size_t)d->which[j];
        const int32_t bi = d->blob_of_circle[k];
        const rigcal_blob_t *b = &d->blobs[bi];
        rigcal_detect_point_t *pt = &points[j];
        memset(pt, 0, sizeof *pt); /* padding too: outputs compare bytewise across runs */
        pt->id = circles[k].id;
        pt->target[0] = circles[k].x;
        pt->target[1] = circles[k].y;
        pt->centre[0] = d->centres[2 * j];
        pt->centre[1] = d->centres[2 * j + 1];
        pt->ellipse[0] = b->ellipse[0];
        pt->ellipse[1] = b->ellipse[1];
        /* The correction moves the centre by a smooth function whose Jacobian is the identity
         * to within R/f: the ellipse centre's covariance stands for the true centre's. */
        memcpy(pt->cov, b->cov, sizeof pt->cov);
        pt->residual_px = b->residual_px;
        pt->axes[0] = b->axes[0];
        pt->axes[1] = b->axes[1];
        pt->angle = b->angle;
        pt->blob = bi;
    }
    result->n_points = n_out;
    S->total_ms = now_ms() - t_start;
    return m <= capacity ? RIGCAL_STATUS_OK : RIGCAL_STATUS_RANGE;
}
