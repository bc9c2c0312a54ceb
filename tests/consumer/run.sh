#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Installs the build tree at $1 into a fresh sysroot-like prefix (SYSROOT/usr), then builds and
# runs the consumer against it twice: through the CMake package and through pkg-config.
# A cross-built tree (configured with a toolchain file) is consumed the way firmware would be:
# the consumer is configured with the same toolchain file, linked by the target's compiler, and
# run under the tree's emulator (RIGCAL_EMULATOR, words split at spaces; the test sets it).
set -euo pipefail
build=$(cd "$1" && pwd)
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cache() { sed -n "s/^$1:[A-Z]*=//p" "$build/CMakeCache.txt"; }
prefix=$work/sysroot/usr
cmake --install "$build" --prefix "$prefix" >/dev/null
for f in include/rigcal/rigcal.h include/rigcal/camera.h; do
    [ -f "$prefix/$f" ] || { echo "missing $f in the install" >&2; exit 1; }
done
libdir=$prefix/$(cache CMAKE_INSTALL_LIBDIR)
[ -f "$libdir/cmake/rigcal/rigcalConfig.cmake" ] && [ -f "$libdir/cmake/rigcal/rigcalConfigVersion.cmake" ] \
    || { echo "missing CMake package files in $libdir/cmake/rigcal" >&2; exit 1; }
[ -f "$libdir/pkgconfig/rigcal.pc" ] || { echo "missing $libdir/pkgconfig/rigcal.pc" >&2; exit 1; }

toolchain=$(cache CMAKE_TOOLCHAIN_FILE)
cc=${CC:-cc}
read -r -a emulator <<<"${RIGCAL_EMULATOR:-}"
if [ -n "$toolchain" ]; then
    # The target's compiler as CMake settled on it, and its own pkg-config search path (the
    # toolchain file's PKG_CONFIG_LIBDIR) with the sysroot's in front.
    cc=$(sed -n 's/^set(CMAKE_C_COMPILER "\(.*\)")$/\1/p' "$build"/CMakeFiles/*/CMakeCCompiler.cmake | head -n 1)
    triple=$("$cc" -dumpmachine)
    export PKG_CONFIG_LIBDIR=/usr/lib/$triple/pkgconfig:/usr/share/pkgconfig
    [ ${#emulator[@]} -gt 0 ] || { echo "a cross-built tree needs RIGCAL_EMULATOR" >&2; exit 1; }
fi
cmake -S "$here" -B "$work/cmake" -G Ninja -DCMAKE_PREFIX_PATH="$prefix" \
    ${toolchain:+-DCMAKE_TOOLCHAIN_FILE="$toolchain"} >"$work/configure.log" 2>&1 \
    || { cat "$work/configure.log" >&2; exit 1; }
cmake --build "$work/cmake" >/dev/null
"${emulator[@]}" "$work/cmake/consumer"
export PKG_CONFIG_PATH="$libdir/pkgconfig"
# shellcheck disable=SC2046 # pkg-config's flags are words
"$cc" -o "$work/pc-consumer" "$here/consumer.c" $(pkg-config --cflags --libs rigcal)
"${emulator[@]}" "$work/pc-consumer"
if [ -n "$toolchain" ]; then
    machine=$(readelf -h "$work/pc-consumer" | sed -n 's/^ *Machine: *//p')
    echo "consumer: built for $triple ($machine), run under ${emulator[0]}"
fi
echo "consumer: CMake package and pkg-config both work"
