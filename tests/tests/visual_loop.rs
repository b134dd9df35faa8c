//! Servoing from pixels across processes: `crossvs_sim::demo` with `visual` starts
//! `crossvs-sim frames` (the target car rendered from the true pose) and `crossvs-perception
//! run` (the keypoint network on those frames) instead of the synthetic perception, the
//! desired keypoints detected on the source car's rendered desired view. A short run of the
//! visual demo scenario must close the error against the ground truth the simulated vehicle
//! published; a missing model is refused before any process starts, saying how to get it.
//!
//! The keypoint model: `CROSSVS_KEYPOINT_MODEL`, else the shipped
//! `perception_proc/models/car_keypoints.onnx`.

use std::path::PathBuf;
use std::sync::Mutex;

use crossvs_sim::demo::{run_demo, DemoError, VisualOptions, MODEL, VISUAL_SCENARIO};
use crossvs_sim::lockstep::{run_lockstep, LockstepOptions};
use crossvs_tests::{binaries, demo_options, temp_dir, workspace_root};

fn model() -> PathBuf {
    std::env::var_os("CROSSVS_KEYPOINT_MODEL")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join(MODEL))
}

/// Under `cargo test` the two flights share one process: they take turns, since the
/// wall-clock one must not share the cores (nextest runs it alone, `.config/nextest.toml`).
static ONE_FLIGHT_AT_A_TIME: Mutex<()> = Mutex::new(());

#[test]
fn a_missing_model_is_refused_saying_how_to_get_it() {
    let dir = temp_dir("visual-no-model");
    let mut options = demo_options(
        "visual-no-model",
        workspace_root().join(VISUAL_SCENARIO),
        dir.join("out"),
    );
    options.visual = Some(VisualOptions {
        perception_bin: binaries().perception.clone(),
        model: dir.join("absent.onnx"),
    });
    let e = run_demo(&options).expect_err("no model");
    assert!(matches!(e, DemoError::ModelMissing(_)), "{e}");
    let message = e.to_string();
    assert!(message.contains("absent.onnx"), "{message}");
    assert!(message.contains(MODEL), "{message}");
    assert!(message.contains("--model"), "{message}");
    assert!(!dir.join("out").join("flight.mcap").exists());
}

#[test]
fn the_visual_loop_closes_the_error_against_the_ground_truth() {
    let _turn = ONE_FLIGHT_AT_A_TIME
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    let model = model();
    assert!(
        model.is_file(),
        "{} missing: the shipped keypoint model, or set CROSSVS_KEYPOINT_MODEL",
        model.display()
    );
    let dir = temp_dir("visual-loop");
    let mut options = demo_options(
        "visual-loop",
        workspace_root().join(VISUAL_SCENARIO),
        dir.join("out"),
    );
    // The flight ends once converged; the bound is for a camera slowed by a busy machine.
    options.duration_s = Some(45.0);
    options.visual = Some(VisualOptions {
        perception_bin: binaries().perception.clone(),
        model,
    });
    let outcome = run_demo(&options).expect("the visual demo runs");
    let r = &outcome.result;
    // Judged against the ground truth: the camera moved well towards the desired view of
    // the true target (from about 6 m and 45 deg away).
    assert!(
        r.initial_errors.position_m > 4.0,
        "initial {:?}",
        r.initial_errors
    );
    assert!(
        r.final_position_error_m < 0.6 * r.initial_errors.position_m,
        "final {} m of initial {} m (state {:?}, the servo's estimate {:?} m, alignment {:?}, \
         {} map points, {} frames in {} s; the run is in {})",
        r.final_position_error_m,
        r.initial_errors.position_m,
        r.final_state,
        r.estimated_final_position_error_m,
        r.final_alignment,
        r.final_map_points,
        r.frames_published,
        r.duration_s,
        dir.display()
    );
    assert!(
        r.final_yaw_error_deg.abs() < 0.6 * r.initial_errors.yaw_deg.abs(),
        "final yaw {} deg of initial {} deg",
        r.final_yaw_error_deg,
        r.initial_errors.yaw_deg
    );
    assert!(outcome.final_ground_truth.is_some());
    // The desired view, its keypoints, Figure 10 and every child's log.
    let out = dir.join("out");
    for f in [
        "desired.png",
        "desired.json",
        "figure10.png",
        "frames.log",
        "perception.log",
        "desired.log",
        "servo.log",
        "frames.mcap",
        "visual.avi",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    assert_eq!(outcome.figure10, Some(out.join("figure10.png")));
    foxglove_channels_match_the_ticks(&outcome.flight_log);
    what_perception_saw_holds_every_frame_the_servo_used(&outcome.flight_log, &out);
}

/// In simulated time the visual loop flies to the end: the visual demo's scenario with a
/// 10 Hz camera and 100 ms latency, every frame rendered and detected by the perception
/// process before the clock moves on, converges within the bounds against the
/// ground truth, and a second run flies exactly the same flight (the time series are equal
/// byte for byte), whatever else the machine is doing.
#[test]
fn in_simulated_time_the_visual_loop_converges_and_flies_the_same_flight_twice() {
    let _turn = ONE_FLIGHT_AT_A_TIME
        .lock()
        .unwrap_or_else(|e| e.into_inner());
    let model = model();
    assert!(model.is_file(), "{} missing", model.display());
    let dir = temp_dir("visual-lockstep");
    let text = std::fs::read_to_string(workspace_root().join(VISUAL_SCENARIO)).unwrap();
    let text = text.replacen(
        "[camera]\n",
        "[camera]\nframe_rate_hz = 10\nlatency_ms = 100\n",
        1,
    );
    assert!(text.contains("latency_ms = 100"), "{text}");
    let scenario = dir.join("scenario.toml");
    std::fs::write(&scenario, text).unwrap();
    let fly = |name: &str| {
        run_lockstep(&LockstepOptions {
            scenario: scenario.clone(),
            out: dir.join(name),
            prefix: crossvs_tests::unique_prefix(name),
            visual: VisualOptions {
                perception_bin: binaries().perception.clone(),
                model: model.clone(),
            },
            plots: false,
            duration_s: None,
            rate_hz: None,
            frame_timeout: std::time::Duration::from_secs(30),
        })
        .expect("the lock-step visual run")
    };
    let first = fly("first");
    let r = &first.result;
    assert!(r.converged, "{:?}", r.final_state);
    assert!(r.initial_errors.position_m > 4.0, "{:?}", r.initial_errors);
    assert!(
        r.final_relative_position_error <= 0.02,
        "final {} % of the distance",
        100.0 * r.final_relative_position_error
    );
    assert!(
        r.final_yaw_error_deg.abs() <= 2.0,
        "yaw {}",
        r.final_yaw_error_deg
    );
    // One frame every third tick, each answered.
    assert_eq!(first.counts.unanswered, 0);
    assert_eq!(first.counts.not_rendered, 0);
    assert_eq!(first.counts.frames, r.frames_published);
    assert!(
        first.counts.frames.abs_diff(r.ticks.div_ceil(3)) <= 1,
        "{} frames in {} ticks",
        first.counts.frames,
        r.ticks
    );
    for f in [
        "desired.json",
        "figure10.png",
        "frames.mcap",
        "visual.avi",
        "timeseries.csv",
    ] {
        assert!(dir.join("first").join(f).is_file(), "{f} missing");
    }
    let second = fly("second");
    let series = |name: &str| std::fs::read(dir.join(name).join("timeseries.csv")).unwrap();
    assert!(
        series("first") == series("second"),
        "the second flight differs: {:?} vs {:?}",
        first.result.final_position_error_m,
        second.result.final_position_error_m
    );
}

/// Perception's frame log (`--log-frames`) beside the flight log: every message validates
/// against its Foxglove schema (the independent reader), one image per keypoint set, and
/// every frame the servo used is in it with the same capture time.
fn what_perception_saw_holds_every_frame_the_servo_used(
    flight_log: &std::path::Path,
    out: &std::path::Path,
) {
    use perception_proc::frame_log::{IMAGE_TOPIC, KEYPOINTS_TOPIC};
    let frames_log = out.join("frames.mcap");
    let venv = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("foxglove-venv");
    let report = crossvs_foxglove::check::check_logs(&venv, &[&frames_log])
        .unwrap_or_else(|e| panic!("{e}"));
    let topics = &report[frames_log.to_str().unwrap()];
    let stamps = |topic: &str| -> Vec<u64> {
        topics[topic]["timestamps"]
            .as_array()
            .unwrap_or_else(|| panic!("{topic} in {topics}"))
            .iter()
            .map(|x| x.as_u64().unwrap())
            .collect()
    };
    let images = stamps(IMAGE_TOPIC);
    assert!(images.len() > 50, "{} images", images.len());
    assert_eq!(images.len(), stamps(KEYPOINTS_TOPIC).len());
    let log = crossvs_servo::flightlog::read_log(flight_log).unwrap();
    let used: std::collections::BTreeSet<u64> = log
        .records
        .iter()
        .filter(|r| r.has_frame == 1)
        .map(|r| r.frame.capture_time_ns)
        .collect();
    let logged: std::collections::BTreeSet<u64> = images.into_iter().collect();
    assert!(
        used.is_subset(&logged),
        "{} frames the servo used are not in the perception log",
        used.difference(&logged).count()
    );
}

/// The visual run's flight log opens in Foxglove: an independent reader (the `mcap` and
/// `jsonschema` packages from PyPI) validates every message of its Foxglove channels, and
/// their counts and time stamps follow from the tick records.
fn foxglove_channels_match_the_ticks(path: &std::path::Path) {
    use crossvs_servo::flightlog::foxglove::{KEYPOINTS_TOPIC, SCENE_TOPIC, TF_TOPIC};
    use shm_schemas::vehicle_flags::POSE_VALID;
    let log = crossvs_servo::flightlog::read_log(path).unwrap();
    let venv = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("foxglove-venv");
    let report =
        crossvs_foxglove::check::check_logs(&venv, &[path]).unwrap_or_else(|e| panic!("{e}"));
    let topics = &report[path.to_str().unwrap()];
    let u64s = |topic: &str, key: &str| -> Vec<u64> {
        let v = topics[topic][key]
            .as_array()
            .unwrap_or_else(|| panic!("{topic} in {topics}"));
        v.iter().map(|x| x.as_u64().unwrap()).collect()
    };
    // One annotation set per frame the servo used, stamped with its capture time.
    let mut frames: Vec<(u64, u64, u64)> = log
        .records
        .iter()
        .filter(|r| r.has_frame == 1)
        .map(|r| (r.frame.sequence, r.frame.capture_time_ns, r.now_ns))
        .collect();
    frames.dedup_by_key(|f| (f.0, f.1));
    assert!(frames.len() > 50, "{} frames", frames.len());
    assert_eq!(
        u64s(KEYPOINTS_TOPIC, "timestamps"),
        frames.iter().map(|f| f.1).collect::<Vec<_>>()
    );
    assert_eq!(
        u64s(KEYPOINTS_TOPIC, "log_times"),
        frames.iter().map(|f| f.2).collect::<Vec<_>>()
    );
    // Transforms on every tick with an estimated, desired or odometry pose.
    let posed: Vec<u64> = log
        .records
        .iter()
        .filter(|r| r.outputs.pose_flags != 0 || r.vehicle.flags & POSE_VALID != 0)
        .map(|r| r.now_ns)
        .collect();
    assert_eq!(u64s(TF_TOPIC, "log_times"), posed);
    // The last scene holds the map of its tick: the reconstructed car.
    let scene_times = u64s(SCENE_TOPIC, "log_times");
    let last = *scene_times.last().expect("a scene update");
    let record = log.records.iter().find(|r| r.now_ns == last).unwrap();
    let entities = topics[SCENE_TOPIC]["last"]["entities"].as_array().unwrap();
    let map = entities.iter().find(|e| e["id"] == "map").unwrap();
    assert_eq!(
        map["spheres"].as_array().unwrap().len() as u32,
        record.outputs.map_points
    );
    assert!(
        record.outputs.map_points >= 4,
        "{} map points",
        record.outputs.map_points
    );
}
