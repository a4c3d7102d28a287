#!/usr/bin/env python3
"""Trains the virtual row's detector (yolo11n from its yaml, no pretrained weights) and exports it to ONNX.

Called by scripts/train_detector.sh, which generates the data set first. Two steps:

    train_detector.py train --data D/data.yaml --imgsz 416 --epochs E [--hours H] --export-hw 256 416 \
        --runs DIR --summary S.json
    train_detector.py readme --summary S.json --env E.json [--bench B.json] --model models/virtual_row.onnx \
        --out models/README.md

`train` builds yolo11n from ultralytics' own yolo11n.yaml (scale n, nc from the data set), trains on the
CPU (or the first GPU when torch sees one) with everything that would reach the network switched off
(YOLO_OFFLINE, no plots, so no font download; no AMP check, which would fetch yolo11n.pt), validates the
best weights on the val split, and exports them to ONNX (opset 17, fixed input of --export-hw, no NMS
inside: the v8/v11 layout [1, 4 + nc, N] that perception::detect decodes). --hours bounds the training
time instead of --epochs (ultralytics re-plans the epochs after the first one); the summary records the
epochs that ran. `readme` writes the model card from the summary and `harvester bench detect --json`.
"""

import argparse
import hashlib
import json
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("YOLO_OFFLINE", "1")


def train(a):
    import torch
    from ultralytics import YOLO, __version__, settings

    settings.update({"sync": False})
    torch.set_num_threads(a.threads)
    device = "0" if torch.cuda.is_available() else "cpu"
    model = YOLO("yolo11n.yaml")
    t0 = time.time()
    model.train(
        data=a.data,
        epochs=a.epochs,
        time=a.hours,
        imgsz=a.imgsz,
        batch=a.batch,
        workers=0,
        device=device,
        cache="ram",
        pretrained=False,
        amp=False,
        plots=False,
        close_mosaic=a.close_mosaic,
        seed=0,
        deterministic=True,
        project=a.runs,
        name="virtual_row",
        exist_ok=True,
        patience=1000,
        verbose=False,
    )
    train_s = time.time() - t0
    trainer = model.trainer
    best = Path(trainer.best)
    model = YOLO(str(best))
    m = model.val(data=a.data, imgsz=a.imgsz, batch=a.batch, device=device, plots=False, verbose=False)
    names = [model.names[i] for i in range(len(model.names))]
    per_class = {}
    for i, name in enumerate(names):
        p, r, ap50, ap = m.box.class_result(i)
        per_class[name] = {"precision": p, "recall": r, "map50": ap50, "map50_95": ap}
    onnx = model.export(format="onnx", imgsz=list(a.export_hw), opset=17, simplify=True, dynamic=False,
                        nms=False, device="cpu")
    summary = {
        "ultralytics": __version__,
        "torch": torch.__version__,
        "device": device if device == "cpu" else torch.cuda.get_device_name(0),
        "cpu": platform.processor() or platform.machine(),
        "threads": a.threads,
        "data": a.data,
        "imgsz": a.imgsz,
        "batch": a.batch,
        "epochs_run": trainer.epoch + 1,
        "epochs_planned": trainer.epochs,
        "hours_limit": a.hours,
        "train_seconds": round(train_s),
        "best": str(best),
        "onnx": str(onnx),
        "export_hw": list(a.export_hw),
        "val": {"map50": m.box.map50, "map50_95": m.box.map, "precision": m.box.mp, "recall": m.box.mr,
                "per_class": per_class},
    }
    Path(a.summary).write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary["val"], indent=2))


def readme(a):
    s = json.loads(Path(a.summary).read_text())
    benches = [json.loads(Path(b).read_text()) for b in a.bench or []]
    env = json.loads(Path(a.env).read_text()) if a.env else {}
    f = lambda v: f"{v:.3f}"  # noqa: E731
    gain = min(s["export_hw"][0] / 720, s["export_hw"][1] / 1280)
    model = Path(a.model)
    digest = hashlib.sha256(model.read_bytes()).hexdigest()
    lines = [
        "# models/",
        "",
        "## virtual_row.onnx",
        "",
        "The detector of the virtual crop row: YOLO11n (ultralytics' `yolo11n.yaml`, scale n, 4 classes",
        "`tomato`, `sugarcane`, `goji`, `camellia`), trained from random initialisation (no pretrained",
        "weights) on renders of `firmware_stub dataset`, exported to ONNX (opset 17, input",
        f"`images` [1, 3, {s['export_hw'][0]}, {s['export_hw'][1]}], output [1, 8, N], no NMS inside: the v8/v11 layout",
        f"`perception::detect` reads). A 1280x720 frame letterboxes to it at gain {gain:.3f}.",
        "",
        "Remake it with `bash scripts/train_detector.sh` (variables and defaults at its top).",
        "",
        "| | |",
        "|---|---|",
        f"| training images | {env.get('IMAGES', '?')} at {env.get('WIDTH', '?')}x{env.get('HEIGHT', '?')}, `--crop all`, domains {env.get('DOMAINS', 'nominal')} (the images split evenly), scene seeds {env.get('TRAIN_SEED', '?')}-{int(env.get('TRAIN_SEED', 0)) + int(env.get('IMAGES', 1)) - 1} |",
        f"| validation images | {env.get('VAL_IMAGES', '?')}, scene seeds {env.get('VAL_SEED', '?')}-{int(env.get('VAL_SEED', 0)) + int(env.get('VAL_IMAGES', 1)) - 1} |",
        "| held-out (bench) | scene seeds below 100000 (`firmware_stub::dataset::TRAINING_SEEDS`); `harvester bench detect` refuses others |",
        f"| training | imgsz {s['imgsz']}, batch {s['batch']}, {s['epochs_run']} epochs"
        + (f" (time limit {s['hours_limit']} h)" if s.get("hours_limit") else "")
        + f", {s['train_seconds'] / 60:.0f} min on {s['device']} ({s['threads']} threads), seed 0, deterministic |",
        f"| software | ultralytics {s['ultralytics']}, torch {s['torch']} |",
        f"| file | {model.stat().st_size} bytes, sha256 {digest} |",
        "",
        "Validation split (ultralytics' `val` on the best weights, imgsz "
        f"{s['imgsz']}): mAP50 {f(s['val']['map50'])}, mAP50-95 {f(s['val']['map50_95'])}, "
        f"precision {f(s['val']['precision'])}, recall {f(s['val']['recall'])}.",
        "",
        "| class | mAP50 | mAP50-95 | precision | recall |",
        "|---|---|---|---|---|",
    ]
    for name, c in s["val"]["per_class"].items():
        lines.append(f"| {name} | {f(c['map50'])} | {f(c['map50_95'])} | {f(c['precision'])} | {f(c['recall'])} |")
    for bench in benches:
        lines += [
            "",
            f"Held-out renders of the {bench.get('domain', 'nominal')} row at 1280x720 (`{bench.get('command', 'harvester bench detect --json')}`,"
            " our detector through ONNX Runtime, conf 0.25 for precision and recall):",
            "",
            "| crop | images | targets | mAP50 | mAP50-95 | precision | recall |",
            "|---|---|---|---|---|---|---|",
        ]
        for crop, c in bench["crops"].items():
            lines.append(
                f"| {crop} | {c['images']} | {c['targets']} | {f(c['map50'])} | {f(c['map50_95'])} | "
                f"{f(c['precision'])} | {f(c['recall'])} |"
            )
    Path(a.out).write_text("\n".join(lines) + "\n")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train")
    t.add_argument("--data", required=True)
    t.add_argument("--imgsz", type=int, default=416)
    t.add_argument("--epochs", type=int, default=30)
    t.add_argument("--hours", type=float, default=None)
    t.add_argument("--batch", type=int, default=16)
    t.add_argument("--close-mosaic", type=int, default=3)
    t.add_argument("--threads", type=int, default=2)
    t.add_argument("--export-hw", type=int, nargs=2, default=[256, 416])
    t.add_argument("--runs", required=True)
    t.add_argument("--summary", required=True)
    r = sub.add_parser("readme")
    r.add_argument("--summary", required=True)
    r.add_argument("--bench", nargs="*", help="harvester bench detect --json outputs, one a domain")
    r.add_argument("--env")
    r.add_argument("--model", required=True)
    r.add_argument("--out", required=True)
    a = p.parse_args()
    if a.cmd == "train":
        train(a)
    else:
        readme(a)


if __name__ == "__main__":
    sys.exit(main())
