/* SPDX-License-Identifier: MIT */
/* The libcamera backend: one stream of one camera behind the frame-source ops table. */
#include "rigcal/libcamera.h"

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstring>
#include <deque>
#include <memory>
#include <mutex>
#include <new>
#include <optional>
#include <string>
#include <vector>

#include <errno.h>
#include <sys/mman.h>

#include <libcamera/camera.h>
#include <libcamera/camera_manager.h>
#include <libcamera/control_ids.h>
#include <libcamera/formats.h>
#include <libcamera/framebuffer.h>
#include <libcamera/framebuffer_allocator.h>
#include <libcamera/request.h>
#include <libcamera/stream.h>

extern "C" {
#include "frame_view.h"
#include "libcamera_formats.h"
#include "source_impl.h"
}

namespace lc = libcamera;

/* libcamera aborts the process when a second CameraManager is made; refusing it is kinder. The
 * one piece of process-wide state in the capture code, and it mirrors libcamera's own. */
static std::atomic<bool> g_manager_exists{false};

struct rigcal_libcamera {
    std::unique_ptr<lc::CameraManager> cm;
    rigcal_log_t log{};
};

namespace
{

/* The formats rigcal reads, as libcamera names them. Y16 has no libcamera counterpart. A grey
 * format is preferred (see open); the colour ones are for cameras that offer nothing else. */
struct format_map_t {
    rigcal_capture_pixfmt_t pixfmt;
    const lc::PixelFormat *format;
};

/* libcamera follows DRM: RGB888 is B, G, R in memory (V4L2's BGR24), BGR888 is R, G, B. */
const format_map_t k_formats[] = {
    {RIGCAL_CAPTURE_PIXFMT_GREY, &lc::formats::R8},
    {RIGCAL_CAPTURE_PIXFMT_Y10, &lc::formats::R10},
    {RIGCAL_CAPTURE_PIXFMT_Y12, &lc::formats::R12},
    {RIGCAL_CAPTURE_PIXFMT_YUYV, &lc::formats::YUYV},
    {RIGCAL_CAPTURE_PIXFMT_NV12, &lc::formats::NV12},
    {RIGCAL_CAPTURE_PIXFMT_BGR24, &lc::formats::RGB888},
    {RIGCAL_CAPTURE_PIXFMT_RGB24, &lc::formats::BGR888},
};

rigcal_capture_pixfmt_t from_format(const lc::PixelFormat &f)
{
    for (const format_map_t &m : k_formats)
        if (*m.format == f)
            return m.pixfmt;
    return RIGCAL_CAPTURE_PIXFMT_NONE;
}

lc::PixelFormat to_format(rigcal_capture_pixfmt_t p)
{
    for (const format_map_t &m : k_formats)
        if (m.pixfmt == p)
            return *m.format;
    return lc::PixelFormat();
}

struct mapping_t {
    void *addr = nullptr;
    size_t length = 0;
    const uint8_t *plane0 = nullptr; /* luma: the mapping plus the plane's offset */
    size_t plane0_length = 0;
    std::vector<uint8_t> convert; /* YUYV luma (or swapped 16-bit samples) */
};

struct camera_t {
    rigcal_libcamera_t *manager = nullptr;
    std::string id;
    rigcal_libcamera_params_t params{};
    std::shared_ptr<lc::Camera> camera;
    bool acquired = false;
    lc::StreamRole role = lc::StreamRole::Viewfinder;
    std::unique_ptr<lc::CameraConfiguration> config;
    lc::Stream *stream = nullptr;
    std::unique_ptr<lc::FrameBufferAllocator> allocator;
    std::vector<mapping_t> maps;
    std::vector<std::unique_ptr<lc::Request>> requests;
    bool started = false;
    rigcal_capture_pixfmt_t pixfmt = RIGCAL_CAPTURE_PIXFMT_NONE;
    int32_t width = 0, height = 0;
    size_t stride = 0;
    rigcal_frame_counter_t counter{};

    /* Filled by libcamera's thread, emptied by dequeue. */
    std::mutex lock;
    std::condition_variable done;
    std::deque<lc::Request *> completed;
    bool gone = false;

    void on_request(lc::Request *request)
    {
        std::lock_guard<std::mutex> g(lock);
        completed.push_back(request);
        done.notify_one();
    }
    void on_disconnect()
    {
        std::lock_guard<std::mutex> g(lock);
        gone = true;
        done.notify_one();
    }
};

camera_t *priv(rigcal_source_t *s)
{
    return static_cast<camera_t *>(rigcal_source_priv_(s));
}

rigcal_status_t errno_status(int e)
{
    switch (e) {
    case ENODEV:
    case ENXIO:
        return RIGCAL_STATUS_NODEV;
    case ENOMEM:
        return RIGCAL_STATUS_NOMEM;
    default:
        return RIGCAL_STATUS_IO;
    }
}

rigcal_status_t lc_fail(rigcal_source_t *s, const char *what, int ret)
{
    camera_t *c = priv(s);
    int e = ret < 0 ? -ret : ret;
    return rigcal_source_fail_(s, RIGCAL_LOG_ERROR, errno_status(e), "libcamera %s: %s: %s",
                               c->id.c_str(), what, strerror(e));
}

/* Every op runs inside this: C callers must never see a C++ exception. */
template <typename F> rigcal_status_t guarded(rigcal_source_t *s, F &&f)
{
    try {
        return f();
    } catch (const std::bad_alloc &) {
        return RIGCAL_STATUS_NOMEM;
    } catch (const std::exception &e) {
        return rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_INTERNAL, "libcamera: %s",
                                   e.what());
    } catch (...) {
        return RIGCAL_STATUS_INTERNAL;
    }
}

std::shared_ptr<lc::Camera> find_camera(rigcal_source_t *s, rigcal_status_t *st)
{
    camera_t *c = priv(s);
    std::shared_ptr<lc::Camera> cam = c->manager->cm->get(c->id);
    if (!cam)
        *st = rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_NOTFOUND,
                                  "libcamera: no camera \"%s\" (%zu cameras listed)", c->id.c_str(),
                                  c->manager->cm->cameras().size());
    else
        *st = RIGCAL_STATUS_OK;
    return cam;
}

rigcal_status_t lcam_probe(rigcal_source_t *s, rigcal_source_info_t *info)
{
    return guarded(s, [&] {
        rigcal_status_t st;
        std::shared_ptr<lc::Camera> cam = find_camera(s, &st);
        if (!cam)
            return st;
        snprintf(info->driver, sizeof info->driver, "libcamera");
        snprintf(info->card, sizeof info->card, "%s", cam->id().c_str());
        snprintf(info->bus_info, sizeof info->bus_info, "libcamera:%s", cam->id().c_str());
        return RIGCAL_STATUS_OK;
    });
}

/* Whether a role's default configuration offers a layout rigcal reads. */
bool role_offers_grey(lc::Camera &cam, lc::StreamRole role)
{
    std::unique_ptr<lc::CameraConfiguration> cfg = cam.generateConfiguration({role});
    if (!cfg || cfg->empty())
        return false;
    for (const lc::PixelFormat &f : cfg->at(0).formats().pixelformats())
        if (from_format(f) != RIGCAL_CAPTURE_PIXFMT_NONE)
            return true;
    return false;
}

rigcal_status_t lcam_open(rigcal_source_t *s)
{
    return guarded(s, [&] {
        camera_t *c = priv(s);
        rigcal_status_t st;
        c->camera = find_camera(s, &st);
        if (!c->camera)
            return st;
        int r = c->camera->acquire();
        if (r < 0)
            return lc_fail(s, "acquire", r);
        c->acquired = true;
        {
            std::lock_guard<std::mutex> g(c->lock);
            c->gone = false;
            c->completed.clear();
        }
        c->camera->requestCompleted.connect(c, &camera_t::on_request);
        c->camera->disconnected.connect(c, &camera_t::on_disconnect);
        /* A mono sensor's grey output is usually its raw stream; else the processed one. */
        c->role = role_offers_grey(*c->camera, lc::StreamRole::Raw) ? lc::StreamRole::Raw
                                                                    : lc::StreamRole::Viewfinder;
        return RIGCAL_STATUS_OK;
    });
}

/* Builds and validates a configuration for `want`; fills `got` and `result`. On OK, `*out`
 * holds the validated configuration (unless the result is INVALID). */
rigcal_status_t negotiate(rigcal_source_t *s, const rigcal_capture_config_t &want,
                          rigcal_capture_config_t *got, rigcal_capture_config_result_t *result,
                          std::unique_ptr<lc::CameraConfiguration> *out)
{
    camera_t *c = priv(s);
    std::unique_ptr<lc::CameraConfiguration> cfg = c->camera->generateConfiguration({c->role});
    if (!cfg || cfg->empty()) {
        *result = RIGCAL_CAPTURE_CONFIG_INVALID;
        rigcal_source_fail_(s, RIGCAL_LOG_WARN, RIGCAL_STATUS_FORMAT,
                            "libcamera %s: no configuration for the stream", c->id.c_str());
        return RIGCAL_STATUS_OK;
    }
    lc::StreamConfiguration &sc = cfg->at(0);
    lc::PixelFormat f = to_format(want.pixfmt);
    if (f.isValid())
        sc.pixelFormat = f;
    if (want.width)
        sc.size.width = (unsigned)want.width;
    if (want.height)
        sc.size.height = (unsigned)want.height;
    uint32_t count = want.buffer_count ? want.buffer_count : 4;
    sc.bufferCount = count;
    lc::CameraConfiguration::Status v = cfg->validate();
    rigcal_capture_pixfmt_t p = from_format(sc.pixelFormat);
    /* A pipeline that leaves the stride unset packs its rows. */
    unsigned stride = sc.stride ? sc.stride : sc.size.width * rigcal_frame_plane0_bpp_(p);
    if (v == lc::CameraConfiguration::Invalid || p == RIGCAL_CAPTURE_PIXFMT_NONE ||
        sc.size.width == 0 || sc.size.height == 0 ||
        stride < sc.size.width * rigcal_frame_plane0_bpp_(p)) {
        *result = RIGCAL_CAPTURE_CONFIG_INVALID;
        rigcal_source_fail_(s, RIGCAL_LOG_WARN, RIGCAL_STATUS_FORMAT,
                            "libcamera %s: the camera offers %s (stride %u), which rigcal cannot "
                            "read",
                            c->id.c_str(), sc.toString().c_str(), stride);
        return RIGCAL_STATUS_OK;
    }
    got->width = (int32_t)sc.size.width;
    got->height = (int32_t)sc.size.height;
    got->pixfmt = p;
    got->stride_bytes = stride;
    got->buffer_count = sc.bufferCount < 1                           ? 1
                        : sc.bufferCount > RIGCAL_SOURCE_MAX_BUFFERS ? RIGCAL_SOURCE_MAX_BUFFERS
                                                                     : sc.bufferCount;
    bool changed = (want.width && want.width != got->width) ||
                   (want.height && want.height != got->height) ||
                   (want.pixfmt != RIGCAL_CAPTURE_PIXFMT_NONE && want.pixfmt != p) ||
                   got->buffer_count != count;
    *result = changed ? RIGCAL_CAPTURE_CONFIG_ADJUSTED : RIGCAL_CAPTURE_CONFIG_VALID;
    if (out)
        *out = std::move(cfg);
    return RIGCAL_STATUS_OK;
}

rigcal_status_t lcam_try_config(rigcal_source_t *s, rigcal_capture_config_t *config,
                                rigcal_capture_config_result_t *result)
{
    return guarded(s, [&] {
        rigcal_capture_config_t want = *config;
        return negotiate(s, want, config, result, nullptr);
    });
}

void release_buffers(camera_t *c)
{
    c->requests.clear();
    for (mapping_t &m : c->maps)
        if (m.addr)
            munmap(m.addr, m.length);
    c->maps.clear();
    if (c->allocator && c->stream)
        c->allocator->free(c->stream);
    c->allocator.reset();
    c->stream = nullptr;
}

rigcal_status_t map_buffers(rigcal_source_t *s)
{
    camera_t *c = priv(s);
    const std::vector<std::unique_ptr<lc::FrameBuffer>> &bufs = c->allocator->buffers(c->stream);
    size_t need = c->stride * (size_t)(c->height - 1) +
                  (size_t)c->width * rigcal_frame_plane0_bpp_(c->pixfmt);
    size_t convert = rigcal_frame_convert_bytes_(c->pixfmt, c->width, c->height);
    c->maps.resize(bufs.size());
    for (size_t i = 0; i < bufs.size(); i++) {
        const lc::FrameBuffer::Plane &p0 = bufs[i]->planes().at(0);
        if (p0.offset == lc::FrameBuffer::Plane::kInvalidOffset || p0.length < need)
            return rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_FORMAT,
                                       "libcamera %s: buffer %zu holds %u bytes, the format "
                                       "needs %zu",
                                       c->id.c_str(), i, p0.length, need);
        /* Map from the start of the buffer: plane offsets need not be page aligned. */
        size_t len = (size_t)p0.offset + p0.length;
        void *m = mmap(nullptr, len, PROT_READ, MAP_SHARED, p0.fd.get(), 0);
        if (m == MAP_FAILED)
            return lc_fail(s, "mmap", errno);
        c->maps[i].addr = m;
        c->maps[i].length = len;
        c->maps[i].plane0 = static_cast<const uint8_t *>(m) + p0.offset;
        c->maps[i].plane0_length = p0.length;
        c->maps[i].convert.resize(convert);
        std::unique_ptr<lc::Request> req = c->camera->createRequest(i);
        if (!req)
            return rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_NOMEM,
                                       "libcamera %s: createRequest failed", c->id.c_str());
        int r = req->addBuffer(c->stream, bufs[i].get());
        if (r < 0)
            return lc_fail(s, "Request::addBuffer", r);
        c->requests.push_back(std::move(req));
    }
    return RIGCAL_STATUS_OK;
}

rigcal_status_t lcam_configure(rigcal_source_t *s, rigcal_capture_config_t *config,
                               rigcal_capture_config_result_t *result)
{
    return guarded(s, [&] {
        camera_t *c = priv(s);
        std::unique_ptr<lc::CameraConfiguration> cfg;
        rigcal_capture_config_t want = *config, got = *config;
        rigcal_status_t st = negotiate(s, want, &got, result, &cfg);
        if (st != RIGCAL_STATUS_OK || *result == RIGCAL_CAPTURE_CONFIG_INVALID)
            return st;
        release_buffers(c);
        c->config.reset();
        int r = c->camera->configure(cfg.get());
        if (r < 0)
            return lc_fail(s, "configure", r);
        c->config = std::move(cfg);
        const lc::StreamConfiguration &sc = c->config->at(0);
        c->stream = sc.stream();
        c->pixfmt = got.pixfmt;
        c->width = got.width;
        c->height = got.height;
        c->stride = got.stride_bytes;
        c->allocator = std::make_unique<lc::FrameBufferAllocator>(c->camera);
        r = c->allocator->allocate(c->stream);
        if (r < 0) {
            st = lc_fail(s, "FrameBufferAllocator::allocate", r);
            release_buffers(c);
            return st;
        }
        uint32_t granted = (uint32_t)r;
        if (granted < 1 || c->allocator->buffers(c->stream).size() < 1) {
            release_buffers(c);
            return rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_NOMEM,
                                       "libcamera %s: no buffers allocated", c->id.c_str());
        }
        st = map_buffers(s);
        if (st != RIGCAL_STATUS_OK) {
            release_buffers(c);
            return st;
        }
        /* Requests beyond the interface's limit are never queued. */
        if (c->requests.size() > RIGCAL_SOURCE_MAX_BUFFERS)
            c->requests.resize(RIGCAL_SOURCE_MAX_BUFFERS);
        got.buffer_count = (uint32_t)c->requests.size();
        if (got.buffer_count != want.buffer_count)
            *result = RIGCAL_CAPTURE_CONFIG_ADJUSTED;
        *config = got;
        return RIGCAL_STATUS_OK;
    });
}

rigcal_status_t lcam_stop(rigcal_source_t *s)
{
    return guarded(s, [&] {
        camera_t *c = priv(s);
        rigcal_status_t st = RIGCAL_STATUS_OK;
        if (c->started) {
            /* Completes every queued request as cancelled before it returns. */
            int r = c->camera->stop();
            if (r < 0)
                st = lc_fail(s, "stop", r);
        }
        c->started = false;
        std::lock_guard<std::mutex> g(c->lock);
        c->completed.clear();
        return st;
    });
}

rigcal_status_t lcam_start(rigcal_source_t *s)
{
    return guarded(s, [&] {
        camera_t *c = priv(s);
        {
            std::lock_guard<std::mutex> g(c->lock);
            c->completed.clear();
            if (c->gone)
                return rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_NODEV,
                                           "libcamera %s: camera gone", c->id.c_str());
        }
        int r = c->camera->start();
        if (r < 0)
            return lc_fail(s, "start", r);
        c->started = true;
        rigcal_frame_counter_reset_(&c->counter);
        for (std::unique_ptr<lc::Request> &req : c->requests) {
            req->reuse(lc::Request::ReuseBuffers);
            r = c->camera->queueRequest(req.get());
            if (r < 0) {
                rigcal_status_t st = lc_fail(s, "queueRequest", r);
                (void)lcam_stop(s);
                return st;
            }
        }
        return RIGCAL_STATUS_OK;
    });
}

rigcal_status_t lcam_dequeue(rigcal_source_t *s, rigcal_frame_t *frame, int timeout_ms)
{
    return guarded(s, [&] {
        camera_t *c = priv(s);
        lc::Request *req = nullptr;
        {
            std::unique_lock<std::mutex> g(c->lock);
            auto ready = [&] {
                while (!c->completed.empty() &&
                       c->completed.front()->status() == lc::Request::RequestCancelled)
                    c->completed.pop_front(); /* cancelled by a stop: nothing to deliver */
                return c->gone || !c->completed.empty();
            };
            if (timeout_ms < 0)
                c->done.wait(g, ready);
            else if (!c->done.wait_for(g, std::chrono::milliseconds(timeout_ms), ready))
                return RIGCAL_STATUS_TIMEOUT;
            if (c->gone)
                return rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_NODEV,
                                           "libcamera %s: camera gone (unplugged?)", c->id.c_str());
            req = c->completed.front();
            c->completed.pop_front();
        }
        uint64_t index = req->cookie();
        if (index >= c->maps.size() || req->buffers().empty())
            return rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_INTERNAL,
                                       "libcamera %s: request %llu is not ours", c->id.c_str(),
                                       (unsigned long long)index);
        const lc::FrameBuffer *fb = req->buffers().begin()->second;
        const lc::FrameMetadata &md = fb->metadata();
        mapping_t &m = c->maps[index];
        size_t need = c->stride * (size_t)(c->height - 1) +
                      (size_t)c->width * rigcal_frame_plane0_bpp_(c->pixfmt);
        if (md.planes().empty() || md.planes()[0].bytesused < need)
            frame->flags |= RIGCAL_FRAME_SHORT;
        if (md.status != lc::FrameMetadata::FrameSuccess)
            frame->flags |= RIGCAL_FRAME_ERROR;
        rigcal_frame_view_(&frame->image, c->pixfmt, m.plane0, c->width, c->height, c->stride,
                           m.convert.empty() ? nullptr : m.convert.data());
        rigcal_frame_counter_next_(&c->counter, md.sequence, frame);
        std::optional<int64_t> sensor = req->metadata().get(lc::controls::SensorTimestamp);
        if (sensor) {
            frame->timestamp_ns = *sensor;
            frame->ts_source = RIGCAL_CAPTURE_TS_START_OF_EXPOSURE;
        } else {
            frame->timestamp_ns = (int64_t)md.timestamp;
            frame->ts_source = RIGCAL_CAPTURE_TS_UNKNOWN;
        }
        frame->buffer = (uint32_t)index;
        return RIGCAL_STATUS_OK;
    });
}

rigcal_status_t lcam_requeue(rigcal_source_t *s, const rigcal_frame_t *frame)
{
    return guarded(s, [&] {
        camera_t *c = priv(s);
        lc::Request *req = c->requests.at(frame->buffer).get();
        req->reuse(lc::Request::ReuseBuffers);
        int r = c->camera->queueRequest(req);
        if (r < 0)
            return lc_fail(s, "queueRequest", r);
        return RIGCAL_STATUS_OK;
    });
}

void lcam_close(rigcal_source_t *s)
{
    (void)guarded(s, [&] {
        camera_t *c = priv(s);
        if (c->started)
            (void)lcam_stop(s);
        release_buffers(c);
        c->config.reset();
        if (c->camera) {
            c->camera->requestCompleted.disconnect(c);
            c->camera->disconnected.disconnect(c);
            if (c->acquired)
                c->camera->release();
        }
        c->acquired = false;
        c->camera.reset();
        std::lock_guard<std::mutex> g(c->lock);
        c->completed.clear();
        return RIGCAL_STATUS_OK;
    });
}

void lcam_destroy(void *p)
{
    delete static_cast<camera_t *>(p);
}

const rigcal_source_ops_t k_ops = {
    "libcamera",  lcam_probe,   lcam_open, lcam_try_config, lcam_configure, lcam_start,
    lcam_dequeue, lcam_requeue, lcam_stop, lcam_close,      lcam_destroy,
};

} /* namespace */

extern "C" {

rigcal_capture_pixfmt_t rigcal_libcamera_pixfmt_from_fourcc_(uint32_t fourcc, uint64_t modifier)
{
    return from_format(lc::PixelFormat(fourcc, modifier));
}

uint32_t rigcal_libcamera_fourcc_of_(rigcal_capture_pixfmt_t pixfmt)
{
    return to_format(pixfmt).fourcc();
}

rigcal_status_t rigcal_libcamera_create(rigcal_libcamera_t **out, const rigcal_log_t *log)
{
    if (!out)
        return RIGCAL_STATUS_INVAL;
    *out = nullptr;
    bool expected = false;
    if (!g_manager_exists.compare_exchange_strong(expected, true))
        return RIGCAL_STATUS_STATE;
    try {
        auto m = std::make_unique<rigcal_libcamera>();
        if (log)
            m->log = *log;
        m->cm = std::make_unique<lc::CameraManager>();
        int r = m->cm->start();
        if (r < 0) {
            rigcal_log(&m->log, RIGCAL_LOG_ERROR, "libcamera: CameraManager::start: %s",
                       strerror(-r));
            m->cm.reset();
            g_manager_exists = false;
            return RIGCAL_STATUS_IO;
        }
        *out = m.release();
        return RIGCAL_STATUS_OK;
    } catch (const std::bad_alloc &) {
        g_manager_exists = false;
        return RIGCAL_STATUS_NOMEM;
    } catch (...) {
        g_manager_exists = false;
        return RIGCAL_STATUS_INTERNAL;
    }
}

void rigcal_libcamera_destroy(rigcal_libcamera_t *manager)
{
    if (!manager)
        return;
    try {
        manager->cm->stop();
        manager->cm.reset();
    } catch (...) {
        /* Nothing to report to: destroy cannot fail. */
    }
    delete manager;
    g_manager_exists = false;
}

const char *rigcal_libcamera_version(const rigcal_libcamera_t *manager)
{
    if (!manager)
        return "";
    return lc::CameraManager::version().c_str();
}

size_t rigcal_libcamera_count(const rigcal_libcamera_t *manager)
{
    if (!manager)
        return 0;
    try {
        return manager->cm->cameras().size();
    } catch (...) {
        return 0;
    }
}

rigcal_status_t rigcal_libcamera_id(const rigcal_libcamera_t *manager, size_t index, char *id,
                                    size_t cap)
{
    if (!manager || !id || !cap)
        return RIGCAL_STATUS_INVAL;
    try {
        std::vector<std::shared_ptr<lc::Camera>> cams = manager->cm->cameras();
        if (index >= cams.size())
            return RIGCAL_STATUS_NOTFOUND;
        const std::string &name = cams[index]->id();
        if (name.size() >= cap)
            return RIGCAL_STATUS_RANGE;
        memcpy(id, name.c_str(), name.size() + 1);
        return RIGCAL_STATUS_OK;
    } catch (const std::bad_alloc &) {
        return RIGCAL_STATUS_NOMEM;
    } catch (...) {
        return RIGCAL_STATUS_INTERNAL;
    }
}

void rigcal_libcamera_params_init(rigcal_libcamera_params_t *params)
{
    if (params)
        memset(params, 0, sizeof *params);
}

rigcal_status_t rigcal_libcamera_source_create(rigcal_source_t **out, rigcal_libcamera_t *manager,
                                               const char *camera_id,
                                               const rigcal_libcamera_params_t *params)
{
    if (!out || !manager || !camera_id || !*camera_id)
        return RIGCAL_STATUS_INVAL;
    *out = nullptr;
    try {
        auto c = std::make_unique<camera_t>();
        c->manager = manager;
        c->id = camera_id;
        rigcal_libcamera_params_init(&c->params);
        if (params)
            c->params = *params;
        int32_t camera = c->params.camera;
        rigcal_log_t log = c->params.log;
        return rigcal_source_new_(out, &k_ops, c.release(), camera, &log);
    } catch (const std::bad_alloc &) {
        return RIGCAL_STATUS_NOMEM;
    } catch (...) {
        return RIGCAL_STATUS_INTERNAL;
    }
}

} /* extern "C" */
