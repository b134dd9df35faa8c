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
//! The ten built-in cars (`cars/*.toml` in this crate, compiled in) are made by the
//! simulator's generator (`crossvs_world::cars::generate`) from the public mean car shape; a
//! test there checks that the files match it.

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
