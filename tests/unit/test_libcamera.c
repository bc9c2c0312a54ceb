/* SPDX-License-Identifier: MIT */
/* The libcamera backend without a camera: format mapping, the manager rule, lookups, states.
 * Streaming from a real camera (libcamera's vimc pipeline) is tested in the VM suite. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <string.h>

#include "libcamera_formats.h"
#include "rigcal/capture.h"
#include "rigcal/libcamera.h"

#define FOURCC(a, b, c, d)                                                                         \
    ((uint32_t)(a) | (uint32_t)(b) << 8 | (uint32_t)(c) << 16 | (uint32_t)(d) << 24)

/* libcamera's format modifier for MIPI CSI-2 packing (fourcc_mod_code(MIPI, 1)). */
#define MOD_CSI2P ((11ull << 56) | 1ull)

static void test_libcamera_format_mapping(void **state)
{
    (void)state;
    assert_int_equal(rigcal_libcamera_pixfmt_from_fourcc_(FOURCC('R', '8', ' ', ' '), 0),
                     RIGCAL_CAPTURE_PIXFMT_GREY);
    assert_int_equal(rigcal_libcamera_pixfmt_from_fourcc_(FOURCC('R', '1', '0', ' '), 0),
                     RIGCAL_CAPTURE_PIXFMT_Y10);
    assert_int_equal(rigcal_libcamera_pixfmt_from_fourcc_(FOURCC('R', '1', '2', ' '), 0),
                     RIGCAL_CAPTURE_PIXFMT_Y12);
    assert_int_equal(rigcal_libcamera_pixfmt_from_fourcc_(FOURCC('Y', 'U', 'Y', 'V'), 0),
                     RIGCAL_CAPTURE_PIXFMT_YUYV);
    assert_int_equal(rigcal_libcamera_pixfmt_from_fourcc_(FOURCC('N', 'V', '1', '2'), 0),
                     RIGCAL_CAPTURE_PIXFMT_NV12);
    /* Packed 10-bit raw has the same fourcc as R10 but another layout: not readable. */
    assert_int_equal(rigcal_libcamera_pixfmt_from_fourcc_(FOURCC('R', '1', '0', ' '), MOD_CSI2P),
                     RIGCAL_CAPTURE_PIXFMT_NONE);
    /* libcamera's RGB888 (DRM order: B, G, R in memory) is V4L2's BGR24, and BGR888 is RGB24. */
    assert_int_equal(rigcal_libcamera_pixfmt_from_fourcc_(FOURCC('R', 'G', '2', '4'), 0),
                     RIGCAL_CAPTURE_PIXFMT_BGR24);
    assert_int_equal(rigcal_libcamera_pixfmt_from_fourcc_(FOURCC('B', 'G', '2', '4'), 0),
                     RIGCAL_CAPTURE_PIXFMT_RGB24);
    /* Bayer and 32-bit RGB are not read. */
    assert_int_equal(rigcal_libcamera_pixfmt_from_fourcc_(FOURCC('X', 'R', '2', '4'), 0),
                     RIGCAL_CAPTURE_PIXFMT_NONE);
    assert_int_equal(rigcal_libcamera_pixfmt_from_fourcc_(FOURCC('B', 'A', '8', '1'), 0),
                     RIGCAL_CAPTURE_PIXFMT_NONE);
    /* Every mapped layout maps back; Y16 has no libcamera format. */
    const rigcal_capture_pixfmt_t mapped[] = {
        RIGCAL_CAPTURE_PIXFMT_GREY,  RIGCAL_CAPTURE_PIXFMT_Y10,  RIGCAL_CAPTURE_PIXFMT_Y12,
        RIGCAL_CAPTURE_PIXFMT_YUYV,  RIGCAL_CAPTURE_PIXFMT_NV12, RIGCAL_CAPTURE_PIXFMT_RGB24,
        RIGCAL_CAPTURE_PIXFMT_BGR24,
    };
    for (size_t i = 0; i < sizeof mapped / sizeof mapped[0]; i++)
        assert_int_equal(
            rigcal_libcamera_pixfmt_from_fourcc_(rigcal_libcamera_fourcc_of_(mapped[i]), 0),
            mapped[i]);
    assert_int_equal(rigcal_libcamera_fourcc_of_(RIGCAL_CAPTURE_PIXFMT_Y16), 0);
    assert_int_equal(rigcal_libcamera_fourcc_of_(RIGCAL_CAPTURE_PIXFMT_NONE), 0);
}

/* A manager, or a skip when libcamera cannot start here at all. */
static rigcal_libcamera_t *manager_or_skip(void)
{
    rigcal_libcamera_t *m = NULL;
    rigcal_status_t st = rigcal_libcamera_create(&m, NULL);
    if (st == RIGCAL_STATUS_IO)
        skip();
    assert_int_equal(st, RIGCAL_STATUS_OK);
    return m;
}

static void test_libcamera_one_manager_per_process(void **state)
{
    (void)state;
    rigcal_libcamera_t *m = manager_or_skip();
    rigcal_libcamera_t *second = (rigcal_libcamera_t *)1;
    /* libcamera itself would abort the process here. */
    assert_int_equal(rigcal_libcamera_create(&second, NULL), RIGCAL_STATUS_STATE);
    assert_null(second);
    assert_non_null(strstr(rigcal_libcamera_version(m), RIGCAL_LIBCAMERA_PKG_VERSION));
    rigcal_libcamera_destroy(m);
    /* Once it is gone a new one may start. */
    m = manager_or_skip();
    rigcal_libcamera_destroy(m);
    rigcal_libcamera_destroy(NULL);
    assert_string_equal(rigcal_libcamera_version(NULL), "");
    assert_int_equal(rigcal_libcamera_create(NULL, NULL), RIGCAL_STATUS_INVAL);
}

static void test_libcamera_lookups_check_arguments(void **state)
{
    (void)state;
    rigcal_libcamera_t *m = manager_or_skip();
    size_t n = rigcal_libcamera_count(m);
    char id[256];
    assert_int_equal(rigcal_libcamera_id(m, n, id, sizeof id), RIGCAL_STATUS_NOTFOUND);
    assert_int_equal(rigcal_libcamera_id(NULL, 0, id, sizeof id), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_libcamera_id(m, 0, NULL, 8), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_libcamera_id(m, 0, id, 0), RIGCAL_STATUS_INVAL);
    if (n > 0) {
        assert_int_equal(rigcal_libcamera_id(m, 0, id, sizeof id), RIGCAL_STATUS_OK);
        assert_int_equal(rigcal_libcamera_id(m, 0, id, 1), RIGCAL_STATUS_RANGE);
    }
    assert_int_equal(rigcal_libcamera_count(NULL), 0);
    rigcal_source_t *s = (rigcal_source_t *)1;
    assert_int_equal(rigcal_libcamera_source_create(&s, NULL, "x", NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_libcamera_source_create(&s, m, "", NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_libcamera_source_create(&s, m, NULL, NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_libcamera_source_create(NULL, m, "x", NULL), RIGCAL_STATUS_INVAL);
    rigcal_libcamera_destroy(m);
}

/* A camera libcamera does not list: NOTFOUND naming it, the source stays CLOSED and usable. */
static void test_libcamera_unknown_camera_is_not_found(void **state)
{
    (void)state;
    rigcal_libcamera_t *m = manager_or_skip();
    rigcal_libcamera_params_t p;
    rigcal_libcamera_params_init(&p);
    p.camera = 1;
    rigcal_source_t *s = NULL;
    assert_int_equal(rigcal_libcamera_source_create(&s, m, "/base/no/such/camera", &p),
                     RIGCAL_STATUS_OK);
    rigcal_source_info_t info;
    assert_int_equal(rigcal_source_probe(s, &info), RIGCAL_STATUS_NOTFOUND);
    assert_non_null(strstr(rigcal_source_error(s), "/base/no/such/camera"));
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_NOTFOUND);
    assert_string_equal(rigcal_source_state_name(s), "closed");
    rigcal_capture_config_t cfg = {0};
    rigcal_capture_config_result_t res;
    assert_int_equal(rigcal_source_try_config(s, &cfg, &res), RIGCAL_STATUS_STATE);
    assert_int_equal(rigcal_source_configure(s, &cfg, &res), RIGCAL_STATUS_STATE);
    assert_int_equal(rigcal_source_start(s), RIGCAL_STATUS_STATE);
    rigcal_frame_t fr;
    assert_int_equal(rigcal_source_dequeue(s, &fr, 0), RIGCAL_STATUS_STATE);
    assert_int_equal(rigcal_source_stop(s), RIGCAL_STATUS_STATE);
    assert_int_equal(rigcal_source_close(s), RIGCAL_STATUS_STATE);
    /* A second attempt behaves the same (nothing half-acquired is left behind). */
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_NOTFOUND);
    rigcal_source_destroy(s);
    rigcal_libcamera_destroy(m);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_libcamera_format_mapping),
        cmocka_unit_test(test_libcamera_one_manager_per_process),
        cmocka_unit_test(test_libcamera_lookups_check_arguments),
        cmocka_unit_test(test_libcamera_unknown_camera_is_not_found),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
