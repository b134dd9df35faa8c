//! The training tools (tools/keypoint_training, numpy side) against this crate: the crop
//! the network is trained on is the crop this process feeds it, and a training target's
//! peak decodes back through this crate's decoder to the keypoint it was made for.
//!
//! The Python is `common::python()` (numpy is all these scripts need; no torch in CI).

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{blank, draw_blob, model, runtime, scratch, Lcg};
use opencv::prelude::*;
use perception_proc::geometry::BoxPx;
use perception_proc::keypoint::{decode_keypoints, Heatmaps};
use perception_proc::{decode_heatmap, CropTransform, KeypointModel, SessionOptions};
use serde_json::{json, Value};
use shm_schemas::keypoint_flags;

const W: i32 = 856;
const H: i32 = 480;

fn tools_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tools/keypoint_training")
}

/// Runs tools/keypoint_training/conventions.py on `request`; returns its response.
fn conventions(dir: &Path, request: &Value) -> Value {
    let req = dir.join("request.json");
    let resp = dir.join("response.json");
    std::fs::write(&req, serde_json::to_vec(request).unwrap()).unwrap();
    let out = Command::new(common::python())
        .arg(tools_dir().join("conventions.py"))
        .arg(&req)
        .arg(&resp)
        .output()
        .expect("run conventions.py");
    assert!(
        out.status.success(),
        "conventions.py: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&std::fs::read(&resp).unwrap()).unwrap()
}

fn read_f32(path: &Path) -> Vec<f32> {
    std::fs::read(path)
        .unwrap()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect()
}

fn box_json(b: &Option<BoxPx>) -> Value {
    match b {
        Some(b) => json!([b.x_min, b.y_min, b.x_max, b.y_max]),
        None => Value::Null,
    }
}

/// The transform Python computed must be the crate's, to the last bit or nearly.
fn assert_same_transform(py: &Value, t: &CropTransform, what: &str) {
    for (key, want) in [
        ("scale", t.scale),
        ("offset_x", t.offset_x),
        ("offset_y", t.offset_y),
    ] {
        let got = py[key].as_f64().unwrap();
        assert!(
            (got - want).abs() <= 1e-12 * want.abs().max(1.0),
            "{what}: {key} {got} (python) vs {want} (rust)"
        );
    }
}

/// An image with every kind of content a warp can get wrong: noise (every sub-pixel
/// weight shows), hard edges, smooth gradients and blobs.
fn test_image() -> Mat {
    let mut img = blank(W, H, [0.0, 0.0, 0.0]);
    let mut rng = Lcg(2024);
    {
        let data = img.data_bytes_mut().unwrap();
        for y in 0..H as usize {
            for x in 0..W as usize {
                for c in 0..3 {
                    let i = (y * W as usize + x) * 3 + c;
                    data[i] = if x < 300 {
                        (rng.next() * 256.0) as u8
                    } else if (x / 37 + y / 23) % 2 == 0 {
                        (40 + 70 * c) as u8
                    } else {
                        ((x + 2 * y + 50 * c) % 256) as u8
                    };
                }
            }
        }
    }
    draw_blob(&mut img, 2, 612.3, 201.7, 9.0, 200.0);
    draw_blob(&mut img, 1, 455.8, 390.1, 4.0, 180.0);
    img
}

#[test]
fn training_crop_is_the_perception_crop() {
    let dir = scratch("training-crop");
    let img = test_image();
    let raw = dir.join("image.bgr");
    std::fs::write(&raw, img.data_bytes().unwrap()).unwrap();

    let rt = runtime();
    // kp_blobs states a non-trivial normalisation (mean 0.5,0.4,0.3, std 0.25,0.5,0.5).
    let mut kp = KeypointModel::load(&rt, &model("kp_blobs"), SessionOptions::default()).unwrap();
    let spec = kp.spec().clone();
    let boxes: Vec<Option<BoxPx>> = vec![
        // inside the image, wide
        Some(BoxPx {
            x_min: 350.2,
            y_min: 150.7,
            x_max: 470.9,
            y_max: 230.1,
        }),
        // tall, over the noise
        Some(BoxPx {
            x_min: 40.0,
            y_min: 20.5,
            x_max: 150.25,
            y_max: 300.0,
        }),
        // small: the crop magnifies (scale > 1)
        Some(BoxPx {
            x_min: 600.4,
            y_min: 190.3,
            x_max: 624.9,
            y_max: 214.6,
        }),
        // over the image corner: zero padding on two sides
        Some(BoxPx {
            x_min: 700.0,
            y_min: -60.0,
            x_max: 900.0,
            y_max: 120.0,
        }),
        // larger than the image
        Some(BoxPx {
            x_min: -100.0,
            y_min: -80.0,
            x_max: 950.0,
            y_max: 560.0,
        }),
        // no box: the whole frame letterboxed
        None,
    ];
    let request = json!({
        "image": {"path": raw, "width": W, "height": H},
        "mean": spec.mean, "std": spec.std,
        "input": [spec.input_width, spec.input_height],
        "heatmap": [spec.heatmap_width, spec.heatmap_height],
        "margin": spec.crop_margin,
        "crops": boxes.iter().map(|b| json!({"box": box_json(b)})).collect::<Vec<_>>(),
    });
    let resp = conventions(&dir, &request);
    // One 8-bit level after normalisation, per channel.
    let level: Vec<f32> = spec.std.iter().map(|s| 1.0 / (255.0 * s)).collect();
    let plane = (spec.input_width * spec.input_height) as usize;
    for (i, b) in boxes.iter().enumerate() {
        let t = match b {
            Some(b) => kp.crop_for(b).unwrap(),
            None => CropTransform::letterbox(W as u32, H as u32, 256, 256).unwrap(),
        };
        let py = &resp["crops"][i];
        assert_same_transform(py, &t, &format!("crop {i}"));
        kp.preprocess(&img, &t).unwrap();
        let rust = kp.input();
        let python = read_f32(&dir.join(py["file"].as_str().unwrap()));
        assert_eq!(rust.len(), python.len());
        let (mut differ, mut worst_levels) = (0usize, 0.0f32);
        for (j, (a, b)) in rust.iter().zip(&python).enumerate() {
            let d = (a - b).abs();
            if d > 1e-6 {
                differ += 1;
                worst_levels = worst_levels.max(d / level[j / plane]);
            }
        }
        // The numpy warp reproduces OpenCV's fixed-point arithmetic; allow a stray
        // rounding difference, never a shifted or blurred crop.
        assert!(
            differ * 10_000 <= rust.len() && worst_levels <= 1.01,
            "crop {i} ({b:?}): {differ} of {} values differ, worst {worst_levels} levels",
            rust.len()
        );
        println!(
            "crop {i}: scale {:.4}, {differ} of {} values differ (worst {worst_levels:.2} levels)",
            t.scale,
            rust.len()
        );
    }
}

#[test]
fn training_targets_decode_to_their_keypoints() {
    let dir = scratch("training-targets");
    let mut rng = Lcg(99);
    let mut cases = Vec::new();
    for c in 0..8 {
        let x0 = rng.next() * 600.0;
        let y0 = rng.next() * 300.0;
        let b = BoxPx {
            x_min: x0,
            y_min: y0,
            x_max: x0 + 40.0 + rng.next() * 300.0,
            y_max: y0 + 30.0 + rng.next() * 200.0,
        };
        // Keypoints inside the box at arbitrary sub-pixel places; every fourth occluded,
        // one per case outside the image.
        let kps: Vec<[f64; 3]> = (0..14)
            .map(|k| {
                let u = b.x_min + rng.next() * b.width();
                let v = b.y_min + rng.next() * b.height();
                if k == (c % 14) {
                    [-20.0, v, 0.0]
                } else if k % 4 == 3 {
                    [u, v, 1.0]
                } else {
                    [u, v, 2.0]
                }
            })
            .collect();
        cases.push((b, kps));
    }
    // Heatmaps the decoder must agree with the Python port on: noisy Gaussians, a flat
    // one, a border peak, negative values.
    let (hw, hh) = (64usize, 64usize);
    let mut hms = Vec::new();
    for k in 0..14 {
        let cx = 1.0 + rng.next() * 61.0;
        let cy = 1.0 + rng.next() * 61.0;
        let mut h =
            perception_proc::decode::gaussian_heatmap(hw, hh, cx, cy, 1.0 + 0.2 * k as f64, 0.8);
        for v in h.iter_mut() {
            *v += ((rng.next() - 0.5) * 0.04) as f32;
        }
        match k {
            0 => h.iter_mut().for_each(|v| *v = 0.25),
            1 => h[5] = 2.0,
            2 => h.iter_mut().for_each(|v| *v -= 0.5),
            _ => {}
        }
        hms.extend(h);
    }
    let hm_path = dir.join("decode.f32");
    std::fs::write(
        &hm_path,
        hms.iter()
            .flat_map(|v| v.to_le_bytes())
            .collect::<Vec<u8>>(),
    )
    .unwrap();
    let request = json!({
        "image_size": [W, H],
        "input": [256, 256], "heatmap": [64, 64], "sigma": 1.0, "margin": 1.25,
        "targets": cases.iter().map(|(b, k)| json!({"box": box_json(&Some(*b)), "keypoints": k})).collect::<Vec<_>>(),
        "decode": {"path": hm_path, "channels": 14},
    });
    let resp = conventions(&dir, &request);

    let mut worst = 0.0f64;
    for (i, (b, kps)) in cases.iter().enumerate() {
        let t = CropTransform::for_box(b, 1.25, 256, 256).unwrap();
        let py = &resp["targets"][i];
        assert_same_transform(py, &t, &format!("target {i}"));
        let data = read_f32(&dir.join(py["file"].as_str().unwrap()));
        let heat = Heatmaps {
            channels: 14,
            width: 64,
            height: 64,
            data,
        };
        let decoded = decode_keypoints(&heat, &t, W as u32, H as u32, 0.3);
        for (k, (kp, truth)) in decoded.iter().zip(kps).enumerate() {
            if truth[2] == 2.0 {
                // A sampled Gaussian decodes to 1e-3 cell; in image pixels that is
                // 1e-3 * stride / scale.
                let tol = 2e-3 * 4.0 / t.scale;
                let e = (kp.u_px - truth[0]).hypot(kp.v_px - truth[1]);
                worst = worst.max(e * t.scale / 4.0);
                assert!(
                    e < tol && kp.is_usable(),
                    "case {i} keypoint {k}: decoded ({}, {}) conf {} vs ({}, {}), error {e} px",
                    kp.u_px,
                    kp.v_px,
                    kp.confidence,
                    truth[0],
                    truth[1]
                );
            } else {
                // Occluded and outside keypoints have zero targets: never usable.
                assert_eq!(kp.confidence, 0.0, "case {i} keypoint {k}");
                assert!(kp.flags & keypoint_flags::LOW_CONFIDENCE != 0);
            }
        }
    }
    println!("worst target decoding error {worst:.2e} cells");

    // The Python decoder (validation, evaluation) is this crate's decoder.
    for k in 0..14 {
        let r = decode_heatmap(&hms[k * hw * hh..(k + 1) * hw * hh], hw, hh).unwrap();
        let p = &resp["decode"][k];
        let (px, py_, pk) = (
            p[0].as_f64().unwrap(),
            p[1].as_f64().unwrap(),
            p[2].as_f64().unwrap(),
        );
        assert!(
            (px - r.x).abs() < 1e-9
                && (py_ - r.y).abs() < 1e-9
                && (pk - r.peak as f64).abs() < 1e-7,
            "heatmap {k}: python ({px}, {py_}, {pk}) vs rust ({}, {}, {})",
            r.x,
            r.y,
            r.peak
        );
    }
}
