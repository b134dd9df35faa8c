//! The servo state machine behind one call: `Servo::tick(&TickInput) -> TickOutput`.
//!
//! ```text
//!  WaitingForTarget --good frame--> StereoInit (still -> sideways move -> still)
//!        ^                               | two metric views triangulated
//!        | tracking lost for too long     v
//!        +------------------------- Servoing <--error grows--> Converged
//! ```
//! Every tick, whatever the state, the output command is finite and within the configured
//! limits; stale or too few keypoints give a hold (zero velocity) with the reason.

use core::fmt;
use nalgebra::{Point2, Point3, Vector2, Vector3};
use shm_schemas::{CommandFrame, KeypointFrame, VehicleState, VelocityCommand, MAX_KEYPOINTS};

use crate::alignment::{align, canonical_alignment, transform_set, Alignment, AlignmentMethod};
use crate::camera::{CameraIntrinsics, IntrinsicsError};
use crate::category::{CategoryModel, KeypointSet, EMPTY_KEYPOINT_SET};
use crate::geometry::{pose_is_finite, rotation_angle, wrap_angle, Pose};
use crate::induction::{induce, to_canonical, CanonicalCameraPose};
use crate::pbvs::{
    pbvs_4dof, pbvs_6dof, rate_limit, saturate, ControlConfigError, GainSchedule, LevelPose,
    PoseError, Twist, VelocityLimits,
};
use crate::pnp::{solve_pnp, PnpConfig, PnpError};
use crate::reconstruction::{Reconstruction, ReconstructionConfig, ViewObservation};

/// What the servo drives.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum ControlMode {
    /// A free-flying camera: full 6-DOF twist in the camera frame.
    FreeCamera6Dof,
    /// A quadcopter with a stabilised camera: (vx, vy, vz, yaw rate) in the level body frame.
    #[default]
    Quadcopter4Dof,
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

/// Why a desired view could not be turned into a desired pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DesiredViewError {
    /// The desired keypoint frame is invalid.
    Frame(shm_schemas::KeypointFrameError),
    /// PnP on the source model failed.
    Pnp(PnpError),
    /// The pose is not finite.
    NonFinite,
}

impl fmt::Display for DesiredViewError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Frame(e) => write!(f, "desired keypoints: {e}"),
            Self::Pnp(e) => write!(f, "PnP on the source model: {e}"),
            Self::NonFinite => f.write_str("desired pose is not finite"),
        }
    }
}

impl core::error::Error for DesiredViewError {}

/// The desired camera pose with respect to the source model (paper section III-B).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DesiredView {
    /// Maps desired-camera coordinates into the source model's frame.
    pub source_from_camera: Pose,
}

impl DesiredView {
    /// PnP of the desired image's keypoints on the source's annotated 3D model.
    pub fn from_keypoints(
        frame: &KeypointFrame,
        source_model: &KeypointSet,
        intrinsics: &CameraIntrinsics,
        min_confidence: f32,
        pnp: &PnpConfig,
    ) -> Result<Self, DesiredViewError> {
        frame.validate(None).map_err(DesiredViewError::Frame)?;
        let obs = observe(frame, intrinsics, min_confidence);
        let mut world = [Point3::origin(); MAX_KEYPOINTS];
        let mut image = [Vector2::zeros(); MAX_KEYPOINTS];
        let mut weights = [0.0; MAX_KEYPOINTS];
        let mut n = 0;
        for ((model, x), w) in source_model
            .iter()
            .zip(obs.image_points.iter())
            .zip(obs.weights.iter())
        {
            if let (Some(p), true) = (model, *w > 0.0) {
                if let (Some(wp), Some(ip), Some(ww)) =
                    (world.get_mut(n), image.get_mut(n), weights.get_mut(n))
                {
                    *wp = *p;
                    *ip = *x;
                    *ww = *w;
                    n += 1;
                }
            }
        }
        let (world, image, weights) = (
            world.get(..n).unwrap_or(&[]),
            image.get(..n).unwrap_or(&[]),
            weights.get(..n).unwrap_or(&[]),
        );
        let solution = solve_pnp(world, image, weights, pnp).map_err(DesiredViewError::Pnp)?;
        let source_from_camera = solution.camera_from_world.inverse();
        if !pose_is_finite(&source_from_camera) {
            return Err(DesiredViewError::NonFinite);
        }
        Ok(Self { source_from_camera })
    }
}

/// Servo state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum ServoState {
    /// No usable view of the target yet.
    WaitingForTarget = 0,
    /// Performing the stereo initialisation manoeuvre.
    StereoInit = 1,
    /// Reconstructing and servoing.
    Servoing = 2,
    /// Error below the thresholds for the dwell time: holding position.
    Converged = 3,
}

/// Why the command is a hold.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum HoldReason {
    /// Not holding.
    None = 0,
    /// No keypoint frame yet.
    NoFrame = 1,
    /// The latest frame is older than the staleness timeout.
    StaleKeypoints = 2,
    /// Too few usable keypoints.
    TooFewKeypoints = 3,
    /// The latest frame failed validation.
    InvalidFrame = 4,
    /// The vehicle's state is invalid or not finite.
    InvalidVehicleState = 5,
    /// Waiting to be still before a stereo view.
    Settling = 6,
    /// Camera pose could not be estimated.
    TrackingLost = 7,
    /// The target could not be aligned to the canonical frame yet.
    NoAlignment = 8,
    /// The controller produced a non-finite command.
    NonFiniteCommand = 9,
    /// Converged.
    Converged = 10,
}

/// One tick's inputs.
#[derive(Clone, Copy, Debug)]
pub struct TickInput<'a> {
    /// Tick time, monotonic nanoseconds (same clock as the frames' capture times).
    pub now_ns: u64,
    /// The latest keypoint frame received, if any (the same frame may come again: the servo
    /// acts on a frame once, by its sequence number and capture time).
    pub frame: Option<&'a KeypointFrame>,
    /// The vehicle's latest odometry.
    pub vehicle: &'a VehicleState,
}

/// Diagnostics of one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ServoStatus {
    /// State after this tick.
    pub state: ServoState,
    /// Why the command is a hold (None when it is not).
    pub hold_reason: HoldReason,
    /// Sequence of the frame processed this tick, if a new one was.
    pub processed_frame: Option<u64>,
    /// Usable keypoints in the latest frame.
    pub keypoints_used: u32,
    /// Keypoints in the target's reconstruction.
    pub map_points: u32,
    /// How the target is aligned, if it is.
    pub alignment: Option<AlignmentMethod>,
    /// Current camera pose estimate in the world (odometry) frame.
    pub world_from_camera: Option<Pose>,
    /// Induced desired camera pose in the world frame.
    pub world_from_desired_camera: Option<Pose>,
    /// Estimated translation error, metres (NaN when unknown).
    pub position_error_m: f64,
    /// Estimated rotation error, radians (NaN when unknown).
    pub rotation_error_rad: f64,
    /// Estimated yaw error, radians (NaN when unknown).
    pub yaw_error_rad: f64,
    /// PnP reprojection RMS of the last tracked frame, pixels (NaN when unknown).
    pub reprojection_rms_px: f64,
    /// Frames rejected by validation since start.
    pub frames_rejected: u64,
    /// Ticks held on stale keypoints since start.
    pub stale_ticks: u64,
    /// Tracking failures since start.
    pub tracking_failures: u64,
}

/// One tick's outputs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TickOutput {
    /// The velocity command for the vehicle.
    pub command: VelocityCommand,
    /// Diagnostics.
    pub status: ServoStatus,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum StereoPhase {
    /// Waiting to be still, then for a frame captured after that.
    FirstView { still_since_ns: Option<u64> },
    /// Moving sideways from the first view.
    Moving {
        start_position: Vector3<f64>,
        started_ns: u64,
    },
    /// Waiting to be still again, then for a frame captured after that.
    SecondView {
        still_since_ns: Option<u64>,
        started_ns: u64,
    },
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct StereoView {
    observation: ViewObservation,
    world_from_camera: Pose,
}

/// The servo: configuration, desired view, reconstruction, control state. Fixed size, no
/// allocation; hosts may box it.
#[derive(Clone, Debug)]
pub struct Servo {
    config: ServoConfig,
    category: CategoryModel,
    /// The source model in the canonical frame: the template for partial alignments.
    canonical_template: KeypointSet,
    desired: CanonicalCameraPose,
    state: ServoState,
    stereo: StereoPhase,
    first_view: Option<StereoView>,
    reconstruction: Reconstruction,
    last_frame: Option<(u64, u64)>,
    last_rejected: Option<(u64, u64)>,
    last_frame_usable: u32,
    /// Estimate at the last processed frame, with the odometry camera pose at that moment.
    last_estimate: Option<(Pose, Pose)>,
    last_alignment: Option<Alignment>,
    last_rms_px: f64,
    last_command: Twist,
    last_tick_ns: Option<u64>,
    converged_since_ns: Option<u64>,
    consecutive_failures: u32,
    frames_rejected: u64,
    stale_ticks: u64,
    tracking_failures: u64,
}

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
        Ok(())
    }
}

/// Undistorted normalised observations of a frame's usable keypoints.
fn observe(
    frame: &KeypointFrame,
    intrinsics: &CameraIntrinsics,
    min_confidence: f32,
) -> ViewObservation {
    let mut obs = ViewObservation {
        image_points: [Vector2::zeros(); MAX_KEYPOINTS],
        weights: [0.0; MAX_KEYPOINTS],
    };
    for ((kp, x), w) in frame
        .keypoints()
        .iter()
        .zip(obs.image_points.iter_mut())
        .zip(obs.weights.iter_mut())
    {
        if !kp.is_usable() || !(kp.confidence >= min_confidence) {
            continue;
        }
        if let Ok(n) = intrinsics.undistort(&Point2::new(kp.u_px, kp.v_px)) {
            *x = n;
            *w = f64::from(kp.confidence).clamp(0.0, 1.0);
        }
    }
    obs
}

fn usable_count(obs: &ViewObservation) -> u32 {
    obs.weights.iter().filter(|w| **w > 0.0).count() as u32
}

fn vehicle_pose(vehicle: &VehicleState) -> Option<Pose> {
    let [w, x, y, z] = vehicle.orientation_wxyz;
    let [px, py, pz] = vehicle.position_m;
    let q = nalgebra::Quaternion::new(w, x, y, z);
    let n = q.norm();
    if vehicle.flags & shm_schemas::vehicle_flags::POSE_VALID == 0
        || !(n > 0.5 && n < 2.0)
        || ![px, py, pz].iter().all(|v| v.is_finite())
    {
        return None;
    }
    Some(Pose::from_parts(
        nalgebra::Translation3::new(px, py, pz),
        nalgebra::UnitQuaternion::from_quaternion(q),
    ))
}

fn speed(vehicle: &VehicleState) -> f64 {
    let [x, y, z] = vehicle.velocity_m_s;
    let s = libm::sqrt(x * x + y * y + z * z);
    if s.is_finite() {
        s
    } else {
        f64::INFINITY
    }
}

impl Servo {
    /// Builds a servo for a category, the source's annotated 3D model and the desired view of it.
    pub fn new(
        config: ServoConfig,
        category: &CategoryModel,
        source_model: &KeypointSet,
        desired: &DesiredView,
    ) -> Result<Self, ServoConfigError> {
        config.validate()?;
        if !pose_is_finite(&desired.source_from_camera) {
            return Err(ServoConfigError::DesiredView(DesiredViewError::NonFinite));
        }
        let source_alignment = canonical_alignment(source_model, &category.canonical)
            .map_err(ServoConfigError::SourceModel)?;
        let canonical_template =
            transform_set(&source_alignment.canonical_from_object, source_model);
        Ok(Self {
            config,
            category: *category,
            canonical_template,
            desired: to_canonical(
                &source_alignment.canonical_from_object,
                &desired.source_from_camera,
            ),
            state: ServoState::WaitingForTarget,
            stereo: StereoPhase::FirstView {
                still_since_ns: None,
            },
            first_view: None,
            reconstruction: Reconstruction::new(config.reconstruction),
            last_frame: None,
            last_rejected: None,
            last_frame_usable: 0,
            last_estimate: None,
            last_alignment: None,
            last_rms_px: f64::NAN,
            last_command: Twist::default(),
            last_tick_ns: None,
            converged_since_ns: None,
            consecutive_failures: 0,
            frames_rejected: 0,
            stale_ticks: 0,
            tracking_failures: 0,
        })
    }

    /// The configuration in force.
    pub fn config(&self) -> &ServoConfig {
        &self.config
    }

    /// The desired camera pose in the canonical frame.
    pub fn desired_canonical(&self) -> &CanonicalCameraPose {
        &self.desired
    }

    /// Current state.
    pub fn state(&self) -> ServoState {
        self.state
    }

    /// The target's reconstruction.
    pub fn reconstruction(&self) -> &Reconstruction {
        &self.reconstruction
    }

    /// Starts over from `WaitingForTarget`, keeping the configuration and counters.
    pub fn restart(&mut self) {
        self.state = ServoState::WaitingForTarget;
        self.stereo = StereoPhase::FirstView {
            still_since_ns: None,
        };
        self.first_view = None;
        self.reconstruction.reset();
        self.last_estimate = None;
        self.last_alignment = None;
        self.converged_since_ns = None;
        self.consecutive_failures = 0;
    }

    /// One control step. Never panics; the command is always finite and within the limits.
    pub fn tick(&mut self, input: &TickInput<'_>) -> TickOutput {
        let now = input.now_ns;
        let dt_s = match self.last_tick_ns {
            Some(prev) if now > prev => (now - prev) as f64 * 1e-9,
            _ => 0.0,
        };
        self.last_tick_ns = Some(now);

        let mut status = ServoStatus {
            state: self.state,
            hold_reason: HoldReason::None,
            processed_frame: None,
            keypoints_used: self.last_frame_usable,
            map_points: self.reconstruction.point_count(),
            alignment: self.last_alignment.map(|a| a.method),
            world_from_camera: None,
            world_from_desired_camera: None,
            position_error_m: f64::NAN,
            rotation_error_rad: f64::NAN,
            yaw_error_rad: f64::NAN,
            reprojection_rms_px: self.last_rms_px,
            frames_rejected: 0,
            stale_ticks: 0,
            tracking_failures: 0,
        };

        let wanted = self.step(input, &mut status);
        let twist = match wanted {
            Ok(t) if t.is_finite() => t,
            Ok(_) => {
                status.hold_reason = HoldReason::NonFiniteCommand;
                Twist::default()
            }
            Err(reason) => {
                status.hold_reason = reason;
                Twist::default()
            }
        };
        // Holds stop at once; commands ramp within the acceleration limits.
        let limited = if status.hold_reason == HoldReason::None {
            saturate(
                &rate_limit(
                    &self.last_command,
                    &saturate(&twist, &self.config.limits),
                    dt_s,
                    &self.config.limits,
                ),
                &self.config.limits,
            )
        } else {
            Twist::default()
        };
        let limited = if limited.is_finite() {
            limited
        } else {
            Twist::default()
        };
        self.last_command = limited;

        status.state = self.state;
        status.map_points = self.reconstruction.point_count();
        status.alignment = self.last_alignment.map(|a| a.method);
        status.frames_rejected = self.frames_rejected;
        status.stale_ticks = self.stale_ticks;
        status.tracking_failures = self.tracking_failures;
        let frame = match self.config.mode {
            ControlMode::FreeCamera6Dof => CommandFrame::Camera,
            ControlMode::Quadcopter4Dof => CommandFrame::Body,
        };
        let command = if status.hold_reason == HoldReason::None {
            VelocityCommand {
                time_ns: now,
                frame,
                hold: 0,
                linear_m_s: [limited.linear.x, limited.linear.y, limited.linear.z],
                angular_rad_s: [limited.angular.x, limited.angular.y, limited.angular.z],
            }
        } else {
            VelocityCommand::hold(now, frame)
        };
        TickOutput { command, status }
    }

    /// Takes the latest frame if it is new and valid; `Ok(None)` when there is nothing new.
    fn take_frame(&mut self, input: &TickInput<'_>) -> Result<Option<ViewObservation>, HoldReason> {
        let Some(frame) = input.frame else {
            return match self.last_frame {
                None => Err(HoldReason::NoFrame),
                Some(_) => Ok(None),
            };
        };
        let key = (frame.sequence, frame.capture_time_ns);
        if self.last_frame == Some(key) {
            return Ok(None);
        }
        if self.last_rejected == Some(key) {
            return Ok(None);
        }
        // A restarted publisher starts its sequence again; only capture time must not go back.
        if frame.validate(self.last_frame.map(|(_, t)| t)).is_err() {
            self.frames_rejected += 1;
            self.last_rejected = Some(key);
            return Err(HoldReason::InvalidFrame);
        }
        self.last_frame = Some(key);
        let obs = observe(frame, &self.config.intrinsics, self.config.min_confidence);
        self.last_frame_usable = usable_count(&obs);
        Ok(Some(obs))
    }

    fn frame_is_stale(&self, now_ns: u64) -> bool {
        match self.last_frame {
            None => true,
            Some((_, capture)) => now_ns.saturating_sub(capture) > self.config.stale_timeout_ns,
        }
    }

    fn step(
        &mut self,
        input: &TickInput<'_>,
        status: &mut ServoStatus,
    ) -> Result<Twist, HoldReason> {
        let world_from_body = vehicle_pose(input.vehicle).ok_or(HoldReason::InvalidVehicleState)?;
        let odometry_camera = world_from_body * self.config.body_from_camera;
        let fresh = self.take_frame(input)?;
        if let Some(obs) = &fresh {
            status.processed_frame = input.frame.map(|f| f.sequence);
            status.keypoints_used = usable_count(obs);
        }
        if self.frame_is_stale(input.now_ns) {
            self.stale_ticks += 1;
            self.converged_since_ns = None;
            return Err(HoldReason::StaleKeypoints);
        }
        if self.last_frame_usable < self.config.min_keypoints {
            return Err(HoldReason::TooFewKeypoints);
        }
        match self.state {
            ServoState::WaitingForTarget => {
                self.state = ServoState::StereoInit;
                self.stereo = StereoPhase::FirstView {
                    still_since_ns: None,
                };
                self.first_view = None;
                self.stereo_step(input, fresh.as_ref(), &odometry_camera)
            }
            ServoState::StereoInit => self.stereo_step(input, fresh.as_ref(), &odometry_camera),
            ServoState::Servoing | ServoState::Converged => {
                self.servo_step(input, fresh.as_ref(), &odometry_camera, status)
            }
        }
    }

    /// The sideways move along the camera's x axis, in the command frame.
    fn stereo_twist(&self) -> Twist {
        let v = self.config.stereo_speed_m_s;
        match self.config.mode {
            ControlMode::FreeCamera6Dof => Twist {
                linear: Vector3::new(v, 0.0, 0.0),
                angular: Vector3::zeros(),
            },
            ControlMode::Quadcopter4Dof => {
                let x_cam_in_body = self.config.body_from_camera.rotation * Vector3::x();
                let horizontal = Vector3::new(x_cam_in_body.x, x_cam_in_body.y, 0.0);
                let n = horizontal.norm();
                let dir = if n > 1e-6 {
                    horizontal / n
                } else {
                    Vector3::new(0.0, -1.0, 0.0)
                };
                Twist {
                    linear: dir * v,
                    angular: Vector3::zeros(),
                }
            }
        }
    }

    fn stereo_step(
        &mut self,
        input: &TickInput<'_>,
        fresh: Option<&ViewObservation>,
        odometry_camera: &Pose,
    ) -> Result<Twist, HoldReason> {
        let now = input.now_ns;
        let still = speed(input.vehicle) < self.config.still_speed_m_s;
        let capture = self.last_frame.map_or(0, |(_, t)| t);
        match self.stereo {
            StereoPhase::FirstView { still_since_ns } => {
                let since = if still {
                    still_since_ns.or(Some(now))
                } else {
                    None
                };
                self.stereo = StereoPhase::FirstView {
                    still_since_ns: since,
                };
                match (since, fresh) {
                    (Some(t0), Some(obs)) if capture >= t0 => {
                        self.first_view = Some(StereoView {
                            observation: *obs,
                            world_from_camera: *odometry_camera,
                        });
                        self.stereo = StereoPhase::Moving {
                            start_position: odometry_camera.translation.vector,
                            started_ns: now,
                        };
                        Ok(self.stereo_twist())
                    }
                    _ => Err(HoldReason::Settling),
                }
            }
            StereoPhase::Moving {
                start_position,
                started_ns,
            } => {
                let moved = (odometry_camera.translation.vector - start_position).norm();
                if now.saturating_sub(started_ns) > self.config.stereo_timeout_ns {
                    self.restart();
                    return Err(HoldReason::Settling);
                }
                if moved >= self.config.stereo_baseline_m {
                    self.stereo = StereoPhase::SecondView {
                        still_since_ns: None,
                        started_ns,
                    };
                    Err(HoldReason::Settling)
                } else {
                    Ok(self.stereo_twist())
                }
            }
            StereoPhase::SecondView {
                still_since_ns,
                started_ns,
            } => {
                if now.saturating_sub(started_ns) > self.config.stereo_timeout_ns {
                    self.restart();
                    return Err(HoldReason::Settling);
                }
                let since = if still {
                    still_since_ns.or(Some(now))
                } else {
                    None
                };
                self.stereo = StereoPhase::SecondView {
                    still_since_ns: since,
                    started_ns,
                };
                let (Some(t0), Some(obs), Some(first)) = (since, fresh, self.first_view) else {
                    return Err(HoldReason::Settling);
                };
                if capture < t0 {
                    return Err(HoldReason::Settling);
                }
                match self.reconstruction.initialize(
                    &first.observation,
                    &first.world_from_camera,
                    obs,
                    odometry_camera,
                ) {
                    Ok(_) => {
                        self.state = ServoState::Servoing;
                        self.last_estimate = Some((*odometry_camera, *odometry_camera));
                        self.consecutive_failures = 0;
                        Err(HoldReason::Settling)
                    }
                    Err(_) => {
                        self.tracking_failures += 1;
                        self.restart();
                        Err(HoldReason::Settling)
                    }
                }
            }
        }
    }

    fn servo_step(
        &mut self,
        input: &TickInput<'_>,
        fresh: Option<&ViewObservation>,
        odometry_camera: &Pose,
        status: &mut ServoStatus,
    ) -> Result<Twist, HoldReason> {
        if let Some(obs) = fresh {
            let prior = self.propagated_estimate(odometry_camera);
            match self.reconstruction.track(obs, prior.as_ref()) {
                Ok(report) => {
                    self.consecutive_failures = 0;
                    self.last_estimate = Some((report.world_from_camera, *odometry_camera));
                    self.last_rms_px = report.rms_residual * self.config.intrinsics.mean_focal_px();
                    status.reprojection_rms_px = self.last_rms_px;
                    let points: KeypointSet = self.reconstruction.points();
                    let weights = [1.0; MAX_KEYPOINTS];
                    if let Ok(a) = align(
                        &points,
                        &self.category.canonical,
                        &self.canonical_template,
                        &weights,
                    ) {
                        self.last_alignment = Some(a);
                    }
                }
                Err(_) => {
                    self.tracking_failures += 1;
                    self.consecutive_failures += 1;
                    if self.consecutive_failures >= self.config.max_tracking_failures {
                        self.restart();
                    }
                    return Err(HoldReason::TrackingLost);
                }
            }
        }
        let current = self
            .propagated_estimate(odometry_camera)
            .ok_or(HoldReason::TrackingLost)?;
        let alignment = self.last_alignment.ok_or(HoldReason::NoAlignment)?;
        let desired = induce(&alignment.canonical_from_object, &self.desired);
        status.world_from_camera = Some(current);
        status.world_from_desired_camera = Some(desired);

        let error = PoseError::between(&current, &desired);
        let body_from_camera = self.config.body_from_camera;
        let level_current = LevelPose::from_camera(&current, &body_from_camera);
        let level_desired = LevelPose::from_camera(&desired, &body_from_camera);
        let yaw_error = wrap_angle(level_current.yaw - level_desired.yaw);
        status.position_error_m = error.translation.norm();
        status.rotation_error_rad = rotation_angle(&error.rotation);
        status.yaw_error_rad = yaw_error;

        let (angle_error, twist) = match self.config.mode {
            ControlMode::FreeCamera6Dof => {
                let lambda = self.config.gain.gain(error.inf_norm());
                (status.rotation_error_rad, pbvs_6dof(&error, lambda))
            }
            ControlMode::Quadcopter4Dof => {
                let e = (level_current.position - level_desired.position)
                    .amax()
                    .max(libm::fabs(yaw_error));
                let lambda = self.config.gain.gain(e);
                // The error is rotated into the estimate's own level frame, which is the
                // body's frame whatever the odometry's drift.
                (
                    libm::fabs(yaw_error),
                    pbvs_4dof(&level_current, &level_desired, lambda),
                )
            }
        };

        let inside = status.position_error_m < self.config.converged_position_m
            && angle_error < self.config.converged_rotation_rad;
        if inside {
            let since = *self.converged_since_ns.get_or_insert(input.now_ns);
            if input.now_ns.saturating_sub(since) >= self.config.converged_dwell_ns {
                self.state = ServoState::Converged;
            }
        } else {
            self.converged_since_ns = None;
            if self.state == ServoState::Converged
                && (status.position_error_m > 2.0 * self.config.converged_position_m
                    || angle_error > 2.0 * self.config.converged_rotation_rad)
            {
                self.state = ServoState::Servoing;
            }
        }
        // Converged still servos (small corrections keep it there); telemetry says so.
        Ok(twist)
    }

    /// The last estimate carried forward by the odometry's motion since it was made.
    fn propagated_estimate(&self, odometry_camera: &Pose) -> Option<Pose> {
        let (estimate, odometry_then) = self.last_estimate?;
        let moved = odometry_then.inverse() * odometry_camera;
        let p = estimate * moved;
        if pose_is_finite(&p) {
            Some(p)
        } else {
            None
        }
    }
}

/// The empty keypoint set, re-exported for hosts building models.
pub const NO_KEYPOINTS: KeypointSet = EMPTY_KEYPOINT_SET;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::category::CAR;
    use nalgebra::Translation3;
    use proptest::prelude::*;
    use shm_schemas::{vehicle_flags, Keypoint};

    const MEAN_CAR: [[f64; 3]; 14] = [
        [2.5447, -3.7577, -1.5125],
        [-3.0188, -3.8300, -1.5128],
        [2.2950, 3.4357, -1.2746],
        [-2.8187, 3.3599, -1.2430],
        [1.8002, -5.7926, -0.2371],
        [-2.2685, -5.8769, -0.2381],
        [1.5809, 5.3567, 0.2227],
        [-2.1554, 5.3089, 0.2352],
        [2.6917, -1.6341, 0.8413],
        [-3.1261, -1.7055, 0.8464],
        [1.6331, -0.9118, 1.9708],
        [-2.0508, -0.9471, 1.9701],
        [1.4829, 2.6154, 2.0137],
        [-1.9433, 2.6160, 2.0160],
    ];

    fn car() -> KeypointSet {
        let mut s = EMPTY_KEYPOINT_SET;
        for (p, q) in s.iter_mut().zip(MEAN_CAR.iter()) {
            *p = Some(Point3::new(q[0], q[1], q[2]) * 0.4);
        }
        s
    }

    /// A camera 8 m from the car's left side, looking at it (camera z towards the car).
    fn side_camera() -> Pose {
        let r = nalgebra::Matrix3::new(0.0, 0.0, -1.0, 1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
        Pose::from_parts(
            Translation3::new(8.0, 0.0, 0.3),
            crate::geometry::rotation_from_matrix(&r),
        )
    }

    fn frame_from(
        world_from_camera: &Pose,
        model: &KeypointSet,
        seq: u64,
        t_ns: u64,
    ) -> KeypointFrame {
        let cam = CameraIntrinsics::bebop2();
        let mut f = KeypointFrame {
            sequence: seq,
            capture_time_ns: t_ns,
            publish_time_ns: t_ns,
            image_width_px: cam.width_px,
            image_height_px: cam.height_px,
            keypoint_count: 14,
            ..KeypointFrame::default()
        };
        let camera_from_world = world_from_camera.inverse();
        for (kp, p) in f.keypoints.iter_mut().zip(model.iter()) {
            if let Some(px) = p.and_then(|p| cam.project(&(camera_from_world * p).coords)) {
                if cam.contains(&px) {
                    *kp = Keypoint::detected(px.x, px.y, 1.0);
                }
            }
        }
        f
    }

    fn vehicle_at(pose: &Pose, t_ns: u64) -> VehicleState {
        let q = pose.rotation.into_inner();
        VehicleState {
            time_ns: t_ns,
            flags: vehicle_flags::POSE_VALID,
            position_m: [pose.translation.x, pose.translation.y, pose.translation.z],
            orientation_wxyz: [q.w, q.i, q.j, q.k],
            ..VehicleState::default()
        }
    }

    fn free_camera_servo() -> Servo {
        let config = ServoConfig {
            mode: ControlMode::FreeCamera6Dof,
            ..ServoConfig::default()
        };
        let desired = DesiredView {
            source_from_camera: side_camera(),
        };
        Servo::new(config, &CAR, &car(), &desired).unwrap()
    }

    #[test]
    fn rejects_bad_configuration_naming_the_field() {
        let desired = DesiredView {
            source_from_camera: side_camera(),
        };
        let bad = ServoConfig {
            min_keypoints: 2,
            ..ServoConfig::default()
        };
        assert_eq!(
            Servo::new(bad, &CAR, &car(), &desired).err(),
            Some(ServoConfigError::OutOfRange("min_keypoints"))
        );
        let bad = ServoConfig {
            stereo_baseline_m: f64::NAN,
            ..ServoConfig::default()
        };
        assert_eq!(
            Servo::new(bad, &CAR, &car(), &desired).err(),
            Some(ServoConfigError::OutOfRange("stereo_baseline_m"))
        );
        let mut no_wheels = car();
        no_wheels[3] = None;
        assert!(matches!(
            Servo::new(ServoConfig::default(), &CAR, &no_wheels, &desired),
            Err(ServoConfigError::SourceModel(_))
        ));
    }

    #[test]
    fn holds_without_frames_and_on_stale_or_invalid_ones() {
        let mut servo = free_camera_servo();
        let camera = side_camera();
        let v = vehicle_at(&camera, 0);
        let out = servo.tick(&TickInput {
            now_ns: 0,
            frame: None,
            vehicle: &v,
        });
        assert_eq!(
            (out.command.hold, out.status.hold_reason),
            (1, HoldReason::NoFrame)
        );

        let good = frame_from(&camera, &car(), 0, 1_000_000);
        let out = servo.tick(&TickInput {
            now_ns: 1_000_000,
            frame: Some(&good),
            vehicle: &v,
        });
        assert_eq!(out.status.state, ServoState::StereoInit);
        assert_eq!(out.status.processed_frame, Some(0));

        // the same frame, past the staleness timeout: hold within one tick
        let late = 1_000_000 + servo.config().stale_timeout_ns + 1;
        let out = servo.tick(&TickInput {
            now_ns: late,
            frame: Some(&good),
            vehicle: &v,
        });
        assert_eq!(
            (out.command.hold, out.status.hold_reason),
            (1, HoldReason::StaleKeypoints)
        );
        assert_eq!(out.status.stale_ticks, 1);

        // a NaN keypoint is rejected and counted, once
        let mut bad = frame_from(&camera, &car(), 1, late);
        bad.keypoints[2].u_px = f64::NAN;
        let out = servo.tick(&TickInput {
            now_ns: late,
            frame: Some(&bad),
            vehicle: &v,
        });
        assert_eq!(out.status.hold_reason, HoldReason::InvalidFrame);
        let out = servo.tick(&TickInput {
            now_ns: late + 1,
            frame: Some(&bad),
            vehicle: &v,
        });
        assert_eq!(out.status.frames_rejected, 1);
        assert_eq!(out.command.hold, 1);

        // too few keypoints
        let mut few = frame_from(&camera, &car(), 2, late + 2);
        for kp in few.keypoints.iter_mut().skip(3) {
            kp.flags = 0;
        }
        let out = servo.tick(&TickInput {
            now_ns: late + 2,
            frame: Some(&few),
            vehicle: &v,
        });
        assert_eq!(out.status.hold_reason, HoldReason::TooFewKeypoints);

        // an invalid vehicle state
        let mut lost = v;
        lost.flags = 0;
        let fresh = frame_from(&camera, &car(), 3, late + 3);
        let out = servo.tick(&TickInput {
            now_ns: late + 3,
            frame: Some(&fresh),
            vehicle: &lost,
        });
        assert_eq!(out.status.hold_reason, HoldReason::InvalidVehicleState);
    }

    #[test]
    fn stereo_initialisation_moves_sideways_within_limits() {
        let mut servo = free_camera_servo();
        let camera = side_camera();
        let v = vehicle_at(&camera, 0);
        let mut moved = false;
        for k in 0..10u64 {
            let t = k * 20_000_000;
            let f = frame_from(&camera, &car(), k, t);
            let out = servo.tick(&TickInput {
                now_ns: t,
                frame: Some(&f),
                vehicle: &v,
            });
            if out.command.hold == 0 {
                moved |= out.command.linear_m_s[0] > 0.0;
                assert_eq!(out.command.frame, CommandFrame::Camera);
                let [vx, vy, vz] = out.command.linear_m_s;
                // along the camera's +x only, and ramped within the acceleration limit
                assert!(vx >= 0.0 && vy == 0.0 && vz == 0.0);
                assert!(vx <= servo.config().stereo_speed_m_s + 1e-12);
                assert!(
                    vx <= servo.config().limits.max_linear_accel_m_s2 * 0.02 * (k as f64) + 1e-12
                );
            }
        }
        assert!(moved);
    }

    fn arbitrary_frame() -> impl Strategy<Value = KeypointFrame> {
        let kp =
            (any::<f64>(), any::<f64>(), any::<f32>(), any::<u32>()).prop_map(|(u, v, c, fl)| {
                Keypoint {
                    u_px: u,
                    v_px: v,
                    confidence: c,
                    flags: fl,
                }
            });
        (
            any::<u32>(),
            any::<u64>(),
            any::<u64>(),
            any::<u64>(),
            any::<u32>(),
            any::<u32>(),
            any::<u32>(),
            proptest::array::uniform16(kp),
        )
            .prop_map(|(ver, seq, cap, publ, w, h, n, kps)| KeypointFrame {
                schema_version: if ver % 4 == 0 {
                    ver
                } else {
                    shm_schemas::SCHEMA_VERSION
                },
                sequence: seq % 8,
                capture_time_ns: cap % 4_000_000_000,
                publish_time_ns: publ % 4_000_000_000,
                image_width_px: w % 2000,
                image_height_px: h % 2000,
                keypoint_count: n % 20,
                keypoints: kps,
                ..KeypointFrame::default()
            })
    }

    fn arbitrary_vehicle() -> impl Strategy<Value = VehicleState> {
        (
            any::<u32>(),
            proptest::array::uniform3(-1e3f64..1e3),
            proptest::array::uniform4(any::<f64>()),
            proptest::array::uniform3(any::<f64>()),
        )
            .prop_map(|(flags, p, q, v)| VehicleState {
                flags,
                position_m: p,
                orientation_wxyz: q,
                velocity_m_s: v,
                ..VehicleState::default()
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]
        #[test]
        fn garbage_never_panics_and_commands_stay_within_limits(
            steps in proptest::collection::vec((arbitrary_frame(), arbitrary_vehicle(), 0u64..100_000_000), 1..40)
        ) {
            let mut servo = free_camera_servo();
            let limits = servo.config().limits;
            let mut now = 0u64;
            for (frame, vehicle, dt) in &steps {
                now += dt;
                let out = servo.tick(&TickInput { now_ns: now, frame: Some(frame), vehicle });
                let lin = Vector3::from(out.command.linear_m_s);
                let ang = Vector3::from(out.command.angular_rad_s);
                prop_assert!(lin.iter().chain(ang.iter()).all(|v| v.is_finite()));
                prop_assert!(lin.norm() <= limits.max_linear_m_s * (1.0 + 1e-12));
                prop_assert!(ang.norm() <= limits.max_angular_rad_s * (1.0 + 1e-12));
            }
        }
    }
}
