//! Real roots of low-degree polynomials (closed forms polished by a fixed number of Newton
//! steps), for P3P.

/// Coefficients of a polynomial, lowest degree first.
pub(super) type Poly<const N: usize> = [f64; N];

/// Product of a quadratic and a quadratic, or of lower degrees padded with zeros.
pub(super) fn poly_mul(a: &Poly<3>, b: &Poly<3>) -> Poly<5> {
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
pub(super) fn quartic_roots(c: &Poly<5>, out: &mut [f64; 4]) -> usize {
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

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec;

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

    /// Extreme finite coefficients: the closed forms and their fixed Newton steps return
    /// only finite roots, at most as many as the degree.
    #[test]
    fn extreme_coefficients_give_finite_roots_or_none() {
        let quartics: [Poly<5>; 8] = [
            [0.0; 5],
            [1e150; 5],
            [1e-150; 5],
            [1e150, -1e-150, 1.0, 1e150, 1e-150],
            [-1e-150, 1e150, -1e150, 1e-150, 1.0],
            [1.0, 0.0, 0.0, 0.0, 1e-150],
            [1e150, 0.0, 0.0, 0.0, -1e-150],
            [-1e150, 0.0, -1e150, 0.0, 1e150],
        ];
        for c in &quartics {
            let mut roots = [0.0; 4];
            let n = quartic_roots(c, &mut roots);
            assert!(n <= 4);
            assert!(roots[..n].iter().all(|r| r.is_finite()), "{c:?}: {roots:?}");
            let q = [c[0], c[1], c[2]];
            let mut out = [0.0; 2];
            let n = quadratic_roots(&q, &mut out);
            assert!(
                n <= 2 && out[..n].iter().all(|r| r.is_finite()),
                "{q:?}: {out:?}"
            );
        }
    }
}
