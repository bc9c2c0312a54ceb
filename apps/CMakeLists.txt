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
# rigcal record: the capture backends this build has.
target_sources(rigcal_cli PRIVATE rigcal/cmd_record.c rigcal/record_loop.c)
target_link_libraries(rigcal_cli PRIVATE rigcal_capture)
target_compile_definitions(rigcal_cli PRIVATE $<$<BOOL:${RIGCAL_CAPTURE_V4L2}>:RIGCAL_HAVE_V4L2>
                                              $<$<BOOL:${RIGCAL_CAPTURE_LIBCAMERA}>:RIGCAL_HAVE_LIBCAMERA>)
install(TARGETS rigcal_cli RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
