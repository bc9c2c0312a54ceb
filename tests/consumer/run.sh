#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Installs the build tree at $1 into a fresh prefix, then builds and runs the consumer against it
# twice: through the CMake package and through pkg-config.
set -euo pipefail
build=$1
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cmake --install "$build" --prefix "$work/prefix" >/dev/null
for f in include/rigcal/rigcal.h include/rigcal/camera.h; do
    [ -f "$work/prefix/$f" ] || { echo "missing $f in the install" >&2; exit 1; }
done
libdir=$(ls -d "$work"/prefix/lib*/ | head -n 1)
[ -f "$libdir/cmake/rigcal/rigcalConfig.cmake" ] && [ -f "$libdir/cmake/rigcal/rigcalConfigVersion.cmake" ] \
    || { echo "missing CMake package files" >&2; exit 1; }
cmake -S "$here" -B "$work/cmake" -DCMAKE_PREFIX_PATH="$work/prefix" >/dev/null
cmake --build "$work/cmake" >/dev/null
"$work/cmake/consumer"
export PKG_CONFIG_PATH="$libdir/pkgconfig"
${CC:-cc} -o "$work/pc-consumer" "$here/consumer.c" $(pkg-config --cflags --libs rigcal)
"$work/pc-consumer"
echo "consumer: CMake package and pkg-config both work"
