# SPDX-License-Identifier: MIT
# Toolchain for 64-bit ARM Linux (Debian's gcc-aarch64-linux-gnu, :arm64 multiarch libraries);
# ctest runs the cross-built programs under qemu-aarch64. Packages: `bash .ci/setup --cross`.
set(CMAKE_SYSTEM_NAME Linux)
set(CMAKE_SYSTEM_PROCESSOR aarch64)
set(CMAKE_C_COMPILER_TARGET aarch64-linux-gnu)
set(CMAKE_CXX_COMPILER_TARGET aarch64-linux-gnu)
set(CMAKE_LIBRARY_ARCHITECTURE aarch64-linux-gnu)

find_program(C_COMPILER_FULL_PATH NAMES ${CMAKE_C_COMPILER_TARGET}-gcc)
find_program(CXX_COMPILER_FULL_PATH NAMES ${CMAKE_CXX_COMPILER_TARGET}-g++)
if(NOT C_COMPILER_FULL_PATH OR NOT CXX_COMPILER_FULL_PATH)
  message(FATAL_ERROR "No ${CMAKE_C_COMPILER_TARGET}-gcc/g++ in PATH: run `bash .ci/setup --cross`")
endif()
set(CMAKE_C_COMPILER ${C_COMPILER_FULL_PATH})
set(CMAKE_CXX_COMPILER ${CXX_COMPILER_FULL_PATH})

# qemu runs the target's ld.so and libc from multiarch (libc6:arm64), a matched pair; with
# -L /usr/aarch64-linux-gnu it would pair the cross toolchain's ld.so with the multiarch
# libc, and fork() then hangs or crashes in the child.
find_program(QEMU_AARCH64 qemu-aarch64)
if(QEMU_AARCH64)
  set(CMAKE_CROSSCOMPILING_EMULATOR ${QEMU_AARCH64} -L /)
else()
  message(WARNING "No qemu-aarch64 in PATH: the tests cannot run on this host")
endif()

# Debian multiarch: target libraries live in /usr/lib/aarch64-linux-gnu, so the root is / and
# CMAKE_LIBRARY_ARCHITECTURE picks the triplet directory; host programs, target everything else.
set(CMAKE_FIND_ROOT_PATH /)
set(CMAKE_FIND_ROOT_PATH_MODE_PROGRAM NEVER)
set(CMAKE_FIND_ROOT_PATH_MODE_LIBRARY ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_INCLUDE ONLY)
set(CMAKE_FIND_ROOT_PATH_MODE_PACKAGE ONLY)
set(ENV{PKG_CONFIG_LIBDIR} /usr/lib/aarch64-linux-gnu/pkgconfig:/usr/share/pkgconfig)
