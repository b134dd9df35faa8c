//! PnP scenes shared by the core's PnP unit tests (included by path) and the statistical
//! accuracy tests: the mean car in metres, views looking at a point set, random and
//! planar point sets, noisy views with gross outliers, the solver settings for a noise
//! level. Written against the public API (`firmware_core::...`), which the crate's own
//! tests also name (`extern crate self as firmware_core` under `cfg(test)`).

#![allow(dead_code)]

extern crate std;

use firmware_core::camera::CameraIntrinsics;
use firmware_core::category::CAR_MEAN_SHAPE;
use firmware_core::geometry::{rotation_angle, Pose};
use firmware_core::nalgebra::{
    Matrix3, Point2, Point3, Rotation3, Translation3, UnitQuaternion, Vector2, Vector3,
};
use firmware_core::pnp::PnpConfig;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal, UnitSphere};
use std::vec;
use std::vec::Vec;

pub fn car_metres() -> Vec<Point3<f64>> {
    CAR_MEAN_SHAPE
        .iter()
        .map(|p| Point3::new(p[0], p[1], p[2]) * 0.4)
        .collect()
}

/// A camera `distance` from `target`, looking at it (up to a small offset), random roll.
pub fn look_at_pose(rng: &mut ChaCha8Rng, target: &Point3<f64>, distance: f64) -> Pose {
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

pub fn centroid(points: &[Point3<f64>]) -> Point3<f64> {
    let sum: Vector3<f64> = points.iter().map(|p| p.coords).sum();
    Point3::from(sum / points.len() as f64)
}

pub fn normalised(pose: &Pose, points: &[Point3<f64>]) -> Vec<Vector2<f64>> {
    points
        .iter()
        .map(|p| {
            let c = pose * p;
            Vector2::new(c.x / c.z, c.y / c.z)
        })
        .collect()
}

/// Pixels of all points, or `None` unless every point is in front and inside the image.
pub fn pixels(
    cam: &CameraIntrinsics,
    pose: &Pose,
    points: &[Point3<f64>],
) -> Option<Vec<Point2<f64>>> {
    points
        .iter()
        .map(|p| {
            cam.project(&(pose * p).coords)
                .filter(|px| cam.contains(px))
        })
        .collect()
}

pub fn pose_errors(est: &Pose, truth: &Pose) -> (f64, f64) {
    let rot = rotation_angle(&(est.rotation * truth.rotation.inverse()));
    let trans = (est.translation.vector - truth.translation.vector).norm();
    (rot, trans)
}

pub fn assert_exact(est: &Pose, truth: &Pose, what: &str) {
    let (rot, trans) = pose_errors(est, truth);
    let rel = trans / truth.translation.vector.norm();
    assert!(
        rot < 1e-9 && rel < 1e-9,
        "{what}: rot {rot:e} rad, trans {rel:e} relative"
    );
}

pub fn ones(n: usize) -> Vec<f64> {
    vec![1.0; n]
}

pub fn random_points(rng: &mut ChaCha8Rng, n: usize, extent: [f64; 3]) -> Vec<Point3<f64>> {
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
pub fn planar_points(rng: &mut ChaCha8Rng, n: usize, relief: f64) -> Vec<Point3<f64>> {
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
pub struct Case {
    pub truth: Pose,
    pub image: Vec<Vector2<f64>>,
    pub outliers: Vec<usize>,
}

/// A pose `distance` metres from the points' centroid with every point in the Bebop 2
/// image, pixel noise `sigma_px`, and `outliers` observations replaced by random pixels at
/// least 50 px from the truth.
pub fn noisy_case(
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

pub fn config_for_noise(sigma_px: f64) -> PnpConfig {
    let fx = CameraIntrinsics::bebop2().fx;
    PnpConfig {
        outlier_threshold: (8.0f64).max(4.0 * sigma_px) / fx,
        robust_scale: (3.0f64).max(1.5 * sigma_px) / fx,
        ..PnpConfig::default()
    }
}
