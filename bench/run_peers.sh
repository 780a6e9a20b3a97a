#!/usr/bin/env bash
# pwmerge's TIES against the Python peers on one full-size bank (issue 13's ratios, measured
# rather than quoted): `static --method ties` in Core Space and in weight space, beside
# bench/peer_ties.py doing the same merges with numpy (Core Space; and dense weight space as
# PEFT's add_weighted_adapter and mergekit compute TIES). All four write a bf16 checkpoint.
# Then each peer is rerun with --f32 against a pwmerge --dtype f32 checkpoint, which prints the
# largest difference (so the timed peer is known to compute the same merge).
#
#   bench/run_peers.sh [WORK_DIR]      (default /tmp/pwmerge-peers; needs about 10 GB free)
#
# Environment: PWMERGE=path/to/pwmerge, THREADS=N (pwmerge's --threads; default all cores),
# BANK=DIR reuses a bank synthesised earlier (base/ and experts/), KEEP=1 keeps WORK_DIR.
# Needs Debian's python3-numpy (numpy's LAPACK is the OpenBLAS pwmerge links).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
work="${1:-/tmp/pwmerge-peers}"
pwmerge="${PWMERGE:-$here/../build/cli/pwmerge}"
threads="${THREADS:-0}"
python=/usr/bin/python3
"$python" -c "import numpy" 2>/dev/null || { echo "run_peers.sh: needs numpy for $python (apt install python3-numpy)" >&2; exit 2; }

# shellcheck source=measure.sh
source "$here/measure.sh"
prepare_work 10240

bank="${BANK:-}"
if [[ -z "$bank" ]]; then
  bank="$work/bank"
  "$pwmerge" synth --profile gr00t-n1.5 --experts 18 --layout all-linear --rank 8 --base-dtype bf16 --out "$bank" >/dev/null
  sync
fi
in=(--base "$bank/base" --experts-dir "$bank/experts")

for space in core weight; do
  measure "pwmerge static --method ties --space $space" "$pwmerge" static --method ties --space "$space" "${in[@]}" \
    --out "$work/pwmerge-$space" --threads "$threads" --json
  rm -rf "$work/pwmerge-$space"
  measure "peer_ties.py --space $space (numpy)" "$python" "$here/peer_ties.py" --space "$space" "${in[@]}" --out "$work/peer-$space"
  rm -rf "$work/peer-$space"
done

echo "pwmerge against the numpy peers: $(nproc) CPUs, $(lscpu | sed -n 's/^Model name: *//p'), numpy $("$python" -c 'import numpy; print(numpy.__version__)')"
echo
echo "| step | wall (s) | CPU user+sys (s) | max RSS (MB) |"
echo "|---|---:|---:|---:|"
printf '%s\n' "${rows[@]}"
echo
for space in core weight; do
  "$pwmerge" static --method ties --space "$space" --dtype f32 "${in[@]}" --out "$work/check-$space" --threads "$threads" >/dev/null
  "$python" "$here/peer_ties.py" --space "$space" --f32 "${in[@]}" --out "$work/peer-f32-$space" --check "$work/check-$space"
  rm -rf "$work/check-$space" "$work/peer-f32-$space"
done
