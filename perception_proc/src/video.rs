//! A video of what perception saw: every processed frame with its detected keypoints and
//! the box its crop came from drawn on it, as an MJPG AVI (OpenCV's own writer, so it needs
//! no FFmpeg encoder). Written after the frame's keypoints are published, so it never
//! delays them.

use std::path::{Path, PathBuf};

use opencv::core::{Mat, Point, Rect, Scalar, Size};
use opencv::prelude::*;
use opencv::{imgproc, videoio};

use crate::frame::Frame;
use crate::pipeline::{BoxSource, FrameResult};

/// Why the annotated video could not be written.
#[derive(Debug, thiserror::Error)]
pub enum VideoError {
    /// The writer could not be opened or refused a frame.
    #[error("annotated video {path:?}: {reason}")]
    Write {
        /// The video file.
        path: PathBuf,
        /// What OpenCV said.
        reason: String,
    },
}

/// An MJPG AVI of annotated frames, opened at the first frame's size.
pub struct AnnotatedVideo {
    path: PathBuf,
    fps: f64,
    writer: Option<(videoio::VideoWriter, Size)>,
    frames: u64,
}

impl AnnotatedVideo {
    /// A video at `path` with `fps` frames per second (the file is created at the first frame).
    pub fn new(path: &Path, fps: f64) -> Self {
        Self {
            path: path.to_path_buf(),
            fps: if fps.is_finite() && fps > 0.0 {
                fps
            } else {
                10.0
            },
            writer: None,
            frames: 0,
        }
    }

    /// Frames written so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    fn error(&self, reason: impl std::fmt::Display) -> VideoError {
        VideoError::Write {
            path: self.path.clone(),
            reason: reason.to_string(),
        }
    }

    /// Draws the result on a copy of the frame and appends it. A frame of another size than
    /// the first is refused (a video has one size).
    pub fn write(&mut self, frame: &Frame, result: &FrameResult) -> Result<(), VideoError> {
        let size = Size::new(frame.width() as i32, frame.height() as i32);
        if self.writer.is_none() {
            let fourcc =
                videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').map_err(|e| self.error(e))?;
            let path = self
                .path
                .to_str()
                .ok_or_else(|| self.error("non-UTF-8 path"))?;
            let writer = videoio::VideoWriter::new(path, fourcc, self.fps, size, true)
                .map_err(|e| self.error(e))?;
            if !writer.is_opened().map_err(|e| self.error(e))? {
                return Err(self.error("OpenCV cannot open an MJPG writer there"));
            }
            self.writer = Some((writer, size));
        }
        let mut image = frame.image.try_clone().map_err(|e| self.error(e))?;
        annotate(&mut image, result).map_err(|e| self.error(e))?;
        let Some((writer, first_size)) = self.writer.as_mut() else {
            return Err(self.error("writer not open"));
        };
        if *first_size != size {
            let reason = format!(
                "frame {}x{} after frames of {}x{}",
                size.width, size.height, first_size.width, first_size.height
            );
            return Err(self.error(reason));
        }
        writer.write(&image).map_err(|e| VideoError::Write {
            path: self.path.clone(),
            reason: e.to_string(),
        })?;
        self.frames += 1;
        Ok(())
    }

    /// Finishes the file (also done on drop).
    pub fn finish(&mut self) -> Result<(), VideoError> {
        if let Some((mut writer, _)) = self.writer.take() {
            writer.release().map_err(|e| self.error(e))?;
        }
        Ok(())
    }
}

impl Drop for AnnotatedVideo {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

/// Draws the crop's box (yellow: tracking, cyan: detector, none for the full frame) and
/// every usable keypoint (green dot with its index; left-side keypoints ringed white).
pub fn annotate(image: &mut Mat, result: &FrameResult) -> opencv::Result<()> {
    let colour = match result.box_source {
        BoxSource::Tracking => Some(Scalar::new(0.0, 220.0, 255.0, 0.0)),
        BoxSource::Detector => Some(Scalar::new(255.0, 220.0, 0.0, 0.0)),
        BoxSource::FullFrame => None,
    };
    if let Some(colour) = colour {
        let b = result.bbox;
        let rect = Rect::new(
            b.x_min as i32,
            b.y_min as i32,
            (b.x_max - b.x_min).max(1.0) as i32,
            (b.y_max - b.y_min).max(1.0) as i32,
        );
        imgproc::rectangle(image, rect, colour, 1, imgproc::LINE_8, 0)?;
    }
    for (index, k) in result.frame.keypoints().iter().enumerate() {
        if !k.is_usable() {
            continue;
        }
        let p = Point::new(k.u_px.round() as i32, k.v_px.round() as i32);
        // the loader admits only the car's keypoints in firmware_core's order, whose even
        // indices are the left side
        if index % 2 == 0 {
            imgproc::circle(image, p, 6, Scalar::all(255.0), 1, imgproc::LINE_AA, 0)?;
        }
        imgproc::circle(
            image,
            p,
            3,
            Scalar::new(0.0, 255.0, 0.0, 0.0),
            -1,
            imgproc::LINE_AA,
            0,
        )?;
        imgproc::put_text(
            image,
            &index.to_string(),
            Point::new(p.x + 5, p.y - 5),
            imgproc::FONT_HERSHEY_SIMPLEX,
            0.35,
            Scalar::new(0.0, 255.0, 0.0, 0.0),
            1,
            imgproc::LINE_AA,
            false,
        )?;
    }
    Ok(())
}
