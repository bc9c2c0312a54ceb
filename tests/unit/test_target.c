/* SPDX-License-Identifier: MIT */
/* Targets: layouts against their formulas, specs, target files, the malformed corpus, limits. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <dirent.h>
#include <locale.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "rigcal/target.h"

/* The corpus and the example files live next to this source. */
static void source_relative(char *buf, size_t size, const char *rel)
{
    const char *file = __FILE__;
    const char *slash = strrchr(file, '/');
    size_t dir = slash ? (size_t)(slash - file) : 0;
    snprintf(buf, size, "%.*s/%s", (int)dir, slash ? file : ".", rel);
}

static rigcal_target_t *must_spec(const char *spec)
{
    rigcal_target_t *t = NULL;
    rigcal_target_error_t err;
    rigcal_status_t st = rigcal_target_from_spec(&t, &err, spec);
    if (st != RIGCAL_STATUS_OK)
        fail_msg("spec '%s': %s (%s)", spec, rigcal_status_name(st), err.message);
    return t;
}

static rigcal_target_t *must_parse(const char *text)
{
    rigcal_target_t *t = NULL;
    rigcal_target_error_t err;
    rigcal_status_t st = rigcal_target_parse(&t, &err, text, strlen(text));
    if (st != RIGCAL_STATUS_OK)
        fail_msg("parse: %s line %d: %s", rigcal_status_name(st), err.line, err.message);
    return t;
}

static void test_target_cumcm2008_geometry(void **state)
{
    (void)state;
    rigcal_target_t *t = NULL;
    assert_int_equal(rigcal_target_create_builtin(&t, "cumcm2008"), RIGCAL_STATUS_OK);
    size_t n = 0;
    const rigcal_circle_t *c = rigcal_target_circles(t, &n);
    assert_int_equal(n, 5);
    static const double xy[5][2] = {{-50, 50}, {-20, 50}, {50, 50}, {50, -50}, {-50, -50}};
    for (int i = 0; i < 5; i++) {
        const rigcal_circle_t *ci = rigcal_target_find(t, i);
        assert_non_null(ci);
        assert_ptr_equal(ci, &c[i]);
        assert_true(ci->x == xy[i][0] && ci->y == xy[i][1]);
        assert_true(ci->radius == 12.0);
        assert_int_equal(ci->kind, RIGCAL_CIRCLE_DOT);
        assert_int_equal(ci->marker, 0);
        assert_int_equal(ci->row, -1);
        assert_int_equal(ci->col, -1);
    }
    rigcal_target_info_t info;
    assert_int_equal(rigcal_target_get_info(&info, t), RIGCAL_STATUS_OK);
    assert_int_equal(info.layout, RIGCAL_TARGET_CUMCM2008);
    assert_true(info.radius == 12.0);
    assert_true(info.plate[0] == -80 && info.plate[1] == -80 && info.plate[2] == 80 &&
                info.plate[3] == 80);
    assert_int_equal(info.front_z, 1);
    assert_int_equal(info.light_on_dark, 0);
    assert_string_equal(rigcal_target_name(t), "cumcm2008");
    rigcal_target_destroy(t);

    assert_int_equal(rigcal_target_create_builtin(&t, "cumcm2009"), RIGCAL_STATUS_NOTFOUND);
    assert_null(t);
    assert_int_equal(rigcal_target_create_builtin(&t, NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_target_create_builtin(NULL, "cumcm2008"), RIGCAL_STATUS_INVAL);
}

static void test_target_grid_follows_formula(void **state)
{
    (void)state;
    rigcal_target_t *t = NULL;
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_GRID, 7, 9, 25.0, 7.5),
                     RIGCAL_STATUS_OK);
    size_t n;
    const rigcal_circle_t *c = rigcal_target_circles(t, &n);
    assert_int_equal(n, 63);
    for (int r = 0; r < 7; r++) {
        for (int k = 0; k < 9; k++) {
            const rigcal_circle_t *ci = &c[r * 9 + k];
            assert_int_equal(ci->id, r * 9 + k);
            assert_int_equal(ci->row, r);
            assert_int_equal(ci->col, k);
            assert_true(ci->x == k * 25.0 && ci->y == r * 25.0);
            assert_true(ci->radius == 7.5);
            assert_int_equal(ci->marker, 0);
        }
    }
    rigcal_target_info_t info;
    assert_int_equal(rigcal_target_get_info(&info, t), RIGCAL_STATUS_OK);
    assert_int_equal(info.layout, RIGCAL_TARGET_GRID);
    assert_int_equal(info.rows, 7);
    assert_int_equal(info.cols, 9);
    assert_true(info.pitch == 25.0 && info.radius == 7.5);
    assert_true(info.plate[0] == -25 && info.plate[1] == -25 && info.plate[2] == 225 &&
                info.plate[3] == 175);
    assert_int_equal(info.front_z, -1);
    assert_string_equal(rigcal_target_name(t), "grid:7x9:25:7.5");
    rigcal_target_destroy(t);
}

static void test_target_asymmetric_matches_opencv(void **state)
{
    (void)state;
    /* OpenCV calcBoardCornerPositions, ASYMMETRIC_CIRCLES_GRID, patternSize (4, 11): for i <
     * height, j < width: ((2j + i % 2) * s, i * s). */
    rigcal_target_t *t = NULL;
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_ASYMMETRIC, 11, 4, 20.0, 6.0),
                     RIGCAL_STATUS_OK);
    size_t n;
    const rigcal_circle_t *c = rigcal_target_circles(t, &n);
    assert_int_equal(n, 44);
    size_t k = 0;
    for (int i = 0; i < 11; i++) {
        for (int j = 0; j < 4; j++, k++) {
            assert_int_equal(c[k].id, (int)k);
            assert_int_equal(c[k].row, i);
            assert_int_equal(c[k].col, j);
            assert_true(c[k].x == (2 * j + i % 2) * 20.0);
            assert_true(c[k].y == i * 20.0);
        }
    }
    rigcal_target_info_t info;
    rigcal_target_get_info(&info, t);
    assert_int_equal(info.layout, RIGCAL_TARGET_ASYMMETRIC);
    assert_true(info.plate[0] == -20 && info.plate[2] == 7 * 20.0 + 20 &&
                info.plate[3] == 10 * 20.0 + 20);
    rigcal_target_destroy(t);
    /* Nearest neighbours are sqrt(2) pitch apart, so r = 14 at pitch 20 is legal, 14.2 not. */
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_ASYMMETRIC, 3, 3, 20.0, 14.0),
                     RIGCAL_STATUS_OK);
    rigcal_target_destroy(t);
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_ASYMMETRIC, 3, 3, 20.0, 14.2),
                     RIGCAL_STATUS_INVAL);
}

static void test_target_hexagonal_matches_boofcv(void **state)
{
    (void)state;
    /* BoofCV CalibrationDetectorCircleHexagonalGrid.createLayout(numRows, numCols,
     * centerDistance), the sample set's ConfigCircleHexagonalGrid(24, 28, 1, 1.2). */
    const int rows = 24, cols = 28;
    const double d = 1.2;
    rigcal_target_t *t = NULL;
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_HEXAGONAL, rows, cols, d, 0.5),
                     RIGCAL_STATUS_OK);
    size_t n;
    const rigcal_circle_t *c = rigcal_target_circles(t, &n);
    assert_int_equal(n, 336);
    double space_x = d / 2.0, space_y = d * sin(60.0 * 3.14159265358979323846 / 180.0);
    double width = (cols - 1) * space_x, height = (rows - 1) * space_y;
    size_t k = 0;
    for (int row = 0; row < rows; row++) {
        double y = row * space_y - height / 2;
        for (int col = row % 2; col < cols; col += 2, k++) {
            double x = col * space_x - width / 2;
            assert_int_equal(c[k].id, (int)k);
            assert_int_equal(c[k].row, row);
            assert_int_equal(c[k].col, col);
            assert_true(fabs(c[k].x - x) < 1e-12);
            assert_true(fabs(c[k].y - y) < 1e-12);
        }
    }
    assert_int_equal(k, n);
    /* A hexagonal lattice: circle (row 0, col 0) has neighbours at exactly d in its row and in
     * the next row, and the layout is centred. */
    double e1 = hypot(c[1].x - c[0].x, c[1].y - c[0].y);
    const rigcal_circle_t *next_row = rigcal_target_find(t, cols / 2);
    assert_int_equal(next_row->row, 1);
    assert_int_equal(next_row->col, 1);
    double e2 = hypot(next_row->x - c[0].x, next_row->y - c[0].y);
    assert_true(fabs(e1 - d) < 1e-12 && fabs(e2 - d) < 1e-12);
    double sx = 0, sy = 0;
    for (size_t i = 0; i < n; i++) {
        sx += c[i].x;
        sy += c[i].y;
    }
    assert_true(fabs(sx / (double)n) < 1e-9 && fabs(sy / (double)n) < 1e-9);
    rigcal_target_info_t info;
    rigcal_target_get_info(&info, t);
    assert_int_equal(info.layout, RIGCAL_TARGET_HEXAGONAL);
    /* BoofCV's y is up on the print (its renderer draws row 0 at the bottom of the page); with
     * 24 rows the lattice is not its own mirror image, so y down would make every real print a
     * mirror view (shared/real/boofcv_sony_hx5v_circle_hexagonal: 0 of 7 found) */
    assert_int_equal(info.front_z, 1);
    assert_true(fabs(info.plate[0] - (-width / 2 - d)) < 1e-12);
    assert_true(fabs(info.plate[3] - (height / 2 + d)) < 1e-12);
    rigcal_target_destroy(t);

    /* Odd column counts: even rows hold one circle more. 3x5: 3 + 2 + 3. */
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_HEXAGONAL, 3, 5, 10, 4),
                     RIGCAL_STATUS_OK);
    rigcal_target_circles(t, &n);
    assert_int_equal(n, 8);
    rigcal_target_destroy(t);
    /* Neighbours are d apart: r = d / 2 touches. */
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_HEXAGONAL, 3, 5, 10, 5),
                     RIGCAL_STATUS_INVAL);
    assert_null(t);
}

static void test_target_grid_rejects_bad_parameters(void **state)
{
    (void)state;
    rigcal_target_t *t = (rigcal_target_t *)&t;
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_GRID, 0, 5, 10, 2),
                     RIGCAL_STATUS_INVAL);
    assert_null(t);
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_GRID, 5, -1, 10, 2),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_GRID, 5, 5, 10, 5),
                     RIGCAL_STATUS_INVAL); /* touching */
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_GRID, 5, 5, NAN, 1),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_GRID, 5, 5, 10, -1),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_GRID, 5, 5, INFINITY, 1),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_CUSTOM, 5, 5, 10, 1),
                     RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_GRID, 400, 400, 10, 1),
                     RIGCAL_STATUS_INVAL); /* 160000 circles */
    assert_int_equal(rigcal_target_create_grid(NULL, RIGCAL_TARGET_GRID, 5, 5, 10, 1),
                     RIGCAL_STATUS_INVAL);
    /* 400 x 500 hexagonal sites hold exactly 100000 circles: the cap, not over it. */
    assert_int_equal(rigcal_target_create_grid(&t, RIGCAL_TARGET_HEXAGONAL, 400, 500, 10, 1),
                     RIGCAL_STATUS_OK);
    size_t n;
    rigcal_target_circles(t, &n);
    assert_int_equal(n, 100000);
    rigcal_target_destroy(t);
}

static void test_target_spec_lattices_and_markers(void **state)
{
    (void)state;
    rigcal_target_t *t = must_spec("cumcm2008");
    assert_string_equal(rigcal_target_name(t), "cumcm2008");
    rigcal_target_destroy(t);

    t = must_spec("grid:8x10:25.0:7.5");
    rigcal_target_info_t info;
    rigcal_target_get_info(&info, t);
    assert_int_equal(info.layout, RIGCAL_TARGET_GRID);
    assert_int_equal(info.rows, 8);
    assert_int_equal(info.cols, 10);
    assert_string_equal(rigcal_target_name(t), "grid:8x10:25:7.5");
    rigcal_target_destroy(t);

    t = must_spec("agrid:5x4:30:10");
    size_t n;
    rigcal_target_circles(t, &n);
    assert_int_equal(n, 20);
    rigcal_target_get_info(&info, t);
    assert_int_equal(info.layout, RIGCAL_TARGET_ASYMMETRIC);
    rigcal_target_destroy(t);

    t = must_spec("hex:24x28:1.2:0.5");
    rigcal_target_circles(t, &n);
    assert_int_equal(n, 336);
    rigcal_target_destroy(t);

    /* The ROS-I plate as a spec: big origin dot at site (0, 0). */
    t = must_spec("grid:10x10:20:5,dot=0:0:10");
    const rigcal_circle_t *c = rigcal_target_circles(t, &n);
    assert_int_equal(n, 100);
    for (size_t i = 0; i < n; i++) {
        assert_int_equal(c[i].marker, i == 0);
        assert_true(c[i].radius == (i == 0 ? 10.0 : 5.0));
        assert_int_equal(c[i].kind, RIGCAL_CIRCLE_DOT);
    }
    rigcal_target_get_info(&info, t);
    assert_true(info.radius == 5.0 && info.pitch == 20.0);
    assert_int_equal(info.layout, RIGCAL_TARGET_GRID);
    assert_string_equal(rigcal_target_name(t), "grid:10x10:20:5,dot=0:0:10");
    rigcal_target_destroy(t);

    /* DICe-like donuts: one with the lattice radius, two with their own outer radius. */
    t = must_spec("grid:8x10:3.5:0.7,ring=2:2:0.25:0.8,ring=2:7:0.25:0.8,ring=5:2:0.3");
    c = rigcal_target_circles(t, &n);
    int rings = 0;
    for (size_t i = 0; i < n; i++) {
        if (c[i].kind == RIGCAL_CIRCLE_RING) {
            rings++;
            assert_int_equal(c[i].marker, 1);
            assert_true(c[i].inner_radius > 0 && c[i].inner_radius < c[i].radius);
        } else {
            assert_int_equal(c[i].marker, 0);
            assert_true(c[i].inner_radius == 0);
        }
    }
    assert_int_equal(rings, 3);
    const rigcal_circle_t *r = rigcal_target_find(t, 2 * 10 + 7);
    assert_int_equal(r->kind, RIGCAL_CIRCLE_RING);
    assert_true(r->radius == 0.8 && r->inner_radius == 0.25 && r->x == 7 * 3.5 && r->y == 2 * 3.5);
    r = rigcal_target_find(t, 5 * 10 + 2);
    assert_true(r->radius == 0.7 && r->inner_radius == 0.3);
    assert_string_equal(rigcal_target_name(t),
                        "grid:8x10:3.5:0.7,ring=2:2:0.25:0.8,ring=2:7:0.25:0.8,ring=5:2:0.3");
    rigcal_target_destroy(t);

    /* Hexagonal marker sites must hold a circle: (1, 1) does, (0, 1) does not. */
    t = must_spec("hex:4x6:10:3,dot=1:1:4");
    assert_int_equal(rigcal_target_find(t, 3)->marker, 1); /* row 1 starts at id 3 */
    rigcal_target_destroy(t);
}

static void test_target_spec_rejects_bad_specs(void **state)
{
    (void)state;
    static const char *bad[] = {
        "grid:",
        "grid:8x10",
        "grid:8x10:25",
        "grid:8x10:25:7.5:1",
        "grid:8*10:25:7.5",
        "grid:x10:25:7.5",
        "grid:8x:25:7.5",
        "grid:-8x10:25:7.5",
        "grid:8x10:abc:7.5",
        "grid:8x10:25:nan",
        "grid:8x10:25:inf",
        "grid:8x10:0:1",
        "grid:8x10:25:12.5", /* touching */
        "grid:8x10:25:7.5,",
        "grid:8x10:25:7.5,,dot=0:0:10",
        "grid:8x10:25:7.5,dot=0:0",
        "grid:8x10:25:7.5,dot=0:0:10:11",
        "grid:8x10:25:7.5,dot=8:0:10",   /* row out of range */
        "grid:8x10:25:7.5,dot=0:10:10",  /* col out of range */
        "grid:8x10:25:7.5,dot=0:0:20",   /* overlaps its neighbours */
        "grid:8x10:25:7.5,dot=0:0:0",    /* zero radius */
        "grid:8x10:25:7.5,ring=0:0:7.5", /* hole as big as the circle */
        "grid:8x10:25:7.5,ring=0:0:2:1", /* hole bigger than the outer radius */
        "grid:8x10:25:7.5,dot=0:0:9,dot=0:0:9",
        "grid:8x10:25:7.5,star=0:0:9",
        "grid:8x10:25:7.5,dot=a:0:9",
        "hex:4x6:10:3,dot=0:1:4", /* an empty hexagonal site */
        "agrid:4x4:10:7.1",       /* sqrt 2 pitch apart: touching */
        "grid:1000x1000:10:1",    /* a million circles */
        "grid:8x10:25:1,5:7.5",   /* a decimal comma */
    };
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        rigcal_target_t *t = (rigcal_target_t *)&t;
        rigcal_target_error_t err = {.line = -5};
        rigcal_status_t st = rigcal_target_from_spec(&t, &err, bad[i]);
        if (st != RIGCAL_STATUS_INVAL)
            fail_msg("spec '%s' gave %s, expected INVAL", bad[i], rigcal_status_name(st));
        assert_null(t);
        assert_int_equal(err.line, 0);
        assert_true(strlen(err.message) > 0);
    }
    rigcal_target_t *t = NULL;
    rigcal_target_error_t err;
    assert_int_equal(rigcal_target_from_spec(&t, &err, ""), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_target_from_spec(&t, &err, NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_target_from_spec(NULL, &err, "cumcm2008"), RIGCAL_STATUS_INVAL);
    /* Not a lattice or a built-in: a file, which does not exist. */
    assert_int_equal(rigcal_target_from_spec(&t, &err, "/nonexistent/rigcal/target.txt"),
                     RIGCAL_STATUS_IO);
    assert_non_null(strstr(err.message, "no such file"));
}

/* Reads a whole file; returns its length, or -1. */
static long read_all(const char *path, char **out)
{
    FILE *f = fopen(path, "rb");
    if (!f)
        return -1;
    size_t cap = 1 << 16, len = 0;
    char *buf = malloc(cap);
    size_t got;
    while (buf && (got = fread(buf + len, 1, cap - len, f)) > 0) {
        len += got;
        if (len == cap)
            buf = realloc(buf, cap *= 2);
    }
    fclose(f);
    *out = buf;
    return buf ? (long)len : -1;
}

static int cmp_str(const void *a, const void *b)
{
    return strcmp(*(char *const *)a, *(char *const *)b);
}

static void test_target_bad_corpus_refused_at_the_right_line(void **state)
{
    (void)state;
    char dir[4096];
    source_relative(dir, sizeof dir, "target_bad");
    DIR *d = opendir(dir);
    if (!d)
        fail_msg("cannot open %s", dir);
    char *names[256];
    size_t count = 0;
    struct dirent *e;
    while ((e = readdir(d)) && count < 256) {
        size_t len = strlen(e->d_name);
        if (len > 4 && strcmp(e->d_name + len - 4, ".txt") == 0)
            names[count++] = strdup(e->d_name);
    }
    closedir(d);
    qsort(names, count, sizeof names[0], cmp_str);
    assert_true(count >= 40); /* a vanished corpus must not pass */
    for (size_t i = 0; i < count; i++) {
        char path[8192];
        snprintf(path, sizeof path, "%s/%s", dir, names[i]);
        char *text = NULL;
        long len = read_all(path, &text);
        assert_true(len > 0);
        int expect = -1;
        if (sscanf(text, "# expect line %d", &expect) != 1)
            fail_msg("%s: first line is not '# expect line N'", names[i]);
        rigcal_target_t *t = (rigcal_target_t *)&t;
        rigcal_target_error_t err;
        rigcal_status_t st = rigcal_target_parse(&t, &err, text, (size_t)len);
        if (st != RIGCAL_STATUS_FORMAT)
            fail_msg("%s: %s, expected FORMAT", names[i], rigcal_status_name(st));
        if (err.line != expect)
            fail_msg("%s: error on line %d (%s), expected line %d", names[i], err.line, err.message,
                     expect);
        assert_null(t);
        assert_true(strlen(err.message) > 0);
        /* The same text through a file gives the same answer. */
        rigcal_target_error_t err2;
        assert_int_equal(rigcal_target_load(&t, &err2, path), RIGCAL_STATUS_FORMAT);
        assert_int_equal(err2.line, err.line);
        assert_string_equal(err2.message, err.message);
        free(text);
        free(names[i]);
    }
}

static void test_target_errors_name_both_overlapping_ids(void **state)
{
    (void)state;
    const char *text = "circle 10 0 0 1\ncircle 20 5 0 1\ncircle 30 5.5 1 1\n";
    rigcal_target_t *t = NULL;
    rigcal_target_error_t err;
    assert_int_equal(rigcal_target_parse(&t, &err, text, strlen(text)), RIGCAL_STATUS_FORMAT);
    assert_int_equal(err.line, 3);
    assert_non_null(strstr(err.message, "20"));
    assert_non_null(strstr(err.message, "30"));
    assert_non_null(strstr(err.message, "overlap"));

    const char *dup = "circle 4 0 0 1\ncircle 5 5 0 1\ncircle 4 9 0 1\n";
    assert_int_equal(rigcal_target_parse(&t, &err, dup, strlen(dup)), RIGCAL_STATUS_FORMAT);
    assert_int_equal(err.line, 3);
    assert_non_null(strstr(err.message, "duplicate id 4"));
    assert_non_null(strstr(err.message, "line 1"));
}

static void test_target_file_directives_and_markers(void **state)
{
    (void)state;
    const char *text = "# a plate with a ring marker\r\n"
                       "name  My plate  v2  # trailing comment\r\n"
                       "\r\n"
                       "\tplate -20 -20 40 20\r\n"
                       "face +z\r\n"
                       "continues # the lattice goes on\r\n"
                       "circle 3 0 0 2   # first\r\n"
                       "circle 1 10 0 2\r\n"
                       "ring 7 20 0 2 .5\r\n"
                       "circle 2 +3e1 0 2.0\r\n"
                       "circle 9 -1.e1 1E1 2";
    rigcal_target_t *t = must_parse(text);
    size_t n;
    const rigcal_circle_t *c = rigcal_target_circles(t, &n);
    assert_int_equal(n, 5);
    assert_string_equal(rigcal_target_name(t), "My plate  v2");
    assert_int_equal(c[0].id, 3); /* file order kept */
    assert_int_equal(c[2].kind, RIGCAL_CIRCLE_RING);
    assert_true(c[2].inner_radius == 0.5);
    assert_true(c[3].x == 30.0);
    assert_true(c[4].x == -10.0 && c[4].y == 10.0);
    for (size_t i = 0; i < n; i++) {
        assert_int_equal(c[i].marker, c[i].id == 7);
        assert_int_equal(c[i].row, -1);
        assert_int_equal(c[i].col, -1);
    }
    rigcal_target_info_t info;
    rigcal_target_get_info(&info, t);
    assert_int_equal(info.layout, RIGCAL_TARGET_CUSTOM);
    assert_int_equal(info.front_z, 1);
    assert_int_equal(info.lattice_continues, 1);
    assert_true(info.radius == 2.0);
    assert_true(info.plate[0] == -20 && info.plate[1] == -20 && info.plate[2] == 40 &&
                info.plate[3] == 20);
    assert_null(rigcal_target_find(t, 4));
    assert_int_equal(rigcal_target_find(t, 9)->id, 9);
    rigcal_target_destroy(t);

    /* Defaults: face -z, no name, plate = discs' bounding box grown by one regular diameter. */
    t = must_parse("circle 0 0 0 1\ncircle 1 10 0 1\ncircle 2 0 10 3\n");
    rigcal_target_get_info(&info, t);
    assert_int_equal(info.front_z, -1);
    assert_int_equal(info.lattice_continues, 0);
    assert_string_equal(rigcal_target_name(t), "");
    assert_true(info.radius == 1.0);
    assert_true(info.plate[0] == -5 && info.plate[1] == -3 && info.plate[2] == 13 &&
                info.plate[3] == 15);
    c = rigcal_target_circles(t, &n);
    assert_int_equal(c[2].marker, 1);
    rigcal_target_destroy(t);
}

/* Writes a target as a file text with round-trip precision. */
static char *format_target(const rigcal_target_t *t)
{
    size_t n;
    const rigcal_circle_t *c = rigcal_target_circles(t, &n);
    size_t cap = 256 + n * 128, len = 0;
    char *buf = malloc(cap);
    rigcal_target_info_t info;
    rigcal_target_get_info(&info, t);
    len += (size_t)snprintf(buf + len, cap - len, "name %s\nplate %.17g %.17g %.17g %.17g\n",
                            rigcal_target_name(t), info.plate[0], info.plate[1], info.plate[2],
                            info.plate[3]);
    len += (size_t)snprintf(buf + len, cap - len, "face %s\n", info.front_z > 0 ? "+z" : "-z");
    for (size_t i = 0; i < n; i++) {
        if (c[i].kind == RIGCAL_CIRCLE_RING)
            len += (size_t)snprintf(buf + len, cap - len, "ring %d %.17g %.17g %.17g %.17g\n",
                                    c[i].id, c[i].x, c[i].y, c[i].radius, c[i].inner_radius);
        else
            len += (size_t)snprintf(buf + len, cap - len, "circle %d %.17g %.17g %.17g\n", c[i].id,
                                    c[i].x, c[i].y, c[i].radius);
    }
    return buf;
}

static void test_target_file_round_trip(void **state)
{
    (void)state;
    /* Values that are not short decimals: the hexagonal lattice's sin 60 deg coordinates. */
    rigcal_target_t *a = must_spec("hex:6x9:1.2:0.4,ring=2:2:0.1,dot=3:5:0.55");
    char *text = format_target(a);
    char path[] = "/tmp/rigcal_test_target_XXXXXX";
    int fd = mkstemp(path);
    assert_true(fd >= 0);
    FILE *f = fdopen(fd, "wb");
    fputs(text, f);
    fclose(f);
    rigcal_target_t *b = NULL;
    rigcal_target_error_t err;
    assert_int_equal(rigcal_target_load(&b, &err, path), RIGCAL_STATUS_OK);
    remove(path);
    size_t na, nb;
    const rigcal_circle_t *ca = rigcal_target_circles(a, &na);
    const rigcal_circle_t *cb = rigcal_target_circles(b, &nb);
    assert_int_equal(na, nb);
    for (size_t i = 0; i < na; i++) {
        assert_int_equal(ca[i].id, cb[i].id);
        assert_true(ca[i].x == cb[i].x && ca[i].y == cb[i].y);
        assert_true(ca[i].radius == cb[i].radius && ca[i].inner_radius == cb[i].inner_radius);
        assert_int_equal(ca[i].kind, cb[i].kind);
        assert_int_equal(ca[i].marker, cb[i].marker);
    }
    rigcal_target_info_t ia, ib;
    rigcal_target_get_info(&ia, a);
    rigcal_target_get_info(&ib, b);
    assert_memory_equal(ia.plate, ib.plate, sizeof ia.plate);
    assert_int_equal(ia.front_z, ib.front_z);
    assert_true(ia.radius == ib.radius);
    assert_string_equal(rigcal_target_name(a), rigcal_target_name(b));
    char *again = format_target(b);
    assert_string_equal(text, again);
    free(text);
    free(again);
    rigcal_target_destroy(a);
    rigcal_target_destroy(b);
}

/* 316 x 316 small circles on a 1 mm lattice plus a row of 144 big ones: 100000 circles on two
 * bucket levels, then `extra` (may be empty). */
static char *big_text(const char *extra, size_t *len_out)
{
    const int side = 316;
    size_t cap = 100000 * 48 + 256, len = 0;
    char *text = malloc(cap);
    int id = 0;
    for (int r = 0; r < side; r++)
        for (int c = 0; c < side; c++)
            len += (size_t)snprintf(text + len, cap - len, "circle %d %d.5 %d 0.4\n", id++, c, r);
    for (int k = 0; id < 100000; k++, id++)
        len += (size_t)snprintf(text + len, cap - len, "circle %d %d 1000 20\n", id, k * 50);
    len += (size_t)snprintf(text + len, cap - len, "%s", extra);
    *len_out = len;
    return text;
}

static void test_target_parse_100000_circles(void **state)
{
    (void)state;
    size_t len;
    char *text = big_text("", &len);
    rigcal_target_t *t = NULL;
    rigcal_target_error_t err;
    rigcal_status_t st = rigcal_target_parse(&t, &err, text, len);
    if (st != RIGCAL_STATUS_OK)
        fail_msg("line %d: %s", err.line, err.message);
    size_t n;
    rigcal_target_circles(t, &n);
    assert_int_equal(n, 100000);
    assert_int_equal(rigcal_target_find(t, 99999)->id, 99999);
    rigcal_target_destroy(t);
    free(text);

    /* One circle more is refused at its line. */
    text = big_text("circle 100000 5000 5000 1\n", &len);
    assert_int_equal(rigcal_target_parse(&t, &err, text, len), RIGCAL_STATUS_FORMAT);
    assert_int_equal(err.line, 100001);
    assert_non_null(strstr(err.message, "more than 100000"));
    free(text);
}

/* Brute-force reference for the bucketed overlap test. */
static int brute_overlap(const rigcal_circle_t *c, size_t n)
{
    for (size_t i = 0; i < n; i++)
        for (size_t j = i + 1; j < n; j++) {
            double dx = c[i].x - c[j].x, dy = c[i].y - c[j].y, r = c[i].radius + c[j].radius;
            if (dx * dx + dy * dy <= r * r)
                return 1;
        }
    return 0;
}

static void test_target_overlap_check_agrees_with_brute_force(void **state)
{
    (void)state;
    /* Radii over six decades, so circles land on many bucket levels and near cell edges. */
    srand(12345);
    int overlapping = 0, clean = 0;
    for (int trial = 0; trial < 400; trial++) {
        size_t n = 2 + (size_t)(rand() % 60);
        rigcal_circle_t c[64];
        memset(c, 0, sizeof c);
        double span = pow(10.0, (double)(rand() % 4));
        for (size_t i = 0; i < n; i++) {
            c[i].id = (int32_t)i;
            c[i].x = span * ((double)rand() / RAND_MAX - 0.5) * 40;
            c[i].y = span * ((double)rand() / RAND_MAX - 0.5) * 40;
            c[i].radius = span * pow(10.0, -3.0 + 3.0 * rand() / RAND_MAX);
            c[i].kind = RIGCAL_CIRCLE_DOT;
        }
        rigcal_target_t *t = NULL;
        rigcal_target_error_t err;
        rigcal_status_t st = rigcal_target_create(&t, &err, c, n, NULL);
        int expect = brute_overlap(c, n);
        assert_int_equal(st, expect ? RIGCAL_STATUS_INVAL : RIGCAL_STATUS_OK);
        if (expect) {
            assert_non_null(strstr(err.message, "overlap"));
            overlapping++;
        } else {
            clean++;
        }
        rigcal_target_destroy(t);
    }
    assert_true(overlapping > 50 && clean > 50); /* both branches exercised */

    /* A huge circle and a tiny one just inside / just outside its rim. */
    rigcal_circle_t pair[2] = {
        {.id = 0, .radius = 1000, .kind = RIGCAL_CIRCLE_DOT},
        {.id = 1, .x = 1000.0005, .radius = 0.001, .kind = RIGCAL_CIRCLE_DOT}};
    rigcal_target_t *t = NULL;
    assert_int_equal(rigcal_target_create(&t, NULL, pair, 2, NULL), RIGCAL_STATUS_INVAL);
    pair[1].x = 1000.0011;
    assert_int_equal(rigcal_target_create(&t, NULL, pair, 2, NULL), RIGCAL_STATUS_OK);
    rigcal_target_destroy(t);
}

static void test_target_create_checks_and_derives_markers(void **state)
{
    (void)state;
    rigcal_circle_t c[4] = {
        {.id = 0, .x = 0, .y = 0, .radius = 2, .kind = RIGCAL_CIRCLE_DOT, .marker = 1},
        {.id = 1, .x = 10, .y = 0, .radius = 2, .kind = RIGCAL_CIRCLE_DOT, .row = 4},
        {.id = 2, .x = 20, .y = 0, .radius = 2, .kind = RIGCAL_CIRCLE_DOT},
        {.id = 3, .x = 30, .y = 0, .radius = 4, .kind = RIGCAL_CIRCLE_DOT},
    };
    rigcal_target_t *t = NULL;
    rigcal_target_error_t err;
    assert_int_equal(rigcal_target_create(&t, &err, c, 4, "mine"), RIGCAL_STATUS_OK);
    size_t n;
    const rigcal_circle_t *got = rigcal_target_circles(t, &n);
    assert_ptr_not_equal(got, c); /* copied */
    assert_int_equal(got[0].marker, 0);
    assert_int_equal(got[3].marker, 1);
    assert_int_equal(got[1].row, 4);
    assert_string_equal(rigcal_target_name(t), "mine");
    rigcal_target_info_t info;
    rigcal_target_get_info(&info, t);
    assert_int_equal(info.front_z, -1);
    assert_true(info.radius == 2);
    rigcal_target_destroy(t);

    rigcal_circle_t bad = c[1];
    bad.id = 0;
    rigcal_circle_t dup[2] = {c[0], bad};
    assert_int_equal(rigcal_target_create(&t, &err, dup, 2, NULL), RIGCAL_STATUS_INVAL);
    assert_non_null(strstr(err.message, "duplicate id 0"));
    assert_null(t);

    rigcal_circle_t one = c[0];
    one.kind = RIGCAL_CIRCLE_RING;
    one.inner_radius = 2;
    assert_int_equal(rigcal_target_create(&t, &err, &one, 1, NULL), RIGCAL_STATUS_INVAL);
    one.inner_radius = 1;
    assert_int_equal(rigcal_target_create(&t, &err, &one, 1, NULL), RIGCAL_STATUS_OK);
    rigcal_target_destroy(t);
    one.kind = RIGCAL_CIRCLE_DOT; /* a dot with a hole */
    assert_int_equal(rigcal_target_create(&t, &err, &one, 1, NULL), RIGCAL_STATUS_INVAL);
    one.inner_radius = 0;
    one.kind = (rigcal_circle_kind_t)7;
    assert_int_equal(rigcal_target_create(&t, &err, &one, 1, NULL), RIGCAL_STATUS_INVAL);
    one.kind = RIGCAL_CIRCLE_DOT;
    one.y = NAN;
    assert_int_equal(rigcal_target_create(&t, &err, &one, 1, NULL), RIGCAL_STATUS_INVAL);
    one.y = 0;
    one.id = -3;
    assert_int_equal(rigcal_target_create(&t, &err, &one, 1, NULL), RIGCAL_STATUS_INVAL);

    assert_int_equal(rigcal_target_create(&t, &err, c, 0, NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_target_create(&t, &err, NULL, 3, NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_target_create(NULL, &err, c, 4, NULL), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_target_create(&t, NULL, c, 100001, NULL), RIGCAL_STATUS_INVAL);

    /* 100000 circles, the last one overlapping the first: found, both ids named. */
    rigcal_circle_t *many = calloc(100000, sizeof *many);
    for (int i = 0; i < 100000; i++) {
        many[i].id = i;
        many[i].x = (i % 400) * 3.0;
        many[i].y = (i / 400) * 3.0;
        many[i].radius = 1.0;
    }
    many[99999].x = 0.5;
    many[99999].y = 1.5;
    assert_int_equal(rigcal_target_create(&t, &err, many, 100000, NULL), RIGCAL_STATUS_INVAL);
    assert_non_null(strstr(err.message, "circles 0 and 99999 overlap"));
    free(many);
}

static void test_target_accessors_accept_null(void **state)
{
    (void)state;
    rigcal_target_destroy(NULL);
    size_t n = 99;
    assert_null(rigcal_target_circles(NULL, &n));
    assert_int_equal(n, 0);
    assert_null(rigcal_target_find(NULL, 0));
    assert_string_equal(rigcal_target_name(NULL), "");
    rigcal_target_info_t info;
    assert_int_equal(rigcal_target_get_info(&info, NULL), RIGCAL_STATUS_INVAL);
    rigcal_target_t *t = must_spec("cumcm2008");
    assert_int_equal(rigcal_target_get_info(NULL, t), RIGCAL_STATUS_INVAL);
    assert_non_null(rigcal_target_circles(t, NULL));
    rigcal_target_destroy(t);
    rigcal_target_error_t err;
    assert_int_equal(rigcal_target_parse(&t, &err, NULL, 5), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_target_parse(NULL, &err, "circle 0 0 0 1", 14), RIGCAL_STATUS_INVAL);
    assert_int_equal(rigcal_target_load(&t, &err, NULL), RIGCAL_STATUS_INVAL);
    /* Text need not be NUL-terminated: only `length` bytes are read. */
    const char text[] = {'c', 'i', 'r', 'c', 'l', 'e', ' ', '0', ' ', '0', ' ', '0', ' ', '1'};
    assert_int_equal(rigcal_target_parse(&t, &err, text, sizeof text), RIGCAL_STATUS_OK);
    rigcal_target_destroy(t);
}

static void test_target_load_errors(void **state)
{
    (void)state;
    rigcal_target_t *t = NULL;
    rigcal_target_error_t err;
    assert_int_equal(rigcal_target_load(&t, &err, "/nonexistent/dir/t.txt"), RIGCAL_STATUS_IO);
    assert_non_null(strstr(err.message, "/nonexistent/dir/t.txt"));
    assert_int_equal(err.line, 0);
    assert_int_equal(rigcal_target_load(&t, &err, "/tmp"), RIGCAL_STATUS_IO);
    assert_true(strlen(err.message) > 0);

    /* 16 MiB + 1 byte of comment: refused before parsing. */
    char path[] = "/tmp/rigcal_test_big_XXXXXX";
    int fd = mkstemp(path);
    assert_true(fd >= 0);
    FILE *f = fdopen(fd, "wb");
    char chunk[4096];
    memset(chunk, ' ', sizeof chunk);
    chunk[0] = '#';
    for (int i = 0; i < 4096; i++)
        fwrite(chunk, 1, sizeof chunk, f);
    fputs("\ncircle 0 0 0 1\n", f);
    fclose(f);
    assert_int_equal(rigcal_target_load(&t, &err, path), RIGCAL_STATUS_RANGE);
    assert_non_null(strstr(err.message, "16 MiB"));
    assert_null(t);
    /* Exactly 16 MiB is allowed. */
    f = fopen(path, "wb");
    for (int i = 0; i < 4095; i++)
        fwrite(chunk, 1, sizeof chunk, f);
    fwrite(chunk, 1, sizeof chunk - 16, f);
    fputs("\ncircle 0 0 0 1\n", f);
    fclose(f);
    assert_int_equal(rigcal_target_load(&t, &err, path), RIGCAL_STATUS_OK);
    rigcal_target_destroy(t);
    remove(path);
}

static void test_target_numbers_ignore_the_locale(void **state)
{
    (void)state;
    static const char *names[] = {"de_DE.UTF-8", "de_DE.utf8", "fr_FR.UTF-8", "de_DE", "fr_FR"};
    const char *got = NULL;
    for (size_t i = 0; i < sizeof names / sizeof names[0] && !got; i++)
        got = setlocale(LC_NUMERIC, names[i]);
    if (!got || strcmp(localeconv()->decimal_point, ",") != 0) {
        setlocale(LC_NUMERIC, "C");
        skip(); /* no comma-decimal locale installed here */
    }
    rigcal_target_t *t = must_parse("circle 0 1.5 -2.25e1 0.75\n");
    const rigcal_circle_t *c = rigcal_target_find(t, 0);
    assert_true(c->x == 1.5 && c->y == -22.5 && c->radius == 0.75);
    rigcal_target_destroy(t);
    rigcal_target_error_t err;
    assert_int_equal(rigcal_target_parse(&t, &err, "circle 0 1,5 0 1\n", 17), RIGCAL_STATUS_FORMAT);
    t = must_spec("grid:3x3:12.5:2.5");
    assert_string_equal(rigcal_target_name(t), "grid:3x3:12.5:2.5");
    rigcal_target_destroy(t);
    setlocale(LC_NUMERIC, "C");
}

static void test_target_real_plate_files_parse(void **state)
{
    (void)state;
    char path[4096];
    rigcal_target_t *t = NULL;
    rigcal_target_error_t err;
    size_t n;

    /* ROS-I modified circle grid: RCT ids, big dot (id 90) at the origin, y up, face +z. */
    source_relative(path, sizeof path, "../targets/rosi_modified_circlegrid_10x10.txt");
    if (rigcal_target_from_spec(&t, &err, path) != RIGCAL_STATUS_OK)
        fail_msg("%s:%d: %s", path, err.line, err.message);
    const rigcal_circle_t *c = rigcal_target_circles(t, &n);
    assert_int_equal(n, 100);
    for (size_t k = 0; k < n; k++) {
        assert_int_equal(c[k].id, (int)k);
        assert_true(c[k].x == (double)(k % 10) * 20.0);
        assert_true(c[k].y == (double)(9 - k / 10) * 20.0);
        assert_int_equal(c[k].marker, k == 90);
        assert_true(c[k].radius == (k == 90 ? 10.0 : 5.0));
    }
    rigcal_target_info_t info;
    rigcal_target_get_info(&info, t);
    assert_int_equal(info.front_z, 1);
    assert_true(info.radius == 5.0);
    assert_int_equal(info.lattice_continues, 0);
    rigcal_target_destroy(t);

    /* DICe: 10 x 8 at 3.5 mm, donuts at grid points (2,2), (7,2), (2,5). */
    source_relative(path, sizeof path, "../targets/dice_donutdots_3p5mm.txt");
    if (rigcal_target_load(&t, &err, path) != RIGCAL_STATUS_OK)
        fail_msg("%s:%d: %s", path, err.line, err.message);
    c = rigcal_target_circles(t, &n);
    assert_int_equal(n, 80);
    int rings = 0;
    for (size_t k = 0; k < n; k++) {
        int i = (int)(k % 10), j = (int)(k / 10);
        int ring = (i == 2 && j == 2) || (i == 7 && j == 2) || (i == 2 && j == 5);
        assert_int_equal(c[k].id, (int)k);
        assert_true(fabs(c[k].x - i * 3.5) < 1e-12 && fabs(c[k].y - j * 3.5) < 1e-12);
        assert_int_equal(c[k].kind, ring ? RIGCAL_CIRCLE_RING : RIGCAL_CIRCLE_DOT);
        assert_int_equal(c[k].marker, ring);
        rings += ring;
    }
    assert_int_equal(rings, 3);
    rigcal_target_get_info(&info, t);
    assert_int_equal(info.front_z, 1);
    assert_int_equal(info.lattice_continues, 1);
    rigcal_target_destroy(t);

    /* The plates a spec describes (tests/targets/README.md). */
    static const struct {
        const char *spec;
        size_t count;
    } specs[] = {{"grid:8x10:25:7.5", 80}, {"agrid:5x4:30:10", 20},  {"hex:24x28:1.2:0.5", 336},
                 {"grid:4x3:60:20", 12},   {"agrid:13x7:1:0.3", 91}, {"grid:7x7:1:0.25", 49}};
    for (size_t i = 0; i < sizeof specs / sizeof specs[0]; i++) {
        t = must_spec(specs[i].spec);
        rigcal_target_circles(t, &n);
        assert_int_equal(n, specs[i].count);
        rigcal_target_destroy(t);
    }
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_target_cumcm2008_geometry),
        cmocka_unit_test(test_target_grid_follows_formula),
        cmocka_unit_test(test_target_asymmetric_matches_opencv),
        cmocka_unit_test(test_target_hexagonal_matches_boofcv),
        cmocka_unit_test(test_target_grid_rejects_bad_parameters),
        cmocka_unit_test(test_target_spec_lattices_and_markers),
        cmocka_unit_test(test_target_spec_rejects_bad_specs),
        cmocka_unit_test(test_target_bad_corpus_refused_at_the_right_line),
        cmocka_unit_test(test_target_errors_name_both_overlapping_ids),
        cmocka_unit_test(test_target_file_directives_and_markers),
        cmocka_unit_test(test_target_file_round_trip),
        cmocka_unit_test(test_target_parse_100000_circles),
        cmocka_unit_test(test_target_overlap_check_agrees_with_brute_force),
        cmocka_unit_test(test_target_create_checks_and_derives_markers),
        cmocka_unit_test(test_target_accessors_accept_null),
        cmocka_unit_test(test_target_load_errors),
        cmocka_unit_test(test_target_numbers_ignore_the_locale),
        cmocka_unit_test(test_target_real_plate_files_parse),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
