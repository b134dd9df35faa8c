//! Position-based visual servoing control laws (paper equations 1-2) and command limits.
//!
//! Features `s = (c*t_c, theta u)` with `s* = 0`, where `c*T_c` is the current camera
//! frame expressed in the desired camera frame. The 6-DOF law
//! `v = -lambda (c*R_c)^T c*t_c`, `w = -lambda theta u` moves the optical centre along a
//! straight line and makes both errors decay as `exp(-lambda t)`.

use core::fmt;
use nalgebra::{UnitQuaternion, Vector3};

use crate::geometry::{theta_u, wrap_angle, yaw_of_x_axis, yaw_rotation, Pose};

/// How the gain lambda is chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GainSchedule {
    /// A constant gain, 1/s.
    Constant {
        /// lambda, 1/s.
        lambda: f64,
    },
    /// ViSP's adaptive gain: `lambda(x) = (l0 - linf) exp(-slope0 / (l0 - linf) x) + linf`,
    /// x the infinity norm of the error: high near convergence, low far away.
    Adaptive {
        /// Gain at zero error, 1/s.
        at_zero: f64,
        /// Gain at infinite error, 1/s.
        at_infinity: f64,
        /// Slope of the gain at zero error.
        slope_at_zero: f64,
    },
}

impl Default for GainSchedule {
    fn default() -> Self {
        Self::Constant { lambda: 0.5 }
    }
}

/// Why a control configuration was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ControlConfigError {
    /// A gain is not finite and positive (or at_zero < at_infinity).
    BadGain,
    /// A limit is not finite and positive.
    BadLimit,
}

impl fmt::Display for ControlConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BadGain => {
                f.write_str("gains must be finite and positive, at_zero >= at_infinity")
            }
            Self::BadLimit => {
                f.write_str("velocity and acceleration limits must be finite and positive")
            }
        }
    }
}

impl core::error::Error for ControlConfigError {}

impl GainSchedule {
    /// Checks the schedule.
    pub fn validate(&self) -> Result<(), ControlConfigError> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        match *self {
            Self::Constant { lambda } if ok(lambda) => Ok(()),
            Self::Adaptive {
                at_zero,
                at_infinity,
                slope_at_zero,
            } if ok(at_zero) && ok(at_infinity) && ok(slope_at_zero) && at_zero >= at_infinity => {
                Ok(())
            }
            _ => Err(ControlConfigError::BadGain),
        }
    }

    /// The gain for an error whose infinity norm is `error_inf_norm`.
    pub fn gain(&self, error_inf_norm: f64) -> f64 {
        match *self {
            Self::Constant { lambda } => lambda,
            Self::Adaptive {
                at_zero,
                at_infinity,
                slope_at_zero,
            } => {
                let span = at_zero - at_infinity;
                if span <= 0.0 {
                    return at_infinity;
                }
                span * libm::exp(-slope_at_zero / span * error_inf_norm) + at_infinity
            }
        }
    }
}

/// Velocity and acceleration limits applied to every command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VelocityLimits {
    /// Largest linear speed, m/s (the vector is scaled, keeping its direction).
    pub max_linear_m_s: f64,
    /// Largest angular speed, rad/s.
    pub max_angular_rad_s: f64,
    /// Largest change of linear velocity, m/s^2.
    pub max_linear_accel_m_s2: f64,
    /// Largest change of angular velocity, rad/s^2.
    pub max_angular_accel_rad_s2: f64,
}

impl Default for VelocityLimits {
    fn default() -> Self {
        Self {
            max_linear_m_s: 1.0,
            max_angular_rad_s: 0.5,
            max_linear_accel_m_s2: 2.0,
            max_angular_accel_rad_s2: 2.0,
        }
    }
}

impl VelocityLimits {
    /// Checks the limits.
    pub fn validate(&self) -> Result<(), ControlConfigError> {
        let all = [
            self.max_linear_m_s,
            self.max_angular_rad_s,
            self.max_linear_accel_m_s2,
            self.max_angular_accel_rad_s2,
        ];
        if all.iter().all(|v| v.is_finite() && *v > 0.0) {
            Ok(())
        } else {
            Err(ControlConfigError::BadLimit)
        }
    }
}

/// A velocity twist.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Twist {
    /// Linear velocity, m/s.
    pub linear: Vector3<f64>,
    /// Angular velocity, rad/s.
    pub angular: Vector3<f64>,
}

impl Twist {
    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.linear
            .iter()
            .chain(self.angular.iter())
            .all(|v| v.is_finite())
    }
}

/// The PBVS error between the current and the desired camera poses.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseError {
    /// `c*t_c`: the current optical centre in the desired camera frame, metres.
    pub translation: Vector3<f64>,
    /// `theta u` of `c*R_c`, radians.
    pub theta_u: Vector3<f64>,
    /// `c*R_c`.
    pub rotation: UnitQuaternion<f64>,
}

impl PoseError {
    /// The error of `world_from_current` with respect to `world_from_desired`.
    pub fn between(world_from_current: &Pose, world_from_desired: &Pose) -> Self {
        let desired_from_current = world_from_desired.inverse() * world_from_current;
        Self {
            translation: desired_from_current.translation.vector,
            theta_u: theta_u(&desired_from_current.rotation),
            rotation: desired_from_current.rotation,
        }
    }

    /// Infinity norm of the 6-vector `(t, theta u)`.
    pub fn inf_norm(&self) -> f64 {
        self.translation.amax().max(self.theta_u.amax())
    }
}

/// The 6-DOF law (paper equations 1-2): a twist in the current camera frame.
pub fn pbvs_6dof(error: &PoseError, lambda: f64) -> Twist {
    Twist {
        linear: -(error.rotation.inverse() * error.translation) * lambda,
        angular: -error.theta_u * lambda,
    }
}

/// A level (yaw-only) body pose: position and heading.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LevelPose {
    /// Body origin in the world, metres.
    pub position: Vector3<f64>,
    /// Heading about world +z, radians.
    pub yaw: f64,
}

impl LevelPose {
    /// The level body pose that carries a camera at `world_from_camera`, for a camera mounted
    /// at `body_from_camera`: heading from the optical axis, origin from the mount offset.
    pub fn from_camera(world_from_camera: &Pose, body_from_camera: &Pose) -> Self {
        let optical_axis_world = world_from_camera.rotation * Vector3::z();
        let optical_axis_body = body_from_camera.rotation * Vector3::z();
        let yaw = wrap_angle(
            libm::atan2(optical_axis_world.y, optical_axis_world.x)
                - libm::atan2(optical_axis_body.y, optical_axis_body.x),
        );
        let position = world_from_camera.translation.vector
            - yaw_rotation(yaw) * body_from_camera.translation.vector;
        Self { position, yaw }
    }

    /// The body's own level pose from a full body pose (heading of its x axis).
    pub fn from_body(world_from_body: &Pose) -> Self {
        Self {
            position: world_from_body.translation.vector,
            yaw: yaw_of_x_axis(&world_from_body.rotation),
        }
    }
}

/// The 4-DOF quadcopter law: `(vx, vy, vz)` in the level body frame and a yaw rate,
/// decoupled: `v = -lambda R_z(yaw)^T (p - p*)`, `yaw_rate = -lambda (yaw - yaw*)`.
pub fn pbvs_4dof(current: &LevelPose, desired: &LevelPose, lambda: f64) -> Twist {
    let position_error_world = current.position - desired.position;
    let yaw_error = wrap_angle(current.yaw - desired.yaw);
    Twist {
        linear: -(yaw_rotation(current.yaw).inverse() * position_error_world) * lambda,
        angular: Vector3::new(0.0, 0.0, -yaw_error * lambda),
    }
}

/// The largest factor in [0, 1] that brings `|linear|` under `max_linear` and `|angular|`
/// under `max_angular`.
fn common_scale(
    linear: &Vector3<f64>,
    angular: &Vector3<f64>,
    max_linear: f64,
    max_angular: f64,
) -> f64 {
    let mut k: f64 = 1.0;
    let (l, a) = (linear.norm(), angular.norm());
    if l > max_linear {
        k = k.min(max_linear / l);
    }
    if a > max_angular {
        k = k.min(max_angular / a);
    }
    if k.is_finite() {
        k.max(0.0)
    } else {
        0.0
    }
}

/// Scales the whole twist by one factor so both parts are within the limits. One factor
/// for both keeps the 6-vector's direction: translation and rotation still converge
/// together, which keeps the target in view (scaling them separately lets the rotation run
/// ahead of the translation when one limit binds).
pub fn saturate(twist: &Twist, limits: &VelocityLimits) -> Twist {
    let k = common_scale(
        &twist.linear,
        &twist.angular,
        limits.max_linear_m_s,
        limits.max_angular_rad_s,
    );
    Twist {
        linear: twist.linear * k,
        angular: twist.angular * k,
    }
}

/// Limits the change from `previous` to `next` over `dt_s` seconds to the acceleration
/// limits, scaling the change of both parts by one factor (as [`saturate`]).
pub fn rate_limit(previous: &Twist, next: &Twist, dt_s: f64, limits: &VelocityLimits) -> Twist {
    let dt = if dt_s.is_finite() && dt_s > 0.0 {
        dt_s
    } else {
        0.0
    };
    let dv = next.linear - previous.linear;
    let dw = next.angular - previous.angular;
    let k = common_scale(
        &dv,
        &dw,
        limits.max_linear_accel_m_s2 * dt,
        limits.max_angular_accel_rad_s2 * dt,
    );
    Twist {
        linear: previous.linear + dv * k,
        angular: previous.angular + dw * k,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Translation3;

    fn pose(t: [f64; 3], r: [f64; 3]) -> Pose {
        Pose::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_scaled_axis(Vector3::new(r[0], r[1], r[2])),
        )
    }

    #[test]
    fn zero_error_gives_zero_twist() {
        let p = pose([1.0, 2.0, 3.0], [0.1, 0.2, 0.3]);
        let e = PoseError::between(&p, &p);
        let t = pbvs_6dof(&e, 0.7);
        assert!(t.linear.norm() < 1e-12 && t.angular.norm() < 1e-12);
    }

    #[test]
    fn the_6dof_law_points_the_optical_centre_at_the_goal() {
        // Desired at the origin, current 2 m along the world x axis with a rotation:
        // the linear velocity, expressed in the world, must point from current to desired.
        let desired = pose([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]);
        let current = pose([2.0, 0.0, 0.0], [0.0, 0.4, 0.0]);
        let e = PoseError::between(&current, &desired);
        let t = pbvs_6dof(&e, 0.5);
        let v_world = current.rotation * t.linear;
        assert!((v_world - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12);
        // and the rotation is driven back: w = -lambda theta u
        assert!((t.angular - Vector3::new(0.0, -0.2, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn the_4dof_law_moves_towards_the_goal_in_the_body_frame() {
        let current = LevelPose {
            position: Vector3::new(0.0, 0.0, 1.0),
            yaw: core::f64::consts::FRAC_PI_2,
        };
        let desired = LevelPose {
            position: Vector3::new(0.0, 2.0, 1.0),
            yaw: 0.0,
        };
        let t = pbvs_4dof(&current, &desired, 0.5);
        // facing +y (yaw 90 deg), the goal 2 m along +y is straight ahead: +x body.
        assert!((t.linear - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-12);
        // yaw error +90 deg: turn clockwise (negative yaw rate).
        assert!((t.angular.z + 0.25 * core::f64::consts::PI).abs() < 1e-12);
    }

    #[test]
    fn level_pose_from_a_forward_camera() {
        // camera looking along body x, 9 cm below the body origin
        let r = nalgebra::Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
        let body_from_camera = Pose::from_parts(
            Translation3::new(0.0, 0.0, -0.09),
            crate::geometry::rotation_from_matrix(&r),
        );
        let world_from_body = pose([1.0, 2.0, 3.0], [0.0, 0.0, 0.7]);
        let level =
            LevelPose::from_camera(&(world_from_body * body_from_camera), &body_from_camera);
        assert!((level.yaw - 0.7).abs() < 1e-12);
        assert!((level.position - Vector3::new(1.0, 2.0, 3.0)).norm() < 1e-12);
    }

    #[test]
    fn limits_keep_direction_and_bound_change() {
        let limits = VelocityLimits {
            max_linear_m_s: 1.0,
            max_angular_rad_s: 0.5,
            max_linear_accel_m_s2: 1.0,
            max_angular_accel_rad_s2: 1.0,
        };
        let t = Twist {
            linear: Vector3::new(3.0, 4.0, 0.0),
            angular: Vector3::new(0.0, 0.0, -2.0),
        };
        let s = saturate(&t, &limits);
        // linear 5 m/s over 1.0 -> 0.2; angular 2 rad/s over 0.5 -> 0.25: one factor, 0.2
        assert!((s.linear - Vector3::new(0.6, 0.8, 0.0)).norm() < 1e-12);
        assert!((s.angular.z + 0.4).abs() < 1e-12);
        let r = rate_limit(&Twist::default(), &s, 0.1, &limits);
        assert!((r.linear.norm() - 0.1).abs() < 1e-12);
        assert!(r.linear.cross(&s.linear).norm() < 1e-12);
        // both parts scaled by the same factor: the 6-vector keeps its direction
        assert!((r.angular.z + 0.04).abs() < 1e-12);
        let g = GainSchedule::Adaptive {
            at_zero: 1.666,
            at_infinity: 0.1666,
            slope_at_zero: 1.666,
        };
        assert!((g.gain(0.0) - 1.666).abs() < 1e-12);
        assert!((g.gain(1e6) - 0.1666).abs() < 1e-9);
        assert!(GainSchedule::Constant { lambda: f64::NAN }
            .validate()
            .is_err());
        assert!(VelocityLimits {
            max_linear_m_s: -1.0,
            ..limits
        }
        .validate()
        .is_err());
    }
}
