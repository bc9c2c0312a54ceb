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

# The daemon: rig error vs truth and views needed vs every frame, drift of 0.1 degree, CPU per
# frame pair and peak RSS at 1280x960 (rendered first into the build folder; several minutes).
add_executable(bench_daemon bench_daemon.c)
rigcal_target_defaults(bench_daemon)
target_link_libraries(bench_daemon PRIVATE rigcal_daemon m)
target_compile_definitions(bench_daemon PRIVATE RIGCAL_FIXTURES="${RIGCAL_FIXTURES}"
  RIGCAL_EXE="$<TARGET_FILE:rigcal_cli>" MAKE_RIG_EXE="$<TARGET_FILE:make_rig_recording>")
add_dependencies(bench_daemon rigcal_cli make_rig_recording)
add_test(NAME bench_daemon_smoke COMMAND bench_daemon --quick)
set_tests_properties(bench_daemon_smoke PROPERTIES LABELS "bench" TIMEOUT 900)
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
# Its rounds re-detect with the fitted lens as rigcal calibrate does (apps/rigcal/calib_input.c).
add_executable(bench_calib_render bench_calib_render.c)
rigcal_target_defaults(bench_calib_render)
target_include_directories(bench_calib_render PRIVATE ${PROJECT_SOURCE_DIR}/tests/unit)
target_link_libraries(bench_calib_render PRIVATE rigcal rigcal_render m)
add_test(NAME bench_calib_render_smoke COMMAND bench_calib_render --quick)
set_tests_properties(bench_calib_render_smoke PROPERTIES LABELS "bench" TIMEOUT 900)
# Identification soak: random rendered scenes of every layout, mislabels against the truth.
add_executable(soak_identify soak_identify.c)
rigcal_target_defaults(soak_identify)
target_include_directories(soak_identify PRIVATE ${PROJECT_SOURCE_DIR}/tests/unit)
target_link_libraries(soak_identify PRIVATE rigcal rigcal_render m)
add_test(NAME soak_identify_smoke COMMAND soak_identify --quick)
set_tests_properties(soak_identify_smoke PROPERTIES LABELS "bench" TIMEOUT 600)
