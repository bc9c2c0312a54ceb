/* SPDX-License-Identifier: MIT */
/* The target renderer: photos of circle targets seen by a camera, with their ground truth. */
#ifndef RIGCAL_RENDER_H
#define RIGCAL_RENDER_H

#include <stddef.h>
#include <stdint.h>

#include "rigcal/camera.h"
#include "rigcal/image.h"
#include "rigcal/status.h"
#include "rigcal/target.h"

#ifdef __cplusplus
extern "C" {
#endif

/* ---- The image model ---------------------------------------------------------------------------
 *
 * A scene is a camera (rigcal_camera_t, its full model including distortion), a target and the
 * pose rt_camera_target (camera.h convention: X_camera = R X_target + t; the target plane is
 * z = 0, millimetres). Pixel (x, y) covers [x - 1/2, x + 1/2] x [y - 1/2, y + 1/2] (OpenCV's
 * convention: integer coordinates at pixel centres). Its value is built in linear intensity:
 *
 *  1. Coverage. The fraction of the pixel's area that shows ink (the circles; for a ring, the
 *     annulus), the plate, and the background beyond the plate. A pixel whose footprint lies
 *     provably inside or outside every boundary gets one sample; the others (edge pixels) get
 *     `samples` x `samples` samples. Each sample position (u, v) is unprojected through the full
 *     camera model (distortion inverted by Newton's method to 1e-12 in normalised coordinates)
 *     to a ray, the ray is intersected with the target plane, and the sample contributes the
 *     fraction of its own 1/samples-wide sub-square on the inner side of each boundary, with the
 *     boundary taken as straight across that sub-square (its signed distance and the local
 *     Jacobian of the pixel-to-plate map). That estimator's error is of the order of the
 *     boundary's curvature times the sub-square size cubed, far below the 1/samples^2 of a
 *     binary inside test (see test_render's centroid and area tests for measured figures).
 *     Deciding a pixel: the pixel-to-plate map of a pinhole camera is a homography, which takes
 *     the pixel's square to the convex quadrilateral of its four mapped corners; a disc
 *     contains that quadrilateral iff it contains the corners, and misses it if the distance
 *     from the corners' mean to the disc exceeds the largest corner distance from that mean.
 *     With distortion the mapped edges bend by a relative O(pixel / focal) amount; the bounds
 *     then carry a margin of a quarter of the footprint radius, hundreds of times that.
 *     Rays that miss the plane in front of the camera see background.
 *  2. Shading. Paper (`white`) or ink (`black`) on the plate, swapped for a light-on-dark target
 *     (rigcal_target_info_t), times the illumination 1 + gradient * (s - 1/2), s in [0, 1] the
 *     position across the plate's extent along the direction `gradient_angle` of the target
 *     frame. The background (`background`) is not lit by that gradient.
 *  3. Vignetting: every pixel times cos^4(atan(r / f_v)), r its distance from the principal
 *     point in pixels, with f_v chosen so that the farthest image corner is darkened by the
 *     factor 1 - `vignetting` (the cos^4 law of natural vignetting, scaled to a chosen strength).
 *  4. Blur: a Gaussian point spread function of `blur` pixels (sampled, normalised, truncated at
 *     4 sigma, borders replicated), separable, on the linear float image.
 *  5. Noise: additive Gaussian noise of `noise` grey levels per pixel, in raster order, from a
 *     xoshiro256** generator seeded with `seed` through splitmix64, Gaussians by Marsaglia's
 *     polar method with a logarithm of our own. Everything from here on uses only IEEE-754
 *     basic operations and sqrt in a fixed order (FP contraction off), so a seed gives the same
 *     bytes on every conforming machine, given the same camera module.
 *  6. Quantisation: round half up, clamped, to 8 bits (GREY8) or to `bits` bits (GREY16, grey
 *     level g stored as g * (2^bits - 1) / 255).
 *
 * Grey levels (`black`, `white`, `background`, `noise`) are on the 8-bit scale, 0..255, whatever
 * the output depth, so one set of photometric settings describes every depth. */

/* Photometry and sampling. Fill with rigcal_render_params_init, then change what you need. */
typedef struct {
    double black;          /* ink, grey level 0..255; default 30 */
    double white;          /* paper, grey level 0..255; default 220 */
    double background;     /* beyond the plate, grey level 0..255; default 90 */
    double blur;           /* Gaussian PSF sigma, pixels, >= 0 (0: none); default 0 */
    double noise;          /* Gaussian noise sigma, grey levels, >= 0; default 0 */
    double vignetting;     /* darkening of the farthest image corner, [0, 1); default 0 */
    double gradient;       /* illumination change across the plate, (-2, 2); default 0 */
    double gradient_angle; /* direction of the gradient in the target frame, radians; default 0 */
    uint64_t seed;         /* noise seed; default 1 */
    int32_t samples;       /* samples per axis on edge pixels, 16..256; default 16 */
    rigcal_log_t log;      /* where to log (warnings on rays the lens model cannot invert);
                              default none */
} rigcal_render_params_t;

/* Sets the defaults documented above. `params` may not be NULL. */
void rigcal_render_params_init(rigcal_render_params_t *params);

/* INVAL unless every field is finite and within the documented range. */
rigcal_status_t rigcal_render_params_check(const rigcal_render_params_t *params);

/* Renders `target` seen by `camera` from `rt_camera_target` into `image`, a caller-owned GREY8 or
 * GREY16 view (any stride) whose size must equal camera->width x camera->height. All pointers are
 * borrowed for the call; none may be NULL.
 * Returns INVAL for bad parameters (rigcal_render_params_check), a bad camera
 * (rigcal_camera_check, or a zero size), a non-finite pose, an image of another size or format;
 * DEGENERATE if the camera centre lies in the target plane or the plate is entirely behind the
 * camera; NOMEM. On failure the image is left unchanged. */
rigcal_status_t rigcal_render(rigcal_image_t *image, const rigcal_render_params_t *params,
                              const rigcal_camera_t *camera, const double rt_camera_target[6],
                              const rigcal_target_t *target);

/* Steps 1-5 only: the linear image before quantisation, in grey levels (0..255, unclamped), into
 * `pixels`, camera->width x camera->height floats with rows `stride` floats apart (>= width).
 * For measurements that quantisation would blur (coverage sums, centroids). Returns as
 * rigcal_render. */
rigcal_status_t rigcal_render_float(float *pixels, size_t stride,
                                    const rigcal_render_params_t *params,
                                    const rigcal_camera_t *camera, const double rt_camera_target[6],
                                    const rigcal_target_t *target);

/* ---- Stereo -------------------------------------------------------------------------------- */

/* Two cameras and the pose of the right camera relative to the left (DESIGN.md: X_r = R X_l + t,
 * the R, T of OpenCV's stereoCalibrate; t in millimetres). */
typedef struct {
    rigcal_camera_t left, right;
    double rt_right_left[6];
} rigcal_render_rig_t;

/* rt_right_target = rt_right_left * rt_left_target. */
void rigcal_render_rig_pose(double rt_right_target[6], const rigcal_render_rig_t *rig,
                            const double rt_left_target[6]);

/* The seed of the right image's noise, derived from `seed` so the two images' noise is
 * independent (splitmix64 of seed ^ 0x9e3779b97f4a7c15). */
uint64_t rigcal_render_right_seed(uint64_t seed);

/* Renders both views of the target posed at rt_left_target (relative to the left camera): the
 * left with params->seed, the right from rigcal_render_rig_pose with rigcal_render_right_seed,
 * so each equals the mono rigcal_render of its view with that seed. Each image must match its
 * camera's size. Returns as rigcal_render. Both views are checked (including DEGENERATE) before
 * either image is touched; only NOMEM while rendering the right view leaves the left written. */
rigcal_status_t rigcal_render_stereo(rigcal_image_t *left, rigcal_image_t *right,
                                     const rigcal_render_params_t *params,
                                     const rigcal_render_rig_t *rig, const double rt_left_target[6],
                                     const rigcal_target_t *target);

/* ---- Ground truth -------------------------------------------------------------------------- */

typedef enum {
    RIGCAL_RENDER_VISIBLE = 0, /* the whole outline lies inside the image */
    RIGCAL_RENDER_CUT = 1,     /* the image border cuts the outline */
    RIGCAL_RENDER_OUTSIDE = 2, /* in front of the camera but entirely outside the image */
    RIGCAL_RENDER_BEHIND = 3,  /* some of the circle is not in front of the camera (its image is
                                  not an ellipse); centre and ellipse may be NaN */
} rigcal_render_visibility_t;

/* The name of a visibility ("visible", "cut", "outside", "behind"); never NULL ("unknown"). */
const char *rigcal_render_visibility_name(rigcal_render_visibility_t visibility);

/* Looks a visibility up by name. INVAL for NULL arguments, NOTFOUND for an unknown name. */
rigcal_status_t rigcal_render_visibility_from_name(rigcal_render_visibility_t *out,
                                                   const char *name);

/* Ground truth of one circle in one image, pixels in OpenCV's convention. */
typedef struct {
    int32_t id;        /* the circle's id in the target */
    double target[2];  /* its centre in the target frame, mm */
    double radius;     /* its outer radius, mm */
    double centre[2];  /* the true image of the centre: the centre projected through the full
                          camera model (what a bias-free detector must return) */
    double ellipse[2]; /* the centre of the ellipse the outer outline projects to. Without
                          distortion (all coefficients 0): the exact centre of the image conic,
                          the pole of the line at infinity, H C* H^T (0,0,1)^T with C* the
                          circle's dual conic and H = K [r1 r2 t]. With distortion the image is
                          no ellipse: the centre of the ellipse fitted to 720 outline points
                          projected through the full model, an algebraic fit (conic with
                          a + c = 1, normalised coordinates) refined by a geometric
                          (orthogonal-distance, Gauss-Newton) fit; the geometric centre. */
    rigcal_render_visibility_t visibility;
} rigcal_render_truth_point_t;

/* Ground truth of every circle of `target` seen by `camera` from `rt_camera_target`, in the
 * target's circle order, into `points` (capacity `capacity`); `*count` receives the number of
 * circles. `points` may be NULL when `capacity` is 0 (to ask for the count). RANGE if capacity
 * is too small (count still set); INVAL for bad arguments as rigcal_render. */
rigcal_status_t rigcal_render_truth(rigcal_render_truth_point_t *points, size_t capacity,
                                    size_t *count, const rigcal_camera_t *camera,
                                    const double rt_camera_target[6],
                                    const rigcal_target_t *target);

/* ---- Truth files (truth.c) ---------------------------------------------------------------------
 *
 * One JSON file per image, written next to it (frame.png + frame.json):
 *   {"format": "rigcal-render-truth", "version": 1, "image": "frame.png",
 *    "width": W, "height": H,
 *    "camera": {"model": "brown5", "width", "height", "fx", "fy", "cx", "cy", "skew",
 *               "dist": [the model's count of coefficients]},
 *    "rt_camera_target": [rx, ry, rz, tx, ty, tz],
 *    "target": "cumcm2008",
 *    "photometry": {"black", "white", "background", "blur", "noise", "vignetting", "gradient",
 *                   "gradient_angle", "seed", "samples", "depth"},
 *    "stereo": {"side": "left" | "right", "rt_right_left": [...]}        (stereo frames only)
 *    "points": [{"id", "target": [x, y], "radius", "centre": [u, v], "ellipse": [u, v],
 *                "visible": true | false, "visibility": "visible" | "cut" | ...}, ...]}
 * Numbers are written with 17 significant digits, so doubles survive the round trip exactly;
 * NaN (behind the camera) is written as null. "seed" is a decimal string (64 bits do not fit a
 * JSON number everywhere). "visible" is true exactly for RIGCAL_RENDER_VISIBLE. */

typedef enum {
    RIGCAL_RENDER_MONO = 0,
    RIGCAL_RENDER_LEFT = 1,
    RIGCAL_RENDER_RIGHT = 2,
} rigcal_render_side_t;

/* The contents of a truth file. `points` is owned by the struct when it came from
 * rigcal_truth_read/rigcal_truth_parse (release with rigcal_truth_free); when writing it is
 * borrowed. */
typedef struct {
    char image[256]; /* the image's file name (no folder) */
    rigcal_camera_t camera;
    double rt_camera_target[6];
    char target[128];                  /* the target's name */
    rigcal_render_params_t photometry; /* `log` is not stored (zeroed on reading) */
    int32_t depth;                     /* bits per pixel of the image file: 8 or 16 */
    rigcal_render_side_t side;
    double rt_right_left[6]; /* stereo frames only (zero for MONO) */
    rigcal_render_truth_point_t *points;
    size_t count;
} rigcal_truth_t;

/* Writes `truth` as JSON (format above) to `path` atomically (temporary file in the same folder,
 * fsync, rename). INVAL for NULL arguments or a bad camera; NOMEM; IO with nothing left behind. */
rigcal_status_t rigcal_truth_write(const char *path, const rigcal_truth_t *truth);

/* The JSON text of `truth` in a new NUL-terminated string (release with free()); NULL on
 * failure (bad arguments or out of memory). */
char *rigcal_truth_to_json(const rigcal_truth_t *truth);

/* Parses truth JSON (`length` bytes, need not be NUL-terminated) into `*out`, which owns its
 * points afterwards. FORMAT for malformed JSON, missing or mistyped fields, a bad camera, an
 * unknown model or visibility; NOMEM. On failure `*out` is zeroed. */
rigcal_status_t rigcal_truth_parse(rigcal_truth_t *out, const char *text, size_t length);

/* Reads and parses the truth file at `path`. IO if it cannot be read; otherwise as
 * rigcal_truth_parse. */
rigcal_status_t rigcal_truth_read(rigcal_truth_t *out, const char *path);

/* Frees the points of a truth from rigcal_truth_read/parse and zeroes the struct. NULL is
 * accepted. */
void rigcal_truth_free(rigcal_truth_t *truth);

#ifdef __cplusplus
}
#endif

#endif
