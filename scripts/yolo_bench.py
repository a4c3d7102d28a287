#!/usr/bin/env python3
"""Our whole detection step against ONNX Runtime's inference alone, on one core, same model and image.

Ours: `harvester detect --threads 1 --repeat N --json` (letterbox, inference through ONNX Runtime, decode
and NMS; the median of N runs after loading). Reference: the same ONNX Runtime from Python
(`InferenceSession.run` with one intra-op and one inter-op thread, on the letterboxed tensor, the median
of N runs after 3 warm-up runs) - inference only, no pre- or post-processing. Both are pinned to the same
core and run in alternating rounds, so that a busy machine slows both alike. Prints one line a model and
the ratio ours / reference of the medians, and of the fastest runs (the issue's target: <= 1.1).

    python3 scripts/yolo_bench.py [--model M.onnx ...] [--image IMG.png] [--runs 30] [--rounds 3] [--json]

Defaults: the ultralytics exports in ../shared/models where present (else the test fixtures), and a
1280x720 frame of the virtual row rendered by target/release/firmware_stub (else the test image).
Needs: pip install onnxruntime numpy; cargo build --release -p control -p firmware_stub.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))
import yolo_reference  # noqa: E402


def default_models():
    shared = ROOT.parent / "shared" / "models"
    names = ["yolo11n-fruit4-random.onnx", "yolo11n-seg-random.onnx", "yolov5n-orig-random.onnx"]
    if all((shared / n).is_file() for n in names):
        return [shared / n for n in names]
    fixtures = ROOT / "perception" / "tests" / "data" / "models"
    return [fixtures / n for n in ("det.onnx", "seg.onnx", "v5.onnx")]


def default_image(tmp):
    stub = ROOT / "target" / "release" / "firmware_stub"
    if stub.is_file():
        out = Path(tmp) / "render"
        subprocess.run([str(stub), "render", "--crop", "tomato", "--seed", "7", "--out", str(out)],
                       check=True, capture_output=True)
        return out / "left.png"
    return ROOT / "perception" / "tests" / "data" / "tomato_row_480x270.png"


def python_inference(model, tensor, runs, core):
    os.sched_setaffinity(0, {core})
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    sess = ort.InferenceSession(str(model), opts, providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    for _ in range(3):
        sess.run(None, {name: tensor})
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        sess.run(None, {name: tensor})
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3, min(times) * 1e3


def ours(harvester, model, image, runs, core):
    out = subprocess.run(
        ["taskset", "-c", str(core), str(harvester), "detect", "--model", str(model), "--image", str(image),
         "--threads", "1", "--repeat", str(runs + 3), "--json"],
        check=True, capture_output=True, text=True,
    )
    return json.loads(out.stdout)["timing_ms"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", action="append", type=Path)
    ap.add_argument("--image", type=Path)
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--core", type=int, default=0)
    ap.add_argument("--harvester", type=Path, default=ROOT / "target" / "release" / "harvester")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    if not a.harvester.is_file():
        sys.exit(f"{a.harvester}: build it first (cargo build --release -p control)")
    with tempfile.TemporaryDirectory() as tmp:
        image = a.image or default_image(tmp)
        img = yolo_reference.read_png(str(image))
        results = []
        for model in a.model or default_models():
            sess = ort.InferenceSession(str(model), providers=["CPUExecutionProvider"])
            shape = sess.get_inputs()[0].shape
            tensor, _ = yolo_reference.letterbox(img, int(shape[3]), int(shape[2]))
            del sess
            py, py_min, rs, stages = [], [], [], []
            for _ in range(a.rounds):
                med, low = python_inference(model, tensor, a.runs, a.core)
                py.append(med)
                py_min.append(low)
                t = ours(a.harvester, model, image, a.runs, a.core)
                rs.append(t["total"])
                stages.append(t)
            r = {
                "model": str(model),
                "image": f"{img.shape[1]}x{img.shape[0]}",
                "input": f"{shape[3]}x{shape[2]}",
                "onnxruntime_python_inference_ms": statistics.median(py),
                "ours_total_ms": statistics.median(rs),
                "ours_preprocess_ms": statistics.median(s["preprocess"] for s in stages),
                "ours_inference_ms": statistics.median(s["inference"] for s in stages),
                "ours_decode_ms": statistics.median(s["decode"] for s in stages),
                "ratio": statistics.median(rs) / statistics.median(py),
                # The fastest runs, least disturbed by other work on a shared machine.
                "ratio_of_fastest": min(t["total_min"] for t in stages) / min(py_min),
                "rounds_ratio": [x / y for x, y in zip(rs, py)],
            }
            results.append(r)
            if not a.json:
                print(f"{Path(r['model']).name:28} image {r['image']} input {r['input']}: "
                      f"onnxruntime (python, inference only) {r['onnxruntime_python_inference_ms']:.1f} ms, "
                      f"ours {r['ours_total_ms']:.1f} ms (preprocess {r['ours_preprocess_ms']:.1f}, "
                      f"inference {r['ours_inference_ms']:.1f}, decode {r['ours_decode_ms']:.2f}), "
                      f"ratio {r['ratio']:.3f} (fastest runs {r['ratio_of_fastest']:.3f})")
        if a.json:
            print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
