/* SPDX-License-Identifier: MIT */
/* Camera calibration files in OpenCV's FileStorage YAML, with rigcal's extras. */
#include "rigcal/rigfile.h"

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>
#include <stdlib.h>
#include <time.h>

#include "camfile_internal.h"
#include "fsyaml.h"

#define CAMERA_FILE_MAX_BYTES (1u << 20)

void rigcal_camera_info_init(rigcal_camera_info_t *info)
{
    if (!info)
        return;
    memset(info, 0, sizeof *info);
    info->avg_reprojection_error = NAN;
    for (int i = 0; i < RIGCAL_CAMERA_MAX_PARAMS; i++)
        info->sigma[i] = NAN;
    for (int i = 0; i < RIGCAL_CAMERA_INFO_MAX_VIEWS; i++)
        info->view_rms_px[i] = NAN;
    info->n_outliers = -1;
}

static rigcal_status_t refuse(rigcal_file_error_t *error, rigcal_status_t st, const char *fmt,
                              const char *detail)
{
    if (error)
        snprintf(error->message, sizeof error->message, fmt, detail);
    return st;
}

static void copy_string(char *dst, size_t size, const fs_node_t *node)
{
    if (node && node->kind == FS_SCALAR)
        snprintf(dst, size, "%s", node->value);
}

/* A 1 x n (or n x 1) matrix `key` of at most `capacity` values into `values`; `*n` its count.
 * NOTFOUND when absent. */
static rigcal_status_t get_vector(double *values, size_t capacity, int *n, char *msg,
                                  size_t msg_size, const fs_node_t *root, const char *key)
{
    int rows = 0, cols = 0;
    rigcal_status_t st = fs_get_matrix(values, capacity, &rows, &cols, msg, msg_size, root, key);
    if (st == RIGCAL_STATUS_RANGE) {
        snprintf(msg, msg_size, "%s holds more than %zu values", key, capacity);
        return RIGCAL_STATUS_FORMAT;
    }
    if (st != RIGCAL_STATUS_OK)
        return st;
    if (rows != 1 && cols != 1) {
        snprintf(msg, msg_size, "%s must be a row or a column", key);
        return RIGCAL_STATUS_FORMAT;
    }
    *n = rows * cols;
    return RIGCAL_STATUS_OK;
}

/* rigcal_view_rms, rigcal_view_points, rigcal_outlier_count and rigcal_outliers into `in`
 * (whose n_views is already read). */
static rigcal_status_t parse_views_and_outliers(rigcal_camera_info_t *in, char *msg,
                                                size_t msg_size, const fs_node_t *root)
{
    double v[RIGCAL_CAMERA_INFO_MAX_VIEWS];
    int n = 0;
    rigcal_status_t st =
        get_vector(v, RIGCAL_CAMERA_INFO_MAX_VIEWS, &n, msg, msg_size, root, "rigcal_view_rms");
    if (st == RIGCAL_STATUS_OK) {
        if (n > in->n_views) {
            snprintf(msg, msg_size, "rigcal_view_rms has %d values for %d views", n,
                     (int)in->n_views);
            return RIGCAL_STATUS_FORMAT;
        }
        for (int i = 0; i < n; i++) {
            if (!(v[i] >= 0)) {
                snprintf(msg, msg_size, "rigcal_view_rms[%d] is not a non-negative number", i);
                return RIGCAL_STATUS_FORMAT;
            }
            in->view_rms_px[i] = v[i];
        }
        in->n_view_rms = n;
        int m = 0;
        st = get_vector(v, RIGCAL_CAMERA_INFO_MAX_VIEWS, &m, msg, msg_size, root,
                        "rigcal_view_points");
        if (st == RIGCAL_STATUS_OK && m != n) {
            snprintf(msg, msg_size, "rigcal_view_points has %d values, rigcal_view_rms %d", m, n);
            return RIGCAL_STATUS_FORMAT;
        }
        if (st == RIGCAL_STATUS_NOTFOUND) {
            snprintf(msg, msg_size, "rigcal_view_rms without rigcal_view_points");
            return RIGCAL_STATUS_FORMAT;
        }
        if (st != RIGCAL_STATUS_OK)
            return st;
        for (int i = 0; i < n; i++) {
            if (!(v[i] >= 0 && v[i] <= INT32_MAX && v[i] == floor(v[i]))) {
                snprintf(msg, msg_size, "rigcal_view_points[%d] is not a count", i);
                return RIGCAL_STATUS_FORMAT;
            }
            in->view_points[i] = (int32_t)v[i];
        }
    } else if (st != RIGCAL_STATUS_NOTFOUND) {
        return st;
    }

    if (!fs_get(root, "rigcal_outlier_count")) {
        if (fs_get(root, "rigcal_outliers")) {
            snprintf(msg, msg_size, "rigcal_outliers without rigcal_outlier_count");
            return RIGCAL_STATUS_FORMAT;
        }
        return RIGCAL_STATUS_OK;
    }
    int count = 0;
    if (fs_get_int(&count, msg, msg_size, root, "rigcal_outlier_count") != RIGCAL_STATUS_OK ||
        count < 0) {
        snprintf(msg, msg_size, "rigcal_outlier_count is not a count");
        return RIGCAL_STATUS_FORMAT;
    }
    in->n_outliers = count;
    if (!fs_get(root, "rigcal_outliers"))
        return RIGCAL_STATUS_OK;
    double o[3 * RIGCAL_CAMERA_INFO_MAX_OUTLIERS];
    int rows = 0, cols = 0;
    st = fs_get_matrix(o, 3 * RIGCAL_CAMERA_INFO_MAX_OUTLIERS, &rows, &cols, msg, msg_size, root,
                       "rigcal_outliers");
    if (st == RIGCAL_STATUS_RANGE || (st == RIGCAL_STATUS_OK && (cols != 3 || rows > count))) {
        snprintf(msg, msg_size,
                 "rigcal_outliers must be rows of (id, view, residual), at most %d and at most "
                 "rigcal_outlier_count",
                 RIGCAL_CAMERA_INFO_MAX_OUTLIERS);
        return RIGCAL_STATUS_FORMAT;
    }
    if (st != RIGCAL_STATUS_OK)
        return st;
    for (int i = 0; i < rows; i++) {
        const double *r = &o[3 * i];
        if (!(r[0] == floor(r[0]) && fabs(r[0]) <= INT32_MAX && r[1] == floor(r[1]) && r[1] >= 0 &&
              r[1] < (double)(in->n_views > 0 ? in->n_views : INT32_MAX) && r[2] >= 0)) {
            snprintf(msg, msg_size, "rigcal_outliers row %d is not (id, view, residual)", i);
            return RIGCAL_STATUS_FORMAT;
        }
        in->outliers[i] = (rigcal_camera_outlier_t){(int32_t)r[0], (int32_t)r[1], r[2]};
    }
    in->n_outliers_listed = rows;
    return RIGCAL_STATUS_OK;
}

rigcal_status_t camfile_read_camera(rigcal_camera_t *camera, char *msg, size_t msg_size,
                                    const fs_node_t *root, const char *k_key, const char *d_key,
                                    const char *model_key, int32_t width, int32_t height)
{
    rigcal_camera_t cam;
    memset(&cam, 0, sizeof cam);
    double K[9];
    int rows = 0, cols = 0;
    rigcal_status_t st = fs_get_matrix(K, 9, &rows, &cols, msg, msg_size, root, k_key);
    if (st != RIGCAL_STATUS_OK || rows != 3 || cols != 3) {
        if (st == RIGCAL_STATUS_OK)
            snprintf(msg, msg_size, "%s is %dx%d, not 3x3", k_key, rows, cols);
        return RIGCAL_STATUS_FORMAT;
    }
    if (fabs(K[3]) > 1e-9 || fabs(K[6]) > 1e-9 || fabs(K[7]) > 1e-9 || fabs(K[8] - 1) > 1e-9) {
        snprintf(msg, msg_size, "%s is not [fx s cx; 0 fy cy; 0 0 1]", k_key);
        return RIGCAL_STATUS_FORMAT;
    }

    double d[14] = {0};
    int nd = 0;
    st = fs_get_matrix(d, 14, &rows, &cols, msg, msg_size, root, d_key);
    if (st == RIGCAL_STATUS_OK)
        nd = rows * cols;
    else if (st != RIGCAL_STATUS_NOTFOUND)
        return st == RIGCAL_STATUS_RANGE ? RIGCAL_STATUS_UNSUPPORTED : st;
    if (st == RIGCAL_STATUS_OK && rows != 1 && cols != 1) {
        snprintf(msg, msg_size, "%s must be a row or a column", d_key);
        return RIGCAL_STATUS_FORMAT;
    }

    rigcal_model_t model;
    const fs_node_t *mn = fs_get(root, model_key);
    if (mn) {
        if (mn->kind != FS_SCALAR ||
            rigcal_model_from_name(&model, mn->value) != RIGCAL_STATUS_OK) {
            snprintf(msg, msg_size, "unknown %s '%s'", model_key,
                     mn->kind == FS_SCALAR ? mn->value : "?");
            return RIGCAL_STATUS_UNSUPPORTED;
        }
    } else if (nd == 0) {
        model = RIGCAL_MODEL_PINHOLE;
    } else if (nd == 4 || nd == 5) {
        model = RIGCAL_MODEL_BROWN5;
    } else if (nd == 8 || nd == 12 || nd == 14) {
        model = RIGCAL_MODEL_RATIONAL8;
    } else {
        snprintf(msg, msg_size, "%d distortion coefficients in %s: rigcal reads 0, 4, 5 or 8", nd,
                 d_key);
        return RIGCAL_STATUS_UNSUPPORTED;
    }
    /* Coefficients past the model's count must be zero: dropping a non-zero term would silently
     * change the lens. */
    int keep = rigcal_model_dist_count(model);
    for (int i = keep; i < nd; i++)
        if (d[i] != 0) {
            snprintf(msg, msg_size,
                     "%s: distortion terms beyond the model's (thin prism, tilt, or more than "
                     "%s has) are not zero",
                     d_key, model_key);
            return RIGCAL_STATUS_UNSUPPORTED;
        }
    if (rigcal_camera_init(&cam, model, width, height, K[0], K[4], K[2], K[5]) !=
        RIGCAL_STATUS_OK) {
        snprintf(msg, msg_size, "%s has a non-positive focal length", k_key);
        return RIGCAL_STATUS_FORMAT;
    }
    cam.skew = K[1];
    for (int i = 0; i < keep && i < nd; i++)
        cam.dist[i] = d[i];
    if (rigcal_camera_check(&cam) != RIGCAL_STATUS_OK) {
        snprintf(msg, msg_size, "the camera's values in %s/%s are not valid", k_key, d_key);
        return RIGCAL_STATUS_FORMAT;
    }
    *camera = cam;
    return RIGCAL_STATUS_OK;
}

void camfile_created(char out[32], const char *given)
{
    if (given && given[0]) {
        snprintf(out, 32, "%s", given);
        return;
    }
    time_t now = time(NULL);
    struct tm tm;
    gmtime_r(&now, &tm);
    strftime(out, 32, "%Y-%m-%dT%H:%M:%SZ", &tm);
}

void camfile_name_path(rigcal_file_error_t *error, const char *path)
{
    if (!error)
        return;
    char why[sizeof error->message];
    memcpy(why, error->message, sizeof why);
    int k = snprintf(error->message, sizeof error->message, "%s: ", path);
    if (k >= 0 && (size_t)k < sizeof error->message)
        strncat(error->message, why, sizeof error->message - (size_t)k - 1);
}

static rigcal_status_t parse_tree(rigcal_camera_t *camera, rigcal_camera_info_t *info,
                                  rigcal_file_error_t *error, const fs_node_t *root)
{
    char msg[256] = "";
    int w = 0, h = 0, rows = 0, cols = 0;
    rigcal_camera_t cam;
    rigcal_status_t st = camfile_read_camera(&cam, msg, sizeof msg, root, "camera_matrix",
                                             "distortion_coefficients", "rigcal_model", 0, 0);
    if (st != RIGCAL_STATUS_OK)
        return refuse(error, st, "%s", msg);
    if (fs_get(root, "image_width") || fs_get(root, "image_height")) {
        if (fs_get_int(&w, msg, sizeof msg, root, "image_width") != RIGCAL_STATUS_OK ||
            fs_get_int(&h, msg, sizeof msg, root, "image_height") != RIGCAL_STATUS_OK)
            return refuse(error, RIGCAL_STATUS_FORMAT, "%s", msg);
        if (w <= 0 || h <= 0)
            return refuse(error, RIGCAL_STATUS_FORMAT, "%s", "image size must be positive");
    }
    cam.width = w;
    cam.height = h;
    const rigcal_model_t model = cam.model;

    if (info) {
        rigcal_camera_info_t in;
        rigcal_camera_info_init(&in);
        if (fs_get(root, "avg_reprojection_error") &&
            fs_get_double(&in.avg_reprojection_error, msg, sizeof msg, root,
                          "avg_reprojection_error") != RIGCAL_STATUS_OK)
            return refuse(error, RIGCAL_STATUS_FORMAT, "%s", msg);
        if (fs_get(root, "rigcal_sigma")) {
            double s[RIGCAL_CAMERA_MAX_PARAMS];
            st = fs_get_matrix(s, RIGCAL_CAMERA_MAX_PARAMS, &rows, &cols, msg, sizeof msg, root,
                               "rigcal_sigma");
            if (st != RIGCAL_STATUS_OK || rows * cols != rigcal_model_param_count(model))
                return refuse(error, RIGCAL_STATUS_FORMAT, "%s",
                              st != RIGCAL_STATUS_OK ? msg
                                                     : "rigcal_sigma does not match the model");
            memcpy(in.sigma, s, sizeof(double) * (size_t)(rows * cols));
        }
        if (fs_get(root, "rigcal_views")) {
            int v = 0;
            if (fs_get_int(&v, msg, sizeof msg, root, "rigcal_views") != RIGCAL_STATUS_OK || v < 0)
                return refuse(error, RIGCAL_STATUS_FORMAT, "%s", msg);
            in.n_views = v;
        }
        st = parse_views_and_outliers(&in, msg, sizeof msg, root);
        if (st != RIGCAL_STATUS_OK)
            return refuse(error, st, "%s", msg);
        copy_string(in.source, sizeof in.source, fs_get(root, "rigcal_source"));
        copy_string(in.created, sizeof in.created, fs_get(root, "rigcal_created"));
        *info = in;
    }
    *camera = cam;
    return RIGCAL_STATUS_OK;
}

rigcal_status_t rigcal_camera_file_parse(rigcal_camera_t *camera, rigcal_camera_info_t *info,
                                         rigcal_file_error_t *error, const char *text,
                                         size_t length)
{
    if (error)
        error->message[0] = '\0';
    if (!camera || (!text && length))
        return RIGCAL_STATUS_INVAL;
    fs_node_t *root = NULL;
    char msg[256] = "";
    rigcal_status_t st = fs_parse(&root, msg, sizeof msg, text ? text : "", length);
    if (st != RIGCAL_STATUS_OK)
        return refuse(error, st, "%s", msg);
    const fs_node_t *ver = fs_get(root, "rigcal_format_version");
    int version = 0;
    if (ver &&
        fs_get_int(&version, msg, sizeof msg, root, "rigcal_format_version") != RIGCAL_STATUS_OK) {
        fs_node_free(root);
        return refuse(error, RIGCAL_STATUS_FORMAT, "%s", msg);
    }
    if (ver && (version < 1 || version > RIGCAL_CAMERA_FILE_VERSION)) {
        fs_node_free(root);
        return refuse(error, RIGCAL_STATUS_UNSUPPORTED, "%s",
                      "rigcal_format_version is not one this rigcal reads");
    }
    /* rigcal's own files are sealed: a truncated one must not read as a smaller valid file. */
    if (ver && fs_verify_seal(msg, sizeof msg, text, length) != RIGCAL_STATUS_OK) {
        fs_node_free(root);
        return refuse(error, RIGCAL_STATUS_FORMAT, "%s", msg);
    }
    st = parse_tree(camera, info, error, root);
    fs_node_free(root);
    return st;
}

rigcal_status_t rigcal_camera_file_load(rigcal_camera_t *camera, rigcal_camera_info_t *info,
                                        rigcal_file_error_t *error, const char *path)
{
    if (error)
        error->message[0] = '\0';
    if (!camera || !path)
        return RIGCAL_STATUS_INVAL;
    char *text = NULL;
    size_t length = 0;
    char msg[256] = "";
    rigcal_status_t st = fs_read_file(&text, &length, msg, sizeof msg, path, CAMERA_FILE_MAX_BYTES);
    if (st != RIGCAL_STATUS_OK)
        return refuse(error, st, "%s", msg);
    st = rigcal_camera_file_parse(camera, info, error, text, length);
    if (st != RIGCAL_STATUS_OK)
        camfile_name_path(error, path);
    free(text);
    return st;
}

rigcal_status_t rigcal_camera_file_save(rigcal_file_error_t *error, const char *path,
                                        const rigcal_camera_t *camera,
                                        const rigcal_camera_info_t *info)
{
    if (error)
        error->message[0] = '\0';
    if (!path || !camera || rigcal_camera_check(camera) != RIGCAL_STATUS_OK)
        return RIGCAL_STATUS_INVAL;
    rigcal_camera_info_t none;
    rigcal_camera_info_init(&none);
    if (!info)
        info = &none;
    if (info->n_view_rms < 0 || info->n_view_rms > RIGCAL_CAMERA_INFO_MAX_VIEWS ||
        info->n_view_rms > (info->n_views > 0 ? info->n_views : 0) || info->n_outliers_listed < 0 ||
        info->n_outliers_listed > RIGCAL_CAMERA_INFO_MAX_OUTLIERS ||
        info->n_outliers_listed > (info->n_outliers > 0 ? info->n_outliers : 0))
        return refuse(error, RIGCAL_STATUS_INVAL, "%s",
                      "camera info: per-view or outlier counts out of range");
    fs_writer_t w;
    fs_writer_init(&w);
    fs_write_int(&w, "rigcal_format_version", RIGCAL_CAMERA_FILE_VERSION);
    fs_write_string(&w, "rigcal_model", rigcal_model_name(camera->model));
    if (camera->width > 0 && camera->height > 0) {
        fs_write_int(&w, "image_width", camera->width);
        fs_write_int(&w, "image_height", camera->height);
    }
    const double K[9] = {camera->fx, camera->skew, camera->cx, 0, camera->fy, camera->cy, 0, 0, 1};
    fs_write_matrix(&w, "camera_matrix", 3, 3, K);
    /* OpenCV readers expect at least the 5 Brown-Conrady terms, also for a pinhole camera. */
    int nd = rigcal_model_dist_count(camera->model);
    fs_write_matrix(&w, "distortion_coefficients", 1, nd < 5 ? 5 : nd, camera->dist);
    if (isfinite(info->avg_reprojection_error))
        fs_write_double(&w, "avg_reprojection_error", info->avg_reprojection_error);
    int np = rigcal_model_param_count(camera->model);
    int have_sigma = 1;
    for (int i = 0; i < np; i++)
        have_sigma &= isfinite(info->sigma[i]) != 0;
    if (have_sigma)
        fs_write_matrix(&w, "rigcal_sigma", 1, np, info->sigma);
    if (info->n_views > 0)
        fs_write_int(&w, "rigcal_views", info->n_views);
    if (info->n_view_rms > 0) {
        double pts[RIGCAL_CAMERA_INFO_MAX_VIEWS];
        for (int i = 0; i < info->n_view_rms; i++)
            pts[i] = info->view_points[i];
        fs_write_matrix(&w, "rigcal_view_rms", 1, info->n_view_rms, info->view_rms_px);
        fs_write_matrix(&w, "rigcal_view_points", 1, info->n_view_rms, pts);
    }
    if (info->n_outliers >= 0) {
        fs_write_int(&w, "rigcal_outlier_count", info->n_outliers);
        if (info->n_outliers_listed > 0) {
            double o[3 * RIGCAL_CAMERA_INFO_MAX_OUTLIERS];
            for (int i = 0; i < info->n_outliers_listed; i++) {
                o[3 * i] = info->outliers[i].id;
                o[3 * i + 1] = info->outliers[i].view;
                o[3 * i + 2] = info->outliers[i].residual_px;
            }
            fs_write_matrix(&w, "rigcal_outliers", info->n_outliers_listed, 3, o);
        }
    }
    if (info->source[0])
        fs_write_string(&w, "rigcal_source", info->source);
    char created[32];
    camfile_created(created, info->created);
    fs_write_string(&w, "rigcal_created", created);
    fs_writer_seal(&w);
    rigcal_status_t st = fs_writer_finish(&w);
    char msg[256] = "";
    if (st == RIGCAL_STATUS_OK)
        st = rigcal_file_write_atomic(path, w.data, w.length, msg, sizeof msg);
    fs_writer_free(&w);
    if (st != RIGCAL_STATUS_OK)
        return refuse(error, st, "%s", st == RIGCAL_STATUS_NOMEM ? "out of memory" : msg);
    return RIGCAL_STATUS_OK;
}
