//! What a tick record holds besides the core's inputs: the core's outputs flattened to
//! integers and floats, and the link's latest delivery.

use firmware_core::geometry::Pose;
use firmware_core::nalgebra::{Quaternion, Translation3, UnitQuaternion};
use firmware_core::servo::TickOutput;
use shm_schemas::VelocityCommand;

/// The core's outputs of one tick, flattened. Replay compares every field bit for bit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CoreOutputs {
    /// The command.
    pub command: VelocityCommand,
    /// `ServoState as u32`.
    pub state: u32,
    /// `HoldReason as u32`.
    pub hold_reason: u32,
    /// Sequence of the frame processed this tick (`u64::MAX`: none).
    pub processed_frame: u64,
    /// Usable keypoints.
    pub keypoints_used: u32,
    /// Map points.
    pub map_points: u32,
    /// `AlignmentMethod as u32` (0: none).
    pub alignment: u32,
    /// Bit 0: `world_from_camera` valid; bit 1: `world_from_desired` valid.
    pub pose_flags: u32,
    /// Estimated camera pose: translation x, y, z, quaternion w, x, y, z.
    pub world_from_camera: [f64; 7],
    /// Induced desired camera pose, same layout.
    pub world_from_desired: [f64; 7],
    /// Estimated position error, metres.
    pub position_error_m: f64,
    /// Estimated rotation error, radians.
    pub rotation_error_rad: f64,
    /// Estimated yaw error, radians.
    pub yaw_error_rad: f64,
    /// PnP reprojection RMS, pixels.
    pub reprojection_rms_px: f64,
    /// Frames the core rejected, since start.
    pub frames_rejected: u64,
    /// Stale ticks, since start.
    pub stale_ticks: u64,
    /// Tracking failures, since start.
    pub tracking_failures: u64,
    /// `Guidance as u32`: what the command steers by.
    pub guidance: u32,
    /// The alignment's uncertainty, canonical units (NaN when not aligned).
    pub alignment_uncertainty: f64,
    /// The filtered estimated position error the convergence test reads, metres.
    pub filtered_position_error_m: f64,
    /// Its spread, metres.
    pub position_error_spread_m: f64,
    /// The convergence test's position threshold this tick, metres.
    pub converged_threshold_m: f64,
    /// Horizontal distance of the camera from the car's centre, metres (NaN: unknown).
    pub standoff_distance_m: f64,
    /// Radius of the disc round the car the camera keeps out of, metres (NaN: unknown).
    pub standoff_radius_m: f64,
}

impl Default for CoreOutputs {
    fn default() -> Self {
        Self {
            command: VelocityCommand::default(),
            state: 0,
            hold_reason: 0,
            processed_frame: u64::MAX,
            keypoints_used: 0,
            map_points: 0,
            alignment: 0,
            pose_flags: 0,
            world_from_camera: [0.0; 7],
            world_from_desired: [0.0; 7],
            position_error_m: f64::NAN,
            rotation_error_rad: f64::NAN,
            yaw_error_rad: f64::NAN,
            reprojection_rms_px: f64::NAN,
            frames_rejected: 0,
            stale_ticks: 0,
            tracking_failures: 0,
            guidance: 0,
            alignment_uncertainty: f64::NAN,
            filtered_position_error_m: f64::NAN,
            position_error_spread_m: f64::NAN,
            converged_threshold_m: f64::NAN,
            standoff_distance_m: f64::NAN,
            standoff_radius_m: f64::NAN,
        }
    }
}

impl CoreOutputs {
    /// The core's output of a tick in the log's terms. The recorder and every replay call
    /// this, so what is compared is flattened the same way.
    pub fn from_tick_output(out: &TickOutput) -> Self {
        let s = &out.status;
        let mut pose_flags = 0;
        let world_from_camera = s.world_from_camera.map_or([0.0; 7], |p| {
            pose_flags |= 1;
            pose_to_array(&p)
        });
        let world_from_desired = s.world_from_desired_camera.map_or([0.0; 7], |p| {
            pose_flags |= 2;
            pose_to_array(&p)
        });
        Self {
            command: out.command,
            state: s.state as u32,
            hold_reason: s.hold_reason as u32,
            processed_frame: s.processed_frame.unwrap_or(u64::MAX),
            keypoints_used: s.keypoints_used,
            map_points: s.map_points,
            alignment: s.alignment.map_or(0, |a| a as u32),
            pose_flags,
            world_from_camera,
            world_from_desired,
            position_error_m: s.position_error_m,
            rotation_error_rad: s.rotation_error_rad,
            yaw_error_rad: s.yaw_error_rad,
            reprojection_rms_px: s.reprojection_rms_px,
            frames_rejected: s.frames_rejected,
            stale_ticks: s.stale_ticks,
            tracking_failures: s.tracking_failures,
            guidance: s.guidance as u32,
            alignment_uncertainty: s.alignment_uncertainty,
            filtered_position_error_m: s.filtered_position_error_m,
            position_error_spread_m: s.position_error_spread_m,
            converged_threshold_m: s.converged_threshold_m,
            standoff_distance_m: s.standoff_distance_m,
            standoff_radius_m: s.standoff_radius_m,
        }
    }
}

/// Pose as translation x, y, z then quaternion w, x, y, z.
pub fn pose_to_array(p: &Pose) -> [f64; 7] {
    let t = p.translation.vector;
    let q = p.rotation.into_inner();
    [t.x, t.y, t.z, q.w, q.i, q.j, q.k]
}

/// Inverse of [`pose_to_array`] (the quaternion is taken as stored, not renormalised).
pub fn pose_from_array(a: &[f64; 7]) -> Pose {
    Pose::from_parts(
        Translation3::new(a[0], a[1], a[2]),
        UnitQuaternion::new_unchecked(Quaternion::new(a[3], a[4], a[5], a[6])),
    )
}

/// A transmission to the vehicle that carried a set-point new to it: the first datagram
/// with a command after that command replaced the previous one. Links that send on their
/// own schedule (the Bebop's 25 ms PCMD) report them, so that the flight log holds the
/// time a frame's command actually left for the vehicle. All zeros: none.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Delivery {
    /// `VelocityCommand::time_ns` of the command carried (its tick), monotonic ns.
    pub command_time_ns: u64,
    /// When the datagram had been handed to the OS (after `send_to`), monotonic ns.
    pub sent_ns: u64,
}
