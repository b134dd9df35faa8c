//! `result.json`: the summary of a run, judged against its ground truth.

use crossvs_tick_record::CoreOutputs;
use firmware_core::alignment::AlignmentMethod;
use firmware_core::geometry::{rotation_angle, Pose};
use firmware_core::nalgebra::Point3;
use firmware_core::servo::{HoldReason, ServoState};
use serde::{Deserialize, Serialize};

use crossvs_world::scenario::{Mode, Scenario};
use crossvs_world::vehicle::camera_pitch_down_deg;
use crossvs_world::world::{spherical_of, PlacedCar, SphericalView};

use crate::tick::RunTick;
use crate::truth::{pose_errors, GroundTruth, PoseErrors};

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
}

/// A logged code by its enum's name (the number itself for a code the enum lacks).
pub(crate) fn code_name<T: std::fmt::Debug>(value: Option<T>, code: u32) -> String {
    value.map_or_else(|| code.to_string(), |v| format!("{v:?}"))
}

fn is_servoing(o: &CoreOutputs) -> bool {
    o.state == ServoState::Servoing as u32 || o.state == ServoState::Converged as u32
}

/// The summary of a run from its time series (one record per tick from the start, the
/// errors already judged against `truth`) and the camera's final pose: what `result.json`
/// holds. The servo's final figures are its last record's. The same for a simulated run
/// and a recorded one.
pub fn summarize(
    scenario: &Scenario,
    truth: &GroundTruth,
    records: &[RunTick],
    final_camera: &Pose,
    counts: &RunCounts,
) -> RunResult {
    let converged = ServoState::Converged as u32;
    let mount = scenario.vehicle.body_from_camera();
    let final_errors = pose_errors(final_camera, truth, &mount, &scenario.camera);
    let initial_camera = scenario.vehicle.world_from_camera();
    let first_converged = records.iter().position(|r| r.outputs().state == converged);
    let servo_start = records.iter().position(|r| {
        is_servoing(r.outputs()) && r.outputs().hold_reason == HoldReason::None as u32
    });
    let time_at = |i: usize| records.get(i).map(|r| r.time_s);
    let last = records.last();
    let ticks = records.len() as u64;
    let status = last.map(|r| r.outputs());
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
        converged: first_converged.is_some() && status.is_some_and(|s| s.state == converged),
        iterations: first_converged.map_or(ticks, |t| t as u64 + 1),
        ticks,
        servo_ticks: records.iter().filter(|r| is_servoing(r.outputs())).count() as u64,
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
        final_state: status.map_or("WaitingForTarget".into(), |s| {
            code_name(ServoState::from_code(s.state), s.state)
        }),
        final_hold_reason: status.map_or("NoFrame".into(), |s| {
            code_name(HoldReason::from_code(s.hold_reason), s.hold_reason)
        }),
        final_alignment: status
            .filter(|s| s.alignment != 0)
            .map(|s| code_name(AlignmentMethod::from_code(s.alignment), s.alignment)),
        final_map_points: status.map_or(0, |s| s.map_points),
        frames_published: counts.frames_published,
        frames_rejected: last.map_or(0, |r| {
            r.outputs().frames_rejected + r.record.frames_rejected_host
        }),
        tracking_failures: status.map_or(0, |s| s.tracking_failures),
        stale_ticks: status.map_or(0, |s| s.stale_ticks),
        hold_ticks: records
            .iter()
            .filter(|r| r.outputs().command.hold != 0)
            .count() as u64,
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
