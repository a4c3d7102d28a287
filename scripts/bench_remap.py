#!/usr/bin/env python3
"""Remap of a 1280x720 RGB pair: ours (perception::Rectification::rectify_pair) against OpenCV's
cv2.remap (bilinear, constant black border) on the same maps, in one run; prints the ratio.

Usage: python3 scripts/bench_remap.py [--rounds R] [--iterations N] [--threads T] [--json]

Builds and runs perception's `bench_remap` example (the simulated ZED 2 rig, a textured pair),
which writes the pair, our maps as CV_32FC2 and our rectified pair, and times rectify_pair. OpenCV
then times cv2.remap of both images with those maps as given (float) and converted once to its
fixed-point CV_16SC2 + CV_16UC1 tables (cv2.convertMaps, its fast path, the like of our
precomputed integer maps); the ratio is ours / OpenCV's fixed-point time (below 1: ours is faster).
It also checks that both remaps give the same images (mean absolute difference, 8-bit levels).
--threads sets both rayon's and OpenCV's thread count (default: all cores for both). The two are
timed in alternating rounds and compared by their best times, which a busy machine disturbs least;
the medians are printed too.
"""
import argparse
import json
import os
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
    sys.exit("bench_remap.py: needs OpenCV's Python bindings (python3-opencv)")


def timed(fn, iterations):
    fn()
    times = []
    for _ in range(iterations):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    times.sort()
    return times[len(times) // 2], times[0]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--iterations", type=int, default=20, help="timed remaps a round")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=0, help="0: all cores")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    env = dict(os.environ)
    if args.threads > 0:
        env["RAYON_NUM_THREADS"] = str(args.threads)
        cv2.setNumThreads(args.threads)
    subprocess.run(["cargo", "build", "--quiet", "--release", "-p", "perception",
                    "--example", "bench_remap"], cwd=ROOT, check=True)
    target = Path(env.get("CARGO_TARGET_DIR", ROOT / "target"))
    exe = str(target / "release/examples/bench_remap")
    with tempfile.TemporaryDirectory(prefix="bench_remap") as tmp:
        run_ours = lambda: json.loads(subprocess.run(
            [exe, tmp, str(args.iterations)], env=env, check=True, capture_output=True,
            text=True).stdout)
        ours = run_ours()
        w, h = ours["width"], ours["height"]
        imgs, maps, fixed, diffs = [], [], [], []
        for side in ("left", "right"):
            imgs.append(cv2.imread(f"{tmp}/{side}.png", cv2.IMREAD_COLOR))
            m = np.fromfile(f"{tmp}/map_{side}.f32", dtype="<f4").reshape(h, w, 2)
            maps.append(m)
            fixed.append(cv2.convertMaps(m, None, cv2.CV_16SC2))
        def remap_float():
            return [cv2.remap(i, m, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
                    for i, m in zip(imgs, maps)]
        def remap_fixed():
            return [cv2.remap(i, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
                    for i, (m1, m2) in zip(imgs, fixed)]
        rounds = {"ours": [], "fixed": [], "float": []}
        for _ in range(args.rounds):
            r = run_ours()
            rounds["ours"].append((r["median_s"], r["best_s"]))
            rounds["fixed"].append(timed(remap_fixed, args.iterations))
            rounds["float"].append(timed(remap_float, args.iterations))
        best = {k: min(b for _, b in v) for k, v in rounds.items()}
        median = {k: sorted(m for m, _ in v)[len(v) // 2] for k, v in rounds.items()}
        for side, img in zip(("left", "right"), remap_fixed()):
            mine = cv2.imread(f"{tmp}/ours_{side}.png", cv2.IMREAD_COLOR)
            diffs.append(float(np.mean(np.abs(mine.astype(np.int16) - img.astype(np.int16)))))
    result = {
        "size": [w, h],
        "rounds": args.rounds,
        "iterations": args.iterations,
        "ours_threads": ours["threads"],
        "opencv": cv2.__version__,
        "opencv_threads": cv2.getNumThreads(),
        "best_s": best,
        "median_s": median,
        "ratio_vs_fixed": best["ours"] / best["fixed"],
        "ratio_vs_float": best["ours"] / best["float"],
        "median_ratio_vs_fixed": median["ours"] / median["fixed"],
        "mean_abs_diff_levels": diffs,
    }
    if args.json:
        print(json.dumps(result))
        return
    n = args.rounds * args.iterations
    print(f"remap of a {w}x{h} RGB pair, best (median) of {n} in {args.rounds} alternating rounds:")
    print(f"  ours, rayon {ours['threads']} threads:   {best['ours'] * 1e3:8.3f} ms "
          f"({median['ours'] * 1e3:.3f})")
    print(f"  OpenCV {cv2.__version__}, {cv2.getNumThreads()} threads, fixed-point maps: "
          f"{best['fixed'] * 1e3:8.3f} ms ({median['fixed'] * 1e3:.3f})")
    print(f"  OpenCV {cv2.__version__}, float maps:   {best['float'] * 1e3:8.3f} ms "
          f"({median['float'] * 1e3:.3f})")
    print(f"  ratio ours / OpenCV: {result['ratio_vs_fixed']:.3f} (fixed-point maps), "
          f"{result['ratio_vs_float']:.3f} (float maps); of the medians "
          f"{result['median_ratio_vs_fixed']:.3f}")
    print(f"  mean |ours - OpenCV|: {diffs[0]:.3f} / {diffs[1]:.3f} levels (left / right)")


if __name__ == "__main__":
    main()
