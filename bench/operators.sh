#!/usr/bin/env bash
# Every nonlinear static merge method of the registry (`pwmerge methods --json`) on the full-size
# GR00T-N1.5-named bank (18 rank-8 experts, all-linear layout), each compiled to an adapter (no
# fold and no checkpoint write, so the merge itself is timed) and TIES also to a checkpoint.
# Methods without a default density get 0.2 (ties' default); nuslerp, which takes two experts,
# merges the first two. Prints a markdown table of wall time, CPU time and peak RSS.
#
# With BEFORE=path/to/an/older/pwmerge, also compiles every method the older binary offers to
# a checkpoint with both binaries and compares the outputs byte for byte (pwmerge.json's
# tool.commit line aside): the check that a refactoring left existing methods' bytes alone.
#
#   bench/operators.sh [WORK_DIR]      (default /tmp/pwmerge-operators; needs about 10 GB free with BEFORE)
#
# Environment: PWMERGE=path/to/pwmerge (default build/cli/pwmerge), THREADS=N (default all), KEEP=1.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
work="${1:-/tmp/pwmerge-operators}"
pwmerge="${PWMERGE:-$here/../build/cli/pwmerge}"
threads="${THREADS:-0}"

# shellcheck source=measure.sh
source "$here/measure.sh"
prepare_work "$([[ -n "${BEFORE:-}" ]] && echo 10240 || echo 3072)"

measure "synth (18 experts, full size)" "$pwmerge" synth --profile gr00t-n1.5 --experts 18 --layout all-linear --rank 8 \
  --base-dtype bf16 --out "$work/bank"
experts=(--experts-dir "$work/bank/experts")
two_experts=(--expert "$work/bank/experts/expert-00" --expert "$work/bank/experts/expert-01")

# name and extra flags of each nonlinear static method, from the registry
mapfile -t methods < <("$pwmerge" methods --json | python3 -c '
import json, sys
for m in json.load(sys.stdin)["methods"]:
    if m["command"] != "static" or m["linear"] or m["needs_calibration"]:
        continue
    extra = [p["flag"] + " 0.2" for p in m["parameters"] if p["default"] is None and p["name"] != "weights"]
    print(m["name"], *extra)')

for line in "${methods[@]}"; do
  read -r method extra <<<"$line"
  bank=("${experts[@]}")
  [[ "$method" == nuslerp ]] && bank=("${two_experts[@]}")
  # shellcheck disable=SC2086
  measure "static --method $method${extra:+ $extra} -> adapter" "$pwmerge" static --method "$method" $extra "${bank[@]}" \
    --format adapter --out "$work/$method" --threads "$threads" --json
  rm -rf "$work/$method"
done
measure "static --method ties -> checkpoint" "$pwmerge" static --method ties --base "$work/bank/base" "${experts[@]}" \
  --out "$work/ties-checkpoint" --threads "$threads" --json
rm -rf "$work/ties-checkpoint"

if [[ -n "${BEFORE:-}" ]]; then
  for method in $("$BEFORE" methods --json | python3 -c '
import json, sys
print(" ".join(m["name"] for m in json.load(sys.stdin)["methods"] if m["command"] == "static" and not m["needs_calibration"]))'); do
    for binary in before after; do
      exe="$pwmerge"; [[ $binary == before ]] && exe="$BEFORE"
      "$exe" static --method "$method" --base "$work/bank/base" "${experts[@]}" --out "$work/$method-$binary" --threads "$threads" >/dev/null 2>&1
    done
    if diff -r -q -x pwmerge.json "$work/$method-before" "$work/$method-after" >/dev/null &&
       diff <(grep -v '"commit"' "$work/$method-before/pwmerge.json") <(grep -v '"commit"' "$work/$method-after/pwmerge.json") >/dev/null; then
      rows+=("| $method checkpoint, before vs after | identical | | |")
    else
      rows+=("| $method checkpoint, before vs after | **differs** | | |")
    fi
    rm -rf "$work/$method-before" "$work/$method-after"
  done
fi

echo "pwmerge operator benchmark: $(nproc) CPUs, $(lscpu | sed -n 's/^Model name: *//p'), $(free -g | awk '/^Mem:/ {print $2}') GiB RAM"
echo
echo "| step | wall (s) | CPU user+sys (s) | max RSS (MB) |"
echo "|---|---:|---:|---:|"
printf '%s\n' "${rows[@]}"
