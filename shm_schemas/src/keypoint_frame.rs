//! The keypoints perception found in one camera frame ([`KeypointFrame`]), its validation
//! ([`KeypointFrame::validate`], [`KeypointFrameError`]), and the rule every receiver takes
//! a frame by ([`KeypointFrame::admit`], [`FrameTimeLimit`], [`FrameRefusal`]).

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

/// The latest capture and publish times a receiver takes a frame with, from its clock
/// reading: a frame stamped later comes from a clock that jumped (or from another clock).
/// Monotonic nanoseconds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameTimeLimit {
    /// A frame captured after this is from the future.
    pub latest_capture_ns: u64,
    /// A frame published after this is from the future.
    pub latest_publish_ns: u64,
}

impl FrameTimeLimit {
    /// No limit: for a receiver that has not read its clock yet (it checks the frame
    /// again when it has).
    pub const NONE: Self = Self {
        latest_capture_ns: u64::MAX,
        latest_publish_ns: u64::MAX,
    };

    /// Neither captured nor published after `now_ns`: the servo host, which reads its
    /// clock after draining the frames, so every frame it took was sent by then.
    pub const fn at(now_ns: u64) -> Self {
        Self {
            latest_capture_ns: now_ns,
            latest_publish_ns: now_ns,
        }
    }

    /// Captured at most `tolerance_ns` after `now_ns`, published whenever: the core, which
    /// refuses a frame from the future by its staleness tolerance and leaves publish times
    /// to its host.
    pub const fn captured_within(now_ns: u64, tolerance_ns: u64) -> Self {
        Self {
            latest_capture_ns: now_ns.saturating_add(tolerance_ns),
            latest_publish_ns: u64::MAX,
        }
    }
}

/// Why a receiver refused a keypoint frame ([`KeypointFrame::admit`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameRefusal {
    /// The frame is invalid on its own or against the previously accepted frame's capture
    /// time ([`KeypointFrame::validate`]).
    Invalid(KeypointFrameError),
    /// Captured after the receiver's [`FrameTimeLimit::latest_capture_ns`].
    CapturedInTheFuture {
        /// The frame's capture time.
        capture_time_ns: u64,
        /// The latest capture time the receiver takes.
        latest_ns: u64,
    },
    /// Published after the receiver's [`FrameTimeLimit::latest_publish_ns`].
    PublishedInTheFuture {
        /// The frame's publish time.
        publish_time_ns: u64,
        /// The latest publish time the receiver takes.
        latest_ns: u64,
    },
}

impl fmt::Display for FrameRefusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Invalid(e) => write!(f, "invalid frame: {e}"),
            Self::CapturedInTheFuture {
                capture_time_ns,
                latest_ns,
            } => write!(
                f,
                "captured at {capture_time_ns} ns, after the latest time taken, {latest_ns} ns"
            ),
            Self::PublishedInTheFuture {
                publish_time_ns,
                latest_ns,
            } => write!(
                f,
                "published at {publish_time_ns} ns, after the latest time taken, {latest_ns} ns"
            ),
        }
    }
}

impl core::error::Error for FrameRefusal {}

impl From<KeypointFrameError> for FrameRefusal {
    fn from(e: KeypointFrameError) -> Self {
        Self::Invalid(e)
    }
}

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

    /// The rule by which a receiver takes a frame: valid on its own and not captured
    /// before the previously accepted frame (`previous_capture_ns`, see
    /// [`validate`](Self::validate)), and stamped within the receiver's clock `limit`. The
    /// receiver keeps the previous accepted capture time (a frame it refused leaves it as
    /// it was).
    pub fn admit(
        &self,
        previous_capture_ns: Option<u64>,
        limit: FrameTimeLimit,
    ) -> Result<(), FrameRefusal> {
        self.validate(previous_capture_ns)?;
        if self.capture_time_ns > limit.latest_capture_ns {
            return Err(FrameRefusal::CapturedInTheFuture {
                capture_time_ns: self.capture_time_ns,
                latest_ns: limit.latest_capture_ns,
            });
        }
        if self.publish_time_ns > limit.latest_publish_ns {
            return Err(FrameRefusal::PublishedInTheFuture {
                publish_time_ns: self.publish_time_ns,
                latest_ns: limit.latest_publish_ns,
            });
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

    #[test]
    fn admission_is_validation_then_the_receivers_clock() {
        // good_frame: captured at 1 000 ns, published at 2 000 ns.
        let f = good_frame();
        assert_eq!(f.admit(None, FrameTimeLimit::NONE), Ok(()));
        assert_eq!(f.admit(Some(1_000), FrameTimeLimit::at(2_000)), Ok(()));
        // The previous accepted capture time: the same time is taken, an earlier one not.
        assert_eq!(
            f.admit(Some(1_001), FrameTimeLimit::NONE),
            Err(FrameRefusal::Invalid(
                KeypointFrameError::TimeWentBackwards {
                    previous_ns: 1_001,
                    found_ns: 1_000
                }
            ))
        );
        // A clock reading before the publish time (the host's limit).
        assert_eq!(
            f.admit(None, FrameTimeLimit::at(1_999)),
            Err(FrameRefusal::PublishedInTheFuture {
                publish_time_ns: 2_000,
                latest_ns: 1_999
            })
        );
        assert_eq!(
            f.admit(None, FrameTimeLimit::at(999)),
            Err(FrameRefusal::CapturedInTheFuture {
                capture_time_ns: 1_000,
                latest_ns: 999
            })
        );
        // The core's limit: the capture time within the tolerance, any publish time.
        assert_eq!(
            f.admit(None, FrameTimeLimit::captured_within(500, 500)),
            Ok(())
        );
        assert_eq!(
            f.admit(None, FrameTimeLimit::captured_within(499, 500)),
            Err(FrameRefusal::CapturedInTheFuture {
                capture_time_ns: 1_000,
                latest_ns: 999
            })
        );
        assert_eq!(
            FrameTimeLimit::captured_within(u64::MAX - 1, 10).latest_capture_ns,
            u64::MAX
        );
        // An invalid frame is refused whatever the clock says, with the frame's reason.
        let mut bad = good_frame();
        bad.keypoints[3].u_px = f64::NAN;
        assert_eq!(
            bad.admit(None, FrameTimeLimit::NONE),
            Err(FrameRefusal::Invalid(KeypointFrameError::NonFinite {
                index: 3
            }))
        );
    }

    #[test]
    fn a_refusal_says_why() {
        extern crate std;
        use std::string::ToString;
        let f = good_frame();
        let text = |r: Result<(), FrameRefusal>| r.unwrap_err().to_string();
        assert_eq!(
            text(f.admit(None, FrameTimeLimit::at(1_500))),
            "published at 2000 ns, after the latest time taken, 1500 ns"
        );
        assert_eq!(
            text(f.admit(None, FrameTimeLimit::at(500))),
            "captured at 1000 ns, after the latest time taken, 500 ns"
        );
        assert!(text(f.admit(Some(5_000), FrameTimeLimit::NONE)).starts_with("invalid frame: "));
    }
}
