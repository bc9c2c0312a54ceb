/* SPDX-License-Identifier: MIT */
/* The rigcal program's command line: help for every command, unknown options and commands refused.
 */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cmocka.h>

typedef struct {
    int status;
    char out[65536];
    char err[8192];
} run_t;

/* Runs `rigcal ARGS` through the shell, capturing stdout and stderr into files. */
static void run(run_t *r, const char *args)
{
    char cmd[1024];
    char outp[] = "/tmp/rigcal_cli_out_XXXXXX", errp[] = "/tmp/rigcal_cli_err_XXXXXX";
    int fo = mkstemp(outp), fe = mkstemp(errp);
    assert_true(fo >= 0 && fe >= 0);
    snprintf(cmd, sizeof cmd, "'%s' %s >%s 2>%s </dev/null", RIGCAL_EXE, args, outp, errp);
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

/* The command names listed under "commands:" in `rigcal --help`. */
static int list_commands(char names[][32], int max)
{
    static run_t r;
    run(&r, "--help");
    assert_int_equal(r.status, 0);
    const char *p = strstr(r.out, "commands:\n");
    assert_non_null(p);
    p += strlen("commands:\n");
    int n = 0;
    while (n < max && p[0] == ' ' && p[1] == ' ') {
        sscanf(p, "%31s", names[n++]);
        p = strchr(p, '\n');
        if (!p)
            break;
        p++;
    }
    return n;
}

static void test_cli_every_command_has_help(void **state)
{
    (void)state;
    char names[32][32];
    int n = list_commands(names, 32);
    assert_true(n >= 2);
    static run_t r;
    for (int i = 0; i < n; i++) {
        char args[64];
        snprintf(args, sizeof args, "%s --help", names[i]);
        run(&r, args);
        assert_int_equal(r.status, 0);
        assert_non_null(strstr(r.out, "usage: rigcal"));
        assert_non_null(strstr(r.out, names[i]));
    }
}

static void test_cli_unknown_option_is_an_error(void **state)
{
    (void)state;
    char names[32][32];
    int n = list_commands(names, 32);
    static run_t r;
    for (int i = 0; i < n; i++) {
        char args[96];
        snprintf(args, sizeof args, "%s --no-such-option", names[i]);
        run(&r, args);
        assert_int_equal(r.status, 2);
        assert_non_null(strstr(r.err, "--no-such-option"));
        assert_string_equal(r.out, "");
    }
}

static void test_cli_unknown_command_and_no_command(void **state)
{
    (void)state;
    static run_t r;
    run(&r, "frobnicate");
    assert_int_equal(r.status, 2);
    assert_non_null(strstr(r.err, "frobnicate"));
    run(&r, "");
    assert_int_equal(r.status, 2);
    assert_non_null(strstr(r.err, "usage: rigcal"));
}

/* `detect --json` says whether the ids came from the symmetric convention: yes for a plain grid
 * (2-fold symmetric), no for the five-circle target. */
static void test_cli_detect_json_orientation_by_convention(void **state)
{
    (void)state;
    static run_t r;
    char img[] = "/tmp/rigcal_cli_grid_XXXXXX.png";
    int fd = mkstemps(img, 4);
    assert_true(fd >= 0);
    close(fd);
    char args[512];
    snprintf(args, sizeof args, "render --target grid:4x5:20:6 --look 500,10,0,0 -o %s", img);
    run(&r, args);
    assert_int_equal(r.status, 0);
    snprintf(args, sizeof args, "detect --json --target grid:4x5:20:6 %s", img);
    run(&r, args);
    assert_int_equal(r.status, 0);
    assert_non_null(strstr(r.out, "\"orientation_by_convention\":true"));
    assert_non_null(strstr(r.out, "\"symmetry_order\":2"));
    snprintf(args, sizeof args, "detect --target grid:4x5:20:6 %s", img);
    run(&r, args);
    assert_non_null(strstr(r.out, "orientation by convention"));
    remove(img);
    char json[sizeof img + 8];
    snprintf(json, sizeof json, "%.*s.json", (int)(strlen(img) - 4), img);
    remove(json);
    snprintf(args, sizeof args, "detect --json --target cumcm2008 %s/cumcm2008/frame0.png",
             RIGCAL_FIXTURES);
    run(&r, args);
    assert_int_equal(r.status, 0);
    assert_non_null(strstr(r.out, "\"orientation_by_convention\":false"));
    assert_non_null(strstr(r.out, "\"symmetry_order\":1"));
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_cli_every_command_has_help),
        cmocka_unit_test(test_cli_unknown_option_is_an_error),
        cmocka_unit_test(test_cli_unknown_command_and_no_command),
        cmocka_unit_test(test_cli_detect_json_orientation_by_convention),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
