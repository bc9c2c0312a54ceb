/* SPDX-License-Identifier: MIT */
/* Tests of the detection pipeline: each stage alone, the true-centre correction, bad input. */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "render.h"
#include "rigcal/camera.h"
#include "rigcal/detect.h"
#include "rigcal/image.h"
#include "rigcal/target.h"

/* ---- Helpers -------------------------------------------------------------------------------- */

/* Exact-enough area coverage of a disc on a pixel: 32 x 32 sub-samples where the pixel straddles
 * the edge (coverage error <= 1/1024 of a grey step, far below the tolerances below). */
static double disc_coverage(double px, double py, double cx, double cy, double r)
{
    const double d = hypot(px - cx, py - cy);
    if (d <= r - 0.75)
        return 1;
    if (d >= r + 0.75)
        return 0;
    int in = 0;
    for (int j = 0; j < 32; j++)
        for (int i = 0; i < 32; i++) {
            const double x = px - 0.5 + (i + 0.5) / 32, y = py - 0.5 + (j + 0.5) / 32;
            in += (x - cx) * (x - cx) + (y - cy) * (y - cy) < r * r;
        }
    return in / 1024.0;
}

/* Pose of the target: tilt about an in-plane axis, spin about the target normal, plate centre at
 * normalised image offset (ox, oy), distance z (mm). */
static void make_pose(double rt[6], const rigcal_target_info_t *info, double tilt,
                      double axis_angle, double spin, double ox, double oy, double z)
{
    double r0[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
    if (info->front_z > 0) {
        r0[4] = -1;
        r0[8] = -1;
    }
    double rz[9], rtilt[9], a[9], r[9];
    const double vz[3] = {0, 0, spin};
    const double vt[3] = {tilt * cos(axis_angle), tilt * sin(axis_angle), 0};
    rigcal_rotation_from_rvec(rz, NULL, vz);
    rigcal_rotation_from_rvec(rtilt, NULL, vt);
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
    assert_int_equal(rigcal_rvec_from_rotation(rt, r), RIGCAL_STATUS_OK);
    const double c[3] = {(info->plate[0] + info->plate[2]) / 2,
                         (info->plate[1] + info->plate[3]) / 2, 0};
    for (int i = 0; i < 3; i++)
        rt[3 + i] = z * (i == 0   ? ox
                         : i == 1 ? oy
                                  : 1) -
                    (r[3 * i] * c[0] + r[3 * i + 1] * c[1] + r[3 * i + 2] * c[2]);
}

/* A rendered scene of a built-in or spec target with its truth. */
typedef struct {
    rigcal_target_t *target;
    rigcal_camera_t camera;
    rigcal_image_t image;
    double rt[6];
    rigcal_render_truth_point_t truth[64];
    size_t n;
} scene_t;

/* The scene of a pinhole camera of focal `f` from pose `rt`, or (rt NULL) make_pose's. */
static void scene_render_pose(scene_t *s, const char *spec, int32_t w, int32_t h, double f,
                              const double *rt, double tilt_deg, double spin, double ox, double oy,
                              double z, const rigcal_render_params_t *rp)
{
    memset(s, 0, sizeof *s);
    rigcal_target_error_t err;
    assert_int_equal(rigcal_target_from_spec(&s->target, &err, spec), RIGCAL_STATUS_OK);
    rigcal_target_info_t info;
    assert_int_equal(rigcal_target_get_info(&info, s->target), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_camera_init(&s->camera, RIGCAL_MODEL_PINHOLE, w, h, f, f, (w - 1) / 2.0,
                                        (h - 1) / 2.0),
                     RIGCAL_STATUS_OK);
    if (rt)
        memcpy(s->rt, rt, sizeof s->rt);
    else
        make_pose(s->rt, &info, tilt_deg * M_PI / 180, 0.3, spin, ox, oy, z);
    assert_int_equal(rigcal_image_alloc(&s->image, w, h, RIGCAL_IMAGE_GREY8), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_render(&s->image, rp, &s->camera, s->rt, s->target), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_render_truth(s->truth, 64, &s->n, &s->camera, s->rt, s->target),
                     RIGCAL_STATUS_OK);
}

static void scene_render_with(scene_t *s, const char *spec, int32_t w, int32_t h, double f,
                              double tilt_deg, double spin, double ox, double oy, double z,
                              const rigcal_render_params_t *rp)
{
    scene_render_pose(s, spec, w, h, f, NULL, tilt_deg, spin, ox, oy, z, rp);
}

static void scene_render(scene_t *s, const char *spec, int32_t w, int32_t h, double f,
                         double tilt_deg, double spin, double ox, double oy, double z, double blur,
                         double noise, uint64_t seed)
{
    rigcal_render_params_t rp;
    rigcal_render_params_init(&rp);
    rp.blur = blur;
    rp.noise = noise;
    rp.seed = seed;
    scene_render_with(s, spec, w, h, f, tilt_deg, spin, ox, oy, z, &rp);
}

/* A scene through a brown5 lens of focal `f`, principal point (cx, cy) and k1, k2 = `k`; `pose`
 * holds make_pose's tilt (rad), axis angle, spin, ox, oy and z. */
static void scene_render_lens(scene_t *s, const char *spec, int32_t w, int32_t h, double f,
                              double cx, double cy, const double k[2], const double pose[6],
                              const rigcal_render_params_t *rp)
{
    memset(s, 0, sizeof *s);
    rigcal_target_error_t err;
    assert_int_equal(rigcal_target_from_spec(&s->target, &err, spec), RIGCAL_STATUS_OK);
    rigcal_target_info_t info;
    rigcal_target_get_info(&info, s->target);
    assert_int_equal(rigcal_camera_init(&s->camera, RIGCAL_MODEL_BROWN5, w, h, f, f, cx, cy),
                     RIGCAL_STATUS_OK);
    s->camera.dist[0] = k[0];
    s->camera.dist[1] = k[1];
    make_pose(s->rt, &info, pose[0], pose[1], pose[2], pose[3], pose[4], pose[5]);
    assert_int_equal(rigcal_image_alloc(&s->image, w, h, RIGCAL_IMAGE_GREY8), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_render(&s->image, rp, &s->camera, s->rt, s->target), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_render_truth(s->truth, 64, &s->n, &s->camera, s->rt, s->target),
                     RIGCAL_STATUS_OK);
}

static void scene_free(scene_t *s)
{
    rigcal_image_free(&s->image);
    rigcal_target_destroy(s->target);
}

/* Test-only identification by the renderer's truth: isolates the centre measurement from the
 * identification module. A blob is circle k's if its ellipse centre is within 1 px of the
 * truth's. */
static rigcal_status_t truth_identify(void *user, int32_t *blob_of_circle, size_t capacity,
                                      rigcal_identify_result_t *result, const rigcal_blob_t *blobs,
                                      size_t n_blobs, const rigcal_target_t *target,
                                      const rigcal_identify_params_t *params)
{
    (void)target;
    (void)params;
    const scene_t *s = user;
    memset(result, 0, sizeof *result);
    for (size_t k = 0; k < s->n && k < capacity; k++) {
        blob_of_circle[k] = -1;
        for (size_t b = 0; b < n_blobs; b++)
            if (hypot(blobs[b].ellipse[0] - s->truth[k].ellipse[0],
                      blobs[b].ellipse[1] - s->truth[k].ellipse[1]) < 1.0) {
                blob_of_circle[k] = (int32_t)b;
                result->n_identified++;
            }
    }
    result->complete = result->n_identified == s->n;
    return result->n_identified ? RIGCAL_STATUS_OK : RIGCAL_STATUS_NOTFOUND;
}

/* A detector for the scene's target whose identification is the renderer's truth. */
static rigcal_detector_t *truth_detector(scene_t *s)
{
    rigcal_detect_params_t p;
    rigcal_detect_params_init(&p);
    p.identify_fn = truth_identify;
    p.identify_user = s;
    rigcal_detector_t *det = NULL;
    assert_int_equal(rigcal_detector_create(&det, s->target, &p), RIGCAL_STATUS_OK);
    return det;
}

static const rigcal_render_truth_point_t *truth_of(const scene_t *s, int32_t id)
{
    for (size_t k = 0; k < s->n; k++)
        if (s->truth[k].id == id)
            return &s->truth[k];
    return NULL;
}

/* ---- Stage 1: threshold --------------------------------------------------------------------- */

/* Discs on a plate lit from one corner and vignetted: the plate at the far corner (~100) is
 * darker than a global threshold halfway between the lit corner's ink and plate. */
static void test_detect_threshold_vignetted(void **state)
{
    (void)state;
    const int32_t w = 320, h = 240;
    rigcal_image_t im;
    assert_int_equal(rigcal_image_alloc(&im, w, h, RIGCAL_IMAGE_GREY8), RIGCAL_STATUS_OK);
    const double cx[6] = {40, 160, 280, 40, 160, 280}, cy[6] = {60, 60, 60, 180, 180, 180};
    const double rad[6] = {6, 20, 35, 12, 4.5, 28};
    for (int32_t y = 0; y < h; y++)
        for (int32_t x = 0; x < w; x++) {
            const double rr = hypot(x - 40.0, y - 30.0) / hypot(w - 41.0, h - 31.0);
            const double light = 1.0 - 0.55 * rr * rr; /* 1 .. 0.45, cos^4-like */
            double ink = 0;
            for (int k = 0; k < 6; k++)
                ink += disc_coverage(x, y, cx[k], cy[k], rad[k]);
            const double v = light * (230 - 200 * ink);
            ((uint8_t *)rigcal_image_row(&im, y))[x] = (uint8_t)lround(v);
        }
    rigcal_target_t *t;
    assert_int_equal(rigcal_target_create_builtin(&t, "cumcm2008"), RIGCAL_STATUS_OK);
    rigcal_detector_t *det;
    assert_int_equal(rigcal_detector_create(&det, t, NULL), RIGCAL_STATUS_OK);
    uint8_t *mask = malloc((size_t)w * h);
    assert_non_null(mask);
    assert_int_equal(rigcal_detect_threshold(mask, (size_t)w, det, &im, 0), RIGCAL_STATUS_OK);
    size_t wrong = 0, checked = 0;
    for (int32_t y = 0; y < h; y++)
        for (int32_t x = 0; x < w; x++) {
            double dmin = 1e9;
            int inside = 0;
            for (int k = 0; k < 6; k++) {
                const double dd = hypot(x - cx[k], y - cy[k]) - rad[k];
                dmin = fabs(dd) < fabs(dmin) ? dd : dmin;
                inside |= dd < 0;
            }
            if (fabs(dmin) < 1.0)
                continue; /* edge pixels may go either way */
            checked++;
            if (mask[(size_t)y * w + x] != inside && wrong < 5)
                print_message("wrong mask at %d %d (inside %d, dmin %.2f, v %d)\n", x, y, inside,
                              dmin, ((uint8_t *)rigcal_image_row(&im, y))[x]);
            wrong += mask[(size_t)y * w + x] != inside;
        }
    assert_true(checked > 50000);
    assert_int_equal(wrong, 0);
    /* A global threshold halfway between ink and plate at the lit corner fails here, which is
     * what makes the test meaningful: the dark corner's plate is below it. */
    const uint8_t far_plate = ((uint8_t *)rigcal_image_row(&im, h - 1))[w - 1];
    assert_true(far_plate < (230 + 30) / 2);
    free(mask);
    rigcal_detector_destroy(det);
    rigcal_target_destroy(t);
    rigcal_image_free(&im);
}

/* ---- Stage 2: components -------------------------------------------------------------------- */

static void test_detect_components_count(void **state)
{
    (void)state;
    const int32_t w = 200, h = 120;
    uint8_t *mask = calloc((size_t)w * h, 1);
    assert_non_null(mask);
    /* Three filled discs, one ring (hole radius 5 in radius 12), one 2x2 speck, a bar that
     * touches the border. */
    for (int32_t y = 0; y < h; y++)
        for (int32_t x = 0; x < w; x++) {
            const double d1 = hypot(x - 30, y - 30), d2 = hypot(x - 80, y - 30),
                         d3 = hypot(x - 130.5, y - 40.5), d4 = hypot(x - 60, y - 85);
            int on = d1 < 10 || d2 < 15 || d3 < 6 || (d4 < 12 && d4 >= 5);
            on |= x >= 150 && x < 152 && y >= 90 && y < 92;
            on |= x >= 180 && y >= 10 && y < 14;
            mask[(size_t)y * w + x] = (uint8_t)on;
        }
    rigcal_target_t *t;
    assert_int_equal(rigcal_target_create_builtin(&t, "cumcm2008"), RIGCAL_STATUS_OK);
    rigcal_detector_t *det;
    assert_int_equal(rigcal_detector_create(&det, t, NULL), RIGCAL_STATUS_OK);
    rigcal_component_t comps[16];
    size_t n = 0;
    assert_int_equal(rigcal_detect_components(comps, 16, &n, det, mask, (size_t)w, w, h),
                     RIGCAL_STATUS_OK);
    assert_int_equal(n, 6);
    /* Raster order of first pixel: bar (y=10), disc 1 (y=21), disc 2 (y=16)... check by
     * contents instead of order-dependent indices, except that order is raster order. */
    int seen_ring = 0;
    for (size_t k = 0; k < n; k++) {
        if (k)
            assert_true(comps[k].bbox[1] > comps[k - 1].bbox[1] ||
                        (comps[k].bbox[1] == comps[k - 1].bbox[1]));
        if (comps[k].n_holes) {
            seen_ring = 1;
            assert_int_equal(comps[k].n_holes, 1);
            assert_true(fabs(comps[k].centroid[0] - 60) < 0.05);
            assert_true(fabs(comps[k].centroid[1] - 85) < 0.05);
            assert_true(fabs(comps[k].hole_area - M_PI * 25) < 0.15 * M_PI * 25);
            assert_true(fabs(comps[k].filled_area - M_PI * 144) < 0.05 * M_PI * 144);
        }
        if (fabs(comps[k].centroid[0] - 80) < 0.5) {
            assert_true(fabs(comps[k].area - M_PI * 225) < 0.03 * M_PI * 225);
            /* second moments of a disc: r^2 / 4 */
            assert_true(fabs(comps[k].moments[0] - 225 / 4.0) < 1.5);
            assert_true(fabs(comps[k].moments[1]) < 0.1);
        }
    }
    assert_true(seen_ring);
    /* Too small a buffer: RANGE, the count still told. */
    assert_int_equal(rigcal_detect_components(comps, 2, &n, det, mask, (size_t)w, w, h),
                     RIGCAL_STATUS_RANGE);
    assert_int_equal(n, 6);
    free(mask);
    rigcal_detector_destroy(det);
    rigcal_target_destroy(t);
}

/* ---- Stage 4: edges ------------------------------------------------------------------------- */

static void test_detect_edges_exact_disc(void **state)
{
    (void)state;
    const int32_t w = 96, h = 96;
    const double cx = 47.3, cy = 45.85, r = 17.4;
    rigcal_image_t im;
    assert_int_equal(rigcal_image_alloc(&im, w, h, RIGCAL_IMAGE_GREY16), RIGCAL_STATUS_OK);
    for (int32_t y = 0; y < h; y++)
        for (int32_t x = 0; x < w; x++)
            ((uint16_t *)rigcal_image_row(&im, y))[x] =
                (uint16_t)lround(60000 - 50000 * disc_coverage(x, y, cx, cy, r));
    double pts[2 * 512];
    size_t n = 0;
    double contrast = 0;
    /* Start from a deliberately offset guess, as a blob's moments would give. */
    const double c0[2] = {cx + 0.6, cy - 0.4}, ax[2] = {r - 0.5, r - 0.7};
    assert_int_equal(rigcal_detect_edges(pts, 512, &n, &contrast, &im, c0, ax, 0.3, 1, 0),
                     RIGCAL_STATUS_OK);
    /* One ray per 2 px of a 105.6 px perimeter: 53; nearly all find the edge. */
    assert_true(n >= 48);
    assert_true(fabs(contrast - 50000) < 500);
    double worst = 0, mean = 0;
    for (size_t i = 0; i < n; i++) {
        const double d = hypot(pts[2 * i] - cx, pts[2 * i + 1] - cy) - r;
        worst = fabs(d) > worst ? fabs(d) : worst;
        mean += d;
    }
    mean /= (double)n;
    /* The mid-level crossing of exact coverage, linearly interpolated: a few hundredths. */
    assert_true(worst < 0.12);
    assert_true(fabs(mean) < 0.03);
    rigcal_blob_t b;
    memset(&b, 0, sizeof b);
    assert_int_equal(rigcal_detect_fit_conic(&b, pts, n), RIGCAL_STATUS_OK);
    assert_true(hypot(b.ellipse[0] - cx, b.ellipse[1] - cy) < 0.02);
    /* Bad arguments. */
    assert_int_equal(rigcal_detect_edges(NULL, 512, &n, NULL, &im, c0, ax, 0, 1, 0),
                     RIGCAL_STATUS_INVAL);
    const double bad_ax[2] = {-1, 3};
    assert_int_equal(rigcal_detect_edges(pts, 512, &n, NULL, &im, c0, bad_ax, 0, 1, 0),
                     RIGCAL_STATUS_INVAL);
    /* Nothing there: no edge. */
    const double far[2] = {20, 20}, small[2] = {3, 3};
    for (int32_t y = 0; y < h; y++)
        memset(rigcal_image_row(&im, y), 0x40, (size_t)w * 2);
    assert_int_equal(rigcal_detect_edges(pts, 512, &n, NULL, &im, far, small, 0, 1, 0),
                     RIGCAL_STATUS_NOTFOUND);
    rigcal_image_free(&im);
}

/* ---- Stage 5: conic fit --------------------------------------------------------------------- */

static void ellipse_points(double *xy, size_t n, double cx, double cy, double a, double b,
                           double phi, double t0, double t1)
{
    for (size_t i = 0; i < n; i++) {
        const double t = t0 + (t1 - t0) * (double)i / (double)n;
        const double ex = a * cos(t), ey = b * sin(t);
        xy[2 * i] = cx + cos(phi) * ex - sin(phi) * ey;
        xy[2 * i + 1] = cy + sin(phi) * ex + cos(phi) * ey;
    }
}

static void test_detect_fit_conic_exact(void **state)
{
    (void)state;
    double xy[2 * 200];
    ellipse_points(xy, 200, 812.25, 377.5, 31.0, 12.5, 0.7, 0, 2 * M_PI);
    rigcal_blob_t b;
    memset(&b, 0, sizeof b);
    assert_int_equal(rigcal_detect_fit_conic(&b, xy, 200), RIGCAL_STATUS_OK);
    assert_true(fabs(b.ellipse[0] - 812.25) < 1e-7);
    assert_true(fabs(b.ellipse[1] - 377.5) < 1e-7);
    assert_true(fabs(b.axes[0] - 31.0) < 1e-7);
    assert_true(fabs(b.axes[1] - 12.5) < 1e-7);
    assert_true(fabs(remainder(b.angle - 0.7, M_PI)) < 1e-8);
    assert_true(b.residual_px < 1e-7);
    assert_int_equal(b.n_edges, 200);
    /* The conic vanishes on the points. */
    double worst = 0, nrm = 0;
    for (int k = 0; k < 6; k++)
        nrm += b.conic[k] * b.conic[k];
    assert_true(fabs(nrm - 1) < 1e-12);
    for (int i = 0; i < 200; i++) {
        const double x = xy[2 * i], y = xy[2 * i + 1];
        const double v = b.conic[0] * x * x + b.conic[1] * x * y + b.conic[2] * y * y +
                         b.conic[3] * x + b.conic[4] * y + b.conic[5];
        worst = fabs(v) > worst ? fabs(v) : worst;
    }
    assert_true(worst < 1e-10);
    /* Half an ellipse still determines it. */
    ellipse_points(xy, 100, -5.0, 9.0, 8.0, 6.0, -0.2, 0.3, 0.3 + M_PI);
    assert_int_equal(rigcal_detect_fit_conic(&b, xy, 100), RIGCAL_STATUS_OK);
    assert_true(hypot(b.ellipse[0] + 5.0, b.ellipse[1] - 9.0) < 1e-7);
    /* Collinear points are no ellipse; too few points are invalid. */
    for (int i = 0; i < 50; i++) {
        xy[2 * i] = i;
        xy[2 * i + 1] = 2 * i + 1;
    }
    assert_int_not_equal(rigcal_detect_fit_conic(&b, xy, 50), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_detect_fit_conic(&b, xy, 5), RIGCAL_STATUS_INVAL);
    xy[3] = NAN;
    assert_int_equal(rigcal_detect_fit_conic(&b, xy, 50), RIGCAL_STATUS_INVAL);
}

/* Reported covariance against the scatter of 400 noisy fits (sigma 0.05 px on 60 points). */
static void test_detect_fit_conic_noisy_covariance(void **state)
{
    (void)state;
    enum { TRIALS = 400, N = 60 };
    uint64_t seed = 12345;
    double sx = 0, sy = 0, sxx = 0, syy = 0, var_rep = 0;
    for (int t = 0; t < TRIALS; t++) {
        double xy[2 * N];
        ellipse_points(xy, N, 100, 50, 15, 9, 0.4, 0.1 * t, 0.1 * t + 2 * M_PI);
        for (int i = 0; i < 2 * N; i += 2) {
            /* Box-Muller from a splitmix64 stream: deterministic. */
            double u[2];
            for (int k = 0; k < 2; k++) {
                uint64_t z = (seed += 0x9e3779b97f4a7c15ull);
                z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
                z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
                z ^= z >> 31;
                u[k] = ((double)(z >> 11) + 0.5) / 9007199254740992.0;
            }
            const double g = sqrt(-2 * log(u[0]));
            xy[i] += 0.05 * g * cos(2 * M_PI * u[1]);
            xy[i + 1] += 0.05 * g * sin(2 * M_PI * u[1]);
        }
        rigcal_blob_t b;
        memset(&b, 0, sizeof b);
        assert_int_equal(rigcal_detect_fit_conic(&b, xy, N), RIGCAL_STATUS_OK);
        const double dx = b.ellipse[0] - 100, dy = b.ellipse[1] - 50;
        sx += dx;
        sy += dy;
        sxx += dx * dx;
        syy += dy * dy;
        var_rep += b.cov[0] + b.cov[3];
        assert_true(b.residual_px > 0.02 && b.residual_px < 0.08);
        assert_true(b.cov[0] > 0 && b.cov[3] > 0 && fabs(b.cov[1] - b.cov[2]) < 1e-15);
    }
    const double var_emp = sxx / TRIALS + syy / TRIALS;
    const double ratio = var_emp / (var_rep / TRIALS);
    /* 400 trials: the variance ratio's sampling error is ~7%; allow a wide margin. */
    assert_true(ratio > 0.7 && ratio < 1.4);
    assert_true(fabs(sx / TRIALS) < 0.005 && fabs(sy / TRIALS) < 0.005);
}

/* ---- Stage 7: true centres ------------------------------------------------------------------ */

/* Exact conics of circles under a homography: the poles recover the images of the centres. */
static void test_detect_true_centres_exact(void **state)
{
    (void)state;
    const double hm[9] = {3.1, 0.4, 500, -0.3, 2.6, 380, 0.0021, -0.0013, 1};
    const double tx[6] = {-50, -20, 50, 50, -50, 0}, ty[6] = {50, 50, 50, -50, -50, 0};
    const double rad = 12;
    double conics[36], targets[12], centres[12], truth[12];
    for (int k = 0; k < 6; k++) {
        /* Circle C = [1 0 -x; 0 1 -y; -x -y x^2+y^2-r^2]; image conic H^-T C H^-1. */
        double hinv[9];
        const double *m = hm;
        const double det = m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6]) +
                           m[2] * (m[3] * m[7] - m[4] * m[6]);
        hinv[0] = (m[4] * m[8] - m[5] * m[7]) / det;
        hinv[1] = (m[2] * m[7] - m[1] * m[8]) / det;
        hinv[2] = (m[1] * m[5] - m[2] * m[4]) / det;
        hinv[3] = (m[5] * m[6] - m[3] * m[8]) / det;
        hinv[4] = (m[0] * m[8] - m[2] * m[6]) / det;
        hinv[5] = (m[2] * m[3] - m[0] * m[5]) / det;
        hinv[6] = (m[3] * m[7] - m[4] * m[6]) / det;
        hinv[7] = (m[1] * m[6] - m[0] * m[7]) / det;
        hinv[8] = (m[0] * m[4] - m[1] * m[3]) / det;
        const double c[9] = {
            1, 0, -tx[k], 0, 1, -ty[k], -tx[k], -ty[k], tx[k] * tx[k] + ty[k] * ty[k] - rad * rad};
        double ch[9], q[9];
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) {
                ch[3 * i + j] = 0;
                for (int l = 0; l < 3; l++)
                    ch[3 * i + j] += c[3 * i + l] * hinv[3 * l + j];
            }
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) {
                q[3 * i + j] = 0;
                for (int l = 0; l < 3; l++)
                    q[3 * i + j] += hinv[3 * l + i] * ch[3 * l + j];
            }
        double *cc = conics + 6 * k;
        cc[0] = q[0];
        cc[1] = 2 * q[1];
        cc[2] = q[4];
        cc[3] = 2 * q[2];
        cc[4] = 2 * q[5];
        cc[5] = q[8];
        targets[2 * k] = tx[k];
        targets[2 * k + 1] = ty[k];
        const double w = hm[6] * tx[k] + hm[7] * ty[k] + hm[8];
        truth[2 * k] = (hm[0] * tx[k] + hm[1] * ty[k] + hm[2]) / w;
        truth[2 * k + 1] = (hm[3] * tx[k] + hm[4] * ty[k] + hm[5]) / w;
        /* Start from the ellipse centres (what the fit gives). */
        const double dd = 4 * cc[0] * cc[2] - cc[1] * cc[1];
        centres[2 * k] = (cc[1] * cc[4] - 2 * cc[2] * cc[3]) / dd;
        centres[2 * k + 1] = (cc[1] * cc[3] - 2 * cc[0] * cc[4]) / dd;
    }
    double start_err = 0;
    for (int k = 0; k < 6; k++)
        start_err = fmax(
            start_err, hypot(centres[2 * k] - truth[2 * k], centres[2 * k + 1] - truth[2 * k + 1]));
    assert_true(start_err > 0.3); /* the bias is real in this view */
    double h[9];
    int32_t it = 0;
    assert_int_equal(rigcal_detect_true_centres(centres, h, &it, conics, targets, 6, 1e-9, 20),
                     RIGCAL_STATUS_OK);
    for (int k = 0; k < 6; k++)
        assert_true(hypot(centres[2 * k] - truth[2 * k], centres[2 * k + 1] - truth[2 * k + 1]) <
                    1e-6);
    for (int i = 0; i < 9; i++)
        assert_true(fabs(h[i] - hm[i]) < 1e-6 * (fabs(hm[i]) + 1e-3));
    assert_true(it >= 1 && it <= 20);
    /* Fewer than 4 circles, collinear targets. */
    assert_int_equal(rigcal_detect_true_centres(centres, h, &it, conics, targets, 3, 1e-9, 20),
                     RIGCAL_STATUS_INVAL);
    const double line[12] = {0, 0, 10, 0, 20, 0, 30, 0, 40, 0, 50, 0};
    assert_int_equal(rigcal_detect_true_centres(centres, h, &it, conics, line, 6, 1e-9, 20),
                     RIGCAL_STATUS_DEGENERATE);
}

/* The full pipeline on a tilted rendered view: the ellipse centres are off by more than 0.1 px,
 * the true centres within 0.02 px. */
static void test_detect_true_centre_tilted_view(void **state)
{
    (void)state;
    scene_t s;
    scene_render(&s, "cumcm2008", 1024, 768, 1577, 55, 0.4, 0.05, -0.03, 1577 * 12 / 45.0, 1.0, 1.0,
                 3);
    rigcal_detector_t *det = truth_detector(&s);
    rigcal_detect_point_t pts[8];
    rigcal_detect_result_t res;
    rigcal_detect_stats_t st;
    assert_int_equal(rigcal_detect(pts, 8, &res, det, &s.image, NULL, &st), RIGCAL_STATUS_OK);
    assert_int_equal(res.outcome, RIGCAL_DETECT_FOUND);
    assert_int_equal(res.n_points, 5);
    assert_string_equal(res.reason, "");
    double worst_ellipse = 0, worst_centre = 0;
    for (size_t j = 0; j < res.n_points; j++) {
        const rigcal_render_truth_point_t *t = truth_of(&s, pts[j].id);
        assert_non_null(t);
        worst_ellipse = fmax(worst_ellipse, hypot(pts[j].ellipse[0] - t->centre[0],
                                                  pts[j].ellipse[1] - t->centre[1]));
        worst_centre = fmax(
            worst_centre, hypot(pts[j].centre[0] - t->centre[0], pts[j].centre[1] - t->centre[1]));
        assert_true(pts[j].residual_px < 0.1);
        assert_true(pts[j].cov[0] > 0 && pts[j].cov[0] < 1e-3);
        assert_true(pts[j].target[0] == t->target[0] && pts[j].target[1] == t->target[1]);
    }
    assert_true(worst_ellipse > 0.1);
    assert_true(worst_centre < 0.02);
    assert_true(st.centre_iterations >= 1);
    assert_true(st.n_blobs == 5);
    assert_true(res.homography[8] == 1.0);
    rigcal_detector_destroy(det);
    scene_free(&s);
}

/* Two narrow, steeply seen circles side by side, cumcm2008's A and B in two views of
 * bench_detect (cumcm2008 frame 26, cumcm2008 close frame 59: poses, blur, vignetting and
 * gradient as there, no noise): semi-axes 16 x 5 and 34 x 7 px at 67 and 63 deg, blur 1.4-1.5
 * px, each flank under a pixel from the other's outline near its end. The rays there see the
 * neighbour's ink and are dropped; blur pulls a narrow ellipse's end points inwards by up to
 * 0.6 px (end curvature radius b^2/a ~1.4 px), and with rays missing on one side only the
 * fitted centre moved away from the neighbour: 0.070 / 0.040 and 0.081 / 0.043 px (A / B)
 * before the rays came in mirror pairs, at most 0.0125 px now (0.0039 / 0.0055 in the second
 * view). The bound sits between. */
static void test_detect_narrow_neighbours(void **state)
{
    (void)state;
    static const struct {
        int32_t w, h;
        double f, rt[6], blur, vignetting, gradient, gradient_angle;
    } views[2] = {
        {1024, 768, 1577,
         {-2.2422105567447432, -0.90572547384580904, 1.5700654033442916, -113.24524805317766,
          9.5719296175398743, 1128.9134657199324},
         1.4730448169542834, 0.098976412454511678, 0.14441928959810191, 1.7083429746044145},
        {1280, 960, 1100,
         {0.2142107137226856, 2.0492074984544697, 0.41423947904454445, 66.299110565655496,
          39.159576109269146, 326.64289831939038},
         1.3979431318116069, 0.17578091866596351, 0.22110947184353508, 2.822380337785936},
    };
    double worst = 0;
    for (int v = 0; v < 2; v++) {
        rigcal_render_params_t rp;
        rigcal_render_params_init(&rp);
        rp.blur = views[v].blur;
        rp.noise = 0;
        rp.vignetting = views[v].vignetting;
        rp.gradient = views[v].gradient;
        rp.gradient_angle = views[v].gradient_angle;
        scene_t s;
        scene_render_pose(&s, "cumcm2008", views[v].w, views[v].h, views[v].f, views[v].rt, 0, 0, 0,
                          0, 0, &rp);
        rigcal_detector_t *det = truth_detector(&s);
        rigcal_detect_point_t pts[8];
        rigcal_detect_result_t res;
        assert_int_equal(rigcal_detect(pts, 8, &res, det, &s.image, NULL, NULL), RIGCAL_STATUS_OK);
        assert_int_equal(res.outcome, RIGCAL_DETECT_FOUND);
        for (size_t j = 0; j < res.n_points; j++) {
            const rigcal_render_truth_point_t *t = truth_of(&s, pts[j].id);
            assert_non_null(t);
            if (pts[j].id <= 1) /* A and B */
                worst = fmax(worst, hypot(pts[j].centre[0] - t->centre[0],
                                          pts[j].centre[1] - t->centre[1]));
        }
        rigcal_detector_destroy(det);
        scene_free(&s);
    }
    assert_true(worst < 0.03);
}

/* Adds the scene's true-centre errors (every circle found, identified by the renderer's truth)
 * to sums: squared error, dx, dy, count. */
static void scene_centre_errors(double sums[4], scene_t *s)
{
    rigcal_detector_t *det = truth_detector(s);
    rigcal_detect_point_t pts[64];
    rigcal_detect_result_t res;
    assert_int_equal(rigcal_detect(pts, 64, &res, det, &s->image, NULL, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(res.outcome, RIGCAL_DETECT_FOUND);
    for (size_t j = 0; j < res.n_points; j++) {
        const rigcal_render_truth_point_t *t = truth_of(s, pts[j].id);
        const double dx = pts[j].centre[0] - t->centre[0], dy = pts[j].centre[1] - t->centre[1];
        sums[0] += dx * dx + dy * dy;
        sums[1] += dx;
        sums[2] += dy;
        sums[3] += 1;
    }
    rigcal_detector_destroy(det);
}

/* RMS and mean of the true-centre error over the circles of a few rendered views of an asymmetric
 * grid (44 circles of radius r_px each), identified by the renderer's truth. */
static void grid_centre_error(double *rms, double mean[2], double r_px, double tilt_deg,
                              const rigcal_render_params_t *rp0, int views)
{
    double sums[4] = {0, 0, 0, 0};
    for (int v = 0; v < views; v++) {
        rigcal_render_params_t rp = *rp0;
        rp.seed = (uint64_t)v + 1;
        scene_t s;
        scene_render_with(&s, "agrid:11x4:20:6", 1280, 960, 1100, tilt_deg, 0.7 + 1.9 * v, 0.03 * v,
                          -0.02 * v, 1100 * 6 / r_px, &rp);
        scene_centre_errors(sums, &s);
        scene_free(&s);
    }
    *rms = sqrt(sums[0] / sums[3]);
    mean[0] = sums[1] / sums[3];
    mean[1] = sums[2] / sums[3];
}

/* Small circles with sharp edges (blur 0.5 px, r = 5 px, no noise): the mid-level crossing of
 * bilinearly interpolated samples depends on the edge's phase on the pixel grid, and on a
 * 24-ray outline that does not average out. Measured on these 132 circles: 0.0143 px RMS by that
 * crossing (the detector before edges came from strips of pixels), 0.0072 px from the pixels by
 * the blurred-edge model (over 440 circles of other such views: 0.0147 and 0.0074). The bound
 * sits between them. */
static void test_detect_edges_small_sharp_circles(void **state)
{
    (void)state;
    rigcal_render_params_t rp;
    rigcal_render_params_init(&rp);
    rp.blur = 0.5;
    double rms, mean[2];
    grid_centre_error(&rms, mean, 5, 30, &rp, 3);
    assert_true(rms < 0.011);
}

/* An illumination gradient across a blurred edge moves it by -sigma^2 grad L / L (see
 * detect_edge.c): with a 30% gradient across the plate, blur 1.5 px and 6 px circles, no noise,
 * the old level model (levels attributed to the ray's edge point, no correction) was off by
 * 0.0090 px RMS on these 132 circles, now 0.0032 px (on 440 circles of other views: 0.0122 and
 * 0.0037). The bound sits between them; the mean, 0.0014 px off before, within 0.0005 now. */
static void test_detect_edges_illumination_gradient(void **state)
{
    (void)state;
    rigcal_render_params_t rp;
    rigcal_render_params_init(&rp);
    rp.blur = 1.5;
    rp.gradient = 0.3;
    rp.gradient_angle = 0.4;
    double rms, mean[2];
    grid_centre_error(&rms, mean, 6, 0, &rp, 3);
    assert_true(rms < 0.007);
    assert_true(hypot(mean[0], mean[1]) < 0.003);
}

/* Small circles close together (cumcm2008's A and B: 5-6.5 px circles 2.5-3.3 px apart, blur
 * 1.3 px), no noise: the edge strips of each take in the other's blurred edge, which the intensity
 * model masks out. RMS over these 30 circles: 0.0078 px by the edge strips, 0.0045 px by the
 * model. */
static void test_detect_small_crowded_circles(void **state)
{
    (void)state;
    double sums[4] = {0, 0, 0, 0};
    for (int v = 0; v < 6; v++) {
        rigcal_render_params_t rp;
        rigcal_render_params_init(&rp);
        rp.blur = 1.3;
        scene_t s;
        scene_render_with(&s, "cumcm2008", 1024, 768, 1577, 10 + 8 * v, 0.5 + 1.1 * v,
                          0.02 * v - 0.05, 0.04 - 0.015 * v, 1577 * 12 / (5.0 + 0.3 * v), &rp);
        scene_centre_errors(sums, &s);
        scene_free(&s);
    }
    assert_true(sqrt(sums[0] / sums[3]) < 0.006);
}

/* With a distorting lens and the camera given, centres are corrected in undistorted
 * coordinates and projected back. */
static void test_detect_true_centre_distorted(void **state)
{
    (void)state;
    scene_t s;
    rigcal_render_params_t rp;
    rigcal_render_params_init(&rp);
    rp.blur = 0.8;
    rp.noise = 1;
    const double k[2] = {-0.3, 0.1},
                 pose[6] = {40 * M_PI / 180, 1.0, 0.2, 0.35, 0.2, 700 * 12 / 40.0};
    scene_render_lens(&s, "cumcm2008", 1024, 768, 700, 511.5, 383.5, k, pose, &rp);
    rigcal_detect_params_t p;
    rigcal_detect_params_init(&p);
    p.identify_fn = truth_identify;
    p.identify_user = &s;
    rigcal_detector_t *det;
    assert_int_equal(rigcal_detector_create(&det, s.target, &p), RIGCAL_STATUS_OK);
    rigcal_detect_point_t pts[8];
    rigcal_detect_result_t res;
    double worst_with = 0, worst_without = 0;
    assert_int_equal(rigcal_detect(pts, 8, &res, det, &s.image, &s.camera, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(res.outcome, RIGCAL_DETECT_FOUND);
    assert_true(res.homography_normalised);
    for (size_t j = 0; j < res.n_points; j++) {
        const rigcal_render_truth_point_t *t = truth_of(&s, pts[j].id);
        worst_with = fmax(worst_with,
                          hypot(pts[j].centre[0] - t->centre[0], pts[j].centre[1] - t->centre[1]));
    }
    assert_int_equal(rigcal_detect(pts, 8, &res, det, &s.image, NULL, NULL), RIGCAL_STATUS_OK);
    for (size_t j = 0; j < res.n_points; j++) {
        const rigcal_render_truth_point_t *t = truth_of(&s, pts[j].id);
        worst_without = fmax(
            worst_without, hypot(pts[j].centre[0] - t->centre[0], pts[j].centre[1] - t->centre[1]));
    }
    assert_true(worst_with < 0.03);
    assert_true(worst_without > 2 * worst_with);
    rigcal_detector_destroy(det);
    scene_free(&s);
}

/* ---- The whole pipeline with rigcal_identify ------------------------------------------------ */

static void test_detect_cumcm2008_identified(void **state)
{
    (void)state;
    scene_t s;
    scene_render(&s, "cumcm2008", 1024, 768, 1577, 35, 2.0, -0.02, 0.04, 1577 * 12 / 30.0, 1.2, 2.0,
                 5);
    rigcal_detector_t *det;
    assert_int_equal(rigcal_detector_create(&det, s.target, NULL), RIGCAL_STATUS_OK);
    rigcal_detect_point_t pts[8];
    rigcal_detect_result_t res;
    assert_int_equal(rigcal_detect(pts, 8, &res, det, &s.image, NULL, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(res.outcome, RIGCAL_DETECT_FOUND);
    assert_int_equal(res.n_points, 5);
    for (size_t j = 0; j < 5; j++) {
        const rigcal_render_truth_point_t *t = truth_of(&s, pts[j].id);
        assert_non_null(t);
        assert_true(hypot(pts[j].centre[0] - t->centre[0], pts[j].centre[1] - t->centre[1]) < 0.03);
    }
    /* Deterministic: the same frame gives the same bytes. */
    rigcal_detect_point_t again[8];
    rigcal_detect_result_t res2;
    assert_int_equal(rigcal_detect(again, 8, &res2, det, &s.image, NULL, NULL), RIGCAL_STATUS_OK);
    assert_memory_equal(pts, again, 5 * sizeof pts[0]);
    assert_memory_equal(res.homography, res2.homography, sizeof res.homography);
    /* Too small a buffer: RANGE with the size needed, the first ones written. */
    rigcal_detect_point_t two[2];
    assert_int_equal(rigcal_detect(two, 2, &res2, det, &s.image, NULL, NULL), RIGCAL_STATUS_RANGE);
    assert_int_equal(res2.n_needed, 5);
    assert_int_equal(res2.n_points, 2);
    assert_memory_equal(two, pts, 2 * sizeof pts[0]);
    /* The blobs of the last call. */
    size_t nb = 0;
    const rigcal_blob_t *blobs = rigcal_detector_blobs(det, &nb);
    assert_true(nb >= 5 && blobs != NULL);
    /* Light circles on a dark plate: the inverted image with light_blobs = 1. */
    for (int32_t y = 0; y < s.image.height; y++) {
        uint8_t *r = rigcal_image_row(&s.image, y);
        for (int32_t x = 0; x < s.image.width; x++)
            r[x] = (uint8_t)(255 - r[x]);
    }
    rigcal_detect_params_t p;
    rigcal_detect_params_init(&p);
    p.light_blobs = 1;
    rigcal_detector_t *det2;
    assert_int_equal(rigcal_detector_create(&det2, s.target, &p), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_detect(again, 8, &res2, det2, &s.image, NULL, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(res2.outcome, RIGCAL_DETECT_FOUND);
    for (size_t j = 0; j < 5; j++)
        assert_true(hypot(again[j].centre[0] - pts[j].centre[0],
                          again[j].centre[1] - pts[j].centre[1]) < 0.01);
    rigcal_detector_destroy(det2);
    rigcal_detector_destroy(det);
    scene_free(&s);
}

/* A 16-bit image of the same scene gives the same centres. */
static void test_detect_grey16(void **state)
{
    (void)state;
    scene_t s;
    scene_render(&s, "agrid:11x4:20:6", 1280, 960, 1100, 30, 0.3, 0, 0, 1100 * 6 / 12.0, 1.0, 1.0,
                 9);
    rigcal_image_t im16;
    assert_int_equal(rigcal_image_alloc(&im16, 1280, 960, RIGCAL_IMAGE_GREY16), RIGCAL_STATUS_OK);
    im16.bits = 12;
    for (int32_t y = 0; y < 960; y++) {
        const uint8_t *a = rigcal_image_row(&s.image, y);
        uint16_t *b = rigcal_image_row(&im16, y);
        for (int32_t x = 0; x < 1280; x++)
            b[x] = (uint16_t)(a[x] * 16);
    }
    rigcal_detect_params_t p;
    rigcal_detect_params_init(&p);
    p.identify_fn = truth_identify;
    p.identify_user = &s;
    rigcal_detector_t *det;
    assert_int_equal(rigcal_detector_create(&det, s.target, &p), RIGCAL_STATUS_OK);
    rigcal_detect_point_t a[44], b[44];
    rigcal_detect_result_t ra, rb;
    assert_int_equal(rigcal_detect(a, 44, &ra, det, &s.image, NULL, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_detect(b, 44, &rb, det, &im16, NULL, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(ra.outcome, RIGCAL_DETECT_FOUND);
    assert_int_equal(rb.outcome, RIGCAL_DETECT_FOUND);
    for (size_t j = 0; j < 44; j++) {
        assert_int_equal(a[j].id, b[j].id);
        assert_true(hypot(a[j].centre[0] - b[j].centre[0], a[j].centre[1] - b[j].centre[1]) < 1e-3);
    }
    rigcal_detector_destroy(det);
    rigcal_image_free(&im16);
    scene_free(&s);
}

/* ---- Bad input ------------------------------------------------------------------------------ */

/* Runs rigcal_detect with rigcal_identify; every reported point must be its circle's. */
static void detect_no_wrong_ids(const scene_t *s, const rigcal_image_t *im,
                                rigcal_detect_result_t *res, rigcal_detect_stats_t *st)
{
    rigcal_detector_t *det;
    assert_int_equal(rigcal_detector_create(&det, s->target, NULL), RIGCAL_STATUS_OK);
    rigcal_detect_point_t pts[64];
    assert_int_equal(rigcal_detect(pts, 64, res, det, im, NULL, st), RIGCAL_STATUS_OK);
    for (size_t j = 0; j < res->n_points; j++) {
        const rigcal_render_truth_point_t *t = truth_of(s, pts[j].id);
        assert_non_null(t);
        assert_true(hypot(pts[j].centre[0] - t->centre[0], pts[j].centre[1] - t->centre[1]) < 1.0);
    }
    assert_true(res->outcome == RIGCAL_DETECT_FOUND || res->reason[0] != '\0');
    rigcal_detector_destroy(det);
}

/* A steep view through a wide-angle lens (k1 -0.35): the lattice bends in the image, and grown
 * there it is lost or cut short; given the camera, the detector identifies it in the lens's
 * undistorted image, every circle, each at its own centre. An approximate camera (k1 10 % off,
 * as a first fit gives) or a wrong one (no distortion, or the opposite sign) never gives a wrong
 * id: it identifies, falls back to the image, or finds nothing. */
static void test_detect_through_lens_wide_angle(void **state)
{
    (void)state;
    scene_t s;
    rigcal_render_params_t rp;
    rigcal_render_params_init(&rp);
    rp.blur = 0.8;
    rp.noise = 2;
    rp.seed = 7;
    const double k[2] = {-0.35, 0.13}, pose[6] = {50 * M_PI / 180, 0.0, 0.2, 0.08, -0.05, 380};
    scene_render_lens(&s, "agrid:7x5:40:14", 640, 480, 320, 320.9, 241.5, k, pose, &rp);
    for (size_t q = 0; q < s.n; q++)
        assert_int_equal(s.truth[q].visibility, RIGCAL_RENDER_VISIBLE);
    rigcal_detector_t *det;
    assert_int_equal(rigcal_detector_create(&det, s.target, NULL), RIGCAL_STATUS_OK);
    rigcal_camera_t cams[4] = {s.camera, s.camera, s.camera, s.camera};
    cams[1].dist[0] *= 0.9;
    cams[1].fx = cams[1].fy = 322;
    cams[2].dist[0] = cams[2].dist[1] = 0;
    cams[3].dist[0] = 0.2;
    cams[3].dist[1] = 0;
    rigcal_detect_point_t pts[64];
    rigcal_detect_result_t res;
    for (int c = -1; c < 4; c++) {
        assert_int_equal(rigcal_detect(pts, 64, &res, det, &s.image, c < 0 ? NULL : &cams[c], NULL),
                         RIGCAL_STATUS_OK);
        if (c == 0) {
            assert_int_equal(res.outcome, RIGCAL_DETECT_FOUND);
            assert_int_equal(res.n_points, s.n);
        }
        for (size_t j = 0; j < res.n_points; j++) {
            const rigcal_render_truth_point_t *t = truth_of(&s, pts[j].id);
            assert_non_null(t);
            const double e =
                hypot(pts[j].centre[0] - t->centre[0], pts[j].centre[1] - t->centre[1]);
            assert_true(e < (c == 0 ? 0.1 : 0.5 * pts[j].axes[1]));
        }
    }
    rigcal_detector_destroy(det);
    scene_free(&s);
}

/* rigcal_blobs_undistort: a distortion-free camera maps a blob onto itself; a blob the model
 * cannot take gets zero axes and is counted; bad arguments are refused. */
static void test_detect_blobs_undistort(void **state)
{
    (void)state;
    rigcal_camera_t cam;
    assert_int_equal(rigcal_camera_init(&cam, RIGCAL_MODEL_BROWN5, 640, 480, 500, 480, 320, 240),
                     RIGCAL_STATUS_OK);
    rigcal_blob_t in[2], out[2];
    memset(in, 0, sizeof in);
    in[0].ellipse[0] = 100.5;
    in[0].ellipse[1] = 380.25;
    in[0].axes[0] = 12;
    in[0].axes[1] = 7;
    in[0].angle = 0.4;
    in[0].cov[0] = in[0].cov[3] = 1e-4;
    in[0].ring = 1;
    in[0].inner_ratio = 0.4;
    in[1] = in[0];
    in[1].axes[1] = NAN;
    size_t failed = 9;
    assert_int_equal(rigcal_blobs_undistort(out, &failed, in, 2, &cam), RIGCAL_STATUS_OK);
    assert_int_equal(failed, 1);
    assert_true(fabs(out[0].ellipse[0] - in[0].ellipse[0]) < 1e-9);
    assert_true(fabs(out[0].ellipse[1] - in[0].ellipse[1]) < 1e-9);
    assert_true(fabs(out[0].axes[0] - 12) < 1e-9 && fabs(out[0].axes[1] - 7) < 1e-9);
    assert_true(fabs(out[0].angle - 0.4) < 1e-9);
    assert_true(fabs(out[0].cov[0] - 1e-4) < 1e-12 && fabs(out[0].cov[1]) < 1e-12);
    assert_int_equal(out[0].ring, 1);
    assert_true(out[1].axes[0] == 0 && out[1].axes[1] == 0);
    /* barrel distortion: undistorting moves an off-centre blob outwards and enlarges it */
    cam.dist[0] = -0.3;
    assert_int_equal(rigcal_blobs_undistort(out, NULL, in, 1, &cam), RIGCAL_STATUS_OK);
    assert_true(out[0].ellipse[0] < in[0].ellipse[0] && out[0].ellipse[1] > in[0].ellipse[1]);
    assert_true(out[0].axes[0] * out[0].axes[1] > 12 * 7);
    assert_int_equal(rigcal_blobs_undistort(out, NULL, in, 1, NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_blobs_undistort(NULL, NULL, in, 1, &cam), RIGCAL_STATUS_INVAL);
    cam.fx = -1;
    assert_int_equal(rigcal_blobs_undistort(out, NULL, in, 1, &cam), RIGCAL_STATUS_INVAL);
}

static void test_detect_bad_input_plain_images(void **state)
{
    (void)state;
    rigcal_target_t *t;
    assert_int_equal(rigcal_target_create_builtin(&t, "cumcm2008"), RIGCAL_STATUS_OK);
    rigcal_detector_t *det;
    assert_int_equal(rigcal_detector_create(&det, t, NULL), RIGCAL_STATUS_OK);
    rigcal_image_t im;
    assert_int_equal(rigcal_image_alloc(&im, 640, 480, RIGCAL_IMAGE_GREY8), RIGCAL_STATUS_OK);
    rigcal_detect_point_t pts[8];
    rigcal_detect_result_t res;
    const uint8_t levels[3] = {0, 128, 255}; /* black, blank grey, saturated */
    for (int k = 0; k < 3; k++) {
        for (int32_t y = 0; y < 480; y++)
            memset(rigcal_image_row(&im, y), levels[k], 640);
        assert_int_equal(rigcal_detect(pts, 8, &res, det, &im, NULL, NULL), RIGCAL_STATUS_OK);
        assert_int_equal(res.outcome, RIGCAL_DETECT_NOT_FOUND);
        assert_int_equal(res.n_points, 0);
        assert_true(strlen(res.reason) > 0);
    }
    /* Noise only, several strengths. */
    uint64_t z = 99;
    for (int k = 0; k < 3; k++) {
        for (int32_t y = 0; y < 480; y++) {
            uint8_t *r = rigcal_image_row(&im, y);
            for (int32_t x = 0; x < 640; x++) {
                z = z * 6364136223846793005ull + 1442695040888963407ull;
                const int v = 128 + (int)((int64_t)((z >> 33) % 256 - 128) * (k + 1) / 3);
                r[x] = (uint8_t)(v < 0 ? 0 : v > 255 ? 255 : v);
            }
        }
        assert_int_equal(rigcal_detect(pts, 8, &res, det, &im, NULL, NULL), RIGCAL_STATUS_OK);
        assert_int_equal(res.n_points, 0);
        assert_int_equal(res.outcome, RIGCAL_DETECT_NOT_FOUND);
    }
    rigcal_image_free(&im);
    /* 1x1 and 1xN images. */
    uint8_t one = 7;
    rigcal_image_t tiny;
    assert_int_equal(rigcal_image_wrap(&tiny, &one, 1, 1, 1, RIGCAL_IMAGE_GREY8, 8),
                     RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_detect(pts, 8, &res, det, &tiny, NULL, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(res.outcome, RIGCAL_DETECT_NOT_FOUND);
    uint8_t line[300];
    for (int i = 0; i < 300; i++)
        line[i] = (uint8_t)(i % 40 < 20 ? 10 : 240);
    assert_int_equal(rigcal_image_wrap(&tiny, line, 300, 1, 300, RIGCAL_IMAGE_GREY8, 8),
                     RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_detect(pts, 8, &res, det, &tiny, NULL, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(res.outcome, RIGCAL_DETECT_NOT_FOUND);
    /* Huge: more than 2^28 pixels is refused before any pixel is read. */
    rigcal_image_t huge = {.width = 20000,
                           .height = 20000,
                           .stride_bytes = 20000,
                           .format = RIGCAL_IMAGE_GREY8,
                           .bits = 8,
                           .data = &one};
    assert_int_equal(rigcal_detect(pts, 8, &res, det, &huge, NULL, NULL), RIGCAL_STATUS_INVAL);
    assert_true(strlen(res.reason) > 0);
    /* Bad arguments. */
    assert_int_equal(rigcal_detect(pts, 8, NULL, det, &tiny, NULL, NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_detect(NULL, 8, &res, det, &tiny, NULL, NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_detect(pts, 8, &res, NULL, &tiny, NULL, NULL), RIGCAL_STATUS_INVAL);
    rigcal_camera_t badcam;
    memset(&badcam, 0, sizeof badcam);
    assert_int_equal(rigcal_detect(pts, 8, &res, det, &tiny, &badcam, NULL), RIGCAL_STATUS_INVAL);
    rigcal_detector_destroy(det);
    /* Bad params. */
    rigcal_detect_params_t p;
    rigcal_detect_params_init(&p);
    assert_true(p.min_contrast == 30 && p.max_residual_px == 0.3 && p.true_centre == 1);
    assert_true(p.max_residual_rel == 0.015);
    p.min_radius_px = -1;
    rigcal_detector_t *bad = (rigcal_detector_t *)&p;
    assert_int_equal(rigcal_detector_create(&bad, t, &p), RIGCAL_STATUS_INVAL);
    assert_null(bad);
    rigcal_detect_params_init(&p);
    p.max_residual_rel = -0.01;
    assert_int_equal(rigcal_detector_create(&bad, t, &p), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_detector_create(&bad, NULL, NULL), RIGCAL_STATUS_INVAL);
    rigcal_detector_destroy(NULL);
    rigcal_target_destroy(t);
}

static void test_detect_bad_input_border_cut(void **state)
{
    (void)state;
    /* The target off to the right so that circles C and D cross the border. */
    scene_t s;
    scene_render(&s, "cumcm2008", 1024, 768, 1577, 10, 0, 0.2, 0, 1577 * 12 / 40.0, 1.0, 1.0, 11);
    size_t cut = 0;
    for (size_t k = 0; k < s.n; k++)
        cut += s.truth[k].visibility == RIGCAL_RENDER_CUT;
    assert_true(cut >= 1);
    rigcal_detect_result_t res;
    rigcal_detect_stats_t st;
    detect_no_wrong_ids(&s, &s.image, &res, &st);
    assert_true(res.outcome != RIGCAL_DETECT_FOUND);
    assert_true(st.n_border >= 1);
    assert_non_null(strstr(res.reason, "border"));
    scene_free(&s);
}

static void test_detect_bad_input_two_targets(void **state)
{
    (void)state;
    /* Two complete views pasted side by side: left half from one pose, right from another. */
    scene_t a, b;
    scene_render(&a, "cumcm2008", 1024, 768, 1577, 20, 0.3, -0.17, 0, 1577 * 12 / 25.0, 1.0, 1.0,
                 21);
    scene_render(&b, "cumcm2008", 1024, 768, 1577, 30, 1.3, 0.17, 0.02, 1577 * 12 / 25.0, 1.0, 1.0,
                 22);
    for (int32_t y = 0; y < 768; y++)
        memcpy((uint8_t *)rigcal_image_row(&a.image, y) + 512,
               (uint8_t *)rigcal_image_row(&b.image, y) + 512, 512);
    rigcal_detector_t *det;
    assert_int_equal(rigcal_detector_create(&det, a.target, NULL), RIGCAL_STATUS_OK);
    rigcal_detect_point_t pts[8];
    rigcal_detect_result_t res;
    assert_int_equal(rigcal_detect(pts, 8, &res, det, &a.image, NULL, NULL), RIGCAL_STATUS_OK);
    /* Whatever is reported belongs to one of the two views under its own id. */
    for (size_t j = 0; j < res.n_points; j++) {
        const rigcal_render_truth_point_t *ta = truth_of(&a, pts[j].id),
                                          *tb = truth_of(&b, pts[j].id);
        const double da = hypot(pts[j].centre[0] - ta->centre[0], pts[j].centre[1] - ta->centre[1]);
        const double db = hypot(pts[j].centre[0] - tb->centre[0], pts[j].centre[1] - tb->centre[1]);
        assert_true(da < 1.0 || db < 1.0);
    }
    assert_true(res.outcome == RIGCAL_DETECT_FOUND || strlen(res.reason) > 0);
    rigcal_detector_destroy(det);
    scene_free(&a);
    scene_free(&b);
}

static void test_detect_bad_input_motion_blur(void **state)
{
    (void)state;
    scene_t s;
    scene_render(&s, "cumcm2008", 1024, 768, 1577, 25, 0.5, 0, 0, 1577 * 12 / 35.0, 0.7, 1.0, 31);
    /* A 25 px horizontal box blur: streaks, not circles. */
    rigcal_image_t mb;
    assert_int_equal(rigcal_image_alloc(&mb, 1024, 768, RIGCAL_IMAGE_GREY8), RIGCAL_STATUS_OK);
    for (int32_t y = 0; y < 768; y++) {
        const uint8_t *r = rigcal_image_row(&s.image, y);
        uint8_t *o = rigcal_image_row(&mb, y);
        for (int32_t x = 0; x < 1024; x++) {
            int sum = 0, n = 0;
            for (int k = -12; k <= 12; k++)
                if (x + k >= 0 && x + k < 1024) {
                    sum += r[x + k];
                    n++;
                }
            o[x] = (uint8_t)(sum / n);
        }
    }
    rigcal_detect_result_t res;
    rigcal_detect_stats_t st;
    detect_no_wrong_ids(&s, &mb, &res, &st);
    rigcal_image_free(&mb);
    scene_free(&s);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_detect_threshold_vignetted),
        cmocka_unit_test(test_detect_components_count),
        cmocka_unit_test(test_detect_edges_exact_disc),
        cmocka_unit_test(test_detect_fit_conic_exact),
        cmocka_unit_test(test_detect_fit_conic_noisy_covariance),
        cmocka_unit_test(test_detect_true_centres_exact),
        cmocka_unit_test(test_detect_true_centre_tilted_view),
        cmocka_unit_test(test_detect_narrow_neighbours),
        cmocka_unit_test(test_detect_true_centre_distorted),
        cmocka_unit_test(test_detect_edges_small_sharp_circles),
        cmocka_unit_test(test_detect_edges_illumination_gradient),
        cmocka_unit_test(test_detect_small_crowded_circles),
        cmocka_unit_test(test_detect_cumcm2008_identified),
        cmocka_unit_test(test_detect_grey16),
        cmocka_unit_test(test_detect_through_lens_wide_angle),
        cmocka_unit_test(test_detect_blobs_undistort),
        cmocka_unit_test(test_detect_bad_input_plain_images),
        cmocka_unit_test(test_detect_bad_input_border_cut),
        cmocka_unit_test(test_detect_bad_input_two_targets),
        cmocka_unit_test(test_detect_bad_input_motion_blur),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
