//! Object categories as data: keypoint names and the canonical alignment protocol.
//!
//! A category is a table, not code: another category (a chair, an aircraft) is another
//! `CategoryModel` constant with its own keypoints and protocol.

use nalgebra::Point3;
use shm_schemas::MAX_KEYPOINTS;

/// 3D keypoints of one object instance in its own frame; `None` where a keypoint is unknown.
pub type KeypointSet = [Option<Point3<f64>>; MAX_KEYPOINTS];

/// An empty [`KeypointSet`].
pub const EMPTY_KEYPOINT_SET: KeypointSet = [None; MAX_KEYPOINTS];

/// A direction built from keypoints: the sum of the rays `from -> to` of every pair.
/// Summing parallel rays of a symmetric object (both wheel pairs of a car) averages their
/// measurement noise and gives the same axis as one ray on exact data.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AxisRule {
    /// `(from, to)` keypoint index pairs, 0-based.
    pub rays: &'static [(u8, u8)],
}

/// How the canonical frame's scale is normalised.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScaleRule {
    /// Mean distance of these keypoints from the canonical origin becomes 1.
    MeanDistanceFromOrigin(&'static [u8]),
    /// Distance between two keypoints becomes 1.
    Distance(u8, u8),
}

/// The paper's alignment protocol (section III-D): four rules that define an origin, two
/// axes and a scale from semantic keypoints.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CanonicalProtocol {
    /// The origin is the centroid of these keypoints.
    pub origin: &'static [u8],
    /// The canonical x axis is parallel to this direction.
    pub x_axis: AxisRule,
    /// The canonical y axis is parallel to this direction, orthogonalised against x;
    /// z completes a right-handed frame.
    pub y_axis: AxisRule,
    /// Scale normalisation.
    pub scale: ScaleRule,
}

impl CanonicalProtocol {
    /// True when every keypoint the protocol needs is present in `set`.
    pub fn is_satisfied_by(&self, set: &KeypointSet) -> bool {
        let present = |i: &u8| set.get(*i as usize).is_some_and(|p| p.is_some());
        let scale_ok = match self.scale {
            ScaleRule::MeanDistanceFromOrigin(ids) => ids.iter().all(present),
            ScaleRule::Distance(a, b) => present(&a) && present(&b),
        };
        self.origin.iter().all(present)
            && self
                .x_axis
                .rays
                .iter()
                .all(|(a, b)| present(a) && present(b))
            && self
                .y_axis
                .rays
                .iter()
                .all(|(a, b)| present(a) && present(b))
            && scale_ok
    }
}

/// An object category.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CategoryModel {
    /// Category name.
    pub name: &'static str,
    /// Keypoint names in their fixed order; `keypoint_names.len()` is the keypoint count.
    pub keypoint_names: &'static [&'static str],
    /// Pairs drawn as a wireframe (0-based indices), for plots.
    pub wireframe: &'static [(u8, u8)],
    /// The canonical alignment protocol.
    pub canonical: CanonicalProtocol,
    /// Mirror-symmetric keypoint pairs `(left, right)` (0-based): the category is symmetric
    /// about one plane, which maps each keypoint of a pair onto the other. Lets a partial
    /// reconstruction (one side of a car) be completed before the protocol runs.
    pub symmetry_pairs: &'static [(u8, u8)],
    /// Keypoint pairs `(front, back)` on the same side: their rays lie along the object's
    /// length, in its symmetry plane's direction. With a known vertical they fix the
    /// plane's normal from one side alone.
    pub lengthwise_pairs: &'static [(u8, u8)],
    /// For each lengthwise pair: true when it is on the left (the side the symmetry
    /// pairs list first).
    pub lengthwise_left: &'static [bool],
    /// How much keypoint i varies across instances once aligned by the protocol: root of
    /// the summed per-axis variance, canonical units. Weighs the template fit, so that the
    /// parts that differ most between instances pull least.
    pub shape_spread: &'static [f64],
}

impl CategoryModel {
    /// Number of keypoints of the category.
    pub fn keypoint_count(&self) -> usize {
        self.keypoint_names.len()
    }

    /// Weight of keypoint i in a fit to another instance's shape:
    /// `1 / (spread_i^2 + measurement^2)`, normalised so the steadiest keypoint weighs 1;
    /// `measurement` (canonical units) is the noise the reconstruction itself adds.
    /// Keypoints without a spread entry weigh 0.
    pub fn template_weights(&self, measurement: f64) -> [f64; MAX_KEYPOINTS] {
        let m2 = measurement * measurement;
        let mut w = [0.0; MAX_KEYPOINTS];
        let mut best: f64 = 0.0;
        for (wi, s) in w.iter_mut().zip(self.shape_spread.iter()) {
            let v = s * s + m2;
            *wi = if v > 0.0 && v.is_finite() {
                1.0 / v
            } else {
                0.0
            };
            best = best.max(*wi);
        }
        if best > 0.0 {
            for wi in w.iter_mut() {
                *wi /= best;
            }
        }
        w
    }

    /// Index of a keypoint by name.
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.keypoint_names.iter().position(|n| *n == name)
    }
}

/// The public mean car shape: the 14 keypoints of [`CAR_KEYPOINT_NAMES`] in that order,
/// arbitrary units (about 2.5 per metre), +x to the car's left, -y to its front, +z up.
pub const CAR_MEAN_SHAPE: [[f64; 3]; 14] = [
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

/// The 14 part-aware car keypoints, in the order of the paper's authors' public code.
pub const CAR_KEYPOINT_NAMES: [&str; 14] = [
    "L_F_WheelCenter",
    "R_F_WheelCenter",
    "L_B_WheelCenter",
    "R_B_WheelCenter",
    "L_HeadLight",
    "R_HeadLight",
    "L_TailLight",
    "R_TailLight",
    "L_SideViewMirror",
    "R_SideViewMirror",
    "L_F_RoofTop",
    "R_F_RoofTop",
    "L_B_RoofTop",
    "R_B_RoofTop",
];

/// Car wireframe edges (0-based): roof, light ring, pillars, wheel base, lights to wheels,
/// mirrors.
pub const CAR_WIREFRAME: [(u8, u8); 22] = [
    (10, 11),
    (11, 13),
    (13, 12),
    (12, 10),
    (4, 5),
    (5, 7),
    (7, 6),
    (6, 4),
    (4, 10),
    (5, 11),
    (6, 12),
    (7, 13),
    (0, 1),
    (1, 3),
    (3, 2),
    (2, 0),
    (4, 0),
    (5, 1),
    (6, 2),
    (7, 3),
    (8, 4),
    (9, 5),
];

/// The car category with the paper's protocol: origin at the centroid of the four wheel
/// centres; x along the rear-to-front wheel rays (left 3 -> 1, right 4 -> 2, 1-based); y along
/// the left-to-right wheel rays (front 1 -> 2, back 3 -> 4), orthogonalised against x (so
/// z points down); scale: mean distance of the wheel centres from the origin is 1.
pub const CAR: CategoryModel = CategoryModel {
    name: "car",
    keypoint_names: &CAR_KEYPOINT_NAMES,
    wireframe: &CAR_WIREFRAME,
    canonical: CanonicalProtocol {
        origin: &[0, 1, 2, 3],
        x_axis: AxisRule {
            rays: &[(2, 0), (3, 1)],
        },
        y_axis: AxisRule {
            rays: &[(0, 1), (2, 3)],
        },
        scale: ScaleRule::MeanDistanceFromOrigin(&[0, 1, 2, 3]),
    },
    symmetry_pairs: &CAR_SYMMETRY_PAIRS,
    lengthwise_pairs: &CAR_LENGTHWISE_PAIRS,
    lengthwise_left: &[true, false],
    shape_spread: &CAR_SHAPE_SPREAD,
};

/// The car's left/right keypoint pairs: wheels, lights, mirrors, roof corners.
pub const CAR_SYMMETRY_PAIRS: [(u8, u8); 7] =
    [(0, 1), (2, 3), (4, 5), (6, 7), (8, 9), (10, 11), (12, 13)];

/// The car's front-to-back pairs on one side whose rays run exactly along its length: the
/// wheel centres (lights and roof corners sit wider at one end than at the other).
pub const CAR_LENGTHWISE_PAIRS: [(u8, u8); 2] = [(0, 2), (1, 3)];

/// Spread of each car keypoint over crossvs-sim's ten built-in cars in the protocol's
/// canonical frame (a test in crossvs-sim recomputes it from the car files): the wheels
/// define the frame and hardly vary, the rear roof corners vary most (hatchback to sedan).
pub const CAR_SHAPE_SPREAD: [f64; 14] = [
    0.0175, 0.0175, 0.0175, 0.0175, 0.0762, 0.0762, 0.0909, 0.0909, 0.0830, 0.0830, 0.1281, 0.1281,
    0.2261, 0.2261,
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn car_table_is_consistent() {
        assert_eq!(CAR.keypoint_count(), 14);
        assert_eq!(CAR.index_of("L_B_WheelCenter"), Some(2));
        assert!(CAR
            .wireframe
            .iter()
            .all(|(a, b)| (*a as usize) < 14 && (*b as usize) < 14));
        let mut set = EMPTY_KEYPOINT_SET;
        assert!(!CAR.canonical.is_satisfied_by(&set));
        for p in set.iter_mut().take(4) {
            *p = Some(Point3::origin());
        }
        assert!(CAR.canonical.is_satisfied_by(&set));
    }
}
