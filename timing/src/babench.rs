//! Bundle adjustment cost against window size (views) and point count.
//!
//! Each problem: a built-in car's keypoints (padded to 16 with points above the roof),
//! views on an arc 6 m around the car, 0.5 px noise, the first two views fixed (as the
//! core's reconstruction fixes its two stereo views), free views perturbed by ~1 deg and
//! ~3 cm, points by ~5 cm. One `bundle_adjust` call with the core's default settings (at
//! most 4 Levenberg-Marquardt steps) is timed; sizes are interleaved repetition by
//! repetition.

use firmware_core::bundle::{
    bundle_adjust, BundleConfig, BundleProblem, MAX_BA_POINTS, MAX_BA_VIEWS,
};
use firmware_core::camera::CameraIntrinsics;
use firmware_core::geometry::Pose;
use firmware_core::nalgebra::{Point3, UnitQuaternion, Vector2, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::stats::LatencyHistogram;
use crossvs_clock::monotonic_ns;

/// Problem sizes of the scaling table: (views, points).
pub fn default_sizes() -> Vec<(usize, usize)> {
    let mut s = Vec::new();
    for views in [2usize, 3, 4, 6, 8, 10] {
        for points in [6usize, 10, 14, 16] {
            s.push((views.min(MAX_BA_VIEWS), points.min(MAX_BA_POINTS)));
        }
    }
    s
}

/// Builds one perturbed problem of `views` x `points`.
pub fn build_problem(
    car: &[Point3<f64>],
    views: usize,
    points: usize,
    rng: &mut ChaCha8Rng,
) -> BundleProblem {
    let k = CameraIntrinsics::bebop2();
    let centre = car.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / car.len().max(1) as f64;
    let mut pts: Vec<Point3<f64>> = car.to_vec();
    let mut extra = 0.0;
    while pts.len() < points {
        extra += 0.3;
        pts.push(Point3::from(
            centre + Vector3::new(extra - 0.5, 0.2, 1.8 + 0.1 * extra),
        ));
    }
    pts.truncate(points);
    let pix = Normal::new(0.0, 0.5 / k.fx).unwrap_or_else(|_| unreachable!());
    let ang = Normal::new(0.0, 1f64.to_radians()).unwrap_or_else(|_| unreachable!());
    let pos = Normal::new(0.0, 0.03).unwrap_or_else(|_| unreachable!());
    let pt = Normal::new(0.0, 0.05).unwrap_or_else(|_| unreachable!());
    let mut problem = BundleProblem::new();
    for v in 0..views {
        let az = -0.6 + 1.2 * v as f64 / (views.max(2) - 1) as f64;
        let position = Point3::from(centre + Vector3::new(6.0 * az.cos(), 6.0 * az.sin(), 1.5));
        let Ok(world_from_camera) = crossvs_world::world::look_at(&position, &Point3::from(centre))
        else {
            continue;
        };
        let truth = world_from_camera.inverse();
        let fixed = v < 2;
        let start = if fixed {
            truth
        } else {
            let d = Pose::from_parts(
                Vector3::new(pos.sample(rng), pos.sample(rng), pos.sample(rng)).into(),
                UnitQuaternion::from_scaled_axis(Vector3::new(
                    ang.sample(rng),
                    ang.sample(rng),
                    ang.sample(rng),
                )),
            );
            d * truth
        };
        // Indices are below the capacities (sizes are clamped), poses finite: cannot fail.
        let _ = problem.set_view(v, &start, fixed);
        for (i, p) in pts.iter().enumerate() {
            let c = truth.transform_point(p);
            let x = Vector2::new(c.x / c.z + pix.sample(rng), c.y / c.z + pix.sample(rng));
            if v == 0 {
                let noisy = Point3::new(
                    p.x + pt.sample(rng),
                    p.y + pt.sample(rng),
                    p.z + pt.sample(rng),
                );
                let _ = problem.set_point(i, &noisy);
            }
            let _ = problem.set_observation(v, i, &x, 1.0);
        }
    }
    problem
}

/// Timing and effect of one size.
#[derive(Clone, Debug)]
pub struct SizeResult {
    /// Views in the window.
    pub views: usize,
    /// Points.
    pub points: usize,
    /// Observations per problem.
    pub observations: u32,
    /// Time per `bundle_adjust` call, ns.
    pub time: LatencyHistogram,
    /// Median of final / initial robust cost.
    pub median_cost_ratio: f64,
    /// Mean LM steps per call.
    pub mean_iterations: f64,
}

/// Runs `repeats` problems of every size, sizes interleaved.
pub fn scaling(
    car: &[Point3<f64>],
    sizes: &[(usize, usize)],
    repeats: u32,
    seed: u64,
) -> Vec<SizeResult> {
    let config = BundleConfig::default();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut results: Vec<(SizeResult, Vec<f64>, u64)> = sizes
        .iter()
        .map(|&(views, points)| {
            (
                SizeResult {
                    views,
                    points,
                    observations: 0,
                    time: LatencyHistogram::new(),
                    median_cost_ratio: f64::NAN,
                    mean_iterations: 0.0,
                },
                Vec::with_capacity(repeats as usize),
                0,
            )
        })
        .collect();
    for _ in 0..repeats {
        for (r, ratios, iterations) in results.iter_mut() {
            let mut problem = build_problem(car, r.views, r.points, &mut rng);
            r.observations = problem.observation_count();
            let t0 = monotonic_ns();
            let report = bundle_adjust(&mut problem, &config);
            let dt = monotonic_ns().saturating_sub(t0);
            r.time.record(dt);
            if report.initial_cost > 0.0 {
                ratios.push(report.final_cost / report.initial_cost);
            }
            *iterations += u64::from(report.iterations);
        }
    }
    results
        .into_iter()
        .map(|(mut r, mut ratios, iterations)| {
            ratios.sort_by(f64::total_cmp);
            r.median_cost_ratio = ratios.get(ratios.len() / 2).copied().unwrap_or(f64::NAN);
            r.mean_iterations = iterations as f64 / f64::from(repeats.max(1));
            r
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn problems_have_the_asked_size_and_adjustment_lowers_the_cost() {
        let car = crossvs_world::cars::builtin_car("sedan_compact")
            .unwrap()
            .keypoints;
        let r = scaling(&car, &[(4, 16), (2, 6)], 3, 7);
        assert_eq!(r[0].observations, 4 * 16);
        assert_eq!(r[1].observations, 2 * 6);
        assert!(r[0].median_cost_ratio < 1.0, "{}", r[0].median_cost_ratio);
        assert_eq!(r[0].time.count(), 3);
    }
}
