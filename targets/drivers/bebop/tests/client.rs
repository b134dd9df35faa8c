//! The project's own client (`BebopLink`) against the emulator process: take-off,
//! velocity step responses measured on the emulator's ground truth, landing, and link
//! loss (emulator paused then resumed, killed then restarted).

mod common;

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::{read_log, state_sequence, temp_path, wait_until, Emu, Row};
use crossvs_bebop::client::{BebopLink, Setting};
use crossvs_bebop::convert::rotate_z;
use crossvs_bebop::message::FlyingState;
use crossvs_config::bebop::BebopConfig;
use shm_schemas::{vehicle_flags, CommandFrame, VelocityCommand};

fn config(emu: &Emu) -> BebopConfig {
    let mut c = BebopConfig::for_drone(SocketAddr::from(([127, 0, 0, 1], emu.tcp_port)));
    c.d2c_port = 0;
    c.settings.max_tilt_deg = 12.0;
    c
}

/// Sends the shared set-point at 25 Hz, as the servo would.
struct Commander {
    setpoint: Arc<Mutex<Option<[f64; 4]>>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Commander {
    fn start(link: Arc<BebopLink>) -> Self {
        let setpoint = Arc::new(Mutex::new(None::<[f64; 4]>));
        let stop = Arc::new(AtomicBool::new(false));
        let (sp, st) = (Arc::clone(&setpoint), Arc::clone(&stop));
        let thread = std::thread::spawn(move || {
            let mut k = 0u64;
            while !st.load(Ordering::Relaxed) {
                if let Some(v) = *sp.lock().unwrap() {
                    let cmd = VelocityCommand {
                        time_ns: k,
                        frame: CommandFrame::Body.code(),
                        hold: 0,
                        linear_m_s: [v[0], v[1], v[2]],
                        angular_rad_s: [0.0, 0.0, v[3]],
                    };
                    link.send(&cmd).unwrap();
                }
                k += 1;
                std::thread::sleep(Duration::from_millis(40));
            }
        });
        Self {
            setpoint,
            stop,
            thread: Some(thread),
        }
    }

    fn set(&self, v: Option<[f64; 4]>) {
        *self.setpoint.lock().unwrap() = v;
    }
}

impl Drop for Commander {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Settling time (last exit from a 5 % band, from the step start) and overshoot of the
/// true velocity along `axis` of the heading frame (0 forward, 1 left, 2 up).
fn step_metrics(rows: &[Row], t0: f64, t1: f64, axis: usize, target: f64) -> (f64, f64, f64) {
    let seg: Vec<(f64, f64)> = rows
        .iter()
        .filter(|r| r.t_s >= t0 && r.t_s < t1)
        .map(|r| (r.t_s - t0, rotate_z(r.vel, -r.yaw)[axis]))
        .collect();
    assert!(seg.len() > 20, "too few pose samples in the step");
    let band = 0.05 * target.abs();
    let settle = seg
        .iter()
        .rev()
        .find(|(_, v)| (v - target).abs() > band)
        .map_or(0.0, |(t, _)| *t);
    let peak = seg
        .iter()
        .map(|(_, v)| v * target.signum())
        .fold(f64::MIN, f64::max);
    let overshoot = ((peak - target.abs()) / target.abs()).max(0.0);
    let last = seg.last().unwrap().1;
    (settle, overshoot, last)
}

#[test]
fn client_takes_off_tracks_velocity_steps_and_lands() {
    let log = temp_path("client-steps.csv");
    let heading_deg = 45.0f64;
    let emu = Emu::start(0, 0, &log, &["--start-yaw-deg", &heading_deg.to_string()]);
    let link = Arc::new(BebopLink::connect(config(&emu)).expect("connect"));
    let st = link.status();
    assert_eq!(
        st.settings[Setting::MaxTilt as usize].unwrap().current,
        12.0
    );
    assert_eq!(st.flying_state, Some(FlyingState::Landed));
    assert!(st.battery_pct.is_some());

    link.take_off().unwrap();
    link.wait_for(Duration::from_secs(6), |s| s == FlyingState::Hovering)
        .expect("hovering after take-off");
    let cmd = Commander::start(Arc::clone(&link));
    let t_emu = |rows: &[Row]| rows.last().unwrap().t_s;

    // (set-point, hold time, axis, target) per step.
    let steps: [([f64; 4], f64, usize, f64); 3] = [
        ([1.0, 0.0, 0.0, 0.0], 5.0, 0, 1.0),
        ([0.0, -0.8, 0.0, 0.0], 5.0, 1, -0.8),
        ([0.0, 0.0, 0.5, 0.0], 2.5, 2, 0.5),
    ];
    let mut windows = Vec::new();
    for (sp, hold, axis, target) in steps {
        cmd.set(Some([0.0; 4]));
        std::thread::sleep(Duration::from_millis(2500));
        let t0 = t_emu(&read_log(&log));
        cmd.set(Some(sp));
        std::thread::sleep(Duration::from_secs_f64(hold));
        let t1 = t_emu(&read_log(&log));
        windows.push((t0, t1, axis, target));
    }
    // Yaw-rate step: 0.5 rad/s counter-clockwise.
    cmd.set(Some([0.0, 0.0, 0.0, 0.5]));
    std::thread::sleep(Duration::from_secs(2));
    let yaw_rate_state = link.state();
    // The servo goes silent: within 200 ms (+ one PCMD period) the link sends hover.
    cmd.set(None);
    std::thread::sleep(Duration::from_millis(260));
    assert!(
        link.status().last_pcmd.is_hover(),
        "{:?}",
        link.status().last_pcmd
    );
    std::thread::sleep(Duration::from_millis(1500));
    let st = link.state();
    assert!(st.flags & vehicle_flags::FLYING != 0 && st.flags & vehicle_flags::LINK_UP != 0);
    drop(cmd);

    link.land().unwrap();
    link.wait_for(Duration::from_secs(10), |s| s == FlyingState::Landed)
        .expect("landed");
    std::thread::sleep(Duration::from_millis(100));
    let rows = read_log(&log);

    let names = ["forward 1.0 m/s", "right 0.8 m/s", "up 0.5 m/s"];
    for ((t0, t1, axis, target), name) in windows.iter().zip(names) {
        let (settle, overshoot, last) = step_metrics(&rows, *t0, *t1, *axis, *target);
        println!(
            "step {name}: settling (5 %) {settle:.2} s, overshoot {:.1} %, final {last:.3} m/s",
            overshoot * 100.0
        );
        assert!(
            (last - target).abs() < 0.05 * target.abs(),
            "{name}: final {last}"
        );
        assert!(overshoot < 0.15, "{name}: overshoot {overshoot}");
        assert!(settle < 3.0, "{name}: settling {settle}");
    }
    // Yaw rate: the yaw advanced counter-clockwise; the odometry saw it too.
    let q = yaw_rate_state.orientation_wxyz;
    let yaw_odom =
        (2.0 * (q[0] * q[3] + q[1] * q[2])).atan2(1.0 - 2.0 * (q[2] * q[2] + q[3] * q[3]));
    println!("yaw in odometry after the yaw-rate step: {yaw_odom:.2} rad");
    assert!(yaw_odom > 0.5, "{yaw_odom}");

    // The states seen by the emulator.
    let states = state_sequence(&rows);
    println!("emulator states: {states:?}");
    assert_eq!(states.first().map(String::as_str), Some("landed"));
    assert_eq!(states.last().map(String::as_str), Some("landed"));
    assert!(states.iter().any(|s| s == "takingoff") && states.iter().any(|s| s == "landing"));
    // The client's odometry against the ground truth: odometry is FLU at take-off, so
    // the true displacement rotated by -heading should match the dead-reckoned one.
    let take_off_row = rows.iter().find(|r| r.state == "takingoff").unwrap();
    let last = rows.last().unwrap();
    let d = rotate_z(
        [
            last.pos[0] - take_off_row.pos[0],
            last.pos[1] - take_off_row.pos[1],
            0.0,
        ],
        -heading_deg.to_radians(),
    );
    let odo = link.state().position_m;
    let err = (odo[0] - d[0]).hypot(odo[1] - d[1]);
    let dist = d[0].hypot(d[1]);
    println!(
        "true displacement ({:.2}, {:.2}) m, odometry ({:.2}, {:.2}) m, error {err:.2} m",
        d[0], d[1], odo[0], odo[1]
    );
    assert!(
        dist > 4.0 && err < 0.15 * dist,
        "odometry error {err:.2} m over {dist:.2} m"
    );

    // Keep the trace for the README figure (docs/step_response.svg is a copy).
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"));
    let out = dir.join("bebop-step-response.csv");
    let (t0, t1, _, _) = windows[0];
    let mut csv = String::from("t_s,forward_m_s,left_m_s\n");
    let mut fwd = Vec::new();
    let mut left = Vec::new();
    for r in rows.iter().filter(|r| r.t_s >= t0 - 0.5 && r.t_s < t1) {
        let v = rotate_z(r.vel, -r.yaw);
        csv.push_str(&format!("{:.3},{:.4},{:.4}\n", r.t_s - t0, v[0], v[1]));
        fwd.push((r.t_s - t0, v[0]));
        left.push((r.t_s - t0, v[1]));
    }
    std::fs::write(&out, csv).unwrap();
    common::write_svg(
        &dir.join("bebop-step-response.svg"),
        "BebopLink velocity step 0 -> 1.0 m/s forward (emulator ground truth, 5 Hz navdata)",
        "time since the step, s",
        "velocity in the heading frame, m/s",
        &[
            ("forward (commanded 1.0)", "#1f77b4", fwd),
            ("left (commanded 0)", "#ff7f0e", left),
        ],
        1.0,
    );
    println!("forward step trace: {}", out.display());
}

#[test]
fn client_hovers_through_link_loss_and_reconnects() {
    let log = temp_path("client-linkloss.csv");
    let mut emu = Emu::start(0, 0, &log, &[]);
    let (tcp, udp) = (emu.tcp_port, emu.udp_port);
    let link = Arc::new(BebopLink::connect(config(&emu)).expect("connect"));
    link.take_off().unwrap();
    link.wait_for(Duration::from_secs(6), |s| s == FlyingState::Hovering)
        .expect("hovering");
    let cmd = Commander::start(Arc::clone(&link));
    cmd.set(Some([0.5, 0.0, 0.0, 0.0]));
    std::thread::sleep(Duration::from_millis(1000));
    assert!(
        !link.status().last_pcmd.is_hover(),
        "flying forward before the loss"
    );

    // 1. Drop-out: the emulator freezes.
    emu.pause();
    let t_pause = Instant::now();
    assert!(
        wait_until(Duration::from_millis(1500), || !link.status().link_up),
        "link loss not detected"
    );
    let detect = t_pause.elapsed();
    println!(
        "pause: link loss detected after {:.0} ms",
        detect.as_secs_f64() * 1e3
    );
    for _ in 0..10 {
        let s = link.status();
        assert!(!s.link_up && s.last_pcmd.is_hover(), "{:?}", s.last_pcmd);
        std::thread::sleep(Duration::from_millis(50));
    }
    emu.resume();
    let t_resume = Instant::now();
    assert!(
        wait_until(Duration::from_secs(2), || link.status().link_up),
        "link not back within 2 s of the resume"
    );
    println!(
        "resume: link up after {:.0} ms",
        t_resume.elapsed().as_secs_f64() * 1e3
    );
    assert!(link
        .status()
        .flying_state
        .is_some_and(FlyingState::is_airborne));
    assert!(
        wait_until(Duration::from_millis(500), || !link
            .status()
            .last_pcmd
            .is_hover()),
        "tracking resumes"
    );

    // 2. Reboot: the emulator dies and comes back (landed, default settings).
    emu.kill();
    assert!(
        wait_until(Duration::from_millis(1500), || !link.status().link_up),
        "link loss not detected after the kill"
    );
    std::thread::sleep(Duration::from_millis(700));
    let s = link.status();
    assert!(!s.link_up && s.last_pcmd.is_hover());
    let reconnects = s.reconnects;
    let log2 = temp_path("client-linkloss-2.csv");
    let _emu2 = Emu::start(tcp, udp, &log2, &[]);
    let t_restart = Instant::now();
    assert!(
        wait_until(Duration::from_secs(2), || {
            let s = link.status();
            s.link_up && s.reconnects > reconnects
        }),
        "no reconnection within 2 s of the restart"
    );
    println!(
        "restart: reconnected after {:.0} ms",
        t_restart.elapsed().as_secs_f64() * 1e3
    );
    assert!(link.status().pcmd_active_while_down == 0);
    // The restarted drone is landed and got our settings again.
    assert!(wait_until(Duration::from_secs(2), || {
        read_log(&log2)
            .last()
            .is_some_and(|r| r.max_tilt_deg == 12.0 && r.controller)
    }));
    assert_eq!(
        link.wait_for(Duration::from_secs(2), |s| s == FlyingState::Landed)
            .unwrap(),
        FlyingState::Landed
    );
}

/// Of ten set-points 20 ms apart, how many left in a PCMD of their own within 20 ms (the
/// link's latest delivery carried exactly that set-point), with PCMDs every 100 ms.
fn set_points_delivered_at_once(pcmd_on_new_setpoint: bool) -> u32 {
    let log = temp_path(&format!("client-early-{pcmd_on_new_setpoint}.csv"));
    let emu = Emu::start(0, 0, &log, &[]);
    let mut c = config(&emu);
    c.pcmd_period_ms = 100;
    c.pcmd_on_new_setpoint = pcmd_on_new_setpoint;
    let link = BebopLink::connect(c).expect("connect");
    link.take_off().unwrap();
    link.wait_for(Duration::from_secs(6), |s| s == FlyingState::Hovering)
        .expect("hovering after take-off");
    let mut delivered = 0;
    for k in 1..=10u64 {
        let cmd = VelocityCommand {
            time_ns: k,
            frame: CommandFrame::Body.code(),
            hold: 0,
            linear_m_s: [0.0; 3],
            angular_rad_s: [0.0; 3],
        };
        link.send(&cmd).unwrap();
        std::thread::sleep(Duration::from_millis(20));
        if link.last_delivery().is_some_and(|d| d.command_time_ns == k) {
            delivered += 1;
        }
    }
    link.hold();
    link.land().unwrap();
    delivered
}

#[test]
fn new_set_points_leave_at_once_only_when_asked() {
    // Periodic only: a set-point reaches a PCMD within 20 ms when one happens to be due
    // (about one in five).
    let periodic = set_points_delivered_at_once(false);
    assert!(
        periodic <= 5,
        "{periodic} of 10 without pcmd_on_new_setpoint"
    );
    // Early PCMDs (at most one per 10 ms): every set-point leaves at once; allow for a
    // loaded machine's late wake-ups.
    let early = set_points_delivered_at_once(true);
    eprintln!("set-points in a PCMD within 20 ms: periodic {periodic}/10, early {early}/10");
    assert!(early >= 7, "{early} of 10 with pcmd_on_new_setpoint");
}

#[test]
fn a_second_controller_is_refused_as_busy() {
    let log = temp_path("client-busy.csv");
    let emu = Emu::start(0, 0, &log, &[]);
    let first = BebopLink::connect(config(&emu)).expect("first controller");
    let err = BebopLink::connect(config(&emu)).expect_err("second controller must be refused");
    match err {
        crossvs_bebop::client::BebopError::Handshake {
            source: crossvs_bebop::handshake::HandshakeError::Refused { status },
            ..
        } => assert_eq!(status, crossvs_bebop::handshake::STATUS_BUSY),
        other => panic!("unexpected error: {other}"),
    }
    assert!(first.status().link_up);
}

#[test]
fn safety_limits_geofence_ceiling_and_battery_floor() {
    let log = temp_path("client-safety.csv");
    let model = temp_path("model.toml");
    // 60 % per minute: 1 % a second.
    std::fs::write(&model, "battery_drain_pct_per_min = 60.0\n").unwrap();
    let emu = Emu::start(
        0,
        0,
        &log,
        &["--battery", "30", "--model", model.to_str().unwrap()],
    );
    let mut c = config(&emu);
    c.safety.geofence_radius_m = 2.0;
    c.safety.max_altitude_m = 1.6;
    c.safety.battery_floor_pct = 20.0;
    let link = Arc::new(BebopLink::connect(c).expect("connect"));
    link.take_off().unwrap();
    link.wait_for(Duration::from_secs(6), |s| s == FlyingState::Hovering)
        .expect("hovering");
    let cmd = Commander::start(Arc::clone(&link));
    // Forward and up, 1 m/s and 0.5 m/s, for as long as the battery lasts.
    cmd.set(Some([1.0, 0.0, 0.5, 0.0]));
    assert!(
        wait_until(Duration::from_secs(6), || link.status().limits.geofence),
        "geofence never acted"
    );
    assert!(
        wait_until(Duration::from_secs(20), || link.status().battery_landing),
        "battery floor never landed the drone"
    );
    link.wait_for(Duration::from_secs(10), |s| s == FlyingState::Landed)
        .expect("landed at the battery floor");
    drop(cmd);
    let rows = read_log(&log);
    let max_r = rows
        .iter()
        .map(|r| r.pos[0].hypot(r.pos[1]))
        .fold(0.0, f64::max);
    let max_z = rows.iter().map(|r| r.pos[2]).fold(0.0, f64::max);
    let landed_at = rows.iter().find(|r| r.state == "landing").unwrap();
    println!(
        "max distance {max_r:.2} m (fence 2.0), max altitude {max_z:.2} m (ceiling 1.6), landing began at battery {:.1} %",
        landed_at.battery
    );
    assert!(max_r > 1.8 && max_r < 2.1, "max distance {max_r:.2} m");
    assert!(max_z > 1.45 && max_z < 1.65, "max altitude {max_z:.2} m");
    assert!(
        landed_at.battery <= 20.5 && landed_at.battery > 18.0,
        "{}",
        landed_at.battery
    );
}

#[test]
fn connect_times_out_on_a_silent_drone() {
    // Accepts TCP but never answers the handshake.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let t0 = Instant::now();
    let err = BebopLink::connect_to(addr, Duration::from_millis(300)).expect_err("no answer");
    assert!(
        matches!(
            err,
            crossvs_bebop::client::BebopError::HandshakeTimeout {
                timeout_ms: 300,
                ..
            }
        ),
        "{err}"
    );
    assert!(t0.elapsed() < Duration::from_millis(1000));
    drop(listener);
    // Nothing listening: a typed I/O error, at once.
    let err = BebopLink::connect_to(addr, Duration::from_millis(300)).expect_err("refused");
    assert!(
        matches!(err, crossvs_bebop::client::BebopError::Io { .. }),
        "{err}"
    );
}
