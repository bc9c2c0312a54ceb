/* SPDX-License-Identifier: MIT */
/* Planar circle targets: the built-in cumcm2008 target, grids by parameters, target files. */
#ifndef RIGCAL_TARGET_H
#define RIGCAL_TARGET_H

#include <stddef.h>
#include <stdint.h>

#include "rigcal/export.h"
#include "rigcal/status.h"

#ifdef __cplusplus
extern "C" {
#endif

/* The target plane is z = 0 of the target frame; all lengths in millimetres. Circles are dark on
 * a light plate unless the target says otherwise. */

typedef enum {
    RIGCAL_CIRCLE_DOT = 0,  /* a filled disc */
    RIGCAL_CIRCLE_RING = 1, /* a dark annulus (donut): outer `radius`, light hole `inner_radius` */
} rigcal_circle_kind_t;

typedef struct {
    int32_t id;          /* unique within the target, >= 0 */
    double x, y;         /* centre in the target frame, mm */
    double radius;       /* outer radius, mm, > 0 */
    double inner_radius; /* RING: radius of the hole, 0 < inner < radius; DOT: 0 */
    rigcal_circle_kind_t kind;
    int32_t marker;   /* 1: differs from the regular circles (size or kind), so it can fix the
                         target's orientation; 0 otherwise. Set by the library: for lattices
                         the spec's marker sites; for circle lists and files every circle
                         whose (radius, kind, inner_radius) differs from the most frequent
                         one (ties: the smaller radius is the regular one) */
    int32_t row, col; /* lattice position for grids; -1 for layouts without a lattice */
} rigcal_circle_t;

typedef enum {
    RIGCAL_TARGET_CUSTOM = 0,     /* a target file or a circle list: no lattice assumed */
    RIGCAL_TARGET_CUMCM2008 = 1,  /* the five-circle target of shared/DESIGN.md */
    RIGCAL_TARGET_GRID = 2,       /* symmetric: (col * pitch, row * pitch) */
    RIGCAL_TARGET_ASYMMETRIC = 3, /* OpenCV's: ((2 col + row mod 2) * pitch, row * pitch) */
    RIGCAL_TARGET_HEXAGONAL = 4,  /* BoofCV's hexagonal lattice, see rigcal_target_create_grid */
    /* Every lattice circle carries its row/col; ids are row-major over the circles. */
} rigcal_target_layout_t;

typedef struct {
    rigcal_target_layout_t layout;
    int32_t rows, cols;    /* lattice size for grids; 0 otherwise */
    double pitch;          /* lattice pitch (mm) for grids; 0 otherwise */
    double radius;         /* radius of the regular (non-marker) circles, mm */
    double plate[4];       /* the plate's extent: xmin, ymin, xmax, ymax (mm). Lattices: the
                              centres' bounding box grown by one pitch; files: the `plate` line,
                              else the discs' bounding box grown by one regular diameter;
                              cumcm2008: -80, -80, 80, 80 */
    int32_t light_on_dark; /* nonzero: light circles on a dark plate */
    /* The side of the plate that carries the print, as the sign of target-frame z: a camera
     * sees the print (not its mirror image) when its centre has z * front_z > 0 in target
     * coordinates. -1 for grids and target files (OpenCV's convention: x right, y down on the
     * print, z into the plate); +1 for cumcm2008, whose figure has y up, and for hexagonal grids
     * (BoofCV's frame: its renderer draws row 0 at the bottom of the page, so y is up on the
     * print). Identification rejects mirror-image views; the target file may set it with
     * `face +z` or `face -z`. */
    int32_t front_z;
    /* Nonzero: the listed circles are a sub-grid of a larger print whose lattice of regular
     * circles continues beyond them (a dot plate larger than the view, e.g. DICe's, which is
     * located by its markers). Identification then takes regular blobs on the lattice's
     * continuation for the plate's own dots, not for clutter, and needs markers to fix the
     * position. Target files set it with `continues`; 0 for everything else. */
    int32_t lattice_continues;
} rigcal_target_info_t;

/* Where a target text or spec failed: 1-based line (0 when not tied to a line, e.g. a spec, an
 * empty target or an unreadable file) and a NUL-terminated message without the line number. On
 * success line is 0 and message empty. */
typedef struct {
    int32_t line;
    char message[160];
} rigcal_target_error_t;

typedef struct rigcal_target rigcal_target_t;

/* Limits every target obeys: 1..100000 circles, ids 0..INT32_MAX, centres within 1e6 mm of the
 * origin, radii in [1e-6, 1e6] mm. Two circles overlap when their outer discs overlap or touch
 * (centre distance <= r1 + r2): touching discs merge into one blob. */

/* A target from a list of circles (copied; `marker` is recomputed, row/col kept; layout CUSTOM,
 * front_z -1). `name` may be NULL (""). `error` may be NULL. On failure *out is NULL. INVAL for
 * NULL arguments, no or too many circles, duplicate or negative ids, negative or zero radii,
 * bad ring radii (DOT: inner 0; RING: 0 < inner < radius), non-finite or out-of-range values or
 * overlapping circles (the error names the ids); NOMEM. The overlap check is O(n log n). */
RIGCAL_API rigcal_status_t rigcal_target_create(rigcal_target_t **out, rigcal_target_error_t *error,
                                                const rigcal_circle_t *circles, size_t count,
                                                const char *name);

/* A built-in target by name: "cumcm2008" (shared/DESIGN.md: radius 12 mm at A(-50, 50) id 0,
 * B(-20, 50) id 1, C(50, 50) id 2, D(50, -50) id 3, E(-50, -50) id 4, row/col -1, plate
 * +-80 mm, front_z +1). INVAL for NULL, NOTFOUND for an unknown name. */
RIGCAL_API rigcal_status_t rigcal_target_create_builtin(rigcal_target_t **out, const char *name);

/* A lattice target of rows x cols sites, circles of `radius` and lattice `pitch` (mm), front_z
 * -1 (HEXAGONAL: +1); its name is the canonical spec ("grid:7x7:25:7.5").
 * GRID: circle (row, col) at (col * pitch, row * pitch), id = row * cols + col.
 * ASYMMETRIC: OpenCV's asymmetric layout, ((2 col + row mod 2) * pitch, row * pitch), id = row *
 *   cols + col; rows = OpenCV patternSize.height, cols = patternSize.width.
 * HEXAGONAL: BoofCV's ConfigCircleHexagonalGrid(rows, cols, diameter, centerDistance = pitch)
 *   as laid out by CalibrationDetectorCircleHexagonalGrid.createLayout: only sites with
 *   (row + col) even hold a circle (row r: col = r mod 2, r mod 2 + 2, ...), centred on the
 *   origin,  x = col * pitch / 2 - (cols - 1) * pitch / 4,
 *            y = row * pitch * sin 60deg - (rows - 1) * pitch * sin 60deg / 2,
 *   so every nearest-neighbour distance is `pitch`; ids in BoofCV's layout order (row-major).
 *   These are BoofCV's own target coordinates, whose y is up on the print (BoofCV's renderer
 *   puts row 0 at the bottom of the page), hence front_z +1: with an even row count the lattice
 *   is not its own mirror image, and in the y-down frame of the other grids a real print would be
 *   taken for a mirror view.
 * INVAL for a non-lattice layout, rows or cols < 1, more than 100000 circles, a non-positive
 * pitch or radius, or neighbours that touch (2 radius >= pitch; ASYMMETRIC: >= sqrt 2 pitch). */
RIGCAL_API rigcal_status_t rigcal_target_create_grid(rigcal_target_t **out,
                                                     rigcal_target_layout_t layout, int32_t rows,
                                                     int32_t cols, double pitch, double radius);

/* Parses a target file's text (`length` bytes, need not be NUL-terminated, at most 16 MiB).
 * Format: one directive per line, tokens separated by spaces/tabs, `#` starts a comment
 * anywhere, blank lines ignored, LF or CRLF line ends, mm throughout:
 *   circle ID X Y RADIUS
 *   ring ID X Y RADIUS INNER_RADIUS
 *   plate XMIN YMIN XMAX YMAX          (optional, at most once; must contain every disc)
 *   name NAME                          (optional, at most once; the rest of the line, trimmed,
 *                                       up to 127 bytes)
 *   face +z | face -z                  (optional, at most once, default -z: see
 *                                       rigcal_target_info_t)
 *   continues                          (optional, at most once: the print's lattice of regular
 *                                       circles continues beyond the listed ones; see
 *                                       rigcal_target_info_t.lattice_continues)
 * ID is a decimal integer 0..INT32_MAX; numbers are plain decimals [+-]d[.d][e[+-]d] of at most
 * 64 characters (no hex, inf or nan), read with '.' as the decimal point whatever the C locale. The
 * layout is CUSTOM, row/col -1, markers derived as described at rigcal_circle_t. Returns FORMAT for
 * anything malformed or invalid (unknown directive, missing field, trailing junk, non-number, bad
 * radius, duplicate id, overlap, NUL or control bytes, more than 100000 circles, no circles) with
 * `error` naming the line (0 for "no circles"); RANGE for text over 16 MiB; INVAL for NULL
 * arguments; NOMEM. `error` may be NULL. On failure *out is NULL. */
RIGCAL_API rigcal_status_t rigcal_target_parse(rigcal_target_t **out, rigcal_target_error_t *error,
                                               const char *text, size_t length);

/* Reads and parses a target file, as rigcal_target_parse. IO (error says why) if it cannot be
 * opened or read, RANGE if it is larger than 16 MiB. */
RIGCAL_API rigcal_status_t rigcal_target_load(rigcal_target_t **out, rigcal_target_error_t *error,
                                              const char *path);

/* A target from a command-line spec: a built-in name, a lattice spec
 *   grid:ROWSxCOLS:PITCH:RADIUS  agrid:ROWSxCOLS:PITCH:RADIUS  hex:ROWSxCOLS:PITCH:RADIUS
 * (the layouts of rigcal_target_create_grid) followed by zero to 16 comma-separated markers,
 * each replacing the circle at lattice site (ROW, COL), which must hold one:
 *   ,dot=ROW:COL:RADIUS           a dot of another radius (e.g. a big origin dot)
 *   ,ring=ROW:COL:INNER[:OUTER]   a ring (donut), hole radius INNER, outer radius OUTER
 *                                 (default: the lattice radius)
 * e.g. "grid:10x10:20:5,dot=0:0:10" or "grid:8x10:3.5:0.7,ring=2:2:0.25:0.8". Markers get
 * marker = 1 and keep the lattice's layout, rows, cols and pitch in the info. A spec starting
 * with "grid:", "agrid:" or "hex:" is always a lattice spec (INVAL, error->line 0, when
 * malformed; write "./grid:..." for such a file name); anything else that is not a built-in
 * name is the path of a target file (rigcal_target_load). The name is the canonical spec. */
RIGCAL_API rigcal_status_t rigcal_target_from_spec(rigcal_target_t **out,
                                                   rigcal_target_error_t *error, const char *spec);

/* Frees a target. NULL is accepted. */
RIGCAL_API void rigcal_target_destroy(rigcal_target_t *target);

/* The circles (owned by the target, valid until it is destroyed) and their count. `count` may
 * be NULL; a NULL target gives NULL and a count of 0. */
RIGCAL_API const rigcal_circle_t *rigcal_target_circles(const rigcal_target_t *target,
                                                        size_t *count);

/* The circle with `id`, or NULL (also for a NULL target). O(log n). */
RIGCAL_API const rigcal_circle_t *rigcal_target_find(const rigcal_target_t *target, int32_t id);

/* Layout, lattice and plate of the target. INVAL if either argument is NULL. */
RIGCAL_API rigcal_status_t rigcal_target_get_info(rigcal_target_info_t *info,
                                                  const rigcal_target_t *target);

/* The target's name ("cumcm2008", "grid:7x7:25:7.5", a file's `name` line, else ""); never
 * NULL ("" for a NULL target). Valid until the target is destroyed. */
RIGCAL_API const char *rigcal_target_name(const rigcal_target_t *target);

#ifdef __cplusplus
}
#endif

#endif
