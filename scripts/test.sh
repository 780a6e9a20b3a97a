#!/usr/bin/env bash
# The README's test command: install dependencies, build, run the whole CTest suite; then build
# it once more with AddressSanitizer and UndefinedBehaviorSanitizer (build-sanitize/, -O1, no
# benchmarks) and run the suite again there, fuzz corpus replays included.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
"$root/scripts/install-deps.sh"
"$root/scripts/build.sh"
ctest --test-dir "$root/build" --output-on-failure -j"$(nproc)"

cmake -S "$root" -B "$root/build-sanitize" -DCMAKE_BUILD_TYPE=RelWithDebInfo "-DCMAKE_CXX_FLAGS_RELWITHDEBINFO=-O1 -g1" \
      -DPWMERGE_SANITIZE=ON -DPWMERGE_BENCH=OFF
cmake --build "$root/build-sanitize" -j"$(nproc)"
# OpenBLAS at one thread from the start: pwmerge pins it so itself before its first product (the
# Release run above tests that outputs do not depend on it), and otherwise OpenBLAS's idle pool
# spins beside every instrumented process, on CI's two cores.
OPENBLAS_NUM_THREADS=1 \
ASAN_OPTIONS=detect_leaks=1:abort_on_error=1:strict_string_checks=1 \
UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
  ctest --test-dir "$root/build-sanitize" --output-on-failure -j"$(nproc)"
