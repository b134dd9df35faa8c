//! Multi-view triangulation that never forgets: every sighting of a keypoint from a known
//! camera pose adds its ray to a fixed-size accumulator, and the point is the least-squares
//! meeting point of all the rays so far.
//!
//! With keyframe poses from odometry (the map lives in the odometry frame) each ray is
//! exact up to the pixel noise, so hundreds of rays over a flown path pin a point far better
//! than two views and a sliding window: the error falls with the square root of the number
//! of sightings and with the baseline, at a constant 100 bytes per keypoint and a handful of
//! flops per sighting.
//!
//! The cost minimised is `sum_k w_k |(I - d_k d_k^T)(X - c_k)|^2` over rays from centre
//! `c_k` along unit `d_k`: the squared distances of X from the rays, weighted by
//! `w_k = confidence / range^2` so that each ray counts by its angular error, as the pixel
//! noise is.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};

/// Iteration cap of the 3x3 symmetric eigen-solver.
const EIGEN_MAX_ITERATIONS: usize = 100;

/// The normal equations of one keypoint's rays.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RayAccumulator {
    normal: Matrix3<f64>,
    rhs: Vector3<f64>,
    rays: u32,
    /// Sightings rejected in a row by the gate.
    rejected_in_row: u32,
}

impl Default for RayAccumulator {
    fn default() -> Self {
        Self {
            normal: Matrix3::zeros(),
            rhs: Vector3::zeros(),
            rays: 0,
            rejected_in_row: 0,
        }
    }
}

/// Angle between the ray from `centre` along unit `direction` and the direction to `point`,
/// radians (pi when the point is behind the camera).
pub fn ray_angle(centre: &Vector3<f64>, direction: &Vector3<f64>, point: &Point3<f64>) -> f64 {
    let to_point = point.coords - centre;
    let r = to_point.norm();
    if !(r > 0.0) {
        return core::f64::consts::PI;
    }
    let cos = (to_point.dot(direction) / r).clamp(-1.0, 1.0);
    libm::acos(cos)
}

impl RayAccumulator {
    /// Forgets every ray.
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// Rays accumulated.
    pub fn rays(&self) -> u32 {
        self.rays
    }

    /// Sightings the gate rejected since the last accepted one.
    pub fn rejected_in_row(&self) -> u32 {
        self.rejected_in_row
    }

    /// Counts a sighting the caller's gate rejected.
    pub fn reject(&mut self) {
        self.rejected_in_row = self.rejected_in_row.saturating_add(1);
    }

    /// Adds the ray from `centre` along `direction` (any length) with weight `weight` (the
    /// caller's confidence over the squared range). Non-finite or non-positive input is
    /// ignored.
    pub fn add(&mut self, centre: &Vector3<f64>, direction: &Vector3<f64>, weight: f64) {
        let n = direction.norm();
        if !(n > 0.0) || !(weight > 0.0) || !weight.is_finite() {
            return;
        }
        let d = direction / n;
        if !d.iter().chain(centre.iter()).all(|v| v.is_finite()) {
            return;
        }
        let projector = (Matrix3::identity() - d * d.transpose()) * weight;
        self.normal += projector;
        self.rhs += projector * centre;
        self.rays = self.rays.saturating_add(1);
        self.rejected_in_row = 0;
    }

    /// The least-squares point, when the rays cross well enough: the normal matrix's
    /// smallest eigenvalue over its largest is at least `min_conditioning` (about the
    /// square of the angle the rays span; 0.002 is some 2.5 degrees). `None` otherwise.
    /// The second value is the point's standard deviation along its least certain
    /// direction per radian of ray noise (metres per radian): `1 / sqrt(smallest
    /// eigenvalue)`, as the weights are inverse squared ranges.
    pub fn solve(&self, min_conditioning: f64) -> Option<(Point3<f64>, f64)> {
        if self.rays < 2 {
            return None;
        }
        let eigen = SymmetricEigen::try_new(self.normal, f64::EPSILON, EIGEN_MAX_ITERATIONS)?;
        let values = eigen.eigenvalues;
        let (lo, hi) = (values.min(), values.max());
        if !(hi > 0.0) || !(lo / hi >= min_conditioning) {
            return None;
        }
        let p = self.normal.try_inverse()? * self.rhs;
        let spread = 1.0 / libm::sqrt(lo);
        (p.iter().all(|v| v.is_finite()) && spread.is_finite()).then_some((Point3::from(p), spread))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rays_through_a_point_meet_there() {
        let target = Point3::new(1.0, 2.0, 0.5);
        let mut acc = RayAccumulator::default();
        for k in 0..10 {
            let a = k as f64 * 0.1;
            let c = Vector3::new(8.0 * libm::cos(a), 8.0 * libm::sin(a), 1.5);
            acc.add(&c, &(target.coords - c), 1.0 / 64.0);
        }
        assert_eq!(acc.rays(), 10);
        let (p, spread) = acc.solve(0.002).unwrap();
        assert!((p - target).norm() < 1e-9);
        // Ten rays over 0.9 rad at 8 m: a radian of noise is metres of error, not more.
        assert!(spread > 1.0 && spread < 20.0, "{spread}");
    }

    #[test]
    fn parallel_rays_do_not_solve() {
        let mut acc = RayAccumulator::default();
        let d = Vector3::new(0.0, 0.0, 1.0);
        acc.add(&Vector3::zeros(), &d, 1.0);
        assert!(acc.solve(0.002).is_none());
        acc.add(&Vector3::new(0.001, 0.0, 0.0), &d, 1.0);
        assert!(acc.solve(0.002).is_none());
        // Garbage is ignored.
        acc.add(&Vector3::new(f64::NAN, 0.0, 0.0), &d, 1.0);
        acc.add(&Vector3::zeros(), &d, f64::INFINITY);
        assert_eq!(acc.rays(), 2);
    }

    #[test]
    fn the_angle_to_a_point() {
        let c = Vector3::zeros();
        let d = Vector3::new(0.0, 0.0, 1.0);
        assert!(ray_angle(&c, &d, &Point3::new(0.0, 0.0, 5.0)) < 1e-12);
        let a = ray_angle(&c, &d, &Point3::new(1.0, 0.0, 1.0));
        assert!((a - core::f64::consts::FRAC_PI_4).abs() < 1e-12);
        assert!(ray_angle(&c, &d, &Point3::new(0.0, 0.0, -1.0)) > 3.0);
    }

    /// Extreme finite rays (centres at 1e150 or 1e-150, directions of mixed magnitudes,
    /// weights at the extremes, all-zero): the eigen-decomposition (capped) gives a finite
    /// point or none.
    #[test]
    fn extreme_finite_rays_give_a_finite_point_or_none() {
        let centres = [
            Vector3::new(1e150, -1e150, 1e150),
            Vector3::new(1e-150, 0.0, -1e-150),
            Vector3::new(1e150, 1e-150, 1.0),
            Vector3::zeros(),
        ];
        let directions = [
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(1e150, 1e-150, 0.0),
            Vector3::new(1e-150, 1e-150, 1e-150),
            Vector3::new(-1e150, 1e150, 1e-150),
            Vector3::zeros(),
        ];
        for weight in [1.0, 1e150, 1e-150, 0.0] {
            let mut acc = RayAccumulator::default();
            for (k, c) in centres.iter().enumerate() {
                for (j, d) in directions.iter().enumerate() {
                    acc.add(c, d, weight * (1 + k + j) as f64);
                    if let Some((p, spread)) = acc.solve(0.002) {
                        assert!(p.coords.iter().all(|v| v.is_finite()) && spread.is_finite());
                    }
                }
            }
        }
        let mut zero = RayAccumulator::default();
        for _ in 0..3 {
            zero.add(&Vector3::zeros(), &Vector3::zeros(), 0.0);
        }
        assert!(zero.solve(0.0).is_none());
    }
}
