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
use shm_schemas::{FrameTimeLimit, KeypointFrame, VehicleState, VelocityCommand, MAX_KEYPOINTS};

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

/// A firm alignment is at most this uncertain (canonical units, 1 = the mean wheel
/// distance from the centre: about 1.6 m of a car, so 0.15 is some 25 cm). A less firm
/// one does not replace a firmer one, and the servo does not call a goal it places reached.
const MAX_FIRM_ALIGNMENT_UNCERTAINTY: f64 = 0.15;
/// A search ends when the optical axis is this close to the last sighting's heading.
const SEARCH_DONE_RAD: f64 = 0.05;
/// How far round the standoff disc one detour waypoint leads (radians).
const DETOUR_STEP_RAD: f64 = 0.6;
/// Beyond this estimated distance from the goal, a template-aligned servo faces the car.
const TEMPLATE_FACING_DISTANCE_M: f64 = 1.0;
/// A frame with this many keypoints where the map's points are sees the car, even when
/// too few to track.
const SEEN_MAP_POINTS: u32 = 3;
/// Odometry is carried to a frame's capture time over at most this gap, seconds.
const MAX_EXTRAPOLATION_S: f64 = 0.5;
/// Gain of the turn that faces the car, 1/s.
const FACING_GAIN: f64 = 1.0;
/// The standoff check looks this far ahead along the commanded velocity (seconds).
const KEEP_OUT_LOOKAHEAD_S: f64 = 1.5;
/// A straight path to the goal must pass this many standoff radii from the car.
const PATH_CLEARANCE: f64 = 1.25;

/// The search without a map: how far it has turned.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
struct SearchState {
    turned_rad: f64,
    last_heading: Option<f64>,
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
    /// keypoints where the map's points are (within the ray gate), tracked or not.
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
            altitude_floor: false,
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
        let (limited, floored) = self.above_the_floor(&limited, input.vehicle);
        status.altitude_floor = floored;
        self.last_command = limited;

        status.state = self.state;
        status.map_points = self.reconstruction.point_count();
        status.alignment = self.last_alignment.map(|a| a.method);
        status.frames_rejected = self.frames_rejected;
        status.stale_ticks = self.stale_ticks;
        status.tracking_failures = self.tracking_failures;
        let frame = self.config.mode.command_frame();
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

    /// `twist` without its descent when the vehicle is below the altitude floor (and
    /// whether it had one). Only a downward world component is removed, so the command
    /// stays within its limits; without a valid odometry pose nothing changes.
    fn above_the_floor(&self, twist: &Twist, vehicle: &VehicleState) -> (Twist, bool) {
        let Some(world_from_body) = vehicle_pose(vehicle) else {
            return (*twist, false);
        };
        if !(world_from_body.translation.vector.z < self.config.min_altitude_m) {
            return (*twist, false);
        }
        // The command's frame in the odometry frame: the level body (4-DOF) or the camera.
        let world_from_command = match self.config.mode {
            ControlMode::Quadcopter4Dof => nalgebra::UnitQuaternion::identity(),
            ControlMode::FreeCamera6Dof => {
                world_from_body.rotation * self.config.body_from_camera.rotation
            }
        };
        let mut up = world_from_command * twist.linear;
        if !(up.z < 0.0) {
            return (*twist, false);
        }
        up.z = 0.0;
        let mut out = *twist;
        out.linear = world_from_command.inverse() * up;
        (out, true)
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
        // A frame from the future (a clock that jumped) would make every later real frame
        // "go back": it is refused, as stale frames are, by the staleness tolerance.
        let limit = FrameTimeLimit::captured_within(input.now_ns, self.config.stale_timeout_ns);
        if frame.admit(self.last_frame.map(|(_, t)| t), limit).is_err() {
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
        // Where the camera was when the frame was taken: the odometry carried from its own
        // time to the capture time (perception latency and odometry age differ).
        let capture_camera = match (&taken, input.frame) {
            (Ok(Some(_)), Some(f)) => {
                odometry_at(input.vehicle, &world_from_body, f.capture_time_ns)
                    * self.config.body_from_camera
            }
            _ => odometry_camera,
        };
        if let Ok(Some(obs)) = &taken {
            status.processed_frame = input.frame.map(|f| f.sequence);
            status.keypoints_used = usable_count(obs);
            self.note_sighting(obs, &capture_camera, input);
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
            return self.servo_step(
                input,
                fresh.as_ref(),
                &odometry_camera,
                &capture_camera,
                status,
            );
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
                self.stereo_step(input, fresh.as_ref(), &odometry_camera, &capture_camera)
            }
            _ => self.stereo_step(input, fresh.as_ref(), &odometry_camera, &capture_camera),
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

    fn servo_step(
        &mut self,
        input: &TickInput<'_>,
        fresh: Option<&ViewObservation>,
        odometry_camera: &Pose,
        capture_camera: &Pose,
        status: &mut ServoStatus,
    ) -> Result<Twist, HoldReason> {
        if let Some(obs) = fresh {
            // Keypoints where the map says the car is, seen from the odometry pose: a
            // scrambled frame does not count as seeing it.
            let on_map = self
                .reconstruction
                .consistent_sightings(obs, capture_camera);
            if on_map >= SEEN_MAP_POINTS {
                self.last_seen_ns = self.last_frame.map(|(_, t)| t);
            }
        }
        let sparse = fresh.filter(|obs| usable_count(obs) < self.config.min_keypoints);
        if let Some(obs) = sparse {
            // Too few keypoints to track, enough to grow and firm up the map.
            self.reconstruction
                .add_view_from_odometry(obs, capture_camera);
            self.realign();
        }
        let trackable = fresh.filter(|obs| usable_count(obs) >= self.config.min_keypoints);
        if let Some(obs) = trackable {
            let prior = self.propagated_estimate(capture_camera);
            match self
                .reconstruction
                .track_with_odometry(obs, prior.as_ref(), Some(capture_camera))
            {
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
                    self.last_estimate = Some((estimate, *capture_camera));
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
        let (candidate, on_confident) = match (by_all, by_confident) {
            (Some(a), _) => (a, false),
            (None, Some(a)) => (a, true),
            (None, None) => return,
        };
        if replaces(self.last_alignment.as_ref(), &candidate) {
            self.last_alignment = Some(candidate);
            self.aligned_on_confident = on_confident;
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
        if is_firm(alignment) && position < threshold && angle < self.config.converged_rotation_rad
        {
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

/// Whether `candidate` takes the place of the `current` alignment. A misplaced keypoint
/// in the map (a detection on the wrong wheel, triangulated) can make the map's alignment
/// jump by metres; such a map is no longer mirror-symmetric, so its alignment says it is
/// uncertain. One that uncertain replaces only a more uncertain one: the servo keeps
/// flying on the firmer frame it had.
fn replaces(current: Option<&Alignment>, candidate: &Alignment) -> bool {
    match current {
        None => true,
        Some(current) => is_firm(candidate) || candidate.uncertainty <= current.uncertainty,
    }
}

/// Whether an alignment is firm enough to replace any other and to call a goal reached.
fn is_firm(a: &Alignment) -> bool {
    a.uncertainty <= MAX_FIRM_ALIGNMENT_UNCERTAINTY
}

/// The empty keypoint set, re-exported for hosts building models.
pub const NO_KEYPOINTS: KeypointSet = EMPTY_KEYPOINT_SET;

mod config;
mod desired;
mod observe;
mod status;
mod steer;
mod stereo;

pub use config::{ControlMode, ServoConfig, ServoConfigError};
pub use desired::{DesiredView, DesiredViewError};
use observe::{observe, odometry_at, speed, usable_count, vehicle_pose};
pub use status::{Guidance, HoldReason, ServoState, ServoStatus, TickInput, TickOutput};
use steer::{optical_heading, yaw_twist};
#[cfg(test)]
mod tests;
