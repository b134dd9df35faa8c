//! The synthetic world: a car placed in the world frame, viewpoints around it, and a camera
//! that turns the car's keypoints into `shm_schemas::KeypointFrame`s.
//!
//! Frames: the world is FLU (x forward, y left, z up), the same convention as the
//! vehicles' odometry; cars use their own FLU frame (see [`crate::cars`]); cameras are
//! x right, y down, z along the optical axis.

use firmware_core::camera::CameraIntrinsics;
use firmware_core::geometry::Pose;
use firmware_core::nalgebra::{Point2, Point3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};
use shm_schemas::{BoundingBox, Keypoint, KeypointFrame, SCHEMA_VERSION};

use crate::cars::{CarModel, CAR_KEYPOINTS};

pub use crossvs_config::view::{look_at, spherical_position, ViewError};

/// A viewpoint expressed in spherical coordinates about a point.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct SphericalView {
    /// Azimuth of the camera about +z from +x, degrees in (-180, 180].
    pub azimuth_deg: f64,
    /// Elevation of the camera above the centre, degrees.
    pub elevation_deg: f64,
    /// Distance from the centre, metres.
    pub distance_m: f64,
}

/// Where a camera centre sits, seen from `centre`, in the frame of `frame_from_world`.
pub fn spherical_of(
    frame_from_world: &Pose,
    centre: &Point3<f64>,
    camera_world: &Point3<f64>,
) -> SphericalView {
    let d = frame_from_world.transform_point(camera_world) - centre;
    let r = d.norm();
    SphericalView {
        azimuth_deg: d.y.atan2(d.x).to_degrees(),
        elevation_deg: if r > 0.0 {
            (d.z / r).asin().to_degrees()
        } else {
            0.0
        },
        distance_m: r,
    }
}

/// Outward normals of the 14 car keypoints in the car frame (FLU), unnormalised, for the
/// self-occlusion test: a keypoint is seen only from the half-space its normal points into.
pub const KEYPOINT_NORMALS: [[f64; 3]; CAR_KEYPOINTS] = [
    [0.0, 1.0, 0.0],
    [0.0, -1.0, 0.0],
    [0.0, 1.0, 0.0],
    [0.0, -1.0, 0.0],
    [1.0, 0.5, 0.2],
    [1.0, -0.5, 0.2],
    [-1.0, 0.5, 0.2],
    [-1.0, -0.5, 0.2],
    [0.6, 1.0, 0.3],
    [0.6, -1.0, 0.3],
    [0.3, 0.4, 1.0],
    [0.3, -0.4, 1.0],
    [-0.3, 0.4, 1.0],
    [-0.3, -0.4, 1.0],
];

/// A car placed in the world.
#[derive(Clone, Debug, PartialEq)]
pub struct PlacedCar {
    /// The car.
    pub model: CarModel,
    /// Maps car coordinates into the world.
    pub world_from_car: Pose,
}

impl PlacedCar {
    /// Places a car on the ground at `position` (x, y; z is the car frame's ground level)
    /// with heading `yaw_deg` about world +z.
    pub fn on_ground(model: CarModel, position_m: [f64; 3], yaw_deg: f64) -> Self {
        let world_from_car = Pose::from_parts(
            Translation3::new(position_m[0], position_m[1], position_m[2]),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_deg.to_radians()),
        );
        Self {
            model,
            world_from_car,
        }
    }

    /// The keypoints in world coordinates.
    pub fn keypoints_world(&self) -> [Point3<f64>; CAR_KEYPOINTS] {
        self.model
            .keypoints
            .map(|p| self.world_from_car.transform_point(&p))
    }

    /// The outward keypoint normals in world coordinates (unit length).
    pub fn normals_world(&self) -> [Vector3<f64>; CAR_KEYPOINTS] {
        KEYPOINT_NORMALS
            .map(|n| self.world_from_car.rotation * Vector3::new(n[0], n[1], n[2]).normalize())
    }

    /// The true keypoint set in the world frame (the ground truth the servo reconstructs
    /// up to its odometry).
    pub fn keypoint_set_world(&self) -> firmware_core::category::KeypointSet {
        let mut set = firmware_core::category::EMPTY_KEYPOINT_SET;
        for (slot, p) in set.iter_mut().zip(self.keypoints_world().iter()) {
            *slot = Some(*p);
        }
        set
    }
}

/// How keypoint confidences are drawn.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConfidenceRange {
    /// Lowest confidence, in [0, 1].
    pub min: f32,
    /// Highest confidence, in [min, 1].
    pub max: f32,
}

/// The synthetic keypoint detector: projection, visibility, noise, outliers, dropouts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KeypointCamera {
    /// Intrinsics (projection includes the lens distortion).
    pub intrinsics: CameraIntrinsics,
    /// Standard deviation of the Gaussian pixel noise on u and v, pixels.
    pub noise_px: f64,
    /// Hide keypoints whose outward normal faces away from the camera.
    pub self_occlusion: bool,
    /// Probability that an observed keypoint is replaced by a uniformly random pixel.
    pub outlier_probability: f64,
    /// Probability that an observed keypoint is not reported.
    pub dropout_probability: f64,
    /// Confidence of each reported keypoint, drawn uniformly in the range.
    pub confidence: ConfidenceRange,
    /// Camera id written into the frames.
    pub camera_id: u32,
}

impl KeypointCamera {
    /// A noise-free camera that sees every keypoint in its field of view.
    pub fn ideal(intrinsics: CameraIntrinsics) -> Self {
        Self {
            intrinsics,
            noise_px: 0.0,
            self_occlusion: false,
            outlier_probability: 0.0,
            dropout_probability: 0.0,
            confidence: ConfidenceRange { min: 1.0, max: 1.0 },
            camera_id: 0,
        }
    }

    /// True pixel positions of the car's keypoints seen from `world_from_camera` (`None`
    /// behind the camera, outside the image or, with self-occlusion on, facing away).
    pub fn project(
        &self,
        world_from_camera: &Pose,
        car: &PlacedCar,
    ) -> [Option<Point2<f64>>; CAR_KEYPOINTS] {
        let camera_from_world = world_from_camera.inverse();
        let centre = Point3::from(world_from_camera.translation.vector);
        let normals = car.normals_world();
        let points = car.keypoints_world();
        core::array::from_fn(|i| {
            let p = points[i];
            if self.self_occlusion && normals[i].dot(&(centre - p)) <= 0.0 {
                return None;
            }
            let px = self
                .intrinsics
                .project(&camera_from_world.transform_point(&p).coords)?;
            self.intrinsics.contains(&px).then_some(px)
        })
    }

    /// One detector output: the keypoints seen from `world_from_camera`, with noise,
    /// outliers and dropouts drawn from `rng`, stamped with `sequence` and the capture and
    /// publish times.
    pub fn observe<R: Rng>(
        &self,
        world_from_camera: &Pose,
        car: &PlacedCar,
        rng: &mut R,
        sequence: u64,
        capture_time_ns: u64,
        publish_time_ns: u64,
    ) -> KeypointFrame {
        let truth = self.project(world_from_camera, car);
        let (w, h) = (
            self.intrinsics.width_px as f64,
            self.intrinsics.height_px as f64,
        );
        let mut frame = KeypointFrame {
            schema_version: SCHEMA_VERSION,
            camera_id: self.camera_id,
            sequence,
            capture_time_ns,
            publish_time_ns,
            image_width_px: self.intrinsics.width_px,
            image_height_px: self.intrinsics.height_px,
            keypoint_count: CAR_KEYPOINTS as u32,
            ..KeypointFrame::default()
        };
        let mut bbox: Option<(f64, f64, f64, f64)> = None;
        for (slot, seen) in frame.keypoints.iter_mut().zip(truth.iter()) {
            // Draw every random number whether or not the keypoint is seen, so one
            // keypoint's visibility does not shift the others' noise.
            let nu: f64 = StandardNormal.sample(rng);
            let nv: f64 = StandardNormal.sample(rng);
            let drop = rng.random::<f64>() < self.dropout_probability;
            let outlier = rng.random::<f64>() < self.outlier_probability;
            let (ou, ov) = (rng.random::<f64>() * w, rng.random::<f64>() * h);
            let c = rng.random::<f32>();
            let Some(px) = seen else { continue };
            if drop {
                continue;
            }
            let (u, v) = if outlier {
                (ou, ov)
            } else {
                (px.x + self.noise_px * nu, px.y + self.noise_px * nv)
            };
            if !(0.0..=w).contains(&u) || !(0.0..=h).contains(&v) {
                continue;
            }
            let confidence = (self.confidence.min
                + (self.confidence.max - self.confidence.min) * c)
                .clamp(0.0, 1.0);
            *slot = Keypoint::detected(u, v, confidence);
            bbox = Some(match bbox {
                None => (u, v, u, v),
                Some((a, b, c, d)) => (a.min(u), b.min(v), c.max(u), d.max(v)),
            });
        }
        if let Some((x0, y0, x1, y1)) = bbox {
            frame.bbox = BoundingBox {
                x_min_px: x0 as f32,
                y_min_px: y0 as f32,
                x_max_px: x1 as f32,
                y_max_px: y1 as f32,
                score: 1.0,
                valid: 1,
            };
        }
        frame
    }
}

/// Number of keypoints reported in a frame.
pub fn detected_count(frame: &KeypointFrame) -> u32 {
    frame.keypoints().iter().filter(|k| k.is_usable()).count() as u32
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cars::builtin_car;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn car() -> PlacedCar {
        PlacedCar::on_ground(
            builtin_car("sedan_compact").unwrap(),
            [2.0, -1.0, 0.0],
            30.0,
        )
    }

    #[test]
    fn look_at_points_the_optical_axis_and_keeps_x_horizontal() {
        let p = Point3::new(1.0, 2.0, 3.0);
        let t = Point3::new(5.0, -1.0, 0.5);
        let pose = look_at(&p, &t).unwrap();
        let z = pose.rotation * Vector3::z();
        assert!((z - (t - p).normalize()).norm() < 1e-12);
        let x = pose.rotation * Vector3::x();
        assert!(x.z.abs() < 1e-12);
        // y points down-ish (camera upright)
        assert!((pose.rotation * Vector3::y()).z < 0.0);
        let cam = pose.inverse().transform_point(&t);
        assert!(cam.x.abs() < 1e-12 && cam.y.abs() < 1e-12 && cam.z > 0.0);
        assert_eq!(
            look_at(&p, &Point3::new(1.0, 2.0, -3.0)),
            Err(ViewError::VerticalLineOfSight)
        );
        assert_eq!(look_at(&p, &p), Err(ViewError::ZeroDistance));
    }

    #[test]
    fn spherical_round_trip() {
        let c = car();
        let centre = c.model.centroid();
        let pos_car = spherical_position(&centre, 120.0, 15.0, 7.0);
        let pos_world = c.world_from_car.transform_point(&pos_car);
        let v = spherical_of(&c.world_from_car.inverse(), &centre, &pos_world);
        assert!((v.azimuth_deg - 120.0).abs() < 1e-9);
        assert!((v.elevation_deg - 15.0).abs() < 1e-9);
        assert!((v.distance_m - 7.0).abs() < 1e-9);
    }

    #[test]
    fn observations_match_the_pinhole_projection_without_noise() {
        let c = car();
        let cam = KeypointCamera::ideal(CameraIntrinsics::bebop2());
        let centre = c.world_from_car.transform_point(&c.model.centroid());
        let pos = c.world_from_car.transform_point(&spherical_position(
            &c.model.centroid(),
            45.0,
            10.0,
            8.0,
        ));
        let pose = look_at(&pos, &centre).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let f = cam.observe(&pose, &c, &mut rng, 7, 100, 150);
        assert_eq!(f.validate(None), Ok(()));
        assert_eq!(detected_count(&f), 14);
        let inv = pose.inverse();
        for (k, p) in f.keypoints().iter().zip(c.keypoints_world().iter()) {
            let q = inv.transform_point(p);
            // undistorted normalised coordinates recovered from the pixel match the point
            let x = cam
                .intrinsics
                .undistort(&Point2::new(k.u_px, k.v_px))
                .unwrap();
            assert!((x - Vector2::new(q.x / q.z, q.y / q.z)).norm() < 1e-10);
            assert_eq!(k.confidence, 1.0);
        }
    }

    use firmware_core::nalgebra::Vector2;

    #[test]
    fn side_view_with_self_occlusion_hides_the_far_side() {
        let c = PlacedCar::on_ground(builtin_car("suv_large").unwrap(), [0.0; 3], 0.0);
        let cam = KeypointCamera {
            self_occlusion: true,
            ..KeypointCamera::ideal(CameraIntrinsics::bebop2())
        };
        // camera on the car's left
        let pos = spherical_position(&c.model.centroid(), 90.0, 10.0, 8.0);
        let pose = look_at(&pos, &c.model.centroid()).unwrap();
        let seen = cam.project(&pose, &c);
        for (i, s) in seen.iter().enumerate() {
            let left = i % 2 == 0;
            assert_eq!(s.is_some(), left, "keypoint {i}");
        }
        // behind the camera: nothing
        let away = look_at(&pos, &(pos + (pos - c.model.centroid()))).unwrap();
        assert!(cam.project(&away, &c).iter().all(|s| s.is_none()));
    }

    #[test]
    fn noise_has_the_configured_spread_and_outliers_and_dropouts_happen() {
        let c = car();
        let centre = c.world_from_car.transform_point(&c.model.centroid());
        let pos = c.world_from_car.transform_point(&spherical_position(
            &c.model.centroid(),
            -60.0,
            10.0,
            8.0,
        ));
        let pose = look_at(&pos, &centre).unwrap();
        let ideal = KeypointCamera::ideal(CameraIntrinsics::bebop2());
        let truth = ideal.project(&pose, &c);
        let noisy = KeypointCamera {
            noise_px: 2.0,
            confidence: ConfidenceRange { min: 0.5, max: 0.9 },
            ..ideal
        };
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut sum2, mut n) = (0.0, 0.0);
        for s in 0..400 {
            let f = noisy.observe(&pose, &c, &mut rng, s, s, s);
            for (k, t) in f.keypoints().iter().zip(truth.iter()) {
                let t = t.unwrap();
                sum2 += (k.u_px - t.x).powi(2) + (k.v_px - t.y).powi(2);
                n += 2.0;
                assert!((0.5..=0.9).contains(&k.confidence));
            }
        }
        let sigma = (sum2 / n).sqrt();
        assert!((sigma - 2.0).abs() < 0.1, "{sigma}");
        let bad = KeypointCamera {
            dropout_probability: 0.3,
            outlier_probability: 0.2,
            ..ideal
        };
        let (mut dropped, mut outliers, mut total) = (0, 0, 0);
        for s in 0..300 {
            let f = bad.observe(&pose, &c, &mut rng, s, s, s);
            assert_eq!(f.validate(None), Ok(()));
            for (k, t) in f.keypoints().iter().zip(truth.iter()) {
                total += 1;
                let t = t.unwrap();
                if !k.is_usable() {
                    dropped += 1;
                } else if (k.u_px - t.x).abs() + (k.v_px - t.y).abs() > 1e-9 {
                    outliers += 1;
                }
            }
        }
        let (d, o) = (
            dropped as f64 / total as f64,
            outliers as f64 / total as f64,
        );
        assert!((d - 0.3).abs() < 0.03, "{d}");
        assert!((o - 0.7 * 0.2).abs() < 0.03, "{o}");
    }
}
