"""The perception process's crop, in numpy only, so training sees exactly what
`crossvs-perception` feeds the network.

- `for_box` / `letterbox`: `perception_proc::geometry::CropTransform::for_box` and
  `::letterbox`, the same float64 operations in the same order.
- `warp`: OpenCV 4.6's `cv::warpAffine(src, dst, M, size, INTER_LINEAR, BORDER_CONSTANT, 0)`
  on 8-bit images (what `perception_proc::model::warp` calls), reproduced in its
  fixed-point arithmetic: the inverse matrix as `invertAffineTransform` computes it, source
  positions in 1/1024 then 1/32 pixel, the 15-bit bilinear weight table (whose (0, 0) entry
  is 32767, 0, 0, 1 because 32768 does not fit a short), round-half-up to 8 bits, zero
  outside the image.
- `normalise`: `perception_proc::model::bgr_to_planar_rgb` (float32, same operations).
- `jitter_box`: box scale/shift augmentation, applied to the box BEFORE `for_box`, so a
  jittered crop is still a crop the perception process could have made.

Pixel convention: pixel (i, j)'s centre is at (i, j); an image `w` wide spans
[-0.5, w - 0.5]. Boxes are edges in that convention (a COCO bbox [x, y, w, h] is
x_min = x, x_max = x + w). Images are HxWxC uint8 (channel order is irrelevant to the warp).
"""

import math

import numpy as np

DEFAULT_CROP_MARGIN = 1.25

INTER_BITS = 5
INTER_TAB_SIZE = 1 << INTER_BITS
AB_BITS = 10
AB_SCALE = 1 << AB_BITS
REMAP_BITS = 15


class Crop:
    """Similarity from image pixels to network-input pixels:
    x_in = scale * u + offset_x, y_in = scale * v + offset_y."""

    __slots__ = ("scale", "offset_x", "offset_y", "input_width", "input_height")

    def __init__(self, scale, offset_x, offset_y, input_width, input_height):
        self.scale = scale
        self.offset_x = offset_x
        self.offset_y = offset_y
        self.input_width = input_width
        self.input_height = input_height

    def image_to_input(self, u, v):
        return self.scale * u + self.offset_x, self.scale * v + self.offset_y

    def input_to_image(self, x, y):
        return (x - self.offset_x) / self.scale, (y - self.offset_y) / self.scale

    def affine_matrix(self):
        return np.array([[self.scale, 0.0, self.offset_x], [0.0, self.scale, self.offset_y]])

    def region(self):
        x0, y0 = self.input_to_image(-0.5, -0.5)
        x1, y1 = self.input_to_image(self.input_width - 0.5, self.input_height - 0.5)
        return x0, y0, x1, y1

    def as_dict(self):
        return {k: getattr(self, k) for k in self.__slots__}


def for_box(x_min, y_min, x_max, y_max, margin, input_width, input_height):
    """`CropTransform::for_box`; None where the Rust returns None."""
    vals = (x_min, y_min, x_max, y_max)
    if (not all(math.isfinite(v) for v in vals) or not x_max - x_min > 0.0
            or not y_max - y_min > 0.0 or input_width == 0 or input_height == 0
            or not math.isfinite(margin) or not margin > 0.0):
        return None
    cx = 0.5 * (x_min + x_max)
    cy = 0.5 * (y_min + y_max)
    aspect = float(input_width) / float(input_height)
    region_w = max(x_max - x_min, (y_max - y_min) * aspect)
    region_w *= margin
    scale = float(input_width) / region_w
    in_cx = 0.5 * float(input_width) - 0.5
    in_cy = 0.5 * float(input_height) - 0.5
    return Crop(scale, in_cx - scale * cx, in_cy - scale * cy, input_width, input_height)


def letterbox(width, height, input_width, input_height):
    """The whole image, aspect kept, centred, no margin (`CropTransform::letterbox`)."""
    return for_box(-0.5, -0.5, width - 0.5, height - 0.5, 1.0, input_width, input_height)


def coco_box_edges(bbox):
    """COCO [x, y, w, h] (top-left edge) to (x_min, y_min, x_max, y_max)."""
    x, y, w, h = (float(v) for v in bbox)
    return x, y, x + w, y + h


def _invert_affine(m):
    # cv::invertAffineTransform, double precision, same operation order.
    m = [float(v) for v in np.asarray(m, np.float64).reshape(6)]
    d = m[0] * m[4] - m[1] * m[3]
    d = 1.0 / d if d != 0.0 else 0.0
    a11 = m[4] * d
    a22 = m[0] * d
    a12 = -m[1] * d
    a21 = -m[3] * d
    b1 = -a11 * m[2] - a12 * m[5]
    b2 = -a21 * m[2] - a22 * m[5]
    return a11, a12, b1, a21, a22, b2


def _weight_table():
    # 15-bit bilinear weights by (fy * 32 + fx): (1-fx)(1-fy), fx(1-fy), (1-fx)fy, fx fy.
    f = np.arange(INTER_TAB_SIZE)
    fy, fx = np.meshgrid(f, f, indexing="ij")
    fy, fx = fy.reshape(-1), fx.reshape(-1)
    scale = (1 << REMAP_BITS) // (INTER_TAB_SIZE * INTER_TAB_SIZE)
    w = np.stack([(32 - fx) * (32 - fy), fx * (32 - fy), (32 - fx) * fy, fx * fy], 1) * scale
    # OpenCV's short table saturates 32768 to 32767 and gives the missing unit to the
    # last weight (its sum-correction step).
    w[0] = [32767, 0, 0, 1]
    return w.astype(np.int64)


_WEIGHTS = _weight_table()


def _cv_round(x):
    # saturate_cast<int>(double): round half to even, clamp to int32.
    return np.clip(np.rint(x), -2**31, 2**31 - 1).astype(np.int64)


def warp(image, matrix, out_width, out_height):
    """`cv::warpAffine(image, M=matrix, (out_width, out_height), INTER_LINEAR,
    BORDER_CONSTANT, 0)` for an HxW or HxWxC uint8 image; `matrix` maps image to output."""
    img = np.asarray(image)
    if img.dtype != np.uint8:
        raise ValueError(f"warp expects uint8, got {img.dtype}")
    squeeze = img.ndim == 2
    if squeeze:
        img = img[:, :, None]
    h, w, c = img.shape
    a11, a12, b1, a21, a22, b2 = _invert_affine(matrix)
    xs = np.arange(out_width, dtype=np.float64)
    ys = np.arange(out_height, dtype=np.float64)
    round_delta = AB_SCALE // INTER_TAB_SIZE // 2
    adelta = _cv_round(a11 * xs * AB_SCALE)
    bdelta = _cv_round(a21 * xs * AB_SCALE)
    x0 = _cv_round((a12 * ys + b1) * AB_SCALE) + round_delta
    y0 = _cv_round((a22 * ys + b2) * AB_SCALE) + round_delta
    shift = AB_BITS - INTER_BITS
    big_x = (x0[:, None] + adelta[None, :]) >> shift
    big_y = (y0[:, None] + bdelta[None, :]) >> shift
    sx = np.clip(big_x >> INTER_BITS, -32768, 32767)
    sy = np.clip(big_y >> INTER_BITS, -32768, 32767)
    alpha = (big_y & (INTER_TAB_SIZE - 1)) * INTER_TAB_SIZE + (big_x & (INTER_TAB_SIZE - 1))
    wts = _WEIGHTS[alpha]  # out_h x out_w x 4
    acc = np.zeros((out_height, out_width, c), np.int64)
    for k, (dy, dx) in enumerate(((0, 0), (0, 1), (1, 0), (1, 1))):
        px = sx + dx
        py = sy + dy
        inside = (px >= 0) & (px < w) & (py >= 0) & (py < h)
        vals = img[np.clip(py, 0, h - 1), np.clip(px, 0, w - 1)].astype(np.int64)
        vals *= inside[:, :, None]
        acc += vals * wts[:, :, k:k + 1]
    out = np.clip((acc + (1 << (REMAP_BITS - 1))) >> REMAP_BITS, 0, 255).astype(np.uint8)
    return out[:, :, 0] if squeeze else out


def crop_image(image, crop):
    """The network input crop (uint8, input_height x input_width x C) of `image`."""
    return warp(image, crop.affine_matrix(), crop.input_width, crop.input_height)


def valid_mask(image_width, image_height, crop):
    """True where the crop samples inside the image (False in the zero padding), to keep
    colour augmentation off the padding."""
    xs = np.arange(crop.input_width, dtype=np.float64)
    ys = np.arange(crop.input_height, dtype=np.float64)
    u, _ = crop.input_to_image(xs, 0.0)
    _, v = crop.input_to_image(0.0, ys)
    mx = (u > -1.0) & (u < image_width)
    my = (v > -1.0) & (v < image_height)
    return my[:, None] & mx[None, :]


def normalise(crop_rgb, mean, std):
    """HxWx3 uint8 RGB to 3xHxW float32 `(v / 255 - mean) / std`, computed as the
    perception process does (`v * (1 / (255 std)) + (-mean / std)` in float32)."""
    mean = np.asarray(mean, np.float32)
    std = np.asarray(std, np.float32)
    scale = np.float32(1.0) / (np.float32(255.0) * std)
    bias = -mean / std
    px = np.asarray(crop_rgb).astype(np.float32)
    out = px * scale[None, None, :] + bias[None, None, :]
    return np.ascontiguousarray(out.transpose(2, 0, 1))


def jitter_box(box, rng, scale=(0.85, 1.2), aspect=0.1, shift=0.08):
    """A box around `box` as an imperfect detector would give: its size scaled by a
    log-uniform factor in `scale` (each side further by up to +-`aspect`), its centre moved
    by up to +-`shift` of the box size."""
    x_min, y_min, x_max, y_max = box
    w, h = x_max - x_min, y_max - y_min
    s = math.exp(rng.uniform(math.log(scale[0]), math.log(scale[1])))
    sw = s * math.exp(rng.uniform(-aspect, aspect))
    sh = s * math.exp(rng.uniform(-aspect, aspect))
    cx = 0.5 * (x_min + x_max) + rng.uniform(-shift, shift) * w
    cy = 0.5 * (y_min + y_max) + rng.uniform(-shift, shift) * h
    return cx - 0.5 * w * sw, cy - 0.5 * h * sh, cx + 0.5 * w * sw, cy + 0.5 * h * sh
