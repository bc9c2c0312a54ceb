/* SPDX-License-Identifier: MIT */
/* Rigid poses: Rodrigues rotation vectors, their derivative, transform, compose, invert. */
#include "rigcal/camera.h"

#include <math.h>
#include <string.h>

/* Below this squared angle the coefficients of Rodrigues' formula come from their Taylor series.
 * The closed forms of C and D lose about 12 eps / theta^2 to cancellation (4e-14 relative just
 * above the switch); six series terms stay within 2e-16 relative below it (checked against
 * 50-digit arithmetic). */
#define RODRIGUES_SERIES_T2 0.1

/* Rodrigues' formula R = I + A K + B K^2, K = [r]x, theta = |r|, A = sin(t)/t,
 * B = (1 - cos t)/t^2, and the two coefficients its derivative needs, C = A'(t)/t and
 * D = B'(t)/t, so that (differentiating R term by term, with d K^2/d r_i = e_i r^T + r e_i^T -
 * 2 r_i I since K^2 = r r^T - t^2 I):
 *   dR/dr_i = C r_i K + A [e_i]x + D r_i K^2 + B (e_i r^T + r e_i^T - 2 r_i I).
 * Every term is smooth in r at 0, so the derivative is exact there, unlike the compact form of
 * Gallego & Yezzi, "A compact formula for the derivative of a 3-D rotation in exponential
 * coordinates", J. Math. Imaging Vis. 51 (2015), eq. 9, which divides by theta^2. */
typedef struct {
    double a, b, c, d;
} rodrigues_coeffs_t;

static rodrigues_coeffs_t rodrigues_coeffs(double t2, int want_derivative)
{
    rodrigues_coeffs_t k;
    if (t2 < RODRIGUES_SERIES_T2) {
        /* A = sum (-1)^n t^2n/(2n+1)!, B = sum (-1)^n t^2n/(2n+2)!; C and D are their term-by-term
         * derivatives divided by t. Horner in t^2. */
        k.a =
            1 - t2 / 6 *
                    (1 - t2 / 20 * (1 - t2 / 42 * (1 - t2 / 72 * (1 - t2 / 110 * (1 - t2 / 156)))));
        k.b = 0.5 -
              t2 / 24 *
                  (1 - t2 / 30 * (1 - t2 / 56 * (1 - t2 / 90 * (1 - t2 / 132 * (1 - t2 / 182)))));
        k.c = -1.0 / 3 +
              t2 * (1.0 / 30 +
                    t2 * (-1.0 / 840 +
                          t2 * (1.0 / 45360 + t2 * (-1.0 / 3991680 + t2 * (1.0 / 518918400)))));
        k.d = -1.0 / 12 +
              t2 * (1.0 / 180 +
                    t2 * (-1.0 / 6720 +
                          t2 * (1.0 / 453600 + t2 * (-1.0 / 47900160 + t2 * (1.0 / 7264857600)))));
        return k;
    }
    double t = sqrt(t2), s = sin(t), co = cos(t), h = sin(0.5 * t);
    k.a = s / t;
    k.b = 2 * h * h / t2; /* 1 - cos t = 2 sin^2(t/2), free of cancellation */
    k.c = 0;
    k.d = 0;
    if (want_derivative) {
        k.c = (co - k.a) / t2;
        k.d = (k.a - 2 * k.b) / t2;
    }
    return k;
}

void rigcal_rotation_from_rvec(double rotation[9], double d_rvec[27], const double rvec[3])
{
    double r[3] = {rvec[0], rvec[1], rvec[2]};
    double t2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
    rodrigues_coeffs_t k = rodrigues_coeffs(t2, d_rvec != NULL);
    double K[9] = {0, -r[2], r[1], r[2], 0, -r[0], -r[1], r[0], 0};
    double K2[9]; /* r r^T - t^2 I */
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j)
            K2[3 * i + j] = r[i] * r[j] - (i == j ? t2 : 0);
    }
    double R[9];
    for (int e = 0; e < 9; ++e)
        R[e] = (e % 4 == 0 ? 1 : 0) + k.a * K[e] + k.b * K2[e];
    if (d_rvec) {
        for (int i = 0; i < 3; ++i) {
            /* [e_i]x, the generator of rotations about axis i. */
            double E[9] = {0};
            int i1 = (i + 1) % 3, i2 = (i + 2) % 3;
            E[3 * i2 + i1] = 1;
            E[3 * i1 + i2] = -1;
            for (int row = 0; row < 3; ++row) {
                for (int col = 0; col < 3; ++col) {
                    int e = 3 * row + col;
                    double dk2 = (row == i ? r[col] : 0) + (col == i ? r[row] : 0) -
                                 (row == col ? 2 * r[i] : 0);
                    d_rvec[3 * e + i] =
                        k.c * r[i] * K[e] + k.a * E[e] + k.d * r[i] * K2[e] + k.b * dk2;
                }
            }
        }
    }
    memcpy(rotation, R, sizeof R);
}

rigcal_status_t rigcal_rvec_from_rotation(double rvec[3], const double rotation[9])
{
    if (!rvec || !rotation)
        return RIGCAL_STATUS_INVAL;
    const double *R = rotation;
    /* Orthonormal (R R^T = I) and proper (det +1: a reflection has no rotation vector). Written
     * as !(x <= tol) so NaN fails. */
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j) {
            double dot =
                R[3 * i] * R[3 * j] + R[3 * i + 1] * R[3 * j + 1] + R[3 * i + 2] * R[3 * j + 2];
            if (!(fabs(dot - (i == j ? 1 : 0)) <= 1e-6))
                return RIGCAL_STATUS_INVAL;
        }
    }
    double det = R[0] * (R[4] * R[8] - R[5] * R[7]) - R[1] * (R[3] * R[8] - R[5] * R[6]) +
                 R[2] * (R[3] * R[7] - R[4] * R[6]);
    if (!(det > 0))
        return RIGCAL_STATUS_INVAL;

    /* R - R^T = 2 sin(t) [n]x and trace R = 1 + 2 cos(t); atan2 of the two gives the angle to
     * full precision everywhere in [0, pi], unlike acos near 0 or asin near pi/2 and pi. */
    double w[3] = {R[7] - R[5], R[2] - R[6], R[3] - R[1]};
    double s = 0.5 * sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
    double c = 0.5 * (R[0] + R[4] + R[8] - 1);
    double t = atan2(s, c);
    if (c >= 0) {
        /* Up to pi/2, sin t >= |t| 2/pi, so the axis from w is well conditioned; t/s -> 1 at 0. */
        double f = s > 0 ? 0.5 * t / s : 0.5;
        for (int i = 0; i < 3; ++i)
            rvec[i] = f * w[i];
        return RIGCAL_STATUS_OK;
    }
    /* Towards pi, w vanishes; the symmetric part R + R^T = 2 cos(t) I + 2 (1 - cos t) n n^T still
     * holds the axis. Take n from the largest diagonal of n n^T (>= 1/3), its sign from w. */
    int m = 0;
    if (R[4] > R[3 * m + m])
        m = 1;
    if (R[8] > R[3 * m + m])
        m = 2;
    double omc = 1 - c;
    double n[3];
    n[m] = sqrt(fmax(0.0, (R[3 * m + m] - c) / omc));
    for (int i = 0; i < 3; ++i) {
        if (i != m)
            n[i] = (R[3 * i + m] + R[3 * m + i]) / (2 * omc * n[m]);
    }
    double len = sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
    double sign = n[0] * w[0] + n[1] * w[1] + n[2] * w[2] < 0 ? -1 : 1;
    for (int i = 0; i < 3; ++i)
        rvec[i] = sign * t * n[i] / len;
    return RIGCAL_STATUS_OK;
}

void rigcal_pose_transform(double out[3], double d_rt[18], double d_point[9], const double rt[6],
                           const double point[3])
{
    double R[9], dR[27];
    rigcal_rotation_from_rvec(R, d_rt ? dR : NULL, rt);
    double p[3] = {point[0], point[1], point[2]};
    double q[3];
    for (int i = 0; i < 3; ++i)
        q[i] = R[3 * i] * p[0] + R[3 * i + 1] * p[1] + R[3 * i + 2] * p[2] + rt[3 + i];
    if (d_rt) {
        /* d out_i / d r_j = sum_k dR_ik/dr_j p_k; d out / d t = I. */
        for (int i = 0; i < 3; ++i) {
            for (int j = 0; j < 3; ++j) {
                d_rt[6 * i + j] = dR[3 * (3 * i) + j] * p[0] + dR[3 * (3 * i + 1) + j] * p[1] +
                                  dR[3 * (3 * i + 2) + j] * p[2];
                d_rt[6 * i + 3 + j] = i == j ? 1 : 0;
            }
        }
    }
    if (d_point)
        memcpy(d_point, R, sizeof R);
    memcpy(out, q, sizeof q);
}

void rigcal_pose_compose(double rt_c_a[6], const double rt_c_b[6], const double rt_b_a[6])
{
    double Rcb[9], Rba[9], Rca[9], t[3];
    rigcal_rotation_from_rvec(Rcb, NULL, rt_c_b);
    rigcal_rotation_from_rvec(Rba, NULL, rt_b_a);
    for (int i = 0; i < 3; ++i) {
        for (int j = 0; j < 3; ++j)
            Rca[3 * i + j] =
                Rcb[3 * i] * Rba[j] + Rcb[3 * i + 1] * Rba[3 + j] + Rcb[3 * i + 2] * Rba[6 + j];
        t[i] = Rcb[3 * i] * rt_b_a[3] + Rcb[3 * i + 1] * rt_b_a[4] + Rcb[3 * i + 2] * rt_b_a[5] +
               rt_c_b[3 + i];
    }
    double r[3];
    /* A product of rotations is orthonormal to rounding, so this fails only for non-finite
     * input; the result is then NaN rather than a made-up pose. */
    if (rigcal_rvec_from_rotation(r, Rca) != RIGCAL_STATUS_OK)
        r[0] = r[1] = r[2] = NAN;
    memcpy(rt_c_a, r, sizeof r);
    memcpy(rt_c_a + 3, t, sizeof t);
}

void rigcal_pose_invert(double rt_a_b[6], const double rt_b_a[6])
{
    /* X_a = R^T (X_b - t), and R(-r) = R(r)^T. */
    double R[9];
    rigcal_rotation_from_rvec(R, NULL, rt_b_a);
    double t[3];
    for (int i = 0; i < 3; ++i)
        t[i] = -(R[i] * rt_b_a[3] + R[3 + i] * rt_b_a[4] + R[6 + i] * rt_b_a[5]);
    double r[3] = {-rt_b_a[0], -rt_b_a[1], -rt_b_a[2]};
    memcpy(rt_a_b, r, sizeof r);
    memcpy(rt_a_b + 3, t, sizeof t);
}
