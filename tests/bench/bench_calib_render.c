/* SPDX-License-Identifier: MIT */
/* Calibration figures on rendered sets with known truth: images rendered by apps/render, circles
 * found by the real detector, the lens fitted, centres re-corrected with the fitted lens and the
 * fit repeated until stable; the result compared with the camera that rendered the images. */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "render.h"
#include "rigcal/calib.h"
#include "rigcal/camera.h"
#include "rigcal/detect.h"
#include "rigcal/target.h"

#include "test_calib_synth.h"

#define MAX_VIEWS 32
#define MAX_CIRCLES 64

static double cpu_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

/* One rendered set. */
typedef struct {
    const char *name;
    const char *target_spec;
    int32_t width, height;
    double fx, fy, cx, cy;
    double dist[5];          /* brown5 */
    int n_views;             /* 1: the single-view (known focal length) setting */
    double fill;             /* the target's larger extent as a fraction of the image's smaller */
    double tilt_lo, tilt_hi; /* deg, spread evenly over the views */
    double blur, noise, vignetting, gradient;
    double spread_lo; /* the target centre lies in [lo, 1 - lo] of each image axis */
} scene_t;

/* A pose showing the whole target (every outline clear of the border by 6 px + a radius) with
 * tilt `tilt` (rad), the target centre near pixel (u0, v0); 0 on success. The pose is drawn
 * around the nominal one and shrunk (moved away) until every circle is visible. */
static int scene_pose(double rt[6], const scene_t *s, const rigcal_camera_t *cam,
                      const rigcal_target_t *target, synth_rng_t *rng, double tilt)
{
    rigcal_target_info_t info;
    rigcal_target_get_info(&info, target);
    size_t n = 0;
    rigcal_render_truth_point_t truth[MAX_CIRCLES];
    const double extent = fmax(info.plate[2] - info.plate[0], info.plate[3] - info.plate[1]);
    double dist = cam->fx * extent / (s->fill * (s->width < s->height ? s->width : s->height));
    /* Target centre to origin, then (for a print facing +z) the flip that shows its front. */
    const double shift[6] = {
        0, 0, 0, -(info.plate[0] + info.plate[2]) / 2, -(info.plate[1] + info.plate[3]) / 2, 0};
    const double flip[6] = {info.front_z > 0 ? M_PI : 0, 0, 0, 0, 0, 0};
    for (int attempt = 0; attempt < 400; attempt++) {
        if (attempt && attempt % 40 == 0)
            dist *= 1.08;
        double base[6], a[6];
        synth_pose(base, cam, synth_uniform(rng, s->spread_lo, 1 - s->spread_lo) * s->width,
                   synth_uniform(rng, s->spread_lo, 1 - s->spread_lo) * s->height,
                   dist * synth_uniform(rng, 0.95, 1.1), tilt, synth_uniform(rng, 0, 2 * M_PI),
                   synth_uniform(rng, -M_PI, M_PI));
        rigcal_pose_compose(a, base, flip);
        rigcal_pose_compose(rt, a, shift);
        if (rigcal_render_truth(truth, MAX_CIRCLES, &n, cam, rt, target) != RIGCAL_STATUS_OK)
            continue;
        int ok = 1;
        for (size_t k = 0; k < n && ok; k++) {
            const double r_px = cam->fx * truth[k].radius / rt[5];
            const double m = 6 + 1.2 * r_px;
            ok = truth[k].visibility == RIGCAL_RENDER_VISIBLE && truth[k].centre[0] > m &&
                 truth[k].centre[1] > m && truth[k].centre[0] < s->width - m &&
                 truth[k].centre[1] < s->height - m;
        }
        if (ok)
            return 0;
    }
    return -1;
}

typedef struct {
    rigcal_image_t images[MAX_VIEWS];
    double rt[MAX_VIEWS][6];
    rigcal_render_truth_point_t truth[MAX_VIEWS][MAX_CIRCLES];
    size_t n_circles;
    int n;
    double radius_min, radius_max; /* image radius of the circles, px */
    double render_ms;
} rendered_t;

static int render_scene(rendered_t *out, const scene_t *s, const rigcal_camera_t *cam,
                        const rigcal_target_t *target, uint64_t seed)
{
    synth_rng_t rng = {seed};
    memset(out, 0, sizeof *out);
    out->radius_min = INFINITY;
    const double t0 = cpu_ms();
    for (int v = 0; v < s->n_views; v++) {
        const double tilt = (s->tilt_lo + (s->tilt_hi - s->tilt_lo) *
                                              (s->n_views > 1 ? (double)v / (s->n_views - 1) : 0)) *
                            M_PI / 180;
        if (scene_pose(out->rt[v], s, cam, target, &rng, tilt) != 0) {
            printf("  %s: no pose shows the whole target at tilt %.0f deg\n", s->name,
                   tilt * 180 / M_PI);
            return -1;
        }
        rigcal_render_truth(out->truth[v], MAX_CIRCLES, &out->n_circles, cam, out->rt[v], target);
        for (size_t k = 0; k < out->n_circles; k++) {
            const double r = cam->fx * out->truth[v][k].radius / out->rt[v][5];
            out->radius_min = fmin(out->radius_min, r);
            out->radius_max = fmax(out->radius_max, r);
        }
        rigcal_render_params_t rp;
        rigcal_render_params_init(&rp);
        rp.blur = s->blur;
        rp.noise = s->noise;
        rp.vignetting = s->vignetting;
        rp.gradient = s->gradient;
        rp.gradient_angle = synth_uniform(&rng, 0, 2 * M_PI);
        rp.seed = seed * 1000 + (uint64_t)v;
        if (rigcal_image_alloc(&out->images[v], s->width, s->height, RIGCAL_IMAGE_GREY8) !=
                RIGCAL_STATUS_OK ||
            rigcal_render(&out->images[v], &rp, cam, out->rt[v], target) != RIGCAL_STATUS_OK) {
            printf("  %s: view %d does not render\n", s->name, v);
            return -1;
        }
        out->n = v + 1;
    }
    out->render_ms = cpu_ms() - t0;
    return 0;
}

static void rendered_free(rendered_t *r)
{
    for (int v = 0; v < r->n; v++)
        rigcal_image_free(&r->images[v]);
}

/* Detections of every view (with `camera`, or without when NULL): views with every circle
 * identified, `used[v]` nonzero for them. */
typedef struct {
    rigcal_calib_point_t points[MAX_VIEWS][MAX_CIRCLES];
    rigcal_calib_view_t views[MAX_VIEWS];
    int view_of[MAX_VIEWS]; /* rendered view index of calibration view i */
    size_t n_views;
    size_t n_complete;       /* of which with every circle identified */
    double err_rms, err_max; /* detected centre minus truth over the used points, px */
    size_t n_points;
} detections_t;

static int detect_views(detections_t *d, rigcal_detector_t *det, const rendered_t *r,
                        const rigcal_camera_t *camera)
{
    memset(d, 0, sizeof *d);
    rigcal_detect_point_t pts[MAX_CIRCLES];
    double s2 = 0;
    for (int v = 0; v < r->n; v++) {
        rigcal_detect_result_t res;
        if (rigcal_detect(pts, MAX_CIRCLES, &res, det, &r->images[v], camera, NULL) !=
            RIGCAL_STATUS_OK)
            return -1;
        /* As rigcal calibrate: a view with at least 6 identified circles (all of a target with
         * fewer) is used. */
        const size_t need = res.n_circles < 6 ? res.n_circles : 6;
        if (res.outcome != RIGCAL_DETECT_FOUND)
            printf("    view %d%s: %zu of %zu circles%s: %s\n", v, camera ? " (with the lens)" : "",
                   res.n_needed, res.n_circles, res.n_points >= need ? " (used)" : "", res.reason);
        if (res.n_points < need)
            continue;
        d->n_complete += res.outcome == RIGCAL_DETECT_FOUND;
        size_t i = d->n_views++;
        for (size_t k = 0; k < res.n_points; k++) {
            const rigcal_render_truth_point_t *t = NULL;
            for (size_t c = 0; c < r->n_circles; c++)
                if (r->truth[v][c].id == pts[k].id)
                    t = &r->truth[v][c];
            rigcal_calib_point_t *q = &d->points[i][k];
            q->id = pts[k].id;
            memcpy(q->target, pts[k].target, sizeof q->target);
            memcpy(q->uv, pts[k].centre, sizeof q->uv);
            if (t) {
                const double e = hypot(q->uv[0] - t->centre[0], q->uv[1] - t->centre[1]);
                s2 += e * e;
                d->err_max = fmax(d->err_max, e);
                d->n_points++;
            }
        }
        d->views[i] = (rigcal_calib_view_t){d->points[i], res.n_points, r->images[v].width,
                                            r->images[v].height};
        d->view_of[i] = v;
    }
    d->err_rms = d->n_points ? sqrt(s2 / (double)d->n_points) : NAN;
    return 0;
}

/* The RMS and largest difference between the projections of `fit` and `truth` over a grid of
 * pixels (every 8 px): each pixel unprojected through the true model, the ray projected through
 * the fitted one. No rotation is fitted between the two: the difference includes any error in
 * focal length and principal point. */
static void projection_difference(double *rms, double *max, const rigcal_camera_t *fit,
                                  const rigcal_camera_t *truth)
{
    double s2 = 0, mx = 0;
    size_t n = 0;
    for (int y = 0; y < truth->height; y += 8)
        for (int x = 0; x < truth->width; x += 8) {
            const double uv[2] = {x, y};
            double nrm[2], p[2];
            if (rigcal_camera_unproject(nrm, NULL, truth, uv) != RIGCAL_STATUS_OK)
                continue;
            const double X[3] = {nrm[0], nrm[1], 1};
            if (rigcal_camera_project(p, NULL, NULL, fit, X) != RIGCAL_STATUS_OK)
                continue;
            const double e = hypot(p[0] - uv[0], p[1] - uv[1]);
            s2 += e * e;
            mx = fmax(mx, e);
            n++;
        }
    *rms = n ? sqrt(s2 / (double)n) : NAN;
    *max = mx;
}

/* A whole calibration as `rigcal calibrate` does it on images (calib_fit, here with the truth
 * compared after every round): detect without a lens model, fit, then re-detect with the fitted
 * lens (identification and true centres in undistorted coordinates) and refit from the previous
 * camera until the RMS changes by less than 0.1 % (at most `max_rounds` re-detections). Prints a
 * line per round; returns the final fit. */
static int calibrate_rendered(rigcal_calib_result_t *res, detections_t *d, const scene_t *s,
                              const rendered_t *r, const rigcal_target_t *target,
                              const rigcal_camera_t *truth, rigcal_calib_params_t *prm,
                              int max_rounds)
{
    /* As rigcal calibrate: the first round without a lens model; the later ones with the fitted
     * lens, which the detector identifies through and corrects the centres with. */
    rigcal_detector_t *det = NULL;
    if (rigcal_detector_create(&det, target, NULL) != RIGCAL_STATUS_OK)
        return -1;
    int rc = -1;
    rigcal_camera_t cam;
    size_t n_prev = 0;
    for (int round = 0; round <= max_rounds; round++) {
        const double t0 = cpu_ms();
        if (detect_views(d, det, r, round ? &cam : NULL) != 0 || d->n_views == 0) {
            printf("  %s round %d: detection failed\n", s->name, round);
            break;
        }
        const double t_det = cpu_ms() - t0;
        rigcal_calib_params_t p = *prm;
        if (round)
            p.initial = &cam;
        rigcal_calib_result_t rr;
        const double t1 = cpu_ms();
        rigcal_status_t st = rigcal_calibrate(&rr, NULL, NULL, 0, NULL, &p, d->views, d->n_views);
        const double t_fit = cpu_ms() - t1;
        if (st != RIGCAL_STATUS_OK) {
            printf("  %s round %d: %s: %s\n", s->name, round, rigcal_status_name(st), rr.message);
            break;
        }
        double prms, pmax;
        projection_difference(&prms, &pmax, &rr.camera, truth);
        printf("  round %d: %zu/%d views (%zu complete), detected centres vs truth rms %.4f max "
               "%.4f px; fit rms "
               "%.4f px, fx %+.4f fy %+.4f cx %+.4f cy %+.4f px, projection diff rms %.4f max "
               "%.4f px (cpu: detect %.0f ms, fit %.0f ms)\n",
               round, d->n_views, r->n, d->n_complete, d->err_rms, d->err_max, rr.rms_px,
               rr.camera.fx - truth->fx, rr.camera.fy - truth->fy, rr.camera.cx - truth->cx,
               rr.camera.cy - truth->cy, prms, pmax, t_det, t_fit);
        const double prev = round ? res->rms_px : 0;
        *res = rr;
        cam = rr.camera;
        rc = 0;
        if (round && d->n_views == n_prev && fabs(rr.rms_px - prev) < 1e-3 * (prev + 1e-3))
            break;
        n_prev = d->n_views;
    }
    rigcal_detector_destroy(det);
    return rc;
}

static rigcal_camera_t scene_camera(const scene_t *s)
{
    rigcal_camera_t cam;
    rigcal_camera_init(&cam, RIGCAL_MODEL_BROWN5, s->width, s->height, s->fx, s->fy, s->cx, s->cy);
    memcpy(cam.dist, s->dist, sizeof s->dist);
    return cam;
}

/* A multi-view set: every figure of the first bullet. */
static int bench_set(const scene_t *s, int rounds, uint64_t seed)
{
    rigcal_target_t *target = NULL;
    rigcal_target_error_t terr;
    if (rigcal_target_from_spec(&target, &terr, s->target_spec) != RIGCAL_STATUS_OK)
        return -1;
    const rigcal_camera_t truth = scene_camera(s);
    rendered_t *r = calloc(1, sizeof *r);
    detections_t *d = calloc(1, sizeof *d);
    int rc = render_scene(r, s, &truth, target, seed);
    printf("\n== %s: %d views %dx%d of %s, f %.1f/%.1f, k1 %.2f k2 %.2f, circle radius %.1f-%.1f "
           "px, tilt %.0f-%.0f deg, blur %.1f, noise %.1f, vignetting %.2f, gradient %.2f "
           "(rendering: %.0f ms cpu)\n",
           s->name, s->n_views, s->width, s->height, s->target_spec, s->fx, s->fy, s->dist[0],
           s->dist[1], r->radius_min, r->radius_max, s->tilt_lo, s->tilt_hi, s->blur, s->noise,
           s->vignetting, s->gradient, r->render_ms);
    if (rc == 0) {
        rigcal_calib_params_t prm;
        rigcal_calib_params_init(&prm);
        prm.model = RIGCAL_MODEL_BROWN5;
        rigcal_calib_result_t res;
        rc = calibrate_rendered(&res, d, s, r, target, &truth, &prm, rounds);
        if (rc == 0) {
            double prms, pmax;
            projection_difference(&prms, &pmax, &res.camera, &truth);
            /* With an exact model the residual RMS of a least-squares fit is the centre error
             * times sqrt(1 - P / 2N) (P unknowns, N points): the noise floor. */
            size_t unknowns = 6 * d->n_views;
            for (int k = 0; k < rigcal_model_param_count(prm.model); k++)
                unknowns += !(prm.fixed & (1u << k));
            const double floor_px =
                d->err_rms * sqrt(1 - (double)unknowns / (2.0 * (double)d->n_points));
            printf("  RESULT views used %zu/%d (%zu with every circle); focal error fx %+.4f "
                   "(sigma %.4f) fy %+.4f px "
                   "(sigma %.4f) [target <= 0.05]; principal point error %.4f px (cx %+.4f cy "
                   "%+.4f) [target <= 0.1]; projection difference vs true model rms %.4f px, max "
                   "%.4f px [target <= 0.05 rms]; reprojection rms %.4f px vs noise floor %.4f px "
                   "(detected centres vs truth rms %.4f px)\n",
                   d->n_views, r->n, d->n_complete, res.camera.fx - truth.fx, res.sigma[0],
                   res.camera.fy - truth.fy, res.sigma[1],
                   hypot(res.camera.cx - truth.cx, res.camera.cy - truth.cy),
                   res.camera.cx - truth.cx, res.camera.cy - truth.cy, prms, pmax, res.rms_px,
                   floor_px, d->err_rms);
        }
    }
    rendered_free(r);
    free(r);
    free(d);
    rigcal_target_destroy(target);
    return rc;
}

/* The seed setting: single views of cumcm2008, f known, principal point at the centre. The
 * pose from the detected centres, then the five centres' projections against the truth. */
static int bench_seed(int frames)
{
    const scene_t s = {"seed", "cumcm2008", 1024, 768, 1577, 1577, 511.5, 383.5, {0},
                       1,      0.55,        0,    0,   1.0,  2.0,  0.2,   0.2,   0.35};
    rigcal_target_t *target = NULL;
    rigcal_target_error_t terr;
    if (rigcal_target_from_spec(&target, &terr, s.target_spec) != RIGCAL_STATUS_OK)
        return -1;
    rigcal_camera_t truth = scene_camera(&s);
    truth.model = RIGCAL_MODEL_PINHOLE;
    rigcal_detector_t *det = NULL;
    rigcal_detector_create(&det, target, NULL);
    rendered_t *r = calloc(1, sizeof *r);
    detections_t *d = calloc(1, sizeof *d);
    double s2_fit = 0, s2_det = 0, worst = 0;
    size_t n = 0, solved = 0;
    printf("\n== seed setting: %d single views 1024x768 of cumcm2008, f = 1577 known, principal "
           "point fixed at the centre, tilt 0-60 deg, blur 1, noise 2, vignetting 0.2, gradient "
           "0.2\n",
           frames);
    for (int fr = 0; fr < frames; fr++) {
        scene_t sf = s;
        sf.tilt_lo = sf.tilt_hi = 60.0 * fr / (frames > 1 ? frames - 1 : 1);
        if (render_scene(r, &sf, &truth, target, 77 + (uint64_t)fr) != 0)
            continue;
        if (detect_views(d, det, r, NULL) == 0 && d->n_views == 1) {
            rigcal_calib_params_t prm;
            rigcal_calib_params_init(&prm);
            prm.model = RIGCAL_MODEL_PINHOLE;
            prm.fixed = RIGCAL_CALIB_FIX_FOCAL | RIGCAL_CALIB_FIX_PRINCIPAL | RIGCAL_CALIB_FIX_SKEW;
            prm.initial = &truth;
            rigcal_calib_result_t res;
            rigcal_calib_view_result_t vr;
            rigcal_status_t st = rigcal_calibrate(&res, &vr, NULL, 0, NULL, &prm, d->views, 1);
            if (st != RIGCAL_STATUS_OK)
                printf("    view %d: %s: %s\n", fr, rigcal_status_name(st), res.message);
            if (st == RIGCAL_STATUS_OK) {
                double fs2 = 0;
                for (size_t k = 0; k < d->views[0].n_points; k++) {
                    const rigcal_calib_point_t *q = &d->points[0][k];
                    const rigcal_render_truth_point_t *t = &r->truth[0][0];
                    for (size_t c = 0; c < r->n_circles; c++)
                        if (r->truth[0][c].id == q->id)
                            t = &r->truth[0][c];
                    double uv[2];
                    const double X[3] = {q->target[0], q->target[1], 0};
                    rigcal_camera_project_pose(uv, NULL, NULL, NULL, &res.camera,
                                               vr.rt_camera_target, X);
                    const double e = hypot(uv[0] - t->centre[0], uv[1] - t->centre[1]);
                    const double ed = hypot(q->uv[0] - t->centre[0], q->uv[1] - t->centre[1]);
                    fs2 += e * e;
                    s2_fit += e * e;
                    s2_det += ed * ed;
                    n++;
                }
                worst = fmax(worst, sqrt(fs2 / (double)d->views[0].n_points));
                solved++;
            }
        }
        rendered_free(r);
    }
    printf("  RESULT %zu/%d views solved; five centres projected through the fitted pose vs "
           "truth: rms %.4f px over all, worst view rms %.4f px [target <= 0.01]; detected "
           "centres vs truth rms %.4f px\n",
           solved, frames, n ? sqrt(s2_fit / (double)n) : NAN, worst,
           n ? sqrt(s2_det / (double)n) : NAN);
    free(r);
    free(d);
    rigcal_detector_destroy(det);
    rigcal_target_destroy(target);
    return solved == (size_t)frames ? 0 : -1;
}

int main(int argc, char **argv)
{
    int quick = argc > 1 && !strcmp(argv[1], "--quick");
    setvbuf(stdout, NULL, _IOLBF, 0); /* progress as it comes, also into a file */
    const int views = quick ? 10 : 25, rounds = quick ? 2 : 4;
    /* The hard set: wide angle (k1 -0.35), large circles close up, tilts to 70 deg,
     * vignetting and uneven light, blur 1 px, noise sigma 3. */
    const scene_t hard = {"hard: wide angle, large circles",
                          "agrid:11x4:20:9",
                          1280,
                          960,
                          700.0,
                          701.5,
                          643.7,
                          481.2,
                          {-0.35, 0.12, 0.0006, -0.0004, 0.0},
                          views,
                          0.95,
                          0,
                          70,
                          1.0,
                          3.0,
                          0.3,
                          0.3,
                          0.35};
    /* An easy set: small circles, moderate distortion. */
    const scene_t easy = {"easy: small circles, moderate distortion",
                          "agrid:11x4:20:4",
                          1280,
                          960,
                          1100.0,
                          1101.0,
                          641.9,
                          478.6,
                          {-0.10, 0.03, 0.0004, -0.0003, 0.0},
                          views,
                          0.6,
                          10,
                          50,
                          1.0,
                          2.0,
                          0.1,
                          0.1,
                          0.2};
    int bad = 0;
    printf("bench_calib_render: times are thread CPU time\n");
    bad |= bench_set(&hard, rounds, 11) != 0;
    bad |= bench_set(&easy, rounds, 23) != 0;
    bad |= bench_seed(quick ? 3 : 20) != 0;
    return bad;
}
