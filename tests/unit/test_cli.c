/* SPDX-License-Identifier: MIT */
/* The rigcal program's command line: help for every command, unknown options and commands refused.
 */
#include "cli_run.h"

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
        snprintf(args, sizeof args, "%.31s --help", names[i]);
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
        snprintf(args, sizeof args, "%.31s --no-such-option", names[i]);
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

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_cli_every_command_has_help),
        cmocka_unit_test(test_cli_unknown_option_is_an_error),
        cmocka_unit_test(test_cli_unknown_command_and_no_command),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
