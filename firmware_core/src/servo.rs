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
use nalgebra::{Matrix3, Point2, Point3, Translation3, Vector2, Vector3};
use shm_schemas::{CommandFrame, KeypointFrame, VehicleState, VelocityCommand, MAX_KEYPOINTS};

use crate::alignment::{align, canonical_alignment, transform_set, Alignment, AlignmentMethod};
use crate::camera::{CameraIntrinsics, IntrinsicsError};
use crate::category::{CategoryModel, KeypointSet, EMPTY_KEYPOINT_SET};
use crate::convergence::ErrorFilter;
use crate::geometry::{
    pose_is_finite, rotation_angle, rotation_from_matrix, wrap_angle, yaw_rotation, Pose,
};
use crate::guidance::{
    detour_side, detour_waypoint, distance_from_centre, heading_towards, keep_out, segment_blocked,
    standoff_disc, StandoffDisc,
};
use crate::induction::{induce, to_canonical, CanonicalCameraPose};
use crate::pbvs::{
    pbvs_4dof, pbvs_6dof, rate_limit, saturate, ControlConfigError, GainSchedule, LevelPose,
    PoseError, Twist, VelocityLimits,
};
use crate::pnp::{solve_pnp, PnpConfig, PnpError};
use crate::reconstruction::{
    Reconstruction, ReconstructionConfig, ReconstructionError, ViewObservation,
};
use crate::symmetry::{complete_by_symmetry, fit_symmetry_plane};

/// A search ends when the optical axis is this close to the last sighting's heading.
const SEARCH_DONE_RAD: f64 = 0.05;
/// How far round the standoff disc one detour waypoint leads (radians).
const DETOUR_STEP_RAD: f64 = 0.6;
/// Beyond this estimated distance from the goal, a template-aligned servo faces the car.
const TEMPLATE_FACING_DISTANCE_M: f64 = 1.0;
/// A frame with this many keypoints on map points sees the car, even when too few to
/// track.
const SEEN_MAP_POINTS: u32 = 3;
/// Gain of the turn that faces the car, 1/s.
const FACING_GAIN: f64 = 1.0;
/// The standoff check looks this far ahead along the commanded velocity (seconds).
const KEEP_OUT_LOOKAHEAD_S: f64 = 1.5;
/// A straight path to the goal must pass this many standoff radii from the car.
const PATH_CLEARANCE: f64 = 1.25;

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
    /// The target stands upright in the odometry frame (world +z up, a car on the ground):
    /// its symmetry plane is vertical and template fits keep it level. Default true.
    pub upright_target: bool,
    /// Converged also below this fraction of the desired camera's distance from the car's
    /// centre (the larger of the two thresholds applies), default 0.01.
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
            converged_relative_position: 0.01,
            convergence_filter_ns: 400_000_000,
            dead_reckoning_timeout_ns: 15_000_000_000,
            search_after_ns: 1_000_000_000,
            search_max_turn_rad: core::f64::consts::PI,
            standoff_margin_m: 1.0,
            pose_filter_ns: 1_000_000_000,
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
    /// The alignment's uncertainty, canonical units (NaN when not aligned).
    pub alignment_uncertainty: f64,
    /// The low-pass filtered position error the convergence test reads, metres.
    pub filtered_position_error_m: f64,
    /// Spread of the position error estimate about its filtered value, metres.
    pub position_error_spread_m: f64,
    /// The convergence test's position threshold this tick, metres.
    pub converged_threshold_m: f64,
    /// Horizontal distance of the camera from the car's centre, metres (NaN when unknown).
    pub standoff_distance_m: f64,
    /// Radius of the disc round the car the camera keeps out of, metres (NaN when unknown).
    pub standoff_radius_m: f64,
    /// What the command is steering by.
    pub guidance: Guidance,
}

/// What the servo's command is steering by.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[repr(u32)]
pub enum Guidance {
    /// Nothing (a hold) or the stereo manoeuvre.
    #[default]
    None = 0,
    /// PBVS straight to the induced pose.
    Pbvs = 1,
    /// PBVS with the heading turned to face the car (out of sight or aligned by template).
    FacingCar = 2,
    /// Round the standoff disc, facing the car.
    Detour = 3,
    /// Turning towards where the car was last seen (no map yet).
    Search = 4,
}

/// The search without a map: how far it has turned.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
struct SearchState {
    turned_rad: f64,
    last_heading: Option<f64>,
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
    /// Capture time of the last frame tracked against the map.
    last_tracked_ns: Option<u64>,
    /// Capture time of the last frame that saw the car: at least [`SEEN_MAP_POINTS`] of its
    /// keypoints on map points, tracked or not.
    last_seen_ns: Option<u64>,
    /// Heading of the car's last sighting and its capture time.
    last_sighting: Option<(f64, u64)>,
    search: SearchState,
    error_filter: ErrorFilter,
    last_filter_ns: Option<u64>,
    /// The side a detour round the car goes, kept until the line is clear.
    detour_side: Option<i8>,
    /// The last alignment rests on the confident points only.
    aligned_on_confident: bool,
    /// Sign of the stereo move relative to `stereo_speed_m_s`; flips at each restart.
    stereo_side: f64,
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

/// Heading of the optical axis about world +z; `None` when it is vertical.
fn optical_heading(world_from_camera: &Pose) -> Option<f64> {
    let axis = world_from_camera.rotation * Vector3::z();
    (libm::hypot(axis.x, axis.y) > 1e-6).then(|| libm::atan2(axis.y, axis.x))
}

/// A pure turn about world +z at `rate`, in the configured command frame.
fn yaw_twist(config: &ServoConfig, world_from_camera: &Pose, rate: f64) -> Option<Twist> {
    let angular = match config.mode {
        ControlMode::Quadcopter4Dof => Vector3::new(0.0, 0.0, rate),
        ControlMode::FreeCamera6Dof => {
            world_from_camera.rotation.inverse() * Vector3::new(0.0, 0.0, rate)
        }
    };
    let t = Twist {
        linear: Vector3::zeros(),
        angular,
    };
    t.is_finite().then_some(t)
}

/// `target`'s position with an orientation that looks from `from` at `centre`: the
/// 4-DOF heading that points the optical axis there, or (6-DOF) a look-at without roll.
fn facing(target: &Pose, from: &Vector3<f64>, centre: &Vector3<f64>, config: &ServoConfig) -> Pose {
    let Some(heading) = heading_towards(from, centre) else {
        return *target;
    };
    let rotation = match config.mode {
        ControlMode::Quadcopter4Dof => {
            let axis_body = config.body_from_camera.rotation * Vector3::z();
            let yaw = heading - libm::atan2(axis_body.y, axis_body.x);
            yaw_rotation(yaw) * config.body_from_camera.rotation
        }
        ControlMode::FreeCamera6Dof => {
            let z = (centre - from).normalize();
            let x = z.cross(&Vector3::z());
            if !(x.norm() > 1e-6) {
                return *target;
            }
            let x = x.normalize();
            let y = z.cross(&x);
            rotation_from_matrix(&Matrix3::from_columns(&[x, y, z]))
        }
    };
    Pose::from_parts(target.translation, rotation)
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
            last_tracked_ns: None,
            last_seen_ns: None,
            last_sighting: None,
            search: SearchState::default(),
            error_filter: ErrorFilter::default(),
            last_filter_ns: None,
            detour_side: None,
            aligned_on_confident: false,
            stereo_side: 1.0,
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

    /// Starts over from `WaitingForTarget`, keeping the configuration and counters; the next
    /// stereo move goes the other way.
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
        self.last_tracked_ns = None;
        self.last_seen_ns = None;
        self.stereo_side = -self.stereo_side;
        self.search = SearchState::default();
        self.error_filter.reset();
        self.last_filter_ns = None;
        self.detour_side = None;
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
            alignment_uncertainty: f64::NAN,
            filtered_position_error_m: f64::NAN,
            position_error_spread_m: f64::NAN,
            converged_threshold_m: f64::NAN,
            standoff_distance_m: f64::NAN,
            standoff_radius_m: f64::NAN,
            guidance: Guidance::None,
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
                frame: frame.into(),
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
        let taken = self.take_frame(input);
        if let Ok(Some(obs)) = &taken {
            status.processed_frame = input.frame.map(|f| f.sequence);
            status.keypoints_used = usable_count(obs);
            self.note_sighting(obs, &odometry_camera, input);
        }
        // With a map and an induced pose in the odometry frame the servo flies on: a bad or
        // sparse frame only means no new measurement this tick. Stale frames are another
        // matter: perception has stopped delivering, and the servo holds (keeping the map)
        // until it delivers again.
        if matches!(self.state, ServoState::Servoing | ServoState::Converged) {
            if self.frame_is_stale(input.now_ns) {
                self.stale_ticks += 1;
                self.converged_since_ns = None;
                return Err(HoldReason::StaleKeypoints);
            }
            let fresh = taken.ok().flatten();
            return self.servo_step(input, fresh.as_ref(), &odometry_camera, status);
        }
        let fresh = taken?;
        if self.frame_is_stale(input.now_ns) {
            self.stale_ticks += 1;
            self.converged_since_ns = None;
            return Err(HoldReason::StaleKeypoints);
        }
        // The sideways move flies on odometry, and its second view needs only what it
        // shares with the first (at least `min_init_points` triangulated): a sparse frame
        // there does not stop the initialisation.
        let moving = self.state == ServoState::StereoInit
            && matches!(
                self.stereo,
                StereoPhase::Moving { .. } | StereoPhase::SecondView { .. }
            );
        if self.last_frame_usable < self.config.min_keypoints && !moving {
            let turn = self
                .search_twist(input.now_ns, &odometry_camera)
                .ok_or(HoldReason::TooFewKeypoints)?;
            status.guidance = Guidance::Search;
            return Ok(turn);
        }
        self.search = SearchState::default();
        match self.state {
            ServoState::WaitingForTarget => {
                self.state = ServoState::StereoInit;
                self.stereo = StereoPhase::FirstView {
                    still_since_ns: None,
                };
                self.first_view = None;
                self.stereo_step(input, fresh.as_ref(), &odometry_camera)
            }
            _ => self.stereo_step(input, fresh.as_ref(), &odometry_camera),
        }
    }

    /// Remembers where the car was seen: the heading of its keypoints' mean ray.
    fn note_sighting(
        &mut self,
        obs: &ViewObservation,
        odometry_camera: &Pose,
        input: &TickInput<'_>,
    ) {
        let (mut sum, mut n) = (Vector2::zeros(), 0u32);
        for (x, w) in obs.image_points.iter().zip(obs.weights.iter()) {
            if *w > 0.0 {
                sum += x;
                n += 1;
            }
        }
        if n == 0 {
            return;
        }
        let mean = sum / f64::from(n);
        let ray = odometry_camera.rotation * Vector3::new(mean.x, mean.y, 1.0);
        if ray.x.is_finite() && ray.y.is_finite() && (ray.x != 0.0 || ray.y != 0.0) {
            let capture = input.frame.map_or(input.now_ns, |f| f.capture_time_ns);
            self.last_sighting = Some((libm::atan2(ray.y, ray.x), capture));
        }
    }

    /// Without a map: once the car has been out of sight for `search_after_ns`, turn
    /// towards where it was last seen, at most `search_max_turn_rad` in all, then hold.
    fn search_twist(&mut self, now_ns: u64, odometry_camera: &Pose) -> Option<Twist> {
        let (bearing, seen_ns) = self.last_sighting?;
        if now_ns.saturating_sub(seen_ns) < self.config.search_after_ns {
            return None;
        }
        let heading = optical_heading(odometry_camera)?;
        if let Some(prev) = self.search.last_heading {
            self.search.turned_rad += libm::fabs(wrap_angle(heading - prev));
        }
        self.search.last_heading = Some(heading);
        let remaining = wrap_angle(bearing - heading);
        if self.search.turned_rad >= self.config.search_max_turn_rad
            || libm::fabs(remaining) < SEARCH_DONE_RAD
        {
            return None;
        }
        yaw_twist(
            &self.config,
            odometry_camera,
            remaining.signum() * self.config.limits.max_angular_rad_s,
        )
    }

    fn servo_step(
        &mut self,
        input: &TickInput<'_>,
        fresh: Option<&ViewObservation>,
        odometry_camera: &Pose,
        status: &mut ServoStatus,
    ) -> Result<Twist, HoldReason> {
        if let Some(obs) = fresh {
            let on_map = obs
                .weights
                .iter()
                .enumerate()
                .filter(|(i, w)| **w > 0.0 && self.reconstruction.point(*i).is_some())
                .count() as u32;
            if on_map >= SEEN_MAP_POINTS {
                self.last_seen_ns = self.last_frame.map(|(_, t)| t);
            }
        }
        let sparse = fresh.filter(|obs| usable_count(obs) < self.config.min_keypoints);
        if let Some(obs) = sparse {
            // Too few keypoints to track, enough to grow and firm up the map.
            self.reconstruction
                .add_view_from_odometry(obs, odometry_camera);
            self.realign();
        }
        let trackable = fresh.filter(|obs| usable_count(obs) >= self.config.min_keypoints);
        if let Some(obs) = trackable {
            let prior = self.propagated_estimate(odometry_camera);
            match self.reconstruction.track_with_odometry(
                obs,
                prior.as_ref(),
                Some(odometry_camera),
            ) {
                Ok(report) => {
                    self.consecutive_failures = 0;
                    let capture = self.last_frame.map(|(_, t)| t);
                    let since_s = match (self.last_tracked_ns, capture) {
                        (Some(a), Some(b)) => b.saturating_sub(a) as f64 * 1e-9,
                        _ => f64::INFINITY,
                    };
                    self.last_tracked_ns = capture;
                    let estimate = match prior {
                        Some(p) => self.fuse_pose(&p, &report.world_from_camera, since_s),
                        None => report.world_from_camera,
                    };
                    self.last_estimate = Some((estimate, *odometry_camera));
                    self.last_rms_px = report.rms_residual * self.config.intrinsics.mean_focal_px();
                    status.reprojection_rms_px = self.last_rms_px;
                    self.realign();
                }
                // A frame that shows mostly what the map lacks is no failure: its new
                // keypoints went into the map from the odometry pose.
                Err(ReconstructionError::TooFewCommonPoints { .. }) => {}
                Err(_) => {
                    self.tracking_failures += 1;
                    self.consecutive_failures += 1;
                    if self.consecutive_failures >= self.config.max_tracking_failures {
                        self.restart();
                        return Err(HoldReason::TrackingLost);
                    }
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
        status.alignment_uncertainty = alignment.uncertainty;

        let error = PoseError::between(&current, &desired);
        let body_from_camera = self.config.body_from_camera;
        let level_current = LevelPose::from_camera(&current, &body_from_camera);
        let level_desired = LevelPose::from_camera(&desired, &body_from_camera);
        let yaw_error = wrap_angle(level_current.yaw - level_desired.yaw);
        status.position_error_m = error.translation.norm();
        status.rotation_error_rad = rotation_angle(&error.rotation);
        status.yaw_error_rad = yaw_error;
        let angle_error = match self.config.mode {
            ControlMode::FreeCamera6Dof => status.rotation_error_rad,
            ControlMode::Quadcopter4Dof => libm::fabs(yaw_error),
        };
        self.update_convergence(input.now_ns, status, angle_error, &alignment, &desired);

        // Flying on odometry alone is bounded: the map drifts with it.
        let unseen_ns = self
            .last_seen_ns
            .map_or(u64::MAX, |t| input.now_ns.saturating_sub(t));
        if unseen_ns > self.config.dead_reckoning_timeout_ns {
            // Too long on odometry alone: stop, turn to face the car's map once, then hold.
            self.converged_since_ns = None;
            let reason = HoldReason::TooFewKeypoints;
            let centre = alignment
                .canonical_from_object
                .inverse_transform_point(&Point3::origin())
                .coords;
            let remaining = heading_towards(&current.translation.vector, &centre)
                .zip(optical_heading(&current))
                .map(|(want, have)| wrap_angle(want - have));
            return match remaining {
                Some(r) if libm::fabs(r) > SEARCH_DONE_RAD => {
                    status.guidance = Guidance::Search;
                    yaw_twist(
                        &self.config,
                        &current,
                        (r * FACING_GAIN).clamp(
                            -self.config.limits.max_angular_rad_s,
                            self.config.limits.max_angular_rad_s,
                        ),
                    )
                    .ok_or(reason)
                }
                _ => Err(reason),
            };
        }
        let car_in_view = unseen_ns < self.config.search_after_ns;
        self.guide(&current, &desired, &alignment, car_in_view, status)
    }

    /// The odometry-propagated `prior` pulled towards the PnP pose `measured` by the
    /// complementary filter of `pose_filter_ns`, `since_s` after the last measurement.
    fn fuse_pose(&self, prior: &Pose, measured: &Pose, since_s: f64) -> Pose {
        let tau_s = self.config.pose_filter_ns as f64 * 1e-9;
        if !(tau_s > 0.0) || !self.config.reconstruction.keyframes_on_odometry {
            return *measured;
        }
        let alpha = 1.0 - libm::exp(-since_s.max(0.0) / tau_s);
        let translation = prior
            .translation
            .vector
            .lerp(&measured.translation.vector, alpha);
        let Some(rotation) = prior.rotation.try_slerp(&measured.rotation, alpha, 1e-9) else {
            return *measured;
        };
        let fused = Pose::from_parts(Translation3::from(translation), rotation);
        if pose_is_finite(&fused) {
            fused
        } else {
            *measured
        }
    }

    /// Aligns the map again: it grows and firms up with each frame. The confident points
    /// align it unless they can only guess (a template fit) where all the points, some
    /// still resting on few views (right after the stereo start), give the protocol.
    fn realign(&mut self) {
        let up = Vector3::z();
        let up = self.config.upright_target.then_some(&up);
        let confident = self.reconstruction.confident_points();
        let by_confident = align(&confident, &self.category, &self.canonical_template, up).ok();
        let guess = by_confident.is_none_or(|a| a.method == AlignmentMethod::Template);
        let by_all = if guess {
            let all = self.reconstruction.points();
            align(&all, &self.category, &self.canonical_template, up)
                .ok()
                .filter(|a| a.method != AlignmentMethod::Template || by_confident.is_none())
        } else {
            None
        };
        match (by_all, by_confident) {
            (Some(a), _) => {
                self.last_alignment = Some(a);
                self.aligned_on_confident = false;
            }
            (None, Some(a)) => {
                self.last_alignment = Some(a);
                self.aligned_on_confident = true;
            }
            (None, None) => {}
        }
    }

    /// The convergence test on the filtered error estimate (see [`crate::convergence`]).
    fn update_convergence(
        &mut self,
        now_ns: u64,
        status: &mut ServoStatus,
        angle_error: f64,
        alignment: &Alignment,
        desired: &Pose,
    ) {
        let dt_s = self
            .last_filter_ns
            .map_or(0.0, |t| now_ns.saturating_sub(t) as f64 * 1e-9);
        self.last_filter_ns = Some(now_ns);
        let tau_s = self.config.convergence_filter_ns as f64 * 1e-9;
        self.error_filter
            .update(status.position_error_m, angle_error, dt_s, tau_s);
        status.filtered_position_error_m = self.error_filter.position_m();
        status.position_error_spread_m = self.error_filter.position_spread_m();
        let car_centre = alignment
            .canonical_from_object
            .inverse_transform_point(&Point3::origin());
        let distance = (desired.translation.vector - car_centre.coords).norm();
        let threshold = self
            .config
            .converged_position_m
            .max(self.config.converged_relative_position * distance);
        status.converged_threshold_m = threshold;
        let (position, angle) = (
            self.error_filter.position_m(),
            self.error_filter.angle_rad(),
        );
        if position < threshold && angle < self.config.converged_rotation_rad {
            let since = *self.converged_since_ns.get_or_insert(now_ns);
            if now_ns.saturating_sub(since) >= self.config.converged_dwell_ns {
                self.state = ServoState::Converged;
            }
        } else {
            self.converged_since_ns = None;
            if self.state == ServoState::Converged
                && (position > 2.0 * threshold || angle > 2.0 * self.config.converged_rotation_rad)
            {
                self.state = ServoState::Servoing;
            }
        }
    }

    /// PBVS towards the desired pose, or towards a detour waypoint round the car, facing
    /// the car whenever it is out of sight or the path goes round it; the result never
    /// heads into the standoff disc. Converged still servos (small corrections keep it there).
    fn guide(
        &mut self,
        current: &Pose,
        desired: &Pose,
        alignment: &Alignment,
        car_in_view: bool,
        status: &mut ServoStatus,
    ) -> Result<Twist, HoldReason> {
        let points = self.completed_map(alignment);
        let disc = standoff_disc(
            &points,
            &alignment.canonical_from_object,
            &desired.translation.vector,
            self.config.standoff_margin_m,
        );
        let here = current.translation.vector;
        let goal = desired.translation.vector;
        let mut target = *desired;
        // An alignment by template is a guess: far from the goal, look at the car to see
        // more of it rather than at where the guess says the goal looks.
        let mut face_car = !car_in_view
            || (alignment.method == AlignmentMethod::Template
                && status.position_error_m > TEMPLATE_FACING_DISTANCE_M);
        if let Some(disc) = &disc {
            status.standoff_distance_m = distance_from_centre(disc, &here);
            status.standoff_radius_m = disc.radius_m;
            // The path keeps a margin beyond the disc (the vehicle lags its command, the disc
            // grows as the far side is reconstructed); the command itself never enters it.
            let path_disc = StandoffDisc {
                radius_m: (disc.radius_m * PATH_CLEARANCE)
                    .min(0.95 * distance_from_centre(disc, &goal))
                    .max(disc.radius_m),
                ..*disc
            };
            if segment_blocked(&path_disc, &here, &goal) {
                let side = *self
                    .detour_side
                    .get_or_insert_with(|| detour_side(&path_disc, &here, &goal));
                let waypoint = detour_waypoint(&path_disc, &here, &goal, side, DETOUR_STEP_RAD);
                target = Pose::from_parts(Translation3::from(waypoint), desired.rotation);
                face_car = true;
                status.guidance = Guidance::Detour;
            } else {
                self.detour_side = None;
            }
        }
        if face_car {
            if let Some(d) = &disc {
                target = facing(&target, &here, &d.centre, &self.config);
            }
            if status.guidance == Guidance::Pbvs {
                status.guidance = Guidance::FacingCar;
            }
        }
        if status.guidance == Guidance::None {
            status.guidance = Guidance::Pbvs;
        }
        let twist = self.pbvs(current, &target, face_car.then_some(FACING_GAIN));
        Ok(match &disc {
            Some(disc) => self.keep_out_of(disc, current, &twist),
            None => twist,
        })
    }

    /// The map completed by the category's symmetry, as the alignment saw it.
    fn completed_map(&self, alignment: &Alignment) -> KeypointSet {
        let points = if self.aligned_on_confident {
            self.reconstruction.confident_points()
        } else {
            self.reconstruction.points()
        };
        if alignment.method != AlignmentMethod::Symmetry {
            return points;
        }
        let up = Vector3::z();
        let up = self.config.upright_target.then_some(&up);
        match fit_symmetry_plane(
            &points,
            self.category.symmetry_pairs,
            self.category.lengthwise_pairs,
            up,
        ) {
            Some(plane) => complete_by_symmetry(&points, self.category.symmetry_pairs, &plane).0,
            None => points,
        }
    }

    /// The control law of the configured mode towards `target`; `turn_gain` replaces the
    /// gain of the rotation part when given (facing the car must keep up with the motion
    /// round it, which the PBVS gain alone lags by tens of degrees).
    fn pbvs(&self, current: &Pose, target: &Pose, turn_gain: Option<f64>) -> Twist {
        let error = PoseError::between(current, target);
        let mut twist = match self.config.mode {
            ControlMode::FreeCamera6Dof => {
                let lambda = self.config.gain.gain(error.inf_norm());
                pbvs_6dof(&error, lambda)
            }
            ControlMode::Quadcopter4Dof => {
                let body_from_camera = self.config.body_from_camera;
                let level_current = LevelPose::from_camera(current, &body_from_camera);
                let level_target = LevelPose::from_camera(target, &body_from_camera);
                let yaw_error = wrap_angle(level_current.yaw - level_target.yaw);
                let e = (level_current.position - level_target.position)
                    .amax()
                    .max(libm::fabs(yaw_error));
                let lambda = self.config.gain.gain(e);
                // The error is rotated into the estimate's own level frame, which is the
                // body's frame whatever the odometry's drift.
                pbvs_4dof(&level_current, &level_target, lambda)
            }
        };
        if let Some(k) = turn_gain {
            twist.angular = match self.config.mode {
                ControlMode::FreeCamera6Dof => -error.theta_u * k,
                ControlMode::Quadcopter4Dof => {
                    let body_from_camera = self.config.body_from_camera;
                    let yaw_error = wrap_angle(
                        LevelPose::from_camera(current, &body_from_camera).yaw
                            - LevelPose::from_camera(target, &body_from_camera).yaw,
                    );
                    Vector3::new(0.0, 0.0, -yaw_error * k)
                }
            };
        }
        twist
    }

    /// `twist` without the velocity that would take the camera into the disc within a
    /// second.
    fn keep_out_of(&self, disc: &StandoffDisc, current: &Pose, twist: &Twist) -> Twist {
        // The linear velocity in the world frame, whatever the command frame.
        let to_world = match self.config.mode {
            ControlMode::FreeCamera6Dof => current.rotation,
            ControlMode::Quadcopter4Dof => {
                yaw_rotation(LevelPose::from_camera(current, &self.config.body_from_camera).yaw)
            }
        };
        let v_world = to_world * twist.linear;
        let kept = keep_out(
            disc,
            &current.translation.vector,
            &v_world,
            KEEP_OUT_LOOKAHEAD_S,
        );
        Twist {
            linear: to_world.inverse() * kept,
            angular: twist.angular,
        }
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

mod stereo;
#[cfg(test)]
mod tests;
