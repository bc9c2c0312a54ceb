# SPDX-License-Identifier: MIT
# Benchmarks: programs that print figures (not pass/fail tests), plus a quick smoke run in ctest.
add_executable(bench_detect bench_detect.c)
rigcal_target_defaults(bench_detect)
target_link_libraries(bench_detect PRIVATE rigcal rigcal_render m)
# Count every allocation the statically linked library makes (no heap use per warmed-up frame).
target_link_options(bench_detect PRIVATE -Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc)
add_test(NAME bench_detect_smoke COMMAND bench_detect --quick)
set_tests_properties(bench_detect_smoke PROPERTIES LABELS "bench" TIMEOUT 600)

# Calibration: solve time, global-stage convergence per NLopt algorithm, Monte Carlo vs covariance.
add_executable(bench_calib bench_calib.c)
rigcal_target_defaults(bench_calib)
target_include_directories(bench_calib PRIVATE ${PROJECT_SOURCE_DIR}/tests/unit)
target_link_libraries(bench_calib PRIVATE rigcal m)
add_test(NAME bench_calib_smoke COMMAND bench_calib --quick)
set_tests_properties(bench_calib_smoke PROPERTIES LABELS "bench" TIMEOUT 600)

# Identification soak: random rendered scenes of every layout, mislabels against the truth.
add_executable(soak_identify soak_identify.c)
rigcal_target_defaults(soak_identify)
target_include_directories(soak_identify PRIVATE ${PROJECT_SOURCE_DIR}/tests/unit)
target_link_libraries(soak_identify PRIVATE rigcal rigcal_render m)
add_test(NAME soak_identify_smoke COMMAND soak_identify --quick)
set_tests_properties(soak_identify_smoke PROPERTIES LABELS "bench" TIMEOUT 600)
