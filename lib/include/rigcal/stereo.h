/* SPDX-License-Identifier: MIT */
/* Stereo: the relative pose of two fixed cameras from views of a planar target, the essential
 * and fundamental matrices, and rectification. */
#ifndef RIGCAL_STEREO_H
#define RIGCAL_STEREO_H

#include <stddef.h>
#include <stdint.h>

#include "rigcal/calib.h"
#include "rigcal/camera.h"
#include "rigcal/export.h"
#include "rigcal/status.h"

#ifdef __cplusplus
extern "C" {
#endif

/* ---- Input -------------------------------------------------------------------------------------
 * One simultaneous pair of views of the target. Each side lists the circles that camera
 * identified (ids as in rigcal_calib_point_t; the same id on both sides is the same circle).
 * A side may see circles the other does not; the two sides' point lists are borrowed for the
 * call. Every left view has the left image size, every right view the right one; the two
 * cameras must have the same image size (the rig file has one). */
typedef struct {
    rigcal_calib_view_t left, right;
} rigcal_stereo_pair_t;

/* ---- Parameters --------------------------------------------------------------------------------
 */
typedef struct {
    /* How each camera's intrinsics are modelled and seeded: model, fixed parameters, loss,
     * outlier rule and the global stage's settings, as for rigcal_calibrate (which runs on each
     * camera's views first). Default: rigcal_calib_params_init for both. */
    rigcal_calib_params_t left, right;
    /* Known intrinsics (borrowed; NULL: calibrate each camera from the pairs). With both given
     * and `fix_intrinsics` nonzero, only the relative pose and the target poses are fitted.
     * Default NULL, NULL, 0. */
    const rigcal_camera_t *left_camera, *right_camera;
    int32_t fix_intrinsics;
    /* A pair is dropped (and reported) when its views disagree on the relative pose by more than
     * this many degrees from the robust average before the joint fit; default 1.0. */
    double pair_rejection_deg;
    /* Below this baseline (mm) the rig is DEGENERATE; default 1.0. */
    double min_baseline_mm;
    int32_t max_iterations; /* joint LM iterations per pass; default 400 */
    rigcal_log_t log;       /* default: none */
    /* The joint fit's global stage: an NLopt search (algorithm as in calib.h; NONE skips it)
     * over rt_right_left with the cameras and target poses held, in a box about the better of
     * the two initial estimates, before the local fit; `global_max_evaluations` bounds it.
     * Defaults NONE and 400 (see stereo.cpp for the measurement). */
    rigcal_calib_global_t global;
    int32_t global_max_evaluations;
} rigcal_stereo_params_t;

/* Fills `params` with the defaults above. */
RIGCAL_API void rigcal_stereo_params_init(rigcal_stereo_params_t *params);

/* ---- Output ---------------------------------------------------------------------------------- */
typedef struct {
    double rt_left_target[6]; /* the target's pose in the left camera at the solution (mm) */
    double rms_left_px, rms_right_px;
    double epipolar_rms_px; /* RMS distance of right points to their epipolar lines, px, over the
                               circles both sides identified (undistorted pixels) */
    size_t n_left, n_right, n_common;
    int32_t used;    /* nonzero: the pair took part in the joint fit */
    char reason[96]; /* why not, "" when used */
} rigcal_stereo_pair_result_t;

typedef struct {
    rigcal_camera_t left, right;
    double rt_right_left[6]; /* X_r = R X_l + t (DESIGN.md); t in the target's units (mm) */
    double sigma_left[RIGCAL_CAMERA_MAX_PARAMS]; /* 1-sigma per intrinsic as in calib.h */
    double sigma_right[RIGCAL_CAMERA_MAX_PARAMS];
    double sigma_rt_right_left[6]; /* 1-sigma of the rotation vector (rad) and of t (mm) */
    double sigma_rotation_deg;     /* 1-sigma of the rotation angle about the worst axis, deg */
    double sigma_translation_mm;   /* sqrt of the largest eigenvalue of t's covariance, mm */
    double rms_px;                 /* RMS reprojection over both cameras' inliers, px */
    double rms_left_px, rms_right_px;
    double epipolar_rms_px; /* over all used pairs, px */
    /* The two initial estimates (each in the rt_right_left convention) and how far apart they
     * are: (a) from the per-view target poses, (b) from the essential matrix. An estimate that
     * could not be formed has `*_ok` 0 and NaNs. */
    double rt_from_poses[6], rt_from_essential[6];
    int32_t from_poses_ok, from_essential_ok;
    double initial_disagreement_deg, initial_disagreement_mm;
    int32_t swapped_suspect; /* nonzero: the right camera came out left of the left camera
                                (t_x > 0 and dominant): the two inputs are probably swapped */
    size_t n_pairs, n_pairs_used;
    size_t n_outliers;
    double total_ms, joint_ms;
    char message[256]; /* what went wrong, or a warning (e.g. swapped); "" otherwise */
} rigcal_stereo_result_t;

/* Calibrates a stereo rig from `n_pairs` simultaneous pairs of views.
 *   result     required; on failure only `message` is meaningful
 *   pairs_out  n_pairs entries, or NULL to skip
 *   params     NULL for the defaults
 * Stages: each camera's intrinsics (rigcal_calibrate on its views, unless given), each pair's
 * target poses, the relative pose two ways (rigcal_stereo_relative_from_poses and
 * rigcal_stereo_relative_from_essential), rejection of inconsistent pairs, then a joint
 * global-then-local fit of both cameras' free intrinsics, the relative pose and every used
 * pair's target pose, with the covariance at the solution.
 * Returns OK; INVAL (bad arguments, NaN detections, images of different sizes in one camera,
 * cameras of different resolutions); DEGENERATE (fewer than 1 usable pair with known
 * intrinsics or 3 without, a pair whose two sides share fewer than 4 ids, baseline under
 * params->min_baseline_mm); NOCONVERGE; NOMEM; INTERNAL. */
RIGCAL_API rigcal_status_t rigcal_stereo_calibrate(rigcal_stereo_result_t *result,
                                                   rigcal_stereo_pair_result_t *pairs_out,
                                                   const rigcal_stereo_params_t *params,
                                                   const rigcal_stereo_pair_t *pairs,
                                                   size_t n_pairs);

/* ---- Stages callable alone ---------------------------------------------------------------------
 */

/* The relative pose from per-view target poses rt_left_target[i], rt_right_target[i] (n x 6):
 * each view gives rt_right_left = rt_right_target * inverse(rt_left_target); the rotation is a
 * robust average of those (chordal L1 / Weiszfeld on SO(3)), the translation the per-axis median.
 * `spread_deg` (may be NULL) receives the median angular deviation of the views from the average.
 * INVAL for NULL or non-finite input, DEGENERATE for n = 0. */
RIGCAL_API rigcal_status_t rigcal_stereo_relative_from_poses(double rt_right_left[6],
                                                             double *spread_deg,
                                                             const double *rt_left_target,
                                                             const double *rt_right_target,
                                                             size_t n);

/* The essential matrix (row-major) with x_r^T E x_l = 0 from n >= 8 correspondences in
 * normalised undistorted coordinates (n x 2 arrays): Hartley's normalised 8-point algorithm with
 * the projection onto the essential manifold (two equal singular values, the third 0).
 * INVAL, DEGENERATE (rank-deficient system, e.g. all points on a line). */
RIGCAL_API rigcal_status_t rigcal_stereo_essential_8point(double essential[9],
                                                          const double *normalised_left,
                                                          const double *normalised_right, size_t n);

/* The relative pose from the essential matrix of the pairs' common points: undistorts them with
 * the given cameras, fits E (rigcal_stereo_essential_8point over all pairs' points), decomposes
 * it into the four (R, t) candidates, keeps the one that puts the points in front of both
 * cameras, and scales t so that the triangulated target points have the target's known
 * distances (the median ratio over all point pairs of a view). INVAL, DEGENERATE (fewer than 8
 * common points, or planar points seen with no motion, which leave E undetermined). */
RIGCAL_API rigcal_status_t rigcal_stereo_relative_from_essential(double rt_right_left[6],
                                                                 const rigcal_camera_t *left,
                                                                 const rigcal_camera_t *right,
                                                                 const rigcal_stereo_pair_t *pairs,
                                                                 size_t n_pairs);

/* E = [t]x R and F = K_r^-T E K_l^-1 (row-major; F acts on pixel coordinates with distortion
 * removed) for rt_right_left. Either output may be NULL. F is scaled so that its largest entry
 * has magnitude 1; E is not scaled (|t| as given). INVAL for NULL cameras or pose. */
RIGCAL_API rigcal_status_t rigcal_stereo_matrices(double essential[9], double fundamental[9],
                                                  const rigcal_camera_t *left,
                                                  const rigcal_camera_t *right,
                                                  const double rt_right_left[6]);

/* Rectification as OpenCV's cv::stereoRectify defines it (flag CALIB_ZERO_DISPARITY): rotations
 * R1, R2 (3x3) taking each camera's frame into its rectified frame, projections P1, P2 (3x4,
 * P2[0][3] = Tx * f) and the disparity-to-depth matrix Q (4x4), all row-major. `alpha` as
 * OpenCV's: -1 for its default scaling, 0 keeps only valid pixels, 1 keeps all source pixels.
 * The new image size equals the cameras'. INVAL, DEGENERATE (zero baseline). */
RIGCAL_API rigcal_status_t rigcal_stereo_rectify(double r1[9], double r2[9], double p1[12],
                                                 double p2[12], double q[16],
                                                 const rigcal_camera_t *left,
                                                 const rigcal_camera_t *right,
                                                 const double rt_right_left[6], double alpha);

#ifdef __cplusplus
}
#endif

#endif
