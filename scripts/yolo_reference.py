#!/usr/bin/env python3
"""Reference YOLO decoder over ONNX Runtime's raw outputs, for perception::detect's tests.

Written from the ultralytics post-processing it mirrors (ultralytics/utils/ops.py and nms.py:
LetterBox, non_max_suppression, scale_boxes, process_mask_native), in plain numpy, independently of the
Rust decoder; perception/tests/detect_reference.rs runs it in the same run and compares.

    python3 scripts/yolo_reference.py --model M.onnx --image IMG.png [--conf C] [--iou I] [--max-det K]

prints one JSON object: {"layout", "classes", "letterbox": {...}, "detections": [{"class", "score",
"box": [x1, y1, x2, y2], "mask": {"x0", "y0", "width", "height", "runs"}}]} in original image pixels,
masks as run lengths over the box's pixel region (row-major, starting with a run of zeros).
Needs: pip install onnxruntime numpy (scripts/deps.d/onnx.sh).
"""

import argparse
import ast
import json
import struct
import sys
import zlib

import numpy as np
import onnxruntime as ort

PAD = 114
# ultralytics non_max_suppression: boxes of different classes never overlap after this offset.
MAX_WH = 7680.0


def read_png(path):
    """8-bit grey, RGB or RGBA, non-interlaced PNG -> HxWx3 uint8 (no imaging package in the pyenv)."""
    with open(path, "rb") as f:
        data = f.read()
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        sys.exit(f"{path}: not a PNG file")
    pos, idat, header = 8, [], None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind = data[pos + 4 : pos + 8]
        body = data[pos + 8 : pos + 8 + length]
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat.append(body)
        pos += 12 + length
    width, height, depth, colour, _, _, interlace = header
    channels = {0: 1, 2: 3, 6: 4}.get(colour)
    if depth != 8 or channels is None or interlace:
        sys.exit(f"{path}: only 8-bit grey/RGB/RGBA non-interlaced PNG is read here")
    raw = zlib.decompress(b"".join(idat))
    stride = width * channels
    out = np.zeros((height, stride), dtype=np.uint8)
    prev = np.zeros(stride, dtype=np.int32)
    for y in range(height):
        ftype = raw[y * (stride + 1)]
        line = np.frombuffer(raw, dtype=np.uint8, count=stride, offset=y * (stride + 1) + 1).astype(np.int32)
        if ftype == 0:
            cur = line
        elif ftype == 2:
            cur = (line + prev) & 255
        else:
            cur = np.zeros(stride, dtype=np.int32)
            for i in range(stride):
                a = cur[i - channels] if i >= channels else 0
                b = prev[i]
                c = prev[i - channels] if i >= channels else 0
                if ftype == 1:
                    pred = a
                elif ftype == 3:
                    pred = (a + b) >> 1
                else:  # Paeth
                    p = a + b - c
                    pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                    pred = a if pa <= pb and pa <= pc else (b if pb <= pc else c)
                cur[i] = (line[i] + pred) & 255
        out[y] = cur
        prev = cur
    img = out.reshape(height, width, channels)
    if channels == 1:
        img = np.repeat(img, 3, axis=2)
    return img[:, :, :3]


def resize_bilinear(img, new_w, new_h):
    """Bilinear resize with pixel centres aligned (cv2 INTER_LINEAR / align_corners=False), rounded to u8."""
    h, w, _ = img.shape
    src = img.astype(np.float32)

    def taps(n_out, n_in):
        x = (np.arange(n_out, dtype=np.float32) + np.float32(0.5)) * np.float32(n_in / n_out) - np.float32(0.5)
        x = np.maximum(x, np.float32(0.0))
        i0 = np.floor(x).astype(np.int64)
        i0 = np.minimum(i0, n_in - 1)
        i1 = np.minimum(i0 + 1, n_in - 1)
        f = (x - i0).astype(np.float32)
        return i0, i1, f

    x0, x1, fx = taps(new_w, w)
    y0, y1, fy = taps(new_h, h)
    fx = fx[None, :, None]
    top = src[y0][:, x0] * (np.float32(1) - fx) + src[y0][:, x1] * fx
    bot = src[y1][:, x0] * (np.float32(1) - fx) + src[y1][:, x1] * fx
    fy = fy[:, None, None]
    out = top * (np.float32(1) - fy) + bot * fy
    return np.clip(np.floor(out + np.float32(0.5)), 0, 255).astype(np.uint8)


def letterbox(img, in_w, in_h):
    """ultralytics LetterBox(auto=False, center=True): aspect kept, centred, padded with 114."""
    h, w, _ = img.shape
    gain = min(in_h / h, in_w / w)
    new_w, new_h = int(round(w * gain)), int(round(h * gain))
    dw, dh = (in_w - new_w) / 2, (in_h - new_h) / 2
    left, top = int(round(dw - 0.1)), int(round(dh - 0.1))
    resized = img if (new_w, new_h) == (w, h) else resize_bilinear(img, new_w, new_h)
    canvas = np.full((in_h, in_w, 3), PAD, dtype=np.uint8)
    canvas[top : top + new_h, left : left + new_w] = resized
    tensor = canvas.astype(np.float32).transpose(2, 0, 1)[None] / np.float32(255.0)
    return np.ascontiguousarray(tensor), {"gain": gain, "left": left, "top": top, "width": new_w, "height": new_h}


def metadata(sess):
    meta = sess.get_modelmeta().custom_metadata_map
    names = ast.literal_eval(meta["names"]) if "names" in meta else None
    args = ast.literal_eval(meta["args"]) if "args" in meta else {}
    nms = meta.get("end2end") == "True" or bool(args.get("nms"))
    return names, meta.get("task"), nms


def nms(boxes, scores, classes, iou_thres):
    """Greedy class-aware NMS (torchvision.ops.nms on class-offset boxes); indices by descending score."""
    off = boxes + classes[:, None].astype(np.float64) * MAX_WH
    order = np.argsort(-scores, kind="stable")
    keep = []
    suppressed = np.zeros(len(order), dtype=bool)
    area = (off[:, 2] - off[:, 0]) * (off[:, 3] - off[:, 1])
    for oi, i in enumerate(order):
        if suppressed[oi]:
            continue
        keep.append(i)
        rest = order[oi + 1 :]
        xx1 = np.maximum(off[i, 0], off[rest, 0])
        yy1 = np.maximum(off[i, 1], off[rest, 1])
        xx2 = np.minimum(off[i, 2], off[rest, 2])
        yy2 = np.minimum(off[i, 3], off[rest, 3])
        inter = np.clip(xx2 - xx1, 0, None) * np.clip(yy2 - yy1, 0, None)
        iou = inter / (area[i] + area[rest] - inter)
        suppressed[oi + 1 :] |= iou > iou_thres
    return np.array(keep, dtype=np.int64)


def xywh2xyxy(b):
    return np.stack([b[:, 0] - b[:, 2] / 2, b[:, 1] - b[:, 3] / 2, b[:, 0] + b[:, 2] / 2, b[:, 1] + b[:, 3] / 2], 1)


def runs_of(bits):
    flat = bits.reshape(-1).astype(np.int8)
    change = np.flatnonzero(np.diff(flat)) + 1
    edges = np.concatenate([[0], change, [flat.size]])
    runs = np.diff(edges).tolist()
    if flat.size and flat[0]:
        runs = [0] + runs
    return runs


def native_mask(coeffs, protos, box, lb, in_w, in_h, img_w, img_h):
    """process_mask_native: logits = coeffs . protos, sampled bilinearly at each original pixel's
    centre through the inverse letterbox, cropped to the box (pixel index in [x1, x2)), logit > 0."""
    c, mh, mw = protos.shape
    x1, y1, x2, y2 = box
    px0, py0 = max(int(np.ceil(x1)), 0), max(int(np.ceil(y1)), 0)
    px1, py1 = min(int(np.ceil(x2)), img_w), min(int(np.ceil(y2)), img_h)
    if px1 <= px0 or py1 <= py0:
        return {"x0": px0, "y0": py0, "width": 0, "height": 0, "runs": []}
    sx, sy = mw / in_w, mh / in_h
    xs = (np.arange(px0, px1, dtype=np.float64) + 0.5) * lb["gain"] + lb["left"]
    ys = (np.arange(py0, py1, dtype=np.float64) + 0.5) * lb["gain"] + lb["top"]
    u = np.clip(xs * sx - 0.5, 0, mw - 1)
    v = np.clip(ys * sy - 0.5, 0, mh - 1)
    u0 = np.floor(u).astype(np.int64)
    v0 = np.floor(v).astype(np.int64)
    u1, v1 = np.minimum(u0 + 1, mw - 1), np.minimum(v0 + 1, mh - 1)
    fu, fv = u - u0, v - v0
    ru0, ru1 = u0.min(), u1.max()
    rv0, rv1 = v0.min(), v1.max()
    logit = np.tensordot(coeffs.astype(np.float64), protos[:, rv0 : rv1 + 1, ru0 : ru1 + 1].astype(np.float64), 1)
    a = logit[v0 - rv0][:, u0 - ru0]
    b = logit[v0 - rv0][:, u1 - ru0]
    cc = logit[v1 - rv0][:, u0 - ru0]
    d = logit[v1 - rv0][:, u1 - ru0]
    fu, fv = fu[None, :], fv[:, None]
    val = (a * (1 - fu) + b * fu) * (1 - fv) + (cc * (1 - fu) + d * fu) * fv
    bits = val > 0
    return {"x0": px0, "y0": py0, "width": px1 - px0, "height": py1 - py0, "runs": runs_of(bits)}


def decode(outputs, names, nms_inside, in_w, in_h, conf, iou, max_det):
    out = outputs[0][0]
    protos = outputs[1][0] if len(outputs) > 1 else None
    nc = len(names) if names is not None else None
    rows, cols = out.shape
    if protos is not None:
        layout = "segment"
        nm = protos.shape[0]
        pred = out.T
        boxes, cls, coeffs = pred[:, :4], pred[:, 4 : rows - nm], pred[:, rows - nm :]
        nc = cls.shape[1]
    elif cols == 6 and (nms_inside or nc != 1):
        layout = "nms"
        keep = out[:, 4] > conf
        d = out[keep][:max_det]
        return layout, nc, d[:, :4].astype(np.float64), d[:, 4], d[:, 5].astype(np.int64), None, None
    elif rows < cols:
        layout = "v8"
        pred = out.T
        boxes, cls, coeffs = pred[:, :4], pred[:, 4:], None
        nc = cls.shape[1]
    else:
        layout = "v5"
        pred = out
        boxes, obj = pred[:, :4], pred[:, 4]
        cand = obj > conf
        boxes, cls = boxes[cand], pred[cand, 5:] * obj[cand, None]
        coeffs = None
        nc = cls.shape[1]
    classes = cls.argmax(1)
    scores = cls[np.arange(len(cls)), classes]
    keep = scores > conf
    boxes, scores, classes = boxes[keep], scores[keep], classes[keep]
    if coeffs is not None:
        coeffs = coeffs[keep]
    xyxy = xywh2xyxy(boxes.astype(np.float64))
    k = nms(xyxy, scores.astype(np.float64), classes, iou)[:max_det]
    return layout, nc, xyxy[k], scores[k], classes[k], (coeffs[k] if coeffs is not None else None), protos


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--image", required=True)
    ap.add_argument("--conf", type=float, default=0.25)
    ap.add_argument("--iou", type=float, default=0.7)
    ap.add_argument("--max-det", type=int, default=300)
    a = ap.parse_args()

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    sess = ort.InferenceSession(a.model, opts, providers=["CPUExecutionProvider"])
    inp = sess.get_inputs()[0]
    in_h, in_w = int(inp.shape[2]), int(inp.shape[3])
    names, _task, nms_inside = metadata(sess)
    img = read_png(a.image)
    img_h, img_w, _ = img.shape
    tensor, lb = letterbox(img, in_w, in_h)
    outputs = sess.run(None, {inp.name: tensor})
    layout, nc, boxes, scores, classes, coeffs, protos = decode(
        outputs, names, nms_inside, in_w, in_h, a.conf, a.iou, a.max_det
    )
    dets = []
    for i in range(len(scores)):
        b = boxes[i].copy()
        box_in = b.copy()
        b[[0, 2]] = (b[[0, 2]] - lb["left"]) / lb["gain"]
        b[[1, 3]] = (b[[1, 3]] - lb["top"]) / lb["gain"]
        b[[0, 2]] = np.clip(b[[0, 2]], 0, img_w)
        b[[1, 3]] = np.clip(b[[1, 3]], 0, img_h)
        det = {"class": int(classes[i]), "score": float(scores[i]), "box": [float(x) for x in b]}
        if coeffs is not None:
            det["box_input"] = [float(x) for x in box_in]
            det["mask"] = native_mask(coeffs[i], protos, b, lb, in_w, in_h, img_w, img_h)
        dets.append(det)
    print(json.dumps({"layout": layout, "classes": nc, "letterbox": lb, "detections": dets}))


if __name__ == "__main__":
    main()
