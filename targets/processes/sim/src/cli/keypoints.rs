//! `crossvs-sim keypoints`: the synthetic perception process. It follows the simulated
//! vehicle's true pose, projects the scenario's target car through the scenario's keypoint
//! camera (noise, outliers, dropouts, self-occlusion) at a fixed rate, and publishes the
//! KeypointFrames over iceoryx2 after the configured latency (the loop:
//! [`super::camera_loop`]).
//!
//! Frames are stamped with the capture time of the pose they show (the ground truth's time,
//! CLOCK_MONOTONIC) and the moment they are actually sent.

use anyhow::bail;
use crossvs_clock::monotonic_ns;
use crossvs_world::scenario::Scenario;
use firmware_core::geometry::Pose;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shm_schemas::KeypointFrame;

use super::camera_loop::{self, CameraArgs, CameraNode, CameraPublisher};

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
    publisher: CameraPublisher<KeypointFrame>,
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
        self.publisher.send_copy(frame)
    }
}

/// Runs `crossvs-sim keypoints`.
pub fn main(args: Args) -> anyhow::Result<()> {
    let (scenario, timing) = args.camera.load()?;
    if args.corrupt_every == Some(0) {
        bail!("--corrupt-every must be at least 1");
    }
    let node = CameraNode::open(&args.node_name, &args.camera)?;
    let kp_name = args.camera.service_name("keypoints");
    let publisher = crossvs_servo::ipc::keypoint_publisher(node.node(), &kp_name)?;
    eprintln!(
        "crossvs-sim keypoints: {} at {:.1} Hz, latency {:.1} ms, `{}` -> `{kp_name}`",
        scenario.target.model.name,
        timing.rate_hz,
        timing.latency_ns as f64 * 1e-6,
        node.ground_truth_name(),
    );
    let mut camera = KeypointCamera {
        mount: scenario.vehicle.body_from_camera(),
        rng: ChaCha8Rng::seed_from_u64(args.seed.unwrap_or(scenario.seed)),
        scenario,
        sequence: 0,
        corrupt_every: args.corrupt_every,
        publisher: CameraPublisher::new(publisher, kp_name),
    };
    let published = node.run(&timing, &mut camera)?;
    eprintln!("crossvs-sim keypoints: stopped after {published} frames");
    Ok(())
}
