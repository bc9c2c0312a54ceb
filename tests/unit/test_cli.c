/* SPDX-License-Identifier: MIT */
/* The rigcal program's command line: help for every command, unknown options and commands refused.
 */
#include <math.h>
#include <unistd.h>

#include "cli_run.h"
#include "rigcal/rigfile.h"
#include "test_calib_synth.h"

/* The command names listed under "commands:" in `rigcal --help`. */
static int list_commands(char names[][32], int max)
{
    static run_t r;
    run(&r, "--help");
    assert_int_equal(r.status, 0);
    const char *p = strstr(r.out, "commands:\n");
    assert_non_null(p);
    p += strlen("commands:\n");
    int n = 0;
    while (n < max && p[0] == ' ' && p[1] == ' ') {
        sscanf(p, "%31s", names[n++]);
        p = strchr(p, '\n');
        if (!p)
            break;
        p++;
    }
    return n;
}

static void test_cli_every_command_has_help(void **state)
{
    (void)state;
    char names[32][32];
    int n = list_commands(names, 32);
    assert_true(n >= 2);
    static run_t r;
    for (int i = 0; i < n; i++) {
        char args[64];
        snprintf(args, sizeof args, "%.31s --help", names[i]);
        run(&r, args);
        assert_int_equal(r.status, 0);
        assert_non_null(strstr(r.out, "usage: rigcal"));
        assert_non_null(strstr(r.out, names[i]));
    }
}

static void test_cli_unknown_option_is_an_error(void **state)
{
    (void)state;
    char names[32][32];
    int n = list_commands(names, 32);
    static run_t r;
    for (int i = 0; i < n; i++) {
        char args[96];
        snprintf(args, sizeof args, "%.31s --no-such-option", names[i]);
        run(&r, args);
        assert_int_equal(r.status, 2);
        assert_non_null(strstr(r.err, "--no-such-option"));
        assert_string_equal(r.out, "");
    }
}

static void test_cli_unknown_command_and_no_command(void **state)
{
    (void)state;
    static run_t r;
    run(&r, "frobnicate");
    assert_int_equal(r.status, 2);
    assert_non_null(strstr(r.err, "frobnicate"));
    run(&r, "");
    assert_int_equal(r.status, 2);
    assert_non_null(strstr(r.err, "usage: rigcal"));
}

/* ---- rigcal validate ---------------------------------------------------------------------- */

/* Writes views of `p` as `rigcal detect --json` lines for the target agrid:11x4:20:5 (the synth
 * grid shifted by (70, 100) mm: the same plane, so only the poses differ). */
static void write_detections(const char *path, const synth_problem_t *p)
{
    FILE *f = fopen(path, "w");
    assert_non_null(f);
    for (size_t v = 0; v < p->n_views; v++) {
        fprintf(f, "{\"image\": \"view%zu.png\", \"width\": %d, \"height\": %d, \"points\": [", v,
                (int)p->views[v].width, (int)p->views[v].height);
        for (size_t i = 0; i < p->views[v].n_points; i++) {
            const rigcal_calib_point_t *q = &p->views[v].points[i];
            fprintf(f, "%s{\"id\": %d, \"target\": [%.17g, %.17g], \"centre\": [%.17g, %.17g]}",
                    i ? ", " : "", (int)q->id, q->target[0] + 70, q->target[1] + 100, q->uv[0],
                    q->uv[1]);
        }
        fprintf(f, "]}\n");
    }
    fclose(f);
}

/* A known set: the wide-angle brown5 camera (fx = fy when `square`), `n_views` views, detections
 * with Gaussian noise 0.2 px, written to `path`. */
static void make_set(const char *path, size_t n_views, int square, rigcal_camera_t *truth)
{
    synth_problem_t *p = calloc(1, sizeof *p);
    assert_non_null(p);
    synth_rng_t rng = {4242};
    synth_camera_brown5(&p->camera);
    if (square)
        p->camera.fy = p->camera.fx;
    synth_target_grid(p);
    synth_random_views(p, &rng, n_views, 0.3, 1.0);
    synth_project(p, &rng, 0.2);
    write_detections(path, p);
    if (truth)
        *truth = p->camera;
    free(p);
}

/* The measured and predicted spread of row `name` at the first level, from the noise table. */
static int table_row(double *measured, double *predicted, const char *out, const char *kind,
                     const char *name)
{
    const char *t = strstr(out, kind);
    if (!t)
        return -1;
    char key[32];
    snprintf(key, sizeof key, "\n%-8s", name);
    const char *r = strstr(t, key);
    if (!r)
        return -1;
    return sscanf(r + strlen(key), " %lf (%lf)", measured, predicted) == 2 ? 0 : -1;
}

static void test_cli_validate_spread_matches_covariance(void **state)
{
    (void)state;
    char path[] = "/tmp/rigcal_validate_XXXXXX";
    int fd = mkstemp(path);
    assert_true(fd >= 0);
    close(fd);
    make_set(path, 10, 0, NULL);
    static run_t r;
    char args[512];
    /* Plain least squares: the covariance J^T J describes that estimator; the spread of 60
     * trials estimates a standard deviation to about 10 %. */
    snprintf(args, sizeof args,
             "validate --target agrid:11x4:20:5 --detections %s --tests noise --sigmas 0.5 "
             "--trials 60 --loss squared --seed 7",
             path);
    run(&r, args);
    assert_int_equal(r.status, 0);
    static const char *const rows[] = {"fx", "fy", "cx", "cy", "k1",
                                       "k2", "p1", "p2", "k3", "centres"};
    for (int kind = 0; kind < 2; kind++)
        for (size_t i = 0; i < sizeof rows / sizeof rows[0]; i++) {
            double m = 0, pr = 0;
            assert_int_equal(
                table_row(&m, &pr, r.out, kind ? "uniform noise" : "gaussian noise", rows[i]), 0);
            assert_true(pr > 0);
            assert_true(m > pr / 1.5 && m < pr * 1.5);
        }
    /* The same seed gives the same output; another seed other trials (short runs). */
    static run_t again;
    char first[sizeof r.out];
    for (int k = 0; k < 3; k++) {
        snprintf(args, sizeof args,
                 "validate --target agrid:11x4:20:5 --detections %s --tests noise --sigmas 0.5 "
                 "--trials 4 --seed %d",
                 path, k < 2 ? 7 : 8);
        run(&again, args);
        assert_int_equal(again.status, 0);
        if (k == 0)
            memcpy(first, again.out, sizeof first);
        else if (k == 1)
            assert_string_equal(again.out, first);
        else
            assert_string_not_equal(again.out, first);
    }
    remove(path);
}

static void test_cli_validate_known_focal_and_reference(void **state)
{
    (void)state;
    char path[] = "/tmp/rigcal_validate_XXXXXX";
    int fd = mkstemp(path);
    assert_true(fd >= 0);
    close(fd);
    rigcal_camera_t truth;
    make_set(path, 8, 1, &truth);
    char ref[64];
    snprintf(ref, sizeof ref, "%s.yaml", path);
    rigcal_file_error_t err;
    assert_int_equal(rigcal_camera_file_save(&err, ref, &truth, NULL), RIGCAL_STATUS_OK);
    static run_t r;
    char args[512];
    snprintf(args, sizeof args,
             "validate --target agrid:11x4:20:5 --detections %s --tests known --focal %.17g "
             "--free focal --reference %s",
             path, truth.fx, ref);
    run(&r, args);
    assert_int_equal(r.status, 0);
    /* The freed focal length comes back within a few of its sigmas of the known value. */
    const char *p = strstr(r.out, "known focal length");
    assert_non_null(p);
    for (int k = 0; k < 2; k++) {
        p = strstr(p, k ? "\n  fy " : "\n  fx ");
        assert_non_null(p);
        double v, sigma, e, z;
        assert_int_equal(
            sscanf(p + 6, "%lf px, sigma %lf: error %lf px = %lf sigma", &v, &sigma, &e, &z), 4);
        assert_true(fabs(v - truth.fx) < 1.0);
        assert_true(fabs(z) < 4);
    }
    /* Against the true camera every parameter is within a few sigmas; against one whose focal
     * length is 2 % off, fx is many sigmas off and the projections differ more. */
    static const char *const names[] = {"fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"};
    double rms_true = 0, rms_off = 0;
    for (int pass = 0; pass < 2; pass++) {
        if (pass) {
            rigcal_camera_t off = truth;
            off.fx *= 1.02;
            assert_int_equal(rigcal_camera_file_save(&err, ref, &off, NULL), RIGCAL_STATUS_OK);
            run(&r, args);
            assert_int_equal(r.status, 0);
        }
        const char *t = strstr(r.out, "reference camera");
        assert_non_null(t);
        for (size_t i = 0; i < sizeof names / sizeof names[0]; i++) {
            char key[16];
            snprintf(key, sizeof key, "\n  %-6s", names[i]);
            const char *row = strstr(t, key);
            assert_non_null(row);
            double ref_v, fit_v, diff, sigma, z;
            assert_int_equal(
                sscanf(row + strlen(key), "%lf %lf %lf %lf %lf", &ref_v, &fit_v, &diff, &sigma, &z),
                5);
            if (pass && i == 0)
                assert_true(fabs(z) > 10);
            else
                assert_true(fabs(z) < 4);
        }
        p = strstr(t, "projection difference over the image");
        assert_non_null(p);
        assert_int_equal(sscanf(strstr(p, "rms") + 3, "%lf", pass ? &rms_off : &rms_true), 1);
    }
    assert_true(rms_off > 2 * rms_true);
    remove(ref);
    remove(path);
}

static void test_cli_validate_leave_one_out_and_subsets(void **state)
{
    (void)state;
    char path[] = "/tmp/rigcal_validate_XXXXXX";
    int fd = mkstemp(path);
    assert_true(fd >= 0);
    close(fd);
    make_set(path, 6, 0, NULL);
    char svg[64];
    snprintf(svg, sizeof svg, "%s.svg", path);
    static run_t r;
    char args[512];
    snprintf(args, sizeof args,
             "validate --target agrid:11x4:20:5 --detections %s --tests noise,loo,subsets "
             "--sigmas 0.1,1 --trials 5 --subset-trials 5 --svg %s",
             path, svg);
    run(&r, args);
    assert_int_equal(r.status, 0);
    const char *p = strstr(r.out, "leave one view out: 6 of 6 refits");
    assert_non_null(p);
    double in = 0, out = 0;
    assert_int_equal(sscanf(strstr(p, "in the fit") + 10, "%lf px, left out %lf", &in, &out), 2);
    /* Noise of 0.2 px: a view predicted by the others is about as good as fitted with them. */
    assert_true(in > 0.1 && in < 0.3);
    assert_true(out >= 0.9 * in && out < 2 * in);
    p = strstr(r.out, "\n0.5 ");
    assert_non_null(p);
    char ok[16] = "";
    double fit_rms = 0, held_out = 0;
    assert_int_equal(sscanf(p, "%*s %15s %lf %lf", ok, &fit_rms, &held_out), 3);
    assert_string_equal(ok, "5/5");
    assert_true(held_out > fit_rms && held_out < 2 * fit_rms);
    FILE *f = fopen(svg, "r");
    assert_non_null(f);
    char head[4096];
    size_t n = fread(head, 1, sizeof head - 1, f);
    head[n] = '\0';
    fclose(f);
    assert_non_null(strstr(head, "<svg"));
    assert_non_null(strstr(head, "polyline"));
    remove(svg);
    remove(path);
}

/* rigcal calibrate records per-view RMS, point counts, outliers and its source in the file. */
static void test_cli_calibrate_file_has_views_and_outliers(void **state)
{
    (void)state;
    char path[] = "/tmp/rigcal_validate_XXXXXX";
    int fd = mkstemp(path);
    assert_true(fd >= 0);
    close(fd);
    synth_problem_t *p = calloc(1, sizeof *p);
    assert_non_null(p);
    synth_rng_t rng = {99};
    synth_camera_brown5(&p->camera);
    synth_target_grid(p);
    synth_random_views(p, &rng, 6, 0.3, 1.0);
    synth_project(p, &rng, 0.1);
    /* One detection 25 px off: a wrong centre the fit must flag. */
    p->points[3][7].uv[0] += 25;
    const int32_t bad_id = p->points[3][7].id;
    write_detections(path, p);
    char cam[64];
    snprintf(cam, sizeof cam, "%s.yaml", path);
    static run_t r;
    char args[512];
    snprintf(args, sizeof args, "calibrate --target agrid:11x4:20:5 --detections %s -o %s", path,
             cam);
    run(&r, args);
    assert_int_equal(r.status, 0);
    rigcal_camera_t back;
    rigcal_camera_info_t info;
    rigcal_file_error_t err;
    assert_int_equal(rigcal_camera_file_load(&back, &info, &err, cam), RIGCAL_STATUS_OK);
    assert_int_equal(info.n_views, 6);
    assert_int_equal(info.n_view_rms, 6);
    for (int v = 0; v < 6; v++) {
        assert_int_equal(info.view_points[v], (int)p->views[v].n_points);
        assert_true(info.view_rms_px[v] > 0.05 && info.view_rms_px[v] < 0.3);
    }
    assert_int_equal(info.n_outliers, 1);
    assert_int_equal(info.n_outliers_listed, 1);
    assert_int_equal(info.outliers[0].view, 3);
    assert_int_equal(info.outliers[0].id, bad_id);
    assert_true(info.outliers[0].residual_px > 20 && info.outliers[0].residual_px < 30);
    assert_non_null(strstr(info.source, "6 views"));
    assert_non_null(strstr(info.source, "view0.png"));
    free(p);
    remove(cam);
    remove(path);
}

/* rigcal calibrate on bad input: a status, a message naming the problem, and no camera file.
 * Each case edits one line or one view of a good set. */
static void test_cli_calibrate_bad_input_writes_no_file(void **state)
{
    (void)state;
    char path[] = "/tmp/rigcal_calbad_XXXXXX";
    int fd = mkstemp(path);
    assert_true(fd >= 0);
    close(fd);
    char cam[64];
    snprintf(cam, sizeof cam, "%s.yaml", path);
    synth_problem_t *p = calloc(1, sizeof *p);
    assert_non_null(p);
    synth_camera_brown5(&p->camera);
    synth_target_grid(p);
    static run_t r;
    char args[512];
    snprintf(args, sizeof args, "calibrate --target agrid:11x4:20:5 --detections %s -o %s", path,
             cam);
    for (int c = 0; c < 5; c++) {
        synth_rng_t rng = {(uint64_t)(300 + c)};
        synth_random_views(p, &rng, 6, 0.3, 1.0);
        if (c == 3) { /* every view parallel to the first */
            for (size_t v = 1; v < p->n_views; v++)
                memcpy(p->rt[v], p->rt[0], sizeof(double[3]));
        }
        synth_project(p, &rng, 0.1);
        if (c == 0) /* one image of another size */
            p->views[2].width = 640;
        if (c == 1) /* a NaN detection (printed "nan": JSON has none, the line is malformed) */
            p->points[3][5].uv[0] = NAN;
        if (c == 2) /* too few views for the model */
            p->n_views = 1;
        if (c == 4) { /* one view identified wrongly throughout: ids in reverse order */
            const size_t n = p->views[1].n_points;
            for (size_t i = 0; i < n / 2; i++) {
                rigcal_calib_point_t t = p->points[1][i];
                p->points[1][i].uv[0] = p->points[1][n - 1 - i].uv[0];
                p->points[1][i].uv[1] = p->points[1][n - 1 - i].uv[1];
                p->points[1][n - 1 - i].uv[0] = t.uv[0];
                p->points[1][n - 1 - i].uv[1] = t.uv[1];
            }
        }
        write_detections(path, p);
        remove(cam);
        run(&r, args);
        static const int status[] = {4, 3, 4, 4, 4};
        static const char *const says[] = {"one size", ":4:", "too few views", "focal", "view 1"};
        if (r.status != status[c] || !strstr(r.err, says[c]))
            fail_msg("case %d: status %d, stderr: %s", c, r.status, r.err);
        assert_int_equal(access(cam, F_OK), -1);
    }
    free(p);
    remove(path);
}

/* A wide-angle lens (k1 -0.35) close up: the re-detection identifies through the fitted lens
 * and uses every view. (Without a lens model the bent lattice of two views, w1 and w4, was not
 * placed on the target until the lattice's verify also took a quadratic, issue 3: now the first
 * fit has every view too, and round 1 re-detects them all through the lens.) */
static void test_cli_calibrate_redetects_through_the_lens(void **state)
{
    (void)state;
    char dir[] = "/tmp/rigcal_wide_XXXXXX";
    assert_non_null(mkdtemp(dir));
    static const char *const looks[] = {"200,10,0,0",    "210,35,90,20", "190,50,180,40",
                                        "220,60,270,60", "200,40,45,80", "230,65,135,100"};
    static run_t r;
    char args[1024];
    for (int i = 0; i < 6; i++) {
        snprintf(args, sizeof args,
                 "render --target agrid:11x4:20:9 --width 640 --height 480 --fx 350 --fy 350.75 "
                 "--dist -0.35,0.12,0.0006,-0.0004,0 --look %s --blur 1 --noise 3 --vignetting "
                 "0.3 --gradient 0.3 -o %s/w%d.png",
                 looks[i], dir, i);
        run(&r, args);
        assert_int_equal(r.status, 0);
    }
    snprintf(args, sizeof args, "calibrate --target agrid:11x4:20:9 -o %s/cam.yaml %s/w*.png", dir,
             dir);
    run(&r, args);
    assert_int_equal(r.status, 0);
    assert_non_null(strstr(r.err, "fitting brown5 to 6 views"));
    assert_non_null(strstr(r.err, "round 1: 6 views"));
    char path[128];
    snprintf(path, sizeof path, "%s/cam.yaml", dir);
    rigcal_camera_t cam;
    rigcal_camera_info_t info;
    rigcal_file_error_t err;
    assert_int_equal(rigcal_camera_file_load(&cam, &info, &err, path), RIGCAL_STATUS_OK);
    assert_int_equal(info.n_views, 6);
    assert_true(fabs(cam.fx - 350) < 5 * info.sigma[0]);
    assert_true(fabs(cam.dist[0] + 0.35) < 5 * info.sigma[5]);
    snprintf(args, sizeof args, "rm -rf '%s'", dir);
    assert_int_equal(system(args), 0);
}

static void test_cli_validate_bad_input(void **state)
{
    (void)state;
    char path[] = "/tmp/rigcal_validate_XXXXXX";
    int fd = mkstemp(path);
    assert_true(fd >= 0);
    close(fd);
    make_set(path, 2, 0, NULL);
    static run_t r;
    char args[512];
    /* Two views: nothing left to fit after leaving one out. */
    snprintf(args, sizeof args, "validate --target agrid:11x4:20:5 --detections %s --tests loo",
             path);
    run(&r, args);
    assert_int_equal(r.status, 4);
    assert_non_null(strstr(r.err, "at least 3 views, 2 given"));
    /* A freed focal length needs its known value. */
    snprintf(args, sizeof args,
             "validate --target agrid:11x4:20:5 --detections %s --free focal --tests known", path);
    run(&r, args);
    assert_int_equal(r.status, 2);
    assert_non_null(strstr(r.err, "--focal"));
    snprintf(args, sizeof args, "validate --target agrid:11x4:20:5 --detections %s --sigmas 1,0.5",
             path);
    run(&r, args);
    assert_int_equal(r.status, 2);
    assert_non_null(strstr(r.err, "--sigmas"));
    snprintf(args, sizeof args, "validate --target agrid:11x4:20:5 --detections %s --tests fast",
             path);
    run(&r, args);
    assert_int_equal(r.status, 2);
    assert_non_null(strstr(r.err, "'fast'"));
    /* Detections that are not on the target, and a file that is not there. */
    snprintf(args, sizeof args, "validate --target agrid:11x4:25:5 --detections %s", path);
    run(&r, args);
    assert_int_equal(r.status, 3);
    assert_non_null(strstr(r.err, "not on target"));
    run(&r, "validate --target agrid:11x4:20:5 --detections /nonexistent/d.jsonl");
    assert_int_equal(r.status, 3);
    assert_non_null(strstr(r.err, "/nonexistent/d.jsonl"));
    /* An SVG that cannot be written is an error, after the tables. */
    snprintf(args, sizeof args,
             "validate --target agrid:11x4:20:5 --detections %s --tests noise --trials 2 "
             "--sigmas 0.1 --svg /nonexistent/plot.svg",
             path);
    run(&r, args);
    assert_int_equal(r.status, 4);
    assert_non_null(strstr(r.err, "/nonexistent/plot.svg"));
    remove(path);
}

/* `detect --json` says whether the ids came from the symmetric convention: yes for a plain grid
 * (2-fold symmetric), no for the five-circle target. */
static void test_cli_detect_json_orientation_by_convention(void **state)
{
    (void)state;
    static run_t r;
    char img[] = "/tmp/rigcal_cli_grid_XXXXXX.png";
    int fd = mkstemps(img, 4);
    assert_true(fd >= 0);
    close(fd);
    char args[512];
    snprintf(args, sizeof args, "render --target grid:4x5:20:6 --look 500,10,0,0 -o %s", img);
    run(&r, args);
    assert_int_equal(r.status, 0);
    snprintf(args, sizeof args, "detect --json --target grid:4x5:20:6 %s", img);
    run(&r, args);
    assert_int_equal(r.status, 0);
    assert_non_null(strstr(r.out, "\"orientation_by_convention\":true"));
    assert_non_null(strstr(r.out, "\"symmetry_order\":2"));
    snprintf(args, sizeof args, "detect --target grid:4x5:20:6 %s", img);
    run(&r, args);
    assert_non_null(strstr(r.out, "orientation by convention"));
    remove(img);
    char json[sizeof img + 8];
    snprintf(json, sizeof json, "%.*s.json", (int)(strlen(img) - 4), img);
    remove(json);
    snprintf(args, sizeof args, "detect --json --target cumcm2008 %s/cumcm2008/frame0.png",
             RIGCAL_FIXTURES);
    run(&r, args);
    assert_int_equal(r.status, 0);
    assert_non_null(strstr(r.out, "\"orientation_by_convention\":false"));
    assert_non_null(strstr(r.out, "\"symmetry_order\":1"));
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_cli_every_command_has_help),
        cmocka_unit_test(test_cli_unknown_option_is_an_error),
        cmocka_unit_test(test_cli_unknown_command_and_no_command),
        cmocka_unit_test(test_cli_detect_json_orientation_by_convention),
        cmocka_unit_test(test_cli_validate_spread_matches_covariance),
        cmocka_unit_test(test_cli_validate_known_focal_and_reference),
        cmocka_unit_test(test_cli_validate_leave_one_out_and_subsets),
        cmocka_unit_test(test_cli_calibrate_file_has_views_and_outliers),
        cmocka_unit_test(test_cli_calibrate_bad_input_writes_no_file),
        cmocka_unit_test(test_cli_calibrate_redetects_through_the_lens),
        cmocka_unit_test(test_cli_validate_bad_input),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
