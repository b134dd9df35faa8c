//! The servo's Bebop link against the real ARSDK3 peer `crossvs-bebop-emu` (a separate
//! process on free UDP/TCP ports): connect from `config/bebop.toml`, take off, a body-frame
//! velocity through the `VehicleLink` trait, then land. The motion is judged on the
//! emulator's ground-truth pose log, not on the link's own odometry.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crossvs_clock::monotonic_ns;
use crossvs_config::servo_config::ConfigFile;
use crossvs_servo::bebop_link::BebopVehicle;
use crossvs_servo_host::{LinkError, VehicleLink};
use shm_schemas::{vehicle_flags, CommandFrame, VelocityCommand};

/// `target/debug/crossvs-bebop-emu`, built when missing.
fn emulator_binary() -> PathBuf {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| manifest.join("../../../target"));
    let bin = target.join("debug").join("crossvs-bebop-emu");
    if !bin.exists() {
        let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
        let ok = Command::new(cargo)
            .args(["build", "-p", "crossvs-bebop", "--bin", "crossvs-bebop-emu"])
            .current_dir(manifest)
            .status()
            .expect("run cargo build for the emulator")
            .success();
        assert!(
            ok,
            "cargo build -p crossvs-bebop --bin crossvs-bebop-emu failed"
        );
    }
    bin
}

/// The emulator process, killed on drop.
struct Emu {
    child: Child,
    tcp_port: u16,
}

impl Emu {
    fn start(pose_log: &Path, start_yaw_deg: f64) -> Self {
        let mut child = Command::new(emulator_binary())
            .args(["--bind", "127.0.0.1", "--tcp-port", "0", "--c2d-port", "0"])
            .args(["--start", "0", "0", "0"])
            .args(["--start-yaw-deg", &start_yaw_deg.to_string()])
            .arg("--pose-log")
            .arg(pose_log)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn crossvs-bebop-emu");
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .expect("the emulator's ready line");
        let tcp_port = line
            .split_whitespace()
            .find_map(|w| w.strip_prefix("tcp="))
            .and_then(|p| p.parse().ok())
            .unwrap_or_else(|| panic!("no tcp port in {line:?}"));
        Self { child, tcp_port }
    }
}

impl Drop for Emu {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The crate's example Bebop config, `config/bebop.toml`.
fn example_file() -> ConfigFile {
    ConfigFile::load(&config_dir().join("bebop.toml"))
        .unwrap()
        .0
}

/// [`example_file`] pointed at `emu`.
fn example_config(emu: &Emu) -> ConfigFile {
    let mut file = example_file();
    let b = file.link.bebop.as_mut().unwrap();
    b.arsdk.drone = ([127, 0, 0, 1], emu.tcp_port).into();
    b.arsdk.d2c_port = 0;
    file
}

/// Where the example configs are (their relative paths resolve from there).
fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config")
}

/// Ground-truth rows: (position NWU m, flying state).
fn read_pose_log(path: &Path) -> Vec<([f64; 3], String)> {
    let text = std::fs::read_to_string(path).expect("pose log");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).expect(n);
    let (x, st) = (col("x_m"), col("flying_state"));
    lines
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            if f.len() != header.len() {
                return None;
            }
            let n = |i: usize| f[i].parse::<f64>().ok();
            Some(([n(x)?, n(x + 1)?, n(x + 2)?], f[st].to_string()))
        })
        .collect()
}

/// Waits (up to 3 s) until the pose log's last row says `landed`: the client sees the
/// landed state in navdata before the emulator's 50 Hz log has written it.
fn wait_for_landed_row(path: &Path) {
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(3) {
        if read_pose_log(path).last().is_some_and(|r| r.1 == "landed") {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn the_servo_link_flies_the_emulator_in_the_commanded_direction() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("servo-bebop-emu");
    std::fs::create_dir_all(&dir).unwrap();
    let pose_log = dir.join(format!("pose-{}.csv", std::process::id()));
    let yaw0 = 30f64;
    let emu = Emu::start(&pose_log, yaw0);

    let file = example_config(&emu);
    let resolved = file.resolve(&config_dir()).unwrap();
    let bebop = resolved.bebop_link.as_ref().unwrap();

    let t0 = Instant::now();
    let mut vehicle = BebopVehicle::start(bebop, std::sync::Arc::new(crossvs_clock::Monotonic))
        .expect("connect and take off");
    let started = vehicle.state(monotonic_ns()).unwrap();
    assert_ne!(started.flags & vehicle_flags::FLYING, 0, "{started:?}");
    assert_ne!(started.flags & vehicle_flags::POSE_VALID, 0, "{started:?}");
    // The state is on the servo's clock: not in the future, and fresh.
    let now = monotonic_ns();
    assert!(started.time_ns <= now && now - started.time_ns < 1_000_000_000);

    // A camera-frame twist is refused by the link.
    let mut cmd = VelocityCommand {
        time_ns: now,
        frame: CommandFrame::Camera.code(),
        hold: 0,
        linear_m_s: [0.0, 0.0, 0.5],
        angular_rad_s: [0.0; 3],
    };
    assert!(matches!(vehicle.send(&cmd), Err(LinkError::Refused(_))));

    // 0.5 m/s forward and 0.2 m/s left in the body frame for 2.5 s, at the servo's 25 Hz.
    let (vx, vy) = (0.5, 0.2);
    cmd.frame = CommandFrame::Body.code();
    cmd.linear_m_s = [vx, vy, 0.0];
    let move_start = Instant::now();
    let (mut sent, mut delivered) = (0u32, 0u32);
    while move_start.elapsed() < Duration::from_millis(2500) {
        let now = monotonic_ns();
        vehicle.state(now).unwrap();
        // The previous command (40 ms ago, PCMD every 25 ms) has left in a PCMD since.
        if let Some(d) = vehicle.last_delivery() {
            assert!(
                d.command_time_ns <= d.sent_ns && d.sent_ns <= now,
                "{d:?} at {now}"
            );
            if d.command_time_ns == cmd.time_ns {
                delivered += 1;
            }
        }
        cmd.time_ns = now;
        vehicle.send(&cmd).unwrap();
        sent += 1;
        std::thread::sleep(Duration::from_millis(40));
    }
    // Every command outlives a PCMD period; allow for a loaded machine's late wake-ups.
    assert!(
        delivered * 2 >= sent,
        "{delivered} of {sent} commands reached a PCMD"
    );
    vehicle.hold(monotonic_ns()).unwrap();
    std::thread::sleep(Duration::from_millis(1000));
    let moved = vehicle.state(monotonic_ns()).unwrap();
    vehicle.finish().expect("land");
    let elapsed = t0.elapsed();
    wait_for_landed_row(&pose_log);
    drop(emu);

    let rows = read_pose_log(&pose_log);
    let first_hover = rows
        .iter()
        .position(|r| r.1 == "hovering")
        .expect("hovering in the log");
    let landing = rows
        .iter()
        .position(|r| r.1 == "landing")
        .expect("landing in the log");
    assert_eq!(rows.last().unwrap().1, "landed", "ends landed");
    let (p0, p1) = (rows[first_hover].0, rows[landing].0);
    let d = [p1[0] - p0[0], p1[1] - p0[1]];
    // World NWU; the heading is yaw0 counter-clockwise from north.
    let (c, s) = (yaw0.to_radians().cos(), yaw0.to_radians().sin());
    let forward = d[0] * c + d[1] * s;
    let left = -d[0] * s + d[1] * c;
    eprintln!(
        "true displacement: forward {forward:.3} m, left {left:.3} m, up {:.3} m; \
         odometry x {:.3} y {:.3}; {:.1} s in all",
        p1[2] - p0[2],
        moved.position_m[0] - started.position_m[0],
        moved.position_m[1] - started.position_m[1],
        elapsed.as_secs_f64()
    );
    // 2.5 s at (0.5, 0.2) m/s is (1.25, 0.5) m without lag and braking; the drone's tilt
    // lag and braking take some of it. The direction must be the commanded one.
    assert!(forward > 0.7 && forward < 2.0, "forward {forward}");
    assert!(left > 0.2 && left < 0.9, "left {left}");
    let angle = left.atan2(forward).to_degrees();
    let commanded = vy.atan2(vx).to_degrees();
    assert!((angle - commanded).abs() < 10.0, "{angle} vs {commanded}");
    assert!((p1[2] - p0[2]).abs() < 0.2, "altitude held");
    // The link's own odometry (FLU at take-off) agrees with the truth.
    let odom = [
        moved.position_m[0] - started.position_m[0],
        moved.position_m[1] - started.position_m[1],
    ];
    assert!((odom[0] - forward).abs() < 0.3, "{odom:?} vs {forward}");
    assert!((odom[1] - left).abs() < 0.3, "{odom:?} vs {left}");
    std::fs::remove_file(&pose_log).ok();
}

#[test]
fn the_link_climbs_to_the_start_altitude_before_the_servo_starts() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("servo-bebop-climb");
    std::fs::create_dir_all(&dir).unwrap();
    let pose_log = dir.join(format!("pose-{}.csv", std::process::id()));
    let emu = Emu::start(&pose_log, 0.0);
    let mut file = example_config(&emu);
    let target_m = 2.5;
    file.link.bebop.as_mut().unwrap().climb_to_m = Some(target_m);
    let resolved = file.resolve(&config_dir()).unwrap();
    let bebop = resolved.bebop_link.as_ref().unwrap();
    assert_eq!(bebop.climb_to_m, Some(target_m));

    let t0 = Instant::now();
    let mut vehicle = BebopVehicle::start(bebop, std::sync::Arc::new(crossvs_clock::Monotonic))
        .expect("connect, take off and climb");
    let climbed_s = t0.elapsed().as_secs_f64();
    let odometry = vehicle.state(monotonic_ns()).unwrap();
    // Hovering there: the truth half a second later is where the start left it.
    std::thread::sleep(Duration::from_millis(500));
    let rows = read_pose_log(&pose_log);
    let at_start = rows.last().expect("pose rows").0;
    vehicle.finish().expect("land");
    wait_for_landed_row(&pose_log);
    drop(emu);
    eprintln!(
        "climbed to {:.3} m (true) / {:.3} m (odometry) in {climbed_s:.1} s, drift {:.3} m",
        at_start[2],
        odometry.position_m[2],
        at_start[0].hypot(at_start[1])
    );
    assert!(
        (at_start[2] - target_m).abs() < 0.15,
        "true altitude {}",
        at_start[2]
    );
    assert!(
        (odometry.position_m[2] - target_m).abs() < 0.15,
        "{odometry:?}"
    );
    assert!(
        at_start[0].hypot(at_start[1]) < 0.1,
        "straight up: {at_start:?}"
    );

    // A start altitude at the link's own ceiling could never be reached: refused.
    let mut file = example_file();
    let b = file.link.bebop.as_mut().unwrap();
    b.climb_to_m = Some(b.arsdk.safety.max_altitude_m);
    let e = file.resolve(&config_dir()).unwrap_err().to_string();
    assert!(e.contains("link.bebop.climb_to_m"), "{e}");
    std::fs::remove_file(&pose_log).ok();
}

#[test]
fn servo_run_takes_off_holds_and_lands_on_sigint() {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("servo-bebop-emu");
    std::fs::create_dir_all(&dir).unwrap();
    let id = std::process::id();
    let pose_log = dir.join(format!("run-pose-{id}.csv"));
    let emu = Emu::start(&pose_log, 0.0);

    // Without real-time privileges.
    let mut file = example_config(&emu);
    file.realtime.fifo_priority = None;
    file.realtime.lock_memory = false;
    file.log.path = None;
    let config = dir.join(format!("bebop-{id}.toml"));
    std::fs::write(&config, file.to_toml().unwrap()).unwrap();
    let flight_log = dir.join(format!("flight-{id}.mcap"));

    let mut servo = Command::new(env!("CARGO_BIN_EXE_crossvs-servo"))
        .arg("run")
        .arg("--config")
        .arg(&config)
        .arg("--log")
        .arg(&flight_log)
        .args(["--prefix", &format!("crossvs/bebop-test-{id}")])
        .args(["--node-name", &format!("bebop-test-{id}")])
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn crossvs-servo");
    // Take-off is 2 s; then the loop runs (no keypoints: the core holds).
    let airborne = Instant::now();
    let mut hovered = false;
    while airborne.elapsed() < Duration::from_secs(8) && !hovered {
        std::thread::sleep(Duration::from_millis(100));
        if std::fs::metadata(&pose_log).is_ok() {
            hovered = read_pose_log(&pose_log).iter().any(|r| r.1 == "hovering");
        }
    }
    assert!(hovered, "the servo took off");
    std::thread::sleep(Duration::from_millis(1500));
    // SAFETY: kill(2) on our own child's pid.
    let rc = unsafe { libc::kill(servo.id() as libc::pid_t, libc::SIGINT) };
    assert_eq!(rc, 0);
    let t = Instant::now();
    let status = loop {
        if let Some(s) = servo.try_wait().unwrap() {
            break s;
        }
        if t.elapsed() > Duration::from_secs(15) {
            let _ = servo.kill();
            panic!("the servo did not finish after SIGINT");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    wait_for_landed_row(&pose_log);
    drop(emu);
    assert!(status.success(), "{status}");
    let rows = read_pose_log(&pose_log);
    let states: Vec<&str> = rows.iter().fold(Vec::new(), |mut v, r| {
        if v.last() != Some(&r.1.as_str()) {
            v.push(r.1.as_str());
        }
        v
    });
    assert_eq!(
        states,
        ["landed", "takingoff", "hovering", "landing", "landed"],
        "no motion commanded without keypoints, then landed"
    );
    // Without keypoints the core holds: the drone stayed where it took off.
    let hover: Vec<[f64; 3]> = rows
        .iter()
        .filter(|r| r.1 == "hovering")
        .map(|r| r.0)
        .collect();
    let (a, z) = (hover[0], hover[hover.len() - 1]);
    assert!(
        ((z[0] - a[0]).powi(2) + (z[1] - a[1]).powi(2)).sqrt() < 0.05,
        "{a:?} -> {z:?}"
    );
    assert!(std::fs::metadata(&flight_log).unwrap().len() > 0);
    for f in [&pose_log, &config, &flight_log] {
        std::fs::remove_file(f).ok();
    }
}
