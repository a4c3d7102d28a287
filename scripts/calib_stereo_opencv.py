#!/usr/bin/env python3
"""OpenCV's stereo calibration of image pairs, the reference for tests/tests/calib_stereo.rs.

Usage: calib_stereo_opencv.py COLSxROWS SQUARE LEFT... -- RIGHT...

As OpenCV's stereo_calib sample: findChessboardCorners (adaptive threshold, normalise image),
cornerSubPix (11x11 window, 30 iterations, eps 0.01), then cv2.calibrateCamera for each camera and
cv2.stereoCalibrate with CALIB_FIX_INTRINSIC, and the sample's mean epipolar error. Prints one
JSON object.
"""
import json
import sys

import cv2
import numpy as np


def main():
    cols, rows = (int(v) for v in sys.argv[1].lower().split("x"))
    square = float(sys.argv[2])
    rest = sys.argv[3:]
    split = rest.index("--")
    lefts, rights = rest[:split], rest[split + 1:]
    obj = np.zeros((rows * cols, 3), np.float32)
    obj[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 30, 0.01)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    pts = {"l": [], "r": []}
    size = None
    for lf, rf in zip(lefts, rights):
        found = []
        for f in (lf, rf):
            img = cv2.imread(f, cv2.IMREAD_GRAYSCALE)
            size = img.shape[::-1]
            ok, c = cv2.findChessboardCorners(img, (cols, rows), flags=flags)
            if ok:
                c = cv2.cornerSubPix(img, c, (11, 11), (-1, -1), crit)
            found.append(c if ok else None)
        if found[0] is not None and found[1] is not None:
            pts["l"].append(found[0])
            pts["r"].append(found[1])
    objs = [obj] * len(pts["l"])
    out = {"pairs": len(objs)}
    cams = {}
    for side, name in (("l", "left"), ("r", "right")):
        rms, k, d, _, _ = cv2.calibrateCamera(objs, pts[side], size, None, None)
        cams[side] = (k, d)
        out[name] = {"rms": rms, "fx": k[0, 0], "fy": k[1, 1], "cx": k[0, 2], "cy": k[1, 2],
                     "dist": d.ravel()[:5].tolist()}
    (k1, d1), (k2, d2) = cams["l"], cams["r"]
    rms, _, _, _, _, r, t, _, _ = cv2.stereoCalibrate(
        objs, pts["l"], pts["r"], k1, d1, k2, d2, size, flags=cv2.CALIB_FIX_INTRINSIC,
        criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-5))
    f = np.linalg.inv(k2).T @ np.array([[0, -t[2, 0], t[1, 0]], [t[2, 0], 0, -t[0, 0]],
                                        [-t[1, 0], t[0, 0], 0]]) @ r @ np.linalg.inv(k1)
    err, n = 0.0, 0
    for pl, pr in zip(pts["l"], pts["r"]):
        ul = cv2.undistortPoints(pl, k1, d1, P=k1)
        ur = cv2.undistortPoints(pr, k2, d2, P=k2)
        ll = cv2.computeCorrespondEpilines(ul, 1, f).reshape(-1, 3)
        lr = cv2.computeCorrespondEpilines(ur, 2, f).reshape(-1, 3)
        ul, ur = ul.reshape(-1, 2), ur.reshape(-1, 2)
        err += np.sum(np.abs(ur[:, 0] * ll[:, 0] + ur[:, 1] * ll[:, 1] + ll[:, 2]))
        err += np.sum(np.abs(ul[:, 0] * lr[:, 0] + ul[:, 1] * lr[:, 1] + lr[:, 2]))
        n += len(ul)
    out.update({"epipolar_err_px": float(err / n), "rms_px": rms, "R": r.tolist(), "T": t.ravel().tolist(),
                "baseline": float(np.linalg.norm(t))})
    print(json.dumps(out))


if __name__ == "__main__":
    main()
