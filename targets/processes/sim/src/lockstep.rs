//! Servoing from pixels in simulated time: the in-process closed loop of
//! [`crossvs_experiment::run::run_with`] with its keypoints detected on rendered frames by the
//! real `crossvs-perception run` process, one frame at a time.
//!
//! At each capture the simulator renders the target car from the vehicle's true camera
//! pose (the look of `crossvs-sim frames`), publishes the frame on `<prefix>/frames` over
//! iceoryx2 with the simulated capture time, and waits for perception's keypoints of that
//! frame on `<prefix>/keypoints`; the keypoints reach the servo after the scenario's
//! latency, counted on the simulated clock. The desired view is detected on the source
//! car's rendered desired view, as in the real-time visual demo.
//!
//! Unlike the real-time demo, the result does not depend on how fast this machine renders
//! and infers: the same scenario gives the same flight (the renderer and the network are
//! deterministic), at whatever wall-clock speed the two allow.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use firmware_core::geometry::Pose;
use firmware_core::pnp::PnpConfig;
use firmware_core::servo::DesiredView;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use iceoryx2::service::port_factory::PortFactory as _;
use shm_schemas::{frames_service, CameraFrame, KeypointFrame};

use crate::demo::{
    desired_keypoints, visual_perception_command, write_figure10, DemoError, ManagedChild,
    VisualOptions,
};
use crossvs_config::desired::DesiredKeypoints;
use crossvs_experiment::error::ExperimentError;
use crossvs_experiment::output::{write_run, WrittenRun};
use crossvs_experiment::result::RunResult;
use crossvs_experiment::run::{run_with, KeypointSource};
use crossvs_render::frames::{FrameOptions, FrameScene};
use crossvs_servo::signals;
use crossvs_world::scenario::{Scenario, ScenarioFile};

/// Options of a lock-step run from pixels.
#[derive(Clone, Debug)]
pub struct LockstepOptions {
    /// The sim scenario.
    pub scenario: PathBuf,
    /// Output folder.
    pub out: PathBuf,
    /// iceoryx2 service prefix (unique per run so runs do not cross-talk).
    pub prefix: String,
    /// The perception binary and the keypoint model.
    pub visual: VisualOptions,
    /// Draw the PNG plots.
    pub plots: bool,
    /// Longest flight, simulated seconds (default: the scenario's `duration_s`).
    pub duration_s: Option<f64>,
    /// Servo and vehicle tick rate, Hz (default: the scenario's `tick_rate_hz`).
    pub rate_hz: Option<f64>,
    /// Longest wait for perception's keypoints of one frame; a frame not answered in
    /// time is counted and the servo gets no keypoints from it.
    pub frame_timeout: Duration,
}

/// What a lock-step run did, besides its result (also in `lockstep.json`).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LockstepCounts {
    /// Frames rendered and published.
    pub frames: u64,
    /// Captures the renderer refused (the camera at or below the ground).
    pub not_rendered: u64,
    /// Frames perception did not answer within the timeout.
    pub unanswered: u64,
    /// Rendering, summed over the frames, seconds.
    pub render_s: f64,
    /// Publish to keypoints received (perception's whole frame), summed, seconds.
    pub perception_s: f64,
}

/// The outcome of a lock-step run.
#[derive(Clone, Debug)]
pub struct LockstepOutcome {
    /// The result (also in `result.json`), judged against the scenario's exact desired view.
    pub result: RunResult,
    /// The files written.
    pub written: WrittenRun,
    /// `figure10.png` (absent when the final view could not be rendered; the reason is
    /// printed).
    pub figure10: Option<PathBuf>,
    /// Frames and time spent per stage.
    pub counts: LockstepCounts,
    /// Wall time of the run, seconds.
    pub wall_s: f64,
}

/// Opens (or creates) the camera-frame service `name` with [`frames_service`]'s settings,
/// the ones `crossvs-perception`'s frame source opens it with.
pub fn open_frames_service(
    node: &Node<ipc::Service>,
    name: &str,
) -> Result<PortFactory<ipc::Service, CameraFrame, ()>, String> {
    let service_name: ServiceName = name
        .try_into()
        .map_err(|e| format!("service name `{name}`: {e:?}"))?;
    frames_service::open_or_create(node, &service_name)
        .map_err(|e| format!("iceoryx2 service `{name}`: {e:?}"))
}

/// A loaned frame sample, zero-filled in place (the 1.2 MB frame never touches the stack).
pub fn loan_zeroed(
    publisher: &Publisher<ipc::Service, CameraFrame, ()>,
) -> Result<SampleMut<ipc::Service, CameraFrame, ()>, String> {
    let sample = publisher
        .loan_uninit()
        .map_err(|e| format!("loan of a frame sample: {e:?}"))?;
    // SAFETY: `CameraFrame` is `Pod` (checked by bytemuck's derive): every bit pattern, all
    // zeros included, is a valid value, so the zero-filled payload is initialised.
    #[allow(unsafe_code)]
    let sample = unsafe {
        let mut sample = sample;
        sample.payload_mut().as_mut_ptr().write_bytes(0, 1);
        sample.assume_init()
    };
    Ok(sample)
}

/// Keypoints detected by the perception process on frames rendered on demand.
struct PixelKeypoints {
    scene: FrameScene,
    camera_from_body: Pose,
    publisher: Publisher<ipc::Service, CameraFrame, ()>,
    keypoints: Subscriber<ipc::Service, KeypointFrame, ()>,
    perception: ManagedChild,
    timeout: Duration,
    rendered: u64,
    counts: LockstepCounts,
}

impl PixelKeypoints {
    fn perception_gone(&mut self) -> Option<ExperimentError> {
        let status = self.perception.exited()?;
        Some(ExperimentError::Keypoints(
            self.perception
                .failure("crossvs-perception run", status)
                .to_string(),
        ))
    }
}

impl KeypointSource for PixelKeypoints {
    fn observe(
        &mut self,
        world_from_camera: &Pose,
        sequence: u64,
        capture_time_ns: u64,
        publish_time_ns: u64,
    ) -> Result<Option<KeypointFrame>, ExperimentError> {
        if signals::stop_requested() {
            return Err(ExperimentError::Keypoints("interrupted".into()));
        }
        let world_from_body = world_from_camera * self.camera_from_body;
        let mut sample = loan_zeroed(&self.publisher).map_err(ExperimentError::Keypoints)?;
        let t0 = Instant::now();
        // A capture of its own number for the sensor noise, whatever the servo received.
        let rendered = self.scene.render_into(
            &world_from_body,
            self.rendered,
            capture_time_ns,
            sample.payload_mut(),
        );
        if rendered.is_err() {
            self.counts.not_rendered += 1;
            return Ok(None);
        }
        self.rendered += 1;
        let t1 = Instant::now();
        sample
            .send()
            .map_err(|e| ExperimentError::Keypoints(format!("sending a frame: {e:?}")))?;
        self.counts.frames += 1;
        self.counts.render_s += (t1 - t0).as_secs_f64();
        loop {
            while let Some(s) = self
                .keypoints
                .receive()
                .map_err(|e| ExperimentError::Keypoints(format!("receiving keypoints: {e:?}")))?
            {
                if s.payload().capture_time_ns == capture_time_ns {
                    self.counts.perception_s += t1.elapsed().as_secs_f64();
                    // Numbered and delivered on the simulated clock.
                    return Ok(Some(KeypointFrame {
                        sequence,
                        publish_time_ns,
                        ..*s.payload()
                    }));
                }
            }
            if let Some(e) = self.perception_gone() {
                return Err(e);
            }
            if t1.elapsed() >= self.timeout {
                self.counts.unanswered += 1;
                return Ok(None);
            }
            if signals::stop_requested() {
                return Err(ExperimentError::Keypoints("interrupted".into()));
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }
}

/// The desired view from the desired keypoints JSON written by `crossvs-perception
/// desired`: PnP on the source's model, as the servo's config does it.
fn desired_view(scenario: &Scenario, json: &Path) -> Result<DesiredView, DemoError> {
    let text = std::fs::read_to_string(json).map_err(|source| DemoError::Io {
        path: json.to_path_buf(),
        source,
    })?;
    let frame = DesiredKeypoints::from_json_str(&text, &json.display().to_string())?.to_frame()?;
    DesiredView::from_keypoints(
        &frame,
        &scenario.source.keypoint_set(),
        &scenario.camera.intrinsics,
        scenario.servo.min_confidence,
        &PnpConfig::default(),
    )
    .map_err(|e| DemoError::DesiredView(format!("{}: {e}", json.display())))
}

/// How long the perception process may take to load its model and connect.
const STARTUP: Duration = Duration::from_secs(60);

/// Flies the scenario from pixels in simulated time and writes the run's files to
/// `o.out`: `result.json`, `timeseries.csv`, the plots, `desired.png` / `desired.json`,
/// perception's `frames.mcap` and `visual.avi`, `figure10.png`, `lockstep.json` (frames
/// and time per stage).
pub fn run_lockstep(o: &LockstepOptions) -> Result<LockstepOutcome, DemoError> {
    let started = Instant::now();
    crossvs_servo::ipc::quiet_iceoryx2();
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| DemoError::Io { path, source }
    };
    std::fs::create_dir_all(&o.out).map_err(io(&o.out))?;
    if !o.visual.model.is_file() {
        return Err(DemoError::ModelMissing(o.visual.model.clone()));
    }
    if !o.visual.perception_bin.is_file() {
        return Err(DemoError::PerceptionMissing(
            o.visual.perception_bin.clone(),
        ));
    }
    let mut file = ScenarioFile::load(&o.scenario)?;
    if let Some(d) = o.duration_s {
        file.duration_s = d;
    }
    if let Some(r) = o.rate_hz {
        file.tick_rate_hz = r;
    }
    let scenario = file.resolve(o.scenario.parent().unwrap_or(Path::new(".")))?;
    let scenario_copy = o.out.join("scenario.toml");
    if scenario_copy != o.scenario {
        std::fs::copy(&o.scenario, &scenario_copy).map_err(io(&scenario_copy))?;
    }
    let json = desired_keypoints(&o.visual, &scenario, &o.out)?;
    let desired = desired_view(&scenario, &json)?;

    let ipc = DemoError::Ports;
    let node =
        crossvs_servo::ipc::create_node(&format!("crossvs-lockstep-{}", std::process::id()))?;
    let frames_name = format!("{}/frames", o.prefix);
    let frames = open_frames_service(&node, &frames_name).map_err(ipc)?;
    let publisher = frames
        .publisher_builder()
        .create()
        .map_err(|e| ipc(format!("publisher on `{frames_name}`: {e:?}")))?;
    let keypoints_name = format!("{}/keypoints", o.prefix);
    let keypoint_service = shm_schemas::keypoints_service::open_or_create(
        &node,
        &keypoints_name
            .as_str()
            .try_into()
            .map_err(|e| ipc(format!("service name `{keypoints_name}`: {e:?}")))?,
    )
    .map_err(|e| ipc(format!("iceoryx2 service `{keypoints_name}`: {e:?}")))?;
    let keypoints = keypoint_service
        .subscriber_builder()
        .create()
        .map_err(|e| ipc(format!("subscriber on `{keypoints_name}`: {e:?}")))?;
    let mut perception = ManagedChild::spawn(
        "crossvs-perception run",
        visual_perception_command(&o.visual, &o.prefix, &o.out),
        &o.out.join("perception.log"),
    )?;
    // A frame sent before perception subscribes would be lost: wait for both its ports.
    let waiting = Instant::now();
    while frames.dynamic_config().number_of_subscribers() == 0
        || keypoint_service.dynamic_config().number_of_publishers() == 0
    {
        if let Some(status) = perception.exited() {
            return Err(perception.failure("crossvs-perception run", status));
        }
        if signals::stop_requested() {
            return Err(DemoError::Interrupted);
        }
        if waiting.elapsed() > STARTUP {
            return Err(DemoError::Ports(format!(
                "crossvs-perception run did not connect to `{frames_name}` and \
                 `{keypoints_name}` within {STARTUP:?} (log: {})",
                o.out.join("perception.log").display()
            )));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let scene = FrameScene::new(
        &scenario,
        FrameOptions {
            seed: scenario.seed,
            ..FrameOptions::default()
        },
    )
    .map_err(|e| DemoError::Render {
        what: "the frames".into(),
        detail: e.to_string(),
    })?;
    let mut source = PixelKeypoints {
        scene,
        camera_from_body: scenario.vehicle.body_from_camera().inverse(),
        publisher,
        keypoints,
        perception,
        timeout: o.frame_timeout,
        rendered: 0,
        counts: LockstepCounts::default(),
    };
    let flown = run_with(&scenario, &desired, &mut source);
    // Perception finishes its video and frame log on SIGTERM.
    source.perception.stop(Duration::from_secs(20));
    if signals::stop_requested() {
        return Err(DemoError::Interrupted);
    }
    let output = flown?;
    let written = write_run(&o.out, &output, o.plots)?;
    let counts_path = o.out.join("lockstep.json");
    let counts = serde_json::to_string_pretty(&source.counts).unwrap_or_default() + "\n";
    std::fs::write(&counts_path, counts).map_err(io(&counts_path))?;
    let final_body = output
        .records
        .last()
        .map(|r| r.world_from_camera * source.camera_from_body);
    let figure10 = write_figure10(&scenario, &json, final_body, &o.out)
        .map_err(|e| eprintln!("figure 10 skipped: {e}"))
        .ok();
    Ok(LockstepOutcome {
        result: output.result,
        written,
        figure10,
        counts: source.counts,
        wall_s: started.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_zeroed_loan_is_a_valid_empty_frame() {
        crossvs_servo::ipc::quiet_iceoryx2();
        let node =
            crossvs_servo::ipc::create_node(&format!("lockstep-test-{}", std::process::id()))
                .unwrap();
        let service = open_frames_service(
            &node,
            &format!("crossvs/lockstep-test-{}", std::process::id()),
        )
        .unwrap();
        let publisher = service.publisher_builder().create().unwrap();
        let sample = loan_zeroed(&publisher).unwrap();
        assert!(sample.payload().pixels.iter().all(|&b| b == 0));
        assert_eq!(sample.payload().width_px, 0);
    }
}
