/* SPDX-License-Identifier: MIT */
/* Files that leave the device: camera calibration files in OpenCV's FileStorage YAML. */
#ifndef RIGCAL_RIGFILE_H
#define RIGCAL_RIGFILE_H

#include <stddef.h>
#include <stdint.h>

#include "rigcal/camera.h"
#include "rigcal/export.h"
#include "rigcal/status.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Why a file was refused: a message that names the key or line ("line 7: matrix
 * 'camera_matrix' is 3x3 but holds 8 values"). */
typedef struct {
    char message[256];
} rigcal_file_error_t;

/* Format version rigcal writes as `rigcal_format_version`. Files without the key are taken as
 * written by OpenCV (or ROS) and read by their standard keys only. Files with it must end with
 * rigcal's checksum line (`rigcal_checksum: "crc32:XXXXXXXX"`, the CRC-32 of every byte before
 * that line), so a truncated or edited rigcal file is refused rather than read as a smaller
 * valid one. */
#define RIGCAL_CAMERA_FILE_VERSION 1

/* What a camera file says besides the model itself. */
typedef struct {
    double avg_reprojection_error;          /* px RMS; NaN when unknown */
    double sigma[RIGCAL_CAMERA_MAX_PARAMS]; /* 1-sigma per intrinsic (camera.h order); NaN when
                                               unknown */
    int32_t n_views;                        /* views it was fitted from; 0 when unknown */
    char source[256];                       /* what it was made from; "" when unknown */
    char created[32];                       /* UTC, ISO 8601; save fills it when empty */
} rigcal_camera_info_t;

/* Unknown everything: NaNs, zeros, empty strings. */
RIGCAL_API void rigcal_camera_info_init(rigcal_camera_info_t *info);

/* Reads a camera from FileStorage YAML text (`length` bytes): `camera_matrix` (3x3, upper
 * triangular with K[2][2] = 1; K[0][1] is the skew), `distortion_coefficients` (0, 4, 5 or 8
 * values in OpenCV's order; 12 or 14 only if the thin-prism/tilt terms are all zero),
 * `image_width`/`image_height` (optional), and rigcal's `rigcal_model` (when present it decides
 * the model; otherwise 0 coefficients = pinhole, 4 or 5 = brown5, 8 = rational8). ROS-style
 * matrices (rows/cols/data without the !!opencv-matrix tag) are accepted. `info` and `error`
 * may be NULL. Returns FORMAT (message in `error`) for anything malformed, UNSUPPORTED for a
 * model rigcal does not have, NOMEM. `camera` is written only on success. */
RIGCAL_API rigcal_status_t rigcal_camera_file_parse(rigcal_camera_t *camera,
                                                    rigcal_camera_info_t *info,
                                                    rigcal_file_error_t *error, const char *text,
                                                    size_t length);

/* Reads and parses a camera file (at most 1 MiB). IO when it cannot be read. */
RIGCAL_API rigcal_status_t rigcal_camera_file_load(rigcal_camera_t *camera,
                                                   rigcal_camera_info_t *info,
                                                   rigcal_file_error_t *error, const char *path);

/* Writes `camera` (and `info`, may be NULL) to `path` atomically: temporary file in the same
 * folder, fsync, rename, fsync of the folder, so a reader sees the old file or the new one,
 * never a mix. The file holds OpenCV's keys (camera_matrix, distortion_coefficients,
 * image_width, image_height, avg_reprojection_error) and rigcal's extras under `rigcal_` names.
 * INVAL for a camera failing rigcal_camera_check, IO (message in `error`). */
RIGCAL_API rigcal_status_t rigcal_camera_file_save(rigcal_file_error_t *error, const char *path,
                                                   const rigcal_camera_t *camera,
                                                   const rigcal_camera_info_t *info);

/* Writes `size` bytes at `data` to `path` atomically: into a new temporary file in the same
 * folder (named ".NAME.tmp-*", created with mode 0666 & ~umask), fsync, rename over `path`, then
 * fsync of the folder. Either the old content of `path` (or no file) or the complete new content
 * is there after a crash; on failure the temporary file is removed and an existing `path` is not
 * touched. A symbolic link at `path` is replaced, not followed. `data` may be NULL if `size` is 0;
 * `msg` (may be NULL) receives the reason on failure, "" on success.
 * INVAL for a NULL or empty `path`, or one ending in '/'; NOMEM; IO with the system's reason. */
RIGCAL_API rigcal_status_t rigcal_file_write_atomic(const char *path, const void *data, size_t size,
                                                    char *msg, size_t msg_size);

#ifdef __cplusplus
}
#endif

#endif
