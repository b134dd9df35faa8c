//! `ipc`: KeypointFrame one-way latency between two processes over iceoryx2, UDP loopback
//! and a Unix domain datagram socket, measured side by side in one run.
//!
//! The benchmark process spawns itself as a peer (the hidden `ipc-peer` subcommand) once
//! per transport and round, with the transports interleaved round by round so that load
//! from other processes falls on all of them alike. Both sides busy-poll (non-blocking
//! receive in a loop), the fairest setting for all three: a blocking socket receive would
//! add the scheduler's wake-up to the sockets only.
//!
//! The `udp-blocking` and `uds-blocking` rows use a blocking receive on both sides (the
//! usual way a socket consumer is written), which adds the scheduler's wake-up.
//!
//! Each ping carries its send time; the peer stamps its receive time into the echo
//! (`capture_time_ns`) and its send time (`publish_time_ns`). CLOCK_MONOTONIC is one clock
//! for all processes, so both directions give a true one-way latency, not RTT / 2.
//!
//! With two CPUs or more the two ends are pinned to different CPUs (the parent's thread to
//! CPU 0, the peer to CPU 1; `pin: false` leaves them to the scheduler): a busy-polling
//! pair that migrates, or shares a CPU for a moment, measures the scheduler, not the
//! transport.
//!
//! Handshake: the peer sets up its endpoint, prints `READY <endpoint>` on stdout, then
//! echoes every frame until one with camera id [`STOP_CAMERA_ID`] arrives (or nothing
//! arrives for its idle timeout). The parent repeats its first ping until the first echo
//! comes back (an iceoryx2 subscriber may not be connected yet), then warms up, measures,
//! and sends the stop frame.

use std::io::{self, BufRead, BufReader, Write};
use std::net::{SocketAddr, UdpSocket};
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use crossvs_clock::monotonic_ns;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use serde::Serialize;
use shm_schemas::KeypointFrame;

use crate::report::{format_ratio, Goal, Section, Table};
use crate::stats::{format_ns, LatencyHistogram, Summary};
use crate::wire::{self, FRAME_BYTES};

mod links;

pub use links::{spin_recv, AnyLink, IceoryxLink, Link, UdpLink, UdsLink};

/// Camera id of the frame that tells a peer to exit.
pub const STOP_CAMERA_ID: u32 = u32::MAX;

/// A transport between two processes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    /// iceoryx2 publish-subscribe over shared memory (zero-copy).
    Iceoryx2,
    /// UDP datagrams over 127.0.0.1.
    Udp,
    /// Unix domain datagram socket.
    Uds,
    /// UDP over 127.0.0.1 with a blocking receive (the usual way to write a socket
    /// consumer): adds the scheduler's wake-up to every message.
    UdpBlocking,
    /// Unix domain datagram socket with a blocking receive.
    UdsBlocking,
}

impl Transport {
    /// All transports, in table order.
    pub const ALL: [Transport; 5] = [
        Transport::Iceoryx2,
        Transport::Udp,
        Transport::Uds,
        Transport::UdpBlocking,
        Transport::UdsBlocking,
    ];

    /// Name as in tables and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::Udp => "udp",
            Transport::Uds => "uds",
            Transport::UdpBlocking => "udp-blocking",
            Transport::UdsBlocking => "uds-blocking",
        }
    }

    /// True when the receiver blocks in the kernel instead of polling.
    pub fn blocking(self) -> bool {
        matches!(self, Transport::UdpBlocking | Transport::UdsBlocking)
    }
}

/// How long a blocking receive waits before it reports "nothing yet".
const BLOCKING_POLL: Duration = Duration::from_millis(20);

fn nothing_yet(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
    )
}

/// Why an IPC measurement failed.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    /// A socket call failed.
    #[error("{what}: {source}")]
    Io {
        /// The operation.
        what: &'static str,
        /// The OS error.
        #[source]
        source: io::Error,
    },
    /// An iceoryx2 call failed.
    #[error("iceoryx2 {what}: {message}")]
    Iceoryx2 {
        /// The operation.
        what: &'static str,
        /// iceoryx2's error, formatted.
        message: String,
    },
    /// A datagram was not a frame.
    #[error(transparent)]
    Wire(#[from] wire::WireError),
    /// Nothing arrived in time.
    #[error("no frame within {0:?} ({1})")]
    Timeout(Duration, &'static str),
    /// The peer process misbehaved.
    #[error("peer: {0}")]
    Peer(String),
}

fn io_err(what: &'static str) -> impl FnOnce(io::Error) -> IpcError {
    move |source| IpcError::Io { what, source }
}

fn iox_err<E: std::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> IpcError {
    move |e| IpcError::Iceoryx2 {
        what,
        message: format!("{e:?}"),
    }
}

/// The peer side (`ipc-peer`): opens its endpoint towards the parent's `endpoint`, writes
/// `READY <own endpoint>` to `ready`, and echoes frames until the stop frame. Returns the
/// number of frames echoed.
pub fn run_peer(
    transport: Transport,
    endpoint: &str,
    idle_timeout: Duration,
    ready: &mut dyn Write,
) -> Result<u64, IpcError> {
    let mut link = match transport {
        Transport::Udp | Transport::UdpBlocking => {
            let link = UdpLink::bind(transport.blocking())?;
            link.connect(endpoint)?;
            writeln!(ready, "READY {}", link.endpoint()?).map_err(io_err("writing READY"))?;
            AnyLink::Udp(link)
        }
        Transport::Uds | Transport::UdsBlocking => {
            let parent = PathBuf::from(endpoint);
            let own = parent.with_extension("peer.sock");
            let link = UdsLink::bind(own.clone(), transport.blocking())?;
            link.connect(&parent)?;
            writeln!(ready, "READY {}", own.display()).map_err(io_err("writing READY"))?;
            AnyLink::Uds(link)
        }
        Transport::Iceoryx2 => {
            let link = IceoryxLink::open(endpoint, "pong", "ping")?;
            writeln!(ready, "READY {endpoint}").map_err(io_err("writing READY"))?;
            AnyLink::Iceoryx2(Box::new(link))
        }
    };
    ready.flush().map_err(io_err("flushing READY"))?;
    let mut echoed = 0u64;
    loop {
        let frame = spin_recv(&mut link, idle_timeout, "peer waiting for a ping")?;
        let received = monotonic_ns();
        if frame.camera_id == STOP_CAMERA_ID {
            return Ok(echoed);
        }
        let mut echo = frame;
        echo.capture_time_ns = received;
        echo.publish_time_ns = monotonic_ns();
        link.send(&echo)?;
        echoed += 1;
    }
}

/// A running peer process and the parent's end of the link to it.
pub struct Peer {
    child: Child,
    link: AnyLink,
    // The UDS folder, removed once the peer is gone.
    scratch: Option<PathBuf>,
}

impl Peer {
    /// Spawns `exe ipc-peer` for `transport` and waits for its `READY` line. `unique`
    /// makes this peer's iceoryx2 service names and socket paths unique on the machine.
    pub fn spawn(exe: &Path, transport: Transport, unique: &str) -> Result<Self, IpcError> {
        Self::spawn_on(exe, transport, unique, None)
    }

    /// [`Peer::spawn`], the peer pinned to `cpu` (when given and permitted).
    pub fn spawn_on(
        exe: &Path,
        transport: Transport,
        unique: &str,
        cpu: Option<usize>,
    ) -> Result<Self, IpcError> {
        let mut scratch = None;
        let (link, endpoint) = match transport {
            Transport::Udp | Transport::UdpBlocking => {
                let link = UdpLink::bind(transport.blocking())?;
                let endpoint = link.endpoint()?;
                (AnyLink::Udp(link), endpoint)
            }
            Transport::Uds | Transport::UdsBlocking => {
                let dir = std::env::temp_dir().join(format!("crossvs-timing-{unique}"));
                std::fs::create_dir_all(&dir).map_err(io_err("creating a socket folder"))?;
                let path = dir.join("parent.sock");
                scratch = Some(dir);
                let link = UdsLink::bind(path.clone(), transport.blocking())?;
                (AnyLink::Uds(link), path.display().to_string())
            }
            Transport::Iceoryx2 => {
                let prefix = format!("crossvs-timing/{unique}");
                let link = IceoryxLink::open(&prefix, "ping", "pong")?;
                (AnyLink::Iceoryx2(Box::new(link)), prefix)
            }
        };
        let mut command = Command::new(exe);
        if let Some(cpu) = cpu {
            // SAFETY: sched_setaffinity is async-signal-safe and touches only the mask
            // built on this stack; a refusal leaves the peer unpinned.
            unsafe {
                std::os::unix::process::CommandExt::pre_exec(&mut command, move || {
                    let _ = pin_current_thread(cpu);
                    Ok(())
                });
            }
        }
        let child = command
            .args(["ipc-peer", "--transport", transport.name(), "--endpoint"])
            .arg(&endpoint)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(io_err("spawning the peer"))?;
        let mut peer = Self {
            child,
            link,
            scratch,
        };
        let stdout = peer
            .child
            .stdout
            .take()
            .ok_or_else(|| IpcError::Peer("no stdout".to_string()))?;
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let mut line = String::new();
            let _ = BufReader::new(stdout).read_line(&mut line);
            let _ = tx.send(line);
        });
        // On an error return, `peer` is dropped: that kills the child.
        let line = rx
            .recv_timeout(Duration::from_secs(10))
            .map_err(|_| IpcError::Peer("no READY line within 10 s".to_string()))?;
        let peer_endpoint = line
            .trim()
            .strip_prefix("READY ")
            .ok_or_else(|| IpcError::Peer(format!("expected `READY <endpoint>`, got {line:?}")))?;
        match &peer.link {
            AnyLink::Udp(l) => l.connect(peer_endpoint)?,
            AnyLink::Uds(l) => l.connect(Path::new(peer_endpoint))?,
            // Services are matched by name: nothing to connect.
            AnyLink::Iceoryx2(_) => {}
        }
        Ok(peer)
    }

    /// The parent's end of the link.
    pub fn link(&mut self) -> &mut AnyLink {
        &mut self.link
    }

    /// Sends the stop frame and waits for the peer to exit successfully (killing it after
    /// 5 s).
    pub fn stop(mut self) -> Result<(), IpcError> {
        let stop = KeypointFrame {
            camera_id: STOP_CAMERA_ID,
            ..KeypointFrame::default()
        };
        self.link.send(&stop)?;
        let deadline = monotonic_ns() + 5 * crossvs_clock::NS_PER_S;
        loop {
            match self
                .child
                .try_wait()
                .map_err(io_err("waiting for the peer"))?
            {
                Some(status) if status.success() => return Ok(()),
                Some(status) => return Err(IpcError::Peer(format!("exited with {status}"))),
                // Drop kills it.
                None if monotonic_ns() > deadline => {
                    return Err(IpcError::Peer("did not exit after the stop frame".into()))
                }
                None => std::thread::sleep(Duration::from_millis(1)),
            }
        }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        if let Some(dir) = self.scratch.take() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

/// Latency distributions of one transport.
#[derive(Clone, Debug, Default)]
pub struct PingPongHistograms {
    /// Parent to peer, ns.
    pub forward: LatencyHistogram,
    /// Peer to parent, ns.
    pub back: LatencyHistogram,
    /// Both directions together: the one-way latency.
    pub one_way: LatencyHistogram,
    /// Parent send to parent receive, ns.
    pub round_trip: LatencyHistogram,
    /// Echoes of an earlier ping that were discarded (the handshake's repeats).
    pub stale_echoes: u64,
}

/// How long a measured ping may wait for its echo.
pub const ECHO_TIMEOUT: Duration = Duration::from_secs(2);

/// Repeats ping number `sequence` until its echo comes back (the peer's subscriber may
/// connect late), within 10 s.
pub fn handshake<L: Link>(link: &mut L, sequence: u64) -> Result<(), IpcError> {
    let mut ping = wire::sample_frame();
    ping.sequence = sequence;
    let give_up = monotonic_ns() + 10 * crossvs_clock::NS_PER_S;
    while monotonic_ns() < give_up {
        ping.publish_time_ns = monotonic_ns();
        link.send(&ping)?;
        match spin_recv(link, Duration::from_millis(20), "handshake") {
            Ok(echo) if echo.sequence == sequence => return Ok(()),
            Ok(_) | Err(IpcError::Timeout(..)) => continue,
            Err(e) => return Err(e),
        }
    }
    Err(IpcError::Timeout(Duration::from_secs(10), "handshake"))
}

/// Sends `warmup + samples` pings one at a time, each after the previous echo, numbered
/// from `first_sequence`, and records the last `samples`. Returns the next sequence number.
pub fn ping_pong<L: Link>(
    link: &mut L,
    warmup: u32,
    samples: u32,
    first_sequence: u64,
    out: &mut PingPongHistograms,
) -> Result<u64, IpcError> {
    let mut ping = wire::sample_frame();
    let mut sequence = first_sequence;
    for i in 0..(u64::from(warmup) + u64::from(samples)) {
        ping.sequence = sequence;
        let sent = monotonic_ns();
        ping.publish_time_ns = sent;
        ping.capture_time_ns = sent;
        link.send(&ping)?;
        let echo = loop {
            let echo = spin_recv(link, ECHO_TIMEOUT, "waiting for an echo")?;
            if echo.sequence == sequence {
                break echo;
            }
            out.stale_echoes += 1;
        };
        let received = monotonic_ns();
        if i >= u64::from(warmup) {
            let forward = echo.capture_time_ns.saturating_sub(sent);
            let back = received.saturating_sub(echo.publish_time_ns);
            out.forward.record(forward);
            out.back.record(back);
            out.one_way.record(forward);
            out.one_way.record(back);
            out.round_trip.record(received - sent);
        }
        sequence += 1;
    }
    Ok(sequence)
}

/// Settings of the `ipc` benchmark.
#[derive(Clone, Debug, Serialize)]
pub struct IpcConfig {
    /// Measured round trips per transport (each gives two one-way samples).
    pub samples: u32,
    /// Unmeasured round trips before each measured chunk.
    pub warmup: u32,
    /// Chunks per transport; transports alternate chunk by chunk.
    pub rounds: u32,
    /// Transports to compare.
    pub transports: Vec<Transport>,
    /// Pin the parent to CPU 0 and the peer to CPU 1 (with at least two CPUs).
    pub pin: bool,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            samples: 20_000,
            warmup: 1_000,
            rounds: 4,
            transports: Transport::ALL.to_vec(),
            pin: true,
        }
    }
}

/// Pins the calling thread to `cpu`; false when refused.
fn pin_current_thread(cpu: usize) -> bool {
    crossvs_servo::rate::pin_thread_to_cpu(cpu).is_ok()
}

/// The calling thread's CPU mask, to restore after pinning.
fn current_affinity() -> Option<libc::cpu_set_t> {
    // SAFETY: `set` is a valid, writable cpu_set_t of the size passed.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        (libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) == 0)
            .then_some(set)
    }
}

fn restore_affinity(set: &libc::cpu_set_t) {
    // SAFETY: `set` is a valid cpu_set_t; pid 0 is the calling thread.
    unsafe {
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), set);
    }
}

/// Measured distributions per transport.
pub struct IpcResults {
    /// In the order of [`IpcConfig::transports`].
    pub transports: Vec<(Transport, PingPongHistograms)>,
}

/// Runs the benchmark: for each round, each transport (starting order rotated per round)
/// gets a fresh peer, a handshake, a warm-up and its share of the samples.
pub fn measure(exe: &Path, config: &IpcConfig) -> Result<IpcResults, IpcError> {
    let rounds = config.rounds.max(1);
    let mut results: Vec<(Transport, PingPongHistograms)> = config
        .transports
        .iter()
        .map(|t| (*t, PingPongHistograms::default()))
        .collect();
    let run_id = format!("{}-{}", std::process::id(), monotonic_ns());
    let n = results.len();
    let cpus = std::thread::available_parallelism().map_or(1, |c| c.get());
    let saved = current_affinity();
    let peer_cpu = (config.pin && cpus >= 2 && pin_current_thread(0)).then_some(1);
    let outcome = interleave(exe, config, &run_id, rounds, n, peer_cpu, &mut results);
    if let Some(set) = saved.as_ref().filter(|_| peer_cpu.is_some()) {
        restore_affinity(set);
    }
    outcome?;
    Ok(IpcResults {
        transports: results,
    })
}

/// The rounds of [`measure`].
fn interleave(
    exe: &Path,
    config: &IpcConfig,
    run_id: &str,
    rounds: u32,
    n: usize,
    peer_cpu: Option<usize>,
    results: &mut [(Transport, PingPongHistograms)],
) -> Result<(), IpcError> {
    for round in 0..rounds {
        let share = config.samples / rounds + u32::from(round < config.samples % rounds);
        for k in 0..n {
            let index = (k + round as usize) % n;
            let transport = results[index].0;
            let unique = format!("{run_id}-{round}-{}", transport.name());
            let mut peer = Peer::spawn_on(exe, transport, &unique, peer_cpu)?;
            handshake(peer.link(), 0)?;
            ping_pong(peer.link(), config.warmup, share, 1, &mut results[index].1)?;
            peer.stop()?;
        }
    }
    Ok(())
}

#[derive(Serialize)]
struct TransportJson {
    transport: Transport,
    one_way: Summary,
    forward: Summary,
    back: Summary,
    round_trip: Summary,
    stale_echoes: u64,
}

fn ratio(a: u64, b: u64) -> f64 {
    if b == 0 {
        f64::NAN
    } else {
        a as f64 / b as f64
    }
}

/// Turns results into the `ipc` section: table, goals, JSON results.
pub fn section(config: &IpcConfig, results: &IpcResults) -> Section {
    let mut s = Section::new(
        "ipc",
        serde_json::to_value(config).unwrap_or(serde_json::Value::Null),
    );
    let mut table = Table::new(
        format!(
            "KeypointFrame ({FRAME_BYTES} B) one-way latency between two processes (busy-polling \
             unless `-blocking`), {} round trips per transport in {} interleaved rounds",
            config.samples, config.rounds
        ),
        &[
            "transport",
            "samples",
            "p50",
            "p90",
            "p99",
            "p99.9",
            "max",
            "RTT p50",
        ],
    );
    let mut json = Vec::new();
    for (t, h) in &results.transports {
        let one = h.one_way.summary();
        table.push(vec![
            t.name().to_string(),
            one.count.to_string(),
            format_ns(one.p50_ns),
            format_ns(one.p90_ns),
            format_ns(one.p99_ns),
            format_ns(one.p999_ns),
            format_ns(one.max_ns),
            format_ns(h.round_trip.summary().p50_ns),
        ]);
        json.push(TransportJson {
            transport: *t,
            one_way: one,
            forward: h.forward.summary(),
            back: h.back.summary(),
            round_trip: h.round_trip.summary(),
            stale_echoes: h.stale_echoes,
        });
    }
    s.tables.push(table);
    let get = |t: Transport| {
        results
            .transports
            .iter()
            .find(|(x, _)| *x == t)
            .map(|(_, h)| h.one_way.summary())
    };
    let iox = get(Transport::Iceoryx2);
    let mut ratios = serde_json::Map::new();
    let mut ratio_table = Table::new(
        "one-way latency relative to iceoryx2 (same run)",
        &["transport", "p50 ratio", "p99 ratio"],
    );
    for other in Transport::ALL.into_iter().skip(1) {
        if let (Some(i), Some(o)) = (iox, get(other)) {
            let r50 = ratio(o.p50_ns, i.p50_ns);
            let r99 = ratio(o.p99_ns, i.p99_ns);
            ratios.insert(format!("{}_over_iceoryx2_p50", other.name()), r50.into());
            ratios.insert(format!("{}_over_iceoryx2_p99", other.name()), r99.into());
            ratio_table.push(vec![
                format!("{} / iceoryx2", other.name()),
                format_ratio(r50),
                format_ratio(r99),
            ]);
        }
    }
    if !ratio_table.rows.is_empty() {
        s.tables.push(ratio_table);
    }
    match iox {
        Some(i) => s.goals.push(Goal::new(
            "iceoryx2 one-way p50",
            "<= 2 us",
            format_ns(i.p50_ns),
            Some(i.p50_ns <= 2_000),
        )),
        None => s.goals.push(Goal::new(
            "iceoryx2 one-way p50",
            "<= 2 us",
            "not run".into(),
            None,
        )),
    }
    for (udp, label) in [
        (
            Transport::Udp,
            "UDP loopback (busy-poll) / iceoryx2 one-way p50",
        ),
        (
            Transport::UdpBlocking,
            "UDP loopback (blocking) / iceoryx2 one-way p50",
        ),
    ] {
        s.goals.push(match (iox, get(udp)) {
            (Some(i), Some(u)) => {
                let r = ratio(u.p50_ns, i.p50_ns);
                Goal::new(label, ">= 10x", format_ratio(r), Some(r >= 10.0))
            }
            _ => Goal::new(label, ">= 10x", "not run".into(), None),
        });
    }
    s.results = serde_json::json!({ "transports": json, "ratios": ratios });
    s
}
