/* SPDX-License-Identifier: MIT */
/* The daemon's loop: capture, detect, keep views, calibrate, write the rig file, watch for drift.
 */
#include "daemon.h"

#include <errno.h>
#include <fcntl.h>
#include <libgen.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

#include "drift.h"
#include "rigcal/detect.h"
#include "rigcal/rigfile.h"
#include "rigcal/target.h"
#include "rigcalib.h"
#include "rigtruth.h"
#include "status.h"

void daemon_options_init(daemon_options_t *o)
{
    memset(o, 0, sizeof *o);
    daemon_capture_params_init(&o->capture);
    daemon_views_params_init(&o->views);
    o->model = RIGCAL_MODEL_BROWN5;
    o->drift_threshold_px = 0.1;
    o->drift_window = 5;
    o->recalibrate_on_drift = 1;
    o->reconnect_s = 30.0;
    o->log_level = RIGCAL_LOG_INFO;
    o->redetect = 2;
}

typedef struct {
    const daemon_options_t *o;
    rigcal_target_t *target;
    size_t n_circles;
    rigcal_detector_t *det[2];
    rigcal_detect_point_t *dpts;
    rigcal_calib_point_t *cpts[2];
    daemon_capture_t *cap;
    int32_t width, height;
    daemon_views_t views;
    daemon_drift_t drift;
    daemon_status_t st;
    rigcal_rig_t rig;
    rigcal_rig_info_t info;
    int have_rig, rig_from_file, pending_write;
    daemon_rig_summary_t summary;
    int have_summary;
    daemon_rig_truth_t truth;
    int have_truth;
    char truth_path[4096];
    double detect_ms, loop_ms; /* thread CPU time, all pairs */
    double last_status_wall, last_write_try;
    char last_progress[256];
    int calib_failed;
    size_t failed_views; /* views kept when the last fit failed */
    uint64_t drift_flags;
    double drift_flag_seconds; /* of target views, first flag since the rig was set */
    uint64_t drift_flag_views;
} daemon_t;

static void logf_(const daemon_t *d, rigcal_log_level_t level, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));
static void logf_(const daemon_t *d, rigcal_log_level_t level, const char *fmt, ...)
{
    static const char *const names[] = {"error", "warning", "info", "debug"};
    if (level > d->o->log_level)
        return;
    va_list ap;
    va_start(ap, fmt);
    fprintf(stderr, "rigcal run: %s: ", names[level]);
    vfprintf(stderr, fmt, ap);
    fputc('\n', stderr);
    va_end(ap);
}

static void lib_log(void *user, rigcal_log_level_t level, const char *message)
{
    logf_(user, level, "%s", message);
}

static double thread_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

static double wall_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static void set_error(daemon_t *d, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void set_error(daemon_t *d, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(d->st.last_error, sizeof d->st.last_error, fmt, ap);
    va_end(ap);
}

static void write_status(daemon_t *d, int force)
{
    double now = wall_s();
    if (!d->o->status_file || (!force && now - d->last_status_wall < 1.0))
        return;
    d->last_status_wall = now;
    d->st.cpu_ms_per_pair = d->st.pairs ? d->loop_ms / (double)d->st.pairs : NAN;
    char msg[256];
    if (daemon_status_write(d->o->status_file, &d->st, msg, sizeof msg) != RIGCAL_STATUS_OK)
        logf_(d, RIGCAL_LOG_WARN, "status file: %s", msg);
}

static void set_state(daemon_t *d, daemon_state_t s)
{
    if (d->st.state == s)
        return;
    d->st.state = s;
    logf_(d, RIGCAL_LOG_INFO, "state: %s", daemon_state_name(s));
    write_status(d, 1);
}

/* The person's progress line, printed when it changes. */
static void progress(daemon_t *d)
{
    daemon_progress_t p;
    daemon_views_progress(&d->views, &p);
    d->st.kept = p.kept;
    d->st.wanted = p.wanted;
    d->st.coverage[0] = p.coverage[0];
    d->st.coverage[1] = p.coverage[1];
    snprintf(d->st.hint, sizeof d->st.hint, "%s", p.hint);
    char line[256];
    snprintf(line, sizeof line, "views %zu/%zu, coverage left %.0f%% right %.0f%%%s%s", p.kept,
             p.wanted, 100 * p.coverage[0], 100 * p.coverage[1], p.hint[0] ? ": " : "", p.hint);
    if (strcmp(line, d->last_progress) != 0) {
        snprintf(d->last_progress, sizeof d->last_progress, "%s", line);
        logf_(d, RIGCAL_LOG_INFO, "%s", line);
    }
}

/* Can a file be created in the rig file's folder? Checked before any work, so an unwritable
 * folder is reported at once rather than after the views are shown. */
static int probe_folder(const char *path, char *msg, size_t msg_size)
{
    char *copy = strdup(path);
    if (!copy)
        return -1;
    char probe[4200];
    snprintf(probe, sizeof probe, "%s/.rigcal-run-probe-%ld", dirname(copy), (long)getpid());
    free(copy);
    int fd = open(probe, O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0600);
    if (fd < 0) {
        snprintf(msg, msg_size, "cannot create files beside %s: %s", path, strerror(errno));
        return -1;
    }
    close(fd);
    unlink(probe);
    return 0;
}

/* Detects the target in one image; the identified circles go to d->cpts[side]. */
static rigcal_status_t detect_side(daemon_t *d, int side, const rigcal_image_t *img,
                                   const rigcal_camera_t *camera, daemon_side_t *out)
{
    rigcal_detect_result_t res;
    rigcal_status_t st =
        rigcal_detect(d->dpts, d->n_circles, &res, d->det[side], img, camera, NULL);
    if (st != RIGCAL_STATUS_OK && st != RIGCAL_STATUS_RANGE)
        return st;
    for (size_t k = 0; k < res.n_points && k < d->n_circles; k++) {
        d->cpts[side][k].id = d->dpts[k].id;
        memcpy(d->cpts[side][k].target, d->dpts[k].target, sizeof d->dpts[k].target);
        memcpy(d->cpts[side][k].uv, d->dpts[k].centre, sizeof d->dpts[k].centre);
    }
    out->points = d->cpts[side];
    out->n = res.n_points < d->n_circles ? res.n_points : d->n_circles;
    return RIGCAL_STATUS_OK;
}

static void print_rig_summary(daemon_t *d, const char *what)
{
    const rigcal_rig_t *r = &d->rig;
    const double *rt = r->rt_right_left;
    printf("rigcal run: %s\n", what);
    if (d->have_summary) {
        const daemon_rig_summary_t *s = &d->summary;
        printf("  pairs used %zu of %zu kept views\n", s->n_pairs_used, s->n_pairs);
        printf("  reprojection RMS %.4f px (left %.4f, right %.4f), epipolar RMS %.4f px\n",
               s->rms_px, s->rms_left_px, s->rms_right_px, s->epipolar_rms_px);
        printf("  sigma: rotation %.5f deg, translation %.4f mm; the two initial estimates "
               "differ by %.4f deg, %.3f mm\n",
               s->sigma_rotation_deg, s->sigma_translation_mm, s->initial_disagreement_deg,
               s->initial_disagreement_mm);
        printf("  calibration: %.0f ms thread CPU time\n", s->cpu_ms);
        if (s->message[0])
            printf("  note: %s\n", s->message);
    }
    printf("  left:  fx %.3f fy %.3f cx %.3f cy %.3f k1 %.5f k2 %.5f\n", r->left.fx, r->left.fy,
           r->left.cx, r->left.cy, r->left.dist[0], r->left.dist[1]);
    printf("  right: fx %.3f fy %.3f cx %.3f cy %.3f k1 %.5f k2 %.5f\n", r->right.fx, r->right.fy,
           r->right.cx, r->right.cy, r->right.dist[0], r->right.dist[1]);
    printf("  R (rotation vector, deg) %.4f %.4f %.4f, T (mm) %.4f %.4f %.4f, baseline %.4f mm\n",
           rt[0] * 180 / M_PI, rt[1] * 180 / M_PI, rt[2] * 180 / M_PI, rt[3], rt[4], rt[5],
           sqrt(rt[3] * rt[3] + rt[4] * rt[4] + rt[5] * rt[5]));
    if (d->have_truth) {
        daemon_rig_error_t e;
        daemon_rig_error(&e, &d->truth, &r->left, &r->right, rt);
        printf("  versus the recording's truth (%s):\n", d->truth_path);
        printf("    rotation %.5f deg, translation %.4f mm (baseline %+.4f mm)\n", e.rotation_deg,
               e.translation_mm, e.baseline_mm);
        printf("    focal length %.3f / %.3f px, principal point %.3f / %.3f px (left / right)\n",
               e.focal_px[0], e.focal_px[1], e.principal_px[0], e.principal_px[1]);
    }
    fflush(stdout);
}

/* Detects every kept view again in its crops with the lenses of `rig` (a crop is its camera with
 * the principal point moved by the crop's corner). Views whose two sides both come out with
 * enough common circles get the new points. Returns how many views were redone. */
static size_t redetect_views(daemon_t *d, const rigcal_rig_t *rig)
{
    size_t redone = 0;
    for (size_t i = 0; i < d->views.n; i++) {
        daemon_view_t *k = &d->views.views[i];
        if (!k->crop[0].data || !k->crop[1].data)
            continue;
        daemon_side_t side[2];
        for (int s = 0; s < 2; s++) {
            rigcal_camera_t cam = s ? rig->right : rig->left;
            cam.cx -= k->crop_x[s];
            cam.cy -= k->crop_y[s];
            cam.width = k->crop[s].width;
            cam.height = k->crop[s].height;
            if (detect_side(d, s, &k->crop[s], &cam, &side[s]) != RIGCAL_STATUS_OK)
                side[s].n = 0;
            for (size_t j = 0; j < side[s].n; j++) {
                d->cpts[s][j].uv[0] += k->crop_x[s];
                d->cpts[s][j].uv[1] += k->crop_y[s];
            }
        }
        if (!daemon_views_seen(&d->views, side[0], side[1]) || side[0].n < k->n_left ||
            side[1].n < k->n_right)
            continue;
        rigcal_calib_point_t *nl = realloc(k->left, side[0].n * sizeof *nl);
        if (nl)
            k->left = nl;
        rigcal_calib_point_t *nr = realloc(k->right, side[1].n * sizeof *nr);
        if (nr)
            k->right = nr;
        if (!nl || !nr)
            continue;
        memcpy(k->left, side[0].points, side[0].n * sizeof *k->left);
        memcpy(k->right, side[1].points, side[1].n * sizeof *k->right);
        k->n_left = side[0].n;
        k->n_right = side[1].n;
        redone++;
    }
    return redone;
}

/* Fits the rig from the kept views and writes it. Returns 0 on a written (or pending) rig. */
static int calibrate_and_write(daemon_t *d, const char *why)
{
    daemon_state_t before = d->st.state;
    set_state(d, DAEMON_STATE_CALIBRATING);
    logf_(d, RIGCAL_LOG_INFO, "calibrating from %zu views (%s)", d->views.n, why);
    rigcal_rig_t rig;
    rigcal_rig_info_t info;
    daemon_rig_summary_t sum;
    char source[256];
    snprintf(source, sizeof source, "rigcal run: target %s, %zu views from %s", d->o->target_spec,
             d->views.n, d->o->capture.replay ? d->o->capture.replay : "live cameras");
    rigcal_status_t st = daemon_rig_calibrate(&rig, &info, &sum, d->views.views, d->views.n,
                                              d->width, d->height, d->o->model, source);
    for (int round = 1; st == RIGCAL_STATUS_OK && round <= d->o->redetect; round++) {
        /* The true centres of the first fit were found without a lens; with the fitted lenses
         * they are exact in undistorted coordinates (as rigcal calibrate's rounds). */
        size_t redone = redetect_views(d, &rig);
        if (redone == 0)
            break;
        if (redone < d->views.n)
            logf_(d, RIGCAL_LOG_WARN, "round %d: %zu of %zu views detected again", round, redone,
                  d->views.n);
        rigcal_rig_t rig2;
        rigcal_rig_info_t info2;
        daemon_rig_summary_t sum2;
        rigcal_status_t s2 = daemon_rig_calibrate(&rig2, &info2, &sum2, d->views.views, d->views.n,
                                                  d->width, d->height, d->o->model, source);
        if (s2 != RIGCAL_STATUS_OK) {
            logf_(d, RIGCAL_LOG_WARN, "round %d after detecting again: %s; keeping round %d", round,
                  sum2.message, round - 1);
            break;
        }
        logf_(d, RIGCAL_LOG_INFO,
              "round %d (views detected again with the fitted lenses): "
              "rms %.4f px (was %.4f)",
              round, sum2.rms_px, sum.rms_px);
        sum2.cpu_ms += sum.cpu_ms;
        rig = rig2;
        info = info2;
        sum = sum2;
    }
    if (st != RIGCAL_STATUS_OK) {
        set_error(d, "calibration failed: %s: %s", rigcal_status_name(st), sum.message);
        logf_(d, RIGCAL_LOG_ERROR, "%s", d->st.last_error);
        d->calib_failed = 1;
        d->failed_views = d->views.n;
        set_state(d, before == DAEMON_STATE_CALIBRATING ? DAEMON_STATE_COLLECTING : before);
        return -1;
    }
    d->calib_failed = 0;
    d->rig = rig;
    d->info = info;
    d->summary = sum;
    d->have_summary = 1;
    d->have_rig = 1;
    d->rig_from_file = 0;
    d->st.have_rig = 1;
    d->st.rig_rms_px = rig.rms_px;
    d->pending_write = 1;
    daemon_drift_reset(&d->drift);
    d->st.drift_flagged = 0;
    d->st.drift_px = d->st.epipolar_px = d->st.reprojection_px = NAN;
    d->st.drift_checks = 0;
    set_state(d, DAEMON_STATE_WATCHING);
    return 0;
}

/* Writes a pending rig. Returns 0 when written or nothing pending. */
static int flush_rig(daemon_t *d)
{
    if (!d->pending_write)
        return 0;
    d->last_write_try = wall_s();
    rigcal_file_error_t ferr;
    memset(&ferr, 0, sizeof ferr);
    rigcal_status_t st = rigcal_rig_save(&ferr, d->o->out, &d->rig, &d->info);
    if (st != RIGCAL_STATUS_OK) {
        d->st.write_failures++;
        set_error(d, "%s: not written (%s); the previous file is untouched, retrying", d->o->out,
                  ferr.message[0] ? ferr.message : rigcal_strerror(st));
        logf_(d, RIGCAL_LOG_ERROR, "%s", d->st.last_error);
        write_status(d, 1);
        return -1;
    }
    d->pending_write = 0;
    d->st.rigs_written++;
    logf_(d, RIGCAL_LOG_INFO, "wrote %s", d->o->out);
    print_rig_summary(d, "rig written");
    write_status(d, 1);
    return 0;
}

static void dump_status(daemon_t *d)
{
    char line[1024];
    d->st.cpu_ms_per_pair = d->st.pairs ? d->loop_ms / (double)d->st.pairs : NAN;
    daemon_status_line(line, sizeof line, &d->st);
    fprintf(stderr, "rigcal run: status: %s\n", line);
}

/* One pair of detections while a rig is in place. */
static void watch_pair(daemon_t *d, daemon_side_t l, daemon_side_t r, int64_t ts)
{
    daemon_view_check_t c;
    if (daemon_view_check(&c, &d->rig.left, &d->rig.right, d->rig.rt_right_left, l.points, l.n,
                          r.points, r.n) != RIGCAL_STATUS_OK)
        return;
    d->st.drift_checks++;
    int flagged = daemon_drift_add(&d->drift, &c, ts);
    d->st.drift_px = daemon_drift_figure(&d->drift);
    d->st.reprojection_px = daemon_drift_reprojection(&d->drift);
    d->st.epipolar_px = daemon_drift_epipolar(&d->drift);
    logf_(d, RIGCAL_LOG_DEBUG, "check: reprojection %.3f px, epipolar %.3f px (median %.3f)",
          c.reprojection_rms_px, c.epipolar_rms_px, d->st.drift_px);
    if (!flagged)
        return;
    d->st.drift_flagged = 1;
    d->drift_flags++;
    double secs = (double)(d->drift.flagged_ns - d->drift.first_ns) * 1e-9;
    if (d->drift_flags == 1) {
        d->drift_flag_seconds = secs;
        d->drift_flag_views = d->drift.flagged_at;
    }
    set_error(d,
              "drift: median reprojection %.3f px (epipolar %.3f px) over the last %zu views "
              "exceeds %.3f px",
              d->st.drift_px, d->st.epipolar_px, d->drift.n, d->o->drift_threshold_px);
    logf_(d, RIGCAL_LOG_WARN, "%s; flagged after %llu checked views, %.2f s after the first",
          d->st.last_error, (unsigned long long)d->drift.flagged_at, secs);
    write_status(d, 1);
    if (d->o->recalibrate_on_drift) {
        logf_(d, RIGCAL_LOG_INFO, "drift: collecting fresh views to recalibrate");
        daemon_views_reset(&d->views);
        d->last_progress[0] = '\0';
        set_state(d, DAEMON_STATE_COLLECTING);
    }
}

static int setup(daemon_t *d, char *msg, size_t msg_size)
{
    const daemon_options_t *o = d->o;
    rigcal_target_error_t terr;
    memset(&terr, 0, sizeof terr);
    if (rigcal_target_from_spec(&d->target, &terr, o->target_spec) != RIGCAL_STATUS_OK) {
        snprintf(msg, msg_size, "target '%s': %s", o->target_spec, terr.message);
        return DAEMON_EXIT_INPUT;
    }
    rigcal_target_circles(d->target, &d->n_circles);
    rigcal_detect_params_t dp;
    rigcal_detect_params_init(&dp);
    if (o->log_level >= RIGCAL_LOG_DEBUG)
        dp.log = (rigcal_log_t){lib_log, d, RIGCAL_LOG_WARN};
    d->dpts = calloc(d->n_circles, sizeof *d->dpts);
    d->cpts[0] = calloc(d->n_circles, sizeof *d->cpts[0]);
    d->cpts[1] = calloc(d->n_circles, sizeof *d->cpts[1]);
    if (!d->dpts || !d->cpts[0] || !d->cpts[1] ||
        rigcal_detector_create(&d->det[0], d->target, &dp) != RIGCAL_STATUS_OK ||
        rigcal_detector_create(&d->det[1], d->target, &dp) != RIGCAL_STATUS_OK) {
        snprintf(msg, msg_size, "cannot create the detectors");
        return DAEMON_EXIT_FAILURE;
    }
    if (probe_folder(o->out, msg, msg_size))
        return DAEMON_EXIT_FAILURE;
    if (o->truth || o->capture.replay) {
        char path[4096];
        if (o->truth)
            snprintf(d->truth_path, sizeof d->truth_path, "%s", o->truth);
        else
            snprintf(d->truth_path, sizeof d->truth_path, "%s/truth.json", o->capture.replay);
        snprintf(path, sizeof path, "%s", d->truth_path);
        if (o->truth || access(path, F_OK) == 0) {
            if (daemon_rig_truth_read(&d->truth, path, msg, msg_size) != RIGCAL_STATUS_OK)
                return DAEMON_EXIT_INPUT;
            d->have_truth = 1;
        }
    }
    daemon_capture_params_t cp = o->capture;
    cp.log = (rigcal_log_t){lib_log, d,
                            o->log_level >= RIGCAL_LOG_DEBUG ? RIGCAL_LOG_DEBUG : RIGCAL_LOG_WARN};
    rigcal_status_t st = daemon_capture_open(&d->cap, &cp, msg, msg_size);
    if (st != RIGCAL_STATUS_OK)
        return st == RIGCAL_STATUS_NOMEM ? DAEMON_EXIT_FAILURE : DAEMON_EXIT_INPUT;
    daemon_capture_size(d->cap, &d->width, &d->height);
    if (daemon_views_init(&d->views, &o->views, d->width, d->height) != RIGCAL_STATUS_OK) {
        snprintf(msg, msg_size, "bad view-selection settings");
        return DAEMON_EXIT_USAGE;
    }
    d->st.wanted = d->views.params.wanted;
    daemon_drift_init(&d->drift, o->drift_window, o->drift_threshold_px);
    d->st.drift_threshold_px = o->drift_threshold_px;

    /* A rig file already there (a restart): watch with it instead of calibrating again. */
    if (!o->fresh && access(o->out, F_OK) == 0) {
        rigcal_file_error_t ferr;
        memset(&ferr, 0, sizeof ferr);
        st = rigcal_rig_load(&d->rig, &d->info, &ferr, o->out);
        if (st == RIGCAL_STATUS_OK &&
            (d->rig.left.width != d->width || d->rig.left.height != d->height)) {
            logf_(d, RIGCAL_LOG_WARN,
                  "%s is for %dx%d images, the cameras give %dx%d: "
                  "calibrating anew (the file is replaced only by a new rig)",
                  o->out, (int)d->rig.left.width, (int)d->rig.left.height, (int)d->width,
                  (int)d->height);
        } else if (st == RIGCAL_STATUS_OK) {
            d->have_rig = 1;
            d->rig_from_file = 1;
            d->st.have_rig = 1;
            d->st.rig_rms_px = d->rig.rms_px;
            logf_(d, RIGCAL_LOG_INFO, "loaded %s: watching for drift", o->out);
        } else {
            logf_(d, RIGCAL_LOG_WARN,
                  "%s does not load (%s): calibrating anew; it is replaced "
                  "only by a new rig",
                  o->out, ferr.message[0] ? ferr.message : rigcal_strerror(st));
        }
    }
    return DAEMON_EXIT_OK;
}

static void teardown(daemon_t *d)
{
    daemon_capture_destroy(d->cap);
    daemon_views_free(&d->views);
    rigcal_detector_destroy(d->det[0]);
    rigcal_detector_destroy(d->det[1]);
    free(d->dpts);
    free(d->cpts[0]);
    free(d->cpts[1]);
    rigcal_target_destroy(d->target);
}

static void final_summary(daemon_t *d)
{
    if (d->have_rig && d->rig_from_file)
        print_rig_summary(d, "rig in use (loaded from the rig file)");
    struct rusage ru;
    getrusage(RUSAGE_SELF, &ru);
    uint64_t pairs, unpaired, dropped;
    daemon_capture_counts(d->cap, &pairs, &unpaired, &dropped);
    printf("rigcal run: summary\n");
    printf("  frame pairs %llu (unpaired frames %llu, dropped %llu); target in both cameras in "
           "%llu, still in %llu; views kept %zu (wanted %zu)\n",
           (unsigned long long)d->st.pairs, (unsigned long long)unpaired,
           (unsigned long long)dropped, (unsigned long long)d->st.seen,
           (unsigned long long)d->st.still, d->views.n, d->views.params.wanted);
    if (d->st.pairs)
        printf("  CPU per pair (thread CPU time): detection %.2f ms, whole loop %.2f ms "
               "(frame decode, views, drift)\n",
               d->detect_ms / (double)d->st.pairs, d->loop_ms / (double)d->st.pairs);
    printf("  peak resident memory %.1f MB\n", (double)ru.ru_maxrss / 1024.0);
    if (d->have_rig) {
        printf("  drift: %llu live views checked", (unsigned long long)d->st.drift_checks);
        if (isfinite(d->st.drift_px))
            printf(", drift figure %.4f px (median reprojection %.4f px, epipolar %.4f px; "
                   "threshold %.3f px)",
                   d->st.drift_px, d->st.reprojection_px, d->st.epipolar_px,
                   d->o->drift_threshold_px);
        printf("\n");
        if (d->drift_flags)
            printf("  drift flagged %llu time(s); first after %llu checked views, %.2f s of "
                   "target views\n",
                   (unsigned long long)d->drift_flags, (unsigned long long)d->drift_flag_views,
                   d->drift_flag_seconds);
    }
    fflush(stdout);
}

int daemon_run(const daemon_options_t *o)
{
    daemon_t *d = calloc(1, sizeof *d);
    if (!d) {
        fprintf(stderr, "rigcal run: out of memory\n");
        return DAEMON_EXIT_FAILURE;
    }
    d->o = o;
    daemon_status_init(&d->st);
    char msg[512] = "";
    int rc = setup(d, msg, sizeof msg);
    if (rc != DAEMON_EXIT_OK) {
        logf_(d, RIGCAL_LOG_ERROR, "%s", msg);
        d->st.state = DAEMON_STATE_FAILED;
        snprintf(d->st.last_error, sizeof d->st.last_error, "%.*s",
                 (int)sizeof d->st.last_error - 1, msg);
        write_status(d, 1);
        teardown(d);
        free(d);
        return rc;
    }
    set_state(d, d->have_rig ? DAEMON_STATE_WATCHING : DAEMON_STATE_COLLECTING);
    if (!d->have_rig)
        progress(d);
    double lost_since = 0;
    int camera_gone = 0;
    for (;;) {
        if (*o->stop)
            break;
        if (*o->dump) {
            *o->dump = 0;
            dump_status(d);
        }
        if (*o->recalibrate) {
            *o->recalibrate = 0;
            if (d->views.n >= 3) {
                if (calibrate_and_write(d, "SIGHUP") == 0)
                    flush_rig(d);
            } else {
                logf_(d, RIGCAL_LOG_WARN, "SIGHUP: only %zu views kept; collecting more",
                      d->views.n);
                set_state(d, DAEMON_STATE_COLLECTING);
            }
        }
        if (d->pending_write && wall_s() - d->last_write_try > 5.0)
            flush_rig(d);
        if (o->once && d->have_rig && !d->pending_write && !d->rig_from_file)
            break;
        if (camera_gone) {
            if (daemon_capture_reopen(d->cap, msg, sizeof msg) == RIGCAL_STATUS_OK) {
                camera_gone = 0;
                logf_(d, RIGCAL_LOG_INFO, "cameras are back");
                set_state(d, d->have_rig && d->st.state != DAEMON_STATE_COLLECTING
                                 ? DAEMON_STATE_WATCHING
                                 : DAEMON_STATE_COLLECTING);
                continue;
            }
            if (o->reconnect_s > 0 && wall_s() - lost_since > o->reconnect_s) {
                set_error(d, "a camera is gone for over %.0f s: %s", o->reconnect_s, msg);
                logf_(d, RIGCAL_LOG_ERROR, "%s", d->st.last_error);
                rc = DAEMON_EXIT_CAMERA;
                break;
            }
            write_status(d, 0);
            struct timespec ts = {0, 250000000};
            nanosleep(&ts, NULL);
            continue;
        }
        daemon_pair_t pair;
        double t0 = thread_ms();
        rigcal_status_t st = daemon_capture_next(d->cap, &pair, 200, msg, sizeof msg);
        if (st == RIGCAL_STATUS_TIMEOUT) {
            write_status(d, 0);
            continue;
        }
        if (st == RIGCAL_STATUS_NODEV) {
            if (daemon_capture_ended(d->cap)) {
                logf_(d, RIGCAL_LOG_INFO, "end of the recording");
                break;
            }
            set_error(d, "camera lost: %s", msg);
            logf_(d, RIGCAL_LOG_ERROR, "%s; trying to open it again", d->st.last_error);
            set_state(d, DAEMON_STATE_CAMERA_LOST);
            camera_gone = 1;
            lost_since = wall_s();
            continue;
        }
        if (st != RIGCAL_STATUS_OK) {
            logf_(d, RIGCAL_LOG_WARN, "frame skipped: %s", msg[0] ? msg : rigcal_strerror(st));
            continue;
        }
        double td = thread_ms();
        int watching = d->st.state == DAEMON_STATE_WATCHING;
        /* While watching, the rig's lenses make the true centres exact in undistorted
         * coordinates; while collecting no lens is known yet. */
        const rigcal_camera_t *cl = watching ? &d->rig.left : NULL;
        const rigcal_camera_t *cr = watching ? &d->rig.right : NULL;
        daemon_side_t l = {NULL, 0}, r = {NULL, 0};
        rigcal_status_t sl = detect_side(d, 0, &pair.left, cl, &l);
        rigcal_status_t sr = detect_side(d, 1, &pair.right, cr, &r);
        double t1 = thread_ms();
        d->st.pairs++;
        if (sl != RIGCAL_STATUS_OK || sr != RIGCAL_STATUS_OK) {
            daemon_capture_release(d->cap, &pair);
            logf_(d, RIGCAL_LOG_WARN, "detection failed: %s",
                  rigcal_strerror(sl != RIGCAL_STATUS_OK ? sl : sr));
            continue;
        }
        daemon_offer_t verdict = DAEMON_OFFER_NOT_SEEN;
        int tilt = DAEMON_TILT_NONE, size = DAEMON_SIZE_FAR;
        rigcal_status_t so = watching ? daemon_views_track(&d->views, l, r)
                                      : daemon_views_offer(&d->views, &verdict, &tilt, &size, l, r,
                                                           pair.timestamp_ns);
        if (verdict == DAEMON_OFFER_KEPT && d->o->redetect && !d->o->views.keep_all &&
            daemon_views_keep_crops(&d->views, &pair.left, &pair.right) != RIGCAL_STATUS_OK)
            logf_(d, RIGCAL_LOG_WARN,
                  "no memory to keep the view's pixels: it will not be "
                  "detected again with the fitted lenses");
        daemon_capture_release(d->cap, &pair);
        if (so != RIGCAL_STATUS_OK) {
            set_error(d, "out of memory keeping a view");
            logf_(d, RIGCAL_LOG_ERROR, "%s", d->st.last_error);
            rc = DAEMON_EXIT_FAILURE;
            break;
        }
        int seen = daemon_views_seen(&d->views, l, r);
        int still = seen && daemon_views_last_still(&d->views);
        d->st.seen += seen != 0;
        d->st.still += still != 0;
        if (watching) {
            if (still)
                watch_pair(d, l, r, pair.timestamp_ns);
        } else {
            logf_(d, RIGCAL_LOG_DEBUG,
                  "pair %llu: %zu/%zu circles, motion %.2f px, tilt bin %d, size bin %d: %s",
                  (unsigned long long)pair.sequence, l.n, r.n, d->views.last_motion_px, tilt, size,
                  daemon_offer_name(verdict));
            progress(d);
            daemon_progress_t p;
            daemon_views_progress(&d->views, &p);
            /* After a failed fit, try again only once the set has changed. */
            if (p.sufficient && (!d->calib_failed || d->views.n != d->failed_views) &&
                calibrate_and_write(d, "the set suffices") == 0)
                flush_rig(d);
        }
        d->detect_ms += t1 - td;
        d->loop_ms += thread_ms() - t0;
        write_status(d, 0);
    }

    /* The input ended or a stop was asked for. */
    if (!*o->stop && rc == DAEMON_EXIT_OK && d->st.state == DAEMON_STATE_COLLECTING &&
        !d->calib_failed) {
        daemon_progress_t p;
        daemon_views_progress(&d->views, &p);
        if (d->views.n >= 3) {
            if (!o->views.keep_all)
                logf_(d, RIGCAL_LOG_WARN,
                      "the input ended before the view set sufficed (%zu views; %s)", d->views.n,
                      p.hint[0] ? p.hint : "more views");
            if (calibrate_and_write(d, "end of input") == 0)
                flush_rig(d);
        } else {
            set_error(d, "%s: only %zu usable views (the target was %s)", "no rig", d->views.n,
                      d->st.seen ? "seen too rarely, or never still" : "never shown");
            logf_(d, RIGCAL_LOG_ERROR, "%s", d->st.last_error);
        }
    }
    if (d->pending_write)
        flush_rig(d);
    if (rc == DAEMON_EXIT_OK) {
        if (d->pending_write)
            rc = DAEMON_EXIT_FAILURE;
        else if (d->calib_failed && !d->have_rig)
            rc = DAEMON_EXIT_FAILURE;
        else if (!d->have_rig)
            rc = DAEMON_EXIT_NO_RIG;
    }
    d->st.state = rc == DAEMON_EXIT_OK || rc == DAEMON_EXIT_NO_RIG ? DAEMON_STATE_STOPPED
                                                                   : DAEMON_STATE_FAILED;
    final_summary(d);
    write_status(d, 1);
    teardown(d);
    free(d);
    return rc;
}
