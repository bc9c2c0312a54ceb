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

#include <linux/videodev2.h>

#include "rigcal/capture.h"
#include "rigcal/sync.h"
#include "rigcal/v4l2.h"

/* No cmocka here: the program must link statically and run with nothing but the kernel. Each
 * check prints one line; the summary line is what run-vm-tests.sh parses. */
static int failures;
static int checks;

#define CHECK(cond, ...)                                                                           \
    do {                                                                                           \
        checks++;                                                                                  \
        if (!(cond)) {                                                                             \
            failures++;                                                                            \
            printf("FAIL %s:%d: %s: ", __func__, __LINE__, #cond);                                 \
            printf(__VA_ARGS__);                                                                   \
            printf("\n");                                                                          \
        }                                                                                          \
    } while (0)

static int64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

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
            rigcal_stereo_pair_t pair;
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

int main(void)
{
    char left[64], right[64];
    setvbuf(stdout, NULL, _IOLBF, 0);
    if (rigcal_v4l2_find(left, sizeof left, "platform:vivid-000") != RIGCAL_STATUS_OK ||
        rigcal_v4l2_find(right, sizeof right, "platform:vivid-001") != RIGCAL_STATUS_OK) {
        printf("FAIL: vivid capture nodes not found\n");
        printf("RIGCAL-VM-RESULT checks=0 failures=1\n");
        return 1;
    }
    printf("vivid: left %s, right %s\n", left, right);
    test_vm_single_stream(left);
    test_vm_stereo_pairs(left, right);
    test_vm_error_injection(right);
    printf("RIGCAL-VM-RESULT checks=%d failures=%d\n", checks, failures);
    return failures ? 1 : 0;
}
