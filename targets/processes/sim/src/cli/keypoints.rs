//! `crossvs-sim keypoints`: the synthetic perception process. It follows the simulated
//! vehicle's true pose, projects the scenario's target car through the scenario's keypoint
//! camera (noise, outliers, dropouts, self-occlusion) at a fixed rate, and publishes the
//! KeypointFrames over iceoryx2 after the configured latency (the loop:
//! [`super::camera_loop`]).
//!
//! Frames are stamped with the capture time of the pose they show (the ground truth's time,
//! CLOCK_MONOTONIC) and the moment they are actually sent.

use anyhow::bail;
use crossvs_world::scenario::{load_scenario, Scenario};
use firmware_core::geometry::Pose;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shm_schemas::KeypointFrame;

use super::camera_loop::{self, monotonic_ns, CameraArgs};

/// Arguments of `crossvs-sim keypoints`.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    camera: CameraArgs,
    /// Seed of the noise (default: the scenario's seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Make every Nth frame invalid (a NaN keypoint), to exercise the servo's rejection.
    #[arg(long)]
    corrupt_every: Option<u64>,
    /// iceoryx2 node name.
    #[arg(long, default_value = "crossvs-sim-keypoints")]
    node_name: String,
}

/// The keypoint camera on `<prefix>/keypoints`.
struct KeypointCamera {
    scenario: Scenario,
    mount: Pose,
    rng: ChaCha8Rng,
    sequence: u64,
    corrupt_every: Option<u64>,
    publisher: Publisher<ipc::Service, KeypointFrame, ()>,
    service: String,
}

impl camera_loop::Camera for KeypointCamera {
    type Pending = KeypointFrame;

    fn capture(
        &mut self,
        world_from_body: &Pose,
        capture_time_ns: u64,
    ) -> anyhow::Result<Option<KeypointFrame>> {
        let camera_pose = world_from_body * self.mount;
        let mut frame = self.scenario.camera.observe(
            &camera_pose,
            &self.scenario.target,
            &mut self.rng,
            self.sequence,
            capture_time_ns,
            capture_time_ns,
        );
        if self
            .corrupt_every
            .is_some_and(|n| (self.sequence + 1) % n == 0)
        {
            frame.keypoints[0].u_px = f64::NAN;
            frame.keypoints[0].flags |= shm_schemas::keypoint_flags::DETECTED;
        }
        self.sequence += 1;
        Ok(Some(frame))
    }

    fn publish(&mut self, mut frame: KeypointFrame) -> anyhow::Result<()> {
        frame.publish_time_ns = monotonic_ns().max(frame.capture_time_ns);
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| anyhow::anyhow!("loan on `{}`: {e:?}", self.service))?;
        sample
            .write_payload(frame)
            .send()
            .map_err(|e| anyhow::anyhow!("send on `{}`: {e:?}", self.service))?;
        Ok(())
    }
}

/// Runs `crossvs-sim keypoints`.
pub fn main(args: Args) -> anyhow::Result<()> {
    set_log_level_from_env_or(LogLevel::Error);
    let scenario = load_scenario(&args.camera.scenario)?;
    let timing = args.camera.timing(&scenario)?;
    if args.corrupt_every == Some(0) {
        bail!("--corrupt-every must be at least 1");
    }
    let node = camera_loop::node(&args.node_name)?;
    let (gt_name, ground_truth) = camera_loop::ground_truth_subscriber(&node, &args.camera)?;
    let kp_name = args.camera.service_name("keypoints");
    let publisher = crossvs_servo::ipc::keypoint_publisher(&node, &kp_name)?;
    eprintln!(
        "crossvs-sim keypoints: {} at {:.1} Hz, latency {:.1} ms, `{gt_name}` -> `{kp_name}`",
        scenario.target.model.name,
        timing.rate_hz,
        timing.latency_ns as f64 * 1e-6
    );
    let mut camera = KeypointCamera {
        mount: scenario.vehicle.body_from_camera(),
        rng: ChaCha8Rng::seed_from_u64(args.seed.unwrap_or(scenario.seed)),
        scenario,
        sequence: 0,
        corrupt_every: args.corrupt_every,
        publisher,
        service: kp_name,
    };
    let published = camera_loop::run(&node, &ground_truth, &timing, &mut camera)?;
    eprintln!("crossvs-sim keypoints: stopped after {published} frames");
    Ok(())
}
