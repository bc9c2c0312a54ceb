# SPDX-License-Identifier: MIT
# Frame sources (V4L2, replay of recordings), the recorder and stereo sync.
add_library(rigcal_capture
  src/source.c
  src/pgm.c
  src/replay.c
  src/recorder.c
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
set(RIGCAL_CAPTURE_HEADERS include/rigcal/capture.h include/rigcal/recording.h
                           include/rigcal/sync.h)

# V4L2 needs only the kernel's UAPI headers; without them the backend is not built at all.
include(CheckIncludeFile)
check_include_file(linux/videodev2.h RIGCAL_HAVE_VIDEODEV2_H)
if(RIGCAL_WITH_V4L2 AND NOT RIGCAL_HAVE_VIDEODEV2_H)
  message(WARNING "RIGCAL_WITH_V4L2 is ON but <linux/videodev2.h> is missing: no V4L2 backend")
endif()
if(RIGCAL_WITH_V4L2 AND RIGCAL_HAVE_VIDEODEV2_H)
  set(RIGCAL_CAPTURE_V4L2 ON CACHE INTERNAL "the V4L2 backend is built")
  target_sources(rigcal_capture PRIVATE src/v4l2.c)
  list(APPEND RIGCAL_CAPTURE_HEADERS include/rigcal/v4l2.h)
else()
  set(RIGCAL_CAPTURE_V4L2 OFF CACHE INTERNAL "the V4L2 backend is built")
endif()
install(TARGETS rigcal_capture EXPORT rigcalTargets
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
  LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
  INCLUDES DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(FILES ${RIGCAL_CAPTURE_HEADERS} DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/rigcal)
