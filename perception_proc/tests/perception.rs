//! End-to-end tests of the perception process against models whose outputs are known
//! exactly (written by models/make_test_models.py) and images whose content the tests draw.

mod common;

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use common::{blank, draw_blob, model, runtime, scratch, truth, Lcg};
use opencv::core::{Mat, Size};
use opencv::prelude::*;
use opencv::{imgcodecs, videoio};
use perception_proc::desired::DesiredKeypoints;
use perception_proc::geometry::BoxPx;
use perception_proc::pipeline::STILL_CROPS;
use perception_proc::{
    BoxSource, CropTransform, Detector, DetectorConfig, Frame, FrameSource, KeypointModel,
    ModelError, Perception, PipelineConfig, Runtime, RuntimeError, SessionOptions, SourceError,
    SourceSpec, YoloLayout,
};
use shm_schemas::{keypoint_flags, KeypointFrame};

const BIN: &str = env!("CARGO_BIN_EXE_crossvs-perception");

fn frame_of(image: Mat) -> Frame {
    Frame {
        image,
        capture_time_ns: crossvs_clock::monotonic_ns(),
        index: 0,
        stream_time_ms: None,
        camera_id: None,
    }
}

fn pipeline(rt: &Runtime, kp: &str, detector: Option<&str>, tracking: bool) -> Perception {
    let keypoints = KeypointModel::load(rt, &model(kp), SessionOptions::default()).unwrap();
    let detector = detector.map(|d| {
        Detector::load(
            rt,
            &model(d),
            SessionOptions::default(),
            DetectorConfig::default(),
        )
        .unwrap()
    });
    Perception::new(
        keypoints,
        detector,
        PipelineConfig {
            tracking,
            // the test models' peaks are drawn around 0.3
            confidence_threshold: 0.3,
            ..PipelineConfig::default()
        },
    )
    .unwrap()
}

/// Where the README's crop contract puts heatmap cell (x, y) in the image, for a crop
/// region of side `side` (square input `input` px, heatmap stride `stride`) whose left/top
/// boundary is at continuous image coordinate (`left`, `top`).
fn expected_image_point(
    x: f64,
    y: f64,
    left: f64,
    top: f64,
    side: f64,
    input: f64,
    stride: f64,
) -> (f64, f64) {
    (
        left + stride * (x + 0.5) * side / input,
        top + stride * (y + 0.5) * side / input,
    )
}

#[test]
fn constant_model_peaks_land_where_the_contract_says() {
    let rt = runtime();
    let mut p = pipeline(&rt, "kp_constant", None, false);
    let t = truth("kp_constant");
    // 640x480, full-frame letterbox: region 640x640 centred on the image centre (319.5, 239.5).
    let result = p
        .process(&frame_of(blank(640, 480, [30.0, 60.0, 90.0])))
        .unwrap();
    assert_eq!(result.box_source, BoxSource::FullFrame);
    let f = &result.frame;
    assert_eq!(f.keypoint_count, 14);
    assert_eq!((f.image_width_px, f.image_height_px), (640, 480));
    assert_eq!(f.bbox.valid, 0);
    let (left, top) = (319.5 - 320.0, 239.5 - 320.0);
    for (k, peak) in t["peaks_heatmap_cells"]
        .as_array()
        .unwrap()
        .iter()
        .enumerate()
    {
        let (x, y) = (peak["x"].as_f64().unwrap(), peak["y"].as_f64().unwrap());
        let (u, v) = expected_image_point(x, y, left, top, 640.0, 256.0, 4.0);
        let kp = f.keypoints[k];
        // 1e-3 heatmap cells of decoding error is 0.01 image pixels at 10 px per cell.
        assert!(
            (kp.u_px - u).abs() < 0.02 && (kp.v_px - v).abs() < 0.02,
            "keypoint {k}: {kp:?} vs ({u}, {v})"
        );
        let cell = peak["peak_cell_value"].as_f64().unwrap() as f32;
        assert!(
            (kp.confidence - cell).abs() < 1e-6,
            "keypoint {k}: confidence {} vs {cell}",
            kp.confidence
        );
        // Peaks in the letterbox padding (outside the image) are reported, not DETECTED.
        let inside = u >= 0.0 && v >= 0.0 && u <= 640.0 && v <= 480.0;
        let low = peak["amplitude"].as_f64().unwrap() < 0.3 || !inside;
        assert_eq!(
            kp.flags & keypoint_flags::DETECTED != 0,
            inside,
            "keypoint {k}"
        );
        assert_eq!(
            kp.flags & keypoint_flags::LOW_CONFIDENCE != 0,
            low,
            "keypoint {k} flags {}",
            kp.flags
        );
    }
    // Keypoints 3 and 13 are below the threshold: flagged, still reported.
    assert!(f.keypoints().iter().filter(|k| k.is_usable()).count() >= 8);
    assert!(!f.keypoints[3].is_usable() && !f.keypoints[13].is_usable());
    // The publisher sets the publish time; the rest must already be a valid frame.
    let published = KeypointFrame {
        publish_time_ns: crossvs_clock::monotonic_ns(),
        ..*f
    };
    assert_eq!(published.validate(None), Ok(()));
    // The decoy output (first stack) has its peaks mirrored: reading it would fail above.
    assert_eq!(p.keypoint_model().spec().output_name, "heatmaps");
}

/// Draws red blob k of the kp_blobs model in a 512x512 image: tile k of the 4x4 grid is image
/// region [128 c, 128 c + 128) x [128 r, 128 r + 128) at the full-frame letterbox scale 0.5.
fn blob_positions(seed: u64) -> Vec<(f64, f64)> {
    let mut rng = Lcg(seed);
    (0..14)
        .map(|k| {
            let (r, c) = ((k / 4) as f64, (k % 4) as f64);
            (
                128.0 * c + 64.0 + (rng.next() - 0.5) * 40.0,
                128.0 * r + 64.0 + (rng.next() - 0.5) * 40.0,
            )
        })
        .collect()
}

fn blob_image(positions: &[(f64, f64)], dim: &[usize]) -> Mat {
    let mut img = blank(512, 512, [0.0, 40.0, 0.0]);
    for (k, &(x, y)) in positions.iter().enumerate() {
        let amp = if dim.contains(&k) { 60.0 } else { 250.0 };
        draw_blob(&mut img, 2, x, y, 8.0, amp);
    }
    img
}

#[test]
fn blob_model_finds_the_drawn_blobs() {
    let rt = runtime();
    let mut p = pipeline(&rt, "kp_blobs", None, false);
    let spec = p.keypoint_model().spec().clone();
    assert_eq!(spec.mean, [0.5, 0.4, 0.3]);
    assert_eq!(spec.std, [0.25, 0.5, 0.5]);
    let mut worst = 0.0f64;
    for seed in 1..4 {
        let pos = blob_positions(seed);
        let result = p.process(&frame_of(blob_image(&pos, &[5]))).unwrap();
        for (k, &(x, y)) in pos.iter().enumerate() {
            let kp = result.frame.keypoints[k];
            let err = (kp.u_px - x).hypot(kp.v_px - y);
            worst = worst.max(err);
            assert!(err < 0.5, "seed {seed} keypoint {k}: {kp:?} vs ({x}, {y})");
            if k == 5 {
                // A dim blob (amplitude 60/255 = 0.24 before pooling): flagged.
                assert!(kp.flags & keypoint_flags::LOW_CONFIDENCE != 0, "{kp:?}");
            } else {
                assert!(kp.is_usable(), "keypoint {k}: {kp:?}");
                assert!(
                    kp.confidence > 0.6 && kp.confidence <= 1.0,
                    "keypoint {k}: {kp:?}"
                );
            }
        }
    }
    eprintln!("worst blob error {worst:.3} px");
    // Swapped channels would feed the model the blue channel (all zero): no peak at all.
    let pos = blob_positions(9);
    let mut img = blank(512, 512, [0.0, 0.0, 0.0]);
    for &(x, y) in &pos {
        draw_blob(&mut img, 0, x, y, 8.0, 250.0);
    }
    let result = p.process(&frame_of(img)).unwrap();
    assert!(result.frame.keypoints().iter().all(|k| !k.is_usable()));
}

#[test]
fn crop_transform_round_trips_and_matches_opencv_warp() {
    let mut rng = Lcg(42);
    for _ in 0..50 {
        let x0 = rng.next() * 600.0 - 50.0;
        let y0 = rng.next() * 400.0 - 50.0;
        let b = BoxPx {
            x_min: x0,
            y_min: y0,
            x_max: x0 + 10.0 + rng.next() * 300.0,
            y_max: y0 + 10.0 + rng.next() * 300.0,
        };
        let t = CropTransform::for_box(&b, 1.25, 256, 192).unwrap();
        for _ in 0..10 {
            let (u, v) = (rng.next() * 640.0, rng.next() * 480.0);
            let (x, y) = t.image_to_input(u, v);
            let (u2, v2) = t.input_to_image(x, y);
            assert!((u - u2).abs() < 1e-9 && (v - v2).abs() < 1e-9);
        }
        // The region contains the box, centred, with the input's aspect ratio.
        let r = t.region();
        assert!(r.x_min <= b.x_min + 1e-9 && r.x_max >= b.x_max - 1e-9);
        assert!(r.y_min <= b.y_min + 1e-9 && r.y_max >= b.y_max - 1e-9);
        assert!((r.width() / r.height() - 256.0 / 192.0).abs() < 1e-9);
    }
    // OpenCV as the independent truth: a blob drawn at (u, v) and warped with the transform's
    // matrix must have its centroid at image_to_input(u, v).
    let mut img = blank(640, 480, [0.0, 0.0, 0.0]);
    let (u, v) = (401.3, 187.8);
    draw_blob(&mut img, 1, u, v, 6.0, 250.0);
    let b = BoxPx {
        x_min: 350.0,
        y_min: 150.0,
        x_max: 470.0,
        y_max: 230.0,
    };
    let t = CropTransform::for_box(&b, 1.25, 256, 256).unwrap();
    let m = Mat::from_slice_2d(&t.affine_matrix()).unwrap();
    let mut out = Mat::default();
    opencv::imgproc::warp_affine(
        &img,
        &mut out,
        &m,
        Size::new(256, 256),
        opencv::imgproc::INTER_LINEAR,
        opencv::core::BORDER_CONSTANT,
        opencv::core::Scalar::all(0.0),
    )
    .unwrap();
    let data = out.data_bytes().unwrap();
    let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
    for y in 0..256 {
        for x in 0..256 {
            let g = data[(y * 256 + x) * 3 + 1] as f64;
            sx += g * x as f64;
            sy += g * y as f64;
            sw += g;
        }
    }
    let (ex, ey) = t.image_to_input(u, v);
    assert!(
        (sx / sw - ex).abs() < 0.05 && (sy / sw - ey).abs() < 0.05,
        "centroid ({}, {}) vs ({ex}, {ey})",
        sx / sw,
        sy / sw
    );
}

/// Truth boxes of the detector models mapped to a 640x480 image: the 320x320 letterbox has
/// scale 0.5 and 40 px of padding above, and image edges are at -0.5 in the pixel-centre
/// convention.
fn expected_detector_box(b: &serde_json::Value) -> BoxPx {
    let g = |k: &str| b[k].as_f64().unwrap();
    let (cx, cy, w, h) = (g("cx"), g("cy"), g("w"), g("h"));
    BoxPx {
        x_min: (cx - w / 2.0) / 0.5 - 0.5,
        y_min: (cy - h / 2.0 - 40.0) / 0.5 - 0.5,
        x_max: (cx + w / 2.0) / 0.5 - 0.5,
        y_max: (cy + h / 2.0 - 40.0) / 0.5 - 0.5,
    }
}

#[test]
fn detector_layouts_give_the_known_car_boxes_after_nms() {
    let rt = runtime();
    for (name, layout) in [
        ("det_yolov8", YoloLayout::V8),
        ("det_yolov5", YoloLayout::V5),
    ] {
        let t = truth(name);
        let mut d = Detector::load(
            &rt,
            &model(name),
            SessionOptions::default(),
            DetectorConfig::default(),
        )
        .unwrap();
        assert_eq!(d.layout(), layout, "{name}");
        assert_eq!(d.car_class(), 2);
        let dets = d.detect(&blank(640, 480, [0.0, 0.0, 0.0])).unwrap();
        let boxes = t["boxes_input_px_cxcywh"].as_array().unwrap();
        let want: Vec<usize> = t["expected_cars_after_nms_score_0.25_iou_0.45"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as usize)
            .collect();
        assert_eq!(dets.len(), want.len(), "{name}: {dets:?}");
        for (det, &i) in dets.iter().zip(&want) {
            let e = expected_detector_box(&boxes[i]);
            for (a, b) in [
                (det.bbox.x_min, e.x_min),
                (det.bbox.y_min, e.y_min),
                (det.bbox.x_max, e.x_max),
                (det.bbox.y_max, e.y_max),
            ] {
                assert!((a - b).abs() < 1e-3, "{name}: {det:?} vs {e:?}");
            }
            assert!((det.score as f64 - boxes[i]["score"].as_f64().unwrap()).abs() < 1e-5);
        }
    }
}

#[test]
fn detector_box_drives_the_crop() {
    let rt = runtime();
    let mut p = pipeline(&rt, "kp_constant", Some("det_yolov8"), true);
    let t = truth("kp_constant");
    let det = expected_detector_box(&truth("det_yolov8")["boxes_input_px_cxcywh"][0]);
    let result = p
        .process(&frame_of(blank(640, 480, [10.0, 10.0, 10.0])))
        .unwrap();
    assert_eq!(result.box_source, BoxSource::Detector);
    let f = &result.frame;
    assert_eq!(f.bbox.valid, 1);
    assert!((f.bbox.score - 0.9).abs() < 1e-6);
    assert!((f.bbox.x_min_px as f64 - det.x_min).abs() < 1e-3);
    // Square region of side 1.25 * max(w, h) centred on the box.
    let side = 1.25 * det.width().max(det.height());
    let (cx, cy) = det.centre();
    for (k, peak) in t["peaks_heatmap_cells"]
        .as_array()
        .unwrap()
        .iter()
        .enumerate()
    {
        let (x, y) = (peak["x"].as_f64().unwrap(), peak["y"].as_f64().unwrap());
        let (u, v) = expected_image_point(x, y, cx - side / 2.0, cy - side / 2.0, side, 256.0, 4.0);
        let kp = f.keypoints[k];
        let inside = u >= 0.0 && v >= 0.0 && u <= 640.0 && v <= 480.0;
        assert!(
            (kp.u_px - u).abs() < 0.01 && (kp.v_px - v).abs() < 0.01,
            "keypoint {k}"
        );
        assert_eq!(
            kp.flags & keypoint_flags::DETECTED != 0,
            inside,
            "keypoint {k}"
        );
    }
    // The publisher sets the publish time; the rest must already be a valid frame.
    let published = KeypointFrame {
        publish_time_ns: crossvs_clock::monotonic_ns(),
        ..*f
    };
    assert_eq!(published.validate(None), Ok(()));
}

#[test]
fn tracking_boxes_the_previous_keypoints() {
    let rt = runtime();
    let mut p = pipeline(&rt, "kp_constant", None, true);
    let img = blank(640, 480, [0.0, 0.0, 0.0]);
    let first = p.process(&frame_of(img.clone())).unwrap();
    assert_eq!(first.box_source, BoxSource::FullFrame);
    let usable: Vec<_> = first
        .frame
        .keypoints()
        .iter()
        .filter(|k| k.is_usable())
        .copied()
        .collect();
    assert!(usable.len() >= 4);
    let second = p.process(&frame_of(img)).unwrap();
    assert_eq!(second.box_source, BoxSource::Tracking);
    let (x0, x1) = usable.iter().fold((f64::MAX, f64::MIN), |a, k| {
        (a.0.min(k.u_px), a.1.max(k.u_px))
    });
    let (y0, y1) = usable.iter().fold((f64::MAX, f64::MIN), |a, k| {
        (a.0.min(k.v_px), a.1.max(k.v_px))
    });
    let b = second.bbox;
    assert!(
        (b.centre().0 - 0.5 * (x0 + x1)).abs() < 1e-9
            && (b.centre().1 - 0.5 * (y0 + y1)).abs() < 1e-9
    );
    assert!(
        (b.width() - 1.1 * (x1 - x0)).abs() < 1e-9 && (b.height() - 1.1 * (y1 - y0)).abs() < 1e-9
    );
    p.reset_tracking();
    let third = p
        .process(&frame_of(blank(640, 480, [0.0, 0.0, 0.0])))
        .unwrap();
    assert_eq!(third.box_source, BoxSource::FullFrame);
    // A still image: the second pass's crop, the same however often, and no history left.
    let still = p
        .process_still(&frame_of(blank(640, 480, [0.0, 0.0, 0.0])))
        .unwrap();
    assert_eq!(still.box_source, BoxSource::Tracking);
    assert_eq!(still.bbox, second.bbox);
    let again = p
        .process_still(&frame_of(blank(640, 480, [0.0, 0.0, 0.0])))
        .unwrap();
    assert_eq!(again.frame.keypoints(), still.frame.keypoints());
    let after = p
        .process(&frame_of(blank(640, 480, [0.0, 0.0, 0.0])))
        .unwrap();
    assert_eq!(after.box_source, BoxSource::FullFrame);
    // Tracking off: the first pass stands.
    let mut off = pipeline(&rt, "kp_constant", None, false);
    let single = off
        .process_still(&frame_of(blank(640, 480, [0.0, 0.0, 0.0])))
        .unwrap();
    assert_eq!(single.box_source, BoxSource::FullFrame);
}

#[test]
fn a_still_is_the_median_over_shifted_and_scaled_crops_of_its_box() {
    let rt = runtime();
    let one_crop = |still_crops| {
        let keypoints =
            KeypointModel::load(&rt, &model("kp_constant"), SessionOptions::default()).unwrap();
        Perception::new(
            keypoints,
            None,
            PipelineConfig {
                confidence_threshold: 0.3,
                still_crops,
                ..PipelineConfig::default()
            },
        )
        .unwrap()
    };
    let img = blank(640, 480, [0.0, 0.0, 0.0]);
    let single = one_crop(false)
        .process_still(&frame_of(img.clone()))
        .unwrap();
    let crops = one_crop(true).process_still(&frame_of(img)).unwrap();
    assert_eq!(single.passes, 2);
    assert_eq!(crops.passes as usize, 1 + STILL_CROPS.len());
    assert_eq!(crops.bbox, single.bbox);
    // The constant model puts each keypoint at one point of the crop, so a shifted crop
    // moves it by the shift: the shifts are symmetric and the scales straddle 1, so the
    // median is the box's own crop.
    for (a, b) in crops.frame.keypoints().iter().zip(single.frame.keypoints()) {
        assert_eq!(a.is_usable(), b.is_usable());
        if b.is_usable() {
            assert!((a.u_px - b.u_px).abs() < 1e-6 && (a.v_px - b.v_px).abs() < 1e-6);
        }
    }
}

/// Blob positions of frame `i` of the test video: frame 0's positions shifted by 1.7 px per frame.
fn video_positions(i: usize) -> Vec<(f64, f64)> {
    blob_positions(5)
        .into_iter()
        .map(|(x, y)| (x + 1.7 * i as f64 - 10.0, y - 1.3 * i as f64 + 8.0))
        .collect()
}

fn write_blob_video(path: &Path, frames: usize) {
    let fourcc = videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
    let mut w = videoio::VideoWriter::new(
        path.to_str().unwrap(),
        fourcc,
        30.0,
        Size::new(512, 512),
        true,
    )
    .unwrap();
    assert!(w.is_opened().unwrap(), "OpenCV cannot write MJPG");
    for i in 0..frames {
        w.write(&blob_image(&video_positions(i), &[])).unwrap();
    }
    w.release().unwrap();
}

#[test]
fn video_file_source_end_to_end() {
    let dir = scratch("video");
    let path = dir.join("blobs.avi");
    const N: usize = 12;
    write_blob_video(&path, N);
    let spec = SourceSpec::parse(path.to_str().unwrap()).unwrap();
    assert_eq!(spec, SourceSpec::Video(path.clone()));
    let mut source = FrameSource::open(&spec).unwrap();
    assert!(!source.is_live());
    let rt = runtime();
    let mut p = pipeline(&rt, "kp_blobs", None, false);
    let mut previous = None;
    let mut count = 0;
    let mut worst = 0.0f64;
    while let Some(frame) = source.next_frame().unwrap() {
        assert_eq!(frame.index, count as u64);
        assert_eq!((frame.width(), frame.height()), (512, 512));
        assert!(frame.capture_time_ns <= crossvs_clock::monotonic_ns());
        if let Some(prev) = previous {
            assert!(frame.capture_time_ns > prev);
        }
        previous = Some(frame.capture_time_ns);
        let result = p.process(&frame).unwrap();
        assert_eq!(result.frame.capture_time_ns, frame.capture_time_ns);
        for (k, &(x, y)) in video_positions(count).iter().enumerate() {
            let kp = result.frame.keypoints[k];
            let err = (kp.u_px - x).hypot(kp.v_px - y);
            worst = worst.max(err);
            // MJPG compression adds to the blob test's 0.5 px.
            assert!(
                err < 0.8 && kp.is_usable(),
                "frame {count} keypoint {k}: {kp:?} vs ({x}, {y})"
            );
        }
        count += 1;
    }
    eprintln!("worst video error {worst:.3} px");
    assert_eq!(count, N);
    assert_eq!(source.dropped(), 0);
}

#[test]
fn image_and_folder_sources() {
    let dir = scratch("folder");
    for (i, name) in ["b.png", "a.png", "c.jpg"].iter().enumerate() {
        let img = blank(64 + 8 * i as i32, 48, [i as f64 * 50.0, 0.0, 0.0]);
        assert!(imgcodecs::imwrite_def(dir.join(name).to_str().unwrap(), &img).unwrap());
    }
    std::fs::write(dir.join("notes.txt"), "not an image").unwrap();
    let spec = SourceSpec::parse(dir.to_str().unwrap()).unwrap();
    assert_eq!(spec, SourceSpec::Folder(dir.clone()));
    let mut s = FrameSource::open(&spec).unwrap();
    let widths: Vec<u32> = std::iter::from_fn(|| s.next_frame().unwrap())
        .map(|f| f.width())
        .collect();
    // File-name order: a.png (72), b.png (64), c.jpg (80).
    assert_eq!(widths, vec![72, 64, 80]);

    let one = SourceSpec::parse(dir.join("a.png").to_str().unwrap()).unwrap();
    assert!(matches!(one, SourceSpec::Image(_)));
    let f = FrameSource::open(&one)
        .unwrap()
        .next_frame()
        .unwrap()
        .unwrap();
    assert_eq!((f.width(), f.height()), (72, 48));

    // Errors, each typed.
    std::fs::write(dir.join("broken.png"), "not a png").unwrap();
    let broken = FrameSource::open(&SourceSpec::Image(dir.join("broken.png")))
        .unwrap()
        .next_frame();
    assert!(
        matches!(broken, Err(SourceError::UnreadableImage { .. })),
        "{broken:?}"
    );
    let empty = scratch("empty-folder");
    assert!(matches!(
        FrameSource::open(&SourceSpec::Folder(empty)),
        Err(SourceError::EmptyFolder { .. })
    ));
    assert!(matches!(
        SourceSpec::parse("/no/such/file.avi"),
        Err(SourceError::NotFound { .. })
    ));
    std::fs::write(dir.join("junk.avi"), "not a video").unwrap();
    assert!(FrameSource::open(&SourceSpec::Video(dir.join("junk.avi"))).is_err());
    assert_eq!(
        SourceSpec::parse("camera:2").unwrap(),
        SourceSpec::Camera(2)
    );
    assert_eq!(SourceSpec::parse("0").unwrap(), SourceSpec::Camera(0));
    std::fs::write(dir.join("bebop.sdp"), "v=0\n").unwrap();
    assert!(matches!(
        SourceSpec::parse(dir.join("bebop.sdp").to_str().unwrap()).unwrap(),
        SourceSpec::Sdp(_)
    ));
}

#[test]
fn bad_models_give_clear_errors() {
    let rt = runtime();
    let opts = SessionOptions::default();
    let e = KeypointModel::load(&rt, &model("kp_wrong_rank"), opts).unwrap_err();
    assert!(matches!(e, ModelError::Contract { .. }), "{e}");
    assert!(e.to_string().contains("[1, 14, 4096]"), "{e}");
    let e = KeypointModel::load(&rt, &model("kp_gray_input"), opts).unwrap_err();
    assert!(
        matches!(e, ModelError::Contract { .. }) && e.to_string().contains("[1, 1, 256, 256]"),
        "{e}"
    );
    // A detector is not a keypoint model and vice versa.
    let e = KeypointModel::load(&rt, &model("det_yolov8"), opts).unwrap_err();
    assert!(matches!(e, ModelError::Contract { .. }), "{e}");
    let e =
        Detector::load(&rt, &model("kp_constant"), opts, DetectorConfig::default()).unwrap_err();
    assert!(matches!(e, ModelError::Contract { .. }), "{e}");
    // A gray image is refused by the models (the pipeline only passes BGR frames).
    let gray = Mat::new_rows_cols_with_default(
        48,
        64,
        opencv::core::CV_8UC1,
        opencv::core::Scalar::all(0.0),
    )
    .unwrap();
    let mut d = Detector::load(&rt, &model("det_yolov8"), opts, DetectorConfig::default()).unwrap();
    assert!(matches!(d.detect(&gray), Err(ModelError::BadImage { .. })));
    let mut kp = KeypointModel::load(&rt, &model("kp_constant"), opts).unwrap();
    let crop = CropTransform::letterbox(64, 48, 256, 256).unwrap();
    assert!(matches!(
        kp.preprocess(&gray, &crop),
        Err(ModelError::BadImage { .. })
    ));

    let dir = scratch("corrupt");
    let corrupt = dir.join("corrupt.onnx");
    let mut bytes = std::fs::read(model("kp_constant")).unwrap();
    bytes.truncate(bytes.len() / 3);
    for b in bytes.iter_mut().take(64) {
        *b = b.wrapping_mul(31).wrapping_add(7);
    }
    std::fs::write(&corrupt, &bytes).unwrap();
    let e = KeypointModel::load(&rt, &corrupt, opts).unwrap_err();
    assert!(matches!(e, ModelError::Load { .. }), "{e}");
    let e = KeypointModel::load(&rt, &dir.join("missing.onnx"), opts).unwrap_err();
    assert!(matches!(e, ModelError::NotFound { .. }), "{e}");

    // A sidecar that contradicts the model is refused.
    let copy = dir.join("kp.onnx");
    std::fs::copy(model("kp_constant"), &copy).unwrap();
    std::fs::write(dir.join("kp.json"), r#"{"input_width": 128}"#).unwrap();
    let e = KeypointModel::load(&rt, &copy, opts).unwrap_err();
    assert!(
        e.to_string()
            .contains("input width is 256 in the model but 128"),
        "{e}"
    );
    std::fs::write(dir.join("kp.json"), r#"{"input_std": [1, 0, 1]}"#).unwrap();
    assert!(matches!(
        KeypointModel::load(&rt, &copy, opts),
        Err(ModelError::Description { .. })
    ));
    std::fs::write(
        dir.join("kp.json"),
        r#"{"input_mean": [0.1, 0.2, 0.3], "crop_margin": 1.5}"#,
    )
    .unwrap();
    let m = KeypointModel::load(&rt, &copy, opts).unwrap();
    assert_eq!(m.spec().mean, [0.1, 0.2, 0.3]);
    assert_eq!(m.spec().crop_margin, 1.5);
}

#[test]
fn keypoint_models_must_output_the_car_keypoints() {
    let rt = runtime();
    let opts = SessionOptions::default();
    let e = KeypointModel::load(&rt, &model("kp_13_keypoints"), opts).unwrap_err();
    assert!(
        matches!(
            e,
            ModelError::KeypointCount {
                found: 13,
                expected: 14,
                ..
            }
        ),
        "{e}"
    );
    // The message says what the order must be.
    assert!(
        e.to_string()
            .contains("L_F_WheelCenter,R_F_WheelCenter,L_B_WheelCenter"),
        "{e}"
    );
    let e = KeypointModel::load(&rt, &model("kp_swapped"), opts).unwrap_err();
    assert!(
        matches!(
            &e,
            ModelError::KeypointNames {
                index: 4,
                found,
                expected: "L_HeadLight",
                ..
            } if found == "R_HeadLight"
        ),
        "{e}"
    );

    // Names from a sidecar are checked the same way (and win over the metadata).
    let dir = scratch("category");
    let names: Vec<&str> = firmware_core::category::CAR_KEYPOINT_NAMES.to_vec();
    let mut misnamed = names.clone();
    misnamed[9] = "RightMirror";
    let copy = dir.join("kp.onnx");
    std::fs::copy(model("kp_constant"), &copy).unwrap();
    std::fs::write(
        dir.join("kp.json"),
        serde_json::json!({ "keypoint_names": misnamed }).to_string(),
    )
    .unwrap();
    let e = KeypointModel::load(&rt, &copy, opts).unwrap_err();
    assert!(
        matches!(&e, ModelError::KeypointNames { index: 9, found, .. } if found == "RightMirror"),
        "{e}"
    );
    // A sidecar with the car's names in order makes the swapped model loadable.
    let swapped = dir.join("swapped.onnx");
    std::fs::copy(model("kp_swapped"), &swapped).unwrap();
    std::fs::write(
        dir.join("swapped.json"),
        serde_json::json!({ "keypoint_names": names }).to_string(),
    )
    .unwrap();
    let m = KeypointModel::load(&rt, &swapped, opts).unwrap();
    assert_eq!(m.spec().names, names);
}

/// Runs the binary and returns (exit code, stderr).
fn run_bin(args: &[&str], env: &[(&str, &str)]) -> (Option<i32>, String) {
    let mut c = Command::new(BIN);
    c.args(args).env("RUST_LOG", "warn");
    for (k, v) in env {
        c.env(k, v);
    }
    let out = c.output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn missing_or_wrong_runtime_gives_a_clear_error_not_a_panic() {
    let m = model("kp_constant");
    let m = m.to_str().unwrap();
    let dir = scratch("runtime");
    // Missing file.
    let (code, err) = run_bin(
        &["info", "--model", m],
        &[("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so")],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("does not exist") && err.contains("pip install"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    // Not a shared library.
    let junk = dir.join("libonnxruntime.so.1.99.0");
    std::fs::write(&junk, b"\x7fELF garbage").unwrap();
    let (code, err) = run_bin(
        &["info", "--model", m],
        &[("ORT_DYLIB_PATH", junk.to_str().unwrap())],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("could not load ONNX Runtime library") && err.contains("pip install"),
        "{err}"
    );
    // A real shared library that is not ONNX Runtime (the C math library).
    let libm = [
        "/lib/x86_64-linux-gnu/libm.so.6",
        "/usr/lib/x86_64-linux-gnu/libm.so.6",
        "/lib64/libm.so.6",
    ]
    .into_iter()
    .find(|p| Path::new(p).is_file())
    .expect("libm.so.6");
    let (code, err) = run_bin(&["info", "--model", m], &[("ORT_DYLIB_PATH", libm)]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("is not ONNX Runtime") && err.contains("pip install"),
        "{err}"
    );
    assert!(matches!(
        Runtime::load(Some(Path::new(libm))),
        Err(RuntimeError::NotOnnxRuntime { .. })
    ));

    // In-process: the same checks return typed errors.
    assert!(matches!(
        Runtime::load(Some(Path::new("/nonexistent/lib.so"))),
        Err(RuntimeError::Missing { .. })
    ));
    assert!(matches!(
        Runtime::load(Some(&junk)),
        Err(RuntimeError::Dlopen { .. })
    ));
}

/// A fake ONNX Runtime that reports version 1.16.0, compiled with the system C compiler.
#[test]
fn too_old_runtime_is_refused_with_its_version() {
    let dir = scratch("old-runtime");
    let src = dir.join("fake.c");
    std::fs::write(
        &src,
        r#"
typedef struct { const void* (*GetApi)(unsigned); const char* (*GetVersionString)(void); } OrtApiBase;
static const void* get_api(unsigned v) { (void)v; return 0; }
static const char* version(void) { return "1.16.0"; }
static const OrtApiBase base = { get_api, version };
const OrtApiBase* OrtGetApiBase(void) { return &base; }
"#,
    )
    .unwrap();
    let lib = dir.join("libonnxruntime.so.1.16.0");
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".into());
    let status = Command::new(&cc)
        .args(["-shared", "-fPIC", "-o"])
        .arg(&lib)
        .arg(&src)
        .status()
        .unwrap_or_else(|e| panic!("C compiler {cc:?} (needed to build a fake old runtime): {e}"));
    assert!(status.success());
    match Runtime::load(Some(&lib)) {
        Err(RuntimeError::TooOld { version, .. }) => assert_eq!(version, "1.16.0"),
        other => panic!("expected TooOld, got {other:?}"),
    }
    let m = model("kp_constant");
    let (code, err) = run_bin(
        &[
            "info",
            "--model",
            m.to_str().unwrap(),
            "--ort-lib",
            lib.to_str().unwrap(),
        ],
        &[],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("version 1.16.0") && err.contains("1.31 or newer"),
        "{err}"
    );
}

#[test]
fn desired_subcommand_writes_the_documented_json() {
    let dir = scratch("desired");
    let img = dir.join("desired.png");
    assert!(
        imgcodecs::imwrite_def(img.to_str().unwrap(), &blank(640, 480, [1.0, 2.0, 3.0])).unwrap()
    );
    let out = dir.join("desired.json");
    let lib = common::ort_lib();
    let (code, err) = run_bin(
        &[
            "desired",
            "--image",
            img.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--model",
            model("kp_constant").to_str().unwrap(),
            "--ort-lib",
            lib.to_str().unwrap(),
            // The test models' heatmaps do not mirror with the image: no flip test.
            "--no-flip-test",
        ],
        &[],
    );
    assert_eq!(code, Some(0), "{err}");
    let d = DesiredKeypoints::load(&out).unwrap();
    assert_eq!((d.image_width_px, d.image_height_px), (640, 480));
    assert_eq!(d.keypoints.len(), 14);
    assert_eq!(d.keypoints[0].name.as_deref(), Some("L_F_WheelCenter"));
    assert_eq!(d.keypoints[13].name.as_deref(), Some("R_B_RoofTop"));
    // Without a detector: a first pass on the letterboxed image (640x640 region centred on
    // (319.5, 239.5)), then a second on the crop of the box of the first pass's usable
    // keypoints grown 10 % (the tracking box), with the model's 1.25 margin.
    let t = truth("kp_constant");
    let peaks = t["peaks_heatmap_cells"].as_array().unwrap();
    let inside = |(u, v): (f64, f64)| u >= 0.0 && v >= 0.0 && u <= 640.0 && v <= 480.0;
    let strong = |k: usize| peaks[k]["amplitude"].as_f64().unwrap() >= 0.3;
    let cell = |k: usize| {
        (
            peaks[k]["x"].as_f64().unwrap(),
            peaks[k]["y"].as_f64().unwrap(),
        )
    };
    let first: Vec<(f64, f64)> = (0..14)
        .map(|k| expected_image_point(cell(k).0, cell(k).1, -0.5, 239.5 - 320.0, 640.0, 256.0, 4.0))
        .collect();
    let usable: Vec<(f64, f64)> = (0..14)
        .filter(|&k| inside(first[k]) && strong(k))
        .map(|k| first[k])
        .collect();
    assert!(usable.len() >= 4);
    let (x0, x1) = usable
        .iter()
        .fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p.0), a.1.max(p.0)));
    let (y0, y1) = usable
        .iter()
        .fold((f64::MAX, f64::MIN), |a, p| (a.0.min(p.1), a.1.max(p.1)));
    let side = (x1 - x0).max(y1 - y0).max(8.0);
    let (w, h) = (
        (x1 - x0).max(0.25 * side) * 1.1,
        (y1 - y0).max(0.25 * side) * 1.1,
    );
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let crop_box = d.crop_box.as_ref().expect("crop_box");
    assert_eq!(crop_box.source, "tracking");
    assert!(
        (crop_box.x_min_px - (cx - 0.5 * w)).abs() < 0.05
            && (crop_box.x_max_px - (cx + 0.5 * w)).abs() < 0.05
            && (crop_box.y_min_px - (cy - 0.5 * h)).abs() < 0.05
            && (crop_box.y_max_px - (cy + 0.5 * h)).abs() < 0.05,
        "{crop_box:?}"
    );
    let region = 1.25 * w.max(h);
    for k in 0..14 {
        let (u, v) = expected_image_point(
            cell(k).0,
            cell(k).1,
            cx - 0.5 * region,
            cy - 0.5 * region,
            region,
            256.0,
            4.0,
        );
        let kp = &d.keypoints[k];
        assert!(
            (kp.u_px - u).abs() < 0.02 && (kp.v_px - v).abs() < 0.02,
            "{kp:?} vs ({u}, {v})"
        );
        assert_eq!(kp.detected, inside((u, v)) && strong(k), "{kp:?}");
    }
    // The raw JSON has the documented keys.
    let raw: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(raw["format"], "crossvs.desired_keypoints.v1");
    for key in [
        "u_px",
        "v_px",
        "confidence",
        "detected",
        "name",
        "index",
        "flags",
    ] {
        assert!(raw["keypoints"][0].get(key).is_some(), "missing {key}");
    }
    assert!(raw["crop_box"].get("source").is_some());
}

#[test]
fn publisher_process_to_subscriber_over_iceoryx2() {
    use iceoryx2::prelude::*;
    let dir = scratch("publish");
    let video = dir.join("blobs.avi");
    const N: usize = 10;
    write_blob_video(&video, N);
    let service = format!("crossvs/test/keypoints-{}", std::process::id());

    set_log_level(LogLevel::Error);
    let node = NodeBuilder::new().create::<ipc::Service>().unwrap();
    let name: ServiceName = service.as_str().try_into().unwrap();
    let svc = shm_schemas::keypoints_service::open_or_create(&node, &name).unwrap();
    let subscriber = svc.subscriber_builder().create().unwrap();

    let lib = common::ort_lib();
    let mut child = Command::new(BIN)
        .args(["run", "--source", video.to_str().unwrap(), "--model"])
        .arg(model("kp_blobs"))
        .args([
            "--ort-lib",
            lib.to_str().unwrap(),
            "--service",
            &service,
            "--no-tracking",
            // The test model's heatmaps do not mirror with the image: no flip test.
            "--no-flip-test",
        ])
        .args(["--wait-subscriber-s", "30", "--camera-id", "7"])
        .env("RUST_LOG", "warn")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();

    let mut frames: Vec<KeypointFrame> = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut exited = None;
    loop {
        while let Some(sample) = subscriber.receive().unwrap() {
            frames.push(*sample.payload());
        }
        if let Some(status) = exited {
            let _: std::process::ExitStatus = status;
            break;
        }
        if let Some(status) = child.try_wait().unwrap() {
            exited = Some(status); // one more drain after exit
            continue;
        }
        assert!(Instant::now() < deadline, "publisher did not finish");
        std::thread::sleep(Duration::from_micros(200));
    }
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains(&format!("frames published {N}")),
        "{stderr}"
    );

    assert!(!frames.is_empty());
    // Latest wins: frames may be skipped, never repeated or reordered, and the last one arrives.
    assert!(frames.windows(2).all(|w| w[1].sequence > w[0].sequence));
    assert_eq!(frames.last().unwrap().sequence, N as u64 - 1);
    let mut previous = None;
    for f in &frames {
        assert_eq!(f.validate(previous), Ok(()));
        previous = Some(f.capture_time_ns);
        assert_eq!(f.camera_id, 7);
        assert!(f.publish_time_ns >= f.capture_time_ns);
        assert!(f.publish_time_ns <= crossvs_clock::monotonic_ns());
        for (k, &(x, y)) in video_positions(f.sequence as usize).iter().enumerate() {
            let kp = f.keypoints[k];
            assert!(
                (kp.u_px - x).hypot(kp.v_px - y) < 0.8,
                "frame {} keypoint {k}",
                f.sequence
            );
        }
    }
    eprintln!("received {} of {N} frames", frames.len());
}

/// `run --log-frames`: every processed frame as a JPEG and its keypoints, read back by an
/// independent MCAP reader that validates every message against its Foxglove schema
/// (`crossvs_foxglove::check`: the `mcap` and `jsonschema` packages from PyPI); the
/// keypoints are where the blobs were drawn, both channels carry each frame's capture time.
#[test]
fn run_logs_every_frame_and_its_keypoints_in_foxglove_schemas() {
    use perception_proc::frame_log::{IMAGE_TOPIC, KEYPOINTS_TOPIC};
    let dir = scratch("frame-log");
    let video = dir.join("blobs.avi");
    const N: usize = 8;
    write_blob_video(&video, N);
    let log = dir.join("frames.mcap");
    let lib = common::ort_lib();
    let run = || {
        Command::new(BIN)
            .args(["run", "--source", video.to_str().unwrap(), "--model"])
            .arg(model("kp_blobs"))
            .args(["--ort-lib", lib.to_str().unwrap(), "--no-tracking"])
            .arg("--no-flip-test")
            .args([
                "--service",
                &format!("crossvs/test/frame-log-{}", std::process::id()),
            ])
            .arg("--log-frames")
            .arg(&log)
            .env("RUST_LOG", "warn")
            .output()
            .unwrap()
    };
    let out = run();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains(&format!("{N} frames (")), "{stderr}");
    eprintln!("{stderr}");

    let venv = Path::new(env!("CARGO_TARGET_TMPDIR")).join("foxglove-venv");
    let report =
        crossvs_foxglove::check::check_logs(&venv, &[&log]).unwrap_or_else(|e| panic!("{e}"));
    let topics = &report[log.to_str().unwrap()];
    let times = |topic: &str, key: &str| -> Vec<u64> {
        let v = topics[topic][key]
            .as_array()
            .unwrap_or_else(|| panic!("{topic} in {topics}"));
        v.iter().map(|x| x.as_u64().unwrap()).collect()
    };
    assert_eq!(topics[IMAGE_TOPIC]["schema"], "foxglove.CompressedImage");
    assert_eq!(
        topics[KEYPOINTS_TOPIC]["schema"],
        "foxglove.ImageAnnotations"
    );
    let stamps = times(IMAGE_TOPIC, "timestamps");
    assert_eq!(stamps.len(), N);
    assert!(stamps.windows(2).all(|w| w[1] > w[0]), "{stamps:?}");
    assert_eq!(times(IMAGE_TOPIC, "log_times"), stamps);
    assert_eq!(times(KEYPOINTS_TOPIC, "timestamps"), stamps);
    assert_eq!(times(KEYPOINTS_TOPIC, "log_times"), stamps);
    let last = &topics[KEYPOINTS_TOPIC]["last"]["points"][0]["points"];
    let drawn = video_positions(N - 1);
    assert_eq!(last.as_array().unwrap().len(), drawn.len(), "{last}");
    for (p, &(x, y)) in last.as_array().unwrap().iter().zip(&drawn) {
        let (u, v) = (p["x"].as_f64().unwrap(), p["y"].as_f64().unwrap());
        assert!((u - x).hypot(v - y) < 0.8, "{p} vs ({x}, {y})");
    }

    // A log is never overwritten.
    let before = std::fs::read(&log).unwrap();
    let again = run();
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("already exists"));
    assert_eq!(std::fs::read(&log).unwrap(), before);
}

#[test]
fn live_source_drops_stale_frames_and_counts_them() {
    let dir = scratch("live");
    let path = dir.join("fast.avi");
    const N: usize = 40;
    // 100 fps: a frame every 10 ms, consumed every 35 ms.
    let fourcc = videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').unwrap();
    let mut w = videoio::VideoWriter::new(
        path.to_str().unwrap(),
        fourcc,
        100.0,
        Size::new(64, 48),
        true,
    )
    .unwrap();
    for i in 0..N {
        w.write(&blank(64, 48, [i as f64 * 6.0, 0.0, 0.0])).unwrap();
    }
    w.release().unwrap();
    let spec = SourceSpec::parse(&format!("live:{}", path.display())).unwrap();
    assert_eq!(spec, SourceSpec::LiveVideo(path.clone()));
    let mut source = FrameSource::open(&spec).unwrap();
    assert!(source.is_live());
    let started = Instant::now();
    let mut indices = Vec::new();
    while let Some(f) = source.next_frame().unwrap() {
        // The newest frame: its blue level encodes its index (MJPG keeps flat colours).
        let blue = f.image.data_bytes().unwrap()[0] as f64;
        assert!(
            (blue - f.index as f64 * 6.0).abs() <= 3.0,
            "frame {} blue {blue}",
            f.index
        );
        indices.push(f.index);
        std::thread::sleep(Duration::from_millis(35));
    }
    let elapsed = started.elapsed();
    assert!(indices.windows(2).all(|w| w[1] > w[0]), "{indices:?}");
    assert_eq!(
        indices.len() as u64 + source.dropped(),
        N as u64,
        "{indices:?} dropped {}",
        source.dropped()
    );
    assert!(
        source.dropped() >= N as u64 / 2,
        "dropped {}",
        source.dropped()
    );
    // Paced at the file's rate: 40 frames at 100 fps take about 0.4 s, not the decode time.
    assert!(elapsed >= Duration::from_millis(380), "{elapsed:?}");
}

/// Splits an H.264 Annex B byte stream into NAL units.
fn annex_b_nals(data: &[u8]) -> Vec<&[u8]> {
    let mut starts = Vec::new();
    let mut i = 0;
    while i + 3 <= data.len() {
        if data[i] == 0 && data[i + 1] == 0 && data[i + 2] == 1 {
            starts.push(i + 3);
            i += 3;
        } else {
            i += 1;
        }
    }
    let mut nals = Vec::new();
    for (k, &s) in starts.iter().enumerate() {
        let mut e = starts.get(k + 1).map_or(data.len(), |&n| n - 3);
        while e > s && data[e - 1] == 0 {
            e -= 1; // the zero of a 4-byte start code, trailing zeros
        }
        if e > s {
            nals.push(&data[s..e]);
        }
    }
    nals
}

/// RTP packets (RFC 6184, packetization-mode 1) of one NAL unit.
fn rtp_packets(nal: &[u8], seq: &mut u16, ts: u32, marker: bool) -> Vec<Vec<u8>> {
    const MTU: usize = 1200;
    let header = |seq: u16, marker: bool| {
        let mut h = vec![0x80, if marker { 0x80 | 96 } else { 96 }];
        h.extend_from_slice(&seq.to_be_bytes());
        h.extend_from_slice(&ts.to_be_bytes());
        h.extend_from_slice(&0x1234_5678u32.to_be_bytes());
        h
    };
    let mut out = Vec::new();
    if nal.len() <= MTU {
        let mut p = header(*seq, marker);
        p.extend_from_slice(nal);
        out.push(p);
        *seq = seq.wrapping_add(1);
        return out;
    }
    let (head, body) = (nal[0], &nal[1..]);
    let chunks: Vec<&[u8]> = body.chunks(MTU).collect();
    for (i, c) in chunks.iter().enumerate() {
        let last = i + 1 == chunks.len();
        let mut p = header(*seq, marker && last);
        p.push((head & 0xE0) | 28);
        p.push(if i == 0 { 0x80 } else { 0 } | if last { 0x40 } else { 0 } | (head & 0x1F));
        p.extend_from_slice(c);
        out.push(p);
        *seq = seq.wrapping_add(1);
    }
    out
}

#[test]
fn sdp_rtp_h264_stream_end_to_end() {
    let dir = scratch("rtp");
    let h264 = dir.join("blobs.h264");
    let pos = blob_positions(11);
    let fourcc = videoio::VideoWriter::fourcc('H', '2', '6', '4').unwrap();
    let mut w = videoio::VideoWriter::new(
        h264.to_str().unwrap(),
        fourcc,
        30.0,
        Size::new(512, 512),
        true,
    )
    .unwrap();
    assert!(
        w.is_opened().unwrap(),
        "OpenCV's FFmpeg cannot encode H.264 (libx264 missing?)"
    );
    for _ in 0..30 {
        w.write(&blob_image(&pos, &[])).unwrap();
    }
    w.release().unwrap();
    let stream = std::fs::read(&h264).unwrap();
    let nals = annex_b_nals(&stream);
    assert!(
        nals.iter().any(|n| n[0] & 0x1F == 7),
        "no SPS in the encoded stream"
    );

    // A port of our own (the Bebop's 55004 may be in use by an emulator on this machine).
    let port = 40000 + 2 * (std::process::id() % 5000) as u16;
    let sdp = dir.join("stream.sdp");
    std::fs::write(
        &sdp,
        format!(
            "v=0\no=- 0 0 IN IP4 127.0.0.1\ns=crossvs test\nc=IN IP4 127.0.0.1\nt=0 0\n\
             m=video {port} RTP/AVP 96\na=rtpmap:96 H264/90000\na=fmtp:96 packetization-mode=1\n"
        ),
    )
    .unwrap();

    // The sender loops the clip at 30 fps until told to stop (at most 30 s).
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let sender = {
        let stop = stop.clone();
        let nals: Vec<Vec<u8>> = nals.iter().map(|n| n.to_vec()).collect();
        std::thread::spawn(move || {
            let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
            let (mut seq, mut ts) = (1u16, 0u32);
            let end = Instant::now() + Duration::from_secs(30);
            while !stop.load(std::sync::atomic::Ordering::Relaxed) && Instant::now() < end {
                for n in &nals {
                    let vcl = matches!(n[0] & 0x1F, 1 | 5);
                    for p in rtp_packets(n, &mut seq, ts, vcl) {
                        let _ = sock.send_to(&p, ("127.0.0.1", port));
                    }
                    if vcl {
                        ts = ts.wrapping_add(3000);
                        std::thread::sleep(Duration::from_millis(33));
                        if stop.load(std::sync::atomic::Ordering::Relaxed) {
                            return;
                        }
                    }
                }
            }
        })
    };

    let result = (|| {
        let mut source = FrameSource::open(&SourceSpec::parse(sdp.to_str().unwrap())?)?;
        assert!(source.is_live());
        let mut last = None;
        for _ in 0..8 {
            match source.next_frame()? {
                Some(f) => last = Some(f),
                None => break,
            }
        }
        Ok::<_, SourceError>(last)
    })();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    sender.join().unwrap();
    let frame = result
        .unwrap()
        .expect("no frame decoded from the RTP stream");
    assert_eq!((frame.width(), frame.height()), (512, 512));
    let rt = runtime();
    let mut p = pipeline(&rt, "kp_blobs", None, false);
    let r = p.process(&frame).unwrap();
    for (k, &(x, y)) in pos.iter().enumerate() {
        let kp = r.frame.keypoints[k];
        assert!(
            kp.is_usable() && (kp.u_px - x).hypot(kp.v_px - y) < 1.0,
            "keypoint {k}: {kp:?} vs ({x}, {y})"
        );
    }
}

#[test]
fn bench_subcommand_reports_every_stage() {
    let lib = common::ort_lib();
    let service = format!("crossvs/test/bench-{}", std::process::id());
    let out = Command::new(BIN)
        .args(["bench", "--model"])
        .arg(model("kp_constant"))
        .args(["--detector"])
        .arg(model("det_yolov8"))
        .args([
            "--ort-lib",
            lib.to_str().unwrap(),
            "--frames",
            "3",
            "--warmup",
            "1",
        ])
        .args([
            "--threads",
            "1,2",
            "--size",
            "320x240",
            "--service",
            &service,
            "--no-spin",
        ])
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for threads in ["1", "2"] {
        for stage in [
            "capture",
            "detect",
            "preprocess",
            "inference",
            "decode",
            "publish",
            "total",
        ] {
            let row = format!("| {threads} | {stage} | ");
            assert!(stdout.contains(&row), "missing {row:?} in\n{stdout}");
        }
    }
    assert!(stdout.contains("spinning off"), "{stdout}");
}

#[test]
fn dynamic_model_takes_its_sizes_from_the_sidecar() {
    let rt = runtime();
    let dir = scratch("dynamic");
    let m = dir.join("kp_dynamic.onnx");
    std::fs::copy(model("kp_dynamic"), &m).unwrap();
    let opts = SessionOptions::default();
    let e = KeypointModel::load(&rt, &m, opts).unwrap_err();
    assert!(e.to_string().contains("input height is dynamic"), "{e}");

    std::fs::write(
        dir.join("kp_dynamic.json"),
        r#"{"input_width": 256, "input_height": 256, "heatmap_width": 64, "heatmap_height": 64}"#,
    )
    .unwrap();
    let keypoints = KeypointModel::load(&rt, &m, opts).unwrap();
    let spec = keypoints.spec();
    assert_eq!(
        (
            spec.input_width,
            spec.input_height,
            spec.heatmap_width,
            spec.heatmap_height
        ),
        (256, 256, 64, 64)
    );
    let config = PipelineConfig {
        tracking: false,
        // the test models' peaks are drawn around 0.3
        confidence_threshold: 0.3,
        ..PipelineConfig::default()
    };
    let mut p = Perception::new(keypoints, None, config.clone()).unwrap();
    let pos = blob_positions(3);
    let r = p.process(&frame_of(blob_image(&pos, &[]))).unwrap();
    for (k, &(x, y)) in pos.iter().enumerate() {
        let kp = r.frame.keypoints[k];
        assert!((kp.u_px - x).hypot(kp.v_px - y) < 0.5, "keypoint {k}");
    }

    // A sidecar that contradicts what ONNX Runtime infers for the output is refused.
    std::fs::write(
        dir.join("kp_dynamic.json"),
        r#"{"input_width": 256, "input_height": 256, "heatmap_width": 32, "heatmap_height": 32}"#,
    )
    .unwrap();
    let e = KeypointModel::load(&rt, &m, opts).unwrap_err();
    assert!(
        e.to_string()
            .contains("heatmap height is 64 in the model but 32"),
        "{e}"
    );
}

#[test]
fn silent_stream_and_missing_camera_fail_cleanly() {
    let dir = scratch("silent");
    let sdp = dir.join("silent.sdp");
    let port = 45001 + 2 * (std::process::id() % 2000) as u16;
    std::fs::write(
        &sdp,
        format!(
            "v=0\no=- 0 0 IN IP4 127.0.0.1\ns=silent\nc=IN IP4 127.0.0.1\nt=0 0\n\
             m=video {port} RTP/AVP 96\na=rtpmap:96 H264/90000\n"
        ),
    )
    .unwrap();
    let started = Instant::now();
    let r = FrameSource::open_with_timeout(&SourceSpec::Sdp(sdp), Duration::from_secs(2));
    // Either FFmpeg gives up by itself or the open times out; never a hang.
    assert!(r.is_err(), "a silent stream opened");
    assert!(started.elapsed() < Duration::from_secs(10));
    if let Err(SourceError::OpenTimeout { seconds, .. }) = r {
        assert_eq!(seconds, 2.0);
    }
    // No /dev/video99 here: a typed error, quickly.
    let r = FrameSource::open_with_timeout(&SourceSpec::Camera(99), Duration::from_secs(5));
    assert!(
        matches!(
            r,
            Err(SourceError::OpenFailed { .. }) | Err(SourceError::OpenCv(_))
        ),
        "{r:?}"
    );
}

#[test]
fn benchmark_model_scripts_fit_the_contracts() {
    // Small versions of the benchmark models (same code, fewer stacks and pixels).
    let dir = scratch("bench-models");
    let py = common::python();
    let scripts = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
    let hg = dir.join("hourglass.onnx");
    let yolo = dir.join("yolo.onnx");
    for (script, out, extra) in [
        (
            "make_hourglass_model.py",
            &hg,
            vec!["--stacks", "2", "--features", "32", "--size", "64"],
        ),
        // 96 px: 189 candidates, more than the 84 rows, as in real exports (8400 at 640).
        ("make_yolo_model.py", &yolo, vec!["--size", "96"]),
    ] {
        let o = Command::new(&py)
            .arg(scripts.join(script))
            .arg(out)
            .args(&extra)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{script}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let rt = runtime();
    let kp = KeypointModel::load(&rt, &hg, SessionOptions::default()).unwrap();
    let spec = kp.spec();
    assert_eq!(
        (spec.input_width, spec.heatmap_width, spec.num_keypoints),
        (64, 16, 14)
    );
    assert_eq!(spec.output_name, "stack1");
    assert_eq!(spec.names[13], "R_B_RoofTop");
    let mut d = Detector::load(
        &rt,
        &yolo,
        SessionOptions::default(),
        DetectorConfig::default(),
    )
    .unwrap();
    assert_eq!(
        (d.layout(), d.car_class(), d.input_size()),
        (YoloLayout::V8, 2, (96, 96))
    );
    // Random weights with the class bias at -10: no car, and no error.
    assert!(d
        .detect(&blank(96, 64, [0.0, 0.0, 0.0]))
        .unwrap()
        .is_empty());
    let mut p = Perception::new(
        kp,
        Some(d),
        PipelineConfig {
            confidence_threshold: 0.3,
            ..PipelineConfig::default()
        },
    )
    .unwrap();
    let r = p
        .process(&frame_of(blank(96, 64, [50.0, 50.0, 50.0])))
        .unwrap();
    assert_eq!(r.box_source, BoxSource::FullFrame);
    assert_eq!(r.frame.keypoint_count, 14);
}
