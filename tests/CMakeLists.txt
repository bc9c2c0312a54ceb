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
  if(NOT EXISTS "${CMAKE_CURRENT_SOURCE_DIR}/unit/test_${name}.c") # INTEGRATION-GUARD: remove
    return()
  endif()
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
  set_tests_properties(${name} PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT ${T_TIMEOUT}
                                          LABELS "unit;${T_LABELS}")
endfunction()

rigcal_add_test(status)
rigcal_add_test(image)
rigcal_add_test(camera)
rigcal_add_test(target)
rigcal_add_test(rigfile)
if(RIGCAL_BUILD_APPS)
  rigcal_add_test(imageio LIBS rigcal_imageio)
  rigcal_add_test(render LIBS rigcal_render rigcal_imageio)
  rigcal_add_test(detect LIBS rigcal_render rigcal_imageio)
  rigcal_add_test(cli LIBS rigcal_imageio)
  if(TARGET test_cli) # INTEGRATION-GUARD: remove
    target_compile_definitions(test_cli PRIVATE RIGCAL_EXE="$<TARGET_FILE:rigcal_cli>")
    add_dependencies(test_cli rigcal_cli)
  endif()
  add_subdirectory(bench)
endif()

if(RIGCAL_FUZZ)
  add_subdirectory(fuzz)
endif()
