/* SPDX-License-Identifier: MIT */
/* The truth of a rendered rig recording and errors against it. */
#include "rigtruth.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <cjson/cJSON.h>

#include "rigcal/rigfile.h"

#define FORMAT_NAME "rigcal-rig-truth"

static void put_camera(char **p, size_t *left, const char *key, const rigcal_camera_t *c)
{
    int n = snprintf(*p, *left,
                     "  \"%s\": {\"model\": \"%s\", \"width\": %d, \"height\": %d, \"fx\": %.17g, "
                     "\"fy\": %.17g, \"cx\": %.17g, \"cy\": %.17g, \"skew\": %.17g, \"dist\": [",
                     key, rigcal_model_name(c->model), (int)c->width, (int)c->height, c->fx, c->fy,
                     c->cx, c->cy, c->skew);
    if (n < 0 || (size_t)n >= *left)
        return;
    *p += n, *left -= (size_t)n;
    int nd = rigcal_model_dist_count(c->model);
    for (int i = 0; i < nd; i++) {
        n = snprintf(*p, *left, "%s%.17g", i ? ", " : "", c->dist[i]);
        if (n < 0 || (size_t)n >= *left)
            return;
        *p += n, *left -= (size_t)n;
    }
    n = snprintf(*p, *left, "]},\n");
    if (n > 0 && (size_t)n < *left)
        *p += n, *left -= (size_t)n;
}

rigcal_status_t daemon_rig_truth_write(const char *path, const daemon_rig_truth_t *t, char *msg,
                                       size_t msg_size)
{
    char buf[4096];
    char *p = buf;
    size_t left = sizeof buf;
    int n = snprintf(p, left,
                     "{\n  \"format\": \"" FORMAT_NAME "\",\n  \"version\": 1,\n"
                     "  \"target\": \"%s\",\n  \"fps\": %.17g,\n  \"frames\": %d,\n",
                     t->target, t->fps, t->frames);
    p += n, left -= (size_t)n;
    put_camera(&p, &left, "left", &t->left);
    put_camera(&p, &left, "right", &t->right);
    n = snprintf(p, left, "  \"rt_right_left\": [%.17g, %.17g, %.17g, %.17g, %.17g, %.17g]\n}\n",
                 t->rt_right_left[0], t->rt_right_left[1], t->rt_right_left[2], t->rt_right_left[3],
                 t->rt_right_left[4], t->rt_right_left[5]);
    if (n < 0 || (size_t)n >= left) {
        snprintf(msg, msg_size, "%s: truth too long", path);
        return RIGCAL_STATUS_RANGE;
    }
    p += n;
    return rigcal_file_write_atomic(path, buf, (size_t)(p - buf), msg, msg_size);
}

static int get_number(double *out, const cJSON *obj, const char *key)
{
    const cJSON *v = cJSON_GetObjectItemCaseSensitive(obj, key);
    if (!cJSON_IsNumber(v) || !isfinite(v->valuedouble))
        return -1;
    *out = v->valuedouble;
    return 0;
}

static int get_camera(rigcal_camera_t *c, const cJSON *root, const char *key, char *what,
                      size_t what_size)
{
    const cJSON *o = cJSON_GetObjectItemCaseSensitive(root, key);
    const cJSON *model = cJSON_GetObjectItemCaseSensitive(o, "model");
    const cJSON *dist = cJSON_GetObjectItemCaseSensitive(o, "dist");
    double w, h, fx, fy, cx, cy, skew;
    memset(c, 0, sizeof *c);
    if (!cJSON_IsObject(o) || !cJSON_IsString(model) ||
        rigcal_model_from_name(&c->model, model->valuestring) != RIGCAL_STATUS_OK ||
        get_number(&w, o, "width") || get_number(&h, o, "height") || get_number(&fx, o, "fx") ||
        get_number(&fy, o, "fy") || get_number(&cx, o, "cx") || get_number(&cy, o, "cy") ||
        get_number(&skew, o, "skew") || !cJSON_IsArray(dist) ||
        cJSON_GetArraySize(dist) != rigcal_model_dist_count(c->model)) {
        snprintf(what, what_size, "'%s' is not a camera", key);
        return -1;
    }
    c->width = (int32_t)w;
    c->height = (int32_t)h;
    c->fx = fx, c->fy = fy, c->cx = cx, c->cy = cy, c->skew = skew;
    for (int i = 0; i < cJSON_GetArraySize(dist); i++) {
        const cJSON *d = cJSON_GetArrayItem(dist, i);
        if (!cJSON_IsNumber(d)) {
            snprintf(what, what_size, "'%s': dist holds a non-number", key);
            return -1;
        }
        c->dist[i] = d->valuedouble;
    }
    if (rigcal_camera_check(c) != RIGCAL_STATUS_OK) {
        snprintf(what, what_size, "'%s' is not a valid camera", key);
        return -1;
    }
    return 0;
}

rigcal_status_t daemon_rig_truth_read(daemon_rig_truth_t *t, const char *path, char *msg,
                                      size_t msg_size)
{
    FILE *f = fopen(path, "rb");
    if (!f) {
        snprintf(msg, msg_size, "%s: %s", path, strerror(errno));
        return RIGCAL_STATUS_IO;
    }
    char buf[8192];
    size_t n = fread(buf, 1, sizeof buf - 1, f);
    int too_long = !feof(f);
    fclose(f);
    if (too_long) {
        snprintf(msg, msg_size, "%s: larger than %zu bytes", path, sizeof buf - 1);
        return RIGCAL_STATUS_FORMAT;
    }
    buf[n] = '\0';
    cJSON *root = cJSON_Parse(buf);
    if (!root) {
        snprintf(msg, msg_size, "%s: not JSON", path);
        return RIGCAL_STATUS_FORMAT;
    }
    char what[128] = "";
    const cJSON *fmt = cJSON_GetObjectItemCaseSensitive(root, "format");
    const cJSON *target = cJSON_GetObjectItemCaseSensitive(root, "target");
    const cJSON *rt = cJSON_GetObjectItemCaseSensitive(root, "rt_right_left");
    double version = 0, frames = 0;
    memset(t, 0, sizeof *t);
    if (!cJSON_IsString(fmt) || strcmp(fmt->valuestring, FORMAT_NAME) != 0)
        snprintf(what, sizeof what, "'format' is not \"" FORMAT_NAME "\"");
    else if (get_number(&version, root, "version") || version != 1)
        snprintf(what, sizeof what, "'version' is not 1");
    else if (!cJSON_IsString(target) || strlen(target->valuestring) >= sizeof t->target)
        snprintf(what, sizeof what, "'target' is not a target spec");
    else if (get_number(&t->fps, root, "fps") || !(t->fps > 0))
        snprintf(what, sizeof what, "'fps' is not a positive number");
    else if (get_number(&frames, root, "frames") || frames < 0)
        snprintf(what, sizeof what, "'frames' is not a count");
    else if (!get_camera(&t->left, root, "left", what, sizeof what) &&
             !get_camera(&t->right, root, "right", what, sizeof what)) {
        if (!cJSON_IsArray(rt) || cJSON_GetArraySize(rt) != 6)
            snprintf(what, sizeof what, "'rt_right_left' is not 6 numbers");
        for (int i = 0; !what[0] && i < 6; i++) {
            const cJSON *v = cJSON_GetArrayItem(rt, i);
            if (!cJSON_IsNumber(v))
                snprintf(what, sizeof what, "'rt_right_left' is not 6 numbers");
            else
                t->rt_right_left[i] = v->valuedouble;
        }
    }
    if (!what[0]) {
        snprintf(t->target, sizeof t->target, "%s", target->valuestring);
        t->frames = (int)frames;
    }
    cJSON_Delete(root);
    if (what[0]) {
        snprintf(msg, msg_size, "%s: %s", path, what);
        return RIGCAL_STATUS_FORMAT;
    }
    return RIGCAL_STATUS_OK;
}

void daemon_rig_error(daemon_rig_error_t *err, const daemon_rig_truth_t *truth,
                      const rigcal_camera_t *left, const rigcal_camera_t *right,
                      const double rt_right_left[6])
{
    double inv[6], d[6];
    rigcal_pose_invert(inv, truth->rt_right_left);
    rigcal_pose_compose(d, rt_right_left, inv);
    err->rotation_deg = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]) * 180.0 / M_PI;
    double dt2 = 0, le = 0, lt = 0;
    for (int i = 3; i < 6; i++) {
        double e = rt_right_left[i] - truth->rt_right_left[i];
        dt2 += e * e;
        le += rt_right_left[i] * rt_right_left[i];
        lt += truth->rt_right_left[i] * truth->rt_right_left[i];
    }
    err->translation_mm = sqrt(dt2);
    err->baseline_mm = sqrt(le) - sqrt(lt);
    const rigcal_camera_t *est[2] = {left, right}, *tru[2] = {&truth->left, &truth->right};
    for (int k = 0; k < 2; k++) {
        err->focal_px[k] = fmax(fabs(est[k]->fx - tru[k]->fx), fabs(est[k]->fy - tru[k]->fy));
        err->principal_px[k] = hypot(est[k]->cx - tru[k]->cx, est[k]->cy - tru[k]->cy);
    }
}
