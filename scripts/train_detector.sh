#!/usr/bin/env bash
# Retrains models/virtual_row.onnx, the virtual crop row's detector, from nothing but this repository and
# PyPI: renders a labelled data set with `firmware_stub dataset`, trains yolo11n from its yaml (no
# pretrained weights, nothing downloaded: scripts/train_detector.py), exports it to ONNX, copies it to
# models/, scores it on held-out renders with `harvester bench detect` and writes models/README.md.
#
#     bash scripts/train_detector.sh                       # from random initialisation, both domains
#     IMAGES=4000 HOURS= EPOCHS=60 bash scripts/train_detector.sh   # longer, e.g. on a GPU machine
#     STEP=finish bash scripts/train_detector.sh           # only export's follow-up: copy, bench, README
#     DOMAINS=nominal bash scripts/train_detector.sh       # the nominal row only (the images split evenly
#                                                          # between the domains by default)
#     INIT=models/virtual_row.onnx HOURS= EPOCHS=3 CLOSE_MOSAIC=1 WARMUP=0.3 \
#         bash scripts/train_detector.sh     # the shipped model: on from the one before it (no .pt is kept)
#
# Needs a Python with `pip install ultralytics onnx onnxslim` (PYTHON, default /work/venvs/yolo/bin/python
# if there, else python3) and ONNX Runtime for the bench (scripts/get_onnxruntime.sh). Seeds: training
# scenes TRAIN_SEED.. and validation scenes VAL_SEED.. lie at or above firmware_stub's TRAINING_SEEDS
# (100000); the bench's held-out scenes lie below it. Training runs under `nice`.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT="$PWD"

IMAGES="${IMAGES:-1600}"         # training images, the four crops in turn
DOMAINS="${DOMAINS:-nominal shifted}"    # the virtual row's domains (firmware_stub::world), sharing IMAGES
VAL_IMAGES="${VAL_IMAGES:-80}"
TRAIN_SEED="${TRAIN_SEED:-100000}"
VAL_SEED="${VAL_SEED:-200000}"
WIDTH="${WIDTH:-640}"
HEIGHT="${HEIGHT:-360}"
IMGSZ="${IMGSZ:-416}"            # training size (square mosaics)
EXPORT_H="${EXPORT_H:-256}"      # the exported input: 1280x720 at the training scale, padded to stride 32
EXPORT_W="${EXPORT_W:-416}"
EPOCHS="${EPOCHS:-30}"
HOURS="${HOURS-0.95}"            # a time limit overrides EPOCHS; empty to train EPOCHS
THREADS="${THREADS:-2}"
CLOSE_MOSAIC="${CLOSE_MOSAIC:-3}"   # last epochs without mosaics
WARMUP="${WARMUP:-3}"            # warm-up epochs
INIT="${INIT:-}"                 # an ONNX export of yolo11n to go on from (train_detector.py checkpoint_from_onnx)
BENCH_IMAGES="${BENCH_IMAGES:-25}"   # held-out images a crop
WORK="${WORK:-/tmp/harvester-train}"
STEP="${STEP:-all}"
TARGET="${CARGO_TARGET_DIR:-$ROOT/target}"
if [ -z "${PYTHON:-}" ]; then
    if [ -x /work/venvs/yolo/bin/python ]; then PYTHON=/work/venvs/yolo/bin/python; else PYTHON=python3; fi
fi
export YOLO_OFFLINE=1 YOLO_CONFIG_DIR="$WORK/ultralytics-config"
mkdir -p "$WORK" "$YOLO_CONFIG_DIR" models

if [ "$STEP" = all ]; then
    cargo build --release -q -p firmware_stub
    rm -rf "$WORK/data"
    # Each domain renders its share from its own seeds, so no scene is drawn twice.
    n_domains=$(wc -w <<<"$DOMAINS")
    i=0
    for domain in $DOMAINS; do
        "$TARGET/release/firmware_stub" dataset --crop all --domain "$domain" \
            --images $((IMAGES / n_domains)) --seed $((TRAIN_SEED + i * IMAGES / n_domains)) \
            --width "$WIDTH" --height "$HEIGHT" --split train --out "$WORK/data"
        "$TARGET/release/firmware_stub" dataset --crop all --domain "$domain" \
            --images $((VAL_IMAGES / n_domains)) --seed $((VAL_SEED + i * VAL_IMAGES / n_domains)) \
            --width "$WIDTH" --height "$HEIGHT" --split val --out "$WORK/data"
        i=$((i + 1))
    done
    time_limit=()
    if [ -n "$HOURS" ]; then time_limit=(--hours "$HOURS"); fi
    init=()
    if [ -n "$INIT" ]; then init=(--init "$(realpath "$INIT")"); fi
    nice -n 10 "$PYTHON" scripts/train_detector.py train --data "$WORK/data/data.yaml" --imgsz "$IMGSZ" \
        --epochs "$EPOCHS" "${time_limit[@]}" "${init[@]}" --close-mosaic "$CLOSE_MOSAIC" \
        --warmup-epochs "$WARMUP" --threads "$THREADS" --export-hw "$EXPORT_H" "$EXPORT_W" \
        --runs "$WORK/runs" --summary "$WORK/summary.json"
fi

onnx="$("$PYTHON" -c 'import json,sys; print(json.load(open(sys.argv[1]))["onnx"])' "$WORK/summary.json")"
size=$(stat -c %s "$onnx")
if [ "$size" -gt $((12 * 1024 * 1024)) ]; then
    echo "train_detector.sh: $onnx is $size bytes, over the 12 MB a committed model may take" >&2
    exit 1
fi
cp "$onnx" models/virtual_row.onnx
printf '{"IMAGES": %s, "VAL_IMAGES": %s, "TRAIN_SEED": %s, "VAL_SEED": %s, "WIDTH": %s, "HEIGHT": %s, "DOMAINS": "%s"}\n' \
    "$IMAGES" "$VAL_IMAGES" "$TRAIN_SEED" "$VAL_SEED" "$WIDTH" "$HEIGHT" "$DOMAINS" >"$WORK/env.json"

bench=()
bash scripts/get_onnxruntime.sh
if cargo build --release -q -p control; then
    bench=(--bench)
    for domain in $DOMAINS; do
        nice -n 10 "$TARGET/release/harvester" bench detect --model models/virtual_row.onnx \
            --domain "$domain" --images "$BENCH_IMAGES" --json >"$WORK/bench-$domain.json"
        bench+=("$WORK/bench-$domain.json")
    done
else
    echo "train_detector.sh: harvester does not build; models/README.md goes without held-out figures" >&2
fi
"$PYTHON" scripts/train_detector.py readme --summary "$WORK/summary.json" --env "$WORK/env.json" \
    "${bench[@]}" --model models/virtual_row.onnx --out models/README.md
echo "wrote models/virtual_row.onnx ($size bytes) and models/README.md"
