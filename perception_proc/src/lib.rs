#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

#[cfg(feature = "runtime")]
pub mod bench;
pub mod decode;
pub mod description;
#[cfg(feature = "runtime")]
pub mod desired;
#[cfg(feature = "runtime")]
pub mod detector;
#[cfg(feature = "runtime")]
pub mod frame;
#[cfg(feature = "runtime")]
pub mod frame_log;
pub mod geometry;
#[cfg(feature = "runtime")]
pub mod keypoint;
#[cfg(feature = "runtime")]
pub mod model;
#[cfg(feature = "runtime")]
pub mod pipeline;
#[cfg(feature = "runtime")]
pub mod publish;
#[cfg(feature = "runtime")]
pub mod runtime;
#[cfg(feature = "runtime")]
pub mod shm_source;
#[cfg(feature = "runtime")]
pub mod source;
#[cfg(feature = "runtime")]
pub mod video;

pub use decode::{decode_heatmap, decode_heatmaps, DecodeError, HeatmapPeak};
pub use description::{DescriptionError, KeypointModelSpec};
#[cfg(feature = "runtime")]
pub use detector::{Detection, Detector, DetectorConfig, YoloLayout};
#[cfg(feature = "runtime")]
pub use frame::{Frame, SourceError};
#[cfg(feature = "runtime")]
pub use frame_log::{FrameLog, FrameLogError};
pub use geometry::{BoxPx, CropTransform};
#[cfg(feature = "runtime")]
pub use keypoint::KeypointModel;
#[cfg(feature = "runtime")]
pub use model::{ModelError, SessionOptions};
#[cfg(feature = "runtime")]
pub use pipeline::{BoxSource, Perception, PipelineConfig, PipelineError, StageTimes};
#[cfg(feature = "runtime")]
pub use publish::{KeypointPublisher, PublishError};
#[cfg(feature = "runtime")]
pub use runtime::{Runtime, RuntimeError};
#[cfg(feature = "runtime")]
pub use source::{FrameSource, SourceSpec};
