//! The one place where MAVLink's frames meet crossvs's.
//!
//! **MAVLink** (PX4 and ArduPilot alike): the local frame is NED (x north, y east, z
//! DOWN; `LOCAL_POSITION_NED`, `ODOMETRY` with `frame_id = MAV_FRAME_LOCAL_NED`), the body
//! frame FRD (x forward, y right, z down). `ATTITUDE` is roll, pitch, yaw in the aerospace
//! convention (roll + right wing down, pitch + nose up, yaw = heading, clockwise from
//! north); body rates are FRD (`rollspeed` p, `pitchspeed` q, `yawspeed` r, r + clockwise
//! seen from above). `ODOMETRY.q` rotates FRD body vectors into NED. A velocity set-point
//! in `MAV_FRAME_BODY_NED` is in the heading frame (yaw only, as both autopilots rotate
//! it): x forward, y right, z down, `yaw_rate` clockwise.
//!
//! **crossvs**: right-handed, z up. The body frame is FLU (x forward, y left, z up); the
//! world frame NWU (x north, y west, z up); the servo's odometry frame
//! ([`shm_schemas::VehicleState`]) is FLU at take-off: origin at the arming point, x along
//! the heading at arming (see [`OdomFrame`]).
//!
//! | quantity | MAVLink | crossvs |
//! |---|---|---|
//! | local position, velocity | (n, e, d) | NWU (n, -e, -d) |
//! | set-point vx, vy, vz (`BODY_NED`) | (f, r, d) | FLU (f, -r, -d) |
//! | set-point yaw rate | clockwise + | counter-clockwise + (negated) |
//! | roll / pitch / yaw | r / p / psi | r / -p / -psi |
//! | body rates p, q, r | FRD | FLU (p, -q, -r) |
//! | quaternion FRD -> NED | (w, x, y, z) | FLU -> NWU (w, x, -y, -z) |
//!
//! NED -> NWU and FRD -> FLU are both the half turn about x, `diag(1, -1, -1)`; a rotation
//! `R` between the MAVLink frames is `diag(1,-1,-1) R diag(1,-1,-1)` between crossvs's,
//! which for a quaternion negates the y and z parts.

pub use crossvs_bebop::convert::{quat_from_rpy, rotate_z, rpy_from_quat, wrap_pi};

/// A 4-DOF set-point: vx, vy, vz (m/s) and yaw rate (rad/s).
pub type Setpoint4 = [f64; 4];

/// NED vector to NWU.
pub fn ned_to_nwu(v: [f64; 3]) -> [f64; 3] {
    [v[0], -v[1], -v[2]]
}

/// NWU vector to NED.
pub fn nwu_to_ned(v: [f64; 3]) -> [f64; 3] {
    [v[0], -v[1], -v[2]]
}

/// FRD body vector (or rates) to FLU.
pub fn frd_to_flu(v: [f64; 3]) -> [f64; 3] {
    [v[0], -v[1], -v[2]]
}

/// FLU body vector (or rates) to FRD.
pub fn flu_to_frd(v: [f64; 3]) -> [f64; 3] {
    [v[0], -v[1], -v[2]]
}

/// The servo's FLU set-point `[vx, vy, vz, yaw_rate]` as `MAV_FRAME_BODY_NED` velocity
/// and yaw rate (`[vx, vy, vz, yaw_rate]`: forward, right, down, clockwise).
pub fn setpoint_flu_to_body_ned(sp: Setpoint4) -> [f32; 4] {
    [sp[0] as f32, -sp[1] as f32, -sp[2] as f32, -sp[3] as f32]
}

/// A `MAV_FRAME_BODY_NED` velocity and yaw rate as the FLU set-point (the emulator).
pub fn setpoint_body_ned_to_flu(v: [f32; 4]) -> Setpoint4 {
    [
        f64::from(v[0]),
        -f64::from(v[1]),
        -f64::from(v[2]),
        -f64::from(v[3]),
    ]
}

/// MAVLink attitude (aerospace, NED) to FLU roll, pitch, yaw in NWU.
pub fn attitude_ned_to_flu(roll: f64, pitch: f64, yaw: f64) -> [f64; 3] {
    [roll, -pitch, wrap_pi(-yaw)]
}

/// FLU roll, pitch, yaw in NWU to MAVLink's attitude (aerospace, NED).
pub fn attitude_flu_to_ned(roll: f64, pitch: f64, yaw: f64) -> [f64; 3] {
    [roll, -pitch, wrap_pi(-yaw)]
}

/// A quaternion `[w, x, y, z]` rotating FRD into NED as one rotating FLU into NWU (and
/// back: the map is its own inverse).
pub fn quat_frd_ned_to_flu_nwu(q: [f64; 4]) -> [f64; 4] {
    [q[0], q[1], -q[2], -q[3]]
}

/// Hamilton product `a * b` of `[w, x, y, z]` quaternions.
pub fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [aw, ax, ay, az] = a;
    let [bw, bx, by, bz] = b;
    [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]
}

/// `v` rotated by the unit quaternion `q`.
pub fn quat_rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let p = quat_mul(
        quat_mul(q, [0.0, v[0], v[1], v[2]]),
        [q[0], -q[1], -q[2], -q[3]],
    );
    [p[1], p[2], p[3]]
}

/// `q` scaled to unit norm; `None` when it is not finite or nearly zero.
pub fn quat_normalized(q: [f64; 4]) -> Option<[f64; 4]> {
    let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    (n.is_finite() && n > 1e-6).then(|| q.map(|c| c / n))
}

/// The servo's odometry frame in NWU: FLU at the arming point.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OdomFrame {
    /// Its origin in NWU (the local frame's origin moved to the arming point), m.
    pub origin_nwu: [f64; 3],
    /// The heading of its x axis in NWU, rad (counter-clockwise from north).
    pub yaw0_nwu: f64,
}

impl OdomFrame {
    /// The frame at a NED position and an aerospace heading (clockwise from north).
    pub fn at(position_ned: [f64; 3], yaw_ned: f64) -> Self {
        Self {
            origin_nwu: ned_to_nwu(position_ned),
            yaw0_nwu: wrap_pi(-yaw_ned),
        }
    }

    /// A NED position in the odometry frame.
    pub fn position(&self, position_ned: [f64; 3]) -> [f64; 3] {
        let p = ned_to_nwu(position_ned);
        let d = [
            p[0] - self.origin_nwu[0],
            p[1] - self.origin_nwu[1],
            p[2] - self.origin_nwu[2],
        ];
        rotate_z(d, -self.yaw0_nwu)
    }

    /// A NED vector (velocity) in the odometry frame.
    pub fn vector(&self, v_ned: [f64; 3]) -> [f64; 3] {
        rotate_z(ned_to_nwu(v_ned), -self.yaw0_nwu)
    }

    /// An FLU-to-NWU orientation as FLU-to-odometry.
    pub fn orientation(&self, q_nwu: [f64; 4]) -> [f64; 4] {
        let (s, c) = (-0.5 * self.yaw0_nwu).sin_cos();
        quat_mul([c, 0.0, 0.0, s], q_nwu)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn close<const N: usize>(a: [f64; N], b: [f64; N]) {
        for i in 0..N {
            assert!((a[i] - b[i]).abs() < 1e-9, "{a:?} != {b:?}");
        }
    }

    #[test]
    fn setpoint_signs_one_by_one() {
        // Forward stays forward.
        assert_eq!(
            setpoint_flu_to_body_ned([1.0, 0.0, 0.0, 0.0]),
            [1.0, 0.0, 0.0, 0.0]
        );
        // Left (+y FLU) is negative y (right) in BODY_NED.
        assert_eq!(
            setpoint_flu_to_body_ned([0.0, 1.0, 0.0, 0.0]),
            [0.0, -1.0, 0.0, 0.0]
        );
        // Up (+z FLU) is negative z (down) in BODY_NED.
        assert_eq!(
            setpoint_flu_to_body_ned([0.0, 0.0, 1.0, 0.0]),
            [0.0, 0.0, -1.0, 0.0]
        );
        // Counter-clockwise yaw (+z FLU) is a negative (clockwise +) yaw rate.
        assert_eq!(
            setpoint_flu_to_body_ned([0.0, 0.0, 0.0, 1.0]),
            [0.0, 0.0, 0.0, -1.0]
        );
        let sp = [0.3, -0.2, 0.1, -0.4];
        close(
            setpoint_body_ned_to_flu(setpoint_flu_to_body_ned(sp)),
            sp.map(|v| f64::from(v as f32)),
        );
    }

    #[test]
    fn positions_and_velocities_ned_to_nwu() {
        // North stays north, east is -y (west), down is -z.
        close(ned_to_nwu([1.0, 0.0, 0.0]), [1.0, 0.0, 0.0]);
        close(ned_to_nwu([0.0, 1.0, 0.0]), [0.0, -1.0, 0.0]);
        close(ned_to_nwu([0.0, 0.0, 1.0]), [0.0, 0.0, -1.0]);
        close(nwu_to_ned(ned_to_nwu([0.4, 0.5, 0.6])), [0.4, 0.5, 0.6]);
        close(frd_to_flu([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0]);
        close(flu_to_frd(frd_to_flu([1.0, 2.0, 3.0])), [1.0, 2.0, 3.0]);
    }

    #[test]
    fn attitude_signs_one_by_one() {
        // Right wing down is positive roll in both.
        close(attitude_ned_to_flu(0.1, 0.0, 0.0), [0.1, 0.0, 0.0]);
        // Nose up (aerospace +) is negative FLU pitch (FLU + is nose down).
        close(attitude_ned_to_flu(0.0, 0.2, 0.0), [0.0, -0.2, 0.0]);
        // Heading east (clockwise +90 deg) is -90 deg counter-clockwise from north.
        close(
            attitude_ned_to_flu(0.0, 0.0, FRAC_PI_2),
            [0.0, 0.0, -FRAC_PI_2],
        );
        close(attitude_flu_to_ned(0.1, 0.2, 0.3), [0.1, -0.2, -0.3]);
    }

    #[test]
    fn quaternions_agree_with_the_euler_angles() {
        // An aerospace attitude as a quaternion in NED (same Z-Y-X composition), carried
        // to crossvs's frames, equals the quaternion of the converted Euler angles.
        for (r, p, y) in [
            (0.1, 0.0, 0.0),
            (0.0, 0.2, 0.0),
            (0.0, 0.0, 0.3),
            (0.1, -0.2, 2.5),
        ] {
            let q_ned = quat_from_rpy(r, p, y);
            let [fr, fp, fy] = attitude_ned_to_flu(r, p, y);
            close(quat_frd_ned_to_flu_nwu(q_ned), quat_from_rpy(fr, fp, fy));
        }
        // Heading east: body forward (FRD x) points east in NED, west is -y in NWU...
        let q = quat_frd_ned_to_flu_nwu(quat_from_rpy(0.0, 0.0, FRAC_PI_2));
        close(quat_rotate(q, [1.0, 0.0, 0.0]), [0.0, -1.0, 0.0]);
        // ...and body left (FLU y) points north.
        close(quat_rotate(q, [0.0, 1.0, 0.0]), [1.0, 0.0, 0.0]);
        assert_eq!(quat_normalized([0.0; 4]), None);
        close(
            quat_normalized([2.0, 0.0, 0.0, 0.0]).unwrap(),
            [1.0, 0.0, 0.0, 0.0],
        );
    }

    #[test]
    fn the_odometry_frame_is_flu_at_arming() {
        // Armed at (10, 20, -1) NED heading east; 2 m further east and 1 m higher is
        // 2 m forward and 1 m up.
        let f = OdomFrame::at([10.0, 20.0, -1.0], FRAC_PI_2);
        close(f.position([10.0, 20.0, -1.0]), [0.0, 0.0, 0.0]);
        close(f.position([10.0, 22.0, -2.0]), [2.0, 0.0, 1.0]);
        // North of the arming point is to the left.
        close(f.position([11.0, 20.0, -1.0]), [0.0, 1.0, 0.0]);
        close(f.vector([0.0, 1.0, -0.5]), [1.0, 0.0, 0.5]);
        // Still heading east: identity orientation in odometry.
        let q = quat_frd_ned_to_flu_nwu(quat_from_rpy(0.0, 0.0, FRAC_PI_2));
        let qo = f.orientation(q);
        close(rpy_from_quat(qo), [0.0, 0.0, 0.0]);
        // Turned to north: +90 deg (left) in odometry.
        let qn = f.orientation(quat_frd_ned_to_flu_nwu(quat_from_rpy(0.0, 0.0, 0.0)));
        close(rpy_from_quat(qn), [0.0, 0.0, FRAC_PI_2]);
        // Heading south from north-armed: yaw pi.
        let g = OdomFrame::at([0.0; 3], 0.0);
        let qs = g.orientation(quat_frd_ned_to_flu_nwu(quat_from_rpy(0.0, 0.0, PI)));
        assert!((wrap_pi(rpy_from_quat(qs)[2]).abs() - PI).abs() < 1e-9);
    }
}
