/* SPDX-License-Identifier: MIT */
/* rigcal triangulate: 3-D points from pixel correspondences of a calibrated rig. */
#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "cli.h"
#include "rigcal/rigfile.h"
#include "rigcal/triangulate.h"

#define CMD "triangulate"

static const char help[] =
    "usage: rigcal triangulate --rig RIG.yaml [--method optimal|linear|midpoint] [FILE]\n"
    "\n"
    "Triangulates pixel correspondences of a calibrated stereo rig. Reads lines\n"
    "'uL vL uR vR' (pixels as detected, distortion included; OpenCV's convention) from FILE\n"
    "or, without FILE or with '-', from standard input, and prints one line 'X Y Z error' per\n"
    "input line: the point in the left camera frame (the rig's units, mm) and the RMS over\n"
    "the two images of its reprojection error through the full lens models (px).\n"
    "Blank lines and lines starting with '#' are skipped and print nothing.\n"
    "\n"
    "options:\n"
    "  --rig FILE        the rig file ('rigcal stereo' writes it); checked for version\n"
    "                    and checksum, so a damaged file is refused\n"
    "  --method NAME     optimal (default): Lindstrom's two-iteration correction onto the\n"
    "                    epipolar constraint, measured in pixels, then the exact\n"
    "                    intersection; linear: the DLT least-squares solution; midpoint:\n"
    "                    the midpoint of the rays' common perpendicular\n"
    "  -h, --help        this text\n"
    "\n"
    "A line that is not four numbers, or whose point cannot be triangulated (parallel rays,\n"
    "behind a camera, a pixel the lens model cannot undistort), prints 'nan nan nan nan' so\n"
    "the output stays line for line with the input, and a message with its line number goes\n"
    "to stderr; the remaining lines are still processed.\n"
    "\n"
    "exit status: 0 every line triangulated; 1 some points could not be triangulated; 2 bad\n"
    "command line; 3 the rig file or FILE cannot be read or is malformed, or some input line\n"
    "is malformed; 4 the output cannot be written.\n";

enum { OPT_RIG = 256, OPT_METHOD };

static const struct option longopts[] = {
    {"rig", required_argument, NULL, OPT_RIG},
    {"method", required_argument, NULL, OPT_METHOD},
    {"help", no_argument, NULL, 'h'},
    {NULL, 0, NULL, 0},
};

static const struct {
    const char *name;
    rigcal_triangulate_method_t method;
} method_names[] = {
    {"optimal", RIGCAL_TRIANGULATE_OPTIMAL},
    {"linear", RIGCAL_TRIANGULATE_LINEAR},
    {"midpoint", RIGCAL_TRIANGULATE_MIDPOINT},
};

/* Parses exactly four finite numbers separated by blanks (trailing blanks allowed). Returns 0,
 * or -1 with `why` describing the problem. */
static int parse_line(double v[4], const char *line, const char **why)
{
    const char *p = line;
    for (int i = 0; i < 4; ++i) {
        char *end = NULL;
        errno = 0;
        v[i] = strtod(p, &end);
        if (end == p) {
            *why = i == 0 ? "expected 4 numbers 'uL vL uR vR'" : "fewer than 4 numbers";
            return -1;
        }
        if (errno == ERANGE || !isfinite(v[i])) {
            *why = "a number out of range or not finite";
            return -1;
        }
        if (*end != '\0' && *end != ' ' && *end != '\t' && *end != '\r' && *end != '\n') {
            *why = "a value that is not a number";
            return -1;
        }
        p = end;
    }
    p += strspn(p, " \t\r\n");
    if (*p != '\0') {
        *why = "more than 4 values";
        return -1;
    }
    return 0;
}

/* Why a point failed, for the message. */
static const char *failure_reason(rigcal_status_t st)
{
    switch (st) {
    case RIGCAL_STATUS_DEGENERATE:
        return "the rays are parallel or meet behind a camera";
    case RIGCAL_STATUS_NOCONVERGE:
        return "a pixel lies where the lens model cannot be undistorted";
    default:
        return rigcal_strerror(st);
    }
}

static int run(int argc, char **argv)
{
    const char *rig_path = NULL, *method_name = "optimal";
    optind = 1;
    int c;
    while ((c = cli_getopt(argc, argv, CMD, "h", longopts)) != -1) {
        switch (c) {
        case 'h':
            fputs(help, stdout);
            return CLI_EXIT_OK;
        case OPT_RIG:
            rig_path = optarg;
            break;
        case OPT_METHOD:
            method_name = optarg;
            break;
        default:
            return CLI_EXIT_USAGE;
        }
    }
    if (!rig_path)
        return cli_error(CLI_EXIT_USAGE, CMD,
                         "--rig is required (see 'rigcal triangulate --help')");
    if (argc - optind > 1)
        return cli_error(CLI_EXIT_USAGE, CMD, "one input file at most, got %d", argc - optind);
    int found = 0;
    rigcal_triangulate_method_t method = RIGCAL_TRIANGULATE_OPTIMAL;
    for (size_t i = 0; i < sizeof method_names / sizeof method_names[0]; ++i) {
        if (!strcmp(method_name, method_names[i].name)) {
            method = method_names[i].method;
            found = 1;
        }
    }
    if (!found)
        return cli_error(CLI_EXIT_USAGE, CMD,
                         "--method: '%s' is not one of optimal, linear, midpoint", method_name);

    rigcal_rig_t rig;
    rigcal_file_error_t ferr;
    memset(&ferr, 0, sizeof ferr);
    rigcal_status_t st = rigcal_rig_load(&rig, NULL, &ferr, rig_path);
    if (st != RIGCAL_STATUS_OK)
        return cli_error(CLI_EXIT_INPUT, CMD, "rig file '%s': %s", rig_path,
                         ferr.message[0] ? ferr.message : rigcal_strerror(st));
    rigcal_triangulator_t tri;
    st = rigcal_triangulator_init(&tri, &rig);
    if (st != RIGCAL_STATUS_OK)
        return cli_error(CLI_EXIT_INPUT, CMD, "rig file '%s': %s", rig_path,
                         st == RIGCAL_STATUS_DEGENERATE ? "zero baseline"
                                                        : "invalid cameras or pose");

    const char *in_path = optind < argc ? argv[optind] : "-";
    const char *in_name = strcmp(in_path, "-") ? in_path : "stdin"; /* for messages */
    FILE *in = stdin;
    if (strcmp(in_path, "-") != 0) {
        in = fopen(in_path, "r");
        if (!in)
            return cli_error(CLI_EXIT_INPUT, CMD, "cannot open '%s': %s", in_path, strerror(errno));
    }
    char *line = NULL;
    size_t cap = 0;
    unsigned long lineno = 0, n_malformed = 0, n_failed = 0;
    ssize_t len;
    while ((len = getline(&line, &cap, in)) != -1) {
        ++lineno;
        const char *p = line + strspn(line, " \t\r\n");
        if (*p == '\0' || *p == '#')
            continue;
        double v[4], xyz[3], err;
        const char *why = NULL;
        if (strlen(line) != (size_t)len) {
            why = "a NUL byte in the line";
        } else if (parse_line(v, p, &why) == 0) {
            st = rigcal_triangulate(xyz, &err, &tri, method, v, v + 2);
            if (st == RIGCAL_STATUS_OK) {
                printf("%.6f %.6f %.6f %.6f\n", xyz[0], xyz[1], xyz[2], err);
                continue;
            }
            ++n_failed;
            fprintf(stderr, "rigcal %s: %s:%lu: not triangulated: %s\n", CMD, in_name, lineno,
                    failure_reason(st));
            puts("nan nan nan nan");
            continue;
        }
        ++n_malformed;
        fprintf(stderr, "rigcal %s: %s:%lu: malformed line: %s\n", CMD, in_name, lineno, why);
        puts("nan nan nan nan");
    }
    const int read_error = ferror(in);
    free(line);
    if (in != stdin)
        fclose(in);
    if (read_error)
        return cli_error(CLI_EXIT_INPUT, CMD, "error reading %s", in_name);
    if (fflush(stdout) != 0 || ferror(stdout))
        return cli_error(CLI_EXIT_FAILURE, CMD, "cannot write the output: %s", strerror(errno));
    if (n_malformed)
        return cli_error(CLI_EXIT_INPUT, CMD,
                         "%lu malformed line(s), %lu point(s) not triangulated", n_malformed,
                         n_failed);
    if (n_failed)
        return cli_error(CLI_EXIT_PARTIAL, CMD, "%lu point(s) not triangulated", n_failed);
    return CLI_EXIT_OK;
}

const cli_command_t cli_cmd_triangulate = {
    .name = "triangulate",
    .summary = "3-D points from pixel correspondences of a calibrated rig",
    .help = help,
    .run = run,
};
