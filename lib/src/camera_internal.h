/* SPDX-License-Identifier: MIT */
/* Private: projection and undistortion without the public entry points' argument checks, for
 * callers that checked the camera once (rigcal_camera_check) and their inputs themselves. */
#ifndef RIGCAL_CAMERA_INTERNAL_H
#define RIGCAL_CAMERA_INTERNAL_H

#include <stddef.h>

#include "rigcal/camera.h"
#include "rigcal/status.h"

#ifdef __cplusplus
extern "C" {
#endif

/* rigcal_camera_project for a camera that passed rigcal_camera_check and a finite point. */
rigcal_status_t camera_project_checked(double uv[2], double d_point[6], double *d_params,
                                       const rigcal_camera_t *camera, const double point[3]);

/* rigcal_camera_unproject for a camera that passed rigcal_camera_check and a finite `uv`: the
 * same results, bit for bit. */
rigcal_status_t camera_unproject_checked(double normalised[2], double d_uv[4],
                                         const rigcal_camera_t *camera, const double uv[2]);

/* camera_unproject_checked for `n` pixels (uv, xy: n x 2; status: n), without derivatives: the
 * same results and statuses bit for bit (a non-finite pixel gets what that call gives it, not
 * INVAL), several pixels at a time for radial-only lenses. */
void camera_unproject_many(double *xy, rigcal_status_t *status, const rigcal_camera_t *camera,
                           const double *uv, size_t n);

#ifdef __cplusplus
}
#endif

#endif
