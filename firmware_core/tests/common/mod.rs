//! Scene helpers shared by the statistical accuracy tests.

use firmware_core::geometry::{rotation_from_matrix, Pose};
use firmware_core::nalgebra::{Isometry3, Matrix3, Point3, Translation3, Vector3};

/// The 14-keypoint mean car shape, scaled to metres.
pub fn car() -> [Point3<f64>; 14] {
    firmware_core::category::CAR_MEAN_SHAPE
        .map(|[x, y, z]| Point3::new(0.4 * x, 0.4 * y, 0.4 * z + 0.6))
}

/// A camera at `centre` looking at `target`, image x horizontal.
pub fn look_at(centre: Point3<f64>, target: Point3<f64>) -> Pose {
    let z = (target - centre).normalize();
    let down = -Vector3::z();
    let x = down.cross(&z).normalize();
    let y = z.cross(&x);
    let r = Matrix3::from_columns(&[x, y, z]);
    let world_from_camera =
        Isometry3::from_parts(Translation3::from(centre.coords), rotation_from_matrix(&r));
    world_from_camera.inverse()
}
