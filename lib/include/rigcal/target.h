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
    int32_t marker;      /* nonzero: differs from the regular circles (size or kind), so it can fix
                            the target's orientation */
    int32_t row, col;    /* lattice position for grids; -1 for layouts without a lattice */
} rigcal_circle_t;

typedef enum {
    RIGCAL_TARGET_CUSTOM = 0,     /* a target file or a circle list: no lattice assumed */
    RIGCAL_TARGET_CUMCM2008 = 1,  /* the five-circle target of shared/DESIGN.md */
    RIGCAL_TARGET_GRID = 2,       /* symmetric: (col * pitch, row * pitch) */
    RIGCAL_TARGET_ASYMMETRIC = 3, /* OpenCV's: ((2 col + row mod 2) * pitch, row * pitch) */
    RIGCAL_TARGET_HEXAGONAL = 4,  /* BoofCV's hexagonal lattice, see rigcal_target_create_grid */
} rigcal_target_layout_t;

typedef struct {
    rigcal_target_layout_t layout;
    int32_t rows, cols;   /* lattice size for grids; 0 otherwise */
    double pitch;         /* lattice pitch (mm) for grids; 0 otherwise */
    double radius;        /* radius of the regular circles, mm */
    double plate[4];      /* the plate's extent: xmin, ymin, xmax, ymax (mm) */
    int32_t light_on_dark; /* nonzero: light circles on a dark plate */
    /* The side of the plate that carries the print, as the sign of target-frame z: a camera
     * sees the print (not its mirror image) when its centre has z * front_z > 0 in target
     * coordinates. -1 for grids and target files (OpenCV's convention: x right, y down on the
     * print, z into the plate); +1 for cumcm2008, whose figure has y up. Identification rejects
     * mirror-image views; the target file may set it with `face +z` or `face -z`. */
    int32_t front_z;
} rigcal_target_info_t;

/* Where a target text failed: 1-based line (0 when not tied to a line) and a message. */
typedef struct {
    int32_t line;
    char message[160];
} rigcal_target_error_t;

typedef struct rigcal_target rigcal_target_t;

/* A target from a list of circles (copied). `name` may be NULL. `error` may be NULL. INVAL for
 * duplicate ids, negative or zero radii, bad ring radii, non-finite values or overlapping
 * circles (the error says which). */
RIGCAL_API rigcal_status_t rigcal_target_create(rigcal_target_t **out, rigcal_target_error_t *error,
                                                const rigcal_circle_t *circles, size_t count,
                                                const char *name);

/* A built-in target by name: "cumcm2008". NOTFOUND for an unknown name. */
RIGCAL_API rigcal_status_t rigcal_target_create_builtin(rigcal_target_t **out, const char *name);

/* A lattice target of rows x cols circles of `radius` with lattice `pitch` (mm).
 * GRID: circle (row, col) at (col * pitch, row * pitch), id = row * cols + col.
 * ASYMMETRIC: OpenCV's asymmetric layout, ((2 col + row mod 2) * pitch, row * pitch).
 * HEXAGONAL: see target.c for the exact definition. INVAL for bad sizes or overlapping circles. */
RIGCAL_API rigcal_status_t rigcal_target_create_grid(rigcal_target_t **out,
                                                     rigcal_target_layout_t layout, int32_t rows,
                                                     int32_t cols, double pitch, double radius);

/* Parses a target file's text (`length` bytes, need not be NUL-terminated). Format: one
 * directive per line, `#` starts a comment, mm throughout:
 *   circle ID X Y RADIUS
 *   ring ID X Y RADIUS INNER_RADIUS
 *   plate XMIN YMIN XMAX YMAX          (optional)
 *   name NAME                          (optional)
 *   face +z | face -z                  (optional, default -z: see rigcal_target_info_t)
 * INVAL/FORMAT with `error` naming the line for anything malformed or invalid. */
RIGCAL_API rigcal_status_t rigcal_target_parse(rigcal_target_t **out, rigcal_target_error_t *error,
                                               const char *text, size_t length);

/* Reads and parses a target file. IO if it cannot be read. */
RIGCAL_API rigcal_status_t rigcal_target_load(rigcal_target_t **out, rigcal_target_error_t *error,
                                              const char *path);

/* A target from a command-line spec: a built-in name, a grid spec
 *   grid:ROWSxCOLS:PITCH:RADIUS  agrid:ROWSxCOLS:PITCH:RADIUS  hex:ROWSxCOLS:PITCH:RADIUS
 * (see target.c for optional marker suffixes), or else the path of a target file. */
RIGCAL_API rigcal_status_t rigcal_target_from_spec(rigcal_target_t **out,
                                                   rigcal_target_error_t *error, const char *spec);

/* Frees a target. NULL is accepted. */
RIGCAL_API void rigcal_target_destroy(rigcal_target_t *target);

/* The circles (owned by the target, valid until it is destroyed) and their count. */
RIGCAL_API const rigcal_circle_t *rigcal_target_circles(const rigcal_target_t *target,
                                                        size_t *count);

/* The circle with `id`, or NULL. */
RIGCAL_API const rigcal_circle_t *rigcal_target_find(const rigcal_target_t *target, int32_t id);

/* Layout, lattice and plate of the target. */
RIGCAL_API rigcal_status_t rigcal_target_get_info(rigcal_target_info_t *info,
                                                  const rigcal_target_t *target);

/* The target's name ("cumcm2008", "grid:7x7:25:7.5", a file's `name` line); never NULL. */
RIGCAL_API const char *rigcal_target_name(const rigcal_target_t *target);

#ifdef __cplusplus
}
#endif

#endif
