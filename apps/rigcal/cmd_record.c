/* SPDX-License-Identifier: MIT */
/* rigcal record: live frames of one camera, or synchronised pairs of two, into a recording. */
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cli.h"
#include "record_loop.h"
#include "rigcal/capture.h"
#include "rigcal/recording.h"
#include "rigcal/sync.h"
#ifdef RIGCAL_HAVE_V4L2
#include "rigcal/v4l2.h"
#endif
#ifdef RIGCAL_HAVE_LIBCAMERA
#include "rigcal/libcamera.h"
#endif

#define CMD "record"

static const char help[] =
    "usage: rigcal record [OPTIONS] FOLDER DEVICE [DEVICE]\n"
    "\n"
    "Records the frames of one camera, or the synchronised pairs of two (left first), into the\n"
    "recording FOLDER (frames.csv: camera,sequence,timestamp_ns,file, and one PGM per frame),\n"
    "which replay sources read back bit for bit. FOLDER is created; one that already holds a\n"
    "recording is never overwritten. Every frame is on disk (fsynced) before the next is taken.\n"
    "\n"
    "DEVICE is one of:\n"
    "  /dev/videoN       a V4L2 capture node\n"
    "  v4l2:BUS_INFO     the V4L2 capture node with this bus_info (e.g. v4l2:platform:vivid-000)\n"
    "  libcamera:ID      a libcamera camera\n"
    "  replay:FOLDER     a recording: the first DEVICE plays its camera 0, the second camera 1\n"
    "\n"
    "options:\n"
    "  -n, --frames N       stop after N frames (N pairs with two devices)\n"
    "  -t, --duration SEC   stop after SEC seconds\n"
    "  --size WxH           ask for this size (the device may adjust it: reported on stderr)\n"
    "  --format FMT         ask for GREY, Y10, Y12, Y16, YUYV, NV12, RGB24 or BGR24 (all but\n"
    "                       GREY and Y1x are recorded as their 8-bit luma)\n"
    "  --buffers N          buffers per device (default 4)\n"
    "  --tolerance-ms MS    two devices: largest timestamp difference of a pair (default 1)\n"
    "  --offset-ms MS|auto  two devices: t_right - t_left of a true pair (default 0); auto\n"
    "                       measures it from the first frames (free-running cameras)\n"
    "  --by-sequence        two devices: pair equal sequence numbers (hardware trigger)\n"
    "  --paced              replay DEVICEs deliver frames at their recorded pace (as live\n"
    "                       cameras would) instead of as fast as they are read\n"
    "  --no-sync-writes     leave flushing to the kernel (a power cut may lose recent frames)\n"
    "  -v, --verbose        log the backends' details to stderr\n"
    "  -h, --help           this text\n"
    "\n"
    "Without --frames or --duration it records until SIGINT (Ctrl-C) or SIGTERM, then stops\n"
    "cleanly. A summary line goes to stdout.\n"
    "\n"
    "exit status: 0 done (a limit, a signal, or the end of a replayed input); 2 bad command\n"
    "line; 3 a device cannot be opened, is not a capture device or refuses the format, or FOLDER\n"
    "already holds a recording; 4 a camera failed while recording (gone, silent) or writing\n"
    "failed: the frames recorded until then are kept as a valid recording.\n";

enum {
    OPT_SIZE = 256,
    OPT_FORMAT,
    OPT_BUFFERS,
    OPT_TOLERANCE,
    OPT_OFFSET,
    OPT_BY_SEQUENCE,
    OPT_NO_SYNC,
    OPT_PACED,
};

static const struct option longopts[] = {
    {"frames", required_argument, NULL, 'n'},
    {"duration", required_argument, NULL, 't'},
    {"size", required_argument, NULL, OPT_SIZE},
    {"format", required_argument, NULL, OPT_FORMAT},
    {"buffers", required_argument, NULL, OPT_BUFFERS},
    {"tolerance-ms", required_argument, NULL, OPT_TOLERANCE},
    {"offset-ms", required_argument, NULL, OPT_OFFSET},
    {"by-sequence", no_argument, NULL, OPT_BY_SEQUENCE},
    {"no-sync-writes", no_argument, NULL, OPT_NO_SYNC},
    {"paced", no_argument, NULL, OPT_PACED},
    {"verbose", no_argument, NULL, 'v'},
    {"help", no_argument, NULL, 'h'},
    {NULL, 0, NULL, 0},
};

/* Set by SIGINT/SIGTERM; the loop polls it between short waits. */
static volatile sig_atomic_t stop_requested;

static void on_signal(int sig)
{
    (void)sig;
    stop_requested = 1;
}

static int parse_pixfmt(rigcal_capture_pixfmt_t *out, const char *text)
{
    static const rigcal_capture_pixfmt_t all[] = {
        RIGCAL_CAPTURE_PIXFMT_GREY,  RIGCAL_CAPTURE_PIXFMT_Y10,   RIGCAL_CAPTURE_PIXFMT_Y12,
        RIGCAL_CAPTURE_PIXFMT_Y16,   RIGCAL_CAPTURE_PIXFMT_YUYV,  RIGCAL_CAPTURE_PIXFMT_NV12,
        RIGCAL_CAPTURE_PIXFMT_RGB24, RIGCAL_CAPTURE_PIXFMT_BGR24,
    };
    for (size_t i = 0; i < sizeof all / sizeof all[0]; i++)
        if (!strcmp(text, rigcal_capture_pixfmt_name(all[i]))) {
            *out = all[i];
            return 0;
        }
    cli_error(0, CMD, "--format: '%s' is not one of GREY, Y10, Y12, Y16, YUYV, NV12, RGB24, BGR24",
              text);
    return -1;
}

static int parse_size(rigcal_capture_config_t *cfg, const char *text)
{
    int w = 0, h = 0, n = 0;
    if (sscanf(text, "%dx%d%n", &w, &h, &n) != 2 || text[n] != '\0' || w < 1 || h < 1 ||
        w > 65535 || h > 65535) {
        cli_error(0, CMD, "--size: '%s' is not WIDTHxHEIGHT (e.g. 1280x960)", text);
        return -1;
    }
    cfg->width = w;
    cfg->height = h;
    return 0;
}

typedef struct {
    rigcal_source_t *source[2];
    int is_replay[2];
    rigcal_recorder_t *recorder;
#ifdef RIGCAL_HAVE_LIBCAMERA
    rigcal_libcamera_t *libcamera;
#endif
} session_t;

static void session_end(session_t *s)
{
    for (int i = 0; i < 2; i++)
        rigcal_source_destroy(s->source[i]); /* stops and closes */
    rigcal_recorder_destroy(s->recorder);
#ifdef RIGCAL_HAVE_LIBCAMERA
    rigcal_libcamera_destroy(s->libcamera);
#endif
}

/* Makes the source for one DEVICE argument. */
static int make_source(session_t *s, int index, const char *spec, int paced,
                       const rigcal_log_t *log)
{
    rigcal_status_t st = RIGCAL_STATUS_UNSUPPORTED;
    if (!strncmp(spec, "replay:", 7)) {
        rigcal_replay_params_t p;
        rigcal_replay_params_init(&p);
        p.camera = index;
        p.paced = paced;
        p.log = *log;
        s->is_replay[index] = 1;
        st = rigcal_replay_source_create(&s->source[index], spec + 7, &p);
    } else if (!strncmp(spec, "libcamera:", 10)) {
#ifdef RIGCAL_HAVE_LIBCAMERA
        if (!s->libcamera) {
            st = rigcal_libcamera_create(&s->libcamera, log);
            if (st != RIGCAL_STATUS_OK)
                return cli_error(CLI_EXIT_INPUT, CMD, "%s: libcamera does not start: %s", spec,
                                 rigcal_strerror(st));
        }
        rigcal_libcamera_params_t p;
        rigcal_libcamera_params_init(&p);
        p.camera = index;
        p.log = *log;
        st = rigcal_libcamera_source_create(&s->source[index], s->libcamera, spec + 10, &p);
#else
        return cli_error(CLI_EXIT_INPUT, CMD, "%s: this rigcal was built without libcamera", spec);
#endif
    } else {
#ifdef RIGCAL_HAVE_V4L2
        char path[64];
        const char *node = spec;
        if (!strncmp(spec, "v4l2:", 5)) {
            st = rigcal_v4l2_find(path, sizeof path, spec + 5);
            if (st != RIGCAL_STATUS_OK)
                return cli_error(CLI_EXIT_INPUT, CMD, "%s: no V4L2 capture node has bus_info '%s'",
                                 spec, spec + 5);
            node = path;
        }
        rigcal_v4l2_params_t p;
        rigcal_v4l2_params_init(&p);
        p.camera = index;
        p.log = *log;
        st = rigcal_v4l2_source_create(&s->source[index], node, &p);
#else
        return cli_error(CLI_EXIT_INPUT, CMD, "%s: this rigcal was built without V4L2", spec);
#endif
    }
    if (st != RIGCAL_STATUS_OK)
        return cli_error(CLI_EXIT_INPUT, CMD, "%s: %s", spec, rigcal_strerror(st));
    return CLI_EXIT_OK;
}

/* Opens, negotiates and configures one source; names the device in every error. */
static int setup_source(rigcal_source_t *src, const char *spec, const rigcal_capture_config_t *ask,
                        rigcal_capture_config_t *got)
{
    rigcal_status_t st = rigcal_source_open(src);
    if (st != RIGCAL_STATUS_OK)
        return cli_error(CLI_EXIT_INPUT, CMD, "%s: cannot open: %s (%s)", spec,
                         rigcal_source_error(src), rigcal_strerror(st));
    *got = *ask;
    rigcal_capture_config_result_t res = RIGCAL_CAPTURE_CONFIG_INVALID;
    st = rigcal_source_configure(src, got, &res);
    if (st != RIGCAL_STATUS_OK)
        return cli_error(CLI_EXIT_INPUT, CMD, "%s: refuses the format: %s (%s)", spec,
                         rigcal_source_error(src), rigcal_strerror(st));
    if (res == RIGCAL_CAPTURE_CONFIG_ADJUSTED && (ask->width || ask->height || ask->pixfmt))
        fprintf(stderr, "rigcal record: %s: asked %dx%d %s, the device gives %dx%d %s\n", spec,
                (int)ask->width, (int)ask->height, rigcal_capture_pixfmt_name(ask->pixfmt),
                (int)got->width, (int)got->height, rigcal_capture_pixfmt_name(got->pixfmt));
    st = rigcal_source_start(src);
    if (st != RIGCAL_STATUS_OK)
        return cli_error(CLI_EXIT_INPUT, CMD, "%s: cannot start streaming: %s (%s)", spec,
                         rigcal_source_error(src), rigcal_strerror(st));
    return CLI_EXIT_OK;
}

static int run(int argc, char **argv)
{
    record_params_t rp;
    record_params_init(&rp);
    rigcal_capture_config_t ask = {0};
    int verbose = 0, durable = 1, auto_offset = 0, paced = 0;
    double tolerance_ms = 1.0, offset_ms = 0.0, duration_s = 0.0;
    int frames = 0, buffers = 4;
    optind = 1;
    int c;
    while ((c = cli_getopt(argc, argv, CMD, "n:t:vh", longopts)) != -1) {
        switch (c) {
        case 'h':
            fputs(help, stdout);
            return CLI_EXIT_OK;
        case 'v':
            verbose = 1;
            break;
        case 'n':
            if (cli_parse_int(&frames, CMD, "--frames", optarg, 1, 1000000000))
                return CLI_EXIT_USAGE;
            break;
        case 't':
            if (cli_parse_double(&duration_s, CMD, "--duration", optarg) || duration_s <= 0 ||
                duration_s > 1e7)
                return cli_error(CLI_EXIT_USAGE, CMD,
                                 "--duration: '%s' is not a positive "
                                 "number of seconds",
                                 optarg);
            break;
        case OPT_SIZE:
            if (parse_size(&ask, optarg))
                return CLI_EXIT_USAGE;
            break;
        case OPT_FORMAT:
            if (parse_pixfmt(&ask.pixfmt, optarg))
                return CLI_EXIT_USAGE;
            break;
        case OPT_BUFFERS:
            if (cli_parse_int(&buffers, CMD, "--buffers", optarg, 1, 32))
                return CLI_EXIT_USAGE;
            break;
        case OPT_TOLERANCE:
            if (cli_parse_double(&tolerance_ms, CMD, "--tolerance-ms", optarg) ||
                !(tolerance_ms > 0 && tolerance_ms < 1e6))
                return cli_error(CLI_EXIT_USAGE, CMD,
                                 "--tolerance-ms: '%s' is not a positive "
                                 "number below 1e6",
                                 optarg);
            break;
        case OPT_OFFSET:
            if (!strcmp(optarg, "auto"))
                auto_offset = 1;
            else if (cli_parse_double(&offset_ms, CMD, "--offset-ms", optarg) ||
                     !(offset_ms > -1e6 && offset_ms < 1e6))
                return cli_error(CLI_EXIT_USAGE, CMD,
                                 "--offset-ms: '%s' is not 'auto' or a "
                                 "number of ms below 1e6",
                                 optarg);
            break;
        case OPT_BY_SEQUENCE:
            rp.sync.mode = RIGCAL_SYNC_BY_SEQUENCE;
            break;
        case OPT_NO_SYNC:
            durable = 0;
            break;
        case OPT_PACED:
            paced = 1;
            break;
        default:
            return CLI_EXIT_USAGE;
        }
    }
    int n_dev = argc - optind - 1;
    if (n_dev < 1 || n_dev > 2)
        return cli_error(CLI_EXIT_USAGE, CMD,
                         "expected FOLDER and one or two DEVICEs (see 'rigcal record --help')");
    const char *folder = argv[optind];
    const char *const *specs = (const char *const *)argv + optind + 1;
    ask.buffer_count = (uint32_t)buffers;
    rp.max_frames = (uint64_t)frames;
    rp.max_duration_ns = (int64_t)(duration_s * 1e9);
    rp.sync.tolerance_ns = (int64_t)(tolerance_ms * 1e6);
    rp.sync.timestamp_offset_ns = (int64_t)(offset_ms * 1e6);
    rp.measure_offset = auto_offset;
    rigcal_log_t log = {cli_log_stderr, NULL, verbose ? RIGCAL_LOG_DEBUG : RIGCAL_LOG_WARN};
    rp.sync.log = log;

    session_t s;
    memset(&s, 0, sizeof s);
    rigcal_capture_config_t got[2];
    int rc = CLI_EXIT_OK;
    for (int i = 0; i < n_dev && rc == CLI_EXIT_OK; i++)
        rc = make_source(&s, i, specs[i], paced, &log);
    for (int i = 0; i < n_dev && rc == CLI_EXIT_OK; i++)
        rc = setup_source(s.source[i], specs[i], &ask, &got[i]);
    if (rc != CLI_EXIT_OK) {
        session_end(&s);
        return rc;
    }
    rigcal_recorder_params_t recp;
    rigcal_recorder_params_init(&recp);
    recp.durable = durable;
    recp.log = log;
    rigcal_status_t st = rigcal_recorder_create(&s.recorder, folder, &recp);
    if (st != RIGCAL_STATUS_OK) {
        session_end(&s);
        if (st == RIGCAL_STATUS_STATE)
            return cli_error(CLI_EXIT_INPUT, CMD,
                             "%s already holds a recording (frames.csv): not overwritten", folder);
        return cli_error(CLI_EXIT_INPUT, CMD, "%s: cannot create the recording: %s", folder,
                         rigcal_strerror(st));
    }

    struct sigaction sa, old_int, old_term;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal; /* no SA_RESTART: a wait ends early and the loop sees the flag */
    sigemptyset(&sa.sa_mask);
    stop_requested = 0;
    sigaction(SIGINT, &sa, &old_int);
    sigaction(SIGTERM, &sa, &old_term);
    rp.stop = &stop_requested;
    record_result_t res;
    st = record_run(s.source, n_dev, s.recorder, &rp, &res);
    sigaction(SIGINT, &old_int, NULL);
    sigaction(SIGTERM, &old_term, NULL);

    /* The end of a replayed input is the normal end of a re-recording. */
    int input_ended =
        st == RIGCAL_STATUS_NODEV && res.failed_source >= 0 && s.is_replay[res.failed_source];
    printf("recorded %llu frames", (unsigned long long)res.frames);
    if (n_dev == 2)
        printf(" (%llu pairs; dropped %llu/%llu, unpaired %llu/%llu, skew mean %.3f max %.3f ms, "
               "offset %.3f ms)",
               (unsigned long long)res.pairs, (unsigned long long)res.sync.dropped[0],
               (unsigned long long)res.sync.dropped[1], (unsigned long long)res.sync.unpaired[0],
               (unsigned long long)res.sync.unpaired[1], (double)res.sync.skew_mean_ns * 1e-6,
               (double)res.sync.skew_max_ns * 1e-6, (double)res.offset_ns * 1e-6);
    printf(" of %dx%d %s into %s", (int)got[0].width, (int)got[0].height,
           rigcal_capture_pixfmt_name(got[0].pixfmt), folder);
    if (res.stream_errors)
        printf("; %llu bad frames or lines of the input were skipped",
               (unsigned long long)res.stream_errors);
    printf("%s\n", stop_requested ? " (stopped by a signal)" : input_ended ? " (input ended)" : "");
    session_end(&s);
    if (st != RIGCAL_STATUS_OK && !input_ended) {
        const char *who = res.failed_source >= 0 ? specs[res.failed_source] : folder;
        return cli_error(CLI_EXIT_FAILURE, CMD, "%s: %s", who, res.error);
    }
    return CLI_EXIT_OK;
}

const cli_command_t cli_cmd_record = {
    .name = "record",
    .summary = "record frames (or synchronised pairs) of cameras into a recording",
    .help = help,
    .run = run,
};
