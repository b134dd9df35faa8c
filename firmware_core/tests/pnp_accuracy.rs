//! Statistical accuracy of the PnP solvers through the public API: error medians over many
//! noisy views of the 14-keypoint mean car against OpenCV's SQPNP, rejection of gross
//! outliers, agreement of the global solve with the maximum-likelihood minimum, the cost
//! of convergence, and refinement from perturbed priors.

use firmware_core::geometry::perturb_left;
use firmware_core::nalgebra::Vector3;
use firmware_core::pnp::{refine_pnp, solve_pnp, PnpConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, UnitSphere};

#[path = "common/pnp_scenes.rs"]
mod pnp_scenes;
use pnp_scenes::*;

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

/// Median rotation (deg) and translation (cm) errors of `solve_pnp` over `trials` views.
fn accuracy(sigma_px: f64, outliers: usize, trials: usize, seed: u64) -> (f64, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let car = car_metres();
    let config = config_for_noise(sigma_px);
    let mut rot = Vec::new();
    let mut trans = Vec::new();
    for trial in 0..trials {
        let case = noisy_case(&mut rng, &car, 4.0..8.0, sigma_px, outliers);
        let sol = solve_pnp(&car, &case.image, &ones(car.len()), &config)
            .unwrap_or_else(|e| panic!("sigma {sigma_px} trial {trial}: {e}"));
        for &i in &case.outliers {
            assert_eq!(
                sol.inlier_mask & (1 << i),
                0,
                "sigma {sigma_px} trial {trial}: outlier {i} kept"
            );
        }
        let (r, t) = pose_errors(&sol.camera_from_world, &case.truth);
        rot.push(r.to_degrees());
        trans.push(t * 100.0);
    }
    (median(&mut rot), median(&mut trans))
}

/// OpenCV SOLVEPNP_SQPNP on the 14 keypoints, camera 4-8 m away, all visible: median
/// rotation error (deg) and translation error (cm) per pixel noise sigma.
const OPENCV_SQPNP_REFERENCE: [(f64, f64, f64); 3] =
    [(0.5, 0.19, 0.66), (1.0, 0.38, 1.35), (5.0, 1.97, 6.9)];

#[test]
fn noisy_car_is_at_least_as_accurate_as_the_reference() {
    for (k, &(sigma, ref_rot, ref_trans)) in OPENCV_SQPNP_REFERENCE.iter().enumerate() {
        let (rot, trans) = accuracy(sigma, 0, 400, 10 + k as u64);
        println!(
            "sigma {sigma} px: median rot {rot:.3} deg (ref {ref_rot}), trans {trans:.2} cm (ref {ref_trans})"
        );
        assert!(rot < 1.3 * ref_rot, "sigma {sigma}: rot {rot} deg");
        assert!(trans < 1.3 * ref_trans, "sigma {sigma}: trans {trans} cm");
    }
}
/// The global solve must land on the same minimum as LM started at the ground truth (the
/// maximum-likelihood estimate next to it), for the car, its near-planar side and
/// random planar and non-planar sets.
#[test]
fn global_solve_finds_the_minimum_next_to_the_truth() {
    let mut rng = ChaCha8Rng::seed_from_u64(90);
    let car = car_metres();
    let side: Vec<_> = car.iter().step_by(2).copied().collect();
    let wheels: Vec<_> = car[..4].to_vec();
    let config = config_for_noise(1.0);
    let mut sets = vec![("car", car), ("side", side), ("wheels", wheels)];
    for k in 0..10 {
        sets.push(("planar", planar_points(&mut rng, 6 + k, 0.0)));
        sets.push(("random", random_points(&mut rng, 6 + k, [1.5, 1.0, 0.8])));
    }
    let mut agree = 0;
    let mut total = 0;
    for (name, points) in &sets {
        for trial in 0..20 {
            let case = noisy_case(&mut rng, points, 4.0..10.0, 1.0, 0);
            let w = ones(points.len());
            let Ok(ml) = refine_pnp(&case.truth, points, &case.image, &w, &config) else {
                continue;
            };
            let global = solve_pnp(points, &case.image, &w, &config)
                .unwrap_or_else(|e| panic!("{name} trial {trial}: {e}"));
            total += 1;
            let (rot, trans) = pose_errors(&global.camera_from_world, &ml.camera_from_world);
            if rot < 1e-7 && trans < 1e-7 {
                agree += 1;
            } else {
                // Another minimum is acceptable only if it fits at least as well.
                assert!(
                    global.inlier_count > ml.inlier_count
                        || global.rms_residual <= ml.rms_residual * (1.0 + 1e-9),
                    "{name} trial {trial}: worse minimum, rms {} vs {}",
                    global.rms_residual,
                    ml.rms_residual
                );
            }
        }
    }
    // Four coplanar wheel centres have two near-equal minima now and then.
    println!("{agree} of {total} agree");
    assert!(agree * 100 >= total * 97, "{agree} of {total} agree");
}
/// With noise at the robust scale (2 px against the default 3 px Huber scale) the
/// refinement converges in a few steps: the normal equations carry the loss's
/// curvature, and a start that fits the outlier gate skips the adaptive pass.
#[test]
fn noise_near_the_robust_scale_converges_quickly() {
    let mut rng = ChaCha8Rng::seed_from_u64(96);
    let car = car_metres();
    let config = PnpConfig::default();
    let mut iterations = 0;
    let trials = 200;
    for _ in 0..trials {
        let case = noisy_case(&mut rng, &car, 4.0..8.0, 2.0, 0);
        let sol = solve_pnp(&car, &case.image, &ones(car.len()), &config).unwrap();
        iterations += sol.iterations;
    }
    let mean = f64::from(iterations) / f64::from(trials);
    assert!(mean < 6.0, "{mean} LM iterations per solve");
}
#[test]
fn gross_outliers_are_rejected() {
    for (k, &(sigma, ref_rot, ref_trans)) in OPENCV_SQPNP_REFERENCE.iter().enumerate() {
        for outliers in 1..=3 {
            let (rot, trans) = accuracy(sigma, outliers, 150, 20 + 10 * k as u64 + outliers as u64);
            println!(
                "sigma {sigma} px, {outliers} outliers: median rot {rot:.3} deg, trans {trans:.2} cm"
            );
            // Fewer good points than the reference had, hence the extra margin.
            assert!(
                rot < 1.6 * ref_rot,
                "sigma {sigma}, {outliers} outliers: rot {rot}"
            );
            assert!(
                trans < 1.6 * ref_trans,
                "sigma {sigma}, {outliers} outliers: trans {trans}"
            );
        }
    }
}

#[test]
fn outliers_in_a_near_planar_side_view_are_rejected() {
    let mut rng = ChaCha8Rng::seed_from_u64(30);
    let left: Vec<_> = car_metres().into_iter().step_by(2).collect();
    let config = config_for_noise(1.0);
    for trial in 0..100 {
        let case = noisy_case(&mut rng, &left, 4.0..8.0, 1.0, 1);
        let sol = solve_pnp(&left, &case.image, &ones(left.len()), &config).unwrap();
        let (rot, _) = pose_errors(&sol.camera_from_world, &case.truth);
        assert_eq!(sol.inlier_count, 6, "trial {trial}");
        assert!(
            rot.to_degrees() < 5.0,
            "trial {trial}: {} deg",
            rot.to_degrees()
        );
    }
}

#[test]
fn weights_scale_the_influence_of_a_point() {
    let mut rng = ChaCha8Rng::seed_from_u64(40);
    let car = car_metres();
    let config = PnpConfig::default();
    let mut better = 0;
    for _ in 0..50 {
        let mut case = noisy_case(&mut rng, &car, 4.0..8.0, 0.0, 0);
        // A 5 px error on one point: below the outlier threshold, so it pulls the fit.
        case.image[3].x += 5.0 / 537.0;
        let mut weights = ones(car.len());
        let full = solve_pnp(&car, &case.image, &weights, &config).unwrap();
        weights[3] = 0.05;
        let low = solve_pnp(&car, &case.image, &weights, &config).unwrap();
        let (r_full, _) = pose_errors(&full.camera_from_world, &case.truth);
        let (r_low, _) = pose_errors(&low.camera_from_world, &case.truth);
        if r_low < r_full {
            better += 1;
        }
    }
    assert!(better >= 48, "down-weighting helped in only {better} of 50");
    // Random weights do not bias noise-free data.
    let case = noisy_case(&mut rng, &car, 4.0..8.0, 0.0, 0);
    let weights: Vec<f64> = (0..car.len())
        .map(|_| rng.random_range(0.05..1.0))
        .collect();
    let sol = solve_pnp(&car, &case.image, &weights, &config).unwrap();
    let exact = normalised(&case.truth, &car);
    let sol_exact = solve_pnp(&car, &exact, &weights, &config).unwrap();
    assert_exact(&sol_exact.camera_from_world, &case.truth, "weighted");
    assert!(sol.rms_residual < 1e-6);
}

#[test]
fn refine_converges_from_a_perturbed_prior() {
    let mut rng = ChaCha8Rng::seed_from_u64(50);
    let car = car_metres();
    for (sigma, outliers) in [(0.0, 0), (1.0, 0), (1.0, 2), (5.0, 0)] {
        let config = config_for_noise(sigma);
        for trial in 0..100 {
            let case = noisy_case(&mut rng, &car, 3.0..15.0, sigma, outliers);
            let axis: [f64; 3] = UnitSphere.sample(&mut rng);
            let shift: [f64; 3] = UnitSphere.sample(&mut rng);
            let prior = perturb_left(
                &case.truth,
                &(Vector3::from(axis) * 10f64.to_radians()),
                &(Vector3::from(shift) * 0.5),
            );
            let what = format!("sigma {sigma}, {outliers} outliers, trial {trial}");
            let refined = refine_pnp(&prior, &car, &case.image, &ones(car.len()), &config)
                .unwrap_or_else(|e| panic!("{what}: {e}"));
            if sigma == 0.0 {
                assert_exact(&refined.camera_from_world, &case.truth, &what);
                continue;
            }
            // Same minimum as the global solve.
            let global = solve_pnp(&car, &case.image, &ones(car.len()), &config).unwrap();
            let (rot, trans) = pose_errors(&refined.camera_from_world, &global.camera_from_world);
            assert!(
                rot < 1e-7 && trans < 1e-7,
                "{what}: {rot:e} rad, {trans:e} m from solve_pnp ({} and {} iterations)",
                refined.iterations,
                global.iterations
            );
            assert_eq!(refined.inlier_mask, global.inlier_mask, "{what}");
        }
    }
}
