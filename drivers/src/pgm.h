/* SPDX-License-Identifier: MIT */
/* A small strict reader and writer of binary PGM (P5, 8/16 bit), the frame files of recordings. */
#ifndef RIGCAL_DRIVERS_PGM_H
#define RIGCAL_DRIVERS_PGM_H

#include <stddef.h>
#include <stdint.h>
#include <stdio.h>

#include "rigcal/image.h"
#include "rigcal/status.h"

typedef struct {
    int32_t width;
    int32_t height;
    int32_t maxval;               /* 1..65535 */
    int32_t bits;                 /* 8 for maxval < 256, else the bits maxval needs */
    rigcal_image_format_t format; /* GREY8 for maxval < 256, else GREY16 */
} rigcal_pgm_header_t;

/* Reads the header of `path`. NOTFOUND if it does not exist, IO if it cannot be read, FORMAT if
 * it is not a well-formed P5 header; `why` (capacity `why_cap`) then says what is wrong. */
rigcal_status_t rigcal_pgm_probe_(const char *path, rigcal_pgm_header_t *header, char *why,
                                  size_t why_cap);

/* Reads `path` into `dst`, whose width, height, format and bits must be the file's (else FORMAT):
 * a frame of another size in a recording is corrupt, not a new stream. 16-bit samples are big
 * endian in the file (netpbm) and host order in `dst`. A file with a sample above maxval, fewer
 * or more bytes than the header promises is FORMAT. */
rigcal_status_t rigcal_pgm_load_(const char *path, const rigcal_image_t *dst, char *why,
                                 size_t why_cap);

/* Writes `image` as P5 with maxval 2^bits - 1 to `out`. INVAL for an inconsistent image, a
 * GREY16 one with fewer than 9 bits (it would read back as 8-bit) or with a sample above
 * 2^bits - 1 (part of the file may then be written), IO on a failed write, NOMEM. */
rigcal_status_t rigcal_pgm_write_(FILE *out, const rigcal_image_t *image);

#endif
