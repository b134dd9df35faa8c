//! Shared helpers for the workspace-level tests in `tests/tests/`.
//!
//! Cross-crate binaries: `env!("CARGO_BIN_EXE_...")` only names binaries of this package,
//! so [`binaries`] runs `cargo build` once per test process for `crossvs-servo`,
//! `crossvs-sim` (the synthetic perception, the rendered camera and the hosted servo), `crossvs-bebop-emu` (with its `iceoryx2` feature, publishing its true pose) and
//! `crossvs-perception` in the same profile
//! and target directory as the tests, and returns their paths (`target/<profile>/...`,
//! found from this crate's `CARGO_MANIFEST_DIR`; `CARGO_TARGET_DIR` is honoured). Set
//! `CROSSVS_TESTS_NO_BUILD=1` to use binaries built beforehand.

pub mod vectors;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The workspace root.
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."))
}

/// The target directory of this build.
pub fn target_dir() -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .map(|p| {
            if p.is_absolute() {
                p
            } else {
                workspace_root().join(p)
            }
        })
        .unwrap_or_else(|| workspace_root().join("target"))
}

/// The profile folder the tests were built in (`debug` or `release`).
pub fn profile_dir() -> PathBuf {
    target_dir().join(if cfg!(debug_assertions) {
        "debug"
    } else {
        "release"
    })
}

/// Paths of the cross-crate binaries the tests start.
#[derive(Clone, Debug)]
pub struct Binaries {
    /// `crossvs-servo`.
    pub servo: PathBuf,
    /// `crossvs-sim`.
    pub sim: PathBuf,
    /// `crossvs-bebop-emu` with the `iceoryx2` feature.
    pub emulator: PathBuf,
    /// `crossvs-mavlink-emu` with the `iceoryx2` feature.
    pub mavlink_emulator: PathBuf,
    /// `crossvs-perception`.
    pub perception: PathBuf,
}

/// Builds (once per process) and locates `crossvs-servo`, `crossvs-sim`,
/// `crossvs-bebop-emu`, `crossvs-mavlink-emu` and `crossvs-perception`.
pub fn binaries() -> &'static Binaries {
    static BINS: OnceLock<Binaries> = OnceLock::new();
    BINS.get_or_init(|| {
        if std::env::var_os("CROSSVS_TESTS_NO_BUILD").is_none() {
            let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
            let mut c = Command::new(cargo);
            c.current_dir(workspace_root()).args([
                "build",
                "-p",
                "crossvs-servo",
                "-p",
                "crossvs-sim",
                "-p",
                "crossvs-bebop",
                "-p",
                "crossvs-mavlink",
                "-p",
                "perception_proc",
                "--features",
                "crossvs-bebop/iceoryx2,crossvs-mavlink/iceoryx2",
                "--bins",
            ]);
            if !cfg!(debug_assertions) {
                c.arg("--release");
            }
            let status = c
                .status()
                .expect("running cargo build for the test binaries");
            assert!(
                status.success(),
                "cargo build of crossvs-servo, crossvs-sim, crossvs-bebop, crossvs-mavlink and \
                 perception_proc failed"
            );
        }
        let dir = profile_dir();
        let b = Binaries {
            servo: dir.join("crossvs-servo"),
            sim: dir.join("crossvs-sim"),
            emulator: dir.join("crossvs-bebop-emu"),
            mavlink_emulator: dir.join("crossvs-mavlink-emu"),
            perception: dir.join("crossvs-perception"),
        };
        for bin in [
            &b.servo,
            &b.sim,
            &b.emulator,
            &b.mavlink_emulator,
            &b.perception,
        ] {
            assert!(bin.exists(), "{} missing", bin.display());
        }
        b
    })
}

/// Writes perception's test models (`perception_proc/models/make_test_models.py`: small
/// ONNX models with known outputs, not trained ones) into `dir` and returns `dir`. The
/// Python is `CROSSVS_PERCEPTION_PYTHON`, else `CROSSVS_PYTHON` (`.cache/env.sh`), else
/// `target/perception-venv` (made by perception_proc's tests); it needs onnx and numpy.
pub fn perception_test_models(dir: &Path) -> PathBuf {
    let python = std::env::var_os("CROSSVS_PERCEPTION_PYTHON")
        .or_else(|| std::env::var_os("CROSSVS_PYTHON"))
        .map(PathBuf::from)
        .unwrap_or_else(|| target_dir().join("perception-venv/bin/python"));
    let script = workspace_root().join("perception_proc/models/make_test_models.py");
    let out = Command::new(&python)
        .arg(&script)
        .arg(dir)
        .output()
        .unwrap_or_else(|e| panic!("running {} {}: {e}", python.display(), script.display()));
    assert!(
        out.status.success(),
        "{} failed (set CROSSVS_PYTHON to a Python with onnx and numpy, e.g. by sourcing \
         .cache/env.sh):\n{}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    dir.to_path_buf()
}

/// A unique iceoryx2 service prefix for one test, so parallel tests never cross-talk.
pub fn unique_prefix(test: &str) -> String {
    format!("crossvs/test-{test}-{}", std::process::id())
}

/// A fresh temporary folder for one test.
pub fn temp_dir(test: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("crossvs-{test}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("creating a temporary folder");
    d
}

/// A 4-DOF scenario that converges in about 8 s of real time at 50 Hz: a quadcopter
/// beside a compact SUV flies to the view given on a compact sedan; 0.5 px noise,
/// keypoints at 25 Hz.
pub const FAST_4DOF_SCENARIO: &str = r#"
name = "test_fast_4dof"
seed = 7
mode = "4dof"
tick_rate_hz = 50
duration_s = 40

[source]
car = "sedan_compact"

[target]
car = "suv_compact"
position_m = [2.0, 1.0, 0.0]
yaw_deg = 20

[desired]
azimuth_deg = 30
elevation_deg = 12
distance_m = 6.0

[initial]
azimuth_deg = 65
elevation_deg = 12
distance_m = 7.0

[camera]
noise_px = 0.5
frame_rate_hz = 25

[servo]
gain = 0.8
max_linear_m_s = 2.0
max_angular_rad_s = 0.8
max_linear_accel_m_s2 = 3.0
max_angular_accel_rad_s2 = 3.0
stereo_speed_m_s = 0.5

[vehicle]
time_constant_s = 0.2
"#;

/// Writes [`FAST_4DOF_SCENARIO`] (with `extra` TOML lines replacing `stop_on_converged`
/// etc. appended at the top level) into `dir` and returns its path.
pub fn write_scenario(dir: &Path, top_level: &str) -> PathBuf {
    let p = dir.join("scenario.toml");
    let text = format!("{top_level}\n{FAST_4DOF_SCENARIO}");
    std::fs::write(&p, text).expect("writing the scenario");
    p
}

/// Demo options for a test: the scenario, a unique prefix, the built binaries, no plots.
pub fn demo_options(test: &str, scenario: PathBuf, out: PathBuf) -> crossvs_sim::demo::DemoOptions {
    let b = binaries();
    crossvs_sim::demo::DemoOptions::new(
        scenario,
        out,
        unique_prefix(test),
        b.servo.clone(),
        b.sim.clone(),
    )
}

/// What `crossvs-servo replay LOG` said.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReplayRun {
    /// Exit code (0 identical, 2 diverged, 1 error).
    pub code: i32,
    /// Standard output.
    pub stdout: String,
    /// Standard error.
    pub stderr: String,
}

impl ReplayRun {
    /// `(tick, field)` of a reported divergence.
    pub fn divergence(&self) -> Option<(u64, String)> {
        let rest = self.stdout.split("DIVERGED at tick ").nth(1)?;
        let (tick, rest) = rest.split_once(": ")?;
        let field = rest.split_whitespace().next()?;
        Some((tick.parse().ok()?, field.to_string()))
    }
}

/// Replays a log with the `crossvs-servo` binary, the same build that recorded it (an
/// in-process replay would use the test binary's own copy of the core, which differs when
/// the core changed between the two builds).
pub fn replay_with_binary(log: &Path) -> ReplayRun {
    let out = Command::new(&binaries().servo)
        .arg("replay")
        .arg(log)
        .output()
        .expect("running crossvs-servo replay");
    ReplayRun {
        code: out.status.code().unwrap_or(-1),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

// ---------------------------------------------------------------------------------------
// Processes of the fault tests. Every test starts its processes through these functions,
// so that a command that moves changes here only.

/// A child process of a test (stdout and stderr into a file), SIGKILLed when dropped.
#[derive(Debug)]
pub struct Proc {
    name: String,
    child: Option<std::process::Child>,
    log: PathBuf,
}

impl Proc {
    /// Starts `command`, its output into `log`.
    pub fn spawn(name: &str, mut command: Command, log: &Path) -> Self {
        let out = std::fs::File::create(log).expect("creating a process log");
        let err = out.try_clone().expect("cloning a process log");
        let child = command
            .stdout(out)
            .stderr(err)
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        Self {
            name: name.to_string(),
            child: Some(child),
            log: log.to_path_buf(),
        }
    }

    /// Its process id.
    pub fn pid(&self) -> libc::pid_t {
        self.child.as_ref().map_or(0, |c| c.id() as libc::pid_t)
    }

    /// Sends `signal` (SIGSTOP, SIGCONT, SIGUSR1, SIGTERM, SIGKILL, ...).
    pub fn signal(&self, signal: libc::c_int) {
        if self.child.is_some() {
            // SAFETY: signalling our own child, which has not been reaped.
            let rc = unsafe { libc::kill(self.pid(), signal) };
            assert_eq!(rc, 0, "kill({}, {signal}) for {}", self.pid(), self.name);
        }
    }

    /// Waits up to `limit` for it to exit.
    pub fn wait_exit(&mut self, limit: std::time::Duration) -> Option<std::process::ExitStatus> {
        let t0 = std::time::Instant::now();
        let child = self.child.as_mut()?;
        loop {
            if let Ok(Some(s)) = child.try_wait() {
                self.child = None;
                return Some(s);
            }
            if t0.elapsed() > limit {
                return None;
            }
            std::thread::sleep(std::time::Duration::from_millis(10));
        }
    }

    /// SIGKILL and reap.
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// Its output so far.
    pub fn output(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Its output file.
    pub fn log_path(&self) -> &Path {
        &self.log
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(c) = &self.child {
            // A stopped child must run to die cleanly.
            // SAFETY: signalling our own child.
            unsafe { libc::kill(c.id() as libc::pid_t, libc::SIGCONT) };
        }
        self.kill();
    }
}

/// The servo config of a scenario (as `crossvs-sim config-from-scenario` writes it) on
/// the iceoryx2 prefix `prefix`, with the simulated vehicle in the servo process.
pub fn servo_config(scenario: &Path, prefix: &str) -> crossvs_config::servo_config::ConfigFile {
    let file = crossvs_world::scenario::ScenarioFile::load(scenario).expect("loading the scenario");
    let dir = scenario.parent().unwrap_or(Path::new("."));
    let resolved = file.resolve(dir).expect("resolving the scenario");
    crossvs_experiment::servo_config::config_from_scenario(&file, &resolved, dir, prefix, None)
}

/// `[link]` of `targets/processes/servo/config/demo_bebop_emu.toml` pointed at an emulator on
/// `127.0.0.1:tcp_port`, hovering on exit.
pub fn emulator_link(tcp_port: u16) -> crossvs_config::servo_config::LinkToml {
    let path = workspace_root().join("targets/processes/servo/config/demo_bebop_emu.toml");
    let (file, _) =
        crossvs_config::servo_config::ConfigFile::load(&path).expect("the emulator config");
    let mut link = file.link;
    let b = link
        .bebop
        .as_mut()
        .expect("[link.bebop] in the emulator config");
    b.arsdk.drone = ([127, 0, 0, 1], tcp_port).into();
    b.arsdk.d2c_port = 0;
    b.on_exit = crossvs_config::servo_config::ExitAction::Hover;
    link
}

/// Writes `config` as `dir/name` and returns its path.
pub fn write_config(
    dir: &Path,
    name: &str,
    config: &crossvs_config::servo_config::ConfigFile,
) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, config.to_toml().expect("config to TOML")).expect("writing the config");
    p
}

/// The servo on a config file: `crossvs-servo run --config CONFIG --log LOG`, or for a
/// config whose vehicle lives in the servo's process (`link.kind = "sim"`) the simulator
/// hosting the same servo, `crossvs-sim servo` with the same arguments (output in
/// `dir/servo-TAG.log`). A config that does not parse goes to `crossvs-servo run`, whose
/// error the caller reads.
pub fn spawn_servo_run(config: &Path, log: &Path, tag: &str, dir: &Path) -> Proc {
    let hosted = crossvs_config::servo_config::ConfigFile::load(config)
        .is_ok_and(|(file, _)| file.link.kind == crossvs_config::servo_config::LinkKind::Sim);
    let (what, mut c) = if hosted {
        let mut c = Command::new(&binaries().sim);
        c.arg("servo");
        ("crossvs-sim servo", c)
    } else {
        let mut c = Command::new(&binaries().servo);
        c.arg("run");
        ("crossvs-servo run", c)
    };
    c.arg("--config").arg(config).arg("--log").arg(log).args([
        "--node-name",
        &format!("servo-{tag}-{}", std::process::id()),
    ]);
    Proc::spawn(what, c, &dir.join(format!("servo-{tag}.log")))
}

/// The synthetic perception, `crossvs-sim keypoints --scenario SCENARIO --prefix PREFIX`,
/// following the true pose on `PREFIX/sim/ground_truth`.
pub fn spawn_keypoints(scenario: &Path, prefix: &str, tag: &str, dir: &Path) -> Proc {
    let mut c = Command::new(&binaries().sim);
    c.args(["keypoints", "--scenario"])
        .arg(scenario)
        .args(["--prefix", prefix])
        .args([
            "--node-name",
            &format!("camera-{tag}-{}", std::process::id()),
        ]);
    Proc::spawn(
        "crossvs-sim keypoints",
        c,
        &dir.join(format!("keypoints-{tag}.log")),
    )
}

/// A running `crossvs-bebop-emu`.
#[derive(Debug)]
pub struct Emulator {
    /// The process.
    pub proc: Proc,
    /// Its TCP handshake port.
    pub tcp_port: u16,
    /// Its truth log (JSON lines, [`read_truth`]).
    pub truth_log: PathBuf,
}

/// Starts `crossvs-bebop-emu` on free ports on the ground below the scenario's start (same
/// heading), publishing its true pose on `PREFIX/sim/ground_truth` and writing its truth log
/// into `dir`.
pub fn spawn_emulator(scenario: &Path, prefix: &str, dir: &Path) -> Emulator {
    let file = crossvs_world::scenario::ScenarioFile::load(scenario).expect("loading the scenario");
    let resolved = file
        .resolve(scenario.parent().unwrap_or(Path::new(".")))
        .expect("resolving the scenario");
    let truth_log = dir.join("emulator-truth.jsonl");
    let mut c = crossvs_sim::demo::emulator_command(
        &binaries().emulator,
        &resolved,
        &format!("{prefix}/sim/ground_truth"),
    );
    c.arg("--truth-log").arg(&truth_log).env("RUST_LOG", "info");
    let proc = Proc::spawn("crossvs-bebop-emu", c, &dir.join("emulator.log"));
    let t0 = std::time::Instant::now();
    loop {
        let port = proc
            .output()
            .split_whitespace()
            .find_map(|w| w.strip_prefix("tcp=").and_then(|p| p.parse().ok()));
        if let Some(tcp_port) = port {
            return Emulator {
                proc,
                tcp_port,
                truth_log,
            };
        }
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(15),
            "the emulator did not start: {}",
            proc.output()
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// One physics step of the emulator's truth log.
#[derive(Clone, Debug)]
pub struct TruthStep {
    /// CLOCK_MONOTONIC, ns (the servo's clock).
    pub mono_ns: u64,
    /// World position, m.
    pub position_m: [f64; 3],
    /// World velocity, m/s.
    pub velocity_m_s: [f64; 3],
    /// The PCMD in force (`[flag, roll, pitch, yaw, gaz]`; all zero: hover).
    pub pcmd: [i64; 5],
    /// The flying state's name.
    pub flying_state: String,
}

impl TruthStep {
    /// Horizontal speed, m/s.
    pub fn horizontal_speed_m_s(&self) -> f64 {
        self.velocity_m_s[0].hypot(self.velocity_m_s[1])
    }

    /// Whether the PCMD in force is a hover (no stick moved).
    pub fn pcmd_hover(&self) -> bool {
        self.pcmd[1..].iter().all(|v| *v == 0)
    }
}

/// The `"step"` records of an emulator truth log written so far.
pub fn read_truth(path: &Path) -> Vec<TruthStep> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let f3 = |v: &serde_json::Value| -> [f64; 3] {
        let a = |i: usize| {
            v.get(i)
                .and_then(serde_json::Value::as_f64)
                .unwrap_or(f64::NAN)
        };
        [a(0), a(1), a(2)]
    };
    text.lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["kind"] == "step")
        .map(|v| TruthStep {
            mono_ns: v["mono_ns"].as_u64().unwrap_or(0),
            position_m: f3(&v["position_m"]),
            velocity_m_s: f3(&v["velocity_m_s"]),
            pcmd: {
                let p = |i: usize| {
                    v["pcmd"]
                        .get(i)
                        .and_then(serde_json::Value::as_i64)
                        .unwrap_or(0)
                };
                [p(0), p(1), p(2), p(3), p(4)]
            },
            flying_state: v["flying_state"].as_str().unwrap_or("").to_string(),
        })
        .collect()
}

/// The servo's telemetry, subscribed from the test process.
pub struct TelemetryWatch {
    _node: iceoryx2::node::Node<iceoryx2::service::ipc::Service>,
    subscriber: iceoryx2::port::subscriber::Subscriber<
        iceoryx2::service::ipc::Service,
        shm_schemas::Telemetry,
        (),
    >,
    /// The latest sample received.
    pub latest: Option<shm_schemas::Telemetry>,
    /// Samples received.
    pub received: u64,
}

impl TelemetryWatch {
    /// Subscribes to `PREFIX/telemetry`.
    pub fn new(prefix: &str, tag: &str) -> Self {
        crossvs_servo::ipc::quiet_iceoryx2();
        let node = crossvs_servo::ipc::create_node(&format!("watch-{tag}-{}", std::process::id()))
            .expect("an iceoryx2 node");
        let subscriber = crossvs_servo::ipc::subscriber::<shm_schemas::Telemetry>(
            &node,
            &format!("{prefix}/telemetry"),
        )
        .expect("a telemetry subscriber");
        Self {
            _node: node,
            subscriber,
            latest: None,
            received: 0,
        }
    }

    /// Takes every sample waiting; calls `f` on each.
    pub fn drain(&mut self, mut f: impl FnMut(&shm_schemas::Telemetry)) {
        while let Ok(Some(s)) = self.subscriber.receive() {
            self.received += 1;
            f(s.payload());
            self.latest = Some(*s.payload());
        }
    }

    /// Waits up to `limit` for a sample that satisfies `pred`.
    pub fn wait_for(
        &mut self,
        limit: std::time::Duration,
        pred: impl Fn(&shm_schemas::Telemetry) -> bool,
    ) -> Option<shm_schemas::Telemetry> {
        let t0 = std::time::Instant::now();
        while t0.elapsed() < limit {
            let mut hit = None;
            self.drain(|t| {
                if hit.is_none() && pred(t) {
                    hit = Some(*t);
                }
            });
            if hit.is_some() {
                return hit;
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        None
    }
}

/// Moving under servo control: a non-hold command while servoing.
pub fn servoing(t: &shm_schemas::Telemetry) -> bool {
    t.command.hold == 0 && t.state == firmware_core::servo::ServoState::Servoing as u32
}

/// Reads a flight log back and checks that no record before its end is lost: the ticks are
/// 0, 1, 2, ... without a gap and their times increase. Returns the log.
pub fn read_log_without_gaps(path: &Path) -> crossvs_servo::flightlog::LogContents {
    let log = crossvs_servo::flightlog::read_log(path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    let r = &log.records;
    assert!(!r.is_empty(), "{}: no records", path.display());
    assert_eq!(
        r[0].tick,
        0,
        "{}: the first tick is missing",
        path.display()
    );
    for w in r.windows(2) {
        assert!(
            w[1].tick == w[0].tick + 1 && w[1].now_ns > w[0].now_ns,
            "{}: tick {} followed by tick {}",
            path.display(),
            w[0].tick,
            w[1].tick
        );
    }
    log
}

/// A vehicle-link outage as a flight log saw it (the radio off at `t_off_ns`, on again at
/// `t_on_ns`).
pub struct LinkOutage<'a> {
    /// The first tick at or after the radio went off with the link's state failed.
    pub lost: &'a crossvs_tick_record::TickRecord,
    /// The first tick at or after the radio came back with the link's state good again.
    pub back: &'a crossvs_tick_record::TickRecord,
}

/// Finds the outage in `records` and checks the servo's side of it: the link is seen
/// failed after the radio goes off, every tick with it failed holds for an invalid vehicle
/// state, and the link is good again within 2 s of the radio.
pub fn link_outage(
    records: &[crossvs_tick_record::TickRecord],
    t_off_ns: u64,
    t_on_ns: u64,
) -> LinkOutage<'_> {
    use crossvs_servo_host::LINK_STATE_FAILED;
    let down = |r: &&crossvs_tick_record::TickRecord| r.link_flags & LINK_STATE_FAILED != 0;
    let lost = records
        .iter()
        .filter(|r| r.now_ns >= t_off_ns)
        .find(down)
        .expect("the servo never saw the link down");
    for r in records.iter().filter(down) {
        assert_eq!(r.outputs.command.hold, 1, "tick {} not holding", r.tick);
        assert_eq!(
            r.outputs.hold_reason,
            firmware_core::servo::HoldReason::InvalidVehicleState as u32
        );
    }
    let back = records
        .iter()
        .filter(|r| r.now_ns >= t_on_ns)
        .find(|r| r.link_flags & LINK_STATE_FAILED == 0)
        .expect("the link never came back");
    let reconnect_ns = back.now_ns - t_on_ns;
    assert!(
        reconnect_ns < 2_000_000_000,
        "link back after {reconnect_ns} ns"
    );
    LinkOutage { lost, back }
}

/// `(ticks, records, dropped)` from `crossvs-servo run`'s last line ("stopped after N ticks
/// ... flight log P: R records, D dropped").
pub fn servo_summary(output: &str) -> Option<(u64, u64, u64)> {
    let line = output.lines().rev().find(|l| l.contains("stopped after"))?;
    let num_before = |key: &str| -> Option<u64> {
        let i = line.find(key)?;
        line[..i].split_whitespace().last()?.parse().ok()
    };
    let ticks = line
        .split("stopped after ")
        .nth(1)?
        .split_whitespace()
        .next()?
        .parse()
        .ok()?;
    Some((ticks, num_before(" records")?, num_before(" dropped")?))
}

/// A flight of [`FAST_4DOF_SCENARIO`] as separate processes: `crossvs-servo run` (the
/// simulated vehicle in the servo, or the Bebop link to `crossvs-bebop-emu`) and the
/// synthetic perception, with the servo's telemetry watched from the test.
pub struct Flight {
    /// The test's folder.
    pub dir: PathBuf,
    /// The scenario file.
    pub scenario: PathBuf,
    /// The iceoryx2 prefix.
    pub prefix: String,
    /// The servo's config file.
    pub config: PathBuf,
    /// The flight log.
    pub log: PathBuf,
    /// The emulator, for a Bebop flight.
    pub emulator: Option<Emulator>,
    /// `crossvs-servo run`.
    pub servo: Proc,
    /// The perception.
    pub perception: Proc,
    /// The servo's telemetry.
    pub telemetry: TelemetryWatch,
}

impl Flight {
    /// Starts a flight of at most `duration_s` (the servo stops by itself then); with
    /// `bebop` through the emulator. `edit` changes the servo config first.
    pub fn start(
        test: &str,
        duration_s: f64,
        bebop: bool,
        edit: impl FnOnce(&mut crossvs_config::servo_config::ConfigFile),
    ) -> Self {
        let dir = temp_dir(test);
        let scenario = write_scenario(&dir, "");
        let prefix = unique_prefix(test);
        let mut config = servo_config(&scenario, &prefix);
        config.duration_s = duration_s;
        let emulator = bebop.then(|| spawn_emulator(&scenario, &prefix, &dir));
        if let Some(e) = &emulator {
            config.link = emulator_link(e.tcp_port);
            // Odometry dead-reckoned from 5 Hz navdata: PnP keyframes (as the demo does).
            config.servo.keyframes_on_odometry = Some(false);
        }
        edit(&mut config);
        let config_path = write_config(&dir, "servo.toml", &config);
        let telemetry = TelemetryWatch::new(&prefix, test);
        let log = dir.join("flight.mcap");
        let servo = spawn_servo_run(&config_path, &log, test, &dir);
        let perception = spawn_keypoints(&scenario, &prefix, test, &dir);
        Self {
            dir,
            scenario,
            prefix,
            config: config_path,
            log,
            emulator,
            servo,
            perception,
            telemetry,
        }
    }

    /// Waits (up to `limit`) until the servo moves the vehicle under servo control.
    pub fn wait_servoing(&mut self, limit: std::time::Duration) -> shm_schemas::Telemetry {
        let t = self.telemetry.wait_for(limit, servoing);
        t.unwrap_or_else(|| {
            panic!(
                "the servo never servoed; its output:\n{}\nperception:\n{}",
                self.servo.output(),
                self.perception.output()
            )
        })
    }

    /// Restarts the perception (after it was killed).
    pub fn restart_perception(&mut self, tag: &str) {
        self.perception.kill();
        self.perception = spawn_keypoints(&self.scenario, &self.prefix, tag, &self.dir);
    }

    /// Waits for the servo to exit (its duration or a signal); its status and output.
    pub fn wait_servo(&mut self, limit: std::time::Duration) -> (std::process::ExitStatus, String) {
        let status = self.servo.wait_exit(limit);
        let output = self.servo.output();
        let status = status.unwrap_or_else(|| panic!("the servo did not stop:\n{output}"));
        (status, output)
    }
}
