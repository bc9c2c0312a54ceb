/* SPDX-License-Identifier: MIT */
/* The V4L2 backend: the kernel documentation's mmap capture loop, without globals or exits. */
#include "rigcal/v4l2.h"

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <unistd.h>

#include <linux/videodev2.h>

#include "frame_view.h"
#include "source_impl.h"

/* An ioctl interrupted this many times in a row is reported, not retried forever: a signal storm
 * must not hang a setup call. Dequeue retries against its own deadline instead. */
#define EINTR_RETRIES 10000

typedef struct {
    void *start[VIDEO_MAX_PLANES];
    size_t length[VIDEO_MAX_PLANES];
    uint8_t *convert; /* YUYV luma (or byte-swapped Y1x): the one conversion pass lands here */
} buffer_t;

typedef struct {
    char *path;
    rigcal_v4l2_params_t params;
    int fd;
    int mplane;
    uint32_t type; /* V4L2_BUF_TYPE_VIDEO_CAPTURE or _MPLANE */
    rigcal_capture_pixfmt_t pixfmt;
    uint32_t fourcc;
    int32_t width;
    int32_t height;
    uint32_t bytesperline; /* of plane 0, which holds the luma in every supported layout */
    uint32_t num_planes;
    buffer_t bufs[RIGCAL_SOURCE_MAX_BUFFERS];
    uint32_t n_bufs;
    int buffers_requested; /* REQBUFS granted some: REQBUFS(0) owed on release */
    int streaming;
    rigcal_frame_counter_t counter;
} v4l2_t;

void rigcal_v4l2_params_init(rigcal_v4l2_params_t *params)
{
    if (params)
        memset(params, 0, sizeof *params);
}

static int xioctl(int fd, unsigned long request, void *arg)
{
    int r, tries = 0;
    do {
        r = ioctl(fd, request, arg);
    } while (r == -1 && errno == EINTR && ++tries < EINTR_RETRIES);
    return r;
}

static rigcal_status_t errno_status(int e)
{
    switch (e) {
    case ENODEV:
    case ENXIO:
        return RIGCAL_STATUS_NODEV;
    case ENOENT:
        return RIGCAL_STATUS_NOTFOUND;
    case ENOMEM:
        return RIGCAL_STATUS_NOMEM;
    default:
        return RIGCAL_STATUS_IO;
    }
}

static rigcal_status_t sys_fail(rigcal_source_t *s, const char *what)
{
    int e = errno;
    v4l2_t *v = rigcal_source_priv_(s);
    return rigcal_source_fail_(s, RIGCAL_LOG_ERROR, errno_status(e), "%s: %s: %s", v->path, what,
                               strerror(e));
}

#define FOURCC_LIST(X)                                                                             \
    X(GREY, V4L2_PIX_FMT_GREY)                                                                     \
    X(Y10, V4L2_PIX_FMT_Y10)                                                                       \
    X(Y12, V4L2_PIX_FMT_Y12)                                                                       \
    X(Y16, V4L2_PIX_FMT_Y16)                                                                       \
    X(YUYV, V4L2_PIX_FMT_YUYV)                                                                     \
    X(NV12, V4L2_PIX_FMT_NV12)                                                                     \
    X(RGB24, V4L2_PIX_FMT_RGB24)                                                                   \
    X(BGR24, V4L2_PIX_FMT_BGR24)

static uint32_t to_fourcc(rigcal_capture_pixfmt_t p)
{
    switch (p) {
#define TO_(name, fourcc)                                                                          \
    case RIGCAL_CAPTURE_PIXFMT_##name:                                                             \
        return fourcc;
        FOURCC_LIST(TO_)
#undef TO_
    case RIGCAL_CAPTURE_PIXFMT_NONE:
        break;
    }
    return 0;
}

static rigcal_capture_pixfmt_t from_fourcc(uint32_t f)
{
    /* NV12M is NV12 in two memory planes; its luma plane is the same. */
    if (f == V4L2_PIX_FMT_NV12M)
        return RIGCAL_CAPTURE_PIXFMT_NV12;
#define FROM_(name, fourcc)                                                                        \
    if (f == (fourcc))                                                                             \
        return RIGCAL_CAPTURE_PIXFMT_##name;
    FOURCC_LIST(FROM_)
#undef FROM_
    return RIGCAL_CAPTURE_PIXFMT_NONE;
}

static void fourcc_text(uint32_t f, char out[5])
{
    for (int i = 0; i < 4; i++) {
        char c = (char)((f >> (8 * i)) & 0xff);
        out[i] = c >= 0x20 && c < 0x7f ? c : '?';
    }
    out[4] = '\0';
}

/* ---- open / probe ---------------------------------------------------------------------------- */

static rigcal_status_t open_and_query(rigcal_source_t *s, int *fd_out, struct v4l2_capability *cap)
{
    v4l2_t *v = rigcal_source_priv_(s);
    /* Non-blocking: dequeue waits in poll() with a timeout, never inside DQBUF. */
    int fd = open(v->path, O_RDWR | O_NONBLOCK | O_CLOEXEC);
    if (fd < 0)
        return sys_fail(s, "open");
    memset(cap, 0, sizeof *cap);
    if (xioctl(fd, VIDIOC_QUERYCAP, cap) == -1) {
        /* ENOTTY: the kernel's "no such ioctl for this file". qemu-user answers ENOSYS for an
         * ioctl it does not translate, which for QUERYCAP means the same to us. */
        rigcal_status_t st =
            errno == ENOTTY || errno == ENOSYS
                ? rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_UNSUPPORTED,
                                      "%s: not a V4L2 device", v->path)
                : sys_fail(s, "VIDIOC_QUERYCAP");
        close(fd);
        return st;
    }
    uint32_t caps =
        (cap->capabilities & V4L2_CAP_DEVICE_CAPS) ? cap->device_caps : cap->capabilities;
    if (!(caps & (V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_VIDEO_CAPTURE_MPLANE)) ||
        !(caps & V4L2_CAP_STREAMING)) {
        close(fd);
        return rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_UNSUPPORTED,
                                   "%s (%.32s): not a video capture device with streaming I/O "
                                   "(device caps 0x%08x)",
                                   v->path, (const char *)cap->card, (unsigned)caps);
    }
    /* Single-planar when offered: fewer indirections, and every supported layout fits it. */
    v->mplane = !(caps & V4L2_CAP_VIDEO_CAPTURE);
    v->type = v->mplane ? V4L2_BUF_TYPE_VIDEO_CAPTURE_MPLANE : V4L2_BUF_TYPE_VIDEO_CAPTURE;
    *fd_out = fd;
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t v4l2_probe(rigcal_source_t *s, rigcal_source_info_t *info)
{
    struct v4l2_capability cap;
    int fd = -1;
    rigcal_status_t st = open_and_query(s, &fd, &cap);
    if (st != RIGCAL_STATUS_OK)
        return st;
    close(fd);
    snprintf(info->driver, sizeof info->driver, "%.16s", (const char *)cap.driver);
    snprintf(info->card, sizeof info->card, "%.32s", (const char *)cap.card);
    snprintf(info->bus_info, sizeof info->bus_info, "%.32s", (const char *)cap.bus_info);
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t v4l2_open(rigcal_source_t *s)
{
    v4l2_t *v = rigcal_source_priv_(s);
    struct v4l2_capability cap;
    return open_and_query(s, &v->fd, &cap);
}

/* ---- formats --------------------------------------------------------------------------------- */

typedef struct {
    uint32_t fourcc;
    int32_t width, height;
    uint32_t bytesperline, sizeimage0, num_planes;
} fmt_t;

static void fmt_read(const v4l2_t *v, const struct v4l2_format *f, fmt_t *out)
{
    if (v->mplane) {
        out->fourcc = f->fmt.pix_mp.pixelformat;
        out->width = (int32_t)f->fmt.pix_mp.width;
        out->height = (int32_t)f->fmt.pix_mp.height;
        out->bytesperline = f->fmt.pix_mp.plane_fmt[0].bytesperline;
        out->sizeimage0 = f->fmt.pix_mp.plane_fmt[0].sizeimage;
        out->num_planes = f->fmt.pix_mp.num_planes;
    } else {
        out->fourcc = f->fmt.pix.pixelformat;
        out->width = (int32_t)f->fmt.pix.width;
        out->height = (int32_t)f->fmt.pix.height;
        out->bytesperline = f->fmt.pix.bytesperline;
        out->sizeimage0 = f->fmt.pix.sizeimage;
        out->num_planes = 1;
    }
}

/* The request as a v4l2_format: zero fields take the device's current values (G_FMT). */
static rigcal_status_t fmt_request(rigcal_source_t *s, const rigcal_capture_config_t *cfg,
                                   struct v4l2_format *f)
{
    v4l2_t *v = rigcal_source_priv_(s);
    memset(f, 0, sizeof *f);
    f->type = v->type;
    if (xioctl(v->fd, VIDIOC_G_FMT, f) == -1)
        return sys_fail(s, "VIDIOC_G_FMT");
    uint32_t fourcc = to_fourcc(cfg->pixfmt);
    if (v->mplane) {
        if (cfg->width)
            f->fmt.pix_mp.width = (uint32_t)cfg->width;
        if (cfg->height)
            f->fmt.pix_mp.height = (uint32_t)cfg->height;
        if (fourcc)
            f->fmt.pix_mp.pixelformat = fourcc;
        f->fmt.pix_mp.field = V4L2_FIELD_NONE;
        /* Let the driver choose strides and sizes for the new geometry. */
        memset(f->fmt.pix_mp.plane_fmt, 0, sizeof f->fmt.pix_mp.plane_fmt);
    } else {
        if (cfg->width)
            f->fmt.pix.width = (uint32_t)cfg->width;
        if (cfg->height)
            f->fmt.pix.height = (uint32_t)cfg->height;
        if (fourcc)
            f->fmt.pix.pixelformat = fourcc;
        f->fmt.pix.field = V4L2_FIELD_NONE;
        f->fmt.pix.bytesperline = 0;
        f->fmt.pix.sizeimage = 0;
    }
    return RIGCAL_STATUS_OK;
}

/* Turns the driver's answer into a config and a verdict. */
static rigcal_capture_config_result_t fmt_judge(rigcal_source_t *s, const fmt_t *got,
                                                const rigcal_capture_config_t *want,
                                                rigcal_capture_config_t *out)
{
    v4l2_t *v = rigcal_source_priv_(s);
    rigcal_capture_pixfmt_t p = from_fourcc(got->fourcc);
    if (p == RIGCAL_CAPTURE_PIXFMT_NONE || got->width <= 0 || got->height <= 0 ||
        got->bytesperline < (uint32_t)got->width * rigcal_frame_plane0_bpp_(p)) {
        char fc[5];
        fourcc_text(got->fourcc, fc);
        rigcal_source_fail_(s, RIGCAL_LOG_WARN, RIGCAL_STATUS_FORMAT,
                            "%s: the driver offers %s %dx%d (bytesperline %u), which rigcal "
                            "cannot read",
                            v->path, fc, (int)got->width, (int)got->height,
                            (unsigned)got->bytesperline);
        return RIGCAL_CAPTURE_CONFIG_INVALID;
    }
    out->width = got->width;
    out->height = got->height;
    out->pixfmt = p;
    out->stride_bytes = got->bytesperline;
    int changed = (want->width && want->width != got->width) ||
                  (want->height && want->height != got->height) ||
                  (want->pixfmt != RIGCAL_CAPTURE_PIXFMT_NONE && want->pixfmt != p);
    return changed ? RIGCAL_CAPTURE_CONFIG_ADJUSTED : RIGCAL_CAPTURE_CONFIG_VALID;
}

static rigcal_status_t v4l2_try_config(rigcal_source_t *s, rigcal_capture_config_t *config,
                                       rigcal_capture_config_result_t *result)
{
    v4l2_t *v = rigcal_source_priv_(s);
    struct v4l2_format f;
    rigcal_status_t st = fmt_request(s, config, &f);
    if (st != RIGCAL_STATUS_OK)
        return st;
    if (xioctl(v->fd, VIDIOC_TRY_FMT, &f) == -1) {
        if (errno == EINVAL) {
            *result = RIGCAL_CAPTURE_CONFIG_INVALID;
            return RIGCAL_STATUS_OK;
        }
        if (errno != ENOTTY)
            return sys_fail(s, "VIDIOC_TRY_FMT");
        /* TRY_FMT is optional for drivers: judge against the current format instead. */
        if (xioctl(v->fd, VIDIOC_G_FMT, &f) == -1)
            return sys_fail(s, "VIDIOC_G_FMT");
    }
    fmt_t got;
    fmt_read(v, &f, &got);
    rigcal_capture_config_t want = *config;
    *result = fmt_judge(s, &got, &want, config);
    if (config->buffer_count == 0)
        config->buffer_count = 4;
    return RIGCAL_STATUS_OK;
}

/* ---- buffers --------------------------------------------------------------------------------- */

static void release_buffers(v4l2_t *v)
{
    for (uint32_t i = 0; i < RIGCAL_SOURCE_MAX_BUFFERS; i++) {
        buffer_t *b = &v->bufs[i];
        for (uint32_t p = 0; p < VIDEO_MAX_PLANES; p++)
            if (b->start[p])
                munmap(b->start[p], b->length[p]);
        free(b->convert);
        memset(b, 0, sizeof *b);
    }
    v->n_bufs = 0;
    if (v->buffers_requested && v->fd >= 0) {
        struct v4l2_requestbuffers req = {0};
        req.type = v->type;
        req.memory = V4L2_MEMORY_MMAP;
        (void)xioctl(v->fd, VIDIOC_REQBUFS, &req); /* frees the driver's side; may fail if gone */
    }
    v->buffers_requested = 0;
}

static rigcal_status_t map_buffers(rigcal_source_t *s, uint32_t count)
{
    v4l2_t *v = rigcal_source_priv_(s);
    size_t luma_bytes = (size_t)v->bytesperline * (size_t)v->height;
    for (uint32_t i = 0; i < count; i++) {
        struct v4l2_plane planes[VIDEO_MAX_PLANES];
        struct v4l2_buffer b = {0};
        memset(planes, 0, sizeof planes);
        b.type = v->type;
        b.memory = V4L2_MEMORY_MMAP;
        b.index = i;
        if (v->mplane) {
            b.m.planes = planes;
            b.length = VIDEO_MAX_PLANES;
        }
        if (xioctl(v->fd, VIDIOC_QUERYBUF, &b) == -1)
            return sys_fail(s, "VIDIOC_QUERYBUF");
        uint32_t n_planes = v->mplane ? b.length : 1;
        if (n_planes < 1 || n_planes > VIDEO_MAX_PLANES)
            return rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_IO,
                                       "%s: buffer %u has %u planes", v->path, (unsigned)i,
                                       (unsigned)n_planes);
        for (uint32_t p = 0; p < n_planes; p++) {
            size_t len = v->mplane ? planes[p].length : b.length;
            off_t off = v->mplane ? (off_t)planes[p].m.mem_offset : (off_t)b.m.offset;
            if (p == 0 && len < luma_bytes)
                return rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_FORMAT,
                                           "%s: buffer %u holds %zu bytes, the format needs %zu",
                                           v->path, (unsigned)i, len, luma_bytes);
            void *m = mmap(NULL, len, PROT_READ | PROT_WRITE, MAP_SHARED, v->fd, off);
            if (m == MAP_FAILED)
                return sys_fail(s, "mmap");
            v->bufs[i].start[p] = m;
            v->bufs[i].length[p] = len;
        }
        size_t convert_bytes = rigcal_frame_convert_bytes_(v->pixfmt, v->width, v->height);
        if (convert_bytes) {
            v->bufs[i].convert = malloc(convert_bytes);
            if (!v->bufs[i].convert)
                return RIGCAL_STATUS_NOMEM;
        }
        v->n_bufs = i + 1;
    }
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t v4l2_configure(rigcal_source_t *s, rigcal_capture_config_t *config,
                                      rigcal_capture_config_result_t *result)
{
    v4l2_t *v = rigcal_source_priv_(s);
    /* Negotiate first: an INVALID request must leave the previous configuration working. */
    rigcal_capture_config_t trial = *config;
    rigcal_status_t st = v4l2_try_config(s, &trial, result);
    if (st != RIGCAL_STATUS_OK || *result == RIGCAL_CAPTURE_CONFIG_INVALID) {
        if (st != RIGCAL_STATUS_OK)
            *result = RIGCAL_CAPTURE_CONFIG_INVALID;
        return st;
    }
    release_buffers(v); /* S_FMT is refused (EBUSY) while buffers exist */
    struct v4l2_format f;
    st = fmt_request(s, config, &f);
    if (st != RIGCAL_STATUS_OK)
        return st;
    if (xioctl(v->fd, VIDIOC_S_FMT, &f) == -1)
        return sys_fail(s, "VIDIOC_S_FMT");
    /* Read back what the driver chose: S_FMT's answer is what it meant to do, G_FMT what it
     * does (the capture example trusts neither the request nor S_FMT alone). */
    memset(&f, 0, sizeof f);
    f.type = v->type;
    if (xioctl(v->fd, VIDIOC_G_FMT, &f) == -1)
        return sys_fail(s, "VIDIOC_G_FMT");
    fmt_t got;
    fmt_read(v, &f, &got);
    rigcal_capture_config_t want = *config;
    *result = fmt_judge(s, &got, &want, config);
    if (*result == RIGCAL_CAPTURE_CONFIG_INVALID) {
        *result = RIGCAL_CAPTURE_CONFIG_ADJUSTED; /* the device changed; our buffers are gone */
        return RIGCAL_STATUS_FORMAT;
    }
    v->pixfmt = config->pixfmt;
    v->fourcc = got.fourcc;
    v->width = got.width;
    v->height = got.height;
    v->bytesperline = got.bytesperline;
    v->num_planes = got.num_planes;
    if ((size_t)got.sizeimage0 < (size_t)got.bytesperline * (size_t)got.height && got.sizeimage0)
        return rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_FORMAT,
                                   "%s: sizeimage %u is smaller than %u rows of %u bytes", v->path,
                                   (unsigned)got.sizeimage0, (unsigned)got.height,
                                   (unsigned)got.bytesperline);

    struct v4l2_requestbuffers req = {0};
    req.count = config->buffer_count;
    req.type = v->type;
    req.memory = V4L2_MEMORY_MMAP;
    if (xioctl(v->fd, VIDIOC_REQBUFS, &req) == -1)
        return errno == EINVAL ? rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_UNSUPPORTED,
                                                     "%s: no mmap streaming", v->path)
                               : sys_fail(s, "VIDIOC_REQBUFS");
    v->buffers_requested = 1;
    if (req.count < 1)
        return rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_NOMEM,
                                   "%s: the driver granted no buffers", v->path);
    if (req.count > RIGCAL_SOURCE_MAX_BUFFERS)
        req.count = RIGCAL_SOURCE_MAX_BUFFERS; /* the extra ones are never queued */
    if (req.count != config->buffer_count) {
        rigcal_log(rigcal_source_log_(s), req.count == 1 ? RIGCAL_LOG_WARN : RIGCAL_LOG_INFO,
                   "v4l2 %s: %u buffers granted of %u asked%s", v->path, (unsigned)req.count,
                   (unsigned)config->buffer_count,
                   req.count == 1 ? ": the device waits while a frame is held" : "");
        config->buffer_count = req.count;
        *result = RIGCAL_CAPTURE_CONFIG_ADJUSTED;
    }
    st = map_buffers(s, req.count);
    if (st != RIGCAL_STATUS_OK)
        release_buffers(v);
    return st;
}

/* ---- streaming ------------------------------------------------------------------------------- */

static rigcal_status_t queue_buffer(rigcal_source_t *s, uint32_t index)
{
    v4l2_t *v = rigcal_source_priv_(s);
    struct v4l2_plane planes[VIDEO_MAX_PLANES];
    struct v4l2_buffer b = {0};
    memset(planes, 0, sizeof planes);
    b.type = v->type;
    b.memory = V4L2_MEMORY_MMAP;
    b.index = index;
    if (v->mplane) {
        b.m.planes = planes;
        b.length = v->num_planes;
    }
    if (xioctl(v->fd, VIDIOC_QBUF, &b) == -1)
        return sys_fail(s, "VIDIOC_QBUF");
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t v4l2_start(rigcal_source_t *s)
{
    v4l2_t *v = rigcal_source_priv_(s);
    for (uint32_t i = 0; i < v->n_bufs; i++) {
        rigcal_status_t st = queue_buffer(s, i);
        if (st != RIGCAL_STATUS_OK) {
            /* Queued buffers return to us with STREAMOFF, even without STREAMON. */
            enum v4l2_buf_type type = v->type;
            (void)xioctl(v->fd, VIDIOC_STREAMOFF, &type);
            return st;
        }
    }
    enum v4l2_buf_type type = v->type;
    if (xioctl(v->fd, VIDIOC_STREAMON, &type) == -1) {
        rigcal_status_t st = sys_fail(s, "VIDIOC_STREAMON");
        (void)xioctl(v->fd, VIDIOC_STREAMOFF, &type);
        return st;
    }
    v->streaming = 1;
    rigcal_frame_counter_reset_(&v->counter);
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t v4l2_stop(rigcal_source_t *s)
{
    v4l2_t *v = rigcal_source_priv_(s);
    enum v4l2_buf_type type = v->type;
    v->streaming = 0;
    if (xioctl(v->fd, VIDIOC_STREAMOFF, &type) == -1)
        return sys_fail(s, "VIDIOC_STREAMOFF");
    return RIGCAL_STATUS_OK;
}

/* Milliseconds to `deadline` for poll(), rounded up so a short wait is not a busy loop. */
static int remaining_ms(int64_t deadline)
{
    if (deadline == INT64_MAX)
        return -1;
    int64_t left = deadline - rigcal_source_now_ns_();
    if (left <= 0)
        return 0;
    left = (left + 999999) / 1000000;
    return left > 1000000000 ? 1000000000 : (int)left;
}

static rigcal_status_t v4l2_dequeue(rigcal_source_t *s, rigcal_frame_t *frame, int timeout_ms)
{
    v4l2_t *v = rigcal_source_priv_(s);
    int64_t deadline =
        timeout_ms < 0 ? INT64_MAX : rigcal_source_now_ns_() + (int64_t)timeout_ms * 1000000;
    struct v4l2_plane planes[VIDEO_MAX_PLANES];
    struct v4l2_buffer b;
    int poll_error = 0;
    for (;;) {
        memset(&b, 0, sizeof b);
        memset(planes, 0, sizeof planes);
        b.type = v->type;
        b.memory = V4L2_MEMORY_MMAP;
        if (v->mplane) {
            b.m.planes = planes;
            b.length = VIDEO_MAX_PLANES;
        }
        if (ioctl(v->fd, VIDIOC_DQBUF, &b) == 0)
            break;
        int e = errno;
        if (e == EINTR) {
            if (remaining_ms(deadline) == 0)
                return RIGCAL_STATUS_TIMEOUT;
            continue;
        }
        if (e == ENODEV)
            return rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_NODEV,
                                       "%s: device gone (ENODEV: unplugged?)", v->path);
        if (e != EAGAIN)
            return sys_fail(s, "VIDIOC_DQBUF");
        if (poll_error)
            return rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_IO,
                                       "%s: poll reports an error but no buffer is done", v->path);
        int wait = remaining_ms(deadline);
        if (wait == 0 && timeout_ms >= 0)
            return RIGCAL_STATUS_TIMEOUT;
        struct pollfd pfd = {v->fd, POLLIN, 0};
        int r = poll(&pfd, 1, wait);
        if (r < 0) {
            if (errno == EINTR)
                continue;
            return sys_fail(s, "poll");
        }
        if (r == 0)
            return RIGCAL_STATUS_TIMEOUT;
        /* POLLERR without POLLIN: one more DQBUF tells why (ENODEV when unplugged). */
        if ((pfd.revents & (POLLERR | POLLHUP | POLLNVAL)) && !(pfd.revents & POLLIN))
            poll_error = 1;
    }
    if (b.index >= v->n_bufs)
        return rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_IO,
                                   "%s: driver returned buffer %u of %u", v->path,
                                   (unsigned)b.index, (unsigned)v->n_bufs);
    const buffer_t *buf = &v->bufs[b.index];
    size_t need = (size_t)v->bytesperline * (size_t)(v->height - 1) +
                  (size_t)v->width * rigcal_frame_plane0_bpp_(v->pixfmt);
    size_t offset = 0, used = b.bytesused;
    if (v->mplane) {
        /* Multi-planar drivers may put a header before the data (data_offset). */
        offset = planes[0].data_offset;
        used = planes[0].bytesused > offset ? planes[0].bytesused - offset : 0;
        if (offset > buf->length[0] || buf->length[0] - offset < need) {
            offset = 0; /* a view past the mapping would be unsafe: show the buffer as is */
            used = 0;
        }
    }
    if (used < need)
        frame->flags |= RIGCAL_FRAME_SHORT;
    if (b.flags & V4L2_BUF_FLAG_ERROR)
        frame->flags |= RIGCAL_FRAME_ERROR;
    rigcal_frame_view_(&frame->image, v->pixfmt, (const uint8_t *)buf->start[0] + offset, v->width,
                       v->height, v->bytesperline, buf->convert);

    /* Sequence: the driver's 32-bit counter, extended; a gap is frames the driver dropped. */
    rigcal_frame_counter_next_(&v->counter, b.sequence, frame);

    if ((b.flags & V4L2_BUF_FLAG_TIMESTAMP_MASK) == V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC) {
        frame->timestamp_ns =
            (int64_t)b.timestamp.tv_sec * 1000000000 + (int64_t)b.timestamp.tv_usec * 1000;
        frame->ts_source = (b.flags & V4L2_BUF_FLAG_TSTAMP_SRC_MASK) == V4L2_BUF_FLAG_TSTAMP_SRC_SOE
                               ? RIGCAL_CAPTURE_TS_START_OF_EXPOSURE
                               : RIGCAL_CAPTURE_TS_END_OF_FRAME;
    } else {
        frame->timestamp_ns = rigcal_source_now_ns_();
        frame->ts_source = RIGCAL_CAPTURE_TS_UNKNOWN;
    }
    frame->buffer = b.index;
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t v4l2_requeue(rigcal_source_t *s, const rigcal_frame_t *frame)
{
    return queue_buffer(s, frame->buffer);
}

static void v4l2_close(rigcal_source_t *s)
{
    v4l2_t *v = rigcal_source_priv_(s);
    if (v->fd >= 0 && v->streaming) {
        enum v4l2_buf_type type = v->type;
        (void)xioctl(v->fd, VIDIOC_STREAMOFF, &type);
    }
    v->streaming = 0;
    release_buffers(v);
    if (v->fd >= 0)
        close(v->fd);
    v->fd = -1;
}

static void v4l2_destroy(void *priv)
{
    v4l2_t *v = priv;
    if (!v)
        return;
    free(v->path);
    free(v);
}

static const rigcal_source_ops_t v4l2_ops = {
    .name = "v4l2",
    .probe = v4l2_probe,
    .open = v4l2_open,
    .try_config = v4l2_try_config,
    .configure = v4l2_configure,
    .start = v4l2_start,
    .dequeue = v4l2_dequeue,
    .requeue = v4l2_requeue,
    .stop = v4l2_stop,
    .close = v4l2_close,
    .destroy = v4l2_destroy,
};

rigcal_status_t rigcal_v4l2_source_create(rigcal_source_t **out, const char *device,
                                          const rigcal_v4l2_params_t *params)
{
    if (!out || !device || !*device)
        return RIGCAL_STATUS_INVAL;
    *out = NULL;
    v4l2_t *v = calloc(1, sizeof *v);
    if (!v)
        return RIGCAL_STATUS_NOMEM;
    rigcal_v4l2_params_init(&v->params);
    if (params)
        v->params = *params;
    v->fd = -1;
    v->path = strdup(device);
    if (!v->path) {
        free(v);
        return RIGCAL_STATUS_NOMEM;
    }
    return rigcal_source_new_(out, &v4l2_ops, v, v->params.camera, &v->params.log);
}

rigcal_status_t rigcal_v4l2_find(char *path, size_t cap, const char *bus_info)
{
    if (!path || !cap || !bus_info)
        return RIGCAL_STATUS_INVAL;
    for (int n = 0; n < 64; n++) {
        char p[32];
        snprintf(p, sizeof p, "/dev/video%d", n);
        int fd = open(p, O_RDWR | O_NONBLOCK | O_CLOEXEC);
        if (fd < 0)
            continue;
        struct v4l2_capability c;
        memset(&c, 0, sizeof c);
        int ok = xioctl(fd, VIDIOC_QUERYCAP, &c) == 0;
        close(fd);
        if (!ok)
            continue;
        uint32_t caps = (c.capabilities & V4L2_CAP_DEVICE_CAPS) ? c.device_caps : c.capabilities;
        if (!(caps & (V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_VIDEO_CAPTURE_MPLANE)))
            continue;
        if (strncmp((const char *)c.bus_info, bus_info, sizeof c.bus_info) != 0)
            continue;
        if (strlen(p) >= cap)
            return RIGCAL_STATUS_RANGE;
        memcpy(path, p, strlen(p) + 1);
        return RIGCAL_STATUS_OK;
    }
    return RIGCAL_STATUS_NOTFOUND;
}
