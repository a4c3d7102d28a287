#!/usr/bin/env python3
"""OpenCV's hand-eye methods, the reference for handeye/tests/opencv_reference.rs and issue 7's note.

Usage: handeye_opencv_ref.py OUT_DIR   (needs pip opencv-python-headless >= 4.10 and numpy)

Writes two files:
  handeye_opencv_reference.json  noise-free station sets (eye-in-hand, eye-to-hand, near-half-turn and
      near-zero relative rotations) with the truth and what cv2.calibrateHandEye (Tsai, Park, Horaud,
      Andreff, Daniilidis) and cv2.calibrateRobotWorldHandEye (Shah, Li) return for each. The Rust test
      reads it, so CI needs no OpenCV.
  handeye_opencv_protocol.json   OpenCV's methods on issue 7's noisy protocol (100 seeds: 10 stations;
      20 stations with one mis-paired), the median error of a point 0.5 m in front of the camera and of
      the rotation, for the note. numpy draws its own noise, so the seeds differ from the Rust ones.

Conventions: a station is gripper -> base (g2b) and target -> camera (t2c), rotation row-major and
translation in metres. Eye-to-hand passes base -> gripper to calibrateHandEye (OpenCV's documented use)
and gripper -> base as calibrateRobotWorldHandEye's "base2gripper" argument, so that both return the
camera -> base transform (inverted for the latter).
"""
import json
import os
import sys

import cv2
import numpy as np

AXXB = [("tsai", cv2.CALIB_HAND_EYE_TSAI), ("park", cv2.CALIB_HAND_EYE_PARK),
        ("horaud", cv2.CALIB_HAND_EYE_HORAUD), ("andreff", cv2.CALIB_HAND_EYE_ANDREFF),
        ("daniilidis", cv2.CALIB_HAND_EYE_DANIILIDIS)]
AXZB = [("shah", cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH), ("li", cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI)]


def rot(v):
    return cv2.Rodrigues(np.asarray(v, float).reshape(3, 1))[0]


def pose(r, t):
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = np.ravel(t)
    return m


def inv(m):
    r, t = m[:3, :3], m[:3, 3]
    return pose(r.T, -r.T @ t)


def random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def view(rng, max_tilt_deg=40.0, max_roll_deg=90.0):
    """Camera -> target: looking at a 9x6 board of 25 mm squares from 0.35-0.6 m."""
    centre = np.array([0.1, 0.0625, 0.0])
    tilt = rng.uniform(0, np.radians(max_tilt_deg))
    az = rng.uniform(0, 2 * np.pi)
    dist = rng.uniform(0.35, 0.6)
    d = rot(np.array([np.cos(az), np.sin(az), 0.0]) * tilt) @ np.array([0, 0, -1.0])
    eye = centre + d * dist
    z = -d
    x0 = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = x0 - z * (z @ x0)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    roll = rng.uniform(-np.radians(max_roll_deg), np.radians(max_roll_deg))
    return pose(np.column_stack([x, y, z]) @ rot([0, 0, roll]), eye)


def truth(rng):
    x = pose(random_rotation(rng), rng.uniform(-0.1, 0.1, 3))
    w = pose(rot([0, 0, 0.3]), [0.6, -0.1, 0.05])
    return x, w


def eye_in_hand(rng, n, **kw):
    x, w = truth(rng)
    t2c = [inv(view(rng, **kw)) for _ in range(n)]
    g2b = [w @ inv(c) @ inv(x) for c in t2c]
    return g2b, t2c, x, w


def eye_to_hand(rng, n):
    """Camera fixed: X = camera -> base; board on the flange: W = target -> gripper."""
    x, _ = truth(rng)
    w = pose(random_rotation(rng), rng.uniform(-0.05, 0.05, 3))
    g2b, t2c = [], []
    for _ in range(n):
        c = inv(view(rng))                  # target -> camera
        g = x @ c @ inv(w)                  # X C = G W
        g2b.append(g)
        t2c.append(c)
    return g2b, t2c, x, w


def near_zero(rng, n):
    """Two stations whose orientations differ by 1e-5 rad, and one pair 0.5 deg apart."""
    g2b, t2c, x, w = eye_in_hand(rng, n)
    axis = np.array([1.0, 0.5, 0.2]) / np.linalg.norm([1.0, 0.5, 0.2])
    for k, angle in [(1, 1e-5), (3, np.radians(0.5))]:
        t2c[k] = pose(rot(axis * angle) @ t2c[0][:3, :3], t2c[0][:3, 3] + rng.uniform(-0.03, 0.03, 3))
        g2b[k] = w @ inv(t2c[k]) @ inv(x)
    return g2b, t2c, x, w


def split(ms):
    return [m[:3, :3].copy() for m in ms], [m[:3, 3].reshape(3, 1).copy() for m in ms]


def opencv(g2b, t2c, mode):
    hand = g2b if mode == "eye-in-hand" else [inv(g) for g in g2b]
    rh, th = split(hand)
    rc, tc = split(t2c)
    out = {}
    for name, flag in AXXB:
        r, t = cv2.calibrateHandEye(rh, th, rc, tc, method=flag)
        out[name] = {"X": pose(r, t)}
    # AX = ZB: world2cam = t2c, base2gripper = hand^-1; returns base2world (W^-1), gripper2cam (X^-1).
    rb, tb = split([inv(h) for h in hand])
    for name, flag in AXZB:
        r_bw, t_bw, r_gc, t_gc = cv2.calibrateRobotWorldHandEye(rc, tc, rb, tb, method=flag)
        out[name] = {"X": inv(pose(r_gc, t_gc)), "W": inv(pose(r_bw, t_bw))}
    return out


def as_json(m):
    return {"R": m[:3, :3].tolist(), "t": m[:3, 3].tolist()}


def errors(a, b):
    rd = np.degrees(np.arccos(np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2, -1, 1)))
    p = np.array([0, 0, 0.5, 1.0])
    return float(np.linalg.norm((a @ p - b @ p)[:3]) * 1e3), float(rd)


def reference():
    rng = np.random.default_rng(7)
    cases = []
    for name, mode, gen in [
        ("eye_in_hand", "eye-in-hand", lambda: eye_in_hand(rng, 10)),
        ("eye_to_hand", "eye-to-hand", lambda: eye_to_hand(rng, 10)),
        ("half_turns", "eye-in-hand", lambda: eye_in_hand(rng, 10, max_tilt_deg=60, max_roll_deg=180)),
        ("near_zero", "eye-in-hand", lambda: near_zero(rng, 8)),
    ]:
        g2b, t2c, x, w = gen()
        res = opencv(g2b, t2c, mode)
        case = {"name": name, "mode": mode,
                "stations": [{"g2b": as_json(g), "t2c": as_json(c)} for g, c in zip(g2b, t2c)],
                "truth": {"X": as_json(x), "W": as_json(w)}, "opencv": {}}
        for m, r in res.items():
            e = {"X": as_json(r["X"])}
            if "W" in r:
                e["W"] = as_json(r["W"])
            dx = np.abs(r["X"] - x).max()
            e["max_abs_diff_to_truth"] = float(dx)
            case["opencv"][m] = e
        cases.append(case)
    return {"opencv_version": cv2.__version__, "cases": cases}


def noisy(rng, m, rot_deg, trans_mm):
    return pose(rot(rng.normal(size=3) * np.radians(rot_deg)) @ m[:3, :3],
                m[:3, 3] + rng.normal(size=3) * trans_mm * 1e-3)


def protocol(n, mis_paired, seeds=100):
    per = {name: ([], []) for name, _ in AXXB + AXZB}
    rng = np.random.default_rng(2024 + n + int(mis_paired))
    for _ in range(seeds):
        g2b, t2c, x, w = eye_in_hand(rng, n + 1)
        if mis_paired:
            bad = int(rng.integers(n))
            t2c[bad] = t2c[n]
        g2b = [noisy(rng, g, 0.005, 0.05) for g in g2b[:n]]
        t2c = [noisy(rng, c, 0.25, 1.0) for c in t2c[:n]]
        for m, r in opencv(g2b, t2c, "eye-in-hand").items():
            p, d = errors(r["X"], x)
            per[m][0].append(p)
            per[m][1].append(d)
    return {m: {"median_point_error_mm": float(np.median(v[0])), "median_rotation_error_deg": float(np.median(v[1]))}
            for m, v in per.items()}


def main():
    out = sys.argv[1]
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(out, "handeye_opencv_reference.json"), "w") as f:
        json.dump(reference(), f, indent=1)
        f.write("\n")
    prot = {"opencv_version": cv2.__version__,
            "protocol": "eye-in-hand; 9x6 board, 25 mm; camera 0.35-0.6 m, tilt <= 40 deg, roll +-90 deg; "
                        "per-axis noise on target->camera 0.25 deg and 1 mm, on the robot 0.005 deg and 0.05 mm; "
                        "100 seeds; error of the point (0, 0, 0.5 m) in the camera frame after conversion",
            "10_stations": protocol(10, False),
            "20_stations_one_mis_paired": protocol(20, True)}
    with open(os.path.join(out, "handeye_opencv_protocol.json"), "w") as f:
        json.dump(prot, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
