//! A frame's keypoints as undistorted observations, and the vehicle's odometry as poses.

use super::*;

/// Undistorted normalised observations of a frame's usable keypoints.
pub(super) fn observe(
    frame: &KeypointFrame,
    intrinsics: &CameraIntrinsics,
    min_confidence: f32,
) -> ViewObservation {
    let mut obs = ViewObservation {
        image_points: [Vector2::zeros(); MAX_KEYPOINTS],
        weights: [0.0; MAX_KEYPOINTS],
    };
    for ((kp, x), w) in frame
        .keypoints()
        .iter()
        .zip(obs.image_points.iter_mut())
        .zip(obs.weights.iter_mut())
    {
        if !kp.is_usable() || !(kp.confidence >= min_confidence) {
            continue;
        }
        if let Ok(n) = intrinsics.undistort(&Point2::new(kp.u_px, kp.v_px)) {
            *x = n;
            *w = f64::from(kp.confidence).clamp(0.0, 1.0);
        }
    }
    obs
}

pub(super) fn usable_count(obs: &ViewObservation) -> u32 {
    obs.weights.iter().filter(|w| **w > 0.0).count() as u32
}

pub(super) fn vehicle_pose(vehicle: &VehicleState) -> Option<Pose> {
    let [w, x, y, z] = vehicle.orientation_wxyz;
    let [px, py, pz] = vehicle.position_m;
    let q = nalgebra::Quaternion::new(w, x, y, z);
    let n = q.norm();
    if vehicle.flags & shm_schemas::vehicle_flags::POSE_VALID == 0
        || !(n > 0.5 && n < 2.0)
        || ![px, py, pz].iter().all(|v| v.is_finite())
    {
        return None;
    }
    Some(Pose::from_parts(
        nalgebra::Translation3::new(px, py, pz),
        nalgebra::UnitQuaternion::from_quaternion(q),
    ))
}

/// The body pose `world_from_body` (the odometry at `vehicle.time_ns`) carried to `t_ns` by
/// the odometry's own velocity and body rates; unchanged when the odometry has no time, its
/// rates are not finite, or the gap exceeds half a second (no guessing that far).
pub(super) fn odometry_at(vehicle: &VehicleState, world_from_body: &Pose, t_ns: u64) -> Pose {
    let dt_s = (i128::from(t_ns) - i128::from(vehicle.time_ns)) as f64 * 1e-9;
    let v = Vector3::from(vehicle.velocity_m_s);
    let w = Vector3::from(vehicle.angular_velocity_rad_s);
    if vehicle.time_ns == 0
        || !(libm::fabs(dt_s) <= MAX_EXTRAPOLATION_S)
        || !v.iter().chain(w.iter()).all(|x| x.is_finite())
    {
        return *world_from_body;
    }
    let moved = Pose::from_parts(
        Translation3::from(world_from_body.translation.vector + v * dt_s),
        world_from_body.rotation * crate::geometry::exp_so3(&(w * dt_s)),
    );
    if pose_is_finite(&moved) {
        moved
    } else {
        *world_from_body
    }
}

pub(super) fn speed(vehicle: &VehicleState) -> f64 {
    let [x, y, z] = vehicle.velocity_m_s;
    let s = libm::sqrt(x * x + y * y + z * z);
    if s.is_finite() {
        s
    } else {
        f64::INFINITY
    }
}
