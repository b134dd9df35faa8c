//! `crossvs-servo run`: the fixed-rate process loop around [`crossvs_servo_host::ServoHost`].
//!
//! Per tick: sleep to the absolute deadline; drain the keypoint subscriber (latest valid
//! frame wins); read the clock; the link's state, the core's tick and the command out
//! ([`ServoHost::tick`]); Telemetry and the simulated ground truth out; the tick's record
//! into the flight log's ring. Nothing in the loop allocates; on SIGINT/SIGTERM or at the
//! end of the configured duration the vehicle is told to hold, and the log is finished.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::bebop_link::{BebopVehicle, BebopVehicleError};
use crate::flightlog::{FlightLog, LogError, LogHeader, LogSummary};
use crate::ipc::{IpcError, IpcLink, ServoPorts};
use crate::rate::{apply_realtime, RateLoop};
use crate::signals;
use crossvs_clock::Clock;
use crossvs_config::servo_config::{ConfigFile, LinkKind, Resolved};
use crossvs_servo_host::{build_servo, telemetry, ServoHost, TickTiming};
use crossvs_servo_host::{LinkError, VehicleLink};

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// iceoryx2 setup.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The flight log could not be started.
    #[error(transparent)]
    Log(#[from] LogError),
    /// The core refused the configuration.
    #[error("servo configuration: {0}")]
    Servo(firmware_core::servo::ServoConfigError),
    /// The config has no usable vehicle link.
    #[error("no vehicle link configured (link.kind)")]
    NoLink,
    /// `link.kind = "sim"`: the simulated vehicle inside the servo's process, which only
    /// the simulator hosts.
    #[error(
        "link.kind = \"sim\" runs the simulated vehicle inside the servo's process: run it with \
         `crossvs-sim servo --config <file>`, or fly `link.kind = \"sim_process\"` against \
         `crossvs-sim vehicle --config <file>`"
    )]
    InProcessSim,
    /// The final hold could not be sent.
    #[error("final hold: {0}")]
    Hold(#[from] LinkError),
    /// The Bebop could not start (connect, take off) or finish (land).
    #[error(transparent)]
    Bebop(#[from] BebopVehicleError),
    /// The MAVLink vehicle could not start (connect, arm, take off, take control) or
    /// finish (land or hover).
    #[error("mavlink: {0}")]
    Mavlink(#[from] crossvs_mavlink::link::MavlinkError),
}

/// The command line of a servo run, shared by `crossvs-servo run` and `crossvs-sim servo`.
#[derive(clap::Args, Clone, Debug)]
pub struct RunArgs {
    /// The TOML config.
    #[arg(long)]
    pub config: PathBuf,
    /// Flight log (MCAP); overrides `log.path`. Refused if the file exists (a log is never
    /// overwritten); `log.path` is a default name: a free one beside it is taken.
    #[arg(long)]
    pub log: Option<PathBuf>,
    /// iceoryx2 service prefix; overrides `ipc.prefix`.
    #[arg(long)]
    pub prefix: Option<String>,
    /// Stop after this many seconds; overrides `duration_s`.
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// iceoryx2 node name.
    #[arg(long, default_value = "crossvs-servo")]
    pub node_name: String,
}

impl RunArgs {
    /// The config with the command line's overrides, resolved, and the run's options.
    pub fn load(self) -> anyhow::Result<(Resolved, RunOptions)> {
        let (mut file, _) = ConfigFile::load(&self.config)?;
        if let Some(p) = self.prefix {
            file.ipc.prefix = p;
        }
        if let Some(d) = self.duration_s {
            file.duration_s = d;
        }
        let resolved = file.resolve(self.config.parent().unwrap_or(Path::new(".")))?;
        let options = RunOptions {
            log_path: self.log,
            config_text: file.to_toml()?,
            config_path: self.config.display().to_string(),
            node_name: self.node_name,
        };
        Ok((resolved, options))
    }
}

/// Options of one run besides the config.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    /// Flight log file (overrides `log.path`); refused if it exists. The config's
    /// `log.path` is a default name instead: a free name next to it is taken.
    pub log_path: Option<PathBuf>,
    /// The config file's text, for the log header.
    pub config_text: String,
    /// The config file's path, for the log header.
    pub config_path: String,
    /// iceoryx2 node name.
    pub node_name: String,
}

/// What a run did.
#[derive(Clone, Debug, Default)]
pub struct RunSummary {
    /// Ticks run.
    pub ticks: u64,
    /// Deadline overruns.
    pub overruns: u64,
    /// Skipped deadlines.
    pub skipped: u64,
    /// Frames received from iceoryx2.
    pub frames_received: u64,
    /// Frames the host rejected.
    pub frames_rejected_host: u64,
    /// The last tick's servo state (`ServoState as u32`).
    pub final_state: u32,
    /// The flight log's summary, if one was written. When the writer failed, `records` is
    /// what reached the file before the failure and `dropped` every other tick.
    pub log: Option<LogSummary>,
    /// Why the flight log's writer failed (a full disk, the file-size limit); the loop
    /// flew on and the file holds the records before the failure.
    pub log_error: Option<String>,
    /// The flight log's file, if one was written.
    pub log_path: Option<PathBuf>,
    /// iceoryx2 send/receive errors.
    pub ipc_errors: u64,
    /// Telemetry or ground-truth samples iceoryx2 refused.
    pub publish_failures: u64,
    /// The signal that stopped the run (0: duration or none).
    pub stop_signal: i32,
}

impl RunSummary {
    /// The line a host prints when the loop stopped: ticks, overruns, skipped deadlines,
    /// frames, the final state and the flight log's record count.
    pub fn report_line(&self) -> String {
        let log_line = match (&self.log, &self.log_path) {
            (Some(l), Some(p)) => format!(
                "; flight log {}: {} records, {} dropped{}",
                p.display(),
                l.records,
                l.dropped,
                if self.log_error.is_some() {
                    " (the writer failed)"
                } else {
                    ""
                }
            ),
            _ => String::new(),
        };
        format!(
            "stopped after {} ticks ({} overruns, {} skipped deadlines, {} frames received, {} rejected, state {}){}",
            self.ticks,
            self.overruns,
            self.skipped,
            self.frames_received,
            self.frames_rejected_host,
            crate::flightlog::state_name(self.final_state),
            log_line
        )
    }

    /// An error when the flight went on but its record did not (the log's writer failed):
    /// not a success for the host's exit status.
    pub fn log_result(&self) -> Result<(), String> {
        match &self.log_error {
            Some(e) => Err(format!(
                "{e}; the log holds the records before the failure (crossvs-servo log-stats \
                 reads it)"
            )),
            None => Ok(()),
        }
    }
}

/// Runs the servo process until a signal or the configured duration, with the vehicle
/// link of the config, on `clock`.
pub fn run(
    config: &Resolved,
    options: &RunOptions,
    clock: Arc<dyn Clock>,
) -> Result<RunSummary, RunError> {
    match config.link_kind {
        LinkKind::Sim => Err(RunError::InProcessSim),
        LinkKind::SimProcess => {
            config.sim_link.ok_or(RunError::NoLink)?;
            let mut ports = ServoPorts::open(&options.node_name, &config.services, false, true)?;
            let commands = ports.out.take_command_sender().ok_or(RunError::NoLink)?;
            let mut link = IpcLink::open(
                &ports.node,
                &config.services,
                commands,
                config.state_timeout_ns,
                config.servo.mode.command_frame(),
            )?;
            run_with_ports(config, options, &mut ports, &mut link, &*clock)
        }
        LinkKind::Bebop => {
            let bebop = config.bebop_link.as_ref().ok_or(RunError::NoLink)?;
            let mut vehicle = BebopVehicle::start(bebop, clock.clone())?;
            let summary = run_with_link(config, options, &mut vehicle, &*clock);
            // Land (or hover) whatever the loop's outcome; the loop's error comes first.
            let finished = vehicle.finish();
            let summary = summary?;
            finished?;
            Ok(summary)
        }
        LinkKind::Mavlink => {
            let mavlink = config.mavlink_link.as_ref().ok_or(RunError::NoLink)?;
            let mut vehicle = crossvs_mavlink::vehicle::MavlinkVehicle::start(
                mavlink,
                clock.clone(),
                &signals::stop_requested,
            )?;
            let summary = run_with_link(config, options, &mut vehicle, &*clock);
            let status = vehicle.status();
            tracing::info!(
                link_losses = status.vehicle.link_losses,
                frames = status.decode.frames,
                garbage_datagrams = status.decode.garbage_datagrams,
                unsigned_refused = status.decode.unsigned_refused,
                bad_signature = status.decode.bad_signature,
                "mavlink link at the end"
            );
            // Land (or hover) whatever the loop's outcome; the loop's error comes first.
            let finished = vehicle.finish();
            let summary = summary?;
            finished?;
            Ok(summary)
        }
    }
}

/// Runs the servo process with a given vehicle link, on `clock`.
pub fn run_with_link<L: VehicleLink + ?Sized>(
    config: &Resolved,
    options: &RunOptions,
    link: &mut L,
    clock: &dyn Clock,
) -> Result<RunSummary, RunError> {
    let mut ports = ServoPorts::open(
        &options.node_name,
        &config.services,
        link.ground_truth().is_some(),
        false,
    )?;
    run_with_ports(config, options, &mut ports, link, clock)
}

/// Runs the servo loop on opened ports with a given vehicle link, on `clock`: the loop's
/// deadlines ([`RateLoop::wait_on`]), tick times, link times and work times.
pub fn run_with_ports<L: VehicleLink + ?Sized>(
    config: &Resolved,
    options: &RunOptions,
    ports: &mut ServoPorts,
    link: &mut L,
    clock: &dyn Clock,
) -> Result<RunSummary, RunError> {
    let servo = build_servo(config).map_err(RunError::Servo)?;
    let mut host = ServoHost::new(servo);
    let header = || {
        LogHeader::new(
            options.config_text.clone(),
            options.config_path.clone(),
            config.source_model,
            config.desired.source_from_camera,
        )
    };
    let capacity = config.file.log.ring_capacity;
    let mut log = match (&options.log_path, &config.file.log.path) {
        (Some(p), _) => Some(FlightLog::start(p, &header(), capacity)?),
        (None, Some(p)) => Some(FlightLog::start_at_free_name(
            p.as_ref(),
            &header(),
            capacity,
        )?),
        (None, None) => None,
    };
    let log_path = log.as_ref().map(|l| l.path().to_path_buf());
    if let Some(p) = &log_path {
        tracing::info!("flight log {}", p.display());
    }

    let rt = apply_realtime(&config.file.realtime);
    for w in &rt.warnings {
        tracing::warn!("{w}");
    }
    tracing::info!(
        "servo loop at {:.1} Hz ({rt}), keypoints on `{}`, telemetry on `{}`",
        1e9 / config.period_ns as f64,
        config.services.keypoints,
        config.services.telemetry
    );

    let start = clock.now_ns();
    let end = config.duration_ns.map(|d| start.saturating_add(d));
    let mut rate = RateLoop::new(config.period_ns, start + config.period_ns)
        .with_spin_margin_ns(config.file.realtime.spin_margin_ns());
    let mut previous_work_ns = 0;
    let mut final_state = 0;
    let mut now = start;
    let mut log_failed = false;
    while !signals::stop_requested() && end.is_none_or(|e| now < e) {
        let wake = rate.wait_on(clock);
        ports.drain_keypoints(|f| host.offer_frame(f));
        now = clock.now_ns();
        let timing = TickTiming {
            deadline_ns: wake.deadline_ns,
            wake_latency_ns: wake.latency_ns(),
            previous_work_ns,
            overruns: rate.overruns(),
            skipped: rate.skipped(),
        };
        let record = host.tick(now, link, &timing);
        final_state = record.outputs.state;
        ports.out.telemetry(&telemetry(&record));
        if let Some(gt) = link.ground_truth() {
            ports.out.ground_truth(&gt);
        }
        if let Some(log) = log.as_mut() {
            // The map is copied into the ring (no allocation); the writer thread encodes it.
            log.push_with_map(&record, &host.servo().reconstruction().points());
            if !log_failed && log.writer_failed() {
                // Said once, at once; the error itself comes from finish().
                log_failed = true;
                tracing::error!(
                    "flight log {}: the writer stopped after {} records; the loop flies on, \
                     ticks from {} on are not logged",
                    log.path().display(),
                    log.written(),
                    record.tick
                );
            }
        }
        previous_work_ns = clock.now_ns().saturating_sub(wake.woke_ns);
    }

    // Zero velocity first, then the log.
    let hold = link.hold(clock.now_ns());
    if let Some(gt) = link.ground_truth() {
        ports.out.ground_truth(&gt);
    }
    ports.out.finish();
    let publish_failures = ports.out.failures();
    let (log_summary, log_error) = match log.take() {
        Some(l) => {
            // What reached the file, should finishing fail.
            let written = l.written();
            match l.finish() {
                Ok(s) => (Some(s), None),
                Err(e) => (
                    Some(LogSummary {
                        records: written,
                        dropped: host.ticks().saturating_sub(written),
                    }),
                    Some(e.to_string()),
                ),
            }
        }
        None => (None, None),
    };
    hold?;
    Ok(RunSummary {
        ticks: host.ticks(),
        overruns: rate.overruns(),
        skipped: rate.skipped(),
        frames_received: host.frames_received(),
        frames_rejected_host: host.frames_rejected(),
        final_state,
        log: log_summary,
        log_error,
        log_path,
        ipc_errors: ports.errors,
        publish_failures,
        stop_signal: signals::stop_signal(),
    })
}
