//! The frame log (`crossvs-perception run --log-frames FILE.mcap`): every processed frame
//! as a JPEG `foxglove.CompressedImage` and its keypoints as `foxglove.ImageAnnotations`,
//! in an MCAP file that opens in Foxglove beside the servo's flight log.
//!
//! The servo never sees pixels, so the images are logged where they are: here. Both
//! messages of a frame carry its capture time (CLOCK_MONOTONIC, the time base of the
//! flight log, whose keypoint annotations of the same frame carry the same stamp) as
//! `timestamp` and MCAP `log_time`. Like the flight log, the file is created with `O_EXCL`
//! (never overwritten) and unchunked, flushed after every frame: a log cut by a crash
//! keeps every frame before the cut.
//!
//! A frame is logged after its keypoints were published, so the log adds nothing to the
//! capture-to-publish latency; the JPEG encoding takes the loop's time between frames.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use crossvs_foxglove::{messages, schemas, MESSAGE_ENCODING, SCHEMA_ENCODING};
use opencv::core::{Mat, Vector};
use opencv::imgcodecs;
use shm_schemas::KeypointFrame;

/// Topic of the camera images.
pub const IMAGE_TOPIC: &str = "crossvs/camera/image";
/// Topic of the keypoints detected on them.
pub const KEYPOINTS_TOPIC: &str = "crossvs/camera/keypoints";
/// The images' frame id (the camera's optical frame, as in the flight log's transforms).
pub const CAMERA_FRAME: &str = "camera";
/// JPEG quality, 0..=100.
pub const JPEG_QUALITY: i32 = 85;

/// Why the frame log failed.
#[derive(Debug, thiserror::Error)]
pub enum FrameLogError {
    /// The file could not be created (one is already at the path: a log is never
    /// overwritten; or the file system refused).
    #[error("frame log {path}: {source}")]
    Create {
        /// The file.
        path: PathBuf,
        /// Why.
        source: crossvs_log::file::NewFileError,
    },
    /// File I/O.
    #[error("frame log {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The MCAP library.
    #[error("frame log {path}: MCAP: {source}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The MCAP error.
        source: mcap::McapError,
    },
    /// OpenCV could not encode the image.
    #[error("frame log {path}: JPEG encoding failed: {reason}")]
    Encode {
        /// The file.
        path: PathBuf,
        /// OpenCV's message.
        reason: String,
    },
}

/// An open frame log.
pub struct FrameLog {
    writer: mcap::Writer<BufWriter<File>>,
    image_channel: u16,
    keypoints_channel: u16,
    path: PathBuf,
    frames: u64,
    jpeg: Vector<u8>,
    params: Vector<i32>,
}

impl FrameLog {
    /// Creates the file (refusing one that exists) and its channels.
    pub fn create(path: &Path) -> Result<Self, FrameLogError> {
        let file = crossvs_log::file::create_new(path).map_err(|source| FrameLogError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        let m = |source| FrameLogError::Mcap {
            path: path.to_path_buf(),
            source,
        };
        let mut writer = crossvs_foxglove::log_write_options()
            .create(BufWriter::new(file))
            .map_err(m)?;
        let mut channel = |schema: schemas::Schema, topic: &str| {
            let id = writer.add_schema(schema.name, SCHEMA_ENCODING, schema.json.as_bytes())?;
            writer.add_channel(id, topic, MESSAGE_ENCODING, &BTreeMap::new())
        };
        let image_channel = channel(schemas::COMPRESSED_IMAGE, IMAGE_TOPIC).map_err(m)?;
        let keypoints_channel = channel(schemas::IMAGE_ANNOTATIONS, KEYPOINTS_TOPIC).map_err(m)?;
        writer.flush().map_err(m)?;
        Ok(Self {
            writer,
            image_channel,
            keypoints_channel,
            path: path.to_path_buf(),
            frames: 0,
            jpeg: Vector::new(),
            params: Vector::from_slice(&[imgcodecs::IMWRITE_JPEG_QUALITY, JPEG_QUALITY]),
        })
    }

    /// Logs one frame: `image` (8-bit BGR) and the keypoints published for it, both at its
    /// capture time; on the file when this returns.
    pub fn write(&mut self, image: &Mat, frame: &KeypointFrame) -> Result<(), FrameLogError> {
        let encoded = imgcodecs::imencode(".jpg", image, &mut self.jpeg, &self.params);
        if !encoded.map_err(|e| self.encode_error(e.to_string()))? {
            return Err(self.encode_error("imencode returned false".into()));
        }
        let t = frame.capture_time_ns;
        let image_json =
            messages::compressed_image(t, CAMERA_FRAME, "jpeg", self.jpeg.as_slice()).to_string();
        let keypoints_json = messages::keypoint_annotations(frame).to_string();
        let m = |source| FrameLogError::Mcap {
            path: self.path.clone(),
            source,
        };
        for (channel, json) in [
            (self.image_channel, image_json),
            (self.keypoints_channel, keypoints_json),
        ] {
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: frame.sequence as u32,
                log_time: t,
                publish_time: frame.publish_time_ns.max(t),
            };
            self.writer
                .write_to_known_channel(&header, json.as_bytes())
                .map_err(m)?;
        }
        self.writer.flush().map_err(m)?;
        self.frames += 1;
        Ok(())
    }

    fn encode_error(&self, reason: String) -> FrameLogError {
        FrameLogError::Encode {
            path: self.path.clone(),
            reason,
        }
    }

    /// Frames logged so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes the summary and footer, syncs the file; returns the frames logged.
    pub fn finish(mut self) -> Result<u64, FrameLogError> {
        let path = self.path.clone();
        self.writer.finish().map_err(|source| FrameLogError::Mcap {
            path: path.clone(),
            source,
        })?;
        let io = |source| FrameLogError::Io {
            path: path.clone(),
            source,
        };
        let file = self
            .writer
            .into_inner()
            .into_inner()
            .map_err(|e| io(e.into_error()))?;
        file.sync_all().map_err(io)?;
        Ok(self.frames)
    }
}
