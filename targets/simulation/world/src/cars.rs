//! The car generator: the ten built-in car files (`crossvs_config::cars`, the file format's
//! owner) are made by [`generate`] from the public mean car shape, per-axis scaling to each
//! car's dimensions plus per-part offsets ([`CarSpec`]). A test checks that the files match.
//! The format itself (loading, built-in cars, car references) is re-exported from
//! `crossvs_config::cars`.

use std::path::{Path, PathBuf};

use firmware_core::nalgebra::Point3;

pub use crossvs_config::cars::*;

/// The public mean car shape (`car-keypoints.md`), arbitrary units, axes: +x to the car's
/// left, -y to the front, +z up.
pub use firmware_core::category::CAR_MEAN_SHAPE as MEAN_SHAPE;

/// How far the lights sit inside the bumper's extent, metres.
pub const LIGHT_INSET_M: f64 = 0.08;
/// How far a side mirror sticks out of the body, metres.
pub const MIRROR_PROTRUSION_M: f64 = 0.10;

/// An offset applied to a left/right pair of keypoints after scaling, metres (dy widens
/// the pair symmetrically).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct PartOffset {
    /// Forward shift, metres.
    pub dx_m: f64,
    /// Outward shift of each side, metres.
    pub dy_m: f64,
    /// Upward shift, metres.
    pub dz_m: f64,
}

/// The recipe of a generated car.
#[derive(Clone, Debug, PartialEq)]
pub struct CarSpec {
    /// Unique name.
    pub name: &'static str,
    /// Body class.
    pub class: &'static str,
    /// Free text.
    pub description: &'static str,
    /// Dimensions (wheels are placed from wheelbase, track and radius exactly).
    pub dimensions: CarDimensions,
    /// Offsets of the headlights.
    pub headlights: PartOffset,
    /// Offsets of the tail lights.
    pub taillights: PartOffset,
    /// Offsets of the side mirrors (placed at half the width plus the protrusion).
    pub mirrors: PartOffset,
    /// Offsets of the front roof corners.
    pub roof_front: PartOffset,
    /// Offsets of the rear roof corners.
    pub roof_rear: PartOffset,
}

/// The symmetrised mean shape in car axes (x forward, y left, z up): for each left/right
/// pair `(x, half-width, z)`, pairs in keypoint order (wheels F, wheels B, head, tail,
/// mirrors, roof F, roof B).
fn symmetric_mean() -> [[f64; 3]; 7] {
    let car = |i: usize| {
        let m = MEAN_SHAPE[i];
        [-m[1], m[0], m[2]]
    };
    core::array::from_fn(|k| {
        let (l, r) = (car(2 * k), car(2 * k + 1));
        [
            0.5 * (l[0] + r[0]),
            0.5 * (l[1] - r[1]),
            0.5 * (l[2] + r[2]),
        ]
    })
}

/// Builds a car from the mean shape: per-axis scaling to the dimensions, then per-part
/// offsets; left/right symmetric; rounded to the millimetre.
///
/// - x: scaled so that headlight-to-tail-light equals `length - 2 * LIGHT_INSET_M`,
///   about the mean shape's axle midpoint; the wheels sit at `+-wheelbase / 2`.
/// - y: scaled so the mean wheel half-width becomes `track / 2`; wheels at `+-track / 2`,
///   mirrors at `+-(width / 2 + MIRROR_PROTRUSION_M)`.
/// - z: affine, mean wheel height to `wheel_radius`, mean roof height to `height`.
pub fn generate(spec: &CarSpec) -> CarModel {
    let m = symmetric_mean();
    let d = spec.dimensions;
    let (wf, wb, head, tail, mirror, roof_f, roof_b) = (m[0], m[1], m[2], m[3], m[4], m[5], m[6]);
    let axle_mid = 0.5 * (wf[0] + wb[0]);
    let sx = (d.length_m - 2.0 * LIGHT_INSET_M) / (head[0] - tail[0]);
    let sy = 0.5 * d.track_m / (0.5 * (wf[1] + wb[1]));
    let wheel_z = 0.5 * (wf[2] + wb[2]);
    let roof_z = 0.5 * (roof_f[2] + roof_b[2]);
    let sz = (d.height_m - d.wheel_radius_m) / (roof_z - wheel_z);
    let scaled = |p: [f64; 3], o: &PartOffset| {
        [
            (p[0] - axle_mid) * sx + o.dx_m,
            p[1] * sy + o.dy_m,
            d.wheel_radius_m + (p[2] - wheel_z) * sz + o.dz_m,
        ]
    };
    let half_track = 0.5 * d.track_m;
    let pairs: [[f64; 3]; 7] = [
        [0.5 * d.wheelbase_m, half_track, d.wheel_radius_m],
        [-0.5 * d.wheelbase_m, half_track, d.wheel_radius_m],
        scaled(head, &spec.headlights),
        scaled(tail, &spec.taillights),
        {
            let s = scaled(mirror, &spec.mirrors);
            [
                s[0],
                0.5 * d.width_m + MIRROR_PROTRUSION_M + spec.mirrors.dy_m,
                s[2],
            ]
        },
        scaled(roof_f, &spec.roof_front),
        scaled(roof_b, &spec.roof_rear),
    ];
    let round = |v: f64| {
        let r = (v * 1000.0).round() / 1000.0;
        if r == 0.0 {
            0.0
        } else {
            r
        }
    };
    let mut keypoints = [Point3::origin(); CAR_KEYPOINTS];
    for (k, p) in pairs.iter().enumerate() {
        keypoints[2 * k] = Point3::new(round(p[0]), round(p[1]), round(p[2]));
        keypoints[2 * k + 1] = Point3::new(round(p[0]), -round(p[1]), round(p[2]));
    }
    CarModel {
        name: spec.name.to_string(),
        class: spec.class.to_string(),
        description: spec.description.to_string(),
        dimensions: d,
        keypoints,
    }
}

const fn off(dx_m: f64, dy_m: f64, dz_m: f64) -> PartOffset {
    PartOffset { dx_m, dy_m, dz_m }
}

const NONE: PartOffset = off(0.0, 0.0, 0.0);

const fn dims(
    length_m: f64,
    width_m: f64,
    height_m: f64,
    wheelbase_m: f64,
    track_m: f64,
    wheel_radius_m: f64,
) -> CarDimensions {
    CarDimensions {
        length_m,
        width_m,
        height_m,
        wheelbase_m,
        track_m,
        wheel_radius_m,
    }
}

/// The recipes of the ten built-in cars (dimensions typical of each class).
pub fn builtin_specs() -> [CarSpec; 10] {
    [
        CarSpec {
            name: "city_car",
            class: "city car",
            description: "three-door city car, short overhangs, upright hatch",
            dimensions: dims(3.57, 1.63, 1.49, 2.30, 1.41, 0.29),
            headlights: NONE,
            taillights: off(0.0, 0.0, 0.10),
            mirrors: NONE,
            roof_front: off(0.0, 0.04, 0.0),
            roof_rear: off(-0.20, 0.04, 0.0),
        },
        CarSpec {
            name: "hatchback",
            class: "hatchback",
            description: "five-door compact hatchback",
            dimensions: dims(4.05, 1.75, 1.46, 2.55, 1.51, 0.31),
            headlights: NONE,
            taillights: off(0.0, 0.0, 0.12),
            mirrors: NONE,
            roof_front: off(0.0, 0.05, 0.0),
            roof_rear: off(-0.30, 0.05, 0.0),
        },
        CarSpec {
            name: "sedan_compact",
            class: "sedan",
            description: "compact four-door sedan with a separate boot",
            dimensions: dims(4.63, 1.78, 1.44, 2.70, 1.53, 0.32),
            headlights: NONE,
            taillights: NONE,
            mirrors: NONE,
            roof_front: off(0.0, 0.06, 0.0),
            roof_rear: off(0.0, 0.06, 0.0),
        },
        CarSpec {
            name: "sedan_large",
            class: "sedan",
            description: "executive sedan, long wheelbase",
            dimensions: dims(4.92, 1.85, 1.47, 2.94, 1.60, 0.33),
            headlights: NONE,
            taillights: off(0.0, 0.0, 0.03),
            mirrors: NONE,
            roof_front: off(-0.05, 0.08, 0.0),
            roof_rear: off(0.05, 0.08, 0.0),
        },
        CarSpec {
            name: "estate",
            class: "estate",
            description: "station wagon, roof carried to the tailgate",
            dimensions: dims(4.76, 1.80, 1.50, 2.79, 1.55, 0.32),
            headlights: NONE,
            taillights: off(0.0, 0.0, 0.10),
            mirrors: NONE,
            roof_front: off(0.0, 0.06, 0.0),
            roof_rear: off(-0.55, 0.06, 0.0),
        },
        CarSpec {
            name: "coupe",
            class: "coupe",
            description: "low two-door coupe, short roof",
            dimensions: dims(4.50, 1.84, 1.40, 2.62, 1.58, 0.33),
            headlights: off(0.0, 0.0, -0.03),
            taillights: NONE,
            mirrors: off(-0.05, 0.0, 0.0),
            roof_front: off(-0.15, -0.02, 0.0),
            roof_rear: off(0.20, -0.02, 0.0),
        },
        CarSpec {
            name: "suv_compact",
            class: "SUV",
            description: "compact crossover SUV",
            dimensions: dims(4.45, 1.84, 1.66, 2.66, 1.58, 0.35),
            headlights: off(0.0, 0.0, 0.05),
            taillights: off(0.0, 0.0, 0.12),
            mirrors: NONE,
            roof_front: off(0.0, 0.08, 0.0),
            roof_rear: off(-0.40, 0.08, 0.0),
        },
        CarSpec {
            name: "suv_large",
            class: "SUV",
            description: "full-size seven-seat SUV",
            dimensions: dims(4.95, 1.98, 1.80, 2.98, 1.70, 0.38),
            headlights: off(0.0, 0.0, 0.08),
            taillights: off(0.0, 0.0, 0.15),
            mirrors: NONE,
            roof_front: off(0.05, 0.10, 0.0),
            roof_rear: off(-0.60, 0.10, 0.0),
        },
        CarSpec {
            name: "van",
            class: "van",
            description: "one-box passenger van, windscreen far forward",
            dimensions: dims(5.15, 1.95, 1.88, 3.05, 1.67, 0.34),
            headlights: off(0.0, 0.0, 0.10),
            taillights: off(0.0, 0.0, 0.20),
            mirrors: off(0.30, 0.0, 0.05),
            roof_front: off(0.55, 0.12, 0.0),
            roof_rear: off(-0.90, 0.12, 0.0),
        },
        CarSpec {
            name: "pickup",
            class: "pickup",
            description: "double-cab pickup, open bed behind the cab",
            dimensions: dims(5.30, 2.00, 1.85, 3.10, 1.72, 0.39),
            headlights: off(0.0, 0.0, 0.10),
            taillights: off(0.0, 0.0, 0.0),
            mirrors: off(0.05, 0.0, 0.05),
            roof_front: off(0.05, 0.08, 0.0),
            roof_rear: off(0.30, 0.08, 0.0),
        },
    ]
}

/// Writes the generated built-in car files into `dir` (the files checked in under
/// `targets/libraries/config/cars/` come from this).
pub fn write_builtin_files(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir)?;
    let mut written = Vec::new();
    for spec in builtin_specs() {
        let path = dir.join(format!("{}.toml", spec.name));
        std::fs::write(&path, generate(&spec).to_toml())?;
        written.push(path);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_files_match_the_generator() {
        let cars = builtin_cars().unwrap();
        for (spec, car) in builtin_specs().iter().zip(cars.iter()) {
            let g = generate(spec);
            assert_eq!(g.name, car.name);
            for (a, b) in g.keypoints.iter().zip(car.keypoints.iter()) {
                assert!((a - b).norm() < 1e-9, "{}: {a} vs {b}", car.name);
            }
        }
    }

    #[test]
    fn builtin_cars_have_real_dimensions_and_symmetry() {
        let cars = builtin_cars().unwrap();
        assert_eq!(cars.len(), 10);
        let mut names: Vec<_> = cars.iter().map(|c| c.name.clone()).collect();
        names.dedup();
        assert_eq!(names.len(), 10);
        for c in &cars {
            let d = c.dimensions;
            assert!((3.5..=5.3).contains(&d.length_m), "{}", c.name);
            assert!((1.6..=2.0).contains(&d.width_m), "{}", c.name);
            assert!((1.4..=1.9).contains(&d.height_m), "{}", c.name);
            assert!((2.3..=3.1).contains(&d.wheelbase_m), "{}", c.name);
            let k = &c.keypoints;
            // measured from the keypoints themselves
            assert!((k[0].x - k[2].x - d.wheelbase_m).abs() < 1e-3);
            assert!((k[0].y - k[1].y - d.track_m).abs() < 1e-3);
            assert!((k[4].x - k[6].x + 2.0 * LIGHT_INSET_M - d.length_m).abs() < 1e-3);
            assert!((0.5 * (k[10].z + k[12].z) - d.height_m).abs() < 1e-3);
            assert!(c.wheel_centroid().coords.norm() - d.wheel_radius_m < 1e-3);
            for pair in 0..7 {
                let (l, r) = (k[2 * pair], k[2 * pair + 1]);
                assert!(
                    l.y > 0.0,
                    "{}: left keypoint {} has y <= 0",
                    c.name,
                    2 * pair
                );
                assert!(
                    (l.x - r.x).abs() < 1e-12
                        && (l.y + r.y).abs() < 1e-12
                        && (l.z - r.z).abs() < 1e-12
                );
            }
            // plausible layout: headlights ahead of the front wheels, tail lights behind the
            // rear wheels, roof above everything, roof front ahead of roof rear
            assert!(k[4].x > k[0].x && k[6].x < k[2].x);
            assert!(k[10].x > k[12].x && k[10].x < k[4].x && k[12].x > k[6].x);
            assert!(k.iter().all(|p| p.z <= d.height_m + 0.05 && p.z > 0.0));
            assert!(k[8].y > 0.5 * d.width_m);
        }
        // distinct shapes: every pair differs by at least 5 cm somewhere
        for i in 0..10 {
            for j in i + 1..10 {
                let diff = cars[i]
                    .keypoints
                    .iter()
                    .zip(cars[j].keypoints.iter())
                    .map(|(a, b)| (a - b).norm())
                    .fold(0.0, f64::max);
                assert!(diff > 0.05, "{} vs {}", cars[i].name, cars[j].name);
            }
        }
    }

    #[test]
    fn round_trips_through_toml() {
        for car in builtin_cars().unwrap() {
            let back = CarModel::from_toml_str(&car.to_toml(), "test").unwrap();
            assert_eq!(back, car);
        }
    }

    #[test]
    fn bad_car_files_name_the_field() {
        let good = builtin_car("sedan_compact").unwrap().to_toml();
        let missing = good.replace("R_B_RoofTop = ", "# ");
        let e = CarModel::from_toml_str(&missing, "x")
            .unwrap_err()
            .to_string();
        assert!(e.contains("keypoints.R_B_RoofTop"), "{e}");
        let unknown = good.replace("L_HeadLight", "L_Headlamp");
        let e = CarModel::from_toml_str(&unknown, "x")
            .unwrap_err()
            .to_string();
        assert!(e.contains("keypoints.L_Headlamp"), "{e}");
        let neg = good.replace("width_m = 1.780", "width_m = -1.0");
        let e = CarModel::from_toml_str(&neg, "x").unwrap_err().to_string();
        assert!(e.contains("dimensions.width_m"), "{e}");
        let extra = good.replace("[dimensions]", "colour = \"red\"\n[dimensions]");
        let e = CarModel::from_toml_str(&extra, "x")
            .unwrap_err()
            .to_string();
        assert!(e.contains("colour"), "{e}");
        let e = resolve_car("no_such_car", Path::new("."))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("no_such_car") && e.contains("sedan_compact"),
            "{e}"
        );
        let e = resolve_car("nowhere/x.toml", Path::new("/nonexistent"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/nowhere/x.toml"), "{e}");
    }
}
