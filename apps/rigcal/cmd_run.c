/* SPDX-License-Identifier: MIT */
/* rigcal run: the on-device daemon. Options and signals here; the loop is daemon/daemon.c. */
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cli.h"
#include "daemon.h"

#define CMD "run"

static const char help[] =
    "usage: rigcal run --target SPEC --out RIG.yaml --left DEV --right DEV [OPTIONS]\n"
    "       rigcal run --target SPEC --out RIG.yaml --replay RECORDING [OPTIONS]\n"
    "\n"
    "The on-device daemon. Captures synchronised pairs from two V4L2 cameras (or replays a\n"
    "recording: a folder with frames.csv), finds the target in both images, keeps a view only\n"
    "when the target is still (no circle moved more than --still-px since the previous pair)\n"
    "and the view adds information (new cells of either camera's 8x6 image grid, or a new\n"
    "tilt/distance bin), shows progress (views kept/wanted, coverage of each image, what view\n"
    "is missing), calibrates the rig when the set suffices, writes the rig file atomically and\n"
    "prints the summary. Then it keeps watching: each still live view is fitted against the\n"
    "rig (one target pose seen by both cameras); the drift figure is the larger of the median\n"
    "reprojection RMS of those fits and the median epipolar RMS over the last --drift-window\n"
    "views; above --drift-threshold the rig is flagged and a fresh collection and calibration\n"
    "follow. When RIG.yaml already holds a rig that loads,\n"
    "the daemon starts by watching it (unless --fresh). The rig file is only ever replaced\n"
    "whole (temporary file, fsync, rename): a stop, a crash or a full disk leaves the previous\n"
    "file intact.\n"
    "\n"
    "input:\n"
    "  --target SPEC          the target (a built-in name, grid spec or target file)\n"
    "  --left DEV, --right DEV  V4L2 capture nodes of the two cameras\n"
    "  --size WxH             ask the cameras for this size (default: their current one)\n"
    "  --replay RECORDING     replay a recording instead (its truth.json, if any, is the\n"
    "                         truth the summary compares with; see --truth)\n"
    "  --paced                replay at the recorded frame rate (default: as fast as possible)\n"
    "  --sync-tolerance-ms MS pairs are frames at most MS apart (default 1)\n"
    "  --sync-offset-us US    t_right - t_left of a true pair (default 0)\n"
    "  --sync-sequence        pair by sequence number (hardware-triggered cameras)\n"
    "  --truth FILE           a rig truth file to compare the result with\n"
    "\n"
    "views:\n"
    "  --views N              views wanted (progress only; default 10)\n"
    "  --min-views N          views before the set may suffice (default 10)\n"
    "  --max-views N          the set suffices at N views whatever is missing (default 20)\n"
    "  --still-px PX          stillness threshold between consecutive pairs (default 1.0)\n"
    "  --min-points N         circles both cameras must share (default 8)\n"
    "  --min-coverage PCT     grid coverage each camera needs (default 50)\n"
    "  --focal-guess PX       focal length for the tilt bins before the lens is known\n"
    "                         (default: the image width; refined from the views)\n"
    "  --keep-all             keep every pair seen in both cameras, moving or not, and\n"
    "                         calibrate when the input ends (to compare with the selection)\n"
    "\n"
    "calibration and watching:\n"
    "  --model NAME           pinhole, brown5 (default) or rational8\n"
    "  --redetect N           rounds of detecting the kept views again with the fitted lenses\n"
    "                         (true centres exact in undistorted coordinates) and refitting;\n"
    "                         the views' pixels around the target are kept for it (default 2;\n"
    "                         0: none; --keep-all never keeps pixels)\n"
    "  --fresh                calibrate anew even if RIG.yaml holds a rig\n"
    "  --once                 exit once the rig is written (no watching)\n"
    "  --drift-threshold PX   drift figure that flags the rig (default 0.1)\n"
    "  --drift-window N       live views in the drift median (default 5)\n"
    "  --no-recalibrate       report drift only; do not recalibrate\n"
    "  --reconnect-timeout S  give up when a camera stays gone this long (default 30; 0: never)\n"
    "\n"
    "output:\n"
    "  -o, --out RIG.yaml     the rig file (OpenCV FileStorage YAML with rigcal's extras)\n"
    "  --status-file PATH     one status line, rewritten atomically at most once a second and\n"
    "                         on every change of state (for a supervisor)\n"
    "  --log-level LEVEL      error, warning, info (default) or debug\n"
    "  -v, --verbose          --log-level debug\n"
    "  -q, --quiet            --log-level error\n"
    "  -h, --help             this text\n"
    "\n"
    "Hints: \"tilt the target left\" turns it about its vertical axis so its left edge moves\n"
    "away from the cameras (\"up\": the top edge moves away); \"closer\", \"farther\"; \"cover\n"
    "the top-right corner\" asks for the least covered ninth of either image.\n"
    "\n"
    "signals: SIGHUP recalibrates from the views kept; SIGTERM and SIGINT stop cleanly (a rig\n"
    "being written is finished, never left partial); SIGUSR1 prints the status line on stderr.\n"
    "\n"
    "The status line (status file, SIGUSR1) is key=value fields: state=starting|collecting|\n"
    "calibrating|watching|camera-lost|stopped|failed pairs= seen= still= kept=N/W cover_left=\n"
    "cover_right= rig=rms=...|none written= drift=...|- checks= write_failures=\n"
    "cpu_ms_per_pair= hint=\"...\" error=\"...\".\n"
    "\n"
    "exit status: 0 stopped cleanly with a rig in place (written, or loaded and watched);\n"
    "1 stopped cleanly without a rig (the target was never shown, or too few views); 2 bad\n"
    "command line; 3 the target, recording, a camera or the truth file cannot be read;\n"
    "4 the calibration failed or the rig file could not be written (unwritable folder, full\n"
    "disk: the previous file is untouched); 5 a camera was lost and did not come back within\n"
    "--reconnect-timeout.\n";

enum {
    OPT_TARGET = 256,
    OPT_LEFT,
    OPT_RIGHT,
    OPT_SIZE,
    OPT_REPLAY,
    OPT_PACED,
    OPT_SYNC_TOL,
    OPT_SYNC_OFFSET,
    OPT_SYNC_SEQ,
    OPT_TRUTH,
    OPT_VIEWS,
    OPT_MIN_VIEWS,
    OPT_MAX_VIEWS,
    OPT_STILL,
    OPT_MIN_POINTS,
    OPT_MIN_COVERAGE,
    OPT_FOCAL_GUESS,
    OPT_KEEP_ALL,
    OPT_MODEL,
    OPT_REDETECT,
    OPT_FRESH,
    OPT_ONCE,
    OPT_DRIFT_THRESHOLD,
    OPT_DRIFT_WINDOW,
    OPT_NO_RECAL,
    OPT_RECONNECT,
    OPT_STATUS_FILE,
    OPT_LOG_LEVEL,
};

static const struct option longopts[] = {
    {"target", required_argument, NULL, OPT_TARGET},
    {"left", required_argument, NULL, OPT_LEFT},
    {"right", required_argument, NULL, OPT_RIGHT},
    {"size", required_argument, NULL, OPT_SIZE},
    {"replay", required_argument, NULL, OPT_REPLAY},
    {"paced", no_argument, NULL, OPT_PACED},
    {"sync-tolerance-ms", required_argument, NULL, OPT_SYNC_TOL},
    {"sync-offset-us", required_argument, NULL, OPT_SYNC_OFFSET},
    {"sync-sequence", no_argument, NULL, OPT_SYNC_SEQ},
    {"truth", required_argument, NULL, OPT_TRUTH},
    {"views", required_argument, NULL, OPT_VIEWS},
    {"min-views", required_argument, NULL, OPT_MIN_VIEWS},
    {"max-views", required_argument, NULL, OPT_MAX_VIEWS},
    {"still-px", required_argument, NULL, OPT_STILL},
    {"min-points", required_argument, NULL, OPT_MIN_POINTS},
    {"min-coverage", required_argument, NULL, OPT_MIN_COVERAGE},
    {"focal-guess", required_argument, NULL, OPT_FOCAL_GUESS},
    {"keep-all", no_argument, NULL, OPT_KEEP_ALL},
    {"model", required_argument, NULL, OPT_MODEL},
    {"redetect", required_argument, NULL, OPT_REDETECT},
    {"fresh", no_argument, NULL, OPT_FRESH},
    {"once", no_argument, NULL, OPT_ONCE},
    {"drift-threshold", required_argument, NULL, OPT_DRIFT_THRESHOLD},
    {"drift-window", required_argument, NULL, OPT_DRIFT_WINDOW},
    {"no-recalibrate", no_argument, NULL, OPT_NO_RECAL},
    {"reconnect-timeout", required_argument, NULL, OPT_RECONNECT},
    {"status-file", required_argument, NULL, OPT_STATUS_FILE},
    {"log-level", required_argument, NULL, OPT_LOG_LEVEL},
    {"out", required_argument, NULL, 'o'},
    {"verbose", no_argument, NULL, 'v'},
    {"quiet", no_argument, NULL, 'q'},
    {"help", no_argument, NULL, 'h'},
    {NULL, 0, NULL, 0},
};

/* Set by the handlers, read by the loop: the only state signals touch. */
static volatile sig_atomic_t stop_flag, recalibrate_flag, dump_flag;

static void on_signal(int sig)
{
    if (sig == SIGHUP)
        recalibrate_flag = 1;
    else if (sig == SIGUSR1)
        dump_flag = 1;
    else
        stop_flag = 1;
}

static void install_signals(void)
{
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGHUP, &sa, NULL);
    sigaction(SIGUSR1, &sa, NULL);
    /* A full file-size limit or a closed pipe must fail the write, not kill the daemon. */
    signal(SIGXFSZ, SIG_IGN);
    signal(SIGPIPE, SIG_IGN);
}

static int parse_size(int32_t *w, int32_t *h, const char *text)
{
    int a, b;
    char tail;
    if (sscanf(text, "%dx%d%c", &a, &b, &tail) != 2 || a <= 0 || b <= 0 || a > 65535 || b > 65535) {
        cli_error(0, CMD, "--size: '%s' is not WIDTHxHEIGHT", text);
        return -1;
    }
    *w = a;
    *h = b;
    return 0;
}

static int run(int argc, char **argv)
{
    daemon_options_t o;
    daemon_options_init(&o);
    int c, n;
    double x;
    while ((c = cli_getopt(argc, argv, CMD, "o:vqh", longopts)) != -1) {
        int bad = 0;
        switch (c) {
        case 'h':
            fputs(help, stdout);
            return CLI_EXIT_OK;
        case 'o':
            o.out = optarg;
            break;
        case 'v':
            o.log_level = RIGCAL_LOG_DEBUG;
            break;
        case 'q':
            o.log_level = RIGCAL_LOG_ERROR;
            break;
        case OPT_TARGET:
            o.target_spec = optarg;
            break;
        case OPT_LEFT:
            o.capture.left_device = optarg;
            break;
        case OPT_RIGHT:
            o.capture.right_device = optarg;
            break;
        case OPT_SIZE:
            bad = parse_size(&o.capture.width, &o.capture.height, optarg);
            break;
        case OPT_REPLAY:
            o.capture.replay = optarg;
            break;
        case OPT_PACED:
            o.capture.paced = 1;
            break;
        case OPT_SYNC_TOL:
            bad = cli_parse_double(&x, CMD, "--sync-tolerance-ms", optarg);
            if (!bad && !(x > 0 && x < 1e6))
                return cli_error(CLI_EXIT_USAGE, CMD, "--sync-tolerance-ms must be positive");
            o.capture.tolerance_ns = (int64_t)(x * 1e6);
            break;
        case OPT_SYNC_OFFSET:
            bad = cli_parse_double(&x, CMD, "--sync-offset-us", optarg);
            if (!bad && !(x > -1e9 && x < 1e9))
                return cli_error(CLI_EXIT_USAGE, CMD, "--sync-offset-us out of range");
            o.capture.offset_ns = (int64_t)(x * 1e3);
            break;
        case OPT_SYNC_SEQ:
            o.capture.by_sequence = 1;
            break;
        case OPT_TRUTH:
            o.truth = optarg;
            break;
        case OPT_VIEWS:
            bad = cli_parse_int(&n, CMD, "--views", optarg, 1, 10000);
            o.views.wanted = (size_t)n;
            break;
        case OPT_MIN_VIEWS:
            bad = cli_parse_int(&n, CMD, "--min-views", optarg, 3, 10000);
            o.views.min_views = (size_t)n;
            break;
        case OPT_MAX_VIEWS:
            bad = cli_parse_int(&n, CMD, "--max-views", optarg, 3, 10000);
            o.views.max_views = (size_t)n;
            break;
        case OPT_STILL:
            bad = cli_parse_double(&o.views.still_px, CMD, "--still-px", optarg);
            if (!bad && !(o.views.still_px > 0))
                return cli_error(CLI_EXIT_USAGE, CMD, "--still-px must be positive");
            break;
        case OPT_MIN_POINTS:
            bad = cli_parse_int(&n, CMD, "--min-points", optarg, 4, 100000);
            o.views.min_points = (size_t)n;
            break;
        case OPT_MIN_COVERAGE:
            bad = cli_parse_double(&x, CMD, "--min-coverage", optarg);
            if (!bad && !(x >= 0 && x <= 100))
                return cli_error(CLI_EXIT_USAGE, CMD, "--min-coverage is a percentage");
            o.views.min_coverage = x / 100.0;
            break;
        case OPT_FOCAL_GUESS:
            bad = cli_parse_double(&o.views.focal_guess_px, CMD, "--focal-guess", optarg);
            if (!bad && !(o.views.focal_guess_px > 0))
                return cli_error(CLI_EXIT_USAGE, CMD, "--focal-guess must be positive");
            break;
        case OPT_KEEP_ALL:
            o.views.keep_all = 1;
            break;
        case OPT_MODEL:
            if (rigcal_model_from_name(&o.model, optarg) != RIGCAL_STATUS_OK)
                return cli_error(CLI_EXIT_USAGE, CMD,
                                 "--model: unknown model '%s' (pinhole, brown5, rational8)",
                                 optarg);
            break;
        case OPT_REDETECT:
            bad = cli_parse_int(&o.redetect, CMD, "--redetect", optarg, 0, 10);
            break;
        case OPT_FRESH:
            o.fresh = 1;
            break;
        case OPT_ONCE:
            o.once = 1;
            break;
        case OPT_DRIFT_THRESHOLD:
            bad = cli_parse_double(&o.drift_threshold_px, CMD, "--drift-threshold", optarg);
            if (!bad && !(o.drift_threshold_px > 0))
                return cli_error(CLI_EXIT_USAGE, CMD, "--drift-threshold must be positive");
            break;
        case OPT_DRIFT_WINDOW:
            bad = cli_parse_int(&n, CMD, "--drift-window", optarg, 1, 64);
            o.drift_window = (size_t)n;
            break;
        case OPT_NO_RECAL:
            o.recalibrate_on_drift = 0;
            break;
        case OPT_RECONNECT:
            bad = cli_parse_double(&o.reconnect_s, CMD, "--reconnect-timeout", optarg);
            break;
        case OPT_STATUS_FILE:
            o.status_file = optarg;
            break;
        case OPT_LOG_LEVEL:
            if (!strcmp(optarg, "error"))
                o.log_level = RIGCAL_LOG_ERROR;
            else if (!strcmp(optarg, "warning") || !strcmp(optarg, "warn"))
                o.log_level = RIGCAL_LOG_WARN;
            else if (!strcmp(optarg, "info"))
                o.log_level = RIGCAL_LOG_INFO;
            else if (!strcmp(optarg, "debug"))
                o.log_level = RIGCAL_LOG_DEBUG;
            else
                return cli_error(CLI_EXIT_USAGE, CMD,
                                 "--log-level: '%s' is not error, warning, info or debug", optarg);
            break;
        default:
            return CLI_EXIT_USAGE;
        }
        if (bad)
            return CLI_EXIT_USAGE;
    }
    if (optind < argc)
        return cli_error(CLI_EXIT_USAGE, CMD, "unexpected argument '%s'", argv[optind]);
    if (!o.target_spec)
        return cli_error(CLI_EXIT_USAGE, CMD, "--target is required (see 'rigcal %s --help')", CMD);
    if (!o.out)
        return cli_error(CLI_EXIT_USAGE, CMD, "--out RIG.yaml is required");
    int devices = (o.capture.left_device != NULL) + (o.capture.right_device != NULL);
    if (o.capture.replay && devices)
        return cli_error(CLI_EXIT_USAGE, CMD, "give --replay or --left/--right, not both");
    if (!o.capture.replay && devices != 2)
        return cli_error(CLI_EXIT_USAGE, CMD, "give both --left DEV and --right DEV, or --replay");
    if (o.views.min_views > o.views.max_views)
        return cli_error(CLI_EXIT_USAGE, CMD, "--min-views is above --max-views");
    if (o.views.keep_all)
        o.views.max_views = (size_t)-1;
    o.stop = &stop_flag;
    o.recalibrate = &recalibrate_flag;
    o.dump = &dump_flag;
    install_signals();
    return daemon_run(&o);
}

const cli_command_t cli_cmd_run = {
    .name = "run",
    .summary = "the on-device daemon: capture, choose views, calibrate the rig, keep watching",
    .help = help,
    .run = run,
};
