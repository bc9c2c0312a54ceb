/* SPDX-License-Identifier: MIT */
/* Image files: PGM/PPM, PNG and JPEG decoded to grey rigcal images; PGM and PNG written atomically.
 */
#ifndef RIGCAL_IMAGEIO_H
#define RIGCAL_IMAGEIO_H

#include <stddef.h>
#include <stdint.h>

#include "rigcal/image.h"
#include "rigcal/status.h"

#ifdef __cplusplus
extern "C" {
#endif

/* ---- What every decoder does ------------------------------------------------------------------
 *
 * Output: an owned image from rigcal_image_alloc (tight stride); release it with
 * rigcal_image_free. On any failure `*out` is zeroed, so rigcal_image_free(out) is always safe and
 * no partial image is ever returned.
 *
 * Depth: 8-bit files give RIGCAL_IMAGE_GREY8 (bits 8). 16-bit files give RIGCAL_IMAGE_GREY16 in
 * host byte order: for PNM `bits` is the number of bits maxval needs (maxval 1023 -> 10) and the
 * samples are not rescaled; for PNG `bits` is 16, or the grey sBIT value (9..16) when the file
 * has one, in which case samples are shifted down to that many bits (as written by
 * rigcal_imageio_encode_png). PNM files with maxval < 255 are rescaled to 0..255
 * (round(v * 255 / maxval)) because GREY8 is always full scale.
 *
 * Colour: RGB becomes grey with the ITU-R BT.601 luma weights on the stored (gamma-encoded)
 * values, Y = round(0.299 R + 0.587 G + 0.114 B), computed exactly in integers with halves
 * rounded up, identically for PPM, PNG and RGB JPEG. YCbCr JPEGs give their Y channel, which is
 * the same luma by definition (JFIF). Gamma, colour profiles and alpha are ignored (alpha is
 * dropped, not composited). Palette images are looked up, then converted as RGB.
 *
 * Limits: no side longer than RIGCAL_IMAGEIO_MAX_SIDE and no more than params->max_pixels
 * (default RIGCAL_IMAGE_MAX_PIXELS) pixels; both are checked from the header before any pixel
 * memory is allocated (RANGE). The pixel limit is what bounds memory: a few hundred bytes of
 * arithmetic-coded JPEG or a few hundred KB of PNG can validly describe a huge image.
 *
 * Strictness: a file that decodes only with a warning is an error (FORMAT). In particular
 *   - PNM: after the raster only ASCII whitespace may follow (plain P2/P3 files may also end with
 *     `#` comments). A second, concatenated image (a Netpbm multi-image stream) is rejected, not
 *     silently dropped: which frame was meant is ambiguous. Samples above maxval are rejected.
 *     Plain P2/P3 files cut inside their last number cannot be told from a shorter number; every
 *     other truncation is detected.
 *   - PNG: any libpng warning or benign error (CRC error in an ancillary chunk, extra compressed
 *     data, ...) is an error; nothing may follow the IEND chunk.
 *   - JPEG: any libjpeg warning ("Corrupt JPEG data", "Premature end of JPEG file") is an error.
 *     After the EOI marker only padding may follow: bytes each 0x00 or 0xFF (some cameras pad
 *     files to a block size). Anything else, including a second image as in MPO
 *     stereo files, is rejected. 8-bit precision only; CMYK/YCCK JPEGs are rejected.
 *
 * Messages: `msg` (capacity `msg_size` bytes, NUL included) receives one line naming the problem,
 * e.g. "truncated PGM: expected 786432 bytes of pixels, got 1000". On success it receives "".
 * `msg` may be NULL (or `msg_size` 0): no message is written. Longer messages are truncated.
 *
 * Settings: `params` may be NULL for the defaults (rigcal_imageio_params_init); it is borrowed.
 *
 * Status: OK; INVAL for NULL `out`/`data`/`path`, bad params or a bad image to write; FORMAT for
 * malformed or unsupported data; RANGE for absurd sizes; NOMEM; IO for files that cannot be read or
 * written.
 *
 * Nothing here prints, exits or keeps global state; all calls are thread-safe on distinct
 * arguments. */

/* Longest side a decoder accepts (bounds libpng's and libjpeg's row buffers). */
#define RIGCAL_IMAGEIO_MAX_SIDE (1 << 24)

/* Largest file rigcal_imageio_read loads, bytes. */
#define RIGCAL_IMAGEIO_MAX_FILE_BYTES ((size_t)1 << 31)

/* Most memory libjpeg may use for one decode (progressive coefficient buffers), bytes. */
#define RIGCAL_IMAGEIO_JPEG_MAX_MEMORY (768L * 1024 * 1024)

/* A progressive JPEG with more scans than this is rejected (real encoders use about ten). */
#define RIGCAL_IMAGEIO_JPEG_MAX_SCANS 500

/* Decoder settings. Fill with rigcal_imageio_params_init, then change what you need. */
typedef struct {
    /* Largest image accepted, in pixels: 1..RIGCAL_IMAGE_MAX_PIXELS, default the maximum. Lower it
     * to bound a decode's memory: the image takes 1 (GREY8) or 2 (GREY16) bytes per pixel, and
     * an interlaced colour PNG or a progressive JPEG needs up to 6 more while decoding. */
    uint64_t max_pixels;
} rigcal_imageio_params_t;

/* Fills `params` with the defaults above. `params` must not be NULL. */
void rigcal_imageio_params_init(rigcal_imageio_params_t *params);

typedef enum {
    RIGCAL_IMAGEIO_UNKNOWN = 0,
    RIGCAL_IMAGEIO_PNM = 1,  /* 'P' then '2', '3', '5' or '6' */
    RIGCAL_IMAGEIO_PNG = 2,  /* the 8-byte PNG signature */
    RIGCAL_IMAGEIO_JPEG = 3, /* SOI marker FF D8 then FF */
} rigcal_imageio_format_t;

/* The file format of `size` bytes at `data` by their magic bytes (never by a file name). `data`
 * may be NULL only if `size` is 0. Returns RIGCAL_IMAGEIO_UNKNOWN when nothing matches. */
rigcal_imageio_format_t rigcal_imageio_detect(const void *data, size_t size);

/* A short name of `format`: "PNM", "PNG", "JPEG" or "unknown". Never NULL. */
const char *rigcal_imageio_format_name(rigcal_imageio_format_t format);

/* Decodes `size` bytes at `data` (borrowed for the call) into `*out`, choosing the decoder by
 * rigcal_imageio_detect. FORMAT "unknown image format" when no decoder matches. See the top of
 * this header for output, strictness, messages and status. */
rigcal_status_t rigcal_imageio_decode(rigcal_image_t *out, const void *data, size_t size,
                                      const rigcal_imageio_params_t *params, char *msg,
                                      size_t msg_size);

/* Decodes a binary (P5, P6) or plain (P2, P3) PGM/PPM, maxval 1..65535 (16-bit samples
 * big-endian, as Netpbm). Comments (`#` to end of line) are allowed between header fields and,
 * in plain files, between samples. Arguments and results as rigcal_imageio_decode. */
rigcal_status_t rigcal_imageio_decode_pnm(rigcal_image_t *out, const void *data, size_t size,
                                          const rigcal_imageio_params_t *params, char *msg,
                                          size_t msg_size);

/* Decodes a PNG of any standard type: grey, grey+alpha, RGB, RGBA (8/16 bit), palette and
 * 1/2/4-bit grey (expanded to 8 bits), interlaced or not. Ancillary chunks other than sBIT and
 * tRNS (whose transparency is then dropped with the alpha) are skipped unread, but their CRCs are
 * still checked. Arguments and results as rigcal_imageio_decode. */
rigcal_status_t rigcal_imageio_decode_png(rigcal_image_t *out, const void *data, size_t size,
                                          const rigcal_imageio_params_t *params, char *msg,
                                          size_t msg_size);

/* Decodes a baseline, extended, progressive or arithmetic-coded 8-bit JPEG, grey or colour, to
 * GREY8 with libjpeg's accurate integer IDCT. Arguments and results as rigcal_imageio_decode. */
rigcal_status_t rigcal_imageio_decode_jpeg(rigcal_image_t *out, const void *data, size_t size,
                                           const rigcal_imageio_params_t *params, char *msg,
                                           size_t msg_size);

/* Reads the file at `path` (at most RIGCAL_IMAGEIO_MAX_FILE_BYTES; pipes and other non-regular
 * files are read to their end) and decodes it as rigcal_imageio_decode. IO when it cannot be
 * opened or read (the message names the path and the system's reason), RANGE when too big. */
rigcal_status_t rigcal_imageio_read(rigcal_image_t *out, const char *path,
                                    const rigcal_imageio_params_t *params, char *msg,
                                    size_t msg_size);

/* Encodes `image` (borrowed; any stride) as a binary PGM into a new buffer: `*out_data` (release
 * with free()) of `*out_size` bytes. GREY8 gives maxval 255; GREY16 gives maxval 2^bits - 1 with
 * big-endian samples when bits >= 9, and 1-byte samples when bits <= 8 (Netpbm's rule, so such a
 * file reads back as GREY8 rescaled to 0..255). INVAL for NULL pointers, an inconsistent image
 * (rigcal_image_check) or a GREY16 pixel above 2^bits - 1; NOMEM. On failure `*out_data` is NULL
 * and `*out_size` 0. */
rigcal_status_t rigcal_imageio_encode_pgm(void **out_data, size_t *out_size,
                                          const rigcal_image_t *image, char *msg, size_t msg_size);

/* Encodes `image` as a grey PNG (8-bit for GREY8, 16-bit for GREY16) into a new buffer as
 * rigcal_imageio_encode_pgm. A GREY16 image with bits < 16 is stored with an sBIT chunk and its
 * samples scaled to the full 16-bit range (PNG's rule), which rigcal_imageio_decode_png undoes
 * exactly. Same errors as rigcal_imageio_encode_pgm. */
rigcal_status_t rigcal_imageio_encode_png(void **out_data, size_t *out_size,
                                          const rigcal_image_t *image, char *msg, size_t msg_size);

/* rigcal_imageio_encode_pgm, then rigcal_file_write_atomic (rigcal/rigfile.h). */
rigcal_status_t rigcal_imageio_write_pgm(const char *path, const rigcal_image_t *image, char *msg,
                                         size_t msg_size);

/* rigcal_imageio_encode_png, then rigcal_file_write_atomic (rigcal/rigfile.h). */
rigcal_status_t rigcal_imageio_write_png(const char *path, const rigcal_image_t *image, char *msg,
                                         size_t msg_size);

#ifdef __cplusplus
}
#endif

#endif
