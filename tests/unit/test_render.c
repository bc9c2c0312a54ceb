/* SPDX-License-Identifier: MIT */
/* The renderer against analytic geometry: centroids, areas, conic centres, determinism, truth. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <cjson/cJSON.h>
#include <dirent.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "imageio.h"
#include "render.h"
#include "rigcal/camera.h"
#include "rigcal/target.h"

#define PI 3.14159265358979323846

/* cmocka 1.1 compares floats only; doubles need their own check. */
#define assert_near(a, b, tol)                                                                     \
    do {                                                                                           \
        double a_ = (a), b_ = (b);                                                                 \
        if (!(fabs(a_ - b_) <= (tol)))                                                             \
            fail_msg("%s = %.17g, %s = %.17g, differ by more than %g", #a, a_, #b, b_,             \
                     (double)(tol));                                                               \
    } while (0)

/* ---- Helpers ------------------------------------------------------------------------------ */

/* A target of one circle at the origin (a ring when inner > 0). */
static rigcal_target_t *one_circle(double radius, double inner)
{
    rigcal_circle_t c;
    memset(&c, 0, sizeof c);
    c.id = 0;
    c.radius = radius;
    c.inner_radius = inner;
    c.kind = inner > 0.0 ? RIGCAL_CIRCLE_RING : RIGCAL_CIRCLE_DOT;
    c.row = c.col = -1;
    rigcal_target_t *t = NULL;
    assert_int_equal(rigcal_target_create(&t, NULL, &c, 1, "one"), RIGCAL_STATUS_OK);
    return t;
}

static rigcal_camera_t pinhole(int32_t w, int32_t h, double f, double cx, double cy)
{
    rigcal_camera_t c;
    assert_int_equal(rigcal_camera_init(&c, RIGCAL_MODEL_PINHOLE, w, h, f, f, cx, cy),
                     RIGCAL_STATUS_OK);
    return c;
}

/* A Brown-Conrady camera with distortion k1 k2 p1 p2 k3. */
static rigcal_camera_t brown5(int32_t w, int32_t h, double fx, double fy, double cx, double cy,
                              const double dist[5])
{
    rigcal_camera_t c;
    assert_int_equal(rigcal_camera_init(&c, RIGCAL_MODEL_BROWN5, w, h, fx, fy, cx, cy),
                     RIGCAL_STATUS_OK);
    memcpy(c.dist, dist, 5 * sizeof *dist);
    return c;
}

/* Photometry that makes 1 - I / 255 the ink coverage: no blur, noise, shading; the plate and
 * the background as white as the paper. */
static rigcal_render_params_t coverage_params(void)
{
    rigcal_render_params_t p;
    rigcal_render_params_init(&p);
    p.black = 0.0;
    p.white = 255.0;
    p.background = 255.0;
    return p;
}

/* The ink mass (sum of coverage 1 - I / 255, px^2) of a float image and its centroid. */
static double coverage_moments(double centroid[2], const float *img, const rigcal_camera_t *cam)
{
    double m = 0.0, mu = 0.0, mv = 0.0;
    for (int32_t y = 0; y < cam->height; y++) {
        for (int32_t x = 0; x < cam->width; x++) {
            double w = 1.0 - (double)img[(size_t)y * (size_t)cam->width + x] / 255.0;
            m += w;
            mu += w * x;
            mv += w * y;
        }
    }
    centroid[0] = mu / m;
    centroid[1] = mv / m;
    return m;
}

/* Renders to float and returns the ink mass (sum of coverage, px^2) and its centroid. */
static double ink_moments(double centroid[2], const rigcal_camera_t *cam, const double rt[6],
                          const rigcal_target_t *t)
{
    size_t n = (size_t)cam->width * (size_t)cam->height;
    float *img = malloc(n * sizeof *img);
    assert_non_null(img);
    rigcal_render_params_t p = coverage_params();
    assert_int_equal(rigcal_render_float(img, (size_t)cam->width, &p, cam, rt, t),
                     RIGCAL_STATUS_OK);
    double m = coverage_moments(centroid, img, cam);
    free(img);
    return m;
}

static void homography_px(double hp[9], const rigcal_camera_t *c, const double rt[6])
{
    double r[9];
    rigcal_rotation_from_rvec(r, NULL, rt);
    const double h[9] = {r[0], r[1], rt[3], r[3], r[4], rt[4], r[6], r[7], rt[5]};
    const double k[9] = {c->fx, c->skew, c->cx, 0, c->fy, c->cy, 0, 0, 1};
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            hp[3 * i + j] = k[3 * i] * h[j] + k[3 * i + 1] * h[3 + j] + k[3 * i + 2] * h[6 + j];
}

static double det3(const double m[9])
{
    return m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6]) +
           m[2] * (m[3] * m[7] - m[4] * m[6]);
}

static void inv3(double o[9], const double m[9])
{
    double d = det3(m);
    o[0] = (m[4] * m[8] - m[5] * m[7]) / d;
    o[1] = (m[2] * m[7] - m[1] * m[8]) / d;
    o[2] = (m[1] * m[5] - m[2] * m[4]) / d;
    o[3] = (m[5] * m[6] - m[3] * m[8]) / d;
    o[4] = (m[0] * m[8] - m[2] * m[6]) / d;
    o[5] = (m[2] * m[3] - m[0] * m[5]) / d;
    o[6] = (m[3] * m[7] - m[4] * m[6]) / d;
    o[7] = (m[1] * m[6] - m[0] * m[7]) / d;
    o[8] = (m[0] * m[4] - m[1] * m[3]) / d;
}

/* Area (px^2) of the image of the circle (0, 0, r) under the pixel homography: the image conic
 * C' = H^-T C H^-1 has area pi |det C'| / det(C'_2x2)^(3/2). */
static double projected_area(const rigcal_camera_t *cam, const double rt[6], double r)
{
    double hp[9], hi[9];
    homography_px(hp, cam, rt);
    inv3(hi, hp);
    const double c[9] = {1, 0, 0, 0, 1, 0, 0, 0, -r * r};
    double t[9], cp[9];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            t[3 * i + j] = 0.0;
            for (int k = 0; k < 3; k++)
                t[3 * i + j] += c[3 * i + k] * hi[3 * k + j];
        }
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            cp[3 * i + j] = 0.0;
            for (int k = 0; k < 3; k++)
                cp[3 * i + j] += hi[3 * k + i] * t[3 * k + j];
        }
    double d2 = cp[0] * cp[4] - cp[1] * cp[3];
    return PI * fabs(det3(cp)) / pow(d2, 1.5);
}

static rigcal_render_truth_point_t truth_of_first(const rigcal_camera_t *cam, const double rt[6],
                                                  const rigcal_target_t *t)
{
    rigcal_render_truth_point_t p[1];
    size_t n = 0;
    assert_int_equal(rigcal_render_truth(p, 1, &n, cam, rt, t), RIGCAL_STATUS_OK);
    assert_int_equal(n, 1);
    return p[0];
}

static uint64_t fnv1a(const rigcal_image_t *im)
{
    uint64_t h = 1469598103934665603ull;
    size_t row = (size_t)im->width * rigcal_image_format_bytes(im->format);
    for (int32_t y = 0; y < im->height; y++) {
        const uint8_t *p = rigcal_image_row(im, y);
        for (size_t i = 0; i < row; i++)
            h = (h ^ p[i]) * 1099511628211ull;
    }
    return h;
}

/* ---- (1) Centroids ------------------------------------------------------------------------ */

/* The exact pixel integral of a disc (centre cx, cy, radius r; pixels, image axes): coverage is
 * integrated exactly along u and by the midpoint rule over 2048 sub-rows per pixel along v.
 * Returns the mass and the centroid of the pixelated disc. Independent of the renderer. */
static double exact_disc_moments(double centroid[2], double r, double cx, double cy)
{
    const int n = 2048;
    double m = 0.0, mu = 0.0, mv = 0.0;
    for (int y = (int)floor(cy - r - 1.0); y <= (int)ceil(cy + r + 1.0); y++) {
        for (int j = 0; j < n; j++) {
            double v = y - 0.5 + (j + 0.5) / n, dy = v - cy;
            double h2 = r * r - dy * dy;
            if (h2 <= 0.0)
                continue;
            double a = cx - sqrt(h2), b = cx + sqrt(h2);
            for (int x = (int)floor(a); x <= (int)ceil(b); x++) {
                double len = fmin(x + 0.5, b) - fmax(x - 0.5, a);
                if (len <= 0.0)
                    continue;
                m += len / n;
                mu += x * len / n;
                mv += y * len / n;
            }
        }
    }
    centroid[0] = mu / m;
    centroid[1] = mv / m;
    return m;
}

/* A fronto-parallel disc: the grey-level centroid (of 1 - I / 255) against (a) the exact pixel
 * integral of the disc and (b) the projected centre. The pixel integral itself is biased: the
 * covered part of an edge pixel has its centroid off the pixel centre. At a generic sub-pixel
 * offset that bias is 0.0025 px for r = 5 px and falls as r^-1.5 (2.7e-4 px at r = 20), so (b)
 * holds to 0.002 px from r = 8 px and, for r = 5, at the symmetric offsets; (a) holds
 * everywhere to 2e-5 px. */
static void test_render_fronto_centroid_is_projected_centre(void **state)
{
    (void)state;
    const double radii[] = {5.0, 8.0, 12.3, 27.7, 60.0};
    const double offsets[][2] = {{0.0, 0.0}, {0.25, 0.1}, {0.5, 0.5}, {0.37, -0.81}};
    double worst_exact = 0.0, worst_centre = 0.0, worst_bias = 0.0;
    for (size_t i = 0; i < sizeof radii / sizeof radii[0]; i++) {
        rigcal_target_t *t = one_circle(radii[i], 0.0);
        for (size_t k = 0; k < sizeof offsets / sizeof offsets[0]; k++) {
            /* 1 px per mm: f = Z = 1000. The centre lands at (cx, cy). */
            rigcal_camera_t cam =
                pinhole(160, 150, 1000.0, 80.0 + offsets[k][0], 74.0 + offsets[k][1]);
            const double rt[6] = {0, 0, 0, 0, 0, 1000.0};
            double c[2], x[2];
            ink_moments(c, &cam, rt, t);
            exact_disc_moments(x, radii[i], cam.cx, cam.cy);
            rigcal_render_truth_point_t p = truth_of_first(&cam, rt, t);
            assert_near(p.centre[0], cam.cx, 1e-9);
            assert_near(p.centre[1], cam.cy, 1e-9);
            double e_exact = hypot(c[0] - x[0], c[1] - x[1]);
            double e_centre = hypot(c[0] - p.centre[0], c[1] - p.centre[1]);
            int symmetric = offsets[k][0] == offsets[k][1];
            worst_exact = fmax(worst_exact, e_exact);
            worst_bias = fmax(worst_bias, hypot(x[0] - cam.cx, x[1] - cam.cy));
            if (radii[i] >= 8.0 || symmetric)
                worst_centre = fmax(worst_centre, e_centre);
            if (!(e_exact < 2e-5) || ((radii[i] >= 8.0 || symmetric) && !(e_centre < 0.002)))
                fail_msg("radius %g, offset (%g, %g): centroid (%.6f, %.6f), exact integral "
                         "(%.6f, %.6f), centre (%.6f, %.6f)",
                         radii[i], offsets[k][0], offsets[k][1], c[0], c[1], x[0], x[1],
                         p.centre[0], p.centre[1]);
        }
        rigcal_target_destroy(t);
    }
    print_message("fronto disc centroid: vs exact pixel integral %.2e px, vs projected centre "
                  "%.2e px (r >= 8 or symmetric); the pixel integral's own bias up to %.2e px\n",
                  worst_exact, worst_centre, worst_bias);
}

/* A tilted disc's image is an ellipse; its grey-level centroid is the ellipse's centre (the
 * exact conic centre of the truth), not the image of the circle's centre. */
static void test_render_tilted_centroid_is_ellipse_centre(void **state)
{
    (void)state;
    rigcal_target_t *t = one_circle(30.0, 0.0);
    rigcal_camera_t cam = pinhole(240, 200, 1000.0, 119.3, 101.7);
    const double rt[6] = {0.7, -0.3, 0.2, 12.0, -7.0, 1000.0};
    double c[2];
    ink_moments(c, &cam, rt, t);
    rigcal_render_truth_point_t p = truth_of_first(&cam, rt, t);
    double e = hypot(c[0] - p.ellipse[0], c[1] - p.ellipse[1]);
    double gap = hypot(p.ellipse[0] - p.centre[0], p.ellipse[1] - p.centre[1]);
    print_message("tilted disc: centroid - ellipse centre %.2e px, ellipse - true centre %.3f px\n",
                  e, gap);
    assert_true(e < 0.002);
    assert_true(gap > 0.1);
    rigcal_target_destroy(t);
}

/* With distortion the image is rendered through the inverse model; its centroid must match the
 * area centroid of the outline projected through the forward model (a 4000-gon). */
/* The area (signed, px^2) and centroid of a disc of `radius` mm at the target origin, from its
 * forward-projected outline (a 4000-gon). */
static double forward_disc(double *centre_u, double *centre_v, const rigcal_camera_t *cam,
                           const double rt[6], double radius)
{
    const int n = 4000;
    double a = 0.0, cx = 0.0, cy = 0.0, prev[2] = {0.0, 0.0}, first[2] = {0.0, 0.0};
    for (int i = 0; i <= n; i++) {
        double uv[2];
        if (i < n) {
            double ang = 2.0 * PI * i / n;
            const double q[3] = {radius * cos(ang), radius * sin(ang), 0.0};
            assert_int_equal(rigcal_camera_project_pose(uv, NULL, NULL, NULL, cam, rt, q),
                             RIGCAL_STATUS_OK);
        } else {
            uv[0] = first[0];
            uv[1] = first[1];
        }
        if (i == 0) {
            first[0] = uv[0];
            first[1] = uv[1];
        } else {
            double cr = prev[0] * uv[1] - uv[0] * prev[1];
            a += cr;
            cx += (prev[0] + uv[0]) * cr;
            cy += (prev[1] + uv[1]) * cr;
        }
        prev[0] = uv[0];
        prev[1] = uv[1];
    }
    a *= 0.5;
    *centre_u = cx / (6.0 * a);
    *centre_v = cy / (6.0 * a);
    return a;
}

static void test_render_distorted_blob_matches_forward_projection(void **state)
{
    (void)state;
    rigcal_target_t *t = one_circle(25.0, 0.0);
    const double dist[5] = {-0.25, 0.08, 0.001, -0.002, 0.0};
    rigcal_camera_t cam = brown5(400, 300, 600.0, 610.0, 201.0, 148.5, dist);
    const double rt[6] = {0.3, 0.2, 0.0, 60.0, 35.0, 700.0};
    double c[2];
    double mass = ink_moments(c, &cam, rt, t);
    double cx, cy;
    double a = forward_disc(&cx, &cy, &cam, rt, 25.0);
    double e = hypot(c[0] - cx, c[1] - cy);
    print_message("distorted disc: centroid vs forward polygon %.2e px, area rel. error %.2e\n", e,
                  fabs(mass - fabs(a)) / fabs(a));
    assert_true(e < 0.002);
    assert_true(fabs(mass - fabs(a)) < 1e-4 * fabs(a));
    rigcal_target_destroy(t);
}

static void count_warnings(void *user, rigcal_log_level_t level, const char *message)
{
    (void)message;
    if (level == RIGCAL_LOG_WARN)
        ++*(int *)user;
}

/* A wide-angle lens whose negative k3 folds the radial polynomial over inside the image corners
 * (at r = 1.67, distorted radius 0.947, while the corners lie at 1.0): the corners have no
 * inverse and show background, with a warning; everything inside the fold renders as projected. */
static void test_render_folding_lens_renders_inside_the_fold(void **state)
{
    (void)state;
    rigcal_target_t *t = one_circle(100.0, 0.0);
    const double dist[5] = {-0.35, 0.12, 0.0006, -0.0004, -0.018};
    rigcal_camera_t cam = brown5(320, 240, 200.0, 200.0, 159.5, 119.5, dist);
    /* The image corner is past the fold: the library cannot undistort it. */
    const double corner[2] = {-0.5 - cam.cx, -0.5 - cam.cy};
    double xd[2] = {corner[0] / cam.fx, corner[1] / cam.fy}, und[2];
    assert_int_equal(rigcal_camera_undistort(und, &cam, xd), RIGCAL_STATUS_NOCONVERGE);

    const double rt[6] = {0.2, -0.15, 0.0, 20.0, -10.0, 600.0};
    size_t npx = (size_t)cam.width * (size_t)cam.height;
    float *img = malloc(npx * sizeof *img);
    assert_non_null(img);
    rigcal_render_params_t p = coverage_params();
    int warnings = 0;
    p.log.fn = count_warnings;
    p.log.user = &warnings;
    p.log.max_level = RIGCAL_LOG_WARN;
    assert_int_equal(rigcal_render_float(img, (size_t)cam.width, &p, &cam, rt, t),
                     RIGCAL_STATUS_OK);
    double centroid[2];
    double m = coverage_moments(centroid, img, &cam);
    /* The corner pixel shows background (white here), not ink. */
    assert_near(img[0], 255.0, 1e-3);
    free(img);
    double cx, cy;
    double a = fabs(forward_disc(&cx, &cy, &cam, rt, 100.0));
    double e = hypot(centroid[0] - cx, centroid[1] - cy);
    print_message("folding lens: disc area %.1f px^2 (forward %.1f), centroid off by %.2e px, "
                  "%d warning(s)\n",
                  m, a, e, warnings);
    assert_true(fabs(m - a) < 1e-3 * a);
    assert_true(e < 0.01);
    assert_int_equal(warnings, 1);
    rigcal_target_destroy(t);
}

/* ---- (2) Areas ---------------------------------------------------------------------------- */

static void test_render_coverage_sums_to_analytic_area(void **state)
{
    (void)state;
    double worst = 0.0;
    const double radii[] = {5.0, 17.5, 60.0};
    for (size_t i = 0; i < 3; i++) {
        rigcal_target_t *t = one_circle(radii[i], 0.0);
        rigcal_camera_t cam = pinhole(160, 150, 1000.0, 80.31, 74.77);
        const double rt[6] = {0, 0, 0, 0, 0, 1000.0};
        double c[2];
        double m = ink_moments(c, &cam, rt, t);
        double area = PI * radii[i] * radii[i];
        worst = fmax(worst, fabs(m - area) / area);
        assert_true(fabs(m - area) < 1e-4 * area);
        rigcal_target_destroy(t);
    }
    /* Tilted and off-axis: the area of the projected conic. */
    rigcal_target_t *t = one_circle(20.0, 0.0);
    rigcal_camera_t cam = pinhole(300, 240, 1200.0, 150.2, 119.6);
    const double rt[6] = {0.9, 0.3, -0.4, 25.0, -15.0, 900.0};
    double c[2];
    double m = ink_moments(c, &cam, rt, t);
    double area = projected_area(&cam, rt, 20.0);
    worst = fmax(worst, fabs(m - area) / area);
    assert_true(fabs(m - area) < 1e-4 * area);
    rigcal_target_destroy(t);
    /* A ring: pi (R^2 - r^2). */
    t = one_circle(30.0, 12.0);
    cam = pinhole(160, 150, 1000.0, 79.9, 75.2);
    const double rt0[6] = {0, 0, 0, 0, 0, 1000.0};
    m = ink_moments(c, &cam, rt0, t);
    area = PI * (30.0 * 30.0 - 12.0 * 12.0);
    worst = fmax(worst, fabs(m - area) / area);
    assert_true(fabs(m - area) < 1e-4 * area);
    assert_near(c[0], cam.cx, 0.002);
    assert_near(c[1], cam.cy, 0.002);
    rigcal_target_destroy(t);
    print_message("coverage sum vs analytic area, worst relative error: %.2e\n", worst);
}

/* ---- (3) Ellipse centre vs true centre ---------------------------------------------------- */

static void test_render_ellipse_gap_follows_design_formula(void **state)
{
    (void)state;
    /* Radius 40 px (40 mm at Z = f = 1000), centre on the optical axis, tilt theta about x:
     * DESIGN.md's gap R^2 / (2 f) sin(2 theta). */
    rigcal_target_t *t = one_circle(40.0, 0.0);
    rigcal_camera_t cam = pinhole(400, 400, 1000.0, 199.5, 199.5);
    const double tilts[] = {15.0, 30.0, 45.0, 60.0};
    for (size_t i = 0; i < 4; i++) {
        double th = tilts[i] * PI / 180.0;
        const double rt[6] = {th, 0, 0, 0, 0, 1000.0};
        rigcal_render_truth_point_t p = truth_of_first(&cam, rt, t);
        double gap = hypot(p.ellipse[0] - p.centre[0], p.ellipse[1] - p.centre[1]);
        double formula = 40.0 * 40.0 / (2.0 * 1000.0) * sin(2.0 * th);
        assert_true(gap > 0.9 * formula && gap < 1.1 * formula);
        /* The gap lies along the tilt's direction (v), not across it. */
        assert_near(p.ellipse[0], p.centre[0], 1e-9);
    }
    const double rt0[6] = {0, 0, 0, 0, 0, 1000.0};
    rigcal_render_truth_point_t p = truth_of_first(&cam, rt0, t);
    assert_near(p.ellipse[0], p.centre[0], 1e-9);
    assert_near(p.ellipse[1], p.centre[1], 1e-9);
    rigcal_target_destroy(t);
}

/* The fitted ellipse (distortion path) agrees with the exact conic where the lens is a pinhole
 * in all but name. */
static void test_render_ellipse_fit_matches_conic_without_distortion(void **state)
{
    (void)state;
    rigcal_target_t *t = one_circle(15.0, 0.0);
    rigcal_camera_t pin = pinhole(1024, 768, 1577.0, 511.5, 383.5);
    rigcal_camera_t dis;
    assert_int_equal(
        rigcal_camera_init(&dis, RIGCAL_MODEL_BROWN5, 1024, 768, 1577.0, 1577.0, 511.5, 383.5),
        RIGCAL_STATUS_OK);
    dis.dist[0] = 1e-15; /* takes the fit path, changes nothing measurable */
    const double rt[6] = {0.8, 0.4, 0.1, 40.0, -20.0, 500.0};
    rigcal_render_truth_point_t a = truth_of_first(&pin, rt, t);
    rigcal_render_truth_point_t b = truth_of_first(&dis, rt, t);
    assert_near(a.ellipse[0], b.ellipse[0], 1e-7);
    assert_near(a.ellipse[1], b.ellipse[1], 1e-7);
    assert_true(hypot(a.ellipse[0] - a.centre[0], a.ellipse[1] - a.centre[1]) > 0.05);
    rigcal_target_destroy(t);
}

/* ---- (4) Determinism ---------------------------------------------------------------------- */

static void test_render_same_seed_same_bytes(void **state)
{
    (void)state;
    rigcal_target_t *t = NULL;
    assert_int_equal(rigcal_target_create_builtin(&t, "cumcm2008"), RIGCAL_STATUS_OK);
    rigcal_camera_t cam = pinhole(160, 120, 250.0, 79.5, 59.5);
    /* rvec 0 keeps sin/cos out of the pose, so the golden hash depends on nothing but IEEE
     * arithmetic and the renderer: it must hold on every architecture. */
    const double rt[6] = {0, 0, 0, 3.3, -2.1, 400.0};
    rigcal_render_params_t p;
    rigcal_render_params_init(&p);
    p.blur = 0.8;
    p.noise = 2.0;
    p.vignetting = 0.2;
    p.seed = 12345;
    rigcal_image_t a, b;
    assert_int_equal(rigcal_image_alloc(&a, 160, 120, RIGCAL_IMAGE_GREY8), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_image_alloc(&b, 160, 120, RIGCAL_IMAGE_GREY8), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_render(&a, &p, &cam, rt, t), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_render(&b, &p, &cam, rt, t), RIGCAL_STATUS_OK);
    assert_memory_equal(a.data, b.data, 160 * 120);
    uint64_t golden = fnv1a(&a);
    print_message("golden hash %016llx\n", (unsigned long long)golden);
    assert_true(golden == 0x7ac3a6001aa51ff1ull);
    p.seed = 12346;
    assert_int_equal(rigcal_render(&b, &p, &cam, rt, t), RIGCAL_STATUS_OK);
    assert_memory_not_equal(a.data, b.data, 160 * 120);
    /* The noise is what the seed changes: without noise the seeds agree. */
    p.noise = 0.0;
    assert_int_equal(rigcal_render(&a, &p, &cam, rt, t), RIGCAL_STATUS_OK);
    p.seed = 12345;
    assert_int_equal(rigcal_render(&b, &p, &cam, rt, t), RIGCAL_STATUS_OK);
    assert_memory_equal(a.data, b.data, 160 * 120);
    rigcal_image_free(&a);
    rigcal_image_free(&b);
    rigcal_target_destroy(t);
}

/* 16-bit output is the same picture with 257 times finer steps: within one 8-bit step. */
static void test_render_depths_agree(void **state)
{
    (void)state;
    rigcal_target_t *t = NULL;
    assert_int_equal(rigcal_target_create_builtin(&t, "cumcm2008"), RIGCAL_STATUS_OK);
    rigcal_camera_t cam = pinhole(200, 150, 300.0, 99.5, 74.5);
    const double rt[6] = {2.9, 0.3, 0.1, 0, 0, 420.0};
    rigcal_render_params_t p;
    rigcal_render_params_init(&p);
    p.blur = 1.0;
    p.gradient = 0.4;
    p.gradient_angle = 0.5;
    rigcal_image_t a, b;
    assert_int_equal(rigcal_image_alloc(&a, 200, 150, RIGCAL_IMAGE_GREY8), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_image_alloc(&b, 200, 150, RIGCAL_IMAGE_GREY16), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_render(&a, &p, &cam, rt, t), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_render(&b, &p, &cam, rt, t), RIGCAL_STATUS_OK);
    int lo = 255, hi = 0;
    for (int32_t y = 0; y < 150; y++) {
        const uint8_t *ra = rigcal_image_row(&a, y);
        const uint16_t *rb = rigcal_image_row(&b, y);
        for (int32_t x = 0; x < 200; x++) {
            assert_true(fabs(rb[x] / 257.0 - ra[x]) <= 0.5 + 1e-9);
            lo = ra[x] < lo ? ra[x] : lo;
            hi = ra[x] > hi ? ra[x] : hi;
        }
    }
    /* The picture has ink, paper and background in it. */
    assert_true(lo <= 31 && hi >= 200);
    rigcal_image_free(&a);
    rigcal_image_free(&b);
    rigcal_target_destroy(t);
}

/* ---- (5) Stereo --------------------------------------------------------------------------- */

static void test_render_stereo_truth_is_consistent(void **state)
{
    (void)state;
    rigcal_target_t *t = NULL;
    assert_int_equal(rigcal_target_create_builtin(&t, "cumcm2008"), RIGCAL_STATUS_OK);
    rigcal_render_rig_t rig;
    rig.left = pinhole(320, 240, 500.0, 160.2, 119.1);
    rig.right = pinhole(320, 240, 520.0, 158.7, 121.4);
    const double rt_rl[6] = {0.01, -0.05, 0.002, -120.0, 1.5, -2.0};
    memcpy(rig.rt_right_left, rt_rl, sizeof rt_rl);
    const double rt_lt[6] = {2.8, 0.2, 0.1, 60.0, 0.0, 700.0};
    double rt_rt[6];
    rigcal_render_rig_pose(rt_rt, &rig, rt_lt);
    rigcal_render_truth_point_t left[5], right[5];
    size_t nl = 0, nr = 0;
    assert_int_equal(rigcal_render_truth(left, 5, &nl, &rig.left, rt_lt, t), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_render_truth(right, 5, &nr, &rig.right, rt_rt, t), RIGCAL_STATUS_OK);
    assert_int_equal(nl, 5);
    assert_int_equal(nr, 5);
    for (size_t i = 0; i < 5; i++) {
        const double x[3] = {right[i].target[0], right[i].target[1], 0.0};
        double xl[3], xr[3], uv[2], ul[2];
        rigcal_pose_transform(xl, NULL, NULL, rt_lt, x);
        rigcal_pose_transform(xr, NULL, NULL, rt_rl, xl);
        assert_int_equal(rigcal_camera_project(uv, NULL, NULL, &rig.right, xr), RIGCAL_STATUS_OK);
        assert_int_equal(rigcal_camera_project(ul, NULL, NULL, &rig.left, xl), RIGCAL_STATUS_OK);
        assert_near(right[i].centre[0], uv[0], 1e-9);
        assert_near(right[i].centre[1], uv[1], 1e-9);
        assert_near(left[i].centre[0], ul[0], 1e-9);
        assert_near(left[i].centre[1], ul[1], 1e-9);
        assert_int_equal(left[i].id, right[i].id);
    }
    /* The stereo call renders exactly the two mono views, the right with the derived seed. */
    rigcal_render_params_t p;
    rigcal_render_params_init(&p);
    p.noise = 3.0;
    rigcal_image_t sl, sr, ml, mr;
    assert_int_equal(rigcal_image_alloc(&sl, 320, 240, RIGCAL_IMAGE_GREY8), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_image_alloc(&sr, 320, 240, RIGCAL_IMAGE_GREY8), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_image_alloc(&ml, 320, 240, RIGCAL_IMAGE_GREY8), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_image_alloc(&mr, 320, 240, RIGCAL_IMAGE_GREY8), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_render_stereo(&sl, &sr, &p, &rig, rt_lt, t), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_render(&ml, &p, &rig.left, rt_lt, t), RIGCAL_STATUS_OK);
    p.seed = rigcal_render_right_seed(p.seed);
    assert_int_equal(rigcal_render(&mr, &p, &rig.right, rt_rt, t), RIGCAL_STATUS_OK);
    assert_memory_equal(sl.data, ml.data, 320 * 240);
    assert_memory_equal(sr.data, mr.data, 320 * 240);
    assert_memory_not_equal(sl.data, sr.data, 320 * 240);
    /* A right camera turned away from the plate: rejected before the left image is written. */
    memset(sl.data, 7, 320 * 240);
    rig.rt_right_left[1] = PI;
    assert_int_equal(rigcal_render_stereo(&sl, &sr, &p, &rig, rt_lt, t), RIGCAL_STATUS_DEGENERATE);
    for (size_t i = 0; i < 320 * 240; i++)
        assert_int_equal(((uint8_t *)sl.data)[i], 7);
    rigcal_image_free(&sl);
    rigcal_image_free(&sr);
    rigcal_image_free(&ml);
    rigcal_image_free(&mr);
    rigcal_target_destroy(t);
}

/* ---- (6) Truth files ---------------------------------------------------------------------- */

static void assert_same_double(double a, double b)
{
    if (isnan(a))
        assert_true(isnan(b));
    else
        assert_memory_equal(&a, &b, sizeof a);
}

static void assert_same_truth(const rigcal_truth_t *a, const rigcal_truth_t *b)
{
    assert_string_equal(a->image, b->image);
    assert_string_equal(a->target, b->target);
    assert_int_equal(a->camera.model, b->camera.model);
    assert_int_equal(a->camera.width, b->camera.width);
    assert_int_equal(a->camera.height, b->camera.height);
    assert_same_double(a->camera.fx, b->camera.fx);
    assert_same_double(a->camera.fy, b->camera.fy);
    assert_same_double(a->camera.cx, b->camera.cx);
    assert_same_double(a->camera.cy, b->camera.cy);
    assert_same_double(a->camera.skew, b->camera.skew);
    for (int i = 0; i < 8; i++)
        assert_same_double(a->camera.dist[i], b->camera.dist[i]);
    for (int i = 0; i < 6; i++) {
        assert_same_double(a->rt_camera_target[i], b->rt_camera_target[i]);
        assert_same_double(a->rt_right_left[i], b->rt_right_left[i]);
    }
    assert_same_double(a->photometry.black, b->photometry.black);
    assert_same_double(a->photometry.white, b->photometry.white);
    assert_same_double(a->photometry.background, b->photometry.background);
    assert_same_double(a->photometry.blur, b->photometry.blur);
    assert_same_double(a->photometry.noise, b->photometry.noise);
    assert_same_double(a->photometry.vignetting, b->photometry.vignetting);
    assert_same_double(a->photometry.gradient, b->photometry.gradient);
    assert_same_double(a->photometry.gradient_angle, b->photometry.gradient_angle);
    assert_true(a->photometry.seed == b->photometry.seed);
    assert_int_equal(a->photometry.samples, b->photometry.samples);
    assert_int_equal(a->depth, b->depth);
    assert_int_equal(a->side, b->side);
    assert_int_equal(a->count, b->count);
    for (size_t i = 0; i < a->count; i++) {
        const rigcal_render_truth_point_t *p = &a->points[i], *q = &b->points[i];
        assert_int_equal(p->id, q->id);
        assert_int_equal(p->visibility, q->visibility);
        assert_same_double(p->radius, q->radius);
        for (int k = 0; k < 2; k++) {
            assert_same_double(p->target[k], q->target[k]);
            assert_same_double(p->centre[k], q->centre[k]);
            assert_same_double(p->ellipse[k], q->ellipse[k]);
        }
    }
}

static void make_truth(rigcal_truth_t *t, rigcal_render_truth_point_t *points, size_t capacity)
{
    memset(t, 0, sizeof *t);
    rigcal_target_t *target = NULL;
    assert_int_equal(rigcal_target_create_builtin(&target, "cumcm2008"), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_camera_init(&t->camera, RIGCAL_MODEL_RATIONAL8, 1024, 768, 1577.1,
                                        1576.3, 511.7, 383.2),
                     RIGCAL_STATUS_OK);
    const double dist[8] = {-0.1, 0.02, 1e-4, -2e-4, 0.003, 0.01, -0.002, 1e-3};
    memcpy(t->camera.dist, dist, sizeof dist);
    t->camera.skew = 0.25;
    const double rt[6] = {2.9, 0.1, -0.3, 10.0 / 3.0, -1.0 / 7.0, 450.0};
    memcpy(t->rt_camera_target, rt, sizeof rt);
    /* A view in which some circles leave the image, plus one circle behind the camera. */
    t->rt_camera_target[3] = 120.0;
    size_t n = 0;
    assert_int_equal(
        rigcal_render_truth(points, capacity, &n, &t->camera, t->rt_camera_target, target),
        RIGCAL_STATUS_OK);
    assert_true(n + 1 <= capacity);
    points[n] = points[0];
    points[n].id = 99;
    points[n].centre[0] = points[n].ellipse[1] = NAN;
    points[n].visibility = RIGCAL_RENDER_BEHIND;
    t->points = points;
    t->count = n + 1;
    snprintf(t->image, sizeof t->image, "frame.png");
    snprintf(t->target, sizeof t->target, "%s", rigcal_target_name(target));
    rigcal_render_params_init(&t->photometry);
    t->photometry.blur = 0.8;
    t->photometry.noise = 2.0;
    t->photometry.gradient_angle = 0.1;
    t->photometry.seed = 18446744073709551615ull;
    t->depth = 16;
    t->side = RIGCAL_RENDER_RIGHT;
    const double rl[6] = {0.01, 0.02, 0.03, -100.0, 0.5, 0.25};
    memcpy(t->rt_right_left, rl, sizeof rl);
    rigcal_target_destroy(target);
}

static void test_render_truth_json_round_trip(void **state)
{
    (void)state;
    rigcal_render_truth_point_t points[8];
    rigcal_truth_t t;
    make_truth(&t, points, 8);
    int cut = 0, visible = 0;
    for (size_t i = 0; i < t.count; i++) {
        cut += t.points[i].visibility == RIGCAL_RENDER_CUT ||
               t.points[i].visibility == RIGCAL_RENDER_OUTSIDE;
        visible += t.points[i].visibility == RIGCAL_RENDER_VISIBLE;
    }
    assert_true(cut > 0 && visible > 0);

    char *json = rigcal_truth_to_json(&t);
    assert_non_null(json);
    rigcal_truth_t back;
    assert_int_equal(rigcal_truth_parse(&back, json, strlen(json)), RIGCAL_STATUS_OK);
    assert_same_truth(&t, &back);
    rigcal_truth_free(&back);

    char dir[] = "/tmp/test_render.XXXXXX";
    assert_non_null(mkdtemp(dir));
    char path[64];
    snprintf(path, sizeof path, "%s/frame.json", dir);
    assert_int_equal(rigcal_truth_write(path, &t), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_truth_read(&back, path), RIGCAL_STATUS_OK);
    assert_same_truth(&t, &back);
    rigcal_truth_free(&back);
    /* Only the file itself is left behind. */
    DIR *d = opendir(dir);
    assert_non_null(d);
    int entries = 0;
    for (struct dirent *e; (e = readdir(d));)
        entries += strcmp(e->d_name, ".") && strcmp(e->d_name, "..");
    closedir(d);
    assert_int_equal(entries, 1);
    unlink(path);
    rmdir(dir);
    assert_int_equal(rigcal_truth_read(&back, path), RIGCAL_STATUS_IO);
    free(json);
}

/* Each mutation of a valid truth text must be rejected with FORMAT and a zeroed result. */
static void test_render_truth_rejects_malformed(void **state)
{
    (void)state;
    rigcal_render_truth_point_t points[8];
    rigcal_truth_t t;
    make_truth(&t, points, 8);
    char *json = rigcal_truth_to_json(&t);
    assert_non_null(json);
    rigcal_truth_t back;
    assert_int_equal(rigcal_truth_parse(&back, json, strlen(json) / 2), RIGCAL_STATUS_FORMAT);
    assert_null(back.points);
    assert_int_equal(rigcal_truth_parse(&back, "[]", 2), RIGCAL_STATUS_FORMAT);
    const char *mutations[][3] = {
        /* object path (dot-separated, "#n" an array index), key, replacement JSON (NULL: delete) */
        {"", "format", "\"other\""},
        {"", "version", "2"},
        {"", "points", NULL},
        {"", "points", "{}"},
        {"", "width", "1000"},
        {"", "rt_camera_target", "[1, 2, 3]"},
        {"camera", "model", "\"fisheye\""},
        {"camera", "dist", "[0, 0, 0, 0, 0]"},
        {"camera", "fx", "-1"},
        {"photometry", "seed", "12"},
        {"photometry", "seed", "\"18446744073709551616\""},
        {"stereo", "side", "\"middle\""},
        {"points.#0", "visibility", "\"nowhere\""},
        {"points.#0", "visible", "false"},
        {"points.#0", "id", "1.5"},
        {"points.#0", "centre", "[1]"},
        {"points.#0", "target", "[null, 1]"},
    };
    for (size_t i = 0; i < sizeof mutations / sizeof mutations[0]; i++) {
        cJSON *root = cJSON_Parse(json);
        assert_non_null(root);
        cJSON *obj = root;
        char path[32];
        snprintf(path, sizeof path, "%s", mutations[i][0]);
        for (char *tok = strtok(path, "."); tok; tok = strtok(NULL, "."))
            obj = tok[0] == '#' ? cJSON_GetArrayItem(obj, atoi(tok + 1))
                                : cJSON_GetObjectItemCaseSensitive(obj, tok);
        assert_non_null(obj);
        if (mutations[i][2])
            assert_true(cJSON_ReplaceItemInObjectCaseSensitive(obj, mutations[i][1],
                                                               cJSON_Parse(mutations[i][2])));
        else
            cJSON_DeleteItemFromObjectCaseSensitive(obj, mutations[i][1]);
        char *bad = cJSON_PrintUnformatted(root);
        cJSON_Delete(root);
        if (rigcal_truth_parse(&back, bad, strlen(bad)) != RIGCAL_STATUS_FORMAT)
            fail_msg("mutation %zu (%s %s) was not rejected", i, mutations[i][0], mutations[i][1]);
        assert_null(back.points);
        assert_int_equal(back.count, 0);
        free(bad);
    }
    free(json);
}

/* ---- (7) Bad parameters ------------------------------------------------------------------- */

static void test_render_rejects_bad_params(void **state)
{
    (void)state;
    rigcal_target_t *t = NULL;
    assert_int_equal(rigcal_target_create_builtin(&t, "cumcm2008"), RIGCAL_STATUS_OK);
    rigcal_camera_t cam = pinhole(64, 48, 100.0, 31.5, 23.5);
    const double rt[6] = {0, 0, 0, 0, 0, 400.0};
    rigcal_render_params_t p;
    rigcal_render_params_init(&p);
    rigcal_image_t im;
    assert_int_equal(rigcal_image_alloc(&im, 64, 48, RIGCAL_IMAGE_GREY8), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_render(&im, &p, &cam, rt, t), RIGCAL_STATUS_OK);
    memset(im.data, 7, 64 * 48);

    assert_int_equal(rigcal_render(NULL, &p, &cam, rt, t), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_render(&im, NULL, &cam, rt, t), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_render(&im, &p, NULL, rt, t), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_render(&im, &p, &cam, NULL, t), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_render(&im, &p, &cam, rt, NULL), RIGCAL_STATUS_INVAL);

    rigcal_camera_t zero = cam;
    zero.width = 0;
    assert_int_equal(rigcal_render(&im, &p, &zero, rt, t), RIGCAL_STATUS_INVAL);
    float f[4];
    assert_int_equal(rigcal_render_float(f, 0, &p, &zero, rt, t), RIGCAL_STATUS_INVAL);
    rigcal_camera_t other = pinhole(65, 48, 100.0, 31.5, 23.5);
    assert_int_equal(rigcal_render(&im, &p, &other, rt, t), RIGCAL_STATUS_INVAL);
    rigcal_camera_t badf = cam;
    badf.fx = NAN;
    assert_int_equal(rigcal_render(&im, &p, &badf, rt, t), RIGCAL_STATUS_INVAL);

    double nan_pose[6] = {0, NAN, 0, 0, 0, 400.0};
    assert_int_equal(rigcal_render(&im, &p, &cam, nan_pose, t), RIGCAL_STATUS_INVAL);
    size_t n = 0;
    rigcal_render_truth_point_t pts[5];
    assert_int_equal(rigcal_render_truth(pts, 5, &n, &cam, nan_pose, t), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_render_truth(pts, 2, &n, &cam, rt, t), RIGCAL_STATUS_RANGE);
    assert_int_equal(n, 5);

    const double behind[6] = {0, 0, 0, 0, 0, -400.0};
    assert_int_equal(rigcal_render(&im, &p, &cam, behind, t), RIGCAL_STATUS_DEGENERATE);
    assert_int_equal(rigcal_render_truth(pts, 5, &n, &cam, behind, t), RIGCAL_STATUS_OK);
    for (size_t i = 0; i < n; i++)
        assert_int_equal(pts[i].visibility, RIGCAL_RENDER_BEHIND);
    /* The camera centre in the target plane: every ray meets the plane edge-on. */
    const double edge_on[6] = {PI / 2, 0, 0, 0, 0, 400.0};
    assert_int_equal(rigcal_render(&im, &p, &cam, edge_on, t), RIGCAL_STATUS_DEGENERATE);

    rigcal_render_params_t q = p;
    q.samples = 8;
    assert_int_equal(rigcal_render(&im, &q, &cam, rt, t), RIGCAL_STATUS_INVAL);
    q = p;
    q.blur = -1.0;
    assert_int_equal(rigcal_render(&im, &q, &cam, rt, t), RIGCAL_STATUS_INVAL);
    q = p;
    q.white = 300.0;
    assert_int_equal(rigcal_render(&im, &q, &cam, rt, t), RIGCAL_STATUS_INVAL);
    q = p;
    q.vignetting = 1.0;
    assert_int_equal(rigcal_render(&im, &q, &cam, rt, t), RIGCAL_STATUS_INVAL);
    q = p;
    q.noise = INFINITY;
    assert_int_equal(rigcal_render(&im, &q, &cam, rt, t), RIGCAL_STATUS_INVAL);

    /* Failed calls leave the image alone. */
    for (size_t i = 0; i < 64 * 48; i++)
        assert_int_equal(((uint8_t *)im.data)[i], 7);
    rigcal_image_free(&im);
    rigcal_target_destroy(t);
}

/* ---- Fixtures: the committed frames are what the renderer makes of their truth ------------- */

static void test_render_fixtures_reproduce(void **state)
{
    (void)state;
    const char *dir = RIGCAL_FIXTURES "/cumcm2008";
    DIR *d = opendir(dir);
    assert_non_null(d);
    int frames = 0;
    for (struct dirent *e; (e = readdir(d));) {
        size_t len = strlen(e->d_name);
        if (len < 6 || strcmp(e->d_name + len - 5, ".json") != 0)
            continue;
        char path[512];
        snprintf(path, sizeof path, "%s/%s", dir, e->d_name);
        rigcal_truth_t truth;
        assert_int_equal(rigcal_truth_read(&truth, path), RIGCAL_STATUS_OK);
        rigcal_target_t *t = NULL;
        assert_int_equal(rigcal_target_from_spec(&t, NULL, truth.target), RIGCAL_STATUS_OK);

        snprintf(path, sizeof path, "%s/%s", dir, truth.image);
        rigcal_image_t file, again;
        char msg[200];
        rigcal_imageio_params_t io;
        rigcal_imageio_params_init(&io);
        if (rigcal_imageio_read(&file, path, &io, msg, sizeof msg) != RIGCAL_STATUS_OK)
            fail_msg("%s: %s", path, msg);
        assert_int_equal(
            rigcal_image_alloc(&again, truth.camera.width, truth.camera.height,
                               truth.depth == 16 ? RIGCAL_IMAGE_GREY16 : RIGCAL_IMAGE_GREY8),
            RIGCAL_STATUS_OK);
        assert_int_equal(
            rigcal_render(&again, &truth.photometry, &truth.camera, truth.rt_camera_target, t),
            RIGCAL_STATUS_OK);
        assert_int_equal(file.format, again.format);
        assert_memory_equal(file.data, again.data, (size_t)again.height * again.stride_bytes);

        rigcal_render_truth_point_t pts[16];
        size_t n = 0;
        assert_int_equal(rigcal_render_truth(pts, 16, &n, &truth.camera, truth.rt_camera_target, t),
                         RIGCAL_STATUS_OK);
        assert_int_equal(n, truth.count);
        for (size_t i = 0; i < n; i++) {
            assert_int_equal(pts[i].id, truth.points[i].id);
            assert_int_equal(pts[i].visibility, truth.points[i].visibility);
            assert_near(pts[i].centre[0], truth.points[i].centre[0], 1e-9);
            assert_near(pts[i].centre[1], truth.points[i].centre[1], 1e-9);
            assert_near(pts[i].ellipse[0], truth.points[i].ellipse[0], 1e-9);
            assert_near(pts[i].ellipse[1], truth.points[i].ellipse[1], 1e-9);
        }
        rigcal_image_free(&file);
        rigcal_image_free(&again);
        rigcal_target_destroy(t);
        rigcal_truth_free(&truth);
        frames++;
    }
    closedir(d);
    assert_true(frames >= 4);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_render_fronto_centroid_is_projected_centre),
        cmocka_unit_test(test_render_tilted_centroid_is_ellipse_centre),
        cmocka_unit_test(test_render_distorted_blob_matches_forward_projection),
        cmocka_unit_test(test_render_folding_lens_renders_inside_the_fold),
        cmocka_unit_test(test_render_coverage_sums_to_analytic_area),
        cmocka_unit_test(test_render_ellipse_gap_follows_design_formula),
        cmocka_unit_test(test_render_ellipse_fit_matches_conic_without_distortion),
        cmocka_unit_test(test_render_same_seed_same_bytes),
        cmocka_unit_test(test_render_depths_agree),
        cmocka_unit_test(test_render_stereo_truth_is_consistent),
        cmocka_unit_test(test_render_truth_json_round_trip),
        cmocka_unit_test(test_render_truth_rejects_malformed),
        cmocka_unit_test(test_render_rejects_bad_params),
        cmocka_unit_test(test_render_fixtures_reproduce),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
