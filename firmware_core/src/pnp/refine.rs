//! Robust, confidence-weighted Levenberg-Marquardt on the reprojection error, and the
//! refinement passes (adaptive, then fixed objective with re-classification) built on it.

use nalgebra::{Cholesky, Matrix3, Matrix6, UnitQuaternion, Vector2, Vector3, Vector6};

use super::{CentredPose, PnpConfig, PnpError, PnpSolution, Problem, RobustLoss};
use super::{MAX_PNP_POINTS, MIN_PNP_POINTS};
use crate::geometry::{exp_so3, pose_is_finite};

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

/// The robust scale in use is at least this multiple of the median residual (1.5 x median
/// is about 1.8 sigma for Gaussian image noise).
const SCALE_PER_MEDIAN: f64 = 1.5;

/// Each LM iteration ignores points whose residual exceeds this multiple of the median
/// residual (and the outlier threshold): trimming that copes with gross outliers, which a
/// Huber loss alone does not (its influence is bounded, not zero).
const GATE_PER_MEDIAN: f64 = 3.0;

/// Rounds of "refine on the inliers, re-classify" after the first robust refinement.
const RECLASSIFY_ROUNDS: u32 = 3;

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
pub(super) fn residual(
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
pub(super) struct Classification {
    pub(super) mask: u32,
    /// Sum of the inliers' squared residual norms.
    sq: f64,
}

/// Residual statistics of all used points at one pose (one pass).
pub(super) struct Survey {
    classification: Classification,
    /// Number of used points in front of the camera.
    pub(super) in_front: u32,
    /// Median residual norm over the points in front of the camera.
    median: Option<f64>,
}

pub(super) fn survey(problem: &Problem, pose: &CentredPose, threshold: f64) -> Survey {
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
pub(super) struct Candidate {
    pub(super) pose: CentredPose,
    pub(super) classification: Classification,
    iterations: u32,
}

impl Candidate {
    fn count(&self) -> u32 {
        self.classification.mask.count_ones()
    }

    /// More inliers win; equal counts, the smaller residual.
    pub(super) fn better_than(&self, other: &Candidate) -> bool {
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
pub(super) fn polish(problem: &Problem, start: &CentredPose, config: &PnpConfig) -> Candidate {
    polish_surveyed(
        problem,
        start,
        &survey(problem, start, config.outlier_threshold),
        config,
    )
}

/// [`polish`] with the start's survey already taken.
pub(super) fn polish_surveyed(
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
pub(super) fn accept(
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

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use crate::pnp::tests::{car_metres, noisy_case, ones};
    use crate::pnp::MAX_REFINE_ITERATIONS_LIMIT;
    use nalgebra::Point3;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use std::{vec, vec::Vec};

    /// Robust LM (and the refinement passes on it) from extreme but finite starts, on
    /// extreme but finite correspondences: it stops within `max_refine_iterations` per pass
    /// and its pose is finite.
    #[test]
    fn lm_stops_within_its_cap_on_extreme_inputs() {
        let mut rng = ChaCha8Rng::seed_from_u64(98);
        let car = car_metres();
        let case = noisy_case(&mut rng, &car, 4.0..8.0, 1.0, 0);
        let mixed = |p: &Point3<f64>| Point3::new(p.x * 1e150, p.y, p.z * 1e-150);
        let worlds: [Vec<Point3<f64>>; 3] = [
            car.clone(),
            car.iter().map(|p| p * 1e150).collect(),
            car.iter().map(mixed).collect(),
        ];
        let images: [Vec<Vector2<f64>>; 4] = [
            case.image.clone(),
            case.image.iter().map(|x| x * 1e150).collect(),
            case.image.iter().map(|x| x * 1e-150).collect(),
            vec![Vector2::zeros(); car.len()],
        ];
        let starts = [
            CentredPose::identity(),
            CentredPose {
                rotation: exp_so3(&Vector3::new(0.5, -1.0, 2.0)),
                translation: Vector3::new(1e150, -1e150, 1e150),
            },
            CentredPose {
                rotation: UnitQuaternion::identity(),
                translation: Vector3::new(1e-150, 0.0, 1e-150),
            },
            CentredPose {
                rotation: UnitQuaternion::identity(),
                translation: Vector3::new(0.0, 1e150, 1e-150),
            },
        ];
        for config in [
            PnpConfig::default(),
            PnpConfig {
                max_refine_iterations: MAX_REFINE_ITERATIONS_LIMIT,
                robust_loss: RobustLoss::Cauchy,
                ..PnpConfig::default()
            },
        ] {
            for world in &worlds {
                for image in &images {
                    let Ok(problem) = Problem::new(world, image, &ones(car.len())) else {
                        continue;
                    };
                    for start in &starts {
                        for mode in [Mode::Adaptive, Mode::Fixed] {
                            let r =
                                levenberg_marquardt(&problem, problem.active, start, &config, mode);
                            assert!(r.iterations <= config.max_refine_iterations);
                            assert!(r.pose.is_finite());
                        }
                        let c = polish(&problem, start, &config);
                        assert!(c.iterations <= 4 * config.max_refine_iterations);
                        assert!(c.pose.is_finite() && c.classification.sq.is_finite());
                    }
                }
            }
        }
    }
}
