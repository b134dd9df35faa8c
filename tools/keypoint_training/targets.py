"""Heatmap targets in the decoder's cell convention (numpy only).

Heatmap cell j of a heatmap s times smaller than the input covers input pixels
s*j .. s*j + s - 1, so its centre is input pixel s*(j + 0.5) - 0.5 and an input pixel x is
cell coordinate (x + 0.5) / s - 0.5 (perception_proc's `geometry::input_to_heatmap`). The
target of a visible keypoint is a sampled Gaussian exp(-r^2 / 2 sigma^2) centred at that
sub-cell position, so the decoder's log-Newton step lands on it exactly (a sampled Gaussian
is the case the decoder is exact for).

sigma = 1 cell by default (4 input pixels at 256 -> 64): the smallest blob that still
spans the 3x3 neighbourhood the decoder reads, and the sigma with the decoder's smallest
error under noise (perception_proc README, "Measured").

Occluded (COCO v = 1) and outside (v = 0) keypoints, and visible ones whose position falls
outside the crop, get an all-zero heatmap: the peak value then means "visible here", which
is what the perception process's confidence threshold tests.
"""

import numpy as np

DEFAULT_SIGMA = 1.0


def input_to_cell(x, y, stride_x, stride_y):
    return (x + 0.5) / stride_x - 0.5, (y + 0.5) / stride_y - 0.5


def heatmap_targets(points_input, visible, heatmap_width, heatmap_height, input_width,
                    input_height, sigma=DEFAULT_SIGMA):
    """K x heatmap_height x heatmap_width float32 targets.

    points_input: K x 2 keypoints in network-input pixels; visible: K booleans (COCO v = 2).
    Returns (targets, cells, used) with cells the K x 2 sub-cell centres and used the
    keypoints that got a Gaussian."""
    pts = np.asarray(points_input, np.float64).reshape(-1, 2)
    vis = np.asarray(visible, bool).reshape(-1)
    sx = input_width / heatmap_width
    sy = input_height / heatmap_height
    cx, cy = input_to_cell(pts[:, 0], pts[:, 1], sx, sy)
    inside = (cx >= -0.5) & (cx <= heatmap_width - 0.5) & (cy >= -0.5) & (cy <= heatmap_height - 0.5)
    used = vis & inside & np.isfinite(cx) & np.isfinite(cy)
    xs = np.arange(heatmap_width, dtype=np.float64)
    ys = np.arange(heatmap_height, dtype=np.float64)
    k2 = 1.0 / (2.0 * sigma * sigma)
    gx = np.exp(-((xs[None, :] - np.where(used, cx, 0.0)[:, None]) ** 2) * k2)
    gy = np.exp(-((ys[None, :] - np.where(used, cy, 0.0)[:, None]) ** 2) * k2)
    hm = gy[:, :, None] * gx[:, None, :]
    hm[~used] = 0.0
    return hm.astype(np.float32), np.stack([cx, cy], 1), used
