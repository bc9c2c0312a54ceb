#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Footprint report for configured and built trees (native or cross): stripped size of the core
# library and of the rigcal program, the shared libraries each needs, the peak heap of detecting
# one frame and of a 25-view calibration, the detection time per frame, and the budget checks.
#
#   cross/footprint.sh BUILD_DIR...
#       Report every tree. Exit 1 when a budget is exceeded:
#       - an aarch64 core library (stripped shared librigcal, NLopt excluded since it is a library
#         of its own) over RIGCAL_CORE_BUDGET bytes, default 1 MiB. A static tree gets a shared
#         twin of the core built in BUILD_DIR/footprint.
#       - on any tree, the peak heap of `rigcal detect` of one 1280x960 frame over
#         RIGCAL_DETECT_HEAP_BUDGET, or of `rigcal calibrate` from 25 such views over
#         RIGCAL_CALIB_HEAP_BUDGET (defaults below). The views are rendered once per tree by its
#         own rigcal into BUILD_DIR/footprint/views (the renderer gives the same bytes anywhere).
#       The detection time per frame is bench_detect's timing set for 1280x960 (thread CPU time;
#       under qemu-user that is the emulation's, so the figure is overhead, not a target).
#   cross/footprint.sh --heap BUILD_DIR LABEL -- COMMAND [ARG...]
#       Run one program of that tree with cross/heappeak.c preloaded (under the tree's qemu-user
#       when it is a cross build) and report its peak heap as LABEL. Exits with the program's
#       status.
set -euo pipefail
here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
budget=${RIGCAL_CORE_BUDGET:-1048576}
# Heap budgets from measurement (RelWithDebInfo, Dec 2026; whole process, so the C++ runtime's
# and, natively, libcamera's start-up allocations count): detecting one frame peaked at 3.27 MB
# on x86-64 and 2.96 MB on aarch64, of which the frame itself is 1.23 MB, the rest the PGM
# reader's and the detector's workspace; calibration holds its 25 frames (30.7 MB) and peaked at
# 32.7 MB (x86-64) and 32.4 MB (aarch64). The budgets leave about a quarter of headroom: a
# regression that keeps a second frame per view, or doubles the detector's workspace, fails.
detect_heap_budget=${RIGCAL_DETECT_HEAP_BUDGET:-4194304}  # 4 MiB
calib_heap_budget=${RIGCAL_CALIB_HEAP_BUDGET:-41943040}   # 40 MiB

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
    local so size
    # The shared core of the targets (a twin when the tree is static); a native static tree's is
    # of no interest to firmware and not worth a second build of the library.
    if [ ${#emulator[@]} -gt 0 ] || compgen -G "$build/lib/librigcal.so.*.*" >/dev/null; then
        so=$(core_shared)
        size=$(stripped_size "$so" --strip-all)
        case $triple in
            aarch64-*) budget_line "core $(basename "$so") stripped" "$size" "$budget" ;;
            *) printf '  %-34s %10s bytes  (budget applies to aarch64 only)\n' \
                   "core $(basename "$so") stripped" "$size" ;;
        esac
        printf '  %-34s %s\n' "  needs" "$(needed "$so")"
    fi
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
    heap_report "$1"
    timing_report
}

# Runs "${@:3}" with the heap meter preloaded (under the tree's emulator), prints its peak as
# label $2 and returns the program's status. With quiet=1 the program's output goes to a log.
heap() {
    load_tree "$1"
    local label=$2
    mkdir -p "$build/footprint"
    local meter=$build/footprint/libheappeak.so out=$build/footprint/heap-$label.txt
    local log=/dev/stdout
    [ "${quiet:-0}" = 1 ] && log=$build/footprint/heap-$label.log
    if [ ! -f "$meter" ] || [ "$here/heappeak.c" -nt "$meter" ]; then
        "$cc" -std=c11 -D_GNU_SOURCE -O2 -Wall -Wextra -shared -fPIC -o "$meter" "$here/heappeak.c"
    fi
    rm -f "$out"
    local status=0
    if [ ${#emulator[@]} -gt 0 ]; then
        "${emulator[@]}" -E LD_PRELOAD="$meter" -E HEAPPEAK_OUT="$out" "${@:3}" >"$log" 2>&1 || status=$?
    else
        LD_PRELOAD="$meter" HEAPPEAK_OUT="$out" "${@:3}" >"$log" 2>&1 || status=$?
    fi
    [ -s "$out" ] || die "no heap figure from $3 (statically linked, or killed?)"
    # One line per process that ran with the meter: the program and any child it started.
    sed "s/^heappeak: /heap $label on $triple: /" "$out"
    [ "$status" -eq 0 ] || echo "footprint: $3 exited with status $status${quiet:+ (see $log)}" >&2
    return "$status"
}

# The largest peak the meter saw in the last run labelled $1.
peak_of() { sed -n 's/.* peak \([0-9]*\) bytes.*/\1/p' "$build/footprint/heap-$1.txt" | sort -n | tail -n 1; }

# The calibration input: 25 views of a real plate's layout (BoofCV's 8x10 grid, 25 mm pitch,
# 15 mm dots) by a 1280x960 camera with barrel distortion, tilted 0-40 degrees all round. The
# first tree reported renders them (the others reuse them: rendering is slow under emulation);
# each further tree renders the first view itself and must give the same bytes.
views_spec=grid:8x10:25:7.5
views=""
render_view() {
    "${emulator[@]}" "$build/apps/rigcal" render --target "$views_spec" --width 1280 --height 960 \
        --focal 1100 --dist -0.12,0.04,0.0005,-0.0005,0 --blur 0.8 --noise 2 --seed "$1" \
        --look "$((380 + $1 % 3 * 40)),$(($1 % 5 * 10)),$(($1 * 47 % 360)),$(($1 * 13 % 30 - 15))" \
        -o "$2" >/dev/null || die "rendering $2 failed"
}
render_views() {
    local i
    if [ -z "$views" ]; then
        views=$build/footprint/views
        mkdir -p "$views"
        for i in $(seq 1 25); do
            [ -s "$views/view$(printf %02d "$i").pgm" ] || render_view "$i" "$views/view$(printf %02d "$i").pgm"
        done
        printf '  %-34s %s\n' "views" "25 rendered here ($views)"
    else
        render_view 1 "$build/footprint/view01.pgm"
        if cmp -s "$build/footprint/view01.pgm" "$views/view01.pgm"; then
            printf '  %-34s %s\n' "views" "from $views; view01 rendered here: same bytes"
        else
            printf '  %-34s %s\n' "views" "from $views; view01 rendered here DIFFERS"
            over=1
        fi
    fi
}

# Peak heap of detecting one frame and of calibrating from the 25 views, against the budgets.
heap_report() {
    if [ ! -x "$build/apps/rigcal" ]; then
        printf '  %-34s %s\n' "heap" "not measured: no rigcal in this tree"
        return
    fi
    render_views
    local tree=$1 peak
    quiet=1 heap "$tree" detect-1-frame "$build/apps/rigcal" detect --target "$views_spec" \
        "$views/view01.pgm" || { over=1; return; }
    peak=$(peak_of detect-1-frame)
    budget_line "heap: detect one 1280x960 frame" "$peak" "$detect_heap_budget"
    quiet=1 heap "$tree" calibrate-25-views "$build/apps/rigcal" calibrate --target "$views_spec" \
        -o "$build/footprint/camera.yaml" "$views"/view*.pgm || { over=1; return; }
    peak=$(peak_of calibrate-25-views)
    budget_line "heap: calibrate from 25 views" "$peak" "$calib_heap_budget"
}

budget_line() {
    local verdict
    if [ "$2" -le "$3" ]; then verdict="within budget of $3"
    else verdict="OVER BUDGET of $3"; over=1; fi
    printf '  %-34s %10s bytes  %s\n' "$1" "$2" "$verdict"
}

# CPU seconds (user + system) `rigcal detect` takes for $1 copies of view01 (the emulator's, on a
# cross tree: what the emulated program costs the host).
detect_cpu() {
    local args=() i
    for ((i = 0; i < $1; i++)); do args+=("$views/view01.pgm"); done
    local TIMEFORMAT='%3U %3S'
    { time "${emulator[@]}" "$build/apps/rigcal" detect --target "$views_spec" "${args[@]}" \
        >/dev/null 2>&1; } 2>"$tmp/time" || die "rigcal detect failed on $views/view01.pgm"
    awk '{ print $1 + $2 }' "$tmp/time"
}

# Detection time per 1280x960 frame (80 circles, the heap's view): the CPU time of detecting the
# frame 11 times less that of detecting it once, over 10, so the program's start (and under
# qemu-user the first translation of the code) is left out; reading a PGM is a copy. The best of
# three runs. On a cross tree this is emulation overhead, not the target's speed.
timing_report() {
    [ -x "$build/apps/rigcal" ] || return 0
    local best="" run one eleven ms
    for run in 1 2 3; do
        one=$(detect_cpu 1)
        eleven=$(detect_cpu 11)
        ms=$(awk -v a="$one" -v b="$eleven" 'BEGIN { printf "%.1f", (b - a) * 100 }')
        best=$(awk -v a="$ms" -v b="$best" 'BEGIN { print (b == "" || a < b) ? a : b }')
    done
    printf '  %-34s %10s ms CPU%s\n' "detect time per 1280x960 frame" "$best" \
        "$([ ${#emulator[@]} -gt 0 ] && echo " under ${emulator[0]} (emulation overhead)")"
    detect_ms[$triple]=$best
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
declare -A detect_ms=()
for tree in "$@"; do
    report "$tree"
done
# The emulation's cost beside the native figure when both were measured.
native=$(cc -dumpmachine)
if [ -n "${detect_ms[$native]:-}" ]; then
    for t in "${!detect_ms[@]}"; do
        [ "$t" = "$native" ] && continue
        printf '\ndetect time per 1280x960 frame: %s ms on %s under qemu-user, %s ms native: %s x\n' \
            "${detect_ms[$t]}" "$t" "${detect_ms[$native]}" \
            "$(awk -v a="${detect_ms[$t]}" -v b="${detect_ms[$native]}" 'BEGIN { printf "%.1f", a / b }')"
    done
fi
[ "$over" -eq 0 ] || { echo "footprint: over budget, or a measured run or check failed" >&2; exit 1; }
