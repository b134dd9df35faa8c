//! Unit tests of the PnP entry points: exactness without noise, invariances, typed errors.
//! The helpers are shared with the tests of the submodules and with [`super::proptests`].

extern crate std;
use super::*;
use crate::geometry::perturb_left;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::{format, vec, vec::Vec};

#[path = "../../tests/common/pnp_scenes.rs"]
mod scenes;
pub(super) use scenes::*;

pub(super) fn check_noise_free(points: &[Point3<f64>], trials: usize, seed: u64, what: &str) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let target = centroid(points);
    let config = PnpConfig::default();
    let mut checked = 0;
    for trial in 0..trials {
        let distance = rng.random_range(3.0..15.0);
        let truth = look_at_pose(&mut rng, &target, distance);
        if points.iter().any(|p| (truth * p).z < 0.5) {
            continue;
        }
        let image = normalised(&truth, points);
        let sol = solve_pnp(points, &image, &ones(points.len()), &config)
            .unwrap_or_else(|e| panic!("{what} trial {trial}: {e}"));
        assert_exact(
            &sol.camera_from_world,
            &truth,
            &format!("{what} trial {trial}"),
        );
        assert_eq!(sol.inlier_count as usize, points.len());
        assert!(
            sol.rms_residual < 1e-12,
            "{what} trial {trial}: rms {:e} iters {}",
            sol.rms_residual,
            sol.iterations
        );
        // The global solver alone (before refinement) already lands on the pose.
        let problem = Problem::new(points, &image, &ones(points.len())).unwrap();
        let sq = sqpnp(&problem, problem.active).unwrap().to_pose(&problem);
        let (rot, trans) = pose_errors(&sq, &truth);
        assert!(
            rot < 1e-6 && trans < 1e-6 * truth.translation.vector.norm(),
            "{what} trial {trial}: SQPnP alone off by {rot:e} rad, {trans:e}"
        );
        checked += 1;
    }
    assert!(
        checked * 2 > trials,
        "{what}: only {checked} of {trials} poses usable"
    );
}

#[test]
fn noise_free_car_is_exact() {
    check_noise_free(&car_metres(), 300, 1, "car");
}

#[test]
fn units_do_not_matter() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let car = car_metres();
    let config = PnpConfig::default();
    for trial in 0..20 {
        let case = noisy_case(&mut rng, &car, 3.0..15.0, 1.0, 1);
        let w = ones(car.len());
        let metres = solve_pnp(&car, &case.image, &w, &config).unwrap();
        for scale in [1e-3, 1e3, 1e6] {
            let scaled: Vec<_> = car.iter().map(|p| p * scale).collect();
            let sol = solve_pnp(&scaled, &case.image, &w, &config).unwrap();
            let (rot, _) = pose_errors(&sol.camera_from_world, &metres.camera_from_world);
            let t = metres.camera_from_world.translation.vector * scale;
            let rel = (sol.camera_from_world.translation.vector - t).norm() / t.norm();
            // Both runs stop within the LM tolerance of the same minimum.
            assert!(
                rot < 1e-8 && rel < 1e-8,
                "trial {trial}, scale {scale}: {rot:e} rad, {rel:e} relative"
            );
            assert_eq!(sol.inlier_mask, metres.inlier_mask);
        }
    }
}

#[test]
fn noise_free_random_sets_are_exact() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for n in [4, 5, 6, 8, 12, 20, 32] {
        for k in 0..30 {
            let points = random_points(&mut rng, n, [1.5, 1.0, 0.8]);
            check_noise_free(
                &points,
                3,
                100 * n as u64 + k,
                &format!("random n={n} set {k}"),
            );
        }
    }
}

#[test]
fn noise_free_planar_and_near_planar_sets_are_exact() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for n in [4, 5, 7, 14] {
        for relief in [0.0, 1e-4, 0.02] {
            for k in 0..20 {
                let points = planar_points(&mut rng, n, relief);
                check_noise_free(
                    &points,
                    3,
                    1000 * n as u64 + k,
                    &format!("planar n={n} relief={relief} set {k}"),
                );
            }
        }
    }
    // The 4 wheel centres and the 7 keypoints of one side of the car.
    let car = car_metres();
    check_noise_free(car.get(..4).unwrap(), 100, 4, "wheels");
    let left: Vec<_> = car.iter().step_by(2).copied().collect();
    check_noise_free(&left, 100, 5, "left side");
}

#[test]
fn options_change_the_work_not_the_answer() {
    let mut rng = ChaCha8Rng::seed_from_u64(100);
    let car = car_metres();
    let w = ones(car.len());
    for trial in 0..50 {
        let case = noisy_case(&mut rng, &car, 4.0..8.0, 1.0, 2);
        let base = config_for_noise(1.0);
        let a = solve_pnp(&car, &case.image, &w, &base).unwrap();
        // Deterministic: the same call gives the same bits.
        assert_eq!(a, solve_pnp(&car, &case.image, &w, &base).unwrap());
        // Scaling all weights changes nothing.
        let half: Vec<f64> = w.iter().map(|v| v * 0.5).collect();
        let b = solve_pnp(&car, &case.image, &half, &base).unwrap();
        let (rot, trans) = pose_errors(&a.camera_from_world, &b.camera_from_world);
        assert!(rot < 1e-9 && trans < 1e-9, "trial {trial}: weights scaled");
        assert_eq!(a.inlier_mask, b.inlier_mask);
        // The Cauchy loss rejects the same outliers and lands close by.
        let cauchy = PnpConfig {
            robust_loss: RobustLoss::Cauchy,
            ..base
        };
        let c = solve_pnp(&car, &case.image, &w, &cauchy).unwrap();
        assert_eq!(a.inlier_mask, c.inlier_mask, "trial {trial}: Cauchy");
        let (rot, _) = pose_errors(&c.camera_from_world, &case.truth);
        assert!(rot.to_degrees() < 2.0, "trial {trial}: Cauchy off by {rot}");
    }
    // Without refinement the SQPnP pose comes back as it is (exact without noise).
    let case = noisy_case(&mut rng, &car, 4.0..8.0, 0.0, 0);
    let raw = PnpConfig {
        max_refine_iterations: 0,
        ..PnpConfig::default()
    };
    let sol = solve_pnp(&car, &case.image, &w, &raw).unwrap();
    assert_eq!(sol.iterations, 0);
    let (rot, trans) = pose_errors(&sol.camera_from_world, &case.truth);
    assert!(rot < 1e-6 && trans < 1e-6);
}
#[test]
fn refine_from_the_exact_pose_is_cheap() {
    let mut rng = ChaCha8Rng::seed_from_u64(60);
    let car = car_metres();
    let case = noisy_case(&mut rng, &car, 4.0..8.0, 1.0, 0);
    let config = config_for_noise(1.0);
    let global = solve_pnp(&car, &case.image, &ones(car.len()), &config).unwrap();
    let again = refine_pnp(
        &global.camera_from_world,
        &car,
        &case.image,
        &ones(car.len()),
        &config,
    )
    .unwrap();
    assert!(again.iterations <= 3, "{} iterations", again.iterations);
    let (rot, trans) = pose_errors(&again.camera_from_world, &global.camera_from_world);
    assert!(rot < 1e-9 && trans < 1e-9);
}

#[test]
fn bad_inputs_give_typed_errors() {
    let car = car_metres();
    let mut rng = ChaCha8Rng::seed_from_u64(70);
    let case = noisy_case(&mut rng, &car, 4.0..8.0, 0.0, 0);
    let w = ones(car.len());
    let cfg = PnpConfig::default();
    let solve = |world: &[Point3<f64>], image: &[Vector2<f64>], weights: &[f64]| {
        solve_pnp(world, image, weights, &cfg)
    };
    assert_eq!(
        solve(&car[..3], &case.image[..3], &w[..3]),
        Err(PnpError::TooFewPoints {
            found: 3,
            needed: 4
        })
    );
    let mut few = w.clone();
    few.iter_mut().skip(3).for_each(|v| *v = 0.0);
    assert_eq!(
        solve(&car, &case.image, &few),
        Err(PnpError::TooFewPoints {
            found: 3,
            needed: 4
        })
    );
    let strict = PnpConfig {
        min_inliers: 6,
        ..cfg
    };
    assert_eq!(
        solve_pnp(&car[..3], &case.image[..3], &w[..3], &strict),
        Err(PnpError::TooFewPoints {
            found: 3,
            needed: 6
        })
    );
    assert_eq!(
        solve_pnp(&car[..5], &case.image[..5], &w[..5], &strict),
        Err(PnpError::TooFewPoints {
            found: 5,
            needed: 6
        })
    );
    let many: Vec<_> = car.iter().cycle().take(33).copied().collect();
    let many_img: Vec<_> = case.image.iter().cycle().take(33).copied().collect();
    assert_eq!(
        solve(&many, &many_img, &ones(33)),
        Err(PnpError::TooManyPoints { found: 33 })
    );
    assert_eq!(
        solve(&car, &case.image[..13], &w),
        Err(PnpError::LengthMismatch)
    );
    assert_eq!(
        solve(&car, &case.image, &w[..13]),
        Err(PnpError::LengthMismatch)
    );

    let mut bad = car.clone();
    bad[2].y = f64::NAN;
    assert_eq!(
        solve(&bad, &case.image, &w),
        Err(PnpError::NonFinite { index: 2 })
    );
    let mut bad_img = case.image.clone();
    bad_img[5].x = f64::INFINITY;
    assert_eq!(
        solve(&car, &bad_img, &w),
        Err(PnpError::NonFinite { index: 5 })
    );
    let mut bad_w = w.clone();
    bad_w[7] = f64::NAN;
    assert_eq!(
        solve(&car, &case.image, &bad_w),
        Err(PnpError::NonFinite { index: 7 })
    );
    bad_w[7] = 1.5;
    assert_eq!(
        solve(&car, &case.image, &bad_w),
        Err(PnpError::InvalidWeight { index: 7 })
    );
    bad_w[7] = -0.1;
    assert_eq!(
        solve(&car, &case.image, &bad_w),
        Err(PnpError::InvalidWeight { index: 7 })
    );

    // A point with weight 0 is ignored, whatever its coordinates.
    let mut ignored_w = w.clone();
    ignored_w[2] = 0.0;
    ignored_w[5] = 0.0;
    let sol = solve(&bad, &bad_img, &ignored_w).unwrap();
    assert_exact(&sol.camera_from_world, &case.truth, "zero weights");
    assert_eq!(sol.inlier_count, 12);
    assert_eq!(sol.inlier_mask & (1 << 2 | 1 << 5), 0);

    // Collinear and coincident world points.
    let line: Vec<_> = (0..6)
        .map(|i| Point3::new(i as f64, 2.0 * i as f64, -(i as f64)))
        .collect();
    let line_img: Vec<_> = (0..6)
        .map(|i| Vector2::new(0.01 * i as f64, 0.02))
        .collect();
    assert_eq!(solve(&line, &line_img, &ones(6)), Err(PnpError::Degenerate));
    let same = vec![Point3::new(1.0, 2.0, 3.0); 6];
    assert_eq!(solve(&same, &line_img, &ones(6)), Err(PnpError::Degenerate));
    // Overflowing coordinates.
    let huge: Vec<_> = car.iter().map(|p| p * 1e300).collect();
    assert!(solve(&huge, &case.image, &w).is_err());
    // All rays identical: only a camera so far away that the car is a dot explains that.
    let one_ray = vec![Vector2::new(0.1, -0.2); car.len()];
    if let Ok(sol) = solve(&car, &one_ray, &w) {
        check_solution(&sol, &car, &one_ray, &w, &cfg);
        assert!(sol.camera_from_world.translation.vector.norm() > 100.0);
    }
    // Observations unrelated to the model.
    let strict = PnpConfig {
        min_inliers: 8,
        ..cfg
    };
    let random: Vec<_> = (0..car.len())
        .map(|_| Vector2::new(rng.random_range(-0.7..0.7), rng.random_range(-0.45..0.45)))
        .collect();
    assert_eq!(
        solve_pnp(&car, &random, &w, &strict),
        Err(PnpError::NoConsensus)
    );

    for bad_cfg in [
        PnpConfig {
            outlier_threshold: 0.0,
            ..cfg
        },
        PnpConfig {
            outlier_threshold: f64::NAN,
            ..cfg
        },
        PnpConfig {
            robust_scale: -1.0,
            ..cfg
        },
        PnpConfig {
            robust_scale: f64::INFINITY,
            ..cfg
        },
        PnpConfig {
            ransac_confidence: 1.0,
            ..cfg
        },
        PnpConfig {
            max_refine_iterations: MAX_REFINE_ITERATIONS_LIMIT + 1,
            ..cfg
        },
        PnpConfig {
            max_hypotheses: MAX_HYPOTHESES_LIMIT + 1,
            ..cfg
        },
    ] {
        assert_eq!(
            solve_pnp(&car, &case.image, &w, &bad_cfg),
            Err(PnpError::InvalidConfig)
        );
        assert_eq!(
            refine_pnp(&case.truth, &car, &case.image, &w, &bad_cfg),
            Err(PnpError::InvalidConfig)
        );
    }

    // Priors that cannot be refined.
    let mut nan_prior = case.truth;
    nan_prior.translation.vector.x = f64::NAN;
    assert_eq!(
        refine_pnp(&nan_prior, &car, &case.image, &w, &cfg),
        Err(PnpError::NonFinitePrior)
    );
    let flipped = Pose::from_parts(
        Translation3::from(-case.truth.translation.vector),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), core::f64::consts::PI)
            * case.truth.rotation,
    );
    let behind = perturb_left(
        &case.truth,
        &Vector3::zeros(),
        &Vector3::new(0.0, 0.0, -30.0),
    );
    for prior in [flipped, behind] {
        assert_eq!(
            refine_pnp(&prior, &car, &case.image, &w, &cfg),
            Err(PnpError::BehindCamera)
        );
    }

    for e in [
        PnpError::TooFewPoints {
            found: 1,
            needed: 4,
        },
        PnpError::TooManyPoints { found: 40 },
        PnpError::LengthMismatch,
        PnpError::NonFinite { index: 3 },
        PnpError::InvalidWeight { index: 3 },
        PnpError::NonFinitePrior,
        PnpError::InvalidConfig,
        PnpError::Degenerate,
        PnpError::BehindCamera,
        PnpError::NoConsensus,
    ] {
        assert!(!format!("{e}").is_empty());
    }
}

/// Checks every promise an `Ok` makes, against an independent recomputation.
pub(super) fn check_solution(
    sol: &PnpSolution,
    world: &[Point3<f64>],
    image: &[Vector2<f64>],
    weights: &[f64],
    config: &PnpConfig,
) {
    assert!(pose_is_finite(&sol.camera_from_world));
    assert!(sol.rms_residual.is_finite() && sol.rms_residual >= 0.0);
    assert_eq!(sol.inlier_count, sol.inlier_mask.count_ones());
    assert!(sol.inlier_count >= config.min_inliers.max(4));
    let mut sq = 0.0;
    for i in 0..world.len() {
        if sol.inlier_mask & (1 << i) == 0 {
            continue;
        }
        assert!(weights[i] > 0.0, "zero-weight point {i} marked inlier");
        let c = sol.camera_from_world * world[i];
        assert!(c.z > 0.0, "inlier {i} behind the camera");
        let r = (Vector2::new(c.x / c.z, c.y / c.z) - image[i]).norm();
        assert!(
            r <= config.outlier_threshold * (1.0 + 1e-9),
            "inlier {i}: residual {r}"
        );
        sq += r * r;
    }
    let rms = (sq / sol.inlier_count as f64).sqrt();
    assert!(
        (rms - sol.rms_residual).abs() <= 1e-9 * (1.0 + rms),
        "rms {rms} vs {}, pose {:?}, depths {:?}",
        sol.rms_residual,
        sol.camera_from_world,
        world
            .iter()
            .map(|p| (sol.camera_from_world * p).z)
            .collect::<Vec<_>>()
    );
}

/// Extreme finite inputs through both entry points, with the largest iteration and
/// hypothesis budgets: every call returns, an `Ok` keeps every promise, and the LM
/// iterations stay within the cap (at most 4 passes of `max_refine_iterations`).
#[test]
fn extreme_finite_inputs_return_within_the_caps() {
    let car = car_metres();
    let mut rng = ChaCha8Rng::seed_from_u64(71);
    let case = noisy_case(&mut rng, &car, 4.0..8.0, 1.0, 2);
    let w = ones(car.len());
    let mixed = |p: &Point3<f64>| Point3::new(p.x * 1e150, p.y * 1e-150, p.z);
    let worlds: [Vec<Point3<f64>>; 5] = [
        car.clone(),
        car.iter().map(|p| p * 1e150).collect(),
        car.iter().map(|p| p * 1e-150).collect(),
        car.iter().map(mixed).collect(),
        vec![Point3::origin(); car.len()],
    ];
    let images: [Vec<Vector2<f64>>; 5] = [
        case.image.clone(),
        case.image.iter().map(|x| x * 1e150).collect(),
        case.image.iter().map(|x| x * 1e-150).collect(),
        case.image
            .iter()
            .enumerate()
            .map(|(i, x)| if i % 2 == 0 { x * 1e150 } else { x * 1e-150 })
            .collect(),
        vec![Vector2::zeros(); car.len()],
    ];
    let priors = [
        case.truth,
        Pose::from_parts(Translation3::new(1e150, -1e150, 1e150), case.truth.rotation),
        Pose::from_parts(Translation3::new(1e-150, 0.0, 1e-150), case.truth.rotation),
        Pose::from_parts(
            Translation3::new(0.0, 0.0, 1e150),
            UnitQuaternion::identity(),
        ),
    ];
    let configs = [
        PnpConfig::default(),
        PnpConfig {
            max_refine_iterations: MAX_REFINE_ITERATIONS_LIMIT,
            max_hypotheses: MAX_HYPOTHESES_LIMIT,
            ..PnpConfig::default()
        },
    ];
    let mut solved = 0;
    for config in &configs {
        let cap = 4 * config.max_refine_iterations;
        for world in &worlds {
            for image in &images {
                if let Ok(sol) = solve_pnp(world, image, &w, config) {
                    check_solution(&sol, world, image, &w, config);
                    assert!(sol.iterations <= cap, "{} iterations", sol.iterations);
                    solved += 1;
                }
                for prior in &priors {
                    if let Ok(sol) = refine_pnp(prior, world, image, &w, config) {
                        check_solution(&sol, world, image, &w, config);
                        assert!(sol.iterations <= cap, "{} iterations", sol.iterations);
                    }
                }
            }
        }
    }
    assert!(solved > 0);
}
