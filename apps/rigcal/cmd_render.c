/* SPDX-License-Identifier: MIT */
/* rigcal render: synthetic photos of a target (mono or stereo) with their ground-truth JSON. */
#include <errno.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "cli.h"
#include "imageio.h"
#include "render.h"
#include "rigcal/camera.h"
#include "rigcal/target.h"

#define CMD "render"
#define PI 3.14159265358979323846

static const char help[] =
    "usage: rigcal render --target SPEC (--pose RT | --look D,TILT,AZ,ROLL) [OPTIONS] -o OUT\n"
    "\n"
    "Renders a photo of a circle target with its ground truth: OUT (PNG, or PGM when OUT ends\n"
    "in .pgm) and OUT's name with .json (camera, pose, photometry and, per circle, the true\n"
    "image of its centre, the centre of its ellipse and whether it is visible). Same options\n"
    "and seed, same bytes.\n"
    "\n"
    "target:\n"
    "  --target SPEC        a built-in name (cumcm2008), a grid spec\n"
    "                       (grid|agrid|hex:ROWSxCOLS:PITCH:RADIUS) or a target file\n"
    "camera (pixels; OpenCV's model and conventions):\n"
    "  --width W            image width (default 1024)\n"
    "  --height H           image height (default 768)\n"
    "  --focal F            fx = fy = F (default 1577)\n"
    "  --fx F, --fy F       focal lengths, overriding --focal\n"
    "  --cx C, --cy C       principal point (default the image centre, ((W-1)/2, (H-1)/2))\n"
    "  --skew S             K[0][1] (default 0)\n"
    "  --dist K1,K2,P1,P2,K3[,K4,K5,K6]\n"
    "                       lens distortion in OpenCV's order: 5 values give the brown5 model,\n"
    "                       8 rational8 (default none: pinhole)\n"
    "pose (exactly one):\n"
    "  --pose RX,RY,RZ,TX,TY,TZ\n"
    "                       rt_camera_target: Rodrigues vector (radians) and translation (mm),\n"
    "                       X_camera = R X_target + t\n"
    "  --look D,TILT,AZ,ROLL\n"
    "                       the plate's centre on the optical axis at D mm, seen face-on from\n"
    "                       its printed side with the target's x to the right (y up for\n"
    "                       cumcm2008, down for grids and files: the target's front_z),\n"
    "                       rotated ROLL degrees in its plane, then tilted TILT degrees (0..89)\n"
    "                       so that its normal leans towards the image direction AZ degrees\n"
    "                       (0 = +u, 90 = +v)\n"
    "photometry (grey levels on the 8-bit scale 0..255 at any depth):\n"
    "  --black B            ink (default 30)\n"
    "  --white W            paper (default 220)\n"
    "  --background G       beyond the plate (default 90)\n"
    "  --blur S             Gaussian PSF sigma, pixels (default 0)\n"
    "  --noise S            Gaussian noise sigma, grey levels (default 0)\n"
    "  --vignetting V       cos^4 fall-off darkening the farthest corner by V, [0, 1) (default 0)\n"
    "  --gradient G[,ANGLE] illumination varying by G across the plate along ANGLE degrees of\n"
    "                       the target frame (default 0, angle 0)\n"
    "  --seed N             noise seed, 0..2^64-1 (default 1)\n"
    "  --samples N          samples per axis on edge pixels, 16..256 (default 16)\n"
    "  --depth 8|16         bits per pixel (default 8)\n"
    "stereo:\n"
    "  --stereo             render a rig of two identical cameras; the pose is the target's\n"
    "                       relative to the left camera. Writes OUT-left and OUT-right (before\n"
    "                       the extension), each with its truth, which also holds the rig\n"
    "  --baseline MM        the right camera MM along the left camera's +x:\n"
    "                       rt_right_left = 0,0,0,-MM,0,0 (default 100)\n"
    "  --rig-pose RX,RY,RZ,TX,TY,TZ\n"
    "                       rt_right_left itself (X_right = R X_left + t), instead of --baseline\n"
    "output:\n"
    "  -o, --output OUT     the image to write (.png or .pgm)\n"
    "  -h, --help           this text\n"
    "\n"
    "exit status: 0 written; 2 bad command line; 3 the target cannot be read; 4 rendering or\n"
    "writing failed.\n";

enum {
    OPT_TARGET = 256,
    OPT_WIDTH,
    OPT_HEIGHT,
    OPT_FOCAL,
    OPT_FX,
    OPT_FY,
    OPT_CX,
    OPT_CY,
    OPT_SKEW,
    OPT_DIST,
    OPT_POSE,
    OPT_LOOK,
    OPT_BLUR,
    OPT_NOISE,
    OPT_VIGNETTING,
    OPT_GRADIENT,
    OPT_BLACK,
    OPT_WHITE,
    OPT_BACKGROUND,
    OPT_SEED,
    OPT_SAMPLES,
    OPT_DEPTH,
    OPT_STEREO,
    OPT_BASELINE,
    OPT_RIG_POSE,
};

static const struct option longopts[] = {
    {"target", required_argument, NULL, OPT_TARGET},
    {"width", required_argument, NULL, OPT_WIDTH},
    {"height", required_argument, NULL, OPT_HEIGHT},
    {"focal", required_argument, NULL, OPT_FOCAL},
    {"fx", required_argument, NULL, OPT_FX},
    {"fy", required_argument, NULL, OPT_FY},
    {"cx", required_argument, NULL, OPT_CX},
    {"cy", required_argument, NULL, OPT_CY},
    {"skew", required_argument, NULL, OPT_SKEW},
    {"dist", required_argument, NULL, OPT_DIST},
    {"pose", required_argument, NULL, OPT_POSE},
    {"look", required_argument, NULL, OPT_LOOK},
    {"blur", required_argument, NULL, OPT_BLUR},
    {"noise", required_argument, NULL, OPT_NOISE},
    {"vignetting", required_argument, NULL, OPT_VIGNETTING},
    {"gradient", required_argument, NULL, OPT_GRADIENT},
    {"black", required_argument, NULL, OPT_BLACK},
    {"white", required_argument, NULL, OPT_WHITE},
    {"background", required_argument, NULL, OPT_BACKGROUND},
    {"seed", required_argument, NULL, OPT_SEED},
    {"samples", required_argument, NULL, OPT_SAMPLES},
    {"depth", required_argument, NULL, OPT_DEPTH},
    {"stereo", no_argument, NULL, OPT_STEREO},
    {"baseline", required_argument, NULL, OPT_BASELINE},
    {"rig-pose", required_argument, NULL, OPT_RIG_POSE},
    {"output", required_argument, NULL, 'o'},
    {"help", no_argument, NULL, 'h'},
    {NULL, 0, NULL, 0},
};

/* Number of comma-separated fields in `text`. */
static int count_fields(const char *text)
{
    int n = 1;
    for (const char *p = text; *p; p++)
        n += *p == ',';
    return n;
}

static int parse_seed(uint64_t *out, const char *text)
{
    char *end = NULL;
    errno = 0;
    if (text[0] < '0' || text[0] > '9')
        goto bad;
    unsigned long long v = strtoull(text, &end, 10);
    if (*end != '\0' || errno == ERANGE)
        goto bad;
    *out = (uint64_t)v;
    return 0;
bad:
    cli_error(0, CMD, "--seed: '%s' is not a whole number in [0, 2^64 - 1]", text);
    return -1;
}

static const char *file_extension(const char *path)
{
    const char *slash = strrchr(path, '/');
    const char *dot = strrchr(path, '.');
    if (!dot || (slash && dot < slash) || dot == (slash ? slash + 1 : path))
        return path + strlen(path);
    return dot;
}

/* `path` with `suffix` inserted before its extension and the extension replaced by `ext`
 * (NULL: kept). Returns a new string or NULL. */
static char *derived_path(const char *path, const char *suffix, const char *ext)
{
    const char *dot = file_extension(path);
    const char *tail = ext ? ext : dot;
    size_t stem = (size_t)(dot - path);
    size_t len = stem + strlen(suffix) + strlen(tail) + 1;
    char *out = malloc(len);
    if (out)
        snprintf(out, len, "%.*s%s%s", (int)stem, path, suffix, tail);
    return out;
}

static const char *base_name(const char *path)
{
    const char *slash = strrchr(path, '/');
    return slash ? slash + 1 : path;
}

/* The pose of --look: see the help text. */
static rigcal_status_t look_pose(double rt[6], const double look[4],
                                 const rigcal_target_info_t *info)
{
    double tilt = look[1] * PI / 180.0, az = look[2] * PI / 180.0, roll = look[3] * PI / 180.0;
    /* Face-on from the printed side: R = I puts the camera at target z < 0 (front_z -1, y down);
     * a half turn about x puts it at z > 0 (front_z +1, y up). */
    const double r_face[3] = {info->front_z > 0 ? PI : 0.0, 0.0, 0.0};
    const double *plate = info->plate;
    const double r_roll[3] = {0.0, 0.0, roll};
    /* Rotating by -tilt about (-sin az, cos az, 0) leans the normal (0, 0, -1) towards
     * (cos az, sin az, 0). */
    const double r_tilt[3] = {tilt * sin(az), -tilt * cos(az), 0.0};
    double face[9], rl[9], tl[9], m[9], r[9];
    rigcal_rotation_from_rvec(face, NULL, r_face);
    rigcal_rotation_from_rvec(rl, NULL, r_roll);
    rigcal_rotation_from_rvec(tl, NULL, r_tilt);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            m[3 * i + j] =
                rl[3 * i] * face[j] + rl[3 * i + 1] * face[3 + j] + rl[3 * i + 2] * face[6 + j];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            r[3 * i + j] = tl[3 * i] * m[j] + tl[3 * i + 1] * m[3 + j] + tl[3 * i + 2] * m[6 + j];
    rigcal_status_t st = rigcal_rvec_from_rotation(rt, r);
    if (st != RIGCAL_STATUS_OK)
        return st;
    double px = 0.5 * (plate[0] + plate[2]), py = 0.5 * (plate[1] + plate[3]);
    /* + 0.0 turns -0 into 0 for the truth file's sake. */
    rt[3] = -(r[0] * px + r[1] * py) + 0.0;
    rt[4] = -(r[3] * px + r[4] * py) + 0.0;
    rt[5] = look[0] - (r[6] * px + r[7] * py);
    return RIGCAL_STATUS_OK;
}

static int write_frame(const char *image_path, const rigcal_image_t *image,
                       const rigcal_truth_t *truth_in)
{
    char msg[256];
    const char *ext = file_extension(image_path);
    rigcal_status_t st = !strcasecmp(ext, ".pgm")
                             ? rigcal_imageio_write_pgm(image_path, image, msg, sizeof msg)
                             : rigcal_imageio_write_png(image_path, image, msg, sizeof msg);
    if (st != RIGCAL_STATUS_OK)
        return cli_error(CLI_EXIT_FAILURE, CMD, "cannot write %s: %s", image_path,
                         *msg ? msg : rigcal_strerror(st));
    char *json = derived_path(image_path, "", ".json");
    if (!json)
        return cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
    rigcal_truth_t truth = *truth_in;
    snprintf(truth.image, sizeof truth.image, "%s", base_name(image_path));
    st = rigcal_truth_write(json, &truth);
    int rc = st == RIGCAL_STATUS_OK ? CLI_EXIT_OK
                                    : cli_error(CLI_EXIT_FAILURE, CMD, "cannot write %s: %s", json,
                                                rigcal_strerror(st));
    free(json);
    return rc;
}

/* Renders one view and writes it with its truth. */
static int render_view(const char *path, const rigcal_render_params_t *params,
                       const rigcal_camera_t *camera, const double rt[6],
                       const rigcal_target_t *target, int depth, rigcal_render_side_t side,
                       const double rt_right_left[6])
{
    rigcal_image_t image;
    rigcal_status_t st = rigcal_image_alloc(&image, camera->width, camera->height,
                                            depth == 16 ? RIGCAL_IMAGE_GREY16 : RIGCAL_IMAGE_GREY8);
    if (st != RIGCAL_STATUS_OK)
        return cli_error(CLI_EXIT_FAILURE, CMD, "cannot allocate the image: %s",
                         rigcal_strerror(st));
    size_t count = 0;
    rigcal_render_truth_point_t *points = NULL;
    st = rigcal_render(&image, params, camera, rt, target);
    if (st == RIGCAL_STATUS_OK) {
        rigcal_render_truth(NULL, 0, &count, camera, rt, target);
        points = calloc(count ? count : 1, sizeof *points);
        st = points ? rigcal_render_truth(points, count, &count, camera, rt, target)
                    : RIGCAL_STATUS_NOMEM;
    }
    int rc;
    if (st != RIGCAL_STATUS_OK) {
        rc = cli_error(CLI_EXIT_FAILURE, CMD, "cannot render %s: %s%s", path, rigcal_strerror(st),
                       st == RIGCAL_STATUS_DEGENERATE
                           ? " (is the target behind the camera or seen edge-on?)"
                           : "");
    } else {
        rigcal_truth_t truth;
        memset(&truth, 0, sizeof truth);
        truth.camera = *camera;
        memcpy(truth.rt_camera_target, rt, sizeof truth.rt_camera_target);
        snprintf(truth.target, sizeof truth.target, "%s", rigcal_target_name(target));
        truth.photometry = *params;
        memset(&truth.photometry.log, 0, sizeof truth.photometry.log);
        truth.depth = depth;
        truth.side = side;
        if (side != RIGCAL_RENDER_MONO)
            memcpy(truth.rt_right_left, rt_right_left, sizeof truth.rt_right_left);
        truth.points = points;
        truth.count = count;
        rc = write_frame(path, &image, &truth);
    }
    free(points);
    rigcal_image_free(&image);
    return rc;
}

static int run(int argc, char **argv)
{
    const char *target_spec = NULL, *output = NULL;
    int width = 1024, height = 768, depth = 8, stereo = 0;
    double focal = 1577.0, fx = NAN, fy = NAN, cx = NAN, cy = NAN, skew = 0.0;
    double dist[8] = {0};
    int ndist = 0, have_pose = 0, have_look = 0, have_baseline = 0, have_rig = 0;
    double pose[6] = {0}, look[4] = {0}, baseline = 100.0, rig_pose[6] = {0};
    rigcal_render_params_t params;
    rigcal_render_params_init(&params);
    params.log = (rigcal_log_t){cli_log_stderr, NULL, RIGCAL_LOG_WARN};
    double grad[2] = {0, 0};

    optind = 1;
    int c;
    while ((c = cli_getopt(argc, argv, CMD, "o:h", longopts)) != -1) {
        int bad = 0;
        switch (c) {
        case 'h':
            fputs(help, stdout);
            return CLI_EXIT_OK;
        case 'o':
            output = optarg;
            break;
        case OPT_TARGET:
            target_spec = optarg;
            break;
        case OPT_WIDTH:
            bad = cli_parse_int(&width, CMD, "--width", optarg, 1, 16384);
            break;
        case OPT_HEIGHT:
            bad = cli_parse_int(&height, CMD, "--height", optarg, 1, 16384);
            break;
        case OPT_FOCAL:
            bad = cli_parse_double(&focal, CMD, "--focal", optarg);
            break;
        case OPT_FX:
            bad = cli_parse_double(&fx, CMD, "--fx", optarg);
            break;
        case OPT_FY:
            bad = cli_parse_double(&fy, CMD, "--fy", optarg);
            break;
        case OPT_CX:
            bad = cli_parse_double(&cx, CMD, "--cx", optarg);
            break;
        case OPT_CY:
            bad = cli_parse_double(&cy, CMD, "--cy", optarg);
            break;
        case OPT_SKEW:
            bad = cli_parse_double(&skew, CMD, "--skew", optarg);
            break;
        case OPT_DIST:
            ndist = count_fields(optarg);
            if (ndist != 5 && ndist != 8)
                bad =
                    cli_error(-1, CMD, "--dist: '%s' needs 5 or 8 comma-separated numbers", optarg);
            else
                bad = cli_parse_doubles(dist, ndist, CMD, "--dist", optarg);
            break;
        case OPT_POSE:
            have_pose = 1;
            bad = cli_parse_doubles(pose, 6, CMD, "--pose", optarg);
            break;
        case OPT_LOOK:
            have_look = 1;
            bad = cli_parse_doubles(look, 4, CMD, "--look", optarg);
            break;
        case OPT_BLUR:
            bad = cli_parse_double(&params.blur, CMD, "--blur", optarg);
            break;
        case OPT_NOISE:
            bad = cli_parse_double(&params.noise, CMD, "--noise", optarg);
            break;
        case OPT_VIGNETTING:
            bad = cli_parse_double(&params.vignetting, CMD, "--vignetting", optarg);
            break;
        case OPT_GRADIENT:
            if (count_fields(optarg) == 2) {
                bad = cli_parse_doubles(grad, 2, CMD, "--gradient", optarg);
            } else {
                bad = cli_parse_double(&grad[0], CMD, "--gradient", optarg);
                grad[1] = 0.0;
            }
            break;
        case OPT_BLACK:
            bad = cli_parse_double(&params.black, CMD, "--black", optarg);
            break;
        case OPT_WHITE:
            bad = cli_parse_double(&params.white, CMD, "--white", optarg);
            break;
        case OPT_BACKGROUND:
            bad = cli_parse_double(&params.background, CMD, "--background", optarg);
            break;
        case OPT_SEED:
            bad = parse_seed(&params.seed, optarg);
            break;
        case OPT_SAMPLES:
            bad = cli_parse_int(&params.samples, CMD, "--samples", optarg, 16, 256);
            break;
        case OPT_DEPTH:
            bad = cli_parse_int(&depth, CMD, "--depth", optarg, 8, 16);
            if (!bad && depth != 8 && depth != 16)
                bad = cli_error(-1, CMD, "--depth: '%s' is neither 8 nor 16", optarg);
            break;
        case OPT_STEREO:
            stereo = 1;
            break;
        case OPT_BASELINE:
            have_baseline = 1;
            bad = cli_parse_double(&baseline, CMD, "--baseline", optarg);
            break;
        case OPT_RIG_POSE:
            have_rig = 1;
            bad = cli_parse_doubles(rig_pose, 6, CMD, "--rig-pose", optarg);
            break;
        default:
            return CLI_EXIT_USAGE;
        }
        if (bad)
            return CLI_EXIT_USAGE;
    }
    if (optind < argc)
        return cli_error(CLI_EXIT_USAGE, CMD, "unexpected argument '%s'", argv[optind]);
    if (!target_spec)
        return cli_error(CLI_EXIT_USAGE, CMD, "--target is required");
    if (!output || !*output)
        return cli_error(CLI_EXIT_USAGE, CMD, "-o OUT is required");
    if (have_pose == have_look)
        return cli_error(CLI_EXIT_USAGE, CMD, "give exactly one of --pose and --look");
    if (have_look && (!(look[0] > 0.0) || look[1] < 0.0 || look[1] >= 90.0))
        return cli_error(CLI_EXIT_USAGE, CMD, "--look: needs DIST > 0 and 0 <= TILT < 90");
    if ((have_baseline || have_rig) && !stereo)
        return cli_error(CLI_EXIT_USAGE, CMD, "--baseline and --rig-pose need --stereo");
    if (have_baseline && have_rig)
        return cli_error(CLI_EXIT_USAGE, CMD, "give at most one of --baseline and --rig-pose");
    params.gradient = grad[0];
    params.gradient_angle = grad[1] * PI / 180.0;
    if (rigcal_render_params_check(&params) != RIGCAL_STATUS_OK)
        return cli_error(CLI_EXIT_USAGE, CMD,
                         "photometry out of range: grey levels 0..255, blur and noise >= 0, "
                         "vignetting in [0, 1), gradient in (-2, 2)");

    rigcal_camera_t camera;
    rigcal_model_t model = ndist == 8 ? RIGCAL_MODEL_RATIONAL8
                                      : (ndist == 5 ? RIGCAL_MODEL_BROWN5 : RIGCAL_MODEL_PINHOLE);
    if (rigcal_camera_init(&camera, model, width, height, isnan(fx) ? focal : fx,
                           isnan(fy) ? focal : fy, isnan(cx) ? 0.5 * (width - 1) : cx,
                           isnan(cy) ? 0.5 * (height - 1) : cy) != RIGCAL_STATUS_OK)
        return cli_error(CLI_EXIT_USAGE, CMD, "bad camera: focal lengths must be > 0");
    camera.skew = skew;
    memcpy(camera.dist, dist, sizeof camera.dist);
    if (rigcal_camera_check(&camera) != RIGCAL_STATUS_OK)
        return cli_error(CLI_EXIT_USAGE, CMD, "bad camera");

    rigcal_target_t *target = NULL;
    int target_rc = cli_load_target(&target, CMD, target_spec);
    if (target_rc != CLI_EXIT_OK)
        return target_rc;
    if (have_look) {
        rigcal_target_info_t info;
        rigcal_target_get_info(&info, target);
        if (look_pose(pose, look, &info) != RIGCAL_STATUS_OK) {
            rigcal_target_destroy(target);
            return cli_error(CLI_EXIT_FAILURE, CMD, "--look: no pose");
        }
    }

    int rc;
    if (!stereo) {
        rc = render_view(output, &params, &camera, pose, target, depth, RIGCAL_RENDER_MONO, NULL);
    } else {
        rigcal_render_rig_t rig;
        rig.left = camera;
        rig.right = camera;
        if (have_rig)
            memcpy(rig.rt_right_left, rig_pose, sizeof rig.rt_right_left);
        else
            memcpy(rig.rt_right_left, (double[6]){0, 0, 0, -baseline, 0, 0},
                   sizeof rig.rt_right_left);
        double rt_right[6];
        rigcal_render_rig_pose(rt_right, &rig, pose);
        char *left = derived_path(output, "-left", NULL);
        char *right = derived_path(output, "-right", NULL);
        if (!left || !right) {
            rc = cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
        } else {
            rc = render_view(left, &params, &rig.left, pose, target, depth, RIGCAL_RENDER_LEFT,
                             rig.rt_right_left);
            if (rc == CLI_EXIT_OK) {
                rigcal_render_params_t right_params = params;
                right_params.seed = rigcal_render_right_seed(params.seed);
                rc = render_view(right, &right_params, &rig.right, rt_right, target, depth,
                                 RIGCAL_RENDER_RIGHT, rig.rt_right_left);
            }
        }
        free(left);
        free(right);
    }
    rigcal_target_destroy(target);
    return rc;
}

const cli_command_t cli_cmd_render = {
    .name = "render",
    .summary = "render synthetic photos of a target with ground truth",
    .help = help,
    .run = run,
};
