/* SPDX-License-Identifier: MIT */
/* Private pieces shared by the detection sources (detect*.c, detect_conic.cpp). */
#ifndef RIGCAL_DETECT_INTERNAL_H
#define RIGCAL_DETECT_INTERNAL_H

#include "rigcal/detect.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Longest ray profile kept per ray: (in + out) / 0.5 px + 1 samples. */
#define EDGE_MAX_SAMPLES 20

/* Rays rigcal_detect_edges casts for an ellipse of semi-axes `axes`, at most `capacity`. */
size_t edge_ray_count(const double axes[2], size_t capacity);

/* rigcal_detect_edges without its argument checks (the pipeline has checked the image once);
 * `ws` holds edge_ray_count() * EDGE_MAX_SAMPLES floats of workspace. `refine` zero: the mid
 * level crossings alone (a rough outline), else refined by the blurred-edge model. `crowded`
 * zero: rays with a neighbouring circle's ink in their window are dropped (as
 * rigcal_detect_edges does) and counted in `n_crowded` (may be NULL); nonzero: they are used,
 * each profile cut at its plate maximum before that ink. `weights` (may be NULL; room for
 * `capacity`) receives each point's relative precision (the inverse variance of its offset along
 * the ray up to a common factor, normalised to mean 1). A ray whose mirror through the centre
 * found no edge is dropped too (the points come in mirror pairs); `n_mirrored` (may be NULL)
 * receives the number dropped for that alone. */
rigcal_status_t detect_edges_impl(double *points_xy, size_t capacity, size_t *count,
                                  double *contrast, float *ws, const rigcal_image_t *image,
                                  const double centre[2], const double axes[2], double angle,
                                  int32_t dark_inside, double search_px, int32_t refine,
                                  int32_t crowded, size_t *n_crowded, double *weights,
                                  double levels_out[2], size_t *n_mirrored);

/* rigcal_detect_fit_conic with a weight per point (`weights`: n positive values, e.g. the inverse
 * variances of the points up to a common factor, mean 1; NULL: all 1) in the geometric refinement:
 * residual_px is then the weighted RMS distance, and the covariance (J^T W J)^-1 s^2. */
rigcal_status_t detect_fit_conic_weighted(rigcal_blob_t *blob, const double *points_xy,
                                          const double *weights, size_t n);

/* The algebraic (Halir-Flusser) ellipse fit alone: centre, semi-axes (major first) and angle.
 * DEGENERATE when the points do not determine an ellipse. */
rigcal_status_t detect_fit_direct(double centre[2], double axes[2], double *angle,
                                  const double *points_xy, size_t n);

/* Unit-norm conic coefficients (as rigcal_blob_t.conic) of the ellipse of centre `centre`,
 * semi-axes `axes` and major-axis direction `angle` (radians). */
void detect_conic_of_ellipse(double conic[6], const double centre[2], const double axes[2],
                             double angle);

/* The lens check of an identification made through a camera (detect_lens.c): `ublobs` are the
 * blobs in the undistorted pinhole image (rigcal_blobs_undistort), `blob_of_circle` the labels
 * (n_circles entries, -1 for none). The labelled circles' true centres (from the mapped conics)
 * must all lie on one target -> image homography within max(1.5 px, 0.25 of the circle image's
 * radius, at most an eighth of a cell since neighbours are two radii apart or more): a lattice
 * grown in that frame is straight, so a label off by a cell, or a lens that does not fit the
 * view, shows as a centre off the homography, while a lens a first fit gives (k1 10 % off moves
 * the centres by about 1.5 px on a steep wide-angle view) passes. `scratch` holds 10 * n_circles
 * doubles. Returns 1 when the labels pass (or fewer than 5 are given), 0 otherwise; `worst`
 * (may be NULL) receives the largest distance over its tolerance. */
int detect_lens_labels_ok(double *worst, const rigcal_blob_t *ublobs, const int32_t *blob_of_circle,
                          const rigcal_circle_t *circles, size_t n_circles, double *scratch);

typedef struct {
    double centre[2], axes[2], angle; /* the refined ellipse (major axis first) */
    double cov[4];                    /* covariance of the centre, px^2, row-major */
    double blur;                      /* the edge's Gaussian sigma, pixel box included, px */
    double paper, contrast;           /* grey levels at the centre's illumination */
    double noise;                     /* RMS residual, grey levels */
    size_t n_pixels;                  /* pixels fitted */
} area_fit_t;

/* The ellipse of a blob refined by a blurred-ellipse intensity model fitted (Gauss-Newton) to the
 * pixels within about 3 blur sigmas of its outline and half a mean radius of paper beyond:
 * grey = (1 + g . (x - x0)) (paper - contrast Phi(-d(x) / blur)), d the signed distance to the
 * ellipse. Seeded by an edge fit (centre, axes, angle) and its levels (`paper` grey level outside,
 * `contrast` paper minus inside, negative for light blobs; `blur` sigma). Pixels within 3 blur +
 * 1 px of anything foreign (a neighbour's or the plate edge's ink beyond the outline) are left
 * out, with their mirror images through the centre; `ws` is the workspace for that and for the
 * list of pixels fitted. RANGE if the window leaves the image or the mask, NOTFOUND for too few
 * pixels, NOCONVERGE / DEGENERATE if the fit fails (the seed then stands). */
#define AREA_MASK_MAX 16384
typedef struct {
    uint8_t mask[AREA_MASK_MAX];      /* the foreign pixels' neighbourhood */
    int16_t pixels[AREA_MASK_MAX][2]; /* the window's pixels, offsets within the mask */
} area_ws_t;
rigcal_status_t detect_fit_area(area_fit_t *out, area_ws_t *ws, const rigcal_image_t *image,
                                const double centre[2], const double axes[2], double angle,
                                double paper, double contrast, double blur);

#ifdef __cplusplus
}
#endif

#endif
