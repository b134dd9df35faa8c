//! Perspective-n-point: camera pose from 2D-3D correspondences.
//!
//! Two entry points:
//!
//! - [`solve_pnp`], the global solve (start-up, re-acquisition):
//!   1. SQPnP (Terzakis & Lourakis, "A Consistently Fast and Globally Optimal Solution to
//!      the Perspective-n-Point Problem", ECCV 2020) over all weighted points: the 9x9
//!      matrix Omega of the weighted object-space error (the optimal translation eliminated
//!      in closed form, `t = P r`), its eigenvectors with the smallest eigenvalues (all of
//!      its numerical null space, which holds 3 extra directions for planar point sets),
//!      SQP from the nearest rotation of each (both signs, unless the eigenvector already
//!      is nearly a rotation), the feasible minimum with most points in front of the
//!      camera kept. In the common case (no null space, and the first minimum below
//!      3 lambda of the second eigenvalue, which ends the search) the smallest eigenvector
//!      comes from inverse iteration and both conditions are proved by Cholesky factors,
//!      without the full eigen-decomposition.
//!   2. Robust, confidence-weighted Levenberg-Marquardt on the reprojection error (below).
//!   3. When some points are outliers of that pose: a deterministic RANSAC (3-point P3P
//!      hypotheses, MSAC scoring, adaptive stopping at `ransac_confidence`, at most
//!      `max_hypotheses` samples, a fixed-seed LCG inside the call), the best hypothesis
//!      refined the same way; the candidate with more inliers (then the smaller residual)
//!      wins.
//! - [`refine_pnp`], the per-tick refinement from the previous pose: step 2 only.
//!
//! The refinement: an adaptive pass over all points (Huber or Cauchy scale and a trimming
//! gate that follow the median residual, so that a distant prior converges and gross
//! outliers lose all influence), then the configured objective (weights times the robust
//! loss at `robust_scale`, no trimming) on the points within `outlier_threshold`,
//! re-classified and re-fitted until the inlier set is stable (at most 3 rounds). The
//! adaptive pass is skipped when the start already fits (median residual at most a third of
//! `outlier_threshold`). The normal equations carry the loss's curvature along each
//! residual (zero on the linear part of Huber), not only the IRLS weight, so that LM
//! converges like Gauss-Newton also when the noise reaches the robust scale. Without noise
//! the result is exact to rounding (quadratic convergence).
//!
//! Departures from the paper, for a bounded per-call cost: in place of SQP's steps off the
//! rotation group and back, Newton's method on the group itself (`exp([w]x) R`, a 3x3
//! system per step, the Gauss-Newton matrix where the Hessian is indefinite, step halving
//! where the cost would grow; quadratic convergence also where the minimum's cost is not
//! zero), at most 15 steps per start;
//! beyond the null space at most one more eigenvector is tried (the paper keeps going while
//! the best cost exceeds 3 lambda of the next one; that only happens with gross outliers,
//! which RANSAC handles). Tests check that the global solve lands on the minimum next to
//! the ground truth for the car, its near-planar side view, planar and random point sets.
//!
//! ```
//! use firmware_core::geometry::Pose;
//! use firmware_core::nalgebra::{Point3, Translation3, UnitQuaternion, Vector2};
//! use firmware_core::pnp::{refine_pnp, solve_pnp, PnpConfig};
//!
//! // A box of 8 corners (metres) seen from 6 m, one corner observed badly.
//! let world: Vec<Point3<f64>> = (0..8)
//!     .map(|i| Point3::new((i & 1) as f64 * 2.0, (i >> 1 & 1) as f64, (i >> 2) as f64 * 0.8))
//!     .collect();
//! let truth = Pose::from_parts(
//!     Translation3::new(-1.0, -0.4, 6.0),
//!     UnitQuaternion::from_euler_angles(0.3, -0.5, 0.1),
//! );
//! let mut image: Vec<Vector2<f64>> = world
//!     .iter()
//!     .map(|p| {
//!         let c = truth * p;
//!         Vector2::new(c.x / c.z, c.y / c.z)
//!     })
//!     .collect();
//! image[5].x += 0.1; // about 50 px off: an outlier
//! let weights = [1.0; 8];
//! let config = PnpConfig::default();
//!
//! let solution = solve_pnp(&world, &image, &weights, &config)?;
//! assert_eq!(solution.inlier_mask, 0b1101_1111);
//! let error = solution.camera_from_world.rotation.angle_to(&truth.rotation);
//! assert!(error < 1e-9);
//!
//! // Next tick: refine from the last pose.
//! let next = refine_pnp(&solution.camera_from_world, &world, &image, &weights, &config)?;
//! assert_eq!(next.inlier_count, 7);
//! # Ok::<(), firmware_core::pnp::PnpError>(())
//! ```
//!
//! Image points are UNDISTORTED NORMALISED image coordinates `(x/z, y/z)` (see
//! [`crate::camera::CameraIntrinsics::undistort`]); residuals and thresholds are in the same
//! normalised units (pixels divided by the focal length). World points are in any consistent
//! length unit (metres in crossvs); translations come back in that unit.
//!
//! Everything runs on fixed-size stack storage (at most [`MAX_PNP_POINTS`] correspondences);
//! every loop has an iteration cap; every failure is a typed [`PnpError`] and an `Ok` result is
//! always finite, with at least `min_inliers` inliers, each in front of the camera and within
//! the outlier threshold.
//!
//! Accuracy (the 14-keypoint mean car in metres, Bebop 2 intrinsics, camera 4-8 m away, all
//! keypoints in view, Gaussian pixel noise sigma, `outlier_threshold` max(8 px, 4 sigma),
//! `robust_scale` max(3 px, 1.5 sigma); 400 views each, test
//! `noisy_car_is_at_least_as_accurate_as_the_reference` in `tests/pnp_accuracy.rs`): median rotation / translation
//! error 0.13 deg / 0.46 cm at 0.5 px, 0.26 deg / 0.94 cm at 1 px, 1.28 deg / 4.9 cm at
//! 5 px. The project's reference for OpenCV's SQPNP on views of that description:
//! 0.19 / 0.66, 0.38 / 1.35, 1.97 / 6.9. With 1-3 of the 14 keypoints replaced by random
//! pixels the medians stay within 1.3x of the clean ones (test `gross_outliers_are_rejected`).
//!
//! Submodules, one algorithm each: `sqpnp` (the global solve), `refine` (robust LM and the
//! refinement passes), `p3p` and `roots` (minimal solver and its polynomial roots),
//! `ransac` (the hypothesis loop).

use core::fmt;

use nalgebra::{Matrix3, Point3, Translation3, UnitQuaternion, Vector2, Vector3};

use crate::geometry::{pose_is_finite, Pose};

mod p3p;
mod ransac;
mod refine;
mod roots;
mod sqpnp;

#[cfg(test)]
mod proptests;
#[cfg(test)]
mod tests;

use ransac::ransac;
use refine::{accept, polish, polish_surveyed, survey};
use sqpnp::sqpnp;

/// Most correspondences one call accepts (the bits of [`PnpSolution::inlier_mask`]).
pub const MAX_PNP_POINTS: usize = 32;

/// Largest accepted [`PnpConfig::max_refine_iterations`] (bounds the cost of a call).
pub const MAX_REFINE_ITERATIONS_LIMIT: u32 = 1000;

/// Largest accepted [`PnpConfig::max_hypotheses`] (bounds the cost of a call).
pub const MAX_HYPOTHESES_LIMIT: u32 = 10_000;

/// Fewest correspondences with a positive weight that determine a pose.
pub const MIN_PNP_POINTS: u32 = 4;

/// World points whose scatter has second eigenvalue below about this fraction of the first
/// (see [`Problem::new`]) count as collinear.
const COLLINEAR_TOLERANCE: f64 = 1e-10;

/// A point closer to the camera plane than this fraction of the object's size (the RMS
/// distance of the used world points from their centroid) counts as behind the camera: its
/// projection is too ill-conditioned to be an inlier.
pub const MIN_RELATIVE_DEPTH: f64 = 1e-3;

/// The robust loss applied to each correspondence's reprojection residual norm.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum RobustLoss {
    /// Huber: quadratic below the scale, linear above (convex, efficient under Gaussian noise).
    #[default]
    Huber,
    /// Cauchy (Lorentzian): redescending, stronger down-weighting of gross errors.
    Cauchy,
}

/// Tuning of [`solve_pnp`] and [`refine_pnp`]. Validated on every call.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PnpConfig {
    /// LM iterations cap for refinement, per refinement pass (at most 4 passes per refined
    /// candidate). At most [`MAX_REFINE_ITERATIONS_LIMIT`]. Default 30; 0 disables
    /// refinement (the starting pose is only classified).
    pub max_refine_iterations: u32,
    /// Residual (normalised image units, i.e. pixels / focal) above which a point is an
    /// outlier. Must be finite and > 0. Default 8 px / 500 px = 0.016.
    pub outlier_threshold: f64,
    /// Huber (or Cauchy) scale for the robust loss, normalised units. Must be finite and > 0.
    /// The final fit uses exactly this scale; about 1.5 x the image noise sigma is
    /// efficient. The classification pass before it uses at least 1.5 x the median residual
    /// (so that a distant prior converges). Default 3 px / 500 px.
    pub robust_scale: f64,
    /// Minimum number of inliers for a valid solution. Values below
    /// [`MIN_PNP_POINTS`] act as [`MIN_PNP_POINTS`]. Default 4.
    pub min_inliers: u32,
    /// Robust loss of the refinement. Default [`RobustLoss::Huber`].
    pub robust_loss: RobustLoss,
    /// Cap on RANSAC samples in [`solve_pnp`] (each a 3-point P3P solve giving up to 4 poses
    /// to score); bounds the call's cost when the all-points solution leaves outliers.
    /// 0 disables RANSAC; at most [`MAX_HYPOTHESES_LIMIT`]. Default 64.
    pub max_hypotheses: u32,
    /// Probability (in (0, 1)) that RANSAC has drawn at least one outlier-free subset when it
    /// stops early. Default 0.999.
    pub ransac_confidence: f64,
}

impl Default for PnpConfig {
    fn default() -> Self {
        Self {
            max_refine_iterations: 30,
            outlier_threshold: 8.0 / 500.0,
            robust_scale: 3.0 / 500.0,
            min_inliers: 4,
            robust_loss: RobustLoss::Huber,
            max_hypotheses: 64,
            ransac_confidence: 0.999,
        }
    }
}

impl PnpConfig {
    /// Checks every field's range (see the field docs).
    pub fn validate(&self) -> Result<(), PnpError> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let confidence_ok = self.ransac_confidence > 0.0 && self.ransac_confidence < 1.0;
        let bounded = self.max_refine_iterations <= MAX_REFINE_ITERATIONS_LIMIT
            && self.max_hypotheses <= MAX_HYPOTHESES_LIMIT;
        if !(positive(self.outlier_threshold)
            && positive(self.robust_scale)
            && confidence_ok
            && bounded)
        {
            return Err(PnpError::InvalidConfig);
        }
        Ok(())
    }

    /// Fewest inliers a solution needs.
    fn needed_inliers(&self) -> u32 {
        self.min_inliers.max(MIN_PNP_POINTS)
    }
}

/// A camera pose and how well the correspondences support it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PnpSolution {
    /// Maps world (model) coordinates into the camera frame (x right, y down, z optical axis).
    pub camera_from_world: Pose,
    /// Bit i set when correspondence i is an inlier.
    pub inlier_mask: u32,
    /// Number of bits set in `inlier_mask`.
    pub inlier_count: u32,
    /// RMS reprojection residual over the inliers (unweighted), normalised image units.
    pub rms_residual: f64,
    /// Levenberg-Marquardt iterations of the final refinement (all passes together).
    pub iterations: u32,
}

/// Why no pose was returned.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PnpError {
    /// Fewer correspondences with a positive weight than a pose (or `min_inliers`) needs.
    TooFewPoints {
        /// Correspondences with a positive weight.
        found: u32,
        /// Correspondences needed.
        needed: u32,
    },
    /// More correspondences than [`MAX_PNP_POINTS`].
    TooManyPoints {
        /// Correspondences given.
        found: u32,
    },
    /// `world_points`, `image_points` and `weights` differ in length.
    LengthMismatch,
    /// A coordinate or weight of correspondence `index` is NaN or infinite.
    NonFinite {
        /// Index of the offending correspondence.
        index: u32,
    },
    /// A weight outside [0, 1].
    InvalidWeight {
        /// Index of the offending correspondence.
        index: u32,
    },
    /// The prior pose given to [`refine_pnp`] is not finite.
    NonFinitePrior,
    /// A [`PnpConfig`] field is out of range.
    InvalidConfig,
    /// The geometry does not determine a pose: collinear or coincident world points, all
    /// rays parallel, or coordinates so large that the arithmetic overflows.
    Degenerate,
    /// Too few points lie in front of the camera (at the prior pose, or in every solution).
    BehindCamera,
    /// No pose explains at least `min_inliers` correspondences within the outlier threshold.
    NoConsensus,
}

impl fmt::Display for PnpError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::TooFewPoints { found, needed } => write!(
                f,
                "{found} correspondences with positive weight, {needed} needed"
            ),
            Self::TooManyPoints { found } => write!(
                f,
                "{found} correspondences, at most {MAX_PNP_POINTS} supported"
            ),
            Self::LengthMismatch => {
                f.write_str("world points, image points and weights differ in length")
            }
            Self::NonFinite { index } => write!(f, "correspondence {index} is not finite"),
            Self::InvalidWeight { index } => {
                write!(f, "weight of correspondence {index} is outside [0, 1]")
            }
            Self::NonFinitePrior => f.write_str("the prior pose is not finite"),
            Self::InvalidConfig => f.write_str("PnP configuration out of range"),
            Self::Degenerate => f.write_str("degenerate geometry: the pose is not determined"),
            Self::BehindCamera => f.write_str("too few points in front of the camera"),
            Self::NoConsensus => {
                f.write_str("no pose explains enough correspondences within the threshold")
            }
        }
    }
}

impl core::error::Error for PnpError {}

/// The validated correspondences, world points centred on the centroid of the used ones.
struct Problem {
    /// World points minus `centroid`.
    world: [Vector3<f64>; MAX_PNP_POINTS],
    image: [Vector2<f64>; MAX_PNP_POINTS],
    weight: [f64; MAX_PNP_POINTS],
    /// Bit i set when weight i > 0.
    active: u32,
    active_count: u32,
    centroid: Vector3<f64>,
    /// RMS distance of the used points from their centroid (> 0).
    size: f64,
}

impl Problem {
    fn new(
        world_points: &[Point3<f64>],
        image_points: &[Vector2<f64>],
        weights: &[f64],
    ) -> Result<Self, PnpError> {
        let n = world_points.len();
        if image_points.len() != n || weights.len() != n {
            return Err(PnpError::LengthMismatch);
        }
        if n > MAX_PNP_POINTS {
            return Err(PnpError::TooManyPoints {
                found: u32::try_from(n).unwrap_or(u32::MAX),
            });
        }
        let mut problem = Self {
            world: [Vector3::zeros(); MAX_PNP_POINTS],
            image: [Vector2::zeros(); MAX_PNP_POINTS],
            weight: [0.0; MAX_PNP_POINTS],
            active: 0,
            active_count: 0,
            centroid: Vector3::zeros(),
            size: 0.0,
        };
        let mut sum = Vector3::zeros();
        let inputs = world_points.iter().zip(image_points).zip(weights);
        let slots = problem
            .world
            .iter_mut()
            .zip(problem.image.iter_mut())
            .zip(problem.weight.iter_mut());
        for (i, (((p, x), &w), ((pw, px), pwt))) in inputs.zip(slots).enumerate() {
            let index = i as u32;
            if !w.is_finite() {
                return Err(PnpError::NonFinite { index });
            }
            if !(0.0..=1.0).contains(&w) {
                return Err(PnpError::InvalidWeight { index });
            }
            if w == 0.0 {
                // Ignored entirely: unseen keypoints may carry placeholder coordinates.
                continue;
            }
            if !p.coords.iter().chain(x.iter()).all(|v| v.is_finite()) {
                return Err(PnpError::NonFinite { index });
            }
            *pw = p.coords;
            *px = *x;
            *pwt = w;
            problem.active |= 1 << i;
            problem.active_count += 1;
            sum += p.coords;
        }
        if problem.active_count < MIN_PNP_POINTS {
            return Err(PnpError::TooFewPoints {
                found: problem.active_count,
                needed: MIN_PNP_POINTS,
            });
        }
        // Only relative weights matter: scale the largest to 1 so that tiny confidences do
        // not drown the normal equations in rounding.
        let max_weight = problem.weight.iter().copied().fold(0.0, f64::max);
        problem.weight.iter_mut().for_each(|w| *w /= max_weight);
        let centroid = sum / f64::from(problem.active_count);
        let mut scatter = Matrix3::zeros();
        let mut sq = 0.0;
        for (i, p) in problem.world.iter_mut().enumerate() {
            if problem.active & (1 << i) != 0 {
                *p -= centroid;
                scatter += *p * p.transpose();
                sq += p.norm_squared();
            }
        }
        let size = libm::sqrt(sq / f64::from(problem.active_count));
        if !(size.is_finite() && size > 0.0 && scatter.iter().all(|v| v.is_finite())) {
            return Err(PnpError::Degenerate);
        }
        // Collinear (or coincident) world points leave the rotation about their line free:
        // the scatter matrix then has rank 1. Its second invariant (the sum of its principal
        // 2x2 minors, l1 l2 + l1 l3 + l2 l3 for eigenvalues l1 >= l2 >= l3) lies between
        // l1 l2 and 3 l1 l2, and its trace between l1 and 3 l1, so comparing the invariant
        // with the squared trace bounds l2 / l1 within a constant factor.
        let s = scatter / (size * size);
        let trace = s.trace();
        let minors = s.m11 * s.m22 - s.m12 * s.m21 + s.m11 * s.m33 - s.m13 * s.m31 + s.m22 * s.m33
            - s.m23 * s.m32;
        if minors.is_nan() || minors <= COLLINEAR_TOLERANCE * trace * trace {
            return Err(PnpError::Degenerate);
        }
        problem.centroid = centroid;
        problem.size = size;
        Ok(problem)
    }

    /// The used correspondences selected by `mask`: (index, centred world, image, weight).
    fn points(
        &self,
        mask: u32,
    ) -> impl Iterator<Item = (usize, &Vector3<f64>, &Vector2<f64>, f64)> + '_ {
        let mask = mask & self.active;
        self.world
            .iter()
            .zip(self.image.iter())
            .zip(self.weight.iter())
            .enumerate()
            .filter(move |(i, _)| mask & (1u32 << i) != 0)
            .map(|(i, ((p, x), &w))| (i, p, x, w))
    }

    fn min_depth(&self) -> f64 {
        MIN_RELATIVE_DEPTH * self.size
    }
}

/// A pose in the centred world frame: `p_camera = rotation * (p_world - centroid) + translation`.
#[derive(Clone, Copy, Debug)]
struct CentredPose {
    rotation: UnitQuaternion<f64>,
    translation: Vector3<f64>,
}

impl CentredPose {
    fn from_pose(pose: &Pose, problem: &Problem) -> Self {
        Self {
            rotation: pose.rotation,
            translation: pose.translation.vector + pose.rotation * problem.centroid,
        }
    }

    fn to_pose(self, problem: &Problem) -> Pose {
        Pose::from_parts(
            Translation3::from(self.translation - self.rotation * problem.centroid),
            self.rotation,
        )
    }

    fn identity() -> Self {
        Self {
            rotation: UnitQuaternion::identity(),
            translation: Vector3::zeros(),
        }
    }

    fn is_finite(&self) -> bool {
        self.translation.iter().all(|v| v.is_finite())
            && self.rotation.coords.iter().all(|v| v.is_finite())
    }
}

// ---------------------------------------------------------------------------------------
// Public API
// ---------------------------------------------------------------------------------------

/// Global solve: `image_points` are UNDISTORTED NORMALISED image coordinates (x/z, y/z) of
/// `world_points`; `weights` in [0, 1] (keypoint confidences; 0 = ignore).
///
/// SQPnP over all weighted points, robust LM refinement, outlier classification; if some
/// points are outliers, a bounded deterministic RANSAC looks for a larger consensus, and the
/// candidate with the most inliers (then the smallest residual) is returned. Points with
/// weight 0 are not inspected (their coordinates may be anything) and are never inliers.
pub fn solve_pnp(
    world_points: &[Point3<f64>],
    image_points: &[Vector2<f64>],
    weights: &[f64],
    config: &PnpConfig,
) -> Result<PnpSolution, PnpError> {
    config.validate()?;
    let problem = load(world_points, image_points, weights, config)?;
    let direct = sqpnp(&problem, problem.active);
    let mut best = match &direct {
        Ok(start) => Some(polish(&problem, start, config)),
        Err(_) => None,
    };
    let all_agree = best.is_some_and(|c| c.classification.mask == problem.active);
    if !all_agree && config.max_hypotheses > 0 {
        let seed = best.map(|c| c.pose);
        if let Some(hypothesis) = ransac(&problem, config, seed.as_ref()) {
            let candidate = polish(&problem, &hypothesis, config);
            if best.is_none_or(|b| candidate.better_than(&b)) {
                best = Some(candidate);
            }
        }
    }
    match best {
        Some(candidate) => accept(&problem, candidate, config),
        None => Err(direct.err().unwrap_or(PnpError::NoConsensus)),
    }
}

/// Local refinement from a prior pose (the previous tick's pose): weighted robust LM only,
/// with the same outlier classification as [`solve_pnp`]. Used every control tick.
///
/// Fails with [`PnpError::BehindCamera`] when fewer than `min_inliers` (at least 4) weighted
/// points lie in front of the prior camera, and with [`PnpError::NoConsensus`] when the
/// refined pose explains too few points (call [`solve_pnp`] then).
pub fn refine_pnp(
    initial_camera_from_world: &Pose,
    world_points: &[Point3<f64>],
    image_points: &[Vector2<f64>],
    weights: &[f64],
    config: &PnpConfig,
) -> Result<PnpSolution, PnpError> {
    config.validate()?;
    if !pose_is_finite(initial_camera_from_world) {
        return Err(PnpError::NonFinitePrior);
    }
    let problem = load(world_points, image_points, weights, config)?;
    let start = CentredPose::from_pose(initial_camera_from_world, &problem);
    if !start.is_finite() {
        return Err(PnpError::Degenerate);
    }
    let at_start = survey(&problem, &start, config.outlier_threshold);
    if at_start.in_front < config.needed_inliers() {
        return Err(PnpError::BehindCamera);
    }
    let candidate = polish_surveyed(&problem, &start, &at_start, config);
    accept(&problem, candidate, config)
}

/// Validates the correspondences against the configuration's `min_inliers`.
fn load(
    world_points: &[Point3<f64>],
    image_points: &[Vector2<f64>],
    weights: &[f64],
    config: &PnpConfig,
) -> Result<Problem, PnpError> {
    let needed = config.needed_inliers();
    let problem = Problem::new(world_points, image_points, weights).map_err(|e| match e {
        PnpError::TooFewPoints { found, .. } => PnpError::TooFewPoints { found, needed },
        other => other,
    })?;
    if problem.active_count < needed {
        return Err(PnpError::TooFewPoints {
            found: problem.active_count,
            needed,
        });
    }
    Ok(problem)
}
