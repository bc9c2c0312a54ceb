/* SPDX-License-Identifier: MIT */
/* The daemon's cameras: two V4L2 nodes or a replayed recording, paired by rigcal_sync. */
#include "capture.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "imageio.h"
#include "rigcal/capture.h"
#include "rigcal/recording.h"
#include "rigcal/sync.h"
#ifdef DAEMON_HAVE_V4L2
#include "rigcal/v4l2.h"
#endif

struct daemon_capture {
    daemon_capture_params_t params;
    char *left_device, *right_device, *replay;
    rigcal_source_t *src[2];
    rigcal_sync_t *sync;
    rigcal_frame_pair_t held;
    int holding;
    int ended;
    int lost[2]; /* the side gave NODEV: reopening tries it first */
    int32_t width, height;
    uint64_t pairs_before, unpaired_before, dropped_before; /* counts of earlier pairers */
};

void daemon_capture_params_init(daemon_capture_params_t *p)
{
    memset(p, 0, sizeof *p);
    p->tolerance_ns = 1000000;
}

rigcal_status_t daemon_decode_frame(void *user, const char *path, rigcal_image_t *out, char *why,
                                    size_t why_size)
{
    (void)user;
    return rigcal_imageio_read(out, path, NULL, why, why_size);
}

static rigcal_status_t create_sources(daemon_capture_t *c, char *msg, size_t msg_size)
{
    /* A source's problems come back as statuses with rigcal_source_error, which the daemon
     * reports with context: its own log lines are for debugging only. */
    rigcal_log_t source_log = c->params.log;
    if (source_log.max_level < RIGCAL_LOG_DEBUG)
        memset(&source_log, 0, sizeof source_log);
    for (int side = 0; side < 2; side++) {
        rigcal_status_t st;
        if (c->replay) {
            rigcal_replay_params_t rp;
            rigcal_replay_params_init(&rp);
            rp.camera = side;
            rp.paced = c->params.paced;
            rp.log = source_log;
            rp.decode = daemon_decode_frame;
            st = rigcal_replay_source_create(&c->src[side], c->replay, &rp);
        } else {
#ifdef DAEMON_HAVE_V4L2
            rigcal_v4l2_params_t vp;
            rigcal_v4l2_params_init(&vp);
            vp.camera = side;
            vp.log = source_log;
            st = rigcal_v4l2_source_create(&c->src[side], side ? c->right_device : c->left_device,
                                           &vp);
#else
            snprintf(msg, msg_size, "this rigcal was built without the V4L2 backend");
            return RIGCAL_STATUS_UNSUPPORTED;
#endif
        }
        if (st != RIGCAL_STATUS_OK) {
            snprintf(msg, msg_size, "cannot create the %s source: %s", side ? "right" : "left",
                     rigcal_strerror(st));
            return st;
        }
    }
    return RIGCAL_STATUS_OK;
}

static const char *name_of(const daemon_capture_t *c, int side)
{
    if (c->replay)
        return side ? "right camera of the recording" : "left camera of the recording";
    return side ? c->right_device : c->left_device;
}

/* "NAME: WHAT: WHY", without NAME twice: a V4L2 source's reason starts with its device path. */
static void describe(char *msg, size_t msg_size, const daemon_capture_t *c, int side,
                     const char *what, const char *why)
{
    const char *name = name_of(c, side);
    size_t n = strlen(name);
    if (!strncmp(why, name, n) && why[n] == ':')
        why += n + (why[n + 1] == ' ' ? 2 : 1);
    snprintf(msg, msg_size, "%s: %s%s%s", name, what ? what : "", what && why[0] ? ": " : "", why);
}

/* Opens, configures and starts both sources, then the pairer. */
static rigcal_status_t start_all(daemon_capture_t *c, char *msg, size_t msg_size)
{
    rigcal_capture_config_t cfg[2];
    for (int side = 0; side < 2; side++) {
        rigcal_source_t *s = c->src[side];
        rigcal_status_t st = rigcal_source_open(s);
        if (st == RIGCAL_STATUS_OK) {
            memset(&cfg[side], 0, sizeof cfg[side]);
            cfg[side].width = c->params.width;
            cfg[side].height = c->params.height;
            cfg[side].buffer_count = 4;
            st = rigcal_source_configure(s, &cfg[side], NULL);
        }
        if (st == RIGCAL_STATUS_OK)
            st = rigcal_source_start(s);
        if (st != RIGCAL_STATUS_OK) {
            describe(msg, msg_size, c, side, rigcal_strerror(st), rigcal_source_error(s));
            return st;
        }
    }
    if (cfg[0].width != cfg[1].width || cfg[0].height != cfg[1].height) {
        snprintf(msg, msg_size, "the cameras deliver different sizes: %dx%d and %dx%d",
                 (int)cfg[0].width, (int)cfg[0].height, (int)cfg[1].width, (int)cfg[1].height);
        return RIGCAL_STATUS_INVAL;
    }
    c->width = cfg[0].width;
    c->height = cfg[0].height;
    rigcal_sync_params_t sp;
    rigcal_sync_params_init(&sp);
    sp.mode = c->params.by_sequence ? RIGCAL_SYNC_BY_SEQUENCE : RIGCAL_SYNC_BY_TIMESTAMP;
    if (c->params.tolerance_ns > 0)
        sp.tolerance_ns = c->params.tolerance_ns;
    sp.timestamp_offset_ns = c->params.offset_ns;
    sp.log = c->params.log;
    rigcal_status_t st = rigcal_sync_create(&c->sync, c->src[0], c->src[1], &sp);
    if (st != RIGCAL_STATUS_OK)
        snprintf(msg, msg_size, "cannot pair the cameras: %s", rigcal_strerror(st));
    return st;
}

static void stop_all(daemon_capture_t *c)
{
    if (c->sync) {
        rigcal_sync_stats_t s;
        rigcal_sync_stats(c->sync, &s);
        c->pairs_before += s.pairs;
        c->unpaired_before += s.unpaired[0] + s.unpaired[1];
        c->dropped_before += s.dropped[0] + s.dropped[1];
    }
    rigcal_sync_destroy(c->sync);
    c->sync = NULL;
    c->holding = 0;
    for (int side = 0; side < 2; side++)
        if (c->src[side])
            rigcal_source_close(c->src[side]);
}

static char *dup_or_null(const char *s, int *fail)
{
    if (!s)
        return NULL;
    char *d = strdup(s);
    if (!d)
        *fail = 1;
    return d;
}

rigcal_status_t daemon_capture_open(daemon_capture_t **out, const daemon_capture_params_t *p,
                                    char *msg, size_t msg_size)
{
    *out = NULL;
    msg[0] = '\0';
    if (!p || (!p->replay && (!p->left_device || !p->right_device))) {
        snprintf(msg, msg_size, "give two devices or a recording");
        return RIGCAL_STATUS_INVAL;
    }
    daemon_capture_t *c = calloc(1, sizeof *c);
    if (!c)
        return RIGCAL_STATUS_NOMEM;
    c->params = *p;
    int fail = 0;
    c->replay = dup_or_null(p->replay, &fail);
    c->left_device = dup_or_null(p->left_device, &fail);
    c->right_device = dup_or_null(p->right_device, &fail);
    rigcal_status_t st = fail ? RIGCAL_STATUS_NOMEM : create_sources(c, msg, msg_size);
    if (st == RIGCAL_STATUS_OK)
        st = start_all(c, msg, msg_size);
    if (st != RIGCAL_STATUS_OK) {
        daemon_capture_destroy(c);
        return st;
    }
    *out = c;
    return RIGCAL_STATUS_OK;
}

rigcal_status_t daemon_capture_next(daemon_capture_t *c, daemon_pair_t *pair, int timeout_ms,
                                    char *msg, size_t msg_size)
{
    msg[0] = '\0';
    if (!c->sync)
        return RIGCAL_STATUS_NODEV;
    rigcal_frame_pair_t sp;
    rigcal_status_t st = rigcal_sync_next(c->sync, &sp, timeout_ms);
    if (st == RIGCAL_STATUS_NODEV) {
        /* Which side ended: for a recording that is its end, for cameras an unplugged device. */
        for (int side = 0; side < 2; side++) {
            const char *why = rigcal_source_error(c->src[side]);
            if (!strcmp(rigcal_source_state_name(c->src[side]), "failed")) {
                describe(msg, msg_size, c, side, NULL, why[0] ? why : "gone");
                c->lost[side] = 1;
                break;
            }
        }
        if (c->replay)
            c->ended = 1;
        return st;
    }
    if (st != RIGCAL_STATUS_OK) {
        if (st != RIGCAL_STATUS_TIMEOUT)
            for (int side = 0; side < 2; side++) {
                const char *why = rigcal_source_error(c->src[side]);
                if (why[0]) {
                    snprintf(msg, msg_size, "%s", why);
                    break;
                }
            }
        return st;
    }
    c->held = sp;
    c->holding = 1;
    pair->left = sp.left.image;
    pair->right = sp.right.image;
    pair->timestamp_ns = sp.left.timestamp_ns;
    pair->sequence = sp.left.sequence;
    pair->dropped = sp.left.dropped_before + sp.right.dropped_before;
    return RIGCAL_STATUS_OK;
}

void daemon_capture_release(daemon_capture_t *c, const daemon_pair_t *pair)
{
    (void)pair;
    if (c->holding && c->sync)
        (void)rigcal_sync_release(c->sync, &c->held);
    c->holding = 0;
}

int daemon_capture_ended(const daemon_capture_t *c)
{
    return c->ended;
}

void daemon_capture_size(const daemon_capture_t *c, int32_t *width, int32_t *height)
{
    *width = c->width;
    *height = c->height;
}

int daemon_capture_is_replay(const daemon_capture_t *c)
{
    return c->replay != NULL;
}

rigcal_status_t daemon_capture_reopen(daemon_capture_t *c, char *msg, size_t msg_size)
{
    stop_all(c);
    /* While the lost camera cannot even be opened, the other one stays closed rather than being
     * started and stopped again at every try. */
    for (int side = 0; side < 2; side++) {
        if (!c->lost[side])
            continue;
        rigcal_status_t st = rigcal_source_open(c->src[side]);
        if (st != RIGCAL_STATUS_OK) {
            describe(msg, msg_size, c, side, rigcal_strerror(st),
                     rigcal_source_error(c->src[side]));
            return st;
        }
        rigcal_source_close(c->src[side]);
    }
    rigcal_status_t st = start_all(c, msg, msg_size);
    if (st != RIGCAL_STATUS_OK)
        stop_all(c);
    else
        c->lost[0] = c->lost[1] = 0;
    return st;
}

void daemon_capture_counts(const daemon_capture_t *c, uint64_t *pairs, uint64_t *unpaired,
                           uint64_t *dropped)
{
    rigcal_sync_stats_t s;
    memset(&s, 0, sizeof s);
    if (c->sync)
        rigcal_sync_stats(c->sync, &s);
    *pairs = c->pairs_before + s.pairs;
    *unpaired = c->unpaired_before + s.unpaired[0] + s.unpaired[1];
    *dropped = c->dropped_before + s.dropped[0] + s.dropped[1];
}

void daemon_capture_destroy(daemon_capture_t *c)
{
    if (!c)
        return;
    stop_all(c);
    rigcal_source_destroy(c->src[0]);
    rigcal_source_destroy(c->src[1]);
    free(c->replay);
    free(c->left_device);
    free(c->right_device);
    free(c);
}
