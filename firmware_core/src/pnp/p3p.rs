//! P3P (Grunert): the poses that map three world points onto their rays exactly, the
//! RANSAC hypothesis generator.

use nalgebra::{Matrix3, Vector2, Vector3};

use super::roots::{poly_mul, quartic_roots, Poly};
use super::CentredPose;
use crate::geometry::rotation_from_matrix;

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
pub(super) fn p3p(
    world: &[Vector3<f64>; 3],
    image: &[Vector2<f64>; 3],
    out: &mut [CentredPose; 4],
) -> usize {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose;
    use crate::pnp::tests::{centroid, look_at_pose, normalised, pose_errors, random_points};
    use nalgebra::Translation3;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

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

    /// Extreme finite triangles and rays: P3P returns at most 4 poses, all finite.
    #[test]
    fn extreme_inputs_give_finite_poses_or_none() {
        let triangle = [
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 1.0, 0.0),
            Vector3::new(0.0, 0.0, 1.0),
        ];
        let scaled = |s: f64| triangle.map(|p| p * s);
        let worlds = [
            triangle,
            scaled(1e150),
            scaled(1e-150),
            [Vector3::zeros(); 3],
            [
                Vector3::new(1e150, 0.0, 0.0),
                Vector3::new(0.0, 1e-150, 0.0),
                Vector3::new(0.0, 0.0, 1.0),
            ],
        ];
        let rays = [
            [
                Vector2::new(0.1, 0.0),
                Vector2::new(0.0, 0.1),
                Vector2::new(-0.1, -0.1),
            ],
            [
                Vector2::new(1e150, 0.0),
                Vector2::new(0.0, 1e150),
                Vector2::new(1.0, 1.0),
            ],
            [
                Vector2::new(1e-150, 0.0),
                Vector2::new(0.0, 1e-150),
                Vector2::zeros(),
            ],
            [Vector2::zeros(); 3],
            [
                Vector2::new(1e150, -1e-150),
                Vector2::new(-1e-150, 1e150),
                Vector2::new(0.3, 0.2),
            ],
        ];
        for world in &worlds {
            for image in &rays {
                let mut poses = [CentredPose::identity(); 4];
                let n = p3p(world, image, &mut poses);
                assert!(n <= 4);
                assert!(poses[..n].iter().all(|p| p.is_finite()));
            }
        }
    }
}
