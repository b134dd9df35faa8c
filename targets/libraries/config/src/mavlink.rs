//! `[link.mavlink]`: the MAVLink link to a PX4 or ArduPilot flight controller
//! (`crossvs-mavlink`), as written ([`MavlinkLinkToml`]) and validated
//! ([`MavlinkLinkConfig`], every duration in nanoseconds, the connection parsed).
//!
//! ```toml
//! [link.mavlink]
//! connection = "udpout:127.0.0.1:14580"  # or "udpin:0.0.0.0:14540", "serial:/dev/ttyAMA0:921600"
//! autopilot = "px4"                       # or "ardupilot", "auto" (from the heartbeat)
//! climb_to_m = 2.0
//! [link.mavlink.safety]
//! max_speed_m_s = 1.0
//! [link.mavlink.signing]
//! key_file = "mavlink.key"               # 64 hex digits or 32 bytes
//! ```

use std::net::SocketAddr;

use serde::{Deserialize, Serialize};

use crate::error::{finite_in, seconds_to_ns, ConfigError};
use crate::exit_action::ExitAction;

/// `link.mavlink.autopilot`: which flight stack, hence how to arm, take off and take
/// control.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AutopilotKind {
    /// From the vehicle's heartbeat (`MAV_AUTOPILOT_PX4` or `MAV_AUTOPILOT_ARDUPILOTMEGA`).
    #[default]
    Auto,
    /// PX4: OFFBOARD mode, set-points streamed before the mode switch.
    Px4,
    /// ArduPilot (Copter): GUIDED mode.
    Ardupilot,
}

/// `link.mavlink.odometry`: which messages become the servo's odometry.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum OdometrySource {
    /// `ODOMETRY` while the vehicle sends it, else `LOCAL_POSITION_NED` + `ATTITUDE`.
    #[default]
    Auto,
    /// `ODOMETRY` (331) only.
    Odometry,
    /// `LOCAL_POSITION_NED` (32) + `ATTITUDE` (30) only.
    LocalPosition,
}

/// How the link reaches the vehicle.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Connection {
    /// `udpin:<addr>`: listen on a local address; the vehicle's address is learned from
    /// its first datagram (PX4 SITL and most telemetry radios send to 14540/14550).
    UdpIn(SocketAddr),
    /// `udpout:<addr>`: send to the vehicle's address from a free local port (its replies
    /// come back to it).
    UdpOut(SocketAddr),
    /// `serial:<device>:<baud>`: a UART (a flight controller's TELEM port).
    Serial {
        /// Device path, e.g. `/dev/ttyAMA0`.
        device: String,
        /// Baud rate, 9600..=3000000.
        baud: u32,
    },
}

impl Connection {
    /// Parses `udpin:<ip:port>`, `udpout:<ip:port>` or `serial:<device>:<baud>`.
    pub fn parse(s: &str) -> Result<Self, String> {
        let (scheme, rest) = s
            .split_once(':')
            .ok_or_else(|| format!("`{s}`: expected udpin:, udpout: or serial:"))?;
        match scheme {
            "udpin" | "udpout" => {
                let addr: SocketAddr = rest
                    .parse()
                    .map_err(|e| format!("`{rest}`: not an ip:port ({e})"))?;
                if scheme == "udpout" && (addr.port() == 0 || addr.ip().is_unspecified()) {
                    return Err(format!(
                        "`{s}`: udpout needs the vehicle's address and port"
                    ));
                }
                Ok(if scheme == "udpin" {
                    Self::UdpIn(addr)
                } else {
                    Self::UdpOut(addr)
                })
            }
            "serial" => {
                let (device, baud) = rest
                    .rsplit_once(':')
                    .ok_or_else(|| format!("`{s}`: expected serial:<device>:<baud>"))?;
                let baud: u32 = baud
                    .parse()
                    .map_err(|_| format!("`{baud}`: not a baud rate"))?;
                if device.is_empty() || !(9600..=3_000_000).contains(&baud) {
                    return Err(format!(
                        "`{s}`: needs a device and a baud rate within [9600, 3000000]"
                    ));
                }
                Ok(Self::Serial {
                    device: device.to_string(),
                    baud,
                })
            }
            other => Err(format!(
                "`{other}`: unknown scheme (udpin, udpout or serial)"
            )),
        }
    }
}

impl std::fmt::Display for Connection {
    /// As written in the config: `udpin:<addr>`, `udpout:<addr>`, `serial:<device>:<baud>`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::UdpIn(a) => write!(f, "udpin:{a}"),
            Self::UdpOut(a) => write!(f, "udpout:{a}"),
            Self::Serial { device, baud } => write!(f, "serial:{device}:{baud}"),
        }
    }
}

/// `[link.mavlink.safety]`: limits the link applies to every servo set-point (the
/// autopilot's own geofence and speed limits apply on top).
#[derive(Clone, Copy, Debug, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct MavlinkSafetyToml {
    /// Horizontal speed, m/s, (0, 10] (default 1.0; scaled down, direction kept).
    pub max_speed_m_s: f64,
    /// Vertical speed, m/s, (0, 3] (default 0.5).
    pub max_vertical_speed_m_s: f64,
    /// Yaw rate, rad/s, (0, 2] (default 0.5).
    pub max_yaw_rate_rad_s: f64,
    /// No climb commanded at or above this altitude above the arming point, m, [1, 120]
    /// (default 10).
    pub max_altitude_m: f64,
    /// No take-off at or below this battery charge, percent, [0, 90] (default 20).
    pub battery_floor_pct: f64,
}

impl Default for MavlinkSafetyToml {
    fn default() -> Self {
        Self {
            max_speed_m_s: 1.0,
            max_vertical_speed_m_s: 0.5,
            max_yaw_rate_rad_s: 0.5,
            max_altitude_m: 10.0,
            battery_floor_pct: 20.0,
        }
    }
}

/// `[link.mavlink.signing]`: MAVLink 2 message signing.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MavlinkSigningToml {
    /// The secret key: a file of 64 hex digits (whitespace ignored) or of 32 raw bytes,
    /// relative to the working directory. The same key is set on the autopilot
    /// (`SETUP_SIGNING`, MAVProxy `signing setup`, QGroundControl).
    pub key_file: String,
    /// Signature link id of this link's messages, 0..=255 (default 1).
    #[serde(default = "default_link_id")]
    pub link_id: u8,
    /// Accept unsigned messages from the vehicle (default false: refused and counted).
    #[serde(default)]
    pub allow_unsigned: bool,
}

fn default_link_id() -> u8 {
    1
}

/// `[link.mavlink]`, as written.
#[derive(Clone, Debug, PartialEq, Deserialize, Serialize)]
#[serde(default, deny_unknown_fields)]
pub struct MavlinkLinkToml {
    /// `udpin:<ip:port>`, `udpout:<ip:port>` or `serial:<device>:<baud>` (default
    /// `udpin:0.0.0.0:14540`, where PX4 sends to an onboard computer).
    pub connection: String,
    /// `"auto"` (default), `"px4"` or `"ardupilot"`.
    pub autopilot: AutopilotKind,
    /// This link's MAVLink system id, 1..=255 (default 1: the vehicle's own system, as a
    /// companion computer is).
    pub system_id: u8,
    /// This link's component id, 1..=255 (default 191, `MAV_COMP_ID_ONBOARD_COMPUTER`).
    pub component_id: u8,
    /// The vehicle's system id, 0..=255 (default 0: the first autopilot heard).
    pub target_system: u8,
    /// No heartbeat from the vehicle for this long: the link is lost, s, [0.5, 10]
    /// (default 1.5; autopilots send 1 Hz).
    pub heartbeat_timeout_s: f64,
    /// Longest wait for the vehicle's first heartbeat, s, [1, 120] (default 10).
    pub connect_timeout_s: f64,
    /// Set-points sent at least this often, Hz, [2, 100] (default 20; PX4 leaves OFFBOARD
    /// below 2 Hz).
    pub setpoint_rate_hz: f64,
    /// A servo set-point older than this becomes zero velocity, s, [0.05, 1] (default 0.2).
    pub command_timeout_s: f64,
    /// Before asking PX4 for OFFBOARD, zero set-points are streamed for this long, s,
    /// [0.2, 5] (default 1).
    pub offboard_warmup_s: f64,
    /// A command without COMMAND_ACK is sent again after this long, s, [0.1, 5]
    /// (default 0.5), at most `command_retries` times, 0..=10 (default 4).
    pub command_retry_s: f64,
    /// See `command_retry_s`.
    pub command_retries: u32,
    /// `"auto"` (default), `"odometry"` or `"local_position"`.
    pub odometry: OdometrySource,
    /// Odometry rate asked for with `MAV_CMD_SET_MESSAGE_INTERVAL`, Hz, [10, 100]
    /// (default 50).
    pub odometry_rate_hz: f64,
    /// Take off at start-up (default true): arm, take off, take control. False: wait until
    /// the pilot has the vehicle airborne in OFFBOARD/GUIDED (holding until then).
    pub take_off: bool,
    /// Take-off altitude above the arming point, m, [1, 20] (default 2.5, PX4's
    /// `MIS_TAKEOFF_ALT`).
    pub takeoff_altitude_m: f64,
    /// Longest wait for each start-up step (arming, take-off, mode switch, the climb), s,
    /// [1, 120] (default 30).
    pub take_off_timeout_s: f64,
    /// After take-off, climb (or descend) to this altitude above the arming point before
    /// the servo starts, m, [0.5, safety.max_altitude_m); default none.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub climb_to_m: Option<f64>,
    /// `"land"` (default) or `"hover"` (PX4 Hold, ArduPilot stays GUIDED at zero
    /// velocity) when the servo stops.
    pub on_exit: ExitAction,
    /// Longest wait for the landing, s, [1, 300] (default 60).
    pub land_timeout_s: f64,
    /// Limits on the servo's set-points.
    pub safety: MavlinkSafetyToml,
    /// MAVLink 2 signing; absent: unsigned.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub signing: Option<MavlinkSigningToml>,
}

impl Default for MavlinkLinkToml {
    fn default() -> Self {
        Self {
            connection: "udpin:0.0.0.0:14540".into(),
            autopilot: AutopilotKind::Auto,
            system_id: 1,
            component_id: 191,
            target_system: 0,
            heartbeat_timeout_s: 1.5,
            connect_timeout_s: 10.0,
            setpoint_rate_hz: 20.0,
            command_timeout_s: 0.2,
            offboard_warmup_s: 1.0,
            command_retry_s: 0.5,
            command_retries: 4,
            odometry: OdometrySource::Auto,
            odometry_rate_hz: 50.0,
            take_off: true,
            takeoff_altitude_m: 2.5,
            take_off_timeout_s: 30.0,
            climb_to_m: None,
            on_exit: ExitAction::Land,
            land_timeout_s: 60.0,
            safety: MavlinkSafetyToml::default(),
            signing: None,
        }
    }
}

/// `[link.mavlink.safety]`, validated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MavlinkSafety {
    /// Horizontal speed, m/s.
    pub max_speed_m_s: f64,
    /// Vertical speed, m/s.
    pub max_vertical_speed_m_s: f64,
    /// Yaw rate, rad/s.
    pub max_yaw_rate_rad_s: f64,
    /// Ceiling above the arming point, m.
    pub max_altitude_m: f64,
    /// Battery floor for take-off, percent.
    pub battery_floor_pct: f64,
}

/// `[link.mavlink.signing]`, validated (the key is read when the link starts).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MavlinkSigning {
    /// The key file.
    pub key_file: String,
    /// Signature link id.
    pub link_id: u8,
    /// Accept unsigned messages from the vehicle.
    pub allow_unsigned: bool,
}

/// `[link.mavlink]`, validated.
#[derive(Clone, Debug, PartialEq)]
pub struct MavlinkLinkConfig {
    /// Where the vehicle is.
    pub connection: Connection,
    /// Which flight stack.
    pub autopilot: AutopilotKind,
    /// This link's system id.
    pub system_id: u8,
    /// This link's component id.
    pub component_id: u8,
    /// The vehicle's system id (0: the first autopilot heard).
    pub target_system: u8,
    /// Link lost after this long without a heartbeat, ns.
    pub heartbeat_timeout_ns: u64,
    /// Longest wait for the first heartbeat, ns.
    pub connect_timeout_ns: u64,
    /// Longest gap between set-points, ns.
    pub setpoint_period_ns: u64,
    /// A servo set-point older than this is replaced by zero velocity, ns.
    pub command_timeout_ns: u64,
    /// Zero set-points streamed before the OFFBOARD switch, ns.
    pub offboard_warmup_ns: u64,
    /// Command retry interval, ns.
    pub command_retry_ns: u64,
    /// Command retries.
    pub command_retries: u32,
    /// Odometry messages used.
    pub odometry: OdometrySource,
    /// Odometry interval asked for, microseconds.
    pub odometry_interval_us: u32,
    /// Take off at start-up.
    pub take_off: bool,
    /// Take-off altitude, m.
    pub takeoff_altitude_m: f64,
    /// Longest wait for each start-up step, ns.
    pub take_off_timeout_ns: u64,
    /// Altitude to reach before the servo starts, m.
    pub climb_to_m: Option<f64>,
    /// What happens when the servo stops.
    pub on_exit: ExitAction,
    /// Longest wait for the landing, ns.
    pub land_timeout_ns: u64,
    /// Limits on the servo's set-points.
    pub safety: MavlinkSafety,
    /// Signing, if on.
    pub signing: Option<MavlinkSigning>,
    /// Oldest usable vehicle state, ns (`link.state_timeout_s`).
    pub state_timeout_ns: u64,
}

impl MavlinkLinkToml {
    /// Validates the section; `prefix` is its dotted path (`link.mavlink`) for the errors,
    /// `state_timeout_ns` the link's `state_timeout_s`.
    pub fn resolve(
        &self,
        prefix: &str,
        state_timeout_ns: u64,
    ) -> Result<MavlinkLinkConfig, ConfigError> {
        let f = |name: &str| format!("{prefix}.{name}");
        let s = |name: &str, v: f64, lo: f64, hi: f64| -> Result<u64, ConfigError> {
            Ok(seconds_to_ns(finite_in(&f(name), v, lo, hi, "s")?))
        };
        let connection = Connection::parse(&self.connection)
            .map_err(|m| ConfigError::field(f("connection"), m))?;
        for (name, id) in [
            ("system_id", self.system_id),
            ("component_id", self.component_id),
        ] {
            if id == 0 {
                return Err(ConfigError::field(f(name), "must be within [1, 255]"));
            }
        }
        if self.command_retries > 10 {
            return Err(ConfigError::field(
                f("command_retries"),
                format!("must be within [0, 10] (got {})", self.command_retries),
            ));
        }
        let rate = finite_in(
            &f("setpoint_rate_hz"),
            self.setpoint_rate_hz,
            2.0,
            100.0,
            "Hz",
        )?;
        let odom = finite_in(
            &f("odometry_rate_hz"),
            self.odometry_rate_hz,
            10.0,
            100.0,
            "Hz",
        )?;
        let sf = self.safety;
        let sp = |name: &str| format!("{prefix}.safety.{name}");
        let pos = |name: &str, v: f64, hi: f64, unit: &str| -> Result<f64, ConfigError> {
            let v = finite_in(&sp(name), v, 0.0, hi, unit)?;
            if v <= 0.0 {
                return Err(ConfigError::field(sp(name), "must be positive"));
            }
            Ok(v)
        };
        let safety = MavlinkSafety {
            max_speed_m_s: pos("max_speed_m_s", sf.max_speed_m_s, 10.0, "m/s")?,
            max_vertical_speed_m_s: pos(
                "max_vertical_speed_m_s",
                sf.max_vertical_speed_m_s,
                3.0,
                "m/s",
            )?,
            max_yaw_rate_rad_s: pos("max_yaw_rate_rad_s", sf.max_yaw_rate_rad_s, 2.0, "rad/s")?,
            max_altitude_m: finite_in(&sp("max_altitude_m"), sf.max_altitude_m, 1.0, 120.0, "m")?,
            battery_floor_pct: finite_in(
                &sp("battery_floor_pct"),
                sf.battery_floor_pct,
                0.0,
                90.0,
                "%",
            )?,
        };
        let takeoff_altitude_m = finite_in(
            &f("takeoff_altitude_m"),
            self.takeoff_altitude_m,
            1.0,
            20.0,
            "m",
        )?;
        if takeoff_altitude_m >= safety.max_altitude_m {
            return Err(ConfigError::field(
                f("takeoff_altitude_m"),
                format!(
                    "{takeoff_altitude_m} m is at or above the link's ceiling \
                     ({prefix}.safety.max_altitude_m = {} m)",
                    safety.max_altitude_m
                ),
            ));
        }
        let climb_to_m = match self.climb_to_m {
            None => None,
            Some(m) => {
                let m = finite_in(&f("climb_to_m"), m, 0.5, safety.max_altitude_m, "m")?;
                if m >= safety.max_altitude_m {
                    return Err(ConfigError::field(
                        f("climb_to_m"),
                        format!(
                            "{m} m is at the link's ceiling ({prefix}.safety.max_altitude_m = {} m)",
                            safety.max_altitude_m
                        ),
                    ));
                }
                Some(m)
            }
        };
        let signing = match &self.signing {
            None => None,
            Some(g) => {
                if g.key_file.trim().is_empty() {
                    return Err(ConfigError::field(
                        format!("{prefix}.signing.key_file"),
                        "must name the key file",
                    ));
                }
                Some(MavlinkSigning {
                    key_file: g.key_file.clone(),
                    link_id: g.link_id,
                    allow_unsigned: g.allow_unsigned,
                })
            }
        };
        Ok(MavlinkLinkConfig {
            connection,
            autopilot: self.autopilot,
            system_id: self.system_id,
            component_id: self.component_id,
            target_system: self.target_system,
            heartbeat_timeout_ns: s("heartbeat_timeout_s", self.heartbeat_timeout_s, 0.5, 10.0)?,
            connect_timeout_ns: s("connect_timeout_s", self.connect_timeout_s, 1.0, 120.0)?,
            setpoint_period_ns: (1e9 / rate).round() as u64,
            command_timeout_ns: s("command_timeout_s", self.command_timeout_s, 0.05, 1.0)?,
            offboard_warmup_ns: s("offboard_warmup_s", self.offboard_warmup_s, 0.2, 5.0)?,
            command_retry_ns: s("command_retry_s", self.command_retry_s, 0.1, 5.0)?,
            command_retries: self.command_retries,
            odometry: self.odometry,
            odometry_interval_us: (1e6 / odom).round() as u32,
            take_off: self.take_off,
            takeoff_altitude_m,
            take_off_timeout_ns: s("take_off_timeout_s", self.take_off_timeout_s, 1.0, 120.0)?,
            climb_to_m,
            on_exit: self.on_exit,
            land_timeout_ns: s("land_timeout_s", self.land_timeout_s, 1.0, 300.0)?,
            safety,
            signing,
            state_timeout_ns,
        })
    }
}

impl MavlinkLinkConfig {
    /// The defaults of [`MavlinkLinkToml`] with `connection`, validated (tests, tools).
    pub fn with_connection(connection: &str) -> Result<Self, ConfigError> {
        MavlinkLinkToml {
            connection: connection.into(),
            ..MavlinkLinkToml::default()
        }
        .resolve("link.mavlink", 300_000_000)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_of(edit: impl Fn(&mut MavlinkLinkToml)) -> String {
        let mut t = MavlinkLinkToml::default();
        edit(&mut t);
        match t.resolve("link.mavlink", 1) {
            Err(ConfigError::Field { field, .. }) => field,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn connections_parse_and_bad_ones_say_why() {
        assert_eq!(
            Connection::parse("udpin:0.0.0.0:14540"),
            Ok(Connection::UdpIn("0.0.0.0:14540".parse().unwrap()))
        );
        assert_eq!(
            Connection::parse("udpout:127.0.0.1:14580"),
            Ok(Connection::UdpOut("127.0.0.1:14580".parse().unwrap()))
        );
        assert_eq!(
            Connection::parse("serial:/dev/ttyAMA0:921600"),
            Ok(Connection::Serial {
                device: "/dev/ttyAMA0".into(),
                baud: 921_600
            })
        );
        for bad in [
            "tcp:1.2.3.4:5",
            "udpout:0.0.0.0:14540",
            "udpout:127.0.0.1:0",
            "udpin:nowhere",
            "serial:/dev/ttyS0",
            "serial:/dev/ttyS0:12",
            "serial::57600",
            "14540",
        ] {
            assert!(Connection::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn the_defaults_resolve_and_bad_values_name_their_field() {
        let r = MavlinkLinkToml::default()
            .resolve("link.mavlink", 7)
            .unwrap();
        assert_eq!(r.setpoint_period_ns, 50_000_000);
        assert_eq!(r.odometry_interval_us, 20_000);
        assert_eq!(r.state_timeout_ns, 7);
        assert_eq!(r.component_id, 191);
        assert_eq!(
            field_of(|t| t.connection = "x".into()),
            "link.mavlink.connection"
        );
        assert_eq!(field_of(|t| t.system_id = 0), "link.mavlink.system_id");
        assert_eq!(
            field_of(|t| t.setpoint_rate_hz = 1.0),
            "link.mavlink.setpoint_rate_hz"
        );
        assert_eq!(
            field_of(|t| t.heartbeat_timeout_s = f64::NAN),
            "link.mavlink.heartbeat_timeout_s"
        );
        assert_eq!(
            field_of(|t| t.command_retries = 11),
            "link.mavlink.command_retries"
        );
        assert_eq!(
            field_of(|t| t.safety.max_speed_m_s = 0.0),
            "link.mavlink.safety.max_speed_m_s"
        );
        assert_eq!(
            field_of(|t| t.climb_to_m = Some(10.0)),
            "link.mavlink.climb_to_m"
        );
        assert_eq!(
            field_of(|t| t.takeoff_altitude_m = 12.0),
            "link.mavlink.takeoff_altitude_m"
        );
        assert_eq!(
            field_of(|t| {
                t.signing = Some(MavlinkSigningToml {
                    key_file: " ".into(),
                    link_id: 1,
                    allow_unsigned: false,
                })
            }),
            "link.mavlink.signing.key_file"
        );
    }

    #[test]
    fn the_section_reads_from_toml() {
        let t: MavlinkLinkToml = toml::from_str(
            "connection = \"serial:/dev/ttyACM0:57600\"\nautopilot = \"ardupilot\"\n\
             odometry = \"local_position\"\n[signing]\nkey_file = \"k\"\n",
        )
        .unwrap();
        let r = t.resolve("link.mavlink", 1).unwrap();
        assert_eq!(r.autopilot, AutopilotKind::Ardupilot);
        assert_eq!(r.odometry, OdometrySource::LocalPosition);
        assert_eq!(r.signing.unwrap().link_id, 1);
        assert!(toml::from_str::<MavlinkLinkToml>("bogus = 1").is_err());
    }
}
