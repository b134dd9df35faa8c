//! The tool's plumbing against real peers and real files; no assertion on timings.

use std::path::{Path, PathBuf};

use crossvs_timing::ipc::{self, IpcConfig, Link, Peer, PingPongHistograms, Transport};
use crossvs_timing::jitter::{self, JitterConfig, Mode};

fn exe() -> &'static Path {
    Path::new(env!("CARGO_BIN_EXE_crossvs-timing"))
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!(
        "crossvs-timing-test-{}-{name}-{}",
        std::process::id(),
        crossvs_clock::monotonic_ns()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

#[test]
fn peer_handshake_and_echo_over_every_transport() {
    for transport in Transport::ALL {
        let unique = format!("test-{}-{}", std::process::id(), transport.name());
        let mut peer = Peer::spawn(exe(), transport, &unique)
            .unwrap_or_else(|e| panic!("{}: {e}", transport.name()));
        ipc::handshake(peer.link(), 0).unwrap();
        let mut h = PingPongHistograms::default();
        let next = ipc::ping_pong(peer.link(), 5, 50, 1, &mut h).unwrap();
        assert_eq!(next, 56, "{}", transport.name());
        assert_eq!(h.round_trip.count(), 50);
        assert_eq!(h.one_way.count(), 100);
        // Each direction is part of the round trip measured around it.
        assert!(h.forward.summary().min_ns <= h.round_trip.summary().max_ns);
        peer.stop().unwrap();
    }
}

#[test]
fn echo_carries_the_peer_timestamps_in_order() {
    let mut peer = Peer::spawn(
        exe(),
        Transport::Udp,
        &format!("order-{}", std::process::id()),
    )
    .unwrap();
    ipc::handshake(peer.link(), 0).unwrap();
    let mut ping = crossvs_timing::wire::sample_frame();
    ping.sequence = 42;
    let sent = crossvs_clock::monotonic_ns();
    ping.publish_time_ns = sent;
    peer.link().send(&ping).unwrap();
    let echo = loop {
        let e = ipc::spin_recv(peer.link(), ipc::ECHO_TIMEOUT, "test").unwrap();
        if e.sequence == 42 {
            break e;
        }
    };
    let received = crossvs_clock::monotonic_ns();
    // One clock for both processes: sent <= peer received <= peer sent <= received.
    assert!(sent <= echo.capture_time_ns);
    assert!(echo.capture_time_ns <= echo.publish_time_ns);
    assert!(echo.publish_time_ns <= received);
    assert_eq!(echo.keypoints, ping.keypoints, "payload echoed unchanged");
    peer.stop().unwrap();
}

#[test]
fn a_peer_that_does_not_say_ready_is_an_error() {
    // `echo` prints its arguments, not `READY <endpoint>`.
    let err = Peer::spawn(Path::new("/bin/echo"), Transport::Udp, "not-a-peer")
        .err()
        .expect("a wrong handshake must fail");
    assert!(err.to_string().contains("READY"), "{err}");
}

#[test]
fn ipc_json_has_the_documented_shape() {
    let config = IpcConfig {
        samples: 40,
        warmup: 5,
        rounds: 2,
        transports: vec![Transport::Iceoryx2, Transport::Udp],
        pin: true,
    };
    let results = ipc::measure(exe(), &config).unwrap();
    let mut section = ipc::section(&config, &results);
    section.finish();
    let dir = scratch("ipc");
    let path = section.write_json(&dir).unwrap();
    assert_eq!(path, dir.join("ipc.json"));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(v["benchmark"], "ipc");
    assert_eq!(v["schema_version"], 1);
    assert!(v["machine"]["cpus"].as_u64().unwrap() >= 1);
    let transports = v["results"]["transports"].as_array().unwrap();
    assert_eq!(transports.len(), 2);
    assert_eq!(transports[0]["transport"], "iceoryx2");
    assert_eq!(transports[1]["transport"], "udp");
    assert_eq!(transports[0]["one_way"]["count"], 80);
    for key in ["p50_ns", "p99_ns", "p999_ns", "max_ns"] {
        assert!(transports[1]["round_trip"][key].is_u64(), "{key}");
    }
    assert!(v["results"]["ratios"]["udp_over_iceoryx2_p50"].is_f64());
    let goals = v["goals"].as_array().unwrap();
    assert!(goals.iter().any(|g| g["name"] == "iceoryx2 one-way p50"));
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn jitter_json_has_the_documented_shape() {
    let config = JitterConfig {
        rates_hz: vec![200.0],
        duration_s: 0.05,
        rounds: 1,
        modes: vec![Mode::Default, Mode::LowSlack, Mode::Spin],
        ..JitterConfig::default()
    };
    let runs = jitter::measure(&config).unwrap();
    assert_eq!(runs.len(), 3);
    // 0.05 s at 200 Hz: 10 wake-ups, each one sample.
    assert_eq!(runs[0].ticks, 10);
    assert_eq!(runs[0].latency.count(), 10);
    let section = jitter::section(&config, &runs);
    let dir = scratch("jitter");
    let path = section.write_json(&dir).unwrap();
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    assert_eq!(v["benchmark"], "jitter");
    let rows = v["results"]["runs"].as_array().unwrap();
    assert_eq!(rows[0]["mode"], "default");
    assert_eq!(rows[1]["mode"], "low_slack");
    assert_eq!(rows[2]["mode"], "spin");
    assert_eq!(rows[0]["rate_hz"], 200.0);
    assert!(rows[0]["wake_latency"]["p99_ns"].is_u64());
    // One goal per unprivileged mode that ran.
    assert_eq!(v["goals"].as_array().unwrap().len(), 3);
    std::fs::remove_dir_all(dir).unwrap();
}

#[test]
fn a_rate_out_of_range_is_an_error() {
    let config = JitterConfig {
        rates_hz: vec![0.0],
        ..JitterConfig::default()
    };
    assert!(jitter::measure(&config).is_err());
}

/// A flight log of `ticks` ticks of the servo process's loop body on the simulated
/// vehicle (no frames: the core waits), from the servo's example config.
fn recorded_log(path: &Path, ticks: u64) {
    use crossvs_config::servo_config::ConfigFile;
    use crossvs_experiment::link::SimLink;
    use crossvs_servo::flightlog::{write_log, LogHeader};
    use crossvs_servo_host::{build_servo, ServoHost, TickTiming};
    let config_path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../targets/processes/servo/config/sim_4dof.toml");
    let (file, text) = ConfigFile::load(&config_path).unwrap();
    let resolved = file.resolve(config_path.parent().unwrap()).unwrap();
    let mut host = ServoHost::new(build_servo(&resolved).unwrap());
    let mut link = SimLink::new(
        resolved.sim_link.as_ref().unwrap(),
        resolved.servo.mode,
        resolved.servo.body_from_camera,
    );
    let records: Vec<_> = (0..ticks)
        .map(|t| {
            host.tick(
                1_000_000_000 + t * resolved.period_ns,
                &mut link,
                &TickTiming::default(),
            )
        })
        .collect();
    let header = LogHeader::new(
        text,
        config_path.display().to_string(),
        resolved.source_model,
        resolved.desired.source_from_camera,
    );
    write_log(path, &header, &records).unwrap();
}

#[test]
fn a_recorded_log_is_replayed_and_timed_tick_by_tick() {
    use crossvs_servo::flightlog::{read_log, write_log};
    let dir = scratch("core-log");
    let path = dir.join("flight.mcap");
    recorded_log(&path, 120);
    let h = crossvs_timing::coretick::measure_log(&path, 2).unwrap();
    assert_eq!((h.runs, h.all.count()), (2, 240));
    assert_eq!(h.with_frame.count(), 0, "no frame was logged");
    assert_eq!(h.replay_diverged_at, None, "the same build replays exactly");

    // A log whose outputs were not this core's: the first differing tick is reported.
    let mut log = read_log(&path).unwrap();
    log.records[40].outputs.map_points += 1;
    let altered = dir.join("altered.mcap");
    write_log(&altered, &log.header, &log.records).unwrap();
    let h = crossvs_timing::coretick::measure_log(&altered, 1).unwrap();
    assert_eq!(h.replay_diverged_at, Some(40));

    // Not a flight log: a clear error naming the file.
    let junk = dir.join("junk.mcap");
    std::fs::write(&junk, b"not an mcap file").unwrap();
    let e = crossvs_timing::coretick::measure_log(&junk, 1)
        .unwrap_err()
        .to_string();
    assert!(e.contains("junk.mcap"), "{e}");
    std::fs::remove_dir_all(dir).unwrap();
}
