/* SPDX-License-Identifier: MIT */
/* Detection benchmark: renders its own frames, prints centre error vs truth, rates and times. */
#include <malloc.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "render.h"
#include "rigcal/camera.h"
#include "rigcal/detect.h"
#include "rigcal/target.h"

/* ---- Allocation counter: the program is linked with -Wl,--wrap=malloc,... so every call from
 * the statically linked library (and this program) is counted. -------------------------------- */
void *__real_malloc(size_t n);
void *__real_calloc(size_t n, size_t s);
void *__real_realloc(void *p, size_t n);
void *__wrap_malloc(size_t n);
void *__wrap_calloc(size_t n, size_t s);
void *__wrap_realloc(void *p, size_t n);
static size_t n_allocs; /* the bench program's own counter (not library state) */
void *__wrap_malloc(size_t n)
{
    n_allocs++;
    return __real_malloc(n);
}
void *__wrap_calloc(size_t n, size_t s)
{
    n_allocs++;
    return __real_calloc(n, s);
}
void *__wrap_realloc(void *p, size_t n)
{
    n_allocs++;
    return __real_realloc(p, n);
}

/* ---- Random numbers: splitmix64, so every run renders the same sets. ----------------------- */
static uint64_t rng_state = 0x1234567;
static double urand(void)
{
    uint64_t z = (rng_state += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    z ^= z >> 31;
    return (double)(z >> 11) * (1.0 / 9007199254740992.0);
}
static double uniform(double a, double b)
{
    return a + (b - a) * urand();
}

/* Thread CPU time: the machine running the bench may be shared, and wall time then measures the
 * other processes as much as the detector. */
static double now_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

/* ---- Scenes --------------------------------------------------------------------------------- */

typedef struct {
    const char *name;
    const char *target_spec;
    int32_t width, height;
    double f;
    int distortion;      /* 0 none; 1 barrel k1 -0.25 k2 0.08 (camera given to the detector) */
    double r_min, r_max; /* circle image radius range, px */
    double tilt_max_deg;
    int frames;
} set_t;

/* Pose of the target seen with tilt `tilt` (rad) about an in-plane axis at `axis_angle`, in-plane
 * rotation `spin`, plate centre at normalised image offset (ox, oy), at distance z. */
static void make_pose(double rt[6], const rigcal_target_info_t *info, double tilt,
                      double axis_angle, double spin, double ox, double oy, double z)
{
    /* front_z = +1 targets are seen from their +z side: flip by pi about x first. */
    double r0[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
    if (info->front_z > 0) {
        r0[4] = -1;
        r0[8] = -1;
    }
    double rz[9], rtilt[9];
    const double vz[3] = {0, 0, spin};
    rigcal_rotation_from_rvec(rz, NULL, vz);
    const double vt[3] = {tilt * cos(axis_angle), tilt * sin(axis_angle), 0};
    rigcal_rotation_from_rvec(rtilt, NULL, vt);
    double a[9], r[9];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            a[3 * i + j] = 0;
            for (int k = 0; k < 3; k++)
                a[3 * i + j] += r0[3 * i + k] * rz[3 * k + j];
        }
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            r[3 * i + j] = 0;
            for (int k = 0; k < 3; k++)
                r[3 * i + j] += rtilt[3 * i + k] * a[3 * k + j];
        }
    rigcal_rvec_from_rotation(rt, r);
    const double c[3] = {(info->plate[0] + info->plate[2]) / 2,
                         (info->plate[1] + info->plate[3]) / 2, 0};
    for (int i = 0; i < 3; i++)
        rt[3 + i] = z * (i == 0   ? ox
                         : i == 1 ? oy
                                  : 1) -
                    (r[3 * i] * c[0] + r[3 * i + 1] * c[1] + r[3 * i + 2] * c[2]);
}

/* ---- Statistics ------------------------------------------------------------------------------ */

#define MAX_SAMPLES 400000
typedef struct {
    double *ex, *ey; /* errors, px */
    size_t n;
    /* Printed as "cov rms" and "bound rms" (centre errors only): the RMS of the points' reported
     * standard deviations (cov), and of the noise bound of a blurred edge (worst_t's crb) at the
     * frame's noise. */
    double var_sum; /* sum of the points' reported variances (trace of cov), px^2 */
    double crb_sum; /* sum of the squared noise bounds, px^2 */
} errs_t;

static void errs_add(errs_t *e, double dx, double dy)
{
    if (e->n >= MAX_SAMPLES)
        return;
    if (!e->ex) {
        e->ex = malloc(MAX_SAMPLES * sizeof *e->ex);
        e->ey = malloc(MAX_SAMPLES * sizeof *e->ey);
    }
    e->ex[e->n] = dx;
    e->ey[e->n] = dy;
    e->n++;
}

static int cmp_double(const void *a, const void *b)
{
    const double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

static void errs_print(const char *label, const errs_t *e)
{
    if (!e->n) {
        printf("  %-26s      n=0\n", label);
        return;
    }
    double s2 = 0, mx = 0, bx = 0, by = 0;
    double *d = malloc(e->n * sizeof *d);
    for (size_t i = 0; i < e->n; i++) {
        const double r = hypot(e->ex[i], e->ey[i]);
        d[i] = r;
        s2 += r * r;
        mx = r > mx ? r : mx;
        bx += e->ex[i];
        by += e->ey[i];
    }
    qsort(d, e->n, sizeof *d, cmp_double);
    const double p99 = d[(size_t)floor(0.99 * (double)(e->n - 1))];
    printf("  %-26s n=%6zu  rms %.4f  p99 %.4f  max %.4f  bias (%+.4f, %+.4f) px", label, e->n,
           sqrt(s2 / (double)e->n), p99, mx, bx / (double)e->n, by / (double)e->n);
    if (e->var_sum > 0)
        printf("  cov rms %.4f", sqrt(e->var_sum / (double)e->n));
    if (e->crb_sum > 0)
        printf("  bound rms %.4f", sqrt(e->crb_sum / (double)e->n));
    printf("\n");
    free(d);
}

/* ---- The worst points (--worst N): every parameter of the circle and its frame, and the error
 * over the noise bound of a blurred edge, to tell a noise tail (ratio ~3-4) from a systematic
 * miss. The bound: a straight edge ink + C Phi(d / s) under white noise sigma_n gives the centre
 * a Fisher information C^2 P / (4 sqrt(pi) s sigma_n^2) per axis over an outline of perimeter P
 * (cos^2 of the normal's angle averages 1/2), so the 2-D RMS bound is sqrt(2 / that); s is the
 * blur sigma with the pixel's box, sqrt(blur^2 + 1/12). -------------------------------------- */
typedef struct {
    double err, dx, dy, crb;
    double edx, edy; /* the fitted ellipse's centre less the truth's */
    double ta, tb;   /* the true semi-axes (pinhole part of the camera) */
    int set, frame, id;
    double u, v, a, b, tilt, blur, noise, vign, grad, contrast, residual, gap;
    int n_edges;
} worst_t;

#define MAX_WORST 200
static worst_t worst[MAX_WORST];
static int n_worst, want_worst;
/* --noise-scale: the rendered noise times this (0: the systematic error alone). */
static double noise_scale = 1.0;
/* --frame: only this frame of each set is rendered and measured (-1: all). */
static int only_frame = -1;

/* Semi-axes (major first) of the ellipse that circle (x, y, r) of the target plane projects to
 * under the pinhole part of `cam` from pose `rt`: the conic H^-T C H^-1, H = K [r1 r2 t]. */
static void true_axes(double axes[2], const rigcal_camera_t *cam, const double rt[6], double x,
                      double y, double r)
{
    double rm[9];
    rigcal_rotation_from_rvec(rm, NULL, rt);
    const double k[9] = {cam->fx, 0, cam->cx, 0, cam->fy, cam->cy, 0, 0, 1};
    const double m[9] = {rm[0], rm[1], rt[3], rm[3], rm[4], rt[4], rm[6], rm[7], rt[5]};
    double h[9], hi[9];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            h[3 * i + j] = 0;
            for (int q = 0; q < 3; q++)
                h[3 * i + j] += k[3 * i + q] * m[3 * q + j];
        }
    const double det = h[0] * (h[4] * h[8] - h[5] * h[7]) - h[1] * (h[3] * h[8] - h[5] * h[6]) +
                       h[2] * (h[3] * h[7] - h[4] * h[6]);
    hi[0] = (h[4] * h[8] - h[5] * h[7]) / det;
    hi[1] = (h[2] * h[7] - h[1] * h[8]) / det;
    hi[2] = (h[1] * h[5] - h[2] * h[4]) / det;
    hi[3] = (h[5] * h[6] - h[3] * h[8]) / det;
    hi[4] = (h[0] * h[8] - h[2] * h[6]) / det;
    hi[5] = (h[2] * h[3] - h[0] * h[5]) / det;
    hi[6] = (h[3] * h[7] - h[4] * h[6]) / det;
    hi[7] = (h[1] * h[6] - h[0] * h[7]) / det;
    hi[8] = (h[0] * h[4] - h[1] * h[3]) / det;
    const double c[9] = {1, 0, -x, 0, 1, -y, -x, -y, x * x + y * y - r * r};
    double t[9], q[9];
    for (int i = 0; i < 3; i++) /* t = C Hi */
        for (int j = 0; j < 3; j++) {
            t[3 * i + j] = 0;
            for (int l = 0; l < 3; l++)
                t[3 * i + j] += c[3 * i + l] * hi[3 * l + j];
        }
    for (int i = 0; i < 3; i++) /* q = Hi^T t */
        for (int j = 0; j < 3; j++) {
            q[3 * i + j] = 0;
            for (int l = 0; l < 3; l++)
                q[3 * i + j] += hi[3 * l + i] * t[3 * l + j];
        }
    /* Centre form: the 2x2 block A, centre u0 = -A^-1 b, value f0 = c - b . A^-1 b. */
    const double a11 = q[0], a12 = q[1], a22 = q[4], b1 = q[2], b2 = q[5];
    const double da = a11 * a22 - a12 * a12;
    const double u0 = -(a22 * b1 - a12 * b2) / da, v0 = -(a11 * b2 - a12 * b1) / da;
    const double f0 = q[8] + b1 * u0 + b2 * v0;
    const double tr = a11 + a22, root = sqrt((a11 - a22) * (a11 - a22) + 4 * a12 * a12);
    const double l1 = 0.5 * (tr - root), l2 = 0.5 * (tr + root);
    axes[0] = sqrt(-f0 / l1);
    axes[1] = sqrt(-f0 / l2);
    if (axes[1] > axes[0]) {
        const double tmp = axes[0];
        axes[0] = axes[1];
        axes[1] = tmp;
    }
}

static void worst_add(const worst_t *w)
{
    if (want_worst <= 0)
        return;
    int k = n_worst < want_worst ? n_worst++ : want_worst - 1;
    if (k == want_worst - 1 && n_worst == want_worst && worst[k].err >= w->err)
        return;
    worst[k] = *w;
    while (k > 0 && worst[k - 1].err < worst[k].err) {
        const worst_t t = worst[k - 1];
        worst[k - 1] = worst[k];
        worst[k] = t;
        k--;
    }
}

static void worst_print(const char *const *set_names)
{
    if (want_worst <= 0)
        return;
    printf("\n== the %d worst centres: error (dx, dy), error over the noise bound; set frame id; "
           "image position; semi-axes; tilt; blur, noise, vignetting, gradient; blob contrast, "
           "fit residual, edge points; gap to the nearest other outline (px); the fitted "
           "ellipse's centre less the true ellipse's\n",
           n_worst);
    for (int i = 0; i < n_worst; i++) {
        const worst_t *w = &worst[i];
        printf("  %.4f (%+.4f,%+.4f) x%4.1f  %-26s fr %3d id %3d  (%6.1f,%6.1f)  a %5.2f b %5.2f  "
               "tilt %4.1f  blur %.2f noise %.2f vign %.2f grad %+.2f  C %5.1f res %.3f n %3d "
               "gap %5.1f  ell (%+.4f,%+.4f) true a %.2f b %.2f\n",
               w->err, w->dx, w->dy, w->err / w->crb, set_names[w->set], w->frame, w->id, w->u, w->v,
               w->a, w->b, w->tilt, w->blur, w->noise, w->vign, w->grad, w->contrast, w->residual,
               w->n_edges, w->gap, w->edx, w->edy, w->ta, w->tb);
    }
}

/* ---- Truth matcher (only with --truth-match): identification by the renderer's truth, to
 * measure the centre accuracy apart from identification. -------------------------------------- */
typedef struct {
    const rigcal_render_truth_point_t *truth;
    size_t n;
} truth_ctx_t;

static rigcal_status_t truth_identify(void *user, int32_t *blob_of_circle, size_t capacity,
                                      rigcal_identify_result_t *result, const rigcal_blob_t *blobs,
                                      size_t n_blobs, const rigcal_target_t *target,
                                      const rigcal_identify_params_t *params)
{
    (void)target;
    (void)params;
    const truth_ctx_t *t = user;
    memset(result, 0, sizeof *result);
    for (size_t k = 0; k < t->n && k < capacity; k++) {
        blob_of_circle[k] = -1;
        if (t->truth[k].visibility != RIGCAL_RENDER_VISIBLE)
            continue;
        for (size_t b = 0; b < n_blobs; b++) {
            if (hypot(blobs[b].ellipse[0] - t->truth[k].ellipse[0],
                      blobs[b].ellipse[1] - t->truth[k].ellipse[1]) < 1.0) {
                blob_of_circle[k] = (int32_t)b;
                result->n_identified++;
                break;
            }
        }
    }
    result->complete = result->n_identified == t->n;
    return result->n_identified ? RIGCAL_STATUS_OK : RIGCAL_STATUS_NOTFOUND;
}

/* Identification with its allocations counted apart, from a workspace kept across frames
 * (`user`, as the detector keeps its own): the split of the per-frame figure. */
static size_t identify_allocs;
static rigcal_status_t counting_identify(void *user, int32_t *blob_of_circle, size_t capacity,
                                         rigcal_identify_result_t *result,
                                         const rigcal_blob_t *blobs, size_t n_blobs,
                                         const rigcal_target_t *target,
                                         const rigcal_identify_params_t *params)
{
    const size_t a0 = n_allocs;
    rigcal_status_t st =
        rigcal_identify_ws(user, blob_of_circle, capacity, result, blobs, n_blobs, target, params);
    identify_allocs += n_allocs - a0;
    return st;
}

/* ---- One accuracy set ------------------------------------------------------------------------ */

typedef struct {
    errs_t centre, ellipse;
    errs_t by_tilt[4], by_tilt_e[4], by_size[4], by_size_e[4];
    size_t frames, found, visible_points, found_points, mislabels;
    double *times;
} acc_t;

static const double tilt_edges[5] = {0, 20, 40, 55, 70.0001};
static const double size_edges[5] = {0, 10, 20, 40, 1e9};

static int run_set(const set_t *s, int set_index, int truth_match, acc_t *acc)
{
    /* Each set its own random sequence: a set's scenes do not depend on which sets ran before
     * (--set), and with --frame the skipped frames draw the same numbers. */
    rng_state = 0x1234567 + 0x9e3779b97f4a7c15ull * ((uint64_t)set_index << 32);
    rigcal_target_t *target = NULL;
    rigcal_target_error_t terr;
    if (rigcal_target_from_spec(&target, &terr, s->target_spec) != RIGCAL_STATUS_OK) {
        fprintf(stderr, "bench_detect: target %s: %s\n", s->target_spec, terr.message);
        return -1;
    }
    rigcal_target_info_t info;
    rigcal_target_get_info(&info, target);
    size_t n_circles = 0;
    rigcal_target_circles(target, &n_circles);
    rigcal_camera_t cam;
    rigcal_camera_init(&cam, s->distortion ? RIGCAL_MODEL_BROWN5 : RIGCAL_MODEL_PINHOLE, s->width,
                       s->height, s->f, s->f, (s->width - 1) / 2.0, (s->height - 1) / 2.0);
    if (s->distortion) {
        cam.dist[0] = -0.25;
        cam.dist[1] = 0.08;
    }
    rigcal_image_t img;
    rigcal_image_alloc(&img, s->width, s->height, RIGCAL_IMAGE_GREY8);
    rigcal_render_truth_point_t *truth = calloc(n_circles, sizeof *truth);
    rigcal_detect_point_t *pts = calloc(n_circles, sizeof *pts);
    truth_ctx_t tctx = {truth, n_circles};
    rigcal_detect_params_t dp;
    rigcal_detect_params_init(&dp);
    if (truth_match) {
        dp.identify_fn = truth_identify;
        dp.identify_user = &tctx;
    }
    rigcal_detector_t *det = NULL;
    rigcal_detector_create(&det, target, &dp);
    memset(acc, 0, sizeof *acc);
    acc->times = calloc((size_t)s->frames, sizeof *acc->times);
    /* The regular radius in mm, for the distance of a wanted image radius. */
    const double r_mm = info.radius;
    for (int fr = 0; fr < s->frames; fr++) {
        double rt[6];
        double tilt = 0;
        int ok = 0;
        for (int attempt = 0; attempt < 200 && !ok; attempt++) {
            const double r_px = exp(uniform(log(s->r_min), log(s->r_max)));
            tilt = uniform(0, s->tilt_max_deg) * M_PI / 180;
            const double z = s->f * r_mm / r_px;
            make_pose(rt, &info, tilt, uniform(0, 2 * M_PI), uniform(0, 2 * M_PI),
                      uniform(-0.25, 0.25) * s->width / s->f,
                      uniform(-0.25, 0.25) * s->height / s->f, z);
            size_t cnt = 0;
            if (rigcal_render_truth(truth, n_circles, &cnt, &cam, rt, target) != RIGCAL_STATUS_OK)
                continue;
            ok = 1;
            for (size_t k = 0; k < n_circles; k++)
                ok &= truth[k].visibility == RIGCAL_RENDER_VISIBLE;
            /* Whole outline, blur included, clear of the border band the detector excludes. */
            for (size_t k = 0; k < n_circles && ok; k++) {
                const double margin = 6 + 1.2 * r_px;
                ok &= truth[k].centre[0] > margin && truth[k].centre[1] > margin &&
                      truth[k].centre[0] < s->width - margin &&
                      truth[k].centre[1] < s->height - margin;
            }
        }
        if (!ok)
            continue;
        rigcal_render_params_t rp;
        rigcal_render_params_init(&rp);
        rp.blur = uniform(0.5, 1.5);
        rp.noise = uniform(1, 3) * noise_scale;
        rp.seed = (uint64_t)fr + 1;
        rp.vignetting = uniform(0, 0.3);
        rp.gradient = uniform(-0.3, 0.3);
        rp.gradient_angle = uniform(0, 2 * M_PI);
        if (only_frame >= 0 && fr != only_frame)
            continue;
        if (rigcal_render(&img, &rp, &cam, rt, target) != RIGCAL_STATUS_OK)
            continue;
        rigcal_detect_result_t res;
        const double t0 = now_ms();
        rigcal_status_t st =
            rigcal_detect(pts, n_circles, &res, det, &img, s->distortion ? &cam : NULL, NULL);
        acc->times[acc->frames] = now_ms() - t0;
        acc->frames++;
        acc->visible_points += n_circles;
        if (st != RIGCAL_STATUS_OK)
            continue;
        if (res.outcome == RIGCAL_DETECT_FOUND)
            acc->found++;
        const double tilt_deg = tilt * 180 / M_PI;
        for (size_t j = 0; j < res.n_points; j++) {
            const rigcal_detect_point_t *p = &pts[j];
            const rigcal_render_truth_point_t *t = NULL;
            for (size_t k = 0; k < n_circles; k++)
                if (truth[k].id == p->id)
                    t = &truth[k];
            if (!t)
                continue;
            const double dx = p->centre[0] - t->centre[0], dy = p->centre[1] - t->centre[1];
            /* A mislabel: the point is nearer another circle's truth than a radius. */
            if (hypot(dx, dy) > 0.5 * p->axes[1]) {
                acc->mislabels++;
                continue;
            }
            acc->found_points++;
            size_t nb = 0;
            const rigcal_blob_t *blobs = rigcal_detector_blobs(det, &nb);
            const rigcal_blob_t *bl =
                p->blob >= 0 && (size_t)p->blob < nb ? &blobs[p->blob] : NULL;
            const double a = p->axes[0], b = p->axes[1];
            const double perim = M_PI * (3 * (a + b) - sqrt((3 * a + b) * (a + 3 * b)));
            const double sb = sqrt(rp.blur * rp.blur + 1.0 / 12);
            const double c = bl ? fabs(bl->contrast) : 190;
            const double crb = sqrt(8 * sqrt(M_PI) * sb * rp.noise * rp.noise / (c * c * perim));
            errs_add(&acc->centre, dx, dy);
            acc->centre.var_sum += p->cov[0] + p->cov[3];
            acc->centre.crb_sum += crb * crb;
            if (want_worst > 0) {
                /* Nearest other outline: centre distance less both major semi-axes (a lower
                 * bound on the gap between the outlines). */
                double gap = 1e9;
                for (size_t q = 0; q < res.n_points; q++)
                    if (q != j)
                        gap = fmin(gap, hypot(pts[q].ellipse[0] - p->ellipse[0],
                                              pts[q].ellipse[1] - p->ellipse[1]) -
                                            p->axes[0] - pts[q].axes[0]);
                worst_t w = {hypot(dx, dy),
                                   dx,
                                   dy,
                                   crb,
                                   p->ellipse[0] - t->ellipse[0],
                                   p->ellipse[1] - t->ellipse[1],
                                   0,
                                   0,
                                   set_index,
                                   fr,
                                   p->id,
                                   t->centre[0],
                                   t->centre[1],
                                   a,
                                   b,
                                   tilt_deg,
                                   rp.blur,
                                   rp.noise,
                                   rp.vignetting,
                                   rp.gradient,
                                   c,
                                   p->residual_px,
                                   gap,
                                   bl ? bl->n_edges : 0};
                double ta[2];
                true_axes(ta, &cam, rt, t->target[0], t->target[1], t->radius);
                w.ta = ta[0];
                w.tb = ta[1];
                worst_add(&w);
            }
            const double ex = p->ellipse[0] - t->centre[0], ey = p->ellipse[1] - t->centre[1];
            errs_add(&acc->ellipse, ex, ey);
            const double r = sqrt(p->axes[0] * p->axes[1]);
            for (int q = 0; q < 4; q++) {
                if (tilt_deg >= tilt_edges[q] && tilt_deg < tilt_edges[q + 1]) {
                    errs_add(&acc->by_tilt[q], dx, dy);
                    errs_add(&acc->by_tilt_e[q], ex, ey);
                }
                if (r >= size_edges[q] && r < size_edges[q + 1]) {
                    errs_add(&acc->by_size[q], dx, dy);
                    acc->by_size[q].var_sum += p->cov[0] + p->cov[3];
                    acc->by_size[q].crb_sum += crb * crb;
                    errs_add(&acc->by_size_e[q], ex, ey);
                }
            }
        }
    }
    rigcal_detector_destroy(det);
    rigcal_image_free(&img);
    free(truth);
    free(pts);
    rigcal_target_destroy(target);
    return 0;
}

static double median(double *v, size_t n)
{
    if (!n)
        return NAN;
    qsort(v, n, sizeof *v, cmp_double);
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

static void print_set(const set_t *s, const acc_t *a)
{
    printf("\n== %s: %s %dx%d f=%.0f%s, radius %.0f-%.0f px, tilt 0-%.0f deg, blur 0.5-1.5, "
           "noise 1-3, vignetting 0-0.3, gradient +-0.3\n",
           s->name, s->target_spec, s->width, s->height, s->f,
           s->distortion ? " barrel k1=-0.25 k2=0.08 (camera given)" : "", s->r_min, s->r_max,
           s->tilt_max_deg);
    printf("  frames %zu, found %zu (%.1f%%), points %zu/%zu (%.2f%%), mislabels %zu\n", a->frames,
           a->found, 100.0 * (double)a->found / (double)(a->frames ? a->frames : 1),
           a->found_points, a->visible_points,
           100.0 * (double)a->found_points / (double)(a->visible_points ? a->visible_points : 1),
           a->mislabels);
    errs_print("centre (true) vs truth", &a->centre);
    errs_print("ellipse centre vs truth", &a->ellipse);
    char lab[64];
    for (int b = 0; b < 4; b++) {
        snprintf(lab, sizeof lab, "tilt %2.0f-%2.0f centre", tilt_edges[b], tilt_edges[b + 1]);
        errs_print(lab, &a->by_tilt[b]);
        snprintf(lab, sizeof lab, "tilt %2.0f-%2.0f ellipse", tilt_edges[b], tilt_edges[b + 1]);
        errs_print(lab, &a->by_tilt_e[b]);
    }
    for (int b = 0; b < 4; b++) {
        if (b < 3)
            snprintf(lab, sizeof lab, "r %2.0f-%2.0f px centre", size_edges[b], size_edges[b + 1]);
        else
            snprintf(lab, sizeof lab, "r >= %2.0f px centre", size_edges[b]);
        errs_print(lab, &a->by_size[b]);
        if (b < 3)
            snprintf(lab, sizeof lab, "r %2.0f-%2.0f px ellipse", size_edges[b], size_edges[b + 1]);
        else
            snprintf(lab, sizeof lab, "r >= %2.0f px ellipse", size_edges[b]);
        errs_print(lab, &a->by_size_e[b]);
    }
}

static void free_acc(acc_t *a)
{
    errs_t *all[] = {&a->centre, &a->ellipse};
    for (int i = 0; i < 2; i++) {
        free(all[i]->ex);
        free(all[i]->ey);
    }
    for (int b = 0; b < 4; b++) {
        free(a->by_tilt[b].ex);
        free(a->by_tilt[b].ey);
        free(a->by_tilt_e[b].ex);
        free(a->by_tilt_e[b].ey);
        free(a->by_size[b].ex);
        free(a->by_size[b].ey);
        free(a->by_size_e[b].ex);
        free(a->by_size_e[b].ey);
    }
    free(a->times);
}

/* ---- Timing sets: the same frame detected repeatedly after a warm-up, allocations counted. -- */

static int run_timing(const char *label, const char *spec, int32_t w, int32_t h, double f,
                      double r_px, int reps)
{
    rigcal_target_t *target = NULL;
    rigcal_target_error_t terr;
    if (rigcal_target_from_spec(&target, &terr, spec) != RIGCAL_STATUS_OK)
        return -1;
    rigcal_target_info_t info;
    rigcal_target_get_info(&info, target);
    size_t n_circles = 0;
    rigcal_target_circles(target, &n_circles);
    rigcal_camera_t cam;
    rigcal_camera_init(&cam, RIGCAL_MODEL_PINHOLE, w, h, f, f, (w - 1) / 2.0, (h - 1) / 2.0);
    rigcal_image_t img;
    rigcal_image_alloc(&img, w, h, RIGCAL_IMAGE_GREY8);
    rigcal_detect_point_t *pts = calloc(n_circles, sizeof *pts);
    rigcal_detector_t *det = NULL, *det_own = NULL;
    rigcal_identify_workspace_t *iws = NULL;
    rigcal_identify_workspace_create(&iws);
    rigcal_detect_params_t dp;
    rigcal_detect_params_init(&dp);
    rigcal_detector_create(&det_own, target, &dp); /* end to end: its own workspace */
    dp.identify_fn = counting_identify;
    dp.identify_user = iws;
    rigcal_detector_create(&det, target, &dp);
    /* A few distinct frames (poses), each timed `reps` times. */
    enum { NPOSE = 5 };
    double *times = calloc((size_t)(NPOSE * reps), sizeof *times);
    double *stage[5];
    for (int i = 0; i < 5; i++)
        stage[i] = calloc((size_t)(NPOSE * reps), sizeof *stage[i]);
    size_t nt = 0, found = 0, allocs = 0, id_allocs = 0, frames = 0, own_allocs = 0;
    rigcal_detect_stats_t last = {0};
    long heap_delta = 0;
    for (int pz = 0; pz < NPOSE; pz++) {
        double rt[6];
        const double tilt = (10.0 + 12.0 * pz) * M_PI / 180;
        make_pose(rt, &info, tilt, 0.7 * pz, 0.4 + pz, 0.02, -0.01, f * info.radius / r_px);
        rigcal_render_params_t rp;
        rigcal_render_params_init(&rp);
        rp.blur = 1.0;
        rp.noise = 2.0;
        rp.vignetting = 0.2;
        rp.seed = (uint64_t)pz + 7;
        if (rigcal_render(&img, &rp, &cam, rt, target) != RIGCAL_STATUS_OK) {
            fprintf(stderr, "bench_detect: render failed for %s\n", label);
            continue;
        }
        rigcal_detect_result_t res;
        /* Warm-up: the workspace grows to this frame's needs. */
        rigcal_detect(pts, n_circles, &res, det, &img, NULL, NULL);
        const size_t a0 = n_allocs, ia0 = identify_allocs;
        const struct mallinfo2 m0 = mallinfo2();
        for (int r = 0; r < reps; r++) {
            rigcal_detect_stats_t stt;
            const double t0 = now_ms();
            rigcal_detect(pts, n_circles, &res, det, &img, NULL, &stt);
            stage[0][nt] = stt.threshold_ms;
            stage[1][nt] = stt.components_ms;
            stage[2][nt] = stt.edges_ms + stt.fit_ms;
            stage[3][nt] = stt.identify_ms;
            stage[4][nt] = stt.centre_ms;
            times[nt++] = now_ms() - t0;
            found += res.outcome == RIGCAL_DETECT_FOUND;
            if (res.outcome != RIGCAL_DETECT_FOUND && r == 0)
                printf("  (%s pose %d: %zu/%zu identified: %s)\n", label, pz, res.n_needed,
                       n_circles, res.reason);
            frames++;
            last = stt;
        }
        const struct mallinfo2 m1 = mallinfo2();
        allocs += (n_allocs - a0) - (identify_allocs - ia0);
        id_allocs += identify_allocs - ia0;
        heap_delta += (long)m1.uordblks - (long)m0.uordblks;
        /* the plain detector, identification included, after its own warm-up frame */
        rigcal_detect(pts, n_circles, &res, det_own, &img, NULL, NULL);
        const size_t o0 = n_allocs;
        for (int r = 0; r < 3; r++)
            rigcal_detect(pts, n_circles, &res, det_own, &img, NULL, NULL);
        own_allocs += n_allocs - o0;
    }
    const double med = median(times, nt);
    printf("  %-12s %4dx%-4d %2zu circles r~%2.0f px: median %7.3f ms, found %zu/%zu, "
           "allocations after warm-up %zu (+%zu in identification), heap delta %ld B; end to "
           "end (detector's own workspace, %d frames) %zu\n"
           "  %-12s stages (median ms): threshold %.3f, components %.3f, edges+fit %.3f, "
           "identify %.3f, centre %.3f; last frame: %zu runs, %zu components, %zu blobs\n",
           label, w, h, n_circles, r_px, med, found, frames, allocs, id_allocs, heap_delta,
           3 * NPOSE, own_allocs, "", median(stage[0], nt), median(stage[1], nt),
           median(stage[2], nt), median(stage[3], nt), median(stage[4], nt), last.n_runs,
           last.n_components, last.n_blobs);
    free(times);
    for (int i = 0; i < 5; i++)
        free(stage[i]);
    free(pts);
    rigcal_detector_destroy(det);
    rigcal_detector_destroy(det_own);
    rigcal_identify_workspace_destroy(iws);
    rigcal_image_free(&img);
    rigcal_target_destroy(target);
    return 0;
}

int main(int argc, char **argv)
{
    int truth_match = 0, quick = 0, timing_only = 0, no_timing = 0;
    const char *only = NULL;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--truth-match"))
            truth_match = 1;
        else if (!strcmp(argv[i], "--quick"))
            quick = 1;
        else if (!strcmp(argv[i], "--timing"))
            timing_only = 1;
        else if (!strcmp(argv[i], "--no-timing"))
            no_timing = 1;
        else if (!strcmp(argv[i], "--worst") && i + 1 < argc &&
                 (want_worst = atoi(argv[++i])) > 0 && want_worst <= MAX_WORST)
            continue;
        else if (!strcmp(argv[i], "--frame") && i + 1 < argc)
            only_frame = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--noise-scale") && i + 1 < argc)
            noise_scale = atof(argv[++i]);
        else if (!strcmp(argv[i], "--set") && i + 1 < argc)
            only = argv[++i];
        else {
            fprintf(stderr,
                    "usage: bench_detect [--quick] [--timing | --no-timing] [--truth-match]\n"
                    "                    [--worst N] [--set NAME]\n"
                    "  --quick        few frames per set (smoke run)\n"
                    "  --timing       the timing sets only\n"
                    "  --no-timing    the accuracy sets only\n"
                    "  --truth-match  identify blobs by the renderer's truth instead of\n"
                    "                 rigcal_identify (centre accuracy alone)\n"
                    "  --worst N      list the N (<= %d) worst centres over all sets run, with\n"
                    "                 their circle's and frame's parameters\n"
                    "  --set NAME     only the accuracy sets whose name contains NAME\n"
                    "                 (=NAME: only the set named NAME)\n"
                    "  --frame N      only frame N of each set (the same scene as in a full run)\n"
                    "  --noise-scale X  the sets' noise times X (0: systematic errors alone;\n"
                    "                 the poses and other parameters stay the same)\n"
                    "  BENCH_FRAMES=N in the environment: frames per set (default 100)\n",
                    MAX_WORST);
            return 2;
        }
    }
    int nf = quick ? 6 : 100;
    if (getenv("BENCH_FRAMES"))
        nf = atoi(getenv("BENCH_FRAMES"));
    const set_t sets[] = {
        {"cumcm2008", "cumcm2008", 1024, 768, 1577, 0, 5, 60, 70, nf},
        {"agrid 11x4", "agrid:11x4:20:6", 1280, 960, 1100, 0, 5, 30, 70, nf},
        {"agrid 11x4 distorted", "agrid:11x4:20:6", 1280, 960, 900, 1, 5, 30, 60, nf},
        {"cumcm2008 distorted", "cumcm2008", 1024, 768, 1000, 1, 5, 60, 60, nf},
        /* Close range: the radius bins from 30 px up, which the sets above rarely reach with the
         * whole target in view. */
        {"cumcm2008 close", "cumcm2008", 1280, 960, 1100, 0, 30, 60, 70, nf},
        {"cumcm2008 close distorted", "cumcm2008", 1280, 960, 900, 1, 30, 60, 60, nf},
    };
    printf("bench_detect: %s identification, %d frames per set\n",
           truth_match ? "truth-matched" : "rigcal_identify", nf);
    int rc = 0;
    const char *set_names[sizeof sets / sizeof sets[0]];
    for (size_t i = 0; i < sizeof sets / sizeof sets[0]; i++)
        set_names[i] = sets[i].name;
    for (size_t i = 0; !timing_only && i < sizeof sets / sizeof sets[0]; i++) {
        acc_t a;
        if (only &&
            (only[0] == '=' ? strcmp(sets[i].name, only + 1) : !strstr(sets[i].name, only)))
            continue;
        if (run_set(&sets[i], (int)i, truth_match, &a) != 0) {
            rc = 1;
            continue;
        }
        print_set(&sets[i], &a);
        free_acc(&a);
    }
    worst_print(set_names);
    if (no_timing)
        return rc;
    printf("\n== timing, single thread, thread CPU time per rigcal_detect call (blur 1, noise 2, "
           "vignetting 0.2; 5 poses tilt 10-58 deg; stage figures are the library's wall-clock "
           "stats)\n");
    const int reps = quick ? 3 : 20;
    run_timing("cumcm2008", "cumcm2008", 1024, 768, 1577, 40, reps);
    run_timing("agrid 4x11", "agrid:4x11:20:6", 1280, 960, 1100, 10, reps);
    run_timing("agrid 4x11", "agrid:4x11:20:6", 4000, 3000, 3400, 30, reps);
    run_timing("cumcm2008", "cumcm2008", 4000, 3000, 3400, 60, reps);
    return rc;
}
