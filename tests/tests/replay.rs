//! Replay of a recorded multi-process run: bit-identical twice; an altered output or input
//! is reported as divergent at the right tick; bad headers, time going backwards and
//! missing records are rejected.

use crossvs_servo::flightlog::{read_log, write_log, LogContents};
use crossvs_servo::replay::{first_difference, replay_outputs};
use crossvs_tests::{demo_options, replay_with_binary, temp_dir, write_scenario};
use std::path::Path;

fn record(dir: &Path) -> (std::path::PathBuf, LogContents) {
    let scenario = write_scenario(dir, "stop_on_converged = false");
    let mut options = demo_options("replay", scenario, dir.join("out"));
    options.duration_s = Some(7.0);
    let outcome = crossvs_sim::demo::run_demo(&options).expect("the recording run");
    let log = read_log(&outcome.flight_log).unwrap();
    (outcome.flight_log, log)
}

#[test]
fn replays_are_bit_identical_and_alterations_are_found_at_their_tick() {
    let dir = temp_dir("replay");
    let (path, log) = record(&dir);
    assert!(log.records.len() > 200);
    // The run servoed: moving commands after the stereo initialisation.
    assert!(log
        .records
        .iter()
        .any(|r| r.outputs.state == 2 && r.outputs.command.hold == 0));

    // Twice, bit-identical with the log and with each other.
    let a = replay_with_binary(&path);
    let b = replay_with_binary(&path);
    assert_eq!(a.code, 0, "{a:?}");
    assert!(
        a.stdout.contains(&format!(
            "{} ticks replayed, outputs bit-identical",
            log.records.len()
        )),
        "{a:?}"
    );
    assert_eq!(a, b);
    let (x, y) = (replay_outputs(&log).unwrap(), replay_outputs(&log).unwrap());
    for (i, (p, q)) in x.iter().zip(y.iter()).enumerate() {
        assert_eq!(first_difference(i as u64, p, q), None);
    }

    // An altered output: one bit of one command component.
    let n = log
        .records
        .iter()
        .position(|r| r.outputs.command.hold == 0 && r.outputs.state == 2 && r.tick > 100)
        .expect("a servoing tick");
    let mut altered = log.clone();
    let v = &mut altered.records[n].outputs.command.linear_m_s[1];
    *v = f64::from_bits(v.to_bits() ^ 1);
    let altered_path = dir.join("altered_output.mcap");
    write_log(&altered_path, &altered.header, &altered.records).unwrap();
    let r = replay_with_binary(&altered_path);
    assert_eq!(r.code, 2, "{r:?}");
    assert_eq!(
        r.divergence(),
        Some((altered.records[n].tick, "command.linear_m_s[1]".to_string())),
        "{r:?}"
    );

    // An altered input: the keypoints of a frame at the tick that first uses it. The tick
    // must already be servoing before it (the tick that completes the stereo
    // initialisation holds whatever the keypoints, so its outputs cannot show the change).
    let m = log
        .records
        .windows(2)
        .position(|w| {
            w[0].outputs.state == 2
                && w[1].outputs.processed_frame != u64::MAX
                && w[1].outputs.state == 2
                && w[1].outputs.command.hold == 0
                && w[1].tick > 150
        })
        .map(|i| i + 1)
        .expect("a tick processing a new frame while servoing");
    let mut altered = log.clone();
    let width = f64::from(altered.records[m].frame.image_width_px);
    for k in altered.records[m]
        .frame
        .keypoints
        .iter_mut()
        .filter(|k| k.is_usable())
    {
        k.u_px = (k.u_px + 4.0).min(width);
    }
    let altered_path = dir.join("altered_input.mcap");
    write_log(&altered_path, &altered.header, &altered.records).unwrap();
    let r = replay_with_binary(&altered_path);
    assert_eq!(r.code, 2, "{r:?}");
    assert_eq!(
        r.divergence().map(|d| d.0),
        Some(altered.records[m].tick),
        "{r:?}"
    );

    // Rejected: time going backwards, a missing record (as a full ring drops), mismatched
    // headers.
    let rejected = |name: &str, contents: &LogContents, expect: &str| {
        let p = dir.join(name);
        write_log(&p, &contents.header, &contents.records).unwrap();
        let r = replay_with_binary(&p);
        assert_eq!(r.code, 1, "{name}: {r:?}");
        assert!(r.stderr.contains(expect), "{name}: {r:?}");
    };
    let mut bad = log.clone();
    bad.records[20].now_ns = bad.records[19].now_ns - 1;
    rejected("backwards.mcap", &bad, "record 20: tick time");
    let mut bad = log.clone();
    bad.records.remove(30);
    rejected("missing.mcap", &bad, "record 30: tick");
    let mut bad = log.clone();
    bad.header.format_version += 1;
    rejected("format.mcap", &bad, "format version");
    let mut bad = log.clone();
    bad.header.schema_version += 1;
    rejected("schema.mcap", &bad, "schema version");
    let bytes = std::fs::read(&path).unwrap();
    let cut = dir.join("truncated.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    // A cut file (a crash mid-write) replays up to the cut and says where it ends.
    let r = replay_with_binary(&cut);
    assert_eq!(r.code, 0, "truncated: {r:?}");
    assert!(
        r.stderr.contains("log ends after record") && r.stdout.contains("outputs bit-identical"),
        "truncated: {r:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
