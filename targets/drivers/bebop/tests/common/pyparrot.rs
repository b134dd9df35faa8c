//! pyparrot (from PyPI) as an independent ARSDK3 peer: its Python, and running one of the
//! scripts under `tests/pyparrot/`.

use std::io::{BufRead, BufReader};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use super::Emu;

fn venv_dir() -> PathBuf {
    // targets/drivers/bebop -> workspace root -> target/
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../target/pyparrot-venv")
        .to_path_buf()
}

/// A python with pyparrot: `$CROSSVS_PYTHON` (set by scripts/setup.sh) when it has it,
/// else the venv under target/, created and filled on first use (`pip install pyparrot
/// zeroconf untangle`; it fails, never skips, when PyPI cannot be reached).
pub fn python() -> PathBuf {
    let dir = venv_dir();
    let py = dir.join("bin/python");
    let ready = |py: &Path| {
        Command::new(py)
            .args(["-c", "import pyparrot.Bebop, zeroconf, untangle"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    if let Some(shared) = std::env::var_os("CROSSVS_PYTHON").map(PathBuf::from) {
        if ready(&shared) {
            return shared;
        }
    }
    if ready(&py) {
        return py;
    }
    let status = Command::new("python3")
        .args(["-m", "venv"])
        .arg(&dir)
        .status()
        .expect("python3 is needed for the pyparrot interop test");
    assert!(status.success(), "python3 -m venv {} failed", dir.display());
    let out = Command::new(dir.join("bin/pip"))
        .args([
            "install",
            "--disable-pip-version-check",
            "pyparrot",
            "zeroconf",
            "untangle",
        ])
        .output()
        .expect("run pip");
    assert!(
        out.status.success(),
        "pip install pyparrot zeroconf untangle failed (is PyPI reachable?):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(ready(&py), "pyparrot installed but does not import");
    py
}

/// A UDP port free on 127.0.0.1 just now (pyparrot's receive port).
pub fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Starts the emulator on TCP 44444 (pyparrot hard-codes it) with `args` (add `--bind`
/// for an address other than 127.0.0.1), waiting up to 30 s for another test holding
/// that port to let it go.
pub fn start_emu_on_44444(pose_log: &Path, args: &[&str]) -> Emu {
    let t_wait = Instant::now();
    loop {
        if let Some(e) = Emu::try_start(44444, 0, pose_log, args) {
            return e;
        }
        assert!(
            t_wait.elapsed() < Duration::from_secs(30),
            "TCP 44444 stayed busy for 30 s: pyparrot needs it"
        );
        std::thread::sleep(Duration::from_millis(500));
    }
}

/// Runs `tests/pyparrot/<script>` with `args` (its stdout echoed), killing it after
/// `timeout`; returns its exit status and its `RESULT key=value` lines.
pub fn run_script(script: &str, args: &[String], timeout: Duration) -> (ExitStatus, Vec<String>) {
    let py = python();
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/pyparrot")
        .join(script);
    let mut child = Command::new(&py)
        .arg("-u")
        .arg(&script)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("run pyparrot script");
    let stdout = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut results = Vec::new();
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            println!("pyparrot: {line}");
            if let Some(r) = line.strip_prefix("RESULT ") {
                results.push(r.to_string());
            }
        }
        results
    });
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            panic!(
                "pyparrot script hung for {} s (a blocking call never got its confirmation)",
                timeout.as_secs()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let results = reader.join().unwrap();
    println!("pyparrot took {:.1} s", t0.elapsed().as_secs_f64());
    (status, results)
}
