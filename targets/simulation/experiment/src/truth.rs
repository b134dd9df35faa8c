//! The ground truth a run is judged against: the desired pose induced from the TRUE target
//! model, and the errors of a camera pose and of a reconstruction against it.

use firmware_core::alignment::canonical_alignment;
use firmware_core::category::{KeypointSet, CAR};
use firmware_core::geometry::{rotation_angle, wrap_angle, Pose};
use firmware_core::induction::{induce, to_canonical};
use firmware_core::nalgebra::Point3;
use firmware_core::pbvs::LevelPose;
use serde::{Deserialize, Serialize};

use crossvs_world::cars::{CarModel, CAR_KEYPOINTS};
use crossvs_world::world::{KeypointCamera, PlacedCar};

use crate::error::ExperimentError;

/// The ground truth of a scenario: the desired pose induced from the TRUE target model.
#[derive(Clone, Debug, PartialEq)]
pub struct GroundTruth {
    /// The desired camera pose w.r.t. the target, in the world frame.
    pub world_from_desired_camera: Pose,
    /// The target's keypoints in the world.
    pub target_keypoints_world: [Point3<f64>; CAR_KEYPOINTS],
    /// The target's wheel centroid in the world (the canonical origin).
    pub target_centre_world: Point3<f64>,
    /// Distance from the desired camera to the target's wheel centroid, metres.
    pub camera_target_distance_m: f64,
}

/// The ground truth: `induce(canonical_from_true_target, to_canonical(canonical_from_source,
/// source_from_desired_camera))`.
pub fn ground_truth(
    source: &CarModel,
    source_from_desired_camera: &Pose,
    target: &PlacedCar,
) -> Result<GroundTruth, ExperimentError> {
    let src = canonical_alignment(&source.keypoint_set(), &CAR.canonical).map_err(|source| {
        ExperimentError::GroundTruth {
            which: "source",
            source,
        }
    })?;
    let d = to_canonical(&src.canonical_from_object, source_from_desired_camera);
    let tgt =
        canonical_alignment(&target.keypoint_set_world(), &CAR.canonical).map_err(|source| {
            ExperimentError::GroundTruth {
                which: "target",
                source,
            }
        })?;
    let world_from_desired_camera = induce(&tgt.canonical_from_object, &d);
    let centre = target
        .world_from_car
        .transform_point(&target.model.wheel_centroid());
    let distance = (Point3::from(world_from_desired_camera.translation.vector) - centre).norm();
    Ok(GroundTruth {
        world_from_desired_camera,
        target_keypoints_world: target.keypoints_world(),
        target_centre_world: centre,
        camera_target_distance_m: distance,
    })
}

/// Errors of a camera pose against the ground-truth desired pose.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PoseErrors {
    /// Distance between the optical centres, metres.
    pub position_m: f64,
    /// Angle of the relative rotation, degrees.
    pub rotation_deg: f64,
    /// Heading difference of the level body poses (6dof: of the optical axes), degrees,
    /// signed, in (-180, 180].
    pub yaw_deg: f64,
    /// Mean pixel distance between the target's keypoints projected from the two poses
    /// (keypoints in front of both cameras), pixels.
    pub keypoint_px: f64,
}

/// The errors of `world_from_camera` against the ground truth.
pub fn pose_errors(
    world_from_camera: &Pose,
    truth: &GroundTruth,
    body_from_camera: &Pose,
    camera: &KeypointCamera,
) -> PoseErrors {
    let desired = &truth.world_from_desired_camera;
    let rel = desired.inverse() * world_from_camera;
    let yaw = wrap_angle(
        LevelPose::from_camera(world_from_camera, body_from_camera).yaw
            - LevelPose::from_camera(desired, body_from_camera).yaw,
    );
    let (a, b) = (world_from_camera.inverse(), desired.inverse());
    let (mut sum, mut n) = (0.0, 0usize);
    for p in &truth.target_keypoints_world {
        let (pa, pb) = (
            camera.intrinsics.project(&a.transform_point(p).coords),
            camera.intrinsics.project(&b.transform_point(p).coords),
        );
        if let (Some(pa), Some(pb)) = (pa, pb) {
            sum += (pa - pb).norm();
            n += 1;
        }
    }
    PoseErrors {
        position_m: rel.translation.vector.norm(),
        rotation_deg: rotation_angle(&rel.rotation).to_degrees(),
        yaw_deg: yaw.to_degrees(),
        keypoint_px: if n > 0 { sum / n as f64 } else { f64::NAN },
    }
}

/// RMS distance between reconstructed and true keypoints (those reconstructed), metres.
pub fn map_error(map: &KeypointSet, truth: &[Point3<f64>; CAR_KEYPOINTS]) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for (m, t) in map.iter().zip(truth.iter()) {
        if let Some(m) = m {
            sum += (m - t).norm_squared();
            n += 1;
        }
    }
    if n == 0 {
        f64::NAN
    } else {
        (sum / n as f64).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crossvs_world::cars::builtin_car;
    use crossvs_world::world::{look_at, spherical_position};
    use firmware_core::camera::CameraIntrinsics;
    use firmware_core::nalgebra::Vector3;

    #[test]
    fn ground_truth_of_the_same_car_is_the_desired_view_itself() {
        // Source and target the same instance, the target moved and turned in the world:
        // the induced pose must be the desired view carried by the target's placement.
        let car = builtin_car("estate").unwrap();
        let target = PlacedCar::on_ground(car.clone(), [3.0, -2.0, 0.0], 70.0);
        let c = car.centroid();
        let view = look_at(&spherical_position(&c, 30.0, 12.0, 6.0), &c).unwrap();
        let t = ground_truth(&car, &view, &target).unwrap();
        let expected = target.world_from_car * view;
        let d = expected.inverse() * t.world_from_desired_camera;
        assert!(d.translation.vector.norm() < 1e-9 && d.rotation.angle() < 1e-9);
        let cam = KeypointCamera::ideal(CameraIntrinsics::bebop2());
        let e = pose_errors(&expected, &t, &Pose::identity(), &cam);
        assert!(e.position_m < 1e-9 && e.rotation_deg < 1e-6 && e.keypoint_px < 1e-6);
    }

    #[test]
    fn ground_truth_scales_with_the_target() {
        // A bigger target puts the desired camera proportionally farther away (normalised
        // canonical frame: mean wheel distance from the wheel centroid).
        let small = builtin_car("city_car").unwrap();
        let big = builtin_car("van").unwrap();
        let c = small.centroid();
        let view = look_at(&spherical_position(&c, 0.0, 10.0, 6.0), &c).unwrap();
        let t = ground_truth(
            &small,
            &view,
            &PlacedCar::on_ground(big.clone(), [0.0; 3], 0.0),
        )
        .unwrap();
        let radius = |m: &CarModel| {
            let o = m.wheel_centroid();
            m.keypoints
                .iter()
                .take(4)
                .map(|p| (p - o).norm())
                .sum::<f64>()
                / 4.0
        };
        let ds = (Point3::from(view.translation.vector) - small.wheel_centroid()).norm();
        assert!((t.camera_target_distance_m / ds - radius(&big) / radius(&small)).abs() < 1e-9);
        // still in front of the car and looking back at it
        assert!(t.world_from_desired_camera.translation.vector.x > big.keypoints[4].x);
        assert!((t.world_from_desired_camera.rotation * Vector3::z()).x < 0.0);
    }

    #[test]
    fn errors_measure_what_they_say() {
        let car = builtin_car("sedan_compact").unwrap();
        let target = PlacedCar::on_ground(car.clone(), [0.0; 3], 0.0);
        let c = car.centroid();
        let view = look_at(&spherical_position(&c, 90.0, 10.0, 6.0), &c).unwrap();
        let t = ground_truth(&car, &view, &target).unwrap();
        let cam = KeypointCamera::ideal(CameraIntrinsics::bebop2());
        // 0.5 m along the optical axis: position error 0.5, no rotation
        let moved = view * Pose::translation(0.0, 0.0, 0.5);
        let e = pose_errors(&moved, &t, &Pose::identity(), &cam);
        assert!(
            (e.position_m - 0.5).abs() < 1e-12 && e.rotation_deg < 1e-9 && e.yaw_deg.abs() < 1e-9
        );
        assert!(e.keypoint_px > 1.0);
        // a 10 degree yaw about the world z through the optical centre
        let turned = Pose::from_parts(
            view.translation,
            firmware_core::nalgebra::UnitQuaternion::from_axis_angle(
                &Vector3::z_axis(),
                10f64.to_radians(),
            ) * view.rotation,
        );
        let e = pose_errors(&turned, &t, &Pose::identity(), &cam);
        assert!(
            e.position_m < 1e-12
                && (e.rotation_deg - 10.0).abs() < 1e-9
                && (e.yaw_deg - 10.0).abs() < 1e-9
        );
    }
}
