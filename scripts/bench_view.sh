#!/usr/bin/env bash
# What a stalled live viewer costs a `harvester sim` run (issue 17): the same seed, recorded both
# times, without a viewer and with `--view` and a client that subscribes to every channel and then
# stops reading (scripts/view_client/client.mjs stall), alternated, REPS times each; the median wall
# and CPU seconds of each and their ratio. The reports must be the same but for the wall time and
# the serial link's retries. Usage: scripts/bench_view.sh [REPS] [CROP] [TARGETS] [SEED]
# (defaults 3 tomato 4 7). Build first: cargo build --release -p control; bash scripts/deps.d/view.sh.
set -euo pipefail
reps=${1:-3}; crop=${2:-tomato}; targets=${3:-4}; seed=${4:-7}
here=$(cd "$(dirname "$0")/.." && pwd)
bin=${HARVESTER:-${CARGO_TARGET_DIR:-$here/target}/release/harvester}
client=$here/scripts/view_client/client.mjs
work=$(mktemp -d)
viewer=
trap '[ -n "$viewer" ] && kill "$viewer" 2>/dev/null; rm -rf "$work"' EXIT
echo "cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores," \
    "$(grep -m1 flags /proc/cpuinfo | grep -o -w -E 'avx2|avx512f' | sort -u | tr '\n' ' ')"
echo "load before: $(cut -d' ' -f1-3 /proc/loadavg)"
sim() { # $1 = label, rest = extra args; runs in the background, its pid in $sim_pid
    local label=$1; shift
    /usr/bin/env time -f "%U %S" -o "$work/$label.time" \
        "$bin" sim --crop "$crop" --targets "$targets" --seed "$seed" --record "$work/$label.mcap" \
        --report "$work/$label.json" "$@" >/dev/null 2>"$work/$label.err" &
    sim_pid=$!
}
finish() { # $1 = label, $2 = start; prints "wall cpu"
    wait "$sim_pid"
    local t1; t1=$(date +%s.%N)
    echo "$(echo "$t1 - $2" | bc -l) $(awk '{print $1 + $2}' "$work/$1.time")"
}
: >"$work/alone"; : >"$work/stalled"
for i in $(seq "$reps"); do
    t0=$(date +%s.%N); sim alone; finish alone "$t0" >>"$work/alone"
    t0=$(date +%s.%N)
    HARVESTER_LOG=warn,control=info,foxglove=info sim stalled --view-bind 127.0.0.1:0
    for _ in $(seq 200); do grep -q 'ws://' "$work/stalled.err" && break; sleep 0.05; done
    url=$(grep -o 'ws://[0-9.:]*' "$work/stalled.err")
    node "$client" stall "$url" >"$work/viewer.out" &
    viewer=$!
    finish stalled "$t0" >>"$work/stalled"
    kill "$viewer"; wait "$viewer" 2>/dev/null || true; viewer=
    grep -q '^stalled ' "$work/viewer.out" || { echo "the viewer never subscribed" >&2; exit 1; }
    if ! diff <(grep -v -e wall_seconds -e retries "$work/alone.json") \
        <(grep -v -e wall_seconds -e retries "$work/stalled.json"); then
        echo "reports differ with a stalled viewer" >&2; exit 1
    fi
    echo "run $i: the server dropped for the stalled viewer: $(grep -c 'outbox for client' "$work/stalled.err" || true) log line(s)"
done
median() { sort -n | awk '{a[NR]=$1} END {print (NR % 2) ? a[(NR+1)/2] : (a[NR/2] + a[NR/2+1]) / 2}'; }
a_wall=$(cut -d' ' -f1 "$work/alone" | median); s_wall=$(cut -d' ' -f1 "$work/stalled" | median)
a_cpu=$(cut -d' ' -f2 "$work/alone" | median); s_cpu=$(cut -d' ' -f2 "$work/stalled" | median)
printf 'walls without a viewer:   %s\n' "$(cut -d' ' -f1 "$work/alone" | xargs printf '%.2f ')"
printf 'walls with a stalled one: %s\n' "$(cut -d' ' -f1 "$work/stalled" | xargs printf '%.2f ')"
printf 'sim --crop %s --targets %s --seed %s, %s runs each (medians), reports the same\n' \
    "$crop" "$targets" "$seed" "$reps"
printf 'wall: %.2f s without, %.2f s with a stalled viewer: ratio %.3f\n' "$a_wall" "$s_wall" \
    "$(echo "$s_wall / $a_wall" | bc -l)"
printf 'cpu:  %.2f s without, %.2f s with a stalled viewer: ratio %.3f\n' "$a_cpu" "$s_cpu" \
    "$(echo "$s_cpu / $a_cpu" | bc -l)"
echo "load after: $(cut -d' ' -f1-3 /proc/loadavg)"
