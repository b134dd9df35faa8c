//! PnP: the core's `solve_pnp` against OpenCV's `solvePnP` (SQPNP and ITERATIVE) on the
//! same problems, timed call by call in the same run, with the error against ground truth.
//!
//! A problem: the 14 keypoints of a built-in car (metres), a camera 4-8 m from the car's
//! centre looking at it from a random azimuth and 5-40 deg elevation, every keypoint in the
//! Bebop 2 image, Gaussian pixel noise. Every solver gets the same undistorted normalised
//! image coordinates (OpenCV with an identity camera matrix and no distortion), so the
//! comparison measures the solvers and nothing else. The order of the solvers rotates from
//! problem to problem. OpenCV's inputs are converted before its clock starts.

use firmware_core::camera::CameraIntrinsics;
use firmware_core::geometry::Pose;
use firmware_core::nalgebra::{Point3, UnitQuaternion, Vector2, Vector3};
use firmware_core::pnp::{solve_pnp, PnpConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::Serialize;

use crate::stats::{LatencyHistogram, Summary};
use crossvs_clock::monotonic_ns;

/// One PnP problem with its truth.
#[derive(Clone, Debug)]
pub struct PnpProblem {
    /// Model points, metres.
    pub world: Vec<Point3<f64>>,
    /// Noisy undistorted normalised image points.
    pub image: Vec<Vector2<f64>>,
    /// The true `camera_from_world`.
    pub camera_from_world: Pose,
}

/// Draws `count` problems on `car` with `noise_px` pixel noise (seeded).
pub fn problems(car: &[Point3<f64>], noise_px: f64, count: usize, seed: u64) -> Vec<PnpProblem> {
    let k = CameraIntrinsics::bebop2();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, noise_px.max(0.0)).unwrap_or_else(|_| unreachable!());
    let centre = car.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / car.len().max(1) as f64;
    let mut out = Vec::with_capacity(count);
    while out.len() < count {
        let az = rng.random_range(0.0..std::f64::consts::TAU);
        let el = rng.random_range(5.0f64..40.0).to_radians();
        let d = rng.random_range(4.0..8.0);
        let position = Point3::from(
            centre + d * Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()),
        );
        let Ok(world_from_camera) = crossvs_world::world::look_at(&position, &Point3::from(centre))
        else {
            continue;
        };
        let camera_from_world = world_from_camera.inverse();
        let mut image = Vec::with_capacity(car.len());
        let mut all_visible = true;
        for p in car {
            let c = camera_from_world.transform_point(p);
            let (u, v) = (k.fx * c.x / c.z + k.cx, k.fy * c.y / c.z + k.cy);
            if c.z <= 0.1
                || !(0.0..k.width_px as f64).contains(&u)
                || !(0.0..k.height_px as f64).contains(&v)
            {
                all_visible = false;
                break;
            }
            let (un, vn) = (u + noise.sample(&mut rng), v + noise.sample(&mut rng));
            image.push(Vector2::new((un - k.cx) / k.fx, (vn - k.cy) / k.fy));
        }
        if all_visible {
            out.push(PnpProblem {
                world: car.to_vec(),
                image,
                camera_from_world,
            });
        }
    }
    out
}

/// A PnP solver under test.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Solver {
    /// firmware_core::pnp::solve_pnp, default configuration.
    Core,
    /// OpenCV solvePnP, SOLVEPNP_SQPNP.
    OpencvSqpnp,
    /// OpenCV solvePnP, SOLVEPNP_ITERATIVE.
    OpencvIterative,
}

impl Solver {
    /// Name in tables.
    pub fn name(self) -> &'static str {
        match self {
            Solver::Core => "firmware_core solve_pnp",
            Solver::OpencvSqpnp => "OpenCV SQPNP",
            Solver::OpencvIterative => "OpenCV ITERATIVE",
        }
    }
}

/// Time and accuracy of one solver over a problem set.
#[derive(Clone, Debug)]
pub struct SolverResult {
    /// The solver.
    pub solver: Solver,
    /// Time per call, ns.
    pub time: LatencyHistogram,
    /// Rotation errors, degrees, per solved problem.
    pub rotation_error_deg: Vec<f64>,
    /// Translation errors, metres, per solved problem.
    pub translation_error_m: Vec<f64>,
    /// Problems without a solution.
    pub failures: u32,
}

/// Accuracy summary.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Accuracy {
    /// Median rotation error, degrees.
    pub median_rotation_deg: f64,
    /// 90th percentile rotation error, degrees.
    pub p90_rotation_deg: f64,
    /// Median translation error, cm.
    pub median_translation_cm: f64,
    /// 90th percentile translation error, cm.
    pub p90_translation_cm: f64,
}

fn quantile(values: &[f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    v[i.min(v.len() - 1)]
}

impl SolverResult {
    fn new(solver: Solver) -> Self {
        Self {
            solver,
            time: LatencyHistogram::new(),
            rotation_error_deg: Vec::new(),
            translation_error_m: Vec::new(),
            failures: 0,
        }
    }

    /// Median and p90 errors.
    pub fn accuracy(&self) -> Accuracy {
        Accuracy {
            median_rotation_deg: quantile(&self.rotation_error_deg, 0.5),
            p90_rotation_deg: quantile(&self.rotation_error_deg, 0.9),
            median_translation_cm: 100.0 * quantile(&self.translation_error_m, 0.5),
            p90_translation_cm: 100.0 * quantile(&self.translation_error_m, 0.9),
        }
    }

    fn score(&mut self, estimate: Option<Pose>, truth: &Pose) {
        match estimate {
            Some(e) => {
                let (r, t) = pose_error(&e, truth);
                self.rotation_error_deg.push(r);
                self.translation_error_m.push(t);
            }
            None => self.failures += 1,
        }
    }
}

/// (rotation error in degrees, translation error in metres) between two `camera_from_world`.
pub fn pose_error(estimate: &Pose, truth: &Pose) -> (f64, f64) {
    let r = estimate.rotation.angle_to(&truth.rotation).to_degrees();
    let t = (estimate.translation.vector - truth.translation.vector).norm();
    (r, t)
}

fn core_solve(p: &PnpProblem, weights: &[f64], config: &PnpConfig) -> Option<Pose> {
    solve_pnp(&p.world, &p.image, weights, config)
        .ok()
        .map(|s| s.camera_from_world)
}

/// OpenCV's inputs for one problem, converted before timing.
#[cfg(feature = "opencv")]
pub struct OpencvProblem {
    object: opencv::core::Vector<opencv::core::Point3d>,
    image: opencv::core::Vector<opencv::core::Point2d>,
}

#[cfg(feature = "opencv")]
impl OpencvProblem {
    fn new(p: &PnpProblem) -> Self {
        use opencv::core::{Point2d, Point3d, Vector};
        Self {
            object: p
                .world
                .iter()
                .map(|w| Point3d::new(w.x, w.y, w.z))
                .collect::<Vector<_>>(),
            image: p
                .image
                .iter()
                .map(|x| Point2d::new(x.x, x.y))
                .collect::<Vector<_>>(),
        }
    }
}

/// OpenCV's camera matrix (identity: the points are normalised) and empty distortion.
#[cfg(feature = "opencv")]
pub struct OpencvCamera {
    k: opencv::core::Mat,
    dist: opencv::core::Mat,
}

#[cfg(feature = "opencv")]
impl OpencvCamera {
    /// The identity camera.
    pub fn identity() -> opencv::Result<Self> {
        use opencv::prelude::*;
        Ok(Self {
            k: opencv::core::Mat::eye(3, 3, opencv::core::CV_64F)?.to_mat()?,
            dist: opencv::core::Mat::default(),
        })
    }
}

#[cfg(feature = "opencv")]
fn opencv_solve(p: &OpencvProblem, cam: &OpencvCamera, flags: i32) -> Option<Pose> {
    use opencv::prelude::*;
    let mut rvec = opencv::core::Mat::default();
    let mut tvec = opencv::core::Mat::default();
    let ok = opencv::calib3d::solve_pnp(
        &p.object, &p.image, &cam.k, &cam.dist, &mut rvec, &mut tvec, false, flags,
    )
    .ok()?;
    if !ok {
        return None;
    }
    let r = |m: &opencv::core::Mat, i: i32| m.at::<f64>(i).ok().copied();
    let rv = Vector3::new(r(&rvec, 0)?, r(&rvec, 1)?, r(&rvec, 2)?);
    let tv = Vector3::new(r(&tvec, 0)?, r(&tvec, 1)?, r(&tvec, 2)?);
    Some(Pose::from_parts(
        tv.into(),
        UnitQuaternion::from_scaled_axis(rv),
    ))
}

/// The solvers this build compares.
pub fn solvers() -> Vec<Solver> {
    let mut s = vec![Solver::Core];
    if cfg!(feature = "opencv") {
        s.push(Solver::OpencvSqpnp);
        s.push(Solver::OpencvIterative);
    }
    s
}

/// Why the PnP comparison failed.
#[derive(Debug, thiserror::Error)]
pub enum PnpBenchError {
    /// OpenCV could not set up its inputs.
    #[error("OpenCV: {0}")]
    Opencv(String),
}

/// Solves every problem with every solver (order rotating per problem), timing each call.
pub fn compare(problems: &[PnpProblem]) -> Result<Vec<SolverResult>, PnpBenchError> {
    let solvers = solvers();
    let mut results: Vec<SolverResult> = solvers.iter().map(|s| SolverResult::new(*s)).collect();
    let config = PnpConfig::default();
    #[cfg(feature = "opencv")]
    let camera = OpencvCamera::identity().map_err(|e| PnpBenchError::Opencv(e.to_string()))?;
    for (i, p) in problems.iter().enumerate() {
        let weights = vec![1.0; p.world.len()];
        #[cfg(feature = "opencv")]
        let cv = OpencvProblem::new(p);
        for k in 0..results.len() {
            let r = &mut results[(i + k) % solvers.len()];
            let t0 = monotonic_ns();
            let estimate = match r.solver {
                Solver::Core => core_solve(p, &weights, &config),
                #[cfg(feature = "opencv")]
                Solver::OpencvSqpnp => opencv_solve(&cv, &camera, opencv::calib3d::SOLVEPNP_SQPNP),
                #[cfg(feature = "opencv")]
                Solver::OpencvIterative => {
                    opencv_solve(&cv, &camera, opencv::calib3d::SOLVEPNP_ITERATIVE)
                }
                #[cfg(not(feature = "opencv"))]
                _ => None,
            };
            let dt = monotonic_ns().saturating_sub(t0);
            r.time.record(dt);
            r.score(estimate, &p.camera_from_world);
        }
    }
    Ok(results)
}

/// One solver's row in the JSON results.
#[derive(Serialize)]
pub struct SolverJson {
    /// The solver.
    pub solver: Solver,
    /// Time per call.
    pub time: Summary,
    /// Errors against ground truth.
    pub accuracy: Accuracy,
    /// Problems without a solution.
    pub failures: u32,
}

impl SolverResult {
    /// The JSON row.
    pub fn to_json(&self) -> SolverJson {
        SolverJson {
            solver: self.solver,
            time: self.time.summary(),
            accuracy: self.accuracy(),
            failures: self.failures,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn car() -> Vec<Point3<f64>> {
        crossvs_world::cars::builtin_car("sedan_compact")
            .unwrap()
            .keypoints
            .to_vec()
    }

    #[test]
    fn noise_free_problems_are_solved_exactly_by_every_solver() {
        let ps = problems(&car(), 0.0, 20, 1);
        assert_eq!(ps.len(), 20);
        for r in compare(&ps).unwrap() {
            assert_eq!(r.failures, 0, "{}", r.solver.name());
            let a = r.accuracy();
            assert!(a.median_rotation_deg < 1e-3, "{}: {a:?}", r.solver.name());
            assert!(a.median_translation_cm < 1e-2, "{}: {a:?}", r.solver.name());
            assert_eq!(r.time.count(), 20);
        }
    }

    #[test]
    fn pose_error_of_known_offsets() {
        let a = Pose::identity();
        let b = Pose::from_parts(
            Vector3::new(0.03, 0.0, 0.04).into(),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 2f64.to_radians()),
        );
        let (r, t) = pose_error(&b, &a);
        assert!((r - 2.0).abs() < 1e-9);
        assert!((t - 0.05).abs() < 1e-12);
    }
}
