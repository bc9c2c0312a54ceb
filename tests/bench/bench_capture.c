/* SPDX-License-Identifier: MIT */
/* Capture figures: thread CPU time per 1280x960 frame from a device buffer to the grey view the
 * detector reads, per pixel layout: GREY/NV12/Y1x are views (no copy), YUYV one luma pass, and
 * the byte-order pass 16-bit layouts take on big-endian hosts (forced here, on any host). */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "frame_view.h"
#include "rigcal/capture.h"

enum { W = 1280, H = 960 };

static double cpu_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

/* A sum of the view's pixels' first row and last row: the result depends on the view, so the
 * work cannot be optimised away, and a wrong view shows as a wrong checksum. */
static uint64_t touch(const rigcal_image_t *im)
{
    uint64_t s = 0;
    size_t n = (size_t)im->width * rigcal_image_format_bytes(im->format);
    const uint8_t *a = rigcal_image_row(im, 0), *b = rigcal_image_row(im, im->height - 1);
    for (size_t i = 0; i < n; i++)
        s += a[i] + b[i];
    return s;
}

/* Median and minimum CPU ns per frame over `frames` frames cycling through `n_bufs` buffers
 * (so a conversion reads memory that is not all in cache, as with a real driver). */
static int bench(const char *label, rigcal_capture_pixfmt_t pixfmt, int force_pass, int frames)
{
    enum { N_BUFS = 4 };
    size_t stride = (size_t)W * rigcal_frame_plane0_bpp_(pixfmt);
    size_t bytes = stride * H;
    if (pixfmt == RIGCAL_CAPTURE_PIXFMT_NV12)
        bytes += stride * H / 2; /* the chroma plane the view leaves alone */
    uint8_t *bufs[N_BUFS];
    for (int b = 0; b < N_BUFS; b++) {
        bufs[b] = malloc(bytes);
        if (!bufs[b])
            return 1;
        for (size_t i = 0; i < bytes; i++)
            bufs[b][i] = (uint8_t)(i * 7 + (size_t)b);
        if (rigcal_frame_plane0_bpp_(pixfmt) == 2 && pixfmt != RIGCAL_CAPTURE_PIXFMT_YUYV)
            for (size_t i = 1; i < bytes; i += 2)
                bufs[b][i] &= (uint8_t)((1u << (rigcal_capture_pixfmt_bits(pixfmt) - 8)) - 1);
    }
    size_t conv_bytes = rigcal_frame_convert_bytes_(pixfmt, W, H);
    if (force_pass)
        conv_bytes = (size_t)W * H * 2;
    uint8_t *conv = conv_bytes ? malloc(conv_bytes) : NULL;
    double *t = malloc(sizeof *t * (size_t)frames);
    if (!t || (conv_bytes && !conv))
        return 1;
    uint64_t check = 0;
    int is_view = 1;
    for (int i = 0; i < frames; i++) {
        rigcal_image_t im;
        const uint8_t *base = bufs[i % N_BUFS];
        double t0 = cpu_ns();
        rigcal_frame_view_(&im, pixfmt, base, W, H, stride, conv);
        t[i] = cpu_ns() - t0;
        is_view &= im.data == base;
        check += touch(&im);
    }
    qsort(t, (size_t)frames, sizeof *t, cmp_double);
    double med = t[frames / 2], best = t[0];
    char rate[32] = "-"; /* a view moves no pixels: a rate would only measure the clock */
    if (!is_view)
        snprintf(rate, sizeof rate, "%.0f", (double)W * H / med * 1e3);
    printf("%-26s %-10s %10.0f %10.0f %9s  %016llx\n", label, is_view ? "view" : "one pass", med,
           best, rate, (unsigned long long)check);
    for (int b = 0; b < N_BUFS; b++)
        free(bufs[b]);
    free(conv);
    free(t);
    return 0;
}

int main(int argc, char **argv)
{
    int quick = argc > 1 && !strcmp(argv[1], "--quick");
    int frames = quick ? 5 : 400;
    printf("bench_capture: %dx%d frames, thread CPU time (CLOCK_THREAD_CPUTIME_ID) per frame from "
           "the device buffer to the grey view, %d frames each\n",
           W, H, frames);
    printf("%-26s %-10s %10s %10s %9s  %s\n", "layout", "kind", "median ns", "min ns", "Mpx/s",
           "checksum");
    int rc = 0;
    rc |= bench("GREY", RIGCAL_CAPTURE_PIXFMT_GREY, 0, frames);
    rc |= bench("NV12 (luma plane)", RIGCAL_CAPTURE_PIXFMT_NV12, 0, frames);
    rc |= bench("Y10", RIGCAL_CAPTURE_PIXFMT_Y10, 0, frames);
    rc |= bench("Y12", RIGCAL_CAPTURE_PIXFMT_Y12, 0, frames);
    rc |= bench("Y16", RIGCAL_CAPTURE_PIXFMT_Y16, 0, frames);
    rc |= bench("YUYV (luma pass)", RIGCAL_CAPTURE_PIXFMT_YUYV, 0, frames);
    rc |= bench("RGB24 (BT.601 luma pass)", RIGCAL_CAPTURE_PIXFMT_RGB24, 0, frames);
    rc |= bench("BGR24 (BT.601 luma pass)", RIGCAL_CAPTURE_PIXFMT_BGR24, 0, frames);
    rc |= bench("Y10 (big-endian pass)", RIGCAL_CAPTURE_PIXFMT_Y10, 1, frames);
    rc |= bench("Y12 (big-endian pass)", RIGCAL_CAPTURE_PIXFMT_Y12, 1, frames);
    rc |= bench("Y16 (big-endian pass)", RIGCAL_CAPTURE_PIXFMT_Y16, 1, frames);
    return rc;
}
