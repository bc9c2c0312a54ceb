// SPDX-License-Identifier: MIT
// Calibration geometry: homographies (normalised DLT + LM), Zhang's closed form, planar poses.
#include "rigcal/calib.h"

#include "calib_internal.hpp"

#include <cmath>
#include <new>

namespace rigcal_calib
{

namespace
{

void centroid(double &mx, double &my, const double *p, size_t n, size_t stride)
{
    mx = my = 0;
    for (size_t i = 0; i < n; i++) {
        mx += p[i * stride];
        my += p[i * stride + 1];
    }
    mx /= (double)n;
    my /= (double)n;
}

// Ratio of the smaller to the larger eigenvalue of the points' scatter: 0 for collinear points.
double spread_ratio(const double *p, size_t n, size_t stride)
{
    double mx, my;
    centroid(mx, my, p, n, stride);
    double sxx = 0, sxy = 0, syy = 0;
    for (size_t i = 0; i < n; i++) {
        double dx = p[i * stride] - mx, dy = p[i * stride + 1] - my;
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    double tr = sxx + syy, det = sxx * syy - sxy * sxy;
    if (!(tr > 0))
        return 0;
    double disc = std::sqrt(std::fmax(0.0, tr * tr / 4 - det));
    double lmax = tr / 2 + disc, lmin = tr / 2 - disc;
    return lmin / lmax;
}

inline void apply_h(double out[2], const Mat3 &h, double x, double y)
{
    double w = h(2, 0) * x + h(2, 1) * y + h(2, 2);
    out[0] = (h(0, 0) * x + h(0, 1) * y + h(0, 2)) / w;
    out[1] = (h(1, 0) * x + h(1, 1) * y + h(1, 2)) / w;
}

} // namespace

Mat3 normaliser(const double *p, size_t n, size_t stride)
{
    double mx, my;
    centroid(mx, my, p, n, stride);
    double d = 0;
    for (size_t i = 0; i < n; i++)
        d += std::hypot(p[i * stride] - mx, p[i * stride + 1] - my);
    d /= (double)n;
    double s = d > 0 ? std::sqrt(2.0) / d : 1.0;
    Mat3 t;
    t << s, 0, -s * mx, 0, s, -s * my, 0, 0, 1;
    return t;
}

Mat3 camera_matrix(const rigcal_camera_t &cam)
{
    Mat3 k;
    k << cam.fx, cam.skew, cam.cx, 0, cam.fy, cam.cy, 0, 0, 1;
    return k;
}

rigcal_status_t fit_homography(Mat3 &h, double *rms, const double *xy, const double *uv, size_t n,
                               size_t stride)
{
    if (n < 4)
        return RIGCAL_STATUS_INVAL;
    // Collinear points (on the target or in the image) leave the homography undetermined.
    if (spread_ratio(xy, n, stride) < 1e-10 || spread_ratio(uv, n, stride) < 1e-10)
        return RIGCAL_STATUS_DEGENERATE;
    Mat3 ta = normaliser(xy, n, stride), tb = normaliser(uv, n, stride);
    std::vector<double> a((size_t)n * 2), b((size_t)n * 2);
    for (size_t i = 0; i < n; i++) {
        double x = xy[i * stride], y = xy[i * stride + 1];
        double u = uv[i * stride], v = uv[i * stride + 1];
        a[2 * i] = ta(0, 0) * x + ta(0, 2);
        a[2 * i + 1] = ta(1, 1) * y + ta(1, 2);
        b[2 * i] = tb(0, 0) * u + tb(0, 2);
        b[2 * i + 1] = tb(1, 1) * v + tb(1, 2);
    }
    // DLT (H&Z alg. 4.1): two rows of A h = 0 per correspondence, h the right singular vector of
    // the smallest singular value.
    Eigen::MatrixXd m((Eigen::Index)(2 * n), 9);
    for (size_t i = 0; i < n; i++) {
        double x = a[2 * i], y = a[2 * i + 1], u = b[2 * i], v = b[2 * i + 1];
        Eigen::Index r = (Eigen::Index)(2 * i);
        m.row(r) << 0, 0, 0, -x, -y, -1, v * x, v * y, v;
        m.row(r + 1) << x, y, 1, 0, 0, 0, -u * x, -u * y, -u;
    }
    Eigen::JacobiSVD<Eigen::MatrixXd> svd(m, Eigen::ComputeFullV);
    const Eigen::VectorXd &sv = svd.singularValues();
    if (!(sv(7) > 1e-12 * sv(0)))
        return RIGCAL_STATUS_DEGENERATE;
    Eigen::VectorXd hv = svd.matrixV().col(8);
    Mat3 hn;
    hn << hv(0), hv(1), hv(2), hv(3), hv(4), hv(5), hv(6), hv(7), hv(8);
    if (!(std::fabs(hn(2, 2)) > 1e-12 * hn.norm()))
        return RIGCAL_STATUS_DEGENERATE;
    hn /= hn(2, 2);

    // Geometric refinement: LM on the image residual in the normalised frame (a constant scale
    // of the pixel residual), 8 parameters with h(2,2) = 1 (H&Z sec. 4.2.5 and A6.2).
    auto cost = [&](const Mat3 &hh) {
        double c = 0, p[2];
        for (size_t i = 0; i < n; i++) {
            apply_h(p, hh, a[2 * i], a[2 * i + 1]);
            c += (p[0] - b[2 * i]) * (p[0] - b[2 * i]) +
                 (p[1] - b[2 * i + 1]) * (p[1] - b[2 * i + 1]);
        }
        return c;
    };
    double c = cost(hn), lambda = 1e-3;
    for (int it = 0; it < 20 && c > 0; it++) {
        Eigen::Matrix<double, 8, 8> jtj = Eigen::Matrix<double, 8, 8>::Zero();
        Eigen::Matrix<double, 8, 1> jtr = Eigen::Matrix<double, 8, 1>::Zero();
        for (size_t i = 0; i < n; i++) {
            double x = a[2 * i], y = a[2 * i + 1];
            double w = hn(2, 0) * x + hn(2, 1) * y + 1;
            double pu = (hn(0, 0) * x + hn(0, 1) * y + hn(0, 2)) / w;
            double pv = (hn(1, 0) * x + hn(1, 1) * y + hn(1, 2)) / w;
            Eigen::Matrix<double, 8, 1> ju, jv;
            ju << x / w, y / w, 1 / w, 0, 0, 0, -pu * x / w, -pu * y / w;
            jv << 0, 0, 0, x / w, y / w, 1 / w, -pv * x / w, -pv * y / w;
            jtj.noalias() += ju * ju.transpose() + jv * jv.transpose();
            jtr.noalias() += ju * (pu - b[2 * i]) + jv * (pv - b[2 * i + 1]);
        }
        bool improved = false;
        for (int tries = 0; tries < 10; tries++) {
            Eigen::Matrix<double, 8, 8> aug = jtj;
            aug.diagonal() *= 1 + lambda;
            Eigen::Matrix<double, 8, 1> d = aug.ldlt().solve(-jtr);
            Mat3 cand = hn;
            for (int k = 0; k < 8; k++)
                cand(k / 3, k % 3) += d(k);
            double cc = cost(cand);
            if (cc < c) {
                double rel = (c - cc) / c;
                hn = cand;
                c = cc;
                lambda = std::fmax(lambda / 3, 1e-12);
                improved = rel > 1e-12;
                break;
            }
            lambda *= 4;
        }
        if (!improved)
            break;
    }
    h = tb.inverse() * hn * ta;
    if (!std::isfinite(h.sum()) || std::fabs(h(2, 2)) < 1e-300)
        return RIGCAL_STATUS_DEGENERATE;
    h /= h(2, 2);
    if (rms) {
        double s2 = 0, p[2];
        for (size_t i = 0; i < n; i++) {
            apply_h(p, h, xy[i * stride], xy[i * stride + 1]);
            s2 += (p[0] - uv[i * stride]) * (p[0] - uv[i * stride]) +
                  (p[1] - uv[i * stride + 1]) * (p[1] - uv[i * stride + 1]);
        }
        *rms = std::sqrt(s2 / (double)n);
    }
    return RIGCAL_STATUS_OK;
}

bool pose_from_normalised_homography(Pose &rt, const Mat3 &hn)
{
    // Zhang 2000, sec. 3.1: r1 = l h1, r2 = l h2, r3 = r1 x r2, t = l h3, l = 1/|h1| (here the
    // mean of 1/|h1| and 1/|h2|), the sign chosen to put the target in front (t_z > 0).
    double n1 = hn.col(0).norm(), n2 = hn.col(1).norm();
    if (!(n1 > 0) || !(n2 > 0) || !std::isfinite(n1 + n2))
        return false;
    double l = 2.0 / (n1 + n2);
    if (hn(2, 2) < 0)
        l = -l;
    Eigen::Vector3d r1 = l * hn.col(0), r2 = l * hn.col(1);
    Mat3 q;
    q.col(0) = r1;
    q.col(1) = r2;
    q.col(2) = r1.cross(r2);
    // Zhang's appendix C: the rotation nearest to Q in Frobenius norm is U V^T of Q = U S V^T.
    Eigen::JacobiSVD<Mat3> svd(q, Eigen::ComputeFullU | Eigen::ComputeFullV);
    Mat3 r = svd.matrixU() * svd.matrixV().transpose();
    if (r.determinant() < 0)
        return false;
    double rm[9];
    for (int i = 0; i < 9; i++)
        rm[i] = r(i / 3, i % 3);
    double rv[3];
    if (rigcal_rvec_from_rotation(rv, rm) != RIGCAL_STATUS_OK)
        return false;
    Eigen::Vector3d t = l * hn.col(2);
    rt = {rv[0], rv[1], rv[2], t(0), t(1), t(2)};
    return std::isfinite(rt[0] + rt[1] + rt[2] + rt[3] + rt[4] + rt[5]);
}

bool fast_pose_from_normalised_homography(double r[9], double t[3], const Mat3 &hn)
{
    double n1 = hn.col(0).norm(), n2 = hn.col(1).norm();
    if (!(n1 > 0) || !(n2 > 0) || !std::isfinite(n1 + n2))
        return false;
    double l = 2.0 / (n1 + n2);
    if (hn(2, 2) < 0)
        l = -l;
    Eigen::Vector3d a = hn.col(0) / n1, b = hn.col(1) / n2;
    if (l < 0) {
        a = -a;
        b = -b;
    }
    // The orthonormal pair symmetric about a and b: c, d along a + b and a - b.
    Eigen::Vector3d c = a + b, d = a - b;
    double nc = c.norm(), nd = d.norm();
    if (!(nc > 1e-12) || !(nd > 1e-12))
        return false;
    c /= nc;
    d /= nd;
    Eigen::Vector3d r1 = (c + d) / std::sqrt(2.0), r2 = (c - d) / std::sqrt(2.0);
    Eigen::Vector3d r3 = r1.cross(r2);
    for (int i = 0; i < 3; i++) {
        r[3 * i] = r1(i);
        r[3 * i + 1] = r2(i);
        r[3 * i + 2] = r3(i);
        t[i] = l * hn(i, 2);
    }
    return true;
}

rigcal_status_t refine_pose(Pose &rt, double *rms, const rigcal_camera_t &cam,
                            const rigcal_calib_point_t *pts, size_t n, const uint8_t *active,
                            int max_iterations)
{
    auto cost = [&](const Pose &x, double &c) {
        c = 0;
        for (size_t i = 0; i < n; i++) {
            if (active && !active[i])
                continue;
            double uv[2], p3[3] = {pts[i].target[0], pts[i].target[1], 0};
            if (rigcal_camera_project_pose(uv, nullptr, nullptr, nullptr, &cam, x.data(), p3) !=
                RIGCAL_STATUS_OK)
                return false;
            double du = uv[0] - pts[i].uv[0], dv = uv[1] - pts[i].uv[1];
            c += du * du + dv * dv;
        }
        return true;
    };
    double c;
    if (!cost(rt, c))
        return RIGCAL_STATUS_DEGENERATE;
    double lambda = 1e-4;
    for (int it = 0; it < max_iterations && c > 0; it++) {
        Eigen::Matrix<double, 6, 6> jtj = Eigen::Matrix<double, 6, 6>::Zero();
        Eigen::Matrix<double, 6, 1> jtr = Eigen::Matrix<double, 6, 1>::Zero();
        for (size_t i = 0; i < n; i++) {
            if (active && !active[i])
                continue;
            double uv[2], drt[12], p3[3] = {pts[i].target[0], pts[i].target[1], 0};
            if (rigcal_camera_project_pose(uv, drt, nullptr, nullptr, &cam, rt.data(), p3) !=
                RIGCAL_STATUS_OK)
                return RIGCAL_STATUS_DEGENERATE;
            Eigen::Map<const Eigen::Matrix<double, 2, 6, Eigen::RowMajor>> j(drt);
            Eigen::Vector2d r(uv[0] - pts[i].uv[0], uv[1] - pts[i].uv[1]);
            jtj.noalias() += j.transpose() * j;
            jtr.noalias() += j.transpose() * r;
        }
        bool improved = false;
        for (int tries = 0; tries < 10; tries++) {
            Eigen::Matrix<double, 6, 6> aug = jtj;
            aug.diagonal() *= 1 + lambda;
            Eigen::Matrix<double, 6, 1> d = aug.ldlt().solve(-jtr);
            Pose cand = rt;
            for (int k = 0; k < 6; k++)
                cand[k] += d(k);
            double cc;
            if (cost(cand, cc) && cc < c) {
                double rel = (c - cc) / c;
                rt = cand;
                c = cc;
                lambda = std::fmax(lambda / 3, 1e-12);
                improved = rel > 1e-14;
                break;
            }
            lambda *= 4;
        }
        if (!improved)
            break;
    }
    if (rms) {
        size_t m = 0;
        for (size_t i = 0; i < n; i++)
            m += !active || active[i];
        *rms = m ? std::sqrt(c / (double)m) : 0;
    }
    return RIGCAL_STATUS_OK;
}

} // namespace rigcal_calib

using namespace rigcal_calib;

extern "C" rigcal_status_t rigcal_calib_homography(double homography[9], double *rms_px,
                                                   const double *target_xy, const double *uv,
                                                   size_t n)
{
    try {
        if (!homography || !target_xy || !uv || n < 4)
            return RIGCAL_STATUS_INVAL;
        for (size_t i = 0; i < 2 * n; i++)
            if (!std::isfinite(target_xy[i]) || !std::isfinite(uv[i]))
                return RIGCAL_STATUS_INVAL;
        Mat3 h;
        rigcal_status_t st = fit_homography(h, rms_px, target_xy, uv, n, 2);
        if (st != RIGCAL_STATUS_OK)
            return st;
        for (int i = 0; i < 9; i++)
            homography[i] = h(i / 3, i % 3);
        return RIGCAL_STATUS_OK;
    } catch (const std::bad_alloc &) {
        return RIGCAL_STATUS_NOMEM;
    } catch (...) {
        return RIGCAL_STATUS_INTERNAL;
    }
}

namespace
{

// Zhang 2000, eq. 8: v_ij = [h1i h1j, h1i h2j + h2i h1j, h2i h2j, h3i h1j + h1i h3j,
// h3i h2j + h2i h3j, h3i h3j]^T with h_i the i-th column of H, so that h_i^T B h_j = v_ij^T b.
Eigen::Matrix<double, 6, 1> zhang_v(const Mat3 &h, int i, int j)
{
    Eigen::Matrix<double, 6, 1> v;
    v << h(0, i) * h(0, j), h(0, i) * h(1, j) + h(1, i) * h(0, j), h(1, i) * h(1, j),
        h(2, i) * h(0, j) + h(0, i) * h(2, j), h(2, i) * h(1, j) + h(1, i) * h(2, j),
        h(2, i) * h(2, j);
    return v;
}

} // namespace

extern "C" rigcal_status_t rigcal_calib_zhang(rigcal_camera_t *camera, const double *homographies,
                                              size_t n_views, int32_t width, int32_t height,
                                              int zero_skew)
{
    try {
        if (!camera || !homographies || width <= 0 || height <= 0)
            return RIGCAL_STATUS_INVAL;
        if (n_views < (zero_skew ? 2u : 3u))
            return RIGCAL_STATUS_INVAL;
        for (size_t i = 0; i < 9 * n_views; i++)
            if (!std::isfinite(homographies[i]))
                return RIGCAL_STATUS_INVAL;
        // Work in a pixel frame scaled to unit size and centred, for conditioning; K = N^-1 K'.
        double s = 1.0 / (double)(width > height ? width : height);
        Mat3 nrm;
        nrm << s, 0, -s * 0.5 * (width - 1), 0, s, -s * 0.5 * (height - 1), 0, 0, 1;
        Eigen::MatrixXd v((Eigen::Index)(2 * n_views + (zero_skew ? 1 : 0)), 6);
        for (size_t k = 0; k < n_views; k++) {
            Mat3 h;
            for (int i = 0; i < 9; i++)
                h(i / 3, i % 3) = homographies[9 * k + (size_t)i];
            h = nrm * h;
            h /= h.norm();
            // Zhang eq. 9: v12^T b = 0 and (v11 - v22)^T b = 0.
            v.row((Eigen::Index)(2 * k)) = zhang_v(h, 0, 1).transpose();
            v.row((Eigen::Index)(2 * k + 1)) = (zhang_v(h, 0, 0) - zhang_v(h, 1, 1)).transpose();
        }
        if (zero_skew) // B12 = 0 (Zhang, sec. 3.1: "impose gamma = 0 by adding [0 1 0 0 0 0]")
            v.row(v.rows() - 1) << 0, 1, 0, 0, 0, 0;
        Eigen::JacobiSVD<Eigen::MatrixXd> svd(v, Eigen::ComputeFullV);
        const Eigen::VectorXd &sv = svd.singularValues();
        // A second (near) null vector: the views do not constrain B (e.g. all planes parallel).
        if (sv.size() < 6 || !(sv(4) > 1e-6 * sv(0)))
            return RIGCAL_STATUS_DEGENERATE;
        Eigen::Matrix<double, 6, 1> b = svd.matrixV().col(5);
        if (b(0) < 0)
            b = -b;
        double b11 = b(0), b12 = b(1), b22 = b(2), b13 = b(3), b23 = b(4), b33 = b(5);
        // Zhang 2000, appendix B.
        double den = b11 * b22 - b12 * b12;
        if (!(b11 > 0) || !(den > 0))
            return RIGCAL_STATUS_DEGENERATE;
        double v0 = (b12 * b13 - b11 * b23) / den;
        double lam = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
        if (!(lam / b11 > 0))
            return RIGCAL_STATUS_DEGENERATE;
        double alpha = std::sqrt(lam / b11);
        double beta = std::sqrt(lam * b11 / den);
        double gamma = -b12 * alpha * alpha * beta / lam;
        double u0 = gamma * v0 / beta - b13 * alpha * alpha / lam;
        Mat3 kn;
        kn << alpha, gamma, u0, 0, beta, v0, 0, 0, 1;
        Mat3 k = nrm.inverse() * kn;
        rigcal_camera_t cam;
        if (rigcal_camera_init(&cam, RIGCAL_MODEL_PINHOLE, width, height, k(0, 0), k(1, 1), k(0, 2),
                               k(1, 2)) != RIGCAL_STATUS_OK)
            return RIGCAL_STATUS_DEGENERATE;
        cam.skew = zero_skew ? 0.0 : k(0, 1);
        *camera = cam;
        return RIGCAL_STATUS_OK;
    } catch (const std::bad_alloc &) {
        return RIGCAL_STATUS_NOMEM;
    } catch (...) {
        return RIGCAL_STATUS_INTERNAL;
    }
}

extern "C" rigcal_status_t rigcal_calib_pose(double rt_camera_target[6], double *rms_px,
                                             const rigcal_camera_t *camera,
                                             const rigcal_calib_point_t *points, size_t n)
{
    try {
        if (!rt_camera_target || !camera || !points || n < 4 ||
            rigcal_camera_check(camera) != RIGCAL_STATUS_OK)
            return RIGCAL_STATUS_INVAL;
        std::vector<double> xy, nuv;
        xy.reserve(2 * n);
        nuv.reserve(2 * n);
        for (size_t i = 0; i < n; i++) {
            if (!std::isfinite(points[i].target[0]) || !std::isfinite(points[i].target[1]) ||
                !std::isfinite(points[i].uv[0]) || !std::isfinite(points[i].uv[1]))
                return RIGCAL_STATUS_INVAL;
            // A point the lens model cannot undistort (past its fold-over, e.g. with a poor
            // distortion guess) is left out of the closed form; the refinement uses it.
            double nrm[2];
            if (rigcal_camera_unproject(nrm, nullptr, camera, points[i].uv) != RIGCAL_STATUS_OK)
                continue;
            xy.push_back(points[i].target[0]);
            xy.push_back(points[i].target[1]);
            nuv.push_back(nrm[0]);
            nuv.push_back(nrm[1]);
        }
        if (xy.size() < 8)
            return RIGCAL_STATUS_NOCONVERGE;
        Mat3 hn;
        rigcal_status_t st = fit_homography(hn, nullptr, xy.data(), nuv.data(), xy.size() / 2, 2);
        if (st != RIGCAL_STATUS_OK)
            return st;
        Pose rt;
        if (!pose_from_normalised_homography(rt, hn))
            return RIGCAL_STATUS_DEGENERATE;
        st = refine_pose(rt, rms_px, *camera, points, n, nullptr, 50);
        if (st != RIGCAL_STATUS_OK)
            return st;
        for (int i = 0; i < 6; i++)
            rt_camera_target[i] = rt[(size_t)i];
        return RIGCAL_STATUS_OK;
    } catch (const std::bad_alloc &) {
        return RIGCAL_STATUS_NOMEM;
    } catch (...) {
        return RIGCAL_STATUS_INTERNAL;
    }
}
