/* SPDX-License-Identifier: MIT */
/* Shared pieces of the rigcal program's commands. */
#include "cli.h"

#include <errno.h>
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>

int cli_error(int code, const char *cmd, const char *fmt, ...)
{
    va_list ap;
    fprintf(stderr, "rigcal %s: ", cmd);
    va_start(ap, fmt);
    vfprintf(stderr, fmt, ap);
    va_end(ap);
    fputc('\n', stderr);
    return code;
}

int cli_getopt(int argc, char **argv, const char *cmd, const char *shortopts,
               const struct option *longopts)
{
    opterr = 0;
    char spec[128];
    /* A leading ':' makes getopt report a missing argument as ':' instead of '?'. */
    snprintf(spec, sizeof spec, ":%s", shortopts);
    int c = getopt_long(argc, argv, spec, longopts, NULL);
    if (c == '?') {
        if (optopt)
            cli_error(0, cmd, "unknown option '-%c' (see 'rigcal %s --help')", optopt, cmd);
        else
            cli_error(0, cmd, "unknown option '%s' (see 'rigcal %s --help')", argv[optind - 1],
                      cmd);
        return '?';
    }
    if (c == ':') {
        cli_error(0, cmd, "option '%s' needs a value", argv[optind - 1]);
        return '?';
    }
    return c;
}

int cli_parse_double(double *out, const char *cmd, const char *what, const char *text)
{
    char *end = NULL;
    errno = 0;
    double v = strtod(text, &end);
    if (end == text || *end != '\0' || errno == ERANGE || !isfinite(v)) {
        cli_error(0, cmd, "%s: '%s' is not a number", what, text);
        return -1;
    }
    *out = v;
    return 0;
}

int cli_parse_int(int *out, const char *cmd, const char *what, const char *text, int lo, int hi)
{
    char *end = NULL;
    errno = 0;
    long v = strtol(text, &end, 10);
    if (end == text || *end != '\0' || errno == ERANGE || v < lo || v > hi) {
        cli_error(0, cmd, "%s: '%s' is not a whole number in [%d, %d]", what, text, lo, hi);
        return -1;
    }
    *out = (int)v;
    return 0;
}

int cli_parse_doubles(double *out, int n, const char *cmd, const char *what, const char *text)
{
    const char *p = text;
    for (int i = 0; i < n; i++) {
        char *end = NULL;
        errno = 0;
        double v = strtod(p, &end);
        if (end == p || errno == ERANGE || !isfinite(v))
            goto bad;
        out[i] = v;
        p = end;
        if (i + 1 < n) {
            if (*p != ',')
                goto bad;
            p++;
        }
    }
    if (*p == '\0')
        return 0;
bad:
    cli_error(0, cmd, "%s: '%s' is not %d comma-separated numbers", what, text, n);
    return -1;
}

int cli_load_target(rigcal_target_t **out, const char *cmd, const char *spec)
{
    rigcal_target_error_t err;
    memset(&err, 0, sizeof err);
    rigcal_status_t st = rigcal_target_from_spec(out, &err, spec);
    if (st == RIGCAL_STATUS_OK)
        return CLI_EXIT_OK;
    if (err.line > 0)
        return cli_error(CLI_EXIT_INPUT, cmd, "target '%s', line %d: %s", spec, (int)err.line,
                         err.message);
    return cli_error(CLI_EXIT_INPUT, cmd, "target '%s': %s", spec,
                     err.message[0] ? err.message : rigcal_strerror(st));
}

void cli_log_stderr(void *user, rigcal_log_level_t level, const char *message)
{
    static const char *names[] = {"error", "warning", "info", "debug"};
    (void)user;
    fprintf(stderr, "rigcal: %s: %s\n", names[level <= RIGCAL_LOG_DEBUG ? level : 0], message);
}
