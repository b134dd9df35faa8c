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

use nalgebra::{
    Matrix3, Matrix6, Matrix6x3, Point3, Rotation3, SMatrix, SVector, UnitQuaternion, Vector2,
    Vector3, Vector6,
};

use crate::geometry::{perturb_left, point_is_finite, pose_is_finite, Pose};

/// Most views in one problem.
pub const MAX_BA_VIEWS: usize = 10;
/// Most points in one problem (one per semantic keypoint).
pub const MAX_BA_POINTS: usize = shm_schemas::MAX_KEYPOINTS;
/// Largest reduced camera system: 6 unknowns per free view.
const MAX_CAMERA_PARAMS: usize = 6 * MAX_BA_VIEWS;
/// Largest accepted observation weight (keeps the cost finite for any finite input).
pub const MAX_OBSERVATION_WEIGHT: f64 = 1.0e6;

/// Levenberg-Marquardt settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BundleConfig {
    /// Most trial steps (accepted or rejected) per call. Default 3: the cost of a call grows
    /// with it (`benches/bundle.rs` measures it), and the reconstruction calls again at every
    /// keyframe, warm-started, so convergence (4-7 steps after a new keyframe) is spread over
    /// keyframes. 0 only evaluates the cost.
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
            max_iterations: self.max_iterations,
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

/// Huber loss of a squared residual norm and its derivative with respect to that square.
fn huber(s: f64, scale: f64) -> (f64, f64) {
    let k2 = scale * scale;
    if s <= k2 {
        (s, 1.0)
    } else {
        let n = libm::sqrt(s);
        (2.0 * scale * n - k2, scale / n)
    }
}

fn rotations(views: &[Pose; MAX_BA_VIEWS]) -> [Rotation3<f64>; MAX_BA_VIEWS] {
    let mut r = [Rotation3::identity(); MAX_BA_VIEWS];
    for (ri, v) in r.iter_mut().zip(views) {
        *ri = v.rotation.to_rotation_matrix();
    }
    r
}

/// Robust cost over the active observations; `None` when a point falls below the minimum
/// depth or the sum is not finite.
fn evaluate_cost(
    views: &[Pose; MAX_BA_VIEWS],
    points: &[Point3<f64>; MAX_BA_POINTS],
    observations: &[[Observation; MAX_BA_POINTS]; MAX_BA_VIEWS],
    active: &[u32; MAX_BA_VIEWS],
    cfg: &BundleConfig,
) -> Option<f64> {
    let rot = rotations(views);
    let mut cost = 0.0;
    for (((row, mask), pose), r) in observations.iter().zip(active).zip(views).zip(&rot) {
        if *mask == 0 {
            continue;
        }
        for (k, (o, p)) in row.iter().zip(points).enumerate() {
            if mask & (1 << k) == 0 {
                continue;
            }
            let pc = r * p + pose.translation.vector;
            if !(pc.z >= cfg.min_depth_m) {
                return None;
            }
            let e = Vector2::new(pc.x / pc.z - o.image_point.x, pc.y / pc.z - o.image_point.y);
            cost += o.weight * huber(e.norm_squared(), cfg.robust_scale).0;
        }
    }
    if cost.is_finite() {
        Some(cost)
    } else {
        None
    }
}

/// Normal equations at the current estimate, grouped for the Schur complement.
struct Linearization {
    /// Pose-pose blocks per free view.
    u: [Matrix6<f64>; MAX_BA_VIEWS],
    /// Pose gradients per free view.
    gc: [Vector6<f64>; MAX_BA_VIEWS],
    /// Point-point blocks per point.
    v: [Matrix3<f64>; MAX_BA_POINTS],
    /// Point gradients per point.
    gp: [Vector3<f64>; MAX_BA_POINTS],
    /// Pose-point blocks, `w[point][free view]`.
    w: [[Matrix6x3<f64>; MAX_BA_VIEWS]; MAX_BA_POINTS],
    /// Per point, bit f set when free view f observes it and the point is free.
    coupled: [u32; MAX_BA_POINTS],
}

impl Linearization {
    fn new() -> Self {
        Self {
            u: [Matrix6::zeros(); MAX_BA_VIEWS],
            gc: [Vector6::zeros(); MAX_BA_VIEWS],
            v: [Matrix3::zeros(); MAX_BA_POINTS],
            gp: [Vector3::zeros(); MAX_BA_POINTS],
            w: [[Matrix6x3::zeros(); MAX_BA_VIEWS]; MAX_BA_POINTS],
            coupled: [0; MAX_BA_POINTS],
        }
    }
}

/// What is free in one call.
struct Layout {
    /// View slot of each free view, in order.
    free_views: heapless::Vec<usize, MAX_BA_VIEWS>,
    /// Free index of each view slot.
    free_index: [Option<usize>; MAX_BA_VIEWS],
    /// Points that move.
    free_points: [bool; MAX_BA_POINTS],
}

fn linearize(
    problem: &BundleProblem,
    active: &[u32; MAX_BA_VIEWS],
    layout: &Layout,
    cfg: &BundleConfig,
    lin: &mut Linearization,
) {
    lin.u = [Matrix6::zeros(); MAX_BA_VIEWS];
    lin.gc = [Vector6::zeros(); MAX_BA_VIEWS];
    lin.v = [Matrix3::zeros(); MAX_BA_POINTS];
    lin.gp = [Vector3::zeros(); MAX_BA_POINTS];
    lin.coupled = [0; MAX_BA_POINTS];
    let rot = rotations(&problem.views);
    for ((((row, mask), pose), r), free_view) in problem
        .observations
        .iter()
        .zip(active)
        .zip(&problem.views)
        .zip(&rot)
        .zip(&layout.free_index)
    {
        if *mask == 0 {
            continue;
        }
        for (k, ((((o, p), free_point), vblock), gp)) in row
            .iter()
            .zip(&problem.points)
            .zip(&layout.free_points)
            .zip(lin.v.iter_mut())
            .zip(lin.gp.iter_mut())
            .enumerate()
        {
            if mask & (1 << k) == 0 {
                continue;
            }
            let pc = r * p + pose.translation.vector;
            if !(pc.z > 0.0) {
                continue;
            }
            let inv_z = 1.0 / pc.z;
            let u = pc.x * inv_z;
            let v = pc.y * inv_z;
            let e = Vector2::new(u - o.image_point.x, v - o.image_point.y);
            let wt = o.weight * huber(e.norm_squared(), cfg.robust_scale).1;
            // d(u, v) / d(point): rows of R combined by the projection's derivative.
            let m = r.matrix();
            let (r0, r1, r2) = (
                m.row(0).transpose(),
                m.row(1).transpose(),
                m.row(2).transpose(),
            );
            let jpu = (r0 - r2 * u) * inv_z;
            let jpv = (r1 - r2 * v) * inv_z;
            if *free_point {
                rank2_update(
                    vblock.as_mut_slice(),
                    wt,
                    jpu.as_slice(),
                    jpu.as_slice(),
                    jpv.as_slice(),
                    jpv.as_slice(),
                );
                *gp += (jpu * e.x + jpv * e.y) * wt;
            }
            let Some(f) = *free_view else {
                continue;
            };
            // d(u, v) / d(omega, t) for the left perturbation p_c' = exp(omega) p_c + t.
            let ju = Vector6::new(-u * v, 1.0 + u * u, -v, inv_z, 0.0, -u * inv_z);
            let jv = Vector6::new(-(1.0 + v * v), u * v, u, 0.0, inv_z, -v * inv_z);
            if let (Some(ub), Some(gc)) = (lin.u.get_mut(f), lin.gc.get_mut(f)) {
                rank2_update(
                    ub.as_mut_slice(),
                    wt,
                    ju.as_slice(),
                    ju.as_slice(),
                    jv.as_slice(),
                    jv.as_slice(),
                );
                *gc += (ju * e.x + jv * e.y) * wt;
            }
            if *free_point {
                if let (Some(w), Some(c)) = (
                    lin.w.get_mut(k).and_then(|wr| wr.get_mut(f)),
                    lin.coupled.get_mut(k),
                ) {
                    w.fill(0.0);
                    rank2_update(
                        w.as_mut_slice(),
                        wt,
                        ju.as_slice(),
                        jpu.as_slice(),
                        jv.as_slice(),
                        jpv.as_slice(),
                    );
                    *c |= 1 << f;
                }
            }
        }
    }
}

/// Marquardt damping: lambda times the diagonal, clamped so empty directions stay solvable.
fn damp_diagonal(d: f64, lambda: f64) -> f64 {
    lambda * d.clamp(1e-6, 1e32)
}

/// Scratch space for one solve.
struct Solver {
    /// Reduced camera system; only the upper triangle of the leading `6 nf` block is used,
    /// and it is overwritten with the Cholesky factor `U` (`S = U^T U`).
    s: SMatrix<f64, MAX_CAMERA_PARAMS, MAX_CAMERA_PARAMS>,
    rhs: SVector<f64, MAX_CAMERA_PARAMS>,
    v_inv: [Matrix3<f64>; MAX_BA_POINTS],
}

/// One damped Gauss-Newton step: camera twists (free-view order) and point updates, or
/// `None` when a system is not positive definite at this damping.
fn solve_step(
    lin: &Linearization,
    layout: &Layout,
    lambda: f64,
    solver: &mut Solver,
    points_step: &mut [Vector3<f64>; MAX_BA_POINTS],
) -> Option<()> {
    let nf = layout.free_views.len();
    let n = 6 * nf;
    // Diagonal blocks: U + lambda D; off-diagonal: zero.
    for f1 in 0..nf {
        let u = lin.u.get(f1)?;
        let g = lin.gc.get(f1)?;
        let d = u + Matrix6::from_diagonal(&u.diagonal().map(|x| damp_diagonal(x, lambda)));
        solver
            .s
            .fixed_view_mut::<6, 6>(6 * f1, 6 * f1)
            .copy_from(&d);
        for f2 in (f1 + 1)..nf {
            solver.s.fixed_view_mut::<6, 6>(6 * f1, 6 * f2).fill(0.0);
        }
        solver.rhs.fixed_rows_mut::<6>(6 * f1).copy_from(&(-g));
    }
    // Eliminate the points.
    for (((v, gp), (w_row, coupled)), (v_inv, free)) in lin
        .v
        .iter()
        .zip(&lin.gp)
        .zip(lin.w.iter().zip(&lin.coupled))
        .zip(solver.v_inv.iter_mut().zip(&layout.free_points))
    {
        if !*free {
            continue;
        }
        let vd = v + Matrix3::from_diagonal(&v.diagonal().map(|x| damp_diagonal(x, lambda)));
        *v_inv = vd.cholesky()?.inverse();
        if *coupled == 0 {
            continue;
        }
        for (f1, w1) in w_row.iter().enumerate().take(nf) {
            if coupled & (1 << f1) == 0 {
                continue;
            }
            let y = w1 * *v_inv;
            let mut r = solver.rhs.fixed_rows_mut::<6>(6 * f1);
            r += y * gp;
            for (f2, w2) in w_row.iter().enumerate().take(nf).skip(f1) {
                if coupled & (1 << f2) == 0 {
                    continue;
                }
                schur_update(solver.s.as_mut_slice(), 6 * f1, 6 * f2, &y, w2);
            }
        }
    }
    if n > 0 {
        cholesky_solve_upper(solver.s.as_mut_slice(), solver.rhs.as_mut_slice(), n)?;
    }
    // Back-substitute the points: dp = V^-1 (-gp - W^T dc).
    for ((((step, gp), (w_row, coupled)), v_inv), free) in points_step
        .iter_mut()
        .zip(&lin.gp)
        .zip(lin.w.iter().zip(&lin.coupled))
        .zip(&solver.v_inv)
        .zip(&layout.free_points)
    {
        if !*free {
            *step = Vector3::zeros();
            continue;
        }
        let mut b = -gp;
        for (f, w) in w_row.iter().enumerate().take(nf) {
            if coupled & (1 << f) != 0 {
                b -= w.transpose() * solver.rhs.fixed_rows::<6>(6 * f);
            }
        }
        *step = v_inv * b;
    }
    Some(())
}

/// `S[row0.., col0..] -= y * w^T` on a 6x6 block of the column-major reduced camera system
/// (slice loops: nalgebra's element iterators do not vectorise).
fn schur_update(s: &mut [f64], row0: usize, col0: usize, y: &Matrix6x3<f64>, w: &Matrix6x3<f64>) {
    const STRIDE: usize = MAX_CAMERA_PARAMS;
    let mut yc = y.as_slice().chunks_exact(6);
    let mut wc = w.as_slice().chunks_exact(6);
    let (Some(y0), Some(y1), Some(y2), Some(w0), Some(w1), Some(w2)) = (
        yc.next(),
        yc.next(),
        yc.next(),
        wc.next(),
        wc.next(),
        wc.next(),
    ) else {
        return;
    };
    for (c, ((a, b), d)) in w0.iter().zip(w1).zip(w2).enumerate() {
        let start = (col0 + c) * STRIDE + row0;
        let Some(col) = s.get_mut(start..start + 6) else {
            return;
        };
        for (((dst, p), q), r) in col.iter_mut().zip(y0).zip(y1).zip(y2) {
            *dst -= p * a + q * b + r * d;
        }
    }
}

/// `M += wt (a1 b1^T + a2 b2^T)` on a column-major matrix with `a1.len()` rows.
fn rank2_update(m: &mut [f64], wt: f64, a1: &[f64], b1: &[f64], a2: &[f64], b2: &[f64]) {
    let rows = a1.len();
    if rows == 0 {
        return;
    }
    for (col, (x1, x2)) in m.chunks_exact_mut(rows).zip(b1.iter().zip(b2)) {
        let (x1, x2) = (wt * x1, wt * x2);
        for ((d, p), q) in col.iter_mut().zip(a1).zip(a2) {
            *d += p * x1 + q * x2;
        }
    }
}

/// Dot product over the common length with four independent accumulators (a fixed order,
/// so the result is deterministic, without serialising on one floating-point add chain).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (a.get(..n).unwrap_or(&[]), b.get(..n).unwrap_or(&[]));
    let mut acc = [0.0f64; 4];
    let mut ca = a.chunks_exact(4);
    let mut cb = b.chunks_exact(4);
    for (x, y) in (&mut ca).zip(&mut cb) {
        for ((s, xi), yi) in acc.iter_mut().zip(x).zip(y) {
            *s += xi * yi;
        }
    }
    let mut tail = 0.0;
    for (x, y) in ca.remainder().iter().zip(cb.remainder()) {
        tail += x * y;
    }
    let [a0, a1, a2, a3] = acc;
    (a0 + a1) + (a2 + a3) + tail
}

/// In-place Cholesky `A = U^T U` of the leading `n x n` block of a column-major square
/// matrix with stride `MAX_CAMERA_PARAMS` (upper triangle read, `U` written there), then the
/// solve of `A x = b` in place of `b`. `None` when `A` is not numerically positive definite.
fn cholesky_solve_upper(a: &mut [f64], b: &mut [f64], n: usize) -> Option<()> {
    const STRIDE: usize = MAX_CAMERA_PARAMS;
    // Reciprocals of U's diagonal: multiplications instead of divisions on the critical path.
    let mut inv_diag = [0.0f64; MAX_CAMERA_PARAMS];
    for i in 0..n {
        let (left, right) = a.split_at_mut_checked(i * STRIDE)?;
        let col_i = right.get_mut(..=i)?;
        for (j, inv) in inv_diag.iter().enumerate().take(i) {
            let col_j = left.get(j * STRIDE..j * STRIDE + j)?;
            let (head, rest) = col_i.split_at_mut(j);
            let d = dot(head, col_j);
            let x = rest.first_mut()?;
            *x = (*x - d) * inv;
        }
        let (head, last) = col_i.split_at_mut(i);
        let x = last.first_mut()?;
        let s = *x - dot(head, head);
        if !(s > 0.0 && s.is_finite()) {
            return None;
        }
        *x = libm::sqrt(s);
        *inv_diag.get_mut(i)? = 1.0 / *x;
    }
    // U^T y = b.
    for i in 0..n {
        let col_i = a.get(i * STRIDE..=i * STRIDE + i)?;
        let (head, rest) = b.split_at_mut_checked(i)?;
        let d = dot(col_i, head);
        let x = rest.first_mut()?;
        *x = (*x - d) * inv_diag.get(i)?;
    }
    // U x = y, column by column from the last.
    for i in (0..n).rev() {
        let col_i = a.get(i * STRIDE..=i * STRIDE + i)?;
        let (head, rest) = b.split_at_mut_checked(i)?;
        let x = rest.first_mut()?;
        *x *= inv_diag.get(i)?;
        let xi = *x;
        for (h, u) in head.iter_mut().zip(col_i) {
            *h -= u * xi;
        }
    }
    if b.iter().take(n).all(|v| v.is_finite()) {
        Some(())
    } else {
        None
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

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::geometry::{exp_so3, theta_u};
    use crate::triangulation::tests::{look_at, project};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// The 14-keypoint mean car shape, scaled to metres.
    pub(crate) fn car() -> [Point3<f64>; 14] {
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

    struct Scene {
        truth_views: [Pose; MAX_BA_VIEWS],
        truth_points: [Point3<f64>; 14],
        problem: BundleProblem,
    }

    /// Ten views on an arc around the car (the first two a 0.3 m sideways stereo pair,
    /// fixed), every point observed in every view with `noise_px` of image noise; the free
    /// views and the points start perturbed by `pose_error` (rad, m) and `point_error_m`.
    fn scene(seed: u64, noise_px: f64, pose_error: (f64, f64), point_error_m: f64) -> Scene {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let centre = Point3::new(0.0, 0.0, 0.6);
        let mut truth_views = [Pose::identity(); MAX_BA_VIEWS];
        for (k, v) in truth_views.iter_mut().enumerate() {
            let az = if k == 0 {
                0.0
            } else {
                0.06 + 0.12 * (k - 1) as f64
            };
            let radius = 5.0 + 0.2 * libm::sin(k as f64);
            let c = Point3::new(radius * libm::cos(az), radius * libm::sin(az), 1.8);
            *v = look_at(c, centre);
        }
        let truth_points = car();
        let mut problem = BundleProblem::new();
        let noise = Normal::new(0.0, noise_px.max(1e-300) / 530.0).unwrap();
        let draw = |rng: &mut ChaCha8Rng| {
            if noise_px > 0.0 {
                noise.sample(rng)
            } else {
                0.0
            }
        };
        for (k, p) in truth_points.iter().enumerate() {
            let d = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            );
            problem.set_point(k, &(p + d * point_error_m)).unwrap();
        }
        for (k, v) in truth_views.iter().enumerate() {
            let fixed = k < 2;
            let start = if fixed {
                *v
            } else {
                let w = Vector3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                );
                let t = Vector3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                );
                perturb_left(v, &(w * pose_error.0), &(t * pose_error.1))
            };
            problem.set_view(k, &start, fixed).unwrap();
            for (j, p) in truth_points.iter().enumerate() {
                let x = project(v, p) + Vector2::new(draw(&mut rng), draw(&mut rng));
                problem.set_observation(k, j, &x, 1.0).unwrap();
            }
        }
        Scene {
            truth_views,
            truth_points,
            problem,
        }
    }

    fn errors(s: &Scene) -> (f64, f64, f64) {
        let mut point_sq = 0.0;
        for (k, p) in s.truth_points.iter().enumerate() {
            point_sq += (s.problem.point(k).unwrap() - p).norm_squared();
        }
        let (mut rot_sq, mut pos_sq) = (0.0, 0.0);
        for (k, v) in s.truth_views.iter().enumerate() {
            let e = s.problem.view(k).unwrap() * v.inverse();
            rot_sq += theta_u(&e.rotation).norm_squared();
            let c_est = s.problem.view(k).unwrap().inverse().translation.vector;
            pos_sq += (c_est - v.inverse().translation.vector).norm_squared();
        }
        (
            libm::sqrt(point_sq / 14.0),
            libm::sqrt(rot_sq / 10.0),
            libm::sqrt(pos_sq / 10.0),
        )
    }

    #[test]
    fn exact_solution_does_not_move() {
        let mut s = scene(1, 0.0, (0.0, 0.0), 0.0);
        let before = s.problem.clone();
        let cfg = BundleConfig {
            max_iterations: 4,
            ..BundleConfig::default()
        };
        let report = bundle_adjust(&mut s.problem, &cfg);
        assert!(report.final_cost <= report.initial_cost);
        assert!(report.initial_cost < 1e-25, "{report:?}");
        assert_eq!(report.observations, 140);
        for k in 0..MAX_BA_VIEWS {
            let a = before.view(k).unwrap();
            let b = s.problem.view(k).unwrap();
            assert!((a.translation.vector - b.translation.vector).norm() < 1e-13);
            assert!(a.rotation.angle_to(&b.rotation) < 1e-13);
        }
        for k in 0..14 {
            assert!((before.point(k).unwrap() - s.problem.point(k).unwrap()).norm() < 1e-13);
        }
    }

    #[test]
    fn recovers_exact_solution_from_perturbed_start() {
        let mut s = scene(2, 0.0, (0.02, 0.1), 0.1);
        let cfg = BundleConfig {
            max_iterations: 50,
            ..BundleConfig::default()
        };
        let report = bundle_adjust(&mut s.problem, &cfg);
        assert!(report.final_cost < 1e-20, "{report:?}");
        let (p, r, c) = errors(&s);
        assert!(p < 1e-9 && r < 1e-9 && c < 1e-9, "{p} {r} {c}");
    }

    /// Runs 40 single-iteration calls from a perturbed start, checking after every call
    /// that the cost did not increase; returns the ground-truth errors before and after.
    fn run_from_perturbed(seed: u64, noise_px: f64) -> ((f64, f64, f64), (f64, f64, f64)) {
        let mut s = scene(seed, noise_px, (0.05, 0.5), 0.5);
        let fixed: [Pose; 2] = [s.problem.view(0).unwrap(), s.problem.view(1).unwrap()];
        let before = errors(&s);
        let cfg = BundleConfig {
            max_iterations: 1,
            ..BundleConfig::default()
        };
        let mut last = s.problem.cost(&cfg);
        for _ in 0..40 {
            let report = bundle_adjust(&mut s.problem, &cfg);
            assert_eq!(report.initial_cost, last);
            assert!(report.final_cost <= report.initial_cost, "{report:?}");
            last = report.final_cost;
        }
        // The fixed views are bit-identical.
        assert_eq!(s.problem.view(0).unwrap(), fixed[0]);
        assert_eq!(s.problem.view(1).unwrap(), fixed[1]);
        // At the least-squares minimum the cost is chi-square: sigma^2 (2 N - unknowns) with
        // N = 140 observations, 8 free views and 14 points.
        let sigma = noise_px / 530.0;
        let expected = sigma * sigma * (280.0 - 48.0 - 42.0);
        assert!(
            last > 0.6 * expected && last < 1.4 * expected,
            "cost {last} vs chi-square mean {expected}"
        );
        (before, errors(&s))
    }

    #[test]
    fn noisy_cost_never_increases_and_error_drops() {
        for seed in 0..4 {
            let ((p0, r0, c0), (p1, r1, c1)) = run_from_perturbed(10 + seed, 1.0);
            assert!(
                p1 < 0.5 * p0 && r1 < 0.5 * r0 && c1 < 0.5 * c0,
                "{p0} {r0} {c0} -> {p1} {r1} {c1}"
            );
            // Only the 0.3 m stereo pair fixes the scale: with 1 px of noise the car's depth
            // from the pair is known to ~0.2 m per point, ~6 cm over 14 points, so the
            // world-frame errors are centimetres to a decimetre.
            assert!(p1 < 0.15 && c1 < 0.2 && r1 < 0.02, "{p1} {r1} {c1}");
            // Ten times less noise, ten times smaller errors.
            let (_, (p2, r2, c2)) = run_from_perturbed(10 + seed, 0.1);
            assert!(p2 < 0.015 && c2 < 0.02 && r2 < 0.002, "{p2} {r2} {c2}");
        }
    }

    #[test]
    fn huber_loss_limits_a_gross_outlier() {
        let x = {
            let s = scene(3, 0.0, (0.0, 0.0), 0.0);
            project(&s.truth_views[5], &s.truth_points[3]) + Vector2::new(0.1, -0.08)
        };
        let cfg = BundleConfig {
            max_iterations: 60,
            ..BundleConfig::default()
        };
        let mut s = scene(3, 0.0, (0.01, 0.05), 0.05);
        s.problem.set_observation(5, 3, &x, 1.0).unwrap();
        bundle_adjust(&mut s.problem, &cfg);
        let robust = errors(&s);
        let mut t = scene(3, 0.0, (0.01, 0.05), 0.05);
        t.problem.set_observation(5, 3, &x, 1.0).unwrap();
        let plain = BundleConfig {
            robust_scale: f64::INFINITY,
            ..cfg
        };
        bundle_adjust(&mut t.problem, &plain);
        let squared = errors(&t);
        assert!(robust.0 < 0.2 * squared.0, "{robust:?} vs {squared:?}");
        assert!(robust.0 < 0.01, "{robust:?}");
    }

    #[test]
    fn fixed_points_and_gauge_free_problems() {
        // No fixed view: LM damping handles the 7-DOF gauge freedom; cost still decreases.
        let mut s = scene(4, 1.0, (0.01, 0.05), 0.05);
        for k in 0..2 {
            let v = s.problem.view(k).unwrap();
            s.problem.set_view(k, &v, false).unwrap();
        }
        s.problem.set_point_fixed(0, true).unwrap();
        let p0 = s.problem.point(0).unwrap();
        let cfg = BundleConfig {
            max_iterations: 20,
            ..BundleConfig::default()
        };
        let r = bundle_adjust(&mut s.problem, &cfg);
        assert!(r.final_cost < r.initial_cost && r.final_cost.is_finite());
        assert_eq!(s.problem.point(0).unwrap(), p0);
        assert_eq!(s.problem.is_point_fixed(0), Some(true));
    }

    #[test]
    fn bounded_iterations_and_empty_problems() {
        let mut empty = BundleProblem::new();
        let r = bundle_adjust(&mut empty, &BundleConfig::default());
        assert_eq!((r.iterations, r.observations, r.final_cost), (0, 0, 0.0));
        let mut s = scene(5, 1.0, (0.05, 0.2), 0.2);
        let cfg = BundleConfig {
            max_iterations: 3,
            ..BundleConfig::default()
        };
        let r = bundle_adjust(&mut s.problem, &cfg);
        assert!(r.iterations <= 3 && r.accepted_steps <= r.iterations);
        let zero = BundleConfig {
            max_iterations: 0,
            ..cfg
        };
        let before = s.problem.clone();
        let r = bundle_adjust(&mut s.problem, &zero);
        assert_eq!(r.iterations, 0);
        assert_eq!(s.problem, before);
        // Garbage configuration values fall back to safe ones.
        let bad = BundleConfig {
            robust_scale: f64::NAN,
            initial_lambda: -1.0,
            min_depth_m: f64::NAN,
            function_tolerance: f64::INFINITY,
            max_iterations: 5,
        };
        let r = bundle_adjust(&mut s.problem, &bad);
        assert!(r.final_cost <= r.initial_cost);
    }

    #[test]
    fn points_behind_a_camera_are_left_out() {
        let mut s = scene(6, 0.0, (0.0, 0.0), 0.0);
        // Move a point behind view 4's camera: its observations in the views that now see
        // it behind them are dropped, everything else still optimises.
        let c4 = s.truth_views[4].inverse().translation.vector;
        s.problem.set_point(7, &Point3::from(c4 * 1.5)).unwrap();
        let r = bundle_adjust(&mut s.problem, &BundleConfig::default());
        assert!(r.observations < 140 && r.observations > 120, "{r:?}");
        assert!(r.final_cost <= r.initial_cost && r.final_cost.is_finite());
    }

    #[test]
    fn edits_are_validated() {
        let mut p = BundleProblem::new();
        let pose = Pose::identity();
        assert_eq!(
            p.set_view(MAX_BA_VIEWS, &pose, false),
            Err(BundleError::ViewIndexOutOfRange)
        );
        let mut bad = pose;
        bad.rotation =
            UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(f64::NAN, 0.0, 0.0, 0.0));
        assert_eq!(p.set_view(0, &bad, false), Err(BundleError::NonFinite));
        assert_eq!(
            p.set_point(MAX_BA_POINTS, &Point3::origin()),
            Err(BundleError::PointIndexOutOfRange)
        );
        assert_eq!(
            p.set_point(0, &Point3::new(f64::INFINITY, 0.0, 0.0)),
            Err(BundleError::NonFinite)
        );
        let x = Vector2::zeros();
        assert_eq!(
            p.set_observation(0, 0, &x, 1.0),
            Err(BundleError::ViewNotSet)
        );
        p.set_view(0, &pose, true).unwrap();
        assert_eq!(
            p.set_observation(0, 0, &x, 1.0),
            Err(BundleError::PointNotSet)
        );
        p.set_point(0, &Point3::new(0.0, 0.0, 2.0)).unwrap();
        assert_eq!(
            p.set_observation(0, 0, &x, -1.0),
            Err(BundleError::InvalidWeight)
        );
        assert_eq!(
            p.set_observation(0, 0, &x, 1e7),
            Err(BundleError::InvalidWeight)
        );
        assert_eq!(
            p.set_observation(0, 0, &x, f64::NAN),
            Err(BundleError::NonFinite)
        );
        assert_eq!(
            p.set_observation(0, 99, &x, 1.0),
            Err(BundleError::PointIndexOutOfRange)
        );
        p.set_observation(0, 0, &x, 1.0).unwrap();
        assert_eq!(p.observation_count(), 1);
        assert_eq!(p.is_view_fixed(0), Some(true));
        p.remove_point(0);
        assert_eq!(p.observation_count(), 0);
        assert_eq!(p.point(0), None);
        p.remove_view(0);
        assert_eq!(p.view(0), None);
        assert_eq!(p.set_point_fixed(3, true), Err(BundleError::PointNotSet));
        p.remove_view(1000);
        p.remove_point(1000);
        p.remove_observation(1000, 1000);
        let _ = exp_so3(&Vector3::zeros());
    }
}
