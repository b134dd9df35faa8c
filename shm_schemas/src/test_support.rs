//! Helpers the messages' tests share: sample messages, a sample read from raw bytes as a
//! subscriber sees it, and fixed garbage.

use crate::{CommandFrame, Keypoint, KeypointFrame, ShmMessage, VelocityCommand};

/// A valid frame: 14 detected keypoints on one row of an 856 x 480 image, captured at
/// 1 000 ns, published at 2 000 ns.
pub(crate) fn good_frame() -> KeypointFrame {
    let mut frame = KeypointFrame {
        capture_time_ns: 1_000,
        publish_time_ns: 2_000,
        image_width_px: 856,
        image_height_px: 480,
        keypoint_count: 14,
        ..KeypointFrame::default()
    };
    for (i, kp) in frame.keypoints.iter_mut().take(14).enumerate() {
        *kp = Keypoint::detected(10.0 + i as f64 * 50.0, 240.0, 0.9);
    }
    frame
}

/// `bytes` read as a `T`, as a subscriber sees another process's sample.
pub(crate) fn from_raw<T: ShmMessage>(bytes: &[u8]) -> T {
    bytemuck::pod_read_unaligned(bytes)
}

/// A valid camera-frame set-point.
pub(crate) fn camera_command() -> VelocityCommand {
    VelocityCommand::new(5, CommandFrame::Camera, [0.1, -0.2, 0.3], [0.0, 0.0, 0.4])
}

/// Some fixed garbage: every reader must turn it into a value and a verdict, never UB.
pub(crate) fn garbage<const N: usize>(seed: u64) -> [u8; N] {
    let mut x = seed | 1;
    core::array::from_fn(|_| {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x as u8
    })
}
