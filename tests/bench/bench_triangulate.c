/* SPDX-License-Identifier: MIT */
/* Triangulation benchmark: throughput per method (thread CPU time) and 3-D accuracy on rendered,
 * detected stereo pairs of a known rig. */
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
#include "rigcal/triangulate.h"

static const rigcal_triangulate_method_t methods[] = {
    RIGCAL_TRIANGULATE_LINEAR, RIGCAL_TRIANGULATE_OPTIMAL, RIGCAL_TRIANGULATE_MIDPOINT};
static const char *const method_names[] = {"linear", "optimal", "midpoint"};
#define N_METHODS 3

/* ---- Random numbers: splitmix64, so every run measures the same points. ------------------- */
static uint64_t rng_state = 0x7a1a06u;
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
static double gauss(void)
{
    return sqrt(-2 * log(1 - urand())) * cos(2 * M_PI * urand());
}

/* Thread CPU time in seconds: the machine may be shared, and wall time would then measure the
 * other processes too. */
static double cpu_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

/* ---- The rig: 1280x960, baseline 120 mm, slightly different cameras, a small rotation. ---- */

/* The lenses of the throughput figures: every model, and brown5 with and without its decentring
 * terms (they take different undistortion paths). */
enum { LENS_PINHOLE, LENS_BROWN5, LENS_BROWN5_TANGENTIAL, LENS_RATIONAL8, N_LENSES };
static const char *const lens_names[N_LENSES] = {
    "pinhole", "brown5 k1 -0.2 k2 0.06", "brown5 + p1 p2 1e-3", "rational8 + k4 k5 k6"};

static rigcal_rig_t make_rig(int lens)
{
    rigcal_rig_t rig;
    memset(&rig, 0, sizeof rig);
    const rigcal_model_t model = lens == LENS_PINHOLE    ? RIGCAL_MODEL_PINHOLE
                                 : lens == LENS_RATIONAL8 ? RIGCAL_MODEL_RATIONAL8
                                                          : RIGCAL_MODEL_BROWN5;
    rigcal_camera_init(&rig.left, model, 1280, 960, 1100, 1100, 639.5, 479.5);
    rigcal_camera_init(&rig.right, model, 1280, 960, 1106, 1104, 643.2, 476.8);
    if (lens != LENS_PINHOLE) {
        rig.left.dist[0] = -0.21;
        rig.left.dist[1] = 0.07;
        rig.right.dist[0] = -0.19;
        rig.right.dist[1] = 0.05;
    }
    if (lens == LENS_BROWN5_TANGENTIAL || lens == LENS_RATIONAL8) {
        rig.left.dist[2] = 1.1e-3;
        rig.left.dist[3] = -0.6e-3;
        rig.right.dist[2] = -0.8e-3;
        rig.right.dist[3] = 0.7e-3;
    }
    if (lens == LENS_RATIONAL8) {
        /* A wide-angle lens's denominator flattens the radial factor (OpenCV's rational model). */
        rig.left.dist[4] = -0.01;
        rig.left.dist[5] = 0.12;
        rig.left.dist[6] = -0.03;
        rig.left.dist[7] = 0.01;
        rig.right.dist[4] = -0.008;
        rig.right.dist[5] = 0.10;
        rig.right.dist[6] = -0.02;
        rig.right.dist[7] = 0.008;
    }
    const double rt[6] = {0.004, -0.012, 0.002, -120, 0.4, 0.9};
    memcpy(rig.rt_right_left, rt, sizeof rt);
    return rig;
}

/* ---- Throughput ------------------------------------------------------------------------------ */

/* Correspondences of random points 0.4-4 m away seen by both cameras, 0.3 px noise. */
static void make_pairs(double *ul, double *ur, size_t n, const rigcal_triangulator_t *tri)
{
    for (size_t i = 0; i < n;) {
        const double z = uniform(400, 4000);
        const double p[3] = {z * uniform(-0.5, 0.5), z * uniform(-0.4, 0.4), z};
        double pr[3];
        rigcal_pose_transform(pr, NULL, NULL, tri->rt_right_left, p);
        double *l = ul + 2 * i, *r = ur + 2 * i;
        if (rigcal_camera_project(l, NULL, NULL, &tri->left, p) != RIGCAL_STATUS_OK ||
            rigcal_camera_project(r, NULL, NULL, &tri->right, pr) != RIGCAL_STATUS_OK)
            continue;
        if (l[0] < 0 || l[0] > 1279 || l[1] < 0 || l[1] > 959 || r[0] < 0 || r[0] > 1279 ||
            r[1] < 0 || r[1] > 959)
            continue;
        for (int k = 0; k < 2; ++k) {
            l[k] += 0.3 * gauss();
            r[k] += 0.3 * gauss();
        }
        ++i;
    }
}

static int cmp_double(const void *a, const void *b)
{
    const double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

#define TRIALS 5

/* Pairs per second of rigcal_triangulate_batch over `n` pairs: `trials` trials, each repeating
 * the batch for at least `min_s` seconds of thread CPU time. `best` receives the fastest trial
 * (the least disturbed by other processes on a shared machine); returns the median. */
static double rate(double *best, const rigcal_triangulator_t *tri,
                   rigcal_triangulate_method_t method, const double *ul, const double *ur, size_t n,
                   double *xyz, double *err, double min_s, int trials, size_t *failed)
{
    double r[TRIALS];
    for (int k = 0; k < trials; ++k) {
        size_t done = 0;
        double t0 = cpu_s(), t = 0;
        do {
            rigcal_triangulate_batch(xyz, err, failed, tri, method, ul, ur, n);
            done += n;
            t = cpu_s() - t0;
        } while (t < min_s);
        r[k] = (double)done / t;
    }
    qsort(r, (size_t)trials, sizeof r[0], cmp_double);
    *best = r[trials - 1];
    return r[trials / 2];
}

static void run_throughput(int quick)
{
    const size_t n = 100000;
    const double min_s = quick ? 0.02 : 0.3;
    const int trials = quick ? 1 : TRIALS;
    double *ul = malloc(2 * n * sizeof *ul), *ur = malloc(2 * n * sizeof *ur);
    double *xyz = malloc(3 * n * sizeof *xyz), *err = malloc(n * sizeof *err);
    printf("== throughput: rigcal_triangulate_batch over %zu pairs (0.4-4 m, 0.3 px noise), "
           "single thread, thread CPU time; median and best of %d trials of >= %.2f s\n",
           n, trials, min_s);
    printf("  %-24s %-9s %22s %22s %7s\n", "rig", "method", "with error (M/s)", "xyz only (M/s)",
           "failed");
    for (int lens = 0; lens < N_LENSES; ++lens) {
        rigcal_rig_t rig = make_rig(lens);
        rigcal_triangulator_t tri;
        rigcal_triangulator_init(&tri, &rig);
        make_pairs(ul, ur, n, &tri);
        for (int m = 0; m < N_METHODS; ++m) {
            size_t failed = 0;
            double best_err, best_xyz;
            const double with_err =
                rate(&best_err, &tri, methods[m], ul, ur, n, xyz, err, min_s, trials, &failed);
            const double xyz_only =
                rate(&best_xyz, &tri, methods[m], ul, ur, n, xyz, NULL, min_s, trials, NULL);
            printf("  %-24s %-9s %8.2f (best %6.2f) %8.2f (best %6.2f) %7zu\n",
                   lens_names[lens], method_names[m],
                   with_err * 1e-6, best_err * 1e-6, xyz_only * 1e-6, best_xyz * 1e-6, failed);
        }
    }
    free(ul);
    free(ur);
    free(xyz);
    free(err);
}

/* ---- Accuracy on rendered, detected pairs ------------------------------------------------------
 */

typedef struct {
    double sum2, max;
    size_t n;
} stat_t;

static void stat_add(stat_t *s, double d)
{
    s->sum2 += d * d;
    s->max = d > s->max ? d : s->max;
    s->n++;
}

/* The pose of a target facing the rig from `dist` mm, tilted by `tilt` (rad) about an in-plane
 * axis at angle `axis`, its plate centred between the two cameras. Lattice targets are seen
 * from their -z side (front_z -1), so no flip is needed. */
static void make_pose(double rt[6], const rigcal_target_info_t *info, double dist, double tilt,
                      double axis)
{
    const double rv[3] = {tilt * cos(axis), tilt * sin(axis), 0};
    double r[9];
    rigcal_rotation_from_rvec(r, NULL, rv);
    memcpy(rt, rv, sizeof rv);
    const double c[2] = {(info->plate[0] + info->plate[2]) / 2,
                         (info->plate[1] + info->plate[3]) / 2};
    const double at[3] = {60, 0, dist};
    for (int i = 0; i < 3; ++i)
        rt[3 + i] = at[i] - (r[3 * i] * c[0] + r[3 * i + 1] * c[1]);
}

/* Index of circle `id` among the detected points, or -1. */
static int find_id(const rigcal_detect_point_t *pts, size_t n, int32_t id)
{
    for (size_t i = 0; i < n; ++i) {
        if (pts[i].id == id)
            return (int)i;
    }
    return -1;
}

static int run_accuracy(const char *spec, int distorted, int quick)
{
    rigcal_target_t *target = NULL;
    rigcal_target_error_t terr;
    if (rigcal_target_from_spec(&target, &terr, spec) != RIGCAL_STATUS_OK) {
        fprintf(stderr, "bench_triangulate: target %s: %s\n", spec, terr.message);
        return 1;
    }
    rigcal_target_info_t info;
    rigcal_target_get_info(&info, target);
    size_t n_circles = 0;
    const rigcal_circle_t *circles = rigcal_target_circles(target, &n_circles);
    rigcal_rig_t rig = make_rig(distorted ? LENS_BROWN5 : LENS_PINHOLE);
    rigcal_triangulator_t tri;
    rigcal_triangulator_init(&tri, &rig);
    rigcal_render_rig_t rrig = {rig.left, rig.right, {0}};
    memcpy(rrig.rt_right_left, rig.rt_right_left, sizeof rrig.rt_right_left);
    rigcal_image_t left, right;
    rigcal_image_alloc(&left, 1280, 960, RIGCAL_IMAGE_GREY8);
    rigcal_image_alloc(&right, 1280, 960, RIGCAL_IMAGE_GREY8);
    rigcal_detect_point_t *pl = calloc(n_circles, sizeof *pl), *pr = calloc(n_circles, sizeof *pr);
    rigcal_render_truth_point_t *tl = calloc(n_circles, sizeof *tl),
                                *tr = calloc(n_circles, sizeof *tr);
    rigcal_detector_t *det = NULL;
    rigcal_detector_create(&det, target, NULL);
    rigcal_render_params_t rp;
    rigcal_render_params_init(&rp);
    rp.blur = 0.8;
    rp.noise = 0;

    static const double dists[] = {500, 750, 1000, 1250, 1500};
    static const double tilts_deg[][2] = {{0, 0}, {25, 0}, {30, 90}, {35, 45}};
    const int n_dist = quick ? 2 : 5, n_tilt = quick ? 1 : 4;
    stat_t det_err[N_METHODS] = {{0}}, truth_err[N_METHODS] = {{0}},
           by_dist[5][N_METHODS] = {{{0}}};
    size_t n_worse = 0, n_compared = 0, pairs = 0, failures = 0;
    double sum_px[N_METHODS] = {0}, sum_dz = 0;
    /* Per distance: the detected disparity's error (x, px: the baseline runs along x) and the
     * linear method's depth error, to compare with the propagation Z^2 / (f B) * disparity. */
    stat_t disp_err[5] = {{0}}, depth_err[5] = {{0}};
    stat_t centre_err = {0};
    int rc = 0;
    for (int di = 0; di < n_dist; ++di) {
        const double dist = quick ? dists[4 * di] : dists[di];
        for (int ti = 0; ti < n_tilt; ++ti) {
            double rt[6], rt_r[6];
            make_pose(rt, &info, dist, tilts_deg[ti][0] * M_PI / 180,
                      tilts_deg[ti][1] * M_PI / 180);
            rigcal_render_rig_pose(rt_r, &rrig, rt);
            size_t cnt;
            if (rigcal_render_truth(tl, n_circles, &cnt, &rig.left, rt, target) !=
                    RIGCAL_STATUS_OK ||
                rigcal_render_truth(tr, n_circles, &cnt, &rig.right, rt_r, target) !=
                    RIGCAL_STATUS_OK ||
                rigcal_render_stereo(&left, &right, &rp, &rrig, rt, target) != RIGCAL_STATUS_OK) {
                fprintf(stderr, "bench_triangulate: render failed at %.0f mm\n", dist);
                rc = 1;
                continue;
            }
            rigcal_detect_result_t rl, rr;
            const rigcal_camera_t *cl = distorted ? &rig.left : NULL;
            const rigcal_camera_t *cr = distorted ? &rig.right : NULL;
            if (rigcal_detect(pl, n_circles, &rl, det, &left, cl, NULL) != RIGCAL_STATUS_OK ||
                rigcal_detect(pr, n_circles, &rr, det, &right, cr, NULL) != RIGCAL_STATUS_OK ||
                rl.outcome != RIGCAL_DETECT_FOUND || rr.outcome != RIGCAL_DETECT_FOUND) {
                printf("  (%.0f mm tilt %.0f: not found: %s / %s)\n", dist, tilts_deg[ti][0],
                       rl.reason, rr.reason);
                rc = 1;
                continue;
            }
            pairs++;
            for (size_t k = 0; k < n_circles; ++k) {
                const int il = find_id(pl, rl.n_points, circles[k].id);
                const int ir = find_id(pr, rr.n_points, circles[k].id);
                if (il < 0 || ir < 0)
                    continue;
                /* The circle centre in the left camera frame. */
                const double pt[3] = {circles[k].x, circles[k].y, 0};
                double truth[3];
                rigcal_pose_transform(truth, NULL, NULL, rt, pt);
                /* The detector's centres against the renderer's truth, both images. */
                stat_add(&centre_err, hypot(pl[il].centre[0] - tl[k].centre[0],
                                            pl[il].centre[1] - tl[k].centre[1]));
                stat_add(&centre_err, hypot(pr[ir].centre[0] - tr[k].centre[0],
                                            pr[ir].centre[1] - tr[k].centre[1]));
                stat_add(&disp_err[di], (pl[il].centre[0] - tl[k].centre[0]) -
                                            (pr[ir].centre[0] - tr[k].centre[0]));
                double e[N_METHODS];
                int ok = 1;
                for (int m = 0; m < N_METHODS; ++m) {
                    double xyz[3], xt[3];
                    if (rigcal_triangulate(xyz, &e[m], &tri, methods[m], pl[il].centre,
                                           pr[ir].centre) != RIGCAL_STATUS_OK ||
                        rigcal_triangulate(xt, NULL, &tri, methods[m], tl[k].centre,
                                           tr[k].centre) != RIGCAL_STATUS_OK) {
                        failures++;
                        ok = 0;
                        continue;
                    }
                    const double d = sqrt((xyz[0] - truth[0]) * (xyz[0] - truth[0]) +
                                          (xyz[1] - truth[1]) * (xyz[1] - truth[1]) +
                                          (xyz[2] - truth[2]) * (xyz[2] - truth[2]));
                    const double dt = sqrt((xt[0] - truth[0]) * (xt[0] - truth[0]) +
                                           (xt[1] - truth[1]) * (xt[1] - truth[1]) +
                                           (xt[2] - truth[2]) * (xt[2] - truth[2]));
                    stat_add(&det_err[m], d);
                    stat_add(&by_dist[di][m], d);
                    stat_add(&truth_err[m], dt);
                    sum_px[m] += e[m];
                    if (m == 1)
                        sum_dz += xyz[2] - truth[2];
                    if (m == 0)
                        stat_add(&depth_err[di], xyz[2] - truth[2]);
                }
                if (ok) {
                    n_compared++;
                    n_worse += e[1] > e[0] * (1 + 1e-9);
                }
            }
        }
    }
    printf("\n== accuracy: %s, %s rig 1280x960 baseline 120 mm, noise-free renders (blur 0.8), "
           "%zu pairs at 0.5-1.5 m, tilt 0-35 deg; rigcal_detect centres%s\n",
           spec, distorted ? "brown5 (k1 -0.21/-0.19, k2 0.07/0.05)" : "pinhole", pairs,
           distorted ? " (camera given to the detector)" : "");
    printf("  %-9s %8s %12s %12s %14s %16s\n", "method", "points", "RMS 3-D mm", "max 3-D mm",
           "mean reproj px", "truth-centre RMS");
    for (int m = 0; m < N_METHODS; ++m) {
        const stat_t *s = &det_err[m];
        printf("  %-9s %8zu %12.4f %12.4f %14.5f %13.2e mm\n", method_names[m], s->n,
               s->n ? sqrt(s->sum2 / (double)s->n) : NAN, s->max,
               s->n ? sum_px[m] / (double)s->n : NAN,
               truth_err[m].n ? sqrt(truth_err[m].sum2 / (double)truth_err[m].n) : NAN);
    }
    printf("  RMS 3-D mm by distance:");
    for (int di = 0; di < n_dist; ++di) {
        const double dist = quick ? dists[4 * di] : dists[di];
        printf("  %.0f mm:", dist);
        for (int m = 0; m < N_METHODS; ++m)
            printf(" %s %.4f", method_names[m],
                   by_dist[di][m].n ? sqrt(by_dist[di][m].sum2 / (double)by_dist[di][m].n) : NAN);
    }
    /* Depth from disparity d: Z = f B / d, so dZ = Z^2 / (f B) dd. A rotation error dth of the
     * rig about the vertical shifts every disparity by f dth (dZ = Z^2 dth / B), a baseline
     * error dB scales depth (dZ = Z dB / B): what a calibrated rig adds, at the issue's
     * stereo-calibration figures (0.003 deg, 0.01 mm). */
    const double f = rig.left.fx, b = 120, dth = 0.003 * M_PI / 180, db = 0.01;
    printf("\n  propagation (true rig): Z   disparity err RMS px   predicted depth RMS mm   "
           "measured (linear) mm   calibrated-rig depth error at 0.003 deg / 0.01 mm\n");
    for (int di = 0; di < n_dist; ++di) {
        const double z = quick ? dists[4 * di] : dists[di];
        const double dd = disp_err[di].n ? sqrt(disp_err[di].sum2 / (double)disp_err[di].n) : NAN;
        const double dz = depth_err[di].n ? sqrt(depth_err[di].sum2 / (double)depth_err[di].n)
                                          : NAN;
        printf("    %6.0f mm %13.4f %24.4f %22.4f %20.3f mm / %.3f mm\n", z, dd,
               z * z / (f * b) * dd, dz, z * z * dth / b, z * db / b);
    }
    printf("  detected centres vs truth: RMS %.4f px, max %.4f px (%zu); optimal's mean depth "
           "error %+.4f mm (bias)",
           centre_err.n ? sqrt(centre_err.sum2 / (double)centre_err.n) : NAN, centre_err.max,
           centre_err.n, det_err[1].n ? sum_dz / (double)det_err[1].n : NAN);
    printf("\n  optimal's reprojection error above linear's (beyond 1e-9 relative): %zu of %zu "
           "points; failures %zu\n",
           n_worse, n_compared, failures);
    if (failures)
        rc = 1;
    rigcal_detector_destroy(det);
    rigcal_image_free(&left);
    rigcal_image_free(&right);
    free(pl);
    free(pr);
    free(tl);
    free(tr);
    rigcal_target_destroy(target);
    return rc;
}

int main(int argc, char **argv)
{
    int quick = 0, accuracy = 1, throughput = 1;
    const char *spec = "agrid:7x6:30:9";
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--quick"))
            quick = 1;
        else if (!strcmp(argv[i], "--throughput"))
            accuracy = 0;
        else if (!strcmp(argv[i], "--accuracy"))
            throughput = 0;
        else if (!strcmp(argv[i], "--target") && i + 1 < argc)
            spec = argv[++i];
        else {
            fprintf(stderr, "usage: bench_triangulate [--quick] [--throughput | --accuracy] "
                            "[--target SPEC]\n"
                            "  --quick       short timings, 2 pairs per rig (smoke run)\n"
                            "  --throughput  the throughput figures only\n"
                            "  --accuracy    the rendered-pair accuracy only\n"
                            "  --target SPEC the rendered target (default agrid:7x6:30:9)\n");
            return 2;
        }
    }
    int rc = 0;
    if (throughput)
        run_throughput(quick);
    if (accuracy) {
        rc |= run_accuracy(spec, 0, quick);
        rc |= run_accuracy(spec, 1, quick);
    }
    return rc;
}
