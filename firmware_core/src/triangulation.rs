//! Multi-view triangulation of one point from posed, undistorted normalised image points.
//!
//! The linear estimate is the midpoint of the rays in the least-squares sense (the point
//! closest to every viewing ray); a few Gauss-Newton steps on the reprojection error in
//! normalised image units then make it the maximum-likelihood estimate for isotropic image
//! noise. The result is rejected when it lies behind a camera or outside the configured
//! depth range, when the rays are too close to parallel for a stable depth, or when a view
//! does not reproject within the configured error.

use core::fmt;

use nalgebra::{Matrix2x3, Matrix3, Point3, Vector2, Vector3};

use crate::geometry::{point_is_finite, pose_is_finite, Pose};

/// Triangulation acceptance thresholds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TriangulationConfig {
    /// Smallest accepted angle between the rays of the two most divergent views, at the
    /// triangulated point (radians, > 0). Default 0.01 rad (0.57 deg): 0.3 m of baseline seen
    /// from 30 m.
    pub min_parallax_rad: f64,
    /// Largest accepted reprojection error in any view, undistorted normalised image units
    /// (1 unit = one focal length; the Bebop 2's 530 px focal length makes the default 0.02
    /// about 10 px).
    pub max_reprojection_error: f64,
    /// Smallest accepted depth along any camera's optical axis, metres (> 0). Default 0.05.
    pub min_depth_m: f64,
    /// Largest accepted depth along any camera's optical axis, metres. Default 200.
    pub max_depth_m: f64,
}

impl Default for TriangulationConfig {
    fn default() -> Self {
        Self {
            min_parallax_rad: 0.01,
            max_reprojection_error: 0.02,
            min_depth_m: 0.05,
            max_depth_m: 200.0,
        }
    }
}

/// Why a point could not be triangulated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TriangulationError {
    /// Fewer than two views were given.
    TooFewViews,
    /// A pose, an image point or a configuration value is not finite, or the estimate
    /// overflowed.
    NonFinite,
    /// The rays are too close to parallel (below `min_parallax_rad`).
    InsufficientParallax,
    /// The point lies behind a camera, or closer to it than `min_depth_m`.
    BehindCamera,
    /// The point lies farther than `max_depth_m` from a camera.
    TooFar,
    /// A view reprojects the point farther than `max_reprojection_error`.
    ReprojectionTooLarge,
    /// The rays do not determine a point (e.g. all parallel, or coincident camera centres).
    Degenerate,
}

impl fmt::Display for TriangulationError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::TooFewViews => f.write_str("triangulation needs at least two views"),
            Self::NonFinite => f.write_str("triangulation input or result is not finite"),
            Self::InsufficientParallax => f.write_str("rays are too close to parallel"),
            Self::BehindCamera => f.write_str("point lies behind (or too close to) a camera"),
            Self::TooFar => f.write_str("point lies beyond the maximum depth"),
            Self::ReprojectionTooLarge => f.write_str("reprojection error too large"),
            Self::Degenerate => f.write_str("rays do not determine a point"),
        }
    }
}

impl core::error::Error for TriangulationError {}

/// Number of Gauss-Newton refinement steps after the linear estimate.
const GAUSS_NEWTON_STEPS: usize = 6;

/// Multi-view (>= 2) linear triangulation (least-squares ray midpoint, then a few
/// Gauss-Newton steps on the normalised reprojection error) of one point from
/// `(camera_from_world, undistorted normalised image point)` pairs, with cheirality,
/// depth-range, parallax and reprojection checks. Returns the point in the world frame.
///
/// Cost is linear in the number of views for the estimate and quadratic for the parallax
/// check (every pair of views is compared).
pub fn triangulate(
    views: &[(Pose, Vector2<f64>)],
    config: &TriangulationConfig,
) -> Result<Point3<f64>, TriangulationError> {
    if views.len() < 2 {
        return Err(TriangulationError::TooFewViews);
    }
    let cfg_ok = [
        config.min_parallax_rad,
        config.max_reprojection_error,
        config.min_depth_m,
        config.max_depth_m,
    ]
    .iter()
    .all(|v| v.is_finite());
    if !cfg_ok {
        return Err(TriangulationError::NonFinite);
    }
    if views
        .iter()
        .any(|(pose, x)| !pose_is_finite(pose) || !x.x.is_finite() || !x.y.is_finite())
    {
        return Err(TriangulationError::NonFinite);
    }

    let mut point = linear_estimate(views)?;
    refine(views, &mut point);
    if !point_is_finite(&point) {
        return Err(TriangulationError::NonFinite);
    }
    check(views, &point, config)?;
    Ok(point)
}

/// Least-squares point closest to all viewing rays: sum_i (I - d_i d_i^T)(X - c_i) = 0.
fn linear_estimate(views: &[(Pose, Vector2<f64>)]) -> Result<Point3<f64>, TriangulationError> {
    // Centre the problem on the first camera to keep the normal equations well scaled.
    let origin = views
        .first()
        .map(|(pose, _)| camera_centre(pose))
        .ok_or(TriangulationError::TooFewViews)?;
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    for (pose, x) in views {
        let d = ray_direction(pose, x);
        let c = camera_centre(pose) - origin;
        let p = Matrix3::identity() - d * d.transpose();
        a += p;
        b += p * c;
    }
    if !a.iter().all(|v| v.is_finite()) {
        return Err(TriangulationError::NonFinite);
    }
    // A is the sum of rank-2 projectors: singular exactly when every ray is parallel.
    let chol = a.cholesky().ok_or(TriangulationError::Degenerate)?;
    // Reject near-singular systems: the smallest diagonal of the factor bounds the
    // conditioning (A has eigenvalues in [0, n]).
    let l = chol.l_dirty();
    let min_diag = l[(0, 0)].min(l[(1, 1)]).min(l[(2, 2)]);
    if !(min_diag > 1e-12) {
        return Err(TriangulationError::Degenerate);
    }
    let x = chol.solve(&b);
    let p = origin + x;
    if !point_is_finite(&p) {
        return Err(TriangulationError::NonFinite);
    }
    Ok(p)
}

/// Gauss-Newton on the sum of squared normalised reprojection errors; a step is kept only
/// when it lowers the cost, so refinement never makes the linear estimate worse.
fn refine(views: &[(Pose, Vector2<f64>)], point: &mut Point3<f64>) {
    let Some(mut cost) = reprojection_cost(views, point) else {
        return;
    };
    for _ in 0..GAUSS_NEWTON_STEPS {
        if cost == 0.0 {
            return;
        }
        let mut h = Matrix3::zeros();
        let mut g = Vector3::zeros();
        for (pose, x) in views {
            let pc = pose * *point;
            let Some((r, jp)) = residual_and_jacobian(&pc, x) else {
                return;
            };
            let j = jp * pose.rotation.to_rotation_matrix().matrix();
            h += j.transpose() * j;
            g += j.transpose() * r;
        }
        let Some(chol) = h.cholesky() else {
            return;
        };
        let step = chol.solve(&(-g));
        let candidate = *point + step;
        match reprojection_cost(views, &candidate) {
            Some(c) if c < cost => {
                *point = candidate;
                cost = c;
            }
            _ => return,
        }
        if step.norm() <= 1e-15 * (1.0 + point.coords.norm()) {
            return;
        }
    }
}

/// Sum of squared reprojection errors; `None` when the point is not in front of a camera.
fn reprojection_cost(views: &[(Pose, Vector2<f64>)], point: &Point3<f64>) -> Option<f64> {
    let mut cost = 0.0;
    for (pose, x) in views {
        let pc = pose * *point;
        if !(pc.z > 0.0) {
            return None;
        }
        let r = Vector2::new(pc.x / pc.z - x.x, pc.y / pc.z - x.y);
        cost += r.norm_squared();
    }
    if cost.is_finite() {
        Some(cost)
    } else {
        None
    }
}

/// Normalised residual and its Jacobian with respect to the camera-frame point.
pub(crate) fn residual_and_jacobian(
    pc: &Point3<f64>,
    observed: &Vector2<f64>,
) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
    if !(pc.z > 0.0) {
        return None;
    }
    let inv_z = 1.0 / pc.z;
    let u = pc.x * inv_z;
    let v = pc.y * inv_z;
    let r = Vector2::new(u - observed.x, v - observed.y);
    #[rustfmt::skip]
    let j = Matrix2x3::new(
        inv_z, 0.0, -u * inv_z,
        0.0, inv_z, -v * inv_z,
    );
    Some((r, j))
}

/// Acceptance checks on the final estimate.
fn check(
    views: &[(Pose, Vector2<f64>)],
    point: &Point3<f64>,
    config: &TriangulationConfig,
) -> Result<(), TriangulationError> {
    for (pose, x) in views {
        let pc = pose * *point;
        if !(pc.z >= config.min_depth_m) {
            return Err(TriangulationError::BehindCamera);
        }
        if pc.z > config.max_depth_m {
            return Err(TriangulationError::TooFar);
        }
        let r = Vector2::new(pc.x / pc.z - x.x, pc.y / pc.z - x.y);
        if !(r.norm() <= config.max_reprojection_error) {
            return Err(TriangulationError::ReprojectionTooLarge);
        }
    }
    if max_parallax(views, point) < config.min_parallax_rad {
        return Err(TriangulationError::InsufficientParallax);
    }
    Ok(())
}

/// Largest angle, at the point, between the directions to any two camera centres.
fn max_parallax(views: &[(Pose, Vector2<f64>)], point: &Point3<f64>) -> f64 {
    let mut best: f64 = 0.0;
    for (i, (pa, _)) in views.iter().enumerate() {
        let a = camera_centre(pa) - point;
        for (pb, _) in views.iter().skip(i + 1) {
            let b = camera_centre(pb) - point;
            let angle = libm::atan2(a.cross(&b).norm(), a.dot(&b));
            if angle > best {
                best = angle;
            }
        }
    }
    best
}

/// Camera centre in the world frame.
pub(crate) fn camera_centre(camera_from_world: &Pose) -> Point3<f64> {
    Point3::from(
        camera_from_world
            .rotation
            .inverse_transform_vector(&(-camera_from_world.translation.vector)),
    )
}

/// Unit viewing ray in the world frame.
fn ray_direction(camera_from_world: &Pose, x: &Vector2<f64>) -> Vector3<f64> {
    let d = camera_from_world
        .rotation
        .inverse_transform_vector(&Vector3::new(x.x, x.y, 1.0));
    let n = d.norm();
    d / n
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::geometry::exp_so3;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// A camera at `centre` looking at `target` (z forward, y roughly down).
    pub(crate) fn look_at(centre: Point3<f64>, target: Point3<f64>) -> Pose {
        let z = (target - centre).normalize();
        let down = -Vector3::z();
        let x = down.cross(&z).normalize();
        let y = z.cross(&x);
        let r = Matrix3::from_columns(&[x, y, z]);
        let world_from_camera = Isometry3::from_parts(
            Translation3::from(centre.coords),
            crate::geometry::rotation_from_matrix(&r),
        );
        world_from_camera.inverse()
    }

    pub(crate) fn project(pose: &Pose, p: &Point3<f64>) -> Vector2<f64> {
        let pc = pose * p;
        Vector2::new(pc.x / pc.z, pc.y / pc.z)
    }

    #[test]
    fn noise_free_views_reproduce_the_point() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for _ in 0..200 {
            let target = Point3::new(
                rng.random_range(-2.0..2.0),
                rng.random_range(-2.0..2.0),
                rng.random_range(-0.5..1.5),
            );
            let n = rng.random_range(2..6);
            let mut views = heapless::Vec::<(Pose, Vector2<f64>), 8>::new();
            let start: f64 = rng.random_range(0.0..6.0);
            for k in 0..n {
                // Cameras on an arc 3-8 m from the point, 0.1-0.3 rad apart.
                let azimuth = start + k as f64 * rng.random_range(0.1..0.3);
                let radius = rng.random_range(3.0..8.0);
                let centre = target
                    + Vector3::new(
                        radius * libm::cos(azimuth),
                        radius * libm::sin(azimuth),
                        rng.random_range(0.5..2.0),
                    );
                let aim = target
                    + Vector3::new(
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-1.0..1.0),
                        rng.random_range(-0.5..0.5),
                    );
                let pose = look_at(centre, aim);
                views.push((pose, project(&pose, &target))).unwrap();
            }
            let p = triangulate(&views, &TriangulationConfig::default())
                .unwrap_or_else(|e| panic!("{e:?} {views:?} {target:?}"));
            let err = (p - target).norm() / target.coords.norm().max(1.0);
            assert!(err < 1e-10, "relative error {err}");
        }
    }

    #[test]
    fn noisy_views_stay_within_the_expected_error() {
        // 1 px noise at f = 530 px, 0.3 m baseline at ~5 m: depth sigma ~ z^2 sigma / (f b)
        // = 25 / (530 * 0.3) ~ 0.16 m for two views; more, wider views shrink it.
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let noise = Normal::new(0.0, 1.0 / 530.0).unwrap();
        let mut sum_sq_two = 0.0;
        let mut sum_sq_wide = 0.0;
        let trials = 300;
        for _ in 0..trials {
            let target = Point3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(0.0..1.0),
            );
            let a = look_at(Point3::new(5.0, 0.0, 1.5), Point3::new(0.0, 0.0, 0.5));
            let b = look_at(Point3::new(5.0, 0.3, 1.5), Point3::new(0.0, 0.3, 0.5));
            let c = look_at(Point3::new(3.5, 3.5, 1.5), Point3::new(0.0, 0.0, 0.5));
            let noisy = |pose: &Pose, rng: &mut ChaCha8Rng| {
                project(pose, &target)
                    + Vector2::new(noise.sample(&mut *rng), noise.sample(&mut *rng))
            };
            let two = [(a, noisy(&a, &mut rng)), (b, noisy(&b, &mut rng))];
            let cfg = TriangulationConfig::default();
            let p2 = triangulate(&two, &cfg).unwrap();
            sum_sq_two += (p2 - target).norm_squared();
            let wide = [two[0], two[1], (c, noisy(&c, &mut rng))];
            let p3 = triangulate(&wide, &cfg).unwrap();
            sum_sq_wide += (p3 - target).norm_squared();
        }
        let rms_two = libm::sqrt(sum_sq_two / trials as f64);
        let rms_wide = libm::sqrt(sum_sq_wide / trials as f64);
        assert!(rms_two > 0.15 && rms_two < 0.35, "two-view rms {rms_two}");
        assert!(rms_wide < 0.03, "wide-baseline rms {rms_wide}");
    }

    #[test]
    fn rejects_too_few_views_and_non_finite_input() {
        let cfg = TriangulationConfig::default();
        let pose = look_at(Point3::new(5.0, 0.0, 1.0), Point3::origin());
        assert_eq!(triangulate(&[], &cfg), Err(TriangulationError::TooFewViews));
        assert_eq!(
            triangulate(&[(pose, Vector2::zeros())], &cfg),
            Err(TriangulationError::TooFewViews)
        );
        let bad = [
            (pose, Vector2::new(f64::NAN, 0.0)),
            (pose, Vector2::zeros()),
        ];
        assert_eq!(triangulate(&bad, &cfg), Err(TriangulationError::NonFinite));
        let mut bad_pose = pose;
        bad_pose.translation.vector.x = f64::INFINITY;
        let bad = [(bad_pose, Vector2::zeros()), (pose, Vector2::zeros())];
        assert_eq!(triangulate(&bad, &cfg), Err(TriangulationError::NonFinite));
    }

    #[test]
    fn rejects_parallel_rays_and_small_parallax() {
        let cfg = TriangulationConfig::default();
        let a = look_at(Point3::new(5.0, 0.0, 1.0), Point3::origin());
        // Same camera twice: every ray identical.
        let x = project(&a, &Point3::origin());
        assert_eq!(
            triangulate(&[(a, x), (a, x)], &cfg),
            Err(TriangulationError::Degenerate)
        );
        // 1 cm baseline at 5 m: 0.002 rad of parallax.
        let b = look_at(Point3::new(5.0, 0.01, 1.0), Point3::new(0.0, 0.01, 0.0));
        let p = Point3::new(0.0, 0.0, 0.3);
        let views = [(a, project(&a, &p)), (b, project(&b, &p))];
        assert_eq!(
            triangulate(&views, &cfg),
            Err(TriangulationError::InsufficientParallax)
        );
        let loose = TriangulationConfig {
            min_parallax_rad: 0.001,
            ..cfg
        };
        let q = triangulate(&views, &loose).unwrap();
        assert!((q - p).norm() < 1e-9);
    }

    #[test]
    fn rejects_points_behind_the_cameras_and_too_far() {
        let cfg = TriangulationConfig::default();
        let a = look_at(Point3::new(5.0, 0.0, 0.0), Point3::origin());
        let b = look_at(Point3::new(5.0, 1.0, 0.0), Point3::new(0.0, 1.0, 0.0));
        // Rays that meet behind both cameras: mirror the image points of a point behind.
        let behind = Point3::new(8.0, 0.5, 0.0);
        let mirrored = |pose: &Pose| {
            let pc = pose * behind;
            Vector2::new(pc.x / pc.z, pc.y / pc.z)
        };
        let views = [(a, mirrored(&a)), (b, mirrored(&b))];
        assert_eq!(
            triangulate(&views, &cfg),
            Err(TriangulationError::BehindCamera)
        );
        let far = Point3::new(-300.0, 0.5, 0.0);
        let views = [(a, project(&a, &far)), (b, project(&b, &far))];
        let loose = TriangulationConfig {
            min_parallax_rad: 1e-4,
            ..cfg
        };
        assert_eq!(triangulate(&views, &loose), Err(TriangulationError::TooFar));
    }

    #[test]
    fn rejects_inconsistent_observations() {
        let cfg = TriangulationConfig::default();
        let a = look_at(Point3::new(5.0, 0.0, 1.0), Point3::origin());
        let b = look_at(Point3::new(5.0, 1.0, 1.0), Point3::new(0.0, 1.0, 0.0));
        let c = look_at(Point3::new(0.0, 5.0, 1.0), Point3::origin());
        let p = Point3::new(0.2, 0.1, 0.3);
        let q = Point3::new(-0.8, 0.9, 0.3);
        // Three views, one of them looking at a different point.
        let views = [
            (a, project(&a, &p)),
            (b, project(&b, &p)),
            (c, project(&c, &q)),
        ];
        assert_eq!(
            triangulate(&views, &cfg),
            Err(TriangulationError::ReprojectionTooLarge)
        );
    }

    #[test]
    fn rotated_cameras_far_from_the_origin() {
        // Large world coordinates: the midpoint is solved relative to the first camera.
        let offset = Vector3::new(1.0e4, -2.0e4, 50.0);
        let target = Point3::new(0.5, -0.2, 0.7) + offset;
        let mut views = heapless::Vec::<(Pose, Vector2<f64>), 4>::new();
        for k in 0..4 {
            let centre = target
                + exp_so3(&Vector3::new(0.0, 0.0, 0.3 * k as f64)) * Vector3::new(4.0, 0.0, 1.0);
            let pose = look_at(centre, target + Vector3::new(0.1, 0.0, 0.0));
            let tilt = UnitQuaternion::from_euler_angles(0.05 * k as f64, 0.0, 0.0);
            let pose = Isometry3::from_parts(Translation3::identity(), tilt) * pose;
            views.push((pose, project(&pose, &target))).unwrap();
        }
        let p = triangulate(&views, &TriangulationConfig::default()).unwrap();
        assert!((p - target).norm() < 1e-9 * target.coords.norm(), "{p:?}");
    }

    /// Extreme finite views (camera centres and points at 1e150 or 1e-150 m, image points at
    /// 1e150, 1e-150 or zero, mixed magnitudes, coincident cameras): the linear estimate and
    /// its Gauss-Newton steps (capped) return a finite point or a typed error.
    #[test]
    fn extreme_finite_views_give_a_finite_point_or_an_error() {
        let config = TriangulationConfig::default();
        let target = Point3::new(0.3, -0.2, 0.5);
        for scale in [1.0, 1e150, 1e-150] {
            for obs_scale in [1.0, 1e150, 1e-150, 0.0] {
                for mixed in [false, true] {
                    let mut views = heapless::Vec::<(Pose, Vector2<f64>), 4>::new();
                    for k in 0..4 {
                        let a = 0.4 * k as f64;
                        let centre =
                            Point3::new(5.0 * libm::cos(a), 5.0 * libm::sin(a), 1.5) * scale;
                        let pose = look_at(centre, target * scale);
                        let x = project(&pose, &(target * scale));
                        let x = if mixed && k % 2 == 1 {
                            Vector2::new(x.x * 1e150, x.y * 1e-150)
                        } else {
                            x * obs_scale
                        };
                        views.push((pose, x)).unwrap();
                    }
                    if let Ok(p) = triangulate(&views, &config) {
                        assert!(point_is_finite(&p), "{p}");
                    }
                }
            }
        }
        // All-zero: coincident identity cameras, zero image points.
        let zero = [(Pose::identity(), Vector2::zeros()); 3];
        assert!(triangulate(&zero, &config).is_err());
    }
}
