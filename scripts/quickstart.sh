#!/usr/bin/env bash
# The README's first command: install dependencies, build, synthesise the small example bank,
# merge it with WA into a checkpoint and verify the result. Output goes to example-out/.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
"$root/scripts/install-deps.sh"
"$root/scripts/build.sh"
exec "$root/examples/merge_wa.sh" "$root/example-out"
