/* SPDX-License-Identifier: MIT */
/* Single-camera calibration: homography, Zhang's closed form, NLopt global stage, LM refinement. */
#ifndef RIGCAL_CALIB_H
#define RIGCAL_CALIB_H

#include <stddef.h>
#include <stdint.h>

#include "rigcal/camera.h"
#include "rigcal/export.h"
#include "rigcal/status.h"

#ifdef __cplusplus
extern "C" {
#endif

/* ---- Input -------------------------------------------------------------------------------------
 * One correspondence: a circle centre on the target plane (z = 0, mm) and the true image of that
 * centre (px, OpenCV's pixel convention), with the circle's id (reported back for outliers). */
typedef struct {
    double target[2]; /* x, y on the target, mm */
    double uv[2];     /* image of the centre, px */
    int32_t id;       /* the circle's id; any value, only reported back */
} rigcal_calib_point_t;

/* One image of the target. `points` is borrowed for the call. Every view of a calibration must
 * have the same width and height (> 0). */
typedef struct {
    const rigcal_calib_point_t *points;
    size_t n_points;
    int32_t width, height; /* image size, px */
} rigcal_calib_view_t;

/* ---- Parameters --------------------------------------------------------------------------------
 * Bit i of `fixed` fixes intrinsic i of camera.h's parameter vector
 * (fx fy cx cy skew | k1 k2 p1 p2 k3 | k4 k5 k6). */
#define RIGCAL_CALIB_FIX_FX (1u << 0)
#define RIGCAL_CALIB_FIX_FY (1u << 1)
#define RIGCAL_CALIB_FIX_CX (1u << 2)
#define RIGCAL_CALIB_FIX_CY (1u << 3)
#define RIGCAL_CALIB_FIX_SKEW (1u << 4)
#define RIGCAL_CALIB_FIX_K1 (1u << 5)
#define RIGCAL_CALIB_FIX_K2 (1u << 6)
#define RIGCAL_CALIB_FIX_P1 (1u << 7)
#define RIGCAL_CALIB_FIX_P2 (1u << 8)
#define RIGCAL_CALIB_FIX_K3 (1u << 9)
#define RIGCAL_CALIB_FIX_K4 (1u << 10)
#define RIGCAL_CALIB_FIX_K5 (1u << 11)
#define RIGCAL_CALIB_FIX_K6 (1u << 12)
#define RIGCAL_CALIB_FIX_FOCAL (RIGCAL_CALIB_FIX_FX | RIGCAL_CALIB_FIX_FY)
#define RIGCAL_CALIB_FIX_PRINCIPAL (RIGCAL_CALIB_FIX_CX | RIGCAL_CALIB_FIX_CY)

/* The name of intrinsic `index` ("fx", "k3"); never NULL ("?" out of range). */
RIGCAL_API const char *rigcal_calib_param_name(int index);

/* Parses a comma-separated list of parameter names ("k3,skew"; also "focal" = fx,fy and
 * "principal" = cx,cy) into fix bits, ORed into `*mask`. NOTFOUND (mask unchanged) for an unknown
 * name, INVAL for NULL arguments. */
RIGCAL_API rigcal_status_t rigcal_calib_fix_from_names(uint32_t *mask, const char *names);

typedef enum {
    RIGCAL_CALIB_LOSS_SQUARED = 0, /* plain least squares */
    RIGCAL_CALIB_LOSS_HUBER = 1,   /* quadratic below `loss_scale_px`, linear above */
    RIGCAL_CALIB_LOSS_CAUCHY = 2,  /* c^2 log(1 + r^2/c^2): outliers' influence falls to zero */
} rigcal_calib_loss_t;

/* The NLopt algorithms the global stage can use (see calib_global.cpp for the measurement). */
typedef enum {
    RIGCAL_CALIB_GLOBAL_NONE = 0,     /* no global stage: start from `initial` (or Zhang's seed) */
    RIGCAL_CALIB_GLOBAL_CRS2 = 1,     /* NLOPT_GN_CRS2_LM, controlled random search */
    RIGCAL_CALIB_GLOBAL_DIRECT_L = 2, /* NLOPT_GN_DIRECT_L */
    RIGCAL_CALIB_GLOBAL_ISRES = 3,    /* NLOPT_GN_ISRES */
    RIGCAL_CALIB_GLOBAL_MLSL_LDS = 4, /* NLOPT_G_MLSL_LDS, local NLOPT_LN_BOBYQA */
} rigcal_calib_global_t;

/* The local stage's solver. */
typedef enum {
    RIGCAL_CALIB_LOCAL_LM = 0,          /* Levenberg-Marquardt, pose blocks by Schur complement */
    RIGCAL_CALIB_LOCAL_NLOPT_LBFGS = 1, /* NLopt's NLOPT_LD_LBFGS on the same cost and gradient */
    RIGCAL_CALIB_LOCAL_NLOPT_SLSQP = 2, /* NLopt's NLOPT_LD_SLSQP, likewise */
} rigcal_calib_local_t;

typedef struct {
    rigcal_model_t model; /* default BROWN5 */
    uint32_t fixed;       /* RIGCAL_CALIB_FIX_* bits; default RIGCAL_CALIB_FIX_SKEW (skew = 0) */
    int32_t equal_aspect; /* nonzero: fit fx = fy as one parameter; default 0 */
    /* Starting values and the values of fixed parameters (NULL: fixed focal lengths are not
     * allowed, other fixed parameters are 0, principal point fixed at the image centre).
     * Borrowed for the call; its model must equal `model` and its size the views'. Default
     * NULL. With an initial camera the global stage still runs unless `global` is NONE. */
    const rigcal_camera_t *initial;
    int32_t closed_form_seed;       /* nonzero: start the global stage from Zhang's seed when it
                                       exists (>= 3 views, 2 with zero skew); 0: start blind.
                                       Default 1 */
    rigcal_calib_global_t global;   /* default CRS2 */
    int32_t global_max_evaluations; /* bound on cost evaluations; default 400 */
    int32_t global_points_per_view; /* points per view the global cost uses; default 12 */
    uint64_t global_seed;           /* NLopt's random seed, for repeatable runs; default 1 */
    rigcal_calib_loss_t loss;       /* default HUBER */
    double loss_scale_px;           /* the robust loss's scale, px; default 1.0 */
    /* A point is an outlier when its residual exceeds both outlier_sigmas times the robust
     * (MAD) residual scale and outlier_min_px; outliers are reported, then dropped and the fit
     * repeated. Defaults 5 and 0.5 px. outlier_sigmas <= 0 keeps every point. */
    double outlier_sigmas;
    double outlier_min_px;
    rigcal_calib_local_t local; /* default LM (see calib_solve.cpp for the measurement) */
    int32_t max_iterations;     /* LM iterations per pass (NLopt: 20 x as many evaluations);
                                   default 100 */
    rigcal_log_t log;           /* default: none */
} rigcal_calib_params_t;

/* Fills `params` with the defaults above. */
RIGCAL_API void rigcal_calib_params_init(rigcal_calib_params_t *params);

/* ---- Output ---------------------------------------------------------------------------------- */
typedef struct {
    double rt_camera_target[6]; /* the view's pose: X_camera = R X_target + t (mm) */
    double sigma_rt[6];         /* 1-sigma of the pose vector */
    double rms_px;              /* RMS reprojection error of its inliers, px */
    size_t n_points;            /* its points */
    size_t n_outliers;          /* of which flagged as outliers */
} rigcal_calib_view_result_t;

typedef struct {
    int32_t id;         /* the circle's id as given */
    int32_t view;       /* index of the view */
    double residual_px; /* |projection - detection| at the solution, px */
} rigcal_calib_outlier_t;

/* Wall time (CLOCK_MONOTONIC, ms) and counts of a calibration. */
typedef struct {
    double homography_ms, seed_ms, global_ms, local_ms, covariance_ms, total_ms;
    int32_t seed_ok;            /* nonzero: Zhang's closed form gave a seed */
    int32_t global_evaluations; /* cost evaluations of the global stage */
    int32_t local_iterations;   /* LM iterations, all passes */
    int32_t local_passes;       /* LM passes (a repeat after dropping outliers) */
} rigcal_calib_stats_t;

typedef struct {
    rigcal_camera_t camera;
    double sigma[RIGCAL_CAMERA_MAX_PARAMS]; /* 1-sigma per intrinsic (camera.h order); 0 for a
                                               fixed parameter, NaN beyond the model's count */
    double rms_px;                          /* RMS reprojection error over all inliers, px */
    double residual_sigma_px;               /* effective residual standard deviation the
                                               sigmas assume, px: Huber's (1981, sec. 7.6)
                                               sqrt(K^2 mean psi^2 / mean psi'^2) with the
                                               robust loss, the dof-corrected RMS per
                                               coordinate for the squared loss */
    size_t n_views, n_points;               /* as given */
    size_t n_outliers;                      /* total flagged (may exceed the report capacity) */
    int32_t undetermined_param;             /* DEGENERATE: the intrinsic the data cannot
                                               determine, or -1 */
    rigcal_calib_stats_t stats;
    char message[256]; /* what went wrong, naming it; "" on success */
} rigcal_calib_result_t;

/* Calibrates one camera from views of a planar target.
 *   result      required; on failure only `message` (and `undetermined_param`) is meaningful
 *   views_out   n_views entries, or NULL to skip
 *   outliers    room for `outlier_capacity` entries (NULL when 0); the first flagged outliers
 *               in view order; result->n_outliers tells how many there were in all
 *   covariance  N x N row-major (N = rigcal_model_param_count(model)) covariance of the
 *               intrinsics, px^2 etc.; rows and columns of fixed parameters are 0; NULL to skip
 *   params      NULL for the defaults
 * Stages: per-view homography (rigcal_calib_homography), Zhang's seed (>= 3 views), the NLopt
 * global stage over focal lengths, principal point and k1 with every view's pose in closed form,
 * then Levenberg-Marquardt over all free parameters and poses with the robust loss, outlier
 * rejection, and the covariance (J^T J at the solution times the effective residual variance
 * of the M-estimator, so the sigmas stay right where residuals reach the robust loss's tails).
 * Returns OK; INVAL (bad arguments, NaN detections, views of different sizes, an initial camera
 * that does not match, fixed focal lengths without `initial`); DEGENERATE (too few views or
 * points for the free parameters, collinear points in a view, all views parallel so the focal
 * length is unobservable, or a parameter the data cannot determine: undetermined_param names it);
 * NOCONVERGE; NOMEM; INTERNAL. Nothing but result->message is written unless OK. */
RIGCAL_API rigcal_status_t rigcal_calibrate(rigcal_calib_result_t *result,
                                            rigcal_calib_view_result_t *views_out,
                                            rigcal_calib_outlier_t *outliers,
                                            size_t outlier_capacity, double *covariance,
                                            const rigcal_calib_params_t *params,
                                            const rigcal_calib_view_t *views, size_t n_views);

/* ---- Stages callable alone ---------------------------------------------------------------------
 */

/* The homography H (row-major, H[8] = 1) with uv ~ H (x, y, 1) from n >= 4 correspondences
 * (`target_xy` and `uv` are n x 2 arrays): Hartley's normalised DLT (Hartley & Zisserman 2003,
 * alg. 4.2) then Levenberg-Marquardt on the image reprojection error (H&Z sec. 4.2.5, the
 * "gold standard" without target-side errors). `rms_px` (may be NULL) receives the RMS of the
 * image residual. INVAL for NULL or non-finite input or n < 4, DEGENERATE when three quarters
 * of the points are collinear or the solution is singular. */
RIGCAL_API rigcal_status_t rigcal_calib_homography(double homography[9], double *rms_px,
                                                   const double *target_xy, const double *uv,
                                                   size_t n);

/* Zhang's closed-form intrinsics (Zhang 2000, sec. 3.1 and appendix B) from n_views >= 3
 * pixel homographies (n_views 9-double arrays; 2 views suffice when zero_skew). `camera`
 * receives a PINHOLE camera of the given size (skew 0 when zero_skew). DEGENERATE when the
 * constraints are rank deficient (e.g. all planes parallel: "focal length unobservable") or
 * the solution is not a valid camera (B not positive definite). INVAL for bad arguments. */
RIGCAL_API rigcal_status_t rigcal_calib_zhang(rigcal_camera_t *camera, const double *homographies,
                                              size_t n_views, int32_t width, int32_t height,
                                              int zero_skew);

/* The pose of the target plane seen through `camera` from n >= 4 correspondences: the points
 * are undistorted into normalised coordinates, a homography H_n is fitted, decomposed
 * (Zhang 2000, sec. 3.1: r1 = l K^-1 h1, r2 = l K^-1 h2, t = l K^-1 h3; here K = I) with the
 * rotation projected onto SO(3) by SVD (Zhang's appendix C), then refined by Gauss-Newton on
 * the reprojection error through the full model over all points. Points the model cannot
 * undistort (past its fold-over) are left out of the closed form only. `rms_px` may be NULL.
 * INVAL, DEGENERATE (collinear points, target behind the camera), NOCONVERGE (fewer than 4
 * points can be undistorted). */
RIGCAL_API rigcal_status_t rigcal_calib_pose(double rt_camera_target[6], double *rms_px,
                                             const rigcal_camera_t *camera,
                                             const rigcal_calib_point_t *points, size_t n);

#ifdef __cplusplus
}
#endif

#endif
