/* SPDX-License-Identifier: MIT */
/* The libcamera backend's format mapping, visible to its unit test. */
#ifndef RIGCAL_DRIVERS_LIBCAMERA_FORMATS_H
#define RIGCAL_DRIVERS_LIBCAMERA_FORMATS_H

#include <stdint.h>

#include "rigcal/capture.h"

/* The rigcal layout of libcamera's PixelFormat (fourcc, modifier); NONE if rigcal cannot read it
 * (packed raw such as R10_CSI2P, colour formats). */
rigcal_capture_pixfmt_t rigcal_libcamera_pixfmt_from_fourcc_(uint32_t fourcc, uint64_t modifier);

/* libcamera's fourcc for a rigcal layout (modifier 0); 0 when libcamera has none (Y16). */
uint32_t rigcal_libcamera_fourcc_of_(rigcal_capture_pixfmt_t pixfmt);

#endif
