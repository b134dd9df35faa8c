//! Test helpers: run the emulator binary as a child process and read its pose log.
#![allow(dead_code)]

pub mod pyparrot;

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
        Self::try_start(tcp_port, udp_port, pose_log, extra).unwrap_or_else(|| {
            panic!("emulator did not start; is TCP port {tcp_port} / UDP {udp_port} free?")
        })
    }

    /// Like [`Emu::start`], `None` when the emulator exits before its ready line (a port
    /// in use).
    pub fn try_start(
        tcp_port: u16,
        udp_port: u16,
        pose_log: &Path,
        extra: &[&str],
    ) -> Option<Self> {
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
        let port = |key: &str| -> Option<u16> {
            line.split_whitespace()
                .find_map(|w| w.strip_prefix(key))
                .and_then(|p| p.parse().ok())
        };
        let (Some(tcp_port), Some(udp_port)) = (port("tcp="), port("udp=")) else {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        };
        Some(Self {
            child: Some(child),
            tcp_port,
            udp_port,
            pose_log: pose_log.to_path_buf(),
        })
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

/// One chart series: label, colour, points.
pub type Series<'a> = (&'a str, &'a str, Vec<(f64, f64)>);

/// Writes a small SVG line chart: `series` as (label, colour, points), a horizontal
/// `reference` line with its ±5 % band.
pub fn write_svg(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series<'_>],
    reference: f64,
) {
    let (w, h, m) = (720.0, 400.0, 60.0);
    let pts = series.iter().flat_map(|s| s.2.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, 0.0f64, reference * 1.2);
    for &(x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    let sx = |x: f64| m + (x - x0) / (x1 - x0) * (w - 2.0 * m);
    let sy = |y: f64| h - m - (y - y0) / (y1 - y0) * (h - 2.0 * m);
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{h}\" font-family=\"sans-serif\" font-size=\"12\">\n\
<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n\
<text x=\"{}\" y=\"24\" text-anchor=\"middle\" font-size=\"15\">{title}</text>\n\
<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{x_label}</text>\n\
<text x=\"16\" y=\"{}\" text-anchor=\"middle\" transform=\"rotate(-90 16 {})\">{y_label}</text>\n",
        w / 2.0,
        w / 2.0,
        h - 14.0,
        h / 2.0,
        h / 2.0
    );
    s.push_str(&format!(
        "<rect x=\"{m}\" y=\"{}\" width=\"{}\" height=\"{}\" fill=\"#e8f0e8\"/>\n",
        sy(reference * 1.05),
        w - 2.0 * m,
        sy(reference * 0.95) - sy(reference * 1.05)
    ));
    s.push_str(&format!(
        "<line x1=\"{m}\" y1=\"{0}\" x2=\"{1}\" y2=\"{0}\" stroke=\"#888\" stroke-dasharray=\"5,4\"/>\n",
        sy(reference),
        w - m
    ));
    // Axes and ticks.
    s.push_str(&format!(
        "<polyline points=\"{m},{m} {m},{0} {1},{0}\" fill=\"none\" stroke=\"black\"/>\n",
        h - m,
        w - m
    ));
    for i in 0..=5 {
        let x = x0 + (x1 - x0) * f64::from(i) / 5.0;
        let y = y0 + (y1 - y0) * f64::from(i) / 5.0;
        s.push_str(&format!(
            "<text x=\"{}\" y=\"{}\" text-anchor=\"middle\">{x:.1}</text>\n<text x=\"{}\" y=\"{}\" text-anchor=\"end\">{y:.2}</text>\n",
            sx(x),
            h - m + 16.0,
            m - 6.0,
            sy(y) + 4.0
        ));
    }
    for (k, (label, colour, points)) in series.iter().enumerate() {
        let p: Vec<String> = points
            .iter()
            .map(|&(x, y)| format!("{:.1},{:.1}", sx(x), sy(y)))
            .collect();
        s.push_str(&format!(
            "<polyline points=\"{}\" fill=\"none\" stroke=\"{colour}\" stroke-width=\"2\"/>\n",
            p.join(" ")
        ));
        let ly = m + 16.0 * k as f64;
        s.push_str(&format!(
            "<line x1=\"{}\" y1=\"{ly}\" x2=\"{}\" y2=\"{ly}\" stroke=\"{colour}\" stroke-width=\"2\"/><text x=\"{}\" y=\"{}\">{label}</text>\n",
            w - m - 200.0,
            w - m - 175.0,
            w - m - 170.0,
            ly + 4.0
        ));
    }
    s.push_str("</svg>\n");
    std::fs::write(path, s).unwrap();
}
