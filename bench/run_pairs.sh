#!/usr/bin/env bash
# Two builds of pwmerge timed against each other on one bank, run by run in alternation, next
# to the copy floors they are judged by: `cp -r base` + sync (one checkpoint's worth of writing),
# ten of them (a 10-value sweep's worth) and the experts' weights copied into one file + sync (an
# adapter's worth). On a machine whose page-cache costs drift from
# minute to minute (a VM returning freed memory to its host), alternating is what makes two
# builds comparable; `sync` and a 5 s pause come before every run. Prints markdown rows
# "| run | wall s | user s | sys s | max RSS KB |".
#
#   BEFORE=old/pwmerge bench/run_pairs.sh BANK [WORK_DIR]
#
# BANK is a `pwmerge synth --profile gr00t-n1.5 --experts 18 --layout all-linear --rank 8
# --base-dtype bf16` folder (base/ and experts/). Environment: BEFORE (required), AFTER (default
# build/cli/pwmerge), ROUNDS (default 2), THREADS (default 0), SWEEP=0 skips the two sweeps,
# KEEP=1 keeps WORK_DIR. Needs about 25 GB free for the ten copies.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
bank="${1:?usage: BEFORE=old/pwmerge $0 BANK [WORK_DIR]}"
work="${2:-/tmp/pwmerge-pairs}"
before="${BEFORE:?set BEFORE to the pwmerge binary to compare against}"
pwmerge="${AFTER:-$here/../build/cli/pwmerge}"
threads="${THREADS:-0}"
[[ -d "$bank/base" && -d "$bank/experts" ]] || { echo "$0: $bank has no base/ and experts/" >&2; exit 2; }
[[ -x "$before" ]] || { echo "$0: no pwmerge binary at $before" >&2; exit 2; }
# shellcheck source=measure.sh
source "$here/measure.sh"
prepare_work 25000  # ten checkpoints of the base at once

run() {
  local name="$1"; shift
  sync; sleep 5
  if ! /usr/bin/time -f "| $name | %e | %U | %S | %M |" -o "$work/time" "$@" >/dev/null 2>"$work/err"; then
    echo "$0: '$name' failed:" >&2; cat "$work/err" >&2; exit 1
  fi
  cat "$work/time"
  rm -rf "$work/out" "$work"/copy*
}
both() {  # both NAME ARGS...: the same pwmerge command with each build
  local name="$1"; shift
  run "before: $name" "$before" "$@" --out "$work/out" --threads "$threads"
  run "after: $name" "$pwmerge" "$@" --out "$work/out" --threads "$threads"
}

echo "| run | wall (s) | user (s) | sys (s) | max RSS (KB) |"
echo "|---|---:|---:|---:|---:|"
for ((round = 1; round <= ${ROUNDS:-2}; round++)); do
  run "copy floor: cp -r base + sync" bash -c 'cp -r "$0/base" "$1/copy" && sync "$1"/copy/*.safetensors' "$bank" "$work"
  both "wa -> checkpoint" static --method wa --base "$bank/base" --experts-dir "$bank/experts"
  both "ties -> checkpoint" static --method ties --base "$bank/base" --experts-dir "$bank/experts"
  both "tsv -> checkpoint" static --method tsv --base "$bank/base" --experts-dir "$bank/experts"
  # An adapter's floor: the experts' weight files read and written once as one file, synced
  # (a WA adapter is their factors side by side: as many bytes, in fp32 as the experts store).
  run "adapter floor: cat the experts' weights + sync" bash -c 'cat "$0"/experts/*/adapter_model.safetensors > "$1/copy.bin" && sync "$1/copy.bin"' "$bank" "$work"
  both "wa -> adapter" static --method wa --format adapter --experts-dir "$bank/experts"
done
if [[ "${SWEEP:-1}" != 0 ]]; then
  run "copy floor x10: 10 x cp -r base, then sync" bash -c 'for i in 0 1 2 3 4 5 6 7 8 9; do cp -r "$0/base" "$1/copy$i"; done; sync' "$bank" "$work"
  both "ties --lambda 0.1:1.0:0.1 (10 checkpoints)" static --method ties --lambda 0.1:1.0:0.1 --base "$bank/base" --experts-dir "$bank/experts"
fi
