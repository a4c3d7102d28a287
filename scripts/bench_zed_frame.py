#!/usr/bin/env python3
"""A ZED 2 frame before matching, on one core: the 2560x720 side-by-side YUYV frame split and converted
to RGB and both eyes rectified, ours (drivers::camera::zed2::yuyv::split + perception's rectify_pair)
against OpenCV's cv2.cvtColor(COLOR_YUV2RGB_YUYV) + cv2.remap (bilinear, constant border, its
fixed-point maps from cv2.convertMaps) on the same maps, in one run; prints the ratio (ours /
OpenCV's time; at most 1 means ours is no slower).

Usage: python3 scripts/bench_zed_frame.py [--rounds R] [--iterations N] [--json]

Builds and runs perception's `bench_zed_frame` example, which writes the frame and our maps and
times our pipeline on one thread; OpenCV is timed on one thread too (cv2.setNumThreads(1)). The two
are timed in alternating rounds and compared by their best times, which a busy machine disturbs
least; the medians are printed too. It also checks that both give the same rectified images (mean
absolute difference in 8-bit levels; the YUV->RGB coefficients of the two differ in the last bit).
"""
import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

try:
    import cv2
    import numpy as np
except ImportError:
    # Debian's python3-opencv lives under /usr/bin/python3, which a pyenv python3 may hide.
    if sys.executable != "/usr/bin/python3" and os.path.exists("/usr/bin/python3"):
        os.execv("/usr/bin/python3", ["/usr/bin/python3", *sys.argv])
    sys.exit("bench_zed_frame.py: needs OpenCV's Python bindings (python3-opencv)")


def timed(fn, iterations):
    fn()
    times = []
    for _ in range(iterations):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    times.sort()
    return times[len(times) // 2], times[0]


def cpu_name():
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--iterations", type=int, default=20, help="timed frames a round")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.iterations < 1 or args.rounds < 1:
        sys.exit("--iterations and --rounds: at least 1")
    cv2.setNumThreads(1)
    env = dict(os.environ)
    subprocess.run(["cargo", "build", "--quiet", "--release", "-p", "perception",
                    "--example", "bench_zed_frame"], cwd=ROOT, check=True)
    target = Path(env.get("CARGO_TARGET_DIR", ROOT / "target"))
    exe = str(target / "release/examples/bench_zed_frame")
    with tempfile.TemporaryDirectory(prefix="bench_zed_frame") as tmp:
        run_ours = lambda: json.loads(subprocess.run(
            [exe, tmp, str(args.iterations)], env=env, check=True, capture_output=True,
            text=True).stdout)
        ours = run_ours()
        w, h = ours["width"], ours["height"]
        eye = w // 2
        frame = np.fromfile(f"{tmp}/frame.yuyv", dtype=np.uint8).reshape(h, w, 2)
        fixed = []
        for side in ("left", "right"):
            m = np.fromfile(f"{tmp}/map_{side}.f32", dtype="<f4").reshape(h, eye, 2)
            fixed.append(cv2.convertMaps(m, None, cv2.CV_16SC2))

        def opencv():
            rgb = cv2.cvtColor(frame, cv2.COLOR_YUV2RGB_YUYV)
            halves = (rgb[:, :eye], rgb[:, eye:])
            return [cv2.remap(img, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
                    for img, (m1, m2) in zip(halves, fixed)]

        theirs = opencv()
        diffs = []
        for side, img in zip(("left", "right"), theirs):
            mine = cv2.cvtColor(cv2.imread(f"{tmp}/ours_{side}.png", cv2.IMREAD_COLOR),
                                cv2.COLOR_BGR2RGB)
            diffs.append(float(np.mean(np.abs(mine.astype(np.int16) - img.astype(np.int16)))))
        o_best, o_med, c_best, c_med, o_split, c_cvt = [], [], [], [], [], []
        for _ in range(args.rounds):
            r = run_ours()
            o_best.append(r["best_s"])
            o_med.append(r["median_s"])
            o_split.append(r["split_best_s"])
            c_cvt.append(timed(lambda: cv2.cvtColor(frame, cv2.COLOR_YUV2RGB_YUYV), args.iterations)[1])
            med, best = timed(opencv, args.iterations)
            c_best.append(best)
            c_med.append(med)
    doc = {
        "cpu": cpu_name(),
        "frame": f"{w}x{h} YUYV",
        "ours_best_ms": min(o_best) * 1e3,
        "ours_median_ms": sorted(o_med)[len(o_med) // 2] * 1e3,
        "opencv_best_ms": min(c_best) * 1e3,
        "opencv_median_ms": sorted(c_med)[len(c_med) // 2] * 1e3,
        "ratio_best": min(o_best) / min(c_best),
        "ours_split_best_ms": min(o_split) * 1e3,
        "opencv_cvtcolor_best_ms": min(c_cvt) * 1e3,
        "mean_abs_diff": diffs,
        "opencv": cv2.__version__,
    }
    if args.json:
        print(json.dumps(doc))
    else:
        for k, v in doc.items():
            print(f"{k:>18}  {v}")


if __name__ == "__main__":
    main()
