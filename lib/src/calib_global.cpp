// SPDX-License-Identifier: MIT
// The global stage: NLopt over focal lengths, principal point and k1, poses in closed form.
#include "rigcal/calib.h"

#include "calib_internal.hpp"

#include <nlopt.h>

#include <cmath>

/* The algorithm and budget, measured with tests/bench/bench_calib.c (200 random problems from
 * no initial guess, every fifth two near-fronto-parallel views; brown5 3-12 views or pinhole 2
 * views; f 500-2500 px; k1 -0.4..0.1; sigma 0.1 px; converged = the optimum the local stage
 * reaches from the truth). CPU ms of the global stage per problem, machine under load 20+:
 *
 *   evaluations     1500          400          200          100
 *   CRS2        100 % 4.3 ms  100 % 0.99   100 % 0.63   100 % 0.32
 *   DIRECT-L    100 % 4.6     100 % 0.74   100 % 0.47   100 % 0.29
 *   ISRES       100 % 5.1     100 % 1.15   100 % 0.57   100 % 0.27
 *   MLSL-LDS    100 % 6.7     100 % 1.65   100 % 0.84   100 % 0.44
 *
 *   (50 evaluations: all four still 100 %, 0.13-0.22 ms)
 *
 * Caveat, from the same run: without any global stage (LM from f = max(w, h), centred principal
 * point, no distortion) these problems also converge 200 / 200, so this set does not
 * discriminate; the stage is insurance for starts far from the basin (focal lengths far from
 * the image size, strong distortion), which a harder problem set still has to measure.
 * All four reach the basin the local stage needs even at 50 evaluations, so the choice is on
 * cost and use of a start: CRS2 (Kaelo & Ali 2006) is among the cheapest and, unlike DIRECT-L,
 * puts the starting point (Zhang's seed when there is one) into its population. Default budget
 * 400 evaluations (about 1 ms), a wide margin over the 50 that converged everywhere. */

namespace rigcal_calib
{

namespace
{

enum VarKind { V_LOGF, V_LOGASPECT, V_LOGFX, V_LOGFY, V_CX, V_CY, V_K1 };

struct Ctx {
    const GlobalInput *in;
    std::vector<VarKind> kinds;
    int evaluations = 0;
};

void camera_from_x(rigcal_camera_t &cam, const Ctx &c, const double *x)
{
    cam = c.in->base;
    double logf = 0, loga = 0;
    bool have_f = false;
    for (size_t i = 0; i < c.kinds.size(); i++) {
        switch (c.kinds[i]) {
        case V_LOGF:
            logf = x[i];
            have_f = true;
            break;
        case V_LOGASPECT:
            loga = x[i];
            break;
        case V_LOGFX:
            cam.fx = std::exp(x[i]);
            break;
        case V_LOGFY:
            cam.fy = std::exp(x[i]);
            break;
        case V_CX:
            cam.cx = x[i];
            break;
        case V_CY:
            cam.cy = x[i];
            break;
        case V_K1:
            cam.dist[0] = x[i];
            break;
        }
    }
    if (have_f) { // f = sqrt(fx fy), aspect = fy / fx
        cam.fx = std::exp(logf - 0.5 * loga);
        cam.fy = std::exp(logf + 0.5 * loga);
    }
}

double objective(unsigned n, const double *x, double *grad, void *data)
{
    (void)n;
    (void)grad;
    Ctx &c = *static_cast<Ctx *>(data);
    c.evaluations++;
    const GlobalInput &in = *c.in;
    rigcal_camera_t cam;
    camera_from_x(cam, c, x);
    // K^-1 in closed form for an upper triangular K.
    Mat3 kinv;
    kinv << 1 / cam.fx, -cam.skew / (cam.fx * cam.fy),
        (cam.skew * cam.cy - cam.cx * cam.fy) / (cam.fx * cam.fy), 0, 1 / cam.fy, -cam.cy / cam.fy,
        0, 0, 1;
    // A point that cannot be projected costs as a 1000 px residual would.
    const double penalty = loss_rho(in.loss, 1e6);
    double total = 0;
    size_t count = 0;
    for (size_t j = 0; j < in.n_views; j++) {
        const std::vector<size_t> &sub = in.subset[j];
        double r[9], t[3];
        bool ok = fast_pose_from_normalised_homography(r, t, kinv * in.homographies[j]);
        for (size_t i : sub) {
            const rigcal_calib_point_t &pt = in.views[j].points[i];
            count++;
            if (!ok) {
                total += penalty;
                continue;
            }
            double xc[3], uv[2];
            for (int k = 0; k < 3; k++)
                xc[k] = r[3 * k] * pt.target[0] + r[3 * k + 1] * pt.target[1] + t[k];
            if (rigcal_camera_project(uv, nullptr, nullptr, &cam, xc) != RIGCAL_STATUS_OK) {
                total += penalty;
                continue;
            }
            double du = uv[0] - pt.uv[0], dv = uv[1] - pt.uv[1];
            total += loss_rho(in.loss, du * du + dv * dv);
        }
    }
    double v = count ? total / (double)count : 0;
    return std::isfinite(v) ? v : penalty;
}

} // namespace

rigcal_status_t global_search(rigcal_camera_t &out, GlobalReport &report, const GlobalInput &in)
{
    Ctx c;
    c.in = &in;
    const rigcal_camera_t &b = in.base;
    const double big = (double)(b.width > b.height ? b.width : b.height);
    std::vector<double> lo, hi, x;
    const bool fx_free = !(in.fixed & RIGCAL_CALIB_FIX_FX);
    const bool fy_free = !(in.fixed & RIGCAL_CALIB_FIX_FY) && !in.equal_aspect;
    const rigcal_camera_t *st = in.start;
    // Physical bounds from the image size: f in [0.2, 5] max(w, h) (fisheyes to long teles),
    // pixel aspect within [0.8, 1.25], principal point in the central half, k1 in [-1, 1].
    const double flo = std::log(0.2 * big), fhi = std::log(5 * big);
    auto add = [&](VarKind k, double l, double h, double x0) {
        c.kinds.push_back(k);
        lo.push_back(l);
        hi.push_back(h);
        x.push_back(std::fmin(h, std::fmax(l, x0)));
    };
    if (fx_free && (fy_free || in.equal_aspect)) {
        add(V_LOGF, flo, fhi, st ? 0.5 * std::log(st->fx * st->fy) : std::log(big));
        if (fy_free)
            add(V_LOGASPECT, std::log(0.8), std::log(1.25), st ? std::log(st->fy / st->fx) : 0);
    } else {
        if (fx_free)
            add(V_LOGFX, flo, fhi, st ? std::log(st->fx) : std::log(big));
        if (fy_free)
            add(V_LOGFY, flo, fhi, st ? std::log(st->fy) : std::log(big));
    }
    if (!(in.fixed & RIGCAL_CALIB_FIX_CX))
        add(V_CX, 0.25 * b.width, 0.75 * b.width, st ? st->cx : 0.5 * (b.width - 1));
    if (!(in.fixed & RIGCAL_CALIB_FIX_CY))
        add(V_CY, 0.25 * b.height, 0.75 * b.height, st ? st->cy : 0.5 * (b.height - 1));
    if (rigcal_model_dist_count(b.model) > 0 && !(in.fixed & RIGCAL_CALIB_FIX_K1))
        add(V_K1, -1, 1, st ? st->dist[0] : 0);
    report.n_vars = (int)x.size();
    report.evaluations = 0;
    if (x.empty()) {
        out = b;
        return RIGCAL_STATUS_OK;
    }
    const unsigned n = (unsigned)x.size();
    NloptGuard opt, local;
    opt.o = nlopt_create(nlopt_global_algorithm(in.algorithm), n);
    if (!opt.o)
        return RIGCAL_STATUS_NOMEM;
    // NLopt's random generator is its own global state; seeding it per call makes runs repeat.
    nlopt_srand((unsigned long)in.seed);
    nlopt_set_lower_bounds(opt.o, lo.data());
    nlopt_set_upper_bounds(opt.o, hi.data());
    nlopt_set_min_objective(opt.o, objective, &c);
    nlopt_set_maxeval(opt.o, in.max_evaluations);
    nlopt_set_xtol_rel(opt.o, 1e-6);
    if (in.algorithm == RIGCAL_CALIB_GLOBAL_MLSL_LDS) {
        local.o = nlopt_create(NLOPT_LN_BOBYQA, n);
        if (!local.o)
            return RIGCAL_STATUS_NOMEM;
        nlopt_set_xtol_rel(local.o, 1e-4);
        nlopt_set_maxeval(local.o, 100);
        nlopt_set_local_optimizer(opt.o, local.o);
    }
    double fmin = 0;
    nlopt_result r = nlopt_optimize(opt.o, x.data(), &fmin);
    report.evaluations = c.evaluations;
    report.cost = fmin;
    if (r < 0 && r != NLOPT_ROUNDOFF_LIMITED)
        return r == NLOPT_OUT_OF_MEMORY ? RIGCAL_STATUS_NOMEM : RIGCAL_STATUS_NOCONVERGE;
    camera_from_x(out, c, x.data());
    return RIGCAL_STATUS_OK;
}

nlopt_algorithm nlopt_global_algorithm(rigcal_calib_global_t a)
{
    switch (a) {
    case RIGCAL_CALIB_GLOBAL_DIRECT_L:
        return NLOPT_GN_DIRECT_L;
    case RIGCAL_CALIB_GLOBAL_ISRES:
        return NLOPT_GN_ISRES;
    case RIGCAL_CALIB_GLOBAL_MLSL_LDS:
        return NLOPT_G_MLSL_LDS;
    default:
        return NLOPT_GN_CRS2_LM;
    }
}

} // namespace rigcal_calib
