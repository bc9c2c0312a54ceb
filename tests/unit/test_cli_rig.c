/* SPDX-License-Identifier: MIT */
/* `rigcal stereo` and `rigcal export` on rendered rigs: rig files written, exports that ROS and
 * Kalibr read, and bad input refused with a named reason and nothing written over a good file. */
#include "cli_run.h"

#include <dirent.h>
#include <math.h>
#include <sys/stat.h>
#include <unistd.h>

#include "rigcal/rigfile.h"

static char tmpdir[64];

static int make_tmpdir(void **state)
{
    (void)state;
    snprintf(tmpdir, sizeof tmpdir, "/tmp/rigcal_cli_rig_XXXXXX");
    return mkdtemp(tmpdir) ? 0 : -1;
}

static int remove_tmpdir(void **state)
{
    (void)state;
    char cmd[128];
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", tmpdir);
    return system(cmd) == 0 ? 0 : -1;
}

static size_t read_text(char *buf, size_t cap, const char *path)
{
    FILE *f = fopen(path, "rb");
    if (!f)
        fail_msg("cannot open %s", path);
    size_t n = fread(buf, 1, cap - 1, f);
    fclose(f);
    buf[n] = '\0';
    return n;
}

/* The number after "KEY" in `text` at the given list position of a `[a, b, ...]` list. */
static double list_value(const char *text, const char *key, int index)
{
    const char *p = strstr(text, key);
    if (!p)
        fail_msg("no '%s' in:\n%s", key, text);
    p = strchr(p, '[');
    assert_non_null(p);
    p++;
    for (int i = 0; i < index; i++) {
        p = strchr(p, ',');
        assert_non_null(p);
        p++;
    }
    return strtod(p, NULL);
}

/* A rig like one rigcal stereo writes, saved to DIR/NAME. */
static rigcal_rig_t save_rig(const char *name, rigcal_model_t model, double k3)
{
    rigcal_rig_t rig;
    memset(&rig, 0, sizeof rig);
    rigcal_camera_init(&rig.left, model, 1280, 960, 1000.5, 1001.25, 639.5, 479.75);
    rigcal_camera_init(&rig.right, model, 1280, 960, 1002, 1003.5, 641.25, 478);
    for (int i = 0; i < rigcal_model_dist_count(model); i++) {
        rig.left.dist[i] = (i % 2 ? 0.01 : -0.05) / (i + 1);
        rig.right.dist[i] = (i % 2 ? 0.012 : -0.045) / (i + 1);
    }
    if (model == RIGCAL_MODEL_BROWN5)
        rig.left.dist[4] = rig.right.dist[4] = k3;
    const double rt[6] = {0.01, -0.02, 0.005, -120, 1.5, -2};
    memcpy(rig.rt_right_left, rt, sizeof rt);
    rig.rms_px = 0.2;
    assert_int_equal(rigcal_rig_derive(&rig), RIGCAL_STATUS_OK);
    char path[256];
    snprintf(path, sizeof path, "%s/%s", tmpdir, name);
    rigcal_file_error_t err;
    assert_int_equal(rigcal_rig_save(&err, path, &rig, NULL), RIGCAL_STATUS_OK);
    return rig;
}

static void test_cli_rig_export_ros_reads_back(void **state)
{
    (void)state;
    const rigcal_rig_t rig = save_rig("ros.yaml", RIGCAL_MODEL_BROWN5, -0.01);
    static run_t r;
    char args[512];
    snprintf(args, sizeof args, "export --format ros -o %s/ros_out/ %s/ros.yaml", tmpdir, tmpdir);
    run(&r, args);
    /* The folder does not exist: nothing written, the reason named. */
    assert_int_equal(r.status, 4);
    assert_non_null(strstr(r.err, "ros_out"));
    char dir[128];
    snprintf(dir, sizeof dir, "%s/ros_out", tmpdir);
    assert_int_equal(mkdir(dir, 0700), 0);
    run(&r, args);
    assert_int_equal(r.status, 0);
    /* camera_calibration_parsers' keys; rigcal reads ROS files, so the cameras come back. */
    for (int s = 0; s < 2; s++) {
        char path[256];
        snprintf(path, sizeof path, "%s/%s.yaml", dir, s ? "right" : "left");
        assert_non_null(strstr(r.out, path));
        rigcal_camera_t cam;
        rigcal_file_error_t err;
        assert_int_equal(rigcal_camera_file_load(&cam, NULL, &err, path), RIGCAL_STATUS_OK);
        const rigcal_camera_t *want = s ? &rig.right : &rig.left;
        assert_true(cam.fx == want->fx && cam.fy == want->fy && cam.cx == want->cx &&
                    cam.cy == want->cy && cam.width == 1280 && cam.height == 960);
        assert_memory_equal(cam.dist, want->dist, sizeof cam.dist);
        static char text[8192];
        read_text(text, sizeof text, path);
        assert_non_null(strstr(text, s ? "camera_name: right\n" : "camera_name: left\n"));
        assert_non_null(strstr(text, "distortion_model: plumb_bob\n"));
        const double *rect = s ? rig.r2 : rig.r1, *p = s ? rig.p2 : rig.p1;
        for (int i = 0; i < 9; i++)
            assert_true(list_value(text, "rectification_matrix:", i) == rect[i]);
        /* P as the rig's, with ROS's metres: Tx = -fx' B. */
        for (int i = 0; i < 12; i++) {
            const double v = list_value(text, "projection_matrix:", i);
            if (i % 4 == 3)
                assert_true(fabs(v - p[i] * 1e-3) <= 1e-12 * fabs(p[i]));
            else
                assert_true(v == p[i]);
        }
        if (s)
            assert_true(list_value(text, "projection_matrix:", 3) < -100); /* -fx' * 0.12 m */
    }
    /* rational8 is ROS's rational_polynomial. */
    save_rig("rational.yaml", RIGCAL_MODEL_RATIONAL8, 0);
    snprintf(args, sizeof args, "export --format ros %s/rational.yaml", tmpdir);
    run(&r, args);
    assert_int_equal(r.status, 0);
    static char text[8192];
    char path[256];
    snprintf(path, sizeof path, "%s/rational-left.yaml", tmpdir);
    read_text(text, sizeof text, path);
    assert_non_null(strstr(text, "distortion_model: rational_polynomial\n"));
    assert_non_null(strstr(text, "  rows: 1\n  cols: 8\n"));
}

static void test_cli_rig_export_kalibr_and_its_limits(void **state)
{
    (void)state;
    const rigcal_rig_t rig = save_rig("kalibr.yaml", RIGCAL_MODEL_BROWN5, 0);
    static run_t r;
    char args[512], path[256];
    snprintf(args, sizeof args, "export --format kalibr -o %s/chain %s/kalibr.yaml", tmpdir,
             tmpdir);
    run(&r, args);
    assert_int_equal(r.status, 0);
    snprintf(path, sizeof path, "%s/chain-camchain.yaml", tmpdir);
    static char text[8192];
    read_text(text, sizeof text, path);
    assert_non_null(strstr(text, "cam0:\n  camera_model: pinhole\n"));
    assert_non_null(strstr(text, "distortion_model: radtan\n"));
    assert_non_null(strstr(text, "resolution: [1280, 960]\n"));
    const char *cam1 = strstr(text, "cam1:\n  T_cn_cnm1:\n");
    assert_non_null(cam1);
    /* intrinsics [fu fv pu pv], radtan [k1 k2 p1 p2] */
    const double intr[4] = {rig.left.fx, rig.left.fy, rig.left.cx, rig.left.cy};
    for (int i = 0; i < 4; i++) {
        assert_true(list_value(text, "intrinsics:", i) == intr[i]);
        assert_true(list_value(text, "distortion_coeffs:", i) == rig.left.dist[i]);
    }
    assert_true(list_value(cam1, "intrinsics:", 0) == rig.right.fx);
    /* T_cn_cnm1 = [R t; 0 1] with t in metres */
    double rot[9];
    rigcal_rotation_from_rvec(rot, NULL, rig.rt_right_left);
    const char *row = cam1;
    for (int i = 0; i < 3; i++) {
        row = strstr(row, "  - [");
        assert_non_null(row);
        for (int j = 0; j < 3; j++)
            assert_true(list_value(row, "", j) == rot[3 * i + j]);
        assert_true(fabs(list_value(row, "", 3) - rig.rt_right_left[3 + i] * 1e-3) < 1e-15);
        row++;
    }
    /* What Kalibr's pinhole-radtan cannot express is refused, and nothing is written. */
    save_rig("k3.yaml", RIGCAL_MODEL_BROWN5, 0.02);
    save_rig("rat.yaml", RIGCAL_MODEL_RATIONAL8, 0);
    snprintf(args, sizeof args, "export --format kalibr %s/k3.yaml", tmpdir);
    run(&r, args);
    assert_int_equal(r.status, 4);
    assert_non_null(strstr(r.err, "k3 = 0.02"));
    assert_non_null(strstr(r.err, "radtan"));
    snprintf(args, sizeof args, "export --format kalibr %s/rat.yaml", tmpdir);
    run(&r, args);
    assert_int_equal(r.status, 4);
    assert_non_null(strstr(r.err, "rational8"));
    snprintf(path, sizeof path, "%s/rat-camchain.yaml", tmpdir);
    assert_int_equal(access(path, F_OK), -1);
}

static void test_cli_rig_export_bad_input(void **state)
{
    (void)state;
    static run_t r;
    char args[512];
    run(&r, "export --format ros");
    assert_int_equal(r.status, 2);
    run(&r, "export --format matlab x.yaml");
    assert_int_equal(r.status, 2);
    assert_non_null(strstr(r.err, "matlab"));
    snprintf(args, sizeof args, "export --format ros %s/no_such_rig.yaml", tmpdir);
    run(&r, args);
    assert_int_equal(r.status, 3);
    assert_non_null(strstr(r.err, "no_such_rig.yaml"));
    /* A corrupt rig file: the checksum says so. */
    save_rig("edited.yaml", RIGCAL_MODEL_BROWN5, 0);
    char path[256];
    snprintf(path, sizeof path, "%s/edited.yaml", tmpdir);
    static char text[16384];
    size_t n = read_text(text, sizeof text, path);
    char *rms = strstr(text, "rms: 0.2");
    assert_non_null(rms);
    rms[7] = '3';
    FILE *f = fopen(path, "wb");
    assert_non_null(f);
    fwrite(text, 1, n, f);
    fclose(f);
    snprintf(args, sizeof args, "export --format ros %s", path);
    run(&r, args);
    assert_int_equal(r.status, 3);
    assert_non_null(strstr(r.err, "checksum mismatch"));
    /* A stereo file OpenCV wrote is read by its keys. */
    snprintf(args, sizeof args,
             "export --format ros -o %s/cv '" RIGCAL_TESTS_UNIT "/rig_good/opencv5_stereo.yaml'",
             tmpdir);
    run(&r, args);
    assert_int_equal(r.status, 0);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_cli_rig_export_ros_reads_back),
        cmocka_unit_test(test_cli_rig_export_kalibr_and_its_limits),
        cmocka_unit_test(test_cli_rig_export_bad_input),
    };
    return cmocka_run_group_tests(tests, make_tmpdir, remove_tmpdir);
}
