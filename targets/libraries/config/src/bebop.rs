//! `[link.bebop.arsdk]`: the Bebop link's own configuration (`crossvs-bebop`'s
//! `BebopLink::connect` takes it): the drone's address, the link's timeouts, the settings
//! pushed to the drone, the safety limits the link enforces and the velocity tracker's
//! gains. One typed struct, TOML friendly, validated once ([`BebopConfig::validate`]).

use std::net::SocketAddr;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::error::check_within;

/// A value of [`BebopConfig`] outside its documented range.
#[derive(Clone, Debug, PartialEq, Error)]
#[error("config `{field}` = {value} is outside [{min}, {max}]")]
pub struct BebopConfigError {
    /// Field path.
    pub field: &'static str,
    /// Value found.
    pub value: f64,
    /// Smallest allowed.
    pub min: f64,
    /// Largest allowed.
    pub max: f64,
}

/// `value` finite and within `[min, max]` ([`check_within`]), else the error naming `field`.
fn check(field: &'static str, value: f64, min: f64, max: f64) -> Result<(), BebopConfigError> {
    match check_within(value, min, max, "") {
        Ok(_) => Ok(()),
        Err(_) => Err(BebopConfigError {
            field,
            value,
            min,
            max,
        }),
    }
}

/// Settings pushed to the drone after each (re)connection, each confirmed by its
/// `*Changed` state.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DroneSettingsConfig {
    /// MaxTilt, degrees; 100 % PCMD roll/pitch. Default 15, range 5..=35.
    pub max_tilt_deg: f32,
    /// MaxVerticalSpeed, m/s; 100 % gaz. Default 1.0, range 0.5..=6.
    pub max_vertical_speed_m_s: f32,
    /// MaxRotationSpeed, deg/s; 100 % yaw. Default 100, range 10..=200.
    pub max_rotation_speed_deg_s: f32,
    /// MaxAltitude above take-off, m (the drone's own ceiling). Default 10, range 0.5..=150.
    pub max_altitude_m: f32,
}

impl Default for DroneSettingsConfig {
    fn default() -> Self {
        Self {
            max_tilt_deg: 15.0,
            max_vertical_speed_m_s: 1.0,
            max_rotation_speed_deg_s: 100.0,
            max_altitude_m: 10.0,
        }
    }
}

/// Limits the link enforces on every servo command, whatever the servo asks.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyLimits {
    /// Largest horizontal speed commanded, m/s. Default 2.0, range 0..=10.
    pub max_speed_m_s: f64,
    /// Largest vertical speed commanded, m/s. Default 1.0, range 0..=6.
    pub max_vertical_speed_m_s: f64,
    /// Largest yaw rate commanded, rad/s. Default 1.0, range 0..=3.5.
    pub max_yaw_rate_rad_s: f64,
    /// No climb commanded at or above this altitude above take-off, m. Default 8, range 0.5..=150.
    pub max_altitude_m: f64,
    /// No outward motion commanded at or beyond this horizontal distance from the
    /// take-off point, m. Default 20, range 1..=1000.
    pub geofence_radius_m: f64,
    /// Near the ceiling or the fence, the speed towards it is limited to the remaining
    /// distance divided by this time, s. Default 1.0, range 0.1..=10.
    pub boundary_lookahead_s: f64,
    /// At or below this battery charge the link lands the drone, percent. Default 15, range 0..=50.
    pub battery_floor_pct: f64,
}

impl Default for SafetyLimits {
    fn default() -> Self {
        Self {
            max_speed_m_s: 2.0,
            max_vertical_speed_m_s: 1.0,
            max_yaw_rate_rad_s: 1.0,
            max_altitude_m: 8.0,
            geofence_radius_m: 20.0,
            boundary_lookahead_s: 1.0,
            battery_floor_pct: 15.0,
        }
    }
}

/// Gains of the velocity tracking loop (`crossvs_bebop::tracking::VelocityTracker`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackingGains {
    /// Tilt per velocity error, rad per m/s. Default 0.16, range 0..=1.
    pub kp_rad_per_m_s: f64,
    /// Tilt per integrated velocity error, rad per m. Default 0.05, range 0..=1.
    pub ki_rad_per_m: f64,
    /// The integral only runs while the velocity error is within this band, m/s.
    /// Default 0.3, range 0..=5.
    pub integral_band_m_s: f64,
    /// Linear drag assumed by the feed-forward tilt `atan(drag * v / g)`, 1/s.
    /// Default 0.43 (Bebop 2), range 0..=2.
    pub drag_per_s: f64,
    /// Extra gaz per vertical velocity error, fraction of MaxVerticalSpeed per m/s.
    /// Default 0.3, range 0..=2.
    pub kp_vertical: f64,
    /// A servo command older than this is replaced by hover, ms. Default 200, range 20..=2000.
    pub command_timeout_ms: u64,
}

impl Default for TrackingGains {
    fn default() -> Self {
        Self {
            kp_rad_per_m_s: 0.16,
            ki_rad_per_m: 0.05,
            integral_band_m_s: 0.3,
            drag_per_s: 0.43,
            kp_vertical: 0.3,
            command_timeout_ms: 200,
        }
    }
}

/// Everything `crossvs_bebop::client::BebopLink::connect` needs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BebopConfig {
    /// The drone's TCP handshake address. Default 192.168.42.1:44444.
    pub drone: SocketAddr,
    /// Local UDP port for drone-to-controller frames (0: any free port). Default 43210.
    pub d2c_port: u16,
    /// Name sent in the handshake.
    pub controller_name: String,
    /// Handshake timeout, ms (libARDiscovery: 5000). Range 100..=30000.
    pub connect_timeout_ms: u64,
    /// The link is lost after this long with nothing received, ms. Default 1000, range 200..=10000.
    pub link_timeout_ms: u64,
    /// Time between reconnection attempts while the link is lost, ms. Default 250, range 50..=5000.
    pub reconnect_interval_ms: u64,
    /// PCMD period, ms (Parrot: 25). Range 10..=100.
    pub pcmd_period_ms: u64,
    /// Also send a PCMD as soon as a new set-point arrives (at most one every
    /// `crossvs_bebop::client::EARLY_PCMD_MIN_INTERVAL_MS`), then resume the period from there:
    /// cuts the wait for the next periodic PCMD (half a period on average) from the
    /// command's latency. Default false: PCMDs strictly every `pcmd_period_ms`, as
    /// Parrot's own clients send them.
    pub pcmd_on_new_setpoint: bool,
    /// How long to wait for each setting's confirmation, ms. Default 2000, range 100..=10000.
    pub settings_timeout_ms: u64,
    /// Settings pushed after each connection.
    pub settings: DroneSettingsConfig,
    /// Safety limits.
    pub safety: SafetyLimits,
    /// Velocity tracking gains.
    pub tracking: TrackingGains,
}

impl Default for BebopConfig {
    fn default() -> Self {
        Self {
            drone: SocketAddr::from(([192, 168, 42, 1], 44444)),
            d2c_port: 43210,
            controller_name: "crossvs".into(),
            connect_timeout_ms: 5000,
            link_timeout_ms: 1000,
            reconnect_interval_ms: 250,
            pcmd_period_ms: 25,
            pcmd_on_new_setpoint: false,
            settings_timeout_ms: 2000,
            settings: DroneSettingsConfig::default(),
            safety: SafetyLimits::default(),
            tracking: TrackingGains::default(),
        }
    }
}

impl BebopConfig {
    /// A default configuration for the drone (or emulator) at `drone`.
    pub fn for_drone(drone: SocketAddr) -> Self {
        Self {
            drone,
            ..Self::default()
        }
    }

    /// Checks every field against its documented range.
    pub fn validate(&self) -> Result<(), BebopConfigError> {
        let s = &self.settings;
        check(
            "connect_timeout_ms",
            self.connect_timeout_ms as f64,
            100.0,
            30_000.0,
        )?;
        check(
            "link_timeout_ms",
            self.link_timeout_ms as f64,
            200.0,
            10_000.0,
        )?;
        check(
            "reconnect_interval_ms",
            self.reconnect_interval_ms as f64,
            50.0,
            5_000.0,
        )?;
        check("pcmd_period_ms", self.pcmd_period_ms as f64, 10.0, 100.0)?;
        check(
            "settings_timeout_ms",
            self.settings_timeout_ms as f64,
            100.0,
            10_000.0,
        )?;
        check(
            "settings.max_tilt_deg",
            f64::from(s.max_tilt_deg),
            5.0,
            35.0,
        )?;
        check(
            "settings.max_vertical_speed_m_s",
            f64::from(s.max_vertical_speed_m_s),
            0.5,
            6.0,
        )?;
        check(
            "settings.max_rotation_speed_deg_s",
            f64::from(s.max_rotation_speed_deg_s),
            10.0,
            200.0,
        )?;
        check(
            "settings.max_altitude_m",
            f64::from(s.max_altitude_m),
            0.5,
            150.0,
        )?;
        let l = &self.safety;
        check("safety.max_speed_m_s", l.max_speed_m_s, 0.0, 10.0)?;
        check(
            "safety.max_vertical_speed_m_s",
            l.max_vertical_speed_m_s,
            0.0,
            6.0,
        )?;
        check("safety.max_yaw_rate_rad_s", l.max_yaw_rate_rad_s, 0.0, 3.5)?;
        check("safety.max_altitude_m", l.max_altitude_m, 0.5, 150.0)?;
        check("safety.geofence_radius_m", l.geofence_radius_m, 1.0, 1000.0)?;
        check(
            "safety.boundary_lookahead_s",
            l.boundary_lookahead_s,
            0.1,
            10.0,
        )?;
        check("safety.battery_floor_pct", l.battery_floor_pct, 0.0, 50.0)?;
        let g = &self.tracking;
        check("tracking.kp_rad_per_m_s", g.kp_rad_per_m_s, 0.0, 1.0)?;
        check("tracking.ki_rad_per_m", g.ki_rad_per_m, 0.0, 1.0)?;
        check("tracking.integral_band_m_s", g.integral_band_m_s, 0.0, 5.0)?;
        check("tracking.drag_per_s", g.drag_per_s, 0.0, 2.0)?;
        check("tracking.kp_vertical", g.kp_vertical, 0.0, 2.0)?;
        check(
            "tracking.command_timeout_ms",
            g.command_timeout_ms as f64,
            20.0,
            2000.0,
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_toml_round_trips() {
        let c = BebopConfig::default();
        c.validate().unwrap();
        let text = toml::to_string(&c).unwrap();
        let back: BebopConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, c);
        let partial: BebopConfig =
            toml::from_str("drone = \"127.0.0.1:44444\"\n[safety]\nmax_speed_m_s = 1.0\n").unwrap();
        assert_eq!(partial.safety.max_speed_m_s, 1.0);
        assert_eq!(partial.safety.geofence_radius_m, 20.0);
        assert!(toml::from_str::<BebopConfig>("bogus = 1").is_err());
    }

    #[test]
    fn out_of_range_is_a_typed_error() {
        let mut c = BebopConfig::default();
        c.safety.max_speed_m_s = f64::NAN;
        assert_eq!(c.validate().unwrap_err().field, "safety.max_speed_m_s");
        let mut c = BebopConfig::default();
        c.settings.max_tilt_deg = 40.0;
        assert_eq!(c.validate().unwrap_err().field, "settings.max_tilt_deg");
    }
}
