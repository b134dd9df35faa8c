"""Reading a keypoint dataset: `crossvs.keypoint_dataset.v1` (what `crossvs-sim dataset`
writes) or any COCO-keypoints folder with the same layout.

    DIR/manifest.json                 format, generator, seed, splits (count, cars), camera
    DIR/<split>/annotations.json      COCO keypoints (one category, 14 keypoints)
    DIR/<split>/images/NNNNNN.png

A COCO file whose category lists the car keypoints in another order (or by other names
that are the same set) is remapped to the firmware_core order by name. Each annotation is
one sample; images may hold several.
"""

import json
import os

import numpy as np

# firmware_core::category::CAR_KEYPOINT_NAMES, in order.
CAR_KEYPOINT_NAMES = [
    "L_F_WheelCenter", "R_F_WheelCenter", "L_B_WheelCenter", "R_B_WheelCenter",
    "L_HeadLight", "R_HeadLight", "L_TailLight", "R_TailLight",
    "L_SideViewMirror", "R_SideViewMirror",
    "L_F_RoofTop", "R_F_RoofTop", "L_B_RoofTop", "R_B_RoofTop",
]
FORMAT = "crossvs.keypoint_dataset.v1"


def flip_permutation(names=CAR_KEYPOINT_NAMES):
    """Index of each keypoint's mirror image (L_ <-> R_)."""
    perm = []
    for n in names:
        if n.startswith("L_"):
            m = "R_" + n[2:]
        elif n.startswith("R_"):
            m = "L_" + n[2:]
        else:
            m = n
        perm.append(names.index(m))
    return np.array(perm)


class Sample:
    __slots__ = ("image_path", "width", "height", "keypoints", "bbox", "car", "distance_m",
                 "azimuth_deg", "elevation_deg", "image_id")

    def __init__(self, **kw):
        for k in self.__slots__:
            setattr(self, k, kw.get(k))


def read_manifest(root):
    path = os.path.join(root, "manifest.json")
    if not os.path.isfile(path):
        return None
    with open(path) as f:
        return json.load(f)


def read_split(root, split):
    """The samples of one split, in annotation order."""
    path = os.path.join(root, split, "annotations.json")
    with open(path) as f:
        coco = json.load(f)
    cats = {c["id"]: c for c in coco.get("categories", [])}
    images = {im["id"]: im for im in coco["images"]}
    samples = []
    remaps = {}
    for a in coco["annotations"]:
        cat = cats.get(a.get("category_id", 1))
        names = cat["keypoints"] if cat else CAR_KEYPOINT_NAMES
        key = tuple(names)
        if key not in remaps:
            if sorted(names) != sorted(CAR_KEYPOINT_NAMES):
                raise ValueError(f"{path}: category keypoints {names} are not the car's")
            remaps[key] = np.array([names.index(n) for n in CAR_KEYPOINT_NAMES])
        kp = np.asarray(a["keypoints"], np.float64).reshape(-1, 3)[remaps[key]]
        im = images[a["image_id"]]
        samples.append(Sample(
            image_path=os.path.join(root, split, im["file_name"]),
            width=int(im["width"]), height=int(im["height"]), keypoints=kp,
            bbox=[float(v) for v in a["bbox"]], car=a.get("car"),
            distance_m=a.get("distance_m"), azimuth_deg=a.get("azimuth_deg"),
            elevation_deg=a.get("elevation_deg"), image_id=a["image_id"]))
    return samples


def load_image(path, retries=5):
    """HxWx3 uint8 RGB. Retried: a data set being (re)written may have a file half written."""
    import time

    from PIL import Image

    for attempt in range(retries + 1):
        try:
            with Image.open(path) as im:
                return np.asarray(im.convert("RGB"))
        except (OSError, ValueError, SyntaxError):
            if attempt == retries:
                raise
            time.sleep(2.0)


def annotations_stamp(root, split):
    """Changes when the split's annotations.json is rewritten (None while it is missing)."""
    try:
        st = os.stat(os.path.join(root, split, "annotations.json"))
        return st.st_mtime_ns, st.st_size
    except FileNotFoundError:
        return None


def dataset_version(root):
    """A short description of the data for model provenance."""
    m = read_manifest(root) or {}
    return {
        "format": m.get("format"),
        "generator": m.get("generator"),
        "seed": m.get("seed"),
        "cars": {s: v.get("cars") for s, v in m.get("splits", {}).items()},
        "counts": {s: v.get("count") for s, v in m.get("splits", {}).items()},
        "path": os.path.abspath(root),
    }
