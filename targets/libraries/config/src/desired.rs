//! The desired-keypoints file (`crossvs-perception desired` writes it, `desired.keypoints`
//! of a servo config reads it): the keypoints of the source car in the desired image.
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

//!
//! Readers accept older and hand-written files: `format`, `image`, `model`,
//! `confidence_threshold`, `bbox`, `crop_box`, a keypoint's `index` (default its position),
//! `name` and `flags` may be left out.

use std::path::Path;

use serde::{Deserialize, Serialize};
use shm_schemas::{Keypoint, KeypointFrame, MAX_KEYPOINTS, SCHEMA_VERSION};

use crate::error::ConfigError;

/// The `format` value of this version of the file.
pub const DESIRED_FORMAT: &str = "crossvs.desired_keypoints.v1";

/// The field errors name (the servo config's key that points at the file).
const FIELD: &str = "desired.keypoints";

/// One keypoint of the desired view.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DesiredKeypoint {
    /// Position in the category's order, 0-based (default: its position in the list).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub index: Option<usize>,
    /// Keypoint name (informational; the order is the category's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Column, pixels.
    pub u_px: f64,
    /// Row, pixels.
    pub v_px: f64,
    /// Heatmap peak, `[0, 1]`.
    pub confidence: f32,
    /// Usable: found inside the image at or above the threshold (decides, not `flags`).
    pub detected: bool,
    /// `shm_schemas::keypoint_flags` bits (informational).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub flags: Option<u32>,
}

/// The detector box of the desired view.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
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
#[serde(deny_unknown_fields)]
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
#[serde(deny_unknown_fields)]
pub struct DesiredKeypoints {
    /// [`DESIRED_FORMAT`] (checked when present).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub format: Option<String>,
    /// The image the keypoints came from (informational).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image: Option<String>,
    /// Image width, pixels.
    pub image_width_px: u32,
    /// Image height, pixels.
    pub image_height_px: u32,
    /// The keypoint model used (informational).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<String>,
    /// The confidence threshold applied (informational).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub confidence_threshold: Option<f32>,
    /// The detector box, if a detector was used and found a car (informational).
    #[serde(default)]
    pub bbox: Option<DesiredBox>,
    /// The box of the crop the keypoints come from (informational; absent in older files).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub crop_box: Option<DesiredCropBox>,
    /// Up to 16 keypoints (14 for cars), in the category's order.
    pub keypoints: Vec<DesiredKeypoint>,
}

impl DesiredKeypoints {
    /// Parses and checks a file's text ([`DesiredKeypoints::to_frame`]); `origin` names it.
    pub fn from_json_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let d: Self = serde_json::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        d.to_frame()?;
        Ok(d)
    }

    /// Reads and checks a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_json_str(&text, &path.display().to_string())
    }

    /// Writes the file (pretty-printed JSON).
    pub fn save(&self, path: &Path) -> Result<(), ConfigError> {
        let text = serde_json::to_string_pretty(self).map_err(|e| ConfigError::Parse {
            origin: path.display().to_string(),
            message: e.to_string(),
        })?;
        std::fs::write(path, text + "\n").map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// The keypoints as a frame (times 0): the format, the count, each index (in range, no
    /// repeats) and each detected keypoint's coordinates checked.
    pub fn to_frame(&self) -> Result<KeypointFrame, ConfigError> {
        if let Some(f) = &self.format {
            if f != DESIRED_FORMAT {
                return Err(ConfigError::field(
                    FIELD,
                    format!("format `{f}`, expected `{DESIRED_FORMAT}`"),
                ));
            }
        }
        let n = self.keypoints.len();
        if n > MAX_KEYPOINTS {
            return Err(ConfigError::field(
                FIELD,
                format!("{n} keypoints, at most {MAX_KEYPOINTS}"),
            ));
        }
        // A number too large for its f32 reads as infinity and would be written back as
        // `null`, a file that no longer loads: every float must be finite, the
        // confidences in [0, 1].
        let unit = |v: f32| (0.0..=1.0).contains(&v);
        if let Some(t) = self.confidence_threshold.filter(|t| !unit(*t)) {
            return Err(ConfigError::field(
                FIELD,
                format!("confidence_threshold {t} is not in [0, 1]"),
            ));
        }
        if let Some(b) = &self.bbox {
            let v = [b.x_min_px, b.y_min_px, b.x_max_px, b.y_max_px, b.score];
            if !v.iter().all(|x| x.is_finite()) {
                return Err(ConfigError::field(FIELD, "bbox is not finite"));
            }
        }
        if let Some(b) = &self.crop_box {
            let v = [b.x_min_px, b.y_min_px, b.x_max_px, b.y_max_px];
            if !v.iter().all(|x| x.is_finite()) {
                return Err(ConfigError::field(FIELD, "crop_box is not finite"));
            }
        }
        let mut frame = KeypointFrame {
            schema_version: SCHEMA_VERSION,
            image_width_px: self.image_width_px,
            image_height_px: self.image_height_px,
            keypoint_count: n as u32,
            ..KeypointFrame::default()
        };
        let mut seen = [false; MAX_KEYPOINTS];
        for (i, k) in self.keypoints.iter().enumerate() {
            let index = k.index.unwrap_or(i);
            if index >= n || seen[index] {
                return Err(ConfigError::field(
                    FIELD,
                    format!("keypoint index {index} is out of range or repeated"),
                ));
            }
            seen[index] = true;
            if !unit(k.confidence) {
                return Err(ConfigError::field(
                    FIELD,
                    format!(
                        "keypoint {index}: confidence {} is not in [0, 1]",
                        k.confidence
                    ),
                ));
            }
            if k.detected {
                if !(k.u_px.is_finite() && k.v_px.is_finite()) {
                    return Err(ConfigError::field(
                        FIELD,
                        format!("keypoint {index} is detected but not finite"),
                    ));
                }
                frame.keypoints[index] = Keypoint::detected(k.u_px, k.v_px, k.confidence);
            }
        }
        Ok(frame)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A file as `crossvs-perception desired` writes it (every optional field present).
    const WRITTEN: &str = r#"{
      "format": "crossvs.desired_keypoints.v1", "image": "desired.png",
      "image_width_px": 856, "image_height_px": 480, "model": "hourglass.onnx",
      "confidence_threshold": 0.3,
      "bbox": {"x_min_px": 1.0, "y_min_px": 2.0, "x_max_px": 30.0, "y_max_px": 40.0, "score": 0.9},
      "crop_box": {"source": "tracking", "x_min_px": 250.1, "y_min_px": 180.0,
                   "x_max_px": 610.7, "y_max_px": 330.2},
      "keypoints": [
        {"index": 1, "name": "R_F_WheelCenter", "u_px": 5.0, "v_px": 6.0,
         "confidence": 0.8, "detected": true, "flags": 1},
        {"index": 0, "name": "L_F_WheelCenter", "u_px": 312.4, "v_px": 301.9,
         "confidence": 0.87, "detected": false, "flags": 0}
      ]
    }"#;

    #[test]
    fn the_perception_format_and_a_hand_written_file_read_alike() {
        let d = DesiredKeypoints::from_json_str(WRITTEN, "w").unwrap();
        assert_eq!(d.crop_box.as_ref().unwrap().source, "tracking");
        assert_eq!(d.bbox.as_ref().unwrap().score, 0.9);
        let f = d.to_frame().unwrap();
        // Placed by `index`, not by position; undetected ones stay empty.
        assert!(f.keypoints[1].is_usable());
        assert_eq!((f.keypoints[1].u_px, f.keypoints[1].v_px), (5.0, 6.0));
        assert!(!f.keypoints[0].is_usable());
        assert_eq!((f.image_width_px, f.keypoint_count), (856, 2));
        // Written back, it reads the same.
        let again =
            DesiredKeypoints::from_json_str(&serde_json::to_string(&d).unwrap(), "again").unwrap();
        assert_eq!(again, d);
        // The minimal hand-written form: positions give the order.
        let minimal = r#"{"image_width_px": 640, "image_height_px": 368, "keypoints": [
            {"u_px": 1.0, "v_px": 2.0, "confidence": 1.0, "detected": true}]}"#;
        let m = DesiredKeypoints::from_json_str(minimal, "m").unwrap();
        assert!(m.to_frame().unwrap().keypoints[0].is_usable());
    }

    #[test]
    fn bad_files_are_refused_naming_the_field() {
        let field = |text: &str| {
            DesiredKeypoints::from_json_str(text, "t")
                .unwrap_err()
                .field_name()
                .map(str::to_string)
        };
        let repeated = WRITTEN.replace("\"index\": 0", "\"index\": 1");
        assert_eq!(field(&repeated).as_deref(), Some(FIELD));
        let out_of_range = WRITTEN.replace("\"index\": 0", "\"index\": 2");
        assert_eq!(field(&out_of_range).as_deref(), Some(FIELD));
        let other_format = WRITTEN.replace("keypoints.v1", "keypoints.v9");
        assert_eq!(field(&other_format).as_deref(), Some(FIELD));
        // Unknown keys are the parser's, which names them.
        let unknown = WRITTEN.replace("\"model\"", "\"modle\"");
        let e = DesiredKeypoints::from_json_str(&unknown, "t").unwrap_err();
        assert!(e.to_string().contains("modle"), "{e}");
        // Out-of-range and overflowing numbers.
        for (from, to) in [
            ("\"confidence\": 0.8", "\"confidence\": 1.5"),
            ("\"confidence\": 0.87", "\"confidence\": -0.1"),
            (
                "\"confidence_threshold\": 0.3",
                "\"confidence_threshold\": 2.0",
            ),
            ("\"score\": 0.9", "\"score\": 1e39"),
        ] {
            assert!(WRITTEN.contains(from), "{from}");
            let bad = WRITTEN.replace(from, to);
            assert_eq!(field(&bad).as_deref(), Some(FIELD), "{to}");
        }
    }

    /// Fuzzing regression (target `desired_keypoints_json`, the input kept in
    /// `tests/fuzz_regressions/`): a confidence of 1.3e39 read as an f32 is infinity, which
    /// the file was accepted with and written back as `null`, a file that no longer loads.
    #[test]
    fn a_confidence_too_large_for_an_f32_is_refused() {
        let input = include_str!("../tests/fuzz_regressions/desired_keypoints_json-f32-overflow");
        assert!(input.contains("1333333333333333333333333333333333333333.0"));
        let e = DesiredKeypoints::from_json_str(input, "t").unwrap_err();
        assert_eq!(e.field_name(), Some(FIELD));
        assert!(
            e.to_string().contains("confidence inf is not in [0, 1]"),
            "{e}"
        );
        // Every file that loads is written as one that loads again, the same.
        let good = DesiredKeypoints::from_json_str(WRITTEN, "t").unwrap();
        let text = serde_json::to_string_pretty(&good).unwrap();
        assert_eq!(DesiredKeypoints::from_json_str(&text, "t").unwrap(), good);
    }
}
