//! Interop with a real, independent ARSDK3 client: pyparrot (from PyPI) flies the
//! emulator on 127.0.0.1. The virtual environment is created once under
//! `target/pyparrot-venv` (`pip install pyparrot zeroconf untangle`); if PyPI cannot be
//! reached the test FAILS, it never skips.
//!
//! pyparrot hard-codes TCP 44444, so this test needs that port free on 127.0.0.1.

mod common;

use std::io::{BufRead, BufReader};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{read_log, state_sequence, temp_path, Emu};

fn venv_dir() -> PathBuf {
    // targets/bebop -> workspace root -> target/
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../target/pyparrot-venv")
        .to_path_buf()
}

/// A python with pyparrot: `$CROSSVS_PYTHON` (set by scripts/setup.sh) when it has it,
/// else the venv under target/, created and filled on first use.
fn python() -> PathBuf {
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

fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn pyparrot_takes_off_sets_limits_flies_forward_and_lands() {
    let py = python();
    let log = temp_path("pyparrot-pose.csv");
    // Heading 30 deg left of north, so "forward" is not a world axis.
    let heading_deg = 30.0f64;
    // Another test of the workspace may hold 44444 for a while: wait for it (30 s).
    let args = ["--start-yaw-deg".to_string(), heading_deg.to_string()];
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let t_wait = Instant::now();
    let _emu = loop {
        if let Some(e) = Emu::try_start(44444, 0, &log, &args) {
            break e;
        }
        assert!(
            t_wait.elapsed() < Duration::from_secs(30),
            "TCP 44444 on 127.0.0.1 stayed busy for 30 s: pyparrot needs it"
        );
        std::thread::sleep(Duration::from_millis(500));
    };
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/pyparrot/fly.py");
    let mut child = Command::new(&py)
        .arg("-u")
        .arg(&script)
        .arg(free_udp_port().to_string())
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
        if t0.elapsed() > Duration::from_secs(90) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("pyparrot script hung for 90 s (a blocking call never got its confirmation)");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let results = reader.join().unwrap();
    println!("pyparrot took {:.1} s", t0.elapsed().as_secs_f64());
    assert!(
        status.success(),
        "pyparrot script failed: {status}, {results:?}"
    );
    assert!(results.contains(&"connect=ok".to_string()), "{results:?}");
    assert!(
        results.contains(&"after_takeoff=hovering".to_string())
            || results.contains(&"after_takeoff=flying".to_string()),
        "{results:?}"
    );
    assert!(
        results.contains(&"max_tilt=10.0".to_string()),
        "{results:?}"
    );
    assert!(
        results.contains(&"max_altitude=5.0".to_string()),
        "{results:?}"
    );
    assert!(
        results.contains(&"after_land=landed".to_string()),
        "{results:?}"
    );

    // The emulator's own record.
    std::thread::sleep(Duration::from_millis(100));
    let rows = read_log(&log);
    let states = state_sequence(&rows);
    println!("emulator states: {states:?}");
    let pos = |name: &str| states.iter().position(|s| s == name);
    let (to, hv, la) = (pos("takingoff"), pos("hovering"), pos("landing"));
    assert_eq!(states.first().map(String::as_str), Some("landed"));
    assert_eq!(states.last().map(String::as_str), Some("landed"));
    assert!(to.is_some() && hv > to && la > hv, "{states:?}");
    let takeoff_rows: Vec<_> = rows.iter().filter(|r| r.state == "takingoff").collect();
    let takeoff_s = takeoff_rows.last().unwrap().t_s - takeoff_rows[0].t_s;
    assert!(takeoff_s >= 1.5, "takingoff lasted {takeoff_s:.2} s");
    let last = rows.last().unwrap();
    assert_eq!(last.max_tilt_deg, 10.0);
    assert_eq!(last.max_altitude_m, 5.0);

    // It moved forward along its heading, at pitch 50 % of 10 deg.
    let flown: Vec<_> = rows.iter().filter(|r| r.pcmd[2] == 50).collect();
    assert!(!flown.is_empty(), "no PCMD pitch 50 applied");
    assert!(flown.iter().all(|r| r.pcmd[0] == 1 && r.pcmd[1] == 0));
    let start = flown[0].pos;
    let end = last.pos;
    let h = heading_deg.to_radians();
    let d = [end[0] - start[0], end[1] - start[1]];
    let forward = d[0] * h.cos() + d[1] * h.sin();
    let lateral = -d[0] * h.sin() + d[1] * h.cos();
    println!("moved {forward:.2} m forward, {lateral:.2} m sideways");
    assert!(forward > 1.5, "forward {forward:.2} m");
    assert!(lateral.abs() < 0.1 * forward, "lateral {lateral:.2} m");
    assert!(
        (last.yaw - h).abs() < 0.01,
        "heading kept: {:.3} vs {h:.3}",
        last.yaw
    );
}
