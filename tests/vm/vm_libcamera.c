/* SPDX-License-Identifier: MIT */
/* The libcamera backend against a real kernel driver: libcamera's vimc pipeline on the vimc
 * module, inside the VM (a chroot of the host's root, so this program is linked normally). */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rigcal/capture.h"
#include "rigcal/libcamera.h"
#include "vm_check.h"

static void log_line(void *user, rigcal_log_level_t level, const char *message)
{
    (void)user;
    printf("libcamera log %d: %s\n", (int)level, message);
}

/* Frames of a running stream: geometry, sequence numbers, timestamps and their source. */
static void check_frames(rigcal_source_t *s, const rigcal_capture_config_t *cfg, int n)
{
    uint64_t last_seq = 0;
    int64_t last_ts = 0;
    int varied = 0, got = 0;
    for (int i = 0; i < n; i++) {
        rigcal_frame_t fr;
        rigcal_status_t st = rigcal_source_dequeue(s, &fr, 5000);
        CHECK(st == RIGCAL_STATUS_OK, "dequeue %d: %s %s", i, rigcal_status_name(st),
              rigcal_source_error(s));
        if (st != RIGCAL_STATUS_OK)
            return;
        got++;
        int64_t t = now_ns();
        CHECK(fr.image.width == cfg->width && fr.image.height == cfg->height &&
                  fr.image.format == RIGCAL_IMAGE_GREY8,
              "image %dx%d format %d", (int)fr.image.width, (int)fr.image.height,
              (int)fr.image.format);
        CHECK(fr.ts_source == RIGCAL_CAPTURE_TS_START_OF_EXPOSURE, "ts source %s",
              rigcal_capture_ts_source_name(fr.ts_source));
        CHECK(fr.timestamp_ns <= t && t - fr.timestamp_ns < 2000000000ll,
              "timestamp %lld is not CLOCK_MONOTONIC before %lld", (long long)fr.timestamp_ns,
              (long long)t);
        CHECK(!(fr.flags & (RIGCAL_FRAME_ERROR | RIGCAL_FRAME_SHORT)), "flags 0x%x",
              (unsigned)fr.flags);
        if (i > 0) {
            CHECK(fr.sequence == last_seq + 1 + fr.dropped_before, "sequence %llu after %llu",
                  (unsigned long long)fr.sequence, (unsigned long long)last_seq);
            CHECK(fr.timestamp_ns > last_ts, "timestamps not increasing");
        }
        const uint8_t *row = rigcal_image_row(&fr.image, fr.image.height / 2);
        for (int32_t x = 1; x < fr.image.width; x++)
            varied += row[x] != row[0];
        last_seq = fr.sequence;
        last_ts = fr.timestamp_ns;
        CHECK(rigcal_source_requeue(s, &fr) == RIGCAL_STATUS_OK, "requeue");
    }
    CHECK(varied > 0, "every luma pixel of the middle row is the same");
    printf("libcamera: %d frames %dx%d from %s, last sequence %llu\n", got, (int)cfg->width,
           (int)cfg->height, rigcal_capture_pixfmt_name(cfg->pixfmt), (unsigned long long)last_seq);
}

int main(void)
{
    setvbuf(stdout, NULL, _IOLBF, 0);
    rigcal_log_t log = {log_line, NULL, RIGCAL_LOG_WARN};
    rigcal_libcamera_t *m = NULL;
    rigcal_status_t st = rigcal_libcamera_create(&m, &log);
    CHECK(st == RIGCAL_STATUS_OK, "manager: %s", rigcal_status_name(st));
    if (st != RIGCAL_STATUS_OK) {
        printf("RIGCAL-VM-RESULT checks=%d failures=%d\n", checks, failures);
        return 1;
    }
    size_t n = rigcal_libcamera_count(m);
    char id[256] = "";
    CHECK(n == 1, "libcamera lists %zu cameras (vimc has one)", n);
    CHECK(rigcal_libcamera_id(m, 0, id, sizeof id) == RIGCAL_STATUS_OK, "id");
    printf("libcamera %s: camera \"%s\"\n", rigcal_libcamera_version(m), id);

    rigcal_source_t *s = NULL;
    CHECK(rigcal_libcamera_source_create(&s, m, id, NULL) == RIGCAL_STATUS_OK, "create");
    rigcal_source_info_t info;
    CHECK(rigcal_source_probe(s, &info) == RIGCAL_STATUS_OK, "probe: %s", rigcal_source_error(s));
    CHECK(!strcmp(info.backend, "libcamera") && strstr(info.card, "vimc"), "info %s %s",
          info.backend, info.card);
    st = rigcal_source_open(s);
    CHECK(st == RIGCAL_STATUS_OK, "open: %s %s", rigcal_status_name(st), rigcal_source_error(s));

    /* Negotiation: a grey format vimc cannot give is adjusted to one of its colour formats. */
    rigcal_capture_config_t cfg = {640, 480, RIGCAL_CAPTURE_PIXFMT_GREY, 4, 0};
    rigcal_capture_config_result_t res = RIGCAL_CAPTURE_CONFIG_INVALID;
    st = rigcal_source_try_config(s, &cfg, &res);
    CHECK(st == RIGCAL_STATUS_OK && res == RIGCAL_CAPTURE_CONFIG_ADJUSTED, "try: %s result %d %s",
          rigcal_status_name(st), (int)res, rigcal_source_error(s));
    CHECK(cfg.pixfmt == RIGCAL_CAPTURE_PIXFMT_BGR24 || cfg.pixfmt == RIGCAL_CAPTURE_PIXFMT_RGB24,
          "adjusted to %s", rigcal_capture_pixfmt_name(cfg.pixfmt));
    rigcal_capture_config_t want = {640, 480, RIGCAL_CAPTURE_PIXFMT_BGR24, 4, 0};
    cfg = want;
    st = rigcal_source_configure(s, &cfg, &res);
    CHECK(st == RIGCAL_STATUS_OK, "configure: %s %s", rigcal_status_name(st),
          rigcal_source_error(s));
    /* vimc aligns the width (640 becomes 636); the result says so. */
    CHECK(cfg.pixfmt == RIGCAL_CAPTURE_PIXFMT_BGR24 && cfg.height == 480 && cfg.width > 600 &&
              cfg.width <= 640 && (res == RIGCAL_CAPTURE_CONFIG_ADJUSTED) == (cfg.width != 640),
          "configured %dx%d %s (result %d)", (int)cfg.width, (int)cfg.height,
          rigcal_capture_pixfmt_name(cfg.pixfmt), (int)res);
    CHECK(cfg.stride_bytes >= (size_t)cfg.width * 3 && cfg.buffer_count >= 1, "stride %zu",
          cfg.stride_bytes);
    st = rigcal_source_start(s);
    CHECK(st == RIGCAL_STATUS_OK, "start: %s %s", rigcal_status_name(st), rigcal_source_error(s));
    if (st == RIGCAL_STATUS_OK)
        check_frames(s, &cfg, 12);
    /* Stop, then start again on the same buffers. */
    CHECK(rigcal_source_stop(s) == RIGCAL_STATUS_OK, "stop: %s", rigcal_source_error(s));
    st = rigcal_source_start(s);
    CHECK(st == RIGCAL_STATUS_OK, "restart: %s %s", rigcal_status_name(st), rigcal_source_error(s));
    if (st == RIGCAL_STATUS_OK)
        check_frames(s, &cfg, 4);

    /* Closed (the camera released) and opened again: the same source streams again. Unplugging
     * is not tested: libcamera reports a removal only for media devices a pipeline handler
     * registers for hot-unplug (PipelineHandler::hotplugMediaDevice), which only the UVC
     * pipeline does. After the vimc driver is unbound, libcamera 0.0.3 here logs a failed
     * QBUF (ENODEV), completes no request and reports no removal within 30 s, and its
     * Camera::stop then aborts the process (assertion queuedRequests_.empty()): vimc's stop
     * calls STREAMOFF, which fails with ENODEV before the queued buffers are given back. */
    CHECK(rigcal_source_close(s) == RIGCAL_STATUS_OK, "close");
    CHECK(!strcmp(rigcal_source_state_name(s), "closed"), "state %s", rigcal_source_state_name(s));
    st = rigcal_source_open(s);
    CHECK(st == RIGCAL_STATUS_OK, "reopen: %s %s", rigcal_status_name(st), rigcal_source_error(s));
    cfg = want;
    if (st == RIGCAL_STATUS_OK && rigcal_source_configure(s, &cfg, NULL) == RIGCAL_STATUS_OK &&
        rigcal_source_start(s) == RIGCAL_STATUS_OK)
        check_frames(s, &cfg, 3);
    else
        CHECK(0, "stream after reopen: %s", rigcal_source_error(s));
    rigcal_source_destroy(s);
    rigcal_libcamera_destroy(m);
    printf("RIGCAL-VM-RESULT checks=%d failures=%d\n", checks, failures);
    return failures ? 1 : 0;
}
