#!/usr/bin/env python3
"""Generates the tiny ONNX fixtures of perception::stereo_model's tests: graphs that meet (or break) the
stereo-model contract with outputs the tests know exactly, in place of a CREStereo / RAFT-Stereo export
(hundreds of MB, and no known disparity to check against).

- `ramp_fixed.onnx`: inputs `right`, `left` (in that graph order: the names decide), float32
  [1, 3, 24, 40]; output `disparity` [1, 1, 24, 40] = RAMP_A + RAMP_B * u at model column u, whatever the
  images (they enter multiplied by 0). A band is resized to 40 x 24 for it, so the map back in the band
  checks the resize and the width-ratio scaling: at band column x of a band W wide,
  d = (W / 40) * (RAMP_A + RAMP_B * ((x + 0.5) * 40 / W - 0.5)).
- `red_dynamic.onnx`: inputs `right`, `left`, [1, 3, H, W] dynamic; output [1, H, W] = the left
  image's red plane (+ 0 * the right's): the layout (planar RGB, row-major, which input is left) and
  the padding to a multiple of 32, cropped back.
- `flow_dynamic.onnx`: RAFT-style inputs `image1`, `image2` (no names the contract knows: the first is
  left), [1, 3, H, W] dynamic, metadata `harvester.input_scale` = "1/255"; output `flow` [1, 2, H, W]:
  channel 0 = -64 * red(image1) (disparity = -flow_x = 64 * red / 255), channel 1 = green(image1).
- `one_input.onnx` (one input) and `wrong_output.onnx` (output [1, 3, 24, 40]): not stereo models.

    python3 scripts/make_stereo_fixture.py perception/tests/fixtures/stereo

Needs: pip install onnx numpy (scripts/deps.d/onnx.sh). Deterministic: the same bytes on every run.
"""

import sys
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

H, W = 24, 40
RAMP_A, RAMP_B = 5.0, 0.005


def const(name, arr, inits):
    inits.append(numpy_helper.from_array(np.asarray(arr), name))
    return name


def image_input(name, h, w):
    return helper.make_tensor_value_info(name, TensorProto.FLOAT, [1, 3, h, w])


def channel(src, c, out, nodes, inits):
    """src[:, c:c+1] as `out`, [1, 1, H, W]."""
    s = const(f"{out}_s", np.array([c], np.int64), inits)
    e = const(f"{out}_e", np.array([c + 1], np.int64), inits)
    a = const(f"{out}_a", np.array([1], np.int64), inits)
    nodes.append(helper.make_node("Slice", [src, s, e, a], [out]))
    return out


def save(path, nodes, inits, inputs, outputs, meta=None):
    graph = helper.make_graph(nodes, path.stem, inputs, outputs, inits)
    model = helper.make_model(graph, producer_name="make_stereo_fixture", opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    for k, v in (meta or {}).items():
        e = model.metadata_props.add()
        e.key, e.value = k, v
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


def ramp_fixed(out):
    nodes, inits = [], []
    zero = const("zero", np.array(0.0, np.float32), inits)
    channel("left", 0, "lr", nodes, inits)
    channel("right", 0, "rr", nodes, inits)
    nodes.append(helper.make_node("Add", ["lr", "rr"], ["both"]))
    nodes.append(helper.make_node("Mul", ["both", zero], ["nothing"]))
    ramp = (RAMP_A + RAMP_B * np.arange(W, dtype=np.float32)).astype(np.float32).reshape(1, 1, 1, W)
    const("ramp", ramp, inits)
    nodes.append(helper.make_node("Add", ["nothing", "ramp"], ["disparity"]))
    save(
        out / "ramp_fixed.onnx",
        nodes,
        inits,
        [image_input("right", H, W), image_input("left", H, W)],
        [helper.make_tensor_value_info("disparity", TensorProto.FLOAT, [1, 1, H, W])],
    )


def red_dynamic(out):
    nodes, inits = [], []
    zero = const("zero", np.array(0.0, np.float32), inits)
    axis = const("axis", np.array([1], np.int64), inits)
    channel("left", 0, "lr", nodes, inits)
    channel("right", 0, "rr", nodes, inits)
    nodes.append(helper.make_node("Mul", ["rr", zero], ["nothing"]))
    nodes.append(helper.make_node("Add", ["lr", "nothing"], ["red"]))
    nodes.append(helper.make_node("Squeeze", ["red", axis], ["disparity"]))
    save(
        out / "red_dynamic.onnx",
        nodes,
        inits,
        [image_input("right", "H", "W"), image_input("left", "H", "W")],
        [helper.make_tensor_value_info("disparity", TensorProto.FLOAT, [1, "H", "W"])],
    )


def flow_dynamic(out):
    nodes, inits = [], []
    zero = const("zero", np.array(0.0, np.float32), inits)
    gain = const("gain", np.array(-64.0, np.float32), inits)
    channel("image1", 0, "r1", nodes, inits)
    channel("image1", 1, "g1", nodes, inits)
    channel("image2", 0, "r2", nodes, inits)
    nodes.append(helper.make_node("Mul", ["r1", gain], ["fx"]))
    nodes.append(helper.make_node("Mul", ["r2", zero], ["nothing"]))
    nodes.append(helper.make_node("Add", ["g1", "nothing"], ["fy"]))
    nodes.append(helper.make_node("Concat", ["fx", "fy"], ["flow"], axis=1))
    save(
        out / "flow_dynamic.onnx",
        nodes,
        inits,
        [image_input("image1", "H", "W"), image_input("image2", "H", "W")],
        [helper.make_tensor_value_info("flow", TensorProto.FLOAT, [1, 2, "H", "W"])],
        {"harvester.input_scale": "1/255"},
    )


def one_input(out):
    nodes, inits = [], []
    channel("left", 0, "disparity", nodes, inits)
    save(
        out / "one_input.onnx",
        nodes,
        inits,
        [image_input("left", H, W)],
        [helper.make_tensor_value_info("disparity", TensorProto.FLOAT, [1, 1, H, W])],
    )


def wrong_output(out):
    nodes = [helper.make_node("Add", ["left", "right"], ["disparity"])]
    save(
        out / "wrong_output.onnx",
        nodes,
        [],
        [image_input("left", H, W), image_input("right", H, W)],
        [helper.make_tensor_value_info("disparity", TensorProto.FLOAT, [1, 3, H, W])],
    )


def main():
    out = Path(sys.argv[1] if len(sys.argv) > 1 else "perception/tests/fixtures/stereo")
    out.mkdir(parents=True, exist_ok=True)
    for make in (ramp_fixed, red_dynamic, flow_dynamic, one_input, wrong_output):
        make(out)


if __name__ == "__main__":
    main()
