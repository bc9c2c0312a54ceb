/* SPDX-License-Identifier: MIT */
/* Which views of the target to keep: stillness, image coverage, tilt and distance bins, and the
 * hint of what is still missing. */
#ifndef RIGCAL_DAEMON_VIEWS_H
#define RIGCAL_DAEMON_VIEWS_H

#include <stddef.h>
#include <stdint.h>

#include "rigcal/calib.h"
#include "rigcal/camera.h"
#include "rigcal/image.h"
#include "rigcal/status.h"

/* The coverage grid of each camera's image and the pose bins. */
#define DAEMON_GRID_COLS 8
#define DAEMON_GRID_ROWS 6

/* Tilt bins: frontal, then left/right/up/down at a moderate and at a strong tilt. A tilt "left"
 * turns the target about its vertical axis so that its left edge moves away from the camera;
 * "up": the top edge moves away. Views between frontal and moderate fall in no tilt bin. */
typedef enum {
    DAEMON_TILT_NONE = -1,
    DAEMON_TILT_FRONTAL = 0,
    DAEMON_TILT_LEFT,
    DAEMON_TILT_RIGHT,
    DAEMON_TILT_UP,
    DAEMON_TILT_DOWN,
    DAEMON_TILT_LEFT_STRONG,
    DAEMON_TILT_RIGHT_STRONG,
    DAEMON_TILT_UP_STRONG,
    DAEMON_TILT_DOWN_STRONG,
    DAEMON_TILT_BINS
} daemon_tilt_t;

/* Distance bins, by the target's apparent size (diagonal of its points' bounding box over the
 * image diagonal): far < 0.3 <= middle < 0.45 <= close. */
typedef enum {
    DAEMON_SIZE_FAR = 0,
    DAEMON_SIZE_MIDDLE,
    DAEMON_SIZE_CLOSE,
    DAEMON_SIZE_BINS
} daemon_size_t;

typedef struct {
    double still_px;       /* a view is still when no circle moved more than this since the
                              previous pair, in either camera; default 1.0 */
    size_t min_points;     /* circles both cameras must share; default 8 */
    size_t wanted;         /* views wanted (progress "kept/wanted"); default 10 */
    size_t min_views;      /* views before the set can suffice; default 10 */
    size_t max_views;      /* views after which the set suffices whatever is missing; default 20 */
    double min_coverage;   /* fraction of each camera's grid cells the set must cover; 0.5 */
    size_t min_new_cells;  /* cells a view must add (in either camera) to be kept for coverage
                              alone; default 2 */
    double min_change_px;  /* a view closer than this (RMS over common circles, left camera) to a
                              kept one is redundant; default 15 */
    double focal_guess_px; /* focal length for the pose bins before the lens is known;
                              default: the image width */
    int keep_all;          /* nonzero: keep every view seen in both cameras (for comparison) */
} daemon_views_params_t;

void daemon_views_params_init(daemon_views_params_t *p);

/* One side of a pair as detected: identified circles (id, target mm, uv px). */
typedef struct {
    const rigcal_calib_point_t *points;
    size_t n;
} daemon_side_t;

/* A kept view: both sides' points (owned), its bins and when it was seen, and (after
 * daemon_views_keep_crops) the pixels around the target in each image, so the view can be
 * detected again once a lens model is known. */
typedef struct {
    rigcal_calib_point_t *left, *right;
    size_t n_left, n_right;
    int tilt, size;
    int64_t timestamp_ns;
    rigcal_image_t crop[2];       /* owned; zeroed when not kept */
    int32_t crop_x[2], crop_y[2]; /* the crops' top-left pixel in the full image */
} daemon_view_t;

typedef enum {
    DAEMON_OFFER_NOT_SEEN = 0, /* fewer than min_points circles shared by the two cameras */
    DAEMON_OFFER_MOVING,       /* the target moved since the previous pair (or no previous) */
    DAEMON_OFFER_REDUNDANT,    /* still, but adds nothing the kept views lack */
    DAEMON_OFFER_KEPT,         /* kept */
    DAEMON_OFFER_FULL,         /* the set already has max_views */
} daemon_offer_t;

const char *daemon_offer_name(daemon_offer_t offer);

typedef struct {
    daemon_views_params_t params;
    int32_t width, height;
    uint8_t cover[2][DAEMON_GRID_ROWS][DAEMON_GRID_COLS];
    int pose_seen[DAEMON_TILT_BINS][DAEMON_SIZE_BINS];
    int tilt_seen[DAEMON_TILT_BINS], size_seen[DAEMON_SIZE_BINS];
    daemon_view_t *views;
    size_t n, cap;
    rigcal_camera_t guess; /* the lens used for the pose bins */
    int guess_from_views;  /* nonzero: `guess` came from Zhang's closed form over kept views */
    /* The previous pair, for the stillness check. */
    rigcal_calib_point_t *prev[2];
    size_t n_prev[2], prev_cap[2];
    int have_prev;
    double last_motion_px; /* largest motion between the last two pairs; NaN if unknown */
} daemon_views_t;

/* Starts an empty set for images of width x height. INVAL, NOMEM never (no allocation yet). */
rigcal_status_t daemon_views_init(daemon_views_t *v, const daemon_views_params_t *params,
                                  int32_t width, int32_t height);

/* Forgets the kept views and the coverage (a fresh collection) but keeps the lens guess. */
void daemon_views_reset(daemon_views_t *v);

void daemon_views_free(daemon_views_t *v);

/* Offers one pair's detections. `tilt`/`size` (may be NULL) receive its bins. NOMEM. */
rigcal_status_t daemon_views_offer(daemon_views_t *v, daemon_offer_t *verdict, int *tilt, int *size,
                                   daemon_side_t left, daemon_side_t right, int64_t timestamp_ns);

/* Keeps the pixels of the last kept view's two images around its target (the circles' bounding
 * box grown by a quarter of its size and 16 px, clipped to the image). NOMEM (the view stays,
 * without crops). */
rigcal_status_t daemon_views_keep_crops(daemon_views_t *v, const rigcal_image_t *left,
                                        const rigcal_image_t *right);

/* Only follows the target for the stillness check (while a rig is watched). NOMEM. */
rigcal_status_t daemon_views_track(daemon_views_t *v, daemon_side_t left, daemon_side_t right);

/* Nonzero when the common circles of both cameras number at least min_points. */
int daemon_views_seen(const daemon_views_t *v, daemon_side_t left, daemon_side_t right);

/* Nonzero when the pair just offered was still (for the drift check, which uses only still
 * views). */
int daemon_views_last_still(const daemon_views_t *v);

typedef struct {
    size_t kept, wanted;
    double coverage[2]; /* fraction of grid cells covered, per camera */
    int sufficient;     /* the set suffices: calibrate */
    char hint[96];      /* what is missing, for a person ("tilt the target left"); "" if nothing */
} daemon_progress_t;

void daemon_views_progress(const daemon_views_t *v, daemon_progress_t *p);

/* The bins of one view's left points seen through `camera` (the pose from rigcal_calib_pose).
 * Returns OK or the pose's status. */
rigcal_status_t daemon_views_bins(int *tilt, int *size, const rigcal_camera_t *camera,
                                  const rigcal_calib_point_t *points, size_t n);

#endif
