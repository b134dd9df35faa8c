//! Car instances: 14 metric 3D keypoints per car, stored as TOML files.
//!
//! # The car frame
//! Every car file gives its keypoints in metres in the car's own frame:
//! - origin on the ground plane, straight below the centroid of the four wheel centres;
//! - x forward (towards the headlights), y to the car's left, z up (FLU).
//!
//! # The file format
//! ```toml
//! name = "sedan_compact"           # unique name, [a-z0-9_]+
//! class = "sedan"                  # free text
//! description = "..."              # optional, free text
//!
//! [dimensions]                     # metres; informational except as noted
//! length_m = 4.63                  # bumper to bumper
//! width_m = 1.78                   # body, mirrors excluded
//! height_m = 1.44                  # ground to roof
//! wheelbase_m = 2.70
//! track_m = 1.53                   # between the left and right wheel centres
//! wheel_radius_m = 0.32
//!
//! [keypoints]                      # all 14, metres, car frame
//! L_F_WheelCenter = [1.35, 0.765, 0.32]
//! # ... the other 13 names of `firmware_core::category::CAR_KEYPOINT_NAMES`
//! ```
//!
//! The ten built-in cars (`cars/*.toml` in this crate, compiled into the binary) are made by
//! [`generate`] from the public mean car shape: per-axis scaling to each car's dimensions
//! plus per-part offsets ([`CarSpec`]). A test checks that the files match the generator.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use firmware_core::alignment::canonical_alignment;
use firmware_core::category::{KeypointSet, CAR, CAR_KEYPOINT_NAMES, EMPTY_KEYPOINT_SET};
use firmware_core::nalgebra::{Point3, Vector3};
use serde::Deserialize;

/// Number of car keypoints.
pub const CAR_KEYPOINTS: usize = 14;

/// Overall dimensions of a car, metres.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct CarDimensions {
    /// Bumper to bumper, metres.
    pub length_m: f64,
    /// Body width without mirrors, metres.
    pub width_m: f64,
    /// Ground to roof, metres.
    pub height_m: f64,
    /// Front axle to rear axle, metres.
    pub wheelbase_m: f64,
    /// Left to right wheel centre, metres.
    pub track_m: f64,
    /// Wheel radius (height of the wheel centres above the ground), metres.
    pub wheel_radius_m: f64,
}

/// One car instance.
#[derive(Clone, Debug, PartialEq)]
pub struct CarModel {
    /// Unique name.
    pub name: String,
    /// Body class (hatchback, sedan, SUV, ...).
    pub class: String,
    /// Free text.
    pub description: String,
    /// Overall dimensions.
    pub dimensions: CarDimensions,
    /// The 14 keypoints in the car frame (x forward, y left, z up, origin on the ground below
    /// the wheel centroid), metres, in the order of `CAR_KEYPOINT_NAMES`.
    pub keypoints: [Point3<f64>; CAR_KEYPOINTS],
}

/// Why a car could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum CarError {
    /// The file could not be read.
    #[error("cannot read car file {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The TOML is malformed or has unknown or missing fields.
    #[error("car file {origin}: {message}")]
    Parse {
        /// File path or built-in name.
        origin: String,
        /// What the parser said.
        message: String,
    },
    /// A keypoint name is not one of the 14 car keypoints.
    #[error("car file {origin}: unknown keypoint `keypoints.{name}` (expected one of {expected})")]
    UnknownKeypoint {
        /// File path or built-in name.
        origin: String,
        /// The unknown name.
        name: String,
        /// The names accepted.
        expected: String,
    },
    /// A keypoint is missing.
    #[error("car file {origin}: missing keypoint `keypoints.{name}`")]
    MissingKeypoint {
        /// File path or built-in name.
        origin: String,
        /// The missing name.
        name: &'static str,
    },
    /// A number is not finite or out of range.
    #[error("car file {origin}: `{field}` {problem}")]
    BadValue {
        /// File path or built-in name.
        origin: String,
        /// The field.
        field: String,
        /// What is wrong with it.
        problem: &'static str,
    },
    /// The keypoints cannot be aligned by the car category's protocol.
    #[error("car file {origin}: the wheel centres cannot define the canonical frame: {source}")]
    NotAlignable {
        /// File path or built-in name.
        origin: String,
        /// The alignment error.
        source: firmware_core::alignment::AlignmentError,
    },
    /// No built-in car has this name.
    #[error("no built-in car named `{name}` (built-in: {available})")]
    UnknownBuiltin {
        /// The name asked for.
        name: String,
        /// The names available.
        available: String,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CarFile {
    name: String,
    class: String,
    #[serde(default)]
    description: String,
    dimensions: CarDimensions,
    keypoints: BTreeMap<String, [f64; 3]>,
}

impl CarModel {
    /// Parses a car from TOML text; `origin` names it in errors (a path or a built-in name).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, CarError> {
        let file: CarFile = toml::from_str(text).map_err(|e| CarError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        let bad = |field: String, problem: &'static str| CarError::BadValue {
            origin: origin.to_string(),
            field,
            problem,
        };
        if file.name.is_empty()
            || !file
                .name
                .chars()
                .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
        {
            return Err(bad(
                "name".into(),
                "must be non-empty and use only [a-z0-9_]",
            ));
        }
        let d = file.dimensions;
        for (field, v) in [
            ("length_m", d.length_m),
            ("width_m", d.width_m),
            ("height_m", d.height_m),
            ("wheelbase_m", d.wheelbase_m),
            ("track_m", d.track_m),
            ("wheel_radius_m", d.wheel_radius_m),
        ] {
            if !(v.is_finite() && v > 0.0 && v < 100.0) {
                return Err(bad(
                    format!("dimensions.{field}"),
                    "must be finite, positive and below 100 m",
                ));
            }
        }
        for name in file.keypoints.keys() {
            if !CAR_KEYPOINT_NAMES.contains(&name.as_str()) {
                return Err(CarError::UnknownKeypoint {
                    origin: origin.to_string(),
                    name: name.clone(),
                    expected: CAR_KEYPOINT_NAMES.join(", "),
                });
            }
        }
        let mut keypoints = [Point3::origin(); CAR_KEYPOINTS];
        for (slot, name) in keypoints.iter_mut().zip(CAR_KEYPOINT_NAMES.iter()) {
            let p = file.keypoints.get(*name).ok_or(CarError::MissingKeypoint {
                origin: origin.to_string(),
                name,
            })?;
            if !p.iter().all(|v| v.is_finite() && v.abs() < 100.0) {
                return Err(bad(
                    format!("keypoints.{name}"),
                    "must be three finite coordinates within 100 m",
                ));
            }
            *slot = Point3::new(p[0], p[1], p[2]);
        }
        let model = Self {
            name: file.name,
            class: file.class,
            description: file.description,
            dimensions: d,
            keypoints,
        };
        canonical_alignment(&model.keypoint_set(), &CAR.canonical).map_err(|source| {
            CarError::NotAlignable {
                origin: origin.to_string(),
                source,
            }
        })?;
        Ok(model)
    }

    /// Loads a car file.
    pub fn load(path: &Path) -> Result<Self, CarError> {
        let text = std::fs::read_to_string(path).map_err(|source| CarError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// The keypoints as the core's [`KeypointSet`] (14 slots filled), in the car frame.
    pub fn keypoint_set(&self) -> KeypointSet {
        let mut set = EMPTY_KEYPOINT_SET;
        for (slot, p) in set.iter_mut().zip(self.keypoints.iter()) {
            *slot = Some(*p);
        }
        set
    }

    /// Centroid of the 14 keypoints, car frame (the default point views look at).
    pub fn centroid(&self) -> Point3<f64> {
        let sum: Vector3<f64> = self.keypoints.iter().map(|p| p.coords).sum();
        Point3::from(sum / CAR_KEYPOINTS as f64)
    }

    /// Centroid of the four wheel centres, car frame (the canonical origin).
    pub fn wheel_centroid(&self) -> Point3<f64> {
        let sum: Vector3<f64> = self.keypoints.iter().take(4).map(|p| p.coords).sum();
        Point3::from(sum / 4.0)
    }

    /// The car as a TOML car file.
    pub fn to_toml(&self) -> String {
        let d = &self.dimensions;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# crossvs car file. Keypoints in metres in the car frame: origin on the ground\n\
             # below the centroid of the four wheel centres, x forward, y left, z up."
        );
        let _ = writeln!(s, "name = \"{}\"", self.name);
        let _ = writeln!(s, "class = \"{}\"", self.class);
        let _ = writeln!(s, "description = \"{}\"", self.description);
        let _ = writeln!(s, "\n[dimensions]");
        let _ = writeln!(s, "length_m = {}", fmt_m(d.length_m));
        let _ = writeln!(s, "width_m = {}", fmt_m(d.width_m));
        let _ = writeln!(s, "height_m = {}", fmt_m(d.height_m));
        let _ = writeln!(s, "wheelbase_m = {}", fmt_m(d.wheelbase_m));
        let _ = writeln!(s, "track_m = {}", fmt_m(d.track_m));
        let _ = writeln!(s, "wheel_radius_m = {}", fmt_m(d.wheel_radius_m));
        let _ = writeln!(s, "\n[keypoints]");
        for (name, p) in CAR_KEYPOINT_NAMES.iter().zip(self.keypoints.iter()) {
            let _ = writeln!(
                s,
                "{name} = [{}, {}, {}]",
                fmt_m(p.x),
                fmt_m(p.y),
                fmt_m(p.z)
            );
        }
        s
    }
}

fn fmt_m(v: f64) -> String {
    let s = format!("{v:.3}");
    if s == "-0.000" {
        "0.000".to_string()
    } else {
        s
    }
}

/// The built-in car files, compiled in: `(file name, TOML text)`.
pub const BUILTIN_CAR_FILES: [(&str, &str); 10] = [
    ("city_car.toml", include_str!("../cars/city_car.toml")),
    ("hatchback.toml", include_str!("../cars/hatchback.toml")),
    (
        "sedan_compact.toml",
        include_str!("../cars/sedan_compact.toml"),
    ),
    ("sedan_large.toml", include_str!("../cars/sedan_large.toml")),
    ("estate.toml", include_str!("../cars/estate.toml")),
    ("coupe.toml", include_str!("../cars/coupe.toml")),
    ("suv_compact.toml", include_str!("../cars/suv_compact.toml")),
    ("suv_large.toml", include_str!("../cars/suv_large.toml")),
    ("van.toml", include_str!("../cars/van.toml")),
    ("pickup.toml", include_str!("../cars/pickup.toml")),
];

/// The ten built-in cars, in the order of [`BUILTIN_CAR_FILES`].
pub fn builtin_cars() -> Result<Vec<CarModel>, CarError> {
    BUILTIN_CAR_FILES
        .iter()
        .map(|(file, text)| CarModel::from_toml_str(text, &format!("built-in {file}")))
        .collect()
}

/// A built-in car by name (e.g. `"sedan_compact"`).
pub fn builtin_car(name: &str) -> Result<CarModel, CarError> {
    let cars = builtin_cars()?;
    let available = cars
        .iter()
        .map(|c| c.name.as_str())
        .collect::<Vec<_>>()
        .join(", ");
    cars.into_iter()
        .find(|c| c.name == name)
        .ok_or(CarError::UnknownBuiltin {
            name: name.to_string(),
            available,
        })
}

/// Resolves a car reference: a bare name (no `/`, no `.toml`) is a built-in car; anything
/// else is a path, relative to `base_dir` when not absolute.
pub fn resolve_car(reference: &str, base_dir: &Path) -> Result<CarModel, CarError> {
    let is_path = reference.contains('/') || reference.ends_with(".toml");
    if is_path {
        let p = Path::new(reference);
        let full = if p.is_absolute() {
            p.to_path_buf()
        } else {
            base_dir.join(p)
        };
        CarModel::load(&full)
    } else {
        builtin_car(reference)
    }
}

// ---------------------------------------------------------------------------------------------
// The generator.

/// The public mean car shape (`car-keypoints.md`), arbitrary units, axes: +x to the car's
/// left, -y to the front, +z up.
pub const MEAN_SHAPE: [[f64; 3]; CAR_KEYPOINTS] = [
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
/// `targets/sim/cars/` come from this).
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
