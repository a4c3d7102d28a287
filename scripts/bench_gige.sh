#!/usr/bin/env bash
# CPU time per frame of our GigE Vision client against aravis's, on the same emulated stream.
#
# One emulated camera (firmware_stub gige-camera, the MV-CA060-10GC geometry by default: 3072x2048
# BayerRG8 at 17 fps, 1500-byte packets, on 127.0.0.1:3956 because aravis opens cameras on the standard
# port only) streams in turn to
#   ours:   harvester camera grab --frames N --json   (no --out: frames are received, not converted)
#   aravis: arv-camera-test-0.8 --no-packet-socket -j never -a --duration S   (S = N / fps; -a sizes its
#           socket buffer to the payload, as ours asks for a large one)
# Both run under /usr/bin/time, so both CPU times (user + system of the whole process, every thread,
# start-up and GenICam loading included) are measured the same way; each is divided by the complete
# frames that client reports (ours: "frames"; aravis: n_completed_buffers). The ratio ours/aravis is
# printed last; the target is <= 1.0.
#
#   bash scripts/bench_gige.sh [--frames N] [--width W --height H --pixel-format F --fps R] [--loss P]
#
# Needs aravis-tools (scripts/deps.d/gige.sh) and a release build (done here unless BIN is set to a
# folder holding harvester and firmware_stub).
set -euo pipefail
cd "$(dirname "$0")/.."

frames=100 width=3072 height=2048 format=BayerRG8 fps=17 loss=0
while [ $# -gt 0 ]; do
    case "$1" in
        --frames) frames=$2 ;;
        --width) width=$2 ;;
        --height) height=$2 ;;
        --pixel-format) format=$2 ;;
        --fps) fps=$2 ;;
        --loss) loss=$2 ;;
        *) echo "bench_gige.sh: unknown option $1" >&2; exit 2 ;;
    esac
    shift 2
done

for tool in arv-camera-test-0.8 /usr/bin/time; do
    command -v "$tool" >/dev/null || { echo "bench_gige.sh: $tool missing (bash scripts/deps.d/gige.sh)" >&2; exit 1; }
done
if [ -z "${BIN:-}" ]; then
    cargo build --release -q -p control -p firmware_stub
    BIN="${CARGO_TARGET_DIR:-target}/release"
fi

tmp=$(mktemp -d)
cam_pid=""
cleanup() {
    [ -n "$cam_pid" ] && kill "$cam_pid" 2>/dev/null && wait "$cam_pid" 2>/dev/null
    rm -rf "$tmp"
}
trap cleanup EXIT

"$BIN/firmware_stub" gige-camera --addr 127.0.0.1 --width "$width" --height "$height" \
    --pixel-format "$format" --fps "$fps" --loss "$loss" 2>"$tmp/camera.log" &
cam_pid=$!
for _ in $(seq 50); do
    "$BIN/harvester" camera list --address 127.0.0.1 --wait-ms 100 | grep -q 127.0.0.1 && break
    sleep 0.1
done
# Another camera on 127.0.0.1:3956 would answer in its place: ours must be the one serving.
kill -0 "$cam_pid" 2>/dev/null || { cat "$tmp/camera.log" >&2; echo "bench_gige.sh: the emulated camera did not start" >&2; exit 1; }

echo "stream: ${width}x${height} $format at $fps fps, loss $loss, $frames frames"

/usr/bin/time -f "%U %S" -o "$tmp/ours.time" \
    "$BIN/harvester" camera grab --address 127.0.0.1 --frames "$frames" --json >"$tmp/ours.json"
read -r ou os <"$tmp/ours.time"
ours_frames=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["frames"])' "$tmp/ours.json")
echo "ours:   $(cat "$tmp/ours.json")"

duration=$(python3 -c "import math; print(max(1, math.ceil($frames / $fps)))")
/usr/bin/time -f "%U %S" -o "$tmp/arv.time" \
    timeout $((duration + 30)) arv-camera-test-0.8 -n 127.0.0.1 --no-packet-socket -j never -a \
    --duration="$duration" >"$tmp/arv.out" 2>&1
read -r au as <"$tmp/arv.time"
arv_frames=$(awk '/n_completed_buffers/ {print $3}' "$tmp/arv.out")
arv_failures=$(awk '/n_failures/ {print $3}' "$tmp/arv.out")
[ -n "$arv_frames" ] && [ "$arv_frames" -gt 0 ] || { cat "$tmp/arv.out" >&2; echo "aravis received no frame" >&2; exit 1; }

python3 - "$ou" "$os" "$ours_frames" "$au" "$as" "$arv_frames" "$arv_failures" <<'EOF'
import sys
ou, os_, of, au, as_, af, afail = sys.argv[1:]
ours = (float(ou) + float(os_)) / int(of)
arv = (float(au) + float(as_)) / int(af)
print(f"ours:   {of} frames, user {ou} s + sys {os_} s = {ours * 1e3:.2f} ms CPU a frame")
print(f"aravis: {af} frames ({afail} failed), user {au} s + sys {as_} s = {arv * 1e3:.2f} ms CPU a frame")
print(f"ratio ours/aravis: {ours / arv:.3f}")
EOF
