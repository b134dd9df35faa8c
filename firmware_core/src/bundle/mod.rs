//! Bounded, allocation-free bundle adjustment over a small window of views.
//!
//! A [`BundleProblem`] holds up to [`MAX_BA_VIEWS`] camera poses (`camera_from_world`), up to
//! [`MAX_BA_POINTS`] world points and at most one observation per (view, point) pair (an
//! undistorted normalised image point with a weight). Views and points can be held fixed.
//! [`bundle_adjust`] minimises the weighted, Huber-robustified sum of squared normalised
//! reprojection errors with Levenberg-Marquardt:
//!
//! * pose updates are 6-DOF twists applied on the left (`perturb_left`, `exp_so3`), point
//!   updates are additive;
//! * the points are eliminated first (their normal-equation blocks are 3x3), leaving the
//!   reduced camera system (Schur complement) of at most `6 * MAX_BA_VIEWS` unknowns, solved
//!   by a dense Cholesky factorisation restricted to the free views;
//! * a step is kept only when it strictly lowers the robust cost, so the cost never
//!   increases and an exact solution does not move beyond rounding;
//! * each call runs at most `max_iterations` trial steps, so its cost is bounded.
//!
//! All storage is fixed-size; the scratch space of one call (~60 KiB) lives on the stack.

use core::fmt;

use nalgebra::{Matrix3, Point3, SMatrix, SVector, UnitQuaternion, Vector2, Vector3};

use crate::geometry::{perturb_left, point_is_finite, pose_is_finite, Pose};

mod solve;

use solve::{evaluate_cost, linearize, solve_step, Layout, Linearization, Solver};

/// Most views in one problem.
pub const MAX_BA_VIEWS: usize = 10;
/// Most points in one problem (one per semantic keypoint).
pub const MAX_BA_POINTS: usize = shm_schemas::MAX_KEYPOINTS;
/// Largest reduced camera system: 6 unknowns per free view.
const MAX_CAMERA_PARAMS: usize = 6 * MAX_BA_VIEWS;
/// Largest accepted observation weight (keeps the cost finite for any finite input).
pub const MAX_OBSERVATION_WEIGHT: f64 = 1.0e6;
/// Most trial steps one [`bundle_adjust`] call runs, whatever
/// [`BundleConfig::max_iterations`] asks (bounds the cost of a call).
pub const MAX_BA_ITERATIONS_LIMIT: u32 = 1000;

/// Levenberg-Marquardt settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BundleConfig {
    /// Most trial steps (accepted or rejected) per call. Default 3: the cost of a call grows
    /// with it (`benches/bundle.rs` measures it), and the reconstruction calls again at every
    /// keyframe, warm-started, so convergence (4-7 steps after a new keyframe) is spread over
    /// keyframes. 0 only evaluates the cost; values above [`MAX_BA_ITERATIONS_LIMIT`] act as
    /// that limit.
    pub max_iterations: u32,
    /// Huber threshold on the reprojection-error norm, normalised image units. Residuals
    /// below it count quadratically, above it linearly. Default 0.005 (about 2.7 px at the
    /// Bebop 2's 530 px focal length). `f64::INFINITY`, zero, negative or NaN give plain
    /// least squares.
    pub robust_scale: f64,
    /// Initial Levenberg-Marquardt damping (> 0, relative to the normal-equation diagonal).
    /// Default 1e-4. Invalid values fall back to the default.
    pub initial_lambda: f64,
    /// Observations whose point lies closer than this to the camera's image plane (metres,
    /// along the optical axis) when the call starts are left out of that call, and trial steps
    /// that bring any used observation closer are rejected. Default 1e-3.
    pub min_depth_m: f64,
    /// Stop when an accepted step lowers the cost by less than this fraction. Default 1e-10.
    pub function_tolerance: f64,
}

impl Default for BundleConfig {
    fn default() -> Self {
        Self {
            max_iterations: 3,
            robust_scale: 0.005,
            initial_lambda: 1e-4,
            min_depth_m: 1e-3,
            function_tolerance: 1e-10,
        }
    }
}

impl BundleConfig {
    /// The configuration with invalid fields replaced by safe values.
    fn sanitized(&self) -> Self {
        let d = Self::default();
        Self {
            max_iterations: self.max_iterations.min(MAX_BA_ITERATIONS_LIMIT),
            robust_scale: if self.robust_scale.is_finite() && self.robust_scale > 0.0 {
                self.robust_scale
            } else {
                f64::INFINITY
            },
            initial_lambda: if self.initial_lambda.is_finite() && self.initial_lambda > 0.0 {
                self.initial_lambda
            } else {
                d.initial_lambda
            },
            min_depth_m: if self.min_depth_m.is_finite() && self.min_depth_m > 0.0 {
                self.min_depth_m
            } else {
                d.min_depth_m
            },
            function_tolerance: if self.function_tolerance.is_finite()
                && self.function_tolerance >= 0.0
            {
                self.function_tolerance
            } else {
                d.function_tolerance
            },
        }
    }
}

/// What one [`bundle_adjust`] call did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BundleReport {
    /// Robust cost when the call started (sum over used observations of
    /// `weight * huber(|r|^2)`, normalised image units squared).
    pub initial_cost: f64,
    /// Robust cost when the call returned; never above `initial_cost`.
    pub final_cost: f64,
    /// Trial steps computed (accepted or rejected).
    pub iterations: u32,
    /// Trial steps accepted.
    pub accepted_steps: u32,
    /// Observations used in this call.
    pub observations: u32,
}

/// Why a [`BundleProblem`] edit was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BundleError {
    /// The view index is not below [`MAX_BA_VIEWS`].
    ViewIndexOutOfRange,
    /// The point index is not below [`MAX_BA_POINTS`].
    PointIndexOutOfRange,
    /// A pose, point, image point or weight is not finite.
    NonFinite,
    /// A weight is negative or above [`MAX_OBSERVATION_WEIGHT`].
    InvalidWeight,
    /// The observation refers to a view slot that holds no view.
    ViewNotSet,
    /// The observation refers to a point slot that holds no point.
    PointNotSet,
}

impl fmt::Display for BundleError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::ViewIndexOutOfRange => write!(f, "view index must be below {MAX_BA_VIEWS}"),
            Self::PointIndexOutOfRange => write!(f, "point index must be below {MAX_BA_POINTS}"),
            Self::NonFinite => f.write_str("pose, point, image point or weight is not finite"),
            Self::InvalidWeight => write!(
                f,
                "observation weight must lie in [0, {MAX_OBSERVATION_WEIGHT}]"
            ),
            Self::ViewNotSet => f.write_str("observation refers to an empty view slot"),
            Self::PointNotSet => f.write_str("observation refers to an empty point slot"),
        }
    }
}

impl core::error::Error for BundleError {}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum SlotState {
    Empty,
    Free,
    Fixed,
}

#[derive(Clone, Copy, Debug, PartialEq)]
struct Observation {
    image_point: Vector2<f64>,
    /// 0 = no observation.
    weight: f64,
}

const NO_OBSERVATION: Observation = Observation {
    image_point: Vector2::new(0.0, 0.0),
    weight: 0.0,
};

/// A fixed-capacity bundle-adjustment problem: views (`camera_from_world`), world points and
/// their observations. Every stored value is finite.
#[derive(Clone, Debug, PartialEq)]
pub struct BundleProblem {
    views: [Pose; MAX_BA_VIEWS],
    view_state: [SlotState; MAX_BA_VIEWS],
    points: [Point3<f64>; MAX_BA_POINTS],
    point_state: [SlotState; MAX_BA_POINTS],
    /// `observations[view][point]`.
    observations: [[Observation; MAX_BA_POINTS]; MAX_BA_VIEWS],
}

impl Default for BundleProblem {
    fn default() -> Self {
        Self::new()
    }
}

impl BundleProblem {
    /// An empty problem.
    pub fn new() -> Self {
        Self {
            views: [Pose::identity(); MAX_BA_VIEWS],
            view_state: [SlotState::Empty; MAX_BA_VIEWS],
            points: [Point3::origin(); MAX_BA_POINTS],
            point_state: [SlotState::Empty; MAX_BA_POINTS],
            observations: [[NO_OBSERVATION; MAX_BA_POINTS]; MAX_BA_VIEWS],
        }
    }

    /// Removes every view, point and observation.
    pub fn clear(&mut self) {
        *self = Self::new();
    }

    /// Puts a camera pose (`camera_from_world`) in view slot `index`; a `fixed` view is never
    /// moved. Observations already in the slot are kept.
    pub fn set_view(
        &mut self,
        index: usize,
        camera_from_world: &Pose,
        fixed: bool,
    ) -> Result<(), BundleError> {
        if !pose_is_finite(camera_from_world) {
            return Err(BundleError::NonFinite);
        }
        let (pose, state) = self
            .views
            .get_mut(index)
            .zip(self.view_state.get_mut(index))
            .ok_or(BundleError::ViewIndexOutOfRange)?;
        *pose = *camera_from_world;
        *state = if fixed {
            SlotState::Fixed
        } else {
            SlotState::Free
        };
        Ok(())
    }

    /// Empties view slot `index` and drops its observations (no-op when out of range).
    pub fn remove_view(&mut self, index: usize) {
        if let Some(state) = self.view_state.get_mut(index) {
            *state = SlotState::Empty;
        }
        if let Some(row) = self.observations.get_mut(index) {
            *row = [NO_OBSERVATION; MAX_BA_POINTS];
        }
    }

    /// The pose in view slot `index`, if any.
    pub fn view(&self, index: usize) -> Option<Pose> {
        match self.view_state.get(index) {
            Some(SlotState::Free | SlotState::Fixed) => self.views.get(index).copied(),
            _ => None,
        }
    }

    /// Whether view slot `index` holds a fixed view (`None` when the slot is empty).
    pub fn is_view_fixed(&self, index: usize) -> Option<bool> {
        match self.view_state.get(index) {
            Some(SlotState::Free) => Some(false),
            Some(SlotState::Fixed) => Some(true),
            _ => None,
        }
    }

    /// Puts a world point in point slot `index` (free to move). Observations already
    /// recorded for the slot are kept.
    pub fn set_point(&mut self, index: usize, point: &Point3<f64>) -> Result<(), BundleError> {
        if !point_is_finite(point) {
            return Err(BundleError::NonFinite);
        }
        let (p, state) = self
            .points
            .get_mut(index)
            .zip(self.point_state.get_mut(index))
            .ok_or(BundleError::PointIndexOutOfRange)?;
        *p = *point;
        *state = SlotState::Free;
        Ok(())
    }

    /// Holds point `index` fixed (a known landmark that only constrains the views) or frees
    /// it again.
    pub fn set_point_fixed(&mut self, index: usize, fixed: bool) -> Result<(), BundleError> {
        let state = self
            .point_state
            .get_mut(index)
            .ok_or(BundleError::PointIndexOutOfRange)?;
        match state {
            SlotState::Empty => Err(BundleError::PointNotSet),
            _ => {
                *state = if fixed {
                    SlotState::Fixed
                } else {
                    SlotState::Free
                };
                Ok(())
            }
        }
    }

    /// Empties point slot `index` and drops its observations (no-op when out of range).
    pub fn remove_point(&mut self, index: usize) {
        if let Some(state) = self.point_state.get_mut(index) {
            *state = SlotState::Empty;
        }
        for row in &mut self.observations {
            if let Some(o) = row.get_mut(index) {
                *o = NO_OBSERVATION;
            }
        }
    }

    /// The point in slot `index`, if any.
    pub fn point(&self, index: usize) -> Option<Point3<f64>> {
        match self.point_state.get(index) {
            Some(SlotState::Free | SlotState::Fixed) => self.points.get(index).copied(),
            _ => None,
        }
    }

    /// Whether point slot `index` holds a fixed point (`None` when the slot is empty).
    pub fn is_point_fixed(&self, index: usize) -> Option<bool> {
        match self.point_state.get(index) {
            Some(SlotState::Free) => Some(false),
            Some(SlotState::Fixed) => Some(true),
            _ => None,
        }
    }

    /// Records that view `view` sees point `point` at the undistorted normalised image point
    /// `image_point` with `weight` (0 removes the observation). Both slots must be set.
    pub fn set_observation(
        &mut self,
        view: usize,
        point: usize,
        image_point: &Vector2<f64>,
        weight: f64,
    ) -> Result<(), BundleError> {
        let view_state = self
            .view_state
            .get(view)
            .ok_or(BundleError::ViewIndexOutOfRange)?;
        let point_state = self
            .point_state
            .get(point)
            .ok_or(BundleError::PointIndexOutOfRange)?;
        if *view_state == SlotState::Empty {
            return Err(BundleError::ViewNotSet);
        }
        if *point_state == SlotState::Empty {
            return Err(BundleError::PointNotSet);
        }
        if !(image_point.x.is_finite() && image_point.y.is_finite() && weight.is_finite()) {
            return Err(BundleError::NonFinite);
        }
        if !(0.0..=MAX_OBSERVATION_WEIGHT).contains(&weight) {
            return Err(BundleError::InvalidWeight);
        }
        let slot = self
            .observations
            .get_mut(view)
            .and_then(|row| row.get_mut(point))
            .ok_or(BundleError::ViewIndexOutOfRange)?;
        *slot = Observation {
            image_point: *image_point,
            weight,
        };
        Ok(())
    }

    /// Removes the observation of `point` in `view` (no-op when absent or out of range).
    pub fn remove_observation(&mut self, view: usize, point: usize) {
        if let Some(o) = self
            .observations
            .get_mut(view)
            .and_then(|row| row.get_mut(point))
        {
            *o = NO_OBSERVATION;
        }
    }

    /// Number of observations whose view and point slots are both set.
    pub fn observation_count(&self) -> u32 {
        let mut n = 0;
        for (row, vs) in self.observations.iter().zip(&self.view_state) {
            for (o, ps) in row.iter().zip(&self.point_state) {
                if *vs != SlotState::Empty && *ps != SlotState::Empty && o.weight > 0.0 {
                    n += 1;
                }
            }
        }
        n
    }

    /// The robust cost [`bundle_adjust`] would start from with `config`.
    pub fn cost(&self, config: &BundleConfig) -> f64 {
        let cfg = config.sanitized();
        let active = self.active_mask(cfg.min_depth_m);
        evaluate_cost(&self.views, &self.points, &self.observations, &active, &cfg)
            .unwrap_or(f64::INFINITY)
    }

    /// Per view, a bit mask of the points whose observation is used: weight > 0, both slots
    /// set, point in front of the camera.
    fn active_mask(&self, min_depth_m: f64) -> [u32; MAX_BA_VIEWS] {
        let mut mask = [0u32; MAX_BA_VIEWS];
        for (((m, row), pose), vs) in mask
            .iter_mut()
            .zip(&self.observations)
            .zip(&self.views)
            .zip(&self.view_state)
        {
            if *vs == SlotState::Empty {
                continue;
            }
            let r = pose.rotation.to_rotation_matrix();
            for (k, ((o, p), ps)) in row
                .iter()
                .zip(&self.points)
                .zip(&self.point_state)
                .enumerate()
            {
                if *ps == SlotState::Empty || !(o.weight > 0.0) {
                    continue;
                }
                let pc = r * p + pose.translation.vector;
                if pc.z >= min_depth_m {
                    *m |= 1 << k;
                }
            }
        }
        mask
    }
}

/// Levenberg-Marquardt on `problem` (in place), at most `config.max_iterations` trial steps.
/// The robust cost never increases; fixed views and points are not touched.
pub fn bundle_adjust(problem: &mut BundleProblem, config: &BundleConfig) -> BundleReport {
    let cfg = config.sanitized();
    let active = problem.active_mask(cfg.min_depth_m);
    let observations = active.iter().map(|m| m.count_ones()).sum();
    let initial_cost = evaluate_cost(
        &problem.views,
        &problem.points,
        &problem.observations,
        &active,
        &cfg,
    )
    .unwrap_or(f64::INFINITY);
    let mut report = BundleReport {
        initial_cost,
        final_cost: initial_cost,
        iterations: 0,
        accepted_steps: 0,
        observations,
    };
    if !initial_cost.is_finite() || initial_cost == 0.0 {
        return report;
    }

    let mut layout = Layout {
        free_views: heapless::Vec::new(),
        free_index: [None; MAX_BA_VIEWS],
        free_points: [false; MAX_BA_POINTS],
    };
    for (slot, (state, index)) in problem
        .view_state
        .iter()
        .zip(layout.free_index.iter_mut())
        .enumerate()
    {
        if *state == SlotState::Free && layout.free_views.push(slot).is_ok() {
            *index = Some(layout.free_views.len() - 1);
        }
    }
    let seen = active.iter().fold(0u32, |acc, m| acc | m);
    for (k, (free, state)) in layout
        .free_points
        .iter_mut()
        .zip(&problem.point_state)
        .enumerate()
    {
        *free = *state == SlotState::Free && seen & (1 << k) != 0;
    }
    if layout.free_views.is_empty() && !layout.free_points.iter().any(|f| *f) {
        return report;
    }

    let mut lin = Linearization::new();
    let mut solver = Solver {
        s: SMatrix::zeros(),
        rhs: SVector::zeros(),
        v_inv: [Matrix3::zeros(); MAX_BA_POINTS],
    };
    let mut points_step = [Vector3::zeros(); MAX_BA_POINTS];
    linearize(problem, &active, &layout, &cfg, &mut lin);

    let mut cost = initial_cost;
    let mut lambda = cfg.initial_lambda;
    while report.iterations < cfg.max_iterations {
        report.iterations += 1;
        let solved = solve_step(&lin, &layout, lambda, &mut solver, &mut points_step);
        let accepted = solved.and_then(|()| {
            let mut views = problem.views;
            for (f, slot) in layout.free_views.iter().enumerate() {
                let d = solver.rhs.fixed_rows::<6>(6 * f);
                let pose = views.get_mut(*slot)?;
                let moved = perturb_left(
                    pose,
                    &d.fixed_rows::<3>(0).into_owned(),
                    &d.fixed_rows::<3>(3).into_owned(),
                );
                pose.translation = moved.translation;
                pose.rotation = UnitQuaternion::new_normalize(moved.rotation.into_inner());
            }
            let mut points = problem.points;
            for ((p, step), free) in points.iter_mut().zip(&points_step).zip(&layout.free_points) {
                if *free {
                    *p += step;
                }
            }
            if !views.iter().all(pose_is_finite) || !points.iter().all(point_is_finite) {
                return None;
            }
            let c = evaluate_cost(&views, &points, &problem.observations, &active, &cfg)?;
            (c < cost).then_some((views, points, c))
        });
        match accepted {
            Some((views, points, c)) => {
                problem.views = views;
                problem.points = points;
                let decrease = (cost - c) / cost;
                cost = c;
                report.accepted_steps += 1;
                lambda = (lambda * 0.2).max(1e-12);
                if decrease < cfg.function_tolerance || cost == 0.0 {
                    break;
                }
                if report.iterations < cfg.max_iterations {
                    linearize(problem, &active, &layout, &cfg, &mut lin);
                }
            }
            None => {
                lambda *= 10.0;
                if lambda > 1e16 {
                    break;
                }
            }
        }
    }
    report.final_cost = cost;
    report
}
