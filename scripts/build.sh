#!/usr/bin/env bash
# Configures and builds pwmerge (Release) into build/: everything, or only the targets named in
# PWMERGE_TARGETS (space-separated; the quickstart builds just the `pwmerge` command).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
targets=()
for t in ${PWMERGE_TARGETS:-}; do targets+=(--target "$t"); done
cmake -S "$root" -B "$root/build" -DCMAKE_BUILD_TYPE=Release "$@"
cmake --build "$root/build" -j"$(nproc)" "${targets[@]}"
