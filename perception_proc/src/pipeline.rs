//! One frame through the perception pipeline: car box, crop, keypoint model, decoding, into
//! a [`KeypointFrame`].
//!
//! The car box comes from the detector when one is configured and finds a car; otherwise
//! from the previous frame's keypoints (tracking: the box around the usable keypoints,
//! grown by `track_expand`, when at least `min_track_keypoints` were usable); otherwise the
//! full frame. The frame's `bbox` field is set (valid = 1) only for a detector box.

use opencv::prelude::*;
use shm_schemas::{
    keypoint_flags, BoundingBox, Keypoint, KeypointFrame, MAX_KEYPOINTS, SCHEMA_VERSION,
};

use crate::detector::Detector;
use crate::frame::Frame;
use crate::geometry::{BoxPx, CropTransform};
use crate::keypoint::{Heatmaps, KeypointModel};
use crate::model::ModelError;
use crossvs_clock::monotonic_ns;

/// The default confidence threshold for one inference per crop. Calibrated for the
/// shipped model on its data set's validation split (400 images, 4-15 m): at 0.2, 95.1 % of
/// the visible keypoints are at or over it and 96.0 % of the occluded ones under it (0.3:
/// 93.5 % and 97.5 %).
pub const DEFAULT_CONFIDENCE_THRESHOLD: f32 = 0.2;

/// The default confidence threshold with the flip test (its averaged heatmaps peak lower
/// where the two inferences disagree). Calibrated the same way: at 0.15, 96.0 % of the
/// visible keypoints are at or over it and 95.7 % of the occluded ones under it (0.2: 95.0 %
/// and 96.8 %; 0.1: 97.0 % and 93.4 %).
pub const FLIP_TEST_CONFIDENCE_THRESHOLD: f32 = 0.15;

/// The calibrated default threshold with or without the flip test.
pub fn default_confidence_threshold(flip_test: bool) -> f32 {
    if flip_test {
        FLIP_TEST_CONFIDENCE_THRESHOLD
    } else {
        DEFAULT_CONFIDENCE_THRESHOLD
    }
}

/// Pipeline settings.
#[derive(Clone, Debug, PartialEq)]
pub struct PipelineConfig {
    /// Keypoints whose confidence (heatmap peak) is below this get `LOW_CONFIDENCE`; in `[0, 1]`.
    pub confidence_threshold: f32,
    /// Use the previous frame's keypoints for the box when there is no detector box.
    pub tracking: bool,
    /// Usable keypoints the previous frame needs for tracking (at least 2).
    pub min_track_keypoints: usize,
    /// Growth of the keypoints' bounding box for tracking (the crop margin applies on top).
    pub track_expand: f64,
    /// Written into every frame's `camera_id` (unless the frame's source reports its own).
    pub camera_id: u32,
    /// A still image's keypoints are the median over crops of its box shifted by fractions
    /// of a heatmap cell and scaled ([`STILL_CROPS`]): one image is all a desired view
    /// has, and a single crop's sub-cell error is partly a function of where the cell grid
    /// falls.
    pub still_crops: bool,
}

/// The crops of a still image with [`PipelineConfig::still_crops`]: box shift in heatmap
/// cells (x, y) and box scale; the first is the box itself. Mostly at scale 1, the scale
/// of a live frame's crop: a wider spread of scales is closer to the truth but flies worse
/// (perception_proc/README.md).
pub const STILL_CROPS: [(f64, f64, f64); 11] = [
    (0.0, 0.0, 1.0),
    (-1.0 / 3.0, -1.0 / 3.0, 1.0),
    (0.0, -1.0 / 3.0, 1.0),
    (1.0 / 3.0, -1.0 / 3.0, 1.0),
    (-1.0 / 3.0, 0.0, 1.0),
    (1.0 / 3.0, 0.0, 1.0),
    (-1.0 / 3.0, 1.0 / 3.0, 1.0),
    (0.0, 1.0 / 3.0, 1.0),
    (1.0 / 3.0, 1.0 / 3.0, 1.0),
    (0.0, 0.0, 0.93),
    (0.0, 0.0, 1.07),
];

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            confidence_threshold: DEFAULT_CONFIDENCE_THRESHOLD,
            tracking: true,
            min_track_keypoints: 4,
            track_expand: 1.1,
            camera_id: 0,
            still_crops: true,
        }
    }
}

/// Why a frame could not be processed.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// A model failed.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The frame is empty or not 8-bit BGR.
    #[error("frame {index} is empty or not 8-bit 3-channel ({width}x{height})")]
    BadFrame {
        /// Frame index.
        index: u64,
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// The settings are out of range.
    #[error("invalid pipeline setting: {0}")]
    Config(String),
}

/// Where the crop's box came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BoxSource {
    /// The detector's best car.
    Detector,
    /// The previous frame's keypoints.
    Tracking,
    /// The whole frame.
    FullFrame,
}

/// Time spent in each stage of one frame, nanoseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StageTimes {
    /// Detector (letterbox, inference, NMS); 0 without a detector.
    pub detect_ns: u64,
    /// Crop warp and normalisation.
    pub preprocess_ns: u64,
    /// Keypoint model inference.
    pub inference_ns: u64,
    /// Heatmap decoding and mapping back to the image.
    pub decode_ns: u64,
}

impl StageTimes {
    /// The stage-by-stage sum of two passes over one frame.
    pub fn plus(&self, other: &StageTimes) -> StageTimes {
        StageTimes {
            detect_ns: self.detect_ns.saturating_add(other.detect_ns),
            preprocess_ns: self.preprocess_ns.saturating_add(other.preprocess_ns),
            inference_ns: self.inference_ns.saturating_add(other.inference_ns),
            decode_ns: self.decode_ns.saturating_add(other.decode_ns),
        }
    }
}

/// The result of one frame.
#[derive(Clone, Debug)]
pub struct FrameResult {
    /// The message to publish (`sequence` and `publish_time_ns` are filled in by the publisher).
    pub frame: KeypointFrame,
    /// Where the box came from.
    pub box_source: BoxSource,
    /// The box used.
    pub bbox: BoxPx,
    /// The crop transform used.
    pub crop: CropTransform,
    /// Stage timings (of every pass: [`Perception::process_still`] adds both).
    pub times: StageTimes,
    /// Keypoint-model passes over the frame: 1 for a tracked frame; for a still, 2 when it
    /// needed a second pass on the crop of the first pass's keypoints, plus the
    /// [`STILL_CROPS`] after the first when they are on.
    pub passes: u32,
    /// The raw heatmaps (for inspection and tests).
    pub heatmaps: Heatmaps,
}

/// Median of finite values (NaN when there are none).
fn median(values: impl Iterator<Item = f64>) -> f64 {
    let mut v: Vec<f64> = values.filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

/// The perception pipeline.
#[derive(Debug)]
pub struct Perception {
    keypoints: KeypointModel,
    detector: Option<Detector>,
    config: PipelineConfig,
    previous: Option<(Vec<Keypoint>, u32, u32)>,
}

impl Perception {
    /// Builds the pipeline; checks the settings.
    pub fn new(
        keypoints: KeypointModel,
        detector: Option<Detector>,
        config: PipelineConfig,
    ) -> Result<Self, PipelineError> {
        if !(0.0..=1.0).contains(&config.confidence_threshold) {
            return Err(PipelineError::Config(format!(
                "confidence threshold {} is outside [0, 1]",
                config.confidence_threshold
            )));
        }
        if config.min_track_keypoints < 2 {
            return Err(PipelineError::Config(
                "min_track_keypoints must be at least 2".into(),
            ));
        }
        if !(config.track_expand >= 1.0 && config.track_expand.is_finite()) {
            return Err(PipelineError::Config(format!(
                "track_expand {} must be finite and at least 1",
                config.track_expand
            )));
        }
        Ok(Self {
            keypoints,
            detector,
            config,
            previous: None,
        })
    }

    /// The keypoint model.
    pub fn keypoint_model(&self) -> &KeypointModel {
        &self.keypoints
    }

    /// The settings.
    pub fn config(&self) -> &PipelineConfig {
        &self.config
    }

    /// Forgets the previous frame (the next frame without a detector box uses the full frame).
    pub fn reset_tracking(&mut self) {
        self.previous = None;
    }

    /// The tracking box from the previous frame, if it qualifies.
    fn tracking_box(&self, width: u32, height: u32) -> Option<BoxPx> {
        let (kps, pw, ph) = self.previous.as_ref()?;
        if (*pw, *ph) != (width, height) {
            return None;
        }
        let usable: Vec<&Keypoint> = kps.iter().filter(|k| k.is_usable()).collect();
        if usable.len() < self.config.min_track_keypoints {
            return None;
        }
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for k in usable {
            x0 = x0.min(k.u_px);
            y0 = y0.min(k.v_px);
            x1 = x1.max(k.u_px);
            y1 = y1.max(k.v_px);
        }
        // Keypoints lie on the car; a degenerate spread (all in a line) still needs a box.
        let side = (x1 - x0).max(y1 - y0).max(8.0);
        let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
        let w = (x1 - x0).max(0.25 * side) * self.config.track_expand;
        let h = (y1 - y0).max(0.25 * side) * self.config.track_expand;
        let b = BoxPx {
            x_min: cx - 0.5 * w,
            y_min: cy - 0.5 * h,
            x_max: cx + 0.5 * w,
            y_max: cy + 0.5 * h,
        };
        b.is_valid().then_some(b)
    }

    /// Runs one still image with no history (the desired view). Without a detector box the
    /// first pass sees the letterboxed frame, where a car 15 m away is a few dozen input
    /// pixels wide; the box of its keypoints (as tracking makes it) gives a second pass on
    /// the same image at the crop's resolution. The first pass stands when it found too few
    /// keypoints for a box, or with tracking off.
    pub fn process_still(&mut self, frame: &Frame) -> Result<FrameResult, PipelineError> {
        self.reset_tracking();
        let first = self.process(frame)?;
        let mut result = if first.box_source == BoxSource::FullFrame && self.config.tracking {
            let second = self.process(frame)?;
            let times = first.times.plus(&second.times);
            let mut kept = if second.box_source == BoxSource::Tracking {
                second
            } else {
                first
            };
            kept.times = times;
            kept.passes = 2;
            kept
        } else {
            first
        };
        if self.config.still_crops && result.box_source != BoxSource::FullFrame {
            result = self.median_over_crops(frame, result)?;
        }
        self.reset_tracking();
        Ok(result)
    }

    /// `centre` (a still's pass on its box) with its keypoints replaced by the per-keypoint
    /// median over the [`STILL_CROPS`]. A keypoint is usable when it is usable in more
    /// than half of the crops; its position is the median over those, its confidence the
    /// median over all.
    fn median_over_crops(
        &mut self,
        frame: &Frame,
        mut centre: FrameResult,
    ) -> Result<FrameResult, PipelineError> {
        let n = (centre.frame.keypoint_count as usize).min(MAX_KEYPOINTS);
        let cell_x = centre.crop.region().width() / centre.heatmaps.width.max(1) as f64;
        let cell_y = centre.crop.region().height() / centre.heatmaps.height.max(1) as f64;
        let (cx, cy) = centre.bbox.centre();
        let (w, h) = (centre.bbox.width(), centre.bbox.height());
        let mut passes = vec![centre.frame.keypoints[..n].to_vec()];
        for &(dx, dy, scale) in &STILL_CROPS[1..] {
            let (x, y) = (cx + dx * cell_x, cy + dy * cell_y);
            let bbox = BoxPx {
                x_min: x - 0.5 * scale * w,
                y_min: y - 0.5 * scale * h,
                x_max: x + 0.5 * scale * w,
                y_max: y + 0.5 * scale * h,
            };
            let pass = self.run_crop(frame, bbox, centre.box_source, None)?;
            centre.times = centre.times.plus(&pass.times);
            centre.passes += 1;
            let count = (pass.frame.keypoint_count as usize).min(n);
            passes.push(pass.frame.keypoints[..count].to_vec());
        }
        for (k, slot) in centre.frame.keypoints[..n].iter_mut().enumerate() {
            let seen: Vec<&Keypoint> = passes.iter().filter_map(|p| p.get(k)).collect();
            let usable: Vec<&&Keypoint> = seen.iter().filter(|kp| kp.is_usable()).collect();
            let confidence = median(seen.iter().map(|kp| kp.confidence as f64)) as f32;
            if 2 * usable.len() > seen.len() {
                *slot = Keypoint::detected(
                    median(usable.iter().map(|kp| kp.u_px)),
                    median(usable.iter().map(|kp| kp.v_px)),
                    confidence,
                );
            } else {
                slot.confidence = confidence;
                slot.flags |= keypoint_flags::LOW_CONFIDENCE;
            }
        }
        Ok(centre)
    }

    /// Runs one frame.
    pub fn process(&mut self, frame: &Frame) -> Result<FrameResult, PipelineError> {
        let (width, height) = (frame.width(), frame.height());
        if width == 0 || height == 0 || frame.image.typ() != opencv::core::CV_8UC3 {
            return Err(PipelineError::BadFrame {
                index: frame.index,
                width,
                height,
            });
        }
        let mut times = StageTimes::default();

        let t0 = monotonic_ns();
        let detection = match &mut self.detector {
            Some(d) => d.detect(&frame.image)?.into_iter().next(),
            None => None,
        };
        let t1 = monotonic_ns();
        if self.detector.is_some() {
            times.detect_ns = t1 - t0;
        }

        let (bbox, box_source) = if let Some(d) = &detection {
            (d.bbox, BoxSource::Detector)
        } else if let Some(b) = self
            .config
            .tracking
            .then(|| self.tracking_box(width, height))
            .flatten()
        {
            (b, BoxSource::Tracking)
        } else {
            (BoxPx::full_image(width, height), BoxSource::FullFrame)
        };
        let mut result = self.run_crop(frame, bbox, box_source, detection.as_ref())?;
        result.times.detect_ns = times.detect_ns;
        Ok(result)
    }

    /// One keypoint-model pass over `frame` on the crop of `bbox`, which came from
    /// `box_source` (the full frame is letterboxed); remembered for tracking.
    fn run_crop(
        &mut self,
        frame: &Frame,
        bbox: BoxPx,
        box_source: BoxSource,
        detection: Option<&crate::detector::Detection>,
    ) -> Result<FrameResult, PipelineError> {
        let (width, height) = (frame.width(), frame.height());
        let mut times = StageTimes::default();
        let spec = self.keypoints.spec();
        let letterbox =
            CropTransform::letterbox(width, height, spec.input_width, spec.input_height);
        // The full frame is letterboxed without margin (no resolution spent on padding);
        // a box gets the model's crop margin. A degenerate box falls back to the full frame.
        let crop = match box_source {
            BoxSource::FullFrame => letterbox,
            _ => self.keypoints.crop_for(&bbox).or(letterbox),
        }
        .ok_or(PipelineError::BadFrame {
            index: frame.index,
            width,
            height,
        })?;

        let t2 = monotonic_ns();
        self.keypoints.preprocess(&frame.image, &crop)?;
        let t3 = monotonic_ns();
        let heatmaps = self.keypoints.infer()?;
        let t4 = monotonic_ns();
        let kps = self.keypoints.decode(
            &heatmaps,
            &crop,
            width,
            height,
            self.config.confidence_threshold,
        );
        let t5 = monotonic_ns();
        times.preprocess_ns = t3 - t2;
        times.inference_ns = t4 - t3;
        times.decode_ns = t5 - t4;

        let mut msg = KeypointFrame {
            schema_version: SCHEMA_VERSION,
            camera_id: frame.camera_id.unwrap_or(self.config.camera_id),
            capture_time_ns: frame.capture_time_ns,
            image_width_px: width,
            image_height_px: height,
            keypoint_count: kps.len().min(MAX_KEYPOINTS) as u32,
            ..KeypointFrame::default()
        };
        for (slot, k) in msg.keypoints.iter_mut().zip(&kps) {
            *slot = *k;
        }
        if let Some(d) = detection {
            let c = d.bbox.clipped(width, height);
            msg.bbox = BoundingBox {
                x_min_px: c.x_min as f32,
                y_min_px: c.y_min as f32,
                x_max_px: c.x_max as f32,
                y_max_px: c.y_max as f32,
                score: d.score,
                valid: 1,
            };
        }
        self.previous = Some((kps, width, height));
        Ok(FrameResult {
            frame: msg,
            box_source,
            bbox,
            crop,
            times,
            passes: 1,
            heatmaps,
        })
    }
}
