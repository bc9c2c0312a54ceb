// SPDX-License-Identifier: MIT
// The two initial estimates of a rig's relative pose: averaged target poses, essential matrix.
#include "rigcal/stereo.h"

#include "stereo_internal.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <new>

using rigcal_calib::Mat3;
using Vec3 = Eigen::Vector3d;

namespace rigcal_stereo
{

Mat3 rotation(const double rvec[3])
{
    double r[9];
    rigcal_rotation_from_rvec(r, nullptr, rvec);
    Mat3 m;
    m << r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8];
    return m;
}

namespace
{

// The rotation vector of an orthonormal matrix (any rounding projected away by SVD first).
Vec3 log_rotation(const Mat3 &r)
{
    Eigen::JacobiSVD<Mat3> svd(r, Eigen::ComputeFullU | Eigen::ComputeFullV);
    Mat3 q = svd.matrixU() * svd.matrixV().transpose();
    if (q.determinant() < 0) {
        Mat3 u = svd.matrixU();
        u.col(2) *= -1;
        q = u * svd.matrixV().transpose();
    }
    double m[9], v[3];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            m[3 * i + j] = q(i, j);
    if (rigcal_rvec_from_rotation(v, m) != RIGCAL_STATUS_OK)
        return Vec3::Constant(std::numeric_limits<double>::quiet_NaN());
    return Vec3(v[0], v[1], v[2]);
}

double median(std::vector<double> v)
{
    if (v.empty())
        return std::numeric_limits<double>::quiet_NaN();
    size_t h = v.size() / 2;
    std::nth_element(v.begin(), v.begin() + (long)h, v.end());
    double m = v[h];
    if (v.size() % 2 == 0)
        m = 0.5 * (m + *std::max_element(v.begin(), v.begin() + (long)h));
    return m;
}

bool finite(const double *v, size_t n)
{
    for (size_t i = 0; i < n; i++)
        if (!std::isfinite(v[i]))
            return false;
    return true;
}

// Linear triangulation of normalised x_l, x_r with X_r = R X_l + t: depths (z_l, z_r) of
// z_r x_r = R z_l x_l + t in least squares. Returns X_l; `zr` receives the right depth.
Vec3 triangulate(const Mat3 &r, const Vec3 &t, const Vec3 &xl, const Vec3 &xr, double &zr)
{
    Eigen::Matrix<double, 3, 2> a;
    a.col(0) = r * xl;
    a.col(1) = -xr;
    Eigen::Vector2d z = a.colPivHouseholderQr().solve(-t);
    zr = z(1);
    return z(0) * xl;
}

} // namespace

double rotation_angle_deg(const double rvec_a[3], const double rvec_b[3])
{
    Mat3 d = rotation(rvec_a) * rotation(rvec_b).transpose();
    double c = std::min(1.0, std::max(-1.0, 0.5 * (d.trace() - 1)));
    // acos loses precision near 0: use the norm of the antisymmetric part there.
    Vec3 w(d(2, 1) - d(1, 2), d(0, 2) - d(2, 0), d(1, 0) - d(0, 1));
    return std::atan2(0.5 * w.norm(), c) * 180.0 / M_PI;
}

bool common_points(std::vector<std::pair<size_t, size_t>> &out, const rigcal_stereo_pair_t &pair,
                   int &dup_side, int32_t &dup_id)
{
    out.clear();
    std::vector<std::pair<int32_t, size_t>> ids[2];
    const rigcal_calib_view_t *v[2] = {&pair.left, &pair.right};
    for (int s = 0; s < 2; s++) {
        for (size_t i = 0; i < v[s]->n_points; i++)
            ids[s].emplace_back(v[s]->points[i].id, i);
        std::sort(ids[s].begin(), ids[s].end());
        for (size_t i = 1; i < ids[s].size(); i++)
            if (ids[s][i].first == ids[s][i - 1].first) {
                dup_side = s;
                dup_id = ids[s][i].first;
                return false;
            }
    }
    size_t a = 0, b = 0;
    while (a < ids[0].size() && b < ids[1].size()) {
        if (ids[0][a].first < ids[1][b].first) {
            a++;
        } else if (ids[1][b].first < ids[0][a].first) {
            b++;
        } else {
            out.emplace_back(ids[0][a].second, ids[1][b].second);
            a++;
            b++;
        }
    }
    std::sort(out.begin(), out.end());
    return true;
}

} // namespace rigcal_stereo

using namespace rigcal_stereo;

namespace
{

rigcal_status_t relative_from_poses(double out[6], double *spread_deg, const double *rt_l,
                                    const double *rt_r, size_t n)
{
    std::vector<Mat3> rs(n);
    std::vector<double> tx(n), ty(n), tz(n);
    for (size_t i = 0; i < n; i++) {
        double inv[6], rel[6];
        rigcal_pose_invert(inv, &rt_l[6 * i]);
        rigcal_pose_compose(rel, &rt_r[6 * i], inv);
        rs[i] = rotation(rel);
        tx[i] = rel[3];
        ty[i] = rel[4];
        tz[i] = rel[5];
    }
    // Start at the medoid under the chordal distance (robust to a minority of bad views), then
    // Weiszfeld's iteration for the geodesic L1 mean on SO(3) (Hartley, Aftab & Trumpf, "L1
    // rotation averaging using the Weiszfeld algorithm", CVPR 2011, alg. 1), with Vardi &
    // Zhang's rule at a data point ("The multivariate L1-median and associated data depth",
    // PNAS 2000): with eta views there and the others' unit directions summing to r, the point
    // is the median when r <= eta, else the Weiszfeld step is shortened by (1 - eta / r).
    size_t best = 0;
    double best_sum = std::numeric_limits<double>::infinity();
    for (size_t i = 0; i < n; i++) {
        double sum = 0;
        for (size_t j = 0; j < n; j++)
            sum += (rs[i] - rs[j]).norm();
        if (sum < best_sum) {
            best_sum = sum;
            best = i;
        }
    }
    Mat3 r = rs[best];
    std::vector<double> ang(n);
    for (int it = 0; it < 500; it++) {
        Vec3 num = Vec3::Zero();
        double den = 0, eta = 0;
        for (size_t i = 0; i < n; i++) {
            Vec3 v = log_rotation(rs[i] * r.transpose());
            double a = v.norm();
            if (!(a > 1e-13)) {
                eta++;
                continue;
            }
            num += v / a; // = the others' unit directions summed
            den += 1 / a;
        }
        if (!(den > 0))
            break;
        double rn = num.norm();
        if (rn <= eta)
            break;
        Vec3 delta = (1 - eta / rn) * num / den;
        double dv[3] = {delta(0), delta(1), delta(2)};
        r = rotation(dv) * r;
        if (delta.norm() < 1e-15)
            break;
    }
    for (size_t i = 0; i < n; i++)
        ang[i] = log_rotation(rs[i] * r.transpose()).norm();
    Vec3 rv = log_rotation(r);
    if (!rv.allFinite())
        return RIGCAL_STATUS_INTERNAL;
    out[0] = rv(0);
    out[1] = rv(1);
    out[2] = rv(2);
    out[3] = median(tx);
    out[4] = median(ty);
    out[5] = median(tz);
    if (spread_deg)
        *spread_deg = median(ang) * 180.0 / M_PI;
    return RIGCAL_STATUS_OK;
}

rigcal_status_t essential_8point(double e_out[9], const double *xl, const double *xr, size_t n)
{
    // Hartley, "In defense of the eight-point algorithm", PAMI 1997: normalise each image, solve
    // x_r^T E x_l = 0 by SVD, undo the normalisation; then the closest essential matrix
    // (H&Z 2003, sec. 9.6.1): singular values (s, s, 0).
    Mat3 tl = rigcal_calib::normaliser(xl, n, 2), tr = rigcal_calib::normaliser(xr, n, 2);
    Eigen::MatrixXd a((Eigen::Index)n, 9);
    for (size_t i = 0; i < n; i++) {
        Vec3 l = tl * Vec3(xl[2 * i], xl[2 * i + 1], 1), r = tr * Vec3(xr[2 * i], xr[2 * i + 1], 1);
        a.row((Eigen::Index)i) << r(0) * l(0), r(0) * l(1), r(0), r(1) * l(0), r(1) * l(1), r(1),
            l(0), l(1), 1;
    }
    Eigen::JacobiSVD<Eigen::MatrixXd> svd(a, Eigen::ComputeFullV);
    const Eigen::VectorXd &sv = svd.singularValues();
    // n >= 8 rows: rank 8 leaves one solution; a smaller rank (points on a line, on one plane
    // without noise) leaves a family.
    if (sv.size() < 8 || !(sv(7) > 1e-10 * sv(0)))
        return RIGCAL_STATUS_DEGENERATE;
    Eigen::VectorXd ev = svd.matrixV().col(8);
    Mat3 en;
    en << ev(0), ev(1), ev(2), ev(3), ev(4), ev(5), ev(6), ev(7), ev(8);
    Mat3 e = tr.transpose() * en * tl;
    Eigen::JacobiSVD<Mat3> es(e, Eigen::ComputeFullU | Eigen::ComputeFullV);
    Mat3 p = es.matrixU() * Eigen::Vector3d(1, 1, 0).asDiagonal() * es.matrixV().transpose();
    if (!p.allFinite())
        return RIGCAL_STATUS_DEGENERATE;
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            e_out[3 * i + j] = p(i, j);
    return RIGCAL_STATUS_OK;
}

struct Correspondence {
    Vec3 xl, xr;  // normalised undistorted, (x, y, 1)
    double tg[2]; // on the target, mm
    size_t pair;
};

rigcal_status_t relative_from_essential(double out[6], const rigcal_camera_t &cl,
                                        const rigcal_camera_t &cr,
                                        const rigcal_stereo_pair_t *pairs, size_t n_pairs)
{
    std::vector<Correspondence> cs;
    std::vector<std::pair<size_t, size_t>> common;
    // For the planarity test: each pair's target points in the left camera frame.
    Eigen::Matrix3d scatter = Eigen::Matrix3d::Zero();
    Vec3 sum = Vec3::Zero();
    size_t n3 = 0;
    for (size_t k = 0; k < n_pairs; k++) {
        int ds;
        int32_t did;
        if (!common_points(common, pairs[k], ds, did))
            return RIGCAL_STATUS_INVAL;
        const rigcal_calib_point_t *pl = pairs[k].left.points, *pr = pairs[k].right.points;
        for (auto &c : common) {
            double nl[2], nr[2];
            if (rigcal_camera_unproject(nl, nullptr, &cl, pl[c.first].uv) != RIGCAL_STATUS_OK ||
                rigcal_camera_unproject(nr, nullptr, &cr, pr[c.second].uv) != RIGCAL_STATUS_OK)
                continue;
            cs.push_back({Vec3(nl[0], nl[1], 1),
                          Vec3(nr[0], nr[1], 1),
                          {pl[c.first].target[0], pl[c.first].target[1]},
                          k});
        }
        double rt[6];
        if (pairs[k].left.n_points >= 4 &&
            rigcal_calib_pose(rt, nullptr, &cl, pl, pairs[k].left.n_points) == RIGCAL_STATUS_OK)
            for (size_t i = 0; i < pairs[k].left.n_points; i++) {
                double x[3] = {pl[i].target[0], pl[i].target[1], 0}, xc[3];
                rigcal_pose_transform(xc, nullptr, nullptr, rt, x);
                Vec3 v(xc[0], xc[1], xc[2]);
                sum += v;
                scatter += v * v.transpose();
                n3++;
            }
    }
    if (cs.size() < 8)
        return RIGCAL_STATUS_DEGENERATE;
    // Points on one plane (a single view, or views that do not move the target) leave a family
    // of essential matrices: every [t]x R with R^T [t]x H antisymmetric (H&Z 2003, result 9.17
    // and sec. 10.9). The 8-point system is then rank 6 up to noise, which no threshold on
    // noisy singular values tells reliably; the target poses tell it directly.
    if (n3 < 4)
        return RIGCAL_STATUS_DEGENERATE;
    Vec3 mean = sum / (double)n3;
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> pe(scatter / (double)n3 -
                                                      mean * mean.transpose());
    if (!(pe.eigenvalues()(0) > 1e-6 * pe.eigenvalues()(2)))
        return RIGCAL_STATUS_DEGENERATE;

    std::vector<double> xl(2 * cs.size()), xr(2 * cs.size());
    for (size_t i = 0; i < cs.size(); i++) {
        xl[2 * i] = cs[i].xl(0);
        xl[2 * i + 1] = cs[i].xl(1);
        xr[2 * i] = cs[i].xr(0);
        xr[2 * i + 1] = cs[i].xr(1);
    }
    double ev[9];
    rigcal_status_t st = essential_8point(ev, xl.data(), xr.data(), cs.size());
    if (st != RIGCAL_STATUS_OK)
        return st;
    Mat3 e;
    e << ev[0], ev[1], ev[2], ev[3], ev[4], ev[5], ev[6], ev[7], ev[8];
    // The four decompositions E = [t]x R (H&Z 2003, result 9.19), U and V with det +1.
    Eigen::JacobiSVD<Mat3> svd(e, Eigen::ComputeFullU | Eigen::ComputeFullV);
    Mat3 u = svd.matrixU(), v = svd.matrixV();
    if (u.determinant() < 0)
        u = -u;
    if (v.determinant() < 0)
        v = -v;
    Mat3 w;
    w << 0, -1, 0, 1, 0, 0, 0, 0, 1;
    const Mat3 rc[2] = {u * w * v.transpose(), u * w.transpose() * v.transpose()};
    const Vec3 t0 = u.col(2);
    // Cheirality: the candidate that puts the most points in front of both cameras.
    int best = -1;
    size_t best_front = 0;
    for (int c = 0; c < 4; c++) {
        const Mat3 &r = rc[c / 2];
        Vec3 t = c % 2 ? Vec3(-t0) : t0;
        size_t front = 0;
        for (const Correspondence &p : cs) {
            double zr;
            Vec3 x = triangulate(r, t, p.xl, p.xr, zr);
            front += x(2) > 0 && zr > 0;
        }
        if (front > best_front) {
            best_front = front;
            best = c;
        }
    }
    if (best < 0 || 2 * best_front < cs.size())
        return RIGCAL_STATUS_DEGENERATE;
    const Mat3 r = rc[best / 2];
    const Vec3 t = best % 2 ? Vec3(-t0) : t0;
    // Scale: per pair, the median over its point pairs of known distance / triangulated distance
    // (points spread over the view, at most 64 of them); then the median over pairs.
    std::vector<double> ratios;
    for (size_t k = 0, i0 = 0; k < n_pairs; k++) {
        size_t i1 = i0;
        while (i1 < cs.size() && cs[i1].pair == k)
            i1++;
        std::vector<Vec3> x;
        std::vector<const double *> tg;
        size_t stride = std::max<size_t>(1, (i1 - i0 + 63) / 64);
        for (size_t i = i0; i < i1; i += stride) {
            double zr;
            x.push_back(triangulate(r, t, cs[i].xl, cs[i].xr, zr));
            tg.push_back(cs[i].tg);
        }
        std::vector<double> pr;
        for (size_t a = 0; a < x.size(); a++)
            for (size_t b = a + 1; b < x.size(); b++) {
                double dt = std::hypot(tg[a][0] - tg[b][0], tg[a][1] - tg[b][1]);
                double dx = (x[a] - x[b]).norm();
                if (dt > 0 && dx > 0)
                    pr.push_back(dt / dx);
            }
        if (!pr.empty())
            ratios.push_back(median(pr));
        i0 = i1;
    }
    double scale = median(ratios);
    if (!(scale > 0) || !std::isfinite(scale))
        return RIGCAL_STATUS_DEGENERATE;
    Vec3 rv = log_rotation(r);
    if (!rv.allFinite())
        return RIGCAL_STATUS_INTERNAL;
    for (int i = 0; i < 3; i++) {
        out[i] = rv(i);
        out[3 + i] = scale * t(i);
    }
    return RIGCAL_STATUS_OK;
}

bool pairs_valid(const rigcal_stereo_pair_t *pairs, size_t n_pairs)
{
    for (size_t k = 0; k < n_pairs; k++)
        for (const rigcal_calib_view_t *v : {&pairs[k].left, &pairs[k].right}) {
            if (v->n_points > 0 && !v->points)
                return false;
            for (size_t i = 0; i < v->n_points; i++)
                if (!finite(v->points[i].target, 2) || !finite(v->points[i].uv, 2))
                    return false;
        }
    return true;
}

} // namespace

extern "C" rigcal_status_t rigcal_stereo_relative_from_poses(double rt_right_left[6],
                                                             double *spread_deg,
                                                             const double *rt_left_target,
                                                             const double *rt_right_target,
                                                             size_t n)
{
    if (!rt_right_left || (n > 0 && (!rt_left_target || !rt_right_target)))
        return RIGCAL_STATUS_INVAL;
    if (n > 0 && (!finite(rt_left_target, 6 * n) || !finite(rt_right_target, 6 * n)))
        return RIGCAL_STATUS_INVAL;
    if (n == 0)
        return RIGCAL_STATUS_DEGENERATE;
    try {
        return relative_from_poses(rt_right_left, spread_deg, rt_left_target, rt_right_target, n);
    } catch (const std::bad_alloc &) {
        return RIGCAL_STATUS_NOMEM;
    } catch (...) {
        return RIGCAL_STATUS_INTERNAL;
    }
}

extern "C" rigcal_status_t rigcal_stereo_essential_8point(double essential[9],
                                                          const double *normalised_left,
                                                          const double *normalised_right, size_t n)
{
    if (!essential || !normalised_left || !normalised_right || n < 8 ||
        !finite(normalised_left, 2 * n) || !finite(normalised_right, 2 * n))
        return RIGCAL_STATUS_INVAL;
    try {
        return essential_8point(essential, normalised_left, normalised_right, n);
    } catch (const std::bad_alloc &) {
        return RIGCAL_STATUS_NOMEM;
    } catch (...) {
        return RIGCAL_STATUS_INTERNAL;
    }
}

extern "C" rigcal_status_t rigcal_stereo_relative_from_essential(double rt_right_left[6],
                                                                 const rigcal_camera_t *left,
                                                                 const rigcal_camera_t *right,
                                                                 const rigcal_stereo_pair_t *pairs,
                                                                 size_t n_pairs)
{
    if (!rt_right_left || !left || !right || (n_pairs > 0 && !pairs) ||
        rigcal_camera_check(left) != RIGCAL_STATUS_OK ||
        rigcal_camera_check(right) != RIGCAL_STATUS_OK)
        return RIGCAL_STATUS_INVAL;
    try {
        if (!pairs_valid(pairs, n_pairs))
            return RIGCAL_STATUS_INVAL;
        return relative_from_essential(rt_right_left, *left, *right, pairs, n_pairs);
    } catch (const std::bad_alloc &) {
        return RIGCAL_STATUS_NOMEM;
    } catch (...) {
        return RIGCAL_STATUS_INTERNAL;
    }
}
