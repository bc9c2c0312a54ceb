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
    double residual_px; /* RMS geometric distance of the edge points to the conic, px (from
                           rigcal_detect: weighted by the points' precision, weights of mean 1) */
    double cov[4];      /* covariance of `ellipse`, px^2, row-major 2x2 */
    double area_px;     /* area of the blob, px^2 */
    double contrast;    /* plate minus circle grey level (positive for dark circles) */
    int32_t n_edges;    /* edge points used in the fit */
    int32_t ring;       /* nonzero: the blob has a light hole (ring/donut marker) */
    double inner_ratio; /* ring: inner/outer radius ratio measured in the image; 0 otherwise */
} rigcal_blob_t;

/* ---- Identification: which blob is which circle --------------------------------------------
 *
 * Lattice targets (GRID, ASYMMETRIC, HEXAGONAL, and target files whose circle centres all lie
 * on one lattice, e.g. DICe's dot plate with ring markers or ROS-Industrial's grid with a big
 * origin dot): the lattice basis comes from the target's own circle positions. Each blob's
 * ellipse rectifies its neighbourhood (E^-1/2 maps the image of a circle back to a circle), so
 * lattice neighbours are found at the target's spacing and angle, in the mirror-free
 * orientation. The lattice is grown from such a seed, cell by cell, predicting each cell from
 * its labelled neighbours (a local homography, else an affine map) and accepting the one blob
 * there whose size and shape match a circle kind of the target; then every cell is re-checked
 * against its neighbours. The grown patch is placed on the target by every proper lattice
 * rotation and translation: a cell on a circle of another kind (regular / marker size / ring)
 * rules a placement out, a cell off the target (clutter on the lattice's continuation) counts
 * against it. Labels are given only when one placement is best and no other is within one cell,
 * or, by convention (below), when the target is seen whole and the only other placements are its
 * own symmetries. So a partial view needs a marker that fixes it ("position ambiguous"
 * otherwise), an asymmetric grid seen whole is unambiguous, a symmetric grid seen whole is
 * labelled by convention ("orientation ambiguous" when the convention is off), and a second
 * lattice that also fits means "two targets in view".
 * A target whose lattice continues beyond its circles (rigcal_target_info_t.lattice_continues: a
 * sub-grid of a larger dot plate) is placed differently: regular cells off the target are the
 * plate's own dots, a marker cell off the target or on a circle of another kind rules a placement
 * out, and labels are given only when exactly one placement is left, i.e. when the markers in
 * view fix the position (never by the symmetric convention).
 * A lens that compresses the view towards its rim (a fisheye) bends the lattice faster than the
 * local predictions follow. When the pass above finds nothing on a target of one circle kind
 * (plain dots, no rings, not continued), a relaxed pass grows the lattice again with loose shape
 * tests (size within a factor of 2, anisotropy up to 2.2) and blobs up to half the spacing from
 * their prediction. A lattice one or a few cells short (at least 11 cells: 22 residuals, twice
 * the 11 parameters of the lens model below) is completed from that model fitted to its cells:
 * a cell's blob must lie within 0.4 of its predicted radius (at least 3 px) of the model's
 * prediction.
 * The labels are kept only when they cover the whole target and one homography after one radial
 * term (the division model, centre and coefficient fitted: 11 parameters, refined for the image
 * residuals) places every ellipse centre within 0.2 of its radius (at least 1.5 px).
 *
 * Symmetric targets: a target whose circle set, kinds included, is mapped onto itself by a
 * rotation of its lattice (a plain grid: 180 degrees, or 90 for a square one; a plain hexagonal
 * grid; a grid with markers at symmetric sites) looks the same in each of the k placements so
 * related, and no image can tell them apart. For calibration each of those labellings is an
 * equally valid correspondence set (the target maps onto itself; only the recovered pose absorbs
 * the rotation). With `symmetric_convention` on, when the ONLY ambiguity left is such a symmetry
 * and every circle of the target is identified under each of the k placements (never for a
 * partial view, whose ambiguity is of position, not symmetry; never with clutter on the lattice's
 * continuation or a second lattice that fits), one placement is chosen by this convention:
 *   for each placement, H is the target -> image homography fitted to all its labels and
 *   J = dH at the centroid of the target's circle centres; a_x is the angle between J (1, 0)
 *   (the target's +x axis in the image) and image +u, a_y the angle between J (0, 1) and +v,
 *   both in [0, 180] degrees. The placement with the smallest a_x wins; placements whose a_x is
 *   within 3 degrees of that smallest one tie, and among them the smallest a_y wins (then the
 *   first in the library's fixed rotation order).
 * The result then says orientation_by_convention = 1 and symmetry_order = k: the labels are
 * defined only up to the target's k-fold symmetry (circle ids of the chosen placement and of the
 * true one differ by a rotation of the target by a multiple of 360/k degrees about that
 * centroid). Near the tie boundary (a_x close to 90 degrees for k = 2, to 45 for k = 4) two
 * cameras or two frames may choose differently: a stereo caller must make both cameras of a pair
 * agree (e.g. by checking that the relative rotation between their poses is consistent with the
 * rig, and re-labelling one view by the symmetry when not) before using their points together.
 *
 * Other targets (cumcm2008, target files without a lattice): four basis circles (the markers
 * when there are four or more, else four spread-out circles; cumcm2008: its four corners) are
 * assigned to blobs with pruning by ellipse size, shape, rectified distance and orientation;
 * the homography through them must predict every circle's ellipse (centre, size, shape) and
 * at least `need` circles must match within a tight tolerance after refitting (all circles for
 * targets of up to 8, else max(8, half)). Only a unique labelling is accepted. cumcm2008 needs
 * all five circles (without B its corners form a square).
 *
 * Mirror images (a view of the print from behind, or its reflection) are rejected: the
 * target-to-image map must have the orientation rigcal_target_info_t.front_z implies. A target
 * whose layout is its own mirror image (plain or asymmetric grids, a grid with one corner dot)
 * looks the same mirrored, so there a mirror view cannot be told from a real one.
 *
 * Marker kinds must differ in ring/dot or in radius by a factor over 1.38 (ring holes by over
 * 0.26 of the radius); otherwise UNSUPPORTED. rigcal_identify allocates its working memory for
 * the call; rigcal_identify_ws takes it from a workspace that keeps it between calls. */

typedef struct {
    rigcal_log_t log; /* debug lines about patches and placements; zeroed: none */
    /* Largest distance between a blob and the position the layout predicts for it, relative to
     * the local circle spacing (px / px), for the blob to be accepted while the lattice or
     * homography is grown. In (0, 0.5]; default 0.25. Final point-set checks are tighter: 0.1
     * of the predicted ellipse's radius, at least 1.5 px. */
    double max_prediction_error;
    /* Nonzero (default): a target seen whole whose only ambiguity is its own symmetry is
     * labelled by the convention above and flagged in the result; zero: refused as "orientation
     * ambiguous". */
    int32_t symmetric_convention;
} rigcal_identify_params_t;

/* Fills `params` with the defaults above. NULL is ignored. */
RIGCAL_API void rigcal_identify_params_init(rigcal_identify_params_t *params);

typedef struct {
    size_t n_identified;  /* circles given a blob */
    int32_t complete;     /* nonzero: every circle of the target identified */
    double homography[9]; /* target (mm, z = 0) -> image px from the identified ellipse centres,
                             row-major, h[8] = 1; zero if fewer than 4 were identified */
    char reason[160];     /* why circles are missing (empty when complete): "partial: N of M
                             circles; K not seen (...)" or "not found: ..." */
    /* Nonzero: the target is symmetric and the labels were chosen by the symmetric convention
     * above, so they are defined only up to the target's symmetry (complete is then nonzero). */
    int32_t orientation_by_convention;
    /* With orientation_by_convention: k >= 2, the number of placements related by the target's
     * symmetry that the labels were chosen among (the order of its rotation symmetry). Otherwise
     * 1: the labels are absolute. 0 when nothing was identified. */
    int32_t symmetry_order;
} rigcal_identify_result_t;

/* Decides which blob images which target circle, from the blobs' centres, shapes and rings
 * (blob fields used: ellipse, axes, angle, ring, inner_ratio; blobs with non-finite or
 * non-positive values are ignored). `blob_of_circle` has room for `capacity` entries, at least
 * the target's circle count; entry k (the target's k-th circle, rigcal_target_circles order)
 * receives a blob index or -1; no blob is given to two circles.
 * Identification is all-or-nothing per circle: a circle is labelled only when the layout's
 * structure makes its identity certain; a wrong label is worse than none. `params` may be NULL
 * (defaults). `result` always receives a reason when not complete.
 * Returns OK (also for partial views: see result->complete and ->reason), NOTFOUND when no
 * circle could be identified (every entry -1), RANGE if capacity is too small, INVAL for bad
 * arguments, UNSUPPORTED for targets whose circle kinds cannot be told apart, NOMEM. */
RIGCAL_API rigcal_status_t rigcal_identify(int32_t *blob_of_circle, size_t capacity,
                                           rigcal_identify_result_t *result,
                                           const rigcal_blob_t *blobs, size_t n_blobs,
                                           const rigcal_target_t *target,
                                           const rigcal_identify_params_t *params);

/* Working memory kept between identification calls: once calls on similar scenes (blob count,
 * target) have run, rigcal_identify_ws allocates nothing. Not thread-safe: one workspace per
 * thread. rigcal_detector_t owns one for its own calls. */
typedef struct rigcal_identify_workspace rigcal_identify_workspace_t;

/* A new, empty workspace. INVAL for NULL, NOMEM. */
RIGCAL_API rigcal_status_t rigcal_identify_workspace_create(rigcal_identify_workspace_t **out);

/* Frees a workspace; NULL is accepted. */
RIGCAL_API void rigcal_identify_workspace_destroy(rigcal_identify_workspace_t *workspace);

/* rigcal_identify with its working memory from `workspace` (NULL: allocated for the call).
 * Same contract and results, bit for bit. */
RIGCAL_API rigcal_status_t rigcal_identify_ws(rigcal_identify_workspace_t *workspace,
                                              int32_t *blob_of_circle, size_t capacity,
                                              rigcal_identify_result_t *result,
                                              const rigcal_blob_t *blobs, size_t n_blobs,
                                              const rigcal_target_t *target,
                                              const rigcal_identify_params_t *params);

/* Identification through a lens: maps `n` blobs into the undistorted pinhole image of `camera`
 * (the pixels a distortion-free camera with the same fx, fy, cx, cy, skew would see), where a
 * target's lattice, bent by the lens in the image, is projective again and grows as it would
 * without distortion. Each ellipse centre goes through rigcal_camera_unproject and
 * rigcal_camera_pinhole; the semi-axes, angle and centre covariance through the Jacobian A = K J
 * at the centre (the ellipse's conjugate semi-diameters map to A m1, A m2); the conic is the
 * mapped ellipse's. Other fields are copied. A blob the model cannot undistort (or with
 * non-finite or non-positive ellipse values) gets zero axes, which rigcal_identify ignores, and
 * is counted in `n_failed` (may be NULL). `out` (n entries) may be `blobs`. rigcal_detect does this
 * itself when given a camera. INVAL for NULL arguments or a camera failing rigcal_camera_check. */
RIGCAL_API rigcal_status_t rigcal_blobs_undistort(rigcal_blob_t *out, size_t *n_failed,
                                                  const rigcal_blob_t *blobs, size_t n,
                                                  const rigcal_camera_t *camera);

/* ---- Detection: the pipeline and its stages ------------------------------------------------
 *
 * rigcal_detect runs, on one grey image:
 *   1. threshold   a local threshold from tile min/max (survives vignetting, uneven light,
 *                  backlit plates): each 8x8 tile gets (min + max) / 2 over its 3x3 tile
 *                  neighbourhood where that range is at least `min_contrast` and a quarter of the
 *                  largest range within max_radius_px (at least), and low-contrast tiles
 *                  (inside large circles, plain paper) inherit the nearest contrasted tile's
 *                  threshold, so discs up to that radius are segmented whole (the ink's own
 *                  texture does not split them);
 *   2. components  run-length connected components (4-connected) of dark (or light) pixels,
 *                  with their holes (light components enclosed by one blob: rings);
 *   3. filters     area, fill ratio against the moment ellipse, border contact;
 *   4. edges       sub-pixel edge points along rays normal to the moment ellipse, one per 2 px of
 *                  outline: each from the grey levels of the pixels in its ray's strip, fitted by
 *                  a Gaussian-blurred step between ink and paper levels modelled around the blob
 *                  (a linear illumination across it, whose blur-induced shift of the edge is
 *                  corrected); a blob whose fit fails the quality filters is fitted again
 *                  from the mid-level crossings alone (edges that are no blurred step: a
 *                  sharpening halo, a circle printed with a dark outline); a blob of 10 px
 *                  radius or more whose fits all fail is cast again from the ellipse its edges
 *                  fitted when that lies off the moment ellipse (a component bitten by glare);
 *   5. fit         conic fit (Halir-Flusser's stable form of Fitzgibbon's direct ellipse fit on
 *                  Hartley-normalised points, then Levenberg-Marquardt on Sampson distances,
 *                  each point weighted by its precision), residual, centre covariance,
 *                  fit-quality filters;
 *   6. identify    rigcal_identify (or the params' hook); when a camera is given (and no hook),
 *                  on the blobs mapped into the camera's undistorted pinhole image
 *                  (rigcal_blobs_undistort), so a strongly distorted view is identified as the
 *                  straight lattice it is. Those labels must then pass a check: the labelled
 *                  circles' centres in that image lie on one homography within max(1.5 px, 0.25
 *                  of the circle's radius) (a label off by a cell, or a lens that does not fit
 *                  the view, fails it). When the labels fail it or nothing is identified through
 *                  the lens, the blobs are identified in the image as without a camera, and the
 *                  reason says so ("through the lens: ...");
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
    double min_radius_px;   /* smallest circle image (geometric mean of semi-axes), default 2 (a
                               4 px circle seen at 75 degrees) */
    /* Largest circle image (radius of the blob's area), px; also the reach of stage 1's contrast
     * neighbourhood, within which a disc's ink is kept whole. 0 (default): automatic, the larger
     * of 320 and an eighth of the image's shorter side (378 px on a 12 Mpx phone photo, whose
     * close-ups image circles of r = 150-330 px). */
    double max_radius_px;
    double min_axis_ratio;  /* smallest minor/major axis ratio (0.2 ~ 78 deg tilt), default 0.2 */
    double min_fill;        /* smallest blob area / moment-ellipse area, default 0.85 */
    double max_residual_px; /* largest RMS edge distance to the fitted conic, default 0.3 */
    /* ... or, when larger, this times the circle image's radius (geometric mean of the fitted
     * semi-axes): a printed dot's texture and a lens's departure from a conic grow with the
     * circle (0.34-0.66 px on DICe's 48 px dots). Default 0.015; 0: the absolute limit alone. */
    double max_residual_rel;
    /* A blob whose bounding box comes within this many pixels of the image border is excluded
     * (its edge is incomplete) and counted in the stats. Default 2. */
    double border_margin_px;
    int32_t max_blobs; /* most candidates fitted per frame, default 4096 */
    /* Edge rays that reach a neighbouring circle's ink, on blobs under 10 px mean radius
     * (larger blobs always have the fallback): 0 always dropped (a blob left with too few rays
     * is rejected); 1 used as a fallback, each cut at its plate maximum before that ink, when the
     * clean rays alone give no good ellipse; -1 (default) from the target: 1 when most of its
     * circles have a neighbour closer than one radius of the smaller (a hexagonal lattice's gap
     * is 0.4 of the radius), else 0. Elsewhere a small blob needs the fallback only when steep
     * tilt or blur merges it into its neighbour, and its centre is then off by up to 0.12 px on
     * rendered frames (bench_detect's cumcm2008 set): better not found. */
    int32_t crowded_edges;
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
    size_t n_runs;             /* runs of foreground pixels */
    size_t n_components;       /* connected components */
    size_t n_rejected_size;    /* area / radius out of range */
    size_t n_rejected_fill;    /* not elliptical enough from moments */
    size_t n_border;           /* excluded for touching the border */
    size_t n_rejected_fit;     /* edge or conic fit failed or too poor */
    size_t n_blobs;            /* blobs passed to identification */
    size_t n_rings;            /* of which rings */
    int32_t centre_iterations; /* iterations of the true-centre loop */
} rigcal_detect_stats_t;

typedef enum {
    RIGCAL_DETECT_NOT_FOUND = 0, /* no circle identified */
    RIGCAL_DETECT_PARTIAL = 1,   /* some circles identified; `reason` says why not all */
    RIGCAL_DETECT_FOUND = 2,     /* every circle of the target identified */
} rigcal_detect_outcome_t;

/* One identified circle. */
typedef struct {
    int32_t id;         /* the circle's id in the target */
    double target[2];   /* its centre on the target, mm */
    double centre[2];   /* the true image of its centre, px */
    double ellipse[2];  /* centre of the fitted ellipse, px (what blob detectors report) */
    double cov[4];      /* covariance of `centre`, px^2, row-major 2x2 */
    double residual_px; /* RMS distance of the edge points to the fitted conic, px */
    double axes[2];     /* fitted ellipse semi-axes, major then minor, px */
    double angle;       /* major axis direction, radians from +u towards +v */
    int32_t blob;       /* index into rigcal_detector_blobs() */
} rigcal_detect_point_t;

typedef struct {
    rigcal_detect_outcome_t outcome;
    size_t n_points;  /* points written */
    size_t n_needed;  /* points identified (the capacity needed) */
    size_t n_circles; /* circles of the target */
    /* Target (mm, z = 0) -> image homography fitted to the true centres, row-major, h[8] = 1.
     * With a camera it maps into undistorted normalised coordinates (x', y'), not pixels.
     * Zero when fewer than 4 circles were identified. */
    double homography[9];
    int32_t homography_normalised; /* nonzero: `homography` is in normalised coordinates */
    char reason[256];              /* why circles are missing; empty when found */
    /* From identification (rigcal_identify_result_t): nonzero when the target is symmetric and
     * the ids were chosen by the symmetric convention (defined up to the target's symmetry), and
     * the order of that symmetry (1: ids absolute; 0: nothing identified). */
    int32_t orientation_by_convention;
    int32_t symmetry_order;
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
                                         const rigcal_image_t *image, const rigcal_camera_t *camera,
                                         rigcal_detect_stats_t *stats);

/* The blobs of the detector's last rigcal_detect call (owned by the detector, valid until its
 * next call or destruction); `count` receives their number. */
RIGCAL_API const rigcal_blob_t *rigcal_detector_blobs(const rigcal_detector_t *det, size_t *count);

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
    double area;        /* pixels, holes not included */
    double filled_area; /* pixels, holes included */
    double centroid[2]; /* px, holes filled */
    double moments[3];  /* central second moments uu, uv, vv of the filled blob, px^2 */
    int32_t bbox[4];    /* umin, vmin, umax, vmax (inclusive) */
    int32_t n_holes;    /* enclosed background components */
    double hole_area;   /* area of the largest hole */
    double hole_centroid[2];
    double hole_moments[3];
} rigcal_component_t;

/* Stage 2: connected components (4-connected) of the nonzero pixels of `mask` (as written by
 * rigcal_detect_threshold), in raster order of their first pixel, into `components` (room for
 * `capacity`); `count` receives the total. RANGE if it does not fit (the first `capacity` are
 * written). INVAL, NOMEM. */
RIGCAL_API rigcal_status_t rigcal_detect_components(rigcal_component_t *components, size_t capacity,
                                                    size_t *count, rigcal_detector_t *det,
                                                    const uint8_t *mask, size_t mask_stride,
                                                    int32_t width, int32_t height);

/* Stage 4: sub-pixel edge points of the boundary of an ellipse-like region of `image` near the
 * approximate ellipse (centre, semi-axes `axes`, major-axis `angle`, px), searched along rays
 * normal to it within +-`search_px` (0: automatic). `dark_inside` nonzero when the region is
 * darker than its surroundings. Writes up to `capacity` (x, y) pairs into `points_xy` (2 *
 * capacity doubles), one per ray whose profile had a clear crossing; `count` receives how many.
 * `contrast` (may be NULL) receives the mean paper minus ink level (positive for dark inside).
 * Rays: one per 2 px of perimeter, at least 24, at most `capacity`. Along each ray the mid-level
 * crossing of the sampled profile locates the edge roughly; then the pixels of the ray's strip
 * (within half the ray spacing of it, up to 3 px either side of that crossing, not past the
 * profile's plate maximum nor inside its ink minimum) give the point: for a step blurred by a
 * Gaussian of sigma (the pixel's box adds 1/12 px^2) the probit Phi^-1 of the normalised level is
 * k (d - e) at distance d along the ray, k = 1 / sigma pooled over the rays, e the edge, each
 * pixel weighted by the inverse variance of its probit. Ink and paper levels: the profiles'
 * extremes, modelled as linear across the blob where they were sampled, the darker level in
 * proportion to the brighter (illumination multiplies both). A linear illumination L moves a blurred edge by
 * -sigma^2 grad L / L; the points are corrected for it. A ray whose mirror through the centre
 * found no edge is left out too, so that blur's inward pull, larger where the outline curves
 * more, stays symmetric (unless that leaves under half the rays, or the minor semi-axis is under
 * 4 px). INVAL, NOTFOUND (no ray found an edge), NOMEM. */
RIGCAL_API rigcal_status_t rigcal_detect_edges(double *points_xy, size_t capacity, size_t *count,
                                               double *contrast, const rigcal_image_t *image,
                                               const double centre[2], const double axes[2],
                                               double angle, int32_t dark_inside, double search_px);

/* Stage 5: fits a conic to `n` points (x, y pairs) and fills the geometric fields of `blob`
 * (ellipse, axes, angle, conic, residual_px, cov, n_edges; the others are left alone).
 * Algebraic seed: Halir & Flusser, "Numerically stable direct least squares fitting of
 * ellipses" (1998), on points normalised as Hartley (1997); refinement: Levenberg-Marquardt
 * on Sampson's first-order orthogonal distances (Sampson, CGIP 18, 1982) over (centre,
 * semi-axes, angle); points farther than 4 robust sigmas (1.4826 * median) dropped once.
 * residual_px is the RMS of those distances. cov = s^2 (J^T J)^-1 with s^2 the residual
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
