/* SPDX-License-Identifier: MIT */
/* Drift: live views of the target against the current rig. */
#include "drift.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    const rigcal_camera_t *left, *right;
    const double *rt_right_left;
    const rigcal_calib_point_t *lp, *rp;
    size_t nl, nr;
} problem_t;

/* Residuals (2 per point, left then right) of the target pose rt_left_target; -1 when a point
 * falls behind a camera. */
static int residuals(double *res, const problem_t *p, const double rt[6])
{
    double rt_r[6];
    rigcal_pose_compose(rt_r, p->rt_right_left, rt);
    size_t k = 0;
    for (int cam = 0; cam < 2; cam++) {
        const rigcal_calib_point_t *pts = cam ? p->rp : p->lp;
        size_t n = cam ? p->nr : p->nl;
        for (size_t i = 0; i < n; i++) {
            double X[3] = {pts[i].target[0], pts[i].target[1], 0.0}, uv[2];
            if (rigcal_camera_project_pose(uv, NULL, NULL, NULL, cam ? p->right : p->left,
                                           cam ? rt_r : rt, X) != RIGCAL_STATUS_OK)
                return -1;
            res[k++] = uv[0] - pts[i].uv[0];
            res[k++] = uv[1] - pts[i].uv[1];
        }
    }
    return 0;
}

static double sum_sq(const double *r, size_t m)
{
    double s = 0;
    for (size_t i = 0; i < m; i++)
        s += r[i] * r[i];
    return s;
}

/* Solves the 6x6 system a x = b (a symmetric positive definite) by Cholesky; -1 if not. */
static int solve6(double x[6], const double a[36], const double b[6])
{
    double l[36] = {0};
    for (int i = 0; i < 6; i++)
        for (int j = 0; j <= i; j++) {
            double s = a[i * 6 + j];
            for (int k = 0; k < j; k++)
                s -= l[i * 6 + k] * l[j * 6 + k];
            if (i == j) {
                if (!(s > 0))
                    return -1;
                l[i * 6 + i] = sqrt(s);
            } else {
                l[i * 6 + j] = s / l[j * 6 + j];
            }
        }
    double y[6];
    for (int i = 0; i < 6; i++) {
        double s = b[i];
        for (int k = 0; k < i; k++)
            s -= l[i * 6 + k] * y[k];
        y[i] = s / l[i * 6 + i];
    }
    for (int i = 5; i >= 0; i--) {
        double s = y[i];
        for (int k = i + 1; k < 6; k++)
            s -= l[k * 6 + i] * x[k];
        x[i] = s / l[i * 6 + i];
    }
    return 0;
}

/* Levenberg-Marquardt over the 6 pose parameters with forward-difference Jacobians (a few
 * hundred residuals: cheap next to detection). */
static rigcal_status_t fit_pose(double rt[6], double *rms, const problem_t *p)
{
    size_t m = 2 * (p->nl + p->nr);
    double *r = malloc(m * sizeof *r), *r2 = malloc(m * sizeof *r2),
           *jac = malloc(6 * m * sizeof *jac);
    rigcal_status_t st = RIGCAL_STATUS_NOMEM;
    if (!r || !r2 || !jac)
        goto done;
    st = RIGCAL_STATUS_NOCONVERGE;
    if (residuals(r, p, rt))
        goto done;
    double cost = sum_sq(r, m), lambda = 1e-3;
    for (int it = 0; it < 30; it++) {
        for (int j = 0; j < 6; j++) {
            double t2[6];
            memcpy(t2, rt, sizeof t2);
            double h = j < 3 ? 1e-7 : 1e-5 * fmax(1.0, fabs(rt[j]));
            t2[j] += h;
            if (residuals(r2, p, t2))
                goto done;
            for (size_t i = 0; i < m; i++)
                jac[i * 6 + j] = (r2[i] - r[i]) / h;
        }
        double a[36] = {0}, g[6] = {0};
        for (size_t i = 0; i < m; i++)
            for (int j = 0; j < 6; j++) {
                g[j] -= jac[i * 6 + j] * r[i];
                for (int k = 0; k <= j; k++)
                    a[j * 6 + k] += jac[i * 6 + j] * jac[i * 6 + k];
            }
        for (int j = 0; j < 6; j++)
            for (int k = j + 1; k < 6; k++)
                a[j * 6 + k] = a[k * 6 + j];
        int improved = 0;
        for (int tries = 0; tries < 10 && !improved; tries++) {
            double ad[36], dx[6], t2[6];
            memcpy(ad, a, sizeof ad);
            for (int j = 0; j < 6; j++)
                ad[j * 6 + j] *= 1.0 + lambda;
            if (solve6(dx, ad, g)) {
                lambda *= 10;
                continue;
            }
            for (int j = 0; j < 6; j++)
                t2[j] = rt[j] + dx[j];
            if (!residuals(r2, p, t2) && sum_sq(r2, m) < cost) {
                double prev = cost;
                cost = sum_sq(r2, m);
                memcpy(rt, t2, sizeof t2);
                memcpy(r, r2, m * sizeof *r);
                lambda = fmax(lambda * 0.1, 1e-9);
                improved = 1;
                if (prev - cost < 1e-12 * prev)
                    it = 30;
            } else {
                lambda *= 10;
            }
        }
        if (!improved)
            break;
    }
    *rms = sqrt(cost / (double)m);
    st = RIGCAL_STATUS_OK;
done:
    free(r);
    free(r2);
    free(jac);
    return st;
}

static const rigcal_calib_point_t *find_id(const rigcal_calib_point_t *p, size_t n, int32_t id)
{
    for (size_t i = 0; i < n; i++)
        if (p[i].id == id)
            return &p[i];
    return NULL;
}

rigcal_status_t daemon_view_check(daemon_view_check_t *out, const rigcal_camera_t *left,
                                  const rigcal_camera_t *right, const double rt_right_left[6],
                                  const rigcal_calib_point_t *lp, size_t nl,
                                  const rigcal_calib_point_t *rp, size_t nr)
{
    if (!out || !left || !right || !rt_right_left || (nl && !lp) || (nr && !rp))
        return RIGCAL_STATUS_INVAL;
    memset(out, 0, sizeof *out);
    /* Epipolar: E = [t]x R on normalised undistorted coordinates, distances scaled to pixels by
     * the right camera's mean focal length. */
    double rot[9], e[9];
    rigcal_rotation_from_rvec(rot, NULL, rt_right_left);
    const double *t = rt_right_left + 3;
    const double tx[9] = {0, -t[2], t[1], t[2], 0, -t[0], -t[1], t[0], 0};
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            e[i * 3 + j] = tx[i * 3 + 0] * rot[0 * 3 + j] + tx[i * 3 + 1] * rot[1 * 3 + j] +
                           tx[i * 3 + 2] * rot[2 * 3 + j];
    double f = 0.5 * (right->fx + right->fy), sum = 0;
    size_t n = 0;
    for (size_t i = 0; i < nl; i++) {
        const rigcal_calib_point_t *q = find_id(rp, nr, lp[i].id);
        double xl[2], xr[2];
        if (!q || rigcal_camera_unproject(xl, NULL, left, lp[i].uv) != RIGCAL_STATUS_OK ||
            rigcal_camera_unproject(xr, NULL, right, q->uv) != RIGCAL_STATUS_OK)
            continue;
        double l0 = e[0] * xl[0] + e[1] * xl[1] + e[2];
        double l1 = e[3] * xl[0] + e[4] * xl[1] + e[5];
        double l2 = e[6] * xl[0] + e[7] * xl[1] + e[8];
        double d = (l0 * xr[0] + l1 * xr[1] + l2) / hypot(l0, l1) * f;
        sum += d * d;
        n++;
    }
    out->n_common = n;
    if (n < 6)
        return RIGCAL_STATUS_DEGENERATE;
    out->epipolar_rms_px = sqrt(sum / (double)n);
    double rt[6];
    if (rigcal_calib_pose(rt, NULL, left, lp, nl) != RIGCAL_STATUS_OK)
        return RIGCAL_STATUS_DEGENERATE;
    problem_t p = {left, right, rt_right_left, lp, rp, nl, nr};
    return fit_pose(rt, &out->reprojection_rms_px, &p);
}

void daemon_drift_init(daemon_drift_t *d, size_t window, double threshold_px)
{
    memset(d, 0, sizeof *d);
    d->window = window < 1                         ? 1
                : window > DAEMON_DRIFT_WINDOW_MAX ? DAEMON_DRIFT_WINDOW_MAX
                                                   : window;
    d->threshold_px = threshold_px;
}

void daemon_drift_reset(daemon_drift_t *d)
{
    daemon_drift_init(d, d->window, d->threshold_px);
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

static double median(const double *v, size_t n)
{
    if (n == 0)
        return NAN;
    double s[DAEMON_DRIFT_WINDOW_MAX];
    memcpy(s, v, n * sizeof *s);
    qsort(s, n, sizeof *s, cmp_double);
    return n % 2 ? s[n / 2] : 0.5 * (s[n / 2 - 1] + s[n / 2]);
}

double daemon_drift_reprojection(const daemon_drift_t *d)
{
    return median(d->reproj, d->n);
}

double daemon_drift_epipolar(const daemon_drift_t *d)
{
    return median(d->epi, d->n);
}

double daemon_drift_figure(const daemon_drift_t *d)
{
    return fmax(daemon_drift_reprojection(d), daemon_drift_epipolar(d));
}

int daemon_drift_add(daemon_drift_t *d, const daemon_view_check_t *c, int64_t timestamp_ns)
{
    if (d->checks == 0)
        d->first_ns = timestamp_ns;
    d->checks++;
    d->reproj[d->next] = c->reprojection_rms_px;
    d->epi[d->next] = c->epipolar_rms_px;
    d->next = (d->next + 1) % d->window;
    if (d->n < d->window)
        d->n++;
    if (d->flagged || d->n < d->window || !(daemon_drift_figure(d) > d->threshold_px))
        return 0;
    d->flagged = 1;
    d->flagged_ns = timestamp_ns;
    d->flagged_at = d->checks;
    return 1;
}
