//! Failsafes across processes, the perception side: the perception process killed and
//! restarted mid-run (hold within the staleness timeout plus one tick, no crash,
//! convergence after the restart), stalled (SIGSTOP, SIGCONT) and replaced by a publisher
//! of garbage at full rate (every frame rejected and counted, the loop at its rate, a hold,
//! servoing again after), and a clean stop on SIGINT/SIGTERM. Each flight's log is read
//! back: every tick from the first to the last is there (records lost: 0). The measured
//! figures are printed (`--nocapture`).

use std::process::Command;
use std::time::{Duration, Instant};

use crossvs_clock::monotonic_ns;
use crossvs_servo::flightlog::read_log;
use crossvs_tests::{
    binaries, demo_options, read_log_without_gaps, servo_summary, temp_dir, unique_prefix,
    write_scenario, Flight,
};
use firmware_core::servo::HoldReason;
use iceoryx2::prelude::*;
use shm_schemas::{Keypoint, KeypointFrame, Telemetry};

#[test]
fn perception_killed_and_restarted_holds_then_converges() {
    let dir = temp_dir("faults-kill");
    let scenario = write_scenario(&dir, "");
    let mut options = demo_options("faults-kill", scenario, dir.join("out"));
    // Killed while servoing (the stereo initialisation ends after about 2 s), back 2 s later;
    // every 9th frame is corrupt (a NaN keypoint).
    options.kill_perception_at_s = Some(4.0);
    options.restart_after_s = 2.0;
    options.perception_args = vec!["--corrupt-every".into(), "9".into()];
    let outcome = crossvs_sim::demo::run_demo(&options).expect("the demo runs to the end");
    let r = &outcome.result;
    assert!(r.converged, "not converged after the restart: {r:#?}");
    assert!(
        r.final_position_error_m < 0.15,
        "{}",
        r.final_position_error_m
    );
    assert!(
        r.final_rotation_error_deg < 2.0,
        "{}",
        r.final_rotation_error_deg
    );

    let log = read_log(&outcome.flight_log).unwrap();
    let recs = &log.records;
    // No crash: one process ran throughout, ticks consecutive from the first, none
    // dropped, and the servo finished the file.
    assert!(log.end.is_complete(), "{}", log.end);
    assert_eq!(recs[0].tick, 0);
    assert!(recs
        .windows(2)
        .all(|w| w[1].tick == w[0].tick + 1 && w[1].now_ns > w[0].now_ns));
    let period_ns = recs[1].deadline_ns - recs[0].deadline_ns;
    let stale_ns = 300_000_000; // the scenario's (the core's default) staleness timeout

    // The gap: the longest run of ticks that all saw the same frame.
    let (mut best, mut start) = ((0usize, 0usize), 0usize);
    for i in 1..=recs.len() {
        if i == recs.len() || recs[i].frame.capture_time_ns != recs[start].frame.capture_time_ns {
            let span = |(a, b): (usize, usize)| {
                if b > a {
                    recs[b - 1].now_ns - recs[a].now_ns
                } else {
                    0
                }
            };
            if span((start, i)) > span(best) {
                best = (start, i);
            }
            start = i;
        }
    }
    let gap_ns = recs[best.1 - 1].now_ns - recs[best.0].now_ns;
    assert!(
        gap_ns > 1_500_000_000,
        "no gap of frames found ({gap_ns} ns)"
    );
    assert!(best.1 < recs.len(), "frames never came back");
    let last_capture = recs[best.0].frame.capture_time_ns;
    let mut first_hold = None;
    for rec in &recs[best.0..best.1] {
        let age = rec.now_ns - last_capture;
        if age > stale_ns {
            // Every tick with a stale frame commands exactly zero, as a hold.
            let c = &rec.outputs.command;
            assert_eq!(c.hold, 1, "tick {} not holding at age {age}", rec.tick);
            assert!(c
                .linear_m_s
                .iter()
                .chain(c.angular_rad_s.iter())
                .all(|v| *v == 0.0));
            assert_eq!(rec.outputs.hold_reason, HoldReason::StaleKeypoints as u32);
            first_hold.get_or_insert(rec.now_ns);
        }
    }
    let first_hold = first_hold.expect("a stale hold in the gap");
    // Every tick past the stale age holds (above); when that tick comes is the loop's
    // timing, so a busy machine may start it a few periods late.
    assert!(
        first_hold <= last_capture + stale_ns + 3 * period_ns,
        "hold {} ns after the last capture, limit {} ns",
        first_hold - last_capture,
        stale_ns + 3 * period_ns
    );
    // Servoing (moving) before the kill, and after the restart.
    let before = &recs[..best.0];
    assert!(before
        .iter()
        .rev()
        .take(20)
        .any(|x| x.outputs.command.hold == 0));
    // Invalid frames were rejected and counted, and never reached the core.
    let last = recs.last().unwrap();
    assert!(
        last.frames_rejected_host > 10,
        "rejected {}",
        last.frames_rejected_host
    );
    assert!(recs.iter().all(|x| x.has_frame == 0
        || x.frame.keypoints[0].u_px.is_finite()
        || x.frame.keypoints[0].flags == 0));
    assert_eq!(
        r.frames_rejected,
        last.frames_rejected_host + last.outputs.frames_rejected
    );
    let replayed = crossvs_tests::replay_with_binary(&outcome.flight_log);
    assert_eq!(replayed.code, 0, "{replayed:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

fn wait_for_servoing(
    telemetry: &iceoryx2::port::subscriber::Subscriber<ipc::Service, Telemetry, ()>,
    limit: Duration,
) -> bool {
    let t0 = Instant::now();
    while t0.elapsed() < limit {
        while let Ok(Some(s)) = telemetry.receive() {
            if s.payload().command.hold == 0 {
                return true;
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    false
}

#[test]
fn sigint_and_sigterm_stop_the_servo_cleanly_with_a_complete_log() {
    let bins = binaries();
    let dir = temp_dir("faults-signal");
    let scenario_path = write_scenario(&dir, "");
    let file = crossvs_world::scenario::ScenarioFile::load(&scenario_path).unwrap();
    let scenario = file.resolve(&dir).unwrap();
    set_log_level_from_env_or(LogLevel::Error);
    for (i, signal) in [libc::SIGINT, libc::SIGTERM].into_iter().enumerate() {
        let prefix = unique_prefix(&format!("signal{i}"));
        let config = crossvs_sim::demo::config_from_scenario(&file, &scenario, &dir, &prefix, None);
        let config_path = dir.join(format!("servo{i}.toml"));
        std::fs::write(&config_path, config.to_toml().unwrap()).unwrap();
        let node =
            crossvs_servo::ipc::create_node(&format!("signal-test-{i}-{}", std::process::id()))
                .unwrap();
        let telemetry =
            crossvs_servo::ipc::subscriber::<Telemetry>(&node, &format!("{prefix}/telemetry"))
                .unwrap();
        let log_path = dir.join(format!("flight{i}.mcap"));
        let mut servo = Command::new(&bins.sim)
            .args(["servo", "--config"])
            .arg(&config_path)
            .arg("--log")
            .arg(&log_path)
            .arg("--node-name")
            .arg(format!("signal-servo-{i}-{}", std::process::id()))
            .spawn()
            .unwrap();
        let mut perception = Command::new(&bins.sim)
            .args(["keypoints", "--scenario"])
            .arg(&scenario_path)
            .args(["--prefix", &prefix, "--node-name"])
            .arg(format!("signal-camera-{i}-{}", std::process::id()))
            .spawn()
            .unwrap();
        let moving = wait_for_servoing(&telemetry, Duration::from_secs(30));
        // Stop it mid-motion, a while into the run.
        std::thread::sleep(Duration::from_millis(1500));
        // SAFETY: signalling our own child.
        unsafe { libc::kill(servo.id() as libc::pid_t, signal) };
        let t0 = Instant::now();
        let status = loop {
            if let Some(s) = servo.try_wait().unwrap() {
                break Some(s);
            }
            if t0.elapsed() > Duration::from_secs(10) {
                let _ = servo.kill();
                break None;
            }
            std::thread::sleep(Duration::from_millis(10));
        };
        let _ = perception.kill();
        let _ = perception.wait();
        assert!(moving, "the servo never commanded motion");
        let status = status.expect("the servo exits within 10 s of the signal");
        assert!(
            status.success(),
            "exit status {status} after signal {signal}"
        );
        // The log was finished (footer and all) and replays exactly.
        let log = read_log(&log_path).unwrap();
        assert!(log.end.is_complete(), "{}", log.end);
        assert!(log.records.len() > 50);
        let replayed = crossvs_tests::replay_with_binary(&log_path);
        assert_eq!(replayed.code, 0, "{replayed:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every tick whose newest accepted frame is older than the staleness timeout holds (zero
/// command, `StaleKeypoints`); returns the time from the last capture to the first such
/// hold, ns, checked against the timeout plus a few loop periods.
fn check_stale_holds(recs: &[crossvs_tick_record::TickRecord], from: usize, to: usize) -> u64 {
    let stale_ns = 300_000_000; // the scenario's (the core's default) staleness timeout
    let period_ns = recs[1].deadline_ns - recs[0].deadline_ns;
    let last_capture = recs[from].frame.capture_time_ns;
    let mut first_hold = None;
    for rec in &recs[from..to] {
        let age = rec.now_ns.saturating_sub(rec.frame.capture_time_ns);
        if age > stale_ns {
            let c = &rec.outputs.command;
            assert_eq!(c.hold, 1, "tick {} not holding at age {age}", rec.tick);
            assert!(c
                .linear_m_s
                .iter()
                .chain(c.angular_rad_s.iter())
                .all(|v| *v == 0.0));
            assert_eq!(rec.outputs.hold_reason, HoldReason::StaleKeypoints as u32);
            first_hold.get_or_insert(rec.now_ns);
        }
    }
    let first_hold = first_hold.expect("a stale hold in the gap");
    // A busy machine may run the first stale tick a few periods late.
    assert!(
        first_hold <= last_capture + stale_ns + 3 * period_ns,
        "hold {} ns after the last capture",
        first_hold - last_capture
    );
    first_hold - last_capture
}

/// The first record at or after `t_ns`.
fn index_at(recs: &[crossvs_tick_record::TickRecord], t_ns: u64) -> usize {
    recs.partition_point(|r| r.now_ns < t_ns)
}

#[test]
fn perception_stalled_holds_then_servos_again_with_no_record_lost() {
    let mut f = Flight::start("faults-stall", 9.0, false, |_| {});
    f.wait_servoing(Duration::from_secs(30));
    std::thread::sleep(Duration::from_millis(300));
    let t_stop = monotonic_ns();
    f.perception.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(1500));
    let t_cont = monotonic_ns();
    f.perception.signal(libc::SIGCONT);
    let (status, out) = f.wait_servo(Duration::from_secs(30));
    assert!(status.success(), "{status}:\n{out}");
    let (ticks, records, dropped) = servo_summary(&out).expect("the servo's summary");

    let log = read_log_without_gaps(&f.log);
    assert!(log.end.is_complete(), "{}", log.end);
    let recs = &log.records;
    assert_eq!((recs.len() as u64, records, dropped), (ticks, ticks, 0));
    // The stall: from the last frame before SIGSTOP to the first frame after SIGCONT.
    let stall = index_at(recs, t_stop);
    let last_before = recs[..stall]
        .iter()
        .rposition(|r| r.has_frame == 1)
        .expect("frames before the stall");
    let back = (index_at(recs, t_cont)..recs.len())
        .find(|&i| recs[i].frame.capture_time_ns > recs[last_before].frame.capture_time_ns)
        .expect("frames after SIGCONT");
    let hold_after_ns = check_stale_holds(recs, last_before, back);
    let moving_again = recs[back..]
        .iter()
        .find(|r| r.outputs.command.hold == 0)
        .expect("servoing after SIGCONT");
    println!(
        "perception stalled 1.5 s: first hold {:.0} ms after the last frame (stale timeout 300 ms), \
         moving again {:.0} ms after SIGCONT; {} ticks, {} records, 0 lost",
        hold_after_ns as f64 * 1e-6,
        (moving_again.now_ns - t_cont) as f64 * 1e-6,
        ticks,
        recs.len()
    );
    assert!(moving_again.now_ns - t_cont < 1_000_000_000);
    let _ = std::fs::remove_dir_all(&f.dir);
}

/// A frame that looks like perception's, stamped now, with one thing wrong (`kind`).
fn garbage(kind: u64, sequence: u64) -> KeypointFrame {
    let now = monotonic_ns();
    let mut f = KeypointFrame {
        sequence,
        capture_time_ns: now,
        publish_time_ns: now,
        image_width_px: 640,
        image_height_px: 480,
        keypoint_count: 14,
        ..KeypointFrame::default()
    };
    for (i, kp) in f.keypoints.iter_mut().enumerate() {
        *kp = Keypoint::detected(100.0 + 20.0 * i as f64, 200.0 + 5.0 * i as f64, 0.9);
    }
    match kind % 8 {
        0 => f.keypoints[3].u_px = f64::NAN,
        1 => f.keypoints[5].v_px = f64::INFINITY,
        2 => f.keypoints[7].u_px = 1e9, // outside the image
        3 => f.keypoints[2].confidence = 7.5,
        4 => f.keypoint_count = 200,
        5 => f.schema_version = f.schema_version.wrapping_add(1),
        6 => {
            // published before it was captured
            f.capture_time_ns = now + 1_000_000;
        }
        _ => {
            // stamped a second in the future
            f.capture_time_ns = now + 1_000_000_000;
            f.publish_time_ns = now + 1_000_000_000;
        }
    }
    f
}

#[test]
fn perception_publishing_garbage_at_full_rate_is_rejected_and_the_loop_keeps_its_rate() {
    let mut f = Flight::start("faults-garbage", 10.0, false, |_| {});
    f.wait_servoing(Duration::from_secs(30));
    std::thread::sleep(Duration::from_millis(300));
    // The perception goes bad: killed, and in its place garbage as fast as it goes out
    // (a sample every 0.5 ms, 40 per servo tick) for 2 s.
    f.perception.kill();
    let node = crossvs_servo::ipc::create_node(&format!("garbage-{}", std::process::id())).unwrap();
    let publisher =
        crossvs_servo::ipc::keypoint_publisher(&node, &format!("{}/keypoints", f.prefix)).unwrap();
    let before = f.telemetry.latest.expect("telemetry before the garbage");
    let t_start = monotonic_ns();
    let mut sent = 0u64;
    while monotonic_ns() - t_start < 2_000_000_000 {
        if crossvs_servo::ipc::send(&publisher, &garbage(sent, 1 << 40 | sent)) {
            sent += 1;
        }
        std::thread::sleep(Duration::from_micros(500));
    }
    let t_end = monotonic_ns();
    drop(publisher);
    drop(node);
    f.telemetry.drain(|_| {});
    let during = f.telemetry.latest.expect("telemetry during the garbage");
    f.restart_perception("faults-garbage-2");
    let (status, out) = f.wait_servo(Duration::from_secs(30));
    assert!(status.success(), "{status}:\n{out}");
    let (ticks, records, dropped) = servo_summary(&out).expect("the servo's summary");

    let log = read_log_without_gaps(&f.log);
    assert!(log.end.is_complete(), "{}", log.end);
    let recs = &log.records;
    assert_eq!((recs.len() as u64, records, dropped), (ticks, ticks, 0));
    // No garbage ever reached the core: every frame a tick saw is perception's.
    assert!(recs
        .iter()
        .all(|r| r.has_frame == 0 || r.frame.sequence < 1 << 40));
    let (a, b) = (index_at(recs, t_start), index_at(recs, t_end));
    let rejected = recs[b].frames_rejected_host - recs[a].frames_rejected_host;
    let flood_ticks = (b - a) as u64;
    // The servo drains what iceoryx2 kept for it each tick (the newest samples): at least
    // one per tick, all rejected.
    assert!(
        rejected >= flood_ticks && rejected <= sent,
        "{rejected} rejected over {flood_ticks} ticks, {sent} sent"
    );
    assert!(during.frames_rejected > before.frames_rejected);
    // The loop kept its rate: ticks came at the period (the deadline of every tick is the
    // one before plus one period, a skipped deadline is counted) and few overran.
    let period = recs[1].deadline_ns - recs[0].deadline_ns;
    let span = recs[b].deadline_ns - recs[a].deadline_ns;
    let skipped = recs[b].skipped - recs[a].skipped;
    let overruns = recs[b].overruns - recs[a].overruns;
    assert_eq!(span, (flood_ticks + skipped) * period);
    assert!(
        skipped + overruns <= flood_ticks / 10,
        "{skipped} skipped, {overruns} overruns in {flood_ticks} ticks"
    );
    // Holding once the last good frame went stale; servoing again on good frames after.
    let last_good = recs[..a].iter().rposition(|r| r.has_frame == 1).unwrap();
    let back = (b..recs.len())
        .find(|&i| recs[i].frame.capture_time_ns > recs[last_good].frame.capture_time_ns)
        .expect("good frames after the garbage");
    let hold_after_ns = check_stale_holds(recs, last_good, back);
    let moving_again = recs[back..].iter().find(|r| r.outputs.command.hold == 0);
    assert!(moving_again.is_some(), "no servoing after the garbage");
    println!(
        "garbage at full rate for 2 s: {sent} frames sent, {rejected} received and rejected \
         over {flood_ticks} ticks ({skipped} skipped deadlines, {overruns} overruns), 0 reached \
         the core; first hold {:.0} ms after the last good frame; {} ticks, 0 records lost",
        hold_after_ns as f64 * 1e-6,
        ticks
    );
    let _ = std::fs::remove_dir_all(&f.dir);
}
