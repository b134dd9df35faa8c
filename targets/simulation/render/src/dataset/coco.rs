//! The COCO keypoints annotation file of one split, and the manifest's camera block.

use firmware_core::camera::CameraIntrinsics;
use firmware_core::category::CAR_KEYPOINT_NAMES;
use serde::{Deserialize, Serialize};

/// `annotations.json`: images, one annotation (the car) per image, one category.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoFile {
    /// The images.
    pub images: Vec<CocoImage>,
    /// One per image.
    pub annotations: Vec<CocoAnnotation>,
    /// The `car` category.
    pub categories: Vec<CocoCategory>,
}

/// One image.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoImage {
    /// 1-based id (image `k` of the split has id `k + 1`).
    pub id: u64,
    /// Relative to the split folder: `images/000000.png`.
    pub file_name: String,
    /// Pixels.
    pub width: u32,
    /// Pixels.
    pub height: u32,
    /// The seed the image was rendered from.
    pub seed: u64,
}

/// The car in one image.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoAnnotation {
    /// 1-based id (equal to the image's).
    pub id: u64,
    /// The image's id.
    pub image_id: u64,
    /// Always 1 (`car`).
    pub category_id: u32,
    /// `[x, y, w, h]`: top-left edge of the silhouette's box and its size, pixels.
    pub bbox: [f64; 4],
    /// Silhouette area, pixels.
    pub area: f64,
    /// Always 0.
    pub iscrowd: u8,
    /// 14 triples `u, v, visibility` (`0, 0, 0` outside the image), pixel centres at
    /// integers.
    pub keypoints: Vec<serde_json::Number>,
    /// Keypoints with visibility 1 or 2.
    pub num_keypoints: u32,
    /// The car's name.
    pub car: String,
    /// Camera distance from the car's keypoint centroid, metres.
    pub distance_m: f64,
    /// Camera azimuth about the car (0 = front, 90 = left side), degrees.
    pub azimuth_deg: f64,
    /// Camera elevation above the centroid, degrees.
    pub elevation_deg: f64,
    /// Camera roll, degrees.
    pub roll_deg: f64,
    /// Camera pitch offset (positive up), degrees.
    pub pitch_deg: f64,
    /// Camera yaw offset (positive right), degrees.
    pub yaw_deg: f64,
    /// Paint colour, HSV (hue degrees, saturation, value).
    pub paint_hsv: [f32; 3],
    /// Clutter boxes in the scene.
    pub clutter_boxes: usize,
}

/// The category.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoCategory {
    /// 1.
    pub id: u32,
    /// `car`.
    pub name: String,
    /// `vehicle`.
    pub supercategory: String,
    /// The 14 keypoint names, in `CAR_KEYPOINT_NAMES` order.
    pub keypoints: Vec<String>,
    /// Empty.
    pub skeleton: Vec<[u32; 2]>,
}

/// The car category.
pub fn car_category() -> CocoCategory {
    CocoCategory {
        id: 1,
        name: "car".to_string(),
        supercategory: "vehicle".to_string(),
        keypoints: CAR_KEYPOINT_NAMES.iter().map(|s| s.to_string()).collect(),
        skeleton: Vec::new(),
    }
}

/// A coordinate rounded to a thousandth of a pixel, as a JSON number.
pub fn number(v: f64) -> serde_json::Number {
    let r = (v * 1000.0).round() / 1000.0;
    serde_json::Number::from_f64(if r == 0.0 { 0.0 } else { r })
        .unwrap_or_else(|| serde_json::Number::from(0u8))
}

/// The manifest's camera block.
pub fn camera_json(c: &CameraIntrinsics) -> serde_json::Value {
    let d = c.distortion;
    serde_json::json!({
        "width": c.width_px,
        "height": c.height_px,
        "fx": c.fx,
        "fy": c.fy,
        "cx": c.cx,
        "cy": c.cy,
        "dist": [d.k1, d.k2, d.p1, d.p2, d.k3],
        "model": "plumb_bob",
    })
}
