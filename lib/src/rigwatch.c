/* SPDX-License-Identifier: MIT */
/* Noticing a new rig file: stat polling of its identity, reloading with rigcal_rig_load. */
#include "rigcal/rigfile.h"

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

/* What identifies one version of the file. The daemon replaces the file by rename, so a new
 * version has a new inode; size and modification time (nanoseconds) also catch a file rewritten
 * in place by another tool. */
typedef struct {
    int exists;
    dev_t dev;
    ino_t ino;
    off_t size;
    struct timespec mtime;
} identity_t;

struct rigcal_rig_watch {
    char *path;
    int have_seen; /* `seen` holds the identity of the last version looked at */
    identity_t seen;
};

static identity_t identity_of(const struct stat *st)
{
    identity_t id;
    memset(&id, 0, sizeof id);
    id.exists = 1;
    id.dev = st->st_dev;
    id.ino = st->st_ino;
    id.size = st->st_size;
    id.mtime = st->st_mtim;
    return id;
}

static int same_identity(const identity_t *a, const identity_t *b)
{
    if (a->exists != b->exists)
        return 0;
    if (!a->exists)
        return 1;
    return a->dev == b->dev && a->ino == b->ino && a->size == b->size &&
           a->mtime.tv_sec == b->mtime.tv_sec && a->mtime.tv_nsec == b->mtime.tv_nsec;
}

rigcal_status_t rigcal_rig_watch_create(rigcal_rig_watch_t **watch, const char *path)
{
    if (!watch)
        return RIGCAL_STATUS_INVAL;
    *watch = NULL;
    if (!path || !*path)
        return RIGCAL_STATUS_INVAL;
    rigcal_rig_watch_t *w = calloc(1, sizeof *w);
    if (!w)
        return RIGCAL_STATUS_NOMEM;
    w->path = strdup(path);
    if (!w->path) {
        free(w);
        return RIGCAL_STATUS_NOMEM;
    }
    *watch = w;
    return RIGCAL_STATUS_OK;
}

void rigcal_rig_watch_destroy(rigcal_rig_watch_t *watch)
{
    if (!watch)
        return;
    free(watch->path);
    free(watch);
}

rigcal_status_t rigcal_rig_watch_poll(rigcal_rig_watch_t *watch, rigcal_rig_t *rig,
                                      rigcal_rig_info_t *info, int *changed,
                                      rigcal_file_error_t *error)
{
    if (!watch || !rig || !changed)
        return RIGCAL_STATUS_INVAL;
    *changed = 0;
    if (error)
        error->message[0] = '\0';
    identity_t now;
    memset(&now, 0, sizeof now);
    struct stat st;
    if (stat(watch->path, &st) == 0) {
        now = identity_of(&st);
    } else if (errno != ENOENT && errno != ENOTDIR) {
        if (error)
            snprintf(error->message, sizeof error->message, "%s: %s", watch->path, strerror(errno));
        return RIGCAL_STATUS_IO;
    }
    if (watch->have_seen && same_identity(&now, &watch->seen))
        return RIGCAL_STATUS_OK;
    /* A version is looked at once: whether it loads or not, it is not retried until it changes. */
    watch->seen = now;
    watch->have_seen = 1;
    if (!now.exists) {
        if (error)
            snprintf(error->message, sizeof error->message, "%s: no such file", watch->path);
        return RIGCAL_STATUS_IO;
    }
    rigcal_rig_t loaded;
    rigcal_rig_info_t loaded_info;
    rigcal_status_t s = rigcal_rig_load(&loaded, info ? &loaded_info : NULL, error, watch->path);
    if (s != RIGCAL_STATUS_OK)
        return s;
    /* The file may have been replaced between stat and open: the identity recorded is then the
     * older one, so the next poll sees a change and loads again (never a missed version). */
    if (stat(watch->path, &st) == 0) {
        identity_t after = identity_of(&st);
        if (!same_identity(&after, &now))
            watch->have_seen = 0;
    }
    *rig = loaded;
    if (info)
        *info = loaded_info;
    *changed = 1;
    return RIGCAL_STATUS_OK;
}
