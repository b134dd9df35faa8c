//! [`MavlinkLink`]: the [`Session`] on a [`Transport`], with its own I/O thread
//! (receive, decode, the session's timers, send) and calls for the servo's thread (the
//! set-point goes out at once, from the caller's thread), on the servo's clock.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crossvs_clock::Clock;
use crossvs_config::mavlink::MavlinkLinkConfig;
use crossvs_tick_record::Delivery;
use shm_schemas::VehicleState;

use crate::autopilot::{result_name, Autopilot};
use crate::codec::dialect::{MavCmd, MavMessage, MavResult, MavSeverity};
use crate::codec::{load_key, DecodeStats, Decoder, Encoder, KeyError, SigningKey};
use crate::convert::Setpoint4;
use crate::session::{CommandOutcome, LinkEvent, Session, VehicleStatus};
use crate::transport::{Received, Transport, MAX_DATAGRAM};

/// Why a link call failed.
#[derive(Debug, thiserror::Error)]
pub enum MavlinkError {
    /// The transport could not be opened.
    #[error("opening {connection}: {source}")]
    Open {
        /// The connection string.
        connection: String,
        /// Why.
        source: std::io::Error,
    },
    /// The signing key could not be read.
    #[error(transparent)]
    Key(#[from] KeyError),
    /// No heartbeat from an autopilot in time.
    #[error("no autopilot heartbeat within {waited_ms} ms")]
    NoHeartbeat {
        /// The wait, ms.
        waited_ms: u64,
    },
    /// The vehicle answered a command with a refusal.
    #[error("{command} refused: {result}")]
    Refused {
        /// The command (`MAV_CMD_...`).
        command: String,
        /// The `COMMAND_ACK` result's name (`DENIED`, `TEMPORARILY_REJECTED`, ...).
        result: &'static str,
    },
    /// No final `COMMAND_ACK` after the retries.
    #[error("{command}: no COMMAND_ACK after the retries")]
    NoAck {
        /// The command.
        command: String,
    },
    /// A state was not reached in time.
    #[error("waiting for {what}: not within {waited_ms} ms (mode {mode}, armed {armed}, altitude {altitude_m:.2} m)")]
    Timeout {
        /// What was waited for.
        what: &'static str,
        /// The wait, ms.
        waited_ms: u64,
        /// The vehicle's mode then.
        mode: String,
        /// Armed then.
        armed: bool,
        /// Its height above the arming point then (NaN: unknown).
        altitude_m: f64,
    },
    /// The link is down.
    #[error("the link is down (no heartbeat)")]
    LinkDown,
    /// SIGINT/SIGTERM (the caller's stop check) during a wait.
    #[error("stopped during {what}")]
    Interrupted {
        /// What was being waited for.
        what: &'static str,
    },
    /// The battery is at or below the floor.
    #[error("battery at {battery_pct} %, at or below the floor of {floor_pct} %: no take-off")]
    LowBattery {
        /// Reported charge.
        battery_pct: u8,
        /// The floor.
        floor_pct: f64,
    },
}

/// The link's counters and what it knows of the vehicle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LinkStatus {
    /// The vehicle.
    pub vehicle: VehicleStatus,
    /// What arrived and what was dropped (garbage, unsigned, bad signatures).
    pub decode: DecodeStats,
    /// Frames sent.
    pub frames_sent: u64,
    /// Sends that failed.
    pub send_errors: u64,
    /// Height above the arming point, m.
    pub altitude_m: Option<f64>,
}

struct Inner {
    session: Session,
    encoder: Encoder,
    decoder: Decoder,
    send_errors: u64,
    delivery: Option<Delivery>,
    delivered_command_ns: Option<u64>,
    out: Vec<MavMessage>,
    bytes: Vec<u8>,
}

struct Shared {
    inner: Mutex<Inner>,
    changed: Condvar,
    transport: Transport,
    clock: Arc<dyn Clock>,
    stop: AtomicBool,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Encodes and sends what the session queued in `g.out`; true when a set-point went.
    fn flush(&self, g: &mut Inner) -> bool {
        let mut setpoint = false;
        let Inner {
            out,
            bytes,
            encoder,
            send_errors,
            ..
        } = g;
        for m in out.drain(..) {
            setpoint |= matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_));
            bytes.clear();
            encoder.encode(&m, bytes);
            match self.transport.send(bytes) {
                Ok(_) => {}
                Err(e) => {
                    *send_errors += 1;
                    tracing::debug!("mavlink send: {e}");
                }
            }
        }
        setpoint
    }
}

/// A MAVLink link to one vehicle.
pub struct MavlinkLink {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for MavlinkLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MavlinkLink")
            .field("transport", &self.shared.transport)
            .finish()
    }
}

fn log_event(autopilot: Option<Autopilot>, e: &LinkEvent) {
    let mode = |m: u32| autopilot.map_or(format!("0x{m:08x}"), |a| a.mode_name(m));
    match e {
        LinkEvent::VehicleFound {
            system_id,
            component_id,
            autopilot,
        } => tracing::info!(
            system_id,
            component_id,
            autopilot = autopilot.name(),
            "vehicle found"
        ),
        LinkEvent::Lost { silent_ns } => {
            tracing::warn!(silent_ms = silent_ns / 1_000_000, "link lost: no heartbeat")
        }
        LinkEvent::Restored { down_ns } => {
            tracing::warn!(down_ms = down_ns / 1_000_000, "link restored")
        }
        LinkEvent::ModeChanged { from, to } => {
            tracing::info!(from = %mode(*from), to = %mode(*to), "mode")
        }
        LinkEvent::Armed(a) => tracing::info!(armed = a, "arming state"),
        LinkEvent::LandedState(s) => tracing::info!(state = ?s, "landed state"),
        LinkEvent::CommandResult { command, result } => {
            if *result == MavResult::MAV_RESULT_ACCEPTED {
                tracing::debug!(?command, "accepted")
            } else {
                tracing::warn!(?command, result = result_name(*result), "command refused")
            }
        }
        LinkEvent::CommandTimedOut { command } => tracing::warn!(?command, "no COMMAND_ACK"),
        LinkEvent::StatusText { severity, text } => {
            if (*severity as u32) <= MavSeverity::MAV_SEVERITY_WARNING as u32 {
                tracing::warn!(%text, "vehicle says")
            } else {
                tracing::info!(%text, "vehicle says")
            }
        }
    }
}

fn io_loop(shared: Arc<Shared>) {
    let mut buf = vec![0u8; MAX_DATAGRAM];
    let mut frames = Vec::new();
    while !shared.stop.load(Ordering::Relaxed) {
        let got = shared.transport.recv(&mut buf, Duration::from_millis(5));
        let now = shared.clock.now_ns();
        let mut g = shared.lock();
        frames.clear();
        match got {
            Ok(Received::Datagram(n, from)) => {
                g.decoder.datagram(&buf[..n], &mut frames);
                if frames
                    .iter()
                    .any(|f| matches!(f.message, MavMessage::HEARTBEAT(_)))
                {
                    shared.transport.heard_from(from);
                }
            }
            Ok(Received::Chunk(n)) => g.decoder.stream(&buf[..n], &mut frames),
            Ok(Received::Nothing) => {}
            Err(e) => {
                tracing::debug!("mavlink receive: {e}");
                drop(g);
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
        }
        for f in &frames {
            g.session.handle(now, f);
        }
        let Inner { session, out, .. } = &mut *g;
        session.poll(now, out);
        shared.flush(&mut g);
        let events = g.session.take_events();
        let autopilot = g.session.status().autopilot;
        drop(g);
        if !frames.is_empty() || !events.is_empty() {
            shared.changed.notify_all();
        }
        for e in &events {
            log_event(autopilot, e);
        }
    }
}

impl MavlinkLink {
    /// Opens the transport, starts the I/O thread and waits for the vehicle's first
    /// heartbeat (`connect_timeout`). Times are `clock`'s.
    pub fn connect(
        config: &MavlinkLinkConfig,
        clock: Arc<dyn Clock>,
    ) -> Result<Self, MavlinkError> {
        let signing = match &config.signing {
            Some(s) => Some(SigningKey {
                key: load_key(std::path::Path::new(&s.key_file))?,
                link_id: s.link_id,
                allow_unsigned: s.allow_unsigned,
            }),
            None => None,
        };
        let transport =
            Transport::open(&config.connection).map_err(|source| MavlinkError::Open {
                connection: format!("{:?}", config.connection),
                source,
            })?;
        let shared = Arc::new(Shared {
            inner: Mutex::new(Inner {
                session: Session::new(config),
                encoder: Encoder::new(config.system_id, config.component_id, signing),
                decoder: Decoder::new(signing),
                send_errors: 0,
                delivery: None,
                delivered_command_ns: None,
                out: Vec::new(),
                bytes: Vec::new(),
            }),
            changed: Condvar::new(),
            transport,
            clock,
            stop: AtomicBool::new(false),
        });
        let thread = {
            let shared = Arc::clone(&shared);
            std::thread::Builder::new()
                .name("mavlink-io".into())
                .spawn(move || io_loop(shared))
                .map_err(|source| MavlinkError::Open {
                    connection: "the I/O thread".into(),
                    source,
                })?
        };
        let link = Self {
            shared,
            thread: Some(thread),
        };
        let timeout = Duration::from_nanos(config.connect_timeout_ns);
        if link
            .wait(timeout, &|| false, |g| g.session.status().link_up)
            .is_err()
        {
            return Err(MavlinkError::NoHeartbeat {
                waited_ms: timeout.as_millis() as u64,
            });
        }
        Ok(link)
    }

    /// The local UDP address (tests, logs).
    pub fn local_addr(&self) -> Option<std::net::SocketAddr> {
        self.shared.transport.local_addr()
    }

    /// The clock the link stamps with.
    pub fn clock(&self) -> &Arc<dyn Clock> {
        &self.shared.clock
    }

    /// Counters and the vehicle's status.
    pub fn status(&self) -> LinkStatus {
        let now = self.shared.clock.now_ns();
        let g = self.shared.lock();
        LinkStatus {
            vehicle: g.session.status(),
            decode: g.decoder.stats(),
            frames_sent: g.encoder.frames(),
            send_errors: g.send_errors,
            altitude_m: g.session.odometry().altitude_m(now),
        }
    }

    /// Odometry messages used and refused so far.
    pub fn odometry_counts(&self) -> crate::odometry::OdometryCounts {
        self.shared.lock().session.odometry().counts()
    }

    /// The servo's state now (see [`Session::state`]); `None` before any odometry.
    pub fn state(&self) -> Option<VehicleState> {
        let now = self.shared.clock.now_ns();
        self.shared.lock().session.state(now)
    }

    /// The latest set-point's delivery: the first datagram that carried a new command.
    pub fn last_delivery(&self) -> Option<Delivery> {
        self.shared.lock().delivery
    }

    /// The servo's set-point (`None`: hold), stamped with its command time; sent now while
    /// streaming.
    pub fn send_setpoint(&self, setpoint: Option<Setpoint4>, command_time_ns: u64) {
        let now = self.shared.clock.now_ns();
        let mut g = self.shared.lock();
        let Inner { session, out, .. } = &mut *g;
        session.set_setpoint(now, setpoint, out);
        if self.shared.flush(&mut g) && g.delivered_command_ns != Some(command_time_ns) {
            g.delivered_command_ns = Some(command_time_ns);
            g.delivery = Some(Delivery {
                command_time_ns,
                sent_ns: self.shared.clock.now_ns(),
            });
        }
    }

    /// Starts or stops the set-point stream (zero until the servo sends).
    pub fn set_streaming(&self, on: bool) {
        self.shared.lock().session.set_streaming(on);
    }

    /// Sends a command and waits for its final `COMMAND_ACK`: `Ok(())` when ACCEPTED,
    /// else the refusal by name. `stop` ends the wait early.
    pub fn command(
        &self,
        command: MavCmd,
        params: [f32; 7],
        stop: &dyn Fn() -> bool,
    ) -> Result<(), MavlinkError> {
        self.shared.lock().session.command(command, params);
        let name = format!("{command:?}");
        // Retries bound the wait; this is a backstop.
        let limit = Duration::from_secs(30);
        let mut outcome = CommandOutcome::Pending;
        let waited = self.wait(limit, stop, |g| {
            outcome = g
                .session
                .outcome(command)
                .unwrap_or(CommandOutcome::Pending);
            matches!(outcome, CommandOutcome::Done(_) | CommandOutcome::TimedOut)
        });
        match (waited, outcome) {
            (Err(true), _) => Err(MavlinkError::Interrupted { what: "a command" }),
            (_, CommandOutcome::Done(MavResult::MAV_RESULT_ACCEPTED)) => Ok(()),
            (_, CommandOutcome::Done(r)) => Err(MavlinkError::Refused {
                command: name,
                result: result_name(r),
            }),
            _ => Err(MavlinkError::NoAck { command: name }),
        }
    }

    /// Waits until `pred(status)` holds; [`MavlinkError::Timeout`] names `what`.
    pub fn wait_for(
        &self,
        what: &'static str,
        timeout: Duration,
        stop: &dyn Fn() -> bool,
        pred: impl Fn(&LinkStatus) -> bool,
    ) -> Result<LinkStatus, MavlinkError> {
        let mut last = self.status();
        let clock = Arc::clone(&self.shared.clock);
        let r = self.wait(timeout, stop, |g| {
            last = LinkStatus {
                vehicle: g.session.status(),
                decode: g.decoder.stats(),
                frames_sent: g.encoder.frames(),
                send_errors: g.send_errors,
                altitude_m: g.session.odometry().altitude_m(clock.now_ns()),
            };
            pred(&last)
        });
        match r {
            Ok(()) => Ok(last),
            Err(true) => Err(MavlinkError::Interrupted { what }),
            Err(false) => Err(MavlinkError::Timeout {
                what,
                waited_ms: timeout.as_millis() as u64,
                mode: last.vehicle.mode_name(),
                armed: last.vehicle.armed,
                altitude_m: last.altitude_m.unwrap_or(f64::NAN),
            }),
        }
    }

    /// Waits on the I/O thread's notifications (and every 20 ms) until `done`; `Err(true)`
    /// when `stop` said so, `Err(false)` on the timeout.
    fn wait(
        &self,
        timeout: Duration,
        stop: &dyn Fn() -> bool,
        mut done: impl FnMut(&Inner) -> bool,
    ) -> Result<(), bool> {
        let t0 = Instant::now();
        let mut g = self.shared.lock();
        loop {
            if done(&g) {
                return Ok(());
            }
            if stop() {
                return Err(true);
            }
            let left = timeout.saturating_sub(t0.elapsed());
            if left.is_zero() {
                return Err(false);
            }
            g = self
                .shared
                .changed
                .wait_timeout(g, left.min(Duration::from_millis(20)))
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }

    /// Stops the I/O thread (the set-point stream stops: the autopilot's offboard-loss
    /// failsafe takes over unless the vehicle was landed or put in Hold first).
    pub fn close(mut self) {
        self.stop();
    }

    fn stop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for MavlinkLink {
    fn drop(&mut self) {
        self.stop();
    }
}
