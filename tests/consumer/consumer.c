/* SPDX-License-Identifier: MIT */
/* Uses the installed headers and library: projects a point and reads back a status string. */
#include <stdio.h>
#include <string.h>

#include "rigcal/rigcal.h"

int main(void)
{
    rigcal_camera_t cam;
    if (rigcal_camera_init(&cam, RIGCAL_MODEL_BROWN5, 1024, 768, 1577, 1577, 511.5, 383.5))
        return 1;
    const double X[3] = {0, 0, 1000};
    double uv[2];
    if (rigcal_camera_project(uv, NULL, NULL, &cam, X) != RIGCAL_STATUS_OK)
        return 1;
    if (uv[0] != 511.5 || uv[1] != 383.5)
        return 1;
    if (strcmp(rigcal_strerror(RIGCAL_STATUS_NOMEM), "out of memory") != 0)
        return 1;
    printf("consumer: ok (%.1f, %.1f)\n", uv[0], uv[1]);
    return 0;
}
