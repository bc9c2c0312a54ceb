// SPDX-License-Identifier: MIT
// rigcal_stereo_calibrate: input checks, each camera, the two initial estimates, pair rejection,
// the joint global-then-local fit, covariance and results.
#include "rigcal/stereo.h"

#include "stereo_internal.hpp"

#include <algorithm>
#include <cmath>
#include <cstdarg>
#include <cstdio>
#include <cstring>
#include <new>

/* The joint global stage (params->global), measured with tests/bench/bench_stereo.c (thread CPU
 * time of rigcal_stereo_calibrate, two runs, machine under load 20+): (a) 20 pairs, moderate
 * lens, round 2 detections: NONE 58-67 ms, CRS2 (400 evaluations) 116-130 ms; (b) 7 pairs, wide
 * angle: NONE 11-13 ms, CRS2 20-21 ms. Both reach the same solution to every printed digit
 * (rotation error 0.00175 / 0.00336 deg, translation error 0.0098 / 0.0145 mm, same RMS), and
 * test_stereo checks that they reach the same optimum on synthetic data. The two initial
 * estimates agree within 0.002 deg and 0.06 mm on these sets, well inside the local fit's basin,
 * so the stage only costs time here; it stays available for starts that are not (default
 * NONE). */

using namespace rigcal_stereo;
using rigcal_calib::BlockCovariance;
using rigcal_calib::LmReport;

namespace
{

const char *const kSide[2] = {"left", "right"};

rigcal_status_t fail(rigcal_stereo_result_t *res, const rigcal_log_t *log, rigcal_status_t st,
                     const char *fmt, ...) __attribute__((format(printf, 4, 5)));

rigcal_status_t fail(rigcal_stereo_result_t *res, const rigcal_log_t *log, rigcal_status_t st,
                     const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    st = rigcal_calib::vfail(res->message, sizeof res->message, log, "stereo", st, fmt, ap);
    va_end(ap);
    return st;
}

bool finite2(const double *v)
{
    return std::isfinite(v[0]) && std::isfinite(v[1]);
}

// The free intrinsics of a camera under calibration parameters, as the mono fit has them.
rigcal_calib::Problem side_problem(const rigcal_calib_params_t &p, rigcal_model_t model,
                                   bool fixed_all)
{
    rigcal_calib::Problem sp;
    sp.n_params = rigcal_model_param_count(model);
    uint32_t fixed = p.fixed & ((1u << sp.n_params) - 1);
    sp.equal_aspect = p.equal_aspect != 0;
    if (!fixed_all)
        for (int k = 0; k < sp.n_params; k++)
            if (!(fixed & (1u << k)) && !(k == 1 && sp.equal_aspect))
                sp.free.push_back(k);
    sp.loss = p.loss;
    sp.loss_scale = p.loss_scale_px;
    return sp;
}

// F = K_r^-T [t]x R K_l^-1 (H&Z 2003, eq. 9.7 with the cameras' pinhole parts).
Mat3 fundamental(const rigcal_camera_t &l, const rigcal_camera_t &r, const Pose &rt)
{
    Mat3 rot = rotation(rt.data()), tx;
    tx << 0, -rt[5], rt[4], rt[5], 0, -rt[3], -rt[4], rt[3], 0;
    return rigcal_calib::camera_matrix(r).inverse().transpose() * tx * rot *
           rigcal_calib::camera_matrix(l).inverse();
}

// Squared distances (px^2) of right points to the epipolar lines of their left partners, both
// undistorted into pinhole pixels; appended to `d2`.
void epipolar_d2(std::vector<double> &d2, const rigcal_stereo_pair_t &pair,
                 const std::vector<std::pair<size_t, size_t>> &common, const rigcal_camera_t &cl,
                 const rigcal_camera_t &cr, const Mat3 &f)
{
    for (const auto &c : common) {
        double nl[2], nr[2], pl[2], pr[2];
        if (rigcal_camera_unproject(nl, nullptr, &cl, pair.left.points[c.first].uv) !=
                RIGCAL_STATUS_OK ||
            rigcal_camera_unproject(nr, nullptr, &cr, pair.right.points[c.second].uv) !=
                RIGCAL_STATUS_OK)
            continue;
        rigcal_camera_pinhole(pl, &cl, nl);
        rigcal_camera_pinhole(pr, &cr, nr);
        Eigen::Vector3d line = f * Eigen::Vector3d(pl[0], pl[1], 1);
        double n2 = line(0) * line(0) + line(1) * line(1);
        if (!(n2 > 0))
            continue;
        double e = line(0) * pr[0] + line(1) * pr[1] + line(2);
        d2.push_back(e * e / n2);
    }
}

struct PairInfo {
    std::vector<std::pair<size_t, size_t>> common;
    double rt_l[6], rt_r[6], rt_rl[6];
    bool pose_ok = false;
    bool used = false;
    char reason[96] = "";
};

// The name of core index k of the joint problem.
void core_name(char *out, size_t cap, int k, const JointData &d)
{
    const int ml = (int)d.side[0].free.size(), mr = (int)d.side[1].free.size();
    if (k < ml)
        std::snprintf(out, cap, "left %s", rigcal_calib_param_name(d.side[0].free[(size_t)k]));
    else if (k < ml + mr)
        std::snprintf(out, cap, "right %s",
                      rigcal_calib_param_name(d.side[1].free[(size_t)(k - ml)]));
    else
        std::snprintf(out, cap, "%s of the relative pose",
                      k - ml - mr < 3 ? "the rotation" : "the translation");
}

rigcal_status_t calibrate(rigcal_stereo_result_t *res, rigcal_stereo_pair_result_t *pairs_out,
                          const rigcal_stereo_params_t &prm, const rigcal_stereo_pair_t *pairs,
                          size_t n_pairs)
{
    const rigcal_log_t *log = &prm.log;
    const double t0 = rigcal_calib::monotonic_ms();
    // ---- input checks ------------------------------------------------------------------------
    if (!(prm.pair_rejection_deg > 0) || !(prm.min_baseline_mm >= 0) ||
        !std::isfinite(prm.min_baseline_mm) || prm.max_iterations < 1 ||
        prm.global < RIGCAL_CALIB_GLOBAL_NONE || prm.global > RIGCAL_CALIB_GLOBAL_MLSL_LDS ||
        prm.global_max_evaluations < 1)
        return fail(res, log, RIGCAL_STATUS_INVAL, "invalid stereo parameters");
    if (n_pairs == 0 || !pairs)
        return fail(res, log, RIGCAL_STATUS_INVAL, "no pairs");
    const rigcal_camera_t *given[2] = {prm.left_camera, prm.right_camera};
    const rigcal_calib_params_t *cp[2] = {&prm.left, &prm.right};
    int32_t size[2][2];
    for (int s = 0; s < 2; s++) {
        const rigcal_calib_view_t &v0 = s == 0 ? pairs[0].left : pairs[0].right;
        size[s][0] = v0.width;
        size[s][1] = v0.height;
    }
    std::vector<PairInfo> info(n_pairs);
    for (size_t k = 0; k < n_pairs; k++) {
        for (int s = 0; s < 2; s++) {
            const rigcal_calib_view_t &v = s == 0 ? pairs[k].left : pairs[k].right;
            if (v.width <= 0 || v.height <= 0)
                return fail(res, log, RIGCAL_STATUS_INVAL,
                            "pair %zu: %s image size %dx%d is invalid", k, kSide[s], (int)v.width,
                            (int)v.height);
            if (v.width != size[s][0] || v.height != size[s][1])
                return fail(res, log, RIGCAL_STATUS_INVAL,
                            "pair %zu: the %s image is %dx%d but pair 0's is %dx%d: one camera's "
                            "images must have one size",
                            k, kSide[s], (int)v.width, (int)v.height, (int)size[s][0],
                            (int)size[s][1]);
            if (v.n_points > 0 && !v.points)
                return fail(res, log, RIGCAL_STATUS_INVAL, "pair %zu: NULL %s points", k, kSide[s]);
            for (size_t i = 0; i < v.n_points; i++)
                if (!finite2(v.points[i].target) || !finite2(v.points[i].uv))
                    return fail(res, log, RIGCAL_STATUS_INVAL,
                                "pair %zu, %s point %zu (id %d): non-finite coordinates (NaN "
                                "detection?)",
                                k, kSide[s], i, (int)v.points[i].id);
        }
    }
    if (size[0][0] != size[1][0] || size[0][1] != size[1][1])
        return fail(res, log, RIGCAL_STATUS_INVAL,
                    "the left camera's images are %dx%d, the right camera's %dx%d: a rig needs two "
                    "cameras of one resolution",
                    (int)size[0][0], (int)size[0][1], (int)size[1][0], (int)size[1][1]);
    for (int s = 0; s < 2; s++)
        if (given[s]) {
            if (rigcal_camera_check(given[s]) != RIGCAL_STATUS_OK)
                return fail(res, log, RIGCAL_STATUS_INVAL, "the given %s camera is invalid",
                            kSide[s]);
            if (given[s]->width != size[s][0] || given[s]->height != size[s][1])
                return fail(res, log, RIGCAL_STATUS_INVAL,
                            "the given %s camera is %dx%d but its images are %dx%d", kSide[s],
                            (int)given[s]->width, (int)given[s]->height, (int)size[s][0],
                            (int)size[s][1]);
        }
    const bool known = given[0] && given[1];
    if (n_pairs < (known ? 1u : 3u))
        return fail(res, log, RIGCAL_STATUS_DEGENERATE,
                    "%zu pairs: calibrating a rig needs at least %d%s", n_pairs, known ? 1 : 3,
                    known ? "" : " when the cameras' intrinsics are not given");
    for (size_t k = 0; k < n_pairs; k++) {
        int ds = 0;
        int32_t did = 0;
        if (!common_points(info[k].common, pairs[k], ds, did))
            return fail(res, log, RIGCAL_STATUS_INVAL, "pair %zu: the %s view lists id %d twice", k,
                        kSide[ds], (int)did);
        if (pairs[k].left.n_points == 0 || pairs[k].right.n_points == 0)
            return fail(res, log, RIGCAL_STATUS_DEGENERATE,
                        "pair %zu: the target was found in the %s camera only", k,
                        pairs[k].left.n_points ? "left" : "right");
        if (info[k].common.size() < 4)
            return fail(res, log, RIGCAL_STATUS_DEGENERATE,
                        "pair %zu: its two views share %zu circle ids (%zu left, %zu right); a "
                        "pair needs at least 4 in common: do the target ids disagree?",
                        k, info[k].common.size(), pairs[k].left.n_points, pairs[k].right.n_points);
        for (const auto &c : info[k].common) {
            const rigcal_calib_point_t &a = pairs[k].left.points[c.first];
            const rigcal_calib_point_t &b = pairs[k].right.points[c.second];
            if (std::hypot(a.target[0] - b.target[0], a.target[1] - b.target[1]) > 1e-9)
                return fail(res, log, RIGCAL_STATUS_INVAL,
                            "pair %zu: id %d is at (%g, %g) mm on the target in the left view but "
                            "(%g, %g) in the right: the two sides' target ids disagree",
                            k, (int)a.id, a.target[0], a.target[1], b.target[0], b.target[1]);
        }
    }

    // ---- each camera -------------------------------------------------------------------------
    rigcal_camera_t cam[2];
    rigcal_calib::Problem sides[2];
    for (int s = 0; s < 2; s++) {
        if (given[s]) {
            cam[s] = *given[s];
        } else {
            std::vector<rigcal_calib_view_t> views(n_pairs);
            for (size_t k = 0; k < n_pairs; k++)
                views[k] = s == 0 ? pairs[k].left : pairs[k].right;
            rigcal_calib_result_t cr;
            rigcal_status_t st =
                rigcal_calibrate(&cr, nullptr, nullptr, 0, nullptr, cp[s], views.data(), n_pairs);
            if (st != RIGCAL_STATUS_OK)
                return fail(res, log, st, "%s camera: %s", kSide[s], cr.message);
            cam[s] = cr.camera;
            rigcal_log(log, RIGCAL_LOG_INFO, "stereo: %s camera rms %.4f px", kSide[s], cr.rms_px);
        }
        sides[s] = side_problem(*cp[s], cam[s].model, given[s] && prm.fix_intrinsics);
    }

    // ---- per-pair poses and the estimate from them ---------------------------------------------
    std::vector<double> pl, pr;
    std::vector<size_t> posed;
    for (size_t k = 0; k < n_pairs; k++) {
        PairInfo &pi = info[k];
        rigcal_status_t sl = rigcal_calib_pose(pi.rt_l, nullptr, &cam[0], pairs[k].left.points,
                                               pairs[k].left.n_points);
        rigcal_status_t sr = rigcal_calib_pose(pi.rt_r, nullptr, &cam[1], pairs[k].right.points,
                                               pairs[k].right.n_points);
        if (sl != RIGCAL_STATUS_OK || sr != RIGCAL_STATUS_OK) {
            std::snprintf(pi.reason, sizeof pi.reason, "no target pose in the %s view (%s)",
                          sl != RIGCAL_STATUS_OK ? "left" : "right",
                          rigcal_strerror(sl != RIGCAL_STATUS_OK ? sl : sr));
            continue;
        }
        double inv[6];
        rigcal_pose_invert(inv, pi.rt_l);
        rigcal_pose_compose(pi.rt_rl, pi.rt_r, inv);
        pi.pose_ok = true;
        pl.insert(pl.end(), pi.rt_l, pi.rt_l + 6);
        pr.insert(pr.end(), pi.rt_r, pi.rt_r + 6);
        posed.push_back(k);
    }
    rigcal_stereo_result_t r = {};
    r.n_pairs = n_pairs;
    double spread = 0;
    if (posed.empty() ||
        rigcal_stereo_relative_from_poses(r.rt_from_poses, &spread, pl.data(), pr.data(),
                                          posed.size()) != RIGCAL_STATUS_OK)
        return fail(res, log, RIGCAL_STATUS_DEGENERATE,
                    "no pair gives target poses in both views (%s)", n_pairs ? info[0].reason : "");
    r.from_poses_ok = 1;
    rigcal_log(log, RIGCAL_LOG_INFO,
               "stereo: from %zu pairs' poses: t (%.3f, %.3f, %.3f) mm, median spread %.4f deg",
               posed.size(), r.rt_from_poses[3], r.rt_from_poses[4], r.rt_from_poses[5], spread);
    const double baseline0 = std::sqrt(r.rt_from_poses[3] * r.rt_from_poses[3] +
                                       r.rt_from_poses[4] * r.rt_from_poses[4] +
                                       r.rt_from_poses[5] * r.rt_from_poses[5]);
    if (!(baseline0 >= prm.min_baseline_mm))
        return fail(res, log, RIGCAL_STATUS_DEGENERATE,
                    "the baseline is %.3g mm, under the %.3g mm minimum: the two cameras are at "
                    "one place (the same camera twice?)",
                    baseline0, prm.min_baseline_mm);

    // ---- pair rejection --------------------------------------------------------------------
    std::vector<size_t> used;
    for (size_t k : posed) {
        double dev = rotation_angle_deg(info[k].rt_rl, r.rt_from_poses);
        if (dev > prm.pair_rejection_deg) {
            std::snprintf(info[k].reason, sizeof info[k].reason,
                          "relative pose %.3g deg from the others' (over %.3g): mislabelled?", dev,
                          prm.pair_rejection_deg);
            rigcal_log(log, RIGCAL_LOG_WARN, "stereo: pair %zu dropped: %s", k, info[k].reason);
            continue;
        }
        info[k].used = true;
        used.push_back(k);
    }
    if (used.size() < (known ? 1u : 3u))
        return fail(res, log, RIGCAL_STATUS_DEGENERATE,
                    "only %zu of %zu pairs agree on the relative pose (within %.3g deg); at least "
                    "%d needed",
                    used.size(), n_pairs, prm.pair_rejection_deg, known ? 1 : 3);

    // ---- the estimate from the essential matrix -------------------------------------------------
    std::vector<rigcal_stereo_pair_t> up(used.size());
    for (size_t j = 0; j < used.size(); j++)
        up[j] = pairs[used[j]];
    rigcal_status_t est = rigcal_stereo_relative_from_essential(r.rt_from_essential, &cam[0],
                                                                &cam[1], up.data(), up.size());
    r.from_essential_ok = est == RIGCAL_STATUS_OK;
    if (r.from_essential_ok) {
        r.initial_disagreement_deg = rotation_angle_deg(r.rt_from_poses, r.rt_from_essential);
        r.initial_disagreement_mm =
            std::sqrt(std::pow(r.rt_from_poses[3] - r.rt_from_essential[3], 2) +
                      std::pow(r.rt_from_poses[4] - r.rt_from_essential[4], 2) +
                      std::pow(r.rt_from_poses[5] - r.rt_from_essential[5], 2));
        rigcal_log(log, RIGCAL_LOG_INFO,
                   "stereo: from the essential matrix: t (%.3f, %.3f, %.3f) mm; the estimates "
                   "differ by %.4f deg, %.4f mm",
                   r.rt_from_essential[3], r.rt_from_essential[4], r.rt_from_essential[5],
                   r.initial_disagreement_deg, r.initial_disagreement_mm);
    } else {
        for (int k = 0; k < 6; k++)
            r.rt_from_essential[k] = NAN;
        r.initial_disagreement_deg = r.initial_disagreement_mm = NAN;
        rigcal_log(log, RIGCAL_LOG_INFO, "stereo: no estimate from the essential matrix (%s)",
                   rigcal_strerror(est));
    }

    // ---- the joint fit: start, global stage, local stage with outlier passes
    // ---------------------
    const double tj = rigcal_calib::monotonic_ms();
    JointData d;
    JointState s;
    for (int side = 0; side < 2; side++) {
        d.side[side] = sides[side];
        s.cam[side] = cam[side];
        d.active[side].resize(used.size());
    }
    s.rt_left_target.resize(used.size());
    for (size_t j = 0; j < used.size(); j++) {
        d.pairs.push_back(&pairs[used[j]]);
        d.active[0][j].assign(pairs[used[j]].left.n_points, 1);
        d.active[1][j].assign(pairs[used[j]].right.n_points, 1);
        std::copy(info[used[j]].rt_l, info[used[j]].rt_l + 6, s.rt_left_target[j].begin());
    }
    std::copy(r.rt_from_poses, r.rt_from_poses + 6, s.rt_right_left.begin());
    if (r.from_essential_ok) { // start from the estimate that explains the right views better
        JointState se = s;
        std::copy(r.rt_from_essential, r.rt_from_essential + 6, se.rt_right_left.begin());
        if (right_cost(se, d) < right_cost(s, d))
            s.rt_right_left = se.rt_right_left;
    }
    if (prm.global != RIGCAL_CALIB_GLOBAL_NONE) {
        // A box that holds both estimates with a margin: twice their disagreement, at least
        // 2 degrees and 5 % of the baseline.
        const double dis_deg = r.from_essential_ok ? r.initial_disagreement_deg : 0;
        const double dis_mm = r.from_essential_ok ? r.initial_disagreement_mm : 0;
        const double rot_bound = std::max(2.0, 2 * dis_deg) * M_PI / 180;
        const double t_bound = std::max(0.05 * baseline0, 2 * dis_mm);
        int evals = 0;
        rigcal_status_t gst =
            joint_global(s.rt_right_left, evals, s, d, prm.global, prm.global_max_evaluations,
                         prm.left.global_seed, rot_bound, t_bound);
        if (gst != RIGCAL_STATUS_OK)
            return fail(res, log, gst, "joint global stage failed: %s", rigcal_strerror(gst));
        rigcal_log(log, RIGCAL_LOG_DEBUG, "stereo: global stage %d evaluations", evals);
    }
    rigcal_status_t lst = RIGCAL_STATUS_OK;
    size_t n_out = 0;
    for (int pass = 0; pass < 4; pass++) {
        LmReport rep;
        lst = joint_solve(s, rep, d, prm.max_iterations);
        if (lst == RIGCAL_STATUS_DEGENERATE)
            return fail(res, log, lst, "joint fit: a point fell behind a camera");
        if (pass == 3)
            break;
        size_t newly = 0;
        for (int side = 0; side < 2; side++) {
            if (cp[side]->outlier_sigmas <= 0)
                continue;
            std::vector<double> rn;
            std::vector<std::pair<size_t, size_t>> where;
            for (size_t j = 0; j < used.size(); j++) {
                const rigcal_calib_view_t &v = side == 0 ? d.pairs[j]->left : d.pairs[j]->right;
                for (size_t i = 0; i < v.n_points; i++) {
                    double rr[2];
                    if (!d.active[side][j][i] || !joint_residual(rr, s, j, side, v.points[i]))
                        continue;
                    rn.push_back(std::hypot(rr[0], rr[1]));
                    where.emplace_back(j, i);
                }
            }
            double thr = rigcal_calib::outlier_threshold(rn, cp[side]->outlier_sigmas,
                                                         cp[side]->outlier_min_px);
            for (size_t q = 0; q < rn.size(); q++)
                if (rn[q] > thr) {
                    d.active[side][where[q].first][where[q].second] = 0;
                    newly++;
                }
        }
        if (newly == 0)
            break;
        n_out += newly;
        rigcal_log(log, RIGCAL_LOG_INFO, "stereo: %zu outliers, refitting", newly);
        for (size_t j = 0; j < used.size(); j++)
            for (int side = 0; side < 2; side++) {
                size_t act = 0;
                for (uint8_t a : d.active[side][j])
                    act += a;
                if (act < 4)
                    return fail(res, log, RIGCAL_STATUS_DEGENERATE,
                                "pair %zu: %zu of the %s view's %zu points are outliers (wrong "
                                "identification?)",
                                used[j], d.active[side][j].size() - act, kSide[side],
                                d.active[side][j].size());
            }
    }
    if (lst == RIGCAL_STATUS_NOCONVERGE)
        return fail(res, log, lst, "joint fit did not converge in %d iterations",
                    prm.max_iterations);
    r.joint_ms = rigcal_calib::monotonic_ms() - tj;

    // ---- covariance ---------------------------------------------------------------------------
    BlockCovariance cov;
    rigcal_status_t cst = joint_covariance(cov, s, d);
    if (cst != RIGCAL_STATUS_OK) {
        if (cov.undetermined_core >= 0) {
            char name[64];
            core_name(name, sizeof name, cov.undetermined_core, d);
            return fail(res, log, cst,
                        "%s cannot be determined from these pairs (J^T J singular); fix it or add "
                        "pairs",
                        name);
        }
        if (cov.undetermined_block >= 0)
            return fail(res, log, cst, "the target pose of pair %zu cannot be determined",
                        used[(size_t)cov.undetermined_block]);
        return fail(res, log, cst, "too few residuals for the unknowns");
    }
    const size_t ml = d.side[0].free.size(), mr = d.side[1].free.size();
    double *sig[2] = {r.sigma_left, r.sigma_right};
    for (int side = 0; side < 2; side++) {
        const int np = d.side[side].n_params;
        for (int k = 0; k < RIGCAL_CAMERA_MAX_PARAMS; k++)
            sig[side][k] = k < np ? 0.0 : NAN;
        const size_t off = side == 0 ? 0 : ml;
        for (size_t k = 0; k < d.side[side].free.size(); k++)
            sig[side][d.side[side].free[k]] =
                std::sqrt(cov.core((Eigen::Index)(off + k), (Eigen::Index)(off + k)));
        if (d.side[side].equal_aspect)
            sig[side][1] = sig[side][0];
    }
    const Eigen::Index o = (Eigen::Index)(ml + mr);
    for (int k = 0; k < 6; k++)
        r.sigma_rt_right_left[k] = std::sqrt(cov.core(o + k, o + k));
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> er(cov.core.block<3, 3>(o, o));
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> et(cov.core.block<3, 3>(o + 3, o + 3));
    r.sigma_rotation_deg = std::sqrt(std::max(0.0, er.eigenvalues()(2))) * 180 / M_PI;
    r.sigma_translation_mm = std::sqrt(std::max(0.0, et.eigenvalues()(2)));

    // ---- results ------------------------------------------------------------------------------
    const double baseline = std::sqrt(s.rt_right_left[3] * s.rt_right_left[3] +
                                      s.rt_right_left[4] * s.rt_right_left[4] +
                                      s.rt_right_left[5] * s.rt_right_left[5]);
    if (!(baseline >= prm.min_baseline_mm))
        return fail(res, log, RIGCAL_STATUS_DEGENERATE,
                    "the fitted baseline is %.3g mm, under the %.3g mm minimum", baseline,
                    prm.min_baseline_mm);
    const Mat3 f = fundamental(s.cam[0], s.cam[1], s.rt_right_left);
    std::vector<rigcal_stereo_pair_result_t> pres(n_pairs);
    double ss[2] = {0, 0};
    size_t sn[2] = {0, 0};
    std::vector<double> epi_all;
    for (size_t k = 0, j = 0; k < n_pairs; k++) {
        rigcal_stereo_pair_result_t &q = pres[k];
        q = rigcal_stereo_pair_result_t{};
        q.n_left = pairs[k].left.n_points;
        q.n_right = pairs[k].right.n_points;
        q.n_common = info[k].common.size();
        std::snprintf(q.reason, sizeof q.reason, "%s", info[k].reason);
        if (!info[k].used) {
            std::copy(info[k].rt_l, info[k].rt_l + 6, q.rt_left_target);
            q.rms_left_px = q.rms_right_px = q.epipolar_rms_px = NAN;
            continue;
        }
        q.used = 1;
        std::copy(s.rt_left_target[j].begin(), s.rt_left_target[j].end(), q.rt_left_target);
        for (int side = 0; side < 2; side++) {
            const rigcal_calib_view_t &v = side == 0 ? pairs[k].left : pairs[k].right;
            double vs = 0;
            size_t vn = 0;
            for (size_t i = 0; i < v.n_points; i++) {
                double rr[2];
                if (!d.active[side][j][i] || !joint_residual(rr, s, j, side, v.points[i]))
                    continue;
                vs += rr[0] * rr[0] + rr[1] * rr[1];
                vn++;
            }
            ss[side] += vs;
            sn[side] += vn;
            (side == 0 ? q.rms_left_px : q.rms_right_px) = vn ? std::sqrt(vs / (double)vn) : 0;
        }
        std::vector<double> epi;
        epipolar_d2(epi, pairs[k], info[k].common, s.cam[0], s.cam[1], f);
        double es = 0;
        for (double e : epi)
            es += e;
        q.epipolar_rms_px = epi.empty() ? NAN : std::sqrt(es / (double)epi.size());
        epi_all.insert(epi_all.end(), epi.begin(), epi.end());
        j++;
    }
    r.left = s.cam[0];
    r.right = s.cam[1];
    std::copy(s.rt_right_left.begin(), s.rt_right_left.end(), r.rt_right_left);
    r.rms_left_px = sn[0] ? std::sqrt(ss[0] / (double)sn[0]) : 0;
    r.rms_right_px = sn[1] ? std::sqrt(ss[1] / (double)sn[1]) : 0;
    r.rms_px = sn[0] + sn[1] ? std::sqrt((ss[0] + ss[1]) / (double)(sn[0] + sn[1])) : 0;
    double es = 0;
    for (double e : epi_all)
        es += e;
    r.epipolar_rms_px = epi_all.empty() ? NAN : std::sqrt(es / (double)epi_all.size());
    r.n_pairs_used = used.size();
    r.n_outliers = n_out;
    const double tx = s.rt_right_left[3];
    if (tx > 0 && std::fabs(tx) >= std::fabs(s.rt_right_left[4]) &&
        std::fabs(tx) >= std::fabs(s.rt_right_left[5])) {
        r.swapped_suspect = 1;
        std::snprintf(r.message, sizeof r.message,
                      "the right camera is left of the left camera (t_x = %+.1f mm): the two "
                      "inputs are probably swapped",
                      tx);
        rigcal_log(log, RIGCAL_LOG_WARN, "stereo: %s", r.message);
    }
    r.total_ms = rigcal_calib::monotonic_ms() - t0;
    if (pairs_out)
        std::copy(pres.begin(), pres.end(), pairs_out);
    *res = r;
    rigcal_log(log, RIGCAL_LOG_INFO,
               "stereo: %zu of %zu pairs, rms %.4f px (left %.4f, right %.4f), epipolar %.4f px, "
               "baseline %.3f mm, %.1f ms",
               r.n_pairs_used, n_pairs, r.rms_px, r.rms_left_px, r.rms_right_px, r.epipolar_rms_px,
               baseline, r.total_ms);
    return RIGCAL_STATUS_OK;
}

} // namespace

extern "C" void rigcal_stereo_params_init(rigcal_stereo_params_t *params)
{
    if (!params)
        return;
    *params = rigcal_stereo_params_t{};
    rigcal_calib_params_init(&params->left);
    rigcal_calib_params_init(&params->right);
    params->left_camera = params->right_camera = nullptr;
    params->fix_intrinsics = 0;
    params->pair_rejection_deg = 1.0;
    params->min_baseline_mm = 1.0;
    params->max_iterations = 400;
    params->global = RIGCAL_CALIB_GLOBAL_NONE;
    params->global_max_evaluations = 400;
}

extern "C" rigcal_status_t rigcal_stereo_calibrate(rigcal_stereo_result_t *result,
                                                   rigcal_stereo_pair_result_t *pairs_out,
                                                   const rigcal_stereo_params_t *params,
                                                   const rigcal_stereo_pair_t *pairs,
                                                   size_t n_pairs)
{
    if (!result)
        return RIGCAL_STATUS_INVAL;
    std::memset(result, 0, sizeof *result);
    rigcal_stereo_params_t def;
    rigcal_stereo_params_init(&def);
    const rigcal_stereo_params_t &prm = params ? *params : def;
    try {
        return calibrate(result, pairs_out, prm, pairs, n_pairs);
    } catch (const std::bad_alloc &) {
        std::snprintf(result->message, sizeof result->message, "out of memory");
        return RIGCAL_STATUS_NOMEM;
    } catch (...) {
        std::snprintf(result->message, sizeof result->message, "internal error");
        return RIGCAL_STATUS_INTERNAL;
    }
}
