"""Keypoint metrics shared by validation (train.py) and evaluation (evaluate.py), numpy only.

Per crop, from the last stack's heatmaps decoded as the perception process does
(decode.py):
- PCK@2px at heatmap scale: visible keypoints (COCO v = 2) whose decoded cell position is
  within 2 cells of the true one (the usual 64x64 "2 px");
- image-pixel error of visible keypoints (Euclidean, full-image pixels);
- confidence against the threshold (default 0.3): visible over it, occluded (v = 1) and
  outside (v = 0) under it.
"""

import numpy as np

from crop import DEFAULT_CROP_MARGIN, coco_box_edges, for_box, letterbox
from decode import decode_keypoints
from targets import input_to_cell


def sample_crop(sample, input_width, input_height, margin=DEFAULT_CROP_MARGIN, box="gt"):
    """The crop evaluation uses: the annotation's box (`gt`) or the whole frame
    (`letterbox`, what the perception process does without a box)."""
    if box == "letterbox":
        return letterbox(sample.width, sample.height, input_width, input_height)
    x0, y0, x1, y1 = coco_box_edges(sample.bbox)
    return for_box(x0, y0, x1, y1, margin, input_width, input_height)


class Accumulator:
    def __init__(self, names, threshold=0.3, modulate_sigma=None):
        self.names = list(names)
        self.threshold = threshold
        self.modulate_sigma = modulate_sigma
        k = len(self.names)
        self.img_err = [[] for _ in range(k)]
        self.cell_err = [[] for _ in range(k)]
        self.conf_by_vis = {0: [[] for _ in range(k)], 1: [[] for _ in range(k)],
                            2: [[] for _ in range(k)]}
        self.outside_usable = []
        self.crops = 0

    def add(self, heatmaps, crop, sample):
        """heatmaps: K x h x w (last stack) of one crop of `sample`."""
        k, h, w = heatmaps.shape
        kps, cells = decode_keypoints(heatmaps, crop, sample.width, sample.height, self.threshold,
                                      self.modulate_sigma)
        gt = sample.keypoints
        xi, yi = crop.image_to_input(gt[:, 0], gt[:, 1])
        gcx, gcy = input_to_cell(xi, yi, crop.input_width / w, crop.input_height / h)
        self.crops += 1
        for j in range(k):
            vis = int(gt[j, 2])
            conf = float(kps[j, 2]) if np.isfinite(kps[j, 2]) else 0.0
            self.conf_by_vis[vis][j].append(conf)
            if vis == 0:
                self.outside_usable.append(bool(kps[j, 3]))
            if vis == 2:
                self.img_err[j].append(float(np.hypot(kps[j, 0] - gt[j, 0], kps[j, 1] - gt[j, 1])))
                self.cell_err[j].append(float(np.hypot(cells[j, 0] - gcx[j], cells[j, 1] - gcy[j])))

    def summary(self):
        t = self.threshold
        img = np.array([e for per in self.img_err for e in per])
        cell = np.array([e for per in self.cell_err for e in per])
        vis = np.array([c for per in self.conf_by_vis[2] for c in per])
        occ = np.array([c for per in self.conf_by_vis[1] for c in per])
        out = np.array([c for per in self.conf_by_vis[0] for c in per])

        def frac(a, cond):
            return float(cond(a).mean()) if a.size else float("nan")

        def pct(a, q):
            return float(np.percentile(a, q)) if a.size else float("nan")

        return {
            "crops": self.crops,
            "visible_keypoints": int(img.size),
            "pck2_heatmap": frac(cell, lambda a: a <= 2.0),
            "img_err_median_px": pct(img, 50),
            "img_err_p90_px": pct(img, 90),
            "img_err_mean_px": float(img.mean()) if img.size else float("nan"),
            "cell_err_median": pct(cell, 50),
            "visible_over_threshold": frac(vis, lambda a: a >= t),
            "occluded_under_threshold": frac(occ, lambda a: a < t),
            "outside_under_threshold": frac(out, lambda a: a < t),
            # What the servo sees: an outside keypoint is dropped if under the threshold
            # or decoded outside the image.
            "outside_not_usable": frac(np.array(self.outside_usable, bool), lambda a: ~a),
            "occluded_keypoints": int(occ.size),
            "outside_keypoints": int(out.size),
            "visibility_accuracy": frac(np.concatenate([vis >= t, occ < t, out < t]).astype(float),
                                        lambda a: a > 0.5),
            "threshold": t,
        }

    def per_keypoint(self):
        rows = []
        t = self.threshold
        for j, name in enumerate(self.names):
            img = np.array(self.img_err[j])
            cell = np.array(self.cell_err[j])
            vis = np.array(self.conf_by_vis[2][j])
            occ = np.array(self.conf_by_vis[1][j])
            rows.append({
                "keypoint": name,
                "visible": int(img.size),
                "pck2_heatmap": float((cell <= 2.0).mean()) if cell.size else float("nan"),
                "img_err_median_px": float(np.median(img)) if img.size else float("nan"),
                "img_err_p90_px": float(np.percentile(img, 90)) if img.size else float("nan"),
                "visible_over_threshold": float((vis >= t).mean()) if vis.size else float("nan"),
                "occluded": int(occ.size),
                "occluded_under_threshold": float((occ < t).mean()) if occ.size else float("nan"),
            })
        return rows


def format_summary(s):
    return (f"PCK@2 {100 * s['pck2_heatmap']:.1f}% | img err median {s['img_err_median_px']:.2f} px "
            f"p90 {s['img_err_p90_px']:.2f} px | visible>=thr {100 * s['visible_over_threshold']:.1f}% "
            f"occluded<thr {100 * s['occluded_under_threshold']:.1f}% "
            f"outside<thr {100 * s['outside_under_threshold']:.1f}% | vis acc "
            f"{100 * s['visibility_accuracy']:.1f}% ({s['crops']} crops, "
            f"{s['visible_keypoints']} visible kp)")


def format_table(rows):
    head = ("| keypoint | visible | PCK@2 (%) | img err median (px) | p90 (px) | visible >= thr (%) "
            "| occluded | occluded < thr (%) |")
    lines = [head, "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['keypoint']} | {r['visible']} | {100 * r['pck2_heatmap']:.1f} | "
            f"{r['img_err_median_px']:.2f} | {r['img_err_p90_px']:.2f} | "
            f"{100 * r['visible_over_threshold']:.1f} | {r['occluded']} | "
            f"{100 * r['occluded_under_threshold']:.1f} |")
    return "\n".join(lines)
