//! The desired-keypoints file: the offline step that turns the desired image of the source
//! car into the keypoints the servo aims for (`crossvs-perception desired`). The format is
//! `crossvs_config::desired` (one definition, read by the servo's config too); this module
//! fills it from a processed frame.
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
//!   "confidence_threshold": 0.2,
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

use shm_schemas::keypoint_flags;

pub use crossvs_config::desired::{
    DesiredBox, DesiredCropBox, DesiredKeypoint, DesiredKeypoints, DESIRED_FORMAT,
};

use crate::pipeline::{BoxSource, FrameResult};

/// Builds the file's content from a processed frame.
pub fn from_result(
    result: &FrameResult,
    names: &[String],
    image: &str,
    model: &str,
    confidence_threshold: f32,
) -> DesiredKeypoints {
    let frame = &result.frame;
    let keypoints = frame
        .keypoints()
        .iter()
        .enumerate()
        .map(|(i, k)| DesiredKeypoint {
            index: Some(i),
            name: Some(names.get(i).cloned().unwrap_or_else(|| format!("kp{i}"))),
            u_px: k.u_px,
            v_px: k.v_px,
            confidence: k.confidence,
            detected: k.is_usable(),
            flags: Some(k.flags & (keypoint_flags::DETECTED | keypoint_flags::LOW_CONFIDENCE)),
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
    DesiredKeypoints {
        format: Some(DESIRED_FORMAT.to_string()),
        image: Some(image.to_string()),
        image_width_px: frame.image_width_px,
        image_height_px: frame.image_height_px,
        model: Some(model.to_string()),
        confidence_threshold: Some(confidence_threshold),
        bbox,
        crop_box,
        keypoints,
    }
}
