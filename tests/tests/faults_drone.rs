//! Failsafes across processes, the drone side, through the real ARSDK3 wire to
//! `crossvs-bebop-emu`: the servo killed mid-flight (the drone's PCMD watchdog hovers it;
//! the flight log, cut by the kill, replays up to the cut and says where it ends), and the
//! drone's radio out for 3 s mid-flight (the drone hovers, the servo holds, the link is
//! back within 2 s and the servo flies on). Times to hover come from the emulator's true
//! state, on the servo's clock; the measured figures are printed (`--nocapture`).

use std::time::Duration;

use crossvs_clock::monotonic_ns;
use crossvs_tests::{
    link_outage, read_log_without_gaps, read_truth, Flight, LinkOutage, TruthStep,
};

/// Speed under which the drone counts as hovering, m/s.
const HOVER_SPEED_M_S: f64 = 0.1;

/// After `t_ns`: when the PCMD in force became a hover (the drone's watchdog), and when the
/// drone reported hovering at under [`HOVER_SPEED_M_S`], both in ns after `t_ns`. Checks the
/// drone stayed airborne until `until_ns`.
fn hover_after(steps: &[TruthStep], t_ns: u64, until_ns: u64) -> (u64, u64) {
    let after: Vec<_> = steps
        .iter()
        .filter(|s| s.mono_ns >= t_ns && s.mono_ns <= until_ns)
        .collect();
    assert!(
        after.len() > 50,
        "{} truth steps after the fault",
        after.len()
    );
    assert!(
        after
            .iter()
            .all(|s| s.flying_state == "hovering" || s.flying_state == "flying"),
        "the drone left the air: {:?}",
        after.iter().map(|s| &s.flying_state).collect::<Vec<_>>()
    );
    let watchdog = after
        .iter()
        .find(|s| s.pcmd_hover())
        .expect("the PCMD in force never became a hover");
    let still = after
        .iter()
        .find(|s| {
            s.pcmd_hover()
                && s.flying_state == "hovering"
                && s.horizontal_speed_m_s() < HOVER_SPEED_M_S
        })
        .expect("the drone never slowed to a hover");
    (watchdog.mono_ns - t_ns, still.mono_ns - t_ns)
}

/// Waits until the drone, under servo control, moves at more than 0.15 m/s (true speed).
fn wait_moving(f: &mut Flight) {
    f.wait_servoing(Duration::from_secs(60));
    let truth = f.emulator.as_ref().unwrap().truth_log.clone();
    let t0 = std::time::Instant::now();
    while t0.elapsed() < Duration::from_secs(20) {
        let steps = read_truth(&truth);
        if steps
            .last()
            .is_some_and(|s| s.horizontal_speed_m_s() > 0.15 && !s.pcmd_hover())
        {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("the drone never moved fast under servo control");
}

#[test]
fn servo_killed_mid_flight_the_drone_hovers_and_the_cut_log_replays_to_the_cut() {
    let mut f = Flight::start("faults-servo-kill", 0.0, true, |_| {});
    wait_moving(&mut f);
    f.telemetry.drain(|_| {});
    let last_published = f.telemetry.latest.expect("telemetry").tick;
    let t_kill = monotonic_ns();
    f.servo.signal(libc::SIGKILL);
    assert!(f.servo.wait_exit(Duration::from_secs(5)).is_some());
    std::thread::sleep(Duration::from_millis(3000));
    let until = monotonic_ns();
    let steps = read_truth(&f.emulator.as_ref().unwrap().truth_log);
    let (watchdog_ns, hover_ns) = hover_after(&steps, t_kill, until);
    // The watchdog is 0.5 s after the last PCMD (which left at most 25 ms before the
    // kill); braking from <= 1 m/s takes about a second.
    assert!(
        watchdog_ns <= 700_000_000,
        "watchdog after {watchdog_ns} ns"
    );
    assert!(hover_ns <= 2_000_000_000, "hovering after {hover_ns} ns");

    // The log: cut by the kill, every tick up to the cut there, at most the writer's lag
    // (a few ms, the ring's content) short of the last tick published before the kill.
    let log = read_log_without_gaps(&f.log);
    assert!(!log.end.is_complete(), "a killed servo's log is cut");
    let last_logged = log.records.last().unwrap().tick;
    assert!(
        last_logged + 25 >= last_published,
        "logged up to tick {last_logged}, published up to {last_published}"
    );
    let replayed = crossvs_tests::replay_with_binary(&f.log);
    assert_eq!(replayed.code, 0, "{replayed:?}");
    assert!(
        replayed.stderr.contains("log ends after record")
            && replayed
                .stderr
                .contains("replaying the records before the cut"),
        "{}",
        replayed.stderr
    );
    println!(
        "servo killed mid-flight: PCMD hover (watchdog) {:.0} ms, horizontal speed < {HOVER_SPEED_M_S} m/s \
         {:.0} ms after the kill; log cut after {} records (ticks 0..={last_logged} without a gap, \
         the last published tick {last_published}); replay: {}",
        watchdog_ns as f64 * 1e-6,
        hover_ns as f64 * 1e-6,
        log.records.len(),
        replayed.stderr.lines().next().unwrap_or("").trim()
    );
    let _ = std::fs::remove_dir_all(&f.dir);
}

#[test]
fn drone_link_lost_the_drone_hovers_and_the_link_is_back_within_2_s() {
    let mut f = Flight::start("faults-link-loss", 0.0, true, |_| {});
    wait_moving(&mut f);
    let emulator = f.emulator.take().unwrap();
    let t_off = monotonic_ns();
    emulator.proc.signal(libc::SIGUSR1); // radio off
    std::thread::sleep(Duration::from_millis(3000));
    let t_on = monotonic_ns();
    emulator.proc.signal(libc::SIGUSR1); // radio on
    std::thread::sleep(Duration::from_millis(3000));
    f.servo.signal(libc::SIGTERM);
    let (status, out) = f.wait_servo(Duration::from_secs(20));
    assert!(status.success(), "{status}:\n{out}");
    let (ticks, records, _) = crossvs_tests::servo_summary(&out).expect("summary");

    let steps = read_truth(&emulator.truth_log);
    let (watchdog_ns, hover_ns) = hover_after(&steps, t_off, t_on);
    assert!(
        watchdog_ns <= 700_000_000,
        "watchdog after {watchdog_ns} ns"
    );
    assert!(hover_ns <= 2_600_000_000, "hovering after {hover_ns} ns");
    // The drone flies under servo control again after the radio is back.
    assert!(
        steps.iter().any(|s| s.mono_ns > t_on && !s.pcmd_hover()),
        "no PCMD after the link came back"
    );

    let log = read_log_without_gaps(&f.log);
    assert!(log.end.is_complete(), "{}", log.end);
    assert_eq!((log.records.len() as u64, records), (ticks, ticks));
    let recs = &log.records;
    // Lost: the link's state fails (no data for link_timeout_ms = 1 s, or odometry older
    // than state_timeout_s = 1 s); every such tick holds.
    let LinkOutage { lost, back } = link_outage(recs, t_off, t_on);
    let moving = recs
        .iter()
        .filter(|r| r.now_ns >= back.now_ns)
        .find(|r| r.outputs.command.hold == 0)
        .expect("the servo never moved again");
    let reconnect_ns = back.now_ns - t_on;
    println!(
        "radio out 3 s mid-flight: PCMD hover (watchdog) {:.0} ms, horizontal speed < \
         {HOVER_SPEED_M_S} m/s {:.0} ms after the loss; the servo saw the link down {:.0} ms \
         after the loss (and held), the link back {:.0} ms after the radio, servoing {:.0} ms \
         after it; {ticks} ticks, {} records, 0 lost",
        watchdog_ns as f64 * 1e-6,
        hover_ns as f64 * 1e-6,
        (lost.now_ns - t_off) as f64 * 1e-6,
        reconnect_ns as f64 * 1e-6,
        (moving.now_ns - t_on) as f64 * 1e-6,
        recs.len()
    );
    drop(emulator);
    let _ = std::fs::remove_dir_all(&f.dir);
}
