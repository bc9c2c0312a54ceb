/* SPDX-License-Identifier: MIT */
/* The daemon's loop: capture, detect, keep views, calibrate, write the rig file, watch for drift.
 */
#ifndef RIGCAL_DAEMON_DAEMON_H
#define RIGCAL_DAEMON_DAEMON_H

#include <signal.h>
#include <stddef.h>

#include "capture.h"
#include "rigcal/camera.h"
#include "rigcal/status.h"
#include "views.h"

/* Exit codes of `rigcal run` (documented in its --help). */
enum {
    DAEMON_EXIT_OK = 0,      /* stopped cleanly with a rig in place (written or loaded) */
    DAEMON_EXIT_NO_RIG = 1,  /* stopped cleanly but no rig: target never shown, too few views */
    DAEMON_EXIT_USAGE = 2,   /* bad command line */
    DAEMON_EXIT_INPUT = 3,   /* target, recording, camera or truth file missing or malformed */
    DAEMON_EXIT_FAILURE = 4, /* calibration failed, or the rig file could not be written */
    DAEMON_EXIT_CAMERA = 5,  /* a camera was lost and did not come back in time */
};

typedef struct {
    const char *target_spec;
    const char *out;         /* the rig file */
    const char *status_file; /* NULL: none */
    const char *truth;       /* NULL: RECORDING/truth.json when replaying and present */
    daemon_capture_params_t capture;
    daemon_views_params_t views;
    rigcal_model_t model;
    int fresh;                 /* calibrate anew even when `out` holds a rig that loads */
    int once;                  /* stop once a rig is written (no watching) */
    double drift_threshold_px; /* drift figure above which the rig is flagged */
    size_t drift_window;       /* views in the drift median */
    int recalibrate_on_drift;  /* flagged drift starts a fresh collection */
    double reconnect_s;        /* give up on a lost camera after this long; <= 0: never */
    int redetect;              /* rounds of detecting the kept views again with the fitted
                                  lenses and refitting (0: none; never with views.keep_all) */
    rigcal_log_level_t log_level;
    /* Set by the signal handlers (cmd_run.c); read and cleared by the loop. */
    volatile sig_atomic_t *stop, *recalibrate, *dump;
} daemon_options_t;

void daemon_options_init(daemon_options_t *o);

/* Runs until stopped (signal, end of recording, --once, or a fatal error); prints progress and
 * log lines to stderr, the summary to stdout. Returns a DAEMON_EXIT_* code. */
int daemon_run(const daemon_options_t *o);

#endif
