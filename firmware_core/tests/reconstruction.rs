//! The reconstruction through the public API: flights of 120 frames round the mean car,
//! noise-free and with 1 px of noise over several seeds, stay within bounds of the ground
//! truth (camera positions and rotations, map points); typed errors before
//! initialisation, on losing the target and on an outlier; garbage never panics.

mod common;

use common::{car, look_at};
use firmware_core::bundle::MAX_BA_VIEWS;
use firmware_core::camera::CameraIntrinsics;
use firmware_core::geometry::{exp_so3, point_is_finite, pose_is_finite, theta_u, Pose};
use firmware_core::nalgebra::{Point3, Translation3, Vector2, Vector3};
use firmware_core::reconstruction::{
    Reconstruction, ReconstructionConfig, ReconstructionError, ViewObservation,
};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use shm_schemas::MAX_KEYPOINTS;

const CAR_CENTRE: Point3<f64> = Point3::new(0.0, 0.0, 0.6);

/// What a camera sees of the car: keypoints whose outward direction (the normal of
/// an ellipsoid around the car) faces the camera, up to grazing views, and that project inside the
/// image, with `noise_px` of Gaussian pixel noise, undistorted to normalised coordinates.
fn observe(world_from_camera: &Pose, noise_px: f64, rng: &mut ChaCha8Rng) -> ViewObservation {
    let cam = CameraIntrinsics::bebop2();
    let noise = Normal::new(0.0, noise_px.max(1e-300)).unwrap();
    let camera_from_world = world_from_camera.inverse();
    let centre = world_from_camera.translation.vector;
    let mut obs = ViewObservation::default();
    for (i, p) in car().iter().enumerate() {
        // Normal of an ellipsoid around the car (half axes 1.2, 2.4, 2 m) at the point.
        let d = p - CAR_CENTRE;
        let outward = Vector3::new(d.x / 1.44, d.y / 5.76, d.z / 4.0);
        // Grazing views still show a keypoint (a wheel seen from slightly behind).
        let to_camera = centre - p.coords;
        if outward.dot(&to_camera) <= -0.45 * outward.norm() * to_camera.norm() {
            continue;
        }
        let Some(px) = cam.project(&(camera_from_world * *p).coords) else {
            continue;
        };
        if !cam.contains(&px) {
            continue;
        }
        let noisy = if noise_px > 0.0 {
            px + Vector2::new(noise.sample(rng), noise.sample(rng))
        } else {
            px
        };
        obs.image_points[i] = cam.undistort(&noisy).unwrap();
        obs.weights[i] = 1.0;
    }
    obs
}

/// Camera on a circle around the car: azimuth `az` (rad), radius and height in metres,
/// looking at the car's centre.
fn orbit(az: f64, radius: f64, height: f64) -> Pose {
    let c = Point3::new(radius * libm::cos(az), radius * libm::sin(az), height);
    look_at(c, CAR_CENTRE).inverse()
}

/// Moves a camera by `d` metres along its own x axis (a sideways step).
fn sideways(world_from_camera: &Pose, d: f64) -> Pose {
    let step = world_from_camera.rotation * Vector3::new(d, 0.0, 0.0);
    Translation3::from(step) * world_from_camera
}

struct FlightResult {
    max_position_error_m: f64,
    max_rotation_error_rad: f64,
    final_position_error_m: f64,
    point_rms_error_m: f64,
    initial_points: u32,
    final_points: u32,
    keyframes: u32,
    bundles: u32,
}

/// Stereo initialisation from a 0.3 m sideways move with exact odometry poses, then
/// `frames` frames along a 2 rad arc (radius and height varying), the prior being the
/// previous estimate.
fn fly(noise_px: f64, frames: usize, seed: u64) -> FlightResult {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    // Start in front of the car (front is -y, left +x), end on its left side.
    let az0 = -1.6;
    let a = orbit(az0, 5.0, 2.0);
    let b = sideways(&a, 0.3);
    let mut rec = Reconstruction::new(ReconstructionConfig::default());
    let init = rec
        .initialize(
            &observe(&a, noise_px, &mut rng),
            &a,
            &observe(&b, noise_px, &mut rng),
            &b,
        )
        .unwrap();
    let mut prior = b;
    let mut result = FlightResult {
        max_position_error_m: 0.0,
        max_rotation_error_rad: 0.0,
        final_position_error_m: 0.0,
        point_rms_error_m: 0.0,
        initial_points: init.points_triangulated,
        final_points: 0,
        keyframes: 0,
        bundles: 0,
    };
    for k in 1..=frames {
        let s = k as f64 / frames as f64;
        let truth = orbit(
            az0 + 0.06 + 2.0 * s,
            5.0 - 1.0 * libm::sin(core::f64::consts::PI * s),
            2.0 + 0.5 * s,
        );
        let obs = observe(&truth, noise_px, &mut rng);
        let report = rec
            .track(&obs, Some(&prior))
            .unwrap_or_else(|e| panic!("frame {k}: {e}"));
        if let Some(b) = report.bundle {
            assert!(b.final_cost <= b.initial_cost);
            result.bundles += 1;
        }
        let est = report.world_from_camera;
        let pos = (est.translation.vector - truth.translation.vector).norm();
        let rot = theta_u(&(est.rotation * truth.rotation.inverse())).norm();
        result.max_position_error_m = result.max_position_error_m.max(pos);
        result.max_rotation_error_rad = result.max_rotation_error_rad.max(rot);
        result.final_position_error_m = pos;
        prior = est;
    }
    let truth = car();
    let mut sq = 0.0;
    for (i, p) in truth.iter().enumerate() {
        if let Some(q) = rec.point(i) {
            sq += (q - p).norm_squared();
        }
    }
    result.final_points = rec.point_count();
    result.point_rms_error_m = libm::sqrt(sq / result.final_points as f64);
    result.keyframes = rec.keyframe_count();
    result
}

#[test]
fn one_pixel_noise_flight_stays_close_to_ground_truth() {
    // The metric scale comes only from the 0.3 m stereo baseline at 5 m: with 1 px of
    // noise each initial depth is known to ~0.2 m, the map's scale to ~1.5 % (~7 cm at
    // 5 m), and PnP on 5-10 keypoints adds a few centimetres and tenths of a degree per
    // frame. Over 12 seeds (10..22) the worst frame was 0.37 m / 0.064 rad off, the
    // final frame at most 0.34 m, the map at most 0.19 m RMS; the bounds leave margin.
    let mut worst_final = 0.0f64;
    for seed in 0..3 {
        let r = fly(1.0, 120, 10 + seed);
        assert!(
            r.max_position_error_m < 0.5,
            "seed {seed}: {}",
            r.max_position_error_m
        );
        assert!(
            r.max_rotation_error_rad < 0.08,
            "seed {seed}: {}",
            r.max_rotation_error_rad
        );
        assert!(
            r.point_rms_error_m < 0.25,
            "seed {seed}: {}",
            r.point_rms_error_m
        );
        assert!(
            r.final_points > r.initial_points,
            "{} -> {}",
            r.initial_points,
            r.final_points
        );
        assert_eq!(r.keyframes as usize, MAX_BA_VIEWS);
        worst_final = worst_final.max(r.final_position_error_m);
    }
    assert!(worst_final < 0.4, "{worst_final}");
}

#[test]
fn noise_free_flight_reproduces_ground_truth() {
    let r = fly(0.0, 120, 1);
    // 5 m from the car: 1e-9 relative is a few nanometres.
    assert!(r.max_position_error_m < 5e-9, "{}", r.max_position_error_m);
    assert!(
        r.max_rotation_error_rad < 1e-9,
        "{}",
        r.max_rotation_error_rad
    );
    assert!(r.point_rms_error_m < 2e-9, "{}", r.point_rms_error_m);
    assert!(
        r.final_points > r.initial_points,
        "{} -> {}",
        r.initial_points,
        r.final_points
    );
    assert_eq!(r.keyframes as usize, MAX_BA_VIEWS);
    assert!(r.bundles > 10);
}

#[test]
fn tracking_before_initialisation_and_bad_poses_fail_cleanly() {
    let mut rec = Reconstruction::new(ReconstructionConfig::default());
    let obs = ViewObservation::default();
    assert_eq!(
        rec.track(&obs, None),
        Err(ReconstructionError::NotInitialized)
    );
    let mut bad = Pose::identity();
    bad.translation.vector.x = f64::NAN;
    assert_eq!(
        rec.initialize(&obs, &bad, &obs, &Pose::identity()),
        Err(ReconstructionError::NonFinite)
    );
    assert_eq!(
        rec.initialize(&obs, &Pose::identity(), &obs, &Pose::identity()),
        Err(ReconstructionError::TooFewCommonPoints { found: 0 })
    );
    assert!(!rec.is_initialized());
    // The same view twice: every keypoint is common, none has parallax.
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let a = orbit(-1.6, 5.0, 2.0);
    let seen = observe(&a, 0.0, &mut rng);
    assert!(matches!(
        rec.initialize(&seen, &a, &seen, &a),
        Err(ReconstructionError::Triangulation(_))
    ));
    assert_eq!(rec.point_count(), 0);
}

/// A map initialised noise-free from the stereo pair 5 m off the car's side (the second
/// view 0.3 m sideways of the first), and the second view.
fn stereo_map(rng: &mut ChaCha8Rng) -> (Reconstruction, Pose) {
    let a = orbit(-1.6, 5.0, 2.0);
    let b = sideways(&a, 0.3);
    let mut rec = Reconstruction::new(ReconstructionConfig::default());
    rec.initialize(&observe(&a, 0.0, rng), &a, &observe(&b, 0.0, rng), &b)
        .unwrap();
    (rec, b)
}

#[test]
fn losing_the_target_then_recovering() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (mut rec, b) = stereo_map(&mut rng);
    let points = rec.points();
    // Nothing seen: a typed error and an unchanged map.
    let r = rec.track(&ViewObservation::default(), Some(&b));
    assert_eq!(r, Err(ReconstructionError::TooFewCommonPoints { found: 0 }));
    assert_eq!(rec.points(), points);
    // Seen again without any prior: the global PnP solve finds the pose.
    let c = orbit(-1.5, 4.8, 2.1);
    let report = rec.track(&observe(&c, 0.0, &mut rng), None).unwrap();
    assert!((report.world_from_camera.translation.vector - c.translation.vector).norm() < 1e-9);
    // A wildly wrong prior falls back to the global solve.
    let wrong = orbit(1.0, 9.0, -3.0);
    let d = orbit(-1.45, 4.8, 2.1);
    let report = rec
        .track(&observe(&d, 0.0, &mut rng), Some(&wrong))
        .unwrap();
    assert!((report.world_from_camera.translation.vector - d.translation.vector).norm() < 1e-9);
    rec.reset();
    assert!(!rec.is_initialized());
    assert_eq!(rec.point_count(), 0);
    assert_eq!(rec.keyframe_count(), 0);
}

#[test]
fn outlier_keypoint_does_not_corrupt_the_pose() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let (mut rec, b) = stereo_map(&mut rng);
    let c = orbit(-1.4, 5.0, 2.0);
    let mut obs = observe(&c, 0.0, &mut rng);
    let i = (0..MAX_KEYPOINTS)
        .find(|&i| obs.weights[i] > 0.0 && rec.point(i).is_some())
        .unwrap();
    obs.image_points[i] += Vector2::new(0.1, 0.05);
    let tracked = (0..MAX_KEYPOINTS)
        .filter(|&k| obs.weights[k] > 0.0 && rec.point(k).is_some())
        .count() as u32;
    let report = rec.track(&obs, Some(&b)).unwrap();
    let err = (report.world_from_camera.translation.vector - c.translation.vector).norm();
    assert!(err < 1e-9, "{err}");
    assert_eq!(report.pnp_inliers, tracked - 1);
    // The outlier stays in the map for now; repeated outlier frames drop it.
    assert!(rec.point(i).is_some());
    for _ in 0..3 {
        rec.track(&obs, Some(&c)).unwrap();
    }
    assert!(rec.point(i).is_none());
}

fn arbitrary_view() -> impl Strategy<Value = ViewObservation> {
    let value = prop_oneof![
        any::<f64>(),
        -2.0f64..2.0,
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(0.0),
        Just(1e300),
    ];
    (
        proptest::collection::vec(value.clone(), 2 * MAX_KEYPOINTS),
        proptest::collection::vec(value, MAX_KEYPOINTS),
    )
        .prop_map(|(xy, w): (Vec<f64>, Vec<f64>)| {
            let mut obs = ViewObservation::default();
            for i in 0..MAX_KEYPOINTS {
                obs.image_points[i] = Vector2::new(xy[2 * i], xy[2 * i + 1]);
                obs.weights[i] = w[i];
            }
            obs
        })
}

fn arbitrary_pose() -> impl Strategy<Value = Pose> {
    (
        proptest::array::uniform3(-10.0f64..10.0),
        proptest::array::uniform3(-3.0f64..3.0),
    )
        .prop_map(|(t, r)| {
            Pose::from_parts(
                Translation3::new(t[0], t[1], t[2]),
                exp_so3(&Vector3::new(r[0], r[1], r[2])),
            )
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn garbage_observations_never_panic(
        a in arbitrary_view(),
        b in arbitrary_view(),
        pa in arbitrary_pose(),
        pb in arbitrary_pose(),
        frames in proptest::collection::vec((arbitrary_view(), proptest::option::of(arbitrary_pose())), 1..6),
    ) {
        let mut rec = Reconstruction::new(ReconstructionConfig::default());
        let _ = rec.initialize(&a, &pa, &b, &pb);
        // Also from a good map, so that tracking and bundle adjustment see the garbage.
        let (mut good, _) = stereo_map(&mut ChaCha8Rng::seed_from_u64(0));
        for (view, prior) in &frames {
            for r in [&mut rec, &mut good] {
                if let Ok(report) = r.track(view, prior.as_ref()) {
                    prop_assert!(pose_is_finite(&report.world_from_camera));
                }
                for p in r.points().iter().flatten() {
                    prop_assert!(point_is_finite(p));
                }
            }
        }
    }
}
