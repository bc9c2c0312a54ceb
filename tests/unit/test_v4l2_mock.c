/* SPDX-License-Identifier: MIT */
/* V4L2 backend error paths the kernel cannot produce on demand, through -Wl,--wrap system calls. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <time.h>
#include <unistd.h>

#include <linux/videodev2.h>

#include "rigcal/capture.h"
#include "rigcal/v4l2.h"

/* The wrapped calls. Every call that does not concern the fake device passes through to the
 * real one (STYLE 13), so the test binary's own files, and libc, behave normally. */
/* The project builds with _FILE_OFFSET_BITS=64, so glibc's headers turn the driver's open() and
 * mmap() into open64() and mmap64(): those are the symbols to wrap, on 32- and 64-bit alike. */
int __real_open64(const char *path, int flags, ...);
int __real_close(int fd);
int __real_ioctl(int fd, unsigned long request, ...);
int __real_poll(struct pollfd *fds, nfds_t n, int timeout);
void *__real_mmap64(void *addr, size_t len, int prot, int flags, int fd, off_t off);
int __real_munmap(void *addr, size_t len);
int __wrap_open64(const char *path, int flags, ...);
int __wrap_close(int fd);
int __wrap_ioctl(int fd, unsigned long request, ...);
int __wrap_poll(struct pollfd *fds, nfds_t n, int timeout);
void *__wrap_mmap64(void *addr, size_t len, int prot, int flags, int fd, off_t off);
int __wrap_munmap(void *addr, size_t len);

#define FAKE_PATH "/dev/rigcal-fake-video"
#define MAX_BUFS 8
#define BUF_OFFSET(i, p) ((off_t)(i)*0x100000 + (off_t)(p)*0x10000)

/* A small model of a capture driver, with knobs for the faults the tests inject. */
typedef struct {
    /* device */
    int fd; /* a real descriptor (of /dev/null) standing for the device; -1 when closed */
    int opens;
    uint32_t caps;
    int mplane;
    int gone; /* unplugged: every call fails with ENODEV */
    /* format */
    uint32_t fourcc, width, height, bytesperline, num_planes;
    uint32_t pad_bytes;             /* bytesperline = width * bpp + pad */
    uint32_t max_width, max_height; /* S_FMT/TRY_FMT clamp to these */
    uint32_t answer_fourcc;         /* nonzero: the driver replaces any format by it */
    /* buffers */
    uint32_t n_bufs, grant; /* grant: most buffers REQBUFS gives (0: 8) */
    uint8_t *mem[MAX_BUFS][2];
    size_t len[MAX_BUFS][2];
    int mapped; /* live mappings of fake buffers */
    int queued[MAX_BUFS];
    uint32_t fifo[64], fifo_head, fifo_n;
    int streaming;
    /* per frame */
    uint32_t sequence;
    uint32_t skip_every;      /* every Nth frame is dropped by the "hardware" */
    uint32_t ts_flags;        /* V4L2_BUF_FLAG_TIMESTAMP_* | TSTAMP_SRC_* */
    uint32_t error_every;     /* every Nth frame carries V4L2_BUF_FLAG_ERROR */
    uint32_t short_bytesused; /* nonzero: DQBUF reports this bytesused */
    uint32_t short_length;    /* nonzero: QUERYBUF reports this length */
    uint32_t frames_delivered;
    double expose_cpu_ns; /* CPU the fake spends writing pixels, to subtract from timings */
    int gone_after;       /* unplug after this many frames (0: never) */
    int starve;           /* no frame becomes ready: poll times out */
    /* fault injection */
    int eintr_dqbuf, eintr_poll, eintr_qbuf, eagain_dqbuf;
    int fail_querybuf_at, fail_mmap_at, fail_streamon, fail_qbuf_at; /* 1-based; 0: never */
    int mmap_calls, qbuf_calls, querybuf_calls;
    int reqbufs_zero; /* REQBUFS(0) calls: the release the teardown owes */
} fake_t;

static fake_t fake;

static void fake_reset(void)
{
    for (uint32_t i = 0; i < MAX_BUFS; i++)
        for (int p = 0; p < 2; p++)
            free(fake.mem[i][p]);
    memset(&fake, 0, sizeof fake);
    fake.fd = -1;
    fake.caps = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_STREAMING;
    fake.fourcc = V4L2_PIX_FMT_GREY;
    fake.width = 64;
    fake.height = 48;
    fake.num_planes = 1;
    fake.pad_bytes = 16;
    fake.max_width = 4096;
    fake.max_height = 4096;
    fake.ts_flags = V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC | V4L2_BUF_FLAG_TSTAMP_SRC_SOE;
}

static uint32_t bpp_of(uint32_t fourcc)
{
    return fourcc == V4L2_PIX_FMT_GREY || fourcc == V4L2_PIX_FMT_NV12 ||
                   fourcc == V4L2_PIX_FMT_NV12M
               ? 1
               : 2;
}

static int is_known(uint32_t f)
{
    return f == V4L2_PIX_FMT_GREY || f == V4L2_PIX_FMT_Y10 || f == V4L2_PIX_FMT_Y12 ||
           f == V4L2_PIX_FMT_Y16 || f == V4L2_PIX_FMT_YUYV || f == V4L2_PIX_FMT_NV12 ||
           f == V4L2_PIX_FMT_NV12M;
}

/* What the driver would set for a requested format: clamps, strides, plane sizes. */
static void fake_negotiate(struct v4l2_format *f, int apply)
{
    uint32_t w, h, fourcc;
    if (fake.mplane) {
        w = f->fmt.pix_mp.width, h = f->fmt.pix_mp.height, fourcc = f->fmt.pix_mp.pixelformat;
    } else {
        w = f->fmt.pix.width, h = f->fmt.pix.height, fourcc = f->fmt.pix.pixelformat;
    }
    if (fake.answer_fourcc)
        fourcc = fake.answer_fourcc;
    else if (!is_known(fourcc))
        fourcc = V4L2_PIX_FMT_GREY;
    if (fake.mplane && fourcc == V4L2_PIX_FMT_NV12)
        fourcc = V4L2_PIX_FMT_NV12M;
    w = w > fake.max_width ? fake.max_width : w < 16 ? 16 : w;
    h = h > fake.max_height ? fake.max_height : h < 16 ? 16 : h;
    uint32_t bpl = w * bpp_of(fourcc) + fake.pad_bytes;
    uint32_t planes = fourcc == V4L2_PIX_FMT_NV12M ? 2 : 1;
    uint32_t size0 = bpl * h + (fourcc == V4L2_PIX_FMT_NV12 ? bpl * h / 2 : 0);
    memset(&f->fmt, 0, sizeof f->fmt);
    if (fake.mplane) {
        f->fmt.pix_mp.width = w;
        f->fmt.pix_mp.height = h;
        f->fmt.pix_mp.pixelformat = fourcc;
        f->fmt.pix_mp.num_planes = (uint8_t)planes;
        f->fmt.pix_mp.field = V4L2_FIELD_NONE;
        for (uint32_t p = 0; p < planes; p++) {
            f->fmt.pix_mp.plane_fmt[p].bytesperline = bpl;
            f->fmt.pix_mp.plane_fmt[p].sizeimage = p == 0 ? size0 : bpl * h / 2;
        }
    } else {
        f->fmt.pix.width = w;
        f->fmt.pix.height = h;
        f->fmt.pix.pixelformat = fourcc;
        f->fmt.pix.bytesperline = bpl;
        f->fmt.pix.sizeimage = size0;
        f->fmt.pix.field = V4L2_FIELD_NONE;
    }
    if (apply) {
        fake.width = w, fake.height = h, fake.fourcc = fourcc, fake.bytesperline = bpl;
        fake.num_planes = planes;
    }
}

static size_t plane_size(uint32_t p)
{
    size_t bpl = fake.width * bpp_of(fake.fourcc) + fake.pad_bytes;
    if (fake.fourcc == V4L2_PIX_FMT_NV12M)
        return p == 0 ? bpl * fake.height : bpl * fake.height / 2;
    return bpl * fake.height + (fake.fourcc == V4L2_PIX_FMT_NV12 ? bpl * fake.height / 2 : 0);
}

/* The pixel value the fake sensor gives luma sample (x, y) of frame `seq`. */
static uint32_t luma_at(uint32_t seq, uint32_t x, uint32_t y)
{
    return (seq * 7 + x * 3 + y * 5) & 0x3ff;
}

static void fake_expose(uint32_t index, uint32_t seq)
{
    uint8_t *m = fake.mem[index][0];
    size_t bpl = fake.width * bpp_of(fake.fourcc) + fake.pad_bytes;
    for (uint32_t y = 0; y < fake.height; y++) {
        uint8_t *row = m + y * bpl;
        for (uint32_t x = 0; x < fake.width; x++) {
            uint32_t v = luma_at(seq, x, y);
            switch (fake.fourcc) {
            case V4L2_PIX_FMT_YUYV:
                row[2 * x] = (uint8_t)v;
                row[2 * x + 1] = 0x80;
                break;
            case V4L2_PIX_FMT_Y10:
            case V4L2_PIX_FMT_Y12:
            case V4L2_PIX_FMT_Y16:
                row[2 * x] = (uint8_t)v;
                row[2 * x + 1] = (uint8_t)(v >> 8);
                break;
            default:
                row[x] = (uint8_t)v;
            }
        }
    }
}

static int fail_with(int e)
{
    errno = e;
    return -1;
}

static int fake_ioctl(unsigned long request, void *arg)
{
    if (fake.gone)
        return fail_with(ENODEV);
    switch (request) {
    case VIDIOC_QUERYCAP: {
        struct v4l2_capability *c = arg;
        memset(c, 0, sizeof *c);
        snprintf((char *)c->driver, sizeof c->driver, "fake");
        snprintf((char *)c->card, sizeof c->card, "Fake camera");
        snprintf((char *)c->bus_info, sizeof c->bus_info, "platform:fake-000");
        c->capabilities = fake.caps | V4L2_CAP_DEVICE_CAPS;
        c->device_caps = fake.caps;
        return 0;
    }
    case VIDIOC_G_FMT: {
        struct v4l2_format *f = arg;
        uint32_t want =
            fake.mplane ? V4L2_BUF_TYPE_VIDEO_CAPTURE_MPLANE : V4L2_BUF_TYPE_VIDEO_CAPTURE;
        if (f->type != want)
            return fail_with(EINVAL);
        if (fake.mplane) {
            f->fmt.pix_mp.width = fake.width, f->fmt.pix_mp.height = fake.height;
            f->fmt.pix_mp.pixelformat = fake.fourcc;
        } else {
            f->fmt.pix.width = fake.width, f->fmt.pix.height = fake.height;
            f->fmt.pix.pixelformat = fake.fourcc;
        }
        fake_negotiate(f, 0);
        return 0;
    }
    case VIDIOC_TRY_FMT:
        fake_negotiate(arg, 0);
        return 0;
    case VIDIOC_S_FMT:
        if (fake.n_bufs)
            return fail_with(EBUSY);
        fake_negotiate(arg, 1);
        return 0;
    case VIDIOC_REQBUFS: {
        struct v4l2_requestbuffers *r = arg;
        if (fake.streaming)
            return fail_with(EBUSY);
        if (fake.mapped)
            return fail_with(EBUSY); /* as vb2: buffers still mapped cannot be freed */
        for (uint32_t i = 0; i < MAX_BUFS; i++)
            for (int p = 0; p < 2; p++) {
                free(fake.mem[i][p]);
                fake.mem[i][p] = NULL;
            }
        uint32_t max = fake.grant ? fake.grant : MAX_BUFS;
        fake.n_bufs = r->count > max ? max : r->count;
        if (r->count == 0)
            fake.reqbufs_zero++;
        for (uint32_t i = 0; i < fake.n_bufs; i++)
            for (uint32_t p = 0; p < fake.num_planes; p++) {
                fake.len[i][p] = plane_size(p);
                fake.mem[i][p] = calloc(1, fake.len[i][p]);
            }
        memset(fake.queued, 0, sizeof fake.queued);
        r->count = fake.n_bufs;
        return 0;
    }
    case VIDIOC_QUERYBUF: {
        struct v4l2_buffer *b = arg;
        if (++fake.querybuf_calls == fake.fail_querybuf_at)
            return fail_with(EINVAL);
        if (b->index >= fake.n_bufs)
            return fail_with(EINVAL);
        uint32_t len0 = fake.short_length ? fake.short_length : (uint32_t)fake.len[b->index][0];
        if (fake.mplane) {
            assert_true(b->length >= fake.num_planes);
            for (uint32_t p = 0; p < fake.num_planes; p++) {
                b->m.planes[p].length = p == 0 ? len0 : (uint32_t)fake.len[b->index][p];
                b->m.planes[p].m.mem_offset = (uint32_t)BUF_OFFSET(b->index, p);
            }
            b->length = fake.num_planes;
        } else {
            b->length = len0;
            b->m.offset = (uint32_t)BUF_OFFSET(b->index, 0);
        }
        return 0;
    }
    case VIDIOC_QBUF: {
        struct v4l2_buffer *b = arg;
        ++fake.qbuf_calls;
        if (fake.eintr_qbuf > 0) {
            fake.eintr_qbuf--;
            return fail_with(EINTR);
        }
        if (fake.qbuf_calls == fake.fail_qbuf_at)
            return fail_with(EIO);
        if (b->index >= fake.n_bufs || fake.queued[b->index])
            return fail_with(EINVAL);
        fake.queued[b->index] = 1;
        fake.fifo[(fake.fifo_head + fake.fifo_n++) % 64] = b->index;
        return 0;
    }
    case VIDIOC_DQBUF: {
        struct v4l2_buffer *b = arg;
        if (fake.eintr_dqbuf > 0) {
            fake.eintr_dqbuf--;
            return fail_with(EINTR);
        }
        if (fake.eagain_dqbuf > 0) {
            fake.eagain_dqbuf--;
            return fail_with(EAGAIN);
        }
        if (!fake.streaming || fake.fifo_n == 0 || fake.starve)
            return fail_with(EAGAIN);
        if (fake.gone_after && (int)fake.frames_delivered >= fake.gone_after) {
            fake.gone = 1;
            return fail_with(ENODEV);
        }
        uint32_t index = fake.fifo[fake.fifo_head];
        fake.fifo_head = (fake.fifo_head + 1) % 64;
        fake.fifo_n--;
        fake.queued[index] = 0;
        if (fake.skip_every && fake.sequence % fake.skip_every == fake.skip_every - 1)
            fake.sequence++; /* a frame the hardware lost: a gap in the counter */
        uint32_t seq = fake.sequence++;
        struct timespec t0, t1;
        clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t0);
        fake_expose(index, seq);
        clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t1);
        fake.expose_cpu_ns +=
            (double)(t1.tv_sec - t0.tv_sec) * 1e9 + (double)(t1.tv_nsec - t0.tv_nsec);
        fake.frames_delivered++;
        b->index = index;
        b->sequence = seq;
        b->flags = fake.ts_flags | V4L2_BUF_FLAG_DONE;
        if (fake.error_every && seq % fake.error_every == 0)
            b->flags |= V4L2_BUF_FLAG_ERROR;
        b->timestamp.tv_sec = 1000 + seq / 30;
        b->timestamp.tv_usec = (seq % 30) * 33333;
        uint32_t used = fake.short_bytesused ? fake.short_bytesused : (uint32_t)fake.len[index][0];
        if (fake.mplane) {
            for (uint32_t p = 0; p < fake.num_planes; p++)
                b->m.planes[p].bytesused = p == 0 ? used : (uint32_t)fake.len[index][p];
            b->length = fake.num_planes;
        } else {
            b->bytesused = used;
        }
        return 0;
    }
    case VIDIOC_STREAMON:
        if (fake.fail_streamon)
            return fail_with(EIO);
        fake.streaming = 1;
        return 0;
    case VIDIOC_STREAMOFF:
        fake.streaming = 0;
        memset(fake.queued, 0, sizeof fake.queued);
        fake.fifo_n = 0;
        return 0;
    }
    return fail_with(ENOTTY);
}

int __wrap_open64(const char *path, int flags, ...)
{
    int mode = 0;
    if (flags & (O_CREAT | O_TMPFILE)) {
        va_list ap;
        va_start(ap, flags);
        mode = va_arg(ap, int);
        va_end(ap);
    }
    if (strcmp(path, FAKE_PATH) != 0)
        return __real_open64(path, flags, mode);
    if (fake.gone)
        return fail_with(ENODEV);
    assert_true(flags & O_NONBLOCK); /* the capture loop must never block in DQBUF */
    assert_int_equal(fake.fd, -1);   /* one open at a time: no descriptor leaks */
    fake.fd = __real_open64("/dev/null", O_RDWR | O_CLOEXEC);
    fake.opens++;
    return fake.fd;
}

int __wrap_close(int fd)
{
    if (fd >= 0 && fd == fake.fd)
        fake.fd = -1;
    return __real_close(fd);
}

int __wrap_ioctl(int fd, unsigned long request, ...)
{
    va_list ap;
    va_start(ap, request);
    void *arg = va_arg(ap, void *);
    va_end(ap);
    if (fd < 0 || fd != fake.fd)
        return __real_ioctl(fd, request, arg);
    return fake_ioctl(request, arg);
}

int __wrap_poll(struct pollfd *fds, nfds_t n, int timeout)
{
    if (n != 1 || fds[0].fd != fake.fd || fake.fd < 0)
        return __real_poll(fds, n, timeout);
    if (fake.eintr_poll > 0) {
        fake.eintr_poll--;
        return fail_with(EINTR);
    }
    fds[0].revents = 0;
    if (fake.gone || (fake.gone_after && (int)fake.frames_delivered >= fake.gone_after)) {
        fds[0].revents = POLLERR | POLLHUP;
        return 1;
    }
    if (fake.streaming && fake.fifo_n > 0 && !fake.starve) {
        fds[0].revents = POLLIN;
        return 1;
    }
    /* Nothing will come: wait as a driver would, so timeouts are real. */
    struct pollfd none = {-1, 0, 0};
    __real_poll(&none, 1, timeout < 0 ? 50 : timeout);
    return 0;
}

void *__wrap_mmap64(void *addr, size_t len, int prot, int flags, int fd, off_t off)
{
    if (fd < 0 || fd != fake.fd)
        return __real_mmap64(addr, len, prot, flags, fd, off);
    if (++fake.mmap_calls == fake.fail_mmap_at) {
        errno = ENOMEM;
        return MAP_FAILED;
    }
    for (uint32_t i = 0; i < fake.n_bufs; i++)
        for (uint32_t p = 0; p < fake.num_planes; p++)
            if (BUF_OFFSET(i, p) == off) {
                assert_true(len <= fake.len[i][p]);
                fake.mapped++;
                return fake.mem[i][p];
            }
    errno = EINVAL;
    return MAP_FAILED;
}

int __wrap_munmap(void *addr, size_t len)
{
    for (uint32_t i = 0; i < MAX_BUFS; i++)
        for (int p = 0; p < 2; p++)
            if (addr && addr == fake.mem[i][p]) {
                fake.mapped--;
                return 0;
            }
    return __real_munmap(addr, len);
}

/* ---- helpers --------------------------------------------------------------------------------- */

static int setup(void **state)
{
    (void)state;
    fake_reset();
    return 0;
}

static int teardown(void **state)
{
    (void)state;
    fake_reset();
    return 0;
}

static rigcal_source_t *make(void)
{
    rigcal_source_t *s;
    rigcal_v4l2_params_t p;
    rigcal_v4l2_params_init(&p);
    p.camera = 1;
    assert_int_equal(rigcal_v4l2_source_create(&s, FAKE_PATH, &p), RIGCAL_STATUS_OK);
    return s;
}

static rigcal_source_t *streaming(rigcal_capture_pixfmt_t pixfmt, int32_t w, int32_t h,
                                  uint32_t buffers)
{
    rigcal_source_t *s = make();
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_OK);
    rigcal_capture_config_t cfg = {w, h, pixfmt, buffers, 0};
    rigcal_capture_config_result_t res;
    assert_int_equal(rigcal_source_configure(s, &cfg, &res), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_start(s), RIGCAL_STATUS_OK);
    return s;
}

/* After destroy nothing may remain: no descriptor, no mapping, the driver's buffers freed. */
static void assert_released(void)
{
    assert_int_equal(fake.fd, -1);
    assert_int_equal(fake.mapped, 0);
    assert_int_equal(fake.n_bufs, 0);
    assert_int_equal(fake.streaming, 0);
}

static int inside_buffers(const void *p)
{
    for (uint32_t i = 0; i < fake.n_bufs; i++)
        if ((const uint8_t *)p >= fake.mem[i][0] &&
            (const uint8_t *)p < fake.mem[i][0] + fake.len[i][0])
            return 1;
    return 0;
}

static void check_luma(const rigcal_frame_t *fr, uint32_t mask)
{
    for (int32_t y = 0; y < fr->image.height; y += 7)
        for (int32_t x = 0; x < fr->image.width; x += 5) {
            const uint8_t *row = rigcal_image_row(&fr->image, y);
            uint32_t v = fr->image.format == RIGCAL_IMAGE_GREY8
                             ? row[x]
                             : ((const uint16_t *)(const void *)row)[x];
            assert_int_equal(v, luma_at((uint32_t)fr->sequence, (uint32_t)x, (uint32_t)y) & mask);
        }
}

/* ---- tests ----------------------------------------------------------------------------------- */

static void test_v4l2_grey_is_a_view_of_the_driver_buffer(void **state)
{
    (void)state;
    rigcal_source_t *s = make();
    rigcal_source_info_t info;
    assert_int_equal(rigcal_source_probe(s, &info), RIGCAL_STATUS_OK);
    assert_string_equal(info.backend, "v4l2");
    assert_string_equal(info.bus_info, "platform:fake-000");
    assert_int_equal(fake.fd, -1); /* probe does not hold the device */
    rigcal_source_destroy(s);
    s = streaming(RIGCAL_CAPTURE_PIXFMT_GREY, 64, 48, 4);
    for (int i = 0; i < 10; i++) {
        rigcal_frame_t fr;
        assert_int_equal(rigcal_source_dequeue(s, &fr, 1000), RIGCAL_STATUS_OK);
        assert_int_equal(fr.camera, 1);
        assert_int_equal(fr.sequence, (uint64_t)i);
        assert_int_equal(fr.dropped_before, 0);
        assert_int_equal(fr.flags, 0);
        assert_int_equal(fr.ts_source, RIGCAL_CAPTURE_TS_START_OF_EXPOSURE);
        assert_int_equal(fr.timestamp_ns, (1000 + i / 30) * 1000000000ll + (i % 30) * 33333000ll);
        assert_int_equal(fr.image.width, 64);
        assert_int_equal(fr.image.stride_bytes, 64 + 16); /* the driver's padded stride */
        assert_true(inside_buffers(fr.image.data));       /* no copy */
        check_luma(&fr, 0xff);
        assert_int_equal(rigcal_source_requeue(s, &fr), RIGCAL_STATUS_OK);
    }
    rigcal_source_destroy(s);
    assert_released();
    assert_int_equal(fake.reqbufs_zero, 1);
}

static void test_v4l2_s_fmt_adjusting_the_size_is_reported(void **state)
{
    (void)state;
    fake.max_width = 640;
    fake.max_height = 480;
    rigcal_source_t *s = make();
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_OK);
    rigcal_capture_config_t cfg = {1280, 960, RIGCAL_CAPTURE_PIXFMT_GREY, 3, 0};
    rigcal_capture_config_result_t res;
    assert_int_equal(rigcal_source_try_config(s, &cfg, &res), RIGCAL_STATUS_OK);
    assert_int_equal(res, RIGCAL_CAPTURE_CONFIG_ADJUSTED);
    assert_int_equal(cfg.width, 640);
    assert_int_equal(fake.width, 64); /* try changed nothing */
    cfg = (rigcal_capture_config_t){1280, 960, RIGCAL_CAPTURE_PIXFMT_GREY, 3, 0};
    assert_int_equal(rigcal_source_configure(s, &cfg, &res), RIGCAL_STATUS_OK);
    assert_int_equal(res, RIGCAL_CAPTURE_CONFIG_ADJUSTED);
    assert_int_equal(cfg.width, 640);
    assert_int_equal(cfg.height, 480);
    assert_int_equal(cfg.stride_bytes, 656);
    assert_int_equal(cfg.buffer_count, 3);
    assert_int_equal(fake.width, 640);
    /* Asking for what the device does is VALID; the reconfigure replaces the buffers. */
    assert_int_equal(rigcal_source_configure(s, &cfg, &res), RIGCAL_STATUS_OK);
    assert_int_equal(res, RIGCAL_CAPTURE_CONFIG_VALID);
    assert_int_equal(rigcal_source_start(s), RIGCAL_STATUS_OK);
    rigcal_frame_t fr;
    assert_int_equal(rigcal_source_dequeue(s, &fr, 1000), RIGCAL_STATUS_OK);
    assert_int_equal(fr.image.width, 640);
    rigcal_source_destroy(s);
    assert_released();
}

static void test_v4l2_a_format_rigcal_cannot_read_is_invalid(void **state)
{
    (void)state;
    rigcal_source_t *s = make();
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_OK);
    rigcal_capture_config_t cfg = {64, 48, RIGCAL_CAPTURE_PIXFMT_GREY, 2, 0};
    assert_int_equal(rigcal_source_configure(s, &cfg, NULL), RIGCAL_STATUS_OK);
    fake.answer_fourcc = V4L2_PIX_FMT_MJPEG;
    rigcal_capture_config_t bad = {320, 240, RIGCAL_CAPTURE_PIXFMT_YUYV, 2, 0};
    rigcal_capture_config_result_t res;
    assert_int_equal(rigcal_source_configure(s, &bad, &res), RIGCAL_STATUS_FORMAT);
    assert_int_equal(res, RIGCAL_CAPTURE_CONFIG_INVALID);
    assert_non_null(strstr(rigcal_source_error(s), "MJPG"));
    /* Nothing changed: the previous configuration streams. */
    assert_string_equal(rigcal_source_state_name(s), "configured");
    assert_int_equal(bad.width, 320);
    assert_int_equal(fake.n_bufs, 2);
    assert_int_equal(rigcal_source_start(s), RIGCAL_STATUS_OK);
    rigcal_frame_t fr;
    assert_int_equal(rigcal_source_dequeue(s, &fr, 1000), RIGCAL_STATUS_OK);
    assert_int_equal(fr.image.width, 64);
    rigcal_source_destroy(s);
    assert_released();
}

static void test_v4l2_a_non_capture_device_is_refused(void **state)
{
    (void)state;
    fake.caps = V4L2_CAP_VIDEO_OUTPUT | V4L2_CAP_STREAMING;
    rigcal_source_t *s = make();
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_UNSUPPORTED);
    assert_non_null(strstr(rigcal_source_error(s), "not a video capture device"));
    assert_string_equal(rigcal_source_state_name(s), "closed");
    assert_int_equal(fake.fd, -1);
    fake.caps = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_READWRITE; /* no streaming I/O */
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_UNSUPPORTED);
    rigcal_source_destroy(s);
    /* A file that is no V4L2 device at all: the wrapped ioctl passes through to the kernel,
     * which answers ENOTTY. */
    assert_int_equal(rigcal_v4l2_source_create(&s, "/dev/null", NULL), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_UNSUPPORTED);
    assert_non_null(strstr(rigcal_source_error(s), "not a V4L2 device"));
    rigcal_source_destroy(s);
    assert_int_equal(rigcal_v4l2_source_create(&s, "/dev/rigcal-no-such-node", NULL),
                     RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_NOTFOUND);
    rigcal_source_destroy(s);
    char path[64];
    assert_int_equal(rigcal_v4l2_find(path, sizeof path, "platform:nothing-here"),
                     RIGCAL_STATUS_NOTFOUND);
}

static void test_v4l2_reqbufs_granting_one_buffer_still_streams(void **state)
{
    (void)state;
    fake.grant = 1;
    rigcal_source_t *s = make();
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_OK);
    rigcal_capture_config_t cfg = {64, 48, RIGCAL_CAPTURE_PIXFMT_GREY, 4, 0};
    rigcal_capture_config_result_t res;
    assert_int_equal(rigcal_source_configure(s, &cfg, &res), RIGCAL_STATUS_OK);
    assert_int_equal(res, RIGCAL_CAPTURE_CONFIG_ADJUSTED);
    assert_int_equal(cfg.buffer_count, 1);
    assert_int_equal(rigcal_source_start(s), RIGCAL_STATUS_OK);
    for (int i = 0; i < 3; i++) {
        rigcal_frame_t fr, other;
        assert_int_equal(rigcal_source_dequeue(s, &fr, 1000), RIGCAL_STATUS_OK);
        assert_int_equal(fr.sequence, (uint64_t)i);
        assert_int_equal(rigcal_source_dequeue(s, &other, 0), RIGCAL_STATUS_STATE);
        assert_int_equal(rigcal_source_requeue(s, &fr), RIGCAL_STATUS_OK);
    }
    rigcal_source_destroy(s);
    assert_released();
}

static void test_v4l2_short_buffers(void **state)
{
    (void)state;
    /* A buffer smaller than the format at QUERYBUF: configure fails and leaves nothing. */
    fake.short_length = 100;
    rigcal_source_t *s = make();
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_OK);
    rigcal_capture_config_t cfg = {64, 48, RIGCAL_CAPTURE_PIXFMT_GREY, 4, 0};
    assert_int_equal(rigcal_source_configure(s, &cfg, NULL), RIGCAL_STATUS_FORMAT);
    assert_non_null(strstr(rigcal_source_error(s), "holds 100 bytes"));
    assert_string_equal(rigcal_source_state_name(s), "open");
    assert_int_equal(fake.mapped, 0);
    assert_int_equal(fake.n_bufs, 0);
    /* A frame with fewer bytesused than the format: delivered, flagged short. */
    fake.short_length = 0;
    fake.short_bytesused = 1000;
    assert_int_equal(rigcal_source_configure(s, &cfg, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_start(s), RIGCAL_STATUS_OK);
    rigcal_frame_t fr;
    assert_int_equal(rigcal_source_dequeue(s, &fr, 1000), RIGCAL_STATUS_OK);
    assert_int_equal(fr.flags, RIGCAL_FRAME_SHORT);
    assert_int_equal(rigcal_source_requeue(s, &fr), RIGCAL_STATUS_OK);
    /* Exactly the bytes needed (no padding after the last row) is not short. */
    fake.short_bytesused = (64 + 16) * 47 + 64;
    assert_int_equal(rigcal_source_dequeue(s, &fr, 1000), RIGCAL_STATUS_OK);
    assert_int_equal(fr.flags, 0);
    rigcal_source_destroy(s);
    assert_released();
}

static void test_v4l2_eintr_storms_are_retried(void **state)
{
    (void)state;
    rigcal_source_t *s = make();
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_OK);
    rigcal_capture_config_t cfg = {64, 48, RIGCAL_CAPTURE_PIXFMT_GREY, 4, 0};
    assert_int_equal(rigcal_source_configure(s, &cfg, NULL), RIGCAL_STATUS_OK);
    fake.eintr_qbuf = 300; /* during start's QBUF of every buffer */
    assert_int_equal(rigcal_source_start(s), RIGCAL_STATUS_OK);
    assert_int_equal(fake.eintr_qbuf, 0);
    for (int i = 0; i < 5; i++) {
        fake.eintr_dqbuf = 500;
        fake.eagain_dqbuf = 600; /* so the storm reaches poll too */
        fake.eintr_poll = 500;
        rigcal_frame_t fr;
        assert_int_equal(rigcal_source_dequeue(s, &fr, 5000), RIGCAL_STATUS_OK);
        assert_int_equal(fr.sequence, (uint64_t)i);
        assert_int_equal(fake.eintr_dqbuf, 0);
        assert_int_equal(fake.eintr_poll, 0);
        assert_int_equal(fake.eagain_dqbuf, 0);
        fake.eintr_qbuf = 50;
        assert_int_equal(rigcal_source_requeue(s, &fr), RIGCAL_STATUS_OK);
    }
    /* A storm that outlasts the timeout ends in TIMEOUT, not a hang. */
    fake.eintr_dqbuf = 1 << 30;
    rigcal_frame_t fr;
    assert_int_equal(rigcal_source_dequeue(s, &fr, 20), RIGCAL_STATUS_TIMEOUT);
    fake.eintr_dqbuf = 0;
    rigcal_source_destroy(s);
    assert_released();
}

static void test_v4l2_eagain_waits_in_poll_until_the_timeout(void **state)
{
    (void)state;
    rigcal_source_t *s = streaming(RIGCAL_CAPTURE_PIXFMT_GREY, 64, 48, 2);
    fake.starve = 1;
    rigcal_frame_t fr;
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    assert_int_equal(rigcal_source_dequeue(s, &fr, 30), RIGCAL_STATUS_TIMEOUT);
    clock_gettime(CLOCK_MONOTONIC, &t1);
    double ms = (double)(t1.tv_sec - t0.tv_sec) * 1e3 + (double)(t1.tv_nsec - t0.tv_nsec) * 1e-6;
    assert_true(ms >= 29.0 && ms < 1000.0);
    assert_int_equal(rigcal_source_dequeue(s, &fr, 0), RIGCAL_STATUS_TIMEOUT);
    fake.starve = 0;
    fake.eagain_dqbuf = 3;
    assert_int_equal(rigcal_source_dequeue(s, &fr, 1000), RIGCAL_STATUS_OK);
    assert_int_equal(fr.sequence, 0);
    rigcal_source_destroy(s);
    assert_released();
}

static void test_v4l2_enodev_mid_stream_then_reopen(void **state)
{
    (void)state;
    fake.gone_after = 3;
    rigcal_source_t *s = streaming(RIGCAL_CAPTURE_PIXFMT_GREY, 64, 48, 4);
    rigcal_frame_t fr, held;
    assert_int_equal(rigcal_source_dequeue(s, &held, 1000), RIGCAL_STATUS_OK);
    for (int i = 1; i < 3; i++) {
        assert_int_equal(rigcal_source_dequeue(s, &fr, 1000), RIGCAL_STATUS_OK);
        assert_int_equal(rigcal_source_requeue(s, &fr), RIGCAL_STATUS_OK);
    }
    assert_int_equal(rigcal_source_dequeue(s, &fr, 1000), RIGCAL_STATUS_NODEV);
    assert_string_equal(rigcal_source_state_name(s), "failed");
    assert_int_equal(rigcal_source_dequeue(s, &fr, 0), RIGCAL_STATUS_NODEV);
    assert_int_equal(rigcal_source_requeue(s, &held), RIGCAL_STATUS_OK); /* bookkeeping only */
    assert_int_equal(rigcal_source_close(s), RIGCAL_STATUS_OK);
    assert_int_equal(fake.fd, -1);
    assert_int_equal(fake.mapped, 0);
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_NODEV); /* still unplugged */
    /* Plugged back in: the same source opens and streams again. */
    fake.gone = 0;
    fake.gone_after = 0;
    fake.n_bufs = 0; /* a new device instance: no buffers, not streaming */
    fake.streaming = 0;
    fake.fifo_n = 0;
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_OK);
    rigcal_capture_config_t cfg = {64, 48, RIGCAL_CAPTURE_PIXFMT_GREY, 4, 0};
    assert_int_equal(rigcal_source_configure(s, &cfg, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_start(s), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_source_dequeue(s, &fr, 1000), RIGCAL_STATUS_OK);
    assert_int_equal(fr.dropped_before, 0); /* a new stream, not a gap */
    rigcal_source_destroy(s);
    assert_released();
    assert_int_equal(fake.opens, 2);
}

static void test_v4l2_sequence_gaps_flags_and_timestamps(void **state)
{
    (void)state;
    fake.skip_every = 4; /* sequence 3, 7, 11, ... never arrive */
    fake.error_every = 5;
    fake.sequence = 0xfffffff0u; /* the 32-bit counter wraps during the test */
    rigcal_source_t *s = streaming(RIGCAL_CAPTURE_PIXFMT_GREY, 64, 48, 4);
    uint64_t first = 0, dropped = 0;
    for (int i = 0; i < 30; i++) {
        rigcal_frame_t fr;
        assert_int_equal(rigcal_source_dequeue(s, &fr, 1000), RIGCAL_STATUS_OK);
        if (i == 0)
            first = fr.sequence;
        assert_true(fr.sequence >= first);
        assert_int_equal((uint32_t)fr.sequence, fake.sequence - 1);
        assert_int_equal(fr.sequence % 4 == 3, 0);
        assert_int_equal(fr.dropped_before, (i > 0 && fr.sequence % 4 == 0) ? 1 : 0);
        dropped += fr.dropped_before;
        assert_int_equal(!!(fr.flags & RIGCAL_FRAME_ERROR), (uint32_t)fr.sequence % 5 == 0);
        assert_int_equal(rigcal_source_requeue(s, &fr), RIGCAL_STATUS_OK);
    }
    assert_true(dropped >= 6);
    rigcal_source_destroy(s);
    /* End-of-frame timestamps, then timestamps that are not CLOCK_MONOTONIC. */
    fake_reset();
    fake.ts_flags = V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC | V4L2_BUF_FLAG_TSTAMP_SRC_EOF;
    s = streaming(RIGCAL_CAPTURE_PIXFMT_GREY, 64, 48, 2);
    rigcal_frame_t fr;
    assert_int_equal(rigcal_source_dequeue(s, &fr, 1000), RIGCAL_STATUS_OK);
    assert_int_equal(fr.ts_source, RIGCAL_CAPTURE_TS_END_OF_FRAME);
    assert_int_equal(rigcal_source_requeue(s, &fr), RIGCAL_STATUS_OK);
    fake.ts_flags = V4L2_BUF_FLAG_TIMESTAMP_COPY;
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    assert_int_equal(rigcal_source_dequeue(s, &fr, 1000), RIGCAL_STATUS_OK);
    assert_int_equal(fr.ts_source, RIGCAL_CAPTURE_TS_UNKNOWN);
    assert_true(fr.timestamp_ns >= (int64_t)now.tv_sec * 1000000000 + now.tv_nsec);
    rigcal_source_destroy(s);
    assert_released();
}

static void test_v4l2_multiplanar_nv12_luma_plane(void **state)
{
    (void)state;
    fake.caps = V4L2_CAP_VIDEO_CAPTURE_MPLANE | V4L2_CAP_STREAMING;
    fake.mplane = 1;
    rigcal_source_t *s = make();
    assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_OK);
    rigcal_capture_config_t cfg = {96, 64, RIGCAL_CAPTURE_PIXFMT_NV12, 3, 0};
    rigcal_capture_config_result_t res;
    assert_int_equal(rigcal_source_configure(s, &cfg, &res), RIGCAL_STATUS_OK);
    assert_int_equal(res, RIGCAL_CAPTURE_CONFIG_VALID); /* NV12M is NV12 to the caller */
    assert_int_equal(fake.num_planes, 2);
    assert_int_equal(fake.mapped, 6); /* both planes of three buffers */
    assert_int_equal(rigcal_source_start(s), RIGCAL_STATUS_OK);
    for (int i = 0; i < 4; i++) {
        rigcal_frame_t fr;
        assert_int_equal(rigcal_source_dequeue(s, &fr, 1000), RIGCAL_STATUS_OK);
        assert_int_equal(fr.image.format, RIGCAL_IMAGE_GREY8);
        assert_int_equal(fr.image.width, 96);
        assert_true(inside_buffers(fr.image.data));
        check_luma(&fr, 0xff);
        assert_int_equal(rigcal_source_requeue(s, &fr), RIGCAL_STATUS_OK);
    }
    rigcal_source_destroy(s);
    assert_released();
}

static void test_v4l2_y10_y12_y16_are_views(void **state)
{
    (void)state;
    const rigcal_capture_pixfmt_t fmts[] = {RIGCAL_CAPTURE_PIXFMT_Y10, RIGCAL_CAPTURE_PIXFMT_Y12,
                                            RIGCAL_CAPTURE_PIXFMT_Y16};
    const int32_t bits[] = {10, 12, 16};
    for (int k = 0; k < 3; k++) {
        fake_reset();
        rigcal_source_t *s = streaming(fmts[k], 64, 48, 2);
        rigcal_frame_t fr;
        assert_int_equal(rigcal_source_dequeue(s, &fr, 1000), RIGCAL_STATUS_OK);
        assert_int_equal(fr.image.format, RIGCAL_IMAGE_GREY16);
        assert_int_equal(fr.image.bits, bits[k]);
        assert_int_equal(fr.image.stride_bytes, 64 * 2 + 16);
        assert_true(inside_buffers(fr.image.data)); /* little-endian host: no copy */
        check_luma(&fr, 0xffff);
        rigcal_source_destroy(s);
        assert_released();
    }
}

/* YUYV costs one pass; its time per 1280x960 frame is the figure issue 6 asks for. GREY, for
 * comparison, costs only the ioctls. */
static double cpu_per_frame_ms(rigcal_capture_pixfmt_t pixfmt, int view_expected)
{
    fake_reset();
    rigcal_source_t *s = streaming(pixfmt, 1280, 960, 4);
    enum { N = 40 };
    struct timespec a, b;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &a);
    for (int i = 0; i < N; i++) {
        rigcal_frame_t fr;
        assert_int_equal(rigcal_source_dequeue(s, &fr, 1000), RIGCAL_STATUS_OK);
        assert_int_equal(fr.image.format, RIGCAL_IMAGE_GREY8);
        assert_int_equal(fr.image.width, 1280);
        assert_int_equal(inside_buffers(fr.image.data), view_expected);
        if (i % 8 == 0)
            check_luma(&fr, 0xff);
        assert_int_equal(rigcal_source_requeue(s, &fr), RIGCAL_STATUS_OK);
    }
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &b);
    double total = (double)(b.tv_sec - a.tv_sec) * 1e9 + (double)(b.tv_nsec - a.tv_nsec);
    /* What the fake driver spends writing pixels is the camera's work, not rigcal's. */
    double ms = (total - fake.expose_cpu_ns) / N * 1e-6;
    rigcal_source_destroy(s);
    assert_released();
    return ms;
}

static void test_v4l2_yuyv_luma_in_one_pass(void **state)
{
    (void)state;
    double yuyv = cpu_per_frame_ms(RIGCAL_CAPTURE_PIXFMT_YUYV, 0);
    double grey = cpu_per_frame_ms(RIGCAL_CAPTURE_PIXFMT_GREY, 1);
    print_message("v4l2 1280x960 CPU per frame (dequeue + requeue, fake driver's pixel writes "
                  "excluded): GREY %.4f ms (view), YUYV %.4f ms (one luma pass)\n",
                  grey, yuyv);
    assert_true(grey < yuyv);
}

/* Teardown after every partial setup: each injected failure, then destroy, leaves nothing. */
static void test_v4l2_teardown_after_any_partial_setup(void **state)
{
    (void)state;
    for (int step = 0; step < 5; step++) {
        fake_reset();
        rigcal_source_t *s = make();
        assert_int_equal(rigcal_source_open(s), RIGCAL_STATUS_OK);
        rigcal_capture_config_t cfg = {64, 48, RIGCAL_CAPTURE_PIXFMT_GREY, 4, 0};
        rigcal_status_t want_cfg = RIGCAL_STATUS_OK, want_start = RIGCAL_STATUS_OK;
        switch (step) {
        case 0:
            fake.fail_querybuf_at = 3;
            want_cfg = RIGCAL_STATUS_IO;
            break;
        case 1:
            fake.fail_mmap_at = 2;
            want_cfg = RIGCAL_STATUS_NOMEM;
            break;
        case 2:
            fake.fail_qbuf_at = 3;
            want_start = RIGCAL_STATUS_IO;
            break;
        case 3:
            fake.fail_streamon = 1;
            want_start = RIGCAL_STATUS_IO;
            break;
        case 4:
            break; /* destroy while streaming with frames held */
        }
        assert_int_equal(rigcal_source_configure(s, &cfg, NULL), want_cfg);
        if (want_cfg != RIGCAL_STATUS_OK) {
            assert_string_equal(rigcal_source_state_name(s), "open");
            assert_int_equal(fake.mapped, 0);
        } else {
            assert_int_equal(rigcal_source_start(s), want_start);
            if (want_start != RIGCAL_STATUS_OK) {
                assert_string_equal(rigcal_source_state_name(s), "configured");
                assert_int_equal(fake.streaming, 0);
            } else {
                rigcal_frame_t fr;
                assert_int_equal(rigcal_source_dequeue(s, &fr, 1000), RIGCAL_STATUS_OK);
                assert_int_equal(rigcal_source_dequeue(s, &fr, 1000), RIGCAL_STATUS_OK);
            }
        }
        rigcal_source_destroy(s);
        assert_released();
    }
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test_setup_teardown(test_v4l2_grey_is_a_view_of_the_driver_buffer, setup,
                                        teardown),
        cmocka_unit_test_setup_teardown(test_v4l2_s_fmt_adjusting_the_size_is_reported, setup,
                                        teardown),
        cmocka_unit_test_setup_teardown(test_v4l2_a_format_rigcal_cannot_read_is_invalid, setup,
                                        teardown),
        cmocka_unit_test_setup_teardown(test_v4l2_a_non_capture_device_is_refused, setup, teardown),
        cmocka_unit_test_setup_teardown(test_v4l2_reqbufs_granting_one_buffer_still_streams, setup,
                                        teardown),
        cmocka_unit_test_setup_teardown(test_v4l2_short_buffers, setup, teardown),
        cmocka_unit_test_setup_teardown(test_v4l2_eintr_storms_are_retried, setup, teardown),
        cmocka_unit_test_setup_teardown(test_v4l2_eagain_waits_in_poll_until_the_timeout, setup,
                                        teardown),
        cmocka_unit_test_setup_teardown(test_v4l2_enodev_mid_stream_then_reopen, setup, teardown),
        cmocka_unit_test_setup_teardown(test_v4l2_sequence_gaps_flags_and_timestamps, setup,
                                        teardown),
        cmocka_unit_test_setup_teardown(test_v4l2_multiplanar_nv12_luma_plane, setup, teardown),
        cmocka_unit_test_setup_teardown(test_v4l2_y10_y12_y16_are_views, setup, teardown),
        cmocka_unit_test_setup_teardown(test_v4l2_yuyv_luma_in_one_pass, setup, teardown),
        cmocka_unit_test_setup_teardown(test_v4l2_teardown_after_any_partial_setup, setup,
                                        teardown),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
