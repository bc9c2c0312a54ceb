/* SPDX-License-Identifier: MIT */
/* libFuzzer entry: arbitrary bytes into one image decoder; re-encoding and decoding again must give
 * the same pixels. Built once per format with FUZZ_DECODE (the decoder), FUZZ_ENCODE (a lossless
 * encoder) and FUZZ_REDECODE (the decoder of what FUZZ_ENCODE writes): JPEG goes through PGM. */
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "imageio.h"

#if !defined(FUZZ_DECODE) || !defined(FUZZ_ENCODE) || !defined(FUZZ_REDECODE)
#error "define FUZZ_DECODE, FUZZ_ENCODE and FUZZ_REDECODE (see tests/fuzz/CMakeLists.txt)"
#endif

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

static int same_pixels(const rigcal_image_t *a, const rigcal_image_t *b)
{
    if (a->width != b->width || a->height != b->height || a->format != b->format ||
        a->bits != b->bits)
        return 0;
    size_t row = (size_t)a->width * rigcal_image_format_bytes(a->format);
    for (int32_t y = 0; y < a->height; y++)
        if (memcmp(rigcal_image_row(a, y), rigcal_image_row(b, y), row) != 0)
            return 0;
    return 1;
}

/* The same limit as test_imageio's regression inputs. A few hundred bytes can validly describe a
 * 2^28-pixel image (an arithmetic-coded JPEG found one in 129 bytes); decoding those at full size
 * takes seconds and hides everything else from the fuzzer. */
#define FUZZ_MAX_PIXELS (1 << 20)

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    rigcal_imageio_params_t params;
    rigcal_imageio_params_init(&params);
    params.max_pixels = FUZZ_MAX_PIXELS;
    rigcal_image_t image;
    char msg[256];
    rigcal_status_t st = FUZZ_DECODE(&image, data, size, &params, msg, sizeof msg);
    if (st != RIGCAL_STATUS_OK) {
        /* A failure returns no image and always says why. */
        if (image.data || image.width || !msg[0])
            __builtin_trap();
        return 0;
    }
    if (rigcal_image_check(&image) != RIGCAL_STATUS_OK || msg[0])
        __builtin_trap();
    {
        void *file;
        size_t file_size;
        if (FUZZ_ENCODE(&file, &file_size, &image, msg, sizeof msg) != RIGCAL_STATUS_OK)
            __builtin_trap();
        rigcal_image_t again;
        if (FUZZ_REDECODE(&again, file, file_size, &params, msg, sizeof msg) != RIGCAL_STATUS_OK ||
            !same_pixels(&image, &again))
            __builtin_trap();
        rigcal_image_free(&again);
        free(file);
    }
    rigcal_image_free(&image);
    return 0;
}
