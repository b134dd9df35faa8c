#!/usr/bin/env python3
"""The training side of the crop / heatmap conventions, for perception_proc's test that
the two sides agree (numpy only: it runs in CI without torch).

    python conventions.py REQUEST.json RESPONSE.json

REQUEST: {"image": {"path": raw BGR bytes, "width", "height"}, "mean", "std",
          "input": [W, H], "heatmap": [w, h], "sigma", "margin",
          "crops": [{"box": [x_min, y_min, x_max, y_max] or null for the letterbox}],
          "targets": [{"box": [...], "keypoints": [[u, v, vis], ...]}],
          "decode": {"path": raw float32 [K][h][w], "channels": K}}
Writes, next to RESPONSE.json: crop_<i>.f32 (the normalised 3xHxW network input, planar
RGB) and target_<i>.f32 (KxhxW heatmap targets); RESPONSE holds each crop transform and
the decoded peaks [[x, y, peak], ...] (cells) of the "decode" heatmaps.
"""

import json
import os
import sys

import numpy as np

import crop as cropmod
import decode
import targets


def make_crop(box, width, height, margin, in_w, in_h):
    if box is None:
        return cropmod.letterbox(width, height, in_w, in_h)
    return cropmod.for_box(*box, margin, in_w, in_h)


def main():
    req_path, resp_path = sys.argv[1], sys.argv[2]
    with open(req_path) as f:
        req = json.load(f)
    out_dir = os.path.dirname(os.path.abspath(resp_path))
    resp = {"crops": [], "targets": [], "decode": []}
    im = req.get("image")
    in_w, in_h = req.get("input", [256, 256])
    hm_w, hm_h = req.get("heatmap", [64, 64])
    margin = req.get("margin", cropmod.DEFAULT_CROP_MARGIN)
    if im:
        w, h = im["width"], im["height"]
        bgr = np.fromfile(im["path"], np.uint8).reshape(h, w, 3)
        for i, c in enumerate(req.get("crops", [])):
            cr = make_crop(c["box"], w, h, margin, in_w, in_h)
            pix = cropmod.crop_image(bgr, cr)[:, :, ::-1]
            x = cropmod.normalise(pix, req["mean"], req["std"])
            name = f"crop_{i}.f32"
            x.astype(np.float32).tofile(os.path.join(out_dir, name))
            resp["crops"].append(dict(cr.as_dict(), file=name))
    for i, t in enumerate(req.get("targets", [])):
        cr = make_crop(t["box"], req["image_size"][0], req["image_size"][1], margin, in_w, in_h)
        kp = np.asarray(t["keypoints"], np.float64).reshape(-1, 3)
        xi, yi = cr.image_to_input(kp[:, 0], kp[:, 1])
        hm, cells, used = targets.heatmap_targets(np.stack([xi, yi], 1), kp[:, 2] == 2, hm_w, hm_h,
                                                  in_w, in_h, req.get("sigma", targets.DEFAULT_SIGMA))
        name = f"target_{i}.f32"
        hm.tofile(os.path.join(out_dir, name))
        resp["targets"].append(dict(cr.as_dict(), file=name, cells=cells.tolist(),
                                    used=used.tolist()))
    d = req.get("decode")
    if d:
        hms = np.fromfile(d["path"], np.float32).reshape(d["channels"], hm_h, hm_w)
        resp["decode"] = [list(decode.decode_heatmap(hms[k]) or (None, None, None))
                          for k in range(d["channels"])]
    with open(resp_path, "w") as f:
        json.dump(resp, f)


if __name__ == "__main__":
    main()
