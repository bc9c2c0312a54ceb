/* SPDX-License-Identifier: MIT */
/* Temporary folders for the tests that write recordings: made fresh, removed with everything. */
#ifndef RIGCAL_TEST_TMPDIR_H
#define RIGCAL_TEST_TMPDIR_H

#include <ftw.h>
#include <stdio.h>
#include <stdlib.h>
#include <sys/stat.h>

static int test_tmpdir_rm_entry_(const char *p, const struct stat *sb, int flag, struct FTW *ftw)
{
    (void)sb;
    (void)flag;
    (void)ftw;
    return remove(p);
}

/* Makes a fresh folder /tmp/rigcal_TAG_XXXXXX and writes its name to `root` (capacity `cap`).
 * Returns 0, or -1 when it cannot. */
static inline int test_tmpdir_make(char *root, size_t cap, const char *tag)
{
    if (snprintf(root, cap, "/tmp/rigcal_%s_XXXXXX", tag) >= (int)cap)
        return -1;
    return mkdtemp(root) ? 0 : -1;
}

/* Removes `root` and everything under it. */
static inline void test_tmpdir_remove(const char *root)
{
    nftw(root, test_tmpdir_rm_entry_, 16, FTW_DEPTH | FTW_PHYS);
}

/* The cmocka fixture of tests that make many recordings: a root folder and a counter for fresh
 * folder names under it. */
typedef struct {
    char root[64];
    char path[160];
    unsigned n;
} test_tmpdir_fixture_t;

static inline int test_tmpdir_fixture_setup(void **state, const char *tag)
{
    test_tmpdir_fixture_t *f = calloc(1, sizeof *f);
    if (!f || test_tmpdir_make(f->root, sizeof f->root, tag)) {
        free(f);
        return -1;
    }
    *state = f;
    return 0;
}

static inline int test_tmpdir_fixture_teardown(void **state)
{
    test_tmpdir_fixture_t *f = *state;
    test_tmpdir_remove(f->root);
    free(f);
    return 0;
}

#endif
