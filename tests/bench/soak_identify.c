/* SPDX-License-Identifier: MIT */
/* Identification soak: random rendered scenes of every layout (whole, partial, cluttered, two
 * targets), detected end to end; every identified circle checked against the renderer's truth. */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "render.h"
#include "rigcal/camera.h"
#include "custom_rings_target.h"
#include "rigcal/detect.h"
#include "rigcal/target.h"

/* ---- Random numbers: splitmix64, so every run renders the same scenes. ---------------------- */
typedef struct {
    uint64_t s;
} rng_t;

static double urand(rng_t *r)
{
    uint64_t z = (r->s += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    z ^= z >> 31;
    return (double)(z >> 11) * (1.0 / 9007199254740992.0);
}

static double uniform(rng_t *r, double a, double b)
{
    return a + (b - a) * urand(r);
}

/* ---- Layouts ------------------------------------------------------------------------------- */

/* A plate larger than its 10 x 8 sub-grid (DICe's kind): the renderer draws `render`, 14 x 12
 * dots with three donuts; the detector looks for the sub-grid file below, which says the lattice
 * continues. Both use one frame: sub-grid circle (r, c) is plate circle (r + 2, c + 2). */
#define SUB_ROWS 8
#define SUB_COLS 10
#define SUB_PITCH 3.5
static int is_sub_ring(int r, int c)
{
    return (r == 2 && c == 2) || (r == 2 && c == 7) || (r == 5 && c == 2);
}

static char *continued_text(void)
{
    char *t = malloc(16384);
    if (!t)
        return NULL;
    size_t n = (size_t)snprintf(t, 16384, "name soak sub-grid\ncontinues\n");
    for (int r = 0; r < SUB_ROWS; r++)
        for (int c = 0; c < SUB_COLS; c++) {
            const double x = (c + 2) * SUB_PITCH, y = (r + 2) * SUB_PITCH;
            if (is_sub_ring(r, c))
                n += (size_t)snprintf(t + n, 16384 - n, "ring %d %.3f %.3f 0.8 0.25\n",
                                      r * SUB_COLS + c, x, y);
            else
                n += (size_t)snprintf(t + n, 16384 - n, "circle %d %.3f %.3f 0.7\n",
                                      r * SUB_COLS + c, x, y);
        }
    return t;
}

typedef struct {
    const char *name;
    const char *spec;        /* the detector's target (NULL: `text`) */
    const char *render_spec; /* the rendered plate when it differs (NULL: the same) */
    int continued;           /* the sub-grid layout above */
} layout_t;

static const layout_t layouts[] = {
    {"cumcm2008", "cumcm2008", NULL, 0},
    {"grid 7x7 (symmetric)", "grid:7x7:20:5", NULL, 0},
    {"grid 4x3 (symmetric)", "grid:4x3:60:20", NULL, 0},
    {"agrid 4x11", "agrid:4x11:20:6", NULL, 0},
    {"hex 9x11 (symmetric)", "hex:9x11:12:4", NULL, 0},
    {"hex 8x11 dot+ring", "hex:8x11:12:4,dot=0:0:5.8,ring=7:9:2", NULL, 0},
    {"grid 10x10 origin dot", "grid:10x10:20:5,dot=0:0:10", NULL, 0},
    {"grid 8x10 3 rings", "grid:8x10:3.5:0.7,ring=2:2:0.25:0.8,ring=2:7:0.25:0.8,ring=5:2:0.25:0.8",
     NULL, 0},
    {"sub-grid of larger plate", NULL,
     "grid:12x14:3.5:0.7,ring=4:4:0.25:0.8,ring=4:9:0.25:0.8,ring=7:4:0.25:0.8", 1},
    {"custom 4 rings + 8 dots", NULL, NULL, 0},
};
#define NLAYOUTS (sizeof layouts / sizeof layouts[0])

enum { SC_WHOLE, SC_PARTIAL, SC_CLUTTER, SC_TWO, SC_COUNT };
static const char *const sc_name[SC_COUNT] = {"whole", "partial", "cluttered", "two targets"};

/* ---- Target symmetries (independent of the library) ---------------------------------------- */

#define MAX_SYM 12
typedef struct {
    const rigcal_circle_t *c;
    size_t n;
    size_t nsym;
    int32_t *sym[MAX_SYM]; /* sym[g][k]: the circle that circle k lands on under rotation g */
} syms_t;

static int same_kind(const rigcal_circle_t *a, const rigcal_circle_t *b)
{
    return a->kind == b->kind && fabs(a->radius - b->radius) <= 1e-9 * a->radius &&
           fabs(a->inner_radius - b->inner_radius) <= 1e-9 * a->radius;
}

static void syms_init(syms_t *s, const rigcal_target_t *t)
{
    s->c = rigcal_target_circles(t, &s->n);
    double cx = 0, cy = 0, ext = 0;
    for (size_t k = 0; k < s->n; k++) {
        cx += s->c[k].x / (double)s->n;
        cy += s->c[k].y / (double)s->n;
    }
    for (size_t k = 0; k < s->n; k++)
        ext = fmax(ext, hypot(s->c[k].x - cx, s->c[k].y - cy));
    s->nsym = 0;
    for (int q = 0; q < MAX_SYM; q++) {
        const double a = q * M_PI / 6.0, ca = cos(a), sa = sin(a);
        int32_t *perm = malloc(s->n * sizeof *perm);
        int ok = perm != NULL;
        for (size_t k = 0; k < s->n && ok; k++) {
            const double dx = s->c[k].x - cx, dy = s->c[k].y - cy;
            const double px = cx + ca * dx - sa * dy, py = cy + sa * dx + ca * dy;
            perm[k] = -1;
            for (size_t j = 0; j < s->n; j++)
                if (hypot(s->c[j].x - px, s->c[j].y - py) < 1e-6 * (ext + 1) &&
                    same_kind(&s->c[j], &s->c[k]))
                    perm[k] = (int32_t)j;
            ok = perm[k] >= 0;
        }
        if (!ok) {
            free(perm);
            continue;
        }
        s->sym[s->nsym++] = perm;
    }
}

static void syms_free(syms_t *s)
{
    for (size_t g = 0; g < s->nsym; g++)
        free(s->sym[g]);
}

/* ---- Poses ----------------------------------------------------------------------------------- */

static void mat3_mul(double o[9], const double a[9], const double b[9])
{
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            o[3 * i + j] = 0;
            for (int k = 0; k < 3; k++)
                o[3 * i + j] += a[3 * i + k] * b[3 * k + j];
        }
}

/* The target seen with `tilt` (rad) about a random in-plane axis, random in-plane rotation, the
 * centre of its circles at normalised image offset (ox, oy), at distance z; from its print side. */
static void make_pose(double rt[6], rng_t *rng, const rigcal_target_info_t *info,
                      const double ctr[2], double tilt, double ox, double oy, double z)
{
    double r0[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
    if (info->front_z > 0) {
        r0[4] = -1;
        r0[8] = -1;
    }
    const double spin = uniform(rng, 0, 2 * M_PI), axis = uniform(rng, 0, 2 * M_PI);
    double rz[9], rtilt[9], a[9], r[9];
    const double vz[3] = {0, 0, spin};
    rigcal_rotation_from_rvec(rz, NULL, vz);
    const double vt[3] = {tilt * cos(axis), tilt * sin(axis), 0};
    rigcal_rotation_from_rvec(rtilt, NULL, vt);
    mat3_mul(a, r0, rz);
    mat3_mul(r, rtilt, a);
    rigcal_rvec_from_rotation(rt, r);
    for (int i = 0; i < 3; i++)
        rt[3 + i] = z * (i == 0   ? ox
                         : i == 1 ? oy
                                  : 1) -
                    (r[3 * i] * ctr[0] + r[3 * i + 1] * ctr[1]);
}

/* ---- Image helpers --------------------------------------------------------------------------- */

#define W 800
#define H 600
#define INK 30.0
#define PAPER 220.0

static void compose_min(rigcal_image_t *dst, const rigcal_image_t *src)
{
    for (int32_t y = 0; y < dst->height; y++) {
        uint8_t *d = (uint8_t *)dst->data + (size_t)y * dst->stride_bytes;
        const uint8_t *s = (const uint8_t *)src->data + (size_t)y * src->stride_bytes;
        for (int32_t x = 0; x < dst->width; x++)
            d[x] = s[x] < d[x] ? s[x] : d[x];
    }
}

/* Whether any pixel of `a` within the box is darker than mid grey. */
static int has_ink(const rigcal_image_t *a, int x0, int y0, int x1, int y1)
{
    x0 = x0 < 0 ? 0 : x0;
    y0 = y0 < 0 ? 0 : y0;
    x1 = x1 >= a->width ? a->width - 1 : x1;
    y1 = y1 >= a->height ? a->height - 1 : y1;
    for (int y = y0; y <= y1; y++) {
        const uint8_t *r = (const uint8_t *)a->data + (size_t)y * a->stride_bytes;
        for (int x = x0; x <= x1; x++)
            if (r[x] < (INK + PAPER) / 2)
                return 1;
    }
    return 0;
}

/* Whether the inks of two images overlap (with a margin of `m` px). */
static int inks_overlap(const rigcal_image_t *a, const rigcal_image_t *b, int m)
{
    for (int32_t y = 0; y < a->height; y++) {
        const uint8_t *r = (const uint8_t *)a->data + (size_t)y * a->stride_bytes;
        for (int32_t x = 0; x < a->width; x++)
            if (r[x] < (INK + PAPER) / 2 && has_ink(b, x - m, y - m, x + m, y + m))
                return 1;
    }
    return 0;
}

/* Paints a dark ellipse (a ring when hole > 0: hole radius as a fraction), anti-aliased by 4 x 4
 * samples, where it touches no ink (3 px margin). Returns 1 when painted. */
static int paint_ellipse(rigcal_image_t *im, double cx, double cy, double a, double b, double ang,
                         double hole)
{
    const int x0 = (int)floor(cx - a - 4), x1 = (int)ceil(cx + a + 4);
    const int y0 = (int)floor(cy - a - 4), y1 = (int)ceil(cy + a + 4);
    if (x0 < 0 || y0 < 0 || x1 >= im->width || y1 >= im->height || has_ink(im, x0, y0, x1, y1))
        return 0;
    const double ca = cos(ang), sa = sin(ang);
    for (int y = y0; y <= y1; y++) {
        uint8_t *row = (uint8_t *)im->data + (size_t)y * im->stride_bytes;
        for (int x = x0; x <= x1; x++) {
            int in = 0;
            for (int sy = 0; sy < 4; sy++)
                for (int sx = 0; sx < 4; sx++) {
                    const double u = x - 0.375 + 0.25 * sx - cx, v = y - 0.375 + 0.25 * sy - cy;
                    const double p = (ca * u + sa * v) / a, q = (-sa * u + ca * v) / b;
                    const double d = p * p + q * q;
                    in += d <= 1.0 && d >= hole * hole;
                }
            const double g = row[x] + (INK - row[x]) * in / 16.0;
            row[x] = (uint8_t)(g + 0.5);
        }
    }
    return 1;
}

/* ---- Scoring --------------------------------------------------------------------------------- */

typedef struct {
    size_t scenes, found, partial, not_found, by_convention, points, mislabels, skipped;
} score_t;

/* The truth index of the render target's circle at target position (x, y), or -1. */
static int truth_at(const rigcal_render_truth_point_t *t, size_t n, const double xy[2])
{
    for (size_t k = 0; k < n; k++)
        if (fabs(t[k].target[0] - xy[0]) < 1e-9 && fabs(t[k].target[1] - xy[1]) < 1e-9)
            return (int)k;
    return -1;
}

/* Whether point p is the image of the truth circle `k` of instance `inst`. */
static int point_is(const rigcal_detect_point_t *p, const rigcal_render_truth_point_t *t)
{
    return t->visibility == RIGCAL_RENDER_VISIBLE &&
           hypot(p->centre[0] - t->centre[0], p->centre[1] - t->centre[1]) <= 0.5 * p->axes[1];
}

/* Mislabelled points of one detection: each point must image its circle, all in one instance of
 * the target; with orientation by convention, its circle's image under one symmetry of the
 * target (the same for every point). */
static size_t count_mislabels(const rigcal_detect_point_t *pts, size_t np,
                              const rigcal_detect_result_t *res, const syms_t *sy,
                              rigcal_render_truth_point_t *const truth[2], size_t nt, int ninst)
{
    const rigcal_circle_t *dc = sy->c;
    size_t ndc = sy->n;
    size_t best_bad = np;
    /* symmetry g (0: identity) and instance: the best consistent explanation */
    const size_t ng = res->orientation_by_convention ? sy->nsym : 1;
    for (int inst = 0; inst < ninst; inst++)
        for (size_t g = 0; g < ng; g++) {
            size_t bad = 0;
            for (size_t j = 0; j < np; j++) {
                size_t k = 0;
                while (k < ndc && dc[k].id != pts[j].id)
                    k++;
                if (k == ndc) {
                    bad++;
                    continue;
                }
                const size_t kk = (size_t)sy->sym[g][k];
                const double xy[2] = {dc[kk].x, dc[kk].y};
                const int ti = truth_at(truth[inst], nt, xy);
                if (ti < 0 || !point_is(&pts[j], &truth[inst][ti]))
                    bad++;
            }
            if (bad < best_bad)
                best_bad = bad;
        }
    return best_bad;
}

/* ---- One scene ------------------------------------------------------------------------------- */

typedef struct {
    rigcal_target_t *det_target, *render_target;
    rigcal_circle_t *cont; /* lattice sites one step beyond the target */
    size_t ncont;
    rigcal_target_info_t info;
    double ctr[2];  /* centre of the detector target's circles, mm */
    double r_reg;   /* regular radius, mm */
    double extent;  /* largest distance of a circle centre from ctr, mm */
    double step[2]; /* a nearest-neighbour lattice vector (0 when none) */
    syms_t sy;
} lay_t;

static int all_visible_sub(const lay_t *L, const rigcal_render_truth_point_t *t, size_t nt)
{
    for (size_t k = 0; k < L->sy.n; k++) {
        const double xy[2] = {L->sy.c[k].x, L->sy.c[k].y};
        const int ti = truth_at(t, nt, xy);
        if (ti < 0 || t[ti].visibility != RIGCAL_RENDER_VISIBLE)
            return 0;
        /* clear of the border band the detector excludes */
        const double m = 8.0;
        if (t[ti].centre[0] < m || t[ti].centre[1] < m || t[ti].centre[0] > W - 1 - m ||
            t[ti].centre[1] > H - 1 - m)
            return 0;
    }
    return 1;
}

static size_t count_visible_sub(const lay_t *L, const rigcal_render_truth_point_t *t, size_t nt,
                                size_t *n_cut)
{
    size_t v = 0;
    *n_cut = 0;
    for (size_t k = 0; k < L->sy.n; k++) {
        const double xy[2] = {L->sy.c[k].x, L->sy.c[k].y};
        const int ti = truth_at(t, nt, xy);
        if (ti >= 0 && t[ti].visibility == RIGCAL_RENDER_VISIBLE)
            v++;
        else
            (*n_cut)++;
    }
    return v;
}

static int lay_init(lay_t *L, const layout_t *lo)
{
    memset(L, 0, sizeof *L);
    rigcal_target_error_t err;
    rigcal_status_t st;
    if (lo->continued) {
        char *text = continued_text();
        st = text ? rigcal_target_parse(&L->det_target, &err, text, strlen(text))
                  : RIGCAL_STATUS_NOMEM;
        free(text);
    } else if (lo->spec) {
        st = rigcal_target_from_spec(&L->det_target, &err, lo->spec);
    } else {
        st = rigcal_target_parse(&L->det_target, &err, custom_text, strlen(custom_text));
    }
    if (st != RIGCAL_STATUS_OK) {
        fprintf(stderr, "soak_identify: %s: %s\n", lo->name, err.message);
        return -1;
    }
    if (lo->render_spec) {
        if (rigcal_target_from_spec(&L->render_target, &err, lo->render_spec) != RIGCAL_STATUS_OK) {
            fprintf(stderr, "soak_identify: %s: %s\n", lo->name, err.message);
            return -1;
        }
    }
    rigcal_target_get_info(&L->info, L->det_target);
    syms_init(&L->sy, L->det_target);
    for (size_t k = 0; k < L->sy.n; k++) {
        L->ctr[0] += L->sy.c[k].x / (double)L->sy.n;
        L->ctr[1] += L->sy.c[k].y / (double)L->sy.n;
    }
    double best = INFINITY;
    for (size_t k = 0; k < L->sy.n; k++) {
        L->extent = fmax(L->extent, hypot(L->sy.c[k].x - L->ctr[0], L->sy.c[k].y - L->ctr[1]));
        for (size_t j = k + 1; j < L->sy.n; j++) {
            const double dx = L->sy.c[j].x - L->sy.c[k].x, dy = L->sy.c[j].y - L->sy.c[k].y;
            if (hypot(dx, dy) < best) {
                best = hypot(dx, dy);
                L->step[0] = dx;
                L->step[1] = dy;
            }
        }
    }
    L->r_reg = L->info.radius;
    /* lattice-continuation clutter: the target shifted by one lattice step, where no circle is
     * (only for layouts whose circles are a lattice) */
    if (L->info.layout != RIGCAL_TARGET_CUSTOM && L->info.layout != RIGCAL_TARGET_CUMCM2008) {
        rigcal_circle_t *c = malloc(L->sy.n * sizeof *c);
        size_t n = 0;
        for (size_t k = 0; c && k < L->sy.n; k++) {
            const double x = L->sy.c[k].x + L->step[0], y = L->sy.c[k].y + L->step[1];
            int taken = 0;
            for (size_t j = 0; j < L->sy.n && !taken; j++)
                taken = hypot(L->sy.c[j].x - x, L->sy.c[j].y - y) < 1e-6 * best;
            if (taken)
                continue;
            memset(&c[n], 0, sizeof c[n]);
            c[n].id = (int32_t)n;
            c[n].x = x;
            c[n].y = y;
            c[n].radius = L->r_reg;
            c[n].kind = RIGCAL_CIRCLE_DOT;
            c[n].row = c[n].col = -1;
            n++;
        }
        L->cont = c;
        L->ncont = n;
    }
    return 0;
}

static void lay_free(lay_t *L)
{
    syms_free(&L->sy);
    rigcal_target_destroy(L->det_target);
    rigcal_target_destroy(L->render_target);
    free(L->cont);
}

typedef struct {
    rigcal_image_t img, layer;
    rigcal_render_truth_point_t *truth[2];
    size_t nt;
    rigcal_detect_point_t *pts;
    rigcal_detector_t *det;
    rigcal_camera_t cam;
    /* --lens: the camera given to the detector, the true one with k1 off by up to 10 % and the
     * focal length by up to 1 % (as a first fit would be) */
    rigcal_camera_t det_cam;
} work_t;

/* --lens K1: scenes through a lens of k1 = K1 (k2 = -0.37 K1, wide angle: f 400-800 px) and
 * detection given an approximate camera; 0: pinhole scenes, detection without a camera. */
static double lens_k1 = 0;

static void photometry(rigcal_render_params_t *rp, rng_t *rng)
{
    rigcal_render_params_init(rp);
    rp->black = INK;
    rp->white = PAPER;
    rp->background = PAPER; /* no plate edge: layers compose by their minimum */
    rp->blur = uniform(rng, 0.5, 1.5);
    rp->noise = uniform(rng, 1, 3);
    rp->vignetting = uniform(rng, 0, 0.3);
    rp->gradient = uniform(rng, -0.3, 0.3);
    rp->gradient_angle = uniform(rng, 0, 2 * M_PI);
    rp->seed = (uint64_t)(urand(rng) * 1e15) + 1;
}

/* Renders a scene of class `sc` into w->img with truth in w->truth; returns the number of target
 * instances (0: no usable pose found). */
static int make_scene(work_t *w, rng_t *rng, const lay_t *L, int sc)
{
    const rigcal_target_t *rtar = L->render_target ? L->render_target : L->det_target;
    rigcal_camera_init(&w->cam, lens_k1 != 0 ? RIGCAL_MODEL_BROWN5 : RIGCAL_MODEL_PINHOLE, W, H,
                       1, 1, (W - 1) / 2.0, (H - 1) / 2.0);
    const double f = lens_k1 != 0 ? uniform(rng, 400, 800) : uniform(rng, 800, 1600);
    w->cam.fx = w->cam.fy = f;
    if (lens_k1 != 0) {
        w->cam.dist[0] = lens_k1;
        w->cam.dist[1] = -0.37 * lens_k1;
        w->det_cam = w->cam;
        w->det_cam.dist[0] *= 1 + uniform(rng, -0.1, 0.1);
        w->det_cam.fx = w->det_cam.fy = f * (1 + uniform(rng, -0.01, 0.01));
    }
    rigcal_render_params_t rp;
    photometry(&rp, rng);
    const int ninst = sc == SC_TWO ? 2 : 1;
    double r_px = exp(uniform(rng, log(4.0), log(ninst == 2 ? 15.0 : 30.0)));
    const double tilt = uniform(rng, 0, 70) * M_PI / 180;
    for (int inst = 0; inst < ninst; inst++) {
        int ok = 0;
        double rt[6];
        for (int attempt = 0; attempt < 60 && !ok; attempt++) {
            double ox, oy;
            if (sc == SC_PARTIAL) {
                ox = uniform(rng, -0.7, 0.7) * W / f;
                oy = uniform(rng, -0.7, 0.7) * H / f;
            } else if (sc == SC_TWO) {
                ox = (inst ? 0.25 : -0.25) * W / f + uniform(rng, -0.05, 0.05) * W / f;
                oy = uniform(rng, -0.15, 0.15) * H / f;
            } else {
                ox = uniform(rng, -0.2, 0.2) * W / f;
                oy = uniform(rng, -0.2, 0.2) * H / f;
            }
            const double z = f * L->r_reg / r_px;
            make_pose(rt, rng, &L->info, L->ctr, tilt, ox, oy, z);
            size_t cnt = 0;
            if (rigcal_render_truth(w->truth[inst], w->nt, &cnt, &w->cam, rt, rtar) !=
                RIGCAL_STATUS_OK)
                continue;
            size_t cut = 0;
            const size_t vis = count_visible_sub(L, w->truth[inst], w->nt, &cut);
            if (sc == SC_PARTIAL)
                ok = vis >= 4 && cut > 0;
            else
                ok = all_visible_sub(L, w->truth[inst], w->nt);
            if (!ok)
                r_px = fmax(3.0, r_px * 0.9);
        }
        if (!ok)
            return 0;
        rigcal_image_t *dst = inst == 0 ? &w->img : &w->layer;
        if (inst == 1)
            rp.seed += 1;
        if (rigcal_render(dst, &rp, &w->cam, rt, rtar) != RIGCAL_STATUS_OK)
            return 0;
        if (inst == 1) {
            if (inks_overlap(&w->img, &w->layer, 3))
                return 0;
            compose_min(&w->img, &w->layer);
        }
        if (sc == SC_CLUTTER && L->ncont > 0 && urand(rng) < 0.5) {
            /* dots on the lattice's continuation: a run of the next row or column */
            const size_t a = (size_t)(urand(rng) * (double)L->ncont);
            const size_t b = a + 1 + (size_t)(urand(rng) * (double)(L->ncont - a));
            rigcal_target_t *ct = NULL;
            if (rigcal_target_create(&ct, NULL, L->cont + a, b - a, "continuation") ==
                RIGCAL_STATUS_OK) {
                rigcal_render_params_t rc = rp;
                rc.seed += 7;
                if (rigcal_render(&w->layer, &rc, &w->cam, rt, ct) == RIGCAL_STATUS_OK)
                    compose_min(&w->img, &w->layer);
                rigcal_target_destroy(ct);
            }
        }
    }
    if (sc == SC_CLUTTER) {
        const int n = (int)uniform(rng, 5, 40);
        for (int q = 0, tries = 0; q < n && tries < 400; tries++) {
            double a = urand(rng) < 0.4 ? r_px * uniform(rng, 0.8, 1.25)
                                        : exp(uniform(rng, log(3.0), log(60.0)));
            const double b = a * uniform(rng, 0.3, 1.0);
            const double hole = urand(rng) < 0.15 ? uniform(rng, 0.2, 0.7) : 0.0;
            q += paint_ellipse(&w->img, uniform(rng, 0, W), uniform(rng, 0, H), a, b,
                               uniform(rng, 0, M_PI), hole);
        }
    }
    return ninst;
}

int main(int argc, char **argv)
{
    size_t total = 10000, l0 = 0, l1 = NLAYOUTS - 1;
    int verbose = 0;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--quick"))
            total = 4 * NLAYOUTS * 2;
        else if (!strcmp(argv[i], "--scenes") && i + 1 < argc)
            total = (size_t)strtoul(argv[++i], NULL, 10);
        else if (!strcmp(argv[i], "-v"))
            verbose = 1;
        else if (!strcmp(argv[i], "--lens") && i + 1 < argc)
            lens_k1 = strtod(argv[++i], NULL);
        else if (!strcmp(argv[i], "--layouts") && i + 1 < argc &&
                 sscanf(argv[i + 1], "%zu-%zu", &l0, &l1) == 2 && l0 <= l1 && l1 < NLAYOUTS)
            i++;
        else {
            fprintf(stderr,
                    "usage: soak_identify [--quick | --scenes N] [--layouts A-B] [--lens K1] "
                    "[-v]\n"
                    "  renders N random scenes (default 10000) spread evenly over %zu "
                    "layouts x %d classes,\n"
                    "  detects each and checks every identified circle against the "
                    "renderer's truth\n"
                    "  --lens K1  through a lens of k1 = K1 (k2 = -0.37 K1, f 400-800 px), "
                    "detected\n"
                    "             with a camera whose k1 is off by up to 10 %% and f by 1 %% "
                    "(identification\n"
                    "             through the lens)\n",
                    NLAYOUTS, SC_COUNT);
            return 2;
        }
    }
    const size_t per = (total + NLAYOUTS * SC_COUNT - 1) / (NLAYOUTS * SC_COUNT);
    printf("soak_identify: %zu scenes per layout and class (%zu in all), %dx%d, radius 4-30 px "
           "(two targets 4-15), tilt 0-70 deg, blur 0.5-1.5, noise 1-3",
           per, per * NLAYOUTS * SC_COUNT, W, H);
    if (lens_k1 != 0)
        printf(", lens k1 %g k2 %g (f 400-800 px), detected with the camera off by up to 10 %% in "
               "k1 and 1 %% in f",
               lens_k1, -0.37 * lens_k1);
    printf("\n");
    score_t tot[SC_COUNT];
    memset(tot, 0, sizeof tot);
    int rc = 0;
    for (size_t li = l0; li <= l1; li++) {
        lay_t L;
        if (lay_init(&L, &layouts[li]) != 0)
            return 1;
        work_t w;
        memset(&w, 0, sizeof w);
        const rigcal_target_t *rtar = L.render_target ? L.render_target : L.det_target;
        rigcal_target_circles(rtar, &w.nt);
        w.truth[0] = calloc(w.nt, sizeof *w.truth[0]);
        w.truth[1] = calloc(w.nt, sizeof *w.truth[1]);
        w.pts = calloc(L.sy.n, sizeof *w.pts);
        rigcal_image_alloc(&w.img, W, H, RIGCAL_IMAGE_GREY8);
        rigcal_image_alloc(&w.layer, W, H, RIGCAL_IMAGE_GREY8);
        if (rigcal_detector_create(&w.det, L.det_target, NULL) != RIGCAL_STATUS_OK) {
            fprintf(stderr, "soak_identify: detector for %s failed\n", layouts[li].name);
            return 1;
        }
        score_t s[SC_COUNT];
        memset(s, 0, sizeof s);
        rng_t rng = {0x5eed0000u + li};
        for (int sc = 0; sc < SC_COUNT; sc++) {
            /* `per` scenes of the class: a random pose that gives no usable scene is drawn
             * again (at most 20 times per scene) */
            for (size_t q = 0; s[sc].scenes < per && s[sc].skipped < 20 * per; q++) {
                const int ninst = make_scene(&w, &rng, &L, sc);
                if (!ninst) {
                    s[sc].skipped++;
                    continue;
                }
                rigcal_detect_result_t res;
                rigcal_status_t st = rigcal_detect(w.pts, L.sy.n, &res, w.det, &w.img,
                                                  lens_k1 != 0 ? &w.det_cam : NULL, NULL);
                s[sc].scenes++;
                if (st != RIGCAL_STATUS_OK) {
                    fprintf(stderr, "soak_identify: %s: rigcal_detect: %s\n", layouts[li].name,
                            rigcal_strerror(st));
                    rc = 1;
                    continue;
                }
                s[sc].found += res.outcome == RIGCAL_DETECT_FOUND;
                s[sc].partial += res.outcome == RIGCAL_DETECT_PARTIAL;
                s[sc].not_found += res.outcome == RIGCAL_DETECT_NOT_FOUND;
                s[sc].by_convention += res.orientation_by_convention != 0;
                s[sc].points += res.n_points;
                const size_t bad =
                    count_mislabels(w.pts, res.n_points, &res, &L.sy, w.truth, w.nt, ninst);
                s[sc].mislabels += bad;
                if (bad) {
                    printf("  MISLABEL %s, %s scene %zu: %zu of %zu points (%s)\n",
                           layouts[li].name, sc_name[sc], q, bad, res.n_points, res.reason);
                    for (size_t j = 0; verbose && j < res.n_points; j++) {
                        size_t nk = 0;
                        double nd = INFINITY;
                        for (size_t k = 0; k < w.nt; k++) {
                            const double dd = hypot(w.pts[j].centre[0] - w.truth[0][k].centre[0],
                                                    w.pts[j].centre[1] - w.truth[0][k].centre[1]);
                            if (dd < nd) {
                                nd = dd;
                                nk = k;
                            }
                        }
                        printf("    id %d target (%g, %g) at (%.1f, %.1f): nearest truth id %d "
                               "(%g, %g) %.1f px\n",
                               w.pts[j].id, w.pts[j].target[0], w.pts[j].target[1],
                               w.pts[j].centre[0], w.pts[j].centre[1], w.truth[0][nk].id,
                               w.truth[0][nk].target[0], w.truth[0][nk].target[1], nd);
                    }
                    char path[128];
                    snprintf(path, sizeof path, "soak_mislabel_%zu_%d_%zu.pgm", li, sc, q);
                    FILE *fp = fopen(path, "wb");
                    if (fp) {
                        fprintf(fp, "P5\n%d %d\n255\n", W, H);
                        for (int y = 0; y < H; y++)
                            fwrite((const uint8_t *)w.img.data + (size_t)y * w.img.stride_bytes, 1,
                                   W, fp);
                        fclose(fp);
                    }
                } else if (verbose && sc != SC_TWO && res.outcome != RIGCAL_DETECT_FOUND) {
                    printf("  (%s %s scene %zu: %s)\n", layouts[li].name, sc_name[sc], q,
                           res.reason);
                }
            }
            printf("  %-26s %-11s scenes %4zu: found %4zu, partial %4zu, not found %4zu, by "
                   "convention %4zu, points %6zu, mislabels %zu\n",
                   layouts[li].name, sc_name[sc], s[sc].scenes, s[sc].found, s[sc].partial,
                   s[sc].not_found, s[sc].by_convention, s[sc].points, s[sc].mislabels);
            fflush(stdout);
            tot[sc].scenes += s[sc].scenes;
            tot[sc].found += s[sc].found;
            tot[sc].partial += s[sc].partial;
            tot[sc].not_found += s[sc].not_found;
            tot[sc].points += s[sc].points;
            tot[sc].mislabels += s[sc].mislabels;
            tot[sc].skipped += s[sc].skipped;
        }
        rigcal_detector_destroy(w.det);
        rigcal_image_free(&w.img);
        rigcal_image_free(&w.layer);
        free(w.truth[0]);
        free(w.truth[1]);
        free(w.pts);
        lay_free(&L);
    }
    size_t scenes = 0, bad = 0;
    printf("totals:\n");
    for (int sc = 0; sc < SC_COUNT; sc++) {
        printf("  %-11s scenes %5zu (%zu poses redrawn): found %5zu (%.1f%%), partial %5zu, not "
               "found %5zu, points %7zu, mislabels %zu\n",
               sc_name[sc], tot[sc].scenes, tot[sc].skipped, tot[sc].found,
               100.0 * (double)tot[sc].found / (double)(tot[sc].scenes ? tot[sc].scenes : 1),
               tot[sc].partial, tot[sc].not_found, tot[sc].points, tot[sc].mislabels);
        scenes += tot[sc].scenes;
        bad += tot[sc].mislabels;
    }
    printf("all: %zu scenes, %zu mislabelled circles\n", scenes, bad);
    return rc || bad ? 1 : 0;
}
