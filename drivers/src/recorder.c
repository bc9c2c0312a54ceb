/* SPDX-License-Identifier: MIT */
/* The recorder: live frames to a recording folder that stays valid whenever the process dies. */
#include "rigcal/recording.h"

#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "pgm.h"

#define MAX_CAMERAS 16

struct rigcal_recorder {
    char *folder;
    int dir_fd;
    int csv_fd;
    rigcal_log_t log;
    int durable;
    uint64_t frames;
    int broken; /* a line may be half written: appending more would merge two lines */
    int have_last[MAX_CAMERAS];
    uint64_t last_sequence[MAX_CAMERAS];
};

void rigcal_recorder_params_init(rigcal_recorder_params_t *params)
{
    if (!params)
        return;
    memset(params, 0, sizeof *params);
    params->durable = 1;
}

/* fsync when the recording is to survive power loss; a no-op otherwise. */
static int sync_fd(const rigcal_recorder_t *r, int fd)
{
    return r->durable ? fsync(fd) : 0;
}

static int write_all(int fd, const char *buf, size_t n)
{
    while (n > 0) {
        ssize_t w = write(fd, buf, n);
        if (w < 0 && errno == EINTR)
            continue;
        if (w <= 0)
            return -1;
        buf += w;
        n -= (size_t)w;
    }
    return 0;
}

void rigcal_recorder_destroy(rigcal_recorder_t *recorder)
{
    if (!recorder)
        return;
    if (recorder->csv_fd >= 0)
        close(recorder->csv_fd);
    if (recorder->dir_fd >= 0)
        close(recorder->dir_fd);
    free(recorder->folder);
    free(recorder);
}

rigcal_status_t rigcal_recorder_create(rigcal_recorder_t **out, const char *folder,
                                       const rigcal_recorder_params_t *params)
{
    if (!out || !folder || !*folder)
        return RIGCAL_STATUS_INVAL;
    *out = NULL;
    rigcal_recorder_t *r = calloc(1, sizeof *r);
    if (!r)
        return RIGCAL_STATUS_NOMEM;
    r->dir_fd = r->csv_fd = -1;
    rigcal_recorder_params_t p;
    rigcal_recorder_params_init(&p);
    if (params)
        p = *params;
    r->log = p.log;
    r->durable = p.durable != 0;
    r->folder = strdup(folder);
    if (!r->folder) {
        free(r);
        return RIGCAL_STATUS_NOMEM;
    }
    if (mkdir(folder, 0777) != 0 && errno != EEXIST) {
        rigcal_log(&r->log, RIGCAL_LOG_ERROR, "recorder: mkdir %s: %s", folder, strerror(errno));
        rigcal_recorder_destroy(r);
        return RIGCAL_STATUS_IO;
    }
    r->dir_fd = open(folder, O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    if (r->dir_fd >= 0)
        r->csv_fd = openat(r->dir_fd, "frames.csv", O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
    if (r->csv_fd < 0) {
        int e = errno;
        rigcal_log(&r->log, RIGCAL_LOG_ERROR, "recorder: %s/frames.csv: %s", folder, strerror(e));
        rigcal_recorder_destroy(r);
        return e == EEXIST ? RIGCAL_STATUS_STATE : RIGCAL_STATUS_IO;
    }
    /* The header and the file's directory entry must be durable before any frame line is. */
    static const char header[] = "camera,sequence,timestamp_ns,file\n";
    if (write_all(r->csv_fd, header, sizeof header - 1) || sync_fd(r, r->csv_fd) ||
        sync_fd(r, r->dir_fd)) {
        rigcal_log(&r->log, RIGCAL_LOG_ERROR, "recorder: %s/frames.csv: %s", folder,
                   strerror(errno));
        rigcal_recorder_destroy(r);
        return RIGCAL_STATUS_IO;
    }
    *out = r;
    return RIGCAL_STATUS_OK;
}

/* Writes the frame file under a temporary name, syncs it and renames it into place, so a frame
 * file either exists complete or not at all. */
static rigcal_status_t write_frame_file(rigcal_recorder_t *r, const char *name,
                                        const rigcal_image_t *image)
{
    char tmp[64];
    snprintf(tmp, sizeof tmp, ".%s.tmp", name);
    int fd = openat(r->dir_fd, tmp, O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0666);
    if (fd < 0)
        return RIGCAL_STATUS_IO;
    FILE *f = fdopen(fd, "wb");
    if (!f) {
        close(fd);
        unlinkat(r->dir_fd, tmp, 0);
        return RIGCAL_STATUS_IO;
    }
    rigcal_status_t st = rigcal_pgm_write_(f, image);
    if (st == RIGCAL_STATUS_OK && (fflush(f) != 0 || sync_fd(r, fd) != 0))
        st = RIGCAL_STATUS_IO;
    if (fclose(f) != 0 && st == RIGCAL_STATUS_OK)
        st = RIGCAL_STATUS_IO;
    if (st == RIGCAL_STATUS_OK && renameat(r->dir_fd, tmp, r->dir_fd, name) != 0)
        st = RIGCAL_STATUS_IO;
    if (st != RIGCAL_STATUS_OK) {
        unlinkat(r->dir_fd, tmp, 0);
        return st;
    }
    return sync_fd(r, r->dir_fd) == 0 ? RIGCAL_STATUS_OK : RIGCAL_STATUS_IO;
}

rigcal_status_t rigcal_recorder_write(rigcal_recorder_t *recorder, const rigcal_frame_t *frame)
{
    if (!recorder || !frame || rigcal_image_check(&frame->image) != RIGCAL_STATUS_OK ||
        frame->camera < 0 || frame->camera >= MAX_CAMERAS || frame->timestamp_ns < 0)
        return RIGCAL_STATUS_INVAL;
    if (frame->image.format == RIGCAL_IMAGE_GREY16 && frame->image.bits < 9)
        return RIGCAL_STATUS_INVAL;
    if (recorder->broken)
        return RIGCAL_STATUS_IO;
    int cam = frame->camera;
    if (recorder->have_last[cam] && frame->sequence <= recorder->last_sequence[cam]) {
        rigcal_log(&recorder->log, RIGCAL_LOG_ERROR,
                   "recorder: camera %d sequence %llu after %llu: not increasing", cam,
                   (unsigned long long)frame->sequence,
                   (unsigned long long)recorder->last_sequence[cam]);
        return RIGCAL_STATUS_INVAL;
    }
    char name[48];
    snprintf(name, sizeof name, "cam%d_%010llu.pgm", cam, (unsigned long long)frame->sequence);
    rigcal_status_t st = write_frame_file(recorder, name, &frame->image);
    if (st != RIGCAL_STATUS_OK) {
        rigcal_log(&recorder->log, RIGCAL_LOG_ERROR, "recorder: %s/%s: %s", recorder->folder, name,
                   st == RIGCAL_STATUS_IO ? strerror(errno) : rigcal_strerror(st));
        return st;
    }
    /* One write() per line: a crash leaves at most a line without its newline, which replay
     * reports as truncated and skips; every complete line names a complete file. */
    char line[128];
    int n = snprintf(line, sizeof line, "%d,%llu,%lld,%s\n", cam,
                     (unsigned long long)frame->sequence, (long long)frame->timestamp_ns, name);
    if (write_all(recorder->csv_fd, line, (size_t)n) || sync_fd(recorder, recorder->csv_fd)) {
        rigcal_log(&recorder->log, RIGCAL_LOG_ERROR, "recorder: %s/frames.csv: %s",
                   recorder->folder, strerror(errno));
        recorder->broken = 1;
        return RIGCAL_STATUS_IO;
    }
    recorder->have_last[cam] = 1;
    recorder->last_sequence[cam] = frame->sequence;
    recorder->frames++;
    return RIGCAL_STATUS_OK;
}

uint64_t rigcal_recorder_frames(const rigcal_recorder_t *recorder)
{
    return recorder ? recorder->frames : 0;
}
