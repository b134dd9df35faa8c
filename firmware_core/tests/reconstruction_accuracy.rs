//! Statistical accuracy of the reconstruction through the public API: flights of 120
//! frames round the mean car with 1 px of noise, over several seeds, stay within bounds of
//! the ground truth (camera positions and rotations, map points).

mod common;

use common::{car, look_at};
use firmware_core::bundle::MAX_BA_VIEWS;
use firmware_core::camera::CameraIntrinsics;
use firmware_core::geometry::{theta_u, Pose};
use firmware_core::nalgebra::{Point3, Translation3, Vector2, Vector3};
use firmware_core::reconstruction::{Reconstruction, ReconstructionConfig, ViewObservation};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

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
