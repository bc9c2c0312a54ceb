/* SPDX-License-Identifier: MIT */
/* Status codes every fallible rigcal call returns, and the log callback that replaces printing. */
#ifndef RIGCAL_STATUS_H
#define RIGCAL_STATUS_H

#include "rigcal/export.h"

#ifdef __cplusplus
extern "C" {
#endif

/* X(NAME, value, message). One list so the enum, its names and its messages cannot drift. */
#define RIGCAL_STATUS_LIST(X)                                                                      \
    X(OK, 0, "success")                                                                            \
    X(INVAL, -1, "invalid argument")                                                               \
    X(NOMEM, -2, "out of memory")                                                                  \
    X(IO, -3, "input/output error")                                                                \
    X(FORMAT, -4, "malformed or unsupported data format")                                          \
    X(NODEV, -5, "no such device, or device gone")                                                 \
    X(TIMEOUT, -6, "timed out")                                                                    \
    X(AGAIN, -7, "try again")                                                                      \
    X(DEGENERATE, -8, "degenerate configuration")                                                  \
    X(NOCONVERGE, -9, "did not converge")                                                          \
    X(RANGE, -10, "buffer too small or value out of range")                                        \
    X(NOTFOUND, -11, "not found")                                                                  \
    X(UNSUPPORTED, -12, "not supported")                                                           \
    X(STATE, -13, "call not valid in the current state")                                           \
    X(INTERNAL, -14, "internal error")

typedef enum {
#define RIGCAL_STATUS_ENUM_(name, value, msg) RIGCAL_STATUS_##name = value,
    RIGCAL_STATUS_LIST(RIGCAL_STATUS_ENUM_)
#undef RIGCAL_STATUS_ENUM_
} rigcal_status_t;

/* A human-readable message for `status`. Never NULL; unknown codes give "unknown status". */
RIGCAL_API const char *rigcal_strerror(rigcal_status_t status);

/* The code's short name without prefix ("INVAL"). Never NULL; unknown codes give "UNKNOWN". */
RIGCAL_API const char *rigcal_status_name(rigcal_status_t status);

typedef enum {
    RIGCAL_LOG_ERROR = 0,
    RIGCAL_LOG_WARN = 1,
    RIGCAL_LOG_INFO = 2,
    RIGCAL_LOG_DEBUG = 3,
} rigcal_log_level_t;

/* A log sink. `message` is a NUL-terminated line without trailing newline, valid only during the
 * call. Called from the thread that made the library call. */
typedef void (*rigcal_log_fn)(void *user, rigcal_log_level_t level, const char *message);

/* Where a module's log lines go. A zeroed struct (fn == NULL) means no output at all. Messages
 * above `max_level` are not formatted. */
typedef struct {
    rigcal_log_fn fn;
    void *user;
    rigcal_log_level_t max_level;
} rigcal_log_t;

/* Formats and sends one line to `log` if it is set and `level` <= log->max_level. `log` may be
 * NULL (nothing happens). Lines longer than 511 bytes are truncated. */
RIGCAL_API void rigcal_log(const rigcal_log_t *log, rigcal_log_level_t level, const char *fmt, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

#ifdef __cplusplus
}
#endif

#endif
