//! PnP timings: `cargo bench -p firmware_core --bench pnp`.
//!
//! The 14-keypoint mean car (metres), Bebop 2 intrinsics, camera 4-8 m away, 1 px noise
//! (`solve_14pts_2px`: 2 px).
//!
//! Cost (`cargo bench -p firmware_core --bench pnp`, release, 14 keypoints, 1 px noise,
//! criterion medians; measured on a shared 2-core machine while other builds ran, so these
//! are upper bounds): `refine_pnp` from the previous tick's pose 3.7 us (also with 3 of the
//! 14 keypoints replaced by random pixels), from 10 deg / 0.5 m off 7.3 us; `solve_pnp`
//! 5.2 us, 7.4 us at 2 px, 45 us with 3 of the 14 keypoints replaced by random pixels,
//! 7.4 us on the 7 near-coplanar keypoints of a side view. Against OpenCV's SQPNP on the
//! same problems in the same run (`crossvs-timing core --runs 1 --ba-repeats 5`, 2000
//! views of a 14-keypoint car 4-8 m away per noise level, p50 per call): 4.5-4.6 / 4.9-5.0
//! / 5.7-6.0 us against 14.9-15.2 / 14.9-15.2 / 15.4-15.8 us at 0.5 / 1 / 2 px (2.6-3.3x
//! faster), the median rotation error 0.96 / 0.96 / 0.98 of SQPNP's.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use firmware_core::camera::CameraIntrinsics;
use firmware_core::geometry::{perturb_left, Pose};
use firmware_core::nalgebra::{Point2, Point3, Vector2, Vector3};
use firmware_core::pnp::{refine_pnp, solve_pnp, PnpConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::hint::black_box;

use firmware_core::category::CAR_MEAN_SHAPE as CAR;

struct Scene {
    world: Vec<Point3<f64>>,
    image: Vec<Vector2<f64>>,
    truth: Pose,
}

// The tests' scene helpers: `look_at_pose` is the views' camera.
#[path = "../tests/common/pnp_scenes.rs"]
mod pnp_scenes;
use pnp_scenes::look_at_pose as look_at;

/// Views with every keypoint in the image; `outliers` keypoints moved to random pixels.
fn scenes(count: usize, world: &[Point3<f64>], sigma_px: f64, outliers: usize) -> Vec<Scene> {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let cam = CameraIntrinsics::bebop2();
    let noise = Normal::new(0.0, sigma_px).unwrap();
    let target = Point3::from(world.iter().map(|p| p.coords).sum::<Vector3<f64>>() / 14.0);
    let mut out = Vec::new();
    while out.len() < count {
        let distance = rng.random_range(4.0..8.0);
        let truth = look_at(&mut rng, &target, distance);
        let pixels: Option<Vec<Point2<f64>>> = world
            .iter()
            .map(|p| {
                cam.project(&(truth * p).coords)
                    .filter(|px| cam.contains(px))
            })
            .collect();
        let Some(pixels) = pixels else { continue };
        let image = pixels
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let p = if i < outliers {
                    Point2::new(rng.random_range(0.0..856.0), rng.random_range(0.0..480.0))
                } else {
                    Point2::new(p.x + noise.sample(&mut rng), p.y + noise.sample(&mut rng))
                };
                cam.undistort(&p).unwrap()
            })
            .collect();
        out.push(Scene {
            world: world.to_vec(),
            image,
            truth,
        });
    }
    out
}

fn bench(c: &mut Criterion) {
    let car: Vec<Point3<f64>> = CAR
        .iter()
        .map(|p| Point3::new(p[0], p[1], p[2]) * 0.4)
        .collect();
    let config = PnpConfig::default();
    let weights = [1.0; 14];
    let mut group = c.benchmark_group("pnp");

    let clean = scenes(64, &car, 1.0, 0);
    let dirty = scenes(64, &car, 1.0, 3);
    let mut k = 0usize;
    let mut next = |set: &[Scene]| {
        k = (k + 1) % set.len();
        k
    };

    // The control tick: the prior is the previous tick's pose (0.5 deg, 2 cm away).
    group.bench_function("refine_tick_14pts", |b| {
        b.iter_batched(
            || {
                let s = &clean[next(&clean)];
                let prior = perturb_left(
                    &s.truth,
                    &Vector3::new(0.005, -0.006, 0.004),
                    &Vector3::new(0.01, -0.015, 0.008),
                );
                (s, prior)
            },
            |(s, prior)| black_box(refine_pnp(&prior, &s.world, &s.image, &weights, &config)),
            BatchSize::SmallInput,
        )
    });
    group.bench_function("refine_far_prior_14pts", |b| {
        b.iter_batched(
            || {
                let s = &clean[next(&clean)];
                let prior = perturb_left(
                    &s.truth,
                    &(Vector3::new(1.0, -1.0, 0.5).normalize() * 10f64.to_radians()),
                    &(Vector3::new(0.3, 0.4, -0.2).normalize() * 0.5),
                );
                (s, prior)
            },
            |(s, prior)| black_box(refine_pnp(&prior, &s.world, &s.image, &weights, &config)),
            BatchSize::SmallInput,
        )
    });
    group.bench_function("refine_tick_14pts_3_outliers", |b| {
        b.iter_batched(
            || {
                let s = &dirty[next(&dirty)];
                let prior = perturb_left(
                    &s.truth,
                    &Vector3::new(0.005, -0.006, 0.004),
                    &Vector3::new(0.01, -0.015, 0.008),
                );
                (s, prior)
            },
            |(s, prior)| black_box(refine_pnp(&prior, &s.world, &s.image, &weights, &config)),
            BatchSize::SmallInput,
        )
    });
    group.bench_function("solve_14pts", |b| {
        b.iter_batched(
            || &clean[next(&clean)],
            |s| black_box(solve_pnp(&s.world, &s.image, &weights, &config)),
            BatchSize::SmallInput,
        )
    });
    let noisier = scenes(64, &car, 2.0, 0);
    group.bench_function("solve_14pts_2px", |b| {
        b.iter_batched(
            || &noisier[next(&noisier)],
            |s| black_box(solve_pnp(&s.world, &s.image, &weights, &config)),
            BatchSize::SmallInput,
        )
    });
    group.bench_function("solve_14pts_3_outliers", |b| {
        b.iter_batched(
            || &dirty[next(&dirty)],
            |s| black_box(solve_pnp(&s.world, &s.image, &weights, &config)),
            BatchSize::SmallInput,
        )
    });
    let side: Vec<Point3<f64>> = car.iter().step_by(2).copied().collect();
    let side_scenes: Vec<Scene> = scenes(64, &car, 1.0, 0)
        .into_iter()
        .map(|s| Scene {
            world: side.clone(),
            image: s.image.iter().step_by(2).copied().collect(),
            truth: s.truth,
        })
        .collect();
    let side_weights = [1.0; 7];
    group.bench_function("solve_7pts_near_planar", |b| {
        b.iter_batched(
            || &side_scenes[next(&side_scenes)],
            |s| black_box(solve_pnp(&s.world, &s.image, &side_weights, &config)),
            BatchSize::SmallInput,
        )
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
