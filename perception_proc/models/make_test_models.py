#!/usr/bin/env python3
"""Writes the small ONNX models perception_proc's tests run, each with outputs known exactly.

Usage: make_test_models.py OUT_DIR

Needs the PyPI packages `onnx` and `numpy` (opset 17). Every model comes with a
`<name>.truth.json` that states what the model outputs, so the Rust tests compare
against this file, never against the Rust code's own results.

Models (keypoint models: input `image` 1x3x256x256 float RGB, output 1x14x64x64):

- kp_constant.onnx: ignores its input (adds 0 * mean(input)) and outputs fixed Gaussian
  heatmaps with peaks at known sub-cell positions and known amplitudes. It has two
  outputs, `stack0` (a decoy: other peaks) and `heatmaps` (the last stack), like a
  stacked-hourglass export that returns every stack.
- kp_blobs.onnx: computes its heatmaps from the image. It undoes the normalisation stated
  in its metadata (input_mean/input_std), takes the red channel, 4x4 average-pools it to
  64x64, and multiplies heatmap k by a mask that keeps only tile k of a 4x4 grid of 16x16
  cells. A red blob drawn in the image region that lands in tile k becomes keypoint k's
  peak: the test knows where it drew each blob.
- kp_dynamic.onnx: kp_blobs with dynamic input and heatmap sizes (1x3xHxW -> 1x14xhxw),
  without size metadata: the sizes must come from a sidecar JSON (the test writes it).
- kp_wrong_rank.onnx: output 1x14x4096 (rank 3): must be refused with a clear error.
- kp_gray_input.onnx: input 1x1x256x256: must be refused with a clear error.
- kp_13_keypoints.onnx: 13 heatmaps named as the first 13 car keypoints; kp_swapped.onnx:
  14 heatmaps with L_HeadLight and R_HeadLight swapped in `keypoint_names`. Both are not
  the car category's keypoints and must be refused (count, order).

Detectors (input `images` 1x3x320x320, RGB in [0, 1], letterboxed; constant outputs):

- det_yolov8.onnx: output 1x(4+80)x120 (YOLOv8/v11 layout: cx, cy, w, h, 80 class scores).
- det_yolov5.onnx: output 1x120x85 (YOLOv5/v7 layout: cx, cy, w, h, objectness, 80 class
  scores; score = objectness * class score).
Both hold the same boxes: two overlapping car boxes (NMS must keep the higher one), a
lower-scoring separate car, a person box (not a car), and padding rows with zero scores.
"""

import json
import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 17
NAMES = [
    "L_F_WheelCenter", "R_F_WheelCenter", "L_B_WheelCenter", "R_B_WheelCenter",
    "L_HeadLight", "R_HeadLight", "L_TailLight", "R_TailLight",
    "L_SideViewMirror", "R_SideViewMirror",
    "L_F_RoofTop", "R_F_RoofTop", "L_B_RoofTop", "R_B_RoofTop",
]
K = 14
IN_W = IN_H = 256
HM_W = HM_H = 64


def gaussian(w, h, cx, cy, sigma, amp):
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    return (amp * np.exp(-((xs - cx) ** 2 + (ys - cy) ** 2) / (2.0 * sigma * sigma))).astype(np.float32)


def save(model, out_dir, name, truth, metadata=None):
    if metadata:
        for k, v in metadata.items():
            entry = model.metadata_props.add()
            entry.key = k
            entry.value = v
    onnx.checker.check_model(model)
    onnx.save(model, os.path.join(out_dir, name + ".onnx"))
    with open(os.path.join(out_dir, name + ".truth.json"), "w") as f:
        json.dump(truth, f, indent=1)


def make_model(nodes, inputs, outputs, initializers, name):
    graph = helper.make_graph(nodes, name, inputs, outputs, initializers)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="crossvs make_test_models.py")
    model.ir_version = 8
    return model


def kp_metadata(mean=(0.0, 0.0, 0.0), std=(1.0, 1.0, 1.0)):
    return {
        "keypoint_names": ",".join(NAMES),
        "input_mean": ",".join(repr(float(m)) for m in mean),
        "input_std": ",".join(repr(float(s)) for s in std),
        "crop_margin": "1.25",
    }


def image_input(name="image", c=3, h=IN_H, w=IN_W):
    return helper.make_tensor_value_info(name, TensorProto.FLOAT, [1, c, h, w])


def zero_of_input(prefix, input_name):
    """Nodes computing 0 * mean(input) (a scalar tensor), so a constant model still uses
    its input."""
    return [
        helper.make_node("ReduceMean", [input_name], [prefix + "_mean"], keepdims=1),
        helper.make_node("Mul", [prefix + "_mean", prefix + "_zero"], [prefix + "_z"]),
    ], numpy_helper.from_array(np.zeros((1, 1, 1, 1), np.float32), prefix + "_zero")


def kp_constant(out_dir):
    rng = np.random.default_rng(7)
    peaks = []
    hm = np.zeros((1, K, HM_H, HM_W), np.float32)
    decoy = np.zeros_like(hm)
    for k in range(K):
        cx = float(rng.uniform(6.0, 58.0))
        cy = float(rng.uniform(6.0, 58.0))
        sigma = [1.0, 1.5, 2.0][k % 3]
        amp = 0.9 - 0.03 * k
        if k == 3:
            amp = 0.2  # below the default threshold: flagged, not dropped
        if k == 13:
            amp = 0.05
        hm[0, k] = gaussian(HM_W, HM_H, cx, cy, sigma, amp)
        decoy[0, k] = gaussian(HM_W, HM_H, 63.0 - cx, 63.0 - cy, 1.5, 0.95)
        peaks.append({"x": cx, "y": cy, "sigma": sigma, "amplitude": amp,
                      "peak_cell_value": float(hm[0, k].max())})
    zn, zero = zero_of_input("z", "image")
    nodes = zn + [
        helper.make_node("Add", ["hm_const", "z_z"], ["heatmaps"]),
        helper.make_node("Add", ["decoy_const", "z_z"], ["stack0"]),
    ]
    model = make_model(
        nodes, [image_input()],
        [helper.make_tensor_value_info("stack0", TensorProto.FLOAT, [1, K, HM_H, HM_W]),
         helper.make_tensor_value_info("heatmaps", TensorProto.FLOAT, [1, K, HM_H, HM_W])],
        [zero, numpy_helper.from_array(hm, "hm_const"), numpy_helper.from_array(decoy, "decoy_const")],
        "kp_constant")
    save(model, out_dir, "kp_constant",
         {"input": [1, 3, IN_H, IN_W], "heatmap": [1, K, HM_H, HM_W],
          "peaks_heatmap_cells": peaks, "names": NAMES}, kp_metadata())


def kp_blobs(out_dir, name="kp_blobs", dynamic=False):
    mean = (0.5, 0.4, 0.3)
    std = (0.25, 0.5, 0.5)
    masks = np.zeros((1, K, HM_H, HM_W), np.float32)
    tile = HM_W // 4
    for k in range(K):
        r, c = divmod(k, 4)
        masks[0, k, r * tile:(r + 1) * tile, c * tile:(c + 1) * tile] = 1.0
    starts = numpy_helper.from_array(np.array([0], np.int64), "starts")
    ends = numpy_helper.from_array(np.array([1], np.int64), "ends")
    axes = numpy_helper.from_array(np.array([1], np.int64), "axes")
    std_r = numpy_helper.from_array(np.array([std[0]], np.float32).reshape(1, 1, 1, 1), "std_r")
    mean_r = numpy_helper.from_array(np.array([mean[0]], np.float32).reshape(1, 1, 1, 1), "mean_r")
    nodes = [
        helper.make_node("Slice", ["image", "starts", "ends", "axes"], ["red_n"]),
        helper.make_node("Mul", ["red_n", "std_r"], ["red_s"]),
        helper.make_node("Add", ["red_s", "mean_r"], ["red"]),
        helper.make_node("AveragePool", ["red"], ["pooled"], kernel_shape=[4, 4], strides=[4, 4]),
        helper.make_node("Mul", ["pooled", "masks"], ["heatmaps"]),
    ]
    if dynamic:
        inp = helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, "height", "width"])
        out = helper.make_tensor_value_info("heatmaps", TensorProto.FLOAT, [1, K, "hm_height", "hm_width"])
    else:
        inp = image_input()
        out = helper.make_tensor_value_info("heatmaps", TensorProto.FLOAT, [1, K, HM_H, HM_W])
    model = make_model(
        nodes, [inp], [out],
        [starts, ends, axes, std_r, mean_r, numpy_helper.from_array(masks, "masks")],
        name)
    save(model, out_dir, name,
         {"input": [1, 3, IN_H, IN_W], "heatmap": [1, K, HM_H, HM_W], "tile_cells": tile,
          "tiles": "keypoint k keeps heatmap rows 16*(k//4)..+16, columns 16*(k%4)..+16",
          "channel": "red", "mean": mean, "std": std}, kp_metadata(mean, std))


def kp_wrong(out_dir):
    zn, zero = zero_of_input("z", "image")
    hm = numpy_helper.from_array(np.zeros((1, K, HM_H * HM_W), np.float32), "flat")
    nodes = [zn[0], helper.make_node("Squeeze", ["z_mean", "sq_axes"], ["z_s"]),
             helper.make_node("Mul", ["z_s", "z_zero0"], ["z_z"]),
             helper.make_node("Add", ["flat", "z_z"], ["heatmaps"])]
    model = make_model(
        nodes, [image_input()],
        [helper.make_tensor_value_info("heatmaps", TensorProto.FLOAT, [1, K, HM_H * HM_W])],
        [hm, numpy_helper.from_array(np.array([0], np.int64), "sq_axes"),
         numpy_helper.from_array(np.zeros((1, 1), np.float32), "z_zero0")],
        "kp_wrong_rank")
    del zero
    save(model, out_dir, "kp_wrong_rank", {"output": [1, K, HM_H * HM_W]}, kp_metadata())

    zn, zero = zero_of_input("z", "image")
    hm = numpy_helper.from_array(np.zeros((1, K, HM_H, HM_W), np.float32), "hm")
    model = make_model(
        zn + [helper.make_node("Add", ["hm", "z_z"], ["heatmaps"])], [image_input(c=1)],
        [helper.make_tensor_value_info("heatmaps", TensorProto.FLOAT, [1, K, HM_H, HM_W])],
        [zero, hm], "kp_gray_input")
    save(model, out_dir, "kp_gray_input", {"input": [1, 1, IN_H, IN_W]}, kp_metadata())


def kp_category(out_dir):
    for name, k, names in [
        ("kp_13_keypoints", K - 1, NAMES[:K - 1]),
        ("kp_swapped", K, NAMES[:4] + [NAMES[5], NAMES[4]] + NAMES[6:]),
    ]:
        zn, zero = zero_of_input("z", "image")
        hm = numpy_helper.from_array(np.zeros((1, k, HM_H, HM_W), np.float32), "hm")
        model = make_model(
            zn + [helper.make_node("Add", ["hm", "z_z"], ["heatmaps"])], [image_input()],
            [helper.make_tensor_value_info("heatmaps", TensorProto.FLOAT, [1, k, HM_H, HM_W])],
            [zero, hm], name)
        meta = kp_metadata()
        meta["keypoint_names"] = ",".join(names)
        save(model, out_dir, name, {"heatmap": [1, k, HM_H, HM_W], "names": names}, meta)


DET_IN = 320
NUM_CLASSES = 80
CAR = 2
PERSON = 0
# (cx, cy, w, h) in letterboxed input pixels, class, class score, objectness
DET_BOXES = [
    (160.0, 150.0, 120.0, 60.0, CAR, 0.90, 1.0),    # the car
    (164.0, 152.0, 118.0, 62.0, CAR, 0.80, 1.0),    # duplicate of it: NMS removes
    (60.0, 220.0, 40.0, 30.0, CAR, 0.60, 0.9),      # a second car, lower score 0.54
    (250.0, 120.0, 30.0, 80.0, PERSON, 0.95, 1.0),  # a person: not a car
    (100.0, 100.0, 20.0, 20.0, CAR, 0.30, 0.5),     # score 0.15: below threshold
]
# Real exports have thousands of candidates (8400 for YOLOv8 at 640); more than 4 + C
# here too, so the layout is told apart from the shape as with real models.
DET_N = 120


def detectors(out_dir):
    rows = np.zeros((DET_N, 4 + NUM_CLASSES), np.float32)
    rows5 = np.zeros((DET_N, 5 + NUM_CLASSES), np.float32)
    for i, (cx, cy, w, h, cls, score, obj) in enumerate(DET_BOXES):
        rows[i, :4] = (cx, cy, w, h)
        rows[i, 4 + cls] = score * obj  # v8 has no objectness: store the product
        rows5[i, :4] = (cx, cy, w, h)
        rows5[i, 4] = obj
        rows5[i, 5 + cls] = score
    truth = {"input": [1, 3, DET_IN, DET_IN], "num_classes": NUM_CLASSES, "car_class": CAR,
             "boxes_input_px_cxcywh": [
                 {"cx": b[0], "cy": b[1], "w": b[2], "h": b[3], "class": b[4],
                  "score": b[5] * b[6]} for b in DET_BOXES],
             "expected_cars_after_nms_score_0.25_iou_0.45": [0, 2]}
    for name, out in [("det_yolov8", rows.T[None]), ("det_yolov5", rows5[None])]:
        zn, zero = zero_of_input("z", "images")
        nodes = zn + [helper.make_node("Add", ["boxes", "z_z_flat"], ["output0"]),
                      ]
        # z_z is 1x1x1x1: reshape to 1x1x1 to broadcast against the rank-3 output.
        nodes.insert(2, helper.make_node("Reshape", ["z_z", "shape3"], ["z_z_flat"]))
        model = make_model(
            nodes, [image_input("images", 3, DET_IN, DET_IN)],
            [helper.make_tensor_value_info("output0", TensorProto.FLOAT, list(out.shape))],
            [zero, numpy_helper.from_array(np.ascontiguousarray(out), "boxes"),
             numpy_helper.from_array(np.array([1, 1, 1], np.int64), "shape3")],
            name)
        meta = {"names": "{0: 'person', 1: 'bicycle', 2: 'car', 3: 'motorcycle'}"}
        t = dict(truth)
        t["output"] = list(out.shape)
        save(model, out_dir, name, t, meta)


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    out_dir = sys.argv[1]
    os.makedirs(out_dir, exist_ok=True)
    kp_constant(out_dir)
    kp_blobs(out_dir)
    kp_blobs(out_dir, "kp_dynamic", dynamic=True)
    kp_wrong(out_dir)
    kp_category(out_dir)
    detectors(out_dir)


if __name__ == "__main__":
    main()
