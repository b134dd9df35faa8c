//! What the emulated vehicle sends: its heartbeat and its message streams at rates a
//! client may change (`MAV_CMD_SET_MESSAGE_INTERVAL`), from the true state: the local
//! NED frame's origin is where it booted, its attitude is the flight model's.

use super::Vehicle;
use crate::autopilot::Autopilot;
use crate::codec::dialect::{
    MavBatteryFunction, MavBatteryType, MavFrame, MavLandedState, MavMessage, MavModeFlag,
    MavProtocolCapability, MavState, MavSysStatusSensor, MavType, MavVtolState, ATTITUDE_DATA,
    ATTITUDE_QUATERNION_DATA, AUTOPILOT_VERSION_DATA, BATTERY_STATUS_DATA, EXTENDED_SYS_STATE_DATA,
    GLOBAL_POSITION_INT_DATA, HEARTBEAT_DATA, HOME_POSITION_DATA, LOCAL_POSITION_NED_DATA,
    ODOMETRY_DATA, SYS_STATUS_DATA,
};
use crate::convert::{
    attitude_flu_to_ned, nwu_to_ned, quat_frd_ned_to_flu_nwu, quat_from_rpy, quat_rotate,
};
use crossvs_bebop::message::FlyingState;

/// Which odometry messages stream by default.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum OdometryStreams {
    /// `ODOMETRY` and `LOCAL_POSITION_NED` + `ATTITUDE` (PX4 on an onboard link).
    #[default]
    Both,
    /// `ODOMETRY` only.
    Odometry,
    /// `LOCAL_POSITION_NED` + `ATTITUDE` only (ArduPilot's usual streams).
    LocalPosition,
}

/// Streamed message ids, in the order they go out within a step.
const STREAMED: [u32; 10] = [0, 1, 30, 31, 32, 33, 147, 242, 245, 331];

/// Message intervals (seconds, `None`: off) and when each is due next (model time).
#[derive(Clone, Debug, PartialEq)]
pub struct Streams {
    interval_s: [Option<f64>; 10],
    default_s: [Option<f64>; 10],
    next_s: [f64; 10],
}

impl Default for Streams {
    fn default() -> Self {
        Self::new(OdometryStreams::Both, 50.0)
    }
}

impl Streams {
    /// The defaults: heartbeat, SYS_STATUS, BATTERY_STATUS 1 Hz, the odometry messages at
    /// `odometry_hz`, ATTITUDE_QUATERNION 10 Hz, GLOBAL_POSITION_INT 10 Hz,
    /// EXTENDED_SYS_STATE 5 Hz, HOME_POSITION 0.5 Hz.
    pub fn new(odometry: OdometryStreams, odometry_hz: f64) -> Self {
        let odom = Some(1.0 / odometry_hz);
        let (lpn, od) = match odometry {
            OdometryStreams::Both => (odom, odom),
            OdometryStreams::Odometry => (None, odom),
            OdometryStreams::LocalPosition => (odom, None),
        };
        let default_s = [
            Some(1.0),
            Some(1.0),
            lpn,
            Some(0.1),
            lpn,
            Some(0.1),
            Some(1.0),
            Some(2.0),
            Some(0.2),
            od,
        ];
        Self {
            interval_s: default_s,
            default_s,
            next_s: [0.0; 10],
        }
    }

    fn index(id: u32) -> Option<usize> {
        STREAMED.iter().position(|&s| s == id)
    }

    /// `MAV_CMD_SET_MESSAGE_INTERVAL`: `interval_us` -1 off, 0 the default, else the
    /// interval. False for a message this vehicle does not stream or a bad interval.
    pub fn set_interval(&mut self, id: f32, interval_us: f32) -> bool {
        if !(id.is_finite() && id >= 0.0 && interval_us.is_finite()) {
            return false;
        }
        let Some(i) = Self::index(id as u32) else {
            return false;
        };
        self.interval_s[i] = if interval_us == -1.0 {
            None
        } else if interval_us == 0.0 {
            self.default_s[i]
        } else if interval_us >= 1000.0 {
            Some(f64::from(interval_us) * 1e-6)
        } else {
            return false;
        };
        true
    }

    /// The interval of a message, s.
    pub fn interval_s(&self, id: u32) -> Option<f64> {
        Self::index(id).and_then(|i| self.interval_s[i])
    }
}

impl Vehicle {
    /// Sets which odometry streams run by default and at what rate (the binary's flags).
    pub fn set_streams(&mut self, streams: Streams) {
        self.streams = streams;
    }

    /// The messages due at the current model time (heartbeat included), in `out`.
    pub fn telemetry(&mut self, out: &mut Vec<MavMessage>) {
        let t = self.time_s();
        for (i, &id) in STREAMED.iter().enumerate() {
            let Some(interval) = self.streams.interval_s[i] else {
                continue;
            };
            if t + 1e-9 < self.streams.next_s[i] {
                continue;
            }
            self.streams.next_s[i] = (self.streams.next_s[i] + interval).max(t);
            if let Some(m) = self.message(id) {
                out.push(m);
            }
        }
    }

    pub(super) fn one_message(&self, id: f32) -> Option<MavMessage> {
        (id.is_finite() && id >= 0.0)
            .then(|| self.message(id as u32))
            .flatten()
    }

    fn boot_ms(&self) -> u32 {
        (self.time_s() * 1e3) as u32
    }

    fn ned(&self) -> ([f64; 3], [f64; 3]) {
        let p = self.pose();
        let h = self.home_nwu;
        let d = [
            p.position_m[0] - h[0],
            p.position_m[1] - h[1],
            p.position_m[2] - h[2],
        ];
        (nwu_to_ned(d), nwu_to_ned(p.velocity_m_s))
    }

    /// Body rates FRD: the model's yaw rate (roll and pitch rates are not modelled).
    fn rates_frd(&self) -> [f32; 3] {
        [0.0, 0.0, -self.pose().yaw_rate as f32]
    }

    fn landed_state(&self) -> MavLandedState {
        match self.flying_state() {
            FlyingState::Landed => MavLandedState::MAV_LANDED_STATE_ON_GROUND,
            FlyingState::TakingOff => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
            FlyingState::Landing | FlyingState::EmergencyLanding => {
                MavLandedState::MAV_LANDED_STATE_LANDING
            }
            _ => MavLandedState::MAV_LANDED_STATE_IN_AIR,
        }
    }

    /// The heartbeat.
    pub fn heartbeat(&self) -> MavMessage {
        let mut base_mode = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
        if self.armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        if self.in_control_mode() {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: self.custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: self.config.autopilot.mav_autopilot(),
            base_mode,
            system_status: if self.armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        })
    }

    fn message(&self, id: u32) -> Option<MavMessage> {
        let p = self.pose();
        let (pos, vel) = self.ned();
        let [roll, pitch, yaw] = attitude_flu_to_ned(p.roll, p.pitch, p.yaw);
        let q_ned = quat_frd_ned_to_flu_nwu(quat_from_rpy(p.roll, p.pitch, p.yaw));
        let [rr, pr, yr] = self.rates_frd();
        let f = |v: [f64; 3]| v.map(|x| x as f32);
        let [x, y, z] = f(pos);
        let [vx, vy, vz] = f(vel);
        let battery = self.drone.battery_pct().round() as i8;
        Some(match id {
            0 => self.heartbeat(),
            1 => {
                let sensors = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_MAG
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS;
                // The pre-arm checks: present and enabled, healthy while arming would pass.
                let prearm = MavSysStatusSensor::MAV_SYS_STATUS_PREARM_CHECK;
                let health = if self.armable() {
                    sensors | prearm
                } else {
                    sensors
                };
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors | prearm,
                    onboard_control_sensors_enabled: sensors | prearm,
                    onboard_control_sensors_health: health,
                    load: 200,
                    voltage_battery: 15_800,
                    current_battery: if self.armed { 1_200 } else { 50 },
                    battery_remaining: battery,
                    ..Default::default()
                })
            }
            30 => MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms: self.boot_ms(),
                roll: roll as f32,
                pitch: pitch as f32,
                yaw: yaw as f32,
                rollspeed: rr,
                pitchspeed: pr,
                yawspeed: yr,
            }),
            31 => MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                time_boot_ms: self.boot_ms(),
                q1: q_ned[0] as f32,
                q2: q_ned[1] as f32,
                q3: q_ned[2] as f32,
                q4: q_ned[3] as f32,
                rollspeed: rr,
                pitchspeed: pr,
                yawspeed: yr,
            }),
            32 => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms: self.boot_ms(),
                x,
                y,
                z,
                vx,
                vy,
                vz,
            }),
            33 => {
                let [lat, lon, alt] = self.config.home;
                let r = 6_378_137.0;
                let lat_deg = lat + (pos[0] / r).to_degrees();
                let lon_deg = lon + (pos[1] / (r * lat.to_radians().cos())).to_degrees();
                let hdg = yaw.to_degrees().rem_euclid(360.0);
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: self.boot_ms(),
                    lat: (lat_deg * 1e7).round() as i32,
                    lon: (lon_deg * 1e7).round() as i32,
                    alt: ((alt - pos[2]) * 1e3).round() as i32,
                    relative_alt: (-pos[2] * 1e3).round() as i32,
                    vx: (vel[0] * 100.0).round() as i16,
                    vy: (vel[1] * 100.0).round() as i16,
                    vz: (vel[2] * 100.0).round() as i16,
                    hdg: (hdg * 100.0).round() as u16,
                })
            }
            147 => MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                current_consumed: -1,
                energy_consumed: -1,
                temperature: i16::MAX,
                voltages: [
                    3_950,
                    3_950,
                    3_950,
                    3_950,
                    u16::MAX,
                    u16::MAX,
                    u16::MAX,
                    u16::MAX,
                    u16::MAX,
                    u16::MAX,
                ],
                current_battery: -1,
                id: 0,
                battery_function: MavBatteryFunction::MAV_BATTERY_FUNCTION_ALL,
                mavtype: MavBatteryType::MAV_BATTERY_TYPE_LIPO,
                battery_remaining: battery,
            }),
            148 => MavMessage::AUTOPILOT_VERSION(AUTOPILOT_VERSION_DATA {
                capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                    | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MISSION_INT
                    | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                    | match self.config.autopilot {
                        // How integer parameters travel in PARAM_VALUE's float (`params`).
                        Autopilot::Px4 => {
                            MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                        }
                        Autopilot::ArduPilot => {
                            MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                        }
                    },
                uid: 0x00C0_55F5,
                flight_sw_version: match self.config.autopilot {
                    Autopilot::Px4 => 0x010F_00FF,
                    Autopilot::ArduPilot => 0x0405_00FF,
                },
                ..Default::default()
            }),
            242 => {
                let [lat, lon, alt] = self.config.home;
                MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                    latitude: (lat * 1e7).round() as i32,
                    longitude: (lon * 1e7).round() as i32,
                    altitude: (alt * 1e3).round() as i32,
                    q: [1.0, 0.0, 0.0, 0.0],
                    ..Default::default()
                })
            }
            245 => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_MC,
                landed_state: self.landed_state(),
            }),
            331 => {
                // Velocity in the body frame (child_frame_id BODY_FRD), as PX4 sends it.
                let inv = [q_ned[0], -q_ned[1], -q_ned[2], -q_ned[3]];
                let vb = f(quat_rotate(inv, vel));
                MavMessage::ODOMETRY(ODOMETRY_DATA {
                    time_usec: (self.time_s() * 1e6) as u64,
                    x,
                    y,
                    z,
                    q: q_ned.map(|c| c as f32),
                    vx: vb[0],
                    vy: vb[1],
                    vz: vb[2],
                    rollspeed: rr,
                    pitchspeed: pr,
                    yawspeed: yr,
                    pose_covariance: [f32::NAN; 21],
                    velocity_covariance: [f32::NAN; 21],
                    frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
                    child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
                })
            }
            _ => return None,
        })
    }
}
