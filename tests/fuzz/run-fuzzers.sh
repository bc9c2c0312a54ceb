#!/usr/bin/env bash
# SPDX-License-Identifier: MIT
# Configures and builds the clang fuzz build (build-fuzz/) and runs the fuzz ctest entries.
# Usage: tests/fuzz/run-fuzzers.sh [SECONDS_EACH [CTEST_REGEX]]   e.g. run-fuzzers.sh 300 'png|jpeg'
set -euo pipefail
seconds=${1:-60}
regex=${2:-.}
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)
build="$root/build-fuzz"
CC=clang CXX=clang++ cmake -S "$root" -B "$build" -G Ninja -DRIGCAL_FUZZ=ON \
    -DRIGCAL_BUILD_TESTS=ON -DRIGCAL_FUZZ_SECONDS="$seconds" >/dev/null
mapfile -t fuzzers < <(cd "$build" && ctest -N -L fuzz | sed -n 's/.*Test *#[0-9]*: \(fuzz_[a-z0-9_]*\)$/\1/p' |
    grep -v '_corpus$' | grep -E -- "$regex" || true)
[ ${#fuzzers[@]} -gt 0 ] || { echo "run-fuzzers: no fuzzer matches '$regex'" >&2; exit 1; }
ninja -C "$build" "${fuzzers[@]}"
status=0
(cd "$build" && ctest -L fuzz -R "$regex" --output-on-failure) || status=$?
if compgen -G "$build/tests/fuzz/artifacts/*" >/dev/null; then
    echo "run-fuzzers: findings in $build/tests/fuzz/artifacts/ (keep each as a regression input):"
    ls -l "$build/tests/fuzz/artifacts/"
fi
exit $status
