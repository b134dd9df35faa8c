//! SQPnP (Terzakis & Lourakis, ECCV 2020): the globally optimal pose of the weighted
//! object-space error, by Newton's method on the rotation group from the eigenvectors of
//! Omega with the smallest eigenvalues.

use nalgebra::{Cholesky, Matrix3, SMatrix, SVector, SymmetricEigen, Vector3, SVD};

use super::{CentredPose, PnpError, Problem};
use crate::geometry::{exp_so3, rotation_from_matrix};

/// SQP iteration cap per starting point (the paper needs fewer than 10 in practice).
const SQP_MAX_ITERATIONS: u32 = 15;

/// SQP stops when the squared norm of a step (radians) falls below this: with quadratic
/// convergence the rotation is then within about 1e-16 of the minimum (LM refines it in any
/// case).
const SQP_STEP_TOLERANCE_SQ: f64 = 1e-16;

/// Times an SQP step is halved before the iteration stops (the cost no longer decreases).
const SQP_HALVINGS: u32 = 8;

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

pub(super) type Matrix9 = SMatrix<f64, 9, 9>;
pub(super) type Vector9 = SVector<f64, 9>;
type Matrix39 = SMatrix<f64, 3, 9>;
pub(super) type Matrix93 = SMatrix<f64, 9, 3>;

/// Row-major 3x3 matrix of a 9-vector.
fn mat_of(r: &Vector9) -> Matrix3<f64> {
    Matrix3::from_row_slice(r.as_slice())
}

/// 9-vector (row-major) of a 3x3 matrix.
fn vec_of(m: &Matrix3<f64>) -> Vector9 {
    Vector9::from_column_slice(m.transpose().as_slice())
}

/// Sweeps allowed to the SVD in [`nearest_rotation`] (3x3; it converges in a handful).
const SVD_MAX_ITERATIONS: usize = 200;

/// Sweeps allowed to the symmetric eigen-decomposition of the 9x9 Omega in
/// [`sqpnp_decomposed`]; no convergence within them is [`PnpError::Degenerate`].
const EIGEN_MAX_ITERATIONS: usize = 500;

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
    let svd = SVD::try_new_unordered(*m, true, true, f64::EPSILON, SVD_MAX_ITERATIONS)?;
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
pub(super) struct Quadratic {
    pub(super) omega: Matrix9,
    p: Matrix39,
}

impl Quadratic {
    /// Builds Omega and P over the correspondences in `mask`, world points scaled by
    /// `1 / problem.size` for conditioning.
    pub(super) fn new(problem: &Problem, mask: u32) -> Option<Self> {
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
pub(super) fn isolated_smallest_eigenvector(omega: &Matrix9) -> Option<Vector9> {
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
pub(super) fn sqpnp(problem: &Problem, mask: u32) -> Result<CentredPose, PnpError> {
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
pub(super) fn sqpnp_decomposed(
    problem: &Problem,
    mask: u32,
    quad: &Quadratic,
) -> Result<CentredPose, PnpError> {
    let eig = SymmetricEigen::try_new(quad.omega, 1e-15, EIGEN_MAX_ITERATIONS)
        .ok_or(PnpError::Degenerate)?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pnp::tests::{car_metres, noisy_case, ones};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    extern crate std;
    use std::vec::Vec;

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

    fn is_rotation(r: &Matrix3<f64>) -> bool {
        r.iter().all(|v| v.is_finite())
            && (r * r.transpose() - Matrix3::identity()).norm() < 1e-9
            && r.determinant() > 0.0
    }

    /// Extreme finite inputs to the iterative parts of SQPnP: the polar Newton iteration and
    /// the SVD of `nearest_rotation`, inverse iteration, SQP and the full eigen-decomposition
    /// (each capped) return, with a finite result or none.
    #[test]
    fn iterative_steps_return_on_extreme_inputs() {
        let m3 = [
            Matrix3::zeros(),
            Matrix3::identity() * 1e150,
            Matrix3::identity() * 1e-150,
            -Matrix3::identity() * 1e-150,
            Matrix3::from_element(1e150),
            Matrix3::new(1e150, 1e-150, 0.0, -1e-150, 1e150, 1.0, 0.0, 1.0, -1e150),
            Matrix3::new(1e-150, 1e150, 1.0, 1.0, 1e-150, 1e150, 1e150, 1.0, 1e-150),
        ];
        for m in &m3 {
            if let Some(r) = nearest_rotation(m) {
                assert!(is_rotation(&r), "{m}: {r}");
            }
        }
        let diag = |d: [f64; 9]| Matrix9::from_diagonal(&Vector9::from_column_slice(&d));
        let omegas = [
            Matrix9::zeros(),
            Matrix9::identity() * 1e150,
            Matrix9::identity() * 1e-150,
            diag([1e150, 1e-150, 1.0, 1e150, 1e-150, 1.0, 1e150, 1e-150, 1.0]),
            diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]) * 1e150,
            diag([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]) * 1e-150,
            Matrix9::from_element(1e150),
            Matrix9::from_fn(|i, j| if (i + j) % 2 == 0 { 1e150 } else { -1e-150 }),
        ];
        let mut rng = ChaCha8Rng::seed_from_u64(97);
        let car = car_metres();
        let case = noisy_case(&mut rng, &car, 4.0..8.0, 0.0, 0);
        let problem = Problem::new(&car, &case.image, &ones(car.len())).unwrap();
        let starts = [
            Matrix3::identity(),
            exp_so3(&Vector3::new(0.3, -2.0, 1.1))
                .to_rotation_matrix()
                .into_inner(),
        ];
        for omega in &omegas {
            if let Some(e) = isolated_smallest_eigenvector(omega) {
                assert!(e.iter().all(|v| v.is_finite()) && (e.norm() - 1.0).abs() < 1e-9);
            }
            let quad = Quadratic {
                omega: *omega,
                p: Matrix39::zeros(),
            };
            for start in &starts {
                if let Some(r) = quad.sqp(start) {
                    assert!(is_rotation(&r), "{r}");
                }
            }
            if let Ok(pose) = sqpnp_decomposed(&problem, problem.active, &quad) {
                assert!(pose.is_finite());
            }
        }
    }
}
