//! Failsafes across processes through MAVLink 2 to `crossvs-mavlink-emu` as PX4: the
//! servo killed mid-flight (the stream stops; the autopilot's offboard-loss failsafe,
//! `COM_OF_LOSS_T` 1 s, holds; the flight log, cut by the kill, replays up to the cut), and
//! the vehicle's radio out for 3 s mid-flight (the failsafe holds, the servo sees the link
//! down and holds, the link comes back; the vehicle stays in Hold, which is not the servo's
//! to fly). Times to Hold and to hovering come from the emulator's truth log, on the
//! servo's clock; the measured figures are printed (`--nocapture`).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crossvs_clock::monotonic_ns;
use crossvs_tests::{
    binaries, link_outage, read_log_without_gaps, servo_config, spawn_keypoints, spawn_servo_run,
    temp_dir, unique_prefix, workspace_root, write_config, write_scenario, LinkOutage, Proc,
    TelemetryWatch,
};

/// Speed under which the vehicle counts as hovering, m/s.
const HOVER_SPEED_M_S: f64 = 0.1;

/// One record of the MAVLink emulator's truth log.
#[derive(Clone, Debug)]
struct Truth {
    mono_ns: u64,
    speed_m_s: f64,
    flying_state: String,
    mode: String,
    failsafes: u64,
}

fn read_truth(path: &Path) -> Vec<Truth> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    text.lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .map(|v| {
            let speed = v["velocity_m_s"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap().powi(2))
                .sum::<f64>()
                .sqrt();
            Truth {
                mono_ns: v["mono_ns"].as_u64().unwrap(),
                speed_m_s: speed,
                flying_state: v["flying_state"].as_str().unwrap().to_string(),
                mode: v["mode"].as_str().unwrap().to_string(),
                failsafes: v["counts"]["failsafes"].as_u64().unwrap(),
            }
        })
        .collect()
}

/// A flight of the fast scenario: the MAVLink emulator (PX4), `crossvs-servo run` with the
/// MAVLink link, the synthetic perception following the emulator's true pose.
struct Flight {
    dir: PathBuf,
    log: PathBuf,
    emulator: Proc,
    truth_log: PathBuf,
    servo: Proc,
    _perception: Proc,
    telemetry: TelemetryWatch,
}

impl Flight {
    fn start(test: &str) -> Self {
        let dir = temp_dir(test);
        let scenario = write_scenario(&dir, "");
        let prefix = unique_prefix(test);
        let file = crossvs_world::scenario::ScenarioFile::load(&scenario).unwrap();
        let resolved = file.resolve(&dir).unwrap();
        let truth_log = dir.join("emulator-truth.jsonl");
        let emulator_options = crossvs_sim::demo::MavlinkEmulator {
            binary: binaries().mavlink_emulator.clone(),
            autopilot: crossvs_sim::demo::EmulatedAutopilot::Px4,
        };
        let mut c = crossvs_sim::demo::mavlink_emulator_command(
            &emulator_options,
            &resolved,
            &format!("{prefix}/sim/ground_truth"),
        );
        c.arg("--truth-log").arg(&truth_log).env("RUST_LOG", "info");
        let emulator = Proc::spawn("crossvs-mavlink-emu", c, &dir.join("emulator.log"));
        let t0 = Instant::now();
        let port: u16 = loop {
            let port = emulator
                .output()
                .split_whitespace()
                .find_map(|w| w.strip_prefix("udp=").and_then(|p| p.parse().ok()));
            if let Some(p) = port {
                break p;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(15),
                "{}",
                emulator.output()
            );
            std::thread::sleep(Duration::from_millis(20));
        };
        let mut config = servo_config(&scenario, &prefix);
        let (demo, _) = crossvs_config::servo_config::ConfigFile::load(
            &workspace_root().join("targets/processes/servo/config/demo_mavlink_emu.toml"),
        )
        .unwrap();
        config.link = demo.link;
        let m = config.link.mavlink.as_mut().unwrap();
        m.connection = format!("udpout:127.0.0.1:{port}");
        m.on_exit = crossvs_config::servo_config::ExitAction::Hover;
        let start_altitude = resolved.vehicle.state(0).position_m[2];
        m.climb_to_m = (start_altitude >= 0.5).then_some(start_altitude);
        let config_path = write_config(&dir, "servo.toml", &config);
        let telemetry = TelemetryWatch::new(&prefix, test);
        let log = dir.join("flight.mcap");
        let servo = spawn_servo_run(&config_path, &log, test, &dir);
        let perception = spawn_keypoints(&scenario, &prefix, test, &dir);
        Self {
            dir,
            log,
            emulator,
            truth_log,
            servo,
            _perception: perception,
            telemetry,
        }
    }

    /// Waits until the vehicle, under servo control, moves at more than 0.15 m/s.
    fn wait_moving(&mut self) {
        let t = self
            .telemetry
            .wait_for(Duration::from_secs(90), crossvs_tests::servoing);
        assert!(
            t.is_some(),
            "the servo never servoed:\n{}\nemulator:\n{}",
            self.servo.output(),
            self.emulator.output()
        );
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(20) {
            let truth = read_truth(&self.truth_log);
            if truth
                .last()
                .is_some_and(|s| s.speed_m_s > 0.15 && s.mode == "OFFBOARD")
            {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        panic!("the vehicle never moved fast under servo control");
    }
}

/// After `t_ns`: when the vehicle entered Hold (the offboard-loss failsafe) and when it
/// hovered at under [`HOVER_SPEED_M_S`], in ns after `t_ns`; checks it stayed airborne
/// until `until_ns`.
fn hold_after(truth: &[Truth], t_ns: u64, until_ns: u64) -> (u64, u64) {
    let after: Vec<_> = truth
        .iter()
        .filter(|s| s.mono_ns >= t_ns && s.mono_ns <= until_ns)
        .collect();
    assert!(
        after.len() > 50,
        "{} truth records after the fault",
        after.len()
    );
    assert!(
        after.iter().all(|s| s.flying_state != "Landed"),
        "the vehicle left the air"
    );
    let hold = after
        .iter()
        .find(|s| s.mode == "AUTO_LOITER")
        .expect("the failsafe's Hold");
    let still = after
        .iter()
        .find(|s| s.mono_ns >= hold.mono_ns && s.speed_m_s < HOVER_SPEED_M_S)
        .expect("never slowed to a hover");
    assert_eq!(hold.failsafes, 1, "one offboard-loss failsafe");
    (hold.mono_ns - t_ns, still.mono_ns - t_ns)
}

#[test]
fn servo_killed_mid_flight_the_offboard_loss_failsafe_holds_and_the_cut_log_replays() {
    let mut f = Flight::start("faults-mavlink-servo-kill");
    f.wait_moving();
    f.telemetry.drain(|_| {});
    let last_published = f.telemetry.latest.expect("telemetry").tick;
    let t_kill = monotonic_ns();
    f.servo.signal(libc::SIGKILL);
    assert!(f.servo.wait_exit(Duration::from_secs(5)).is_some());
    std::thread::sleep(Duration::from_millis(4000));
    let until = monotonic_ns();
    let truth = read_truth(&f.truth_log);
    let (hold_ns, hover_ns) = hold_after(&truth, t_kill, until);
    // COM_OF_LOSS_T (1 s) after the last set-point, which left at most a tick before the
    // kill; braking from <= 1 m/s takes about a second.
    assert!(
        (900_000_000..1_300_000_000).contains(&hold_ns),
        "Hold after {hold_ns} ns"
    );
    assert!(hover_ns <= 3_000_000_000, "hovering after {hover_ns} ns");

    let log = read_log_without_gaps(&f.log);
    assert!(!log.end.is_complete(), "a killed servo's log is cut");
    let last_logged = log.records.last().unwrap().tick;
    assert!(
        last_logged + 25 >= last_published,
        "logged up to tick {last_logged}, published up to {last_published}"
    );
    let replayed = crossvs_tests::replay_with_binary(&f.log);
    assert_eq!(replayed.code, 0, "{replayed:?}");
    println!(
        "fault mavlink servo killed mid-flight: Hold (offboard-loss failsafe) {:.0} ms, speed < \
         {HOVER_SPEED_M_S} m/s {:.0} ms after the kill; log cut after {} records (ticks \
         0..={last_logged} without a gap, the last published tick {last_published}); replay: {}",
        hold_ns as f64 * 1e-6,
        hover_ns as f64 * 1e-6,
        log.records.len(),
        replayed.stderr.lines().next().unwrap_or("").trim()
    );
    let _ = std::fs::remove_dir_all(&f.dir);
}

#[test]
fn radio_lost_mid_flight_the_failsafe_holds_the_servo_holds_and_the_link_comes_back() {
    let mut f = Flight::start("faults-mavlink-radio");
    f.wait_moving();
    let t_off = monotonic_ns();
    f.emulator.signal(libc::SIGUSR1); // radio off
    std::thread::sleep(Duration::from_millis(3000));
    let t_on = monotonic_ns();
    f.emulator.signal(libc::SIGUSR1); // radio on
    std::thread::sleep(Duration::from_millis(3000));
    f.servo.signal(libc::SIGTERM);
    let status = f.servo.wait_exit(Duration::from_secs(30));
    let out = f.servo.output();
    let status = status.unwrap_or_else(|| panic!("the servo did not stop:\n{out}"));
    assert!(status.success(), "{status}:\n{out}");
    let (ticks, records, _) = crossvs_tests::servo_summary(&out).expect("summary");

    let truth = read_truth(&f.truth_log);
    let (hold_ns, hover_ns) = hold_after(&truth, t_off, t_on);
    assert!(
        (900_000_000..1_300_000_000).contains(&hold_ns),
        "Hold after {hold_ns} ns"
    );
    assert!(hover_ns <= 3_000_000_000, "hovering after {hover_ns} ns");

    let log = read_log_without_gaps(&f.log);
    assert!(log.end.is_complete(), "{}", log.end);
    assert_eq!((log.records.len() as u64, records), (ticks, ticks));
    let recs = &log.records;
    // Lost: the odometry older than state_timeout_s (0.2 s), then no heartbeat for 1.5 s
    // (the link down); every such tick holds.
    let LinkOutage { lost, back } = link_outage(recs, t_off, t_on);
    let reconnect_ns = back.now_ns - t_on;
    // Back, the vehicle is in Hold: not the servo's to fly, every tick holds.
    assert!(recs
        .iter()
        .filter(|r| r.now_ns >= back.now_ns)
        .all(|r| r.outputs.command.hold == 1));
    println!(
        "fault mavlink radio out 3 s mid-flight: Hold (offboard-loss failsafe) {:.0} ms, speed < \
         {HOVER_SPEED_M_S} m/s {:.0} ms after the loss; the servo's state failed {:.0} ms after \
         the loss (odometry older than 0.2 s; it held), the link back {:.0} ms after the radio, holding (the \
         vehicle in Hold); {ticks} ticks, {} records, 0 lost",
        hold_ns as f64 * 1e-6,
        hover_ns as f64 * 1e-6,
        (lost.now_ns - t_off) as f64 * 1e-6,
        reconnect_ns as f64 * 1e-6,
        recs.len()
    );
    let _ = std::fs::remove_dir_all(&f.dir);
}
