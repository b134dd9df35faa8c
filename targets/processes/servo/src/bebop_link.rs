//! The Bebop as the servo's vehicle: [`VehicleLink`] for `crossvs_bebop`'s ARSDK3 client
//! ([`BebopLink`]), and [`BebopVehicle`], the link with the servo's start-up and shutdown
//! (connect on the servo's clock, take off, wait until hovering; land or hover at the end).
//!
//! The Bebop takes body-frame 4-DOF set-points (`linear_m_s` FLU, `angular_rad_s[2]` yaw
//! rate); camera-frame commands are refused. Its odometry (`VehicleState`) is FLU at
//! take-off, stamped with the servo's monotonic clock; the pose is marked invalid (the core
//! holds) while the drone is not airborne, and the state is an error while the link is down.

use std::sync::Arc;
use std::time::Duration;

use crossvs_bebop::client::{check_command, BebopError, BebopLink, COMMAND_FRAME};
use crossvs_bebop::message::FlyingState;
use crossvs_clock::Clock;
use shm_schemas::{vehicle_flags, VehicleState, VelocityCommand};

use crate::signals;
use crossvs_config::servo_config::{BebopLinkConfig, ExitAction};
use crossvs_servo_host::{LinkError, VehicleLink};
use crossvs_tick_record::Delivery;
use shm_schemas::CommandRefusal;

/// The odometry for the servo: `POSE_VALID` only while airborne (a landed or landing
/// drone does not follow set-points, so the core must hold).
fn servo_state(mut state: VehicleState) -> Result<VehicleState, LinkError> {
    if state.flags & vehicle_flags::LINK_UP == 0 {
        return Err(LinkError::Down);
    }
    if state.flags & vehicle_flags::FLYING == 0 {
        state.flags &= !vehicle_flags::POSE_VALID;
    }
    Ok(state)
}

/// The drone's odometry; [`LinkError::Down`] while the link is down. Connect with
/// [`BebopLink::connect_with_clock`] and the servo's clock so its times are the servo's.
fn link_state(link: &BebopLink) -> Result<VehicleState, LinkError> {
    servo_state(link.state())
}

/// The set-point, held by the link for its `command_timeout_ms` (then hover).
fn link_send(link: &BebopLink, command: &VelocityCommand) -> Result<(), LinkError> {
    // Refuses what the Bebop cannot fly: another frame, non-finite values.
    check_command(command)?;
    if !link.status().link_up {
        return Err(LinkError::Down);
    }
    link.send(command).map_err(|e| match e {
        BebopError::UnsupportedFrame(found) => LinkError::Refused(CommandRefusal::WrongFrame {
            expected: COMMAND_FRAME,
            found,
        }),
        _ => LinkError::Down,
    })
}

fn link_delivery(link: &BebopLink) -> Option<Delivery> {
    link.last_delivery().map(|d| Delivery {
        command_time_ns: d.command_time_ns,
        sent_ns: d.sent_ns,
    })
}

/// Why the Bebop vehicle could not start or finish.
#[derive(Debug, thiserror::Error)]
pub enum BebopVehicleError {
    /// Connecting (handshake, settings) failed.
    #[error("connecting to the Bebop at {addr}: {source}")]
    Connect {
        /// The drone's address.
        addr: std::net::SocketAddr,
        /// Why.
        source: BebopError,
    },
    /// Take-off was refused or did not reach hovering in time.
    #[error("take-off: {0}")]
    TakeOff(BebopError),
    /// The battery is at or below the configured floor: no take-off.
    #[error("battery at {battery_pct} %, at or below the floor of {floor_pct} %: no take-off")]
    LowBattery {
        /// Reported charge, percent.
        battery_pct: u8,
        /// `link.bebop.arsdk.safety.battery_floor_pct`.
        floor_pct: f64,
    },
    /// The climb to `link.bebop.climb_to_m` did not arrive in time (the drone was told to
    /// land).
    #[error(
        "climbing to {target_m} m above take-off: at {reached_m:.2} m after {timeout_s} s \
         (link.bebop.take_off_timeout_s)"
    )]
    Climb {
        /// `link.bebop.climb_to_m`.
        target_m: f64,
        /// The altitude reported last.
        reached_m: f64,
        /// The wait, seconds.
        timeout_s: f64,
    },
    /// The link refused the climb's set-point.
    #[error("climbing: {0}")]
    ClimbCommand(BebopError),
    /// SIGINT/SIGTERM during start-up (the drone was told to land).
    #[error("stopped by a signal during start-up")]
    Interrupted,
    /// Landing was refused or did not finish in time.
    #[error("landing: {0}")]
    Land(BebopError),
}

/// A [`BebopLink`] with the servo's start-up and shutdown.
#[derive(Debug)]
pub struct BebopVehicle {
    link: BebopLink,
    config: BebopLinkConfig,
}

/// Waits for `pred` in short slices, so that SIGINT/SIGTERM ends the wait.
fn wait_flying_state(
    link: &BebopLink,
    timeout: Duration,
    pred: impl Fn(FlyingState) -> bool + Copy,
    interruptible: bool,
) -> Result<FlyingState, Option<BebopError>> {
    let t0 = std::time::Instant::now();
    loop {
        let left = timeout.saturating_sub(t0.elapsed());
        let slice = left.min(Duration::from_millis(100));
        match link.wait_for(slice, pred) {
            Ok(s) => return Ok(s),
            Err(e) if left <= slice => return Err(Some(e)),
            Err(_) => {}
        }
        if interruptible && signals::stop_requested() {
            return Err(None);
        }
    }
}

/// Within this of the start altitude the climb is done, m.
const CLIMB_TOLERANCE_M: f64 = 0.05;
/// Climb rate per metre still to climb, 1/s (arrives slowly: no overshoot to speak of).
const CLIMB_GAIN_PER_S: f64 = 1.0;
/// Slowest and fastest climb commanded, m/s (the link's safety limits clamp it again).
const CLIMB_SPEED_M_S: (f64, f64) = (0.1, 0.5);

/// Climbs straight up (nothing else commanded) to `target_m` above take-off, by the
/// reported altitude, then hovers; returns the altitude reached. Ends the wait on
/// SIGINT/SIGTERM.
fn climb(
    link: &BebopLink,
    clock: &dyn Clock,
    target_m: f64,
    timeout: Duration,
) -> Result<f64, BebopVehicleError> {
    let t0 = std::time::Instant::now();
    let result = loop {
        let altitude = link.status().altitude_m;
        let left = target_m - altitude;
        if left <= CLIMB_TOLERANCE_M {
            break Ok(altitude);
        }
        if t0.elapsed() >= timeout {
            break Err(BebopVehicleError::Climb {
                target_m,
                reached_m: altitude,
                timeout_s: timeout.as_secs_f64(),
            });
        }
        if signals::stop_requested() {
            break Err(BebopVehicleError::Interrupted);
        }
        let vz = (CLIMB_GAIN_PER_S * left).clamp(CLIMB_SPEED_M_S.0, CLIMB_SPEED_M_S.1);
        let up = VelocityCommand::new(clock.now_ns(), COMMAND_FRAME, [0.0, 0.0, vz], [0.0; 3]);
        if let Err(e) = link.send(&up) {
            break Err(BebopVehicleError::ClimbCommand(e));
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    link.hold();
    result
}

impl BebopVehicle {
    /// Connects on the servo's clock (its state times are then the loop's), then (with
    /// `take_off`) checks the battery, takes off and waits until hovering, then (with
    /// `climb_to_m`) climbs to the start altitude and hovers there. SIGINT/SIGTERM during
    /// the take-off or the climb lands the drone and returns
    /// [`BebopVehicleError::Interrupted`].
    pub fn start(
        config: &BebopLinkConfig,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, BebopVehicleError> {
        let addr = config.arsdk.drone;
        let link = BebopLink::connect_with_clock(config.arsdk.clone(), clock.clone())
            .map_err(|source| BebopVehicleError::Connect { addr, source })?;
        let status = link.status();
        tracing::info!(
            %addr,
            flying_state = ?status.flying_state,
            battery_pct = ?status.battery_pct,
            "bebop link up"
        );
        if config.take_off {
            let floor = config.arsdk.safety.battery_floor_pct;
            if let Some(b) = status.battery_pct {
                if f64::from(b) <= floor {
                    return Err(BebopVehicleError::LowBattery {
                        battery_pct: b,
                        floor_pct: floor,
                    });
                }
            }
            if !status.flying_state.is_some_and(FlyingState::is_airborne) {
                link.take_off().map_err(BebopVehicleError::TakeOff)?;
                let timeout = Duration::from_nanos(config.take_off_timeout_ns);
                match wait_flying_state(&link, timeout, FlyingState::is_airborne, true) {
                    Ok(s) => tracing::info!(state = ?s, "airborne"),
                    Err(e) => {
                        let _ = link.land();
                        return Err(e.map_or(BebopVehicleError::Interrupted, |e| {
                            BebopVehicleError::TakeOff(e)
                        }));
                    }
                }
            }
            if let Some(target_m) = config.climb_to_m {
                let timeout = Duration::from_nanos(config.take_off_timeout_ns);
                match climb(&link, clock.as_ref(), target_m, timeout) {
                    Ok(m) => tracing::info!(altitude_m = m, "at the start altitude"),
                    Err(e) => {
                        let _ = link.land();
                        return Err(e);
                    }
                }
            }
        }
        Ok(Self {
            link,
            config: config.clone(),
        })
    }

    /// The ARSDK3 link.
    pub fn link(&self) -> &BebopLink {
        &self.link
    }

    /// Hovers, then (`on_exit = "land"`) lands and waits until landed; closes the link.
    pub fn finish(self) -> Result<(), BebopVehicleError> {
        self.link.hold();
        let result = match self.config.on_exit {
            ExitAction::Hover => {
                tracing::info!("leaving the drone hovering");
                Ok(())
            }
            ExitAction::Land => {
                let airborne_or_busy = self
                    .link
                    .status()
                    .flying_state
                    .is_some_and(|s| s != FlyingState::Landed);
                if airborne_or_busy {
                    tracing::info!("landing");
                    self.link
                        .land()
                        .map_err(BebopVehicleError::Land)
                        .and_then(|_| {
                            wait_flying_state(
                                &self.link,
                                Duration::from_nanos(self.config.land_timeout_ns),
                                |s| s == FlyingState::Landed,
                                false,
                            )
                            .map(|_| ())
                            .map_err(|e| BebopVehicleError::Land(e.unwrap_or(BebopError::LinkDown)))
                        })
                } else {
                    Ok(())
                }
            }
        };
        self.link.close();
        result
    }
}

impl VehicleLink for BebopVehicle {
    /// The drone's odometry; [`LinkError::StateTimeout`] when it is older than
    /// `link.state_timeout_s`.
    fn state(&mut self, now_ns: u64) -> Result<VehicleState, LinkError> {
        let s = link_state(&self.link)?;
        let age_ns = now_ns.saturating_sub(s.time_ns);
        if age_ns > self.config.state_timeout_ns {
            return Err(LinkError::StateTimeout { age_ns });
        }
        Ok(s)
    }

    fn send(&mut self, command: &VelocityCommand) -> Result<(), LinkError> {
        link_send(&self.link, command)
    }

    fn hold(&mut self, _now_ns: u64) -> Result<(), LinkError> {
        self.link.hold();
        Ok(())
    }

    fn last_delivery(&self) -> Option<Delivery> {
        link_delivery(&self.link)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(flags: u32) -> VehicleState {
        VehicleState {
            time_ns: 5,
            flags,
            battery_percent: 80,
            position_m: [1.0, 2.0, 3.0],
            orientation_wxyz: [1.0, 0.0, 0.0, 0.0],
            velocity_m_s: [0.0; 3],
            angular_velocity_rad_s: [0.0; 3],
        }
    }

    #[test]
    fn the_pose_is_valid_only_while_flying_and_linked() {
        let all = vehicle_flags::POSE_VALID | vehicle_flags::FLYING | vehicle_flags::LINK_UP;
        assert_eq!(servo_state(state(all)).unwrap().flags, all);
        let landed = servo_state(state(vehicle_flags::POSE_VALID | vehicle_flags::LINK_UP));
        assert_eq!(landed.unwrap().flags & vehicle_flags::POSE_VALID, 0);
        assert_eq!(
            servo_state(state(vehicle_flags::POSE_VALID | vehicle_flags::FLYING)),
            Err(LinkError::Down)
        );
    }
}
