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
epochs that ran. --init goes on from the weights of an ONNX export instead (`checkpoint_from_onnx`:
the shipped model's .pt is not kept), e.g. to teach the shipped model the shifted row. `readme` writes the
model card from the summary and `harvester bench detect --json`.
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


def checkpoint_from_onnx(onnx_path, nc, out):
    """Writes an ultralytics checkpoint of yolo11n (nc classes) carrying the weights of an ONNX export
    of one, so that training can go on from a shipped model whose .pt was not kept.

    The export folds each batch norm into its convolution (W' = W g / s, b' = beta - g m / s); the
    checkpoint takes W' as the convolution and a batch norm that passes x + b' through (gain 1, mean
    0, variance 1 - eps, bias b'), which computes the same function. Convolutions are paired with
    the modules by the names the exporter gives them ("/model.6/m.0/m/m.0/cv1/conv/Conv" is
    model.6.m.0.m.0.cv1.conv), and the outputs of the two are compared on a random input.
    """
    import numpy as np
    import onnx
    import onnxruntime
    import torch
    from onnx import numpy_helper
    from ultralytics import YOLO

    graph = onnx.load(onnx_path).graph
    weights = {i.name: numpy_helper.to_array(i).copy() for i in graph.initializer}
    import ultralytics

    cfg = Path(out).with_name("yolo11n-init.yaml")  # the name tells ultralytics the scale
    base = Path(ultralytics.__file__).parent / "cfg/models/11/yolo11.yaml"
    cfg.write_text(base.read_text().replace("nc: 80", f"nc: {nc}"))
    yolo = YOLO(str(cfg))
    net = yolo.model
    modules = dict(net.named_modules())
    bn_of = {id(m.conv): m.bn for m in modules.values() if hasattr(m, "conv") and hasattr(m, "bn")}
    convs = [n for n in graph.node if n.op_type == "Conv"]
    if len(convs) != sum(isinstance(m, torch.nn.Conv2d) for m in modules.values()):
        sys.exit(f"{onnx_path}: {len(convs)} convolutions, not those of yolo11n with {nc} classes")
    with torch.no_grad():
        for node in convs:
            segs = node.name.strip("/").split("/")[:-1]
            path = [segs[0]] + [
                s.rsplit(".", 1)[1] if "." in s and s.rsplit(".", 1)[0] == prev else s
                for prev, s in zip(segs, segs[1:])
            ]
            conv = modules.get(".".join(path))
            w = weights[node.input[1]]
            if conv is None or tuple(conv.weight.shape) != w.shape:
                sys.exit(f"{onnx_path}: {node.name} has no counterpart in yolo11n")
            conv.weight.copy_(torch.from_numpy(w))
            bias = torch.from_numpy(weights[node.input[2]]) if len(node.input) > 2 else None
            bn = bn_of.get(id(conv))
            if bn is not None:
                bn.weight.fill_(1.0)
                bn.running_mean.zero_()
                bn.running_var.fill_(1.0 - bn.eps)
                bn.bias.copy_(bias)
            elif bias is not None:
                conv.bias.copy_(bias)
    net.eval()
    session = onnxruntime.InferenceSession(onnx_path)
    inp = session.get_inputs()[0]
    x = torch.rand(*inp.shape)
    diff = np.abs(net(x)[0].detach().numpy() - session.run(None, {inp.name: x.numpy()})[0]).max()
    if diff > 1e-2:
        sys.exit(f"{onnx_path}: the checkpoint differs from the export by {diff}")
    yolo.save(out)
    return out


def train(a):
    import torch
    from ultralytics import YOLO, __version__, settings

    settings.update({"sync": False})
    torch.set_num_threads(a.threads)
    device = "0" if torch.cuda.is_available() else "cpu"
    if a.init:
        nc = len(yaml_names(a.data))
        Path(a.runs).mkdir(parents=True, exist_ok=True)
        model = YOLO(checkpoint_from_onnx(a.init, nc, str(Path(a.runs) / "init.pt")))
    else:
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
        pretrained=bool(a.init),
        amp=False,
        plots=False,
        close_mosaic=a.close_mosaic,
        warmup_epochs=a.warmup_epochs,
        seed=0,
        deterministic=True,
        project=a.runs,
        name="virtual_row",
        exist_ok=True,
        patience=1000,
        verbose=False,
    )
    trainer = model.trainer
    finish(a, Path(trainer.best), time.time() - t0, trainer.epoch + 1, trainer.epochs, device)


def yaml_names(data):
    """The class names of a data.yaml as `firmware_stub dataset` writes it (no yaml parser needed)."""
    lines = Path(data).read_text().splitlines()
    start = lines.index("names:") + 1
    return [l.split(":", 1)[1].strip() for l in lines[start:] if l.startswith("  ")]


def finish(a, best, train_s, epochs_run, epochs_planned, device):
    """Validates the best weights, exports them to ONNX and writes the summary."""
    import torch
    from ultralytics import YOLO, __version__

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
        "init": a.init,
        "warmup_epochs": a.warmup_epochs,
        "epochs_run": epochs_run,
        "epochs_planned": epochs_planned,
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
        "`tomato`, `sugarcane`, `goji`, `camellia`), "
        + (
            f"trained on from the weights of the previous model (`{Path(s['init']).name}`, itself trained "
            "from random initialisation on this repository's renders; `train_detector.py`'s "
            "`checkpoint_from_onnx`; no pretrained weights from elsewhere)"
            if s.get("init")
            else "trained from random initialisation (no pretrained weights)"
        )
        + " on renders of `firmware_stub dataset`, exported to ONNX (opset 17, input",
        f"`images` [1, 3, {s['export_hw'][0]}, {s['export_hw'][1]}], output [1, 8, N], no NMS inside: the v8/v11 layout",
        f"`perception::detect` reads). A 1280x720 frame letterboxes to it at gain {gain:.3f}.",
        "",
        "Remake it with `bash scripts/train_detector.sh` (variables and defaults at its top)"
        + (
            f"; this one went on from the model before it, as `INIT=models/virtual_row.onnx HOURS= "
            f"EPOCHS={s['epochs_run']} CLOSE_MOSAIC=1 WARMUP={s['warmup_epochs']} bash scripts/train_detector.sh` does."
            if s.get("init")
            else "."
        ),
        "",
        "| | |",
        "|---|---|",
        f"| training images | {env.get('IMAGES', '?')} at {env.get('WIDTH', '?')}x{env.get('HEIGHT', '?')}, `--crop all`, domains {env.get('DOMAINS', 'nominal')} (the images split evenly), scene seeds {env.get('TRAIN_SEED', '?')}-{int(env.get('TRAIN_SEED', 0)) + int(env.get('IMAGES', 1)) - 1} |",
        f"| validation images | {env.get('VAL_IMAGES', '?')}, scene seeds {env.get('VAL_SEED', '?')}-{int(env.get('VAL_SEED', 0)) + int(env.get('VAL_IMAGES', 1)) - 1} |",
        "| held-out (bench) | scene seeds below 100000 (`firmware_stub::dataset::TRAINING_SEEDS`); `harvester bench detect` refuses others |",
        f"| training | imgsz {s['imgsz']}, batch {s['batch']}, {s['epochs_run']} epochs"
        + (f" (warm-up {s['warmup_epochs']})" if s.get("init") else "")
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
            "| crop | images | targets | mAP50 | mAP50-95 | precision | recall | mask IoU |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for crop, c in bench["crops"].items():
            mask = f(c["mask_iou"]) if c.get("mask_iou") is not None else "-"
            lines.append(
                f"| {crop} | {c['images']} | {c['targets']} | {f(c['map50'])} | {f(c['map50_95'])} | "
                f"{f(c['precision'])} | {f(c['recall'])} | {mask} |"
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
    t.add_argument("--init", help="an ONNX export of yolo11n to go on training from (checkpoint_from_onnx)")
    t.add_argument("--warmup-epochs", type=float, default=3.0)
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
