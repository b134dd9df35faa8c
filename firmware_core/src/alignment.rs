//! Alignment of a keypoint set to the category's canonical frame (paper section III-D).
//!
//! Three methods, tried in this order by [`align`]:
//! - the category's protocol ([`canonical_alignment`]): exact, needs every keypoint the
//!   protocol names (for cars: the four wheel centres);
//! - the protocol on the set completed by the category's mirror symmetry
//!   ([`crate::symmetry`]): what one side and the front or back of a car show is enough,
//!   and it is as exact as the symmetry plane is;
//! - a fallback for what nothing else aligns ([`template_alignment`], or
//!   [`upright_template_alignment`] when the target stands upright): the least-squares
//!   similarity that maps the keypoints present onto a canonical template (the source model
//!   aligned by the protocol), each keypoint weighted by how little it varies between
//!   instances. Across instances this is approximate: it is used only until enough of the
//!   car is reconstructed.
//!
//! Each alignment reports its method and an uncertainty, so the servo can tell an exact
//! frame from a guess.

use core::fmt;
use nalgebra::{Matrix3, Point3, Similarity3, Translation3, UnitQuaternion, Vector3};

use crate::category::{AxisRule, CanonicalProtocol, CategoryModel, KeypointSet, ScaleRule};
use crate::geometry::rotation_from_matrix;
use crate::symmetry::{complete_by_symmetry, fit_symmetry_plane, one_side_plane, SymmetryPlane};

/// Iteration cap of the 3x3 SVD: it converges in a handful on any finite input, and must
/// not spin on extreme ones.
const SVD_MAX_ITERATIONS: usize = 200;

/// Which method produced an alignment.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum AlignmentMethod {
    /// The category's canonical protocol.
    Protocol = 1,
    /// Similarity fit to the canonical template on the shared keypoints.
    Template = 2,
    /// The protocol on the set completed by the category's mirror symmetry.
    Symmetry = 3,
    /// The protocol on the set completed from one side: the symmetry plane placed by the
    /// template's width-to-length ratio (the only thing taken from another instance).
    OneSide = 4,
}

impl AlignmentMethod {
    /// The method of a logged code (`method as u32`); `None` for 0 (not aligned) and any
    /// code no method has.
    pub const fn from_code(code: u32) -> Option<Self> {
        Some(match code {
            1 => Self::Protocol,
            2 => Self::Template,
            3 => Self::Symmetry,
            4 => Self::OneSide,
            _ => return None,
        })
    }
}

/// A set's transform into the canonical frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Alignment {
    /// Maps object coordinates into the normalised canonical frame.
    pub canonical_from_object: Similarity3<f64>,
    /// How it was obtained.
    pub method: AlignmentMethod,
    /// Keypoints that took part.
    pub keypoints_used: u32,
    /// How far the alignment can be off, canonical units (1 = the mean wheel distance
    /// from the centre): the symmetry plane's residual for the protocol (0 where no plane
    /// fits, as on a lone protocol set) and for a completed set, the fit's weighted RMS
    /// residual plus the category's shape spread for a template fit.
    pub uncertainty: f64,
}

/// Why a set could not be aligned.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AlignmentError {
    /// A keypoint the protocol needs is missing.
    MissingKeypoint {
        /// Its index.
        index: u8,
    },
    /// Fewer than three keypoints shared with the template.
    TooFewCommonKeypoints {
        /// How many were shared.
        found: u32,
    },
    /// Axes or points are (nearly) collinear or coincident.
    Degenerate,
    /// A coordinate is NaN or infinite.
    NonFinite,
}

impl fmt::Display for AlignmentError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::MissingKeypoint { index } => {
                write!(f, "keypoint {index} needed by the protocol is missing")
            }
            Self::TooFewCommonKeypoints { found } => {
                write!(
                    f,
                    "{found} keypoints shared with the template, at least 3 needed"
                )
            }
            Self::Degenerate => f.write_str("keypoints are degenerate (collinear or coincident)"),
            Self::NonFinite => f.write_str("a keypoint is not finite"),
        }
    }
}

impl core::error::Error for AlignmentError {}

fn keypoint(set: &KeypointSet, index: u8) -> Result<Vector3<f64>, AlignmentError> {
    let p = set
        .get(index as usize)
        .copied()
        .flatten()
        .ok_or(AlignmentError::MissingKeypoint { index })?;
    if p.coords.iter().all(|v| v.is_finite()) {
        Ok(p.coords)
    } else {
        Err(AlignmentError::NonFinite)
    }
}

fn centroid(set: &KeypointSet, ids: &[u8]) -> Result<Vector3<f64>, AlignmentError> {
    let mut sum = Vector3::zeros();
    for &i in ids {
        sum += keypoint(set, i)?;
    }
    if ids.is_empty() {
        return Err(AlignmentError::Degenerate);
    }
    Ok(sum / ids.len() as f64)
}

fn direction(set: &KeypointSet, rule: &AxisRule) -> Result<Vector3<f64>, AlignmentError> {
    let mut sum = Vector3::zeros();
    for &(from, to) in rule.rays {
        sum += keypoint(set, to)? - keypoint(set, from)?;
    }
    Ok(sum)
}

/// Aligns a complete keypoint set with the category's protocol.
pub fn canonical_alignment(
    set: &KeypointSet,
    protocol: &CanonicalProtocol,
) -> Result<Alignment, AlignmentError> {
    let origin = centroid(set, protocol.origin)?;
    let x_raw = direction(set, &protocol.x_axis)?;
    let x_norm = x_raw.norm();
    if !(x_norm > 1e-12) {
        return Err(AlignmentError::Degenerate);
    }
    let x = x_raw / x_norm;
    let y_raw = direction(set, &protocol.y_axis)?;
    let y_orth = y_raw - x * x.dot(&y_raw);
    let y_norm = y_orth.norm();
    if !(y_norm > 1e-9 * y_raw.norm().max(1e-300)) || !(y_norm > 1e-12) {
        return Err(AlignmentError::Degenerate);
    }
    let y = y_orth / y_norm;
    let z = x.cross(&y);
    // Rows are the canonical axes in object coordinates: canonical = R (p - origin).
    let r = Matrix3::from_rows(&[x.transpose(), y.transpose(), z.transpose()]);
    let rotation = rotation_from_matrix(&r);
    let measure = match protocol.scale {
        ScaleRule::MeanDistanceFromOrigin(ids) => {
            if ids.is_empty() {
                return Err(AlignmentError::Degenerate);
            }
            let mut sum = 0.0;
            for &i in ids {
                sum += (keypoint(set, i)? - origin).norm();
            }
            sum / ids.len() as f64
        }
        ScaleRule::Distance(a, b) => (keypoint(set, b)? - keypoint(set, a)?).norm(),
    };
    if !(measure > 1e-12) || !measure.is_finite() {
        return Err(AlignmentError::Degenerate);
    }
    let scale = 1.0 / measure;
    let translation = -(rotation * origin) * scale;
    Ok(Alignment {
        canonical_from_object: Similarity3::from_parts(
            Translation3::from(translation),
            rotation,
            scale,
        ),
        method: AlignmentMethod::Protocol,
        keypoints_used: protocol.origin.len() as u32,
        uncertainty: 0.0,
    })
}

/// Least-squares similarity mapping the keypoints of `set` onto those of `template` (both
/// `KeypointSet`s, the template in canonical coordinates), weighted by `weights` (per keypoint,
/// 0 excludes). Needs three or more shared, non-collinear keypoints.
pub fn template_alignment(
    set: &KeypointSet,
    template: &KeypointSet,
    weights: &[f64],
) -> Result<Alignment, AlignmentError> {
    let pairs = || shared_pairs(set, template, weights, UnitQuaternion::identity());
    let (count, total_weight, mean_src, mean_dst) = weighted_means(pairs(), 3)?;
    let mut variance_src = 0.0;
    let mut covariance = Matrix3::zeros();
    for (a, b, w) in pairs() {
        let da = a - mean_src;
        let db = b - mean_dst;
        variance_src += w * da.norm_squared();
        covariance += (db * da.transpose()) * w;
    }
    variance_src /= total_weight;
    covariance /= total_weight;
    if !(variance_src > 1e-18) {
        return Err(AlignmentError::Degenerate);
    }
    let Some(svd) = covariance.try_svd(true, true, f64::EPSILON, SVD_MAX_ITERATIONS) else {
        return Err(AlignmentError::Degenerate);
    };
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(AlignmentError::Degenerate);
    };
    let d = svd.singular_values;
    // Two vanishing singular values mean the points are collinear: rotation undetermined.
    if !(d.y > 1e-9 * d.x.max(1e-300)) {
        return Err(AlignmentError::Degenerate);
    }
    let reflect = if (u.determinant() * v_t.determinant()) < 0.0 {
        -1.0
    } else {
        1.0
    };
    let s = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, reflect));
    let r = u * s * v_t;
    let scale = (d.x + d.y + reflect * d.z) / variance_src;
    if !(scale > 0.0) || !scale.is_finite() {
        return Err(AlignmentError::Degenerate);
    }
    let rotation = rotation_from_matrix(&r);
    let translation = mean_dst - (rotation * mean_src) * scale;
    Ok(template_fit(
        Similarity3::from_parts(Translation3::from(translation), rotation, scale),
        count,
        set,
        template,
        weights,
    ))
}

/// A template fit's alignment: the similarity, how many keypoints it rests on, its residual.
fn template_fit(
    canonical_from_object: Similarity3<f64>,
    count: u32,
    set: &KeypointSet,
    template: &KeypointSet,
    weights: &[f64],
) -> Alignment {
    Alignment {
        canonical_from_object,
        method: AlignmentMethod::Template,
        keypoints_used: count,
        uncertainty: fit_residual(&canonical_from_object, set, template, weights),
    }
}

/// The keypoints `set` and `template` share, with positive finite weights: the set's point
/// turned by `turn`, the template's point, the weight (missing weights count as 1).
fn shared_pairs<'a>(
    set: &'a KeypointSet,
    template: &'a KeypointSet,
    weights: &'a [f64],
    turn: UnitQuaternion<f64>,
) -> impl Iterator<Item = (Vector3<f64>, Vector3<f64>, f64)> + 'a {
    set.iter()
        .zip(template.iter())
        .zip(weights.iter().chain(core::iter::repeat(&1.0)))
        .filter_map(move |((a, b), w)| match (a, b) {
            (Some(a), Some(b)) if *w > 0.0 && w.is_finite() => {
                Some((turn * a.coords, b.coords, *w))
            }
            _ => None,
        })
}

/// Count, total weight and the weighted means of both sides of `pairs`; an error on a
/// non-finite coordinate or fewer than `min` pairs.
fn weighted_means(
    pairs: impl Iterator<Item = (Vector3<f64>, Vector3<f64>, f64)>,
    min: u32,
) -> Result<(u32, f64, Vector3<f64>, Vector3<f64>), AlignmentError> {
    let (mut count, mut total) = (0u32, 0.0);
    let (mut mean_src, mut mean_dst) = (Vector3::zeros(), Vector3::zeros());
    for (a, b, w) in pairs {
        if !a.iter().chain(b.iter()).all(|v| v.is_finite()) {
            return Err(AlignmentError::NonFinite);
        }
        count += 1;
        total += w;
        mean_src += a * w;
        mean_dst += b * w;
    }
    if count < min {
        return Err(AlignmentError::TooFewCommonKeypoints { found: count });
    }
    Ok((count, total, mean_src / total, mean_dst / total))
}

/// Weighted RMS distance, canonical units, between the set mapped by `canonical_from_object`
/// and the template.
fn fit_residual(
    canonical_from_object: &Similarity3<f64>,
    set: &KeypointSet,
    template: &KeypointSet,
    weights: &[f64],
) -> f64 {
    let (mut sq, mut total) = (0.0, 0.0);
    for ((a, b), w) in set
        .iter()
        .zip(template.iter())
        .zip(weights.iter().chain(core::iter::repeat(&1.0)))
    {
        if let (Some(a), Some(b), true) = (a, b, *w > 0.0 && w.is_finite()) {
            sq += w * (canonical_from_object.transform_point(a) - b).norm_squared();
            total += w;
        }
    }
    if total > 0.0 {
        libm::sqrt(sq / total)
    } else {
        f64::INFINITY
    }
}

/// The rotation that takes the object's `up` onto the canonical frame's up, which is -z
/// (the car protocol's z points down).
fn upright_rotation(up: &Vector3<f64>) -> Option<UnitQuaternion<f64>> {
    let n = up.norm();
    if !(n > 0.0) || !n.is_finite() {
        return None;
    }
    let u = up / n;
    // Half a turn about x takes +z to -z; compose with the turn that takes `up` to +z.
    let flip = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), core::f64::consts::PI);
    let to_z = UnitQuaternion::rotation_between(&u, &Vector3::z()).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), core::f64::consts::PI)
    });
    Some(flip * to_z)
}

/// [`template_alignment`] for an object known to stand upright, `up` its vertical in object
/// coordinates: the similarity keeps the vertical, so only a heading, a translation and a
/// scale are fitted (4 unknowns, not 7). Two shared keypoints apart horizontally suffice,
/// and noise cannot tilt the frame.
pub fn upright_template_alignment(
    set: &KeypointSet,
    template: &KeypointSet,
    weights: &[f64],
    up: &Vector3<f64>,
) -> Result<Alignment, AlignmentError> {
    let level = upright_rotation(up).ok_or(AlignmentError::Degenerate)?;
    let pairs = || shared_pairs(set, template, weights, level);
    let (count, total, mean_src, mean_dst) = weighted_means(pairs(), 2)?;
    // Heading: 2-D Procrustes in the ground plane.
    let (mut dot, mut cross, mut horizontal) = (0.0, 0.0, 0.0);
    for (a, b, w) in pairs() {
        let (da, db) = (a - mean_src, b - mean_dst);
        dot += w * (da.x * db.x + da.y * db.y);
        cross += w * (da.x * db.y - da.y * db.x);
        horizontal += w * (da.x * da.x + da.y * da.y);
    }
    if !(horizontal > 1e-18 * total) {
        return Err(AlignmentError::Degenerate);
    }
    let heading = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), libm::atan2(cross, dot));
    // Scale: least squares over all three axes with the heading fixed.
    let (mut num, mut den) = (0.0, 0.0);
    for (a, b, w) in pairs() {
        let (da, db) = (heading * (a - mean_src), b - mean_dst);
        num += w * da.dot(&db);
        den += w * da.norm_squared();
    }
    let scale = num / den;
    if !(scale > 0.0) || !scale.is_finite() {
        return Err(AlignmentError::Degenerate);
    }
    let rotation = heading * level;
    let translation = mean_dst - (heading * mean_src) * scale;
    Ok(template_fit(
        Similarity3::from_parts(Translation3::from(translation), rotation, scale),
        count,
        set,
        template,
        weights,
    ))
}

/// The best alignment of a (partial) set: the protocol when it applies, else the protocol
/// on the set completed by the category's symmetry, else the template fit weighted by the
/// category's shape spread. `up` is the object's vertical in its own coordinates when it is
/// known to stand upright (the map of a car in a gravity-aligned odometry frame): it makes
/// the symmetry plane vertical and the template fit level.
pub fn align(
    set: &KeypointSet,
    category: &CategoryModel,
    template: &KeypointSet,
    up: Option<&Vector3<f64>>,
) -> Result<Alignment, AlignmentError> {
    let protocol = &category.canonical;
    let plane = fit_symmetry_plane(set, category.symmetry_pairs, category.lengthwise_pairs, up);
    if protocol.is_satisfied_by(set) {
        match canonical_alignment(set, protocol) {
            // Exact on these points; a map with one point misplaced is no longer
            // mirror-symmetric, and the plane's residual says by how much.
            Ok(mut a) => {
                if let Some(plane) = &plane {
                    a.uncertainty = asymmetry(plane, &a);
                }
                return Ok(a);
            }
            Err(AlignmentError::Degenerate) => {}
            Err(e) => return Err(e),
        }
    }
    let completed = match &plane {
        Some(plane) => complete_by_symmetry(set, category.symmetry_pairs, plane).0,
        None => *set,
    };
    if let Some(plane) = plane {
        if protocol.is_satisfied_by(&completed) {
            if let Ok(mut a) = canonical_alignment(&completed, protocol) {
                a.method = AlignmentMethod::Symmetry;
                a.uncertainty = asymmetry(&plane, &a);
                return Ok(a);
            }
        }
    }
    // One side only, upright: the plane from its wheels and the template's proportions.
    if let (None, Some(up)) = (&plane, up) {
        if let Some(ratio) = width_over_length(template, category) {
            if let Some(side) = one_side_plane(
                set,
                category.lengthwise_pairs,
                category.lengthwise_left,
                up,
                ratio,
            ) {
                let (one_side, _) = complete_by_symmetry(set, category.symmetry_pairs, &side);
                if protocol.is_satisfied_by(&one_side) {
                    if let Ok(mut a) = canonical_alignment(&one_side, protocol) {
                        a.method = AlignmentMethod::OneSide;
                        // What another instance's proportions can differ by.
                        a.uncertainty = category.shape_spread.first().copied().unwrap_or(0.0);
                        return Ok(a);
                    }
                }
            }
        }
    }
    // Measurement noise of the map in canonical units: about 3 cm of a car.
    let weights = category.template_weights(0.02);
    let mut fit = match up {
        Some(up) => upright_template_alignment(&completed, template, &weights, up)?,
        None => template_alignment(&completed, template, &weights)?,
    };
    // The spread of the keypoints it rests on is how far another instance can differ.
    let (mut spread, mut total) = (0.0, 0.0);
    for ((p, s), w) in completed
        .iter()
        .zip(category.shape_spread.iter())
        .zip(weights.iter())
    {
        if p.is_some() {
            spread += w * s * s;
            total += w;
        }
    }
    if total > 0.0 {
        fit.uncertainty = libm::sqrt(fit.uncertainty * fit.uncertainty + spread / total);
    }
    Ok(fit)
}

/// How far the set the plane was fitted to is from mirror-symmetric, in the canonical
/// units of `a`.
fn asymmetry(plane: &SymmetryPlane, a: &Alignment) -> f64 {
    plane.residual_rms * a.canonical_from_object.scaling()
}

/// Half the distance between the template's left and right lengthwise pairs over their
/// length (for a car: half the track over the wheelbase).
fn width_over_length(template: &KeypointSet, category: &CategoryModel) -> Option<f64> {
    let get = |i: u8| template.get(i as usize).copied().flatten();
    let (mut width, mut length, mut n) = (0.0, 0.0, 0u32);
    for &(l, r) in category.symmetry_pairs {
        for &(front, back) in category.lengthwise_pairs {
            if l == front || r == front {
                let (Some(a), Some(b)) = (get(l), get(r)) else {
                    continue;
                };
                let (Some(f), Some(k)) = (get(front), get(back)) else {
                    continue;
                };
                width += (a - b).norm() * 0.5;
                length += (f - k).norm();
                n += 1;
            }
        }
    }
    (n > 0 && length > 0.0).then(|| width / length)
}

/// Applies a similarity to every present keypoint.
pub fn transform_set(sim: &Similarity3<f64>, set: &KeypointSet) -> KeypointSet {
    let mut out = *set;
    for p in out.iter_mut() {
        *p = p.map(|q: Point3<f64>| sim.transform_point(&q));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::category::{CAR, EMPTY_KEYPOINT_SET};
    use nalgebra::{UnitQuaternion, Vector3};

    pub(crate) use crate::category::CAR_MEAN_SHAPE as MEAN_CAR;

    fn car_set(scale: f64) -> KeypointSet {
        let mut s = EMPTY_KEYPOINT_SET;
        for (p, q) in s.iter_mut().zip(MEAN_CAR.iter()) {
            *p = Some(Point3::new(q[0], q[1], q[2]) * scale);
        }
        s
    }

    fn random_similarity(seed: u64) -> Similarity3<f64> {
        let f = |k: u64| {
            ((seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(k * 1442695040888963407))
                >> 11) as f64
                / (1u64 << 53) as f64
                - 0.5
        };
        Similarity3::from_parts(
            Translation3::new(10.0 * f(1), 10.0 * f(2), 10.0 * f(3)),
            UnitQuaternion::from_scaled_axis(Vector3::new(6.0 * f(4), 6.0 * f(5), 6.0 * f(6))),
            0.2 + 3.0 * (f(7) + 0.5),
        )
    }

    #[test]
    fn alignment_codes_read_back_and_zero_is_none() {
        for m in [
            AlignmentMethod::Protocol,
            AlignmentMethod::Template,
            AlignmentMethod::Symmetry,
            AlignmentMethod::OneSide,
        ] {
            assert_eq!(AlignmentMethod::from_code(m as u32), Some(m));
        }
        assert_eq!(AlignmentMethod::from_code(0), None);
        assert_eq!(AlignmentMethod::from_code(5), None);
    }

    #[test]
    fn protocol_frame_matches_its_definition() {
        let set = car_set(0.4);
        let a = canonical_alignment(&set, &CAR.canonical).unwrap();
        let c = transform_set(&a.canonical_from_object, &set);
        let w: [Point3<f64>; 4] = core::array::from_fn(|i| c[i].unwrap());
        let centroid = (w[0].coords + w[1].coords + w[2].coords + w[3].coords) / 4.0;
        assert!(centroid.norm() < 1e-12);
        let mean_dist = w.iter().map(|p| p.coords.norm()).sum::<f64>() / 4.0;
        assert!((mean_dist - 1.0).abs() < 1e-12);
        // x axis along the rear-to-front wheel rays: front wheels have larger x.
        assert!(w[0].x > w[2].x && w[1].x > w[3].x);
        // y axis from left to right: right wheels have larger y.
        assert!(w[1].y > w[0].y && w[3].y > w[2].y);
        // sum of the wheel rays is parallel to x.
        let xr = (w[0] - w[2]) + (w[1] - w[3]);
        assert!(xr.y.abs() < 1e-12 && xr.z.abs() < 1e-12);
    }

    #[test]
    fn protocol_is_invariant_to_similarities() {
        let set = car_set(0.4);
        let reference = transform_set(
            &canonical_alignment(&set, &CAR.canonical)
                .unwrap()
                .canonical_from_object,
            &set,
        );
        for seed in 0..50 {
            let moved = transform_set(&random_similarity(seed), &set);
            let a = canonical_alignment(&moved, &CAR.canonical).unwrap();
            let c = transform_set(&a.canonical_from_object, &moved);
            for (p, q) in c.iter().zip(reference.iter()).take(14) {
                assert!((p.unwrap() - q.unwrap()).norm() < 1e-9);
            }
        }
    }

    #[test]
    fn template_fit_recovers_an_exact_similarity_from_a_partial_set() {
        let template = car_set(1.0);
        for seed in 0..50 {
            let truth = random_similarity(seed);
            let object_from_canonical = truth.inverse();
            let mut partial = transform_set(&object_from_canonical, &template);
            // only the left side is seen
            for i in [1usize, 3, 5, 7, 9, 11, 13] {
                partial[i] = None;
            }
            let a = template_alignment(&partial, &template, &[1.0; 16]).unwrap();
            assert_eq!(a.keypoints_used, 7);
            let back = transform_set(&a.canonical_from_object, &partial);
            for (p, q) in back.iter().zip(template.iter()) {
                if let Some(p) = p {
                    assert!((p - q.unwrap()).norm() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn rejects_missing_degenerate_and_non_finite_sets() {
        let mut set = car_set(1.0);
        set[2] = None;
        assert_eq!(
            canonical_alignment(&set, &CAR.canonical),
            Err(AlignmentError::MissingKeypoint { index: 2 })
        );
        let mut set = car_set(1.0);
        set[0] = Some(Point3::new(f64::NAN, 0.0, 0.0));
        assert_eq!(
            canonical_alignment(&set, &CAR.canonical),
            Err(AlignmentError::NonFinite)
        );
        let mut flat = EMPTY_KEYPOINT_SET;
        for (i, p) in flat.iter_mut().take(4).enumerate() {
            *p = Some(Point3::new(i as f64, 0.0, 0.0));
        }
        assert_eq!(
            canonical_alignment(&flat, &CAR.canonical),
            Err(AlignmentError::Degenerate)
        );
        assert_eq!(
            template_alignment(&flat, &car_set(1.0), &[1.0; 16]),
            Err(AlignmentError::Degenerate)
        );
        let mut two = EMPTY_KEYPOINT_SET;
        two[0] = Some(Point3::origin());
        two[1] = Some(Point3::new(1.0, 0.0, 0.0));
        assert_eq!(
            template_alignment(&two, &car_set(1.0), &[1.0; 16]),
            Err(AlignmentError::TooFewCommonKeypoints { found: 2 })
        );
    }

    /// The symmetry tests' mirror-symmetric car, placed upright.
    fn symmetric_car(yaw: f64, at: [f64; 3]) -> KeypointSet {
        crate::symmetry::tests::car(&nalgebra::Isometry3::from_parts(
            Translation3::new(at[0], at[1], at[2]),
            UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
        ))
    }

    fn same_frame(a: &Alignment, b: &Alignment) -> bool {
        let d = a.canonical_from_object.inverse() * b.canonical_from_object;
        d.isometry.translation.vector.norm() < 1e-9
            && d.isometry.rotation.angle() < 1e-9
            && (d.scaling() - 1.0).abs() < 1e-9
    }

    #[test]
    fn partial_views_align_like_the_whole_car() {
        let up = Vector3::z();
        for (yaw, at) in [(0.3, [2.0, -1.0, 0.0]), (-2.5, [-4.0, 6.0, 0.2])] {
            let full = symmetric_car(yaw, at);
            let whole = align(&full, &CAR, &EMPTY_KEYPOINT_SET, Some(&up)).unwrap();
            assert_eq!(whole.method, AlignmentMethod::Protocol);
            assert!(whole.uncertainty < 1e-12, "{whole:?}");
            // One wheel of the map 30 cm off: still the protocol, no longer symmetric.
            let mut bent = full;
            bent[0] = bent[0].map(|p| p + Vector3::new(0.0, 0.3, 0.0));
            let a = align(&bent, &CAR, &EMPTY_KEYPOINT_SET, Some(&up)).unwrap();
            assert_eq!(a.method, AlignmentMethod::Protocol);
            let moved_canonical = 0.3 * a.canonical_from_object.scaling();
            assert!(
                a.uncertainty > 0.2 * moved_canonical && a.uncertainty < moved_canonical,
                "{a:?}"
            );
            // The template: this car's own canonical shape, so a fit to it is exact too.
            let template = transform_set(&whole.canonical_from_object, &full);
            let keep = |ids: &[usize]| {
                let mut s = EMPTY_KEYPOINT_SET;
                for &i in ids {
                    s[i] = full[i];
                }
                s
            };
            // The left side and the front: pairs on both sides place the plane.
            let a = align(
                &keep(&[0, 2, 4, 5, 8, 10, 11, 12]),
                &CAR,
                &template,
                Some(&up),
            )
            .unwrap();
            assert_eq!(a.method, AlignmentMethod::Symmetry);
            assert!(same_frame(&a, &whole), "{a:?}");
            // The left side alone, low: no pair; the wheels, the vertical and the ratio.
            let a = align(&keep(&[0, 2, 4, 6, 8]), &CAR, &template, Some(&up)).unwrap();
            assert_eq!(a.method, AlignmentMethod::OneSide);
            assert!(same_frame(&a, &whole), "{a:?}");
            // Without the vertical, the same view can only be fitted to the template.
            let a = align(&keep(&[0, 2, 4, 6, 8]), &CAR, &template, None).unwrap();
            assert_eq!(a.method, AlignmentMethod::Template);
            // No wheel at all: the level template fit.
            let a = align(&keep(&[4, 8, 10]), &CAR, &template, Some(&up)).unwrap();
            assert_eq!(a.method, AlignmentMethod::Template);
            assert!(same_frame(&a, &whole), "{a:?}");
            assert!(a.uncertainty > 0.0);
        }
    }

    #[test]
    fn a_level_fit_needs_two_points_and_rejects_garbage() {
        let full = symmetric_car(0.0, [0.0, 0.0, 0.0]);
        let whole = canonical_alignment(&full, &CAR.canonical).unwrap();
        let template = transform_set(&whole.canonical_from_object, &full);
        let mut one = EMPTY_KEYPOINT_SET;
        one[4] = full[4];
        assert_eq!(
            upright_template_alignment(&one, &template, &[1.0; 16], &Vector3::z()),
            Err(AlignmentError::TooFewCommonKeypoints { found: 1 })
        );
        one[6] = Some(Point3::new(f64::NAN, 0.0, 0.0));
        assert_eq!(
            upright_template_alignment(&one, &template, &[1.0; 16], &Vector3::z()),
            Err(AlignmentError::NonFinite)
        );
        // Two points straight above each other: no heading.
        let mut stacked = EMPTY_KEYPOINT_SET;
        stacked[4] = Some(Point3::new(1.0, 1.0, 0.0));
        stacked[10] = Some(Point3::new(1.0, 1.0, 1.0));
        let mut t = EMPTY_KEYPOINT_SET;
        t[4] = Some(Point3::new(0.0, 0.0, 0.0));
        t[10] = Some(Point3::new(0.0, 0.0, -1.0));
        assert_eq!(
            upright_template_alignment(&stacked, &t, &[1.0; 16], &Vector3::z()),
            Err(AlignmentError::Degenerate)
        );
    }

    /// Extreme finite keypoint sets (the car scaled by 1e150 or 1e-150, mixed magnitudes per
    /// axis, all at the origin) against the template: the template fits (their SVD capped)
    /// and the protocol give a finite alignment or a typed error.
    #[test]
    fn extreme_finite_sets_give_a_finite_alignment_or_an_error() {
        let template = car_set(1.0);
        let mixed = {
            let mut s = car_set(1.0);
            for p in s.iter_mut().flatten() {
                *p = Point3::new(p.x * 1e150, p.y * 1e-150, p.z);
            }
            s
        };
        let zero = {
            let mut s = car_set(1.0);
            for p in s.iter_mut().flatten() {
                *p = Point3::origin();
            }
            s
        };
        let weights = [1.0; shm_schemas::MAX_KEYPOINTS];
        let finite = |a: &Alignment| {
            let s = &a.canonical_from_object;
            s.scaling().is_finite()
                && s.isometry.translation.vector.iter().all(|v| v.is_finite())
                && s.isometry.rotation.coords.iter().all(|v| v.is_finite())
                && !a.uncertainty.is_nan()
        };
        for set in [car_set(1e150), car_set(1e-150), mixed, zero] {
            for t in [template, set] {
                if let Ok(a) = template_alignment(&set, &t, &weights) {
                    assert!(finite(&a), "{a:?}");
                }
                if let Ok(a) = upright_template_alignment(&set, &t, &weights, &Vector3::z()) {
                    assert!(finite(&a), "{a:?}");
                }
                if let Ok(a) = align(&set, &CAR, &t, Some(&Vector3::z())) {
                    assert!(finite(&a), "{a:?}");
                }
            }
            if let Ok(a) = canonical_alignment(&set, &CAR.canonical) {
                assert!(finite(&a), "{a:?}");
            }
        }
    }
}
