/* SPDX-License-Identifier: MIT */
/* Image views: wrap, alloc/free, and rejection of inconsistent geometry. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include "rigcal/image.h"

static void test_image_wrap_is_a_view(void **state)
{
    (void)state;
    uint8_t buf[4 * 10];
    rigcal_image_t im;
    assert_int_equal(rigcal_image_wrap(&im, buf, 3, 4, 10, RIGCAL_IMAGE_GREY8, 0),
                     RIGCAL_STATUS_OK);
    assert_ptr_equal(im.data, buf);
    assert_int_equal(im.bits, 8);
    assert_ptr_equal(rigcal_image_row(&im, 2), buf + 20);
    assert_int_equal(rigcal_image_check(&im), RIGCAL_STATUS_OK);
}

static void test_image_wrap_rejects_bad_geometry(void **state)
{
    (void)state;
    uint16_t buf[64];
    rigcal_image_t im;
    assert_int_equal(rigcal_image_wrap(&im, buf, 4, 4, 7, RIGCAL_IMAGE_GREY16, 0),
                     RIGCAL_STATUS_INVAL); /* stride < row */
    assert_int_equal(rigcal_image_wrap(&im, buf, 0, 4, 8, RIGCAL_IMAGE_GREY16, 0),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_image_wrap(&im, buf, 4, 4, 8, RIGCAL_IMAGE_GREY16, 17),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_image_wrap(&im, buf, 4, 4, 8, RIGCAL_IMAGE_GREY8, 10),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_image_wrap(&im, buf, 4, 4, 8, (rigcal_image_format_t)9, 0),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_image_wrap(&im, NULL, 4, 4, 8, RIGCAL_IMAGE_GREY16, 0),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_image_wrap(&im, buf, 1 << 15, 1 << 14, 1 << 16, RIGCAL_IMAGE_GREY16, 0),
                     RIGCAL_STATUS_INVAL); /* 2^29 pixels */
    assert_int_equal(rigcal_image_wrap(&im, buf, 4, 4, 8, RIGCAL_IMAGE_GREY16, 10),
                     RIGCAL_STATUS_OK);
    assert_int_equal(im.bits, 10);
}

static void test_image_alloc_free(void **state)
{
    (void)state;
    rigcal_image_t im;
    assert_int_equal(rigcal_image_alloc(&im, 5, 3, RIGCAL_IMAGE_GREY16), RIGCAL_STATUS_OK);
    assert_int_equal(im.stride_bytes, 10);
    assert_int_equal(im.bits, 16);
    const uint16_t *row = rigcal_image_row(&im, 2);
    assert_int_equal(row[4], 0);
    rigcal_image_free(&im);
    assert_null(im.data);
    rigcal_image_free(&im);
    rigcal_image_free(NULL);
    assert_int_equal(rigcal_image_alloc(&im, -1, 3, RIGCAL_IMAGE_GREY8), RIGCAL_STATUS_INVAL);
    assert_null(im.data);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_image_wrap_is_a_view),
        cmocka_unit_test(test_image_wrap_rejects_bad_geometry),
        cmocka_unit_test(test_image_alloc_free),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
