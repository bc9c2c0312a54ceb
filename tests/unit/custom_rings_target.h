/* SPDX-License-Identifier: MIT */
/* A target file without a lattice, shared by the identification tests and the soak. */
#ifndef RIGCAL_TEST_CUSTOM_RINGS_TARGET_H
#define RIGCAL_TEST_CUSTOM_RINGS_TARGET_H

/* Four ring markers and eight dots at irregular places. */
static const char custom_text[] = "name custom-rings\n"
                                  "ring 0 0 0 10 5\n"
                                  "ring 1 120 5 10 5\n"
                                  "ring 2 110 95 10 5\n"
                                  "ring 3 -5 80 10 5\n"
                                  "circle 4 40 20 6\n"
                                  "circle 5 70 30 6\n"
                                  "circle 6 30 60 6\n"
                                  "circle 7 85 65 6\n"
                                  "circle 8 55 85 6\n"
                                  "circle 9 20 35 6\n"
                                  "circle 10 95 40 6\n"
                                  "circle 11 60 55 6\n";

#endif
