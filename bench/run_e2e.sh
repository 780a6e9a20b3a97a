#!/usr/bin/env bash
# End-to-end benchmark of pwmerge on the full-size GR00T-N1.5-named bank (18 rank-8 experts,
# all-linear layout, bf16 base): synthesis, `static --method wa` to a checkpoint and to an
# adapter, `verify`, `route` over 40 episodes and one routed policy compiled both ways, TIES / TSV / ISO-CTS / ISO-C in Core Space, a 10-value lambda sweep, WA and TIES with a warm --hash-cache (and,
# with WEIGHT=1, weight-space WA and TIES), and a plain copy of the base as the floor the
# checkpoint compile is measured against. Prints a markdown table of wall time, CPU time (user+sys) and peak RSS.
#
#   bench/run_e2e.sh [WORK_DIR]        (default /tmp/pwmerge-bench; needs about 4 GB free)
#
# Environment: PWMERGE=path/to/pwmerge (default: build/cli/pwmerge next to this script's
# repository), THREADS=N (passed as --threads; default: all cores), KEEP=1 keeps WORK_DIR.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
work="${1:-/tmp/pwmerge-bench}"
pwmerge="${PWMERGE:-$here/../build/cli/pwmerge}"
threads="${THREADS:-0}"

# shellcheck source=measure.sh
source "$here/measure.sh"
prepare_work 4096

measure "synth (18 experts, full size, 40 contexts)" "$pwmerge" synth --profile gr00t-n1.5 --experts 18 --layout all-linear --rank 8 \
  --base-dtype bf16 --contexts 40 --out "$work/bank"
sync
base_bytes=$(du -sb "$work/bank/base" | awk '{print $1}')
expert_bytes=$(du -sb "$work/bank/experts/expert-00/adapter_model.safetensors" | awk '{print $1}')

measure "copy floor: cp -r base + fsync" bash -c 'cp -r "$0/bank/base" "$0/copy" && sync "$0"/copy/*.safetensors' "$work"
rm -rf "$work/copy"
measure "static --method wa -> checkpoint" "$pwmerge" static --method wa --base "$work/bank/base" \
  --experts-dir "$work/bank/experts" --out "$work/wa-checkpoint" --threads "$threads" --json
measure "verify (checkpoint)" "$pwmerge" verify --base "$work/bank/base" "$work/wa-checkpoint"
rm -rf "$work/wa-checkpoint"
measure "static --method wa -> adapter" "$pwmerge" static --method wa --format adapter \
  --experts-dir "$work/bank/experts" --out "$work/wa-adapter" --threads "$threads" --json
adapter_bytes=$(du -sb "$work/wa-adapter/adapter_model.safetensors" | awk '{print $1}')
rm -rf "$work/wa-adapter"

# The context-guided merge: route a batch of 40 episodes (8 scoring layers, up to 300 valid
# 2048-wide tokens each), then compile one episode's policy as an adapter and a checkpoint.
measure "route (40 episodes, adaptive)" "$pwmerge" route --experts-dir "$work/bank/experts" \
  --context "$work/bank/contexts.safetensors" --threads "$threads" --json
measure "route --episode 0 -> adapter" "$pwmerge" route --experts-dir "$work/bank/experts" --episode 0 \
  --context "$work/bank/contexts.safetensors" --format adapter --out "$work/routed-adapter" --threads "$threads" --json
rm -rf "$work/routed-adapter"
measure "route --episode 0 -> checkpoint" "$pwmerge" route --experts-dir "$work/bank/experts" --episode 0 --base "$work/bank/base" \
  --context "$work/bank/contexts.safetensors" --out "$work/routed-checkpoint" --threads "$threads" --json
rm -rf "$work/routed-checkpoint"

# The nonlinear static methods in Core Space, each to a checkpoint, and a 10-value sweep.
for method in ties tsv iso-cts iso-c; do
  measure "static --method $method -> checkpoint" "$pwmerge" static --method "$method" --base "$work/bank/base" \
    --experts-dir "$work/bank/experts" --out "$work/$method" --threads "$threads" --json
  rm -rf "$work/$method"
done
measure "static --method ties --lambda 0.1:1.0:0.1 (10 checkpoints)" "$pwmerge" static --method ties --lambda 0.1:1.0:0.1 \
  --base "$work/bank/base" --experts-dir "$work/bank/experts" --out "$work/ties-sweep" --threads "$threads" --json
rm -rf "$work/ties-sweep"
# The digest cache (--hash-cache DIR): a CI job compiles against one base many times. The first
# compile fills the cache; later ones read no input whose status is unchanged (the outputs are
# hashed as they are written either way). TIES and WA are compared on a warm cache.
cache="$work/hash-cache"
for run in "fills the cache" "warm cache"; do
  measure "static --method wa -> checkpoint, --hash-cache ($run)" "$pwmerge" static --method wa --base "$work/bank/base" \
    --experts-dir "$work/bank/experts" --out "$work/wa-cached" --threads "$threads" --hash-cache "$cache" --json
  rm -rf "$work/wa-cached"
done
measure "static --method ties -> checkpoint, --hash-cache (warm cache)" "$pwmerge" static --method ties --base "$work/bank/base" \
  --experts-dir "$work/bank/experts" --out "$work/ties-cached" --threads "$threads" --hash-cache "$cache" --json
rm -rf "$work/ties-cached"
# Weight space (the original papers' semantics) is far slower; WEIGHT=1 adds it.
if [[ "${WEIGHT:-0}" == 1 ]]; then
  for method in wa ties; do
    measure "static --method $method --space weight -> checkpoint" "$pwmerge" static --method "$method" --space weight \
      --base "$work/bank/base" --experts-dir "$work/bank/experts" --out "$work/$method-weight" --threads "$threads" --json
    rm -rf "$work/$method-weight"
  done
fi

echo "pwmerge e2e benchmark: $(nproc) CPUs, $(lscpu | sed -n 's/^Model name: *//p'), $(free -g | awk '/^Mem:/ {print $2}') GiB RAM"
echo "base checkpoint: $base_bytes bytes ($(awk -v b="$base_bytes" 'BEGIN {printf "%.2f", b / 1e9}') GB); one expert's adapter_model.safetensors: $expert_bytes bytes; merged adapter (rank 144): $adapter_bytes bytes"
echo
echo "| step | wall (s) | CPU user+sys (s) | max RSS (MB) |"
echo "|---|---:|---:|---:|"
printf '%s\n' "${rows[@]}"
