// SPDX-License-Identifier: MIT
// Private pieces shared by the calibration sources: geometry helpers, the LM solver, the global
// stage.
#ifndef RIGCAL_CALIB_INTERNAL_HPP
#define RIGCAL_CALIB_INTERNAL_HPP

#include "rigcal/calib.h"

#include <Eigen/Dense>
#include <nlopt.h>

#include <array>
#include <cstdarg>
#include <cstdint>
#include <vector>

namespace rigcal_calib
{

using Mat3 = Eigen::Matrix3d;
using Pose = std::array<double, 6>;

// CLOCK_MONOTONIC, ms (the stats' wall times).
double monotonic_ms();

// Formats a failure into `message` (`capacity` bytes), logs it at ERROR as "`who`: message" and
// returns `st`.
rigcal_status_t vfail(char *message, size_t capacity, const rigcal_log_t *log, const char *who,
                      rigcal_status_t st, const char *fmt, va_list ap);

// Hartley's normalisation of n points (x, y at p[i * stride]): centroid to the origin, mean
// distance sqrt 2 (H&Z 2003, sec. 4.4.4).
Mat3 normaliser(const double *p, size_t n, size_t stride);

// Minimises f over the box [lo, hi] (n variables) from x with the global-stage `algorithm`: at
// most `max_evaluations`, relative x tolerance `xtol`, NLopt's generator seeded with `seed`
// (its own global state: seeding per call makes runs repeat); MLSL-LDS gets a BOBYQA local
// optimiser (100 evaluations, tolerance `local_xtol`). x and fmin receive the best point.
// OK, NOCONVERGE (NLopt failed), NOMEM.
rigcal_status_t nlopt_minimise(double *x, double &fmin, unsigned n, const double *lo,
                               const double *hi, rigcal_calib_global_t algorithm, nlopt_func f,
                               void *data, int max_evaluations, uint64_t seed, double xtol,
                               double local_xtol);

// Normalised DLT + LM refinement; see rigcal_calib_homography. `h` is row-major with h(2,2) = 1.
rigcal_status_t fit_homography(Mat3 &h, double *rms, const double *xy, const double *uv, size_t n,
                               size_t stride);

// Pose of the plane from a homography into normalised camera coordinates (K^-1 H), rotation
// projected onto SO(3) by SVD (Zhang 2000, sec. 3.1 and appendix C). False when H is singular.
bool pose_from_normalised_homography(Pose &rt, const Mat3 &hn);

// The same decomposition for the global stage: the rotation's first two columns are made
// orthonormal symmetrically (the bisector construction), without an SVD, for speed; returns R
// (row-major) and t directly. False when H is singular.
bool fast_pose_from_normalised_homography(double r[9], double t[3], const Mat3 &hn);

// Gauss-Newton/LM on one view's pose with the camera fixed, over the points flagged in `active`
// (NULL: all). Returns OK or DEGENERATE (a point behind the camera or a singular system).
rigcal_status_t refine_pose(Pose &rt, double *rms, const rigcal_camera_t &cam,
                            const rigcal_calib_point_t *pts, size_t n, const uint8_t *active,
                            int max_iterations);

// K as a 3x3 matrix (pinhole part of the camera).
Mat3 camera_matrix(const rigcal_camera_t &cam);

// ---- The joint problem ---------------------------------------------------------------------
struct Problem {
    const rigcal_calib_view_t *views = nullptr;
    size_t n_views = 0;
    std::vector<std::vector<uint8_t>> active; // per view, per point: 1 = used
    int n_params = 0;                         // model's intrinsic count
    std::vector<int> free;                    // free intrinsic indices (fy absent if tied)
    bool equal_aspect = false;
    rigcal_calib_loss_t loss = RIGCAL_CALIB_LOSS_HUBER;
    double loss_scale = 1.0;
};

struct State {
    rigcal_camera_t cam;
    std::vector<Pose> rt;
};

using RowJ = Eigen::Matrix<double, 2, Eigen::Dynamic, Eigen::RowMajor, 2, RIGCAL_CAMERA_MAX_PARAMS>;

// The 2 x free Jacobian (row-major into `jp`) of a projection w.r.t. the free intrinsics, from
// rigcal_camera_project's 2 x n_params `dparams` (fy tied to fx with equal aspect).
void free_jacobian(double *jp, const double *dparams, const Problem &p);

// `out` = `cam` with `delta` added to its free intrinsics; false if that is no valid camera.
bool add_free(rigcal_camera_t &out, const rigcal_camera_t &cam, const Problem &p,
              const double *delta);

// The outlier threshold on 2-D residual norms: `sigmas` robust sigmas (the median norm of
// Gaussian noise is Rayleigh distributed: median = sqrt(2 ln 2) sigma = 1.1774 sigma), at least
// `min_px`.
double outlier_threshold(std::vector<double> norms, double sigmas, double min_px);

// Robust loss rho(r^2) (so that rho = r^2 for the squared loss) and its IRLS weight rho'(r^2).
// The influence function of a 2-D residual r is psi(r) = rho'(r^2) r (the gradient of rho / 2).
double loss_rho(const Problem &p, double r2);
double loss_weight(const Problem &p, double r2);
// The trace of psi's 2 x 2 derivative d psi / d r at |r|^2 = r2: 2 inside the Huber's quadratic
// zone, c / |r| beyond it (psi there is c r / |r|: no radial derivative), 2 w^2 for Cauchy.
double loss_dpsi_trace(const Problem &p, double r2);

struct LmReport {
    int iterations = 0;
    double cost = 0;
    bool converged = false;
};

// ---- Block least squares: the solver shared by the mono and stereo fits ----------------------
// Parameters are a core (intrinsics; for a rig also the relative pose) and independent blocks of
// 6 (the target's pose per view), the structure bundle adjustment has.
using Mat6 = Eigen::Matrix<double, 6, 6>;
using Vec6 = Eigen::Matrix<double, 6, 1>;
using MatX6 = Eigen::Matrix<double, Eigen::Dynamic, 6>;

// The normal equations J^T W J, J^T W r in block form (Triggs et al., "Bundle adjustment - a
// modern synthesis", 2000, sec. 6.1): U core x core, W_j core x block j, V_j block j x block j.
struct Normal {
    Eigen::MatrixXd u;
    std::vector<MatX6> w;
    std::vector<Mat6> v;
    Eigen::VectorXd gi;
    std::vector<Vec6> gp;
    double cost = 0; // robust cost sum rho
    double ssr = 0;  // plain sum of squared residuals
    // For Huber's covariance: sum |psi(r)|^2, and of t and t^2 with t = tr(d psi / d r) / 2,
    // each residual's mean psi' per coordinate.
    double psi2 = 0, dpsi = 0, dpsi2 = 0;
    size_t n_points = 0;
    void reset(Eigen::Index core, size_t blocks);
};

// A problem the block solver can minimise. It keeps a current state and one candidate.
class BlockProblem
{
  public:
    virtual ~BlockProblem() = default;
    // The normal equations at the current state; robust = false gives plain least squares (for
    // the covariance). False when a residual cannot be evaluated (a point behind a camera).
    virtual bool build(Normal &ne, bool robust) const = 0;
    // Sets the candidate to the current state plus the step and returns its robust cost
    // (infinity when the step leaves the valid domain).
    virtual double try_step(const Eigen::VectorXd &core, const std::vector<Vec6> &blocks) = 0;
    // The last candidate becomes the current state.
    virtual void accept() = 0;
};

// Adds one residual `r`: its cost (robust under `loss`'s loss, or squared) and its terms of the
// normal equations with the IRLS weight (1 when not robust); `jc` its 2 x core Jacobian, `jb`
// its 2 x 6 Jacobian of block `block`.
template <typename JC, typename JB>
void accumulate(Normal &ne, size_t block, const JC &jc, const JB &jb, const Eigen::Vector2d &r,
                const Problem &loss, bool robust)
{
    const double r2 = r.squaredNorm();
    const double lw = loss_weight(loss, r2);
    const double wgt = robust ? lw : 1.0;
    ne.cost += robust ? loss_rho(loss, r2) : r2;
    ne.ssr += r2;
    ne.psi2 += lw * lw * r2;
    const double t = 0.5 * loss_dpsi_trace(loss, r2);
    ne.dpsi += t;
    ne.dpsi2 += t * t;
    ne.n_points++;
    ne.u.noalias() += wgt * jc.transpose() * jc;
    ne.w[block].noalias() += wgt * jc.transpose() * jb;
    ne.v[block].noalias() += wgt * jb.transpose() * jb;
    ne.gi.noalias() += wgt * jc.transpose() * r;
    ne.gp[block].noalias() += wgt * jb.transpose() * r;
}

// Levenberg-Marquardt (Marquardt's diagonal damping) with the blocks eliminated by the Schur
// complement. OK, NOCONVERGE (iteration limit with the cost still falling), DEGENERATE (no
// valid start).
rigcal_status_t lm_blocks(BlockProblem &bp, LmReport &report, int max_iterations);

struct BlockCovariance {
    Eigen::MatrixXd core;        // core x core
    std::vector<Mat6> block;     // per block
    double sigma2 = 0;           // effective residual variance per coordinate (see below)
    int undetermined_core = -1;  // core index the data cannot determine
    int undetermined_block = -1; // block the data cannot determine
};

// The M-estimator's residual variance factor in Huber's covariance (Huber, "Robust
// Statistics", 1981, sec. 7.6, eq. 6.5 with the bias correction K of eq. 6.6), over the
// n = 2 n_points residual coordinates of `ne` with p = n - dof parameters:
//   s^2 = K^2 [sum psi^2 / (n - p)] / [sum psi' / n]^2,  K = 1 + (p / n) var(psi') / mean(psi')^2,
// so that Cov = s^2 (J^T J)^-1. For the squared loss (and for Huber when no residual leaves
// its quadratic zone) psi' = 1, K = 1 and s^2 = ssr / dof, the least-squares estimate.
// 0 when dof <= 0 or no residual has a positive psi'.
double huber_sigma2(const Normal &ne, double dof);

// s^2 (J^T J)^-1 from plain normal equations `ne` (built with robust = false), s^2 =
// huber_sigma2(ne, dof) or `sigma2` when that is >= 0; the core block is the inverse of the
// Schur complement. DEGENERATE (an undetermined index set) when a Jacobi-scaled block has a
// relative eigenvalue below 1e-12, or dof <= 0.
rigcal_status_t block_covariance(BlockCovariance &c, const Normal &ne, double dof,
                                 double sigma2 = -1);

// Levenberg-Marquardt (Marquardt's diagonal damping) over the free intrinsics and every pose,
// with the pose blocks eliminated by the Schur complement. Returns OK, NOCONVERGE (iteration
// limit with the cost still falling), DEGENERATE (no valid start: a point behind the camera).
rigcal_status_t lm_solve(State &s, LmReport &report, const Problem &p, int max_iterations);

// The same problem minimised by an NLopt gradient method (NLOPT_LD_LBFGS or NLOPT_LD_SLSQP,
// passed as `algorithm`), with the analytic gradient 2 J^T W r and every variable scaled by
// the square root of its normal-equation diagonal at the start. For the comparison with
// lm_solve; OK, NOCONVERGE (NLopt failed), DEGENERATE (no valid start).
rigcal_status_t nlopt_local_solve(State &s, LmReport &report, const Problem &p, int algorithm,
                                  int max_evaluations);

struct Covariance {
    Eigen::MatrixXd intrinsics; // free x free
    std::vector<Eigen::Matrix<double, 6, 6>> pose;
    double sigma2 = 0;          // effective residual variance per coordinate, px^2
    int undetermined = -1;      // intrinsic index the data cannot determine
    int undetermined_view = -1; // view whose pose it cannot determine
};

// Covariance at the solution: s^2 (J^T J)^-1 over the active points with Huber's s^2 for the
// robust loss (huber_sigma2) or the given `sigma2` when >= 0, the intrinsic block from the
// inverse of the Schur complement. DEGENERATE (undetermined set) when a Jacobi-scaled block has
// a relative eigenvalue below 1e-12, or too few residuals.
rigcal_status_t covariance(Covariance &c, const State &s, const Problem &p, double sigma2 = -1);

// ---- The global stage ------------------------------------------------------------------------
struct GlobalInput {
    const rigcal_calib_view_t *views = nullptr;
    size_t n_views = 0;
    std::vector<Mat3> homographies;          // pixel homographies, one per view
    std::vector<std::vector<size_t>> subset; // per view, the points the cost uses
    rigcal_camera_t base;                    // fixed values and the model
    uint32_t fixed = 0;
    bool equal_aspect = false;
    const rigcal_camera_t *start = nullptr; // Zhang's seed or the caller's guess, may be NULL
    rigcal_calib_global_t algorithm = RIGCAL_CALIB_GLOBAL_CRS2;
    int max_evaluations = 1500;
    uint64_t seed = 1;
    Problem loss; // only the loss fields are used
};

struct GlobalReport {
    int evaluations = 0;
    int n_vars = 0;
    double cost = 0;
};

// Searches focal lengths, principal point and k1 (those free) inside the physical bounds; the
// camera `out` receives the best point. OK, NOCONVERGE (NLopt failed), NOMEM.
rigcal_status_t global_search(rigcal_camera_t &out, GlobalReport &report, const GlobalInput &in);

} // namespace rigcal_calib

#endif
