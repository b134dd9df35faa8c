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

use crossvs_sim::demo::{run_demo, DemoError, VisualOptions, MODEL, VISUAL_SCENARIO};
use crossvs_tests::{binaries, demo_options, temp_dir, workspace_root};

fn model() -> PathBuf {
    std::env::var_os("CROSSVS_KEYPOINT_MODEL")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join(MODEL))
}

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
    options.duration_s = Some(15.0);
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
        "final {} m of initial {} m",
        r.final_position_error_m,
        r.initial_errors.position_m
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
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    assert_eq!(outcome.figure10, Some(out.join("figure10.png")));
}
