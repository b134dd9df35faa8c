//! The desired-keypoints file: the offline step that turns the desired image of the source
//! car into the keypoints the servo aims for (`crossvs-perception desired`).
//!
//! Format (JSON, one object):
//!
//! ```json
//! {
//!   "format": "crossvs.desired_keypoints.v1",
//!   "image": "desired.png",
//!   "image_width_px": 856,
//!   "image_height_px": 480,
//!   "model": "hourglass.onnx",
//!   "confidence_threshold": 0.3,
//!   "bbox": null,
//!   "crop_box": { "source": "tracking", "x_min_px": 250.1, "y_min_px": 180.0,
//!                 "x_max_px": 610.7, "y_max_px": 330.2 },
//!   "keypoints": [
//!     { "index": 0, "name": "L_F_WheelCenter", "u_px": 312.4, "v_px": 301.9,
//!       "confidence": 0.87, "detected": true, "flags": 1 }
//!   ]
//! }
//! ```
//!
//! `keypoints` holds one entry per model keypoint (14 for cars), in the category's order
//! (index 0 = keypoint 1 of the car table). `u_px`, `v_px`: full-image pixels, pixel
//! centres at integer coordinates (OpenCV's convention, the camera intrinsics' one).
//! `detected` is true when the keypoint is usable: the model found it inside the image with
//! confidence at or above `confidence_threshold`; the servo should ignore entries with
//! `detected: false` (their coordinates are kept for inspection). `flags` are the
//! `shm_schemas::keypoint_flags` bits. `bbox` is the detector's box
//! (`{x_min_px, y_min_px, x_max_px, y_max_px, score}`) or null when none was used.
//! `crop_box` is the box whose crop the keypoints come from and where it came from:
//! `detector`, `tracking` (without a detector: the box of a first pass's keypoints on the
//! letterboxed image, see `Perception::process_still`) or `full_frame` (the whole image).

use std::path::Path;

use serde::{Deserialize, Serialize};
use shm_schemas::keypoint_flags;

use crate::pipeline::{BoxSource, FrameResult};

/// The `format` value of this version of the file.
pub const DESIRED_FORMAT: &str = "crossvs.desired_keypoints.v1";

/// One keypoint of the desired view.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DesiredKeypoint {
    /// Position in the category's order (0-based).
    pub index: usize,
    /// Keypoint name.
    pub name: String,
    /// Column, pixels.
    pub u_px: f64,
    /// Row, pixels.
    pub v_px: f64,
    /// Heatmap peak, `[0, 1]`.
    pub confidence: f32,
    /// Usable: found inside the image at or above the threshold.
    pub detected: bool,
    /// `shm_schemas::keypoint_flags` bits.
    pub flags: u32,
}

/// The detector box of the desired view.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DesiredBox {
    /// Left edge, pixels.
    pub x_min_px: f32,
    /// Top edge, pixels.
    pub y_min_px: f32,
    /// Right edge, pixels.
    pub x_max_px: f32,
    /// Bottom edge, pixels.
    pub y_max_px: f32,
    /// Detector score.
    pub score: f32,
}

/// The box whose crop gave the keypoints.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DesiredCropBox {
    /// `detector`, `tracking` or `full_frame`.
    pub source: String,
    /// Left edge, pixels.
    pub x_min_px: f64,
    /// Top edge, pixels.
    pub y_min_px: f64,
    /// Right edge, pixels.
    pub x_max_px: f64,
    /// Bottom edge, pixels.
    pub y_max_px: f64,
}

/// The whole file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DesiredKeypoints {
    /// Always [`DESIRED_FORMAT`].
    pub format: String,
    /// The image the keypoints came from.
    pub image: String,
    /// Image width, pixels.
    pub image_width_px: u32,
    /// Image height, pixels.
    pub image_height_px: u32,
    /// The keypoint model used.
    pub model: String,
    /// The confidence threshold applied.
    pub confidence_threshold: f32,
    /// The detector box, if a detector was used and found a car.
    pub bbox: Option<DesiredBox>,
    /// The box of the crop the keypoints come from (absent in files of older versions).
    #[serde(default)]
    pub crop_box: Option<DesiredCropBox>,
    /// One entry per keypoint, in order.
    pub keypoints: Vec<DesiredKeypoint>,
}

/// Why the file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum DesiredError {
    /// File I/O failed.
    #[error("{path:?}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The JSON is malformed or not this format.
    #[error("{path:?} is not a desired-keypoints file: {problem}")]
    Format {
        /// The file.
        path: std::path::PathBuf,
        /// What is wrong.
        problem: String,
    },
}

impl DesiredKeypoints {
    /// Builds the file's content from a processed frame.
    pub fn from_result(
        result: &FrameResult,
        names: &[String],
        image: &str,
        model: &str,
        confidence_threshold: f32,
    ) -> Self {
        let frame = &result.frame;
        let keypoints = frame
            .keypoints()
            .iter()
            .enumerate()
            .map(|(i, k)| DesiredKeypoint {
                index: i,
                name: names.get(i).cloned().unwrap_or_else(|| format!("kp{i}")),
                u_px: k.u_px,
                v_px: k.v_px,
                confidence: k.confidence,
                detected: k.is_usable(),
                flags: k.flags & (keypoint_flags::DETECTED | keypoint_flags::LOW_CONFIDENCE),
            })
            .collect();
        let bbox = (frame.bbox.valid != 0).then_some(DesiredBox {
            x_min_px: frame.bbox.x_min_px,
            y_min_px: frame.bbox.y_min_px,
            x_max_px: frame.bbox.x_max_px,
            y_max_px: frame.bbox.y_max_px,
            score: frame.bbox.score,
        });
        let source = match result.box_source {
            BoxSource::Detector => "detector",
            BoxSource::Tracking => "tracking",
            BoxSource::FullFrame => "full_frame",
        };
        let crop_box = Some(DesiredCropBox {
            source: source.to_string(),
            x_min_px: result.bbox.x_min,
            y_min_px: result.bbox.y_min,
            x_max_px: result.bbox.x_max,
            y_max_px: result.bbox.y_max,
        });
        Self {
            format: DESIRED_FORMAT.to_string(),
            image: image.to_string(),
            image_width_px: frame.image_width_px,
            image_height_px: frame.image_height_px,
            model: model.to_string(),
            confidence_threshold,
            bbox,
            crop_box,
            keypoints,
        }
    }

    /// Writes the file (pretty-printed JSON).
    pub fn save(&self, path: &Path) -> Result<(), DesiredError> {
        let text = serde_json::to_string_pretty(self).map_err(|e| DesiredError::Format {
            path: path.to_path_buf(),
            problem: e.to_string(),
        })?;
        std::fs::write(path, text + "\n").map_err(|source| DesiredError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Reads and checks a file.
    pub fn load(path: &Path) -> Result<Self, DesiredError> {
        let text = std::fs::read_to_string(path).map_err(|source| DesiredError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let fmt = |problem: String| DesiredError::Format {
            path: path.to_path_buf(),
            problem,
        };
        let d: Self = serde_json::from_str(&text).map_err(|e| fmt(e.to_string()))?;
        if d.format != DESIRED_FORMAT {
            return Err(fmt(format!(
                "format {:?}, expected {DESIRED_FORMAT:?}",
                d.format
            )));
        }
        for (i, k) in d.keypoints.iter().enumerate() {
            if k.index != i {
                return Err(fmt(format!("entry {i} has index {}", k.index)));
            }
            if k.detected && !(k.u_px.is_finite() && k.v_px.is_finite()) {
                return Err(fmt(format!("keypoint {i} is detected but not finite")));
            }
        }
        Ok(d)
    }
}
