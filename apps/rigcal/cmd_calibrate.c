/* SPDX-License-Identifier: MIT */
/* rigcal calibrate: one camera from images of a target (or saved detections) to a camera file. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "calib_input.h"
#include "cli.h"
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
    "\n" CALIB_HELP_OPTIONS "output:\n"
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

static const struct option longopts[] = {
    CALIB_LONGOPTS,
    {"output", required_argument, NULL, 'o'},
    {"verbose", no_argument, NULL, 'v'},
    {"help", no_argument, NULL, 'h'},
    {NULL, 0, NULL, 0},
};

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

static int run(int argc, char **argv)
{
    const char *output = NULL;
    calib_options_t o;
    calib_options_init(&o);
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
            o.verbose = 1;
            break;
        default:
            bad = calib_options_parse(&o, c, optarg, CMD);
            if (bad)
                return bad;
        }
    }
    if (!output)
        return cli_error(CLI_EXIT_USAGE, CMD, "-o CAMERA.yaml is required");
    calib_input_t in;
    int rc = calib_input_load(&in, &o, CMD, argv + optind, argc - optind);
    if (rc)
        return rc;
    rigcal_calib_params_t prm = o.prm;
    views_t vs = in.vs;
    in.vs = (views_t){0};
    size_t skipped = in.skipped, out_cap = 64;
    rigcal_calib_view_result_t *vr = NULL;
    rigcal_calib_outlier_t out[64];
    rigcal_calib_result_t res;
    memset(&res, 0, sizeof res);

    fprintf(stderr, "rigcal %s: fitting %s to %zu views\n", CMD, rigcal_model_name(prm.model),
            vs.n);
    rigcal_status_t st =
        calib_fit(&res, &vr, out, out_cap, &prm, &vs, &skipped, CMD, in.det ? &in.im : NULL,
                  in.target, in.det, in.min_points, o.rounds);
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
    describe_source(info.source, sizeof info.source, rigcal_target_name(in.target), &prm,
                    o.detections, &vs);
    rigcal_file_error_t ferr;
    if (rigcal_camera_file_save(&ferr, output, &res.camera, &info) != RIGCAL_STATUS_OK) {
        rc = cli_error(CLI_EXIT_FAILURE, CMD, "%s: %s", output, ferr.message);
        goto done;
    }
    fprintf(stderr, "rigcal %s: wrote %s\n", CMD, output);
    rc = skipped ? CLI_EXIT_PARTIAL : CLI_EXIT_OK;
done:
    free(vr);
    calib_views_free(&vs);
    calib_input_free(&in);
    return rc;
}

const cli_command_t cli_cmd_calibrate = {
    .name = "calibrate",
    .summary = "calibrate one camera from images of a target or saved detections",
    .help = help,
    .run = run,
};
