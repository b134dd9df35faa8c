//! One Levenberg-Marquardt step of [`super::bundle_adjust`]: the robust cost, the
//! linearisation, the Schur complement on the points and the dense Cholesky solve of the
//! reduced camera system.

use nalgebra::{
    Matrix3, Matrix6, Matrix6x3, Point3, Rotation3, SMatrix, SVector, Vector2, Vector3, Vector6,
};

use super::{
    BundleConfig, BundleProblem, Observation, MAX_BA_POINTS, MAX_BA_VIEWS, MAX_CAMERA_PARAMS,
};
use crate::geometry::Pose;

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
pub(super) fn evaluate_cost(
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
pub(super) struct Linearization {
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
    pub(super) fn new() -> Self {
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
pub(super) struct Layout {
    /// View slot of each free view, in order.
    pub(super) free_views: heapless::Vec<usize, MAX_BA_VIEWS>,
    /// Free index of each view slot.
    pub(super) free_index: [Option<usize>; MAX_BA_VIEWS],
    /// Points that move.
    pub(super) free_points: [bool; MAX_BA_POINTS],
}

pub(super) fn linearize(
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
pub(super) struct Solver {
    /// Reduced camera system; only the upper triangle of the leading `6 nf` block is used,
    /// and it is overwritten with the Cholesky factor `U` (`S = U^T U`).
    pub(super) s: SMatrix<f64, MAX_CAMERA_PARAMS, MAX_CAMERA_PARAMS>,
    pub(super) rhs: SVector<f64, MAX_CAMERA_PARAMS>,
    pub(super) v_inv: [Matrix3<f64>; MAX_BA_POINTS],
}

/// One damped Gauss-Newton step: camera twists (free-view order) and point updates, or
/// `None` when a system is not positive definite at this damping.
pub(super) fn solve_step(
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
