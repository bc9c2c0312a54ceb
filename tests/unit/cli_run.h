/* SPDX-License-Identifier: MIT */
/* Runs the rigcal program for the command-line tests, capturing its exit status and output. */
#ifndef RIGCAL_TEST_CLI_RUN_H
#define RIGCAL_TEST_CLI_RUN_H

#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>

#include <cmocka.h>

typedef struct {
    int status;
    char out[65536];
    char err[8192];
} run_t;

/* Runs `rigcal ARGS` through the shell with standard input from `stdin_path`, capturing stdout
 * and stderr into files. */
static void run_with_stdin(run_t *r, const char *args, const char *stdin_path)
{
    char cmd[4096];
    char outp[] = "/tmp/rigcal_cli_out_XXXXXX", errp[] = "/tmp/rigcal_cli_err_XXXXXX";
    int fo = mkstemp(outp), fe = mkstemp(errp);
    assert_true(fo >= 0 && fe >= 0);
    snprintf(cmd, sizeof cmd, "%s '%s' %s >%s 2>%s <'%s'", RIGCAL_EXE_PREFIX, RIGCAL_EXE, args,
             outp, errp, stdin_path);
    int st = system(cmd);
    assert_true(WIFEXITED(st));
    r->status = WEXITSTATUS(st);
    FILE *f = fdopen(fo, "r");
    size_t n = fread(r->out, 1, sizeof r->out - 1, f);
    r->out[n] = '\0';
    fclose(f);
    f = fdopen(fe, "r");
    n = fread(r->err, 1, sizeof r->err - 1, f);
    r->err[n] = '\0';
    fclose(f);
    remove(outp);
    remove(errp);
}

/* Runs `rigcal ARGS` with standard input from /dev/null. */
static inline void run(run_t *r, const char *args)
{
    run_with_stdin(r, args, "/dev/null");
}

#endif
