//! Scene helpers shared by the statistical accuracy tests.

use firmware_core::geometry::{rotation_from_matrix, Pose};
use firmware_core::nalgebra::{Isometry3, Matrix3, Point3, Translation3, Vector3};

/// The 14-keypoint mean car shape, scaled to metres.
pub fn car() -> [Point3<f64>; 14] {
    #[rustfmt::skip]
    let raw = [
        [2.5447, -3.7577, -1.5125], [-3.0188, -3.8300, -1.5128],
        [2.2950, 3.4357, -1.2746], [-2.8187, 3.3599, -1.2430],
        [1.8002, -5.7926, -0.2371], [-2.2685, -5.8769, -0.2381],
        [1.5809, 5.3567, 0.2227], [-2.1554, 5.3089, 0.2352],
        [2.6917, -1.6341, 0.8413], [-3.1261, -1.7055, 0.8464],
        [1.6331, -0.9118, 1.9708], [-2.0508, -0.9471, 1.9701],
        [1.4829, 2.6154, 2.0137], [-1.9433, 2.6160, 2.0160],
    ];
    raw.map(|[x, y, z]| Point3::new(0.4 * x, 0.4 * y, 0.4 * z + 0.6))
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
