// SPDX-License-Identifier: MIT
// Private pieces shared by the stereo sources: pose helpers, common points, the joint problem.
#ifndef RIGCAL_STEREO_INTERNAL_HPP
#define RIGCAL_STEREO_INTERNAL_HPP

#include "rigcal/stereo.h"

#include "calib_internal.hpp"

#include <utility>
#include <vector>

namespace rigcal_stereo
{

using rigcal_calib::Mat3;
using rigcal_calib::Pose;

Mat3 rotation(const double rvec[3]);

// The angle of R_a R_b^T, degrees.
double rotation_angle_deg(const double rvec_a[3], const double rvec_b[3]);

// Index pairs (left point, right point) of the ids both sides of a pair identified, in the
// left side's order. False when a side lists an id twice (`dup_side` 0 left, 1 right;
// `dup_id` the id).
bool common_points(std::vector<std::pair<size_t, size_t>> &out, const rigcal_stereo_pair_t &pair,
                   int &dup_side, int32_t &dup_id);

// ---- The joint problem -----------------------------------------------------------------------
// Core parameters: the left camera's free intrinsics, the right camera's, then rt_right_left;
// blocks: each pair's rt_left_target. Left points are projected through the left camera at
// rt_left_target, right points through the right camera at rt_right_left * rt_left_target.
struct JointData {
    std::vector<const rigcal_stereo_pair_t *> pairs; // the pairs in the fit
    std::vector<std::vector<uint8_t>> active[2];     // per side, per pair, per point: 1 = used
    rigcal_calib::Problem side[2]; // per camera: free intrinsics, equal aspect, loss
};

struct JointState {
    rigcal_camera_t cam[2];
    Pose rt_right_left;
    std::vector<Pose> rt_left_target;
};

// One point's residual (projection - detection, px); false when it cannot be projected.
bool joint_residual(double r[2], const JointState &s, size_t pair, int side,
                    const rigcal_calib_point_t &pt);

// LM on the joint problem (rigcal_calib::lm_blocks). Returns as lm_blocks.
rigcal_status_t joint_solve(JointState &s, rigcal_calib::LmReport &report, const JointData &d,
                            int max_iterations);

// The covariance at the solution (plain least squares over the active points). Returns as
// rigcal_calib::block_covariance.
rigcal_status_t joint_covariance(rigcal_calib::BlockCovariance &c, const JointState &s,
                                 const JointData &d);

// The global stage over rt_right_left alone: both cameras and every rt_left_target held, an
// NLopt search (`algorithm`, `max_evaluations`, `seed` as in rigcal_calib_params_t) of the
// robust cost of the right points in a box of +-`rot_bound` rad about each rotation-vector
// component and +-`t_bound` mm about each translation component of `rt`, started at `rt`. `rt`
// receives the best point. `evaluations` receives the count. OK, NOCONVERGE, NOMEM.
rigcal_status_t joint_global(Pose &rt, int &evaluations, const JointState &s, const JointData &d,
                             rigcal_calib_global_t algorithm, int max_evaluations, uint64_t seed,
                             double rot_bound, double t_bound);

// The robust cost of the right points alone at `s` (infinity where one cannot be projected).
double right_cost(const JointState &s, const JointData &d);

} // namespace rigcal_stereo

#endif
