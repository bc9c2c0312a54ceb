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

#endif
