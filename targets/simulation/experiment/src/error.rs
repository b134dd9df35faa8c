//! Why a run could not be carried out.

use std::path::PathBuf;

use firmware_core::alignment::AlignmentError;
use firmware_core::servo::ServoConfigError;

use crossvs_servo_host::LinkError;
use crossvs_world::vehicle::VehicleError;

/// Why a run could not be carried out.
#[derive(Debug, thiserror::Error)]
pub enum ExperimentError {
    /// The servo rejected its configuration.
    #[error("servo configuration: {0}")]
    Servo(ServoConfigError),
    /// The vehicle rejected a command.
    #[error("vehicle: {0}")]
    Vehicle(#[from] VehicleError),
    /// The simulated vehicle's link failed.
    #[error("vehicle link: {0}")]
    Link(LinkError),
    /// A car cannot be aligned (the ground truth needs the protocol).
    #[error("ground truth: {which} car: {source}")]
    GroundTruth {
        /// `source` or `target`.
        which: &'static str,
        /// The alignment error.
        source: AlignmentError,
    },
    /// The keypoint source failed (e.g. the perception process of a run from pixels).
    #[error("keypoints: {0}")]
    Keypoints(String),
    /// Writing the outputs failed.
    #[error("writing {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}
