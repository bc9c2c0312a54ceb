# SPDX-License-Identifier: MIT
# rigcal: stereo rig calibration from planar circle targets, on the device.
cmake_minimum_required(VERSION 3.25)
project(rigcal VERSION 0.1.0 DESCRIPTION "Stereo camera rig calibration from circle targets"
        LANGUAGES C CXX)

include(GNUInstallDirs)
include(FeatureSummary)
include(CMakePackageConfigHelpers)
include(CMakeDependentOption)

option(RIGCAL_BUILD_TESTS "Build the cmocka test suite and benchmarks" ON)
option(RIGCAL_BUILD_APPS "Build the rigcal program (needs libpng, libjpeg, cJSON)" ON)
option(RIGCAL_WITH_V4L2 "Build the V4L2 capture backend" ON)
option(RIGCAL_WITH_LIBCAMERA "Build the libcamera capture backend when libcamera is found" ON)
option(RIGCAL_SANITIZE "Build everything with AddressSanitizer and UBSan" OFF)
option(RIGCAL_FUZZ "Build the libFuzzer targets (needs clang)" OFF)
add_feature_info(RIGCAL_BUILD_TESTS RIGCAL_BUILD_TESTS "cmocka tests and benchmarks")
add_feature_info(RIGCAL_BUILD_APPS RIGCAL_BUILD_APPS "the rigcal program")
add_feature_info(RIGCAL_WITH_V4L2 RIGCAL_WITH_V4L2 "V4L2 capture backend")
add_feature_info(RIGCAL_SANITIZE RIGCAL_SANITIZE "ASan + UBSan build")
add_feature_info(RIGCAL_FUZZ RIGCAL_FUZZ "libFuzzer targets")

list(APPEND CMAKE_MODULE_PATH "${CMAKE_CURRENT_SOURCE_DIR}/cmake")
include(RigcalTargetDefaults)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(NLopt 2.6 REQUIRED)
set_package_properties(Eigen3 PROPERTIES TYPE REQUIRED PURPOSE "linear algebra in lib/")
set_package_properties(NLopt PROPERTIES TYPE REQUIRED PURPOSE "global and local fits in lib/")

add_subdirectory(lib)
add_subdirectory(drivers)
if(RIGCAL_BUILD_APPS)
  add_subdirectory(apps)
endif()
if(RIGCAL_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()

# ---- install: headers, libraries, CMake package, pkg-config ------------------------------------
install(DIRECTORY lib/include/rigcal DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(EXPORT rigcalTargets NAMESPACE rigcal:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/rigcal)
configure_package_config_file(cmake/rigcalConfig.cmake.in
  "${CMAKE_CURRENT_BINARY_DIR}/rigcalConfig.cmake"
  INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/rigcal)
write_basic_package_version_file("${CMAKE_CURRENT_BINARY_DIR}/rigcalConfigVersion.cmake"
  COMPATIBILITY SameMinorVersion)
install(FILES "${CMAKE_CURRENT_BINARY_DIR}/rigcalConfig.cmake"
              "${CMAKE_CURRENT_BINARY_DIR}/rigcalConfigVersion.cmake"
        DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/rigcal)
# A static library's users need its private dependencies on their link line too.
if(BUILD_SHARED_LIBS)
  set(RIGCAL_PC_LIBS "-lrigcal")
  set(RIGCAL_PC_LIBS_PRIVATE "-lnlopt -lm -lstdc++")
else()
  set(RIGCAL_PC_LIBS "-lrigcal -lnlopt -lm -lstdc++")
  set(RIGCAL_PC_LIBS_PRIVATE "")
endif()
# Relocatable: the prefix is found from where the .pc file lies, so an install with --prefix or
# DESTDIR into a sysroot still points at its own headers and libraries.
file(RELATIVE_PATH RIGCAL_PC_TO_PREFIX "/${CMAKE_INSTALL_LIBDIR}/pkgconfig" "/")
configure_file(cmake/rigcal.pc.in "${CMAKE_CURRENT_BINARY_DIR}/rigcal.pc" @ONLY)
install(FILES "${CMAKE_CURRENT_BINARY_DIR}/rigcal.pc" DESTINATION ${CMAKE_INSTALL_LIBDIR}/pkgconfig)

feature_summary(WHAT ALL)
