/* SPDX-License-Identifier: MIT */
/* Identification: which blob images which target circle (lattice growth, point-set matching). */
#include "rigcal/detect.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "identify_geom.h"

/* ---- Tolerances ------------------------------------------------------------------------------
 * A blob "matches" a predicted circle image when its shape agrees with the prediction: the
 * linear size within SIZE_TOL, the shape up to scale within ANISO_TOL (sqrt of the eigenvalue
 * ratio of E_pred^-1 E_blob). Marker classes must differ by more than twice SIZE_TOL in radius,
 * or by kind, to be told apart. */
#define SIZE_TOL 0.18
#define ANISO_TOL 1.30
/* A lens that compresses the view towards its rim (a fisheye) changes the circles' images faster
 * than any local homography predicts. The second, relaxed pass for targets of one circle kind
 * (nothing to tell apart by shape) takes shapes as loosely as the point-set matcher's first guess
 * (loose_shape) and leaves the decision to a global check (radial_consistent). */
#define LOOSE_SIZE_MIN 0.5
#define LOOSE_SIZE_MAX 2.0
#define LOOSE_ANISO 2.2
#define RING_RATIO_TOL 0.12
/* Printed dots may image smaller or larger than their nominal size relative to the pitch (ink
 * spread, the threshold's mid level, blur): on targets whose dots have one size (rings apart), a
 * lattice patch measures its own scale from its seed, within these bounds. */
#define INK_MIN 0.75
#define INK_MAX 1.33
#define MAX_CLASSES 8
#define MIN_LATTICE_PATCH 6
#define MIN_AXIS_RATIO 0.12 /* blobs thinner than this (minor / major) are ignored */
/* Final check of point-set labellings: ellipse centre within FINAL_TOL of its radius of the
 * centre the fitted homography predicts (at least FINAL_TOL_PX). */
#define FINAL_TOL 0.1
#define FINAL_TOL_PX 1.5
/* Generic matcher bounds: candidate 4-tuples examined and homographies verified. */
#define MAX_QUAD_TESTS 200000
#define MAX_QUAD_VERIFY 20000
/* Most blobs one neighbourhood query may return; beyond it the neighbourhood is refused (when a
 * unique match is needed) or truncated (when it only proposes candidates). */
#define QUERY_CAP 256

/* ---- Working memory -------------------------------------------------------------------------
 * Every buffer of one call comes from the workspace: a list of chunks used as a stack (a mark
 * and a release around scratch of loops). A call that needed more than the first chunk leaves
 * several; the next call replaces them by one chunk of their total size first, so once calls of
 * a similar scene have run, a call allocates nothing. */

typedef struct ichunk {
    struct ichunk *next;
    size_t cap, used; /* bytes of data after the header */
} ichunk_t;

#define CHUNK_ALIGN 16
#define CHUNK_HEADER ((sizeof(ichunk_t) + CHUNK_ALIGN - 1) / CHUNK_ALIGN * CHUNK_ALIGN)
#define CHUNK_MIN 65536

struct rigcal_identify_workspace {
    ichunk_t *head, *cur;
};

typedef struct {
    ichunk_t *chunk;
    size_t used;
} imark_t;

static void ws_free_chunks(rigcal_identify_workspace_t *ws)
{
    for (ichunk_t *c = ws->head, *n; c; c = n) {
        n = c->next;
        free(c);
    }
    ws->head = ws->cur = NULL;
}

static ichunk_t *chunk_new(size_t cap)
{
    if (cap > SIZE_MAX - CHUNK_HEADER)
        return NULL;
    ichunk_t *c = malloc(CHUNK_HEADER + cap);
    if (c) {
        c->next = NULL;
        c->cap = cap;
        c->used = 0;
    }
    return c;
}

/* Starts a call: one chunk holding everything the last call used, nothing in use. */
static void ws_begin(rigcal_identify_workspace_t *ws)
{
    if (ws->head && ws->head->next) {
        size_t total = 0;
        for (ichunk_t *c = ws->head; c; c = c->next)
            total = total > SIZE_MAX - c->cap ? SIZE_MAX : total + c->cap;
        ws_free_chunks(ws);
        ws->head = chunk_new(total); /* NULL: the call allocates as it goes */
    }
    ws->cur = ws->head;
    if (ws->head)
        ws->head->used = 0;
}

/* `size` bytes aligned to CHUNK_ALIGN, valid until released or the call ends; NULL when out of
 * memory. */
static void *ws_alloc(rigcal_identify_workspace_t *ws, size_t size)
{
    if (size > SIZE_MAX - 2 * CHUNK_ALIGN)
        return NULL;
    size = (size + CHUNK_ALIGN - 1) / CHUNK_ALIGN * CHUNK_ALIGN;
    ichunk_t *c = ws->cur;
    if (c && c->cap - c->used >= size) {
        void *p = (unsigned char *)c + CHUNK_HEADER + c->used;
        c->used += size;
        return p;
    }
    /* the next chunk when it is large enough (left from before a release), else a new one */
    ichunk_t *n = c ? c->next : ws->head;
    if (!n || n->cap < size) {
        size_t cap = c && c->cap > SIZE_MAX / 4 ? SIZE_MAX / 2 : c ? 2 * c->cap : CHUNK_MIN;
        ichunk_t *m = chunk_new(cap > size ? cap : size);
        if (!m)
            return NULL;
        m->next = n;
        if (c)
            c->next = m;
        else
            ws->head = m;
        n = m;
    }
    n->used = 0;
    ws->cur = n;
    return ws_alloc(ws, size);
}

static void *ws_calloc(rigcal_identify_workspace_t *ws, size_t count, size_t size)
{
    if (size && count > SIZE_MAX / size)
        return NULL;
    void *p = ws_alloc(ws, count * size);
    if (p)
        memset(p, 0, count * size);
    return p;
}

static imark_t ws_mark(const rigcal_identify_workspace_t *ws)
{
    imark_t m = {ws->cur, ws->cur ? ws->cur->used : 0};
    return m;
}

/* Frees everything allocated since `m` (keeping the chunks for reuse). */
static void ws_release(rigcal_identify_workspace_t *ws, imark_t m)
{
    ws->cur = m.chunk ? m.chunk : ws->head;
    if (ws->cur)
        ws->cur->used = m.chunk ? m.used : 0;
}

rigcal_status_t rigcal_identify_workspace_create(rigcal_identify_workspace_t **out)
{
    if (!out)
        return RIGCAL_STATUS_INVAL;
    *out = calloc(1, sizeof **out);
    return *out ? RIGCAL_STATUS_OK : RIGCAL_STATUS_NOMEM;
}

void rigcal_identify_workspace_destroy(rigcal_identify_workspace_t *ws)
{
    if (!ws)
        return;
    ws_free_chunks(ws);
    free(ws);
}

/* ---- Blobs and circle classes ------------------------------------------------------------ */

typedef struct {
    int ok;
    double c[2]; /* ellipse centre */
    double e[3]; /* ellipse shape matrix: E = R diag(a^2, b^2) R^T */
    double m[3]; /* E^-1 */
    double a;    /* major semi-axis */
    double s;    /* sqrt(a b) */
    int ring;
    double inner;
} iblob_t;

typedef struct {
    int ring;
    double radius;
    double inner_ratio;
} iclass_t;

typedef struct {
    const rigcal_circle_t *circles;
    size_t nc;
    rigcal_target_info_t info;
    double max_err;
    int convention; /* params->symmetric_convention */
    int continues;  /* info.lattice_continues: regular blobs off the target are the plate's */
    int one_size;   /* no two dot classes differ in radius: a patch may measure its ink scale */
    /* per class: a ring that, its hole lost (blur, size), images like a regular dot */
    int hides_as_regular[MAX_CLASSES];
    const rigcal_log_t *log;
    rigcal_identify_workspace_t *ws;
    const iblob_t *b;
    size_t nb;
    int sign; /* required sign of det d(image)/d(target) for a mirror-free view */
    int relaxed; /* the relaxed pass (LOOSE_*): shapes loosely, whole target, radial_consistent */
    iclass_t cls[MAX_CLASSES];
    int ncls;
    int *circle_cls;
    int reg_cls;
    double r_reg;
    /* uniform grid over blob centres */
    double gx0, gy0, gcell;
    int gw, gh;
    size_t *gstart, *gitems;
} ictx_t;

static void prep_blob(iblob_t *o, const rigcal_blob_t *b)
{
    memset(o, 0, sizeof *o);
    double a = b->axes[0], bb = b->axes[1], t = b->angle;
    if (!isfinite(b->ellipse[0]) || !isfinite(b->ellipse[1]) || !isfinite(a) || !isfinite(bb) ||
        !isfinite(t) || !(a > 0.0) || !(bb > 0.0) || a > 1e7 || bb > 1e7 ||
        fabs(b->ellipse[0]) > 1e8 || fabs(b->ellipse[1]) > 1e8)
        return;
    if (bb > a) {
        double s = a;
        a = bb;
        bb = s;
        t += 0.5 * M_PI;
    }
    /* beyond about 83 degrees of viewing angle the shape says little and the lattice is nearly
     * degenerate (the detector's own default stops at 0.2) */
    if (bb < MIN_AXIS_RATIO * a)
        return;
    double ct = cos(t), st = sin(t);
    o->c[0] = b->ellipse[0];
    o->c[1] = b->ellipse[1];
    o->e[0] = a * a * ct * ct + bb * bb * st * st;
    o->e[1] = (a * a - bb * bb) * ct * st;
    o->e[2] = a * a * st * st + bb * bb * ct * ct;
    o->m[0] = ct * ct / (a * a) + st * st / (bb * bb);
    o->m[1] = (1.0 / (a * a) - 1.0 / (bb * bb)) * ct * st;
    o->m[2] = st * st / (a * a) + ct * ct / (bb * bb);
    o->a = a;
    o->s = sqrt(a * bb);
    o->ring = b->ring != 0;
    o->inner = isfinite(b->inner_ratio) ? b->inner_ratio : 0.0;
    o->ok = 1;
}

/* Distinct circle kinds of the target (ring or not, radius, hole ratio); the regular class is the
 * one of the non-marker circles (the most common one if all are markers). */
static int build_classes(ictx_t *x)
{
    size_t count[MAX_CLASSES] = {0}, regular[MAX_CLASSES] = {0};
    x->ncls = 0;
    for (size_t k = 0; k < x->nc; k++) {
        const rigcal_circle_t *c = &x->circles[k];
        int ring = c->kind == RIGCAL_CIRCLE_RING;
        double ir = ring ? c->inner_radius / c->radius : 0.0;
        int found = -1;
        for (int q = 0; q < x->ncls; q++)
            if (x->cls[q].ring == ring && fabs(x->cls[q].radius / c->radius - 1.0) < 0.02 &&
                fabs(x->cls[q].inner_ratio - ir) < 0.02)
                found = q;
        if (found < 0) {
            if (x->ncls == MAX_CLASSES)
                return -1;
            found = x->ncls++;
            x->cls[found].ring = ring;
            x->cls[found].radius = c->radius;
            x->cls[found].inner_ratio = ir;
        }
        x->circle_cls[k] = found;
        count[found]++;
        if (!c->marker)
            regular[found]++;
    }
    int best = 0;
    for (int q = 1; q < x->ncls; q++)
        if (regular[q] > regular[best] || (regular[q] == regular[best] && count[q] > count[best]))
            best = q;
    x->reg_cls = best;
    x->r_reg = x->cls[best].radius;
    x->one_size = 1;
    for (int a = 0; a < x->ncls; a++) {
        if (!x->cls[a].ring && fabs(x->cls[a].radius / x->r_reg - 1.0) > 0.02)
            x->one_size = 0;
        /* twice the size tolerance: the patch's ink scale is itself measured */
        x->hides_as_regular[a] = x->cls[a].ring && !x->cls[x->reg_cls].ring &&
                                 fabs(x->cls[a].radius / x->r_reg - 1.0) < 2.0 * SIZE_TOL;
    }
    /* classes the blob tests cannot tell apart */
    for (int a = 0; a < x->ncls; a++)
        for (int b = a + 1; b < x->ncls; b++) {
            const iclass_t *p = &x->cls[a], *q = &x->cls[b];
            double ratio = fmax(p->radius, q->radius) / fmin(p->radius, q->radius);
            if (p->ring == q->ring && ratio < 1.0 + 2.0 * SIZE_TOL + 0.02 &&
                (!p->ring || fabs(p->inner_ratio - q->inner_ratio) < 2.0 * RING_RATIO_TOL + 0.02))
                return -2;
        }
    return 0;
}

/* The class of blob `bi` given the predicted image shape `e_reg` of a regular circle there and
 * the patch's ink scale, or -1 when it matches none or more than one. */
static int blob_class(const ictx_t *x, size_t bi, const double e_reg[3], double ink)
{
    const iblob_t *b = &x->b[bi];
    double size, aniso;
    if (ig_shape_compare(&size, &aniso, e_reg, b->e) ||
        aniso > (x->relaxed ? LOOSE_ANISO : ANISO_TOL))
        return -1;
    if (x->relaxed) {
        /* one circle kind, a plain dot (the relaxed pass runs only then) */
        double ratio = size / ink;
        return !b->ring && ratio > LOOSE_SIZE_MIN && ratio < LOOSE_SIZE_MAX ? 0 : -1;
    }
    int found = -1;
    for (int q = 0; q < x->ncls; q++) {
        const iclass_t *c = &x->cls[q];
        if (c->ring != b->ring)
            continue;
        if (c->ring && fabs(b->inner - c->inner_ratio) > RING_RATIO_TOL)
            continue;
        if (fabs(size / (ink * c->radius / x->r_reg) - 1.0) > SIZE_TOL)
            continue;
        if (found >= 0)
            return -1;
        found = q;
    }
    return found;
}

/* ---- Spatial grid over blob centres -------------------------------------------------------- */

static int grid_build(ictx_t *x)
{
    double x0 = INFINITY, y0 = INFINITY, x1 = -INFINITY, y1 = -INFINITY;
    size_t n = 0;
    for (size_t k = 0; k < x->nb; k++) {
        if (!x->b[k].ok)
            continue;
        x0 = fmin(x0, x->b[k].c[0]);
        y0 = fmin(y0, x->b[k].c[1]);
        x1 = fmax(x1, x->b[k].c[0]);
        y1 = fmax(y1, x->b[k].c[1]);
        n++;
    }
    if (n == 0) {
        x0 = y0 = 0.0;
        x1 = y1 = 1.0;
    }
    double w = fmax(x1 - x0, 1.0), h = fmax(y1 - y0, 1.0);
    double cell = sqrt(w * h / (double)(n > 0 ? n : 1));
    cell = fmax(cell, fmax(w, h) / 1024.0);
    x->gx0 = x0;
    x->gy0 = y0;
    x->gcell = cell;
    x->gw = (int)(w / cell) + 1;
    x->gh = (int)(h / cell) + 1;
    size_t ncell = (size_t)x->gw * (size_t)x->gh;
    x->gstart = ws_calloc(x->ws, ncell + 1, sizeof *x->gstart);
    x->gitems = ws_alloc(x->ws, (n > 0 ? n : 1) * sizeof *x->gitems);
    if (!x->gstart || !x->gitems)
        return -1;
    for (size_t k = 0; k < x->nb; k++) {
        if (!x->b[k].ok)
            continue;
        int gx = (int)((x->b[k].c[0] - x0) / cell), gy = (int)((x->b[k].c[1] - y0) / cell);
        x->gstart[(size_t)gy * (size_t)x->gw + (size_t)gx + 1]++;
    }
    for (size_t c = 0; c < ncell; c++)
        x->gstart[c + 1] += x->gstart[c];
    imark_t mark = ws_mark(x->ws);
    size_t *fill = ws_calloc(x->ws, ncell, sizeof *fill);
    if (!fill)
        return -1;
    for (size_t k = 0; k < x->nb; k++) {
        if (!x->b[k].ok)
            continue;
        int gx = (int)((x->b[k].c[0] - x0) / cell), gy = (int)((x->b[k].c[1] - y0) / cell);
        size_t c = (size_t)gy * (size_t)x->gw + (size_t)gx;
        x->gitems[x->gstart[c] + fill[c]++] = k;
    }
    ws_release(x->ws, mark);
    return 0;
}

/* Blobs whose centre lies within `radius` of `p`: up to `cap` indices into `out`; returns the
 * number found (which may exceed `cap`: then only `cap` were stored). */
static size_t grid_query(const ictx_t *x, const double p[2], double radius, size_t *out, size_t cap)
{
    if (!(radius > 0.0) || !isfinite(p[0]) || !isfinite(p[1]))
        return 0;
    double fx0 = (p[0] - radius - x->gx0) / x->gcell, fx1 = (p[0] + radius - x->gx0) / x->gcell;
    double fy0 = (p[1] - radius - x->gy0) / x->gcell, fy1 = (p[1] + radius - x->gy0) / x->gcell;
    if (fx1 < 0.0 || fy1 < 0.0 || fx0 >= x->gw || fy0 >= x->gh)
        return 0;
    int gx0 = fx0 < 0.0 ? 0 : (int)fx0, gy0 = fy0 < 0.0 ? 0 : (int)fy0;
    int gx1 = fx1 >= x->gw ? x->gw - 1 : (int)fx1, gy1 = fy1 >= x->gh ? x->gh - 1 : (int)fy1;
    size_t n = 0;
    double r2 = radius * radius;
    for (int gy = gy0; gy <= gy1; gy++)
        for (int gx = gx0; gx <= gx1; gx++) {
            size_t c = (size_t)gy * (size_t)x->gw + (size_t)gx;
            for (size_t q = x->gstart[c]; q < x->gstart[c + 1]; q++) {
                size_t k = x->gitems[q];
                double dx = x->b[k].c[0] - p[0], dy = x->b[k].c[1] - p[1];
                if (dx * dx + dy * dy <= r2) {
                    if (n < cap)
                        out[n] = k;
                    n++;
                }
            }
        }
    return n;
}

/* ---- Lattice targets ------------------------------------------------------------------------
 * A target is a lattice target when every circle centre is an integer combination of a reduced
 * basis (s1, s2) taken from its shortest distinct difference vectors. Grids, asymmetric and
 * hexagonal grids are; so are plates such as DICe's (dots with ring markers on lattice sites) or
 * ROS-Industrial's (one big dot replacing a lattice dot). */

#define MAX_OFFS 12
#define MAX_ROTS 12

typedef struct {
    double s[4];  /* s1 = (s[0], s[2]), s2 = (s[1], s[3]): columns of S, mm */
    double gi[3]; /* (S^T S)^-1 */
    double lam1;
    int *mn; /* lattice coordinates of each circle */
    int m0, n0, mw, nh;
    int *map; /* mw x nh: circle index or -1 */
    int noff;
    int off[MAX_OFFS][2];
    int nrot;
    int rot[MAX_ROTS][4];
    int ext; /* half-size of the image-lattice coordinate array */
} ilat_t;

static int lattice_build(ilat_t *L, const ictx_t *x)
{
    size_t n = x->nc;
    if (n < 4)
        return -1;
    /* shortest difference vector */
    double best = INFINITY;
    double s1[2] = {0, 0};
    for (size_t i = 0; i < n; i++)
        for (size_t j = i + 1; j < n; j++) {
            double dx = x->circles[j].x - x->circles[i].x, dy = x->circles[j].y - x->circles[i].y;
            double d = dx * dx + dy * dy;
            if (d < best) {
                best = d;
                s1[0] = dx;
                s1[1] = dy;
            }
        }
    best = sqrt(best);
    if (!(best > 0.0))
        return -1;
    double best2 = INFINITY;
    double s2[2] = {0, 0};
    for (size_t i = 0; i < n; i++)
        for (size_t j = i + 1; j < n; j++) {
            double dx = x->circles[j].x - x->circles[i].x, dy = x->circles[j].y - x->circles[i].y;
            double d2 = dx * dx + dy * dy;
            if (d2 >= best2 * best2)
                continue;
            double d = sqrt(d2);
            double cr = s1[0] * dy - s1[1] * dx;
            if (fabs(cr) > 0.1 * best * d && d < best2 - 1e-9 * best) {
                best2 = d;
                s2[0] = dx;
                s2[1] = dy;
            }
        }
    if (!isfinite(best2))
        return -1;
    if (s1[0] * s2[1] - s1[1] * s2[0] < 0.0) {
        s2[0] = -s2[0];
        s2[1] = -s2[1];
    }
    double det = s1[0] * s2[1] - s1[1] * s2[0];
    L->s[0] = s1[0];
    L->s[1] = s2[0];
    L->s[2] = s1[1];
    L->s[3] = s2[1];
    L->lam1 = best;
    double g0 = s1[0] * s1[0] + s1[1] * s1[1], g1 = s1[0] * s2[0] + s1[1] * s2[1],
           g2 = s2[0] * s2[0] + s2[1] * s2[1];
    double gd = g0 * g2 - g1 * g1;
    L->gi[0] = g2 / gd;
    L->gi[1] = -g1 / gd;
    L->gi[2] = g0 / gd;
    int mmin = 0, mmax = 0, nmin = 0, nmax = 0;
    for (size_t k = 0; k < n; k++) {
        double dx = x->circles[k].x - x->circles[0].x, dy = x->circles[k].y - x->circles[0].y;
        double fm = (s2[1] * dx - s2[0] * dy) / det, fn = (-s1[1] * dx + s1[0] * dy) / det;
        double rm = floor(fm + 0.5), rn = floor(fn + 0.5);
        if (fabs(fm - rm) > 0.02 || fabs(fn - rn) > 0.02 || fabs(rm) > 1e5 || fabs(rn) > 1e5)
            return -1;
        L->mn[2 * k] = (int)rm;
        L->mn[2 * k + 1] = (int)rn;
        if (k == 0 || (int)rm < mmin)
            mmin = (int)rm;
        if (k == 0 || (int)rm > mmax)
            mmax = (int)rm;
        if (k == 0 || (int)rn < nmin)
            nmin = (int)rn;
        if (k == 0 || (int)rn > nmax)
            nmax = (int)rn;
    }
    L->m0 = mmin;
    L->n0 = nmin;
    L->mw = mmax - mmin + 1;
    L->nh = nmax - nmin + 1;
    if ((double)L->mw * (double)L->nh > 4.0e6)
        return -1;
    L->map = ws_alloc(x->ws, (size_t)L->mw * (size_t)L->nh * sizeof *L->map);
    if (!L->map)
        return -2;
    for (size_t q = 0; q < (size_t)L->mw * (size_t)L->nh; q++)
        L->map[q] = -1;
    for (size_t k = 0; k < n; k++) {
        size_t q =
            (size_t)(L->mn[2 * k + 1] - nmin) * (size_t)L->mw + (size_t)(L->mn[2 * k] - mmin);
        if (L->map[q] >= 0)
            return -1;
        L->map[q] = (int)k;
    }
    L->ext = L->mw + L->nh + 2;
    /* nearest-neighbour offsets and the proper rotations of the lattice */
    L->noff = 0;
    L->nrot = 0;
    for (int a = -2; a <= 2; a++)
        for (int b = -2; b <= 2; b++) {
            double vx = a * s1[0] + b * s2[0], vy = a * s1[1] + b * s2[1];
            if ((a || b) && fabs(ig_len(vx, vy) / best - 1.0) < 0.01 && L->noff < MAX_OFFS) {
                L->off[L->noff][0] = a;
                L->off[L->noff][1] = b;
                L->noff++;
            }
        }
    for (int r0 = -2; r0 <= 2; r0++)
        for (int r1 = -2; r1 <= 2; r1++)
            for (int r2 = -2; r2 <= 2; r2++)
                for (int r3 = -2; r3 <= 2; r3++) {
                    if (r0 * r3 - r1 * r2 != 1)
                        continue;
                    /* R^T G R == G */
                    double c0[2] = {r0 * s1[0] + r2 * s2[0], r0 * s1[1] + r2 * s2[1]};
                    double c1[2] = {r1 * s1[0] + r3 * s2[0], r1 * s1[1] + r3 * s2[1]};
                    double h0 = c0[0] * c0[0] + c0[1] * c0[1], h1 = c0[0] * c1[0] + c0[1] * c1[1],
                           h2 = c1[0] * c1[0] + c1[1] * c1[1];
                    double sc = g0 + g2;
                    if (fabs(h0 - g0) < 1e-3 * sc && fabs(h1 - g1) < 1e-3 * sc &&
                        fabs(h2 - g2) < 1e-3 * sc && L->nrot < MAX_ROTS) {
                        int *R = L->rot[L->nrot++];
                        R[0] = r0;
                        R[1] = r1;
                        R[2] = r2;
                        R[3] = r3;
                    }
                }
    return L->noff >= 2 && L->nrot >= 1 ? 0 : -1;
}

static int lat_circle(const ilat_t *L, int m, int n)
{
    int a = m - L->m0, b = n - L->n0;
    if (a < 0 || b < 0 || a >= L->mw || b >= L->nh)
        return -1;
    return L->map[(size_t)b * (size_t)L->mw + (size_t)a];
}

/* Image-lattice patch: cells (i, j) relative to a seed, |i|, |j| <= ext. */
typedef struct {
    int32_t blob;
    int8_t cls;
    uint8_t tries;
} icell_t;

typedef struct {
    int side;
    double ink;    /* blob size / nominal size for this patch (1 unless x->one_size) */
    icell_t *cell; /* side x side */
    int *li, *lj;  /* labelled cells in order */
    size_t nl, cap;
    int *qi, *qj; /* work queue */
    size_t qh, qt, qcap;
} ipatch_t;

static icell_t *pcell(ipatch_t *P, const ilat_t *L, int i, int j)
{
    if (i < -L->ext || j < -L->ext || i > L->ext || j > L->ext)
        return NULL;
    return &P->cell[(size_t)(j + L->ext) * (size_t)P->side + (size_t)(i + L->ext)];
}

/* Solves a x = bu and a x = bv (n x n, n <= 6) in place; nonzero when singular. */
static int solve_both(double *a, double *bu, double *bv, int n)
{
    double a2[36];
    memcpy(a2, a, (size_t)(n * n) * sizeof *a);
    return ig_solve(a, bu, n) || ig_solve(a2, bv, n);
}

/* The labelled cells within the 5x5 window around lattice cell (ci, cj), the cell itself
 * excluded, in raster order: their offsets (di, dj) in `src` and blob centres in `dst`. Returns
 * their count. */
static size_t lat_window(double src[24][2], double dst[24][2], ipatch_t *P, const ilat_t *L,
                         const ictx_t *x, int ci, int cj)
{
    size_t n = 0;
    for (int dj = -2; dj <= 2; dj++)
        for (int di = -2; di <= 2; di++) {
            if (!di && !dj)
                continue;
            icell_t *c = pcell(P, L, ci + di, cj + dj);
            if (!c || c->blob < 0)
                continue;
            src[n][0] = di;
            src[n][1] = dj;
            dst[n][0] = x->b[c->blob].c[0];
            dst[n][1] = x->b[c->blob].c[1];
            n++;
        }
    return n;
}

/* Predicts the image of lattice cell (ci, cj) from labelled cells within a 5x5 window (a
 * homography with >= 5 of them, else an affine map with >= 3 non-collinear), excluding the cell
 * itself. `jac` receives d(u,v)/d(i,j). Returns 0, or -1 when the window is too thin. */
static int lat_predict(double pred[2], double jac[4], ipatch_t *P, const ilat_t *L, const ictx_t *x,
                       int ci, int cj)
{
    double src[24][2], dst[24][2];
    const size_t n = lat_window(src, dst, P, L, x, ci, cj);
    double si = 0, sj = 0, sii = 0, sjj = 0, sij = 0;
    for (size_t k = 0; k < n; k++) {
        si += src[k][0];
        sj += src[k][1];
        sii += src[k][0] * src[k][0];
        sjj += src[k][1] * src[k][1];
        sij += src[k][0] * src[k][1];
    }
    if (n < 3)
        return -1;
    double mi = si / (double)n, mj = sj / (double)n;
    double cii = sii / (double)n - mi * mi, cjj = sjj / (double)n - mj * mj,
           cij = sij / (double)n - mi * mj;
    if (cii * cjj - cij * cij < 1e-3)
        return -1;
    if (n >= 5) {
        double h[9];
        if (ig_homography_fit(h, (const double(*)[2])src, (const double(*)[2])dst, NULL, n) == 0 &&
            ig_homography_apply(pred, h, 0.0, 0.0) == 0 &&
            ig_homography_jacobian(jac, h, 0.0, 0.0) == 0)
            return 0;
    }
    /* affine least squares: [u v] = [i j 1] A */
    double ata[9] = {0}, bu[3] = {0}, bv[3] = {0};
    for (size_t k = 0; k < n; k++) {
        double r[3] = {src[k][0], src[k][1], 1.0};
        for (int a = 0; a < 3; a++) {
            for (int b = 0; b < 3; b++)
                ata[a * 3 + b] += r[a] * r[b];
            bu[a] += r[a] * dst[k][0];
            bv[a] += r[a] * dst[k][1];
        }
    }
    if (solve_both(ata, bu, bv, 3))
        return -1;
    pred[0] = bu[2];
    pred[1] = bv[2];
    jac[0] = bu[0];
    jac[1] = bu[1];
    jac[2] = bv[0];
    jac[3] = bv[1];
    return 0;
}

/* Predicts the image of lattice cell (ci, cj) as lat_predict does, by a quadratic in the lattice
 * coordinates instead: u and v each a + b i + c j + d i^2 + e ij + f j^2, fitted by least squares
 * to the labelled cells within the 5x5 window (the cell itself excluded). A lens bends the
 * lattice's lines (OpenCV's circles7.png: second differences of 3-5 px along its rows at a 50 px
 * spacing), which no homography follows over a window seen from one side, while a quadratic
 * follows both the bend and, to second order, perspective. Needs 8 cells over 3 rows and 3
 * columns of the window. Returns 0, or -1 when the window cannot determine it. */
static int lat_predict_quad(double pred[2], ipatch_t *P, const ilat_t *L, const ictx_t *x, int ci,
                            int cj)
{
    double src[24][2], dst[24][2];
    const size_t n = lat_window(src, dst, P, L, x, ci, cj);
    double ata[36] = {0}, bu[6] = {0}, bv[6] = {0};
    int rows[5] = {0}, cols[5] = {0};
    for (size_t k = 0; k < n; k++) {
        const double di = src[k][0], dj = src[k][1];
        const double r[6] = {1, di, dj, di * di, di * dj, dj * dj};
        for (int a = 0; a < 6; a++) {
            for (int b = 0; b < 6; b++)
                ata[a * 6 + b] += r[a] * r[b];
            bu[a] += r[a] * dst[k][0];
            bv[a] += r[a] * dst[k][1];
        }
        rows[(int)dj + 2] = 1;
        cols[(int)di + 2] = 1;
    }
    if (n < 8 || rows[0] + rows[1] + rows[2] + rows[3] + rows[4] < 3 ||
        cols[0] + cols[1] + cols[2] + cols[3] + cols[4] < 3 || solve_both(ata, bu, bv, 6))
        return -1;
    pred[0] = bu[0];
    pred[1] = bv[0];
    return 0;
}

/* Predicted ellipse shape of a regular circle for the lattice Jacobian `jac`, and the shortest
 * image step between neighbours. */
static void lat_shape(double e[3], double *spacing, const double jac[4], const ilat_t *L, double r)
{
    /* E = r^2 J G^-1 J^T */
    double t00 = jac[0] * L->gi[0] + jac[1] * L->gi[1], t01 = jac[0] * L->gi[1] + jac[1] * L->gi[2];
    double t10 = jac[2] * L->gi[0] + jac[3] * L->gi[1], t11 = jac[2] * L->gi[1] + jac[3] * L->gi[2];
    e[0] = r * r * (t00 * jac[0] + t01 * jac[1]);
    e[1] = r * r * (t00 * jac[2] + t01 * jac[3]);
    e[2] = r * r * (t10 * jac[2] + t11 * jac[3]);
    double sp = INFINITY;
    for (int k = 0; k < L->noff; k++) {
        double u = jac[0] * L->off[k][0] + jac[1] * L->off[k][1];
        double v = jac[2] * L->off[k][0] + jac[3] * L->off[k][1];
        sp = fmin(sp, ig_len(u, v));
    }
    *spacing = sp;
}

/* The unique unclaimed blob matching a circle image predicted at `pred` with regular shape `e`
 * within `tol` px; its class in *cls. -1 when none or several. */
static int32_t match_at(int *cls, const ictx_t *x, const uint8_t *claimed, const double pred[2],
                        const double e[3], double ink, double tol)
{
    size_t idx[QUERY_CAP];
    size_t n = grid_query(x, pred, tol, idx, QUERY_CAP);
    if (n > QUERY_CAP)
        return -1;
    int32_t found = -1;
    for (size_t q = 0; q < n; q++) {
        if (claimed[idx[q]])
            continue;
        int c = blob_class(x, idx[q], e, ink);
        if (c < 0)
            continue;
        if (found >= 0)
            return -1;
        found = (int32_t)idx[q];
        *cls = c;
    }
    return found;
}

static void patch_push(ipatch_t *P, int i, int j)
{
    if (P->qt < P->qcap) {
        P->qi[P->qt] = i;
        P->qj[P->qt] = j;
        P->qt++;
    }
}

static int patch_label(ipatch_t *P, const ilat_t *L, uint8_t *claimed, int i, int j, int32_t blob,
                       int cls)
{
    icell_t *c = pcell(P, L, i, j);
    if (!c || P->nl >= P->cap)
        return -1;
    c->blob = blob;
    c->cls = (int8_t)cls;
    claimed[blob] = 1;
    P->li[P->nl] = i;
    P->lj[P->nl] = j;
    P->nl++;
    for (int k = 0; k < L->noff; k++)
        for (int s = 1; s <= 2; s++) {
            icell_t *d = pcell(P, L, i + s * L->off[k][0], j + s * L->off[k][1]);
            if (d && d->blob < 0 && d->tries < 4)
                patch_push(P, i + s * L->off[k][0], j + s * L->off[k][1]);
        }
    return 0;
}

/* Forgets the patch, touching only the cells it used; `unclaim` also releases its blobs. */
static void patch_reset(ipatch_t *P, const ilat_t *L, uint8_t *claimed, int unclaim)
{
    for (size_t k = 0; k < P->nl; k++) {
        icell_t *c = pcell(P, L, P->li[k], P->lj[k]);
        if (unclaim)
            claimed[c->blob] = 0;
        c->blob = -1;
        c->cls = -1;
        c->tries = 0;
    }
    for (size_t q = 0; q < P->qt; q++) {
        icell_t *c = pcell(P, L, P->qi[q], P->qj[q]);
        if (c)
            c->tries = 0;
    }
    P->nl = 0;
    P->qh = P->qt = 0;
}

/* Grows a lattice from the seed blob `b0` and its neighbours `b1` at (1,0) and `b2` at (0,1). */
static void patch_grow(ipatch_t *P, const ilat_t *L, const ictx_t *x, uint8_t *claimed)
{
    while (P->qh < P->qt && P->nl < P->cap) {
        int i = P->qi[P->qh], j = P->qj[P->qh];
        P->qh++;
        icell_t *c = pcell(P, L, i, j);
        if (!c || c->blob >= 0 || c->tries >= 4)
            continue;
        c->tries++;
        double pred[2], jac[4], e[3], sp;
        if (lat_predict(pred, jac, P, L, x, i, j))
            continue;
        lat_shape(e, &sp, jac, L, x->r_reg);
        if (!(sp > 0.0))
            continue;
        int cls = -1;
        /* relaxed: up to half the spacing, where the cell's lattice neighbours begin */
        int32_t bi =
            match_at(&cls, x, claimed, pred, e, P->ink, (x->relaxed ? 0.5 : x->max_err) * sp);
        if (bi >= 0)
            patch_label(P, L, claimed, i, j, bi, cls);
    }
}

/* A second round over the cells next to the patch, now that every prediction can use the whole
 * neighbourhood (the first round tried some cells from one side only). */
static void patch_regrow(ipatch_t *P, const ilat_t *L, const ictx_t *x, uint8_t *claimed)
{
    for (size_t q = 0; q < P->qt; q++) {
        icell_t *c = pcell(P, L, P->qi[q], P->qj[q]);
        if (c && c->blob < 0)
            c->tries = 0;
    }
    size_t nl = P->nl;
    P->qh = P->qt = 0;
    for (size_t k = 0; k < nl; k++)
        for (int o = 0; o < L->noff; o++) {
            int i = P->li[k] + L->off[o][0], j = P->lj[k] + L->off[o][1];
            icell_t *d = pcell(P, L, i, j);
            if (d && d->blob < 0 && d->tries == 0) {
                d->tries = 3; /* one more attempt each, queued once */
                patch_push(P, i, j);
            }
        }
    patch_grow(P, L, x, claimed);
}

/* The final position tolerance of a circle of radius r px: twice FINAL_TOL of it, at least
 * FINAL_TOL_PX. */
static double final_tol(double r)
{
    return fmax(FINAL_TOL_PX, 2.0 * FINAL_TOL * r);
}

/* Leave-one-out check of every labelled cell against its neighbours' prediction; drops those
 * that fail (all checks see the same labels). Returns 0, or -1 out of memory. */
static int patch_verify(ipatch_t *P, const ilat_t *L, const ictx_t *x, uint8_t *claimed)
{
    /* the relaxed pass's local predictions are what the lens breaks: radial_consistent checks
     * the whole labelling instead */
    if (x->relaxed)
        return 0;
    imark_t mark = ws_mark(x->ws);
    uint8_t *bad = ws_calloc(x->ws, P->nl + 1, 1);
    if (!bad)
        return -1;
    for (size_t k = 0; k < P->nl; k++) {
        icell_t *c = pcell(P, L, P->li[k], P->lj[k]);
        double pred[2], jac[4], e[3], sp;
        int good = 0;
        if (lat_predict(pred, jac, P, L, x, P->li[k], P->lj[k]) == 0) {
            lat_shape(e, &sp, jac, L, x->r_reg);
            const iblob_t *b = &x->b[c->blob];
            /* with all neighbours known the prediction is good to noise: as tight as the
             * point-set check (twice, for the ellipse-centre bias a local fit leaves), by the
             * homography or, where a lens bends the lattice, by the quadratic */
            double rp = sqrt(sqrt(fmax(0.0, e[0] * e[2] - e[1] * e[1])));
            double tol = fmin(x->max_err * sp, final_tol(rp));
            double qp[2];
            good = (ig_len(b->c[0] - pred[0], b->c[1] - pred[1]) <= tol ||
                    (lat_predict_quad(qp, P, L, x, P->li[k], P->lj[k]) == 0 &&
                     ig_len(b->c[0] - qp[0], b->c[1] - qp[1]) <= tol)) &&
                   blob_class(x, (size_t)c->blob, e, P->ink) == c->cls;
        }
        bad[k] = (uint8_t)!good;
    }
    size_t keep = 0;
    for (size_t k = 0; k < P->nl; k++) {
        icell_t *c = pcell(P, L, P->li[k], P->lj[k]);
        if (bad[k]) {
            claimed[c->blob] = 0;
            c->blob = -1;
            c->cls = -1;
        } else {
            P->li[keep] = P->li[k];
            P->lj[keep] = P->lj[k];
            keep++;
        }
    }
    P->nl = keep;
    ws_release(x->ws, mark);
    return 0;
}

/* The relaxed pass's tolerance for blob `bi` against the whole-target lens model: twice
 * FINAL_TOL of its radius, at least FINAL_TOL_PX (see radial_consistent). */
static double radial_tol(const ictx_t *x, int32_t bi)
{
    return final_tol(x->b[bi].s);
}

/* The relaxed pass, a patch one or a few cells short of the target: the lens model that
 * radial_consistent checks (one homography and one radial term, 11 parameters), fitted to the
 * patch's cells, predicts the cells next to it better than any local window can, where a cell
 * seen from one side only lies in the lens's strongest bend (regular_fisheye/image02: the
 * corner cell predicted 10 px off and with 2.5 times the anisotropy the window gives it, by the
 * model 1.9 px off, anisotropy 1.3). Only when the patch's cells give at least twice as many
 * residuals as the model has parameters (COMPLETE_MIN_CELLS) and the model fits each of them
 * within radial_tol. A cell is matched as patch_grow matches it, from the model's position and
 * shape, but within COMPLETE_TOL times radial_tol (for the predicted radius) of the prediction:
 * its blob had no say in the model, so this is a leave-one-out test, which the final check
 * over all the cells (where a blob at the rim pulls the fit towards itself) is not: image02's
 * corner blob moved 7.5 px outwards passes that one, not this one (4.5 px). Measured
 * leave-one-out errors over the 60 circles of regular_fisheye's 5 views: at most 1.91 times
 * radial_tol (image03's corner circle 0, 3.11 px at 1.62), 1.33 for all others. The whole
 * labelling still has to pass radial_consistent. Returns 0, or -1 out of memory. */
#define COMPLETE_MIN_CELLS 11
#define COMPLETE_TOL 2.0
static int patch_complete(ipatch_t *P, const ilat_t *L, const ictx_t *x, uint8_t *claimed)
{
    if (P->nl < COMPLETE_MIN_CELLS || P->nl >= x->nc)
        return 0;
    const size_t n = P->nl;
    imark_t mark = ws_mark(x->ws);
    double(*src)[2] = ws_alloc(x->ws, n * sizeof *src);
    double(*dst)[2] = ws_alloc(x->ws, n * sizeof *dst);
    double *w = ws_alloc(x->ws, n * sizeof *w);
    double *scratch = ws_alloc(x->ws, IG_RADIAL_SCRATCH(n) * sizeof *scratch);
    int *ci = ws_alloc(x->ws, n * (size_t)L->noff * sizeof *ci);
    int *cj = ws_alloc(x->ws, n * (size_t)L->noff * sizeof *cj);
    if (!src || !dst || !w || !scratch || !ci || !cj) {
        ws_release(x->ws, mark);
        return -1;
    }
    for (size_t k = 0; k < n; k++) {
        const int32_t bi = pcell(P, L, P->li[k], P->lj[k])->blob;
        src[k][0] = L->s[0] * P->li[k] + L->s[1] * P->lj[k];
        src[k][1] = L->s[2] * P->li[k] + L->s[3] * P->lj[k];
        dst[k][0] = x->b[bi].c[0];
        dst[k][1] = x->b[bi].c[1];
        w[k] = 1.0 / radial_tol(x, bi);
    }
    ig_radial_t r;
    int ok =
        ig_radial_fit(&r, (const double(*)[2])src, (const double(*)[2])dst, w, n, scratch) == 0;
    for (size_t k = 0; k < n && ok; k++) {
        double p[2];
        ok = ig_radial_apply(p, &r, src[k][0], src[k][1]) == 0 &&
             ig_len(p[0] - dst[k][0], p[1] - dst[k][1]) * w[k] <= 1.0;
    }
    /* the unlabelled neighbours of the patch, each once, all predicted by the same model */
    size_t nq = 0;
    for (size_t k = 0; k < n && ok; k++)
        for (int o = 0; o < L->noff; o++) {
            const int i = P->li[k] + L->off[o][0], j = P->lj[k] + L->off[o][1];
            const icell_t *c = pcell(P, L, i, j);
            int seen = !c || c->blob >= 0;
            for (size_t q = 0; q < nq && !seen; q++)
                seen = ci[q] == i && cj[q] == j;
            if (!seen) {
                ci[nq] = i;
                cj[nq] = j;
                nq++;
            }
        }
    for (size_t q = 0; q < nq && ok; q++) {
        /* position, and the Jacobian d(u,v)/d(i,j) for the shape, from the model */
        const double hs = 1e-3;
        double p[2], pi[2], pj[2];
        const double mi = L->s[0] * ci[q] + L->s[1] * cj[q], mj = L->s[2] * ci[q] + L->s[3] * cj[q];
        if (ig_radial_apply(p, &r, mi, mj) ||
            ig_radial_apply(pi, &r, mi + hs * L->s[0], mj + hs * L->s[2]) ||
            ig_radial_apply(pj, &r, mi + hs * L->s[1], mj + hs * L->s[3]))
            continue;
        const double jac[4] = {(pi[0] - p[0]) / hs, (pj[0] - p[0]) / hs, (pi[1] - p[1]) / hs,
                               (pj[1] - p[1]) / hs};
        double e[3], sp;
        lat_shape(e, &sp, jac, L, x->r_reg);
        if (!(sp > 0.0))
            continue;
        const double rp = sqrt(sqrt(fmax(0.0, e[0] * e[2] - e[1] * e[1])));
        const double tol = fmin(0.5 * sp, COMPLETE_TOL * final_tol(rp));
        int cls = -1;
        const int32_t bi = match_at(&cls, x, claimed, p, e, P->ink, tol);
        if (bi >= 0)
            patch_label(P, L, claimed, ci[q], cj[q], bi, cls);
    }
    ws_release(x->ws, mark);
    return 0;
}

/* Seeds: a blob with two lattice neighbours along images of s1 and s2 (checked in the metric the
 * blob's own ellipse gives: E^-1/2 rectifies its neighbourhood up to a rotation), in the
 * mirror-free orientation. */
static int seed_try(ipatch_t *P, const ilat_t *L, const ictx_t *x, uint8_t *claimed, size_t i)
{
    const iblob_t *b = &x->b[i];
    double l1 = L->lam1;
    double l2 = ig_len(L->s[1], L->s[3]);
    double cosang = (L->s[0] * L->s[1] + L->s[2] * L->s[3]) / (l1 * l2);
    double rad = 1.3 * (l2 / x->r_reg) * b->a;
    size_t idx[QUERY_CAP];
    size_t n = grid_query(x, b->c, rad, idx, QUERY_CAP);
    if (n > QUERY_CAP)
        return -1;
    double ih[3];
    ig_invsqrt2(ih, b->e);
    size_t cand[16];
    double w[16][2], d[16][2];
    size_t nc = 0;
    for (size_t q = 0; q < n && nc < 16; q++) {
        size_t j = idx[q];
        if (j == i || claimed[j])
            continue;
        double size, aniso;
        if (ig_shape_compare(&size, &aniso, b->e, x->b[j].e))
            continue;
        if (x->relaxed ? aniso > LOOSE_ANISO || size < LOOSE_SIZE_MIN || size > LOOSE_SIZE_MAX
                       : aniso > ANISO_TOL || size < 0.6 || size > 1.67)
            continue;
        double dx = x->b[j].c[0] - b->c[0], dy = x->b[j].c[1] - b->c[1];
        double mm0 = 0.5 * (b->m[0] + x->b[j].m[0]), mm1 = 0.5 * (b->m[1] + x->b[j].m[1]),
               mm2 = 0.5 * (b->m[2] + x->b[j].m[2]);
        double dmm = x->r_reg * sqrt(mm0 * dx * dx + 2.0 * mm1 * dx * dy + mm2 * dy * dy);
        if (fabs(dmm / l1 - 1.0) > 0.2 && fabs(dmm / l2 - 1.0) > 0.2)
            continue;
        cand[nc] = j;
        d[nc][0] = dx;
        d[nc][1] = dy;
        w[nc][0] = x->r_reg * (ih[0] * dx + ih[1] * dy);
        w[nc][1] = x->r_reg * (ih[1] * dx + ih[2] * dy);
        nc++;
    }
    for (size_t a = 0; a < nc; a++) {
        double la = ig_len(w[a][0], w[a][1]);
        if (fabs(la / l1 - 1.0) > 0.2)
            continue;
        for (size_t c = 0; c < nc; c++) {
            if (c == a)
                continue;
            double lc = ig_len(w[c][0], w[c][1]);
            if (fabs(lc / l2 - 1.0) > 0.2)
                continue;
            double cr = d[a][0] * d[c][1] - d[a][1] * d[c][0];
            if (cr * x->sign <= 0.0)
                continue;
            double ca = (w[a][0] * w[c][0] + w[a][1] * w[c][1]) / (la * lc);
            if (fabs(acos(fmax(-1.0, fmin(1.0, ca))) - acos(fmax(-1.0, fmin(1.0, cosang)))) > 0.21)
                continue;
            double jac[4] = {d[a][0], d[c][0], d[a][1], d[c][1]};
            double e[3], sp;
            lat_shape(e, &sp, jac, L, x->r_reg);
            double ink = 1.0;
            if (x->one_size) {
                /* the seed's own scale: the geometric mean of its three sizes */
                double s3 = 1.0;
                const size_t tri[3] = {i, cand[a], cand[c]};
                for (int k = 0; k < 3; k++) {
                    double sz, an;
                    if (ig_shape_compare(&sz, &an, e, x->b[tri[k]].e))
                        sz = 0.0;
                    s3 *= sz;
                }
                ink = cbrt(s3);
                if (!(ink >= INK_MIN && ink <= INK_MAX))
                    continue;
            }
            if (blob_class(x, i, e, ink) != x->reg_cls ||
                blob_class(x, cand[a], e, ink) != x->reg_cls ||
                blob_class(x, cand[c], e, ink) != x->reg_cls)
                continue;
            P->ink = ink;
            patch_label(P, L, claimed, 0, 0, (int32_t)i, x->reg_cls);
            patch_label(P, L, claimed, 1, 0, (int32_t)cand[a], x->reg_cls);
            patch_label(P, L, claimed, 0, 1, (int32_t)cand[c], x->reg_cls);
            return 0;
        }
    }
    return -1;
}

typedef struct {
    int r, tm, tn;
    size_t soft;
} iplace_t;

typedef struct {
    size_t nvalid; /* placements without a class conflict */
    size_t nbest;  /* ... with the fewest cells off the target */
    size_t nnear;  /* ... with one more cell off the target than the best */
    int unmarked;  /* x->continues and no marker in the patch: not placed */
    iplace_t best;
    iplace_t all[MAX_ROTS]; /* the first MAX_ROTS of the nbest best ones, in search order */
} iplacement_t;

/* Rates every placement (proper lattice rotation + translation) of the patch on the target by its
 * count of cells that need an explanation other than "this blob is that circle" ("soft" cells):
 *  - a regular blob on the site of a ring marker that, its hole lost to blur or size, would image
 *    like a regular dot (x->hides_as_regular): this only counts against the placement;
 *  - a cell off the target: a clutter blob on the lattice's continuation, or a second target's
 *    circle. When the target's lattice continues beyond it (x->continues), a regular cell off the
 *    target is one of the plate's own dots and counts nothing, while a marker cell there rules the
 *    placement out; a patch without any marker has then no placement at all (nothing in view
 *    could fix its position).
 * Any other class mismatch (a marker blob on a regular site or on another marker's) rules a
 * placement out. */
static void patch_place(iplacement_t *out, const ipatch_t *P, const ilat_t *L, const ictx_t *x,
                        const int *order)
{
    memset(out, 0, sizeof *out);
    if (x->continues) {
        int marked = 0;
        for (size_t k = 0; k < P->nl && !marked; k++)
            marked =
                P->cell[(size_t)(P->lj[k] + L->ext) * (size_t)P->side + (size_t)(P->li[k] + L->ext)]
                    .cls != x->reg_cls;
        if (!marked) {
            out->unmarked = 1;
            return;
        }
    }
    size_t best = SIZE_MAX;
    for (int r = 0; r < L->nrot; r++) {
        const int *R = L->rot[r];
        int qm0 = 0, qm1 = 0, qn0 = 0, qn1 = 0;
        for (size_t k = 0; k < P->nl; k++) {
            int m = R[0] * P->li[k] + R[1] * P->lj[k], n = R[2] * P->li[k] + R[3] * P->lj[k];
            if (k == 0 || m < qm0)
                qm0 = m;
            if (k == 0 || m > qm1)
                qm1 = m;
            if (k == 0 || n < qn0)
                qn0 = n;
            if (k == 0 || n > qn1)
                qn1 = n;
        }
        /* translations keeping the patch on the target up to two cells (a continued lattice:
         * any overlap) */
        const int tn0 = x->continues ? L->n0 - qn1 : L->n0 - qn0 - 2;
        const int tn1 = x->continues ? L->n0 + L->nh - 1 - qn0 : L->n0 + L->nh + 1 - qn1;
        const int tm0 = x->continues ? L->m0 - qm1 : L->m0 - qm0 - 2;
        const int tm1 = x->continues ? L->m0 + L->mw - 1 - qm0 : L->m0 + L->mw + 1 - qm1;
        for (int tn = tn0; tn <= tn1; tn++)
            for (int tm = tm0; tm <= tm1; tm++) {
                size_t soft = 0, on = 0, limit = best == SIZE_MAX ? P->nl / 4 + 2 : best + 1;
                int ok = 1;
                for (size_t q = 0; q < P->nl && ok; q++) {
                    size_t k = (size_t)order[q];
                    int m = R[0] * P->li[k] + R[1] * P->lj[k] + tm;
                    int n = R[2] * P->li[k] + R[3] * P->lj[k] + tn;
                    int ci = lat_circle(L, m, n);
                    const icell_t *c = &P->cell[(size_t)(P->lj[k] + L->ext) * (size_t)P->side +
                                                (size_t)(P->li[k] + L->ext)];
                    if (ci < 0 && x->continues)
                        ok = c->cls == x->reg_cls;
                    else if (ci < 0 || (x->circle_cls[ci] != c->cls && c->cls == x->reg_cls &&
                                        x->hides_as_regular[x->circle_cls[ci]]))
                        ok = ++soft <= limit;
                    else
                        ok = x->circle_cls[ci] == c->cls;
                    on += ci >= 0;
                }
                if (!ok || on == 0 || (!x->continues && soft * 2 > P->nl))
                    continue;
                out->nvalid++;
                iplace_t here = {r, tm, tn, soft};
                if (soft < best) {
                    out->nnear = best != SIZE_MAX && best == soft + 1 ? out->nbest : 0;
                    out->nbest = 1;
                    best = soft;
                    out->best = here;
                    out->all[0] = here;
                } else if (soft == best) {
                    if (out->nbest < MAX_ROTS)
                        out->all[out->nbest] = here;
                    out->nbest++;
                } else if (soft == best + 1) {
                    out->nnear++;
                }
            }
    }
}

/* Homography target (mm) -> image from the labelled circles; zero when fewer than 4. */
static int fit_result_homography(double h[9], const ictx_t *x, const int32_t *label)
{
    memset(h, 0, 9 * sizeof *h);
    size_t n = 0;
    for (size_t k = 0; k < x->nc; k++)
        n += label[k] >= 0;
    if (n < 4)
        return -1;
    imark_t mark = ws_mark(x->ws);
    double(*src)[2] = ws_alloc(x->ws, n * sizeof *src);
    double(*dst)[2] = ws_alloc(x->ws, n * sizeof *dst);
    int rc = -1;
    if (src && dst) {
        n = 0;
        for (size_t k = 0; k < x->nc; k++)
            if (label[k] >= 0) {
                src[n][0] = x->circles[k].x;
                src[n][1] = x->circles[k].y;
                dst[n][0] = x->b[label[k]].c[0];
                dst[n][1] = x->b[label[k]].c[1];
                n++;
            }
        rc = ig_homography_fit(h, (const double(*)[2])src, (const double(*)[2])dst, NULL, n);
        if (rc)
            memset(h, 0, 9 * sizeof *h);
    }
    ws_release(x->ws, mark);
    return rc;
}

/* Whether the labelled circles of `label` agree with one homography: every blob within the
 * prediction tolerance of its circle's exact image. */
static int labels_consistent(const ictx_t *x, const int32_t *label, const double *nn_mm)
{
    double h[9];
    if (fit_result_homography(h, x, label))
        return 0;
    for (size_t k = 0; k < x->nc; k++) {
        if (label[k] < 0)
            continue;
        const rigcal_circle_t *c = &x->circles[k];
        ig_ellipse_t el;
        double jac[4];
        if (ig_circle_image(&el, h, c->x, c->y, c->radius) ||
            ig_homography_jacobian(jac, h, c->x, c->y))
            return 0;
        double scale = sqrt(fabs(jac[0] * jac[3] - jac[1] * jac[2]));
        const iblob_t *b = &x->b[label[k]];
        if (ig_len(b->c[0] - el.c[0], b->c[1] - el.c[1]) > x->max_err * nn_mm[k] * scale)
            return 0;
    }
    return 1;
}

/* The relaxed pass's check of a labelling of every circle: one homography and one radial term
 * (ig_radial_homography_residuals: the division model with a free centre, 11 parameters) must
 * place every blob as tightly as patch_verify's neighbours do, within twice FINAL_TOL of its
 * radius (at least FINAL_TOL_PX). A lens bends the lattice smoothly about one centre; a blob off
 * its circle's image (clutter taken in, a cell skipped) bends it locally, which 11 parameters
 * over all the circles cannot follow. The model is fitted for the image residuals, each over its
 * tolerance: the quantity tested, as the check is per circle and the tolerances differ (on
 * regular_fisheye, 1.5-4.2 px). Fitted for its algebraic residuals in undistorted coordinates,
 * where a fisheye's rim weighs the most, image04's worst circle was 2.24 px off at a 2.08 px
 * tolerance; for its image residuals unweighted, image03's smallest circle 1.70 px at 1.62;
 * weighted, the worst of the 5 views is at 0.81 of its tolerance. Returns 1 when consistent, 0
 * when not, -1 out of memory. */
static int radial_consistent(const ictx_t *x, const int32_t *label)
{
    imark_t mark = ws_mark(x->ws);
    double(*src)[2] = ws_alloc(x->ws, x->nc * sizeof *src);
    double(*dst)[2] = ws_alloc(x->ws, x->nc * sizeof *dst);
    double *res = ws_alloc(x->ws, x->nc * sizeof *res);
    double *w = ws_alloc(x->ws, x->nc * sizeof *w);
    double *scratch = ws_alloc(x->ws, IG_RADIAL_SCRATCH(x->nc) * sizeof *scratch);
    if (!src || !dst || !res || !w || !scratch) {
        ws_release(x->ws, mark);
        return -1;
    }
    int ok = 1;
    for (size_t k = 0; k < x->nc && ok; k++) {
        ok = label[k] >= 0;
        if (ok) {
            src[k][0] = x->circles[k].x;
            src[k][1] = x->circles[k].y;
            dst[k][0] = x->b[label[k]].c[0];
            dst[k][1] = x->b[label[k]].c[1];
            w[k] = 1.0 / radial_tol(x, label[k]);
        }
    }
    ok = ok && ig_radial_homography_residuals(res, (const double(*)[2])src, (const double(*)[2])dst,
                                              w, x->nc, scratch) == 0;
    for (size_t k = 0; k < x->nc && ok; k++)
        ok = res[k] <= radial_tol(x, label[k]);
    ws_release(x->ws, mark);
    return ok;
}

/* Distance from each circle to its nearest neighbour on the target, mm. */
static int nearest_mm(double **out, const ictx_t *x)
{
    double *nn = ws_alloc(x->ws, (x->nc + 1) * sizeof *nn);
    if (!nn)
        return -1;
    for (size_t i = 0; i < x->nc; i++) {
        double b2 = INFINITY;
        for (size_t j = 0; j < x->nc; j++) {
            double dx = x->circles[j].x - x->circles[i].x, dy = x->circles[j].y - x->circles[i].y;
            if (j != i && dx * dx + dy * dy < b2)
                b2 = dx * dx + dy * dy;
        }
        nn[i] = sqrt(b2);
        if (!isfinite(nn[i]))
            nn[i] = 2.0 * x->circles[i].radius;
    }
    *out = nn;
    return 0;
}

/* The labels a placement of the patch gives: circle -> blob, -1 for circles off the patch. */
static void place_labels(int32_t *lb, const ipatch_t *P, const ilat_t *L, const ictx_t *x,
                         const iplace_t *pl)
{
    for (size_t k = 0; k < x->nc; k++)
        lb[k] = -1;
    const int *R = L->rot[pl->r];
    for (size_t k = 0; k < P->nl; k++) {
        int m = R[0] * P->li[k] + R[1] * P->lj[k] + pl->tm;
        int n = R[2] * P->li[k] + R[3] * P->lj[k] + pl->tn;
        int ci = lat_circle(L, m, n);
        if (ci >= 0)
            lb[ci] =
                P->cell[(size_t)(P->lj[k] + L->ext) * (size_t)P->side + (size_t)(P->li[k] + L->ext)]
                    .blob;
    }
}

/* Placements whose +x image directions are within this of the closest one to +u tie (detect.h). */
#define CONVENTION_TIE (3.0 * M_PI / 180.0)

/* The symmetric convention of detect.h: among the patch's equally good placements (each labelling
 * every circle), the one whose target +x axis at the circles' centroid points closest to image
 * +u, ties broken by +y closest to +v. Writes its labels into `lb` (`tmp`: nc scratch entries).
 * Returns 0, or -1 when a placement gives no usable homography. */
static int convention_pick(int32_t *lb, int32_t *tmp, const ipatch_t *P, const ilat_t *L,
                           const ictx_t *x, const iplacement_t *pl)
{
    double cx = 0.0, cy = 0.0;
    for (size_t k = 0; k < x->nc; k++) {
        cx += x->circles[k].x;
        cy += x->circles[k].y;
    }
    cx /= (double)x->nc;
    cy /= (double)x->nc;
    double ax[MAX_ROTS], ay[MAX_ROTS];
    size_t np = pl->nbest;
    for (size_t p = 0; p < np; p++) {
        double h[9], jac[4];
        place_labels(tmp, P, L, x, &pl->all[p]);
        if (fit_result_homography(h, x, tmp) || ig_homography_jacobian(jac, h, cx, cy))
            return -1;
        ax[p] = fabs(atan2(jac[2], jac[0]));
        ay[p] = fabs(atan2(jac[1], jac[3]));
    }
    size_t best = 0;
    for (size_t p = 1; p < np; p++)
        if (ax[p] < ax[best])
            best = p;
    double amin = ax[best];
    for (size_t p = 0; p < np; p++)
        if (p != best && ax[p] <= amin + CONVENTION_TIE &&
            (ay[p] < ay[best] || (ay[p] == ay[best] && p < best)))
            best = p;
    place_labels(lb, P, L, x, &pl->all[best]);
    return 0;
}

static rigcal_status_t identify_lattice(int32_t *out, rigcal_identify_result_t *res, ictx_t *x,
                                        ilat_t *L)
{
    rigcal_status_t st = RIGCAL_STATUS_NOMEM;
    ipatch_t P;
    memset(&P, 0, sizeof P);
    /* room for clutter on the lattice's continuation; for a plate that continues beyond the
     * target, for all of it the view holds */
    if (x->continues)
        L->ext = 2 * (L->mw + L->nh) + 8;
    P.side = 2 * L->ext + 1;
    P.cap = x->continues ? x->nb + 16 : x->nc + x->nc / 4 + 16;
    P.qcap = 4 * (size_t)MAX_OFFS * (x->nc + 4);
    P.cell = ws_alloc(x->ws, (size_t)P.side * (size_t)P.side * sizeof *P.cell);
    P.li = ws_alloc(x->ws, (P.cap + 1) * sizeof *P.li);
    P.lj = ws_alloc(x->ws, (P.cap + 1) * sizeof *P.lj);
    P.qi = ws_alloc(x->ws, P.qcap * sizeof *P.qi);
    P.qj = ws_alloc(x->ws, P.qcap * sizeof *P.qj);
    uint8_t *claimed = ws_calloc(x->ws, x->nb + 1, 1);
    int *order = ws_alloc(x->ws, (P.cap + 1) * sizeof *order);
    size_t *seeds = ws_alloc(x->ws, (x->nb + 1) * sizeof *seeds);
    int32_t *lab[2] = {ws_alloc(x->ws, x->nc * sizeof(int32_t)),
                       ws_alloc(x->ws, x->nc * sizeof(int32_t))};
    int32_t *symlab = ws_alloc(x->ws, x->nc * sizeof(int32_t)),
            *tmp = ws_alloc(x->ws, x->nc * sizeof(int32_t));
    double *nn = NULL;
    if (!P.cell || !P.li || !P.lj || !P.qi || !P.qj || !claimed || !order || !seeds || !lab[0] ||
        !lab[1] || !symlab || !tmp)
        goto done;
    for (size_t q = 0; q < (size_t)P.side * (size_t)P.side; q++) {
        P.cell[q].blob = -1;
        P.cell[q].cls = -1;
        P.cell[q].tries = 0;
    }
    /* every valid blob may seed, in index order (deterministic) */
    size_t ns = 0;
    for (size_t k = 0; k < x->nb; k++)
        if (x->b[k].ok)
            seeds[ns++] = k;

    size_t nunique = 0, best_other = 0, best_nplace = 0, best_soft = 0;
    size_t nsym = 0, sym_order = 0; /* patches labelled by the symmetric convention */
    int best_other_kind = 2;
    for (size_t s = 0; s < ns; s++) {
        size_t i = seeds[s];
        if (claimed[i])
            continue;
        if (seed_try(&P, L, x, claimed, i))
            continue;
        patch_grow(&P, L, x, claimed);
        patch_regrow(&P, L, x, claimed);
        if (patch_verify(&P, L, x, claimed) || (x->relaxed && patch_complete(&P, L, x, claimed)))
            goto done;
        size_t minsize = x->nc < MIN_LATTICE_PATCH ? x->nc : MIN_LATTICE_PATCH;
        if (P.nl < minsize) {
            patch_reset(&P, L, claimed, 1);
            continue;
        }
        /* markers first: they rule placements out fastest */
        size_t no = 0;
        for (size_t k = 0; k < P.nl; k++)
            if (pcell(&P, L, P.li[k], P.lj[k])->cls != x->reg_cls)
                order[no++] = (int)k;
        for (size_t k = 0; k < P.nl; k++)
            if (pcell(&P, L, P.li[k], P.lj[k])->cls == x->reg_cls)
                order[no++] = (int)k;
        iplacement_t pl;
        patch_place(&pl, &P, L, x, order);
        /* unique: one placement with every cell on the target, and no other that a single
         * clutter blob (one cell off the target) could explain. A best placement with cells off
         * the target is refused too: in a mirror view the (wrong) best one is of that kind. */
        int unique = pl.nbest == 1 && pl.nnear == 0 && pl.best.soft == 0;
        /* Symmetric: several placements, each with every cell on the target and the patch as
         * large as the target, so each labels every circle; the patch's cells then map onto the
         * circles one to one, class for class, under each, and the rotation between any two is a
         * symmetry of the target's circle set with its kinds. Nothing one cell worse may compete
         * (clutter on the continuation would make that a question of position). */
        int symmetric = x->convention && !x->continues && pl.nbest >= 2 && pl.nbest <= MAX_ROTS &&
                        pl.nnear == 0 && pl.best.soft == 0 && P.nl == x->nc;
        rigcal_log(x->log, RIGCAL_LOG_DEBUG,
                   "identify: lattice patch of %zu blobs: %zu placements, %zu best (%zu off the "
                   "target), %zu one worse%s",
                   P.nl, pl.nvalid, pl.nbest, pl.best.soft, pl.nnear,
                   symmetric ? ": the target whole, up to its symmetry" : "");
        /* a placement without a usable homography leaves the patch ambiguous, as without the
         * convention */
        if (symmetric && nsym == 0 && convention_pick(symlab, tmp, &P, L, x, &pl) != 0)
            symmetric = 0;
        if (symmetric) {
            if (nsym == 0)
                sym_order = pl.nbest;
            nsym++;
        } else if (unique && nunique < 2) {
            place_labels(lab[nunique], &P, L, x, &pl.best);
            nunique++;
        } else if (unique) {
            nunique++;
        } else if (P.nl - pl.best.soft > best_other ||
                   (P.nl - pl.best.soft == best_other && pl.nvalid > 0 && best_other_kind < 0)) {
            best_other = pl.nvalid > 0 ? P.nl - pl.best.soft : P.nl;
            best_other_kind = pl.unmarked                      ? 3
                              : pl.nvalid == 0                 ? -1
                              : pl.nbest == 1 && pl.nnear == 0 ? 1
                                                               : 0;
            best_nplace = pl.nbest + pl.nnear;
            best_soft = pl.best.soft;
        }
        /* keep the claims: a blob belongs to one patch */
        patch_reset(&P, L, claimed, 0);
    }

    if (nsym > 0 && (nsym > 1 || nunique > 0)) {
        snprintf(res->reason, sizeof res->reason,
                 "not found: %zu separate lattices each fit the target (two targets in view?)",
                 nsym + nunique);
        st = RIGCAL_STATUS_NOTFOUND;
        goto done;
    }
    if (x->relaxed && (nsym == 1 || nunique == 1)) {
        int rc = radial_consistent(x, nsym == 1 ? symlab : lab[0]);
        if (rc < 0)
            goto done;
        if (!rc) {
            snprintf(res->reason, sizeof res->reason,
                     "not found: no lattice of the whole target fits one homography and one "
                     "radial term");
            st = RIGCAL_STATUS_NOTFOUND;
            goto done;
        }
    }
    if (nsym == 1) {
        for (size_t k = 0; k < x->nc; k++)
            out[k] = symlab[k];
        res->n_identified = x->nc;
        res->complete = 1;
        res->orientation_by_convention = 1;
        res->symmetry_order = (int32_t)sym_order;
        fit_result_homography(res->homography, x, out);
        st = RIGCAL_STATUS_OK;
        goto done;
    }
    if (nunique >= 2) {
        int merged = 0;
        /* the relaxed pass takes the whole target in one patch only */
        if (nunique == 2 && !x->relaxed) {
            int disjoint = 1;
            for (size_t k = 0; k < x->nc; k++) {
                if (lab[0][k] >= 0 && lab[1][k] >= 0)
                    disjoint = 0;
                if (lab[0][k] < 0)
                    lab[0][k] = lab[1][k];
            }
            if (disjoint && nearest_mm(&nn, x))
                goto done;
            merged = disjoint && labels_consistent(x, lab[0], nn);
        }
        if (!merged) {
            snprintf(res->reason, sizeof res->reason,
                     "not found: %zu separate lattices each fit the target (two targets in view?)",
                     nunique);
            st = RIGCAL_STATUS_NOTFOUND;
            goto done;
        }
        nunique = 1;
    }
    if (nunique == 1) {
        size_t n = 0;
        for (size_t k = 0; k < x->nc; k++) {
            out[k] = lab[0][k];
            n += lab[0][k] >= 0;
        }
        res->n_identified = n;
        res->complete = n == x->nc;
        res->symmetry_order = 1;
        fit_result_homography(res->homography, x, out);
        if (!res->complete)
            snprintf(res->reason, sizeof res->reason,
                     "partial: %zu of %zu circles; %zu not seen (out of view, cut by the border, "
                     "occluded or rejected)",
                     n, x->nc, x->nc - n);
        st = RIGCAL_STATUS_OK;
        goto done;
    }
    st = RIGCAL_STATUS_NOTFOUND;
    int nmark = 0;
    for (size_t k = 0; k < x->nc; k++)
        nmark += x->circle_cls[k] != x->reg_cls;
    if (best_other_kind == 3)
        snprintf(res->reason, sizeof res->reason,
                 "not found: position ambiguous (a lattice of %zu circles without a visible "
                 "marker, on a plate whose lattice continues beyond the target)",
                 best_other);
    else if (best_other_kind == 0 && best_other == x->nc && !x->continues)
        snprintf(res->reason, sizeof res->reason,
                 "not found: orientation ambiguous (grid has %d° symmetry and %s)",
                 (int)(360 / (best_nplace > 0 ? best_nplace : 1)),
                 nmark ? "no marker visible" : "no marker");
    else if (best_other_kind == 0)
        snprintf(res->reason, sizeof res->reason,
                 "not found: position ambiguous (a lattice of %zu circles without %s fits %zu "
                 "places on the target)",
                 best_other, nmark ? "a visible marker" : "markers", best_nplace);
    else if (best_other_kind == 1)
        snprintf(res->reason, sizeof res->reason,
                 "not found: the lattice of %zu circles fits the target only with %zu more blobs "
                 "off it (lattice-like clutter beside the target, or a mirror view)",
                 best_other, best_soft);
    else if (best_other_kind < 0)
        snprintf(res->reason, sizeof res->reason,
                 "not found: a lattice of %zu circles fits no placement on the target (mirror "
                 "view or another target?)",
                 best_other);
    else
        snprintf(res->reason, sizeof res->reason,
                 "not found: no lattice of the target's spacing among %zu blobs", x->nb);
done:
    return st;
}

/* ---- Point-set targets (cumcm2008, target files without a lattice) --------------------------
 * Four basis circles (the markers if there are at least four, else spread-out circles) are
 * assigned to blobs in turn; each step predicts the next from the ellipses' local affine frame
 * (E^1/2 with the rotation fixed by the previous blob and the mirror-free sign), then the four
 * give a homography that must predict every circle's ellipse (centre, size and shape) and at
 * least `need` of them must be found. Only a unique labelling is accepted. */

/* Whether blob `bi` can image circle `k` predicted as ellipse `el` within `tol` px. */
static int circle_match(const ictx_t *x, size_t k, size_t bi, const ig_ellipse_t *el, double tol)
{
    const iblob_t *b = &x->b[bi];
    const iclass_t *c = &x->cls[x->circle_cls[k]];
    if (c->ring != b->ring || (c->ring && fabs(b->inner - c->inner_ratio) > RING_RATIO_TOL))
        return 0;
    if (ig_len(b->c[0] - el->c[0], b->c[1] - el->c[1]) > tol)
        return 0;
    double size, aniso;
    if (ig_shape_compare(&size, &aniso, el->e, b->e))
        return 0;
    return aniso <= ANISO_TOL && fabs(size - 1.0) <= SIZE_TOL;
}

static int kind_ok(const ictx_t *x, size_t k, size_t bi)
{
    const iblob_t *b = &x->b[bi];
    const iclass_t *c = &x->cls[x->circle_cls[k]];
    return b->ok && c->ring == b->ring &&
           (!c->ring || fabs(b->inner - c->inner_ratio) <= RING_RATIO_TOL);
}

static double tri_area(const double a[2], const double b[2], const double c[2])
{
    return 0.5 * ((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]));
}

/* Labels every circle from homography `h`: the unique matching blob near each predicted ellipse,
 * within max_err of the circle's spacing while `h` is a first guess, or (`tight`) within
 * FINAL_TOL of the predicted ellipse's radius (at least FINAL_TOL_PX) once `h` is fitted to all
 * matches: a blob that merely happens to lie near where a circle would be cannot pass that.
 * Returns the number labelled, or -1 if the view is mirrored or degenerate. */
static long label_from_h(int32_t *lab, const ictx_t *x, const double h[9], const double *nn,
                         int tight)
{
    long n = 0;
    for (size_t k = 0; k < x->nc; k++) {
        lab[k] = -1;
        const rigcal_circle_t *c = &x->circles[k];
        ig_ellipse_t el;
        double jac[4];
        if (ig_homography_jacobian(jac, h, c->x, c->y))
            return -1;
        double det = jac[0] * jac[3] - jac[1] * jac[2];
        if (det * x->sign <= 0.0)
            return -1;
        if (ig_circle_image(&el, h, c->x, c->y, c->radius))
            continue;
        double tol = x->max_err * nn[k] * sqrt(fabs(det));
        if (tight) {
            double rp = sqrt(sqrt(fmax(0.0, el.e[0] * el.e[2] - el.e[1] * el.e[1])));
            tol = fmin(tol, fmax(FINAL_TOL_PX, FINAL_TOL * rp));
        }
        size_t idx[QUERY_CAP];
        size_t nq = grid_query(x, el.c, tol, idx, QUERY_CAP);
        if (nq > QUERY_CAP)
            continue;
        int32_t found = -1;
        for (size_t q = 0; q < nq; q++)
            if (circle_match(x, k, idx[q], &el, tol)) {
                if (found >= 0) {
                    found = -2;
                    break;
                }
                found = (int32_t)idx[q];
            }
        if (found >= 0) {
            lab[k] = found;
            n++;
        }
    }
    /* one blob, one circle */
    for (size_t k = 0; k < x->nc; k++)
        for (size_t j = k + 1; j < x->nc && lab[k] >= 0; j++)
            if (lab[j] == lab[k])
                return -1;
    return n;
}

/* Whether the ellipse `e` could image a circle of radius `r` under the local affine map `j`
 * (mm -> px): a loose test, as `j` is only an estimate under perspective. */
static int loose_shape(const double e[3], const double j[4], double r)
{
    double p[3] = {r * r * (j[0] * j[0] + j[1] * j[1]), r * r * (j[0] * j[2] + j[1] * j[3]),
                   r * r * (j[2] * j[2] + j[3] * j[3])};
    double size, aniso;
    if (ig_shape_compare(&size, &aniso, p, e))
        return 0;
    return size > 0.5 && size < 2.0 && aniso < 2.2;
}

/* Whether the homography through the four basis blobs predicts their own ellipses. */
static int basis_fits(const ictx_t *x, const double h[9], const size_t q[4], const size_t bs[4],
                      const double *nn)
{
    for (int k = 0; k < 4; k++) {
        const rigcal_circle_t *c = &x->circles[q[k]];
        ig_ellipse_t el;
        double jac[4];
        if (ig_circle_image(&el, h, c->x, c->y, c->radius) ||
            ig_homography_jacobian(jac, h, c->x, c->y))
            return 0;
        double det = jac[0] * jac[3] - jac[1] * jac[2];
        if (det * x->sign <= 0.0 ||
            !circle_match(x, q[k], bs[k], &el, x->max_err * nn[q[k]] * sqrt(fabs(det))))
            return 0;
    }
    return 1;
}

static rigcal_status_t identify_points(int32_t *out, rigcal_identify_result_t *res, ictx_t *x)
{
    size_t nc = x->nc;
    size_t nmark = 0;
    for (size_t k = 0; k < nc; k++)
        nmark += x->circles[k].marker != 0;
    int use_markers = nmark >= 4;
    if (nc < 5) {
        snprintf(res->reason, sizeof res->reason,
                 "not found: a target of %zu circles cannot be identified with certainty", nc);
        return RIGCAL_STATUS_NOTFOUND;
    }
    /* basis: the farthest pair, the circle making the largest triangle with it, then the one
     * maximising the smallest triangle of the four (no three nearly collinear) */
    size_t q[4] = {0, 0, 0, 0};
    double best = -1.0;
    for (size_t i = 0; i < nc; i++)
        for (size_t j = i + 1; j < nc; j++) {
            if (use_markers && (!x->circles[i].marker || !x->circles[j].marker))
                continue;
            double d = ig_len(x->circles[j].x - x->circles[i].x, x->circles[j].y - x->circles[i].y);
            if (d > best) {
                best = d;
                q[0] = i;
                q[1] = j;
            }
        }
    double pts[4][2];
    pts[0][0] = x->circles[q[0]].x;
    pts[0][1] = x->circles[q[0]].y;
    pts[1][0] = x->circles[q[1]].x;
    pts[1][1] = x->circles[q[1]].y;
    best = -1.0;
    for (size_t k = 0; k < nc; k++) {
        if (k == q[0] || k == q[1] || (use_markers && !x->circles[k].marker))
            continue;
        double p[2] = {x->circles[k].x, x->circles[k].y};
        double a = fabs(tri_area(pts[0], pts[1], p));
        if (a > best) {
            best = a;
            q[2] = k;
        }
    }
    pts[2][0] = x->circles[q[2]].x;
    pts[2][1] = x->circles[q[2]].y;
    best = -1.0;
    for (size_t k = 0; k < nc; k++) {
        if (k == q[0] || k == q[1] || k == q[2] || (use_markers && !x->circles[k].marker))
            continue;
        double p[2] = {x->circles[k].x, x->circles[k].y};
        double a = fmin(fmin(fabs(tri_area(pts[0], pts[1], p)), fabs(tri_area(pts[0], pts[2], p))),
                        fabs(tri_area(pts[1], pts[2], p)));
        if (a > best) {
            best = a;
            q[3] = k;
        }
    }
    pts[3][0] = x->circles[q[3]].x;
    pts[3][1] = x->circles[q[3]].y;
    double span = ig_len(pts[1][0] - pts[0][0], pts[1][1] - pts[0][1]);
    if (!(best > 1e-3 * span * span)) {
        snprintf(res->reason, sizeof res->reason,
                 "not found: the target's %s are collinear, no basis for identification",
                 use_markers ? "markers" : "circles");
        return RIGCAL_STATUS_NOTFOUND;
    }
    size_t need = nc <= 8 ? nc : (nc / 2 > 8 ? nc / 2 : 8);

    rigcal_status_t st = RIGCAL_STATUS_NOMEM;
    double *nn = NULL;
    int32_t *lab = ws_alloc(x->ws, nc * sizeof *lab);
    int32_t *first = ws_alloc(x->ws, nc * sizeof *first);
    size_t *cand[4] = {NULL, NULL, NULL, NULL};
    size_t ncand[4] = {0, 0, 0, 0};
    if (!lab || !first || nearest_mm(&nn, x))
        goto done;
    for (int s = 0; s < 4; s++) {
        cand[s] = ws_alloc(x->ws, (x->nb + 1) * sizeof *cand[s]);
        if (!cand[s])
            goto done;
        for (size_t b = 0; b < x->nb; b++)
            if (kind_ok(x, q[s], b))
                cand[s][ncand[s]++] = b;
    }

    size_t tests = 0, verified = 0, nfound = 0;
    int bounded = 0;
    double r[4];
    for (int s = 0; s < 4; s++)
        r[s] = x->circles[q[s]].radius;
    double q01[2] = {pts[1][0] - pts[0][0], pts[1][1] - pts[0][1]};
    double l01 = ig_len(q01[0], q01[1]);
    double a012 = tri_area(pts[0], pts[1], pts[2]);
    for (size_t i0 = 0; i0 < ncand[0] && !bounded; i0++) {
        const iblob_t *b0 = &x->b[cand[0][i0]];
        for (size_t i1 = 0; i1 < ncand[1] && !bounded; i1++) {
            size_t bi1 = cand[1][i1];
            if (bi1 == cand[0][i0])
                continue;
            const iblob_t *b1 = &x->b[bi1];
            double sc = (b0->s / r[0]) / (b1->s / r[1]), sz, an;
            if (sc < 0.4 || sc > 2.5 || ig_shape_compare(&sz, &an, b0->e, b1->e) || an > 2.2)
                continue;
            double d[2] = {b1->c[0] - b0->c[0], b1->c[1] - b0->c[1]};
            double em[3];
            for (int k = 0; k < 3; k++)
                em[k] = 0.5 * (b0->e[k] / (r[0] * r[0]) + b1->e[k] / (r[1] * r[1]));
            double ih[3], sh[3];
            ig_invsqrt2(ih, em);
            ig_sqrt2(sh, em);
            double w[2] = {ih[0] * d[0] + ih[1] * d[1], ih[1] * d[0] + ih[2] * d[1]};
            double lw = ig_len(w[0], w[1]);
            if (lw / l01 < 0.4 || lw / l01 > 2.5)
                continue;
            if (++tests > MAX_QUAD_TESTS) {
                bounded = 1;
                break;
            }
            /* J = E^1/2 Q with Q taking q01 to w's direction, det Q = sign */
            double pw = atan2(w[1], w[0]), pq = atan2(q01[1], q01[0]);
            double Q[4];
            if (x->sign > 0) {
                double t = pw - pq;
                Q[0] = cos(t);
                Q[1] = -sin(t);
                Q[2] = sin(t);
                Q[3] = cos(t);
            } else {
                /* Rot(pw) diag(1,-1) Rot(-pq) */
                double t = pw + pq;
                Q[0] = cos(t);
                Q[1] = sin(t);
                Q[2] = sin(t);
                Q[3] = -cos(t);
            }
            double J[4] = {sh[0] * Q[0] + sh[1] * Q[2], sh[0] * Q[1] + sh[1] * Q[3],
                           sh[1] * Q[0] + sh[2] * Q[2], sh[1] * Q[1] + sh[2] * Q[3]};
            double jl = ig_len(J[0] * q01[0] + J[1] * q01[1], J[2] * q01[0] + J[3] * q01[1]);
            double f = ig_len(d[0], d[1]) / jl;
            for (int k = 0; k < 4; k++)
                J[k] *= f;
            double qm[2] = {0.5 * (pts[0][0] + pts[1][0]), 0.5 * (pts[0][1] + pts[1][1])};
            double pm[2] = {0.5 * (b0->c[0] + b1->c[0]), 0.5 * (b0->c[1] + b1->c[1])};
            double v2[2] = {pts[2][0] - qm[0], pts[2][1] - qm[1]};
            double p2[2] = {pm[0] + J[0] * v2[0] + J[1] * v2[1],
                            pm[1] + J[2] * v2[0] + J[3] * v2[1]};
            double tol2 = 0.7 * ig_len(p2[0] - pm[0], p2[1] - pm[1]);
            size_t idx2[QUERY_CAP];
            size_t n2 = grid_query(x, p2, tol2, idx2, QUERY_CAP);
            if (n2 > QUERY_CAP)
                n2 = QUERY_CAP;
            for (size_t i2 = 0; i2 < n2 && !bounded; i2++) {
                size_t bi2 = idx2[i2];
                if (bi2 == cand[0][i0] || bi2 == bi1 || !kind_ok(x, q[2], bi2))
                    continue;
                const iblob_t *b2 = &x->b[bi2];
                if (!loose_shape(b2->e, J, r[2]))
                    continue;
                if (tri_area(b0->c, b1->c, b2->c) * a012 * x->sign <= 0.0)
                    continue;
                /* exact affine from the three: p = A (q - q0) + p0 */
                double m1[2] = {pts[1][0] - pts[0][0], pts[1][1] - pts[0][1]};
                double m2[2] = {pts[2][0] - pts[0][0], pts[2][1] - pts[0][1]};
                double dm = m1[0] * m2[1] - m1[1] * m2[0];
                double e1[2] = {b1->c[0] - b0->c[0], b1->c[1] - b0->c[1]};
                double e2[2] = {b2->c[0] - b0->c[0], b2->c[1] - b0->c[1]};
                double v3[2] = {pts[3][0] - pts[0][0], pts[3][1] - pts[0][1]};
                double c1 = (v3[0] * m2[1] - v3[1] * m2[0]) / dm;
                double c2 = (m1[0] * v3[1] - m1[1] * v3[0]) / dm;
                double p3[2] = {b0->c[0] + c1 * e1[0] + c2 * e2[0],
                                b0->c[1] + c1 * e1[1] + c2 * e2[1]};
                double tol3 = 0.5 * fmax(ig_len(e1[0], e1[1]), ig_len(e2[0], e2[1]));
                /* the affine map's linear part, for the shape of the fourth */
                double ja[4] = {
                    (e1[0] * m2[1] - e2[0] * m1[1]) / dm, (e2[0] * m1[0] - e1[0] * m2[0]) / dm,
                    (e1[1] * m2[1] - e2[1] * m1[1]) / dm, (e2[1] * m1[0] - e1[1] * m2[0]) / dm};
                size_t idx3[QUERY_CAP];
                size_t n3 = grid_query(x, p3, tol3, idx3, QUERY_CAP);
                if (n3 > QUERY_CAP)
                    n3 = QUERY_CAP;
                for (size_t i3 = 0; i3 < n3; i3++) {
                    size_t bi3 = idx3[i3];
                    if (bi3 == cand[0][i0] || bi3 == bi1 || bi3 == bi2 || !kind_ok(x, q[3], bi3) ||
                        !loose_shape(x->b[bi3].e, ja, r[3]))
                        continue;
                    const double *c3 = x->b[bi3].c;
                    if (tri_area(b0->c, b1->c, c3) * tri_area(pts[0], pts[1], pts[3]) * x->sign <=
                            0.0 ||
                        tri_area(b0->c, b2->c, c3) * tri_area(pts[0], pts[2], pts[3]) * x->sign <=
                            0.0 ||
                        tri_area(b1->c, b2->c, c3) * tri_area(pts[1], pts[2], pts[3]) * x->sign <=
                            0.0)
                        continue;
                    if (++verified > MAX_QUAD_VERIFY) {
                        bounded = 1;
                        break;
                    }
                    double src[4][2], dst[4][2];
                    size_t bs[4] = {cand[0][i0], bi1, bi2, bi3};
                    for (int k = 0; k < 4; k++) {
                        src[k][0] = pts[k][0];
                        src[k][1] = pts[k][1];
                        dst[k][0] = x->b[bs[k]].c[0];
                        dst[k][1] = x->b[bs[k]].c[1];
                    }
                    double h[9];
                    if (ig_homography_fit(h, (const double(*)[2])src, (const double(*)[2])dst, NULL,
                                          4) ||
                        !basis_fits(x, h, q, bs, nn))
                        continue;
                    long nl = 0;
                    for (int it = 0; it < 3; it++) {
                        nl = label_from_h(lab, x, h, nn, it == 2);
                        if (nl < 4 || fit_result_homography(h, x, lab))
                            break;
                    }
                    if (nl < (long)need)
                        continue;
                    nl = label_from_h(lab, x, h, nn, 1);
                    if (nl < (long)need || lab[q[0]] != (int32_t)bs[0] ||
                        lab[q[1]] != (int32_t)bs[1] || lab[q[2]] != (int32_t)bs[2] ||
                        lab[q[3]] != (int32_t)bs[3])
                        continue;
                    if (nfound == 0) {
                        memcpy(first, lab, nc * sizeof *lab);
                        nfound = 1;
                    } else if (memcmp(first, lab, nc * sizeof *lab) != 0) {
                        nfound++;
                    }
                }
            }
        }
    }
    if (bounded) {
        snprintf(res->reason, sizeof res->reason,
                 "not found: search bound reached (%zu blobs are too many candidates)", x->nb);
        st = RIGCAL_STATUS_NOTFOUND;
    } else if (nfound == 0) {
        snprintf(res->reason, sizeof res->reason,
                 "not found: no mirror-free view of the target's %zu circles fits the %zu blobs "
                 "(at least %zu must be seen)",
                 nc, x->nb, need);
        st = RIGCAL_STATUS_NOTFOUND;
    } else if (nfound > 1) {
        snprintf(res->reason, sizeof res->reason,
                 "not found: %zu different labellings fit (two targets in view?)", nfound);
        st = RIGCAL_STATUS_NOTFOUND;
    } else {
        size_t n = 0;
        for (size_t k = 0; k < nc; k++) {
            out[k] = first[k];
            n += first[k] >= 0;
        }
        res->n_identified = n;
        res->complete = n == nc;
        res->symmetry_order = 1;
        fit_result_homography(res->homography, x, out);
        if (!res->complete)
            snprintf(res->reason, sizeof res->reason,
                     "partial: %zu of %zu circles; %zu not seen (out of view, cut by the border, "
                     "occluded or rejected)",
                     n, nc, nc - n);
        st = RIGCAL_STATUS_OK;
    }
done:
    return st;
}

/* ---- Entry points ---------------------------------------------------------------------------- */

void rigcal_identify_params_init(rigcal_identify_params_t *params)
{
    if (!params)
        return;
    memset(params, 0, sizeof *params);
    params->max_prediction_error = 0.25;
    params->symmetric_convention = 1;
}

rigcal_status_t rigcal_identify(int32_t *blob_of_circle, size_t capacity,
                                rigcal_identify_result_t *result, const rigcal_blob_t *blobs,
                                size_t n_blobs, const rigcal_target_t *target,
                                const rigcal_identify_params_t *params)
{
    return rigcal_identify_ws(NULL, blob_of_circle, capacity, result, blobs, n_blobs, target,
                              params);
}

rigcal_status_t rigcal_identify_ws(rigcal_identify_workspace_t *workspace, int32_t *blob_of_circle,
                                   size_t capacity, rigcal_identify_result_t *result,
                                   const rigcal_blob_t *blobs, size_t n_blobs,
                                   const rigcal_target_t *target,
                                   const rigcal_identify_params_t *params)
{
    if (!result)
        return RIGCAL_STATUS_INVAL;
    memset(result, 0, sizeof *result);
    rigcal_identify_params_t defaults;
    rigcal_identify_params_init(&defaults);
    if (!params)
        params = &defaults;
    if (!blob_of_circle || !target || (n_blobs > 0 && !blobs) ||
        !(params->max_prediction_error > 0.0 && params->max_prediction_error <= 0.5) ||
        n_blobs > (size_t)INT32_MAX) {
        snprintf(result->reason, sizeof result->reason, "invalid argument");
        return RIGCAL_STATUS_INVAL;
    }
    ictx_t x;
    memset(&x, 0, sizeof x);
    x.circles = rigcal_target_circles(target, &x.nc);
    if (!x.circles || x.nc == 0 || rigcal_target_get_info(&x.info, target) != RIGCAL_STATUS_OK) {
        snprintf(result->reason, sizeof result->reason, "invalid argument: empty target");
        return RIGCAL_STATUS_INVAL;
    }
    if (capacity < x.nc) {
        snprintf(result->reason, sizeof result->reason,
                 "blob_of_circle holds %zu entries, the target has %zu circles", capacity, x.nc);
        return RIGCAL_STATUS_RANGE;
    }
    for (size_t k = 0; k < x.nc; k++)
        blob_of_circle[k] = -1;
    x.max_err = params->max_prediction_error;
    x.convention = params->symmetric_convention != 0;
    x.continues = x.info.lattice_continues != 0;
    x.log = &params->log;
    x.sign = x.info.front_z > 0 ? -1 : 1;
    x.nb = n_blobs;

    rigcal_identify_workspace_t local = {NULL, NULL};
    x.ws = workspace ? workspace : &local;
    ws_begin(x.ws);
    rigcal_status_t st = RIGCAL_STATUS_NOMEM;
    iblob_t *ib = ws_alloc(x.ws, (n_blobs + 1) * sizeof *ib);
    x.circle_cls = ws_alloc(x.ws, x.nc * sizeof *x.circle_cls);
    ilat_t L;
    memset(&L, 0, sizeof L);
    L.mn = ws_alloc(x.ws, 2 * x.nc * sizeof *L.mn);
    if (!ib || !x.circle_cls || !L.mn)
        goto done;
    size_t nvalid = 0;
    for (size_t k = 0; k < n_blobs; k++) {
        prep_blob(&ib[k], &blobs[k]);
        nvalid += (size_t)ib[k].ok;
    }
    x.b = ib;
    int cl = build_classes(&x);
    if (cl == -1) {
        snprintf(result->reason, sizeof result->reason,
                 "not supported: the target has more than %d kinds of circle", MAX_CLASSES);
        st = RIGCAL_STATUS_UNSUPPORTED;
        goto done;
    }
    if (cl == -2) {
        snprintf(result->reason, sizeof result->reason,
                 "not supported: marker circles too similar to tell apart in an image (radii "
                 "must differ by a factor over %.2f, ring holes by over %.2f of the radius)",
                 1.0 + 2.0 * SIZE_TOL + 0.02, 2.0 * RING_RATIO_TOL + 0.02);
        st = RIGCAL_STATUS_UNSUPPORTED;
        goto done;
    }
    if (nvalid < 3) {
        snprintf(result->reason, sizeof result->reason, "not found: %zu usable blobs", nvalid);
        st = RIGCAL_STATUS_NOTFOUND;
        goto done;
    }
    if (grid_build(&x))
        goto done;
    int lat = x.info.layout != RIGCAL_TARGET_CUMCM2008 ? lattice_build(&L, &x) : -1;
    if (lat == -2)
        goto done;
    if (lat == 0) {
        st = identify_lattice(blob_of_circle, result, &x, &L);
        /* Fails where a lens bends the lattice beyond the local predictions; a target of one
         * circle kind seen whole may still be found by the relaxed pass. Its result is kept
         * only when it is complete: otherwise the first pass's reason stands. */
        if (st == RIGCAL_STATUS_NOTFOUND && x.ncls == 1 && !x.cls[0].ring && !x.continues) {
            rigcal_identify_result_t relaxed;
            memset(&relaxed, 0, sizeof relaxed);
            x.relaxed = 1;
            rigcal_status_t st2 = identify_lattice(blob_of_circle, &relaxed, &x, &L);
            if (st2 == RIGCAL_STATUS_NOMEM || (st2 == RIGCAL_STATUS_OK && relaxed.complete)) {
                *result = relaxed;
                st = st2;
            }
        }
    } else
        st = identify_points(blob_of_circle, result, &x);
    if (st == RIGCAL_STATUS_NOTFOUND || st == RIGCAL_STATUS_NOMEM) {
        for (size_t k = 0; k < x.nc; k++)
            blob_of_circle[k] = -1;
        result->n_identified = 0;
        result->complete = 0;
        result->orientation_by_convention = 0;
        result->symmetry_order = 0;
        memset(result->homography, 0, sizeof result->homography);
    }
    rigcal_log(x.log, RIGCAL_LOG_DEBUG, "identify: %s, %zu of %zu circles (%s)",
               rigcal_status_name(st), result->n_identified, x.nc, result->reason);
done:
    if (st == RIGCAL_STATUS_NOMEM)
        snprintf(result->reason, sizeof result->reason, "out of memory");
    ws_free_chunks(&local);
    return st;
}
