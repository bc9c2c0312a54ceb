/* SPDX-License-Identifier: MIT */
/* Tests of rigcal_identify: exact cases, bad input, and random projected scenes (zero mislabels).
 */
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include <cmocka.h>

#include "custom_rings_target.h"
#include "rigcal/detect.h"

#ifndef IDENT_SCENES_PER_CLASS
#define IDENT_SCENES_PER_CLASS 60 /* per target and scenario class; the soak raises it */
#endif
#ifndef IDENT_SEED_BASE
#define IDENT_SEED_BASE 0 /* the soak draws other scenes */
#endif

/* ---- A deterministic RNG (splitmix64) --------------------------------------------------- */

typedef struct {
    uint64_t s;
} rng_t;

static uint64_t rng_next(rng_t *r)
{
    uint64_t z = (r->s += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
}

static double urand(rng_t *r)
{
    return (double)(rng_next(r) >> 11) * (1.0 / 9007199254740992.0);
}

static double uniform(rng_t *r, double a, double b)
{
    return a + (b - a) * urand(r);
}

static double gauss(rng_t *r)
{
    double u = urand(r), v = urand(r);
    return sqrt(-2.0 * log(u + 1e-300)) * cos(2.0 * M_PI * v);
}

/* ---- The test's own pinhole projection of circles ------------------------------------------ */

static void mat3_mul(double o[9], const double a[9], const double b[9])
{
    double t[9];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            t[i * 3 + j] = a[i * 3] * b[j] + a[i * 3 + 1] * b[3 + j] + a[i * 3 + 2] * b[6 + j];
    memcpy(o, t, sizeof t);
}

static int mat3_inv(double o[9], const double m[9])
{
    double det = m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6]) +
                 m[2] * (m[3] * m[7] - m[4] * m[6]);
    if (fabs(det) < 1e-300)
        return -1;
    o[0] = (m[4] * m[8] - m[5] * m[7]) / det;
    o[1] = (m[2] * m[7] - m[1] * m[8]) / det;
    o[2] = (m[1] * m[5] - m[2] * m[4]) / det;
    o[3] = (m[5] * m[6] - m[3] * m[8]) / det;
    o[4] = (m[0] * m[8] - m[2] * m[6]) / det;
    o[5] = (m[2] * m[3] - m[0] * m[5]) / det;
    o[6] = (m[3] * m[7] - m[4] * m[6]) / det;
    o[7] = (m[1] * m[6] - m[0] * m[7]) / det;
    o[8] = (m[0] * m[4] - m[1] * m[3]) / det;
    return 0;
}

/* Rotation about unit axis k by angle t (Rodrigues). */
static void rot_axis(double R[9], const double k[3], double t)
{
    double c = cos(t), s = sin(t), v = 1.0 - c;
    R[0] = c + k[0] * k[0] * v;
    R[1] = k[0] * k[1] * v - k[2] * s;
    R[2] = k[0] * k[2] * v + k[1] * s;
    R[3] = k[1] * k[0] * v + k[2] * s;
    R[4] = c + k[1] * k[1] * v;
    R[5] = k[1] * k[2] * v - k[0] * s;
    R[6] = k[2] * k[0] * v - k[1] * s;
    R[7] = k[2] * k[1] * v + k[0] * s;
    R[8] = c + k[2] * k[2] * v;
}

typedef struct {
    double f, cx, cy;
    int w, h;
    double R[9], t[3]; /* camera <- target */
    int mirror;        /* project the target's mirror image (x -> -x) */
} view_t;

/* Ellipse (centre, semi-axes major/minor, angle) imaging the circle; -1 if not an ellipse in front
 * of the camera. */
static int project_circle(double c[2], double ax[2], double *ang, const view_t *v, double x,
                          double y, double r)
{
    double xs = v->mirror ? -x : x;
    /* every point of the circle must lie in front of the camera */
    double zc = v->R[6] * xs + v->R[7] * y + v->t[2];
    if (zc - r * hypot(v->R[6], v->R[7]) < 1e-3 * zc || zc <= 0.0)
        return -1;
    double K[9] = {v->f, 0, v->cx, 0, v->f, v->cy, 0, 0, 1};
    double M[9] = {v->R[0], v->R[1], v->t[0], v->R[3], v->R[4], v->t[1], v->R[6], v->R[7], v->t[2]};
    if (v->mirror) {
        M[0] = -M[0];
        M[3] = -M[3];
        M[6] = -M[6];
        xs = x;
    }
    double H[9], Hi[9];
    mat3_mul(H, K, M);
    if (mat3_inv(Hi, H))
        return -1;
    double C[9] = {1, 0, -xs, 0, 1, -y, -xs, -y, xs * xs + y * y - r * r};
    double T[9], Q[9], HiT[9];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            HiT[i * 3 + j] = Hi[j * 3 + i];
    mat3_mul(T, C, Hi);
    mat3_mul(Q, HiT, T);
    double A = Q[0], B = 0.5 * (Q[1] + Q[3]), Cc = Q[4];
    double D = 0.5 * (Q[2] + Q[6]), E = 0.5 * (Q[5] + Q[7]), F = Q[8];
    double det = A * Cc - B * B;
    if (!(det > 0.0) && !(det < 0.0))
        return -1;
    c[0] = (B * E - Cc * D) / det;
    c[1] = (B * D - A * E) / det;
    double k = -(D * c[0] + E * c[1] + F);
    double s0 = A / k, s1 = B / k, s2 = Cc / k;
    double tr = s0 + s2, dt = s0 * s2 - s1 * s1;
    if (!(dt > 0.0) || !(tr > 0.0))
        return -1;
    double disc = sqrt(fmax(0.0, 0.25 * tr * tr - dt));
    double l_small = 0.5 * tr - disc, l_big = 0.5 * tr + disc;
    ax[0] = 1.0 / sqrt(l_small);
    ax[1] = 1.0 / sqrt(l_big);
    /* major axis: eigenvector of S for the small eigenvalue */
    *ang = 0.5 * atan2(2.0 * s1, s0 - s2) + 0.5 * M_PI;
    return 0;
}

static void make_blob(rigcal_blob_t *b, rng_t *rng, const double c[2], const double ax[2],
                      double ang, double sigma, int ring, double inner_ratio)
{
    memset(b, 0, sizeof *b);
    b->ellipse[0] = c[0] + sigma * gauss(rng);
    b->ellipse[1] = c[1] + sigma * gauss(rng);
    double a = ax[0] * (1.0 + 0.01 * gauss(rng)) + 0.05 * gauss(rng);
    double bb = ax[1] * (1.0 + 0.01 * gauss(rng)) + 0.05 * gauss(rng);
    if (bb > a) {
        double t = a;
        a = bb;
        bb = t;
        ang += 0.5 * M_PI;
    }
    b->axes[0] = fmax(a, 0.5);
    b->axes[1] = fmax(bb, 0.5);
    b->angle = fmod(ang + 0.01 * gauss(rng) + 4.0 * M_PI, M_PI);
    double ct = cos(b->angle), st = sin(b->angle);
    double ia = 1.0 / (b->axes[0] * b->axes[0]), ib = 1.0 / (b->axes[1] * b->axes[1]);
    double qa = ct * ct * ia + st * st * ib, qb = 2.0 * ct * st * (ia - ib),
           qc = st * st * ia + ct * ct * ib;
    double u = b->ellipse[0], v = b->ellipse[1];
    double con[6] = {qa,
                     qb,
                     qc,
                     -2 * qa * u - qb * v,
                     -2 * qc * v - qb * u,
                     qa * u * u + qb * u * v + qc * v * v - 1.0};
    double n = 0;
    for (int k = 0; k < 6; k++)
        n += con[k] * con[k];
    for (int k = 0; k < 6; k++)
        b->conic[k] = con[k] / sqrt(n);
    b->residual_px = 0.05;
    b->cov[0] = b->cov[3] = sigma * sigma;
    b->area_px = M_PI * b->axes[0] * b->axes[1];
    b->contrast = 80.0;
    b->n_edges = (int32_t)(2.0 * M_PI * sqrt(b->axes[0] * b->axes[1]));
    b->ring = ring;
    b->inner_ratio = ring ? inner_ratio * (1.0 + 0.02 * gauss(rng)) : 0.0;
}

/* ---- Scenes ---------------------------------------------------------------------------------- */

enum { SC_FULL, SC_CLUTTER, SC_PARTIAL, SC_MIRROR, SC_TWO, SC_COUNT };
static const char *const sc_name[SC_COUNT] = {"full view", "cluttered", "partial+clutter", "mirror",
                                              "two targets"};

#define MAX_BLOBS 4096

typedef struct {
    rigcal_blob_t blobs[MAX_BLOBS];
    int32_t owner[MAX_BLOBS];  /* instance (0, 1) of the target, -1 clutter */
    int32_t circle[MAX_BLOBS]; /* circle index for target blobs */
    size_t n;
    size_t visible[2];
    double tilt, r_px; /* of the scene's pose, for failure reports */
} scene_t;

#define MAX_SYM 12

typedef struct {
    const rigcal_circle_t *c;
    size_t n;
    rigcal_target_info_t info;
    double cxy[2]; /* centre of the circle set, mm */
    double extent; /* largest distance from the centre, mm */
    double r_reg;
    /* The target's rotation symmetries, found here independently of the library: rotations by
     * sym_angle[g] about the centroid of the circle centres `ctr` that map every circle onto one of
     * the same kind, radius and hole; sym[g][k] is the circle that circle k lands on. g = 0 is
     * the identity; nsym is the order of the symmetry group. */
    double ctr[2];
    size_t nsym;
    double sym_angle[MAX_SYM];
    int32_t *sym[MAX_SYM];
} tgt_t;

static int same_kind(const rigcal_circle_t *a, const rigcal_circle_t *b)
{
    return a->kind == b->kind && fabs(a->radius - b->radius) <= 1e-9 * a->radius &&
           fabs(a->inner_radius - b->inner_radius) <= 1e-9 * a->radius;
}

static void tgt_symmetries(tgt_t *t)
{
    t->ctr[0] = t->ctr[1] = 0.0;
    for (size_t k = 0; k < t->n; k++) {
        t->ctr[0] += t->c[k].x / (double)t->n;
        t->ctr[1] += t->c[k].y / (double)t->n;
    }
    t->nsym = 0;
    for (int q = 0; q < MAX_SYM; q++) {
        double a = q * M_PI / 6.0, ca = cos(a), sa = sin(a);
        int32_t *perm = malloc(t->n * sizeof *perm);
        assert_non_null(perm);
        int ok = 1;
        for (size_t k = 0; k < t->n && ok; k++) {
            double dx = t->c[k].x - t->ctr[0], dy = t->c[k].y - t->ctr[1];
            double px = t->ctr[0] + ca * dx - sa * dy, py = t->ctr[1] + sa * dx + ca * dy;
            perm[k] = -1;
            for (size_t j = 0; j < t->n; j++)
                if (hypot(t->c[j].x - px, t->c[j].y - py) < 1e-6 * t->extent &&
                    same_kind(&t->c[j], &t->c[k]))
                    perm[k] = (int32_t)j;
            ok = perm[k] >= 0;
        }
        if (!ok) {
            free(perm);
            continue;
        }
        t->sym_angle[t->nsym] = a;
        t->sym[t->nsym++] = perm;
    }
    assert_true(t->nsym >= 1 && t->sym_angle[0] == 0.0);
}

static void tgt_free(tgt_t *t)
{
    for (size_t g = 0; g < t->nsym; g++)
        free(t->sym[g]);
    t->nsym = 0;
}

static void tgt_init(tgt_t *t, const rigcal_target_t *target)
{
    t->c = rigcal_target_circles(target, &t->n);
    assert_int_equal(rigcal_target_get_info(&t->info, target), RIGCAL_STATUS_OK);
    double x0 = INFINITY, y0 = INFINITY, x1 = -INFINITY, y1 = -INFINITY;
    for (size_t k = 0; k < t->n; k++) {
        x0 = fmin(x0, t->c[k].x - t->c[k].radius);
        x1 = fmax(x1, t->c[k].x + t->c[k].radius);
        y0 = fmin(y0, t->c[k].y - t->c[k].radius);
        y1 = fmax(y1, t->c[k].y + t->c[k].radius);
    }
    t->cxy[0] = 0.5 * (x0 + x1);
    t->cxy[1] = 0.5 * (y0 + y1);
    t->extent = 0.5 * hypot(x1 - x0, y1 - y0);
    t->r_reg = t->info.radius > 0 ? t->info.radius : t->c[0].radius;
    tgt_symmetries(t);
}

/* A random pose: in-plane rotation, tilt up to 70 degrees about a random in-plane axis, distance
 * from the wanted size of a regular circle (px), target centre at normalised image point (nx, ny).
 * The print faces the camera (front_z) unless the view is a mirror one. */
static void random_view(view_t *v, rng_t *rng, const tgt_t *t, double r_px, double nx, double ny,
                        double tilt)
{
    v->w = 1280;
    v->h = 960;
    v->f = uniform(rng, 700.0, 2200.0);
    v->cx = 639.5 + uniform(rng, -20, 20);
    v->cy = 479.5 + uniform(rng, -20, 20);
    double base[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
    if (t->info.front_z > 0) {
        base[4] = -1;
        base[8] = -1;
    }
    double zaxis[3] = {0, 0, 1};
    double Rz[9], Rt[9], tmp[9];
    rot_axis(Rz, zaxis, uniform(rng, 0, 2 * M_PI));
    double phi = uniform(rng, 0, 2 * M_PI);
    double axis[3] = {cos(phi), sin(phi), 0};
    rot_axis(Rt, axis, tilt);
    mat3_mul(tmp, Rz, base);
    mat3_mul(v->R, Rt, tmp);
    double z = v->f * t->r_reg / r_px * sqrt(cos(tilt));
    double c[3] = {v->R[0] * t->cxy[0] + v->R[1] * t->cxy[1],
                   v->R[3] * t->cxy[0] + v->R[4] * t->cxy[1],
                   v->R[6] * t->cxy[0] + v->R[7] * t->cxy[1]};
    v->t[0] = nx * z - c[0];
    v->t[1] = ny * z - c[1];
    v->t[2] = z - c[2];
    v->mirror = 0;
}

/* Projects the target into the scene: circles cut by the border, too small or too thin (axis
 * ratio under 0.2, the detector's default) are not blobs (the detector rejects them); `drop` is the
 * chance a visible circle is occluded. Returns the number of circles that are blobs; `allin` tells
 * whether every circle was in view. */
static size_t add_target(scene_t *s, rng_t *rng, const tgt_t *t, const view_t *v, int inst,
                         double drop, double sigma, int *allin, double (*dropped)[4],
                         size_t *ndropped)
{
    size_t n = 0;
    *allin = 1;
    for (size_t k = 0; k < t->n; k++) {
        double c[2], ax[2], ang;
        if (project_circle(c, ax, &ang, v, t->c[k].x, t->c[k].y, t->c[k].radius)) {
            *allin = 0;
            continue;
        }
        int cut = c[0] - ax[0] < 1.0 || c[1] - ax[0] < 1.0 || c[0] + ax[0] > v->w - 2.0 ||
                  c[1] + ax[0] > v->h - 2.0 || ax[1] < 1.5 || ax[1] < 0.2 * ax[0];
        if (cut)
            *allin = 0;
        if (cut || urand(rng) < drop || s->n >= MAX_BLOBS) {
            if (dropped && *ndropped < 256) {
                dropped[*ndropped][0] = c[0];
                dropped[*ndropped][1] = c[1];
                dropped[*ndropped][2] = ax[0];
                dropped[*ndropped][3] = cut;
                (*ndropped)++;
            }
            continue;
        }
        int ring = t->c[k].kind == RIGCAL_CIRCLE_RING;
        make_blob(&s->blobs[s->n], rng, c, ax, ang, sigma, ring,
                  ring ? t->c[k].inner_radius / t->c[k].radius : 0.0);
        s->owner[s->n] = inst;
        s->circle[s->n] = (int32_t)k;
        s->n++;
        n++;
    }
    return n;
}

/* Random ellipses that overlap no other blob and no circle cut by the border (which is there,
 * just not a blob); some copy the size of a target blob. Clutter that would be indistinguishable
 * from an occluded circle (its place and size) is not generated: no method can tell them apart. */
static void add_clutter(scene_t *s, rng_t *rng, size_t count, int w, int h,
                        const double (*dropped)[4], size_t ndropped)
{
    size_t ntarget = s->n;
    for (size_t q = 0, tries = 0; q < count && tries < 20 * count && s->n < MAX_BLOBS; tries++) {
        double ax[2], ang = uniform(rng, 0, M_PI);
        if (ntarget > 0 && urand(rng) < 0.4) {
            const rigcal_blob_t *tb = &s->blobs[rng_next(rng) % ntarget];
            ax[0] = tb->axes[0];
            ax[1] = tb->axes[1];
            if (urand(rng) < 0.5)
                ang = tb->angle;
        } else {
            ax[0] = exp(uniform(rng, log(2.0), log(150.0)));
            ax[1] = ax[0] * uniform(rng, 0.25, 1.0);
        }
        double c[2] = {uniform(rng, ax[0], w - ax[0]), uniform(rng, ax[0], h - ax[0])};
        int ok = 1;
        for (size_t k = 0; k < s->n && ok; k++)
            ok = hypot(c[0] - s->blobs[k].ellipse[0], c[1] - s->blobs[k].ellipse[1]) >
                 ax[0] + s->blobs[k].axes[0] + 1.0;
        for (size_t k = 0; k < ndropped && ok; k++) {
            double d = hypot(c[0] - dropped[k][0], c[1] - dropped[k][1]);
            ok = dropped[k][3] != 0 ? d > ax[0] + dropped[k][2] + 1.0
                               : !(d < dropped[k][2] && fabs(ax[0] / dropped[k][2] - 1.0) < 0.3);
        }
        if (!ok)
            continue;
        int ring = urand(rng) < 0.1;
        make_blob(&s->blobs[s->n], rng, c, ax, ang, 0.1, ring, uniform(rng, 0.2, 0.8));
        s->owner[s->n] = -1;
        s->circle[s->n] = -1;
        s->n++;
        q++;
    }
}

static void shuffle(scene_t *s, rng_t *rng)
{
    for (size_t k = s->n; k > 1; k--) {
        size_t j = (size_t)(rng_next(rng) % k); /* < k: fits a 32-bit size_t */
        rigcal_blob_t tb = s->blobs[k - 1];
        s->blobs[k - 1] = s->blobs[j];
        s->blobs[j] = tb;
        int32_t to = s->owner[k - 1], tc = s->circle[k - 1];
        s->owner[k - 1] = s->owner[j];
        s->circle[k - 1] = s->circle[j];
        s->owner[j] = to;
        s->circle[j] = tc;
    }
}

/* Builds a scene of class `sc`. Returns 0, or -1 when the random pose gave nothing usable. */
static int make_scene(scene_t *s, rng_t *rng, const tgt_t *t, int sc)
{
    s->n = 0;
    s->visible[0] = s->visible[1] = 0;
    double tilt = uniform(rng, 0.0, 70.0 * M_PI / 180.0);
    double r_px = exp(uniform(rng, log(4.0), log(150.0)));
    double sigma = uniform(rng, 0.05, 0.3);
    s->tilt = tilt;
    s->r_px = r_px;
    double dropped[256][4];
    size_t ndropped = 0;
    view_t v;
    /* the two-target offset below is taken from v.f before random_view draws it: start from a
     * fixed value, not from whatever the stack held (scenes must not depend on the library) */
    memset(&v, 0, sizeof v);
    v.f = 1450.0;
    int allin = 0;
    if (sc == SC_TWO) {
        /* two copies side by side, each at half the image */
        for (int inst = 0; inst < 2; inst++) {
            for (int tries = 0; tries < 40; tries++) {
                random_view(&v, rng, t, r_px, inst ? 0.25 * 1280 / v.f : -0.25 * 1280 / v.f, 0.0,
                            tilt);
                size_t mark = s->n, dmark = ndropped;
                s->visible[inst] =
                    add_target(s, rng, t, &v, inst, 0.0, sigma, &allin, dropped, &ndropped);
                int clash = 0;
                for (size_t a = mark; a < s->n && !clash; a++)
                    for (size_t b = 0; b < mark && !clash; b++)
                        clash = hypot(s->blobs[a].ellipse[0] - s->blobs[b].ellipse[0],
                                      s->blobs[a].ellipse[1] - s->blobs[b].ellipse[1]) <
                                s->blobs[a].axes[0] + s->blobs[b].axes[0] + 1.0;
                if (!clash && s->visible[inst] >= 4)
                    break;
                s->n = mark;
                ndropped = dmark;
                s->visible[inst] = 0;
                r_px *= 0.85;
            }
        }
        add_clutter(s, rng, (size_t)uniform(rng, 0, 30), v.w, v.h, (const double(*)[4])dropped,
                    ndropped);
        shuffle(s, rng);
        return s->visible[0] + s->visible[1] >= 8 ? 0 : -1;
    }
    int full = sc != SC_PARTIAL;
    for (int tries = 0; tries < 60; tries++) {
        double nx, ny;
        if (full) {
            nx = uniform(rng, -0.25, 0.25);
            ny = uniform(rng, -0.2, 0.2);
        } else {
            nx = uniform(rng, -0.6, 0.6);
            ny = uniform(rng, -0.45, 0.45);
        }
        random_view(&v, rng, t, r_px, nx, ny, tilt);
        v.mirror = sc == SC_MIRROR;
        s->n = 0;
        ndropped = 0;
        s->visible[0] = add_target(s, rng, t, &v, 0, full ? 0.0 : uniform(rng, 0.0, 0.2), sigma,
                                   &allin, dropped, &ndropped);
        if (full ? allin : s->visible[0] >= 4)
            break;
        if (full)
            r_px = fmax(2.0, r_px * 0.85);
    }
    if (full && !allin)
        return -1;
    size_t nclutter = 0;
    if (sc == SC_CLUTTER)
        nclutter = (size_t)uniform(rng, 10, 100);
    else if (sc == SC_PARTIAL || sc == SC_MIRROR)
        nclutter = (size_t)uniform(rng, 0, 30);
    add_clutter(s, rng, nclutter, v.w, v.h, (const double(*)[4])dropped, ndropped);
    shuffle(s, rng);
    return 0;
}

/* ---- Scoring -----------------------------------------------------------------------------------
 */

typedef struct {
    size_t scenes, complete, any, circles_visible, circles_labelled, mislabels;
    size_t by_convention; /* identifications flagged orientation_by_convention */
    size_t rule_bad;      /* ... whose choice breaks the documented convention */
} stats_t;

/* The angles (radians, [0, pi]) between the image of the target's +x axis and +u, and of +y and
 * +v, at `p` (mm) under `h` (row-major) turned first by `a` about `p`: the convention's keys
 * for the labelling that differs from `h`'s by the target symmetry of angle `a`. */
static void axis_angles(double *ax, double *ay, const double h[9], const double p[2], double a)
{
    double w = h[6] * p[0] + h[7] * p[1] + h[8];
    double u = (h[0] * p[0] + h[1] * p[1] + h[2]) / w, v = (h[3] * p[0] + h[4] * p[1] + h[5]) / w;
    double j[4] = {(h[0] - h[6] * u) / w, (h[1] - h[7] * u) / w, (h[3] - h[6] * v) / w,
                   (h[4] - h[7] * v) / w};
    double ca = cos(a), sa = sin(a);
    double xd[2] = {j[0] * ca + j[1] * sa, j[2] * ca + j[3] * sa};
    double yd[2] = {-j[0] * sa + j[1] * ca, -j[2] * sa + j[3] * ca};
    *ax = fabs(atan2(xd[1], xd[0]));
    *ay = fabs(atan2(yd[0], yd[1]));
}

/* Whether a labelling by convention follows detect.h's rule: no symmetric alternative has its +x
 * closer to +u by more than the 3 degree tie, and none within the tie has +y closer to +v. */
static int convention_followed(const tgt_t *t, const double h[9])
{
    const double tie = 3.0 * M_PI / 180.0, eps = 1e-6;
    double ax0, ay0, amin = INFINITY;
    axis_angles(&ax0, &ay0, h, t->ctr, 0.0);
    for (size_t g = 0; g < t->nsym; g++) {
        double ax, ay;
        axis_angles(&ax, &ay, h, t->ctr, t->sym_angle[g]);
        amin = fmin(amin, ax);
    }
    if (ax0 > amin + tie + eps)
        return 0;
    for (size_t g = 1; g < t->nsym; g++) {
        double ax, ay;
        axis_angles(&ax, &ay, h, t->ctr, t->sym_angle[g]);
        if (ax < amin + tie - eps && ay < ay0 - eps)
            return 0;
    }
    return 1;
}

/* Counts mislabels of one identification: a circle given a blob that is not its projection (for
 * two targets: labels must all come from one instance). A labelling by convention is correct
 * only for a symmetric target, complete, with the target's symmetry order, and when one symmetry
 * g of the target maps every circle k onto the circle whose blob it was given (the same g for
 * all); otherwise all its labels count as mislabels. */
static size_t score(stats_t *st, const scene_t *s, const int32_t *lab,
                    const rigcal_identify_result_t *res, const tgt_t *t, int sc, int chiral)
{
    size_t bad = 0, n = 0, nc = t->n;
    int inst = -1;
    if (res->orientation_by_convention) {
        st->by_convention++;
        for (size_t k = 0; k < nc; k++)
            n += lab[k] >= 0;
        int ok = t->nsym >= 2 && res->complete && n == nc &&
                 res->symmetry_order == (int32_t)t->nsym && !(sc == SC_MIRROR && chiral);
        int match = 0;
        for (size_t g = 0; g < t->nsym && ok && !match; g++) {
            match = 1;
            for (size_t k = 0; k < nc && match; k++) {
                int32_t b = lab[k];
                match = b >= 0 && b < (int32_t)s->n && s->owner[b] >= 0 &&
                        s->circle[b] == t->sym[g][k] && (inst < 0 || s->owner[b] == inst);
                if (match)
                    inst = s->owner[b];
            }
            if (!match)
                inst = -1;
        }
        if (!ok || !match)
            bad = n;
        else if (!convention_followed(t, res->homography))
            st->rule_bad++;
    } else {
        for (size_t k = 0; k < nc; k++) {
            if (lab[k] < 0)
                continue;
            n++;
            if (lab[k] >= (int32_t)s->n) {
                bad++;
                continue;
            }
            int32_t o = s->owner[lab[k]];
            if (sc == SC_MIRROR && chiral) {
                bad++;
                continue;
            }
            if (o < 0 || s->circle[lab[k]] != (int32_t)k) {
                if (!(sc == SC_MIRROR && o >= 0))
                    bad++;
                continue;
            }
            if (inst < 0)
                inst = o;
            else if (o != inst)
                bad++;
        }
    }
    st->scenes++;
    st->any += n > 0;
    st->complete += n == nc;
    st->circles_visible += s->visible[0] + (sc == SC_TWO ? 0 : 0);
    st->circles_labelled += n;
    st->mislabels += bad;
    return bad;
}

typedef struct {
    const char *spec;
    const char *text; /* target file text instead of a spec */
    int chiral;       /* no reflection maps the target onto itself: mirror views must fail */
    int expect_full;  /* full views should be identified (else: refused by symmetry) */
    int convention;   /* params.symmetric_convention */
} tcase_t;

static rigcal_target_t *make_target(const tcase_t *tc)
{
    rigcal_target_t *t = NULL;
    rigcal_target_error_t err;
    char spec[128]; /* the case's spec up to its first space (the rest names the case) */
    snprintf(spec, sizeof spec, "%.*s", (int)strcspn(tc->spec, " "), tc->spec);
    rigcal_status_t st = tc->text ? rigcal_target_parse(&t, &err, tc->text, strlen(tc->text))
                                  : rigcal_target_from_spec(&t, &err, spec);
    if (st != RIGCAL_STATUS_OK)
        fprintf(stderr, "target %s: %s (%s)\n", tc->spec, rigcal_strerror(st), err.message);
    assert_int_equal(st, RIGCAL_STATUS_OK);
    return t;
}

static void log_stderr(void *user, rigcal_log_level_t level, const char *message)
{
    (void)user;
    (void)level;
    fprintf(stderr, "    %s\n", message);
}

/* Parameters with the library's log on stderr when RIGCAL_TEST_LOG is set. */
static void test_params(rigcal_identify_params_t *p)
{
    rigcal_identify_params_init(p);
    if (getenv("RIGCAL_TEST_LOG")) {
        p->log.fn = log_stderr;
        p->log.max_level = RIGCAL_LOG_DEBUG;
    }
}

/* Runs `per_class` random scenes of every class on the target and asserts zero mislabels. */
static void run_random(const tcase_t *tc, uint64_t seed, size_t per_class)
{
    rigcal_target_t *target = make_target(tc);
    tgt_t t;
    tgt_init(&t, target);
    scene_t *s = malloc(sizeof *s);
    int32_t *lab = malloc(t.n * sizeof *lab);
    assert_non_null(s);
    assert_non_null(lab);
    rng_t rng = {seed};
    stats_t st[SC_COUNT];
    memset(st, 0, sizeof st);
    rigcal_identify_params_t p;
    test_params(&p);
    p.symmetric_convention = tc->convention;
    size_t total_bad = 0, rule_bad = 0;
    double t_total = 0.0;
    size_t calls = 0;
    for (int sc = 0; sc < SC_COUNT; sc++) {
        if (sc == SC_MIRROR && !tc->chiral)
            continue;
        for (size_t q = 0; q < per_class; q++) {
            if (make_scene(s, &rng, &t, sc))
                continue;
            rigcal_identify_result_t res;
            struct timespec a, b;
            clock_gettime(CLOCK_MONOTONIC, &a);
            rigcal_status_t r = rigcal_identify(lab, t.n, &res, s->blobs, s->n, target, &p);
            clock_gettime(CLOCK_MONOTONIC, &b);
            t_total += (double)(b.tv_sec - a.tv_sec) + 1e-9 * (double)(b.tv_nsec - a.tv_nsec);
            calls++;
            assert_true(r == RIGCAL_STATUS_OK || r == RIGCAL_STATUS_NOTFOUND);
            assert_true(res.reason[sizeof res.reason - 1] == '\0');
            if (r == RIGCAL_STATUS_NOTFOUND) {
                for (size_t k = 0; k < t.n; k++)
                    assert_int_equal(lab[k], -1);
                assert_true(strncmp(res.reason, "not found", 9) == 0);
            } else {
                assert_true(res.n_identified > 0);
                assert_true(res.complete ? res.reason[0] == '\0'
                                         : strncmp(res.reason, "partial", 7) == 0);
            }
            if (res.orientation_by_convention)
                assert_true(r == RIGCAL_STATUS_OK && res.complete && tc->convention);
            else
                assert_true(r == RIGCAL_STATUS_OK ? res.symmetry_order == 1
                                                  : res.symmetry_order == 0);
            size_t bad = score(&st[sc], s, lab, &res, &t, sc, tc->chiral);
            if (getenv("RIGCAL_TEST_LOG") && sc <= SC_CLUTTER && !res.complete)
                fprintf(stderr, "  missed %s %s scene %zu (tilt %.0f deg, r %.1f px): %s\n",
                        tc->spec, sc_name[sc], q, s->tilt * 180 / M_PI, s->r_px, res.reason);
            if (bad) {
                fprintf(stderr,
                        "MISLABEL target %s class %s scene %zu (tilt %.0f deg, r %.1f px): %zu "
                        "bad; %s\n",
                        tc->spec, sc_name[sc], q, s->tilt * 180 / M_PI, s->r_px, bad, res.reason);
                for (size_t k = 0; k < t.n; k++)
                    if (lab[k] >= 0)
                        fprintf(stderr, "  circle %zu (id %d) <- blob %d: instance %d circle %d\n",
                                k, t.c[k].id, lab[k], s->owner[lab[k]], s->circle[lab[k]]);
            }
            total_bad += bad;
        }
    }
    printf("  %-44s", tc->spec);
    for (int sc = 0; sc < SC_COUNT; sc++) {
        if (!st[sc].scenes)
            continue;
        printf(" | %s: %zu scenes, %.1f%% complete, %.1f%% labelled, %zu bad", sc_name[sc],
               st[sc].scenes, 100.0 * (double)st[sc].complete / (double)st[sc].scenes,
               100.0 * (double)st[sc].any / (double)st[sc].scenes, st[sc].mislabels);
        if (st[sc].by_convention)
            printf(" (%zu by convention)", st[sc].by_convention);
        rule_bad += st[sc].rule_bad;
    }
    printf(" | %.3f ms/call\n", calls ? 1e3 * t_total / (double)calls : 0.0);
    if (tc->expect_full)
        assert_true(st[SC_FULL].complete * 10 >= st[SC_FULL].scenes * 9);
    else
        assert_int_equal(st[SC_FULL].any, 0);
    assert_int_equal(total_bad, 0);
    assert_int_equal(rule_bad, 0);
    /* the convention is for symmetric targets only, and it is used whenever they are found */
    if (t.nsym < 2 || !tc->convention)
        for (int sc = 0; sc < SC_COUNT; sc++)
            assert_int_equal(st[sc].by_convention, 0);
    else
        assert_int_equal(st[SC_FULL].by_convention, st[SC_FULL].complete);
    tgt_free(&t);
    free(s);
    free(lab);
    rigcal_target_destroy(target);
}

static const tcase_t cases[] = {
    {"cumcm2008", NULL, 1, 1, 1},
    {"agrid:11x4:20:5", NULL, 0, 1, 1},
    {"grid:10x10:20:5,dot=0:0:10", NULL, 0, 1, 1},
    {"grid:10x12:3.5:0.9,ring=2:2:0.45:1.2,ring=2:8:0.45:1.2,ring=6:2:0.45:1.2", NULL, 1, 1, 1},
    {"hex:8x11:12:4,dot=0:0:5.8,ring=7:9:2", NULL, 1, 1, 1},
    {"custom-rings", custom_text, 1, 1, 1},
    {"grid:7x7:20:6 (convention off)", NULL, 0, 0, 0},
    {"grid:6x9:20:6 (convention off)", NULL, 0, 0, 0},
    {"grid:7x7:20:6", NULL, 0, 1, 1},
    {"grid:10x8:25:7.5", NULL, 0, 1, 1},
    {"hex:9x11:12:4", NULL, 0, 1, 1},
    {"grid:10x10:20:5,dot=0:0:8,dot=9:9:8", NULL, 0, 1, 1},
};

static void test_identify_random_cumcm2008(void **state)
{
    (void)state;
    run_random(&cases[0], IDENT_SEED_BASE + 1, IDENT_SCENES_PER_CLASS);
}

static void test_identify_random_asymmetric(void **state)
{
    (void)state;
    run_random(&cases[1], IDENT_SEED_BASE + 2, IDENT_SCENES_PER_CLASS);
}

static void test_identify_random_origin_dot_grid(void **state)
{
    (void)state;
    run_random(&cases[2], IDENT_SEED_BASE + 3, IDENT_SCENES_PER_CLASS);
}

static void test_identify_random_ring_marker_plate(void **state)
{
    (void)state;
    run_random(&cases[3], IDENT_SEED_BASE + 4, IDENT_SCENES_PER_CLASS);
}

static void test_identify_random_hexagonal_markers(void **state)
{
    (void)state;
    run_random(&cases[4], IDENT_SEED_BASE + 5, IDENT_SCENES_PER_CLASS);
}

static void test_identify_random_custom_rings(void **state)
{
    (void)state;
    run_random(&cases[5], IDENT_SEED_BASE + 6, IDENT_SCENES_PER_CLASS);
}

static void test_identify_random_symmetric_refused(void **state)
{
    (void)state;
    run_random(&cases[6], IDENT_SEED_BASE + 7, IDENT_SCENES_PER_CLASS / 2);
    run_random(&cases[7], IDENT_SEED_BASE + 8, IDENT_SCENES_PER_CLASS / 2);
}

/* Symmetric targets seen whole in random in-plane rotations: found by convention, every labelling
 * the truth or a symmetry image of it, chosen by the documented rule. */
static void test_identify_random_symmetric_convention(void **state)
{
    (void)state;
    run_random(&cases[8], IDENT_SEED_BASE + 9, IDENT_SCENES_PER_CLASS);
    run_random(&cases[9], IDENT_SEED_BASE + 10, IDENT_SCENES_PER_CLASS);
    run_random(&cases[10], IDENT_SEED_BASE + 11, IDENT_SCENES_PER_CLASS / 2);
    run_random(&cases[11], IDENT_SEED_BASE + 12, IDENT_SCENES_PER_CLASS / 2);
}

/* ---- Exact cases and bad input ------------------------------------------------------------- */

/* Blobs of every circle of `target` seen head-on from the print side at `scale` px/mm. */
static size_t head_on(rigcal_blob_t *b, const rigcal_target_t *target, double scale, int mirror)
{
    size_t n;
    const rigcal_circle_t *c = rigcal_target_circles(target, &n);
    rigcal_target_info_t info;
    assert_int_equal(rigcal_target_get_info(&info, target), RIGCAL_STATUS_OK);
    rng_t rng = {99};
    for (size_t k = 0; k < n; k++) {
        /* front_z = -1: x right, y down in the image; +1: y up */
        double u = 600 + scale * (mirror ? -c[k].x : c[k].x);
        double v = 450 + scale * (info.front_z > 0 ? -c[k].y : c[k].y);
        double ctr[2] = {u, v}, ax[2] = {scale * c[k].radius, scale * c[k].radius};
        make_blob(&b[k], &rng, ctr, ax, 0.0, 0.0, c[k].kind == RIGCAL_CIRCLE_RING,
                  c[k].kind == RIGCAL_CIRCLE_RING ? c[k].inner_radius / c[k].radius : 0.0);
    }
    return n;
}

static void test_identify_params_defaults(void **state)
{
    (void)state;
    rigcal_identify_params_t p;
    memset(&p, 0xab, sizeof p);
    rigcal_identify_params_init(&p);
    assert_null(p.log.fn);
    assert_true(p.max_prediction_error == 0.25);
    assert_int_equal(p.symmetric_convention, 1);
    rigcal_identify_params_init(NULL);
}

static void test_identify_cumcm2008_head_on(void **state)
{
    (void)state;
    rigcal_target_t *t = NULL;
    assert_int_equal(rigcal_target_create_builtin(&t, "cumcm2008"), RIGCAL_STATUS_OK);
    rigcal_blob_t b[5];
    size_t n = head_on(b, t, 3.78, 0);
    /* reverse the blob order so that blob index != circle index */
    rigcal_blob_t r[5];
    for (size_t k = 0; k < n; k++)
        r[k] = b[n - 1 - k];
    int32_t lab[5];
    rigcal_identify_result_t res;
    assert_int_equal(rigcal_identify(lab, 5, &res, r, n, t, NULL), RIGCAL_STATUS_OK);
    for (int32_t k = 0; k < 5; k++)
        assert_int_equal(lab[k], 4 - k);
    assert_true(res.complete);
    assert_int_equal(res.n_identified, 5);
    assert_string_equal(res.reason, "");
    /* the homography maps A (-50, 50) to its blob */
    const double *h = res.homography;
    double w = h[6] * -50 + h[7] * 50 + h[8];
    assert_true(fabs((h[0] * -50 + h[1] * 50 + h[2]) / w - (600 - 50 * 3.78)) < 1e-6);
    assert_true(fabs((h[3] * -50 + h[4] * 50 + h[5]) / w - (450 - 50 * 3.78)) < 1e-6);
    assert_true(h[8] == 1.0);
    rigcal_target_destroy(t);
}

static void test_identify_cumcm2008_mirror_rejected(void **state)
{
    (void)state;
    rigcal_target_t *t = NULL;
    assert_int_equal(rigcal_target_create_builtin(&t, "cumcm2008"), RIGCAL_STATUS_OK);
    rigcal_blob_t b[5];
    size_t n = head_on(b, t, 3.78, 1);
    int32_t lab[5];
    rigcal_identify_result_t res;
    assert_int_equal(rigcal_identify(lab, 5, &res, b, n, t, NULL), RIGCAL_STATUS_NOTFOUND);
    for (int k = 0; k < 5; k++)
        assert_int_equal(lab[k], -1);
    assert_int_equal(res.n_identified, 0);
    assert_true(strstr(res.reason, "mirror-free") != NULL);
    rigcal_target_destroy(t);
}

static void test_identify_cumcm2008_missing_circle_refused(void **state)
{
    (void)state;
    rigcal_target_t *t = NULL;
    assert_int_equal(rigcal_target_create_builtin(&t, "cumcm2008"), RIGCAL_STATUS_OK);
    rigcal_blob_t b[5];
    head_on(b, t, 3.78, 0);
    int32_t lab[5];
    rigcal_identify_result_t res;
    /* without B the four corners form a square: any labelling would be a guess */
    b[1] = b[4];
    assert_int_equal(rigcal_identify(lab, 5, &res, b, 4, t, NULL), RIGCAL_STATUS_NOTFOUND);
    for (int k = 0; k < 5; k++)
        assert_int_equal(lab[k], -1);
    rigcal_target_destroy(t);
}

/* Turns the blobs by `quarter_turns` * 90 degrees about image point (600, 450). */
static void turn_blobs(rigcal_blob_t *b, size_t n, int quarter_turns)
{
    for (int q = 0; q < quarter_turns; q++)
        for (size_t k = 0; k < n; k++) {
            double du = b[k].ellipse[0] - 600, dv = b[k].ellipse[1] - 450;
            /* +u -> +v: (du, dv) -> (-dv, du) */
            b[k].ellipse[0] = 600 - dv;
            b[k].ellipse[1] = 450 + du;
            b[k].angle = fmod(b[k].angle + 0.5 * M_PI, M_PI);
        }
}

static void test_identify_symmetric_grid_reason(void **state)
{
    (void)state;
    rigcal_target_t *t = NULL;
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_GRID, 6, 9, 20, 6),
                     RIGCAL_STATUS_OK);
    rigcal_blob_t b[54];
    size_t n = head_on(b, t, 2.0, 0);
    int32_t lab[54];
    rigcal_identify_result_t res;
    rigcal_identify_params_t p;
    rigcal_identify_params_init(&p);
    p.symmetric_convention = 0;
    assert_int_equal(rigcal_identify(lab, 54, &res, b, n, t, &p), RIGCAL_STATUS_NOTFOUND);
    assert_string_equal(res.reason,
                        "not found: orientation ambiguous (grid has 180° symmetry and no marker)");
    assert_int_equal(res.orientation_by_convention, 0);
    assert_int_equal(res.symmetry_order, 0);
    rigcal_target_destroy(t);
}

/* The convention on exact views: head-on (target +x along image +u) it gives the true labels;
 * the same view turned by 180 degrees gives the labels of the target turned by 180 degrees
 * (circle k <- the blob of circle n - 1 - k for a plain grid); a square grid turned by 90
 * degrees gives those of its 90 degree turn; a partial view is still refused. */
static void test_identify_symmetric_grid_convention(void **state)
{
    (void)state;
    rigcal_target_t *t = NULL;
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_GRID, 6, 9, 20, 6),
                     RIGCAL_STATUS_OK);
    rigcal_blob_t b[54];
    size_t n = head_on(b, t, 2.0, 0);
    int32_t lab[54];
    rigcal_identify_result_t res;
    assert_int_equal(rigcal_identify(lab, 54, &res, b, n, t, NULL), RIGCAL_STATUS_OK);
    assert_true(res.complete);
    assert_int_equal(res.orientation_by_convention, 1);
    assert_int_equal(res.symmetry_order, 2);
    assert_string_equal(res.reason, "");
    for (int32_t k = 0; k < 54; k++)
        assert_int_equal(lab[k], k);
    turn_blobs(b, n, 2);
    assert_int_equal(rigcal_identify(lab, 54, &res, b, n, t, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(res.orientation_by_convention, 1);
    for (int32_t k = 0; k < 54; k++)
        assert_int_equal(lab[k], 53 - k);
    /* one circle missing: a partial view, where the ambiguity is one of position */
    assert_int_equal(rigcal_identify(lab, 54, &res, b, n - 1, t, NULL), RIGCAL_STATUS_NOTFOUND);
    assert_int_equal(res.orientation_by_convention, 0);
    for (int k = 0; k < 54; k++)
        assert_int_equal(lab[k], -1);
    rigcal_target_destroy(t);

    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_GRID, 7, 7, 20, 6),
                     RIGCAL_STATUS_OK);
    rigcal_blob_t c[49];
    n = head_on(c, t, 2.0, 0);
    /* turned by 90 degrees (+u -> +v), the target's +y axis points to -u and its -y axis, the
     * +x of the placement turned by 270 degrees, to +u: circle (r, c) <- blob (6 - c, r) */
    turn_blobs(c, n, 1);
    assert_int_equal(rigcal_identify(lab, 49, &res, c, n, t, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(res.orientation_by_convention, 1);
    assert_int_equal(res.symmetry_order, 4);
    for (int32_t r = 0; r < 7; r++)
        for (int32_t q = 0; q < 7; q++)
            assert_int_equal(lab[r * 7 + q], (6 - q) * 7 + r);
    rigcal_target_destroy(t);
}

static void test_identify_origin_dot_partial(void **state)
{
    (void)state;
    rigcal_target_t *t = NULL;
    rigcal_target_error_t err;
    assert_int_equal(rigcal_target_from_spec(&t, &err, "grid:10x10:20:5,dot=0:0:10"),
                     RIGCAL_STATUS_OK);
    rigcal_blob_t b[100], keep[100];
    int32_t truth[100];
    size_t n = head_on(b, t, 2.0, 0), m = 0;
    /* only the 5x4 corner with the origin dot is in view */
    const rigcal_circle_t *c = rigcal_target_circles(t, &n);
    for (size_t k = 0; k < n; k++)
        if (c[k].row < 4 && c[k].col < 5) {
            truth[k] = (int32_t)m;
            keep[m++] = b[k];
        } else {
            truth[k] = -1;
        }
    int32_t lab[100];
    rigcal_identify_result_t res;
    assert_int_equal(rigcal_identify(lab, 100, &res, keep, m, t, NULL), RIGCAL_STATUS_OK);
    for (size_t k = 0; k < n; k++)
        assert_int_equal(lab[k], truth[k]);
    assert_int_equal(res.n_identified, 20);
    assert_false(res.complete);
    assert_string_equal(res.reason, "partial: 20 of 100 circles; 80 not seen (out of view, cut "
                                    "by the border, occluded or rejected)");
    /* the same corner without its dot: nothing fixes the position */
    size_t z = 0;
    for (size_t k = 0; k < m; k++)
        if (keep[k].axes[0] < 15.0)
            keep[z++] = keep[k];
    assert_int_equal(rigcal_identify(lab, 100, &res, keep, z, t, NULL), RIGCAL_STATUS_NOTFOUND);
    assert_true(strstr(res.reason, "position ambiguous") != NULL);
    rigcal_target_destroy(t);
}

static void test_identify_bad_input(void **state)
{
    (void)state;
    rigcal_target_t *t = NULL;
    assert_int_equal(rigcal_target_create_builtin(&t, "cumcm2008"), RIGCAL_STATUS_OK);
    rigcal_blob_t b[8];
    size_t n = head_on(b, t, 3.78, 0);
    int32_t lab[5];
    rigcal_identify_result_t res;
    rigcal_identify_params_t p;
    rigcal_identify_params_init(&p);
    assert_int_equal(rigcal_identify(NULL, 5, &res, b, n, t, &p), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_identify(lab, 5, NULL, b, n, t, &p), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_identify(lab, 5, &res, NULL, n, t, &p), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_identify(lab, 5, &res, b, n, NULL, &p), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_identify(lab, 4, &res, b, n, t, &p), RIGCAL_STATUS_RANGE);
    p.max_prediction_error = NAN;
    assert_int_equal(rigcal_identify(lab, 5, &res, b, n, t, &p), RIGCAL_STATUS_INVAL);
    p.max_prediction_error = 0.25;
    /* no blobs, or only unusable ones */
    assert_int_equal(rigcal_identify(lab, 5, &res, NULL, 0, t, &p), RIGCAL_STATUS_NOTFOUND);
    assert_true(strncmp(res.reason, "not found", 9) == 0);
    rigcal_blob_t junk[3];
    memset(junk, 0, sizeof junk);
    junk[0].axes[0] = NAN;
    junk[1].axes[0] = -1;
    junk[2].ellipse[0] = INFINITY;
    assert_int_equal(rigcal_identify(lab, 5, &res, junk, 3, t, &p), RIGCAL_STATUS_NOTFOUND);
    for (int k = 0; k < 5; k++)
        assert_int_equal(lab[k], -1);
    /* unusable blobs among good ones are ignored */
    b[5] = junk[0];
    b[6] = junk[1];
    b[7] = junk[2];
    assert_int_equal(rigcal_identify(lab, 5, &res, b, 8, t, &p), RIGCAL_STATUS_OK);
    assert_true(res.complete);
    /* the same blob twice: two candidates for every circle, never a double label */
    rigcal_blob_t dup[10];
    memcpy(dup, b, 5 * sizeof *b);
    memcpy(dup + 5, b, 5 * sizeof *b);
    rigcal_status_t st = rigcal_identify(lab, 5, &res, dup, 10, t, &p);
    assert_int_equal(st, RIGCAL_STATUS_NOTFOUND);
    rigcal_target_destroy(t);
}

/* A plate whose dots continue beyond its 6 x 5 sub-grid (the target file says `continues`): the
 * view shows the sub-grid with a ring of plate dots around it; the donuts fix the labels. Without
 * a donut in view nothing does. */
static void test_identify_continued_plate(void **state)
{
    (void)state;
    char text[4096];
    size_t len = (size_t)snprintf(text, sizeof text, "continues\n");
    for (int r = 0; r < 5; r++)
        for (int c = 0; c < 6; c++) {
            const int ring = (r == 1 && c == 1) || (r == 1 && c == 4) || (r == 3 && c == 1);
            len += (size_t)snprintf(text + len, sizeof text - len,
                                    ring ? "ring %d %g %g 0.8 0.25\n" : "circle %d %g %g 0.7\n",
                                    r * 6 + c, (c + 2) * 3.5, (r + 2) * 3.5);
        }
    rigcal_target_t *sub = NULL, *plate = NULL;
    rigcal_target_error_t err;
    assert_int_equal(rigcal_target_parse(&sub, &err, text, len), RIGCAL_STATUS_OK);
    assert_int_equal(
        rigcal_target_from_spec(&plate, &err,
                                "grid:9x10:3.5:0.7,ring=3:3:0.25:0.8,ring=3:6:0.25:0.8,"
                                "ring=5:3:0.25:0.8"),
        RIGCAL_STATUS_OK);
    rigcal_blob_t b[90];
    size_t n = head_on(b, plate, 10.0, 0);
    size_t nsub;
    const rigcal_circle_t *sc = rigcal_target_circles(sub, &nsub);
    const rigcal_circle_t *pc = rigcal_target_circles(plate, &n);
    int32_t truth[30], lab[30];
    for (size_t k = 0; k < nsub; k++)
        for (size_t j = 0; j < n; j++)
            if (fabs(pc[j].x - sc[k].x) < 1e-9 && fabs(pc[j].y - sc[k].y) < 1e-9)
                truth[k] = (int32_t)j;
    rigcal_identify_result_t res;
    assert_int_equal(rigcal_identify(lab, 30, &res, b, n, sub, NULL), RIGCAL_STATUS_OK);
    assert_true(res.complete);
    assert_int_equal(res.orientation_by_convention, 0);
    for (size_t k = 0; k < nsub; k++)
        assert_int_equal(lab[k], truth[k]);
    /* without its donuts (all three hidden) the plate's dots fit anywhere */
    rigcal_blob_t d[90];
    size_t m = 0;
    for (size_t j = 0; j < n; j++)
        if (pc[j].kind != RIGCAL_CIRCLE_RING)
            d[m++] = b[j];
    assert_int_equal(rigcal_identify(lab, 30, &res, d, m, sub, NULL), RIGCAL_STATUS_NOTFOUND);
    assert_true(strstr(res.reason, "position ambiguous") != NULL);
    rigcal_target_destroy(sub);
    rigcal_target_destroy(plate);
}

/* A partial view whose one visible donut imaged as a plain dot (its hole lost): the 180 degree
 * placement then fits with no conflict, the true one only by that lost hole. Neither is certain
 * (found by the image-level soak as 51 mislabels before the fix). */
static void test_identify_ring_seen_as_dot_refused(void **state)
{
    (void)state;
    rigcal_target_t *t = NULL;
    rigcal_target_error_t err;
    assert_int_equal(
        rigcal_target_from_spec(
            &t, &err, "grid:8x10:3.5:0.7,ring=2:2:0.25:0.8,ring=2:7:0.25:0.8,ring=5:2:0.25:0.8"),
        RIGCAL_STATUS_OK);
    rigcal_blob_t b[80], keep[80];
    size_t n = head_on(b, t, 10.0, 0), m = 0;
    const rigcal_circle_t *c = rigcal_target_circles(t, &n);
    for (size_t k = 0; k < n; k++) {
        /* rows 0-4 and the first two dots of row 5 in view, the donut at (2, 7) cut */
        if (!(c[k].row < 5 || (c[k].row == 5 && c[k].col < 2)) || (c[k].row == 2 && c[k].col == 7))
            continue;
        keep[m] = b[k];
        if (c[k].row == 2 && c[k].col == 2) {
            keep[m].ring = 0;
            keep[m].inner_ratio = 0.0;
        }
        m++;
    }
    int32_t lab[80];
    rigcal_identify_result_t res;
    assert_int_equal(rigcal_identify(lab, 80, &res, keep, m, t, NULL), RIGCAL_STATUS_NOTFOUND);
    for (size_t k = 0; k < n; k++)
        assert_int_equal(lab[k], -1);
    rigcal_target_destroy(t);
}

/* Issue 3: a 7x7 grid seen head-on through a strong barrel lens and identified without a camera
 * (OpenCV's circles7.png): centres and ellipses through u_d = c + (u - c)(1 + k1 r^2), r the
 * distance to the lens centre c over f = 400 px, the grid mostly up and left of c, so that its
 * lines bend as the photo's (the top row's middle 9 px above its ends' mean, the flattest circle
 * 0.67 as wide as long): here 7-8.5 px and 0.66-0.68. Every circle is labelled, each by its
 * own blob, in one of the grid's 4 turns. Before the lattice's verify used a quadratic, 42 and
 * 41 of the 49 were kept and the view was not found. */
static void test_identify_distorted_grid_issue3(void **state)
{
    (void)state;
    rigcal_target_t *t = NULL;
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_GRID, 7, 7, 20, 5),
                     RIGCAL_STATUS_OK);
    size_t n;
    const rigcal_circle_t *c = rigcal_target_circles(t, &n);
    assert_int_equal(n, 49);
    /* k1, and the undistorted image of the grid's first circle */
    const double views[2][3] = {{-0.2, 60, 40}, {-0.25, 100, 60}};
    const double f = 400, cu = 330, cv = 250, scale = 2.8;
    for (int w = 0; w < 2; w++) {
        const double k1 = views[w][0];
        rigcal_blob_t b[49];
        rng_t rng = {7};
        double flat = 1;
        for (size_t k = 0; k < n; k++) {
            const double u = views[w][1] + scale * c[k].x, v = views[w][2] + scale * c[k].y;
            const double x = (u - cu) / f, y = (v - cv) / f, g = 1 + k1 * (x * x + y * y);
            const double ctr[2] = {cu + f * x * g, cv + f * y * g};
            /* the circle's image through the lens's Jacobian J: E = R^2 J J^T */
            const double j[4] = {g + 2 * k1 * x * x, 2 * k1 * x * y, 2 * k1 * x * y,
                                 g + 2 * k1 * y * y};
            const double R2 = scale * c[k].radius * scale * c[k].radius;
            const double e0 = R2 * (j[0] * j[0] + j[1] * j[1]),
                         e1 = R2 * (j[0] * j[2] + j[1] * j[3]),
                         e2 = R2 * (j[2] * j[2] + j[3] * j[3]);
            const double tr = e0 + e2, root = sqrt((e0 - e2) * (e0 - e2) + 4 * e1 * e1);
            const double ax[2] = {sqrt(0.5 * (tr + root)), sqrt(0.5 * (tr - root))};
            make_blob(&b[k], &rng, ctr, ax, 0.5 * atan2(2 * e1, e0 - e2), 0.05, 0, 0.0);
            flat = fmin(flat, ax[1] / ax[0]);
        }
        const double sag = 0.5 * (b[0].ellipse[1] + b[6].ellipse[1]) - b[3].ellipse[1];
        assert_true(sag > 7 && sag < 8.6);
        assert_true(flat > 0.65 && flat < 0.69);
        int32_t lab[49];
        rigcal_identify_result_t res;
        assert_int_equal(rigcal_identify(lab, 49, &res, b, n, t, NULL), RIGCAL_STATUS_OK);
        assert_true(res.complete);
        int turn = -1;
        for (int q = 0; q < 4 && turn < 0; q++) {
            int ok = 1;
            for (int32_t r = 0; r < 7 && ok; r++)
                for (int32_t col = 0; col < 7 && ok; col++) {
                    const int32_t rr = q == 0 ? r : q == 1 ? 6 - col : q == 2 ? 6 - r : col;
                    const int32_t cc = q == 0 ? col : q == 1 ? r : q == 2 ? 6 - col : 6 - r;
                    ok = lab[r * 7 + col] == rr * 7 + cc;
                }
            turn = ok ? q : -1;
        }
        assert_int_not_equal(turn, -1);
    }
    rigcal_target_destroy(t);
}

/* Blobs from the detector's ellipse fits (centre, semi-axes, angle). */
static void blobs_from_fits(rigcal_blob_t *b, const double (*fit)[5], size_t n)
{
    memset(b, 0, n * sizeof *b);
    for (size_t k = 0; k < n; k++) {
        b[k].ellipse[0] = fit[k][0];
        b[k].ellipse[1] = fit[k][1];
        b[k].axes[0] = fit[k][2];
        b[k].axes[1] = fit[k][3];
        b[k].angle = fit[k][4];
    }
}

/* The 4x3 grid of regular_fisheye's views, its 12 blobs listed in circle order: found whole, by
 * convention, each circle by its own blob in one of the grid's 2 turns. */
static void assert_fisheye_found(const rigcal_blob_t *b, size_t nb, const rigcal_target_t *t)
{
    int32_t lab[12];
    rigcal_identify_result_t res;
    assert_int_equal(rigcal_identify(lab, 12, &res, b, nb, t, NULL), RIGCAL_STATUS_OK);
    assert_true(res.complete);
    assert_true(res.orientation_by_convention);
    int same = 1, turned = 1;
    for (int32_t k = 0; k < 12; k++) {
        same = same && lab[k] == k;
        turned = turned && lab[k] == 11 - k;
    }
    assert_true(same || turned);
}

static void assert_fisheye_refused(const rigcal_blob_t *b, size_t nb, const rigcal_target_t *t)
{
    int32_t lab[12];
    rigcal_identify_result_t res;
    assert_int_equal(rigcal_identify(lab, 12, &res, b, nb, t, NULL), RIGCAL_STATUS_NOTFOUND);
    for (size_t k = 0; k < 12; k++)
        assert_int_equal(lab[k], -1);
}

static rigcal_target_t *fisheye_target(void)
{
    rigcal_target_t *t = NULL;
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_GRID, 4, 3, 60, 20),
                     RIGCAL_STATUS_OK);
    size_t n;
    rigcal_target_circles(t, &n);
    assert_int_equal(n, 12);
    return t;
}

/* Issue 3: the 4x3 grid of regular_fisheye/image00.jpg (a circular fisheye, 320x360), as the
 * detector fits its blobs (ellipse centre, semi-axes, angle), listed in circle order. The outer
 * column is compressed to 0.68-0.80 of the size its neighbours predict, so the first lattice
 * pass finds nothing; the relaxed pass labels every circle, each by its own blob, in one of the
 * grid's 2 turns. The same blobs with one interior blob moved by a fifth of the spacing (7.5 px,
 * within the relaxed growth's half spacing) no smooth lens bends the lattice to: not found. */
static void test_identify_fisheye_grid_issue3(void **state)
{
    (void)state;
    rigcal_target_t *t = fisheye_target();
    static const double fit[12][5] = {
        {228.03, 122.45, 10.86, 6.76, 1.060},   {231.90, 155.14, 11.33, 7.64, 1.514},
        {230.23, 188.67, 10.89, 6.93, -1.135},  {199.15, 118.85, 12.47, 9.70, 0.679},
        {202.60, 155.83, 13.20, 11.60, 1.424},  {201.58, 193.58, 12.35, 9.92, -0.830},
        {161.92, 118.49, 12.84, 11.19, -0.002}, {163.38, 156.81, 14.19, 13.68, -0.115},
        {164.51, 196.02, 13.29, 11.03, -0.037}, {125.07, 122.03, 12.05, 9.62, -0.820},
        {124.62, 158.42, 13.03, 11.15, -1.548}, {127.37, 195.12, 12.17, 9.77, 0.706},
    };
    rigcal_blob_t b[12];
    blobs_from_fits(b, fit, 12);
    assert_fisheye_found(b, 12, t);
    b[4].ellipse[0] += 7.5;
    assert_fisheye_refused(b, 12, t);
    rigcal_target_destroy(t);
}

/* Issue 3, regular_fisheye/image04.jpg: the grid at the fisheye's rim (spacing 24-41 px), the
 * blobs the detector hands the identifier, in circle order. The relaxed lattice takes all 12;
 * the division model fitted for its algebraic residuals in undistorted coordinates left one
 * circle 2.24 px off at a 2.08 px tolerance, refined for the weighted image residuals the worst
 * is at 0.81 of its tolerance (1.76 px at 2.18). Moving an interior blob by 7.5 px still fits no
 * lens, nor does moving a rim one by 5 px. */
static void test_identify_fisheye_rim_issue3(void **state)
{
    (void)state;
    rigcal_target_t *t = fisheye_target();
    static const double fit[12][5] = {
        {153.04, 30.79, 9.67, 6.15, 0.269},     {159.43, 53.37, 9.45, 7.84, 0.471},
        {164.94, 79.08, 8.61, 7.70, -1.543},    {119.89, 34.50, 12.51, 6.93, -0.149},
        {128.11, 58.99, 12.08, 9.56, -0.079},   {137.99, 87.38, 10.83, 9.68, -0.655},
        {82.61, 48.78, 13.87, 6.96, -0.578},    {92.83, 73.92, 13.53, 10.31, -0.646},
        {107.11, 102.49, 11.87, 10.43, -0.750}, {50.35, 73.46, 13.22, 6.28, -0.924},
        {61.50, 97.54, 12.66, 9.35, -1.125},    {79.06, 123.02, 10.85, 9.98, -1.098},
    };
    rigcal_blob_t b[12];
    blobs_from_fits(b, fit, 12);
    assert_fisheye_found(b, 12, t);
    b[4].ellipse[0] += 7.5;
    assert_fisheye_refused(b, 12, t);
    blobs_from_fits(b, fit, 12);
    b[9].ellipse[1] += 5.0;
    assert_fisheye_refused(b, 12, t);
    rigcal_target_destroy(t);
}

/* Issue 3, regular_fisheye/image02.jpg: 13 blobs, the 12 of the grid in circle order and a
 * small clutter blob. The relaxed lattice stops at 11: the corner cell 11, predicted from its
 * neighbours on one side, is 10 px off and its blob 2.5 times as anisotropic as the window
 * predicts (limit 2.2). The lens model fitted to the 11 finds it (1.9 px off), and all 12 fit
 * it. Without the corner blob: 11 of 12, not found (the relaxed pass keeps whole targets only).
 * The corner blob moved by 7.5 px (a quarter of the spacing there) towards the rim, where the
 * fit over all 12 would follow it, or away from it: not found either (the completion matches
 * within twice the final tolerance of the model fitted without it). */
static void test_identify_fisheye_corner_issue3(void **state)
{
    (void)state;
    rigcal_target_t *t = fisheye_target();
    static const double fit[13][5] = {
        {198.23, 97.53, 12.97, 8.08, -0.001},   {236.71, 100.19, 13.20, 7.23, 0.507},
        {266.79, 107.86, 12.22, 5.02, 0.838},   {198.28, 132.03, 16.71, 14.77, 0.037},
        {245.56, 136.86, 17.12, 12.28, 0.951},  {278.01, 144.01, 15.14, 6.89, 1.236},
        {191.99, 184.79, 19.72, 18.69, -1.169}, {244.19, 191.37, 19.83, 14.86, -1.268},
        {278.33, 192.33, 16.98, 7.58, -1.369},  {178.55, 234.18, 17.16, 13.53, 0.172},
        {227.32, 241.89, 18.06, 10.90, -0.531}, {263.07, 238.27, 15.91, 5.79, -0.866},
        {69.20, 68.98, 5.19, 1.88, -1.071},
    };
    rigcal_blob_t b[13];
    blobs_from_fits(b, fit, 13);
    assert_fisheye_found(b, 13, t);
    b[11] = b[12];
    assert_fisheye_refused(b, 12, t);
    blobs_from_fits(b, fit, 13);
    b[11].ellipse[0] += 7.5;
    assert_fisheye_refused(b, 13, t);
    b[11].ellipse[0] -= 15.0;
    assert_fisheye_refused(b, 13, t);
    rigcal_target_destroy(t);
}

/* The workspace: the same labels as without one, call after call, and bad arguments. */
static void test_identify_workspace_reused(void **state)
{
    (void)state;
    assert_int_equal(rigcal_identify_workspace_create(NULL), RIGCAL_STATUS_INVAL);
    rigcal_identify_workspace_destroy(NULL);
    rigcal_identify_workspace_t *ws = NULL;
    assert_int_equal(rigcal_identify_workspace_create(&ws), RIGCAL_STATUS_OK);
    const char *specs[] = {"grid:10x10:20:5,dot=0:0:10", "cumcm2008", "hex:8x11:12:4,dot=0:0:5.8"};
    for (int round = 0; round < 2; round++)
        for (size_t q = 0; q < sizeof specs / sizeof specs[0]; q++) {
            rigcal_target_t *t = NULL;
            rigcal_target_error_t err;
            assert_int_equal(rigcal_target_from_spec(&t, &err, specs[q]), RIGCAL_STATUS_OK);
            rigcal_blob_t b[100];
            size_t n = head_on(b, t, 2.0, 0);
            int32_t a[100], w[100];
            rigcal_identify_result_t ra, rw;
            assert_int_equal(rigcal_identify(a, 100, &ra, b, n, t, NULL), RIGCAL_STATUS_OK);
            assert_int_equal(rigcal_identify_ws(ws, w, 100, &rw, b, n, t, NULL), RIGCAL_STATUS_OK);
            assert_memory_equal(a, w, n * sizeof *a);
            assert_memory_equal(&ra, &rw, sizeof ra);
            rigcal_target_destroy(t);
        }
    rigcal_identify_workspace_destroy(ws);
}

/* Median time of identifying `spec` seen whole among `nclutter` clutter blobs. */
static double time_identify(const char *spec, size_t nclutter, size_t reps, int *found)
{
    rigcal_target_t *target = NULL;
    rigcal_target_error_t err;
    assert_int_equal(rigcal_target_from_spec(&target, &err, spec), RIGCAL_STATUS_OK);
    tgt_t t;
    tgt_init(&t, target);
    scene_t *s = malloc(sizeof *s);
    int32_t *lab = malloc(t.n * sizeof *lab);
    assert_non_null(s);
    rng_t rng = {42};
    view_t v;
    int allin = 0;
    double r_px = 12.0;
    size_t nd = 0;
    for (int tries = 0; tries < 200 && !allin; tries++) {
        random_view(&v, &rng, &t, r_px, 0.0, 0.0, 0.5);
        s->n = 0;
        s->visible[0] = add_target(s, &rng, &t, &v, 0, 0.0, 0.1, &allin, NULL, &nd);
        r_px *= 0.95;
    }
    assert_true(allin);
    add_clutter(s, &rng, nclutter, v.w, v.h, NULL, 0);
    shuffle(s, &rng);
    double *ms = malloc(reps * sizeof *ms);
    rigcal_identify_result_t res;
    rigcal_identify_params_t p;
    test_params(&p);
    for (size_t q = 0; q < reps; q++) {
        struct timespec a, b;
        clock_gettime(CLOCK_MONOTONIC, &a);
        rigcal_status_t st = rigcal_identify(lab, t.n, &res, s->blobs, s->n, target, &p);
        clock_gettime(CLOCK_MONOTONIC, &b);
        ms[q] = 1e3 * (double)(b.tv_sec - a.tv_sec) + 1e-6 * (double)(b.tv_nsec - a.tv_nsec);
        *found = st == RIGCAL_STATUS_OK && res.complete;
    }
    for (size_t i = 1; i < reps; i++)
        for (size_t j = i; j > 0 && ms[j - 1] > ms[j]; j--) {
            double tmp = ms[j];
            ms[j] = ms[j - 1];
            ms[j - 1] = tmp;
        }
    double med = ms[reps / 2];
    printf("  %s with %zu blobs (%zu clutter): median %.3f ms, %s\n", spec, s->n, nclutter, med,
           *found ? "complete" : res.reason);
    free(ms);
    free(s);
    free(lab);
    tgt_free(&t);
    rigcal_target_destroy(target);
    return med;
}

/* Large scenes finish and give the expected outcome. The times are printed for information only:
 * speed figures belong to benchmarks, not to unit tests that must not flake on a loaded machine
 * or under emulation. */
static void test_identify_large_scenes(void **state)
{
    (void)state;
    int found = 0;
    time_identify("agrid:11x4:20:5", 100, 101, &found);
    assert_true(found);
    /* 1000 clutter blobs, some on the lattice's continuation, may make it refuse */
    time_identify("hex:24x28:12:4,dot=0:0:5.8,ring=23:27:2", 1000, 11, &found);
    time_identify("cumcm2008", 100, 21, &found);
    assert_true(found);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_identify_params_defaults),
        cmocka_unit_test(test_identify_bad_input),
        cmocka_unit_test(test_identify_cumcm2008_head_on),
        cmocka_unit_test(test_identify_cumcm2008_mirror_rejected),
        cmocka_unit_test(test_identify_cumcm2008_missing_circle_refused),
        cmocka_unit_test(test_identify_symmetric_grid_reason),
        cmocka_unit_test(test_identify_symmetric_grid_convention),
        cmocka_unit_test(test_identify_origin_dot_partial),
        cmocka_unit_test(test_identify_continued_plate),
        cmocka_unit_test(test_identify_ring_seen_as_dot_refused),
        cmocka_unit_test(test_identify_distorted_grid_issue3),
        cmocka_unit_test(test_identify_fisheye_grid_issue3),
        cmocka_unit_test(test_identify_fisheye_rim_issue3),
        cmocka_unit_test(test_identify_fisheye_corner_issue3),
        cmocka_unit_test(test_identify_workspace_reused),
        cmocka_unit_test(test_identify_large_scenes),
        cmocka_unit_test(test_identify_random_cumcm2008),
        cmocka_unit_test(test_identify_random_asymmetric),
        cmocka_unit_test(test_identify_random_origin_dot_grid),
        cmocka_unit_test(test_identify_random_ring_marker_plate),
        cmocka_unit_test(test_identify_random_hexagonal_markers),
        cmocka_unit_test(test_identify_random_custom_rings),
        cmocka_unit_test(test_identify_random_symmetric_refused),
        cmocka_unit_test(test_identify_random_symmetric_convention),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
