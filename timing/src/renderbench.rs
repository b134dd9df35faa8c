//! The renderer's cost per frame at the Bebop 2's 856 x 480, on one thread, over a fixed
//! set of views: near, mid and far, and mid with other parked cars (some between the
//! camera and the target), each drawn the way the data sets draw an image (the built-in
//! cars in turn, a random look, scene objects and occluders) with every camera effect on
//! (sensor noise, exposure and white-balance drift, defocus, motion blur), every view
//! rendered `repeats` times. Beside each class: the same views through an ideal camera
//! (no camera effects, no blur), so the table shows what the camera model costs in the
//! same run, and the H.264 round trip of each frame at the Bebop's bit rate, timed on its
//! own (the flight camera's optional last step).
//!
//! Each frame is timed twice: the thread's CPU time (what the frame costs on one core,
//! whatever else the machine runs; the goals) and the wall time (the same on an idle
//! core, longer when other processes share it).

use crossvs_render::car_mesh::build_car_mesh;
use crossvs_render::dataset::realism::{Realism, RealismRanges};
use crossvs_render::dataset::sample::{random_instance, ViewRanges};
use crossvs_render::dataset::Split;
use crossvs_render::h264::{H264Error, H264Settings, H264Stream};
use crossvs_render::scene::random_distractors;
use crossvs_render::{RenderError, Renderer, Scene, SUPERSAMPLING};
use crossvs_world::cars::{builtin_cars, CarError, CarModel};
use firmware_core::camera::CameraIntrinsics;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::report::{format_ratio, Goal, Section, Table};
use crate::stats::LatencyHistogram;
use crossvs_clock::{monotonic_ns, thread_cpu_ns};

/// Per-frame p50 target with every realism feature on, ms.
pub const P50_GOAL_MS: f64 = 20.0;
/// Per-frame p90 target with every realism feature on, ms.
pub const P90_GOAL_MS: f64 = 30.0;

/// The benchmark's settings.
#[derive(Clone, Debug, Serialize)]
pub struct RenderBenchConfig {
    /// Views per class.
    pub views: usize,
    /// Renders of each view.
    pub repeats: usize,
    /// Seed of the views and looks.
    pub seed: u64,
}

impl Default for RenderBenchConfig {
    fn default() -> Self {
        Self {
            views: 10,
            repeats: 3,
            seed: 1,
        }
    }
}

/// A class of views: a name, the distances it is drawn from and the other cars in it.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct ViewClass {
    /// "near", "mid", "far", "mid, 3 other cars".
    pub name: &'static str,
    /// Distance from the car's keypoint centroid, metres.
    pub distance_m: [f64; 2],
    /// Other parked cars.
    pub distractors: usize,
}

/// The fixed classes.
pub const CLASSES: [ViewClass; 4] = [
    ViewClass {
        name: "near",
        distance_m: [3.5, 5.0],
        distractors: 0,
    },
    ViewClass {
        name: "mid",
        distance_m: [7.0, 9.0],
        distractors: 0,
    },
    ViewClass {
        name: "far",
        distance_m: [13.0, 16.0],
        distractors: 0,
    },
    ViewClass {
        name: "mid, 3 other cars",
        distance_m: [7.0, 9.0],
        distractors: 3,
    },
];

/// Share of the other cars drawn between the camera and the target.
const IN_FRONT_PROBABILITY: f64 = 0.3;

/// Why the benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum RenderBenchError {
    /// A frame could not be rendered.
    #[error(transparent)]
    Render(#[from] RenderError),
    /// The built-in cars could not be loaded.
    #[error(transparent)]
    Cars(#[from] CarError),
    /// The H.264 codec failed.
    #[error(transparent)]
    H264(#[from] H264Error),
}

/// One class's frame times.
#[derive(Clone, Debug)]
pub struct ClassResult {
    /// The class.
    pub class: ViewClass,
    /// CPU time of the frames with every feature the look draws.
    pub full: LatencyHistogram,
    /// Wall time of the same frames.
    pub full_wall: LatencyHistogram,
    /// CPU time of the same frames through an ideal camera.
    pub clean: LatencyHistogram,
    /// CPU time of the H.264 round trip of each full frame.
    pub h264: LatencyHistogram,
    /// Mean triangles per view (car, clutter and scene).
    pub triangles: f64,
}

/// Renders every class's views and times each frame.
pub fn measure(config: &RenderBenchConfig) -> Result<Vec<ClassResult>, RenderBenchError> {
    let camera = CameraIntrinsics::bebop2();
    let mut renderer = Renderer::new(camera, SUPERSAMPLING)?;
    let cars: Vec<CarModel> = builtin_cars()?;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    // one stream through the whole run, as a flight's (its first frame is an intra frame)
    let mut codec = H264Stream::new(
        camera.width_px as usize,
        camera.height_px as usize,
        &H264Settings::default(),
    )?;
    let mut out = Vec::new();
    for class in CLASSES {
        let ranges = ViewRanges {
            distance_m: class.distance_m,
            ..ViewRanges::default()
        };
        let mut result = ClassResult {
            class,
            full: LatencyHistogram::new(),
            full_wall: LatencyHistogram::new(),
            clean: LatencyHistogram::new(),
            h264: LatencyHistogram::new(),
            triangles: 0.0,
        };
        for v in 0..config.views {
            let car = &cars[v % cars.len()];
            let footprint = build_car_mesh(car).map_err(RenderError::from)?.footprint;
            let mut instance =
                random_instance(&mut rng, Split::Test, car, &footprint, &ranges, &camera);
            let Ok(pose) = instance.view.pose(&car.centroid()) else {
                continue;
            };
            let t = pose.translation.vector;
            instance.look.distractors = random_distractors(
                &mut rng,
                &footprint,
                [t.x, t.y],
                class.distractors,
                IN_FRONT_PROBABILITY,
            );
            let clean_look = instance.look.clone().without_sensor_effects();
            instance.look.camera = Realism::random(&mut rng, &RealismRanges::everything()).camera;
            result.triangles += crossvs_render::scene_mesh(car, &instance.look)?
                .mesh
                .triangles
                .len() as f64;
            // Interleaved, so that both see the same machine state.
            for _ in 0..config.repeats.max(1) {
                for (look, full) in [(&instance.look, true), (&clean_look, false)] {
                    let scene = Scene {
                        car,
                        world_from_camera: pose,
                        look,
                    };
                    let (cpu0, wall0) = (thread_cpu_ns(), monotonic_ns());
                    let mut frame = renderer.render(&scene)?;
                    let (cpu, wall) = (thread_cpu_ns() - cpu0, monotonic_ns() - wall0);
                    if full {
                        result.full.record(cpu);
                        result.full_wall.record(wall);
                        let cpu0 = thread_cpu_ns();
                        codec.round_trip(&mut frame.image.data)?;
                        result.h264.record(thread_cpu_ns() - cpu0);
                    } else {
                        result.clean.record(cpu);
                    }
                    std::hint::black_box(frame);
                }
            }
        }
        result.triangles /= config.views.max(1) as f64;
        out.push(result);
    }
    Ok(out)
}

fn ms(ns: u64) -> String {
    format!("{:.1}", ns as f64 * 1e-6)
}

/// The benchmark's section: one row per class and one for all, the goals.
pub fn section(config: &RenderBenchConfig, results: &[ClassResult]) -> Section {
    let mut section = Section::new(
        "render",
        serde_json::to_value(config).unwrap_or(serde_json::Value::Null),
    );
    let mut table = Table::new(
        "renderer: ms of CPU per 856x480 frame, one thread, 2x2 samples per pixel, every camera effect on",
        &[
            "views",
            "frames",
            "triangles",
            "p50",
            "p90",
            "max",
            "wall p50",
            "ideal camera p50",
            "full / ideal",
            "H.264 p50",
        ],
    );
    let mut all = ClassResult {
        class: ViewClass {
            name: "all",
            distance_m: [0.0; 2],
            distractors: 0,
        },
        full: LatencyHistogram::new(),
        full_wall: LatencyHistogram::new(),
        clean: LatencyHistogram::new(),
        h264: LatencyHistogram::new(),
        triangles: f64::NAN,
    };
    let row = |name: String, r: &ClassResult| {
        let f = r.full.summary();
        let c = r.clean.summary();
        vec![
            name,
            f.count.to_string(),
            if r.triangles.is_finite() {
                format!("{:.0}", r.triangles)
            } else {
                String::new()
            },
            ms(f.p50_ns),
            ms(f.p90_ns),
            ms(f.max_ns),
            ms(r.full_wall.summary().p50_ns),
            ms(c.p50_ns),
            format_ratio(f.p50_ns as f64 / c.p50_ns.max(1) as f64),
            ms(r.h264.summary().p50_ns),
        ]
    };
    let mut rows = Vec::new();
    for r in results {
        all.full.merge(&r.full);
        all.full_wall.merge(&r.full_wall);
        all.clean.merge(&r.clean);
        all.h264.merge(&r.h264);
        let d = r.class.distance_m;
        rows.push(row(
            format!("{} ({:.1}-{:.0} m)", r.class.name, d[0], d[1]),
            r,
        ));
    }
    rows.push(row("all".into(), &all));
    for r in rows {
        table.push(r);
    }
    section.tables.push(table);
    let s = all.full.summary();
    let (p50, p90) = (s.p50_ns as f64 * 1e-6, s.p90_ns as f64 * 1e-6);
    section.goals.push(Goal::new(
        "render p50 (CPU), all views",
        &format!("<= {P50_GOAL_MS} ms"),
        format!("{p50:.1} ms"),
        Some(p50 <= P50_GOAL_MS),
    ));
    section.goals.push(Goal::new(
        "render p90 (CPU), all views",
        &format!("<= {P90_GOAL_MS} ms"),
        format!("{p90:.1} ms"),
        Some(p90 <= P90_GOAL_MS),
    ));
    section.results = serde_json::json!({
        "classes": results.iter().map(|r| serde_json::json!({
            "name": r.class.name,
            "distance_m": r.class.distance_m,
            "triangles": r.triangles,
            "full": r.full.summary(),
            "full_wall": r.full_wall.summary(),
            "clean": r.clean.summary(),
            "h264": r.h264.summary(),
            "distractors": r.class.distractors,
        })).collect::<Vec<_>>(),
        "all": { "full": all.full.summary(), "full_wall": all.full_wall.summary(), "clean": all.clean.summary() },
    });
    section
}
