/* SPDX-License-Identifier: MIT */
/* Status codes and the log callback. */
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include <cmocka.h>

#include "rigcal/status.h"

static void test_status_every_code_has_message_and_name(void **state)
{
    (void)state;
#define CHECK_(name, value, msg)                                                                   \
    assert_string_equal(rigcal_strerror(RIGCAL_STATUS_##name), msg);                               \
    assert_string_equal(rigcal_status_name(RIGCAL_STATUS_##name), #name);                          \
    assert_int_equal(RIGCAL_STATUS_##name, value);
    RIGCAL_STATUS_LIST(CHECK_)
#undef CHECK_
}

static void test_status_unknown_code_never_null(void **state)
{
    (void)state;
    assert_string_equal(rigcal_strerror((rigcal_status_t)-999), "unknown status");
    assert_string_equal(rigcal_status_name((rigcal_status_t)42), "UNKNOWN");
}

typedef struct {
    int calls;
    rigcal_log_level_t level;
    char line[600];
} sink_t;

static void sink(void *user, rigcal_log_level_t level, const char *message)
{
    sink_t *s = user;
    s->calls++;
    s->level = level;
    strncpy(s->line, message, sizeof s->line - 1);
}

static void test_status_log_filters_and_truncates(void **state)
{
    (void)state;
    sink_t s = {0};
    rigcal_log_t log = {sink, &s, RIGCAL_LOG_INFO};
    rigcal_log(&log, RIGCAL_LOG_DEBUG, "hidden %d", 1);
    assert_int_equal(s.calls, 0);
    rigcal_log(&log, RIGCAL_LOG_WARN, "seen %d", 2);
    assert_int_equal(s.calls, 1);
    assert_int_equal(s.level, RIGCAL_LOG_WARN);
    assert_string_equal(s.line, "seen 2");
    char big[1000];
    memset(big, 'x', sizeof big - 1);
    big[sizeof big - 1] = '\0';
    rigcal_log(&log, RIGCAL_LOG_ERROR, "%s", big);
    assert_int_equal(strlen(s.line), 511);
    rigcal_log(NULL, RIGCAL_LOG_ERROR, "no sink");
    rigcal_log_t none = {0};
    rigcal_log(&none, RIGCAL_LOG_ERROR, "no sink");
    assert_int_equal(s.calls, 2);
}

int main(void)
{
    const struct CMUnitTest tests[] = {
        cmocka_unit_test(test_status_every_code_has_message_and_name),
        cmocka_unit_test(test_status_unknown_code_never_null),
        cmocka_unit_test(test_status_log_filters_and_truncates),
    };
    return cmocka_run_group_tests(tests, NULL, NULL);
}
