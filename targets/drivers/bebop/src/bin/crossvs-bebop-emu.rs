//! `crossvs-bebop-emu`: an emulated Parrot Bebop 2 speaking ARSDK3 over TCP/UDP.
//!
//! Pause it with SIGSTOP / SIGCONT to emulate a frozen drone; SIGUSR1 switches its radio
//! off and on (a Wi-Fi drop-out: the drone flies on, hears and sends nothing, and its PCMD
//! watchdog hovers it); kill it to emulate a drone reboot. On start it prints one line `crossvs-bebop-emu ready tcp=<port> udp=<port>`
//! on stdout (ports may be 0 on the command line: the OS picks free ones).

use std::io::{BufWriter, Read, Write};
use std::net::{IpAddr, SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use clap::Parser;
use crossvs_bebop::emu::Drone;
use crossvs_bebop::emu_args::VehicleArgs;
use crossvs_bebop::handshake::{
    object_end, ConnectRequest, ConnectResponse, MAX_HANDSHAKE_LEN, STATUS_BUSY, STATUS_OK,
};
use crossvs_bebop::message::Message;
use crossvs_bebop::session::{Role, Session, SessionEvent};
use crossvs_clock::monotonic_ns;
use tracing::{debug, info, warn};

/// Errors of `main`, boxed (the binary needs no error enum of its own).
type Result<T> = std::result::Result<T, Box<dyn std::error::Error + Send + Sync>>;

/// Emulated Parrot Bebop 2 (ARSDK3 over Wi-Fi) with a simple flight model.
#[derive(Parser, Debug)]
#[command(version, about)]
struct Args {
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1")]
    bind: IpAddr,
    /// TCP handshake port (0: any free port).
    #[arg(long, default_value_t = 44444)]
    tcp_port: u16,
    /// UDP port for controller-to-drone frames, announced as `c2d_port` (0: any free port).
    #[arg(long, default_value_t = 54321)]
    c2d_port: u16,
    /// Navdata rate, Hz (a Bebop sends ~5 Hz).
    #[arg(long, default_value_t = 5.0)]
    navdata_hz: f64,
    /// Physics rate, Hz.
    #[arg(long, default_value_t = 100.0)]
    physics_hz: f64,
    /// A controller silent for this long may be replaced by another one, ms.
    #[arg(long, default_value_t = 2000)]
    busy_timeout_ms: u64,
    /// Write the true pose to this CSV file (50 Hz; `-` for stdout).
    #[arg(long)]
    pose_log: Option<PathBuf>,
    /// Write the true state as JSON lines to this file: one `"step"` record per physics
    /// step and one `"navdata"` record per navdata burst sent (the state it carried),
    /// stamped with CLOCK_MONOTONIC (fields: `truth_record`).
    #[arg(long)]
    truth_log: Option<PathBuf>,
    /// The simulated vehicle.
    #[command(flatten)]
    vehicle: VehicleArgs,
}

/// The radio is off (SIGUSR1 toggles it): no datagram in or out, no handshake answered.
static RADIO_OFF: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

extern "C" fn toggle_radio(_signal: libc::c_int) {
    // Async-signal-safe: one atomic read-modify-write.
    RADIO_OFF.fetch_xor(true, std::sync::atomic::Ordering::Relaxed);
}

fn radio_off() -> bool {
    RADIO_OFF.load(std::sync::atomic::Ordering::Relaxed)
}

struct Controller {
    ip: IpAddr,
    d2c: SocketAddr,
    last_rx: Instant,
}

struct Core {
    drone: Drone,
    session: Session,
    controller: Option<Controller>,
}

fn lock(core: &Mutex<Core>) -> MutexGuard<'_, Core> {
    core.lock().unwrap_or_else(|p| p.into_inner())
}

fn handshake(mut stream: TcpStream, core: &Mutex<Core>, c2d_port: u16, busy_timeout: Duration) {
    if radio_off() {
        return;
    }
    let peer = match stream.peer_addr() {
        Ok(p) => p,
        Err(_) => return,
    };
    let _ = stream.set_read_timeout(Some(Duration::from_secs(3)));
    let mut buf = Vec::with_capacity(512);
    let mut chunk = [0u8; 512];
    loop {
        match stream.read(&mut chunk) {
            Ok(0) => break,
            Ok(n) => {
                buf.extend_from_slice(&chunk[..n]);
                if object_end(&buf).is_some() || buf.len() > MAX_HANDSHAKE_LEN {
                    break;
                }
            }
            Err(_) => break,
        }
    }
    let end = object_end(&buf).unwrap_or(buf.len());
    let request = match ConnectRequest::parse(&buf[..end]) {
        Ok(r) => r,
        Err(e) => {
            warn!(%peer, "bad handshake: {e}");
            return;
        }
    };
    let d2c = SocketAddr::new(peer.ip(), request.d2c_port);
    let status = {
        let mut c = lock(core);
        let busy = c
            .controller
            .as_ref()
            .is_some_and(|k| k.d2c != d2c && k.last_rx.elapsed() < busy_timeout);
        if busy {
            STATUS_BUSY
        } else {
            // Same controller again: keep our outgoing buffers, forget its sequence
            // numbers (a restarted controller starts at 0). A new one: start afresh.
            if c.controller.as_ref().is_some_and(|k| k.d2c == d2c) {
                c.session.reset_incoming();
            } else {
                c.session.reset();
            }
            c.controller = Some(Controller {
                ip: peer.ip(),
                d2c,
                last_rx: Instant::now(),
            });
            STATUS_OK
        }
    };
    info!(%peer, name = %request.controller_name, d2c_port = request.d2c_port, status, "handshake");
    let _ = stream.write_all(&ConnectResponse::new(status, c2d_port).to_bytes());
    let _ = stream.flush();
}

/// A controller silent for this long is considered gone.
const CONTROLLER_LOST: Duration = Duration::from_secs(5);

const CSV_HEADER: &str = "t_s,seq,x_m,y_m,z_m,qw,qx,qy,qz,vx_m_s,vy_m_s,vz_m_s,roll_rad,pitch_rad,yaw_rad,\
flying_state,battery_pct,max_tilt_deg,max_altitude_m,max_vertical_speed_m_s,max_rotation_speed_deg_s,\
pcmd_flag,pcmd_roll,pcmd_pitch,pcmd_yaw,pcmd_gaz,controller";

/// One truth-log line, JSON with shortest round-trip floats: `{"kind", "mono_ns", "t_s",
/// "position_m", "velocity_m_s", "roll_rad", "pitch_rad", "yaw_rad", "yaw_rate_rad_s",
/// "flying_state", "pcmd"}`. `kind` is `"step"` (after a physics step) or `"navdata"` (a
/// navdata burst carrying this state was sent); `mono_ns` is CLOCK_MONOTONIC, `t_s` the
/// model's time; position and velocity in the world frame (NWU), roll/pitch/yaw FLU (yaw
/// counter-clockwise from north), `pcmd` the one in force as `[flag, roll, pitch, yaw, gaz]`.
fn truth_record(kind: &str, mono_ns: u64, t_s: f64, d: &Drone) -> String {
    let p = d.pose();
    let pc = d.active_pcmd();
    format!(
        "{{\"kind\":\"{kind}\",\"mono_ns\":{mono_ns},\"t_s\":{t_s},\"position_m\":[{},{},{}],\
\"velocity_m_s\":[{},{},{}],\"roll_rad\":{},\"pitch_rad\":{},\"yaw_rad\":{},\"yaw_rate_rad_s\":{},\
\"flying_state\":\"{}\",\"pcmd\":[{},{},{},{},{}]}}",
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
        state_name(d.flying_state()),
        pc.flag,
        pc.roll,
        pc.pitch,
        pc.yaw,
        pc.gaz,
    )
}

fn main() -> Result<()> {
    let args = Args::parse();
    crossvs_log::init();
    if !(args.navdata_hz > 0.0 && args.navdata_hz <= 100.0) {
        return Err("--navdata-hz must be in (0, 100]".into());
    }
    if !(args.physics_hz >= 10.0 && args.physics_hz <= 2000.0) {
        return Err("--physics-hz must be in [10, 2000]".into());
    }
    let params = args.vehicle.model_params()?;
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
    let tcp = TcpListener::bind((args.bind, args.tcp_port))?;
    let udp = UdpSocket::bind((args.bind, args.c2d_port))?;
    let c2d_port = udp.local_addr()?.port();
    let tcp_port = tcp.local_addr()?.port();
    udp.set_read_timeout(Some(Duration::from_millis(2)))?;

    let v = &args.vehicle;
    let core = Arc::new(Mutex::new(Core {
        drone: Drone::new(params, v.start_m(), v.start_yaw_deg.to_radians(), v.battery),
        session: Session::new(Role::Drone),
        controller: None,
    }));
    let busy_timeout = Duration::from_millis(args.busy_timeout_ms);
    {
        let core = Arc::clone(&core);
        std::thread::Builder::new()
            .name("handshake".into())
            .spawn(move || {
                for stream in tcp.incoming().flatten() {
                    handshake(stream, &core, c2d_port, busy_timeout);
                }
            })?;
    }

    let mut log: Option<Box<dyn Write>> = match &args.pose_log {
        None => None,
        Some(p) if p.as_os_str() == "-" => Some(Box::new(std::io::stdout())),
        Some(p) => Some(Box::new(BufWriter::new(std::fs::File::create(p)?))),
    };
    let mut truth_log: Option<BufWriter<std::fs::File>> = match &args.truth_log {
        None => None,
        Some(p) => Some(BufWriter::new(std::fs::File::create(p)?)),
    };
    println!("crossvs-bebop-emu ready tcp={tcp_port} udp={c2d_port}");
    std::io::stdout().flush()?;
    if let Some(w) = log.as_mut() {
        writeln!(w, "{CSV_HEADER}")?;
        w.flush()?;
    }
    info!(tcp_port, c2d_port, "listening");

    let t0 = Instant::now();
    let physics_dt = Duration::from_secs_f64(1.0 / args.physics_hz);
    let navdata_dt = Duration::from_secs_f64(1.0 / args.navdata_hz);
    let mut next_physics = t0;
    let mut next_navdata = t0;
    let mut next_poll = t0;
    let mut next_log = t0;
    let mut next_battery = t0;
    let mut last_step = t0;
    let mut seq: u64 = 0;
    let mut rx = vec![0u8; 65_536];
    let mut out = Vec::with_capacity(2048);
    let mut events = Vec::new();
    loop {
        let received = match udp.recv_from(&mut rx) {
            Ok((n, from)) => Some((n, from)),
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
        let radio_off = radio_off();
        let received = received.filter(|_| !radio_off);
        let now = Instant::now();
        let now_ns = now.duration_since(t0).as_nanos() as u64;
        let mut c = lock(&core);
        let c = &mut *c;
        out.clear();
        if let Some((n, from)) = received {
            if c.controller.as_ref().is_some_and(|k| k.ip == from.ip()) {
                if let Some(k) = c.controller.as_mut() {
                    k.last_rx = now;
                }
                events.clear();
                c.session.receive(now_ns, &rx[..n], &mut out, &mut events);
                for ev in events.drain(..) {
                    match ev {
                        SessionEvent::Message { message, buffer_id } => {
                            if !matches!(message, Message::Pcmd(_)) {
                                info!(buffer_id, ?message, "command");
                            }
                            for reply in c.drone.handle(&message) {
                                if let Err(e) = c.session.send_message(now_ns, &reply, &mut out) {
                                    warn!("send {reply:?}: {e}");
                                }
                            }
                        }
                        SessionEvent::BadFrame(e) => debug!("bad frame: {e}"),
                        SessionEvent::BadMessage { buffer_id, error } => {
                            debug!(buffer_id, "bad message: {error}")
                        }
                        SessionEvent::Dropped { buffer_id, seq } => {
                            warn!(buffer_id, seq, "event not acknowledged, dropped")
                        }
                        _ => {}
                    }
                }
            }
        }
        if now >= next_physics {
            let dt = now.duration_since(last_step).as_secs_f64();
            last_step = now;
            c.drone.step(dt);
            write_truth(&mut truth_log, "step", &c.drone);
            next_physics += physics_dt;
            if next_physics < now {
                next_physics = now + physics_dt;
            }
            for ev in c.drone.take_events() {
                info!(?ev, "state");
                if c.controller.is_some() {
                    let _ = c.session.send_message(now_ns, &ev, &mut out);
                }
            }
            if let Some(t) = truth.as_ref() {
                let p = c.drone.pose();
                let sample = shm_schemas::GroundTruthPose {
                    time_ns: monotonic_ns(),
                    sequence: seq,
                    position_m: p.position_m,
                    orientation_wxyz: p.orientation_wxyz(),
                };
                if let Err(e) = t.publish(sample) {
                    warn!("ground truth publish: {e}");
                }
            }
            seq += 1;
        }
        // libARNetworkAL's rule: a peer silent for 5 s is gone; stop talking to it
        // (the PCMD watchdog already hovers the drone).
        if c.controller
            .as_ref()
            .is_some_and(|k| now.duration_since(k.last_rx) > CONTROLLER_LOST)
        {
            warn!("controller silent for 5 s: disconnected");
            c.controller = None;
        }
        if c.controller.is_some() {
            if now >= next_navdata {
                next_navdata = (next_navdata + navdata_dt).max(now);
                for m in c.drone.navdata() {
                    let _ = c.session.send_message(now_ns, &m, &mut out);
                }
                write_truth(&mut truth_log, "navdata", &c.drone);
            }
            if now >= next_battery {
                next_battery = now + Duration::from_secs(1);
                let b = Message::BatteryStateChanged(c.drone.battery_pct().round() as u8);
                let _ = c.session.send_message(now_ns, &b, &mut out);
            }
            if now >= next_poll {
                next_poll = now + Duration::from_millis(25);
                events.clear();
                c.session.poll(now_ns, &mut out, &mut events);
            }
        }
        if !out.is_empty() && !radio_off {
            if let Some(k) = c.controller.as_ref() {
                if let Err(e) = udp.send_to(&out, k.d2c) {
                    debug!("udp send: {e}");
                }
            }
        }
        if let Some(w) = log.as_mut() {
            if now >= next_log {
                next_log = (next_log + Duration::from_millis(20)).max(now);
                let d = &c.drone;
                let p = d.pose();
                let q = p.orientation_wxyz();
                let s = &d.settings;
                let pc = d.active_pcmd();
                let line = format!(
                    "{:.4},{seq},{:.5},{:.5},{:.5},{:.6},{:.6},{:.6},{:.6},{:.5},{:.5},{:.5},{:.6},{:.6},{:.6},{},{:.2},{},{},{},{},{},{},{},{},{},{}",
                    now.duration_since(t0).as_secs_f64(),
                    p.position_m[0], p.position_m[1], p.position_m[2],
                    q[0], q[1], q[2], q[3],
                    p.velocity_m_s[0], p.velocity_m_s[1], p.velocity_m_s[2],
                    p.roll, p.pitch, p.yaw,
                    state_name(d.flying_state()),
                    d.battery_pct(),
                    s.max_tilt_deg.current, s.max_altitude_m.current,
                    s.max_vertical_speed_m_s.current, s.max_rotation_speed_deg_s.current,
                    pc.flag, pc.roll, pc.pitch, pc.yaw, pc.gaz,
                    u8::from(c.controller.is_some()),
                );
                if writeln!(w, "{line}").and_then(|_| w.flush()).is_err() {
                    warn!("pose log write failed; logging stops");
                    log = None;
                }
            }
        }
    }
}

/// Appends one record to the truth log (flushed: a test reads it while the emulator runs);
/// on a write error it says so and stops logging.
fn write_truth(log: &mut Option<BufWriter<std::fs::File>>, kind: &str, d: &Drone) {
    if let Some(w) = log.as_mut() {
        let line = truth_record(kind, monotonic_ns(), d.time_s(), d);
        if writeln!(w, "{line}").and_then(|_| w.flush()).is_err() {
            warn!("truth log write failed; logging stops");
            *log = None;
        }
    }
}

fn state_name(s: crossvs_bebop::message::FlyingState) -> &'static str {
    use crossvs_bebop::message::FlyingState as F;
    match s {
        F::Landed => "landed",
        F::TakingOff => "takingoff",
        F::Hovering => "hovering",
        F::Flying => "flying",
        F::Landing => "landing",
        F::Emergency => "emergency",
        F::UserTakeOff => "usertakeoff",
        F::MotorRamping => "motor_ramping",
        F::EmergencyLanding => "emergency_landing",
    }
}
