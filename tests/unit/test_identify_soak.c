/* SPDX-License-Identifier: MIT */
/* The identification soak: the random-scene tests of test_identify.c over about 20 000 scenes. */
#define IDENT_SCENES_PER_CLASS 500
#define IDENT_SEED_BASE 1000
#include "test_identify.c"
