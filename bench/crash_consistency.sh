#!/usr/bin/env bash
# Crash consistency of `pwmerge static`: SIGKILLs a plain merge and a lambda sweep at random
# points (N each, default 50) and checks after every kill that the destination is either absent
# or complete and verified, and that the next run to that destination removes the stale stage
# the killed run left. Not part of CTest (it takes a minute or two).
# Usage: bench/crash_consistency.sh [N] [WORK_DIR]   (needs a built tree: scripts/build.sh)
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
pwmerge="$root/build/cli/pwmerge"
n=${1:-50}
work=${2:-$(mktemp -d)}
mkdir -p "$work"
"$pwmerge" synth --experts 3 --seed 2 --out "$work/bank" --force >/dev/null
base="$work/bank/base" experts="$work/bank/experts"
declare -A outcome=()
for kind in merge sweep; do
  args=(static --base "$base" --experts-dir "$experts")
  [[ $kind == sweep ]] && args+=(--lambda 0.1:1.0:0.1)
  # How long an uninterrupted run takes, to spread the kills over it.
  start=$(date +%s%N)
  "$pwmerge" "${args[@]}" --out "$work/timing-$kind" >/dev/null 2>&1
  total_ms=$(( ($(date +%s%N) - start) / 1000000 ))
  rm -rf "$work/timing-$kind"
  for ((i = 0; i < n; i++)); do
    out="$work/out-$kind"
    rm -rf "$out"
    delay_ms=$(( RANDOM % (total_ms + 20) ))
    "$pwmerge" "${args[@]}" --out "$out" >/dev/null 2>&1 &
    pid=$!
    sleep "$(awk -v ms="$delay_ms" 'BEGIN { printf "%.3f", ms / 1000 }')"
    kill -KILL "$pid" 2>/dev/null || true
    wait "$pid" 2>/dev/null || true
    if [[ -e $out ]]; then
      if [[ $kind == sweep ]]; then
        for v in "$out"/lambda-*; do "$pwmerge" verify --base "$base" "$v" >/dev/null; done
      else
        "$pwmerge" verify --base "$base" "$out" >/dev/null
      fi
      outcome[$kind-complete]=$(( ${outcome[$kind-complete]:-0} + 1 ))
    else
      outcome[$kind-absent]=$(( ${outcome[$kind-absent]:-0} + 1 ))
    fi
    stale=$(find "$work" -maxdepth 1 -name ".out-$kind.pwmerge-*" | wc -l)
    outcome[$kind-stale-left]=$(( ${outcome[$kind-stale-left]:-0} + (stale > 0 ? 1 : 0) ))
    # The next run cleans what the killed one left.
    "$pwmerge" "${args[@]}" --out "$out" --force >/dev/null 2>&1
    if [[ -n $(find "$work" -maxdepth 1 -name ".out-$kind.pwmerge-*") ]]; then
      echo "FAIL: a stale stage survived the next run to $out" >&2
      exit 1
    fi
  done
done
for key in "${!outcome[@]}"; do echo "$key: ${outcome[$key]}"; done | sort
echo "ok: every killed run left its destination absent or complete and verified; every stale stage was cleaned"
