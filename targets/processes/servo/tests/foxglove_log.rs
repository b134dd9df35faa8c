//! The flight log's Foxglove channels read back by an independent MCAP reader: the `mcap`
//! and `jsonschema` packages from PyPI (`crossvs_foxglove::check`, the script
//! `foxglove/python/check_log.py`) validate every message of every Foxglove channel
//! against its schema; this test checks the counts, time stamps and contents against the
//! records it logged, and that the tick records still read back bit for bit.

use std::path::Path;

use crossvs_servo::flightlog::foxglove::{KEYPOINTS_TOPIC, SCENE_PERIOD_NS, SCENE_TOPIC, TF_TOPIC};
use crossvs_servo::flightlog::{read_log, FlightLog, LogHeader};
use crossvs_tick_record::{TickRecord, RECORD_SIZE};
use firmware_core::geometry::Pose;
use firmware_core::nalgebra::Point3;
use serde_json::Value;
use shm_schemas::{keypoint_flags, vehicle_flags, BoundingBox, Keypoint};

const TICKS: u64 = 150;
const PERIOD_NS: u64 = 20_000_000;
const START_NS: u64 = 7_000_000_000;
/// A new frame every this many ticks.
const FRAME_EVERY: u64 = 3;

fn now(tick: u64) -> u64 {
    START_NS + tick * PERIOD_NS
}

/// Tick `t`: a frame of sequence t / 3 captured 5 ms before its first tick, with 9 usable
/// keypoints and 2 low-confidence ones; the camera estimate from tick 10 on, moving 3 cm a
/// tick along x; the desired pose from tick 20 on; the vehicle's pose every tick.
fn record(t: u64) -> TickRecord {
    let mut r = TickRecord {
        tick: t,
        now_ns: now(t),
        has_frame: 1,
        ..TickRecord::default()
    };
    let seq = t / FRAME_EVERY;
    r.frame.sequence = seq;
    r.frame.capture_time_ns = now(seq * FRAME_EVERY) - 5_000_000;
    r.frame.keypoint_count = 12;
    for (i, k) in r.frame.keypoints.iter_mut().take(11).enumerate() {
        *k = Keypoint::detected(100.0 + 50.0 * i as f64, 200.0 + seq as f64, 0.9);
        if i >= 9 {
            k.flags |= keypoint_flags::LOW_CONFIDENCE;
        }
    }
    r.frame.bbox = BoundingBox {
        x_min_px: 90.0,
        y_min_px: 150.0,
        x_max_px: 700.0,
        y_max_px: 400.0,
        score: 0.8,
        valid: 1,
    };
    if t >= 10 {
        r.outputs.pose_flags |= 1;
        r.outputs.world_from_camera = [0.03 * t as f64, -1.0, 2.0, 0.5, 0.5, -0.5, 0.5];
    }
    if t >= 20 {
        r.outputs.pose_flags |= 2;
        r.outputs.world_from_desired = [4.0, 0.0, 1.5, 0.5, 0.5, -0.5, 0.5];
    }
    r.vehicle.flags = vehicle_flags::POSE_VALID;
    r.vehicle.position_m = [0.01 * t as f64, 0.0, 1.0];
    r.vehicle.orientation_wxyz = [1.0, 0.0, 0.0, 0.0];
    r
}

/// The map at tick `t`: point i appears at tick 30 + 10 i (up to 8 points) and moves
/// once, at tick 100.
fn map(t: u64) -> firmware_core::category::KeypointSet {
    let mut m = firmware_core::category::EMPTY_KEYPOINT_SET;
    for (i, p) in m.iter_mut().enumerate().take(8) {
        if t >= 30 + 10 * i as u64 {
            let shift = if t >= 100 { 0.1 } else { 0.0 };
            *p = Some(Point3::new(i as f64 * 0.5 + shift, 0.2, 0.0));
        }
    }
    m
}

fn u64s(v: &Value) -> Vec<u64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap())
        .collect()
}

#[test]
fn the_foxglove_channels_validate_against_their_schemas_and_match_the_flight() {
    let dir =
        Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("foxglove-log-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("flight.mcap");
    let header = LogHeader::new(
        "rate_hz = 50\n".into(),
        "x.toml".into(),
        firmware_core::category::EMPTY_KEYPOINT_SET,
        Pose::identity(),
    );
    let records: Vec<TickRecord> = (0..TICKS).map(record).collect();
    let mut log = FlightLog::start(&path, &header, 256).unwrap();
    for (t, r) in records.iter().enumerate() {
        while !log.push_with_map(r, &map(t as u64)) {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }
    assert_eq!(log.finish().unwrap().records, TICKS);

    // Replay's reader: the tick records, bit for bit, whatever the other channels hold.
    let back = read_log(&path).unwrap();
    assert_eq!(back.records.len(), records.len());
    for (a, b) in back.records.iter().zip(&records) {
        let (mut x, mut y) = ([0u8; RECORD_SIZE], [0u8; RECORD_SIZE]);
        a.encode(&mut x);
        b.encode(&mut y);
        assert!(x == y, "tick {}", a.tick);
    }

    let venv = Path::new(env!("CARGO_TARGET_TMPDIR")).join("foxglove-venv");
    let report =
        crossvs_foxglove::check::check_logs(&venv, &[&path]).unwrap_or_else(|e| panic!("{e}"));
    let topics = &report[path.to_str().unwrap()];
    let topic = |name: &str| -> &Value {
        let t = &topics[name];
        assert!(t.is_object(), "no {name} in {topics}");
        t
    };

    // Keypoints: one annotation set per frame, stamped with its capture time, logged at
    // the first tick that saw it.
    let k = topic(KEYPOINTS_TOPIC);
    assert_eq!(k["schema"], "foxglove.ImageAnnotations");
    let frames: Vec<u64> = (0..TICKS).step_by(FRAME_EVERY as usize).collect();
    assert_eq!(k["count"], frames.len());
    assert_eq!(
        u64s(&k["timestamps"]),
        frames
            .iter()
            .map(|&t| now(t) - 5_000_000)
            .collect::<Vec<_>>()
    );
    assert_eq!(
        u64s(&k["log_times"]),
        frames.iter().map(|&t| now(t)).collect::<Vec<_>>()
    );
    let last = &k["last"]["points"];
    assert_eq!(last[0]["points"].as_array().unwrap().len(), 9);
    assert_eq!(last[1]["points"].as_array().unwrap().len(), 2);
    assert_eq!(
        last[2]["points"][1],
        serde_json::json!({"x": 700.0, "y": 150.0})
    );

    // Transforms: every tick (the vehicle's pose is valid throughout).
    let tf = topic(TF_TOPIC);
    assert_eq!(tf["schema"], "foxglove.FrameTransforms");
    let ticks: Vec<u64> = (0..TICKS).map(now).collect();
    assert_eq!(u64s(&tf["log_times"]), ticks);
    assert_eq!(u64s(&tf["timestamps"]), ticks);
    let last: Vec<&Value> = tf["last"]["transforms"]
        .as_array()
        .unwrap()
        .iter()
        .collect();
    let child = |name: &str| {
        *last
            .iter()
            .find(|t| t["child_frame_id"] == name)
            .unwrap_or_else(|| panic!("{name}"))
    };
    let cam = child("camera");
    let x = 0.03 * (TICKS - 1) as f64;
    assert_eq!(
        cam["translation"],
        serde_json::json!({"x": x, "y": -1.0, "z": 2.0})
    );
    assert_eq!(
        cam["rotation"],
        serde_json::json!({"x": 0.5, "y": -0.5, "z": 0.5, "w": 0.5})
    );
    assert_eq!(child("camera_desired")["translation"]["x"], 4.0);
    assert_eq!(child("body")["translation"]["x"], 0.01 * (TICKS - 1) as f64);
    assert!(last.iter().all(|t| t["parent_frame_id"] == "world"));

    // Scene: at most one update per period, the last one holds the final map and the
    // whole camera path (a point per tick: the camera moves 3 cm > 2 cm each tick).
    let scene = topic(SCENE_TOPIC);
    assert_eq!(scene["schema"], "foxglove.SceneUpdate");
    let times = u64s(&scene["log_times"]);
    assert!(times.len() >= 5, "{times:?}");
    assert!(
        times.windows(2).all(|w| w[1] - w[0] >= SCENE_PERIOD_NS),
        "{times:?}"
    );
    let entities = scene["last"]["entities"].as_array().unwrap();
    let map_entity = entities.iter().find(|e| e["id"] == "map").unwrap();
    let spheres = map_entity["spheres"].as_array().unwrap();
    assert_eq!(spheres.len(), 8);
    assert_eq!(spheres[7]["pose"]["position"]["x"], 7.0 * 0.5 + 0.1);
    let path_entity = entities.iter().find(|e| e["id"] == "camera_path").unwrap();
    let points = path_entity["lines"][0]["points"].as_array().unwrap();
    // The path up to the last update: every tick with a pose up to then.
    let last_scene_tick = (times.last().unwrap() - START_NS) / PERIOD_NS;
    assert_eq!(points.len() as u64, last_scene_tick - 10 + 1);
    assert_eq!(points[0]["x"], 0.3);
    std::fs::remove_dir_all(&dir).unwrap();
}
