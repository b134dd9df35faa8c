//! Scenario files (TOML): what one servo run simulates. The format is documented field by
//! field in the crate's README; [`ScenarioFile`] mirrors it, [`ScenarioFile::resolve`]
//! validates it (errors name the field) and turns it into a ready-to-run [`Scenario`].

use std::path::Path;

use firmware_core::geometry::Pose;
use firmware_core::nalgebra::{UnitQuaternion, Vector3};
use firmware_core::servo::{ControlMode, ServoConfig};
use serde::{Deserialize, Serialize};

pub use crossvs_config::camera::IntrinsicsToml;
pub use crossvs_config::error::{check_positive, check_within, seconds_to_ns};
use crossvs_config::error::{finite_in, ConfigError};
use crossvs_config::servo::validate_core;
pub use crossvs_config::servo::{AdaptiveGainToml, Mode, ServoToml};
pub use crossvs_config::view::ViewToml;

use crate::cars::{resolve_car, CarModel};
use crate::vehicle::{
    camera_heading, camera_pitch_down_deg, camera_roll_deg, forward_camera_mount, FreeCamera,
    Quadcopter, Vehicle,
};
use crate::world::{ConfidenceRange, KeypointCamera, PlacedCar};

/// Why a scenario was rejected: the file formats' one error type, naming the field.
pub type ScenarioError = crossvs_config::ConfigError;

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
    /// The servo's `[servo]` section, the same table as a servo config's.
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
        let source = resolve_car(&self.source.car, base_dir)
            .map_err(|e| ConfigError::car("source.car", e))?;
        let target = resolve_car(&self.target.car, base_dir)
            .map_err(|e| ConfigError::car("target.car", e))?;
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
        let intrinsics = c.intrinsics.resolve("camera.intrinsics")?;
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
                return Err(ConfigError::field(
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
        s.apply(&mut servo, "servo")?;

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
                        return Err(ConfigError::field(
                            format!("vehicle.camera_offset_m[{i}]"),
                            "must be finite and within 2 m",
                        ));
                    }
                }
                let roll = camera_roll_deg(&source_from_desired_camera);
                if roll.abs() > 1e-6 {
                    return Err(ConfigError::field(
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
                            return Err(ConfigError::field(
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
                    return Err(ConfigError::field("desired", format!("camera pitch {tilt} degrees is not reachable by a forward camera mount")));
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
        validate_core(&servo, "servo")?;

        let mut disturbances = Vec::with_capacity(self.disturbances.len());
        for (k, d) in self.disturbances.iter().enumerate() {
            let at = check_within(d.at_s, 0.0, self.duration_s, "s")
                .map_err(|m| ConfigError::field(format!("disturbance[{k}].at_s"), m))?;
            let yaw = check_within(d.yaw_deg, -360.0, 360.0, "deg")
                .map_err(|m| ConfigError::field(format!("disturbance[{k}].yaw_deg"), m))?;
            for v in d.move_m {
                check_within(v, -100.0, 100.0, "m")
                    .map_err(|m| ConfigError::field(format!("disturbance[{k}].move_m"), m))?;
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
            return Err(ConfigError::field(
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
