/* SPDX-License-Identifier: MIT */
/* Synthetic calibration problems with known truth, shared by test_calib and bench_calib. */
#ifndef RIGCAL_TEST_CALIB_SYNTH_H
#define RIGCAL_TEST_CALIB_SYNTH_H

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "rigcal/calib.h"
#include "rigcal/camera.h"

#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif

#define SYNTH_MAX_VIEWS 64
#define SYNTH_MAX_POINTS 64

/* xorshift64* (Vigna 2016): a fixed seed per test, so failures reproduce and nothing flakes. */
typedef struct {
    uint64_t s;
} synth_rng_t;

static inline double synth_uniform(synth_rng_t *rng, double lo, double hi)
{
    rng->s ^= rng->s >> 12;
    rng->s ^= rng->s << 25;
    rng->s ^= rng->s >> 27;
    uint64_t x = rng->s * 0x2545F4914F6CDD1DULL;
    return lo + (hi - lo) * ((double)(x >> 11) * 0x1.0p-53);
}

/* Box-Muller. */
static inline double synth_gauss(synth_rng_t *rng, double sigma)
{
    double u1 = synth_uniform(rng, 1e-300, 1), u2 = synth_uniform(rng, 0, 1);
    return sigma * sqrt(-2 * log(u1)) * cos(2 * M_PI * u2);
}

typedef struct {
    rigcal_camera_t camera;
    size_t n_views;
    double rt[SYNTH_MAX_VIEWS][6];
    rigcal_calib_point_t points[SYNTH_MAX_VIEWS][SYNTH_MAX_POINTS];
    rigcal_calib_point_t clean[SYNTH_MAX_VIEWS][SYNTH_MAX_POINTS]; /* noise-free */
    rigcal_calib_view_t views[SYNTH_MAX_VIEWS];
    double target[SYNTH_MAX_POINTS][2];
    size_t n_target;
    rigcal_camera_t init; /* the truth, where a problem's fixed parameters are read from */
} synth_problem_t;

/* OpenCV's asymmetric circle grid, 4 x 11 = 44 circles, pitch 20 mm, centred on the origin. */
static inline void synth_target_grid(synth_problem_t *p)
{
    p->n_target = 0;
    for (int i = 0; i < 11; i++)
        for (int j = 0; j < 4; j++) {
            p->target[p->n_target][0] = (2 * j + i % 2) * 20.0 - 70.0;
            p->target[p->n_target][1] = i * 20.0 - 100.0;
            p->n_target++;
        }
}

/* The pose of a camera seeing the target's centre at pixel (u0, v0) from distance `dist` (mm),
 * the plane tilted by `tilt` (rad) about an in-plane axis at angle `axis`, spun by `spin`. */
static inline void synth_pose(double rt[6], const rigcal_camera_t *cam, double u0, double v0,
                              double dist, double tilt, double axis, double spin)
{
    double rs[9], rtilt[9], r[9];
    double vs[3] = {0, 0, spin}, vt[3] = {tilt * cos(axis), tilt * sin(axis), 0};
    rigcal_rotation_from_rvec(rs, NULL, vs);
    rigcal_rotation_from_rvec(rtilt, NULL, vt);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            r[3 * i + j] = 0;
            for (int k = 0; k < 3; k++)
                r[3 * i + j] += rtilt[3 * i + k] * rs[3 * k + j];
        }
    rigcal_rvec_from_rotation(rt, r);
    double x = (u0 - cam->cx) / cam->fx, y = (v0 - cam->cy) / cam->fy;
    double n = sqrt(x * x + y * y + 1);
    rt[3] = dist * x / n;
    rt[4] = dist * y / n;
    rt[5] = dist / n;
}

/* Projects target point i at pose rt; 1 if it lands inside the image where the lens model is
 * invertible (a real lens never folds the image over: past the fold-over the model maps
 * points back into the image that no lens would show). */
static inline int synth_visible(double uv[2], const synth_problem_t *p, const double rt[6],
                                size_t i)
{
    double x[3] = {p->target[i][0], p->target[i][1], 0}, xc[3], n[2];
    if (rigcal_camera_project_pose(uv, NULL, NULL, NULL, &p->camera, rt, x) != RIGCAL_STATUS_OK)
        return 0;
    if (uv[0] < 0 || uv[1] < 0 || uv[0] > p->camera.width - 1 || uv[1] > p->camera.height - 1)
        return 0;
    rigcal_pose_transform(xc, NULL, NULL, rt, x);
    if (rigcal_camera_unproject(n, NULL, &p->camera, uv) != RIGCAL_STATUS_OK)
        return 0;
    return fabs(n[0] - xc[0] / xc[2]) < 1e-9 && fabs(n[1] - xc[1] / xc[2]) < 1e-9;
}

/* How many target points `rt` shows. */
static inline size_t synth_in_view(const synth_problem_t *p, const double rt[6])
{
    size_t n = 0;
    double uv[2];
    for (size_t i = 0; i < p->n_target; i++)
        n += (size_t)synth_visible(uv, p, rt, i);
    return n;
}

/* Projects the target through `cam` at the poses in p->rt, adding Gaussian noise `sigma` px.
 * Points that are not visible (synth_visible) are dropped. */
static inline void synth_project(synth_problem_t *p, synth_rng_t *rng, double sigma)
{
    for (size_t v = 0; v < p->n_views; v++) {
        size_t n = 0;
        for (size_t i = 0; i < p->n_target; i++) {
            double uv[2];
            if (!synth_visible(uv, p, p->rt[v], i))
                continue;
            rigcal_calib_point_t *q = &p->points[v][n], *c = &p->clean[v][n];
            c->target[0] = q->target[0] = p->target[i][0];
            c->target[1] = q->target[1] = p->target[i][1];
            c->id = q->id = (int32_t)i;
            c->uv[0] = uv[0];
            c->uv[1] = uv[1];
            q->uv[0] = uv[0] + (sigma > 0 ? synth_gauss(rng, sigma) : 0);
            q->uv[1] = uv[1] + (sigma > 0 ? synth_gauss(rng, sigma) : 0);
            n++;
        }
        p->views[v].points = p->points[v];
        p->views[v].n_points = n;
        p->views[v].width = p->camera.width;
        p->views[v].height = p->camera.height;
    }
}

/* Views spread over the image: the target's centre within the middle 60 % of each axis, filling
 * about half the image, tilted between tilt_lo and tilt_hi; a pose that leaves less than three
 * quarters of the target in the image is drawn again. */
static inline void synth_random_views(synth_problem_t *p, synth_rng_t *rng, size_t n_views,
                                      double tilt_lo, double tilt_hi)
{
    const rigcal_camera_t *c = &p->camera;
    double dist0 = c->fx * 220.0 / (0.6 * c->width);
    p->n_views = n_views;
    for (size_t v = 0; v < n_views; v++)
        do {
            synth_pose(p->rt[v], c, synth_uniform(rng, 0.2, 0.8) * c->width,
                       synth_uniform(rng, 0.2, 0.8) * c->height,
                       dist0 * synth_uniform(rng, 0.8, 1.4), synth_uniform(rng, tilt_lo, tilt_hi),
                       synth_uniform(rng, 0, 2 * M_PI), synth_uniform(rng, -M_PI, M_PI));
        } while (4 * synth_in_view(p, p->rt[v]) < 3 * p->n_target);
}

/* A wide-angle 1280x960 Brown-Conrady camera (k1 = -0.3). */
static inline void synth_camera_brown5(rigcal_camera_t *c)
{
    rigcal_camera_init(c, RIGCAL_MODEL_BROWN5, 1280, 960, 900.0, 903.0, 645.3, 478.1);
    const double d[5] = {-0.30, 0.11, 0.0012, -0.0008, -0.02};
    memcpy(c->dist, d, sizeof d);
}

/* The same lens as a rational model. */
static inline void synth_camera_rational8(rigcal_camera_t *c)
{
    rigcal_camera_init(c, RIGCAL_MODEL_RATIONAL8, 1280, 960, 900.0, 903.0, 645.3, 478.1);
    const double d[8] = {-0.25, 0.08, 0.0012, -0.0008, -0.01, 0.05, 0.02, 0.004};
    memcpy(c->dist, d, sizeof d);
}

/* A random convergence problem for the global stage (no initial guess: closed_form_seed = 0).
 * two_views: just two views, both near fronto-parallel (tilt 10 to 20 degrees), pinhole with
 * the principal point fixed, where Zhang's closed form is degenerate or useless; otherwise a
 * brown5 camera (k3 fixed) with 3 to 12 views tilted 11 to 63 degrees. Random focal length
 * 500 to 2500 px, aspect within 2 %, principal point within 40 px, k1 in [-0.4, 0.1]. Noise
 * sigma 0.1 px. */
static inline void synth_random_problem(synth_problem_t *p, rigcal_calib_params_t *prm,
                                        synth_rng_t *rng, int two_views)
{
    double f = synth_uniform(rng, 500, 2500);
    rigcal_camera_init(&p->camera, two_views ? RIGCAL_MODEL_PINHOLE : RIGCAL_MODEL_BROWN5, 1280,
                       960, f, f * synth_uniform(rng, 0.98, 1.02),
                       640 + synth_uniform(rng, -40, 40), 480 + synth_uniform(rng, -30, 30));
    if (!two_views)
        p->camera.dist[0] = synth_uniform(rng, -0.4, 0.1);
    synth_target_grid(p);
    if (two_views)
        synth_random_views(p, rng, 2, 10 * M_PI / 180, 20 * M_PI / 180);
    else
        synth_random_views(p, rng, 3 + (size_t)synth_uniform(rng, 0, 10), 0.2, 1.1);
    synth_project(p, rng, 0.1);
    p->init = p->camera;
    rigcal_calib_params_init(prm);
    prm->model = p->camera.model;
    prm->closed_form_seed = 0;
    if (two_views) {
        prm->fixed |= RIGCAL_CALIB_FIX_PRINCIPAL;
        prm->initial = &p->init; /* only the fixed principal point is read from it */
    } else {
        prm->fixed |= RIGCAL_CALIB_FIX_K3;
    }
}

/* Whether `r` reached the optimum `ref` the local stage finds from the truth. */
static inline int synth_same_optimum(const rigcal_calib_result_t *r,
                                     const rigcal_calib_result_t *ref)
{
    return fabs(r->rms_px - ref->rms_px) <= 1e-6 * ref->rms_px &&
           fabs(r->camera.fx - ref->camera.fx) <= 1e-3 * ref->sigma[0];
}

#endif
