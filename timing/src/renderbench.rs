//! The renderer's cost per frame at the Bebop 2's 856 x 480, on one thread, over a fixed
//! set of views: near, mid and far, each drawn the way the data sets draw an image (the
//! built-in cars in turn, a random look, clutter and occluders), every view rendered
//! `repeats` times. Beside each class the same views without the sensor effects (blur and
//! noise), so the table shows what the camera model costs in the same run.
//!
//! Each frame is timed twice: the thread's CPU time (what the frame costs on one core,
//! whatever else the machine runs; the goals) and the wall time (the same on an idle
//! core, longer when other processes share it).

use crossvs_render::car_mesh::build_car_mesh;
use crossvs_render::dataset::sample::{random_instance, ViewRanges};
use crossvs_render::dataset::Split;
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

/// A class of views: a name and the distances it is drawn from.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct ViewClass {
    /// "near", "mid", "far".
    pub name: &'static str,
    /// Distance from the car's keypoint centroid, metres.
    pub distance_m: [f64; 2],
}

/// The fixed classes.
pub const CLASSES: [ViewClass; 3] = [
    ViewClass {
        name: "near",
        distance_m: [3.5, 5.0],
    },
    ViewClass {
        name: "mid",
        distance_m: [7.0, 9.0],
    },
    ViewClass {
        name: "far",
        distance_m: [13.0, 16.0],
    },
];

/// Why the benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum RenderBenchError {
    /// A frame could not be rendered.
    #[error(transparent)]
    Render(#[from] RenderError),
    /// The built-in cars could not be loaded.
    #[error(transparent)]
    Cars(#[from] CarError),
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
    /// CPU time of the same frames without blur and sensor noise.
    pub clean: LatencyHistogram,
    /// Mean triangles per view (car, clutter and scene).
    pub triangles: f64,
}

/// Renders every class's views and times each frame.
pub fn measure(config: &RenderBenchConfig) -> Result<Vec<ClassResult>, RenderBenchError> {
    let camera = CameraIntrinsics::bebop2();
    let mut renderer = Renderer::new(camera, SUPERSAMPLING)?;
    let cars: Vec<CarModel> = builtin_cars()?;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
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
            triangles: 0.0,
        };
        for v in 0..config.views {
            let car = &cars[v % cars.len()];
            let footprint = build_car_mesh(car).map_err(RenderError::from)?.footprint;
            let instance =
                random_instance(&mut rng, Split::Test, car, &footprint, &ranges, &camera);
            let Ok(pose) = instance.view.pose(&car.centroid()) else {
                continue;
            };
            let clean_look = instance.look.clone().without_sensor_effects();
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
                    let frame = renderer.render(&scene)?;
                    let (cpu, wall) = (thread_cpu_ns() - cpu0, monotonic_ns() - wall0);
                    std::hint::black_box(frame);
                    if full {
                        result.full.record(cpu);
                        result.full_wall.record(wall);
                    } else {
                        result.clean.record(cpu);
                    }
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
        "renderer: ms of CPU per 856x480 frame, one thread (2x2 samples per pixel)",
        &[
            "views",
            "frames",
            "triangles",
            "p50",
            "p90",
            "max",
            "wall p50",
            "clean p50",
            "full / clean",
        ],
    );
    let mut all = ClassResult {
        class: ViewClass {
            name: "all",
            distance_m: [0.0; 2],
        },
        full: LatencyHistogram::new(),
        full_wall: LatencyHistogram::new(),
        clean: LatencyHistogram::new(),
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
        ]
    };
    let mut rows = Vec::new();
    for r in results {
        all.full.merge(&r.full);
        all.full_wall.merge(&r.full_wall);
        all.clean.merge(&r.clean);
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
        })).collect::<Vec<_>>(),
        "all": { "full": all.full.summary(), "full_wall": all.full_wall.summary(), "clean": all.clean.summary() },
    });
    section
}
