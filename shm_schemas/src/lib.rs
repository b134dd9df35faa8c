#![no_std]
#![doc = include_str!("../README.md")]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

use core::fmt;

// The derive names the trait unqualified.
#[cfg(feature = "iceoryx2")]
use iceoryx2::prelude::ZeroCopySend;

use bytemuck::{Pod, Zeroable};

/// Re-exported so that users of [`ShmMessage`] need no dependency of their own.
pub use bytemuck;

/// Version of every message layout in this crate; bumped on any layout change.
// Still 1 after `VelocityCommand::frame` became a `u32`: the bytes are those of the former
// `repr(C)` enum (4 bytes, 0 body, 1 camera), so old and new binaries read each other.
pub const SCHEMA_VERSION: u32 = 1;
/// Keypoint slots in a [`KeypointFrame`]; the car category uses 14.
pub const MAX_KEYPOINTS: usize = 16;

/// iceoryx2 service carrying [`KeypointFrame`]s from perception to the servo.
pub const KEYPOINTS_SERVICE: &str = "crossvs/keypoints";
/// iceoryx2 service carrying [`Telemetry`] from the servo.
pub const TELEMETRY_SERVICE: &str = "crossvs/telemetry";
/// iceoryx2 service carrying the simulated vehicle's true pose ([`GroundTruthPose`]).
pub const GROUND_TRUTH_SERVICE: &str = "crossvs/sim/ground_truth";
/// iceoryx2 service carrying [`VelocityCommand`]s to a simulated vehicle.
pub const VELOCITY_COMMAND_SERVICE: &str = "crossvs/velocity_command";
/// iceoryx2 service carrying [`VehicleState`]s from a simulated vehicle.
pub const VEHICLE_STATE_SERVICE: &str = "crossvs/vehicle_state";
/// iceoryx2 service carrying [`CameraFrame`]s (camera images) to perception.
pub const FRAMES_SERVICE: &str = "crossvs/frames";

/// Bits of [`Keypoint::flags`]. A reader tests only the bits it knows; other bits are
/// ignored (room for new ones without a schema change).
pub mod keypoint_flags {
    /// The detector reported this keypoint (its coordinates are meaningful).
    pub const DETECTED: u32 = 1 << 0;
    /// Confidence is below the perception's threshold: reported, not trusted.
    pub const LOW_CONFIDENCE: u32 = 1 << 1;
}

/// One semantic keypoint in full-image pixel coordinates (distorted, as captured).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default, Pod, Zeroable)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(iceoryx2::prelude::ZeroCopySend),
    type_name("crossvs/Keypoint/v1")
)]
pub struct Keypoint {
    /// Column, pixels, 0 at the left edge of the image.
    pub u_px: f64,
    /// Row, pixels, 0 at the top edge of the image.
    pub v_px: f64,
    /// Detector confidence in [0, 1].
    pub confidence: f32,
    /// [`keypoint_flags`] bits.
    pub flags: u32,
}

impl Keypoint {
    /// A detected keypoint.
    pub const fn detected(u_px: f64, v_px: f64, confidence: f32) -> Self {
        Self {
            u_px,
            v_px,
            confidence,
            flags: keypoint_flags::DETECTED,
        }
    }

    /// True when the detector reported the keypoint and did not flag it as low confidence.
    pub const fn is_usable(&self) -> bool {
        self.flags & keypoint_flags::DETECTED != 0
            && self.flags & keypoint_flags::LOW_CONFIDENCE == 0
    }
}

/// Axis-aligned box around the object, pixels.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default, Pod, Zeroable)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(iceoryx2::prelude::ZeroCopySend),
    type_name("crossvs/BoundingBox/v1")
)]
pub struct BoundingBox {
    /// Left edge, pixels.
    pub x_min_px: f32,
    /// Top edge, pixels.
    pub y_min_px: f32,
    /// Right edge, pixels.
    pub x_max_px: f32,
    /// Bottom edge, pixels.
    pub y_max_px: f32,
    /// Detector score in [0, 1].
    pub score: f32,
    /// 1 when the box is present, 0 when the frame carries none.
    pub valid: u32,
}

/// The keypoints perception found in one camera frame.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(iceoryx2::prelude::ZeroCopySend),
    type_name("crossvs/KeypointFrame/v1")
)]
pub struct KeypointFrame {
    /// Must equal [`SCHEMA_VERSION`].
    pub schema_version: u32,
    /// Which camera took the frame.
    pub camera_id: u32,
    /// Increases by one per published frame; a restarted publisher starts again at 0.
    pub sequence: u64,
    /// When the image was exposed, monotonic nanoseconds (CLOCK_MONOTONIC).
    pub capture_time_ns: u64,
    /// When the frame was published, monotonic nanoseconds (CLOCK_MONOTONIC).
    pub publish_time_ns: u64,
    /// Image width, pixels.
    pub image_width_px: u32,
    /// Image height, pixels.
    pub image_height_px: u32,
    /// Number of meaningful entries at the start of `keypoints`.
    pub keypoint_count: u32,
    /// Zero; keeps the layout explicit.
    pub reserved: u32,
    /// The detector's box, if any.
    pub bbox: BoundingBox,
    /// Keypoints in the category's order (`keypoints[i]` is keypoint i).
    pub keypoints: [Keypoint; MAX_KEYPOINTS],
}

impl Default for KeypointFrame {
    fn default() -> Self {
        Self {
            schema_version: SCHEMA_VERSION,
            camera_id: 0,
            sequence: 0,
            capture_time_ns: 0,
            publish_time_ns: 0,
            image_width_px: 0,
            image_height_px: 0,
            keypoint_count: 0,
            reserved: 0,
            bbox: BoundingBox::default(),
            keypoints: [Keypoint::default(); MAX_KEYPOINTS],
        }
    }
}

/// Why a [`KeypointFrame`] was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KeypointFrameError {
    /// `schema_version` is not [`SCHEMA_VERSION`].
    WrongSchemaVersion {
        /// The version the frame carries.
        found: u32,
    },
    /// `keypoint_count` exceeds [`MAX_KEYPOINTS`].
    TooManyKeypoints {
        /// The count the frame carries.
        count: u32,
    },
    /// Image width or height is zero.
    EmptyImage,
    /// `bbox.valid` is neither 0 nor 1.
    BadBoxFlag {
        /// The value found.
        value: u32,
    },
    /// A detected keypoint has a NaN or infinite coordinate or confidence.
    NonFinite {
        /// Keypoint index.
        index: u8,
    },
    /// A detected keypoint lies outside the image.
    OutsideImage {
        /// Keypoint index.
        index: u8,
    },
    /// A detected keypoint's confidence is outside [0, 1].
    ConfidenceOutOfRange {
        /// Keypoint index.
        index: u8,
    },
    /// Published before it was captured.
    PublishedBeforeCapture,
    /// Captured before the previously accepted frame.
    TimeWentBackwards {
        /// Capture time of the previously accepted frame.
        previous_ns: u64,
        /// Capture time of this frame.
        found_ns: u64,
    },
}

impl fmt::Display for KeypointFrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::WrongSchemaVersion { found } => {
                write!(f, "schema version {found}, expected {SCHEMA_VERSION}")
            }
            Self::TooManyKeypoints { count } => {
                write!(f, "{count} keypoints, at most {MAX_KEYPOINTS}")
            }
            Self::EmptyImage => f.write_str("image width or height is zero"),
            Self::BadBoxFlag { value } => {
                write!(f, "bounding box flag {value}, expected 0 or 1")
            }
            Self::NonFinite { index } => write!(f, "keypoint {index} is not finite"),
            Self::OutsideImage { index } => write!(f, "keypoint {index} lies outside the image"),
            Self::ConfidenceOutOfRange { index } => {
                write!(f, "keypoint {index} has a confidence outside [0, 1]")
            }
            Self::PublishedBeforeCapture => f.write_str("published before it was captured"),
            Self::TimeWentBackwards {
                previous_ns,
                found_ns,
            } => write!(
                f,
                "capture time {found_ns} ns is before the previous frame's {previous_ns} ns"
            ),
        }
    }
}

impl core::error::Error for KeypointFrameError {}

impl KeypointFrame {
    /// The meaningful keypoints (`keypoint_count` clamped to [`MAX_KEYPOINTS`]).
    pub fn keypoints(&self) -> &[Keypoint] {
        let count = (self.keypoint_count as usize).min(MAX_KEYPOINTS);
        &self.keypoints[..count]
    }

    /// Checks the frame on its own and against the capture time of the previously accepted
    /// frame (`previous_capture_ns`). Keypoints without the DETECTED flag are not checked:
    /// their coordinates carry no meaning.
    pub fn validate(&self, previous_capture_ns: Option<u64>) -> Result<(), KeypointFrameError> {
        if self.schema_version != SCHEMA_VERSION {
            return Err(KeypointFrameError::WrongSchemaVersion {
                found: self.schema_version,
            });
        }
        if self.keypoint_count as usize > MAX_KEYPOINTS {
            return Err(KeypointFrameError::TooManyKeypoints {
                count: self.keypoint_count,
            });
        }
        if self.image_width_px == 0 || self.image_height_px == 0 {
            return Err(KeypointFrameError::EmptyImage);
        }
        if self.bbox.valid > 1 {
            return Err(KeypointFrameError::BadBoxFlag {
                value: self.bbox.valid,
            });
        }
        if self.publish_time_ns < self.capture_time_ns {
            return Err(KeypointFrameError::PublishedBeforeCapture);
        }
        if let Some(previous_ns) = previous_capture_ns {
            if self.capture_time_ns < previous_ns {
                return Err(KeypointFrameError::TimeWentBackwards {
                    previous_ns,
                    found_ns: self.capture_time_ns,
                });
            }
        }
        let width = self.image_width_px as f64;
        let height = self.image_height_px as f64;
        for (i, kp) in self.keypoints().iter().enumerate() {
            if kp.flags & keypoint_flags::DETECTED == 0 {
                continue;
            }
            let index = i as u8;
            if !kp.u_px.is_finite() || !kp.v_px.is_finite() || !kp.confidence.is_finite() {
                return Err(KeypointFrameError::NonFinite { index });
            }
            if kp.u_px < 0.0 || kp.v_px < 0.0 || kp.u_px > width || kp.v_px > height {
                return Err(KeypointFrameError::OutsideImage { index });
            }
            if !(0.0..=1.0).contains(&kp.confidence) {
                return Err(KeypointFrameError::ConfidenceOutOfRange { index });
            }
        }
        Ok(())
    }
}

/// The vehicle's odometry: where it thinks it is, in its odometry (world) frame.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(iceoryx2::prelude::ZeroCopySend),
    type_name("crossvs/VehicleState/v1")
)]
pub struct VehicleState {
    /// When the state was measured, monotonic nanoseconds.
    pub time_ns: u64,
    /// [`vehicle_flags`] bits.
    pub flags: u32,
    /// Battery charge, percent (0 when unknown).
    pub battery_percent: u32,
    /// Body origin in the odometry frame (FLU at take-off), metres.
    pub position_m: [f64; 3],
    /// Body orientation in the odometry frame, unit quaternion `[w, x, y, z]`.
    pub orientation_wxyz: [f64; 4],
    /// Body velocity in the odometry frame, m/s.
    pub velocity_m_s: [f64; 3],
    /// Body angular velocity in the body frame, rad/s.
    pub angular_velocity_rad_s: [f64; 3],
}

impl Default for VehicleState {
    fn default() -> Self {
        Self {
            time_ns: 0,
            flags: 0,
            battery_percent: 0,
            position_m: [0.0; 3],
            orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
            velocity_m_s: [0.0; 3],
            angular_velocity_rad_s: [0.0; 3],
        }
    }
}

/// Bits of [`VehicleState::flags`]. A reader tests only the bits it knows; other bits are
/// ignored.
pub mod vehicle_flags {
    /// Position and orientation are valid.
    pub const POSE_VALID: u32 = 1 << 0;
    /// The vehicle is airborne and accepts velocity commands.
    pub const FLYING: u32 = 1 << 1;
    /// The link to the vehicle is up.
    pub const LINK_UP: u32 = 1 << 2;
}

/// Frame a [`VelocityCommand`] is expressed in. Not itself a shared-memory type: the
/// message carries it as a `u32` ([`VelocityCommand::frame`]), since another process (or a
/// bit flip) can write any value there and an unknown enum discriminant would be undefined
/// behaviour in the reader. Decode with [`CommandFrame::try_from`].
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum CommandFrame {
    /// Body frame (FLU); only `linear_m_s` and `angular_rad_s[2]` (yaw rate) are used:
    /// the 4-DOF quadcopter command.
    #[default]
    Body = 0,
    /// Camera frame (x right, y down, z optical axis): a full 6-DOF twist.
    Camera = 1,
}

impl CommandFrame {
    /// The value [`VelocityCommand::frame`] carries for this frame.
    pub const fn code(self) -> u32 {
        self as u32
    }

    /// Readable name of a raw [`VelocityCommand::frame`] value (`"unknown"` for any other).
    pub const fn name_of(code: u32) -> &'static str {
        match code {
            0 => "body",
            1 => "camera",
            _ => "unknown",
        }
    }
}

impl From<CommandFrame> for u32 {
    fn from(frame: CommandFrame) -> Self {
        frame.code()
    }
}

// `command.frame == CommandFrame::Body` reads as before the field became a `u32`; an
// unknown value equals no frame.
impl PartialEq<CommandFrame> for u32 {
    fn eq(&self, frame: &CommandFrame) -> bool {
        *self == frame.code()
    }
}

impl PartialEq<u32> for CommandFrame {
    fn eq(&self, code: &u32) -> bool {
        self.code() == *code
    }
}

/// A [`VelocityCommand::frame`] value that names no [`CommandFrame`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UnknownCommandFrame {
    /// The value found.
    pub value: u32,
}

impl fmt::Display for UnknownCommandFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "unknown velocity command frame {} (0 body, 1 camera)",
            self.value
        )
    }
}

impl core::error::Error for UnknownCommandFrame {}

impl TryFrom<u32> for CommandFrame {
    type Error = UnknownCommandFrame;

    fn try_from(value: u32) -> Result<Self, Self::Error> {
        match value {
            0 => Ok(Self::Body),
            1 => Ok(Self::Camera),
            _ => Err(UnknownCommandFrame { value }),
        }
    }
}

/// Why a [`VelocityCommand`] was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VelocityCommandError {
    /// `frame` names no [`CommandFrame`].
    UnknownFrame(UnknownCommandFrame),
    /// `hold` is neither 0 nor 1.
    BadHoldFlag {
        /// The value found.
        value: u32,
    },
    /// A velocity component is NaN or infinite.
    NonFinite,
}

impl fmt::Display for VelocityCommandError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::UnknownFrame(e) => e.fmt(f),
            Self::BadHoldFlag { value } => {
                write!(f, "velocity command hold flag {value}, expected 0 or 1")
            }
            Self::NonFinite => f.write_str("velocity command is not finite"),
        }
    }
}

impl core::error::Error for VelocityCommandError {}

impl From<UnknownCommandFrame> for VelocityCommandError {
    fn from(e: UnknownCommandFrame) -> Self {
        Self::UnknownFrame(e)
    }
}

/// Why a vehicle refuses a command ([`VelocityCommand::check_for`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CommandRefusal {
    /// The command is in a frame this vehicle does not take.
    WrongFrame {
        /// The frame this vehicle takes.
        expected: CommandFrame,
        /// The command's `frame` value, which may name no frame.
        found: u32,
    },
    /// A component is NaN or infinite.
    NonFinite,
}

impl fmt::Display for CommandRefusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::WrongFrame { expected, found } => write!(
                f,
                "this vehicle takes {expected:?}-frame commands, got frame {found}"
            ),
            Self::NonFinite => f.write_str("the command is not finite"),
        }
    }
}

impl core::error::Error for CommandRefusal {}

/// A velocity set-point for the vehicle.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default, Pod, Zeroable)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(iceoryx2::prelude::ZeroCopySend),
    type_name("crossvs/VelocityCommand/v1")
)]
pub struct VelocityCommand {
    /// The tick that produced it, monotonic nanoseconds.
    pub time_ns: u64,
    /// Which frame the vectors are in: a [`CommandFrame`] as `u32` (0 body, 1 camera);
    /// read it with [`VelocityCommand::frame`].
    pub frame: u32,
    /// 1 when this is a deliberate hold (all zeros), 0 otherwise.
    pub hold: u32,
    /// Linear velocity, m/s.
    pub linear_m_s: [f64; 3],
    /// Angular velocity, rad/s.
    pub angular_rad_s: [f64; 3],
}

impl VelocityCommand {
    /// A set-point (not a hold) in `frame`.
    pub const fn new(
        time_ns: u64,
        frame: CommandFrame,
        linear_m_s: [f64; 3],
        angular_rad_s: [f64; 3],
    ) -> Self {
        Self {
            time_ns,
            frame: frame.code(),
            hold: 0,
            linear_m_s,
            angular_rad_s,
        }
    }

    /// Zero velocity, flagged as a hold.
    pub const fn hold(time_ns: u64, frame: CommandFrame) -> Self {
        Self {
            time_ns,
            frame: frame.code(),
            hold: 1,
            linear_m_s: [0.0; 3],
            angular_rad_s: [0.0; 3],
        }
    }

    /// The frame, or the unknown value another process wrote.
    pub fn frame(&self) -> Result<CommandFrame, UnknownCommandFrame> {
        CommandFrame::try_from(self.frame)
    }

    /// Checks what a vehicle must not guess at: a known frame, a hold flag of 0 or 1, finite
    /// velocities.
    pub fn validate(&self) -> Result<(), VelocityCommandError> {
        self.frame()?;
        if self.hold > 1 {
            return Err(VelocityCommandError::BadHoldFlag { value: self.hold });
        }
        if !self
            .linear_m_s
            .iter()
            .chain(self.angular_rad_s.iter())
            .all(|v| v.is_finite())
        {
            return Err(VelocityCommandError::NonFinite);
        }
        Ok(())
    }

    /// What every vehicle checks before it moves: the command is in the one frame it takes
    /// (`expected`) and finite.
    pub fn check_for(&self, expected: CommandFrame) -> Result<(), CommandRefusal> {
        if self.frame != expected.code() {
            return Err(CommandRefusal::WrongFrame {
                expected,
                found: self.frame,
            });
        }
        if !self
            .linear_m_s
            .iter()
            .chain(self.angular_rad_s.iter())
            .all(|v| v.is_finite())
        {
            return Err(CommandRefusal::NonFinite);
        }
        Ok(())
    }
}

/// The simulated vehicle's true pose (simulation and emulation only).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(iceoryx2::prelude::ZeroCopySend),
    type_name("crossvs/GroundTruthPose/v1")
)]
pub struct GroundTruthPose {
    /// Simulation time, monotonic nanoseconds.
    pub time_ns: u64,
    /// Increases by one per sample.
    pub sequence: u64,
    /// Body origin in the simulated world frame, metres.
    pub position_m: [f64; 3],
    /// Body orientation in the simulated world frame, unit quaternion `[w, x, y, z]`.
    pub orientation_wxyz: [f64; 4],
}

impl Default for GroundTruthPose {
    fn default() -> Self {
        Self {
            time_ns: 0,
            sequence: 0,
            position_m: [0.0; 3],
            orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
        }
    }
}

/// What the servo did in one tick, for monitoring.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default, Pod, Zeroable)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(iceoryx2::prelude::ZeroCopySend),
    type_name("crossvs/Telemetry/v1")
)]
pub struct Telemetry {
    /// Tick counter since start.
    pub tick: u64,
    /// Tick time, monotonic nanoseconds.
    pub time_ns: u64,
    /// Sequence of the keypoint frame used this tick (`u64::MAX` when none).
    pub frame_sequence: u64,
    /// Servo state machine state (`firmware_core::servo::ServoState as u32`).
    pub state: u32,
    /// Why the servo holds, if it does (`firmware_core::servo::HoldReason as u32`, 0 = not holding).
    pub hold_reason: u32,
    /// Usable keypoints in the frame.
    pub keypoints_used: u32,
    /// Keypoints in the target's reconstruction.
    pub map_points: u32,
    /// Translation error to the induced desired pose, metres (NaN before it exists).
    pub position_error_m: f64,
    /// Rotation error to the induced desired pose, radians.
    pub rotation_error_rad: f64,
    /// Yaw error to the induced desired pose, radians.
    pub yaw_error_rad: f64,
    /// PnP reprojection RMS, pixels.
    pub reprojection_rms_px: f64,
    /// The command sent.
    pub command: VelocityCommand,
    /// Time the core's tick took, nanoseconds (measured by the host).
    pub tick_duration_ns: u64,
    /// Frames rejected by validation since start.
    pub frames_rejected: u64,
    /// Ticks that held because the frame was stale, since start.
    pub stale_ticks: u64,
    /// Deadline overruns of the host loop since start.
    pub overruns: u64,
}

/// Largest image width a [`CameraFrame`] holds, pixels (a Bebop 2 frame).
pub const FRAME_MAX_WIDTH_PX: u32 = 856;
/// Largest image height a [`CameraFrame`] holds, pixels (a Bebop 2 frame).
pub const FRAME_MAX_HEIGHT_PX: u32 = 480;
/// Bytes per pixel of [`pixel_format::RGB8`].
pub const RGB8_BYTES_PER_PX: u32 = 3;
/// Pixel bytes in a [`CameraFrame`]: one 856 x 480 RGB8 image.
pub const FRAME_CAPACITY_BYTES: usize =
    (FRAME_MAX_WIDTH_PX * FRAME_MAX_HEIGHT_PX * RGB8_BYTES_PER_PX) as usize;

/// Values of [`CameraFrame::pixel_format`]. 0 names no format (a zeroed sample is refused).
pub mod pixel_format {
    /// 8 bits per channel, red, green, blue, interleaved, rows top to bottom.
    pub const RGB8: u32 = 1;

    /// Readable name of a raw value (`"unknown"` for any other).
    pub const fn name_of(code: u32) -> &'static str {
        match code {
            RGB8 => "RGB8",
            _ => "unknown",
        }
    }
}

/// The iceoryx2 settings of [`FRAMES_SERVICE`], used by whichever process creates it (the
/// renderer or perception) and asked for by the other when it opens it. Plain numbers: a
/// frame is 1.2 MB, so every slot costs shared memory.
pub mod frames_service {
    /// Frames a subscriber holds unread; the service overflows safely, so a slow reader
    /// gets the newest frame (latest wins).
    pub const SUBSCRIBER_BUFFER: usize = 1;
    /// Frames a newly connected subscriber receives from the past.
    pub const HISTORY: usize = 1;
    /// Subscribers the service admits.
    pub const MAX_SUBSCRIBERS: usize = 4;
    /// Publishers the service admits.
    pub const MAX_PUBLISHERS: usize = 1;
    /// A full subscriber buffer drops its oldest frame; the publisher never blocks.
    pub const SAFE_OVERFLOW: bool = true;

    /// The frame service `name` with these settings, opened as it exists or created: the
    /// one way the renderer and perception reach it.
    #[cfg(feature = "iceoryx2")]
    pub fn open_or_create(
        node: &iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
        name: &iceoryx2::prelude::ServiceName,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<
            iceoryx2::prelude::ipc::Service,
            super::CameraFrame,
            (),
        >,
        iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError,
    > {
        node.service_builder(name)
            .publish_subscribe::<super::CameraFrame>()
            .enable_safe_overflow(SAFE_OVERFLOW)
            .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
            .history_size(HISTORY)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_publishers(MAX_PUBLISHERS)
            .open_or_create()
    }
}

/// The keypoint service (`<prefix>/keypoints`, [`KeypointFrame`]): one set of settings
/// whichever process creates it (perception's publisher, the servo's subscriber, the
/// synthetic camera, a test), so its behaviour does not depend on which starts first.
pub mod keypoints_service {
    /// Frames a subscriber holds unread; the service overflows safely, so a slow reader
    /// gets the newest frame (latest wins).
    pub const SUBSCRIBER_BUFFER: usize = 1;
    /// Frames a newly connected subscriber receives from the past (the newest).
    pub const HISTORY: usize = 1;
    /// Subscribers the service admits (the servo, monitors, recorders).
    pub const MAX_SUBSCRIBERS: usize = 8;
    /// Publishers the service admits (a perception process and its restart).
    pub const MAX_PUBLISHERS: usize = 2;
    /// A full subscriber buffer drops its oldest frame; the publisher never blocks.
    pub const SAFE_OVERFLOW: bool = true;

    /// The keypoint service `name` with these settings, opened as it exists or created:
    /// the one way every process reaches it.
    #[cfg(feature = "iceoryx2")]
    pub fn open_or_create(
        node: &iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
        name: &iceoryx2::prelude::ServiceName,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<
            iceoryx2::prelude::ipc::Service,
            super::KeypointFrame,
            (),
        >,
        iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError,
    > {
        node.service_builder(name)
            .publish_subscribe::<super::KeypointFrame>()
            .enable_safe_overflow(SAFE_OVERFLOW)
            .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
            .history_size(HISTORY)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_publishers(MAX_PUBLISHERS)
            .open_or_create()
    }
}

/// One camera image with its capture time: an 856 x 480 RGB8 frame of the Bebop 2 (or a
/// smaller image in the first `stride_bytes * height_px` bytes of `pixels`).
///
/// 1.2 MB: build it in place (in a loaned iceoryx2 sample, or on the heap), never on the
/// stack. Readers call [`CameraFrame::validate`] before touching the pixels.
#[repr(C)]
#[derive(Clone, Copy, PartialEq, Pod, Zeroable)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(iceoryx2::prelude::ZeroCopySend),
    type_name("crossvs/CameraFrame/v1")
)]
pub struct CameraFrame {
    /// Must equal [`SCHEMA_VERSION`].
    pub schema_version: u32,
    /// Which camera took the frame.
    pub camera_id: u32,
    /// Increases by one per published frame; a restarted publisher starts again at 0.
    pub sequence: u64,
    /// When the image was exposed, monotonic nanoseconds (CLOCK_MONOTONIC).
    pub capture_time_ns: u64,
    /// When the frame was published, monotonic nanoseconds (CLOCK_MONOTONIC).
    pub publish_time_ns: u64,
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Bytes from the start of one row to the start of the next (at least
    /// `width_px * 3` for RGB8).
    pub stride_bytes: u32,
    /// A [`pixel_format`] value.
    pub pixel_format: u32,
    /// Row `j` starts at byte `j * stride_bytes`.
    pub pixels: [u8; FRAME_CAPACITY_BYTES],
}

// Not derived: a derived Debug would print 1.2 million numbers.
impl fmt::Debug for CameraFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("CameraFrame")
            .field("schema_version", &self.schema_version)
            .field("camera_id", &self.camera_id)
            .field("sequence", &self.sequence)
            .field("capture_time_ns", &self.capture_time_ns)
            .field("publish_time_ns", &self.publish_time_ns)
            .field("width_px", &self.width_px)
            .field("height_px", &self.height_px)
            .field("stride_bytes", &self.stride_bytes)
            .field("pixel_format", &pixel_format::name_of(self.pixel_format))
            .finish_non_exhaustive()
    }
}

/// Why a [`CameraFrame`] was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraFrameError {
    /// `schema_version` is not [`SCHEMA_VERSION`].
    WrongSchemaVersion {
        /// The version the frame carries.
        found: u32,
    },
    /// `pixel_format` names no [`pixel_format`].
    UnknownPixelFormat {
        /// The value found.
        value: u32,
    },
    /// Width or height is zero.
    EmptyImage {
        /// Width, pixels.
        width_px: u32,
        /// Height, pixels.
        height_px: u32,
    },
    /// A row is longer than the stride.
    StrideTooSmall {
        /// The stride the frame carries, bytes.
        stride_bytes: u32,
        /// Bytes of one row of pixels.
        row_bytes: u64,
    },
    /// The image needs more bytes than [`FRAME_CAPACITY_BYTES`].
    TooLarge {
        /// Width, pixels.
        width_px: u32,
        /// Height, pixels.
        height_px: u32,
        /// Stride, bytes.
        stride_bytes: u32,
    },
    /// Published before it was captured.
    PublishedBeforeCapture,
    /// Captured before the previously accepted frame.
    TimeWentBackwards {
        /// Capture time of the previously accepted frame.
        previous_ns: u64,
        /// Capture time of this frame.
        found_ns: u64,
    },
}

impl fmt::Display for CameraFrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::WrongSchemaVersion { found } => {
                write!(f, "schema version {found}, expected {SCHEMA_VERSION}")
            }
            Self::UnknownPixelFormat { value } => write!(
                f,
                "unknown pixel format {value} (expected {} = RGB8)",
                pixel_format::RGB8
            ),
            Self::EmptyImage {
                width_px,
                height_px,
            } => write!(f, "empty image ({width_px} x {height_px} px)"),
            Self::StrideTooSmall {
                stride_bytes,
                row_bytes,
            } => write!(
                f,
                "stride {stride_bytes} bytes is shorter than a row ({row_bytes} bytes)"
            ),
            Self::TooLarge {
                width_px,
                height_px,
                stride_bytes,
            } => write!(
                f,
                "a {width_px} x {height_px} px image with a {stride_bytes}-byte stride does not \
                 fit the frame's {FRAME_CAPACITY_BYTES} bytes ({FRAME_MAX_WIDTH_PX} x \
                 {FRAME_MAX_HEIGHT_PX} RGB8)"
            ),
            Self::PublishedBeforeCapture => f.write_str("published before it was captured"),
            Self::TimeWentBackwards {
                previous_ns,
                found_ns,
            } => write!(
                f,
                "capture time {found_ns} ns is before the previous frame's {previous_ns} ns"
            ),
        }
    }
}

impl core::error::Error for CameraFrameError {}

impl CameraFrame {
    /// Sets the header for a tightly packed RGB8 image of `width_px x height_px` (schema
    /// version, pixel format, size, stride `width_px * 3`); the pixels are left as they are.
    pub fn set_rgb8_layout(
        &mut self,
        width_px: u32,
        height_px: u32,
    ) -> Result<(), CameraFrameError> {
        let stride = u64::from(width_px) * u64::from(RGB8_BYTES_PER_PX);
        self.schema_version = SCHEMA_VERSION;
        self.pixel_format = pixel_format::RGB8;
        self.width_px = width_px;
        self.height_px = height_px;
        self.stride_bytes = u32::try_from(stride).unwrap_or(u32::MAX);
        self.check_layout()
    }

    /// The bytes of the image (`stride_bytes * height_px` from the start of `pixels`,
    /// clamped to the capacity; meaningful once [`CameraFrame::validate`] passed).
    pub fn image_bytes(&self) -> &[u8] {
        &self.pixels[..self.image_len()]
    }

    /// The bytes of the image, to write (see [`CameraFrame::image_bytes`]).
    pub fn image_bytes_mut(&mut self) -> &mut [u8] {
        let len = self.image_len();
        &mut self.pixels[..len]
    }

    fn image_len(&self) -> usize {
        let len = u64::from(self.stride_bytes) * u64::from(self.height_px);
        (len.min(FRAME_CAPACITY_BYTES as u64)) as usize
    }

    /// The layout checks of [`CameraFrame::validate`] (format, size, stride, capacity).
    fn check_layout(&self) -> Result<(), CameraFrameError> {
        if self.pixel_format != pixel_format::RGB8 {
            return Err(CameraFrameError::UnknownPixelFormat {
                value: self.pixel_format,
            });
        }
        if self.width_px == 0 || self.height_px == 0 {
            return Err(CameraFrameError::EmptyImage {
                width_px: self.width_px,
                height_px: self.height_px,
            });
        }
        let row_bytes = u64::from(self.width_px) * u64::from(RGB8_BYTES_PER_PX);
        if u64::from(self.stride_bytes) < row_bytes {
            return Err(CameraFrameError::StrideTooSmall {
                stride_bytes: self.stride_bytes,
                row_bytes,
            });
        }
        if u64::from(self.stride_bytes) * u64::from(self.height_px) > FRAME_CAPACITY_BYTES as u64 {
            return Err(CameraFrameError::TooLarge {
                width_px: self.width_px,
                height_px: self.height_px,
                stride_bytes: self.stride_bytes,
            });
        }
        Ok(())
    }

    /// Checks the header on its own and against the capture time of the previously accepted
    /// frame (`previous_capture_ns`): schema version, a known pixel format, a non-empty
    /// image whose rows fit the stride and whose stride times height fits the capacity,
    /// publish time not before capture time, capture time not going backwards. Any pixel
    /// values are valid.
    pub fn validate(&self, previous_capture_ns: Option<u64>) -> Result<(), CameraFrameError> {
        if self.schema_version != SCHEMA_VERSION {
            return Err(CameraFrameError::WrongSchemaVersion {
                found: self.schema_version,
            });
        }
        self.check_layout()?;
        if self.publish_time_ns < self.capture_time_ns {
            return Err(CameraFrameError::PublishedBeforeCapture);
        }
        if let Some(previous_ns) = previous_capture_ns {
            if self.capture_time_ns < previous_ns {
                return Err(CameraFrameError::TimeWentBackwards {
                    previous_ns,
                    found_ns: self.capture_time_ns,
                });
            }
        }
        Ok(())
    }
}

/// Every type that crosses shared memory. The supertrait is the compile-time proof that
/// any bit pattern another process writes is a valid value: `Pod` holds only for
/// `#[repr(C)]` structs of integers, floats and arrays of them with no padding, so an enum
/// or `bool` field (or a padding hole) in a message fails to compile here. Hosts bound
/// their publish/subscribe helpers by it.
pub trait ShmMessage: Pod + fmt::Debug {}

impl ShmMessage for Keypoint {}
impl ShmMessage for BoundingBox {}
impl ShmMessage for KeypointFrame {}
impl ShmMessage for VehicleState {}
impl ShmMessage for VelocityCommand {}
impl ShmMessage for GroundTruthPose {}
impl ShmMessage for Telemetry {}
impl ShmMessage for CameraFrame {}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use core::mem::{align_of, offset_of, size_of};
    use std::string::ToString;

    fn good_frame() -> KeypointFrame {
        let mut frame = KeypointFrame {
            capture_time_ns: 1_000,
            publish_time_ns: 2_000,
            image_width_px: 856,
            image_height_px: 480,
            keypoint_count: 14,
            ..KeypointFrame::default()
        };
        for (i, kp) in frame.keypoints.iter_mut().take(14).enumerate() {
            *kp = Keypoint::detected(10.0 + i as f64 * 50.0, 240.0, 0.9);
        }
        frame
    }

    #[test]
    fn layout_is_fixed() {
        assert_eq!(size_of::<Keypoint>(), 24);
        assert_eq!(size_of::<BoundingBox>(), 24);
        assert_eq!(offset_of!(KeypointFrame, bbox), 48);
        assert_eq!(offset_of!(KeypointFrame, keypoints), 72);
        assert_eq!(size_of::<KeypointFrame>(), 72 + 24 * MAX_KEYPOINTS);
        assert_eq!(align_of::<KeypointFrame>(), 8);
        assert_eq!(size_of::<CommandFrame>(), 4);
        assert_eq!(offset_of!(VelocityCommand, frame), 8);
        assert_eq!(offset_of!(VelocityCommand, hold), 12);
        assert_eq!(size_of::<VelocityCommand>(), 64);
        assert_eq!(size_of::<Telemetry>(), 168);
        assert_eq!(offset_of!(Telemetry, command), 72);
        assert_eq!(size_of::<VehicleState>(), 16 + 8 * 13);
        assert_eq!(size_of::<GroundTruthPose>(), 72);
    }

    #[test]
    fn accepts_a_good_frame() {
        assert_eq!(good_frame().validate(Some(999)), Ok(()));
    }

    #[test]
    fn rejects_each_kind_of_bad_frame() {
        let mut f = good_frame();
        f.schema_version = 2;
        assert_eq!(
            f.validate(None),
            Err(KeypointFrameError::WrongSchemaVersion { found: 2 })
        );

        let mut f = good_frame();
        f.keypoint_count = 17;
        assert_eq!(
            f.validate(None),
            Err(KeypointFrameError::TooManyKeypoints { count: 17 })
        );

        let mut f = good_frame();
        f.keypoints[3].u_px = f64::NAN;
        assert_eq!(
            f.validate(None),
            Err(KeypointFrameError::NonFinite { index: 3 })
        );

        let mut f = good_frame();
        f.keypoints[4].confidence = f32::INFINITY;
        assert_eq!(
            f.validate(None),
            Err(KeypointFrameError::NonFinite { index: 4 })
        );

        let mut f = good_frame();
        f.keypoints[5].v_px = 481.0;
        assert_eq!(
            f.validate(None),
            Err(KeypointFrameError::OutsideImage { index: 5 })
        );

        let mut f = good_frame();
        f.keypoints[6].confidence = 1.5;
        assert_eq!(
            f.validate(None),
            Err(KeypointFrameError::ConfidenceOutOfRange { index: 6 })
        );

        let f = good_frame();
        assert_eq!(
            f.validate(Some(1_001)),
            Err(KeypointFrameError::TimeWentBackwards {
                previous_ns: 1_001,
                found_ns: 1_000
            })
        );

        let mut f = good_frame();
        f.publish_time_ns = 10;
        assert_eq!(
            f.validate(None),
            Err(KeypointFrameError::PublishedBeforeCapture)
        );

        let mut f = good_frame();
        f.image_height_px = 0;
        assert_eq!(f.validate(None), Err(KeypointFrameError::EmptyImage));
    }

    #[test]
    fn undetected_keypoints_are_not_checked() {
        let mut f = good_frame();
        f.keypoints[2] = Keypoint {
            u_px: f64::NAN,
            v_px: -5.0,
            confidence: 7.0,
            flags: 0,
        };
        assert_eq!(f.validate(None), Ok(()));
        assert!(!f.keypoints[2].is_usable());
    }

    /// `bytes` read as a `T`, as a subscriber sees another process's sample.
    fn from_raw<T: ShmMessage>(bytes: &[u8]) -> T {
        bytemuck::pod_read_unaligned(bytes)
    }

    fn camera_command() -> VelocityCommand {
        VelocityCommand::new(5, CommandFrame::Camera, [0.1, -0.2, 0.3], [0.0, 0.0, 0.4])
    }

    #[test]
    fn an_unknown_command_frame_in_raw_bytes_is_a_typed_error() {
        let mut bytes = [0u8; size_of::<VelocityCommand>()];
        bytes.copy_from_slice(bytemuck::bytes_of(&camera_command()));
        let at = offset_of!(VelocityCommand, frame);
        bytes[at..at + 4].copy_from_slice(&7u32.to_le_bytes());
        let c: VelocityCommand = from_raw(&bytes);
        assert_eq!(c.frame, 7);
        assert_eq!(c.frame(), Err(UnknownCommandFrame { value: 7 }));
        assert_eq!(
            c.validate(),
            Err(VelocityCommandError::UnknownFrame(UnknownCommandFrame {
                value: 7
            }))
        );
        assert_eq!(
            c.validate().unwrap_err().to_string(),
            "unknown velocity command frame 7 (0 body, 1 camera)"
        );
        for bad in [2, u32::MAX, 0x8000_0000] {
            assert_eq!(
                CommandFrame::try_from(bad),
                Err(UnknownCommandFrame { value: bad })
            );
            assert_eq!(CommandFrame::name_of(bad), "unknown");
        }

        // The same inside a Telemetry sample.
        let t = Telemetry {
            command: camera_command(),
            ..Telemetry::default()
        };
        let mut bytes = [0u8; size_of::<Telemetry>()];
        bytes.copy_from_slice(bytemuck::bytes_of(&t));
        let at = offset_of!(Telemetry, command) + offset_of!(VelocityCommand, frame);
        bytes[at..at + 4].copy_from_slice(&3u32.to_le_bytes());
        let t: Telemetry = from_raw(&bytes);
        assert_eq!(t.command.frame(), Err(UnknownCommandFrame { value: 3 }));
    }

    #[test]
    fn the_command_frame_keeps_the_bytes_of_the_former_enum() {
        // 0 body, 1 camera, little-endian u32 at offset 8: what the `repr(C)` enum wrote.
        let c = camera_command();
        assert_eq!(&bytemuck::bytes_of(&c)[8..12], &1u32.to_le_bytes());
        let h = VelocityCommand::hold(9, CommandFrame::Body);
        assert_eq!(&bytemuck::bytes_of(&h)[8..12], &0u32.to_le_bytes());
        assert_eq!((h.hold, h.frame()), (1, Ok(CommandFrame::Body)));
        for f in [CommandFrame::Body, CommandFrame::Camera] {
            assert_eq!(CommandFrame::try_from(u32::from(f)), Ok(f));
        }
        assert_eq!(CommandFrame::name_of(CommandFrame::Camera.code()), "camera");
        assert!(c.frame == CommandFrame::Camera && c.frame != CommandFrame::Body);
        assert!(CommandFrame::Camera == c.frame);
        assert!(7u32 != CommandFrame::Body && 7u32 != CommandFrame::Camera);
        assert_eq!(VelocityCommand::default().frame(), Ok(CommandFrame::Body));
    }

    #[test]
    fn a_vehicle_refuses_another_frame_and_non_finite_values() {
        let ok = VelocityCommand::new(5, CommandFrame::Body, [0.1, 0.0, -0.2], [0.0, 0.0, 0.3]);
        assert_eq!(ok.check_for(CommandFrame::Body), Ok(()));
        assert_eq!(
            ok.check_for(CommandFrame::Camera),
            Err(CommandRefusal::WrongFrame {
                expected: CommandFrame::Camera,
                found: 0
            })
        );
        let unknown = VelocityCommand { frame: 7, ..ok };
        assert_eq!(
            unknown.check_for(CommandFrame::Body),
            Err(CommandRefusal::WrongFrame {
                expected: CommandFrame::Body,
                found: 7
            })
        );
        for i in 0..6 {
            let mut c = ok;
            let v = if i < 3 {
                &mut c.linear_m_s[i]
            } else {
                &mut c.angular_rad_s[i - 3]
            };
            *v = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][i % 3];
            assert_eq!(
                c.check_for(CommandFrame::Body),
                Err(CommandRefusal::NonFinite)
            );
        }
    }

    #[test]
    fn command_validation_rejects_a_bad_hold_flag_and_non_finite_values() {
        assert_eq!(camera_command().validate(), Ok(()));
        assert_eq!(
            VelocityCommand::hold(0, CommandFrame::Camera).validate(),
            Ok(())
        );
        let mut c = camera_command();
        c.hold = 2;
        assert_eq!(
            c.validate(),
            Err(VelocityCommandError::BadHoldFlag { value: 2 })
        );
        let mut c = camera_command();
        c.angular_rad_s[1] = f64::INFINITY;
        assert_eq!(c.validate(), Err(VelocityCommandError::NonFinite));
    }

    #[test]
    fn a_box_flag_other_than_0_or_1_is_rejected() {
        let mut f = good_frame();
        f.bbox.valid = 1;
        assert_eq!(f.validate(None), Ok(()));
        f.bbox.valid = 2;
        assert_eq!(
            f.validate(None),
            Err(KeypointFrameError::BadBoxFlag { value: 2 })
        );
    }

    fn round_trip<T: ShmMessage + PartialEq>(v: T) {
        let back: T = from_raw(bytemuck::bytes_of(&v));
        assert_eq!(bytemuck::bytes_of(&back), bytemuck::bytes_of(&v));
    }

    #[test]
    fn every_message_round_trips_through_its_bytes() {
        round_trip(good_frame());
        round_trip(Keypoint::detected(1.5, 2.5, 0.25));
        round_trip(BoundingBox {
            valid: 1,
            score: 0.5,
            ..BoundingBox::default()
        });
        round_trip(VehicleState {
            time_ns: 3,
            flags: vehicle_flags::POSE_VALID | vehicle_flags::FLYING,
            ..VehicleState::default()
        });
        round_trip(camera_command());
        round_trip(GroundTruthPose::default());
        round_trip(Telemetry {
            tick: 4,
            command: camera_command(),
            position_error_m: f64::NAN,
            ..Telemetry::default()
        });
        let f: KeypointFrame = from_raw(bytemuck::bytes_of(&good_frame()));
        assert_eq!(f.validate(Some(1_000)), Ok(()));
    }

    /// A zeroed frame on the heap (1.2 MB: not on a test thread's stack), aligned as a
    /// frame in shared memory is.
    fn heap_frame() -> std::vec::Vec<u64> {
        std::vec![0u64; size_of::<CameraFrame>() / 8]
    }

    fn as_frame(words: &mut [u64]) -> &mut CameraFrame {
        bytemuck::from_bytes_mut(bytemuck::cast_slice_mut(words))
    }

    #[test]
    fn camera_frame_layout_is_fixed() {
        assert_eq!(FRAME_CAPACITY_BYTES, 856 * 480 * 3);
        assert_eq!(offset_of!(CameraFrame, sequence), 8);
        assert_eq!(offset_of!(CameraFrame, capture_time_ns), 16);
        assert_eq!(offset_of!(CameraFrame, publish_time_ns), 24);
        assert_eq!(offset_of!(CameraFrame, width_px), 32);
        assert_eq!(offset_of!(CameraFrame, stride_bytes), 40);
        assert_eq!(offset_of!(CameraFrame, pixel_format), 44);
        assert_eq!(offset_of!(CameraFrame, pixels), 48);
        assert_eq!(size_of::<CameraFrame>(), 48 + FRAME_CAPACITY_BYTES);
        assert_eq!(align_of::<CameraFrame>(), 8);
        assert_eq!(size_of::<CameraFrame>() % 8, 0);
    }

    #[test]
    fn a_zeroed_camera_frame_is_refused_and_a_described_one_accepted() {
        let mut words = heap_frame();
        let f = as_frame(&mut words);
        assert_eq!(
            f.validate(None),
            Err(CameraFrameError::WrongSchemaVersion { found: 0 })
        );
        f.set_rgb8_layout(856, 480).unwrap();
        assert_eq!(f.stride_bytes, 856 * 3);
        assert_eq!(f.image_bytes().len(), FRAME_CAPACITY_BYTES);
        f.capture_time_ns = 10;
        f.publish_time_ns = 12;
        assert_eq!(f.validate(Some(10)), Ok(()));
        f.set_rgb8_layout(640, 368).unwrap();
        assert_eq!(f.image_bytes_mut().len(), 640 * 368 * 3);
        assert_eq!(f.validate(None), Ok(()));
        assert_eq!(
            f.set_rgb8_layout(857, 480),
            Err(CameraFrameError::TooLarge {
                width_px: 857,
                height_px: 480,
                stride_bytes: 857 * 3
            })
        );
        let text = std::format!("{f:?}");
        assert!(text.contains("RGB8") && text.len() < 400, "{text}");
    }

    #[test]
    fn rejects_each_kind_of_malformed_camera_frame() {
        let mut words = heap_frame();
        let good = |f: &mut CameraFrame| {
            f.set_rgb8_layout(856, 480).unwrap();
            f.capture_time_ns = 1_000;
            f.publish_time_ns = 2_000;
        };
        type Case = (fn(&mut CameraFrame), CameraFrameError, &'static str);
        let cases: [Case; 8] = [
            (
                |f| f.schema_version = 2,
                CameraFrameError::WrongSchemaVersion { found: 2 },
                "schema version 2, expected 1",
            ),
            (
                |f| f.pixel_format = 7,
                CameraFrameError::UnknownPixelFormat { value: 7 },
                "unknown pixel format 7 (expected 1 = RGB8)",
            ),
            (
                |f| f.width_px = 0,
                CameraFrameError::EmptyImage {
                    width_px: 0,
                    height_px: 480,
                },
                "empty image (0 x 480 px)",
            ),
            (
                |f| f.stride_bytes = 856 * 3 - 1,
                CameraFrameError::StrideTooSmall {
                    stride_bytes: 2567,
                    row_bytes: 2568,
                },
                "stride 2567 bytes is shorter than a row (2568 bytes)",
            ),
            (
                |f| f.height_px = 481,
                CameraFrameError::TooLarge {
                    width_px: 856,
                    height_px: 481,
                    stride_bytes: 2568,
                },
                "a 856 x 481 px image with a 2568-byte stride does not fit the frame's 1232640 bytes (856 x 480 RGB8)",
            ),
            (
                // u32::MAX x u32::MAX would overflow 32 or 64 bits if multiplied naively
                |f| {
                    f.width_px = u32::MAX;
                    f.height_px = u32::MAX;
                    f.stride_bytes = u32::MAX;
                },
                CameraFrameError::StrideTooSmall {
                    stride_bytes: u32::MAX,
                    row_bytes: u64::from(u32::MAX) * 3,
                },
                "stride 4294967295 bytes is shorter than a row (12884901885 bytes)",
            ),
            (
                |f| f.publish_time_ns = 999,
                CameraFrameError::PublishedBeforeCapture,
                "published before it was captured",
            ),
            (
                |f| f.capture_time_ns = 500,
                CameraFrameError::TimeWentBackwards {
                    previous_ns: 900,
                    found_ns: 500,
                },
                "capture time 500 ns is before the previous frame's 900 ns",
            ),
        ];
        for (spoil, error, message) in cases {
            let f = as_frame(&mut words);
            good(f);
            assert_eq!(f.validate(Some(900)), Ok(()));
            spoil(f);
            assert_eq!(f.validate(Some(900)), Err(error));
            assert_eq!(error.to_string(), message);
            // an oversized header never makes the reader index past the pixels
            assert!(f.image_bytes().len() <= FRAME_CAPACITY_BYTES);
        }
    }

    #[test]
    fn any_camera_frame_header_gets_a_verdict() {
        let mut words = heap_frame();
        for seed in 0..500u64 {
            let f = as_frame(&mut words);
            let header: [u8; 48] = garbage(seed);
            bytemuck::bytes_of_mut(f)[..48].copy_from_slice(&header);
            if seed % 3 == 0 {
                f.schema_version = SCHEMA_VERSION;
                f.pixel_format = pixel_format::RGB8;
            }
            if f.validate(None).is_ok() {
                let rows = f.image_bytes().len() / f.stride_bytes as usize;
                assert_eq!(rows, f.height_px as usize);
            }
            let _ = f.image_bytes_mut();
        }
    }

    /// Some fixed garbage: every reader must turn it into a value and a verdict, never UB.
    fn garbage<const N: usize>(seed: u64) -> [u8; N] {
        let mut x = seed | 1;
        core::array::from_fn(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x as u8
        })
    }

    #[test]
    fn any_bytes_are_a_message_and_readers_give_a_verdict() {
        for seed in 0..200u64 {
            let f: KeypointFrame = from_raw(&garbage::<{ size_of::<KeypointFrame>() }>(seed));
            let _ = f.validate(None);
            let _ = f.keypoints().iter().filter(|k| k.is_usable()).count();
            let c: VelocityCommand = from_raw(&garbage::<{ size_of::<VelocityCommand>() }>(seed));
            let _ = c.validate();
            let t: Telemetry = from_raw(&garbage::<{ size_of::<Telemetry>() }>(seed));
            let _ = t.command.frame();
            let _: VehicleState = from_raw(&garbage::<{ size_of::<VehicleState>() }>(seed));
            let _: GroundTruthPose = from_raw(&garbage::<{ size_of::<GroundTruthPose>() }>(seed));
        }
        let all_ones: KeypointFrame = from_raw(&[0xff; size_of::<KeypointFrame>()]);
        assert_eq!(
            all_ones.validate(None),
            Err(KeypointFrameError::WrongSchemaVersion { found: u32::MAX })
        );
    }
}
