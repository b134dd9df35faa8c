//! One tick of a simulated run: the servo's tick record beside the simulator's truth.

use crossvs_tick_record::{pose_from_array, CoreOutputs, TickRecord};
use firmware_core::geometry::Pose;
use firmware_core::servo::{HoldReason, ServoState};

use crossvs_world::world::detected_count;

use crate::truth::PoseErrors;

/// One tick of a run: the servo's own record of it (what the core was given and gave back,
/// the host's counters) and what only the simulator knows besides (the true camera, the
/// true errors, the map's error).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RunTick {
    /// The servo's record of the tick.
    pub record: TickRecord,
    /// Time since the first tick, seconds.
    pub time_s: f64,
    /// True camera pose at the start of the tick.
    pub world_from_camera: Pose,
    /// True errors.
    pub errors: PoseErrors,
    /// RMS distance between the servo's reconstructed keypoints and the true ones (both in
    /// the world frame: the odometry is exact), metres; NaN with an empty map.
    pub map_error_m: f64,
    /// Keyframes in the reconstruction's window (the core's, not in the record).
    pub keyframes: u32,
}

impl RunTick {
    /// The core's outputs this tick.
    pub fn outputs(&self) -> &CoreOutputs {
        &self.record.outputs
    }

    /// Servo state after the tick (`None`: a code no state has, from a foreign log).
    pub fn state(&self) -> Option<ServoState> {
        ServoState::from_code(self.record.outputs.state)
    }

    /// Hold reason after the tick.
    pub fn hold_reason(&self) -> Option<HoldReason> {
        HoldReason::from_code(self.record.outputs.hold_reason)
    }

    /// The servo's estimate of the camera pose, if any.
    pub fn estimated_world_from_camera(&self) -> Option<Pose> {
        let o = &self.record.outputs;
        (o.pose_flags & 1 != 0).then(|| pose_from_array(&o.world_from_camera))
    }

    /// The servo's induced desired pose, if any.
    pub fn estimated_world_from_desired(&self) -> Option<Pose> {
        let o = &self.record.outputs;
        (o.pose_flags & 2 != 0).then(|| pose_from_array(&o.world_from_desired))
    }

    /// Keypoints detected in the frame the core was given (0 without one).
    pub fn keypoints_detected(&self) -> u32 {
        if self.record.has_frame == 1 {
            detected_count(&self.record.frame)
        } else {
            0
        }
    }
}
