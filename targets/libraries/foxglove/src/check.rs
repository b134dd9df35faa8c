//! An independent check of the MCAP logs: `python/check_log.py` reads them with the
//! `mcap` package from PyPI (not the Rust crate that wrote them) and validates every
//! message of a Foxglove channel against its channel's JSON Schema with the `jsonschema`
//! package. The integration tests of the servo and perception logs call [`check_logs`].

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// The pinned Python packages the check needs (also in scripts/setup.sh).
pub const PIP_PACKAGES: [&str; 2] = ["mcap==1.6.0", "jsonschema==4.26.0"];

/// The check script.
pub fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("python/check_log.py")
}

fn has_packages(python: &Path) -> bool {
    Command::new(python)
        .args(["-c", "import mcap.reader, jsonschema"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// A Python with `mcap` and `jsonschema`: `$CROSSVS_PYTHON` (the project venv, set by
/// scripts/setup.sh) when it has them, else a venv in `venv_dir`, created and filled with
/// [`PIP_PACKAGES`] on first use. An error (never a skip) when neither can be had.
pub fn python(venv_dir: &Path) -> Result<PathBuf, String> {
    if let Some(shared) = std::env::var_os("CROSSVS_PYTHON").map(PathBuf::from) {
        if has_packages(&shared) {
            return Ok(shared);
        }
    }
    let py = venv_dir.join("bin/python");
    if has_packages(&py) {
        return Ok(py);
    }
    let run = |cmd: &mut Command| -> Result<(), String> {
        let out = cmd.output().map_err(|e| format!("{cmd:?}: {e}"))?;
        if out.status.success() {
            Ok(())
        } else {
            Err(format!(
                "{cmd:?} failed: {}",
                String::from_utf8_lossy(&out.stderr)
            ))
        }
    };
    run(Command::new("python3").args(["-m", "venv"]).arg(venv_dir))?;
    run(Command::new(venv_dir.join("bin/pip"))
        .args(["install", "-q", "--disable-pip-version-check"])
        .args(PIP_PACKAGES))?;
    Ok(py)
}

/// Runs the check on `logs`; its report (see the script: per file, per topic, the schema,
/// encodings, message count and time stamps), or why it failed (a message that does not
/// validate names its topic and index).
pub fn check_logs(venv_dir: &Path, logs: &[&Path]) -> Result<serde_json::Value, String> {
    let py = python(venv_dir)?;
    let out = Command::new(&py)
        .arg(script())
        .args(logs)
        .output()
        .map_err(|e| format!("{}: {e}", py.display()))?;
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        return Err(format!("check_log.py failed ({}): {stderr}", out.status));
    }
    serde_json::from_slice(&out.stdout).map_err(|e| format!("check_log.py output: {e}; {stderr}"))
}
