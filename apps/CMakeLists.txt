# SPDX-License-Identifier: MIT
# The rigcal program, image file formats and the target renderer.
find_package(PNG REQUIRED)
find_package(JPEG REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(CJSON REQUIRED IMPORTED_TARGET libcjson)
set_package_properties(PNG PROPERTIES TYPE REQUIRED PURPOSE "PNG images in apps/")
set_package_properties(JPEG PROPERTIES TYPE REQUIRED PURPOSE "JPEG images in apps/")

# Image files: PGM/PPM (8/16 bit), PNG, JPEG in; PGM, PNG out.
add_library(rigcal_imageio STATIC imageio/imageio.c)
rigcal_target_defaults(rigcal_imageio)
target_include_directories(rigcal_imageio PUBLIC imageio)
target_link_libraries(rigcal_imageio PUBLIC rigcal PRIVATE PNG::PNG JPEG::JPEG)

# The renderer: targets seen by cameras, with ground truth. Source of fixtures and benchmarks.
add_library(rigcal_render STATIC render/render.c render/truth.c)
rigcal_target_defaults(rigcal_render)
target_include_directories(rigcal_render PUBLIC render)
target_link_libraries(rigcal_render PUBLIC rigcal PkgConfig::CJSON PRIVATE m)

add_executable(rigcal_cli
  rigcal/main.c
  rigcal/cli.c
  rigcal/cmd_render.c
  rigcal/cmd_detect.c
  rigcal/cmd_calibrate.c
  rigcal/cmd_run.c
  rigcal/cmd_export.c
  rigcal/cmd_stereo.c
  rigcal/cmd_triangulate.c
  rigcal/calib_input.c
  rigcal/cmd_validate.c
  rigcal/svg.c
)
rigcal_target_defaults(rigcal_cli)
set_target_properties(rigcal_cli PROPERTIES OUTPUT_NAME rigcal)
target_link_libraries(rigcal_cli PRIVATE rigcal rigcal_imageio rigcal_render PkgConfig::CJSON m)
target_link_libraries(rigcal_cli PRIVATE rigcal_daemon)
# rigcal record: the capture backends this build has.
target_sources(rigcal_cli PRIVATE rigcal/cmd_record.c rigcal/record_loop.c)
target_link_libraries(rigcal_cli PRIVATE rigcal_capture)
target_compile_definitions(rigcal_cli PRIVATE $<$<BOOL:${RIGCAL_CAPTURE_V4L2}>:RIGCAL_HAVE_V4L2>
                                              $<$<BOOL:${RIGCAL_CAPTURE_LIBCAMERA}>:RIGCAL_HAVE_LIBCAMERA>)
install(TARGETS rigcal_cli RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})

# The daemon's modules (`rigcal run`): capture, view selection and hints, drift, status, truth.
add_library(rigcal_daemon STATIC
  rigcal/daemon/rigtruth.c
  rigcal/daemon/capture.c
  rigcal/daemon/views.c
  rigcal/daemon/drift.c
  rigcal/daemon/status.c
  rigcal/daemon/rigcalib.c
  rigcal/daemon/daemon.c
)
rigcal_target_defaults(rigcal_daemon)
target_include_directories(rigcal_daemon PUBLIC rigcal/daemon)
target_link_libraries(rigcal_daemon PUBLIC rigcal rigcal_capture rigcal_imageio PkgConfig::CJSON
                                    PRIVATE m)
if(RIGCAL_CAPTURE_V4L2)
  target_compile_definitions(rigcal_daemon PRIVATE DAEMON_HAVE_V4L2)
endif()

# The example of firmware's side: triangulation with rig-file reloads, linking lib/ alone.
add_executable(rigcal_firmware_example firmware/firmware_example.c)
rigcal_target_defaults(rigcal_firmware_example)
set_target_properties(rigcal_firmware_example PROPERTIES OUTPUT_NAME rigcal-firmware-example)
target_link_libraries(rigcal_firmware_example PRIVATE rigcal)
install(FILES rigcal/rigcal.service DESTINATION ${CMAKE_INSTALL_LIBDIR}/systemd/system)
