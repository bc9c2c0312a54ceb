/* SPDX-License-Identifier: MIT */
/* rigcal stereo on real photos: the DICe stereo set of shared/real (a dot plate larger than the
 * view, located through its donut markers). Skipped when the photos are absent. */
#include "cli_run.h"

#include <math.h>
#include <unistd.h>

#include "rigcal/rigfile.h"

#define DICE_DIR RIGCAL_SHARED_REAL "/dice_stereo_donutdots_3p5mm"
#define DICE_TARGET RIGCAL_TESTS_UNIT "/../targets/dice_donutdots_3p5mm.txt"

/* DICe's stereo test (tests/component/opencv/DICe_TestCalibration.cpp, see the set's SOURCE.md)
 * accepts a stereo calibration RMS below 0.75 px, from pairs 1..13 of these 14. */
#define DICE_MAX_RMS_PX 0.75
#define DICE_MIN_PAIRS 13

/* All 14 pairs are read and at least DICe's 13 used, with a reprojection RMS under its bound,
 * overall and per camera. k3 is fixed: at this narrow field of view (fx about 12400 px over
 * 2448 px) it is not determined (free, it comes out near -570 with a sigma near 180) and the
 * joint fit then needs more than the default 100 iterations (NOCONVERGE). */
static void test_cli_real_dice_stereo(void **state)
{
    (void)state;
    char dir[] = "/tmp/rigcal_cli_real_XXXXXX";
    assert_non_null(mkdtemp(dir));
    char args[1024], rig_path[128];
    snprintf(rig_path, sizeof rig_path, "%s/rig.yaml", dir);
    /* CalB-sys2-NNNN_0.jpeg left, _1 right (DICe's stereo_left/right_suffix). */
    snprintf(args, sizeof args, "stereo --fix k3 --suffixes _0,_1 --target '%s' -o '%s' '%s'",
             DICE_TARGET, rig_path, DICE_DIR);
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
    assert_non_null(strstr(r.out, "rig: 14 pairs given"));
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
