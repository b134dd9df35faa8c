//! What a detector reports about the object in one image: a [`Keypoint`] (with its
//! [`keypoint_flags`]) and the [`BoundingBox`], the parts of a
//! [`KeypointFrame`](crate::KeypointFrame).

use crate::derives::*;

/// Bits of [`Keypoint::flags`]. A reader tests only the bits it knows; other bits are
/// ignored (room for new ones without a schema change).
pub mod keypoint_flags {
    /// The detector reported this keypoint (its coordinates are meaningful).
    pub const DETECTED: u32 = 1 << 0;
    /// Confidence is below the perception's threshold: reported, not trusted.
    pub const LOW_CONFIDENCE: u32 = 1 << 1;
}

/// One semantic keypoint in full-image pixel coordinates (distorted, as captured).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default, Pod, Zeroable)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(iceoryx2::prelude::ZeroCopySend),
    type_name("crossvs/Keypoint/v1")
)]
pub struct Keypoint {
    /// Column, pixels, 0 at the left edge of the image.
    pub u_px: f64,
    /// Row, pixels, 0 at the top edge of the image.
    pub v_px: f64,
    /// Detector confidence in [0, 1].
    pub confidence: f32,
    /// [`keypoint_flags`] bits.
    pub flags: u32,
}

impl Keypoint {
    /// A detected keypoint.
    pub const fn detected(u_px: f64, v_px: f64, confidence: f32) -> Self {
        Self {
            u_px,
            v_px,
            confidence,
            flags: keypoint_flags::DETECTED,
        }
    }

    /// True when the detector reported the keypoint and did not flag it as low confidence.
    pub const fn is_usable(&self) -> bool {
        self.flags & keypoint_flags::DETECTED != 0
            && self.flags & keypoint_flags::LOW_CONFIDENCE == 0
    }
}

/// Axis-aligned box around the object, pixels.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Default, Pod, Zeroable)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(iceoryx2::prelude::ZeroCopySend),
    type_name("crossvs/BoundingBox/v1")
)]
pub struct BoundingBox {
    /// Left edge, pixels.
    pub x_min_px: f32,
    /// Top edge, pixels.
    pub y_min_px: f32,
    /// Right edge, pixels.
    pub x_max_px: f32,
    /// Bottom edge, pixels.
    pub y_max_px: f32,
    /// Detector score in [0, 1].
    pub score: f32,
    /// 1 when the box is present, 0 when the frame carries none.
    pub valid: u32,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_a_detected_keypoint_of_trusted_confidence_is_usable() {
        let kp = Keypoint::detected(1.0, 2.0, 0.5);
        assert_eq!(kp.flags, keypoint_flags::DETECTED);
        assert!(kp.is_usable());
        let low = Keypoint {
            flags: keypoint_flags::DETECTED | keypoint_flags::LOW_CONFIDENCE,
            ..kp
        };
        assert!(!low.is_usable());
        assert!(!Keypoint::default().is_usable());
        // unknown bits are ignored
        let extra = Keypoint {
            flags: keypoint_flags::DETECTED | 1 << 31,
            ..kp
        };
        assert!(extra.is_usable());
    }
}
