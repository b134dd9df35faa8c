//! Bundle-adjustment and reconstruction timings: `cargo bench -p firmware_core --bench bundle`.
//!
//! Views on an arc 5 m around the 14-keypoint mean car (metres, plus two extra points for the
//! 16-point rows), the first two views fixed (the stereo pair), every point seen by every
//! view with 1 px of noise at the Bebop 2's focal length; free views start 1 cm / 0.01 rad
//! and points 2 cm off, as after PnP and triangulation.
//!
//! * `ba_1_iteration/<views>x<points>`: one LM trial step (linearise, Schur complement,
//!   reduced camera system, back-substitution, cost evaluation);
//! * `ba_default/<views>x<points>`: one call with the default configuration (at most 3 trial
//!   steps), what a keyframe tick costs;
//! * `track/keyframe` and `track/plain`: a whole `Reconstruction::track` call with a full
//!   window (10 views), on a frame that becomes a keyframe (PnP + bundle adjustment) and on
//!   one that does not (PnP only).
//!
//! Medians measured 2026-12-14 on the shared 2-core development VM (x86-64 baseline target,
//! release profile) while other builds ran (load average 3-5), so they are upper bounds;
//! `BUNDLE_BENCH_LOOP=3000 perf stat -e task-clock target/release/deps/bundle-*` (CPU time
//! only) gave 26 us for one step and 66 us for the default call at 10 x 14.
//!
//! | views (free) x points | 1 LM step, us | default call (<= 3 steps), us |
//! |---|---|---|
//! | 4 (2) x 6 | 3.7 | 7.5 |
//! | 4 (2) x 14 | 5.7 | 13.3 |
//! | 6 (4) x 10 | 8.7 | 28.9 |
//! | 6 (4) x 14 | 10.1 | 38.9 |
//! | 8 (6) x 10 | 13.4 | 53.2 |
//! | 8 (6) x 14 | 16.1 | 63.7 |
//! | 10 (8) x 6 | 16.6 | 70.9 |
//! | 10 (8) x 10 | 20.7 | 86.1 |
//! | 10 (8) x 14 | 24.7 | 104.6 |
//! | 10 (8) x 16 | 32.3 | 114.6 |
//!
//! `track/keyframe` (full window, 7-10 keypoints per view): 81 us; `track/plain`: 4.1 us.

use criterion::{criterion_group, BatchSize, Criterion};
use firmware_core::bundle::{bundle_adjust, BundleConfig, BundleProblem};
use firmware_core::geometry::{perturb_left, Pose};
use firmware_core::nalgebra::{
    Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector2, Vector3,
};
use firmware_core::reconstruction::{Reconstruction, ReconstructionConfig, ViewObservation};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::hint::black_box;
use std::time::Duration;

use firmware_core::category::CAR_MEAN_SHAPE as CAR;

const CENTRE: Point3<f64> = Point3::new(0.0, 0.0, 0.6);
const FOCAL_PX: f64 = 532.0;

fn car_points(count: usize) -> Vec<Point3<f64>> {
    let mut pts: Vec<Point3<f64>> = CAR
        .iter()
        .map(|[x, y, z]| Point3::new(0.4 * x, 0.4 * y, 0.4 * z + 0.6))
        .collect();
    pts.push(Point3::new(0.0, -2.0, 1.0));
    pts.push(Point3::new(0.0, 2.0, 1.2));
    pts.truncate(count);
    pts
}

/// Camera at `centre` looking at the car (z forward, y down), as `world_from_camera`.
fn looking_at_car(centre: Point3<f64>) -> Pose {
    let z = (CENTRE - centre).normalize();
    let x = (-Vector3::z()).cross(&z).normalize();
    let y = z.cross(&x);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Pose::from_parts(
        Translation3::from(centre.coords),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

fn orbit(az: f64) -> Pose {
    looking_at_car(Point3::new(5.0 * az.cos(), 5.0 * az.sin(), 2.0))
}

fn project(camera_from_world: &Pose, p: &Point3<f64>) -> Vector2<f64> {
    let pc = camera_from_world * p;
    Vector2::new(pc.x / pc.z, pc.y / pc.z)
}

fn problem(views: usize, points: usize, seed: u64) -> BundleProblem {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, 1.0 / FOCAL_PX).unwrap();
    let pts = car_points(points);
    let mut p = BundleProblem::new();
    for (j, x) in pts.iter().enumerate() {
        let d = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        p.set_point(j, &(x + d * 0.02)).unwrap();
    }
    for k in 0..views {
        let az = -1.6
            + if k == 0 {
                0.0
            } else {
                0.06 + 0.1 * (k - 1) as f64
            };
        let truth = orbit(az).inverse();
        let fixed = k < 2;
        let start = if fixed {
            truth
        } else {
            let w = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            let t = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            perturb_left(&truth, &(w * 0.01), &(t * 0.01))
        };
        p.set_view(k, &start, fixed).unwrap();
        for (j, x) in pts.iter().enumerate() {
            let obs =
                project(&truth, x) + Vector2::new(noise.sample(&mut rng), noise.sample(&mut rng));
            p.set_observation(k, j, &obs, 1.0).unwrap();
        }
    }
    p
}

fn bench_bundle(c: &mut Criterion) {
    let one = BundleConfig {
        max_iterations: 1,
        ..BundleConfig::default()
    };
    let default = BundleConfig::default();
    let mut group = c.benchmark_group("ba_1_iteration");
    for views in [4, 6, 8, 10] {
        for points in [6, 10, 14, 16] {
            let p = problem(views, points, 1);
            group.bench_function(format!("{views}x{points}"), |b| {
                b.iter_batched_ref(
                    || p.clone(),
                    |p| black_box(bundle_adjust(p, &one)),
                    BatchSize::SmallInput,
                )
            });
        }
    }
    group.finish();
    let mut group = c.benchmark_group("ba_default");
    for views in [4, 6, 8, 10] {
        for points in [6, 10, 14, 16] {
            let p = problem(views, points, 1);
            group.bench_function(format!("{views}x{points}"), |b| {
                b.iter_batched_ref(
                    || p.clone(),
                    |p| black_box(bundle_adjust(p, &default)),
                    BatchSize::SmallInput,
                )
            });
        }
    }
    group.finish();
}

fn observe(world_from_camera: &Pose, rng: &mut ChaCha8Rng) -> ViewObservation {
    let noise = Normal::new(0.0, 1.0 / FOCAL_PX).unwrap();
    let camera_from_world = world_from_camera.inverse();
    let mut obs = ViewObservation::default();
    for (i, p) in car_points(14).iter().enumerate() {
        let pc = camera_from_world * p;
        // Every keypoint on the camera's side of the car's centre plane through its axis.
        let outward = p - CENTRE;
        if outward.dot(&(world_from_camera.translation.vector - p.coords)) < -0.5 {
            continue;
        }
        obs.image_points[i] = Vector2::new(pc.x / pc.z, pc.y / pc.z)
            + Vector2::new(noise.sample(rng), noise.sample(rng));
        obs.weights[i] = 1.0;
    }
    obs
}

fn bench_track(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let a = orbit(-1.6);
    let b = Translation3::from(a.rotation * Vector3::new(0.3, 0.0, 0.0)) * a;
    let mut rec = Reconstruction::new(ReconstructionConfig::default());
    rec.initialize(&observe(&a, &mut rng), &a, &observe(&b, &mut rng), &b)
        .unwrap();
    let mut az = -1.54;
    let mut prior = b;
    while rec.keyframe_count() < 10 {
        az += 0.05;
        let report = rec
            .track(&observe(&orbit(az), &mut rng), Some(&prior))
            .unwrap();
        prior = report.world_from_camera;
    }
    let keyframe = observe(&orbit(az + 0.06), &mut rng);
    let plain = observe(&orbit(az + 0.005), &mut rng);
    let mut group = c.benchmark_group("track");
    group.bench_function("keyframe", |bch| {
        bch.iter_batched_ref(
            || rec.clone(),
            |r| {
                let out = r.track(&keyframe, Some(&prior)).unwrap();
                assert!(out.keyframe_added);
                black_box(out)
            },
            BatchSize::SmallInput,
        )
    });
    group.bench_function("plain", |bch| {
        bch.iter_batched_ref(
            || rec.clone(),
            |r| {
                let out = r.track(&plain, Some(&prior)).unwrap();
                assert!(!out.keyframe_added);
                black_box(out)
            },
            BatchSize::SmallInput,
        )
    });
    group.finish();
}

fn config() -> Criterion {
    Criterion::default()
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_millis(1200))
        .sample_size(30)
}

criterion_group! {
    name = benches;
    config = config();
    targets = bench_bundle, bench_track
}
/// `BUNDLE_BENCH_LOOP=<calls>` skips criterion and runs that many default-configuration
/// calls on the 10-view, 14-point problem, for counting cycles with
/// `perf stat -e cycles:u,instructions:u` on a loaded machine (user-mode cycles do not count
/// the time other processes hold the core).
fn main() {
    if let Some(calls) = std::env::var("BUNDLE_BENCH_LOOP")
        .ok()
        .and_then(|v| v.parse::<u64>().ok())
    {
        let iterations = std::env::var("BUNDLE_BENCH_ITERATIONS")
            .ok()
            .and_then(|v| v.parse::<u32>().ok())
            .unwrap_or(BundleConfig::default().max_iterations);
        let config = BundleConfig {
            max_iterations: iterations,
            ..BundleConfig::default()
        };
        let p = problem(10, 14, 1);
        let mut total = 0u64;
        for _ in 0..calls {
            let mut q = p.clone();
            total += u64::from(bundle_adjust(black_box(&mut q), &config).iterations);
        }
        println!("{calls} calls, {total} LM iterations");
        return;
    }
    benches();
    Criterion::default().configure_from_args().final_summary();
}
