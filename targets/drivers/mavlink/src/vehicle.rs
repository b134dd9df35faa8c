//! [`MavlinkVehicle`]: the link with the servo's start-up and shutdown, as each autopilot
//! wants them, and the servo's [`VehicleLink`].
//!
//! **Start-up** (`take_off = true`):
//! - PX4: arm, `MAV_CMD_NAV_TAKEOFF` (to `takeoff_altitude_m` above home when
//!   `HOME_POSITION` gave home's altitude, else PX4's `MIS_TAKEOFF_ALT`), wait until the
//!   take-off ended (airborne, AUTO.LOITER); stream zero set-points for
//!   `offboard_warmup`, then ask for OFFBOARD (PX4 refuses it without the stream) and
//!   wait for the heartbeat to say OFFBOARD.
//! - ArduPilot: GUIDED, arm, `MAV_CMD_NAV_TAKEOFF` to `takeoff_altitude_m`, wait until
//!   nearly there; zero set-points streamed from then on.
//! - Then, with `climb_to_m`, climb or descend to it and hold.
//!
//! With `take_off = false` the link only streams zero set-points: the pilot takes off and
//! switches to OFFBOARD/GUIDED; the servo holds until then (`FLYING` unset).
//!
//! **Shutdown**: zero set-points, then `on_exit = "land"`: `MAV_CMD_NAV_LAND`, wait until
//! disarmed or on the ground; `"hover"`: PX4 to Hold (AUTO.LOITER), ArduPilot left in
//! GUIDED at zero velocity. The stream stops last. A servo that dies stops the stream
//! without any of this: PX4's offboard-loss failsafe (`COM_OF_LOSS_T`, then
//! `COM_OBL_RC_ACT`) or ArduPilot's guided timeout (3 s, then it stops and holds) takes
//! over.

use std::sync::Arc;
use std::time::Duration;

use crossvs_clock::Clock;
use crossvs_config::mavlink::MavlinkLinkConfig;
use crossvs_config::servo_config::ExitAction;
use crossvs_servo_host::{LinkError, VehicleLink};
use crossvs_tick_record::Delivery;
use shm_schemas::{vehicle_flags, CommandFrame, VehicleState, VelocityCommand};

use crate::autopilot::{px4, Autopilot};
use crate::codec::dialect::{MavCmd, MavLandedState};
use crate::link::{LinkStatus, MavlinkError, MavlinkLink};

/// Within this of the climb's target the climb is done, m.
const CLIMB_TOLERANCE_M: f64 = 0.05;
/// Climb rate per metre still to climb, 1/s.
const CLIMB_GAIN_PER_S: f64 = 1.0;
/// Slowest and fastest climb commanded, m/s.
const CLIMB_SPEED_M_S: (f64, f64) = (0.1, 0.5);

/// A MAVLink vehicle flown by the servo.
#[derive(Debug)]
pub struct MavlinkVehicle {
    link: MavlinkLink,
    config: MavlinkLinkConfig,
    autopilot: Autopilot,
}

impl MavlinkVehicle {
    /// Connects on `clock`, then takes off and takes control (see the module). `stop`
    /// (SIGINT/SIGTERM) ends a wait: the vehicle is told to land and
    /// [`MavlinkError::Interrupted`] returned. On any start-up error after the take-off
    /// the vehicle is told to land.
    pub fn start(
        config: &MavlinkLinkConfig,
        clock: Arc<dyn Clock>,
        stop: &dyn Fn() -> bool,
    ) -> Result<Self, MavlinkError> {
        let link = MavlinkLink::connect(config, clock)?;
        let status = link.status();
        let autopilot = status.vehicle.autopilot.ok_or(MavlinkError::LinkDown)?;
        tracing::info!(
            autopilot = autopilot.name(),
            mode = %status.vehicle.mode_name(),
            armed = status.vehicle.armed,
            battery_pct = ?status.vehicle.battery_pct,
            "mavlink link up"
        );
        let vehicle = Self {
            link,
            config: config.clone(),
            autopilot,
        };
        if !config.take_off {
            vehicle.link.set_streaming(true);
            return Ok(vehicle);
        }
        if let Some(b) = status.vehicle.battery_pct {
            if f64::from(b) <= config.safety.battery_floor_pct {
                return Err(MavlinkError::LowBattery {
                    battery_pct: b,
                    floor_pct: config.safety.battery_floor_pct,
                });
            }
        }
        match vehicle.take_off_and_take_control(stop) {
            Ok(()) => Ok(vehicle),
            Err(e) => {
                tracing::warn!("start-up failed ({e}): landing");
                let _ = vehicle.land(&|| false);
                Err(e)
            }
        }
    }

    fn step_timeout(&self) -> Duration {
        Duration::from_nanos(self.config.take_off_timeout_ns)
    }

    fn set_mode(&self, mode: u32, stop: &dyn Fn() -> bool) -> Result<(), MavlinkError> {
        let [p1, p2, p3] = self.autopilot.set_mode_params(mode);
        self.link.command(
            MavCmd::MAV_CMD_DO_SET_MODE,
            [p1, p2, p3, 0.0, 0.0, 0.0, 0.0],
            stop,
        )?;
        self.link
            .wait_for("the mode switch", self.step_timeout(), stop, |s| {
                s.vehicle.custom_mode == mode
                    || (self.autopilot.in_control_mode(mode) && s.vehicle.in_control_mode())
            })?;
        Ok(())
    }

    fn arm(&self, stop: &dyn Fn() -> bool) -> Result<(), MavlinkError> {
        self.link.command(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            stop,
        )?;
        self.link
            .wait_for("arming", self.step_timeout(), stop, |s| s.vehicle.armed)?;
        Ok(())
    }

    fn take_off_and_take_control(&self, stop: &dyn Fn() -> bool) -> Result<(), MavlinkError> {
        let alt = self.config.takeoff_altitude_m;
        let airborne = self.link.status().vehicle.in_air();
        match self.autopilot {
            Autopilot::Px4 => {
                if !airborne {
                    self.arm(stop)?;
                    let param7 = self
                        .link
                        .status()
                        .vehicle
                        .home_altitude_m
                        .map_or(f32::NAN, |h| (h + alt) as f32);
                    self.link.command(
                        MavCmd::MAV_CMD_NAV_TAKEOFF,
                        [f32::NAN, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, param7],
                        stop,
                    )?;
                    self.link
                        .wait_for("the take-off", self.step_timeout(), stop, |s| {
                            s.vehicle.in_air() && s.vehicle.custom_mode != px4::AUTO_TAKEOFF
                        })?;
                    tracing::info!(altitude_m = ?self.link.status().altitude_m, "airborne");
                }
                // PX4 refuses OFFBOARD unless set-points are already coming.
                self.link.set_streaming(true);
                self.link.send_setpoint(None, 0);
                std::thread::sleep(Duration::from_nanos(self.config.offboard_warmup_ns));
                self.set_mode(px4::OFFBOARD, stop)?;
            }
            Autopilot::ArduPilot => {
                self.set_mode(self.autopilot.control_mode(), stop)?;
                if !airborne {
                    self.arm(stop)?;
                    self.link.command(
                        MavCmd::MAV_CMD_NAV_TAKEOFF,
                        [0.0, 0.0, 0.0, f32::NAN, 0.0, 0.0, alt as f32],
                        stop,
                    )?;
                    self.link
                        .wait_for("the take-off", self.step_timeout(), stop, |s| {
                            s.vehicle.in_air() && s.altitude_m.is_some_and(|a| a >= 0.9 * alt)
                        })?;
                }
                self.link.set_streaming(true);
                self.link.send_setpoint(None, 0);
            }
        }
        tracing::info!(mode = %self.link.status().vehicle.mode_name(), "in control");
        if let Some(target) = self.config.climb_to_m {
            let reached = self.climb(target, stop)?;
            tracing::info!(altitude_m = reached, "at the start altitude");
        }
        Ok(())
    }

    /// Climbs (or descends) straight to `target_m` above the arming point, then holds.
    fn climb(&self, target_m: f64, stop: &dyn Fn() -> bool) -> Result<f64, MavlinkError> {
        let t0 = std::time::Instant::now();
        let timeout = self.step_timeout();
        let result = loop {
            let s = self.link.status();
            let altitude = s.altitude_m.unwrap_or(f64::NAN);
            let left = target_m - altitude;
            if left.abs() <= CLIMB_TOLERANCE_M {
                break Ok(altitude);
            }
            if !s.vehicle.link_up {
                break Err(MavlinkError::LinkDown);
            }
            if t0.elapsed() >= timeout || !altitude.is_finite() {
                break Err(MavlinkError::Timeout {
                    what: "the climb",
                    waited_ms: timeout.as_millis() as u64,
                    mode: s.vehicle.mode_name(),
                    armed: s.vehicle.armed,
                    altitude_m: altitude,
                });
            }
            if stop() {
                break Err(MavlinkError::Interrupted { what: "the climb" });
            }
            let speed = (CLIMB_GAIN_PER_S * left.abs()).clamp(CLIMB_SPEED_M_S.0, CLIMB_SPEED_M_S.1);
            let now = self.link.clock().now_ns();
            self.link
                .send_setpoint(Some([0.0, 0.0, speed.copysign(left), 0.0]), now);
            std::thread::sleep(Duration::from_millis(20));
        };
        self.link.send_setpoint(None, 0);
        result
    }

    fn land(&self, stop: &dyn Fn() -> bool) -> Result<(), MavlinkError> {
        let s = self.link.status().vehicle;
        let on_ground =
            !s.armed || s.landed_state == Some(MavLandedState::MAV_LANDED_STATE_ON_GROUND);
        if on_ground {
            return Ok(());
        }
        tracing::info!("landing");
        self.link.command(
            MavCmd::MAV_CMD_NAV_LAND,
            [0.0, 0.0, 0.0, f32::NAN, f32::NAN, f32::NAN, f32::NAN],
            stop,
        )?;
        self.link.wait_for(
            "the landing",
            Duration::from_nanos(self.config.land_timeout_ns),
            stop,
            |s| {
                !s.vehicle.armed
                    || s.vehicle.landed_state == Some(MavLandedState::MAV_LANDED_STATE_ON_GROUND)
            },
        )?;
        Ok(())
    }

    /// The link.
    pub fn link(&self) -> &MavlinkLink {
        &self.link
    }

    /// The autopilot.
    pub fn autopilot(&self) -> Autopilot {
        self.autopilot
    }

    /// Counters and the vehicle's status.
    pub fn status(&self) -> LinkStatus {
        self.link.status()
    }

    /// Zero set-points, then lands or hovers (`on_exit`), then stops the stream and the
    /// link.
    pub fn finish(self) -> Result<(), MavlinkError> {
        self.link.send_setpoint(None, 0);
        let never = || false;
        let result = match self.config.on_exit {
            ExitAction::Land => self.land(&never),
            ExitAction::Hover => {
                tracing::info!("leaving the vehicle hovering");
                match self.autopilot {
                    Autopilot::Px4 if self.link.status().vehicle.in_control_mode() => {
                        self.set_mode(px4::AUTO_LOITER, &never)
                    }
                    _ => Ok(()),
                }
            }
        };
        self.link.set_streaming(false);
        self.link.close();
        result
    }
}

/// The servo's view: [`LinkError::Down`] without heartbeats, [`LinkError::StateTimeout`]
/// when the odometry is older than `state_timeout`, `POSE_VALID` only while `FLYING`
/// (airborne in OFFBOARD/GUIDED: otherwise the set-points are not flown, so the core
/// holds).
pub fn servo_state(
    state: Option<VehicleState>,
    now_ns: u64,
    state_timeout_ns: u64,
) -> Result<VehicleState, LinkError> {
    let Some(mut s) = state else {
        return Err(LinkError::StateTimeout { age_ns: u64::MAX });
    };
    if s.flags & vehicle_flags::LINK_UP == 0 {
        return Err(LinkError::Down);
    }
    let age_ns = now_ns.saturating_sub(s.time_ns);
    if age_ns > state_timeout_ns {
        return Err(LinkError::StateTimeout { age_ns });
    }
    if s.flags & vehicle_flags::FLYING == 0 {
        s.flags &= !vehicle_flags::POSE_VALID;
    }
    Ok(s)
}

/// The 4-DOF set-point of a body-frame command (`None`: hold); other frames and
/// non-finite values are refused.
pub fn command_setpoint(c: &VelocityCommand) -> Result<Option<[f64; 4]>, LinkError> {
    c.check_for(CommandFrame::Body)?;
    Ok((c.hold == 0).then_some([
        c.linear_m_s[0],
        c.linear_m_s[1],
        c.linear_m_s[2],
        c.angular_rad_s[2],
    ]))
}

impl VehicleLink for MavlinkVehicle {
    fn state(&mut self, now_ns: u64) -> Result<VehicleState, LinkError> {
        if !self.link.status().vehicle.link_up {
            return Err(LinkError::Down);
        }
        servo_state(self.link.state(), now_ns, self.config.state_timeout_ns)
    }

    fn send(&mut self, command: &VelocityCommand) -> Result<(), LinkError> {
        let sp = command_setpoint(command)?;
        if !self.link.status().vehicle.link_up {
            return Err(LinkError::Down);
        }
        self.link.send_setpoint(sp, command.time_ns);
        Ok(())
    }

    fn hold(&mut self, now_ns: u64) -> Result<(), LinkError> {
        self.link.send_setpoint(None, now_ns);
        Ok(())
    }

    fn last_delivery(&self) -> Option<Delivery> {
        self.link.last_delivery()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_schemas::CommandRefusal;

    fn state(flags: u32, time_ns: u64) -> Option<VehicleState> {
        Some(VehicleState {
            time_ns,
            flags,
            ..VehicleState::default()
        })
    }

    #[test]
    fn the_pose_is_valid_only_while_flying_linked_and_fresh() {
        let all = vehicle_flags::POSE_VALID | vehicle_flags::FLYING | vehicle_flags::LINK_UP;
        assert_eq!(servo_state(state(all, 90), 100, 50).unwrap().flags, all);
        let held = servo_state(
            state(vehicle_flags::POSE_VALID | vehicle_flags::LINK_UP, 90),
            100,
            50,
        );
        assert_eq!(held.unwrap().flags & vehicle_flags::POSE_VALID, 0);
        assert_eq!(
            servo_state(state(all & !vehicle_flags::LINK_UP, 90), 100, 50),
            Err(LinkError::Down)
        );
        assert_eq!(
            servo_state(state(all, 10), 100, 50),
            Err(LinkError::StateTimeout { age_ns: 90 })
        );
        assert!(servo_state(None, 100, 50).is_err());
    }

    #[test]
    fn body_commands_become_setpoints_and_others_are_refused() {
        let mut c = VelocityCommand::new(5, CommandFrame::Body, [0.5, 0.1, -0.2], [0.0, 0.0, 0.3]);
        assert_eq!(command_setpoint(&c), Ok(Some([0.5, 0.1, -0.2, 0.3])));
        c.hold = 1;
        assert_eq!(command_setpoint(&c), Ok(None));
        c.frame = CommandFrame::Camera.code();
        assert!(matches!(
            command_setpoint(&c),
            Err(LinkError::Refused(CommandRefusal::WrongFrame { .. }))
        ));
        let nan = VelocityCommand::new(5, CommandFrame::Body, [f64::NAN, 0.0, 0.0], [0.0; 3]);
        assert_eq!(
            command_setpoint(&nan),
            Err(LinkError::Refused(CommandRefusal::NonFinite))
        );
    }
}
