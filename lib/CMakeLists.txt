# SPDX-License-Identifier: MIT
# The portable core: C API in include/rigcal/, C and C++ (Eigen, NLopt) inside.
add_library(rigcal
  src/status.c
  src/image.c
  src/camera.c
  src/pose.c
  src/target.c
  src/identify.c
  src/identify_geom.c
  src/detect.c
  src/detect_edge.c
  src/detect_area.c
  src/detect_conic.cpp
  src/detect_lens.c
  src/fsyaml.c
  src/camfile.c
  src/calib.cpp
  src/calib_geom.cpp
  src/calib_solve.cpp
  src/calib_global.cpp
  src/rigwatch.c
  src/rigfile.c
  src/stereo_matrices.cpp
  src/triangulate.c
  src/stereo.cpp
  src/stereo_init.cpp
  src/stereo_solve.cpp
)
add_library(rigcal::rigcal ALIAS rigcal)
rigcal_target_defaults(rigcal)
target_include_directories(rigcal PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>
  PRIVATE src)
target_link_libraries(rigcal PRIVATE $<BUILD_INTERFACE:Eigen3::Eigen> NLopt::nlopt m)
set_target_properties(rigcal PROPERTIES VERSION ${PROJECT_VERSION} SOVERSION ${PROJECT_VERSION_MAJOR}
                                        OUTPUT_NAME rigcal)
install(TARGETS rigcal EXPORT rigcalTargets
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
  LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
  RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR}
  INCLUDES DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
