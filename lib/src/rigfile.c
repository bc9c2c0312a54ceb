/* SPDX-License-Identifier: MIT */
/* Rig files: a stereo rig in OpenCV's FileStorage YAML (stereoCalibrate + stereoRectify keys),
 * with rigcal's extras, version and checksum seal, written atomically. */
#include "rigcal/rigfile.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "camfile_internal.h"
#include "fsyaml.h"
#include "rigcal/stereo.h"

#define RIG_FILE_MAX_BYTES (1u << 20)

/* Tolerance of the consistency checks, relative to the largest entry of the matrix compared. */
#define RIG_CONSISTENCY_TOL 1e-6

void rigcal_rig_info_init(rigcal_rig_info_t *info)
{
    if (!info)
        return;
    memset(info, 0, sizeof *info);
    for (int i = 0; i < RIGCAL_CAMERA_MAX_PARAMS; i++)
        info->sigma_left[i] = info->sigma_right[i] = NAN;
    for (int i = 0; i < 6; i++)
        info->sigma_rt_right_left[i] = NAN;
    info->rms_left_px = info->rms_right_px = info->epipolar_rms_px = NAN;
}

static int cameras_ok(const rigcal_camera_t *left, const rigcal_camera_t *right)
{
    return rigcal_camera_check(left) == RIGCAL_STATUS_OK &&
           rigcal_camera_check(right) == RIGCAL_STATUS_OK && left->width > 0 && left->height > 0 &&
           left->width == right->width && left->height == right->height;
}

static int pose_finite(const double rt[6])
{
    for (int i = 0; i < 6; i++)
        if (!isfinite(rt[i]))
            return 0;
    return 1;
}

rigcal_status_t rigcal_rig_derive(rigcal_rig_t *rig)
{
    if (!rig || !cameras_ok(&rig->left, &rig->right) || !pose_finite(rig->rt_right_left))
        return RIGCAL_STATUS_INVAL;
    const double *t = rig->rt_right_left + 3;
    if (!(t[0] * t[0] + t[1] * t[1] + t[2] * t[2] > 0))
        return RIGCAL_STATUS_DEGENERATE;
    double e[9], f[9], r1[9], r2[9], p1[12], p2[12], q[16];
    rigcal_status_t st = rigcal_stereo_matrices(e, f, &rig->left, &rig->right, rig->rt_right_left);
    if (st == RIGCAL_STATUS_OK)
        st = rigcal_stereo_rectify(r1, r2, p1, p2, q, &rig->left, &rig->right, rig->rt_right_left,
                                   -1);
    if (st != RIGCAL_STATUS_OK)
        return st;
    memcpy(rig->essential, e, sizeof e);
    memcpy(rig->fundamental, f, sizeof f);
    memcpy(rig->r1, r1, sizeof r1);
    memcpy(rig->r2, r2, sizeof r2);
    memcpy(rig->p1, p1, sizeof p1);
    memcpy(rig->p2, p2, sizeof p2);
    memcpy(rig->q, q, sizeof q);
    return RIGCAL_STATUS_OK;
}

/* ---- Reading ----------------------------------------------------------------------------- */

typedef struct {
    char msg[256];
} why_t;

static rigcal_status_t say(why_t *why, rigcal_status_t st, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));

static rigcal_status_t say(why_t *why, rigcal_status_t st, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(why->msg, sizeof why->msg, fmt, ap);
    va_end(ap);
    return st;
}

/* A matrix of exactly rows x cols values (a vector of n values may be a row or a column). */
static rigcal_status_t get_fixed(double *out, int rows, int cols, why_t *why, const fs_node_t *root,
                                 const char *key)
{
    int r = 0, c = 0;
    rigcal_status_t st =
        fs_get_matrix(out, (size_t)(rows * cols), &r, &c, why->msg, sizeof why->msg, root, key);
    if (st == RIGCAL_STATUS_RANGE || (st == RIGCAL_STATUS_OK && r * c != rows * cols) ||
        (st == RIGCAL_STATUS_OK && rows > 1 && cols > 1 && (r != rows || c != cols)))
        return say(why, RIGCAL_STATUS_FORMAT, "'%s' must be %dx%d", key, rows, cols);
    return st == RIGCAL_STATUS_NOTFOUND ? RIGCAL_STATUS_FORMAT : st;
}

/* Largest |a - b| relative to the largest |b| (or 1 when b is 0). */
static double relative_gap(const double *a, const double *b, int n)
{
    double gap = 0, scale = 0;
    for (int i = 0; i < n; i++) {
        gap = fmax(gap, fabs(a[i] - b[i]));
        scale = fmax(scale, fabs(b[i]));
    }
    return gap / (scale > 0 ? scale : 1);
}

/* The same as relative_gap for matrices defined up to scale and sign (F). */
static double projective_gap(const double *a, const double *b, int n)
{
    double na = 0, nb = 0, dot = 0;
    for (int i = 0; i < n; i++) {
        na += a[i] * a[i];
        nb += b[i] * b[i];
        dot += a[i] * b[i];
    }
    if (!(na > 0) || !(nb > 0))
        return na == nb ? 0 : INFINITY;
    double sa = (dot < 0 ? -1 : 1) / sqrt(na), sb = 1 / sqrt(nb), gap = 0;
    for (int i = 0; i < n; i++)
        gap = fmax(gap, fabs(sa * a[i] - sb * b[i]));
    return gap;
}

static void matmul3(double out[9], const double a[9], const double b[9], int transpose_b)
{
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            double s = 0;
            for (int k = 0; k < 3; k++)
                s += a[3 * i + k] * (transpose_b ? b[3 * j + k] : b[3 * k + j]);
            out[3 * i + j] = s;
        }
}

static rigcal_status_t get_rotation(double r[9], why_t *why, const fs_node_t *root, const char *key)
{
    rigcal_status_t st = get_fixed(r, 3, 3, why, root, key);
    double rv[3];
    if (st == RIGCAL_STATUS_OK && rigcal_rvec_from_rotation(rv, r) != RIGCAL_STATUS_OK)
        return say(why, RIGCAL_STATUS_FORMAT, "'%s' is not a rotation matrix", key);
    return st;
}

/* The rectification must be one: R2 R R1^T = I (both rectified frames parallel), P1 and P2
 * share the focal length and the rectified baseline, Q is the disparity-to-depth matrix of
 * P1 and P2 (OpenCV's formulas, valid for any alpha and either ZERO_DISPARITY setting). */
static rigcal_status_t check_rectification(why_t *why, const rigcal_rig_t *rig, const double r[9])
{
    double rr1[9], id[9];
    matmul3(rr1, rig->r2, r, 0);
    matmul3(id, rr1, rig->r1, 1);
    const double eye[9] = {1, 0, 0, 0, 1, 0, 0, 0, 1};
    if (relative_gap(id, eye, 9) > RIG_CONSISTENCY_TOL)
        return say(why, RIGCAL_STATUS_FORMAT,
                   "'R1' and 'R2' do not rectify the rig of 'R' (R2 R R1^T is not I)");
    const double *T = rig->rt_right_left + 3;
    double t2[3];
    for (int i = 0; i < 3; i++)
        t2[i] = rig->r2[3 * i] * T[0] + rig->r2[3 * i + 1] * T[1] + rig->r2[3 * i + 2] * T[2];
    const int idx = fabs(t2[0]) > fabs(t2[1]) ? 0 : 1;
    const double *p1 = rig->p1, *p2 = rig->p2, f = p1[0];
    const double p1_want[12] = {f, 0, p1[2], 0, 0, f, p1[6], 0, 0, 0, 1, 0};
    if (!(f > 0) || relative_gap(p1, p1_want, 12) > RIG_CONSISTENCY_TOL)
        return say(why, RIGCAL_STATUS_FORMAT, "'P1' is not [f 0 cx 0; 0 f cy 0; 0 0 1 0]");
    double p2_want[12] = {f, 0, p2[2], 0, 0, f, p2[6], 0, 0, 0, 1, 0};
    p2_want[4 * idx + 3] = f * t2[idx];
    if (relative_gap(p2, p2_want, 12) > RIG_CONSISTENCY_TOL)
        return say(why, RIGCAL_STATUS_FORMAT,
                   "'P2' does not match 'P1', 'R2' and 'T' (focal length or baseline)");
    const double dc = idx == 0 ? p1[2] - p2[2] : p1[6] - p2[6];
    const double q_want[16] = {1, 0, 0, -p1[2],       0,           1, 0, -p1[6], 0, 0, 0,
                               f, 0, 0, -1 / t2[idx], dc / t2[idx]};
    /* Q's last row is 1/baseline-sized; compare it on its own scale. */
    if (relative_gap(rig->q, q_want, 12) > RIG_CONSISTENCY_TOL ||
        relative_gap(rig->q + 12, q_want + 12, 4) > RIG_CONSISTENCY_TOL)
        return say(why, RIGCAL_STATUS_FORMAT, "'Q' does not match 'P1', 'P2' and the baseline");
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t get_sigma(double *out, int n, why_t *why, const fs_node_t *root,
                                 const char *key)
{
    if (!fs_get(root, key))
        return RIGCAL_STATUS_OK;
    return get_fixed(out, 1, n, why, root, key);
}

static rigcal_status_t get_optional_double(double *out, why_t *why, const fs_node_t *root,
                                           const char *key)
{
    if (!fs_get(root, key))
        return RIGCAL_STATUS_OK;
    return fs_get_double(out, why->msg, sizeof why->msg, root, key);
}

static rigcal_status_t get_string(char *out, size_t size, why_t *why, const fs_node_t *root,
                                  const char *key)
{
    const fs_node_t *n = fs_get(root, key);
    if (!n)
        return RIGCAL_STATUS_OK;
    if (n->kind != FS_SCALAR)
        return say(why, RIGCAL_STATUS_FORMAT, "line %d: '%s' is not a string", n->line, key);
    snprintf(out, size, "%s", n->value);
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t parse_info(rigcal_rig_info_t *in, why_t *why, const fs_node_t *root,
                                  const rigcal_rig_t *rig)
{
    rigcal_rig_info_init(in);
    rigcal_status_t st;
    if ((st = get_sigma(in->sigma_left, rigcal_model_param_count(rig->left.model), why, root,
                        "rigcal_sigma_left")) != RIGCAL_STATUS_OK ||
        (st = get_sigma(in->sigma_right, rigcal_model_param_count(rig->right.model), why, root,
                        "rigcal_sigma_right")) != RIGCAL_STATUS_OK ||
        (st = get_sigma(in->sigma_rt_right_left, 6, why, root, "rigcal_sigma_rt")) !=
            RIGCAL_STATUS_OK ||
        (st = get_optional_double(&in->rms_left_px, why, root, "rigcal_rms_left")) !=
            RIGCAL_STATUS_OK ||
        (st = get_optional_double(&in->rms_right_px, why, root, "rigcal_rms_right")) !=
            RIGCAL_STATUS_OK ||
        (st = get_optional_double(&in->epipolar_rms_px, why, root, "rigcal_epipolar_rms")) !=
            RIGCAL_STATUS_OK ||
        (st = get_string(in->source, sizeof in->source, why, root, "rigcal_source")) !=
            RIGCAL_STATUS_OK ||
        (st = get_string(in->created, sizeof in->created, why, root, "rigcal_created")) !=
            RIGCAL_STATUS_OK)
        return st;
    if (fs_get(root, "rigcal_pairs")) {
        int n = 0;
        if ((st = fs_get_int(&n, why->msg, sizeof why->msg, root, "rigcal_pairs")) !=
            RIGCAL_STATUS_OK)
            return st;
        if (n < 0)
            return say(why, RIGCAL_STATUS_FORMAT, "'rigcal_pairs' is negative");
        in->n_pairs = n;
    }
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t parse_rig(rigcal_rig_t *out, rigcal_rig_info_t *info, why_t *why,
                                 const fs_node_t *root, int own)
{
    rigcal_rig_t rig;
    memset(&rig, 0, sizeof rig);
    rigcal_status_t st;
    int w = 0, h = 0;
    if ((st = fs_get_int(&w, why->msg, sizeof why->msg, root, "image_width")) != RIGCAL_STATUS_OK ||
        (st = fs_get_int(&h, why->msg, sizeof why->msg, root, "image_height")) != RIGCAL_STATUS_OK)
        return RIGCAL_STATUS_FORMAT;
    if (w <= 0 || h <= 0)
        return say(why, RIGCAL_STATUS_FORMAT, "the image size %dx%d is not positive", w, h);
    static const char *const required[] = {"K1", "D1", "K2", "D2", "R",  "T", "E",
                                           "F",  "R1", "R2", "P1", "P2", "Q"};
    for (size_t i = 0; i < sizeof required / sizeof required[0]; i++)
        if (!fs_get(root, required[i]))
            return say(why, RIGCAL_STATUS_FORMAT, "missing key '%s'", required[i]);
    /* rigcal's files name their models: five zero coefficients may be a pinhole camera. */
    if (own && !fs_get(root, "rigcal_model_left"))
        return say(why, RIGCAL_STATUS_FORMAT, "missing key 'rigcal_model_left'");
    if (own && !fs_get(root, "rigcal_model_right"))
        return say(why, RIGCAL_STATUS_FORMAT, "missing key 'rigcal_model_right'");
    if (own && !fs_get(root, "rigcal_rvec"))
        return say(why, RIGCAL_STATUS_FORMAT, "missing key 'rigcal_rvec'");
    if ((st = camfile_read_camera(&rig.left, why->msg, sizeof why->msg, root, "K1", "D1",
                                  "rigcal_model_left", w, h)) != RIGCAL_STATUS_OK ||
        (st = camfile_read_camera(&rig.right, why->msg, sizeof why->msg, root, "K2", "D2",
                                  "rigcal_model_right", w, h)) != RIGCAL_STATUS_OK)
        return st;

    double r[9], rv[3], r_of_rv[9];
    if ((st = get_rotation(r, why, root, "R")) != RIGCAL_STATUS_OK)
        return st;
    if (fs_get(root, "rigcal_rvec")) {
        /* The exact rotation vector, so that a rig reads back bit for bit; R must agree. */
        if ((st = get_fixed(rv, 3, 1, why, root, "rigcal_rvec")) != RIGCAL_STATUS_OK)
            return st;
        rigcal_rotation_from_rvec(r_of_rv, NULL, rv);
        if (relative_gap(r, r_of_rv, 9) > 1e-12)
            return say(why, RIGCAL_STATUS_FORMAT, "'R' and 'rigcal_rvec' disagree");
    } else {
        rigcal_rvec_from_rotation(rv, r);
    }
    memcpy(rig.rt_right_left, rv, sizeof rv);
    if ((st = get_fixed(rig.rt_right_left + 3, 3, 1, why, root, "T")) != RIGCAL_STATUS_OK)
        return st;
    const double *t = rig.rt_right_left + 3;
    if (!(t[0] * t[0] + t[1] * t[1] + t[2] * t[2] > 0))
        return say(why, RIGCAL_STATUS_FORMAT, "'T' is zero: no baseline");

    if ((st = get_fixed(rig.essential, 3, 3, why, root, "E")) != RIGCAL_STATUS_OK ||
        (st = get_fixed(rig.fundamental, 3, 3, why, root, "F")) != RIGCAL_STATUS_OK)
        return st;
    double e[9], f[9];
    if (rigcal_stereo_matrices(e, f, &rig.left, &rig.right, rig.rt_right_left) != RIGCAL_STATUS_OK)
        return say(why, RIGCAL_STATUS_FORMAT, "the cameras and 'R', 'T' do not form a rig");
    if (relative_gap(rig.essential, e, 9) > RIG_CONSISTENCY_TOL)
        return say(why, RIGCAL_STATUS_FORMAT, "'E' does not match [T]x R");
    if (projective_gap(rig.fundamental, f, 9) > RIG_CONSISTENCY_TOL)
        return say(why, RIGCAL_STATUS_FORMAT, "'F' does not match K2^-T E K1^-1");

    if ((st = get_rotation(rig.r1, why, root, "R1")) != RIGCAL_STATUS_OK ||
        (st = get_rotation(rig.r2, why, root, "R2")) != RIGCAL_STATUS_OK ||
        (st = get_fixed(rig.p1, 3, 4, why, root, "P1")) != RIGCAL_STATUS_OK ||
        (st = get_fixed(rig.p2, 3, 4, why, root, "P2")) != RIGCAL_STATUS_OK ||
        (st = get_fixed(rig.q, 4, 4, why, root, "Q")) != RIGCAL_STATUS_OK ||
        (st = check_rectification(why, &rig, r)) != RIGCAL_STATUS_OK)
        return st;
    rig.rms_px = NAN;
    if ((st = get_optional_double(&rig.rms_px, why, root, "rms")) != RIGCAL_STATUS_OK)
        return st;
    if (rig.rms_px < 0)
        return say(why, RIGCAL_STATUS_FORMAT, "'rms' is negative");

    rigcal_rig_info_t in;
    if ((st = parse_info(&in, why, root, &rig)) != RIGCAL_STATUS_OK)
        return st;
    if (info)
        *info = in;
    *out = rig;
    return RIGCAL_STATUS_OK;
}

rigcal_status_t rigcal_rig_file_parse(rigcal_rig_t *rig, rigcal_rig_info_t *info,
                                      rigcal_file_error_t *error, const char *text, size_t length,
                                      uint32_t flags)
{
    if (error)
        error->message[0] = '\0';
    if (!rig || (!text && length) || (flags & ~RIGCAL_RIG_PARSE_FOREIGN))
        return RIGCAL_STATUS_INVAL;
    why_t why = {""};
    fs_node_t *root = NULL;
    rigcal_status_t st = fs_parse(&root, why.msg, sizeof why.msg, text ? text : "", length);
    if (st == RIGCAL_STATUS_OK) {
        const int own = fs_get(root, "rigcal_format_version") != NULL;
        int version = 0;
        if (!own && !(flags & RIGCAL_RIG_PARSE_FOREIGN))
            st = say(&why, RIGCAL_STATUS_FORMAT,
                     "no 'rigcal_format_version': not a rig file rigcal wrote (or cut short "
                     "before it)");
        else if (own && (st = fs_get_int(&version, why.msg, sizeof why.msg, root,
                                         "rigcal_format_version")) != RIGCAL_STATUS_OK)
            st = RIGCAL_STATUS_FORMAT;
        else if (own && version != RIGCAL_RIG_FILE_VERSION)
            st = say(&why, RIGCAL_STATUS_UNSUPPORTED,
                     "rigcal_format_version %d is not the rig file version this rigcal reads (%d)",
                     version, RIGCAL_RIG_FILE_VERSION);
        /* rigcal's own files are sealed: a truncated or edited one is refused. */
        else if (own &&
                 (st = fs_verify_seal(why.msg, sizeof why.msg, text, length)) != RIGCAL_STATUS_OK)
            st = RIGCAL_STATUS_FORMAT;
        else
            st = parse_rig(rig, info, &why, root, own);
    }
    fs_node_free(root);
    if (st != RIGCAL_STATUS_OK && error)
        snprintf(error->message, sizeof error->message, "%s", why.msg);
    return st;
}

rigcal_status_t rigcal_rig_load(rigcal_rig_t *rig, rigcal_rig_info_t *info,
                                rigcal_file_error_t *error, const char *path)
{
    if (error)
        error->message[0] = '\0';
    if (!rig || !path)
        return RIGCAL_STATUS_INVAL;
    char *text = NULL;
    size_t length = 0;
    why_t why = {""};
    rigcal_status_t st =
        fs_read_file(&text, &length, why.msg, sizeof why.msg, path, RIG_FILE_MAX_BYTES);
    if (st != RIGCAL_STATUS_OK) {
        if (error)
            snprintf(error->message, sizeof error->message, "%s", why.msg);
        return st;
    }
    st = rigcal_rig_file_parse(rig, info, error, text, length, 0);
    if (st != RIGCAL_STATUS_OK)
        camfile_name_path(error, path);
    free(text);
    return st;
}

/* ---- Writing ----------------------------------------------------------------------------- */

static void write_sigma(fs_writer_t *w, const char *key, const double *sigma, int n)
{
    for (int i = 0; i < n; i++)
        if (!isfinite(sigma[i]))
            return;
    fs_write_matrix(w, key, 1, n, sigma);
}

static void write_camera(fs_writer_t *w, const char *k_key, const char *d_key,
                         const rigcal_camera_t *c)
{
    const double K[9] = {c->fx, c->skew, c->cx, 0, c->fy, c->cy, 0, 0, 1};
    fs_write_matrix(w, k_key, 3, 3, K);
    /* OpenCV readers expect at least the 5 Brown-Conrady terms, also for a pinhole camera. */
    int nd = rigcal_model_dist_count(c->model);
    fs_write_matrix(w, d_key, 1, nd < 5 ? 5 : nd, c->dist);
}

rigcal_status_t rigcal_rig_save(rigcal_file_error_t *error, const char *path,
                                const rigcal_rig_t *rig, const rigcal_rig_info_t *info)
{
    if (error)
        error->message[0] = '\0';
    if (!path || !rig || !cameras_ok(&rig->left, &rig->right) || !pose_finite(rig->rt_right_left))
        return RIGCAL_STATUS_INVAL;
    rigcal_rig_info_t none;
    rigcal_rig_info_init(&none);
    if (!info)
        info = &none;
    fs_writer_t w;
    fs_writer_init(&w);
    fs_write_int(&w, "rigcal_format_version", RIGCAL_RIG_FILE_VERSION);
    fs_write_string(&w, "rigcal_model_left", rigcal_model_name(rig->left.model));
    fs_write_string(&w, "rigcal_model_right", rigcal_model_name(rig->right.model));
    fs_write_int(&w, "image_width", rig->left.width);
    fs_write_int(&w, "image_height", rig->left.height);
    write_camera(&w, "K1", "D1", &rig->left);
    write_camera(&w, "K2", "D2", &rig->right);
    double r[9];
    rigcal_rotation_from_rvec(r, NULL, rig->rt_right_left);
    fs_write_matrix(&w, "R", 3, 3, r);
    fs_write_matrix(&w, "T", 3, 1, rig->rt_right_left + 3);
    fs_write_matrix(&w, "E", 3, 3, rig->essential);
    fs_write_matrix(&w, "F", 3, 3, rig->fundamental);
    fs_write_matrix(&w, "R1", 3, 3, rig->r1);
    fs_write_matrix(&w, "R2", 3, 3, rig->r2);
    fs_write_matrix(&w, "P1", 3, 4, rig->p1);
    fs_write_matrix(&w, "P2", 3, 4, rig->p2);
    fs_write_matrix(&w, "Q", 4, 4, rig->q);
    if (isfinite(rig->rms_px))
        fs_write_double(&w, "rms", rig->rms_px);
    fs_write_matrix(&w, "rigcal_rvec", 3, 1, rig->rt_right_left);
    write_sigma(&w, "rigcal_sigma_left", info->sigma_left,
                rigcal_model_param_count(rig->left.model));
    write_sigma(&w, "rigcal_sigma_right", info->sigma_right,
                rigcal_model_param_count(rig->right.model));
    write_sigma(&w, "rigcal_sigma_rt", info->sigma_rt_right_left, 6);
    if (isfinite(info->rms_left_px))
        fs_write_double(&w, "rigcal_rms_left", info->rms_left_px);
    if (isfinite(info->rms_right_px))
        fs_write_double(&w, "rigcal_rms_right", info->rms_right_px);
    if (isfinite(info->epipolar_rms_px))
        fs_write_double(&w, "rigcal_epipolar_rms", info->epipolar_rms_px);
    if (info->n_pairs > 0)
        fs_write_int(&w, "rigcal_pairs", info->n_pairs);
    if (info->source[0])
        fs_write_string(&w, "rigcal_source", info->source);
    char created[32];
    camfile_created(created, info->created);
    fs_write_string(&w, "rigcal_created", created);
    fs_writer_seal(&w);
    rigcal_status_t st = fs_writer_finish(&w);
    why_t why = {""};
    if (st == RIGCAL_STATUS_NOMEM) {
        say(&why, st, "out of memory");
    } else {
        /* Never write a file that rigcal_rig_load would refuse (derived matrices missing or
         * stale, a negative rms): check the text with the reader first. */
        rigcal_rig_t back;
        rigcal_file_error_t perr;
        st = rigcal_rig_file_parse(&back, NULL, &perr, w.data, w.length, 0);
        if (st == RIGCAL_STATUS_NOMEM)
            say(&why, st, "out of memory");
        else if (st != RIGCAL_STATUS_OK)
            st = say(&why, RIGCAL_STATUS_INVAL, "the rig is not consistent: %s", perr.message);
        else
            st = rigcal_file_write_atomic(path, w.data, w.length, why.msg, sizeof why.msg);
    }
    fs_writer_free(&w);
    if (st != RIGCAL_STATUS_OK && error)
        snprintf(error->message, sizeof error->message, "%s", why.msg);
    return st;
}
