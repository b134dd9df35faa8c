//! `crossvs-sim demo`: the multi-process closed loop. From one sim scenario it writes a
//! servo config, then starts, as separate processes,
//! - `crossvs-sim servo` (the servo's loop hosted with the simulated vehicle link, which
//!   publishes the vehicle's true pose; with [`DemoOptions::vehicle_process`], the flight
//!   binary `crossvs-servo run` and the vehicle as `crossvs-sim vehicle`), and
//! - `crossvs-sim keypoints` (synthetic perception following that pose),
//!
//! (with [`DemoOptions::visual`], instead of the synthetic perception, `crossvs-sim frames`
//! rendering the camera's images from that pose and `crossvs-perception run` detecting the
//! keypoints on them, the desired keypoints detected on the source car's rendered desired
//! view; `figure10.png` shows the desired, start and final views),
//!
//! or, with [`DemoOptions::bebop_emulator`], `crossvs-bebop-emu` (the emulated Bebop 2,
//! started first, publishing its true pose) and `crossvs-servo run` with the Bebop link flying it
//! over ARSDK3/UDP, the perception following the emulator;
//!
//! watches their Telemetry and the ground truth over iceoryx2 until the servo converges
//! (when the scenario asks to stop there), the scenario's duration ends, a process fails or
//! Ctrl-C, stops every process it started (SIGTERM, then SIGKILL after a grace period), and
//! writes `result.json` (the fields of `crossvs-sim run`, judged against the simulator's
//! ground truth), `timeseries.csv`, the plots, and the flight log `flight.mcap` (or
//! `flight-N.mcap` when an earlier flight's log is in the folder: a log is never overwritten).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crossvs_experiment::output::{write_run, WrittenRun};
use crossvs_experiment::result::{summarize, RunCounts, RunResult};
use crossvs_experiment::run::{RunOutput, RunTick};
use crossvs_experiment::truth::{ground_truth, map_error, pose_errors, GroundTruth};
use crossvs_render::frames::{frame_look, FrameOptions, FrameScene};
use crossvs_render::output::{RgbImage, Visibility};
use crossvs_render::{Renderer, Scene};
use crossvs_world::scenario::{Scenario, ScenarioFile};
use firmware_core::geometry::Pose;
use firmware_core::servo::ServoState;
use shm_schemas::{GroundTruthPose, Telemetry};

use crossvs_config::desired::DesiredKeypoints;
use crossvs_servo::config::{ConfigFile, DesiredToml, LinkKind, LinkToml};
use crossvs_servo::flightlog::{pose_from_array, read_log, LogContents, TickRecord};
use crossvs_servo::ipc::{create_node, subscriber};
use crossvs_servo::rate::RealtimeOptions;
use crossvs_servo::signals;
use crossvs_servo_host::tick_on_record;

/// Why the demo failed.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// The scenario or the generated config is invalid (the error names the field).
    #[error(transparent)]
    Config(#[from] crossvs_config::ConfigError),
    /// A process could not be started or stopped.
    #[error("{what}: {source}")]
    Process {
        /// Which process.
        what: String,
        /// The error.
        source: std::io::Error,
    },
    /// A process exited with an error before the end.
    #[error("{what} exited early with {status}{detail}")]
    ChildFailed {
        /// Which process.
        what: String,
        /// Its exit status.
        status: std::process::ExitStatus,
        /// The last line it wrote and where its log is (empty when unknown).
        detail: String,
    },
    /// iceoryx2.
    #[error(transparent)]
    Ipc(#[from] crossvs_servo::ipc::IpcError),
    /// The flight log.
    #[error(transparent)]
    Log(#[from] crossvs_servo::flightlog::LogError),
    /// Ground truth or writing the outputs.
    #[error(transparent)]
    Experiment(#[from] crossvs_experiment::error::ExperimentError),
    /// File I/O.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// Interrupted by SIGINT/SIGTERM; every process was stopped.
    #[error("interrupted; every process was stopped")]
    Interrupted,
    /// The core refused the logged config.
    #[error("the flight log's config: {0}")]
    Servo(String),
    /// The desired keypoints give no desired view (PnP on the source model refused them).
    #[error("the desired view: {0}")]
    DesiredView(String),
    /// The shared-memory ports of a lock-step run could not be set up.
    #[error("iceoryx2: {0}")]
    Ports(String),
    /// The servo produced no tick.
    #[error("the flight log has no tick")]
    EmptyLog,
    /// The emulator did not say which TCP port it listens on.
    #[error("crossvs-bebop-emu printed no `tcp=<port>` within {0:?} (see emulator.log)")]
    EmulatorNotReady(Duration),
    /// The keypoint model of a visual run is missing.
    #[error(
        "the keypoint model {0} does not exist: the shipped model is \
         perception_proc/models/car_keypoints.onnx in the repository (`git pull`, or \
         `git lfs pull` where it is a pointer), or pass another with --model"
    )]
    ModelMissing(PathBuf),
    /// The perception binary of a visual run is missing.
    #[error(
        "{0} does not exist: build it beside crossvs-sim with \
         `cargo build --release -p perception_proc` (or pass --perception-bin)"
    )]
    PerceptionMissing(PathBuf),
    /// A binary the demo starts is missing.
    #[error("{path} does not exist: the demo starts it; build it with `{build}`")]
    BinaryMissing {
        /// Where it was looked for.
        path: PathBuf,
        /// The command that builds it.
        build: &'static str,
    },
    /// A binary the demo starts lacks what the demo needs of it (built without a feature).
    #[error("{path} {what} (built without a feature): build it with `{build}`")]
    BinaryLacks {
        /// The binary.
        path: PathBuf,
        /// What it lacks.
        what: String,
        /// The command that builds it with what is missing.
        build: &'static str,
    },
    /// Rendering the desired view or the Figure 10 picture.
    #[error("rendering {what}: {detail}")]
    Render {
        /// Which image.
        what: String,
        /// The renderer's error.
        detail: String,
    },
}

/// The visual loop: rendered frames and the keypoint network instead of projected
/// keypoints.
#[derive(Clone, Debug)]
pub struct VisualOptions {
    /// The `crossvs-perception` binary.
    pub perception_bin: PathBuf,
    /// The keypoint model (ONNX).
    pub model: PathBuf,
}

/// Options of a demo run.
#[derive(Clone, Debug)]
pub struct DemoOptions {
    /// The sim scenario.
    pub scenario: PathBuf,
    /// Output folder.
    pub out: PathBuf,
    /// iceoryx2 service prefix (unique per run so runs do not cross-talk).
    pub prefix: String,
    /// The `crossvs-servo` binary.
    pub servo_bin: PathBuf,
    /// The `crossvs-sim` binary.
    pub sim_bin: PathBuf,
    /// Servo loop rate; default the scenario's tick rate.
    pub rate_hz: Option<f64>,
    /// Stop after this long at most; default the scenario's duration.
    pub duration_s: Option<f64>,
    /// Draw the PNG plots.
    pub plots: bool,
    /// Kill the perception process at this time after the start and restart it
    /// `restart_after_s` later (fault injection).
    pub kill_perception_at_s: Option<f64>,
    /// See `kill_perception_at_s`.
    pub restart_after_s: f64,
    /// Extra arguments for `crossvs-sim keypoints`.
    pub perception_args: Vec<String>,
    /// Real-time settings of the servo.
    pub realtime: RealtimeOptions,
    /// Run the simulated vehicle as its own process (`crossvs-sim vehicle`) and the
    /// servo with `link.kind = "sim_process"`.
    pub vehicle_process: bool,
    /// Fly this `crossvs-bebop-emu` binary (built with its `iceoryx2` feature) through the
    /// Bebop link instead of the simulated vehicle (overrides `vehicle_process`). The link's
    /// settings are those of `config/demo_bebop_emu.toml`, pointed at the emulator, hovering
    /// at the end so that the final pose is the one the servo reached.
    pub bebop_emulator: Option<PathBuf>,
    /// With `bebop_emulator`: the link sends a PCMD as soon as a new set-point arrives
    /// (`[link.bebop.arsdk] pcmd_on_new_setpoint`), not only every 25 ms.
    pub pcmd_on_new_setpoint: bool,
    /// Servo from pixels: `crossvs-sim frames` renders the camera's images, `crossvs-perception
    /// run` turns them into keypoints, and the desired keypoints come from the source car's
    /// rendered desired view through `crossvs-perception desired`.
    pub visual: Option<VisualOptions>,
    /// Print a live status line to stderr (time, servo state, keypoints, the servo's own
    /// error estimate) while the run flies.
    pub progress: bool,
}

impl DemoOptions {
    /// A demo of `scenario` into `out` on iceoryx2 services under `prefix`, with the given
    /// binaries: the simulated vehicle in the servo's process, projected keypoints, the
    /// scenario's rate and duration, no plots, no faults, no status line.
    pub fn new(
        scenario: PathBuf,
        out: PathBuf,
        prefix: String,
        servo_bin: PathBuf,
        sim_bin: PathBuf,
    ) -> Self {
        Self {
            scenario,
            out,
            prefix,
            servo_bin,
            sim_bin,
            rate_hz: None,
            duration_s: None,
            plots: false,
            kill_perception_at_s: None,
            restart_after_s: 2.0,
            perception_args: Vec::new(),
            realtime: RealtimeOptions::default(),
            vehicle_process: false,
            bebop_emulator: None,
            pcmd_on_new_setpoint: false,
            visual: None,
            progress: false,
        }
    }
}

/// The shipped keypoint model, in the repository.
pub const MODEL: &str = "perception_proc/models/car_keypoints.onnx";

/// The visual demo's scenario, in the repository.
pub const VISUAL_SCENARIO: &str = "targets/processes/sim/scenarios/demo_visual.toml";

/// Where a file of the repository is (e.g. [`MODEL`]): `relative` under the working folder,
/// else under the repository that holds the binaries' folder `bin_dir` (`target/<profile>`),
/// else the first (named in the error when it is missing).
pub fn in_repository(relative: &str, bin_dir: &Path) -> PathBuf {
    let here = PathBuf::from(relative);
    if here.exists() {
        return here;
    }
    bin_dir
        .ancestors()
        .skip(1)
        .take(3)
        .map(|d| d.join(relative))
        .find(|p| p.exists())
        .unwrap_or(here)
}

/// What the demo produced.
#[derive(Clone, Debug)]
pub struct DemoOutcome {
    /// The result (also in `result.json`).
    pub result: RunResult,
    /// The files written.
    pub written: WrittenRun,
    /// The flight log.
    pub flight_log: PathBuf,
    /// The generated servo config.
    pub servo_config: PathBuf,
    /// The last ground-truth pose received over iceoryx2.
    pub final_ground_truth: Option<GroundTruthPose>,
    /// With [`DemoOptions::visual`]: `figure10.png`, the desired view of the source, the
    /// start view and the final view of the target side by side.
    pub figure10: Option<PathBuf>,
}

pub use crossvs_experiment::servo_config::config_from_scenario;

/// A started child process, stopped (SIGTERM, then SIGKILL) when dropped.
pub struct ManagedChild {
    name: String,
    child: Option<Child>,
    log_file: PathBuf,
}

impl ManagedChild {
    /// Starts `command` (stdout and stderr go to `log_file`).
    pub fn spawn(name: &str, mut command: Command, log_file: &Path) -> Result<Self, DemoError> {
        let io = |source| DemoError::Process {
            what: format!("starting {name}"),
            source,
        };
        let out = std::fs::File::create(log_file).map_err(io)?;
        let err = out.try_clone().map_err(io)?;
        // If the launcher dies without cleaning up (SIGKILL), the child gets SIGTERM.
        // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
        unsafe {
            std::os::unix::process::CommandExt::pre_exec(&mut command, || {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                Ok(())
            });
        }
        let child = command
            .stdin(Stdio::null())
            .stdout(Stdio::from(out))
            .stderr(Stdio::from(err))
            .spawn()
            .map_err(io)?;
        Ok(Self {
            name: name.to_string(),
            child: Some(child),
            log_file: log_file.to_path_buf(),
        })
    }

    /// The process id.
    pub fn id(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    /// The error for this process having exited with `status`: its last line of output
    /// (what it said went wrong) and its log file.
    pub fn failure(&self, what: &str, status: std::process::ExitStatus) -> DemoError {
        let last = std::fs::read_to_string(&self.log_file)
            .ok()
            .and_then(|t| {
                t.lines()
                    .rev()
                    .find(|l| !l.trim().is_empty())
                    .map(str::to_string)
            })
            .unwrap_or_default();
        let detail = if last.is_empty() {
            format!(" (log: {})", self.log_file.display())
        } else {
            format!(": {} (log: {})", last.trim(), self.log_file.display())
        };
        DemoError::ChildFailed {
            what: what.to_string(),
            status,
            detail,
        }
    }

    /// `Some(status)` when the process has exited.
    pub fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child
            .as_mut()
            .and_then(|c| c.try_wait().ok().flatten())
    }

    /// Kills the process at once (SIGKILL, fault injection) and reaps it.
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// SIGTERM, wait up to `grace`, then SIGKILL; returns the exit status.
    pub fn stop(&mut self, grace: Duration) -> Option<std::process::ExitStatus> {
        let mut c = self.child.take()?;
        if let Ok(Some(status)) = c.try_wait() {
            return Some(status);
        }
        // SAFETY: sending a signal to our own child by its pid.
        unsafe {
            libc::kill(c.id() as libc::pid_t, libc::SIGTERM);
        }
        let t0 = Instant::now();
        while t0.elapsed() < grace {
            if let Ok(Some(status)) = c.try_wait() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        eprintln!("{}: did not stop within {grace:?}, killing it", self.name);
        let _ = c.kill();
        c.wait().ok()
    }
}

impl Drop for ManagedChild {
    fn drop(&mut self) {
        self.stop(Duration::from_secs(3));
    }
}

fn body_pose(position: &[f64; 3], q: &[f64; 4]) -> Pose {
    pose_from_array(&[
        position[0],
        position[1],
        position[2],
        q[0],
        q[1],
        q[2],
        q[3],
    ])
}

/// Judges a flight log against the ground truth: the sim's time series and result. Each
/// logged record is a row as it is; the core is rerun on the logged inputs (it is
/// deterministic) only for what the record does not carry: the reconstruction's map (its
/// error against the true keypoints) and its keyframe count.
///
/// The true camera of each tick is the logged odometry (exact for the simulated vehicles)
/// or, given `truth_track` (the emulator's published poses, sorted by time), the sample
/// nearest to the tick: a real drone's odometry is in its own take-off frame and drifts.
pub fn judge(
    scenario: &Scenario,
    log: &LogContents,
    final_ground_truth: Option<&GroundTruthPose>,
    truth_track: Option<&[GroundTruthPose]>,
) -> Result<(RunOutput, GroundTruth), DemoError> {
    let records: &[TickRecord] = &log.records;
    let truth = ground_truth(
        &scenario.source,
        &scenario.source_from_desired_camera,
        &scenario.target,
    )?;
    let mut servo =
        crossvs_servo::replay::servo_for_log(log).map_err(|e| DemoError::Servo(e.to_string()))?;
    let mount = scenario.vehicle.body_from_camera();
    let first = records.first().ok_or(DemoError::EmptyLog)?;
    let t0 = first.now_ns;
    let sim: Vec<RunTick> = records
        .iter()
        .map(|r| {
            tick_on_record(&mut servo, r);
            let body = match truth_track.and_then(|t| nearest_truth(t, r.now_ns)) {
                Some(g) => body_pose(&g.position_m, &g.orientation_wxyz),
                None => body_pose(&r.vehicle.position_m, &r.vehicle.orientation_wxyz),
            };
            let camera = body * mount;
            RunTick {
                record: *r,
                time_s: (r.now_ns - t0) as f64 * 1e-9,
                world_from_camera: camera,
                errors: pose_errors(&camera, &truth, &mount, &scenario.camera),
                map_error_m: map_error(
                    &servo.reconstruction().points(),
                    &truth.target_keypoints_world,
                ),
                keyframes: servo.reconstruction().keyframe_count(),
            }
        })
        .collect();
    let last_record = records.last().ok_or(DemoError::EmptyLog)?;
    let last = sim.last().ok_or(DemoError::EmptyLog)?;
    // The final pose from the ground truth the simulated vehicle published (after the
    // final hold), else the last logged odometry (the same in simulation).
    let final_camera = final_ground_truth
        .map(|g| body_pose(&g.position_m, &g.orientation_wxyz) * mount)
        .unwrap_or(last.world_from_camera);
    let result = summarize(
        scenario,
        &truth,
        &sim,
        &final_camera,
        &RunCounts {
            frames_published: last_record.frames_received,
        },
    );
    Ok((
        RunOutput {
            result,
            records: sim,
            truth: truth.clone(),
            target: scenario.target.clone(),
            final_map: servo.reconstruction().points(),
        },
        truth,
    ))
}

/// The Bebop link settings of the emulator demo, built into the binary.
const EMULATOR_CONFIG: &str = include_str!("../../servo/config/demo_bebop_emu.toml");

/// How long the emulator may take to print its ready line.
const EMULATOR_READY_TIMEOUT: Duration = Duration::from_secs(10);

/// `[link]` of [`EMULATOR_CONFIG`] pointed at an emulator on `127.0.0.1:tcp_port`,
/// climbing after take-off to the scenario's start altitude (`start_altitude_m` above the
/// ground, where the scenario's first view of the car is; none below 0.5 m), hovering on
/// exit, PCMDs also on new set-points when asked.
fn emulator_link(
    tcp_port: u16,
    pcmd_on_new_setpoint: bool,
    start_altitude_m: f64,
) -> Result<LinkToml, DemoError> {
    let mut link = ConfigFile::from_toml_str(EMULATOR_CONFIG, "the built-in emulator config")?.link;
    if let Some(b) = link.bebop.as_mut() {
        b.arsdk.drone = ([127, 0, 0, 1], tcp_port).into();
        b.arsdk.d2c_port = 0;
        b.arsdk.pcmd_on_new_setpoint = pcmd_on_new_setpoint;
        b.on_exit = crossvs_servo::config::ExitAction::Hover;
        b.climb_to_m = (start_altitude_m >= 0.5).then_some(start_altitude_m);
    }
    Ok(link)
}

/// The command line of `crossvs-bebop-emu` for a scenario: on free ports on 127.0.0.1,
/// on the ground below the scenario vehicle's start with its heading, on iceoryx2,
/// publishing its true pose on `ground_truth_service`. Callers add their logs.
pub fn emulator_command(binary: &Path, scenario: &Scenario, ground_truth_service: &str) -> Command {
    let start = scenario.vehicle.state(0);
    let body = body_pose(&start.position_m, &start.orientation_wxyz);
    let yaw_deg = firmware_core::geometry::yaw_of_x_axis(&body.rotation).to_degrees();
    let mut c = Command::new(binary);
    c.args([
        "--bind",
        "127.0.0.1",
        "--tcp-port",
        "0",
        "--c2d-port",
        "0",
        "--start",
    ])
    .arg(start.position_m[0].to_string())
    .arg(start.position_m[1].to_string())
    .arg("0")
    .arg("--start-yaw-deg")
    .arg(yaw_deg.to_string())
    .arg("--iceoryx2")
    .arg("--ground-truth-service")
    .arg(ground_truth_service);
    c
}

/// Starts the emulator where the scenario's vehicle starts (on the ground below it, same
/// heading), publishing its true pose on the run's ground-truth service; returns it with
/// its TCP handshake port (read from its ready line, `tcp=<port>`, in its log).
fn start_emulator(
    binary: &Path,
    scenario: &Scenario,
    ground_truth_service: &str,
    out: &Path,
) -> Result<(ManagedChild, u16), DemoError> {
    let mut c = emulator_command(binary, scenario, ground_truth_service);
    c.arg("--pose-log").arg(out.join("emulator_pose.csv"));
    let log = out.join("emulator.log");
    let mut child = ManagedChild::spawn("crossvs-bebop-emu", c, &log)?;
    let t0 = Instant::now();
    while t0.elapsed() < EMULATOR_READY_TIMEOUT {
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        let port = text
            .split_whitespace()
            .find_map(|w| w.strip_prefix("tcp="))
            .and_then(|p| p.parse().ok());
        if let Some(port) = port {
            return Ok((child, port));
        }
        if let Some(status) = child.exited() {
            return Err(child.failure("crossvs-bebop-emu", status));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Err(DemoError::EmulatorNotReady(EMULATOR_READY_TIMEOUT))
}

/// The ground-truth sample of `track` (sorted by time) nearest to `time_ns`.
fn nearest_truth(track: &[GroundTruthPose], time_ns: u64) -> Option<&GroundTruthPose> {
    let i = track.partition_point(|g| g.time_ns < time_ns);
    let after = track.get(i);
    let before = i.checked_sub(1).and_then(|j| track.get(j));
    match (before, after) {
        (Some(b), Some(a)) => Some(if time_ns - b.time_ns <= a.time_ns - time_ns {
            b
        } else {
            a
        }),
        (b, a) => b.or(a),
    }
}

/// The perception process: its name and its command (`crossvs-sim keypoints`, or with
/// [`DemoOptions::visual`] `crossvs-perception run` on the rendered frames).
fn perception_command(o: &DemoOptions, scenario_path: &Path) -> (&'static str, Command) {
    if let Some(v) = &o.visual {
        return (
            "crossvs-perception run",
            visual_perception_command(v, &o.prefix, &o.out),
        );
    }
    let mut c = Command::new(&o.sim_bin);
    c.arg("keypoints")
        .arg("--scenario")
        .arg(scenario_path)
        .arg("--prefix")
        .arg(&o.prefix)
        .arg("--node-name")
        .arg(format!("crossvs-sim-keypoints-{}", std::process::id()))
        .args(&o.perception_args);
    ("crossvs-sim keypoints", c)
}

/// `crossvs-perception run` on the frames of `<prefix>/frames`, publishing on
/// `<prefix>/keypoints`, and recording in `out` what the drone saw: the frames and
/// keypoints in Foxglove's schemas beside the flight log, and a video with the keypoints
/// drawn (a restarted perception takes the next free names).
pub(crate) fn visual_perception_command(v: &VisualOptions, prefix: &str, out: &Path) -> Command {
    let mut c = Command::new(&v.perception_bin);
    c.arg("run")
        .arg("--model")
        .arg(&v.model)
        .arg("--source")
        .arg(format!("iceoryx2:{prefix}/frames"))
        .arg("--service")
        .arg(format!("{prefix}/keypoints"))
        .arg("--no-spin")
        .arg("--log-frames")
        .arg(free_path(&out.join("frames.mcap")))
        .arg("--video-out")
        .arg(free_path(&out.join("visual.avi")));
    c
}

/// `path`, or the first free `NAME-2.EXT`, `NAME-3.EXT`, ... (`path` itself when none is
/// left: the process that writes it then refuses it and says so).
fn free_path(path: &Path) -> PathBuf {
    crossvs_log::file::free_name(path).unwrap_or_else(|_| path.to_path_buf())
}

/// `crossvs-sim frames`: the scenario's target car rendered from the true pose.
fn frames_command(o: &DemoOptions, scenario_path: &Path) -> Command {
    let mut c = Command::new(&o.sim_bin);
    c.arg("frames")
        .arg("--scenario")
        .arg(scenario_path)
        .arg("--prefix")
        .arg(&o.prefix)
        .arg("--node-name")
        .arg(format!("crossvs-sim-frames-{}", std::process::id()));
    c
}

fn render_error(what: &str) -> impl Fn(crossvs_render::RenderError) -> DemoError + '_ {
    move |e| DemoError::Render {
        what: what.to_string(),
        detail: e.to_string(),
    }
}

/// The look of the rendered frames without the clutter around the target (the desired
/// view is of the source car).
fn frame_options(scenario: &Scenario) -> FrameOptions {
    FrameOptions {
        seed: scenario.seed,
        ..FrameOptions::default()
    }
}

/// Renders the source car from the scenario's desired view with the frames' look.
fn render_desired_view(scenario: &Scenario) -> Result<RgbImage, DemoError> {
    let what = "the desired view";
    let options = FrameOptions {
        clutter: false,
        ..frame_options(scenario)
    };
    let look = frame_look(scenario, &options).map_err(render_error(what))?;
    let mut renderer = Renderer::new(scenario.camera.intrinsics, options.supersampling)
        .map_err(render_error(what))?;
    let scene = Scene {
        car: &scenario.source,
        world_from_camera: scenario.source_from_desired_camera,
        look: &look,
    };
    Ok(renderer.render(&scene).map_err(render_error(what))?.image)
}

/// The desired view of a visual run: `desired.png` rendered, `desired.json` detected on it
/// by `crossvs-perception desired` (log `desired.log`).
pub(crate) fn desired_keypoints(
    v: &VisualOptions,
    scenario: &Scenario,
    out: &Path,
) -> Result<PathBuf, DemoError> {
    let png = out.join("desired.png");
    let json = out.join("desired.json");
    render_desired_view(scenario)?
        .write_png(&png)
        .map_err(|e| DemoError::Render {
            what: "the desired view".into(),
            detail: e.to_string(),
        })?;
    let mut c = Command::new(&v.perception_bin);
    c.arg("desired")
        .arg("--model")
        .arg(&v.model)
        .arg("--image")
        .arg(&png)
        .arg("--out")
        .arg(&json);
    let mut child = ManagedChild::spawn("crossvs-perception desired", c, &out.join("desired.log"))?;
    loop {
        if let Some(status) = child.exited() {
            if !status.success() {
                return Err(child.failure("crossvs-perception desired", status));
            }
            return Ok(json);
        }
        if signals::stop_requested() {
            return Err(DemoError::Interrupted);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A cross of `half` pixels with a dark outline.
fn mark(img: &mut RgbImage, x: f64, y: f64, colour: [u8; 3]) {
    let (x, y) = (x.round() as i64, y.round() as i64);
    for d in -5i64..=5 {
        for w in -1i64..=1 {
            img.put(x + d, y + w, colour);
            img.put(x + w, y + d, colour);
        }
    }
}

/// The paper's Figure 10: the desired view of the source (its detected keypoints in
/// yellow), the start view and the final view of the target (true keypoints green where
/// visible; the desired keypoints in yellow on the final view), side by side.
pub(crate) fn write_figure10(
    scenario: &Scenario,
    desired_json: &Path,
    final_world_from_body: Option<Pose>,
    out: &Path,
) -> Result<PathBuf, DemoError> {
    let what = "figure10.png";
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| DemoError::Io { path, source }
    };
    let text = std::fs::read_to_string(desired_json).map_err(io(desired_json))?;
    let wanted: DesiredKeypoints = serde_json::from_str(&text).map_err(|e| DemoError::Render {
        what: what.into(),
        detail: format!("{}: {e}", desired_json.display()),
    })?;
    let yellow = [255, 220, 0];
    let mut left = render_desired_view(scenario)?;
    for k in wanted.keypoints.iter().filter(|k| k.detected) {
        mark(&mut left, k.u_px, k.v_px, yellow);
    }
    let mut scene =
        FrameScene::new(scenario, frame_options(scenario)).map_err(|e| DemoError::Render {
            what: what.into(),
            detail: e.to_string(),
        })?;
    let initial = scenario.vehicle.state(0);
    let start_pose = body_pose(&initial.position_m, &initial.orientation_wxyz);
    let final_pose = final_world_from_body.unwrap_or(start_pose);
    let mut views = vec![left];
    for (i, pose) in [start_pose, final_pose].iter().enumerate() {
        let r = scene.render(pose, 0).map_err(render_error(what))?;
        let mut img = r.image;
        for k in &r.keypoints {
            if let (Some(p), Visibility::Visible) = (k.pixel, k.visibility) {
                mark(&mut img, p.x, p.y, [0, 230, 0]);
            }
        }
        if i == 1 {
            for k in wanted.keypoints.iter().filter(|k| k.detected) {
                mark(&mut img, k.u_px, k.v_px, yellow);
            }
        }
        views.push(img);
    }
    let gap = 8u32;
    let (w, h) = (views[0].width, views[0].height);
    let width = 3 * w + 2 * gap;
    let mut fig = RgbImage {
        width,
        height: h,
        data: vec![255; (width * h * 3) as usize],
    };
    for (i, v) in views.iter().enumerate() {
        let x0 = i as u32 * (w + gap);
        for y in 0..h.min(v.height) {
            let src = (y * v.width * 3) as usize;
            let dst = ((y * width + x0) * 3) as usize;
            let n = (w.min(v.width) * 3) as usize;
            fig.data[dst..dst + n].copy_from_slice(&v.data[src..src + n]);
        }
    }
    let path = out.join("figure10.png");
    fig.write_png(&path).map_err(|e| DemoError::Render {
        what: what.into(),
        detail: e.to_string(),
    })?;
    Ok(path)
}

/// The demo's live status: rewritten in place on a terminal, a line every few seconds in a
/// log file.
#[derive(Default)]
struct StatusLine {
    shown_at_s: Option<f64>,
    on_terminal: Option<bool>,
}

impl StatusLine {
    fn show(&mut self, elapsed_s: f64, duration_s: f64, t: Option<&Telemetry>) {
        use std::io::{IsTerminal as _, Write as _};
        let terminal = *self
            .on_terminal
            .get_or_insert_with(|| std::io::stderr().is_terminal());
        let every = if terminal { 0.5 } else { 5.0 };
        if self.shown_at_s.is_some_and(|s| elapsed_s - s < every) {
            return;
        }
        self.shown_at_s = Some(elapsed_s);
        let what = match t {
            None => "waiting for the servo's telemetry".to_string(),
            Some(t) => {
                let mut s = format!(
                    "{}, {} keypoints",
                    crossvs_servo::flightlog::state_name(t.state),
                    t.keypoints_used
                );
                if t.hold_reason != 0 {
                    s += &format!(
                        ", holding: {}",
                        crossvs_servo::flightlog::hold_reason_name(t.hold_reason)
                    );
                }
                if t.position_error_m.is_finite() {
                    s += &format!(
                        ", servo's error {:.2} m {:.1} deg yaw",
                        t.position_error_m,
                        t.yaw_error_rad.to_degrees()
                    );
                }
                if t.frames_rejected > 0 {
                    s += &format!(", {} frames rejected", t.frames_rejected);
                }
                s
            }
        };
        let line = format!(
            "[{elapsed_s:5.1} s of at most {duration_s:.0} s, {:.0} s left] {what}",
            (duration_s - elapsed_s).max(0.0)
        );
        let mut err = std::io::stderr().lock();
        let _ = if terminal {
            write!(err, "\r{line:<110}")
        } else {
            writeln!(err, "{line}")
        };
        let _ = err.flush();
    }

    fn finish(&self) {
        if self.on_terminal == Some(true) {
            eprintln!();
        }
    }
}

/// Checks, before anything starts, that every binary the demo will start is there. The
/// simulator's own subcommands (`servo`, `vehicle`, `keypoints`, `frames`) are in
/// `sim_bin`, built with the same features as the demo itself.
fn check_binaries(o: &DemoOptions) -> Result<(), DemoError> {
    let need = |path: &Path, build: &'static str| {
        if path.is_file() {
            Ok(())
        } else {
            Err(DemoError::BinaryMissing {
                path: path.to_path_buf(),
                build,
            })
        }
    };
    const SIM: &str = "cargo build --release -p crossvs-sim";
    const EMU: &str = "cargo build --release -p crossvs-bebop --features iceoryx2";
    need(&o.sim_bin, SIM)?;
    if o.vehicle_process || o.bebop_emulator.is_some() {
        need(&o.servo_bin, "cargo build --release -p crossvs-servo")?;
    }
    if let Some(emulator) = &o.bebop_emulator {
        need(emulator, EMU)?;
        if help_lacks_feature(emulator, &["--help"])? {
            return Err(DemoError::BinaryLacks {
                path: emulator.clone(),
                what: "cannot publish its true pose on iceoryx2".into(),
                build: EMU,
            });
        }
    }
    Ok(())
}

/// Whether `binary args` (a `--help`) says this build lacks a feature.
fn help_lacks_feature(binary: &Path, args: &[&str]) -> Result<bool, DemoError> {
    let out = Command::new(binary)
        .args(args)
        .stdin(Stdio::null())
        .output()
        .map_err(|source| DemoError::Process {
            what: format!("{} {}", binary.display(), args.join(" ")),
            source,
        })?;
    let text = String::from_utf8_lossy(&out.stdout);
    Ok(text.contains("lacks feature"))
}

/// Runs the demo.
pub fn run_demo(o: &DemoOptions) -> Result<DemoOutcome, DemoError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| DemoError::Io { path, source }
    };
    std::fs::create_dir_all(&o.out).map_err(io(&o.out))?;
    check_binaries(o)?;
    let file = ScenarioFile::load(&o.scenario)?;
    let scenario_dir = o.scenario.parent().unwrap_or(Path::new("."));
    let scenario = file.resolve(scenario_dir)?;
    let mut config = config_from_scenario(&file, &scenario, scenario_dir, &o.prefix, o.rate_hz);
    config.realtime = o.realtime;
    let names = crossvs_servo::config::ServiceNames::with_prefix(&o.prefix);
    // The emulator first: its port goes into the servo's config.
    let mut emulator = match &o.bebop_emulator {
        Some(binary) => {
            let (child, port) = start_emulator(binary, &scenario, &names.ground_truth, &o.out)?;
            let start_altitude_m = scenario.vehicle.state(0).position_m[2];
            config.link = emulator_link(port, o.pcmd_on_new_setpoint, start_altitude_m)?;
            // A Bebop's odometry is dead-reckoned from 5 Hz navdata: the map's keyframes
            // take their poses from PnP and bundle adjustment instead (measured on this
            // demo: 7-12 cm final error on odometry keyframes, 1-2 cm on PnP keyframes).
            config.servo.keyframes_on_odometry = Some(false);
            Some(child)
        }
        None => None,
    };
    if o.vehicle_process && emulator.is_none() {
        config.link.kind = crossvs_servo::config::LinkKind::SimProcess;
    }
    // Servoing from pixels: the desired keypoints are detected on the source car's
    // rendered desired view.
    let desired_json = match &o.visual {
        Some(v) => {
            if !v.model.is_file() {
                return Err(DemoError::ModelMissing(v.model.clone()));
            }
            if !v.perception_bin.is_file() {
                return Err(DemoError::PerceptionMissing(v.perception_bin.clone()));
            }
            let json = desired_keypoints(v, &scenario, &o.out)?;
            config.desired = DesiredToml {
                keypoints: Some("desired.json".into()),
                view: None,
            };
            Some(json)
        }
        None => None,
    };
    // The config must be valid before any process starts.
    config.resolve(&o.out)?;
    let servo_config = o.out.join("servo.toml");
    std::fs::write(&servo_config, config.to_toml()?).map_err(io(&servo_config))?;
    let scenario_copy = o.out.join("scenario.toml");
    std::fs::copy(&o.scenario, &scenario_copy).map_err(io(&scenario_copy))?;
    // An earlier flight's log in the folder is kept: this one takes a free name beside it.
    let flight_log = crossvs_servo::flightlog::free_name(&o.out.join("flight.mcap"))?;
    if flight_log.file_name() != Some("flight.mcap".as_ref()) {
        eprintln!(
            "{} exists: this flight's log is {}",
            o.out.join("flight.mcap").display(),
            flight_log.display()
        );
    }
    let duration = o.duration_s.unwrap_or(file.duration_s);

    let node = create_node(&format!("crossvs-demo-{}", std::process::id()))?;
    let telemetry = subscriber::<Telemetry>(&node, &names.telemetry)?;
    let gt = subscriber::<GroundTruthPose>(&node, &names.ground_truth)?;

    // The simulated vehicle inside the servo's process is the simulator's to host; a
    // vehicle process or the emulator is flown by the flight binary itself.
    let (servo_name, mut servo_cmd) = if config.link.kind == LinkKind::Sim {
        let mut c = Command::new(&o.sim_bin);
        c.arg("servo");
        ("crossvs-sim servo", c)
    } else {
        let mut c = Command::new(&o.servo_bin);
        c.arg("run");
        ("crossvs-servo run", c)
    };
    servo_cmd
        .arg("--config")
        .arg(&servo_config)
        .arg("--log")
        .arg(&flight_log)
        .arg("--node-name")
        .arg(format!("crossvs-servo-{}", std::process::id()));
    // The vehicle first (the servo holds on a missing vehicle state until it is up).
    let mut vehicle = if o.vehicle_process && emulator.is_none() {
        let mut c = Command::new(&o.sim_bin);
        c.arg("vehicle")
            .arg("--config")
            .arg(&servo_config)
            .arg("--node-name")
            .arg(format!("crossvs-sim-vehicle-{}", std::process::id()));
        Some(ManagedChild::spawn(
            "crossvs-sim vehicle",
            c,
            &o.out.join("vehicle.log"),
        )?)
    } else {
        None
    };
    let mut servo = ManagedChild::spawn(servo_name, servo_cmd, &o.out.join("servo.log"))?;
    // Scenario paths in the copy are relative to the original folder: use the original.
    let mut frames = match &o.visual {
        Some(_) => Some(ManagedChild::spawn(
            "crossvs-sim frames",
            frames_command(o, &o.scenario),
            &o.out.join("frames.log"),
        )?),
        None => None,
    };
    let (perception_name, command) = perception_command(o, &o.scenario);
    let mut perception =
        ManagedChild::spawn(perception_name, command, &o.out.join("perception.log"))?;

    let start = Instant::now();
    let mut killed_at: Option<Instant> = None;
    let mut restarted = false;
    let mut last_gt: Option<GroundTruthPose> = None;
    let mut track: Vec<GroundTruthPose> = Vec::new();
    // When the servo first reported Converged (a scenario that stops on it settles for
    // `settle_after_converged_s` first, as the in-process run does).
    let mut converged_at: Option<Instant> = None;
    let mut last_telemetry: Option<Telemetry> = None;
    let mut status = StatusLine::default();
    let mut failure: Option<DemoError> = None;
    let mut perception_logs = 1;
    loop {
        if signals::stop_requested() {
            failure = Some(DemoError::Interrupted);
            break;
        }
        while let Ok(Some(s)) = telemetry.receive() {
            if s.payload().state == ServoState::Converged as u32 && converged_at.is_none() {
                converged_at = Some(Instant::now());
            }
            last_telemetry = Some(*s.payload());
        }
        if o.progress {
            status.show(
                start.elapsed().as_secs_f64(),
                duration,
                last_telemetry.as_ref(),
            );
        }
        while let Ok(Some(s)) = gt.receive() {
            last_gt = Some(*s.payload());
            if emulator.is_some() {
                track.push(*s.payload());
            }
        }
        if file.stop_on_converged
            && converged_at
                .is_some_and(|t| t.elapsed().as_secs_f64() >= file.settle_after_converged_s)
        {
            break;
        }
        if start.elapsed().as_secs_f64() >= duration {
            break;
        }
        if let Some(status) = vehicle.as_mut().and_then(ManagedChild::exited) {
            failure = Some(vehicle.as_ref().map_or_else(
                || DemoError::ChildFailed {
                    what: "crossvs-sim vehicle".into(),
                    status,
                    detail: String::new(),
                },
                |c| c.failure("crossvs-sim vehicle", status),
            ));
            break;
        }
        if let Some(status) = servo.exited() {
            failure = Some(servo.failure(servo_name, status));
            break;
        }
        if let Some(status) = emulator.as_mut().and_then(ManagedChild::exited) {
            failure = Some(emulator.as_ref().map_or_else(
                || DemoError::ChildFailed {
                    what: "crossvs-bebop-emu".into(),
                    status,
                    detail: String::new(),
                },
                |c| c.failure("crossvs-bebop-emu", status),
            ));
            break;
        }
        if let Some(status) = frames.as_mut().and_then(ManagedChild::exited) {
            failure = Some(frames.as_ref().map_or_else(
                || DemoError::ChildFailed {
                    what: "crossvs-sim frames".into(),
                    status,
                    detail: String::new(),
                },
                |c| c.failure("crossvs-sim frames", status),
            ));
            break;
        }
        if let Some(t) = o.kill_perception_at_s {
            if killed_at.is_none() && start.elapsed().as_secs_f64() >= t {
                perception.kill();
                killed_at = Some(Instant::now());
            }
        }
        match killed_at {
            Some(k) if !restarted => {
                if k.elapsed().as_secs_f64() >= o.restart_after_s {
                    perception_logs += 1;
                    let (_, command) = perception_command(o, &o.scenario);
                    perception = ManagedChild::spawn(
                        perception_name,
                        command,
                        &o.out.join(format!("perception.{perception_logs}.log")),
                    )?;
                    restarted = true;
                }
            }
            _ => {
                if let Some(status) = perception.exited() {
                    failure = Some(perception.failure(perception_name, status));
                    break;
                }
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    if o.progress {
        status.finish();
    }
    // Perception first (no new frames), then the servo: it holds, flushes its log, exits.
    if let Some(f) = frames.as_mut() {
        f.stop(Duration::from_secs(3));
    }
    perception.stop(Duration::from_secs(3));
    let servo_status = servo.stop(Duration::from_secs(10));
    // The vehicle last: it applies the servo's final hold and publishes its final pose.
    std::thread::sleep(Duration::from_millis(50));
    let vehicle_status = vehicle
        .as_mut()
        .and_then(|v| v.stop(Duration::from_secs(3)));
    std::thread::sleep(Duration::from_millis(20));
    while let Ok(Some(s)) = gt.receive() {
        last_gt = Some(*s.payload());
        if emulator.is_some() {
            track.push(*s.payload());
        }
    }
    // The emulator hovers where the servo left it; its status is not judged (it is killed
    // if it does not stop).
    if let Some(e) = emulator.as_mut() {
        e.stop(Duration::from_secs(3));
    }
    if let Some(f) = failure {
        return Err(f);
    }
    if let Some(status) = vehicle_status.filter(|s| !s.success()) {
        return Err(vehicle.as_ref().map_or_else(
            || DemoError::ChildFailed {
                what: "crossvs-sim vehicle (at shutdown)".into(),
                status,
                detail: String::new(),
            },
            |c| c.failure("crossvs-sim vehicle (at shutdown)", status),
        ));
    }
    if let Some(status) = servo_status.filter(|s| !s.success()) {
        return Err(servo.failure("crossvs-servo (at shutdown)", status));
    }
    let log = read_log(&flight_log)?;
    if !log.end.is_complete() {
        eprintln!("{}: {}", flight_log.display(), log.end);
    }
    track.sort_by_key(|g| g.time_ns);
    let truth_track = (!track.is_empty()).then_some(track.as_slice());
    let (output, _) = judge(&scenario, &log, last_gt.as_ref(), truth_track)?;
    let written = write_run(&o.out, &output, o.plots)?;
    // The run's result stands whatever the picture does (a camera flown into the ground
    // cannot be rendered); the reason is printed.
    let figure10 = desired_json.as_ref().and_then(|json| {
        let final_pose = last_gt
            .as_ref()
            .map(|g| body_pose(&g.position_m, &g.orientation_wxyz));
        write_figure10(&scenario, json, final_pose, &o.out)
            .map_err(|e| eprintln!("figure 10 skipped: {e}"))
            .ok()
    });
    Ok(DemoOutcome {
        result: output.result,
        written,
        flight_log,
        servo_config,
        final_ground_truth: last_gt,
        figure10,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth_at(time_ns: u64, x: f64) -> GroundTruthPose {
        GroundTruthPose {
            time_ns,
            position_m: [x, 0.0, 0.0],
            orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
            ..GroundTruthPose::default()
        }
    }

    #[test]
    fn a_child_that_fails_says_why_and_where_its_log_is() {
        let dir = std::env::temp_dir().join(format!("crossvs-demo-child-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let log = dir.join("child.log");
        let mut command = Command::new("sh");
        command.args([
            "-c",
            "echo starting; echo 'no such feature: ipc' >&2; exit 2",
        ]);
        let mut child = ManagedChild::spawn("probe", command, &log).unwrap();
        let status = loop {
            if let Some(s) = child.exited() {
                break s;
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        let text = child.failure("probe", status).to_string();
        assert!(text.starts_with("probe exited early with"), "{text}");
        assert!(text.contains("no such feature: ipc"), "{text}");
        assert!(text.contains(&log.display().to_string()), "{text}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn each_tick_is_judged_by_the_nearest_true_pose() {
        let track = [truth_at(100, 1.0), truth_at(200, 2.0), truth_at(300, 3.0)];
        let x = |t| nearest_truth(&track, t).map(|g| g.position_m[0]);
        assert_eq!(x(0), Some(1.0));
        assert_eq!(x(149), Some(1.0));
        assert_eq!(x(151), Some(2.0));
        assert_eq!(x(300), Some(3.0));
        assert_eq!(x(10_000), Some(3.0));
        assert_eq!(nearest_truth(&[], 5), None);
    }

    #[test]
    fn the_emulator_link_is_the_built_in_bebop_config_pointed_at_the_emulator() {
        let link = emulator_link(47_555, true, 2.0).unwrap();
        assert_eq!(link.kind, LinkKind::Bebop);
        let b = link.bebop.unwrap();
        // Up to where the scenario's first view is before the servo starts.
        assert_eq!(b.climb_to_m, Some(2.0));
        let low = emulator_link(47_555, true, 0.2).unwrap().bebop.unwrap();
        assert_eq!(low.climb_to_m, None);
        assert_eq!(b.arsdk.drone, ([127, 0, 0, 1], 47_555).into());
        assert_eq!(b.arsdk.d2c_port, 0);
        assert!(b.arsdk.pcmd_on_new_setpoint);
        // The final pose must be where the servo left the drone, not on the ground.
        assert_eq!(b.on_exit, crossvs_servo::config::ExitAction::Hover);
        assert!(b.take_off);
    }
}
