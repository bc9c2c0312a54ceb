/* SPDX-License-Identifier: MIT */
/* `rigcal run` end to end on the bundled rig recording: the rig comes out close to the truth,
 * a restart watches the rig it finds, a rig knocked by 0.1 degrees is flagged, and the faults
 * of issue 7 (recording end / camera gone, unwritable folder, full disk, target never shown,
 * signals, SIGKILL at random moments) stop cleanly or go on, never damaging the rig file. A real
 * camera unplugged mid-run (V4L2 ENODEV, reopen, exit 5) is tested on vivid inside the VM:
 * test_vm_daemon_unplug in tests/vm/vm_capture.c. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>

#include <cmocka.h>

#include <dirent.h>
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mount.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#include "rigcal/rigfile.h"
#include "rigtruth.h"
#include "test_tmpdir.h"

#define TARGET "agrid:9x6:25:7"
#define RECORDING RIGCAL_FIXTURES "/rig"

typedef struct {
    char dir[64];
    char rig[128];      /* the rig written by the first run: the good file of later tests */
    char rig_copy[128]; /* its bytes, for "untouched" checks */
    daemon_rig_truth_t truth;
    double run_seconds; /* wall time of a whole --once run */
} fixture_t;

typedef struct {
    int status; /* exit status, or 128 + signal */
    char out[65536];
    char err[65536];
} proc_t;

typedef struct {
    int as_nobody;       /* drop to uid/gid 65534 first (when root) */
    long fsize_limit;    /* RLIMIT_FSIZE bytes, 0: none */
    double kill_after_s; /* SIGKILL after this long, 0: never */
    int signal_after[3]; /* signals sent at signal_at[i] seconds */
    double signal_at[3];
} spawn_opts_t;

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static void slurp(char *buf, size_t cap, const char *path)
{
    FILE *f = fopen(path, "rb");
    size_t n = f ? fread(buf, 1, cap - 1, f) : 0;
    buf[n] = '\0';
    if (f)
        fclose(f);
}

/* Runs `rigcal ARGS...` (NULL-terminated) with `o`, capturing stdout and stderr. */
static void run_opts(proc_t *p, const spawn_opts_t *o, const char *const *args)
{
    char outp[] = "/tmp/rigcal_e2e_out_XXXXXX", errp[] = "/tmp/rigcal_e2e_err_XXXXXX";
    int fo = mkstemp(outp), fe = mkstemp(errp);
    assert_true(fo >= 0 && fe >= 0);
    const char *argv[64];
    int n = 0;
    argv[n++] = RIGCAL_EXE;
    for (; args[n - 1] && n < 63; n++)
        argv[n] = args[n - 1];
    argv[n] = NULL;
    double t0 = now_s();
    pid_t pid = fork();
    assert_true(pid >= 0);
    if (pid == 0) {
        dup2(fo, 1);
        dup2(fe, 2);
        int nul = open("/dev/null", O_RDONLY);
        dup2(nul, 0);
        if (o && o->fsize_limit > 0) {
            struct rlimit rl = {(rlim_t)o->fsize_limit, (rlim_t)o->fsize_limit};
            setrlimit(RLIMIT_FSIZE, &rl);
        }
        if (o && o->as_nobody && getuid() == 0) {
            if (setgid(65534) != 0 || setuid(65534) != 0)
                _exit(126);
        }
        execv(RIGCAL_EXE, (char *const *)argv);
        _exit(127);
    }
    int status = 0, sent = 0, done = 0;
    while (!done) {
        pid_t w = waitpid(pid, &status, WNOHANG);
        if (w == pid)
            break;
        double t = now_s() - t0;
        if (o && o->kill_after_s > 0 && t >= o->kill_after_s) {
            kill(pid, SIGKILL);
            waitpid(pid, &status, 0);
            done = 1;
            break;
        }
        while (o && sent < 3 && o->signal_after[sent] && t >= o->signal_at[sent])
            kill(pid, o->signal_after[sent++]);
        struct timespec ts = {0, 2000000};
        nanosleep(&ts, NULL);
    }
    p->status = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
    close(fo);
    close(fe);
    slurp(p->out, sizeof p->out, outp);
    slurp(p->err, sizeof p->err, errp);
    remove(outp);
    remove(errp);
}

#define RUN(p, o, ...)                                                                             \
    do {                                                                                           \
        const char *const args_[] = {__VA_ARGS__, NULL};                                           \
        run_opts((p), (o), args_);                                                                 \
    } while (0)

static int same_bytes(const char *a, const char *b)
{
    static char x[1 << 16], y[1 << 16];
    slurp(x, sizeof x, a);
    slurp(y, sizeof y, b);
    return x[0] != '\0' && strcmp(x, y) == 0;
}

static void copy_file(const char *to, const char *from)
{
    static char buf[1 << 16];
    slurp(buf, sizeof buf, from);
    FILE *f = fopen(to, "wb");
    assert_non_null(f);
    fputs(buf, f);
    assert_int_equal(fclose(f), 0);
}

/* Entries of `dir` other than "." and "..". */
static int count_entries(const char *dir)
{
    DIR *d = opendir(dir);
    int n = 0;
    struct dirent *e;
    while (d && (e = readdir(d)))
        n += strcmp(e->d_name, ".") && strcmp(e->d_name, "..");
    if (d)
        closedir(d);
    return n;
}

static void load_ok(rigcal_rig_t *rig, const char *path)
{
    rigcal_file_error_t err;
    rigcal_status_t st = rigcal_rig_load(rig, NULL, &err, path);
    if (st != RIGCAL_STATUS_OK)
        print_error("%s: %s\n", path, err.message);
    assert_int_equal(st, RIGCAL_STATUS_OK);
}

static int setup(void **state)
{
    fixture_t *f = calloc(1, sizeof *f);
    if (!f)
        return -1;
    if (test_tmpdir_make(f->dir, sizeof f->dir, "daemon_e2e"))
        return -1;
    snprintf(f->rig, sizeof f->rig, "%s/rig.yaml", f->dir);
    snprintf(f->rig_copy, sizeof f->rig_copy, "%s/good-rig.yaml", f->dir);
    char msg[256];
    if (daemon_rig_truth_read(&f->truth, RECORDING "/truth.json", msg, sizeof msg) !=
        RIGCAL_STATUS_OK) {
        fprintf(stderr, "%s\n", msg);
        return -1;
    }
    *state = f;
    return 0;
}

static int teardown(void **state)
{
    fixture_t *f = *state;
    test_tmpdir_remove(f->dir);
    free(f);
    return 0;
}

/* The README's first command: the recording calibrates, the rig file is written, and the rig is
 * within the reported uncertainty of the truth. */
static void test_e2e_replay_writes_rig_close_to_truth(void **state)
{
    fixture_t *f = *state;
    static proc_t p;
    char status_file[128];
    snprintf(status_file, sizeof status_file, "%s/status", f->dir);
    double t0 = now_s();
    RUN(&p, NULL, "run", "--target", TARGET, "--replay", RECORDING, "--out", f->rig, "--once",
        "--status-file", status_file);
    f->run_seconds = now_s() - t0;
    if (p.status != 0)
        print_error("%s\n%s\n", p.out, p.err);
    assert_int_equal(p.status, 0);
    assert_non_null(strstr(p.out, "rig written"));
    assert_non_null(strstr(p.out, "versus the recording's truth"));
    assert_non_null(strstr(p.err, "views 1/"));
    rigcal_rig_t rig;
    load_ok(&rig, f->rig);
    daemon_rig_error_t e;
    daemon_rig_error(&e, &f->truth, &rig.left, &rig.right, rig.rt_right_left);
    print_message("rotation %.5f deg, translation %.4f mm, focal %.3f/%.3f px (%.1f s)\n",
                  e.rotation_deg, e.translation_mm, e.focal_px[0], e.focal_px[1], f->run_seconds);
    /* About three times the fit's own 1-sigma on this recording (0.0049 deg, 0.020 mm: 10 views
     * of 640x480 renders); the replay and the fit are deterministic. */
    assert_true(e.rotation_deg < 0.015);
    assert_true(e.translation_mm < 0.06);
    static char st[4096];
    slurp(st, sizeof st, status_file);
    assert_non_null(strstr(st, "state=stopped"));
    assert_non_null(strstr(st, "written=1"));
    copy_file(f->rig_copy, f->rig);
}

/* A restart finds the rig and watches it: nothing rewritten, no drift on the same rig. */
static void test_e2e_restart_watches_existing_rig(void **state)
{
    fixture_t *f = *state;
    static proc_t p;
    RUN(&p, NULL, "run", "--target", TARGET, "--replay", RECORDING, "--out", f->rig);
    assert_int_equal(p.status, 0);
    assert_non_null(strstr(p.err, "watching for drift"));
    assert_null(strstr(p.out, "drift flagged"));
    assert_non_null(strstr(p.out, "live views checked"));
    assert_true(same_bytes(f->rig, f->rig_copy));
}

/* The rig knocked by 0.1 degrees: flagged within a few seconds of target views. */
static void test_e2e_drift_of_a_tenth_of_a_degree_flagged(void **state)
{
    fixture_t *f = *state;
    rigcal_rig_t rig;
    load_ok(&rig, f->rig_copy);
    double d[6] = {0, 0.1 * M_PI / 180, 0, 0, 0, 0};
    rigcal_pose_compose(rig.rt_right_left, d, rig.rt_right_left);
    assert_int_equal(rigcal_rig_derive(&rig), RIGCAL_STATUS_OK);
    char knocked[128];
    snprintf(knocked, sizeof knocked, "%s/knocked.yaml", f->dir);
    rigcal_file_error_t err;
    assert_int_equal(rigcal_rig_save(&err, knocked, &rig, NULL), RIGCAL_STATUS_OK);
    char before[128];
    snprintf(before, sizeof before, "%s/knocked-before.yaml", f->dir);
    copy_file(before, knocked);
    static proc_t p;
    RUN(&p, NULL, "run", "--target", TARGET, "--replay", RECORDING, "--out", knocked,
        "--no-recalibrate");
    assert_int_equal(p.status, 0);
    const char *s = strstr(p.out, "drift flagged");
    assert_non_null(s);
    unsigned views = 0;
    double secs = -1;
    assert_int_equal(
        sscanf(s, "drift flagged %*u time(s); first after %u checked views, %lf s", &views, &secs),
        2);
    print_message("flagged after %u views, %.2f s of target views\n", views, secs);
    assert_true(secs >= 0 && secs <= 5.0);
    assert_true(same_bytes(knocked, before));
    /* With recalibration (the default) the daemon collects fresh views and replaces it. */
    RUN(&p, NULL, "run", "--target", TARGET, "--replay", RECORDING, "--out", knocked);
    assert_int_equal(p.status, 0);
    assert_non_null(strstr(p.out, "rig written"));
    rigcal_rig_t fixed;
    load_ok(&fixed, knocked);
    daemon_rig_error_t e;
    daemon_rig_error(&e, &f->truth, &fixed.left, &fixed.right, fixed.rt_right_left);
    assert_true(e.rotation_deg < 0.015);
}

/* A recording folder holding the first `pairs` pairs of the bundled one (frames linked). */
static void partial_recording(char *out, size_t cap, const fixture_t *f, int pairs)
{
    snprintf(out, cap, "%s/partial-%d", f->dir, pairs);
    assert_int_equal(mkdir(out, 0777), 0);
    FILE *in = fopen(RECORDING "/frames.csv", "r");
    char path[288];
    snprintf(path, sizeof path, "%s/frames.csv", out);
    FILE *o = fopen(path, "w");
    assert_non_null(in);
    assert_non_null(o);
    char line[256];
    int n = 0;
    while (fgets(line, sizeof line, in) && n <= 2 * pairs) {
        fputs(line, o);
        char *name = strrchr(line, ',');
        if (n++ == 0 || !name)
            continue;
        name[strcspn(name, "\r\n")] = '\0';
        char from[512], to[512];
        snprintf(from, sizeof from, "%s/%s", RECORDING, name + 1);
        snprintf(to, sizeof to, "%s/%s", out, name + 1);
        assert_int_equal(symlink(from, to), 0);
    }
    fclose(in);
    assert_int_equal(fclose(o), 0);
}

/* The recording ends (the replay's NODEV, as a camera unplugged) before enough views: a clean
 * stop with exit 1, the previous rig file untouched. */
static void test_e2e_input_ends_early_keeps_previous_rig(void **state)
{
    fixture_t *f = *state;
    char rec[256], out[128];
    partial_recording(rec, sizeof rec, f, 12);
    snprintf(out, sizeof out, "%s/early.yaml", f->dir);
    copy_file(out, f->rig_copy);
    static proc_t p;
    RUN(&p, NULL, "run", "--target", TARGET, "--replay", rec, "--out", out, "--fresh");
    assert_int_equal(p.status, 1);
    assert_non_null(strstr(p.err, "end of the recording"));
    assert_non_null(strstr(p.err, "only"));
    assert_true(same_bytes(out, f->rig_copy));
}

/* No target anywhere: exit 1, no file made, the reason says so. */
static void test_e2e_target_never_shown(void **state)
{
    fixture_t *f = *state;
    char rec[128], cmd[512], out[128];
    snprintf(rec, sizeof rec, "%s/empty", f->dir);
    snprintf(cmd, sizeof cmd, "'%s' --out '%s' --no-target --holds 2 --hold 3 --move 2 2>/dev/null",
             MAKE_RIG_EXE, rec);
    assert_int_equal(system(cmd), 0);
    snprintf(out, sizeof out, "%s/never.yaml", f->dir);
    static proc_t p;
    RUN(&p, NULL, "run", "--target", TARGET, "--replay", rec, "--out", out);
    assert_int_equal(p.status, 1);
    assert_non_null(strstr(p.err, "never shown"));
    assert_int_equal(access(out, F_OK), -1);
}

/* A new folder `name` holding a copy of the good rig as rig.yaml; its paths into dir and out. */
static void folder_with_rig(char *dir, size_t dir_cap, char *out, size_t out_cap,
                            const fixture_t *f, const char *name)
{
    snprintf(dir, dir_cap, "%s/%s", f->dir, name);
    assert_int_equal(mkdir(dir, 0777), 0);
    snprintf(out, out_cap, "%s/rig.yaml", dir);
    copy_file(out, f->rig_copy);
}

/* An output folder the daemon may not write in: exit 4 at once, before any capture. */
static void test_e2e_unwritable_folder(void **state)
{
    fixture_t *f = *state;
    char dir[128], out[160];
    folder_with_rig(dir, sizeof dir, out, sizeof out, f, "readonly");
    assert_int_equal(chmod(dir, 0555), 0);
    spawn_opts_t o = {0};
    o.as_nobody = 1; /* root writes anywhere: run as nobody then */
    static proc_t p;
    RUN(&p, &o, "run", "--target", TARGET, "--replay", RECORDING, "--out", out, "--fresh");
    chmod(dir, 0755);
    assert_int_equal(p.status, 4);
    assert_non_null(strstr(p.err, "cannot create files beside"));
    assert_true(same_bytes(out, f->rig_copy));
}

/* The rig cannot be written because the file-size limit is hit mid-write (EFBIG, the kernel's
 * answer as for a full disk): reported, retried, exit 4; old file untouched, no temporary left. */
static void test_e2e_write_fails_midway_keeps_old_file(void **state)
{
    fixture_t *f = *state;
    char dir[128], out[160];
    folder_with_rig(dir, sizeof dir, out, sizeof out, f, "limited");
    spawn_opts_t o = {0};
    o.fsize_limit = 1024;
    static proc_t p;
    /* -q: the limit holds for the captured stderr file too. */
    RUN(&p, &o, "run", "--target", TARGET, "--replay", RECORDING, "--out", out, "--fresh", "--once",
        "-q");
    assert_int_equal(p.status, 4);
    assert_non_null(strstr(p.err, "not written"));
    assert_true(same_bytes(out, f->rig_copy));
    assert_int_equal(count_entries(dir), 1);
}

/* A real full disk: a 64 KiB tmpfs filled up (needs root to mount; skipped otherwise). */
static void test_e2e_full_disk_keeps_old_file(void **state)
{
    fixture_t *f = *state;
    char dir[128], out[160], filler[160];
    snprintf(dir, sizeof dir, "%s/tiny", f->dir);
    assert_int_equal(mkdir(dir, 0777), 0);
    if (mount("tmpfs", dir, "tmpfs", 0, "size=64k") != 0) {
        print_message("skipped: cannot mount a tmpfs (%s)\n", strerror(errno));
        skip();
    }
    snprintf(out, sizeof out, "%s/rig.yaml", dir);
    copy_file(out, f->rig_copy);
    snprintf(filler, sizeof filler, "%s/filler", dir);
    FILE *fl = fopen(filler, "wb");
    assert_non_null(fl);
    static char block[4096];
    while (fwrite(block, 1, sizeof block, fl) == sizeof block && fflush(fl) == 0)
        ;
    fclose(fl);
    static proc_t p;
    RUN(&p, NULL, "run", "--target", TARGET, "--replay", RECORDING, "--out", out, "--fresh",
        "--once");
    int same = same_bytes(out, f->rig_copy), entries = count_entries(dir);
    umount(dir);
    assert_int_equal(p.status, 4);
    assert_non_null(strstr(p.err, "not written"));
    assert_true(same);
    assert_int_equal(entries, 2);
}

/* SIGUSR1 prints the status, SIGHUP recalibrates from the views kept, SIGTERM stops cleanly. */
static void test_e2e_signals(void **state)
{
    fixture_t *f = *state;
    char out[128];
    snprintf(out, sizeof out, "%s/signals.yaml", f->dir);
    spawn_opts_t o = {0};
    o.signal_after[0] = SIGUSR1;
    o.signal_at[0] = 1.0;
    o.signal_after[1] = SIGHUP;
    o.signal_at[1] = 9.0;
    o.signal_after[2] = SIGTERM;
    o.signal_at[2] = 10.5;
    static proc_t p;
    RUN(&p, &o, "run", "--target", TARGET, "--replay", RECORDING, "--out", out, "--paced",
        "--fresh");
    assert_int_equal(p.status, 0);
    assert_non_null(strstr(p.err, "status: state="));
    assert_non_null(strstr(p.err, "(SIGHUP)"));
    rigcal_rig_t rig;
    load_ok(&rig, out);
}

/* SIGKILL at random moments of a run that rewrites the rig: the file always loads. */
static void test_e2e_sigkill_never_damages_rig(void **state)
{
    fixture_t *f = *state;
    char out[128];
    snprintf(out, sizeof out, "%s/killed.yaml", f->dir);
    copy_file(out, f->rig_copy);
    unsigned seed = 7;
    double span = f->run_seconds > 0.5 ? f->run_seconds : 5.0;
    for (int i = 0; i < 12; i++) {
        seed = seed * 1103515245u + 12345u;
        spawn_opts_t o = {0};
        o.kill_after_s = 0.05 + span * (double)((seed >> 8) % 1000) / 1000.0;
        static proc_t p;
        RUN(&p, &o, "run", "--target", TARGET, "--replay", RECORDING, "--out", out, "--fresh",
            "--once");
        rigcal_rig_t rig;
        load_ok(&rig, out);
    }
}

/* Sends one frame of a single correspondence to the firmware example and reads its point. */
static void firmware_frame(FILE *to, FILE *from, const double uv[4], double xyz[3])
{
    fprintf(to, "%.9f %.9f %.9f %.9f\n\n", uv[0], uv[1], uv[2], uv[3]);
    fflush(to);
    char line[256];
    assert_non_null(fgets(line, sizeof line, from));
    double err;
    assert_int_equal(sscanf(line, "%lf %lf %lf %lf", &xyz[0], &xyz[1], &xyz[2], &err), 4);
    assert_non_null(fgets(line, sizeof line, from)); /* the frame's end */
}

/* The firmware example triangulates with the rig file, picks up a replaced file between frames,
 * and keeps its rig when the file is replaced by a damaged one. */
static void test_e2e_firmware_reloads_between_frames(void **state)
{
    fixture_t *f = *state;
    char path[128];
    snprintf(path, sizeof path, "%s/firmware.yaml", f->dir);
    copy_file(path, f->rig_copy);
    rigcal_rig_t rig;
    load_ok(&rig, path);
    const double X[3] = {50.0, 20.0, 800.0};
    double uv[4], xr[3];
    assert_int_equal(rigcal_camera_project(uv, NULL, NULL, &rig.left, X), RIGCAL_STATUS_OK);
    rigcal_pose_transform(xr, NULL, NULL, rig.rt_right_left, X);
    assert_int_equal(rigcal_camera_project(uv + 2, NULL, NULL, &rig.right, xr), RIGCAL_STATUS_OK);

    int in[2], out[2];
    assert_int_equal(pipe(in), 0);
    assert_int_equal(pipe(out), 0);
    char errp[160];
    snprintf(errp, sizeof errp, "%s/firmware.err", f->dir);
    pid_t pid = fork();
    assert_true(pid >= 0);
    if (pid == 0) {
        dup2(in[0], 0);
        dup2(out[1], 1);
        int fe = open(errp, O_WRONLY | O_CREAT | O_TRUNC, 0644);
        dup2(fe, 2);
        close(in[1]);
        close(out[0]);
        execl(FIRMWARE_EXE, FIRMWARE_EXE, path, (char *)NULL);
        _exit(127);
    }
    close(in[0]);
    close(out[1]);
    FILE *to = fdopen(in[1], "w"), *from = fdopen(out[0], "r");
    double p[3];
    firmware_frame(to, from, uv, p);
    for (int k = 0; k < 3; k++)
        assert_true(fabs(p[k] - X[k]) < 1e-3);
    /* The daemon replaces the file: a rig 1.5 times as wide sees the same pixels 1.5 times as
     * far away. */
    rigcal_rig_t wide = rig;
    for (int k = 3; k < 6; k++)
        wide.rt_right_left[k] *= 1.5;
    assert_int_equal(rigcal_rig_derive(&wide), RIGCAL_STATUS_OK);
    rigcal_file_error_t err;
    assert_int_equal(rigcal_rig_save(&err, path, &wide, NULL), RIGCAL_STATUS_OK);
    firmware_frame(to, from, uv, p);
    for (int k = 0; k < 3; k++)
        assert_true(fabs(p[k] - 1.5 * X[k]) < 1e-3);
    /* Someone cuts the file short in place: refused, the wide rig stays in use. */
    assert_int_equal(truncate(path, 200), 0);
    firmware_frame(to, from, uv, p);
    for (int k = 0; k < 3; k++)
        assert_true(fabs(p[k] - 1.5 * X[k]) < 1e-3);
    fclose(to);
    fclose(from);
    int status;
    assert_int_equal(waitpid(pid, &status, 0), pid);
    assert_true(WIFEXITED(status) && WEXITSTATUS(status) == 0);
    static char log[8192];
    slurp(log, sizeof log, errp);
    assert_non_null(strstr(log, "frame 1: rig loaded"));
    assert_non_null(strstr(log, "frame 2: rig file not used"));
    assert_non_null(strstr(log, "keeping the current rig"));
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_e2e_replay_writes_rig_close_to_truth),
        cmocka_unit_test(test_e2e_restart_watches_existing_rig),
        cmocka_unit_test(test_e2e_drift_of_a_tenth_of_a_degree_flagged),
        cmocka_unit_test(test_e2e_input_ends_early_keeps_previous_rig),
        cmocka_unit_test(test_e2e_target_never_shown),
        cmocka_unit_test(test_e2e_unwritable_folder),
        cmocka_unit_test(test_e2e_write_fails_midway_keeps_old_file),
        cmocka_unit_test(test_e2e_full_disk_keeps_old_file),
        cmocka_unit_test(test_e2e_signals),
        cmocka_unit_test(test_e2e_sigkill_never_damages_rig),
        cmocka_unit_test(test_e2e_firmware_reloads_between_frames),
    };
    return cmocka_run_group_tests(tests, setup, teardown);
}
