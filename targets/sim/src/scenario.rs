//! Scenario files (TOML): what one servo run simulates. The format is documented field by
//! field in the crate's README; [`ScenarioFile`] mirrors it, [`ScenarioFile::resolve`]
//! validates it (errors name the field) and turns it into a ready-to-run [`Scenario`].

use std::path::{Path, PathBuf};

use firmware_core::camera::{CameraIntrinsics, Distortion};
use firmware_core::geometry::Pose;
use firmware_core::nalgebra::{Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use firmware_core::pbvs::{GainSchedule, VelocityLimits};
use firmware_core::servo::{ControlMode, ServoConfig, ServoConfigError};
use serde::{Deserialize, Serialize};
use shm_schemas::MAX_KEYPOINTS;

use crate::cars::{resolve_car, CarError, CarModel};
use crate::vehicle::{
    camera_heading, camera_pitch_down_deg, camera_roll_deg, forward_camera_mount, FreeCamera,
    Quadcopter, Vehicle,
};
use crate::world::{look_at, spherical_position, ConfidenceRange, KeypointCamera, PlacedCar};

/// Why a scenario was rejected. Every variant names the offending field.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("cannot read scenario {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// TOML syntax, an unknown field, a missing field or a wrong type (the parser's message
    /// names the field).
    #[error("scenario {origin}: {message}")]
    Parse {
        /// The file.
        origin: String,
        /// The parser's message.
        message: String,
    },
    /// A field has a bad value.
    #[error("scenario field `{field}`: {message}")]
    Field {
        /// Dotted path of the field, e.g. `camera.noise_px`.
        field: String,
        /// What is wrong.
        message: String,
    },
    /// A car could not be loaded.
    #[error("scenario field `{field}`: {source}")]
    Car {
        /// `source.car` or `target.car`.
        field: &'static str,
        /// The car error.
        source: CarError,
    },
}

impl ScenarioError {
    fn field(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Field {
            field: field.into(),
            message: message.into(),
        }
    }

    /// The dotted name of the offending field, when the error is about one field.
    pub fn field_name(&self) -> Option<&str> {
        match self {
            Self::Field { field, .. } => Some(field),
            Self::Car { field, .. } => Some(field),
            _ => None,
        }
    }
}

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

/// A viewpoint w.r.t. a car, in one of three forms (all in the car frame, metres/degrees):
/// - `azimuth_deg`, `elevation_deg`, `distance_m` (and optionally `look_at_m`, default the
///   keypoint centroid): on a sphere around the look-at point, looking at it, no roll;
/// - `position_m` and `look_at_m`: looking from a point at a point, no roll;
/// - `position_m` and `orientation_wxyz`: a full pose (`car_from_camera` rotation, camera
///   axes x right, y down, z optical axis).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ViewToml {
    /// Azimuth about the car's +z from its +x (0 = front, 90 = left, 180 = back), degrees.
    pub azimuth_deg: Option<f64>,
    /// Elevation above the look-at point, degrees.
    pub elevation_deg: Option<f64>,
    /// Distance from the look-at point, metres.
    pub distance_m: Option<f64>,
    /// The point looked at, car frame, metres.
    pub look_at_m: Option<[f64; 3]>,
    /// Camera centre, car frame, metres.
    pub position_m: Option<[f64; 3]>,
    /// Camera orientation (`car_from_camera`), unit quaternion w, x, y, z.
    pub orientation_wxyz: Option<[f64; 4]>,
}

impl ViewToml {
    /// A spherical view looking at the car's keypoint centroid.
    pub fn spherical(azimuth_deg: f64, elevation_deg: f64, distance_m: f64) -> Self {
        Self {
            azimuth_deg: Some(azimuth_deg),
            elevation_deg: Some(elevation_deg),
            distance_m: Some(distance_m),
            ..Self::default()
        }
    }

    /// `car_from_camera` for this view of `car`; `section` names the table in errors.
    pub fn resolve(&self, car: &CarModel, section: &str) -> Result<Pose, ScenarioError> {
        let f = |name: &str| format!("{section}.{name}");
        let finite3 = |v: [f64; 3], name: &str| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(Point3::new(v[0], v[1], v[2]))
            } else {
                Err(ScenarioError::field(
                    f(name),
                    "must be three finite numbers",
                ))
            }
        };
        let look = match self.look_at_m {
            Some(v) => finite3(v, "look_at_m")?,
            None => car.centroid(),
        };
        let spherical = [self.azimuth_deg, self.elevation_deg, self.distance_m];
        let any_spherical = spherical.iter().any(Option::is_some);
        let pose = if any_spherical {
            if self.position_m.is_some() || self.orientation_wxyz.is_some() {
                return Err(ScenarioError::field(
                    f("position_m"),
                    "give either azimuth_deg/elevation_deg/distance_m or position_m, not both",
                ));
            }
            let names = ["azimuth_deg", "elevation_deg", "distance_m"];
            let mut vals = [0.0; 3];
            for ((v, name), out) in spherical.iter().zip(names).zip(vals.iter_mut()) {
                *out = v.ok_or_else(|| {
                    ScenarioError::field(f(name), "missing (a spherical view needs azimuth_deg, elevation_deg and distance_m)")
                })?;
                if !out.is_finite() {
                    return Err(ScenarioError::field(f(name), "must be finite"));
                }
            }
            let [az, el, d] = vals;
            if !(-89.0..=89.0).contains(&el) {
                return Err(ScenarioError::field(
                    f("elevation_deg"),
                    format!("must be within [-89, 89] degrees (got {el})"),
                ));
            }
            if !(d > 0.0 && d <= 1000.0) {
                return Err(ScenarioError::field(
                    f("distance_m"),
                    format!("must be in (0, 1000] metres (got {d})"),
                ));
            }
            let position = spherical_position(&look, az, el, d);
            look_at(&position, &look)
                .map_err(|e| ScenarioError::field(f("distance_m"), e.to_string()))?
        } else {
            let position = finite3(
                self.position_m.ok_or_else(|| {
                    ScenarioError::field(
                        f("position_m"),
                        "missing: give azimuth_deg/elevation_deg/distance_m, or position_m with look_at_m or orientation_wxyz",
                    )
                })?,
                "position_m",
            )?;
            match (self.orientation_wxyz, self.look_at_m) {
                (Some(_), Some(_)) => {
                    return Err(ScenarioError::field(
                        f("orientation_wxyz"),
                        "give either orientation_wxyz or look_at_m, not both",
                    ));
                }
                (Some(q), None) => {
                    let quat = Quaternion::new(q[0], q[1], q[2], q[3]);
                    let n = quat.norm();
                    if !q.iter().all(|v| v.is_finite()) || (n - 1.0).abs() > 1e-6 {
                        return Err(ScenarioError::field(
                            f("orientation_wxyz"),
                            format!("must be a unit quaternion w, x, y, z (norm {n})"),
                        ));
                    }
                    Pose::from_parts(
                        Translation3::from(position.coords),
                        UnitQuaternion::from_quaternion(quat),
                    )
                }
                (None, _) => look_at(&position, &look)
                    .map_err(|e| ScenarioError::field(f("look_at_m"), e.to_string()))?,
            }
        };
        Ok(pose)
    }
}

/// `[source]`: the car whose desired view is given.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SourceToml {
    /// A built-in car name or a car file path (relative to the scenario file).
    pub car: String,
}

/// `[target]`: the car to servo on, and where it stands in the world.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TargetToml {
    /// A built-in car name or a car file path (relative to the scenario file).
    pub car: String,
    /// Car frame origin in the world, metres (default the world origin).
    #[serde(default)]
    pub position_m: [f64; 3],
    /// Heading of the car about world +z, degrees (default 0).
    #[serde(default)]
    pub yaw_deg: f64,
}

/// `[camera.intrinsics]`: a preset, optionally with fields overridden.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields)]
pub struct IntrinsicsToml {
    /// `"bebop2"` (default, 856 x 480) or `"bebop1"` (640 x 368).
    pub preset: Option<String>,
    /// Focal length u, pixels.
    pub fx: Option<f64>,
    /// Focal length v, pixels.
    pub fy: Option<f64>,
    /// Principal point u, pixels.
    pub cx: Option<f64>,
    /// Principal point v, pixels.
    pub cy: Option<f64>,
    /// Image width, pixels.
    pub width_px: Option<u32>,
    /// Image height, pixels.
    pub height_px: Option<u32>,
    /// plumb_bob coefficients `[k1, k2, p1, p2, k3]`.
    pub distortion: Option<[f64; 5]>,
}

impl IntrinsicsToml {
    /// The intrinsics described.
    pub fn resolve(&self) -> Result<CameraIntrinsics, ScenarioError> {
        let mut k = match self.preset.as_deref() {
            None | Some("bebop2") => CameraIntrinsics::bebop2(),
            Some("bebop1") => CameraIntrinsics::bebop1(),
            Some(other) => {
                return Err(ScenarioError::field(
                    "camera.intrinsics.preset",
                    format!("unknown preset `{other}` (known: bebop2, bebop1)"),
                ))
            }
        };
        k.fx = self.fx.unwrap_or(k.fx);
        k.fy = self.fy.unwrap_or(k.fy);
        k.cx = self.cx.unwrap_or(k.cx);
        k.cy = self.cy.unwrap_or(k.cy);
        k.width_px = self.width_px.unwrap_or(k.width_px);
        k.height_px = self.height_px.unwrap_or(k.height_px);
        if let Some([k1, k2, p1, p2, k3]) = self.distortion {
            k.distortion = Distortion { k1, k2, p1, p2, k3 };
        }
        k.validate().map_err(|e| {
            let field = match e {
                firmware_core::camera::IntrinsicsError::BadFocalLength => "camera.intrinsics.fx",
                firmware_core::camera::IntrinsicsError::NonFinite => "camera.intrinsics.cx",
                firmware_core::camera::IntrinsicsError::EmptyImage => "camera.intrinsics.width_px",
            };
            ScenarioError::field(field, e.to_string())
        })?;
        Ok(k)
    }
}

fn default_confidence() -> f32 {
    1.0
}

/// `[camera]`: the synthetic keypoint detector.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CameraToml {
    /// Intrinsics (default the Bebop 2 preset).
    #[serde(default)]
    pub intrinsics: IntrinsicsToml,
    /// Gaussian pixel noise, standard deviation per axis, pixels (default 0).
    #[serde(default)]
    pub noise_px: f64,
    /// Keypoint frames per second (default: the tick rate).
    pub frame_rate_hz: Option<f64>,
    /// Capture-to-publish latency stamped into the frames, milliseconds (default 0).
    #[serde(default)]
    pub latency_ms: f64,
    /// Hide keypoints whose outward normal faces away from the camera (default false).
    #[serde(default)]
    pub self_occlusion: bool,
    /// Probability that a keypoint is replaced by a random pixel (default 0).
    #[serde(default)]
    pub outlier_probability: f64,
    /// Probability that a visible keypoint is not reported (default 0).
    #[serde(default)]
    pub dropout_probability: f64,
    /// Lowest keypoint confidence (default 1).
    #[serde(default = "default_confidence")]
    pub confidence_min: f32,
    /// Highest keypoint confidence (default 1).
    #[serde(default = "default_confidence")]
    pub confidence_max: f32,
}

impl Default for CameraToml {
    fn default() -> Self {
        Self {
            intrinsics: IntrinsicsToml::default(),
            noise_px: 0.0,
            frame_rate_hz: None,
            latency_ms: 0.0,
            self_occlusion: false,
            outlier_probability: 0.0,
            dropout_probability: 0.0,
            confidence_min: 1.0,
            confidence_max: 1.0,
        }
    }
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
    /// Applies the fields that are set to `servo`, each checked for range. An error names
    /// the field `<section>.<key>`: gains and limits under `gains_section`, the rest under
    /// `servo_section` (a scenario keeps both in `[servo]`; crossvs-servo's config has its
    /// gains and limits in `[control]`).
    pub fn apply(
        &self,
        servo: &mut ServoConfig,
        gains_section: &str,
        servo_section: &str,
    ) -> Result<(), ScenarioError> {
        let g = |key: &str| format!("{gains_section}.{key}");
        let f = |key: &str| format!("{servo_section}.{key}");
        servo.gain = match (self.gain, self.adaptive_gain) {
            (Some(_), Some(_)) => {
                return Err(ScenarioError::field(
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
                return Err(ScenarioError::field(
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
                return Err(ScenarioError::field(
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
                return Err(ScenarioError::field(
                    f("max_tracking_failures"),
                    "must be at least 1",
                ));
            }
            servo.max_tracking_failures = v;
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

fn default_time_constant() -> f64 {
    0.3
}

fn default_offset() -> [f64; 3] {
    [0.1, 0.0, 0.0]
}

/// `[vehicle]`: the quadcopter (4dof mode only).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleToml {
    /// Time constant of the velocity response, seconds (default 0.3).
    #[serde(default = "default_time_constant")]
    pub time_constant_s: f64,
    /// Downward tilt of the camera, degrees; default: the desired view's camera pitch, so
    /// the desired view is reachable.
    pub camera_tilt_deg: Option<f64>,
    /// Camera centre in the body frame (FLU), metres (default [0.1, 0, 0]).
    #[serde(default = "default_offset")]
    pub camera_offset_m: [f64; 3],
}

impl Default for VehicleToml {
    fn default() -> Self {
        Self {
            time_constant_s: default_time_constant(),
            camera_tilt_deg: None,
            camera_offset_m: default_offset(),
        }
    }
}

/// `[[disturbance]]`: at a time, the vehicle is turned and pushed (a gust, a pilot's
/// input): odometry sees it, the servo must recover from it.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct DisturbanceToml {
    /// When, seconds from the start.
    pub at_s: f64,
    /// Turn about world +z, degrees (positive: anticlockwise seen from above).
    #[serde(default)]
    pub yaw_deg: f64,
    /// Push, metres in the world frame.
    #[serde(default)]
    pub move_m: [f64; 3],
}

/// A validated disturbance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Disturbance {
    /// Tick at which it happens.
    pub tick: u64,
    /// Turn about world +z, radians.
    pub yaw_rad: f64,
    /// Push in the world frame, metres.
    pub move_m: Vector3<f64>,
}

fn default_tick_rate() -> f64 {
    30.0
}
fn default_duration() -> f64 {
    60.0
}
fn default_true() -> bool {
    true
}

/// A scenario file, as written.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    /// Free text, shown in the result (default: the file name).
    #[serde(default)]
    pub name: String,
    /// Seed of every random draw (default 0).
    #[serde(default)]
    pub seed: u64,
    /// `"6dof"` or `"4dof"` (default 4dof).
    #[serde(default)]
    pub mode: Mode,
    /// Servo ticks per second (default 30).
    #[serde(default = "default_tick_rate")]
    pub tick_rate_hz: f64,
    /// Longest simulated time, seconds (default 60).
    #[serde(default = "default_duration")]
    pub duration_s: f64,
    /// End the run once the servo has reported Converged (default true) ...
    #[serde(default = "default_true")]
    pub stop_on_converged: bool,
    /// ... and this much longer, seconds, servoing on (default 0).
    #[serde(default)]
    pub settle_after_converged_s: f64,
    /// The source car.
    pub source: SourceToml,
    /// The target car.
    pub target: TargetToml,
    /// The desired view w.r.t. the source car.
    pub desired: ViewToml,
    /// The initial camera pose w.r.t. the target car.
    pub initial: ViewToml,
    /// The keypoint detector.
    #[serde(default)]
    pub camera: CameraToml,
    /// The servo's configuration.
    #[serde(default)]
    pub servo: ServoToml,
    /// The quadcopter.
    #[serde(default)]
    pub vehicle: VehicleToml,
    /// Disturbances during the run (default none).
    #[serde(default, rename = "disturbance", skip_serializing_if = "Vec::is_empty")]
    pub disturbances: Vec<DisturbanceToml>,
}

/// A validated scenario, ready to run.
#[derive(Clone, Debug)]
pub struct Scenario {
    /// Name for reports.
    pub name: String,
    /// Seed of every random draw.
    pub seed: u64,
    /// 6dof or 4dof.
    pub mode: Mode,
    /// Tick period, nanoseconds.
    pub tick_period_ns: u64,
    /// Ticks at most.
    pub max_ticks: u64,
    /// A keypoint frame every this many ticks.
    pub frame_every_ticks: u64,
    /// Capture-to-publish latency, nanoseconds.
    pub latency_ns: u64,
    /// End on Converged ...
    pub stop_on_converged: bool,
    /// ... after this many more ticks.
    pub settle_ticks: u64,
    /// The source car (its own frame).
    pub source: CarModel,
    /// The target car in the world.
    pub target: PlacedCar,
    /// The desired view: maps desired-camera coordinates into the source car's frame.
    pub source_from_desired_camera: Pose,
    /// The initial camera pose asked for, in the world.
    pub requested_initial_world_from_camera: Pose,
    /// The vehicle at its initial state.
    pub vehicle: Vehicle,
    /// The keypoint detector.
    pub camera: KeypointCamera,
    /// The servo's configuration (mount and mode set from the vehicle).
    pub servo: ServoConfig,
    /// Downward camera tilt of the 4-DOF mount, degrees (None in 6dof).
    pub camera_tilt_deg: Option<f64>,
    /// Disturbances, in time order.
    pub disturbances: Vec<Disturbance>,
}

/// `v` when it is finite and within `[lo, hi]`, else the message saying so (shared by every
/// TOML front end that fills the servo's configuration).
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

/// Seconds (already validated) to whole nanoseconds.
pub fn seconds_to_ns(s: f64) -> u64 {
    (s * 1e9).round() as u64
}

fn finite_in(field: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<f64, ScenarioError> {
    check_within(v, lo, hi, unit).map_err(|m| ScenarioError::field(field, m))
}

fn positive(field: &str, v: f64, unit: &str) -> Result<f64, ScenarioError> {
    check_positive(v, unit).map_err(|m| ScenarioError::field(field, m))
}

impl ScenarioFile {
    /// Parses TOML text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ScenarioError> {
        toml::from_str(text).map_err(|e| ScenarioError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })
    }

    /// Reads and parses a scenario file.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut file = Self::from_toml_str(&text, &path.display().to_string())?;
        if file.name.is_empty() {
            file.name = path
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
        }
        Ok(file)
    }

    /// Validates the scenario and loads its cars (paths relative to `base_dir`).
    pub fn resolve(&self, base_dir: &Path) -> Result<Scenario, ScenarioError> {
        let source =
            resolve_car(&self.source.car, base_dir).map_err(|source| ScenarioError::Car {
                field: "source.car",
                source,
            })?;
        let target =
            resolve_car(&self.target.car, base_dir).map_err(|source| ScenarioError::Car {
                field: "target.car",
                source,
            })?;
        self.resolve_with_cars(source, target)
    }

    /// Validates the scenario with the cars given (`source.car` and `target.car` ignored).
    pub fn resolve_with_cars(
        &self,
        source: CarModel,
        target_model: CarModel,
    ) -> Result<Scenario, ScenarioError> {
        let tick_rate = finite_in("tick_rate_hz", self.tick_rate_hz, 1.0, 1000.0, "Hz")?;
        let duration = finite_in("duration_s", self.duration_s, 0.0, 3600.0, "s")?;
        let tick_period_ns = seconds_to_ns(1.0 / tick_rate);
        let max_ticks = (duration * tick_rate).round() as u64;

        // camera
        let c = &self.camera;
        let intrinsics = c.intrinsics.resolve()?;
        let noise_px = finite_in("camera.noise_px", c.noise_px, 0.0, 100.0, "px")?;
        let frame_rate = match c.frame_rate_hz {
            Some(r) => finite_in(
                "camera.frame_rate_hz",
                r,
                0.1,
                tick_rate,
                "Hz (at most the tick rate)",
            )?,
            None => tick_rate,
        };
        let frame_every_ticks = (tick_rate / frame_rate).round().max(1.0) as u64;
        let latency_ms = finite_in("camera.latency_ms", c.latency_ms, 0.0, 10_000.0, "ms")?;
        let outlier = finite_in(
            "camera.outlier_probability",
            c.outlier_probability,
            0.0,
            1.0,
            "",
        )?;
        let dropout = finite_in(
            "camera.dropout_probability",
            c.dropout_probability,
            0.0,
            1.0,
            "",
        )?;
        let cmin = finite_in(
            "camera.confidence_min",
            c.confidence_min as f64,
            0.0,
            1.0,
            "",
        )? as f32;
        let cmax = finite_in(
            "camera.confidence_max",
            c.confidence_max as f64,
            cmin as f64,
            1.0,
            "(and at least confidence_min)",
        )? as f32;
        let camera = KeypointCamera {
            intrinsics,
            noise_px,
            self_occlusion: c.self_occlusion,
            outlier_probability: outlier,
            dropout_probability: dropout,
            confidence: ConfidenceRange {
                min: cmin,
                max: cmax,
            },
            camera_id: 0,
        };

        // cars and views
        for (i, v) in self.target.position_m.iter().enumerate() {
            if !v.is_finite() {
                return Err(ScenarioError::field(
                    format!("target.position_m[{i}]"),
                    "must be finite",
                ));
            }
        }
        let yaw = finite_in(
            "target.yaw_deg",
            self.target.yaw_deg,
            -360.0,
            360.0,
            "degrees",
        )?;
        let target = PlacedCar::on_ground(target_model, self.target.position_m, yaw);
        let source_from_desired_camera = self.desired.resolve(&source, "desired")?;
        let target_from_initial = self.initial.resolve(&target.model, "initial")?;
        let requested_initial = target.world_from_car * target_from_initial;

        // servo
        let s = &self.servo;
        let mut servo = ServoConfig {
            intrinsics,
            ..ServoConfig::default()
        };
        s.apply(&mut servo, "servo", "servo")?;

        // vehicle
        let (vehicle, camera_tilt_deg) = match self.mode {
            Mode::SixDof => {
                servo.mode = ControlMode::FreeCamera6Dof;
                servo.body_from_camera = Pose::identity();
                (Vehicle::Free(FreeCamera::new(requested_initial)), None)
            }
            Mode::FourDof => {
                servo.mode = ControlMode::Quadcopter4Dof;
                let v = &self.vehicle;
                let tau = finite_in("vehicle.time_constant_s", v.time_constant_s, 0.0, 10.0, "s")?;
                for (i, o) in v.camera_offset_m.iter().enumerate() {
                    if !(o.is_finite() && o.abs() <= 2.0) {
                        return Err(ScenarioError::field(
                            format!("vehicle.camera_offset_m[{i}]"),
                            "must be finite and within 2 m",
                        ));
                    }
                }
                let roll = camera_roll_deg(&source_from_desired_camera);
                if roll.abs() > 1e-6 {
                    return Err(ScenarioError::field(
                        "desired.orientation_wxyz",
                        format!("the desired camera is rolled by {roll} degrees; a 4dof vehicle's camera cannot roll"),
                    ));
                }
                let pitch = camera_pitch_down_deg(&source_from_desired_camera);
                let tilt = match v.camera_tilt_deg {
                    None => pitch,
                    Some(t) => {
                        let t = finite_in("vehicle.camera_tilt_deg", t, -89.0, 89.0, "degrees")?;
                        if (t - pitch).abs() > 1e-6 {
                            return Err(ScenarioError::field(
                                "vehicle.camera_tilt_deg",
                                format!(
                                    "{t} degrees cannot reach the desired view, whose camera looks {pitch} degrees down; \
                                     leave it out to use the desired view's pitch"
                                ),
                            ));
                        }
                        t
                    }
                };
                if !(-89.0..=89.0).contains(&tilt) {
                    return Err(ScenarioError::field("desired", format!("camera pitch {tilt} degrees is not reachable by a forward camera mount")));
                }
                let mount = forward_camera_mount(tilt, v.camera_offset_m);
                servo.body_from_camera = mount;
                // Body heading from the requested optical axis; the camera's pitch is the mount's.
                let yaw = camera_heading(&requested_initial);
                let body_rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
                let position =
                    requested_initial.translation.vector - body_rotation * mount.translation.vector;
                (
                    Vehicle::Quad(Quadcopter::new(position, yaw, tau, mount)),
                    Some(tilt),
                )
            }
        };
        servo.validate().map_err(|e| match e {
            ServoConfigError::OutOfRange(name) => {
                ScenarioError::field(format!("servo.{name}"), "out of range")
            }
            other => ScenarioError::field("servo", other.to_string()),
        })?;

        let mut disturbances = Vec::with_capacity(self.disturbances.len());
        for (k, d) in self.disturbances.iter().enumerate() {
            let at = check_within(d.at_s, 0.0, self.duration_s, "s")
                .map_err(|m| ScenarioError::field(format!("disturbance[{k}].at_s"), m))?;
            let yaw = check_within(d.yaw_deg, -360.0, 360.0, "deg")
                .map_err(|m| ScenarioError::field(format!("disturbance[{k}].yaw_deg"), m))?;
            for v in d.move_m {
                check_within(v, -100.0, 100.0, "m")
                    .map_err(|m| ScenarioError::field(format!("disturbance[{k}].move_m"), m))?;
            }
            disturbances.push(Disturbance {
                tick: (at * tick_rate).round() as u64,
                yaw_rad: yaw.to_radians(),
                move_m: Vector3::from(d.move_m),
            });
        }
        disturbances.sort_by_key(|d| d.tick);

        // The run needs the target in view at the start.
        let ideal = KeypointCamera::ideal(intrinsics);
        let start_camera = vehicle.world_from_camera();
        let seen = KeypointCamera {
            self_occlusion: c.self_occlusion,
            ..ideal
        }
        .project(&start_camera, &target)
        .iter()
        .filter(|p| p.is_some())
        .count() as u32;
        if seen < servo.min_keypoints {
            return Err(ScenarioError::field(
                "initial",
                format!(
                    "the initial camera sees {seen} of the target's 14 keypoints, the servo needs {}",
                    servo.min_keypoints
                ),
            ));
        }

        Ok(Scenario {
            name: self.name.clone(),
            seed: self.seed,
            mode: self.mode,
            tick_period_ns,
            max_ticks,
            frame_every_ticks,
            latency_ns: seconds_to_ns(latency_ms * 1e-3),
            stop_on_converged: self.stop_on_converged,
            settle_ticks: (finite_in(
                "settle_after_converged_s",
                self.settle_after_converged_s,
                0.0,
                3600.0,
                "s",
            )? * tick_rate)
                .round() as u64,
            source,
            target,
            source_from_desired_camera,
            requested_initial_world_from_camera: requested_initial,
            vehicle,
            camera,
            servo,
            camera_tilt_deg,
            disturbances,
        })
    }
}

/// Loads and validates a scenario file (car paths relative to the file's folder).
pub fn load_scenario(path: &Path) -> Result<Scenario, ScenarioError> {
    let file = ScenarioFile::load(path)?;
    let base = path.parent().unwrap_or(Path::new("."));
    file.resolve(base)
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
        seed = 3
        mode = "4dof"
        [source]
        car = "sedan_compact"
        [target]
        car = "suv_large"
        yaw_deg = 30
        [desired]
        azimuth_deg = 0
        elevation_deg = 12
        distance_m = 7
        [initial]
        azimuth_deg = 90
        elevation_deg = 12
        distance_m = 8
        [camera]
        noise_px = 1.0
    "#;

    fn err(text: &str) -> ScenarioError {
        ScenarioFile::from_toml_str(text, "t")
            .and_then(|f| f.resolve(Path::new(".")))
            .unwrap_err()
    }

    #[test]
    fn a_good_scenario_resolves() {
        let s = ScenarioFile::from_toml_str(GOOD, "t")
            .unwrap()
            .resolve(Path::new("."))
            .unwrap();
        assert_eq!(s.mode, Mode::FourDof);
        assert_eq!(s.max_ticks, 1800);
        assert_eq!(s.tick_period_ns, 33_333_333);
        assert!((s.camera_tilt_deg.unwrap() - 12.0).abs() < 1e-9);
        // the quadcopter's camera sits where the initial view asked and looks the same way
        let cam = s.vehicle.world_from_camera();
        let d = cam.translation.vector - s.requested_initial_world_from_camera.translation.vector;
        assert!(d.norm() < 1e-9);
        assert!(
            cam.rotation
                .angle_to(&s.requested_initial_world_from_camera.rotation)
                < 1e-9
        );
        assert_eq!(s.servo.mode, ControlMode::Quadcopter4Dof);
    }

    #[test]
    fn errors_name_the_field() {
        let cases: [(&str, &str, &str); 12] = [
            ("noise_px = 1.0", "noise_px = -1.0", "camera.noise_px"),
            ("distance_m = 7", "distance_m = 0", "desired.distance_m"),
            (
                "elevation_deg = 12\n        distance_m = 8",
                "elevation_deg = 95\n        distance_m = 8",
                "initial.elevation_deg",
            ),
            ("car = \"suv_large\"", "car = \"tank\"", "target.car"),
            (
                "car = \"sedan_compact\"",
                "car = \"cars/missing.toml\"",
                "source.car",
            ),
            ("seed = 3", "seed = 3\ntick_rate_hz = 0", "tick_rate_hz"),
            ("[camera]", "[servo]\ngain = -2\n[camera]", "servo.gain"),
            (
                "[camera]",
                "[vehicle]\ncamera_tilt_deg = 30\n[camera]",
                "vehicle.camera_tilt_deg",
            ),
            (
                "[camera]",
                "[servo]\nmin_keypoints = 2\n[camera]",
                "servo.min_keypoints",
            ),
            (
                "noise_px = 1.0",
                "noise_px = 1.0\ndropout_probability = 1.5",
                "camera.dropout_probability",
            ),
            ("azimuth_deg = 0\n", "", "desired.azimuth_deg"),
            (
                "azimuth_deg = 90\n        elevation_deg = 12\n        distance_m = 8",
                "azimuth_deg = 90\n        elevation_deg = 12\n        distance_m = 0.3",
                "initial",
            ),
        ];
        for (from, to, field) in cases {
            let text = GOOD.replacen(from, to, 1);
            assert_ne!(text, GOOD, "{from}");
            let e = err(&text);
            let msg = e.to_string();
            assert!(msg.contains(field), "expected `{field}` in: {msg}");
        }
        // unknown and missing fields come from the parser, which names them
        let e = err(&GOOD.replace("noise_px", "noise_sigma")).to_string();
        assert!(e.contains("noise_sigma"), "{e}");
        let e = err(&GOOD.replace("[source]\n        car = \"sedan_compact\"", "")).to_string();
        assert!(e.contains("source"), "{e}");
        let e = err(&GOOD.replace("mode = \"4dof\"", "mode = \"5dof\"")).to_string();
        assert!(e.contains("5dof"), "{e}");
    }

    #[test]
    fn view_forms_agree() {
        let car = crate::cars::builtin_car("coupe").unwrap();
        let a = ViewToml::spherical(45.0, 10.0, 6.0)
            .resolve(&car, "v")
            .unwrap();
        let p = a.translation.vector;
        let b = ViewToml {
            position_m: Some([p.x, p.y, p.z]),
            ..ViewToml::default()
        }
        .resolve(&car, "v")
        .unwrap();
        let q = a.rotation.into_inner();
        let c = ViewToml {
            position_m: Some([p.x, p.y, p.z]),
            orientation_wxyz: Some([q.w, q.i, q.j, q.k]),
            ..ViewToml::default()
        }
        .resolve(&car, "v")
        .unwrap();
        for other in [b, c] {
            assert!((other.translation.vector - p).norm() < 1e-12);
            assert!(other.rotation.angle_to(&a.rotation) < 1e-9);
        }
    }
}
