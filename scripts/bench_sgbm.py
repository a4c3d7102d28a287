#!/usr/bin/env python3
"""Times our SGBM (`harvester disparity`) against OpenCV's StereoSGBM in 3-way mode, in one run.

The pair: 1280x720 cut from Middlebury's aloe (Debian opencv-doc, installed by
scripts/deps.d/calib.sh), colour, 128 disparities, block 5, the settings of
tests/tests/sgbm_aloe.rs (P1 = 8*3*25, P2 = 32*3*25, uniqueness 10, speckle 100/2,
disp12MaxDiff 1). Each side runs on 1 and on 2 threads (cv2.setNumThreads; RAYON_NUM_THREADS
for ours) and its median over --repeat runs is taken; ours is the matching time the command
reports (`seconds`: no file reading), OpenCV's the time of `compute()` after a warm-up call;
the two alternate run by run. Prints both medians and the ratio ours / OpenCV per thread count
(below 1.0: ours is faster), and the ratio of the fastest runs, under a header naming the CPU
(model, and whether it has AVX2 and AVX-512) and our SIMD path.

Our SGBM runs the widest SIMD path the CPU has (baseline SSE2, AVX2, AVX-512); --simd NAME
(baseline, avx2 or avx512) forces one by setting HARVESTER_SGBM_SIMD, which the matcher reads once
per process; a path the CPU lacks is an error.

Run with Debian's Python, which has cv2, after `cargo build --release -p control`:
    /usr/bin/python3 scripts/bench_sgbm.py [--harvester target/release/harvester] [--repeat 7]
        [--simd avx2]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

import cv2

SAMPLES = "/usr/share/doc/opencv-doc/examples/data"
WIDTH, HEIGHT, DISPARITIES, BLOCK = 1280, 720, 128, 5


def default_harvester():
    target = os.environ.get("CARGO_TARGET_DIR") or os.path.join(
        os.path.dirname(os.path.abspath(__file__)), "..", "target")
    return os.path.join(target, "release", "harvester")


def make_pair(folder):
    left = cv2.imread(os.path.join(SAMPLES, "aloeL.jpg"))
    right = cv2.imread(os.path.join(SAMPLES, "aloeR.jpg"))
    if left is None or right is None:
        sys.exit(f"cannot read the aloe pair in {SAMPLES}: install opencv-doc")
    top = (left.shape[0] - HEIGHT) // 2
    left, right = (im[top:top + HEIGHT, :WIDTH].copy() for im in (left, right))
    paths = os.path.join(folder, "left.png"), os.path.join(folder, "right.png")
    cv2.imwrite(paths[0], left)
    cv2.imwrite(paths[1], right)
    return left, right, paths


def opencv_matcher():
    return cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=DISPARITIES, blockSize=BLOCK,
        P1=8 * 3 * BLOCK * BLOCK, P2=32 * 3 * BLOCK * BLOCK, disp12MaxDiff=1,
        uniquenessRatio=10, speckleWindowSize=100, speckleRange=2,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)


def time_opencv_once(sgbm, left, right):
    start = time.perf_counter()
    disp = sgbm.compute(left, right)
    return time.perf_counter() - start, float((disp >= 0).mean())


def cpu():
    """The CPU's model name and which of AVX2 and AVX-512 (BW) it has, from /proc/cpuinfo."""
    model, flags = "unknown CPU", set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and model == "unknown CPU":
                    model = value.strip()
                elif key.strip() == "flags" and not flags:
                    flags = set(value.split())
    except OSError:
        pass
    simd = [name for name, flag in (("AVX2", "avx2"), ("AVX-512", "avx512bw")) if flag in flags]
    return f"{model} ({', '.join(simd) or 'no AVX2'})"


def time_ours_once(harvester, paths, threads, simd):
    env = dict(os.environ, RAYON_NUM_THREADS=str(threads))
    if simd:
        env["HARVESTER_SGBM_SIMD"] = simd
    cmd = [harvester, "disparity", "--left", paths[0], "--right", paths[1],
           "--max-disp", str(DISPARITIES), "--block", str(BLOCK), "--json"]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed: {out.stderr.strip()}")
    report = json.loads(out.stdout)
    return report["seconds"], report["valid_fraction"]


def bench(harvester, left, right, paths, threads, repeat, simd):
    """The two matchers alternate, so that a change in the machine's load hits both alike."""
    cv2.setNumThreads(threads)
    sgbm = opencv_matcher()
    sgbm.compute(left, right)
    cv_times, our_times = [], []
    for _ in range(repeat):
        t, cv_valid = time_opencv_once(sgbm, left, right)
        cv_times.append(t)
        t, our_valid = time_ours_once(harvester, paths, threads, simd)
        our_times.append(t)
    cv_s, our_s = statistics.median(cv_times), statistics.median(our_times)
    return dict(opencv_s=cv_s, ours_s=our_s, ratio=our_s / cv_s,
                ratio_of_minima=min(our_times) / min(cv_times),
                opencv_valid=cv_valid, ours_valid=our_valid)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--harvester", default=default_harvester())
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--simd", choices=("baseline", "avx2", "avx512"),
                    help="force our SIMD path (HARVESTER_SGBM_SIMD); default: the widest the CPU has")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    if not os.path.exists(args.harvester):
        sys.exit(f"{args.harvester}: not found; run cargo build --release -p control")
    with tempfile.TemporaryDirectory() as folder:
        left, right, paths = make_pair(folder)
        rows = {t: bench(args.harvester, left, right, paths, t, args.repeat, args.simd)
                for t in (1, 2)}
    if args.json:
        print(json.dumps(dict({f"threads_{t}": r for t, r in rows.items()},
                              cpu=cpu(), simd=args.simd or "best")))
        return
    print(f"SGBM {WIDTH}x{HEIGHT}, {DISPARITIES} disparities, block {BLOCK}, colour, "
          f"median of {args.repeat}; OpenCV {cv2.__version__} StereoSGBM 3-way")
    print(f"CPU: {cpu()}; our SIMD path: {args.simd or 'the widest the CPU has'}")
    for t, r in rows.items():
        print(f"{t} thread(s): ours {r['ours_s'] * 1e3:7.1f} ms  OpenCV {r['opencv_s'] * 1e3:7.1f} ms  "
              f"ratio {r['ratio']:.3f} (of minima {r['ratio_of_minima']:.3f})  "
              f"(valid ours {r['ours_valid']:.3f}, "
              f"OpenCV {r['opencv_valid']:.3f})")


if __name__ == "__main__":
    main()
