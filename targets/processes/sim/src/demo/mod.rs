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
//! over ARSDK3/UDP, the perception following the emulator; or, with
//! [`DemoOptions::mavlink_emulator`], `crossvs-mavlink-emu` (an emulated PX4 or ArduPilot on
//! the same flight model) and `crossvs-servo run` with the MAVLink link flying it over
//! MAVLink 2/UDP;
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
use crossvs_experiment::run::RunOutput;
use crossvs_experiment::tick::RunTick;
use crossvs_experiment::truth::{ground_truth, map_error, pose_errors, GroundTruth};
use crossvs_render::frames::{frame_look, FrameOptions, FrameScene};
use crossvs_render::output::{RgbImage, Visibility};
use crossvs_render::{Renderer, Scene};
use crossvs_world::scenario::{Scenario, ScenarioFile};
use firmware_core::geometry::Pose;
use firmware_core::servo::ServoState;
use shm_schemas::{GroundTruthPose, Telemetry};

use crossvs_config::desired::DesiredKeypoints;
use crossvs_config::realtime::RealtimeOptions;
use crossvs_config::servo_config::{ConfigFile, DesiredToml, LinkKind, LinkToml};
use crossvs_servo::flightlog::{read_log, LogContents};
use crossvs_servo::ipc::{create_node, subscriber};
use crossvs_servo::signals;
use crossvs_servo_host::tick_on_record;
use crossvs_tick_record::{pose_from_array, TickRecord};

mod children;
mod emulator;
mod judge;
mod mavlink_emulator;
mod status_line;
mod visual;

pub use children::ManagedChild;
pub use emulator::emulator_command;
use emulator::*;
pub use judge::judge;
use judge::*;
use mavlink_emulator::*;
pub use mavlink_emulator::{mavlink_emulator_command, EmulatedAutopilot, MavlinkEmulator};
use status_line::*;
use visual::*;
pub(crate) use visual::{desired_keypoints, visual_perception_command, write_figure10};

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
    /// Fly this `crossvs-mavlink-emu` (an emulated PX4 or ArduPilot, built with its
    /// `iceoryx2` feature) through the MAVLink link instead of the simulated vehicle
    /// (overrides `vehicle_process`; not with `bebop_emulator`). The link's settings are
    /// those of `config/demo_mavlink_emu.toml`, pointed at the emulator, hovering at the end.
    pub mavlink_emulator: Option<MavlinkEmulator>,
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
            mavlink_emulator: None,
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
    if o.vehicle_process || o.bebop_emulator.is_some() || o.mavlink_emulator.is_some() {
        need(&o.servo_bin, "cargo build --release -p crossvs-servo")?;
    }
    if let Some(m) = &o.mavlink_emulator {
        const MAVLINK_EMU: &str = "cargo build --release -p crossvs-mavlink --features iceoryx2";
        need(&m.binary, MAVLINK_EMU)?;
        if help_lacks_feature(&m.binary, &["--help"])? {
            return Err(DemoError::BinaryLacks {
                path: m.binary.clone(),
                what: "cannot publish its true pose on iceoryx2".into(),
                build: MAVLINK_EMU,
            });
        }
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
    let names = crossvs_config::servo_config::ServiceNames::with_prefix(&o.prefix);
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
            Some(("crossvs-bebop-emu", child))
        }
        None => match &o.mavlink_emulator {
            // An autopilot's odometry (50 Hz, from its estimator) is the servo's as the
            // simulated vehicle's is: keyframes on odometry, the default.
            Some(m) => {
                let (child, port) =
                    start_mavlink_emulator(m, &scenario, &names.ground_truth, &o.out)?;
                let start_altitude_m = scenario.vehicle.state(0).position_m[2];
                config.link = mavlink_emulator_link(port, m.autopilot, start_altitude_m)?;
                Some(("crossvs-mavlink-emu", child))
            }
            None => None,
        },
    };
    if o.vehicle_process && emulator.is_none() {
        config.link.kind = crossvs_config::servo_config::LinkKind::SimProcess;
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
        if let Some((name, e)) = emulator.as_mut() {
            if let Some(status) = e.exited() {
                failure = Some(e.failure(name, status));
                break;
            }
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
    if let Some((_, e)) = emulator.as_mut() {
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
        assert_eq!(b.on_exit, crossvs_config::servo_config::ExitAction::Hover);
        assert!(b.take_off);
    }
}
