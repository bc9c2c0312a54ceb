/* SPDX-License-Identifier: MIT */
/* An example of firmware's side of the rig file: triangulate a stream of point pairs while the
 * rigcal daemon may rewrite the rig file at any moment. It links lib/ alone (rigcal::rigcal).
 *
 *   rigcal-firmware-example RIG.yaml < points
 *
 * Input: one line per correspondence, "uL vL uR vR" (pixels, as detected); an empty line ends a
 * frame. Between frames (never within one) the program polls the rig file with
 * rigcal_rig_watch_poll: a stat() call; when the daemon has replaced the file, the new rig is
 * loaded, checked (version, checksum, consistency) and only then swapped in. A file that does
 * not load is reported and the current rig is kept, so a frame is always triangulated with one
 * complete rig. Output: "X Y Z error" per point (mm, px; left camera frame) and, on stderr, a
 * line each time the rig changes. Exit status: 0 done, 2 bad usage, 3 no rig could be loaded. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rigcal/rigfile.h"
#include "rigcal/triangulate.h"

/* Polls the watch; on a new rig prepares the triangulator. Returns 0 when a rig is in use. */
static int refresh(rigcal_rig_watch_t *watch, rigcal_triangulator_t *tri, int *have, long frame)
{
    rigcal_rig_t rig;
    rigcal_rig_info_t info;
    rigcal_file_error_t err;
    int changed = 0;
    rigcal_status_t st = rigcal_rig_watch_poll(watch, &rig, &info, &changed, &err);
    if (st != RIGCAL_STATUS_OK) {
        fprintf(stderr, "firmware: frame %ld: rig file not used (%s)%s\n", frame,
                err.message[0] ? err.message : rigcal_strerror(st),
                *have ? "; keeping the current rig" : "");
    } else if (changed) {
        rigcal_triangulator_t fresh;
        st = rigcal_triangulator_init(&fresh, &rig);
        if (st != RIGCAL_STATUS_OK) {
            fprintf(stderr, "firmware: frame %ld: new rig refused: %s\n", frame,
                    rigcal_strerror(st));
        } else {
            *tri = fresh;
            *have = 1;
            fprintf(stderr, "firmware: frame %ld: rig loaded (made %s, %d pairs, rms %.3f px)\n",
                    frame, info.created, (int)info.n_pairs, rig.rms_px);
        }
    }
    return *have ? 0 : -1;
}

int main(int argc, char **argv)
{
    if (argc != 2 || !strcmp(argv[1], "--help")) {
        fprintf(argc == 2 ? stdout : stderr,
                "usage: rigcal-firmware-example RIG.yaml < points\n"
                "Triangulates lines 'uL vL uR vR' (an empty line ends a frame), reloading the\n"
                "rig file between frames when the daemon replaces it.\n");
        return argc == 2 ? 0 : 2;
    }
    rigcal_rig_watch_t *watch = NULL;
    if (rigcal_rig_watch_create(&watch, argv[1]) != RIGCAL_STATUS_OK)
        return 2;
    rigcal_triangulator_t tri;
    int have = 0, rc = 0;
    long frame = 0;
    char line[256];
    int at_frame_start = 1;
    while (fgets(line, sizeof line, stdin)) {
        if (at_frame_start) {
            if (refresh(watch, &tri, &have, frame) != 0) {
                rc = 3;
                break;
            }
            at_frame_start = 0;
        }
        double l[2], r[2];
        if (sscanf(line, "%lf %lf %lf %lf", &l[0], &l[1], &r[0], &r[1]) != 4) {
            /* An empty (or any non-point) line ends the frame. */
            frame++;
            at_frame_start = 1;
            printf("\n");
            fflush(stdout);
            continue;
        }
        double xyz[3], err;
        rigcal_status_t st = rigcal_triangulate(xyz, &err, &tri, RIGCAL_TRIANGULATE_OPTIMAL, l, r);
        if (st == RIGCAL_STATUS_OK)
            printf("%.6f %.6f %.6f %.4f\n", xyz[0], xyz[1], xyz[2], err);
        else
            printf("nan nan nan nan\n");
    }
    fflush(stdout);
    rigcal_rig_watch_destroy(watch);
    return rc;
}
