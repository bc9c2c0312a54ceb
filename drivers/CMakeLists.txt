# SPDX-License-Identifier: MIT
# Frame sources (V4L2, libcamera, replay of recordings), the recorder and stereo sync.
add_library(rigcal_capture
  src/source.c
  src/replay.c
  src/sync.c
)
add_library(rigcal::capture ALIAS rigcal_capture)
rigcal_target_defaults(rigcal_capture)
target_include_directories(rigcal_capture PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>
  PRIVATE src)
target_link_libraries(rigcal_capture PUBLIC rigcal)
set_target_properties(rigcal_capture PROPERTIES VERSION ${PROJECT_VERSION}
                                                SOVERSION ${PROJECT_VERSION_MAJOR})
install(TARGETS rigcal_capture EXPORT rigcalTargets
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
  LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
  INCLUDES DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(DIRECTORY include/rigcal DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
