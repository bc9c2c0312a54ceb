/* SPDX-License-Identifier: MIT */
/* Drift: how well live views of the target agree with the current rig. */
#ifndef RIGCAL_DAEMON_DRIFT_H
#define RIGCAL_DAEMON_DRIFT_H

#include <stddef.h>
#include <stdint.h>

#include "rigcal/calib.h"
#include "rigcal/camera.h"
#include "rigcal/status.h"

/* One view measured against a rig: the target pose fitted to both cameras' points at once with
 * the rig held fixed (Gauss-Newton from the left camera's own pose), the RMS reprojection error
 * of that fit over both cameras, and the RMS distance of the right points to the epipolar lines
 * of the left ones (undistorted, in right-camera pixels). A rig knocked out of alignment shows in
 * both: an error of the relative rotation moves the right image against the left. */
typedef struct {
    double reprojection_rms_px;
    double epipolar_rms_px;
    size_t n_common;
} daemon_view_check_t;

/* INVAL for bad arguments, DEGENERATE for fewer than 6 common circles or no pose, NOCONVERGE. */
rigcal_status_t daemon_view_check(daemon_view_check_t *out, const rigcal_camera_t *left,
                                  const rigcal_camera_t *right, const double rt_right_left[6],
                                  const rigcal_calib_point_t *lp, size_t nl,
                                  const rigcal_calib_point_t *rp, size_t nr);

#define DAEMON_DRIFT_WINDOW_MAX 64

/* The drift monitor. The drift figure is the larger of two medians over the last `window`
 * checks: of the joint-fit reprojection RMS and of the epipolar RMS. Each sees what the other
 * misses: a rotation about the vertical axis keeps points on their epipolar lines but cannot be
 * fitted by one pose; a roll about the optical axis is largely absorbed by the pose but moves
 * points off their epipolar lines. The rig is flagged when the figure exceeds `threshold_px`. */
typedef struct {
    size_t window;
    double threshold_px;
    double reproj[DAEMON_DRIFT_WINDOW_MAX], epi[DAEMON_DRIFT_WINDOW_MAX];
    size_t n, next;
    uint64_t checks;     /* views checked since the rig was set */
    int flagged;         /* the median crossed the threshold */
    int64_t first_ns;    /* time of the first checked view since the rig was set */
    int64_t flagged_ns;  /* time of the view that flagged it */
    uint64_t flagged_at; /* checks when it was flagged */
} daemon_drift_t;

void daemon_drift_init(daemon_drift_t *d, size_t window, double threshold_px);

/* Starts over (a new rig). */
void daemon_drift_reset(daemon_drift_t *d);

/* Adds one check. Returns nonzero when this check flags the drift (once, until reset). */
int daemon_drift_add(daemon_drift_t *d, const daemon_view_check_t *check, int64_t timestamp_ns);

/* Medians over the window, and the drift figure (their maximum); NaN when empty. */
double daemon_drift_reprojection(const daemon_drift_t *d);
double daemon_drift_epipolar(const daemon_drift_t *d);
double daemon_drift_figure(const daemon_drift_t *d);

#endif
