# Sourced by the bench scripts. Needs $work (the work folder).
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

