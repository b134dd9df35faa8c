//! The servo process's TOML configuration: one typed struct ([`ConfigFile`]), validated once
//! at start-up by [`ConfigFile::resolve`] into a [`Resolved`] configuration. Every error
//! names the offending field (`servo.min_keypoints`, `camera.fx`, ...).
//!
//! The format is documented field by field in the servo crate's README and in
//! `targets/processes/servo/config/sim_4dof.toml`; units are in the field names, times are seconds in
//! the file and nanoseconds in the core.

use std::path::Path;

use firmware_core::category::KeypointSet;
use firmware_core::geometry::Pose;
use firmware_core::nalgebra::Translation3;
use firmware_core::pnp::PnpConfig;
use firmware_core::servo::{ControlMode, DesiredView, ServoConfig};
use serde::{Deserialize, Serialize};

use crate::camera::{IntrinsicsToml, MountToml};
use crate::cars::resolve_car;
use crate::desired::DesiredKeypoints;
use crate::error::{finite_in, seconds_to_ns, unit_quaternion, ConfigError};
use crate::realtime::RealtimeOptions;
use crate::servo::{validate_core, Mode, ServoToml};
use crate::view::ViewToml;

/// `control.mode`: `"6dof"` (free camera, camera-frame twist) or `"4dof"` (quadcopter,
/// vx, vy, vz and yaw rate in the level body frame; the default), as in a sim scenario.
pub type ModeToml = Mode;

/// `[control]`: the control law.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields)]
pub struct ControlToml {
    /// `"4dof"` (default) or `"6dof"`.
    #[serde(default)]
    pub mode: ModeToml,
}

/// `[source]`: the source car's annotated 3D model.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SourceToml {
    /// A built-in car name (`crossvs-sim cars list`) or a car file path, relative to the
    /// config file.
    pub car: String,
}

/// `[desired]`: the desired view of the source car: either `keypoints` (a JSON file as
/// written by `crossvs-perception desired`) or `[desired.view]` (a pose w.r.t. the source).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields)]
pub struct DesiredToml {
    /// Desired-image keypoints, JSON, relative to the config file.
    pub keypoints: Option<String>,
    /// The desired camera pose w.r.t. the source car (same forms as a sim scenario's view).
    pub view: Option<ViewToml>,
}

/// Which vehicle link.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LinkKind {
    /// The simulated vehicle inside this process (`crossvs_experiment::link::SimLink`, hosted by `crossvs-sim servo`).
    #[default]
    Sim,
    /// The simulated vehicle in its own process (`crossvs-sim vehicle`), over
    /// iceoryx2 `<prefix>/vehicle_state` and `<prefix>/velocity_command`
    /// (`crossvs_servo::ipc::IpcLink`).
    SimProcess,
    /// A Parrot Bebop (or `crossvs-bebop-emu`) over ARSDK3 on Wi-Fi
    /// (`crossvs_servo::bebop_link::BebopVehicle`); settings in `[link.bebop]`. 4-DOF only.
    Bebop,
    /// A PX4 or ArduPilot flight controller (or `crossvs-mavlink-emu`) over MAVLink 2, UDP
    /// or serial (`crossvs_mavlink::vehicle::MavlinkVehicle`); settings in
    /// `[link.mavlink]` (`crate::mavlink`). 4-DOF only.
    Mavlink,
}

pub use crate::exit_action::ExitAction;

/// `[link.bebop]`: the Bebop link. The ARSDK3 connection, drone settings and the link's
/// own safety limits are `[link.bebop.arsdk]` (`crossvs_config::bebop::BebopConfig`, its
/// `[link.bebop.arsdk.settings]`, `[link.bebop.arsdk.safety]`,
/// `[link.bebop.arsdk.tracking]`).
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BebopLinkToml {
    /// Take off at start-up and wait until hovering (default true). False: the servo
    /// waits for the drone to be airborne (holding until then).
    #[serde(default = "default_true")]
    pub take_off: bool,
    /// Longest wait for hovering after take-off, and for the climb to `climb_to_m`,
    /// seconds, 1..=60 (default 10).
    #[serde(default = "default_take_off_timeout")]
    pub take_off_timeout_s: f64,
    /// After take-off, climb to this altitude above the take-off point before the servo
    /// starts, m: where the target is in view (a Bebop hovers at about 1 m after
    /// take-off). 0.5 up to under `arsdk.safety.max_altitude_m`; default none (the servo
    /// starts at the take-off height).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub climb_to_m: Option<f64>,
    /// `"land"` (default) or `"hover"` when the servo stops (SIGINT/SIGTERM, duration).
    #[serde(default)]
    pub on_exit: ExitAction,
    /// Longest wait for the landing to finish, seconds, 1..=120 (default 20).
    #[serde(default = "default_land_timeout")]
    pub land_timeout_s: f64,
    /// Connection, drone settings, safety limits and velocity tracking gains.
    #[serde(default)]
    pub arsdk: crate::bebop::BebopConfig,
}

/// `link.bebop.climb_to_m`, checked: at least 0.5 m and under the link's own ceiling,
/// where it stops commanding climbs (so the climb could never arrive).
fn climb_altitude(b: &BebopLinkToml, m: f64) -> Result<f64, ConfigError> {
    let field = "link.bebop.climb_to_m";
    let ceiling = b.arsdk.safety.max_altitude_m;
    let m = finite_in(field, m, 0.5, ceiling, "m")?;
    if m >= ceiling {
        return Err(ConfigError::field(
            field,
            format!(
                "{m} m is at the link's ceiling \
                 (link.bebop.arsdk.safety.max_altitude_m = {ceiling} m)"
            ),
        ));
    }
    Ok(m)
}

impl Default for BebopLinkToml {
    fn default() -> Self {
        Self {
            take_off: true,
            take_off_timeout_s: default_take_off_timeout(),
            climb_to_m: None,
            on_exit: ExitAction::Land,
            land_timeout_s: default_land_timeout(),
            arsdk: crate::bebop::BebopConfig::default(),
        }
    }
}

fn default_true() -> bool {
    true
}
fn default_take_off_timeout() -> f64 {
    10.0
}
fn default_land_timeout() -> f64 {
    20.0
}

/// `[link.sim]`: the simulated vehicle's initial state and dynamics.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SimLinkToml {
    /// Initial body origin in the world (FLU), metres.
    pub initial_position_m: [f64; 3],
    /// Initial body orientation (`world_from_body`), unit quaternion w, x, y, z. In 4dof
    /// only its heading is used (the quadcopter flies level).
    pub initial_orientation_wxyz: [f64; 4],
    /// Velocity response time constant of the quadcopter, seconds (default 0.3; 4dof only).
    #[serde(default = "default_time_constant")]
    pub time_constant_s: f64,
    /// The vehicle stops when no command arrived for this long, seconds (default 0.5).
    #[serde(default = "default_command_timeout")]
    pub command_timeout_s: f64,
}

fn default_time_constant() -> f64 {
    0.3
}
fn default_command_timeout() -> f64 {
    0.5
}

/// `[link]`: the vehicle link.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields)]
pub struct LinkToml {
    /// `"sim"` (default) or `"sim_process"`.
    #[serde(default)]
    pub kind: LinkKind,
    /// Settings of the simulated vehicle (both kinds).
    pub sim: Option<SimLinkToml>,
    /// Settings of the Bebop link (`kind = "bebop"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bebop: Option<BebopLinkToml>,
    /// Settings of the MAVLink link (`kind = "mavlink"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mavlink: Option<crate::mavlink::MavlinkLinkToml>,
    /// `sim_process`, `bebop` and `mavlink`: the vehicle state is invalid (the core holds)
    /// when older than this, seconds (default 0.2; bebop 1.0, its navdata comes at 5 Hz).
    #[serde(default)]
    pub state_timeout_s: Option<f64>,
}

/// `[ipc]`: iceoryx2 names.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct IpcToml {
    /// Service name prefix: services are `<prefix>/keypoints`, `<prefix>/telemetry`,
    /// `<prefix>/sim/ground_truth` (default `crossvs`).
    #[serde(default = "default_prefix")]
    pub prefix: String,
}

impl Default for IpcToml {
    fn default() -> Self {
        Self {
            prefix: default_prefix(),
        }
    }
}

fn default_prefix() -> String {
    "crossvs".to_string()
}

/// `[log]`: the flight log.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LogToml {
    /// MCAP file, relative to the working directory; none: no log (the CLI's `--log`
    /// overrides).
    pub path: Option<String>,
    /// Records the ring holds between the loop and the writer thread (default 8192).
    #[serde(default = "default_ring")]
    pub ring_capacity: usize,
}

impl Default for LogToml {
    fn default() -> Self {
        Self {
            path: None,
            ring_capacity: default_ring(),
        }
    }
}

fn default_ring() -> usize {
    8192
}

fn default_rate() -> f64 {
    50.0
}

/// The configuration file, as written.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ConfigFile {
    /// Control loop rate, Hz, 1..=1000 (default 50).
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    /// Stop after this long, seconds; 0 or absent: run until SIGINT/SIGTERM.
    #[serde(default)]
    pub duration_s: f64,
    /// Real-time settings (priority, CPU, memory locking).
    #[serde(default)]
    pub realtime: RealtimeOptions,
    /// iceoryx2 names.
    #[serde(default)]
    pub ipc: IpcToml,
    /// Camera intrinsics and distortion (default the Bebop 2 preset).
    #[serde(default)]
    pub camera: IntrinsicsToml,
    /// Camera-to-body transform.
    #[serde(default)]
    pub mount: MountToml,
    /// Control law and limits.
    #[serde(default)]
    pub control: ControlToml,
    /// State machine thresholds and timeouts.
    #[serde(default)]
    pub servo: ServoToml,
    /// The source car.
    pub source: SourceToml,
    /// The desired view.
    pub desired: DesiredToml,
    /// The vehicle link.
    #[serde(default)]
    pub link: LinkToml,
    /// The flight log.
    #[serde(default)]
    pub log: LogToml,
}

/// iceoryx2 service names derived from the prefix.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ServiceNames {
    /// KeypointFrames in.
    pub keypoints: String,
    /// Telemetry out.
    pub telemetry: String,
    /// The simulated vehicle's true pose out.
    pub ground_truth: String,
    /// VehicleState from a vehicle process.
    pub vehicle_state: String,
    /// VelocityCommand to a vehicle process.
    pub velocity_command: String,
}

impl ServiceNames {
    /// `<prefix>/keypoints`, `<prefix>/telemetry`, `<prefix>/sim/ground_truth`: with the
    /// default prefix `crossvs`, the names of `shm_schemas`.
    pub fn with_prefix(prefix: &str) -> Self {
        Self {
            keypoints: format!("{prefix}/keypoints"),
            telemetry: format!("{prefix}/telemetry"),
            ground_truth: format!("{prefix}/sim/ground_truth"),
            vehicle_state: format!("{prefix}/vehicle_state"),
            velocity_command: format!("{prefix}/velocity_command"),
        }
    }
}

/// The simulated vehicle, resolved.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimLinkConfig {
    /// Initial `world_from_body`.
    pub initial_world_from_body: Pose,
    /// Quadcopter time constant, seconds.
    pub time_constant_s: f64,
    /// Stop after this long without a command, nanoseconds.
    pub command_timeout_ns: u64,
}

/// The Bebop link, resolved.
#[derive(Clone, Debug, PartialEq)]
pub struct BebopLinkConfig {
    /// The ARSDK3 link's configuration (validated).
    pub arsdk: crate::bebop::BebopConfig,
    /// Take off at start-up.
    pub take_off: bool,
    /// Longest wait for hovering, nanoseconds.
    pub take_off_timeout_ns: u64,
    /// Altitude above take-off to climb to before the servo starts, m.
    pub climb_to_m: Option<f64>,
    /// What happens when the servo stops.
    pub on_exit: ExitAction,
    /// Longest wait for the landing, nanoseconds.
    pub land_timeout_ns: u64,
    /// Oldest usable vehicle state, nanoseconds.
    pub state_timeout_ns: u64,
}

/// A validated configuration.
#[derive(Clone, Debug)]
pub struct Resolved {
    /// The file as parsed.
    pub file: ConfigFile,
    /// Loop period, nanoseconds.
    pub period_ns: u64,
    /// Run length, nanoseconds (None: until a signal).
    pub duration_ns: Option<u64>,
    /// The core's configuration.
    pub servo: ServoConfig,
    /// The source car's keypoints.
    pub source_model: KeypointSet,
    /// The desired view.
    pub desired: DesiredView,
    /// The vehicle link.
    pub link_kind: LinkKind,
    /// The simulated vehicle (in this process or its own).
    pub sim_link: Option<SimLinkConfig>,
    /// The Bebop link (`kind = "bebop"`).
    pub bebop_link: Option<BebopLinkConfig>,
    /// The MAVLink link (`kind = "mavlink"`).
    pub mavlink_link: Option<crate::mavlink::MavlinkLinkConfig>,
    /// `sim_process`, `bebop`, `mavlink`: oldest usable vehicle state, nanoseconds.
    pub state_timeout_ns: u64,
    /// iceoryx2 service names.
    pub services: ServiceNames,
}

impl ConfigFile {
    /// Parses TOML text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })
    }

    /// Reads and parses a config file.
    pub fn load(path: &Path) -> Result<(Self, String), ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Ok((
            Self::from_toml_str(&text, &path.display().to_string())?,
            text,
        ))
    }

    /// The file as TOML text.
    pub fn to_toml(&self) -> Result<String, ConfigError> {
        toml::to_string(self).map_err(|e| ConfigError::Parse {
            origin: "config".into(),
            message: e.to_string(),
        })
    }

    /// The core's configuration and the rest of the host's settings, validated. The source
    /// model and desired view come from [`ConfigFile::load_inputs`] (or a flight log's
    /// header, for replay).
    pub fn resolve_with(
        &self,
        source_model: KeypointSet,
        desired: DesiredView,
    ) -> Result<Resolved, ConfigError> {
        let rate = finite_in("rate_hz", self.rate_hz, 1.0, 1000.0, "Hz")?;
        let period_ns = (1e9 / rate).round() as u64;
        let duration = finite_in("duration_s", self.duration_s, 0.0, 1e6, "s")?;
        if let Some(p) = self.realtime.fifo_priority {
            if !(1..=99).contains(&p) {
                return Err(ConfigError::field(
                    "realtime.fifo_priority",
                    format!("must be within [1, 99] (got {p})"),
                ));
            }
        }
        if self.realtime.spin_margin_ns().saturating_mul(2) > period_ns {
            return Err(ConfigError::field(
                "realtime.spin_margin_us",
                format!(
                    "must be at most half the loop period, {} us (got {})",
                    period_ns / 2_000,
                    self.realtime.spin_margin_us
                ),
            ));
        }
        if self.ipc.prefix.is_empty()
            || self.ipc.prefix.len() > 128
            || !self
                .ipc
                .prefix
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || "/_-.".contains(c))
        {
            return Err(ConfigError::field(
                "ipc.prefix",
                "must be 1..=128 characters of [A-Za-z0-9/_-.]",
            ));
        }
        if !(16..=1 << 20).contains(&self.log.ring_capacity) {
            return Err(ConfigError::field(
                "log.ring_capacity",
                format!(
                    "must be within [16, 1048576] records (got {})",
                    self.log.ring_capacity
                ),
            ));
        }

        let mut servo = ServoConfig {
            intrinsics: self.camera.resolve("camera")?,
            body_from_camera: self.mount.resolve("mount")?,
            mode: match self.control.mode {
                Mode::SixDof => ControlMode::FreeCamera6Dof,
                Mode::FourDof => ControlMode::Quadcopter4Dof,
            },
            ..ServoConfig::default()
        };
        self.servo.apply(&mut servo, "servo")?;
        validate_core(&servo, "servo")?;

        let state_timeout_ns = seconds_to_ns(finite_in(
            "link.state_timeout_s",
            self.link
                .state_timeout_s
                .unwrap_or(if self.link.kind == LinkKind::Bebop {
                    1.0
                } else {
                    0.2
                }),
            0.001,
            10.0,
            "s",
        )?);
        let sim_link = match self.link.kind {
            LinkKind::Sim | LinkKind::SimProcess => {
                let sim = self.link.sim.as_ref().ok_or_else(|| {
                    ConfigError::field(
                        "link.sim",
                        "missing: a simulated vehicle link needs [link.sim]",
                    )
                })?;
                for (i, p) in sim.initial_position_m.iter().enumerate() {
                    if !p.is_finite() {
                        return Err(ConfigError::field(
                            format!("link.sim.initial_position_m[{i}]"),
                            "must be finite",
                        ));
                    }
                }
                let q = unit_quaternion(
                    "link.sim.initial_orientation_wxyz",
                    sim.initial_orientation_wxyz,
                )?;
                let p = sim.initial_position_m;
                Some(SimLinkConfig {
                    initial_world_from_body: Pose::from_parts(
                        Translation3::new(p[0], p[1], p[2]),
                        q,
                    ),
                    time_constant_s: finite_in(
                        "link.sim.time_constant_s",
                        sim.time_constant_s,
                        0.0,
                        10.0,
                        "s",
                    )?,
                    command_timeout_ns: seconds_to_ns(finite_in(
                        "link.sim.command_timeout_s",
                        sim.command_timeout_s,
                        0.01,
                        60.0,
                        "s",
                    )?),
                })
            }
            LinkKind::Bebop | LinkKind::Mavlink => None,
        };
        let bebop_link = match self.link.kind {
            LinkKind::Bebop => Some(self.resolve_bebop(servo.mode, state_timeout_ns)?),
            LinkKind::Sim | LinkKind::SimProcess | LinkKind::Mavlink => None,
        };
        let mavlink_link = match self.link.kind {
            LinkKind::Mavlink => Some(self.resolve_mavlink(servo.mode, state_timeout_ns)?),
            LinkKind::Sim | LinkKind::SimProcess | LinkKind::Bebop => None,
        };

        Ok(Resolved {
            file: self.clone(),
            period_ns,
            duration_ns: (duration > 0.0).then(|| seconds_to_ns(duration)),
            servo,
            source_model,
            desired,
            link_kind: self.link.kind,
            sim_link,
            bebop_link,
            mavlink_link,
            state_timeout_ns,
            services: ServiceNames::with_prefix(&self.ipc.prefix),
        })
    }

    /// Loads the source car and the desired view (paths relative to `base_dir`). The
    /// intrinsics must be resolvable: a keypoints file is solved by PnP with them.
    pub fn load_inputs(&self, base_dir: &Path) -> Result<(KeypointSet, DesiredView), ConfigError> {
        let car = resolve_car(&self.source.car, base_dir)
            .map_err(|e| ConfigError::car("source.car", e))?;
        let source_model = car.keypoint_set();
        let desired = match (&self.desired.keypoints, &self.desired.view) {
            (Some(_), Some(_)) => {
                return Err(ConfigError::field(
                    "desired.view",
                    "give either desired.keypoints or [desired.view], not both",
                ))
            }
            (None, None) => {
                return Err(ConfigError::field(
                    "desired",
                    "missing: give desired.keypoints (a JSON file) or [desired.view]",
                ))
            }
            (None, Some(view)) => DesiredView {
                source_from_camera: view.resolve(&car, "desired.view").map_err(|e| {
                    ConfigError::field(
                        e.field_name().unwrap_or("desired.view").to_string(),
                        e.to_string(),
                    )
                })?,
            },
            (Some(file), None) => {
                let path = base_dir.join(file);
                let text = std::fs::read_to_string(&path).map_err(|source| ConfigError::Io {
                    path: path.clone(),
                    source,
                })?;
                self.desired_from_json(&text, &path.display().to_string(), &source_model)?
            }
        };
        Ok((source_model, desired))
    }

    /// The desired view from a desired-keypoints JSON text (`origin` names it in errors):
    /// parsed, checked against the camera's image size, solved by PnP on `source_model`.
    pub fn desired_from_json(
        &self,
        text: &str,
        origin: &str,
        source_model: &KeypointSet,
    ) -> Result<DesiredView, ConfigError> {
        let frame = DesiredKeypoints::from_json_str(text, origin)?.to_frame()?;
        let intrinsics = self.camera.resolve("camera")?;
        if frame.image_width_px != intrinsics.width_px
            || frame.image_height_px != intrinsics.height_px
        {
            return Err(ConfigError::field(
                "desired.keypoints",
                format!(
                    "image is {}x{} px, the camera's {}x{} px",
                    frame.image_width_px,
                    frame.image_height_px,
                    intrinsics.width_px,
                    intrinsics.height_px
                ),
            ));
        }
        let min_conf = self
            .servo
            .min_confidence
            .unwrap_or(ServoConfig::default().min_confidence);
        DesiredView::from_keypoints(
            &frame,
            source_model,
            &intrinsics,
            min_conf,
            &PnpConfig::default(),
        )
        .map_err(|e| ConfigError::field("desired.keypoints", e.to_string()))
    }

    fn resolve_bebop(
        &self,
        mode: ControlMode,
        state_timeout_ns: u64,
    ) -> Result<BebopLinkConfig, ConfigError> {
        if mode != ControlMode::Quadcopter4Dof {
            return Err(ConfigError::field(
                "control.mode",
                "the bebop link takes body-frame 4-DOF commands: use mode = \"4dof\"",
            ));
        }
        let b = self.link.bebop.as_ref().ok_or_else(|| {
            ConfigError::field(
                "link.bebop",
                "missing: a bebop link needs [link.bebop] (at least [link.bebop.arsdk] drone)",
            )
        })?;
        b.arsdk.validate().map_err(|e| {
            ConfigError::field(format!("link.bebop.arsdk.{}", e.field), e.to_string())
        })?;
        if b.arsdk.drone.port() == 0 {
            return Err(ConfigError::field(
                "link.bebop.arsdk.drone",
                "the drone's TCP port must not be 0",
            ));
        }
        Ok(BebopLinkConfig {
            arsdk: b.arsdk.clone(),
            take_off: b.take_off,
            take_off_timeout_ns: seconds_to_ns(finite_in(
                "link.bebop.take_off_timeout_s",
                b.take_off_timeout_s,
                1.0,
                60.0,
                "s",
            )?),
            climb_to_m: b.climb_to_m.map(|m| climb_altitude(b, m)).transpose()?,
            on_exit: b.on_exit,
            land_timeout_ns: seconds_to_ns(finite_in(
                "link.bebop.land_timeout_s",
                b.land_timeout_s,
                1.0,
                120.0,
                "s",
            )?),
            state_timeout_ns,
        })
    }

    fn resolve_mavlink(
        &self,
        mode: ControlMode,
        state_timeout_ns: u64,
    ) -> Result<crate::mavlink::MavlinkLinkConfig, ConfigError> {
        if mode != ControlMode::Quadcopter4Dof {
            return Err(ConfigError::field(
                "control.mode",
                "the mavlink link takes body-frame 4-DOF commands: use mode = \"4dof\"",
            ));
        }
        let m = self.link.mavlink.as_ref().ok_or_else(|| {
            ConfigError::field(
                "link.mavlink",
                "missing: a mavlink link needs [link.mavlink] (at least its connection)",
            )
        })?;
        m.resolve("link.mavlink", state_timeout_ns)
    }

    /// [`ConfigFile::load_inputs`] then [`ConfigFile::resolve_with`].
    pub fn resolve(&self, base_dir: &Path) -> Result<Resolved, ConfigError> {
        let (source_model, desired) = self.load_inputs(base_dir)?;
        self.resolve_with(source_model, desired)
    }
}

/// Loads and validates a config file (paths relative to its folder).
pub fn load_config(path: &Path) -> Result<(Resolved, String), ConfigError> {
    let (file, text) = ConfigFile::load(path)?;
    let base = path.parent().unwrap_or(Path::new("."));
    Ok((file.resolve(base)?, text))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cars::builtin_car;
    use crate::desired::DESIRED_FORMAT;
    use firmware_core::geometry::rotation_angle;
    use std::path::PathBuf;

    fn example() -> (ConfigFile, PathBuf) {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../processes/servo/config");
        let (file, _) = ConfigFile::load(&dir.join("sim_4dof.toml")).unwrap();
        (file, dir)
    }

    fn field_of(edit: &str) -> String {
        let (_, dir) = example();
        let text = std::fs::read_to_string(dir.join("sim_4dof.toml")).unwrap();
        // Later keys of a table override nothing in TOML: apply the edit by replacing lines.
        let (key, value) = edit.split_once('=').unwrap();
        let (table, key) = key.trim().rsplit_once('.').unwrap_or(("", key.trim()));
        let mut out = String::new();
        let mut current = String::new();
        let mut done = false;
        for line in text.lines() {
            let t = line.trim();
            if t.starts_with('[') {
                if !done && current == table {
                    out.push_str(&format!("{key} = {}\n", value.trim()));
                    done = true;
                }
                current = t[1..t.find(']').unwrap_or(t.len())].to_string();
            }
            if current == table && t.split('=').next().map(str::trim) == Some(key) {
                continue;
            }
            out.push_str(line);
            out.push('\n');
        }
        if !done {
            out.push_str(&format!("\n[{table}]\n{key} = {}\n", value.trim()));
        }
        match ConfigFile::from_toml_str(&out, "edited").and_then(|f| f.resolve(&dir)) {
            Ok(_) => "ok".into(),
            Err(e) => e
                .field_name()
                .map(str::to_string)
                .unwrap_or_else(|| e.to_string()),
        }
    }

    #[test]
    fn the_example_config_resolves() {
        let (file, dir) = example();
        let r = file.resolve(&dir).unwrap();
        assert_eq!(r.period_ns, 20_000_000);
        assert_eq!(r.servo.mode, ControlMode::Quadcopter4Dof);
        assert_eq!(r.servo.min_keypoints, 6);
        assert_eq!(r.services.keypoints, shm_schemas::KEYPOINTS_SERVICE);
        assert_eq!(r.services.telemetry, shm_schemas::TELEMETRY_SERVICE);
        assert_eq!(r.services.ground_truth, shm_schemas::GROUND_TRUTH_SERVICE);
        assert!(r.sim_link.is_some());
        // The TOML written back parses to the same file.
        let again = ConfigFile::from_toml_str(&file.to_toml().unwrap(), "again").unwrap();
        assert_eq!(again, file);
    }

    #[test]
    fn bad_values_name_their_field() {
        assert_eq!(field_of("servo.min_keypoints = 2"), "servo.min_keypoints");
        assert_eq!(
            field_of("servo.stale_timeout_s = -1.0"),
            "servo.stale_timeout_s"
        );
        assert_eq!(field_of("servo.gain = 0.0"), "servo.gain");
        assert_eq!(
            field_of("servo.max_linear_m_s = nan"),
            "servo.max_linear_m_s"
        );
        assert_eq!(field_of("camera.fx = -3.0"), "camera.fx");
        assert_eq!(
            field_of("mount.forward_tilt_deg = 95.0"),
            "mount.forward_tilt_deg"
        );
        assert_eq!(
            field_of("realtime.fifo_priority = 0"),
            "realtime.fifo_priority"
        );
        assert_eq!(
            field_of("realtime.spin_margin_us = 20000"),
            "realtime.spin_margin_us"
        );
        assert_eq!(field_of("ipc.prefix = \"a b\""), "ipc.prefix");
        assert_eq!(
            field_of("link.sim.command_timeout_s = 0.0"),
            "link.sim.command_timeout_s"
        );
        assert_eq!(
            field_of("link.sim.initial_orientation_wxyz = [2.0, 0.0, 0.0, 0.0]"),
            "link.sim.initial_orientation_wxyz"
        );
        assert_eq!(
            field_of("desired.view.distance_m = -2.0"),
            "desired.view.distance_m"
        );
        assert_eq!(field_of("source.car = \"no_such_car\""), "source.car");
        // Unknown fields and wrong types: the parser's message names the key.
        let unknown = field_of("servo.min_keypointz = 6");
        assert!(unknown.contains("min_keypointz"), "{unknown}");
        let typed = field_of("rate_hz = \"fast\"");
        assert!(typed.contains("rate_hz"), "{typed}");
        assert_eq!(field_of("rate_hz = 0.5"), "rate_hz");
    }

    fn mavlink_field_of(name: &str, edit: impl Fn(&mut ConfigFile)) -> Result<Resolved, String> {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../processes/servo/config");
        let (mut file, _) = ConfigFile::load(&dir.join(name)).unwrap();
        edit(&mut file);
        file.resolve(&dir)
            .map_err(|e| e.field_name().map_or_else(|| e.to_string(), str::to_string))
    }

    #[test]
    fn the_mavlink_configs_resolve_and_bad_values_name_their_field() {
        use crate::mavlink::{AutopilotKind, Connection};
        let r = mavlink_field_of("mavlink.toml", |_| {}).unwrap();
        assert_eq!(r.link_kind, LinkKind::Mavlink);
        assert!(r.sim_link.is_none() && r.bebop_link.is_none());
        let m = r.mavlink_link.as_ref().unwrap();
        assert_eq!(
            m.connection,
            Connection::Serial {
                device: "/dev/ttyAMA0".into(),
                baud: 921_600
            }
        );
        assert_eq!(m.connection.to_string(), "serial:/dev/ttyAMA0:921600");
        assert_eq!(m.autopilot, AutopilotKind::Auto);
        assert_eq!(m.on_exit, ExitAction::Land);
        assert_eq!(m.state_timeout_ns, 200_000_000);
        let again = ConfigFile::from_toml_str(&r.file.to_toml().unwrap(), "again").unwrap();
        assert_eq!(again, r.file);
        let emu = mavlink_field_of("demo_mavlink_emu.toml", |_| {}).unwrap();
        let m = emu.mavlink_link.unwrap();
        assert_eq!(m.connection.to_string(), "udpout:127.0.0.1:14580");

        let six = mavlink_field_of("mavlink.toml", |f| f.control.mode = ModeToml::SixDof);
        assert_eq!(six.unwrap_err(), "control.mode");
        assert_eq!(
            mavlink_field_of("mavlink.toml", |f| f.link.mavlink = None).unwrap_err(),
            "link.mavlink"
        );
        assert_eq!(
            mavlink_field_of("mavlink.toml", |f| {
                f.link.mavlink.as_mut().unwrap().connection = "tcp:1.2.3.4:5".into()
            })
            .unwrap_err(),
            "link.mavlink.connection"
        );
        assert_eq!(
            mavlink_field_of("mavlink.toml", |f| {
                f.link.mavlink.as_mut().unwrap().safety.max_speed_m_s = f64::NAN
            })
            .unwrap_err(),
            "link.mavlink.safety.max_speed_m_s"
        );
    }

    fn bebop_field_of(edit: impl Fn(&mut ConfigFile)) -> Result<Resolved, String> {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../processes/servo/config");
        let (mut file, _) = ConfigFile::load(&dir.join("bebop.toml")).unwrap();
        edit(&mut file);
        file.resolve(&dir)
            .map_err(|e| e.field_name().map_or_else(|| e.to_string(), str::to_string))
    }

    #[test]
    fn the_bebop_config_resolves_and_bad_values_name_their_field() {
        let r = bebop_field_of(|_| {}).unwrap();
        assert_eq!(r.link_kind, LinkKind::Bebop);
        assert!(r.sim_link.is_none());
        let b = r.bebop_link.as_ref().unwrap();
        assert_eq!(b.arsdk.drone.to_string(), "192.168.42.1:44444");
        assert!(b.take_off);
        assert_eq!(b.on_exit, ExitAction::Land);
        assert_eq!(b.take_off_timeout_ns, 10_000_000_000);
        assert_eq!(b.state_timeout_ns, 1_000_000_000);
        assert_eq!(b.arsdk.safety.battery_floor_pct, 20.0);
        assert_eq!(b.arsdk.settings.max_tilt_deg, 12.0);
        // The TOML written back parses to the same file.
        let again = ConfigFile::from_toml_str(&r.file.to_toml().unwrap(), "again").unwrap();
        assert_eq!(again, r.file);

        // 6-DOF (camera-frame twists) cannot be flown by the Bebop.
        let six = bebop_field_of(|f| f.control.mode = ModeToml::SixDof).unwrap_err();
        assert_eq!(six, "control.mode");
        assert_eq!(
            bebop_field_of(|f| f.link.bebop = None).unwrap_err(),
            "link.bebop"
        );
        assert_eq!(
            bebop_field_of(
                |f| f.link.bebop.as_mut().unwrap().arsdk.safety.max_speed_m_s = f64::NAN
            )
            .unwrap_err(),
            "link.bebop.arsdk.safety.max_speed_m_s"
        );
        assert_eq!(
            bebop_field_of(|f| f.link.bebop.as_mut().unwrap().arsdk.settings.max_tilt_deg = 60.0)
                .unwrap_err(),
            "link.bebop.arsdk.settings.max_tilt_deg"
        );
        assert_eq!(
            bebop_field_of(|f| f.link.bebop.as_mut().unwrap().take_off_timeout_s = 0.0)
                .unwrap_err(),
            "link.bebop.take_off_timeout_s"
        );
        assert_eq!(
            bebop_field_of(|f| f.link.bebop.as_mut().unwrap().arsdk.drone.set_port(0)).unwrap_err(),
            "link.bebop.arsdk.drone"
        );
        // Unknown keys and bad values in the TOML: the parser names them.
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../processes/servo/config");
        let text = std::fs::read_to_string(dir.join("bebop.toml")).unwrap();
        for (from, to, key) in [
            ("on_exit = \"land\"", "on_exit = \"crash\"", "on_exit"),
            ("max_speed_m_s = 1.0", "max_sped_m_s = 1.0", "max_sped_m_s"),
            (
                "drone = \"192.168.42.1:44444\"",
                "drone = \"bebop\"",
                "drone",
            ),
        ] {
            assert!(text.contains(from), "{from}");
            let e = ConfigFile::from_toml_str(&text.replacen(from, to, 1), "edited").unwrap_err();
            assert!(e.to_string().contains(key), "{e}");
        }
    }

    #[test]
    fn desired_keypoints_in_the_perception_format_give_the_true_view() {
        // The source car seen from a known pose, written as `crossvs-perception desired`
        // writes it; PnP must recover that pose.
        let (mut file, _) = example();
        let dir = std::env::temp_dir().join(format!("crossvs-desired-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let car = builtin_car("sedan_compact").unwrap();
        let view = file.desired.view.clone().unwrap();
        let truth = view.resolve(&car, "desired.view").unwrap();
        // The car's keypoints in the camera through the core's projection (independent of
        // the PnP that solves them back).
        let k = firmware_core::camera::CameraIntrinsics::bebop2();
        let camera_from_car = truth.inverse();
        let px: Vec<_> = car
            .keypoints
            .iter()
            .map(|p| {
                k.project(&camera_from_car.transform_point(p).coords)
                    .filter(|px| k.contains(px))
            })
            .collect();
        let keypoints: Vec<serde_json::Value> = px
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let (u, v, d) = p.map_or((0.0, 0.0, false), |p| (p.x, p.y, true));
                serde_json::json!({"index": i, "name": firmware_core::category::CAR_KEYPOINT_NAMES[i],
                    "u_px": u, "v_px": v, "confidence": if d { 0.9 } else { 0.0 }, "detected": d, "flags": u32::from(d)})
            })
            .collect();
        let json = serde_json::json!({"format": DESIRED_FORMAT, "image": "desired.png",
            "image_width_px": 856, "image_height_px": 480, "model": "hourglass.onnx",
            "confidence_threshold": 0.3, "bbox": null, "keypoints": keypoints});
        std::fs::write(dir.join("desired.json"), json.to_string()).unwrap();
        file.desired = DesiredToml {
            keypoints: Some("desired.json".into()),
            view: None,
        };
        let (_, desired) = file.load_inputs(&dir).unwrap();
        let rel = truth.inverse() * desired.source_from_camera;
        assert!(
            rel.translation.vector.norm() < 1e-3,
            "{}",
            rel.translation.vector.norm()
        );
        assert!(rotation_angle(&rel.rotation) < 1e-4);
        // A wrong image size is refused, naming the field.
        let mut wrong = json.clone();
        wrong["image_width_px"] = serde_json::json!(640);
        std::fs::write(dir.join("desired.json"), wrong.to_string()).unwrap();
        let e = file.load_inputs(&dir).unwrap_err();
        assert_eq!(e.field_name(), Some("desired.keypoints"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
