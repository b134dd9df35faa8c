//! Pose induction (paper section III): the desired camera pose w.r.t. the target, from the
//! desired camera pose w.r.t. the source, through the shared canonical frame.
//!
//! The desired camera is expressed in the source's normalised canonical frame once; every
//! tick it is carried into the target's frame through the target's current alignment. Both
//! cars are normalised, so the camera's distance scales with the target's size.

use nalgebra::{Point3, Similarity3, UnitQuaternion};

use crate::geometry::Pose;

/// A camera pose in a normalised canonical frame: orientation and optical centre.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CanonicalCameraPose {
    /// Camera orientation: maps camera axes into canonical axes.
    pub canonical_from_camera: UnitQuaternion<f64>,
    /// Optical centre in canonical (normalised) coordinates.
    pub centre: Point3<f64>,
}

/// Expresses a camera pose known in an object's frame in that object's canonical frame.
pub fn to_canonical(
    canonical_from_object: &Similarity3<f64>,
    object_from_camera: &Pose,
) -> CanonicalCameraPose {
    let centre =
        canonical_from_object.transform_point(&Point3::from(object_from_camera.translation.vector));
    CanonicalCameraPose {
        canonical_from_camera: canonical_from_object.isometry.rotation
            * object_from_camera.rotation,
        centre,
    }
}

/// The camera pose in an object's frame that sits at `desired` in the object's canonical frame.
pub fn induce(canonical_from_object: &Similarity3<f64>, desired: &CanonicalCameraPose) -> Pose {
    let object_from_canonical = canonical_from_object.inverse();
    let centre = object_from_canonical.transform_point(&desired.centre);
    Pose::from_parts(
        centre.coords.into(),
        object_from_canonical.isometry.rotation * desired.canonical_from_camera,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, Vector3};

    #[test]
    fn induction_inverts_canonicalisation() {
        let sim = Similarity3::from_parts(
            Translation3::new(1.0, -2.0, 0.5),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -1.0, 2.0)),
            0.37,
        );
        let camera = Pose::from_parts(
            Translation3::new(4.0, 5.0, -1.0),
            UnitQuaternion::from_scaled_axis(Vector3::new(-0.5, 0.2, 0.1)),
        );
        let back = induce(&sim, &to_canonical(&sim, &camera));
        assert!((back.translation.vector - camera.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&camera.rotation) < 1e-12);
    }

    #[test]
    fn induced_pose_scales_with_the_object() {
        // Source: unit object; target: the same object twice as large and moved.
        let source = Similarity3::identity();
        let target_from_source = Similarity3::from_parts(
            Translation3::new(3.0, 0.0, 0.0),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 1.0)),
            2.0,
        );
        let canonical_from_target = source * target_from_source.inverse();
        let camera = Pose::from_parts(
            Translation3::new(0.0, -5.0, 1.0),
            UnitQuaternion::identity(),
        );
        let induced = induce(&canonical_from_target, &to_canonical(&source, &camera));
        let expected = target_from_source.transform_point(&Point3::new(0.0, -5.0, 1.0));
        assert!((induced.translation.vector - expected.coords).norm() < 1e-12);
        assert!(
            induced
                .rotation
                .angle_to(&target_from_source.isometry.rotation)
                < 1e-12
        );
    }
}
