//! Builders of the Foxglove messages crossvs writes, as JSON values that validate against
//! [`crate::schemas`]. Non-finite numbers never reach a message (JSON has none): a point
//! or pose with one is left out.

use serde_json::{json, Value};
use shm_schemas::KeypointFrame;

/// An RGBA colour, each channel in 0..=1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Color {
    /// Red.
    pub r: f64,
    /// Green.
    pub g: f64,
    /// Blue.
    pub b: f64,
    /// Opacity.
    pub a: f64,
}

impl Color {
    /// An opaque colour.
    pub const fn rgb(r: f64, g: f64, b: f64) -> Self {
        Self { r, g, b, a: 1.0 }
    }

    fn json(&self) -> Value {
        json!({"r": self.r, "g": self.g, "b": self.b, "a": self.a})
    }
}

/// Usable keypoints.
pub const USABLE: Color = Color::rgb(0.1, 0.9, 0.2);
/// Keypoints flagged low confidence (reported, not used).
pub const LOW_CONFIDENCE: Color = Color::rgb(1.0, 0.6, 0.0);
/// The detection box.
pub const BOX: Color = Color::rgb(0.2, 0.6, 1.0);
const CLEAR: Color = Color {
    r: 0.0,
    g: 0.0,
    b: 0.0,
    a: 0.0,
};

/// `PointsAnnotation.type` POINTS.
const POINTS: u32 = 1;
/// `PointsAnnotation.type` LINE_LOOP.
const LINE_LOOP: u32 = 2;
/// `LinePrimitive.type` LINE_STRIP.
const LINE_STRIP: u32 = 0;

/// A monotonic time in nanoseconds as a Foxglove `Timestamp` (`sec` is a u32: it saturates
/// after 136 years of uptime).
pub fn timestamp(ns: u64) -> Value {
    let sec = (ns / 1_000_000_000).min(u64::from(u32::MAX));
    json!({"sec": sec, "nsec": ns % 1_000_000_000})
}

/// A `foxglove.CompressedImage` of `data` (`format` `jpeg` or `png`) captured at
/// `capture_ns` in `frame_id` (the camera's optical frame).
pub fn compressed_image(capture_ns: u64, frame_id: &str, format: &str, data: &[u8]) -> Value {
    json!({
        "timestamp": timestamp(capture_ns),
        "frame_id": frame_id,
        "data": base64(data),
        "format": format,
    })
}

fn points_annotation(ns: u64, kind: u32, points: Vec<Value>, color: Color, size: f64) -> Value {
    json!({
        "timestamp": timestamp(ns),
        "type": kind,
        "points": points,
        "outline_color": color.json(),
        "outline_colors": [],
        "fill_color": if kind == POINTS { color.json() } else { CLEAR.json() },
        "thickness": size,
    })
}

/// A `foxglove.ImageAnnotations` of a keypoint frame, stamped with its capture time (the
/// image's time stamp, so Foxglove draws them on that image): the usable keypoints, the
/// low-confidence ones in another colour, and the detection box when it is valid.
pub fn keypoint_annotations(frame: &KeypointFrame) -> Value {
    let ns = frame.capture_time_ns;
    let (mut usable, mut low) = (Vec::new(), Vec::new());
    for k in frame.keypoints() {
        if !(k.u_px.is_finite() && k.v_px.is_finite()) {
            continue;
        }
        let p = json!({"x": k.u_px, "y": k.v_px});
        if k.is_usable() {
            usable.push(p);
        } else if k.flags & shm_schemas::keypoint_flags::DETECTED != 0 {
            low.push(p);
        }
    }
    let mut annotations = vec![
        points_annotation(ns, POINTS, usable, USABLE, 6.0),
        points_annotation(ns, POINTS, low, LOW_CONFIDENCE, 4.0),
    ];
    let b = &frame.bbox;
    let corners = [b.x_min_px, b.y_min_px, b.x_max_px, b.y_max_px];
    if b.valid != 0 && corners.iter().all(|c| c.is_finite()) {
        let corner = |x: f32, y: f32| json!({"x": f64::from(x), "y": f64::from(y)});
        let loop_points = vec![
            corner(b.x_min_px, b.y_min_px),
            corner(b.x_max_px, b.y_min_px),
            corner(b.x_max_px, b.y_max_px),
            corner(b.x_min_px, b.y_max_px),
        ];
        annotations.push(points_annotation(ns, LINE_LOOP, loop_points, BOX, 2.0));
    }
    json!({"circles": [], "points": annotations, "texts": []})
}

fn vector3(v: &[f64; 3]) -> Value {
    json!({"x": v[0], "y": v[1], "z": v[2]})
}

/// A `FrameTransform` (for [`frame_transforms`]): `child` at `translation` with rotation
/// `rotation_wxyz` in `parent`; `None` when a number is not finite.
pub fn frame_transform(
    ns: u64,
    parent: &str,
    child: &str,
    translation: &[f64; 3],
    rotation_wxyz: &[f64; 4],
) -> Option<Value> {
    if !translation
        .iter()
        .chain(rotation_wxyz)
        .all(|v| v.is_finite())
    {
        return None;
    }
    let [w, x, y, z] = *rotation_wxyz;
    Some(json!({
        "timestamp": timestamp(ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": vector3(translation),
        "rotation": {"x": x, "y": y, "z": z, "w": w},
    }))
}

/// A `foxglove.FrameTransforms` of transforms from [`frame_transform`].
pub fn frame_transforms(transforms: Vec<Value>) -> Value {
    json!({ "transforms": transforms })
}

fn identity_pose() -> Value {
    json!({"position": {"x": 0.0, "y": 0.0, "z": 0.0},
           "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}})
}

fn entity(ns: u64, frame_id: &str, id: &str, spheres: Vec<Value>, lines: Vec<Value>) -> Value {
    json!({
        "timestamp": timestamp(ns),
        "frame_id": frame_id,
        "id": id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": false,
        "metadata": [],
        "arrows": [],
        "cubes": [],
        "spheres": spheres,
        "cylinders": [],
        "lines": lines,
        "triangles": [],
        "texts": [],
        "models": [],
    })
}

/// A `SceneEntity` (for [`scene_update`]) of spheres of `diameter` metres at `centres`
/// (non-finite ones left out); it replaces the scene's earlier entity of the same `id`.
pub fn spheres_entity(
    ns: u64,
    frame_id: &str,
    id: &str,
    centres: &[[f64; 3]],
    diameter: f64,
    color: Color,
) -> Value {
    let spheres = centres
        .iter()
        .filter(|c| c.iter().all(|v| v.is_finite()))
        .map(|c| {
            json!({
                "pose": {"position": vector3(c),
                         "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
                "size": vector3(&[diameter; 3]),
                "color": color.json(),
            })
        })
        .collect();
    entity(ns, frame_id, id, spheres, Vec::new())
}

/// A `SceneEntity` (for [`scene_update`]) of one line strip through `points` (non-finite
/// ones left out), `thickness` pixels wide on screen.
pub fn line_strip_entity(
    ns: u64,
    frame_id: &str,
    id: &str,
    points: &[[f64; 3]],
    thickness: f64,
    color: Color,
) -> Value {
    let points: Vec<Value> = points
        .iter()
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .map(vector3)
        .collect();
    let line = json!({
        "type": LINE_STRIP,
        "pose": identity_pose(),
        "thickness": thickness,
        "scale_invariant": true,
        "points": points,
        "color": color.json(),
        "colors": [],
        "indices": [],
    });
    entity(ns, frame_id, id, Vec::new(), vec![line])
}

/// A `foxglove.SceneUpdate` of entities from [`spheres_entity`] and [`line_strip_entity`].
pub fn scene_update(entities: Vec<Value>) -> Value {
    json!({"deletions": [], "entities": entities})
}

/// Standard base64 with padding (RFC 4648, section 4): Foxglove's JSON encoding of bytes.
pub fn base64(data: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut out = String::with_capacity(data.len().div_ceil(3) * 4);
    for chunk in data.chunks(3) {
        let b = [
            chunk[0],
            chunk.get(1).copied().unwrap_or(0),
            chunk.get(2).copied().unwrap_or(0),
        ];
        let n = (u32::from(b[0]) << 16) | (u32::from(b[1]) << 8) | u32::from(b[2]);
        let sextet = |i: u32| char::from(ALPHABET[((n >> (18 - 6 * i)) & 63) as usize]);
        out.push(sextet(0));
        out.push(sextet(1));
        out.push(if chunk.len() > 1 { sextet(2) } else { '=' });
        out.push(if chunk.len() > 2 { sextet(3) } else { '=' });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_schemas::{BoundingBox, Keypoint};

    #[test]
    fn base64_matches_the_rfc_4648_test_vectors() {
        for (plain, encoded) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(plain.as_bytes()), encoded, "{plain:?}");
        }
        assert_eq!(base64(&[0xff, 0xfe, 0xfd]), "//79");
    }

    #[test]
    fn timestamps_split_seconds_and_nanoseconds() {
        assert_eq!(
            timestamp(12_345_678_901),
            json!({"sec": 12, "nsec": 345_678_901})
        );
        assert_eq!(timestamp(u64::MAX)["sec"], json!(u32::MAX));
    }

    #[test]
    fn annotations_keep_usable_and_low_confidence_keypoints_apart_and_drop_non_finite_ones() {
        let mut f = KeypointFrame {
            capture_time_ns: 3_000_000_007,
            keypoint_count: 4,
            bbox: BoundingBox {
                x_min_px: 10.0,
                y_min_px: 20.0,
                x_max_px: 110.0,
                y_max_px: 90.0,
                score: 0.9,
                valid: 1,
            },
            ..KeypointFrame::default()
        };
        f.keypoints[0] = Keypoint::detected(1.5, 2.5, 0.9);
        f.keypoints[1] = Keypoint::detected(f64::NAN, 2.0, 0.9);
        f.keypoints[2] = Keypoint {
            flags: shm_schemas::keypoint_flags::DETECTED
                | shm_schemas::keypoint_flags::LOW_CONFIDENCE,
            ..Keypoint::detected(7.0, 8.0, 0.1)
        };
        // Beyond keypoint_count: not part of the frame.
        f.keypoints[5] = Keypoint::detected(9.0, 9.0, 0.9);
        let a = keypoint_annotations(&f);
        let points = a["points"].as_array().unwrap();
        assert_eq!(points.len(), 3);
        assert_eq!(points[0]["points"], json!([{"x": 1.5, "y": 2.5}]));
        assert_eq!(points[1]["points"], json!([{"x": 7.0, "y": 8.0}]));
        assert_eq!(points[2]["type"], json!(LINE_LOOP));
        assert_eq!(points[2]["points"][2], json!({"x": 110.0, "y": 90.0}));
        assert_eq!(points[0]["timestamp"], json!({"sec": 3, "nsec": 7}));
    }

    #[test]
    fn a_transform_with_a_non_finite_number_is_left_out() {
        let t = frame_transform(
            5,
            "world",
            "camera",
            &[1.0, 2.0, 3.0],
            &[1.0, 0.0, 0.0, 0.0],
        );
        assert_eq!(
            t.unwrap()["rotation"],
            json!({"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0})
        );
        assert!(
            frame_transform(5, "w", "c", &[f64::NAN, 0.0, 0.0], &[1.0, 0.0, 0.0, 0.0]).is_none()
        );
    }

    #[test]
    fn every_schema_is_json_with_its_name_as_title() {
        for s in crate::schemas::ALL {
            let v: Value =
                serde_json::from_str(s.json).unwrap_or_else(|e| panic!("{}: {e}", s.name));
            assert_eq!(v["title"], json!(s.name));
            assert_eq!(v["type"], json!("object"));
        }
    }
}
