//! The `[servo]` section: the core's gains, limits, thresholds and timeouts, the same table
//! in a servo config and in a simulator scenario. Every field is optional (defaults from
//! `firmware_core::servo::ServoConfig::default()`); [`ServoToml::apply`] checks each range
//! once and converts units into the core's config, [`validate_core`] names the field of
//! what the core itself refuses.

use firmware_core::pbvs::{GainSchedule, VelocityLimits};
use firmware_core::servo::{ServoConfig, ServoConfigError};
use serde::{Deserialize, Serialize};
use shm_schemas::MAX_KEYPOINTS;

use crate::error::{finite_in, positive, seconds_to_ns, ConfigError};

/// Control mode of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize, Default)]
pub enum Mode {
    /// A free-flying camera driven by a full twist.
    #[serde(rename = "6dof")]
    SixDof,
    /// A quadcopter driven by (vx, vy, vz, yaw rate), its camera on a fixed mount.
    #[serde(rename = "4dof")]
    #[default]
    FourDof,
}

/// `[servo.adaptive_gain]`: ViSP's adaptive gain.
#[derive(Clone, Copy, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct AdaptiveGainToml {
    /// Gain at zero error, 1/s.
    pub at_zero: f64,
    /// Gain far from the goal, 1/s.
    pub at_infinity: f64,
    /// Slope at zero error.
    pub slope_at_zero: f64,
}

/// `[servo]`: the servo's configuration; every field optional, defaults from
/// `firmware_core::servo::ServoConfig::default()` unless stated.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ServoToml {
    /// Constant PBVS gain lambda, 1/s (default 0.5).
    pub gain: Option<f64>,
    /// Adaptive gain instead of `gain`.
    pub adaptive_gain: Option<AdaptiveGainToml>,
    /// Largest linear speed, m/s.
    pub max_linear_m_s: Option<f64>,
    /// Largest angular speed, rad/s.
    pub max_angular_rad_s: Option<f64>,
    /// Largest linear acceleration, m/s^2.
    pub max_linear_accel_m_s2: Option<f64>,
    /// Largest angular acceleration, rad/s^2.
    pub max_angular_accel_rad_s2: Option<f64>,
    /// Converged below this position error, metres.
    pub converged_position_m: Option<f64>,
    /// ... and this rotation (6dof) or yaw (4dof) error, degrees.
    pub converged_rotation_deg: Option<f64>,
    /// ... for this long, seconds.
    pub converged_dwell_s: Option<f64>,
    /// Sideways move of the stereo initialisation, metres.
    pub stereo_baseline_m: Option<f64>,
    /// Speed of that move, m/s.
    pub stereo_speed_m_s: Option<f64>,
    /// Still below this speed, m/s.
    pub still_speed_m_s: Option<f64>,
    /// Fewest usable keypoints to act on a frame.
    pub min_keypoints: Option<u32>,
    /// Keypoints below this confidence are ignored.
    pub min_confidence: Option<f32>,
    /// Frames older than this are stale, seconds.
    pub stale_timeout_s: Option<f64>,
    /// Longest stereo initialisation before it starts over, seconds.
    pub stereo_timeout_s: Option<f64>,
    /// Consecutive tracking failures before the reconstruction is dropped.
    pub max_tracking_failures: Option<u32>,
    /// The camera keeps this far outside the reconstructed car's footprint, metres.
    pub standoff_margin_m: Option<f64>,
    /// Below this body altitude above the take-off point the command never descends,
    /// metres (default 0.5; a large negative value turns the floor off).
    pub min_altitude_m: Option<f64>,
    /// Converged also below this fraction of the camera-car distance.
    pub converged_relative_position: Option<f64>,
    /// Longest flight on odometry alone without seeing the car, seconds.
    pub dead_reckoning_timeout_s: Option<f64>,
    /// The car counts as lost after this long unseen, seconds.
    pub search_after_s: Option<f64>,
    /// Keyframes and new map points take their pose from odometry (the map lives in the
    /// odometry frame).
    pub keyframes_on_odometry: Option<bool>,
}

impl ServoToml {
    /// Applies the fields that are set to `servo`, each checked for range and converted to
    /// the core's units (seconds to ns, degrees to radians). An error names the field
    /// `<section>.<key>` (`section` is `servo` in both a servo config and a scenario).
    pub fn apply(&self, servo: &mut ServoConfig, section: &str) -> Result<(), ConfigError> {
        let f = |key: &str| format!("{section}.{key}");
        let g = f;
        servo.gain = match (self.gain, self.adaptive_gain) {
            (Some(_), Some(_)) => {
                return Err(ConfigError::field(
                    g("adaptive_gain"),
                    format!(
                        "give either {} or {}, not both",
                        g("gain"),
                        g("adaptive_gain")
                    ),
                ))
            }
            (Some(l), None) => GainSchedule::Constant {
                lambda: positive(&g("gain"), l, "1/s")?,
            },
            (None, Some(a)) => GainSchedule::Adaptive {
                at_zero: positive(&g("adaptive_gain.at_zero"), a.at_zero, "1/s")?,
                at_infinity: finite_in(
                    &g("adaptive_gain.at_infinity"),
                    a.at_infinity,
                    1e-9,
                    a.at_zero,
                    "1/s (and at most at_zero)",
                )?,
                slope_at_zero: positive(&g("adaptive_gain.slope_at_zero"), a.slope_at_zero, "")?,
            },
            (None, None) => servo.gain,
        };
        let d = VelocityLimits::default();
        let limit = |key: &str, v: Option<f64>, default: f64, unit: &str| {
            positive(&g(key), v.unwrap_or(default), unit)
        };
        servo.limits = VelocityLimits {
            max_linear_m_s: limit(
                "max_linear_m_s",
                self.max_linear_m_s,
                d.max_linear_m_s,
                "m/s",
            )?,
            max_angular_rad_s: limit(
                "max_angular_rad_s",
                self.max_angular_rad_s,
                d.max_angular_rad_s,
                "rad/s",
            )?,
            max_linear_accel_m_s2: limit(
                "max_linear_accel_m_s2",
                self.max_linear_accel_m_s2,
                d.max_linear_accel_m_s2,
                "m/s^2",
            )?,
            max_angular_accel_rad_s2: limit(
                "max_angular_accel_rad_s2",
                self.max_angular_accel_rad_s2,
                d.max_angular_accel_rad_s2,
                "rad/s^2",
            )?,
        };
        if let Some(v) = self.stale_timeout_s {
            servo.stale_timeout_ns =
                seconds_to_ns(finite_in(&f("stale_timeout_s"), v, 0.001, 3600.0, "s")?);
        }
        if let Some(v) = self.min_keypoints {
            if !(4..=MAX_KEYPOINTS as u32).contains(&v) {
                return Err(ConfigError::field(
                    f("min_keypoints"),
                    format!("must be within [4, {MAX_KEYPOINTS}] (got {v})"),
                ));
            }
            servo.min_keypoints = v;
        }
        if let Some(v) = self.min_confidence {
            servo.min_confidence =
                finite_in(&f("min_confidence"), f64::from(v), 0.0, 1.0, "")? as f32;
        }
        if let Some(v) = self.stereo_baseline_m {
            servo.stereo_baseline_m = finite_in(&f("stereo_baseline_m"), v, 0.01, 10.0, "m")?;
        }
        if let Some(v) = self.stereo_speed_m_s {
            servo.stereo_speed_m_s = finite_in(&f("stereo_speed_m_s"), v, -10.0, 10.0, "m/s")?;
            if v == 0.0 {
                return Err(ConfigError::field(
                    f("stereo_speed_m_s"),
                    "must not be zero",
                ));
            }
        }
        if let Some(v) = self.still_speed_m_s {
            servo.still_speed_m_s = positive(&f("still_speed_m_s"), v, "m/s")?;
        }
        if let Some(v) = self.stereo_timeout_s {
            servo.stereo_timeout_ns =
                seconds_to_ns(finite_in(&f("stereo_timeout_s"), v, 0.1, 3600.0, "s")?);
        }
        if let Some(v) = self.converged_position_m {
            servo.converged_position_m = positive(&f("converged_position_m"), v, "m")?;
        }
        if let Some(v) = self.converged_rotation_deg {
            servo.converged_rotation_rad =
                positive(&f("converged_rotation_deg"), v, "degrees")?.to_radians();
        }
        if let Some(v) = self.converged_dwell_s {
            servo.converged_dwell_ns =
                seconds_to_ns(finite_in(&f("converged_dwell_s"), v, 0.0, 3600.0, "s")?);
        }
        if let Some(v) = self.max_tracking_failures {
            if v == 0 {
                return Err(ConfigError::field(
                    f("max_tracking_failures"),
                    "must be at least 1",
                ));
            }
            servo.max_tracking_failures = v;
        }
        if let Some(v) = self.min_altitude_m {
            servo.min_altitude_m = finite_in(&f("min_altitude_m"), v, -1.0e6, 1000.0, "m")?;
        }
        if let Some(v) = self.standoff_margin_m {
            servo.standoff_margin_m = finite_in(&f("standoff_margin_m"), v, 0.0, 100.0, "m")?;
        }
        if let Some(v) = self.converged_relative_position {
            servo.converged_relative_position =
                finite_in(&f("converged_relative_position"), v, 0.0, 0.5, "")?;
        }
        if let Some(v) = self.dead_reckoning_timeout_s {
            servo.dead_reckoning_timeout_ns = seconds_to_ns(positive(
                &f("dead_reckoning_timeout_s"),
                v.min(3600.0),
                "s",
            )?);
        }
        if let Some(v) = self.search_after_s {
            servo.search_after_ns =
                seconds_to_ns(positive(&f("search_after_s"), v.min(3600.0), "s")?);
        }
        if let Some(v) = self.keyframes_on_odometry {
            servo.reconstruction.keyframes_on_odometry = v;
        }
        Ok(())
    }
}

/// The core's own check of a filled-in configuration, its error naming the field: `mount`,
/// `control.mode`, `camera` or `<section>.<key>`.
pub fn validate_core(servo: &ServoConfig, section: &str) -> Result<(), ConfigError> {
    servo.validate().map_err(|e| match e {
        ServoConfigError::OutOfRange(name) => {
            ConfigError::field(format!("{section}.{name}"), "out of range")
        }
        ServoConfigError::BadMount => ConfigError::field("mount", e.to_string()),
        ServoConfigError::Control(_) => ConfigError::field("control.mode", e.to_string()),
        ServoConfigError::Intrinsics(_) => ConfigError::field("camera", e.to_string()),
        other => ConfigError::field(section, other.to_string()),
    })
}
