/* SPDX-License-Identifier: MIT */
/* Shared pieces of the rigcal program's commands: exit codes, errors, option parsing helpers. */
#ifndef RIGCAL_CLI_H
#define RIGCAL_CLI_H

#include <getopt.h>
#include <stdio.h>

#include "rigcal/status.h"
#include "rigcal/target.h"

/* Exit codes of every command (documented in `rigcal --help`). */
enum {
    CLI_EXIT_OK = 0,      /* done; for detect: every image found */
    CLI_EXIT_PARTIAL = 1, /* ran, but not everything was found/solved (detect: some image not) */
    CLI_EXIT_USAGE = 2,   /* bad command line */
    CLI_EXIT_INPUT = 3,   /* an input could not be read or is malformed */
    CLI_EXIT_FAILURE = 4, /* the work itself failed (degenerate data, no convergence, I/O) */
};

typedef struct {
    const char *name;
    const char *summary;
    const char *help; /* full text for `rigcal NAME --help` */
    int (*run)(int argc, char **argv);
} cli_command_t;

/* Prints "rigcal CMD: message" to stderr; returns `code` so callers can `return cli_error(...)`. */
int cli_error(int code, const char *cmd, const char *fmt, ...)
    __attribute__((format(printf, 3, 4)));

/* Runs getopt_long over argv with error reporting of our own: an unknown option or a missing
 * argument prints an error naming it and returns '?'. `--help` must be in `longopts` as 'h'. */
int cli_getopt(int argc, char **argv, const char *cmd, const char *shortopts,
               const struct option *longopts);

/* Parses a whole string as a finite double / an int in [lo, hi]. 0 on success, -1 (after
 * printing an error naming `what`) otherwise. */
int cli_parse_double(double *out, const char *cmd, const char *what, const char *text);
int cli_parse_int(int *out, const char *cmd, const char *what, const char *text, int lo, int hi);

/* Parses "a,b,c" of exactly `n` doubles. 0 on success, -1 after printing an error. */
int cli_parse_doubles(double *out, int n, const char *cmd, const char *what, const char *text);

/* Makes the target of a --target argument (rigcal_target_from_spec: a built-in name, a grid spec or
 * a target file). Returns CLI_EXIT_OK, or CLI_EXIT_INPUT after printing why, with the line of a
 * target file that failed. The caller destroys *out. */
int cli_load_target(rigcal_target_t **out, const char *cmd, const char *spec);

/* A log sink for library callbacks that writes "rigcal: level: message" to stderr. */
void cli_log_stderr(void *user, rigcal_log_level_t level, const char *message);

/* The commands, defined in cmd_*.c. */
extern const cli_command_t cli_cmd_calibrate;
extern const cli_command_t cli_cmd_render;
extern const cli_command_t cli_cmd_detect;
extern const cli_command_t cli_cmd_export;
extern const cli_command_t cli_cmd_stereo;
extern const cli_command_t cli_cmd_record;
extern const cli_command_t cli_cmd_triangulate;
extern const cli_command_t cli_cmd_validate;

#endif
