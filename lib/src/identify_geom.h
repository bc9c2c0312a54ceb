/* SPDX-License-Identifier: MIT */
/* Small plane-geometry helpers for identification: homographies, circle conics, ellipses. */
#ifndef RIGCAL_IDENTIFY_GEOM_H
#define RIGCAL_IDENTIFY_GEOM_H

#include <math.h>
#include <stddef.h>

/* Length of (x, y); plain sqrt, as the values here are pixels and millimetres (no overflow), and
 * hypot() is several times slower. */
static inline double ig_len(double x, double y)
{
    return sqrt(x * x + y * y);
}

/* Solves the n x n system A x = b in place (A row-major, destroyed; b receives x) by Gaussian
 * elimination with partial pivoting. Returns 0, or -1 when A is singular to working precision. */
int ig_solve(double *a, double *b, int n);

/* Inverse of a 3x3 row-major matrix. Returns 0, or -1 when singular. */
int ig_inv3(double out[9], const double m[9]);

/* out = a b for 3x3 row-major matrices. */
void ig_mul3(double out[9], const double a[9], const double b[9]);

/* Homography (row-major, h[8] = 1) mapping src[k] to dst[k] in the least-squares algebraic sense
 * after Hartley normalisation of both point sets. `w` (may be NULL) weights each point. n >= 4.
 * Returns 0, or -1 for degenerate input (collinear points, non-finite result). */
int ig_homography_fit(double h[9], const double (*src)[2], const double (*dst)[2], const double *w,
                      size_t n);

/* Applies `h` to (x, y). Returns 0, or -1 when the point maps to infinity. */
int ig_homography_apply(double out[2], const double h[9], double x, double y);

/* d(u,v)/d(x,y) of the homography at (x, y), row-major 2x2. Returns 0 or -1 (at infinity). */
int ig_homography_jacobian(double jac[4], const double h[9], double x, double y);

/* An ellipse as centre and shape matrix: the set of c + E^(1/2) z, |z| <= 1. E = [e0 e1; e1 e2]
 * (for semi-axes a, b at angle t: E = R diag(a^2, b^2) R^T). */
typedef struct {
    double c[2];
    double e[3];
} ig_ellipse_t;

/* The image of the circle of radius `r` centred at (x, y) under `h`, exactly (the conic
 * H^-T C H^-1). Returns 0, or -1 when the image is not a real ellipse (the circle meets the
 * vanishing line). */
int ig_circle_image(ig_ellipse_t *out, const double h[9], double x, double y, double r);

/* Compares two ellipse shapes: `size` receives (det b / det a)^(1/4), the ratio of their linear
 * sizes, and `aniso` the square root of the eigenvalue ratio of a^-1 b (1 for the same shape up
 * to scale). Returns 0, or -1 for a degenerate `a`. */
int ig_shape_compare(double *size, double *aniso, const double a[3], const double b[3]);

/* Symmetric 2x2 square root and inverse square root of the SPD matrix [m0 m1; m1 m2]. */
void ig_sqrt2(double out[3], const double m[3]);
void ig_invsqrt2(double out[3], const double m[3]);

/* "A homography, then one radial term": the division model u = c + (d - c) / (1 + lambda |d - c|^2)
 * (Fitzgibbon, "Simultaneous linear estimation of multiple view geometry and lens distortion",
 * CVPR 2001) takes each image point d to its undistorted u, and a homography takes the target
 * to u. 11 parameters; fitted in normalised units (`tm`, `ts` and `im`, `is`: the centroid and
 * RMS radius of the target and image points fitted). */
typedef struct {
    double h[9];   /* normalised target -> normalised undistorted image, h[8] = 1 */
    double c[2];   /* distortion centre, normalised image */
    double lambda; /* normalised image units */
    double tm[2], ts, im[2], is;
} ig_radial_t;

/* Doubles of scratch that ig_radial_fit and ig_radial_homography_residuals need for n points. */
#define IG_RADIAL_SCRATCH(n) (32 * (n))

/* Fits the model to n >= 6 correspondences src[k] (target) -> dst[k] (image px): the centre c
 * and lambda minimising the homography's algebraic residuals in undistorted coordinates (damped
 * Gauss-Newton) seed a Levenberg-Marquardt refinement of all 11 parameters for the image
 * residuals, each weighted by w[k] (NULL: all 1). Returns 0, or -1 for degenerate input. */
int ig_radial_fit(ig_radial_t *out, const double (*src)[2], const double (*dst)[2], const double *w,
                  size_t n, double *scratch);

/* The image (px) of target point (x, y) under the model. Returns 0, or -1 where it has none. */
int ig_radial_apply(double out[2], const ig_radial_t *r, double x, double y);

/* ig_radial_fit, then each point's image residual (px) in `res`. Returns 0, or -1 for degenerate
 * input or a point the fitted model does not map. */
int ig_radial_homography_residuals(double *res, const double (*src)[2], const double (*dst)[2],
                                   const double *w, size_t n, double *scratch);

#endif
