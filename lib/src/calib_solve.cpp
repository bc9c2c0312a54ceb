// SPDX-License-Identifier: MIT
// The local stage: Levenberg-Marquardt over intrinsics and poses (Schur complement), covariance.
#include "rigcal/calib.h"

#include "calib_internal.hpp"

#include <nlopt.h>

/* LM against NLopt's gradient methods on the same robust cost with the same analytic gradient
 * (tests/bench/bench_calib.c, brown5, 25 views x 44 points, sigma 0.1 px, after the same global
 * stage; CPU time on a machine under load 20+): LM 6 iterations, 11.6 ms in all; NLOPT_LD_LBFGS
 * 120 evaluations, 59 ms; NLOPT_LD_SLSQP 259 evaluations, 486 ms. All three reach the same RMS
 * (0.133596 px). LM is the default: each iteration uses the Gauss-Newton curvature that the
 * quasi-Newton methods have to learn, and the Schur complement keeps it linear in the views. */

#include <algorithm>
#include <cmath>
#include <limits>

namespace rigcal_calib
{

namespace
{

constexpr int kMaxP = RIGCAL_CAMERA_MAX_PARAMS;

// Builds the normal equations; `robust` = false gives plain least squares (for the covariance).
bool build(Normal &ne, const State &s, const Problem &p, bool robust)
{
    const int m = (int)p.free.size();
    const size_t nv = p.n_views;
    ne.reset(m, nv);
    double dparams[2 * kMaxP], drt[12], uv[2];
    RowJ jp(2, m);
    for (size_t j = 0; j < nv; j++) {
        const rigcal_calib_view_t &view = p.views[j];
        for (size_t i = 0; i < view.n_points; i++) {
            if (!p.active[j][i])
                continue;
            const rigcal_calib_point_t &pt = view.points[i];
            double x[3] = {pt.target[0], pt.target[1], 0};
            if (rigcal_camera_project_pose(uv, drt, nullptr, dparams, &s.cam, s.rt[j].data(), x) !=
                RIGCAL_STATUS_OK)
                return false;
            Eigen::Vector2d r(uv[0] - pt.uv[0], uv[1] - pt.uv[1]);
            free_jacobian(jp.data(), dparams, p);
            Eigen::Map<const Eigen::Matrix<double, 2, 6, Eigen::RowMajor>> jr(drt);
            accumulate(ne, j, jp, jr, r, p, robust);
        }
    }
    return std::isfinite(ne.cost);
}

// Robust cost only, or infinity when a point cannot be projected.
double evaluate(const State &s, const Problem &p)
{
    double c = 0, uv[2];
    for (size_t j = 0; j < p.n_views; j++) {
        const rigcal_calib_view_t &view = p.views[j];
        for (size_t i = 0; i < view.n_points; i++) {
            if (!p.active[j][i])
                continue;
            const rigcal_calib_point_t &pt = view.points[i];
            double x[3] = {pt.target[0], pt.target[1], 0};
            if (rigcal_camera_project_pose(uv, nullptr, nullptr, nullptr, &s.cam, s.rt[j].data(),
                                           x) != RIGCAL_STATUS_OK)
                return std::numeric_limits<double>::infinity();
            double du = uv[0] - pt.uv[0], dv = uv[1] - pt.uv[1];
            c += loss_rho(p, du * du + dv * dv);
        }
    }
    return std::isfinite(c) ? c : std::numeric_limits<double>::infinity();
}

// Marquardt's damping: A_ii (1 + lambda), with a floor so parameters without information still
// get a well-posed step.
template <typename M> void damp(M &a, double lambda, double floor)
{
    for (Eigen::Index i = 0; i < a.rows(); i++)
        a(i, i) += lambda * std::fmax(a(i, i), floor);
}

// Solves the damped system by eliminating the pose blocks:
//   S = U - sum W_j V_j^-1 W_j^T,  S di = -gi + sum W_j V_j^-1 gp_j,  V_j dp_j = -gp_j - W_j^T di.
bool solve_step(Eigen::VectorXd &di, std::vector<Vec6> &dp, const Normal &ne, double lambda,
                double floor)
{
    const Eigen::Index m = ne.u.rows();
    Eigen::MatrixXd s = ne.u;
    damp(s, lambda, floor);
    Eigen::VectorXd rhs = -ne.gi;
    std::vector<Eigen::LLT<Mat6>> vinv(ne.v.size());
    for (size_t j = 0; j < ne.v.size(); j++) {
        Mat6 vj = ne.v[j];
        damp(vj, lambda, floor);
        vinv[j].compute(vj);
        if (vinv[j].info() != Eigen::Success)
            return false;
        if (m > 0) {
            MatX6 wvi = vinv[j].solve(ne.w[j].transpose()).transpose(); // W_j V_j^-1
            s.noalias() -= wvi * ne.w[j].transpose();
            rhs.noalias() += wvi * ne.gp[j];
        }
    }
    di.setZero(m);
    if (m > 0) {
        Eigen::LLT<Eigen::MatrixXd> llt(s);
        if (llt.info() != Eigen::Success)
            return false;
        di = llt.solve(rhs);
    }
    dp.resize(ne.v.size());
    for (size_t j = 0; j < ne.v.size(); j++) {
        Vec6 r = -ne.gp[j];
        if (m > 0)
            r.noalias() -= ne.w[j].transpose() * di;
        dp[j] = vinv[j].solve(r);
    }
    return std::isfinite(di.sum()) && std::isfinite(dp.empty() ? 0.0 : dp[0].sum());
}

bool apply_step(State &out, const State &s, const Problem &p, const Eigen::VectorXd &di,
                const std::vector<Vec6> &dp)
{
    out.rt = s.rt;
    if (!add_free(out.cam, s.cam, p, di.data()))
        return false;
    for (size_t j = 0; j < p.n_views; j++)
        for (int k = 0; k < 6; k++)
            out.rt[j][(size_t)k] += dp[j](k);
    return true;
}

} // namespace

void free_jacobian(double *jp, const double *dparams, const Problem &p)
{
    const size_t m = p.free.size();
    for (size_t k = 0; k < m; k++) {
        int c = p.free[k];
        jp[k] = dparams[c];
        jp[m + k] = dparams[p.n_params + c];
        if (c == 0 && p.equal_aspect) { // fy tied to fx
            jp[k] += dparams[1];
            jp[m + k] += dparams[p.n_params + 1];
        }
    }
}

bool add_free(rigcal_camera_t &out, const rigcal_camera_t &cam, const Problem &p,
              const double *delta)
{
    double prm[kMaxP];
    size_t cnt = 0;
    rigcal_camera_get_params(prm, kMaxP, &cnt, &cam);
    for (size_t k = 0; k < p.free.size(); k++)
        prm[p.free[k]] += delta[k];
    if (p.equal_aspect)
        prm[1] = prm[0];
    out = cam;
    return rigcal_camera_set_params(&out, prm, cnt) == RIGCAL_STATUS_OK;
}

double outlier_threshold(std::vector<double> norms, double sigmas, double min_px)
{
    if (norms.empty())
        return min_px;
    std::nth_element(norms.begin(), norms.begin() + (long)(norms.size() / 2), norms.end());
    return std::max(sigmas * norms[norms.size() / 2] / 1.1774, min_px);
}

double loss_rho(const Problem &p, double r2)
{
    double c = p.loss_scale;
    switch (p.loss) {
    case RIGCAL_CALIB_LOSS_HUBER: {
        double r = std::sqrt(r2);
        return r <= c ? r2 : 2 * c * r - c * c;
    }
    case RIGCAL_CALIB_LOSS_CAUCHY:
        return c * c * std::log1p(r2 / (c * c));
    default:
        return r2;
    }
}

double loss_weight(const Problem &p, double r2)
{
    double c = p.loss_scale;
    switch (p.loss) {
    case RIGCAL_CALIB_LOSS_HUBER: {
        double r = std::sqrt(r2);
        return r <= c ? 1.0 : c / r;
    }
    case RIGCAL_CALIB_LOSS_CAUCHY:
        return 1.0 / (1.0 + r2 / (c * c));
    default:
        return 1.0;
    }
}

double loss_dpsi_trace(const Problem &p, double r2)
{
    double c = p.loss_scale;
    switch (p.loss) {
    case RIGCAL_CALIB_LOSS_HUBER: {
        double r = std::sqrt(r2);
        return r <= c ? 2.0 : c / r;
    }
    case RIGCAL_CALIB_LOSS_CAUCHY: {
        // psi = w r, w = 1 / (1 + r^2/c^2): d psi / d r = w I - 2 w^2 r r^T / c^2, whose trace
        // 2 w - 2 w^2 r^2 / c^2 is 2 w^2 (as w r^2 / c^2 = 1 - w).
        double w = 1.0 / (1.0 + r2 / (c * c));
        return 2 * w * w;
    }
    default:
        return 2.0;
    }
}

void Normal::reset(Eigen::Index core, size_t blocks)
{
    u.setZero(core, core);
    gi.setZero(core);
    w.assign(blocks, MatX6::Zero(core, 6));
    v.assign(blocks, Mat6::Zero());
    gp.assign(blocks, Vec6::Zero());
    cost = ssr = psi2 = dpsi = dpsi2 = 0;
    n_points = 0;
}

rigcal_status_t lm_blocks(BlockProblem &bp, LmReport &report, int max_iterations)
{
    Normal ne;
    if (!bp.build(ne, true))
        return RIGCAL_STATUS_DEGENERATE;
    double cost = ne.cost;
    double lambda = 1e-4;
    Eigen::VectorXd di;
    std::vector<Vec6> dp;
    report.converged = false;
    int it = 0;
    for (; it < max_iterations; it++) {
        double maxdiag = 0;
        for (Eigen::Index k = 0; k < ne.u.rows(); k++)
            maxdiag = std::fmax(maxdiag, ne.u(k, k));
        for (const Mat6 &v : ne.v)
            for (int k = 0; k < 6; k++)
                maxdiag = std::fmax(maxdiag, v(k, k));
        double floor = 1e-12 * maxdiag;
        bool accepted = false;
        double rel = 0;
        while (lambda < 1e16) {
            if (solve_step(di, dp, ne, lambda, floor)) {
                double c2 = bp.try_step(di, dp);
                if (c2 <= cost) {
                    rel = cost > 0 ? (cost - c2) / cost : 0;
                    bp.accept();
                    cost = c2;
                    lambda = std::fmax(lambda / 5, 1e-12);
                    accepted = true;
                    break;
                }
            }
            lambda *= 4;
        }
        if (!accepted) { // no step lowers the cost: a minimum to working precision
            report.converged = true;
            break;
        }
        if (!bp.build(ne, true))
            return RIGCAL_STATUS_DEGENERATE;
        cost = ne.cost;
        if (rel < 1e-12 || cost == 0) {
            report.converged = true;
            it++;
            break;
        }
    }
    report.iterations = it;
    report.cost = cost;
    if (!report.converged)
        return RIGCAL_STATUS_NOCONVERGE;
    return RIGCAL_STATUS_OK;
}

namespace
{

// The single-camera fit as a block problem: core = the free intrinsics, blocks = view poses.
class MonoProblem final : public BlockProblem
{
  public:
    MonoProblem(State &s, const Problem &p) : s_(s), p_(p)
    {
        cand_.rt.resize(s.rt.size());
    }
    bool build(Normal &ne, bool robust) const override
    {
        return rigcal_calib::build(ne, s_, p_, robust);
    }
    double try_step(const Eigen::VectorXd &core, const std::vector<Vec6> &blocks) override
    {
        if (!apply_step(cand_, s_, p_, core, blocks))
            return std::numeric_limits<double>::infinity();
        return evaluate(cand_, p_);
    }
    void accept() override
    {
        s_ = cand_;
    }

  private:
    State &s_;
    const Problem &p_;
    State cand_;
};

} // namespace

rigcal_status_t lm_solve(State &s, LmReport &report, const Problem &p, int max_iterations)
{
    MonoProblem mp(s, p);
    return lm_blocks(mp, report, max_iterations);
}

namespace
{

struct NloptCtx {
    const Problem *p;
    State base, cur;
    Eigen::VectorXd scale; // variable k = (value - start) * scale(k)
    Normal ne;
    int evaluations = 0;
};

// The state at the scaled variables x.
bool state_from_x(State &out, const NloptCtx &c, const double *x)
{
    const size_t m = c.p->free.size();
    Eigen::VectorXd di((Eigen::Index)m);
    std::vector<Vec6> dp(c.p->n_views);
    for (size_t k = 0; k < m; k++)
        di((Eigen::Index)k) = x[k] / c.scale((Eigen::Index)k);
    for (size_t j = 0; j < c.p->n_views; j++)
        for (int k = 0; k < 6; k++) {
            size_t i = m + 6 * j + (size_t)k;
            dp[j](k) = x[i] / c.scale((Eigen::Index)i);
        }
    return apply_step(out, c.base, *c.p, di, dp);
}

double nlopt_objective(unsigned n, const double *x, double *grad, void *data)
{
    (void)n;
    NloptCtx &c = *static_cast<NloptCtx *>(data);
    c.evaluations++;
    const double bad = std::numeric_limits<double>::max();
    try {
        if (!state_from_x(c.cur, c, x))
            return bad;
        if (!grad)
            return evaluate(c.cur, *c.p);
        if (!build(c.ne, c.cur, *c.p, true))
            return bad;
        const size_t m = c.p->free.size();
        // d(sum rho)/d theta = 2 J^T W r with the IRLS weights (the robust loss's derivative).
        for (size_t k = 0; k < m; k++)
            grad[k] = 2 * c.ne.gi((Eigen::Index)k) / c.scale((Eigen::Index)k);
        for (size_t j = 0; j < c.p->n_views; j++)
            for (int k = 0; k < 6; k++) {
                size_t i = m + 6 * j + (size_t)k;
                grad[i] = 2 * c.ne.gp[j](k) / c.scale((Eigen::Index)i);
            }
        return c.ne.cost;
    } catch (...) {
        return bad;
    }
}

} // namespace

rigcal_status_t nlopt_local_solve(State &s, LmReport &report, const Problem &p, int algorithm,
                                  int max_evaluations)
{
    NloptCtx c;
    c.p = &p;
    c.base = c.cur = s;
    if (!build(c.ne, s, p, true))
        return RIGCAL_STATUS_DEGENERATE;
    const size_t m = p.free.size(), n = m + 6 * p.n_views;
    c.scale.resize((Eigen::Index)n);
    for (size_t k = 0; k < m; k++)
        c.scale((Eigen::Index)k) =
            std::sqrt(std::fmax(c.ne.u((Eigen::Index)k, (Eigen::Index)k), 1e-300));
    for (size_t j = 0; j < p.n_views; j++)
        for (int k = 0; k < 6; k++)
            c.scale((Eigen::Index)(m + 6 * j + (size_t)k)) =
                std::sqrt(std::fmax(c.ne.v[j](k, k), 1e-300));
    nlopt_opt o = nlopt_create((nlopt_algorithm)algorithm, (unsigned)n);
    if (!o)
        return RIGCAL_STATUS_NOMEM;
    nlopt_set_min_objective(o, nlopt_objective, &c);
    nlopt_set_maxeval(o, max_evaluations);
    nlopt_set_ftol_rel(o, 1e-14);
    std::vector<double> x(n, 0.0);
    double f = 0;
    nlopt_result r = nlopt_optimize(o, x.data(), &f);
    nlopt_destroy(o);
    report.iterations = c.evaluations;
    report.cost = f;
    report.converged = r > 0 || r == NLOPT_ROUNDOFF_LIMITED;
    if (!state_from_x(s, c, x.data()))
        return RIGCAL_STATUS_NOCONVERGE;
    return report.converged ? RIGCAL_STATUS_OK : RIGCAL_STATUS_NOCONVERGE;
}

namespace
{

// Smallest eigenvalue of a Jacobi-scaled symmetric block relative to its largest, and the index
// of the eigenvector's largest component (the parameter most involved). A zero diagonal entry
// (a parameter nothing depends on) gives 0 at that index.
template <typename M> double relative_eigen(const M &a, int &worst)
{
    const Eigen::Index n = a.rows();
    Eigen::VectorXd d(n);
    for (Eigen::Index i = 0; i < n; i++) {
        if (!(a(i, i) > 0)) {
            worst = (int)i;
            return 0;
        }
        d(i) = 1.0 / std::sqrt(a(i, i));
    }
    Eigen::MatrixXd sc = d.asDiagonal() * Eigen::MatrixXd(a) * d.asDiagonal();
    Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> es(sc);
    if (es.info() != Eigen::Success) {
        worst = 0;
        return 0;
    }
    Eigen::VectorXd ev = es.eigenvalues();
    Eigen::Index k;
    es.eigenvectors().col(0).cwiseAbs().maxCoeff(&k);
    worst = (int)k;
    return ev(n - 1) > 0 ? ev(0) / ev(n - 1) : 0;
}

} // namespace

double huber_sigma2(const Normal &ne, double dof)
{
    // Per point, both coordinates share t = tr(d psi / d r) / 2: mean and variance of psi' over
    // the n coordinates are those over the points.
    const double n = 2.0 * (double)ne.n_points;
    if (!(dof > 0) || ne.n_points == 0)
        return 0;
    const double mean = ne.dpsi / (double)ne.n_points;
    if (!(mean > 0))
        return 0;
    const double var = std::fmax(ne.dpsi2 / (double)ne.n_points - mean * mean, 0.0);
    const double k = 1 + (n - dof) / n * var / (mean * mean);
    return k * k * (ne.psi2 / dof) / (mean * mean);
}

rigcal_status_t block_covariance(BlockCovariance &c, const Normal &ne, double dof, double sigma2)
{
    const Eigen::Index m = ne.u.rows();
    const size_t nb = ne.v.size();
    c.undetermined_core = c.undetermined_block = -1;
    if (!(dof > 0))
        return RIGCAL_STATUS_DEGENERATE;
    c.sigma2 = sigma2 >= 0 ? sigma2 : huber_sigma2(ne, dof);
    const double tol = 1e-12;
    std::vector<Mat6> vinv(nb);
    Eigen::MatrixXd sch = ne.u;
    for (size_t j = 0; j < nb; j++) {
        int worst;
        if (relative_eigen(ne.v[j], worst) < tol) {
            c.undetermined_block = (int)j;
            return RIGCAL_STATUS_DEGENERATE;
        }
        vinv[j] = ne.v[j].inverse();
        if (m > 0)
            sch.noalias() -= ne.w[j] * vinv[j] * ne.w[j].transpose();
    }
    // The inverse of the Schur complement is the core block of (J^T J)^-1.
    Eigen::MatrixXd sinv;
    if (m > 0) {
        sch = 0.5 * (sch + sch.transpose());
        int worst;
        if (relative_eigen(sch, worst) < tol) {
            c.undetermined_core = worst;
            return RIGCAL_STATUS_DEGENERATE;
        }
        sinv = sch.inverse();
        c.core = c.sigma2 * sinv;
    } else {
        c.core.resize(0, 0);
    }
    c.block.resize(nb);
    for (size_t j = 0; j < nb; j++) {
        Mat6 cov = vinv[j];
        if (m > 0) {
            MatX6 wv = ne.w[j] * vinv[j];
            cov.noalias() += wv.transpose() * sinv * wv;
        }
        c.block[j] = c.sigma2 * cov;
    }
    return RIGCAL_STATUS_OK;
}

rigcal_status_t covariance(Covariance &c, const State &s, const Problem &p, double sigma2)
{
    Normal ne;
    c.undetermined = c.undetermined_view = -1;
    if (!build(ne, s, p, false))
        return RIGCAL_STATUS_DEGENERATE;
    const double dof = 2.0 * (double)ne.n_points - (double)p.free.size() - 6.0 * (double)p.n_views;
    BlockCovariance bc;
    rigcal_status_t st = block_covariance(bc, ne, dof, sigma2);
    c.sigma2 = bc.sigma2;
    c.undetermined_view = bc.undetermined_block;
    if (bc.undetermined_core >= 0)
        c.undetermined = p.free[(size_t)bc.undetermined_core];
    if (st != RIGCAL_STATUS_OK)
        return st;
    c.intrinsics = bc.core;
    c.pose = bc.block;
    return RIGCAL_STATUS_OK;
}

} // namespace rigcal_calib
