/* SPDX-License-Identifier: MIT */
/* Capture tests against the real vivid driver, run inside a VM (static: a bare initramfs). */
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <time.h>
#include <unistd.h>

#include <dirent.h>
#include <linux/v4l2-dv-timings.h>
#include <linux/videodev2.h>
#include <signal.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <sys/wait.h>

#include "record_loop.h"
#include "rigcal/capture.h"
#include "rigcal/recording.h"
#include "rigcal/rigfile.h"
#include "rigcal/sync.h"
#include "rigcal/v4l2.h"
#include "vm_check.h"

/* Sets a vivid control found by name on a second descriptor: the source's own is private, and
 * V4L2 controls belong to the device, not to a file handle. */
static int set_control(const char *dev, const char *name, int32_t value)
{
    int fd = open(dev, O_RDWR);
    if (fd < 0)
        return -1;
    struct v4l2_queryctrl q;
    memset(&q, 0, sizeof q);
    q.id = V4L2_CTRL_FLAG_NEXT_CTRL;
    int found = -1;
    while (ioctl(fd, VIDIOC_QUERYCTRL, &q) == 0) {
        if (strcmp((const char *)q.name, name) == 0) {
            struct v4l2_control c = {q.id, value};
            found = ioctl(fd, VIDIOC_S_CTRL, &c);
            break;
        }
        q.id |= V4L2_CTRL_FLAG_NEXT_CTRL;
    }
    close(fd);
    return found;
}

static rigcal_source_t *start_source(const char *dev, int camera, rigcal_capture_config_t *cfg,
                                     rigcal_capture_config_result_t *res)
{
    rigcal_v4l2_params_t p;
    rigcal_v4l2_params_init(&p);
    p.camera = camera;
    rigcal_source_t *s = NULL;
    if (rigcal_v4l2_source_create(&s, dev, &p) != RIGCAL_STATUS_OK)
        return NULL;
    rigcal_status_t st = rigcal_source_open(s);
    if (st == RIGCAL_STATUS_OK)
        st = rigcal_source_configure(s, cfg, res);
    if (st == RIGCAL_STATUS_OK)
        st = rigcal_source_start(s);
    if (st != RIGCAL_STATUS_OK) {
        printf("FAIL start %s: %s: %s\n", dev, rigcal_status_name(st), rigcal_source_error(s));
        failures++;
        rigcal_source_destroy(s);
        return NULL;
    }
    return s;
}

/* Negotiation, frames, sequence numbers, timestamps of one real stream. */
static void test_vm_single_stream(const char *dev)
{
    rigcal_capture_config_t cfg = {1000, 700, RIGCAL_CAPTURE_PIXFMT_GREY, 4, 0};
    rigcal_capture_config_result_t res;
    rigcal_source_t *s = start_source(dev, 0, &cfg, &res);
    CHECK(s != NULL, "no stream");
    if (!s)
        return;
    /* vivid's webcam input offers a list of sizes; 1000x700 is not one of them. */
    CHECK(res == RIGCAL_CAPTURE_CONFIG_ADJUSTED, "result %d", (int)res);
    CHECK(cfg.width != 1000 && cfg.width > 0, "width %d", (int)cfg.width);
    CHECK(cfg.pixfmt == RIGCAL_CAPTURE_PIXFMT_GREY, "pixfmt %s",
          rigcal_capture_pixfmt_name(cfg.pixfmt));
    uint64_t last_seq = 0;
    int64_t last_ts = 0;
    int nonzero = 0;
    for (int i = 0; i < 20; i++) {
        rigcal_frame_t fr;
        rigcal_status_t st = rigcal_source_dequeue(s, &fr, 2000);
        CHECK(st == RIGCAL_STATUS_OK, "dequeue %d: %s %s", i, rigcal_status_name(st),
              rigcal_source_error(s));
        if (st != RIGCAL_STATUS_OK)
            break;
        int64_t t = now_ns();
        CHECK(fr.image.width == cfg.width && fr.image.format == RIGCAL_IMAGE_GREY8, "image");
        /* vivid stamps nominal times (stream start + n periods), which may run ahead of the
         * clock when an emulated CPU is slow: same clock, so within a second or two. */
        CHECK(llabs(fr.timestamp_ns - t) < 2000000000ll,
              "timestamp %lld not CLOCK_MONOTONIC near %lld", (long long)fr.timestamp_ns,
              (long long)t);
        CHECK(fr.ts_source != RIGCAL_CAPTURE_TS_UNKNOWN, "ts source unknown");
        if (i > 0) {
            CHECK(fr.sequence == last_seq + 1 + fr.dropped_before, "sequence %llu after %llu",
                  (unsigned long long)fr.sequence, (unsigned long long)last_seq);
            CHECK(fr.timestamp_ns > last_ts, "timestamps not increasing");
        }
        const uint8_t *row = rigcal_image_row(&fr.image, fr.image.height / 2);
        for (int32_t x = 0; x < fr.image.width; x++)
            nonzero += row[x] != 0;
        last_seq = fr.sequence;
        last_ts = fr.timestamp_ns;
        rigcal_source_requeue(s, &fr);
    }
    CHECK(nonzero > 0, "all-black frames");
    printf("single stream: %dx%d %s, timestamps %s\n", (int)cfg.width, (int)cfg.height,
           rigcal_capture_pixfmt_name(cfg.pixfmt), "checked");
    rigcal_source_destroy(s);
}

/* Two vivid instances run on independent threads: a software pairing by timestamp. */
static void test_vm_stereo_pairs(const char *left_dev, const char *right_dev)
{
    rigcal_capture_config_t cl = {320, 180, RIGCAL_CAPTURE_PIXFMT_GREY, 4, 0}, cr = cl;
    rigcal_capture_config_result_t res;
    rigcal_source_t *l = start_source(left_dev, 0, &cl, &res);
    rigcal_source_t *r = start_source(right_dev, 1, &cr, &res);
    CHECK(l && r, "stereo streams");
    if (l && r) {
        /* Two free-running cameras keep a constant phase: measure it and the period from the
         * first frames, as a user of unsynchronised cameras would, then pair. */
        rigcal_frame_t a, b, c;
        int64_t period = 0, phase = 0;
        if (rigcal_source_dequeue(l, &a, 3000) == RIGCAL_STATUS_OK &&
            rigcal_source_dequeue(l, &b, 3000) == RIGCAL_STATUS_OK &&
            rigcal_source_dequeue(r, &c, 3000) == RIGCAL_STATUS_OK) {
            period = (b.timestamp_ns - a.timestamp_ns) / (int64_t)(b.sequence - a.sequence);
            phase = (c.timestamp_ns - b.timestamp_ns) % period;
            if (phase > period / 2)
                phase -= period;
            if (phase < -period / 2)
                phase += period;
            rigcal_source_requeue(l, &a);
            rigcal_source_requeue(l, &b);
            rigcal_source_requeue(r, &c);
        }
        CHECK(period > 0, "no period");
        printf("stereo: period %.3f ms, phase %.3f ms\n", (double)period * 1e-6,
               (double)phase * 1e-6);
        rigcal_sync_params_t sp;
        rigcal_sync_params_init(&sp);
        sp.timestamp_offset_ns = phase;
        sp.tolerance_ns = period > 0 ? period / 4 : 1000000; /* below half a period */
        rigcal_sync_t *sync;
        CHECK(rigcal_sync_create(&sync, l, r, &sp) == RIGCAL_STATUS_OK, "sync");
        int pairs = 0;
        for (int i = 0; i < 30; i++) {
            rigcal_frame_pair_t pair;
            rigcal_status_t st = rigcal_sync_next(sync, &pair, 3000);
            CHECK(st == RIGCAL_STATUS_OK, "pair %d: %s", i, rigcal_status_name(st));
            if (st != RIGCAL_STATUS_OK)
                break;
            CHECK(pair.left.camera == 0 && pair.right.camera == 1, "cameras");
            pairs++;
            rigcal_sync_release(sync, &pair);
        }
        rigcal_sync_stats_t stats;
        rigcal_sync_stats(sync, &stats);
        printf("stereo: %d pairs, skew mean %.3f ms max %.3f ms, unpaired %llu/%llu, "
               "dropped %llu/%llu\n",
               pairs, (double)stats.skew_mean_ns * 1e-6, (double)stats.skew_max_ns * 1e-6,
               (unsigned long long)stats.unpaired[0], (unsigned long long)stats.unpaired[1],
               (unsigned long long)stats.dropped[0], (unsigned long long)stats.dropped[1]);
        CHECK(stats.skew_max_ns <= sp.tolerance_ns, "skew");
        rigcal_sync_destroy(sync);
    }
    rigcal_source_destroy(l);
    rigcal_source_destroy(r);
}

/* vivid's error injection: dropped buffers, error-flagged buffers, then a disconnect. */
static void test_vm_error_injection(const char *dev)
{
    rigcal_capture_config_t cfg = {320, 180, RIGCAL_CAPTURE_PIXFMT_GREY, 4, 0};
    rigcal_capture_config_result_t res;
    rigcal_source_t *s = start_source(dev, 0, &cfg, &res);
    CHECK(s != NULL, "stream");
    if (!s)
        return;
    CHECK(set_control(dev, "Percentage of Dropped Buffers", 50) == 0, "drop control");
    uint64_t dropped = 0;
    rigcal_frame_t fr;
    for (int i = 0; i < 20; i++) {
        if (rigcal_source_dequeue(s, &fr, 3000) != RIGCAL_STATUS_OK)
            break;
        dropped += fr.dropped_before;
        rigcal_source_requeue(s, &fr);
    }
    CHECK(dropped > 0, "no sequence gaps with 50 %% dropped buffers");
    set_control(dev, "Percentage of Dropped Buffers", 0);
    CHECK(set_control(dev, "Inject V4L2_BUF_FLAG_ERROR", 1) == 0, "error control");
    int flagged = 0;
    for (int i = 0; i < 10 && !flagged; i++) {
        if (rigcal_source_dequeue(s, &fr, 3000) != RIGCAL_STATUS_OK)
            break;
        flagged = (fr.flags & RIGCAL_FRAME_ERROR) != 0;
        rigcal_source_requeue(s, &fr);
    }
    CHECK(flagged, "no error-flagged frame");
    CHECK(set_control(dev, "Disconnect", 1) == 0, "disconnect control");
    rigcal_status_t st = RIGCAL_STATUS_OK;
    for (int i = 0; i < 10 && st == RIGCAL_STATUS_OK; i++) {
        st = rigcal_source_dequeue(s, &fr, 3000);
        if (st == RIGCAL_STATUS_OK)
            rigcal_source_requeue(s, &fr);
    }
    CHECK(st == RIGCAL_STATUS_NODEV, "after disconnect: %s", rigcal_status_name(st));
    CHECK(strcmp(rigcal_source_state_name(s), "failed") == 0, "state %s",
          rigcal_source_state_name(s));
    CHECK(rigcal_source_close(s) == RIGCAL_STATUS_OK, "close");
    /* vivid reconnects once every handle is closed: the same source opens again. */
    st = rigcal_source_open(s);
    CHECK(st == RIGCAL_STATUS_OK, "reopen: %s %s", rigcal_status_name(st), rigcal_source_error(s));
    if (st == RIGCAL_STATUS_OK && rigcal_source_configure(s, &cfg, NULL) == RIGCAL_STATUS_OK &&
        rigcal_source_start(s) == RIGCAL_STATUS_OK) {
        st = rigcal_source_dequeue(s, &fr, 3000);
        CHECK(st == RIGCAL_STATUS_OK, "frame after reopen: %s", rigcal_status_name(st));
    }
    rigcal_source_destroy(s);
}

/* FNV-1a over the pixels of a view, row by row (the stride is not part of the picture). */
static uint64_t image_hash(const rigcal_image_t *im)
{
    uint64_t h = 1469598103934665603ull;
    size_t n = (size_t)im->width * rigcal_image_format_bytes(im->format);
    for (int32_t y = 0; y < im->height; y++) {
        const uint8_t *row = rigcal_image_row(im, y);
        for (size_t i = 0; i < n; i++)
            h = (h ^ row[i]) * 1099511628211ull;
    }
    return h;
}

static rigcal_source_t *start_replay(const char *dir, int camera)
{
    rigcal_replay_params_t p;
    rigcal_replay_params_init(&p);
    p.camera = camera;
    rigcal_source_t *s = NULL;
    rigcal_capture_config_t cfg = {0};
    if (rigcal_replay_source_create(&s, dir, &p) != RIGCAL_STATUS_OK ||
        rigcal_source_open(s) != RIGCAL_STATUS_OK ||
        rigcal_source_configure(s, &cfg, NULL) != RIGCAL_STATUS_OK ||
        rigcal_source_start(s) != RIGCAL_STATUS_OK) {
        printf("FAIL replay %s camera %d: %s\n", dir, camera, rigcal_source_error(s));
        failures++;
        rigcal_source_destroy(s);
        return NULL;
    }
    return s;
}

#define RECORDED_MAX 64

/* What the record loop wrote, frame by frame, to compare the replay with. */
typedef struct {
    int n[2];
    uint64_t sequence[2][RECORDED_MAX];
    int64_t timestamp[2][RECORDED_MAX];
    uint64_t hash[2][RECORDED_MAX];
} recorded_t;

static void remember_frame(void *user, const rigcal_frame_t *frame)
{
    recorded_t *r = user;
    int c = frame->camera;
    if (c < 0 || c > 1 || r->n[c] >= RECORDED_MAX)
        return;
    r->sequence[c][r->n[c]] = frame->sequence;
    r->timestamp[c][r->n[c]] = frame->timestamp_ns;
    r->hash[c][r->n[c]] = image_hash(&frame->image);
    r->n[c]++;
}

/* rigcal record's loop on two real streams, then the recording replayed: the same frames, bit
 * for bit, with their sequence numbers and timestamps, and they pair again. */
static void test_vm_record_stereo_then_replay(const char *left_dev, const char *right_dev)
{
    rigcal_capture_config_t cl = {320, 180, RIGCAL_CAPTURE_PIXFMT_GREY, 4, 0}, cr = cl;
    rigcal_capture_config_result_t res;
    rigcal_source_t *src[2] = {start_source(left_dev, 0, &cl, &res),
                               start_source(right_dev, 1, &cr, &res)};
    CHECK(src[0] && src[1], "stereo streams");
    static recorded_t rec;
    memset(&rec, 0, sizeof rec);
    const char *dir = "/tmp/vm_stereo";
    rigcal_recorder_t *recorder = NULL;
    CHECK(rigcal_recorder_create(&recorder, dir, NULL) == RIGCAL_STATUS_OK, "recorder");
    record_params_t rp;
    record_params_init(&rp);
    rp.max_frames = 20;
    rp.measure_offset = 1;
    /* vivid's two threads stamp with jitter under emulation (skew up to 18 ms seen on a loaded
     * host, with 5 ms the run lost its pairs); a pairing is right while the tolerance stays below
     * half the 200 ms period minus that jitter. */
    rp.sync.tolerance_ns = 40000000;
    rp.on_frame = remember_frame;
    rp.user = &rec;
    record_result_t rr;
    memset(&rr, 0, sizeof rr);
    int64_t t0 = now_ns();
    rigcal_status_t st =
        src[0] && src[1] && recorder ? record_run(src, 2, recorder, &rp, &rr) : RIGCAL_STATUS_INVAL;
    double secs = (double)(now_ns() - t0) * 1e-9;
    CHECK(st == RIGCAL_STATUS_OK, "record_run: %s %s", rigcal_status_name(st), rr.error);
    CHECK(rr.pairs == 20 && rr.frames == 40, "pairs %llu frames %llu", (unsigned long long)rr.pairs,
          (unsigned long long)rr.frames);
    CHECK(rr.sync.skew_max_ns <= rp.sync.tolerance_ns, "skew");
    printf("record: %llu pairs in %.1f s, offset %.3f ms, skew max %.3f ms, unpaired %llu/%llu\n",
           (unsigned long long)rr.pairs, secs, (double)rr.offset_ns * 1e-6,
           (double)rr.sync.skew_max_ns * 1e-6, (unsigned long long)rr.sync.unpaired[0],
           (unsigned long long)rr.sync.unpaired[1]);
    rigcal_recorder_destroy(recorder);
    rigcal_source_destroy(src[0]);
    rigcal_source_destroy(src[1]);

    rigcal_source_t *rep[2] = {start_replay(dir, 0), start_replay(dir, 1)};
    for (int c = 0; c < 2 && rep[0] && rep[1]; c++) {
        int i = 0, exact = 0;
        rigcal_frame_t fr;
        while (rigcal_source_dequeue(rep[c], &fr, 0) == RIGCAL_STATUS_OK) {
            if (i < rec.n[c])
                exact += fr.sequence == rec.sequence[c][i] &&
                         fr.timestamp_ns == rec.timestamp[c][i] &&
                         image_hash(&fr.image) == rec.hash[c][i];
            i++;
            rigcal_source_requeue(rep[c], &fr);
        }
        CHECK(i == rec.n[c] && exact == rec.n[c], "camera %d: %d replayed, %d exact of %d", c, i,
              exact, rec.n[c]);
        rigcal_source_destroy(rep[c]);
        rep[c] = start_replay(dir, c);
    }
    if (rep[0] && rep[1]) {
        rigcal_sync_params_t sp;
        rigcal_sync_params_init(&sp);
        sp.tolerance_ns = rp.sync.tolerance_ns;
        sp.timestamp_offset_ns = rr.offset_ns;
        rigcal_sync_t *sync;
        int pairs = 0;
        if (rigcal_sync_create(&sync, rep[0], rep[1], &sp) == RIGCAL_STATUS_OK) {
            rigcal_frame_pair_t pair;
            while (rigcal_sync_next(sync, &pair, 0) == RIGCAL_STATUS_OK) {
                pairs++;
                rigcal_sync_release(sync, &pair);
            }
            rigcal_sync_destroy(sync);
        }
        CHECK(pairs == 20, "replayed pairs %d", pairs);
    }
    rigcal_source_destroy(rep[0]);
    rigcal_source_destroy(rep[1]);
}

/* The output node of a vivid instance (node_types 0x101), by bus_info. */
static int find_output(char *path, size_t cap, const char *bus_info)
{
    for (int n = 0; n < 64; n++) {
        char p[32];
        snprintf(p, sizeof p, "/dev/video%d", n);
        int fd = open(p, O_RDWR | O_NONBLOCK);
        if (fd < 0)
            continue;
        struct v4l2_capability c;
        memset(&c, 0, sizeof c);
        int ok = ioctl(fd, VIDIOC_QUERYCAP, &c) == 0 && (c.device_caps & V4L2_CAP_VIDEO_OUTPUT) &&
                 strcmp((const char *)c.bus_info, bus_info) == 0;
        close(fd);
        if (ok) {
            snprintf(path, cap, "%s", p);
            return 0;
        }
    }
    return -1;
}

/* Selects the input (capture) or output whose name starts with "HDMI" and sets 640x480p60. */
static int select_hdmi(int fd, int output)
{
    int found = -1;
    for (uint32_t i = 0; i < 16 && found < 0; i++) {
        char name[32];
        if (output) {
            struct v4l2_output o = {.index = i};
            if (ioctl(fd, VIDIOC_ENUMOUTPUT, &o) != 0)
                break;
            memcpy(name, o.name, sizeof name);
        } else {
            struct v4l2_input in = {.index = i};
            if (ioctl(fd, VIDIOC_ENUMINPUT, &in) != 0)
                break;
            memcpy(name, in.name, sizeof name);
        }
        if (!strncmp(name, "HDMI", 4))
            found = (int)i;
    }
    if (found < 0)
        return -1;
    int idx = found;
    if (ioctl(fd, output ? VIDIOC_S_OUTPUT : VIDIOC_S_INPUT, &idx) != 0)
        return -2;
    struct v4l2_dv_timings t = V4L2_DV_BT_CEA_640X480P59_94;
    return ioctl(fd, VIDIOC_S_DV_TIMINGS, &t) == 0 ? 0 : -3;
}

enum { LOOP_W = 640, LOOP_H = 480, LOOP_FRAMES = 8, LOOP_BUFS = 4 };

/* Frames of a recording pushed into vivid's output and looped back to its capture: what comes
 * back is, frame for frame, exactly one of the recorded frames (repeats and skips allowed). */
static void test_vm_loopback_bit_exact(const char *cap_dev, const char *bus_info)
{
    /* The recording: distinct pseudo-random frames, written by the recorder. */
    static uint8_t truth[LOOP_FRAMES][LOOP_W * LOOP_H];
    const char *dir = "/tmp/vm_loop";
    rigcal_recorder_t *recorder = NULL;
    CHECK(rigcal_recorder_create(&recorder, dir, NULL) == RIGCAL_STATUS_OK, "recorder");
    if (!recorder)
        return;
    uint32_t x = 12345;
    for (int i = 0; i < LOOP_FRAMES; i++) {
        for (int k = 0; k < LOOP_W * LOOP_H; k++) {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            truth[i][k] = (uint8_t)x;
        }
        rigcal_frame_t fr = {0};
        rigcal_image_wrap(&fr.image, truth[i], LOOP_W, LOOP_H, LOOP_W, RIGCAL_IMAGE_GREY8, 8);
        fr.sequence = (uint64_t)i;
        fr.timestamp_ns = 1000000000 + (int64_t)i * 16683350;
        CHECK(rigcal_recorder_write(recorder, &fr) == RIGCAL_STATUS_OK, "write %d", i);
    }
    rigcal_recorder_destroy(recorder);
    rigcal_source_t *rep = start_replay(dir, 0);
    static uint8_t replayed[LOOP_FRAMES][LOOP_W * LOOP_H];
    int n_rep = 0;
    rigcal_frame_t fr;
    while (rep && n_rep < LOOP_FRAMES && rigcal_source_dequeue(rep, &fr, 0) == RIGCAL_STATUS_OK) {
        for (int32_t y = 0; y < LOOP_H; y++)
            memcpy(replayed[n_rep] + (size_t)y * LOOP_W, rigcal_image_row(&fr.image, y), LOOP_W);
        n_rep++;
        rigcal_source_requeue(rep, &fr);
    }
    rigcal_source_destroy(rep);
    CHECK(n_rep == LOOP_FRAMES && !memcmp(replayed, truth, sizeof truth), "replayed %d", n_rep);

    char out_dev[32];
    CHECK(find_output(out_dev, sizeof out_dev, bus_info) == 0, "no output node for %s", bus_info);
    int cfd = open(cap_dev, O_RDWR), ofd = open(out_dev, O_RDWR | O_NONBLOCK);
    CHECK(cfd >= 0 && ofd >= 0, "open %s / %s", cap_dev, out_dev);
    if (cfd < 0 || ofd < 0)
        return;
    int r = select_hdmi(cfd, 0);
    CHECK(r == 0, "capture HDMI input: %d (%s)", r, strerror(errno));
    r = select_hdmi(ofd, 1);
    CHECK(r == 0, "output HDMI: %d (%s)", r, strerror(errno));

    /* The capture side through rigcal's V4L2 source, exactly as for a camera. */
    rigcal_capture_config_t cfg = {LOOP_W, LOOP_H, RIGCAL_CAPTURE_PIXFMT_GREY, 4, 0};
    rigcal_capture_config_result_t res = RIGCAL_CAPTURE_CONFIG_INVALID;
    rigcal_v4l2_params_t vp;
    rigcal_v4l2_params_init(&vp);
    rigcal_source_t *cap = NULL;
    rigcal_status_t st = rigcal_v4l2_source_create(&cap, cap_dev, &vp);
    if (st == RIGCAL_STATUS_OK)
        st = rigcal_source_open(cap);
    if (st == RIGCAL_STATUS_OK)
        st = rigcal_source_configure(cap, &cfg, &res);
    CHECK(st == RIGCAL_STATUS_OK && res == RIGCAL_CAPTURE_CONFIG_VALID,
          "capture 640x480 GREY: %s %s", rigcal_status_name(st), rigcal_source_error(cap));
    CHECK(set_control(cap_dev, "Loop Video", 1) == 0, "Loop Video control");
    /* vivid writes its status text over captured frames unless told not to. */
    CHECK(set_control(cap_dev, "OSD Text Mode", 2) == 0, "OSD Text Mode control");

    /* The output side by hand: same format, buffers filled from the replay, streamed first. */
    struct v4l2_format of;
    memset(&of, 0, sizeof of);
    of.type = V4L2_BUF_TYPE_VIDEO_OUTPUT;
    of.fmt.pix.width = LOOP_W;
    of.fmt.pix.height = LOOP_H;
    of.fmt.pix.pixelformat = V4L2_PIX_FMT_GREY;
    of.fmt.pix.field = V4L2_FIELD_NONE;
    r = ioctl(ofd, VIDIOC_S_FMT, &of);
    CHECK(r == 0 && of.fmt.pix.width == LOOP_W && of.fmt.pix.height == LOOP_H &&
              of.fmt.pix.pixelformat == V4L2_PIX_FMT_GREY,
          "output format %ux%u (%s)", of.fmt.pix.width, of.fmt.pix.height, strerror(errno));
    uint32_t ostride = of.fmt.pix.bytesperline;
    struct v4l2_requestbuffers req = {
        .count = LOOP_BUFS, .type = V4L2_BUF_TYPE_VIDEO_OUTPUT, .memory = V4L2_MEMORY_MMAP};
    r = ioctl(ofd, VIDIOC_REQBUFS, &req);
    CHECK(r == 0 && req.count >= 2, "output REQBUFS %u", req.count);
    uint8_t *omap[LOOP_BUFS] = {0};
    size_t olen[LOOP_BUFS] = {0};
    uint32_t n_out = r == 0 && req.count <= LOOP_BUFS ? req.count : 0;
    int next = 0;
    for (uint32_t i = 0; i < n_out; i++) {
        struct v4l2_buffer b = {
            .index = i, .type = V4L2_BUF_TYPE_VIDEO_OUTPUT, .memory = V4L2_MEMORY_MMAP};
        if (ioctl(ofd, VIDIOC_QUERYBUF, &b) != 0)
            break;
        void *m = mmap(NULL, b.length, PROT_READ | PROT_WRITE, MAP_SHARED, ofd, b.m.offset);
        if (m == MAP_FAILED)
            break;
        omap[i] = m;
        olen[i] = b.length;
        for (int32_t y = 0; y < LOOP_H; y++)
            memcpy(omap[i] + (size_t)y * ostride, replayed[next] + (size_t)y * LOOP_W, LOOP_W);
        b.bytesused = ostride * LOOP_H;
        b.field = V4L2_FIELD_NONE;
        CHECK(ioctl(ofd, VIDIOC_QBUF, &b) == 0, "output QBUF %u", i);
        next = (next + 1) % LOOP_FRAMES;
    }
    enum v4l2_buf_type otype = V4L2_BUF_TYPE_VIDEO_OUTPUT;
    CHECK(ioctl(ofd, VIDIOC_STREAMON, &otype) == 0, "output STREAMON (%s)", strerror(errno));
    st = rigcal_source_start(cap);
    CHECK(st == RIGCAL_STATUS_OK, "capture start: %s", rigcal_status_name(st));

    int seen[LOOP_FRAMES] = {0}, matched = 0, unmatched_after = 0, captured = 0, first = -1;
    for (int i = 0; i < 60 && st == RIGCAL_STATUS_OK; i++) {
        /* Keep the output fed: every buffer it is done with gets the next recorded frame. */
        struct v4l2_buffer b = {.type = V4L2_BUF_TYPE_VIDEO_OUTPUT, .memory = V4L2_MEMORY_MMAP};
        while (ioctl(ofd, VIDIOC_DQBUF, &b) == 0 && b.index < n_out) {
            for (int32_t y = 0; y < LOOP_H; y++)
                memcpy(omap[b.index] + (size_t)y * ostride, replayed[next] + (size_t)y * LOOP_W,
                       LOOP_W);
            b.bytesused = ostride * LOOP_H;
            b.field = V4L2_FIELD_NONE;
            ioctl(ofd, VIDIOC_QBUF, &b);
            next = (next + 1) % LOOP_FRAMES;
        }
        st = rigcal_source_dequeue(cap, &fr, 3000);
        if (st != RIGCAL_STATUS_OK)
            break;
        captured++;
        int which = -1;
        for (int k = 0; k < LOOP_FRAMES && which < 0; k++) {
            int same = fr.image.width == LOOP_W && fr.image.height == LOOP_H;
            for (int32_t y = 0; y < LOOP_H && same; y++)
                same = !memcmp(rigcal_image_row(&fr.image, y), replayed[k] + (size_t)y * LOOP_W,
                               LOOP_W);
            if (same)
                which = k;
        }
        if (which >= 0) {
            if (first < 0)
                first = i;
            seen[which]++;
            matched++;
        } else if (first >= 0) {
            unmatched_after++; /* once looping, every frame must be a recorded one */
        }
        if (which < 0 && (i == 0 || i == 30)) {
            /* What came instead: how close the nearest recorded frame is, and the first bytes. */
            int best = 0;
            for (int k = 0; k < LOOP_FRAMES; k++) {
                int eq = 0;
                for (int32_t y = 0; y < LOOP_H && fr.image.width == LOOP_W; y++) {
                    const uint8_t *row = rigcal_image_row(&fr.image, y);
                    for (int32_t u = 0; u < LOOP_W; u++)
                        eq += row[u] == replayed[k][(size_t)y * LOOP_W + (size_t)u];
                }
                best = eq > best ? eq : best;
            }
            const uint8_t *row = rigcal_image_row(&fr.image, LOOP_H / 2);
            printf("loopback: frame %d %dx%d matches no recorded frame (best %d of %d pixels); "
                   "row %d starts %02x %02x %02x %02x, recorded %02x %02x %02x %02x\n",
                   i, (int)fr.image.width, (int)fr.image.height, best, LOOP_W * LOOP_H, LOOP_H / 2,
                   row[0], row[1], row[2], row[3], replayed[0][LOOP_H / 2 * LOOP_W],
                   replayed[0][LOOP_H / 2 * LOOP_W + 1], replayed[0][LOOP_H / 2 * LOOP_W + 2],
                   replayed[0][LOOP_H / 2 * LOOP_W + 3]);
        }
        rigcal_source_requeue(cap, &fr);
        int distinct = 0;
        for (int k = 0; k < LOOP_FRAMES; k++)
            distinct += seen[k] > 0;
        if (distinct == LOOP_FRAMES && matched >= 2 * LOOP_FRAMES)
            break;
    }
    int distinct = 0;
    for (int k = 0; k < LOOP_FRAMES; k++)
        distinct += seen[k] > 0;
    printf("loopback: %d captured, %d bit-exact recorded frames (%d distinct of %d), first at "
           "frame %d, %d not matching after that\n",
           captured, matched, distinct, LOOP_FRAMES, first, unmatched_after);
    CHECK(st == RIGCAL_STATUS_OK, "capture: %s %s", rigcal_status_name(st),
          rigcal_source_error(cap));
    CHECK(first >= 0, "no captured frame equals a recorded one");
    CHECK(distinct == LOOP_FRAMES, "only %d of %d recorded frames came back", distinct,
          LOOP_FRAMES);
    CHECK(unmatched_after == 0, "%d looped frames differ from every recorded frame",
          unmatched_after);
    rigcal_source_destroy(cap);
    ioctl(ofd, VIDIOC_STREAMOFF, &otype);
    for (uint32_t i = 0; i < n_out; i++)
        if (omap[i])
            munmap(omap[i], olen[i]);
    close(ofd);
    close(cfd);
}

/* ---- rigcal run (the daemon) on the two vivid cameras, one of them unplugged ---------------- */

#define DAEMON_EXE "/rigcal" /* packed beside this program by run-vm-tests.sh */
#define DAEMON_DIR "/tmp/daemon"
#define DAEMON_RIG DAEMON_DIR "/rig.yaml"
#define DAEMON_STATUS DAEMON_DIR "/status"
#define DAEMON_ERR "/tmp/daemon.err"
#define DAEMON_OUT "/tmp/daemon.out"

/* The whole of a small file ("" when it cannot be read); returns its length. */
static size_t slurp(char *buf, size_t cap, const char *path)
{
    FILE *f = fopen(path, "rb");
    size_t n = f ? fread(buf, 1, cap - 1, f) : 0;
    buf[n] = '\0';
    if (f)
        fclose(f);
    return n;
}

/* The daemon's status line: its state (copied) and its pair count; -1 when unreadable. */
static long status_pairs(char *state, size_t cap)
{
    char line[2048];
    state[0] = '\0';
    if (!slurp(line, sizeof line, DAEMON_STATUS))
        return -1;
    const char *s = strstr(line, "state="), *p = strstr(line, " pairs=");
    if (!s || !p)
        return -1;
    s += 6;
    size_t n = strcspn(s, " \n");
    snprintf(state, cap, "%.*s", (int)(n < cap ? n : cap - 1), s);
    return strtol(p + 7, NULL, 10);
}

/* Thread CPU time of a process (user + system) in seconds, from /proc. */
static double process_cpu_s(pid_t pid)
{
    char path[64], buf[1024];
    snprintf(path, sizeof path, "/proc/%d/stat", (int)pid);
    if (!slurp(buf, sizeof buf, path))
        return -1;
    const char *p = strrchr(buf, ')'); /* the command name may hold spaces */
    unsigned long utime = 0, stime = 0;
    if (!p || sscanf(p + 2, "%*c %*d %*d %*d %*d %*d %*u %*u %*u %*u %*u %lu %lu", &utime,
                     &stime) != 2)
        return -1;
    return (double)(utime + stime) / (double)sysconf(_SC_CLK_TCK);
}

/* Waits until the daemon's stderr holds `text` (1) or `seconds` pass or it exits (0). */
static int wait_for_log(pid_t pid, const char *text, double seconds)
{
    static char err[65536];
    int64_t end = now_ns() + (int64_t)(seconds * 1e9);
    while (now_ns() < end) {
        slurp(err, sizeof err, DAEMON_ERR);
        if (strstr(err, text))
            return 1;
        if (waitpid(pid, NULL, WNOHANG) == pid)
            return 0;
        usleep(50000);
    }
    return 0;
}

/* Waits until the status file reports at least `pairs` pairs in `state`; returns the count. */
static long wait_for_pairs(pid_t pid, const char *state, long pairs, double seconds)
{
    char now[32];
    long n = -1;
    int64_t end = now_ns() + (int64_t)(seconds * 1e9);
    while (now_ns() < end) {
        n = status_pairs(now, sizeof now);
        if (n >= pairs && !strcmp(now, state))
            return n;
        if (kill(pid, 0) != 0)
            break;
        usleep(100000);
    }
    return n;
}

/* A rig for the 320x180 cameras, as a restart of the daemon finds it: saved by the library. */
static int write_rig(void)
{
    rigcal_rig_t rig;
    memset(&rig, 0, sizeof rig);
    rigcal_rig_info_t info;
    rigcal_rig_info_init(&info);
    if (rigcal_camera_init(&rig.left, RIGCAL_MODEL_BROWN5, 320, 180, 310, 311, 161.5, 89.5) ||
        rigcal_camera_init(&rig.right, RIGCAL_MODEL_BROWN5, 320, 180, 309, 310, 158.5, 90.5))
        return -1;
    rig.left.dist[0] = -0.12;
    rig.right.dist[0] = -0.11;
    double rt[6] = {0.01, -0.02, 0.005, -60.0, 0.4, 0.2};
    memcpy(rig.rt_right_left, rt, sizeof rt);
    rig.rms_px = 0.15;
    snprintf(info.source, sizeof info.source, "vm_capture: the previous rig");
    rigcal_file_error_t ferr;
    memset(&ferr, 0, sizeof ferr);
    if (rigcal_rig_derive(&rig) != RIGCAL_STATUS_OK ||
        rigcal_rig_save(&ferr, DAEMON_RIG, &rig, &info) != RIGCAL_STATUS_OK) {
        printf("daemon: cannot write the rig: %s\n", ferr.message);
        return -1;
    }
    return 0;
}

/* `rigcal run` streams from both cameras and watches the rig it found at --out. The right camera
 * is unplugged (vivid's Disconnect: poll gives POLLERR, DQBUF ENODEV): the daemon says so on
 * stderr and in its status file, naming the device, closes both cameras and opens them again;
 * vivid reconnects once its last handle is closed, so the daemon streams on. Unplugged a second
 * time while this test holds a handle on it (vivid then stays disconnected), the daemon retries
 * without spinning and gives up after --reconnect-timeout with exit status 5 (README). Through
 * all of it the rig file stays byte for byte the same, and nothing else is left beside it. */
static void test_vm_daemon_unplug(const char *left, const char *right)
{
    int64_t t_start = now_ns();
    CHECK(access(DAEMON_EXE, X_OK) == 0, "%s is not in the VM (run-vm-tests.sh packs it)",
          DAEMON_EXE);
    mkdir(DAEMON_DIR, 0777);
    if (access(DAEMON_EXE, X_OK) != 0 || write_rig() != 0) {
        CHECK(0, "no daemon test");
        return;
    }
    static char before[65536], after[65536];
    size_t n_before = slurp(before, sizeof before, DAEMON_RIG);
    CHECK(n_before > 100 && n_before < sizeof before - 1, "rig file %zu bytes", n_before);

    /* Paired by sequence number: both vivid streams count from 0 at their start, whatever the
     * phase between them (each reopen sets a new one, up to half a 200 ms period here). */
    const char *argv[] = {DAEMON_EXE, "run", "--target", "agrid:9x6:25:7", "--left", left,
                          "--right", right, "--size", "320x180", "--sync-sequence",
                          "--reconnect-timeout", "3", "--out", DAEMON_RIG, "--status-file",
                          DAEMON_STATUS, NULL};
    pid_t pid = fork();
    if (pid == 0) {
        int fo = open(DAEMON_OUT, O_WRONLY | O_CREAT | O_TRUNC, 0644);
        int fe = open(DAEMON_ERR, O_WRONLY | O_CREAT | O_TRUNC, 0644);
        dup2(fo, 1);
        dup2(fe, 2);
        execv(DAEMON_EXE, (char *const *)argv);
        _exit(127);
    }
    CHECK(pid > 0, "fork");
    if (pid <= 0)
        return;

    /* Streaming and watching the rig it loaded. */
    long p0 = wait_for_pairs(pid, "watching", 3, 30);
    CHECK(p0 >= 3, "no pairs while watching (status pairs %ld)", p0);
    CHECK(wait_for_log(pid, "loaded " DAEMON_RIG, 1), "the daemon did not load the rig");

    /* Unplugged: vivid keeps the node but refuses it until its last handle closes. */
    int64_t t_unplug = now_ns();
    CHECK(set_control(right, "Disconnect", 1) == 0, "disconnect control");
    char want[128];
    snprintf(want, sizeof want, "camera lost: %s: device gone (ENODEV: unplugged?)", right);
    CHECK(wait_for_log(pid, want, 10), "no '%s' on stderr", want);
    double lost_s = (double)(now_ns() - t_unplug) * 1e-9;
    CHECK(wait_for_log(pid, "cameras are back", 10), "the daemon did not open the cameras again");
    double back_s = (double)(now_ns() - t_unplug) * 1e-9;
    long p1 = wait_for_pairs(pid, "watching", p0 + 3, 30);
    CHECK(p1 >= p0 + 3, "no pairs after the reconnect (status pairs %ld, %ld before)", p1, p0);

    /* Unplugged again, and kept away: this handle stops vivid from reconnecting. */
    int hold = open(right, O_RDWR);
    CHECK(hold >= 0, "open %s", right);
    double cpu0 = process_cpu_s(pid);
    int64_t t_gone = now_ns();
    CHECK(set_control(right, "Disconnect", 1) == 0, "disconnect control");
    char state[32] = "";
    int saw_lost = 0;
    int status = -1;
    double cpu1 = -1;
    while (now_ns() - t_gone < 20000000000ll) {
        if (!saw_lost && status_pairs(state, sizeof state) >= 0 && !strcmp(state, "camera-lost")) {
            saw_lost = 1;
            static char line[2048];
            slurp(line, sizeof line, DAEMON_STATUS);
            CHECK(strstr(line, right) && strstr(line, "ENODEV"),
                  "status file does not name the device and ENODEV: %s", line);
        }
        double c = process_cpu_s(pid);
        if (c >= 0)
            cpu1 = c;
        if (waitpid(pid, &status, WNOHANG) == pid)
            break;
        usleep(50000);
    }
    double gone_s = (double)(now_ns() - t_gone) * 1e-9;
    if (hold >= 0)
        close(hold);
    if (status < 0) {
        CHECK(0, "the daemon did not exit within 20 s of the camera staying gone");
        kill(pid, SIGKILL);
        waitpid(pid, &status, 0);
    }
    CHECK(saw_lost, "the status file never said state=camera-lost");
    CHECK(WIFEXITED(status) && WEXITSTATUS(status) == 5, "exit status %d (want 5: camera lost)",
          WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status));
    /* Waiting for a camera must not spin: 3 s of retries (4 a second) cost a fraction of that. */
    double cpu = cpu1 - cpu0;
    CHECK(cpu0 >= 0 && cpu1 >= 0 && cpu < 0.5 * gone_s, "daemon CPU %.2f s in %.2f s gone", cpu,
          gone_s);
    static char err[65536];
    slurp(err, sizeof err, DAEMON_ERR);
    snprintf(want, sizeof want, "a camera is gone for over 3 s: %s", right);
    CHECK(strstr(err, want) != NULL, "no '%s' on stderr", want);
    static char line[2048];
    slurp(line, sizeof line, DAEMON_STATUS);
    CHECK(strstr(line, "state=failed") && strstr(line, right), "final status: %s", line);

    /* The previous rig, byte for byte, and no temporary file beside it. */
    size_t n_after = slurp(after, sizeof after, DAEMON_RIG);
    CHECK(n_after == n_before && !memcmp(before, after, n_before), "rig file changed (%zu -> %zu)",
          n_before, n_after);
    DIR *dir = opendir(DAEMON_DIR);
    int others = 0;
    struct dirent *e;
    while (dir && (e = readdir(dir))) {
        if (strcmp(e->d_name, ".") && strcmp(e->d_name, "..") && strcmp(e->d_name, "rig.yaml") &&
            strcmp(e->d_name, "status")) {
            printf("daemon: left beside the rig: %s\n", e->d_name);
            others++;
        }
    }
    if (dir)
        closedir(dir);
    CHECK(others == 0, "%d other files in %s", others, DAEMON_DIR);
    printf("daemon: %ld pairs watching, unplug reported after %.2f s, back after %.2f s, %ld "
           "pairs; gone for good: exit %d after %.2f s, %.2f s CPU; rig unchanged: %s; %.1f s "
           "in all\n",
           p0, lost_s, back_s, p1, WIFEXITED(status) ? WEXITSTATUS(status) : -1, gone_s, cpu,
           n_after == n_before && !memcmp(before, after, n_before) ? "yes" : "no",
           (double)(now_ns() - t_start) * 1e-9);
    /* What a supervisor reads: the daemon's lines about the camera. */
    for (const char *l = err; l && *l; l = strchr(l, '\n') ? strchr(l, '\n') + 1 : NULL) {
        size_t len = strcspn(l, "\n");
        if (memmem(l, len, "camera", 6) && memmem(l, len, "error", 5))
            printf("daemon: stderr: %.*s\n", (int)len, l);
    }
    static char out[16384];
    slurp(out, sizeof out, DAEMON_OUT);
    const char *pairs_line = strstr(out, "frame pairs");
    if (pairs_line)
        printf("daemon: stdout: %.*s\n", (int)strcspn(pairs_line, "\n"), pairs_line);
    if (failures) {
        printf("daemon stderr:\n%s\n", err);
        slurp(err, sizeof err, DAEMON_OUT);
        printf("daemon stdout:\n%s\n", err);
    }
}

int main(void)
{
    char left[64], right[64];
    setvbuf(stdout, NULL, _IOLBF, 0);
    mkdir("/tmp", 0777); /* recordings go here (the initramfs is writable) */
    if (rigcal_v4l2_find(left, sizeof left, "platform:vivid-000") != RIGCAL_STATUS_OK ||
        rigcal_v4l2_find(right, sizeof right, "platform:vivid-001") != RIGCAL_STATUS_OK) {
        printf("FAIL: vivid capture nodes not found\n");
        printf("RIGCAL-VM-RESULT checks=0 failures=1\n");
        return 1;
    }
    printf("vivid: left %s, right %s\n", left, right);
    test_vm_single_stream(left);
    test_vm_stereo_pairs(left, right);
    test_vm_record_stereo_then_replay(left, right);
    test_vm_daemon_unplug(left, right);
    test_vm_loopback_bit_exact(left, "platform:vivid-000");
    test_vm_error_injection(right);
    printf("RIGCAL-VM-RESULT checks=%d failures=%d\n", checks, failures);
    return failures ? 1 : 0;
}
