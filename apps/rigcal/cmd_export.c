/* SPDX-License-Identifier: MIT */
/* rigcal export: a rig file as ROS camera_info files or a Kalibr camchain. */
#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include "cli.h"
#include "rigcal/rigfile.h"

#define CMD "export"

static const char help[] =
    "usage: rigcal export --format ros|kalibr [-o DIR/|PREFIX] RIG.yaml\n"
    "\n"
    "Writes a rig file (rigcal's, or a stereo file OpenCV wrote with the same keys) in the\n"
    "formats of the robotics tools:\n"
    "  ros      one camera_info YAML per camera (camera_calibration_parsers' layout):\n"
    "           PREFIX-left.yaml and PREFIX-right.yaml with K, D (plumb_bob, or\n"
    "           rational_polynomial for rational8), the rectification R1/R2 and the\n"
    "           projection P1/P2. ROS works in metres: P2's Tx = -fx' * baseline is written\n"
    "           in metres (the rig file has millimetres).\n"
    "  kalibr   a camchain, PREFIX-camchain.yaml: cam0 (left) and cam1 (right) with\n"
    "           camera_model pinhole, intrinsics [fu fv pu pv], distortion_model radtan\n"
    "           [k1 k2 p1 p2], resolution, and cam1's T_cn_cnm1 (X_cam1 = T X_cam0) in\n"
    "           metres. Kalibr's pinhole-radtan has no skew, no k3 and no rational terms:\n"
    "           a rig using them is refused rather than approximated.\n"
    "\n"
    "options:\n"
    "  --format ros|kalibr  what to write (required)\n"
    "  -o, --output OUT     a folder (ending in '/', or an existing one: DIR/left.yaml ...) or\n"
    "                       a prefix (PREFIX-left.yaml ...); default: RIG's name without .yaml\n"
    "  --topic-prefix P     Kalibr's rostopic of camera i is P<i>/image_raw (default /cam)\n"
    "  -h, --help           this text\n"
    "\n"
    "Each file is written atomically, and only after the whole export succeeded.\n"
    "\n"
    "exit status: 0 written; 2 bad command line; 3 the rig file cannot be read or is malformed;\n"
    "4 the format cannot express the rig, or a file cannot be written.\n";

enum { OPT_FORMAT = 256, OPT_TOPIC_PREFIX };

static const struct option longopts[] = {
    {"format", required_argument, NULL, OPT_FORMAT},
    {"topic-prefix", required_argument, NULL, OPT_TOPIC_PREFIX},
    {"output", required_argument, NULL, 'o'},
    {"help", no_argument, NULL, 'h'},
    {NULL, 0, NULL, 0},
};

/* A growing text. Errors are sticky (failed = 1). */
typedef struct {
    char *data;
    size_t length, capacity;
    int failed;
} text_t;

static void put(text_t *t, const char *fmt, ...) __attribute__((format(printf, 2, 3)));

static void put(text_t *t, const char *fmt, ...)
{
    if (t->failed)
        return;
    for (;;) {
        va_list ap;
        va_start(ap, fmt);
        size_t room = t->capacity - t->length;
        int n = vsnprintf(t->data ? t->data + t->length : NULL, room, fmt, ap);
        va_end(ap);
        if (n < 0) {
            t->failed = 1;
            return;
        }
        if ((size_t)n < room) {
            t->length += (size_t)n;
            return;
        }
        size_t cap = t->capacity ? 2 * t->capacity : 4096;
        while (cap < t->length + (size_t)n + 1)
            cap *= 2;
        char *d = realloc(t->data, cap);
        if (!d) {
            t->failed = 1;
            return;
        }
        t->data = d;
        t->capacity = cap;
    }
}

/* Shortest text that reads back as the same double. */
static void put_number(text_t *t, double v)
{
    char buf[40];
    for (int prec = 15; prec <= 17; prec++) {
        snprintf(buf, sizeof buf, "%.*g", prec, v);
        if (strtod(buf, NULL) == v)
            break;
    }
    put(t, "%s", buf);
}

static void put_list(text_t *t, const double *v, int n)
{
    put(t, "[");
    for (int i = 0; i < n; i++) {
        put(t, i ? ", " : "");
        put_number(t, v[i]);
    }
    put(t, "]");
}

static void put_ros_matrix(text_t *t, const char *key, int rows, int cols, const double *v)
{
    put(t, "%s:\n  rows: %d\n  cols: %d\n  data: ", key, rows, cols);
    put_list(t, v, rows * cols);
    put(t, "\n");
}

/* camera_info of one camera: `p` is P1 or P2 (mm), written with the translation in metres. */
static void ros_camera_info(text_t *t, const char *name, const rigcal_camera_t *c,
                            const double r[9], const double p[12])
{
    put(t, "image_width: %d\nimage_height: %d\ncamera_name: %s\n", (int)c->width, (int)c->height,
        name);
    const double k[9] = {c->fx, c->skew, c->cx, 0, c->fy, c->cy, 0, 0, 1};
    put_ros_matrix(t, "camera_matrix", 3, 3, k);
    const int rational = c->model == RIGCAL_MODEL_RATIONAL8;
    put(t, "distortion_model: %s\n", rational ? "rational_polynomial" : "plumb_bob");
    put_ros_matrix(t, "distortion_coefficients", 1, rational ? 8 : 5, c->dist);
    put_ros_matrix(t, "rectification_matrix", 3, 3, r);
    double pm[12];
    memcpy(pm, p, sizeof pm);
    for (int i = 0; i < 3; i++)
        pm[4 * i + 3] *= 1e-3;
    put_ros_matrix(t, "projection_matrix", 3, 4, pm);
}

/* Kalibr's pinhole-radtan: fu fv pu pv and k1 k2 p1 p2. NULL when the camera fits, else why not
 * (in `why`). */
static const char *kalibr_limits(char *why, size_t size, const char *side, const rigcal_camera_t *c)
{
    static const char *const names[8] = {"k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"};
    if (c->skew != 0) {
        snprintf(why, size, "the %s camera has skew %g: Kalibr's pinhole model has none", side,
                 c->skew);
        return why;
    }
    for (int i = 4; i < 8; i++)
        if (c->dist[i] != 0) {
            snprintf(why, size,
                     "the %s camera (%s) has %s = %g: Kalibr's radtan model has only k1 k2 p1 "
                     "p2 (recalibrate with --model brown5 --fix k3 to export it)",
                     side, rigcal_model_name(c->model), names[i], c->dist[i]);
            return why;
        }
    return NULL;
}

static void kalibr_camera(text_t *t, const rigcal_camera_t *c, int index, const char *topic)
{
    const double intr[4] = {c->fx, c->fy, c->cx, c->cy};
    put(t, "  camera_model: pinhole\n  intrinsics: ");
    put_list(t, intr, 4);
    put(t, "\n  distortion_model: radtan\n  distortion_coeffs: ");
    put_list(t, c->dist, 4);
    put(t, "\n  resolution: [%d, %d]\n  cam_overlaps: [%d]\n  rostopic: %s%d/image_raw\n",
        (int)c->width, (int)c->height, 1 - index, topic, index);
}

static void kalibr_camchain(text_t *t, const rigcal_rig_t *rig, const char *topic)
{
    put(t, "cam0:\n");
    kalibr_camera(t, &rig->left, 0, topic);
    put(t, "cam1:\n  T_cn_cnm1:\n");
    double r[9];
    rigcal_rotation_from_rvec(r, NULL, rig->rt_right_left);
    for (int i = 0; i < 3; i++) {
        const double row[4] = {r[3 * i], r[3 * i + 1], r[3 * i + 2],
                               rig->rt_right_left[3 + i] * 1e-3};
        put(t, "  - ");
        put_list(t, row, 4);
        put(t, "\n");
    }
    put(t, "  - [0.0, 0.0, 0.0, 1.0]\n");
    kalibr_camera(t, &rig->right, 1, topic);
}

/* Reads the rig: rigcal's files strictly (version, checksum), OpenCV's by their keys. */
static int read_rig(rigcal_rig_t *rig, const char *path)
{
    FILE *f = fopen(path, "rb");
    if (!f)
        return cli_error(CLI_EXIT_INPUT, CMD, "%s: %s", path, strerror(errno));
    size_t cap = 1 << 20, n = 0;
    char *text = malloc(cap);
    if (text)
        n = fread(text, 1, cap, f);
    int err = ferror(f), too_big = text && n == cap && fgetc(f) != EOF;
    fclose(f);
    if (!text)
        return cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
    if (err || too_big) {
        free(text);
        return cli_error(CLI_EXIT_INPUT, CMD, "%s: %s", path,
                         err ? "cannot be read" : "larger than 1 MiB: not a rig file");
    }
    rigcal_file_error_t ferr;
    rigcal_status_t st = rigcal_rig_file_parse(rig, NULL, &ferr, text, n, RIGCAL_RIG_PARSE_FOREIGN);
    free(text);
    if (st != RIGCAL_STATUS_OK)
        return cli_error(CLI_EXIT_INPUT, CMD, "%s: %s", path, ferr.message);
    return CLI_EXIT_OK;
}

/* "DIR/NAME.yaml" for a folder, "PREFIX-NAME.yaml" otherwise. */
static char *output_name(const char *out, const char *name)
{
    struct stat sb;
    size_t len = strlen(out);
    int dir = (len > 0 && out[len - 1] == '/') || (stat(out, &sb) == 0 && S_ISDIR(sb.st_mode));
    size_t size = len + strlen(name) + 8;
    char *p = malloc(size);
    if (p)
        snprintf(p, size, "%s%s%s.yaml", out, dir ? (len && out[len - 1] == '/' ? "" : "/") : "-",
                 name);
    return p;
}

static int run(int argc, char **argv)
{
    const char *format = NULL, *output = NULL, *topic = "/cam";
    optind = 1;
    int c;
    while ((c = cli_getopt(argc, argv, CMD, "o:h", longopts)) != -1) {
        switch (c) {
        case 'h':
            fputs(help, stdout);
            return CLI_EXIT_OK;
        case 'o':
            output = optarg;
            break;
        case OPT_FORMAT:
            format = optarg;
            break;
        case OPT_TOPIC_PREFIX:
            topic = optarg;
            break;
        default:
            return CLI_EXIT_USAGE;
        }
    }
    if (!format)
        return cli_error(CLI_EXIT_USAGE, CMD, "--format ros|kalibr is required");
    const int ros = !strcmp(format, "ros");
    if (!ros && strcmp(format, "kalibr"))
        return cli_error(CLI_EXIT_USAGE, CMD, "--format: unknown format '%s' (ros, kalibr)",
                         format);
    if (argc - optind != 1)
        return cli_error(CLI_EXIT_USAGE, CMD, "give exactly one rig file (see 'rigcal %s --help')",
                         CMD);
    const char *rig_path = argv[optind];
    rigcal_rig_t rig;
    int rc = read_rig(&rig, rig_path);
    if (rc != CLI_EXIT_OK)
        return rc;

    char why[256];
    if (!ros && (kalibr_limits(why, sizeof why, "left", &rig.left) ||
                 kalibr_limits(why, sizeof why, "right", &rig.right)))
        return cli_error(CLI_EXIT_FAILURE, CMD, "%s: %s", rig_path, why);

    /* The default prefix: the rig file's name without .yaml/.yml. */
    char *prefix = strdup(output ? output : rig_path);
    if (!prefix)
        return cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
    if (!output) {
        char *dot = strrchr(prefix, '.'), *slash = strrchr(prefix, '/');
        if (dot && (!slash || dot > slash) && (!strcmp(dot, ".yaml") || !strcmp(dot, ".yml")))
            *dot = '\0';
    }
    const char *names[2] = {ros ? "left" : "camchain", "right"};
    const int n_files = ros ? 2 : 1;
    text_t texts[2] = {{0}, {0}};
    char *paths[2] = {NULL, NULL};
    for (int i = 0; i < n_files; i++) {
        paths[i] = output_name(prefix, names[i]);
        if (ros)
            ros_camera_info(&texts[i], names[i], i ? &rig.right : &rig.left, i ? rig.r2 : rig.r1,
                            i ? rig.p2 : rig.p1);
        else
            kalibr_camchain(&texts[i], &rig, topic);
        if (!paths[i] || texts[i].failed) {
            rc = cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
            goto done;
        }
    }
    for (int i = 0; i < n_files; i++) {
        char msg[256];
        if (rigcal_file_write_atomic(paths[i], texts[i].data, texts[i].length, msg, sizeof msg) !=
            RIGCAL_STATUS_OK) {
            rc = cli_error(CLI_EXIT_FAILURE, CMD, "%s", msg);
            goto done;
        }
        printf("%s\n", paths[i]);
    }
done:
    for (int i = 0; i < 2; i++) {
        free(texts[i].data);
        free(paths[i]);
    }
    free(prefix);
    return rc;
}

const cli_command_t cli_cmd_export = {
    .name = "export",
    .summary = "write a rig file as ROS camera_info files or a Kalibr camchain",
    .help = help,
    .run = run,
};
