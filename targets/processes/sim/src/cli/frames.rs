//! `crossvs-sim frames`: the simulated camera's images. It follows the vehicle's true pose
//! (the loop: [`super::camera_loop`]), renders the scenario's target car from the camera's
//! pose at the camera's rate with the data sets' renderer and look
//! ([`crossvs_render::frames::FrameScene`]), and publishes each image as a
//! [`shm_schemas::CameraFrame`] on `<prefix>/frames` after the scenario's latency.
//!
//! Zero-copy: every frame is rendered straight into a loaned shared-memory sample, which
//! waits, loaned, for its publish time and is then sent as it is.

use crossvs_clock::monotonic_ns;
use crossvs_render::frames::{FrameOptions, FrameScene};
use crossvs_render::SUPERSAMPLING;
use firmware_core::geometry::Pose;
use iceoryx2::prelude::*;
use iceoryx2::sample_mut::SampleMut;
use shm_schemas::CameraFrame;

use super::camera_loop::{self, CameraArgs, CameraNode, CameraPublisher};

/// Arguments of `crossvs-sim frames`.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    camera: CameraArgs,
    /// Seed of the look: paint, light, sky, ground, clutter, sensor (default: the
    /// scenario's seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Samples per pixel along each axis, 1 to 4 (the data sets render with 2).
    #[arg(long, default_value_t = SUPERSAMPLING)]
    supersampling: usize,
    /// No boxes and poles around the car (the data sets always have some).
    #[arg(long)]
    no_clutter: bool,
    /// No blur and no sensor noise.
    #[arg(long)]
    clean: bool,
    /// iceoryx2 node name.
    #[arg(long, default_value = "crossvs-sim-frames")]
    node_name: String,
}

/// The rendering camera on `<prefix>/frames`.
struct FrameCamera {
    scene: FrameScene,
    sequence: u64,
    publisher: CameraPublisher<CameraFrame>,
    render_ns_sum: u64,
    render_ns_max: u64,
    /// Frames sent more than a millisecond later than their capture time plus the latency
    /// (their rendering took longer than the latency).
    late: u64,
    latency_ns: u64,
    /// Poses the renderer refused.
    skipped: u64,
    /// Capture to send, summed and largest, nanoseconds.
    delay_ns_sum: u64,
    delay_ns_max: u64,
}

impl camera_loop::Camera for FrameCamera {
    type Pending = SampleMut<ipc::Service, CameraFrame, ()>;

    fn capture(
        &mut self,
        world_from_body: &Pose,
        capture_time_ns: u64,
    ) -> anyhow::Result<Option<Self::Pending>> {
        let started = monotonic_ns();
        let mut sample =
            crossvs_sim::lockstep::loan_zeroed(self.publisher.port()).map_err(|e| {
                anyhow::anyhow!(
                    "`{}`: {e} (frames waiting for their publish time hold a loan each)",
                    self.publisher.service()
                )
            })?;
        if let Err(e) = self.scene.render_into(
            world_from_body,
            self.sequence,
            capture_time_ns,
            sample.payload_mut(),
        ) {
            // A pose the renderer refuses (the camera at or below the ground, e.g. a drone
            // that has not taken off): no frame this tick, the loan goes back.
            self.skipped += 1;
            if self.skipped.is_power_of_two() {
                eprintln!(
                    "crossvs-sim frames: no frame for the pose at {capture_time_ns} ns: {e} \
                     ({} skipped so far)",
                    self.skipped
                );
            }
            return Ok(None);
        }
        self.sequence += 1;
        let took = monotonic_ns() - started;
        self.render_ns_sum += took;
        self.render_ns_max = self.render_ns_max.max(took);
        Ok(Some(sample))
    }

    fn publish(&mut self, mut sample: Self::Pending) -> anyhow::Result<()> {
        let frame = sample.payload_mut();
        let now = monotonic_ns();
        if now > frame.capture_time_ns + self.latency_ns + 1_000_000 {
            self.late += 1;
        }
        let delay = now.saturating_sub(frame.capture_time_ns);
        self.delay_ns_sum += delay;
        self.delay_ns_max = self.delay_ns_max.max(delay);
        frame.publish_time_ns = now.max(frame.capture_time_ns);
        self.publisher.send(sample)
    }
}

/// Runs `crossvs-sim frames`.
pub fn main(args: Args) -> anyhow::Result<()> {
    let (scenario, timing) = args.camera.load()?;
    let scene = FrameScene::new(
        &scenario,
        FrameOptions {
            seed: args.seed.unwrap_or(scenario.seed),
            supersampling: args.supersampling,
            clutter: !args.no_clutter,
            clean: args.clean,
        },
    )?;
    let node = CameraNode::open(&args.node_name, &args.camera)?;
    let frames_name = args.camera.service_name("frames");
    let service = crossvs_sim::lockstep::open_frames_service(node.node(), &frames_name)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    // One loan per frame waiting for its publish time, one being rendered, one spare.
    let waiting = timing.latency_ns.div_ceil(timing.period_ns.max(1)) as usize;
    let publisher = service
        .publisher_builder()
        .max_loaned_samples(waiting + 2)
        .create()
        .map_err(|e| anyhow::anyhow!("publisher on `{frames_name}`: {e:?}"))?;
    let cam = *scene.camera();
    eprintln!(
        "crossvs-sim frames: {} in {} x {} px, {} x {} samples per pixel, at {:.1} Hz, \
         latency {:.1} ms, `{}` -> `{frames_name}`",
        scene.car().name,
        cam.width_px,
        cam.height_px,
        args.supersampling,
        args.supersampling,
        timing.rate_hz,
        timing.latency_ns as f64 * 1e-6,
        node.ground_truth_name(),
    );
    let mut camera = FrameCamera {
        scene,
        sequence: 0,
        publisher: CameraPublisher::new(publisher, frames_name),
        render_ns_sum: 0,
        render_ns_max: 0,
        late: 0,
        skipped: 0,
        latency_ns: timing.latency_ns,
        delay_ns_sum: 0,
        delay_ns_max: 0,
    };
    let started = monotonic_ns();
    let published = node.run(&timing, &mut camera)?;
    let seconds = (monotonic_ns() - started) as f64 * 1e-9;
    let rendered = camera.sequence.max(1);
    eprintln!(
        "crossvs-sim frames: stopped after {published} frames in {seconds:.1} s ({:.1} Hz); \
         render mean {:.1} ms, max {:.1} ms; capture to send mean {:.1} ms, max {:.1} ms \
         ({} frames later than the {:.1} ms latency); {} poses not renderable",
        published as f64 / seconds.max(1e-9),
        camera.render_ns_sum as f64 / rendered as f64 * 1e-6,
        camera.render_ns_max as f64 * 1e-6,
        camera.delay_ns_sum as f64 / published.max(1) as f64 * 1e-6,
        camera.delay_ns_max as f64 * 1e-6,
        camera.late,
        timing.latency_ns as f64 * 1e-6,
        camera.skipped,
    );
    Ok(())
}
