//! The simulated vehicle's true pose ([`GroundTruthPose`]), for simulation and emulation.

use crate::derives::*;
use crate::IDENTITY_WXYZ;

/// The simulated vehicle's true pose (simulation and emulation only).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(iceoryx2::prelude::ZeroCopySend),
    type_name("crossvs/GroundTruthPose/v1")
)]
pub struct GroundTruthPose {
    /// Simulation time, monotonic nanoseconds.
    pub time_ns: u64,
    /// Increases by one per sample.
    pub sequence: u64,
    /// Body origin in the simulated world frame, metres.
    pub position_m: [f64; 3],
    /// Body orientation in the simulated world frame, unit quaternion `[w, x, y, z]`.
    pub orientation_wxyz: [f64; 4],
}

impl Default for GroundTruthPose {
    fn default() -> Self {
        Self {
            time_ns: 0,
            sequence: 0,
            position_m: [0.0; 3],
            orientation_wxyz: IDENTITY_WXYZ,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_pose_is_the_identity_at_the_origin() {
        let p = GroundTruthPose::default();
        assert_eq!((p.time_ns, p.sequence), (0, 0));
        assert_eq!(p.position_m, [0.0; 3]);
        assert_eq!(p.orientation_wxyz, [1.0, 0.0, 0.0, 0.0]);
    }
}
