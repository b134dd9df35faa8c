//! The flight log: one [`TickRecord`] per tick (every core input and output plus host
//! timings), in an MCAP file, written by a writer thread from a preallocated ring so the
//! loop never blocks on disk.
//!
//! # File layout (format version [`FORMAT_VERSION`])
//! - A Metadata record `crossvs.header`, first in the data section: `format_version`,
//!   `schema_version` (shm_schemas), `record_size`, `build_id`, `config_toml` (the config
//!   file's text), `config_path`, `source_model_bits` and `desired_pose_bits` (the resolved
//!   source model and desired view as IEEE-754 bit patterns, so replay needs no other file
//!   and is bit-exact), plus readable copies.
//! - Channel `crossvs/tick`, message encoding `crossvs-tick-le`, schema
//!   `crossvs/TickRecord/v1` (encoding `crossvs-layout`, the schema data is the field list of
//!   [`TICK_LAYOUT`]): one message per tick, the record as fixed-size little-endian bytes,
//!   fields in the order of [`TICK_LAYOUT`]. `log_time` = the tick time, `publish_time` =
//!   the capture time of the frame the tick saw (the tick time when none), `sequence` = the
//!   tick number (low 32 bits). This is what replay reads.
//! - Channel `crossvs/telemetry`, encoding `json` with a JSON Schema: a readable summary
//!   per tick (state, errors, command, counters) for Foxglove's plots.
//!
//! Raw bytes keep replay exact (every f64 bit); the JSON channel is for people.
//!
//! # A black box
//! - A log is never overwritten or shared: [`FlightLog::start`] and [`write_log`] create
//!   the file with `O_EXCL` and refuse a path that exists ([`LogError::Exists`], naming
//!   it); [`FlightLog::start_at_free_name`] (a default name, e.g. the config's `log.path`)
//!   takes the first free name of `NAME.mcap`, `NAME-2.mcap`, `NAME-3.mcap`, ... instead.
//! - Records are not chunked: each tick is its own MCAP record in the data section, so a
//!   file cut anywhere (a crash, a kill, a full disk) holds every record before the cut.
//!   [`read_log`] reads it linearly and stops at the first incomplete record;
//!   [`LogContents::end`] says whether the writer finished the file or where it was cut.
//! - Flush policy: the writer thread hands what it drained to the OS after every batch
//!   (at most ~5 ms behind the loop) and `fdatasync`s at most once per [`SYNC_EVERY`] and
//!   at the end. [`FlightLog::written`] and [`LogSummary::records`] count records handed
//!   to the OS: readable by any process, and kept if this one dies (a power cut can lose
//!   those since the last sync).

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{BufReader, BufWriter, Read, Seek, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use firmware_core::category::KeypointSet;
use firmware_core::geometry::Pose;
use firmware_core::nalgebra::{Point3, Quaternion, Translation3, UnitQuaternion};
use shm_schemas::{
    BoundingBox, CommandFrame, Keypoint, KeypointFrame, VehicleState, VelocityCommand,
    MAX_KEYPOINTS, SCHEMA_VERSION,
};

use crate::link::Delivery;
use crate::ring::{ring, Consumer, Producer};

/// Version of the log layout; bumped on any change of [`TickRecord`] or the header.
pub const FORMAT_VERSION: u32 = 2;
/// Metadata record name of the header.
pub const HEADER_NAME: &str = "crossvs.header";
/// Topic of the raw tick records.
pub const TICK_TOPIC: &str = "crossvs/tick";
/// Topic of the JSON telemetry.
pub const TELEMETRY_TOPIC: &str = "crossvs/telemetry";
/// Message encoding of the raw tick records.
pub const TICK_ENCODING: &str = "crossvs-tick-le";

/// The build that wrote a log: crate version and profile.
#[cfg(debug_assertions)]
pub const BUILD_ID: &str = concat!("crossvs-servo ", env!("CARGO_PKG_VERSION"), " debug");
/// The build that wrote a log: crate version and profile.
#[cfg(not(debug_assertions))]
pub const BUILD_ID: &str = concat!("crossvs-servo ", env!("CARGO_PKG_VERSION"), " release");

/// The core's outputs of one tick, flattened. Replay compares every field bit for bit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CoreOutputs {
    /// The command.
    pub command: VelocityCommand,
    /// `ServoState as u32`.
    pub state: u32,
    /// `HoldReason as u32`.
    pub hold_reason: u32,
    /// Sequence of the frame processed this tick (`u64::MAX`: none).
    pub processed_frame: u64,
    /// Usable keypoints.
    pub keypoints_used: u32,
    /// Map points.
    pub map_points: u32,
    /// `AlignmentMethod as u32` (0: none).
    pub alignment: u32,
    /// Bit 0: `world_from_camera` valid; bit 1: `world_from_desired` valid.
    pub pose_flags: u32,
    /// Estimated camera pose: translation x, y, z, quaternion w, x, y, z.
    pub world_from_camera: [f64; 7],
    /// Induced desired camera pose, same layout.
    pub world_from_desired: [f64; 7],
    /// Estimated position error, metres.
    pub position_error_m: f64,
    /// Estimated rotation error, radians.
    pub rotation_error_rad: f64,
    /// Estimated yaw error, radians.
    pub yaw_error_rad: f64,
    /// PnP reprojection RMS, pixels.
    pub reprojection_rms_px: f64,
    /// Frames the core rejected, since start.
    pub frames_rejected: u64,
    /// Stale ticks, since start.
    pub stale_ticks: u64,
    /// Tracking failures, since start.
    pub tracking_failures: u64,
}

impl Default for CoreOutputs {
    fn default() -> Self {
        Self {
            command: VelocityCommand::default(),
            state: 0,
            hold_reason: 0,
            processed_frame: u64::MAX,
            keypoints_used: 0,
            map_points: 0,
            alignment: 0,
            pose_flags: 0,
            world_from_camera: [0.0; 7],
            world_from_desired: [0.0; 7],
            position_error_m: f64::NAN,
            rotation_error_rad: f64::NAN,
            yaw_error_rad: f64::NAN,
            reprojection_rms_px: f64::NAN,
            frames_rejected: 0,
            stale_ticks: 0,
            tracking_failures: 0,
        }
    }
}

/// Pose as translation x, y, z then quaternion w, x, y, z.
pub fn pose_to_array(p: &Pose) -> [f64; 7] {
    let t = p.translation.vector;
    let q = p.rotation.into_inner();
    [t.x, t.y, t.z, q.w, q.i, q.j, q.k]
}

/// Inverse of [`pose_to_array`] (the quaternion is taken as stored, not renormalised).
pub fn pose_from_array(a: &[f64; 7]) -> Pose {
    Pose::from_parts(
        Translation3::new(a[0], a[1], a[2]),
        UnitQuaternion::new_unchecked(Quaternion::new(a[3], a[4], a[5], a[6])),
    )
}

/// One tick: the core's inputs (tick time, frame, vehicle state), its outputs and the
/// host's timings and counters.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct TickRecord {
    /// Tick number since start (0-based, consecutive).
    pub tick: u64,
    /// `TickInput::now_ns`.
    pub now_ns: u64,
    /// Deadline of this tick, monotonic ns.
    pub deadline_ns: u64,
    /// How late the loop woke, ns.
    pub wake_latency_ns: u64,
    /// Time the previous tick's work took (drain, link, core, publish), ns.
    pub previous_work_ns: u64,
    /// Time the core's `tick` took this tick, ns.
    pub core_ns: u64,
    /// 1 when `TickInput::frame` was `Some(frame)`.
    pub has_frame: u32,
    /// Bit 0: the link's state failed (the vehicle state is invalid); bit 1: send failed.
    pub link_flags: u32,
    /// Frames received from iceoryx2 since start.
    pub frames_received: u64,
    /// Frames the host rejected before the core (invalid, from the future), since start.
    pub frames_rejected_host: u64,
    /// Loop overruns since start.
    pub overruns: u64,
    /// Deadlines skipped since start.
    pub skipped: u64,
    /// The frame given to the core (meaningful when `has_frame == 1`).
    pub frame: KeypointFrame,
    /// The vehicle state given to the core.
    pub vehicle: VehicleState,
    /// The core's outputs.
    pub outputs: CoreOutputs,
    /// The link's latest delivery to the vehicle as of this tick (all zeros: none yet, or
    /// a link that does not report them).
    pub delivery: Delivery,
}

/// The byte layout of a tick message: `(field, type)` in order, little-endian, no padding.
/// Types: u32, u64, f32, f64; `[T; N]` arrays; `Keypoint` = u_px f64, v_px f64, confidence
/// f32, flags u32; `BoundingBox` = 5 f32 + valid u32.
pub const TICK_LAYOUT: &[(&str, &str)] = &[
    ("tick", "u64"),
    ("now_ns", "u64"),
    ("deadline_ns", "u64"),
    ("wake_latency_ns", "u64"),
    ("previous_work_ns", "u64"),
    ("core_ns", "u64"),
    ("has_frame", "u32"),
    ("link_flags", "u32"),
    ("frames_received", "u64"),
    ("frames_rejected_host", "u64"),
    ("overruns", "u64"),
    ("skipped", "u64"),
    ("frame.schema_version", "u32"),
    ("frame.camera_id", "u32"),
    ("frame.sequence", "u64"),
    ("frame.capture_time_ns", "u64"),
    ("frame.publish_time_ns", "u64"),
    ("frame.image_width_px", "u32"),
    ("frame.image_height_px", "u32"),
    ("frame.keypoint_count", "u32"),
    ("frame.reserved", "u32"),
    ("frame.bbox", "BoundingBox"),
    ("frame.keypoints", "[Keypoint; 16]"),
    ("vehicle.time_ns", "u64"),
    ("vehicle.flags", "u32"),
    ("vehicle.battery_percent", "u32"),
    ("vehicle.position_m", "[f64; 3]"),
    ("vehicle.orientation_wxyz", "[f64; 4]"),
    ("vehicle.velocity_m_s", "[f64; 3]"),
    ("vehicle.angular_velocity_rad_s", "[f64; 3]"),
    ("out.command.time_ns", "u64"),
    ("out.command.frame", "u32 (0 body, 1 camera)"),
    ("out.command.hold", "u32"),
    ("out.command.linear_m_s", "[f64; 3]"),
    ("out.command.angular_rad_s", "[f64; 3]"),
    ("out.state", "u32"),
    ("out.hold_reason", "u32"),
    ("out.processed_frame", "u64"),
    ("out.keypoints_used", "u32"),
    ("out.map_points", "u32"),
    ("out.alignment", "u32"),
    ("out.pose_flags", "u32"),
    ("out.world_from_camera", "[f64; 7]"),
    ("out.world_from_desired", "[f64; 7]"),
    ("out.position_error_m", "f64"),
    ("out.rotation_error_rad", "f64"),
    ("out.yaw_error_rad", "f64"),
    ("out.reprojection_rms_px", "f64"),
    ("out.frames_rejected", "u64"),
    ("out.stale_ticks", "u64"),
    ("out.tracking_failures", "u64"),
    ("delivery.command_time_ns", "u64"),
    ("delivery.sent_ns", "u64"),
];

/// Bytes of one encoded [`TickRecord`].
pub const RECORD_SIZE: usize = 12 * 8 - 2 * 4 // host fields (6 u64, 2 u32, 4 u64)
    + 72 + 24 * MAX_KEYPOINTS // frame
    + 16 + 8 * 13 // vehicle
    + 64 // command
    + 4 * 2 + 8 + 4 * 4 + 8 * 14 + 8 * 4 + 8 * 3 // rest of the outputs
    + 16; // delivery

struct Enc<'a> {
    buf: &'a mut [u8],
    at: usize,
}

impl Enc<'_> {
    fn bytes<const N: usize>(&mut self, b: [u8; N]) {
        if let Some(dst) = self.buf.get_mut(self.at..self.at + N) {
            dst.copy_from_slice(&b);
        }
        self.at += N;
    }
    fn u32(&mut self, v: u32) {
        self.bytes(v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.bytes(v.to_le_bytes());
    }
    fn f32(&mut self, v: f32) {
        self.bytes(v.to_bits().to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.bytes(v.to_bits().to_le_bytes());
    }
    fn f64s(&mut self, v: &[f64]) {
        for x in v {
            self.f64(*x);
        }
    }
}

struct Dec<'a> {
    buf: &'a [u8],
    at: usize,
}

impl Dec<'_> {
    fn bytes<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        if let Some(src) = self.buf.get(self.at..self.at + N) {
            out.copy_from_slice(src);
        }
        self.at += N;
        out
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.bytes())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.bytes())
    }
    fn f32(&mut self) -> f32 {
        f32::from_bits(u32::from_le_bytes(self.bytes()))
    }
    fn f64(&mut self) -> f64 {
        f64::from_bits(u64::from_le_bytes(self.bytes()))
    }
    fn f64s<const N: usize>(&mut self) -> [f64; N] {
        let mut out = [0.0; N];
        for x in out.iter_mut() {
            *x = self.f64();
        }
        out
    }
}

impl TickRecord {
    /// Encodes the record into exactly [`RECORD_SIZE`] bytes.
    pub fn encode(&self, out: &mut [u8; RECORD_SIZE]) {
        let mut e = Enc { buf: out, at: 0 };
        e.u64(self.tick);
        e.u64(self.now_ns);
        e.u64(self.deadline_ns);
        e.u64(self.wake_latency_ns);
        e.u64(self.previous_work_ns);
        e.u64(self.core_ns);
        e.u32(self.has_frame);
        e.u32(self.link_flags);
        e.u64(self.frames_received);
        e.u64(self.frames_rejected_host);
        e.u64(self.overruns);
        e.u64(self.skipped);
        let f = &self.frame;
        e.u32(f.schema_version);
        e.u32(f.camera_id);
        e.u64(f.sequence);
        e.u64(f.capture_time_ns);
        e.u64(f.publish_time_ns);
        e.u32(f.image_width_px);
        e.u32(f.image_height_px);
        e.u32(f.keypoint_count);
        e.u32(f.reserved);
        let b = &f.bbox;
        e.f32(b.x_min_px);
        e.f32(b.y_min_px);
        e.f32(b.x_max_px);
        e.f32(b.y_max_px);
        e.f32(b.score);
        e.u32(b.valid);
        for k in &f.keypoints {
            e.f64(k.u_px);
            e.f64(k.v_px);
            e.f32(k.confidence);
            e.u32(k.flags);
        }
        let v = &self.vehicle;
        e.u64(v.time_ns);
        e.u32(v.flags);
        e.u32(v.battery_percent);
        e.f64s(&v.position_m);
        e.f64s(&v.orientation_wxyz);
        e.f64s(&v.velocity_m_s);
        e.f64s(&v.angular_velocity_rad_s);
        let o = &self.outputs;
        let c = &o.command;
        e.u64(c.time_ns);
        e.u32(c.frame);
        e.u32(c.hold);
        e.f64s(&c.linear_m_s);
        e.f64s(&c.angular_rad_s);
        e.u32(o.state);
        e.u32(o.hold_reason);
        e.u64(o.processed_frame);
        e.u32(o.keypoints_used);
        e.u32(o.map_points);
        e.u32(o.alignment);
        e.u32(o.pose_flags);
        e.f64s(&o.world_from_camera);
        e.f64s(&o.world_from_desired);
        e.f64(o.position_error_m);
        e.f64(o.rotation_error_rad);
        e.f64(o.yaw_error_rad);
        e.f64(o.reprojection_rms_px);
        e.u64(o.frames_rejected);
        e.u64(o.stale_ticks);
        e.u64(o.tracking_failures);
        e.u64(self.delivery.command_time_ns);
        e.u64(self.delivery.sent_ns);
        debug_assert_eq!(e.at, RECORD_SIZE);
    }

    /// Decodes a record; `None` when the length is not [`RECORD_SIZE`]. Every bit pattern
    /// of the right length is a record (the fields are integers and floats, as in shared
    /// memory).
    pub fn decode(bytes: &[u8]) -> Option<Self> {
        if bytes.len() != RECORD_SIZE {
            return None;
        }
        let mut d = Dec { buf: bytes, at: 0 };
        let mut r = TickRecord {
            tick: d.u64(),
            now_ns: d.u64(),
            deadline_ns: d.u64(),
            wake_latency_ns: d.u64(),
            previous_work_ns: d.u64(),
            core_ns: d.u64(),
            has_frame: d.u32(),
            link_flags: d.u32(),
            frames_received: d.u64(),
            frames_rejected_host: d.u64(),
            overruns: d.u64(),
            skipped: d.u64(),
            ..TickRecord::default()
        };
        let f = &mut r.frame;
        f.schema_version = d.u32();
        f.camera_id = d.u32();
        f.sequence = d.u64();
        f.capture_time_ns = d.u64();
        f.publish_time_ns = d.u64();
        f.image_width_px = d.u32();
        f.image_height_px = d.u32();
        f.keypoint_count = d.u32();
        f.reserved = d.u32();
        f.bbox = BoundingBox {
            x_min_px: d.f32(),
            y_min_px: d.f32(),
            x_max_px: d.f32(),
            y_max_px: d.f32(),
            score: d.f32(),
            valid: d.u32(),
        };
        for k in f.keypoints.iter_mut() {
            *k = Keypoint {
                u_px: d.f64(),
                v_px: d.f64(),
                confidence: d.f32(),
                flags: d.u32(),
            };
        }
        r.vehicle = VehicleState {
            time_ns: d.u64(),
            flags: d.u32(),
            battery_percent: d.u32(),
            position_m: d.f64s(),
            orientation_wxyz: d.f64s(),
            velocity_m_s: d.f64s(),
            angular_velocity_rad_s: d.f64s(),
        };
        r.outputs = CoreOutputs {
            command: VelocityCommand {
                time_ns: d.u64(),
                frame: d.u32(),
                hold: d.u32(),
                linear_m_s: d.f64s(),
                angular_rad_s: d.f64s(),
            },
            state: d.u32(),
            hold_reason: d.u32(),
            processed_frame: d.u64(),
            keypoints_used: d.u32(),
            map_points: d.u32(),
            alignment: d.u32(),
            pose_flags: d.u32(),
            world_from_camera: d.f64s(),
            world_from_desired: d.f64s(),
            position_error_m: d.f64(),
            rotation_error_rad: d.f64(),
            yaw_error_rad: d.f64(),
            reprojection_rms_px: d.f64(),
            frames_rejected: d.u64(),
            stale_ticks: d.u64(),
            tracking_failures: d.u64(),
        };
        r.delivery = Delivery {
            command_time_ns: d.u64(),
            sent_ns: d.u64(),
        };
        (d.at == RECORD_SIZE).then_some(r)
    }
}

/// Why the flight log failed.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    /// A file is already at the path: logs are never overwritten or shared.
    #[error(
        "flight log {path} already exists: a flight log is never overwritten; \
         give another path or move that file away"
    )]
    Exists {
        /// The file.
        path: PathBuf,
    },
    /// No free name was found next to the default one.
    #[error("flight log {path}: no free name from it to {last}")]
    NoFreeName {
        /// The default name.
        path: PathBuf,
        /// The last name tried.
        last: PathBuf,
    },
    /// File I/O.
    #[error("flight log {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The MCAP library.
    #[error("flight log {path}: MCAP: {source}{}", os_cause(source))]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The MCAP error.
        source: mcap::McapError,
    },
    /// The writer thread panicked.
    #[error("flight log {path}: the writer thread panicked; the log is truncated")]
    WriterPanicked {
        /// The file.
        path: PathBuf,
    },
    /// The file is not a crossvs flight log of this format.
    #[error("flight log {path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// The OS error under an MCAP I/O error (`": File too large (os error 27)"`), which mcap's
/// own message leaves out.
fn os_cause(e: &mcap::McapError) -> String {
    match e {
        mcap::McapError::Io(io) => format!(": {io}"),
        _ => String::new(),
    }
}

/// The log's header.
#[derive(Clone, Debug, PartialEq)]
pub struct LogHeader {
    /// [`FORMAT_VERSION`] of the writer.
    pub format_version: u32,
    /// `shm_schemas::SCHEMA_VERSION` of the writer.
    pub schema_version: u32,
    /// [`RECORD_SIZE`] of the writer.
    pub record_size: u32,
    /// [`BUILD_ID`] of the writer.
    pub build_id: String,
    /// The config file's text.
    pub config_toml: String,
    /// Where the config file was.
    pub config_path: String,
    /// The resolved source model.
    pub source_model: KeypointSet,
    /// The resolved desired view (`source_from_camera`).
    pub desired_source_from_camera: Pose,
}

impl LogHeader {
    /// A header of this build for a config.
    pub fn new(
        config_toml: String,
        config_path: String,
        source_model: KeypointSet,
        desired_source_from_camera: Pose,
    ) -> Self {
        Self {
            format_version: FORMAT_VERSION,
            schema_version: SCHEMA_VERSION,
            record_size: RECORD_SIZE as u32,
            build_id: BUILD_ID.to_string(),
            config_toml,
            config_path,
            source_model,
            desired_source_from_camera,
        }
    }

    fn to_metadata(&self) -> BTreeMap<String, String> {
        let bits = |v: f64| format!("{:016x}", v.to_bits());
        let model_bits: Vec<serde_json::Value> = self
            .source_model
            .iter()
            .map(|p| match p {
                Some(p) => serde_json::json!([bits(p.x), bits(p.y), bits(p.z)]),
                None => serde_json::Value::Null,
            })
            .collect();
        let pose = pose_to_array(&self.desired_source_from_camera);
        let pose_bits: Vec<String> = pose.iter().map(|v| bits(*v)).collect();
        let readable: Vec<serde_json::Value> = self
            .source_model
            .iter()
            .map(|p| match p {
                Some(p) => serde_json::json!([p.x, p.y, p.z]),
                None => serde_json::Value::Null,
            })
            .collect();
        let mut m = BTreeMap::new();
        m.insert("format_version".into(), self.format_version.to_string());
        m.insert("schema_version".into(), self.schema_version.to_string());
        m.insert("record_size".into(), self.record_size.to_string());
        m.insert("build_id".into(), self.build_id.clone());
        m.insert("config_toml".into(), self.config_toml.clone());
        m.insert("config_path".into(), self.config_path.clone());
        m.insert(
            "source_model_bits".into(),
            serde_json::Value::from(model_bits).to_string(),
        );
        m.insert(
            "source_model".into(),
            serde_json::Value::from(readable).to_string(),
        );
        m.insert(
            "desired_pose_bits".into(),
            serde_json::json!(pose_bits).to_string(),
        );
        m.insert(
            "desired_pose".into(),
            serde_json::json!(pose.to_vec()).to_string(),
        );
        m.insert("tick_layout".into(), layout_text());
        m
    }

    fn from_metadata(m: &BTreeMap<String, String>, path: &Path) -> Result<Self, LogError> {
        let bad = |message: String| LogError::Format {
            path: path.to_path_buf(),
            message,
        };
        let get = |k: &str| m.get(k).ok_or_else(|| bad(format!("header has no `{k}`")));
        let num = |k: &str| -> Result<u32, LogError> {
            get(k)?
                .parse::<u32>()
                .map_err(|e| bad(format!("header `{k}`: {e}")))
        };
        let from_bits = |s: &serde_json::Value| -> Option<f64> {
            u64::from_str_radix(s.as_str()?, 16)
                .ok()
                .map(f64::from_bits)
        };
        let model: Vec<serde_json::Value> = serde_json::from_str(get("source_model_bits")?)
            .map_err(|e| bad(format!("header `source_model_bits`: {e}")))?;
        if model.len() != MAX_KEYPOINTS {
            return Err(bad("header `source_model_bits` has the wrong length".into()));
        }
        let mut source_model = firmware_core::category::EMPTY_KEYPOINT_SET;
        for (slot, v) in source_model.iter_mut().zip(model.iter()) {
            if v.is_null() {
                continue;
            }
            let a = v
                .as_array()
                .filter(|a| a.len() == 3)
                .ok_or_else(|| bad("header `source_model_bits`: bad entry".into()))?;
            let c: Option<Vec<f64>> = a.iter().map(from_bits).collect();
            let c = c.ok_or_else(|| bad("header `source_model_bits`: bad number".into()))?;
            *slot = Some(Point3::new(c[0], c[1], c[2]));
        }
        let pose: Vec<serde_json::Value> = serde_json::from_str(get("desired_pose_bits")?)
            .map_err(|e| bad(format!("header `desired_pose_bits`: {e}")))?;
        let pose: Option<Vec<f64>> = pose.iter().map(from_bits).collect();
        let pose = pose
            .filter(|p| p.len() == 7)
            .ok_or_else(|| bad("header `desired_pose_bits`: bad numbers".into()))?;
        let mut a = [0.0; 7];
        a.copy_from_slice(&pose);
        Ok(Self {
            format_version: num("format_version")?,
            schema_version: num("schema_version")?,
            record_size: num("record_size")?,
            build_id: get("build_id")?.clone(),
            config_toml: get("config_toml")?.clone(),
            config_path: get("config_path")?.clone(),
            source_model,
            desired_source_from_camera: pose_from_array(&a),
        })
    }

    /// Rejects a header this build cannot replay exactly: another format version, message
    /// schema version or record size. A different build id is only reported (it may still
    /// replay exactly).
    pub fn check_compatible(&self, path: &Path) -> Result<(), LogError> {
        let bad = |message: String| LogError::Format {
            path: path.to_path_buf(),
            message,
        };
        if self.format_version != FORMAT_VERSION {
            return Err(bad(format!(
                "format version {}, this build reads {FORMAT_VERSION}",
                self.format_version
            )));
        }
        if self.schema_version != SCHEMA_VERSION {
            return Err(bad(format!(
                "message schema version {}, this build has {SCHEMA_VERSION}",
                self.schema_version
            )));
        }
        if self.record_size as usize != RECORD_SIZE {
            return Err(bad(format!(
                "record size {} bytes, this build writes {RECORD_SIZE}",
                self.record_size
            )));
        }
        Ok(())
    }
}

fn layout_text() -> String {
    TICK_LAYOUT
        .iter()
        .map(|(n, t)| format!("{n}: {t}"))
        .collect::<Vec<_>>()
        .join("\n")
}

const TELEMETRY_JSON_SCHEMA: &str = r#"{
  "type": "object",
  "properties": {
    "tick": {"type": "integer"},
    "time_s": {"type": "number"},
    "state": {"type": "string"},
    "hold_reason": {"type": "string"},
    "keypoints_used": {"type": "integer"},
    "map_points": {"type": "integer"},
    "position_error_m": {"type": ["number", "null"]},
    "rotation_error_deg": {"type": ["number", "null"]},
    "yaw_error_deg": {"type": ["number", "null"]},
    "reprojection_rms_px": {"type": ["number", "null"]},
    "command": {"type": "object", "properties": {
      "frame": {"type": "string"}, "hold": {"type": "boolean"},
      "linear_m_s": {"type": "array", "items": {"type": "number"}},
      "angular_rad_s": {"type": "array", "items": {"type": "number"}}}},
    "vehicle_position_m": {"type": "array", "items": {"type": "number"}},
    "frame_age_ms": {"type": ["number", "null"]},
    "wake_latency_us": {"type": "number"},
    "core_us": {"type": "number"},
    "frames_rejected": {"type": "integer"},
    "stale_ticks": {"type": "integer"},
    "overruns": {"type": "integer"}
  }
}"#;

/// Readable name of a `ServoState as u32`.
pub fn state_name(state: u32) -> &'static str {
    match state {
        0 => "WaitingForTarget",
        1 => "StereoInit",
        2 => "Servoing",
        3 => "Converged",
        _ => "unknown",
    }
}

/// Readable name of a `HoldReason as u32`.
pub fn hold_reason_name(reason: u32) -> &'static str {
    match reason {
        0 => "None",
        1 => "NoFrame",
        2 => "StaleKeypoints",
        3 => "TooFewKeypoints",
        4 => "InvalidFrame",
        5 => "InvalidVehicleState",
        6 => "Settling",
        7 => "TrackingLost",
        8 => "NoAlignment",
        9 => "NonFiniteCommand",
        10 => "Converged",
        _ => "unknown",
    }
}

fn finite_or_null(v: f64) -> serde_json::Value {
    if v.is_finite() {
        serde_json::json!(v)
    } else {
        serde_json::Value::Null
    }
}

fn telemetry_json(r: &TickRecord) -> serde_json::Value {
    let o = &r.outputs;
    let frame_age =
        (r.has_frame == 1).then_some((r.now_ns as f64 - r.frame.capture_time_ns as f64) * 1e-6);
    serde_json::json!({
        "tick": r.tick,
        "time_s": r.now_ns as f64 * 1e-9,
        "state": state_name(o.state),
        "hold_reason": hold_reason_name(o.hold_reason),
        "keypoints_used": o.keypoints_used,
        "map_points": o.map_points,
        "position_error_m": finite_or_null(o.position_error_m),
        "rotation_error_deg": finite_or_null(o.rotation_error_rad.to_degrees()),
        "yaw_error_deg": finite_or_null(o.yaw_error_rad.to_degrees()),
        "reprojection_rms_px": finite_or_null(o.reprojection_rms_px),
        "command": {
            "frame": CommandFrame::name_of(o.command.frame),
            "hold": o.command.hold == 1,
            "linear_m_s": o.command.linear_m_s,
            "angular_rad_s": o.command.angular_rad_s,
        },
        "vehicle_position_m": r.vehicle.position_m,
        "frame_age_ms": frame_age,
        "wake_latency_us": r.wake_latency_ns as f64 * 1e-3,
        "core_us": r.core_ns as f64 * 1e-3,
        "frames_rejected": o.frames_rejected.saturating_add(r.frames_rejected_host),
        "stale_ticks": o.stale_ticks,
        "overruns": r.overruns,
    })
}

/// What the writer wrote.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct LogSummary {
    /// Tick records written: handed to the OS and readable (see the module's flush policy).
    pub records: u64,
    /// Records dropped because the ring was full.
    pub dropped: u64,
}

/// How often the writer thread `fdatasync`s the file (besides at the end).
pub const SYNC_EVERY: Duration = Duration::from_secs(1);

/// Creates a new file at `path`; a file already there is never opened ([`LogError::Exists`]).
pub fn create_new(path: &Path) -> Result<File, LogError> {
    OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(path)
        .map_err(|source| match source.kind() {
            std::io::ErrorKind::AlreadyExists => LogError::Exists {
                path: path.to_path_buf(),
            },
            _ => LogError::Io {
                path: path.to_path_buf(),
                source,
            },
        })
}

/// Highest `-N` suffix [`free_name`] and [`create_at_free_name`] try.
const MAX_SUFFIX: u32 = 9_999;

/// `path` itself, then `NAME-2.EXT`, `NAME-3.EXT`, ... (`NAME-2` without an extension).
fn candidates(path: &Path) -> impl Iterator<Item = PathBuf> + '_ {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = path.extension().map(|e| e.to_string_lossy().into_owned());
    std::iter::once(path.to_path_buf()).chain((2..=MAX_SUFFIX).map(move |n| {
        let name = match &ext {
            Some(e) => format!("{stem}-{n}.{e}"),
            None => format!("{stem}-{n}"),
        };
        path.with_file_name(name)
    }))
}

/// The first of `path`, `NAME-2.EXT`, `NAME-3.EXT`, ... that does not exist now, for a
/// launcher that hands the name to the process that writes it (which still refuses it if
/// another run took it meanwhile).
pub fn free_name(path: &Path) -> Result<PathBuf, LogError> {
    candidates(path)
        .find(|p| std::fs::symlink_metadata(p).is_err())
        .ok_or_else(|| no_free_name(path))
}

fn no_free_name(path: &Path) -> LogError {
    LogError::NoFreeName {
        path: path.to_path_buf(),
        last: candidates(path).last().unwrap_or_default(),
    }
}

/// Creates the first free file of `path`, `NAME-2.EXT`, `NAME-3.EXT`, ... (each with
/// `O_EXCL`, so two runs never get the same) and returns it with its path.
pub fn create_at_free_name(path: &Path) -> Result<(File, PathBuf), LogError> {
    for p in candidates(path) {
        match create_new(&p) {
            Ok(f) => return Ok((f, p)),
            Err(LogError::Exists { .. }) => continue,
            Err(e) => return Err(e),
        }
    }
    Err(no_free_name(path))
}

/// Writes an MCAP flight log: the header, then records as they come, unchunked (each
/// record is readable once [`McapLogWriter::flush`] returns, whatever happens after).
pub struct McapLogWriter<W: Write + Seek> {
    writer: mcap::Writer<W>,
    tick_channel: u16,
    telemetry_channel: u16,
    path: PathBuf,
    records: u64,
    flushed: u64,
    buf: Box<[u8; RECORD_SIZE]>,
}

impl<W: Write + Seek> McapLogWriter<W> {
    /// Starts a log on `out` (`path` names it in errors) and writes the header.
    pub fn new(out: W, path: &Path, header: &LogHeader) -> Result<Self, LogError> {
        let m = |source| LogError::Mcap {
            path: path.to_path_buf(),
            source,
        };
        // Unchunked: a chunk reaches the file only when it is closed, so a crash would lose
        // the whole open chunk (hundreds of ticks) and the reader would see none of it.
        let mut writer = mcap::WriteOptions::new()
            .compression(None)
            .use_chunks(false)
            .profile("crossvs")
            .create(out)
            .map_err(m)?;
        writer
            .write_metadata(&mcap::records::Metadata {
                name: HEADER_NAME.to_string(),
                metadata: header.to_metadata(),
            })
            .map_err(m)?;
        let tick_schema = writer
            .add_schema(
                "crossvs/TickRecord/v1",
                "crossvs-layout",
                layout_text().as_bytes(),
            )
            .map_err(m)?;
        let tick_channel = writer
            .add_channel(tick_schema, TICK_TOPIC, TICK_ENCODING, &BTreeMap::new())
            .map_err(m)?;
        let telemetry_schema = writer
            .add_schema(
                "crossvs.Telemetry",
                "jsonschema",
                TELEMETRY_JSON_SCHEMA.as_bytes(),
            )
            .map_err(m)?;
        let telemetry_channel = writer
            .add_channel(telemetry_schema, TELEMETRY_TOPIC, "json", &BTreeMap::new())
            .map_err(m)?;
        Ok(Self {
            writer,
            tick_channel,
            telemetry_channel,
            path: path.to_path_buf(),
            records: 0,
            flushed: 0,
            buf: Box::new([0u8; RECORD_SIZE]),
        })
    }

    /// Appends one record on both channels (buffered until [`Self::flush`]).
    pub fn write(&mut self, r: &TickRecord) -> Result<(), LogError> {
        let m = |source| LogError::Mcap {
            path: self.path.clone(),
            source,
        };
        r.encode(&mut self.buf);
        let publish_time = if r.has_frame == 1 {
            r.frame.capture_time_ns
        } else {
            r.now_ns
        };
        let header = mcap::records::MessageHeader {
            channel_id: self.tick_channel,
            sequence: r.tick as u32,
            log_time: r.now_ns,
            publish_time,
        };
        self.writer
            .write_to_known_channel(&header, &self.buf[..])
            .map_err(m)?;
        let json = telemetry_json(r).to_string();
        let header = mcap::records::MessageHeader {
            channel_id: self.telemetry_channel,
            ..header
        };
        self.writer
            .write_to_known_channel(&header, json.as_bytes())
            .map_err(|source| LogError::Mcap {
                path: self.path.clone(),
                source,
            })?;
        self.records += 1;
        Ok(())
    }

    /// Hands every record written so far to the OS; returns how many records that is.
    pub fn flush(&mut self) -> Result<u64, LogError> {
        self.writer.flush().map_err(|source| LogError::Mcap {
            path: self.path.clone(),
            source,
        })?;
        self.flushed = self.records;
        Ok(self.flushed)
    }

    /// Records handed to the OS so far.
    pub fn flushed(&self) -> u64 {
        self.flushed
    }

    /// Writes the summary and footer and returns the stream; every error is returned.
    pub fn finish(mut self) -> Result<(W, u64), LogError> {
        self.writer.finish().map_err(|source| LogError::Mcap {
            path: self.path.clone(),
            source,
        })?;
        let records = self.records;
        Ok((self.writer.into_inner(), records))
    }
}

/// The loop's end of the flight log: push records, never blocks; a writer thread drains
/// the ring into the file.
pub struct FlightLog {
    producer: Producer<TickRecord>,
    stop: Arc<AtomicBool>,
    written: Arc<AtomicU64>,
    thread: Option<JoinHandle<Result<u64, LogError>>>,
    path: PathBuf,
}

fn drain_into(
    consumer: &mut Consumer<TickRecord>,
    writer: &mut McapLogWriter<BufWriter<File>>,
) -> Result<usize, LogError> {
    let mut n = 0;
    while let Some(r) = consumer.pop() {
        writer.write(&r)?;
        n += 1;
    }
    Ok(n)
}

impl FlightLog {
    /// Creates the file (refusing one that exists: [`LogError::Exists`]), writes the header
    /// and starts the writer thread with a ring of `capacity` records (allocated here, once).
    pub fn start(path: &Path, header: &LogHeader, capacity: usize) -> Result<Self, LogError> {
        Self::start_in(create_new(path)?, path, header, capacity)
    }

    /// As [`Self::start`], at the first free name of `path`, `NAME-2.EXT`, ... (see
    /// [`Self::path`] for the one taken).
    pub fn start_at_free_name(
        path: &Path,
        header: &LogHeader,
        capacity: usize,
    ) -> Result<Self, LogError> {
        let (file, path) = create_at_free_name(path)?;
        Self::start_in(file, &path, header, capacity)
    }

    fn start_in(
        file: File,
        path: &Path,
        header: &LogHeader,
        capacity: usize,
    ) -> Result<Self, LogError> {
        let io = |source| LogError::Io {
            path: path.to_path_buf(),
            source,
        };
        let sync_file = file.try_clone().map_err(io)?;
        let mut writer = McapLogWriter::new(BufWriter::new(file), path, header)?;
        writer.flush()?;
        let (producer, mut consumer) = ring::<TickRecord>(capacity);
        let stop = Arc::new(AtomicBool::new(false));
        let stop_w = Arc::clone(&stop);
        let written = Arc::new(AtomicU64::new(0));
        let written_w = Arc::clone(&written);
        let path_w = path.to_path_buf();
        let thread = std::thread::Builder::new()
            .name("crossvs-log".into())
            .spawn(move || -> Result<u64, LogError> {
                let io = |source| LogError::Io {
                    path: path_w.clone(),
                    source,
                };
                let mut last_sync = Instant::now();
                loop {
                    let stopping = stop_w.load(Ordering::Acquire);
                    let n = drain_into(&mut consumer, &mut writer)?;
                    if n > 0 {
                        written_w.store(writer.flush()?, Ordering::Release);
                        if last_sync.elapsed() >= SYNC_EVERY {
                            sync_file.sync_data().map_err(io)?;
                            last_sync = Instant::now();
                        }
                    }
                    if stopping {
                        break;
                    }
                    if n == 0 {
                        std::thread::sleep(Duration::from_millis(5));
                    }
                }
                drain_into(&mut consumer, &mut writer)?;
                written_w.store(writer.flush()?, Ordering::Release);
                let (buffered, records) = writer.finish()?;
                let file = buffered.into_inner().map_err(|e| io(e.into_error()))?;
                file.sync_all().map_err(io)?;
                Ok(records)
            })
            .map_err(io)?;
        Ok(Self {
            producer,
            stop,
            written,
            thread: Some(thread),
            path: path.to_path_buf(),
        })
    }

    /// Queues a record for the writer; false (counted) when the ring is full. Never blocks,
    /// never allocates.
    pub fn push(&mut self, record: &TickRecord) -> bool {
        self.producer.push(record)
    }

    /// Records dropped so far.
    pub fn dropped(&self) -> u64 {
        self.producer.dropped()
    }

    /// Records in the file so far: handed to the OS, readable by [`read_log`] even if this
    /// process dies now. Never blocks.
    pub fn written(&self) -> u64 {
        self.written.load(Ordering::Acquire)
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// True once the writer thread stopped before [`Self::finish`]: a write failed (a full
    /// disk, the file-size limit) and records pushed from then on are not written;
    /// [`Self::finish`] returns the error. Never blocks.
    pub fn writer_failed(&self) -> bool {
        self.thread.as_ref().is_some_and(JoinHandle::is_finished)
    }

    /// Stops the writer after it drained the ring, finishes the file and returns what was
    /// written; any write, finish or sync error is returned (the log is then cut, and
    /// [`read_log`] reads the records before the cut).
    pub fn finish(mut self) -> Result<LogSummary, LogError> {
        self.join()
    }

    fn join(&mut self) -> Result<LogSummary, LogError> {
        self.stop.store(true, Ordering::Release);
        let Some(thread) = self.thread.take() else {
            return Ok(LogSummary::default());
        };
        let records = thread.join().map_err(|_| LogError::WriterPanicked {
            path: self.path.clone(),
        })??;
        Ok(LogSummary {
            records,
            dropped: self.producer.dropped(),
        })
    }
}

impl Drop for FlightLog {
    fn drop(&mut self) {
        if self.thread.is_some() {
            // Dropped without finish(): still finish, and never swallow the error.
            if let Err(e) = self.join() {
                eprintln!(
                    "ERROR: {e}; the flight log is cut after {} records",
                    self.written()
                );
            }
        }
    }
}

/// How a flight log file ends.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LogEnd {
    /// The writer finished it: summary, footer and closing magic are there.
    Complete,
    /// The file stops before its end (the writer did not finish: a crash, a kill, a full
    /// disk); everything before `at_byte` was read.
    Cut {
        /// Tick records read, all of them whole.
        records: u64,
        /// Where the last whole MCAP record ends (for this build's unchunked logs, exactly).
        at_byte: u64,
        /// The file's length: more than `at_byte` when it stops inside a record.
        file_bytes: u64,
    },
}

impl LogEnd {
    /// True when the writer finished the file.
    pub fn is_complete(&self) -> bool {
        matches!(self, Self::Complete)
    }
}

impl std::fmt::Display for LogEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Self::Complete => f.write_str("log complete"),
            Self::Cut {
                records,
                at_byte,
                file_bytes,
            } => {
                write!(f, "log ends after record {records} at byte {at_byte}: ")?;
                if file_bytes > at_byte {
                    write!(
                        f,
                        "cut mid-record (a crash?), the last {} bytes are unreadable",
                        file_bytes - at_byte
                    )
                } else {
                    f.write_str("cut between records, no footer (a crash?)")
                }
            }
        }
    }
}

/// A flight log read back.
#[derive(Clone, Debug)]
pub struct LogContents {
    /// The header.
    pub header: LogHeader,
    /// Every whole tick record, in file order.
    pub records: Vec<TickRecord>,
    /// Whether the file was finished or where it was cut.
    pub end: LogEnd,
}

/// The records of a log as the linear reader yields them.
struct LogScan<'p> {
    path: &'p Path,
    header: Option<LogHeader>,
    tick_channel: Option<u16>,
    records: Vec<TickRecord>,
}

impl LogScan<'_> {
    fn fmt(&self, message: String) -> LogError {
        LogError::Format {
            path: self.path.to_path_buf(),
            message,
        }
    }

    /// A record as read: parsed when the log needs it, once its lengths are known to fit.
    fn raw(&mut self, opcode: u8, data: &[u8], fed: u64) -> Result<(), LogError> {
        use mcap::records::op;
        if !matches!(opcode, op::METADATA | op::CHANNEL | op::MESSAGE) {
            return Ok(());
        }
        if !lengths_fit(opcode, data) {
            return Err(self.fmt(format!(
                "record {opcode:#04x} ending at byte {fed}: a length field runs past the \
                 record (corrupt)"
            )));
        }
        let rec = mcap::parse_record(opcode, data).map_err(|source| LogError::Mcap {
            path: self.path.to_path_buf(),
            source,
        })?;
        self.record(rec)
    }

    fn record(&mut self, rec: mcap::records::Record<'_>) -> Result<(), LogError> {
        match rec {
            mcap::records::Record::Metadata(m) if m.name == HEADER_NAME => {
                if self.header.is_some() {
                    return Err(self.fmt("two headers".into()));
                }
                self.header = Some(LogHeader::from_metadata(&m.metadata, self.path)?);
            }
            mcap::records::Record::Channel(c) if c.topic == TICK_TOPIC => {
                if c.message_encoding != TICK_ENCODING {
                    return Err(self.fmt(format!(
                        "channel {TICK_TOPIC} has encoding {}, expected {TICK_ENCODING}",
                        c.message_encoding
                    )));
                }
                self.tick_channel = Some(c.id);
            }
            mcap::records::Record::Message { header: h, data } => {
                if Some(h.channel_id) != self.tick_channel {
                    return Ok(());
                }
                if self.header.is_none() {
                    return Err(self.fmt("a tick record comes before the header".into()));
                }
                let r = TickRecord::decode(&data).ok_or_else(|| {
                    self.fmt(format!(
                        "tick record {} is {} bytes, expected {RECORD_SIZE}",
                        self.records.len(),
                        data.len()
                    ))
                })?;
                self.records.push(r);
            }
            _ => {}
        }
        Ok(())
    }
}

/// Whether every length-prefixed string of a metadata or channel record lies inside the
/// record (other records have none). mcap's parser reserves a string's declared length
/// before reading it, so one corrupt length field would ask for up to 4 GiB.
fn lengths_fit(opcode: u8, data: &[u8]) -> bool {
    fn u32_at(rest: &mut &[u8]) -> Option<usize> {
        let (n, tail) = rest.split_first_chunk::<4>()?;
        *rest = tail;
        usize::try_from(u32::from_le_bytes(*n)).ok()
    }
    fn string(rest: &mut &[u8]) -> Option<()> {
        let n = u32_at(rest)?;
        *rest = rest.get(n..)?;
        Some(())
    }
    fn map(rest: &mut &[u8]) -> Option<()> {
        let byte_len = u32_at(rest)?;
        let start = rest.len();
        while start - rest.len() < byte_len {
            string(rest)?;
            string(rest)?;
        }
        Some(())
    }
    let mut rest = data;
    match opcode {
        mcap::records::op::METADATA => string(&mut rest).and_then(|()| map(&mut rest)),
        mcap::records::op::CHANNEL => rest
            .get(4..)
            .map(|r| rest = r)
            .and_then(|()| string(&mut rest))
            .and_then(|()| string(&mut rest))
            .and_then(|()| map(&mut rest)),
        _ => Some(()),
    }
    .is_some()
}

/// The records of an uncompressed chunk record's body, `(opcode, data)` each, every
/// length checked against the chunk; an error for a compressed or corrupt chunk.
fn chunk_records(data: &[u8]) -> Result<Vec<(u8, &[u8])>, String> {
    let corrupt = || "a length field runs past the chunk (corrupt)".to_string();
    // message_start_time, message_end_time, uncompressed_size (u64), uncompressed_crc (u32)
    let rest = data.get(28..).ok_or_else(corrupt)?;
    let (n, rest) = rest.split_first_chunk::<4>().ok_or_else(corrupt)?;
    let n = usize::try_from(u32::from_le_bytes(*n)).map_err(|_| corrupt())?;
    let (compression, rest) = rest.split_at_checked(n).ok_or_else(corrupt)?;
    if !compression.is_empty() {
        return Err(format!(
            "compressed ({}): this build reads uncompressed logs",
            String::from_utf8_lossy(compression)
        ));
    }
    let (n, rest) = rest.split_first_chunk::<8>().ok_or_else(corrupt)?;
    let n = usize::try_from(u64::from_le_bytes(*n)).map_err(|_| corrupt())?;
    let mut rest = rest.get(..n).ok_or_else(corrupt)?;
    let mut records = Vec::new();
    while let Some((&opcode, tail)) = rest.split_first() {
        let (len, tail) = tail.split_first_chunk::<8>().ok_or_else(corrupt)?;
        let len = usize::try_from(u64::from_le_bytes(*len)).map_err(|_| corrupt())?;
        let (record, tail) = tail.split_at_checked(len).ok_or_else(corrupt)?;
        records.push((opcode, record));
        rest = tail;
    }
    Ok(records)
}

/// Longest MCAP record a flight log holds (the header with a large config is a few KiB): a
/// longer one is corruption, reported as such rather than read to the end of the file.
const MAX_MCAP_RECORD: usize = 64 << 20;

/// Reads a flight log: the header and the tick records (the JSON channel is skipped).
///
/// The file is read record by record from its start (the summary and footer are not
/// needed), so a log cut at any byte reads back up to its last whole record, with
/// [`LogContents::end`] saying where it ends. A file cut before its header is an error.
pub fn read_log(path: &Path) -> Result<LogContents, LogError> {
    let io = |source| LogError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(io)?;
    let file_bytes = file.metadata().map_err(io)?.len();
    read_log_from(BufReader::with_capacity(1 << 16, file), file_bytes, path)
}

/// [`read_log`] on a log held in memory (`path` names it in errors): the same reader, for
/// logs that did not come from a file and for the fuzz targets.
pub fn read_log_bytes(bytes: &[u8], path: &Path) -> Result<LogContents, LogError> {
    read_log_from(bytes, bytes.len() as u64, path)
}

/// [`read_log`] on `file_bytes` bytes from `input` (`path` names them in errors).
fn read_log_from<R: Read>(
    mut input: R,
    file_bytes: u64,
    path: &Path,
) -> Result<LogContents, LogError> {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let io = |source| LogError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mcap_error = |source| LogError::Mcap {
        path: path.to_path_buf(),
        source,
    };
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_record_length_limit(MAX_MCAP_RECORD)
            .with_emit_chunks(true),
    );
    let mut scan = LogScan {
        path,
        header: None,
        tick_channel: None,
        records: Vec::new(),
    };
    // Bytes handed to the reader. It asks for exactly what its next record needs and is
    // given no more, so when it yields a record, `fed` is where that record ends.
    let mut fed = 0u64;
    let mut last_end = 0u64;
    let mut footer = false;
    let end = loop {
        let Some(event) = reader.next_event() else {
            // Only after the closing magic.
            break if footer {
                LogEnd::Complete
            } else {
                LogEnd::Cut {
                    records: scan.records.len() as u64,
                    at_byte: last_end,
                    file_bytes,
                }
            };
        };
        match event {
            Ok(LinearReadEvent::ReadRequest(need)) => {
                let buf = reader.insert(need.min(1 << 16));
                let n = loop {
                    match input.read(buf) {
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                        other => break other.map_err(io)?,
                    }
                };
                reader.notify_read(n);
                fed += n as u64;
            }
            Ok(LinearReadEvent::Record { opcode, data }) => {
                use mcap::records::op;
                last_end = fed;
                // Only the records the log needs are parsed (the summary's indexes and
                // statistics are skipped), and only once their lengths are known to fit.
                match opcode {
                    op::FOOTER => footer = true,
                    // Logs of earlier builds are chunked (uncompressed): their records are
                    // walked here, each length checked against the chunk (mcap's reader
                    // subtracts an inner record's length from the chunk's unchecked).
                    op::CHUNK => {
                        let records = chunk_records(data)
                            .map_err(|m| scan.fmt(format!("chunk ending at byte {fed}: {m}")))?;
                        for (opcode, data) in records {
                            scan.raw(opcode, data, fed)?;
                        }
                    }
                    _ => scan.raw(opcode, data, fed)?,
                }
            }
            Err(mcap::McapError::UnexpectedEof) => {
                break LogEnd::Cut {
                    records: scan.records.len() as u64,
                    at_byte: last_end,
                    file_bytes,
                }
            }
            Err(e) => return Err(mcap_error(e)),
        }
    };
    let Some(header) = scan.header else {
        return Err(scan.fmt(match end {
            LogEnd::Complete => "no crossvs.header metadata record".into(),
            LogEnd::Cut { .. } => format!(
                "the file ends at byte {file_bytes}, before its crossvs.header record is whole \
                 (cut: a crash?)"
            ),
        }));
    };
    Ok(LogContents {
        header,
        records: scan.records,
        end,
    })
}

/// Writes a log with the given header and records (tools and tests; not real-time). Like
/// [`FlightLog::start`], it refuses a path that exists.
pub fn write_log(path: &Path, header: &LogHeader, records: &[TickRecord]) -> Result<(), LogError> {
    let file = create_new(path)?;
    let mut w = McapLogWriter::new(BufWriter::new(file), path, header)?;
    for r in records {
        w.write(r)?;
    }
    let (buffered, _) = w.finish()?;
    buffered
        .into_inner()
        .map_err(|e| LogError::Io {
            path: path.to_path_buf(),
            source: e.into_error(),
        })?
        .sync_all()
        .map_err(|source| LogError::Io {
            path: path.to_path_buf(),
            source,
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(tick: u64) -> TickRecord {
        let mut r = TickRecord {
            tick,
            now_ns: 1_000 + tick,
            has_frame: 1,
            ..TickRecord::default()
        };
        r.frame.sequence = 7;
        r.frame.keypoints[3] = Keypoint::detected(1.25, -0.0, 0.5);
        r.vehicle.position_m = [1.0, f64::MIN_POSITIVE, -3.5];
        r.outputs.command.frame = CommandFrame::Camera.code();
        r.outputs.command.linear_m_s = [0.1, 0.2, 0.3];
        r.outputs.world_from_camera = [1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0];
        r.delivery = Delivery {
            command_time_ns: 990 + tick,
            sent_ns: 1_100 + tick,
        };
        r
    }

    fn same_bits(a: &TickRecord, b: &TickRecord) -> bool {
        let (mut x, mut y) = ([0u8; RECORD_SIZE], [0u8; RECORD_SIZE]);
        a.encode(&mut x);
        b.encode(&mut y);
        x == y
    }

    #[test]
    fn record_round_trips_bit_exactly_including_nan() {
        let r = sample(3);
        let mut bytes = [0u8; RECORD_SIZE];
        r.encode(&mut bytes);
        let back = TickRecord::decode(&bytes).unwrap();
        assert!(same_bits(&r, &back));
        assert!(back.outputs.position_error_m.is_nan());
        assert_eq!(back.frame.keypoints[3], r.frame.keypoints[3]);
        assert!(TickRecord::decode(&bytes[1..]).is_none());
    }

    #[test]
    fn layout_table_matches_the_record_size() {
        let size = |t: &str| -> usize {
            match t {
                "u32" | "f32" => 4,
                "u64" | "f64" => 8,
                "BoundingBox" => 24,
                "[Keypoint; 16]" => 24 * 16,
                "[f64; 3]" => 24,
                "[f64; 4]" => 32,
                "[f64; 7]" => 56,
                t if t.starts_with("u32 ") => 4,
                other => panic!("unknown type {other}"),
            }
        };
        let total: usize = TICK_LAYOUT.iter().map(|(_, t)| size(t)).sum();
        assert_eq!(total, RECORD_SIZE);
    }

    /// A folder of its own for one test.
    fn scratch(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("crossvs-log-test-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn header() -> LogHeader {
        let mut model = firmware_core::category::EMPTY_KEYPOINT_SET;
        model[0] = Some(Point3::new(0.1, 0.2, 1.0 / 3.0));
        LogHeader::new(
            "rate_hz = 50\n".into(),
            "x.toml".into(),
            model,
            Pose::identity(),
        )
    }

    fn log_in_memory(records: &[TickRecord]) -> Vec<u8> {
        let path = Path::new("x.mcap");
        let mut w = McapLogWriter::new(std::io::Cursor::new(Vec::new()), path, &header()).unwrap();
        for r in records {
            w.write(r).unwrap();
        }
        w.finish().unwrap().0.into_inner()
    }

    /// Fuzzing regression (target `flightlog_read`, the input kept in
    /// `tests/fuzz_regressions/`): a metadata record whose string length field runs past the
    /// record made mcap's parser reserve that length (540 MB here, up to 4 GiB) first.
    #[test]
    fn a_length_field_past_its_record_is_refused_before_it_is_allocated() {
        let input = include_bytes!("../tests/fuzz_regressions/flightlog_read-string-length");
        let e = read_log_bytes(input, Path::new("x.mcap")).unwrap_err();
        assert!(e.to_string().contains("runs past the record"), "{e}");

        // The same corruption by hand, in the header's name, a metadata key and the tick
        // channel's topic: a format error each time.
        let good = log_in_memory(&[sample(0)]);
        assert!(read_log_bytes(&good, Path::new("x.mcap")).is_ok());
        for text in [HEADER_NAME, "format_version", TICK_TOPIC] {
            let mut needle = (text.len() as u32).to_le_bytes().to_vec();
            needle.extend_from_slice(text.as_bytes());
            let at = good
                .windows(needle.len())
                .position(|w| w == needle)
                .unwrap_or_else(|| panic!("{text} is in the log"));
            let mut bad = good.clone();
            bad[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
            let e = read_log_bytes(&bad, Path::new("x.mcap")).unwrap_err();
            assert!(
                matches!(e, LogError::Format { .. }) && e.to_string().contains("runs past"),
                "{text}: {e}"
            );
        }
    }

    fn op_message_with_len(len: u64) -> Vec<u8> {
        let mut v = vec![mcap::records::op::MESSAGE];
        v.extend_from_slice(&len.to_le_bytes());
        v.extend_from_slice(&[0u8; 22]);
        v
    }

    /// Fuzzing regression (target `flightlog_read`, the input kept in
    /// `tests/fuzz_regressions/`): a record inside an uncompressed chunk longer than the
    /// chunk overflowed mcap's count of the chunk's remaining bytes (a panic in builds with
    /// overflow checks, garbage records without).
    #[test]
    fn a_record_longer_than_its_chunk_is_an_error() {
        let input = include_bytes!("../tests/fuzz_regressions/flightlog_read-chunk-record-length");
        let e = read_log_bytes(input, Path::new("x.mcap")).unwrap_err();
        assert!(matches!(e, LogError::Format { .. }), "{e}");
        // A whole chunk whose inner record claims more bytes than the chunk holds.
        let mut chunk = vec![0u8; 28];
        chunk.extend_from_slice(&0u32.to_le_bytes()); // compression ""
        let inner = [op_message_with_len(1000)].concat();
        chunk.extend_from_slice(&(inner.len() as u64).to_le_bytes());
        chunk.extend_from_slice(&inner);
        assert!(chunk_records(&chunk)
            .unwrap_err()
            .contains("runs past the chunk"));
    }

    /// Fuzzing regression (target `flightlog_roundtrip`, input kept in
    /// `tests/fuzz_regressions/`): the telemetry of a record whose rejection counters sum
    /// past `u64::MAX` overflowed (a panic in debug builds) when the record was written.
    #[test]
    fn counters_at_their_limit_write_and_read_back() {
        let input =
            include_bytes!("../tests/fuzz_regressions/flightlog_roundtrip-counter-overflow");
        let r = TickRecord::decode(&input[1..1 + RECORD_SIZE]).unwrap();
        let mut big = sample(1);
        big.outputs.frames_rejected = u64::MAX;
        big.frames_rejected_host = 1;
        let bytes = log_in_memory(&[r, big]);
        let back = read_log_bytes(&bytes, Path::new("x.mcap")).unwrap();
        assert_eq!(back.records.len(), 2);
        assert!(same_bits(&back.records[0], &r) && same_bits(&back.records[1], &big));
        assert_eq!(crate::host::telemetry(&big).frames_rejected, u64::MAX);
    }

    fn push_all(log: &mut FlightLog, ticks: std::ops::Range<u64>) {
        for t in ticks {
            while !log.push(&sample(t)) {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
    }

    fn wait_written(log: &FlightLog, n: u64) {
        let start = Instant::now();
        while log.written() < n {
            assert!(
                start.elapsed() < Duration::from_secs(10),
                "{}",
                log.written()
            );
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    #[test]
    fn log_round_trips_header_and_records() {
        let dir = scratch("round-trip");
        let path = dir.join("t.mcap");
        let header = header();
        let mut log = FlightLog::start(&path, &header, 64).unwrap();
        push_all(&mut log, 0..500);
        let summary = log.finish().unwrap();
        assert_eq!(summary.records, 500);
        let back = read_log(&path).unwrap();
        assert_eq!(back.header, header);
        assert_eq!(back.end, LogEnd::Complete);
        assert_eq!(back.records.len(), 500);
        assert!(back
            .records
            .iter()
            .enumerate()
            .all(|(i, r)| same_bits(r, &sample(i as u64))));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// One top-level MCAP record, found from the framing alone (opcode, u64 length, body),
    /// independently of the reader under test.
    struct Framed {
        opcode: u8,
        end: usize,
        channel: Option<u16>,
        topic: Option<String>,
    }

    fn framing(bytes: &[u8]) -> Vec<Framed> {
        let mut at = mcap::MAGIC.len();
        let mut out = Vec::new();
        while at + 9 <= bytes.len() {
            let opcode = bytes[at];
            let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
            let body = &bytes[at + 9..at + 9 + len];
            let u16_at = |i: usize| u16::from_le_bytes([body[i], body[i + 1]]);
            let topic = (opcode == mcap::records::op::CHANNEL).then(|| {
                let n = u32::from_le_bytes(body[4..8].try_into().unwrap()) as usize;
                String::from_utf8(body[8..8 + n].to_vec()).unwrap()
            });
            let channel = matches!(
                opcode,
                mcap::records::op::CHANNEL | mcap::records::op::MESSAGE
            )
            .then(|| u16_at(0));
            at += 9 + len;
            out.push(Framed {
                opcode,
                end: at,
                channel,
                topic,
            });
            if opcode == mcap::records::op::FOOTER {
                break;
            }
        }
        out
    }

    #[test]
    fn a_log_cut_at_any_byte_reads_back_up_to_its_last_whole_record() {
        let dir = scratch("cut");
        let path = dir.join("full.mcap");
        let full: Vec<TickRecord> = (0..40).map(sample).collect();
        write_log(&path, &header(), &full).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let frames = framing(&bytes);
        let tick_channel = frames
            .iter()
            .find(|f| f.topic.as_deref() == Some(TICK_TOPIC))
            .and_then(|f| f.channel)
            .unwrap();
        let is_tick =
            |f: &Framed| f.opcode == mcap::records::op::MESSAGE && f.channel == Some(tick_channel);
        assert_eq!(frames.iter().filter(|f| is_tick(f)).count(), full.len());
        let header_end = frames
            .iter()
            .find(|f| f.opcode == mcap::records::op::METADATA)
            .unwrap()
            .end;

        // Every k-th byte, and each record's end with the bytes either side of it. k = 1:
        // every byte (66,801 cuts of the 66,800-byte log, about 2.5 s in a debug build).
        let k = 1;
        let mut cuts: Vec<usize> = (0..=bytes.len()).step_by(k).collect();
        for f in &frames {
            cuts.extend([f.end - 1, f.end, f.end + 1]);
        }
        cuts.extend([bytes.len() - 1, bytes.len()]);
        cuts.retain(|&c| c <= bytes.len());
        cuts.sort_unstable();
        cuts.dedup();

        let mut previous = 0;
        for &cut in &cuts {
            let got = read_log_from(&bytes[..cut], cut as u64, &path);
            if cut < header_end {
                let e = got.unwrap_err().to_string();
                assert!(e.contains("full.mcap"), "cut {cut}: {e}");
                continue;
            }
            let got = got.unwrap_or_else(|e| panic!("cut {cut}: {e}"));
            let whole: Vec<&Framed> = frames.iter().filter(|f| f.end <= cut).collect();
            let n = whole.iter().filter(|f| is_tick(f)).count();
            assert_eq!(got.records.len(), n, "cut {cut}");
            assert!(n >= previous, "cut {cut}: {n} records after {previous}");
            previous = n;
            assert!(got.records.iter().zip(&full).all(|(a, b)| same_bits(a, b)));
            if cut == bytes.len() {
                assert_eq!(got.end, LogEnd::Complete);
                assert_eq!(n, full.len());
            } else {
                let at_byte = whole.last().unwrap().end as u64;
                assert_eq!(
                    got.end,
                    LogEnd::Cut {
                        records: n as u64,
                        at_byte,
                        file_bytes: cut as u64
                    },
                    "cut {cut}"
                );
                let text = got.end.to_string();
                let expect = if at_byte < cut as u64 {
                    "cut mid-record"
                } else {
                    "cut between records"
                };
                assert!(
                    text.starts_with(&format!("log ends after record {n} at byte {at_byte}: "))
                        && text.contains(expect),
                    "{text}"
                );
            }
        }
        assert_eq!(previous, full.len());
        eprintln!(
            "{} cut positions checked in a {}-byte log of {} records",
            cuts.len(),
            bytes.len(),
            full.len()
        );

        // The same through files, as `replay` and `log-stats` read them.
        let tick_ends: Vec<usize> = frames
            .iter()
            .filter(|f| is_tick(f))
            .map(|f| f.end)
            .collect();
        let cut = tick_ends[20] + 5;
        let cut_path = dir.join("cut.mcap");
        std::fs::write(&cut_path, &bytes[..cut]).unwrap();
        let got = read_log(&cut_path).unwrap();
        assert_eq!(got.records.len(), 21);
        assert!(got.end.to_string().contains("cut mid-record (a crash?)"));
        let short = dir.join("short.mcap");
        std::fs::write(&short, &bytes[..header_end - 1]).unwrap();
        let e = read_log(&short).unwrap_err().to_string();
        assert!(
            e.contains("short.mcap") && e.contains("before its crossvs.header"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_second_writer_on_the_same_path_is_refused_and_the_first_log_stays_intact() {
        let dir = scratch("second-writer");
        let path = dir.join("flight.mcap");
        let mut first = FlightLog::start(&path, &header(), 64).unwrap();
        push_all(&mut first, 0..100);

        let e = FlightLog::start(&path, &header(), 64).err().unwrap();
        assert!(
            matches!(&e, LogError::Exists { path: p } if *p == path),
            "{e}"
        );
        let text = e.to_string();
        assert!(
            text.contains(&path.display().to_string()) && text.contains("never overwritten"),
            "{text}"
        );
        assert!(matches!(
            write_log(&path, &header(), &[sample(0)]),
            Err(LogError::Exists { .. })
        ));

        // A default name instead: the next free one.
        let mut second = FlightLog::start_at_free_name(&path, &header(), 64).unwrap();
        assert_eq!(second.path(), dir.join("flight-2.mcap"));
        assert_eq!(free_name(&path).unwrap(), dir.join("flight-3.mcap"));
        push_all(&mut second, 0..10);
        push_all(&mut first, 100..200);
        assert_eq!(second.finish().unwrap().records, 10);
        assert_eq!(first.finish().unwrap().records, 200);

        let back = read_log(&path).unwrap();
        assert_eq!(back.end, LogEnd::Complete);
        assert_eq!(back.records.len(), 200);
        assert!(back
            .records
            .iter()
            .enumerate()
            .all(|(i, r)| same_bits(r, &sample(i as u64))));
        assert_eq!(
            read_log(&dir.join("flight-2.mcap")).unwrap().records.len(),
            10
        );

        // A file that is not a log is not touched either.
        let other = dir.join("notes.txt");
        std::fs::write(&other, b"keep me").unwrap();
        assert!(FlightLog::start(&other, &header(), 8).is_err());
        assert_eq!(std::fs::read(&other).unwrap(), b"keep me");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn records_written_are_readable_while_the_writer_runs() {
        let dir = scratch("written");
        let path = dir.join("flight.mcap");
        let mut log = FlightLog::start(&path, &header(), 64).unwrap();
        assert_eq!(log.written(), 0);
        // The header alone is on disk from the start.
        let back = read_log(&path).unwrap();
        assert_eq!((back.records.len(), back.end.is_complete()), (0, false));
        for n in [1u64, 37, 150] {
            let from = log.written();
            push_all(&mut log, from..n);
            wait_written(&log, n);
            // As a reader sees the file if this process died now.
            let back = read_log(&path).unwrap();
            assert_eq!(back.records.len() as u64, n);
            assert!(
                back.end.to_string().contains("cut between records"),
                "{}",
                back.end
            );
        }
        assert_eq!(log.finish().unwrap().records, 150);
        assert!(read_log(&path).unwrap().end.is_complete());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_chunked_log_of_an_earlier_build_still_reads() {
        let dir = scratch("chunked");
        let path = dir.join("old.mcap");
        let header = header();
        let mut w = mcap::WriteOptions::new()
            .compression(None)
            .profile("crossvs")
            .create(BufWriter::new(File::create(&path).unwrap()))
            .unwrap();
        w.write_metadata(&mcap::records::Metadata {
            name: HEADER_NAME.to_string(),
            metadata: header.to_metadata(),
        })
        .unwrap();
        let schema = w
            .add_schema("crossvs/TickRecord/v1", "crossvs-layout", b"")
            .unwrap();
        let channel = w
            .add_channel(schema, TICK_TOPIC, TICK_ENCODING, &BTreeMap::new())
            .unwrap();
        let mut buf = [0u8; RECORD_SIZE];
        for t in 0..30 {
            sample(t).encode(&mut buf);
            let h = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: t as u32,
                log_time: t,
                publish_time: t,
            };
            w.write_to_known_channel(&h, &buf).unwrap();
        }
        w.finish().unwrap();
        drop(w);
        let back = read_log(&path).unwrap();
        assert_eq!((back.records.len(), back.end), (30, LogEnd::Complete));
        assert_eq!(back.header, header);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
