"""Heatmap decoding as `perception_proc/src/decode.rs` and `keypoint.rs` do it, in numpy, so
validation and evaluation score what the perception process would report.

Per heatmap: argmax (first maximum in row-major order, NaN ignored); with a full 3x3
neighbourhood, one Newton step on the log-heatmap (values floored at 1e-10), taken when the
log-Hessian is negative definite (hxx < 0, det > 1e-12), clamped to half a cell; otherwise
1-D parabolas on the raw values per axis; the argmax itself at borders. Coordinates are in
cells with cell centres at integers. Confidence = peak value clamped to [0, 1].
"""

import math

import numpy as np

LOG_FLOOR = float(np.float32(1e-10))  # the Rust constant is f32


def _clamp_half(v):
    return min(max(v, -0.5), 0.5)


def _parabola(a, b, c):
    denom = a - 2.0 * b + c
    if math.isnan(denom) or denom >= 0.0 or not math.isfinite(a) or not math.isfinite(c):
        return 0.0
    return _clamp_half(0.5 * (a - c) / denom)


def decode_heatmap(hm):
    """(x, y, peak) of one h x w heatmap; None when no value is finite."""
    hm = np.asarray(hm, np.float32)
    h, w = hm.shape
    flat = hm.reshape(-1)
    finite = np.isfinite(flat)
    if not finite.any():
        return None
    masked = np.where(finite, flat, -np.inf)
    index = int(np.argmax(masked))
    peak = float(flat[index])
    ix, iy = index % w, index // w

    def at(x, y):
        v = float(hm[y, x])
        return v if math.isfinite(v) else math.nan

    has_x = 0 < ix < w - 1
    has_y = 0 < iy < h - 1
    if has_x and has_y:
        def lg(x, y):
            # f64::max ignores NaN: a non-finite neighbour counts as the floor.
            v = at(x, y)
            return math.log(LOG_FLOOR if math.isnan(v) else max(v, LOG_FLOOR))

        c = lg(ix, iy)
        gx = 0.5 * (lg(ix + 1, iy) - lg(ix - 1, iy))
        gy = 0.5 * (lg(ix, iy + 1) - lg(ix, iy - 1))
        hxx = lg(ix + 1, iy) - 2.0 * c + lg(ix - 1, iy)
        hyy = lg(ix, iy + 1) - 2.0 * c + lg(ix, iy - 1)
        hxy = 0.25 * (lg(ix + 1, iy + 1) - lg(ix + 1, iy - 1) - lg(ix - 1, iy + 1)
                      + lg(ix - 1, iy - 1))
        det = hxx * hyy - hxy * hxy
        if hxx < 0.0 and det > 1e-12 and math.isfinite(gx) and math.isfinite(gy) \
                and math.isfinite(det):
            dx = -(hyy * gx - hxy * gy) / det
            dy = -(hxx * gy - hxy * gx) / det
            if math.isfinite(dx) and math.isfinite(dy):
                return ix + _clamp_half(dx), iy + _clamp_half(dy), peak
    dx = _parabola(at(ix - 1, iy), at(ix, iy), at(ix + 1, iy)) if has_x else 0.0
    dy = _parabola(at(ix, iy - 1), at(ix, iy), at(ix, iy + 1)) if has_y else 0.0
    return ix + dx, iy + dy, peak


def modulate(hm, sigma):
    """DARK's distribution modulation: the heatmap blurred by a Gaussian of `sigma` cells
    (edge values repeated past the border, NaN as 0), rescaled to the raw maximum. Not what
    decode.rs does: an evaluation option (`evaluate.py --modulate`), measured without gain
    on the shipped model (perception_proc/README.md)."""
    hm = np.nan_to_num(np.asarray(hm, np.float64), nan=0.0)
    r = max(1, int(math.ceil(3.0 * sigma)))
    x = np.arange(-r, r + 1, dtype=np.float64)
    k = np.exp(-x * x / (2.0 * sigma * sigma))
    k /= k.sum()
    p = np.pad(hm, r, mode="edge")
    rows = np.apply_along_axis(lambda a: np.convolve(a, k, "valid"), 1, p)
    out = np.apply_along_axis(lambda a: np.convolve(a, k, "valid"), 0, rows)
    if out.max() > 0.0:
        out *= hm.max() / out.max()
    return out.astype(np.float32)


def decode_heatmaps(hms, modulate_sigma=None):
    """K x h x w heatmaps to a K x 3 array of (x_cell, y_cell, confidence); NaN rows for
    heatmaps without a finite value. With `modulate_sigma`, the position comes from the
    modulated heatmap (`modulate`) and the confidence stays the raw peak."""
    out = np.full((hms.shape[0], 3), np.nan)
    for k in range(hms.shape[0]):
        r = decode_heatmap(hms[k])
        if r is not None and modulate_sigma:
            m = decode_heatmap(modulate(hms[k], modulate_sigma))
            r = (m[0], m[1], r[2])
        if r is not None:
            out[k] = (r[0], r[1], min(max(r[2], 0.0), 1.0))
    return out


def heatmap_to_input(x, y, stride_x, stride_y):
    """Cell coordinates to input pixels: cell j's centre is input pixel s*(j + 0.5) - 0.5."""
    return stride_x * (x + 0.5) - 0.5, stride_y * (y + 0.5) - 0.5


def input_to_heatmap(x, y, stride_x, stride_y):
    return (x + 0.5) / stride_x - 0.5, (y + 0.5) / stride_y - 0.5


def decode_keypoints(hms, crop, image_width, image_height, threshold=0.3, modulate_sigma=None):
    """Heatmaps of one crop to image keypoints: K x 4 array (u, v, confidence, usable),
    usable as the perception process's DETECTED without LOW_CONFIDENCE."""
    k, h, w = hms.shape
    sx = crop.input_width / w
    sy = crop.input_height / h
    cells = decode_heatmaps(hms, modulate_sigma)
    xi, yi = heatmap_to_input(cells[:, 0], cells[:, 1], sx, sy)
    u, v = crop.input_to_image(xi, yi)
    conf = cells[:, 2]
    inside = (u >= 0.0) & (v >= 0.0) & (u <= image_width) & (v <= image_height)
    usable = inside & (conf >= threshold)
    return np.stack([u, v, conf, usable.astype(np.float64)], 1), cells
