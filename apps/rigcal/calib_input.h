/* SPDX-License-Identifier: MIT */
/* Calibration input shared by rigcal calibrate and rigcal validate: views read from saved
 * detections or detected in images, the fit, and the re-detection with the fitted lens. */
#ifndef RIGCAL_CALIB_INPUT_H
#define RIGCAL_CALIB_INPUT_H

#include <getopt.h>
#include <stddef.h>
#include <stdint.h>

#include "rigcal/calib.h"
#include "rigcal/detect.h"
#include "rigcal/image.h"
#include "rigcal/target.h"

/* One view: its source name and its correspondences (owned). */
typedef struct {
    char *name;
    rigcal_calib_point_t *points;
    size_t n_points;
    int32_t width, height;
} view_t;

typedef struct {
    view_t *v;
    size_t n, cap;
} views_t;

typedef struct {
    rigcal_image_t *images;
    char **names;
    size_t n;
} images_t;

/* rigcal_detect into `*pts` (room for `*cap` points), grown with realloc to what the image needs.
 * Returns rigcal_detect's status, or NOMEM when growing fails (`*pts` stays valid). */
rigcal_status_t calib_detect_growing(rigcal_detect_point_t **pts, size_t *cap,
                                     rigcal_detect_result_t *res, rigcal_detector_t *det,
                                     const rigcal_image_t *image, const rigcal_camera_t *camera);

/* Frees the views' names and points and empties `vs`. */
void calib_views_free(views_t *vs);

/* Reads `rigcal detect --json` lines from `path` into `vs`; views with fewer than `min_points`
 * circles are skipped (said on stderr, counted in *skipped). Returns 0, or a CLI exit code after
 * printing why ("rigcal CMD: ..."). */
int calib_read_detections(views_t *vs, size_t *skipped, const char *cmd, const char *path,
                          const rigcal_target_t *target, size_t min_points);

/* Reads `n` image files into `im` (names borrowed) and creates a detector for `target` (logging
 * to stderr when `verbose`). Returns 0 or a CLI exit code after printing why. */
int calib_read_images(images_t *im, rigcal_detector_t **det, const char *cmd, char **names,
                      size_t n, const rigcal_target_t *target, int verbose);

/* Frees what calib_read_images made. */
void calib_images_free(images_t *im);

/* Detects in every image (with `camera` when not NULL) into `vs` (a progress line on a
 * terminal; views with fewer than `min_points` circles skipped and counted). Returns 0 or a CLI
 * exit code after printing why. */
int calib_detect_all(views_t *vs, size_t *skipped, const char *cmd, const images_t *im,
                     rigcal_detector_t *det, const rigcal_camera_t *camera, size_t min_points,
                     int round);

/* rigcal_calibrate over `vs`: *vr receives a new array of per-view results (free it). Returns
 * the status; the outputs are written on OK. */
rigcal_status_t calib_solve(rigcal_calib_result_t *res, rigcal_calib_view_result_t **vr,
                            rigcal_calib_outlier_t *out, size_t out_cap,
                            const rigcal_calib_params_t *prm, const views_t *vs);

/* calib_solve, then, with images (det not NULL), up to `rounds` re-detections with the fitted
 * lens (rigcal_detect given the camera: identification through the lens, so views the distortion
 * hid from the first round are found, and the true centres corrected in undistorted
 * coordinates) each refitted from the previous camera, until no view is added and the RMS
 * changes by less than 0.1 %. `vs`, `*vr` and `*skipped` are replaced by the last round's. A
 * round whose detection or fit fails keeps the previous one (said on stderr). Returns the first
 * fit's status. */
rigcal_status_t calib_fit(rigcal_calib_result_t *res, rigcal_calib_view_result_t **vr,
                          rigcal_calib_outlier_t *out, size_t out_cap,
                          const rigcal_calib_params_t *prm, views_t *vs, size_t *skipped,
                          const char *cmd, const images_t *im, const rigcal_target_t *target,
                          rigcal_detector_t *det, size_t min_points, int rounds);

/* ---- Options shared by the commands that fit a camera ----------------------------------------
 * The help text of the input, model and fit options, and their getopt entries. */
#define CALIB_HELP_OPTIONS                                                                         \
    "input:\n"                                                                                     \
    "  --target SPEC        a built-in name (cumcm2008), a grid spec\n"                            \
    "                       (grid|agrid|hex:ROWSxCOLS:PITCH:RADIUS) or a target file\n"            \
    "  --detections FILE    saved detections instead of images: the JSON lines that\n"             \
    "                       'rigcal detect --json' prints (one object per image)\n"                \
    "  --min-points N       skip views with fewer identified circles (default 6, or all\n"         \
    "                       the target's circles when it has fewer)\n"                             \
    "\n"                                                                                           \
    "model:\n"                                                                                     \
    "  --model NAME         pinhole, brown5 (default) or rational8\n"                              \
    "  --focal PX           known focal length: fx = fy = PX, fixed (single-view mode)\n"          \
    "  --principal U,V      principal point to start from (or keep, with --fix principal)\n"       \
    "  --fix LIST           fix parameters: fx fy cx cy skew k1 k2 p1 p2 k3 k4 k5 k6,\n"           \
    "                       focal, principal (comma-separated; skew is fixed at 0 by default)\n"   \
    "  --free LIST          free parameters fixed by default (e.g. --free skew)\n"                 \
    "  --equal-aspect       fit fx = fy as one parameter\n"                                        \
    "\n"                                                                                           \
    "fit:\n"                                                                                       \
    "  --loss NAME          huber (default), cauchy or squared\n"                                  \
    "  --loss-scale PX      the robust loss's scale (default 1)\n"                                 \
    "  --global NAME        the global stage's NLopt algorithm: crs2 (default), direct-l,\n"       \
    "                       isres, mlsl-lds, or none\n"                                            \
    "  --outlier-sigmas K   flag residuals above K robust sigmas (default 5; 0 keeps all)\n"       \
    "  --rounds N           re-detections with the fitted lens (images only; default 3)\n"         \
    "\n"

enum {
    CALIB_OPT_TARGET = 256,
    CALIB_OPT_DETECTIONS,
    CALIB_OPT_MIN_POINTS,
    CALIB_OPT_MODEL,
    CALIB_OPT_FOCAL,
    CALIB_OPT_PRINCIPAL,
    CALIB_OPT_FIX,
    CALIB_OPT_FREE,
    CALIB_OPT_EQUAL_ASPECT,
    CALIB_OPT_LOSS,
    CALIB_OPT_LOSS_SCALE,
    CALIB_OPT_GLOBAL,
    CALIB_OPT_OUTLIER_SIGMAS,
    CALIB_OPT_ROUNDS,
    CALIB_OPT_END_ /* a command's own options start here */
};

#define CALIB_LONGOPTS                                                                             \
    {"target", required_argument, NULL, CALIB_OPT_TARGET},                                         \
        {"detections", required_argument, NULL, CALIB_OPT_DETECTIONS},                             \
        {"min-points", required_argument, NULL, CALIB_OPT_MIN_POINTS},                             \
        {"model", required_argument, NULL, CALIB_OPT_MODEL},                                       \
        {"focal", required_argument, NULL, CALIB_OPT_FOCAL},                                       \
        {"principal", required_argument, NULL, CALIB_OPT_PRINCIPAL},                               \
        {"fix", required_argument, NULL, CALIB_OPT_FIX},                                           \
        {"free", required_argument, NULL, CALIB_OPT_FREE},                                         \
        {"equal-aspect", no_argument, NULL, CALIB_OPT_EQUAL_ASPECT},                               \
        {"loss", required_argument, NULL, CALIB_OPT_LOSS},                                         \
        {"loss-scale", required_argument, NULL, CALIB_OPT_LOSS_SCALE},                             \
        {"global", required_argument, NULL, CALIB_OPT_GLOBAL},                                     \
        {"outlier-sigmas", required_argument, NULL, CALIB_OPT_OUTLIER_SIGMAS},                     \
    {                                                                                              \
        "rounds", required_argument, NULL, CALIB_OPT_ROUNDS                                        \
    }

typedef struct {
    const char *target_spec, *detections;
    int min_points, rounds, verbose, equal_aspect;
    double focal, principal[2]; /* NaN when not given */
    uint32_t fix, free_mask;    /* --fix and --free as given */
    rigcal_calib_params_t prm;  /* the fit's parameters; final after calib_input_load */
} calib_options_t;

/* Defaults: no target, rounds 3, min_points 0 (automatic), rigcal_calib_params_init. */
void calib_options_init(calib_options_t *o);

/* Handles option `c` (a CALIB_OPT_*) with argument `arg`. Returns 0, or CLI_EXIT_USAGE after
 * printing why (also for an option that is not one of these). */
int calib_options_parse(calib_options_t *o, int c, const char *arg, const char *cmd);

/* What a fit reads: the target, the views (and the images and detector they came from). */
typedef struct {
    rigcal_target_t *target;
    views_t vs;
    images_t im;
    rigcal_detector_t *det; /* NULL for saved detections */
    size_t skipped;         /* views skipped for too few circles */
    size_t min_points;
    rigcal_camera_t initial; /* o->prm.initial points here when --focal/--principal gave one */
} calib_input_t;

/* Checks the options (a target, images or --detections but not both), completes o->prm (fixed
 * parameters from --fix/--free/--focal, the initial camera), loads the target and reads or
 * detects the views. On failure everything is freed and the CLI exit code returned after
 * printing why; 0 on success (free `in` with calib_input_free). */
int calib_input_load(calib_input_t *in, calib_options_t *o, const char *cmd, char **images,
                     int n_images);

void calib_input_free(calib_input_t *in);

#endif
