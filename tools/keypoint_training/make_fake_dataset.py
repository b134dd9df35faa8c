#!/usr/bin/env python3
"""Writes a small stand-in dataset in the `crossvs.keypoint_dataset.v1` layout, for
developing and testing the training tools without the renderer: the mean car shape
(shared/reference car-keypoints.md) at random poses 4-10 m away, projected through a
pinhole camera into 856x480 images; a dark body polygon, and each keypoint a small disc of
its own colour where it faces the camera (COCO v = 2), undrawn where it faces away (v = 1),
v = 0 outside the image. Not a substitute for rendered cars.

Usage: make_fake_dataset.py OUT_DIR [--train 64] [--val 16] [--test 16] [--seed 1]
"""

import argparse
import colorsys
import json
import math
import os

import numpy as np
from PIL import Image, ImageDraw

from dataset import CAR_KEYPOINT_NAMES, FORMAT

MEAN_SHAPE = np.array([
    [2.5447, -3.7577, -1.5125], [-3.0188, -3.8300, -1.5128], [2.2950, 3.4357, -1.2746],
    [-2.8187, 3.3599, -1.2430], [1.8002, -5.7926, -0.2371], [-2.2685, -5.8769, -0.2381],
    [1.5809, 5.3567, 0.2227], [-2.1554, 5.3089, 0.2352], [2.6917, -1.6341, 0.8413],
    [-3.1261, -1.7055, 0.8464], [1.6331, -0.9118, 1.9708], [-2.0508, -0.9471, 1.9701],
    [1.4829, 2.6154, 2.0137], [-1.9433, 2.6160, 2.0160]])
W, H = 856, 480
CAMERA = {"width": W, "height": H, "fx": 537.0, "fy": 537.0, "cx": 427.5, "cy": 239.5,
          "dist": [0.0, 0.0, 0.0, 0.0, 0.0]}


def render(rng, car_scale):
    shape = MEAN_SHAPE * car_scale
    shape = shape - shape.mean(0)
    az = rng.uniform(0, 2 * math.pi)
    el = math.radians(rng.uniform(5, 35))
    dist = rng.uniform(4.0, 10.0)
    # Camera on a sphere around the car, looking at its centre (car z up).
    cam = dist * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    fwd = -cam / np.linalg.norm(cam)
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    rel = shape - cam
    xc, yc, zc = rel @ right, rel @ down, rel @ fwd
    jitter = rng.normal(0, 25, 2)
    u = CAMERA["fx"] * xc / zc + CAMERA["cx"] + jitter[0]
    v = CAMERA["fy"] * yc / zc + CAMERA["cy"] + jitter[1]
    facing = np.einsum("ij,ij->i", shape, cam - shape) > 0
    return np.stack([u, v], 1), facing, dist, math.degrees(az), math.degrees(el)


def write_split(root, split, count, rng, cars):
    os.makedirs(os.path.join(root, split, "images"), exist_ok=True)
    colours = [tuple(int(255 * c) for c in colorsys.hsv_to_rgb(k / 14.0, 0.9, 1.0)) for k in range(14)]
    images, anns = [], []
    for i in range(count):
        car = cars[i % len(cars)]
        uv, facing, dist, az, el = render(rng, 0.38 * (0.9 + 0.05 * (car % 5)))
        top = np.array(rng.integers(40, 200, 3))
        bottom = np.array(rng.integers(40, 200, 3))
        t = np.linspace(0, 1, H)[:, None, None]
        bg = (top * (1 - t) + bottom * t) * np.ones((1, W, 1))
        bg += rng.normal(0, 6, (H, W, 3))
        im = Image.fromarray(np.clip(bg, 0, 255).astype(np.uint8))
        d = ImageDraw.Draw(im)
        hull = uv[[4, 5, 11, 13, 7, 6, 12, 10]]
        d.polygon([tuple(p) for p in hull], fill=(30, 30, 40))
        inside = (uv[:, 0] >= 0) & (uv[:, 0] <= W) & (uv[:, 1] >= 0) & (uv[:, 1] <= H)
        vis = np.where(inside, np.where(facing, 2, 1), 0)
        r = max(2.0, 60.0 / dist)
        for k in range(14):
            if vis[k] == 2:
                x, y = uv[k]
                d.ellipse([x - r, y - r, x + r, y + r], fill=colours[k])
        name = f"images/{i:06d}.png"
        im.save(os.path.join(root, split, name))
        x0, y0 = uv.min(0) - 8
        x1, y1 = uv.max(0) + 8
        images.append({"id": i, "file_name": name, "width": W, "height": H})
        kp = []
        for k in range(14):
            kp += [float(uv[k, 0]), float(uv[k, 1]), int(vis[k])]
        anns.append({"id": i, "image_id": i, "category_id": 1,
                     "bbox": [float(x0), float(y0), float(x1 - x0), float(y1 - y0)],
                     "keypoints": kp, "num_keypoints": int((vis > 0).sum()), "car": f"fake{car}",
                     "distance_m": dist, "azimuth_deg": az, "elevation_deg": el})
    coco = {"images": images, "annotations": anns,
            "categories": [{"id": 1, "name": "car", "keypoints": CAR_KEYPOINT_NAMES, "skeleton": []}]}
    with open(os.path.join(root, split, "annotations.json"), "w") as f:
        json.dump(coco, f)
    return {"count": count, "cars": [f"fake{c}" for c in cars]}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out")
    ap.add_argument("--train", type=int, default=64)
    ap.add_argument("--val", type=int, default=16)
    ap.add_argument("--test", type=int, default=16)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    splits = {
        "train": write_split(a.out, "train", a.train, rng, [0, 1, 2, 3]),
        "val": write_split(a.out, "val", a.val, rng, [4]),
        "test": write_split(a.out, "test", a.test, rng, [5]),
    }
    manifest = {"format": FORMAT, "generator": "make_fake_dataset.py", "seed": a.seed,
                "pixel_convention": "centre_at_integer", "splits": splits, "camera": CAMERA}
    with open(os.path.join(a.out, "manifest.json"), "w") as f:
        json.dump(manifest, f, indent=1)
    print(f"wrote {a.out}: {a.train}/{a.val}/{a.test} images")


if __name__ == "__main__":
    main()
