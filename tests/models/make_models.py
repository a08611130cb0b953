#!/usr/bin/env python3
"""Builds small ONNX models with the exact I/O of Ultralytics YOLOv8/11 exports, for sarmap-agent tests.

Two kinds:

* ``spec``: ``make_models.py spec SPEC.json OUT.onnx``. SPEC gives ``task`` (detect/pose/obb),
  ``names`` (list of class names), optional ``kpt_shape`` ([17, 3]), ``imgsz`` ([640, 640]),
  and ``output`` (the full ``output0`` tensor as nested lists, shape [1, C, N]). The graph is
  ``output0 = output + 0 * ReduceMean(images)``: the output is exactly the tensor the test chose,
  yet it depends on the input, so ONNX Runtime cannot fold it away and the test runs the real
  input path (``images`` [1, 3, H, W] float32).
* ``cost``: ``make_models.py cost OUT.onnx [--seed N]``: a random-weight conv net with
  YOLOv8n-pose's input [1, 3, 640, 640], output [1, 56, 8400] (three strides 8/16/32) and
  about its cost (~9 GFLOPs, FLOPs = 2 x multiply-adds, as Ultralytics counts). For timing only.

Metadata keys and value formats follow Ultralytics' exporter: ``names`` is a Python dict repr
(``{0: 'person', ...}``), ``kpt_shape`` and ``imgsz`` are list reprs, ``stride`` an int string.
"""
import json
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17


def _metadata(model, task, names, imgsz, kpt_shape=None, stride=32):
    meta = {
        "description": f"sarmap test model ({task})",
        "author": "sarmap tests",
        "version": "8.3.0",
        "task": task,
        "batch": "1",
        "stride": str(stride),
        "imgsz": str(list(imgsz)),
        "names": str({i: n for i, n in enumerate(names)}),
    }
    if kpt_shape is not None:
        meta["kpt_shape"] = str(list(kpt_shape))
    for k, v in meta.items():
        e = model.metadata_props.add()
        e.key = k
        e.value = v


def build_spec(spec_path, out_path):
    with open(spec_path) as f:
        spec = json.load(f)
    imgsz = spec.get("imgsz", [640, 640])
    out = np.asarray(spec["output"], dtype=np.float32)
    assert out.ndim == 3 and out.shape[0] == 1, f"output must be [1, C, N], got {out.shape}"
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], keepdims=1),  # [1,1,1,1]
        helper.make_node("Reshape", ["m", "shape3"], ["m3"]),  # [1,1,1]
        helper.make_node("Mul", ["m3", "zero"], ["z"]),
        helper.make_node("Add", ["const", "z"], ["output0"]),
    ]
    inits = [
        numpy_helper.from_array(out, "const"),
        numpy_helper.from_array(np.array([1, 1, 1], dtype=np.int64), "shape3"),
        numpy_helper.from_array(np.array(0.0, dtype=np.float32), "zero"),
    ]
    graph = helper.make_graph(
        nodes,
        "sarmap_spec",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, imgsz[0], imgsz[1]])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(out.shape))],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = 8
    _metadata(model, spec["task"], spec["names"], imgsz, spec.get("kpt_shape"))
    onnx.checker.check_model(model)
    onnx.save(model, out_path)


def build_cost(out_path, seed=0):
    rng = np.random.default_rng(seed)
    nodes, inits = [], []
    flops = [0]
    counter = [0]

    def conv(x, cin, cout, k, s, h_out, w_out, act=True):
        i = counter[0]
        counter[0] += 1
        # He-normal weights keep activations O(1) through the ReLU stack.
        w = (rng.standard_normal((cout, cin, k, k)) * np.sqrt(2.0 / (cin * k * k))).astype(np.float32)
        b = np.zeros(cout, dtype=np.float32)
        inits.append(numpy_helper.from_array(w, f"w{i}"))
        inits.append(numpy_helper.from_array(b, f"b{i}"))
        y = f"c{i}"
        nodes.append(helper.make_node("Conv", [x, f"w{i}", f"b{i}"], [y], kernel_shape=[k, k],
                                      strides=[s, s], pads=[k // 2] * 4))
        flops[0] += 2 * cin * cout * k * k * h_out * w_out
        if act:
            nodes.append(helper.make_node("Relu", [y], [y + "r"]))
            y = y + "r"
        return y

    x = conv("images", 3, 16, 3, 2, 320, 320)
    x = conv(x, 16, 32, 3, 2, 160, 160)
    x = conv(x, 32, 32, 3, 1, 160, 160)
    x = conv(x, 32, 64, 3, 2, 80, 80)
    for _ in range(5):
        x = conv(x, 64, 64, 3, 1, 80, 80)
    p3 = x
    x = conv(x, 64, 128, 3, 2, 40, 40)
    for _ in range(5):
        x = conv(x, 128, 128, 3, 1, 40, 40)
    p4 = x
    x = conv(x, 128, 256, 3, 2, 20, 20)
    for _ in range(4):
        x = conv(x, 256, 256, 3, 1, 20, 20)
    p5 = x
    heads = []
    for p, c, hw in ((p3, 64, 80), (p4, 128, 40), (p5, 256, 20)):
        h = conv(p, c, 64, 3, 1, hw, hw)
        h = conv(h, 64, 56, 1, 1, hw, hw, act=False)
        r = h + "_flat"
        nodes.append(helper.make_node("Reshape", [h, "flat_shape"], [r]))
        heads.append(r)
    inits.append(numpy_helper.from_array(np.array([1, 56, -1], dtype=np.int64), "flat_shape"))
    nodes.append(helper.make_node("Concat", heads, ["raw"], axis=2))
    # Decoded-output-like ranges: boxes in pixels, person score mostly below 0.5 (few
    # candidates, as on a real frame), keypoint x/y in pixels, keypoint conf in [0, 1].
    scale = np.ones((1, 56, 1), dtype=np.float32)
    offset = np.zeros((1, 56, 1), dtype=np.float32)
    scale[0, 0:2, 0] = 640.0
    scale[0, 2:4, 0] = 200.0
    bias = np.zeros((1, 56, 1), dtype=np.float32)
    bias[0, 4, 0] = -3.0
    for k in range(17):
        scale[0, 5 + 3 * k, 0] = 640.0
        scale[0, 6 + 3 * k, 0] = 640.0
    inits += [numpy_helper.from_array(scale, "scale"), numpy_helper.from_array(offset, "offset"),
              numpy_helper.from_array(bias, "bias")]
    nodes.append(helper.make_node("Add", ["raw", "bias"], ["rb"]))
    nodes.append(helper.make_node("Sigmoid", ["rb"], ["sg"]))
    nodes.append(helper.make_node("Mul", ["sg", "scale"], ["sc"]))
    nodes.append(helper.make_node("Add", ["sc", "offset"], ["output0"]))
    graph = helper.make_graph(
        nodes,
        "sarmap_cost_yolov8n_pose",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, 640, 640])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, 56, 8400])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = 8
    _metadata(model, "pose", ["person"], [640, 640], [17, 3])
    onnx.checker.check_model(model)
    onnx.save(model, out_path)
    print(f"cost model: {flops[0] / 1e9:.2f} GFLOPs -> {out_path}")


def main(argv):
    if len(argv) >= 3 and argv[0] == "spec":
        build_spec(argv[1], argv[2])
    elif len(argv) >= 2 and argv[0] == "cost":
        seed = int(argv[3]) if len(argv) >= 4 and argv[2] == "--seed" else 0
        build_cost(argv[1], seed)
    else:
        sys.stderr.write(__doc__)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
