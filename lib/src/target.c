/* SPDX-License-Identifier: MIT */
/* Planar circle targets: built-in cumcm2008, lattices (grid, asymmetric, hexagonal), text files. */
#include "rigcal/target.h"

#include <assert.h>
#include <errno.h>
#include <locale.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/*
 * Layouts (mm, target frame z = 0; ids row-major, every circle carries its lattice row/col):
 *   GRID        (col * p, row * p)
 *   ASYMMETRIC  ((2 col + row mod 2) * p, row * p)       OpenCV calcBoardCornerPositions,
 *               ASYMMETRIC_CIRCLES_GRID; rows = OpenCV patternSize.height, cols = .width
 *   HEXAGONAL   BoofCV CalibrationDetectorCircleHexagonalGrid.createLayout(numRows, numCols,
 *               centerDistance): the lattice has rows x cols sites and only sites with
 *               (row + col) even hold a circle (row r: col = r mod 2, r mod 2 + 2, ...);
 *                 x = col * p/2            - (cols - 1) * p/4
 *                 y = row * p * sin(60 deg) - (rows - 1) * p * sin(60 deg) / 2
 *               so the layout is centred on the origin and p (centerDistance) is the distance
 *               between nearest neighbours, in a row and between rows. Ids follow BoofCV's
 *               layout order, so id k is BoofCV's k-th layout point. BoofCV's y is up on
 *               the print (front_z +1).
 */

#define MAX_CIRCLES 100000
#define MAX_TEXT_BYTES (16u * 1024u * 1024u)
#define MAX_ABS_COORD 1e6 /* mm: a kilometre-wide plate is a typo, not a target */
#define MIN_RADIUS 1e-6
#define MAX_RADIUS 1e6
#define MAX_NAME 127
#define MAX_NUMBER_CHARS 64

struct rigcal_target {
    rigcal_circle_t *circles;
    size_t count;
    struct id_index *by_id; /* sorted by id, for rigcal_target_find */
    rigcal_target_info_t info;
    char *name;
};

struct id_index {
    int32_t id;
    uint32_t index;
};

/* ---- errors ------------------------------------------------------------------------------- */

#if defined(__GNUC__)
__attribute__((format(printf, 3, 4)))
#endif
static void
set_error(rigcal_target_error_t *error, int32_t line, const char *fmt, ...)
{
    if (!error)
        return;
    error->line = line;
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(error->message, sizeof error->message, fmt, ap);
    va_end(ap);
}

static void clear_error(rigcal_target_error_t *error)
{
    if (error) {
        error->line = 0;
        error->message[0] = '\0';
    }
}

/* A printable, bounded copy of a token for messages. */
static const char *quote(char *buf, size_t size, const char *s, size_t n)
{
    size_t k = 0;
    for (size_t i = 0; i < n && k + 4 < size; i++) {
        unsigned char ch = (unsigned char)s[i];
        buf[k++] = (ch >= 0x20 && ch < 0x7f) ? (char)ch : '?';
    }
    if (n > 0 && k + 4 >= size && k < n) {
        buf[k++] = '.';
        buf[k++] = '.';
        buf[k++] = '.';
    }
    buf[k] = '\0';
    return buf;
}

/* ---- locale-independent numbers ----------------------------------------------------------- */

/* Decimal number [+-](digits[.digits]|.digits)[(e|E)[+-]digits]: no hex, no inf/nan, no
 * spaces. The grammar is checked here; strtod does the correctly rounded conversion on a copy
 * whose '.' is replaced by the current locale's decimal point, so "1.5" means 1.5 whatever
 * setlocale() the application made. */
static int parse_double(const char *s, size_t n, double *out)
{
    if (n == 0 || n > MAX_NUMBER_CHARS)
        return 0;
    size_t i = 0, digits = 0;
    if (s[i] == '+' || s[i] == '-')
        i++;
    while (i < n && s[i] >= '0' && s[i] <= '9')
        i++, digits++;
    size_t dot = n;
    if (i < n && s[i] == '.') {
        dot = i++;
        while (i < n && s[i] >= '0' && s[i] <= '9')
            i++, digits++;
    }
    if (digits == 0)
        return 0;
    if (i < n && (s[i] == 'e' || s[i] == 'E')) {
        i++;
        if (i < n && (s[i] == '+' || s[i] == '-'))
            i++;
        size_t exp_digits = 0;
        while (i < n && s[i] >= '0' && s[i] <= '9')
            i++, exp_digits++;
        if (exp_digits == 0)
            return 0;
    }
    if (i != n)
        return 0;

    const char *point = localeconv()->decimal_point;
    if (!point || !point[0])
        point = ".";
    size_t point_len = strlen(point);
    char buf[MAX_NUMBER_CHARS + 8];
    if (dot == n || point_len > 4) {
        memcpy(buf, s, n);
        buf[n] = '\0';
    } else {
        memcpy(buf, s, dot);
        memcpy(buf + dot, point, point_len);
        memcpy(buf + dot + point_len, s + dot + 1, n - dot - 1);
        buf[n - 1 + point_len] = '\0';
    }
    char *end = NULL;
    double v = strtod(buf, &end);
    if (!end || *end != '\0' || !isfinite(v))
        return 0;
    *out = v;
    return 1;
}

/* Non-negative decimal integer <= INT32_MAX, digits only. */
static int parse_int(const char *s, size_t n, int32_t *out)
{
    if (n == 0 || n > 10)
        return 0;
    int64_t v = 0;
    for (size_t i = 0; i < n; i++) {
        if (s[i] < '0' || s[i] > '9')
            return 0;
        v = v * 10 + (s[i] - '0');
    }
    if (v > INT32_MAX)
        return 0;
    *out = (int32_t)v;
    return 1;
}

/* Shortest "%.Ng" that reads back to exactly `v`, with '.' as the decimal point (at 17 digits
 * every double round-trips, so the loop always returns). */
static void format_double(char *buf, size_t size, double v)
{
    for (int prec = 1; prec <= 17; prec++) {
        snprintf(buf, size, "%.*g", prec, v);
        const char *point = localeconv()->decimal_point;
        if (point && point[0] && strcmp(point, ".") != 0) {
            char *at = strstr(buf, point);
            if (at) {
                size_t pl = strlen(point);
                *at = '.';
                memmove(at + 1, at + pl, strlen(at + pl) + 1);
            }
        }
        /* Plain notation where %g allows it ("20", not "2e+01"). */
        int plain_ok = strchr(buf, 'e') == NULL || fabs(v) >= 1e15 || fabs(v) < 1e-4;
        double back;
        if (plain_ok && parse_double(buf, strlen(buf), &back) && back == v)
            return;
    }
}

/* ---- validation --------------------------------------------------------------------------- */

static int cmp_id_index(const void *a, const void *b)
{
    const struct id_index *x = a, *y = b;
    if (x->id != y->id)
        return x->id < y->id ? -1 : 1;
    return x->index < y->index ? -1 : (x->index > y->index);
}

struct by_radius {
    double radius;
    uint32_t index;
};

static int cmp_radius_desc(const void *a, const void *b)
{
    const struct by_radius *x = a, *y = b;
    if (x->radius != y->radius)
        return x->radius > y->radius ? -1 : 1;
    return x->index < y->index ? -1 : (x->index > y->index);
}

struct cell {
    int64_t cx, cy;
    int32_t level; /* cell side 2^level mm */
    int32_t head;  /* first circle in the cell, -1: empty slot */
};

static int level_of(double radius)
{
    /* Smallest L with 2^L >= 2 * radius. */
    int e;
    double m = frexp(2.0 * radius, &e);
    return m == 0.5 ? e - 1 : e;
}

static uint64_t mix(uint64_t h)
{
    h ^= h >> 33;
    h *= 0xff51afd7ed558ccdULL;
    h ^= h >> 33;
    h *= 0xc4ceb9fe1a85ec53ULL;
    h ^= h >> 33;
    return h;
}

static size_t cell_slot(const struct cell *table, size_t mask, int32_t level, int64_t cx,
                        int64_t cy)
{
    uint64_t h = mix((uint64_t)cx * 0x9e3779b97f4a7c15ULL ^ mix((uint64_t)cy) ^
                     (uint64_t)(uint32_t)level * 0x632be59bd9b4e019ULL);
    size_t slot = (size_t)h & mask;
    while (table[slot].head >= 0 &&
           (table[slot].level != level || table[slot].cx != cx || table[slot].cy != cy))
        slot = (slot + 1) & mask;
    return slot;
}

/* Finds a pair of circles whose discs overlap or touch (d <= r1 + r2), in O(n log n).
 *
 * Circles are inserted largest first into a hash of square cells, one grid per power-of-two
 * level: a circle of radius r lives on the level whose cell side s is the smallest power of two
 * with s >= 2r.
 * Before inserting circle i, every circle already inserted has r_j >= r_i, so it sits on a
 * level L >= level(i) with r_i, r_j <= s_L / 2; an overlap then needs |dx|, |dy| <= s_L, i.e.
 * a cell within one of i's cell on that level. The inserted circles never overlap (we stop at
 * the first overlap), so a cell holds a bounded number of them, and radii in [1e-6, 1e6] mm
 * span at most ~40 levels: the cost per circle is bounded. */
static rigcal_status_t find_overlap(const rigcal_circle_t *c, size_t n, size_t *first,
                                    size_t *second)
{
    *first = *second = n;
    if (n < 2)
        return RIGCAL_STATUS_OK;
    size_t cap = 4;
    while (cap < 2 * n)
        cap *= 2;
    struct by_radius *order = malloc(n * sizeof *order);
    struct cell *table = malloc(cap * sizeof *table);
    int32_t *next = malloc(n * sizeof *next);
    if (!order || !table || !next) {
        free(order);
        free(table);
        free(next);
        return RIGCAL_STATUS_NOMEM;
    }
    for (size_t i = 0; i < n; i++) {
        order[i].radius = c[i].radius;
        order[i].index = (uint32_t)i;
    }
    qsort(order, n, sizeof *order, cmp_radius_desc);
    for (size_t s = 0; s < cap; s++)
        table[s].head = -1;
    int32_t levels[64];
    size_t nlevels = 0;
    size_t mask = cap - 1;

    for (size_t k = 0; k < n && *first == n; k++) {
        uint32_t i = order[k].index;
        int li = level_of(c[i].radius);
        for (size_t l = 0; l < nlevels && *first == n; l++) {
            double side = ldexp(1.0, levels[l]);
            int64_t cx = (int64_t)floor(c[i].x / side), cy = (int64_t)floor(c[i].y / side);
            for (int64_t dy = -1; dy <= 1 && *first == n; dy++) {
                for (int64_t dx = -1; dx <= 1 && *first == n; dx++) {
                    size_t slot = cell_slot(table, mask, levels[l], cx + dx, cy + dy);
                    for (int32_t j = table[slot].head; j >= 0; j = next[j]) {
                        double ex = c[j].x - c[i].x, ey = c[j].y - c[i].y;
                        double rr = c[j].radius + c[i].radius;
                        if (ex * ex + ey * ey <= rr * rr) {
                            *first = (size_t)j < i ? (size_t)j : i;
                            *second = (size_t)j < i ? i : (size_t)j;
                            break;
                        }
                    }
                }
            }
        }
        if (*first != n)
            break;
        if (nlevels == 0 || levels[nlevels - 1] != li) {
            assert(nlevels < sizeof levels / sizeof levels[0]);
            levels[nlevels++] = li;
        } /* levels only decrease: radii are sorted */
        double side = ldexp(1.0, li);
        int64_t cx = (int64_t)floor(c[i].x / side), cy = (int64_t)floor(c[i].y / side);
        size_t slot = cell_slot(table, mask, li, cx, cy);
        if (table[slot].head < 0) {
            table[slot].cx = cx;
            table[slot].cy = cy;
            table[slot].level = li;
        }
        next[i] = table[slot].head;
        table[slot].head = (int32_t)i;
    }
    free(order);
    free(table);
    free(next);
    return RIGCAL_STATUS_OK;
}

static int32_t line_of(const int32_t *lines, size_t i)
{
    return lines ? lines[i] : 0;
}

/* Checks one circle's values; returns a message or NULL. */
static const char *circle_problem(const rigcal_circle_t *c)
{
    if (c->id < 0)
        return "negative id";
    if (!isfinite(c->x) || !isfinite(c->y) || !isfinite(c->radius) || !isfinite(c->inner_radius))
        return "non-finite value";
    if (fabs(c->x) > MAX_ABS_COORD || fabs(c->y) > MAX_ABS_COORD)
        return "centre further than 1e6 mm from the origin";
    if (c->radius <= 0)
        return "radius must be > 0";
    if (c->radius < MIN_RADIUS || c->radius > MAX_RADIUS)
        return "radius outside [1e-6, 1e6] mm";
    if (c->kind == RIGCAL_CIRCLE_DOT) {
        if (c->inner_radius != 0)
            return "a dot has no inner radius";
    } else if (c->kind == RIGCAL_CIRCLE_RING) {
        if (!(c->inner_radius > 0))
            return "ring inner radius must be > 0";
        if (!(c->inner_radius < c->radius))
            return "ring inner radius must be < its outer radius";
    } else {
        return "unknown circle kind";
    }
    return NULL;
}

/* Validates a circle list: values, unique ids, no overlaps. `lines` (may be NULL) gives each
 * circle's source line for the error. INVAL with `error` set, or NOMEM. */
static rigcal_status_t validate(const rigcal_circle_t *c, size_t n, const int32_t *lines,
                                rigcal_target_error_t *error, struct id_index **by_id_out)
{
    if (n == 0) {
        set_error(error, 0, "target has no circles");
        return RIGCAL_STATUS_INVAL;
    }
    if (n > MAX_CIRCLES) {
        set_error(error, 0, "more than %d circles", MAX_CIRCLES);
        return RIGCAL_STATUS_INVAL;
    }
    for (size_t i = 0; i < n; i++) {
        const char *why = circle_problem(&c[i]);
        if (why) {
            set_error(error, line_of(lines, i), "circle %ld: %s", (long)c[i].id, why);
            return RIGCAL_STATUS_INVAL;
        }
    }
    struct id_index *by_id = malloc(n * sizeof *by_id);
    if (!by_id)
        return RIGCAL_STATUS_NOMEM;
    for (size_t i = 0; i < n; i++) {
        by_id[i].id = c[i].id;
        by_id[i].index = (uint32_t)i;
    }
    qsort(by_id, n, sizeof *by_id, cmp_id_index);
    size_t dup = n, dup_first = n;
    for (size_t k = 1; k < n; k++) {
        if (by_id[k].id == by_id[k - 1].id && by_id[k].index < dup &&
            (k < 2 || by_id[k - 2].id != by_id[k].id)) {
            dup = by_id[k].index;
            dup_first = by_id[k - 1].index;
        }
    }
    if (dup != n) {
        if (lines)
            set_error(error, lines[dup], "duplicate id %ld (first on line %ld)", (long)c[dup].id,
                      (long)lines[dup_first]);
        else
            set_error(error, 0, "duplicate id %ld", (long)c[dup].id);
        free(by_id);
        return RIGCAL_STATUS_INVAL;
    }
    size_t a, b;
    rigcal_status_t st = find_overlap(c, n, &a, &b);
    if (st != RIGCAL_STATUS_OK) {
        free(by_id);
        return st;
    }
    if (a != n) {
        if (lines)
            set_error(error, lines[b], "circles %ld (line %ld) and %ld (line %ld) overlap",
                      (long)c[a].id, (long)lines[a], (long)c[b].id, (long)lines[b]);
        else
            set_error(error, 0, "circles %ld and %ld overlap", (long)c[a].id, (long)c[b].id);
        free(by_id);
        return RIGCAL_STATUS_INVAL;
    }
    *by_id_out = by_id;
    return RIGCAL_STATUS_OK;
}

/* ---- construction ------------------------------------------------------------------------- */

struct shape {
    double radius, inner;
    int kind;
    uint32_t index;
};

static int cmp_shape(const void *a, const void *b)
{
    const struct shape *x = a, *y = b;
    if (x->radius != y->radius)
        return x->radius < y->radius ? -1 : 1;
    if (x->kind != y->kind)
        return x->kind < y->kind ? -1 : 1;
    if (x->inner != y->inner)
        return x->inner < y->inner ? -1 : 1;
    return x->index < y->index ? -1 : (x->index > y->index);
}

static int same_shape(const struct shape *x, const struct shape *y)
{
    return x->radius == y->radius && x->kind == y->kind && x->inner == y->inner;
}

/* The regular circles are those of the most frequent (radius, kind, inner) shape, ties going to
 * the smaller radius; every other circle is a marker. Returns the regular radius. */
static rigcal_status_t derive_markers(rigcal_circle_t *c, size_t n, double *regular_radius)
{
    struct shape *s = malloc(n * sizeof *s);
    if (!s)
        return RIGCAL_STATUS_NOMEM;
    for (size_t i = 0; i < n; i++) {
        s[i].radius = c[i].radius;
        s[i].inner = c[i].inner_radius;
        s[i].kind = (int)c[i].kind;
        s[i].index = (uint32_t)i;
    }
    qsort(s, n, sizeof *s, cmp_shape);
    size_t best = 0, best_count = 0;
    for (size_t k = 0; k < n;) {
        size_t e = k + 1;
        while (e < n && same_shape(&s[e], &s[k]))
            e++;
        if (e - k > best_count) {
            best = k;
            best_count = e - k;
        }
        k = e;
    }
    struct shape regular = s[best];
    for (size_t i = 0; i < n; i++) {
        struct shape me = {c[i].radius, c[i].inner_radius, (int)c[i].kind, 0};
        c[i].marker = same_shape(&me, &regular) ? 0 : 1;
    }
    *regular_radius = regular.radius;
    free(s);
    return RIGCAL_STATUS_OK;
}

/* Takes ownership of `circles` (malloc'd, n entries) whatever happens. */
static rigcal_status_t finish(rigcal_target_t **out, rigcal_target_error_t *error,
                              rigcal_circle_t *circles, size_t n, const int32_t *lines,
                              const rigcal_target_info_t *info, const double *plate,
                              const char *name, int derive)
{
    struct id_index *by_id = NULL;
    rigcal_status_t st = validate(circles, n, lines, error, &by_id);
    if (st != RIGCAL_STATUS_OK) {
        free(circles);
        return st;
    }
    rigcal_target_t *t = calloc(1, sizeof *t);
    size_t name_len = strlen(name);
    char *name_copy = malloc(name_len + 1);
    if (!t || !name_copy) {
        free(t);
        free(name_copy);
        free(by_id);
        free(circles);
        return RIGCAL_STATUS_NOMEM;
    }
    memcpy(name_copy, name, name_len + 1);
    t->circles = circles;
    t->count = n;
    t->by_id = by_id;
    t->name = name_copy;
    t->info = *info;
    if (derive) {
        st = derive_markers(circles, n, &t->info.radius);
        if (st != RIGCAL_STATUS_OK) {
            rigcal_target_destroy(t);
            return st;
        }
    }

    /* Bounding box of the discs, then the plate: the given one must contain every disc. */
    double lo_x = INFINITY, lo_y = INFINITY, hi_x = -INFINITY, hi_y = -INFINITY;
    for (size_t i = 0; i < n; i++) {
        lo_x = fmin(lo_x, circles[i].x - circles[i].radius);
        lo_y = fmin(lo_y, circles[i].y - circles[i].radius);
        hi_x = fmax(hi_x, circles[i].x + circles[i].radius);
        hi_y = fmax(hi_y, circles[i].y + circles[i].radius);
    }
    if (plate) {
        for (size_t i = 0; i < n; i++) {
            const rigcal_circle_t *ci = &circles[i];
            if (ci->x - ci->radius < plate[0] || ci->y - ci->radius < plate[1] ||
                ci->x + ci->radius > plate[2] || ci->y + ci->radius > plate[3]) {
                set_error(error, line_of(lines, i), "circle %ld extends beyond the plate",
                          (long)ci->id);
                rigcal_target_destroy(t);
                return RIGCAL_STATUS_INVAL;
            }
        }
        memcpy(t->info.plate, plate, sizeof t->info.plate);
    } else if (info->layout == RIGCAL_TARGET_CUSTOM) {
        double margin = 2.0 * t->info.radius;
        t->info.plate[0] = lo_x - margin;
        t->info.plate[1] = lo_y - margin;
        t->info.plate[2] = hi_x + margin;
        t->info.plate[3] = hi_y + margin;
    } else {
        t->info.plate[0] = fmin(t->info.plate[0], lo_x);
        t->info.plate[1] = fmin(t->info.plate[1], lo_y);
        t->info.plate[2] = fmax(t->info.plate[2], hi_x);
        t->info.plate[3] = fmax(t->info.plate[3], hi_y);
    }
    clear_error(error);
    *out = t;
    return RIGCAL_STATUS_OK;
}

rigcal_status_t rigcal_target_create(rigcal_target_t **out, rigcal_target_error_t *error,
                                     const rigcal_circle_t *circles, size_t count, const char *name)
{
    if (out)
        *out = NULL;
    if (!out || (!circles && count > 0)) {
        set_error(error, 0, "invalid argument");
        return RIGCAL_STATUS_INVAL;
    }
    if (count == 0) {
        set_error(error, 0, "target has no circles");
        return RIGCAL_STATUS_INVAL;
    }
    if (count > MAX_CIRCLES) {
        set_error(error, 0, "more than %d circles", MAX_CIRCLES);
        return RIGCAL_STATUS_INVAL;
    }
    rigcal_circle_t *copy = malloc(count * sizeof *copy);
    if (!copy)
        return RIGCAL_STATUS_NOMEM;
    memcpy(copy, circles, count * sizeof *copy);
    rigcal_target_info_t info = {0};
    info.layout = RIGCAL_TARGET_CUSTOM;
    info.front_z = -1;
    return finish(out, error, copy, count, NULL, &info, NULL, name ? name : "", 1);
}

rigcal_status_t rigcal_target_create_builtin(rigcal_target_t **out, const char *name)
{
    if (out)
        *out = NULL;
    if (!out || !name)
        return RIGCAL_STATUS_INVAL;
    if (strcmp(name, "cumcm2008") != 0)
        return RIGCAL_STATUS_NOTFOUND;
    /* shared/DESIGN.md: A, B, C, D, E with ids 0..4, radius 12 mm. */
    static const double xy[5][2] = {{-50, 50}, {-20, 50}, {50, 50}, {50, -50}, {-50, -50}};
    rigcal_circle_t *c = calloc(5, sizeof *c);
    if (!c)
        return RIGCAL_STATUS_NOMEM;
    for (int i = 0; i < 5; i++) {
        c[i].id = i;
        c[i].x = xy[i][0];
        c[i].y = xy[i][1];
        c[i].radius = 12.0;
        c[i].kind = RIGCAL_CIRCLE_DOT;
        c[i].row = c[i].col = -1;
    }
    rigcal_target_info_t info = {0};
    info.layout = RIGCAL_TARGET_CUMCM2008;
    info.radius = 12.0;
    info.front_z = 1; /* the figure has y up, so the print faces +z */
    static const double plate[4] = {-80, -80, 80, 80};
    return finish(out, NULL, c, 5, NULL, &info, plate, "cumcm2008", 0);
}

/* ---- lattices ----------------------------------------------------------------------------- */

static const char *layout_prefix(rigcal_target_layout_t layout)
{
    switch (layout) {
    case RIGCAL_TARGET_GRID:
        return "grid";
    case RIGCAL_TARGET_ASYMMETRIC:
        return "agrid";
    case RIGCAL_TARGET_HEXAGONAL:
        return "hex";
    default:
        return NULL;
    }
}

static int site_holds_circle(rigcal_target_layout_t layout, int32_t row, int32_t col)
{
    return layout != RIGCAL_TARGET_HEXAGONAL || (row + col) % 2 == 0;
}

static void site_position(rigcal_target_layout_t layout, int32_t rows, int32_t cols, double pitch,
                          int32_t row, int32_t col, double *x, double *y)
{
    switch (layout) {
    case RIGCAL_TARGET_ASYMMETRIC:
        *x = (2.0 * col + (double)(row % 2)) * pitch;
        *y = row * pitch;
        break;
    case RIGCAL_TARGET_HEXAGONAL: {
        /* BoofCV createLayout: spaceX = d/2, spaceY = d sin 60 deg, centred. */
        double space_x = pitch / 2.0, space_y = pitch * (sqrt(3.0) / 2.0);
        double width = (cols - 1) * space_x, height = (rows - 1) * space_y;
        *x = col * space_x - width / 2.0;
        *y = row * space_y - height / 2.0;
        break;
    }
    default:
        *x = col * pitch;
        *y = row * pitch;
        break;
    }
}

/* Nearest-neighbour distance of the lattice in pitches. */
static double neighbour_distance(rigcal_target_layout_t layout)
{
    return layout == RIGCAL_TARGET_ASYMMETRIC ? sqrt(2.0) : 1.0;
}

typedef struct {
    int32_t row, col;
    rigcal_circle_kind_t kind;
    double radius, inner; /* radius 0: the grid radius */
} marker_t;

#define MAX_MARKERS 16

static rigcal_status_t build_grid(rigcal_target_t **out, rigcal_target_error_t *error,
                                  rigcal_target_layout_t layout, int32_t rows, int32_t cols,
                                  double pitch, double radius, const marker_t *markers,
                                  size_t nmarkers, const char *name)
{
    if (!layout_prefix(layout)) {
        set_error(error, 0, "not a lattice layout");
        return RIGCAL_STATUS_INVAL;
    }
    if (rows < 1 || cols < 1 || (int64_t)rows * cols > 2 * (int64_t)MAX_CIRCLES) {
        set_error(error, 0, "lattice size must be at least 1x1 and hold at most %d circles",
                  MAX_CIRCLES);
        return RIGCAL_STATUS_INVAL;
    }
    if (!isfinite(pitch) || pitch <= 0 || pitch > MAX_ABS_COORD || !isfinite(radius) ||
        radius < MIN_RADIUS || radius > MAX_RADIUS) {
        set_error(error, 0, "pitch and radius must be finite and > 0");
        return RIGCAL_STATUS_INVAL;
    }
    if (2.0 * radius >= neighbour_distance(layout) * pitch) {
        set_error(error, 0, "neighbouring circles touch or overlap: radius too large for pitch");
        return RIGCAL_STATUS_INVAL;
    }
    size_t n = 0;
    for (int32_t r = 0; r < rows; r++)
        for (int32_t c = 0; c < cols; c++)
            n += (size_t)site_holds_circle(layout, r, c);
    if (n > MAX_CIRCLES) {
        set_error(error, 0, "more than %d circles", MAX_CIRCLES);
        return RIGCAL_STATUS_INVAL;
    }
    double extent_x, extent_y;
    site_position(layout, rows, cols, pitch, rows - 1, cols - 1, &extent_x, &extent_y);
    if (fabs(extent_x) > MAX_ABS_COORD || fabs(extent_y) > MAX_ABS_COORD) {
        set_error(error, 0, "lattice wider than 1e6 mm");
        return RIGCAL_STATUS_INVAL;
    }
    for (size_t m = 0; m < nmarkers; m++) {
        const marker_t *mk = &markers[m];
        if (mk->row < 0 || mk->row >= rows || mk->col < 0 || mk->col >= cols ||
            !site_holds_circle(layout, mk->row, mk->col)) {
            set_error(error, 0, "marker site %ld:%ld holds no circle of this lattice",
                      (long)mk->row, (long)mk->col);
            return RIGCAL_STATUS_INVAL;
        }
        for (size_t o = 0; o < m; o++) {
            if (markers[o].row == mk->row && markers[o].col == mk->col) {
                set_error(error, 0, "two markers at site %ld:%ld", (long)mk->row, (long)mk->col);
                return RIGCAL_STATUS_INVAL;
            }
        }
    }
    rigcal_circle_t *circles = calloc(n, sizeof *circles);
    if (!circles)
        return RIGCAL_STATUS_NOMEM;
    size_t k = 0;
    double lo_x = INFINITY, lo_y = INFINITY, hi_x = -INFINITY, hi_y = -INFINITY;
    for (int32_t r = 0; r < rows; r++) {
        for (int32_t c = 0; c < cols; c++) {
            if (!site_holds_circle(layout, r, c))
                continue;
            rigcal_circle_t *ci = &circles[k];
            ci->id = (int32_t)k;
            ci->row = r;
            ci->col = c;
            site_position(layout, rows, cols, pitch, r, c, &ci->x, &ci->y);
            ci->radius = radius;
            ci->kind = RIGCAL_CIRCLE_DOT;
            for (size_t m = 0; m < nmarkers; m++) {
                if (markers[m].row == r && markers[m].col == c) {
                    ci->marker = 1;
                    ci->kind = markers[m].kind;
                    if (markers[m].radius > 0)
                        ci->radius = markers[m].radius;
                    ci->inner_radius = markers[m].inner;
                }
            }
            lo_x = fmin(lo_x, ci->x);
            lo_y = fmin(lo_y, ci->y);
            hi_x = fmax(hi_x, ci->x);
            hi_y = fmax(hi_y, ci->y);
            k++;
        }
    }
    rigcal_target_info_t info = {0};
    info.layout = layout;
    info.rows = rows;
    info.cols = cols;
    info.pitch = pitch;
    info.radius = radius;
    /* BoofCV's hexagonal layout has y up on the print (see rigcal_target_create_grid) */
    info.front_z = layout == RIGCAL_TARGET_HEXAGONAL ? 1 : -1;
    info.plate[0] = lo_x - pitch;
    info.plate[1] = lo_y - pitch;
    info.plate[2] = hi_x + pitch;
    info.plate[3] = hi_y + pitch;
    return finish(out, error, circles, n, NULL, &info, NULL, name, 0);
}

static void grid_name(char *buf, size_t size, rigcal_target_layout_t layout, int32_t rows,
                      int32_t cols, double pitch, double radius)
{
    char p[32], r[32];
    format_double(p, sizeof p, pitch);
    format_double(r, sizeof r, radius);
    snprintf(buf, size, "%s:%ldx%ld:%s:%s", layout_prefix(layout), (long)rows, (long)cols, p, r);
}

rigcal_status_t rigcal_target_create_grid(rigcal_target_t **out, rigcal_target_layout_t layout,
                                          int32_t rows, int32_t cols, double pitch, double radius)
{
    if (out)
        *out = NULL;
    if (!out || !layout_prefix(layout))
        return RIGCAL_STATUS_INVAL;
    char name[128];
    grid_name(name, sizeof name, layout, rows, cols, pitch, radius);
    return build_grid(out, NULL, layout, rows, cols, pitch, radius, NULL, 0, name);
}

/* ---- target files ------------------------------------------------------------------------- */

typedef struct {
    const char *s;
    size_t n;
} token_t;

static int is_space(char ch)
{
    return ch == ' ' || ch == '\t' || ch == '\r';
}

static int is_control(unsigned char ch)
{
    return (ch < 0x20 && ch != '\t' && ch != '\r') || ch == 0x7f;
}

struct parse_state {
    rigcal_circle_t *circles;
    int32_t *lines;
    size_t count, cap;
};

static rigcal_status_t push_circle(struct parse_state *ps, const rigcal_circle_t *c, int32_t line)
{
    if (ps->count == ps->cap) {
        size_t cap = ps->cap ? 2 * ps->cap : 64;
        rigcal_circle_t *nc = realloc(ps->circles, cap * sizeof *nc);
        if (!nc)
            return RIGCAL_STATUS_NOMEM;
        ps->circles = nc;
        int32_t *nl = realloc(ps->lines, cap * sizeof *nl);
        if (!nl)
            return RIGCAL_STATUS_NOMEM;
        ps->lines = nl;
        ps->cap = cap;
    }
    ps->circles[ps->count] = *c;
    ps->lines[ps->count] = line;
    ps->count++;
    return RIGCAL_STATUS_OK;
}

static int token_is(const token_t *t, const char *word)
{
    size_t n = strlen(word);
    return t->n == n && memcmp(t->s, word, n) == 0;
}

#define MAX_TOKENS 8

rigcal_status_t rigcal_target_parse(rigcal_target_t **out, rigcal_target_error_t *error,
                                    const char *text, size_t length)
{
    if (out)
        *out = NULL;
    clear_error(error);
    if (!out || (!text && length > 0)) {
        set_error(error, 0, "invalid argument");
        return RIGCAL_STATUS_INVAL;
    }
    if (length > MAX_TEXT_BYTES) {
        set_error(error, 0, "target text larger than 16 MiB");
        return RIGCAL_STATUS_RANGE;
    }
    struct parse_state ps = {0};
    double plate[4];
    int have_plate = 0, plate_line = 0, name_line = 0, face_line = 0, continues_line = 0;
    int32_t front_z = -1;
    char name[MAX_NAME + 1] = "";
    char q[40];
    rigcal_status_t st = RIGCAL_STATUS_OK;
    int32_t line = 0;
    size_t pos = 0;

    while (pos < length && st == RIGCAL_STATUS_OK) {
        line++;
        const char *s = text + pos;
        const char *nl = memchr(s, '\n', length - pos);
        size_t n = nl ? (size_t)(nl - s) : length - pos;
        pos += n + (nl ? 1 : 0);
        if (memchr(s, '\0', n)) {
            set_error(error, line, "NUL byte in target text");
            st = RIGCAL_STATUS_FORMAT;
            break;
        }
        size_t content = n; /* up to the comment */
        const char *hash = memchr(s, '#', n);
        if (hash)
            content = (size_t)(hash - s);
        token_t tok[MAX_TOKENS];
        size_t ntok = 0, i = 0;
        int too_many = 0;
        while (i < content) {
            while (i < content && is_space(s[i]))
                i++;
            if (i >= content)
                break;
            size_t start = i;
            while (i < content && !is_space(s[i]))
                i++;
            if (ntok == MAX_TOKENS) {
                too_many = 1;
                break;
            }
            tok[ntok].s = s + start;
            tok[ntok].n = i - start;
            ntok++;
        }
        if (ntok == 0)
            continue;
        for (size_t k = 0; k < content; k++) {
            if (is_control((unsigned char)s[k])) {
                set_error(error, line, "control character 0x%02x", (unsigned)(unsigned char)s[k]);
                st = RIGCAL_STATUS_FORMAT;
                break;
            }
        }
        if (st != RIGCAL_STATUS_OK)
            break;

        const token_t *d = &tok[0];
        if (token_is(d, "circle") || token_is(d, "ring")) {
            int ring = token_is(d, "ring");
            size_t want = ring ? 6 : 5;
            if (ntok < want) {
                set_error(error, line,
                          ring ? "expected: ring ID X Y RADIUS INNER_RADIUS"
                               : "expected: circle ID X Y RADIUS");
                st = RIGCAL_STATUS_FORMAT;
                break;
            }
            if (ntok > want || too_many) {
                const token_t *junk = &tok[want < ntok ? want : ntok - 1];
                set_error(error, line, "trailing junk '%s'", quote(q, sizeof q, junk->s, junk->n));
                st = RIGCAL_STATUS_FORMAT;
                break;
            }
            if (ps.count >= MAX_CIRCLES) {
                set_error(error, line, "more than %d circles", MAX_CIRCLES);
                st = RIGCAL_STATUS_FORMAT;
                break;
            }
            rigcal_circle_t c = {0};
            c.row = c.col = -1;
            c.kind = ring ? RIGCAL_CIRCLE_RING : RIGCAL_CIRCLE_DOT;
            if (!parse_int(tok[1].s, tok[1].n, &c.id)) {
                set_error(error, line, "id '%s' is not an integer in [0, 2147483647]",
                          quote(q, sizeof q, tok[1].s, tok[1].n));
                st = RIGCAL_STATUS_FORMAT;
                break;
            }
            double *field[4] = {&c.x, &c.y, &c.radius, &c.inner_radius};
            static const char *what[4] = {"X", "Y", "RADIUS", "INNER_RADIUS"};
            for (size_t k = 2; k < want; k++) {
                if (!parse_double(tok[k].s, tok[k].n, field[k - 2])) {
                    set_error(error, line, "%s '%s' is not a finite decimal number", what[k - 2],
                              quote(q, sizeof q, tok[k].s, tok[k].n));
                    st = RIGCAL_STATUS_FORMAT;
                    break;
                }
            }
            if (st != RIGCAL_STATUS_OK)
                break;
            const char *why = circle_problem(&c);
            if (why) {
                set_error(error, line, "circle %ld: %s", (long)c.id, why);
                st = RIGCAL_STATUS_FORMAT;
                break;
            }
            st = push_circle(&ps, &c, line);
        } else if (token_is(d, "plate")) {
            if (have_plate) {
                set_error(error, line, "second plate line (first on line %d)", plate_line);
                st = RIGCAL_STATUS_FORMAT;
                break;
            }
            if (ntok < 5) {
                set_error(error, line, "expected: plate XMIN YMIN XMAX YMAX");
                st = RIGCAL_STATUS_FORMAT;
                break;
            }
            if (ntok > 5 || too_many) {
                set_error(error, line, "trailing junk '%s'",
                          quote(q, sizeof q, tok[5 < ntok ? 5 : ntok - 1].s,
                                tok[5 < ntok ? 5 : ntok - 1].n));
                st = RIGCAL_STATUS_FORMAT;
                break;
            }
            for (size_t k = 1; k < 5; k++) {
                if (!parse_double(tok[k].s, tok[k].n, &plate[k - 1]) ||
                    fabs(plate[k - 1]) > 2 * MAX_ABS_COORD) {
                    set_error(error, line, "plate value '%s' is not a finite decimal number",
                              quote(q, sizeof q, tok[k].s, tok[k].n));
                    st = RIGCAL_STATUS_FORMAT;
                    break;
                }
            }
            if (st != RIGCAL_STATUS_OK)
                break;
            if (!(plate[0] < plate[2] && plate[1] < plate[3])) {
                set_error(error, line, "plate needs XMIN < XMAX and YMIN < YMAX");
                st = RIGCAL_STATUS_FORMAT;
                break;
            }
            have_plate = 1;
            plate_line = line;
        } else if (token_is(d, "name")) {
            if (name_line) {
                set_error(error, line, "second name line (first on line %d)", name_line);
                st = RIGCAL_STATUS_FORMAT;
                break;
            }
            if (ntok < 2) {
                set_error(error, line, "expected: name NAME");
                st = RIGCAL_STATUS_FORMAT;
                break;
            }
            /* NAME is the rest of the line up to a comment, trimmed. */
            const char *b = tok[1].s;
            const char *e = s + content;
            while (e > b && is_space(e[-1]))
                e--;
            if ((size_t)(e - b) > MAX_NAME) {
                set_error(error, line, "name longer than %d bytes", MAX_NAME);
                st = RIGCAL_STATUS_FORMAT;
                break;
            }
            for (const char *p = b; p < e; p++) {
                if (*p == '\t' || *p == '\r') {
                    set_error(error, line, "name contains a tab or carriage return");
                    st = RIGCAL_STATUS_FORMAT;
                    break;
                }
            }
            if (st != RIGCAL_STATUS_OK)
                break;
            memcpy(name, b, (size_t)(e - b));
            name[e - b] = '\0';
            name_line = line;
        } else if (token_is(d, "face")) {
            if (face_line) {
                set_error(error, line, "second face line (first on line %d)", face_line);
                st = RIGCAL_STATUS_FORMAT;
                break;
            }
            if (ntok < 2 || !(token_is(&tok[1], "+z") || token_is(&tok[1], "-z"))) {
                set_error(error, line, "expected: face +z or face -z");
                st = RIGCAL_STATUS_FORMAT;
                break;
            }
            if (ntok > 2 || too_many) {
                set_error(error, line, "trailing junk '%s'",
                          quote(q, sizeof q, tok[2].s, tok[2].n));
                st = RIGCAL_STATUS_FORMAT;
                break;
            }
            front_z = token_is(&tok[1], "+z") ? 1 : -1;
            face_line = line;
        } else if (token_is(d, "continues")) {
            if (continues_line) {
                set_error(error, line, "second continues line (first on line %d)", continues_line);
                st = RIGCAL_STATUS_FORMAT;
                break;
            }
            if (ntok > 1 || too_many) {
                set_error(error, line, "trailing junk '%s'",
                          quote(q, sizeof q, tok[1].s, tok[1].n));
                st = RIGCAL_STATUS_FORMAT;
                break;
            }
            continues_line = line;
        } else {
            set_error(error, line, "unknown directive '%s'", quote(q, sizeof q, d->s, d->n));
            st = RIGCAL_STATUS_FORMAT;
        }
    }
    if (st == RIGCAL_STATUS_OK && ps.count == 0) {
        set_error(error, 0, "target has no circles");
        st = RIGCAL_STATUS_FORMAT;
    }
    if (st != RIGCAL_STATUS_OK) {
        free(ps.circles);
        free(ps.lines);
        return st;
    }
    rigcal_target_info_t info = {0};
    info.layout = RIGCAL_TARGET_CUSTOM;
    info.front_z = front_z;
    info.lattice_continues = continues_line != 0;
    st = finish(out, error, ps.circles, ps.count, ps.lines, &info, have_plate ? plate : NULL, name,
                1);
    free(ps.lines);
    return st == RIGCAL_STATUS_INVAL ? RIGCAL_STATUS_FORMAT : st;
}

static const char *errno_text(int e)
{
    switch (e) {
    case ENOENT:
        return "no such file or directory";
    case EACCES:
        return "permission denied";
    case EISDIR:
        return "is a directory";
    case ENOTDIR:
        return "a path component is not a directory";
    case ENAMETOOLONG:
        return "file name too long";
    case ELOOP:
        return "too many symbolic links";
    case EIO:
        return "input/output error";
    case ENOMEM:
        return "out of memory";
    default:
        return "cannot read";
    }
}

rigcal_status_t rigcal_target_load(rigcal_target_t **out, rigcal_target_error_t *error,
                                   const char *path)
{
    if (out)
        *out = NULL;
    clear_error(error);
    if (!out || !path) {
        set_error(error, 0, "invalid argument");
        return RIGCAL_STATUS_INVAL;
    }
    char q[96];
    errno = 0;
    FILE *f = fopen(path, "rb");
    if (!f) {
        set_error(error, 0, "cannot open '%s': %s", quote(q, sizeof q, path, strlen(path)),
                  errno_text(errno));
        return RIGCAL_STATUS_IO;
    }
    size_t cap = 0, len = 0;
    char *buf = NULL;
    rigcal_status_t st = RIGCAL_STATUS_OK;
    for (;;) {
        if (len == cap) {
            if (cap > MAX_TEXT_BYTES) {
                set_error(error, 0, "'%s' is larger than 16 MiB",
                          quote(q, sizeof q, path, strlen(path)));
                st = RIGCAL_STATUS_RANGE;
                break;
            }
            size_t ncap = cap ? 2 * cap : 65536;
            if (ncap > MAX_TEXT_BYTES + 1)
                ncap = MAX_TEXT_BYTES + 1;
            char *nb = realloc(buf, ncap);
            if (!nb) {
                st = RIGCAL_STATUS_NOMEM;
                break;
            }
            buf = nb;
            cap = ncap;
        }
        errno = 0;
        size_t got = fread(buf + len, 1, cap - len, f);
        len += got;
        if (got == 0) {
            if (ferror(f)) {
                set_error(error, 0, "cannot read '%s': %s", quote(q, sizeof q, path, strlen(path)),
                          errno_text(errno));
                st = RIGCAL_STATUS_IO;
            }
            break;
        }
        if (len > MAX_TEXT_BYTES) {
            set_error(error, 0, "'%s' is larger than 16 MiB",
                      quote(q, sizeof q, path, strlen(path)));
            st = RIGCAL_STATUS_RANGE;
            break;
        }
    }
    fclose(f);
    if (st == RIGCAL_STATUS_OK)
        st = rigcal_target_parse(out, error, buf, len);
    free(buf);
    return st;
}

/* ---- specs -------------------------------------------------------------------------------- */

/* Splits s[0..n) at the first `sep` into head and rest; returns 0 if absent. */
static int split(const char *s, size_t n, char sep, token_t *head, token_t *rest)
{
    const char *at = memchr(s, sep, n);
    if (!at)
        return 0;
    head->s = s;
    head->n = (size_t)(at - s);
    rest->s = at + 1;
    rest->n = n - head->n - 1;
    return 1;
}

/* `R:C:V[:W]` into row, col and one or two numbers. Returns the count of numbers, or 0. */
static int parse_site(const token_t *t, int32_t *row, int32_t *col, double *v, double *w)
{
    token_t a, b, c, d = {0}, rest;
    if (!split(t->s, t->n, ':', &a, &rest) || !split(rest.s, rest.n, ':', &b, &rest))
        return 0;
    int count = 1;
    if (split(rest.s, rest.n, ':', &c, &d))
        count = 2;
    else
        c = rest;
    if (!parse_int(a.s, a.n, row) || !parse_int(b.s, b.n, col) || !parse_double(c.s, c.n, v))
        return 0;
    if (count == 2 && !parse_double(d.s, d.n, w))
        return 0;
    return count;
}

static rigcal_status_t from_grid_spec(rigcal_target_t **out, rigcal_target_error_t *error,
                                      rigcal_target_layout_t layout, const char *spec,
                                      const char *body)
{
    char q[64];
    size_t n = strlen(body);
    token_t lattice = {body, n}, markers_part = {body + n, 0};
    const char *comma = memchr(body, ',', n);
    if (comma) {
        lattice.n = (size_t)(comma - body);
        markers_part.s = comma + 1;
        markers_part.n = n - lattice.n - 1;
    }
    token_t size, rest, pitch_t, radius_t, rows_t, cols_t;
    int32_t rows, cols;
    double pitch, radius;
    if (!split(lattice.s, lattice.n, ':', &size, &rest) ||
        !split(rest.s, rest.n, ':', &pitch_t, &radius_t) ||
        !split(size.s, size.n, 'x', &rows_t, &cols_t) || !parse_int(rows_t.s, rows_t.n, &rows) ||
        !parse_int(cols_t.s, cols_t.n, &cols) || !parse_double(pitch_t.s, pitch_t.n, &pitch) ||
        !parse_double(radius_t.s, radius_t.n, &radius)) {
        set_error(error, 0, "bad spec '%s': expected %s:ROWSxCOLS:PITCH:RADIUS[,marker...]",
                  quote(q, sizeof q, spec, strlen(spec)), layout_prefix(layout));
        return RIGCAL_STATUS_INVAL;
    }
    marker_t markers[MAX_MARKERS];
    size_t nmarkers = 0;
    char name[512];
    grid_name(name, sizeof name, layout, rows, cols, pitch, radius);
    token_t remaining = markers_part;
    for (int more = comma != NULL; more;) {
        token_t item = remaining, after = {body + n, 0};
        more = split(remaining.s, remaining.n, ',', &item, &after);
        remaining = after;
        token_t key, value;
        marker_t mk = {0};
        double v = 0, w = 0;
        int nv = 0, is_dot = 0, is_ring = 0;
        if (split(item.s, item.n, '=', &key, &value)) {
            is_dot = token_is(&key, "dot");
            is_ring = token_is(&key, "ring");
            if (is_dot || is_ring)
                nv = parse_site(&value, &mk.row, &mk.col, &v, &w);
        }
        if (nv == 0 || (is_dot && nv != 1)) {
            set_error(error, 0,
                      "bad marker '%s': expected dot=ROW:COL:RADIUS or "
                      "ring=ROW:COL:INNER[:OUTER]",
                      quote(q, sizeof q, item.s, item.n));
            return RIGCAL_STATUS_INVAL;
        }
        if (nmarkers == MAX_MARKERS) {
            set_error(error, 0, "more than %d markers", MAX_MARKERS);
            return RIGCAL_STATUS_INVAL;
        }
        if (is_dot) {
            mk.kind = RIGCAL_CIRCLE_DOT;
            mk.radius = v;
            if (!(v >= MIN_RADIUS && v <= MAX_RADIUS)) {
                set_error(error, 0, "marker radius must be in [1e-6, 1e6] mm");
                return RIGCAL_STATUS_INVAL;
            }
        } else {
            mk.kind = RIGCAL_CIRCLE_RING;
            mk.inner = v;
            mk.radius = nv == 2 ? w : radius;
            if (!(mk.radius >= MIN_RADIUS && mk.radius <= MAX_RADIUS && v > 0 && v < mk.radius)) {
                set_error(error, 0, "ring marker needs 0 < INNER < OUTER");
                return RIGCAL_STATUS_INVAL;
            }
        }
        markers[nmarkers++] = mk;
        char a[32], b[32];
        size_t used = strlen(name);
        format_double(a, sizeof a, is_dot ? mk.radius : mk.inner);
        if (is_ring && nv == 2) {
            format_double(b, sizeof b, mk.radius);
            snprintf(name + used, sizeof name - used, ",ring=%ld:%ld:%s:%s", (long)mk.row,
                     (long)mk.col, a, b);
        } else {
            snprintf(name + used, sizeof name - used, ",%s=%ld:%ld:%s", is_dot ? "dot" : "ring",
                     (long)mk.row, (long)mk.col, a);
        }
    }
    return build_grid(out, error, layout, rows, cols, pitch, radius, markers, nmarkers, name);
}

rigcal_status_t rigcal_target_from_spec(rigcal_target_t **out, rigcal_target_error_t *error,
                                        const char *spec)
{
    if (out)
        *out = NULL;
    clear_error(error);
    if (!out || !spec || !spec[0]) {
        set_error(error, 0, "invalid argument");
        return RIGCAL_STATUS_INVAL;
    }
    static const struct {
        const char *prefix;
        rigcal_target_layout_t layout;
    } kinds[] = {{"grid:", RIGCAL_TARGET_GRID},
                 {"agrid:", RIGCAL_TARGET_ASYMMETRIC},
                 {"hex:", RIGCAL_TARGET_HEXAGONAL}};
    for (size_t k = 0; k < sizeof kinds / sizeof kinds[0]; k++) {
        size_t pl = strlen(kinds[k].prefix);
        if (strncmp(spec, kinds[k].prefix, pl) == 0)
            return from_grid_spec(out, error, kinds[k].layout, spec, spec + pl);
    }
    rigcal_status_t st = rigcal_target_create_builtin(out, spec);
    if (st != RIGCAL_STATUS_NOTFOUND)
        return st;
    return rigcal_target_load(out, error, spec);
}

/* ---- access ------------------------------------------------------------------------------- */

void rigcal_target_destroy(rigcal_target_t *target)
{
    if (!target)
        return;
    free(target->circles);
    free(target->by_id);
    free(target->name);
    free(target);
}

const rigcal_circle_t *rigcal_target_circles(const rigcal_target_t *target, size_t *count)
{
    if (count)
        *count = target ? target->count : 0;
    return target ? target->circles : NULL;
}

const rigcal_circle_t *rigcal_target_find(const rigcal_target_t *target, int32_t id)
{
    if (!target)
        return NULL;
    size_t lo = 0, hi = target->count;
    while (lo < hi) {
        size_t mid = lo + (hi - lo) / 2;
        if (target->by_id[mid].id < id)
            lo = mid + 1;
        else
            hi = mid;
    }
    if (lo < target->count && target->by_id[lo].id == id)
        return &target->circles[target->by_id[lo].index];
    return NULL;
}

rigcal_status_t rigcal_target_get_info(rigcal_target_info_t *info, const rigcal_target_t *target)
{
    if (!info || !target)
        return RIGCAL_STATUS_INVAL;
    *info = target->info;
    return RIGCAL_STATUS_OK;
}

const char *rigcal_target_name(const rigcal_target_t *target)
{
    return target ? target->name : "";
}
