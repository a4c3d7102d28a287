#!/usr/bin/env python3
"""OpenCV's stereoRectify, the reference of tests/tests/calib_rectify.rs.

Reads a JSON list of rigs on stdin ({K1, D1, K2, D2, R (row-major 3x3), T, size: [w, h], alpha}) and
prints, for each, R1 R2 P1 P2 Q (row-major) and the valid ROIs, computed with
cv2.stereoRectify(..., flags=CALIB_ZERO_DISPARITY, alpha=alpha).
"""
import json
import sys

import cv2
import numpy as np


def rectify(case):
    m = lambda v, r, c: np.array(v, dtype=np.float64).reshape(r, c)
    r1, r2, p1, p2, q, roi1, roi2 = cv2.stereoRectify(
        m(case["K1"], 3, 3), m(case["D1"], 1, 5), m(case["K2"], 3, 3), m(case["D2"], 1, 5),
        tuple(case["size"]), m(case["R"], 3, 3), m(case["T"], 3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=case["alpha"])
    return {"R1": r1.ravel().tolist(), "R2": r2.ravel().tolist(), "P1": p1.ravel().tolist(),
            "P2": p2.ravel().tolist(), "Q": q.ravel().tolist(), "roi1": list(roi1), "roi2": list(roi2),
            "opencv": cv2.__version__}


print(json.dumps([rectify(c) for c in json.load(sys.stdin)]))
