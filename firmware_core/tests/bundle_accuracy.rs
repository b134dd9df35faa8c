//! Statistical behaviour of bundle adjustment through the public API: from perturbed
//! starts with 1 px and 0.1 px of noise the cost never increases, reaches the chi-square
//! level of the least-squares minimum, and the ground-truth errors drop and scale with the
//! noise.

mod common;

use common::{car, look_at};
use firmware_core::bundle::{bundle_adjust, BundleConfig, BundleProblem, MAX_BA_VIEWS};
use firmware_core::geometry::{perturb_left, theta_u, Pose};
use firmware_core::nalgebra::{Point3, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

fn project(pose: &Pose, p: &Point3<f64>) -> Vector2<f64> {
    let pc = pose * p;
    Vector2::new(pc.x / pc.z, pc.y / pc.z)
}

struct Scene {
    truth_views: [Pose; MAX_BA_VIEWS],
    truth_points: [Point3<f64>; 14],
    problem: BundleProblem,
}

/// Ten views on an arc around the car (the first two a 0.3 m sideways stereo pair,
/// fixed), every point observed in every view with `noise_px` of image noise; the free
/// views and the points start perturbed by `pose_error` (rad, m) and `point_error_m`.
fn scene(seed: u64, noise_px: f64, pose_error: (f64, f64), point_error_m: f64) -> Scene {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let centre = Point3::new(0.0, 0.0, 0.6);
    let mut truth_views = [Pose::identity(); MAX_BA_VIEWS];
    for (k, v) in truth_views.iter_mut().enumerate() {
        let az = if k == 0 {
            0.0
        } else {
            0.06 + 0.12 * (k - 1) as f64
        };
        let radius = 5.0 + 0.2 * libm::sin(k as f64);
        let c = Point3::new(radius * libm::cos(az), radius * libm::sin(az), 1.8);
        *v = look_at(c, centre);
    }
    let truth_points = car();
    let mut problem = BundleProblem::new();
    let noise = Normal::new(0.0, noise_px.max(1e-300) / 530.0).unwrap();
    let draw = |rng: &mut ChaCha8Rng| {
        if noise_px > 0.0 {
            noise.sample(rng)
        } else {
            0.0
        }
    };
    for (k, p) in truth_points.iter().enumerate() {
        let d = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        problem.set_point(k, &(p + d * point_error_m)).unwrap();
    }
    for (k, v) in truth_views.iter().enumerate() {
        let fixed = k < 2;
        let start = if fixed {
            *v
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
            perturb_left(v, &(w * pose_error.0), &(t * pose_error.1))
        };
        problem.set_view(k, &start, fixed).unwrap();
        for (j, p) in truth_points.iter().enumerate() {
            let x = project(v, p) + Vector2::new(draw(&mut rng), draw(&mut rng));
            problem.set_observation(k, j, &x, 1.0).unwrap();
        }
    }
    Scene {
        truth_views,
        truth_points,
        problem,
    }
}

fn errors(s: &Scene) -> (f64, f64, f64) {
    let mut point_sq = 0.0;
    for (k, p) in s.truth_points.iter().enumerate() {
        point_sq += (s.problem.point(k).unwrap() - p).norm_squared();
    }
    let (mut rot_sq, mut pos_sq) = (0.0, 0.0);
    for (k, v) in s.truth_views.iter().enumerate() {
        let e = s.problem.view(k).unwrap() * v.inverse();
        rot_sq += theta_u(&e.rotation).norm_squared();
        let c_est = s.problem.view(k).unwrap().inverse().translation.vector;
        pos_sq += (c_est - v.inverse().translation.vector).norm_squared();
    }
    (
        libm::sqrt(point_sq / 14.0),
        libm::sqrt(rot_sq / 10.0),
        libm::sqrt(pos_sq / 10.0),
    )
}

/// Runs 40 single-iteration calls from a perturbed start, checking after every call
/// that the cost did not increase; returns the ground-truth errors before and after.
fn run_from_perturbed(seed: u64, noise_px: f64) -> ((f64, f64, f64), (f64, f64, f64)) {
    let mut s = scene(seed, noise_px, (0.05, 0.5), 0.5);
    let fixed: [Pose; 2] = [s.problem.view(0).unwrap(), s.problem.view(1).unwrap()];
    let before = errors(&s);
    let cfg = BundleConfig {
        max_iterations: 1,
        ..BundleConfig::default()
    };
    let mut last = s.problem.cost(&cfg);
    for _ in 0..40 {
        let report = bundle_adjust(&mut s.problem, &cfg);
        assert_eq!(report.initial_cost, last);
        assert!(report.final_cost <= report.initial_cost, "{report:?}");
        last = report.final_cost;
    }
    // The fixed views are bit-identical.
    assert_eq!(s.problem.view(0).unwrap(), fixed[0]);
    assert_eq!(s.problem.view(1).unwrap(), fixed[1]);
    // At the least-squares minimum the cost is chi-square: sigma^2 (2 N - unknowns) with
    // N = 140 observations, 8 free views and 14 points.
    let sigma = noise_px / 530.0;
    let expected = sigma * sigma * (280.0 - 48.0 - 42.0);
    assert!(
        last > 0.6 * expected && last < 1.4 * expected,
        "cost {last} vs chi-square mean {expected}"
    );
    (before, errors(&s))
}

#[test]
fn noisy_cost_never_increases_and_error_drops() {
    for seed in 0..4 {
        let ((p0, r0, c0), (p1, r1, c1)) = run_from_perturbed(10 + seed, 1.0);
        assert!(
            p1 < 0.5 * p0 && r1 < 0.5 * r0 && c1 < 0.5 * c0,
            "{p0} {r0} {c0} -> {p1} {r1} {c1}"
        );
        // Only the 0.3 m stereo pair fixes the scale: with 1 px of noise the car's depth
        // from the pair is known to ~0.2 m per point, ~6 cm over 14 points, so the
        // world-frame errors are centimetres to a decimetre.
        assert!(p1 < 0.15 && c1 < 0.2 && r1 < 0.02, "{p1} {r1} {c1}");
        // Ten times less noise, ten times smaller errors.
        let (_, (p2, r2, c2)) = run_from_perturbed(10 + seed, 0.1);
        assert!(p2 < 0.015 && c2 < 0.02 && r2 < 0.002, "{p2} {r2} {c2}");
    }
}
