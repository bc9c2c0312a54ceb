#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Configure, build and test one cross target (aarch64 or armhf) through its presets: the suite
# runs under qemu-user by the toolchain file's CMAKE_CROSSCOMPILING_EMULATOR, then the footprint
# report of the tree. Needs `bash .ci/setup --cross` first; extra arguments go to ctest.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
target=${1:-}
case $target in
    aarch64 | armhf) shift ;;
    *) echo "usage: $0 aarch64|armhf [ctest argument...]" >&2; exit 2 ;;
esac
start=$SECONDS
cmake --preset "$target"
cmake --build --preset "$target"
ctest --preset "$target" "$@"
echo "run-suite: $target configured, built and tested in $((SECONDS - start)) s"
cross/footprint.sh "build/$target"
