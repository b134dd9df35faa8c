//! `crossvs-servo run`: the fixed-rate process loop around [`crate::host::ServoHost`].
//!
//! Per tick: sleep to the absolute deadline; drain the keypoint subscriber (latest valid
//! frame wins); read the clock; the link's state, the core's tick and the command out
//! ([`ServoHost::tick`]); Telemetry and the simulated ground truth out; the tick's record
//! into the flight log's ring. Nothing in the loop allocates; on SIGINT/SIGTERM or at the
//! end of the configured duration the vehicle is told to hold, and the log is finished.

use std::path::PathBuf;

use crate::bebop_link::{BebopVehicle, BebopVehicleError};
use crate::config::{LinkKind, Resolved};
use crate::flightlog::{FlightLog, LogError, LogHeader, LogSummary};
use crate::host::{build_servo, telemetry, ServoHost, TickTiming};
use crate::ipc::{IpcError, IpcLink, ServoPorts};
use crate::link::{LinkError, SimLink, VehicleLink};
use crate::rate::{apply_realtime, monotonic_ns, RateLoop};
use crate::signals;
use firmware_core::servo::ControlMode;
use shm_schemas::CommandFrame;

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
    /// The final hold could not be sent.
    #[error("final hold: {0}")]
    Hold(#[from] LinkError),
    /// The Bebop could not start (connect, take off) or finish (land).
    #[error(transparent)]
    Bebop(#[from] BebopVehicleError),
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

/// Runs the servo process until a signal or the configured duration, with the vehicle
/// link of the config.
pub fn run(config: &Resolved, options: &RunOptions) -> Result<RunSummary, RunError> {
    match config.link_kind {
        LinkKind::Sim => {
            let sim = config.sim_link.ok_or(RunError::NoLink)?;
            let mut link = SimLink::new(&sim, config.servo.mode, config.servo.body_from_camera);
            run_with_link(config, options, &mut link)
        }
        LinkKind::SimProcess => {
            config.sim_link.ok_or(RunError::NoLink)?;
            let mut ports = ServoPorts::open(&options.node_name, &config.services, false, true)?;
            let commands = ports.out.take_command_sender().ok_or(RunError::NoLink)?;
            let frame = match config.servo.mode {
                ControlMode::FreeCamera6Dof => CommandFrame::Camera,
                ControlMode::Quadcopter4Dof => CommandFrame::Body,
            };
            let mut link = IpcLink::open(
                &ports.node,
                &config.services,
                commands,
                config.state_timeout_ns,
                frame,
            )?;
            run_with_ports(config, options, &mut ports, &mut link)
        }
        LinkKind::Bebop => {
            let bebop = config.bebop_link.as_ref().ok_or(RunError::NoLink)?;
            let mut vehicle = BebopVehicle::start(bebop)?;
            let summary = run_with_link(config, options, &mut vehicle);
            // Land (or hover) whatever the loop's outcome; the loop's error comes first.
            let finished = vehicle.finish();
            let summary = summary?;
            finished?;
            Ok(summary)
        }
    }
}

/// Runs the servo process with a given vehicle link.
pub fn run_with_link<L: VehicleLink + ?Sized>(
    config: &Resolved,
    options: &RunOptions,
    link: &mut L,
) -> Result<RunSummary, RunError> {
    let mut ports = ServoPorts::open(
        &options.node_name,
        &config.services,
        link.ground_truth().is_some(),
        false,
    )?;
    run_with_ports(config, options, &mut ports, link)
}

/// Runs the servo loop on opened ports with a given vehicle link.
pub fn run_with_ports<L: VehicleLink + ?Sized>(
    config: &Resolved,
    options: &RunOptions,
    ports: &mut ServoPorts,
    link: &mut L,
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

    let start = monotonic_ns();
    let end = config.duration_ns.map(|d| start.saturating_add(d));
    let mut rate = RateLoop::new(config.period_ns, start + config.period_ns)
        .with_spin_margin_ns(config.file.realtime.spin_margin_ns());
    let mut previous_work_ns = 0;
    let mut final_state = 0;
    let mut now = start;
    let mut log_failed = false;
    while !signals::stop_requested() && end.is_none_or(|e| now < e) {
        let wake = rate.wait();
        ports.drain_keypoints(|f| host.offer_frame(f));
        now = monotonic_ns();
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
        previous_work_ns = monotonic_ns().saturating_sub(wake.woke_ns);
    }

    // Zero velocity first, then the log.
    let hold = link.hold(monotonic_ns());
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

/// `crossvs-servo sim-vehicle`: the simulated vehicle of the config (`[link.sim]`) as its
/// own process. At `rate_hz` it applies the latest VelocityCommand from
/// `<prefix>/velocity_command`, integrates, and publishes VehicleState on
/// `<prefix>/vehicle_state` and the true pose on `<prefix>/sim/ground_truth`; it stops
/// by itself when commands stop (`command_timeout_s`). Runs until SIGINT/SIGTERM; returns
/// the number of commands the vehicle refused.
pub fn run_sim_vehicle(config: &Resolved, node_name: &str, rate_hz: f64) -> Result<u64, RunError> {
    use crate::ipc::{create_node, publisher, send, subscriber};
    use shm_schemas::{GroundTruthPose, VehicleState, VelocityCommand};
    let sim = config.sim_link.ok_or(RunError::NoLink)?;
    let mut link = SimLink::new(&sim, config.servo.mode, config.servo.body_from_camera);
    let node = create_node(node_name)?;
    let commands = subscriber::<VelocityCommand>(&node, &config.services.velocity_command)?;
    let states = publisher::<VehicleState>(&node, &config.services.vehicle_state)?;
    let truth = publisher::<GroundTruthPose>(&node, &config.services.ground_truth)?;
    let mut rate = RateLoop::at_rate(rate_hz).map_err(|e| {
        RunError::Ipc(IpcError::Setup {
            what: "sim-vehicle rate".into(),
            message: e.to_string(),
        })
    })?;
    let mut refused = 0u64;
    while !signals::stop_requested() {
        rate.wait();
        let mut latest = None;
        while let Ok(Some(c)) = commands.receive() {
            latest = Some(*c.payload());
        }
        let now = monotonic_ns();
        // Integrate up to now under the previous command, then take the new one.
        let state = link.state(now);
        if let Some(c) = latest {
            if link.send(&c).is_err() {
                refused += 1;
            }
        }
        if let Ok(s) = state {
            send(&states, &s);
        }
        if let Some(g) = link.ground_truth() {
            send(&truth, &g);
        }
    }
    Ok(refused)
}
