//! The Foxglove channels of the flight log: what the servo saw and estimated, in
//! Foxglove's well-known schemas (JSON, see `crossvs_foxglove`), so a flight opens in
//! Foxglove as images' keypoints, moving frames and a 3D scene. Encoded on the writer
//! thread from the tick record (and the map, when the loop gave it); replay never reads
//! these channels.
//!
//! - [`KEYPOINTS_TOPIC`] (`foxglove.ImageAnnotations`): the keypoints of each new frame the
//!   servo used, stamped with the frame's capture time, like the image of the same frame
//!   in the perception's frame log (`crossvs-perception run --log-frames`).
//! - [`TF_TOPIC`] (`foxglove.FrameTransforms`), every tick: [`CAMERA_FRAME`] (the
//!   estimated camera pose) and [`DESIRED_FRAME`] (the induced desired camera pose) in
//!   [`WORLD_FRAME`] (the reconstruction's frame) when the core has them, [`BODY_FRAME`]
//!   (the vehicle's odometry pose) when the vehicle reports a valid pose.
//! - [`SCENE_TOPIC`] (`foxglove.SceneUpdate`), at most every [`SCENE_PERIOD_NS`] when it
//!   changed: the reconstructed car (the map points) and the estimated camera path.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use crossvs_foxglove::messages::{self, Color};
use crossvs_foxglove::schemas::{self, Schema};
use crossvs_foxglove::{MESSAGE_ENCODING, SCHEMA_ENCODING};
use firmware_core::category::KeypointSet;
use shm_schemas::vehicle_flags;

use crossvs_tick_record::TickRecord;

/// Topic of the keypoints as image annotations.
pub const KEYPOINTS_TOPIC: &str = "crossvs/servo/keypoints";
/// Topic of the frame transforms.
pub const TF_TOPIC: &str = "crossvs/tf";
/// Topic of the 3D scene.
pub const SCENE_TOPIC: &str = "crossvs/scene";
/// The reconstruction's frame, parent of the others.
pub const WORLD_FRAME: &str = "world";
/// The estimated camera (optical frame: x right, y down, z forward, as the image).
pub const CAMERA_FRAME: &str = "camera";
/// The desired camera pose the core induced.
pub const DESIRED_FRAME: &str = "camera_desired";
/// The vehicle's body as its odometry reports it.
pub const BODY_FRAME: &str = "body";
/// Shortest time between two scene updates (log time).
pub const SCENE_PERIOD_NS: u64 = 500_000_000;
/// The camera path gets a point when the camera moved at least this far (metres).
pub const PATH_STEP_M: f64 = 0.02;
/// Longest camera path kept; past it, every other point is dropped. Each scene update
/// holds the whole path (so Foxglove shows it after a seek), about 60 bytes a point: at
/// most about 120 KB an update.
pub const MAX_PATH_POINTS: usize = 2_000;
/// Diameter of a map point's sphere, metres.
const MAP_POINT_DIAMETER_M: f64 = 0.08;
const MAP_COLOR: Color = Color::rgb(0.9, 0.2, 0.2);
const PATH_COLOR: Color = Color::rgb(0.2, 0.5, 1.0);

/// The channels' ids and what the writer remembers between ticks.
pub(super) struct FoxgloveChannels {
    keypoints: u16,
    tf: u16,
    scene: u16,
    last_frame: Option<(u64, u64)>,
    last_scene_ns: Option<u64>,
    scene_changed: bool,
    map: [Option<[f64; 3]>; shm_schemas::MAX_KEYPOINTS],
    path: Vec<[f64; 3]>,
}

/// One Foxglove message to write: channel, log time, JSON text.
pub(super) struct Message {
    pub channel: u16,
    pub log_time: u64,
    pub json: String,
}

impl FoxgloveChannels {
    /// Adds the schemas and channels to the log.
    pub(super) fn add<W: Write + Seek>(
        writer: &mut mcap::Writer<W>,
    ) -> Result<Self, mcap::McapError> {
        let mut channel = |schema: Schema, topic: &str| -> Result<u16, mcap::McapError> {
            let id = writer.add_schema(schema.name, SCHEMA_ENCODING, schema.json.as_bytes())?;
            writer.add_channel(id, topic, MESSAGE_ENCODING, &BTreeMap::new())
        };
        Ok(Self {
            keypoints: channel(schemas::IMAGE_ANNOTATIONS, KEYPOINTS_TOPIC)?,
            tf: channel(schemas::FRAME_TRANSFORMS, TF_TOPIC)?,
            scene: channel(schemas::SCENE_UPDATE, SCENE_TOPIC)?,
            last_frame: None,
            last_scene_ns: None,
            scene_changed: false,
            map: [None; shm_schemas::MAX_KEYPOINTS],
            path: Vec::new(),
        })
    }

    /// The messages of one tick (`map`: the core's map points, when the loop gave them).
    pub(super) fn messages(&mut self, r: &TickRecord, map: Option<&KeypointSet>) -> Vec<Message> {
        let now = r.now_ns;
        let mut out = Vec::new();
        let frame_id = (r.frame.sequence, r.frame.capture_time_ns);
        if r.has_frame == 1 && self.last_frame != Some(frame_id) {
            self.last_frame = Some(frame_id);
            out.push(Message {
                channel: self.keypoints,
                log_time: now,
                json: messages::keypoint_annotations(&r.frame).to_string(),
            });
        }

        let o = &r.outputs;
        let pose = |a: &[f64; 7]| ([a[0], a[1], a[2]], [a[3], a[4], a[5], a[6]]);
        let mut transforms = Vec::new();
        if o.pose_flags & 1 != 0 {
            let (t, q) = pose(&o.world_from_camera);
            transforms.extend(messages::frame_transform(
                now,
                WORLD_FRAME,
                CAMERA_FRAME,
                &t,
                &q,
            ));
            self.extend_path(t);
        }
        if o.pose_flags & 2 != 0 {
            let (t, q) = pose(&o.world_from_desired);
            transforms.extend(messages::frame_transform(
                now,
                WORLD_FRAME,
                DESIRED_FRAME,
                &t,
                &q,
            ));
        }
        let v = &r.vehicle;
        if v.flags & vehicle_flags::POSE_VALID != 0 {
            transforms.extend(messages::frame_transform(
                now,
                WORLD_FRAME,
                BODY_FRAME,
                &v.position_m,
                &v.orientation_wxyz,
            ));
        }
        if !transforms.is_empty() {
            out.push(Message {
                channel: self.tf,
                log_time: now,
                json: messages::frame_transforms(transforms).to_string(),
            });
        }

        if let Some(map) = map {
            let map = map.map(|p| p.map(|p| [p.x, p.y, p.z]));
            if map != self.map {
                self.map = map;
                self.scene_changed = true;
            }
        }
        let due = self
            .last_scene_ns
            .is_none_or(|t| now.saturating_sub(t) >= SCENE_PERIOD_NS);
        if self.scene_changed && due {
            self.scene_changed = false;
            self.last_scene_ns = Some(now);
            let points: Vec<[f64; 3]> = self.map.iter().flatten().copied().collect();
            let scene = messages::scene_update(vec![
                messages::spheres_entity(
                    now,
                    WORLD_FRAME,
                    "map",
                    &points,
                    MAP_POINT_DIAMETER_M,
                    MAP_COLOR,
                ),
                messages::line_strip_entity(
                    now,
                    WORLD_FRAME,
                    "camera_path",
                    &self.path,
                    2.0,
                    PATH_COLOR,
                ),
            ]);
            out.push(Message {
                channel: self.scene,
                log_time: now,
                json: scene.to_string(),
            });
        }
        out
    }

    fn extend_path(&mut self, t: [f64; 3]) {
        if !t.iter().all(|v| v.is_finite()) {
            return;
        }
        let far = self.path.last().is_none_or(|p| {
            let d2: f64 = p.iter().zip(&t).map(|(a, b)| (a - b) * (a - b)).sum();
            d2 >= PATH_STEP_M * PATH_STEP_M
        });
        if far {
            if self.path.len() >= MAX_PATH_POINTS {
                let mut i = 0;
                self.path.retain(|_| {
                    i += 1;
                    i % 2 == 1
                });
            }
            self.path.push(t);
            self.scene_changed = true;
        }
    }
}
