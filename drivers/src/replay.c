/* SPDX-License-Identifier: MIT */
/* The replay backend: one camera of a recorded folder played back as a frame source. */
#include "rigcal/recording.h"

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <time.h>

#include "pgm.h"
#include "source_impl.h"

#define CSV_HEADER "camera,sequence,timestamp_ns,file"

/* One line of frames.csv that concerns this camera: a frame, or a problem to report when the
 * stream reaches it (so errors arrive in order, between the frames around them). */
typedef struct {
    unsigned line;
    rigcal_status_t status; /* OK: a frame; else the error dequeue returns here */
    uint64_t sequence;
    int64_t timestamp_ns;
    char *text; /* the file name of a frame, or the error detail */
} item_t;

typedef struct {
    char *folder;
    rigcal_replay_params_t params;
    item_t *items;
    size_t n_items;
    size_t pos; /* next item to deliver */
    rigcal_pgm_header_t header;
    uint64_t n_frames;
    rigcal_image_t slots[RIGCAL_SOURCE_MAX_BUFFERS];
    uint32_t n_slots;
    uint64_t busy; /* slots held by the caller */
    int have_expected;
    uint64_t expected_sequence; /* what the next frame's sequence would be without losses */
    int64_t wall0_ns;           /* pacing: when the stream started */
    int64_t rec0_ns;            /* pacing: the first frame's recorded time */
} replay_t;

void rigcal_replay_params_init(rigcal_replay_params_t *params)
{
    if (!params)
        return;
    memset(params, 0, sizeof *params);
    params->seed = 1;
    params->ts_source = RIGCAL_CAPTURE_TS_UNKNOWN;
}

/* splitmix64 (Steele, Lea, Flood 2014): a full-period mixer, so drops and jitter can be a pure
 * function of (seed, camera, sequence) instead of a stream that timing could desynchronise. */
static uint64_t mix64(uint64_t x)
{
    x += 0x9e3779b97f4a7c15ull;
    x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ull;
    x = (x ^ (x >> 27)) * 0x94d049bb133111ebull;
    return x ^ (x >> 31);
}

static uint64_t frame_hash(const replay_t *r, uint64_t sequence, uint64_t salt)
{
    return mix64(mix64(mix64(r->params.seed) ^ (uint64_t)(uint32_t)r->params.camera) ^
                 mix64(sequence * 2 + salt));
}

static int is_dropped(const replay_t *r, uint64_t sequence)
{
    if (r->params.drop_rate <= 0.0)
        return 0;
    /* 53 bits: an exact double in [0, 1). */
    double u = (double)(frame_hash(r, sequence, 0) >> 11) * (1.0 / 9007199254740992.0);
    return u < r->params.drop_rate;
}

static int64_t jitter_of(const replay_t *r, uint64_t sequence)
{
    if (r->params.jitter_ns <= 0)
        return 0;
    uint64_t span = (uint64_t)r->params.jitter_ns * 2 + 1;
    return (int64_t)(frame_hash(r, sequence, 1) % span) - r->params.jitter_ns;
}

static void free_items(replay_t *r)
{
    for (size_t i = 0; i < r->n_items; i++)
        free(r->items[i].text);
    free(r->items);
    r->items = NULL;
    r->n_items = 0;
}

static void free_slots(replay_t *r)
{
    for (uint32_t i = 0; i < r->n_slots; i++)
        rigcal_image_free(&r->slots[i]);
    r->n_slots = 0;
    r->busy = 0;
}

static void replay_destroy(void *priv)
{
    replay_t *r = priv;
    if (!r)
        return;
    free_slots(r);
    free_items(r);
    free(r->folder);
    free(r);
}

static char *csv_path(const replay_t *r)
{
    size_t n = strlen(r->folder) + sizeof "/frames.csv";
    char *p = malloc(n);
    if (p)
        snprintf(p, n, "%s/frames.csv", r->folder);
    return p;
}

static rigcal_status_t push_item(replay_t *r, size_t *cap, unsigned line, rigcal_status_t status,
                                 uint64_t sequence, int64_t ts, const char *text)
{
    if (r->n_items == *cap) {
        size_t ncap = *cap ? *cap * 2 : 256;
        item_t *n = realloc(r->items, ncap * sizeof *n);
        if (!n)
            return RIGCAL_STATUS_NOMEM;
        r->items = n;
        *cap = ncap;
    }
    char *copy = strdup(text);
    if (!copy)
        return RIGCAL_STATUS_NOMEM;
    r->items[r->n_items++] = (item_t){line, status, sequence, ts, copy};
    return RIGCAL_STATUS_OK;
}

/* Strict unsigned decimal: digits only, no sign, no blanks, no overflow past `max`. */
static int parse_u64(const char *s, uint64_t max, uint64_t *out)
{
    if (!*s)
        return -1;
    uint64_t v = 0;
    for (; *s; s++) {
        if (*s < '0' || *s > '9')
            return -1;
        uint64_t d = (uint64_t)(*s - '0');
        if (v > (max - d) / 10)
            return -1;
        v = v * 10 + d;
    }
    *out = v;
    return 0;
}

/* A frame file must stay inside the recording: relative, no "..", nothing odd. */
static int file_name_ok(const char *f)
{
    if (!*f || f[0] == '/')
        return 0;
    for (const char *p = f; *p; p++)
        if ((unsigned char)*p < 0x20)
            return 0;
    const char *p = f;
    while (*p) {
        const char *e = strchr(p, '/');
        size_t len = e ? (size_t)(e - p) : strlen(p);
        if (len == 0 || (len == 2 && p[0] == '.' && p[1] == '.'))
            return 0;
        p += len + (e ? 1 : 0);
        if (e && !*p)
            return 0;
    }
    return 1;
}

/* Parses one data line. Returns 1 for a line of another camera, 0 when handled (a frame or an
 * error item pushed), or a negative status for NOMEM. Ordering is checked against the camera's
 * previous good frame, so one bad line does not condemn the lines after it. */
static int parse_line(replay_t *r, size_t *cap, unsigned lineno, char *line, int truncated,
                      const char *csv, rigcal_status_t *fatal)
{
    char why[256];
    char *field[4];
    int n = 0;
    char *p = line;
    field[n++] = p;
    for (; *p; p++)
        if (*p == ',') {
            *p = '\0';
            if (n == 4) {
                n = 5;
                break;
            }
            field[n++] = p + 1;
        }
    uint64_t camera, sequence, ts;
    int camera_ok = n >= 1 && parse_u64(field[0], 15, &camera) == 0;
    if (camera_ok && camera != (uint64_t)r->params.camera)
        return 1;
    const char *problem = NULL;
    if (truncated)
        problem = "truncated last line (no newline)";
    else if (n != 4)
        problem = "expected 4 fields: camera,sequence,timestamp_ns,file";
    else if (!camera_ok)
        problem = "camera is not an integer in 0..15";
    else if (parse_u64(field[1], UINT64_MAX, &sequence))
        problem = "sequence is not an unsigned integer";
    else if (parse_u64(field[2], INT64_MAX, &ts))
        problem = "timestamp_ns is not a non-negative integer";
    else if (!file_name_ok(field[3]))
        problem = "file must be a relative path inside the recording";
    rigcal_status_t st;
    if (problem) {
        snprintf(why, sizeof why, "%s:%u: %s", csv, lineno, problem);
        st = push_item(r, cap, lineno, RIGCAL_STATUS_FORMAT, 0, 0, why);
    } else {
        /* Compare with the last good frame: a repeat or step back is reported and skipped. */
        const item_t *last = NULL;
        for (size_t i = r->n_items; i-- > 0;)
            if (r->items[i].status == RIGCAL_STATUS_OK) {
                last = &r->items[i];
                break;
            }
        if (last && sequence == last->sequence) {
            snprintf(why, sizeof why, "%s:%u: duplicate sequence %llu (line %u has it)", csv,
                     lineno, (unsigned long long)sequence, last->line);
            st = push_item(r, cap, lineno, RIGCAL_STATUS_FORMAT, sequence, 0, why);
        } else if (last && sequence < last->sequence) {
            snprintf(why, sizeof why, "%s:%u: sequence %llu goes back (line %u has %llu)", csv,
                     lineno, (unsigned long long)sequence, last->line,
                     (unsigned long long)last->sequence);
            st = push_item(r, cap, lineno, RIGCAL_STATUS_FORMAT, sequence, 0, why);
        } else if (last && (int64_t)ts < last->timestamp_ns) {
            snprintf(why, sizeof why, "%s:%u: timestamp %lld goes back (line %u has %lld)", csv,
                     lineno, (long long)ts, last->line, (long long)last->timestamp_ns);
            st = push_item(r, cap, lineno, RIGCAL_STATUS_FORMAT, sequence, 0, why);
        } else {
            st = push_item(r, cap, lineno, RIGCAL_STATUS_OK, sequence, (int64_t)ts, field[3]);
            if (st == RIGCAL_STATUS_OK)
                r->n_frames++;
        }
    }
    if (st != RIGCAL_STATUS_OK) {
        *fatal = st;
        return -1;
    }
    return 0;
}

static rigcal_status_t load_csv(rigcal_source_t *s, replay_t *r)
{
    free_items(r);
    r->n_frames = 0;
    char *csv = csv_path(r);
    if (!csv)
        return RIGCAL_STATUS_NOMEM;
    FILE *f = fopen(csv, "rb");
    if (!f) {
        int e = errno;
        rigcal_status_t st = rigcal_source_fail_(
            s, RIGCAL_LOG_ERROR,
            e == ENOENT || e == ENOTDIR ? RIGCAL_STATUS_NOTFOUND : RIGCAL_STATUS_IO, "%s: %s", csv,
            strerror(e));
        free(csv);
        return st;
    }
    rigcal_status_t st = RIGCAL_STATUS_OK;
    size_t cap = 0;
    char *line = NULL;
    size_t line_cap = 0;
    ssize_t len;
    unsigned lineno = 0;
    while (st == RIGCAL_STATUS_OK && (len = getline(&line, &line_cap, f)) >= 0) {
        lineno++;
        int truncated = len == 0 || line[len - 1] != '\n';
        if (!truncated)
            line[--len] = '\0';
        if (len > 0 && line[len - 1] == '\r')
            line[--len] = '\0';
        if (lineno == 1) {
            if (strcmp(line, CSV_HEADER) != 0 || truncated)
                st = rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_FORMAT,
                                         "%s:1: header must be \"" CSV_HEADER "\"", csv);
            continue;
        }
        if ((size_t)len != strlen(line)) {
            char why[300];
            snprintf(why, sizeof why, "%s:%u: NUL byte in line", csv, lineno);
            st = push_item(r, &cap, lineno, RIGCAL_STATUS_FORMAT, 0, 0, why);
            continue;
        }
        parse_line(r, &cap, lineno, line, truncated, csv, &st);
    }
    if (st == RIGCAL_STATUS_OK && ferror(f))
        st = rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_IO, "%s: read error", csv);
    if (st == RIGCAL_STATUS_OK && lineno == 0)
        st = rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_FORMAT, "%s: empty file", csv);
    free(line);
    fclose(f);
    free(csv);
    return st;
}

static char *frame_path(const replay_t *r, const item_t *it)
{
    size_t n = strlen(r->folder) + strlen(it->text) + 2;
    char *p = malloc(n);
    if (p)
        snprintf(p, n, "%s/%s", r->folder, it->text);
    return p;
}

/* Frame files are PGM unless a decoder is given and the name does not end in ".pgm". */
static int uses_decoder(const replay_t *r, const char *path)
{
    size_t n = strlen(path);
    return r->params.decode && !(n >= 4 && strcasecmp(path + n - 4, ".pgm") == 0);
}

static rigcal_status_t decode_frame(const replay_t *r, const char *path, rigcal_image_t *img,
                                    char *why, size_t why_cap)
{
    memset(img, 0, sizeof *img);
    why[0] = '\0';
    rigcal_status_t st = r->params.decode(r->params.decode_user, path, img, why, why_cap);
    if (st == RIGCAL_STATUS_OK && rigcal_image_check(img) != RIGCAL_STATUS_OK) {
        rigcal_image_free(img);
        snprintf(why, why_cap, "%s: the decoder gave no valid image", path);
        st = RIGCAL_STATUS_FORMAT;
    } else if (st != RIGCAL_STATUS_OK && !why[0]) {
        snprintf(why, why_cap, "%s: %s", path, rigcal_strerror(st));
    }
    return st;
}

/* The header of a frame file, by the PGM reader or the decoder. */
static rigcal_status_t probe_frame(const replay_t *r, const char *path, rigcal_pgm_header_t *h,
                                   char *why, size_t why_cap)
{
    if (!uses_decoder(r, path))
        return rigcal_pgm_probe_(path, h, why, why_cap);
    rigcal_image_t img;
    rigcal_status_t st = decode_frame(r, path, &img, why, why_cap);
    if (st != RIGCAL_STATUS_OK)
        return st;
    h->width = img.width;
    h->height = img.height;
    h->format = img.format;
    h->bits = img.format == RIGCAL_IMAGE_GREY8 ? 8 : img.bits;
    h->maxval = (int32_t)((1u << h->bits) - 1u);
    rigcal_image_free(&img);
    return RIGCAL_STATUS_OK;
}

/* Reads a frame file into `dst` (the stream's size and depth, else FORMAT). */
static rigcal_status_t load_frame(const replay_t *r, const char *path, const rigcal_image_t *dst,
                                  char *why, size_t why_cap)
{
    if (!uses_decoder(r, path))
        return rigcal_pgm_load_(path, dst, why, why_cap);
    rigcal_image_t img;
    rigcal_status_t st = decode_frame(r, path, &img, why, why_cap);
    if (st != RIGCAL_STATUS_OK)
        return st;
    int32_t bits = img.format == RIGCAL_IMAGE_GREY8 ? 8 : img.bits;
    if (img.width != dst->width || img.height != dst->height || img.format != dst->format ||
        bits != dst->bits) {
        snprintf(why, why_cap, "%s: %dx%d %d-bit, the stream is %dx%d %d-bit", path, (int)img.width,
                 (int)img.height, (int)bits, (int)dst->width, (int)dst->height, (int)dst->bits);
        rigcal_image_free(&img);
        return RIGCAL_STATUS_FORMAT;
    }
    size_t row = (size_t)img.width * rigcal_image_format_bytes(img.format);
    for (int32_t y = 0; y < img.height; y++)
        memcpy(rigcal_image_row(dst, y), rigcal_image_row(&img, y), row);
    rigcal_image_free(&img);
    return RIGCAL_STATUS_OK;
}

/* The stream's geometry is the first frame file that reads as a PGM: a damaged first frame is
 * one bad frame, not a bad recording. */
static rigcal_status_t find_geometry(rigcal_source_t *s, replay_t *r)
{
    char why[320] = "";
    rigcal_status_t last = RIGCAL_STATUS_NOTFOUND;
    for (size_t i = 0; i < r->n_items; i++) {
        if (r->items[i].status != RIGCAL_STATUS_OK)
            continue;
        char *path = frame_path(r, &r->items[i]);
        if (!path)
            return RIGCAL_STATUS_NOMEM;
        last = probe_frame(r, path, &r->header, why, sizeof why);
        free(path);
        if (last == RIGCAL_STATUS_OK)
            return RIGCAL_STATUS_OK;
    }
    if (r->n_frames == 0)
        return rigcal_source_fail_(s, RIGCAL_LOG_ERROR, RIGCAL_STATUS_NOTFOUND,
                                   "%s/frames.csv: no frames of camera %d", r->folder,
                                   (int)r->params.camera);
    return rigcal_source_fail_(s, RIGCAL_LOG_ERROR, last,
                               "no readable frame of camera %d (last: %s)", (int)r->params.camera,
                               why);
}

static rigcal_status_t replay_probe(rigcal_source_t *s, rigcal_source_info_t *info)
{
    replay_t *r = rigcal_source_priv_(s);
    rigcal_status_t st = load_csv(s, r);
    if (st == RIGCAL_STATUS_OK) {
        snprintf(info->driver, sizeof info->driver, "replay");
        snprintf(info->card, sizeof info->card, "%s", r->folder);
        snprintf(info->bus_info, sizeof info->bus_info, "replay:camera%d", (int)r->params.camera);
        info->frames = r->n_frames;
    }
    free_items(r);
    return st;
}

static rigcal_status_t replay_open(rigcal_source_t *s)
{
    replay_t *r = rigcal_source_priv_(s);
    rigcal_status_t st = load_csv(s, r);
    if (st == RIGCAL_STATUS_OK)
        st = find_geometry(s, r);
    return st;
}

static rigcal_capture_pixfmt_t recorded_pixfmt(const replay_t *r)
{
    if (r->header.format == RIGCAL_IMAGE_GREY8)
        return RIGCAL_CAPTURE_PIXFMT_GREY;
    if (r->header.bits == 10)
        return RIGCAL_CAPTURE_PIXFMT_Y10;
    if (r->header.bits == 12)
        return RIGCAL_CAPTURE_PIXFMT_Y12;
    return RIGCAL_CAPTURE_PIXFMT_Y16;
}

static rigcal_status_t replay_try_config(rigcal_source_t *s, rigcal_capture_config_t *config,
                                         rigcal_capture_config_result_t *result)
{
    replay_t *r = rigcal_source_priv_(s);
    rigcal_capture_config_t want = *config;
    config->width = r->header.width;
    config->height = r->header.height;
    config->pixfmt = recorded_pixfmt(r);
    config->stride_bytes = (size_t)r->header.width * rigcal_image_format_bytes(r->header.format);
    if (config->buffer_count == 0)
        config->buffer_count = 4;
    int changed = (want.width && want.width != config->width) ||
                  (want.height && want.height != config->height) ||
                  (want.pixfmt != RIGCAL_CAPTURE_PIXFMT_NONE && want.pixfmt != config->pixfmt);
    *result = changed ? RIGCAL_CAPTURE_CONFIG_ADJUSTED : RIGCAL_CAPTURE_CONFIG_VALID;
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t replay_configure(rigcal_source_t *s, rigcal_capture_config_t *config,
                                        rigcal_capture_config_result_t *result)
{
    replay_t *r = rigcal_source_priv_(s);
    rigcal_status_t st = replay_try_config(s, config, result);
    if (st != RIGCAL_STATUS_OK)
        return st;
    free_slots(r);
    for (uint32_t i = 0; i < config->buffer_count; i++) {
        st = rigcal_image_alloc(&r->slots[i], r->header.width, r->header.height, r->header.format);
        if (st != RIGCAL_STATUS_OK) {
            free_slots(r);
            return st;
        }
        r->slots[i].bits = r->header.bits;
        r->n_slots = i + 1;
    }
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t replay_start(rigcal_source_t *s)
{
    replay_t *r = rigcal_source_priv_(s);
    r->pos = 0;
    r->busy = 0;
    r->have_expected = 0;
    r->wall0_ns = rigcal_source_now_ns_();
    r->rec0_ns = 0;
    for (size_t i = 0; i < r->n_items; i++)
        if (r->items[i].status == RIGCAL_STATUS_OK) {
            r->rec0_ns = r->items[i].timestamp_ns;
            break;
        }
    return RIGCAL_STATUS_OK;
}

static void sleep_until(int64_t t_ns)
{
    struct timespec ts = {(time_t)(t_ns / 1000000000), (long)(t_ns % 1000000000)};
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR)
        ;
}

static rigcal_status_t replay_dequeue(rigcal_source_t *s, rigcal_frame_t *frame, int timeout_ms)
{
    replay_t *r = rigcal_source_priv_(s);
    int64_t deadline =
        timeout_ms < 0 ? INT64_MAX : rigcal_source_now_ns_() + (int64_t)timeout_ms * 1000000;
    for (;;) {
        if (r->pos >= r->n_items)
            return rigcal_source_fail_(s, RIGCAL_LOG_DEBUG, RIGCAL_STATUS_NODEV,
                                       "%s: end of recording", r->folder);
        const item_t *it = &r->items[r->pos];
        if (it->status != RIGCAL_STATUS_OK) {
            r->pos++;
            return rigcal_source_fail_(s, RIGCAL_LOG_WARN, it->status, "%s", it->text);
        }
        if (!r->have_expected) {
            r->expected_sequence = it->sequence;
            r->have_expected = 1;
        }
        if (is_dropped(r, it->sequence)) {
            r->pos++;
            continue;
        }
        if (r->params.paced) {
            int64_t due = r->wall0_ns + (it->timestamp_ns - r->rec0_ns);
            if (rigcal_source_now_ns_() < due) {
                if (due > deadline) {
                    if (deadline != INT64_MAX)
                        sleep_until(deadline);
                    return RIGCAL_STATUS_TIMEOUT;
                }
                sleep_until(due);
            }
        }
        uint32_t slot = 0;
        while (slot < r->n_slots && ((r->busy >> slot) & 1u))
            slot++;
        char *path = frame_path(r, it);
        if (!path)
            return RIGCAL_STATUS_NOMEM;
        char why[300];
        rigcal_status_t st = load_frame(r, path, &r->slots[slot], why, sizeof why);
        free(path);
        r->pos++;
        if (st != RIGCAL_STATUS_OK)
            return rigcal_source_fail_(s, RIGCAL_LOG_WARN, st, "%s/frames.csv:%u: %s", r->folder,
                                       it->line, why);
        r->busy |= 1ull << slot;
        frame->image = r->slots[slot];
        frame->sequence = it->sequence;
        frame->timestamp_ns = it->timestamp_ns + jitter_of(r, it->sequence);
        frame->ts_source = r->params.ts_source;
        uint64_t lost = it->sequence - r->expected_sequence;
        frame->dropped_before = lost > UINT32_MAX ? UINT32_MAX : (uint32_t)lost;
        frame->buffer = slot;
        r->expected_sequence = it->sequence + 1;
        return RIGCAL_STATUS_OK;
    }
}

static rigcal_status_t replay_requeue(rigcal_source_t *s, const rigcal_frame_t *frame)
{
    replay_t *r = rigcal_source_priv_(s);
    r->busy &= ~(1ull << frame->buffer);
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t replay_stop(rigcal_source_t *s)
{
    replay_t *r = rigcal_source_priv_(s);
    r->busy = 0;
    return RIGCAL_STATUS_OK;
}

static void replay_close(rigcal_source_t *s)
{
    replay_t *r = rigcal_source_priv_(s);
    free_slots(r);
    free_items(r);
}

static const rigcal_source_ops_t replay_ops = {
    .name = "replay",
    .probe = replay_probe,
    .open = replay_open,
    .try_config = replay_try_config,
    .configure = replay_configure,
    .start = replay_start,
    .dequeue = replay_dequeue,
    .requeue = replay_requeue,
    .stop = replay_stop,
    .close = replay_close,
    .destroy = replay_destroy,
};

rigcal_status_t rigcal_replay_source_create(rigcal_source_t **out, const char *folder,
                                            const rigcal_replay_params_t *params)
{
    if (!out || !folder || !*folder)
        return RIGCAL_STATUS_INVAL;
    *out = NULL;
    rigcal_replay_params_t p;
    rigcal_replay_params_init(&p);
    if (params)
        p = *params;
    if (p.camera < 0 || p.camera > 15 || !(p.drop_rate >= 0.0 && p.drop_rate <= 1.0) ||
        p.jitter_ns < 0 || p.jitter_ns > INT64_MAX / 4)
        return RIGCAL_STATUS_INVAL;
    replay_t *r = calloc(1, sizeof *r);
    if (!r)
        return RIGCAL_STATUS_NOMEM;
    r->params = p;
    r->folder = strdup(folder);
    if (!r->folder) {
        free(r);
        return RIGCAL_STATUS_NOMEM;
    }
    return rigcal_source_new_(out, &replay_ops, r, p.camera, &p.log);
}
