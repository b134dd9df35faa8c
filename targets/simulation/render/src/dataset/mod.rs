//! Keypoint data sets: rendered images (PNG) and COCO keypoint annotations, in three
//! splits with disjoint car shapes and disjoint paint colours.
//!
//! # Layout
//! ```text
//! DIR/manifest.json            format, generator, seed, splits (count, cars, seed), camera
//! DIR/<split>/images/000000.png
//! DIR/<split>/annotations.json COCO keypoints (one `car` per image)
//! DIR/cars/<name>.toml         the car files of every split (procedural ones included)
//! ```
//! Keypoints are `u, v, visibility` triples in the OpenCV pixel convention (pixel `(i, j)`
//! centred at `(i, j)`; the manifest says `"pixel_convention": "centre_at_integer"`);
//! visibility 2 = seen, 1 = in the image but hidden (by the car itself or by clutter),
//! 0 = outside the image (written `0, 0, 0`). The box is the visible silhouette's:
//! `x, y` its top-left pixel edge, `w, h` its size.
//!
//! # Splits
//! - cars: `train` has the ten built-in cars and [`TRAIN_GENERATED`] procedural shapes
//!   (a built-in car in [`BUILTIN_SHARE`] of its images); `val` and `test` have
//!   [`HELD_OUT_GENERATED`] procedural shapes each, every one at least
//!   [`crossvs_world::procedural::MIN_DIFFERENCE_M`] from every car of the earlier splits. The
//!   shapes depend on the data set's seed only;
//! - paints: disjoint hue and saturation ranges per split ([`colours`]).
//!
//! # Determinism
//! Image `k` of a split is rendered from the seed `mix(split seed, k)` (recorded per
//! image); the split seed is `mix(seed, split number)`. Nothing else enters, so any image
//! can be rendered again alone, and the number of threads does not change a byte.

pub mod coco;
pub mod colours;
pub mod realism;
pub mod sample;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;

use firmware_core::camera::CameraIntrinsics;
use firmware_core::category::CAR_KEYPOINT_NAMES;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use self::coco::{camera_json, car_category, number, CocoAnnotation, CocoFile, CocoImage};
pub use self::colours::random_paint;
use self::realism::{Realism, RealismRanges};
use self::sample::{place_around_view, random_instance, random_view, Instance, ViewRanges};
use crate::car_mesh::build_car_mesh;
use crate::h264::{round_trip_still, H264Error};
use crate::output::{ImageWriteError, Rendered, Visibility};
use crate::texture::mix2;
use crate::{RenderError, Renderer, Scene, RENDERER_VERSION, SUPERSAMPLING};
use crossvs_world::cars::{builtin_cars, CarError, CarModel};
use crossvs_world::procedural::{random_cars, ProceduralError, ShapeRanges};

/// The format named in the manifest.
pub const FORMAT: &str = "crossvs.keypoint_dataset.v1";
/// Procedural shapes in the training split (besides the ten built-in cars).
pub const TRAIN_GENERATED: usize = 150;
/// Procedural shapes in each held-out split.
pub const HELD_OUT_GENERATED: usize = 25;
/// Share of training images that show a built-in car.
pub const BUILTIN_SHARE: f64 = 0.3;
/// Views redrawn at most this often when the car ends up out of sight.
pub const MAX_VIEW_DRAWS: usize = 10;
/// A view is kept when at least this many keypoints are in the image ...
pub const MIN_KEYPOINTS_INSIDE: usize = 4;
/// ... and the visible silhouette covers at least this many pixels.
pub const MIN_SILHOUETTE_PX: f64 = 400.0;

/// A split.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Split {
    /// Training.
    Train,
    /// Validation.
    Val,
    /// Test.
    Test,
}

impl Split {
    /// All three, in manifest order.
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    /// The folder name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Train => "train",
            Self::Val => "val",
            Self::Test => "test",
        }
    }

    fn number(self) -> u64 {
        match self {
            Self::Train => 1,
            Self::Val => 2,
            Self::Test => 3,
        }
    }
}

/// Why a data set could not be written.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A built-in car failed to load.
    #[error(transparent)]
    Car(#[from] CarError),
    /// No procedural shape could be drawn.
    #[error(transparent)]
    Procedural(#[from] ProceduralError),
    /// A frame failed to render.
    #[error("{split} image {index}: {source}")]
    Render {
        /// The split.
        split: &'static str,
        /// The image index.
        index: usize,
        /// The renderer's error.
        source: RenderError,
    },
    /// An image could not be written.
    #[error(transparent)]
    Image(#[from] ImageWriteError),
    /// A file or folder could not be written.
    #[error("cannot write {path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// JSON encoding failed.
    #[error("cannot encode {path}: {source}")]
    Json {
        /// The path.
        path: PathBuf,
        /// The encoder's error.
        source: serde_json::Error,
    },
    /// `jobs` is zero.
    #[error("at least one rendering thread is needed")]
    NoJobs,
    /// A split has no car to show.
    #[error("split {split} has no cars")]
    NoCars {
        /// The split.
        split: &'static str,
    },
    /// A worker thread panicked.
    #[error("a rendering thread stopped unexpectedly")]
    WorkerLost,
    /// An image's H.264 round trip failed.
    #[error("{split} image {index}: {source}")]
    Compression {
        /// The split.
        split: &'static str,
        /// The image index.
        index: usize,
        /// The codec's error.
        source: H264Error,
    },
}

/// What to write.
#[derive(Clone, Debug)]
pub struct DatasetConfig {
    /// Output folder.
    pub out: PathBuf,
    /// Images per split, in [`Split::ALL`] order.
    pub counts: [usize; 3],
    /// The data set's seed.
    pub seed: u64,
    /// Rendering threads.
    pub jobs: usize,
    /// The camera.
    pub camera: CameraIntrinsics,
    /// View ranges.
    pub views: ViewRanges,
    /// How often each camera effect and the H.264 round trip are on, and their ranges
    /// ([`RealismRanges::none`]: the ideal camera).
    pub realism: RealismRanges,
    /// Photographs for backdrops and ground textures (none: procedural only).
    pub photos: Option<std::sync::Arc<crate::photos::PhotoLibrary>>,
}

/// How far writing has come (passed to the progress callback after each image).
#[derive(Clone, Copy, Debug)]
pub struct Progress {
    /// The split being written.
    pub split: Split,
    /// Images of this split written.
    pub done: usize,
    /// Images in this split.
    pub total: usize,
    /// Images written in all splits.
    pub done_all: usize,
    /// Images in all splits.
    pub total_all: usize,
}

/// The generator string of the manifest.
pub fn generator() -> String {
    format!(
        "crossvs-sim {} renderer v{RENDERER_VERSION}",
        env!("CARGO_PKG_VERSION")
    )
}

/// Seeds are kept below 2^53 so every JSON reader holds them exactly.
fn seed53(v: u64) -> u64 {
    v & ((1u64 << 53) - 1)
}

/// The seed of a split.
pub fn split_seed(seed: u64, split: Split) -> u64 {
    seed53(mix2(seed, split.number()))
}

/// The seed of image `k` of a split.
pub fn image_seed(split_seed: u64, k: usize) -> u64 {
    seed53(mix2(split_seed, k as u64))
}

/// The cars of every split for a data set seed (train: built-in + procedural; val, test:
/// procedural, distinct from the earlier splits' cars).
pub fn split_cars(seed: u64) -> Result<[Vec<CarModel>; 3], DatasetError> {
    let ranges = ShapeRanges::default();
    let mut rng = ChaCha8Rng::seed_from_u64(seed53(mix2(seed, 0xca25)));
    let mut train = builtin_cars()?;
    let generated = random_cars("gen_train", TRAIN_GENERATED, &train, &ranges, &mut rng)?;
    train.extend(generated);
    let val = random_cars("gen_val", HELD_OUT_GENERATED, &train, &ranges, &mut rng)?;
    let mut seen = train.clone();
    seen.extend(val.iter().cloned());
    let test = random_cars("gen_test", HELD_OUT_GENERATED, &seen, &ranges, &mut rng)?;
    Ok([train, val, test])
}

/// One rendered data-set image with its record.
#[derive(Clone, Debug)]
pub struct DatasetImage {
    /// The frame.
    pub frame: Rendered,
    /// The car's name.
    pub car: String,
    /// The view and look.
    pub instance: Instance,
    /// The image's seed.
    pub seed: u64,
}

/// The cars a split shows.
#[derive(Clone, Copy, Debug)]
pub struct SplitCars<'a> {
    /// The split.
    pub split: Split,
    /// Its cars, the built-in ones first.
    pub cars: &'a [CarModel],
    /// How many of them are built-in cars (shown in [`BUILTIN_SHARE`] of the training
    /// images).
    pub builtin: usize,
}

impl<'a> SplitCars<'a> {
    /// One split's cars out of [`split_cars`].
    pub fn of(split: Split, cars: &'a [Vec<CarModel>; 3]) -> Self {
        let i = match split {
            Split::Train => 0,
            Split::Val => 1,
            Split::Test => 2,
        };
        let builtin = if split == Split::Train {
            crossvs_world::cars::BUILTIN_CAR_FILES
                .len()
                .min(cars[i].len())
        } else {
            0
        };
        Self {
            split,
            cars: &cars[i],
            builtin,
        }
    }
}

/// Renders one image of a split from its seed (a pure function of the seed and the
/// split's cars) through an ideal camera: [`render_image_with`] without realism.
pub fn render_image(
    renderer: &mut Renderer,
    split_cars: &SplitCars<'_>,
    seed: u64,
    ranges: &ViewRanges,
) -> Result<DatasetImage, DatasetError> {
    render_image_with(renderer, split_cars, seed, ranges, &RealismRanges::none())
}

/// Renders one image of a split from its seed through the camera effects and the H.264
/// round trip drawn for it ([`Realism::for_image`]); a pure function of the seed, the
/// split's cars and the ranges.
pub fn render_image_with(
    renderer: &mut Renderer,
    split_cars: &SplitCars<'_>,
    seed: u64,
    ranges: &ViewRanges,
    realism_ranges: &RealismRanges,
) -> Result<DatasetImage, DatasetError> {
    let SplitCars {
        split,
        cars,
        builtin,
    } = *split_cars;
    if cars.is_empty() {
        return Err(DatasetError::NoCars {
            split: split.name(),
        });
    }
    let render_err = |source| DatasetError::Render {
        split: split.name(),
        index: 0,
        source,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let index = if split == Split::Train && builtin > 0 && builtin < cars.len() {
        if rng.random::<f64>() < BUILTIN_SHARE {
            rng.random_range(0..builtin)
        } else {
            rng.random_range(builtin..cars.len())
        }
    } else {
        rng.random_range(0..cars.len().max(1))
    };
    let car = &cars[index.min(cars.len() - 1)];
    let camera = *renderer.camera();
    let footprint = build_car_mesh(car)
        .map_err(|e| render_err(RenderError::Mesh(e)))?
        .footprint;
    let mut instance = random_instance(&mut rng, split, car, &footprint, ranges, &camera);
    let realism = Realism::for_image(seed, realism_ranges);
    instance.look.camera = realism.camera;
    if realism.camera.noise.is_on() {
        // the sensor's own noise replaces the look's additive 8-bit noise
        instance.look.post.noise_sigma = 0.0;
    }
    let mut draws = 1;
    loop {
        let pose = instance
            .view
            .pose(&car.centroid())
            .map_err(|_| render_err(RenderError::NonFinitePose))?;
        let frame = renderer
            .render(&Scene {
                car,
                world_from_camera: pose,
                look: &instance.look,
            })
            .map_err(render_err)?;
        let inside = frame
            .keypoints
            .iter()
            .filter(|k| k.visibility != Visibility::Outside)
            .count();
        let seen = inside >= MIN_KEYPOINTS_INSIDE && frame.silhouette_area_px >= MIN_SILHOUETTE_PX;
        if seen || draws >= MAX_VIEW_DRAWS {
            let mut frame = frame;
            if let Some(settings) = &realism.compression {
                let (w, h) = (camera.width_px as usize, camera.height_px as usize);
                round_trip_still(&mut frame.image.data, w, h, settings).map_err(|source| {
                    DatasetError::Compression {
                        split: split.name(),
                        index: 0,
                        source,
                    }
                })?;
            }
            return Ok(DatasetImage {
                frame,
                car: car.name.clone(),
                instance,
                seed,
            });
        }
        // a new view (and the cars and clutter around it) from the same stream: still a
        // function of the seed
        instance.view = random_view(&mut rng, ranges, &camera, car.centroid().z);
        place_around_view(
            &mut rng,
            &instance.view,
            car,
            &footprint,
            ranges,
            &mut instance.look,
        );
        draws += 1;
    }
}

/// Images `0..count` of `split` of the data set with seed `seed`, as
/// `crossvs-sim dataset` draws them but with `ranges` for the views (e.g. desired views:
/// nearer, nothing in between), rendered by `renderer`. The held-out cars and paints of a
/// trained model, for measuring it on the command it is used through.
pub fn render_split_images(
    renderer: &mut Renderer,
    seed: u64,
    split: Split,
    ranges: &ViewRanges,
    count: usize,
) -> Result<Vec<DatasetImage>, DatasetError> {
    let cars = split_cars(seed)?;
    let split_cars = SplitCars::of(split, &cars);
    let s_seed = split_seed(seed, split);
    (0..count)
        .map(|k| render_image(renderer, &split_cars, image_seed(s_seed, k), ranges))
        .collect()
}

/// The COCO records of one image (`k` zero-based).
pub fn coco_records(
    k: usize,
    img: &DatasetImage,
    camera: &CameraIntrinsics,
) -> (CocoImage, CocoAnnotation) {
    let id = k as u64 + 1;
    let image = CocoImage {
        id,
        file_name: format!("images/{k:06}.png"),
        width: camera.width_px,
        height: camera.height_px,
        seed: img.seed,
    };
    let mut keypoints = Vec::with_capacity(3 * CAR_KEYPOINT_NAMES.len());
    let mut labelled = 0;
    for kp in &img.frame.keypoints {
        match (kp.visibility, kp.pixel) {
            (Visibility::Outside, _) | (_, None) => {
                keypoints.extend([0u8, 0, 0].map(serde_json::Number::from));
            }
            (v, Some(p)) => {
                keypoints.push(number(p.x));
                keypoints.push(number(p.y));
                keypoints.push(serde_json::Number::from(v.coco()));
                labelled += 1;
            }
        }
    }
    let bbox = img
        .frame
        .bbox
        .map(|b| [b.x, b.y, b.w, b.h].map(|v| (v * 1000.0).round() / 1000.0))
        .unwrap_or([0.0; 4]);
    let view = &img.instance.view;
    let r3 = |v: f64| (v * 1000.0).round() / 1000.0;
    let annotation = CocoAnnotation {
        id,
        image_id: id,
        category_id: 1,
        bbox,
        area: r3(img.frame.silhouette_area_px),
        iscrowd: 0,
        keypoints,
        num_keypoints: labelled,
        car: img.car.clone(),
        distance_m: r3(view.distance_m),
        azimuth_deg: r3(view.azimuth_deg),
        elevation_deg: r3(view.elevation_deg),
        roll_deg: r3(view.roll_deg),
        pitch_deg: r3(view.pitch_deg),
        yaw_deg: r3(view.yaw_deg),
        paint_hsv: img.instance.paint_hsv,
        clutter_boxes: img.instance.look.clutter.len(),
    };
    (image, annotation)
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> DatasetError + '_ {
    move |source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<(), DatasetError> {
    let text = serde_json::to_string(value).map_err(|source| DatasetError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    std::fs::write(path, text).map_err(io_err(path))
}

/// The manifest.
pub fn manifest(config: &DatasetConfig, cars: &[Vec<CarModel>; 3]) -> serde_json::Value {
    let mut splits = serde_json::Map::new();
    for (i, split) in Split::ALL.iter().enumerate() {
        splits.insert(
            split.name().to_string(),
            serde_json::json!({
                "count": config.counts[i],
                "cars": cars[i].iter().map(|c| c.name.clone()).collect::<Vec<_>>(),
                "seed": split_seed(config.seed, *split),
                "paint_hue_bands_deg": colours::hue_ranges_deg(*split),
            }),
        );
    }
    serde_json::json!({
        "format": FORMAT,
        "generator": generator(),
        "seed": config.seed,
        "pixel_convention": "centre_at_integer",
        "visibility": {
            "0": "outside the image (written 0, 0, 0)",
            "1": "inside the image, hidden by the car itself or by clutter (z-buffer test)",
            "2": "inside the image and seen"
        },
        "keypoint_names": CAR_KEYPOINT_NAMES,
        "image_seed": "image k of a split is rendered from mix(split seed, k); the image's seed is in annotations.json",
        "splits": splits,
        "camera": camera_json(&config.camera),
        "views": config.views,
        "supersampling": SUPERSAMPLING,
        "realism": config.realism,
        "photos": config.photos.as_ref().map(|p| p.files.clone()).unwrap_or_default(),
        "car_files": "cars/<name>.toml",
    })
}

/// Writes a data set; `progress` is called after every image.
pub fn write_dataset(
    config: &DatasetConfig,
    mut progress: impl FnMut(&Progress),
) -> Result<(), DatasetError> {
    if config.jobs == 0 {
        return Err(DatasetError::NoJobs);
    }
    let cars = split_cars(config.seed)?;
    let cars_dir = config.out.join("cars");
    std::fs::create_dir_all(&cars_dir).map_err(io_err(&cars_dir))?;
    for car in cars.iter().flatten() {
        let path = cars_dir.join(format!("{}.toml", car.name));
        std::fs::write(&path, car.to_toml()).map_err(io_err(&path))?;
    }
    write_json(&config.out.join("manifest.json"), &manifest(config, &cars))?;
    let total_all: usize = config.counts.iter().sum();
    let mut done_all = 0;
    // the held-out splits first: they are small and useful early
    for i in [1usize, 2, 0] {
        let split = Split::ALL[i];
        let n = config.counts[i];
        let dir = config.out.join(split.name());
        let images = dir.join("images");
        std::fs::create_dir_all(&images).map_err(io_err(&images))?;
        let records = render_split(config, &SplitCars::of(split, &cars), n, &images, |done| {
            progress(&Progress {
                split,
                done,
                total: n,
                done_all: done_all + done,
                total_all,
            })
        })?;
        done_all += n;
        let (images, annotations) = records.into_iter().unzip();
        let file = CocoFile {
            images,
            annotations,
            categories: vec![car_category()],
        };
        write_json(&dir.join("annotations.json"), &file)?;
    }
    Ok(())
}

/// Renders and writes the images of one split on `config.jobs` threads; returns the
/// records in image order.
fn render_split(
    config: &DatasetConfig,
    split_cars: &SplitCars<'_>,
    n: usize,
    images: &Path,
    mut progress: impl FnMut(usize),
) -> Result<Vec<(CocoImage, CocoAnnotation)>, DatasetError> {
    let split = split_cars.split;
    if split_cars.cars.is_empty() && n > 0 {
        return Err(DatasetError::NoCars {
            split: split.name(),
        });
    }
    let s_seed = split_seed(config.seed, split);
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let mut slots: Vec<Option<(CocoImage, CocoAnnotation)>> = vec![None; n];
    let (tx, rx) = mpsc::channel::<Result<(usize, CocoImage, CocoAnnotation), DatasetError>>();
    let camera = config.camera;
    std::thread::scope(|scope| -> Result<(), DatasetError> {
        for _ in 0..config.jobs.min(n.max(1)) {
            let tx = tx.clone();
            let (next, stop) = (&next, &stop);
            scope.spawn(move || {
                let mut renderer = match Renderer::new(camera, SUPERSAMPLING) {
                    Ok(mut r) => {
                        r.set_photos(config.photos.clone());
                        r
                    }
                    Err(source) => {
                        let _ = tx.send(Err(DatasetError::Render {
                            split: split.name(),
                            index: 0,
                            source,
                        }));
                        return;
                    }
                };
                loop {
                    if stop.load(Ordering::Relaxed) {
                        return;
                    }
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    if k >= n {
                        return;
                    }
                    let result = render_image_with(
                        &mut renderer,
                        split_cars,
                        image_seed(s_seed, k),
                        &config.views,
                        &config.realism,
                    )
                    .map_err(|e| match e {
                        // name the image
                        DatasetError::Render { split, source, .. } => DatasetError::Render {
                            split,
                            index: k,
                            source,
                        },
                        DatasetError::Compression { split, source, .. } => {
                            DatasetError::Compression {
                                split,
                                index: k,
                                source,
                            }
                        }
                        other => other,
                    })
                    .and_then(|img| {
                        img.frame
                            .image
                            .write_png(&images.join(format!("{k:06}.png")))?;
                        let (i, a) = coco_records(k, &img, &camera);
                        Ok((k, i, a))
                    });
                    let failed = result.is_err();
                    if tx.send(result).is_err() || failed {
                        return;
                    }
                }
            });
        }
        drop(tx);
        let mut done = 0;
        for msg in rx.iter() {
            match msg {
                Ok((k, image, annotation)) => {
                    slots[k] = Some((image, annotation));
                    done += 1;
                    progress(done);
                }
                Err(e) => {
                    stop.store(true, Ordering::Relaxed);
                    return Err(e);
                }
            }
        }
        Ok(())
    })?;
    slots
        .into_iter()
        .map(|s| s.ok_or(DatasetError::WorkerLost))
        .collect()
}

#[cfg(test)]
mod tests;
