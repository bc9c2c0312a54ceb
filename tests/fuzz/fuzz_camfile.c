/* SPDX-License-Identifier: MIT */
/* libFuzzer entry: arbitrary bytes as a camera file (the FileStorage YAML reader). */
#include <stddef.h>
#include <stdint.h>

#include "rigcal/rigfile.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    rigcal_camera_t camera;
    rigcal_camera_info_t info;
    rigcal_file_error_t error;
    rigcal_status_t st =
        rigcal_camera_file_parse(&camera, &info, &error, (const char *)data, size);
    /* A camera that parses must be one the library accepts everywhere else. */
    if (st == RIGCAL_STATUS_OK && rigcal_camera_check(&camera) != RIGCAL_STATUS_OK)
        __builtin_trap();
    return 0;
}
