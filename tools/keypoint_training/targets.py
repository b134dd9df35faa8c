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


def loss_weights(points_input, in_image, heatmap_width, heatmap_height, input_width,
                 input_height, fg_weight, sigma=DEFAULT_SIGMA):
    """Per-cell loss weights 1 + fg_weight * max_k exp(-r_k^2 / 2 (2 sigma)^2) around every
    keypoint that is in the image (v = 1 or 2), h x w float32.

    More weight near keypoints shortens the phase where a network predicts all zeros (the
    targets cover a fraction of a percent of the cells). The weight depends on where the
    keypoints are, not on whether they are seen, so at a keypoint the loss still pulls the
    prediction to the probability of "visible" (an occluded keypoint's zero target weighs
    as much as a visible one's peak): the confidence stays calibrated."""
    pts = np.asarray(points_input, np.float64).reshape(-1, 2)
    keep = np.asarray(in_image, bool).reshape(-1) & np.isfinite(pts).all(1)
    w = np.ones((heatmap_height, heatmap_width), np.float32)
    if fg_weight <= 0.0 or not keep.any():
        return w
    cx, cy = input_to_cell(pts[keep, 0], pts[keep, 1], input_width / heatmap_width,
                           input_height / heatmap_height)
    xs = np.arange(heatmap_width, dtype=np.float64)
    ys = np.arange(heatmap_height, dtype=np.float64)
    k2 = 1.0 / (2.0 * (2.0 * sigma) ** 2)
    g = np.exp(-((ys[None, :, None] - cy[:, None, None]) ** 2
                 + (xs[None, None, :] - cx[:, None, None]) ** 2) * k2).max(0)
    return (1.0 + fg_weight * g).astype(np.float32)
