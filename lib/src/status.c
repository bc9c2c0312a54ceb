/* SPDX-License-Identifier: MIT */
/* Status messages and the log callback. */
#include "rigcal/status.h"

#include <stdarg.h>
#include <stdio.h>

const char *rigcal_strerror(rigcal_status_t status)
{
    switch (status) {
#define RIGCAL_STATUS_MSG_(name, value, msg)                                                       \
    case RIGCAL_STATUS_##name:                                                                     \
        return msg;
        RIGCAL_STATUS_LIST(RIGCAL_STATUS_MSG_)
#undef RIGCAL_STATUS_MSG_
    }
    return "unknown status";
}

const char *rigcal_status_name(rigcal_status_t status)
{
    switch (status) {
#define RIGCAL_STATUS_NAME_(name, value, msg)                                                      \
    case RIGCAL_STATUS_##name:                                                                     \
        return #name;
        RIGCAL_STATUS_LIST(RIGCAL_STATUS_NAME_)
#undef RIGCAL_STATUS_NAME_
    }
    return "UNKNOWN";
}

void rigcal_log(const rigcal_log_t *log, rigcal_log_level_t level, const char *fmt, ...)
{
    if (!log || !log->fn || level > log->max_level || !fmt)
        return;
    char line[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(line, sizeof line, fmt, ap);
    va_end(ap);
    log->fn(log->user, level, line);
}
