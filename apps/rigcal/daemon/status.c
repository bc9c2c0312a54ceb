/* SPDX-License-Identifier: MIT */
/* The daemon's status line and status file. */
#include "status.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#include "rigcal/rigfile.h"

const char *daemon_state_name(daemon_state_t state)
{
    static const char *const names[] = {"starting",    "collecting", "calibrating", "watching",
                                        "camera-lost", "stopped",    "failed"};
    return (unsigned)state < sizeof names / sizeof names[0] ? names[state] : "unknown";
}

void daemon_status_init(daemon_status_t *s)
{
    memset(s, 0, sizeof *s);
    s->rig_rms_px = NAN;
    s->drift_px = NAN;
    s->reprojection_px = NAN;
    s->epipolar_px = NAN;
    s->drift_threshold_px = NAN;
    s->cpu_ms_per_pair = NAN;
}

/* Copies `in` without the characters that would break a key="value" field. */
static void quoted(char *out, size_t size, const char *in)
{
    size_t k = 0;
    for (; *in && k + 1 < size; in++)
        out[k++] = (*in == '"' || *in == '\n' || *in == '\r') ? '\'' : *in;
    out[k] = '\0';
}

void daemon_status_line(char *buf, size_t size, const daemon_status_t *s)
{
    char rig[48], drift[96], hint[100], err[260];
    if (s->have_rig)
        snprintf(rig, sizeof rig, "rms=%.3fpx", s->rig_rms_px);
    else
        snprintf(rig, sizeof rig, "none");
    if (isfinite(s->drift_px))
        snprintf(drift, sizeof drift,
                 "%.3fpx reprojection=%.3fpx epipolar=%.3fpx threshold=%.3fpx%s", s->drift_px,
                 s->reprojection_px, s->epipolar_px, s->drift_threshold_px,
                 s->drift_flagged ? " DRIFT" : "");
    else
        snprintf(drift, sizeof drift, "-");
    quoted(hint, sizeof hint, s->hint);
    quoted(err, sizeof err, s->last_error);
    snprintf(buf, size,
             "state=%s pairs=%llu seen=%llu still=%llu kept=%zu/%zu cover_left=%.0f%% "
             "cover_right=%.0f%% rig=%s written=%llu drift=%s checks=%llu write_failures=%llu "
             "cpu_ms_per_pair=%.1f hint=\"%s\" error=\"%s\"",
             daemon_state_name(s->state), (unsigned long long)s->pairs, (unsigned long long)s->seen,
             (unsigned long long)s->still, s->kept, s->wanted, 100.0 * s->coverage[0],
             100.0 * s->coverage[1], rig, (unsigned long long)s->rigs_written, drift,
             (unsigned long long)s->drift_checks, (unsigned long long)s->write_failures,
             isfinite(s->cpu_ms_per_pair) ? s->cpu_ms_per_pair : 0.0, hint, err);
}

rigcal_status_t daemon_status_write(const char *path, const daemon_status_t *s, char *msg,
                                    size_t msg_size)
{
    char line[1024];
    daemon_status_line(line, sizeof line - 1, s);
    size_t n = strlen(line);
    line[n++] = '\n';
    return rigcal_file_write_atomic(path, line, n, msg, msg_size);
}
