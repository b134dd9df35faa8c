//! The one place where the Bebop's conventions meet crossvs's.
//!
//! **Bebop (ARSDK3)**: `SpeedChanged` is in the NED world frame (x north, y east, z
//! DOWN: `speed_z > 0` means descending); `AttitudeChanged` is roll, pitch, yaw in rad with
//! the aerospace convention (positive roll = right wing down, positive pitch = nose up,
//! yaw = heading, clockwise seen from above, 0 = north); `AltitudeChanged` is metres above
//! take-off, up positive. PCMD roll/pitch are percent of MaxTilt (positive roll tilts
//! right, positive pitch is nose DOWN, i.e. forward), yaw is percent of MaxRotationSpeed
//! (positive = clockwise from above), gaz percent of MaxVerticalSpeed (positive = up).
//!
//! **crossvs**: every frame is right-handed with z up. The body frame is FLU (x forward,
//! y left, z up). The *north-west-up* world frame `NWU` has x north, y west, z up; the
//! *odometry* frame of [`shm_schemas::VehicleState`] is FLU at take-off: origin at the
//! take-off point, x along the heading at take-off, y left, z up.
//!
//! | quantity | Bebop | crossvs |
//! |---|---|---|
//! | velocity | (n, e, d) | NWU (n, -e, -d) |
//! | roll | r | r |
//! | pitch | p (nose up +) | -p (FLU: + about y-left = nose down) |
//! | yaw | psi (clockwise +) | -psi (counter-clockwise +) |
//! | PCMD pitch + | nose down, forward | + body x acceleration |
//! | PCMD roll + | right | - body y acceleration |
//! | PCMD yaw + | clockwise | - yaw rate (FLU z) |
//!
//! FLU attitude angles compose as `R = Rz(yaw) * Ry(pitch) * Rx(roll)`.

/// NED vector (Bebop's `SpeedChanged`) to the north-west-up frame.
pub fn ned_to_nwu(v: [f64; 3]) -> [f64; 3] {
    [v[0], -v[1], -v[2]]
}

/// North-west-up vector to NED (what a Bebop reports).
pub fn nwu_to_ned(v: [f64; 3]) -> [f64; 3] {
    [v[0], -v[1], -v[2]]
}

/// Bebop attitude (NED aerospace convention, rad) to FLU roll, pitch, yaw in NWU.
pub fn attitude_ned_to_flu(roll: f64, pitch: f64, yaw: f64) -> [f64; 3] {
    [roll, -pitch, wrap_pi(-yaw)]
}

/// FLU roll, pitch, yaw (NWU) to the Bebop's attitude (NED aerospace convention).
pub fn attitude_flu_to_ned(roll: f64, pitch: f64, yaw: f64) -> [f64; 3] {
    [roll, -pitch, wrap_pi(-yaw)]
}

/// `v` rotated by `angle` rad about z.
pub fn rotate_z(v: [f64; 3], angle: f64) -> [f64; 3] {
    let (s, c) = angle.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]]
}

/// Unit quaternion `[w, x, y, z]` of `Rz(yaw) * Ry(pitch) * Rx(roll)`.
pub fn quat_from_rpy(roll: f64, pitch: f64, yaw: f64) -> [f64; 4] {
    let (sr, cr) = (roll * 0.5).sin_cos();
    let (sp, cp) = (pitch * 0.5).sin_cos();
    let (sy, cy) = (yaw * 0.5).sin_cos();
    [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]
}

/// Roll, pitch, yaw of a unit quaternion `[w, x, y, z]` (inverse of [`quat_from_rpy`]).
pub fn rpy_from_quat(q: [f64; 4]) -> [f64; 3] {
    let [w, x, y, z] = q;
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll, pitch, yaw]
}

/// `a` wrapped to (-pi, pi].
pub fn wrap_pi(a: f64) -> f64 {
    if !a.is_finite() {
        return a;
    }
    let two_pi = std::f64::consts::TAU;
    let mut r = a % two_pi;
    if r > std::f64::consts::PI {
        r -= two_pi;
    } else if r <= -std::f64::consts::PI {
        r += two_pi;
    }
    r
}

/// The odometry frame (FLU at take-off) relative to NWU: its heading.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct OdomFrame {
    /// Heading of the odometry x axis in NWU, rad (counter-clockwise from north).
    pub yaw0_nwu: f64,
}

impl OdomFrame {
    /// The odometry frame of a drone whose Bebop yaw (heading, clockwise) is `yaw_ned`.
    pub fn at_heading(yaw_ned: f64) -> Self {
        Self {
            yaw0_nwu: wrap_pi(-yaw_ned),
        }
    }

    /// A Bebop NED velocity in the odometry frame.
    pub fn velocity(&self, speed_ned: [f64; 3]) -> [f64; 3] {
        rotate_z(ned_to_nwu(speed_ned), -self.yaw0_nwu)
    }

    /// A Bebop attitude as FLU roll, pitch, yaw in the odometry frame.
    pub fn attitude(&self, roll: f64, pitch: f64, yaw_ned: f64) -> [f64; 3] {
        let [r, p, y] = attitude_ned_to_flu(roll, pitch, yaw_ned);
        [r, p, wrap_pi(y - self.yaw0_nwu)]
    }
}

/// A Bebop NED velocity in the body's heading frame (FLU, yaw only: x forward along the
/// heading, y left, z up), given the Bebop yaw.
pub fn ned_velocity_to_heading_frame(speed_ned: [f64; 3], yaw_ned: f64) -> [f64; 3] {
    rotate_z(ned_to_nwu(speed_ned), yaw_ned)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    fn close(a: [f64; 3], b: [f64; 3]) {
        for i in 0..3 {
            assert!((a[i] - b[i]).abs() < 1e-12, "{a:?} != {b:?}");
        }
    }

    #[test]
    fn heading_east_flying_forward() {
        // Heading east (yaw 90 deg clockwise), moving east at 2 m/s, climbing 1 m/s.
        let v_ned = [0.0, 2.0, -1.0];
        close(ned_to_nwu(v_ned), [0.0, -2.0, 1.0]);
        close(
            ned_velocity_to_heading_frame(v_ned, FRAC_PI_2),
            [2.0, 0.0, 1.0],
        );
        // Took off heading east: the odometry x axis points east.
        let odom = OdomFrame::at_heading(FRAC_PI_2);
        close(odom.velocity(v_ned), [2.0, 0.0, 1.0]);
        // Turned to north since: yaw in odometry is +90 deg (turned left).
        close(odom.attitude(0.0, 0.0, 0.0), [0.0, 0.0, FRAC_PI_2]);
    }

    #[test]
    fn nose_down_is_positive_flu_pitch() {
        // Bebop pitch -0.2 (nose down) -> FLU pitch +0.2; R's x axis points down-forward.
        let [r, p, y] = attitude_ned_to_flu(0.1, -0.2, 0.3);
        assert_eq!([r, p, y], [0.1, 0.2, -0.3]);
        let q = quat_from_rpy(0.0, 0.2, 0.0);
        // Body x axis in the world: (cos p, 0, -sin p): nose down.
        let [w, x, yq, z] = q;
        let x_world_z = 2.0 * (x * z - w * yq);
        assert!(x_world_z < 0.0);
        close(rpy_from_quat(quat_from_rpy(0.1, 0.2, 0.3)), [0.1, 0.2, 0.3]);
        close(attitude_flu_to_ned(r, p, y), [0.1, -0.2, 0.3]);
    }

    #[test]
    fn wraps() {
        assert!((wrap_pi(3.0 * std::f64::consts::PI) - std::f64::consts::PI).abs() < 1e-12);
        assert!((wrap_pi(-3.5) - (-3.5 + std::f64::consts::TAU)).abs() < 1e-12);
    }
}
