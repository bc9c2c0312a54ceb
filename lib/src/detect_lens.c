/* SPDX-License-Identifier: MIT */
/* Identification through a lens model: the blobs' ellipses mapped into the undistorted pinhole
 * image, where a target's lattice is projective again, and the check of the labels found there. */
#include "rigcal/detect.h"

#include "detect_internal.h"

#include <math.h>
#include <string.h>

rigcal_status_t rigcal_blobs_undistort(rigcal_blob_t *out, size_t *n_failed,
                                       const rigcal_blob_t *blobs, size_t n,
                                       const rigcal_camera_t *camera)
{
    if (n_failed)
        *n_failed = 0;
    if ((n && (!out || !blobs)) || !camera || rigcal_camera_check(camera) != RIGCAL_STATUS_OK)
        return RIGCAL_STATUS_INVAL;
    const rigcal_camera_t *c = camera;
    for (size_t i = 0; i < n; i++) {
        const rigcal_blob_t in = blobs[i]; /* `out` may be `blobs` */
        rigcal_blob_t b = in;
        double xn[2], J[4];
        if (!isfinite(in.ellipse[0]) || !isfinite(in.ellipse[1]) || !isfinite(in.angle) ||
            !(in.axes[0] > 0) || !(in.axes[1] > 0) ||
            rigcal_camera_unproject(xn, J, c, in.ellipse) != RIGCAL_STATUS_OK || !isfinite(J[0]) ||
            !isfinite(J[1]) || !isfinite(J[2]) || !isfinite(J[3])) {
            b.axes[0] = b.axes[1] = 0; /* ignored by rigcal_identify */
            out[i] = b;
            if (n_failed)
                (*n_failed)++;
            continue;
        }
        rigcal_camera_pinhole(b.ellipse, c, xn);
        /* A = K J maps pixel offsets near the blob into the pinhole image; the ellipse's
         * semi-axis vectors m1, m2 map to conjugate semi-diameters, whose shape matrix
         * S = A m1 m1^T A^T + A m2 m2^T A^T has the new semi-axes as the square roots of its
         * eigenvalues. */
        const double A[4] = {c->fx * J[0] + c->skew * J[2], c->fx * J[1] + c->skew * J[3],
                             c->fy * J[2], c->fy * J[3]};
        const double ca = cos(in.angle), sa = sin(in.angle);
        const double m[2][2] = {{in.axes[0] * ca, in.axes[0] * sa},
                                {-in.axes[1] * sa, in.axes[1] * ca}};
        double S[3] = {0, 0, 0}; /* xx, xy, yy */
        for (int k = 0; k < 2; k++) {
            const double x = A[0] * m[k][0] + A[1] * m[k][1], y = A[2] * m[k][0] + A[3] * m[k][1];
            S[0] += x * x;
            S[1] += x * y;
            S[2] += y * y;
        }
        const double tr = S[0] + S[2], dif = S[0] - S[2];
        const double disc = sqrt(dif * dif + 4 * S[1] * S[1]);
        b.axes[0] = sqrt(0.5 * (tr + disc));
        b.axes[1] = sqrt(fmax(0.5 * (tr - disc), 0));
        b.angle = 0.5 * atan2(2 * S[1], dif);
        /* cov' = A cov A^T */
        const double *P = in.cov;
        const double AP[4] = {A[0] * P[0] + A[1] * P[2], A[0] * P[1] + A[1] * P[3],
                              A[2] * P[0] + A[3] * P[2], A[2] * P[1] + A[3] * P[3]};
        b.cov[0] = AP[0] * A[0] + AP[1] * A[1];
        b.cov[1] = AP[0] * A[2] + AP[1] * A[3];
        b.cov[2] = b.cov[1];
        b.cov[3] = AP[2] * A[2] + AP[3] * A[3];
        if (b.axes[1] > 0)
            detect_conic_of_ellipse(b.conic, b.ellipse, b.axes, b.angle);
        else
            memset(b.conic, 0, sizeof b.conic);
        out[i] = b;
    }
    return RIGCAL_STATUS_OK;
}

int detect_lens_labels_ok(double *worst, const rigcal_blob_t *ublobs, const int32_t *blob_of_circle,
                          const rigcal_circle_t *circles, size_t n_circles, double *scratch)
{
    double *conics = scratch, *targets = scratch + 6 * n_circles,
           *centres = scratch + 8 * n_circles;
    int32_t m = 0;
    if (worst)
        *worst = 0;
    for (size_t k = 0; k < n_circles; k++) {
        const int32_t bi = blob_of_circle[k];
        if (bi < 0)
            continue;
        memcpy(conics + 6 * m, ublobs[bi].conic, sizeof ublobs[bi].conic);
        targets[2 * m] = circles[k].x;
        targets[2 * m + 1] = circles[k].y;
        centres[2 * m] = ublobs[bi].ellipse[0];
        centres[2 * m + 1] = ublobs[bi].ellipse[1];
        m++;
    }
    /* Four points fit a homography exactly; five leave one degree of freedom to test. */
    if (m < 5)
        return 1;
    double h[9];
    if (rigcal_detect_true_centres(centres, h, NULL, conics, targets, (size_t)m, 1e-6, 10) !=
        RIGCAL_STATUS_OK)
        return 0;
    int ok = 1;
    m = 0;
    for (size_t k = 0; k < n_circles; k++) {
        const int32_t bi = blob_of_circle[k];
        if (bi < 0)
            continue;
        const double *t = targets + 2 * m, *q = centres + 2 * m;
        m++;
        const double w = h[6] * t[0] + h[7] * t[1] + h[8];
        if (!(fabs(w) > 0))
            return 0;
        const double u = (h[0] * t[0] + h[1] * t[1] + h[2]) / w,
                     v = (h[3] * t[0] + h[4] * t[1] + h[5]) / w;
        const double r = sqrt(ublobs[bi].axes[0] * ublobs[bi].axes[1]);
        const double tol = fmax(1.5, 0.25 * r), e = hypot(u - q[0], v - q[1]);
        if (!(e <= tol))
            ok = 0;
        if (worst && e / tol > *worst)
            *worst = isfinite(e) ? e / tol : INFINITY;
    }
    return ok;
}
