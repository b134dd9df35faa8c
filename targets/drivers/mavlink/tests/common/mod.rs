//! Test helpers: the emulator binary as a child process, its truth log, a scripted
//! MAVLink peer on a loopback socket, and the Python peers (pymavlink, MAVSDK).
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossvs_config::mavlink::{
    AutopilotKind, MavlinkLinkConfig, MavlinkLinkToml, MavlinkSigningToml,
};
use crossvs_mavlink::codec::{Decoder, Encoder, Frame, MavMessage, SigningKey};

/// A fresh temporary path for a test artefact.
pub fn temp_path(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("mavlink-tests");
    std::fs::create_dir_all(&dir).unwrap();
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos();
    dir.join(format!("{name}-{}-{nanos}", std::process::id()))
}

/// A key file with `byte` repeated, as 64 hex digits.
pub fn key_file(byte: u8) -> PathBuf {
    let p = temp_path("key");
    std::fs::write(&p, format!("{byte:02x}").repeat(32) + "\n").unwrap();
    p
}

/// A running `crossvs-mavlink-emu`.
pub struct Emu {
    child: Option<Child>,
    /// Its UDP port on 127.0.0.1.
    pub port: u16,
    /// Its truth log.
    pub truth_log: PathBuf,
}

impl Emu {
    /// Starts the emulator on a free port with `extra` arguments and a truth log; waits
    /// for its ready line.
    pub fn start(extra: &[&str]) -> Self {
        let truth_log = temp_path("truth.jsonl");
        let mut child = Command::new(env!("CARGO_BIN_EXE_crossvs-mavlink-emu"))
            .args(["--port", "0", "--truth-log"])
            .arg(&truth_log)
            .args(extra)
            .env("RUST_LOG", "info")
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn crossvs-mavlink-emu");
        let stdout = child.stdout.take().unwrap();
        let mut line = String::new();
        BufReader::new(stdout)
            .read_line(&mut line)
            .expect("ready line");
        let port = line
            .split_whitespace()
            .find_map(|w| w.strip_prefix("udp="))
            .and_then(|p| p.parse().ok())
            .unwrap_or_else(|| panic!("no ready line: {line:?}"));
        Self {
            child: Some(child),
            port,
            truth_log,
        }
    }

    /// Its address.
    pub fn addr(&self) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], self.port))
    }

    /// Sends a signal (`-USR1`: the radio switch).
    pub fn signal(&self, sig: &str) {
        let pid = self.child.as_ref().expect("running").id();
        let ok = Command::new("kill")
            .args([sig, &pid.to_string()])
            .status()
            .expect("kill")
            .success();
        assert!(ok, "kill {sig} {pid}");
    }

    /// The latest truth record.
    pub fn truth(&self) -> Truth {
        read_truth(&self.truth_log).pop().expect("a truth record")
    }

    /// Waits until the latest truth record satisfies `pred`; the record, or a panic
    /// naming `what`.
    pub fn wait_truth(
        &self,
        what: &str,
        timeout: Duration,
        pred: impl Fn(&Truth) -> bool,
    ) -> Truth {
        let t0 = Instant::now();
        loop {
            if let Some(t) = read_truth(&self.truth_log).pop() {
                if pred(&t) {
                    return t;
                }
                if t0.elapsed() > timeout {
                    panic!("{what}: not within {timeout:?}; last {t:?}");
                }
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Emu {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// One truth-log record.
#[derive(Clone, Debug, PartialEq)]
pub struct Truth {
    /// CLOCK_MONOTONIC, ns.
    pub mono_ns: u64,
    /// World NWU, m.
    pub position_m: [f64; 3],
    /// World NWU, m/s.
    pub velocity_m_s: [f64; 3],
    /// FLU yaw, rad.
    pub yaw_rad: f64,
    /// Yaw rate, rad/s.
    pub yaw_rate_rad_s: f64,
    /// The flight model's state.
    pub flying_state: String,
    /// The mode's name.
    pub mode: String,
    /// Armed.
    pub armed: bool,
    /// The radio is on.
    pub radio: bool,
    /// Counters by name.
    pub counts: serde_json::Map<String, serde_json::Value>,
}

impl Truth {
    /// A counter.
    pub fn count(&self, name: &str) -> u64 {
        self.counts[name].as_u64().unwrap()
    }

    /// Velocity in the heading frame (FLU: forward, left, up).
    pub fn heading_velocity(&self) -> [f64; 3] {
        let (s, c) = self.yaw_rad.sin_cos();
        let v = self.velocity_m_s;
        [c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]]
    }
}

/// Every complete record of a truth log.
pub fn read_truth(path: &Path) -> Vec<Truth> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    text.lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .map(|v| {
            let a3 = |k: &str| -> [f64; 3] {
                let a = v[k].as_array().unwrap();
                [
                    a[0].as_f64().unwrap(),
                    a[1].as_f64().unwrap(),
                    a[2].as_f64().unwrap(),
                ]
            };
            Truth {
                mono_ns: v["mono_ns"].as_u64().unwrap(),
                position_m: a3("position_m"),
                velocity_m_s: a3("velocity_m_s"),
                yaw_rad: v["yaw_rad"].as_f64().unwrap(),
                yaw_rate_rad_s: v["yaw_rate_rad_s"].as_f64().unwrap(),
                flying_state: v["flying_state"].as_str().unwrap().to_string(),
                mode: v["mode"].as_str().unwrap().to_string(),
                armed: v["armed"].as_bool().unwrap(),
                radio: v["radio"].as_bool().unwrap(),
                counts: v["counts"].as_object().unwrap().clone(),
            }
        })
        .collect()
}

/// A link config for a vehicle at `addr`, edited by `edit`.
pub fn link_config(addr: SocketAddr, edit: impl FnOnce(&mut MavlinkLinkToml)) -> MavlinkLinkConfig {
    let mut t = MavlinkLinkToml {
        connection: format!("udpout:{addr}"),
        autopilot: AutopilotKind::Auto,
        connect_timeout_s: 5.0,
        ..MavlinkLinkToml::default()
    };
    edit(&mut t);
    t.resolve("link.mavlink", 300_000_000).unwrap()
}

/// Signing with the key file of `byte`.
pub fn signing(byte: u8) -> MavlinkSigningToml {
    MavlinkSigningToml {
        key_file: key_file(byte).display().to_string(),
        link_id: 1,
        allow_unsigned: false,
    }
}

/// Sends `v` (FLU body velocity, yaw rate) through the servo's interface at 30 Hz for
/// `seconds`, reading the state at each command as the servo does.
pub fn fly(vehicle: &mut crossvs_mavlink::vehicle::MavlinkVehicle, v: [f64; 4], seconds: f64) {
    use crossvs_servo_host::VehicleLink;
    use shm_schemas::{CommandFrame, VelocityCommand};
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < seconds {
        let now = crossvs_clock::monotonic_ns();
        let c = VelocityCommand::new(
            now,
            CommandFrame::Body,
            [v[0], v[1], v[2]],
            [0.0, 0.0, v[3]],
        );
        vehicle.send(&c).expect("send");
        let _ = vehicle.state(now);
        std::thread::sleep(Duration::from_millis(33));
    }
}

/// The monotonic clock, shared.
pub fn clock() -> Arc<dyn crossvs_clock::Clock> {
    Arc::new(crossvs_clock::Monotonic)
}

/// A scripted vehicle on a loopback socket: sends what the test says, reads what the
/// link sends.
pub struct Peer {
    pub socket: UdpSocket,
    pub encoder: Encoder,
    pub decoder: Decoder,
    pub link: Option<SocketAddr>,
}

impl Peer {
    /// A peer as system 1, component 1.
    pub fn new(signing: Option<SigningKey>) -> Self {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        Self {
            socket,
            encoder: Encoder::new(1, 1, signing),
            decoder: Decoder::new(signing),
            link: None,
        }
    }

    /// Its address.
    pub fn addr(&self) -> SocketAddr {
        self.socket.local_addr().unwrap()
    }

    /// Sends `m` to the link.
    pub fn send(&mut self, m: &MavMessage) {
        let mut b = Vec::new();
        self.encoder.encode(m, &mut b);
        self.send_raw(&b);
    }

    /// Sends bytes to the link.
    pub fn send_raw(&self, b: &[u8]) {
        self.socket
            .send_to(b, self.link.expect("the link's address"))
            .unwrap();
    }

    /// Frames received within `timeout` until `pred` matched one; that frame.
    pub fn recv_until(
        &mut self,
        timeout: Duration,
        mut pred: impl FnMut(&Frame) -> bool,
    ) -> Option<Frame> {
        let t0 = Instant::now();
        let mut buf = [0u8; 65_536];
        let mut frames = Vec::new();
        while t0.elapsed() < timeout {
            if let Ok((n, from)) = self.socket.recv_from(&mut buf) {
                self.link = Some(from);
                frames.clear();
                self.decoder.datagram(&buf[..n], &mut frames);
                if let Some(f) = frames.iter().find(|f| pred(f)) {
                    return Some(f.clone());
                }
            }
        }
        None
    }
}

/// A Python with `mavsdk` and `pymavlink`: `$CROSSVS_PYTHON` (scripts/setup.sh) when it
/// has them, else a venv under target/ filled on first use (`pip install mavsdk
/// pymavlink`; it fails, never skips, when PyPI cannot be reached).
pub fn python() -> PathBuf {
    let ready = |py: &Path| {
        Command::new(py)
            .args(["-c", "import mavsdk, pymavlink.dialects.v20.ardupilotmega"])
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
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../target/mavlink-venv");
    let py = dir.join("bin/python");
    if ready(&py) {
        return py;
    }
    let ok = Command::new("python3")
        .args(["-m", "venv"])
        .arg(&dir)
        .status()
        .expect("python3 is needed for the MAVLink interop tests")
        .success();
    assert!(ok, "python3 -m venv {} failed", dir.display());
    let out = Command::new(dir.join("bin/pip"))
        .args([
            "install",
            "--disable-pip-version-check",
            "mavsdk",
            "pymavlink",
        ])
        .output()
        .expect("run pip");
    assert!(
        out.status.success(),
        "pip install mavsdk pymavlink failed (is PyPI reachable?):\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    py
}

/// Runs `tests/python/<script>` with `args`; its exit status and its `key=value` lines.
pub fn run_python(
    script: &str,
    args: &[String],
    timeout: Duration,
) -> (std::process::ExitStatus, Vec<String>) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/python")
        .join(script);
    let mut child = Command::new(python())
        .arg("-u")
        .arg(path)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn python");
    let stdout = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
            .inspect(|l| println!("{l}"))
            .collect::<Vec<_>>()
    });
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > timeout {
            let _ = child.kill();
            break child.wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    (status, reader.join().unwrap())
}

/// One datagram a [`Tap`] passed on.
#[derive(Clone, Debug)]
pub struct Captured {
    /// CLOCK_MONOTONIC when it passed, ns.
    pub mono_ns: u64,
    /// From the link to the vehicle (else the vehicle's reply).
    pub from_link: bool,
    /// Its bytes, as sent.
    pub bytes: Vec<u8>,
}

/// A UDP tap between the link and the vehicle on 127.0.0.1: the link sends to the tap
/// (`udpout:<tap>`), the tap passes each datagram on to the vehicle and the vehicle's to
/// the link, recording every one as it went.
pub struct Tap {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Vec<Captured>>>,
}

impl Tap {
    /// A tap in front of the vehicle at `vehicle`.
    pub fn new(vehicle: SocketAddr) -> Self {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket
            .set_read_timeout(Some(Duration::from_millis(10)))
            .unwrap();
        let addr = socket.local_addr().unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let stopped = Arc::clone(&stop);
        let thread = std::thread::spawn(move || {
            let mut captured = Vec::new();
            let mut link: Option<SocketAddr> = None;
            let mut buf = vec![0u8; 65_536];
            while !stopped.load(Ordering::Relaxed) {
                let Ok((n, from)) = socket.recv_from(&mut buf) else {
                    continue;
                };
                let from_link = from != vehicle;
                let to = if from_link {
                    link = Some(from);
                    vehicle
                } else {
                    match link {
                        Some(l) => l,
                        None => continue,
                    }
                };
                captured.push(Captured {
                    mono_ns: crossvs_clock::monotonic_ns(),
                    from_link,
                    bytes: buf[..n].to_vec(),
                });
                let _ = socket.send_to(&buf[..n], to);
            }
            captured
        });
        Self {
            addr,
            stop,
            thread: Some(thread),
        }
    }

    /// Where the link sends.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Stops passing datagrams on; what passed, in order.
    pub fn finish(mut self) -> Vec<Captured> {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap()
    }
}

impl Drop for Tap {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Writes a capture as JSON lines `{"dir": "link" | "vehicle", "mono_ns", "hex"}`.
pub fn write_capture(path: &Path, captured: &[Captured]) {
    let mut text = String::new();
    for c in captured {
        let hex: String = c.bytes.iter().map(|b| format!("{b:02x}")).collect();
        text += &format!(
            "{{\"dir\":\"{}\",\"mono_ns\":{},\"hex\":\"{hex}\"}}\n",
            if c.from_link { "link" } else { "vehicle" },
            c.mono_ns
        );
    }
    std::fs::write(path, text).unwrap();
}

/// The `key=value` pairs of a `RESULT` line whose first word is `first` (or whose first
/// pair's key is `first`).
pub fn result_line(
    lines: &[String],
    first: &str,
) -> Option<std::collections::HashMap<String, String>> {
    lines.iter().find_map(|l| {
        let rest = l.strip_prefix("RESULT ")?;
        let mut words = rest.split_whitespace();
        let head = words.next()?;
        let matches = head == first || head.split('=').next() == Some(first);
        matches.then(|| {
            rest.split_whitespace()
                .filter_map(|w| w.split_once('='))
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect()
        })
    })
}
