# SPDX-License-Identifier: MIT
# cmocka unit tests (one program per module), fuzz targets, benchmarks.
find_package(PkgConfig REQUIRED)
pkg_check_modules(CMOCKA REQUIRED IMPORTED_TARGET cmocka>=1.1)

set(RIGCAL_FIXTURES "${CMAKE_CURRENT_SOURCE_DIR}/fixtures")
set(RIGCAL_SHARED_REAL "${PROJECT_SOURCE_DIR}/../shared/real" CACHE PATH
    "Real photos for the tests that measure against them (skipped when absent)")

# rigcal_add_test(NAME [LIBS lib...] [LABELS label...] [TIMEOUT s])
# builds unit/test_NAME.c into test_NAME and registers it with ctest. Exit 77 means skipped.
function(rigcal_add_test name)
  cmake_parse_arguments(T "" "TIMEOUT" "LIBS;LABELS" ${ARGN})
  add_executable(test_${name} unit/test_${name}.c)
  rigcal_target_defaults(test_${name})
  target_link_libraries(test_${name} PRIVATE rigcal ${T_LIBS} PkgConfig::CMOCKA m)
  target_compile_definitions(test_${name} PRIVATE
    RIGCAL_FIXTURES="${RIGCAL_FIXTURES}" RIGCAL_SHARED_REAL="${RIGCAL_SHARED_REAL}"
    RIGCAL_TESTS_UNIT="${CMAKE_CURRENT_SOURCE_DIR}/unit")
  target_include_directories(test_${name} PRIVATE ${PROJECT_SOURCE_DIR}/lib/src unit)
  add_test(NAME ${name} COMMAND test_${name})
  if(NOT T_TIMEOUT)
    set(T_TIMEOUT 300)
  endif()
  # The timeouts guard against hangs at native speed; qemu-user runs the code about 12 times
  # slower (detection: 107 ms per frame emulated, 9.2 ms native; cross/footprint.sh).
  if(CMAKE_CROSSCOMPILING_EMULATOR)
    math(EXPR T_TIMEOUT "${T_TIMEOUT} * 10")
  endif()
  set_tests_properties(${name} PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT ${T_TIMEOUT}
                                          LABELS "unit;${T_LABELS}")
endfunction()

rigcal_add_test(status)
rigcal_add_test(image)
rigcal_add_test(camera)
rigcal_add_test(target)
rigcal_add_test(identify)
rigcal_add_test(identify_soak LABELS slow TIMEOUT 1800)
if(RIGCAL_BUILD_APPS) # the photos are decoded by the apps' image reader
  rigcal_add_test(real LIBS rigcal_imageio LABELS real)
endif()
rigcal_add_test(rigfile)
rigcal_add_test(rigwatch)
rigcal_add_test(rig)
rigcal_add_test(calib)
rigcal_add_test(triangulate)
rigcal_add_test(stereo)
rigcal_add_test(capture LIBS rigcal_capture)
target_include_directories(test_capture PRIVATE ${PROJECT_SOURCE_DIR}/drivers/src)
rigcal_add_test(replay LIBS rigcal_capture)
rigcal_add_test(sync LIBS rigcal_capture)
if(RIGCAL_CAPTURE_V4L2)
  rigcal_add_test(v4l2_mock LIBS rigcal_capture)
  # Pass-through mocks of the system calls the V4L2 backend makes (STYLE 13). They reach only
  # calls linked into this executable, so rigcal_capture must be a static library here.
  target_link_options(test_v4l2_mock PRIVATE
    "LINKER:--wrap=open64,--wrap=close,--wrap=ioctl,--wrap=poll,--wrap=mmap64,--wrap=munmap")
endif()
if(RIGCAL_CAPTURE_LIBCAMERA)
  rigcal_add_test(libcamera LIBS rigcal_capture)
  target_include_directories(test_libcamera PRIVATE ${PROJECT_SOURCE_DIR}/drivers/src)
  target_compile_definitions(test_libcamera PRIVATE RIGCAL_LIBCAMERA_PKG_VERSION="${RIGCAL_LIBCAMERA_VERSION}")
endif()
add_subdirectory(vm)
if(RIGCAL_BUILD_APPS)
  rigcal_add_test(imageio LIBS rigcal_imageio)
  rigcal_add_test(render LIBS rigcal_render rigcal_imageio)
  rigcal_add_test(detect LIBS rigcal_render rigcal_imageio)
  # Tests that run the rigcal program: a cross-built rigcal runs under the test's own emulator
  # (no binfmt_misc needed). rigcal_cli_test(NAME [rigcal_add_test arguments...]).
  list(JOIN CMAKE_CROSSCOMPILING_EMULATOR " " rigcal_exe_prefix)
  function(rigcal_cli_test name)
    rigcal_add_test(${name} ${ARGN})
    target_compile_definitions(test_${name} PRIVATE RIGCAL_EXE="$<TARGET_FILE:rigcal_cli>"
                                                    RIGCAL_EXE_PREFIX="${rigcal_exe_prefix}")
    add_dependencies(test_${name} rigcal_cli)
  endfunction()
  rigcal_cli_test(cli LIBS rigcal_imageio)
  rigcal_cli_test(cli_rig TIMEOUT 900)
  # rigcal record end to end (the CLI) and its loop (linked in, as the VM test does).
  rigcal_add_test(record LIBS rigcal_capture)
  target_sources(test_record PRIVATE ${PROJECT_SOURCE_DIR}/apps/rigcal/record_loop.c)
  target_include_directories(test_record PRIVATE ${PROJECT_SOURCE_DIR}/apps/rigcal)
  target_compile_definitions(test_record PRIVATE RIGCAL_EXE="$<TARGET_FILE:rigcal_cli>")
  target_compile_definitions(test_record PRIVATE RIGCAL_EXE_PREFIX="${rigcal_exe_prefix}")
  add_dependencies(test_record rigcal_cli)
  rigcal_cli_test(cli_triangulate)
  rigcal_cli_test(cli_real LABELS real) # rigcal stereo on the DICe photos of shared/real
  # rigcal validate's Monte Carlo and the rendered wide-angle set: minutes under a sanitizer.
  set_tests_properties(cli PROPERTIES TIMEOUT 900)
  add_subdirectory(bench)
  # The generator of tests/fixtures/rig/ and of larger rendered rig recordings.
  add_executable(make_rig_recording fixtures/rig/make_rig_recording.c)
  rigcal_target_defaults(make_rig_recording)
  target_link_libraries(make_rig_recording PRIVATE rigcal_daemon rigcal_render rigcal_imageio m)
  rigcal_add_test(daemon LIBS rigcal_daemon)
  # End to end: `rigcal run` on the bundled recording, its faults, signals and SIGKILL.
  add_executable(test_daemon_e2e e2e/test_daemon_e2e.c)
  rigcal_target_defaults(test_daemon_e2e)
  target_link_libraries(test_daemon_e2e PRIVATE rigcal_daemon PkgConfig::CMOCKA m)
  target_include_directories(test_daemon_e2e PRIVATE unit)
  target_compile_definitions(test_daemon_e2e PRIVATE RIGCAL_FIXTURES="${RIGCAL_FIXTURES}"
    RIGCAL_EXE="$<TARGET_FILE:rigcal_cli>" MAKE_RIG_EXE="$<TARGET_FILE:make_rig_recording>"
    FIRMWARE_EXE="$<TARGET_FILE:rigcal_firmware_example>")
  add_dependencies(test_daemon_e2e rigcal_cli make_rig_recording rigcal_firmware_example)
  if(NOT CMAKE_CROSSCOMPILING) # it execs rigcal itself, with rlimits and uids set in the child
    add_test(NAME daemon_e2e COMMAND test_daemon_e2e)
    set_tests_properties(daemon_e2e PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 900 LABELS "e2e")
  endif()
endif()

# The installed package works for a consumer, by CMake package and by pkg-config. A sanitized
# build is not an installable artifact (its static library needs the sanitizer runtime).
if(NOT RIGCAL_SANITIZE)
  add_test(NAME install_consumer COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/consumer/run.sh
                                         ${PROJECT_BINARY_DIR})
  set_tests_properties(install_consumer PROPERTIES LABELS "install" TIMEOUT 300)
  # A cross-built tree's consumer is built for the target too and run under its emulator.
  list(JOIN CMAKE_CROSSCOMPILING_EMULATOR " " rigcal_consumer_emulator)
  set_tests_properties(install_consumer PROPERTIES ENVIRONMENT "RIGCAL_EMULATOR=${rigcal_consumer_emulator}")
endif()

if(RIGCAL_FUZZ)
  add_subdirectory(fuzz)
endif()
