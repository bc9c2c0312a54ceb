// SPDX-License-Identifier: MIT
// rigcal_calibrate: input checks, stages in order (homography, seed, global, local), results.
#include "rigcal/calib.h"

#include "calib_internal.hpp"

#include <nlopt.h>

#include <algorithm>
#include <cmath>
#include <cstdarg>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <new>

using namespace rigcal_calib;

namespace
{

const char *const kParamNames[RIGCAL_CAMERA_MAX_PARAMS] = {
    "fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"};

// Writes the failure message (and logs it) and returns `st`.
rigcal_status_t fail(rigcal_calib_result_t *res, const rigcal_log_t *log, rigcal_status_t st,
                     const char *fmt, ...) __attribute__((format(printf, 4, 5)));

rigcal_status_t fail(rigcal_calib_result_t *res, const rigcal_log_t *log, rigcal_status_t st,
                     const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    st = vfail(res->message, sizeof res->message, log, "calibrate", st, fmt, ap);
    va_end(ap);
    return st;
}

// The vanishing line of a view's plane, l ~ H^-T (0, 0, 1), in a pixel frame scaled to unit
// size (H&Z sec. 8.6.1): planes that are parallel share it, whatever their distance.
Eigen::Vector3d vanishing_line(const Mat3 &h, double scale)
{
    Mat3 n = Mat3::Identity();
    n(0, 0) = n(1, 1) = scale;
    Eigen::Vector3d l = (n * h).inverse().transpose() * Eigen::Vector3d(0, 0, 1);
    return l.normalized();
}

// Indices of up to k points of a view spread over it: farthest-point sampling on the target.
std::vector<size_t> spread_subset(const rigcal_calib_view_t &v, size_t k)
{
    std::vector<size_t> sel;
    if (v.n_points <= k) {
        for (size_t i = 0; i < v.n_points; i++)
            sel.push_back(i);
        return sel;
    }
    std::vector<double> d(v.n_points, 1e300);
    size_t cur = 0;
    for (size_t s = 0; s < k; s++) {
        sel.push_back(cur);
        size_t best = 0;
        double bd = -1;
        for (size_t i = 0; i < v.n_points; i++) {
            double dx = v.points[i].target[0] - v.points[cur].target[0];
            double dy = v.points[i].target[1] - v.points[cur].target[1];
            d[i] = std::fmin(d[i], dx * dx + dy * dy);
            if (d[i] > bd) {
                bd = d[i];
                best = i;
            }
        }
        cur = best;
    }
    return sel;
}

rigcal_status_t calibrate(rigcal_calib_result_t *res, rigcal_calib_view_result_t *views_out,
                          rigcal_calib_outlier_t *outliers, size_t outlier_capacity,
                          double *covariance_out, const rigcal_calib_params_t &prm,
                          const rigcal_calib_view_t *views, size_t n_views)
{
    const rigcal_log_t *log = &prm.log;
    const double t0 = monotonic_ms();
    rigcal_calib_stats_t stats = {};
    // ---- input checks ------------------------------------------------------------------------
    const int np = rigcal_model_param_count(prm.model);
    if (np == 0)
        return fail(res, log, RIGCAL_STATUS_INVAL, "unknown camera model %d", (int)prm.model);
    if (prm.loss < RIGCAL_CALIB_LOSS_SQUARED || prm.loss > RIGCAL_CALIB_LOSS_CAUCHY ||
        !(prm.loss_scale_px > 0) || prm.global < RIGCAL_CALIB_GLOBAL_NONE ||
        prm.global > RIGCAL_CALIB_GLOBAL_MLSL_LDS || prm.global_max_evaluations < 1 ||
        prm.local < RIGCAL_CALIB_LOCAL_LM || prm.local > RIGCAL_CALIB_LOCAL_NLOPT_SLSQP ||
        prm.global_points_per_view < 4 || prm.max_iterations < 1 ||
        !std::isfinite(prm.outlier_sigmas) || !std::isfinite(prm.outlier_min_px))
        return fail(res, log, RIGCAL_STATUS_INVAL, "invalid calibration parameters");
    if (n_views == 0 || !views)
        return fail(res, log, RIGCAL_STATUS_INVAL, "no views");
    const int32_t width = views[0].width, height = views[0].height;
    size_t n_points = 0;
    for (size_t j = 0; j < n_views; j++) {
        const rigcal_calib_view_t &v = views[j];
        if (v.width <= 0 || v.height <= 0)
            return fail(res, log, RIGCAL_STATUS_INVAL, "view %zu: image size %dx%d is invalid", j,
                        (int)v.width, (int)v.height);
        if (v.width != width || v.height != height)
            return fail(res, log, RIGCAL_STATUS_INVAL,
                        "view %zu is %dx%d but view 0 is %dx%d: all images must have one size", j,
                        (int)v.width, (int)v.height, (int)width, (int)height);
        if (v.n_points > 0 && !v.points)
            return fail(res, log, RIGCAL_STATUS_INVAL, "view %zu: NULL points", j);
        for (size_t i = 0; i < v.n_points; i++) {
            const rigcal_calib_point_t &p = v.points[i];
            if (!std::isfinite(p.target[0]) || !std::isfinite(p.target[1]) ||
                !std::isfinite(p.uv[0]) || !std::isfinite(p.uv[1]))
                return fail(res, log, RIGCAL_STATUS_INVAL,
                            "view %zu, point %zu (id %d): non-finite coordinates (NaN detection?)",
                            j, i, (int)p.id);
        }
        if (v.n_points < 4)
            return fail(res, log, RIGCAL_STATUS_DEGENERATE,
                        "view %zu has %zu points: a view needs at least 4", j, v.n_points);
        n_points += v.n_points;
    }
    uint32_t fixed = prm.fixed & ((1u << np) - 1);
    if (prm.initial) {
        if (rigcal_camera_check(prm.initial) != RIGCAL_STATUS_OK)
            return fail(res, log, RIGCAL_STATUS_INVAL, "the initial camera is invalid");
        if (prm.initial->model != prm.model)
            return fail(res, log, RIGCAL_STATUS_INVAL, "the initial camera is %s, the model %s",
                        rigcal_model_name(prm.initial->model), rigcal_model_name(prm.model));
        if (prm.initial->width != width || prm.initial->height != height)
            return fail(res, log, RIGCAL_STATUS_INVAL,
                        "the initial camera is %dx%d but the images are %dx%d",
                        (int)prm.initial->width, (int)prm.initial->height, (int)width, (int)height);
    } else if (fixed & RIGCAL_CALIB_FIX_FOCAL) {
        return fail(res, log, RIGCAL_STATUS_INVAL,
                    "a fixed focal length needs its value (an initial camera)");
    }
    const bool equal_aspect = prm.equal_aspect != 0;
    if (equal_aspect &&
        ((fixed & RIGCAL_CALIB_FIX_FX) != 0) != ((fixed & RIGCAL_CALIB_FIX_FY) != 0))
        return fail(res, log, RIGCAL_STATUS_INVAL,
                    "equal aspect needs fx and fy both fixed or free");
    std::vector<int> free;
    for (int k = 0; k < np; k++)
        if (!(fixed & (1u << k)) && !(k == 1 && equal_aspect))
            free.push_back(k);
    // Each view gives two constraints on the pinhole part (Zhang 2000, sec. 3.1).
    int n_pinhole = 0;
    for (int k : free)
        n_pinhole += k < 5;
    if ((size_t)n_pinhole > 2 * n_views)
        return fail(res, log, RIGCAL_STATUS_DEGENERATE,
                    "too few views: %d free pinhole parameters need at least %d views, got %zu "
                    "(fix some, e.g. the focal length)",
                    n_pinhole, (n_pinhole + 1) / 2, n_views);
    const size_t unknowns = free.size() + 6 * n_views;
    if (2 * n_points <= unknowns)
        return fail(res, log, RIGCAL_STATUS_DEGENERATE,
                    "too few points: %zu points give %zu residuals for %zu unknowns", n_points,
                    2 * n_points, unknowns);

    rigcal_camera_t base;
    if (prm.initial) {
        base = *prm.initial;
    } else {
        rigcal_camera_init(&base, prm.model, width, height, (double)std::max(width, height),
                           (double)std::max(width, height), 0.5 * (width - 1), 0.5 * (height - 1));
    }
    if (equal_aspect)
        base.fy = base.fx;

    // ---- homographies ----------------------------------------------------------------------
    double ts = monotonic_ms();
    std::vector<Mat3> hs(n_views);
    for (size_t j = 0; j < n_views; j++) {
        const rigcal_calib_view_t &v = views[j];
        std::vector<double> xy(2 * v.n_points), uv(2 * v.n_points);
        for (size_t i = 0; i < v.n_points; i++) {
            xy[2 * i] = v.points[i].target[0];
            xy[2 * i + 1] = v.points[i].target[1];
            uv[2 * i] = v.points[i].uv[0];
            uv[2 * i + 1] = v.points[i].uv[1];
        }
        if (fit_homography(hs[j], nullptr, xy.data(), uv.data(), v.n_points, 2) != RIGCAL_STATUS_OK)
            return fail(res, log, RIGCAL_STATUS_DEGENERATE,
                        "view %zu: no homography (points collinear on the target or in the image)",
                        j);
    }
    stats.homography_ms = monotonic_ms() - ts;

    const bool focal_free = !(fixed & RIGCAL_CALIB_FIX_FX) || !(fixed & RIGCAL_CALIB_FIX_FY);
    if (focal_free && n_views >= 2) {
        // Parallel planes share their vanishing line; then no view constrains the focal length
        // beyond what one view does, and one view cannot give it with the principal point.
        const double scale = 1.0 / std::max(width, height);
        Eigen::Vector3d l0 = vanishing_line(hs[0], scale);
        double maxang = 0;
        for (size_t j = 1; j < n_views; j++) {
            Eigen::Vector3d lj = vanishing_line(hs[j], scale);
            maxang = std::max(maxang, std::acos(std::min(1.0, std::fabs(l0.dot(lj)))));
        }
        if (maxang < 1e-3)
            return fail(res, log, RIGCAL_STATUS_DEGENERATE,
                        "all %zu views are parallel (their planes' vanishing lines agree within "
                        "%.1g rad): the focal length is unobservable; tilt the target or fix "
                        "the focal length",
                        n_views, maxang);
    }

    // ---- closed-form seed ----------------------------------------------------------------
    ts = monotonic_ms();
    rigcal_camera_t seed = base;
    const bool zero_skew = (fixed & RIGCAL_CALIB_FIX_SKEW) != 0;
    if (prm.closed_form_seed && n_views >= (zero_skew ? 2u : 3u) &&
        !(fixed & RIGCAL_CALIB_FIX_FOCAL)) {
        std::vector<double> hv(9 * n_views);
        for (size_t j = 0; j < n_views; j++)
            for (int i = 0; i < 9; i++)
                hv[9 * j + (size_t)i] = hs[j](i / 3, i % 3);
        rigcal_camera_t z;
        if (rigcal_calib_zhang(&z, hv.data(), n_views, width, height, zero_skew) ==
            RIGCAL_STATUS_OK) {
            stats.seed_ok = 1;
            // Only the free pinhole parameters take the seed's values.
            if (!(fixed & RIGCAL_CALIB_FIX_FX))
                seed.fx = z.fx;
            if (!(fixed & RIGCAL_CALIB_FIX_FY))
                seed.fy = equal_aspect ? z.fx : z.fy;
            if (equal_aspect)
                seed.fx = seed.fy = std::sqrt(z.fx * z.fy);
            if (!(fixed & RIGCAL_CALIB_FIX_CX))
                seed.cx = z.cx;
            if (!(fixed & RIGCAL_CALIB_FIX_CY))
                seed.cy = z.cy;
            if (!zero_skew)
                seed.skew = z.skew;
            rigcal_log(log, RIGCAL_LOG_DEBUG, "calibrate: Zhang seed fx %.2f fy %.2f c %.2f %.2f",
                       z.fx, z.fy, z.cx, z.cy);
        } else {
            rigcal_log(log, RIGCAL_LOG_INFO,
                       "calibrate: closed-form seed degenerate; the global stage starts blind");
        }
    }
    stats.seed_ms = monotonic_ms() - ts;

    // ---- global stage ----------------------------------------------------------------------
    Problem prob;
    prob.views = views;
    prob.n_views = n_views;
    prob.active.resize(n_views);
    for (size_t j = 0; j < n_views; j++)
        prob.active[j].assign(views[j].n_points, 1);
    prob.n_params = np;
    prob.free = free;
    prob.equal_aspect = equal_aspect;
    prob.loss = prm.loss;
    prob.loss_scale = prm.loss_scale_px;

    ts = monotonic_ms();
    rigcal_camera_t start = seed;
    if (prm.global != RIGCAL_CALIB_GLOBAL_NONE) {
        GlobalInput gi;
        gi.views = views;
        gi.n_views = n_views;
        gi.homographies = hs;
        gi.subset.resize(n_views);
        for (size_t j = 0; j < n_views; j++)
            gi.subset[j] = spread_subset(views[j], (size_t)prm.global_points_per_view);
        gi.base = seed;
        gi.fixed = fixed;
        gi.equal_aspect = equal_aspect;
        gi.start = (stats.seed_ok || prm.initial) ? &seed : nullptr;
        gi.algorithm = prm.global;
        gi.max_evaluations = prm.global_max_evaluations;
        gi.seed = prm.global_seed;
        gi.loss = prob;
        GlobalReport gr;
        rigcal_status_t st = global_search(start, gr, gi);
        if (st != RIGCAL_STATUS_OK)
            return fail(res, log, st, "global stage failed: %s", rigcal_strerror(st));
        stats.global_evaluations = gr.evaluations;
        rigcal_log(log, RIGCAL_LOG_DEBUG,
                   "calibrate: global %d vars, %d evaluations, cost %.4g: f %.2f %.2f c %.2f "
                   "%.2f k1 %.4f",
                   gr.n_vars, gr.evaluations, gr.cost, start.fx, start.fy, start.cx, start.cy,
                   start.dist[0]);
    }
    stats.global_ms = monotonic_ms() - ts;

    // ---- local stage -------------------------------------------------------------------------
    ts = monotonic_ms();
    State s;
    s.cam = start;
    s.rt.resize(n_views);
    for (size_t j = 0; j < n_views; j++) {
        double rt[6];
        rigcal_status_t st =
            rigcal_calib_pose(rt, nullptr, &s.cam, views[j].points, views[j].n_points);
        if (st != RIGCAL_STATUS_OK) {
            // Undistortion can fail far out with a poor k1; the pinhole pose is a fine start.
            rigcal_camera_t pin = s.cam;
            std::fill(pin.dist, pin.dist + 8, 0.0);
            st = rigcal_calib_pose(rt, nullptr, &pin, views[j].points, views[j].n_points);
        }
        if (st != RIGCAL_STATUS_OK)
            return fail(res, log, RIGCAL_STATUS_DEGENERATE, "view %zu: no initial pose (%s)", j,
                        rigcal_strerror(st));
        std::copy(rt, rt + 6, s.rt[j].begin());
    }
    size_t n_out = 0;
    rigcal_status_t lst = RIGCAL_STATUS_OK;
    for (int pass = 0; pass < 4; pass++) {
        LmReport rep;
        if (prm.local == RIGCAL_CALIB_LOCAL_LM)
            lst = lm_solve(s, rep, prob, prm.max_iterations);
        else
            lst = nlopt_local_solve(s, rep, prob,
                                    prm.local == RIGCAL_CALIB_LOCAL_NLOPT_LBFGS ? NLOPT_LD_LBFGS
                                                                                : NLOPT_LD_SLSQP,
                                    20 * prm.max_iterations);
        stats.local_iterations += rep.iterations;
        stats.local_passes++;
        if (lst == RIGCAL_STATUS_DEGENERATE)
            return fail(res, log, lst, "local stage: a point fell behind the camera");
        if (prm.outlier_sigmas <= 0 || pass == 3) // the last pass only refits
            break;
        // Outliers: residual above outlier_sigmas robust sigmas.
        std::vector<double> rn;
        std::vector<std::pair<size_t, size_t>> where;
        for (size_t j = 0; j < n_views; j++)
            for (size_t i = 0; i < views[j].n_points; i++) {
                if (!prob.active[j][i])
                    continue;
                double uv[2],
                    x[3] = {views[j].points[i].target[0], views[j].points[i].target[1], 0};
                rigcal_camera_project_pose(uv, nullptr, nullptr, nullptr, &s.cam, s.rt[j].data(),
                                           x);
                rn.push_back(
                    std::hypot(uv[0] - views[j].points[i].uv[0], uv[1] - views[j].points[i].uv[1]));
                where.emplace_back(j, i);
            }
        double thr = outlier_threshold(rn, prm.outlier_sigmas, prm.outlier_min_px);
        size_t newly = 0;
        for (size_t k = 0; k < rn.size(); k++)
            if (rn[k] > thr) {
                prob.active[where[k].first][where[k].second] = 0;
                newly++;
            }
        if (newly == 0)
            break;
        n_out += newly;
        rigcal_log(log, RIGCAL_LOG_INFO, "calibrate: %zu outliers above %.3f px, refitting", newly,
                   thr);
        for (size_t j = 0; j < n_views; j++) {
            size_t act = 0;
            for (uint8_t a : prob.active[j])
                act += a;
            if (act < 4)
                return fail(res, log, RIGCAL_STATUS_DEGENERATE,
                            "view %zu: %zu of its %zu points are outliers (wrong identification?)",
                            j, views[j].n_points - act, views[j].n_points);
        }
    }
    stats.local_ms = monotonic_ms() - ts;
    if (lst == RIGCAL_STATUS_NOCONVERGE)
        return fail(res, log, lst, "local stage did not converge in %d iterations",
                    prm.max_iterations);

    // ---- covariance ----------------------------------------------------------------------
    ts = monotonic_ms();
    Covariance cov;
    rigcal_status_t cst = covariance(cov, s, prob);
    if (cst != RIGCAL_STATUS_OK) {
        if (cov.undetermined >= 0) {
            res->undetermined_param = cov.undetermined;
            return fail(res, log, cst,
                        "parameter %s cannot be determined from these views (J^T J singular); "
                        "fix it or add views",
                        kParamNames[cov.undetermined]);
        }
        if (cov.undetermined_view >= 0)
            return fail(res, log, cst, "the pose of view %d cannot be determined",
                        cov.undetermined_view);
        return fail(res, log, cst, "too few residuals for the unknowns");
    }
    // Nearly parallel views leave the focal length to the lens distortion alone: a pinhole camera
    // (distortion zero, the same poses and residual sigma) would not determine it. That is no
    // measurement of the focal length but an artefact of the distortion model (Sturm & Maybank
    // 1999: parallel planes are Zhang's degenerate configuration), so it is reported.
    const bool dist_free = std::any_of(free.begin(), free.end(), [](int k) { return k > 4; });
    if (focal_free && dist_free) {
        Problem pin = prob;
        pin.free.clear();
        for (int k : free)
            if (k < 5)
                pin.free.push_back(k);
        State sp = s;
        std::fill(sp.cam.dist, sp.cam.dist + 8, 0.0);
        Covariance cp;
        rigcal_status_t pst = covariance(cp, sp, pin, cov.sigma2);
        double sf = pst == RIGCAL_STATUS_OK ? std::sqrt(cp.intrinsics(0, 0)) : INFINITY;
        if (!(sf <= 0.1 * s.cam.fx)) {
            res->undetermined_param = pin.free[0];
            return fail(res, log, RIGCAL_STATUS_DEGENERATE,
                        "the views are (nearly) parallel: the focal length is unobservable from "
                        "their perspective (sigma %.3g px for a pinhole camera) and cannot be "
                        "determined; tilt the target or fix the focal length",
                        sf);
        }
    }
    double sigma[RIGCAL_CAMERA_MAX_PARAMS];
    for (int k = 0; k < RIGCAL_CAMERA_MAX_PARAMS; k++)
        sigma[k] = k < np ? 0.0 : NAN;
    for (size_t k = 0; k < free.size(); k++)
        sigma[free[k]] = std::sqrt(cov.intrinsics((Eigen::Index)k, (Eigen::Index)k));
    if (equal_aspect)
        sigma[1] = sigma[0];
    // A sigma beyond physical sense means the data does not determine the parameter either:
    // focal or skew uncertain by more than 10 %, principal point by a tenth of the image.
    // Distortion coefficients have no such scale: the rational model's numerator and
    // denominator terms are strongly correlated by construction, so single coefficients may
    // carry large sigmas while the projection is well determined; for them only the eigenvalue
    // test above applies.
    const double big = (double)std::max(width, height);
    for (int k : free) {
        if (k > 4)
            continue;
        double lim = k == 0   ? 0.1 * s.cam.fx
                     : k == 1 ? 0.1 * s.cam.fy
                     : k < 4  ? 0.1 * big
                              : 0.1 * s.cam.fx;
        if (!(sigma[k] <= lim)) {
            res->undetermined_param = k;
            return fail(res, log, RIGCAL_STATUS_DEGENERATE,
                        "parameter %s cannot be determined from these views (sigma %.3g); fix it "
                        "or add views",
                        kParamNames[k], sigma[k]);
        }
    }
    stats.covariance_ms = monotonic_ms() - ts;

    // ---- results -------------------------------------------------------------------------
    double ssr = 0;
    size_t n_in = 0, written = 0;
    std::vector<rigcal_calib_view_result_t> vr(n_views);
    for (size_t j = 0; j < n_views; j++) {
        double vs = 0;
        size_t vn = 0;
        vr[j] = rigcal_calib_view_result_t{};
        for (size_t i = 0; i < views[j].n_points; i++) {
            double uv[2], x[3] = {views[j].points[i].target[0], views[j].points[i].target[1], 0};
            rigcal_camera_project_pose(uv, nullptr, nullptr, nullptr, &s.cam, s.rt[j].data(), x);
            double r =
                std::hypot(uv[0] - views[j].points[i].uv[0], uv[1] - views[j].points[i].uv[1]);
            if (prob.active[j][i]) {
                vs += r * r;
                vn++;
            } else {
                vr[j].n_outliers++;
                if (outliers && written < outlier_capacity)
                    outliers[written++] = {views[j].points[i].id, (int32_t)j, r};
            }
        }
        ssr += vs;
        n_in += vn;
        std::copy(s.rt[j].begin(), s.rt[j].end(), vr[j].rt_camera_target);
        for (int k = 0; k < 6; k++)
            vr[j].sigma_rt[k] = std::sqrt(cov.pose[j](k, k));
        vr[j].rms_px = vn ? std::sqrt(vs / (double)vn) : 0;
        vr[j].n_points = views[j].n_points;
    }
    if (views_out)
        std::copy(vr.begin(), vr.end(), views_out);
    if (covariance_out) {
        std::fill(covariance_out, covariance_out + np * np, 0.0);
        auto idx = [&](int k) { return (equal_aspect && k == 1) ? 0 : k; };
        std::vector<int> pos(np, -1);
        for (size_t k = 0; k < free.size(); k++)
            pos[free[k]] = (int)k;
        for (int a = 0; a < np; a++)
            for (int b = 0; b < np; b++) {
                int pa = pos[idx(a)], pb = pos[idx(b)];
                if (pa >= 0 && pb >= 0)
                    covariance_out[a * np + b] = cov.intrinsics(pa, pb);
            }
    }
    rigcal_calib_result_t r = {};
    r.camera = s.cam;
    std::copy(sigma, sigma + RIGCAL_CAMERA_MAX_PARAMS, r.sigma);
    r.rms_px = n_in ? std::sqrt(ssr / (double)n_in) : 0;
    r.residual_sigma_px = std::sqrt(cov.sigma2);
    r.n_views = n_views;
    r.n_points = n_points;
    r.n_outliers = n_out;
    r.undetermined_param = -1;
    stats.total_ms = monotonic_ms() - t0;
    r.stats = stats;
    *res = r;
    rigcal_log(log, RIGCAL_LOG_INFO,
               "calibrate: %s, %zu views, rms %.4f px, %zu outliers, %.1f ms (global %.1f)",
               rigcal_model_name(prm.model), n_views, r.rms_px, n_out, stats.total_ms,
               stats.global_ms);
    return RIGCAL_STATUS_OK;
}

} // namespace

namespace rigcal_calib
{

double monotonic_ms()
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

rigcal_status_t vfail(char *message, size_t capacity, const rigcal_log_t *log, const char *who,
                      rigcal_status_t st, const char *fmt, va_list ap)
{
    vsnprintf(message, capacity, fmt, ap);
    rigcal_log(log, RIGCAL_LOG_ERROR, "%s: %s", who, message);
    return st;
}

} // namespace rigcal_calib

extern "C" const char *rigcal_calib_param_name(int index)
{
    return index >= 0 && index < RIGCAL_CAMERA_MAX_PARAMS ? kParamNames[index] : "?";
}

extern "C" rigcal_status_t rigcal_calib_fix_from_names(uint32_t *mask, const char *names)
{
    if (!mask || !names)
        return RIGCAL_STATUS_INVAL;
    uint32_t m = 0;
    const char *p = names;
    while (*p) {
        const char *e = std::strchr(p, ',');
        size_t len = e ? (size_t)(e - p) : std::strlen(p);
        bool found = false;
        auto is = [&](const char *w) { return std::strlen(w) == len && !std::strncmp(p, w, len); };
        for (int k = 0; k < RIGCAL_CAMERA_MAX_PARAMS && !found; k++)
            if (is(kParamNames[k])) {
                m |= 1u << k;
                found = true;
            }
        if (!found && is("focal")) {
            m |= RIGCAL_CALIB_FIX_FOCAL;
            found = true;
        }
        if (!found && is("principal")) {
            m |= RIGCAL_CALIB_FIX_PRINCIPAL;
            found = true;
        }
        if (!found)
            return RIGCAL_STATUS_NOTFOUND;
        p += len;
        if (*p == ',')
            p++;
    }
    *mask |= m;
    return RIGCAL_STATUS_OK;
}

extern "C" void rigcal_calib_params_init(rigcal_calib_params_t *params)
{
    if (!params)
        return;
    *params = rigcal_calib_params_t{};
    params->model = RIGCAL_MODEL_BROWN5;
    params->fixed = RIGCAL_CALIB_FIX_SKEW;
    params->equal_aspect = 0;
    params->initial = nullptr;
    params->closed_form_seed = 1;
    params->global = RIGCAL_CALIB_GLOBAL_CRS2;
    params->global_max_evaluations = 400;
    params->global_points_per_view = 12;
    params->global_seed = 1;
    params->loss = RIGCAL_CALIB_LOSS_HUBER;
    params->loss_scale_px = 1.0;
    params->outlier_sigmas = 5.0;
    params->outlier_min_px = 0.5;
    params->local = RIGCAL_CALIB_LOCAL_LM;
    params->max_iterations = 100;
}

extern "C" rigcal_status_t rigcal_calibrate(rigcal_calib_result_t *result,
                                            rigcal_calib_view_result_t *views_out,
                                            rigcal_calib_outlier_t *outliers,
                                            size_t outlier_capacity, double *covariance,
                                            const rigcal_calib_params_t *params,
                                            const rigcal_calib_view_t *views, size_t n_views)
{
    if (!result)
        return RIGCAL_STATUS_INVAL;
    std::memset(result, 0, sizeof *result);
    result->undetermined_param = -1;
    if (outlier_capacity > 0 && !outliers) {
        std::snprintf(result->message, sizeof result->message, "NULL outlier buffer");
        return RIGCAL_STATUS_INVAL;
    }
    rigcal_calib_params_t def;
    rigcal_calib_params_init(&def);
    const rigcal_calib_params_t &prm = params ? *params : def;
    try {
        return calibrate(result, views_out, outliers, outlier_capacity, covariance, prm, views,
                         n_views);
    } catch (const std::bad_alloc &) {
        std::snprintf(result->message, sizeof result->message, "out of memory");
        return RIGCAL_STATUS_NOMEM;
    } catch (...) {
        std::snprintf(result->message, sizeof result->message, "internal error");
        return RIGCAL_STATUS_INTERNAL;
    }
}
