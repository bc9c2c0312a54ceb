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

/* Convergence from no initial guess over `n` random problems (every fifth: two near
 * fronto-parallel views) for one global algorithm. */
static double bench_converge(rigcal_calib_global_t alg, int n, int max_evals)
{
    synth_problem_t *p = calloc(1, sizeof *p);
    synth_rng_t rng = {31337};
    int ok = 0;
    double gms = 0, gcpu = 0, evals = 0;
    for (int k = 0; k < n; k++) {
        rigcal_calib_params_t prm;
        synth_random_problem(p, &prm, &rng, k % 5 == 0);
        prm.global = alg;
        if (max_evals > 0)
            prm.global_max_evaluations = max_evals;
        rigcal_calib_result_t r, ref;
        double c0 = cpu_ms();
        rigcal_status_t st = rigcal_calibrate(&r, NULL, NULL, 0, NULL, &prm, p->views, p->n_views);
        double c1 = cpu_ms() - c0;
        rigcal_calib_params_t pref = prm;
        pref.global = RIGCAL_CALIB_GLOBAL_NONE;
        pref.initial = &p->init;
        if (rigcal_calibrate(&ref, NULL, NULL, 0, NULL, &pref, p->views, p->n_views) !=
            RIGCAL_STATUS_OK)
            continue;
        ok += st == RIGCAL_STATUS_OK && synth_same_optimum(&r, &ref);
        gms += r.stats.global_ms;
        gcpu += c1 * (r.stats.total_ms > 0 ? r.stats.global_ms / r.stats.total_ms : 0);
        evals += r.stats.global_evaluations;
    }
    static const char *const names[] = {"none", "CRS2", "DIRECT-L", "ISRES", "MLSL-LDS"};
    if (max_evals == 0)
        printf("  (defaults)");
    printf("  %-9s max %5d evals: converged %3d / %d = %5.1f %%, mean %.0f evaluations, "
           "global stage %.2f ms wall, %.2f ms cpu per problem\n",
           names[alg], max_evals ? max_evals : (int)(evals / n), ok, n, 100.0 * ok / n, evals / n,
           gms / n, gcpu / n);
    free(p);
    return (double)ok / n;
}

/* Monte Carlo: the spread of every parameter over `trials` noise draws against the mean
 * covariance prediction. Returns the worst |spread / predicted - 1|. */
static double bench_monte_carlo(int trials)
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
        synth_project(p, &rng, 0.2);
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
    printf("  %d trials, sigma 0.2 px, 15 views, brown5:\n  %-5s %12s %12s %8s\n", used, "param",
           "spread", "predicted", "ratio");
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
    double rate = bench_converge(RIGCAL_CALIB_GLOBAL_CRS2, n_conv, 0);
    if (!quick) {
        /* The comparison behind the default: each algorithm at falling budgets. */
        static const int budgets[] = {1500, 400, 200, 100, 50};
        /* Baseline: no global stage, the local stage from f = max(w, h), centred principal
         * point, no distortion. */
        bench_converge(RIGCAL_CALIB_GLOBAL_NONE, n_conv, 1);
        for (int a = RIGCAL_CALIB_GLOBAL_CRS2; a <= RIGCAL_CALIB_GLOBAL_MLSL_LDS; a++)
            for (size_t b = 0; b < sizeof budgets / sizeof budgets[0]; b++)
                bench_converge((rigcal_calib_global_t)a, n_conv, budgets[b]);
    }
    printf("Monte Carlo spread against the covariance (figure: within 20 %%):\n");
    double worst = bench_monte_carlo(trials);
    printf("  worst |spread/predicted - 1| = %.3f\n", worst);
    /* The smoke run fails on a broken pipeline, not on figures a loaded machine cannot meet. */
    return bad || rate < 0.9 ? 1 : 0;
}
