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

/* Per-view figures and outliers a camera file keeps: the first views / outliers up to these
 * counts (the totals are kept as well). */
#define RIGCAL_CAMERA_INFO_MAX_VIEWS 256
#define RIGCAL_CAMERA_INFO_MAX_OUTLIERS 64

/* One point the calibration flagged as an outlier (as rigcal_calib_outlier_t). */
typedef struct {
    int32_t id;         /* the circle's id */
    int32_t view;       /* index of the view (0-based, in the order the views were given) */
    double residual_px; /* |projection - detection| at the solution, px */
} rigcal_camera_outlier_t;

/* What a camera file says besides the model itself. */
typedef struct {
    double avg_reprojection_error;          /* px RMS; NaN when unknown */
    double sigma[RIGCAL_CAMERA_MAX_PARAMS]; /* 1-sigma per intrinsic (camera.h order); NaN when
                                               unknown */
    int32_t n_views;                        /* views it was fitted from; 0 when unknown */
    char source[256];                       /* what it was made from; "" when unknown */
    char created[32];                       /* UTC, ISO 8601; save fills it when empty */
    /* Per view (rigcal_view_rms, rigcal_view_points): the RMS reprojection error of its inliers
     * (px) and its point count, for views 0 .. n_view_rms - 1 (n_view_rms <= n_views and
     * <= RIGCAL_CAMERA_INFO_MAX_VIEWS; 0: not recorded). */
    int32_t n_view_rms;
    double view_rms_px[RIGCAL_CAMERA_INFO_MAX_VIEWS];
    int32_t view_points[RIGCAL_CAMERA_INFO_MAX_VIEWS];
    /* Outliers (rigcal_outlier_count, rigcal_outliers: rows of id, view, residual): n_outliers
     * flagged in all (-1: not recorded), the first n_outliers_listed of them in `outliers`
     * (n_outliers_listed <= n_outliers and <= RIGCAL_CAMERA_INFO_MAX_OUTLIERS). */
    int32_t n_outliers;
    int32_t n_outliers_listed;
    rigcal_camera_outlier_t outliers[RIGCAL_CAMERA_INFO_MAX_OUTLIERS];
} rigcal_camera_info_t;

/* Unknown everything: NaNs, zeros, empty strings, n_outliers -1. */
RIGCAL_API void rigcal_camera_info_init(rigcal_camera_info_t *info);

/* Reads a camera from FileStorage YAML text (`length` bytes): `camera_matrix` (3x3, upper
 * triangular with K[2][2] = 1; K[0][1] is the skew), `distortion_coefficients` (0, 4, 5 or 8
 * values in OpenCV's order; 12 or 14 only if the thin-prism/tilt terms are all zero),
 * `image_width`/`image_height` (optional), and rigcal's `rigcal_model` (when present it decides
 * the model; otherwise 0 coefficients = pinhole, 4 or 5 = brown5, 8 = rational8). ROS-style
 * matrices (rows/cols/data without the !!opencv-matrix tag) are accepted. `info` and `error`
 * may be NULL; `info` receives the extras rigcal writes (rigcal_sigma, rigcal_views,
 * rigcal_view_rms, rigcal_view_points, rigcal_outlier_count, rigcal_outliers, rigcal_source,
 * rigcal_created), each checked: FORMAT for one of the wrong shape or size. Returns FORMAT (message
 * in `error`) for anything malformed, UNSUPPORTED for a model rigcal does not have, NOMEM. `camera`
 * is written only on success. */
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
 * INVAL for a camera failing rigcal_camera_check or an `info` whose counts are out of range
 * (n_view_rms or n_outliers_listed negative or above their maximum, n_outliers_listed above
 * n_outliers, n_view_rms above n_views), IO (message in `error`). */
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

/* ---- Rig files
 * ----------------------------------------------------------------------------------- A stereo rig:
 * two cameras of one image size and the pose of the right camera relative to the left (DESIGN.md:
 * X_r = R X_l + t, OpenCV's stereoCalibrate R, T; t in the target's units, mm), with the derived
 * matrices OpenCV's stereo functions produce, all row-major. */
#define RIGCAL_RIG_FILE_VERSION 1

typedef struct {
    rigcal_camera_t left, right; /* same width and height */
    double rt_right_left[6];
    double essential[9], fundamental[9];        /* E, F as rigcal_stereo_matrices */
    double r1[9], r2[9], p1[12], p2[12], q[16]; /* as rigcal_stereo_rectify */
    double rms_px;                              /* OpenCV's `rms`: reprojection RMS, px */
} rigcal_rig_t;

/* What a rig file says besides the rig. */
typedef struct {
    double sigma_left[RIGCAL_CAMERA_MAX_PARAMS]; /* NaN when unknown */
    double sigma_right[RIGCAL_CAMERA_MAX_PARAMS];
    double sigma_rt_right_left[6]; /* rotation vector (rad), t (mm); NaN when unknown */
    double rms_left_px, rms_right_px, epipolar_rms_px; /* NaN when unknown */
    int32_t n_pairs;                                   /* pairs it was fitted from; 0 unknown */
    char source[256];                                  /* what it was made from */
    char created[32];                                  /* UTC, ISO 8601; save fills it when empty */
} rigcal_rig_info_t;

/* Unknown everything: NaNs, zeros, empty strings. */
RIGCAL_API void rigcal_rig_info_init(rigcal_rig_info_t *info);

/* Fills the derived matrices of `rig` (E, F, R1 R2 P1 P2 Q with alpha -1) from its cameras and
 * rt_right_left. INVAL for bad cameras, DEGENERATE for a zero baseline. */
RIGCAL_API rigcal_status_t rigcal_rig_derive(rigcal_rig_t *rig);

/* Flags of rigcal_rig_file_parse. */
#define RIGCAL_RIG_PARSE_FOREIGN                                                                   \
    1u /* also accept files without rigcal_format_version (written by                              \
          OpenCV): read by their standard keys, no checksum */

/* Reads a rig from FileStorage YAML text (`length` bytes) with the keys K1 D1 K2 D2 R T E F R1
 * R2 P1 P2 Q image_width image_height rms and rigcal's extras. Without RIGCAL_RIG_PARSE_FOREIGN
 * the file must carry rigcal_format_version (UNSUPPORTED for a version other than
 * RIGCAL_RIG_FILE_VERSION) and a valid checksum line (FORMAT otherwise). Every key must be
 * present (`rms` may be absent: rms_px NaN; rigcal's files also need rigcal_model_left/right and
 * rigcal_rvec, the exact rotation vector, which must agree with R) and consistent, within 1e-6
 * relative: R, R1, R2 rotations, E = [T]x R, F = K2^-T E K1^-1 up to scale, R2 R R1^T = I, P1 P2
 * and Q of one focal length and baseline (OpenCV's formulas). FORMAT naming the key otherwise;
 * UNSUPPORTED for a lens model rigcal does not have. D1/D2 as in camera files. `info` and
 * `error` may be NULL; `rig` is written only on success. */
RIGCAL_API rigcal_status_t rigcal_rig_file_parse(rigcal_rig_t *rig, rigcal_rig_info_t *info,
                                                 rigcal_file_error_t *error, const char *text,
                                                 size_t length, uint32_t flags);

/* Reads a rig file rigcal wrote (at most 1 MiB): rigcal_rig_file_parse without FOREIGN, so a
 * half-written, truncated, edited or foreign file is refused. IO when it cannot be read. This is
 * the call firmware uses. */
RIGCAL_API rigcal_status_t rigcal_rig_load(rigcal_rig_t *rig, rigcal_rig_info_t *info,
                                           rigcal_file_error_t *error, const char *path);

/* Writes `rig` (and `info`, may be NULL) atomically (rigcal_file_write_atomic), sealed with the
 * checksum line. The derived matrices are written as they are in `rig` (call rigcal_rig_derive
 * first); `rms` is left out when rms_px is NaN. INVAL for a rig whose cameras fail
 * rigcal_camera_check or differ in size, and for one that rigcal_rig_load would refuse (e.g.
 * derived matrices missing or stale: message in `error`), before anything is written; IO. */
RIGCAL_API rigcal_status_t rigcal_rig_save(rigcal_file_error_t *error, const char *path,
                                           const rigcal_rig_t *rig, const rigcal_rig_info_t *info);

/* ---- Noticing a new rig file
 * ---------------------------------------------------------------------- For firmware that
 * triangulates while the daemon may rewrite the rig file: a watch remembers the file's identity
 * (device, inode, size, modification time) and, when polled between frames, loads a replaced file
 * with rigcal_rig_load. Polling is a stat() call; nothing runs in the background. A file that is
 * replaced by one that does not load is reported and the caller keeps its current rig. */
typedef struct rigcal_rig_watch rigcal_rig_watch_t;

/* Creates a watch on `path` (copied). The file need not exist yet. INVAL, NOMEM. */
RIGCAL_API rigcal_status_t rigcal_rig_watch_create(rigcal_rig_watch_t **watch, const char *path);

/* Frees a watch; NULL is allowed. */
RIGCAL_API void rigcal_rig_watch_destroy(rigcal_rig_watch_t *watch);

/* Checks the file. When it changed since the last successful load (or was never loaded) and
 * loads, `*rig` and `*info` (may be NULL) receive it, `*changed` = 1 and OK is returned. When it
 * is unchanged, `*changed` = 0 and OK. When it changed but does not load (or vanished), `*rig` is
 * untouched, `*changed` = 0 and the load's status is returned with its message in `error`; the
 * same file is not retried until it changes again. */
RIGCAL_API rigcal_status_t rigcal_rig_watch_poll(rigcal_rig_watch_t *watch, rigcal_rig_t *rig,
                                                 rigcal_rig_info_t *info, int *changed,
                                                 rigcal_file_error_t *error);

#ifdef __cplusplus
}
#endif

#endif
