/* SPDX-License-Identifier: MIT */
/* Stereo benchmark: rendered rigs with known truth, the real detector on both images, the
 * stereo calibration; rotation and translation errors, RMS, pairs used, solve CPU time. */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "render.h"
#include "rigcal/detect.h"
#include "rigcal/stereo.h"
#include "rigcal/target.h"

#include "test_calib_synth.h"

static double cpu_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

typedef struct {
    const char *name;
    const char *target_spec;
    rigcal_render_rig_t rig;
    int pairs;
    double z_min, z_max; /* target distance from the left camera, mm */
    double tilt_max_deg; /* plate tilt 0..this */
    double spread;       /* the plate centre within +- spread * z of the rig's mid line */
} set_t;

/* The target's pose in the left camera: its plate centre at P (left frame, mm), tilted and
 * spun by synth_pose's rotation (lattice targets have front_z -1: seen from their -z side). */
static void plate_pose(double rt[6], const rigcal_target_info_t *info, const rigcal_camera_t *c,
                       const double p[3], double tilt, double axis, double spin)
{
    synth_pose(rt, c, c->cx, c->cy, 1, tilt, axis, spin);
    double r[9];
    rigcal_rotation_from_rvec(r, NULL, rt);
    const double m[3] = {(info->plate[0] + info->plate[2]) / 2,
                         (info->plate[1] + info->plate[3]) / 2, 0};
    for (int i = 0; i < 3; i++)
        rt[3 + i] = p[i] - (r[3 * i] * m[0] + r[3 * i + 1] * m[1] + r[3 * i + 2] * m[2]);
}

/* Whole outlines inside the image with a margin of 6 px + a radius (blur, border band). */
static int all_visible(const rigcal_render_truth_point_t *t, size_t n, const rigcal_camera_t *c,
                       double r_px)
{
    for (size_t k = 0; k < n; k++) {
        const double m = 6 + 1.2 * r_px;
        if (t[k].visibility != RIGCAL_RENDER_VISIBLE || t[k].centre[0] < m || t[k].centre[1] < m ||
            t[k].centre[0] > c->width - m || t[k].centre[1] > c->height - m)
            return 0;
    }
    return 1;
}

typedef struct {
    rigcal_image_t img[2];
    rigcal_calib_point_t *pts[2], *truth_pts[2];
    size_t n[2], n_truth[2];
} frame_t;

typedef struct {
    double rot_deg, trans_mm, cpu;
    rigcal_stereo_result_t r;
    rigcal_status_t st;
} outcome_t;

static double rot_err_deg(const double a[3], const double b[3])
{
    double ra[9], rb[9], tr = 0;
    rigcal_rotation_from_rvec(ra, NULL, a);
    rigcal_rotation_from_rvec(rb, NULL, b);
    for (int i = 0; i < 9; i++)
        tr += ra[i] * rb[i];
    return acos(fmin(1, fmax(-1, 0.5 * (tr - 1)))) * 180 / M_PI;
}

static double trans_err_mm(const double a[6], const double b[6])
{
    return sqrt((a[3] - b[3]) * (a[3] - b[3]) + (a[4] - b[4]) * (a[4] - b[4]) +
                (a[5] - b[5]) * (a[5] - b[5]));
}

static outcome_t solve(const set_t *s, frame_t *fr, int n, int truth, rigcal_calib_global_t global)
{
    rigcal_stereo_pair_t *pairs = calloc((size_t)n, sizeof *pairs);
    int np = 0;
    for (int i = 0; i < n; i++) {
        if ((truth ? fr[i].n_truth[0] : fr[i].n[0]) < 4 ||
            (truth ? fr[i].n_truth[1] : fr[i].n[1]) < 4)
            continue; /* the CLI's rule: a pair not found in both cameras is left out */
        for (int side = 0; side < 2; side++) {
            rigcal_calib_view_t *v = side ? &pairs[np].right : &pairs[np].left;
            v->points = truth ? fr[i].truth_pts[side] : fr[i].pts[side];
            v->n_points = truth ? fr[i].n_truth[side] : fr[i].n[side];
            v->width = s->rig.left.width;
            v->height = s->rig.left.height;
        }
        np++;
    }
    rigcal_stereo_params_t prm;
    rigcal_stereo_params_init(&prm);
    prm.global = global;
    outcome_t o;
    const double c0 = cpu_ms();
    o.st = rigcal_stereo_calibrate(&o.r, NULL, &prm, pairs, (size_t)np);
    o.cpu = cpu_ms() - c0;
    o.rot_deg = rot_err_deg(o.r.rt_right_left, s->rig.rt_right_left);
    o.trans_mm = trans_err_mm(o.r.rt_right_left, s->rig.rt_right_left);
    free(pairs);
    return o;
}

static void print_outcome(const char *label, const set_t *s, const outcome_t *o)
{
    if (o->st != RIGCAL_STATUS_OK) {
        printf("  %-34s %s: %s\n", label, rigcal_status_name(o->st), o->r.message);
        return;
    }
    const rigcal_stereo_result_t *r = &o->r;
    printf("  %-34s rotation error %.5f deg (sigma %.5f), translation error %.4f mm (sigma "
           "%.4f), pairs %zu/%zu, rms L %.4f R %.4f px, epipolar %.4f px, outliers %zu, cpu "
           "%.1f ms (joint %.1f ms wall)\n",
           label, o->rot_deg, r->sigma_rotation_deg, o->trans_mm, r->sigma_translation_mm,
           r->n_pairs_used, r->n_pairs, r->rms_left_px, r->rms_right_px, r->epipolar_rms_px,
           r->n_outliers, o->cpu, r->joint_ms);
    printf("  %-34s initial (a) poses %.5f deg %.4f mm, (b) essential %s%.5f deg %.4f mm; they "
           "disagree by %.5f deg %.4f mm; fx L %.3f (true %.3f) R %.3f (true %.3f)\n",
           "", rot_err_deg(r->rt_from_poses, s->rig.rt_right_left),
           trans_err_mm(r->rt_from_poses, s->rig.rt_right_left),
           r->from_essential_ok ? "" : "(none) ",
           rot_err_deg(r->rt_from_essential, s->rig.rt_right_left),
           trans_err_mm(r->rt_from_essential, s->rig.rt_right_left), r->initial_disagreement_deg,
           r->initial_disagreement_mm, r->left.fx, s->rig.left.fx, r->right.fx, s->rig.right.fx);
}

/* Detected points farther than 3 px from the true image of the centre of the circle their id
 * names: wrong ids (a right id is within a fraction of a pixel). */
static size_t mislabels(const frame_t *f, int side)
{
    size_t bad = 0;
    for (size_t k = 0; k < f->n[side]; k++) {
        const rigcal_calib_point_t *q = &f->pts[side][k];
        int ok = 0;
        for (size_t t = 0; t < f->n_truth[side] && !ok; t++) {
            const rigcal_calib_point_t *e = &f->truth_pts[side][t];
            ok = e->id == q->id && hypot(e->uv[0] - q->uv[0], e->uv[1] - q->uv[1]) < 3;
        }
        bad += !ok;
    }
    return bad;
}

/* Detects both images of every frame, with the given cameras (NULL: none). Returns the number
 * of pairs whose target was found whole in both images; `*both` receives the number identified
 * (4 or more circles) in both, `*wrong` the detected points with a wrong id (against the truth). */
static int detect_all(int *both, size_t *wrong, frame_t *fr, int n, rigcal_detector_t *det,
                      size_t n_circles, const rigcal_camera_t *cams, int verbose)
{
    rigcal_detect_point_t *pts = calloc(n_circles, sizeof *pts);
    int whole = 0;
    *both = 0;
    *wrong = 0;
    for (int i = 0; i < n; i++) {
        int found = 1;
        for (int side = 0; side < 2; side++) {
            rigcal_detect_result_t res;
            rigcal_detect_stats_t stt;
            fr[i].n[side] = 0;
            if (rigcal_detect(pts, n_circles, &res, det, &fr[i].img[side],
                              cams ? &cams[side] : NULL, &stt) != RIGCAL_STATUS_OK)
                continue;
            found &= res.outcome == RIGCAL_DETECT_FOUND;
            if (verbose && res.outcome != RIGCAL_DETECT_FOUND)
                printf("    pair %d %s: %zu/%zu circles: %s (blobs %zu; rejected: size %zu, fill "
                       "%zu, border %zu, fit %zu)\n",
                       i, side ? "right" : "left", res.n_points, res.n_circles, res.reason,
                       stt.n_blobs, stt.n_rejected_size, stt.n_rejected_fill, stt.n_border,
                       stt.n_rejected_fit);
            for (size_t k = 0; k < res.n_points; k++) {
                rigcal_calib_point_t *q = &fr[i].pts[side][k];
                q->id = pts[k].id;
                q->target[0] = pts[k].target[0];
                q->target[1] = pts[k].target[1];
                q->uv[0] = pts[k].centre[0];
                q->uv[1] = pts[k].centre[1];
            }
            fr[i].n[side] = res.n_points;
            *wrong += mislabels(&fr[i], side);
        }
        whole += found;
        *both += fr[i].n[0] >= 4 && fr[i].n[1] >= 4;
    }
    free(pts);
    return whole;
}

static int run_set(const set_t *s, int quick, int verbose)
{
    rigcal_target_t *target = NULL;
    rigcal_target_error_t terr;
    if (rigcal_target_from_spec(&target, &terr, s->target_spec) != RIGCAL_STATUS_OK) {
        fprintf(stderr, "bench_stereo: target %s: %s\n", s->target_spec, terr.message);
        return 1;
    }
    rigcal_target_info_t info;
    rigcal_target_get_info(&info, target);
    size_t nc = 0;
    rigcal_target_circles(target, &nc);
    const int n = s->pairs;
    frame_t *fr = calloc((size_t)n, sizeof *fr);
    rigcal_render_truth_point_t *tr[2] = {calloc(nc, sizeof *tr[0]), calloc(nc, sizeof *tr[1])};
    synth_rng_t rng = {0x5eed + (uint64_t)n};
    const double bx = -s->rig.rt_right_left[3]; /* the right camera's x in the left frame, ~ */
    double tilts = 0, tilt_hi = 0, rmin = 1e9, rmax = 0;
    const double c0 = cpu_ms();
    for (int i = 0; i < n; i++) {
        double rt[6], rtr[6], tilt = 0;
        int ok = 0;
        for (int attempt = 0; attempt < 5000 && !ok; attempt++) {
            const double z = synth_uniform(&rng, s->z_min, s->z_max);
            const double p[3] = {0.5 * bx + synth_uniform(&rng, -s->spread, s->spread) * z,
                                 synth_uniform(&rng, -s->spread, s->spread) * z, z};
            /* Tilts spread evenly over 0..max, so the steep ones are really there. */
            tilt = ((i + synth_uniform(&rng, 0, 1)) / n) * s->tilt_max_deg * M_PI / 180;
            plate_pose(rt, &info, &s->rig.left, p, tilt, synth_uniform(&rng, 0, 2 * M_PI),
                       synth_uniform(&rng, -0.5, 0.5));
            rigcal_render_rig_pose(rtr, &s->rig, rt);
            const double r_px = s->rig.left.fx * info.radius / z;
            size_t cnt;
            ok = rigcal_render_truth(tr[0], nc, &cnt, &s->rig.left, rt, target) == 0 &&
                 rigcal_render_truth(tr[1], nc, &cnt, &s->rig.right, rtr, target) == 0 &&
                 all_visible(tr[0], nc, &s->rig.left, r_px) &&
                 all_visible(tr[1], nc, &s->rig.right, r_px);
            if (ok) {
                rmin = fmin(rmin, r_px);
                rmax = fmax(rmax, r_px);
            }
        }
        if (!ok) {
            fprintf(stderr, "bench_stereo: %s: no pose for pair %d\n", s->name, i);
            return 1;
        }
        tilts += tilt;
        tilt_hi = fmax(tilt_hi, tilt);
        rigcal_render_params_t rp;
        rigcal_render_params_init(&rp);
        rp.blur = synth_uniform(&rng, 0.5, 1.2);
        rp.noise = synth_uniform(&rng, 1, 3);
        rp.vignetting = synth_uniform(&rng, 0, 0.3);
        rp.gradient = synth_uniform(&rng, -0.3, 0.3);
        rp.gradient_angle = synth_uniform(&rng, 0, 2 * M_PI);
        rp.seed = (uint64_t)i + 1;
        for (int side = 0; side < 2; side++) {
            rigcal_image_alloc(&fr[i].img[side], s->rig.left.width, s->rig.left.height,
                               RIGCAL_IMAGE_GREY8);
            fr[i].pts[side] = calloc(nc, sizeof *fr[i].pts[side]);
            fr[i].truth_pts[side] = calloc(nc, sizeof *fr[i].truth_pts[side]);
            const rigcal_camera_t *c = side ? &s->rig.right : &s->rig.left;
            size_t cnt;
            rigcal_render_truth(tr[side], nc, &cnt, c, side ? rtr : rt, target);
            for (size_t k = 0; k < nc; k++) {
                rigcal_calib_point_t *q = &fr[i].truth_pts[side][k];
                q->id = tr[side][k].id;
                q->target[0] = tr[side][k].target[0];
                q->target[1] = tr[side][k].target[1];
                q->uv[0] = tr[side][k].centre[0];
                q->uv[1] = tr[side][k].centre[1];
            }
            fr[i].n_truth[side] = nc;
        }
        if (rigcal_render_stereo(&fr[i].img[0], &fr[i].img[1], &rp, &s->rig, rt, target) !=
            RIGCAL_STATUS_OK) {
            fprintf(stderr, "bench_stereo: %s: render failed for pair %d\n", s->name, i);
            return 1;
        }
    }
    const double render_ms = cpu_ms() - c0;
    printf("\n== %s: %s, %d pairs %dx%d, f %.0f/%.0f px, k1 %.2f/%.2f, baseline %.1f mm, z "
           "%.0f-%.0f mm, tilt 0-%.0f deg (mean %.0f), circle radius %.0f-%.0f px; rendered in "
           "%.0f ms cpu\n",
           s->name, s->target_spec, n, s->rig.left.width, s->rig.left.height, s->rig.left.fx,
           s->rig.right.fx, s->rig.left.dist[0], s->rig.right.dist[0],
           sqrt(pow(s->rig.rt_right_left[3], 2) + pow(s->rig.rt_right_left[4], 2) +
                pow(s->rig.rt_right_left[5], 2)),
           s->z_min, s->z_max, tilt_hi * 180 / M_PI, tilts / n * 180 / M_PI, rmin, rmax, render_ms);

    outcome_t o = solve(s, fr, n, 1, RIGCAL_CALIB_GLOBAL_NONE);
    print_outcome("exact centres (no detector)", s, &o);

    rigcal_detector_t *det = NULL;
    rigcal_detector_create(&det, target, NULL);
    double d0 = cpu_ms();
    int both = 0;
    size_t wrong = 0;
    int whole = detect_all(&both, &wrong, fr, n, det, nc, NULL, verbose);
    printf("  round 0: detection without a lens model: target identified in both images in "
           "%d/%d pairs, whole in both in %d, wrong ids %zu (%.0f ms cpu)\n",
           both, n, whole, wrong, cpu_ms() - d0);
    o = solve(s, fr, n, 0, RIGCAL_CALIB_GLOBAL_NONE);
    print_outcome("round 0 stereo", s, &o);
    /* As `rigcal calibrate` does: each camera fitted to the views it identified, then the
     * centres detected again through the fitted lens. */
    rigcal_camera_t cams[2];
    int cams_ok = 1;
    for (int side = 0; side < 2; side++) {
        rigcal_calib_view_t *views = calloc((size_t)n, sizeof *views);
        size_t nv = 0;
        for (int i = 0; i < n; i++)
            if (fr[i].n[side] >= 6)
                views[nv++] = (rigcal_calib_view_t){fr[i].pts[side], fr[i].n[side],
                                                    s->rig.left.width, s->rig.left.height};
        rigcal_calib_result_t cr;
        rigcal_status_t st = rigcal_calibrate(&cr, NULL, NULL, 0, NULL, NULL, views, nv);
        free(views);
        printf("  round 0 %s camera from its %zu views: %s, rms %.4f px, fx %.3f (true %.3f), "
               "k1 %.4f (true %.4f)%s%s\n",
               side ? "right" : "left", nv, rigcal_status_name(st), cr.rms_px, cr.camera.fx,
               side ? s->rig.right.fx : s->rig.left.fx, cr.camera.dist[0],
               side ? s->rig.right.dist[0] : s->rig.left.dist[0], st ? ": " : "", cr.message);
        cams[side] = cr.camera;
        cams_ok &= st == RIGCAL_STATUS_OK;
    }
    for (int round = 1; cams_ok && round <= 2; round++) {
        d0 = cpu_ms();
        whole = detect_all(&both, &wrong, fr, n, det, nc, cams, verbose);
        printf("  round %d: detection with the %s cameras: target identified in both images in "
               "%d/%d pairs, whole in both in %d, wrong ids %zu (%.0f ms cpu)\n",
               round, round == 1 ? "mono-fitted" : "round-1 stereo", both, n, whole, wrong,
               cpu_ms() - d0);
        char label[64];
        snprintf(label, sizeof label, "round %d stereo", round);
        o = solve(s, fr, n, 0, RIGCAL_CALIB_GLOBAL_NONE);
        print_outcome(label, s, &o);
        if (o.st != RIGCAL_STATUS_OK)
            break;
        if (round == 2 && !quick) {
            outcome_t o3 = solve(s, fr, n, 0, RIGCAL_CALIB_GLOBAL_CRS2);
            print_outcome("round 2 stereo, global stage CRS2", s, &o3);
        }
        cams[0] = o.r.left;
        cams[1] = o.r.right;
    }
    rigcal_detector_destroy(det);
    for (int i = 0; i < n; i++)
        for (int side = 0; side < 2; side++) {
            rigcal_image_free(&fr[i].img[side]);
            free(fr[i].pts[side]);
            free(fr[i].truth_pts[side]);
        }
    free(fr);
    free(tr[0]);
    free(tr[1]);
    rigcal_target_destroy(target);
    return 0;
}

static void camera(rigcal_camera_t *c, double f, double df, double dcx, double dcy, double k1,
                   double k2)
{
    rigcal_camera_init(c, RIGCAL_MODEL_BROWN5, 1280, 960, f + df, f + 0.7 * df, 639.5 + dcx,
                       479.5 + dcy);
    c->dist[0] = k1;
    c->dist[1] = k2;
    c->dist[2] = 0.0004;
    c->dist[3] = -0.0003;
}

int main(int argc, char **argv)
{
    int quick = 0, verbose = 0, only = -1;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--quick")) {
            quick = 1;
        } else if (!strcmp(argv[i], "--verbose")) {
            verbose = 1;
        } else if (!strcmp(argv[i], "--set") && i + 1 < argc && strlen(argv[i + 1]) == 1 &&
                   (argv[i + 1][0] == 'a' || argv[i + 1][0] == 'b')) {
            only = argv[++i][0] - 'a';
        } else {
            fprintf(stderr, "usage: bench_stereo [--quick] [--verbose] [--set a|b]\n"
                            "  --quick    few pairs per set (smoke run)\n"
                            "  --verbose  why each view not found whole was not\n"
                            "  --set X    only set (a) or (b)\n");
            return 2;
        }
    }
    setvbuf(stdout, NULL, _IOLBF, 0);
    set_t sets[2];
    memset(sets, 0, sizeof sets);
    /* (a) a moderate lens, 120 mm baseline, a slight toe-in. */
    sets[0].name = "(a) moderate lens";
    sets[0].target_spec = "agrid:11x7:25:7";
    camera(&sets[0].rig.left, 1100, 0, 3.1, -2.4, -0.12, 0.06);
    camera(&sets[0].rig.right, 1100, 6, -4.2, 1.7, -0.10, 0.05);
    const double rt_a[6] = {0.0021, -0.0352, 0.0013, -119.6, 0.42, 1.35};
    memcpy(sets[0].rig.rt_right_left, rt_a, sizeof rt_a);
    sets[0].pairs = quick ? 4 : 20;
    sets[0].z_min = 600;
    sets[0].z_max = 1000;
    sets[0].tilt_max_deg = 50;
    sets[0].spread = 0.12;
    /* (b) wide-angle lenses, large circles close up, tilts to 70 degrees. */
    sets[1].name = "(b) wide angle, close, steep";
    sets[1].target_spec = "agrid:7x5:40:14,ring=1:1:6,ring=4:3:6,ring=6:0:6";
    camera(&sets[1].rig.left, 640, 0, 2.2, 3.5, -0.35, 0.13);
    camera(&sets[1].rig.right, 640, -4, -3.3, -1.9, -0.34, 0.12);
    const double rt_b[6] = {-0.0043, -0.0518, 0.0027, -120.3, -0.61, 2.1};
    memcpy(sets[1].rig.rt_right_left, rt_b, sizeof rt_b);
    sets[1].pairs = quick ? 4 : 18;
    sets[1].z_min = 280;
    sets[1].z_max = 500;
    sets[1].tilt_max_deg = 70;
    sets[1].spread = 0.1;
    printf("bench_stereo: rendered rigs (blur 0.5-1.2 px, noise 1-3 grey levels, vignetting "
           "0-0.3, gradient +-0.3), rigcal_detect on both images, rigcal_stereo_calibrate with "
           "defaults; cpu = thread CPU time of rigcal_stereo_calibrate (both cameras' "
           "calibrations included)\n");
    int rc = 0;
    for (int i = 0; i < 2; i++)
        if (only < 0 || only == i)
            rc |= run_set(&sets[i], quick, verbose);
    return rc;
}
