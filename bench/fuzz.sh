#!/usr/bin/env bash
# Runs each libFuzzer target (safetensors headers, adapter_config.json) for RUNS executions
# (default 10^7) from the checked-in corpus, under ASan + UBSan, with Debian's clang. New
# inputs go to a scratch folder, never into the corpus; a crash stops the script with the
# reproducer's path (add it to tests/fuzz/corpus/<target>/ as bad_* once fixed).
# Usage: bench/fuzz.sh [RUNS]      Builds into build-fuzz/. Not part of CTest.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
runs=${1:-10000000}
cmake -S "$root" -B "$root/build-fuzz" -DCMAKE_CXX_COMPILER=clang++ -DCMAKE_BUILD_TYPE=RelWithDebInfo -DPWMERGE_FUZZ=ON -DPWMERGE_BENCH=OFF >/dev/null
cmake --build "$root/build-fuzz" -j"$(nproc)" --target fuzz_safetensors fuzz_adapter_config
for target in safetensors adapter_config; do
  scratch=$(mktemp -d)
  artifacts=$(mktemp -d)
  echo "== fuzz_$target: $runs runs (new inputs in $scratch, crashes in $artifacts)"
  "$root/build-fuzz/tests/fuzz/fuzz_$target" -runs="$runs" -print_final_stats=1 -artifact_prefix="$artifacts/" \
    "$scratch" "$root/tests/fuzz/corpus/$target" 2>&1 | grep -E "^(#[0-9]+ +DONE|stat::number_of_executed_units|stat::peak_rss_mb|==[0-9]+==ERROR|SUMMARY)" || true
  # libFuzzer also saves inputs that took longer than 10 s; on a loaded machine that can be
  # scheduling alone, so each is timed again on its own: a finding if it still takes over 1 s.
  for unit in "$artifacts"/slow-unit-*; do
    [[ -e "$unit" ]] || continue
    ms=$("$root/build-fuzz/tests/fuzz/fuzz_$target" "$unit" 2>&1 | sed -n 's/^Executed .* in \([0-9]*\) ms$/\1/p')
    echo "slow unit $(basename "$unit"), run again alone: ${ms:-?} ms"
    if [[ -z "$ms" ]] || (( ms > 1000 )); then
      echo "FINDING: $unit" >&2
      exit 1
    fi
    rm "$unit"
  done
  if compgen -G "$artifacts/*" >/dev/null; then
    echo "FINDING: $(ls "$artifacts")" >&2
    exit 1
  fi
done
