/* SPDX-License-Identifier: MIT */
/* libFuzzer entry: random bytes -> a grey image (size and depth from the first bytes) -> detect. */
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "rigcal/detect.h"
#include "rigcal/image.h"
#include "rigcal/target.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

/* Layout: byte 0 picks the target and polarity, bytes 1-2 width, 3-4 height (each 1..1024),
 * byte 5 the depth (odd: GREY16 with 1..16 bits), the rest the pixels (repeated to fill). */
int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    if (size < 7)
        return 0;
    const int32_t w = 1 + ((data[1] | data[2] << 8) % 1024);
    const int32_t h = 1 + ((data[3] | data[4] << 8) % 1024);
    const int grey16 = data[5] & 1;
    const int32_t bits = grey16 ? 1 + (data[5] >> 1) % 16 : 8;
    const uint8_t *pix = data + 6;
    const size_t npix = size - 6;
    rigcal_image_t im;
    if (rigcal_image_alloc(&im, w, h, grey16 ? RIGCAL_IMAGE_GREY16 : RIGCAL_IMAGE_GREY8) !=
        RIGCAL_STATUS_OK)
        return 0;
    im.bits = bits;
    size_t k = 0;
    for (int32_t y = 0; y < h; y++) {
        uint8_t *r = rigcal_image_row(&im, y);
        for (int32_t x = 0; x < w; x++, k++) {
            if (grey16) {
                const uint16_t v = (uint16_t)(pix[(2 * k) % npix] | pix[(2 * k + 1) % npix] << 8);
                ((uint16_t *)(void *)r)[x] = (uint16_t)(v & ((1u << bits) - 1));
            } else {
                r[x] = pix[k % npix];
            }
        }
    }
    static const char *const specs[4] = {"cumcm2008", "agrid:4x11:20:6", "grid:7x7:25:7.5",
                                         "hex:5x6:20:5"};
    rigcal_target_t *target = NULL;
    rigcal_target_error_t err;
    if (rigcal_target_from_spec(&target, &err, specs[data[0] % 4]) != RIGCAL_STATUS_OK) {
        rigcal_image_free(&im);
        return 0;
    }
    rigcal_detect_params_t p;
    rigcal_detect_params_init(&p);
    p.light_blobs = (data[0] >> 2) % 3 - 1;
    rigcal_detector_t *det = NULL;
    if (rigcal_detector_create(&det, target, &p) == RIGCAL_STATUS_OK) {
        rigcal_detect_point_t pts[64];
        rigcal_detect_result_t res;
        rigcal_detect_stats_t st;
        const rigcal_status_t s = rigcal_detect(pts, 64, &res, det, &im, NULL, &st);
        /* Invariants a fuzzer can check: a processed image reports consistently. */
        if (s == RIGCAL_STATUS_OK && (res.n_points > 64 || res.n_points != res.n_needed ||
                                      memchr(res.reason, 0, sizeof res.reason) == NULL))
            abort();
        rigcal_detector_destroy(det);
    }
    rigcal_target_destroy(target);
    rigcal_image_free(&im);
    return 0;
}
