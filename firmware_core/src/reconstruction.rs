//! Incremental semantic reconstruction of the target (paper section III-C).
//!
//! API skeleton: the implementation (stereo initialisation, tracking, bounded bundle
//! adjustment) replaces the bodies below; until then every call reports `NotInitialized`.

use core::fmt;
use nalgebra::{Point3, Vector2};
use shm_schemas::MAX_KEYPOINTS;

use crate::bundle::{BundleConfig, BundleReport};
use crate::geometry::Pose;
use crate::pnp::{PnpConfig, PnpError};
use crate::triangulation::{TriangulationConfig, TriangulationError};

/// One view's keypoints: undistorted normalised image coordinates and weights.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewObservation {
    /// Undistorted normalised image coordinates of keypoint i.
    pub image_points: [Vector2<f64>; MAX_KEYPOINTS],
    /// Weight of keypoint i in [0, 1]; 0 = not seen.
    pub weights: [f64; MAX_KEYPOINTS],
}

/// Reconstruction settings.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct ReconstructionConfig {
    /// Triangulation settings.
    pub triangulation: TriangulationConfig,
    /// Bundle adjustment settings.
    pub bundle: BundleConfig,
    /// PnP settings.
    pub pnp: PnpConfig,
}

/// Why a reconstruction step failed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ReconstructionError {
    /// `track` before `initialize`.
    NotInitialized,
    /// Too few keypoints shared with the map.
    TooFewCommonPoints {
        /// How many.
        found: u32,
    },
    /// PnP failed.
    Pnp(PnpError),
    /// Triangulation failed.
    Triangulation(TriangulationError),
    /// Non-finite input or result.
    NonFinite,
}

impl fmt::Display for ReconstructionError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NotInitialized => f.write_str("reconstruction is not initialised"),
            Self::TooFewCommonPoints { found } => write!(f, "{found} keypoints shared with the map"),
            Self::Pnp(e) => write!(f, "PnP: {e}"),
            Self::Triangulation(e) => write!(f, "triangulation: {e}"),
            Self::NonFinite => f.write_str("non-finite value"),
        }
    }
}

impl core::error::Error for ReconstructionError {}

/// Result of the stereo initialisation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InitReport {
    /// Keypoints triangulated.
    pub points_triangulated: u32,
}

/// Result of tracking one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackReport {
    /// Camera pose in the world frame.
    pub world_from_camera: Pose,
    /// PnP inliers.
    pub pnp_inliers: u32,
    /// PnP RMS residual, normalised units.
    pub rms_residual: f64,
    /// Keypoints added to the map.
    pub points_added: u32,
    /// Whether the frame became a keyframe.
    pub keyframe_added: bool,
    /// Bundle adjustment run this frame, if any.
    pub bundle: Option<BundleReport>,
}

/// The target's reconstruction.
#[derive(Clone, Debug)]
pub struct Reconstruction {
    config: ReconstructionConfig,
    points: [Option<Point3<f64>>; MAX_KEYPOINTS],
}

impl Reconstruction {
    /// An empty reconstruction.
    pub fn new(config: ReconstructionConfig) -> Self {
        Self { config, points: [None; MAX_KEYPOINTS] }
    }
    /// Forgets everything.
    pub fn reset(&mut self) {
        self.points = [None; MAX_KEYPOINTS];
    }
    /// True after a successful `initialize`.
    pub fn is_initialized(&self) -> bool {
        false
    }
    /// Stereo initialisation from two views with known poses.
    pub fn initialize(&mut self, _a: &ViewObservation, _world_from_camera_a: &Pose, _b: &ViewObservation, _world_from_camera_b: &Pose) -> Result<InitReport, ReconstructionError> {
        let _ = &self.config;
        Err(ReconstructionError::NotInitialized)
    }
    /// Tracks one frame.
    pub fn track(&mut self, _view: &ViewObservation, _prior_world_from_camera: Option<&Pose>) -> Result<TrackReport, ReconstructionError> {
        Err(ReconstructionError::NotInitialized)
    }
    /// Reconstructed keypoint i.
    pub fn point(&self, i: usize) -> Option<Point3<f64>> {
        self.points.get(i).copied().flatten()
    }
    /// All keypoints.
    pub fn points(&self) -> [Option<Point3<f64>>; MAX_KEYPOINTS] {
        self.points
    }
    /// Number of reconstructed keypoints.
    pub fn point_count(&self) -> u32 {
        self.points.iter().filter(|p| p.is_some()).count() as u32
    }
}
