/* SPDX-License-Identifier: MIT */
/* Circle target detection: blobs -> sub-pixel edges -> conics -> identities -> true centres. */
#ifndef RIGCAL_DETECT_H
#define RIGCAL_DETECT_H

#include <stddef.h>
#include <stdint.h>

#include "rigcal/camera.h"
#include "rigcal/export.h"
#include "rigcal/image.h"
#include "rigcal/status.h"
#include "rigcal/target.h"

#ifdef __cplusplus
extern "C" {
#endif

/* One candidate circle image: a blob whose sub-pixel boundary was fitted by a conic.
 * Coordinates are image pixels (OpenCV's convention). */
typedef struct {
    double ellipse[2];  /* centre of the fitted ellipse, px */
    double axes[2];     /* semi-axes, major then minor, px */
    double angle;       /* direction of the major axis, radians from +u towards +v */
    double conic[6];    /* a b c d e f of a u^2 + b uv + c v^2 + d u + e v + f = 0, unit norm */
    double residual_px; /* RMS geometric distance of the edge points to the conic, px */
    double cov[4];      /* covariance of `ellipse`, px^2, row-major 2x2 */
    double area_px;     /* area of the blob, px^2 */
    double contrast;    /* plate minus circle grey level (positive for dark circles) */
    int32_t n_edges;    /* edge points used in the fit */
    int32_t ring;       /* nonzero: the blob has a light hole (ring/donut marker) */
    double inner_ratio; /* ring: inner/outer radius ratio measured in the image; 0 otherwise */
} rigcal_blob_t;

/* ---- Identification: which blob is which circle -------------------------------------------- */

typedef struct {
    rigcal_log_t log;
    /* Largest distance (px) between a blob and the position the layout predicts for it, relative
     * to the local circle spacing, for the blob to be accepted. Default 0.25. */
    double max_prediction_error;
} rigcal_identify_params_t;

/* Fills `params` with the defaults above. */
RIGCAL_API void rigcal_identify_params_init(rigcal_identify_params_t *params);

typedef struct {
    size_t n_identified;     /* circles given a blob */
    int32_t complete;        /* nonzero: every circle of the target identified */
    double homography[9];    /* target (mm, z = 0) -> image px from the identified ellipse centres,
                                row-major, h[8] = 1; zero if fewer than 4 were identified */
    char reason[160];        /* why circles are missing (empty when complete) */
} rigcal_identify_result_t;

/* Decides which blob images which target circle, from the blobs' centres, shapes and rings.
 * `blob_of_circle` has room for `capacity` entries, at least the target's circle count; entry k
 * (the target's k-th circle, rigcal_target_circles order) receives a blob index or -1.
 * Identification is all-or-nothing per circle: a circle is labelled only when the layout's
 * structure makes its identity certain; a wrong label is worse than none.
 * Returns OK (also for partial views: see result->complete and ->reason), NOTFOUND when no
 * circle could be identified, RANGE if capacity is too small, INVAL for bad arguments. */
RIGCAL_API rigcal_status_t rigcal_identify(int32_t *blob_of_circle, size_t capacity,
                                           rigcal_identify_result_t *result,
                                           const rigcal_blob_t *blobs, size_t n_blobs,
                                           const rigcal_target_t *target,
                                           const rigcal_identify_params_t *params);

/* ---- Detection: the pipeline and its stages ------------------------------------------------
 *
 * rigcal_detect runs, on one grey image:
 *   1. threshold   a local threshold from tile min/max (survives vignetting, uneven light,
 *                  backlit plates): each 8x8 tile gets (min + max) / 2 over its 3x3 tile
 *                  neighbourhood where that range is at least `min_contrast`, and low-contrast
 *                  tiles (inside large circles, plain paper) inherit the nearest contrasted tile's
 *                  threshold, so discs up to any radius are segmented whole;
 *   2. components  run-length connected components (4-connected) of dark (or light) pixels,
 *                  with their holes (light components enclosed by one blob: rings);
 *   3. filters     area, fill ratio against the moment ellipse, border contact;
 *   4. edges       sub-pixel edge points along rays normal to the moment ellipse: the crossing of
 *                  the mid level between the ink and paper levels measured around the blob;
 *   5. fit         conic fit (Halir-Flusser's stable form of Fitzgibbon's direct ellipse fit on
 *                  Hartley-normalised points, then orthogonal-distance Gauss-Newton), residual,
 *                  centre covariance, fit-quality filters;
 *   6. identify    rigcal_identify (or the params' hook);
 *   7. centre      the true image of each circle's centre: the pole of the vanishing line
 *                  (from a homography fitted to the current centres) w.r.t. the imaged conic,
 *                  iterated; in undistorted normalised coordinates when a camera is given.
 * Stages 1, 2, 4, 5 and 7 are public functions of their own below. */

/* Identification hook (same contract as rigcal_identify); `user` is the params' identify_user. */
typedef rigcal_status_t (*rigcal_identify_fn)(void *user, int32_t *blob_of_circle, size_t capacity,
                                              rigcal_identify_result_t *result,
                                              const rigcal_blob_t *blobs, size_t n_blobs,
                                              const rigcal_target_t *target,
                                              const rigcal_identify_params_t *params);

typedef struct {
    rigcal_log_t log; /* where the detector's log lines go; zeroed: nowhere */
    /* Polarity: 0 dark circles on a light plate, 1 light on dark, -1 (default) from the target
     * (rigcal_target_info_t.light_on_dark). */
    int32_t light_blobs;
    /* Smallest local grey range (in 8-bit grey levels; scaled by 2^(bits-8) for 16-bit images)
     * for a tile to set its own threshold. Above the noise range of the tile neighbourhood
     * (about 6.5 sigma), below the circles' contrast. Default 30. */
    double min_contrast;
    double min_radius_px; /* smallest circle image (geometric mean of semi-axes), default 3 */
    double max_radius_px; /* largest, default 250 */
    double min_axis_ratio; /* smallest minor/major axis ratio (0.2 ~ 78 deg tilt), default 0.2 */
    double min_fill;       /* smallest blob area / moment-ellipse area, default 0.85 */
    double max_residual_px; /* largest RMS edge distance to the fitted conic, default 0.3 */
    /* A blob whose bounding box comes within this many pixels of the image border is excluded
     * (its edge is incomplete) and counted in the stats. Default 2. */
    double border_margin_px;
    int32_t max_blobs;        /* most candidates fitted per frame, default 4096 */
    /* True-centre iteration: stops when no centre moves by more than `centre_tolerance_px`
     * (default 1e-6 px) between iterations, or after `centre_max_iterations` (default 10). */
    double centre_tolerance_px;
    int32_t centre_max_iterations;
    /* Nonzero (default): report the true centre; zero: `centre` = ellipse centre. */
    int32_t true_centre;
    rigcal_identify_params_t identify; /* passed to identification */
    /* NULL (default): rigcal_identify. Otherwise called instead of it, e.g. for a layout of the
     * caller's own. */
    rigcal_identify_fn identify_fn;
    void *identify_user;
} rigcal_detect_params_t;

/* Fills `params` with the defaults documented above. */
RIGCAL_API void rigcal_detect_params_init(rigcal_detect_params_t *params);

/* Per-stage wall time (CLOCK_MONOTONIC, milliseconds) and counts of the last call. */
typedef struct {
    double threshold_ms, components_ms, edges_ms, fit_ms, identify_ms, centre_ms, total_ms;
    size_t n_runs;          /* runs of foreground pixels */
    size_t n_components;    /* connected components */
    size_t n_rejected_size; /* area / radius out of range */
    size_t n_rejected_fill; /* not elliptical enough from moments */
    size_t n_border;        /* excluded for touching the border */
    size_t n_rejected_fit;  /* edge or conic fit failed or too poor */
    size_t n_blobs;         /* blobs passed to identification */
    size_t n_rings;         /* of which rings */
    int32_t centre_iterations; /* iterations of the true-centre loop */
} rigcal_detect_stats_t;

typedef enum {
    RIGCAL_DETECT_NOT_FOUND = 0, /* no circle identified */
    RIGCAL_DETECT_PARTIAL = 1,   /* some circles identified; `reason` says why not all */
    RIGCAL_DETECT_FOUND = 2,     /* every circle of the target identified */
} rigcal_detect_outcome_t;

/* One identified circle. */
typedef struct {
    int32_t id;           /* the circle's id in the target */
    double target[2];     /* its centre on the target, mm */
    double centre[2];     /* the true image of its centre, px */
    double ellipse[2];    /* centre of the fitted ellipse, px (what blob detectors report) */
    double cov[4];        /* covariance of `centre`, px^2, row-major 2x2 */
    double residual_px;   /* RMS distance of the edge points to the fitted conic, px */
    double axes[2];       /* fitted ellipse semi-axes, major then minor, px */
    double angle;         /* major axis direction, radians from +u towards +v */
    int32_t blob;         /* index into rigcal_detector_blobs() */
} rigcal_detect_point_t;

typedef struct {
    rigcal_detect_outcome_t outcome;
    size_t n_points;      /* points written */
    size_t n_needed;      /* points identified (the capacity needed) */
    size_t n_circles;     /* circles of the target */
    /* Target (mm, z = 0) -> image homography fitted to the true centres, row-major, h[8] = 1.
     * With a camera it maps into undistorted normalised coordinates (x', y'), not pixels.
     * Zero when fewer than 4 circles were identified. */
    double homography[9];
    int32_t homography_normalised; /* nonzero: `homography` is in normalised coordinates */
    char reason[256];              /* why circles are missing; empty when found */
} rigcal_detect_result_t;

typedef struct rigcal_detector rigcal_detector_t;

/* A detector for `target` (borrowed: it must outlive the detector) with `params` (copied; NULL:
 * defaults). Its workspace grows to the largest frame seen and is reused: once warmed up, a
 * frame of the same size and similar content allocates nothing. Returns INVAL (bad params or
 * NULL arguments), NOMEM. */
RIGCAL_API rigcal_status_t rigcal_detector_create(rigcal_detector_t **out,
                                                  const rigcal_target_t *target,
                                                  const rigcal_detect_params_t *params);

/* Frees a detector; NULL is accepted. */
RIGCAL_API void rigcal_detector_destroy(rigcal_detector_t *det);

/* Detects, identifies and locates the target's circles in `image` (GREY8 or GREY16).
 * `camera` (may be NULL) gives the lens model: the conics are then fitted and corrected in
 * undistorted normalised coordinates and the centre is projected back through the full model.
 * `points` has room for `capacity` entries (may be NULL when capacity is 0); they are written in
 * the target's circle order, identified circles only. `stats` may be NULL.
 * Returns OK whenever the image was processed, whatever was found (see result->outcome and
 * ->reason); RANGE if the points do not fit (result->n_needed says how many; the first
 * `capacity` are written); INVAL for bad arguments or an image failing rigcal_image_check
 * (more than RIGCAL_IMAGE_MAX_PIXELS); NOMEM. Deterministic: the same input gives the same
 * output bit for bit. */
RIGCAL_API rigcal_status_t rigcal_detect(rigcal_detect_point_t *points, size_t capacity,
                                         rigcal_detect_result_t *result, rigcal_detector_t *det,
                                         const rigcal_image_t *image,
                                         const rigcal_camera_t *camera,
                                         rigcal_detect_stats_t *stats);

/* The blobs of the detector's last rigcal_detect call (owned by the detector, valid until its
 * next call or destruction); `count` receives their number. */
RIGCAL_API const rigcal_blob_t *rigcal_detector_blobs(const rigcal_detector_t *det,
                                                      size_t *count);

/* ---- Stages, each callable alone ---- */

/* Stage 1: writes the binary mask of `image`: 1 for foreground (dark pixels, or light ones when
 * `light` is nonzero), 0 otherwise, into `mask` (width x height bytes, rows `mask_stride` bytes
 * apart, caller-owned). Uses the detector's params (min_contrast) and workspace. INVAL for bad
 * arguments, NOMEM. */
RIGCAL_API rigcal_status_t rigcal_detect_threshold(uint8_t *mask, size_t mask_stride,
                                                   rigcal_detector_t *det,
                                                   const rigcal_image_t *image, int32_t light);

/* A connected component of the mask. */
typedef struct {
    double area;          /* pixels, holes not included */
    double centroid[2];   /* px, holes filled */
    double moments[3];    /* central second moments uu, uv, vv of the filled blob, px^2 */
    int32_t bbox[4];      /* umin, vmin, umax, vmax (inclusive) */
    int32_t n_holes;      /* enclosed background components */
    double hole_area;     /* area of the largest hole */
    double hole_centroid[2];
    double hole_moments[3];
} rigcal_component_t;

/* Stage 2: connected components (4-connected) of the nonzero pixels of `mask` (as written by
 * rigcal_detect_threshold), in raster order of their first pixel, into `components` (room for
 * `capacity`); `count` receives the total. RANGE if it does not fit (the first `capacity` are
 * written). INVAL, NOMEM. */
RIGCAL_API rigcal_status_t rigcal_detect_components(rigcal_component_t *components,
                                                    size_t capacity, size_t *count,
                                                    rigcal_detector_t *det, const uint8_t *mask,
                                                    size_t mask_stride, int32_t width,
                                                    int32_t height);

/* Stage 4: sub-pixel edge points of the boundary of an ellipse-like region of `image` near the
 * approximate ellipse (centre, semi-axes `axes`, major-axis `angle`, px), searched along rays
 * normal to it within +-`search_px` (0: automatic). `dark_inside` nonzero when the region is
 * darker than its surroundings. Writes up to `capacity` (x, y) pairs into `points_xy` (2 *
 * capacity doubles), one per ray whose profile had a clear crossing; `count` receives how many.
 * `contrast` (may be NULL) receives the mean paper minus ink level (positive for dark inside).
 * Rays: about one per pixel of perimeter, at most `capacity`. INVAL, NOTFOUND (no ray found an
 * edge). */
RIGCAL_API rigcal_status_t rigcal_detect_edges(double *points_xy, size_t capacity, size_t *count,
                                               double *contrast, const rigcal_image_t *image,
                                               const double centre[2], const double axes[2],
                                               double angle, int32_t dark_inside,
                                               double search_px);

/* Stage 5: fits a conic to `n` points (x, y pairs) and fills the geometric fields of `blob`
 * (ellipse, axes, angle, conic, residual_px, cov, n_edges; the others are left alone).
 * Algebraic seed: Halir & Flusser, "Numerically stable direct least squares fitting of
 * ellipses" (1998), on points normalised as Hartley (1997); refinement: Gauss-Newton on the
 * orthogonal distances over (centre, axes, angle) (Ahn et al., "Least-squares orthogonal
 * distances fitting of circle, sphere, ellipse...", Pattern Recognition 34, 2001), points
 * farther than 4 robust sigmas dropped once. cov = s^2 (J^T J)^-1 with s^2 the residual
 * variance. INVAL (n < 6 or non-finite), DEGENERATE (no ellipse), NOCONVERGE. */
RIGCAL_API rigcal_status_t rigcal_detect_fit_conic(rigcal_blob_t *blob, const double *points_xy,
                                                   size_t n);

/* Stage 7: true centres. `conics` holds `n` conics (6 coefficients each, as rigcal_blob_t.conic,
 * in any coordinates), `targets` their circles' target centres (x, y mm), `centres` the starting
 * centres in the conics' coordinates (usually the ellipse centres) and receives the true ones.
 * Fits the target -> image homography H to the centres (normalised DLT: Hartley & Zisserman,
 * Multiple View Geometry, 2nd ed., alg. 4.2), takes the image of the target's line at infinity
 * l = H^-T (0, 0, 1)^T (ibid. result 2.17), replaces each centre by the pole C^-1 l of l w.r.t.
 * its conic (the image of the circle's centre: pole-polar relation is projectively invariant,
 * ibid. sec. 2.8.1) and repeats until no centre moves more than `tolerance` or
 * `max_iterations`. `homography` (may be NULL) receives the final H (h[8] = 1), `iterations`
 * (may be NULL) the count. INVAL (n < 4, bad values), DEGENERATE (collinear centres, a
 * degenerate conic or a line through an ellipse). */
RIGCAL_API rigcal_status_t rigcal_detect_true_centres(double *centres, double homography[9],
                                                      int32_t *iterations, const double *conics,
                                                      const double *targets, size_t n,
                                                      double tolerance, int32_t max_iterations);

#ifdef __cplusplus
}
#endif

#endif
