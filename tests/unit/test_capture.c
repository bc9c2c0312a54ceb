/* SPDX-License-Identifier: MIT */
/* The frame-source interface: the state machine and argument checks every backend shares. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "rigcal/capture.h"
#include "rigcal/recording.h"

#include "frame_view.h"
#include "test_tmpdir.h"

typedef struct {
    char root[64];
    char rec[128];
} fixture_t;

/* A 4-frame recording: the replay backend is the one that runs everywhere. */
static int setup(void **state)
{
    fixture_t *f = calloc(1, sizeof *f);
    if (!f)
        return -1;
    if (test_tmpdir_make(f->root, sizeof f->root, "capture"))
        return -1;
    snprintf(f->rec, sizeof f->rec, "%s/rec", f->root);
    rigcal_recorder_t *rec;
    if (rigcal_recorder_create(&rec, f->rec, NULL) != RIGCAL_STATUS_OK)
        return -1;
    uint8_t px[6 * 4];
    for (int i = 0; i < 4; i++) {
        rigcal_frame_t fr = {0};
        memset(px, i, sizeof px);
        rigcal_image_wrap(&fr.image, px, 6, 4, 6, RIGCAL_IMAGE_GREY8, 8);
        fr.sequence = (uint64_t)i;
        fr.timestamp_ns = 1000 + i;
        if (rigcal_recorder_write(rec, &fr) != RIGCAL_STATUS_OK)
            return -1;
    }
    rigcal_recorder_destroy(rec);
    *state = f;
    return 0;
}

static int teardown(void **state)
{
    fixture_t *f = *state;
    test_tmpdir_remove(f->root);
    free(f);
    return 0;
}

/* Every call that is not valid in the source's current state returns STATE and changes
 * nothing; the error detail names the call and the state. */
static void expect_only(rigcal_source_t *s, const char *state_name, unsigned allowed)
{
    enum { PROBE = 1, OPEN = 2, TRY = 4, CONFIGURE = 8, START = 16, DEQUEUE = 32, STOP = 64 };
    rigcal_source_info_t info;
    rigcal_capture_config_t cfg = {0};
    rigcal_capture_config_result_t res;
    rigcal_frame_t fr;
    assert_string_equal(rigcal_source_state_name(s), state_name);
    if (!(allowed & PROBE))
        assert_int_equal(rigcal_source_probe(s, &info), RIGCAL_STATUS_STATE);
    if (!(allowed & OPEN)) {
        assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_STATE);
        assert_non_null(strstr(rigcal_source_error(s), "open is not valid in state"));
    }
    if (!(allowed & TRY))
        assert_int_equal(rigcal_source_try_config(s, &cfg, &res), RIGCAL_STATUS_STATE);
    if (!(allowed & CONFIGURE))
        assert_int_equal(rigcal_source_configure(s, &cfg, &res), RIGCAL_STATUS_STATE);
    if (!(allowed & START))
        assert_int_equal(rigcal_source_start(s), RIGCAL_STATUS_STATE);
    if (!(allowed & DEQUEUE)) {
        rigcal_status_t st = rigcal_source_dequeue(s, &fr, 0);
        assert_true(st == RIGCAL_STATUS_STATE || st == RIGCAL_STATUS_NODEV);
    }
    if (!(allowed & STOP))
        assert_int_equal(rigcal_source_stop(s), RIGCAL_STATUS_STATE);
    assert_string_equal(rigcal_source_state_name(s), state_name);
}

static void test_capture_state_machine(void **state)
{
    const fixture_t *f = *state;
    rigcal_source_t *s;
    assert_int_equal(rigcal_replay_source_create(&s, f->rec, NULL), RIGCAL_STATUS_OK);
    expect_only(s, "closed", 1 | 2);
    assert_int_equal(rigcal_source_close(s), RIGCAL_STATUS_STATE);
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_OK);
    expect_only(s, "open", 4 | 8);
    rigcal_capture_config_t cfg = {0};
    cfg.buffer_count = 2;
    assert_int_equal(rigcal_source_configure(s, &cfg, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(cfg.buffer_count, 2);
    expect_only(s, "configured", 4 | 8 | 16);
    assert_int_equal(rigcal_source_start(s), RIGCAL_STATUS_OK);
    expect_only(s, "streaming", 32 | 64);
    assert_int_equal(rigcal_source_stop(s), RIGCAL_STATUS_OK);
    assert_string_equal(rigcal_source_state_name(s), "configured");
    /* Restart, reach the end: FAILED, then only close (and bookkeeping requeues). */
    assert_int_equal(rigcal_source_start(s), RIGCAL_STATUS_OK);
    rigcal_frame_t fr, held;
    assert_int_equal(rigcal_source_dequeue(s, &held, 0), RIGCAL_STATUS_OK);
    assert_int_equal(held.sequence, 0); /* start rewinds a replay */
    for (int i = 1; i < 4; i++) {
        assert_int_equal(rigcal_source_dequeue(s, &fr, 0), RIGCAL_STATUS_OK);
        assert_int_equal(rigcal_source_requeue(s, &fr), RIGCAL_STATUS_OK);
    }
    assert_int_equal(rigcal_source_dequeue(s, &fr, 0), RIGCAL_STATUS_NODEV);
    expect_only(s, "failed", 0);
    assert_int_equal(rigcal_source_dequeue(s, &fr, 0), RIGCAL_STATUS_NODEV);
    assert_int_equal(rigcal_source_requeue(s, &held), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_requeue(s, &held), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_source_close(s), RIGCAL_STATUS_OK);
    expect_only(s, "closed", 1 | 2);
    /* A closed source opens again (what a replugged camera needs). */
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_configure(s, &cfg, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_start(s), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_dequeue(s, &fr, 0), RIGCAL_STATUS_OK);
    /* Close while streaming with a frame held is allowed; destroy of a streaming source too. */
    assert_int_equal(rigcal_source_close(s), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_configure(s, &cfg, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_start(s), RIGCAL_STATUS_OK);
    rigcal_source_destroy(s);
    rigcal_source_destroy(NULL);
}

static void test_capture_buffers_are_lent_and_returned(void **state)
{
    const fixture_t *f = *state;
    rigcal_source_t *s;
    assert_int_equal(rigcal_replay_source_create(&s, f->rec, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_OK);
    rigcal_capture_config_t cfg = {0};
    cfg.buffer_count = 2;
    assert_int_equal(rigcal_source_configure(s, &cfg, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_start(s), RIGCAL_STATUS_OK);
    rigcal_frame_t a, b, c;
    assert_int_equal(rigcal_source_dequeue(s, &a, 0), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_dequeue(s, &b, 0), RIGCAL_STATUS_OK);
    assert_int_not_equal(a.buffer, b.buffer);
    assert_ptr_not_equal(a.image.data, b.image.data);
    /* Both buffers lent: no third frame until one comes back. */
    assert_int_equal(rigcal_source_dequeue(s, &c, 0), RIGCAL_STATUS_STATE);
    assert_non_null(strstr(rigcal_source_error(s), "held by the caller"));
    assert_int_equal(((uint8_t *)a.image.data)[0], 0);
    assert_int_equal(((uint8_t *)b.image.data)[0], 1);
    assert_int_equal(rigcal_source_requeue(s, &a), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_requeue(s, &a), RIGCAL_STATUS_INVAL); /* twice */
    rigcal_frame_t forged = b;
    forged.buffer = 31;
    assert_int_equal(rigcal_source_requeue(s, &forged), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_source_requeue(s, NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_source_dequeue(s, &c, 0), RIGCAL_STATUS_OK);
    assert_int_equal(c.buffer, a.buffer);
    assert_int_equal(((uint8_t *)b.image.data)[0], 1); /* a held frame is never overwritten */
    assert_int_equal(((uint8_t *)c.image.data)[0], 2);
    assert_int_equal(rigcal_source_dequeue(s, NULL, 0), RIGCAL_STATUS_INVAL);
    rigcal_source_destroy(s);
}

static void test_capture_config_arguments(void **state)
{
    const fixture_t *f = *state;
    rigcal_source_t *s;
    assert_int_equal(rigcal_replay_source_create(&s, f->rec, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_OK);
    rigcal_capture_config_t cfg = {0};
    rigcal_capture_config_result_t res;
    assert_int_equal(rigcal_source_try_config(s, NULL, &res), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_source_try_config(s, &cfg, NULL), RIGCAL_STATUS_INVAL);
    cfg.buffer_count = 33;
    assert_int_equal(rigcal_source_configure(s, &cfg, &res), RIGCAL_STATUS_INVAL);
    cfg.buffer_count = 0;
    cfg.width = -1;
    assert_int_equal(rigcal_source_configure(s, &cfg, &res), RIGCAL_STATUS_INVAL);
    cfg.width = 0;
    assert_int_equal(rigcal_source_configure(s, &cfg, &res), RIGCAL_STATUS_OK);
    assert_int_equal(res, RIGCAL_CAPTURE_CONFIG_VALID); /* zeros are "anything" */
    assert_int_equal(cfg.buffer_count, 4);
    assert_int_equal(cfg.width, 6);
    assert_int_equal(cfg.pixfmt, RIGCAL_CAPTURE_PIXFMT_GREY);
    assert_int_equal(rigcal_source_probe(s, NULL), RIGCAL_STATUS_STATE);
    assert_int_equal(rigcal_source_open(NULL), RIGCAL_STATUS_INVAL);
    assert_string_equal(rigcal_source_error(NULL), "");
    rigcal_source_destroy(s);
}

static void test_capture_names(void **state)
{
    (void)state;
    assert_string_equal(rigcal_capture_pixfmt_name(RIGCAL_CAPTURE_PIXFMT_GREY), "GREY");
    assert_string_equal(rigcal_capture_pixfmt_name(RIGCAL_CAPTURE_PIXFMT_NV12), "NV12");
    assert_string_equal(rigcal_capture_pixfmt_name(RIGCAL_CAPTURE_PIXFMT_BGR24), "BGR24");
    assert_int_equal(rigcal_capture_pixfmt_bits(RIGCAL_CAPTURE_PIXFMT_RGB24), 8);
    assert_string_equal(rigcal_capture_pixfmt_name((rigcal_capture_pixfmt_t)99), "NONE");
    assert_int_equal(rigcal_capture_pixfmt_bits(RIGCAL_CAPTURE_PIXFMT_Y10), 10);
    assert_int_equal(rigcal_capture_pixfmt_bits(RIGCAL_CAPTURE_PIXFMT_Y12), 12);
    assert_int_equal(rigcal_capture_pixfmt_bits(RIGCAL_CAPTURE_PIXFMT_YUYV), 8);
    assert_int_equal(rigcal_capture_pixfmt_bits(RIGCAL_CAPTURE_PIXFMT_NONE), 0);
    assert_string_equal(rigcal_capture_ts_source_name(RIGCAL_CAPTURE_TS_START_OF_EXPOSURE),
                        "start-of-exposure");
    assert_string_equal(rigcal_capture_ts_source_name(RIGCAL_CAPTURE_TS_END_OF_FRAME),
                        "end-of-frame");
    assert_string_equal(rigcal_capture_ts_source_name((rigcal_capture_ts_source_t)7), "unknown");
    assert_string_equal(rigcal_source_state_name(NULL), "none");
}

/* The one-pass layouts: YUYV's even bytes, RGB24/BGR24 as BT.601 luma (77, 150, 29) / 256. */
static void test_capture_conversion_passes(void **state)
{
    (void)state;
    /* Two rows of two pixels, rows padded to 8 bytes: red, green / blue, white. */
    const uint8_t rgb[16] = {255, 0, 0, 0, 255, 0, 9, 9, 0, 0, 255, 255, 255, 255, 9, 9};
    const uint8_t bgr[16] = {0, 0, 255, 0, 255, 0, 9, 9, 255, 0, 0, 255, 255, 255, 9, 9};
    uint8_t out[4];
    rigcal_image_t im;
    assert_int_equal(rigcal_frame_convert_bytes_(RIGCAL_CAPTURE_PIXFMT_RGB24, 2, 2), 4);
    for (int k = 0; k < 2; k++) {
        rigcal_frame_view_(&im, k ? RIGCAL_CAPTURE_PIXFMT_BGR24 : RIGCAL_CAPTURE_PIXFMT_RGB24,
                           k ? bgr : rgb, 2, 2, 8, out);
        assert_ptr_equal(im.data, out);
        assert_int_equal(im.format, RIGCAL_IMAGE_GREY8);
        assert_int_equal(im.stride_bytes, 2);
        assert_int_equal(out[0], (77 * 255 + 128) >> 8);  /* 77 */
        assert_int_equal(out[1], (150 * 255 + 128) >> 8); /* 149 */
        assert_int_equal(out[2], (29 * 255 + 128) >> 8);  /* 29 */
        assert_int_equal(out[3], 255);                    /* the weights sum to 256 */
    }
    const uint8_t yuyv[8] = {10, 128, 20, 128, 30, 64, 40, 192};
    rigcal_frame_view_(&im, RIGCAL_CAPTURE_PIXFMT_YUYV, yuyv, 2, 2, 4, out);
    assert_memory_equal(out, ((const uint8_t[]){10, 20, 30, 40}), 4);
    /* GREY is the device's memory itself. */
    rigcal_frame_view_(&im, RIGCAL_CAPTURE_PIXFMT_GREY, rgb, 2, 2, 8, NULL);
    assert_ptr_equal(im.data, rgb);
    assert_int_equal(im.stride_bytes, 8);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_capture_state_machine),
        cmocka_unit_test(test_capture_buffers_are_lent_and_returned),
        cmocka_unit_test(test_capture_config_arguments),
        cmocka_unit_test(test_capture_names),
        cmocka_unit_test(test_capture_conversion_passes),
    };
    return cmocka_run_group_tests(tests, setup, teardown);
}
