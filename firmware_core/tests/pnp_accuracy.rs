//! Statistical accuracy of the PnP solvers through the public API: error medians over many
//! noisy views of the 14-keypoint mean car against OpenCV's SQPNP, rejection of gross
//! outliers, agreement of the global solve with the maximum-likelihood minimum, the cost
//! of convergence, and refinement from perturbed priors.

use firmware_core::camera::CameraIntrinsics;
use firmware_core::geometry::{perturb_left, rotation_angle, Pose};
use firmware_core::nalgebra::{
    Matrix3, Point2, Point3, Rotation3, Translation3, UnitQuaternion, Vector2, Vector3,
};
use firmware_core::pnp::{refine_pnp, solve_pnp, PnpConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, UnitSphere};

/// Mean car shape (x left, -y front, z up), arbitrary units; times 0.4 gives metres.
const CAR: [[f64; 3]; 14] = [
    [2.5447, -3.7577, -1.5125],
    [-3.0188, -3.8300, -1.5128],
    [2.2950, 3.4357, -1.2746],
    [-2.8187, 3.3599, -1.2430],
    [1.8002, -5.7926, -0.2371],
    [-2.2685, -5.8769, -0.2381],
    [1.5809, 5.3567, 0.2227],
    [-2.1554, 5.3089, 0.2352],
    [2.6917, -1.6341, 0.8413],
    [-3.1261, -1.7055, 0.8464],
    [1.6331, -0.9118, 1.9708],
    [-2.0508, -0.9471, 1.9701],
    [1.4829, 2.6154, 2.0137],
    [-1.9433, 2.6160, 2.0160],
];

fn car_metres() -> Vec<Point3<f64>> {
    CAR.iter()
        .map(|p| Point3::new(p[0], p[1], p[2]) * 0.4)
        .collect()
}

/// A camera `distance` from `target`, looking at it (up to a small offset), random roll.
fn look_at_pose(rng: &mut ChaCha8Rng, target: &Point3<f64>, distance: f64) -> Pose {
    let dir: [f64; 3] = UnitSphere.sample(rng);
    let centre = target + Vector3::from(dir) * distance;
    let aim = target + Vector3::new(rng.random(), rng.random(), rng.random()) * 0.2;
    let z = (aim - centre).normalize();
    let helper: [f64; 3] = UnitSphere.sample(rng);
    let x = z.cross(&Vector3::from(helper)).normalize();
    let y = z.cross(&x);
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_rows(&[
        x.transpose(),
        y.transpose(),
        z.transpose(),
    ]));
    let rotation = UnitQuaternion::from_rotation_matrix(&rot);
    Pose::from_parts(Translation3::from(-(rotation * centre.coords)), rotation)
}

fn centroid(points: &[Point3<f64>]) -> Point3<f64> {
    let sum: Vector3<f64> = points.iter().map(|p| p.coords).sum();
    Point3::from(sum / points.len() as f64)
}

fn normalised(pose: &Pose, points: &[Point3<f64>]) -> Vec<Vector2<f64>> {
    points
        .iter()
        .map(|p| {
            let c = pose * p;
            Vector2::new(c.x / c.z, c.y / c.z)
        })
        .collect()
}

/// Pixels of all points, or `None` unless every point is in front and inside the image.
fn pixels(cam: &CameraIntrinsics, pose: &Pose, points: &[Point3<f64>]) -> Option<Vec<Point2<f64>>> {
    points
        .iter()
        .map(|p| {
            cam.project(&(pose * p).coords)
                .filter(|px| cam.contains(px))
        })
        .collect()
}

fn pose_errors(est: &Pose, truth: &Pose) -> (f64, f64) {
    let rot = rotation_angle(&(est.rotation * truth.rotation.inverse()));
    let trans = (est.translation.vector - truth.translation.vector).norm();
    (rot, trans)
}

fn assert_exact(est: &Pose, truth: &Pose, what: &str) {
    let (rot, trans) = pose_errors(est, truth);
    let rel = trans / truth.translation.vector.norm();
    assert!(
        rot < 1e-9 && rel < 1e-9,
        "{what}: rot {rot:e} rad, trans {rel:e} relative"
    );
}

fn ones(n: usize) -> Vec<f64> {
    vec![1.0; n]
}

fn random_points(rng: &mut ChaCha8Rng, n: usize, extent: [f64; 3]) -> Vec<Point3<f64>> {
    (0..n)
        .map(|_| {
            Point3::new(
                rng.random_range(-extent[0]..=extent[0]),
                rng.random_range(-extent[1]..=extent[1]),
                rng.random_range(-extent[2]..=extent[2]),
            )
        })
        .collect()
}

/// Random points on a random plane through `origin`, with out-of-plane scatter `relief`.
fn planar_points(rng: &mut ChaCha8Rng, n: usize, relief: f64) -> Vec<Point3<f64>> {
    let normal: [f64; 3] = UnitSphere.sample(rng);
    let normal = Vector3::from(normal);
    let a = normal.cross(&Vector3::new(0.3, -0.5, 0.8)).normalize();
    let b = normal.cross(&a);
    let origin = Vector3::new(rng.random(), rng.random(), rng.random());
    (0..n)
        .map(|_| {
            Point3::from(
                origin
                    + a * rng.random_range(-2.0..2.0)
                    + b * rng.random_range(-2.0..2.0)
                    + normal * rng.random_range(-relief..=relief),
            )
        })
        .collect()
}
/// One noisy view: ground truth, normalised observations, indices of the gross outliers.
struct Case {
    truth: Pose,
    image: Vec<Vector2<f64>>,
    outliers: Vec<usize>,
}

/// A pose `distance` metres from the points' centroid with every point in the Bebop 2
/// image, pixel noise `sigma_px`, and `outliers` observations replaced by random pixels at
/// least 50 px from the truth.
fn noisy_case(
    rng: &mut ChaCha8Rng,
    points: &[Point3<f64>],
    distance: core::ops::Range<f64>,
    sigma_px: f64,
    outliers: usize,
) -> Case {
    let cam = CameraIntrinsics::bebop2();
    let target = centroid(points);
    let noise = Normal::new(0.0, sigma_px.max(1e-300)).unwrap();
    loop {
        let d = rng.random_range(distance.clone());
        let truth = look_at_pose(rng, &target, d);
        let Some(px) = pixels(&cam, &truth, points) else {
            continue;
        };
        let mut observed: Vec<Point2<f64>> = px
            .iter()
            .map(|p| {
                if sigma_px > 0.0 {
                    Point2::new(p.x + noise.sample(rng), p.y + noise.sample(rng))
                } else {
                    *p
                }
            })
            .collect();
        let mut chosen = Vec::new();
        while chosen.len() < outliers {
            let i = rng.random_range(0..points.len());
            if !chosen.contains(&i) {
                chosen.push(i);
            }
        }
        for &i in &chosen {
            loop {
                let q = Point2::new(
                    rng.random_range(0.0..cam.width_px as f64),
                    rng.random_range(0.0..cam.height_px as f64),
                );
                if (q - px[i]).norm() > 50.0 {
                    observed[i] = q;
                    break;
                }
            }
        }
        let image = observed.iter().map(|p| cam.undistort(p).unwrap()).collect();
        return Case {
            truth,
            image,
            outliers: chosen,
        };
    }
}

fn config_for_noise(sigma_px: f64) -> PnpConfig {
    let fx = CameraIntrinsics::bebop2().fx;
    PnpConfig {
        outlier_threshold: (8.0f64).max(4.0 * sigma_px) / fx,
        robust_scale: (3.0f64).max(1.5 * sigma_px) / fx,
        ..PnpConfig::default()
    }
}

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
