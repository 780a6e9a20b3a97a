#!/usr/bin/env bash
# End-to-end benchmark of SSR-Merge on the full-size GR00T-N1.5-named bank (18 rank-8 experts,
# all-linear, bf16 base and bf16 calibration inputs): `synth --calib T`, `calib reduce` of the
# raw file for each token count T, and `static --method ssr` from the statistics to a
# checkpoint and to an adapter. Prints a markdown table of wall time, CPU time and peak RSS.
#
#   bench/run_ssr.sh [WORK_DIR]        (default /tmp/pwmerge-ssr-bench)
#
# Environment: TOKENS="49 245" (calibration tokens per expert and module, one synth per value;
# the raw file is about 10.9 MB per token at full size), PWMERGE, THREADS (as run_e2e.sh),
# KEEP=1 keeps WORK_DIR.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
work="${1:-/tmp/pwmerge-ssr-bench}"
pwmerge="${PWMERGE:-$here/../build/cli/pwmerge}"
threads="${THREADS:-0}"
tokens="${TOKENS:-49 245}"

# shellcheck source=measure.sh
source "$here/measure.sh"
largest=0
for t in $tokens; do (( t > largest )) && largest=$t; done
prepare_work $(( 2500 + largest * 11 ))  # bank + one raw file + outputs

for t in $tokens; do
  rm -rf "$work/bank"
  measure "synth --calib $t (18 experts, full size)" "$pwmerge" synth --profile gr00t-n1.5 --experts 18 --layout all-linear \
    --rank 8 --base-dtype bf16 --calib "$t" --out "$work/bank"
  sync
  raw_bytes=$(du -sb "$work/bank/calib.safetensors" | awk '{print $1}')
  measure "calib reduce, $t tokens ($(awk -v b="$raw_bytes" 'BEGIN {printf "%.2f", b / 1e9}') GB raw)" "$pwmerge" calib reduce \
    --experts-dir "$work/bank/experts" --raw "$work/bank/calib.safetensors" --out "$work/stats-$t.safetensors" --threads "$threads" --json
done
last="${tokens##* }"
measure "static --method ssr -> checkpoint (stats of $last tokens)" "$pwmerge" static --method ssr --calib "$work/stats-$last.safetensors" \
  --base "$work/bank/base" --experts-dir "$work/bank/experts" --out "$work/ssr-checkpoint" --threads "$threads" --json
measure "verify (ssr checkpoint)" "$pwmerge" verify --base "$work/bank/base" "$work/ssr-checkpoint"
rm -rf "$work/ssr-checkpoint"
measure "static --method ssr -> adapter (stats of $last tokens)" "$pwmerge" static --method ssr --format adapter \
  --calib "$work/stats-$last.safetensors" --experts-dir "$work/bank/experts" --out "$work/ssr-adapter" --threads "$threads" --json
measure "static --method wa -> checkpoint (reference)" "$pwmerge" static --method wa --base "$work/bank/base" \
  --experts-dir "$work/bank/experts" --out "$work/wa-checkpoint" --threads "$threads" --json
rm -rf "$work/wa-checkpoint"

echo "pwmerge SSR benchmark: $(nproc) CPUs, $(lscpu | sed -n 's/^Model name: *//p'), $(free -g | awk '/^Mem:/ {print $2}') GiB RAM, load $(cut -d' ' -f1-3 /proc/loadavg)"
echo
echo "| step | wall (s) | CPU user+sys (s) | max RSS (MB) |"
echo "|---|---:|---:|---:|"
printf '%s\n' "${rows[@]}"
echo
python3 -c 'import json, sys; print("relative output error on the calibration data (ssr summary):", json.load(open(sys.argv[1]))["ssr"]["relative_output_error"])' \
  "$work/static --method ssr -> checkpoint (stats of $last tokens).out" || true
