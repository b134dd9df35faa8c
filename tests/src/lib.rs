//! Shared helpers for the workspace-level tests in `tests/tests/`.
//!
//! Cross-crate binaries: `env!("CARGO_BIN_EXE_...")` only names binaries of this package,
//! so [`binaries`] runs `cargo build` once per test process for `crossvs-servo`,
//! `crossvs-sim` (with its `ipc` feature, the synthetic perception and the rendered
//! camera), `crossvs-bebop-emu` (with its `iceoryx2` feature, publishing its true pose) and
//! `crossvs-perception` in the same profile
//! and target directory as the tests, and returns their paths (`target/<profile>/...`,
//! found from this crate's `CARGO_MANIFEST_DIR`; `CARGO_TARGET_DIR` is honoured). Set
//! `CROSSVS_TESTS_NO_BUILD=1` to use binaries built beforehand.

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
    /// `crossvs-sim` with the `ipc` feature.
    pub sim: PathBuf,
    /// `crossvs-bebop-emu` with the `iceoryx2` feature.
    pub emulator: PathBuf,
    /// `crossvs-perception`.
    pub perception: PathBuf,
}

/// Builds (once per process) and locates `crossvs-servo`, `crossvs-sim`,
/// `crossvs-bebop-emu` and `crossvs-perception`.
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
                "perception_proc",
                "--features",
                "crossvs-sim/ipc,crossvs-bebop/iceoryx2",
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
                "cargo build of crossvs-servo, crossvs-sim, crossvs-bebop and perception_proc failed"
            );
        }
        let dir = profile_dir();
        let b = Binaries {
            servo: dir.join("crossvs-servo"),
            sim: dir.join("crossvs-sim"),
            emulator: dir.join("crossvs-bebop-emu"),
            perception: dir.join("crossvs-perception"),
        };
        for bin in [&b.servo, &b.sim, &b.emulator, &b.perception] {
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
    crossvs_sim::demo::DemoOptions {
        scenario,
        out,
        prefix: unique_prefix(test),
        servo_bin: b.servo.clone(),
        sim_bin: b.sim.clone(),
        rate_hz: None,
        duration_s: None,
        plots: false,
        kill_perception_at_s: None,
        restart_after_s: 2.0,
        perception_args: Vec::new(),
        realtime: crossvs_servo::rate::RealtimeOptions::default(),
        vehicle_process: false,
        bebop_emulator: None,
        pcmd_on_new_setpoint: false,
        visual: None,
    }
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
