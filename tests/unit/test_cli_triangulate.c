/* SPDX-License-Identifier: MIT */
/* rigcal triangulate: points from a saved rig, line numbers for bad lines, refused rig files. */
#include "cli_run.h"

#include <math.h>
#include <unistd.h>

#include "rigcal/rigfile.h"
#include "rigcal/triangulate.h"

typedef struct {
    char dir[64];       /* a fresh folder per test */
    char rig[128];      /* a rig file rigcal wrote */
    rigcal_rig_t truth; /* what it holds */
} fixture_t;

static void read_all(char *buf, size_t size, const char *path)
{
    FILE *f = fopen(path, "r");
    assert_non_null(f);
    size_t n = fread(buf, 1, size - 1, f);
    buf[n] = '\0';
    fclose(f);
}

/* Runs `rigcal triangulate ARGS` with standard input from `stdin_path` (NULL: /dev/null). */
static void run_triangulate(run_t *r, const char *args, const char *stdin_path)
{
    char cmd[1024];
    snprintf(cmd, sizeof cmd, "triangulate %s", args);
    run_with_stdin(r, cmd, stdin_path ? stdin_path : "/dev/null");
}

static void write_text(const char *path, const char *text)
{
    FILE *f = fopen(path, "w");
    assert_non_null(f);
    fputs(text, f);
    assert_int_equal(fclose(f), 0);
}

static int setup(void **state)
{
    fixture_t *fx = calloc(1, sizeof *fx);
    assert_non_null(fx);
    strcpy(fx->dir, "/tmp/rigcal_cli_tri_XXXXXX");
    assert_non_null(mkdtemp(fx->dir));
    snprintf(fx->rig, sizeof fx->rig, "%s/rig.yaml", fx->dir);
    rigcal_rig_t *rig = &fx->truth;
    memset(rig, 0, sizeof *rig);
    assert_int_equal(
        rigcal_camera_init(&rig->left, RIGCAL_MODEL_BROWN5, 1280, 960, 1100, 1098, 640.5, 479.0),
        RIGCAL_STATUS_OK);
    assert_int_equal(
        rigcal_camera_init(&rig->right, RIGCAL_MODEL_BROWN5, 1280, 960, 1104, 1103, 636.0, 483.5),
        RIGCAL_STATUS_OK);
    rig->left.dist[0] = -0.2;
    rig->left.dist[1] = 0.06;
    rig->right.dist[0] = -0.18;
    rig->right.dist[1] = 0.05;
    const double rt[6] = {0.003, -0.01, 0.002, -120, 0.3, 0.8};
    memcpy(rig->rt_right_left, rt, sizeof rt);
    assert_int_equal(rigcal_rig_derive(rig), RIGCAL_STATUS_OK);
    rigcal_file_error_t err;
    assert_int_equal(rigcal_rig_save(&err, fx->rig, rig, NULL), RIGCAL_STATUS_OK);
    *state = fx;
    return 0;
}

static int teardown(void **state)
{
    fixture_t *fx = *state;
    char cmd[128];
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", fx->dir);
    assert_int_equal(system(cmd), 0);
    free(fx);
    return 0;
}

/* Pixels of a left-frame point in both cameras of the fixture's rig. */
static void pixels_of(double ul[2], double ur[2], const fixture_t *fx, const double p[3])
{
    double pr[3];
    rigcal_pose_transform(pr, NULL, NULL, fx->truth.rt_right_left, p);
    assert_int_equal(rigcal_camera_project(ul, NULL, NULL, &fx->truth.left, p), RIGCAL_STATUS_OK);
    assert_int_equal(rigcal_camera_project(ur, NULL, NULL, &fx->truth.right, pr), RIGCAL_STATUS_OK);
}

static const double points[4][3] = {
    {0, 0, 800}, {-150, 90, 1200}, {210, -120, 600}, {40, 30, 1500}};

/* Every method gives the points back from a file and from standard input, one line each,
 * comments and blank lines skipped. */
static void test_cli_triangulate_recovers_points(void **state)
{
    fixture_t *fx = *state;
    char input[192], text[4096];
    snprintf(input, sizeof input, "%s/pairs.txt", fx->dir);
    size_t len = (size_t)snprintf(text, sizeof text, "# uL vL uR vR\n\n");
    for (int i = 0; i < 4; ++i) {
        double ul[2], ur[2];
        pixels_of(ul, ur, fx, points[i]);
        len += (size_t)snprintf(text + len, sizeof text - len, "%.17g %.17g\t%.17g %.17g\n", ul[0],
                                ul[1], ur[0], ur[1]);
    }
    write_text(input, text);
    static run_t r;
    const char *const methods[] = {"", "--method optimal", "--method linear", "--method midpoint"};
    for (int m = 0; m < 4; ++m) {
        for (int use_stdin = 0; use_stdin < 2; ++use_stdin) {
            char args[512];
            snprintf(args, sizeof args, "--rig '%s' %s %s", fx->rig, methods[m],
                     use_stdin ? "" : input);
            run_triangulate(&r, args, use_stdin ? input : NULL);
            assert_int_equal(r.status, 0);
            assert_string_equal(r.err, "");
            const char *p = r.out;
            for (int i = 0; i < 4; ++i) {
                double x[4];
                int used = 0;
                assert_int_equal(
                    sscanf(p, "%lf %lf %lf %lf\n%n", &x[0], &x[1], &x[2], &x[3], &used), 4);
                p += used;
                /* Printed to 1e-6: the point within rounding of the print, error ~0. */
                for (int j = 0; j < 3; ++j)
                    assert_true(fabs(x[j] - points[i][j]) <= 2e-6);
                assert_true(x[3] >= 0 && x[3] <= 2e-6);
            }
            assert_string_equal(p, "");
        }
    }
}

/* A malformed line is reported with its line number, prints NaNs in its place, and the lines
 * after it are still triangulated; the exit status says the input was malformed. A point that
 * cannot be triangulated (a direction: parallel rays) likewise, with status 1 alone. */
static void test_cli_triangulate_bad_lines(void **state)
{
    fixture_t *fx = *state;
    double ul[2], ur[2], dl[2], dr[2];
    pixels_of(ul, ur, fx, points[1]);
    /* The image of a direction: a point so far away that the rays are parallel. */
    const double far[3] = {0.1 * 1e15, 0.05 * 1e15, 1e15};
    pixels_of(dl, dr, fx, far);
    char input[192], text[4096];
    snprintf(input, sizeof input, "%s/bad.txt", fx->dir);
    snprintf(text, sizeof text,
             "%.17g %.17g %.17g %.17g\n"
             "1 2 3\n"
             "1 2 3 x\n"
             "%.17g %.17g %.17g %.17g\n"
             "1 2 3 4 5\n"
             "nan 1 2 3\n"
             "%.17g %.17g %.17g %.17g",
             ul[0], ul[1], ur[0], ur[1], dl[0], dl[1], dr[0], dr[1], ul[0], ul[1], ur[0], ur[1]);
    write_text(input, text);
    static run_t r;
    char args[512];
    snprintf(args, sizeof args, "--rig '%s' '%s'", fx->rig, input);
    run_triangulate(&r, args, NULL);
    assert_int_equal(r.status, 3);
    char lines[7][128];
    const char *p = r.out;
    for (int i = 0; i < 7; ++i) {
        int used = 0;
        assert_int_equal(sscanf(p, "%127[^\n]\n%n", lines[i], &used), 1);
        p += used;
    }
    assert_string_equal(p, "");
    for (int i = 1; i < 6; ++i)
        assert_string_equal(lines[i], "nan nan nan nan");
    double x[4];
    assert_int_equal(sscanf(lines[6], "%lf %lf %lf %lf", &x[0], &x[1], &x[2], &x[3]), 4);
    assert_true(fabs(x[2] - points[1][2]) < 1e-5);
    /* Each bad line is named by its number; the parallel rays by theirs. */
    char where[256];
    for (int line = 2; line <= 6; ++line) {
        snprintf(where, sizeof where, "%s:%d: %s", input, line,
                 line == 4 ? "not triangulated" : "malformed line");
        assert_non_null(strstr(r.err, where));
    }
    snprintf(where, sizeof where, "%s:1:", input);
    assert_null(strstr(r.err, where));
    snprintf(where, sizeof where, "%s:7:", input);
    assert_null(strstr(r.err, where));

    /* Only a point that cannot be triangulated: status 1. */
    snprintf(text, sizeof text, "%.17g %.17g %.17g %.17g\n%.17g %.17g %.17g %.17g\n", dl[0], dl[1],
             dr[0], dr[1], ul[0], ul[1], ur[0], ur[1]);
    write_text(input, text);
    run_triangulate(&r, args, NULL);
    assert_int_equal(r.status, 1);
    assert_non_null(strstr(r.out, "nan nan nan nan\n"));
    snprintf(where, sizeof where, "%s:1: not triangulated", input);
    assert_non_null(strstr(r.err, where));
}

/* Bad command lines and rig files that must not be used: a status and a message naming them,
 * nothing on standard output. */
static void test_cli_triangulate_refuses_bad_rig_and_options(void **state)
{
    fixture_t *fx = *state;
    static run_t r;
    char args[512];
    run_triangulate(&r, "", NULL);
    assert_int_equal(r.status, 2);
    assert_non_null(strstr(r.err, "--rig"));
    snprintf(args, sizeof args, "--rig '%s' --method best", fx->rig);
    run_triangulate(&r, args, NULL);
    assert_int_equal(r.status, 2);
    assert_non_null(strstr(r.err, "best"));
    snprintf(args, sizeof args, "--rig '%s' a b", fx->rig);
    run_triangulate(&r, args, NULL);
    assert_int_equal(r.status, 2);
    snprintf(args, sizeof args, "--rig '%s' '%s/missing.txt'", fx->rig, fx->dir);
    run_triangulate(&r, args, NULL);
    assert_int_equal(r.status, 3);
    assert_non_null(strstr(r.err, "missing.txt"));
    assert_string_equal(r.out, "");

    /* A missing rig file, and one edited after it was written (checksum). */
    snprintf(args, sizeof args, "--rig '%s/none.yaml'", fx->dir);
    run_triangulate(&r, args, NULL);
    assert_int_equal(r.status, 3);
    assert_non_null(strstr(r.err, "none.yaml"));
    char text[65536], edited[192];
    read_all(text, sizeof text, fx->rig);
    char *k = strstr(text, "1100");
    assert_non_null(k);
    k[3] = '1';
    snprintf(edited, sizeof edited, "%s/edited.yaml", fx->dir);
    write_text(edited, text);
    snprintf(args, sizeof args, "--rig '%s'", edited);
    run_triangulate(&r, args, NULL);
    assert_int_equal(r.status, 3);
    assert_non_null(strstr(r.err, "edited.yaml"));
    assert_string_equal(r.out, "");
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test_setup_teardown(test_cli_triangulate_recovers_points, setup, teardown),
        cmocka_unit_test_setup_teardown(test_cli_triangulate_bad_lines, setup, teardown),
        cmocka_unit_test_setup_teardown(test_cli_triangulate_refuses_bad_rig_and_options, setup,
                                        teardown),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
