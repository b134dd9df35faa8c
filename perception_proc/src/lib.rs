#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

pub mod bench;
pub mod clock;
pub mod decode;
pub mod desired;
pub mod detector;
pub mod geometry;
pub mod keypoint;
pub mod model;
pub mod pipeline;
pub mod publish;
pub mod runtime;
pub mod shm_source;
pub mod source;

pub use decode::{decode_heatmap, decode_heatmaps, DecodeError, HeatmapPeak};
pub use detector::{Detection, Detector, DetectorConfig, YoloLayout};
pub use geometry::{BoxPx, CropTransform};
pub use keypoint::{KeypointModel, KeypointModelSpec};
pub use model::{ModelError, SessionOptions};
pub use pipeline::{BoxSource, Perception, PipelineConfig, PipelineError, StageTimes};
pub use publish::{KeypointPublisher, PublishError};
pub use runtime::{Runtime, RuntimeError};
pub use source::{Frame, FrameSource, SourceError, SourceSpec};
