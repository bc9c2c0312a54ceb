/* SPDX-License-Identifier: MIT */
/* Onboard triangulation: 3-D points from a calibrated rig and a pair of image points. */
#ifndef RIGCAL_TRIANGULATE_H
#define RIGCAL_TRIANGULATE_H

#include <stddef.h>
#include <stdint.h>

#include "rigcal/export.h"
#include "rigcal/rigfile.h"
#include "rigcal/status.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef enum {
    /* Linear least squares (the seed paper's method): the homogeneous DLT system of both
     * cameras' projection rows in normalised undistorted coordinates, smallest singular vector
     * (the homogeneous coordinate in baseline units, so the result does not depend on the
     * target's units). */
    RIGCAL_TRIANGULATE_LINEAR = 0,
    /* Optimal under Gaussian image noise: Lindstrom's two-iteration correction of the
     * correspondence onto the epipolar constraint ("Triangulation made easy", CVPR 2010,
     * niter2), then exact intersection. The correction is measured in pixels, not normalised
     * units: niter2 runs on the constraint written in each image's pixel displacement
     * (exactly the pixel fundamental matrix for undistorted cameras; with distortion the
     * undistortion's Jacobian at the measured pixel, followed by one Gauss-Newton step on the
     * pixel error through the full models, kept if it lowers it), so fx != fy, unequal cameras
     * and the lens are weighted as the pixel error is. Never worse than LINEAR in reprojection
     * error. */
    RIGCAL_TRIANGULATE_OPTIMAL = 1,
    /* The midpoint of the common perpendicular of the two rays. */
    RIGCAL_TRIANGULATE_MIDPOINT = 2,
} rigcal_triangulate_method_t;

/* A rig prepared for triangulation: its cameras, pose and the constants every point needs,
 * computed once. Plain data; fill with rigcal_triangulator_init, copy freely. */
typedef struct {
    rigcal_camera_t left, right;
    double rt_right_left[6];
    double rotation[9];  /* R of rt_right_left, row-major */
    double essential[9]; /* [t]x R, normalised coordinates */
    int32_t distorted;   /* nonzero: either camera has distortion */
} rigcal_triangulator_t;

/* Prepares `tri` from `rig` (its cameras and rt_right_left; the derived matrices are not used,
 * E is computed afresh). INVAL for NULL, a bad rig (cameras failing rigcal_camera_check, a
 * non-finite pose), DEGENERATE for a zero baseline (|t| <= 1e-12); `tri` is written only on
 * success. */
RIGCAL_API rigcal_status_t rigcal_triangulator_init(rigcal_triangulator_t *tri,
                                                    const rigcal_rig_t *rig);

/* Triangulates one correspondence (pixels, OpenCV's convention, as detected: distortion is
 * removed here). `xyz` receives the point in the left camera frame (target units, mm);
 * `error_px` (may be NULL) the RMS over the two images of the distance between the given pixels
 * and the point's reprojection through the full models. Returns OK; DEGENERATE when the rays are
 * parallel (an angle below 1e-9 rad: beyond 1e9 baselines) or the point is not in front of both
 * cameras (Z > 0 in each; also if it cannot be reprojected); NOCONVERGE when a pixel cannot be
 * undistorted (rigcal_camera_unproject); INVAL for NULL or non-finite input or a bad method.
 * On any failure xyz (when not NULL) and the error are NaN. No allocation; `tri` is only
 * read, so threads may share it. */
RIGCAL_API rigcal_status_t rigcal_triangulate(double xyz[3], double *error_px,
                                              const rigcal_triangulator_t *tri,
                                              rigcal_triangulate_method_t method,
                                              const double uv_left[2], const double uv_right[2]);

/* Triangulates `n` correspondences (uv_left, uv_right: n x 2; xyz: n x 3; error_px: n, may be
 * NULL). A point that fails gets NaNs and is counted in `*n_failed` (may be NULL); the call
 * still returns OK. INVAL for NULL arrays (when n > 0) or a bad method. */
RIGCAL_API rigcal_status_t rigcal_triangulate_batch(double *xyz, double *error_px, size_t *n_failed,
                                                    const rigcal_triangulator_t *tri,
                                                    rigcal_triangulate_method_t method,
                                                    const double *uv_left, const double *uv_right,
                                                    size_t n);

#ifdef __cplusplus
}
#endif

#endif
