//! The simulated camera's loop, shared by `crossvs-sim keypoints` and `crossvs-sim frames`:
//! follow the vehicle's true pose (GroundTruthPose over iceoryx2, published by the servo's
//! simulated vehicle link, the separate vehicle process or `crossvs-bebop-emu`), capture at
//! a fixed rate from the newest pose not captured yet, and publish each capture once its
//! capture time plus the latency has come (or, when making it took longer, as soon as it is
//! made).
//!
//! Captures are stamped with the time of the pose they show (the ground truth's time,
//! CLOCK_MONOTONIC).
//!
//! A camera's process, written once here: [`CameraArgs::load`] (the scenario and the
//! timing), [`CameraNode::open`] (the node and the ground truth it follows), a
//! [`CameraPublisher`] on the camera's output service, and [`CameraNode::run`] with the
//! camera's own [`Camera`] (what it captures and what it sends).

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::bail;
use crossvs_clock::monotonic_ns;
use crossvs_world::scenario::{load_scenario, Scenario};
use firmware_core::geometry::Pose;
use firmware_core::nalgebra::{Quaternion, Translation3, UnitQuaternion};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample_mut::SampleMut;
use shm_schemas::GroundTruthPose;

/// Arguments every simulated camera takes.
#[derive(clap::Args, Debug)]
pub struct CameraArgs {
    /// Scenario file: the target car, the camera and the vehicle's camera mount.
    #[arg(long)]
    pub scenario: PathBuf,
    /// iceoryx2 service prefix: reads `<prefix>/sim/ground_truth`, writes under `<prefix>/`.
    #[arg(long, default_value = "crossvs")]
    pub prefix: String,
    /// Frames per second (default: the scenario's camera.frame_rate_hz, else its tick rate).
    #[arg(long)]
    pub rate_hz: Option<f64>,
    /// Capture-to-publish latency, milliseconds (default: the scenario's camera.latency_ms).
    #[arg(long)]
    pub latency_ms: Option<f64>,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// No vehicle: capture the scenario's initial view at every tick, stamped with the
    /// tick's time (to look at the output, or to measure the rate reached).
    #[arg(long)]
    pub still: bool,
}

/// The loop's timing, checked.
#[derive(Clone, Copy, Debug)]
pub struct Timing {
    /// Captures per second.
    pub rate_hz: f64,
    /// Capture period, nanoseconds.
    pub period_ns: u64,
    /// Capture-to-publish latency, nanoseconds.
    pub latency_ns: u64,
    /// Run for this long, nanoseconds (None: until stopped).
    pub duration_ns: Option<u64>,
    /// `--still`: the vehicle's initial body pose, captured at every tick.
    pub still: Option<Pose>,
}

impl CameraArgs {
    /// The scenario file and the loop's [`timing`](Self::timing) for it.
    pub fn load(&self) -> anyhow::Result<(Scenario, Timing)> {
        let scenario = load_scenario(&self.scenario)?;
        let timing = self.timing(&scenario)?;
        Ok((scenario, timing))
    }

    /// The rate and latency asked for, else the scenario's; errors name the option.
    pub fn timing(&self, scenario: &Scenario) -> anyhow::Result<Timing> {
        let default_rate = 1e9 / (scenario.tick_period_ns * scenario.frame_every_ticks) as f64;
        let rate_hz = self.rate_hz.unwrap_or(default_rate);
        if !(rate_hz.is_finite() && (0.1..=1000.0).contains(&rate_hz)) {
            bail!("--rate-hz must be within [0.1, 1000] (got {rate_hz})");
        }
        let latency_ns = match self.latency_ms {
            Some(ms) if ms.is_finite() && (0.0..=10_000.0).contains(&ms) => {
                (ms * 1e6).round() as u64
            }
            Some(ms) => bail!("--latency-ms must be within [0, 10000] (got {ms})"),
            None => scenario.latency_ns,
        };
        let duration_ns = match self.duration_s {
            Some(d) if d.is_finite() && d >= 0.0 => Some((d * 1e9) as u64),
            Some(d) => bail!("--duration-s must be a non-negative number of seconds (got {d})"),
            None => None,
        };
        let vehicle = &scenario.vehicle;
        let still = self
            .still
            .then(|| vehicle.world_from_camera() * vehicle.body_from_camera().inverse());
        Ok(Timing {
            rate_hz,
            period_ns: (1e9 / rate_hz).round() as u64,
            latency_ns,
            duration_ns,
            still,
        })
    }

    /// `<prefix>/<name>`.
    pub fn service_name(&self, name: &str) -> String {
        format!("{}/{name}", self.prefix)
    }
}

/// What a simulated camera does with a pose.
pub trait Camera {
    /// A capture waiting for its publish time.
    type Pending;

    /// Captures what the camera sees from `world_from_body` at `capture_time_ns`; `None`
    /// when this pose gives no capture (the tick is skipped).
    fn capture(
        &mut self,
        world_from_body: &Pose,
        capture_time_ns: u64,
    ) -> anyhow::Result<Option<Self::Pending>>;

    /// Sends a capture whose time has come.
    fn publish(&mut self, pending: Self::Pending) -> anyhow::Result<()>;
}

/// The body pose a ground-truth sample carries (None when it is not finite or not a
/// rotation).
pub fn pose_of(gt: &GroundTruthPose) -> Option<Pose> {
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

/// The service `name` with payload `T`, opened as it is or created with iceoryx2's
/// defaults.
pub fn service<T: std::fmt::Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    name: &str,
) -> anyhow::Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .open_or_create()
        .map_err(|e| anyhow::anyhow!("iceoryx2 service `{name}`: {e:?}"))
}

/// `name` as an iceoryx2 service name.
pub fn service_name(name: &str) -> anyhow::Result<ServiceName> {
    ServiceName::new(name).map_err(|e| anyhow::anyhow!("service name `{name}`: {e:?}"))
}

/// A node named `name`, after freeing the ports of dead nodes (a previous publisher killed
/// without cleanup leaves its port behind).
fn node(name: &str) -> anyhow::Result<Node<ipc::Service>> {
    let node_name = NodeName::new(name).map_err(|e| anyhow::anyhow!("node name: {e:?}"))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("iceoryx2 node: {e:?}"))?;
    let _ = node.try_cleanup_dead_nodes();
    Ok(node)
}

/// A simulated camera's node and the ground truth it follows.
pub struct CameraNode {
    node: Node<ipc::Service>,
    ground_truth_name: String,
    ground_truth: Subscriber<ipc::Service, GroundTruthPose, ()>,
}

impl CameraNode {
    /// iceoryx2's logging at errors (unless its environment says otherwise), the node
    /// `node_name` and a subscriber to `<prefix>/sim/ground_truth`.
    pub fn open(node_name: &str, args: &CameraArgs) -> anyhow::Result<Self> {
        set_log_level_from_env_or(LogLevel::Error);
        let node = node(node_name)?;
        let ground_truth_name = args.service_name("sim/ground_truth");
        let ground_truth = service::<GroundTruthPose>(&node, &ground_truth_name)?
            .subscriber_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("subscriber on `{ground_truth_name}`: {e:?}"))?;
        Ok(Self {
            node,
            ground_truth_name,
            ground_truth,
        })
    }

    /// The node, for the camera's publisher.
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// The ground truth's service name.
    pub fn ground_truth_name(&self) -> &str {
        &self.ground_truth_name
    }

    /// Runs the camera until the duration is over or SIGINT/SIGTERM; returns the captures
    /// published.
    pub fn run<C: Camera>(&self, timing: &Timing, camera: &mut C) -> anyhow::Result<u64> {
        run(&self.node, &self.ground_truth, timing, camera)
    }
}

/// A camera's publisher with its service's name, which its errors name.
pub struct CameraPublisher<T: std::fmt::Debug + ZeroCopySend + 'static> {
    publisher: Publisher<ipc::Service, T, ()>,
    service: String,
}

impl<T: std::fmt::Debug + ZeroCopySend + 'static> CameraPublisher<T> {
    /// `publisher` on the service `service`.
    pub fn new(publisher: Publisher<ipc::Service, T, ()>, service: String) -> Self {
        Self { publisher, service }
    }

    /// The port, to loan samples from.
    pub fn port(&self) -> &Publisher<ipc::Service, T, ()> {
        &self.publisher
    }

    /// The service's name.
    pub fn service(&self) -> &str {
        &self.service
    }

    /// Sends a loaned sample.
    pub fn send(&self, sample: SampleMut<ipc::Service, T, ()>) -> anyhow::Result<()> {
        sample
            .send()
            .map_err(|e| anyhow::anyhow!("send on `{}`: {e:?}", self.service))?;
        Ok(())
    }

    /// Sends a copy of `value` in a new sample.
    pub fn send_copy(&self, value: T) -> anyhow::Result<()> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| anyhow::anyhow!("loan on `{}`: {e:?}", self.service))?;
        self.send(sample.write_payload(value))
    }
}

/// The loop of [`CameraNode::run`].
fn run<C: Camera>(
    node: &Node<ipc::Service>,
    ground_truth: &Subscriber<ipc::Service, GroundTruthPose, ()>,
    timing: &Timing,
    camera: &mut C,
) -> anyhow::Result<u64> {
    let period_ns = timing.period_ns;
    let end = timing.duration_ns.map(|d| monotonic_ns() + d);
    let mut latest: Option<GroundTruthPose> = None;
    let mut pending: VecDeque<(u64, C::Pending)> = VecDeque::new();
    let mut last_capture: Option<u64> = None;
    let mut published = 0u64;
    let mut next = monotonic_ns() + period_ns;
    loop {
        while let Some(sample) = ground_truth
            .receive()
            .map_err(|e| anyhow::anyhow!("receiving the ground truth: {e:?}"))?
        {
            latest = Some(*sample.payload());
        }
        let now = monotonic_ns();
        if now >= next {
            next += period_ns * (1 + (now - next) / period_ns);
            if let Some(pose) = &timing.still {
                latest = Some(GroundTruthPose {
                    time_ns: now,
                    sequence: 0,
                    position_m: pose.translation.vector.into(),
                    orientation_wxyz: {
                        let q = pose.rotation.quaternion();
                        [q.w, q.i, q.j, q.k]
                    },
                });
            }
            let fresh = latest.filter(|g| Some(g.time_ns) != last_capture);
            if let Some((gt, pose)) = fresh.and_then(|g| Some((g, pose_of(&g)?))) {
                last_capture = Some(gt.time_ns);
                if let Some(capture) = camera.capture(&pose, gt.time_ns)? {
                    pending.push_back((gt.time_ns + timing.latency_ns, capture));
                }
            }
        }
        let now = monotonic_ns();
        while pending.front().is_some_and(|(t, _)| *t <= now) {
            let Some((_, capture)) = pending.pop_front() else {
                break;
            };
            camera.publish(capture)?;
            published += 1;
        }
        if end.is_some_and(|e| now >= e) {
            break;
        }
        let wake = pending.front().map_or(next, |(t, _)| (*t).min(next));
        let sleep = wake
            .saturating_sub(monotonic_ns())
            .clamp(100_000, 2_000_000);
        // iceoryx2 reports SIGINT/SIGTERM once (reading the signal consumes it): a
        // termination request stops at once. A signal that cut the sleep short is a
        // termination request when the check right after says so; any other (SIGSTOP then
        // SIGCONT: a stalled process) goes on.
        match node.wait(Duration::from_nanos(sleep)) {
            Ok(()) => {}
            Err(iceoryx2::node::NodeWaitFailure::TerminationRequest) => break,
            Err(iceoryx2::node::NodeWaitFailure::Interrupt) => {
                if matches!(
                    node.wait(Duration::ZERO),
                    Err(iceoryx2::node::NodeWaitFailure::TerminationRequest)
                ) {
                    break;
                }
            }
        }
    }
    Ok(published)
}
