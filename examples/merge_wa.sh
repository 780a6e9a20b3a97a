#!/usr/bin/env bash
# Walk-through on a bank pwmerge synthesises itself: a GR00T-N1.5-shaped base (tiny widths)
# and four LoRA experts, merged by weighted averaging into one checkpoint, then verified; then
# the paper's context-guided sparse merge on the bank's synthetic routing episodes, then a
# recipe comparing five methods (examples/compare.yaml).
# The experts are laid out as Isaac-GR00T's LoRA fine-tuning leaves its run folders.
# Usage: examples/merge_wa.sh [OUT_DIR]   (needs a built pwmerge: scripts/build.sh)
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
pwmerge="$root/build/cli/pwmerge"
out=${1:-"$root/example-out"}
rm -rf "$out"
mkdir -p "$out"

echo "== 1. synthesise a base checkpoint and 4 experts (gr00t-n1.5-tiny, all-linear, rank 8)"
"$pwmerge" synth --profile gr00t-n1.5-tiny --experts 4 --contexts 24 --calib 32 --out "$out/bank"

echo "== 2. the experts: trainer run folders, one shared normalization (new_embodiment)"
"$pwmerge" inspect "$out/bank/experts"
"$pwmerge" inspect "$out/bank/experts/expert-00"

echo "== 3. merge them with WA into a checkpoint (the action interface stays frozen)"
"$pwmerge" static --method wa --base "$out/bank/base" --experts-dir "$out/bank/experts" --out "$out/merged-wa"

echo "== 4. verify: manifest hashes and the frozen interface against the base"
"$pwmerge" verify --base "$out/bank/base" "$out/merged-wa"

echo "== 5. the same merge as one PEFT adapter (no base needed)"
"$pwmerge" static --method wa --experts-dir "$out/bank/experts" --format adapter --out "$out/merged-wa-adapter"
"$pwmerge" inspect "$out/merged-wa-adapter"
echo "== 6. route 24 labelled episodes: scores on the key projections, adaptive expert sets"
"$pwmerge" route --experts-dir "$out/bank/experts" --context "$out/bank/contexts.safetensors" | tail -n 5

echo "== 7. compile episode 0's merged policy and verify it"
"$pwmerge" route --experts-dir "$out/bank/experts" --context "$out/bank/contexts.safetensors" --episode 0 \
  --base "$out/bank/base" --out "$out/routed-episode-0"
"$pwmerge" verify --base "$out/bank/base" "$out/routed-episode-0"
echo "== 8. a recipe: WA, a TIES grid, ISO-CTS, TSV and SSR side by side (examples/compare.yaml)"
cp "$root/examples/compare.yaml" "$out/compare.yaml"
"$pwmerge" run --plan "$out/compare.yaml"
"$pwmerge" run "$out/compare.yaml"
"$pwmerge" verify --base "$out/bank/base" "$out/compare/ties-density-0.2/lambda-0.8"
"$pwmerge" run "$out/compare/tsv-lambda-0.3/pwmerge.json"   # its recorded recipe point, merged again and compared
head -n 4 "$out/compare/report.csv"
echo "done: merged checkpoint in $out/merged-wa, episode 0's routed policy in $out/routed-episode-0, the recipe's merges and report in $out/compare"
