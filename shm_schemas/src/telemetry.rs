//! What the servo did in one tick ([`Telemetry`]), for monitoring.

use crate::derives::*;
use crate::VelocityCommand;

/// What the servo did in one tick, for monitoring.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default, Pod, Zeroable)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(iceoryx2::prelude::ZeroCopySend),
    type_name("crossvs/Telemetry/v1")
)]
pub struct Telemetry {
    /// Tick counter since start.
    pub tick: u64,
    /// Tick time, monotonic nanoseconds.
    pub time_ns: u64,
    /// Sequence of the keypoint frame used this tick (`u64::MAX` when none).
    pub frame_sequence: u64,
    /// Servo state machine state (`firmware_core::servo::ServoState as u32`).
    pub state: u32,
    /// Why the servo holds, if it does (`firmware_core::servo::HoldReason as u32`, 0 = not holding).
    pub hold_reason: u32,
    /// Usable keypoints in the frame.
    pub keypoints_used: u32,
    /// Keypoints in the target's reconstruction.
    pub map_points: u32,
    /// Translation error to the induced desired pose, metres (NaN before it exists).
    pub position_error_m: f64,
    /// Rotation error to the induced desired pose, radians.
    pub rotation_error_rad: f64,
    /// Yaw error to the induced desired pose, radians.
    pub yaw_error_rad: f64,
    /// PnP reprojection RMS, pixels.
    pub reprojection_rms_px: f64,
    /// The command sent.
    pub command: VelocityCommand,
    /// Time the core's tick took, nanoseconds (measured by the host).
    pub tick_duration_ns: u64,
    /// Frames rejected by validation since start.
    pub frames_rejected: u64,
    /// Ticks that held because the frame was stale, since start.
    pub stale_ticks: u64,
    /// Deadline overruns of the host loop since start.
    pub overruns: u64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::CommandFrame;

    #[test]
    fn the_default_telemetry_is_all_zeros_with_a_body_frame_command() {
        let t = Telemetry::default();
        assert_eq!(
            bytemuck::bytes_of(&t),
            &[0u8; core::mem::size_of::<Telemetry>()][..]
        );
        assert_eq!(t.command.frame(), Ok(CommandFrame::Body));
    }
}
