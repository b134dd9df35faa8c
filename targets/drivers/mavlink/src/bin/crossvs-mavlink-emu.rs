//! `crossvs-mavlink-emu`: an emulated PX4 (or ArduPilot, `--autopilot ardupilot`)
//! multicopter speaking MAVLink 2 over UDP, on the Bebop emulator's flight model.
//!
//! It listens on `--bind`:`--port` and talks to every address it heard from in the last
//! 5 s and to each `--peer` (as PX4 sends to 14540 on an onboard link). SIGUSR1 switches
//! its radio off and on (nothing in or out: the offboard-loss failsafe follows); SIGSTOP /
//! SIGCONT freeze it. On start it prints one line `crossvs-mavlink-emu ready udp=<port>`
//! on stdout (`--port 0`: the OS picks one).

use std::io::{BufWriter, Write};
use std::net::{IpAddr, SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use clap::{Parser, ValueEnum};
use crossvs_bebop::emu_args::VehicleArgs;
use crossvs_clock::monotonic_ns;
use crossvs_mavlink::autopilot::Autopilot;
use crossvs_mavlink::codec::{load_key, Decoder, Encoder, SigningKey};
use crossvs_mavlink::emu::{EmuConfig, OdometryStreams, Source, Streams, Vehicle};
use tracing::{debug, info, warn};

/// Errors of `main`, boxed (the binary needs no error enum of its own).
type Result<T> = std::result::Result<T, Box<dyn std::error::Error + Send + Sync>>;

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum AutopilotArg {
    Px4,
    Ardupilot,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum OdometryArg {
    /// ODOMETRY and LOCAL_POSITION_NED + ATTITUDE.
    Both,
    /// ODOMETRY only.
    Odometry,
    /// LOCAL_POSITION_NED + ATTITUDE only.
    LocalPosition,
}

/// Emulated PX4 / ArduPilot multicopter (MAVLink 2 over UDP) on the Bebop emulator's
/// flight model.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1")]
    bind: IpAddr,
    /// UDP port (0: any free port).
    #[arg(long, default_value_t = 14580)]
    port: u16,
    /// Also send to this address (repeatable), e.g. 127.0.0.1:14540.
    #[arg(long)]
    peer: Vec<SocketAddr>,
    /// Which autopilot to behave as.
    #[arg(long, value_enum, default_value_t = AutopilotArg::Px4)]
    autopilot: AutopilotArg,
    /// Odometry messages streamed by default.
    #[arg(long, value_enum, default_value_t = OdometryArg::Both)]
    odometry: OdometryArg,
    /// Their rate, Hz.
    #[arg(long, default_value_t = 50.0)]
    odometry_hz: f64,
    /// Physics rate, Hz.
    #[arg(long, default_value_t = 100.0)]
    physics_hz: f64,
    /// PX4 COM_OF_LOSS_T: the offboard-loss failsafe after this long, s.
    #[arg(long, default_value_t = 1.0)]
    offboard_loss_s: f64,
    /// ArduPilot GUID_TIMEOUT: a velocity is flown this long, s.
    #[arg(long, default_value_t = 3.0)]
    guided_timeout_s: f64,
    /// PX4 MIS_TAKEOFF_ALT, m.
    #[arg(long, default_value_t = 2.5)]
    takeoff_altitude_m: f64,
    /// MAVLink 2 signing key (64 hex digits or 32 bytes): outgoing frames signed,
    /// unsigned or wrongly signed incoming frames refused and counted.
    #[arg(long)]
    signing_key: Option<PathBuf>,
    /// With a key, accept unsigned frames too.
    #[arg(long)]
    allow_unsigned: bool,
    /// Write the true state as JSON lines: one record per physics step, stamped with
    /// CLOCK_MONOTONIC (fields: see `truth_record`).
    #[arg(long)]
    truth_log: Option<PathBuf>,
    /// The simulated vehicle.
    #[command(flatten)]
    vehicle: VehicleArgs,
}

/// The radio is off (SIGUSR1 toggles it).
static RADIO_OFF: AtomicBool = AtomicBool::new(false);

extern "C" fn toggle_radio(_signal: libc::c_int) {
    // Async-signal-safe: one atomic read-modify-write.
    RADIO_OFF.fetch_xor(true, Ordering::Relaxed);
}

/// A peer silent for this long is no longer sent to (explicit `--peer`s always are).
const PEER_TIMEOUT: Duration = Duration::from_secs(5);

/// One truth-log line, JSON: `{"mono_ns", "t_s", "position_m", "velocity_m_s",
/// "roll_rad", "pitch_rad", "yaw_rad", "yaw_rate_rad_s", "flying_state", "mode", "armed",
/// "setpoint", "radio", "counts": {...}}`; position and velocity in the world frame (NWU),
/// angles FLU (yaw counter-clockwise from north), `setpoint` the FLU heading-frame
/// set-point flown (or null), counts the vehicle's and the decoder's.
fn truth_record(mono_ns: u64, v: &Vehicle, decoder: &Decoder, radio_off: bool) -> String {
    let p = v.pose();
    let c = v.counts();
    let d = decoder.stats();
    let sp = match v.flown_setpoint() {
        Some(s) => format!("[{},{},{},{}]", s[0], s[1], s[2], s[3]),
        None => "null".into(),
    };
    format!(
        "{{\"mono_ns\":{mono_ns},\"t_s\":{},\"position_m\":[{},{},{}],\"velocity_m_s\":[{},{},{}],\
\"roll_rad\":{},\"pitch_rad\":{},\"yaw_rad\":{},\"yaw_rate_rad_s\":{},\"flying_state\":\"{:?}\",\
\"mode\":\"{}\",\"armed\":{},\"setpoint\":{sp},\"radio\":{},\"counts\":{{\"setpoints\":{},\
\"setpoints_ignored\":{},\"commands\":{},\"refused\":{},\"failsafes\":{},\"params_set\":{},\
\"params_refused\":{},\"datagrams\":{},\
\"frames\":{},\"garbage_datagrams\":{},\"unsigned_refused\":{},\"bad_signature\":{}}}}}",
        v.time_s(),
        p.position_m[0],
        p.position_m[1],
        p.position_m[2],
        p.velocity_m_s[0],
        p.velocity_m_s[1],
        p.velocity_m_s[2],
        p.roll,
        p.pitch,
        p.yaw,
        p.yaw_rate,
        v.flying_state(),
        v.mode_name(),
        v.armed(),
        !radio_off,
        c.setpoints,
        c.setpoints_ignored,
        c.commands,
        c.refused,
        c.failsafes,
        c.params_set,
        c.params_refused,
        d.datagrams,
        d.frames,
        d.garbage_datagrams,
        d.unsigned_refused,
        d.bad_signature,
    )
}

fn main() -> Result<()> {
    let args = Args::parse();
    crossvs_log::init();
    if !(args.physics_hz >= 10.0 && args.physics_hz <= 2000.0) {
        return Err("--physics-hz must be in [10, 2000]".into());
    }
    if !(args.odometry_hz >= 1.0 && args.odometry_hz <= args.physics_hz) {
        return Err("--odometry-hz must be in [1, --physics-hz]".into());
    }
    let params = args.vehicle.model_params()?;
    let signing = match &args.signing_key {
        Some(path) => Some(SigningKey {
            key: load_key(path)?,
            link_id: 0,
            allow_unsigned: args.allow_unsigned,
        }),
        None => None,
    };
    let truth = args.vehicle.truth_publisher()?;
    // SAFETY: the handler is an extern "C" fn that only touches an atomic.
    if unsafe {
        libc::signal(
            libc::SIGUSR1,
            toggle_radio as *const () as libc::sighandler_t,
        )
    } == libc::SIG_ERR
    {
        return Err(std::io::Error::last_os_error().into());
    }

    let config = EmuConfig {
        autopilot: match args.autopilot {
            AutopilotArg::Px4 => Autopilot::Px4,
            AutopilotArg::Ardupilot => Autopilot::ArduPilot,
        },
        offboard_loss_s: args.offboard_loss_s,
        guided_timeout_s: args.guided_timeout_s,
        takeoff_altitude_m: args.takeoff_altitude_m,
        ..EmuConfig::default()
    };
    let v = &args.vehicle;
    let mut vehicle = Vehicle::new(
        config,
        params,
        v.start_m(),
        v.start_yaw_deg.to_radians(),
        v.battery,
    );
    vehicle.set_streams(Streams::new(
        match args.odometry {
            OdometryArg::Both => OdometryStreams::Both,
            OdometryArg::Odometry => OdometryStreams::Odometry,
            OdometryArg::LocalPosition => OdometryStreams::LocalPosition,
        },
        args.odometry_hz,
    ));
    let mut encoder = Encoder::new(config.system_id, config.component_id, signing);
    let mut decoder = Decoder::new(signing);

    let udp = UdpSocket::bind((args.bind, args.port))?;
    let port = udp.local_addr()?.port();
    udp.set_read_timeout(Some(Duration::from_millis(2)))?;
    let mut truth_log = match &args.truth_log {
        None => None,
        Some(p) => Some(BufWriter::new(std::fs::File::create(p)?)),
    };
    println!("crossvs-mavlink-emu ready udp={port}");
    std::io::stdout().flush()?;
    info!(
        port,
        autopilot = config.autopilot.name(),
        signed = encoder.signs(),
        "listening"
    );

    let mut peers: Vec<(SocketAddr, Instant)> = Vec::new();
    let t0 = Instant::now();
    let physics_dt = Duration::from_secs_f64(1.0 / args.physics_hz);
    let mut next_physics = t0;
    let mut last_step = t0;
    let mut seq: u64 = 0;
    let mut rx = vec![0u8; 65_536];
    let mut frames = Vec::new();
    let mut out = Vec::new();
    let mut bytes = Vec::with_capacity(4096);
    let mut last_mode = vehicle.custom_mode();
    let mut last_armed = false;
    loop {
        let received = match udp.recv_from(&mut rx) {
            Ok(r) => Some(r),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                None
            }
            Err(e) => {
                debug!("udp receive: {e}");
                None
            }
        };
        let radio_off = RADIO_OFF.load(Ordering::Relaxed);
        let now = Instant::now();
        out.clear();
        if let Some((n, from)) = received.filter(|_| !radio_off) {
            frames.clear();
            decoder.datagram(&rx[..n], &mut frames);
            // Only a sender of valid (and, with a key, signed) frames becomes a peer.
            if !frames.is_empty() {
                match peers.iter_mut().find(|(a, _)| *a == from) {
                    Some(p) => p.1 = now,
                    None => {
                        info!(%from, "new peer");
                        peers.push((from, now));
                    }
                }
            }
            for f in &frames {
                if u32::from(config.system_id) == f.header.system_id
                    && f.header.component_id == config.component_id
                {
                    continue;
                }
                let from = Source {
                    system_id: u8::try_from(f.header.system_id).unwrap_or(0),
                    component_id: f.header.component_id,
                };
                vehicle.handle(from, &f.message, &mut out);
            }
        }
        if now >= next_physics {
            let dt = now.duration_since(last_step).as_secs_f64();
            last_step = now;
            vehicle.step(dt);
            vehicle.telemetry(&mut out);
            next_physics += physics_dt;
            if next_physics < now {
                next_physics = now + physics_dt;
            }
            if let Some(w) = truth_log.as_mut() {
                let line = truth_record(monotonic_ns(), &vehicle, &decoder, radio_off);
                if writeln!(w, "{line}").and_then(|_| w.flush()).is_err() {
                    warn!("truth log write failed; logging stops");
                    truth_log = None;
                }
            }
            if let Some(t) = truth.as_ref() {
                let p = vehicle.pose();
                let sample = shm_schemas::GroundTruthPose {
                    time_ns: monotonic_ns(),
                    sequence: seq,
                    position_m: p.position_m,
                    orientation_wxyz: p.orientation_wxyz(),
                };
                if let Err(e) = t.publish(sample) {
                    warn!("ground truth publish: {e}");
                }
                seq += 1;
            }
        }
        out.extend(vehicle.take_texts());
        if vehicle.custom_mode() != last_mode || vehicle.armed() != last_armed {
            last_mode = vehicle.custom_mode();
            last_armed = vehicle.armed();
            info!(mode = %vehicle.mode_name(), armed = last_armed, "state");
        }
        peers.retain(|(_, heard)| now.duration_since(*heard) < PEER_TIMEOUT);
        if radio_off || out.is_empty() {
            continue;
        }
        bytes.clear();
        for m in &out {
            encoder.encode(m, &mut bytes);
        }
        // A step's messages in one datagram (frames delimit themselves; PX4, MAVSDK and
        // pymavlink read several per datagram).
        let learned = peers
            .iter()
            .map(|(a, _)| *a)
            .filter(|a| !args.peer.contains(a));
        for to in learned.chain(args.peer.iter().copied()) {
            if let Err(e) = udp.send_to(&bytes, to) {
                debug!(%to, "udp send: {e}");
            }
        }
    }
}
