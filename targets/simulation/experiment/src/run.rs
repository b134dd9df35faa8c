//! One servo run in the synthetic world: the closed loop (world -> keypoints -> the servo's
//! own loop body, [`ServoHost`] -> the simulated vehicle as its
//! [`crossvs_servo_host::VehicleLink`]), on the
//! simulated clock. The flight binary drives the same `ServoHost` through its real links:
//! what the simulator measures is what flies.

use std::collections::VecDeque;

use crossvs_servo_host::{ServoHost, TickTiming};
use firmware_core::category::{KeypointSet, CAR};
use firmware_core::geometry::Pose;
use firmware_core::servo::{DesiredView, Servo, ServoState};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shm_schemas::KeypointFrame;

use crossvs_world::scenario::Scenario;
use crossvs_world::world::PlacedCar;

use crate::error::ExperimentError;
use crate::link::SimLink;
use crate::result::{summarize, RunCounts, RunResult};
use crate::tick::RunTick;
use crate::truth::{ground_truth, map_error, pose_errors, GroundTruth};

/// Simulation clock at the first tick, nanoseconds (any value works; not zero so that
/// "time zero" bugs show).
pub const START_TIME_NS: u64 = 1_000_000_000;

/// A run's outputs.
#[derive(Clone, Debug)]
pub struct RunOutput {
    /// The summary.
    pub result: RunResult,
    /// One record per tick.
    pub records: Vec<RunTick>,
    /// The ground truth.
    pub truth: GroundTruth,
    /// The target car in the world (for plots).
    pub target: PlacedCar,
    /// The servo's reconstruction of the target at the end (world frame).
    pub final_map: KeypointSet,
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
///
/// Each tick: the vehicle moves on the last command up to the tick's time, the scenario's
/// disturbances push it, the camera sees the target, the frames whose publish time has
/// come are offered to the host (the transport's latency), and [`ServoHost::tick`] reads
/// the vehicle's state, runs the core and sends the command, as in flight.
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
    let servo = Servo::new(
        scenario.servo,
        &CAR,
        &scenario.source.keypoint_set(),
        desired,
    )
    .map_err(ExperimentError::Servo)?;
    let mut host = ServoHost::new(Box::new(servo));
    // The simulated clock never lets a command age: the vehicle flies the latest one.
    let mut link = SimLink::with_vehicle(scenario.vehicle, u64::MAX);
    let mount = scenario.vehicle.body_from_camera();
    let timing = TickTiming::default();
    let mut in_flight: VecDeque<KeypointFrame> = VecDeque::new();
    let mut sequence = 0u64;
    let mut records = Vec::with_capacity(scenario.max_ticks as usize + 1);
    let mut first_converged: Option<u64> = None;
    let initial_camera = scenario.vehicle.world_from_camera();

    for tick in 0..=scenario.max_ticks {
        let now = START_TIME_NS + tick * scenario.tick_period_ns;
        link.advance(now).map_err(ExperimentError::Link)?;
        for d in scenario.disturbances.iter().filter(|d| d.tick == tick) {
            link.vehicle_mut().disturb(d.yaw_rad, &d.move_m);
        }
        let camera_pose = link.vehicle().world_from_camera();
        if tick % scenario.frame_every_ticks == 0 {
            if let Some(f) =
                keypoints.observe(&camera_pose, sequence, now, now + scenario.latency_ns)?
            {
                sequence += 1;
                in_flight.push_back(f);
            }
        }
        while let Some(f) = in_flight.pop_front() {
            if f.publish_time_ns > now {
                in_flight.push_front(f);
                break;
            }
            host.offer_frame(&f);
        }
        let record = host.tick(now, &mut link, &timing);
        let reconstruction = host.servo().reconstruction();
        records.push(RunTick {
            record,
            time_s: (tick * scenario.tick_period_ns) as f64 * 1e-9,
            world_from_camera: camera_pose,
            errors: pose_errors(&camera_pose, &truth, &mount, &scenario.camera),
            map_error_m: map_error(&reconstruction.points(), &truth.target_keypoints_world),
            keyframes: reconstruction.keyframe_count(),
        });
        if record.outputs.state == ServoState::Converged as u32 {
            first_converged.get_or_insert(tick);
        }
        if scenario.stop_on_converged
            && first_converged.is_some_and(|t| tick >= t + scenario.settle_ticks)
        {
            break;
        }
    }

    let final_camera = records
        .last()
        .map_or(initial_camera, |r| r.world_from_camera);
    let result = summarize(
        scenario,
        &truth,
        &records,
        &final_camera,
        &RunCounts {
            frames_published: sequence,
        },
    );
    Ok(RunOutput {
        result,
        records,
        truth,
        target: scenario.target.clone(),
        final_map: host.servo().reconstruction().points(),
    })
}
