# SPDX-License-Identifier: MIT
# libFuzzer targets and their bounded ctest runs (label `fuzz`); included when RIGCAL_FUZZ is ON.
if(NOT CMAKE_C_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "RIGCAL_FUZZ=ON needs clang for libFuzzer, but the C compiler is "
                      "${CMAKE_C_COMPILER_ID}. Configure a separate build dir with "
                      "CC=clang CXX=clang++ -DRIGCAL_FUZZ=ON.")
endif()

set(RIGCAL_FUZZ_SECONDS 60 CACHE STRING "Seconds each fuzz ctest entry fuzzes")

# The code under test needs libFuzzer's coverage hooks (so the search is guided by it) and the
# sanitizers (so its bugs crash). Only the fuzz executables link libFuzzer itself; every other
# program linking these libraries (unit tests, the CLI) gets the sanitizer runtimes through the
# libraries' interface. With RIGCAL_SANITIZE the sanitizer flags are there already and are not
# added a second time.
set(RIGCAL_FUZZ_SANITIZERS -fsanitize=address,undefined -fno-sanitize-recover=undefined
                           -fno-omit-frame-pointer)
foreach(lib rigcal rigcal_imageio)
  if(NOT TARGET ${lib})
    continue()
  endif()
  target_compile_options(${lib} PRIVATE -fsanitize=fuzzer-no-link)
  if(NOT RIGCAL_SANITIZE)
    target_compile_options(${lib} PRIVATE ${RIGCAL_FUZZ_SANITIZERS})
    target_link_options(${lib} INTERFACE $<BUILD_INTERFACE:-fsanitize=address,undefined>)
  endif()
endforeach()

file(MAKE_DIRECTORY "${CMAKE_CURRENT_BINARY_DIR}/artifacts")

# rigcal_add_fuzzer(NAME [SOURCE file] [DEFINES def...] [LIBS lib...]) builds fuzz_NAME.c (or
# SOURCE, compiled with DEFINES) linked with rigcal and LIBS, and
# registers ctest `fuzz_NAME`: RIGCAL_FUZZ_SECONDS of fuzzing on a copy of corpus/NAME in the
# build dir (libFuzzer adds the inputs it finds there, never to the sources). Crashing inputs
# land in <build>/tests/fuzz/artifacts/.
function(rigcal_add_fuzzer name)
  cmake_parse_arguments(F "" "SOURCE" "DEFINES;LIBS" ${ARGN})
  if(NOT F_SOURCE)
    set(F_SOURCE fuzz_${name}.c)
  endif()
  add_executable(fuzz_${name} ${F_SOURCE})
  target_compile_definitions(fuzz_${name} PRIVATE ${F_DEFINES})
  target_compile_features(fuzz_${name} PRIVATE c_std_11)
  set_target_properties(fuzz_${name} PROPERTIES C_EXTENSIONS OFF)
  target_compile_options(fuzz_${name} PRIVATE -Wall -Wextra -Wshadow -Wconversion
                         -Wno-sign-conversion -fsanitize=fuzzer ${RIGCAL_FUZZ_SANITIZERS})
  target_link_options(fuzz_${name} PRIVATE -fsanitize=fuzzer,address,undefined)
  target_link_libraries(fuzz_${name} PRIVATE rigcal ${F_LIBS})

  set(seeds "${CMAKE_CURRENT_SOURCE_DIR}/corpus/${name}")
  set(work "${CMAKE_CURRENT_BINARY_DIR}/corpus/${name}")
  if(EXISTS "${seeds}")
    add_test(NAME fuzz_${name}_corpus COMMAND ${CMAKE_COMMAND} -E copy_directory "${seeds}" "${work}")
  else()
    add_test(NAME fuzz_${name}_corpus COMMAND ${CMAKE_COMMAND} -E make_directory "${work}")
  endif()
  set_tests_properties(fuzz_${name}_corpus PROPERTIES LABELS fuzz FIXTURES_SETUP fuzz_${name})

  add_test(NAME fuzz_${name}
           COMMAND fuzz_${name} -max_total_time=${RIGCAL_FUZZ_SECONDS} -rss_limit_mb=2048
                   -timeout=25 -print_final_stats=1
                   -artifact_prefix=${CMAKE_CURRENT_BINARY_DIR}/artifacts/${name}- "${work}")
  math(EXPR budget "${RIGCAL_FUZZ_SECONDS} + 120")
  set_tests_properties(fuzz_${name} PROPERTIES LABELS fuzz FIXTURES_REQUIRED fuzz_${name}
                                               TIMEOUT ${budget})
endfunction()

rigcal_add_fuzzer(pnm SOURCE fuzz_image.c LIBS rigcal_imageio
  DEFINES FUZZ_DECODE=rigcal_imageio_decode_pnm FUZZ_ENCODE=rigcal_imageio_encode_pgm
          FUZZ_REDECODE=rigcal_imageio_decode_pnm)
rigcal_add_fuzzer(png SOURCE fuzz_image.c LIBS rigcal_imageio
  DEFINES FUZZ_DECODE=rigcal_imageio_decode_png FUZZ_ENCODE=rigcal_imageio_encode_png
          FUZZ_REDECODE=rigcal_imageio_decode_png)
rigcal_add_fuzzer(jpeg SOURCE fuzz_image.c LIBS rigcal_imageio
  DEFINES FUZZ_DECODE=rigcal_imageio_decode_jpeg FUZZ_ENCODE=rigcal_imageio_encode_pgm
          FUZZ_REDECODE=rigcal_imageio_decode_pnm)
rigcal_add_fuzzer(target)
rigcal_add_fuzzer(detect LIBS rigcal_imageio)
rigcal_add_fuzzer(camfile)
