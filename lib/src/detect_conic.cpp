/* SPDX-License-Identifier: MIT */
/* Detection stages 5 and 7: ellipse fit to edge points, and the true centres from conic poles. */
#include "rigcal/detect.h"

#include "detect_internal.h"

#include <Eigen/Dense>

#include <algorithm>
#include <cmath>
#include <new>

namespace
{

using Eigen::Matrix2d;
using Eigen::Matrix3d;
using Eigen::Vector2d;
using Eigen::Vector3d;
using Mat5 = Eigen::Matrix<double, 5, 5>;
using Vec5 = Eigen::Matrix<double, 5, 1>;
using Mat9 = Eigen::Matrix<double, 9, 9>;
using Vec9 = Eigen::Matrix<double, 9, 1>;

/* Ellipse in centre form: centre, semi-axes a >= b, angle of the a axis. */
struct Ellipse {
    double cx, cy, a, b, phi;
};

/* Similarity that maps points to zero mean and mean distance sqrt(2) (Hartley, "In defense of
 * the eight-point algorithm", PAMI 1997): p' = (p - m) * s. */
struct Norm2 {
    double mx = 0, my = 0, s = 1;
};

Norm2 normaliser(const double *xy, size_t n)
{
    Norm2 t;
    for (size_t i = 0; i < n; i++) {
        t.mx += xy[2 * i];
        t.my += xy[2 * i + 1];
    }
    t.mx /= (double)n;
    t.my /= (double)n;
    double d = 0;
    for (size_t i = 0; i < n; i++)
        d += std::hypot(xy[2 * i] - t.mx, xy[2 * i + 1] - t.my);
    d /= (double)n;
    t.s = d > 0 ? std::sqrt(2.0) / d : 1.0;
    return t;
}

/* Centre form of the conic a x^2 + b xy + c y^2 + d x + e y + f = 0; false if not an ellipse. */
bool ellipse_from_conic(Ellipse *el, const double q[6])
{
    const double a = q[0], b = q[1], c = q[2], d = q[3], e = q[4], f = q[5];
    const double det = 4 * a * c - b * b;
    if (!(det > 0))
        return false;
    el->cx = (b * e - 2 * c * d) / det;
    el->cy = (b * d - 2 * a * e) / det;
    const double f0 = a * el->cx * el->cx + b * el->cx * el->cy + c * el->cy * el->cy + d * el->cx +
                      e * el->cy + f;
    Eigen::SelfAdjointEigenSolver<Matrix2d> es;
    Matrix2d m;
    m << a, b / 2, b / 2, c;
    es.computeDirect(m);
    const double l0 = es.eigenvalues()(0), l1 = es.eigenvalues()(1); /* ascending */
    if (!(l0 * f0 < 0) || !(l1 * f0 < 0))
        return false;
    /* The smaller |eigenvalue| belongs to the major axis. */
    const bool first_major = std::fabs(l0) <= std::fabs(l1);
    const double lmaj = first_major ? l0 : l1, lmin = first_major ? l1 : l0;
    const Vector2d vmaj = es.eigenvectors().col(first_major ? 0 : 1);
    el->a = std::sqrt(-f0 / lmaj);
    el->b = std::sqrt(-f0 / lmin);
    el->phi = std::atan2(vmaj(1), vmaj(0));
    return std::isfinite(el->a) && std::isfinite(el->b) && std::isfinite(el->cx) &&
           std::isfinite(el->cy);
}

/* Unit-norm conic coefficients of an ellipse in centre form. */
void conic_from_ellipse(double q[6], const Ellipse &el)
{
    const double cs = std::cos(el.phi), sn = std::sin(el.phi);
    const double ia = 1 / (el.a * el.a), ib = 1 / (el.b * el.b);
    const double a = cs * cs * ia + sn * sn * ib;
    const double b = 2 * cs * sn * (ia - ib);
    const double c = sn * sn * ia + cs * cs * ib;
    const double d = -2 * a * el.cx - b * el.cy;
    const double e = -b * el.cx - 2 * c * el.cy;
    const double f = a * el.cx * el.cx + b * el.cx * el.cy + c * el.cy * el.cy - 1;
    const double nrm = std::sqrt(a * a + b * b + c * c + d * d + e * e + f * f);
    const double v[6] = {a, b, c, d, e, f};
    /* Sign: negative inside (f < 0 at the centre form), kept so that conics compare. */
    for (int i = 0; i < 6; i++)
        q[i] = v[i] / nrm;
}

/* Halir & Flusser (1998), sec. 3: Fitzgibbon's direct ellipse fit split into 3x3 blocks so the
 * scatter matrix's singularity for exact data does not hurt. Points are normalised first. */
bool direct_fit(Ellipse *el, const double *xy, size_t n)
{
    const Norm2 t = normaliser(xy, n);
    Matrix3d s1 = Matrix3d::Zero(), s2 = Matrix3d::Zero(), s3 = Matrix3d::Zero();
    for (size_t i = 0; i < n; i++) {
        const double x = (xy[2 * i] - t.mx) * t.s, y = (xy[2 * i + 1] - t.my) * t.s;
        const Vector3d d1(x * x, x * y, y * y), d2(x, y, 1);
        s1.noalias() += d1 * d1.transpose();
        s2.noalias() += d1 * d2.transpose();
        s3.noalias() += d2 * d2.transpose();
    }
    const Eigen::FullPivLU<Matrix3d> lu3(s3);
    if (!lu3.isInvertible())
        return false;
    const Matrix3d tm = -lu3.solve(s2.transpose());
    const Matrix3d m = s1 + s2 * tm;
    Matrix3d mm; /* C1^-1 M, C1 the constraint 4ac - b^2 = 1 */
    mm.row(0) = m.row(2) / 2;
    mm.row(1) = -m.row(1);
    mm.row(2) = m.row(0) / 2;
    Eigen::EigenSolver<Matrix3d> es(mm);
    if (es.info() != Eigen::Success)
        return false;
    int best = -1;
    double best_cond = 0;
    for (int k = 0; k < 3; k++) {
        const Eigen::Vector3cd v = es.eigenvectors().col(k);
        const double a = v(0).real(), b = v(1).real(), c = v(2).real();
        const double cond = 4 * a * c - b * b;
        if (cond > best_cond) {
            best_cond = cond;
            best = k;
        }
    }
    if (best < 0)
        return false;
    Vector3d a1 = es.eigenvectors().col(best).real();
    const Vector3d a2 = tm * a1;
    /* Undo the normalisation: x = (u - mx) s. */
    const double A = a1(0), B = a1(1), C = a1(2), D = a2(0), E = a2(1), F = a2(2);
    const double s = t.s, mx = t.mx, my = t.my;
    double q[6];
    q[0] = A * s * s;
    q[1] = B * s * s;
    q[2] = C * s * s;
    q[3] = -2 * A * s * s * mx - B * s * s * my + D * s;
    q[4] = -B * s * s * mx - 2 * C * s * s * my + E * s;
    q[5] = A * s * s * mx * mx + B * s * s * mx * my + C * s * s * my * my - D * s * mx -
           E * s * my + F;
    return ellipse_from_conic(el, q);
}

/* Sampson's first-order approximation of the orthogonal distance (Sampson, "Fitting conic
 * sections to very scattered data", CGIP 18, 1982): d = Q / |grad Q| for the ellipse's implicit
 * Q(q) = qx^2/a^2 + qy^2/b^2 - 1 in its own frame; signed, positive outside. For edge points
 * within a few hundredths of a pixel of the curve it differs from the true orthogonal distance
 * by O(d^2 * curvature), far below the noise, and costs no foot-point search. `grad` receives
 * d(d)/d(cx, cy, a, b, phi) to first order (the term in Q * d|grad Q| vanishes on the curve:
 * Gauss-Newton's usual approximation). */
struct Frame {
    double cs, sn, ia2, ib2;
};

inline double sampson_distance(Vec5 *grad, const Ellipse &el, const Frame &fr, double x, double y)
{
    const double dx = x - el.cx, dy = y - el.cy;
    const double qx = fr.cs * dx + fr.sn * dy, qy = -fr.sn * dx + fr.cs * dy;
    const double q = qx * qx * fr.ia2 + qy * qy * fr.ib2 - 1;
    const double gx = 2 * qx * fr.ia2, gy = 2 * qy * fr.ib2; /* dQ/dq */
    const double gn = std::sqrt(gx * gx + gy * gy);
    if (!(gn > 0))
        return HUGE_VAL;
    const double inv = 1 / gn;
    if (grad) {
        /* dq/dc = -R^T; dq/dphi = (qy, -qx). */
        (*grad)(0) = -(gx * fr.cs - gy * fr.sn) * inv;
        (*grad)(1) = -(gx * fr.sn + gy * fr.cs) * inv;
        (*grad)(2) = -2 * qx * qx * fr.ia2 / el.a * inv;
        (*grad)(3) = -2 * qy * qy * fr.ib2 / el.b * inv;
        (*grad)(4) = (gx * qy - gy * qx) * inv;
    }
    return q * inv;
}

inline Frame frame_of(const Ellipse &el)
{
    return Frame{std::cos(el.phi), std::sin(el.phi), 1 / (el.a * el.a), 1 / (el.b * el.b)};
}

/* Approximate median of |d| from a fixed histogram (no allocation). */
double median_abs_distance(const Ellipse &el, const double *xy, size_t n, double rms)
{
    enum { NB = 128 };
    unsigned hist[NB] = {0};
    const double top = 4 * rms + 1e-300;
    const Frame fr = frame_of(el);
    for (size_t i = 0; i < n; i++) {
        const double d = std::fabs(sampson_distance(nullptr, el, fr, xy[2 * i], xy[2 * i + 1]));
        const int k = d >= top ? NB - 1 : (int)(d / top * NB);
        hist[k]++;
    }
    size_t acc = 0;
    for (int k = 0; k < NB; k++) {
        acc += hist[k];
        if (2 * acc >= n)
            return (k + 0.5) * top / NB;
    }
    return top;
}

struct FitOut {
    Ellipse el;
    double ssq;
    size_t used;
    size_t beyond; /* points beyond the gate */
    Mat5 jtj;
};

/* Levenberg-Marquardt on the distances of the points with |d| <= gate. Converged when the next
 * step would move no parameter by more than 1e-5 px (angle times the major axis). */
bool geometric_fit(FitOut *out, Ellipse el, const double *xy, const double *wt, size_t n,
                   double gate)
{
    double lambda = 1e-4;
    auto eval = [&](const Ellipse &e, Mat5 *jtj, Vec5 *jtr, size_t *used) {
        double ssq = 0;
        size_t u = 0;
        const Frame fr = frame_of(e);
        /* Lower triangle by hand: Eigen's rank update is slower at this size. */
        double m[15] = {0}, r[5] = {0};
        for (size_t i = 0; i < n; i++) {
            Vec5 g;
            const double d = sampson_distance(&g, e, fr, xy[2 * i], xy[2 * i + 1]);
            if (!(std::fabs(d) <= gate))
                continue;
            const double w = wt ? wt[i] : 1.0;
            ssq += w * d * d;
            u++;
            int k = 0;
            for (int p = 0; p < 5; p++) {
                r[p] += w * g(p) * d;
                for (int q = 0; q <= p; q++)
                    m[k++] += w * g(p) * g(q);
            }
        }
        int k = 0;
        for (int p = 0; p < 5; p++) {
            (*jtr)(p) = r[p];
            for (int q = 0; q <= p; q++, k++)
                (*jtj)(p, q) = (*jtj)(q, p) = m[k];
        }
        *used = u;
        return ssq;
    };
    Mat5 jtj;
    Vec5 jtr;
    size_t used = 0;
    double ssq = eval(el, &jtj, &jtr, &used);
    for (int it = 0; it < 20; it++) {
        if (used < 6)
            return false;
        Mat5 a = jtj;
        for (int k = 0; k < 5; k++)
            a(k, k) += lambda * jtj(k, k) + 1e-15;
        const Vec5 step = -a.ldlt().solve(jtr);
        if (!step.allFinite())
            return false;
        /* A step this small means the estimate has converged: evaluating it would only trade
         * rounding noise in the sum of squares for rejected steps. */
        const double move = std::max({std::fabs(step(0)), std::fabs(step(1)), std::fabs(step(2)),
                                      std::fabs(step(3)), std::fabs(step(4)) * el.a});
        if (move < 1e-5)
            break;
        const Ellipse e2{el.cx + step(0), el.cy + step(1), el.a + step(2), el.b + step(3),
                         el.phi + step(4)};
        if (!(e2.a > 0 && e2.b > 0)) {
            lambda *= 10;
            continue;
        }
        Mat5 jtj2;
        Vec5 jtr2;
        size_t used2 = 0;
        const double ssq2 = eval(e2, &jtj2, &jtr2, &used2);
        /* Compare like with like: the gate can change the point count. */
        if (used2 >= used && ssq2 <= ssq * (1 + 1e-12)) {
            el = e2;
            ssq = ssq2;
            jtj = jtj2;
            jtr = jtr2;
            used = used2;
            lambda = std::max(lambda / 10, 1e-9);
        } else {
            lambda *= 10;
            if (lambda > 1e6)
                break;
        }
    }
    if (el.b > el.a) { /* keep a the major axis */
        std::swap(el.a, el.b);
        el.phi += M_PI / 2;
        /* The Jacobian's columns 2 and 3 swap with the axes. */
        Eigen::PermutationMatrix<5> p;
        p.indices() << 0, 1, 3, 2, 4;
        jtj = p * jtj * p.transpose();
    }
    el.phi = std::remainder(el.phi, M_PI);
    out->el = el;
    out->ssq = ssq;
    out->used = used;
    out->beyond = n - used;
    out->jtj = jtj;
    return true;
}

rigcal_status_t fit_conic(rigcal_blob_t *blob, const double *xy, const double *wt, size_t n)
{
    for (size_t i = 0; i < 2 * n; i++)
        if (!std::isfinite(xy[i]))
            return RIGCAL_STATUS_INVAL;
    for (size_t i = 0; wt && i < n; i++)
        if (!(wt[i] > 0) || !std::isfinite(wt[i]))
            return RIGCAL_STATUS_INVAL;
    Ellipse el;
    if (!direct_fit(&el, xy, n))
        return RIGCAL_STATUS_DEGENERATE;
    /* Outliers: beyond 4 robust sigmas (1.4826 * median |d|) of the algebraic fit, never below
     * a floor so exact data keeps every point; the median stays put under a minority of
     * outliers, so one refinement with that gate suffices. */
    double ssq0 = 0;
    {
        const Frame fr = frame_of(el);
        for (size_t i = 0; i < n; i++) {
            const double d = sampson_distance(nullptr, el, fr, xy[2 * i], xy[2 * i + 1]);
            ssq0 += d * d;
        }
    }
    const double rms0 = std::sqrt(ssq0 / (double)n);
    const double sigma = 1.4826 * median_abs_distance(el, xy, n, rms0);
    const double gate = std::max(4 * sigma, 1e-3 * el.a + 1e-9);
    FitOut fo;
    if (!geometric_fit(&fo, el, xy, wt, n, gate))
        return RIGCAL_STATUS_NOCONVERGE;
    if (fo.used < 6)
        return RIGCAL_STATUS_DEGENERATE;
    blob->ellipse[0] = fo.el.cx;
    blob->ellipse[1] = fo.el.cy;
    blob->axes[0] = fo.el.a;
    blob->axes[1] = fo.el.b;
    blob->angle = fo.el.phi;
    conic_from_ellipse(blob->conic, fo.el);
    blob->residual_px = std::sqrt(fo.ssq / (double)fo.used);
    blob->n_edges = (int32_t)fo.used;
    const double s2 = fo.used > 5 ? fo.ssq / (double)(fo.used - 5) : 0;
    const Eigen::FullPivLU<Mat5> lu(fo.jtj);
    if (!lu.isInvertible())
        return RIGCAL_STATUS_DEGENERATE;
    const Mat5 cov = lu.inverse() * s2;
    blob->cov[0] = cov(0, 0);
    blob->cov[1] = cov(0, 1);
    blob->cov[2] = cov(1, 0);
    blob->cov[3] = cov(1, 1);
    return RIGCAL_STATUS_OK;
}

/* Normalised DLT (Hartley & Zisserman, alg. 4.2) through the normal equations: the smallest
 * eigenvector of A^T A of the normalised system (9x9, fixed size: no allocation). */
bool fit_homography(Matrix3d *h, const double *targets, const double *img, size_t n)
{
    const Norm2 tt = normaliser(targets, n), ti = normaliser(img, n);
    Mat9 ata = Mat9::Zero();
    for (size_t i = 0; i < n; i++) {
        const double x = (targets[2 * i] - tt.mx) * tt.s, y = (targets[2 * i + 1] - tt.my) * tt.s;
        const double u = (img[2 * i] - ti.mx) * ti.s, v = (img[2 * i + 1] - ti.my) * ti.s;
        Vec9 r1, r2;
        r1 << -x, -y, -1, 0, 0, 0, u * x, u * y, u;
        r2 << 0, 0, 0, -x, -y, -1, v * x, v * y, v;
        ata.noalias() += r1 * r1.transpose();
        ata.noalias() += r2 * r2.transpose();
    }
    Eigen::SelfAdjointEigenSolver<Mat9> es(ata);
    if (es.info() != Eigen::Success)
        return false;
    /* A 1-D null space: the second smallest eigenvalue must stand clear of zero (collinear
     * centres leave a larger null space). */
    const double l1 = es.eigenvalues()(1), lmax = es.eigenvalues()(8);
    if (!(l1 > 1e-12 * lmax))
        return false;
    const Vec9 hv = es.eigenvectors().col(0);
    Matrix3d hn;
    hn << hv(0), hv(1), hv(2), hv(3), hv(4), hv(5), hv(6), hv(7), hv(8);
    Matrix3d nt, ni_inv;
    nt << tt.s, 0, -tt.s * tt.mx, 0, tt.s, -tt.s * tt.my, 0, 0, 1;
    ni_inv << 1 / ti.s, 0, ti.mx, 0, 1 / ti.s, ti.my, 0, 0, 1;
    Matrix3d hh = ni_inv * hn * nt;
    if (!(std::fabs(hh(2, 2)) > 1e-300))
        return false;
    hh /= hh(2, 2);
    if (!hh.allFinite())
        return false;
    *h = hh;
    return true;
}

/* Pole of line `l` w.r.t. conic `q`, computed in the conic's own centred, scaled frame so the
 * 3x3 solve is well conditioned whatever the coordinates' magnitude. */
bool conic_pole(double out[2], const double q[6], const Vector3d &l)
{
    Ellipse el;
    if (!ellipse_from_conic(&el, q))
        return false;
    Matrix3d c;
    c << q[0], q[1] / 2, q[3] / 2, q[1] / 2, q[2], q[4] / 2, q[3] / 2, q[4] / 2, q[5];
    Matrix3d m; /* x = M x~ */
    m << el.a, 0, el.cx, 0, el.a, el.cy, 0, 0, 1;
    const Matrix3d cl = m.transpose() * c * m;
    const Vector3d ll = m.transpose() * l;
    const Eigen::FullPivLU<Matrix3d> lu(cl);
    if (!lu.isInvertible())
        return false;
    const Vector3d xl = lu.solve(ll);
    const Vector3d x = m * xl;
    if (!(std::fabs(x(2)) > 1e-300))
        return false; /* the line passes through the conic's... centre at infinity */
    out[0] = x(0) / x(2);
    out[1] = x(1) / x(2);
    /* The pole of a line that misses the ellipse lies inside it; otherwise the "plane" is seen
     * edge-on or from behind and the data are inconsistent. */
    const double v = q[0] * out[0] * out[0] + q[1] * out[0] * out[1] + q[2] * out[1] * out[1] +
                     q[3] * out[0] + q[4] * out[1] + q[5];
    const double vc = q[0] * el.cx * el.cx + q[1] * el.cx * el.cy + q[2] * el.cy * el.cy +
                      q[3] * el.cx + q[4] * el.cy + q[5];
    return std::isfinite(out[0]) && std::isfinite(out[1]) && v * vc > 0;
}

rigcal_status_t true_centres(double *centres, double homography[9], int32_t *iterations,
                             const double *conics, const double *targets, size_t n,
                             double tolerance, int32_t max_iterations)
{
    for (size_t i = 0; i < 2 * n; i++)
        if (!std::isfinite(centres[i]) || !std::isfinite(targets[i]))
            return RIGCAL_STATUS_INVAL;
    for (size_t i = 0; i < 6 * n; i++)
        if (!std::isfinite(conics[i]))
            return RIGCAL_STATUS_INVAL;
    Matrix3d h;
    int32_t it = 0;
    for (;;) {
        if (!fit_homography(&h, targets, centres, n))
            return RIGCAL_STATUS_DEGENERATE;
        if (it >= max_iterations)
            break;
        /* Image of the line at infinity: h1 x h2 (the columns), = H^-T (0,0,1)^T up to scale. */
        const Vector3d l = h.col(0).cross(h.col(1));
        double move = 0;
        for (size_t k = 0; k < n; k++) {
            double p[2];
            if (!conic_pole(p, conics + 6 * k, l))
                return RIGCAL_STATUS_DEGENERATE;
            move = std::max(move, std::hypot(p[0] - centres[2 * k], p[1] - centres[2 * k + 1]));
            centres[2 * k] = p[0];
            centres[2 * k + 1] = p[1];
        }
        it++;
        if (move <= tolerance) {
            if (!fit_homography(&h, targets, centres, n))
                return RIGCAL_STATUS_DEGENERATE;
            break;
        }
    }
    if (homography)
        for (int r = 0; r < 3; r++)
            for (int col = 0; col < 3; col++)
                homography[3 * r + col] = h(r, col);
    if (iterations)
        *iterations = it;
    return RIGCAL_STATUS_OK;
}

} // namespace

extern "C" rigcal_status_t detect_fit_direct(double centre[2], double axes[2], double *angle,
                                             const double *points_xy, size_t n)
{
    try {
        Ellipse el;
        if (n < 6 || !direct_fit(&el, points_xy, n))
            return RIGCAL_STATUS_DEGENERATE;
        if (el.b > el.a) {
            std::swap(el.a, el.b);
            el.phi += M_PI / 2;
        }
        centre[0] = el.cx;
        centre[1] = el.cy;
        axes[0] = el.a;
        axes[1] = el.b;
        *angle = std::remainder(el.phi, M_PI);
        return RIGCAL_STATUS_OK;
    } catch (const std::bad_alloc &) {
        return RIGCAL_STATUS_NOMEM;
    } catch (...) {
        return RIGCAL_STATUS_INTERNAL;
    }
}

extern "C" void detect_conic_of_ellipse(double conic[6], const double centre[2],
                                        const double axes[2], double angle)
{
    conic_from_ellipse(conic, Ellipse{centre[0], centre[1], axes[0], axes[1], angle});
}

extern "C" rigcal_status_t rigcal_detect_fit_conic(rigcal_blob_t *blob, const double *points_xy,
                                                   size_t n)
{
    if (!blob || !points_xy || n < 6)
        return RIGCAL_STATUS_INVAL;
    try {
        return fit_conic(blob, points_xy, nullptr, n);
    } catch (const std::bad_alloc &) {
        return RIGCAL_STATUS_NOMEM;
    } catch (...) {
        return RIGCAL_STATUS_INTERNAL;
    }
}

extern "C" rigcal_status_t detect_fit_conic_weighted(rigcal_blob_t *blob, const double *points_xy,
                                                     const double *weights, size_t n)
{
    try {
        return n < 6 ? RIGCAL_STATUS_INVAL : fit_conic(blob, points_xy, weights, n);
    } catch (const std::bad_alloc &) {
        return RIGCAL_STATUS_NOMEM;
    } catch (...) {
        return RIGCAL_STATUS_INTERNAL;
    }
}

extern "C" rigcal_status_t rigcal_detect_true_centres(double *centres, double homography[9],
                                                      int32_t *iterations, const double *conics,
                                                      const double *targets, size_t n,
                                                      double tolerance, int32_t max_iterations)
{
    if (!centres || !conics || !targets || n < 4 || !(tolerance >= 0) || max_iterations < 0)
        return RIGCAL_STATUS_INVAL;
    try {
        return true_centres(centres, homography, iterations, conics, targets, n, tolerance,
                            max_iterations);
    } catch (const std::bad_alloc &) {
        return RIGCAL_STATUS_NOMEM;
    } catch (...) {
        return RIGCAL_STATUS_INTERNAL;
    }
}
