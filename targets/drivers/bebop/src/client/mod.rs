//! The vehicle link: a Bebop (or the emulator) driven over ARSDK3 from a companion
//! computer.
//!
//! [`BebopLink::connect`] performs the TCP handshake, binds the UDP socket, asks for
//! AllSettings and AllStates, pushes the configured settings (each confirmed by its
//! `*Changed` state) and starts two threads:
//! - the **link thread** receives datagrams (acknowledging events, answering pings),
//!   tracks the drone's state, and every `pcmd_period_ms` (25 ms) runs the velocity
//!   tracker and sends one PCMD, resends unacknowledged commands and pings;
//! - the **reconnect thread** retries the handshake every `reconnect_interval_ms` while
//!   the link is lost.
//!
//! The link is lost when nothing arrives for `link_timeout_ms`; from then on, and
//! whenever the servo's last command is older than `command_timeout_ms`, the PCMD is
//! all zeros (hover). Data arriving again (a drop-out that ended) or a successful new
//! handshake (a drone that restarted) brings the link back up; after a new handshake
//! the settings are pushed again.
//!
//! Command staleness is measured from when [`BebopLink::send`] was called, on the
//! link's clock, not from `VelocityCommand::time_ns` (the servo's clock may differ).

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use shm_schemas::{vehicle_flags, CommandFrame, CommandRefusal, VehicleState, VelocityCommand};
use thiserror::Error;
use tracing::{debug, info, warn};

use crate::convert::{quat_from_rpy, OdomFrame};
use crate::handshake::{parse_response, ConnectRequest, HandshakeError};
use crate::message::{FlyingState, Message, Pcmd, SettingRange};
use crate::session::{Role, Session, SessionError, SessionEvent, SessionStats};
use crate::tracking::{limit_command, LimitFlags, TrackerInput, VelocityTracker};
use crossvs_config::bebop::{BebopConfig, BebopConfigError};
// The link reads time only through a `Clock` (the one clock of every crossvs process):
// `Monotonic` by default, so its state times compare with the servo's.
use crossvs_clock::{Clock, Monotonic};

mod threads;

use threads::{handshake, link_thread, reconnect_thread};

/// The one frame the Bebop flies: body-frame 4-DOF set-points (`linear_m_s` FLU,
/// `angular_rad_s[2]` yaw rate).
pub const COMMAND_FRAME: CommandFrame = CommandFrame::Body;

/// What the Bebop can fly: a command in [`COMMAND_FRAME`] with every component finite.
/// [`BebopLink::send`] refuses another frame by this check (and hovers on a non-finite
/// set-point); a vehicle link in front of it calls it to refuse both.
pub fn check_command(command: &VelocityCommand) -> Result<(), CommandRefusal> {
    command.check_for(COMMAND_FRAME)
}

/// Errors of the link.
#[derive(Debug, Error)]
pub enum BebopError {
    /// The configuration is invalid.
    #[error(transparent)]
    Config(#[from] BebopConfigError),
    /// A socket operation failed.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// The handshake failed or was refused.
    #[error("handshake with {addr}: {source}")]
    Handshake {
        /// The drone's address.
        addr: SocketAddr,
        /// Why.
        source: HandshakeError,
    },
    /// The drone did not answer the handshake in time.
    #[error("handshake with {addr} timed out after {timeout_ms} ms")]
    HandshakeTimeout {
        /// The drone's address.
        addr: SocketAddr,
        /// The timeout.
        timeout_ms: u64,
    },
    /// A command could not be queued.
    #[error(transparent)]
    Session(#[from] SessionError),
    /// The drone did not confirm a setting in time.
    #[error("{setting} not confirmed within {timeout_ms} ms")]
    NotConfirmed {
        /// Which setting.
        setting: &'static str,
        /// The timeout.
        timeout_ms: u64,
    },
    /// Waiting for a flying state timed out.
    #[error("flying state still {current:?} after {timeout_ms} ms")]
    StateTimeout {
        /// The state when the wait ended.
        current: Option<FlyingState>,
        /// The timeout.
        timeout_ms: u64,
    },
    /// The velocity command is not in the body frame (its `frame` value, which may name no
    /// frame).
    #[error(
        "velocity command frame {0} is not supported (the Bebop takes body-frame 4-DOF commands, frame 0)"
    )]
    UnsupportedFrame(u32),
    /// The link is down (for operations that need it up).
    #[error("link to the drone is down")]
    LinkDown,
}

/// A drone setting the link can set and wait for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Setting {
    /// MaxTilt, degrees.
    MaxTilt = 0,
    /// MaxVerticalSpeed, m/s.
    MaxVerticalSpeed = 1,
    /// MaxRotationSpeed, deg/s.
    MaxRotationSpeed = 2,
    /// MaxAltitude, m.
    MaxAltitude = 3,
}

impl Setting {
    fn name(self) -> &'static str {
        match self {
            Self::MaxTilt => "MaxTilt",
            Self::MaxVerticalSpeed => "MaxVerticalSpeed",
            Self::MaxRotationSpeed => "MaxRotationSpeed",
            Self::MaxAltitude => "MaxAltitude",
        }
    }

    fn command(self, v: f32) -> Message {
        match self {
            Self::MaxTilt => Message::SetMaxTilt(v),
            Self::MaxVerticalSpeed => Message::SetMaxVerticalSpeed(v),
            Self::MaxRotationSpeed => Message::SetMaxRotationSpeed(v),
            Self::MaxAltitude => Message::SetMaxAltitude(v),
        }
    }
}

/// The first PCMD that carried a new set-point ([`BebopLink::last_delivery`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PcmdDelivery {
    /// `VelocityCommand::time_ns` of the set-point carried.
    pub command_time_ns: u64,
    /// When the datagram had been handed to the OS (after `send_to`), on the link's clock.
    pub sent_ns: u64,
}

/// What the link knows about the drone and itself.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkStatus {
    /// Something arrived within `link_timeout_ms`.
    pub link_up: bool,
    /// Last reported flying state.
    pub flying_state: Option<FlyingState>,
    /// Last reported battery, percent.
    pub battery_pct: Option<u8>,
    /// Last reported speed, NED, m/s.
    pub speed_ned: [f32; 3],
    /// Last reported attitude (roll, pitch, yaw; aerospace convention), rad.
    pub attitude: [f32; 3],
    /// Last reported altitude above take-off, m.
    pub altitude_m: f64,
    /// Confirmed settings (MaxTilt, MaxVerticalSpeed, MaxRotationSpeed, MaxAltitude).
    pub settings: [Option<SettingRange>; 4],
    /// The last PCMD sent.
    pub last_pcmd: Pcmd,
    /// PCMDs sent since connecting.
    pub pcmd_sent: u64,
    /// Non-hover PCMDs sent while the link was down (must stay 0).
    pub pcmd_active_while_down: u64,
    /// Times the link was lost.
    pub link_losses: u64,
    /// Successful handshakes after the first.
    pub reconnects: u64,
    /// Safety limits acting on the current command.
    pub limits: LimitFlags,
    /// The link landed the drone because the battery reached the floor.
    pub battery_landing: bool,
    /// Last ping round trip, ns.
    pub rtt_ns: Option<u64>,
    /// Network counters.
    pub stats: SessionStats,
}

#[derive(Debug)]
struct Tracked {
    flying_state: Option<FlyingState>,
    speed_ned: [f32; 3],
    attitude: [f32; 3],
    altitude_m: f64,
    battery_pct: Option<u8>,
    have_attitude: bool,
    odom: Option<OdomFrame>,
    position_odom: [f64; 3],
    last_speed_ns: Option<u64>,
    last_navdata_ns: u64,
    settings: [Option<SettingRange>; 4],
    setting_counts: [u64; 4],
    all_states: u64,
    all_settings: u64,
}

impl Tracked {
    fn new() -> Self {
        Self {
            flying_state: None,
            speed_ned: [0.0; 3],
            attitude: [0.0; 3],
            altitude_m: 0.0,
            battery_pct: None,
            have_attitude: false,
            odom: None,
            position_odom: [0.0; 3],
            last_speed_ns: None,
            last_navdata_ns: 0,
            settings: [None; 4],
            setting_counts: [0; 4],
            all_states: 0,
            all_settings: 0,
        }
    }
}

struct Inner {
    session: Session,
    drone_c2d: SocketAddr,
    connected_at_ns: u64,
    link_up: bool,
    tracked: Tracked,
    setpoint: Option<([f64; 4], u64)>,
    /// `VelocityCommand::time_ns` of the set-point.
    setpoint_command_ns: u64,
    /// A set-point no PCMD has carried yet (`pcmd_on_new_setpoint`).
    setpoint_pending: bool,
    last_delivery: Option<PcmdDelivery>,
    tracker: VelocityTracker,
    last_tick_ns: Option<u64>,
    last_pcmd: Pcmd,
    pcmd_sent: u64,
    pcmd_active_while_down: u64,
    link_losses: u64,
    reconnects: u64,
    limits: LimitFlags,
    battery_landing: bool,
    pending_push: bool,
    out: Vec<u8>,
}

struct Shared {
    inner: Mutex<Inner>,
    changed: Condvar,
    stop: AtomicBool,
    socket: UdpSocket,
    /// Where an empty datagram wakes the link thread from its receive (the socket itself,
    /// over loopback).
    wake_addr: SocketAddr,
    config: BebopConfig,
    clock: Arc<dyn Clock>,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn flush(&self, inner: &mut Inner) {
        if !inner.out.is_empty() {
            if let Err(e) = self.socket.send_to(&inner.out, inner.drone_c2d) {
                debug!("udp send: {e}");
            }
            inner.out.clear();
        }
    }

    fn send_message(&self, m: &Message) -> Result<(), BebopError> {
        let now = self.clock.now_ns();
        let mut g = self.lock();
        let inner = &mut *g;
        inner.session.send_message(now, m, &mut inner.out)?;
        self.flush(inner);
        Ok(())
    }
}

/// The link to one Bebop. Dropping it (or [`BebopLink::close`]) sends a last hover PCMD
/// and stops its threads; land first.
pub struct BebopLink {
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<()>>,
}

impl std::fmt::Debug for BebopLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BebopLink")
            .field("drone", &self.shared.config.drone)
            .finish_non_exhaustive()
    }
}

impl BebopLink {
    /// Connects to the drone (or emulator) at `drone` with the default configuration and
    /// a handshake timeout.
    pub fn connect_to(drone: SocketAddr, timeout: Duration) -> Result<Self, BebopError> {
        let mut config = BebopConfig::for_drone(drone);
        config.connect_timeout_ms = timeout.as_millis().clamp(100, 30_000) as u64;
        Self::connect(config)
    }

    /// Connects on CLOCK_MONOTONIC ([`Monotonic`]).
    pub fn connect(config: BebopConfig) -> Result<Self, BebopError> {
        Self::connect_with_clock(config, Arc::new(Monotonic))
    }

    /// Connects: handshake (within `connect_timeout_ms`), UDP, AllSettings, AllStates,
    /// then pushes `config.settings` and waits for each confirmation.
    pub fn connect_with_clock(
        config: BebopConfig,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, BebopError> {
        config.validate()?;
        let bind_ip: std::net::IpAddr = if config.drone.ip().is_loopback() {
            [127, 0, 0, 1].into()
        } else {
            [0, 0, 0, 0].into()
        };
        let socket = UdpSocket::bind((bind_ip, config.d2c_port)).map_err(|e| BebopError::Io {
            what: "bind the d2c UDP port",
            source: e,
        })?;
        let d2c_port = socket
            .local_addr()
            .map_err(|e| BebopError::Io {
                what: "d2c port",
                source: e,
            })?
            .port();
        let timeout = Duration::from_millis(config.connect_timeout_ms);
        let c2d = handshake(config.drone, d2c_port, &config.controller_name, timeout)?;
        info!(drone = %config.drone, c2d, d2c_port, "connected");
        let now = clock.now_ns();
        let shared = Arc::new(Shared {
            inner: Mutex::new(Inner {
                session: Session::new(Role::Controller),
                drone_c2d: SocketAddr::new(config.drone.ip(), c2d),
                connected_at_ns: now,
                link_up: true,
                tracked: Tracked::new(),
                setpoint: None,
                setpoint_command_ns: 0,
                setpoint_pending: false,
                last_delivery: None,
                tracker: VelocityTracker::new(config.tracking),
                last_tick_ns: None,
                last_pcmd: Pcmd::HOVER,
                pcmd_sent: 0,
                pcmd_active_while_down: 0,
                link_losses: 0,
                reconnects: 0,
                limits: LimitFlags::default(),
                battery_landing: false,
                pending_push: false,
                out: Vec::with_capacity(1024),
            }),
            changed: Condvar::new(),
            stop: AtomicBool::new(false),
            socket,
            wake_addr: SocketAddr::from(([127, 0, 0, 1], d2c_port)),
            config,
            clock,
        });
        let mut link = Self {
            shared: Arc::clone(&shared),
            threads: Vec::new(),
        };
        let s = Arc::clone(&shared);
        link.threads.push(
            std::thread::Builder::new()
                .name("bebop-link".into())
                .spawn(move || link_thread(&s))
                .map_err(|e| BebopError::Io {
                    what: "spawn the link thread",
                    source: e,
                })?,
        );
        let s = Arc::clone(&shared);
        link.threads.push(
            std::thread::Builder::new()
                .name("bebop-reconnect".into())
                .spawn(move || reconnect_thread(&s, d2c_port))
                .map_err(|e| BebopError::Io {
                    what: "spawn the reconnect thread",
                    source: e,
                })?,
        );
        link.sync_and_push()?;
        Ok(link)
    }

    /// AllSettings, AllStates, then every configured setting with its confirmation.
    fn sync_and_push(&self) -> Result<(), BebopError> {
        let timeout = Duration::from_millis(self.shared.config.settings_timeout_ms);
        let (states0, settings0) = {
            let g = self.shared.lock();
            (g.tracked.all_states, g.tracked.all_settings)
        };
        self.shared.send_message(&Message::AllSettings)?;
        self.shared.send_message(&Message::AllStates)?;
        self.wait(timeout, |g| {
            g.tracked.all_states > states0 && g.tracked.all_settings > settings0
        })
        .map_err(|_| BebopError::NotConfirmed {
            setting: "AllStates/AllSettings",
            timeout_ms: timeout.as_millis() as u64,
        })?;
        let s = self.shared.config.settings;
        self.set(Setting::MaxTilt, s.max_tilt_deg)?;
        self.set(Setting::MaxVerticalSpeed, s.max_vertical_speed_m_s)?;
        self.set(Setting::MaxRotationSpeed, s.max_rotation_speed_deg_s)?;
        self.set(Setting::MaxAltitude, s.max_altitude_m)?;
        Ok(())
    }

    fn wait(
        &self,
        timeout: Duration,
        mut done: impl FnMut(&Inner) -> bool,
    ) -> Result<(), BebopError> {
        let t0 = Instant::now();
        let mut g = self.shared.lock();
        while !done(&g) {
            let left = timeout.saturating_sub(t0.elapsed());
            if left.is_zero() {
                return Err(BebopError::LinkDown);
            }
            g = self
                .shared
                .changed
                .wait_timeout(g, left.min(Duration::from_millis(50)))
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
        Ok(())
    }

    /// Sets a drone setting and waits for its `*Changed` confirmation; returns the
    /// value the drone reports (it clamps to its own range).
    pub fn set(&self, setting: Setting, value: f32) -> Result<f32, BebopError> {
        let idx = setting as usize;
        let before = self.shared.lock().tracked.setting_counts[idx];
        self.shared.send_message(&setting.command(value))?;
        let timeout = Duration::from_millis(self.shared.config.settings_timeout_ms);
        self.wait(timeout, |g| g.tracked.setting_counts[idx] > before)
            .map_err(|_| BebopError::NotConfirmed {
                setting: setting.name(),
                timeout_ms: timeout.as_millis() as u64,
            })?;
        let g = self.shared.lock();
        Ok(g.tracked.settings[idx].map_or(value, |r| r.current))
    }

    /// MaxTilt, degrees (confirmed).
    pub fn set_max_tilt(&self, deg: f32) -> Result<f32, BebopError> {
        self.set(Setting::MaxTilt, deg)
    }

    /// MaxVerticalSpeed, m/s (confirmed).
    pub fn set_max_vertical_speed(&self, m_s: f32) -> Result<f32, BebopError> {
        self.set(Setting::MaxVerticalSpeed, m_s)
    }

    /// MaxRotationSpeed, deg/s (confirmed).
    pub fn set_max_rotation_speed(&self, deg_s: f32) -> Result<f32, BebopError> {
        self.set(Setting::MaxRotationSpeed, deg_s)
    }

    /// MaxAltitude, m (confirmed).
    pub fn set_max_altitude(&self, m: f32) -> Result<f32, BebopError> {
        self.set(Setting::MaxAltitude, m)
    }

    /// Sends TakeOff (acknowledged buffer). Use [`BebopLink::wait_for`] to wait for
    /// hovering.
    pub fn take_off(&self) -> Result<(), BebopError> {
        {
            let mut g = self.shared.lock();
            g.setpoint = None;
            g.battery_landing = false;
        }
        self.shared.send_message(&Message::TakeOff)
    }

    /// Sends Landing.
    pub fn land(&self) -> Result<(), BebopError> {
        self.shared.lock().setpoint = None;
        self.shared.send_message(&Message::Landing)
    }

    /// Cuts the motors (emergency buffer, retried until acknowledged).
    pub fn emergency(&self) -> Result<(), BebopError> {
        self.shared.lock().setpoint = None;
        self.shared.send_message(&Message::Emergency)
    }

    /// Sets the velocity set-point (body frame, 4 DOF: `linear_m_s` FLU and
    /// `angular_rad_s[2]` yaw rate). It is held for `command_timeout_ms`, then replaced
    /// by hover. `hold == 1` or a non-finite value commands hover at once.
    pub fn send(&self, cmd: &VelocityCommand) -> Result<(), BebopError> {
        if let Err(CommandRefusal::WrongFrame { found, .. }) = check_command(cmd) {
            return Err(BebopError::UnsupportedFrame(found));
        }
        let sp = [
            cmd.linear_m_s[0],
            cmd.linear_m_s[1],
            cmd.linear_m_s[2],
            cmd.angular_rad_s[2],
        ];
        let now = self.shared.clock.now_ns();
        let mut g = self.shared.lock();
        g.setpoint = if cmd.hold != 0 || !sp.iter().all(|v| v.is_finite()) {
            None
        } else {
            Some((sp, now))
        };
        let wake = self.shared.config.pcmd_on_new_setpoint
            && g.setpoint.is_some()
            && cmd.time_ns != g.setpoint_command_ns;
        g.setpoint_command_ns = cmd.time_ns;
        g.setpoint_pending |= wake;
        drop(g);
        if wake {
            // Wake the link thread from its receive; a failure only delays the PCMD to the
            // next period.
            let _ = self.shared.socket.send_to(&[], self.shared.wake_addr);
        }
        Ok(())
    }

    /// The latest PCMD that carried a set-point new to the drone (the first PCMD computed
    /// from it), with when it was handed to the OS; `None` before the first.
    pub fn last_delivery(&self) -> Option<PcmdDelivery> {
        self.shared.lock().last_delivery
    }

    /// Hover now: drops the set-point (the next PCMD, within 25 ms, is all zeros).
    pub fn hold(&self) {
        self.shared.lock().setpoint = None;
    }

    /// The drone's state as odometry: FLU at take-off (x along the heading at take-off,
    /// y left, z up), position dead-reckoned from the reported speed with the reported
    /// altitude as z.
    pub fn state(&self) -> VehicleState {
        let now = self.shared.clock.now_ns();
        let g = self.shared.lock();
        let t = &g.tracked;
        let odom = t.odom.unwrap_or_default();
        let speed = t.speed_ned.map(f64::from);
        let [r, p, y] = odom.attitude(
            f64::from(t.attitude[0]),
            f64::from(t.attitude[1]),
            f64::from(t.attitude[2]),
        );
        let mut flags = 0;
        if t.have_attitude && t.odom.is_some() {
            flags |= vehicle_flags::POSE_VALID;
        }
        if t.flying_state.is_some_and(FlyingState::is_airborne) {
            flags |= vehicle_flags::FLYING;
        }
        if g.link_up {
            flags |= vehicle_flags::LINK_UP;
        }
        VehicleState {
            time_ns: if t.last_navdata_ns > 0 {
                t.last_navdata_ns
            } else {
                now
            },
            flags,
            battery_percent: u32::from(t.battery_pct.unwrap_or(0)),
            position_m: t.position_odom,
            orientation_wxyz: quat_from_rpy(r, p, y),
            velocity_m_s: odom.velocity(speed),
            angular_velocity_rad_s: [0.0; 3],
        }
    }

    /// The link's status.
    pub fn status(&self) -> LinkStatus {
        let g = self.shared.lock();
        LinkStatus {
            link_up: g.link_up,
            flying_state: g.tracked.flying_state,
            battery_pct: g.tracked.battery_pct,
            speed_ned: g.tracked.speed_ned,
            attitude: g.tracked.attitude,
            altitude_m: g.tracked.altitude_m,
            settings: g.tracked.settings,
            last_pcmd: g.last_pcmd,
            pcmd_sent: g.pcmd_sent,
            pcmd_active_while_down: g.pcmd_active_while_down,
            link_losses: g.link_losses,
            reconnects: g.reconnects,
            limits: g.limits,
            battery_landing: g.battery_landing,
            rtt_ns: g.session.last_rtt_ns(),
            stats: g.session.stats(),
        }
    }

    /// Waits until the flying state satisfies `pred`.
    pub fn wait_for(
        &self,
        timeout: Duration,
        pred: impl Fn(FlyingState) -> bool,
    ) -> Result<FlyingState, BebopError> {
        match self.wait(timeout, |g| g.tracked.flying_state.is_some_and(&pred)) {
            Ok(()) => Ok(self
                .shared
                .lock()
                .tracked
                .flying_state
                .unwrap_or(FlyingState::Landed)),
            Err(_) => Err(BebopError::StateTimeout {
                current: self.shared.lock().tracked.flying_state,
                timeout_ms: timeout.as_millis() as u64,
            }),
        }
    }

    /// Waits until the link is up.
    pub fn wait_link_up(&self, timeout: Duration) -> Result<(), BebopError> {
        self.wait(timeout, |g| g.link_up)
    }

    /// Stops the threads (the drone's own watchdog then hovers it).
    pub fn close(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        if self.shared.stop.load(Ordering::Relaxed) {
            return;
        }
        // A last hover, so the drone does not keep the last set-point until its own
        // watchdog expires.
        {
            let now = self.shared.clock.now_ns();
            let mut g = self.shared.lock();
            let g = &mut *g;
            g.setpoint = None;
            let _ = g
                .session
                .send_message(now, &Message::Pcmd(Pcmd::HOVER), &mut g.out);
            self.shared.flush(g);
        }
        self.shared.stop.store(true, Ordering::Relaxed);
        self.shared.changed.notify_all();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for BebopLink {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Shortest time between two PCMDs when `pcmd_on_new_setpoint` sends one early (at most
/// 100 PCMDs per second, whatever the servo's rate).
pub const EARLY_PCMD_MIN_INTERVAL_MS: u64 = 10;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_finite_body_commands_pass() {
        let mut c = VelocityCommand {
            time_ns: 0,
            frame: CommandFrame::Body.code(),
            hold: 0,
            linear_m_s: [0.5, 0.0, 0.0],
            angular_rad_s: [0.0, 0.0, 0.1],
        };
        assert_eq!(check_command(&c), Ok(()));
        c.frame = CommandFrame::Camera.code();
        assert_eq!(
            check_command(&c),
            Err(CommandRefusal::WrongFrame {
                expected: CommandFrame::Body,
                found: CommandFrame::Camera.code()
            })
        );
        c.frame = CommandFrame::Body.code();
        c.linear_m_s[1] = f64::NAN;
        assert_eq!(check_command(&c), Err(CommandRefusal::NonFinite));
    }
}
