//! The desired view: the desired camera pose with respect to the source model, from a pose
//! or from the keypoints detected in the desired image.

use super::*;

/// Why a desired view could not be turned into a desired pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DesiredViewError {
    /// The desired keypoint frame is invalid.
    Frame(shm_schemas::KeypointFrameError),
    /// PnP on the source model failed.
    Pnp(PnpError),
    /// The pose is not finite.
    NonFinite,
}

impl fmt::Display for DesiredViewError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Frame(e) => write!(f, "desired keypoints: {e}"),
            Self::Pnp(e) => write!(f, "PnP on the source model: {e}"),
            Self::NonFinite => f.write_str("desired pose is not finite"),
        }
    }
}

impl core::error::Error for DesiredViewError {}

/// The desired camera pose with respect to the source model (paper section III-B).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DesiredView {
    /// Maps desired-camera coordinates into the source model's frame.
    pub source_from_camera: Pose,
}

impl DesiredView {
    /// PnP of the desired image's keypoints on the source's annotated 3D model.
    pub fn from_keypoints(
        frame: &KeypointFrame,
        source_model: &KeypointSet,
        intrinsics: &CameraIntrinsics,
        min_confidence: f32,
        pnp: &PnpConfig,
    ) -> Result<Self, DesiredViewError> {
        frame.validate(None).map_err(DesiredViewError::Frame)?;
        let obs = observe(frame, intrinsics, min_confidence);
        let mut world = [Point3::origin(); MAX_KEYPOINTS];
        let mut image = [Vector2::zeros(); MAX_KEYPOINTS];
        let mut weights = [0.0; MAX_KEYPOINTS];
        let mut n = 0;
        for ((model, x), w) in source_model
            .iter()
            .zip(obs.image_points.iter())
            .zip(obs.weights.iter())
        {
            if let (Some(p), true) = (model, *w > 0.0) {
                if let (Some(wp), Some(ip), Some(ww)) =
                    (world.get_mut(n), image.get_mut(n), weights.get_mut(n))
                {
                    *wp = *p;
                    *ip = *x;
                    *ww = *w;
                    n += 1;
                }
            }
        }
        let (world, image, weights) = (
            world.get(..n).unwrap_or(&[]),
            image.get(..n).unwrap_or(&[]),
            weights.get(..n).unwrap_or(&[]),
        );
        let solution = solve_pnp(world, image, weights, pnp).map_err(DesiredViewError::Pnp)?;
        let source_from_camera = solution.camera_from_world.inverse();
        if !pose_is_finite(&source_from_camera) {
            return Err(DesiredViewError::NonFinite);
        }
        Ok(Self { source_from_camera })
    }
}
