//! Procedurally varied car shapes, for data sets whose held-out cars must differ from every
//! car seen in training.
//!
//! A shape is drawn in three steps, all through the same generator as the ten built-in cars
//! ([`crate::cars::generate`]):
//! 1. a class template: one of the ten built-in recipes ([`crate::cars::builtin_specs`]),
//!    uniformly, which fixes the class name and the typical proportions;
//! 2. dimensions: the template's length, width, height and wheel radius scaled by
//!    independent uniform factors (see [`ShapeRanges`]), the wheelbase kept near the
//!    template's share of the length and the track near the template's width minus track,
//!    everything clamped to real passenger-car ranges (length 3.5-5.3 m, width 1.6-2.0 m,
//!    height 1.4-1.9 m, wheelbase 2.3-3.1 m, wheel radius 0.27-0.42 m);
//! 3. per-part offsets: the template's offsets of the lights, mirrors and roof corners plus
//!    Gaussian perturbations (roof corners move most along the car, which changes the
//!    windscreen rake and the rear window; lights and mirrors move a few centimetres).
//!
//! A draw is kept only if it passes [`plausible`] (the layout the built-in cars satisfy and
//! the renderer's mesh needs) and differs from every built-in car by at least
//! [`MIN_DIFFERENCE_M`] at some keypoint; otherwise it is drawn again from the same random
//! stream, so a shape is a pure function of the generator's state.

use rand::Rng;
use rand_distr::{Distribution, Normal};

use crate::cars::{
    builtin_specs, generate, CarDimensions, CarModel, CarSpec, PartOffset, LIGHT_INSET_M,
};

/// Smallest largest-keypoint difference between a generated shape and any built-in car,
/// metres.
pub const MIN_DIFFERENCE_M: f64 = 0.08;

/// Most draws tried before giving up (a draw is rejected rarely; this only bounds the loop).
pub const MAX_DRAWS: usize = 1000;

/// The spread of the random factors and offsets.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShapeRanges {
    /// Length factor half-range (uniform in `1 +- this`).
    pub length: f64,
    /// Width factor half-range.
    pub width: f64,
    /// Height factor half-range.
    pub height: f64,
    /// Wheel radius factor half-range.
    pub wheel_radius: f64,
    /// Wheelbase-to-length ratio factor half-range.
    pub wheelbase_share: f64,
    /// Standard deviation of the roof corners' forward offsets, metres.
    pub roof_dx_m: f64,
    /// Standard deviation of the other forward offsets, metres.
    pub part_dx_m: f64,
    /// Standard deviation of the outward offsets, metres.
    pub dy_m: f64,
    /// Standard deviation of the upward offsets, metres.
    pub dz_m: f64,
}

impl Default for ShapeRanges {
    fn default() -> Self {
        Self {
            length: 0.07,
            width: 0.04,
            height: 0.06,
            wheel_radius: 0.08,
            wheelbase_share: 0.03,
            roof_dx_m: 0.12,
            part_dx_m: 0.04,
            dy_m: 0.02,
            dz_m: 0.035,
        }
    }
}

/// Why no shape was produced.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ProceduralError {
    /// Every draw was rejected (the ranges are too wide or too narrow).
    #[error("no plausible, distinct car shape in {draws} draws")]
    NoShape {
        /// Draws tried.
        draws: usize,
    },
}

/// Draws one plausible car, distinct from the built-in cars, named `name` (which should
/// match `[a-z0-9_]+` to be written as a car file).
pub fn random_car<R: Rng>(
    name: &str,
    ranges: &ShapeRanges,
    rng: &mut R,
) -> Result<CarModel, ProceduralError> {
    let templates = builtin_specs();
    let builtins: Vec<CarModel> = templates.iter().map(generate).collect();
    for _ in 0..MAX_DRAWS {
        let template = &templates[rng.random_range(0..templates.len())];
        let spec = random_spec(template, ranges, rng);
        let mut car = generate(&spec);
        if !plausible(&car) || !distinct(&car, &builtins) {
            continue;
        }
        car.name = name.to_string();
        car.description = format!("procedurally varied from {}", template.name);
        return Ok(car);
    }
    Err(ProceduralError::NoShape { draws: MAX_DRAWS })
}

/// `count` cars named `{prefix}_{index:03}`, each distinct from the built-in cars and from
/// the cars in `avoid` (by [`MIN_DIFFERENCE_M`]) and from each other.
pub fn random_cars<R: Rng>(
    prefix: &str,
    count: usize,
    avoid: &[CarModel],
    ranges: &ShapeRanges,
    rng: &mut R,
) -> Result<Vec<CarModel>, ProceduralError> {
    let mut out: Vec<CarModel> = Vec::with_capacity(count);
    for i in 0..count {
        let name = format!("{prefix}_{i:03}");
        let mut tries = 0;
        loop {
            let car = random_car(&name, ranges, rng)?;
            if distinct(&car, avoid) && distinct(&car, &out) {
                out.push(car);
                break;
            }
            tries += 1;
            if tries >= MAX_DRAWS {
                return Err(ProceduralError::NoShape { draws: tries });
            }
        }
    }
    Ok(out)
}

fn uniform_factor<R: Rng>(rng: &mut R, half_range: f64) -> f64 {
    1.0 + half_range * (2.0 * rng.random::<f64>() - 1.0)
}

fn gauss<R: Rng>(rng: &mut R, sigma: f64) -> f64 {
    // sigma is a positive constant here; a zero spread means no perturbation
    match Normal::new(0.0, sigma) {
        Ok(n) => n.sample(rng),
        Err(_) => 0.0,
    }
}

/// A random recipe around `template` (its name and description are kept; [`random_car`]
/// renames the car).
pub fn random_spec<R: Rng>(template: &CarSpec, ranges: &ShapeRanges, rng: &mut R) -> CarSpec {
    let t = template.dimensions;
    let length_m = (t.length_m * uniform_factor(rng, ranges.length)).clamp(3.5, 5.3);
    let width_m = (t.width_m * uniform_factor(rng, ranges.width)).clamp(1.6, 2.0);
    let height_m = (t.height_m * uniform_factor(rng, ranges.height)).clamp(1.4, 1.9);
    let share = t.wheelbase_m / t.length_m * uniform_factor(rng, ranges.wheelbase_share);
    let wheelbase_m = (length_m * share).clamp(2.3, 3.1);
    let track_m = width_m - (t.width_m - t.track_m) * uniform_factor(rng, 0.1);
    let wheel_radius_m =
        (t.wheel_radius_m * uniform_factor(rng, ranges.wheel_radius)).clamp(0.27, 0.42);
    let round = |v: f64| (v * 1000.0).round() / 1000.0;
    let dimensions = CarDimensions {
        length_m: round(length_m),
        width_m: round(width_m),
        height_m: round(height_m),
        wheelbase_m: round(wheelbase_m),
        track_m: round(track_m),
        wheel_radius_m: round(wheel_radius_m),
    };
    let mut jitter = |o: PartOffset, dx: f64| PartOffset {
        dx_m: o.dx_m + gauss(rng, dx),
        dy_m: o.dy_m + gauss(rng, ranges.dy_m),
        dz_m: o.dz_m + gauss(rng, ranges.dz_m),
    };
    let headlights = jitter(template.headlights, ranges.part_dx_m);
    let taillights = jitter(template.taillights, ranges.part_dx_m);
    let mirrors = jitter(template.mirrors, ranges.part_dx_m);
    let roof_front = jitter(template.roof_front, ranges.roof_dx_m);
    let roof_rear = jitter(template.roof_rear, ranges.roof_dx_m);
    CarSpec {
        dimensions,
        headlights,
        taillights,
        mirrors,
        roof_front,
        roof_rear,
        ..template.clone()
    }
}

/// The layout every car used here satisfies: symmetric pairs; headlights ahead of the front
/// wheels and tail lights behind the rear ones (by more than a wheel radius); roof corners
/// above everything, front ahead of rear, both between the lights; lights inside the body
/// width; mirrors outside it, above the lights and below the roof; at least 0.35 m from
/// the lights to the roof height.
pub fn plausible(car: &CarModel) -> bool {
    let k = &car.keypoints;
    let d = car.dimensions;
    let half_w = 0.5 * d.width_m;
    let symmetric = (0..7).all(|p| {
        let (l, r) = (k[2 * p], k[2 * p + 1]);
        l.y > 0.0
            && (l.x - r.x).abs() < 1e-9
            && (l.y + r.y).abs() < 1e-9
            && (l.z - r.z).abs() < 1e-9
    });
    let (wf, wb, head, tail, mirror, roof_f, roof_b) = (k[0], k[2], k[4], k[6], k[8], k[10], k[12]);
    let roof_z = roof_f.z.min(roof_b.z);
    symmetric
        && head.x > wf.x + d.wheel_radius_m + 0.2
        && tail.x < wb.x - d.wheel_radius_m - 0.2
        && roof_f.x > roof_b.x + 0.6
        && roof_f.x < head.x - 0.6
        && roof_b.x > tail.x
        && head.y + 0.1 < half_w
        && tail.y + 0.1 < half_w
        && roof_f.y + 0.05 < half_w
        && roof_b.y + 0.05 < half_w
        && mirror.y > half_w
        && mirror.z > head.z.max(tail.z) + 0.05
        && mirror.z < roof_z - 0.25
        && head.z > wf.z + 0.1
        && tail.z > wb.z + 0.1
        && roof_z > head.z.max(tail.z) + 0.35
        && (head.x - tail.x + 2.0 * LIGHT_INSET_M - d.length_m).abs() < 0.2
}

/// The largest keypoint difference between two cars, metres.
pub fn shape_difference_m(a: &CarModel, b: &CarModel) -> f64 {
    a.keypoints
        .iter()
        .zip(b.keypoints.iter())
        .map(|(p, q)| (p - q).norm())
        .fold(0.0, f64::max)
}

fn distinct(car: &CarModel, others: &[CarModel]) -> bool {
    others
        .iter()
        .all(|o| shape_difference_m(car, o) >= MIN_DIFFERENCE_M)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cars::builtin_cars;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn builtin_cars_are_plausible() {
        for car in builtin_cars().unwrap() {
            assert!(plausible(&car), "{}", car.name);
        }
    }

    #[test]
    fn generated_cars_are_plausible_distinct_and_reproducible() {
        let ranges = ShapeRanges::default();
        let builtins = builtin_cars().unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let cars = random_cars("gen_test", 40, &[], &ranges, &mut rng).unwrap();
        let mut classes = std::collections::BTreeSet::new();
        for c in &cars {
            assert!(plausible(c), "{}", c.name);
            let d = c.dimensions;
            assert!((3.5..=5.3).contains(&d.length_m));
            assert!((1.6..=2.0).contains(&d.width_m));
            assert!((1.4..=1.9).contains(&d.height_m));
            assert!((2.3..=3.1).contains(&d.wheelbase_m));
            assert!(d.track_m < d.width_m);
            for b in &builtins {
                assert!(shape_difference_m(c, b) >= MIN_DIFFERENCE_M);
            }
            // a valid car file
            let back = CarModel::from_toml_str(&c.to_toml(), "test").unwrap();
            assert_eq!(back.name, c.name);
            classes.insert(c.class.clone());
        }
        assert!(classes.len() >= 6, "{classes:?}");
        for i in 0..cars.len() {
            for j in i + 1..cars.len() {
                assert!(shape_difference_m(&cars[i], &cars[j]) >= MIN_DIFFERENCE_M);
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let again = random_cars("gen_test", 40, &[], &ranges, &mut rng).unwrap();
        assert_eq!(cars, again);
    }

    #[test]
    fn avoided_cars_are_avoided() {
        let ranges = ShapeRanges::default();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let first = random_cars("a", 20, &[], &ranges, &mut rng).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let second = random_cars("b", 20, &first, &ranges, &mut rng).unwrap();
        for s in &second {
            for f in &first {
                assert!(shape_difference_m(s, f) >= MIN_DIFFERENCE_M);
            }
        }
    }
}
