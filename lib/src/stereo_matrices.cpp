// SPDX-License-Identifier: MIT
// The essential and fundamental matrices of a rig and its rectification (OpenCV's stereoRectify).
#include "rigcal/stereo.h"

#include <Eigen/Dense>

#include <algorithm>
#include <cfloat>
#include <cmath>
#include <cstring>
#include <new>

namespace
{

using Mat3 = Eigen::Matrix<double, 3, 3, Eigen::RowMajor>;
using Vec3 = Eigen::Vector3d;

Mat3 rotation_of(const double rvec[3])
{
    Mat3 r;
    rigcal_rotation_from_rvec(r.data(), nullptr, rvec);
    return r;
}

Mat3 intrinsic_matrix(const rigcal_camera_t &c)
{
    Mat3 k;
    k << c.fx, c.skew, c.cx, 0, c.fy, c.cy, 0, 0, 1;
    return k;
}

bool finite_pose(const double rt[6])
{
    for (int i = 0; i < 6; i++)
        if (!std::isfinite(rt[i]))
            return false;
    return true;
}

// The normalised undistorted coordinates of pixel `uv`. Where the lens model folds over (past
// the image region it was fitted to, e.g. a far corner of a strong k3 fit), the pixel has no
// inverse; then the farthest point towards the principal point on the same ray that has one
// stands in for it (bisection). OpenCV's fixed 5 iterations return some value there instead.
bool unproject_inward(double xy[2], const rigcal_camera_t &cam, const double uv[2])
{
    if (rigcal_camera_unproject(xy, nullptr, &cam, uv) == RIGCAL_STATUS_OK)
        return true;
    double lo = 0, hi = 1, best[2] = {0, 0};
    bool found = false;
    for (int i = 0; i < 40; i++) {
        const double s = 0.5 * (lo + hi);
        const double p[2] = {cam.cx + s * (uv[0] - cam.cx), cam.cy + s * (uv[1] - cam.cy)};
        double q[2];
        if (rigcal_camera_unproject(q, nullptr, &cam, p) == RIGCAL_STATUS_OK) {
            lo = s;
            best[0] = q[0];
            best[1] = q[1];
            found = true;
        } else {
            hi = s;
        }
    }
    xy[0] = best[0];
    xy[1] = best[1];
    return found;
}

// OpenCV's icvGetRectangles: a 9x9 grid over the source image, undistorted, rotated by R and
// projected with the new camera matrix; the outer rectangle bounds every point, the inner one
// lies inside the grid's border (grid points past the lens's fold-over as unproject_inward).
// False when a border keeps no point.
bool rectangles(double inner[4], double outer[4], const rigcal_camera_t &cam, const Mat3 &r,
                double f, double cx, double cy)
{
    const int n = 9;
    double ix0 = -DBL_MAX, ix1 = DBL_MAX, iy0 = -DBL_MAX, iy1 = DBL_MAX;
    double ox0 = DBL_MAX, ox1 = -DBL_MAX, oy0 = DBL_MAX, oy1 = -DBL_MAX;
    int border[4] = {0, 0, 0, 0};
    for (int y = 0; y < n; y++)
        for (int x = 0; x < n; x++) {
            const double uv[2] = {x * (cam.width - 1.0) / (n - 1),
                                  y * (cam.height - 1.0) / (n - 1)};
            double xy[2];
            if (!unproject_inward(xy, cam, uv))
                continue;
            const Vec3 p = r * Vec3(xy[0], xy[1], 1.0);
            if (!(p.z() > 0))
                continue;
            const double u = f * p.x() / p.z() + cx, v = f * p.y() / p.z() + cy;
            ox0 = std::min(ox0, u);
            ox1 = std::max(ox1, u);
            oy0 = std::min(oy0, v);
            oy1 = std::max(oy1, v);
            if (x == 0) {
                ix0 = std::max(ix0, u);
                border[0]++;
            }
            if (x == n - 1) {
                ix1 = std::min(ix1, u);
                border[1]++;
            }
            if (y == 0) {
                iy0 = std::max(iy0, v);
                border[2]++;
            }
            if (y == n - 1) {
                iy1 = std::min(iy1, v);
                border[3]++;
            }
        }
    if (!border[0] || !border[1] || !border[2] || !border[3])
        return false;
    inner[0] = ix0;
    inner[1] = iy0;
    inner[2] = ix1 - ix0;
    inner[3] = iy1 - iy0;
    outer[0] = ox0;
    outer[1] = oy0;
    outer[2] = ox1 - ox0;
    outer[3] = oy1 - oy0;
    return true;
}

rigcal_status_t rectify(double r1_out[9], double r2_out[9], double p1_out[12], double p2_out[12],
                        double q_out[16], const rigcal_camera_t &left, const rigcal_camera_t &right,
                        const double rt[6], double alpha)
{
    // Rotate both cameras half-way (each by half of R, in opposite senses), then about the
    // common axis so that the baseline becomes the x (or y) axis: Bouguet's method as in
    // OpenCV's cvStereoRectify.
    const double half[3] = {-0.5 * rt[0], -0.5 * rt[1], -0.5 * rt[2]};
    const Mat3 r_r = rotation_of(half);
    const Vec3 T(rt[3], rt[4], rt[5]);
    const Vec3 t = r_r * T;
    const int idx = std::fabs(t.x()) > std::fabs(t.y()) ? 0 : 1;
    const double c = t[idx], nt = t.norm();
    if (!(nt > 0) || !std::isfinite(nt))
        return RIGCAL_STATUS_DEGENERATE;
    Vec3 uu = Vec3::Zero();
    uu[idx] = c > 0 ? 1 : -1;
    Vec3 ww = t.cross(uu);
    const double nw = ww.norm();
    if (nw > 0)
        ww *= std::acos(std::min(1.0, std::fabs(c) / nt)) / nw;
    const Mat3 wr = rotation_of(ww.data());
    const Mat3 r1 = wr * r_r.transpose();
    const Mat3 r2 = wr * r_r;
    const Vec3 t2 = r2 * T;

    // One focal length for both (the mean of the focal lengths across the baseline direction),
    // principal points that centre each image's corners, then the common one (ZERO_DISPARITY).
    const double nx = left.width, ny = left.height;
    const double fc0 = idx == 0 ? 0.5 * (left.fy + right.fy) : 0.5 * (left.fx + right.fx);
    double ccx[2], ccy[2];
    for (int k = 0; k < 2; k++) {
        const rigcal_camera_t &cam = k == 0 ? left : right;
        const Mat3 &rk = k == 0 ? r1 : r2;
        double su = 0, sv = 0;
        int m = 0;
        for (int i = 0; i < 4; i++) {
            const double uv[2] = {(i % 2) * (nx - 1), (i < 2 ? 0 : 1) * (ny - 1)};
            double xy[2];
            if (!unproject_inward(xy, cam, uv))
                continue;
            const Vec3 p = rk * Vec3(xy[0], xy[1], 1.0);
            if (!(p.z() > 0))
                continue;
            su += fc0 * p.x() / p.z();
            sv += fc0 * p.y() / p.z();
            m++;
        }
        if (m == 0)
            return RIGCAL_STATUS_DEGENERATE;
        ccx[k] = (nx - 1) / 2 - su / m;
        ccy[k] = (ny - 1) / 2 - sv / m;
    }
    const double cx = 0.5 * (ccx[0] + ccx[1]), cy = 0.5 * (ccy[0] + ccy[1]);

    // alpha: OpenCV's free scaling between s0 (only valid pixels, alpha 0) and s1 (all source
    // pixels, alpha 1); below 0 the focal length above is kept. The new image size is the
    // source's, so OpenCV's rescaling of the principal point is the identity.
    double s = 1;
    alpha = std::min(alpha, 1.0);
    if (alpha >= 0) {
        double s0 = 0, s1 = DBL_MAX;
        for (int k = 0; k < 2; k++) {
            double in[4], out[4];
            if (!rectangles(in, out, k == 0 ? left : right, k == 0 ? r1 : r2, fc0, cx, cy))
                return RIGCAL_STATUS_DEGENERATE;
            s0 = std::max({s0, cx / (cx - in[0]), cy / (cy - in[1]),
                           (nx - 1 - cx) / (in[0] + in[2] - cx),
                           (ny - 1 - cy) / (in[1] + in[3] - cy)});
            s1 = std::min({s1, cx / (cx - out[0]), cy / (cy - out[1]),
                           (nx - 1 - cx) / (out[0] + out[2] - cx),
                           (ny - 1 - cy) / (out[1] + out[3] - cy)});
        }
        s = s0 * (1 - alpha) + s1 * alpha;
        if (!(s > 0) || !std::isfinite(s))
            return RIGCAL_STATUS_DEGENERATE;
    }
    const double fc = fc0 * s;

    double p1[12] = {fc, 0, cx, 0, 0, fc, cy, 0, 0, 0, 1, 0};
    double p2[12];
    std::memcpy(p2, p1, sizeof p2);
    p2[idx * 4 + 3] = t2[idx] * fc; // baseline * focal length
    // Q maps (u, v, disparity, 1) to homogeneous 3-D points of the rectified left camera.
    const double q[16] = {1, 0, 0, -cx, 0, 1, 0, -cy, 0, 0, 0, fc, 0, 0, -1.0 / t2[idx],
                          0}; // principal points equal: (cx1 - cx2) / Tx = 0
    if (r1_out)
        std::memcpy(r1_out, r1.data(), 9 * sizeof(double));
    if (r2_out)
        std::memcpy(r2_out, r2.data(), 9 * sizeof(double));
    if (p1_out)
        std::memcpy(p1_out, p1, sizeof p1);
    if (p2_out)
        std::memcpy(p2_out, p2, sizeof p2);
    if (q_out)
        std::memcpy(q_out, q, sizeof q);
    return RIGCAL_STATUS_OK;
}

} // namespace

extern "C" rigcal_status_t rigcal_stereo_matrices(double essential[9], double fundamental[9],
                                                  const rigcal_camera_t *left,
                                                  const rigcal_camera_t *right,
                                                  const double rt_right_left[6])
{
    if (!left || !right || !rt_right_left || rigcal_camera_check(left) != RIGCAL_STATUS_OK ||
        rigcal_camera_check(right) != RIGCAL_STATUS_OK || !finite_pose(rt_right_left))
        return RIGCAL_STATUS_INVAL;
    try {
        const Mat3 r = rotation_of(rt_right_left);
        Mat3 tx;
        tx << 0, -rt_right_left[5], rt_right_left[4], rt_right_left[5], 0, -rt_right_left[3],
            -rt_right_left[4], rt_right_left[3], 0;
        const Mat3 e = tx * r;
        if (essential)
            std::memcpy(essential, e.data(), 9 * sizeof(double));
        if (fundamental) {
            // K is upper triangular with a positive diagonal: always invertible.
            const Mat3 f = intrinsic_matrix(*right).inverse().transpose() * e *
                           intrinsic_matrix(*left).inverse();
            const double m = f.cwiseAbs().maxCoeff();
            const Mat3 fs = m > 0 ? Mat3(f / m) : f;
            std::memcpy(fundamental, fs.data(), 9 * sizeof(double));
        }
        return RIGCAL_STATUS_OK;
    } catch (const std::bad_alloc &) {
        return RIGCAL_STATUS_NOMEM;
    } catch (...) {
        return RIGCAL_STATUS_INTERNAL;
    }
}

extern "C" rigcal_status_t rigcal_stereo_rectify(double r1[9], double r2[9], double p1[12],
                                                 double p2[12], double q[16],
                                                 const rigcal_camera_t *left,
                                                 const rigcal_camera_t *right,
                                                 const double rt_right_left[6], double alpha)
{
    if (!left || !right || !rt_right_left || rigcal_camera_check(left) != RIGCAL_STATUS_OK ||
        rigcal_camera_check(right) != RIGCAL_STATUS_OK || !finite_pose(rt_right_left) ||
        left->width <= 0 || left->height <= 0 || left->width != right->width ||
        left->height != right->height || std::isnan(alpha))
        return RIGCAL_STATUS_INVAL;
    try {
        return rectify(r1, r2, p1, p2, q, *left, *right, rt_right_left, alpha);
    } catch (const std::bad_alloc &) {
        return RIGCAL_STATUS_NOMEM;
    } catch (...) {
        return RIGCAL_STATUS_INTERNAL;
    }
}
