/* SPDX-License-Identifier: MIT */
/* Private: the pieces of camera files that rig files share. */
#ifndef RIGCAL_CAMFILE_INTERNAL_H
#define RIGCAL_CAMFILE_INTERNAL_H

#include <stddef.h>
#include <stdint.h>

#include "fsyaml.h"
#include "rigcal/camera.h"
#include "rigcal/rigfile.h"
#include "rigcal/status.h"

/* Reads one camera from mapping `root`: the 3x3 matrix `k_key` ([fx s cx; 0 fy cy; 0 0 1]), the
 * distortion row or column `d_key` (0, 4, 5, 8 values, or 12/14 with the thin-prism and tilt
 * terms zero; optional) and the model name `model_key` (optional: when absent the coefficient
 * count decides). The image size is given. FORMAT or UNSUPPORTED with a message naming the key;
 * `camera` is written only on success. */
rigcal_status_t camfile_read_camera(rigcal_camera_t *camera, char *msg, size_t msg_size,
                                    const fs_node_t *root, const char *k_key, const char *d_key,
                                    const char *model_key, int32_t width, int32_t height);

/* `given` when not empty, otherwise the current UTC time in ISO 8601 ("2026-12-12T09:30:00Z"). */
void camfile_created(char out[32], const char *given);

/* Prefixes error->message with "PATH: " (error may be NULL). */
void camfile_name_path(rigcal_file_error_t *error, const char *path);

#endif
