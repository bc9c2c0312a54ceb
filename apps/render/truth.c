/* SPDX-License-Identifier: MIT */
/* Ground-truth files of rendered images: JSON written atomically, and read back strictly. */
#include "render.h"

#include <cjson/cJSON.h>
#include <errno.h>
#include <fcntl.h>
#include <inttypes.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#define TRUTH_FORMAT "rigcal-render-truth"
#define TRUTH_VERSION 1

static const char *const side_names[] = {"mono", "left", "right"};

/* ---- Writing -------------------------------------------------------------------------------- */

/* A number in the fewest of 15, 16 or 17 significant digits that reads back as the same double
 * (cJSON's own printing accepts a 15-digit form within an epsilon, losing the last bit); NaN
 * and infinities as null. */
static cJSON *json_number(double v)
{
    if (!isfinite(v))
        return cJSON_CreateNull();
    char buf[32];
    for (int digits = 15; digits <= 17; digits++) {
        snprintf(buf, sizeof buf, "%.*g", digits, v);
        if (strtod(buf, NULL) == v)
            break;
    }
    return cJSON_CreateRaw(buf);
}

static cJSON *number_array(const double *v, int n)
{
    cJSON *a = cJSON_CreateArray();
    for (int i = 0; a && i < n; i++) {
        cJSON *x = json_number(v[i]);
        if (!x || !cJSON_AddItemToArray(a, x)) {
            cJSON_Delete(x);
            cJSON_Delete(a);
            return NULL;
        }
    }
    return a;
}

/* Adds `item` to `obj` under `key`; frees it and returns 0 on failure (or NULL item). */
static int add(cJSON *obj, const char *key, cJSON *item)
{
    if (!item)
        return 0;
    if (!cJSON_AddItemToObject(obj, key, item)) {
        cJSON_Delete(item);
        return 0;
    }
    return 1;
}

static cJSON *camera_json(const rigcal_camera_t *c)
{
    cJSON *o = cJSON_CreateObject();
    if (!o)
        return NULL;
    int ok = add(o, "model", cJSON_CreateString(rigcal_model_name(c->model))) &&
             add(o, "width", json_number(c->width)) && add(o, "height", json_number(c->height)) &&
             add(o, "fx", json_number(c->fx)) && add(o, "fy", json_number(c->fy)) &&
             add(o, "cx", json_number(c->cx)) && add(o, "cy", json_number(c->cy)) &&
             add(o, "skew", json_number(c->skew)) &&
             add(o, "dist", number_array(c->dist, rigcal_model_dist_count(c->model)));
    if (!ok) {
        cJSON_Delete(o);
        return NULL;
    }
    return o;
}

static cJSON *photometry_json(const rigcal_render_params_t *p, int32_t depth)
{
    cJSON *o = cJSON_CreateObject();
    if (!o)
        return NULL;
    char seed[24];
    snprintf(seed, sizeof seed, "%" PRIu64, p->seed);
    int ok = add(o, "black", json_number(p->black)) && add(o, "white", json_number(p->white)) &&
             add(o, "background", json_number(p->background)) &&
             add(o, "blur", json_number(p->blur)) && add(o, "noise", json_number(p->noise)) &&
             add(o, "vignetting", json_number(p->vignetting)) &&
             add(o, "gradient", json_number(p->gradient)) &&
             add(o, "gradient_angle", json_number(p->gradient_angle)) &&
             add(o, "seed", cJSON_CreateString(seed)) &&
             add(o, "samples", json_number(p->samples)) && add(o, "depth", json_number(depth));
    if (!ok) {
        cJSON_Delete(o);
        return NULL;
    }
    return o;
}

static cJSON *point_json(const rigcal_render_truth_point_t *p)
{
    cJSON *o = cJSON_CreateObject();
    if (!o)
        return NULL;
    int ok = add(o, "id", json_number(p->id)) && add(o, "target", number_array(p->target, 2)) &&
             add(o, "radius", json_number(p->radius)) &&
             add(o, "centre", number_array(p->centre, 2)) &&
             add(o, "ellipse", number_array(p->ellipse, 2)) &&
             add(o, "visible", cJSON_CreateBool(p->visibility == RIGCAL_RENDER_VISIBLE)) &&
             add(o, "visibility", cJSON_CreateString(rigcal_render_visibility_name(p->visibility)));
    if (!ok) {
        cJSON_Delete(o);
        return NULL;
    }
    return o;
}

char *rigcal_truth_to_json(const rigcal_truth_t *t)
{
    if (!t || (t->count > 0 && !t->points) || rigcal_camera_check(&t->camera) != RIGCAL_STATUS_OK)
        return NULL;
    if ((int)t->side < RIGCAL_RENDER_MONO || (int)t->side > RIGCAL_RENDER_RIGHT)
        return NULL;
    cJSON *root = cJSON_CreateObject();
    if (!root)
        return NULL;
    int ok = add(root, "format", cJSON_CreateString(TRUTH_FORMAT)) &&
             add(root, "version", json_number(TRUTH_VERSION)) &&
             add(root, "image", cJSON_CreateString(t->image)) &&
             add(root, "width", json_number(t->camera.width)) &&
             add(root, "height", json_number(t->camera.height)) &&
             add(root, "camera", camera_json(&t->camera)) &&
             add(root, "rt_camera_target", number_array(t->rt_camera_target, 6)) &&
             add(root, "target", cJSON_CreateString(t->target)) &&
             add(root, "photometry", photometry_json(&t->photometry, t->depth));
    if (ok && t->side != RIGCAL_RENDER_MONO) {
        cJSON *stereo = cJSON_CreateObject();
        ok = add(root, "stereo", stereo) &&
             add(stereo, "side", cJSON_CreateString(side_names[t->side])) &&
             add(stereo, "rt_right_left", number_array(t->rt_right_left, 6));
    }
    cJSON *points = ok ? cJSON_CreateArray() : NULL;
    ok = ok && add(root, "points", points);
    for (size_t i = 0; ok && i < t->count; i++) {
        cJSON *p = point_json(&t->points[i]);
        if (!p || !cJSON_AddItemToArray(points, p)) {
            cJSON_Delete(p);
            ok = 0;
        }
    }
    char *text = ok ? cJSON_Print(root) : NULL;
    cJSON_Delete(root);
    return text;
}

/* Writes `size` bytes to `path` by way of a temporary file in its folder and a rename. */
static rigcal_status_t write_atomic(const char *path, const char *data, size_t size)
{
    const char *slash = strrchr(path, '/');
    size_t dirlen = slash ? (size_t)(slash - path) : 0;
    const char *name = slash ? slash + 1 : path;
    if (!*name)
        return RIGCAL_STATUS_INVAL;
    size_t tmplen = dirlen + strlen(name) + 48;
    char *tmp = malloc(tmplen);
    if (!tmp)
        return RIGCAL_STATUS_NOMEM;
    /* O_EXCL with a fresh name rather than mkstemp: the file gets 0666 & ~umask like any other. */
    int fd = -1;
    for (unsigned attempt = 0; fd < 0 && attempt < 100; attempt++) {
        snprintf(tmp, tmplen, "%.*s%s.%s.tmp-%ld-%u", (int)dirlen, path, slash ? "/" : "", name,
                 (long)getpid(), attempt);
        fd = open(tmp, O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
        if (fd < 0 && errno != EEXIST)
            break;
    }
    if (fd < 0) {
        free(tmp);
        return RIGCAL_STATUS_IO;
    }
    int ok = 1;
    size_t done = 0;
    while (ok && done < size) {
        ssize_t n = write(fd, data + done, size - done);
        if (n < 0 && errno == EINTR)
            continue;
        if (n <= 0)
            ok = 0;
        else
            done += (size_t)n;
    }
    ok = ok && fsync(fd) == 0;
    ok = close(fd) == 0 && ok;
    ok = ok && rename(tmp, path) == 0;
    if (!ok)
        unlink(tmp);
    free(tmp);
    if (ok) {
        char *dir = slash ? strndup(path, dirlen ? dirlen : 1) : strdup(".");
        int dfd = dir ? open(dir, O_RDONLY | O_DIRECTORY) : -1;
        if (dfd >= 0) {
            fsync(dfd);
            close(dfd);
        }
        free(dir);
    }
    return ok ? RIGCAL_STATUS_OK : RIGCAL_STATUS_IO;
}

rigcal_status_t rigcal_truth_write(const char *path, const rigcal_truth_t *truth)
{
    if (!path || !*path || !truth)
        return RIGCAL_STATUS_INVAL;
    if (rigcal_camera_check(&truth->camera) != RIGCAL_STATUS_OK ||
        (truth->count > 0 && !truth->points))
        return RIGCAL_STATUS_INVAL;
    char *text = rigcal_truth_to_json(truth);
    if (!text)
        return RIGCAL_STATUS_NOMEM;
    size_t len = strlen(text);
    text[len] = '\n'; /* the terminating NUL becomes the file's final newline */
    rigcal_status_t st = write_atomic(path, text, len + 1);
    free(text);
    return st;
}

/* ---- Reading -------------------------------------------------------------------------------- */

/* A finite number (or, when `nan_ok`, null for NaN). */
static int get_number(double *out, const cJSON *item, int nan_ok)
{
    if (cJSON_IsNumber(item) && isfinite(item->valuedouble)) {
        *out = item->valuedouble;
        return 1;
    }
    if (nan_ok && cJSON_IsNull(item)) {
        *out = NAN;
        return 1;
    }
    return 0;
}

static int get_field(double *out, const cJSON *obj, const char *key)
{
    return get_number(out, cJSON_GetObjectItemCaseSensitive(obj, key), 0);
}

static int get_int(int32_t *out, const cJSON *obj, const char *key, double lo, double hi)
{
    double v;
    if (!get_field(&v, obj, key) || v != floor(v) || v < lo || v > hi)
        return 0;
    *out = (int32_t)v;
    return 1;
}

static int get_array(double *out, int n, const cJSON *item, int nan_ok)
{
    if (!cJSON_IsArray(item) || cJSON_GetArraySize(item) != n)
        return 0;
    int i = 0;
    const cJSON *x;
    cJSON_ArrayForEach(x, item)
    {
        if (!get_number(&out[i++], x, nan_ok))
            return 0;
    }
    return 1;
}

static int get_string(char *out, size_t capacity, const cJSON *obj, const char *key)
{
    const cJSON *s = cJSON_GetObjectItemCaseSensitive(obj, key);
    if (!cJSON_IsString(s) || !s->valuestring || strlen(s->valuestring) >= capacity)
        return 0;
    strcpy(out, s->valuestring);
    return 1;
}

static int parse_camera(rigcal_camera_t *c, const cJSON *o)
{
    char model[32];
    if (!cJSON_IsObject(o) || !get_string(model, sizeof model, o, "model") ||
        rigcal_model_from_name(&c->model, model) != RIGCAL_STATUS_OK)
        return 0;
    if (!get_int(&c->width, o, "width", 0, INT32_MAX) ||
        !get_int(&c->height, o, "height", 0, INT32_MAX) || !get_field(&c->fx, o, "fx") ||
        !get_field(&c->fy, o, "fy") || !get_field(&c->cx, o, "cx") || !get_field(&c->cy, o, "cy") ||
        !get_field(&c->skew, o, "skew"))
        return 0;
    memset(c->dist, 0, sizeof c->dist);
    if (!get_array(c->dist, rigcal_model_dist_count(c->model),
                   cJSON_GetObjectItemCaseSensitive(o, "dist"), 0))
        return 0;
    return rigcal_camera_check(c) == RIGCAL_STATUS_OK;
}

static int parse_photometry(rigcal_render_params_t *p, int32_t *depth, const cJSON *o)
{
    rigcal_render_params_init(p);
    char seed[24];
    if (!cJSON_IsObject(o) || !get_field(&p->black, o, "black") ||
        !get_field(&p->white, o, "white") || !get_field(&p->background, o, "background") ||
        !get_field(&p->blur, o, "blur") || !get_field(&p->noise, o, "noise") ||
        !get_field(&p->vignetting, o, "vignetting") || !get_field(&p->gradient, o, "gradient") ||
        !get_field(&p->gradient_angle, o, "gradient_angle") ||
        !get_string(seed, sizeof seed, o, "seed") || !get_int(&p->samples, o, "samples", 1, 4096) ||
        !get_int(depth, o, "depth", 1, 16))
        return 0;
    if (seed[0] < '0' || seed[0] > '9')
        return 0;
    char *end = NULL;
    errno = 0;
    unsigned long long s = strtoull(seed, &end, 10);
    if (*end != '\0' || errno == ERANGE)
        return 0;
    p->seed = (uint64_t)s;
    return 1;
}

static int parse_point(rigcal_render_truth_point_t *p, const cJSON *o)
{
    char vis[16];
    if (!cJSON_IsObject(o) || !get_int(&p->id, o, "id", 0, INT32_MAX) ||
        !get_array(p->target, 2, cJSON_GetObjectItemCaseSensitive(o, "target"), 0) ||
        !get_field(&p->radius, o, "radius") ||
        !get_array(p->centre, 2, cJSON_GetObjectItemCaseSensitive(o, "centre"), 1) ||
        !get_array(p->ellipse, 2, cJSON_GetObjectItemCaseSensitive(o, "ellipse"), 1) ||
        !get_string(vis, sizeof vis, o, "visibility") ||
        rigcal_render_visibility_from_name(&p->visibility, vis) != RIGCAL_STATUS_OK)
        return 0;
    const cJSON *visible = cJSON_GetObjectItemCaseSensitive(o, "visible");
    if (!cJSON_IsBool(visible) || cJSON_IsTrue(visible) != (p->visibility == RIGCAL_RENDER_VISIBLE))
        return 0;
    return 1;
}

static rigcal_status_t parse_root(rigcal_truth_t *t, const cJSON *root)
{
    char format[32];
    int32_t version = 0, width = 0, height = 0;
    if (!cJSON_IsObject(root) || !get_string(format, sizeof format, root, "format") ||
        strcmp(format, TRUTH_FORMAT) != 0 || !get_int(&version, root, "version", 1, 1e9) ||
        version != TRUTH_VERSION)
        return RIGCAL_STATUS_FORMAT;
    if (!get_string(t->image, sizeof t->image, root, "image") ||
        !get_int(&width, root, "width", 0, INT32_MAX) ||
        !get_int(&height, root, "height", 0, INT32_MAX) ||
        !parse_camera(&t->camera, cJSON_GetObjectItemCaseSensitive(root, "camera")) ||
        width != t->camera.width || height != t->camera.height ||
        !get_array(t->rt_camera_target, 6,
                   cJSON_GetObjectItemCaseSensitive(root, "rt_camera_target"), 0) ||
        !get_string(t->target, sizeof t->target, root, "target") ||
        !parse_photometry(&t->photometry, &t->depth,
                          cJSON_GetObjectItemCaseSensitive(root, "photometry")))
        return RIGCAL_STATUS_FORMAT;
    const cJSON *stereo = cJSON_GetObjectItemCaseSensitive(root, "stereo");
    t->side = RIGCAL_RENDER_MONO;
    if (stereo) {
        char side[8];
        if (!cJSON_IsObject(stereo) || !get_string(side, sizeof side, stereo, "side") ||
            !get_array(t->rt_right_left, 6,
                       cJSON_GetObjectItemCaseSensitive(stereo, "rt_right_left"), 0))
            return RIGCAL_STATUS_FORMAT;
        if (!strcmp(side, "left"))
            t->side = RIGCAL_RENDER_LEFT;
        else if (!strcmp(side, "right"))
            t->side = RIGCAL_RENDER_RIGHT;
        else
            return RIGCAL_STATUS_FORMAT;
    }
    const cJSON *points = cJSON_GetObjectItemCaseSensitive(root, "points");
    if (!cJSON_IsArray(points))
        return RIGCAL_STATUS_FORMAT;
    int n = cJSON_GetArraySize(points);
    if (n > 0) {
        t->points = calloc((size_t)n, sizeof *t->points);
        if (!t->points)
            return RIGCAL_STATUS_NOMEM;
    }
    const cJSON *p;
    cJSON_ArrayForEach(p, points)
    {
        if (!parse_point(&t->points[t->count], p))
            return RIGCAL_STATUS_FORMAT;
        t->count++;
    }
    return RIGCAL_STATUS_OK;
}

rigcal_status_t rigcal_truth_parse(rigcal_truth_t *out, const char *text, size_t length)
{
    if (!out)
        return RIGCAL_STATUS_INVAL;
    memset(out, 0, sizeof *out);
    if (!text)
        return RIGCAL_STATUS_INVAL;
    cJSON *root = cJSON_ParseWithLength(text, length);
    if (!root)
        return RIGCAL_STATUS_FORMAT;
    rigcal_status_t st = parse_root(out, root);
    cJSON_Delete(root);
    if (st != RIGCAL_STATUS_OK)
        rigcal_truth_free(out);
    return st;
}

rigcal_status_t rigcal_truth_read(rigcal_truth_t *out, const char *path)
{
    if (!out)
        return RIGCAL_STATUS_INVAL;
    memset(out, 0, sizeof *out);
    if (!path)
        return RIGCAL_STATUS_INVAL;
    FILE *f = fopen(path, "rb");
    if (!f)
        return RIGCAL_STATUS_IO;
    size_t cap = 1 << 16, len = 0;
    char *buf = malloc(cap);
    rigcal_status_t st = buf ? RIGCAL_STATUS_OK : RIGCAL_STATUS_NOMEM;
    while (st == RIGCAL_STATUS_OK) {
        if (len == cap) {
            /* Truth files are a few hundred bytes per circle; 256 MiB is far beyond any. */
            if (cap >= ((size_t)1 << 28)) {
                st = RIGCAL_STATUS_FORMAT;
                break;
            }
            char *bigger = realloc(buf, cap * 2);
            if (!bigger) {
                st = RIGCAL_STATUS_NOMEM;
                break;
            }
            buf = bigger;
            cap *= 2;
        }
        size_t n = fread(buf + len, 1, cap - len, f);
        len += n;
        if (n == 0) {
            if (ferror(f))
                st = RIGCAL_STATUS_IO;
            break;
        }
    }
    fclose(f);
    if (st == RIGCAL_STATUS_OK)
        st = rigcal_truth_parse(out, buf, len);
    free(buf);
    return st;
}

void rigcal_truth_free(rigcal_truth_t *truth)
{
    if (!truth)
        return;
    free(truth->points);
    memset(truth, 0, sizeof *truth);
}
