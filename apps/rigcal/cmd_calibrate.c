/* SPDX-License-Identifier: MIT */
/* rigcal calibrate: one camera from images of a target (or saved detections) to a camera file. */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include <cjson/cJSON.h>

#include "cli.h"
#include "imageio.h"
#include "rigcal/calib.h"
#include "rigcal/detect.h"
#include "rigcal/image.h"
#include "rigcal/rigfile.h"
#include "rigcal/target.h"

#define CMD "calibrate"

static const char help[] =
    "usage: rigcal calibrate --target SPEC [OPTIONS] -o CAMERA.yaml IMAGE...\n"
    "       rigcal calibrate --target SPEC --detections FILE.jsonl [OPTIONS] -o CAMERA.yaml\n"
    "\n"
    "Calibrates one camera from photos of a planar circle target: detects the circles' true\n"
    "centres, fits the lens model (homographies, Zhang's closed form, an NLopt global search,\n"
    "then Levenberg-Marquardt over all parameters with a robust loss), re-detects with the\n"
    "fitted lens and refits until stable, and writes a camera file that OpenCV's FileStorage\n"
    "reads, with rigcal's extras (model, sigma per parameter, views, RMS, source).\n"
    "\n"
    "input:\n"
    "  --target SPEC        a built-in name (cumcm2008), a grid spec\n"
    "                       (grid|agrid|hex:ROWSxCOLS:PITCH:RADIUS) or a target file\n"
    "  --detections FILE    saved detections instead of images: the JSON lines that\n"
    "                       'rigcal detect --json' prints (one object per image)\n"
    "  --min-points N       skip views with fewer identified circles (default 6, or all\n"
    "                       the target's circles when it has fewer)\n"
    "\n"
    "model:\n"
    "  --model NAME         pinhole, brown5 (default) or rational8\n"
    "  --focal PX           known focal length: fx = fy = PX, fixed (single-view mode)\n"
    "  --principal U,V      principal point to start from (or keep, with --fix principal)\n"
    "  --fix LIST           fix parameters: fx fy cx cy skew k1 k2 p1 p2 k3 k4 k5 k6,\n"
    "                       focal, principal (comma-separated; skew is fixed at 0 by default)\n"
    "  --free LIST          free parameters fixed by default (e.g. --free skew)\n"
    "  --equal-aspect       fit fx = fy as one parameter\n"
    "\n"
    "fit:\n"
    "  --loss NAME          huber (default), cauchy or squared\n"
    "  --loss-scale PX      the robust loss's scale (default 1)\n"
    "  --global NAME        the global stage's NLopt algorithm: crs2 (default), direct-l,\n"
    "                       isres, mlsl-lds, or none\n"
    "  --outlier-sigmas K   flag residuals above K robust sigmas (default 5; 0 keeps all)\n"
    "  --rounds N           re-detections with the fitted lens (images only; default 3)\n"
    "\n"
    "output:\n"
    "  -o, --output FILE    the camera file (written only when the calibration succeeds)\n"
    "  -v, --verbose        the library's log on stderr\n"
    "  -h, --help           this text\n"
    "\n"
    "A progress line goes to stderr, the summary (parameters with sigmas, views, outliers,\n"
    "timings) to stdout.\n"
    "\n"
    "exit status: 0 written from every view; 1 written, but some views were skipped; 2 bad\n"
    "command line; 3 an input cannot be read or is malformed; 4 the calibration failed\n"
    "(degenerate views, an undeterminable parameter, no convergence) or the file cannot be\n"
    "written.\n";

enum {
    OPT_TARGET = 256,
    OPT_DETECTIONS,
    OPT_MIN_POINTS,
    OPT_MODEL,
    OPT_FOCAL,
    OPT_PRINCIPAL,
    OPT_FIX,
    OPT_FREE,
    OPT_EQUAL_ASPECT,
    OPT_LOSS,
    OPT_LOSS_SCALE,
    OPT_GLOBAL,
    OPT_OUTLIER_SIGMAS,
    OPT_ROUNDS,
};

static const struct option longopts[] = {
    {"target", required_argument, NULL, OPT_TARGET},
    {"detections", required_argument, NULL, OPT_DETECTIONS},
    {"min-points", required_argument, NULL, OPT_MIN_POINTS},
    {"model", required_argument, NULL, OPT_MODEL},
    {"focal", required_argument, NULL, OPT_FOCAL},
    {"principal", required_argument, NULL, OPT_PRINCIPAL},
    {"fix", required_argument, NULL, OPT_FIX},
    {"free", required_argument, NULL, OPT_FREE},
    {"equal-aspect", no_argument, NULL, OPT_EQUAL_ASPECT},
    {"loss", required_argument, NULL, OPT_LOSS},
    {"loss-scale", required_argument, NULL, OPT_LOSS_SCALE},
    {"global", required_argument, NULL, OPT_GLOBAL},
    {"outlier-sigmas", required_argument, NULL, OPT_OUTLIER_SIGMAS},
    {"rounds", required_argument, NULL, OPT_ROUNDS},
    {"output", required_argument, NULL, 'o'},
    {"verbose", no_argument, NULL, 'v'},
    {"help", no_argument, NULL, 'h'},
    {NULL, 0, NULL, 0},
};

/* One view: its source name and its correspondences (owned). */
typedef struct {
    char *name;
    rigcal_calib_point_t *points;
    size_t n_points;
    int32_t width, height;
} view_t;

typedef struct {
    view_t *v;
    size_t n, cap;
} views_t;

static void views_free(views_t *vs)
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
static int read_detections(views_t *vs, const char *path, const rigcal_target_t *target,
                           size_t min_points, size_t *skipped)
{
    FILE *f = fopen(path, "r");
    if (!f)
        return cli_error(CLI_EXIT_INPUT, CMD, "%s: %s", path, strerror(errno));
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
            rc = cli_error(CLI_EXIT_INPUT, CMD,
                           "%s:%d: not a detection (an object with width, height, points)", path,
                           lineno);
            cJSON_Delete(obj);
            break;
        }
        const char *name = cJSON_IsString(img) ? img->valuestring : "?";
        size_t n = pts ? (size_t)cJSON_GetArraySize(pts) : 0;
        if (n < min_points) {
            fprintf(stderr, "rigcal %s: %s: %zu circles, skipped (fewer than %zu)\n", CMD, name, n,
                    min_points);
            (*skipped)++;
            cJSON_Delete(obj);
            continue;
        }
        view_t *v = views_add(vs, name);
        if (!v || !(v->points = calloc(n, sizeof *v->points))) {
            cJSON_Delete(obj);
            rc = cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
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
                rc = cli_error(CLI_EXIT_INPUT, CMD,
                               "%s:%d: point %zu needs a numeric id, target [x, y] and centre "
                               "[u, v]",
                               path, lineno, v->n_points);
                break;
            }
            q->id = (int32_t)id->valuedouble;
            const rigcal_circle_t *c = rigcal_target_find(target, q->id);
            if (!c || fabs(c->x - q->target[0]) > 1e-6 || fabs(c->y - q->target[1]) > 1e-6) {
                rc = cli_error(CLI_EXIT_INPUT, CMD,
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

typedef struct {
    rigcal_image_t *images;
    char **names;
    size_t n;
} images_t;

/* Detects in every image (with `camera` when not NULL) into `vs`. */
static int detect_all(views_t *vs, size_t *skipped, const images_t *im, rigcal_detector_t *det,
                      const rigcal_camera_t *camera, size_t min_points, int round)
{
    int tty = isatty(2);
    rigcal_detect_point_t *pts = NULL;
    size_t cap = 0;
    *skipped = 0;
    for (size_t i = 0; i < im->n; i++) {
        if (tty)
            fprintf(stderr, "\rrigcal %s: round %d: detecting %zu/%zu", CMD, round, i + 1, im->n);
        rigcal_detect_result_t res;
        rigcal_status_t st;
        for (;;) {
            st = rigcal_detect(pts, cap, &res, det, &im->images[i], camera, NULL);
            if (st != RIGCAL_STATUS_RANGE)
                break;
            rigcal_detect_point_t *np = realloc(pts, res.n_needed * sizeof *np);
            if (!np) {
                free(pts);
                return cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
            }
            pts = np;
            cap = res.n_needed;
        }
        if (st != RIGCAL_STATUS_OK) {
            free(pts);
            return cli_error(CLI_EXIT_FAILURE, CMD, "%s: detection failed: %s", im->names[i],
                             rigcal_strerror(st));
        }
        if (res.n_points < min_points) {
            if (tty)
                fputc('\n', stderr);
            fprintf(stderr, "rigcal %s: %s: %zu circles%s%s, skipped\n", CMD, im->names[i],
                    res.n_points, res.reason[0] ? ": " : "", res.reason);
            (*skipped)++;
            continue;
        }
        view_t *v = views_add(vs, im->names[i]);
        if (!v || !(v->points = calloc(res.n_points, sizeof *v->points))) {
            free(pts);
            return cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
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
static rigcal_status_t solve(rigcal_calib_result_t *res, rigcal_calib_view_result_t **vr,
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

static void print_summary(const rigcal_calib_result_t *r, const rigcal_calib_view_result_t *vr,
                          const rigcal_calib_outlier_t *out, size_t out_cap, const views_t *vs,
                          uint32_t fixed)
{
    const rigcal_camera_t *c = &r->camera;
    double prm[RIGCAL_CAMERA_MAX_PARAMS];
    size_t n = 0;
    rigcal_camera_get_params(prm, RIGCAL_CAMERA_MAX_PARAMS, &n, c);
    printf("camera: %s %dx%d, %zu views, %zu points, rms %.4f px, residual sigma %.4f px\n",
           rigcal_model_name(c->model), (int)c->width, (int)c->height, r->n_views, r->n_points,
           r->rms_px, r->residual_sigma_px);
    printf("%-6s %16s %12s\n", "param", "value", "sigma");
    for (size_t i = 0; i < n; i++) {
        if (fixed & (1u << i))
            printf("%-6s %16.8g %12s\n", rigcal_calib_param_name((int)i), prm[i], "fixed");
        else
            printf("%-6s %16.8g %12.4g\n", rigcal_calib_param_name((int)i), prm[i], r->sigma[i]);
    }
    printf("%-4s %-32s %6s %8s %8s  %s\n", "view", "source", "points", "outliers", "rms px",
           "rt_camera_target (rad, mm)");
    for (size_t j = 0; j < vs->n; j++) {
        const double *rt = vr[j].rt_camera_target;
        printf("%-4zu %-32.32s %6zu %8zu %8.4f  %.6f %.6f %.6f %.3f %.3f %.3f\n", j, vs->v[j].name,
               vr[j].n_points, vr[j].n_outliers, vr[j].rms_px, rt[0], rt[1], rt[2], rt[3], rt[4],
               rt[5]);
    }
    if (r->n_outliers) {
        printf("outliers (%zu):\n", r->n_outliers);
        for (size_t k = 0; k < r->n_outliers && k < out_cap; k++)
            printf("  view %d (%s) circle %d: %.3f px\n", (int)out[k].view, vs->v[out[k].view].name,
                   (int)out[k].id, out[k].residual_px);
    }
    const rigcal_calib_stats_t *s = &r->stats;
    printf("time: %.1f ms (homographies %.1f, seed %.1f%s, global %.1f in %d evaluations, "
           "local %.1f in %d iterations, covariance %.1f)\n",
           s->total_ms, s->homography_ms, s->seed_ms, s->seed_ok ? "" : " (none)", s->global_ms,
           (int)s->global_evaluations, s->local_ms, (int)s->local_iterations, s->covariance_ms);
}

/* "rigcal calibrate: target T, model M, N views (from FILE): a.png b.png ... (+K more)", cut at
 * a view name so it fits `size`. */
static void describe_source(char *dst, size_t size, const char *target,
                            const rigcal_calib_params_t *prm, const char *detections,
                            const views_t *vs)
{
    int k = snprintf(dst, size, "rigcal calibrate: target %s, model %s, %zu views%s%s%s:", target,
                     rigcal_model_name(prm->model), vs->n, detections ? " (from " : "",
                     detections ? detections : "", detections ? ")" : "");
    size_t len = k < 0 ? 0 : (size_t)k < size ? (size_t)k : size - 1;
    for (size_t j = 0; j < vs->n; j++) {
        char more[32];
        int m = snprintf(more, sizeof more, " (+%zu more)", vs->n - j);
        size_t need = strlen(vs->v[j].name) + 1;
        /* Room for this name and, unless it is the last, a "(+K more)" after it. */
        if (len + need + (j + 1 < vs->n ? (size_t)m : 0) >= size) {
            if (len + (size_t)m < size)
                snprintf(dst + len, size - len, "%s", more);
            return;
        }
        len += (size_t)snprintf(dst + len, size - len, " %s", vs->v[j].name);
    }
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

static int run(int argc, char **argv)
{
    const char *target_spec = NULL, *detections = NULL, *output = NULL;
    int min_points = 0, rounds = 3, verbose = 0, equal_aspect = 0;
    double focal = NAN, principal[2] = {NAN, NAN};
    uint32_t fix = 0, free_mask = 0;
    rigcal_calib_params_t prm;
    rigcal_calib_params_init(&prm);

    optind = 1;
    int c;
    while ((c = cli_getopt(argc, argv, CMD, "o:vh", longopts)) != -1) {
        int bad = 0;
        switch (c) {
        case 'h':
            fputs(help, stdout);
            return CLI_EXIT_OK;
        case 'o':
            output = optarg;
            break;
        case 'v':
            verbose = 1;
            break;
        case OPT_TARGET:
            target_spec = optarg;
            break;
        case OPT_DETECTIONS:
            detections = optarg;
            break;
        case OPT_MIN_POINTS:
            bad = cli_parse_int(&min_points, CMD, "--min-points", optarg, 4, 1000000);
            break;
        case OPT_MODEL:
            if (rigcal_model_from_name(&prm.model, optarg) != RIGCAL_STATUS_OK)
                return cli_error(CLI_EXIT_USAGE, CMD,
                                 "--model: unknown model '%s' (pinhole, brown5, rational8)",
                                 optarg);
            break;
        case OPT_FOCAL:
            bad = cli_parse_double(&focal, CMD, "--focal", optarg);
            if (!bad && !(focal > 0))
                return cli_error(CLI_EXIT_USAGE, CMD, "--focal must be positive");
            break;
        case OPT_PRINCIPAL:
            bad = cli_parse_doubles(principal, 2, CMD, "--principal", optarg);
            break;
        case OPT_FIX:
        case OPT_FREE:
            if (rigcal_calib_fix_from_names(c == OPT_FIX ? &fix : &free_mask, optarg) !=
                RIGCAL_STATUS_OK)
                return cli_error(CLI_EXIT_USAGE, CMD,
                                 "%s: unknown parameter in '%s' (fx fy cx cy skew k1 k2 p1 p2 "
                                 "k3 k4 k5 k6 focal principal)",
                                 c == OPT_FIX ? "--fix" : "--free", optarg);
            break;
        case OPT_EQUAL_ASPECT:
            equal_aspect = 1;
            break;
        case OPT_LOSS:
            if (!strcmp(optarg, "huber"))
                prm.loss = RIGCAL_CALIB_LOSS_HUBER;
            else if (!strcmp(optarg, "cauchy"))
                prm.loss = RIGCAL_CALIB_LOSS_CAUCHY;
            else if (!strcmp(optarg, "squared"))
                prm.loss = RIGCAL_CALIB_LOSS_SQUARED;
            else
                return cli_error(CLI_EXIT_USAGE, CMD,
                                 "--loss: unknown loss '%s' (huber, cauchy, squared)", optarg);
            break;
        case OPT_LOSS_SCALE:
            bad = cli_parse_double(&prm.loss_scale_px, CMD, "--loss-scale", optarg);
            if (!bad && !(prm.loss_scale_px > 0))
                return cli_error(CLI_EXIT_USAGE, CMD, "--loss-scale must be positive");
            break;
        case OPT_GLOBAL:
            if (parse_global(&prm.global, optarg))
                return cli_error(CLI_EXIT_USAGE, CMD,
                                 "--global: unknown algorithm '%s' (crs2, direct-l, isres, "
                                 "mlsl-lds, none)",
                                 optarg);
            break;
        case OPT_OUTLIER_SIGMAS:
            bad = cli_parse_double(&prm.outlier_sigmas, CMD, "--outlier-sigmas", optarg);
            break;
        case OPT_ROUNDS:
            bad = cli_parse_int(&rounds, CMD, "--rounds", optarg, 0, 20);
            break;
        default:
            return CLI_EXIT_USAGE;
        }
        if (bad)
            return CLI_EXIT_USAGE;
    }
    if (!target_spec)
        return cli_error(CLI_EXIT_USAGE, CMD, "--target is required (see 'rigcal %s --help')", CMD);
    if (!output)
        return cli_error(CLI_EXIT_USAGE, CMD, "-o CAMERA.yaml is required");
    int n_images = argc - optind;
    if (detections && n_images > 0)
        return cli_error(CLI_EXIT_USAGE, CMD, "give images or --detections, not both");
    if (!detections && n_images == 0)
        return cli_error(CLI_EXIT_USAGE, CMD, "no images (or --detections FILE) given");

    prm.fixed = (prm.fixed | fix) & ~free_mask;
    prm.equal_aspect = equal_aspect;
    if (!isnan(focal))
        prm.fixed |= RIGCAL_CALIB_FIX_FOCAL;
    if (verbose)
        prm.log = (rigcal_log_t){cli_log_stderr, NULL, RIGCAL_LOG_DEBUG};

    rigcal_target_t *target = NULL;
    int target_rc = cli_load_target(&target, CMD, target_spec);
    if (target_rc != CLI_EXIT_OK)
        return target_rc;

    if (min_points == 0) {
        size_t n_circles = 0;
        rigcal_target_circles(target, &n_circles);
        min_points = n_circles < 6 ? (int)n_circles : 6;
    }
    int rc = 0;
    views_t vs = {0};
    images_t im = {0};
    rigcal_detector_t *det = NULL;
    rigcal_calib_view_result_t *vr = NULL;
    size_t skipped = 0, out_cap = 64;
    rigcal_calib_outlier_t out[64];
    rigcal_calib_result_t res;
    rigcal_camera_t init;
    memset(&res, 0, sizeof res);

    if (detections) {
        rc = read_detections(&vs, detections, target, (size_t)min_points, &skipped);
    } else {
        im.images = calloc((size_t)n_images, sizeof *im.images);
        im.names = argv + optind;
        if (!im.images) {
            rc = cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
            goto done;
        }
        for (int i = 0; i < n_images; i++, im.n++) {
            char msg[256];
            if (rigcal_imageio_read(&im.images[i], im.names[i], NULL, msg, sizeof msg) !=
                RIGCAL_STATUS_OK) {
                rc = cli_error(CLI_EXIT_INPUT, CMD, "%s", msg);
                goto done;
            }
        }
        rigcal_detect_params_t dp;
        rigcal_detect_params_init(&dp);
        if (verbose)
            dp.log = (rigcal_log_t){cli_log_stderr, NULL, RIGCAL_LOG_INFO};
        if (rigcal_detector_create(&det, target, &dp) != RIGCAL_STATUS_OK) {
            rc = cli_error(CLI_EXIT_FAILURE, CMD, "cannot create the detector");
            goto done;
        }
        rc = detect_all(&vs, &skipped, &im, det, NULL, (size_t)min_points, 0);
    }
    if (rc)
        goto done;
    if (vs.n == 0) {
        rc = cli_error(CLI_EXIT_FAILURE, CMD, "no view with at least %d circles", min_points);
        goto done;
    }
    if (!isnan(focal) || !isnan(principal[0])) {
        int32_t w = vs.v[0].width, h = vs.v[0].height;
        double f = isnan(focal) ? (double)(w > h ? w : h) : focal;
        if (rigcal_camera_init(
                &init, prm.model, w, h, f, f, isnan(principal[0]) ? 0.5 * (w - 1) : principal[0],
                isnan(principal[0]) ? 0.5 * (h - 1) : principal[1]) != RIGCAL_STATUS_OK) {
            rc = cli_error(CLI_EXIT_USAGE, CMD, "--focal/--principal give no valid camera");
            goto done;
        }
        prm.initial = &init;
    }

    fprintf(stderr, "rigcal %s: fitting %s to %zu views\n", CMD, rigcal_model_name(prm.model),
            vs.n);
    rigcal_status_t st = solve(&res, &vr, out, out_cap, &prm, &vs);
    /* Re-detect with the fitted lens (the true centres are corrected in undistorted coordinates)
     * and refit, until the RMS stops changing. */
    for (int round = 1; st == RIGCAL_STATUS_OK && det && round <= rounds; round++) {
        rigcal_camera_t cam = res.camera;
        double rms = res.rms_px;
        views_t nvs = {0};
        size_t nskip = 0;
        /* A failed re-detection keeps the previous round (detect_all said why). */
        if (detect_all(&nvs, &nskip, &im, det, &cam, (size_t)min_points, round) || nvs.n == 0) {
            views_free(&nvs);
            break;
        }
        rigcal_calib_result_t nres;
        rigcal_calib_view_result_t *nvr = NULL;
        rigcal_calib_params_t p2 = prm;
        p2.initial = &cam;
        rigcal_status_t s2 = solve(&nres, &nvr, out, out_cap, &p2, &nvs);
        if (s2 != RIGCAL_STATUS_OK) {
            fprintf(stderr, "rigcal %s: round %d: %s; keeping round %d\n", CMD, round, nres.message,
                    round - 1);
            free(nvr);
            views_free(&nvs);
            break;
        }
        views_free(&vs);
        free(vr);
        vs = nvs;
        vr = nvr;
        res = nres;
        skipped = nskip;
        fprintf(stderr, "rigcal %s: round %d: rms %.4f px (was %.4f)\n", CMD, round, res.rms_px,
                rms);
        if (fabs(res.rms_px - rms) < 1e-3 * (rms + 1e-3))
            break;
    }
    if (st != RIGCAL_STATUS_OK) {
        rc = cli_error(CLI_EXIT_FAILURE, CMD, "%s: %s", rigcal_status_name(st), res.message);
        goto done;
    }
    print_summary(&res, vr, out, out_cap, &vs, prm.fixed);

    rigcal_camera_info_t info;
    rigcal_camera_info_init(&info);
    info.avg_reprojection_error = res.rms_px;
    memcpy(info.sigma, res.sigma, sizeof info.sigma);
    info.n_views = (int32_t)vs.n;
    for (size_t j = 0; j < vs.n && j < RIGCAL_CAMERA_INFO_MAX_VIEWS; j++) {
        info.view_rms_px[j] = vr[j].rms_px;
        info.view_points[j] = (int32_t)vr[j].n_points;
        info.n_view_rms++;
    }
    info.n_outliers = (int32_t)res.n_outliers;
    for (size_t k = 0; k < res.n_outliers && k < out_cap && k < RIGCAL_CAMERA_INFO_MAX_OUTLIERS;
         k++) {
        info.outliers[k] = (rigcal_camera_outlier_t){out[k].id, out[k].view, out[k].residual_px};
        info.n_outliers_listed++;
    }
    describe_source(info.source, sizeof info.source, rigcal_target_name(target), &prm, detections,
                    &vs);
    rigcal_file_error_t ferr;
    if (rigcal_camera_file_save(&ferr, output, &res.camera, &info) != RIGCAL_STATUS_OK) {
        rc = cli_error(CLI_EXIT_FAILURE, CMD, "%s: %s", output, ferr.message);
        goto done;
    }
    fprintf(stderr, "rigcal %s: wrote %s\n", CMD, output);
    rc = skipped ? CLI_EXIT_PARTIAL : CLI_EXIT_OK;
done:
    free(vr);
    views_free(&vs);
    for (size_t i = 0; i < im.n; i++)
        rigcal_image_free(&im.images[i]);
    free(im.images);
    rigcal_detector_destroy(det);
    rigcal_target_destroy(target);
    return rc;
}

const cli_command_t cli_cmd_calibrate = {
    .name = "calibrate",
    .summary = "calibrate one camera from images of a target or saved detections",
    .help = help,
    .run = run,
};
