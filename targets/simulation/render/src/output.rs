//! What a render produces: the image, keypoint labels, the silhouette's box; PNG files and
//! keypoint markers drawn for a human to look at.

use std::io::Write;
use std::path::{Path, PathBuf};

use firmware_core::nalgebra::Point2;

use crossvs_world::cars::CAR_KEYPOINTS;

/// An 8-bit RGB image, row-major, 3 bytes per pixel.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `width * height * 3` bytes.
    pub data: Vec<u8>,
}

/// Why an image could not be written.
#[derive(Debug, thiserror::Error)]
pub enum ImageWriteError {
    /// The file could not be created or written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The PNG encoder failed.
    #[error("cannot encode {path} as PNG: {source}")]
    Png {
        /// The file.
        path: PathBuf,
        /// The encoder's error.
        source: png::EncodingError,
    },
}

impl RgbImage {
    /// PNG bytes (default deflate level, adaptive row filters: a data set's size matters
    /// more than the few milliseconds this costs).
    pub fn encode_png<W: Write>(&self, out: W) -> Result<(), png::EncodingError> {
        let mut enc = png::Encoder::new(out, self.width, self.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Fast);
        enc.set_filter(png::FilterType::Paeth);
        enc.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
        let mut w = enc.write_header()?;
        w.write_image_data(&self.data)?;
        w.finish()
    }

    /// Writes the image as a PNG file.
    pub fn write_png(&self, path: &Path) -> Result<(), ImageWriteError> {
        let file = std::fs::File::create(path).map_err(|source| ImageWriteError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut buf = std::io::BufWriter::new(file);
        self.encode_png(&mut buf)
            .map_err(|source| ImageWriteError::Png {
                path: path.to_path_buf(),
                source,
            })?;
        buf.flush().map_err(|source| ImageWriteError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Sets a pixel if it is inside the image.
    pub fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u32) < self.width && (y as u32) < self.height {
            let i = ((y as u32 * self.width + x as u32) * 3) as usize;
            self.data[i..i + 3].copy_from_slice(&c);
        }
    }

    /// The image shrunk by an integer factor (box filter).
    pub fn downscale(&self, factor: u32) -> Self {
        let f = factor.max(1);
        let (w, h) = (self.width / f, self.height / f);
        let mut data = Vec::with_capacity((w * h * 3) as usize);
        for y in 0..h {
            for x in 0..w {
                for c in 0..3 {
                    let mut sum = 0u32;
                    for dy in 0..f {
                        for dx in 0..f {
                            let i = (((y * f + dy) * self.width + x * f + dx) * 3 + c) as usize;
                            sum += self.data[i] as u32;
                        }
                    }
                    data.push(((sum + f * f / 2) / (f * f)) as u8);
                }
            }
        }
        Self {
            width: w,
            height: h,
            data,
        }
    }
}

/// COCO visibility of a keypoint.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub enum Visibility {
    /// Behind the camera or outside the image (COCO `v = 0`).
    Outside,
    /// In the image but hidden, by the car itself or by clutter (COCO `v = 1`).
    Occluded,
    /// In the image and seen (COCO `v = 2`).
    Visible,
}

impl Visibility {
    /// The COCO code.
    pub fn coco(self) -> u8 {
        match self {
            Self::Outside => 0,
            Self::Occluded => 1,
            Self::Visible => 2,
        }
    }
}

/// One keypoint's label.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KeypointLabel {
    /// Its pixel (OpenCV convention), `None` behind the camera.
    pub pixel: Option<Point2<f64>>,
    /// Its depth along the optical axis, metres.
    pub depth_m: f64,
    /// Its visibility.
    pub visibility: Visibility,
}

/// An axis-aligned box in pixels: `x, y` the top-left edge (a pixel's edge, so half a pixel
/// before the first pixel's centre), `w, h` the size.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct PixelBox {
    /// Left edge, pixels.
    pub x: f64,
    /// Top edge, pixels.
    pub y: f64,
    /// Width, pixels.
    pub w: f64,
    /// Height, pixels.
    pub h: f64,
}

impl PixelBox {
    /// True when the point lies in the box (edges included).
    pub fn contains(&self, p: &Point2<f64>) -> bool {
        p.x >= self.x && p.y >= self.y && p.x <= self.x + self.w && p.y <= self.y + self.h
    }
}

/// One rendered view.
#[derive(Clone, Debug, PartialEq)]
pub struct Rendered {
    /// The image.
    pub image: RgbImage,
    /// The 14 keypoints, in `CAR_KEYPOINT_NAMES` order.
    pub keypoints: [KeypointLabel; CAR_KEYPOINTS],
    /// The box of the car's visible silhouette (every pixel with a sample on the car), grown
    /// to hold every visible keypoint; `None` when no part of the car is seen.
    pub bbox: Option<PixelBox>,
    /// Area of the visible silhouette (sample coverage), pixels.
    pub silhouette_area_px: f64,
    /// Per pixel, the fraction of its samples on the car (row-major).
    pub coverage: Vec<f32>,
}

/// Marker colours: visible keypoints green, occluded ones red; left keypoints with a
/// lighter ring.
pub fn draw_keypoints(img: &mut RgbImage, keypoints: &[KeypointLabel], bbox: Option<&PixelBox>) {
    if let Some(b) = bbox {
        let (x0, y0) = ((b.x + 0.5).round() as i64, (b.y + 0.5).round() as i64);
        let (x1, y1) = (
            (b.x + b.w - 0.5).round() as i64,
            (b.y + b.h - 0.5).round() as i64,
        );
        for x in x0..=x1 {
            img.put(x, y0, [255, 220, 0]);
            img.put(x, y1, [255, 220, 0]);
        }
        for y in y0..=y1 {
            img.put(x0, y, [255, 220, 0]);
            img.put(x1, y, [255, 220, 0]);
        }
    }
    for (i, k) in keypoints.iter().enumerate() {
        let Some(p) = k.pixel else { continue };
        let (fill, ring) = match k.visibility {
            Visibility::Outside => continue,
            Visibility::Visible => ([40u8, 230, 60], [0u8, 0, 0]),
            Visibility::Occluded => ([235, 40, 40], [0, 0, 0]),
        };
        let ring = if i % 2 == 0 { [255, 255, 255] } else { ring };
        let (cx, cy) = (p.x.round() as i64, p.y.round() as i64);
        for dy in -3i64..=3 {
            for dx in -3i64..=3 {
                let r2 = dx * dx + dy * dy;
                if r2 <= 2 {
                    img.put(cx + dx, cy + dy, fill);
                } else if r2 <= 8 {
                    img.put(cx + dx, cy + dy, ring);
                }
            }
        }
    }
}
