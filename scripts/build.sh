#!/usr/bin/env bash
# Configures and builds pwmerge (Release) into build/: everything, or only the targets named in
# PWMERGE_TARGETS (space-separated; the quickstart builds just the `pwmerge` command).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
targets=()
for t in ${PWMERGE_TARGETS:-}; do targets+=(--target "$t"); done
# The Python module is built for Debian's interpreter, whose python3-numpy and python3-pytest the
# tests use (another on PATH, such as pyenv's, may lack them); -DPython3_EXECUTABLE=... overrides.
python=()
[[ -x /usr/bin/python3 && " $* " != *" -DPython3_EXECUTABLE="* ]] && python=(-DPython3_EXECUTABLE=/usr/bin/python3)
cmake -S "$root" -B "$root/build" -DCMAKE_BUILD_TYPE=Release "${python[@]}" "$@"
cmake --build "$root/build" -j"$(nproc)" "${targets[@]}"
