//! The committed reference flight log (`tests/data/reference.mcap`, recorded on x86-64):
//! this build replays it bit-identically, and the bare-metal replay's test vectors
//! (`reference_setup.rs`, `reference.ticks`) are exactly what the log gives.
//! `CROSSVS_BLESS=1` rewrites the vectors from the log (after re-recording it:
//! `scripts/record-reference.sh`).

use std::path::PathBuf;

use crossvs_servo::flightlog::{read_log, LogContents};
use crossvs_servo::replay::replay_contents;
use crossvs_tests::vectors::{setup_source, ticks_bytes};
use crossvs_tests::workspace_root;

fn data(name: &str) -> PathBuf {
    workspace_root().join("tests/data").join(name)
}

fn reference() -> (PathBuf, LogContents) {
    let path = data("reference.mcap");
    let log = read_log(&path).expect("reading the reference log");
    (path, log)
}

#[test]
fn the_reference_log_replays_bit_identically() {
    let (path, log) = reference();
    assert!(log.end.is_complete(), "{}", log.end);
    // A short flight that reaches servoing: the stereo initialisation, a map, moving
    // commands towards the induced pose.
    assert!(log.records.len() >= 150, "{} records", log.records.len());
    assert!(log
        .records
        .iter()
        .any(|r| r.outputs.state == 2 && r.outputs.command.hold == 0 && r.outputs.map_points > 0));
    let report = replay_contents(&log, &path).expect("replaying the reference log");
    let core = match &report.other_core {
        Some(c) => format!(
            "; it was recorded by core `{c}`, this is `{}`: if the core's outputs changed on \
             purpose, re-record it (tests/data/README.md)",
            firmware_core::CORE_ID
        ),
        None => String::new(),
    };
    assert_eq!(report.divergence, None, "the reference log diverged{core}");
    assert_eq!(report.ticks, log.records.len() as u64);
}

#[test]
fn the_bare_metal_vectors_are_the_reference_logs() {
    let (_, log) = reference();
    let setup = setup_source(&log).expect("the reference log's setup");
    let ticks = ticks_bytes(&log);
    let (setup_path, ticks_path) = (data("reference_setup.rs"), data("reference.ticks"));
    if std::env::var_os("CROSSVS_BLESS").is_some() {
        std::fs::write(&setup_path, &setup).unwrap();
        std::fs::write(&ticks_path, &ticks).unwrap();
    }
    let stale = "is not what tests/data/reference.mcap gives: rewrite it with \
                 `CROSSVS_BLESS=1 cargo nextest run --workspace -E 'binary(reference_log)'`";
    assert!(
        std::fs::read_to_string(&setup_path).ok().as_deref() == Some(setup.as_str()),
        "{} {stale}",
        setup_path.display()
    );
    assert!(
        std::fs::read(&ticks_path).ok() == Some(ticks),
        "{} {stale}",
        ticks_path.display()
    );
}
