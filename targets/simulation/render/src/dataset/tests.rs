//! Data-set tests: the files parse back into the documented schema, the splits are
//! disjoint, and the bytes do not depend on the thread count.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde_json::Value;

use super::colours::split_of_hsv;
use super::*;

struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!("crossvs-sim-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        Self(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn config(out: &Path, jobs: usize) -> DatasetConfig {
    DatasetConfig {
        out: out.to_path_buf(),
        counts: [3, 3, 3],
        seed: 11,
        jobs,
        camera: CameraIntrinsics::bebop2(),
        views: ViewRanges::default(),
        realism: realism::RealismRanges::default(),
        photos: None,
    }
}

fn read_json(p: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(dir).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

#[test]
fn a_tiny_dataset_parses_back_into_the_schema() {
    let tmp = TempDir::new("dataset-schema");
    let cfg = config(&tmp.0, 2);
    let mut calls = 0;
    write_dataset(&cfg, |p| {
        calls += 1;
        assert!(p.done <= p.total && p.done_all <= p.total_all);
    })
    .unwrap();
    assert_eq!(calls, 9);

    let m = read_json(&tmp.0.join("manifest.json"));
    assert_eq!(m["format"], "crossvs.keypoint_dataset.v1");
    assert!(m["generator"].as_str().unwrap().contains("renderer v"));
    assert_eq!(m["seed"], 11);
    assert_eq!(m["pixel_convention"], "centre_at_integer");
    let cam = &m["camera"];
    assert_eq!(cam["width"], 856);
    assert_eq!(cam["height"], 480);
    for key in ["fx", "fy", "cx", "cy"] {
        assert!(cam[key].as_f64().unwrap() > 100.0, "{key}");
    }
    assert_eq!(cam["dist"].as_array().unwrap().len(), 5);
    let mut all_cars: Vec<BTreeSet<String>> = Vec::new();
    for split in Split::ALL {
        let s = &m["splits"][split.name()];
        assert_eq!(s["count"], 3);
        assert!(s["seed"].as_u64().is_some());
        let cars: BTreeSet<String> = s["cars"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_str().unwrap().to_string())
            .collect();
        for c in &cars {
            assert!(tmp.0.join("cars").join(format!("{c}.toml")).is_file());
        }
        all_cars.push(cars);
    }
    // disjoint car shapes; the built-in cars train
    for i in 0..3 {
        for j in i + 1..3 {
            assert!(all_cars[i].is_disjoint(&all_cars[j]));
        }
    }
    assert!(all_cars[0].contains("sedan_compact"));
    assert_eq!(all_cars[0].len(), 10 + TRAIN_GENERATED);

    for (si, split) in Split::ALL.iter().enumerate() {
        let dir = tmp.0.join(split.name());
        let a = read_json(&dir.join("annotations.json"));
        // the typed reader accepts it too
        let typed: coco::CocoFile =
            serde_json::from_str(&std::fs::read_to_string(dir.join("annotations.json")).unwrap())
                .unwrap();
        assert_eq!(typed.images.len(), 3);
        let cat = &a["categories"][0];
        assert_eq!(cat["id"], 1);
        assert_eq!(cat["name"], "car");
        assert_eq!(cat["skeleton"], Value::Array(vec![]));
        let names: Vec<&str> = cat["keypoints"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        assert_eq!(names, CAR_KEYPOINT_NAMES.to_vec());
        let images = a["images"].as_array().unwrap();
        let anns = a["annotations"].as_array().unwrap();
        assert_eq!(images.len(), 3);
        assert_eq!(anns.len(), 3);
        for (k, (img, ann)) in images.iter().zip(anns.iter()).enumerate() {
            assert_eq!(img["id"], k as u64 + 1);
            assert_eq!(img["file_name"], format!("images/{k:06}.png"));
            assert_eq!(img["width"], 856);
            assert_eq!(img["height"], 480);
            assert_eq!(
                img["seed"].as_u64().unwrap(),
                image_seed(split_seed(11, *split), k)
            );
            let png_path = dir.join(img["file_name"].as_str().unwrap());
            let decoder = png::Decoder::new(std::io::BufReader::new(
                std::fs::File::open(&png_path).unwrap(),
            ));
            let reader = decoder.read_info().unwrap();
            assert_eq!((reader.info().width, reader.info().height), (856, 480));
            assert_eq!(reader.info().color_type, png::ColorType::Rgb);

            assert_eq!(ann["id"], img["id"]);
            assert_eq!(ann["image_id"], img["id"]);
            assert_eq!(ann["category_id"], 1);
            assert_eq!(ann["iscrowd"], 0);
            for key in ["area", "distance_m", "azimuth_deg", "elevation_deg"] {
                assert!(ann[key].as_f64().is_some(), "{key}");
            }
            let d = ann["distance_m"].as_f64().unwrap();
            assert!((4.0..=15.0).contains(&d));
            let e = ann["elevation_deg"].as_f64().unwrap();
            assert!((-5.0..=40.0).contains(&e));
            let car = ann["car"].as_str().unwrap();
            assert!(all_cars[si].contains(car), "{car} not in {}", split.name());
            let hsv: Vec<f32> = ann["paint_hsv"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
                .collect();
            assert_eq!(split_of_hsv([hsv[0], hsv[1], hsv[2]]), Some(*split));
            let bbox: Vec<f64> = ann["bbox"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            assert_eq!(bbox.len(), 4);
            assert!(bbox[2] > 0.0 && bbox[3] > 0.0);
            let kps = ann["keypoints"].as_array().unwrap();
            assert_eq!(kps.len(), 42);
            let mut labelled = 0;
            for t in kps.chunks(3) {
                let (u, v, vis) = (
                    t[0].as_f64().unwrap(),
                    t[1].as_f64().unwrap(),
                    t[2].as_u64().unwrap(),
                );
                match vis {
                    0 => assert_eq!((u, v), (0.0, 0.0)),
                    1 | 2 => {
                        labelled += 1;
                        assert!((-0.5..855.5).contains(&u) && (-0.5..479.5).contains(&v));
                        if vis == 2 {
                            assert!(
                                u >= bbox[0]
                                    && v >= bbox[1]
                                    && u <= bbox[0] + bbox[2]
                                    && v <= bbox[1] + bbox[3],
                                "visible keypoint ({u}, {v}) outside {bbox:?}"
                            );
                        }
                    }
                    _ => panic!("visibility {vis}"),
                }
            }
            assert_eq!(ann["num_keypoints"], labelled);
        }
    }
}

#[test]
fn the_bytes_depend_on_the_seed_alone_not_on_the_threads() {
    let a = TempDir::new("dataset-j1");
    let b = TempDir::new("dataset-j3");
    let mut ca = config(&a.0, 1);
    let mut cb = config(&b.0, 3);
    ca.counts = [2, 1, 1];
    cb.counts = [2, 1, 1];
    write_dataset(&ca, |_| {}).unwrap();
    write_dataset(&cb, |_| {}).unwrap();
    let fa = files(&a.0);
    assert_eq!(fa, files(&b.0));
    assert!(fa.len() > 8);
    for f in &fa {
        assert_eq!(
            std::fs::read(a.0.join(f)).unwrap(),
            std::fs::read(b.0.join(f)).unwrap(),
            "{}",
            f.display()
        );
    }
    // an image rendered alone from its recorded seed is the same file
    let cars = split_cars(11).unwrap();
    let mut r = Renderer::new(CameraIntrinsics::bebop2(), SUPERSAMPLING).unwrap();
    let seed = image_seed(split_seed(11, Split::Train), 1);
    let train = SplitCars::of(Split::Train, &cars);
    assert_eq!(train.builtin, 10);
    let img = render_image_with(
        &mut r,
        &train,
        seed,
        &ViewRanges::default(),
        &realism::RealismRanges::default(),
    )
    .unwrap();
    let mut bytes = Vec::new();
    img.frame.image.encode_png(&mut bytes).unwrap();
    assert_eq!(
        bytes,
        std::fs::read(a.0.join("train/images/000001.png")).unwrap()
    );
    // and another seed gives another image
    let other = render_image(&mut r, &train, seed + 1, &ViewRanges::default()).unwrap();
    // no cars, no image
    let none = SplitCars {
        split: Split::Val,
        cars: &[],
        builtin: 0,
    };
    assert!(matches!(
        render_image(&mut r, &none, seed, &ViewRanges::default()),
        Err(DatasetError::NoCars { .. })
    ));
    assert_ne!(other.frame.image, img.frame.image);
}

#[test]
fn held_out_cars_differ_from_every_training_car() {
    let [train, val, test] = split_cars(3).unwrap();
    for h in val.iter().chain(test.iter()) {
        for t in &train {
            assert!(
                crossvs_world::procedural::shape_difference_m(h, t)
                    >= crossvs_world::procedural::MIN_DIFFERENCE_M
            );
        }
    }
    for v in &val {
        for t in &test {
            assert!(
                crossvs_world::procedural::shape_difference_m(v, t)
                    >= crossvs_world::procedural::MIN_DIFFERENCE_M
            );
        }
    }
    assert_eq!(split_cars(3).unwrap()[1], val);
}
