#!/usr/bin/env python3
"""Writes the model card of an exported keypoint model from its own metadata and an
evaluate.py result, so the card states what the file is and nothing else.

    python model_card.py --model car_keypoints.onnx --eval eval_test.json --out car_keypoints.md
"""

import argparse
import hashlib
import json
import os

import metrics
from evaluate import TARGETS, read_contract


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--model", required=True)
    ap.add_argument("--eval", required=True, help="evaluate.py --json output (ideally with --negative-control)")
    ap.add_argument("--track-eval", default=None,
                    help="evaluate.py --box track --json output: the first frame without a detector")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    c = read_contract(a.model)
    meta = c["meta"]
    with open(a.eval) as f:
        ev = json.load(f)
    with open(a.model, "rb") as f:
        digest = hashlib.sha256(f.read()).hexdigest()
    data = json.loads(meta.get("crossvs_data", "{}"))
    cars = json.loads(meta.get("crossvs_cars", "null")) or {}
    s = ev["summary"]

    def fmt_target(k):
        op, bound = TARGETS[k]
        ok = ev["targets"][k]
        value = f"{bound:g} px" if k.endswith("_px") else f"{100 * bound:g} %"
        return f"{op} {value} ({'met' if ok else 'NOT met'})"

    lines = [
        f"# {os.path.basename(a.model)}: car keypoints for crossvs-perception",
        "",
        f"- file: `{os.path.basename(a.model)}`, {os.path.getsize(a.model) / 1e6:.2f} MB, sha256 `{digest}`",
        f"- model: {meta.get('crossvs_model')}",
        f"- contract: input `{c['input_name']}` 1x3x{c['input_height']}x{c['input_width']} RGB, "
        f"`(v / 255 - {meta.get('input_mean')}) / {meta.get('input_std')}`, crop margin {c['margin']}, "
        f"heatmaps from `{meta.get('heatmap_output')}`; keypoints in firmware_core's car order",
        f"- trained: {meta.get('crossvs_iterations')} iterations, {meta.get('crossvs_images_seen')} images seen, "
        f"seed {meta.get('crossvs_seed')}",
        f"- trained on: {meta.get('crossvs_training_device', 'cpu (recorded before devices were)')}",
        f"- data: `{data.get('format')}` from {data.get('generator')}, seed {data.get('seed')}, "
        f"counts {data.get('counts')}",
        f"- cars: train {len(cars.get('train') or [])}, val {len(cars.get('val') or [])}, "
        f"test {len(cars.get('test') or [])} (disjoint shapes and paints per split)",
        "- recipe: tools/keypoint_training/README.md (the training config is in the model's "
        "`crossvs_recipe` metadata)",
        "",
        "## Made for rendered scenes",
        "",
        "It has only seen crossvs-sim's renders (flat-shaded low-poly cars, procedural ground,",
        "sky and clutter, the Bebop 2 camera). On a real camera expect it to fail: train the",
        "same recipe on annotated photos of real cars in the COCO-keypoints layout (the",
        "14 names of firmware_core's car category), from scratch or from this model's checkpoint",
        "(`train.py --init`).",
        "",
        f"## Held-out metrics ({ev['split']} split, {ev['samples']} images"
        + (f", {ev['distance_m'][0]:g}-{ev['distance_m'][1]:g} m" if ev.get("distance_m") else "")
        + f", box {s['box']})",
        "",
        "| metric | value | target |",
        "|---|---|---|",
        f"| PCK@2 at heatmap scale | {100 * s['pck2_heatmap']:.1f} % | {fmt_target('pck2_heatmap')} |",
        f"| image-pixel error of visible keypoints, median | {s['img_err_median_px']:.2f} px | {fmt_target('img_err_median_px')} |",
        f"| same, p90 | {s['img_err_p90_px']:.2f} px | {fmt_target('img_err_p90_px')} |",
        f"| visible keypoints at or over the threshold {s['threshold']} | {100 * s['visible_over_threshold']:.1f} % | {fmt_target('visible_over_threshold')} |",
        f"| occluded keypoints under it | {100 * s['occluded_under_threshold']:.1f} % | {fmt_target('occluded_under_threshold')} |",
        f"| outside keypoints not usable | {100 * s['outside_not_usable']:.1f} % | |",
        f"| inference per crop (ONNX Runtime, 1 thread, p50) | {s['inference_ms_p50']:.1f} ms | |",
        "",
    ]
    if "negative_control" in ev:
        n = ev["negative_control"]["summary"]
        lines += [
            "Negative control, the same architecture with random weights: "
            f"PCK@2 {100 * n['pck2_heatmap']:.1f} %, median {n['img_err_median_px']:.1f} px, "
            f"visible over threshold {100 * n['visible_over_threshold']:.1f} %, occluded under "
            f"{100 * n['occluded_under_threshold']:.1f} %.",
            "",
        ]
    lines += ["### Per keypoint", "", metrics.format_table(ev["per_keypoint"]), ""]
    if a.track_eval:
        with open(a.track_eval) as f:
            tr = json.load(f)
        t = tr["summary"]
        dist = (f", {tr['distance_m'][0]:g}-{tr['distance_m'][1]:g} m" if tr.get("distance_m") else "")
        lines += [
            f"## The first frame without a detector ({tr['split']} split, {tr['samples']} images{dist})",
            "",
            "The perception process letterboxes the whole frame, then crops the box of the usable",
            "keypoints it found (grown 10 %, at least 4) for the next pass (`evaluate.py --box track`).",
            "",
            f"- the first pass gave that box in {100 * t['second_pass_share']:.1f} % of the frames;",
            f"- after the second pass: PCK@2 {100 * t['pck2_heatmap']:.1f} %, median "
            f"{t['img_err_median_px']:.2f} px, p90 {t['img_err_p90_px']:.2f} px, visible over the "
            f"threshold {100 * t['visible_over_threshold']:.1f} %, occluded under it "
            f"{100 * t['occluded_under_threshold']:.1f} %.",
            "",
        ]
    with open(a.out, "w") as f:
        f.write("\n".join(lines))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
