/* SPDX-License-Identifier: MIT */
/* Which views of the target to keep, and what is still missing. */
#include "views.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

void daemon_views_params_init(daemon_views_params_t *p)
{
    memset(p, 0, sizeof *p);
    p->still_px = 1.0;
    p->min_points = 8;
    p->wanted = 10;
    p->min_views = 10;
    p->max_views = 20;
    p->min_coverage = 0.5;
    p->min_new_cells = 2;
    p->min_change_px = 15.0;
    p->focal_guess_px = 0.0;
}

const char *daemon_offer_name(daemon_offer_t offer)
{
    switch (offer) {
    case DAEMON_OFFER_NOT_SEEN:
        return "not seen in both cameras";
    case DAEMON_OFFER_MOVING:
        return "moving";
    case DAEMON_OFFER_REDUNDANT:
        return "adds nothing new";
    case DAEMON_OFFER_KEPT:
        return "kept";
    case DAEMON_OFFER_FULL:
        return "set full";
    }
    return "?";
}

rigcal_status_t daemon_views_init(daemon_views_t *v, const daemon_views_params_t *params,
                                  int32_t width, int32_t height)
{
    memset(v, 0, sizeof *v);
    if (params)
        v->params = *params;
    else
        daemon_views_params_init(&v->params);
    if (width <= 0 || height <= 0 || v->params.min_points < 4 || v->params.max_views < 1)
        return RIGCAL_STATUS_INVAL;
    v->width = width;
    v->height = height;
    double f = v->params.focal_guess_px > 0 ? v->params.focal_guess_px : (double)width;
    v->last_motion_px = NAN;
    return rigcal_camera_init(&v->guess, RIGCAL_MODEL_PINHOLE, width, height, f, f,
                              0.5 * (width - 1), 0.5 * (height - 1));
}

static void free_views(daemon_views_t *v)
{
    for (size_t i = 0; i < v->n; i++) {
        free(v->views[i].left);
        free(v->views[i].right);
        rigcal_image_free(&v->views[i].crop[0]);
        rigcal_image_free(&v->views[i].crop[1]);
    }
    v->n = 0;
}

void daemon_views_reset(daemon_views_t *v)
{
    free_views(v);
    memset(v->cover, 0, sizeof v->cover);
    memset(v->pose_seen, 0, sizeof v->pose_seen);
    memset(v->tilt_seen, 0, sizeof v->tilt_seen);
    memset(v->size_seen, 0, sizeof v->size_seen);
}

void daemon_views_free(daemon_views_t *v)
{
    free_views(v);
    free(v->views);
    free(v->prev[0]);
    free(v->prev[1]);
    memset(v, 0, sizeof *v);
}

/* The point with `id` in a list sorted by id (detections come in the target's circle order,
 * which is by id for every layout rigcal builds; a linear fallback keeps any order correct). */
static const rigcal_calib_point_t *find_id(const rigcal_calib_point_t *p, size_t n, int32_t id)
{
    for (size_t i = 0; i < n; i++)
        if (p[i].id == id)
            return &p[i];
    return NULL;
}

static size_t common_count(daemon_side_t a, daemon_side_t b)
{
    size_t n = 0;
    for (size_t i = 0; i < a.n; i++)
        if (find_id(b.points, b.n, a.points[i].id))
            n++;
    return n;
}

/* Largest motion of a common circle between two detections of one camera; NaN when fewer than
 * 4 circles are common. */
static double motion_px(const rigcal_calib_point_t *a, size_t na, const rigcal_calib_point_t *b,
                        size_t nb)
{
    double worst = 0;
    size_t n = 0;
    for (size_t i = 0; i < na; i++) {
        const rigcal_calib_point_t *q = find_id(b, nb, a[i].id);
        if (!q)
            continue;
        double d = hypot(a[i].uv[0] - q->uv[0], a[i].uv[1] - q->uv[1]);
        worst = d > worst ? d : worst;
        n++;
    }
    return n >= 4 ? worst : NAN;
}

static rigcal_status_t copy_points(rigcal_calib_point_t **dst, size_t *n, size_t *cap,
                                   daemon_side_t src)
{
    if (src.n > *cap) {
        rigcal_calib_point_t *p = realloc(*dst, src.n * sizeof *p);
        if (!p)
            return RIGCAL_STATUS_NOMEM;
        *dst = p;
        *cap = src.n;
    }
    if (src.n)
        memcpy(*dst, src.points, src.n * sizeof **dst);
    *n = src.n;
    return RIGCAL_STATUS_OK;
}

static void cell_of(int *row, int *col, const daemon_views_t *v, const double uv[2])
{
    int c = (int)floor((uv[0] + 0.5) * DAEMON_GRID_COLS / v->width);
    int r = (int)floor((uv[1] + 0.5) * DAEMON_GRID_ROWS / v->height);
    *col = c < 0 ? 0 : c >= DAEMON_GRID_COLS ? DAEMON_GRID_COLS - 1 : c;
    *row = r < 0 ? 0 : r >= DAEMON_GRID_ROWS ? DAEMON_GRID_ROWS - 1 : r;
}

static size_t new_cells(const daemon_views_t *v, int cam, daemon_side_t s)
{
    uint8_t mark[DAEMON_GRID_ROWS][DAEMON_GRID_COLS];
    memcpy(mark, v->cover[cam], sizeof mark);
    size_t n = 0;
    for (size_t i = 0; i < s.n; i++) {
        int r, c;
        cell_of(&r, &c, v, s.points[i].uv);
        if (!mark[r][c]) {
            mark[r][c] = 1;
            n++;
        }
    }
    return n;
}

/* umin, vmin, umax, vmax of the points' image positions. */
static void bounding_box(double box[4], const rigcal_calib_point_t *p, size_t n)
{
    box[0] = box[1] = INFINITY;
    box[2] = box[3] = -INFINITY;
    for (size_t i = 0; i < n; i++)
        for (int k = 0; k < 2; k++) {
            box[k] = fmin(box[k], p[i].uv[k]);
            box[2 + k] = fmax(box[2 + k], p[i].uv[k]);
        }
}

rigcal_status_t daemon_views_bins(int *tilt, int *size, const rigcal_camera_t *camera,
                                  const rigcal_calib_point_t *points, size_t n)
{
    *tilt = DAEMON_TILT_NONE;
    *size = DAEMON_SIZE_FAR;
    if (n < 4)
        return RIGCAL_STATUS_DEGENERATE;
    double box[4];
    bounding_box(box, points, n);
    double rel = hypot(box[2] - box[0], box[3] - box[1]) / hypot(camera->width, camera->height);
    *size = rel < 0.3 ? DAEMON_SIZE_FAR : rel < 0.45 ? DAEMON_SIZE_MIDDLE : DAEMON_SIZE_CLOSE;
    double rt[6];
    rigcal_status_t st = rigcal_calib_pose(rt, NULL, camera, points, n);
    if (st != RIGCAL_STATUS_OK)
        return st;
    /* The plate's normal (target +z) in the camera frame: the rotation's third column. Its sign is
     * the target's convention (front_z); the axis points away from the camera either way once
     * flipped to z > 0. */
    double r[9];
    rigcal_rotation_from_rvec(r, NULL, rt);
    double nx = r[2], ny = r[5], nz = r[8];
    if (nz < 0)
        nx = -nx, ny = -ny, nz = -nz;
    double angle = acos(fmin(1.0, nz)) * 180.0 / M_PI;
    if (angle < 12.0) {
        *tilt = DAEMON_TILT_FRONTAL;
    } else if (angle >= 20.0) {
        int strong = angle >= 35.0;
        /* The normal (pointing away from the camera) leans away from the edge that moved
         * away: a left edge turned away gives n_x > 0, a top edge turned away n_y > 0 (y is
         * down). */
        int t;
        if (fabs(nx) >= fabs(ny))
            t = nx > 0 ? DAEMON_TILT_LEFT : DAEMON_TILT_RIGHT;
        else
            t = ny > 0 ? DAEMON_TILT_UP : DAEMON_TILT_DOWN;
        *tilt = strong ? t + 4 : t;
    }
    return RIGCAL_STATUS_OK;
}

/* RMS distance between the left points of a candidate and of a kept view over common circles;
 * INFINITY with fewer than 4 in common. */
static double view_distance(daemon_side_t s, const daemon_view_t *k)
{
    double sum = 0;
    size_t n = 0;
    for (size_t i = 0; i < s.n; i++) {
        const rigcal_calib_point_t *q = find_id(k->left, k->n_left, s.points[i].id);
        if (!q)
            continue;
        double du = s.points[i].uv[0] - q->uv[0], dv = s.points[i].uv[1] - q->uv[1];
        sum += du * du + dv * dv;
        n++;
    }
    return n >= 4 ? sqrt(sum / (double)n) : INFINITY;
}

/* Zhang's closed form over the kept left views, once there are enough, for better pose bins. */
static void update_guess(daemon_views_t *v)
{
    if (v->n < 4 || v->guess_from_views)
        return;
    double *hs = malloc(v->n * 9 * sizeof *hs);
    double *xy = NULL, *uv = NULL;
    size_t m = 0;
    for (size_t i = 0; hs && i < v->n; i++) {
        const daemon_view_t *k = &v->views[i];
        free(xy);
        free(uv);
        xy = malloc(k->n_left * 2 * sizeof *xy);
        uv = malloc(k->n_left * 2 * sizeof *uv);
        if (!xy || !uv)
            break;
        for (size_t j = 0; j < k->n_left; j++) {
            memcpy(&xy[2 * j], k->left[j].target, 2 * sizeof *xy);
            memcpy(&uv[2 * j], k->left[j].uv, 2 * sizeof *uv);
        }
        if (rigcal_calib_homography(&hs[9 * m], NULL, xy, uv, k->n_left) == RIGCAL_STATUS_OK)
            m++;
    }
    rigcal_camera_t cam;
    if (hs && m >= 4 &&
        rigcal_calib_zhang(&cam, hs, m, v->width, v->height, 1) == RIGCAL_STATUS_OK &&
        cam.fx > 0.3 * v->width && cam.fx < 5.0 * v->width && cam.fy > 0.3 * v->width &&
        cam.fy < 5.0 * v->width) {
        v->guess = cam;
        v->guess_from_views = 1;
    }
    free(xy);
    free(uv);
    free(hs);
}

static rigcal_status_t keep(daemon_views_t *v, daemon_side_t l, daemon_side_t r, int tilt, int size,
                            int64_t ts)
{
    if (v->n == v->cap) {
        size_t cap = v->cap ? 2 * v->cap : 16;
        daemon_view_t *nv = realloc(v->views, cap * sizeof *nv);
        if (!nv)
            return RIGCAL_STATUS_NOMEM;
        v->views = nv;
        v->cap = cap;
    }
    daemon_view_t *k = &v->views[v->n];
    memset(k, 0, sizeof *k);
    k->left = malloc((l.n ? l.n : 1) * sizeof *k->left);
    k->right = malloc((r.n ? r.n : 1) * sizeof *k->right);
    if (!k->left || !k->right) {
        free(k->left);
        free(k->right);
        return RIGCAL_STATUS_NOMEM;
    }
    memcpy(k->left, l.points, l.n * sizeof *k->left);
    memcpy(k->right, r.points, r.n * sizeof *k->right);
    k->n_left = l.n;
    k->n_right = r.n;
    k->tilt = tilt;
    k->size = size;
    k->timestamp_ns = ts;
    v->n++;
    daemon_side_t sides[2] = {l, r};
    for (int cam = 0; cam < 2; cam++)
        for (size_t i = 0; i < sides[cam].n; i++) {
            int row, col;
            cell_of(&row, &col, v, sides[cam].points[i].uv);
            v->cover[cam][row][col] = 1;
        }
    if (tilt >= 0) {
        v->pose_seen[tilt][size] = 1;
        v->tilt_seen[tilt] = 1;
    }
    v->size_seen[size] = 1;
    update_guess(v);
    return RIGCAL_STATUS_OK;
}

static rigcal_status_t crop_of(rigcal_image_t *out, int32_t *x0, int32_t *y0,
                               const rigcal_image_t *img, const rigcal_calib_point_t *p, size_t n)
{
    double box[4];
    bounding_box(box, p, n);
    double umin = box[0], vmin = box[1], umax = box[2], vmax = box[3];
    double mu = 0.25 * (umax - umin) + 16, mv = 0.25 * (vmax - vmin) + 16;
    int32_t a = (int32_t)fmax(0, floor(umin - mu)), b = (int32_t)fmax(0, floor(vmin - mv));
    int32_t c = (int32_t)fmin(img->width - 1, ceil(umax + mu));
    int32_t d = (int32_t)fmin(img->height - 1, ceil(vmax + mv));
    if (n == 0 || c <= a || d <= b)
        return RIGCAL_STATUS_DEGENERATE;
    rigcal_status_t st = rigcal_image_alloc(out, c - a + 1, d - b + 1, img->format);
    if (st != RIGCAL_STATUS_OK)
        return st;
    out->bits = img->bits;
    size_t bpp = rigcal_image_format_bytes(img->format);
    for (int32_t y = b; y <= d; y++)
        memcpy(rigcal_image_row(out, y - b),
               (const uint8_t *)rigcal_image_row(img, y) + (size_t)a * bpp,
               (size_t)out->width * bpp);
    *x0 = a;
    *y0 = b;
    return RIGCAL_STATUS_OK;
}

rigcal_status_t daemon_views_keep_crops(daemon_views_t *v, const rigcal_image_t *left,
                                        const rigcal_image_t *right)
{
    if (v->n == 0)
        return RIGCAL_STATUS_INVAL;
    daemon_view_t *k = &v->views[v->n - 1];
    rigcal_status_t st =
        crop_of(&k->crop[0], &k->crop_x[0], &k->crop_y[0], left, k->left, k->n_left);
    if (st == RIGCAL_STATUS_OK)
        st = crop_of(&k->crop[1], &k->crop_x[1], &k->crop_y[1], right, k->right, k->n_right);
    if (st != RIGCAL_STATUS_OK) {
        rigcal_image_free(&k->crop[0]);
        rigcal_image_free(&k->crop[1]);
    }
    return st;
}

int daemon_views_seen(const daemon_views_t *v, daemon_side_t left, daemon_side_t right)
{
    return common_count(left, right) >= v->params.min_points;
}

int daemon_views_last_still(const daemon_views_t *v)
{
    return isfinite(v->last_motion_px) && v->last_motion_px < v->params.still_px;
}

rigcal_status_t daemon_views_track(daemon_views_t *v, daemon_side_t left, daemon_side_t right)
{
    double motion = NAN;
    if (v->have_prev) {
        double ml = motion_px(left.points, left.n, v->prev[0], v->n_prev[0]);
        double mr = motion_px(right.points, right.n, v->prev[1], v->n_prev[1]);
        motion = isnan(ml) || isnan(mr) ? NAN : fmax(ml, mr);
    }
    v->last_motion_px = motion;
    rigcal_status_t st = copy_points(&v->prev[0], &v->n_prev[0], &v->prev_cap[0], left);
    if (st == RIGCAL_STATUS_OK)
        st = copy_points(&v->prev[1], &v->n_prev[1], &v->prev_cap[1], right);
    v->have_prev = st == RIGCAL_STATUS_OK;
    return st;
}

rigcal_status_t daemon_views_offer(daemon_views_t *v, daemon_offer_t *verdict, int *tilt_out,
                                   int *size_out, daemon_side_t left, daemon_side_t right,
                                   int64_t timestamp_ns)
{
    int tilt = DAEMON_TILT_NONE, size = DAEMON_SIZE_FAR;
    if (tilt_out)
        *tilt_out = tilt;
    if (size_out)
        *size_out = size;
    rigcal_status_t st = daemon_views_track(v, left, right);
    if (st != RIGCAL_STATUS_OK)
        return st;

    if (common_count(left, right) < v->params.min_points) {
        *verdict = DAEMON_OFFER_NOT_SEEN;
        return RIGCAL_STATUS_OK;
    }
    if (daemon_views_bins(&tilt, &size, &v->guess, left.points, left.n) != RIGCAL_STATUS_OK)
        tilt = DAEMON_TILT_NONE;
    if (tilt_out)
        *tilt_out = tilt;
    if (size_out)
        *size_out = size;
    if (!v->params.keep_all && !daemon_views_last_still(v)) {
        *verdict = DAEMON_OFFER_MOVING;
        return RIGCAL_STATUS_OK;
    }
    if (v->n >= v->params.max_views) {
        *verdict = DAEMON_OFFER_FULL;
        return RIGCAL_STATUS_OK;
    }
    int useful = v->params.keep_all;
    if (!useful) {
        double nearest = INFINITY;
        for (size_t i = 0; i < v->n; i++)
            nearest = fmin(nearest, view_distance(left, &v->views[i]));
        size_t cells = new_cells(v, 0, left);
        size_t cells_r = new_cells(v, 1, right);
        cells = cells_r > cells ? cells_r : cells;
        /* A new distance or tilt bin, or a new combination of the two. */
        int new_pose = !v->size_seen[size] ||
                       (tilt >= 0 && (!v->tilt_seen[tilt] || !v->pose_seen[tilt][size]));
        useful =
            nearest >= v->params.min_change_px && (new_pose || cells >= v->params.min_new_cells);
    }
    if (!useful) {
        *verdict = DAEMON_OFFER_REDUNDANT;
        return RIGCAL_STATUS_OK;
    }
    st = keep(v, left, right, tilt, size, timestamp_ns);
    if (st != RIGCAL_STATUS_OK)
        return st;
    *verdict = DAEMON_OFFER_KEPT;
    return RIGCAL_STATUS_OK;
}

static double coverage(const daemon_views_t *v, int cam)
{
    int n = 0;
    for (int r = 0; r < DAEMON_GRID_ROWS; r++)
        for (int c = 0; c < DAEMON_GRID_COLS; c++)
            n += v->cover[cam][r][c] != 0;
    return (double)n / (DAEMON_GRID_ROWS * DAEMON_GRID_COLS);
}

/* The least covered of the 3 x 3 zones of either camera's image, with its coverage. */
static const char *worst_zone(const daemon_views_t *v, double *fraction)
{
    static const char *const names[3][3] = {
        {"the top-left corner", "the top edge", "the top-right corner"},
        {"the left edge", "the centre", "the right edge"},
        {"the bottom-left corner", "the bottom edge", "the bottom-right corner"}};
    const char *worst = NULL;
    *fraction = 2.0;
    for (int zr = 0; zr < 3; zr++)
        for (int zc = 0; zc < 3; zc++) {
            for (int cam = 0; cam < 2; cam++) {
                int n = 0, covered = 0;
                for (int r = 0; r < DAEMON_GRID_ROWS; r++)
                    for (int c = 0; c < DAEMON_GRID_COLS; c++) {
                        if (r * 3 / DAEMON_GRID_ROWS != zr || c * 3 / DAEMON_GRID_COLS != zc)
                            continue;
                        n++;
                        covered += v->cover[cam][r][c] != 0;
                    }
                double f = n ? (double)covered / n : 1.0;
                if (f < *fraction) {
                    *fraction = f;
                    worst = names[zr][zc];
                }
            }
        }
    return worst;
}

void daemon_views_progress(const daemon_views_t *v, daemon_progress_t *p)
{
    memset(p, 0, sizeof *p);
    const daemon_views_params_t *prm = &v->params;
    p->kept = v->n;
    p->wanted = prm->wanted;
    p->coverage[0] = coverage(v, 0);
    p->coverage[1] = coverage(v, 1);
    static const char *const tilt_hint[] = {"hold the target facing the cameras",
                                            "tilt the target left",
                                            "tilt the target right",
                                            "tilt the target up",
                                            "tilt the target down",
                                            "tilt the target further left",
                                            "tilt the target further right",
                                            "tilt the target further up",
                                            "tilt the target further down"};
    const char *hint = NULL;
    char buf[96];
    /* In order of what matters most for the lens and the rig: the frontal view and distances,
     * the four tilt directions, the image corners, strong tilts, then simply more views. */
    if (!v->tilt_seen[DAEMON_TILT_FRONTAL])
        hint = tilt_hint[DAEMON_TILT_FRONTAL];
    else if (!v->size_seen[DAEMON_SIZE_CLOSE])
        hint = "closer";
    else if (!v->size_seen[DAEMON_SIZE_FAR])
        hint = "farther";
    for (int t = DAEMON_TILT_LEFT; !hint && t <= DAEMON_TILT_DOWN; t++)
        if (!v->tilt_seen[t] && !v->tilt_seen[t + 4])
            hint = tilt_hint[t];
    double zone_fraction;
    const char *zone = worst_zone(v, &zone_fraction);
    if (!hint && zone && zone_fraction < 0.5) {
        snprintf(buf, sizeof buf, "cover %s", zone);
        hint = buf;
    }
    for (int t = DAEMON_TILT_LEFT_STRONG; !hint && t <= DAEMON_TILT_DOWN_STRONG; t++)
        if (!v->tilt_seen[t])
            hint = tilt_hint[t];
    if (!hint && p->coverage[0] < prm->min_coverage)
        hint = "move the target to the parts of the left image not yet covered";
    if (!hint && p->coverage[1] < prm->min_coverage)
        hint = "move the target to the parts of the right image not yet covered";
    /* Strong tilts are asked for but not required: two of the four suffice. */
    int strong = 0;
    for (int t = DAEMON_TILT_LEFT_STRONG; t <= DAEMON_TILT_DOWN_STRONG; t++)
        strong += v->tilt_seen[t];
    int tilts = 1;
    for (int t = DAEMON_TILT_LEFT; t <= DAEMON_TILT_DOWN; t++)
        tilts &= v->tilt_seen[t] || v->tilt_seen[t + 4];
    int requirements = v->tilt_seen[DAEMON_TILT_FRONTAL] && v->size_seen[DAEMON_SIZE_CLOSE] &&
                       v->size_seen[DAEMON_SIZE_FAR] && tilts && strong >= 2 &&
                       p->coverage[0] >= prm->min_coverage && p->coverage[1] >= prm->min_coverage;
    if (!hint && v->n < prm->min_views)
        hint = "more views: move the target to a new place and hold it still";
    /* Keeping every frame is a comparison run: the set is calibrated when the input ends. */
    p->sufficient =
        !prm->keep_all && (v->n >= prm->max_views || (requirements && v->n >= prm->min_views));
    snprintf(p->hint, sizeof p->hint, "%s", p->sufficient || !hint ? "" : hint);
}
