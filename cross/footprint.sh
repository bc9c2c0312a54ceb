#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Footprint report for configured and built trees (native or cross): stripped size of the core
# library and of the rigcal program, the shared libraries each needs, and the budget check.
#
#   cross/footprint.sh BUILD_DIR...
#       Report every tree; exit 1 when an aarch64 core library is over budget (stripped shared
#       librigcal, NLopt excluded since it is a library of its own): RIGCAL_CORE_BUDGET bytes,
#       default 1 MiB. A static tree gets a shared twin of the core built in BUILD_DIR/footprint.
#   cross/footprint.sh --heap BUILD_DIR LABEL -- COMMAND [ARG...]
#       Run one program of that tree with cross/heappeak.c preloaded (under the tree's qemu-user
#       when it is a cross build) and report its peak heap as LABEL. Exits with the program's
#       status.
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
budget=${RIGCAL_CORE_BUDGET:-1048576}

die() { echo "footprint: $*" >&2; exit 2; }
cache() { sed -n "s/^$1:[A-Z]*=//p" "$build/CMakeCache.txt"; }
needed() { "$readelf" -d "$1" | sed -n 's/.*(NEEDED).*\[\(.*\)\]/\1/p' | tr '\n' ' '; }
stripped_size() { "$strip" "$2" -o "$tmp/stripped" "$1" && stat -c %s "$tmp/stripped"; }

# Sets build, cc, triple, strip, readelf and emulator (empty for a native tree) for tree $1.
load_tree() {
    build=$(cd "$1" 2>/dev/null && pwd) || die "no build tree $1"
    [ -f "$build/CMakeCache.txt" ] || die "$1 is not a configured CMake build tree"
    # A toolchain file's compiler is no cache entry; the compiler CMake settled on is recorded here.
    cc=$(sed -n 's/^set(CMAKE_C_COMPILER "\(.*\)")$/\1/p' "$build"/CMakeFiles/*/CMakeCCompiler.cmake | head -n 1)
    strip=$(cache CMAKE_STRIP)
    readelf=$(cache CMAKE_READELF)
    [ -x "$cc" ] && [ -x "$strip" ] && [ -x "$readelf" ] || die "$1: compiler, strip or readelf missing"
    triple=$("$cc" -dumpmachine)
    emulator=()
    if [ "$triple" != "$(cc -dumpmachine)" ]; then
        case $triple in
            aarch64-*) emulator=(qemu-aarch64) ;;
            arm*) emulator=(qemu-arm) ;;
            *) die "$1: no qemu-user known for $triple" ;;
        esac
        emulator+=(-L /) # as the toolchain files: multiarch ld.so + libc
    fi
}

# The core as a stripped shared object: the tree's own when it is a shared build, else a twin
# configured from the same sources, toolchain and build type with BUILD_SHARED_LIBS=ON.
core_shared() {
    local so
    so=$(find "$build/lib" -maxdepth 1 -name 'librigcal.so.*.*' 2>/dev/null | head -n 1)
    if [ -z "$so" ]; then
        local twin=$build/footprint/shared toolchain
        toolchain=$(cache CMAKE_TOOLCHAIN_FILE)
        cmake -S "$(cache CMAKE_HOME_DIRECTORY)" -B "$twin" -G Ninja -DBUILD_SHARED_LIBS=ON \
            -DCMAKE_BUILD_TYPE="$(cache CMAKE_BUILD_TYPE)" ${toolchain:+-DCMAKE_TOOLCHAIN_FILE="$toolchain"} \
            -DRIGCAL_BUILD_TESTS=OFF -DRIGCAL_BUILD_APPS=OFF >"$build/footprint/configure.log" 2>&1 \
            || die "configuring the shared twin failed: see $build/footprint/configure.log"
        cmake --build "$twin" --target rigcal >"$build/footprint/build.log" 2>&1 \
            || die "building the shared twin failed: see $build/footprint/build.log"
        so=$(find "$twin/lib" -maxdepth 1 -name 'librigcal.so.*.*' | head -n 1)
    fi
    echo "$so"
}

report() {
    load_tree "$1"
    mkdir -p "$build/footprint"
    printf '\nfootprint of %s (%s, %s)\n' "$1" "$triple" "$(cache CMAKE_BUILD_TYPE)"
    local so size verdict=""
    so=$(core_shared)
    size=$(stripped_size "$so" --strip-all)
    case $triple in
        aarch64-*)
            if [ "$size" -le "$budget" ]; then verdict="within budget of $budget"
            else verdict="OVER BUDGET of $budget"; over=1; fi ;;
        *) verdict="budget applies to aarch64 only" ;;
    esac
    printf '  %-34s %10s bytes  %s\n' "core $(basename "$so") stripped" "$size" "$verdict"
    printf '  %-34s %s\n' "  needs" "$(needed "$so")"
    if [ -f "$build/lib/librigcal.a" ]; then
        printf '  %-34s %10s bytes\n' "core librigcal.a debug-stripped" \
            "$(stripped_size "$build/lib/librigcal.a" --strip-debug)"
    fi
    if [ -f "$build/apps/rigcal" ]; then
        printf '  %-34s %10s bytes\n' "rigcal stripped" "$(stripped_size "$build/apps/rigcal" --strip-all)"
        printf '  %-34s %s\n' "  needs" "$(needed "$build/apps/rigcal")"
    else
        printf '  %-34s %s\n' "rigcal" "not built in this tree"
    fi
}

heap() {
    load_tree "$1"
    local label=$2
    mkdir -p "$build/footprint"
    local meter=$build/footprint/libheappeak.so out=$build/footprint/heap-$label.txt
    if [ ! -f "$meter" ] || [ "$here/heappeak.c" -nt "$meter" ]; then
        "$cc" -std=c11 -D_GNU_SOURCE -O2 -Wall -Wextra -shared -fPIC -o "$meter" "$here/heappeak.c"
    fi
    rm -f "$out"
    local status=0
    if [ ${#emulator[@]} -gt 0 ]; then
        "${emulator[@]}" -E LD_PRELOAD="$meter" -E HEAPPEAK_OUT="$out" "${@:3}" || status=$?
    else
        LD_PRELOAD="$meter" HEAPPEAK_OUT="$out" "${@:3}" || status=$?
    fi
    [ -s "$out" ] || die "no heap figure from $3 (statically linked, or killed?)"
    # One line per process that ran with the meter: the program and any child it started.
    sed "s/^heappeak: /heap $label on $triple: /" "$out"
    [ "$status" -eq 0 ] || echo "footprint: $3 exited with status $status" >&2
    return "$status"
}

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
if [ "${1:-}" = --heap ]; then
    [ $# -ge 5 ] && [ "$4" = -- ] || die "usage: $0 --heap BUILD_DIR LABEL -- COMMAND [ARG...]"
    heap "$2" "$3" "${@:5}"
    exit
fi
[ $# -ge 1 ] || die "usage: $0 BUILD_DIR... | --heap BUILD_DIR LABEL -- COMMAND [ARG...]"
over=0
for tree in "$@"; do
    report "$tree"
done
printf '\nheap: detection of one frame and a 25-view calibration are not measured yet; run each\n'
printf '      with: %s --heap BUILD_DIR LABEL -- PROGRAM ARGS\n' "$0"
[ "$over" -eq 0 ] || { echo "footprint: core library over budget" >&2; exit 1; }
