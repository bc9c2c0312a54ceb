/* SPDX-License-Identifier: MIT */
/* Camera files: OpenCV- and ROS-written files read, rigcal's own round-trip, bad files refused. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <dirent.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#include "rigcal/rigfile.h"

/* Written by OpenCV 4's calibration sample (cv::FileStorage), data wrapped over lines. */
static const char opencv_file[] =
    "%YAML:1.0\n"
    "---\n"
    "calibration_time: \"Sat 12 Dec 2026 06:00:00 UTC\"\n"
    "nr_of_frames: 25\n"
    "image_width: 1280\n"
    "image_height: 960\n"
    "board_width: 11\n"
    "flags: 0\n"
    "camera_matrix: !!opencv-matrix\n"
    "   rows: 3\n"
    "   cols: 3\n"
    "   dt: d\n"
    "   data: [ 9.0012345678901234e+02, 0., 6.3950000000000000e+02, 0.,\n"
    "       9.0123456789012340e+02, 4.7950000000000000e+02, 0., 0., 1. ]\n"
    "distortion_coefficients: !!opencv-matrix\n"
    "   rows: 5\n"
    "   cols: 1\n"
    "   dt: d\n"
    "   data: [ -3.5e-01, 1.2e-01, 1.0e-04, -2.0e-04, -1.5e-02 ]\n"
    "avg_reprojection_error: 1.2345e-01 # px\n";

/* ROS camera_calibration_parsers style: untagged matrices, plumb_bob. */
static const char ros_file[] = "image_width: 640\n"
                               "image_height: 480\n"
                               "camera_name: narrow_stereo\n"
                               "camera_matrix:\n"
                               "  rows: 3\n"
                               "  cols: 3\n"
                               "  data: [538.63, 0, 457.698, 0, 539.723, 297.003, 0, 0, 1]\n"
                               "distortion_model: plumb_bob\n"
                               "distortion_coefficients:\n"
                               "  rows: 1\n"
                               "  cols: 5\n"
                               "  data: [-0.30678, 0.0825017, 0.0028784, -0.00015829, 0]\n";

static void test_rigfile_reads_opencv_file(void **state)
{
    (void)state;
    rigcal_camera_t cam;
    rigcal_camera_info_t info;
    rigcal_file_error_t err;
    assert_int_equal(
        rigcal_camera_file_parse(&cam, &info, &err, opencv_file, sizeof opencv_file - 1),
        RIGCAL_STATUS_OK);
    assert_int_equal(cam.model, RIGCAL_MODEL_BROWN5);
    assert_int_equal(cam.width, 1280);
    assert_int_equal(cam.height, 960);
    assert_true(cam.fx == 9.0012345678901234e+02);
    assert_true(cam.fy == 9.0123456789012340e+02);
    assert_true(cam.cx == 639.5 && cam.cy == 479.5 && cam.skew == 0);
    assert_true(cam.dist[0] == -0.35 && cam.dist[4] == -0.015 && cam.dist[3] == -2.0e-04);
    assert_true(info.avg_reprojection_error == 0.12345);
    assert_true(isnan(info.sigma[0]));
}

static void test_rigfile_reads_ros_file(void **state)
{
    (void)state;
    rigcal_camera_t cam;
    rigcal_file_error_t err;
    assert_int_equal(rigcal_camera_file_parse(&cam, NULL, &err, ros_file, sizeof ros_file - 1),
                     RIGCAL_STATUS_OK);
    assert_int_equal(cam.model, RIGCAL_MODEL_BROWN5);
    assert_true(cam.fx == 538.63 && cam.cy == 297.003 && cam.dist[2] == 0.0028784);
}

static void test_rigfile_reads_file_opencv_wrote(void **state)
{
    (void)state;
    /* camfile_good/opencv4_rational.yaml was written by cv::FileStorage (opencv-python 5.1.0):
     * "%YAML 1.2" header, an 8x1 column of rational coefficients wrapped over two lines. */
    rigcal_camera_t cam;
    rigcal_camera_info_t info;
    rigcal_file_error_t err;
    assert_int_equal(rigcal_camera_file_load(&cam, &info, &err,
                                             RIGCAL_TESTS_UNIT
                                             "/camfile_good/opencv4_rational.yaml"),
                     RIGCAL_STATUS_OK);
    assert_int_equal(cam.model, RIGCAL_MODEL_RATIONAL8);
    assert_true(cam.fx == 901.25 && cam.fy == 902.5 && cam.skew == 0.5 && cam.cx == 640.125);
    const double d[8] = {-0.35, 0.12, 1e-4, -2e-4, -0.015, 0.01, 0.002, -0.0003};
    assert_memory_equal(cam.dist, d, sizeof d);
    assert_true(info.avg_reprojection_error == 0.1234);
}

static char tmpdir[64];

static int make_tmpdir(void **state)
{
    (void)state;
    snprintf(tmpdir, sizeof tmpdir, "/tmp/rigcal_rigfile_XXXXXX");
    return mkdtemp(tmpdir) ? 0 : -1;
}

static int remove_tmpdir(void **state)
{
    (void)state;
    DIR *d = opendir(tmpdir);
    struct dirent *e;
    char p[512];
    while (d && (e = readdir(d))) {
        if (e->d_name[0] == '.')
            continue;
        snprintf(p, sizeof p, "%s/%s", tmpdir, e->d_name);
        chmod(p, 0700);
        if (unlink(p) != 0)
            rmdir(p);
    }
    if (d)
        closedir(d);
    return rmdir(tmpdir);
}

static int count_entries(const char *dir)
{
    DIR *d = opendir(dir);
    int n = 0;
    struct dirent *e;
    while (d && (e = readdir(d)))
        n += e->d_name[0] != '.';
    if (d)
        closedir(d);
    return n;
}

static void test_rigfile_round_trip_is_exact(void **state)
{
    (void)state;
    for (int m = 0; m < RIGCAL_MODEL_COUNT_; m++) {
        rigcal_camera_t cam, back;
        assert_int_equal(rigcal_camera_init(&cam, (rigcal_model_t)m, 1024, 768, 1577.000000001,
                                            1576.3, 511.5 + 1.0 / 3, 383.25),
                         RIGCAL_STATUS_OK);
        cam.skew = 0.1 / 7;
        for (int i = 0; i < rigcal_model_dist_count(cam.model); i++)
            cam.dist[i] = (i + 1) * -0.0123456789012345;
        rigcal_camera_info_t info, info_back;
        rigcal_camera_info_init(&info);
        info.avg_reprojection_error = 0.0987654321;
        for (int i = 0; i < rigcal_model_param_count(cam.model); i++)
            info.sigma[i] = 1e-3 * (i + 1);
        info.n_views = 25;
        snprintf(info.source, sizeof info.source, "25 views of \"agrid:4x11:20:5\"");
        char path[128];
        snprintf(path, sizeof path, "%s/cam%d.yaml", tmpdir, m);
        rigcal_file_error_t err;
        assert_int_equal(rigcal_camera_file_save(&err, path, &cam, &info), RIGCAL_STATUS_OK);
        assert_int_equal(rigcal_camera_file_load(&back, &info_back, &err, path), RIGCAL_STATUS_OK);
        assert_memory_equal(&cam, &back, sizeof cam);
        assert_true(info_back.avg_reprojection_error == info.avg_reprojection_error);
        assert_memory_equal(info.sigma, info_back.sigma,
                            sizeof(double) * (size_t)rigcal_model_param_count(cam.model));
        assert_int_equal(info_back.n_views, 25);
        assert_string_equal(info_back.source, info.source);
        assert_int_equal(strlen(info_back.created), 20); /* 2026-12-12T06:00:00Z */
    }
    assert_int_equal(count_entries(tmpdir), RIGCAL_MODEL_COUNT_); /* no temporary files left */
}

/* Per-view RMS, point counts and outliers survive the round trip; a file says when none were
 * recorded. */
static void test_rigfile_views_and_outliers_round_trip(void **state)
{
    (void)state;
    rigcal_camera_t cam, back;
    rigcal_camera_init(&cam, RIGCAL_MODEL_BROWN5, 1280, 960, 900, 903, 640.5, 480.25);
    cam.dist[0] = -0.35;
    rigcal_camera_info_t info, info_back;
    rigcal_camera_info_init(&info);
    assert_int_equal(info.n_outliers, -1);
    assert_int_equal(info.n_view_rms, 0);
    info.n_views = 3;
    info.n_view_rms = 3;
    for (int i = 0; i < 3; i++) {
        info.view_rms_px[i] = 0.01 * (i + 1) / 3.0;
        info.view_points[i] = 40 + i;
    }
    info.n_outliers = 5; /* more than listed: the list is capped */
    info.n_outliers_listed = 2;
    info.outliers[0] = (rigcal_camera_outlier_t){17, 0, 3.25};
    info.outliers[1] = (rigcal_camera_outlier_t){-3, 2, 12.0 / 7};
    snprintf(info.source, sizeof info.source, "rigcal calibrate: target agrid:4x11:20:5, 3 views");
    char path[128];
    snprintf(path, sizeof path, "%s/extras.yaml", tmpdir);
    rigcal_file_error_t err;
    assert_int_equal(rigcal_camera_file_save(&err, path, &cam, &info), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_camera_file_load(&back, &info_back, &err, path), RIGCAL_STATUS_OK);
    assert_int_equal(info_back.n_view_rms, 3);
    assert_memory_equal(info_back.view_rms_px, info.view_rms_px, 3 * sizeof(double));
    assert_memory_equal(info_back.view_points, info.view_points, 3 * sizeof(int32_t));
    assert_true(isnan(info_back.view_rms_px[3]));
    assert_int_equal(info_back.n_outliers, 5);
    assert_int_equal(info_back.n_outliers_listed, 2);
    for (int i = 0; i < 2; i++) {
        assert_int_equal(info_back.outliers[i].id, info.outliers[i].id);
        assert_int_equal(info_back.outliers[i].view, info.outliers[i].view);
        assert_true(info_back.outliers[i].residual_px == info.outliers[i].residual_px);
    }
    assert_string_equal(info_back.source, info.source);

    /* Zero outliers is recorded as such, unlike "not recorded". */
    info.n_outliers = 0;
    info.n_outliers_listed = 0;
    assert_int_equal(rigcal_camera_file_save(&err, path, &cam, &info), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_camera_file_load(&back, &info_back, &err, path), RIGCAL_STATUS_OK);
    assert_int_equal(info_back.n_outliers, 0);
    assert_int_equal(rigcal_camera_file_save(&err, path, &cam, NULL), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_camera_file_load(&back, &info_back, &err, path), RIGCAL_STATUS_OK);
    assert_int_equal(info_back.n_outliers, -1);
    assert_int_equal(info_back.n_view_rms, 0);
    unlink(path);
}

/* Counts out of range are refused before anything is written; malformed extras in a file are
 * refused naming the key. */
static void test_rigfile_bad_views_and_outliers_refused(void **state)
{
    (void)state;
    rigcal_camera_t cam, back;
    rigcal_camera_init(&cam, RIGCAL_MODEL_PINHOLE, 640, 480, 500, 500, 320, 240);
    char path[128];
    snprintf(path, sizeof path, "%s/extras_bad.yaml", tmpdir);
    rigcal_file_error_t err;
    rigcal_camera_info_t info;
    rigcal_camera_info_init(&info);
    info.n_views = 2;
    info.n_view_rms = 3; /* more views than it was made from */
    assert_int_equal(rigcal_camera_file_save(&err, path, &cam, &info), RIGCAL_STATUS_INVAL);
    info.n_view_rms = 0;
    info.n_outliers = 1;
    info.n_outliers_listed = 2; /* more listed than flagged */
    assert_int_equal(rigcal_camera_file_save(&err, path, &cam, &info), RIGCAL_STATUS_INVAL);
    assert_int_equal(access(path, F_OK), -1); /* nothing written */

    static const struct {
        const char *extra, *key;
    } bad[] = {
        {"rigcal_views: 2\nrigcal_view_rms: [0.1, 0.2, 0.3]\nrigcal_view_points: [1, 2, 3]\n",
         "rigcal_view_rms"},
        {"rigcal_views: 2\nrigcal_view_rms: [0.1, 0.2]\n", "rigcal_view_points"},
        {"rigcal_views: 2\nrigcal_view_rms: [0.1, 0.2]\nrigcal_view_points: [1.5, 2]\n",
         "rigcal_view_points"},
        {"rigcal_views: 2\nrigcal_view_rms: [0.1, -0.2]\nrigcal_view_points: [1, 2]\n",
         "rigcal_view_rms"},
        {"rigcal_views: 2\nrigcal_outliers: [1, 0, 2.0]\n", "rigcal_outlier_count"},
        {"rigcal_views: 2\nrigcal_outlier_count: 1\nrigcal_outliers: [1, 0]\n", "rigcal_outliers"},
        {"rigcal_views: 2\nrigcal_outlier_count: 1\nrigcal_outliers: [1, 5, 2.0]\n",
         "rigcal_outliers"},
        {"rigcal_views: 2\nrigcal_outlier_count: -1\n", "rigcal_outlier_count"},
    };
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        char text[1024];
        snprintf(text, sizeof text,
                 "%%YAML:1.0\n---\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n"
                 "   dt: d\n   data: [500, 0, 320, 0, 500, 240, 0, 0, 1]\n%s",
                 bad[i].extra);
        rigcal_camera_info_t in;
        assert_int_equal(rigcal_camera_file_parse(&back, &in, &err, text, strlen(text)),
                         RIGCAL_STATUS_FORMAT);
        assert_non_null(strstr(err.message, bad[i].key));
    }
}

static void test_rigfile_failed_save_keeps_old_file(void **state)
{
    (void)state;
    rigcal_camera_t cam, back;
    rigcal_camera_init(&cam, RIGCAL_MODEL_PINHOLE, 640, 480, 500, 500, 320, 240);
    rigcal_file_error_t err;
    char path[128];
    snprintf(path, sizeof path, "%s/no/such/folder/cam.yaml", tmpdir);
    assert_int_equal(rigcal_camera_file_save(&err, path, &cam, NULL), RIGCAL_STATUS_IO);
    assert_non_null(strstr(err.message, "no/such/folder"));

    /* A camera that fails its check is refused before anything is written. */
    snprintf(path, sizeof path, "%s/keep.yaml", tmpdir);
    assert_int_equal(rigcal_camera_file_save(&err, path, &cam, NULL), RIGCAL_STATUS_OK);
    rigcal_camera_t bad = cam;
    bad.fx = NAN;
    assert_int_equal(rigcal_camera_file_save(&err, path, &bad, NULL), RIGCAL_STATUS_INVAL);
    /* A path that is a folder cannot be renamed over: the old file beside it is untouched. */
    char dirpath[160];
    snprintf(dirpath, sizeof dirpath, "%s/adir", tmpdir);
    assert_int_equal(mkdir(dirpath, 0700), 0);
    char inner[200];
    snprintf(inner, sizeof inner, "%s/x", dirpath);
    FILE *f = fopen(inner, "w");
    assert_non_null(f);
    fclose(f);
    assert_int_equal(rigcal_camera_file_save(&err, dirpath, &cam, NULL), RIGCAL_STATUS_IO);
    assert_non_null(strstr(err.message, "rename"));
    unlink(inner);
    rmdir(dirpath);
    assert_int_equal(rigcal_camera_file_load(&back, NULL, &err, path), RIGCAL_STATUS_OK);
    assert_memory_equal(&cam, &back, sizeof cam);
    assert_int_equal(count_entries(tmpdir), RIGCAL_MODEL_COUNT_ + 1);
}

typedef struct {
    const char *file;
    rigcal_status_t status;
    const char *message; /* a fragment the error must contain */
} bad_case_t;

static const bad_case_t bad_cases[] = {
    {"short_matrix.yaml", RIGCAL_STATUS_FORMAT, "3x3 but holds 8 values"},
    {"unclosed.yaml", RIGCAL_STATUS_FORMAT, "line 6: '[' without a closing ']'"},
    {"not_number.yaml", RIGCAL_STATUS_FORMAT, "element 4 is not a finite number"},
    {"negative_focal.yaml", RIGCAL_STATUS_FORMAT, "focal length"},
    {"six_coeffs.yaml", RIGCAL_STATUS_UNSUPPORTED, "6 distortion coefficients"},
    {"thin_prism.yaml", RIGCAL_STATUS_UNSUPPORTED, "thin prism"},
    {"duplicate_key.yaml", RIGCAL_STATUS_FORMAT, "line 7: duplicate key 'camera_matrix'"},
    {"no_matrix.yaml", RIGCAL_STATUS_FORMAT, "missing key 'camera_matrix'"},
    {"fractional_width.yaml", RIGCAL_STATUS_FORMAT, "'image_width' is not a whole number"},
    {"future_version.yaml", RIGCAL_STATUS_UNSUPPORTED, "rigcal_format_version"},
    {"unknown_model.yaml", RIGCAL_STATUS_UNSUPPORTED, "fisheye9"},
    {"tab_indent.yaml", RIGCAL_STATUS_FORMAT, "line 3: tab"},
    {"bad_indent.yaml", RIGCAL_STATUS_FORMAT, "line 7: unexpected indentation"},
    {"flow_map.yaml", RIGCAL_STATUS_FORMAT, "line 2: unsupported YAML construct"},
    {"not_triangular.yaml", RIGCAL_STATUS_FORMAT, "not [fx s cx; 0 fy cy; 0 0 1]"},
    {"nan_coeff.yaml", RIGCAL_STATUS_FORMAT, "element 0 is not a finite number"},
    {"empty.yaml", RIGCAL_STATUS_FORMAT, "missing key 'camera_matrix'"},
};

static void test_rigfile_bad_files_refused_with_reason(void **state)
{
    (void)state;
    size_t n = sizeof bad_cases / sizeof bad_cases[0];
    for (size_t i = 0; i < n; i++) {
        char path[512];
        snprintf(path, sizeof path, "%s/camfile_bad/%s", RIGCAL_TESTS_UNIT, bad_cases[i].file);
        rigcal_camera_t cam;
        memset(&cam, 0x5a, sizeof cam);
        rigcal_camera_t untouched = cam;
        rigcal_file_error_t err;
        rigcal_status_t st = rigcal_camera_file_load(&cam, NULL, &err, path);
        if (st != bad_cases[i].status || !strstr(err.message, bad_cases[i].message))
            fail_msg("%s: got %s '%s', want %s '%s'", bad_cases[i].file, rigcal_status_name(st),
                     err.message, rigcal_status_name(bad_cases[i].status), bad_cases[i].message);
        assert_memory_equal(&cam, &untouched, sizeof cam);
        assert_non_null(strstr(err.message, bad_cases[i].file)); /* names the file */
    }
    /* Every file in the corpus has a case above. */
    assert_int_equal(count_entries(RIGCAL_TESTS_UNIT "/camfile_bad"), (int)n);
}

static void test_rigfile_truncated_rigcal_file_refused(void **state)
{
    (void)state;
    rigcal_camera_t cam;
    rigcal_camera_init(&cam, RIGCAL_MODEL_BROWN5, 1280, 960, 900, 901, 640, 480);
    cam.dist[0] = -0.35;
    char path[128];
    snprintf(path, sizeof path, "%s/sealed.yaml", tmpdir);
    rigcal_file_error_t err;
    assert_int_equal(rigcal_camera_file_save(&err, path, &cam, NULL), RIGCAL_STATUS_OK);
    FILE *f = fopen(path, "rb");
    assert_non_null(f);
    static char text[8192];
    size_t n = fread(text, 1, sizeof text, f);
    fclose(f);
    rigcal_camera_t back;
    assert_int_equal(rigcal_camera_file_parse(&back, NULL, &err, text, n), RIGCAL_STATUS_OK);
    /* Every cut short of the final newline is refused: no prefix reads as a valid camera. */
    for (size_t len = 0; len + 1 < n; len++) {
        rigcal_status_t st = rigcal_camera_file_parse(&back, NULL, &err, text, len);
        if (len < 30 && st == RIGCAL_STATUS_FORMAT)
            continue; /* too short to hold the version key: refused as an OpenCV file */
        if (st != RIGCAL_STATUS_FORMAT)
            fail_msg("prefix of %zu/%zu bytes: %s", len, n, rigcal_status_name(st));
    }
    /* One changed digit is caught by the checksum. */
    char *digit = strstr(text, "-0.34999");
    if (!digit)
        digit = strstr(text, "-0.35");
    assert_non_null(digit);
    digit[3] = digit[3] == '4' ? '5' : '4';
    assert_int_equal(rigcal_camera_file_parse(&back, NULL, &err, text, n), RIGCAL_STATUS_FORMAT);
    assert_non_null(strstr(err.message, "checksum mismatch"));
}

static void test_rigfile_truncated_opencv_file_keeps_intrinsics(void **state)
{
    (void)state;
    /* OpenCV's files carry no checksum, so a cut at a line boundary can drop whole keys; what
     * must hold is that no cut yields different values for the keys that remain. */
    rigcal_camera_t full, cam;
    rigcal_file_error_t err;
    assert_int_equal(
        rigcal_camera_file_parse(&full, NULL, &err, opencv_file, sizeof opencv_file - 1),
        RIGCAL_STATUS_OK);
    int accepted = 0;
    for (size_t len = 0; len < sizeof opencv_file - 1; len++) {
        rigcal_status_t st = rigcal_camera_file_parse(&cam, NULL, &err, opencv_file, len);
        if (st != RIGCAL_STATUS_OK) {
            assert_true(err.message[0] != '\0');
            continue;
        }
        accepted++;
        assert_true(cam.fx == full.fx && cam.fy == full.fy && cam.cx == full.cx &&
                    cam.cy == full.cy);
        if (cam.model == RIGCAL_MODEL_BROWN5)
            assert_memory_equal(cam.dist, full.dist, sizeof cam.dist);
        else
            assert_int_equal(cam.model, RIGCAL_MODEL_PINHOLE); /* distortion key cut off */
    }
    assert_true(accepted > 0);
}

static void test_rigfile_arguments_checked(void **state)
{
    (void)state;
    rigcal_camera_t cam;
    rigcal_file_error_t err;
    assert_int_equal(rigcal_camera_file_parse(NULL, NULL, &err, "", 0), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_file_parse(&cam, NULL, NULL, NULL, 3), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_camera_file_load(&cam, NULL, &err, "/nonexistent/cam.yaml"),
                     RIGCAL_STATUS_IO);
    assert_non_null(strstr(err.message, "/nonexistent/cam.yaml"));
    assert_int_equal(rigcal_camera_file_save(&err, NULL, &cam, NULL), RIGCAL_STATUS_INVAL);
    char nul[] = "camera_matrix: 1\0x";
    assert_int_equal(rigcal_camera_file_parse(&cam, NULL, &err, nul, sizeof nul - 1),
                     RIGCAL_STATUS_FORMAT);
    assert_non_null(strstr(err.message, "NUL"));
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_rigfile_reads_opencv_file),
        cmocka_unit_test(test_rigfile_reads_ros_file),
        cmocka_unit_test(test_rigfile_reads_file_opencv_wrote),
        cmocka_unit_test(test_rigfile_round_trip_is_exact),
        cmocka_unit_test(test_rigfile_views_and_outliers_round_trip),
        cmocka_unit_test(test_rigfile_bad_views_and_outliers_refused),
        cmocka_unit_test(test_rigfile_failed_save_keeps_old_file),
        cmocka_unit_test(test_rigfile_bad_files_refused_with_reason),
        cmocka_unit_test(test_rigfile_truncated_rigcal_file_refused),
        cmocka_unit_test(test_rigfile_truncated_opencv_file_keeps_intrinsics),
        cmocka_unit_test(test_rigfile_arguments_checked),
    };
    return cmocka_run_group_tests(tests, make_tmpdir, remove_tmpdir);
}
