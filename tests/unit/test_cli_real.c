/* SPDX-License-Identifier: MIT */
/* rigcal stereo on real photos: the DICe stereo set of shared/real (a dot plate larger than the
 * view, located through its donut markers). Skipped when the photos are absent. */
#include "cli_run.h"

#include <dirent.h>
#include <math.h>
#include <sys/stat.h>
#include <unistd.h>

#include "rigcal/rigfile.h"

#define DICE_DIR RIGCAL_SHARED_REAL "/dice_stereo_donutdots_3p5mm"
#define DICE_TARGET RIGCAL_TESTS_UNIT "/../targets/dice_donutdots_3p5mm.txt"

/* DICe's stereo test (tests/component/opencv/DICe_TestCalibration.cpp, see the set's SOURCE.md)
 * accepts a stereo calibration RMS below 0.75 px, from pairs 1..13 of these 14. */
#define DICE_MAX_RMS_PX 0.75
#define DICE_MIN_PAIRS 13

/* Links the set's CalB-sys2-NNNN_0 (left) and _1 (right) photos into `dir`/L and `dir`/R under
 * one name per pair, so rigcal pairs them by sorted file name. Returns the pair count. */
static int link_pairs(const char *dir)
{
    char l[256], r[256];
    snprintf(l, sizeof l, "%s/L", dir);
    snprintf(r, sizeof r, "%s/R", dir);
    assert_int_equal(mkdir(l, 0700), 0);
    assert_int_equal(mkdir(r, 0700), 0);
    DIR *d = opendir(DICE_DIR);
    assert_non_null(d);
    int pairs = 0;
    struct dirent *e;
    while ((e = readdir(d)) != NULL) {
        const char *suffix = strstr(e->d_name, "_0.jpeg");
        if (!suffix || strcmp(suffix, "_0.jpeg") != 0)
            continue;
        const int stem = (int)(suffix - e->d_name);
        char src[1024], dst[1024];
        snprintf(src, sizeof src, "%s/%s", DICE_DIR, e->d_name);
        snprintf(dst, sizeof dst, "%s/%.*s.jpeg", l, stem, e->d_name);
        assert_int_equal(symlink(src, dst), 0);
        snprintf(src, sizeof src, "%s/%.*s_1.jpeg", DICE_DIR, stem, e->d_name);
        snprintf(dst, sizeof dst, "%s/%.*s.jpeg", r, stem, e->d_name);
        assert_int_equal(access(src, R_OK), 0);
        assert_int_equal(symlink(src, dst), 0);
        pairs++;
    }
    closedir(d);
    return pairs;
}

/* The whole set calibrates with every pair and a reprojection RMS under DICe's bound, overall
 * and per camera. k3 is fixed: at this narrow field of view (fx about 12400 px over 2448 px) it
 * is not determined (free, it comes out near -570 with a sigma near 180) and the joint fit then
 * needs more than the default 100 iterations (NOCONVERGE). */
static void test_cli_real_dice_stereo(void **state)
{
    (void)state;
    char dir[] = "/tmp/rigcal_cli_real_XXXXXX";
    assert_non_null(mkdtemp(dir));
    const int pairs = link_pairs(dir);
    assert_int_equal(pairs, 14);
    char args[1024], rig_path[128];
    snprintf(rig_path, sizeof rig_path, "%s/rig.yaml", dir);
    snprintf(args, sizeof args, "stereo --fix k3 --target '%s' -o '%s' '%s/L' '%s/R'", DICE_TARGET,
             rig_path, dir, dir);
    static run_t r;
    run(&r, args);
    printf("%s", r.out);
    if (r.status != 0)
        fail_msg("rigcal stereo exited %d: %s", r.status, r.err);
    rigcal_rig_t rig;
    rigcal_rig_info_t info;
    rigcal_file_error_t err;
    assert_int_equal(rigcal_rig_load(&rig, &info, &err, rig_path), RIGCAL_STATUS_OK);
    printf("dice: %d pairs, rms %.4f px (left %.4f, right %.4f), epipolar %.4f px\n",
           (int)info.n_pairs, rig.rms_px, info.rms_left_px, info.rms_right_px,
           info.epipolar_rms_px);
    assert_true(info.n_pairs >= DICE_MIN_PAIRS);
    assert_true(rig.rms_px < DICE_MAX_RMS_PX);
    assert_true(info.rms_left_px < DICE_MAX_RMS_PX && info.rms_right_px < DICE_MAX_RMS_PX);
    snprintf(args, sizeof args, "rm -rf '%s'", dir);
    assert_int_equal(system(args), 0);
}

int main(void)
{
    if (access(DICE_DIR, R_OK) != 0) {
        printf("skipped: %s is absent\n", DICE_DIR);
        return 77;
    }
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_cli_real_dice_stereo),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
