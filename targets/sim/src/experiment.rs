//! One servo run in the synthetic world: the closed loop (world -> keypoints -> servo ->
//! vehicle), the ground truth it is judged against, the result and the time series.

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use firmware_core::alignment::{canonical_alignment, AlignmentError, AlignmentMethod};
use firmware_core::category::CAR;
use firmware_core::geometry::{rotation_angle, wrap_angle, Pose};
use firmware_core::induction::{induce, to_canonical};
use firmware_core::nalgebra::{Point3, Vector3};
use firmware_core::pbvs::LevelPose;
use firmware_core::servo::{
    DesiredView, Guidance, HoldReason, Servo, ServoConfigError, ServoState, ServoStatus, TickInput,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use shm_schemas::{KeypointFrame, VelocityCommand};

use crate::cars::CAR_KEYPOINTS;
use crate::scenario::{Mode, Scenario};
use crate::vehicle::{camera_pitch_down_deg, VehicleError};
use crate::world::{detected_count, spherical_of, KeypointCamera, PlacedCar, SphericalView};

/// Simulation clock at the first tick, nanoseconds (any value works; not zero so that
/// "time zero" bugs show).
pub const START_TIME_NS: u64 = 1_000_000_000;

/// Why a run could not be carried out.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// The servo rejected its configuration.
    #[error("servo configuration: {0}")]
    Servo(ServoConfigError),
    /// The vehicle rejected a command.
    #[error("vehicle: {0}")]
    Vehicle(#[from] VehicleError),
    /// A car cannot be aligned (the ground truth needs the protocol).
    #[error("ground truth: {which} car: {source}")]
    GroundTruth {
        /// `source` or `target`.
        which: &'static str,
        /// The alignment error.
        source: AlignmentError,
    },
    /// The keypoint source failed (e.g. the perception process of a run from pixels).
    #[error("keypoints: {0}")]
    Keypoints(String),
    /// Writing the outputs failed.
    #[error("writing {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// The ground truth of a scenario: the desired pose induced from the TRUE target model.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundTruth {
    /// The desired camera pose w.r.t. the target, in the world frame.
    pub world_from_desired_camera: Pose,
    /// The target's keypoints in the world.
    pub target_keypoints_world: [Point3<f64>; CAR_KEYPOINTS],
    /// The target's wheel centroid in the world (the canonical origin).
    pub target_centre_world: Point3<f64>,
    /// Distance from the desired camera to the target's wheel centroid, metres.
    pub camera_target_distance_m: f64,
}

/// The ground truth: `induce(canonical_from_true_target, to_canonical(canonical_from_source,
/// source_from_desired_camera))`.
pub fn ground_truth(
    source: &crate::cars::CarModel,
    source_from_desired_camera: &Pose,
    target: &PlacedCar,
) -> Result<GroundTruth, ExperimentError> {
    let src = canonical_alignment(&source.keypoint_set(), &CAR.canonical).map_err(|source| {
        ExperimentError::GroundTruth {
            which: "source",
            source,
        }
    })?;
    let d = to_canonical(&src.canonical_from_object, source_from_desired_camera);
    let tgt =
        canonical_alignment(&target.keypoint_set_world(), &CAR.canonical).map_err(|source| {
            ExperimentError::GroundTruth {
                which: "target",
                source,
            }
        })?;
    let world_from_desired_camera = induce(&tgt.canonical_from_object, &d);
    let centre = target
        .world_from_car
        .transform_point(&target.model.wheel_centroid());
    let distance = (Point3::from(world_from_desired_camera.translation.vector) - centre).norm();
    Ok(GroundTruth {
        world_from_desired_camera,
        target_keypoints_world: target.keypoints_world(),
        target_centre_world: centre,
        camera_target_distance_m: distance,
    })
}

/// Errors of a camera pose against the ground-truth desired pose.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseErrors {
    /// Distance between the optical centres, metres.
    pub position_m: f64,
    /// Angle of the relative rotation, degrees.
    pub rotation_deg: f64,
    /// Heading difference of the level body poses (6dof: of the optical axes), degrees,
    /// signed, in (-180, 180].
    pub yaw_deg: f64,
    /// Mean pixel distance between the target's keypoints projected from the two poses
    /// (keypoints in front of both cameras), pixels.
    pub keypoint_px: f64,
}

/// The errors of `world_from_camera` against the ground truth.
pub fn pose_errors(
    world_from_camera: &Pose,
    truth: &GroundTruth,
    body_from_camera: &Pose,
    camera: &KeypointCamera,
) -> PoseErrors {
    let desired = &truth.world_from_desired_camera;
    let rel = desired.inverse() * world_from_camera;
    let yaw = wrap_angle(
        LevelPose::from_camera(world_from_camera, body_from_camera).yaw
            - LevelPose::from_camera(desired, body_from_camera).yaw,
    );
    let (a, b) = (world_from_camera.inverse(), desired.inverse());
    let (mut sum, mut n) = (0.0, 0usize);
    for p in &truth.target_keypoints_world {
        let (pa, pb) = (
            camera.intrinsics.project(&a.transform_point(p).coords),
            camera.intrinsics.project(&b.transform_point(p).coords),
        );
        if let (Some(pa), Some(pb)) = (pa, pb) {
            sum += (pa - pb).norm();
            n += 1;
        }
    }
    PoseErrors {
        position_m: rel.translation.vector.norm(),
        rotation_deg: rotation_angle(&rel.rotation).to_degrees(),
        yaw_deg: yaw.to_degrees(),
        keypoint_px: if n > 0 { sum / n as f64 } else { f64::NAN },
    }
}

/// One tick of a run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TickRecord {
    /// Tick index from 0.
    pub tick: u64,
    /// Time since the first tick, seconds.
    pub time_s: f64,
    /// True camera pose at the start of the tick.
    pub world_from_camera: Pose,
    /// The servo's estimate of it, if any.
    pub estimated_world_from_camera: Option<Pose>,
    /// The servo's induced desired pose, if any.
    pub estimated_world_from_desired: Option<Pose>,
    /// The command the servo output this tick.
    pub command: VelocityCommand,
    /// True errors.
    pub errors: PoseErrors,
    /// The servo's own error estimates (NaN when unknown): position m, rotation rad, yaw rad.
    pub estimated_errors: [f64; 3],
    /// Servo state after the tick.
    pub state: ServoState,
    /// Hold reason.
    pub hold_reason: HoldReason,
    /// Keypoints in the latest frame.
    pub keypoints_detected: u32,
    /// Keypoints the servo used.
    pub keypoints_used: u32,
    /// Keypoints in the reconstruction.
    pub map_points: u32,
    /// PnP reprojection RMS, pixels.
    pub reprojection_rms_px: f64,
    /// RMS distance between the servo's reconstructed keypoints and the true ones (both in
    /// the world frame: the odometry is exact), metres; NaN with an empty map.
    pub map_error_m: f64,
    /// Keyframes in the reconstruction's window.
    pub keyframes: u32,
    /// The core's view of its alignment, guidance and convergence test.
    pub diagnostics: CoreDiagnostics,
}

/// What the servo core reports beyond its estimates: how the target is aligned and how
/// sure, what the command steers by, the filtered error the convergence test reads and the
/// distance from the car it keeps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CoreDiagnostics {
    /// Alignment method, if aligned.
    pub alignment: Option<AlignmentMethod>,
    /// Alignment uncertainty, canonical units.
    pub alignment_uncertainty: f64,
    /// What the command steers by.
    pub guidance: Guidance,
    /// Filtered estimated position error, metres.
    pub filtered_position_error_m: f64,
    /// Its spread, metres.
    pub position_error_spread_m: f64,
    /// Estimated horizontal distance from the car's centre, metres.
    pub standoff_distance_m: f64,
    /// The standoff radius, metres.
    pub standoff_radius_m: f64,
}

impl From<&ServoStatus> for CoreDiagnostics {
    fn from(s: &ServoStatus) -> Self {
        Self {
            alignment: s.alignment,
            alignment_uncertainty: s.alignment_uncertainty,
            guidance: s.guidance,
            filtered_position_error_m: s.filtered_position_error_m,
            position_error_spread_m: s.position_error_spread_m,
            standoff_distance_m: s.standoff_distance_m,
            standoff_radius_m: s.standoff_radius_m,
        }
    }
}

/// A spherical view in the result.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewReport {
    /// Azimuth about the car's +z from its +x, degrees.
    pub azimuth_deg: f64,
    /// Elevation above the car's keypoint centroid, degrees.
    pub elevation_deg: f64,
    /// Distance from the car's keypoint centroid, metres.
    pub distance_m: f64,
    /// Downward pitch of the optical axis, degrees.
    pub camera_pitch_deg: f64,
}

/// `result.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// Scenario name.
    pub scenario: String,
    /// Seed.
    pub seed: u64,
    /// `"6dof"` or `"4dof"`.
    pub mode: Mode,
    /// Source car name.
    pub source_car: String,
    /// Target car name.
    pub target_car: String,
    /// The servo reported Converged at some tick and still does on the last tick.
    pub converged: bool,
    /// Ticks until the servo first reported Converged, or all ticks run if it never did.
    pub iterations: u64,
    /// Ticks run.
    pub ticks: u64,
    /// Ticks the servo spent servoing (Servoing or Converged).
    pub servo_ticks: u64,
    /// Simulated time run, seconds.
    pub duration_s: f64,
    /// Time of the first Converged, seconds from the start.
    pub time_to_converge_s: Option<f64>,
    /// Time the servo started servoing (end of the stereo initialisation), seconds.
    pub servo_start_s: Option<f64>,
    /// Final optical-centre distance to the ground-truth desired pose, metres.
    pub final_position_error_m: f64,
    /// `final_position_error_m / camera_target_distance_m`.
    pub final_relative_position_error: f64,
    /// Final rotation error, degrees.
    pub final_rotation_error_deg: f64,
    /// Final yaw (heading) error, degrees, signed.
    pub final_yaw_error_deg: f64,
    /// Final mean keypoint distance between the true target keypoints seen from the final
    /// and from the ground-truth desired pose, pixels.
    pub final_keypoint_error_px: f64,
    /// Errors at the first tick.
    pub initial_errors: PoseErrors,
    /// Distance from the ground-truth desired camera to the target's wheel centroid, metres.
    pub camera_target_distance_m: f64,
    /// The ground-truth desired camera centre in the world, metres.
    pub ground_truth_desired_position_m: [f64; 3],
    /// The ground-truth desired camera orientation (`world_from_camera`), w, x, y, z.
    pub ground_truth_desired_orientation_wxyz: [f64; 4],
    /// The servo's final estimate of its position error, metres.
    pub estimated_final_position_error_m: Option<f64>,
    /// The servo's final estimate of its rotation error, degrees.
    pub estimated_final_rotation_error_deg: Option<f64>,
    /// The servo's final estimate of its yaw error, degrees.
    pub estimated_final_yaw_error_deg: Option<f64>,
    /// Final servo state (`WaitingForTarget`, `StereoInit`, `Servoing`, `Converged`).
    pub final_state: String,
    /// Final hold reason (`None` when not holding).
    pub final_hold_reason: String,
    /// Final alignment method (`Protocol`, `Template`), if any.
    pub final_alignment: Option<String>,
    /// Keypoints in the final reconstruction.
    pub final_map_points: u32,
    /// Keypoint frames published.
    pub frames_published: u64,
    /// Frames the servo rejected.
    pub frames_rejected: u64,
    /// Tracking failures.
    pub tracking_failures: u64,
    /// Ticks held on stale keypoints.
    pub stale_ticks: u64,
    /// Ticks whose command was a hold.
    pub hold_ticks: u64,
    /// Camera tilt of the 4dof mount, degrees.
    pub camera_tilt_deg: Option<f64>,
    /// The desired view w.r.t. the source car.
    pub desired_view_source: ViewReport,
    /// The ground-truth desired view w.r.t. the target car.
    pub desired_view_target: ViewReport,
    /// The initial view w.r.t. the target car (as achieved by the vehicle).
    pub initial_view: ViewReport,
    /// The final (achieved) view w.r.t. the target car.
    pub achieved_view: ViewReport,
    /// Largest angle between the requested and the achieved initial camera orientation
    /// (4dof: the mount fixes the pitch), degrees.
    pub initial_orientation_adjusted_deg: f64,
    /// Closest horizontal approach of the true optical centre to the target's true wheel
    /// centroid over the run, metres.
    #[serde(default)]
    pub closest_approach_m: f64,
    /// Horizontal distance of the target's farthest true keypoint from its wheel centroid
    /// (the car's footprint radius), metres.
    #[serde(default)]
    pub target_extent_m: f64,
    /// The servo's last standoff radius around the car, metres (null when it had none).
    #[serde(default)]
    pub standoff_radius_m: Option<f64>,
}

/// Horizontal distance between two points, metres.
fn horizontal_distance(a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    (a.x - b.x).hypot(a.y - b.y)
}

/// A run's outputs.
#[derive(Clone, Debug)]
pub struct RunOutput {
    /// The summary.
    pub result: RunResult,
    /// One record per tick.
    pub records: Vec<TickRecord>,
    /// The ground truth.
    pub truth: GroundTruth,
    /// The target car in the world (for plots).
    pub target: PlacedCar,
    /// The servo's reconstruction of the target at the end (world frame).
    pub final_map: firmware_core::category::KeypointSet,
}

/// RMS distance between reconstructed and true keypoints (those reconstructed), metres.
pub fn map_error(
    map: &firmware_core::category::KeypointSet,
    truth: &[Point3<f64>; CAR_KEYPOINTS],
) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for (m, t) in map.iter().zip(truth.iter()) {
        if let Some(m) = m {
            sum += (m - t).norm_squared();
            n += 1;
        }
    }
    if n == 0 {
        f64::NAN
    } else {
        (sum / n as f64).sqrt()
    }
}

fn view_report(car: &PlacedCar, camera: &Pose) -> ViewReport {
    let v: SphericalView = spherical_of(
        &car.world_from_car.inverse(),
        &car.model.centroid(),
        &Point3::from(camera.translation.vector),
    );
    ViewReport {
        azimuth_deg: v.azimuth_deg,
        elevation_deg: v.elevation_deg,
        distance_m: v.distance_m,
        camera_pitch_deg: camera_pitch_down_deg(camera),
    }
}

fn finite_or_none(v: f64, scale: f64) -> Option<f64> {
    v.is_finite().then_some(v * scale)
}

/// What a run counted outside the time series, for [`summarize`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RunCounts {
    /// Keypoint frames published.
    pub frames_published: u64,
    /// Frames rejected before they reached the core (by a host process), added to the
    /// core's own count.
    pub frames_rejected_outside: u64,
}

/// The summary of a run from its time series (one record per tick from the start, the
/// errors already judged against `truth`), the camera's final pose and the servo's last
/// status: what `result.json` holds. The same for a simulated run and a recorded one.
pub fn summarize(
    scenario: &Scenario,
    truth: &GroundTruth,
    records: &[TickRecord],
    final_camera: &Pose,
    last_status: Option<&ServoStatus>,
    counts: &RunCounts,
) -> RunResult {
    let mount = scenario.vehicle.body_from_camera();
    let final_errors = pose_errors(final_camera, truth, &mount, &scenario.camera);
    let initial_camera = scenario.vehicle.world_from_camera();
    let first_converged = records
        .iter()
        .position(|r| r.state == ServoState::Converged);
    let servo_start = records.iter().position(|r| {
        matches!(r.state, ServoState::Servoing | ServoState::Converged)
            && r.hold_reason == HoldReason::None
    });
    let time_at = |i: usize| records.get(i).map(|r| r.time_s);
    let last = records.last();
    let ticks = records.len() as u64;
    let status = last_status;
    let deg = 180.0 / std::f64::consts::PI;
    let source_placed = PlacedCar {
        model: scenario.source.clone(),
        world_from_car: Pose::identity(),
    };
    let q = truth.world_from_desired_camera.rotation.into_inner();
    RunResult {
        scenario: scenario.name.clone(),
        seed: scenario.seed,
        mode: scenario.mode,
        source_car: scenario.source.name.clone(),
        target_car: scenario.target.model.name.clone(),
        converged: first_converged.is_some()
            && last.is_some_and(|r| r.state == ServoState::Converged),
        iterations: first_converged.map_or(ticks, |t| t as u64 + 1),
        ticks,
        servo_ticks: records
            .iter()
            .filter(|r| matches!(r.state, ServoState::Servoing | ServoState::Converged))
            .count() as u64,
        duration_s: last.map_or(0.0, |r| r.time_s),
        time_to_converge_s: first_converged.and_then(time_at),
        servo_start_s: servo_start.and_then(time_at),
        final_position_error_m: final_errors.position_m,
        final_relative_position_error: final_errors.position_m / truth.camera_target_distance_m,
        final_rotation_error_deg: final_errors.rotation_deg,
        final_yaw_error_deg: final_errors.yaw_deg,
        final_keypoint_error_px: final_errors.keypoint_px,
        initial_errors: records.first().map_or(final_errors, |r| r.errors),
        camera_target_distance_m: truth.camera_target_distance_m,
        ground_truth_desired_position_m: truth.world_from_desired_camera.translation.vector.into(),
        ground_truth_desired_orientation_wxyz: [q.w, q.i, q.j, q.k],
        estimated_final_position_error_m: status
            .and_then(|s| finite_or_none(s.position_error_m, 1.0)),
        estimated_final_rotation_error_deg: status
            .and_then(|s| finite_or_none(s.rotation_error_rad, deg)),
        estimated_final_yaw_error_deg: status.and_then(|s| finite_or_none(s.yaw_error_rad, deg)),
        final_state: status.map_or("WaitingForTarget".into(), |s| format!("{:?}", s.state)),
        final_hold_reason: status.map_or("NoFrame".into(), |s| format!("{:?}", s.hold_reason)),
        final_alignment: status
            .and_then(|s| s.alignment)
            .map(|a: AlignmentMethod| format!("{a:?}")),
        final_map_points: status.map_or(0, |s| s.map_points),
        frames_published: counts.frames_published,
        frames_rejected: status.map_or(0, |s| s.frames_rejected) + counts.frames_rejected_outside,
        tracking_failures: status.map_or(0, |s| s.tracking_failures),
        stale_ticks: status.map_or(0, |s| s.stale_ticks),
        hold_ticks: records.iter().filter(|r| r.command.hold != 0).count() as u64,
        camera_tilt_deg: scenario.camera_tilt_deg,
        desired_view_source: view_report(&source_placed, &scenario.source_from_desired_camera),
        desired_view_target: view_report(&scenario.target, &truth.world_from_desired_camera),
        initial_view: view_report(&scenario.target, &initial_camera),
        achieved_view: view_report(&scenario.target, final_camera),
        initial_orientation_adjusted_deg: rotation_angle(
            &(scenario
                .requested_initial_world_from_camera
                .rotation
                .inverse()
                * initial_camera.rotation),
        )
        .to_degrees(),
        closest_approach_m: records
            .iter()
            .map(|r| {
                horizontal_distance(
                    &Point3::from(r.world_from_camera.translation.vector),
                    &truth.target_centre_world,
                )
            })
            .fold(f64::INFINITY, f64::min),
        target_extent_m: truth
            .target_keypoints_world
            .iter()
            .map(|p| horizontal_distance(p, &truth.target_centre_world))
            .fold(0.0, f64::max),
        standoff_radius_m: status.and_then(|s| finite_or_none(s.standoff_radius_m, 1.0)),
    }
}

/// Where a run's keypoint frames come from: the frame seen from the true camera pose at a
/// capture time, to be published at a later time (the capture-to-publish latency).
pub trait KeypointSource {
    /// The frame captured from `world_from_camera` at `capture_time_ns` and published at
    /// `publish_time_ns`, numbered `sequence`; `None` when there is none (a camera the
    /// renderer refuses, a detector that said nothing).
    fn observe(
        &mut self,
        world_from_camera: &Pose,
        sequence: u64,
        capture_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<Option<KeypointFrame>, ExperimentError>;
}

/// The scenario's synthetic detector ([`KeypointCamera`]): the target's keypoints projected
/// with the scenario's noise, outliers and dropouts, drawn from the scenario's seed.
pub struct ProjectedKeypoints<'a> {
    scenario: &'a Scenario,
    rng: ChaCha8Rng,
}

impl<'a> ProjectedKeypoints<'a> {
    /// The detector of `scenario`, its random numbers seeded with the scenario's seed.
    pub fn new(scenario: &'a Scenario) -> Self {
        Self {
            scenario,
            rng: ChaCha8Rng::seed_from_u64(scenario.seed),
        }
    }
}

impl KeypointSource for ProjectedKeypoints<'_> {
    fn observe(
        &mut self,
        world_from_camera: &Pose,
        sequence: u64,
        capture_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<Option<KeypointFrame>, ExperimentError> {
        Ok(Some(self.scenario.camera.observe(
            world_from_camera,
            &self.scenario.target,
            &mut self.rng,
            sequence,
            capture_time_ns,
            publish_time_ns,
        )))
    }
}

/// Runs a scenario to its end: `duration_s`, or the first Converged when
/// `stop_on_converged`. The keypoints are projected ([`ProjectedKeypoints`]) and the
/// desired view is the scenario's exact one.
pub fn run(scenario: &Scenario) -> Result<RunOutput, ExperimentError> {
    let desired = DesiredView {
        source_from_camera: scenario.source_from_desired_camera,
    };
    run_with(scenario, &desired, &mut ProjectedKeypoints::new(scenario))
}

/// [`run`] with the desired view and the keypoints given: e.g. a desired view detected on
/// a rendered image and keypoints detected on rendered frames, in lock step with the
/// simulated clock. The run is judged against the scenario's exact desired view.
pub fn run_with(
    scenario: &Scenario,
    desired: &DesiredView,
    keypoints: &mut dyn KeypointSource,
) -> Result<RunOutput, ExperimentError> {
    let truth = ground_truth(
        &scenario.source,
        &scenario.source_from_desired_camera,
        &scenario.target,
    )?;
    let mut servo = Servo::new(
        scenario.servo,
        &CAR,
        &scenario.source.keypoint_set(),
        desired,
    )
    .map_err(ExperimentError::Servo)?;
    let mut vehicle = scenario.vehicle;
    let mount = vehicle.body_from_camera();
    let dt_s = scenario.tick_period_ns as f64 * 1e-9;
    let mut pending: VecDeque<KeypointFrame> = VecDeque::new();
    let mut latest: Option<KeypointFrame> = None;
    let mut sequence = 0u64;
    let mut records = Vec::with_capacity(scenario.max_ticks as usize + 1);
    let mut first_converged: Option<u64> = None;
    let mut last_status = None;
    let initial_camera = vehicle.world_from_camera();

    for tick in 0..=scenario.max_ticks {
        let now = START_TIME_NS + tick * scenario.tick_period_ns;
        for d in scenario.disturbances.iter().filter(|d| d.tick == tick) {
            vehicle.disturb(d.yaw_rad, &d.move_m);
        }
        let camera_pose = vehicle.world_from_camera();
        if tick % scenario.frame_every_ticks == 0 {
            if let Some(f) =
                keypoints.observe(&camera_pose, sequence, now, now + scenario.latency_ns)?
            {
                sequence += 1;
                pending.push_back(f);
            }
        }
        while pending.front().is_some_and(|f| f.publish_time_ns <= now) {
            latest = pending.pop_front();
        }
        let state = vehicle.state(now);
        let out = servo.tick(&TickInput {
            now_ns: now,
            frame: latest.as_ref(),
            vehicle: &state,
        });
        let s = out.status;
        let errors = pose_errors(&camera_pose, &truth, &mount, &scenario.camera);
        let map_error_m = map_error(
            &servo.reconstruction().points(),
            &truth.target_keypoints_world,
        );
        records.push(TickRecord {
            tick,
            time_s: (tick * scenario.tick_period_ns) as f64 * 1e-9,
            world_from_camera: camera_pose,
            estimated_world_from_camera: s.world_from_camera,
            estimated_world_from_desired: s.world_from_desired_camera,
            command: out.command,
            errors,
            estimated_errors: [s.position_error_m, s.rotation_error_rad, s.yaw_error_rad],
            state: s.state,
            hold_reason: s.hold_reason,
            keypoints_detected: latest.as_ref().map_or(0, detected_count),
            keypoints_used: s.keypoints_used,
            map_points: s.map_points,
            reprojection_rms_px: s.reprojection_rms_px,
            map_error_m,
            keyframes: servo.reconstruction().keyframe_count(),
            diagnostics: (&s).into(),
        });
        last_status = Some(s);
        if s.state == ServoState::Converged {
            first_converged.get_or_insert(tick);
        }
        if scenario.stop_on_converged
            && first_converged.is_some_and(|t| tick >= t + scenario.settle_ticks)
        {
            break;
        }
        vehicle.apply(&out.command, dt_s)?;
    }

    let final_camera = records
        .last()
        .map_or(initial_camera, |r| r.world_from_camera);
    let result = summarize(
        scenario,
        &truth,
        &records,
        &final_camera,
        last_status.as_ref(),
        &RunCounts {
            frames_published: sequence,
            frames_rejected_outside: 0,
        },
    );
    Ok(RunOutput {
        result,
        records,
        truth,
        target: scenario.target.clone(),
        final_map: servo.reconstruction().points(),
    })
}

/// Header of `timeseries.csv`.
pub const CSV_HEADER: &str = "tick,time_s,state,hold_reason,hold,\
cam_x_m,cam_y_m,cam_z_m,cam_qw,cam_qx,cam_qy,cam_qz,\
est_x_m,est_y_m,est_z_m,est_qw,est_qx,est_qy,est_qz,\
est_desired_x_m,est_desired_y_m,est_desired_z_m,\
cmd_frame,cmd_vx,cmd_vy,cmd_vz,cmd_wx,cmd_wy,cmd_wz,\
position_error_m,rotation_error_deg,yaw_error_deg,keypoint_error_px,\
est_position_error_m,est_rotation_error_deg,est_yaw_error_deg,\
keypoints_detected,keypoints_used,map_points,reprojection_rms_px,map_error_m,keyframes,\
alignment,alignment_uncertainty,guidance,est_filtered_position_error_m,est_position_error_spread_m,\
est_standoff_distance_m,standoff_radius_m";

fn push_pose(s: &mut String, p: Option<&Pose>) {
    match p {
        Some(p) => {
            let t = p.translation.vector;
            let q = p.rotation.into_inner();
            for v in [t.x, t.y, t.z, q.w, q.i, q.j, q.k] {
                let _ = write!(s, ",{}", num(v));
            }
        }
        None => s.push_str(",,,,,,,"),
    }
}

/// A number for the CSV: shortest exact decimal, scientific for tiny and huge magnitudes.
fn num(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-4..1e15).contains(&a) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

fn opt(v: f64) -> String {
    if v.is_finite() {
        num(v)
    } else {
        String::new()
    }
}

/// The time series as CSV ([`CSV_HEADER`], one row per tick; empty cells where unknown).
pub fn to_csv(records: &[TickRecord]) -> String {
    let mut s = String::with_capacity(records.len() * 400);
    s.push_str(CSV_HEADER);
    s.push('\n');
    let deg = 180.0 / std::f64::consts::PI;
    for r in records {
        let _ = write!(
            s,
            "{},{},{:?},{:?},{}",
            r.tick, r.time_s, r.state, r.hold_reason, r.command.hold
        );
        push_pose(&mut s, Some(&r.world_from_camera));
        push_pose(&mut s, r.estimated_world_from_camera.as_ref());
        match r.estimated_world_from_desired {
            Some(p) => {
                let t: Vector3<f64> = p.translation.vector;
                let _ = write!(s, ",{},{},{}", num(t.x), num(t.y), num(t.z));
            }
            None => s.push_str(",,,"),
        }
        let c = &r.command;
        let _ = write!(s, ",{:?}", c.frame);
        for v in c.linear_m_s.iter().chain(c.angular_rad_s.iter()) {
            let _ = write!(s, ",{}", num(*v));
        }
        let e = &r.errors;
        let _ = write!(
            s,
            ",{},{},{},{},{},{},{}",
            num(e.position_m),
            num(e.rotation_deg),
            num(e.yaw_deg),
            opt(e.keypoint_px),
            opt(r.estimated_errors[0]),
            opt(r.estimated_errors[1] * deg),
            opt(r.estimated_errors[2] * deg)
        );
        let _ = write!(
            s,
            ",{},{},{},{},{},{}",
            r.keypoints_detected,
            r.keypoints_used,
            r.map_points,
            opt(r.reprojection_rms_px),
            opt(r.map_error_m),
            r.keyframes
        );
        let d = &r.diagnostics;
        let _ = writeln!(
            s,
            ",{},{},{:?},{},{},{},{}",
            d.alignment.map_or(String::new(), |a| format!("{a:?}")),
            opt(d.alignment_uncertainty),
            d.guidance,
            opt(d.filtered_position_error_m),
            opt(d.position_error_spread_m),
            opt(d.standoff_distance_m),
            opt(d.standoff_radius_m)
        );
    }
    s
}

/// Files written by [`write_run`].
#[derive(Clone, Debug)]
pub struct WrittenRun {
    /// `result.json`.
    pub result_json: PathBuf,
    /// `timeseries.csv`.
    pub timeseries_csv: PathBuf,
    /// The PNG plots written.
    pub plots: Vec<PathBuf>,
    /// Why the plots were not drawn, if they were not.
    pub plot_error: Option<String>,
}

fn write_file(path: PathBuf, data: &[u8]) -> Result<PathBuf, ExperimentError> {
    std::fs::write(&path, data).map_err(|source| ExperimentError::Io {
        path: path.clone(),
        source,
    })?;
    Ok(path)
}

/// Writes `result.json`, `timeseries.csv` and (with `plots`) the PNG plots into `dir`.
pub fn write_run(
    dir: &Path,
    output: &RunOutput,
    plots: bool,
) -> Result<WrittenRun, ExperimentError> {
    std::fs::create_dir_all(dir).map_err(|source| ExperimentError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut json = serde_json::to_string_pretty(&output.result).unwrap_or_default();
    json.push('\n');
    let result_json = write_file(dir.join("result.json"), json.as_bytes())?;
    let timeseries_csv = write_file(
        dir.join("timeseries.csv"),
        to_csv(&output.records).as_bytes(),
    )?;
    let (plots, plot_error) = if plots {
        match crate::plots::plot_run(dir, output) {
            Ok(p) => (p, None),
            Err(e) => (Vec::new(), Some(e.to_string())),
        }
    } else {
        (Vec::new(), None)
    };
    Ok(WrittenRun {
        result_json,
        timeseries_csv,
        plots,
        plot_error,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cars::builtin_car;
    use crate::world::{look_at, spherical_position};
    use firmware_core::camera::CameraIntrinsics;

    #[test]
    fn ground_truth_of_the_same_car_is_the_desired_view_itself() {
        // Source and target the same instance, the target moved and turned in the world:
        // the induced pose must be the desired view carried by the target's placement.
        let car = builtin_car("estate").unwrap();
        let target = PlacedCar::on_ground(car.clone(), [3.0, -2.0, 0.0], 70.0);
        let c = car.centroid();
        let view = look_at(&spherical_position(&c, 30.0, 12.0, 6.0), &c).unwrap();
        let t = ground_truth(&car, &view, &target).unwrap();
        let expected = target.world_from_car * view;
        let d = expected.inverse() * t.world_from_desired_camera;
        assert!(d.translation.vector.norm() < 1e-9 && d.rotation.angle() < 1e-9);
        let cam = KeypointCamera::ideal(CameraIntrinsics::bebop2());
        let e = pose_errors(&expected, &t, &Pose::identity(), &cam);
        assert!(e.position_m < 1e-9 && e.rotation_deg < 1e-6 && e.keypoint_px < 1e-6);
    }

    #[test]
    fn ground_truth_scales_with_the_target() {
        // A bigger target puts the desired camera proportionally farther away (normalised
        // canonical frame: mean wheel distance from the wheel centroid).
        let small = builtin_car("city_car").unwrap();
        let big = builtin_car("van").unwrap();
        let c = small.centroid();
        let view = look_at(&spherical_position(&c, 0.0, 10.0, 6.0), &c).unwrap();
        let t = ground_truth(
            &small,
            &view,
            &PlacedCar::on_ground(big.clone(), [0.0; 3], 0.0),
        )
        .unwrap();
        let radius = |m: &crate::cars::CarModel| {
            let o = m.wheel_centroid();
            m.keypoints
                .iter()
                .take(4)
                .map(|p| (p - o).norm())
                .sum::<f64>()
                / 4.0
        };
        let ds = (Point3::from(view.translation.vector) - small.wheel_centroid()).norm();
        assert!((t.camera_target_distance_m / ds - radius(&big) / radius(&small)).abs() < 1e-9);
        // still in front of the car and looking back at it
        assert!(t.world_from_desired_camera.translation.vector.x > big.keypoints[4].x);
        assert!((t.world_from_desired_camera.rotation * Vector3::z()).x < 0.0);
    }

    #[test]
    fn errors_measure_what_they_say() {
        let car = builtin_car("sedan_compact").unwrap();
        let target = PlacedCar::on_ground(car.clone(), [0.0; 3], 0.0);
        let c = car.centroid();
        let view = look_at(&spherical_position(&c, 90.0, 10.0, 6.0), &c).unwrap();
        let t = ground_truth(&car, &view, &target).unwrap();
        let cam = KeypointCamera::ideal(CameraIntrinsics::bebop2());
        // 0.5 m along the optical axis: position error 0.5, no rotation
        let moved = view * Pose::translation(0.0, 0.0, 0.5);
        let e = pose_errors(&moved, &t, &Pose::identity(), &cam);
        assert!(
            (e.position_m - 0.5).abs() < 1e-12 && e.rotation_deg < 1e-9 && e.yaw_deg.abs() < 1e-9
        );
        assert!(e.keypoint_px > 1.0);
        // a 10 degree yaw about the world z through the optical centre
        let turned = Pose::from_parts(
            view.translation,
            firmware_core::nalgebra::UnitQuaternion::from_axis_angle(
                &Vector3::z_axis(),
                10f64.to_radians(),
            ) * view.rotation,
        );
        let e = pose_errors(&turned, &t, &Pose::identity(), &cam);
        assert!(
            e.position_m < 1e-12
                && (e.rotation_deg - 10.0).abs() < 1e-9
                && (e.yaw_deg - 10.0).abs() < 1e-9
        );
    }
}
