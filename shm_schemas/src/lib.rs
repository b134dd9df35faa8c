#![no_std]
#![doc = include_str!("../README.md")]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

// One file per message, plus the shared parts: each file's `//!` says what it owns.
mod camera_frame;
mod ground_truth;
mod keypoint;
mod keypoint_frame;
mod services;
mod telemetry;
#[cfg(test)]
mod test_support;
mod validate;
mod vehicle_state;
mod velocity_command;

/// What the messages' derives need in scope, imported by each message file with
/// `use crate::derives::*`: bytemuck's `Pod` and `Zeroable`, and iceoryx2's `ZeroCopySend`
/// (its derive names the trait unqualified).
mod derives {
    pub(crate) use bytemuck::{Pod, Zeroable};
    #[cfg(feature = "iceoryx2")]
    pub(crate) use iceoryx2::prelude::ZeroCopySend;
}

use core::fmt;

use bytemuck::Pod;

pub use camera_frame::{
    pixel_format, CameraFrame, CameraFrameError, FRAME_CAPACITY_BYTES, FRAME_MAX_HEIGHT_PX,
    FRAME_MAX_WIDTH_PX, RGB8_BYTES_PER_PX,
};
pub use ground_truth::GroundTruthPose;
pub use keypoint::{keypoint_flags, BoundingBox, Keypoint};
pub use keypoint_frame::{FrameRefusal, FrameTimeLimit, KeypointFrame, KeypointFrameError};
pub use services::{
    frames_service, keypoints_service, FRAMES_SERVICE, GROUND_TRUTH_SERVICE, KEYPOINTS_SERVICE,
    TELEMETRY_SERVICE, VEHICLE_STATE_SERVICE, VELOCITY_COMMAND_SERVICE,
};
pub use telemetry::Telemetry;
pub use vehicle_state::{vehicle_flags, VehicleState};
pub use velocity_command::{
    CommandFrame, CommandRefusal, UnknownCommandFrame, VelocityCommand, VelocityCommandError,
};

/// Re-exported so that users of [`ShmMessage`] need no dependency of their own.
pub use bytemuck;

/// Version of every message layout in this crate; bumped on any layout change.
// Still 1 after `VelocityCommand::frame` became a `u32`: the bytes are those of the former
// `repr(C)` enum (4 bytes, 0 body, 1 camera), so old and new binaries read each other.
pub const SCHEMA_VERSION: u32 = 1;
/// Keypoint slots in a [`KeypointFrame`]; the car category uses 14.
pub const MAX_KEYPOINTS: usize = 16;

/// The identity rotation as a unit quaternion `[w, x, y, z]`: the default orientation of
/// every pose in this crate.
const IDENTITY_WXYZ: [f64; 4] = [1.0, 0.0, 0.0, 0.0];

/// Every type that crosses shared memory. The supertrait is the compile-time proof that
/// any bit pattern another process writes is a valid value: `Pod` holds only for
/// `#[repr(C)]` structs of integers, floats and arrays of them with no padding, so an enum
/// or `bool` field (or a padding hole) in a message fails to compile here. Hosts bound
/// their publish/subscribe helpers by it.
pub trait ShmMessage: Pod + fmt::Debug {}

impl ShmMessage for Keypoint {}
impl ShmMessage for BoundingBox {}
impl ShmMessage for KeypointFrame {}
impl ShmMessage for VehicleState {}
impl ShmMessage for VelocityCommand {}
impl ShmMessage for GroundTruthPose {}
impl ShmMessage for Telemetry {}
impl ShmMessage for CameraFrame {}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::{camera_command, from_raw, garbage, good_frame};
    use core::mem::{align_of, offset_of, size_of};

    #[test]
    fn layout_is_fixed() {
        assert_eq!(size_of::<Keypoint>(), 24);
        assert_eq!(size_of::<BoundingBox>(), 24);
        assert_eq!(offset_of!(KeypointFrame, bbox), 48);
        assert_eq!(offset_of!(KeypointFrame, keypoints), 72);
        assert_eq!(size_of::<KeypointFrame>(), 72 + 24 * MAX_KEYPOINTS);
        assert_eq!(align_of::<KeypointFrame>(), 8);
        assert_eq!(size_of::<CommandFrame>(), 4);
        assert_eq!(offset_of!(VelocityCommand, frame), 8);
        assert_eq!(offset_of!(VelocityCommand, hold), 12);
        assert_eq!(size_of::<VelocityCommand>(), 64);
        assert_eq!(size_of::<Telemetry>(), 168);
        assert_eq!(offset_of!(Telemetry, command), 72);
        assert_eq!(size_of::<VehicleState>(), 16 + 8 * 13);
        assert_eq!(size_of::<GroundTruthPose>(), 72);
    }

    fn round_trip<T: ShmMessage + PartialEq>(v: T) {
        let back: T = from_raw(bytemuck::bytes_of(&v));
        assert_eq!(bytemuck::bytes_of(&back), bytemuck::bytes_of(&v));
    }

    #[test]
    fn every_message_round_trips_through_its_bytes() {
        round_trip(good_frame());
        round_trip(Keypoint::detected(1.5, 2.5, 0.25));
        round_trip(BoundingBox {
            valid: 1,
            score: 0.5,
            ..BoundingBox::default()
        });
        round_trip(VehicleState {
            time_ns: 3,
            flags: vehicle_flags::POSE_VALID | vehicle_flags::FLYING,
            ..VehicleState::default()
        });
        round_trip(camera_command());
        round_trip(GroundTruthPose::default());
        round_trip(Telemetry {
            tick: 4,
            command: camera_command(),
            position_error_m: f64::NAN,
            ..Telemetry::default()
        });
        let f: KeypointFrame = from_raw(bytemuck::bytes_of(&good_frame()));
        assert_eq!(f.validate(Some(1_000)), Ok(()));
    }

    #[test]
    fn any_bytes_are_a_message_and_readers_give_a_verdict() {
        for seed in 0..200u64 {
            let f: KeypointFrame = from_raw(&garbage::<{ size_of::<KeypointFrame>() }>(seed));
            let _ = f.validate(None);
            let _ = f.keypoints().iter().filter(|k| k.is_usable()).count();
            let c: VelocityCommand = from_raw(&garbage::<{ size_of::<VelocityCommand>() }>(seed));
            let _ = c.validate();
            let t: Telemetry = from_raw(&garbage::<{ size_of::<Telemetry>() }>(seed));
            let _ = t.command.frame();
            let _: VehicleState = from_raw(&garbage::<{ size_of::<VehicleState>() }>(seed));
            let _: GroundTruthPose = from_raw(&garbage::<{ size_of::<GroundTruthPose>() }>(seed));
        }
        let all_ones: KeypointFrame = from_raw(&[0xff; size_of::<KeypointFrame>()]);
        assert_eq!(
            all_ones.validate(None),
            Err(KeypointFrameError::WrongSchemaVersion { found: u32::MAX })
        );
    }
}
