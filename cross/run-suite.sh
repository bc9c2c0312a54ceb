#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Configure, build and test one cross target (aarch64 or armhf) through its presets: the suite
# runs under qemu-user by the toolchain file's CMAKE_CROSSCOMPILING_EMULATOR, then the footprint
# report of the tree, beside the native tree build/default when that is built (as in CI).
# Needs `bash .ci/setup --cross` first; extra arguments go to ctest. Prints wall-clock and CPU
# time of each stage (on a shared machine the wall clock says little).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
target=${1:-}
case $target in
    aarch64 | armhf) shift ;;
    *) echo "usage: $0 aarch64|armhf [ctest argument...]" >&2; exit 2 ;;
esac
# cpu_now: CPU seconds (user + system) of this script's finished children so far. `times` runs
# in this shell (a pipe or $(...) would ask a subshell, which has no children).
times_file=$(mktemp)
trap 'rm -f "$times_file"' EXIT
cpu() {
    times >"$times_file"
    cpu_now=$(awk 'NR == 2 { split($0, t, /[ms ]+/); printf "%.0f", t[1] * 60 + t[2] + t[3] * 60 + t[4] }' "$times_file")
}
stage() {
    local name=$1 start=$SECONDS cpu0
    cpu
    cpu0=$cpu_now
    shift
    "$@"
    cpu
    echo "run-suite: $target $name: $((SECONDS - start)) s wall, $((cpu_now - cpu0)) s CPU"
}
stage configure cmake --preset "$target"
stage build cmake --build --preset "$target"
stage test ctest --preset "$target" "$@"
trees=("build/$target")
[ -f build/default/CMakeCache.txt ] && [ -x build/default/apps/rigcal ] && trees=(build/default "${trees[@]}")
stage footprint cross/footprint.sh "${trees[@]}"
