/* SPDX-License-Identifier: MIT */
/* Calibration figures: solve time, global-stage convergence per NLopt algorithm, Monte Carlo. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "rigcal/calib.h"

#include "test_calib_synth.h"

static double cpu_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

static double median(double *v, int n)
{
    qsort(v, (size_t)n, sizeof *v, cmp_double);
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

/* 25 views x 44 points, sigma 0.1 px: median wall and CPU time over `reps` solves. */
static int bench_time(rigcal_model_t model, rigcal_calib_local_t local, int reps)
{
    synth_problem_t *p = calloc(1, sizeof *p);
    synth_rng_t rng = {2024};
    if (model == RIGCAL_MODEL_BROWN5)
        synth_camera_brown5(&p->camera);
    else
        synth_camera_rational8(&p->camera);
    synth_target_grid(p);
    synth_random_views(p, &rng, 25, 0.2, 1.2);
    for (size_t v = 0; v < 25; v++) /* every point in view, for a true 25 x 44 */
        synth_pose(p->rt[v], &p->camera, 640 + 150 * cos((double)v),
                   480 + 120 * sin(2.0 * (double)v), p->camera.fx * 260 / 1280.0 * 1.6,
                   0.2 + 0.04 * (double)v, 0.7 * (double)v, 0.3 * (double)v);
    synth_project(p, &rng, 0.1);
    size_t np = 0;
    for (size_t v = 0; v < 25; v++)
        np += p->views[v].n_points;
    rigcal_calib_params_t prm;
    rigcal_calib_params_init(&prm);
    prm.model = model;
    prm.local = local;
    double wall[64], cpu[64], glob[64], gcpu_share[64];
    rigcal_calib_result_t r;
    int its = 0, evals = 0;
    for (int i = 0; i < reps; i++) {
        double c0 = cpu_ms();
        rigcal_status_t st = rigcal_calibrate(&r, NULL, NULL, 0, NULL, &prm, p->views, 25);
        cpu[i] = cpu_ms() - c0;
        if (st != RIGCAL_STATUS_OK) {
            printf("  %s: %s\n", rigcal_model_name(model), r.message);
            free(p);
            return 1;
        }
        wall[i] = r.stats.total_ms;
        glob[i] = r.stats.global_ms;
        gcpu_share[i] = r.stats.global_ms / r.stats.total_ms;
        its = r.stats.local_iterations;
        evals = r.stats.global_evaluations;
    }
    static const char *const locals[] = {"LM", "LD_LBFGS", "LD_SLSQP"};
    printf("  %-9s %-8s 25 views x %zu points: wall %.1f ms, cpu %.1f ms (median of %d), global "
           "stage %.1f ms = %.0f %%, %d evaluations, %d local iterations, rms %.6f px\n",
           rigcal_model_name(model), locals[local], np, median(wall, reps), median(cpu, reps), reps,
           median(glob, reps), 100 * median(gcpu_share, reps), evals, its, r.rms_px);
    free(p);
    return 0;
}

/* The problem classes of the convergence benchmark; problem k is of class k % N_CLASSES. */
enum { CLASS_GENERAL, CLASS_TWO_VIEWS, CLASS_FRONTO, CLASS_DISTORTED, CLASS_OFF_CENTRE, N_CLASSES };
static const char *const class_names[N_CLASSES] = {"general", "two-view", "fronto", "distorted",
                                                   "off-centre"};

/* A random problem of class `cls`, 1280x960, f in [500, 2500], sigma 0.1 px:
 *   general     3-12 views tilted 11-63 deg, k1 in [-0.4, 0.1], principal point within 40/30 px;
 *   two-view    two views tilted 10-20 deg, pinhole with the principal point fixed (two views
 *               cannot give it; `blind` receives the initial camera that carries it);
 *   fronto      3-6 near fronto-parallel views tilted 1-6 deg, where Zhang's seed is singular
 *               or far off;
 *   distorted   4-12 views, k1 in [-0.55, -0.35], k2 in [0.08, 0.2] (both fitted);
 *   off-centre  4-12 views, principal point 80-160 px / 60-120 px off centre.
 * k3 is fixed (at 0) in every Brown-Conrady class. */
static void convergence_problem(synth_problem_t *p, rigcal_calib_params_t *prm,
                                rigcal_camera_t *blind, synth_rng_t *rng, int cls)
{
    double f = synth_uniform(rng, 500, 2500);
    double du = synth_uniform(rng, -40, 40), dv = synth_uniform(rng, -30, 30);
    if (cls == CLASS_OFF_CENTRE) {
        du = synth_uniform(rng, 80, 160) * (synth_uniform(rng, 0, 1) < 0.5 ? -1 : 1);
        dv = synth_uniform(rng, 60, 120) * (synth_uniform(rng, 0, 1) < 0.5 ? -1 : 1);
    }
    int two = cls == CLASS_TWO_VIEWS;
    rigcal_camera_init(&p->camera, two ? RIGCAL_MODEL_PINHOLE : RIGCAL_MODEL_BROWN5, 1280, 960, f,
                       f * synth_uniform(rng, 0.98, 1.02), 640 + du, 480 + dv);
    if (cls == CLASS_DISTORTED) {
        p->camera.dist[0] = synth_uniform(rng, -0.55, -0.35);
        p->camera.dist[1] = synth_uniform(rng, 0.08, 0.2);
    } else if (!two) {
        p->camera.dist[0] = synth_uniform(rng, -0.4, 0.1);
    }
    synth_target_grid(p);
    if (two)
        synth_random_views(p, rng, 2, 10 * M_PI / 180, 20 * M_PI / 180);
    else if (cls == CLASS_FRONTO)
        synth_random_views(p, rng, 3 + (size_t)synth_uniform(rng, 0, 4), 1 * M_PI / 180,
                           6 * M_PI / 180);
    else if (cls == CLASS_GENERAL)
        synth_random_views(p, rng, 3 + (size_t)synth_uniform(rng, 0, 10), 0.2, 1.1);
    else
        synth_random_views(p, rng, 4 + (size_t)synth_uniform(rng, 0, 9), 0.2, 1.1);
    synth_project(p, rng, 0.1);
    p->init = p->camera;
    rigcal_calib_params_init(prm);
    prm->model = p->camera.model;
    if (two) {
        prm->fixed |= RIGCAL_CALIB_FIX_PRINCIPAL;
        /* The fixed principal point comes from an initial camera. The library starts from the
         * whole of it, so it carries nothing else of the truth: f = max(w, h), no distortion. */
        *blind = p->camera;
        blind->fx = blind->fy = 1280;
        memset(blind->dist, 0, sizeof blind->dist);
        prm->initial = blind;
    } else {
        prm->fixed |= RIGCAL_CALIB_FIX_K3;
    }
}

/* One way of starting the fit: a global algorithm (or none), with or without Zhang's seed. */
typedef struct {
    const char *name;
    rigcal_calib_global_t global;
    int closed_form_seed;
} start_method_t;

/* Convergence over `n` random problems (every class in turn) of each method, from no initial
 * guess, the global rows (but the default's) with `budget` evaluations (0: the default's):
 * converged = the same optimum as the local stage reaches from the truth. A problem the library
 * rejects from the truth too (e.g. views too close to parallel) is counted apart. */
static double bench_converge(int n, int budget)
{
    rigcal_calib_params_t def;
    rigcal_calib_params_init(&def);
    static const char *const gnames[] = {"none", "CRS2", "DIRECT-L", "ISRES", "MLSL-LDS"};
    const start_method_t methods[] = {
        {"default", def.global, def.closed_form_seed}, {"CRS2", RIGCAL_CALIB_GLOBAL_CRS2, 0},
        {"DIRECT-L", RIGCAL_CALIB_GLOBAL_DIRECT_L, 0}, {"ISRES", RIGCAL_CALIB_GLOBAL_ISRES, 0},
        {"MLSL-LDS", RIGCAL_CALIB_GLOBAL_MLSL_LDS, 0}, {"none", RIGCAL_CALIB_GLOBAL_NONE, 0},
        {"zhang", RIGCAL_CALIB_GLOBAL_NONE, 1},
    };
    enum { N_METHODS = sizeof methods / sizeof methods[0] };
    printf("  library default: %s, %d evaluations, closed-form seed %s; other rows: no seed, "
           "%d evaluations; none = local stage from f = max(w, h), zhang = from Zhang's seed\n",
           gnames[def.global], def.global_max_evaluations, def.closed_form_seed ? "on" : "off",
           budget ? budget : def.global_max_evaluations);
    int ok[N_METHODS][N_CLASSES] = {{0}}, total[N_CLASSES] = {0}, rejected[N_CLASSES] = {0};
    int seed_failed[N_CLASSES] = {0};
    double cpu[N_METHODS] = {0};
    synth_problem_t *p = calloc(1, sizeof *p);
    synth_rng_t rng = {31337};
    for (int k = 0; k < n; k++) {
        int cls = k % N_CLASSES;
        rigcal_calib_params_t prm;
        rigcal_camera_t blind;
        convergence_problem(p, &prm, &blind, &rng, cls);
        total[cls]++;
        rigcal_calib_result_t r, ref;
        rigcal_calib_params_t pref = prm;
        pref.global = RIGCAL_CALIB_GLOBAL_NONE;
        pref.initial = &p->init;
        if (rigcal_calibrate(&ref, NULL, NULL, 0, NULL, &pref, p->views, p->n_views) !=
            RIGCAL_STATUS_OK) {
            rejected[cls]++;
            continue;
        }
        for (int m = 0; m < N_METHODS; m++) {
            rigcal_calib_params_t pm = prm;
            pm.global = methods[m].global;
            pm.closed_form_seed = methods[m].closed_form_seed;
            if (m > 0 && budget > 0)
                pm.global_max_evaluations = budget;
            double c0 = cpu_ms();
            rigcal_status_t st =
                rigcal_calibrate(&r, NULL, NULL, 0, NULL, &pm, p->views, p->n_views);
            cpu[m] += cpu_ms() - c0;
            ok[m][cls] += st == RIGCAL_STATUS_OK && synth_same_optimum(&r, &ref);
            if (m == 0 && !r.stats.seed_ok)
                seed_failed[cls]++;
        }
    }
    free(p);
    printf("  %-9s", "class");
    for (int c = 0; c < N_CLASSES; c++)
        printf(" %11s", class_names[c]);
    printf(" %11s %9s\n", "all", "cpu ms");
    printf("  %-9s", "problems");
    int all = 0, all_rej = 0;
    for (int c = 0; c < N_CLASSES; c++) {
        printf(" %4d (%2d r)", total[c], rejected[c]);
        all += total[c];
        all_rej += rejected[c];
    }
    printf(" %4d (%2d r)\n", all, all_rej);
    printf("  %-9s", "no seed");
    for (int c = 0; c < N_CLASSES; c++)
        printf(" %11d", seed_failed[c]);
    printf("\n");
    double default_rate = 0;
    for (int m = 0; m < N_METHODS; m++) {
        printf("  %-9s", methods[m].name);
        int sum = 0;
        for (int c = 0; c < N_CLASSES; c++) {
            int used = total[c] - rejected[c];
            printf(" %5.1f %%    ", used ? 100.0 * ok[m][c] / used : 0.0);
            sum += ok[m][c];
        }
        double rate = all > all_rej ? (double)sum / (all - all_rej) : 0.0;
        printf(" %5.1f %%     %8.2f\n", 100 * rate, cpu[m] / (all - all_rej));
        if (m == 0)
            default_rate = rate;
    }
    printf("  (%% of the problems the library accepts from the truth; r = rejected from the "
           "truth too, not counted; no seed = Zhang's seed degenerate)\n");
    return default_rate;
}

/* Monte Carlo: the spread of every parameter over `trials` noise draws (Gaussian, or uniform on
 * +-sigma sqrt 3 with `uniform`) against the mean covariance prediction. Returns the worst
 * |spread / predicted - 1|. */
static double bench_monte_carlo(int trials, double sigma, int uniform)
{
    synth_problem_t *p = calloc(1, sizeof *p);
    synth_rng_t rng = {555};
    synth_camera_brown5(&p->camera);
    synth_target_grid(p);
    synth_random_views(p, &rng, 15, 0.2, 1.2);
    rigcal_calib_params_t prm;
    rigcal_calib_params_init(&prm);
    double sum[13] = {0}, sum2[13] = {0}, sig[13] = {0};
    int used = 0;
    for (int t = 0; t < trials; t++) {
        synth_project(p, &rng, uniform ? 0 : sigma);
        for (size_t v = 0; uniform && v < p->n_views; v++)
            for (size_t i = 0; i < p->views[v].n_points; i++)
                for (int c = 0; c < 2; c++)
                    p->points[v][i].uv[c] += synth_uniform(&rng, -sqrt(3.0), sqrt(3.0)) * sigma;
        rigcal_calib_result_t r;
        if (rigcal_calibrate(&r, NULL, NULL, 0, NULL, &prm, p->views, p->n_views) !=
            RIGCAL_STATUS_OK)
            continue;
        double v[13];
        size_t n;
        rigcal_camera_get_params(v, 13, &n, &r.camera);
        for (size_t i = 0; i < n; i++) {
            sum[i] += v[i];
            sum2[i] += v[i] * v[i];
            sig[i] += r.sigma[i];
        }
        used++;
    }
    double worst = 0;
    /* The sample standard deviation of n Gaussian draws has a relative standard error of about
     * 1 / sqrt(2 (n - 1)): the ratio's own uncertainty. */
    printf("  %d trials, %s sigma %.1f px (Huber loss, scale %.1f px), 15 views, brown5; ratio "
           "+-%.3f (1 s.e.):\n  %-5s %12s %12s %8s\n",
           used, uniform ? "uniform" : "gaussian", sigma, prm.loss_scale_px,
           used > 1 ? 1 / sqrt(2.0 * (used - 1)) : NAN, "param", "spread", "predicted", "ratio");
    for (int i = 0; i < 10; i++) {
        if (prm.fixed & (1u << i))
            continue;
        double m = sum[i] / used, sd = sqrt(fmax(0, sum2[i] / used - m * m) * used / (used - 1));
        double pred = sig[i] / used;
        printf("  %-5s %12.4g %12.4g %8.3f\n", rigcal_calib_param_name(i), sd, pred, sd / pred);
        worst = fmax(worst, fabs(sd / pred - 1));
    }
    free(p);
    return worst;
}

int main(int argc, char **argv)
{
    /* --mc TRIALS SIGMA [uniform]: only the Monte Carlo table. */
    if (argc > 3 && !strcmp(argv[1], "--mc"))
        return bench_monte_carlo(atoi(argv[2]), atof(argv[3]),
                                 argc > 4 && !strcmp(argv[4], "uniform")) > 0.2;
    /* --converge N [BUDGET]: only the convergence table. */
    if (argc > 2 && !strcmp(argv[1], "--converge"))
        return bench_converge(atoi(argv[2]), argc > 3 ? atoi(argv[3]) : 0) < 0.99;
    int quick = argc > 1 && !strcmp(argv[1], "--quick");
    int reps = quick ? 3 : 15, n_conv = quick ? 20 : 200, trials = quick ? 20 : 300;
    int bad = 0;
    printf("solve time (figures: brown5 <= 30 ms, rational8 <= 100 ms):\n");
    bad |= bench_time(RIGCAL_MODEL_BROWN5, RIGCAL_CALIB_LOCAL_LM, reps);
    bad |= bench_time(RIGCAL_MODEL_RATIONAL8, RIGCAL_CALIB_LOCAL_LM, reps);
    printf("local stage, LM against NLopt's gradient methods (same cost, same gradient):\n");
    bench_time(RIGCAL_MODEL_BROWN5, RIGCAL_CALIB_LOCAL_NLOPT_LBFGS, quick ? 1 : 3);
    bench_time(RIGCAL_MODEL_BROWN5, RIGCAL_CALIB_LOCAL_NLOPT_SLSQP, quick ? 1 : 3);
    printf("global stage from no initial guess, %d random problems (figure: >= 99 %%):\n", n_conv);
    double rate = bench_converge(n_conv, 0);
    if (!quick) {
        /* Where the algorithms part: smaller budgets. */
        bench_converge(n_conv, 100);
        bench_converge(n_conv, 50);
    }
    printf("Monte Carlo spread against the covariance (figure: within 20 %%):\n");
    static const double sigmas[] = {0.2, 0.1, 0.5, 1.0, 2.0};
    for (int uniform = 0; uniform < 2; uniform++)
        for (int i = 0; i < (quick ? 1 : 5); i++) {
            double worst = bench_monte_carlo(trials, sigmas[i], uniform);
            printf("  worst |spread/predicted - 1| = %.3f\n", worst);
        }
    /* The smoke run fails on a broken pipeline, not on figures a loaded machine cannot meet. */
    return bad || rate < 0.9 ? 1 : 0;
}
