# Sourced by the bench scripts, which set $work (the work folder) and $pwmerge first.
#
# prepare_work NEED_MB: refuses a missing binary or /usr/bin/time, an existing $work and a
# disk with less than NEED_MB free (exit 2), creates $work and removes it at exit unless KEEP=1.
prepare_work() {
  local script need_mb avail_kb
  script=$(basename "$0")
  need_mb="$1"
  [[ -x "$pwmerge" ]] || { echo "$script: no pwmerge binary at $pwmerge (build first or set PWMERGE)" >&2; exit 2; }
  [[ -x /usr/bin/time ]] || { echo "$script: /usr/bin/time is missing (Debian package 'time')" >&2; exit 2; }
  if [[ -e "$work" ]]; then
    echo "$script: $work exists; remove it or pass another folder" >&2
    exit 2
  fi
  mkdir -p "$work"
  avail_kb=$(df -Pk "$work" | awk 'NR==2 {print $4}')
  if (( avail_kb / 1024 < need_mb )); then
    echo "$script: only $((avail_kb / 1024)) MB free under $work; the run needs about $need_mb MB" >&2
    rmdir "$work"
    exit 2
  fi
  trap 'if [[ "${KEEP:-0}" != 1 ]]; then rm -rf "$work"; fi' EXIT
}

# measure NAME COMMAND...: runs COMMAND under /usr/bin/time -v, stdout to $work/NAME.out, and
# appends a markdown row "| NAME | wall s | user+sys s | max RSS MB |" to the array rows.
rows=()

measure() {
  local name="$1"; shift
  local log="$work/$name.time"
  if ! /usr/bin/time -v -o "$log" "$@" >"$work/$name.out" 2>"$work/$name.err"; then
    echo "$(basename "$0"): '$name' failed:" >&2
    cat "$work/$name.err" >&2
    exit 1
  fi
  local wall user sys rss
  wall=$(awk -F': ' '/Elapsed \(wall clock\)/ {n = split($2, p, ":"); s = 0; for (i = 1; i <= n; i++) s = s * 60 + p[i]; printf "%.2f", s}' "$log")
  user=$(awk -F': ' '/User time/ {print $2}' "$log")
  sys=$(awk -F': ' '/System time/ {print $2}' "$log")
  rss=$(awk -F': ' '/Maximum resident set size/ {printf "%.0f", $2 / 1024}' "$log")
  rows+=("| $name | $wall | $(awk -v u="$user" -v s="$sys" 'BEGIN {printf "%.2f", u + s}') | $rss |")
}

