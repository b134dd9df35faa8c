//! The vehicle's odometry ([`VehicleState`]) and its [`vehicle_flags`].

use crate::derives::*;
use crate::IDENTITY_WXYZ;

/// The vehicle's odometry: where it thinks it is, in its odometry (world) frame.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(iceoryx2::prelude::ZeroCopySend),
    type_name("crossvs/VehicleState/v1")
)]
pub struct VehicleState {
    /// When the state was measured, monotonic nanoseconds.
    pub time_ns: u64,
    /// [`vehicle_flags`] bits.
    pub flags: u32,
    /// Battery charge, percent (0 when unknown).
    pub battery_percent: u32,
    /// Body origin in the odometry frame (FLU at take-off), metres.
    pub position_m: [f64; 3],
    /// Body orientation in the odometry frame, unit quaternion `[w, x, y, z]`.
    pub orientation_wxyz: [f64; 4],
    /// Body velocity in the odometry frame, m/s.
    pub velocity_m_s: [f64; 3],
    /// Body angular velocity in the body frame, rad/s.
    pub angular_velocity_rad_s: [f64; 3],
}

impl Default for VehicleState {
    fn default() -> Self {
        Self {
            time_ns: 0,
            flags: 0,
            battery_percent: 0,
            position_m: [0.0; 3],
            orientation_wxyz: IDENTITY_WXYZ,
            velocity_m_s: [0.0; 3],
            angular_velocity_rad_s: [0.0; 3],
        }
    }
}

/// Bits of [`VehicleState::flags`]. A reader tests only the bits it knows; other bits are
/// ignored.
pub mod vehicle_flags {
    /// Position and orientation are valid.
    pub const POSE_VALID: u32 = 1 << 0;
    /// The vehicle is airborne and accepts velocity commands.
    pub const FLYING: u32 = 1 << 1;
    /// The link to the vehicle is up.
    pub const LINK_UP: u32 = 1 << 2;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_state_has_no_flags_and_the_identity_orientation() {
        let s = VehicleState::default();
        assert_eq!((s.time_ns, s.flags, s.battery_percent), (0, 0, 0));
        assert_eq!(s.orientation_wxyz, [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(s.position_m, [0.0; 3]);
        assert_eq!(s.velocity_m_s, [0.0; 3]);
        assert_eq!(s.angular_velocity_rad_s, [0.0; 3]);
        let all = vehicle_flags::POSE_VALID | vehicle_flags::FLYING | vehicle_flags::LINK_UP;
        assert_eq!(all, 0b111);
    }
}
