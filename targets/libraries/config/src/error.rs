//! The one error type of every file format, and the range checks that fill it: each error
//! names the offending field by its dotted path (`servo.min_keypoints`, `camera.fx`, ...).

use std::path::PathBuf;

use firmware_core::nalgebra::{Quaternion, UnitQuaternion};

use crate::cars::CarError;

/// Why a file was rejected.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// A file could not be read or written.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// TOML or JSON syntax, an unknown, missing or mistyped field (the parser's message
    /// names it).
    #[error("{origin}: {message}")]
    Parse {
        /// The file.
        origin: String,
        /// The parser's message.
        message: String,
    },
    /// A field has a bad value.
    #[error("field `{field}`: {message}")]
    Field {
        /// Dotted path, e.g. `servo.min_keypoints`.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// A car could not be loaded.
    #[error("field `{field}`: {source}")]
    Car {
        /// `source.car` or `target.car`.
        field: String,
        /// The car error.
        source: CarError,
    },
}

impl ConfigError {
    /// A bad value of `field`.
    pub fn field(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Field {
            field: field.into(),
            message: message.into(),
        }
    }

    /// A car reference `field` that could not be loaded.
    pub fn car(field: impl Into<String>, source: CarError) -> Self {
        Self::Car {
            field: field.into(),
            source,
        }
    }

    /// The dotted name of the offending field, when the error is about one field.
    pub fn field_name(&self) -> Option<&str> {
        match self {
            Self::Field { field, .. } | Self::Car { field, .. } => Some(field),
            _ => None,
        }
    }
}

/// `v` when it is finite and within `[lo, hi]`, else the message saying so.
pub fn check_within(v: f64, lo: f64, hi: f64, unit: &str) -> Result<f64, String> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(v)
    } else {
        Err(format!("must be within [{lo}, {hi}] {unit} (got {v})"))
    }
}

/// `v` when it is finite and positive, else the message saying so.
pub fn check_positive(v: f64, unit: &str) -> Result<f64, String> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(format!("must be finite and positive, {unit} (got {v})"))
    }
}

/// Seconds (already validated) to whole nanoseconds: files hold seconds, the core ns.
pub fn seconds_to_ns(s: f64) -> u64 {
    (s * 1e9).round() as u64
}

/// [`check_within`], the error naming `field`.
pub fn finite_in(field: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<f64, ConfigError> {
    check_within(v, lo, hi, unit).map_err(|m| ConfigError::field(field, m))
}

/// [`check_positive`], the error naming `field`.
pub fn positive(field: &str, v: f64, unit: &str) -> Result<f64, ConfigError> {
    check_positive(v, unit).map_err(|m| ConfigError::field(field, m))
}

/// Three finite numbers, the error naming `field[i]`.
pub fn finite3(field: &str, v: [f64; 3]) -> Result<[f64; 3], ConfigError> {
    match v.iter().position(|x| !x.is_finite()) {
        None => Ok(v),
        Some(i) => Err(ConfigError::field(
            format!("{field}[{i}]"),
            "must be finite",
        )),
    }
}

/// A unit quaternion w, x, y, z (norm within 1e-6 of 1), the error naming `field`.
pub fn unit_quaternion(field: &str, q: [f64; 4]) -> Result<UnitQuaternion<f64>, ConfigError> {
    let quat = Quaternion::new(q[0], q[1], q[2], q[3]);
    let n = quat.norm();
    if !q.iter().all(|v| v.is_finite()) || (n - 1.0).abs() > 1e-6 {
        return Err(ConfigError::field(
            field,
            format!("must be a unit quaternion w, x, y, z (norm {n})"),
        ));
    }
    Ok(UnitQuaternion::from_quaternion(quat))
}
