// SPDX-License-Identifier: MIT
// The joint stereo fit: both cameras' intrinsics, the relative pose and every pair's target pose.
#include "rigcal/stereo.h"

#include "stereo_internal.hpp"

#include <nlopt.h>

#include <algorithm>
#include <cmath>
#include <limits>

using namespace rigcal_calib;

namespace rigcal_stereo
{

namespace
{

constexpr int kMaxP = RIGCAL_CAMERA_MAX_PARAMS;

const rigcal_calib_view_t &side_view(const rigcal_stereo_pair_t &p, int side)
{
    return side == 0 ? p.left : p.right;
}

// Normal equations of the joint problem (core: free left | free right | rt_right_left).
bool build_joint(Normal &ne, const JointState &s, const JointData &d, bool robust)
{
    const Eigen::Index ml = (Eigen::Index)d.side[0].free.size();
    const Eigen::Index mr = (Eigen::Index)d.side[1].free.size();
    const Eigen::Index m = ml + mr + 6;
    const size_t nb = d.pairs.size();
    ne.reset(m, nb);
    double dparams[2 * kMaxP], drt[12], dpt[6], dxl[18], uv[2], xl[3];
    RowJ jp(2, kMaxP);
    Eigen::Matrix<double, 2, Eigen::Dynamic> jc(2, m);
    Eigen::Matrix<double, 2, 6> jb;
    for (size_t j = 0; j < nb; j++) {
        for (int side = 0; side < 2; side++) {
            const rigcal_calib_view_t &view = side_view(*d.pairs[j], side);
            const Problem &sp = d.side[side];
            const Eigen::Index msd = (Eigen::Index)sp.free.size();
            jp.resize(2, msd);
            for (size_t i = 0; i < view.n_points; i++) {
                if (!d.active[side][j][i])
                    continue;
                const rigcal_calib_point_t &pt = view.points[i];
                double x[3] = {pt.target[0], pt.target[1], 0};
                jc.setZero();
                if (side == 0) {
                    if (rigcal_camera_project_pose(uv, drt, nullptr, dparams, &s.cam[0],
                                                   s.rt_left_target[j].data(),
                                                   x) != RIGCAL_STATUS_OK)
                        return false;
                    jb = Eigen::Map<const Eigen::Matrix<double, 2, 6, Eigen::RowMajor>>(drt);
                } else {
                    // Right point: X_l = R_l X + t_l, uv = project(R X_l + t): the chain rule
                    // through X_l gives the target pose's derivative.
                    rigcal_pose_transform(xl, dxl, nullptr, s.rt_left_target[j].data(), x);
                    if (rigcal_camera_project_pose(uv, drt, dpt, dparams, &s.cam[1],
                                                   s.rt_right_left.data(), xl) != RIGCAL_STATUS_OK)
                        return false;
                    jc.block<2, 6>(0, ml + mr) =
                        Eigen::Map<const Eigen::Matrix<double, 2, 6, Eigen::RowMajor>>(drt);
                    jb = Eigen::Map<const Eigen::Matrix<double, 2, 3, Eigen::RowMajor>>(dpt) *
                         Eigen::Map<const Eigen::Matrix<double, 3, 6, Eigen::RowMajor>>(dxl);
                }
                free_jacobian(jp.data(), dparams, sp);
                jc.block(0, side == 0 ? 0 : ml, 2, msd) = jp;
                Eigen::Vector2d r(uv[0] - pt.uv[0], uv[1] - pt.uv[1]);
                double r2 = r.squaredNorm();
                double wgt = robust ? loss_weight(sp, r2) : 1.0;
                ne.cost += robust ? loss_rho(sp, r2) : r2;
                ne.ssr += r2;
                ne.n_points++;
                accumulate(ne, j, jc, jb, r, wgt);
            }
        }
    }
    return std::isfinite(ne.cost);
}

// Robust cost of the chosen sides (bit 0 left, bit 1 right); infinity when a point cannot be
// projected.
double cost_of(const JointState &s, const JointData &d, int sides)
{
    double c = 0, r[2];
    for (size_t j = 0; j < d.pairs.size(); j++)
        for (int side = 0; side < 2; side++) {
            if (!(sides & (1 << side)))
                continue;
            const rigcal_calib_view_t &view = side_view(*d.pairs[j], side);
            for (size_t i = 0; i < view.n_points; i++) {
                if (!d.active[side][j][i])
                    continue;
                if (!joint_residual(r, s, j, side, view.points[i]))
                    return std::numeric_limits<double>::infinity();
                c += loss_rho(d.side[side], r[0] * r[0] + r[1] * r[1]);
            }
        }
    return std::isfinite(c) ? c : std::numeric_limits<double>::infinity();
}

class JointProblem final : public BlockProblem
{
  public:
    JointProblem(JointState &s, const JointData &d) : s_(s), d_(d), cand_(s) {}
    bool build(Normal &ne, bool robust) const override
    {
        return build_joint(ne, s_, d_, robust);
    }
    double try_step(const Eigen::VectorXd &core, const std::vector<Vec6> &blocks) override
    {
        const size_t ml = d_.side[0].free.size(), mr = d_.side[1].free.size();
        if (!add_free(cand_.cam[0], s_.cam[0], d_.side[0], core.data()) ||
            !add_free(cand_.cam[1], s_.cam[1], d_.side[1], core.data() + ml))
            return std::numeric_limits<double>::infinity();
        for (int k = 0; k < 6; k++)
            cand_.rt_right_left[(size_t)k] =
                s_.rt_right_left[(size_t)k] + core((Eigen::Index)(ml + mr) + k);
        for (size_t j = 0; j < s_.rt_left_target.size(); j++)
            for (int k = 0; k < 6; k++)
                cand_.rt_left_target[j][(size_t)k] = s_.rt_left_target[j][(size_t)k] + blocks[j](k);
        return cost_of(cand_, d_, 3);
    }
    void accept() override
    {
        s_ = cand_;
    }

  private:
    JointState &s_;
    const JointData &d_;
    JointState cand_;
};

struct GlobalCtx {
    const JointData *d;
    JointState s;
    int evaluations = 0;
};

double global_objective(unsigned n, const double *x, double *grad, void *data)
{
    (void)n;
    (void)grad;
    GlobalCtx &c = *static_cast<GlobalCtx *>(data);
    c.evaluations++;
    for (size_t k = 0; k < 6; k++)
        c.s.rt_right_left[k] = x[k];
    double v = cost_of(c.s, *c.d, 2);
    return std::isfinite(v) ? v : std::numeric_limits<double>::max();
}

} // namespace

bool joint_residual(double r[2], const JointState &s, size_t pair, int side,
                    const rigcal_calib_point_t &pt)
{
    double x[3] = {pt.target[0], pt.target[1], 0}, uv[2];
    rigcal_status_t st;
    if (side == 0) {
        st = rigcal_camera_project_pose(uv, nullptr, nullptr, nullptr, &s.cam[0],
                                        s.rt_left_target[pair].data(), x);
    } else {
        double xl[3];
        rigcal_pose_transform(xl, nullptr, nullptr, s.rt_left_target[pair].data(), x);
        st = rigcal_camera_project_pose(uv, nullptr, nullptr, nullptr, &s.cam[1],
                                        s.rt_right_left.data(), xl);
    }
    if (st != RIGCAL_STATUS_OK)
        return false;
    r[0] = uv[0] - pt.uv[0];
    r[1] = uv[1] - pt.uv[1];
    return true;
}

rigcal_status_t joint_solve(JointState &s, LmReport &report, const JointData &d, int max_iterations)
{
    JointProblem jp(s, d);
    return lm_blocks(jp, report, max_iterations);
}

rigcal_status_t joint_covariance(BlockCovariance &c, const JointState &s, const JointData &d)
{
    Normal ne;
    if (!build_joint(ne, s, d, false))
        return RIGCAL_STATUS_DEGENERATE;
    const double dof =
        2.0 * (double)ne.n_points - (double)ne.u.rows() - 6.0 * (double)d.pairs.size();
    return block_covariance(c, ne, dof);
}

double right_cost(const JointState &s, const JointData &d)
{
    return cost_of(s, d, 2);
}

rigcal_status_t joint_global(Pose &rt, int &evaluations, const JointState &s, const JointData &d,
                             rigcal_calib_global_t algorithm, int max_evaluations, uint64_t seed,
                             double rot_bound, double t_bound)
{
    GlobalCtx c;
    c.d = &d;
    c.s = s;
    std::vector<double> lo(6), hi(6), x(rt.begin(), rt.end());
    for (size_t k = 0; k < 6; k++) {
        double b = k < 3 ? rot_bound : t_bound;
        lo[k] = x[k] - b;
        hi[k] = x[k] + b;
    }
    NloptGuard opt, local;
    opt.o = nlopt_create(nlopt_global_algorithm(algorithm), 6);
    if (!opt.o)
        return RIGCAL_STATUS_NOMEM;
    nlopt_srand((unsigned long)seed);
    nlopt_set_lower_bounds(opt.o, lo.data());
    nlopt_set_upper_bounds(opt.o, hi.data());
    nlopt_set_min_objective(opt.o, global_objective, &c);
    nlopt_set_maxeval(opt.o, max_evaluations);
    nlopt_set_xtol_rel(opt.o, 1e-9);
    if (algorithm == RIGCAL_CALIB_GLOBAL_MLSL_LDS) {
        local.o = nlopt_create(NLOPT_LN_BOBYQA, 6);
        if (!local.o)
            return RIGCAL_STATUS_NOMEM;
        nlopt_set_xtol_rel(local.o, 1e-6);
        nlopt_set_maxeval(local.o, 100);
        nlopt_set_local_optimizer(opt.o, local.o);
    }
    double fmin = 0;
    nlopt_result r = nlopt_optimize(opt.o, x.data(), &fmin);
    evaluations = c.evaluations;
    if (r < 0 && r != NLOPT_ROUNDOFF_LIMITED)
        return r == NLOPT_OUT_OF_MEMORY ? RIGCAL_STATUS_NOMEM : RIGCAL_STATUS_NOCONVERGE;
    std::copy(x.begin(), x.end(), rt.begin());
    return RIGCAL_STATUS_OK;
}

} // namespace rigcal_stereo
