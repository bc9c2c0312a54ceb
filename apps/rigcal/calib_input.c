/* SPDX-License-Identifier: MIT */
/* Calibration input shared by rigcal calibrate and rigcal validate. */
#include "calib_input.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include <cjson/cJSON.h>

#include "cli.h"
#include "imageio.h"

rigcal_status_t calib_detect_growing(rigcal_detect_point_t **pts, size_t *cap,
                                     rigcal_detect_result_t *res, rigcal_detector_t *det,
                                     const rigcal_image_t *image, const rigcal_camera_t *camera)
{
    for (;;) {
        rigcal_status_t st = rigcal_detect(*pts, *cap, res, det, image, camera, NULL);
        if (st != RIGCAL_STATUS_RANGE)
            return st;
        rigcal_detect_point_t *np = realloc(*pts, res->n_needed * sizeof *np);
        if (!np)
            return RIGCAL_STATUS_NOMEM;
        *pts = np;
        *cap = res->n_needed;
    }
}

void calib_views_free(views_t *vs)
{
    for (size_t i = 0; i < vs->n; i++) {
        free(vs->v[i].name);
        free(vs->v[i].points);
    }
    free(vs->v);
    vs->v = NULL;
    vs->n = vs->cap = 0;
}

static view_t *views_add(views_t *vs, const char *name)
{
    if (vs->n == vs->cap) {
        size_t cap = vs->cap ? 2 * vs->cap : 16;
        view_t *nv = realloc(vs->v, cap * sizeof *nv);
        if (!nv)
            return NULL;
        vs->v = nv;
        vs->cap = cap;
    }
    view_t *v = &vs->v[vs->n];
    memset(v, 0, sizeof *v);
    v->name = strdup(name ? name : "?");
    if (!v->name)
        return NULL;
    vs->n++;
    return v;
}

static int json_number_pair(double out[2], const cJSON *arr)
{
    if (!cJSON_IsArray(arr) || cJSON_GetArraySize(arr) != 2)
        return -1;
    for (int k = 0; k < 2; k++) {
        const cJSON *e = cJSON_GetArrayItem(arr, k);
        if (!cJSON_IsNumber(e) || !isfinite(e->valuedouble))
            return -1;
        out[k] = e->valuedouble;
    }
    return 0;
}

/* Reads `rigcal detect --json` lines. Returns 0, or a CLI exit code after printing why. */
int calib_read_detections(views_t *vs, size_t *skipped, const char *cmd, const char *path,
                          const rigcal_target_t *target, size_t min_points)
{
    FILE *f = fopen(path, "r");
    if (!f)
        return cli_error(CLI_EXIT_INPUT, cmd, "%s: %s", path, strerror(errno));
    char *line = NULL;
    size_t cap = 0;
    ssize_t len;
    int lineno = 0, rc = 0;
    while (rc == 0 && (len = getline(&line, &cap, f)) >= 0) {
        lineno++;
        if (len == 0 || strspn(line, " \t\r\n") == (size_t)len)
            continue;
        cJSON *obj = cJSON_Parse(line);
        const cJSON *img = obj ? cJSON_GetObjectItemCaseSensitive(obj, "image") : NULL;
        const cJSON *w = obj ? cJSON_GetObjectItemCaseSensitive(obj, "width") : NULL;
        const cJSON *h = obj ? cJSON_GetObjectItemCaseSensitive(obj, "height") : NULL;
        const cJSON *pts = obj ? cJSON_GetObjectItemCaseSensitive(obj, "points") : NULL;
        if (!cJSON_IsObject(obj) || !cJSON_IsNumber(w) || !cJSON_IsNumber(h) ||
            (pts && !cJSON_IsArray(pts))) {
            rc = cli_error(CLI_EXIT_INPUT, cmd,
                           "%s:%d: not a detection (an object with width, height, points)", path,
                           lineno);
            cJSON_Delete(obj);
            break;
        }
        const char *name = cJSON_IsString(img) ? img->valuestring : "?";
        size_t n = pts ? (size_t)cJSON_GetArraySize(pts) : 0;
        if (n < min_points) {
            fprintf(stderr, "rigcal %s: %s: %zu circles, skipped (fewer than %zu)\n", cmd, name, n,
                    min_points);
            (*skipped)++;
            cJSON_Delete(obj);
            continue;
        }
        view_t *v = views_add(vs, name);
        if (!v || !(v->points = calloc(n, sizeof *v->points))) {
            cJSON_Delete(obj);
            rc = cli_error(CLI_EXIT_FAILURE, cmd, "out of memory");
            break;
        }
        v->width = (int32_t)w->valuedouble;
        v->height = (int32_t)h->valuedouble;
        const cJSON *p;
        cJSON_ArrayForEach(p, pts)
        {
            const cJSON *id = cJSON_GetObjectItemCaseSensitive(p, "id");
            rigcal_calib_point_t *q = &v->points[v->n_points];
            if (!cJSON_IsNumber(id) ||
                json_number_pair(q->target, cJSON_GetObjectItemCaseSensitive(p, "target")) ||
                json_number_pair(q->uv, cJSON_GetObjectItemCaseSensitive(p, "centre"))) {
                rc = cli_error(CLI_EXIT_INPUT, cmd,
                               "%s:%d: point %zu needs a numeric id, target [x, y] and centre "
                               "[u, v]",
                               path, lineno, v->n_points);
                break;
            }
            q->id = (int32_t)id->valuedouble;
            const rigcal_circle_t *c = rigcal_target_find(target, q->id);
            if (!c || fabs(c->x - q->target[0]) > 1e-6 || fabs(c->y - q->target[1]) > 1e-6) {
                rc = cli_error(CLI_EXIT_INPUT, cmd,
                               "%s:%d: circle %d at (%g, %g) is not on target %s", path, lineno,
                               (int)q->id, q->target[0], q->target[1], rigcal_target_name(target));
                break;
            }
            v->n_points++;
        }
        cJSON_Delete(obj);
    }
    free(line);
    fclose(f);
    return rc;
}

/* Detects in every image (with `camera` when not NULL) into `vs`. */
int calib_detect_all(views_t *vs, size_t *skipped, const char *cmd, const images_t *im,
                     rigcal_detector_t *det, const rigcal_camera_t *camera, size_t min_points,
                     int round)
{
    int tty = isatty(2);
    rigcal_detect_point_t *pts = NULL;
    size_t cap = 0;
    *skipped = 0;
    for (size_t i = 0; i < im->n; i++) {
        if (tty)
            fprintf(stderr, "\rrigcal %s: round %d: detecting %zu/%zu", cmd, round, i + 1, im->n);
        rigcal_detect_result_t res;
        rigcal_status_t st = calib_detect_growing(&pts, &cap, &res, det, &im->images[i], camera);
        if (st == RIGCAL_STATUS_NOMEM) {
            free(pts);
            return cli_error(CLI_EXIT_FAILURE, cmd, "out of memory");
        }
        if (st != RIGCAL_STATUS_OK) {
            free(pts);
            return cli_error(CLI_EXIT_FAILURE, cmd, "%s: detection failed: %s", im->names[i],
                             rigcal_strerror(st));
        }
        if (res.n_points < min_points) {
            if (tty)
                fputc('\n', stderr);
            fprintf(stderr, "rigcal %s: %s: %zu circles%s%s, skipped\n", cmd, im->names[i],
                    res.n_points, res.reason[0] ? ": " : "", res.reason);
            (*skipped)++;
            continue;
        }
        view_t *v = views_add(vs, im->names[i]);
        if (!v || !(v->points = calloc(res.n_points, sizeof *v->points))) {
            free(pts);
            return cli_error(CLI_EXIT_FAILURE, cmd, "out of memory");
        }
        v->width = im->images[i].width;
        v->height = im->images[i].height;
        for (size_t k = 0; k < res.n_points; k++) {
            v->points[k].id = pts[k].id;
            memcpy(v->points[k].target, pts[k].target, sizeof pts[k].target);
            memcpy(v->points[k].uv, pts[k].centre, sizeof pts[k].centre);
        }
        v->n_points = res.n_points;
    }
    if (tty)
        fputc('\n', stderr);
    free(pts);
    return 0;
}

/* Runs the calibration over `vs`. Returns the status; the outputs are written on OK. */
rigcal_status_t calib_solve(rigcal_calib_result_t *res, rigcal_calib_view_result_t **vr,
                            rigcal_calib_outlier_t *out, size_t out_cap,
                            const rigcal_calib_params_t *prm, const views_t *vs)
{
    rigcal_calib_view_t *cv = calloc(vs->n ? vs->n : 1, sizeof *cv);
    *vr = calloc(vs->n ? vs->n : 1, sizeof **vr);
    if (!cv || !*vr) {
        free(cv);
        snprintf(res->message, sizeof res->message, "out of memory");
        return RIGCAL_STATUS_NOMEM;
    }
    for (size_t i = 0; i < vs->n; i++)
        cv[i] = (rigcal_calib_view_t){vs->v[i].points, vs->v[i].n_points, vs->v[i].width,
                                      vs->v[i].height};
    rigcal_status_t st = rigcal_calibrate(res, *vr, out, out_cap, NULL, prm, cv, vs->n);
    free(cv);
    return st;
}

int calib_read_images(images_t *im, rigcal_detector_t **det, const char *cmd, char **names,
                      size_t n, const rigcal_target_t *target, int verbose)
{
    im->images = calloc(n ? n : 1, sizeof *im->images);
    im->names = names;
    im->n = 0;
    if (!im->images)
        return cli_error(CLI_EXIT_FAILURE, cmd, "out of memory");
    for (size_t i = 0; i < n; i++, im->n++) {
        char msg[256];
        if (rigcal_imageio_read(&im->images[i], names[i], NULL, msg, sizeof msg) !=
            RIGCAL_STATUS_OK)
            return cli_error(CLI_EXIT_INPUT, cmd, "%s", msg);
    }
    rigcal_detect_params_t dp;
    rigcal_detect_params_init(&dp);
    if (verbose)
        dp.log = (rigcal_log_t){cli_log_stderr, NULL, RIGCAL_LOG_INFO};
    if (rigcal_detector_create(det, target, &dp) != RIGCAL_STATUS_OK)
        return cli_error(CLI_EXIT_FAILURE, cmd, "cannot create the detector");
    return 0;
}

void calib_images_free(images_t *im)
{
    for (size_t i = 0; i < im->n; i++)
        rigcal_image_free(&im->images[i]);
    free(im->images);
    im->images = NULL;
    im->n = 0;
}

rigcal_status_t calib_fit(rigcal_calib_result_t *res, rigcal_calib_view_result_t **vr,
                          rigcal_calib_outlier_t *out, size_t out_cap,
                          const rigcal_calib_params_t *prm, views_t *vs, size_t *skipped,
                          const char *cmd, const images_t *im, const rigcal_target_t *target,
                          rigcal_detector_t *det, size_t min_points, int rounds)
{
    (void)target; /* the detector's */
    rigcal_status_t st = calib_solve(res, vr, out, out_cap, prm, vs);
    /* Re-detect with the fitted lens (the detector then identifies through it, and corrects the
     * true centres in undistorted coordinates) and refit, until the RMS stops changing. */
    for (int round = 1; st == RIGCAL_STATUS_OK && det && im && round <= rounds; round++) {
        rigcal_camera_t cam = res->camera;
        double rms = res->rms_px;
        const size_t n_before = vs->n;
        views_t nvs = {0};
        size_t nskip = 0;
        /* A failed re-detection keeps the previous round (detect_all said why). */
        if (calib_detect_all(&nvs, &nskip, cmd, im, det, &cam, min_points, round) ||
            nvs.n == 0) {
            calib_views_free(&nvs);
            break;
        }
        rigcal_calib_result_t nres;
        rigcal_calib_view_result_t *nvr = NULL;
        rigcal_calib_params_t p2 = *prm;
        p2.initial = &cam;
        rigcal_status_t s2 = calib_solve(&nres, &nvr, out, out_cap, &p2, &nvs);
        if (s2 != RIGCAL_STATUS_OK) {
            fprintf(stderr, "rigcal %s: round %d: %s; keeping round %d\n", cmd, round, nres.message,
                    round - 1);
            free(nvr);
            calib_views_free(&nvs);
            break;
        }
        calib_views_free(vs);
        free(*vr);
        *vs = nvs;
        *vr = nvr;
        *res = nres;
        *skipped = nskip;
        fprintf(stderr, "rigcal %s: round %d: %zu views (was %zu), rms %.4f px (was %.4f)\n", cmd,
                round, vs->n, n_before, res->rms_px, rms);
        if (vs->n == n_before && fabs(res->rms_px - rms) < 1e-3 * (rms + 1e-3))
            break;
    }
    return st;
}

static int parse_global(rigcal_calib_global_t *g, const char *s)
{
    static const struct {
        const char *name;
        rigcal_calib_global_t g;
    } t[] = {{"crs2", RIGCAL_CALIB_GLOBAL_CRS2},
             {"direct-l", RIGCAL_CALIB_GLOBAL_DIRECT_L},
             {"isres", RIGCAL_CALIB_GLOBAL_ISRES},
             {"mlsl-lds", RIGCAL_CALIB_GLOBAL_MLSL_LDS},
             {"none", RIGCAL_CALIB_GLOBAL_NONE}};
    for (size_t i = 0; i < sizeof t / sizeof t[0]; i++)
        if (!strcmp(s, t[i].name)) {
            *g = t[i].g;
            return 0;
        }
    return -1;
}

void calib_options_init(calib_options_t *o)
{
    memset(o, 0, sizeof *o);
    o->rounds = 3;
    o->focal = o->principal[0] = o->principal[1] = NAN;
    rigcal_calib_params_init(&o->prm);
}

int calib_options_parse(calib_options_t *o, int c, const char *arg, const char *cmd)
{
    int bad = 0;
    switch (c) {
    case CALIB_OPT_TARGET:
        o->target_spec = arg;
        break;
    case CALIB_OPT_DETECTIONS:
        o->detections = arg;
        break;
    case CALIB_OPT_MIN_POINTS:
        bad = cli_parse_int(&o->min_points, cmd, "--min-points", arg, 4, 1000000);
        break;
    case CALIB_OPT_MODEL:
        if (rigcal_model_from_name(&o->prm.model, arg) != RIGCAL_STATUS_OK)
            return cli_error(CLI_EXIT_USAGE, cmd,
                             "--model: unknown model '%s' (pinhole, brown5, rational8)", arg);
        break;
    case CALIB_OPT_FOCAL:
        bad = cli_parse_double(&o->focal, cmd, "--focal", arg);
        if (!bad && !(o->focal > 0))
            return cli_error(CLI_EXIT_USAGE, cmd, "--focal must be positive");
        break;
    case CALIB_OPT_PRINCIPAL:
        bad = cli_parse_doubles(o->principal, 2, cmd, "--principal", arg);
        break;
    case CALIB_OPT_FIX:
    case CALIB_OPT_FREE:
        if (rigcal_calib_fix_from_names(c == CALIB_OPT_FIX ? &o->fix : &o->free_mask, arg) !=
            RIGCAL_STATUS_OK)
            return cli_error(CLI_EXIT_USAGE, cmd,
                             "%s: unknown parameter in '%s' (fx fy cx cy skew k1 k2 p1 p2 "
                             "k3 k4 k5 k6 focal principal)",
                             c == CALIB_OPT_FIX ? "--fix" : "--free", arg);
        break;
    case CALIB_OPT_EQUAL_ASPECT:
        o->equal_aspect = 1;
        break;
    case CALIB_OPT_LOSS:
        if (!strcmp(arg, "huber"))
            o->prm.loss = RIGCAL_CALIB_LOSS_HUBER;
        else if (!strcmp(arg, "cauchy"))
            o->prm.loss = RIGCAL_CALIB_LOSS_CAUCHY;
        else if (!strcmp(arg, "squared"))
            o->prm.loss = RIGCAL_CALIB_LOSS_SQUARED;
        else
            return cli_error(CLI_EXIT_USAGE, cmd,
                             "--loss: unknown loss '%s' (huber, cauchy, squared)", arg);
        break;
    case CALIB_OPT_LOSS_SCALE:
        bad = cli_parse_double(&o->prm.loss_scale_px, cmd, "--loss-scale", arg);
        if (!bad && !(o->prm.loss_scale_px > 0))
            return cli_error(CLI_EXIT_USAGE, cmd, "--loss-scale must be positive");
        break;
    case CALIB_OPT_GLOBAL:
        if (parse_global(&o->prm.global, arg))
            return cli_error(CLI_EXIT_USAGE, cmd,
                             "--global: unknown algorithm '%s' (crs2, direct-l, isres, "
                             "mlsl-lds, none)",
                             arg);
        break;
    case CALIB_OPT_OUTLIER_SIGMAS:
        bad = cli_parse_double(&o->prm.outlier_sigmas, cmd, "--outlier-sigmas", arg);
        break;
    case CALIB_OPT_ROUNDS:
        bad = cli_parse_int(&o->rounds, cmd, "--rounds", arg, 0, 20);
        break;
    default:
        return CLI_EXIT_USAGE;
    }
    return bad ? CLI_EXIT_USAGE : 0;
}

int calib_input_load(calib_input_t *in, calib_options_t *o, const char *cmd, char **images,
                     int n_images)
{
    memset(in, 0, sizeof *in);
    if (!o->target_spec)
        return cli_error(CLI_EXIT_USAGE, cmd, "--target is required (see 'rigcal %s --help')", cmd);
    if (o->detections && n_images > 0)
        return cli_error(CLI_EXIT_USAGE, cmd, "give images or --detections, not both");
    if (!o->detections && n_images == 0)
        return cli_error(CLI_EXIT_USAGE, cmd, "no images (or --detections FILE) given");
    rigcal_calib_params_t *prm = &o->prm;
    prm->fixed = (prm->fixed | o->fix) & ~o->free_mask;
    prm->equal_aspect = o->equal_aspect;
    if (!isnan(o->focal))
        prm->fixed |= RIGCAL_CALIB_FIX_FOCAL;
    if (o->verbose)
        prm->log = (rigcal_log_t){cli_log_stderr, NULL, RIGCAL_LOG_DEBUG};

    int rc = cli_load_target(&in->target, cmd, o->target_spec);
    if (rc != CLI_EXIT_OK)
        return rc;
    in->min_points = (size_t)o->min_points;
    if (o->min_points == 0) {
        size_t n_circles = 0;
        rigcal_target_circles(in->target, &n_circles);
        in->min_points = n_circles < 6 ? n_circles : 6;
    }
    if (o->detections) {
        rc = calib_read_detections(&in->vs, &in->skipped, cmd, o->detections, in->target,
                                   in->min_points);
    } else {
        rc = calib_read_images(&in->im, &in->det, cmd, images, (size_t)n_images, in->target,
                               o->verbose);
        if (rc == 0)
            rc = calib_detect_all(&in->vs, &in->skipped, cmd, &in->im, in->det, NULL,
                                  in->min_points, 0);
    }
    if (rc == 0 && in->vs.n == 0)
        rc = cli_error(CLI_EXIT_FAILURE, cmd, "no view with at least %zu circles", in->min_points);
    if (rc == 0 && (!isnan(o->focal) || !isnan(o->principal[0]))) {
        int32_t w = in->vs.v[0].width, h = in->vs.v[0].height;
        double f = isnan(o->focal) ? (double)(w > h ? w : h) : o->focal;
        if (rigcal_camera_init(&in->initial, prm->model, w, h, f, f,
                               isnan(o->principal[0]) ? 0.5 * (w - 1) : o->principal[0],
                               isnan(o->principal[0]) ? 0.5 * (h - 1) : o->principal[1]) !=
            RIGCAL_STATUS_OK)
            rc = cli_error(CLI_EXIT_USAGE, cmd, "--focal/--principal give no valid camera");
        else
            prm->initial = &in->initial;
    }
    if (rc)
        calib_input_free(in);
    return rc;
}

void calib_input_free(calib_input_t *in)
{
    calib_views_free(&in->vs);
    calib_images_free(&in->im);
    rigcal_detector_destroy(in->det);
    rigcal_target_destroy(in->target);
    in->det = NULL;
    in->target = NULL;
}
