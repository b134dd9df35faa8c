//! Mirror symmetry of a partial reconstruction: the plane that maps each left keypoint onto
//! its right twin, and the completion of missing twins by reflection.
//!
//! A real camera sees one side of a car, or its front, never all four wheels at once. The
//! car is mirror-symmetric, so every pair seen on both sides measures the plane; a keypoint
//! seen on one side only then gives its twin by reflection, and the category's protocol
//! (four wheel centres) applies to the completed set. When the target is known to stand
//! upright (a car on the ground, the map in a gravity-aligned odometry frame), the plane is
//! vertical: its normal is taken horizontal, which halves the unknowns of the fit.

use nalgebra::{Point3, Vector3};

use crate::category::KeypointSet;

/// A symmetry plane `{x : normal . x = offset}`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SymmetryPlane {
    /// Unit normal, pointing from the right keypoints to the left ones.
    pub normal: Vector3<f64>,
    /// Signed distance of the plane from the origin along `normal`, metres.
    pub offset: f64,
    /// Pairs seen on both sides that measured the plane.
    pub pairs_used: u32,
    /// RMS distance between a left keypoint's reflection and its right twin, metres.
    pub residual_rms: f64,
}

impl SymmetryPlane {
    /// The mirror image of a point.
    pub fn reflect(&self, p: &Point3<f64>) -> Point3<f64> {
        let d = self.normal.dot(&p.coords) - self.offset;
        p - self.normal * (2.0 * d)
    }
}

fn finite(p: &Point3<f64>) -> bool {
    p.coords.iter().all(|v| v.is_finite())
}

fn both<'a>(
    set: &'a KeypointSet,
    pairs: &'a [(u8, u8)],
) -> impl Iterator<Item = (Point3<f64>, Point3<f64>)> + 'a {
    pairs.iter().filter_map(|&(l, r)| {
        match (
            set.get(l as usize).copied().flatten(),
            set.get(r as usize).copied().flatten(),
        ) {
            (Some(a), Some(b)) if finite(&a) && finite(&b) => Some((a, b)),
            _ => None,
        }
    })
}

/// Fits the symmetry plane to the pairs of `set` seen on both sides. `up`, when given, is
/// the direction the plane contains (the vertical of an upright object); its normal is then
/// horizontal, and, when some `lengthwise` pair (front, back on one side) is seen, across
/// the object's length: the long rays of the side that is seen fix the normal, and the
/// pairs seen on both sides only place the plane. Needs one pair with `up`, two without.
/// `None` when too few pairs or the chords cancel.
pub fn fit_symmetry_plane(
    set: &KeypointSet,
    pairs: &[(u8, u8)],
    lengthwise: &[(u8, u8)],
    up: Option<&Vector3<f64>>,
) -> Option<SymmetryPlane> {
    // The chords left - right are all parallel to the normal: their sum is its direction,
    // long chords (mirrors, wheels) weigh most, which is where the relative noise is least.
    let mut chord_sum = Vector3::zeros();
    let mut count = 0u32;
    for (l, r) in both(set, pairs) {
        chord_sum += l - r;
        count += 1;
    }
    let min_pairs = if up.is_some() { 1 } else { 2 };
    if count < min_pairs {
        return None;
    }
    if let Some(u) = up {
        let un = u.norm();
        if !(un > 0.0) || !un.is_finite() {
            return None;
        }
        let u = u / un;
        chord_sum -= u * u.dot(&chord_sum);
        let mut length = Vector3::zeros();
        for (front, back) in both(set, lengthwise) {
            length += front - back;
        }
        length -= u * u.dot(&length);
        let across = u.cross(&length);
        if across.norm() > 1e-9 && chord_sum.norm() > 1e-9 {
            // Across the length, pointing the way the chords do (right to left).
            chord_sum =
                across * (across.dot(&chord_sum).signum() * chord_sum.norm() / across.norm());
        }
    }
    let norm = chord_sum.norm();
    if !(norm > 1e-9) || !norm.is_finite() {
        return None;
    }
    let normal = chord_sum / norm;
    let mut offset = 0.0;
    for (l, r) in both(set, pairs) {
        offset += normal.dot(&(l.coords + r.coords)) * 0.5;
    }
    offset /= f64::from(count);
    let mut plane = SymmetryPlane {
        normal,
        offset,
        pairs_used: count,
        residual_rms: 0.0,
    };
    let mut sq = 0.0;
    for (l, r) in both(set, pairs) {
        sq += (plane.reflect(&l) - r).norm_squared();
    }
    plane.residual_rms = libm::sqrt(sq / f64::from(count));
    plane.residual_rms.is_finite().then_some(plane)
}

/// The symmetry plane of an upright object of which one side only is seen: its normal from
/// the vertical `up` and the side's `lengthwise` pairs (front, back: the wheel centres of a
/// car), its place `width_over_length` times the pair's length beside them (for a car: half
/// the track over the wheelbase, taken from a template of the category). `left_side` says
/// which side each lengthwise pair is on. Exact but for that one ratio; `None` when no
/// lengthwise pair is seen.
pub fn one_side_plane(
    set: &KeypointSet,
    lengthwise: &[(u8, u8)],
    left_side: &[bool],
    up: &Vector3<f64>,
    width_over_length: f64,
) -> Option<SymmetryPlane> {
    let un = up.norm();
    if !(un > 0.0) || !un.is_finite() || !width_over_length.is_finite() {
        return None;
    }
    let u = up / un;
    let (mut length, mut normal_offset, mut count) = (Vector3::zeros(), 0.0, 0u32);
    let mut sides = 0.0;
    for (&(front, back), &left) in lengthwise.iter().zip(left_side.iter()) {
        let Some((f, b)) = both(set, &[(front, back)]).next() else {
            continue;
        };
        length += f - b;
        sides += if left { 1.0 } else { -1.0 };
        count += 1;
    }
    if count == 0 || sides == 0.0 {
        // Nothing seen, or both sides seen (then the pairs measure the plane).
        return None;
    }
    length -= u * u.dot(&length);
    let lengthwise_norm = length.norm() / f64::from(count);
    // up x forward points to the object's left.
    let left = u.cross(&length);
    if !(left.norm() > 1e-9) {
        return None;
    }
    let normal = left / left.norm();
    let half_width = width_over_length * lengthwise_norm;
    for (&(front, back), &is_left) in lengthwise.iter().zip(left_side.iter()) {
        let Some((f, b)) = both(set, &[(front, back)]).next() else {
            continue;
        };
        let side_offset = normal.dot(&(f.coords + b.coords)) * 0.5;
        normal_offset += if is_left {
            side_offset - half_width
        } else {
            side_offset + half_width
        };
    }
    Some(SymmetryPlane {
        normal,
        offset: normal_offset / f64::from(count),
        pairs_used: 0,
        residual_rms: 0.0,
    })
}

/// `set` with every missing twin of a seen keypoint filled in by reflection; the second
/// value counts the keypoints filled in.
pub fn complete_by_symmetry(
    set: &KeypointSet,
    pairs: &[(u8, u8)],
    plane: &SymmetryPlane,
) -> (KeypointSet, u32) {
    let mut out = *set;
    let mut filled = 0u32;
    for &(l, r) in pairs {
        let (li, ri) = (l as usize, r as usize);
        let (a, b) = (
            set.get(li).copied().flatten(),
            set.get(ri).copied().flatten(),
        );
        let (missing, seen) = match (a, b) {
            (Some(p), None) => (ri, p),
            (None, Some(p)) => (li, p),
            _ => continue,
        };
        if let Some(slot) = out.get_mut(missing) {
            if finite(&seen) {
                *slot = Some(plane.reflect(&seen));
                filled += 1;
            }
        }
    }
    (out, filled)
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::category::{CAR_LENGTHWISE_PAIRS, CAR_SYMMETRY_PAIRS, EMPTY_KEYPOINT_SET};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    /// A symmetric car in its own frame (x forward, y left, z up), then moved.
    pub(crate) fn car(world_from_car: &Isometry3<f64>) -> KeypointSet {
        let left: [[f64; 3]; 7] = [
            [1.35, 0.77, 0.32],
            [-1.35, 0.77, 0.32],
            [2.2, 0.65, 0.75],
            [-2.2, 0.66, 0.9],
            [0.9, 1.0, 1.0],
            [0.4, 0.6, 1.44],
            [-1.0, 0.6, 1.42],
        ];
        let mut s = EMPTY_KEYPOINT_SET;
        for (k, p) in left.iter().enumerate() {
            let l = Point3::new(p[0], p[1], p[2]);
            let r = Point3::new(p[0], -p[1], p[2]);
            s[2 * k] = Some(world_from_car * l);
            s[2 * k + 1] = Some(world_from_car * r);
        }
        // the table's order: wheels (0-3) are L_F, R_F, L_B, R_B
        s
    }

    fn pose(yaw: f64, t: [f64; 3]) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        )
    }

    #[test]
    fn completes_the_hidden_side_exactly() {
        for (k, yaw) in [0.0, 0.7, -2.0, 3.1].iter().enumerate() {
            let world_from_car = pose(*yaw, [3.0 * k as f64, -2.0, 0.1]);
            let full = car(&world_from_car);
            let mut partial = full;
            // The left side and the front pairs: right wheels and right rear hidden.
            for i in [1usize, 3, 7, 13] {
                partial[i] = None;
            }
            let up = Vector3::z();
            let plane = fit_symmetry_plane(
                &partial,
                &CAR_SYMMETRY_PAIRS,
                &CAR_LENGTHWISE_PAIRS,
                Some(&up),
            )
            .unwrap();
            assert_eq!(plane.pairs_used, 3);
            assert!(plane.residual_rms < 1e-12, "{plane:?}");
            let (done, filled) = complete_by_symmetry(&partial, &CAR_SYMMETRY_PAIRS, &plane);
            assert_eq!(filled, 4);
            for (p, q) in done.iter().zip(full.iter()) {
                match (p, q) {
                    (Some(p), Some(q)) => assert!((p - q).norm() < 1e-9),
                    (None, None) => {}
                    _ => panic!("completion differs in what is present"),
                }
            }
            // Without the vertical, two pairs are needed and enough.
            let free =
                fit_symmetry_plane(&partial, &CAR_SYMMETRY_PAIRS, &CAR_LENGTHWISE_PAIRS, None)
                    .unwrap();
            assert!((free.normal - plane.normal).norm() < 1e-12);
        }
    }

    #[test]
    fn one_side_and_the_width_ratio_complete_the_other() {
        for yaw in [0.2, -1.9] {
            let world_from_car = pose(yaw, [1.0, 4.0, 0.0]);
            let full = car(&world_from_car);
            let mut left_only = EMPTY_KEYPOINT_SET;
            for i in [0usize, 2, 4, 6, 8, 10, 12] {
                left_only[i] = full[i];
            }
            // Half track 0.77 over wheelbase 2.7.
            let plane = one_side_plane(
                &left_only,
                &CAR_LENGTHWISE_PAIRS,
                &[true, false],
                &Vector3::z(),
                0.77 / 2.7,
            )
            .unwrap();
            let (done, filled) = complete_by_symmetry(&left_only, &CAR_SYMMETRY_PAIRS, &plane);
            assert_eq!(filled, 7);
            for (p, q) in done.iter().zip(full.iter()).take(14) {
                assert!((p.unwrap() - q.unwrap()).norm() < 1e-9);
            }
            // The right side works the same way round.
            let mut right_only = EMPTY_KEYPOINT_SET;
            for i in [1usize, 3, 5, 7, 9, 11, 13] {
                right_only[i] = full[i];
            }
            let plane = one_side_plane(
                &right_only,
                &CAR_LENGTHWISE_PAIRS,
                &[true, false],
                &Vector3::z(),
                0.77 / 2.7,
            )
            .unwrap();
            let (done, _) = complete_by_symmetry(&right_only, &CAR_SYMMETRY_PAIRS, &plane);
            assert!((done[0].unwrap() - full[0].unwrap()).norm() < 1e-9);
            // Both sides seen: the pairs say where the plane is, not the ratio.
            assert!(one_side_plane(
                &full,
                &CAR_LENGTHWISE_PAIRS,
                &[true, false],
                &Vector3::z(),
                0.3
            )
            .is_none());
        }
    }

    #[test]
    fn one_pair_needs_the_vertical_and_none_gives_nothing() {
        let full = car(&pose(0.3, [0.0, 0.0, 0.0]));
        let mut one = EMPTY_KEYPOINT_SET;
        one[10] = full[10];
        one[11] = full[11];
        one[0] = full[0];
        assert!(fit_symmetry_plane(&one, &CAR_SYMMETRY_PAIRS, &[], None).is_none());
        assert!(fit_symmetry_plane(&one, &CAR_SYMMETRY_PAIRS, &[], Some(&Vector3::z())).is_some());
        one[11] = None;
        assert!(fit_symmetry_plane(&one, &CAR_SYMMETRY_PAIRS, &[], Some(&Vector3::z())).is_none());
        one[11] = Some(Point3::new(f64::NAN, 0.0, 0.0));
        assert!(fit_symmetry_plane(&one, &CAR_SYMMETRY_PAIRS, &[], Some(&Vector3::z())).is_none());
    }

    #[test]
    fn the_vertical_removes_the_noise_out_of_the_ground_plane() {
        let world_from_car = pose(1.0, [2.0, 1.0, 0.0]);
        let full = car(&world_from_car);
        let mut tilted = full;
        // A noisy right front roof corner, 5 cm too high.
        tilted[11] = tilted[11].map(|p| p + Vector3::new(0.0, 0.0, 0.05));
        let with_up =
            fit_symmetry_plane(&tilted, &CAR_SYMMETRY_PAIRS, &[], Some(&Vector3::z())).unwrap();
        assert!(with_up.normal.z.abs() < 1e-15);
        let true_normal = world_from_car.rotation * Vector3::y();
        assert!((with_up.normal - true_normal).norm() < 1e-9);
    }
}
