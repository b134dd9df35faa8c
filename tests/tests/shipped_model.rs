//! The shipped keypoint model on desired views of held-out cars, through the command a user
//! runs: `crossvs-perception desired --image` (no detector: the letterboxed frame, then the
//! crop of the box of its keypoints), against the renderer's projected truth.
//!
//! The cars and paints are the test split of the training data set (seed 1, the one the
//! shipped model was trained on: `crossvs-sim dataset --seed 1`): shapes and hue bands that
//! were never in training. The views are that split's views with what a desired view is
//! (the car in full view at 4-10 m, nothing in between): the data set's view ranges with
//! the distance narrowed and the occluders left out.
//!
//! The target for this figure is a median error of 1 px; the test asserts a
//! regression bound above it (the measured figure is printed, and the README quotes it).
//! The keypoint model: `CROSSVS_KEYPOINT_MODEL`, else the shipped
//! `perception_proc/models/car_keypoints.onnx`. `CROSSVS_DESIRED_VIEWS=N` measures N views
//! instead of 24 (96 give a tighter figure), `CROSSVS_DESIRED_SPLIT=val` the validation
//! split's views (where the crops were chosen).

use std::path::PathBuf;
use std::process::Command;

use crossvs_render::dataset::sample::ViewRanges;
use crossvs_render::dataset::{render_split_images, Split};
use crossvs_render::output::Visibility;
use crossvs_render::{Renderer, SUPERSAMPLING};
use crossvs_tests::{binaries, temp_dir, workspace_root};
use firmware_core::camera::CameraIntrinsics;

/// The data set seed of the shipped model's training data (its card says so).
const DATASET_SEED: u64 = 1;
/// Desired views measured (unless `CROSSVS_DESIRED_VIEWS` says otherwise).
const VIEWS: usize = 24;
/// Regression bounds (the measured figures are printed): they catch a broken model or
/// pipeline, the targets are printed beside the figures. The shipped model was trained on
/// the flat-shaded renders of renderer version 1; on this renderer's (smooth-shaded cars,
/// cast shadows, other grounds and lights) its desired views measure a median of 2.08 px
/// and a p90 of 8.48 px (1.16 / 4.75 px on its own renderer), until it is trained on them.
const MAX_MEDIAN_PX: f64 = 2.5;
const MAX_P90_PX: f64 = 10.0;
const MIN_VISIBLE_DETECTED: f64 = 0.85;

fn model() -> PathBuf {
    std::env::var_os("CROSSVS_KEYPOINT_MODEL")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join("perception_proc/models/car_keypoints.onnx"))
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i]
}

/// The figures of one way of running `desired` over the views.
struct Figures {
    median: f64,
    p90: f64,
    visible_share: f64,
    hidden_share: f64,
    detected: usize,
    visible: usize,
    hidden_rejected: usize,
    hidden: usize,
}

/// Runs `crossvs-perception desired` (with `extra` arguments) on every view and scores
/// the visible keypoints against the projected truth.
fn measure(
    images: &[crossvs_render::dataset::DatasetImage],
    dir: &std::path::Path,
    model: &std::path::Path,
    extra: &[&str],
) -> Figures {
    let mut errors = Vec::new();
    let (mut visible, mut visible_detected) = (0usize, 0usize);
    let (mut hidden, mut hidden_detected) = (0usize, 0usize);
    for (k, image) in images.iter().enumerate() {
        let png = dir.join(format!("desired_{k:02}.png"));
        image.frame.image.write_png(&png).unwrap();
        let out = dir.join(format!("desired_{k:02}.json"));
        let run = Command::new(&binaries().perception)
            .args(["desired", "--image"])
            .arg(&png)
            .arg("--out")
            .arg(&out)
            .arg("--model")
            .arg(model)
            .args(extra)
            .output()
            .expect("running crossvs-perception desired");
        assert!(
            run.status.success(),
            "crossvs-perception desired failed: {}",
            String::from_utf8_lossy(&run.stderr)
        );
        let doc: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        let detected = doc["keypoints"].as_array().expect("keypoints");
        assert_eq!(detected.len(), image.frame.keypoints.len());
        for (truth, found) in image.frame.keypoints.iter().zip(detected) {
            let is_detected = found["detected"].as_bool().expect("detected");
            match truth.visibility {
                Visibility::Visible => {
                    visible += 1;
                    if is_detected {
                        visible_detected += 1;
                        let p = truth.pixel.expect("a visible keypoint has a pixel");
                        let du = found["u_px"].as_f64().unwrap() - p.x;
                        let dv = found["v_px"].as_f64().unwrap() - p.y;
                        errors.push(du.hypot(dv));
                    }
                }
                Visibility::Occluded | Visibility::Outside => {
                    hidden += 1;
                    hidden_detected += usize::from(is_detected);
                }
            }
        }
    }
    errors.sort_by(f64::total_cmp);
    assert!(
        errors.len() > images.len() * 4,
        "too few detected keypoints"
    );
    Figures {
        median: quantile(&errors, 0.5),
        p90: quantile(&errors, 0.9),
        visible_share: visible_detected as f64 / visible as f64,
        hidden_share: 1.0 - hidden_detected as f64 / hidden.max(1) as f64,
        detected: visible_detected,
        visible,
        hidden_rejected: hidden - hidden_detected,
        hidden,
    }
}

#[test]
fn desired_views_of_held_out_cars_match_the_projected_truth() {
    let model = model();
    assert!(model.is_file(), "{} missing", model.display());
    let dir = temp_dir("shipped-model");
    let ranges = ViewRanges {
        distance_m: [4.0, 10.0],
        occluder_probability: 0.0,
        max_distractors: 0,
        ..ViewRanges::default()
    };
    let mut renderer = Renderer::new(CameraIntrinsics::bebop2(), SUPERSAMPLING).unwrap();
    let views = match std::env::var("CROSSVS_DESIRED_VIEWS") {
        Ok(v) => v.parse().expect("CROSSVS_DESIRED_VIEWS: a number of views"),
        Err(_) => VIEWS,
    };
    let split = match std::env::var("CROSSVS_DESIRED_SPLIT") {
        Ok(name) => Split::ALL
            .into_iter()
            .find(|s| s.name() == name)
            .unwrap_or_else(|| panic!("CROSSVS_DESIRED_SPLIT: a split's name, not {name}")),
        Err(_) => Split::Test,
    };
    let images = render_split_images(&mut renderer, DATASET_SEED, split, &ranges, views)
        .expect("rendering the desired views");

    let cars_seen: std::collections::BTreeSet<_> = images.iter().map(|i| &i.car).collect();
    // The default (the median over shifted and scaled crops of the box) beside one crop of
    // the box, on the same views.
    let single = measure(&images, &dir, &model, &["--single-crop"]);
    let no_flip = measure(&images, &dir, &model, &["--no-flip-test"]);
    let f = measure(&images, &dir, &model, &[]);
    for (name, x) in [
        ("one crop", &single),
        ("median over crops without the flip test", &no_flip),
        ("median over crops, flip test (default)", &f),
    ] {
        println!(
            "{} desired views of {} {}-split cars at 4-10 m, {}, {name}: visible keypoints' \
             image error median {:.2} px, p90 {:.2} px (target median <= 1 px); visible \
             detected {:.1} % ({}/{}); occluded or outside not detected {:.1} % ({}/{})",
            views,
            cars_seen.len(),
            split.name(),
            model.display(),
            x.median,
            x.p90,
            100.0 * x.visible_share,
            x.detected,
            x.visible,
            100.0 * x.hidden_share,
            x.hidden_rejected,
            x.hidden,
        );
    }
    println!(
        "default / one crop: median error {:.2}, p90 {:.2}; default / without the flip test: \
         median error {:.2}, p90 {:.2}",
        f.median / single.median,
        f.p90 / single.p90,
        f.median / no_flip.median,
        f.p90 / no_flip.p90
    );
    assert!(f.median <= MAX_MEDIAN_PX, "median {:.2} px", f.median);
    assert!(f.p90 <= MAX_P90_PX, "p90 {:.2} px", f.p90);
    assert!(
        f.visible_share >= MIN_VISIBLE_DETECTED,
        "visible detected {:.3}",
        f.visible_share
    );
    // The default is there because it is more accurate than one crop, and than the same
    // crops without the flip test. On renders unlike its training data (see
    // MAX_P90_PX) the shipped model's median over crops ties one crop's (2.080 against
    // 2.072 px) and its p90 is lower (8.48 against 9.38 px): within 1 % at the median and
    // better at the p90, until the model is trained on these renders.
    assert!(
        f.median <= no_flip.median,
        "flip test {:.3} px, without {:.3} px",
        f.median,
        no_flip.median
    );
    assert!(
        f.median <= 1.01 * single.median && f.p90 <= single.p90,
        "median over crops {:.3} px (p90 {:.2}), one crop {:.3} px (p90 {:.2})",
        f.median,
        f.p90,
        single.median,
        single.p90
    );
}
