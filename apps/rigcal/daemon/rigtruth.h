/* SPDX-License-Identifier: MIT */
/* The truth of a rendered rig recording (truth.json beside frames.csv) and errors against it. */
#ifndef RIGCAL_DAEMON_RIGTRUTH_H
#define RIGCAL_DAEMON_RIGTRUTH_H

#include <stddef.h>

#include "rigcal/camera.h"
#include "rigcal/status.h"

/* A recording's truth file:
 *   {"format": "rigcal-rig-truth", "version": 1, "target": SPEC, "fps": F, "frames": N,
 *    "left": CAMERA, "right": CAMERA, "rt_right_left": [rx, ry, rz, tx, ty, tz]}
 * CAMERA as in the renderer's truth files: {"model", "width", "height", "fx", "fy", "cx", "cy",
 * "skew", "dist": [...]}. Numbers are written with 17 significant digits. */
typedef struct {
    char target[128]; /* the target's spec, as --target takes it */
    double fps;
    int frames; /* frame pairs */
    rigcal_camera_t left, right;
    double rt_right_left[6];
} daemon_rig_truth_t;

/* Writes `truth` to `path` atomically. IO (reason in msg), NOMEM. */
rigcal_status_t daemon_rig_truth_write(const char *path, const daemon_rig_truth_t *truth, char *msg,
                                       size_t msg_size);

/* Reads a truth file. IO if it cannot be read, FORMAT (naming the key) if malformed. */
rigcal_status_t daemon_rig_truth_read(daemon_rig_truth_t *truth, const char *path, char *msg,
                                      size_t msg_size);

/* How far an estimated rig is from the truth. */
typedef struct {
    double rotation_deg;    /* angle of R_est R_true^T */
    double translation_mm;  /* |t_est - t_true| */
    double baseline_mm;     /* |t_est| - |t_true| */
    double focal_px[2];     /* largest |f_est - f_true| over fx, fy, per camera */
    double principal_px[2]; /* |c_est - c_true| per camera */
} daemon_rig_error_t;

void daemon_rig_error(daemon_rig_error_t *err, const daemon_rig_truth_t *truth,
                      const rigcal_camera_t *left, const rigcal_camera_t *right,
                      const double rt_right_left[6]);

#endif
