/* SPDX-License-Identifier: MIT */
/* rigcal stereo: a stereo rig from pairs of simultaneous photos of a target to a rig file. */
#include <dirent.h>
#include <errno.h>
#include <inttypes.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>
#include <unistd.h>

#include "calib_input.h"
#include "cli.h"
#include "imageio.h"
#include "rigcal/calib.h"
#include "rigcal/detect.h"
#include "rigcal/image.h"
#include "rigcal/rigfile.h"
#include "rigcal/stereo.h"
#include "rigcal/target.h"

#define CMD "stereo"
#define PI 3.14159265358979323846

static const char help[] =
    "usage: rigcal stereo --target SPEC [OPTIONS] -o RIG.yaml LEFT_DIR RIGHT_DIR\n"
    "       rigcal stereo --target SPEC [OPTIONS] -o RIG.yaml RECORDING_DIR\n"
    "       rigcal stereo --target SPEC [OPTIONS] --suffixes L,R -o RIG.yaml DIR\n"
    "\n"
    "Calibrates a stereo rig from simultaneous pairs of photos of a planar circle target:\n"
    "detects the circles in both images of every pair (when some pair is not found in both,\n"
    "each camera is first calibrated alone from its views and those pairs detected again\n"
    "through its lens), calibrates each camera, estimates the\n"
    "right camera's pose relative to the left two ways (from the per-view target poses and\n"
    "from the essential matrix), refines everything jointly, re-detects with the fitted lenses\n"
    "and refits, and writes a rig file that OpenCV's FileStorage reads (K1 D1 K2 D2 R T E F R1\n"
    "R2 P1 P2 Q, T in the target's millimetres), sealed with rigcal's checksum.\n"
    "\n"
    "input:\n"
    "  LEFT_DIR RIGHT_DIR   two folders of images (PNG, PGM/PPM, JPEG), paired by sorted file\n"
    "                       name: the i-th left image with the i-th right one\n"
    "  RECORDING_DIR        a recording: frames.csv (camera,sequence,timestamp_ns,file;\n"
    "                       camera 0 left, 1 right) and its frames\n"
    "  --suffixes L,R       one folder holding both cameras' images: NAME<L>.EXT is the left\n"
    "                       image of a pair, NAME<R>.EXT the right (e.g. --suffixes _0,_1 for\n"
    "                       DICe's CalB-0001_0.jpeg / CalB-0001_1.jpeg); other files are ignored\n"
    "  --pair-by sequence|timestamp\n"
    "                       recordings: pair equal sequence numbers (default), or timestamps\n"
    "                       within --tolerance-ms (default 1)\n"
    "  --target SPEC        a built-in name (cumcm2008), a grid spec\n"
    "                       (grid|agrid|hex:ROWSxCOLS:PITCH:RADIUS) or a target file\n"
    "  --min-points N       a side with fewer identified circles does not count as a view\n"
    "                       (default 6, or all the target's circles when it has fewer)\n"
    "\n"
    "model:\n"
    "  --model NAME         pinhole, brown5 (default) or rational8, for both cameras\n"
    "  --fix LIST           fix intrinsics of both cameras: fx fy cx cy skew k1 k2 p1 p2 k3 k4\n"
    "                       k5 k6, focal, principal (skew is fixed at 0 by default)\n"
    "  --free LIST          free parameters fixed by default (e.g. --free skew)\n"
    "  --left-camera FILE, --right-camera FILE\n"
    "                       known intrinsics (camera files) to start from\n"
    "  --fix-intrinsics     with both camera files: fit only the relative pose\n"
    "\n"
    "fit:\n"
    "  --pair-rejection DEG drop pairs whose relative pose is this far from the robust average\n"
    "                       (default 1)\n"
    "  --min-baseline MM    refuse a rig with a shorter baseline (default 1)\n"
    "  --rounds N           re-detections with the fitted lenses, until no pair is added and\n"
    "                       the rms settles (default at most 3)\n"
    "  --allow-swapped      write the rig even when the right camera comes out on the left\n"
    "\n"
    "output:\n"
    "  -o, --output FILE    the rig file (written only when the calibration succeeds; an\n"
    "                       existing file is replaced atomically or not at all)\n"
    "  -v, --verbose        the library's log on stderr\n"
    "  -h, --help           this text\n"
    "\n"
    "A progress line and the pairs skipped go to stderr, the summary (pairs used, both initial\n"
    "estimates and their disagreement, R and t with sigmas, per-camera and epipolar RMS,\n"
    "baseline, the cameras) to stdout.\n"
    "\n"
    "exit status: 0 written from every pair; 1 written, but some pairs were skipped; 2 bad\n"
    "command line; 3 an input cannot be read or is malformed (unreadable image, cameras of\n"
    "different resolutions, a bad recording); 4 the calibration failed (too few pairs,\n"
    "near-zero baseline, left and right swapped, no convergence) or the file cannot be\n"
    "written.\n";

enum {
    OPT_TARGET = 256,
    OPT_PAIR_BY,
    OPT_TOLERANCE_MS,
    OPT_MIN_POINTS,
    OPT_MODEL,
    OPT_FIX,
    OPT_FREE,
    OPT_LEFT_CAMERA,
    OPT_RIGHT_CAMERA,
    OPT_FIX_INTRINSICS,
    OPT_PAIR_REJECTION,
    OPT_MIN_BASELINE,
    OPT_ROUNDS,
    OPT_ALLOW_SWAPPED,
    OPT_SUFFIXES,
};

static const struct option longopts[] = {
    {"target", required_argument, NULL, OPT_TARGET},
    {"pair-by", required_argument, NULL, OPT_PAIR_BY},
    {"tolerance-ms", required_argument, NULL, OPT_TOLERANCE_MS},
    {"min-points", required_argument, NULL, OPT_MIN_POINTS},
    {"model", required_argument, NULL, OPT_MODEL},
    {"fix", required_argument, NULL, OPT_FIX},
    {"free", required_argument, NULL, OPT_FREE},
    {"left-camera", required_argument, NULL, OPT_LEFT_CAMERA},
    {"right-camera", required_argument, NULL, OPT_RIGHT_CAMERA},
    {"fix-intrinsics", no_argument, NULL, OPT_FIX_INTRINSICS},
    {"pair-rejection", required_argument, NULL, OPT_PAIR_REJECTION},
    {"min-baseline", required_argument, NULL, OPT_MIN_BASELINE},
    {"rounds", required_argument, NULL, OPT_ROUNDS},
    {"allow-swapped", no_argument, NULL, OPT_ALLOW_SWAPPED},
    {"suffixes", required_argument, NULL, OPT_SUFFIXES},
    {"output", required_argument, NULL, 'o'},
    {"verbose", no_argument, NULL, 'v'},
    {"help", no_argument, NULL, 'h'},
    {NULL, 0, NULL, 0},
};

static const char *const side_name[2] = {"left", "right"};

/* One pair of photos and what was detected in them. */
typedef struct {
    char *path[2];
    char label[48]; /* "pair 3" or "sequence 41" */
    rigcal_image_t image[2];
    rigcal_calib_point_t *points[2];
    size_t n_points[2];
    char reason[2][160]; /* the detector's reason when a side is incomplete */
    int usable;          /* both sides found, ids consistent */
    int recovered;       /* made usable by the lens pass */
    char skip[200];      /* why not usable */
} pair_in_t;

typedef struct {
    pair_in_t *p;
    size_t n, cap;
} pairs_in_t;

static void pairs_free(pairs_in_t *ps)
{
    for (size_t i = 0; i < ps->n; i++)
        for (int s = 0; s < 2; s++) {
            free(ps->p[i].path[s]);
            free(ps->p[i].points[s]);
            rigcal_image_free(&ps->p[i].image[s]);
        }
    free(ps->p);
    memset(ps, 0, sizeof *ps);
}

/* Appends a pair of (copied) paths. 0, or -1 when out of memory. */
static int pairs_add(pairs_in_t *ps, const char *left, const char *right, const char *label)
{
    if (ps->n == ps->cap) {
        size_t cap = ps->cap ? 2 * ps->cap : 16;
        pair_in_t *np = realloc(ps->p, cap * sizeof *np);
        if (!np)
            return -1;
        ps->p = np;
        ps->cap = cap;
    }
    pair_in_t *p = &ps->p[ps->n];
    memset(p, 0, sizeof *p);
    p->path[0] = strdup(left);
    p->path[1] = strdup(right);
    snprintf(p->label, sizeof p->label, "%s", label);
    ps->n++;
    return p->path[0] && p->path[1] ? 0 : -1;
}

static char *join_path(const char *dir, const char *name)
{
    size_t n = strlen(dir) + strlen(name) + 2;
    char *p = malloc(n);
    if (p)
        snprintf(p, n, "%s/%s", dir, name);
    return p;
}

static int is_image_name(const char *name)
{
    static const char *const ext[] = {".png", ".pgm", ".ppm", ".pnm", ".jpg", ".jpeg"};
    const char *dot = strrchr(name, '.');
    if (!dot || name[0] == '.')
        return 0;
    for (size_t i = 0; i < sizeof ext / sizeof ext[0]; i++)
        if (!strcasecmp(dot, ext[i]))
            return 1;
    return 0;
}

static int compare_names(const void *a, const void *b)
{
    return strcmp(*(char *const *)a, *(char *const *)b);
}

/* The image files of `dir`, sorted by name. Returns 0 or a CLI exit code after printing why. */
static int list_images(char ***names, size_t *n, const char *dir)
{
    *names = NULL;
    *n = 0;
    DIR *d = opendir(dir);
    if (!d)
        return cli_error(CLI_EXIT_INPUT, CMD, "%s: %s", dir, strerror(errno));
    size_t cap = 0;
    struct dirent *e;
    int rc = 0;
    while (rc == 0 && (e = readdir(d))) {
        if (!is_image_name(e->d_name))
            continue;
        if (*n == cap) {
            cap = cap ? 2 * cap : 64;
            char **nn = realloc(*names, cap * sizeof *nn);
            if (!nn) {
                rc = cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
                break;
            }
            *names = nn;
        }
        if (!((*names)[*n] = strdup(e->d_name)))
            rc = cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
        else
            (*n)++;
    }
    closedir(d);
    if (rc == 0)
        qsort(*names, *n, sizeof **names, compare_names);
    return rc;
}

static void free_names(char **names, size_t n)
{
    for (size_t i = 0; i < n; i++)
        free(names[i]);
    free(names);
}

/* Two folders paired by sorted file name. */
static int pairs_from_folders(pairs_in_t *ps, const char *left_dir, const char *right_dir)
{
    char **names[2] = {NULL, NULL};
    size_t n[2] = {0, 0};
    int rc = list_images(&names[0], &n[0], left_dir);
    if (rc == 0)
        rc = list_images(&names[1], &n[1], right_dir);
    if (rc == 0 && (n[0] == 0 || n[1] == 0))
        rc = cli_error(CLI_EXIT_INPUT, CMD, "%s: no images (.png .pgm .ppm .jpg)",
                       n[0] == 0 ? left_dir : right_dir);
    if (rc == 0 && n[0] != n[1])
        rc = cli_error(CLI_EXIT_INPUT, CMD,
                       "%s has %zu images and %s %zu: folders are paired by sorted file name, "
                       "so they must hold the same number",
                       left_dir, n[0], right_dir, n[1]);
    for (size_t i = 0; rc == 0 && i < n[0]; i++) {
        char *l = join_path(left_dir, names[0][i]), *r = join_path(right_dir, names[1][i]);
        char label[48];
        snprintf(label, sizeof label, "pair %zu", i);
        if (!l || !r || pairs_add(ps, l, r, label))
            rc = cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
        free(l);
        free(r);
    }
    free_names(names[0], n[0]);
    free_names(names[1], n[1]);
    return rc;
}

/* Whether `name` is STEM `suffix` .EXT; `*stem_len` receives STEM's length. */
static int has_suffix(size_t *stem_len, const char *name, const char *suffix)
{
    const char *dot = strrchr(name, '.');
    size_t n = (size_t)(dot - name), k = strlen(suffix);
    if (n < k || strncmp(name + n - k, suffix, k) != 0)
        return 0;
    *stem_len = n - k;
    return 1;
}

/* One folder of both cameras' images, NAME<left>.EXT paired with NAME<right>.EXT. */
static int pairs_from_suffixes(pairs_in_t *ps, const char *dir, char suffix[2][64])
{
    char **names = NULL;
    size_t n = 0, lefts = 0, rights = 0;
    int rc = list_images(&names, &n, dir);
    for (size_t i = 0; rc == 0 && i < n; i++) {
        size_t stem = 0;
        if (has_suffix(&stem, names[i], suffix[1]))
            rights++;
        if (!has_suffix(&stem, names[i], suffix[0]))
            continue;
        lefts++;
        const char *ext = strrchr(names[i], '.');
        size_t len = stem + strlen(suffix[1]) + strlen(ext) + 1;
        char *partner = malloc(len);
        if (!partner) {
            rc = cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
            break;
        }
        snprintf(partner, len, "%.*s%s%s", (int)stem, names[i], suffix[1], ext);
        if (!bsearch(&partner, names, n, sizeof *names, compare_names)) {
            rc = cli_error(CLI_EXIT_INPUT, CMD, "%s/%s has no right image %s in the folder", dir,
                           names[i], partner);
        } else {
            char *l = join_path(dir, names[i]), *r = join_path(dir, partner);
            char label[48];
            snprintf(label, sizeof label, "pair %zu", ps->n);
            if (!l || !r || pairs_add(ps, l, r, label))
                rc = cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
            free(l);
            free(r);
        }
        free(partner);
    }
    if (rc == 0 && lefts == 0)
        rc = cli_error(CLI_EXIT_INPUT, CMD, "%s: no image named NAME%s.EXT", dir, suffix[0]);
    else if (rc == 0 && rights != lefts)
        rc = cli_error(CLI_EXIT_INPUT, CMD,
                       "%s: %zu images end in %s but %zu in %s: every right image needs its left "
                       "one",
                       dir, lefts, suffix[0], rights, suffix[1]);
    free_names(names, n);
    return rc;
}

typedef struct {
    int64_t sequence, timestamp_ns;
    char *file;
} frame_t;

typedef struct {
    frame_t *f;
    size_t n, cap;
} frames_t;

static int compare_timestamps(const void *a, const void *b)
{
    const frame_t *x = a, *y = b;
    return (x->timestamp_ns > y->timestamp_ns) - (x->timestamp_ns < y->timestamp_ns);
}

/* A recording's frames.csv: the frames of cameras 0 and 1, paired by sequence or timestamp. */
static int pairs_from_recording(pairs_in_t *ps, const char *dir, int by_timestamp,
                                int64_t tolerance_ns)
{
    char *csv = join_path(dir, "frames.csv");
    FILE *f = csv ? fopen(csv, "r") : NULL;
    if (!f) {
        int rc = cli_error(CLI_EXIT_INPUT, CMD, "%s: %s", csv ? csv : dir,
                           csv ? strerror(errno) : "out of memory");
        free(csv);
        return rc;
    }
    frames_t cam[2] = {{0}, {0}};
    char *line = NULL;
    size_t cap = 0;
    ssize_t len;
    int lineno = 0, rc = 0;
    while (rc == 0 && (len = getline(&line, &cap, f)) >= 0) {
        lineno++;
        while (len > 0 && (line[len - 1] == '\n' || line[len - 1] == '\r'))
            line[--len] = '\0';
        if (lineno == 1) {
            if (strcmp(line, "camera,sequence,timestamp_ns,file"))
                rc = cli_error(CLI_EXIT_INPUT, CMD,
                               "%s:1: header is not 'camera,sequence,timestamp_ns,file'", csv);
            continue;
        }
        if (len == 0)
            continue;
        int camera = -1, used = 0;
        int64_t seq = 0, ts = 0;
        if (sscanf(line, "%d,%" SCNd64 ",%" SCNd64 ",%n", &camera, &seq, &ts, &used) != 3 ||
            used == 0 || line[used] == '\0' || strchr(line + used, ',') ||
            strstr(line + used, "..") || line[used] == '/' || camera < 0 || camera > 15) {
            rc = cli_error(CLI_EXIT_INPUT, CMD,
                           "%s:%d: not 'camera,sequence,timestamp_ns,file' (camera 0..15, a "
                           "relative file name)",
                           csv, lineno);
            break;
        }
        if (camera > 1)
            continue; /* only cameras 0 (left) and 1 (right) make the rig */
        frames_t *fs = &cam[camera];
        if (fs->n && (seq <= fs->f[fs->n - 1].sequence || ts < fs->f[fs->n - 1].timestamp_ns)) {
            rc = cli_error(CLI_EXIT_INPUT, CMD,
                           "%s:%d: camera %d's sequence or timestamp goes back (sequence %" PRId64
                           ")",
                           csv, lineno, camera, seq);
            break;
        }
        if (fs->n == fs->cap) {
            size_t nc = fs->cap ? 2 * fs->cap : 64;
            frame_t *nf = realloc(fs->f, nc * sizeof *nf);
            if (!nf) {
                rc = cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
                break;
            }
            fs->f = nf;
            fs->cap = nc;
        }
        fs->f[fs->n] = (frame_t){seq, ts, join_path(dir, line + used)};
        if (!fs->f[fs->n++].file)
            rc = cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
    }
    free(line);
    fclose(f);
    if (rc == 0 && (cam[0].n == 0 || cam[1].n == 0))
        rc = cli_error(CLI_EXIT_INPUT, CMD, "%s: no frames of camera %d", csv,
                       cam[0].n == 0 ? 0 : 1);
    size_t unpaired[2] = {0, 0};
    if (rc == 0) {
        if (by_timestamp) {
            qsort(cam[0].f, cam[0].n, sizeof *cam[0].f, compare_timestamps);
            qsort(cam[1].f, cam[1].n, sizeof *cam[1].f, compare_timestamps);
        }
        /* Both lists ascend (sequence, or timestamp); walk them together. */
        size_t i = 0, j = 0, paired = 0;
        while (rc == 0 && i < cam[0].n && j < cam[1].n) {
            const frame_t *l = &cam[0].f[i], *r = &cam[1].f[j];
            int64_t d =
                by_timestamp ? r->timestamp_ns - l->timestamp_ns : r->sequence - l->sequence;
            int64_t tol = by_timestamp ? tolerance_ns : 0;
            if (d < -tol) {
                j++, unpaired[1]++;
            } else if (d > tol) {
                i++, unpaired[0]++;
            } else {
                char label[48];
                snprintf(label, sizeof label, "sequence %" PRId64, l->sequence);
                if (pairs_add(ps, l->file, r->file, label))
                    rc = cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
                i++, j++, paired++;
            }
        }
        unpaired[0] += cam[0].n - i;
        unpaired[1] += cam[1].n - j;
        if (rc == 0 && paired == 0)
            rc = cli_error(
                CLI_EXIT_INPUT, CMD, "%s: no frame of camera 0 has a partner in camera 1 %s", csv,
                by_timestamp ? "within the timestamp tolerance" : "with its sequence number");
        if (rc == 0 && (unpaired[0] || unpaired[1]))
            fprintf(stderr,
                    "rigcal %s: %s: %zu frames of the left camera and %zu of the right have no "
                    "partner, left out\n",
                    CMD, csv, unpaired[0], unpaired[1]);
    }
    for (int c = 0; c < 2; c++) {
        for (size_t k = 0; k < cam[c].n; k++)
            free(cam[c].f[k].file);
        free(cam[c].f);
    }
    free(csv);
    return rc;
}

/* Reads every image; all of a camera have one size, and both cameras the same. */
static int load_images(pairs_in_t *ps)
{
    for (size_t i = 0; i < ps->n; i++)
        for (int s = 0; s < 2; s++) {
            char msg[256];
            if (rigcal_imageio_read(&ps->p[i].image[s], ps->p[i].path[s], NULL, msg, sizeof msg) !=
                RIGCAL_STATUS_OK)
                return cli_error(CLI_EXIT_INPUT, CMD, "%s (%s image of %s)", msg, side_name[s],
                                 ps->p[i].label);
            const rigcal_image_t *a = &ps->p[0].image[s], *b = &ps->p[i].image[s];
            if (a->width != b->width || a->height != b->height)
                return cli_error(CLI_EXIT_INPUT, CMD,
                                 "%s is %dx%d but %s is %dx%d: one camera's images must have one "
                                 "size",
                                 ps->p[i].path[s], (int)b->width, (int)b->height, ps->p[0].path[s],
                                 (int)a->width, (int)a->height);
        }
    const rigcal_image_t *l = &ps->p[0].image[0], *r = &ps->p[0].image[1];
    if (l->width != r->width || l->height != r->height)
        return cli_error(CLI_EXIT_INPUT, CMD,
                         "the cameras have different resolutions (left %dx%d, right %dx%d): a "
                         "rig file has one image size",
                         (int)l->width, (int)l->height, (int)r->width, (int)r->height);
    return 0;
}

/* Detects both sides of every pair (only the unusable ones when `only_unusable`; with the given
 * lenses when not NULL: the detector then identifies through them) and decides which pairs are
 * usable. Returns 0 or a CLI exit code. */
static int detect_pairs(pairs_in_t *ps, rigcal_detector_t *det, const rigcal_camera_t *cams[2],
                        size_t min_points, int round, int only_unusable)
{
    const int tty = isatty(2);
    rigcal_detect_point_t *pts = NULL;
    size_t cap = 0;
    for (size_t i = 0; i < ps->n; i++) {
        pair_in_t *p = &ps->p[i];
        if (only_unusable && p->usable)
            continue;
        if (tty)
            fprintf(stderr, "\rrigcal %s: round %d: detecting pair %zu/%zu", CMD, round, i + 1,
                    ps->n);
        for (int s = 0; s < 2; s++) {
            rigcal_detect_result_t res;
            rigcal_status_t st = calib_detect_growing(&pts, &cap, &res, det, &p->image[s],
                                                      cams ? cams[s] : NULL);
            if (st == RIGCAL_STATUS_NOMEM) {
                free(pts);
                return cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
            }
            if (st != RIGCAL_STATUS_OK) {
                free(pts);
                return cli_error(CLI_EXIT_FAILURE, CMD, "%s: detection failed: %s", p->path[s],
                                 rigcal_strerror(st));
            }
            free(p->points[s]);
            p->points[s] = calloc(res.n_points ? res.n_points : 1, sizeof *p->points[s]);
            if (!p->points[s]) {
                free(pts);
                return cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
            }
            for (size_t k = 0; k < res.n_points; k++) {
                p->points[s][k].id = pts[k].id;
                memcpy(p->points[s][k].target, pts[k].target, sizeof pts[k].target);
                memcpy(p->points[s][k].uv, pts[k].centre, sizeof pts[k].centre);
            }
            p->n_points[s] = res.n_points;
            snprintf(p->reason[s], sizeof p->reason[s], "%.*s", (int)sizeof p->reason[s] - 1,
                     res.reason[0] ? res.reason : "no circle identified");
        }
        /* A view found in one camera only, or too few circles seen by both. */
        const int found[2] = {p->n_points[0] >= min_points, p->n_points[1] >= min_points};
        p->usable = 0;
        if (!found[0] && !found[1])
            snprintf(p->skip, sizeof p->skip,
                     "target not found in either image (left: %zu circles, right: %zu)",
                     p->n_points[0], p->n_points[1]);
        else if (!found[0] || !found[1])
            snprintf(p->skip, sizeof p->skip,
                     "target found in the %s image only (%s: %zu circles: %s)",
                     found[0] ? "left" : "right", found[0] ? "right" : "left",
                     p->n_points[found[0] ? 1 : 0], p->reason[found[0] ? 1 : 0]);
        else {
            /* Same target, same detector: an id means the same circle on both sides. Pairs
             * whose ids are consistent but wrong (a symmetric target identified turned in one
             * image) disagree on the relative pose and are dropped by the fit, which says so. */
            size_t common = 0;
            for (size_t a = 0; a < p->n_points[0]; a++)
                for (size_t b = 0; b < p->n_points[1]; b++)
                    common += p->points[0][a].id == p->points[1][b].id;
            if (common < 4)
                snprintf(p->skip, sizeof p->skip, "the two images share only %zu circles", common);
            else
                p->usable = 1;
        }
        p->recovered |= only_unusable && p->usable;
    }
    if (tty)
        fputc('\n', stderr);
    free(pts);
    return 0;
}

static size_t count_usable(const pairs_in_t *ps)
{
    size_t n = 0;
    for (size_t i = 0; i < ps->n; i++)
        n += ps->p[i].usable != 0;
    return n;
}

/* The lens pass, when some pairs are not usable: each camera calibrated alone from every view
 * it identified (a pair seen by one camera only counts for that camera; a camera given by file
 * is taken as it is), then the unusable pairs detected again through those lenses, which
 * identifies views the distortion hid (a lattice grown in the image bends with the lens).
 * Returns 0 (also when a camera cannot be calibrated: then nothing is redone) or a CLI exit
 * code. */
static int lens_pass(pairs_in_t *ps, rigcal_detector_t *det, const rigcal_stereo_params_t *prm,
                     size_t min_points)
{
    const size_t before = count_usable(ps);
    if (before == ps->n)
        return 0;
    rigcal_camera_t cams[2];
    const rigcal_camera_t *given[2] = {prm->left_camera, prm->right_camera};
    rigcal_calib_view_t *views = calloc(ps->n, sizeof *views);
    if (!views)
        return cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
    for (int s = 0; s < 2; s++) {
        if (given[s]) {
            cams[s] = *given[s];
            continue;
        }
        size_t nv = 0;
        for (size_t i = 0; i < ps->n; i++)
            if (ps->p[i].n_points[s] >= min_points)
                views[nv++] = (rigcal_calib_view_t){ps->p[i].points[s], ps->p[i].n_points[s],
                                                    ps->p[i].image[s].width,
                                                    ps->p[i].image[s].height};
        rigcal_calib_result_t cr;
        rigcal_status_t st =
            rigcal_calibrate(&cr, NULL, NULL, 0, NULL, s ? &prm->right : &prm->left, views, nv);
        if (st != RIGCAL_STATUS_OK) {
            fprintf(stderr, "rigcal %s: the %s camera alone from its %zu views: %s; no lens pass\n",
                    CMD, s ? "right" : "left", nv, cr.message);
            free(views);
            return 0;
        }
        fprintf(stderr, "rigcal %s: the %s camera alone from its %zu views: rms %.4f px\n", CMD,
                s ? "right" : "left", nv, cr.rms_px);
        cams[s] = cr.camera;
    }
    free(views);
    const rigcal_camera_t *cp[2] = {&cams[0], &cams[1]};
    int rc = detect_pairs(ps, det, cp, min_points, 0, 1);
    if (rc)
        return rc;
    fprintf(stderr, "rigcal %s: lens pass: %zu of %zu unusable pairs recovered through the lenses",
            CMD, count_usable(ps) - before, ps->n - before);
    const char *sep = ": ";
    for (size_t i = 0; i < ps->n; i++)
        if (ps->p[i].usable && ps->p[i].recovered) {
            fprintf(stderr, "%s%s", sep, ps->p[i].label);
            sep = ", ";
        }
    fputc('\n', stderr);
    return 0;
}

typedef struct {
    rigcal_stereo_result_t res;
    rigcal_stereo_pair_result_t *pr; /* one per usable pair */
    size_t *index;                   /* pair index of each */
    size_t n;
} fit_t;

static void fit_free(fit_t *f)
{
    free(f->pr);
    free(f->index);
    memset(f, 0, sizeof *f);
}

static rigcal_status_t fit_pairs(fit_t *fit, const pairs_in_t *ps,
                                 const rigcal_stereo_params_t *prm)
{
    memset(fit, 0, sizeof *fit);
    size_t n = 0;
    for (size_t i = 0; i < ps->n; i++)
        n += ps->p[i].usable != 0;
    rigcal_stereo_pair_t *sp = calloc(n ? n : 1, sizeof *sp);
    fit->pr = calloc(n ? n : 1, sizeof *fit->pr);
    fit->index = calloc(n ? n : 1, sizeof *fit->index);
    if (!sp || !fit->pr || !fit->index) {
        free(sp);
        snprintf(fit->res.message, sizeof fit->res.message, "out of memory");
        return RIGCAL_STATUS_NOMEM;
    }
    for (size_t i = 0; i < ps->n; i++) {
        const pair_in_t *p = &ps->p[i];
        if (!p->usable)
            continue;
        for (int s = 0; s < 2; s++) {
            rigcal_calib_view_t *v = s ? &sp[fit->n].right : &sp[fit->n].left;
            *v = (rigcal_calib_view_t){p->points[s], p->n_points[s], p->image[s].width,
                                       p->image[s].height};
        }
        fit->index[fit->n++] = i;
    }
    rigcal_status_t st = rigcal_stereo_calibrate(&fit->res, fit->pr, prm, sp, fit->n);
    free(sp);
    return st;
}

static double deg(double rad)
{
    return rad * 180 / PI;
}

static void print_pose(const char *what, const double rt[6], int ok)
{
    if (!ok) {
        printf("  %-22s (could not be formed)\n", what);
        return;
    }
    printf("  %-22s %11.6f %11.6f %11.6f  %10.4f %10.4f %10.4f\n", what, deg(rt[0]), deg(rt[1]),
           deg(rt[2]), rt[3], rt[4], rt[5]);
}

static void print_camera(const char *side, const rigcal_camera_t *c, const double *sigma,
                         uint32_t fixed)
{
    double prm[RIGCAL_CAMERA_MAX_PARAMS];
    size_t n = 0;
    rigcal_camera_get_params(prm, RIGCAL_CAMERA_MAX_PARAMS, &n, c);
    printf("%s camera: %s %dx%d\n", side, rigcal_model_name(c->model), (int)c->width,
           (int)c->height);
    for (size_t i = 0; i < n; i++) {
        if (fixed & (1u << i))
            printf("  %-6s %16.8g %12s\n", rigcal_calib_param_name((int)i), prm[i], "fixed");
        else
            printf("  %-6s %16.8g %12.4g\n", rigcal_calib_param_name((int)i), prm[i], sigma[i]);
    }
}

static void print_summary(const fit_t *fit, const pairs_in_t *ps, uint32_t fixed_left,
                          uint32_t fixed_right)
{
    const rigcal_stereo_result_t *r = &fit->res;
    const double *t = r->rt_right_left + 3;
    printf("rig: %zu pairs given, %zu with the target in both images, %zu used; rms %.4f px "
           "(left %.4f, right %.4f), epipolar rms %.4f px, %zu outliers\n",
           ps->n, fit->n, r->n_pairs_used, r->rms_px, r->rms_left_px, r->rms_right_px,
           r->epipolar_rms_px, r->n_outliers);
    printf("relative pose rt_right_left     rx deg      ry deg      rz deg       tx mm      "
           "ty mm      tz mm\n");
    print_pose("from target poses", r->rt_from_poses, r->from_poses_ok);
    print_pose("from essential matrix", r->rt_from_essential, r->from_essential_ok);
    print_pose("joint fit", r->rt_right_left, 1);
    const double *s = r->sigma_rt_right_left;
    printf("  %-22s %11.6f %11.6f %11.6f  %10.4f %10.4f %10.4f\n", "sigma", deg(s[0]), deg(s[1]),
           deg(s[2]), s[3], s[4], s[5]);
    if (r->from_poses_ok && r->from_essential_ok)
        printf("initial estimates disagree by %.4f deg and %.4f mm\n", r->initial_disagreement_deg,
               r->initial_disagreement_mm);
    printf("baseline %.4f mm; rotation sigma %.6f deg (worst axis), translation sigma %.4f mm\n",
           sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]), r->sigma_rotation_deg,
           r->sigma_translation_mm);
    print_camera("left", &r->left, r->sigma_left, fixed_left);
    print_camera("right", &r->right, r->sigma_right, fixed_right);
    printf("%-14s %-28s %6s %6s %6s %8s %8s %8s  %s\n", "pair", "left image", "left", "right",
           "common", "rms L", "rms R", "epi px", "status");
    size_t k = 0;
    for (size_t i = 0; i < ps->n; i++) {
        const pair_in_t *p = &ps->p[i];
        const char *name = strrchr(p->path[0], '/') ? strrchr(p->path[0], '/') + 1 : p->path[0];
        if (k >= fit->n || fit->index[k] != i) {
            printf("%-14s %-28.28s %6zu %6zu %6s %8s %8s %8s  skipped: %s\n", p->label, name,
                   p->n_points[0], p->n_points[1], "-", "-", "-", "-",
                   p->usable ? "not in the round kept" : p->skip);
            continue;
        }
        const rigcal_stereo_pair_result_t *q = &fit->pr[k++];
        printf("%-14s %-28.28s %6zu %6zu %6zu %8.4f %8.4f %8.4f  %s%s\n", p->label, name, q->n_left,
               q->n_right, q->n_common, q->rms_left_px, q->rms_right_px, q->epipolar_rms_px,
               q->used ? "used" : "dropped: ", q->used ? "" : q->reason);
    }
    printf("time: %.1f ms (joint fit %.1f)\n", r->total_ms, r->joint_ms);
}

static int load_camera(rigcal_camera_t *cam, const char *path)
{
    rigcal_file_error_t err;
    if (rigcal_camera_file_load(cam, NULL, &err, path) != RIGCAL_STATUS_OK)
        return cli_error(CLI_EXIT_INPUT, CMD, "%s", err.message);
    return 0;
}

static int run(int argc, char **argv)
{
    const char *target_spec = NULL, *output = NULL, *cam_path[2] = {NULL, NULL};
    int min_points = 0, rounds = 3, verbose = 0, by_timestamp = 0, allow_swapped = 0;
    int fix_intrinsics = 0;
    double tolerance_ms = 1;
    char suffix[2][64] = {"", ""}; /* --suffixes */
    uint32_t fix = 0, free_mask = 0;
    rigcal_stereo_params_t prm;
    rigcal_stereo_params_init(&prm);
    rigcal_model_t model = prm.left.model;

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
        case OPT_PAIR_BY:
            if (!strcmp(optarg, "timestamp"))
                by_timestamp = 1;
            else if (strcmp(optarg, "sequence"))
                return cli_error(CLI_EXIT_USAGE, CMD,
                                 "--pair-by: '%s' is neither sequence nor timestamp", optarg);
            break;
        case OPT_TOLERANCE_MS:
            bad = cli_parse_double(&tolerance_ms, CMD, "--tolerance-ms", optarg);
            if (!bad && !(tolerance_ms >= 0))
                return cli_error(CLI_EXIT_USAGE, CMD, "--tolerance-ms must not be negative");
            break;
        case OPT_MIN_POINTS:
            bad = cli_parse_int(&min_points, CMD, "--min-points", optarg, 4, 1000000);
            break;
        case OPT_MODEL:
            if (rigcal_model_from_name(&model, optarg) != RIGCAL_STATUS_OK)
                return cli_error(CLI_EXIT_USAGE, CMD,
                                 "--model: unknown model '%s' (pinhole, brown5, rational8)",
                                 optarg);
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
        case OPT_LEFT_CAMERA:
            cam_path[0] = optarg;
            break;
        case OPT_RIGHT_CAMERA:
            cam_path[1] = optarg;
            break;
        case OPT_FIX_INTRINSICS:
            fix_intrinsics = 1;
            break;
        case OPT_PAIR_REJECTION:
            bad = cli_parse_double(&prm.pair_rejection_deg, CMD, "--pair-rejection", optarg);
            if (!bad && !(prm.pair_rejection_deg > 0))
                return cli_error(CLI_EXIT_USAGE, CMD, "--pair-rejection must be positive");
            break;
        case OPT_MIN_BASELINE:
            bad = cli_parse_double(&prm.min_baseline_mm, CMD, "--min-baseline", optarg);
            if (!bad && !(prm.min_baseline_mm >= 0))
                return cli_error(CLI_EXIT_USAGE, CMD, "--min-baseline must not be negative");
            break;
        case OPT_ROUNDS:
            bad = cli_parse_int(&rounds, CMD, "--rounds", optarg, 0, 20);
            break;
        case OPT_ALLOW_SWAPPED:
            allow_swapped = 1;
            break;
        case OPT_SUFFIXES: {
            const char *comma = strchr(optarg, ',');
            size_t nl = comma ? (size_t)(comma - optarg) : 0, nr = comma ? strlen(comma + 1) : 0;
            if (!comma || nl == 0 || nr == 0 || nl >= sizeof suffix[0] ||
                nr >= sizeof suffix[1] || strchr(comma + 1, ',') ||
                (nl == nr && !strncmp(optarg, comma + 1, nl)))
                return cli_error(CLI_EXIT_USAGE, CMD,
                                 "--suffixes: '%s' is not LEFT,RIGHT (two different non-empty "
                                 "suffixes, e.g. _0,_1)",
                                 optarg);
            snprintf(suffix[0], sizeof suffix[0], "%.*s", (int)nl, optarg);
            snprintf(suffix[1], sizeof suffix[1], "%s", comma + 1);
            break;
        }
        default:
            return CLI_EXIT_USAGE;
        }
        if (bad)
            return CLI_EXIT_USAGE;
    }
    if (!target_spec)
        return cli_error(CLI_EXIT_USAGE, CMD, "--target is required (see 'rigcal %s --help')", CMD);
    if (!output)
        return cli_error(CLI_EXIT_USAGE, CMD, "-o RIG.yaml is required");
    const int n_args = argc - optind;
    if (suffix[0][0] && n_args != 1)
        return cli_error(CLI_EXIT_USAGE, CMD, "--suffixes takes one folder, not %d", n_args);
    if (n_args < 1 || n_args > 2)
        return cli_error(CLI_EXIT_USAGE, CMD,
                         "give LEFT_DIR RIGHT_DIR or one RECORDING_DIR (see 'rigcal %s --help')",
                         CMD);
    if (fix_intrinsics && (!cam_path[0] || !cam_path[1]))
        return cli_error(CLI_EXIT_USAGE, CMD,
                         "--fix-intrinsics needs both --left-camera and --right-camera");

    rigcal_camera_t known[2];
    for (int s = 0; s < 2; s++)
        if (cam_path[s] && load_camera(&known[s], cam_path[s]))
            return CLI_EXIT_INPUT;
    for (int s = 0; s < 2; s++) {
        rigcal_calib_params_t *cp = s ? &prm.right : &prm.left;
        cp->model = cam_path[s] ? known[s].model : model;
        cp->fixed = (cp->fixed | fix) & ~free_mask;
        if (verbose)
            cp->log = (rigcal_log_t){cli_log_stderr, NULL, RIGCAL_LOG_INFO};
    }
    prm.left_camera = cam_path[0] ? &known[0] : NULL;
    prm.right_camera = cam_path[1] ? &known[1] : NULL;
    prm.fix_intrinsics = fix_intrinsics;
    if (verbose)
        prm.log = (rigcal_log_t){cli_log_stderr, NULL, RIGCAL_LOG_DEBUG};

    rigcal_target_t *target = NULL;
    int rc = cli_load_target(&target, CMD, target_spec);
    if (rc != CLI_EXIT_OK)
        return rc;
    if (min_points == 0) {
        size_t n_circles = 0;
        rigcal_target_circles(target, &n_circles);
        min_points = n_circles < 6 ? (int)n_circles : 6;
    }
    pairs_in_t ps = {0};
    rigcal_detector_t *det = NULL;
    fit_t fit = {0};
    const char *source = argv[optind];
    if (suffix[0][0])
        rc = pairs_from_suffixes(&ps, argv[optind], suffix);
    else if (n_args == 2)
        rc = pairs_from_folders(&ps, argv[optind], argv[optind + 1]);
    else
        rc = pairs_from_recording(&ps, argv[optind], by_timestamp,
                                  (int64_t)llround(tolerance_ms * 1e6));
    if (rc == 0)
        rc = load_images(&ps);
    if (rc)
        goto done;
    rigcal_detect_params_t dp;
    rigcal_detect_params_init(&dp);
    if (verbose)
        dp.log = (rigcal_log_t){cli_log_stderr, NULL, RIGCAL_LOG_INFO};
    if (rigcal_detector_create(&det, target, &dp) != RIGCAL_STATUS_OK) {
        rc = cli_error(CLI_EXIT_FAILURE, CMD, "cannot create the detector");
        goto done;
    }
    const rigcal_camera_t *given[2] = {prm.left_camera, prm.right_camera};
    rc = detect_pairs(&ps, det, prm.left_camera && prm.right_camera ? given : NULL,
                      (size_t)min_points, 0, 0);
    if (rc == 0 && !fix_intrinsics)
        rc = lens_pass(&ps, det, &prm, (size_t)min_points);
    if (rc)
        goto done;
    size_t skipped = 0;
    for (size_t i = 0; i < ps.n; i++)
        if (!ps.p[i].usable) {
            fprintf(stderr, "rigcal %s: %s (%s): %s, skipped\n", CMD, ps.p[i].label,
                    ps.p[i].path[0], ps.p[i].skip);
            skipped++;
        }
    fprintf(stderr, "rigcal %s: fitting %s to %zu pairs\n", CMD, rigcal_model_name(model),
            ps.n - skipped);
    rigcal_status_t st = fit_pairs(&fit, &ps, &prm);
    /* Re-detect with the fitted lenses (identification through them, true centres corrected in
     * undistorted coordinates) and refit from them, until no pair is added and the RMS changes
     * by less than 0.1 %; a round that fails keeps the previous one. */
    for (int round = 1; st == RIGCAL_STATUS_OK && round <= rounds && !fix_intrinsics; round++) {
        rigcal_camera_t cams[2] = {fit.res.left, fit.res.right};
        const rigcal_camera_t *cp[2] = {&cams[0], &cams[1]};
        const size_t usable_before = fit.n;
        /* The detections are replaced in place; the fit kept says which pairs it used. */
        if (detect_pairs(&ps, det, cp, (size_t)min_points, round, 0))
            break;
        rigcal_stereo_params_t p2 = prm;
        p2.left_camera = &cams[0];
        p2.right_camera = &cams[1];
        fit_t next;
        rigcal_status_t s2 = fit_pairs(&next, &ps, &p2);
        if (s2 != RIGCAL_STATUS_OK) {
            fprintf(stderr, "rigcal %s: round %d: %s; keeping round %d\n", CMD, round,
                    next.res.message, round - 1);
            fit_free(&next);
            break;
        }
        fprintf(stderr, "rigcal %s: round %d: %zu pairs (was %zu), rms %.4f px (was %.4f)\n", CMD,
                round, next.n, usable_before, next.res.rms_px, fit.res.rms_px);
        const int settled = next.n == usable_before &&
                            fabs(next.res.rms_px - fit.res.rms_px) < 1e-3 * (fit.res.rms_px + 1e-3);
        fit_free(&fit);
        fit = next;
        if (settled)
            break;
    }
    if (st != RIGCAL_STATUS_OK) {
        rc = cli_error(CLI_EXIT_FAILURE, CMD, "%s: %s", rigcal_status_name(st), fit.res.message);
        goto done;
    }
    print_summary(&fit, &ps, prm.left.fixed, prm.right.fixed);
    if (fit.res.swapped_suspect && !allow_swapped) {
        rc = cli_error(CLI_EXIT_FAILURE, CMD,
                       "the right camera came out %.1f mm to the LEFT of the left camera (t_x > "
                       "0): the left and right inputs are probably swapped; nothing written "
                       "(--allow-swapped writes it anyway)",
                       fit.res.rt_right_left[3]);
        goto done;
    }

    rigcal_rig_t rig;
    memset(&rig, 0, sizeof rig);
    rig.left = fit.res.left;
    rig.right = fit.res.right;
    memcpy(rig.rt_right_left, fit.res.rt_right_left, sizeof rig.rt_right_left);
    rig.rms_px = fit.res.rms_px;
    st = rigcal_rig_derive(&rig);
    if (st != RIGCAL_STATUS_OK) {
        rc = cli_error(CLI_EXIT_FAILURE, CMD, "cannot derive E, F and the rectification: %s",
                       rigcal_strerror(st));
        goto done;
    }
    rigcal_rig_info_t info;
    rigcal_rig_info_init(&info);
    memcpy(info.sigma_left, fit.res.sigma_left, sizeof info.sigma_left);
    memcpy(info.sigma_right, fit.res.sigma_right, sizeof info.sigma_right);
    memcpy(info.sigma_rt_right_left, fit.res.sigma_rt_right_left, sizeof info.sigma_rt_right_left);
    info.rms_left_px = fit.res.rms_left_px;
    info.rms_right_px = fit.res.rms_right_px;
    info.epipolar_rms_px = fit.res.epipolar_rms_px;
    info.n_pairs = (int32_t)fit.res.n_pairs_used;
    snprintf(info.source, sizeof info.source,
             "rigcal stereo: target %s, %zu of %zu pairs from %s%s%s", rigcal_target_name(target),
             fit.res.n_pairs_used, ps.n, source, n_args == 2 ? " and " : "",
             n_args == 2 ? argv[optind + 1] : "");
    rigcal_file_error_t ferr;
    if (rigcal_rig_save(&ferr, output, &rig, &info) != RIGCAL_STATUS_OK) {
        rc = cli_error(CLI_EXIT_FAILURE, CMD, "%s: %s", output, ferr.message);
        goto done;
    }
    fprintf(stderr, "rigcal %s: wrote %s\n", CMD, output);
    rc = fit.n < ps.n || fit.res.n_pairs_used < fit.n ? CLI_EXIT_PARTIAL : CLI_EXIT_OK;
done:
    fit_free(&fit);
    pairs_free(&ps);
    rigcal_detector_destroy(det);
    rigcal_target_destroy(target);
    return rc;
}

const cli_command_t cli_cmd_stereo = {
    .name = "stereo",
    .summary = "calibrate a stereo rig from pairs of images or a recording to a rig file",
    .help = help,
    .run = run,
};
