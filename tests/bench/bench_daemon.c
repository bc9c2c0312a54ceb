/* SPDX-License-Identifier: MIT */
/* The daemon's figures (issue 7): rig error against the recording's truth and views needed
 * versus keeping every frame; drift of 0.1 degree flagged after how many views and seconds;
 * CPU per frame pair (the daemon's thread CPU time) and peak resident memory (wait4's ru_maxrss
 * of the daemon process) on a 1280x960, 30 fps rendered recording.
 *
 *   bench_daemon [--quick] [--big DIR]
 *
 * --quick runs the bundled recording only (the ctest smoke run); without it the 1280x960
 * recording in DIR (default: big-rig-recording in the current folder) is rendered first if it
 * is not there (several minutes). */
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include "rigcal/rigfile.h"
#include "rigtruth.h"

#define TARGET "agrid:9x6:25:7"

typedef struct {
    int status;
    double max_rss_mb;
    double cpu_s;
    char out[1 << 16];
} result_t;

/* Runs a command line through the shell with stdout captured (stderr to /dev/null), and the
 * child's resource use from wait4. */
static int run(result_t *r, const char *cmd)
{
    char path[] = "/tmp/bench_daemon_XXXXXX";
    int fd = mkstemp(path);
    if (fd < 0)
        return -1;
    pid_t pid = fork();
    if (pid < 0)
        return -1;
    if (pid == 0) {
        dup2(fd, 1);
        execl("/bin/sh", "sh", "-c", cmd, (char *)NULL);
        _exit(127);
    }
    int status;
    struct rusage ru;
    if (wait4(pid, &status, 0, &ru) != pid)
        return -1;
    r->status = WIFEXITED(status) ? WEXITSTATUS(status) : 128;
    r->max_rss_mb = (double)ru.ru_maxrss / 1024.0;
    r->cpu_s = (double)ru.ru_utime.tv_sec + (double)ru.ru_utime.tv_usec * 1e-6 +
               (double)ru.ru_stime.tv_sec + (double)ru.ru_stime.tv_usec * 1e-6;
    FILE *f = fdopen(fd, "r");
    rewind(f);
    size_t n = fread(r->out, 1, sizeof r->out - 1, f);
    r->out[n] = '\0';
    fclose(f);
    unlink(path);
    return 0;
}

static double field(const char *out, const char *key, const char *fmt)
{
    const char *p = strstr(out, key);
    double v = NAN;
    if (p)
        sscanf(p + strlen(key), fmt, &v);
    return v;
}

/* Calibrates `rec` (selection, or every frame) and prints the error against its truth. */
static int calibrate(const char *exe, const char *rec, const char *out, const char *extra,
                     const daemon_rig_truth_t *truth, const char *label)
{
    char cmd[2048];
    snprintf(cmd, sizeof cmd,
             "'%s' run --target " TARGET " --replay '%s' --out '%s' --fresh --once -q %s", exe, rec,
             out, extra);
    static result_t r;
    if (run(&r, cmd) || r.status != 0) {
        printf("  %-30s FAILED (exit %d)\n%s", label, r.status, r.out);
        return -1;
    }
    rigcal_rig_t rig;
    rigcal_file_error_t err;
    if (rigcal_rig_load(&rig, NULL, &err, out) != RIGCAL_STATUS_OK) {
        printf("  %-30s rig does not load: %s\n", label, err.message);
        return -1;
    }
    daemon_rig_error_t e;
    daemon_rig_error(&e, truth, &rig.left, &rig.right, rig.rt_right_left);
    double kept = field(r.out, "views kept ", "%lf");
    double pairs = field(r.out, "  frame pairs ", "%lf");
    double used = field(r.out, "pairs used ", "%lf");
    printf("  %-30s %4.0f views (of %4.0f pairs, %3.0f used)  rotation %.5f deg  translation "
           "%.4f mm  focal %.3f/%.3f px  rms %.4f px\n",
           label, kept, pairs, used, e.rotation_deg, e.translation_mm, e.focal_px[0], e.focal_px[1],
           rig.rms_px);
    printf("  %-30s CPU per pair %.2f ms detection, %.2f ms loop; peak RSS %.1f MB; process "
           "CPU %.1f s\n",
           "", field(r.out, "detection ", "%lf"), field(r.out, "whole loop ", "%lf"), r.max_rss_mb,
           r.cpu_s);
    return 0;
}

/* Knocks the rig in `good` by 0.1 degrees about `axis` and reports when the daemon flags it. */
static int drift(const char *exe, const char *rec, const char *good, const char *dir, int axis)
{
    rigcal_rig_t rig;
    rigcal_file_error_t err;
    if (rigcal_rig_load(&rig, NULL, &err, good) != RIGCAL_STATUS_OK)
        return -1;
    double d[6] = {0};
    d[axis] = 0.1 * M_PI / 180.0;
    rigcal_pose_compose(rig.rt_right_left, d, rig.rt_right_left);
    if (rigcal_rig_derive(&rig) != RIGCAL_STATUS_OK)
        return -1;
    char path[1024], cmd[2048];
    snprintf(path, sizeof path, "%s/knocked.yaml", dir);
    if (rigcal_rig_save(&err, path, &rig, NULL) != RIGCAL_STATUS_OK)
        return -1;
    snprintf(cmd, sizeof cmd,
             "'%s' run --target " TARGET " --replay '%s' --out '%s' --no-recalibrate -q", exe, rec,
             path);
    static result_t r;
    if (run(&r, cmd) || r.status != 0)
        return -1;
    const char *s = strstr(r.out, "drift flagged");
    unsigned views = 0;
    double secs = NAN;
    if (s)
        sscanf(s, "drift flagged %*u time(s); first after %u checked views, %lf s", &views, &secs);
    const char *axes = "xyz";
    if (s)
        printf("  0.1 deg about %c: flagged after %u still views, %.2f s of target views "
               "(figure at the end %.3f px)\n",
               axes[axis], views, secs, field(r.out, "drift figure ", "%lf"));
    else
        printf("  0.1 deg about %c: NOT flagged (figure %.3f px)\n", axes[axis],
               field(r.out, "drift figure ", "%lf"));
    return 0;
}

int main(int argc, char **argv)
{
    int quick = 0;
    const char *big = "big-rig-recording";
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--quick"))
            quick = 1;
        else if (!strcmp(argv[i], "--big") && i + 1 < argc)
            big = argv[++i];
        else {
            fprintf(stderr, "usage: bench_daemon [--quick] [--big DIR]\n");
            return 2;
        }
    }
    char dir[] = "/tmp/bench_daemon_dir_XXXXXX";
    if (!mkdtemp(dir))
        return 1;
    const char *rec = RIGCAL_FIXTURES "/rig";
    daemon_rig_truth_t truth;
    char msg[256], good[1024], all[1024];
    if (daemon_rig_truth_read(&truth, RIGCAL_FIXTURES "/rig/truth.json", msg, sizeof msg)) {
        fprintf(stderr, "%s\n", msg);
        return 1;
    }
    snprintf(good, sizeof good, "%s/rig.yaml", dir);
    snprintf(all, sizeof all, "%s/all.yaml", dir);
    printf("bench_daemon: the bundled recording (640x480, %d pairs at %.0f fps)\n", truth.frames,
           truth.fps);
    int rc = 0;
    rc |= calibrate(RIGCAL_EXE, rec, good, "", &truth, "views chosen by the daemon:");
    rc |= calibrate(RIGCAL_EXE, rec, all, "--redetect 0", &truth, "same, no re-detection:");
    rc |= calibrate(RIGCAL_EXE, rec, all, "--keep-all", &truth, "every frame (no re-detection):");
    printf("bench_daemon: drift (rig perturbed, replayed against the same recording)\n");
    for (int axis = 0; axis < 3 && rc == 0; axis++)
        rc |= drift(RIGCAL_EXE, rec, good, dir, axis);
    if (!quick) {
        struct stat st;
        char truth_path[1024], cmd[2048];
        snprintf(truth_path, sizeof truth_path, "%s/truth.json", big);
        if (stat(truth_path, &st) != 0) {
            printf("bench_daemon: rendering %s (1280x960, 30 fps; several minutes)\n", big);
            fflush(stdout);
            snprintf(cmd, sizeof cmd,
                     "'%s' --out '%s' --width 1280 --height 960 --fps 30 --hold 10 --move 8 "
                     "--format pgm --noise 0.6 2>/dev/null",
                     MAKE_RIG_EXE, big);
            if (system(cmd) != 0)
                return 1;
        }
        daemon_rig_truth_t bt;
        if (daemon_rig_truth_read(&bt, truth_path, msg, sizeof msg)) {
            fprintf(stderr, "%s\n", msg);
            return 1;
        }
        printf("bench_daemon: %s (1280x960, %d pairs at %.0f fps: %.1f ms per pair to keep up)\n",
               big, bt.frames, bt.fps, 1000.0 / bt.fps);
        char out[1024];
        snprintf(out, sizeof out, "%s/big.yaml", dir);
        rc |= calibrate(RIGCAL_EXE, big, out, "", &bt, "views chosen by the daemon:");
        snprintf(out, sizeof out, "%s/big-all.yaml", dir);
        rc |= calibrate(RIGCAL_EXE, big, out, "--redetect 0", &bt, "same, no re-detection:");
        rc |= calibrate(RIGCAL_EXE, big, out, "--keep-all", &bt, "every frame (no re-detection):");
    }
    char cmd[128];
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", dir);
    if (system(cmd) != 0)
        rc = 1;
    return rc ? 1 : 0;
}
