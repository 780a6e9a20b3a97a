#!/usr/bin/env bash
# Cost against the size of the bank (issue 16): full-size GR00T-N1.5-named banks of K rank-8
# experts (all-linear layout), K = 9, 18, 36, 72, 144 by default, each merged by every method
# listed to an adapter (no fold, no checkpoint write: the merge itself is timed). Prints a
# markdown table of wall time, CPU time and peak RSS per (K, method), then per method the
# exponent of a least-squares fit time ~ K^e over the K measured and the ratio from K = 18 to 36.
#
#   bench/run_scaling.sh [WORK_DIR]      (default /tmp/pwmerge-scaling; one bank at a time, about
#                                         2 GB base + 20 MB per expert)
#
# Environment: PWMERGE=path/to/pwmerge (default build/cli/pwmerge), THREADS=N (default all),
# KS="9 18 36" (the bank sizes), METHODS="wa ties tsv iso-c iso-cts" (the methods), KEEP=1.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
work="${1:-/tmp/pwmerge-scaling}"
pwmerge="${PWMERGE:-$here/../build/cli/pwmerge}"
threads="${THREADS:-0}"
read -r -a ks <<<"${KS:-9 18 36 72 144}"
read -r -a methods <<<"${METHODS:-wa ties tsv iso-c iso-cts}"

# shellcheck source=measure.sh
source "$here/measure.sh"
prepare_work 6144

for k in "${ks[@]}"; do
  "$pwmerge" synth --profile gr00t-n1.5 --experts "$k" --layout all-linear --rank 8 --base-dtype bf16 --out "$work/bank" >/dev/null
  for method in "${methods[@]}"; do
    measure "K=$k $method" "$pwmerge" static --method "$method" --experts-dir "$work/bank/experts" --format adapter \
      --out "$work/out" --threads "$threads" --json
    rm -rf "$work/out"
  done
  rm -rf "$work/bank"
done

echo "pwmerge scaling benchmark: $(nproc) CPUs, $(lscpu | sed -n 's/^Model name: *//p'), $(free -g | awk '/^Mem:/ {print $2}') GiB RAM"
echo
echo "| K, method | wall (s) | CPU user+sys (s) | max RSS (MB) |"
echo "|---|---:|---:|---:|"
printf '%s\n' "${rows[@]}"
echo
# The fit: rows are "| K=<k> <method> | wall | cpu | rss |".
printf '%s\n' "${rows[@]}" | python3 -c '
import math, sys
walls = {}
for line in sys.stdin:
    cells = [c.strip() for c in line.strip().strip("|").split("|")]
    k, method = cells[0][2:].split(" ", 1)
    walls.setdefault(method, []).append((int(k), float(cells[1])))
print("| method | fitted exponent e (wall ~ K^e) | wall K=36 / K=18 |")
print("|---|---:|---:|")
for method, points in walls.items():
    xs = [math.log(k) for k, _ in points]
    ys = [math.log(max(w, 1e-3)) for _, w in points]
    n = len(points)
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    e = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sxx if n > 1 and sxx > 0 else float("nan")
    by_k = dict(points)
    ratio = f"{by_k[36] / by_k[18]:.2f}x" if 18 in by_k and 36 in by_k and by_k[18] > 0 else "-"
    print(f"| {method} | {e:.2f} | {ratio} |")'
