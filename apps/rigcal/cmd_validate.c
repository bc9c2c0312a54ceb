/* SPDX-License-Identifier: MIT */
/* rigcal validate: how far a calibration can be trusted. Monte Carlo under injected noise
 * against the covariance, a known parameter freed, leave-one-view-out and point subsets. */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "calib_input.h"
#include "cli.h"
#include "rigcal/calib.h"
#include "rigcal/camera.h"
#include "rigcal/rigfile.h"
#include "svg.h"

#define CMD "validate"
#define NP RIGCAL_CAMERA_MAX_PARAMS
#define MAX_LEVELS 16

static const char help[] =
    "usage: rigcal validate --target SPEC [OPTIONS] IMAGE...\n"
    "       rigcal validate --target SPEC --detections FILE.jsonl [OPTIONS]\n"
    "\n"
    "Fits the camera as 'rigcal calibrate' does (same options), then tests how far the fit\n"
    "can be trusted:\n"
    "  noise    re-solves with Gaussian and uniform noise of standard deviation sigma added to\n"
    "           every detection (both coordinates), many trials per sigma, and prints the\n"
    "           spread (standard deviation over the trials) of every free parameter and of the\n"
    "           projected centres beside what the covariance predicts at that sigma\n"
    "  known    frees a parameter that is known and reports how well it is recovered: the\n"
    "           focal length (--focal PX --free focal), or every parameter of a reference\n"
    "           camera file (--reference FILE) with the projection difference over the image\n"
    "  loo      leave-one-view-out: refits without view i, finds view i's pose with the refit\n"
    "           camera and prints the RMS of its points (needs at least 3 views)\n"
    "  subsets  refits from random fractions of each view's points and predicts the others\n"
    "\n" CALIB_HELP_OPTIONS "validation:\n"
    "  --tests LIST         noise, known, loo, subsets (comma-separated; default noise, loo,\n"
    "                       subsets, and known when --free focal or --reference says what)\n"
    "  --sigmas LIST        noise levels, px (default 0.1,0.2,0.5,1,2)\n"
    "  --trials N           trials per noise level and kind (default 50)\n"
    "  --noise LIST         gaussian, uniform (default both; uniform noise of standard\n"
    "                       deviation sigma is uniform on +-sigma sqrt 3)\n"
    "  --fractions LIST     point fractions of the subsets test (default 0.25,0.5,0.75)\n"
    "  --subset-trials N    trials per fraction (default 20)\n"
    "  --reference FILE     a camera file to compare the fit with (test 'known')\n"
    "  --seed N             the noise and subsets' random seed (default 1): the same seed\n"
    "                       gives the same output\n"
    "  --svg FILE           writes an SVG: parameter spread against noise level (measured\n"
    "                       and predicted) and the fit's residual vectors over the image\n"
    "  -v, --verbose        the library's log on stderr\n"
    "  -h, --help           this text\n"
    "\n"
    "A progress line goes to stderr on a terminal, the tables to stdout.\n"
    "\n"
    "exit status: 0 every test ran; 1 some trials or refits failed (counted in the tables);\n"
    "2 bad command line; 3 an input cannot be read or is malformed; 4 the fit itself failed,\n"
    "too few views for leave-one-view-out, or the SVG cannot be written.\n";

enum {
    OPT_TESTS = CALIB_OPT_END_,
    OPT_SIGMAS,
    OPT_TRIALS,
    OPT_NOISE,
    OPT_FRACTIONS,
    OPT_SUBSET_TRIALS,
    OPT_REFERENCE,
    OPT_SEED,
    OPT_SVG,
};

static const struct option longopts[] = {
    CALIB_LONGOPTS,
    {"tests", required_argument, NULL, OPT_TESTS},
    {"sigmas", required_argument, NULL, OPT_SIGMAS},
    {"trials", required_argument, NULL, OPT_TRIALS},
    {"noise", required_argument, NULL, OPT_NOISE},
    {"fractions", required_argument, NULL, OPT_FRACTIONS},
    {"subset-trials", required_argument, NULL, OPT_SUBSET_TRIALS},
    {"reference", required_argument, NULL, OPT_REFERENCE},
    {"seed", required_argument, NULL, OPT_SEED},
    {"svg", required_argument, NULL, OPT_SVG},
    {"verbose", no_argument, NULL, 'v'},
    {"help", no_argument, NULL, 'h'},
    {NULL, 0, NULL, 0},
};

enum { TEST_NOISE = 1, TEST_KNOWN = 2, TEST_LOO = 4, TEST_SUBSETS = 8 };
enum { NOISE_GAUSS = 1, NOISE_UNIFORM = 2 };

/* ---- Random numbers: splitmix64 (Steele, Lea, Flood 2014), Box-Muller for Gaussians. ---- */
typedef struct {
    uint64_t s;
} rng_t;

static double rng_uniform(rng_t *r)
{
    uint64_t z = (r->s += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    z ^= z >> 31;
    return (double)(z >> 11) * 0x1.0p-53;
}

static double rng_gauss(rng_t *r)
{
    const double u1 = 1 - rng_uniform(r), u2 = rng_uniform(r);
    return sqrt(-2 * log(u1)) * cos(2 * M_PI * u2);
}

/* ---- Views as the library takes them, over a flat copy of the points ---------------------- */
typedef struct {
    rigcal_calib_view_t *cv;
    rigcal_calib_point_t *pts; /* every view's points, in order */
    size_t *first;             /* index of view j's first point in pts */
    size_t n_views, n_points;
} flat_t;

static int flat_make(flat_t *f, const views_t *vs)
{
    memset(f, 0, sizeof *f);
    f->n_views = vs->n;
    for (size_t j = 0; j < vs->n; j++)
        f->n_points += vs->v[j].n_points;
    f->cv = calloc(vs->n + 1, sizeof *f->cv);
    f->pts = calloc(f->n_points + 1, sizeof *f->pts);
    f->first = calloc(vs->n + 1, sizeof *f->first);
    if (!f->cv || !f->pts || !f->first)
        return -1;
    size_t k = 0;
    for (size_t j = 0; j < vs->n; j++) {
        f->first[j] = k;
        memcpy(&f->pts[k], vs->v[j].points, vs->v[j].n_points * sizeof *f->pts);
        f->cv[j] =
            (rigcal_calib_view_t){&f->pts[k], vs->v[j].n_points, vs->v[j].width, vs->v[j].height};
        k += vs->v[j].n_points;
    }
    f->first[vs->n] = k;
    return 0;
}

static void flat_free(flat_t *f)
{
    free(f->cv);
    free(f->pts);
    free(f->first);
    memset(f, 0, sizeof *f);
}

/* ---- The covariance of the whole problem, for the spread of the projected centres ----------
 * The library reports the intrinsics' covariance; the projected centres also depend on the
 * poses and on their correlation with the intrinsics. J is built here from the analytic
 * projection Jacobians (free intrinsics, fx = fy merged with equal_aspect, then 6 per view),
 * C = (J^T J)^-1 at unit residual sigma, and each centre's predicted variance is
 * g_u^T C g_u + g_v^T C g_v with g its rows of J (Hartley & Zisserman 2003, sec. 5.2.3). */
typedef struct {
    double *centre_sd; /* per point, sqrt(var u + var v) at sigma 1 px */
} prediction_t;

static int free_params(int *idx, const rigcal_calib_params_t *prm)
{
    int n = 0;
    const int np = rigcal_model_param_count(prm->model);
    for (int k = 0; k < np; k++)
        if (!(prm->fixed & (1u << k)) && !(prm->equal_aspect && k == 1))
            idx[n++] = k;
    return n;
}

/* Row pair of J for one point: 2 x P into g (zeroed first). */
static void jacobian_rows(double *g, size_t P, const int *fidx, int nf, size_t view,
                          const rigcal_camera_t *cam, const double rt[6],
                          const rigcal_calib_point_t *q, int equal_aspect)
{
    double uv[2], d_rt[12], d_par[2 * NP];
    const double X[3] = {q->target[0], q->target[1], 0};
    const int np = rigcal_model_param_count(cam->model);
    memset(g, 0, 2 * P * sizeof *g);
    rigcal_camera_project_pose(uv, d_rt, NULL, d_par, cam, rt, X);
    for (int r = 0; r < 2; r++) {
        for (int a = 0; a < nf; a++) {
            g[r * P + (size_t)a] = d_par[r * np + fidx[a]];
            if (equal_aspect && fidx[a] == 0)
                g[r * P + (size_t)a] += d_par[r * np + 1];
        }
        for (int a = 0; a < 6; a++)
            g[r * P + (size_t)nf + 6 * view + (size_t)a] = d_rt[r * 6 + a];
    }
}

static int predict(prediction_t *out, const rigcal_calib_result_t *res,
                   const rigcal_calib_view_result_t *vr, const flat_t *f,
                   const rigcal_calib_params_t *prm)
{
    int fidx[NP];
    const int nf = free_params(fidx, prm);
    const size_t P = (size_t)nf + 6 * f->n_views;
    double *A = calloc(P * P, sizeof *A), *g = calloc(2 * P, sizeof *g);
    out->centre_sd = calloc(f->n_points + 1, sizeof *out->centre_sd);
    int rc = -1;
    if (!A || !g || !out->centre_sd)
        goto done;
    for (size_t j = 0; j < f->n_views; j++)
        for (size_t i = f->first[j]; i < f->first[j + 1]; i++) {
            jacobian_rows(g, P, fidx, nf, j, &res->camera, vr[j].rt_camera_target, &f->pts[i],
                          prm->equal_aspect);
            for (int r = 0; r < 2; r++)
                for (size_t a = 0; a < P; a++) {
                    const double ga = g[r * P + a];
                    if (ga == 0)
                        continue;
                    for (size_t b = 0; b < P; b++)
                        A[a * P + b] += ga * g[r * P + b];
                }
        }
    /* In-place Cholesky A = L L^T, then A^-1 = L^-T L^-1 column by column. */
    for (size_t k = 0; k < P; k++) {
        double d = A[k * P + k];
        for (size_t m = 0; m < k; m++)
            d -= A[k * P + m] * A[k * P + m];
        if (!(d > 1e-300))
            goto done;
        A[k * P + k] = sqrt(d);
        for (size_t i = k + 1; i < P; i++) {
            double s = A[i * P + k];
            for (size_t m = 0; m < k; m++)
                s -= A[i * P + m] * A[k * P + m];
            A[i * P + k] = s / A[k * P + k];
        }
    }
    double *inv = calloc(P * P, sizeof *inv), *col = calloc(P, sizeof *col);
    if (!inv || !col) {
        free(inv);
        free(col);
        goto done;
    }
    for (size_t c = 0; c < P; c++) {
        for (size_t i = 0; i < P; i++) { /* L y = e_c */
            double s = i == c;
            for (size_t m = 0; m < i; m++)
                s -= A[i * P + m] * col[m];
            col[i] = s / A[i * P + i];
        }
        for (size_t i = P; i-- > 0;) { /* L^T x = y */
            double s = col[i];
            for (size_t m = i + 1; m < P; m++)
                s -= A[m * P + i] * col[m];
            col[i] = s / A[i * P + i];
        }
        for (size_t i = 0; i < P; i++)
            inv[i * P + c] = col[i];
    }
    for (size_t j = 0; j < f->n_views; j++)
        for (size_t i = f->first[j]; i < f->first[j + 1]; i++) {
            jacobian_rows(g, P, fidx, nf, j, &res->camera, vr[j].rt_camera_target, &f->pts[i],
                          prm->equal_aspect);
            double var = 0;
            for (int r = 0; r < 2; r++)
                for (size_t a = 0; a < P; a++) {
                    const double ga = g[r * P + a];
                    if (ga == 0)
                        continue;
                    for (size_t b = 0; b < P; b++)
                        var += ga * inv[a * P + b] * g[r * P + b];
                }
            out->centre_sd[i] = sqrt(fmax(var, 0));
        }
    free(inv);
    free(col);
    rc = 0;
done:
    free(A);
    free(g);
    return rc;
}

/* ---- Running sums ------------------------------------------------------------------------- */
typedef struct {
    double sum[NP], sum2[NP];
    double *cu, *cv, *cu2, *cv2; /* per point: projected centre sums */
    int n, failed;
} spread_t;

static int spread_init(spread_t *s, size_t n_points)
{
    memset(s, 0, sizeof *s);
    s->cu = calloc(n_points + 1, sizeof *s->cu);
    s->cv = calloc(n_points + 1, sizeof *s->cv);
    s->cu2 = calloc(n_points + 1, sizeof *s->cu2);
    s->cv2 = calloc(n_points + 1, sizeof *s->cv2);
    return s->cu && s->cv && s->cu2 && s->cv2 ? 0 : -1;
}

static void spread_free(spread_t *s)
{
    free(s->cu);
    free(s->cv);
    free(s->cu2);
    free(s->cv2);
}

/* Adds one trial: its intrinsics and (when vr is given) every point of `base` projected
 * through it. Sums are of differences from `ref`, to keep the variance numerically sound. */
static void spread_add(spread_t *s, const rigcal_calib_result_t *r,
                       const rigcal_calib_view_result_t *vr, const flat_t *base,
                       const rigcal_camera_t *ref, const rigcal_calib_view_result_t *ref_vr)
{
    double v[NP], v0[NP];
    size_t n = 0;
    rigcal_camera_get_params(v, NP, &n, &r->camera);
    rigcal_camera_get_params(v0, NP, &n, ref);
    for (size_t k = 0; k < n; k++) {
        s->sum[k] += v[k] - v0[k];
        s->sum2[k] += (v[k] - v0[k]) * (v[k] - v0[k]);
    }
    for (size_t j = 0; vr && j < base->n_views; j++)
        for (size_t i = base->first[j]; i < base->first[j + 1]; i++) {
            const double X[3] = {base->pts[i].target[0], base->pts[i].target[1], 0};
            double uv[2], uv0[2];
            rigcal_camera_project_pose(uv, NULL, NULL, NULL, &r->camera, vr[j].rt_camera_target, X);
            rigcal_camera_project_pose(uv0, NULL, NULL, NULL, ref, ref_vr[j].rt_camera_target, X);
            const double du = uv[0] - uv0[0], dv = uv[1] - uv0[1];
            s->cu[i] += du;
            s->cv[i] += dv;
            s->cu2[i] += du * du;
            s->cv2[i] += dv * dv;
        }
    s->n++;
}

static double sd_of(double sum, double sum2, int n)
{
    if (n < 2)
        return NAN;
    const double m = sum / n;
    return sqrt(fmax(0, (sum2 / n - m * m) * n / (n - 1)));
}

/* RMS over the points of each projected centre's spread (sqrt of var u + var v). */
static double spread_centres(const spread_t *s, size_t n_points)
{
    double acc = 0;
    for (size_t i = 0; i < n_points; i++) {
        const double su = sd_of(s->cu[i], s->cu2[i], s->n), sv = sd_of(s->cv[i], s->cv2[i], s->n);
        acc += su * su + sv * sv;
    }
    return sqrt(acc / (double)n_points);
}

static void progress(const char *what, int i, int n)
{
    if (isatty(2))
        fprintf(stderr, "\rrigcal %s: %s: %d/%d ", CMD, what, i, n);
}

static void progress_done(void)
{
    if (isatty(2))
        fputc('\n', stderr);
}

/* ---- Test (a): noise ----------------------------------------------------------------------- */
typedef struct {
    int n_levels;
    double sigma[MAX_LEVELS];
    /* [kind][level][param]; kind 0 gaussian, 1 uniform; param NP = the projected centres */
    double measured[2][MAX_LEVELS][NP + 1];
    double predicted[2][MAX_LEVELS][NP + 1];
    int ok[2][MAX_LEVELS], failed[2][MAX_LEVELS];
} noise_table_t;

static int test_noise(noise_table_t *t, const rigcal_calib_result_t *base,
                      const rigcal_calib_view_result_t *base_vr, const flat_t *f,
                      const rigcal_calib_params_t *prm, const prediction_t *pred, int kinds,
                      int trials, uint64_t seed)
{
    /* A working copy of the views whose points get the noise. */
    rigcal_calib_point_t *pts = calloc(f->n_points + 1, sizeof *pts);
    rigcal_calib_view_t *cv = calloc(f->n_views + 1, sizeof *cv);
    rigcal_calib_view_result_t *vr = calloc(f->n_views + 1, sizeof *vr);
    spread_t s;
    int failures = 0;
    if (!pts || !cv || !vr || spread_init(&s, f->n_points) != 0) {
        free(pts);
        free(cv);
        free(vr);
        spread_free(&s);
        return -1;
    }
    for (size_t j = 0; j < f->n_views; j++) {
        cv[j] = f->cv[j];
        cv[j].points = &pts[f->first[j]];
    }
    const int np = rigcal_model_param_count(prm->model);
    /* The predicted spread is the covariance the library reports on the noisy data (its
     * sigmas, averaged over the trials): with a robust loss the M-estimator's variance is not
     * proportional to sigma once residuals reach the loss's tails, so it cannot be scaled from
     * the base fit. A trial's data carry the base residuals too, of sigma s_b; only the injected
     * part varies between trials, so the share sigma / sqrt(sigma^2 + s_b^2) of the reported
     * sigma is the prediction (exact for least squares). The centres use this program's
     * J^T J at unit sigma times the trials' mean effective residual sigma. */
    double centre_unit = 0;
    for (size_t i = 0; i < f->n_points; i++)
        centre_unit += pred->centre_sd[i] * pred->centre_sd[i];
    centre_unit = sqrt(centre_unit / (double)f->n_points);
    const double sb = base->residual_sigma_px;
    for (int kind = 0; kind < 2; kind++) {
        if (!(kinds & (kind ? NOISE_UNIFORM : NOISE_GAUSS)))
            continue;
        for (int l = 0; l < t->n_levels; l++) {
            /* Every level and kind has its own stream: adding a level changes no other. */
            rng_t rng = {seed ^ (0x51ed270b27a0f1ull * (uint64_t)(2 * l + kind + 1))};
            spread_free(&s);
            spread_init(&s, f->n_points);
            double sig_sum[NP] = {0}, res_sum = 0;
            char what[64];
            snprintf(what, sizeof what, "noise: %s sigma %g px", kind ? "uniform" : "gaussian",
                     t->sigma[l]);
            for (int tr = 0; tr < trials; tr++) {
                progress(what, tr + 1, trials);
                const double a = t->sigma[l] * sqrt(3.0);
                for (size_t i = 0; i < f->n_points; i++) {
                    pts[i] = f->pts[i];
                    for (int c = 0; c < 2; c++)
                        pts[i].uv[c] +=
                            kind ? a * (2 * rng_uniform(&rng) - 1) : t->sigma[l] * rng_gauss(&rng);
                }
                rigcal_calib_result_t r;
                if (rigcal_calibrate(&r, vr, NULL, 0, NULL, prm, cv, f->n_views) !=
                    RIGCAL_STATUS_OK) {
                    t->failed[kind][l]++;
                    failures++;
                    continue;
                }
                spread_add(&s, &r, vr, f, &base->camera, base_vr);
                for (int k = 0; k < np; k++)
                    sig_sum[k] += r.sigma[k];
                res_sum += r.residual_sigma_px;
            }
            t->ok[kind][l] = s.n;
            const double share = t->sigma[l] / sqrt(t->sigma[l] * t->sigma[l] + sb * sb);
            for (int k = 0; k < np; k++) {
                t->measured[kind][l][k] = sd_of(s.sum[k], s.sum2[k], s.n);
                t->predicted[kind][l][k] = s.n > 0 ? sig_sum[k] / s.n * share : NAN;
            }
            t->measured[kind][l][NP] = spread_centres(&s, f->n_points);
            t->predicted[kind][l][NP] = s.n > 0 ? centre_unit * res_sum / s.n * share : NAN;
        }
    }
    progress_done();
    spread_free(&s);
    free(pts);
    free(cv);
    free(vr);
    return failures;
}

static void print_noise(const noise_table_t *t, const rigcal_calib_params_t *prm, int kinds,
                        int trials)
{
    int fidx[NP];
    const int nf = free_params(fidx, prm);
    printf("\n(a) noise added to the detections, %d trials per level: spread = standard deviation "
           "over the trials, (predicted) = the covariance at that sigma\n",
           trials);
    for (int kind = 0; kind < 2; kind++) {
        if (!(kinds & (kind ? NOISE_UNIFORM : NOISE_GAUSS)))
            continue;
        printf("%s noise%s\n%-8s", kind ? "uniform" : "gaussian",
               kind ? " (uniform on +-sigma sqrt 3)" : "", "sigma");
        for (int l = 0; l < t->n_levels; l++)
            printf(" %20g", t->sigma[l]);
        printf("\n%-8s", "trials");
        for (int l = 0; l < t->n_levels; l++) {
            char c[32];
            snprintf(c, sizeof c, "%d ok, %d failed", t->ok[kind][l], t->failed[kind][l]);
            printf(" %20s", c);
        }
        putchar('\n');
        double worst = 0;
        for (int a = 0; a <= nf; a++) {
            const int k = a < nf ? fidx[a] : NP;
            printf("%-8s", k < NP ? rigcal_calib_param_name(k) : "centres");
            for (int l = 0; l < t->n_levels; l++) {
                char c[48];
                snprintf(c, sizeof c, "%.3g (%.3g)", t->measured[kind][l][k],
                         t->predicted[kind][l][k]);
                printf(" %20s", c);
                const double ratio = t->measured[kind][l][k] / t->predicted[kind][l][k];
                if (isfinite(ratio))
                    worst = fmax(worst, fabs(ratio - 1));
            }
            putchar('\n');
        }
        printf("%-8s", "ratio");
        for (int l = 0; l < t->n_levels; l++) {
            double lo = INFINITY, hi = 0;
            for (int a = 0; a <= nf; a++) {
                const int k = a < nf ? fidx[a] : NP;
                const double ratio = t->measured[kind][l][k] / t->predicted[kind][l][k];
                if (isfinite(ratio)) {
                    lo = fmin(lo, ratio);
                    hi = fmax(hi, ratio);
                }
            }
            char c[32];
            snprintf(c, sizeof c, "%.2f..%.2f", lo, hi);
            printf(" %20s", c);
        }
        printf("\n%s agreement: worst |spread/predicted - 1| = %.3f\n",
               kind ? "uniform" : "gaussian", worst);
    }
}

/* ---- Test (b): a known parameter ------------------------------------------------------------ */

/* RMS and largest difference between the projections of `a` and `b` over a grid of pixels
 * (every 8 px): each pixel unprojected through `b`, the ray projected through `a`. */
static void projection_difference(double *rms, double *max, const rigcal_camera_t *a,
                                  const rigcal_camera_t *b)
{
    double s2 = 0, mx = 0;
    size_t n = 0;
    for (int y = 0; y < b->height; y += 8)
        for (int x = 0; x < b->width; x += 8) {
            const double uv[2] = {x, y};
            double nrm[2], p[2];
            if (rigcal_camera_unproject(nrm, NULL, b, uv) != RIGCAL_STATUS_OK)
                continue;
            const double X[3] = {nrm[0], nrm[1], 1};
            if (rigcal_camera_project(p, NULL, NULL, a, X) != RIGCAL_STATUS_OK)
                continue;
            const double e = hypot(p[0] - uv[0], p[1] - uv[1]);
            s2 += e * e;
            mx = fmax(mx, e);
            n++;
        }
    *rms = n ? sqrt(s2 / (double)n) : NAN;
    *max = mx;
}

static int test_known(const rigcal_calib_result_t *base, const rigcal_calib_params_t *prm,
                      double known_focal, const char *reference)
{
    printf("\n(b) known parameters, fitted freely\n");
    const rigcal_camera_t *c = &base->camera;
    if (!isnan(known_focal)) {
        printf("known focal length %.6g px:\n", known_focal);
        for (int k = 0; k < 2; k++) {
            if (prm->fixed & (1u << k))
                continue; /* --free fx or fy alone: the other stays at the known value */
            const double v = k ? c->fy : c->fx, e = v - known_focal;
            printf("  %s %.6f px, sigma %.4g: error %+.4f px = %+.2f sigma\n",
                   rigcal_calib_param_name(k), v, base->sigma[k], e, e / base->sigma[k]);
        }
    }
    if (!reference)
        return 0;
    rigcal_camera_t ref;
    rigcal_file_error_t err;
    if (rigcal_camera_file_load(&ref, NULL, &err, reference) != RIGCAL_STATUS_OK)
        return cli_error(CLI_EXIT_INPUT, CMD, "%s", err.message);
    if (ref.width != c->width || ref.height != c->height)
        return cli_error(CLI_EXIT_INPUT, CMD, "%s: a %dx%d camera, the views are %dx%d", reference,
                         (int)ref.width, (int)ref.height, (int)c->width, (int)c->height);
    double a[NP] = {0}, b[NP] = {0};
    size_t na = 0, nb = 0;
    rigcal_camera_get_params(a, NP, &na, c);
    rigcal_camera_get_params(b, NP, &nb, &ref);
    printf("reference camera %s (%s):\n  %-6s %16s %16s %12s %10s %8s\n", reference,
           rigcal_model_name(ref.model), "param", "reference", "fitted", "difference", "sigma",
           "sigmas");
    for (size_t k = 0; k < na; k++) {
        const double rv = k < nb ? b[k] : 0, d = a[k] - rv;
        if (prm->fixed & (1u << k))
            printf("  %-6s %16.8g %16.8g %12.4g %10s\n", rigcal_calib_param_name((int)k), rv, a[k],
                   d, "fixed");
        else
            printf("  %-6s %16.8g %16.8g %12.4g %10.4g %+8.2f\n", rigcal_calib_param_name((int)k),
                   rv, a[k], d, base->sigma[k], d / base->sigma[k]);
    }
    double rms, max;
    projection_difference(&rms, &max, c, &ref);
    printf("  projection difference over the image (every 8 px, no rotation fitted): rms %.4f px, "
           "max %.4f px\n",
           rms, max);
    return 0;
}

/* ---- Test (c): leave one view out, point subsets ------------------------------------------ */

/* RMS residual of view j's points seen through `cam` from a pose fitted to them. */
static double predict_view(const rigcal_camera_t *cam, const rigcal_calib_view_t *v)
{
    double rt[6], rms = NAN;
    if (rigcal_calib_pose(rt, &rms, cam, v->points, v->n_points) != RIGCAL_STATUS_OK)
        return NAN;
    return rms;
}

static int test_loo(const rigcal_calib_result_t *base, const rigcal_calib_view_result_t *base_vr,
                    const flat_t *f, const views_t *vs, const rigcal_calib_params_t *prm)
{
    rigcal_calib_view_t *cv = calloc(f->n_views + 1, sizeof *cv);
    if (!cv)
        return -1;
    printf("\n(c) leave one view out: refit without the view, its pose from the refit camera, "
           "the RMS of its points\n%-4s %-28s %6s %10s %12s %12s %12s  %s\n",
           "view", "source", "points", "in fit px", "left out px", "refit rms px", "fx change",
           "status");
    int failures = 0;
    double s_in = 0, s_out = 0, worst = 0;
    int n_ok = 0, worst_view = -1;
    for (size_t i = 0; i < f->n_views; i++) {
        progress("leave one view out", (int)i + 1, (int)f->n_views);
        size_t m = 0;
        for (size_t j = 0; j < f->n_views; j++)
            if (j != i)
                cv[m++] = f->cv[j];
        rigcal_calib_result_t r;
        rigcal_status_t st = rigcal_calibrate(&r, NULL, NULL, 0, NULL, prm, cv, m);
        const double out = st == RIGCAL_STATUS_OK ? predict_view(&r.camera, &f->cv[i]) : NAN;
        if (st != RIGCAL_STATUS_OK || isnan(out)) {
            if (isatty(2))
                fputc('\n', stderr);
            printf("%-4zu %-28.28s %6zu %10.4f %12s %12s %12s  failed: %s\n", i, vs->v[i].name,
                   f->cv[i].n_points, base_vr[i].rms_px, "-", "-", "-",
                   st != RIGCAL_STATUS_OK ? r.message : "the view's pose cannot be fitted");
            failures++;
            continue;
        }
        printf("%-4zu %-28.28s %6zu %10.4f %12.4f %12.4f %+12.4g  ok\n", i, vs->v[i].name,
               f->cv[i].n_points, base_vr[i].rms_px, out, r.rms_px, r.camera.fx - base->camera.fx);
        s_in += base_vr[i].rms_px * base_vr[i].rms_px;
        s_out += out * out;
        n_ok++;
        if (out > worst) {
            worst = out;
            worst_view = (int)i;
        }
    }
    progress_done();
    if (n_ok)
        printf("leave one view out: %d of %zu refits; rms over views in the fit %.4f px, left out "
               "%.4f px (ratio %.2f); worst view %d at %.4f px\n",
               n_ok, f->n_views, sqrt(s_in / n_ok), sqrt(s_out / n_ok), sqrt(s_out / s_in),
               worst_view, worst);
    free(cv);
    return failures;
}

static int test_subsets(const rigcal_calib_result_t *base, const flat_t *f,
                        const rigcal_calib_params_t *prm, const double *fractions, int n_fractions,
                        int trials, uint64_t seed)
{
    int fidx[NP];
    const int nf = free_params(fidx, prm);
    rigcal_calib_point_t *in = calloc(f->n_points + 1, sizeof *in);
    rigcal_calib_point_t *out = calloc(f->n_points + 1, sizeof *out);
    size_t *order = calloc(f->n_points + 1, sizeof *order);
    rigcal_calib_view_t *cv = calloc(f->n_views + 1, sizeof *cv);
    rigcal_calib_view_result_t *vr = calloc(f->n_views + 1, sizeof *vr);
    size_t *out_first = calloc(f->n_views + 1, sizeof *out_first);
    if (!in || !out || !order || !cv || !vr || !out_first) {
        free(in);
        free(out);
        free(order);
        free(cv);
        free(vr);
        free(out_first);
        return -1;
    }
    printf("\n(c) point subsets: refit from a random fraction of each view's points (at least "
           "6), the others predicted through the refit camera and pose; %d trials per fraction\n"
           "%-8s %9s %11s %13s",
           trials, "fraction", "ok", "in fit px", "held out px");
    for (int a = 0; a < nf; a++)
        printf(" %11s", rigcal_calib_param_name(fidx[a]));
    printf("   (spread over trials)\n");
    int failures = 0;
    for (int q = 0; q < n_fractions; q++) {
        rng_t rng = {seed ^ (0x2545f4914f6cdd1dull * (uint64_t)(q + 1))};
        spread_t s;
        if (spread_init(&s, 1) != 0) {
            spread_free(&s);
            failures++;
            continue;
        }
        double s2_in = 0, s2_out = 0;
        size_t n_out_pts = 0, n_in_pts = 0;
        int failed = 0;
        char what[48];
        snprintf(what, sizeof what, "subsets: fraction %g", fractions[q]);
        for (int t = 0; t < trials; t++) {
            progress(what, t + 1, trials);
            size_t ni = 0, no = 0;
            for (size_t j = 0; j < f->n_views; j++) {
                const size_t n = f->cv[j].n_points;
                size_t keep = (size_t)lround(fractions[q] * (double)n);
                keep = keep < 6 ? 6 : keep;
                keep = keep > n ? n : keep;
                /* A random subset: the first `keep` of a Fisher-Yates shuffle. */
                for (size_t i = 0; i < n; i++)
                    order[i] = i;
                for (size_t i = n; i > 1; i--) {
                    const size_t r = (size_t)(rng_uniform(&rng) * (double)i);
                    const size_t tmp = order[i - 1];
                    order[i - 1] = order[r < i ? r : i - 1];
                    order[r < i ? r : i - 1] = tmp;
                }
                cv[j] = f->cv[j];
                cv[j].points = &in[ni];
                cv[j].n_points = keep;
                out_first[j] = no;
                for (size_t i = 0; i < n; i++) {
                    if (i < keep)
                        in[ni++] = f->cv[j].points[order[i]];
                    else
                        out[no++] = f->cv[j].points[order[i]];
                }
            }
            out_first[f->n_views] = no;
            rigcal_calib_result_t r;
            if (rigcal_calibrate(&r, vr, NULL, 0, NULL, prm, cv, f->n_views) != RIGCAL_STATUS_OK) {
                failed++;
                continue;
            }
            spread_add(&s, &r, NULL, f, &base->camera, NULL);
            s2_in += r.rms_px * r.rms_px * (double)ni;
            n_in_pts += ni;
            for (size_t j = 0; j < f->n_views; j++)
                for (size_t i = out_first[j]; i < out_first[j + 1]; i++) {
                    const double X[3] = {out[i].target[0], out[i].target[1], 0};
                    double uv[2];
                    rigcal_camera_project_pose(uv, NULL, NULL, NULL, &r.camera,
                                               vr[j].rt_camera_target, X);
                    s2_out += (uv[0] - out[i].uv[0]) * (uv[0] - out[i].uv[0]) +
                              (uv[1] - out[i].uv[1]) * (uv[1] - out[i].uv[1]);
                    n_out_pts++;
                }
        }
        char ok[24];
        snprintf(ok, sizeof ok, "%d/%d", s.n, trials);
        printf("%-8g %9s %11.4f %13.4f", fractions[q], ok,
               n_in_pts ? sqrt(s2_in / (double)n_in_pts) : NAN,
               n_out_pts ? sqrt(s2_out / (double)n_out_pts) : NAN);
        for (int a = 0; a < nf; a++)
            printf(" %11.4g", sd_of(s.sum[fidx[a]], s.sum2[fidx[a]], s.n));
        putchar('\n');
        failures += failed;
        spread_free(&s);
    }
    progress_done();
    free(in);
    free(out);
    free(order);
    free(cv);
    free(vr);
    free(out_first);
    return failures;
}

/* ---- SVG ------------------------------------------------------------------------------------ */
static const char *const colours[] = {"#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd",
                                      "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
                                      "#393b79", "#637939", "#843c39", "#000000"};

static int write_svg(const char *path, const noise_table_t *t, int kinds,
                     const rigcal_calib_params_t *prm, const rigcal_calib_result_t *base,
                     const rigcal_calib_view_result_t *vr, const flat_t *f)
{
    FILE *out = fopen(path, "w");
    if (!out)
        return -1;
    int fidx[NP + 1];
    const int nf = free_params(fidx, prm);
    fidx[nf] = NP; /* the projected centres */
    const double W = 1280, H = 560;
    svg_begin(out, W, H);
    if (t && t->n_levels > 0) {
        /* The prediction line is that of the Gaussian trials (of the uniform ones without). */
        const int pk = kinds & NOISE_GAUSS ? 0 : 1;
        double lo = INFINITY, hi = 0;
        for (int a = 0; a <= nf; a++)
            for (int l = 0; l < t->n_levels; l++) {
                const double vals[3] = {t->predicted[pk][l][fidx[a]],
                                        t->measured[0][l][fidx[a]], t->measured[1][l][fidx[a]]};
                for (int m = 0; m < 3; m++)
                    if (vals[m] > 0 && isfinite(vals[m])) {
                        lo = fmin(lo, vals[m]);
                        hi = fmax(hi, vals[m]);
                    }
            }
        if (!(hi > 0)) {
            lo = 1e-3;
            hi = 1;
        }
        const svg_panel_t p = {90,
                               50,
                               440,
                               430,
                               t->sigma[0] * 0.8,
                               t->sigma[t->n_levels - 1] * 1.25,
                               pow(10, floor(log10(lo))),
                               pow(10, ceil(log10(hi))),
                               1,
                               1,
                               0};
        svg_axes(out, &p, "parameter spread against noise (line: covariance prediction)",
                 "noise sigma, px", "spread (units of the parameter)");
        for (int a = 0; a <= nf; a++) {
            const int k = fidx[a];
            const char *col = colours[a % (int)(sizeof colours / sizeof colours[0])];
            double y[MAX_LEVELS];
            for (int l = 0; l < t->n_levels; l++)
                y[l] = t->predicted[pk][l][k];
            svg_polyline(out, &p, t->sigma, y, t->n_levels, col, k == NP);
            for (int l = 0; l < t->n_levels; l++) {
                if (kinds & NOISE_GAUSS)
                    svg_marker(out, &p, t->sigma[l], t->measured[0][l][k], col, 1);
                if (kinds & NOISE_UNIFORM)
                    svg_marker(out, &p, t->sigma[l], t->measured[1][l][k], col, 0);
            }
            svg_text(out, 545, 60 + 16.0 * a, "start", col,
                     k == NP ? "centres (dashed)" : rigcal_calib_param_name(k));
        }
        svg_text(out, 545, 70 + 16.0 * (nf + 1), "start", "black", "filled: gaussian");
        svg_text(out, 545, 86 + 16.0 * (nf + 1), "start", "black", "open: uniform");
    }
    /* Residual vectors of the fit over the image, scaled so the largest is 40 px long. */
    const double iw = base->camera.width, ih = base->camera.height;
    const double pw = 560, ph = pw * ih / iw;
    const svg_panel_t q = {680, 50, pw, ph, 0, iw, 0, ih, 0, 0, 1};
    double big = 0;
    for (size_t j = 0; j < f->n_views; j++)
        for (size_t i = f->first[j]; i < f->first[j + 1]; i++) {
            const double X[3] = {f->pts[i].target[0], f->pts[i].target[1], 0};
            double uv[2];
            rigcal_camera_project_pose(uv, NULL, NULL, NULL, &base->camera, vr[j].rt_camera_target,
                                       X);
            big = fmax(big, hypot(f->pts[i].uv[0] - uv[0], f->pts[i].uv[1] - uv[1]));
        }
    const double scale = big > 0 ? 40 / big : 1; /* drawing px per residual px */
    char title[128];
    snprintf(title, sizeof title, "residuals (detection - projection), 40 px = %.3g px", big);
    svg_axes(out, &q, title, "u, px", "v, px");
    for (size_t j = 0; j < f->n_views; j++)
        for (size_t i = f->first[j]; i < f->first[j + 1]; i++) {
            const double X[3] = {f->pts[i].target[0], f->pts[i].target[1], 0};
            double uv[2];
            rigcal_camera_project_pose(uv, NULL, NULL, NULL, &base->camera, vr[j].rt_camera_target,
                                       X);
            svg_arrow(out, &q, f->pts[i].uv[0], f->pts[i].uv[1], (f->pts[i].uv[0] - uv[0]) * scale,
                      (f->pts[i].uv[1] - uv[1]) * scale,
                      colours[j % (sizeof colours / sizeof colours[0])]);
        }
    svg_end(out);
    return fclose(out) == 0 ? 0 : -1;
}

/* ---- The command ---------------------------------------------------------------------------- */

/* "a,b,c" of up to `cap` positive numbers, increasing. */
static int parse_list(double *out, int cap, int *n, const char *what, const char *text)
{
    *n = 0;
    const char *p = text;
    while (*p) {
        char *end = NULL;
        const double v = strtod(p, &end);
        if (end == p || !(v > 0) || !isfinite(v) || *n == cap || (*n && v <= out[*n - 1]))
            return cli_error(CLI_EXIT_USAGE, CMD,
                             "%s: '%s' is not up to %d increasing positive numbers, "
                             "comma-separated",
                             what, text, cap);
        out[(*n)++] = v;
        p = end;
        if (*p == ',')
            p++;
        else if (*p)
            return cli_error(CLI_EXIT_USAGE, CMD, "%s: '%s' is not a comma-separated list", what,
                             text);
    }
    if (*n == 0)
        return cli_error(CLI_EXIT_USAGE, CMD, "%s: empty list", what);
    return 0;
}

/* A comma-separated list of names into bits. */
static int parse_names(int *mask, const char *text, const char *what, const char *const *names,
                       const int *bits, int n)
{
    *mask = 0;
    const char *p = text;
    while (*p) {
        size_t len = strcspn(p, ",");
        int found = 0;
        for (int i = 0; i < n; i++)
            if (strlen(names[i]) == len && !strncmp(p, names[i], len)) {
                *mask |= bits[i];
                found = 1;
            }
        if (!found)
            return cli_error(CLI_EXIT_USAGE, CMD, "%s: unknown name '%.*s' in '%s'", what, (int)len,
                             p, text);
        p += len;
        if (*p == ',')
            p++;
    }
    return *mask ? 0 : cli_error(CLI_EXIT_USAGE, CMD, "%s: empty list", what);
}

static int run(int argc, char **argv)
{
    calib_options_t o;
    calib_options_init(&o);
    noise_table_t *nt = calloc(1, sizeof *nt);
    if (!nt)
        return cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
    static const double default_sigmas[] = {0.1, 0.2, 0.5, 1, 2};
    nt->n_levels = 5;
    memcpy(nt->sigma, default_sigmas, sizeof default_sigmas);
    double fractions[MAX_LEVELS] = {0.25, 0.5, 0.75};
    int n_fractions = 3, trials = 50, subset_trials = 20, tests = 0, kinds = 3, seed = 1;
    const char *reference = NULL, *svg_path = NULL;
    static const char *const test_names[] = {"noise", "known", "loo", "subsets"};
    static const int test_bits[] = {TEST_NOISE, TEST_KNOWN, TEST_LOO, TEST_SUBSETS};
    static const char *const noise_names[] = {"gaussian", "uniform"};
    static const int noise_bits[] = {NOISE_GAUSS, NOISE_UNIFORM};
    int rc = 0;

    optind = 1;
    int c;
    while (rc == 0 && (c = cli_getopt(argc, argv, CMD, "vh", longopts)) != -1) {
        switch (c) {
        case 'h':
            fputs(help, stdout);
            free(nt);
            return CLI_EXIT_OK;
        case 'v':
            o.verbose = 1;
            break;
        case OPT_TESTS:
            rc = parse_names(&tests, optarg, "--tests", test_names, test_bits, 4);
            break;
        case OPT_SIGMAS:
            rc = parse_list(nt->sigma, MAX_LEVELS, &nt->n_levels, "--sigmas", optarg);
            break;
        case OPT_TRIALS:
            rc = cli_parse_int(&trials, CMD, "--trials", optarg, 2, 100000) ? CLI_EXIT_USAGE : 0;
            break;
        case OPT_NOISE:
            rc = parse_names(&kinds, optarg, "--noise", noise_names, noise_bits, 2);
            break;
        case OPT_FRACTIONS:
            rc = parse_list(fractions, MAX_LEVELS, &n_fractions, "--fractions", optarg);
            if (rc == 0 && fractions[n_fractions - 1] >= 1)
                rc = cli_error(CLI_EXIT_USAGE, CMD, "--fractions must lie below 1");
            break;
        case OPT_SUBSET_TRIALS:
            rc = cli_parse_int(&subset_trials, CMD, "--subset-trials", optarg, 2, 100000)
                     ? CLI_EXIT_USAGE
                     : 0;
            break;
        case OPT_REFERENCE:
            reference = optarg;
            break;
        case OPT_SEED:
            rc = cli_parse_int(&seed, CMD, "--seed", optarg, 0, 2147483647) ? CLI_EXIT_USAGE : 0;
            break;
        case OPT_SVG:
            svg_path = optarg;
            break;
        case '?':
            rc = CLI_EXIT_USAGE;
            break;
        default:
            rc = calib_options_parse(&o, c, optarg, CMD);
        }
    }
    if (rc) {
        free(nt);
        return rc;
    }
    /* A known focal length to recover: --focal PX with --free focal (or fx, fy). */
    const int free_focal = (o.free_mask & RIGCAL_CALIB_FIX_FOCAL) != 0;
    const double known_focal = free_focal ? o.focal : NAN;
    if (free_focal && isnan(o.focal)) {
        free(nt);
        return cli_error(CLI_EXIT_USAGE, CMD, "--free focal needs the known value: --focal PX");
    }
    if (!tests)
        tests = TEST_NOISE | TEST_LOO | TEST_SUBSETS |
                (!isnan(known_focal) || reference ? TEST_KNOWN : 0);
    if ((tests & TEST_KNOWN) && isnan(known_focal) && !reference) {
        free(nt);
        return cli_error(CLI_EXIT_USAGE, CMD,
                         "--tests known needs --focal PX --free focal or --reference FILE");
    }

    calib_input_t in;
    rc = calib_input_load(&in, &o, CMD, argv + optind, argc - optind);
    if (rc) {
        free(nt);
        return rc;
    }
    rigcal_calib_params_t prm = o.prm;
    if (free_focal) /* --focal gave the start and the known value; --free frees it */
        prm.fixed &= ~o.free_mask;
    flat_t f = {0};
    prediction_t pred = {0};
    rigcal_calib_view_result_t *vr = NULL;
    rigcal_calib_result_t base;
    rigcal_calib_outlier_t outl[64];
    memset(&base, 0, sizeof base);
    if ((tests & TEST_LOO) && in.vs.n < 3) {
        rc = cli_error(CLI_EXIT_FAILURE, CMD,
                       "leave-one-view-out needs at least 3 views, %zu given (choose the tests "
                       "with --tests noise,known,subsets)",
                       in.vs.n);
        goto done;
    }
    fprintf(stderr, "rigcal %s: fitting %s to %zu views\n", CMD, rigcal_model_name(prm.model),
            in.vs.n);
    rigcal_status_t st =
        calib_fit(&base, &vr, outl, 64, &prm, &in.vs, &in.skipped, CMD, in.det ? &in.im : NULL,
                  in.target, in.det, in.min_points, o.rounds);
    if (st != RIGCAL_STATUS_OK) {
        rc = cli_error(CLI_EXIT_FAILURE, CMD, "%s: %s", rigcal_status_name(st), base.message);
        goto done;
    }
    if (flat_make(&f, &in.vs) != 0 || predict(&pred, &base, vr, &f, &prm) != 0) {
        rc = cli_error(CLI_EXIT_FAILURE, CMD,
                       "out of memory, or J^T J of the fit is singular (a parameter or pose the "
                       "data does not determine)");
        goto done;
    }
    printf("fit: %s %dx%d, %zu views, %zu points, rms %.4f px, residual sigma %.4f px, %zu "
           "outliers\n%-6s %16s %12s\n",
           rigcal_model_name(prm.model), (int)base.camera.width, (int)base.camera.height,
           base.n_views, base.n_points, base.rms_px, base.residual_sigma_px, base.n_outliers,
           "param", "value", "sigma");
    {
        double v[NP];
        size_t n = 0;
        rigcal_camera_get_params(v, NP, &n, &base.camera);
        for (size_t k = 0; k < n; k++) {
            if (prm.fixed & (1u << k))
                printf("%-6s %16.8g %12s\n", rigcal_calib_param_name((int)k), v[k], "fixed");
            else
                printf("%-6s %16.8g %12.4g\n", rigcal_calib_param_name((int)k), v[k],
                       base.sigma[k]);
        }
    }
    int failures = 0;
    if (tests & TEST_NOISE) {
        const int fl = test_noise(nt, &base, vr, &f, &prm, &pred, kinds, trials, (uint64_t)seed);
        if (fl < 0) {
            rc = cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
            goto done;
        }
        failures += fl;
        print_noise(nt, &prm, kinds, trials);
    }
    if (tests & TEST_KNOWN) {
        rc = test_known(&base, &prm, known_focal, reference);
        if (rc)
            goto done;
    }
    if (tests & TEST_LOO) {
        const int fl = test_loo(&base, vr, &f, &in.vs, &prm);
        if (fl < 0) {
            rc = cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
            goto done;
        }
        failures += fl;
    }
    if (tests & TEST_SUBSETS) {
        const int fl =
            test_subsets(&base, &f, &prm, fractions, n_fractions, subset_trials, (uint64_t)seed);
        if (fl < 0) {
            rc = cli_error(CLI_EXIT_FAILURE, CMD, "out of memory");
            goto done;
        }
        failures += fl;
    }
    if (svg_path) {
        if (write_svg(svg_path, (tests & TEST_NOISE) ? nt : NULL, kinds, &prm, &base, vr, &f) !=
            0) {
            rc = cli_error(CLI_EXIT_FAILURE, CMD, "%s: cannot be written", svg_path);
            goto done;
        }
        fprintf(stderr, "rigcal %s: wrote %s\n", CMD, svg_path);
    }
    rc = failures ? CLI_EXIT_PARTIAL : CLI_EXIT_OK;
done:
    free(pred.centre_sd);
    flat_free(&f);
    free(vr);
    free(nt);
    calib_input_free(&in);
    return rc;
}

const cli_command_t cli_cmd_validate = {
    .name = "validate",
    .summary = "test a calibration: noise Monte Carlo vs covariance, known parameter, "
               "leave-one-view-out",
    .help = help,
    .run = run,
};
