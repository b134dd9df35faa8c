#!/usr/bin/env python3
"""Writes a car detector the size of YOLOv8n (Ultralytics' nano model: 640x640 input,
about 3.2 M parameters, output 1 x 84 x 8400 in the YOLOv8 layout) with random weights,
for timing the detector stage only. Its boxes carry no meaning.

Usage: make_yolo_model.py OUT.onnx [--size 640]

Needs the PyPI packages `onnx` and `numpy` (opset 17). About 13 MB: write it under
target/, never commit it.

Architecture (YOLOv8n, width 0.25, depth 0.33): Conv = conv + SiLU (batch norm folded, as
in an exported model); backbone Conv/2 16, Conv/2 32, C2f 32 (1), Conv/2 64, C2f 64 (2),
Conv/2 128, C2f 128 (2), Conv/2 256, C2f 256 (1), SPPF 256; PAN neck with two upsampling
and two downsampling C2f stages; decoupled detect head per stride 8/16/32 (box: 2 Conv 64
and a 1x1 conv to 4x16 DFL bins; class: 2 Conv 80 and a 1x1 conv to 80 classes); DFL
softmax expectation, anchor decoding to cx, cy, w, h in input pixels, sigmoid class scores.
The class logits' bias is -10 so that random weights yield no candidates: a trained model
has few, and NMS over thousands of random boxes would not measure anything real.
"""

import argparse

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper


class B:
    def __init__(self, seed=3):
        self.rng = np.random.default_rng(seed)
        self.nodes, self.inits, self.n, self.params = [], [], 0, 0

    def name(self, p):
        self.n += 1
        return f"{p}_{self.n}"

    def const(self, p, a, dtype=np.float32):
        n = self.name(p)
        self.inits.append(numpy_helper.from_array(np.asarray(a, dtype), n))
        return n

    def node(self, op, inputs, **attrs):
        y = self.name(op.lower())
        self.nodes.append(helper.make_node(op, inputs, [y], **attrs))
        return y

    def conv(self, x, cin, cout, k=1, s=1, act=True, bias=0.0):
        w = self.rng.standard_normal((cout, cin, k, k)) * np.sqrt(2.0 / (cin * k * k)) * 0.5
        self.params += w.size + cout
        y = self.node("Conv", [x, self.const("w", w), self.const("b", np.full(cout, bias))],
                      kernel_shape=[k, k], strides=[s, s], pads=[k // 2] * 4)
        if not act:
            return y
        return self.node("Mul", [y, self.node("Sigmoid", [y])])  # SiLU

    def concat(self, xs):
        return self.node("Concat", xs, axis=1)

    def c2f(self, x, cin, cout, n, shortcut):
        c = cout // 2
        y = self.conv(x, cin, 2 * c)
        a = self.node("Slice", [y, self.const("s", [0], np.int64), self.const("e", [c], np.int64),
                                self.const("ax", [1], np.int64)])
        b = self.node("Slice", [y, self.const("s", [c], np.int64), self.const("e", [2 * c], np.int64),
                                self.const("ax", [1], np.int64)])
        outs = [a, b]
        for _ in range(n):
            z = self.conv(self.conv(outs[-1], c, c, 3), c, c, 3)
            outs.append(self.node("Add", [outs[-1], z]) if shortcut else z)
        return self.conv(self.concat(outs), (2 + n) * c, cout)

    def sppf(self, x, cin, cout):
        c = cin // 2
        y = [self.conv(x, cin, c)]
        for _ in range(3):
            y.append(self.node("MaxPool", [y[-1]], kernel_shape=[5, 5], strides=[1, 1], pads=[2, 2, 2, 2]))
        return self.conv(self.concat(y), 4 * c, cout)

    def up(self, x):
        return self.node("Resize", [x, "", self.const("sc", [1, 1, 2, 2])], mode="nearest")


def build(size):
    b = B()
    x = b.conv("images", 3, 16, 3, 2)
    x = b.conv(x, 16, 32, 3, 2)
    x = b.c2f(x, 32, 32, 1, True)
    x = b.conv(x, 32, 64, 3, 2)
    p3 = b.c2f(x, 64, 64, 2, True)
    x = b.conv(p3, 64, 128, 3, 2)
    p4 = b.c2f(x, 128, 128, 2, True)
    x = b.conv(p4, 128, 256, 3, 2)
    x = b.c2f(x, 256, 256, 1, True)
    p5 = b.sppf(x, 256, 256)
    h4 = b.c2f(b.concat([b.up(p5), p4]), 384, 128, 1, False)
    o3 = b.c2f(b.concat([b.up(h4), p3]), 192, 64, 1, False)
    o4 = b.c2f(b.concat([b.conv(o3, 64, 64, 3, 2), h4]), 192, 128, 1, False)
    o5 = b.c2f(b.concat([b.conv(o4, 128, 128, 3, 2), p5]), 384, 256, 1, False)

    nc, reg = 80, 16
    boxes, scores = [], []
    for feat, c, stride in [(o3, 64, 8), (o4, 128, 16), (o5, 256, 32)]:
        g = size // stride
        bx = b.conv(b.conv(b.conv(feat, c, 64, 3), 64, 64, 3), 64, 4 * reg, 1, act=False)
        cl = b.conv(b.conv(b.conv(feat, c, 80, 3), 80, 80, 3), 80, nc, 1, act=False, bias=-10.0)
        # DFL: softmax over 16 bins per side, expectation -> distances (l, t, r, b) in cells.
        bx = b.node("Reshape", [bx, b.const("shape", [1, 4, reg, g * g], np.int64)])
        bx = b.node("Softmax", [bx], axis=2)
        bins = b.const("bins", np.arange(reg, dtype=np.float32).reshape(1, 1, reg, 1))
        dist = b.node("ReduceSum", [b.node("Mul", [bx, bins]), b.const("axes", [2], np.int64)], keepdims=0)
        # Anchors at cell centres; cx = ax + (r - l) / 2, w = l + r, in input pixels.
        ys, xs = np.mgrid[0:g, 0:g].astype(np.float32) + 0.5
        anchors = np.stack([xs.ravel(), ys.ravel()])[None]  # 1x2xA
        lt = b.node("Slice", [dist, b.const("s", [0], np.int64), b.const("e", [2], np.int64),
                              b.const("ax", [1], np.int64)])
        rb = b.node("Slice", [dist, b.const("s", [2], np.int64), b.const("e", [4], np.int64),
                              b.const("ax", [1], np.int64)])
        centre = b.node("Add", [b.const("anchors", anchors),
                                b.node("Mul", [b.node("Sub", [rb, lt]), b.const("half", [0.5])])])
        wh = b.node("Add", [lt, rb])
        boxes.append(b.node("Mul", [b.concat([centre, wh]), b.const("stride", [float(stride)])]))
        scores.append(b.node("Sigmoid", [b.node("Reshape", [cl, b.const("shape", [1, nc, g * g], np.int64)])]))
    out = b.concat([b.node("Concat", boxes, axis=2), b.node("Concat", scores, axis=2)])
    b.nodes.append(helper.make_node("Identity", [out], ["output0"]))
    n_anchors = sum((size // s) ** 2 for s in (8, 16, 32))
    graph = helper.make_graph(
        b.nodes, "yolov8n_sized",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 3, size, size])],
        [helper.make_tensor_value_info("output0", TensorProto.FLOAT, [1, 4 + nc, n_anchors])],
        b.inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)],
                              producer_name="crossvs make_yolo_model.py")
    model.ir_version = 8
    for k, v in {"names": "{0: 'person', 1: 'bicycle', 2: 'car'}",
                 "note": f"random weights, YOLOv8n-sized, {b.params} parameters: for timing only"}.items():
        e = model.metadata_props.add()
        e.key, e.value = k, v
    return model, b.params


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--size", type=int, default=640)
    a = ap.parse_args()
    model, params = build(a.size)
    onnx.checker.check_model(model)
    onnx.save(model, a.out)
    print(f"wrote {a.out}: YOLOv8n-sized, {params / 1e6:.2f} M parameters")


if __name__ == "__main__":
    main()
