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
//! `noisy_car_is_at_least_as_accurate_as_the_reference`): median rotation / translation
//! error 0.13 deg / 0.46 cm at 0.5 px, 0.26 deg / 0.94 cm at 1 px, 1.28 deg / 4.9 cm at
//! 5 px. The project's reference for OpenCV's SQPNP on views of that description:
//! 0.19 / 0.66, 0.38 / 1.35, 1.97 / 6.9. With 1-3 of the 14 keypoints replaced by random
//! pixels the medians stay within 1.3x of the clean ones (test `gross_outliers_are_rejected`).
//!
//! Cost (`cargo bench -p firmware_core --bench pnp`, release, 14 keypoints, 1 px noise,
//! criterion medians; measured on a shared 2-core machine while other builds ran, so these
//! are upper bounds): `refine_pnp` from the previous tick's pose 3.7 us (also with 3 of the
//! 14 keypoints replaced by random pixels), from 10 deg / 0.5 m off 7.3 us; `solve_pnp`
//! 5.2 us, 7.4 us at 2 px, 45 us with 3 of the 14 keypoints replaced by random pixels,
//! 7.4 us on the 7 near-coplanar keypoints of a side view. Against OpenCV's SQPNP on the
//! same problems in the same run (`crossvs-timing core --runs 1 --ba-repeats 5`, 2000
//! views of a 14-keypoint car 4-8 m away per noise level, p50 per call): 4.5-4.6 / 4.9-5.0
//! / 5.7-6.0 us against 14.9-15.2 / 14.9-15.2 / 15.4-15.8 us at 0.5 / 1 / 2 px (2.6-3.3x
//! faster), the median rotation error 0.96 / 0.96 / 0.98 of SQPNP's.

use core::fmt;

use nalgebra::{
    Cholesky, Matrix3, Matrix6, Point3, SMatrix, SVector, SymmetricEigen, Translation3,
    UnitQuaternion, Vector2, Vector3, Vector6, SVD,
};

use crate::geometry::{exp_so3, pose_is_finite, rotation_from_matrix, Pose};

/// Most correspondences one call accepts (the bits of [`PnpSolution::inlier_mask`]).
pub const MAX_PNP_POINTS: usize = 32;

/// Largest accepted [`PnpConfig::max_refine_iterations`] (bounds the cost of a call).
pub const MAX_REFINE_ITERATIONS_LIMIT: u32 = 1000;

/// Largest accepted [`PnpConfig::max_hypotheses`] (bounds the cost of a call).
pub const MAX_HYPOTHESES_LIMIT: u32 = 10_000;

/// Fewest correspondences with a positive weight that determine a pose.
pub const MIN_PNP_POINTS: u32 = 4;

/// Points per RANSAC hypothesis (P3P's minimal set).
const SAMPLE_SIZE: usize = 3;

/// SQP iteration cap per starting point (the paper needs fewer than 10 in practice).
const SQP_MAX_ITERATIONS: u32 = 15;

/// SQP stops when the squared norm of a step (radians) falls below this: with quadratic
/// convergence the rotation is then within about 1e-16 of the minimum (LM refines it in any
/// case).
const SQP_STEP_TOLERANCE_SQ: f64 = 1e-16;

/// Times an SQP step is halved before the iteration stops (the cost no longer decreases).
const SQP_HALVINGS: u32 = 8;

/// World points whose scatter has second eigenvalue below about this fraction of the first
/// (see [`Problem::new`]) count as collinear.
const COLLINEAR_TOLERANCE: f64 = 1e-10;

/// Eigenvectors of Omega tried beyond its null space (each from one or both signs).
const SQPNP_EXTRA_STARTS: usize = 1;

/// sqrt(3): the Frobenius norm of a rotation matrix, the scale of SQPnP's starting points.
const SQRT_3: f64 = 1.732_050_807_568_877_2;

/// An eigenvector of Omega scaled by sqrt(3) whose `|M M' - I|_F` is below this is treated
/// as nearly a rotation: SQP starts only from it (its sign chosen for a positive
/// determinant), not also from its opposite. The opposite is then near an improper
/// orthogonal matrix, and its nearest rotation is a half turn away from the first start.
/// Image noise moves the eigenvector off the rotations (`|M M' - I|_F` up to about 0.3 at
/// 2 px for the car at 4-8 m); without noise it is zero except for planar point sets.
const NEARLY_ROTATION: f64 = 0.5;

/// Eigenvalues of Omega below this fraction of the largest count as its null space.
const NULL_SPACE_RELATIVE_TOLERANCE: f64 = 1e-7;

/// LM stops when the rotation step (radians) and the translation step relative to the
/// object's distance both fall below this. Near the minimum the error after a step is far
/// below the step itself (quadratic convergence without noise).
const LM_STEP_TOLERANCE: f64 = 1e-10;

/// The same for the adaptive (classification) pass: 1e-4 rad moves a residual by about
/// 0.05 px at 500 px focal length, irrelevant to the inlier test.
const LM_COARSE_STEP_TOLERANCE: f64 = 1e-4;

/// LM also stops when the distance still to go, predicted from the contraction of the last
/// two steps, is below this fraction of the step tolerance.
const LM_TO_GO_FRACTION: f64 = 1.0;

/// A converged LM step keeps at least this fraction of the cost (see `stalled` in
/// [`levenberg_marquardt`]).
const LM_STALLED_COST_RATIO: f64 = 0.999;

/// Robust cost per point (normalised units squared) below which the residuals count as
/// rounding: an RMS residual of about 1.4e-13.
const LM_ROUNDING_COST: f64 = 1e-26;

/// Largest LM damping before the refinement gives up improving.
const LM_MAX_DAMPING: f64 = 1e12;

/// A point closer to the camera plane than this fraction of the object's size (the RMS
/// distance of the used world points from their centroid) counts as behind the camera: its
/// projection is too ill-conditioned to be an inlier.
pub const MIN_RELATIVE_DEPTH: f64 = 1e-3;

/// The robust scale in use is at least this multiple of the median residual (1.5 x median
/// is about 1.8 sigma for Gaussian image noise).
const SCALE_PER_MEDIAN: f64 = 1.5;

/// Each LM iteration ignores points whose residual exceeds this multiple of the median
/// residual (and the outlier threshold): trimming that copes with gross outliers, which a
/// Huber loss alone does not (its influence is bounded, not zero).
const GATE_PER_MEDIAN: f64 = 3.0;

/// Rounds of "refine on the inliers, re-classify" after the first robust refinement.
const RECLASSIFY_ROUNDS: u32 = 3;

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

type Matrix9 = SMatrix<f64, 9, 9>;
type Vector9 = SVector<f64, 9>;
type Matrix39 = SMatrix<f64, 3, 9>;
type Matrix93 = SMatrix<f64, 9, 3>;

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
// SQPnP
// ---------------------------------------------------------------------------------------

/// Row-major 3x3 matrix of a 9-vector.
fn mat_of(r: &Vector9) -> Matrix3<f64> {
    Matrix3::from_row_slice(r.as_slice())
}

/// 9-vector (row-major) of a 3x3 matrix.
fn vec_of(m: &Matrix3<f64>) -> Vector9 {
    Vector9::from_column_slice(m.transpose().as_slice())
}

/// Newton iterations of the polar decomposition in [`nearest_rotation`].
const POLAR_ITERATIONS: u32 = 10;

/// The rotation closest to `m` in the Frobenius norm, as a matrix.
///
/// With a positive determinant that is the orthogonal factor of the polar decomposition,
/// found by Newton's iteration `X <- (X + X^-T) / 2` (quadratic convergence; a few steps
/// from near a rotation); otherwise, or if that does not settle, from the SVD.
fn nearest_rotation(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    if !m.iter().all(|v| v.is_finite()) {
        return None;
    }
    if m.determinant() > 0.0 {
        let mut x = *m;
        for _ in 0..POLAR_ITERATIONS {
            let Some(inverse) = x.try_inverse() else {
                break;
            };
            let next = (x + inverse.transpose()) * 0.5;
            let change = (next - x).norm_squared();
            x = next;
            if change < 1e-24 {
                let orthogonality = (x * x.transpose() - Matrix3::identity()).norm_squared();
                if orthogonality < 1e-24 && x.iter().all(|v| v.is_finite()) {
                    return Some(x);
                }
                break;
            }
        }
    }
    let svd = SVD::try_new_unordered(*m, true, true, f64::EPSILON, 200)?;
    let mut u = svd.u?;
    let v_t = svd.v_t?;
    if (u * v_t).determinant() < 0.0 {
        // Flip the direction of the smallest singular value.
        let s = svd.singular_values;
        let k = if s.x <= s.y && s.x <= s.z {
            0
        } else if s.y <= s.z {
            1
        } else {
            2
        };
        u.column_mut(k).neg_mut();
    }
    let r = u * v_t;
    r.iter().all(|v| v.is_finite()).then_some(r)
}

/// The SQPnP quadratic: `r' Omega r` is the (weighted) squared object-space error of the
/// rotation `r` (row-major) with the optimal translation `t = P r`.
struct Quadratic {
    omega: Matrix9,
    p: Matrix39,
}

impl Quadratic {
    /// Builds Omega and P over the correspondences in `mask`, world points scaled by
    /// `1 / problem.size` for conditioning.
    fn new(problem: &Problem, mask: u32) -> Option<Self> {
        let inv_size = 1.0 / problem.size;
        // Per point, Q = w (I - u u') with u the unit ray of (x, y, 1) projects onto the plane
        // orthogonal to the ray, so |Q (R M + t)| is the distance of the point from its line
        // of sight; A r = R M with A = I3 (x) M'. Then Q A = w (I3 (x) M' - u g') and
        // A' Q A = w (I3 (x) M M' - g g') with g = A' u = u (x) M: sums of a Kronecker
        // product with the identity and of rank-one terms.
        let mut q_sum = Matrix3::zeros();
        let mut scatter = Matrix3::zeros();
        let mut first = Vector3::zeros();
        let mut qa_rank = Matrix39::zeros();
        let mut omega = Matrix9::zeros();
        for (_, p, x, w) in problem.points(mask) {
            let m = p * inv_size;
            let u = Vector3::new(x.x, x.y, 1.0).normalize();
            q_sum += (Matrix3::identity() - u * u.transpose()) * w;
            scatter += m * m.transpose() * w;
            first += m * w;
            let g = Vector9::from_column_slice(&[
                u.x * m.x,
                u.x * m.y,
                u.x * m.z,
                u.y * m.x,
                u.y * m.y,
                u.y * m.z,
                u.z * m.x,
                u.z * m.y,
                u.z * m.z,
            ]);
            omega.ger(-w, &g, &g, 1.0);
            qa_rank.ger(w, &u, &g, 1.0);
        }
        let identity = Matrix3::identity();
        omega += identity.kronecker(&scatter);
        let qa_sum = identity.kronecker(&first.transpose()) - qa_rank;
        // t = -(sum Q)^-1 (sum Q A) r minimises the error for a given r.
        let p = -(q_sum.try_inverse()? * qa_sum);
        omega += qa_sum.transpose() * p;
        // Symmetrise away rounding.
        let omega = (omega + omega.transpose()) * 0.5;
        (omega.iter().all(|v| v.is_finite()) && p.iter().all(|v| v.is_finite()))
            .then_some(Self { omega, p })
    }

    fn cost(&self, r: &Vector9) -> f64 {
        r.dot(&(self.omega * r))
    }

    /// Newton's method on the rotation group from the rotation `r0`: minimises
    /// `r' Omega r` over rotations `exp([w]x) R`, every iterate a rotation. Each step solves
    /// the 3x3 Newton system of the cost in `w` (gradient `2 T' Omega r`, Hessian
    /// `2 T' Omega T` plus the curvature of the exponential map, `T` the tangent directions
    /// `[e_k]x R`); where that Hessian is not positive definite (far from a minimum), the
    /// Gauss-Newton matrix `2 T' Omega T` replaces it. A step is halved until the cost does
    /// not grow. Returns the final rotation.
    fn sqp(&self, r0: &Matrix3<f64>) -> Option<Matrix3<f64>> {
        let mut rot = *r0;
        let r = vec_of(&rot);
        let mut y = self.omega * r;
        let mut cost = r.dot(&y);
        for _ in 0..SQP_MAX_ITERATIONS {
            let r1: Vector3<f64> = rot.row(0).transpose();
            let r2: Vector3<f64> = rot.row(1).transpose();
            let r3: Vector3<f64> = rot.row(2).transpose();
            let z = Vector3::zeros();
            let stack = |a: &Vector3<f64>, b: &Vector3<f64>, c: &Vector3<f64>| {
                Vector9::from_column_slice(&[a.x, a.y, a.z, b.x, b.y, b.z, c.x, c.y, c.z])
            };
            // d r / d w_k = vec([e_k]x R).
            let tangent = Matrix93::from_columns(&[
                stack(&z, &(-r3), &r2),
                stack(&r3, &z, &(-r1)),
                stack(&(-r2), &r1, &z),
            ]);
            let gauss_newton = tangent.transpose() * (self.omega * tangent) * 2.0;
            let grad = tangent.transpose() * y * 2.0;
            // Second derivatives of exp: d2 R / d w_k d w_l = (E_k E_l + E_l E_k) R / 2 with
            // E_k E_l + E_l E_k = e_l e_k' + e_k e_l' - 2 delta_kl I; against Y = mat(Omega r)
            // that is (M_kl + M_lk) / 2 - delta_kl tr M with M = Y R'.
            let m = mat_of(&y) * rot.transpose();
            let hessian =
                gauss_newton + m + m.transpose() - Matrix3::identity() * (2.0 * m.trace());
            let newton = Cholesky::new(hessian)
                .or_else(|| Cholesky::new(gauss_newton))?
                .solve(&(-grad));
            let mut w = newton;
            let mut accepted = false;
            for _ in 0..SQP_HALVINGS {
                let candidate = exp_so3(&w).to_rotation_matrix().into_inner() * rot;
                let rc = vec_of(&candidate);
                let yc = self.omega * rc;
                let cc = rc.dot(&yc);
                if !cc.is_finite() {
                    return None;
                }
                if cc <= cost {
                    rot = candidate;
                    y = yc;
                    cost = cc;
                    accepted = true;
                    break;
                }
                w *= 0.5;
            }
            if !accepted || w.norm_squared() < SQP_STEP_TOLERANCE_SQ {
                break;
            }
        }
        rot.iter().all(|v| v.is_finite()).then_some(rot)
    }
}

/// Number of the points in `mask` in front of the camera at `pose`.
fn count_in_front(problem: &Problem, mask: u32, pose: &CentredPose) -> u32 {
    let rot = pose.rotation.to_rotation_matrix();
    let min_depth = problem.min_depth();
    problem
        .points(mask)
        .filter(|(_, p, _, _)| (rot * *p + pose.translation).z > min_depth)
        .count() as u32
}

/// Inverse iterations allowed when looking for the smallest eigenvector of Omega.
const INVERSE_ITERATIONS: u32 = 12;

/// Inverse iteration stops once the unit iterate moves by less than the square root of this
/// (1e-4): the eigenvector only seeds SQP, from its nearest rotation, which image noise
/// already puts further than that from the minimum.
const INVERSE_ITERATION_TOLERANCE_SQ: f64 = 1e-8;

/// The smallest eigenvector of Omega, found by inverse iteration, when the smallest
/// eigenvalue is provably above the null-space tolerance (Omega minus that much of the
/// identity has a Cholesky factor; the tolerance relative to the trace, which bounds the
/// largest eigenvalue from above): the common, non-planar case, where the full
/// decomposition is not needed. `None` otherwise or if the iteration converges slowly.
fn isolated_smallest_eigenvector(omega: &Matrix9) -> Option<Vector9> {
    let trace = omega.trace();
    if !(trace.is_finite() && trace > 0.0) {
        return None;
    }
    let shift = NULL_SPACE_RELATIVE_TOLERANCE * trace;
    let chol = Cholesky::new(omega - Matrix9::identity() * shift)?;
    // A fixed start with no special relation to rotations.
    let mut x = Vector9::from_column_slice(&[1.0, 0.7, 0.3, -0.4, 1.1, 0.2, 0.5, -0.9, 1.3]);
    x /= x.norm();
    for _ in 0..INVERSE_ITERATIONS {
        let mut y = chol.solve(&x);
        let n = y.norm();
        if !(n.is_finite() && n > 0.0) {
            return None;
        }
        y /= n;
        if y.dot(&x) < 0.0 {
            y = -y;
        }
        let change = (y - x).norm_squared();
        x = y;
        if change < INVERSE_ITERATION_TOLERANCE_SQ {
            return Some(x);
        }
    }
    None
}

/// Whether the second smallest eigenvalue of Omega exceeds `bound`. For any unit `u` and
/// `rho >= 0` the smallest eigenvalue of `Omega + rho u u'` is at most the second smallest
/// of Omega (interlacing), so a Cholesky factor of `Omega + rho u u' - bound I` proves it;
/// with `u` the smallest eigenvector and `rho` the trace the test is also sharp.
fn second_eigenvalue_exceeds(omega: &Matrix9, u: &Vector9, bound: f64) -> bool {
    let deflated = omega + u * u.transpose() * omega.trace() - Matrix9::identity() * bound;
    Cholesky::new(deflated).is_some()
}

/// The best feasible SQP minimum found so far.
struct Search {
    best: Option<(f64, CentredPose)>,
    /// A minimum had most points behind the camera.
    behind: bool,
}

impl Search {
    /// SQP from the eigenvector `e` (unit) of Omega: from the nearest rotation of
    /// `sqrt(3) e`, sign chosen for a positive determinant, and unless that is nearly a
    /// rotation, also from the opposite sign.
    fn start_from(&mut self, quad: &Quadratic, problem: &Problem, mask: u32, e: &Vector9) {
        let points_in_mask = (mask & problem.active).count_ones();
        let mut e = e * SQRT_3;
        if mat_of(&e).determinant() < 0.0 {
            e = -e;
        }
        // An eigenvector that is nearly a rotation starts SQP next to its minimum; the
        // opposite sign is then a reflection of it, far from any better one.
        let m = mat_of(&e);
        let nearly_rotation = (m * m.transpose() - Matrix3::identity()).norm() < NEARLY_ROTATION;
        let signs: &[f64] = if nearly_rotation {
            &[1.0]
        } else {
            &[1.0, -1.0]
        };
        for &sign in signs {
            let Some(start) = nearest_rotation(&mat_of(&(e * sign))) else {
                continue;
            };
            let Some(rot) = quad.sqp(&start) else {
                continue;
            };
            let r = vec_of(&rot);
            let cost = quad.cost(&r);
            let translation = quad.p * r * problem.size;
            let rotation = rotation_from_matrix(&rot);
            let pose = CentredPose {
                rotation,
                translation,
            };
            if !(cost.is_finite() && pose.is_finite()) {
                continue;
            }
            if 2 * count_in_front(problem, mask, &pose) <= points_in_mask {
                self.behind = true;
                continue;
            }
            if self.best.is_none_or(|(c, _)| cost < c) {
                self.best = Some((cost, pose));
            }
        }
    }
}

/// Globally optimal SQPnP over the correspondences in `mask`: the pose minimising the
/// weighted object-space error with a majority of the points in front of the camera.
fn sqpnp(problem: &Problem, mask: u32) -> Result<CentredPose, PnpError> {
    let quad = Quadratic::new(problem, mask).ok_or(PnpError::Degenerate)?;
    // The common case first: no null space, SQP from the smallest eigenvector, and a
    // minimum below 3 lambda_2, which ends the search below (without eigen-decomposition).
    if let Some(e) = isolated_smallest_eigenvector(&quad.omega) {
        let mut search = Search {
            best: None,
            behind: false,
        };
        search.start_from(&quad, problem, mask, &e);
        if let Some((cost, pose)) = search.best {
            if second_eigenvalue_exceeds(&quad.omega, &e, cost / 3.0) {
                return Ok(pose);
            }
        }
    }
    sqpnp_decomposed(problem, mask, &quad)
}

/// [`sqpnp`] from the full eigen-decomposition of Omega.
fn sqpnp_decomposed(
    problem: &Problem,
    mask: u32,
    quad: &Quadratic,
) -> Result<CentredPose, PnpError> {
    let eig = SymmetricEigen::try_new(quad.omega, 1e-15, 500).ok_or(PnpError::Degenerate)?;
    let mut order = [0usize, 1, 2, 3, 4, 5, 6, 7, 8];
    order.sort_unstable_by(|&a, &b| {
        let ea = eig.eigenvalues.get(a).copied().unwrap_or(f64::INFINITY);
        let eb = eig.eigenvalues.get(b).copied().unwrap_or(f64::INFINITY);
        ea.total_cmp(&eb)
    });
    let largest = eig.eigenvalues.max();
    let null_tol = NULL_SPACE_RELATIVE_TOLERANCE * largest.max(f64::MIN_POSITIVE);
    let null_dim = eig.eigenvalues.iter().filter(|&&l| l <= null_tol).count();
    let min_starts = null_dim.max(1);
    let mut search = Search {
        best: None,
        behind: false,
    };
    for (rank, &k) in order.iter().enumerate() {
        let lambda = eig.eigenvalues.get(k).copied().unwrap_or(f64::INFINITY);
        if rank >= min_starts {
            // Starting at sqrt(3) e_k costs 3 lambda_k: once the best minimum is below that,
            // the remaining eigenvectors cannot start closer to a better one. A spectrum so
            // flat that this never happens means gross outliers (a meaningless optimum, left
            // to RANSAC) or no structure at all: the extra starts are capped.
            if rank >= min_starts + SQPNP_EXTRA_STARTS {
                break;
            }
            match search.best {
                Some((cost, _)) if cost <= 3.0 * lambda => break,
                _ => {}
            }
        }
        let e = eig.eigenvectors.column(k).into_owned();
        search.start_from(quad, problem, mask, &e);
    }
    match search.best {
        Some((_, pose)) => Ok(pose),
        None if search.behind => Err(PnpError::BehindCamera),
        None => Err(PnpError::Degenerate),
    }
}

// ---------------------------------------------------------------------------------------
// Robust Levenberg-Marquardt refinement
// ---------------------------------------------------------------------------------------

/// Robust loss rho(r) of a residual norm `r` at scale `k`.
fn rho(loss: RobustLoss, r: f64, k: f64) -> f64 {
    match loss {
        RobustLoss::Huber => {
            if r <= k {
                0.5 * r * r
            } else {
                k * (r - 0.5 * k)
            }
        }
        RobustLoss::Cauchy => 0.5 * k * k * libm::log1p((r / k) * (r / k)),
    }
}

/// IRLS weight rho'(r) / r.
fn irls_weight(loss: RobustLoss, r: f64, k: f64) -> f64 {
    match loss {
        RobustLoss::Huber => {
            if r <= k {
                1.0
            } else {
                k / r
            }
        }
        RobustLoss::Cauchy => 1.0 / (1.0 + (r / k) * (r / k)),
    }
}

/// Curvature of the loss along the residual, rho''(r), clamped at 0 (the redescending part
/// of Cauchy would make the normal equations indefinite).
fn radial_curvature(loss: RobustLoss, r: f64, k: f64) -> f64 {
    match loss {
        RobustLoss::Huber => {
            if r <= k {
                1.0
            } else {
                0.0
            }
        }
        RobustLoss::Cauchy => {
            let s = (r / k) * (r / k);
            ((1.0 - s) / ((1.0 + s) * (1.0 + s))).max(0.0)
        }
    }
}

/// Reprojection residual of one point, `None` when it is not in front of the camera.
fn residual(
    rot: &Matrix3<f64>,
    t: &Vector3<f64>,
    p: &Vector3<f64>,
    x: &Vector2<f64>,
    min_depth: f64,
) -> Option<(Vector3<f64>, Vector2<f64>)> {
    let pc = rot * p + t;
    if pc.z.is_nan() || pc.z <= min_depth {
        return None;
    }
    let inv_z = 1.0 / pc.z;
    let e = Vector2::new(pc.x * inv_z - x.x, pc.y * inv_z - x.y);
    e.iter().all(|v| v.is_finite()).then_some((pc, e))
}

/// Median of `values` (reordered in place); `None` when empty.
fn median_of(values: &mut [f64]) -> Option<f64> {
    let n = values.len();
    if n == 0 {
        return None;
    }
    let (below, mid, _) = values.select_nth_unstable_by(n / 2, f64::total_cmp);
    let upper = *mid;
    if n % 2 == 1 {
        return Some(upper);
    }
    let lower = below.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some(0.5 * (lower + upper))
}

/// Inliers at one pose: residual within the threshold, in front of the camera.
#[derive(Clone, Copy)]
struct Classification {
    mask: u32,
    /// Sum of the inliers' squared residual norms.
    sq: f64,
}

/// Residual statistics of all used points at one pose (one pass).
struct Survey {
    classification: Classification,
    /// Number of used points in front of the camera.
    in_front: u32,
    /// Median residual norm over the points in front of the camera.
    median: Option<f64>,
}

fn survey(problem: &Problem, pose: &CentredPose, threshold: f64) -> Survey {
    let rot = pose.rotation.to_rotation_matrix().into_inner();
    let min_depth = problem.min_depth();
    let mut norms = [0.0f64; MAX_PNP_POINTS];
    let mut n = 0usize;
    let mut classification = Classification { mask: 0, sq: 0.0 };
    for (i, p, x, _) in problem.points(problem.active) {
        if let Some((_, e)) = residual(&rot, &pose.translation, p, x, min_depth) {
            let r2 = e.norm_squared();
            if r2 <= threshold * threshold {
                classification.mask |= 1 << i;
                classification.sq += r2;
            }
            if let Some(slot) = norms.get_mut(n) {
                *slot = libm::sqrt(r2);
                n += 1;
            }
        }
    }
    Survey {
        classification,
        in_front: n as u32,
        median: norms.get_mut(..n).and_then(median_of),
    }
}

/// How [`levenberg_marquardt`] weighs the points.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Mode {
    /// Robust scale and trimming gate adapt to the median residual every iteration: finds
    /// the basin from a distant start despite gross outliers. Stops at a coarse tolerance:
    /// it only has to classify the points.
    Adaptive,
    /// The configured robust scale, no trimming: a fixed objective, so the result does not
    /// depend on the starting point. Runs to full precision.
    Fixed,
}

/// Robust scale and trimming gate of an objective.
#[derive(Clone, Copy, PartialEq)]
struct Weighting {
    scale: f64,
    gate: f64,
}

impl Weighting {
    fn new(mode: Mode, config: &PnpConfig, median: f64) -> Self {
        match mode {
            // Wide while the pose is far off, down to the configured scale and the outlier
            // threshold once it fits.
            Mode::Adaptive => Self {
                scale: config.robust_scale.max(SCALE_PER_MEDIAN * median),
                gate: config.outlier_threshold.max(GATE_PER_MEDIAN * median),
            },
            Mode::Fixed => Self {
                scale: config.robust_scale,
                gate: f64::INFINITY,
            },
        }
    }
}

/// Projections and residuals of all used points at one pose.
struct Residuals {
    /// Projection (u, v) and inverse depth per point.
    proj: [Vector3<f64>; MAX_PNP_POINTS],
    /// Residual vector and its norm per point.
    err: [Vector3<f64>; MAX_PNP_POINTS],
    /// Points in front of the camera.
    front: u32,
    classification: Classification,
    /// Median residual norm over the points of the fitted mask in front of the camera.
    median: Option<f64>,
}

/// Projects every used point at `pose`, classifies it against `threshold`, and takes the
/// median residual over `mask`.
fn evaluate(
    problem: &Problem,
    pose: &CentredPose,
    mask: u32,
    threshold: f64,
    want_median: bool,
) -> Residuals {
    let rot = pose.rotation.to_rotation_matrix().into_inner();
    let min_depth = problem.min_depth();
    let th2 = threshold * threshold;
    let mut res = Residuals {
        proj: [Vector3::zeros(); MAX_PNP_POINTS],
        err: [Vector3::zeros(); MAX_PNP_POINTS],
        front: 0,
        classification: Classification { mask: 0, sq: 0.0 },
        median: None,
    };
    let mut norms = [0.0f64; MAX_PNP_POINTS];
    let mut n_norms = 0usize;
    let inputs = problem.world.iter().zip(problem.image.iter());
    let outputs = res.proj.iter_mut().zip(res.err.iter_mut());
    for (i, ((p, x), (proj, err))) in inputs.zip(outputs).enumerate() {
        let bit = 1u32 << i;
        if problem.active & bit == 0 {
            continue;
        }
        let Some((pc, e)) = residual(&rot, &pose.translation, p, x, min_depth) else {
            continue;
        };
        let inv_z = 1.0 / pc.z;
        let r2 = e.norm_squared();
        let r = libm::sqrt(r2);
        *proj = Vector3::new(pc.x * inv_z, pc.y * inv_z, inv_z);
        *err = Vector3::new(e.x, e.y, r);
        res.front |= bit;
        if r2 <= th2 {
            res.classification.mask |= bit;
            res.classification.sq += r2;
        }
        if want_median && mask & bit != 0 {
            if let Some(slot) = norms.get_mut(n_norms) {
                *slot = r;
                n_norms += 1;
            }
        }
    }
    if want_median {
        res.median = norms.get_mut(..n_norms).and_then(median_of);
    }
    res
}

/// The points of `mask` in front of the camera with a residual within the gate.
fn within_gate(res: &Residuals, mask: u32, gate: f64) -> u32 {
    let mut set = 0u32;
    for (i, err) in res.err.iter().enumerate() {
        let bit = 1u32 << i;
        if mask & res.front & bit != 0 && err.z <= gate {
            set |= bit;
        }
    }
    set
}

/// Robust cost of the points of `set`; `None` if one is not in front of the camera.
fn robust_cost(
    problem: &Problem,
    res: &Residuals,
    set: u32,
    loss: RobustLoss,
    scale: f64,
) -> Option<f64> {
    if set & !res.front != 0 {
        return None;
    }
    let mut cost = 0.0;
    for (i, (err, w)) in res.err.iter().zip(problem.weight.iter()).enumerate() {
        if set & (1u32 << i) != 0 {
            cost += w * rho(loss, err.z, scale);
        }
    }
    Some(cost)
}

/// The robust (IRLS) normal equations `J' W J`, `J' W e` of the points of `set`.
fn normal_equations(
    problem: &Problem,
    res: &Residuals,
    set: u32,
    loss: RobustLoss,
    scale: f64,
) -> (Matrix6<f64>, Vector6<f64>) {
    let mut upper = [0.0f64; 20];
    // The full upper triangle (21 entries) of the rank-one corrections.
    let mut corrections = [0.0f64; 21];
    let mut gradient = [0.0f64; 6];
    let items = res
        .proj
        .iter()
        .zip(res.err.iter())
        .zip(problem.weight.iter());
    for (i, ((proj, err), w)) in items.enumerate() {
        if set & (1u32 << i) == 0 {
            continue;
        }
        let wi = w * irls_weight(loss, err.z, scale);
        // The loss's Hessian in the residual e is rho'/r (I - n n') + rho'' n n' with
        // n = e / r: the IRLS weight across the residual, the curvature along it. With
        // the IRLS weight alone, points on the linear part of Huber would make LM converge
        // linearly; with the curvature it converges like Gauss-Newton.
        let radial = w * radial_curvature(loss, err.z, scale) - wi;
        let (u, v, iz) = (proj.x, proj.y, proj.z);
        // d(u, v) / d(omega, v) for the left perturbation p_c' = exp(omega) p_c + v:
        // ju = (-uv, 1 + u^2, -v, 1/z, 0, -u/z), jv = (-(1 + v^2), uv, u, 0, 1/z, -v/z).
        let uv = u * v;
        let [a1, a2, a3, a4, a6] = [-uv, 1.0 + u * u, -v, iz, -u * iz];
        let [b1, b2, b3, b5, b6] = [-(1.0 + v * v), uv, u, iz, -v * iz];
        let (eu, ev) = (err.x * wi, err.y * wi);
        let (wa1, wa2, wa3, wa4, wa6) = (wi * a1, wi * a2, wi * a3, wi * a4, wi * a6);
        let (wb1, wb2, wb3, wb5, wb6) = (wi * b1, wi * b2, wi * b3, wi * b5, wi * b6);
        // Upper triangle row by row, without entry (3, 4) = a4 a5 + b4 b5 = 0.
        let terms = [
            wa1 * a1 + wb1 * b1,
            wa1 * a2 + wb1 * b2,
            wa1 * a3 + wb1 * b3,
            wa1 * a4,
            wb1 * b5,
            wa1 * a6 + wb1 * b6,
            wa2 * a2 + wb2 * b2,
            wa2 * a3 + wb2 * b3,
            wa2 * a4,
            wb2 * b5,
            wa2 * a6 + wb2 * b6,
            wa3 * a3 + wb3 * b3,
            wa3 * a4,
            wb3 * b5,
            wa3 * a6 + wb3 * b6,
            wa4 * a4,
            wa4 * a6,
            wb5 * b5,
            wb5 * b6,
            wa6 * a6 + wb6 * b6,
        ];
        for (acc, t) in upper.iter_mut().zip(terms) {
            *acc += t;
        }
        if radial != 0.0 && err.z > 0.0 {
            // Rank-one correction radial g g', g = J' n.
            let (nu, nv) = (err.x / err.z, err.y / err.z);
            let g = [
                a1 * nu + b1 * nv,
                a2 * nu + b2 * nv,
                a3 * nu + b3 * nv,
                a4 * nu,
                b5 * nv,
                a6 * nu + b6 * nv,
            ];
            let mut slot = 0;
            for (row, gr) in g.iter().enumerate() {
                for gc in g.iter().skip(row) {
                    if let Some(acc) = corrections.get_mut(slot) {
                        *acc += radial * gr * gc;
                    }
                    slot += 1;
                }
            }
        }
        let grad = [
            a1 * eu + b1 * ev,
            a2 * eu + b2 * ev,
            a3 * eu + b3 * ev,
            a4 * eu,
            b5 * ev,
            a6 * eu + b6 * ev,
        ];
        for (acc, g) in gradient.iter_mut().zip(grad) {
            *acc += g;
        }
    }
    let [u00, u01, u02, u03, u04, u05, u11, u12, u13, u14, u15, u22, u23, u24, u25, u33, u35, u44, u45, u55] =
        upper;
    #[rustfmt::skip]
    let mut jtj = Matrix6::new(
        u00, u01, u02, u03, u04, u05,
        u01, u11, u12, u13, u14, u15,
        u02, u12, u22, u23, u24, u25,
        u03, u13, u23, u33, 0.0, u35,
        u04, u14, u24, 0.0, u44, u45,
        u05, u15, u25, u35, u45, u55,
    );
    let mut slot = 0;
    for row in 0..6 {
        for col in row..6 {
            let c = corrections.get(slot).copied().unwrap_or(0.0);
            if let Some(e) = jtj.get_mut((row, col)) {
                *e += c;
            }
            if col != row {
                if let Some(e) = jtj.get_mut((col, row)) {
                    *e += c;
                }
            }
            slot += 1;
        }
    }
    (jtj, Vector6::from(gradient))
}

/// What [`levenberg_marquardt`] returns.
struct Refined {
    pose: CentredPose,
    iterations: u32,
    /// Classification of all used points at `pose`.
    classification: Classification,
    /// The points whose fixed objective `pose` minimises to full precision, if it does.
    fitted: Option<u32>,
}

/// Weighted robust LM on the reprojection error of the points in `mask`, from `start`.
fn levenberg_marquardt(
    problem: &Problem,
    mask: u32,
    start: &CentredPose,
    config: &PnpConfig,
    mode: Mode,
) -> Refined {
    let loss = config.robust_loss;
    let threshold = config.outlier_threshold;
    let adaptive = mode == Mode::Adaptive;
    // The adaptive objective equals the fixed one on the points within the threshold once
    // its weighting reaches the floor; from there on it runs to full precision.
    let floor = Weighting {
        scale: config.robust_scale,
        gate: threshold,
    };
    let mut pose = *start;
    let mut res = evaluate(problem, &pose, mask, threshold, adaptive);
    let mut fitted = None;
    let mut damping = 1e-4;
    let mut iterations = 0;
    let mut previous_step = f64::INFINITY;
    while iterations < config.max_refine_iterations {
        let weighting = Weighting::new(mode, config, res.median.unwrap_or(0.0));
        let set = within_gate(&res, mask, weighting.gate);
        if set.count_ones() < 3 {
            break;
        }
        let Some(cost) = robust_cost(problem, &res, set, loss, weighting.scale) else {
            break;
        };
        let (jtj, jte) = normal_equations(problem, &res, set, loss, weighting.scale);
        iterations += 1;
        let tolerance = if adaptive && weighting != floor {
            LM_COARSE_STEP_TOLERANCE
        } else {
            LM_STEP_TOLERANCE
        };
        // Step size in radians (translation relative to the object's distance).
        let depth = pose.translation.norm().max(problem.size);
        let step_size = |delta: &Vector6<f64>| {
            delta
                .fixed_rows::<3>(0)
                .norm()
                .max(delta.fixed_rows::<3>(3).norm() / depth)
        };
        let mut accepted = None;
        let mut converged = false;
        while damping <= LM_MAX_DAMPING {
            let a = jtj + Matrix6::from_diagonal(&jtj.diagonal().map(|d| damping * d.max(1e-12)));
            let Some(chol) = Cholesky::new(a) else {
                damping *= 10.0;
                continue;
            };
            let delta = chol.solve(&(-jte));
            let omega: Vector3<f64> = delta.fixed_rows::<3>(0).into_owned();
            let shift: Vector3<f64> = delta.fixed_rows::<3>(3).into_owned();
            let dq = exp_so3(&omega);
            let trial = CentredPose {
                rotation: UnitQuaternion::new_normalize((dq * pose.rotation).into_inner()),
                translation: dq * pose.translation + shift,
            };
            if trial.is_finite() {
                let at_trial = evaluate(problem, &trial, mask, threshold, adaptive);
                let trial_cost = robust_cost(problem, &at_trial, set, loss, weighting.scale);
                if let Some(c) = trial_cost.filter(|&c| c <= cost) {
                    damping = (damping * 0.1).max(1e-12);
                    accepted = Some((trial, delta, at_trial, c));
                    break;
                }
            }
            if step_size(&delta) < tolerance {
                // Not even a step this small lowers the cost: the pose is the minimum to
                // within the tolerance (more damping would only shorten the step).
                converged = true;
                break;
            }
            damping *= 10.0;
        }
        if converged {
            if tolerance == LM_STEP_TOLERANCE {
                fitted = Some(set);
            }
            break;
        }
        let Some((trial, delta, at_trial, trial_cost)) = accepted else {
            break;
        };
        pose = trial;
        res = at_trial;
        // With the contraction rate seen from the previous step, the distance still to go
        // is about step * rate / (1 - rate).
        let step = step_size(&delta);
        let rate = step / previous_step;
        let to_go = if previous_step.is_finite() && rate < 0.5 {
            step * rate / (1.0 - rate)
        } else {
            step
        };
        previous_step = step;
        // A tiny step that still removed much of the cost was held back by the damping
        // (along a weakly determined direction), not a sign of convergence: without noise
        // the cost falls to rounding level, with noise it hardly changes near the minimum.
        let stalled = trial_cost >= LM_STALLED_COST_RATIO * cost
            || trial_cost <= LM_ROUNDING_COST * f64::from(set.count_ones());
        if (step < tolerance || to_go < LM_TO_GO_FRACTION * tolerance)
            && (stalled || tolerance != LM_STEP_TOLERANCE)
        {
            if tolerance == LM_STEP_TOLERANCE {
                fitted = Some(set);
            }
            break;
        }
    }
    Refined {
        pose,
        iterations,
        classification: res.classification,
        fitted,
    }
}

/// A finished candidate.
#[derive(Clone, Copy)]
struct Candidate {
    pose: CentredPose,
    classification: Classification,
    iterations: u32,
}

impl Candidate {
    fn count(&self) -> u32 {
        self.classification.mask.count_ones()
    }

    /// More inliers win; equal counts, the smaller residual.
    fn better_than(&self, other: &Candidate) -> bool {
        self.count() > other.count()
            || (self.count() == other.count() && self.classification.sq < other.classification.sq)
    }

    fn into_solution(self, problem: &Problem) -> PnpSolution {
        let count = self.count();
        PnpSolution {
            camera_from_world: self.pose.to_pose(problem),
            inlier_mask: self.classification.mask,
            inlier_count: count,
            rms_residual: libm::sqrt(self.classification.sq / f64::from(count.max(1))),
            iterations: self.iterations,
        }
    }
}

/// Refinement from `start`: an adaptive robust LM pass over all used points (skipped when
/// the start already fits: its trimming gate is the outlier threshold), then rounds of
/// fixed-objective LM on the inliers and re-classification.
fn polish(problem: &Problem, start: &CentredPose, config: &PnpConfig) -> Candidate {
    polish_surveyed(
        problem,
        start,
        &survey(problem, start, config.outlier_threshold),
        config,
    )
}

/// [`polish`] with the start's survey already taken.
fn polish_surveyed(
    problem: &Problem,
    start: &CentredPose,
    at_start: &Survey,
    config: &PnpConfig,
) -> Candidate {
    let mut pose = *start;
    let mut classification = at_start.classification;
    let mut iterations = 0;
    let mut fitted = 0;
    let Some(median) = at_start.median else {
        return Candidate {
            pose,
            classification,
            iterations,
        };
    };
    // The start fits when its trimming gate is already the outlier threshold: the inliers
    // then have residuals of a third of it or less, the classification is meaningful and
    // the fixed objective on them (re-classified below) converges from here. The robust
    // scale playing no part, noise above the configured scale does not trigger the pass.
    let fits = Weighting::new(Mode::Adaptive, config, median).gate == config.outlier_threshold;
    if !fits || classification.mask.count_ones() < MIN_PNP_POINTS {
        let r = levenberg_marquardt(problem, problem.active, start, config, Mode::Adaptive);
        pose = r.pose;
        classification = r.classification;
        iterations = r.iterations;
        fitted = r.fitted.unwrap_or(0);
    }
    for _ in 0..RECLASSIFY_ROUNDS {
        let mask = classification.mask;
        if mask == fitted || mask.count_ones() < MIN_PNP_POINTS {
            break;
        }
        fitted = mask;
        let r = levenberg_marquardt(problem, mask, &pose, config, Mode::Fixed);
        pose = r.pose;
        classification = r.classification;
        iterations = iterations.saturating_add(r.iterations);
    }
    Candidate {
        pose,
        classification,
        iterations,
    }
}

/// Checks the final candidate: finite, enough inliers (all in front by classification).
fn accept(
    problem: &Problem,
    candidate: Candidate,
    config: &PnpConfig,
) -> Result<PnpSolution, PnpError> {
    if candidate.count() < config.needed_inliers() {
        return Err(PnpError::NoConsensus);
    }
    let solution = candidate.into_solution(problem);
    if !pose_is_finite(&solution.camera_from_world) || !solution.rms_residual.is_finite() {
        return Err(PnpError::Degenerate);
    }
    Ok(solution)
}

// ---------------------------------------------------------------------------------------
// P3P (the RANSAC hypothesis generator)
// ---------------------------------------------------------------------------------------

/// Coefficients of a polynomial, lowest degree first.
type Poly<const N: usize> = [f64; N];

/// Product of a quadratic and a quadratic, or of lower degrees padded with zeros.
fn poly_mul(a: &Poly<3>, b: &Poly<3>) -> Poly<5> {
    let mut out = [0.0; 5];
    for (i, ai) in a.iter().enumerate() {
        for (j, bj) in b.iter().enumerate() {
            if let Some(o) = out.get_mut(i + j) {
                *o += ai * bj;
            }
        }
    }
    out
}

/// Real roots of `c[0] + c[1] x + c[2] x^2`, written into `out`; returns how many.
fn quadratic_roots(c: &Poly<3>, out: &mut [f64]) -> usize {
    let [c0, c1, c2] = *c;
    let scale = c0.abs().max(c1.abs()).max(c2.abs());
    if !(scale.is_finite() && scale > 0.0) {
        return 0;
    }
    let (c0, c1, c2) = (c0 / scale, c1 / scale, c2 / scale);
    let mut roots = [0.0; 2];
    let n = if c2.abs() < 1e-14 {
        if c1.abs() < 1e-14 {
            0
        } else {
            roots[0] = -c0 / c1;
            1
        }
    } else {
        let disc = c1 * c1 - 4.0 * c2 * c0;
        // A slightly negative discriminant is a double root blurred by rounding.
        let disc = if disc < 0.0 && disc > -1e-12 {
            0.0
        } else {
            disc
        };
        if disc < 0.0 {
            0
        } else {
            // The numerically stable pair of formulas.
            let q = -0.5 * (c1 + libm::copysign(libm::sqrt(disc), c1));
            roots[0] = q / c2;
            if q != 0.0 {
                roots[1] = c0 / q;
                2
            } else {
                1
            }
        }
    };
    let mut count = 0;
    for (slot, root) in out.iter_mut().zip(roots.iter().take(n)) {
        *slot = *root;
        count += 1;
    }
    count
}

/// The largest real root of the monic cubic `x^3 + a x^2 + b x + c`.
fn largest_cubic_root(a: f64, b: f64, c: f64) -> f64 {
    let q = (a * a - 3.0 * b) / 9.0;
    let r = (2.0 * a * a * a - 9.0 * a * b + 27.0 * c) / 54.0;
    let mut x = if r * r < q * q * q {
        // Three real roots: the trigonometric form; the largest has the smallest angle.
        let theta = libm::acos((r / libm::sqrt(q * q * q)).clamp(-1.0, 1.0));
        -2.0 * libm::sqrt(q) * libm::cos((theta + 2.0 * core::f64::consts::PI) / 3.0) - a / 3.0
    } else {
        let big = -libm::copysign(libm::cbrt(r.abs() + libm::sqrt(r * r - q * q * q)), r);
        let small = if big == 0.0 { 0.0 } else { q / big };
        big + small - a / 3.0
    };
    // Two Newton steps clean up the closed form's rounding.
    for _ in 0..2 {
        let f = ((x + a) * x + b) * x + c;
        let df = (3.0 * x + 2.0 * a) * x + b;
        if df.abs() > 1e-300 {
            x -= f / df;
        }
    }
    x
}

/// Real roots of the quartic `c[0] + c[1] x + ... + c[4] x^4` (Ferrari's method, each root
/// polished by Newton steps), written into `out`; returns how many.
fn quartic_roots(c: &Poly<5>, out: &mut [f64; 4]) -> usize {
    let scale = c.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if !(scale.is_finite() && scale > 0.0) || c[4].abs() < 1e-12 * scale {
        return 0;
    }
    let (a, b, cc, d) = (c[3] / c[4], c[2] / c[4], c[1] / c[4], c[0] / c[4]);
    // Depressed quartic y^4 + p y^2 + q y + r with x = y - a / 4.
    let a2 = a * a;
    let p = b - 3.0 * a2 / 8.0;
    let q = cc - a * b / 2.0 + a2 * a / 8.0;
    let r = d - a * cc / 4.0 + a2 * b / 16.0 - 3.0 * a2 * a2 / 256.0;
    let mut ys = [0.0; 4];
    let mut n = 0;
    let magnitude = 1.0 + p.abs() + r.abs();
    if q.abs() < 1e-14 * magnitude {
        // Biquadratic: y^2 = z.
        let mut zs = [0.0; 2];
        let nz = quadratic_roots(&[r, p, 1.0], &mut zs);
        for &z in zs.iter().take(nz) {
            if z >= 0.0 {
                let y = libm::sqrt(z);
                for v in [y, -y] {
                    if let Some(slot) = ys.get_mut(n) {
                        *slot = v;
                        n += 1;
                    }
                }
            }
        }
    } else {
        // (y^2 + p/2 + m)^2 = 2m y^2 - q y + (m^2 + m p + p^2/4 - r) is a perfect square in y
        // when 8 m^3 + 8 p m^2 + (2 p^2 - 8 r) m - q^2 = 0, which has a root m > 0.
        let m = largest_cubic_root(p, p * p / 4.0 - r, -q * q / 8.0);
        if m.is_nan() || m <= 0.0 {
            return 0;
        }
        let s = libm::sqrt(2.0 * m);
        let half = p / 2.0 + m;
        let shift = q / (2.0 * s);
        for quad in [[half + shift, -s, 1.0], [half - shift, s, 1.0]] {
            let mut roots = [0.0; 2];
            let nr = quadratic_roots(&quad, &mut roots);
            for &y in roots.iter().take(nr) {
                if let Some(slot) = ys.get_mut(n) {
                    *slot = y;
                    n += 1;
                }
            }
        }
    }
    let mut count = 0;
    for &y in ys.iter().take(n) {
        let mut x = y - a / 4.0;
        for _ in 0..2 {
            let f = (((x + a) * x + b) * x + cc) * x + d;
            let df = ((4.0 * x + 3.0 * a) * x + 2.0 * b) * x + cc;
            if df.abs() > 1e-300 {
                x -= f / df;
            }
        }
        if x.is_finite() {
            if let Some(slot) = out.get_mut(count) {
                *slot = x;
                count += 1;
            }
        }
    }
    count
}

/// An orthonormal frame (as matrix columns) of a non-degenerate triangle.
fn triangle_frame(p1: &Vector3<f64>, p2: &Vector3<f64>, p3: &Vector3<f64>) -> Option<Matrix3<f64>> {
    let e1 = (p2 - p1).try_normalize(1e-300)?;
    let e3 = e1.cross(&(p3 - p1)).try_normalize(1e-300)?;
    let e2 = e3.cross(&e1);
    Some(Matrix3::from_columns(&[e1, e2, e3]))
}

/// Poses (at most 4) that map the three centred world points exactly onto their rays.
///
/// Grunert's formulation: with unit rays `f_i` and depths `s_2 = u s_1`, `s_3 = v s_1`, the
/// law of cosines on the three sides gives two quadrics in (u, v); their difference is linear
/// in u, and substituting it leaves a quartic in v. The camera-frame triangle is then aligned
/// with the world triangle.
fn p3p(world: &[Vector3<f64>; 3], image: &[Vector2<f64>; 3], out: &mut [CentredPose; 4]) -> usize {
    let [p1, p2, p3] = world;
    let ray = |x: &Vector2<f64>| Vector3::new(x.x, x.y, 1.0).normalize();
    let [f1, f2, f3] = [ray(&image[0]), ray(&image[1]), ray(&image[2])];
    let (cos_a, cos_b, cos_g) = (f2.dot(&f3), f1.dot(&f3), f1.dot(&f2));
    // Squared sides opposite to each point: a = |P2 P3|, b = |P1 P3|, c = |P1 P2|.
    let (a2, b2, c2) = (
        (p2 - p3).norm_squared(),
        (p1 - p3).norm_squared(),
        (p1 - p2).norm_squared(),
    );
    let Some(world_frame) = triangle_frame(p1, p2, p3) else {
        return 0;
    };
    if b2.is_nan() || b2 <= 0.0 {
        return 0;
    }
    let (a2n, c2n) = (a2 / b2, c2 / b2);
    // K(v) = 1 + v^2 - 2 v cos_b; u = N(v) / D(v).
    let k: Poly<3> = [1.0, -2.0 * cos_b, 1.0];
    let diff = a2n - c2n;
    let num: Poly<3> = [diff + 1.0, -2.0 * cos_b * diff, diff - 1.0];
    let den: Poly<3> = [2.0 * cos_g, -2.0 * cos_a, 0.0];
    // 1 + u^2 - 2 u cos_g = c2n K, times D^2: D^2 + N^2 - 2 cos_g N D - c2n K D^2 = 0.
    let dd = poly_mul(&den, &den);
    let nn = poly_mul(&num, &num);
    let nd = poly_mul(&num, &den);
    let kdd = {
        // K (degree 2) times D^2 (degree 2).
        let dd3 = [dd[0], dd[1], dd[2]];
        poly_mul(&k, &dd3)
    };
    let mut quartic = [0.0; 5];
    for (i, q) in quartic.iter_mut().enumerate() {
        let at = |p: &Poly<5>| p.get(i).copied().unwrap_or(0.0);
        *q = at(&dd) + at(&nn) - 2.0 * cos_g * at(&nd) - c2n * at(&kdd);
    }
    let mut vs = [0.0; 4];
    let nv = quartic_roots(&quartic, &mut vs);
    let mut count = 0;
    for &v in vs.iter().take(nv) {
        let d = den[0] + den[1] * v;
        let kv = k[0] + k[1] * v + k[2] * v * v;
        if v <= 0.0 || d.abs() < 1e-12 || kv <= 0.0 {
            continue;
        }
        let u = (num[0] + num[1] * v + num[2] * v * v) / d;
        if u <= 0.0 {
            continue;
        }
        let s1 = libm::sqrt(b2 / kv);
        let (x1, x2, x3) = (f1 * s1, f2 * (u * s1), f3 * (v * s1));
        let Some(camera_frame) = triangle_frame(&x1, &x2, &x3) else {
            continue;
        };
        let rot = camera_frame * world_frame.transpose();
        let pose = CentredPose {
            rotation: rotation_from_matrix(&rot),
            translation: x1 - rot * p1,
        };
        if pose.is_finite() {
            if let Some(slot) = out.get_mut(count) {
                *slot = pose;
                count += 1;
            }
        }
    }
    count
}

// ---------------------------------------------------------------------------------------
// RANSAC
// ---------------------------------------------------------------------------------------

/// A 64-bit LCG (Knuth's MMIX constants), seeded inside each call: no state across calls.
struct Lcg(u64);

impl Lcg {
    fn next_below(&mut self, n: usize) -> usize {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((self.0 >> 33) % (n.max(1) as u64)) as usize
    }
}

/// MSAC score (weighted truncated squared residuals, lower is better) and inlier count.
fn msac_score(problem: &Problem, pose: &CentredPose, threshold: f64) -> (f64, u32) {
    let rot = pose.rotation.to_rotation_matrix().into_inner();
    let min_depth = problem.min_depth();
    let th2 = threshold * threshold;
    let mut score = 0.0;
    let mut count = 0;
    for (_, p, x, w) in problem.points(problem.active) {
        let r2 = match residual(&rot, &pose.translation, p, x, min_depth) {
            Some((_, e)) => e.norm_squared(),
            None => th2,
        };
        if r2 < th2 {
            score += w * r2;
            count += 1;
        } else {
            score += w * th2;
        }
    }
    (score, count)
}

/// Hypotheses needed to draw an outlier-free sample with probability `confidence`.
fn trials_needed(inlier_ratio: f64, confidence: f64) -> f64 {
    let all_inliers = libm::pow(inlier_ratio, SAMPLE_SIZE as f64);
    if all_inliers >= 1.0 {
        return 1.0;
    }
    let denom = libm::log(1.0 - all_inliers);
    if denom.is_nan() || denom >= 0.0 {
        return f64::INFINITY;
    }
    libm::ceil(libm::log(1.0 - confidence) / denom)
}

/// RANSAC over 3-point subsets (P3P, up to 4 hypotheses each); returns the best-scoring
/// hypothesis, if any.
fn ransac(
    problem: &Problem,
    config: &PnpConfig,
    seed_pose: Option<&CentredPose>,
) -> Option<CentredPose> {
    let mut indices = [0u8; MAX_PNP_POINTS];
    let mut n = 0usize;
    for (i, _, _, _) in problem.points(problem.active) {
        if let Some(slot) = indices.get_mut(n) {
            *slot = i as u8;
            n += 1;
        }
    }
    let pool = indices.get_mut(..n)?;
    let total = n as f64;
    let mut best: Option<(f64, CentredPose)> = None;
    let mut needed = f64::from(config.max_hypotheses);
    if let Some(pose) = seed_pose {
        let (score, count) = msac_score(problem, pose, config.outlier_threshold);
        best = Some((score, *pose));
        needed = needed.min(trials_needed(
            f64::from(count) / total,
            config.ransac_confidence,
        ));
    }
    let mut rng = Lcg(0x9E37_79B9_7F4A_7C15 ^ (n as u64));
    let mut drawn = 0u32;
    while drawn < config.max_hypotheses && f64::from(drawn) < needed {
        drawn += 1;
        // Partial Fisher-Yates: the first SAMPLE_SIZE entries become the sample.
        let mut subset = 0u32;
        for j in 0..SAMPLE_SIZE.min(n) {
            let pick = j + rng.next_below(n - j);
            pool.swap(j, pick);
            if let Some(&idx) = pool.get(j) {
                subset |= 1 << idx;
            }
        }
        let mut world = [Vector3::zeros(); 3];
        let mut image = [Vector2::zeros(); 3];
        for ((w, x), (_, p, obs, _)) in world
            .iter_mut()
            .zip(image.iter_mut())
            .zip(problem.points(subset))
        {
            *w = *p;
            *x = *obs;
        }
        let mut poses = [CentredPose::identity(); 4];
        let found = p3p(&world, &image, &mut poses);
        for pose in poses.iter().take(found) {
            let (score, count) = msac_score(problem, pose, config.outlier_threshold);
            if best.is_none_or(|(s, _)| score < s) {
                best = Some((score, *pose));
                needed = needed.min(trials_needed(
                    f64::from(count) / total,
                    config.ransac_confidence,
                ));
            }
        }
    }
    best.map(|(_, pose)| pose)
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

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::camera::CameraIntrinsics;
    use crate::geometry::{perturb_left, rotation_angle};
    use nalgebra::{Point2, Rotation3};
    use proptest::prelude::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal, UnitSphere};
    use std::{format, vec, vec::Vec};

    /// Mean car shape (x left, -y front, z up), arbitrary units; times 0.4 gives metres.
    const CAR: [[f64; 3]; 14] = [
        [2.5447, -3.7577, -1.5125],
        [-3.0188, -3.8300, -1.5128],
        [2.2950, 3.4357, -1.2746],
        [-2.8187, 3.3599, -1.2430],
        [1.8002, -5.7926, -0.2371],
        [-2.2685, -5.8769, -0.2381],
        [1.5809, 5.3567, 0.2227],
        [-2.1554, 5.3089, 0.2352],
        [2.6917, -1.6341, 0.8413],
        [-3.1261, -1.7055, 0.8464],
        [1.6331, -0.9118, 1.9708],
        [-2.0508, -0.9471, 1.9701],
        [1.4829, 2.6154, 2.0137],
        [-1.9433, 2.6160, 2.0160],
    ];

    fn car_metres() -> Vec<Point3<f64>> {
        CAR.iter()
            .map(|p| Point3::new(p[0], p[1], p[2]) * 0.4)
            .collect()
    }

    /// A camera `distance` from `target`, looking at it (up to a small offset), random roll.
    fn look_at_pose(rng: &mut ChaCha8Rng, target: &Point3<f64>, distance: f64) -> Pose {
        let dir: [f64; 3] = UnitSphere.sample(rng);
        let centre = target + Vector3::from(dir) * distance;
        let aim = target + Vector3::new(rng.random(), rng.random(), rng.random()) * 0.2;
        let z = (aim - centre).normalize();
        let helper: [f64; 3] = UnitSphere.sample(rng);
        let x = z.cross(&Vector3::from(helper)).normalize();
        let y = z.cross(&x);
        let rot = Rotation3::from_matrix_unchecked(Matrix3::from_rows(&[
            x.transpose(),
            y.transpose(),
            z.transpose(),
        ]));
        let rotation = UnitQuaternion::from_rotation_matrix(&rot);
        Pose::from_parts(Translation3::from(-(rotation * centre.coords)), rotation)
    }

    fn centroid(points: &[Point3<f64>]) -> Point3<f64> {
        let sum: Vector3<f64> = points.iter().map(|p| p.coords).sum();
        Point3::from(sum / points.len() as f64)
    }

    fn normalised(pose: &Pose, points: &[Point3<f64>]) -> Vec<Vector2<f64>> {
        points
            .iter()
            .map(|p| {
                let c = pose * p;
                Vector2::new(c.x / c.z, c.y / c.z)
            })
            .collect()
    }

    /// Pixels of all points, or `None` unless every point is in front and inside the image.
    fn pixels(
        cam: &CameraIntrinsics,
        pose: &Pose,
        points: &[Point3<f64>],
    ) -> Option<Vec<Point2<f64>>> {
        points
            .iter()
            .map(|p| {
                cam.project(&(pose * p).coords)
                    .filter(|px| cam.contains(px))
            })
            .collect()
    }

    fn pose_errors(est: &Pose, truth: &Pose) -> (f64, f64) {
        let rot = rotation_angle(&(est.rotation * truth.rotation.inverse()));
        let trans = (est.translation.vector - truth.translation.vector).norm();
        (rot, trans)
    }

    fn assert_exact(est: &Pose, truth: &Pose, what: &str) {
        let (rot, trans) = pose_errors(est, truth);
        let rel = trans / truth.translation.vector.norm();
        assert!(
            rot < 1e-9 && rel < 1e-9,
            "{what}: rot {rot:e} rad, trans {rel:e} relative"
        );
    }

    fn ones(n: usize) -> Vec<f64> {
        vec![1.0; n]
    }

    fn random_points(rng: &mut ChaCha8Rng, n: usize, extent: [f64; 3]) -> Vec<Point3<f64>> {
        (0..n)
            .map(|_| {
                Point3::new(
                    rng.random_range(-extent[0]..=extent[0]),
                    rng.random_range(-extent[1]..=extent[1]),
                    rng.random_range(-extent[2]..=extent[2]),
                )
            })
            .collect()
    }

    /// Random points on a random plane through `origin`, with out-of-plane scatter `relief`.
    fn planar_points(rng: &mut ChaCha8Rng, n: usize, relief: f64) -> Vec<Point3<f64>> {
        let normal: [f64; 3] = UnitSphere.sample(rng);
        let normal = Vector3::from(normal);
        let a = normal.cross(&Vector3::new(0.3, -0.5, 0.8)).normalize();
        let b = normal.cross(&a);
        let origin = Vector3::new(rng.random(), rng.random(), rng.random());
        (0..n)
            .map(|_| {
                Point3::from(
                    origin
                        + a * rng.random_range(-2.0..2.0)
                        + b * rng.random_range(-2.0..2.0)
                        + normal * rng.random_range(-relief..=relief),
                )
            })
            .collect()
    }

    fn check_noise_free(points: &[Point3<f64>], trials: usize, seed: u64, what: &str) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let target = centroid(points);
        let config = PnpConfig::default();
        let mut checked = 0;
        for trial in 0..trials {
            let distance = rng.random_range(3.0..15.0);
            let truth = look_at_pose(&mut rng, &target, distance);
            if points.iter().any(|p| (truth * p).z < 0.5) {
                continue;
            }
            let image = normalised(&truth, points);
            let sol = solve_pnp(points, &image, &ones(points.len()), &config)
                .unwrap_or_else(|e| panic!("{what} trial {trial}: {e}"));
            assert_exact(
                &sol.camera_from_world,
                &truth,
                &format!("{what} trial {trial}"),
            );
            assert_eq!(sol.inlier_count as usize, points.len());
            assert!(
                sol.rms_residual < 1e-12,
                "{what} trial {trial}: rms {:e} iters {}",
                sol.rms_residual,
                sol.iterations
            );
            // The global solver alone (before refinement) already lands on the pose.
            let problem = Problem::new(points, &image, &ones(points.len())).unwrap();
            let sq = sqpnp(&problem, problem.active).unwrap().to_pose(&problem);
            let (rot, trans) = pose_errors(&sq, &truth);
            assert!(
                rot < 1e-6 && trans < 1e-6 * truth.translation.vector.norm(),
                "{what} trial {trial}: SQPnP alone off by {rot:e} rad, {trans:e}"
            );
            checked += 1;
        }
        assert!(
            checked * 2 > trials,
            "{what}: only {checked} of {trials} poses usable"
        );
    }

    #[test]
    fn noise_free_car_is_exact() {
        check_noise_free(&car_metres(), 300, 1, "car");
    }

    #[test]
    fn units_do_not_matter() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let car = car_metres();
        let config = PnpConfig::default();
        for trial in 0..20 {
            let case = noisy_case(&mut rng, &car, 3.0..15.0, 1.0, 1);
            let w = ones(car.len());
            let metres = solve_pnp(&car, &case.image, &w, &config).unwrap();
            for scale in [1e-3, 1e3, 1e6] {
                let scaled: Vec<_> = car.iter().map(|p| p * scale).collect();
                let sol = solve_pnp(&scaled, &case.image, &w, &config).unwrap();
                let (rot, _) = pose_errors(&sol.camera_from_world, &metres.camera_from_world);
                let t = metres.camera_from_world.translation.vector * scale;
                let rel = (sol.camera_from_world.translation.vector - t).norm() / t.norm();
                // Both runs stop within the LM tolerance of the same minimum.
                assert!(
                    rot < 1e-8 && rel < 1e-8,
                    "trial {trial}, scale {scale}: {rot:e} rad, {rel:e} relative"
                );
                assert_eq!(sol.inlier_mask, metres.inlier_mask);
            }
        }
    }

    #[test]
    fn noise_free_random_sets_are_exact() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for n in [4, 5, 6, 8, 12, 20, 32] {
            for k in 0..30 {
                let points = random_points(&mut rng, n, [1.5, 1.0, 0.8]);
                check_noise_free(
                    &points,
                    3,
                    100 * n as u64 + k,
                    &format!("random n={n} set {k}"),
                );
            }
        }
    }

    #[test]
    fn noise_free_planar_and_near_planar_sets_are_exact() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for n in [4, 5, 7, 14] {
            for relief in [0.0, 1e-4, 0.02] {
                for k in 0..20 {
                    let points = planar_points(&mut rng, n, relief);
                    check_noise_free(
                        &points,
                        3,
                        1000 * n as u64 + k,
                        &format!("planar n={n} relief={relief} set {k}"),
                    );
                }
            }
        }
        // The 4 wheel centres and the 7 keypoints of one side of the car.
        let car = car_metres();
        check_noise_free(car.get(..4).unwrap(), 100, 4, "wheels");
        let left: Vec<_> = car.iter().step_by(2).copied().collect();
        check_noise_free(&left, 100, 5, "left side");
    }

    /// One noisy view: ground truth, normalised observations, indices of the gross outliers.
    struct Case {
        truth: Pose,
        image: Vec<Vector2<f64>>,
        outliers: Vec<usize>,
    }

    /// A pose `distance` metres from the points' centroid with every point in the Bebop 2
    /// image, pixel noise `sigma_px`, and `outliers` observations replaced by random pixels at
    /// least 50 px from the truth.
    fn noisy_case(
        rng: &mut ChaCha8Rng,
        points: &[Point3<f64>],
        distance: core::ops::Range<f64>,
        sigma_px: f64,
        outliers: usize,
    ) -> Case {
        let cam = CameraIntrinsics::bebop2();
        let target = centroid(points);
        let noise = Normal::new(0.0, sigma_px.max(1e-300)).unwrap();
        loop {
            let d = rng.random_range(distance.clone());
            let truth = look_at_pose(rng, &target, d);
            let Some(px) = pixels(&cam, &truth, points) else {
                continue;
            };
            let mut observed: Vec<Point2<f64>> = px
                .iter()
                .map(|p| {
                    if sigma_px > 0.0 {
                        Point2::new(p.x + noise.sample(rng), p.y + noise.sample(rng))
                    } else {
                        *p
                    }
                })
                .collect();
            let mut chosen = Vec::new();
            while chosen.len() < outliers {
                let i = rng.random_range(0..points.len());
                if !chosen.contains(&i) {
                    chosen.push(i);
                }
            }
            for &i in &chosen {
                loop {
                    let q = Point2::new(
                        rng.random_range(0.0..cam.width_px as f64),
                        rng.random_range(0.0..cam.height_px as f64),
                    );
                    if (q - px[i]).norm() > 50.0 {
                        observed[i] = q;
                        break;
                    }
                }
            }
            let image = observed.iter().map(|p| cam.undistort(p).unwrap()).collect();
            return Case {
                truth,
                image,
                outliers: chosen,
            };
        }
    }

    fn config_for_noise(sigma_px: f64) -> PnpConfig {
        let fx = CameraIntrinsics::bebop2().fx;
        PnpConfig {
            outlier_threshold: (8.0f64).max(4.0 * sigma_px) / fx,
            robust_scale: (3.0f64).max(1.5 * sigma_px) / fx,
            ..PnpConfig::default()
        }
    }

    fn median(values: &mut [f64]) -> f64 {
        values.sort_by(f64::total_cmp);
        values[values.len() / 2]
    }

    /// Median rotation (deg) and translation (cm) errors of `solve_pnp` over `trials` views.
    fn accuracy(sigma_px: f64, outliers: usize, trials: usize, seed: u64) -> (f64, f64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let car = car_metres();
        let config = config_for_noise(sigma_px);
        let mut rot = Vec::new();
        let mut trans = Vec::new();
        for trial in 0..trials {
            let case = noisy_case(&mut rng, &car, 4.0..8.0, sigma_px, outliers);
            let sol = solve_pnp(&car, &case.image, &ones(car.len()), &config)
                .unwrap_or_else(|e| panic!("sigma {sigma_px} trial {trial}: {e}"));
            for &i in &case.outliers {
                assert_eq!(
                    sol.inlier_mask & (1 << i),
                    0,
                    "sigma {sigma_px} trial {trial}: outlier {i} kept"
                );
            }
            let (r, t) = pose_errors(&sol.camera_from_world, &case.truth);
            rot.push(r.to_degrees());
            trans.push(t * 100.0);
        }
        (median(&mut rot), median(&mut trans))
    }

    /// OpenCV SOLVEPNP_SQPNP on the 14 keypoints, camera 4-8 m away, all visible: median
    /// rotation error (deg) and translation error (cm) per pixel noise sigma.
    const OPENCV_SQPNP_REFERENCE: [(f64, f64, f64); 3] =
        [(0.5, 0.19, 0.66), (1.0, 0.38, 1.35), (5.0, 1.97, 6.9)];

    #[test]
    fn noisy_car_is_at_least_as_accurate_as_the_reference() {
        for (k, &(sigma, ref_rot, ref_trans)) in OPENCV_SQPNP_REFERENCE.iter().enumerate() {
            let (rot, trans) = accuracy(sigma, 0, 400, 10 + k as u64);
            std::println!(
                "sigma {sigma} px: median rot {rot:.3} deg (ref {ref_rot}), trans {trans:.2} cm (ref {ref_trans})"
            );
            assert!(rot < 1.3 * ref_rot, "sigma {sigma}: rot {rot} deg");
            assert!(trans < 1.3 * ref_trans, "sigma {sigma}: trans {trans} cm");
        }
    }

    #[test]
    fn quartic_roots_are_found() {
        // (x - 1)(x + 2)(x - 0.5)(x - 3) and (x^2 + 1)(x - 2)(x - 2.000001).
        let cases: [(Poly<5>, &[f64]); 3] = [
            ([-3.0, 8.5, -4.0, -2.5, 1.0], &[-2.0, 0.5, 1.0, 3.0]),
            (
                [4.000002, -4.000001, 5.000002, -4.000001, 1.0],
                &[2.0, 2.000001],
            ),
            ([1.0, 0.0, 2.0, 0.0, 1.0], &[]),
        ];
        for (poly, expected) in cases {
            let mut roots = [0.0; 4];
            let n = quartic_roots(&poly, &mut roots);
            let mut found: Vec<f64> = roots[..n].to_vec();
            found.sort_by(f64::total_cmp);
            found.dedup_by(|a, b| (*a - *b).abs() < 1e-12);
            assert_eq!(found.len(), expected.len(), "{poly:?}: {found:?}");
            for (f, e) in found.iter().zip(expected) {
                assert!((f - e).abs() < 1e-9, "{poly:?}: {found:?}");
            }
        }
    }

    #[test]
    fn p3p_recovers_the_pose() {
        let mut rng = ChaCha8Rng::seed_from_u64(80);
        let mut hits = 0;
        for trial in 0..500 {
            let pts = random_points(&mut rng, 3, [1.5, 1.5, 1.5]);
            let target = centroid(&pts);
            let distance = rng.random_range(2.0..15.0);
            let truth = look_at_pose(&mut rng, &target, distance);
            if pts.iter().any(|p| (truth * p).z < 0.5) {
                continue;
            }
            let image = normalised(&truth, &pts);
            let world = [pts[0].coords, pts[1].coords, pts[2].coords];
            let mut poses = [CentredPose::identity(); 4];
            let n = p3p(&world, &[image[0], image[1], image[2]], &mut poses);
            assert!(n >= 1, "trial {trial}: no solution");
            let best = poses[..n]
                .iter()
                .map(|p| {
                    let pose = Pose::from_parts(Translation3::from(p.translation), p.rotation);
                    pose_errors(&pose, &truth)
                })
                .fold((f64::INFINITY, f64::INFINITY), |a, b| {
                    if b.0 < a.0 {
                        b
                    } else {
                        a
                    }
                });
            // Thin triangles seen edge-on are ill-conditioned; most must be near exact.
            if best.0 < 1e-8 && best.1 < 1e-8 * distance {
                hits += 1;
            }
            assert!(
                best.0 < 1e-3,
                "trial {trial}: best rotation error {}",
                best.0
            );
            for p in &poses[..n] {
                let pose = Pose::from_parts(Translation3::from(p.translation), p.rotation);
                for (w, x) in pts.iter().zip(&image) {
                    let c = pose * w;
                    assert!(c.z > 0.0);
                    assert!((Vector2::new(c.x / c.z, c.y / c.z) - x).norm() < 1e-6);
                }
            }
        }
        assert!(hits > 450, "{hits} near-exact of 500");
    }

    /// The global solve must land on the same minimum as LM started at the ground truth (the
    /// maximum-likelihood estimate next to it), for the car, its near-planar side and
    /// random planar and non-planar sets.
    #[test]
    fn global_solve_finds_the_minimum_next_to_the_truth() {
        let mut rng = ChaCha8Rng::seed_from_u64(90);
        let car = car_metres();
        let side: Vec<_> = car.iter().step_by(2).copied().collect();
        let wheels: Vec<_> = car[..4].to_vec();
        let config = config_for_noise(1.0);
        let mut sets = vec![("car", car), ("side", side), ("wheels", wheels)];
        for k in 0..10 {
            sets.push(("planar", planar_points(&mut rng, 6 + k, 0.0)));
            sets.push(("random", random_points(&mut rng, 6 + k, [1.5, 1.0, 0.8])));
        }
        let mut agree = 0;
        let mut total = 0;
        for (name, points) in &sets {
            for trial in 0..20 {
                let case = noisy_case(&mut rng, points, 4.0..10.0, 1.0, 0);
                let w = ones(points.len());
                let Ok(ml) = refine_pnp(&case.truth, points, &case.image, &w, &config) else {
                    continue;
                };
                let global = solve_pnp(points, &case.image, &w, &config)
                    .unwrap_or_else(|e| panic!("{name} trial {trial}: {e}"));
                total += 1;
                let (rot, trans) = pose_errors(&global.camera_from_world, &ml.camera_from_world);
                if rot < 1e-7 && trans < 1e-7 {
                    agree += 1;
                } else {
                    // Another minimum is acceptable only if it fits at least as well.
                    assert!(
                        global.inlier_count > ml.inlier_count
                            || global.rms_residual <= ml.rms_residual * (1.0 + 1e-9),
                        "{name} trial {trial}: worse minimum, rms {} vs {}",
                        global.rms_residual,
                        ml.rms_residual
                    );
                }
            }
        }
        // Four coplanar wheel centres have two near-equal minima now and then.
        std::println!("{agree} of {total} agree");
        assert!(agree * 100 >= total * 97, "{agree} of {total} agree");
    }

    /// The common-case shortcut of SQPnP (inverse iteration, Cholesky certificates) lands
    /// on the same minimum as the search over the full eigen-decomposition.
    #[test]
    fn sqpnp_shortcut_matches_the_full_decomposition() {
        let mut rng = ChaCha8Rng::seed_from_u64(95);
        let car = car_metres();
        let side: Vec<_> = car.iter().step_by(2).copied().collect();
        let mut shortcuts = 0;
        for (points, sigma) in [(&car, 0.5), (&car, 2.0), (&car, 5.0), (&side, 1.0)] {
            for trial in 0..100 {
                let case = noisy_case(&mut rng, points, 4.0..8.0, sigma, 0);
                let problem = Problem::new(points, &case.image, &ones(points.len())).unwrap();
                let quad = Quadratic::new(&problem, problem.active).unwrap();
                if isolated_smallest_eigenvector(&quad.omega).is_some() {
                    shortcuts += 1;
                }
                let fast = sqpnp(&problem, problem.active).unwrap();
                let full = sqpnp_decomposed(&problem, problem.active, &quad).unwrap();
                let rot = fast.rotation.angle_to(&full.rotation);
                let trans = (fast.translation - full.translation).norm();
                // Both stop SQP at steps below 1e-8 rad; distinct minima lie degrees apart.
                assert!(
                    rot < 1e-6 && trans < 1e-6,
                    "sigma {sigma} trial {trial}: {rot:e} rad, {trans:e}"
                );
            }
        }
        // The shortcut is the common case for noisy views.
        assert!(shortcuts >= 300, "{shortcuts} of 400");
    }

    /// With noise at the robust scale (2 px against the default 3 px Huber scale) the
    /// refinement converges in a few steps: the normal equations carry the loss's
    /// curvature, and a start that fits the outlier gate skips the adaptive pass.
    #[test]
    fn noise_near_the_robust_scale_converges_quickly() {
        let mut rng = ChaCha8Rng::seed_from_u64(96);
        let car = car_metres();
        let config = PnpConfig::default();
        let mut iterations = 0;
        let trials = 200;
        for _ in 0..trials {
            let case = noisy_case(&mut rng, &car, 4.0..8.0, 2.0, 0);
            let sol = solve_pnp(&car, &case.image, &ones(car.len()), &config).unwrap();
            iterations += sol.iterations;
        }
        let mean = f64::from(iterations) / f64::from(trials);
        assert!(mean < 6.0, "{mean} LM iterations per solve");
    }

    #[test]
    fn options_change_the_work_not_the_answer() {
        let mut rng = ChaCha8Rng::seed_from_u64(100);
        let car = car_metres();
        let w = ones(car.len());
        for trial in 0..50 {
            let case = noisy_case(&mut rng, &car, 4.0..8.0, 1.0, 2);
            let base = config_for_noise(1.0);
            let a = solve_pnp(&car, &case.image, &w, &base).unwrap();
            // Deterministic: the same call gives the same bits.
            assert_eq!(a, solve_pnp(&car, &case.image, &w, &base).unwrap());
            // Scaling all weights changes nothing.
            let half: Vec<f64> = w.iter().map(|v| v * 0.5).collect();
            let b = solve_pnp(&car, &case.image, &half, &base).unwrap();
            let (rot, trans) = pose_errors(&a.camera_from_world, &b.camera_from_world);
            assert!(rot < 1e-9 && trans < 1e-9, "trial {trial}: weights scaled");
            assert_eq!(a.inlier_mask, b.inlier_mask);
            // The Cauchy loss rejects the same outliers and lands close by.
            let cauchy = PnpConfig {
                robust_loss: RobustLoss::Cauchy,
                ..base
            };
            let c = solve_pnp(&car, &case.image, &w, &cauchy).unwrap();
            assert_eq!(a.inlier_mask, c.inlier_mask, "trial {trial}: Cauchy");
            let (rot, _) = pose_errors(&c.camera_from_world, &case.truth);
            assert!(rot.to_degrees() < 2.0, "trial {trial}: Cauchy off by {rot}");
        }
        // Without refinement the SQPnP pose comes back as it is (exact without noise).
        let case = noisy_case(&mut rng, &car, 4.0..8.0, 0.0, 0);
        let raw = PnpConfig {
            max_refine_iterations: 0,
            ..PnpConfig::default()
        };
        let sol = solve_pnp(&car, &case.image, &w, &raw).unwrap();
        assert_eq!(sol.iterations, 0);
        let (rot, trans) = pose_errors(&sol.camera_from_world, &case.truth);
        assert!(rot < 1e-6 && trans < 1e-6);
    }

    #[test]
    fn gross_outliers_are_rejected() {
        for (k, &(sigma, ref_rot, ref_trans)) in OPENCV_SQPNP_REFERENCE.iter().enumerate() {
            for outliers in 1..=3 {
                let (rot, trans) =
                    accuracy(sigma, outliers, 150, 20 + 10 * k as u64 + outliers as u64);
                std::println!(
                    "sigma {sigma} px, {outliers} outliers: median rot {rot:.3} deg, trans {trans:.2} cm"
                );
                // Fewer good points than the reference had, hence the extra margin.
                assert!(
                    rot < 1.6 * ref_rot,
                    "sigma {sigma}, {outliers} outliers: rot {rot}"
                );
                assert!(
                    trans < 1.6 * ref_trans,
                    "sigma {sigma}, {outliers} outliers: trans {trans}"
                );
            }
        }
    }

    #[test]
    fn outliers_in_a_near_planar_side_view_are_rejected() {
        let mut rng = ChaCha8Rng::seed_from_u64(30);
        let left: Vec<_> = car_metres().into_iter().step_by(2).collect();
        let config = config_for_noise(1.0);
        for trial in 0..100 {
            let case = noisy_case(&mut rng, &left, 4.0..8.0, 1.0, 1);
            let sol = solve_pnp(&left, &case.image, &ones(left.len()), &config).unwrap();
            let (rot, _) = pose_errors(&sol.camera_from_world, &case.truth);
            assert_eq!(sol.inlier_count, 6, "trial {trial}");
            assert!(
                rot.to_degrees() < 5.0,
                "trial {trial}: {} deg",
                rot.to_degrees()
            );
        }
    }

    #[test]
    fn weights_scale_the_influence_of_a_point() {
        let mut rng = ChaCha8Rng::seed_from_u64(40);
        let car = car_metres();
        let config = PnpConfig::default();
        let mut better = 0;
        for _ in 0..50 {
            let mut case = noisy_case(&mut rng, &car, 4.0..8.0, 0.0, 0);
            // A 5 px error on one point: below the outlier threshold, so it pulls the fit.
            case.image[3].x += 5.0 / 537.0;
            let mut weights = ones(car.len());
            let full = solve_pnp(&car, &case.image, &weights, &config).unwrap();
            weights[3] = 0.05;
            let low = solve_pnp(&car, &case.image, &weights, &config).unwrap();
            let (r_full, _) = pose_errors(&full.camera_from_world, &case.truth);
            let (r_low, _) = pose_errors(&low.camera_from_world, &case.truth);
            if r_low < r_full {
                better += 1;
            }
        }
        assert!(better >= 48, "down-weighting helped in only {better} of 50");
        // Random weights do not bias noise-free data.
        let case = noisy_case(&mut rng, &car, 4.0..8.0, 0.0, 0);
        let weights: Vec<f64> = (0..car.len())
            .map(|_| rng.random_range(0.05..1.0))
            .collect();
        let sol = solve_pnp(&car, &case.image, &weights, &config).unwrap();
        let exact = normalised(&case.truth, &car);
        let sol_exact = solve_pnp(&car, &exact, &weights, &config).unwrap();
        assert_exact(&sol_exact.camera_from_world, &case.truth, "weighted");
        assert!(sol.rms_residual < 1e-6);
    }

    #[test]
    fn refine_converges_from_a_perturbed_prior() {
        let mut rng = ChaCha8Rng::seed_from_u64(50);
        let car = car_metres();
        for (sigma, outliers) in [(0.0, 0), (1.0, 0), (1.0, 2), (5.0, 0)] {
            let config = config_for_noise(sigma);
            for trial in 0..100 {
                let case = noisy_case(&mut rng, &car, 3.0..15.0, sigma, outliers);
                let axis: [f64; 3] = UnitSphere.sample(&mut rng);
                let shift: [f64; 3] = UnitSphere.sample(&mut rng);
                let prior = perturb_left(
                    &case.truth,
                    &(Vector3::from(axis) * 10f64.to_radians()),
                    &(Vector3::from(shift) * 0.5),
                );
                let what = format!("sigma {sigma}, {outliers} outliers, trial {trial}");
                let refined = refine_pnp(&prior, &car, &case.image, &ones(car.len()), &config)
                    .unwrap_or_else(|e| panic!("{what}: {e}"));
                if sigma == 0.0 {
                    assert_exact(&refined.camera_from_world, &case.truth, &what);
                    continue;
                }
                // Same minimum as the global solve.
                let global = solve_pnp(&car, &case.image, &ones(car.len()), &config).unwrap();
                let (rot, trans) =
                    pose_errors(&refined.camera_from_world, &global.camera_from_world);
                assert!(
                    rot < 1e-7 && trans < 1e-7,
                    "{what}: {rot:e} rad, {trans:e} m from solve_pnp ({} and {} iterations)",
                    refined.iterations,
                    global.iterations
                );
                assert_eq!(refined.inlier_mask, global.inlier_mask, "{what}");
            }
        }
    }

    #[test]
    fn refine_from_the_exact_pose_is_cheap() {
        let mut rng = ChaCha8Rng::seed_from_u64(60);
        let car = car_metres();
        let case = noisy_case(&mut rng, &car, 4.0..8.0, 1.0, 0);
        let config = config_for_noise(1.0);
        let global = solve_pnp(&car, &case.image, &ones(car.len()), &config).unwrap();
        let again = refine_pnp(
            &global.camera_from_world,
            &car,
            &case.image,
            &ones(car.len()),
            &config,
        )
        .unwrap();
        assert!(again.iterations <= 3, "{} iterations", again.iterations);
        let (rot, trans) = pose_errors(&again.camera_from_world, &global.camera_from_world);
        assert!(rot < 1e-9 && trans < 1e-9);
    }

    #[test]
    fn bad_inputs_give_typed_errors() {
        let car = car_metres();
        let mut rng = ChaCha8Rng::seed_from_u64(70);
        let case = noisy_case(&mut rng, &car, 4.0..8.0, 0.0, 0);
        let w = ones(car.len());
        let cfg = PnpConfig::default();
        let solve = |world: &[Point3<f64>], image: &[Vector2<f64>], weights: &[f64]| {
            solve_pnp(world, image, weights, &cfg)
        };
        assert_eq!(
            solve(&car[..3], &case.image[..3], &w[..3]),
            Err(PnpError::TooFewPoints {
                found: 3,
                needed: 4
            })
        );
        let mut few = w.clone();
        few.iter_mut().skip(3).for_each(|v| *v = 0.0);
        assert_eq!(
            solve(&car, &case.image, &few),
            Err(PnpError::TooFewPoints {
                found: 3,
                needed: 4
            })
        );
        let strict = PnpConfig {
            min_inliers: 6,
            ..cfg
        };
        assert_eq!(
            solve_pnp(&car[..3], &case.image[..3], &w[..3], &strict),
            Err(PnpError::TooFewPoints {
                found: 3,
                needed: 6
            })
        );
        assert_eq!(
            solve_pnp(&car[..5], &case.image[..5], &w[..5], &strict),
            Err(PnpError::TooFewPoints {
                found: 5,
                needed: 6
            })
        );
        let many: Vec<_> = car.iter().cycle().take(33).copied().collect();
        let many_img: Vec<_> = case.image.iter().cycle().take(33).copied().collect();
        assert_eq!(
            solve(&many, &many_img, &ones(33)),
            Err(PnpError::TooManyPoints { found: 33 })
        );
        assert_eq!(
            solve(&car, &case.image[..13], &w),
            Err(PnpError::LengthMismatch)
        );
        assert_eq!(
            solve(&car, &case.image, &w[..13]),
            Err(PnpError::LengthMismatch)
        );

        let mut bad = car.clone();
        bad[2].y = f64::NAN;
        assert_eq!(
            solve(&bad, &case.image, &w),
            Err(PnpError::NonFinite { index: 2 })
        );
        let mut bad_img = case.image.clone();
        bad_img[5].x = f64::INFINITY;
        assert_eq!(
            solve(&car, &bad_img, &w),
            Err(PnpError::NonFinite { index: 5 })
        );
        let mut bad_w = w.clone();
        bad_w[7] = f64::NAN;
        assert_eq!(
            solve(&car, &case.image, &bad_w),
            Err(PnpError::NonFinite { index: 7 })
        );
        bad_w[7] = 1.5;
        assert_eq!(
            solve(&car, &case.image, &bad_w),
            Err(PnpError::InvalidWeight { index: 7 })
        );
        bad_w[7] = -0.1;
        assert_eq!(
            solve(&car, &case.image, &bad_w),
            Err(PnpError::InvalidWeight { index: 7 })
        );

        // A point with weight 0 is ignored, whatever its coordinates.
        let mut ignored_w = w.clone();
        ignored_w[2] = 0.0;
        ignored_w[5] = 0.0;
        let sol = solve(&bad, &bad_img, &ignored_w).unwrap();
        assert_exact(&sol.camera_from_world, &case.truth, "zero weights");
        assert_eq!(sol.inlier_count, 12);
        assert_eq!(sol.inlier_mask & (1 << 2 | 1 << 5), 0);

        // Collinear and coincident world points.
        let line: Vec<_> = (0..6)
            .map(|i| Point3::new(i as f64, 2.0 * i as f64, -(i as f64)))
            .collect();
        let line_img: Vec<_> = (0..6)
            .map(|i| Vector2::new(0.01 * i as f64, 0.02))
            .collect();
        assert_eq!(solve(&line, &line_img, &ones(6)), Err(PnpError::Degenerate));
        let same = vec![Point3::new(1.0, 2.0, 3.0); 6];
        assert_eq!(solve(&same, &line_img, &ones(6)), Err(PnpError::Degenerate));
        // Overflowing coordinates.
        let huge: Vec<_> = car.iter().map(|p| p * 1e300).collect();
        assert!(solve(&huge, &case.image, &w).is_err());
        // All rays identical: only a camera so far away that the car is a dot explains that.
        let one_ray = vec![Vector2::new(0.1, -0.2); car.len()];
        if let Ok(sol) = solve(&car, &one_ray, &w) {
            check_solution(&sol, &car, &one_ray, &w, &cfg);
            assert!(sol.camera_from_world.translation.vector.norm() > 100.0);
        }
        // Observations unrelated to the model.
        let strict = PnpConfig {
            min_inliers: 8,
            ..cfg
        };
        let random: Vec<_> = (0..car.len())
            .map(|_| Vector2::new(rng.random_range(-0.7..0.7), rng.random_range(-0.45..0.45)))
            .collect();
        assert_eq!(
            solve_pnp(&car, &random, &w, &strict),
            Err(PnpError::NoConsensus)
        );

        for bad_cfg in [
            PnpConfig {
                outlier_threshold: 0.0,
                ..cfg
            },
            PnpConfig {
                outlier_threshold: f64::NAN,
                ..cfg
            },
            PnpConfig {
                robust_scale: -1.0,
                ..cfg
            },
            PnpConfig {
                robust_scale: f64::INFINITY,
                ..cfg
            },
            PnpConfig {
                ransac_confidence: 1.0,
                ..cfg
            },
            PnpConfig {
                max_refine_iterations: MAX_REFINE_ITERATIONS_LIMIT + 1,
                ..cfg
            },
            PnpConfig {
                max_hypotheses: MAX_HYPOTHESES_LIMIT + 1,
                ..cfg
            },
        ] {
            assert_eq!(
                solve_pnp(&car, &case.image, &w, &bad_cfg),
                Err(PnpError::InvalidConfig)
            );
            assert_eq!(
                refine_pnp(&case.truth, &car, &case.image, &w, &bad_cfg),
                Err(PnpError::InvalidConfig)
            );
        }

        // Priors that cannot be refined.
        let mut nan_prior = case.truth;
        nan_prior.translation.vector.x = f64::NAN;
        assert_eq!(
            refine_pnp(&nan_prior, &car, &case.image, &w, &cfg),
            Err(PnpError::NonFinitePrior)
        );
        let flipped = Pose::from_parts(
            Translation3::from(-case.truth.translation.vector),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), core::f64::consts::PI)
                * case.truth.rotation,
        );
        let behind = perturb_left(
            &case.truth,
            &Vector3::zeros(),
            &Vector3::new(0.0, 0.0, -30.0),
        );
        for prior in [flipped, behind] {
            assert_eq!(
                refine_pnp(&prior, &car, &case.image, &w, &cfg),
                Err(PnpError::BehindCamera)
            );
        }

        for e in [
            PnpError::TooFewPoints {
                found: 1,
                needed: 4,
            },
            PnpError::TooManyPoints { found: 40 },
            PnpError::LengthMismatch,
            PnpError::NonFinite { index: 3 },
            PnpError::InvalidWeight { index: 3 },
            PnpError::NonFinitePrior,
            PnpError::InvalidConfig,
            PnpError::Degenerate,
            PnpError::BehindCamera,
            PnpError::NoConsensus,
        ] {
            assert!(!format!("{e}").is_empty());
        }
    }

    /// Checks every promise an `Ok` makes, against an independent recomputation.
    fn check_solution(
        sol: &PnpSolution,
        world: &[Point3<f64>],
        image: &[Vector2<f64>],
        weights: &[f64],
        config: &PnpConfig,
    ) {
        assert!(pose_is_finite(&sol.camera_from_world));
        assert!(sol.rms_residual.is_finite() && sol.rms_residual >= 0.0);
        assert_eq!(sol.inlier_count, sol.inlier_mask.count_ones());
        assert!(sol.inlier_count >= config.min_inliers.max(4));
        let mut sq = 0.0;
        for i in 0..world.len() {
            if sol.inlier_mask & (1 << i) == 0 {
                continue;
            }
            assert!(weights[i] > 0.0, "zero-weight point {i} marked inlier");
            let c = sol.camera_from_world * world[i];
            assert!(c.z > 0.0, "inlier {i} behind the camera");
            let r = (Vector2::new(c.x / c.z, c.y / c.z) - image[i]).norm();
            assert!(
                r <= config.outlier_threshold * (1.0 + 1e-9),
                "inlier {i}: residual {r}"
            );
            sq += r * r;
        }
        let rms = (sq / sol.inlier_count as f64).sqrt();
        assert!(
            (rms - sol.rms_residual).abs() <= 1e-9 * (1.0 + rms),
            "rms {rms} vs {}, pose {:?}, depths {:?}",
            sol.rms_residual,
            sol.camera_from_world,
            world
                .iter()
                .map(|p| (sol.camera_from_world * p).z)
                .collect::<Vec<_>>()
        );
    }

    fn wild_f64() -> impl Strategy<Value = f64> {
        prop_oneof![
            4 => -20.0..20.0f64,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(f64::NEG_INFINITY),
            1 => Just(1e300),
            1 => Just(-1e300),
            1 => Just(0.0),
            1 => Just(1e-300),
            1 => any::<f64>(),
        ]
    }

    fn wild_weight() -> impl Strategy<Value = f64> {
        prop_oneof![
            4 => 0.0..=1.0f64,
            2 => Just(0.0),
            2 => Just(1.0),
            1 => Just(f64::NAN),
            1 => Just(1.5),
        ]
    }

    type Row = ((f64, f64, f64), (f64, f64), f64);

    fn split(rows: &[Row], duplicate: bool) -> (Vec<Point3<f64>>, Vec<Vector2<f64>>, Vec<f64>) {
        let mut rows = rows.to_vec();
        if duplicate {
            let half: Vec<_> = rows.iter().take(rows.len() / 2).copied().collect();
            rows.truncate(rows.len() - half.len());
            rows.extend(half);
        }
        let world = rows
            .iter()
            .map(|r| Point3::new(r.0 .0, r.0 .1, r.0 .2))
            .collect();
        let image = rows.iter().map(|r| Vector2::new(r.1 .0, r.1 .1)).collect();
        let weights = rows.iter().map(|r| r.2).collect();
        (world, image, weights)
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

        #[test]
        fn garbage_never_panics_nor_returns_non_finite(
            rows in prop::collection::vec(
                ((wild_f64(), wild_f64(), wild_f64()), (wild_f64(), wild_f64()), wild_weight()),
                0..36,
            ),
            duplicate in any::<bool>(),
            prior in ((wild_f64(), wild_f64(), wild_f64()), (-4.0..4.0f64, -4.0..4.0f64, -4.0..4.0f64)),
        ) {
            let (world, image, weights) = split(&rows, duplicate);
            let config = PnpConfig::default();
            if let Ok(sol) = solve_pnp(&world, &image, &weights, &config) {
                check_solution(&sol, &world, &image, &weights, &config);
            }
            let prior = Pose::from_parts(
                Translation3::new(prior.0 .0, prior.0 .1, prior.0 .2),
                UnitQuaternion::from_scaled_axis(Vector3::new(prior.1 .0, prior.1 .1, prior.1 .2)),
            );
            if let Ok(sol) = refine_pnp(&prior, &world, &image, &weights, &config) {
                check_solution(&sol, &world, &image, &weights, &config);
            }
        }

        #[test]
        fn finite_random_inputs_keep_every_promise(
            rows in prop::collection::vec(
                ((-5.0..5.0f64, -5.0..5.0f64, -5.0..5.0f64), (-1.0..1.0f64, -1.0..1.0f64), 0.0..=1.0f64),
                4..33,
            ),
            duplicate in any::<bool>(),
            min_inliers in 0u32..10,
        ) {
            let (world, image, weights) = split(&rows, duplicate);
            let config = PnpConfig { min_inliers, ..PnpConfig::default() };
            if let Ok(sol) = solve_pnp(&world, &image, &weights, &config) {
                check_solution(&sol, &world, &image, &weights, &config);
                let again = refine_pnp(&sol.camera_from_world, &world, &image, &weights, &config);
                if let Ok(again) = again {
                    check_solution(&again, &world, &image, &weights, &config);
                }
            }
        }
    }
}
