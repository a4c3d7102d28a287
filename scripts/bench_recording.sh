#!/usr/bin/env bash
# What recording costs a `harvester sim` run (issue 17): the same seed with and without
# `--no-record`, alternated, REPS times each; the median wall and CPU seconds of each and their ratio,
# and the recording's size per target. Usage: scripts/bench_recording.sh [REPS] [CROP] [TARGETS] [SEED]
# (defaults 3 tomato 4 7). Build first: cargo build --release -p control.
set -euo pipefail
reps=${1:-3}; crop=${2:-tomato}; targets=${3:-4}; seed=${4:-7}
here=$(cd "$(dirname "$0")/.." && pwd)
bin=${HARVESTER:-${CARGO_TARGET_DIR:-$here/target}/release/harvester}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores," \
    "$(grep -m1 flags /proc/cpuinfo | grep -o -w -E 'avx2|avx512f' | sort -u | tr '\n' ' ')"
echo "load before: $(cut -d' ' -f1-3 /proc/loadavg)"
run() { # $1 = label, rest = extra args; prints "wall cpu"
    local label=$1; shift
    local t0 t1 cpu
    t0=$(date +%s.%N)
    /usr/bin/env time -f "%U %S" -o "$work/time" \
        "$bin" sim --crop "$crop" --targets "$targets" --seed "$seed" --report "$work/$label.json" "$@" \
        >/dev/null 2>"$work/$label.err"
    t1=$(date +%s.%N)
    cpu=$(awk '{print $1 + $2}' "$work/time")
    echo "$(echo "$t1 - $t0" | bc -l) $cpu"
}
: >"$work/on"; : >"$work/off"
for i in $(seq "$reps"); do
    run off --no-record >>"$work/off"
    run on --record "$work/run.mcap" >>"$work/on"
    # The same report (but the wall time) with the recording on.
    if ! diff <(grep -v -e wall_seconds -e retries "$work/on.json") <(grep -v -e wall_seconds -e retries "$work/off.json"); then
        echo "reports differ with the recording on" >&2; exit 1
    fi
done
median() { sort -n | awk '{a[NR]=$1} END {print (NR % 2) ? a[(NR+1)/2] : (a[NR/2] + a[NR/2+1]) / 2}'; }
off_wall=$(cut -d' ' -f1 "$work/off" | median); on_wall=$(cut -d' ' -f1 "$work/on" | median)
off_cpu=$(cut -d' ' -f2 "$work/off" | median); on_cpu=$(cut -d' ' -f2 "$work/on" | median)
bytes=$(stat -c %s "$work/run.mcap")
printf 'walls without: %s\n' "$(cut -d' ' -f1 "$work/off" | xargs printf '%.2f ')"
printf 'walls with:    %s\n' "$(cut -d' ' -f1 "$work/on" | xargs printf '%.2f ')"
printf 'sim --crop %s --targets %s --seed %s, %s runs each (medians)\n' "$crop" "$targets" "$seed" "$reps"
printf 'wall: %.2f s without, %.2f s with the recording: ratio %.3f\n' "$off_wall" "$on_wall" \
    "$(echo "$on_wall / $off_wall" | bc -l)"
printf 'cpu:  %.2f s without, %.2f s with the recording: ratio %.3f\n' "$off_cpu" "$on_cpu" \
    "$(echo "$on_cpu / $off_cpu" | bc -l)"
printf 'file: %d bytes, %.2f MB a target (%s)\n' "$bytes" "$(echo "$bytes / $targets / 1000000" | bc -l)" \
    "$(tail -1 "$work/on.err")"
echo "load after: $(cut -d' ' -f1-3 /proc/loadavg)"
