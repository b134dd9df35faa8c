//! The emulated vehicle, sans-IO: an autopilot that behaves as PX4 does in offboard
//! control (or, [`Autopilot::ArduPilot`], as ArduCopter in GUIDED) on the Bebop
//! emulator's flight model (`crossvs_bebop::emu::Drone`), flown by the Bebop link's
//! velocity loop (`crossvs_bebop::tracking::VelocityTracker`, PI + tilt feed-forward):
//! the autopilot's own velocity controller. The `crossvs-mavlink-emu` binary adds the
//! socket, the clock, signing and the truth logs.
//!
//! **Rules** (what a companion computer meets on the real autopilots):
//! - Arming (`MAV_CMD_COMPONENT_ARM_DISARM`) only on the ground, in a mode that allows it
//!   (PX4: Hold, Position, Altitude, Take-off, Offboard; ArduPilot: GUIDED, LOITER,
//!   ALT_HOLD, STABILIZE); disarming only on the ground. An armed vehicle that does not
//!   take off within `disarm_preflight_s` (PX4 `COM_DISARM_PRFLT`, 10 s) disarms, as
//!   does one landed for `disarm_landed_s` (PX4 `COM_DISARM_LAND`, 2 s).
//! - Take-off (`MAV_CMD_NAV_TAKEOFF`): armed and on the ground; PX4 climbs in
//!   AUTO.TAKEOFF to `param7` (AMSL) or `takeoff_altitude_m` (`MIS_TAKEOFF_ALT`), then
//!   holds in AUTO.LOITER; ArduPilot only in GUIDED, to `param7` above home, and stays in
//!   GUIDED. Refused otherwise (PX4 `DENIED`, ArduPilot `FAILED`).
//! - PX4 refuses OFFBOARD (`TEMPORARILY_REJECTED`, "Switching to Offboard is currently
//!   not available") unless a set-point arrived within `COM_OF_LOSS_T`; in OFFBOARD, a
//!   set-point stream silent for `COM_OF_LOSS_T` (`offboard_loss_s`, 1 s) is the
//!   offboard-loss failsafe: the vehicle switches to Hold (AUTO.LOITER: `COM_OBL_RC_ACT`
//!   Position, Altitude or Manual without RC, or Hold) or lands (`COM_OBL_RC_ACT` Land)
//!   and says so. ArduPilot's GUIDED flies a velocity
//!   for `guided_timeout_s` (3 s, `GUID_TIMEOUT`), then stops and holds, still in GUIDED.
//! - Set-points (`SET_POSITION_TARGET_LOCAL_NED`): velocity with or without yaw rate
//!   (position and acceleration ignored), in `MAV_FRAME_BODY_NED`, `BODY_OFFSET_NED`,
//!   `BODY_FRD` (the heading frame) or `LOCAL_NED`; other masks and frames are counted
//!   and ignored. They are flown only in OFFBOARD/GUIDED while airborne.
//! - Landing (`MAV_CMD_NAV_LAND`, or the mode AUTO.LAND / LAND): descend, touch down,
//!   disarm.
//! - Parameters ([`params`]): the parameter protocol for the few that change the rules
//!   above (`MIS_TAKEOFF_ALT`, `COM_OF_LOSS_T`, `COM_OBL_RC_ACT`, `GUID_TIMEOUT`, ...).
//! - Missions: none. `MISSION_REQUEST_LIST` is answered with a count of 0,
//!   `MISSION_CLEAR_ALL` with `MISSION_ACK` accepted, as an autopilot with nothing uploaded
//!   answers a ground station that asks.

use crate::autopilot::{px4, Autopilot};
use crate::codec::dialect::{
    CopterMode, MavCmd, MavFrame, MavMessage, MavMissionResult, MavResult, MavSeverity,
    PositionTargetTypemask, COMMAND_ACK_DATA, COMMAND_LONG_DATA, MISSION_ACK_DATA,
    MISSION_COUNT_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA, STATUSTEXT_DATA,
};
use crate::convert::{rotate_z, setpoint_body_ned_to_flu, Setpoint4};
use crossvs_bebop::emu::{Drone, ModelParams, TruePose};
use crossvs_bebop::message::{FlyingState, Message, Pcmd};
use crossvs_bebop::tracking::{TrackerInput, VelocityTracker};

pub mod params;
mod telemetry;
pub use params::Params;
pub use telemetry::{OdometryStreams, Streams};

/// PX4's `COM_OBL_RC_ACT`, the offboard-loss action, as far as the emulator flies it. It
/// has no RC: the modes that need a pilot (Position, Altitude, Manual) fall back to Hold,
/// as PX4 does without RC. Return, Terminate and Disarm are not emulated (a `PARAM_SET` of
/// them is refused).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum OffboardLossAction {
    /// 0, PX4's default: Position mode, which needs RC: Hold here.
    #[default]
    Position,
    /// 1: Altitude mode (needs RC: Hold here).
    Altitude,
    /// 2: Manual (needs RC: Hold here).
    Manual,
    /// 4: Land.
    Land,
    /// 5: Hold.
    Hold,
}

impl OffboardLossAction {
    /// Its `COM_OBL_RC_ACT` value.
    pub fn px4_value(self) -> i32 {
        match self {
            Self::Position => 0,
            Self::Altitude => 1,
            Self::Manual => 2,
            Self::Land => 4,
            Self::Hold => 5,
        }
    }

    /// The action of a `COM_OBL_RC_ACT` value, if the emulator flies it.
    pub fn from_px4(value: f64) -> Option<Self> {
        [
            Self::Position,
            Self::Altitude,
            Self::Manual,
            Self::Land,
            Self::Hold,
        ]
        .into_iter()
        .find(|a| f64::from(a.px4_value()) == value)
    }

    /// It lands (else it holds).
    pub fn lands(self) -> bool {
        self == Self::Land
    }
}

/// Who sent a message (its header): replies are addressed to it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Source {
    /// Its system id.
    pub system_id: u8,
    /// Its component id.
    pub component_id: u8,
}

/// The emulated autopilot's parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EmuConfig {
    /// PX4 (default) or ArduPilot.
    pub autopilot: Autopilot,
    /// Its system id (1).
    pub system_id: u8,
    /// Its component id (1, `MAV_COMP_ID_AUTOPILOT1`).
    pub component_id: u8,
    /// PX4 `COM_OF_LOSS_T`, s (1.0).
    pub offboard_loss_s: f64,
    /// PX4 `COM_OBL_RC_ACT` (Position: Hold without RC).
    pub offboard_loss_action: OffboardLossAction,
    /// ArduPilot `GUID_TIMEOUT`, s (3.0).
    pub guided_timeout_s: f64,
    /// PX4 `MIS_TAKEOFF_ALT`, m (2.5).
    pub takeoff_altitude_m: f64,
    /// PX4 `COM_DISARM_LAND`, s (2.0).
    pub disarm_landed_s: f64,
    /// PX4 `COM_DISARM_PRFLT`, s (10.0).
    pub disarm_preflight_s: f64,
    /// Max tilt of the velocity loop, degrees (20).
    pub max_tilt_deg: f64,
    /// Max vertical speed, m/s (2).
    pub max_vertical_speed_m_s: f64,
    /// Max yaw rate, deg/s (90).
    pub max_yaw_rate_deg_s: f64,
    /// Home: latitude, longitude (degrees), altitude AMSL (m).
    pub home: [f64; 3],
}

impl Default for EmuConfig {
    fn default() -> Self {
        Self {
            autopilot: Autopilot::Px4,
            system_id: 1,
            component_id: 1,
            offboard_loss_s: 1.0,
            offboard_loss_action: OffboardLossAction::default(),
            guided_timeout_s: 3.0,
            takeoff_altitude_m: 2.5,
            disarm_landed_s: 2.0,
            disarm_preflight_s: 10.0,
            max_tilt_deg: 20.0,
            max_vertical_speed_m_s: 2.0,
            max_yaw_rate_deg_s: 90.0,
            // Zurich airfield, where PX4's SITL starts.
            home: [47.397_742, 8.545_594, 488.0],
        }
    }
}

/// What the emulated vehicle counted.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EmuCounts {
    /// Set-points accepted (the offboard signal).
    pub setpoints: u64,
    /// Set-points ignored: wrong mask, frame, target or non-finite.
    pub setpoints_ignored: u64,
    /// Commands handled.
    pub commands: u64,
    /// Commands refused (any result but ACCEPTED).
    pub refused: u64,
    /// Offboard-loss failsafes (PX4) or guided timeouts (ArduPilot).
    pub failsafes: u64,
    /// Parameters changed (`PARAM_SET`).
    pub params_set: u64,
    /// `PARAM_SET`s refused (out of range, read only, not emulated).
    pub params_refused: u64,
}

/// The emulated vehicle. Time is the flight model's, advanced by [`Vehicle::step`].
#[derive(Clone, Debug)]
pub struct Vehicle {
    config: EmuConfig,
    drone: Drone,
    tracker: VelocityTracker,
    home_nwu: [f64; 3],
    armed: bool,
    flew_since_armed: bool,
    landed_since_s: Option<f64>,
    custom_mode: u32,
    setpoint: Option<(Setpoint4, f64)>,
    failsafe: bool,
    counts: EmuCounts,
    texts: Vec<(MavSeverity, String)>,
    streams: Streams,
}

impl Vehicle {
    /// A disarmed vehicle on the ground at `position_nwu` (the local frame's origin),
    /// heading `yaw_nwu` (counter-clockwise from north), in PX4's Hold or ArduPilot's
    /// STABILIZE.
    pub fn new(
        config: EmuConfig,
        params: ModelParams,
        position_nwu: [f64; 3],
        yaw_nwu: f64,
        battery_pct: f64,
    ) -> Self {
        let mut drone = Drone::new(params, position_nwu, yaw_nwu, battery_pct);
        let s = &mut drone.settings;
        s.max_tilt_deg.current = config.max_tilt_deg as f32;
        s.max_tilt_deg.max = s.max_tilt_deg.max.max(config.max_tilt_deg as f32);
        s.max_vertical_speed_m_s.current = config.max_vertical_speed_m_s as f32;
        s.max_rotation_speed_deg_s.current = config.max_yaw_rate_deg_s as f32;
        s.max_altitude_m.current = 100.0;
        Self {
            custom_mode: match config.autopilot {
                Autopilot::Px4 => px4::AUTO_LOITER,
                Autopilot::ArduPilot => CopterMode::COPTER_MODE_STABILIZE as u32,
            },
            config,
            drone,
            tracker: VelocityTracker::new(Default::default()),
            home_nwu: position_nwu,
            armed: false,
            flew_since_armed: false,
            landed_since_s: None,
            setpoint: None,
            failsafe: false,
            counts: EmuCounts::default(),
            texts: Vec::new(),
            streams: Streams::default(),
        }
    }

    /// Its configuration.
    pub fn config(&self) -> &EmuConfig {
        &self.config
    }

    /// The true pose in the world frame (NWU).
    pub fn pose(&self) -> TruePose {
        self.drone.pose()
    }

    /// The flight model's state.
    pub fn flying_state(&self) -> FlyingState {
        self.drone.flying_state()
    }

    /// Armed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// The mode (`custom_mode`).
    pub fn custom_mode(&self) -> u32 {
        self.custom_mode
    }

    /// The mode's name.
    pub fn mode_name(&self) -> String {
        self.config.autopilot.mode_name(self.custom_mode)
    }

    /// Model time since boot, s.
    pub fn time_s(&self) -> f64 {
        self.drone.time_s()
    }

    /// Counters.
    pub fn counts(&self) -> EmuCounts {
        self.counts
    }

    /// The set-point flown now (FLU heading frame), if any.
    pub fn flown_setpoint(&self) -> Option<Setpoint4> {
        self.flying_setpoint()
    }

    /// `STATUSTEXT`s queued since the last call.
    pub fn take_texts(&mut self) -> Vec<MavMessage> {
        self.texts
            .drain(..)
            .map(|(severity, text)| {
                MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                    severity,
                    text: text.as_str().into(),
                })
            })
            .collect()
    }

    fn say(&mut self, severity: MavSeverity, text: &str) {
        self.texts.push((severity, text.to_string()));
    }

    fn on_ground(&self) -> bool {
        self.drone.flying_state() == FlyingState::Landed
    }

    fn in_control_mode(&self) -> bool {
        self.config.autopilot.in_control_mode(self.custom_mode)
    }

    fn set_mode(&mut self, mode: u32) {
        if mode != self.custom_mode {
            self.custom_mode = mode;
            self.tracker.reset();
        }
    }

    /// Handles one message from a ground station or companion (`from`); replies go to
    /// `out`.
    pub fn handle(&mut self, from: Source, message: &MavMessage, out: &mut Vec<MavMessage>) {
        match message {
            MavMessage::COMMAND_LONG(c) if self.addressed(c.target_system, c.target_component) => {
                let result = self.command(c, out);
                self.counts.commands += 1;
                if result != MavResult::MAV_RESULT_ACCEPTED {
                    self.counts.refused += 1;
                }
                // The mavlink crate is built without MAVLink 2's extension fields: the ACK's
                // target_system/component go out as 0, "any", which every client accepts.
                out.push(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: c.command,
                    result,
                }));
            }
            MavMessage::PARAM_REQUEST_LIST(p)
                if self.addressed(p.target_system, p.target_component) =>
            {
                Params::list(&self.config, out)
            }
            MavMessage::PARAM_REQUEST_READ(p)
                if self.addressed(p.target_system, p.target_component) =>
            {
                Params::read(&self.config, &p.param_id, p.param_index, out)
            }
            MavMessage::PARAM_SET(p) if self.addressed(p.target_system, p.target_component) => {
                if Params::set(
                    &mut self.config,
                    &p.param_id,
                    p.param_type,
                    p.param_value,
                    out,
                ) {
                    self.counts.params_set += 1;
                } else {
                    self.counts.params_refused += 1;
                }
            }
            MavMessage::MISSION_REQUEST_LIST(m)
                if self.addressed(m.target_system, m.target_component) =>
            {
                // Without extension fields: mission_type 0, the mission (a client asking for
                // the fence or rally points gets the same empty answer).
                out.push(MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                    count: 0,
                    target_system: from.system_id,
                    target_component: from.component_id,
                }));
            }
            MavMessage::MISSION_CLEAR_ALL(m)
                if self.addressed(m.target_system, m.target_component) =>
            {
                out.push(MavMessage::MISSION_ACK(MISSION_ACK_DATA {
                    target_system: from.system_id,
                    target_component: from.component_id,
                    mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
                }));
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => self.on_setpoint(s),
            // The old SET_MODE message (pymavlink's `set_mode` still sends it).
            #[allow(deprecated)]
            MavMessage::SET_MODE(m) if m.target_system == self.config.system_id => {
                let _ = self.change_mode(m.custom_mode);
            }
            MavMessage::TIMESYNC(t) if t.tc1 == 0 => {
                out.push(MavMessage::TIMESYNC(crate::codec::dialect::TIMESYNC_DATA {
                    tc1: (self.time_s() * 1e9) as i64,
                    ts1: t.ts1,
                }));
            }
            _ => {}
        }
    }

    fn addressed(&self, system: u8, component: u8) -> bool {
        (system == 0 || system == self.config.system_id)
            && (component == 0 || component == self.config.component_id)
    }

    fn command(&mut self, c: &COMMAND_LONG_DATA, out: &mut Vec<MavMessage>) -> MavResult {
        use MavResult as R;
        match c.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                if c.param1 == 1.0 {
                    self.arm()
                } else if self.on_ground() || c.param2 == 21196.0 {
                    self.armed = false;
                    R::MAV_RESULT_ACCEPTED
                } else {
                    self.say(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Disarming denied: not landed",
                    );
                    R::MAV_RESULT_DENIED
                }
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                match self.config.autopilot.mode_from_params(c.param2, c.param3) {
                    Some(mode) => self.change_mode(mode),
                    None => R::MAV_RESULT_DENIED,
                }
            }
            MavCmd::MAV_CMD_NAV_TAKEOFF => self.take_off(c.param7),
            MavCmd::MAV_CMD_NAV_LAND => {
                if self.on_ground() {
                    return R::MAV_RESULT_DENIED;
                }
                let mode = self.config.autopilot.land_mode();
                self.set_mode(mode);
                self.drone.handle(&Message::Landing);
                R::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                if self.streams.set_interval(c.param1, c.param2) {
                    R::MAV_RESULT_ACCEPTED
                } else {
                    R::MAV_RESULT_UNSUPPORTED
                }
            }
            MavCmd::MAV_CMD_REQUEST_MESSAGE => match self.one_message(c.param1) {
                Some(m) => {
                    out.push(m);
                    R::MAV_RESULT_ACCEPTED
                }
                None => R::MAV_RESULT_UNSUPPORTED,
            },
            _ => R::MAV_RESULT_UNSUPPORTED,
        }
    }

    fn arm(&mut self) -> MavResult {
        if self.armed {
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if !self.on_ground() {
            self.say(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Arming denied: not landed",
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        let allowed = self.arming_mode();
        if !allowed {
            let text = format!("Arming denied: not in {}", self.mode_name());
            self.say(MavSeverity::MAV_SEVERITY_CRITICAL, &text);
            return MavResult::MAV_RESULT_DENIED;
        }
        self.armed = true;
        self.flew_since_armed = false;
        self.landed_since_s = None;
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// The mode allows arming (PX4: Hold, Position, Altitude, Take-off, or Offboard with a
    /// set-point stream; ArduPilot: GUIDED, LOITER, ALT_HOLD, STABILIZE).
    fn arming_mode(&self) -> bool {
        match self.config.autopilot {
            Autopilot::Px4 => {
                [px4::AUTO_LOITER, px4::POSCTL, px4::AUTO_TAKEOFF].contains(&self.custom_mode)
                    || matches!(px4::main_mode(self.custom_mode), px4::MAIN_ALTCTL)
                    || (self.in_control_mode() && self.offboard_signal())
            }
            Autopilot::ArduPilot => [
                CopterMode::COPTER_MODE_GUIDED,
                CopterMode::COPTER_MODE_LOITER,
                CopterMode::COPTER_MODE_ALT_HOLD,
                CopterMode::COPTER_MODE_STABILIZE,
            ]
            .iter()
            .any(|m| *m as u32 == self.custom_mode),
        }
    }

    /// Arming would be accepted now: the pre-arm checks (`SYS_STATUS`'s
    /// `MAV_SYS_STATUS_PREARM_CHECK`, what MAVSDK's `is_armable` reads).
    pub fn armable(&self) -> bool {
        self.armed || (self.on_ground() && self.arming_mode())
    }

    fn take_off(&mut self, param7: f32) -> MavResult {
        let refuse = match self.config.autopilot {
            Autopilot::Px4 => MavResult::MAV_RESULT_DENIED,
            Autopilot::ArduPilot => MavResult::MAV_RESULT_FAILED,
        };
        if !self.armed || !self.on_ground() {
            self.say(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Takeoff denied: disarmed or flying",
            );
            return refuse;
        }
        let altitude = match self.config.autopilot {
            Autopilot::Px4 if param7.is_finite() => f64::from(param7) - self.config.home[2],
            Autopilot::Px4 => self.config.takeoff_altitude_m,
            Autopilot::ArduPilot => {
                if !self.in_control_mode() {
                    self.say(MavSeverity::MAV_SEVERITY_CRITICAL, "Takeoff: not in GUIDED");
                    return refuse;
                }
                f64::from(param7)
            }
        };
        if !(altitude.is_finite() && (0.5..=100.0).contains(&altitude)) {
            return refuse;
        }
        self.drone.params.takeoff_altitude_m = altitude;
        self.drone.params.takeoff_s = 1.5 + 1.6 * altitude;
        self.drone.handle(&Message::TakeOff);
        if self.config.autopilot == Autopilot::Px4 {
            self.set_mode(px4::AUTO_TAKEOFF);
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn offboard_signal(&self) -> bool {
        self.setpoint
            .is_some_and(|(_, t)| self.time_s() - t <= self.config.offboard_loss_s)
    }

    fn change_mode(&mut self, mode: u32) -> MavResult {
        let a = self.config.autopilot;
        let known = !a.mode_name(mode).starts_with("0x") && !a.mode_name(mode).starts_with("mode ");
        if !known {
            return MavResult::MAV_RESULT_DENIED;
        }
        if a == Autopilot::Px4 && a.in_control_mode(mode) && !self.offboard_signal() {
            self.say(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Switching to Offboard is currently not available",
            );
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        if mode == a.land_mode() || (a == Autopilot::Px4 && mode == px4::AUTO_RTL) {
            if self.on_ground() {
                return MavResult::MAV_RESULT_DENIED;
            }
            self.drone.handle(&Message::Landing);
        }
        if a.in_control_mode(mode) {
            self.failsafe = false;
        }
        self.set_mode(mode);
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn on_setpoint(&mut self, s: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
        use PositionTargetTypemask as M;
        let ignore = |b: M| s.type_mask.contains(b);
        let velocity_only = ignore(M::POSITION_TARGET_TYPEMASK_X_IGNORE)
            && ignore(M::POSITION_TARGET_TYPEMASK_Y_IGNORE)
            && ignore(M::POSITION_TARGET_TYPEMASK_Z_IGNORE)
            && !ignore(M::POSITION_TARGET_TYPEMASK_VX_IGNORE)
            && !ignore(M::POSITION_TARGET_TYPEMASK_VY_IGNORE)
            && !ignore(M::POSITION_TARGET_TYPEMASK_VZ_IGNORE)
            && ignore(M::POSITION_TARGET_TYPEMASK_AX_IGNORE)
            && ignore(M::POSITION_TARGET_TYPEMASK_AY_IGNORE)
            && ignore(M::POSITION_TARGET_TYPEMASK_AZ_IGNORE);
        let yaw_rate = if ignore(M::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE) {
            0.0
        } else {
            s.yaw_rate
        };
        let v = [s.vx, s.vy, s.vz, yaw_rate];
        #[allow(deprecated)]
        let sp = match s.coordinate_frame {
            MavFrame::MAV_FRAME_BODY_NED
            | MavFrame::MAV_FRAME_BODY_OFFSET_NED
            | MavFrame::MAV_FRAME_BODY_FRD => Some(setpoint_body_ned_to_flu(v)),
            MavFrame::MAV_FRAME_LOCAL_NED => {
                // NED -> NWU -> the heading frame.
                let nwu = [f64::from(v[0]), -f64::from(v[1]), -f64::from(v[2])];
                let h = rotate_z(nwu, -self.pose().yaw);
                Some([h[0], h[1], h[2], -f64::from(v[3])])
            }
            _ => None,
        };
        let targeted = s.target_system == 0 || s.target_system == self.config.system_id;
        match sp {
            Some(sp) if velocity_only && targeted && sp.iter().all(|x| x.is_finite()) => {
                self.setpoint = Some((sp, self.time_s()));
                self.counts.setpoints += 1;
            }
            _ => self.counts.setpoints_ignored += 1,
        }
    }

    /// The set-point the velocity loop flies now: in the control mode and airborne, the
    /// latest one until its timeout (PX4: the failsafe ends OFFBOARD first).
    fn flying_setpoint(&self) -> Option<Setpoint4> {
        if !(self.armed && self.drone.flying_state().is_airborne() && self.in_control_mode()) {
            return None;
        }
        let (sp, t) = self.setpoint?;
        let timeout = match self.config.autopilot {
            Autopilot::Px4 => self.config.offboard_loss_s,
            Autopilot::ArduPilot => self.config.guided_timeout_s,
        };
        (self.time_s() - t <= timeout).then_some(sp)
    }

    /// Advances the vehicle by `dt_s`: failsafes, the velocity loop, the flight model,
    /// automatic disarming.
    pub fn step(&mut self, dt_s: f64) {
        let now = self.time_s();
        let a = self.config.autopilot;
        if self.armed && self.in_control_mode() && self.drone.flying_state().is_airborne() {
            let silent = self.setpoint.map_or(f64::INFINITY, |(_, t)| now - t);
            match a {
                Autopilot::Px4 if silent > self.config.offboard_loss_s => {
                    self.counts.failsafes += 1;
                    if self.config.offboard_loss_action.lands() {
                        self.set_mode(px4::AUTO_LAND);
                        self.drone.handle(&Message::Landing);
                        self.say(
                            MavSeverity::MAV_SEVERITY_CRITICAL,
                            "Failsafe activated: offboard signal lost, landing",
                        );
                    } else {
                        self.set_mode(px4::AUTO_LOITER);
                        self.say(
                            MavSeverity::MAV_SEVERITY_CRITICAL,
                            "Failsafe activated: offboard signal lost, holding",
                        );
                    }
                }
                Autopilot::ArduPilot
                    if self.setpoint.is_some()
                        && silent > self.config.guided_timeout_s
                        && !self.failsafe =>
                {
                    self.failsafe = true;
                    self.counts.failsafes += 1;
                }
                _ => {}
            }
        }
        if a == Autopilot::Px4
            && self.custom_mode == px4::AUTO_TAKEOFF
            && self.drone.flying_state().is_airborne()
        {
            self.set_mode(px4::AUTO_LOITER);
        }
        let sp = self.flying_setpoint();
        if sp.is_some() {
            self.failsafe = false;
        }
        let p = self.drone.pose();
        let s = self.drone.settings;
        let pcmd = self.tracker.update(
            &TrackerInput {
                setpoint: sp,
                speed_ned: crate::convert::nwu_to_ned(p.velocity_m_s),
                yaw_ned: -p.yaw,
                max_tilt_deg: f64::from(s.max_tilt_deg.current),
                max_vertical_speed_m_s: f64::from(s.max_vertical_speed_m_s.current),
                max_rotation_speed_deg_s: f64::from(s.max_rotation_speed_deg_s.current),
            },
            dt_s,
        );
        let pcmd = if self.drone.flying_state().is_airborne() {
            pcmd
        } else {
            Pcmd::HOVER
        };
        self.drone.handle(&Message::Pcmd(pcmd));
        self.drone.step(dt_s);
        self.drone.take_events();
        // Automatic disarming on the ground.
        let t = self.time_s();
        if self.armed && self.on_ground() {
            let since = *self.landed_since_s.get_or_insert(t);
            let limit = if self.flew_since_armed {
                self.config.disarm_landed_s
            } else {
                self.config.disarm_preflight_s
            };
            if t - since >= limit {
                self.armed = false;
                // PX4 ends a landing in Hold; ArduPilot stays in LAND.
                if a == Autopilot::Px4 && px4::main_mode(self.custom_mode) == px4::MAIN_AUTO {
                    self.set_mode(px4::AUTO_LOITER);
                }
            }
        } else {
            self.landed_since_s = None;
            self.flew_since_armed |= self.armed;
        }
    }

    /// The local NED frame's origin in the world (NWU): where the vehicle booted.
    pub fn home_nwu(&self) -> [f64; 3] {
        self.home_nwu
    }
}

#[cfg(test)]
mod tests;
