/* SPDX-License-Identifier: MIT */
/* Recordings of frames: the replay source that reads them and the recorder that writes them. */
#ifndef RIGCAL_RECORDING_H
#define RIGCAL_RECORDING_H

#include <stdint.h>

#include "rigcal/capture.h"
#include "rigcal/export.h"
#include "rigcal/status.h"

#ifdef __cplusplus
extern "C" {
#endif

/* A recording is a folder holding `frames.csv` and the frame files it names:
 *
 *   camera,sequence,timestamp_ns,file
 *   0,0,1000000000,cam0_0000000000.pgm
 *   1,0,1000000310,cam1_0000000000.pgm
 *
 * camera: 0 left, 1 right (any index 0..15); sequence: the device's frame counter, strictly
 * increasing per camera (gaps are dropped frames); timestamp_ns: CLOCK_MONOTONIC of the device
 * that recorded it, non-decreasing per camera; file: a path relative to the folder, without
 * "..", commas or a leading '/'. Frame files are binary PGM (P5): maxval 255 for 8-bit frames,
 * 2^bits - 1 for 9..16-bit ones (big-endian samples, as netpbm specifies). Lines end in '\n'
 * ('\r\n' is accepted). Every camera's frames have one size and depth. */

/* Replay settings. Fill with rigcal_replay_params_init, then change what you need. */
typedef struct {
    int32_t camera;    /* which camera of the recording this source plays; default 0 */
    int paced;         /* 0 (default): frames as fast as asked; 1: at the recorded pace, the
                        * first frame at start and the others after their recorded offsets */
    double drop_rate;  /* 0..1: chance that a frame is dropped, as a device would; default 0 */
    int64_t jitter_ns; /* >= 0: each timestamp moves by a uniform offset in
                        * [-jitter_ns, +jitter_ns]; default 0 */
    uint64_t seed;     /* drops and jitter are a function of (seed, camera, sequence) only,
                        * so a replay repeats exactly whatever the timing; default 1 */
    rigcal_capture_ts_source_t ts_source; /* what the recorded timestamps mark; default UNKNOWN */
    rigcal_log_t log;                     /* where details of bad input go; default none */
    /* Frame files in another format than PGM (names not ending in ".pgm", e.g. PNG to keep a
     * bundled recording small): drivers link no image library, so the application decodes them.
     * Called with the frame file's path; on OK `*out` holds a new image from rigcal_image_alloc
     * (the replay checks it against the stream's size and depth, copies it and frees it);
     * otherwise a status with the reason in `why`. NULL (default): every file is read as PGM. */
    rigcal_status_t (*decode)(void *user, const char *path, rigcal_image_t *out, char *why,
                              size_t why_size);
    void *decode_user;
} rigcal_replay_params_t;

/* Fills `params` with the defaults above. NULL is ignored. */
RIGCAL_API void rigcal_replay_params_init(rigcal_replay_params_t *params);

/* Creates a CLOSED source replaying one camera of the recording in `folder` (copied). `params`
 * NULL means the defaults. Nothing is read until probe or open.
 *
 * open reads frames.csv: FORMAT if its header line is wrong, NOTFOUND if the folder, the file or
 * any frame of the camera is missing. Problems with single lines do not fail open; they are
 * reported in stream order by dequeue, which skips them and goes on:
 *   FORMAT    a malformed line, a sequence number that repeats or goes back, a timestamp that
 *             goes back, a frame file that is not a PGM of the stream's size and depth
 *   NOTFOUND  a frame file that does not exist
 *   IO        a frame file that cannot be read
 * rigcal_source_error names the file and line ("rec/frames.csv:12: duplicate sequence 41").
 * Frames that never arrive (recorded gaps, injected drops, skipped bad frames) are counted in
 * the next frame's dropped_before. At the end of the recording dequeue returns NODEV.
 *
 * The configuration is the recording's: try_config/configure report ADJUSTED when asked for
 * anything else (zero fields are filled in without counting as a change). Frames are GREY8 views
 * for 8-bit recordings and GREY16 (pixfmt Y10, Y12 or Y16 by bit depth) otherwise; their pixels
 * are the file's, bit for bit. Timestamps are the recorded ones (plus jitter), not rebased.
 * Returns INVAL for a NULL out or folder, or params out of range; NOMEM. */
RIGCAL_API rigcal_status_t rigcal_replay_source_create(rigcal_source_t **out, const char *folder,
                                                       const rigcal_replay_params_t *params);

/* Writes live frames as a recording that a crash cannot corrupt: each frame file is written to
 * a temporary name, fsynced and renamed into place before its line is appended to frames.csv
 * with a single write(), and every line is fsynced, so after a crash (of the process or, with
 * `durable`, of the machine) frames.csv is a valid recording of a prefix; at worst its last
 * line is torn, which replay reports and skips. */
typedef struct rigcal_recorder rigcal_recorder_t;

typedef struct {
    int durable;      /* 1 (default): fsync every frame file, frames.csv line and the folder,
                       * so a crash leaves a valid prefix. 0: leave it to the kernel (a power
                       * loss may then lose or tear recent frames; a process crash cannot). */
    rigcal_log_t log; /* default none */
} rigcal_recorder_params_t;

/* Fills `params` with the defaults. NULL is ignored. */
RIGCAL_API void rigcal_recorder_params_init(rigcal_recorder_params_t *params);

/* Creates `folder` if needed (its parent must exist) and starts frames.csv in it. `params` NULL
 * means the defaults. Returns INVAL for NULL arguments, STATE if the folder already holds a
 * frames.csv (a recording is never overwritten), IO, NOMEM. */
RIGCAL_API rigcal_status_t rigcal_recorder_create(rigcal_recorder_t **out, const char *folder,
                                                  const rigcal_recorder_params_t *params);

/* Appends one frame (e.g. straight from rigcal_source_dequeue, before requeue). The file is
 * named from camera and sequence. Returns INVAL for a frame with an inconsistent image, a camera
 * outside 0..15, a GREY16 image of fewer than 9 bits or with a sample above 2^bits - 1, or a
 * sequence that does not increase for its camera (nothing is written then); IO when writing or
 * syncing fails (the recording stays a valid prefix; after a failed frames.csv write every later
 * write returns IO). */
RIGCAL_API rigcal_status_t rigcal_recorder_write(rigcal_recorder_t *recorder,
                                                 const rigcal_frame_t *frame);

/* Number of frames written so far. */
RIGCAL_API uint64_t rigcal_recorder_frames(const rigcal_recorder_t *recorder);

/* Closes the recording; everything written is already durable. NULL is accepted. */
RIGCAL_API void rigcal_recorder_destroy(rigcal_recorder_t *recorder);

#ifdef __cplusplus
}
#endif

#endif
