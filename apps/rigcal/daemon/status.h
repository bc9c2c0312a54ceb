/* SPDX-License-Identifier: MIT */
/* What the daemon is doing, as one line a supervisor can read (status file, stderr, SIGUSR1). */
#ifndef RIGCAL_DAEMON_STATUS_H
#define RIGCAL_DAEMON_STATUS_H

#include <stddef.h>
#include <stdint.h>

#include "rigcal/status.h"

typedef enum {
    DAEMON_STATE_STARTING = 0,
    DAEMON_STATE_COLLECTING,  /* keeping views until the set suffices */
    DAEMON_STATE_CALIBRATING, /* fitting the rig */
    DAEMON_STATE_WATCHING,    /* a rig is in place: checking live views against it */
    DAEMON_STATE_CAMERA_LOST, /* a camera is gone; trying to open it again */
    DAEMON_STATE_STOPPED,     /* finished (signal or end of recording) */
    DAEMON_STATE_FAILED,      /* stopped on an error */
} daemon_state_t;

const char *daemon_state_name(daemon_state_t state);

typedef struct {
    daemon_state_t state;
    uint64_t pairs;      /* frame pairs processed */
    uint64_t seen;       /* pairs with the target in both cameras */
    uint64_t still;      /* of which still */
    size_t kept, wanted; /* views kept / wanted */
    double coverage[2];  /* per camera, fraction */
    char hint[96];       /* what view is missing */
    int have_rig;        /* a rig is in place */
    double rig_rms_px;   /* its reprojection RMS */
    uint64_t rigs_written;
    double drift_px;        /* drift figure (daemon_drift_figure); NaN: no live view yet */
    double reprojection_px; /* median joint reprojection RMS of the latest live views */
    double epipolar_px;     /* median epipolar RMS of the same */
    double drift_threshold_px;
    int drift_flagged;
    uint64_t drift_checks;
    uint64_t write_failures;
    char last_error[256];   /* the latest problem, "" if none */
    double cpu_ms_per_pair; /* thread CPU time per pair, mean */
} daemon_status_t;

void daemon_status_init(daemon_status_t *s);

/* One line of key=value fields (no newline), e.g.
 *   state=collecting pairs=120 seen=80 still=41 kept=7/12 cover_left=54% cover_right=50%
 *   rig=none drift=- hint="tilt the target left" */
void daemon_status_line(char *buf, size_t size, const daemon_status_t *s);

/* Writes the line (with a newline) to `path` atomically. IO with the reason in msg. */
rigcal_status_t daemon_status_write(const char *path, const daemon_status_t *s, char *msg,
                                    size_t msg_size);

#endif
