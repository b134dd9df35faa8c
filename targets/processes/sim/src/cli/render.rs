//! `crossvs-sim render`: one rendered view of a car to a PNG file, to look at.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use crossvs_render::camera::ViewParams;
use crossvs_render::dataset::random_paint;
use crossvs_render::dataset::realism::{Realism, RealismRanges};
use crossvs_render::h264::{psnr, round_trip_still, H264Settings};
use crossvs_render::output::{draw_keypoints, KeypointLabel, PixelBox, Visibility};
use crossvs_render::scene::{random_clutter_avoiding, random_distractors, Look};
use crossvs_render::{scene_mesh, Renderer, Scene, SUPERSAMPLING};
use crossvs_world::cars::resolve_car;
use firmware_core::camera::CameraIntrinsics;
use firmware_core::category::CAR_KEYPOINT_NAMES;
use firmware_core::nalgebra::Point2;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Arguments of `crossvs-sim render`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A built-in car name (`sedan_compact`) or a car file (TOML).
    #[arg(long)]
    car: String,
    /// Distance from the car's keypoint centroid, metres.
    #[arg(long, default_value_t = 8.0)]
    distance_m: f64,
    /// Azimuth of the camera about the car's +z from its +x (0 = front, 90 = left side).
    #[arg(long, default_value_t = 45.0, allow_hyphen_values = true)]
    azimuth_deg: f64,
    /// Elevation of the camera above the centroid, degrees.
    #[arg(long, default_value_t = 10.0, allow_hyphen_values = true)]
    elevation_deg: f64,
    /// Camera roll about its optical axis, degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    roll_deg: f64,
    /// Extra camera pitch (positive looks up), degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pitch_deg: f64,
    /// Extra camera yaw (positive turns right), degrees.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    yaw_deg: f64,
    /// Seed of the look (paint, light, sky, ground, clutter, sensor).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Also place boxes between the camera and the car that may hide part of it.
    #[arg(long)]
    occluders: bool,
    /// Other parked cars placed around the target (tries; a placement that does not fit
    /// is dropped); with --occluders half of them try to stand between the camera and the
    /// car.
    #[arg(long, default_value_t = 0)]
    distractors: usize,
    /// No blur and no sensor noise.
    #[arg(long)]
    clean: bool,
    /// Camera: `bebop2` (856 x 480) or `bebop1` (640 x 368).
    #[arg(long, default_value = "bebop2")]
    camera: String,
    /// Draw the keypoints (green = visible, red = occluded; white ring = left side) and
    /// the silhouette's box.
    #[arg(long)]
    draw_keypoints: bool,
    /// Shrink the written image by this integer factor (markers keep their size).
    #[arg(long, default_value_t = 1)]
    downscale: u32,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
    /// Also write the keypoints (pixel, visibility, depth) and the box as JSON.
    #[arg(long)]
    keypoints_json: Option<PathBuf>,
    /// Render the frame this many times and print the median and minimum time per frame.
    #[arg(long, default_value_t = 1)]
    repeat: usize,
    /// Through the Bebop's camera, every effect on (levels drawn from the seed as the data
    /// sets draw them): shot and read noise, exposure and white-balance drift, defocus,
    /// motion blur of a drifting, turning drone.
    #[arg(long)]
    camera_effects: bool,
    /// Also give the frame an H.264 round trip at this bit rate, kbit/s (timed apart).
    #[arg(long)]
    h264_kbps: Option<u32>,
    /// With `--camera-effects`: a folder of scikit-image's sample photos
    /// (`skimage/data`) for a backdrop and a ground texture.
    #[arg(long)]
    photos: Option<PathBuf>,
}

/// Runs `crossvs-sim render`.
pub fn main(args: Args) -> anyhow::Result<()> {
    let car = resolve_car(&args.car, Path::new("."))?;
    let camera = match args.camera.as_str() {
        "bebop2" => CameraIntrinsics::bebop2(),
        "bebop1" => CameraIntrinsics::bebop1(),
        other => anyhow::bail!("unknown camera `{other}` (bebop2, bebop1)"),
    };
    let view = ViewParams {
        distance_m: args.distance_m,
        azimuth_deg: args.azimuth_deg,
        elevation_deg: args.elevation_deg,
        roll_deg: args.roll_deg,
        pitch_deg: args.pitch_deg,
        yaw_deg: args.yaw_deg,
    };
    let pose = view.pose(&car.centroid()).context("placing the camera")?;
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let paint = random_paint(&mut rng, None);
    let mut look = Look::random(&mut rng, paint);
    if args.clean {
        look = look.without_sensor_effects();
    }
    if args.camera_effects {
        look.camera = Realism::for_image(args.seed, &RealismRanges::everything()).camera;
        look.post.noise_sigma = 0.0;
    }
    let footprint = scene_mesh(&car, &look)?.car.footprint;
    let t = pose.translation.vector;
    look.distractors = random_distractors(
        &mut rng,
        &footprint,
        [t.x, t.y],
        args.distractors,
        if args.occluders { 0.5 } else { 0.0 },
    );
    let avoid: Vec<_> = look.distractors.iter().map(|d| d.rect()).collect();
    look.clutter = random_clutter_avoiding(
        &mut rng,
        &footprint,
        [t.x, t.y],
        [0.0, 0.0],
        if args.occluders { 1.0 } else { 0.0 },
        &avoid,
    );
    let started = Instant::now();
    let mut renderer = Renderer::new(camera, SUPERSAMPLING)?;
    if let Some(dir) = &args.photos {
        let library = crossvs_render::photos::PhotoLibrary::load(dir)?;
        if library.is_empty() {
            println!("no photographs in {}", dir.display());
        }
        renderer.set_photos(Some(std::sync::Arc::new(library)));
    }
    let setup = started.elapsed();
    let scene = Scene {
        car: &car,
        world_from_camera: pose,
        look: &look,
    };
    let mut times = Vec::with_capacity(args.repeat.max(1));
    let mut frame = None;
    for _ in 0..args.repeat.max(1) {
        let started = Instant::now();
        frame = Some(renderer.render(&scene)?);
        times.push(started.elapsed().as_secs_f64() * 1e3);
    }
    let mut frame = frame.context("no frame rendered")?;
    times.sort_by(f64::total_cmp);
    let took = times[times.len() / 2];
    if let Some(kbps) = args.h264_kbps {
        let settings = H264Settings {
            bitrate_bps: kbps.saturating_mul(1000),
            ..H264Settings::default()
        };
        let (w, h) = (camera.width_px as usize, camera.height_px as usize);
        let mut codec_times = Vec::with_capacity(args.repeat.max(1));
        let mut coded = frame.image.data.clone();
        let mut bytes = 0;
        for _ in 0..args.repeat.max(1) {
            coded.copy_from_slice(&frame.image.data);
            let started = Instant::now();
            bytes = round_trip_still(&mut coded, w, h, &settings)?;
            codec_times.push(started.elapsed().as_secs_f64() * 1e3);
        }
        codec_times.sort_by(f64::total_cmp);
        println!(
            "H.264 round trip at {kbps} kbit/s: {bytes} bytes, PSNR {:.2} dB, {:.1} ms (median of {}, fastest {:.1} ms)",
            psnr(&frame.image.data, &coded),
            codec_times[codec_times.len() / 2],
            codec_times.len(),
            codec_times[0],
        );
        frame.image.data = coded;
    }
    let mut image = frame.image.downscale(args.downscale);
    if args.draw_keypoints {
        // markers drawn after shrinking, so they keep their size
        let f = args.downscale.max(1) as f64;
        let to_small = |v: f64| (v + 0.5) / f - 0.5;
        let labels: Vec<_> = frame
            .keypoints
            .iter()
            .map(|k| KeypointLabel {
                pixel: k.pixel.map(|p| Point2::new(to_small(p.x), to_small(p.y))),
                ..*k
            })
            .collect();
        let bbox = frame.bbox.map(|b| PixelBox {
            x: to_small(b.x),
            y: to_small(b.y),
            w: b.w / f,
            h: b.h / f,
        });
        draw_keypoints(&mut image, &labels, bbox.as_ref());
    }
    image.write_png(&args.out)?;
    let count = |v: Visibility| frame.keypoints.iter().filter(|k| k.visibility == v).count();
    println!(
        "{}: {} at {:.1} m, azimuth {:.1} deg, elevation {:.1} deg: {} visible, {} occluded, {} outside; rendered in {:.1} ms (median of {}, fastest {:.1} ms; renderer set-up {:.0} ms)",
        args.out.display(),
        car.name,
        args.distance_m,
        args.azimuth_deg,
        args.elevation_deg,
        count(Visibility::Visible),
        count(Visibility::Occluded),
        count(Visibility::Outside),
        took,
        times.len(),
        times[0],
        setup.as_secs_f64() * 1e3,
    );
    if let Some(path) = &args.keypoints_json {
        let keypoints: Vec<_> = frame
            .keypoints
            .iter()
            .zip(CAR_KEYPOINT_NAMES.iter())
            .map(|(k, name)| {
                serde_json::json!({
                    "name": name,
                    "u": k.pixel.map(|p| p.x),
                    "v": k.pixel.map(|p| p.y),
                    "visibility": k.visibility.coco(),
                    "depth_m": k.depth_m,
                })
            })
            .collect();
        let doc = serde_json::json!({
            "car": car.name,
            "pixel_convention": "centre_at_integer",
            "view": view,
            "seed": args.seed,
            "width": camera.width_px,
            "height": camera.height_px,
            "keypoints": keypoints,
            "bbox": frame.bbox.map(|b| [b.x, b.y, b.w, b.h]),
            "silhouette_area_px": frame.silhouette_area_px,
        });
        let text = serde_json::to_string_pretty(&doc)?;
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
