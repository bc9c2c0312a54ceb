/* SPDX-License-Identifier: MIT */
/* Camera model (pinhole + OpenCV's lens distortion), poses, projection and their Jacobians. */
#ifndef RIGCAL_CAMERA_H
#define RIGCAL_CAMERA_H

#include <stddef.h>
#include <stdint.h>

#include "rigcal/export.h"
#include "rigcal/status.h"

#ifdef __cplusplus
extern "C" {
#endif

/* X(NAME, name string, distortion coefficient count). Distortion coefficients are in OpenCV's
 * order: k1 k2 p1 p2 k3 k4 k5 k6, so camera files interoperate with cv::calibrateCamera. */
#define RIGCAL_MODEL_LIST(X)                                                                       \
    X(PINHOLE, "pinhole", 0)                                                                       \
    X(BROWN5, "brown5", 5)                                                                         \
    X(RATIONAL8, "rational8", 8)

typedef enum {
#define RIGCAL_MODEL_ENUM_(name, str, ndist) RIGCAL_MODEL_##name,
    RIGCAL_MODEL_LIST(RIGCAL_MODEL_ENUM_)
#undef RIGCAL_MODEL_ENUM_
        RIGCAL_MODEL_COUNT_
} rigcal_model_t;

/* Intrinsic parameter vector, the order of every d_params Jacobian:
 *   fx fy cx cy skew | k1 k2 p1 p2 k3 | k4 k5 k6
 * pinhole has the first 5, brown5 the first 10, rational8 all 13. */
#define RIGCAL_CAMERA_MAX_PARAMS 13

/* A camera. Pixels in OpenCV's convention ((0,0) the centre of the top-left pixel); the camera
 * frame has x right, y down, z forward. With normalised coordinates x' = X/Z, y' = Y/Z,
 * r2 = x'^2 + y'^2 (OpenCV's formulas):
 *   radial = (1 + k1 r2 + k2 r2^2 + k3 r2^3) / (1 + k4 r2 + k5 r2^2 + k6 r2^3)
 *   x'' = x' radial + 2 p1 x'y' + p2 (r2 + 2 x'^2)
 *   y'' = y' radial + p1 (r2 + 2 y'^2) + 2 p2 x'y'
 *   u = fx x'' + skew y'' + cx,   v = fy y'' + cy
 * Coefficients beyond the model's count must be 0. */
typedef struct {
    rigcal_model_t model;
    int32_t width;  /* image size in pixels; 0 when unknown */
    int32_t height;
    double fx, fy;  /* focal lengths, pixels */
    double cx, cy;  /* principal point, pixels */
    double skew;    /* K[0][1], pixels */
    double dist[8]; /* k1 k2 p1 p2 k3 k4 k5 k6 */
} rigcal_camera_t;

/* The model's name ("brown5"); never NULL ("unknown" for a bad value). */
RIGCAL_API const char *rigcal_model_name(rigcal_model_t model);

/* Looks up a model by name. Returns INVAL for NULL arguments, NOTFOUND for an unknown name. */
RIGCAL_API rigcal_status_t rigcal_model_from_name(rigcal_model_t *model, const char *name);

/* Number of distortion coefficients of `model` (0, 5, 8); 0 for a bad value. */
RIGCAL_API int rigcal_model_dist_count(rigcal_model_t model);

/* Length of the intrinsic parameter vector of `model` (5, 10, 13); 0 for a bad value. */
RIGCAL_API int rigcal_model_param_count(rigcal_model_t model);

/* A camera with the given intrinsics, zero skew and zero distortion. Returns INVAL for a NULL
 * `out`, a bad model, non-finite values, fx or fy <= 0, or negative sizes. */
RIGCAL_API rigcal_status_t rigcal_camera_init(rigcal_camera_t *out, rigcal_model_t model,
                                              int32_t width, int32_t height, double fx, double fy,
                                              double cx, double cy);

/* INVAL unless every field is finite, fx, fy > 0, sizes >= 0 and unused coefficients are 0. */
RIGCAL_API rigcal_status_t rigcal_camera_check(const rigcal_camera_t *camera);

/* Copies the intrinsic vector (order above) into `params`, which holds `capacity` doubles;
 * `*count` (may be NULL) receives the model's count. RANGE if capacity is too small (count is
 * still set). */
RIGCAL_API rigcal_status_t rigcal_camera_get_params(double *params, size_t capacity, size_t *count,
                                                    const rigcal_camera_t *camera);

/* Sets the intrinsics from `params` (the model's count of values, order above). INVAL if `count`
 * differs from the model's or the result fails rigcal_camera_check (camera left unchanged). */
RIGCAL_API rigcal_status_t rigcal_camera_set_params(rigcal_camera_t *camera, const double *params,
                                                    size_t count);

/* Lens distortion in normalised coordinates: `distorted` = (x'', y'') of undistorted (x', y').
 * `d_distorted` (row-major 2x2, may be NULL) receives d(x'',y'')/d(x',y'). Returns INVAL for NULL
 * inputs, DEGENERATE where the rational denominator vanishes. */
RIGCAL_API rigcal_status_t rigcal_camera_distort(double distorted[2], double d_distorted[4],
                                                 const rigcal_camera_t *camera,
                                                 const double undistorted[2]);

/* Inverse of rigcal_camera_distort by Newton's method, from a closer start than the distorted
 * point where one is at hand (a series inverse of the radial part, kept only where the lens is far
 * from its fold), else from the distorted point; the result is the root the iteration from the
 * distorted point finds, to the tolerance (tested over grids reaching past each lens's fold, where
 * the faster start never inverts a point that iteration refuses). Converged when the
 * re-distorted point is within 1e-12 of `distorted` (normalised units); NOCONVERGE if it is not
 * within 50 iterations or the Jacobian turns singular (outside the region where the model is
 * invertible), and also if the solution lies past the model's fold-over, where the distorted
 * radius no longer grows with the radius (d r_d/d r <= 0, the radial factor <= 0 or
 * det d(x'',y'')/d(x',y') <= 0): such a root solves the equation but is not the lens's inverse.
 * `undistorted` is written only on success. INVAL for NULL or non-finite inputs or a camera that
 * fails rigcal_camera_check. */
RIGCAL_API rigcal_status_t rigcal_camera_undistort(double undistorted[2],
                                                   const rigcal_camera_t *camera,
                                                   const double distorted[2]);

/* Projects a point in the camera frame to pixels. Jacobians (row-major, may be NULL):
 *   d_point  2x3  d(u,v)/d(X,Y,Z)
 *   d_params 2xN  d(u,v)/d(intrinsic vector), N = rigcal_model_param_count(camera->model)
 * Returns DEGENERATE if Z <= 0 (behind or on the camera plane) or the denominator vanishes. */
RIGCAL_API rigcal_status_t rigcal_camera_project(double uv[2], double d_point[6], double *d_params,
                                                 const rigcal_camera_t *camera,
                                                 const double point[3]);

/* Pixel to normalised undistorted coordinates (x', y') on the plane Z = 1: inverts skew and the
 * pinhole, then undistorts. `d_uv` (row-major 2x2, may be NULL) receives d(x',y')/d(u,v).
 * NOCONVERGE as rigcal_camera_undistort. */
RIGCAL_API rigcal_status_t rigcal_camera_unproject(double normalised[2], double d_uv[4],
                                                   const rigcal_camera_t *camera,
                                                   const double uv[2]);

/* Normalised undistorted coordinates to pixels without distortion (u = fx x' + skew y' + cx,
 * v = fy y' + cy); the pinhole part of the model alone. */
RIGCAL_API void rigcal_camera_pinhole(double uv[2], const rigcal_camera_t *camera,
                                      const double normalised[2]);

/* ---- Poses -------------------------------------------------------------------------------------
 * A pose `rt` is 6 doubles: a Rodrigues rotation vector r (radians, axis * angle) then a
 * translation t. rt_b_a maps frame-a coordinates into frame b: X_b = R(r) X_a + t.
 * The void functions below take non-NULL pointers (only Jacobians may be NULL); outputs may alias
 * inputs; non-finite input gives non-finite output. */

/* R (row-major 3x3) from a rotation vector; `d_rvec` (may be NULL) is dR/dr as 9x3 row-major,
 * row k the derivative of R[k]. Exact near zero angle. */
RIGCAL_API void rigcal_rotation_from_rvec(double rotation[9], double d_rvec[27],
                                          const double rvec[3]);

/* The rotation vector of a rotation matrix (angle in [0, pi]; at exactly pi either of the two
 * equivalent signs); stable near 0 and pi. INVAL if `rotation` is not orthonormal within 1e-6
 * (each entry of R R^T - I), is a reflection (det < 0, no rotation vector exists), or holds NaN. */
RIGCAL_API rigcal_status_t rigcal_rvec_from_rotation(double rvec[3], const double rotation[9]);

/* out = R point + t. Jacobians (row-major, may be NULL): d_rt 3x6, d_point 3x3. */
RIGCAL_API void rigcal_pose_transform(double out[3], double d_rt[18], double d_point[9],
                                      const double rt[6], const double point[3]);

/* rt_c_a = rt_c_b * rt_b_a; its rotation angle is in [0, pi] (rigcal_rvec_from_rotation). */
RIGCAL_API void rigcal_pose_compose(double rt_c_a[6], const double rt_c_b[6],
                                    const double rt_b_a[6]);

/* rt_a_b = inverse of rt_b_a. */
RIGCAL_API void rigcal_pose_invert(double rt_a_b[6], const double rt_b_a[6]);

/* Projects a point of another frame (e.g. the target) seen from pose rt_camera_frame:
 * uv = project(R point + t). Jacobians (row-major, may be NULL): d_rt 2x6, d_point 2x3,
 * d_params 2xN. Returns as rigcal_camera_project. */
RIGCAL_API rigcal_status_t rigcal_camera_project_pose(double uv[2], double d_rt[12],
                                                      double d_point[6], double *d_params,
                                                      const rigcal_camera_t *camera,
                                                      const double rt_camera_frame[6],
                                                      const double point[3]);

#ifdef __cplusplus
}
#endif

#endif
