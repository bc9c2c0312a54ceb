# SPDX-License-Identifier: MIT
# The real-kernel capture test: vm_capture runs inside a QEMU VM with Debian's kernel and vivid.
# The program must be static (a bare busybox initramfs has no libc); sanitizers cannot be.
if(RIGCAL_SANITIZE OR RIGCAL_FUZZ OR NOT RIGCAL_CAPTURE_V4L2 OR NOT CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64")
  return()
endif()
# The record loop is rigcal record's own (apps/rigcal/record_loop.c), so the VM runs that code.
add_executable(vm_capture vm_capture.c ${PROJECT_SOURCE_DIR}/apps/rigcal/record_loop.c)
rigcal_target_defaults(vm_capture)
# The archives themselves, not the targets: rigcal's shared NLopt dependency would come along
# and cannot be linked statically. The capture code needs only rigcal's C objects (status,
# image), which the linker alone pulls from the archive.
target_include_directories(vm_capture PRIVATE ${PROJECT_SOURCE_DIR}/apps/rigcal
                                              $<TARGET_PROPERTY:rigcal_capture,INCLUDE_DIRECTORIES>
                                              $<TARGET_PROPERTY:rigcal,INTERFACE_INCLUDE_DIRECTORIES>)
target_link_libraries(vm_capture PRIVATE $<TARGET_FILE:rigcal_capture> $<TARGET_FILE:rigcal>)
add_dependencies(vm_capture rigcal_capture rigcal)
target_link_options(vm_capture PRIVATE -static)
# The rig file the daemon test starts from is saved by the library, whose rig derivation is C++
# (Eigen only): libstdc++ links statically too.
set_target_properties(vm_capture PROPERTIES LINKER_LANGUAGE CXX)
# The daemon test runs the rigcal program itself inside the VM: the script packs it with its
# shared libraries.
if(TARGET rigcal_cli)
  add_dependencies(vm_capture rigcal_cli)
  set(vm_daemon $<TARGET_FILE:rigcal_cli>)
else()
  set(vm_daemon)
endif()
add_test(NAME vm_capture
         COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/run-vm-tests.sh $<TARGET_FILE:vm_capture>
                 ${CMAKE_CURRENT_BINARY_DIR}/cache vivid ${vm_daemon})
set_tests_properties(vm_capture PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 900 LABELS "vm"
                                            RESOURCE_LOCK vm)

# libcamera's vimc pipeline on the vimc module: runs in a chroot of this machine's root, so the
# program is linked as usual.
if(RIGCAL_CAPTURE_LIBCAMERA)
  add_executable(vm_libcamera vm_libcamera.c)
  rigcal_target_defaults(vm_libcamera)
  target_link_libraries(vm_libcamera PRIVATE rigcal_capture)
  add_test(NAME vm_libcamera
           COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/run-vm-tests.sh $<TARGET_FILE:vm_libcamera>
                   ${CMAKE_CURRENT_BINARY_DIR}/cache libcamera)
  set_tests_properties(vm_libcamera PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 900 LABELS "vm"
                                               RESOURCE_LOCK vm)
endif()
