/* SPDX-License-Identifier: MIT */
/* The full detector on the real photos of shared/real: found counts, reasons, hand-label errors. */
#include <dirent.h>
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include <cmocka.h>

#include "imageio.h"
#include "rigcal/detect.h"
#include "rigcal/image.h"
#include "rigcal/target.h"

#define MAX_IMAGES 64
#define MAX_LABELS 512

/* Hand labels: none; circle centres (compared with `centre`); ellipse centres, the first two
 * numbers of each line of NAME_ellipse.txt (compared with `ellipse`, as they are no true
 * centres). */
enum { LAB_NONE, LAB_CENTRES, LAB_ELLIPSES };

typedef struct {
    const char *dir;    /* under RIGCAL_SHARED_REAL */
    const char *prefix; /* only images whose name starts with this (NULL: all) */
    const char *spec;   /* rigcal_target_from_spec; "@NAME": tests/targets/NAME */
    int labels;
    const char *label_dir; /* label files' folder relative to `dir` (NULL: beside the images) */
    /* Images in the set, and how many must be found: -1 when not every image shows the whole
     * target (partial views: found counts are reported, not required). Set from the measured
     * figures after the misses were looked at (see the comment at each set). */
    int images;
    int expect_found;
    /* Images in which some circles must be identified (found or partial); -1: not required */
    int expect_identified;
} rset_t;

static const rset_t sets[] = {
    /* OpenCV's own symmetric 7x7 photos: the whole grid in all 14 (checked by eye, also the
     * former misses circles2, 7, 10 and 11), all 14 found, measured. Labels checked in all 14:
     * each centre within 2.1 px of the mean of its 4 lattice neighbours (spacings 17-77 px;
     * the worst, 2.03 px, in circles7, strongly distorted), so no circle is a cell off; circles2
     * (grey-filled circles with dark outlines, speckled and broken by the threshold) by eye too.
     * Radius / pitch 0.25, measured: blob radius over nearest-neighbour distance is 0.25
     * head-on (circles1, circles12) */
    {"opencv_testdata_circles_acircles/circles", NULL, "grid:7x7:1:0.25", LAB_NONE, NULL, 14, 14,
     -1},
    /* acircles1-3: OpenCV's perf-test size (7,13), the whole target in all three (checked by
     * eye); 4-9 show a smaller target of undocumented size, not this one: 3 found, exactly */
    {"opencv_testdata_circles_acircles/asymmetric_circles", "acircles", "agrid:13x7:1:0.3",
     LAB_NONE, NULL, 9, 3, -1},
    /* all found: every image shows the whole target */
    {"boofcv_sony_hx5v_circle_regular", NULL, "grid:8x10:25:7.5", LAB_NONE, NULL, 6, 6, -1},
    {"boofcv_sony_hx5v_circle_asym", NULL, "agrid:5x4:30:10", LAB_CENTRES, "labels_validationboof",
     9, 9, -1},
    /* All 7 show the whole 24x28 lattice (checked by eye; each has all 336 circles in view, the
     * nearest to the border those of image02's first column, x ~ 15 px): all found. */
    {"boofcv_sony_hx5v_circle_hexagonal", NULL, "hex:24x28:1.2:0.5", LAB_NONE, NULL, 7, 7, -1},
    /* the whole target in all 4 (the miss, image04, checked by eye) */
    {"validationboof_circle_detection_labeled/asym_distant", NULL, "agrid:5x4:30:10", LAB_CENTRES,
     NULL, 4, 4, -1},
    /* Close-ups; all 6 show the whole target (checked by eye), all 6 found, measured. image04's
     * upper right circle, at (1724, 452) px, was lost (a lattice of 19, position ambiguous): glare
     * bit its threshold component, whose moment ellipse lay 8 px off the outline, beyond the edge
     * rays' +-4.5 px; the rays are cast again from the ellipse the found edges fit. image01's
     * right circle of the second row, at (2538, 1076) px, whose specular glare bites its threshold
     * component (fill 0.82 < min_fill 0.85), is found since the convex-hull retry of broken
     * outlines and the crowded-ray fallback for blobs over 10 px came together (not told apart).
     * The hand labels are clicks off by up to 26 px on these r ~150 px circles (image01's circle
     * 18: our centre at the middle of the ellipse by eye, the label 24 px right of it), so the RMS
     * is mostly theirs */
    {"validationboof_circle_detection_labeled/asym_large", NULL, "agrid:5x4:30:10", LAB_CENTRES,
     NULL, 6, 6, -1},
    /* all found */
    {"validationboof_circle_detection_labeled/regular_distant", NULL, "grid:4x3:60:20",
     LAB_ELLIPSES, NULL, 5, 5, -1},
    /* A circular fisheye (about 180 degrees in 320x360): all 5 show the whole grid (checked by
     * eye; all 12 circles are fitted as blobs in each). The first lattice pass, predicting each
     * cell from its neighbours (affine / homography), fails on all 5: the fisheye's compression
     * towards the rim breaks those predictions on this small grid (image00's outer column: size
     * 0.68-0.80 of the predicted, tolerance 0.18; anisotropy 1.4-1.6, tolerance 1.3). The
     * relaxed pass for one-kind targets (loose shapes, half-spacing position tolerance, then
     * one homography and one radial term fitted to all 12 ellipse centres for their image
     * residuals) finds all 5, by convention. image02's lattice stops at 11 of 12 (its corner
     * cell predicted by its neighbours 10 px off, its blob 2.5 times as anisotropic as
     * predicted) and is completed from the lens model fitted to the 11 (1.9 px off, tolerance
     * 4.5 px). image04's worst circle is at 0.81 of its tolerance (1.76 px at 2.18; 2.24 px at
     * 2.08 when the model was fitted algebraically in undistorted coordinates). Measured
     * against the labels moved by (-0.5, -0.5) px: RMS 0.201 px, max 0.361 px over 60 points
     * (0.218 and 0.427 px before the edge strips' model weights and sectors).
     * To calibrate, a user must still give the lens (--camera), and rigcal's models (pinhole,
     * brown5, rational8) cannot describe this lens: it needs a fisheye model. */
    {"validationboof_circle_detection_labeled/regular_fisheye", NULL, "grid:4x3:60:20",
     LAB_ELLIPSES, NULL, 5, 5, -1},
    /* All 7 show the whole grid (checked by eye: 01, 02, 03, 07 close-ups with r ~ 150-350 px
     * circles, 04, 05, 06 distant): all 7 found, measured. The former misses, each a lattice one
     * or two circles short and so position ambiguous: image01 (10 of 12) and image07 (11 of 12),
     * where glare on the glossy ink at a circle's outline bit its threshold component and moved
     * its moment ellipse 5-18 px off the outline, beyond the edge rays' +-4.5 px (image01's upper
     * circles, fill 0.76 and 0.83, were already found through the convex-hull retry): the rays
     * are cast again from the ellipse the found edges fit. image03 (11 of 12): its largest
     * circle, semi-axes 364 x 293 px, was split inside by the threshold, whose contrast
     * neighbourhood reached 256 px; it now reaches max_radius_px, automatic from
     * the image size (378 px here). */
    {"validationboof_circle_detection_labeled/regular_large", NULL, "grid:4x3:60:20", LAB_ELLIPSES,
     NULL, 7, 7, -1},
    /* 2.png has the origin dot on the image border (a partial view): no count required */
    {"rct_modified_circlegrid_10x10/images", NULL, "@rosi_modified_circlegrid_10x10.txt", LAB_NONE,
     NULL, 15, -1, -1},
    /* The plate is larger than the view and continues beyond the 10 x 8 sub-grid on all sides:
     * every view is identified through its donuts. 15 show the whole sub-grid; in the other 13
     * the circles not identified are all cut by the image border (their predicted centres lie
     * within 46 px of it, at a dot radius of about 48 px). */
    {"dice_stereo_donutdots_3p5mm", NULL, "@dice_donutdots_3p5mm.txt", LAB_NONE, NULL, 28, 15, 28},
};

static int has_image_ext(const char *name)
{
    const char *dot = strrchr(name, '.');
    return dot && (strcmp(dot, ".jpg") == 0 || strcmp(dot, ".jpeg") == 0 ||
                   strcmp(dot, ".png") == 0 || strcmp(dot, ".pgm") == 0);
}

static int cmp_str(const void *a, const void *b)
{
    return strcmp(*(const char *const *)a, *(const char *const *)b);
}

/* The set's image file names, sorted; returns their count. */
static size_t list_images(char **names, const char *dir, const char *prefix)
{
    DIR *d = opendir(dir);
    assert_non_null(d);
    size_t n = 0;
    struct dirent *e;
    while ((e = readdir(d)) != NULL) {
        if (!has_image_ext(e->d_name) || (prefix && strncmp(e->d_name, prefix, strlen(prefix))))
            continue;
        assert_true(n < MAX_IMAGES);
        names[n] = strdup(e->d_name);
        assert_non_null(names[n]);
        n++;
    }
    closedir(d);
    qsort(names, n, sizeof *names, cmp_str);
    return n;
}

/* Reads the label file of `image` (NAME.txt or NAME_ellipse.txt): x y per line, '#' comments.
 * Returns the number of points, 0 when there is no file. */
static size_t read_labels(double (*xy)[2], const char *dir, const char *image, int kind)
{
    char stem[256], path[1300];
    snprintf(stem, sizeof stem, "%s", image);
    char *dot = strrchr(stem, '.');
    if (dot)
        *dot = '\0';
    snprintf(path, sizeof path, "%s/%s%s.txt", dir, stem, kind == LAB_ELLIPSES ? "_ellipse" : "");
    FILE *f = fopen(path, "r");
    if (!f)
        return 0;
    char line[512];
    size_t n = 0;
    while (fgets(line, sizeof line, f) && n < MAX_LABELS) {
        if (line[0] == '#')
            continue;
        if (sscanf(line, "%lf %lf", &xy[n][0], &xy[n][1]) == 2)
            n++;
    }
    fclose(f);
    return n;
}

/* The identification hook: rigcal_identify, keeping its result (the detector's result does not
 * carry orientation_by_convention). */
typedef struct {
    rigcal_identify_result_t last;
} hook_t;

static rigcal_status_t identify_hook(void *user, int32_t *blob_of_circle, size_t capacity,
                                     rigcal_identify_result_t *result, const rigcal_blob_t *blobs,
                                     size_t n_blobs, const rigcal_target_t *target,
                                     const rigcal_identify_params_t *params)
{
    hook_t *h = user;
    rigcal_status_t st =
        rigcal_identify(blob_of_circle, capacity, result, blobs, n_blobs, target, params);
    h->last = *result;
    return st;
}

typedef struct {
    size_t images, found, partial, not_found, by_convention, failed_read;
    size_t labelled_points, mislabels;
    double err2, err_max;
    double bias[2];             /* sum of point minus label, px */
    double err2_half, max_half; /* against the labels moved by -1/2 px on both axes */
} rstats_t;

/* Compares the identified points with the image's hand labels, matched by nearest neighbour
 * (the labels' order is BoofCV's). A point whose nearest label is farther than a quarter of that
 * label's own nearest-neighbour distance, or a label claimed by two points, is a mislabel (the
 * point is not the circle a label marks). `perm` (nc entries) receives the label index of each
 * circle, -1 where not identified. */
static void check_labels(rstats_t *rs, int32_t *perm, const rigcal_detect_point_t *pts, size_t n,
                         size_t nc, const double (*lab)[2], size_t nl, int kind)
{
    int used[MAX_LABELS] = {0};
    for (size_t k = 0; k < nc; k++)
        perm[k] = -1;
    for (size_t q = 0; q < n; q++) {
        const double *p = kind == LAB_ELLIPSES ? pts[q].ellipse : pts[q].centre;
        size_t best = 0;
        double bd = INFINITY;
        for (size_t j = 0; j < nl; j++) {
            double d = hypot(lab[j][0] - p[0], lab[j][1] - p[1]);
            if (d < bd) {
                bd = d;
                best = j;
            }
        }
        double sp = INFINITY;
        for (size_t j = 0; j < nl; j++)
            if (j != best)
                sp = fmin(sp, hypot(lab[j][0] - lab[best][0], lab[j][1] - lab[best][1]));
        if (!(bd <= 0.25 * sp) || used[best]) {
            rs->mislabels++;
            printf("      MISLABEL: circle %d at (%.1f, %.1f) is %.1f px from the nearest label\n",
                   pts[q].id, p[0], p[1], bd);
            continue;
        }
        used[best] = 1;
        perm[pts[q].id] = (int32_t)best;
        rs->labelled_points++;
        rs->err2 += bd * bd;
        rs->bias[0] += p[0] - lab[best][0];
        rs->bias[1] += p[1] - lab[best][1];
        const double dh = hypot(p[0] - (lab[best][0] - 0.5), p[1] - (lab[best][1] - 0.5));
        rs->err2_half += dh * dh;
        rs->max_half = fmax(rs->max_half, dh);
        rs->err_max = fmax(rs->err_max, bd);
    }
}

static void run_set(const rset_t *set)
{
    char dir[1024], ldir[1024], tpath[1024];
    snprintf(dir, sizeof dir, "%s/%s", RIGCAL_SHARED_REAL, set->dir);
    snprintf(ldir, sizeof ldir, "%s/%s%s%s", RIGCAL_SHARED_REAL, set->dir,
             set->label_dir ? "/" : "", set->label_dir ? set->label_dir : "");
    const char *spec = set->spec;
    if (spec[0] == '@') {
        snprintf(tpath, sizeof tpath, "%s/../targets/%s", RIGCAL_TESTS_UNIT, spec + 1);
        spec = tpath;
    }
    rigcal_target_t *target = NULL;
    rigcal_target_error_t terr;
    assert_int_equal(rigcal_target_from_spec(&target, &terr, spec), RIGCAL_STATUS_OK);
    size_t nc = 0;
    rigcal_target_circles(target, &nc);
    hook_t hook;
    memset(&hook, 0, sizeof hook);
    rigcal_detect_params_t params;
    rigcal_detect_params_init(&params);
    params.identify_fn = identify_hook;
    params.identify_user = &hook;
    rigcal_detector_t *det = NULL;
    assert_int_equal(rigcal_detector_create(&det, target, &params), RIGCAL_STATUS_OK);
    rigcal_detect_point_t *pts = calloc(nc, sizeof *pts);
    int32_t *perm = malloc(nc * sizeof *perm), *perm0 = malloc(nc * sizeof *perm0);
    assert_non_null(pts);
    assert_non_null(perm);
    assert_non_null(perm0);
    int have_perm0 = 0;
    rigcal_target_info_t info;
    assert_int_equal(rigcal_target_get_info(&info, target), RIGCAL_STATUS_OK);
    /* BoofCV lists an asymmetric grid's points in one fixed order: the same circle should get
     * the same label index in every view (a symmetric one's order is defined up to symmetry) */
    int ordered = set->labels == LAB_CENTRES && info.layout == RIGCAL_TARGET_ASYMMETRIC;

    char *names[MAX_IMAGES];
    size_t ni = list_images(names, dir, set->prefix);
    rstats_t rs;
    memset(&rs, 0, sizeof rs);
    printf("%s (%s, %zu circles)\n", set->dir, set->spec, nc);
    for (size_t i = 0; i < ni; i++) {
        char path[2048], msg[256];
        snprintf(path, sizeof path, "%s/%s", dir, names[i]);
        rigcal_image_t img;
        rigcal_status_t st = rigcal_imageio_read(&img, path, NULL, msg, sizeof msg);
        rs.images++;
        if (st != RIGCAL_STATUS_OK) {
            printf("    %-16s cannot read: %s\n", names[i], msg);
            rs.failed_read++;
            continue;
        }
        rigcal_detect_result_t res;
        memset(&hook.last, 0, sizeof hook.last);
        st = rigcal_detect(pts, nc, &res, det, &img, NULL, NULL);
        rigcal_image_free(&img);
        assert_int_equal(st, RIGCAL_STATUS_OK);
        assert_true(res.n_points <= nc);
        if (res.outcome == RIGCAL_DETECT_FOUND)
            rs.found++;
        else if (res.outcome == RIGCAL_DETECT_PARTIAL)
            rs.partial++;
        else
            rs.not_found++;
        int conv = res.outcome != RIGCAL_DETECT_NOT_FOUND && hook.last.orientation_by_convention;
        rs.by_convention += (size_t)conv;
        if (res.outcome != RIGCAL_DETECT_FOUND)
            printf("    %-16s %s: %s\n", names[i],
                   res.outcome == RIGCAL_DETECT_PARTIAL ? "partial" : "not found", res.reason);
        else if (conv)
            printf("    %-16s found, orientation by convention (%d-fold symmetry)\n", names[i],
                   hook.last.symmetry_order);
        if (set->labels == LAB_NONE || res.n_points == 0)
            continue;
        double lab[MAX_LABELS][2];
        size_t nl = read_labels(lab, ldir, names[i], set->labels);
        if (nl == 0)
            continue;
        size_t before = rs.mislabels;
        check_labels(&rs, perm, pts, res.n_points, nc, (const double(*)[2])lab, nl, set->labels);
        if (ordered && rs.mislabels == before) {
            if (!have_perm0) {
                memcpy(perm0, perm, nc * sizeof *perm);
                have_perm0 = 1;
            } else {
                for (size_t k = 0; k < nc; k++)
                    if (perm[k] >= 0 && perm0[k] >= 0 && perm[k] != perm0[k]) {
                        printf("      MISLABEL: %s circle %zu has label %d, label %d elsewhere\n",
                               names[i], k, perm[k], perm0[k]);
                        rs.mislabels++;
                    }
            }
        }
    }
    printf("  images %zu, found %zu (%zu by convention), partial %zu, not found %zu", rs.images,
           rs.found, rs.by_convention, rs.partial, rs.not_found);
    if (rs.labelled_points)
        printf("; %s vs labels over %zu points: RMS %.3f px, max %.3f px, mean (point - label) "
               "(%+.3f, %+.3f) px, %zu mislabels",
               set->labels == LAB_ELLIPSES ? "ellipse centres" : "centres", rs.labelled_points,
               sqrt(rs.err2 / (double)rs.labelled_points), rs.err_max,
               rs.bias[0] / (double)rs.labelled_points, rs.bias[1] / (double)rs.labelled_points,
               rs.mislabels);
    /* The ValidationBoof/BoofCV points sit about +1/2 px from OpenCV's convention (pixel centres
     * at integers) on both axes in every set (its automatic detections, hand clicks and hand
     * fitted ellipses alike): the same error against the labels in OpenCV's convention. */
    if (rs.labelled_points)
        printf("\n    against the labels moved by (-0.5, -0.5) px (their pixel-centre convention "
               "to OpenCV's): RMS %.3f px, max %.3f px",
               sqrt(rs.err2_half / (double)rs.labelled_points), rs.max_half);
    printf("\n");
    /* freed first: a failed check leaves the function */
    for (size_t i = 0; i < ni; i++)
        free(names[i]);
    free(pts);
    free(perm);
    free(perm0);
    rigcal_detector_destroy(det);
    rigcal_target_destroy(target);
    assert_int_equal(rs.failed_read, 0);
    assert_int_equal(rs.images, set->images);
    assert_int_equal(rs.mislabels, 0);
    if (set->expect_found >= 0)
        assert_int_equal(rs.found, set->expect_found);
    if (set->expect_identified >= 0)
        assert_int_equal(rs.found + rs.partial, set->expect_identified);
}

static void test_real_set(void **state)
{
    run_set(*state);
}

#define NSETS (sizeof sets / sizeof sets[0])

int main(void)
{
    struct stat sb;
    if (stat(RIGCAL_SHARED_REAL, &sb) != 0 || !S_ISDIR(sb.st_mode)) {
        printf("skipped: %s is absent\n", RIGCAL_SHARED_REAL);
        return 77;
    }
    /* one test per set, named after its folder, so that every set reports */
    struct CMUnitTest tests[NSETS];
    for (size_t s = 0; s < NSETS; s++) {
        memset(&tests[s], 0, sizeof tests[s]);
        tests[s].name = sets[s].dir;
        tests[s].test_func = test_real_set;
        tests[s].initial_state = (void *)&sets[s];
    }
    return cmocka_run_group_tests_name("test_real", tests, NULL, NULL);
}
