# SPDX-License-Identifier: MIT
# Frame sources (V4L2, libcamera, replay of recordings), the recorder and stereo sync.
add_library(rigcal_capture
  src/source.c
  src/frame_view.c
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

# libcamera (C++) for cameras without a plain V4L2 node: built when pkg-config finds it.
set(RIGCAL_CAPTURE_LIBCAMERA OFF CACHE INTERNAL "the libcamera backend is built")
if(RIGCAL_WITH_LIBCAMERA)
  find_package(PkgConfig)
  if(PKG_CONFIG_FOUND)
    pkg_check_modules(LIBCAMERA IMPORTED_TARGET libcamera)
  endif()
  if(LIBCAMERA_FOUND)
    set(RIGCAL_CAPTURE_LIBCAMERA ON CACHE INTERNAL "the libcamera backend is built")
    set(RIGCAL_LIBCAMERA_VERSION "${LIBCAMERA_VERSION}" CACHE INTERNAL "libcamera's version")
    target_sources(rigcal_capture PRIVATE src/libcamera.cpp)
    target_link_libraries(rigcal_capture PRIVATE PkgConfig::LIBCAMERA)
    list(APPEND RIGCAL_CAPTURE_HEADERS include/rigcal/libcamera.h)
  else()
    message(STATUS "libcamera not found (package libcamera-dev): no libcamera backend")
  endif()
endif()
if(RIGCAL_CAPTURE_LIBCAMERA)
  set(RIGCAL_LIBCAMERA_NOTE "libcamera ${LIBCAMERA_VERSION} capture backend; tested against \
libcamera's vimc pipeline in the VM suite (vimc built from linux-source: Debian's kernel lacks \
it; vimc gives only RGB888/BGR888, so the luma formats are tested by unit tests); camera removal \
is untested: libcamera reports removal only for UVC cameras, its vimc pipeline registers no \
hot-unplug")
else()
  set(RIGCAL_LIBCAMERA_NOTE "libcamera capture backend (needs libcamera-dev)")
endif()
add_feature_info(RIGCAL_WITH_LIBCAMERA RIGCAL_CAPTURE_LIBCAMERA "${RIGCAL_LIBCAMERA_NOTE}")

install(TARGETS rigcal_capture EXPORT rigcalTargets
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
  LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
  INCLUDES DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(FILES ${RIGCAL_CAPTURE_HEADERS} DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/rigcal)
