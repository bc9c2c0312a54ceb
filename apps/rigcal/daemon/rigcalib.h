/* SPDX-License-Identifier: MIT */
/* The rig from the kept views (rigcal_stereo_calibrate), and writing it. */
#ifndef RIGCAL_DAEMON_RIGCALIB_H
#define RIGCAL_DAEMON_RIGCALIB_H

#include <stddef.h>

#include "rigcal/camera.h"
#include "rigcal/rigfile.h"
#include "rigcal/status.h"
#include "views.h"

typedef struct {
    double rms_px, rms_left_px, rms_right_px, epipolar_rms_px;
    double sigma_rotation_deg, sigma_translation_mm;
    double initial_disagreement_deg, initial_disagreement_mm;
    size_t n_pairs, n_pairs_used;
    double cpu_ms; /* thread CPU time of the fit */
    char message[256];
} daemon_rig_summary_t;

/* Calibrates the rig from `n` kept views of width x height images (model for both cameras),
 * fills the derived matrices and the info (source text copied). Returns the stereo
 * calibration's (or rigcal_rig_derive's) status, with the reason in `summary->message`. */
rigcal_status_t daemon_rig_calibrate(rigcal_rig_t *rig, rigcal_rig_info_t *info,
                                     daemon_rig_summary_t *summary, const daemon_view_t *views,
                                     size_t n, int32_t width, int32_t height, rigcal_model_t model,
                                     const char *source);

#endif
