#!/usr/bin/env python3
"""Writes a stacked-hourglass keypoint network the size of the paper's (Newell et al. 2016
as used by the crossvs paper: 8 stacks, 256x256 input, 64x64 heatmaps) with random
weights, for timing only. Its outputs carry no meaning.

Usage: make_hourglass_model.py OUT.onnx [--stacks 8] [--keypoints 14] [--features 256]

Needs the PyPI packages `onnx` and `numpy` (opset 17). About 100 MB for 8 stacks: write it
under target/, never commit it.

Architecture (pre-activation bottleneck residuals, as in the original Torch code):
- stem: conv 7x7/2 (3 -> 64), residual 64 -> 128, max-pool 2, residual 128 -> 128,
  residual 128 -> F (64x64xF);
- per stack: hourglass of depth 4 (at each level: a residual on the skip branch, max-pool,
  a residual, the next level (a residual at the bottom), a residual, nearest upsampling,
  sum), a residual, conv 1x1 + BN + ReLU, conv 1x1 to K heatmaps (one output per stack,
  `stack0` ... `stack{S-1}`: the last one is the prediction); between stacks the features
  are merged back by two 1x1 convs;
- residual(in, out): BN-ReLU-conv1x1(out/2)-BN-ReLU-conv3x3(out/2)-BN-ReLU-conv1x1(out),
  plus a 1x1 conv on the skip when in != out.
"""

import argparse

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

NAMES = [
    "L_F_WheelCenter", "R_F_WheelCenter", "L_B_WheelCenter", "R_B_WheelCenter",
    "L_HeadLight", "R_HeadLight", "L_TailLight", "R_TailLight",
    "L_SideViewMirror", "R_SideViewMirror",
    "L_F_RoofTop", "R_F_RoofTop", "L_B_RoofTop", "R_B_RoofTop",
]


class Builder:
    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)
        self.nodes = []
        self.inits = []
        self.n = 0
        self.params = 0

    def name(self, prefix):
        self.n += 1
        return f"{prefix}_{self.n}"

    def init(self, prefix, array):
        name = self.name(prefix)
        self.inits.append(numpy_helper.from_array(array.astype(np.float32), name))
        self.params += array.size
        return name

    def conv(self, x, cin, cout, k, stride=1):
        # He initialisation keeps activations of order one (no denormals, no overflow).
        w = self.rng.standard_normal((cout, cin, k, k)) * np.sqrt(2.0 / (cin * k * k)) * 0.5
        wn = self.init("w", w)
        bn = self.init("b", np.zeros(cout))
        y = self.name("conv")
        pad = k // 2
        self.nodes.append(helper.make_node("Conv", [x, wn, bn], [y], kernel_shape=[k, k],
                                           strides=[stride, stride], pads=[pad, pad, pad, pad]))
        return y

    def bn_relu(self, x, c):
        scale = self.init("g", 1.0 + 0.1 * self.rng.standard_normal(c))
        bias = self.init("beta", 0.1 * self.rng.standard_normal(c))
        mean = self.init("mu", 0.1 * self.rng.standard_normal(c))
        var = self.init("var", 1.0 + 0.1 * np.abs(self.rng.standard_normal(c)))
        y = self.name("bn")
        self.nodes.append(helper.make_node("BatchNormalization", [x, scale, bias, mean, var], [y], epsilon=1e-5))
        z = self.name("relu")
        self.nodes.append(helper.make_node("Relu", [y], [z]))
        return z

    def add(self, a, b):
        y = self.name("add")
        self.nodes.append(helper.make_node("Add", [a, b], [y]))
        return y

    def residual(self, x, cin, cout):
        h = cout // 2
        y = self.conv(self.bn_relu(x, cin), cin, h, 1)
        y = self.conv(self.bn_relu(y, h), h, h, 3)
        y = self.conv(self.bn_relu(y, h), h, cout, 1)
        skip = x if cin == cout else self.conv(x, cin, cout, 1)
        return self.add(y, skip)

    def maxpool(self, x):
        y = self.name("pool")
        self.nodes.append(helper.make_node("MaxPool", [x], [y], kernel_shape=[2, 2], strides=[2, 2]))
        return y

    def upsample(self, x):
        scales = self.name("scales")
        self.inits.append(numpy_helper.from_array(np.array([1, 1, 2, 2], np.float32), scales))
        y = self.name("up")
        self.nodes.append(helper.make_node("Resize", [x, "", scales], [y], mode="nearest"))
        return y

    def hourglass(self, x, depth, f):
        up1 = self.residual(x, f, f)
        low = self.residual(self.maxpool(x), f, f)
        low = self.hourglass(low, depth - 1, f) if depth > 1 else self.residual(low, f, f)
        low = self.residual(low, f, f)
        return self.add(up1, self.upsample(low))


def build(stacks, keypoints, features, size, seed=1):
    b = Builder(seed)
    x = b.conv("image", 3, 64, 7, stride=2)
    x = b.bn_relu(x, 64)
    x = b.residual(x, 64, 128)
    x = b.maxpool(x)
    x = b.residual(x, 128, 128)
    x = b.residual(x, 128, features)
    outputs = []
    for s in range(stacks):
        hg = b.hourglass(x, 4, features)
        ll = b.residual(hg, features, features)
        ll = b.bn_relu(b.conv(ll, features, features, 1), features)
        heat = b.conv(ll, features, keypoints, 1)
        out = f"stack{s}"
        b.nodes.append(helper.make_node("Identity", [heat], [out]))
        outputs.append(out)
        if s < stacks - 1:
            x = b.add(b.add(x, b.conv(ll, features, features, 1)), b.conv(heat, keypoints, features, 1))
    hm = size // 4
    graph = helper.make_graph(
        b.nodes, "stacked_hourglass",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, size, size])],
        [helper.make_tensor_value_info(o, TensorProto.FLOAT, [1, keypoints, hm, hm]) for o in outputs],
        b.inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)],
                              producer_name="crossvs make_hourglass_model.py")
    model.ir_version = 8
    names = NAMES if keypoints == len(NAMES) else [f"kp{i}" for i in range(keypoints)]
    for k, v in {"keypoint_names": ",".join(names), "crop_margin": "1.25",
                 "note": f"random weights, {stacks} stacks, {b.params} parameters: for timing only"}.items():
        e = model.metadata_props.add()
        e.key, e.value = k, v
    return model, b.params


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--stacks", type=int, default=8)
    ap.add_argument("--keypoints", type=int, default=14)
    ap.add_argument("--features", type=int, default=256)
    ap.add_argument("--size", type=int, default=256)
    a = ap.parse_args()
    model, params = build(a.stacks, a.keypoints, a.features, a.size)
    onnx.checker.check_model(model)
    onnx.save(model, a.out)
    print(f"wrote {a.out}: {a.stacks} stacks, {params / 1e6:.1f} M parameters")


if __name__ == "__main__":
    main()
