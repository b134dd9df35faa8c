//! The ticks file (`tests/data/reference.ticks`): the log's tick records, byte for byte as
//! its `crossvs/tick` channel holds them, decoded here into what the core takes and what it
//! gave. The layout is `crossvs_servo::flightlog::TICK_LAYOUT`: little-endian fields, no
//! padding; the record size in the file's header is checked against [`RECORD_SIZE`].

use shm_schemas::{
    BoundingBox, Keypoint, KeypointFrame, VehicleState, VelocityCommand, MAX_KEYPOINTS,
};

/// Bytes of one record: host fields, frame, vehicle state, outputs, delivery.
pub const RECORD_SIZE: usize = 12 * 8 - 2 * 4
    + 72
    + 24 * MAX_KEYPOINTS
    + 16
    + 8 * 13
    + 64
    + 4 * 2
    + 8
    + 4 * 4
    + 8 * 14
    + 8 * 4
    + 8 * 3
    + 16;

/// First bytes of a ticks file.
pub const MAGIC: &[u8; 8] = b"CVSTICK1";

/// The core's outputs of one tick as the log holds them.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Outputs {
    /// The command.
    pub command: VelocityCommand,
    /// `ServoState as u32`.
    pub state: u32,
    /// `HoldReason as u32`.
    pub hold_reason: u32,
    /// The frame processed (`u64::MAX`: none).
    pub processed_frame: u64,
    /// Usable keypoints.
    pub keypoints_used: u32,
    /// Map points.
    pub map_points: u32,
    /// `AlignmentMethod as u32` (0: none).
    pub alignment: u32,
    /// Bit 0: camera pose valid; bit 1: desired pose valid.
    pub pose_flags: u32,
    /// Estimated camera pose: x, y, z, w, i, j, k.
    pub world_from_camera: [f64; 7],
    /// Induced desired camera pose, same layout.
    pub world_from_desired: [f64; 7],
    /// Position, rotation and yaw errors, reprojection RMS.
    pub errors: [f64; 4],
    /// Frames rejected, stale ticks, tracking failures.
    pub counters: [u64; 3],
}

/// One tick: the core's inputs and its logged outputs.
#[derive(Clone, Copy, Debug, Default)]
pub struct Tick {
    /// Tick number.
    pub tick: u64,
    /// `TickInput::now_ns`.
    pub now_ns: u64,
    /// Whether the core was given the frame.
    pub has_frame: bool,
    /// The frame.
    pub frame: KeypointFrame,
    /// The vehicle state.
    pub vehicle: VehicleState,
    /// What the core gave.
    pub logged: Outputs,
}

/// Why a ticks file cannot be read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TicksError {
    /// Not a ticks file.
    BadMagic,
    /// Its records are not this layout's size.
    RecordSize(u32),
    /// Shorter than its header says.
    Truncated,
}

/// The records of a ticks file, checked and counted.
pub struct Ticks<'a> {
    records: &'a [u8],
    count: usize,
}

impl<'a> Ticks<'a> {
    /// Checks the header and the length.
    pub fn new(file: &'a [u8]) -> Result<Self, TicksError> {
        let mut d = Dec { buf: file, at: 0 };
        if d.bytes::<8>() != *MAGIC || file.len() < 16 {
            return Err(TicksError::BadMagic);
        }
        let count = d.u32() as usize;
        let size = d.u32();
        if size as usize != RECORD_SIZE {
            return Err(TicksError::RecordSize(size));
        }
        let records = file.get(16..).ok_or(TicksError::Truncated)?;
        if records.len() < count * RECORD_SIZE {
            return Err(TicksError::Truncated);
        }
        Ok(Self { records, count })
    }

    /// Number of records.
    pub fn len(&self) -> usize {
        self.count
    }

    /// The records in order.
    pub fn iter(&self) -> impl Iterator<Item = Tick> + 'a {
        self.records
            .chunks_exact(RECORD_SIZE)
            .take(self.count)
            .map(decode)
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
        f32::from_bits(self.u32())
    }
    fn f64(&mut self) -> f64 {
        f64::from_bits(self.u64())
    }
    fn f64s<const N: usize>(&mut self) -> [f64; N] {
        core::array::from_fn(|_| self.f64())
    }
}

fn decode(record: &[u8]) -> Tick {
    let mut d = Dec { buf: record, at: 0 };
    let tick = d.u64();
    let now_ns = d.u64();
    // The host's timings (deadline, wake-up latency, previous work, core time): not inputs.
    let _ = (d.u64(), d.u64(), d.u64(), d.u64());
    let has_frame = d.u32() == 1;
    // Link flags and the host's counters: not inputs either.
    let _ = (d.u32(), d.u64(), d.u64(), d.u64(), d.u64());
    let mut frame = KeypointFrame {
        schema_version: d.u32(),
        camera_id: d.u32(),
        sequence: d.u64(),
        capture_time_ns: d.u64(),
        publish_time_ns: d.u64(),
        image_width_px: d.u32(),
        image_height_px: d.u32(),
        keypoint_count: d.u32(),
        reserved: d.u32(),
        bbox: BoundingBox {
            x_min_px: d.f32(),
            y_min_px: d.f32(),
            x_max_px: d.f32(),
            y_max_px: d.f32(),
            score: d.f32(),
            valid: d.u32(),
        },
        ..KeypointFrame::default()
    };
    for k in frame.keypoints.iter_mut() {
        *k = Keypoint {
            u_px: d.f64(),
            v_px: d.f64(),
            confidence: d.f32(),
            flags: d.u32(),
        };
    }
    let vehicle = VehicleState {
        time_ns: d.u64(),
        flags: d.u32(),
        battery_percent: d.u32(),
        position_m: d.f64s(),
        orientation_wxyz: d.f64s(),
        velocity_m_s: d.f64s(),
        angular_velocity_rad_s: d.f64s(),
    };
    let logged = Outputs {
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
        errors: d.f64s(),
        counters: [d.u64(), d.u64(), d.u64()],
    };
    Tick {
        tick,
        now_ns,
        has_frame,
        frame,
        vehicle,
        logged,
    }
}
