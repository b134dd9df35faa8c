//! What every frame source gives: a captured [`Frame`], or a [`SourceError`] saying why it
//! could not. Shared by the OpenCV sources ([`crate::source`]) and the iceoryx2 source
//! ([`crate::shm_source`]), which build on it and not on each other.

use std::path::PathBuf;

use opencv::core::Mat;
use opencv::prelude::*;

/// File extensions read as still images (lower case), by [`crate::source`].
pub const IMAGE_EXTENSIONS: &[&str] = &[
    "png", "jpg", "jpeg", "bmp", "tif", "tiff", "ppm", "pgm", "webp",
];

/// Why a frame source failed.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The path does not exist.
    #[error("frame source {path:?} does not exist")]
    NotFound {
        /// The path given.
        path: PathBuf,
    },
    /// A folder holds no image file.
    #[error("folder {path:?} holds no image ({IMAGE_EXTENSIONS:?})")]
    EmptyFolder {
        /// The folder.
        path: PathBuf,
    },
    /// OpenCV could not read an image file.
    #[error("could not read image {path:?} (missing, unreadable, or not an image)")]
    UnreadableImage {
        /// The file.
        path: PathBuf,
    },
    /// OpenCV could not open a video, camera or stream.
    #[error("OpenCV could not open {what} (check the path, device or stream; for SDP streams the sender must be running)")]
    OpenFailed {
        /// The source, in words.
        what: String,
    },
    /// A frame came back with a layout this crate does not handle.
    #[error("frame from {what} is {channels}-channel depth {depth}; expected 8-bit BGR or gray")]
    UnsupportedFrame {
        /// The source, in words.
        what: String,
        /// Channels in the frame.
        channels: i32,
        /// OpenCV depth code.
        depth: i32,
    },
    /// Listing a folder failed.
    #[error("could not list folder {path:?}: {source}")]
    Io {
        /// The folder.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// An OpenCV call failed.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    /// A live source did not deliver its first frame in time.
    #[error(
        "{what} did not open within {seconds} s (is the camera connected / the stream being sent?)"
    )]
    OpenTimeout {
        /// The source, in words.
        what: String,
        /// The time waited.
        seconds: f64,
    },
    /// An iceoryx2 frame service could not be opened or read.
    #[error("iceoryx2 frame source `{service}`: {reason}")]
    Iceoryx2 {
        /// The service name.
        service: String,
        /// What failed.
        reason: String,
    },
    /// A frame sample failed [`shm_schemas::CameraFrame::validate`]; the source goes on
    /// with the next sample.
    #[error("malformed frame {sequence} on `{service}`: {reason}")]
    MalformedFrame {
        /// The service name.
        service: String,
        /// The sample's sequence number (as it claims).
        sequence: u64,
        /// Why it was refused.
        reason: shm_schemas::CameraFrameError,
    },
    /// The grabber thread of a live source stopped unexpectedly.
    #[error("the grabber thread of {what} died")]
    GrabberDied {
        /// The source, in words.
        what: String,
    },
}

impl SourceError {
    /// True when only this frame is lost and the source can go on (a malformed sample).
    pub fn is_frame_local(&self) -> bool {
        matches!(self, Self::MalformedFrame { .. })
    }
}

/// One captured frame.
#[derive(Debug)]
pub struct Frame {
    /// The image, 8-bit BGR (OpenCV's order), continuous.
    pub image: Mat,
    /// When the frame was handed over by OpenCV, CLOCK_MONOTONIC nanoseconds.
    pub capture_time_ns: u64,
    /// Position in the source, counting from 0 (frames the grabber dropped included).
    pub index: u64,
    /// For video files, the frame's position in the stream, milliseconds (from OpenCV).
    pub stream_time_ms: Option<f64>,
    /// The camera id the source reports (iceoryx2 frames carry one); `None` takes the
    /// pipeline's configured id.
    pub camera_id: Option<u32>,
}

impl Frame {
    /// Image width, pixels.
    pub fn width(&self) -> u32 {
        self.image.cols().max(0) as u32
    }

    /// Image height, pixels.
    pub fn height(&self) -> u32 {
        self.image.rows().max(0) as u32
    }
}
