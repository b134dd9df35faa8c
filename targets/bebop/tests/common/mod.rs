//! Test helpers: run the emulator binary as a child process and read its pose log.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A running `crossvs-bebop-emu`.
pub struct Emu {
    child: Option<Child>,
    /// TCP handshake port.
    pub tcp_port: u16,
    /// UDP c2d port.
    pub udp_port: u16,
    /// Its pose log.
    pub pose_log: PathBuf,
}

/// A fresh temporary path for a test artefact.
pub fn temp_path(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("bebop-tests");
    std::fs::create_dir_all(&dir).unwrap();
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos();
    dir.join(format!("{name}-{}-{nanos}", std::process::id()))
}

impl Emu {
    /// Starts the emulator with `extra` arguments and waits for its ready line.
    pub fn start(tcp_port: u16, udp_port: u16, pose_log: &Path, extra: &[&str]) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_crossvs-bebop-emu"))
            .args(["--tcp-port", &tcp_port.to_string()])
            .args(["--c2d-port", &udp_port.to_string()])
            .arg("--pose-log")
            .arg(pose_log)
            .args(extra)
            .env("RUST_LOG", "info")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn crossvs-bebop-emu");
        let stdout = child.stdout.take().unwrap();
        let mut line = String::new();
        BufReader::new(stdout)
            .read_line(&mut line)
            .expect("read ready line");
        let port = |key: &str| -> u16 {
            line.split_whitespace()
                .find_map(|w| w.strip_prefix(key))
                .and_then(|p| p.parse().ok())
                .unwrap_or_else(|| {
                    panic!("emulator did not start (ready line {line:?}); is port {tcp_port} free?")
                })
        };
        let (tcp_port, udp_port) = (port("tcp="), port("udp="));
        Self {
            child: Some(child),
            tcp_port,
            udp_port,
            pose_log: pose_log.to_path_buf(),
        }
    }

    fn signal(&self, sig: &str) {
        let pid = self.child.as_ref().expect("running").id();
        let ok = Command::new("kill")
            .args([sig, &pid.to_string()])
            .status()
            .expect("kill")
            .success();
        assert!(ok, "kill {sig} {pid}");
    }

    /// SIGSTOP: the emulator freezes (a Wi-Fi drop-out).
    pub fn pause(&self) {
        self.signal("-STOP");
    }

    /// SIGCONT.
    pub fn resume(&self) {
        self.signal("-CONT");
    }

    /// SIGKILL and wait.
    pub fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for Emu {
    fn drop(&mut self) {
        if let Some(c) = &self.child {
            let _ = Command::new("kill")
                .args(["-CONT", &c.id().to_string()])
                .status();
        }
        self.kill();
    }
}

/// One pose-log row.
#[derive(Clone, Debug)]
pub struct Row {
    /// Emulator time, s.
    pub t_s: f64,
    /// Position in the world frame, m.
    pub pos: [f64; 3],
    /// Velocity in the world frame, m/s.
    pub vel: [f64; 3],
    /// FLU yaw in the world frame, rad.
    pub yaw: f64,
    /// Flying state name.
    pub state: String,
    /// Battery, percent.
    pub battery: f64,
    /// MaxTilt, degrees.
    pub max_tilt_deg: f64,
    /// MaxAltitude, m.
    pub max_altitude_m: f64,
    /// PCMD in force: flag, roll, pitch, yaw, gaz.
    pub pcmd: [i32; 5],
    /// A controller is connected.
    pub controller: bool,
}

/// Reads the pose log written so far.
pub fn read_log(path: &Path) -> Vec<Row> {
    let text = std::fs::read_to_string(path).expect("pose log");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).expect(name);
    let (t, x, vx, yaw, st, bat, mt, ma, pf, ctl) = (
        col("t_s"),
        col("x_m"),
        col("vx_m_s"),
        col("yaw_rad"),
        col("flying_state"),
        col("battery_pct"),
        col("max_tilt_deg"),
        col("max_altitude_m"),
        col("pcmd_flag"),
        col("controller"),
    );
    lines
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            if f.len() != header.len() {
                return None; // a line being written
            }
            let n = |i: usize| f[i].parse::<f64>().ok();
            Some(Row {
                t_s: n(t)?,
                pos: [n(x)?, n(x + 1)?, n(x + 2)?],
                vel: [n(vx)?, n(vx + 1)?, n(vx + 2)?],
                yaw: n(yaw)?,
                state: f[st].to_string(),
                battery: n(bat)?,
                max_tilt_deg: n(mt)?,
                max_altitude_m: n(ma)?,
                pcmd: [
                    n(pf)? as i32,
                    n(pf + 1)? as i32,
                    n(pf + 2)? as i32,
                    n(pf + 3)? as i32,
                    n(pf + 4)? as i32,
                ],
                controller: n(ctl)? != 0.0,
            })
        })
        .collect()
}

/// The distinct consecutive flying states in the log.
pub fn state_sequence(rows: &[Row]) -> Vec<String> {
    let mut v: Vec<String> = Vec::new();
    for r in rows {
        if v.last() != Some(&r.state) {
            v.push(r.state.clone());
        }
    }
    v
}

/// Waits until `f` holds or `timeout` passes; returns whether it held.
pub fn wait_until(timeout: Duration, mut f: impl FnMut() -> bool) -> bool {
    let t0 = Instant::now();
    while t0.elapsed() < timeout {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    f()
}
