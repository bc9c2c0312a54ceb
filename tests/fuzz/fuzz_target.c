/* SPDX-License-Identifier: MIT */
/* libFuzzer entry: target text (and lattice specs) through the parser, checking its promises. */
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "rigcal/target.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

/* What every accepted target must satisfy; a violation aborts so the fuzzer reports it. */
static void check_target(const rigcal_target_t *t)
{
    size_t n = 0;
    const rigcal_circle_t *c = rigcal_target_circles(t, &n);
    rigcal_target_info_t info;
    if (!c || n == 0 || n > 100000 || rigcal_target_get_info(&info, t) != RIGCAL_STATUS_OK)
        abort();
    if (!rigcal_target_name(t) || !(info.plate[0] < info.plate[2]) ||
        !(info.plate[1] < info.plate[3]) || (info.front_z != 1 && info.front_z != -1))
        abort();
    for (size_t i = 0; i < n; i++) {
        if (rigcal_target_find(t, c[i].id) != &c[i])
            abort();
        if (!(c[i].radius > 0) || (c[i].kind == RIGCAL_CIRCLE_RING &&
                                   !(c[i].inner_radius > 0 && c[i].inner_radius < c[i].radius)))
            abort();
        if (c[i].x - c[i].radius < info.plate[0] || c[i].x + c[i].radius > info.plate[2] ||
            c[i].y - c[i].radius < info.plate[1] || c[i].y + c[i].radius > info.plate[3])
            abort();
    }
    /* Spot-check non-overlap against neighbours in file order (the full check is the
     * library's; an O(n^2) check here would make the fuzzer crawl). */
    for (size_t i = 1; i < n && i < 2048; i++) {
        double dx = c[i].x - c[i - 1].x, dy = c[i].y - c[i - 1].y;
        double r = c[i].radius + c[i - 1].radius;
        if (dx * dx + dy * dy <= r * r)
            abort();
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    rigcal_target_t *t = NULL;
    rigcal_target_error_t err;
    rigcal_status_t st = rigcal_target_parse(&t, &err, (const char *)data, size);
    if (st == RIGCAL_STATUS_OK) {
        check_target(t);
    } else if (t != NULL || memchr(err.message, '\0', sizeof err.message) == NULL ||
               err.message[0] == '\0' || err.line < 0) {
        abort();
    }
    rigcal_target_destroy(t);

    /* Inputs that look like lattice specs also go through rigcal_target_from_spec; anything
     * else would be taken as a file path, which a fuzzer must not open. */
    static const char *prefixes[] = {"grid:", "agrid:", "hex:"};
    for (size_t k = 0; k < sizeof prefixes / sizeof prefixes[0]; k++) {
        size_t pl = strlen(prefixes[k]);
        if (size < pl || size > 4096 || memcmp(data, prefixes[k], pl) != 0)
            continue;
        char *spec = malloc(size + 1);
        if (!spec)
            return 0;
        memcpy(spec, data, size);
        spec[size] = '\0';
        if (strlen(spec) == size) {
            st = rigcal_target_from_spec(&t, &err, spec);
            if (st == RIGCAL_STATUS_OK)
                check_target(t);
            else if (t != NULL || err.line != 0 || err.message[0] == '\0')
                abort();
            rigcal_target_destroy(t);
        }
        free(spec);
    }
    return 0;
}
