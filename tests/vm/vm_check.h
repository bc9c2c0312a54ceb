/* SPDX-License-Identifier: MIT */
/* The VM test programs' checks: no cmocka inside a bare VM, one line per failure, one summary
 * line (RIGCAL-VM-RESULT) that run-vm-tests.sh prints. */
#ifndef RIGCAL_VM_CHECK_H
#define RIGCAL_VM_CHECK_H

#include <stdint.h>
#include <stdio.h>
#include <time.h>

static int failures;
static int checks;

#define CHECK(cond, ...)                                                                           \
    do {                                                                                           \
        checks++;                                                                                  \
        if (!(cond)) {                                                                             \
            failures++;                                                                            \
            printf("FAIL %s:%d: %s: ", __func__, __LINE__, #cond);                                 \
            printf(__VA_ARGS__);                                                                   \
            printf("\n");                                                                          \
        }                                                                                          \
    } while (0)

static inline int64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

#endif
