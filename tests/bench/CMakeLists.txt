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

# Triangulation: pairs per second per method (thread CPU time), 3-D error on rendered, detected pairs.
add_executable(bench_triangulate bench_triangulate.c)
rigcal_target_defaults(bench_triangulate)
target_link_libraries(bench_triangulate PRIVATE rigcal rigcal_render m)
add_test(NAME bench_triangulate_smoke COMMAND bench_triangulate --quick)
set_tests_properties(bench_triangulate_smoke PROPERTIES LABELS "bench" TIMEOUT 600)
# Capture: CPU time per 1280x960 frame from device buffer to grey view, per pixel layout.
add_executable(bench_capture bench_capture.c)
rigcal_target_defaults(bench_capture)
target_include_directories(bench_capture PRIVATE ${PROJECT_SOURCE_DIR}/drivers/src)
target_link_libraries(bench_capture PRIVATE rigcal_capture)
add_test(NAME bench_capture_smoke COMMAND bench_capture --quick)
set_tests_properties(bench_capture_smoke PROPERTIES LABELS "bench" TIMEOUT 600)
# Stereo: rendered rigs, the real detector, rotation/translation error vs truth, solve time.
add_executable(bench_stereo bench_stereo.c)
rigcal_target_defaults(bench_stereo)
target_include_directories(bench_stereo PRIVATE ${PROJECT_SOURCE_DIR}/tests/unit)
target_link_libraries(bench_stereo PRIVATE rigcal rigcal_render m)
add_test(NAME bench_stereo_smoke COMMAND bench_stereo --quick)
set_tests_properties(bench_stereo_smoke PROPERTIES LABELS "bench" TIMEOUT 600)
# Calibration on rendered sets with known truth: detector + re-corrected fit against the truth.
# It identifies through the fitted lens as rigcal calibrate does (apps/rigcal/calib_input.c).
add_executable(bench_calib_render bench_calib_render.c ${PROJECT_SOURCE_DIR}/apps/rigcal/calib_input.c
                                  ${PROJECT_SOURCE_DIR}/apps/rigcal/cli.c)
rigcal_target_defaults(bench_calib_render)
target_include_directories(bench_calib_render PRIVATE ${PROJECT_SOURCE_DIR}/tests/unit
                                                      ${PROJECT_SOURCE_DIR}/apps/rigcal)
target_link_libraries(bench_calib_render PRIVATE rigcal rigcal_render rigcal_imageio m)
add_test(NAME bench_calib_render_smoke COMMAND bench_calib_render --quick)
set_tests_properties(bench_calib_render_smoke PROPERTIES LABELS "bench" TIMEOUT 900)
