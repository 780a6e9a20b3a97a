#!/usr/bin/env bash
# The README's first command: install dependencies, build the pwmerge command (only what it
# runs; the test command builds everything), synthesise the small example bank, merge it with
# WA into a checkpoint and verify the result. Output goes to example-out/.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
"$root/scripts/install-deps.sh"
PWMERGE_TARGETS=pwmerge "$root/scripts/build.sh"
exec "$root/examples/merge_wa.sh" "$root/example-out"
