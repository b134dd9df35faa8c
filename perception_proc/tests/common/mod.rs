//! Shared test set-up: the Python venv that writes the test models, the models themselves,
//! the ONNX Runtime library from the same venv, and image drawing helpers.
//!
//! `target/perception-venv` is created on first use (`python3 -m venv`, then
//! `pip install onnx numpy onnxruntime`) and reused; the models are written by
//! `models/make_test_models.py` into `target/perception-test-models/<script hash>/`.
//! `CROSSVS_PERCEPTION_PYTHON` (or the project's `CROSSVS_PYTHON`, set by
//! scripts/setup.sh) names another Python that has onnx and numpy, `ORT_DYLIB_PATH` another
//! ONNX Runtime library; with both set no venv is created.
#![allow(dead_code)]

use std::hash::{Hash, Hasher};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::process::Command;

use opencv::core::{Mat, Scalar, CV_8UC3};
use opencv::prelude::*;
use perception_proc::Runtime;

/// The ONNX Runtime version the venv installs.
pub const ORT_PIP: &str = "onnxruntime==1.32.0";

pub fn target_dir() -> PathBuf {
    // CARGO_TARGET_TMPDIR is <target>/tmp.
    Path::new(env!("CARGO_TARGET_TMPDIR"))
        .parent()
        .expect("target dir")
        .to_path_buf()
}

fn manifest_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Holds an exclusive flock on a file for its lifetime (nextest runs tests in parallel
/// processes: only one may build the venv or write the models).
struct Lock(std::fs::File);

impl Lock {
    fn take(path: &Path) -> Self {
        let f = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(path)
            .expect("lock file");
        // SAFETY: flock on an open descriptor.
        let rc = unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX) };
        assert_eq!(rc, 0, "flock {path:?}");
        Self(f)
    }
}

fn run(cmd: &mut Command, what: &str) {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("{what}: cannot start: {e}"));
    assert!(
        out.status.success(),
        "{what} failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

fn venv_dir() -> PathBuf {
    target_dir().join("perception-venv")
}

/// True when `py` runs and imports onnx and numpy.
fn has_onnx(py: &Path) -> bool {
    Command::new(py)
        .args(["-c", "import onnx, numpy"])
        .output()
        .is_ok_and(|o| o.status.success())
}

/// A Python with onnx and numpy: `CROSSVS_PERCEPTION_PYTHON`, else the project's
/// `CROSSVS_PYTHON` (scripts/setup.sh) when it has them, else target/perception-venv.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("CROSSVS_PERCEPTION_PYTHON") {
        return PathBuf::from(p);
    }
    if let Some(p) = std::env::var_os("CROSSVS_PYTHON").map(PathBuf::from) {
        if has_onnx(&p) {
            return p;
        }
    }
    venv_python()
}

/// target/perception-venv's Python, creating the venv (onnx, numpy, onnxruntime) if needed.
fn venv_python() -> PathBuf {
    let venv = venv_dir();
    let py = venv.join("bin/python");
    let ready = venv.join(".crossvs-ready");
    if ready.is_file() {
        return py;
    }
    std::fs::create_dir_all(target_dir()).unwrap();
    let _lock = Lock::take(&target_dir().join("perception-venv.lock"));
    if !ready.is_file() {
        if !py.is_file() {
            run(
                Command::new("python3").arg("-m").arg("venv").arg(&venv),
                "python3 -m venv target/perception-venv (needs python3 and python3-venv)",
            );
        }
        run(
            Command::new(&py).args(["-m", "pip", "install", "--quiet", "onnx", "numpy", ORT_PIP]),
            "pip install onnx numpy onnxruntime into target/perception-venv",
        );
        std::fs::write(&ready, "onnx numpy onnxruntime\n").unwrap();
    }
    py
}

/// The folder holding the test models (written on first use).
pub fn models() -> PathBuf {
    let script = manifest_dir().join("models/make_test_models.py");
    let text = std::fs::read(&script).expect("models/make_test_models.py");
    let mut h = std::collections::hash_map::DefaultHasher::new();
    text.hash(&mut h);
    let dir = target_dir()
        .join("perception-test-models")
        .join(format!("{:016x}", h.finish()));
    let done = dir.join(".done");
    if done.is_file() {
        return dir;
    }
    let py = python();
    std::fs::create_dir_all(&dir).unwrap();
    let _lock = Lock::take(&dir.join(".lock"));
    if !done.is_file() {
        run(
            Command::new(py).arg(&script).arg(&dir),
            "models/make_test_models.py",
        );
        std::fs::write(&done, "").unwrap();
    }
    dir
}

pub fn model(name: &str) -> PathBuf {
    models().join(format!("{name}.onnx"))
}

pub fn truth(name: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(models().join(format!("{name}.truth.json"))).unwrap();
    serde_json::from_str(&text).unwrap()
}

/// The ONNX Runtime library: `ORT_DYLIB_PATH`, else the venv's wheel.
pub fn ort_lib() -> PathBuf {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        return PathBuf::from(p);
    }
    // Make sure the venv (with its onnxruntime wheel) exists.
    let _ = venv_python();
    let lib = venv_dir().join("lib");
    for e in std::fs::read_dir(&lib).expect("venv lib").flatten() {
        let capi = e.path().join("site-packages/onnxruntime/capi");
        if let Ok(entries) = std::fs::read_dir(&capi) {
            for f in entries.flatten() {
                let name = f.file_name().to_string_lossy().into_owned();
                if name.starts_with("libonnxruntime.so.") {
                    return f.path();
                }
            }
        }
    }
    panic!("no libonnxruntime.so.* in {lib:?}");
}

pub fn runtime() -> Runtime {
    let lib = ort_lib();
    Runtime::load(Some(&lib)).unwrap_or_else(|e| panic!("{e}"))
}

/// A per-test scratch folder under target/tmp (earlier runs' folders of the same test are
/// removed: each test runs once per run).
pub fn scratch(name: &str) -> PathBuf {
    let root = Path::new(env!("CARGO_TARGET_TMPDIR")).join("perception");
    if let Ok(entries) = std::fs::read_dir(&root) {
        for e in entries.flatten() {
            let n = e.file_name().to_string_lossy().into_owned();
            if n.strip_prefix(name)
                .and_then(|rest| rest.strip_prefix('-'))
                .is_some_and(|pid| pid.chars().all(|c| c.is_ascii_digit()))
            {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
    }
    let d = root.join(format!("{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A BGR image filled with one colour.
pub fn blank(width: i32, height: i32, bgr: [f64; 3]) -> Mat {
    Mat::new_rows_cols_with_default(
        height,
        width,
        CV_8UC3,
        Scalar::new(bgr[0], bgr[1], bgr[2], 0.0),
    )
    .unwrap()
}

/// Adds a Gaussian blob `amp * exp(-r^2 / 2 sigma^2)` (pixel centres at integers) to one
/// channel (0 = B, 1 = G, 2 = R), rounding to 8 bits.
pub fn draw_blob(img: &mut Mat, channel: usize, cx: f64, cy: f64, sigma: f64, amp: f64) {
    let (w, h) = (img.cols() as usize, img.rows() as usize);
    let data = img.data_bytes_mut().unwrap();
    let r = (4.0 * sigma).ceil() as i64;
    for y in (cy.round() as i64 - r).max(0)..=(cy.round() as i64 + r).min(h as i64 - 1) {
        for x in (cx.round() as i64 - r).max(0)..=(cx.round() as i64 + r).min(w as i64 - 1) {
            let d2 = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2);
            let v = amp * (-d2 / (2.0 * sigma * sigma)).exp();
            let i = (y as usize * w + x as usize) * 3 + channel;
            data[i] = (data[i] as f64 + v).round().min(255.0) as u8;
        }
    }
}

/// Deterministic pseudo-random numbers in [0, 1) (no dependency, same on every machine).
pub struct Lcg(pub u64);

impl Lcg {
    pub fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}
