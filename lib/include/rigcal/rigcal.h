/* SPDX-License-Identifier: MIT */
/* Umbrella header: the whole rigcal core API. */
#ifndef RIGCAL_RIGCAL_H
#define RIGCAL_RIGCAL_H

#include "rigcal/calib.h"
#include "rigcal/camera.h"
#include "rigcal/detect.h"
#include "rigcal/image.h"
#include "rigcal/rigfile.h"
#include "rigcal/status.h"
#include "rigcal/stereo.h"
#include "rigcal/target.h"
#include "rigcal/triangulate.h"

#endif
