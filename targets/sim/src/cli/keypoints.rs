//! `crossvs-sim keypoints`: the synthetic perception process. It follows the simulated
//! vehicle's true pose (GroundTruthPose over iceoryx2, published by the servo's simulated
//! vehicle link), renders the scenario's target car through the scenario's keypoint camera
//! (noise, outliers, dropouts, self-occlusion) at a fixed rate, and publishes the
//! KeypointFrames over iceoryx2 after the configured latency.
//!
//! Frames are stamped with the capture time of the pose they show (the ground truth's time,
//! CLOCK_MONOTONIC) and the moment they are actually sent. Built with the `ipc` feature.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::bail;
use crossvs_sim::scenario::load_scenario;
use firmware_core::geometry::Pose;
use firmware_core::nalgebra::{Quaternion, Translation3, UnitQuaternion};
use iceoryx2::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shm_schemas::{GroundTruthPose, KeypointFrame};

/// Arguments of `crossvs-sim keypoints`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scenario file: the target car, the keypoint camera and the vehicle's camera mount.
    #[arg(long)]
    scenario: PathBuf,
    /// iceoryx2 service prefix: reads `<prefix>/sim/ground_truth`, writes `<prefix>/keypoints`.
    #[arg(long, default_value = "crossvs")]
    prefix: String,
    /// Frames per second (default: the scenario's camera.frame_rate_hz, else its tick rate).
    #[arg(long)]
    rate_hz: Option<f64>,
    /// Capture-to-publish latency, milliseconds (default: the scenario's camera.latency_ms).
    #[arg(long)]
    latency_ms: Option<f64>,
    /// Seed of the noise (default: the scenario's seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long)]
    duration_s: Option<f64>,
    /// Make every Nth frame invalid (a NaN keypoint), to exercise the servo's rejection.
    #[arg(long)]
    corrupt_every: Option<u64>,
    /// iceoryx2 node name.
    #[arg(long, default_value = "crossvs-sim-keypoints")]
    node_name: String,
}

/// CLOCK_MONOTONIC in nanoseconds: the clock of every crossvs timestamp.
fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64) * 1_000_000_000 + ts.tv_nsec as u64
}

fn pose_of(gt: &GroundTruthPose) -> Option<Pose> {
    let [w, x, y, z] = gt.orientation_wxyz;
    let q = Quaternion::new(w, x, y, z);
    let finite = gt
        .position_m
        .iter()
        .chain(gt.orientation_wxyz.iter())
        .all(|v| v.is_finite());
    if !finite || q.norm() <= 0.5 {
        return None;
    }
    let [px, py, pz] = gt.position_m;
    Some(Pose::from_parts(
        Translation3::new(px, py, pz),
        UnitQuaternion::from_quaternion(q),
    ))
}

fn service<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
) -> anyhow::Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
> {
    let service_name =
        ServiceName::new(name).map_err(|e| anyhow::anyhow!("service name `{name}`: {e:?}"))?;
    node.service_builder(&service_name)
        .publish_subscribe::<T>()
        .open_or_create()
        .map_err(|e| anyhow::anyhow!("iceoryx2 service `{name}`: {e:?}"))
}

/// Runs `crossvs-sim keypoints`.
pub fn main(args: Args) -> anyhow::Result<()> {
    set_log_level_from_env_or(LogLevel::Error);
    let scenario = load_scenario(&args.scenario)?;
    let default_rate = 1e9 / (scenario.tick_period_ns * scenario.frame_every_ticks) as f64;
    let rate = args.rate_hz.unwrap_or(default_rate);
    if !(rate.is_finite() && (0.1..=1000.0).contains(&rate)) {
        bail!("--rate-hz must be within [0.1, 1000] (got {rate})");
    }
    let latency_ns = match args.latency_ms {
        Some(ms) if ms.is_finite() && (0.0..=10_000.0).contains(&ms) => (ms * 1e6).round() as u64,
        Some(ms) => bail!("--latency-ms must be within [0, 10000] (got {ms})"),
        None => scenario.latency_ns,
    };
    if args.corrupt_every == Some(0) {
        bail!("--corrupt-every must be at least 1");
    }
    let mount = scenario.vehicle.body_from_camera();
    let period_ns = (1e9 / rate).round() as u64;
    let end = args
        .duration_s
        .map(|d| monotonic_ns() + (d.max(0.0) * 1e9) as u64);

    let node_name =
        NodeName::new(&args.node_name).map_err(|e| anyhow::anyhow!("node name: {e:?}"))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("iceoryx2 node: {e:?}"))?;
    // A previous publisher killed without cleanup leaves its port behind: free it.
    let _ = node.try_cleanup_dead_nodes();
    let gt_name = format!("{}/sim/ground_truth", args.prefix);
    let kp_name = format!("{}/keypoints", args.prefix);
    let ground_truth = service::<GroundTruthPose>(&node, &gt_name)?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("subscriber on `{gt_name}`: {e:?}"))?;
    let publisher = service::<KeypointFrame>(&node, &kp_name)?
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("publisher on `{kp_name}`: {e:?}"))?;
    eprintln!(
        "crossvs-sim keypoints: {} at {rate:.1} Hz, latency {:.1} ms, `{gt_name}` -> `{kp_name}`",
        scenario.target.model.name,
        latency_ns as f64 * 1e-6
    );

    let mut rng = ChaCha8Rng::seed_from_u64(args.seed.unwrap_or(scenario.seed));
    let mut latest: Option<GroundTruthPose> = None;
    let mut pending: VecDeque<(u64, KeypointFrame)> = VecDeque::new();
    let mut sequence = 0u64;
    let mut last_capture: Option<u64> = None;
    let mut published = 0u64;
    let mut next = monotonic_ns() + period_ns;
    loop {
        while let Some(sample) = ground_truth
            .receive()
            .map_err(|e| anyhow::anyhow!("receiving on `{gt_name}`: {e:?}"))?
        {
            latest = Some(*sample.payload());
        }
        let now = monotonic_ns();
        if now >= next {
            next += period_ns * (1 + (now - next) / period_ns);
            let fresh = latest.filter(|g| Some(g.time_ns) != last_capture);
            if let Some(pose) = fresh.as_ref().and_then(pose_of) {
                let gt = fresh.as_ref().map_or(now, |g| g.time_ns);
                last_capture = Some(gt);
                let camera_pose = pose * mount;
                let mut frame = scenario.camera.observe(
                    &camera_pose,
                    &scenario.target,
                    &mut rng,
                    sequence,
                    gt,
                    gt,
                );
                if args.corrupt_every.is_some_and(|n| (sequence + 1) % n == 0) {
                    frame.keypoints[0].u_px = f64::NAN;
                    frame.keypoints[0].flags |= shm_schemas::keypoint_flags::DETECTED;
                }
                sequence += 1;
                pending.push_back((gt + latency_ns, frame));
            }
        }
        let now = monotonic_ns();
        while pending.front().is_some_and(|(t, _)| *t <= now) {
            let Some((_, mut frame)) = pending.pop_front() else {
                break;
            };
            frame.publish_time_ns = monotonic_ns().max(frame.capture_time_ns);
            let sample = publisher
                .loan_uninit()
                .map_err(|e| anyhow::anyhow!("loan on `{kp_name}`: {e:?}"))?;
            sample
                .write_payload(frame)
                .send()
                .map_err(|e| anyhow::anyhow!("send on `{kp_name}`: {e:?}"))?;
            published += 1;
        }
        if end.is_some_and(|e| now >= e) {
            break;
        }
        let wake = pending.front().map_or(next, |(t, _)| (*t).min(next));
        let sleep = wake
            .saturating_sub(monotonic_ns())
            .clamp(100_000, 2_000_000);
        if node.wait(Duration::from_nanos(sleep)).is_err() {
            break; // SIGINT/SIGTERM
        }
    }
    eprintln!("crossvs-sim keypoints: stopped after {published} frames");
    Ok(())
}
