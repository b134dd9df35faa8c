//! Bundle adjustment through the public API: an exact solution stays and a perturbed one
//! is recovered; from perturbed starts with 1 px and 0.1 px of noise the cost never
//! increases, reaches the chi-square level of the least-squares minimum, and the
//! ground-truth errors drop and scale with the noise; Huber loss, fixed points, bounded
//! iterations, validated edits and extreme finite problems.

mod common;

use common::{car, look_at};
use firmware_core::bundle::*;
use firmware_core::geometry::{
    exp_so3, perturb_left, point_is_finite, pose_is_finite, theta_u, Pose,
};
use firmware_core::nalgebra::{self as nalgebra, Point3, UnitQuaternion, Vector2, Vector3};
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

#[test]
fn exact_solution_does_not_move() {
    let mut s = scene(1, 0.0, (0.0, 0.0), 0.0);
    let before = s.problem.clone();
    let cfg = BundleConfig {
        max_iterations: 4,
        ..BundleConfig::default()
    };
    let report = bundle_adjust(&mut s.problem, &cfg);
    assert!(report.final_cost <= report.initial_cost);
    assert!(report.initial_cost < 1e-25, "{report:?}");
    assert_eq!(report.observations, 140);
    for k in 0..MAX_BA_VIEWS {
        let a = before.view(k).unwrap();
        let b = s.problem.view(k).unwrap();
        assert!((a.translation.vector - b.translation.vector).norm() < 1e-13);
        assert!(a.rotation.angle_to(&b.rotation) < 1e-13);
    }
    for k in 0..14 {
        assert!((before.point(k).unwrap() - s.problem.point(k).unwrap()).norm() < 1e-13);
    }
}

#[test]
fn recovers_exact_solution_from_perturbed_start() {
    let mut s = scene(2, 0.0, (0.02, 0.1), 0.1);
    let cfg = BundleConfig {
        max_iterations: 50,
        ..BundleConfig::default()
    };
    let report = bundle_adjust(&mut s.problem, &cfg);
    assert!(report.final_cost < 1e-20, "{report:?}");
    let (p, r, c) = errors(&s);
    assert!(p < 1e-9 && r < 1e-9 && c < 1e-9, "{p} {r} {c}");
}

#[test]
fn huber_loss_limits_a_gross_outlier() {
    let x = {
        let s = scene(3, 0.0, (0.0, 0.0), 0.0);
        project(&s.truth_views[5], &s.truth_points[3]) + Vector2::new(0.1, -0.08)
    };
    let cfg = BundleConfig {
        max_iterations: 60,
        ..BundleConfig::default()
    };
    let mut s = scene(3, 0.0, (0.01, 0.05), 0.05);
    s.problem.set_observation(5, 3, &x, 1.0).unwrap();
    bundle_adjust(&mut s.problem, &cfg);
    let robust = errors(&s);
    let mut t = scene(3, 0.0, (0.01, 0.05), 0.05);
    t.problem.set_observation(5, 3, &x, 1.0).unwrap();
    let plain = BundleConfig {
        robust_scale: f64::INFINITY,
        ..cfg
    };
    bundle_adjust(&mut t.problem, &plain);
    let squared = errors(&t);
    assert!(robust.0 < 0.2 * squared.0, "{robust:?} vs {squared:?}");
    assert!(robust.0 < 0.01, "{robust:?}");
}

#[test]
fn fixed_points_and_gauge_free_problems() {
    // No fixed view: LM damping handles the 7-DOF gauge freedom; cost still decreases.
    let mut s = scene(4, 1.0, (0.01, 0.05), 0.05);
    for k in 0..2 {
        let v = s.problem.view(k).unwrap();
        s.problem.set_view(k, &v, false).unwrap();
    }
    s.problem.set_point_fixed(0, true).unwrap();
    let p0 = s.problem.point(0).unwrap();
    let cfg = BundleConfig {
        max_iterations: 20,
        ..BundleConfig::default()
    };
    let r = bundle_adjust(&mut s.problem, &cfg);
    assert!(r.final_cost < r.initial_cost && r.final_cost.is_finite());
    assert_eq!(s.problem.point(0).unwrap(), p0);
    assert_eq!(s.problem.is_point_fixed(0), Some(true));
}

#[test]
fn bounded_iterations_and_empty_problems() {
    let mut empty = BundleProblem::new();
    let r = bundle_adjust(&mut empty, &BundleConfig::default());
    assert_eq!((r.iterations, r.observations, r.final_cost), (0, 0, 0.0));
    let mut s = scene(5, 1.0, (0.05, 0.2), 0.2);
    let cfg = BundleConfig {
        max_iterations: 3,
        ..BundleConfig::default()
    };
    let r = bundle_adjust(&mut s.problem, &cfg);
    assert!(r.iterations <= 3 && r.accepted_steps <= r.iterations);
    let zero = BundleConfig {
        max_iterations: 0,
        ..cfg
    };
    let before = s.problem.clone();
    let r = bundle_adjust(&mut s.problem, &zero);
    assert_eq!(r.iterations, 0);
    assert_eq!(s.problem, before);
    // Garbage configuration values fall back to safe ones.
    let bad = BundleConfig {
        robust_scale: f64::NAN,
        initial_lambda: -1.0,
        min_depth_m: f64::NAN,
        function_tolerance: f64::INFINITY,
        max_iterations: 5,
    };
    let r = bundle_adjust(&mut s.problem, &bad);
    assert!(r.final_cost <= r.initial_cost);
}

#[test]
fn points_behind_a_camera_are_left_out() {
    let mut s = scene(6, 0.0, (0.0, 0.0), 0.0);
    // Move a point behind view 4's camera: its observations in the views that now see
    // it behind them are dropped, everything else still optimises.
    let c4 = s.truth_views[4].inverse().translation.vector;
    s.problem.set_point(7, &Point3::from(c4 * 1.5)).unwrap();
    let r = bundle_adjust(&mut s.problem, &BundleConfig::default());
    assert!(r.observations < 140 && r.observations > 120, "{r:?}");
    assert!(r.final_cost <= r.initial_cost && r.final_cost.is_finite());
}

#[test]
fn edits_are_validated() {
    let mut p = BundleProblem::new();
    let pose = Pose::identity();
    assert_eq!(
        p.set_view(MAX_BA_VIEWS, &pose, false),
        Err(BundleError::ViewIndexOutOfRange)
    );
    let mut bad = pose;
    bad.rotation =
        UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(f64::NAN, 0.0, 0.0, 0.0));
    assert_eq!(p.set_view(0, &bad, false), Err(BundleError::NonFinite));
    assert_eq!(
        p.set_point(MAX_BA_POINTS, &Point3::origin()),
        Err(BundleError::PointIndexOutOfRange)
    );
    assert_eq!(
        p.set_point(0, &Point3::new(f64::INFINITY, 0.0, 0.0)),
        Err(BundleError::NonFinite)
    );
    let x = Vector2::zeros();
    assert_eq!(
        p.set_observation(0, 0, &x, 1.0),
        Err(BundleError::ViewNotSet)
    );
    p.set_view(0, &pose, true).unwrap();
    assert_eq!(
        p.set_observation(0, 0, &x, 1.0),
        Err(BundleError::PointNotSet)
    );
    p.set_point(0, &Point3::new(0.0, 0.0, 2.0)).unwrap();
    assert_eq!(
        p.set_observation(0, 0, &x, -1.0),
        Err(BundleError::InvalidWeight)
    );
    assert_eq!(
        p.set_observation(0, 0, &x, 1e7),
        Err(BundleError::InvalidWeight)
    );
    assert_eq!(
        p.set_observation(0, 0, &x, f64::NAN),
        Err(BundleError::NonFinite)
    );
    assert_eq!(
        p.set_observation(0, 99, &x, 1.0),
        Err(BundleError::PointIndexOutOfRange)
    );
    p.set_observation(0, 0, &x, 1.0).unwrap();
    assert_eq!(p.observation_count(), 1);
    assert_eq!(p.is_view_fixed(0), Some(true));
    p.remove_point(0);
    assert_eq!(p.observation_count(), 0);
    assert_eq!(p.point(0), None);
    p.remove_view(0);
    assert_eq!(p.view(0), None);
    assert_eq!(p.set_point_fixed(3, true), Err(BundleError::PointNotSet));
    p.remove_view(1000);
    p.remove_point(1000);
    p.remove_observation(1000, 1000);
    let _ = exp_so3(&Vector3::zeros());
}

/// Extreme finite problems (points and views at 1e150 or 1e-150 m, observations at
/// 1e150, 1e-150 or zero, mixed magnitudes) and an iteration request far above the limit:
/// every call returns within `MAX_BA_ITERATIONS_LIMIT` steps, the cost never increases and
/// is never NaN, and the problem stays finite.
#[test]
fn extreme_finite_problems_return_within_the_limit() {
    let cfg = BundleConfig {
        max_iterations: u32::MAX,
        function_tolerance: 0.0,
        ..BundleConfig::default()
    };
    let scales = [1.0, 1e150, 1e-150];
    let observation_scales = [1.0, 1e150, 1e-150, 0.0];
    let mut runs = 0;
    for &world_scale in &scales {
        for &obs_scale in &observation_scales {
            for mixed in [false, true] {
                let mut s = scene(7, 1.0, (0.05, 0.2), 0.2);
                for k in 0..14 {
                    let p = s.problem.point(k).unwrap();
                    let q = if mixed {
                        Point3::new(p.x * world_scale, p.y / world_scale.max(1.0), p.z)
                    } else {
                        p * world_scale
                    };
                    s.problem.set_point(k, &q).unwrap();
                }
                for v in 0..MAX_BA_VIEWS {
                    let mut pose = s.problem.view(v).unwrap();
                    pose.translation.vector *= world_scale;
                    let fixed = s.problem.is_view_fixed(v).unwrap();
                    s.problem.set_view(v, &pose, fixed).unwrap();
                    for k in 0..14 {
                        let x = project(&s.truth_views[v], &s.truth_points[k]);
                        let x = if mixed && k % 2 == 1 {
                            x
                        } else {
                            x * obs_scale
                        };
                        s.problem.set_observation(v, k, &x, 1.0).unwrap();
                    }
                }
                let r = bundle_adjust(&mut s.problem, &cfg);
                runs += 1;
                assert!(r.iterations <= MAX_BA_ITERATIONS_LIMIT, "{r:?}");
                assert!(r.accepted_steps <= r.iterations);
                assert!(!r.final_cost.is_nan() && !r.initial_cost.is_nan(), "{r:?}");
                assert!(r.final_cost <= r.initial_cost, "{r:?}");
                for v in 0..MAX_BA_VIEWS {
                    assert!(pose_is_finite(&s.problem.view(v).unwrap()));
                }
                for k in 0..14 {
                    assert!(point_is_finite(&s.problem.point(k).unwrap()));
                }
            }
        }
    }
    // An all-zero problem: every point at a camera centre, nothing in front.
    let mut zero = BundleProblem::new();
    for v in 0..3 {
        zero.set_view(v, &Pose::identity(), v == 0).unwrap();
    }
    for k in 0..4 {
        zero.set_point(k, &Point3::origin()).unwrap();
        for v in 0..3 {
            zero.set_observation(v, k, &Vector2::zeros(), 1.0).unwrap();
        }
    }
    let r = bundle_adjust(&mut zero, &cfg);
    assert!(r.iterations <= MAX_BA_ITERATIONS_LIMIT && !r.final_cost.is_nan());
    assert_eq!(runs, 24);
}
