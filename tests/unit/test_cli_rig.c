/* SPDX-License-Identifier: MIT */
/* `rigcal stereo` and `rigcal export` on rendered rigs: rig files written, exports that ROS and
 * Kalibr read, and bad input refused with a named reason and nothing written over a good file. */
#include "cli_run.h"

#include <dirent.h>
#include <math.h>
#include <sys/stat.h>
#include <unistd.h>

#include "rigcal/rigfile.h"
#include "test_tmpdir.h"

static char tmpdir[64];

static int make_tmpdir(void **state)
{
    (void)state;
    return test_tmpdir_make(tmpdir, sizeof tmpdir, "cli_rig");
}

static int remove_tmpdir(void **state)
{
    (void)state;
    test_tmpdir_remove(tmpdir);
    return 0;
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

/* ---- rigcal stereo on rendered rigs ------------------------------------------------------- */

#define TARGET "grid:6x8:20:5"
#define CAMERA "--width 640 --height 480 --focal 800 --dist -0.1,0.05,0,0,0 --blur 0.7 --noise 1"
#define N_VIEWS 8

/* Where the target is seen from, as `render --look D,TILT,AZ,ROLL` (the target in front of the
 * left camera; the right one is 60 mm to its right). */
static const char *const looks[N_VIEWS] = {"600,0,0,0",    "550,30,0,10",   "650,30,90,-10",
                                           "600,35,180,5", "580,35,270,-5", "700,20,45,15",
                                           "520,25,135,0", "620,40,225,-15"};

static void sh(const char *fmt, ...) __attribute__((format(printf, 1, 2)));

static void sh(const char *fmt, ...)
{
    char cmd[2048];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(cmd, sizeof cmd, fmt, ap);
    va_end(ap);
    if (system(cmd) != 0)
        fail_msg("failed: %s", cmd);
}

/* Renders the views as DIR/left/vN.EXT and DIR/right/vN.EXT with `extra` render options. */
static void render_pairs(const char *dir, const char *ext, const char *extra, int n)
{
    sh("mkdir -p '%s/left' '%s/right'", dir, dir);
    for (int i = 0; i < n; i++) {
        sh(RIGCAL_EXE_PREFIX " '%s' render --target " TARGET " " CAMERA
                             " --stereo %s --look %s -o '%s/v%d.%s' "
                             ">/dev/null",
           RIGCAL_EXE, extra, looks[i], dir, i, ext);
        sh("mv '%s/v%d-left.%s' '%s/left/v%d.%s' && mv '%s/v%d-right.%s' '%s/right/v%d.%s' && "
           "rm -f '%s'/v%d-*.json",
           dir, i, ext, dir, i, ext, dir, i, ext, dir, i, ext, dir, i);
    }
}

static int same_file(const char *a, const char *b)
{
    static char ta[32768], tb[32768];
    size_t na = read_text(ta, sizeof ta, a), nb = read_text(tb, sizeof tb, b);
    return na == nb && memcmp(ta, tb, na) == 0;
}

static void test_cli_rig_stereo_calibrates_rendered_rig(void **state)
{
    (void)state;
    char dir[128], rig_path[160], args[1024];
    snprintf(dir, sizeof dir, "%s/rig60", tmpdir);
    render_pairs(dir, "png", "--baseline 60", N_VIEWS);
    snprintf(rig_path, sizeof rig_path, "%s/rig.yaml", tmpdir);
    static run_t r;
    snprintf(args, sizeof args, "stereo --target " TARGET " -o %s %s/left %s/right", rig_path, dir,
             dir);
    run(&r, args);
    if (r.status != 0)
        fail_msg("exit %d:\n%s\n%s", r.status, r.out, r.err);
    /* The summary: both initial estimates, the joint fit, sigmas, RMS, the baseline. */
    assert_non_null(strstr(r.out, "from target poses"));
    assert_non_null(strstr(r.out, "from essential matrix"));
    assert_non_null(strstr(r.out, "initial estimates disagree by"));
    assert_non_null(strstr(r.out, "epipolar rms"));
    assert_non_null(strstr(r.out, "baseline "));
    assert_non_null(strstr(r.err, "wrote"));
    /* The rig file loads (sealed, consistent) and holds the rendered rig. */
    rigcal_rig_t rig;
    rigcal_rig_info_t info;
    rigcal_file_error_t err;
    assert_int_equal(rigcal_rig_load(&rig, &info, &err, rig_path), RIGCAL_STATUS_OK);
    assert_int_equal(rig.left.width, 640);
    assert_int_equal(rig.left.model, RIGCAL_MODEL_BROWN5);
    const double *rt = rig.rt_right_left;
    assert_true(fabs(rt[3] + 60) < 0.5 && fabs(rt[4]) < 0.5 && fabs(rt[5]) < 0.5);
    assert_true(sqrt(rt[0] * rt[0] + rt[1] * rt[1] + rt[2] * rt[2]) < 0.1 * M_PI / 180);
    assert_true(fabs(rig.left.fx - 800) < 2 && fabs(rig.right.fy - 800) < 2);
    assert_int_equal(info.n_pairs, N_VIEWS);
    assert_true(info.epipolar_rms_px < 0.2 && rig.rms_px < 0.2);
    assert_non_null(strstr(info.source, "rigcal stereo"));

    /* The same pairs in one folder, told apart by --suffixes: the same rig. */
    char one[128], src[256], dst[256];
    snprintf(one, sizeof one, "%s/one", tmpdir);
    assert_int_equal(mkdir(one, 0700), 0);
    for (int i = 0; i < N_VIEWS; i++)
        for (int side = 0; side < 2; side++) {
            snprintf(src, sizeof src, "%s/%s/v%d.png", dir, side ? "right" : "left", i);
            snprintf(dst, sizeof dst, "%s/v%d_%s.png", one, i, side ? "R" : "L");
            assert_int_equal(symlink(src, dst), 0);
        }
    snprintf(args, sizeof args, "stereo --target " TARGET " --suffixes _L,_R -o %s/one.yaml %s",
             tmpdir, one);
    run(&r, args);
    if (r.status != 0)
        fail_msg("--suffixes: exit %d:\n%s\n%s", r.status, r.out, r.err);
    rigcal_rig_t rig_one;
    snprintf(dst, sizeof dst, "%s/one.yaml", tmpdir);
    assert_int_equal(rigcal_rig_load(&rig_one, &info, &err, dst), RIGCAL_STATUS_OK);
    assert_int_equal(info.n_pairs, N_VIEWS);
    for (int k = 0; k < 6; k++)
        assert_true(fabs(rig_one.rt_right_left[k] - rt[k]) < 1e-6 * (k < 3 ? 1 : 60));
    /* A left image without its right one. */
    assert_int_equal(remove(dst), 0);
    snprintf(dst, sizeof dst, "%s/v1_R.png", one);
    assert_int_equal(remove(dst), 0);
    run(&r, args);
    assert_int_equal(r.status, 3);
    assert_non_null(strstr(r.err, "v1_L.png has no right image v1_R.png"));

    /* The same views as a recording (PGM frames, frames.csv), paired by sequence. */
    char rec[128];
    snprintf(rec, sizeof rec, "%s/rec", tmpdir);
    render_pairs(rec, "pgm", "--baseline 60", N_VIEWS);
    char csv[192];
    snprintf(csv, sizeof csv, "%s/frames.csv", rec);
    FILE *f = fopen(csv, "w");
    assert_non_null(f);
    fprintf(f, "camera,sequence,timestamp_ns,file\n");
    for (int i = 0; i < N_VIEWS; i++)
        fprintf(f, "0,%d,%d000000,left/v%d.pgm\n1,%d,%d150000,right/v%d.pgm\n", 10 + i, 33 * i, i,
                10 + i, 33 * i, i);
    fclose(f);
    snprintf(args, sizeof args, "stereo --target " TARGET " -o %s/rec.yaml %s", tmpdir, rec);
    run(&r, args);
    if (r.status != 0)
        fail_msg("recording: exit %d:\n%s\n%s", r.status, r.out, r.err);
    assert_non_null(strstr(r.out, "sequence 17"));
    snprintf(args, sizeof args, "stereo --target " TARGET " --pair-by timestamp -o %s/rec.yaml %s",
             tmpdir, rec);
    run(&r, args);
    assert_int_equal(r.status, 0);
    snprintf(args, sizeof args,
             "stereo --target " TARGET " --pair-by timestamp --tolerance-ms 0.1 -o %s/rec.yaml %s",
             tmpdir, rec);
    run(&r, args);
    assert_int_equal(r.status, 3); /* 0.15 ms apart: nothing pairs */
    assert_non_null(strstr(r.err, "no frame of camera 0 has a partner"));
}

static void test_cli_rig_stereo_bad_input_keeps_good_rig(void **state)
{
    (void)state;
    /* The good rig written by the test before. */
    char dir[128], rig_path[160], keep[160], args[1024];
    snprintf(dir, sizeof dir, "%s/rig60", tmpdir);
    snprintf(rig_path, sizeof rig_path, "%s/rig.yaml", tmpdir);
    snprintf(keep, sizeof keep, "%s/rig.keep", tmpdir);
    sh("cp '%s' '%s'", rig_path, keep);
    static run_t r;

    /* Left and right swapped: the baseline comes out on the wrong side. */
    snprintf(args, sizeof args, "stereo --target " TARGET " -o %s %s/right %s/left", rig_path, dir,
             dir);
    run(&r, args);
    assert_int_equal(r.status, 4);
    assert_non_null(strstr(r.err, "swapped"));
    assert_true(same_file(rig_path, keep));

    /* A view found in one camera only: that pair is reported and skipped, the rest used. */
    char one[128];
    snprintf(one, sizeof one, "%s/oneside", tmpdir);
    sh("mkdir -p '%s' && cp -r '%s/left' '%s/right' '%s/'", one, dir, dir, one);
    sh(RIGCAL_EXE_PREFIX " '%s' render --target " TARGET " " CAMERA
                         " --pose 0,0,0,5000,0,600 -o '%s/right/v3.png' "
                         ">/dev/null",
       RIGCAL_EXE, one);
    snprintf(args, sizeof args, "stereo --target " TARGET " -o %s/one.yaml %s/left %s/right",
             tmpdir, one, one);
    run(&r, args);
    if (r.status != 1)
        fail_msg("one side: exit %d:\n%s\n%s", r.status, r.out, r.err);
    assert_non_null(strstr(r.err, "pair 3"));
    assert_non_null(strstr(r.err, "found in the left image only"));

    /* Cameras of different resolutions. */
    char res[128];
    snprintf(res, sizeof res, "%s/res", tmpdir);
    sh("mkdir -p '%s/right' && cp -r '%s/left' '%s/'", res, dir, res);
    for (int i = 0; i < N_VIEWS; i++)
        sh(RIGCAL_EXE_PREFIX " '%s' render --target " TARGET
                             " --width 320 --height 240 --focal 400 --look %s -o "
                             "'%s/right/v%d.png' >/dev/null",
           RIGCAL_EXE, looks[i], res, i);
    snprintf(args, sizeof args, "stereo --target " TARGET " -o %s %s/left %s/right", rig_path, res,
             res);
    run(&r, args);
    assert_int_equal(r.status, 3);
    assert_non_null(strstr(r.err, "different resolutions"));
    assert_true(same_file(rig_path, keep));

    /* One camera's images of two sizes. */
    sh("cp '%s/left/v1.png' '%s/right/v1.png'", dir, res);
    run(&r, args);
    assert_int_equal(r.status, 3);
    assert_non_null(strstr(r.err, "one size"));

    /* An unreadable image is named. */
    sh("cp -r '%s/left' '%s/right' '%s/' && printf 'not an image' > '%s/left/v5.png'", dir, dir,
       res, res);
    run(&r, args);
    assert_int_equal(r.status, 3);
    assert_non_null(strstr(r.err, "v5.png"));
    assert_true(same_file(rig_path, keep));

    /* Folders that cannot be paired by name. */
    sh("rm '%s/left/v5.png'", res);
    run(&r, args);
    assert_int_equal(r.status, 3);
    assert_non_null(strstr(r.err, "same number"));

    /* A near-zero baseline. */
    char flat[128];
    snprintf(flat, sizeof flat, "%s/flat", tmpdir);
    render_pairs(flat, "png", "--baseline 0.2", 4);
    snprintf(args, sizeof args, "stereo --target " TARGET " -o %s %s/left %s/right", rig_path, flat,
             flat);
    run(&r, args);
    assert_int_equal(r.status, 4);
    assert_non_null(strstr(r.err, "baseline"));
    assert_true(same_file(rig_path, keep));

    /* Usage errors. */
    run(&r, "stereo --target " TARGET " left right");
    assert_int_equal(r.status, 2);
    run(&r, "stereo --target " TARGET " -o x.yaml a b c");
    assert_int_equal(r.status, 2);
    run(&r, "stereo --target " TARGET " --fix-intrinsics -o x.yaml a b");
    assert_int_equal(r.status, 2);
    static const char *const bad_suffixes[][2] = {
        {"_0 -o x.yaml a", "is not LEFT,RIGHT"},
        {"_0,_0 -o x.yaml a", "is not LEFT,RIGHT"},
        {"_0,_1 -o x.yaml a b", "--suffixes takes one folder"},
    };
    for (size_t i = 0; i < sizeof bad_suffixes / sizeof bad_suffixes[0]; i++) {
        char cmd[256];
        snprintf(cmd, sizeof cmd, "stereo --target " TARGET " --suffixes %s", bad_suffixes[i][0]);
        run(&r, cmd);
        assert_int_equal(r.status, 2);
        assert_non_null(strstr(r.err, bad_suffixes[i][1]));
    }
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_cli_rig_export_ros_reads_back),
        cmocka_unit_test(test_cli_rig_export_kalibr_and_its_limits),
        cmocka_unit_test(test_cli_rig_export_bad_input),
        cmocka_unit_test(test_cli_rig_stereo_calibrates_rendered_rig),
        cmocka_unit_test(test_cli_rig_stereo_bad_input_keeps_good_rig),
    };
    return cmocka_run_group_tests(tests, make_tmpdir, remove_tmpdir);
}
