#!/usr/bin/env python3
"""Pictures of a model on a dataset split: rendered views with the true and predicted
keypoints, and one crop with its heatmaps.

    python figures.py --model kp.onnx --data DATA [--split test] [--count 4] --out DIR

Writes DIR/keypoints.png (a 2-column grid of views: true keypoints as circles, green seen,
red hidden; predictions as crosses, blue usable, grey under the threshold or outside; a
line from each true seen keypoint to its prediction) and DIR/heatmaps.png (the crop the
network saw, the maximum over its 14 heatmaps, and the heatmaps of four keypoints).
"""

import argparse
import os

import numpy as np
from PIL import Image, ImageDraw

import crop as cropmod
import dataset as ds
import evaluate
import metrics
from decode import decode_keypoints


def colormap(v):
    """[0, 1] to an RGB heat colour (black - red - yellow - white)."""
    v = np.clip(v, 0.0, 1.0)
    r = np.clip(3 * v, 0, 1)
    g = np.clip(3 * v - 1, 0, 1)
    b = np.clip(3 * v - 2, 0, 1)
    return (np.stack([r, g, b], -1) * 255).astype(np.uint8)


def run(sess, c, s, box="gt"):
    img = ds.load_image(s.image_path)
    cr = metrics.sample_crop(s, c["input_width"], c["input_height"], c["margin"], box)
    pix = cropmod.crop_image(img, cr)
    x = cropmod.normalise(pix, c["mean"], c["std"])[None]
    hm = sess.run(None, {c["input_name"]: x})[c["output"]][0]
    kps, _ = decode_keypoints(hm, cr, s.width, s.height)
    return img, pix, hm, kps


def draw_view(img, s, kps):
    im = Image.fromarray(img)
    d = ImageDraw.Draw(im)
    for (u, v, vis), (pu, pv, conf, usable) in zip(s.keypoints, kps):
        if vis == 2:
            d.line([u, v, pu, pv], fill=(255, 255, 0))
        if vis > 0:
            col = (0, 220, 0) if vis == 2 else (230, 0, 0)
            d.ellipse([u - 5, v - 5, u + 5, v + 5], outline=col, width=2)
        col = (40, 120, 255) if usable else (150, 150, 150)
        d.line([pu - 4, pv - 4, pu + 4, pv + 4], fill=col, width=2)
        d.line([pu - 4, pv + 4, pu + 4, pv - 4], fill=col, width=2)
    return im


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--count", type=int, default=4)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    import onnxruntime as ort

    os.makedirs(a.out, exist_ok=True)
    c = evaluate.read_contract(a.model)
    sess = ort.InferenceSession(a.model, providers=["CPUExecutionProvider"])
    samples = ds.read_split(a.data, a.split)
    idx = np.linspace(0, len(samples) - 1, a.count + 2).round().astype(int)[1:-1]
    views = []
    first = None
    for i in idx:
        img, pix, hm, kps = run(sess, c, samples[i])
        views.append(draw_view(img, samples[i], kps))
        if first is None:
            first = (pix, hm)
    w, h = views[0].size
    cols = 2
    rows = (len(views) + cols - 1) // cols
    grid = Image.new("RGB", (cols * w // 2, rows * h // 2), (0, 0, 0))
    for k, v in enumerate(views):
        grid.paste(v.resize((w // 2, h // 2), Image.BILINEAR), ((k % cols) * w // 2, (k // cols) * h // 2))
    grid.save(os.path.join(a.out, "keypoints.png"))

    pix, hm = first
    size = pix.shape[0]
    tiles = [Image.fromarray(pix), Image.fromarray(colormap(hm.max(0))).resize((size, size), Image.NEAREST)]
    for k in (0, 4, 8, 10):
        tiles.append(Image.fromarray(colormap(hm[k])).resize((size, size), Image.NEAREST))
    strip = Image.new("RGB", (size * len(tiles), size + 16), (0, 0, 0))
    d = ImageDraw.Draw(strip)
    labels = ["crop", "max of 14"] + [ds.CAR_KEYPOINT_NAMES[k] for k in (0, 4, 8, 10)]
    for k, (t, lab) in enumerate(zip(tiles, labels)):
        strip.paste(t, (k * size, 16))
        d.text((k * size + 4, 2), lab, fill=(255, 255, 255))
    strip.save(os.path.join(a.out, "heatmaps.png"))
    print(f"wrote {a.out}/keypoints.png, {a.out}/heatmaps.png")


if __name__ == "__main__":
    main()
