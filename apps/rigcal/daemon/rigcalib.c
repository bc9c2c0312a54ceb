/* SPDX-License-Identifier: MIT */
/* The rig from the kept views. The only daemon module that includes rigcal/stereo.h. */
#include "rigcalib.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "rigcal/stereo.h"

static double thread_ms(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return (double)ts.tv_sec * 1e3 + (double)ts.tv_nsec * 1e-6;
}

rigcal_status_t daemon_rig_calibrate(rigcal_rig_t *rig, rigcal_rig_info_t *info,
                                     daemon_rig_summary_t *summary, const daemon_view_t *views,
                                     size_t n, int32_t width, int32_t height, rigcal_model_t model,
                                     const char *source)
{
    memset(summary, 0, sizeof *summary);
    if (n == 0) {
        snprintf(summary->message, sizeof summary->message, "no views kept");
        return RIGCAL_STATUS_DEGENERATE;
    }
    rigcal_stereo_pair_t *pairs = calloc(n, sizeof *pairs);
    rigcal_stereo_result_t *res = calloc(1, sizeof *res);
    if (!pairs || !res) {
        free(pairs);
        free(res);
        snprintf(summary->message, sizeof summary->message, "out of memory");
        return RIGCAL_STATUS_NOMEM;
    }
    for (size_t i = 0; i < n; i++) {
        pairs[i].left = (rigcal_calib_view_t){views[i].left, views[i].n_left, width, height};
        pairs[i].right = (rigcal_calib_view_t){views[i].right, views[i].n_right, width, height};
    }
    rigcal_stereo_params_t prm;
    rigcal_stereo_params_init(&prm);
    prm.left.model = model;
    prm.right.model = model;
    double t0 = thread_ms();
    rigcal_status_t st = rigcal_stereo_calibrate(res, NULL, &prm, pairs, n);
    summary->cpu_ms = thread_ms() - t0;
    snprintf(summary->message, sizeof summary->message, "%s", res->message);
    if (st == RIGCAL_STATUS_OK) {
        memset(rig, 0, sizeof *rig);
        rig->left = res->left;
        rig->right = res->right;
        memcpy(rig->rt_right_left, res->rt_right_left, sizeof rig->rt_right_left);
        rig->rms_px = res->rms_px;
        st = rigcal_rig_derive(rig);
        if (st != RIGCAL_STATUS_OK)
            snprintf(summary->message, sizeof summary->message,
                     "the fitted rig has no rectification: %s", rigcal_strerror(st));
    }
    if (st == RIGCAL_STATUS_OK) {
        rigcal_rig_info_init(info);
        memcpy(info->sigma_left, res->sigma_left, sizeof info->sigma_left);
        memcpy(info->sigma_right, res->sigma_right, sizeof info->sigma_right);
        memcpy(info->sigma_rt_right_left, res->sigma_rt_right_left,
               sizeof info->sigma_rt_right_left);
        info->rms_left_px = res->rms_left_px;
        info->rms_right_px = res->rms_right_px;
        info->epipolar_rms_px = res->epipolar_rms_px;
        info->n_pairs = (int32_t)res->n_pairs_used;
        snprintf(info->source, sizeof info->source, "%s", source ? source : "");
        summary->rms_px = res->rms_px;
        summary->rms_left_px = res->rms_left_px;
        summary->rms_right_px = res->rms_right_px;
        summary->epipolar_rms_px = res->epipolar_rms_px;
        summary->sigma_rotation_deg = res->sigma_rotation_deg;
        summary->sigma_translation_mm = res->sigma_translation_mm;
        summary->initial_disagreement_deg = res->initial_disagreement_deg;
        summary->initial_disagreement_mm = res->initial_disagreement_mm;
        summary->n_pairs = res->n_pairs;
        summary->n_pairs_used = res->n_pairs_used;
    }
    free(pairs);
    free(res);
    return st;
}
