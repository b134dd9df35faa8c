//! The link's state machine, sans-IO: messages from the vehicle in ([`Session::handle`]),
//! messages to send out ([`Session::poll`], [`Session::set_setpoint`]), time an input.
//!
//! - **Heartbeats** both ways: ours at 1 Hz (`MAV_TYPE_ONBOARD_CONTROLLER`); the
//!   vehicle's give its presence, autopilot, mode (`custom_mode`) and armed state
//!   (`MAV_MODE_FLAG_SAFETY_ARMED`). No vehicle heartbeat for `heartbeat_timeout`: the
//!   link is lost ([`LinkEvent::Lost`]); the next heartbeat restores it.
//! - **The vehicle** is the first autopilot heard (a heartbeat whose `autopilot` is PX4 or
//!   ArduPilot) or `target_system`; other systems (a ground station) are ignored.
//! - **Commands** (`COMMAND_LONG`) go one per command id at a time, are sent again every
//!   `command_retry` (the `confirmation` field counting) up to `command_retries` times and
//!   end with their `COMMAND_ACK` result ([`CommandOutcome`]; `IN_PROGRESS` waits for the
//!   final one without resending).
//! - **Set-points**: `SET_POSITION_TARGET_LOCAL_NED` in `MAV_FRAME_BODY_NED` with
//!   [`VELOCITY_YAW_RATE_MASK`] (velocity and yaw rate only), sent when the servo gives
//!   one and again whenever `setpoint_period` passed, while streaming is on. A servo
//!   set-point older than `command_timeout`, or none, is sent as zero velocity (hold).
//!   Streaming stops only when asked (after landing) or with the process: then the
//!   autopilot's offboard-loss failsafe takes over.
//! - **Odometry** ([`crate::odometry`]); the odometry frame is anchored on each arming.

use std::collections::VecDeque;

use crossvs_config::mavlink::{MavlinkLinkConfig, MavlinkSafety};
use shm_schemas::{vehicle_flags, VehicleState};

use crate::autopilot::Autopilot;
use crate::codec::dialect::{
    MavAutopilot, MavCmd, MavFrame, MavLandedState, MavMessage, MavModeFlag, MavResult,
    MavSeverity, MavState, MavType, PositionTargetTypemask, COMMAND_LONG_DATA, HEARTBEAT_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use crate::codec::Frame;
use crate::convert::{setpoint_flu_to_body_ned, Setpoint4};
use crate::odometry::{Odometry, OdometrySource};
use crossvs_config::mavlink::AutopilotKind;

/// Our heartbeat period, ns.
pub const HEARTBEAT_PERIOD_NS: u64 = 1_000_000_000;

/// `type_mask` of a velocity + yaw-rate set-point: position, acceleration and yaw ignored
/// (0x05C7 = 1479).
pub const VELOCITY_YAW_RATE_MASK: PositionTargetTypemask =
    PositionTargetTypemask::from_bits_truncate(
        PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE.bits()
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE.bits()
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE.bits()
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AX_IGNORE.bits()
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AY_IGNORE.bits()
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_AZ_IGNORE.bits()
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE.bits(),
    );

/// The set-point frame: the heading frame (x forward, y right, z down), which PX4 and
/// ArduPilot both accept and rotate by the vehicle's yaw (MAVSDK's `set_velocity_body`
/// uses it too; `MAV_FRAME_BODY_FRD` is its successor, which ArduCopter does not take).
#[allow(deprecated)]
pub const SETPOINT_FRAME: MavFrame = MavFrame::MAV_FRAME_BODY_NED;

/// What happened on the link (for the log and the start-up procedure).
#[derive(Clone, Debug, PartialEq)]
pub enum LinkEvent {
    /// The vehicle's first heartbeat.
    VehicleFound {
        /// Its system id.
        system_id: u8,
        /// Its autopilot component.
        component_id: u8,
        /// PX4 or ArduPilot.
        autopilot: Autopilot,
    },
    /// No heartbeat for `heartbeat_timeout`.
    Lost {
        /// Since the last heartbeat, ns.
        silent_ns: u64,
    },
    /// A heartbeat after a loss.
    Restored {
        /// How long it was down, ns.
        down_ns: u64,
    },
    /// The vehicle's mode changed (`custom_mode`s; names from [`Autopilot::mode_name`]).
    ModeChanged {
        /// Before.
        from: u32,
        /// Now.
        to: u32,
    },
    /// Armed or disarmed.
    Armed(bool),
    /// `EXTENDED_SYS_STATE.landed_state` changed.
    LandedState(MavLandedState),
    /// A command's final `COMMAND_ACK`.
    CommandResult {
        /// Which.
        command: MavCmd,
        /// Its result.
        result: MavResult,
    },
    /// A command got no final `COMMAND_ACK` after its retries.
    CommandTimedOut {
        /// Which.
        command: MavCmd,
    },
    /// `STATUSTEXT` from the vehicle.
    StatusText {
        /// Severity.
        severity: MavSeverity,
        /// Text.
        text: String,
    },
}

/// Where a command stands.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum CommandOutcome {
    /// Queued or sent, no answer yet.
    Pending,
    /// `MAV_RESULT_IN_PROGRESS` seen.
    InProgress,
    /// The final result.
    Done(MavResult),
    /// No answer after the retries.
    TimedOut,
}

#[derive(Clone, Copy, Debug)]
struct Pending {
    command: MavCmd,
    params: [f32; 7],
    sent_ns: Option<u64>,
    attempts: u32,
    in_progress: bool,
}

/// What the link knows of the vehicle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VehicleStatus {
    /// System and autopilot component (once heard).
    pub ids: Option<(u8, u8)>,
    /// Its flight stack (configured, or from its heartbeat).
    pub autopilot: Option<Autopilot>,
    /// A heartbeat came within `heartbeat_timeout`.
    pub link_up: bool,
    /// The heartbeat's `custom_mode`.
    pub custom_mode: u32,
    /// `MAV_MODE_FLAG_SAFETY_ARMED`.
    pub armed: bool,
    /// The heartbeat's system status.
    pub system_status: MavState,
    /// `EXTENDED_SYS_STATE.landed_state`, if sent.
    pub landed_state: Option<MavLandedState>,
    /// `SYS_STATUS.battery_remaining`, if known.
    pub battery_pct: Option<u8>,
    /// `HOME_POSITION.altitude` (AMSL), m, if sent.
    pub home_altitude_m: Option<f64>,
    /// Vehicle heartbeats received.
    pub heartbeats: u64,
    /// Times the link was lost.
    pub link_losses: u64,
    /// Set-points sent.
    pub setpoints_sent: u64,
    /// Set-points sent as zero (hold, stale or no servo set-point).
    pub zero_setpoints_sent: u64,
    /// Servo set-points changed by the safety limits.
    pub limited: u64,
}

impl VehicleStatus {
    /// In the servo's mode (PX4 OFFBOARD, ArduPilot GUIDED).
    pub fn in_control_mode(&self) -> bool {
        self.autopilot
            .is_some_and(|a| a.in_control_mode(self.custom_mode))
    }

    /// Airborne: `landed_state` IN_AIR, or (a vehicle that does not send it) armed and
    /// `MAV_STATE_ACTIVE`.
    pub fn in_air(&self) -> bool {
        self.armed
            && match self.landed_state {
                Some(s) => s == MavLandedState::MAV_LANDED_STATE_IN_AIR,
                None => self.system_status == MavState::MAV_STATE_ACTIVE,
            }
    }

    /// The mode's name.
    pub fn mode_name(&self) -> String {
        match self.autopilot {
            Some(a) => a.mode_name(self.custom_mode),
            None => format!("0x{:08x}", self.custom_mode),
        }
    }
}

/// The link's state machine.
#[derive(Debug)]
pub struct Session {
    config: MavlinkLinkConfig,
    start_ns: Option<u64>,
    status: VehicleStatus,
    last_heartbeat_rx_ns: Option<u64>,
    lost_at_ns: Option<u64>,
    next_heartbeat_ns: u64,
    queue: VecDeque<Pending>,
    outcomes: Vec<(MavCmd, CommandOutcome)>,
    setpoint: Option<(Setpoint4, u64)>,
    streaming: bool,
    last_setpoint_ns: Option<u64>,
    odometry: Odometry,
    events: Vec<LinkEvent>,
}

impl Session {
    /// A session for `config`.
    pub fn new(config: &MavlinkLinkConfig) -> Self {
        let autopilot = match config.autopilot {
            AutopilotKind::Auto => None,
            AutopilotKind::Px4 => Some(Autopilot::Px4),
            AutopilotKind::Ardupilot => Some(Autopilot::ArduPilot),
        };
        Self {
            config: config.clone(),
            start_ns: None,
            status: VehicleStatus {
                ids: None,
                autopilot,
                link_up: false,
                custom_mode: 0,
                armed: false,
                system_status: MavState::MAV_STATE_UNINIT,
                landed_state: None,
                battery_pct: None,
                home_altitude_m: None,
                heartbeats: 0,
                link_losses: 0,
                setpoints_sent: 0,
                zero_setpoints_sent: 0,
                limited: 0,
            },
            last_heartbeat_rx_ns: None,
            lost_at_ns: None,
            next_heartbeat_ns: 0,
            queue: VecDeque::new(),
            outcomes: Vec::new(),
            setpoint: None,
            streaming: false,
            last_setpoint_ns: None,
            odometry: Odometry::new(config.odometry),
            events: Vec::new(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &MavlinkLinkConfig {
        &self.config
    }

    /// What is known of the vehicle.
    pub fn status(&self) -> VehicleStatus {
        self.status
    }

    /// The odometry.
    pub fn odometry(&self) -> &Odometry {
        &self.odometry
    }

    /// Events since the last call.
    pub fn take_events(&mut self) -> Vec<LinkEvent> {
        std::mem::take(&mut self.events)
    }

    fn boot_ms(&self, now_ns: u64) -> u32 {
        (now_ns.saturating_sub(self.start_ns.unwrap_or(now_ns)) / 1_000_000) as u32
    }

    fn is_vehicle(&self, system_id: u32) -> bool {
        match self.status.ids {
            Some((s, _)) => u32::from(s) == system_id,
            None => false,
        }
    }

    /// A frame from the vehicle's side at `now_ns`.
    pub fn handle(&mut self, now_ns: u64, frame: &Frame) {
        self.start_ns.get_or_insert(now_ns);
        let h = frame.header;
        if let MavMessage::HEARTBEAT(hb) = &frame.message {
            self.on_heartbeat(now_ns, h.system_id, h.component_id, hb);
            return;
        }
        if !self.is_vehicle(h.system_id) {
            return;
        }
        match &frame.message {
            MavMessage::COMMAND_ACK(ack) => self.on_ack(ack.command, ack.result),
            MavMessage::EXTENDED_SYS_STATE(x)
                if self.status.landed_state != Some(x.landed_state) =>
            {
                self.status.landed_state = Some(x.landed_state);
                self.events.push(LinkEvent::LandedState(x.landed_state));
            }
            MavMessage::SYS_STATUS(s) => {
                self.status.battery_pct = u8::try_from(s.battery_remaining).ok();
            }
            MavMessage::HOME_POSITION(h) => {
                self.status.home_altitude_m = Some(f64::from(h.altitude) * 1e-3);
            }
            MavMessage::STATUSTEXT(t) => self.events.push(LinkEvent::StatusText {
                severity: t.severity,
                text: t.text.to_str().unwrap_or("(not UTF-8)").to_string(),
            }),
            MavMessage::ODOMETRY(o) => self.odometry.on_odometry(now_ns, o),
            MavMessage::LOCAL_POSITION_NED(l) => self.odometry.on_local_position(now_ns, l),
            MavMessage::ATTITUDE(a) => self.odometry.on_attitude(now_ns, a),
            _ => {}
        }
    }

    fn on_heartbeat(&mut self, now_ns: u64, system_id: u32, component_id: u8, hb: &HEARTBEAT_DATA) {
        let Some(autopilot) = Autopilot::from_heartbeat(hb.autopilot) else {
            return;
        };
        if hb.mavtype == MavType::MAV_TYPE_GCS {
            return;
        }
        let Ok(sys) = u8::try_from(system_id) else {
            return;
        };
        match self.status.ids {
            None => {
                if self.config.target_system != 0 && self.config.target_system != sys {
                    return;
                }
                self.status.ids = Some((sys, component_id));
                let autopilot = *self.status.autopilot.get_or_insert(autopilot);
                self.events.push(LinkEvent::VehicleFound {
                    system_id: sys,
                    component_id,
                    autopilot,
                });
                self.request_streams();
            }
            Some(ids) if ids != (sys, component_id) => return,
            Some(_) => {}
        }
        self.status.heartbeats += 1;
        self.last_heartbeat_rx_ns = Some(now_ns);
        if let Some(lost) = self.lost_at_ns.take() {
            self.events.push(LinkEvent::Restored {
                down_ns: now_ns.saturating_sub(lost),
            });
        }
        self.status.link_up = true;
        if hb.custom_mode != self.status.custom_mode {
            self.events.push(LinkEvent::ModeChanged {
                from: self.status.custom_mode,
                to: hb.custom_mode,
            });
            self.status.custom_mode = hb.custom_mode;
        }
        let armed = hb
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        if armed != self.status.armed {
            self.status.armed = armed;
            self.events.push(LinkEvent::Armed(armed));
            if armed {
                self.odometry.anchor(now_ns);
            }
        }
        self.status.system_status = hb.system_status;
    }

    /// Asks for the odometry messages and the landed state at their rates.
    fn request_streams(&mut self) {
        let interval = self.config.odometry_interval_us as f32;
        let ids: &[u32] = match self.config.odometry {
            OdometrySource::Odometry => &[331],
            OdometrySource::LocalPosition => &[32, 30],
            OdometrySource::Auto => &[331, 32, 30],
        };
        for &id in ids {
            self.command(
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [id as f32, interval, 0.0, 0.0, 0.0, 0.0, 0.0],
            );
        }
        // EXTENDED_SYS_STATE (245) at 5 Hz: the landed state.
        self.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [245.0, 200_000.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        // HOME_POSITION (242) once: home's altitude for PX4's take-off (AMSL).
        self.command(
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [242.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
    }

    fn on_ack(&mut self, command: MavCmd, result: MavResult) {
        let Some(i) = self
            .queue
            .iter()
            .position(|p| p.command == command && p.sent_ns.is_some())
        else {
            return;
        };
        if result == MavResult::MAV_RESULT_IN_PROGRESS {
            self.queue[i].in_progress = true;
            self.set_outcome(command, CommandOutcome::InProgress);
            return;
        }
        self.queue.remove(i);
        self.set_outcome(command, CommandOutcome::Done(result));
        self.events
            .push(LinkEvent::CommandResult { command, result });
    }

    fn set_outcome(&mut self, command: MavCmd, outcome: CommandOutcome) {
        match self.outcomes.iter_mut().find(|(c, _)| *c == command) {
            Some(o) => o.1 = outcome,
            None => self.outcomes.push((command, outcome)),
        }
    }

    /// Queues a `COMMAND_LONG` (sent by the next [`Session::poll`] once the vehicle is
    /// known and no command of the same id is in flight).
    pub fn command(&mut self, command: MavCmd, params: [f32; 7]) {
        self.queue.push_back(Pending {
            command,
            params,
            sent_ns: None,
            attempts: 0,
            in_progress: false,
        });
        self.set_outcome(command, CommandOutcome::Pending);
    }

    /// The latest outcome of the last command with this id.
    pub fn outcome(&self, command: MavCmd) -> Option<CommandOutcome> {
        self.outcomes
            .iter()
            .find(|(c, _)| *c == command)
            .map(|(_, o)| *o)
    }

    /// Starts or stops the set-point stream.
    pub fn set_streaming(&mut self, on: bool) {
        self.streaming = on;
    }

    /// Whether set-points are streamed.
    pub fn streaming(&self) -> bool {
        self.streaming
    }

    /// The servo's set-point (FLU body `[vx, vy, vz, yaw_rate]`; `None`: hold) at
    /// `now_ns`, after the safety limits; sent at once while streaming (`out` gets it).
    pub fn set_setpoint(&mut self, now_ns: u64, sp: Option<Setpoint4>, out: &mut Vec<MavMessage>) {
        self.start_ns.get_or_insert(now_ns);
        self.setpoint = sp.filter(|s| s.iter().all(|v| v.is_finite())).map(|s| {
            let altitude = self.odometry.altitude_m(now_ns);
            let limited = limit(s, &self.config.safety, altitude);
            if limited != s {
                self.status.limited += 1;
            }
            (limited, now_ns)
        });
        if self.streaming && self.status.ids.is_some() {
            out.push(self.setpoint_message(now_ns));
        }
    }

    /// The set-point flown now: the servo's, or zero when none or stale.
    pub fn active_setpoint(&self, now_ns: u64) -> Setpoint4 {
        match self.setpoint {
            Some((s, t)) if now_ns.saturating_sub(t) <= self.config.command_timeout_ns => s,
            _ => [0.0; 4],
        }
    }

    fn setpoint_message(&mut self, now_ns: u64) -> MavMessage {
        let sp = self.active_setpoint(now_ns);
        self.status.setpoints_sent += 1;
        if sp == [0.0; 4] {
            self.status.zero_setpoints_sent += 1;
        }
        self.last_setpoint_ns = Some(now_ns);
        let [vx, vy, vz, yaw_rate] = setpoint_flu_to_body_ned(sp);
        let (target_system, target_component) = self.status.ids.unwrap_or((0, 0));
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: self.boot_ms(now_ns),
            x: 0.0,
            y: 0.0,
            z: 0.0,
            vx,
            vy,
            vz,
            afx: 0.0,
            afy: 0.0,
            afz: 0.0,
            yaw: 0.0,
            yaw_rate,
            type_mask: VELOCITY_YAW_RATE_MASK,
            target_system,
            target_component,
            coordinate_frame: SETPOINT_FRAME,
        })
    }

    /// Timers at `now_ns`: our heartbeat, the loss check, command (re)sends and the
    /// set-point stream; messages to send go to `out`.
    pub fn poll(&mut self, now_ns: u64, out: &mut Vec<MavMessage>) {
        self.start_ns.get_or_insert(now_ns);
        if now_ns >= self.next_heartbeat_ns {
            self.next_heartbeat_ns = now_ns + HEARTBEAT_PERIOD_NS;
            out.push(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }));
        }
        if let Some(last) = self.last_heartbeat_rx_ns {
            let silent = now_ns.saturating_sub(last);
            if self.status.link_up && silent > self.config.heartbeat_timeout_ns {
                self.status.link_up = false;
                self.status.link_losses += 1;
                self.lost_at_ns = Some(last);
                self.events.push(LinkEvent::Lost { silent_ns: silent });
            }
        }
        if let Some((sys, comp)) = self.status.ids {
            self.send_commands(now_ns, sys, comp, out);
            let due = self
                .last_setpoint_ns
                .is_none_or(|t| now_ns.saturating_sub(t) >= self.config.setpoint_period_ns);
            if self.streaming && due {
                out.push(self.setpoint_message(now_ns));
            }
        }
    }

    fn send_commands(&mut self, now_ns: u64, sys: u8, comp: u8, out: &mut Vec<MavMessage>) {
        let mut in_flight: Vec<MavCmd> = Vec::new();
        let mut timed_out = Vec::new();
        for (i, p) in self.queue.iter_mut().enumerate() {
            if in_flight.contains(&p.command) {
                continue;
            }
            in_flight.push(p.command);
            let due = match p.sent_ns {
                None => true,
                Some(t) => {
                    !p.in_progress && now_ns.saturating_sub(t) >= self.config.command_retry_ns
                }
            };
            if !due {
                continue;
            }
            if p.attempts > self.config.command_retries {
                timed_out.push(i);
                continue;
            }
            out.push(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: p.params[0],
                param2: p.params[1],
                param3: p.params[2],
                param4: p.params[3],
                param5: p.params[4],
                param6: p.params[5],
                param7: p.params[6],
                command: p.command,
                target_system: sys,
                target_component: comp,
                confirmation: p.attempts.min(255) as u8,
            }));
            p.attempts += 1;
            p.sent_ns = Some(now_ns);
        }
        for i in timed_out.into_iter().rev() {
            if let Some(p) = self.queue.remove(i) {
                self.set_outcome(p.command, CommandOutcome::TimedOut);
                self.events
                    .push(LinkEvent::CommandTimedOut { command: p.command });
            }
        }
    }

    /// The servo's view at `now_ns`: odometry in the odometry frame, `LINK_UP` while
    /// heartbeats come, `FLYING` while airborne in the servo's mode, `POSE_VALID` while the
    /// odometry is fresh, the battery. `None` before any odometry.
    pub fn state(&mut self, now_ns: u64) -> Option<VehicleState> {
        let mut s = self.odometry.state(now_ns)?;
        let st = self.status;
        if st.link_up {
            s.flags |= vehicle_flags::LINK_UP;
        }
        if st.in_air() && st.in_control_mode() {
            s.flags |= vehicle_flags::FLYING;
        }
        s.battery_percent = u32::from(st.battery_pct.unwrap_or(0));
        Some(s)
    }
}

/// The safety limits on an FLU set-point: horizontal speed scaled to `max_speed_m_s`,
/// vertical speed and yaw rate clamped, climb slowed to reach `max_altitude_m` in no less
/// than a second (none at or above it).
pub fn limit(sp: Setpoint4, safety: &MavlinkSafety, altitude_m: Option<f64>) -> Setpoint4 {
    let mut out = sp;
    let h = out[0].hypot(out[1]);
    if h > safety.max_speed_m_s {
        let k = safety.max_speed_m_s / h;
        out[0] *= k;
        out[1] *= k;
    }
    out[2] = out[2].clamp(
        -safety.max_vertical_speed_m_s,
        safety.max_vertical_speed_m_s,
    );
    out[3] = out[3].clamp(-safety.max_yaw_rate_rad_s, safety.max_yaw_rate_rad_s);
    if let Some(z) = altitude_m {
        let climb_max = (safety.max_altitude_m - z).max(0.0);
        out[2] = out[2].min(climb_max);
    }
    out
}

#[cfg(test)]
mod tests;
