#!/usr/bin/env python3
"""Generates the small ONNX fixtures of perception::detect's tests: the four output layouts users export.

The exports in ../shared/models (10-13 MB each, random weights) are too big to commit, and with random
weights their scores sit below 0.01 and their NMS export returns only zero rows, so they cannot show that
a decoder keeps the right boxes. These graphs are under 64 kB each and carry the same inputs, outputs, layouts and
ultralytics metadata (`names`, `stride`, `imgsz`, `task`, `args`), with seeded weights chosen so that
scores spread over (0, 1) and neighbouring boxes overlap, and everything depends on the image:

- features at strides 8, 16, 32: AveragePool(stride) of the image, a 1x1 conv to 12 channels, tanh, a
  1x1 conv to the head's channels (the same pyramid of cells as YOLOv8/v11: N = sum (H/s)(W/s));
- v8/v11 detect `det.onnx`: [1, 4+nc, N]; cx, cy = cell centre + offsets, w, h = stride * 3 * sigmoid;
  class scores sigmoid, no objectness (nc = 4, input 256x320: rectangular, like `imgsz=[256, 320]`);
- v11-seg `seg.onnx`: [1, 4+nc+32, N] and prototypes [1, 32, H/4, W/4] (AveragePool 4, 1x1 conv, tanh);
- YOLOv5 `v5.onnx`: [1, 3N, 5+nc], three anchors a cell, objectness, no metadata (torch.onnx.export);
- NMS inside `nms.onnx`: [1, 300, 6] x1, y1, x2, y2, score, class from TopK over the best class score
  (ultralytics' export runs NMS there; the layout, which is what the decoder reads, is the same);
- `classifier.onnx` and `not_image.onnx`: no detectors, for the error paths.

    python3 scripts/yolo_fixtures.py perception/tests/data/models

Needs: pip install onnx numpy. Deterministic: the same files come out on every run.
"""

import sys
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

STRIDES = (8, 16, 32)
HIDDEN = 12
NM = 32
CLS_SCALE = 0.6


def cls_bias(nc):
    """Class logit bias: a few per cent of the cells pass conf 0.25, whatever the class count."""
    return -3.0 - 0.25 * np.log(nc)


class Graph:
    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)
        self.nodes, self.inits, self.n = [], [], 0

    def name(self, p):
        self.n += 1
        return f"{p}{self.n}"

    def const(self, arr, p="c"):
        n = self.name(p)
        self.inits.append(numpy_helper.from_array(np.asarray(arr), n))
        return n

    def op(self, kind, inputs, p=None, **attrs):
        out = self.name(p or kind.lower())
        self.nodes.append(helper.make_node(kind, inputs, [out], **attrs))
        return out

    def conv1x1(self, x, cin, cout, scale, bias=None):
        scale = np.broadcast_to(np.asarray(scale, np.float32), (cout,))[:, None, None, None]
        w = (self.rng.standard_normal((cout, cin, 1, 1)) * scale).astype(np.float32)
        b = np.zeros(cout, np.float32) if bias is None else np.asarray(bias, np.float32)
        return self.op("Conv", [x, self.const(w, "w"), self.const(b, "b")])


def features(g, img, stride):
    x = g.op("AveragePool", [img], kernel_shape=[stride, stride], strides=[stride, stride])
    x = g.op("Sub", [x, g.const(np.float32(0.45))])
    x = g.conv1x1(x, 3, HIDDEN, 6.0)
    return g.op("Tanh", [x])


def grid(h, w, stride):
    ys, xs = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    return ((xs.reshape(-1) + 0.5) * stride).astype(np.float32), ((ys.reshape(-1) + 0.5) * stride).astype(np.float32)


def anchor_free_head(g, img, in_h, in_w, nc, extra):
    """[1, 4 + nc + extra, N]: boxes cx, cy, w, h in input pixels, sigmoid class scores, raw extras."""
    parts = []
    for s in STRIDES:
        h, w = in_h // s, in_w // s
        f = features(g, img, s)
        y = g.conv1x1(f, HIDDEN, 4 + nc + extra, [0.3] * 4 + [CLS_SCALE] * nc + [1.0] * extra, [0] * 4 + [cls_bias(nc)] * nc + [0] * extra)
        y = g.op("Reshape", [y, g.const(np.array([1, 4 + nc + extra, h * w], np.int64))])
        off, size, cls, rest = (
            g.op("Slice", [y, g.const(np.array([a], np.int64)), g.const(np.array([b], np.int64)), g.const(np.array([1], np.int64))])
            for a, b in ((0, 2), (2, 4), (4, 4 + nc), (4 + nc, 4 + nc + extra))
        )
        gx, gy = grid(h, w, s)
        centre = g.const(np.stack([gx, gy])[None])
        xy = g.op("Add", [centre, g.op("Mul", [g.op("Tanh", [off]), g.const(np.float32(s))])])
        wh = g.op("Mul", [g.op("Sigmoid", [size]), g.const(np.float32(3 * s))])
        pieces = [xy, wh, g.op("Sigmoid", [cls])] + ([rest] if extra else [])
        parts.append(g.op("Concat", pieces, axis=1))
    return g.op("Concat", parts, axis=2)


def v5_head(g, img, in_h, in_w, nc):
    """[1, 3N, 5 + nc]: three anchors a cell, sigmoid objectness and class probabilities."""
    parts = []
    for s in STRIDES:
        h, w = in_h // s, in_w // s
        f = features(g, img, s)
        y = g.conv1x1(f, HIDDEN, 3 * (5 + nc), ([0.3] * 4 + [CLS_SCALE] * (1 + nc)) * 3, ([0] * 4 + [cls_bias(nc) / 2] * (1 + nc)) * 3)
        y = g.op("Reshape", [y, g.const(np.array([1, 3, 5 + nc, h * w], np.int64))])
        y = g.op("Transpose", [y], perm=[0, 1, 3, 2])  # [1, 3, hw, 5 + nc]
        off, size, probs = (
            g.op("Slice", [y, g.const(np.array([a], np.int64)), g.const(np.array([b], np.int64)), g.const(np.array([3], np.int64))])
            for a, b in ((0, 2), (2, 4), (4, 5 + nc))
        )
        gx, gy = grid(h, w, s)
        centre = g.const(np.stack([gx, gy], 1)[None, None])
        anchors = g.const((np.array([[1.0, 1.5], [2.0, 2.0], [3.0, 2.5]], np.float32) * s)[None, :, None, :])
        xy = g.op("Add", [centre, g.op("Mul", [g.op("Tanh", [off]), g.const(np.float32(s))])])
        wh = g.op("Mul", [g.op("Sigmoid", [size]), anchors])
        y = g.op("Concat", [xy, wh, g.op("Sigmoid", [probs])], axis=3)
        parts.append(g.op("Reshape", [y, g.const(np.array([1, 3 * h * w, 5 + nc], np.int64))]))
    return g.op("Concat", parts, axis=1)


def nms_head(g, head, nc, k):
    """[1, k, 6]: the k best candidates by their best class score, x1, y1, x2, y2, score, class."""
    t = g.op("Transpose", [head], perm=[0, 2, 1])  # [1, N, 4 + nc]
    sl = lambda a, b: g.op("Slice", [t, g.const(np.array([a], np.int64)), g.const(np.array([b], np.int64)), g.const(np.array([2], np.int64))])
    xy, wh, cls = sl(0, 2), sl(2, 4), sl(4, 4 + nc)
    half = g.op("Mul", [wh, g.const(np.float32(0.5))])
    xyxy = g.op("Concat", [g.op("Sub", [xy, half]), g.op("Add", [xy, half])], axis=2)
    score = g.op("ReduceMax", [cls], axes=[2], keepdims=0)  # [1, N]
    label = g.op("Cast", [g.op("ArgMax", [cls], axis=2, keepdims=0)], to=TensorProto.FLOAT)
    top = g.name("topk_v")
    idx = g.name("topk_i")
    g.nodes.append(helper.make_node("TopK", [score, g.const(np.array([k], np.int64))], [top, idx], axis=1))
    boxes = g.op("GatherElements", [xyxy, g.op("Expand", [g.op("Unsqueeze", [idx, g.const(np.array([2], np.int64))]), g.const(np.array([1, k, 4], np.int64))])], axis=1)
    lab = g.op("GatherElements", [label, idx], axis=1)
    u = lambda x: g.op("Unsqueeze", [x, g.const(np.array([2], np.int64))])
    return g.op("Concat", [boxes, u(top), u(lab)], axis=2)


def save(g, path, in_h, in_w, outputs, meta):
    img = helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, in_h, in_w])
    outs = []
    for i, (name, shape) in enumerate(outputs):
        g.nodes.append(helper.make_node("Identity", [name], [f"output{i}"]))
        outs.append(helper.make_tensor_value_info(f"output{i}", TensorProto.FLOAT, shape))
    graph = helper.make_graph(g.nodes, "main_graph", [img], outs, g.inits)
    model = helper.make_model(graph, producer_name="pytorch", opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    for k, v in meta.items():
        e = model.metadata_props.add()
        e.key, e.value = k, v
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, str(path))


def ultralytics_meta(names, task, in_h, in_w, nms=False):
    return {
        "description": "perception::detect test fixture (scripts/yolo_fixtures.py)",
        "author": "Ultralytics",
        "version": "8.4.190",
        "task": task,
        "batch": "1",
        "stride": "32",
        "imgsz": f"[{in_h}, {in_w}]",
        "names": repr(dict(enumerate(names))),
        "end2end": "False",
        "channels": "3",
        "args": repr({"batch": 1, "nms": True if nms else None, "dynamic": False, "opset": 17}),
    }


def cells(in_h, in_w):
    return sum((in_h // s) * (in_w // s) for s in STRIDES)


def main():
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "perception/tests/data/models")
    out.mkdir(parents=True, exist_ok=True)
    fruit = ["tomato", "sugarcane node", "goji", "camellia"]
    coco = [f"class{i}" for i in range(80)]

    g = Graph(1)
    h, w = 256, 320
    head = anchor_free_head(g, "images", h, w, len(fruit), 0)
    save(g, out / "det.onnx", h, w, [(head, [1, 4 + len(fruit), cells(h, w)])], ultralytics_meta(fruit, "detect", h, w))

    g = Graph(2)
    h = w = 320
    head = anchor_free_head(g, "images", h, w, len(coco), NM)
    p = g.op("AveragePool", ["images"], kernel_shape=[4, 4], strides=[4, 4])
    p = g.op("Tanh", [g.conv1x1(g.op("Sub", [p, g.const(np.float32(0.45))]), 3, NM, 8.0)])
    save(
        g, out / "seg.onnx", h, w,
        [(head, [1, 4 + len(coco) + NM, cells(h, w)]), (p, [1, NM, h // 4, w // 4])],
        ultralytics_meta(coco, "segment", h, w),
    )

    g = Graph(3)
    head = v5_head(g, "images", h, w, len(coco))
    save(g, out / "v5.onnx", h, w, [(head, [1, 3 * cells(h, w), 5 + len(coco)])], {})

    g = Graph(4)
    head = anchor_free_head(g, "images", h, w, len(coco), 0)
    save(g, out / "nms.onnx", h, w, [(nms_head(g, head, len(coco), 300), [1, 300, 6])], ultralytics_meta(coco, "detect", h, w, nms=True))
    # Two files that are no detectors, for the error paths: a classifier ([1, 10] scores of a
    # 64x64 image) and a model whose input is no image (a sequence of 16 numbers).
    g = Graph(5)
    pooled = g.op("GlobalAveragePool", ["images"])
    logits = g.op("Flatten", [g.conv1x1(pooled, 3, 10, 1.0)])
    save(g, out / "classifier.onnx", 64, 64, [(logits, [1, 10])], {})
    g = Graph(6)
    seq = helper.make_tensor_value_info("tokens", TensorProto.FLOAT, [1, 16])
    y = g.op("Mul", ["tokens", g.const(np.float32(2.0))])
    g.nodes.append(helper.make_node("Identity", [y], ["output0"]))
    graph = helper.make_graph(g.nodes, "main_graph", [seq], [helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, 16])], g.inits)
    model = helper.make_model(graph, producer_name="pytorch", opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, str(out / "not_image.onnx"))
    for f in sorted(out.glob("*.onnx")):
        print(f, f.stat().st_size)


if __name__ == "__main__":
    main()
