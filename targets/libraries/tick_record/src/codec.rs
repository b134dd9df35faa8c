//! [`TickRecord`] as fixed-size little-endian bytes, field by field in the order of
//! [`TICK_LAYOUT`], bit-exact for every float (NaN included).

use shm_schemas::{
    BoundingBox, Keypoint, KeypointFrame, VehicleState, VelocityCommand, MAX_KEYPOINTS,
};

use crate::outputs::{CoreOutputs, Delivery};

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
    ("out.guidance", "u32"),
    ("out.alignment_uncertainty", "f64"),
    ("out.filtered_position_error_m", "f64"),
    ("out.position_error_spread_m", "f64"),
    ("out.converged_threshold_m", "f64"),
    ("out.standoff_distance_m", "f64"),
    ("out.standoff_radius_m", "f64"),
    ("delivery.command_time_ns", "u64"),
    ("delivery.sent_ns", "u64"),
];

/// Bytes of one encoded [`TickRecord`].
pub const RECORD_SIZE: usize = 12 * 8 - 2 * 4 // host fields (6 u64, 2 u32, 4 u64)
    + 72 + 24 * MAX_KEYPOINTS // frame
    + 16 + 8 * 13 // vehicle
    + 64 // command
    + 4 * 2 + 8 + 4 * 4 + 8 * 14 + 8 * 4 + 8 * 3 // rest of the outputs
    + 4 + 8 * 6 // the outputs' diagnostics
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
        e.u32(o.guidance);
        e.f64(o.alignment_uncertainty);
        e.f64(o.filtered_position_error_m);
        e.f64(o.position_error_spread_m);
        e.f64(o.converged_threshold_m);
        e.f64(o.standoff_distance_m);
        e.f64(o.standoff_radius_m);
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
            guidance: d.u32(),
            alignment_uncertainty: d.f64(),
            filtered_position_error_m: d.f64(),
            position_error_spread_m: d.f64(),
            converged_threshold_m: d.f64(),
            standoff_distance_m: d.f64(),
            standoff_radius_m: d.f64(),
        };
        r.delivery = Delivery {
            command_time_ns: d.u64(),
            sent_ns: d.u64(),
        };
        (d.at == RECORD_SIZE).then_some(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Bytes of a `TICK_LAYOUT` type, read from its text.
    fn type_size(t: &str) -> usize {
        let scalar = |s: &str| match s.split_whitespace().next() {
            Some("u32" | "f32") => 4,
            Some("u64" | "f64") => 8,
            Some("BoundingBox") => 5 * 4 + 4,
            Some("Keypoint") => 8 + 8 + 4 + 4,
            other => panic!("unknown type {other:?}"),
        };
        match t.strip_prefix('[').and_then(|r| r.strip_suffix(']')) {
            Some(array) => {
                let (elem, n) = array.split_once(';').unwrap();
                scalar(elem) * n.trim().parse::<usize>().unwrap()
            }
            None => scalar(t),
        }
    }

    #[test]
    fn the_layout_text_adds_up_to_the_record_size() {
        let total: usize = TICK_LAYOUT.iter().map(|(_, t)| type_size(t)).sum();
        assert_eq!(total, RECORD_SIZE);
        assert!(TICK_LAYOUT
            .iter()
            .any(|(n, t)| *n == "frame.keypoints" && type_size(t) == 24 * MAX_KEYPOINTS));
    }

    /// A record whose every field holds a value no other field holds.
    fn distinct_record() -> TickRecord {
        let mut next = 0u64;
        let mut n = || {
            next += 1;
            next
        };
        let mut r = TickRecord {
            tick: n(),
            now_ns: n(),
            deadline_ns: n(),
            wake_latency_ns: n(),
            previous_work_ns: n(),
            core_ns: n(),
            has_frame: n() as u32,
            link_flags: n() as u32,
            frames_received: n(),
            frames_rejected_host: n(),
            overruns: n(),
            skipped: n(),
            ..TickRecord::default()
        };
        r.frame.sequence = n();
        r.frame.bbox.score = n() as f32 + 0.5;
        for k in r.frame.keypoints.iter_mut() {
            k.u_px = n() as f64 + 0.25;
            k.v_px = -(n() as f64);
            k.confidence = n() as f32 / 7.0;
            k.flags = n() as u32;
        }
        r.vehicle.position_m = [n() as f64, n() as f64, n() as f64];
        r.outputs.command.angular_rad_s[2] = n() as f64 * 1e-3;
        r.outputs.world_from_desired[6] = -(n() as f64);
        r.outputs.tracking_failures = n();
        r.outputs.guidance = n() as u32;
        r.outputs.standoff_radius_m = n() as f64 + 0.5;
        r.delivery.sent_ns = n();
        r
    }

    #[test]
    fn records_round_trip_bit_for_bit() {
        let mut r = distinct_record();
        // A NaN with payload bits and a negative zero keep their bits.
        r.outputs.position_error_m = f64::from_bits(0x7ff8_dead_beef_0001);
        r.outputs.yaw_error_rad = -0.0;
        let mut bytes = [0u8; RECORD_SIZE];
        r.encode(&mut bytes);
        let back = TickRecord::decode(&bytes).expect("a record of the right length");
        assert_eq!(
            back.outputs.position_error_m.to_bits(),
            0x7ff8_dead_beef_0001
        );
        assert_eq!(back.outputs.yaw_error_rad.to_bits(), (-0.0f64).to_bits());
        let mut again = [0u8; RECORD_SIZE];
        back.encode(&mut again);
        assert_eq!(bytes, again);
        // Field by field, where NaN (the default errors) does not get in the way of `==`.
        let mut a = back;
        let mut b = r;
        for o in [&mut a.outputs, &mut b.outputs] {
            o.position_error_m = 0.0;
            o.rotation_error_rad = 0.0;
            o.reprojection_rms_px = 0.0;
            o.alignment_uncertainty = 0.0;
            o.filtered_position_error_m = 0.0;
            o.position_error_spread_m = 0.0;
            o.converged_threshold_m = 0.0;
            o.standoff_distance_m = 0.0;
        }
        assert_eq!(a, b);
    }

    #[test]
    fn the_first_and_last_fields_sit_at_the_ends() {
        let r = distinct_record();
        let mut bytes = [0u8; RECORD_SIZE];
        r.encode(&mut bytes);
        assert_eq!(bytes[..8], r.tick.to_le_bytes());
        assert_eq!(bytes[RECORD_SIZE - 8..], r.delivery.sent_ns.to_le_bytes());
    }

    #[test]
    fn a_record_of_another_length_is_refused() {
        let bytes = [0u8; RECORD_SIZE + 1];
        assert!(TickRecord::decode(&bytes).is_none());
        assert!(TickRecord::decode(&bytes[..RECORD_SIZE - 1]).is_none());
        assert!(TickRecord::decode(&bytes[..RECORD_SIZE]).is_some());
    }
}
