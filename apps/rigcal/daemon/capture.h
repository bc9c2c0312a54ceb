/* SPDX-License-Identifier: MIT */
/* The daemon's cameras: two V4L2 nodes or a replayed recording, paired by rigcal_sync. */
#ifndef RIGCAL_DAEMON_CAPTURE_H
#define RIGCAL_DAEMON_CAPTURE_H

#include <stddef.h>
#include <stdint.h>

#include "rigcal/image.h"
#include "rigcal/status.h"

typedef struct {
    const char *left_device, *right_device; /* V4L2 capture nodes, or NULL */
    const char *replay;                     /* a recording folder, or NULL */
    int paced;                              /* replay at the recorded pace */
    int32_t width, height;                  /* V4L2: size to ask for; 0: the current one */
    int by_sequence;                        /* pair by sequence number, not by timestamp */
    int64_t tolerance_ns;                   /* timestamp pairing tolerance */
    int64_t offset_ns;                      /* t_right - t_left of a true pair */
    rigcal_log_t log;
} daemon_capture_params_t;

void daemon_capture_params_init(daemon_capture_params_t *p);

typedef struct daemon_capture daemon_capture_t;

/* One synchronised pair: views valid until daemon_capture_release. */
typedef struct {
    rigcal_image_t left, right;
    int64_t timestamp_ns; /* the left frame's */
    uint64_t sequence;    /* the left frame's */
    uint32_t dropped;     /* frames either side lost before this pair */
} daemon_pair_t;

/* Creates, opens, configures and starts both sources and the pairer. On failure `msg` says which
 * camera and why: NOTFOUND/NODEV (no such device or recording), FORMAT, UNSUPPORTED (V4L2 not
 * built), IO, NOMEM, INVAL (the two cameras deliver different sizes). */
rigcal_status_t daemon_capture_open(daemon_capture_t **out, const daemon_capture_params_t *p,
                                    char *msg, size_t msg_size);

/* The next pair, waiting up to timeout_ms. OK; TIMEOUT; NODEV (a camera is gone, or the
 * recording ended: daemon_capture_ended says which); other statuses for a frame that could not
 * be delivered (msg names it; the stream goes on). */
rigcal_status_t daemon_capture_next(daemon_capture_t *c, daemon_pair_t *pair, int timeout_ms,
                                    char *msg, size_t msg_size);

/* Gives the last pair back to the sources. */
void daemon_capture_release(daemon_capture_t *c, const daemon_pair_t *pair);

/* Nonzero when the source is a recording that has played to its end. */
int daemon_capture_ended(const daemon_capture_t *c);

/* The image size both cameras deliver. */
void daemon_capture_size(const daemon_capture_t *c, int32_t *width, int32_t *height);

/* Nonzero for a replayed recording. */
int daemon_capture_is_replay(const daemon_capture_t *c);

/* After NODEV from cameras: closes everything and tries to open and start both again (the one
 * that was lost first: the other is not restarted while it cannot be opened). OK when
 * both are back; otherwise the status of the one that is not (try again later). */
rigcal_status_t daemon_capture_reopen(daemon_capture_t *c, char *msg, size_t msg_size);

/* Pairs delivered, and frames that found no partner. */
void daemon_capture_counts(const daemon_capture_t *c, uint64_t *pairs, uint64_t *unpaired,
                           uint64_t *dropped);

void daemon_capture_destroy(daemon_capture_t *c);

/* The replay decode hook for frame files that are not PGM (PNG, JPEG) through apps/imageio. */
rigcal_status_t daemon_decode_frame(void *user, const char *path, rigcal_image_t *out, char *why,
                                    size_t why_size);

#endif
