//! One camera image in shared memory ([`CameraFrame`]): its size limits
//! ([`FRAME_CAPACITY_BYTES`] and the constants it is made of), its [`pixel_format`]
//! values, and its validation ([`CameraFrame::validate`], [`CameraFrameError`]).

use core::fmt;

use crate::derives::*;
use crate::validate;
use crate::SCHEMA_VERSION;

/// Largest image width a [`CameraFrame`] holds, pixels (a Bebop 2 frame).
pub const FRAME_MAX_WIDTH_PX: u32 = 856;
/// Largest image height a [`CameraFrame`] holds, pixels (a Bebop 2 frame).
pub const FRAME_MAX_HEIGHT_PX: u32 = 480;
/// Bytes per pixel of [`pixel_format::RGB8`].
pub const RGB8_BYTES_PER_PX: u32 = 3;
/// Pixel bytes in a [`CameraFrame`]: one 856 x 480 RGB8 image.
pub const FRAME_CAPACITY_BYTES: usize =
    (FRAME_MAX_WIDTH_PX * FRAME_MAX_HEIGHT_PX * RGB8_BYTES_PER_PX) as usize;

/// Values of [`CameraFrame::pixel_format`]. 0 names no format (a zeroed sample is refused).
pub mod pixel_format {
    /// 8 bits per channel, red, green, blue, interleaved, rows top to bottom.
    pub const RGB8: u32 = 1;

    /// Readable name of a raw value (`"unknown"` for any other).
    pub const fn name_of(code: u32) -> &'static str {
        match code {
            RGB8 => "RGB8",
            _ => "unknown",
        }
    }
}

/// One camera image with its capture time: an 856 x 480 RGB8 frame of the Bebop 2 (or a
/// smaller image in the first `stride_bytes * height_px` bytes of `pixels`).
///
/// 1.2 MB: build it in place (in a loaned iceoryx2 sample, or on the heap), never on the
/// stack. Readers call [`CameraFrame::validate`] before touching the pixels.
#[repr(C)]
#[derive(Clone, Copy, PartialEq, Pod, Zeroable)]
#[cfg_attr(
    feature = "iceoryx2",
    derive(iceoryx2::prelude::ZeroCopySend),
    type_name("crossvs/CameraFrame/v1")
)]
pub struct CameraFrame {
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
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Bytes from the start of one row to the start of the next (at least
    /// `width_px * 3` for RGB8).
    pub stride_bytes: u32,
    /// A [`pixel_format`] value.
    pub pixel_format: u32,
    /// Row `j` starts at byte `j * stride_bytes`.
    pub pixels: [u8; FRAME_CAPACITY_BYTES],
}

// Not derived: a derived Debug would print 1.2 million numbers.
impl fmt::Debug for CameraFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("CameraFrame")
            .field("schema_version", &self.schema_version)
            .field("camera_id", &self.camera_id)
            .field("sequence", &self.sequence)
            .field("capture_time_ns", &self.capture_time_ns)
            .field("publish_time_ns", &self.publish_time_ns)
            .field("width_px", &self.width_px)
            .field("height_px", &self.height_px)
            .field("stride_bytes", &self.stride_bytes)
            .field("pixel_format", &pixel_format::name_of(self.pixel_format))
            .finish_non_exhaustive()
    }
}

/// Why a [`CameraFrame`] was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CameraFrameError {
    /// `schema_version` is not [`SCHEMA_VERSION`].
    WrongSchemaVersion {
        /// The version the frame carries.
        found: u32,
    },
    /// `pixel_format` names no [`pixel_format`].
    UnknownPixelFormat {
        /// The value found.
        value: u32,
    },
    /// Width or height is zero.
    EmptyImage {
        /// Width, pixels.
        width_px: u32,
        /// Height, pixels.
        height_px: u32,
    },
    /// A row is longer than the stride.
    StrideTooSmall {
        /// The stride the frame carries, bytes.
        stride_bytes: u32,
        /// Bytes of one row of pixels.
        row_bytes: u64,
    },
    /// The image needs more bytes than [`FRAME_CAPACITY_BYTES`].
    TooLarge {
        /// Width, pixels.
        width_px: u32,
        /// Height, pixels.
        height_px: u32,
        /// Stride, bytes.
        stride_bytes: u32,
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

impl fmt::Display for CameraFrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::WrongSchemaVersion { found } => validate::write_wrong_schema_version(f, found),
            Self::UnknownPixelFormat { value } => write!(
                f,
                "unknown pixel format {value} (expected {} = RGB8)",
                pixel_format::RGB8
            ),
            Self::EmptyImage {
                width_px,
                height_px,
            } => write!(f, "empty image ({width_px} x {height_px} px)"),
            Self::StrideTooSmall {
                stride_bytes,
                row_bytes,
            } => write!(
                f,
                "stride {stride_bytes} bytes is shorter than a row ({row_bytes} bytes)"
            ),
            Self::TooLarge {
                width_px,
                height_px,
                stride_bytes,
            } => write!(
                f,
                "a {width_px} x {height_px} px image with a {stride_bytes}-byte stride does not \
                 fit the frame's {FRAME_CAPACITY_BYTES} bytes ({FRAME_MAX_WIDTH_PX} x \
                 {FRAME_MAX_HEIGHT_PX} RGB8)"
            ),
            Self::PublishedBeforeCapture => f.write_str(validate::PUBLISHED_BEFORE_CAPTURE),
            Self::TimeWentBackwards {
                previous_ns,
                found_ns,
            } => validate::write_time_went_backwards(f, previous_ns, found_ns),
        }
    }
}

impl core::error::Error for CameraFrameError {}

validate::header_error!(CameraFrameError);

impl CameraFrame {
    /// Sets the header for a tightly packed RGB8 image of `width_px x height_px` (schema
    /// version, pixel format, size, stride `width_px * 3`); the pixels are left as they are.
    pub fn set_rgb8_layout(
        &mut self,
        width_px: u32,
        height_px: u32,
    ) -> Result<(), CameraFrameError> {
        let stride = u64::from(width_px) * u64::from(RGB8_BYTES_PER_PX);
        self.schema_version = SCHEMA_VERSION;
        self.pixel_format = pixel_format::RGB8;
        self.width_px = width_px;
        self.height_px = height_px;
        self.stride_bytes = u32::try_from(stride).unwrap_or(u32::MAX);
        self.check_layout()
    }

    /// The bytes of the image (`stride_bytes * height_px` from the start of `pixels`,
    /// clamped to the capacity; meaningful once [`CameraFrame::validate`] passed).
    pub fn image_bytes(&self) -> &[u8] {
        &self.pixels[..self.image_len()]
    }

    /// The bytes of the image, to write (see [`CameraFrame::image_bytes`]).
    pub fn image_bytes_mut(&mut self) -> &mut [u8] {
        let len = self.image_len();
        &mut self.pixels[..len]
    }

    fn image_len(&self) -> usize {
        let len = u64::from(self.stride_bytes) * u64::from(self.height_px);
        (len.min(FRAME_CAPACITY_BYTES as u64)) as usize
    }

    /// The layout checks of [`CameraFrame::validate`] (format, size, stride, capacity).
    fn check_layout(&self) -> Result<(), CameraFrameError> {
        if self.pixel_format != pixel_format::RGB8 {
            return Err(CameraFrameError::UnknownPixelFormat {
                value: self.pixel_format,
            });
        }
        if validate::is_empty_image(self.width_px, self.height_px) {
            return Err(CameraFrameError::EmptyImage {
                width_px: self.width_px,
                height_px: self.height_px,
            });
        }
        let row_bytes = u64::from(self.width_px) * u64::from(RGB8_BYTES_PER_PX);
        if u64::from(self.stride_bytes) < row_bytes {
            return Err(CameraFrameError::StrideTooSmall {
                stride_bytes: self.stride_bytes,
                row_bytes,
            });
        }
        if u64::from(self.stride_bytes) * u64::from(self.height_px) > FRAME_CAPACITY_BYTES as u64 {
            return Err(CameraFrameError::TooLarge {
                width_px: self.width_px,
                height_px: self.height_px,
                stride_bytes: self.stride_bytes,
            });
        }
        Ok(())
    }

    /// Checks the header on its own and against the capture time of the previously accepted
    /// frame (`previous_capture_ns`): schema version, a known pixel format, a non-empty
    /// image whose rows fit the stride and whose stride times height fits the capacity,
    /// publish time not before capture time, capture time not going backwards. Any pixel
    /// values are valid.
    pub fn validate(&self, previous_capture_ns: Option<u64>) -> Result<(), CameraFrameError> {
        validate::check_schema_version(self.schema_version)?;
        self.check_layout()?;
        validate::check_times(
            self.capture_time_ns,
            self.publish_time_ns,
            previous_capture_ns,
        )
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::test_support::garbage;
    use core::mem::{align_of, offset_of, size_of};
    use std::string::ToString;

    /// A zeroed frame on the heap (1.2 MB: not on a test thread's stack), aligned as a
    /// frame in shared memory is.
    fn heap_frame() -> std::vec::Vec<u64> {
        std::vec![0u64; size_of::<CameraFrame>() / 8]
    }

    fn as_frame(words: &mut [u64]) -> &mut CameraFrame {
        bytemuck::from_bytes_mut(bytemuck::cast_slice_mut(words))
    }

    #[test]
    fn camera_frame_layout_is_fixed() {
        assert_eq!(FRAME_CAPACITY_BYTES, 856 * 480 * 3);
        assert_eq!(offset_of!(CameraFrame, sequence), 8);
        assert_eq!(offset_of!(CameraFrame, capture_time_ns), 16);
        assert_eq!(offset_of!(CameraFrame, publish_time_ns), 24);
        assert_eq!(offset_of!(CameraFrame, width_px), 32);
        assert_eq!(offset_of!(CameraFrame, stride_bytes), 40);
        assert_eq!(offset_of!(CameraFrame, pixel_format), 44);
        assert_eq!(offset_of!(CameraFrame, pixels), 48);
        assert_eq!(size_of::<CameraFrame>(), 48 + FRAME_CAPACITY_BYTES);
        assert_eq!(align_of::<CameraFrame>(), 8);
        assert_eq!(size_of::<CameraFrame>() % 8, 0);
    }

    #[test]
    fn a_zeroed_camera_frame_is_refused_and_a_described_one_accepted() {
        let mut words = heap_frame();
        let f = as_frame(&mut words);
        assert_eq!(
            f.validate(None),
            Err(CameraFrameError::WrongSchemaVersion { found: 0 })
        );
        f.set_rgb8_layout(856, 480).unwrap();
        assert_eq!(f.stride_bytes, 856 * 3);
        assert_eq!(f.image_bytes().len(), FRAME_CAPACITY_BYTES);
        f.capture_time_ns = 10;
        f.publish_time_ns = 12;
        assert_eq!(f.validate(Some(10)), Ok(()));
        f.set_rgb8_layout(640, 368).unwrap();
        assert_eq!(f.image_bytes_mut().len(), 640 * 368 * 3);
        assert_eq!(f.validate(None), Ok(()));
        assert_eq!(
            f.set_rgb8_layout(857, 480),
            Err(CameraFrameError::TooLarge {
                width_px: 857,
                height_px: 480,
                stride_bytes: 857 * 3
            })
        );
        let text = std::format!("{f:?}");
        assert!(text.contains("RGB8") && text.len() < 400, "{text}");
    }

    #[test]
    fn rejects_each_kind_of_malformed_camera_frame() {
        let mut words = heap_frame();
        let good = |f: &mut CameraFrame| {
            f.set_rgb8_layout(856, 480).unwrap();
            f.capture_time_ns = 1_000;
            f.publish_time_ns = 2_000;
        };
        type Case = (fn(&mut CameraFrame), CameraFrameError, &'static str);
        let cases: [Case; 8] = [
            (
                |f| f.schema_version = 2,
                CameraFrameError::WrongSchemaVersion { found: 2 },
                "schema version 2, expected 1",
            ),
            (
                |f| f.pixel_format = 7,
                CameraFrameError::UnknownPixelFormat { value: 7 },
                "unknown pixel format 7 (expected 1 = RGB8)",
            ),
            (
                |f| f.width_px = 0,
                CameraFrameError::EmptyImage {
                    width_px: 0,
                    height_px: 480,
                },
                "empty image (0 x 480 px)",
            ),
            (
                |f| f.stride_bytes = 856 * 3 - 1,
                CameraFrameError::StrideTooSmall {
                    stride_bytes: 2567,
                    row_bytes: 2568,
                },
                "stride 2567 bytes is shorter than a row (2568 bytes)",
            ),
            (
                |f| f.height_px = 481,
                CameraFrameError::TooLarge {
                    width_px: 856,
                    height_px: 481,
                    stride_bytes: 2568,
                },
                "a 856 x 481 px image with a 2568-byte stride does not fit the frame's 1232640 bytes (856 x 480 RGB8)",
            ),
            (
                // u32::MAX x u32::MAX would overflow 32 or 64 bits if multiplied naively
                |f| {
                    f.width_px = u32::MAX;
                    f.height_px = u32::MAX;
                    f.stride_bytes = u32::MAX;
                },
                CameraFrameError::StrideTooSmall {
                    stride_bytes: u32::MAX,
                    row_bytes: u64::from(u32::MAX) * 3,
                },
                "stride 4294967295 bytes is shorter than a row (12884901885 bytes)",
            ),
            (
                |f| f.publish_time_ns = 999,
                CameraFrameError::PublishedBeforeCapture,
                "published before it was captured",
            ),
            (
                |f| f.capture_time_ns = 500,
                CameraFrameError::TimeWentBackwards {
                    previous_ns: 900,
                    found_ns: 500,
                },
                "capture time 500 ns is before the previous frame's 900 ns",
            ),
        ];
        for (spoil, error, message) in cases {
            let f = as_frame(&mut words);
            good(f);
            assert_eq!(f.validate(Some(900)), Ok(()));
            spoil(f);
            assert_eq!(f.validate(Some(900)), Err(error));
            assert_eq!(error.to_string(), message);
            // an oversized header never makes the reader index past the pixels
            assert!(f.image_bytes().len() <= FRAME_CAPACITY_BYTES);
        }
    }

    #[test]
    fn any_camera_frame_header_gets_a_verdict() {
        let mut words = heap_frame();
        for seed in 0..500u64 {
            let f = as_frame(&mut words);
            let header: [u8; 48] = garbage(seed);
            bytemuck::bytes_of_mut(f)[..48].copy_from_slice(&header);
            if seed % 3 == 0 {
                f.schema_version = SCHEMA_VERSION;
                f.pixel_format = pixel_format::RGB8;
            }
            if f.validate(None).is_ok() {
                let rows = f.image_bytes().len() / f.stride_bytes as usize;
                assert_eq!(rows, f.height_px as usize);
            }
            let _ = f.image_bytes_mut();
        }
    }
}
