/* SPDX-License-Identifier: MIT */
/* rigcal detect: find, identify and locate the target's circles (their true centres) in photos. */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <cjson/cJSON.h>

#include "cli.h"
#include "imageio.h"
#include "rigcal/camera.h"
#include "rigcal/detect.h"
#include "rigcal/rigfile.h"
#include "rigcal/target.h"

#define CMD "detect"

static const char help[] =
    "usage: rigcal detect --target TARGET [--camera FILE] [--json] [--light] IMAGE...\n"
    "\n"
    "Finds the target's circles in each image, identifies them and reports the TRUE image of\n"
    "each circle's centre (the pole of the plane's vanishing line w.r.t. the imaged conic, not\n"
    "the ellipse centre or blob centroid), the fitted ellipse's centre, and their difference.\n"
    "\n"
    "options:\n"
    "  --target TARGET  a built-in name (cumcm2008), a grid spec\n"
    "                   (grid|agrid|hex:ROWSxCOLS:PITCH:RADIUS) or a target file (required)\n"
    "  --camera FILE    camera file (rigcal's, or OpenCV FileStorage YAML with camera_matrix,\n"
    "                   distortion_coefficients, image_width/height): conics are fitted and\n"
    "                   corrected in undistorted coordinates, centres re-distorted\n"
    "  --json           one JSON object per image per line: {\"image\", \"width\", \"height\",\n"
    "                   \"found\", \"outcome\", \"reason\", \"orientation_by_convention\",\n"
    "                   \"symmetry_order\", \"homography\", \"points\": [{\"id\",\n"
    "                   \"target\": [x, y], \"centre\": [u, v], \"ellipse\": [u, v],\n"
    "                   \"residual\", \"cov\": [uu, uv, vv], \"axes\": [a, b], \"angle\"}]}\n"
    "                   (\"homography\" maps target mm to pixels, or to undistorted normalised\n"
    "                   coordinates with --camera; null when fewer than 4 circles were found;\n"
    "                   \"orientation_by_convention\" true: a symmetric target's ids chosen by\n"
    "                   the convention of detect.h, defined up to its \"symmetry_order\"-fold\n"
    "                   symmetry)\n"
    "  --light          light circles on a dark plate (default: as the target says)\n"
    "  -v, --verbose    log the detector's stage counts to stderr\n"
    "  -h, --help       this text\n"
    "\n"
    "Without --json, a table per image: name (A-E for cumcm2008), id, the true centre (u, v),\n"
    "the ellipse centre and their difference, in pixels (OpenCV's convention: (0,0) is the\n"
    "centre of the top-left pixel).\n"
    "\n"
    "exit status: 0 every image found (all circles identified), 1 some image not (or partly)\n"
    "found, 2 bad command line, 3 an image, the target or the camera file unreadable.\n";

enum { OPT_TARGET = 256, OPT_CAMERA, OPT_JSON, OPT_LIGHT };

static const struct option longopts[] = {
    {"target", required_argument, NULL, OPT_TARGET},
    {"camera", required_argument, NULL, OPT_CAMERA},
    {"json", no_argument, NULL, OPT_JSON},
    {"light", no_argument, NULL, OPT_LIGHT},
    {"verbose", no_argument, NULL, 'v'},
    {"help", no_argument, NULL, 'h'},
    {NULL, 0, NULL, 0},
};

static const char *outcome_name(rigcal_detect_outcome_t o)
{
    switch (o) {
    case RIGCAL_DETECT_FOUND:
        return "found";
    case RIGCAL_DETECT_PARTIAL:
        return "partial";
    case RIGCAL_DETECT_NOT_FOUND:
        return "not found";
    }
    return "unknown";
}

static cJSON *pair(double a, double b)
{
    const double v[2] = {a, b};
    return cJSON_CreateDoubleArray(v, 2);
}

static int print_json(const char *path, const rigcal_image_t *im, const rigcal_detect_result_t *res,
                      const rigcal_detect_point_t *pts)
{
    cJSON *o = cJSON_CreateObject();
    if (!o)
        return -1;
    cJSON_AddStringToObject(o, "image", path);
    cJSON_AddNumberToObject(o, "width", im->width);
    cJSON_AddNumberToObject(o, "height", im->height);
    cJSON_AddBoolToObject(o, "found", res->outcome == RIGCAL_DETECT_FOUND);
    cJSON_AddStringToObject(o, "outcome", outcome_name(res->outcome));
    cJSON_AddStringToObject(o, "reason", res->reason);
    cJSON_AddBoolToObject(o, "orientation_by_convention", res->orientation_by_convention != 0);
    cJSON_AddNumberToObject(o, "symmetry_order", res->symmetry_order);
    if (res->homography[8] != 0)
        cJSON_AddItemToObject(o, "homography", cJSON_CreateDoubleArray(res->homography, 9));
    else
        cJSON_AddNullToObject(o, "homography");
    cJSON_AddBoolToObject(o, "homography_normalised", res->homography_normalised != 0);
    cJSON *arr = cJSON_AddArrayToObject(o, "points");
    for (size_t j = 0; arr && j < res->n_points; j++) {
        const rigcal_detect_point_t *p = &pts[j];
        cJSON *q = cJSON_CreateObject();
        if (!q)
            break;
        cJSON_AddNumberToObject(q, "id", p->id);
        cJSON_AddItemToObject(q, "target", pair(p->target[0], p->target[1]));
        cJSON_AddItemToObject(q, "centre", pair(p->centre[0], p->centre[1]));
        cJSON_AddItemToObject(q, "ellipse", pair(p->ellipse[0], p->ellipse[1]));
        cJSON_AddNumberToObject(q, "residual", p->residual_px);
        const double cov[3] = {p->cov[0], p->cov[1], p->cov[3]};
        cJSON_AddItemToObject(q, "cov", cJSON_CreateDoubleArray(cov, 3));
        cJSON_AddItemToObject(q, "axes", pair(p->axes[0], p->axes[1]));
        cJSON_AddNumberToObject(q, "angle", p->angle);
        cJSON_AddItemToArray(arr, q);
    }
    char *text = cJSON_PrintUnformatted(o);
    cJSON_Delete(o);
    if (!text)
        return -1;
    puts(text);
    cJSON_free(text);
    return 0;
}

static void print_table(const char *path, const rigcal_image_t *im,
                        const rigcal_detect_result_t *res, const rigcal_detect_point_t *pts,
                        int cumcm)
{
    printf("%s: %dx%d, %s (%zu of %zu circles)%s%s\n", path, im->width, im->height,
           outcome_name(res->outcome), res->n_needed, res->n_circles, res->reason[0] ? ": " : "",
           res->reason);
    if (res->orientation_by_convention)
        printf("  orientation by convention: ids defined up to the target's %d-fold symmetry\n",
               res->symmetry_order);
    if (!res->n_points)
        return;
    printf("  %-4s %4s  %12s %12s  %12s %12s  %9s %9s\n", "name", "id", "u", "v", "ellipse u",
           "ellipse v", "du", "dv");
    for (size_t j = 0; j < res->n_points; j++) {
        const rigcal_detect_point_t *p = &pts[j];
        char name[16];
        if (cumcm && p->id >= 0 && p->id < 5)
            snprintf(name, sizeof name, "%c", "ABCDE"[p->id]);
        else
            snprintf(name, sizeof name, "%d", p->id);
        printf("  %-4s %4d  %12.4f %12.4f  %12.4f %12.4f  %+9.4f %+9.4f\n", name, p->id,
               p->centre[0], p->centre[1], p->ellipse[0], p->ellipse[1],
               p->ellipse[0] - p->centre[0], p->ellipse[1] - p->centre[1]);
    }
}

static int run(int argc, char **argv)
{
    const char *target_spec = NULL, *camera_path = NULL;
    int json = 0, light = 0, verbose = 0;
    optind = 1;
    int c;
    while ((c = cli_getopt(argc, argv, CMD, "vh", longopts)) != -1) {
        switch (c) {
        case 'h':
            fputs(help, stdout);
            return CLI_EXIT_OK;
        case 'v':
            verbose = 1;
            break;
        case OPT_TARGET:
            target_spec = optarg;
            break;
        case OPT_CAMERA:
            camera_path = optarg;
            break;
        case OPT_JSON:
            json = 1;
            break;
        case OPT_LIGHT:
            light = 1;
            break;
        default:
            return CLI_EXIT_USAGE;
        }
    }
    if (!target_spec)
        return cli_error(CLI_EXIT_USAGE, CMD, "--target is required (see 'rigcal detect --help')");
    if (optind >= argc)
        return cli_error(CLI_EXIT_USAGE, CMD, "no image given (see 'rigcal detect --help')");

    rigcal_target_t *target = NULL;
    int target_rc = cli_load_target(&target, CMD, target_spec);
    if (target_rc != CLI_EXIT_OK)
        return target_rc;
    rigcal_status_t st = RIGCAL_STATUS_OK;
    rigcal_camera_t camera;
    if (camera_path) {
        rigcal_file_error_t ferr;
        memset(&ferr, 0, sizeof ferr);
        st = rigcal_camera_file_load(&camera, NULL, &ferr, camera_path);
        if (st != RIGCAL_STATUS_OK) {
            rigcal_target_destroy(target);
            return cli_error(CLI_EXIT_INPUT, CMD, "camera file '%s': %s", camera_path,
                             ferr.message[0] ? ferr.message : rigcal_strerror(st));
        }
    }
    rigcal_target_info_t info;
    rigcal_target_get_info(&info, target);
    size_t n_circles = 0;
    rigcal_target_circles(target, &n_circles);

    rigcal_detect_params_t params;
    rigcal_detect_params_init(&params);
    params.log = (rigcal_log_t){cli_log_stderr, NULL, verbose ? RIGCAL_LOG_DEBUG : RIGCAL_LOG_WARN};
    params.identify.log = params.log;
    if (light)
        params.light_blobs = 1;
    rigcal_detector_t *det = NULL;
    st = rigcal_detector_create(&det, target, &params);
    rigcal_detect_point_t *pts = calloc(n_circles, sizeof *pts);
    if (st != RIGCAL_STATUS_OK || !pts) {
        free(pts);
        rigcal_detector_destroy(det);
        rigcal_target_destroy(target);
        return cli_error(CLI_EXIT_FAILURE, CMD, "cannot create the detector: %s",
                         rigcal_strerror(st != RIGCAL_STATUS_OK ? st : RIGCAL_STATUS_NOMEM));
    }
    rigcal_imageio_params_t io;
    rigcal_imageio_params_init(&io);
    int rc = CLI_EXIT_OK;
    for (int i = optind; i < argc; i++) {
        rigcal_image_t im;
        char msg[256] = "";
        st = rigcal_imageio_read(&im, argv[i], &io, msg, sizeof msg);
        if (st != RIGCAL_STATUS_OK) {
            cli_error(0, CMD, "%s: %s", argv[i], msg[0] ? msg : rigcal_strerror(st));
            rc = CLI_EXIT_INPUT;
            continue;
        }
        if (camera_path && camera.width > 0 &&
            (camera.width != im.width || camera.height != im.height))
            cli_error(0, CMD, "%s: warning: image is %dx%d, camera file says %dx%d", argv[i],
                      im.width, im.height, camera.width, camera.height);
        rigcal_detect_result_t res;
        rigcal_detect_stats_t stats;
        st = rigcal_detect(pts, n_circles, &res, det, &im, camera_path ? &camera : NULL, &stats);
        if (st != RIGCAL_STATUS_OK) {
            cli_error(0, CMD, "%s: %s%s%s", argv[i], rigcal_strerror(st), res.reason[0] ? ": " : "",
                      res.reason);
            rigcal_image_free(&im);
            if (rc == CLI_EXIT_OK || rc == CLI_EXIT_PARTIAL)
                rc = st == RIGCAL_STATUS_INVAL ? CLI_EXIT_INPUT : CLI_EXIT_FAILURE;
            continue;
        }
        if (verbose)
            fprintf(stderr,
                    "rigcal detect: %s: %.2f ms (threshold %.2f, components %.2f, "
                    "edges+fit %.2f, identify %.2f, centre %.2f), %zu blobs\n",
                    argv[i], stats.total_ms, stats.threshold_ms, stats.components_ms,
                    stats.edges_ms, stats.identify_ms, stats.centre_ms, stats.n_blobs);
        if (json) {
            if (print_json(argv[i], &im, &res, pts) != 0)
                cli_error(0, CMD, "%s: out of memory writing JSON", argv[i]);
        } else {
            print_table(argv[i], &im, &res, pts, info.layout == RIGCAL_TARGET_CUMCM2008);
        }
        if (res.outcome != RIGCAL_DETECT_FOUND && rc == CLI_EXIT_OK)
            rc = CLI_EXIT_PARTIAL;
        rigcal_image_free(&im);
    }
    free(pts);
    rigcal_detector_destroy(det);
    rigcal_target_destroy(target);
    return rc;
}

const cli_command_t cli_cmd_detect = {
    .name = "detect",
    .summary = "find the target's circles and their true centres in images",
    .help = help,
    .run = run,
};
