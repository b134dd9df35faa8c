//! Boxes and the crop transform between full-image pixels and network-input pixels.
//!
//! Convention everywhere in this crate: pixel `(i, j)`'s centre is at the continuous
//! coordinate `(i, j)` (OpenCV's convention, the one camera intrinsics use), so an image
//! `w` pixels wide spans `[-0.5, w - 0.5]`.

/// An axis-aligned box in full-image pixels (edges, continuous coordinates).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BoxPx {
    /// Left edge.
    pub x_min: f64,
    /// Top edge.
    pub y_min: f64,
    /// Right edge.
    pub x_max: f64,
    /// Bottom edge.
    pub y_max: f64,
}

impl BoxPx {
    /// The box covering a whole `width x height` image.
    pub fn full_image(width: u32, height: u32) -> Self {
        Self {
            x_min: -0.5,
            y_min: -0.5,
            x_max: width as f64 - 0.5,
            y_max: height as f64 - 0.5,
        }
    }

    /// Width, pixels.
    pub fn width(&self) -> f64 {
        self.x_max - self.x_min
    }

    /// Height, pixels.
    pub fn height(&self) -> f64 {
        self.y_max - self.y_min
    }

    /// Centre `(x, y)`.
    pub fn centre(&self) -> (f64, f64) {
        (
            0.5 * (self.x_min + self.x_max),
            0.5 * (self.y_min + self.y_max),
        )
    }

    /// Area, square pixels (0 for an inverted box).
    pub fn area(&self) -> f64 {
        self.width().max(0.0) * self.height().max(0.0)
    }

    /// True when all edges are finite and the box has positive width and height.
    pub fn is_valid(&self) -> bool {
        [self.x_min, self.y_min, self.x_max, self.y_max]
            .iter()
            .all(|v| v.is_finite())
            && self.width() > 0.0
            && self.height() > 0.0
    }

    /// Intersection over union with `other` (0 when either is empty).
    pub fn iou(&self, other: &BoxPx) -> f64 {
        let ix = (self.x_max.min(other.x_max) - self.x_min.max(other.x_min)).max(0.0);
        let iy = (self.y_max.min(other.y_max) - self.y_min.max(other.y_min)).max(0.0);
        let inter = ix * iy;
        let union = self.area() + other.area() - inter;
        if union > 0.0 {
            inter / union
        } else {
            0.0
        }
    }

    /// The box clipped to a `width x height` image.
    pub fn clipped(&self, width: u32, height: u32) -> Self {
        let full = Self::full_image(width, height);
        Self {
            x_min: self.x_min.clamp(full.x_min, full.x_max),
            y_min: self.y_min.clamp(full.y_min, full.y_max),
            x_max: self.x_max.clamp(full.x_min, full.x_max),
            y_max: self.y_max.clamp(full.y_min, full.y_max),
        }
    }
}

/// A similarity (scale + offset, same scale on both axes) from full-image pixels to the
/// pixels of a network input of size `input_width x input_height`:
/// `x_in = scale * u + offset_x`, `y_in = scale * v + offset_y`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CropTransform {
    /// Network-input pixels per image pixel.
    pub scale: f64,
    /// Added to `scale * u`.
    pub offset_x: f64,
    /// Added to `scale * v`.
    pub offset_y: f64,
    /// Network input width, pixels.
    pub input_width: u32,
    /// Network input height, pixels.
    pub input_height: u32,
}

impl CropTransform {
    /// The transform that maps the crop region centred on `bbox` to the network input.
    ///
    /// The region has the network input's aspect ratio, is centred on the box, and is
    /// `margin` times the smallest such region that contains the box (the hourglass papers
    /// pad the box by 25 %: `margin = 1.25`). Parts of the region outside the image become
    /// zero padding in the crop. Returns `None` for an invalid box, a zero-sized input or a
    /// margin that is not finite and positive.
    pub fn for_box(bbox: &BoxPx, margin: f64, input_width: u32, input_height: u32) -> Option<Self> {
        if !bbox.is_valid()
            || input_width == 0
            || input_height == 0
            || margin.is_nan()
            || margin <= 0.0
            || !margin.is_finite()
        {
            return None;
        }
        let (cx, cy) = bbox.centre();
        let aspect = input_width as f64 / input_height as f64;
        // Region size in image pixels (edge to edge) with the input's aspect ratio.
        let mut region_w = bbox.width().max(bbox.height() * aspect);
        region_w *= margin;
        let scale = input_width as f64 / region_w;
        // Region edges map to input edges: the region's left edge (cx - region_w/2) maps to
        // input coordinate -0.5, its centre to the input's centre.
        let in_cx = 0.5 * input_width as f64 - 0.5;
        let in_cy = 0.5 * input_height as f64 - 0.5;
        Some(Self {
            scale,
            offset_x: in_cx - scale * cx,
            offset_y: in_cy - scale * cy,
            input_width,
            input_height,
        })
    }

    /// The transform that letterboxes the whole `width x height` image into the input
    /// (aspect ratio kept, centred, no margin).
    pub fn letterbox(width: u32, height: u32, input_width: u32, input_height: u32) -> Option<Self> {
        Self::for_box(
            &BoxPx::full_image(width, height),
            1.0,
            input_width,
            input_height,
        )
    }

    /// Full-image pixel to network-input pixel.
    pub fn image_to_input(&self, u: f64, v: f64) -> (f64, f64) {
        (
            self.scale * u + self.offset_x,
            self.scale * v + self.offset_y,
        )
    }

    /// Network-input pixel to full-image pixel.
    pub fn input_to_image(&self, x: f64, y: f64) -> (f64, f64) {
        (
            (x - self.offset_x) / self.scale,
            (y - self.offset_y) / self.scale,
        )
    }

    /// The 2x3 affine matrix (row-major) for OpenCV's `warpAffine`, image to input.
    pub fn affine_matrix(&self) -> [[f64; 3]; 2] {
        [
            [self.scale, 0.0, self.offset_x],
            [0.0, self.scale, self.offset_y],
        ]
    }

    /// The image region the network input covers (edges, image pixels).
    pub fn region(&self) -> BoxPx {
        let (x_min, y_min) = self.input_to_image(-0.5, -0.5);
        let (x_max, y_max) = self.input_to_image(
            self.input_width as f64 - 0.5,
            self.input_height as f64 - 0.5,
        );
        BoxPx {
            x_min,
            y_min,
            x_max,
            y_max,
        }
    }
}

/// Heatmap cell coordinates to network-input pixels for a heatmap `stride_x x stride_y`
/// times smaller than the input: cell `j` averages input pixels `stride*j .. stride*j +
/// stride - 1`, so its centre is at `stride * (j + 0.5) - 0.5`.
pub fn heatmap_to_input(x: f64, y: f64, stride_x: f64, stride_y: f64) -> (f64, f64) {
    (stride_x * (x + 0.5) - 0.5, stride_y * (y + 0.5) - 0.5)
}

/// Inverse of [`heatmap_to_input`].
pub fn input_to_heatmap(x: f64, y: f64, stride_x: f64, stride_y: f64) -> (f64, f64) {
    ((x + 0.5) / stride_x - 0.5, (y + 0.5) / stride_y - 0.5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn region_is_centred_with_margin_and_aspect() {
        let b = BoxPx {
            x_min: 100.0,
            y_min: 50.0,
            x_max: 300.0,
            y_max: 150.0,
        };
        let t = CropTransform::for_box(&b, 1.25, 256, 256).unwrap();
        let r = t.region();
        assert!((r.width() - 250.0).abs() < 1e-9);
        assert!((r.height() - 250.0).abs() < 1e-9);
        assert!((r.centre().0 - 200.0).abs() < 1e-9 && (r.centre().1 - 100.0).abs() < 1e-9);

        let t = CropTransform::for_box(&b, 1.0, 128, 64).unwrap();
        let r = t.region();
        assert!((r.width() - 200.0).abs() < 1e-9 && (r.height() - 100.0).abs() < 1e-9);
    }

    #[test]
    fn rejects_bad_boxes() {
        let b = BoxPx {
            x_min: 1.0,
            y_min: 1.0,
            x_max: 1.0,
            y_max: 5.0,
        };
        assert!(CropTransform::for_box(&b, 1.25, 256, 256).is_none());
        let b = BoxPx {
            x_max: f64::NAN,
            ..b
        };
        assert!(CropTransform::for_box(&b, 1.25, 256, 256).is_none());
        assert!(CropTransform::letterbox(640, 480, 0, 256).is_none());
        assert!(CropTransform::letterbox(640, 480, 256, 256).is_some());
    }

    #[test]
    fn iou_of_known_boxes() {
        let a = BoxPx {
            x_min: 0.0,
            y_min: 0.0,
            x_max: 2.0,
            y_max: 2.0,
        };
        let b = BoxPx {
            x_min: 1.0,
            y_min: 0.0,
            x_max: 3.0,
            y_max: 2.0,
        };
        assert!((a.iou(&b) - 2.0 / 6.0).abs() < 1e-12);
        assert_eq!(a.iou(&a), 1.0);
    }

    #[test]
    fn heatmap_mapping_round_trips() {
        let (x, y) = heatmap_to_input(10.25, 3.5, 4.0, 4.0);
        assert_eq!((x, y), (42.5, 15.5));
        let (hx, hy) = input_to_heatmap(x, y, 4.0, 4.0);
        assert!((hx - 10.25).abs() < 1e-12 && (hy - 3.5).abs() < 1e-12);
    }
}
