//! The servo's configuration: what it drives, its thresholds and timeouts, and the checks
//! that `Servo::new` runs once.

use super::*;
use shm_schemas::CommandFrame;

/// What the servo drives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ControlMode {
    /// A free-flying camera: full 6-DOF twist in the camera frame.
    FreeCamera6Dof,
    /// A quadcopter with a stabilised camera: (vx, vy, vz, yaw rate) in the level body frame.
    #[default]
    Quadcopter4Dof,
}

impl ControlMode {
    /// The frame of the commands the servo sends in this mode (holds included): the camera
    /// frame for a free camera, the level body frame for a quadcopter. Every host that
    /// opens a vehicle link for a mode asks this.
    pub const fn command_frame(self) -> CommandFrame {
        match self {
            Self::FreeCamera6Dof => CommandFrame::Camera,
            Self::Quadcopter4Dof => CommandFrame::Body,
        }
    }
}

/// Servo configuration, validated once by [`Servo::new`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ServoConfig {
    /// Camera intrinsics and distortion.
    pub intrinsics: CameraIntrinsics,
    /// Camera mount: maps camera coordinates into the body frame (identity for a free camera).
    pub body_from_camera: Pose,
    /// 6-DOF camera or 4-DOF quadcopter.
    pub mode: ControlMode,
    /// PBVS gain.
    pub gain: GainSchedule,
    /// Command limits.
    pub limits: VelocityLimits,
    /// A frame captured longer ago than this is stale: hold. Nanoseconds, default 0.3 s.
    pub stale_timeout_ns: u64,
    /// Fewest usable keypoints to act on a frame, default 6, at least 4.
    pub min_keypoints: u32,
    /// Keypoints with a lower confidence are ignored, in [0, 1], default 0.3.
    pub min_confidence: f32,
    /// Sideways move of the stereo initialisation, metres, default 1.0 (at 6-8 m from a car, 0.4 m left the reconstruction too flat: 1.2 % median error at 1 px against 0.6 %).
    pub stereo_baseline_m: f64,
    /// Speed of the sideways move, m/s, default 0.3 (positive: towards camera +x, right).
    pub stereo_speed_m_s: f64,
    /// The vehicle counts as still below this speed, m/s, default 0.02.
    pub still_speed_m_s: f64,
    /// Give up the stereo move after this long and start again, nanoseconds, default 20 s.
    pub stereo_timeout_ns: u64,
    /// Converged when the position error stays below this, metres, default 0.05.
    pub converged_position_m: f64,
    /// ... and the rotation (6-DOF) or yaw (4-DOF) error below this, radians, default 0.035.
    pub converged_rotation_rad: f64,
    /// ... for this long, nanoseconds, default 1 s.
    pub converged_dwell_ns: u64,
    /// Tracking failures in a row before the reconstruction restarts, default 50.
    pub max_tracking_failures: u32,
    /// Reconstruction settings.
    pub reconstruction: ReconstructionConfig,
    /// The target stands upright in the odometry frame (world +z up, a car on the ground):
    /// its symmetry plane is vertical and template fits keep it level. Default true.
    pub upright_target: bool,
    /// Converged also below this fraction of the desired camera's distance from the car's
    /// centre (the larger of the two thresholds applies), default 0.005.
    pub converged_relative_position: f64,
    /// Time constant of the low-pass filter on the estimated errors that the convergence
    /// test reads, nanoseconds, default 0.4 s (at most the dwell).
    pub convergence_filter_ns: u64,
    /// With a map, the servo flies on odometry through frames without enough keypoints for
    /// at most this long since the last frame that saw the car (three keypoints on map
    /// points), then turns to face it and holds; nanoseconds, default 15 s.
    pub dead_reckoning_timeout_ns: u64,
    /// The car counts as lost after this long without a frame that saw it: with a map the
    /// camera turns to face it, without one it turns towards where it was last seen.
    /// Nanoseconds, default 1 s.
    pub search_after_ns: u64,
    /// The search without a map turns at most this far in all, then holds; radians,
    /// default pi.
    pub search_max_turn_rad: f64,
    /// The camera keeps this far outside the farthest keypoint of the reconstructed car
    /// (horizontally, from the car's centre), flying round it; metres, default 1.0.
    pub standoff_margin_m: f64,
    /// With keyframes on odometry (the map in the odometry frame), the camera pose estimate
    /// is the odometry's, pulled towards each frame's PnP pose with this time constant:
    /// PnP corrects the odometry's drift, odometry smooths PnP's noise. Nanoseconds,
    /// default 1 s; 0 takes each PnP pose as it is.
    pub pose_filter_ns: u64,
    /// Lowest body altitude in the odometry frame (metres above the take-off point, +z
    /// up): below it the command never descends, whatever the estimates say (a floor
    /// against flying into the ground on wrong keypoints). Default 0.5; -infinity turns it
    /// off.
    pub min_altitude_m: f64,
}

impl Default for ServoConfig {
    fn default() -> Self {
        Self {
            intrinsics: CameraIntrinsics::bebop2(),
            body_from_camera: Pose::identity(),
            mode: ControlMode::Quadcopter4Dof,
            gain: GainSchedule::default(),
            limits: VelocityLimits::default(),
            stale_timeout_ns: 300_000_000,
            min_keypoints: 6,
            min_confidence: 0.3,
            stereo_baseline_m: 1.0,
            stereo_speed_m_s: 0.3,
            still_speed_m_s: 0.02,
            stereo_timeout_ns: 20_000_000_000,
            converged_position_m: 0.05,
            converged_rotation_rad: 0.035,
            converged_dwell_ns: 1_000_000_000,
            max_tracking_failures: 50,
            reconstruction: ReconstructionConfig::default(),
            upright_target: true,
            converged_relative_position: 0.005,
            convergence_filter_ns: 400_000_000,
            dead_reckoning_timeout_ns: 15_000_000_000,
            search_after_ns: 1_000_000_000,
            search_max_turn_rad: core::f64::consts::PI,
            standoff_margin_m: 1.0,
            pose_filter_ns: 1_000_000_000,
            min_altitude_m: 0.5,
        }
    }
}

/// Why a servo could not be built.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ServoConfigError {
    /// Bad intrinsics.
    Intrinsics(IntrinsicsError),
    /// Bad gain or limits.
    Control(ControlConfigError),
    /// The camera mount is not finite.
    BadMount,
    /// A numeric field is out of range; the name says which.
    OutOfRange(&'static str),
    /// The source model cannot be aligned by the category's protocol.
    SourceModel(crate::alignment::AlignmentError),
    /// The desired view could not be turned into a pose.
    DesiredView(DesiredViewError),
}

impl fmt::Display for ServoConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Intrinsics(e) => write!(f, "intrinsics: {e}"),
            Self::Control(e) => write!(f, "control: {e}"),
            Self::BadMount => f.write_str("body_from_camera is not finite"),
            Self::OutOfRange(name) => write!(f, "{name} is out of range"),
            Self::SourceModel(e) => write!(f, "source model: {e}"),
            Self::DesiredView(e) => write!(f, "desired view: {e}"),
        }
    }
}

impl core::error::Error for ServoConfigError {}

fn check(ok: bool, name: &'static str) -> Result<(), ServoConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ServoConfigError::OutOfRange(name))
    }
}

fn positive(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

impl ServoConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), ServoConfigError> {
        self.intrinsics
            .validate()
            .map_err(ServoConfigError::Intrinsics)?;
        self.gain.validate().map_err(ServoConfigError::Control)?;
        self.limits.validate().map_err(ServoConfigError::Control)?;
        if !pose_is_finite(&self.body_from_camera) {
            return Err(ServoConfigError::BadMount);
        }
        check(self.stale_timeout_ns > 0, "stale_timeout_ns")?;
        check(
            (4..=MAX_KEYPOINTS as u32).contains(&self.min_keypoints),
            "min_keypoints",
        )?;
        check((0.0..=1.0).contains(&self.min_confidence), "min_confidence")?;
        check(positive(self.stereo_baseline_m), "stereo_baseline_m")?;
        check(
            self.stereo_speed_m_s.is_finite() && self.stereo_speed_m_s != 0.0,
            "stereo_speed_m_s",
        )?;
        check(positive(self.still_speed_m_s), "still_speed_m_s")?;
        check(self.stereo_timeout_ns > 0, "stereo_timeout_ns")?;
        check(positive(self.converged_position_m), "converged_position_m")?;
        check(
            positive(self.converged_rotation_rad),
            "converged_rotation_rad",
        )?;
        check(self.max_tracking_failures > 0, "max_tracking_failures")?;
        check(
            !self.min_altitude_m.is_nan() && self.min_altitude_m < f64::INFINITY,
            "min_altitude_m",
        )?;
        check(
            self.converged_relative_position.is_finite()
                && (0.0..1.0).contains(&self.converged_relative_position),
            "converged_relative_position",
        )?;
        check(
            self.convergence_filter_ns <= self.converged_dwell_ns,
            "convergence_filter_ns",
        )?;
        check(
            self.dead_reckoning_timeout_ns > 0,
            "dead_reckoning_timeout_ns",
        )?;
        check(self.search_after_ns > 0, "search_after_ns")?;
        check(
            self.search_max_turn_rad.is_finite()
                && (0.0..=core::f64::consts::TAU).contains(&self.search_max_turn_rad),
            "search_max_turn_rad",
        )?;
        check(
            self.standoff_margin_m.is_finite() && self.standoff_margin_m >= 0.0,
            "standoff_margin_m",
        )?;
        Ok(())
    }
}
