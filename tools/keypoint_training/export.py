#!/usr/bin/env python3
"""Exports a training checkpoint to the ONNX keypoint contract of crossvs-perception
(perception_proc/README.md, "Model contracts") and checks it in ONNX Runtime.

    python export.py CKPT.pt OUT.onnx [--last-only] [--opset 17]

Input `image` 1x3xSxS float32 RGB normalised by `input_mean` / `input_std`; outputs
`stack0` .. `stack{N-1}` (1xKx(S/4)x(S/4)), or only the last with --last-only;
`heatmap_output` names the last. metadata_props: the contract's keys (`keypoint_names`
in firmware_core order, `input_mean`, `input_std`, `crop_margin`, `heatmap_output`) and
provenance (`crossvs_*`: seed, data format / generator / seed / path, cars per split,
images seen, iterations, architecture, latest val metrics, recipe). A sidecar is not
written: the metadata is the description.

The check runs the exported file in ONNX Runtime on a few inputs and compares every
output with torch (max abs difference printed; refused above 1e-3).
"""

import argparse
import inspect
import io
import json
import os
import sys
import warnings

import numpy as np
import torch

import dataset as ds
from model import StackedHourglass, count_parameters


def load_model(ckpt_path):
    """The checkpoint's model in eval mode on the CPU (whichever device trained it) and
    the checkpoint's dict."""
    try:
        state = torch.load(ckpt_path, map_location="cpu", weights_only=False)
    except TypeError:  # a torch without the weights_only argument
        state = torch.load(ckpt_path, map_location="cpu")
    cfg = state["config"]
    model = StackedHourglass(keypoints=len(cfg["names"]), stacks=cfg["stacks"],
                             features=cfg["features"], stem=cfg["stem"])
    model.load_state_dict(state["model"])
    model.eval()
    return model, state


class LastOnly(torch.nn.Module):
    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, x):
        return self.model(x)[-1]


def to_onnx(model, size, opset, last_only):
    """ONNX model (onnx.ModelProto) and its output names."""
    import onnx

    stacks = model.config["stacks"]
    names = [f"stack{stacks - 1}"] if last_only else [f"stack{s}" for s in range(stacks)]
    net = LastOnly(model) if last_only else model
    buf = io.BytesIO()
    # torch >= 2.9 exports through dynamo (and onnxscript) by default; the contract's graph
    # comes from the TorchScript exporter, which torch 1.13 has alone.
    legacy = {"dynamo": False} if "dynamo" in inspect.signature(torch.onnx.export).parameters else {}
    with torch.no_grad(), warnings.catch_warnings():
        # torch 1.13's exporter warns about its own shape inference internals.
        warnings.simplefilter("ignore")
        torch.onnx.export(net, torch.zeros(1, 3, size, size), buf, input_names=["image"],
                          output_names=names, opset_version=opset, do_constant_folding=True, **legacy)
    return onnx.load_from_string(buf.getvalue()), names


def metadata(state, outputs, extra=None):
    cfg = state["config"]
    last_val = state.get("val_history", [])[-1:] or [None]
    meta = {
        "keypoint_names": ",".join(cfg["names"]),
        "input_mean": ",".join(repr(float(v)) for v in cfg["mean"]),
        "input_std": ",".join(repr(float(v)) for v in cfg["std"]),
        "crop_margin": repr(float(cfg["crop_margin"])),
        "heatmap_output": outputs[-1],
        "crossvs_model": f"stacked hourglass, {cfg['stacks']} stacks x {cfg['features']} features, "
                         f"stem {cfg['stem']}, input {cfg['input_size']}, heatmaps "
                         f"{cfg['input_size'] // 4}, sigma {cfg['sigma']} cells",
        "crossvs_seed": str(cfg["seed"]),
        "crossvs_data": json.dumps(state.get("dataset", {}), sort_keys=True),
        "crossvs_cars": json.dumps((state.get("dataset") or {}).get("cars"), sort_keys=True),
        "crossvs_images_seen": str(state.get("images_seen", state["iteration"] * cfg["batch"])),
        "crossvs_iterations": str(state["iteration"]),
        "crossvs_val_metrics": json.dumps(last_val[0], sort_keys=True),
        "crossvs_recipe": "tools/keypoint_training (train.py, export.py); config "
                          + json.dumps({k: cfg[k] for k in sorted(cfg) if k not in ("names", "data")},
                                       sort_keys=True),
    }
    dev = state.get("device", "cpu")
    meta["crossvs_training_device"] = (
        f"cuda ({state.get('gpu')}), autocast {state.get('amp', 'none')}, batch {cfg['batch']}: "
        f"not bit-exact (cuDNN kernels, mixed precision)" if dev == "cuda"
        else f"cpu, {state.get('threads', '?')} threads, batch {cfg['batch']}: bit-exact resume")
    if extra:
        meta.update(extra)
    return meta


def set_metadata(model_proto, meta):
    del model_proto.metadata_props[:]
    for k, v in meta.items():
        e = model_proto.metadata_props.add()
        e.key, e.value = k, v
    model_proto.producer_name = "crossvs tools/keypoint_training/export.py"


def check_runtime(path, model, last_only, size, seed=0, threads=1):
    """Max abs difference between ONNX Runtime and torch over every output."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(3):
        x = rng.normal(0, 1, (1, 3, size, size)).astype(np.float32)
        got = sess.run(None, {"image": x})
        with torch.no_grad():
            want = [o.numpy() for o in model(torch.from_numpy(x))]
        if last_only:
            want = want[-1:]
        for g, w in zip(got, want):
            worst = max(worst, float(np.abs(g - w).max()))
    return worst


def export(ckpt, out, opset=17, last_only=False, extra_meta=None, quiet=False):
    import onnx

    model, state = load_model(ckpt)
    size = state["config"]["input_size"]
    proto, outputs = to_onnx(model, size, opset, last_only)
    set_metadata(proto, metadata(state, outputs, extra_meta))
    onnx.checker.check_model(proto)
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    onnx.save(proto, out)
    diff = check_runtime(out, model, last_only, size)
    if not quiet:
        print(f"wrote {out}: {os.path.getsize(out) / 1e6:.2f} MB, {count_parameters(model) / 1e6:.3f} M "
              f"parameters, outputs {outputs}, iteration {state['iteration']}; "
              f"ONNX Runtime vs torch max abs diff {diff:.2e}")
    if diff > 1e-3:
        sys.exit(f"ONNX Runtime output differs from torch by {diff}")
    return out, diff


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("ckpt")
    ap.add_argument("out")
    ap.add_argument("--opset", type=int, default=17)
    ap.add_argument("--last-only", action="store_true")
    a = ap.parse_args()
    torch.set_num_threads(1)
    export(a.ckpt, a.out, a.opset, a.last_only)


if __name__ == "__main__":
    main()
