#!/usr/bin/env python3
"""Held-out metrics of an exported keypoint model, run through ONNX Runtime exactly as
crossvs-perception feeds it (crop.py warp and normalisation from the model's own metadata,
decode.py decoding).

    python evaluate.py --model kp.onnx --data DATA [--split test] [--box gt|letterbox|track]
                       [--distance MIN MAX] [--count N] [--json OUT.json] [--negative-control]
                       [--flip]

Prints (and writes with --json): PCK@2px at heatmap scale of visible keypoints; their
image-pixel error (median, p90) at the dataset's resolution; the share of visible keypoints
with confidence at or above the threshold (0.3) and of occluded / outside ones under it; a
per-keypoint table; ONNX Runtime's inference time per crop (p50, one thread).

--box: the crop scored. `gt`: the annotation's box (what a tracking or detector box gives
in flight). `letterbox`: the whole frame. `track`: the perception process's first frame
without a detector, two passes: the letterboxed frame, then the crop of the box of the
first pass's usable keypoints grown by `track_expand` (pipeline.rs; at least
`min_track_keypoints`), else the first pass stands; the share of frames whose first pass
gave a box is reported.

--distance keeps the samples whose camera-to-car distance is in [MIN, MAX] m (the issue's
accuracy targets hold at 4-10 m; the first-frame crop at 4-15 m).

--flip runs the flip test as crossvs-perception does by default (KeypointModel::
set_flip_test): each crop and its mirror image, the mirror's heatmaps mirrored back and
given to the mirror keypoints (L_ <-> R_), averaged; the time is both inferences.

--negative-control also evaluates the same architecture (read from the model's
`crossvs_recipe`) with random weights, exported the same way: it must fail the targets.
The issue's targets: PCK@2 >= 90 %, median <= 1.0 px, p90 <= 3 px, occluded under and
visible over the threshold each >= 95 %.
"""

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

import crop as cropmod
import dataset as ds
import metrics
from decode import decode_keypoints

TARGETS = {"pck2_heatmap": (">=", 0.90), "img_err_median_px": ("<=", 1.0),
           "img_err_p90_px": ("<=", 3.0), "visible_over_threshold": (">=", 0.95),
           "occluded_under_threshold": (">=", 0.95)}


def read_contract(model_proto_path):
    import onnx

    m = onnx.load(model_proto_path, load_external_data=False)
    meta = {p.key: p.value for p in m.metadata_props}
    out_names = [o.name for o in m.graph.output]
    inp = m.graph.input[0]
    dims = [d.dim_value for d in inp.type.tensor_type.shape.dim]
    names = meta.get("keypoint_names", "").split(",")
    return {
        "meta": meta,
        "input_name": inp.name,
        "input_height": dims[2],
        "input_width": dims[3],
        "mean": [float(v) for v in meta.get("input_mean", "0,0,0").split(",")],
        "std": [float(v) for v in meta.get("input_std", "1,1,1").split(",")],
        "margin": float(meta.get("crop_margin", cropmod.DEFAULT_CROP_MARGIN)),
        "output": out_names.index(meta["heatmap_output"]) if "heatmap_output" in meta else len(out_names) - 1,
        "names": names,
    }


# perception_proc/src/pipeline.rs, PipelineConfig::default().
MIN_TRACK_KEYPOINTS = 4
TRACK_EXPAND = 1.1


def tracking_box(kps, usable):
    """pipeline.rs `tracking_box`: the usable keypoints' box grown by TRACK_EXPAND (each
    side at least a quarter of the larger one), or None."""
    pts = kps[usable, :2]
    if len(pts) < MIN_TRACK_KEYPOINTS:
        return None
    x0, y0 = pts.min(0)
    x1, y1 = pts.max(0)
    side = max(x1 - x0, y1 - y0, 8.0)
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    w = max(x1 - x0, 0.25 * side) * TRACK_EXPAND
    h = max(y1 - y0, 0.25 * side) * TRACK_EXPAND
    return (cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h)


def evaluate(model_path, samples, box="gt", threads=1, threshold=0.3, progress=True, flip=False,
             modulate_sigma=None):
    import onnxruntime as ort

    c = read_contract(model_path)
    if c["names"] != ds.CAR_KEYPOINT_NAMES:
        raise SystemExit(f"{model_path}: keypoint_names {c['names']} are not the car category's")
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    sess = ort.InferenceSession(model_path, so, providers=["CPUExecutionProvider"])
    acc = metrics.Accumulator(ds.CAR_KEYPOINT_NAMES, threshold, modulate_sigma)
    times = []
    second_passes = 0
    t0 = time.time()

    mirror = ds.flip_permutation()

    def infer(img, cr):
        x = cropmod.normalise(cropmod.crop_image(img, cr), c["mean"], c["std"])[None]
        t = time.perf_counter()
        out = sess.run(None, {c["input_name"]: x})[c["output"]][0]
        if flip:
            # The mirrored crop's heatmaps, mirrored back (the cell convention is symmetric
            # under the flip) and each channel given to its mirror keypoint, averaged in.
            back = sess.run(None, {c["input_name"]: np.ascontiguousarray(x[..., ::-1])})[c["output"]][0]
            out = 0.5 * (out + back[mirror, :, ::-1])
        times.append(time.perf_counter() - t)
        return out

    for i, s in enumerate(samples):
        img = ds.load_image(s.image_path)
        cr = metrics.sample_crop(s, c["input_width"], c["input_height"], c["margin"],
                                 "letterbox" if box == "track" else box)
        heat = infer(img, cr)
        if box == "track":
            kps, _ = decode_keypoints(heat, cr, s.width, s.height, threshold, modulate_sigma)
            b = tracking_box(kps, kps[:, 3].astype(bool))
            second = None if b is None else cropmod.for_box(*b, c["margin"], c["input_width"],
                                                            c["input_height"])
            if second is not None:
                second_passes += 1
                cr, heat = second, infer(img, second)
        acc.add(heat, cr, s)
        if progress and (i + 1) % 200 == 0:
            print(f"  {i + 1}/{len(samples)} crops, {time.time() - t0:.0f} s", file=sys.stderr)
    summary = acc.summary()
    summary["inference_ms_p50"] = 1e3 * float(np.median(times)) if times else float("nan")
    summary["box"] = box
    if box == "track":
        summary["second_pass_share"] = second_passes / max(1, len(samples))
    return summary, acc.per_keypoint()


def verdict(summary):
    out = {}
    for k, (op, bound) in TARGETS.items():
        v = summary[k]
        out[k] = bool(v >= bound) if op == ">=" else bool(v <= bound)
    return out


def negative_control_model(model_path, out_path, seed=12345):
    """The same architecture with random weights, exported with the same metadata."""
    import onnx
    import torch

    import export
    from model import StackedHourglass

    meta = read_contract(model_path)["meta"]
    recipe = meta.get("crossvs_recipe", "")
    cfg = json.loads(recipe[recipe.index("{"):]) if "{" in recipe else {}
    torch.manual_seed(seed)
    net = StackedHourglass(keypoints=14, stacks=cfg.get("stacks", 2), features=cfg.get("features", 64),
                           stem=cfg.get("stem", 32)).eval()
    proto, outputs = export.to_onnx(net, cfg.get("input_size", 256), 17, False)
    keep = {k: v for k, v in meta.items() if not k.startswith("crossvs_")}
    keep["heatmap_output"] = outputs[-1]
    keep["crossvs_note"] = f"negative control: random weights (seed {seed})"
    export.set_metadata(proto, keep)
    onnx.save(proto, out_path)
    return out_path


def report(title, summary, rows):
    print(f"\n## {title}\n")
    print(metrics.format_summary(summary))
    print(f"inference p50 {summary['inference_ms_p50']:.1f} ms per crop (ONNX Runtime, CPU)")
    if "second_pass_share" in summary:
        print(f"first pass gave a tracking box in {100 * summary['second_pass_share']:.1f} % of frames")
    v = verdict(summary)
    print("targets: " + ", ".join(f"{k} {'PASS' if ok else 'FAIL'}" for k, ok in v.items()))
    print()
    print(metrics.format_table(rows))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--box", choices=["gt", "letterbox", "track"], default="gt")
    ap.add_argument("--distance", type=float, nargs=2, default=None, metavar=("MIN", "MAX"),
                    help="keep samples at this camera-to-car distance (m)")
    ap.add_argument("--count", type=int, default=None, help="evenly spaced subset of the split")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--threshold", type=float, default=0.3)
    ap.add_argument("--json", default=None)
    ap.add_argument("--negative-control", action="store_true")
    ap.add_argument("--flip", action="store_true",
                    help="average each crop's heatmaps with its mirror image's (flip test)")
    ap.add_argument("--modulate", type=float, default=None, metavar="SIGMA",
                    help="decode positions from heatmaps blurred by a Gaussian of SIGMA cells "
                         "(DARK's modulation; not what the perception process does)")
    a = ap.parse_args()

    samples = ds.read_split(a.data, a.split)
    if a.distance:
        samples = [s for s in samples if s.distance_m is not None
                   and a.distance[0] <= s.distance_m <= a.distance[1]]
    if a.count and a.count < len(samples):
        idx = np.linspace(0, len(samples) - 1, a.count).round().astype(int)
        samples = [samples[i] for i in sorted(set(idx.tolist()))]
    result = {"model": os.path.abspath(a.model), "data": ds.dataset_version(a.data), "split": a.split,
              "samples": len(samples), "distance_m": a.distance}
    summary, rows = evaluate(a.model, samples, a.box, a.threads, a.threshold, flip=a.flip,
                             modulate_sigma=a.modulate)
    result.update(summary=summary, per_keypoint=rows, targets=verdict(summary))
    dist = f", {a.distance[0]:g}-{a.distance[1]:g} m" if a.distance else ""
    report(f"{os.path.basename(a.model)} on {a.split} ({len(samples)} frames{dist}, box {a.box})", summary, rows)
    if a.negative_control:
        with tempfile.TemporaryDirectory() as d:
            neg = negative_control_model(a.model, os.path.join(d, "random.onnx"))
            ns, nrows = evaluate(neg, samples, a.box, a.threads, a.threshold)
        result["negative_control"] = {"summary": ns, "per_keypoint": nrows, "targets": verdict(ns)}
        report("negative control: same architecture, random weights", ns, nrows)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
