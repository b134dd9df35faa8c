//! SE(3)/SO(3) helpers on top of nalgebra: theta-u, yaw, angle wrapping, finiteness checks.
//!
//! Poses are `Isometry3<f64>` named `a_from_b`: it maps coordinates in frame b to frame a
//! (`world_from_camera * p_camera = p_world`).

use nalgebra::{Isometry3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// A rigid transform, named `a_from_b` where it is stored.
pub type Pose = Isometry3<f64>;

/// Rotation vector theta * u of a rotation (the log map of SO(3)), `|theta| <= pi`.
pub fn theta_u(rotation: &UnitQuaternion<f64>) -> Vector3<f64> {
    // Take the short way round so theta lies in [0, pi].
    let q = if rotation.w < 0.0 {
        UnitQuaternion::new_unchecked(-rotation.into_inner())
    } else {
        *rotation
    };
    let v = q.imag();
    let s = v.norm();
    if s < 1e-300 {
        return Vector3::zeros();
    }
    let theta = 2.0 * libm::atan2(s, q.w);
    v * (theta / s)
}

/// Rotation from a rotation vector theta * u (the exp map of SO(3)).
pub fn exp_so3(theta_u: &Vector3<f64>) -> UnitQuaternion<f64> {
    let theta = theta_u.norm();
    if theta < 1e-300 {
        return UnitQuaternion::identity();
    }
    let half = 0.5 * theta;
    let s = libm::sin(half) / theta;
    UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(
        libm::cos(half),
        theta_u.x * s,
        theta_u.y * s,
        theta_u.z * s,
    ))
}

/// Rotation angle in [0, pi] radians.
pub fn rotation_angle(rotation: &UnitQuaternion<f64>) -> f64 {
    theta_u(rotation).norm()
}

/// Applies a small twist (rotation vector, then translation) on the left of a pose.
pub fn perturb_left(pose: &Pose, omega: &Vector3<f64>, translation: &Vector3<f64>) -> Pose {
    let delta = Isometry3::from_parts(Translation3::from(*translation), exp_so3(omega));
    delta * pose
}

/// Heading about the world's +z axis (z up) of a rotation's x axis, radians in (-pi, pi].
pub fn yaw_of_x_axis(rotation: &UnitQuaternion<f64>) -> f64 {
    let x = rotation * Vector3::x();
    libm::atan2(x.y, x.x)
}

/// Rotation about +z by `yaw` radians.
pub fn yaw_rotation(yaw: f64) -> UnitQuaternion<f64> {
    exp_so3(&Vector3::new(0.0, 0.0, yaw))
}

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(angle: f64) -> f64 {
    let two_pi = 2.0 * core::f64::consts::PI;
    let mut a = libm::fmod(angle, two_pi);
    if a <= -core::f64::consts::PI {
        a += two_pi;
    } else if a > core::f64::consts::PI {
        a -= two_pi;
    }
    a
}

/// True when every component of the pose is finite.
pub fn pose_is_finite(pose: &Pose) -> bool {
    pose.translation.vector.iter().all(|v| v.is_finite())
        && pose.rotation.coords.iter().all(|v| v.is_finite())
}

/// True when every coordinate is finite.
pub fn point_is_finite(p: &Point3<f64>) -> bool {
    p.coords.iter().all(|v| v.is_finite())
}

/// A rotation from a 3x3 matrix that is already orthonormal up to rounding.
pub fn rotation_from_matrix(m: &nalgebra::Matrix3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*m))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_and_log_are_inverse() {
        for &(x, y, z) in &[
            (0.1, -0.2, 0.3),
            (3.0, 0.1, 0.0),
            (0.0, 0.0, 1e-9),
            (-1.0, 2.0, 0.5),
        ] {
            let w = Vector3::new(x, y, z);
            let w = if w.norm() > core::f64::consts::PI {
                w * (3.1 / w.norm())
            } else {
                w
            };
            let back = theta_u(&exp_so3(&w));
            assert!((back - w).norm() < 1e-12, "{w:?} -> {back:?}");
            let nal = UnitQuaternion::from_scaled_axis(w);
            assert!(nal.angle_to(&exp_so3(&w)) < 1e-12);
        }
    }

    #[test]
    fn yaw_and_wrap() {
        assert!((yaw_of_x_axis(&yaw_rotation(2.0)) - 2.0).abs() < 1e-12);
        assert!((wrap_angle(3.0 * core::f64::consts::PI) - core::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_angle(-0.5) + 0.5).abs() < 1e-15);
    }
}
