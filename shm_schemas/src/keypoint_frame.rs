//! The keypoints perception found in one camera frame ([`KeypointFrame`]), and its
//! validation ([`KeypointFrame::validate`], [`KeypointFrameError`]).

use core::fmt;

use crate::derives::*;
use crate::keypoint::{keypoint_flags, BoundingBox, Keypoint};
use crate::validate;
use crate::{MAX_KEYPOINTS, SCHEMA_VERSION};

/// The keypoints perception found in one camera frame.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(iceoryx2::prelude::ZeroCopySend),
    type_name("crossvs/KeypointFrame/v1")
)]
pub struct KeypointFrame {
    /// Must equal [`SCHEMA_VERSION`].
    pub schema_version: u32,
    /// Which camera took the frame.
    pub camera_id: u32,
    /// Increases by one per published frame; a restarted publisher starts again at 0.
    pub sequence: u64,
    /// When the image was exposed, monotonic nanoseconds (CLOCK_MONOTONIC).
    pub capture_time_ns: u64,
    /// When the frame was published, monotonic nanoseconds (CLOCK_MONOTONIC).
    pub publish_time_ns: u64,
    /// Image width, pixels.
    pub image_width_px: u32,
    /// Image height, pixels.
    pub image_height_px: u32,
    /// Number of meaningful entries at the start of `keypoints`.
    pub keypoint_count: u32,
    /// Zero; keeps the layout explicit.
    pub reserved: u32,
    /// The detector's box, if any.
    pub bbox: BoundingBox,
    /// Keypoints in the category's order (`keypoints[i]` is keypoint i).
    pub keypoints: [Keypoint; MAX_KEYPOINTS],
}

impl Default for KeypointFrame {
    fn default() -> Self {
        Self {
            schema_version: SCHEMA_VERSION,
            camera_id: 0,
            sequence: 0,
            capture_time_ns: 0,
            publish_time_ns: 0,
            image_width_px: 0,
            image_height_px: 0,
            keypoint_count: 0,
            reserved: 0,
            bbox: BoundingBox::default(),
            keypoints: [Keypoint::default(); MAX_KEYPOINTS],
        }
    }
}

/// Why a [`KeypointFrame`] was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KeypointFrameError {
    /// `schema_version` is not [`SCHEMA_VERSION`].
    WrongSchemaVersion {
        /// The version the frame carries.
        found: u32,
    },
    /// `keypoint_count` exceeds [`MAX_KEYPOINTS`].
    TooManyKeypoints {
        /// The count the frame carries.
        count: u32,
    },
    /// Image width or height is zero.
    EmptyImage,
    /// `bbox.valid` is neither 0 nor 1.
    BadBoxFlag {
        /// The value found.
        value: u32,
    },
    /// A detected keypoint has a NaN or infinite coordinate or confidence.
    NonFinite {
        /// Keypoint index.
        index: u8,
    },
    /// A detected keypoint lies outside the image.
    OutsideImage {
        /// Keypoint index.
        index: u8,
    },
    /// A detected keypoint's confidence is outside [0, 1].
    ConfidenceOutOfRange {
        /// Keypoint index.
        index: u8,
    },
    /// Published before it was captured.
    PublishedBeforeCapture,
    /// Captured before the previously accepted frame.
    TimeWentBackwards {
        /// Capture time of the previously accepted frame.
        previous_ns: u64,
        /// Capture time of this frame.
        found_ns: u64,
    },
}

impl fmt::Display for KeypointFrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::WrongSchemaVersion { found } => validate::write_wrong_schema_version(f, found),
            Self::TooManyKeypoints { count } => {
                write!(f, "{count} keypoints, at most {MAX_KEYPOINTS}")
            }
            Self::EmptyImage => f.write_str("image width or height is zero"),
            Self::BadBoxFlag { value } => {
                write!(f, "bounding box flag {value}, expected 0 or 1")
            }
            Self::NonFinite { index } => write!(f, "keypoint {index} is not finite"),
            Self::OutsideImage { index } => write!(f, "keypoint {index} lies outside the image"),
            Self::ConfidenceOutOfRange { index } => {
                write!(f, "keypoint {index} has a confidence outside [0, 1]")
            }
            Self::PublishedBeforeCapture => f.write_str(validate::PUBLISHED_BEFORE_CAPTURE),
            Self::TimeWentBackwards {
                previous_ns,
                found_ns,
            } => validate::write_time_went_backwards(f, previous_ns, found_ns),
        }
    }
}

impl core::error::Error for KeypointFrameError {}

validate::header_error!(KeypointFrameError);

impl KeypointFrame {
    /// The meaningful keypoints (`keypoint_count` clamped to [`MAX_KEYPOINTS`]).
    pub fn keypoints(&self) -> &[Keypoint] {
        let count = (self.keypoint_count as usize).min(MAX_KEYPOINTS);
        &self.keypoints[..count]
    }

    /// Checks the frame on its own and against the capture time of the previously accepted
    /// frame (`previous_capture_ns`). Keypoints without the DETECTED flag are not checked:
    /// their coordinates carry no meaning.
    pub fn validate(&self, previous_capture_ns: Option<u64>) -> Result<(), KeypointFrameError> {
        validate::check_schema_version(self.schema_version)?;
        if self.keypoint_count as usize > MAX_KEYPOINTS {
            return Err(KeypointFrameError::TooManyKeypoints {
                count: self.keypoint_count,
            });
        }
        if validate::is_empty_image(self.image_width_px, self.image_height_px) {
            return Err(KeypointFrameError::EmptyImage);
        }
        if !validate::is_flag(self.bbox.valid) {
            return Err(KeypointFrameError::BadBoxFlag {
                value: self.bbox.valid,
            });
        }
        validate::check_times(
            self.capture_time_ns,
            self.publish_time_ns,
            previous_capture_ns,
        )?;
        let width = self.image_width_px as f64;
        let height = self.image_height_px as f64;
        for (i, kp) in self.keypoints().iter().enumerate() {
            if kp.flags & keypoint_flags::DETECTED == 0 {
                continue;
            }
            let index = i as u8;
            if !validate::all_finite([kp.u_px, kp.v_px, f64::from(kp.confidence)]) {
                return Err(KeypointFrameError::NonFinite { index });
            }
            if kp.u_px < 0.0 || kp.v_px < 0.0 || kp.u_px > width || kp.v_px > height {
                return Err(KeypointFrameError::OutsideImage { index });
            }
            if !validate::in_unit_interval(kp.confidence) {
                return Err(KeypointFrameError::ConfidenceOutOfRange { index });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_support::good_frame;

    #[test]
    fn accepts_a_good_frame() {
        assert_eq!(good_frame().validate(Some(999)), Ok(()));
    }

    #[test]
    fn rejects_each_kind_of_bad_frame() {
        let mut f = good_frame();
        f.schema_version = 2;
        assert_eq!(
            f.validate(None),
            Err(KeypointFrameError::WrongSchemaVersion { found: 2 })
        );

        let mut f = good_frame();
        f.keypoint_count = 17;
        assert_eq!(
            f.validate(None),
            Err(KeypointFrameError::TooManyKeypoints { count: 17 })
        );

        let mut f = good_frame();
        f.keypoints[3].u_px = f64::NAN;
        assert_eq!(
            f.validate(None),
            Err(KeypointFrameError::NonFinite { index: 3 })
        );

        let mut f = good_frame();
        f.keypoints[4].confidence = f32::INFINITY;
        assert_eq!(
            f.validate(None),
            Err(KeypointFrameError::NonFinite { index: 4 })
        );

        let mut f = good_frame();
        f.keypoints[5].v_px = 481.0;
        assert_eq!(
            f.validate(None),
            Err(KeypointFrameError::OutsideImage { index: 5 })
        );

        let mut f = good_frame();
        f.keypoints[6].confidence = 1.5;
        assert_eq!(
            f.validate(None),
            Err(KeypointFrameError::ConfidenceOutOfRange { index: 6 })
        );

        let f = good_frame();
        assert_eq!(
            f.validate(Some(1_001)),
            Err(KeypointFrameError::TimeWentBackwards {
                previous_ns: 1_001,
                found_ns: 1_000
            })
        );

        let mut f = good_frame();
        f.publish_time_ns = 10;
        assert_eq!(
            f.validate(None),
            Err(KeypointFrameError::PublishedBeforeCapture)
        );

        let mut f = good_frame();
        f.image_height_px = 0;
        assert_eq!(f.validate(None), Err(KeypointFrameError::EmptyImage));
    }

    #[test]
    fn undetected_keypoints_are_not_checked() {
        let mut f = good_frame();
        f.keypoints[2] = Keypoint {
            u_px: f64::NAN,
            v_px: -5.0,
            confidence: 7.0,
            flags: 0,
        };
        assert_eq!(f.validate(None), Ok(()));
        assert!(!f.keypoints[2].is_usable());
    }

    #[test]
    fn a_box_flag_other_than_0_or_1_is_rejected() {
        let mut f = good_frame();
        f.bbox.valid = 1;
        assert_eq!(f.validate(None), Ok(()));
        f.bbox.valid = 2;
        assert_eq!(
            f.validate(None),
            Err(KeypointFrameError::BadBoxFlag { value: 2 })
        );
    }
}
