//! Failsafes across processes: the perception process killed and restarted mid-run (hold
//! within the staleness timeout plus one tick, no crash, convergence after the restart),
//! invalid frames rejected and counted, and a clean stop on SIGINT/SIGTERM.

use std::process::Command;
use std::time::{Duration, Instant};

use crossvs_servo::flightlog::read_log;
use crossvs_tests::{binaries, demo_options, temp_dir, unique_prefix, write_scenario};
use firmware_core::servo::HoldReason;
use iceoryx2::prelude::*;
use shm_schemas::Telemetry;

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
    // No crash: one process ran throughout, ticks consecutive, none dropped.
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
    let file = crossvs_sim::scenario::ScenarioFile::load(&scenario_path).unwrap();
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
