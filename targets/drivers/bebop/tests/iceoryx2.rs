//! With the `iceoryx2` feature: the emulator publishes its true pose as
//! `GroundTruthPose` on `shm_schemas::GROUND_TRUTH_SERVICE`, and it matches the pose log.
//! Run with `cargo nextest run -p crossvs-bebop --features iceoryx2 --test iceoryx2`.
#![cfg(feature = "iceoryx2")]

mod common;

use std::time::{Duration, Instant};

use common::{read_log, temp_path, Emu};
use iceoryx2::prelude::*;
use shm_schemas::{GroundTruthPose, GROUND_TRUTH_SERVICE};

#[test]
fn emulator_publishes_ground_truth_on_iceoryx2() {
    let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
    let name: ServiceName = GROUND_TRUTH_SERVICE.try_into().unwrap();
    let service = node
        .service_builder(&name)
        .publish_subscribe::<GroundTruthPose>()
        .open_or_create()
        .unwrap();
    let subscriber = service.subscriber_builder().create().unwrap();
    let log = temp_path("iceoryx2-pose.csv");
    let _emu = Emu::start(
        0,
        0,
        &log,
        &[
            "--iceoryx2",
            "--start",
            "3",
            "-2",
            "0.5",
            "--start-yaw-deg",
            "90",
        ],
    );
    let t0 = Instant::now();
    let mut got: Vec<GroundTruthPose> = Vec::new();
    while t0.elapsed() < Duration::from_secs(5) && got.len() < 20 {
        while let Some(s) = subscriber.receive().unwrap() {
            got.push(*s);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(got.len() >= 20, "received {} samples", got.len());
    let last = got.last().unwrap();
    assert_eq!(last.position_m, [3.0, -2.0, 0.5]);
    let h = std::f64::consts::FRAC_PI_4;
    let q = last.orientation_wxyz;
    assert!(
        (q[0] - h.cos()).abs() < 1e-9 && (q[3] - h.sin()).abs() < 1e-9,
        "{q:?}"
    );
    assert!(got.windows(2).all(|w| w[1].sequence > w[0].sequence));
    let rows = read_log(&log);
    assert_eq!(rows.last().unwrap().pos, [3.0, -2.0, 0.5]);
}
