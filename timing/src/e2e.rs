//! `e2e`: latency from a frame's capture timestamp to the PCMD datagram that first carried
//! a command computed from it leaving for the drone, in crossvs-servo's multi-process demo
//! (`crossvs_sim::demo`: `crossvs-servo run` + `crossvs-sim keypoints` as separate
//! processes over iceoryx2; by default flying `crossvs-bebop-emu` over ARSDK3/UDP through
//! the Bebop link), read back from the servo's own flight log.
//!
//! Per frame, at the first tick whose record carries it (a new `frame.sequence`), from the
//! record's timestamps (all CLOCK_MONOTONIC, one clock for every process):
//! - capture -> publish: `publish_time_ns - capture_time_ns` (the synthetic perception's
//!   own delay; the scenario asks for no simulated latency);
//! - publish -> tick: `now_ns - publish_time_ns` (iceoryx2 plus the wait for the servo's
//!   next tick: up to one loop period);
//! - tick -> command: `core_ns`, the core's tick (the command is handed to the vehicle link
//!   right after; the link's state read before the core is not in the log, so this is a
//!   lower bound by that read);
//! - capture -> command: `now_ns + core_ns - capture_time_ns`;
//! - command -> PCMD (Bebop link only): the link sends one PCMD every 25 ms from its own
//!   thread; every tick's record holds the link's latest delivery (the first PCMD computed
//!   from a new set-point, with when `send_to` returned). The frame's PCMD is the first
//!   delivery, at this tick or later, of this tick's command or a newer one; `sent_ns -
//!   (now_ns + core_ns)`;
//! - capture -> PCMD: `sent_ns - capture_time_ns`.
//!
//! Frames whose first command is a hold (taking off, stereo initialisation, converged) send
//! no set-point and have no PCMD figure.
//!
//! With the emulator, each rate flies twice, one after the other: PCMDs every 25 ms only
//! (the baseline, as Parrot's clients send them) and with `pcmd_on_new_setpoint` (a PCMD
//! also as soon as a new set-point arrives); the table gives the capture -> PCMD ratio.
//! With [`E2eConfig::mavlink_emulator`], each rate then flies `crossvs-mavlink-emu` (an
//! emulated PX4) through the MAVLink link, whose deliveries are the
//! `SET_POSITION_TARGET_LOCAL_NED` datagrams (one with each tick, and at least every
//! 50 ms): command -> set-point datagram and capture -> set-point datagram, beside the
//! Bebop link's PCMD in the same run.
//!
//! The servo rates run one after the other (each a full demo), in one invocation.

use std::path::{Path, PathBuf};

use crossvs_servo::flightlog::{read_log, LogError};
use crossvs_sim::demo::{
    run_demo, DemoError, DemoOptions, EmulatedAutopilot, MavlinkEmulator, VisualOptions,
};
use crossvs_tick_record::TickRecord;
use serde::Serialize;

use crate::report::{Section, Table};
use crate::stats::{format_ns, LatencyHistogram, Summary};

/// The scenario of the run (written next to the results).
pub const SCENARIO: &str = include_str!("../scenarios/e2e_4dof.toml");
/// The scenario of the runs from pixels: the visual demo's (a desired view that shows the
/// network enough keypoints of the source car).
pub const VISUAL_SCENARIO: &str =
    include_str!("../../targets/processes/sim/scenarios/demo_visual.toml");

/// Settings of the `e2e` benchmark.
#[derive(Clone, Debug, Serialize)]
pub struct E2eConfig {
    /// Servo loop rates, Hz (one demo each).
    pub rates_hz: Vec<f64>,
    /// Seconds per demo.
    pub duration_s: f64,
    /// The `crossvs-servo` binary.
    pub servo_bin: PathBuf,
    /// The `crossvs-sim` binary.
    pub sim_bin: PathBuf,
    /// The vehicle flown.
    pub vehicle: E2eVehicle,
    /// Also fly each rate through the MAVLink link: this `crossvs-mavlink-emu` binary
    /// (built with its `iceoryx2` feature) as PX4, after the vehicle's runs of the rate.
    pub mavlink_emulator: Option<PathBuf>,
    /// Also fly every rate from pixels: `crossvs-sim frames` renders the camera,
    /// `crossvs-perception run` detects the keypoints with this model (real inference in
    /// the loop), after the synthetic-perception runs of the same rate.
    pub visual: Option<E2eVisual>,
}

/// The perception of the runs from pixels.
#[derive(Clone, Debug, Serialize)]
pub struct E2eVisual {
    /// The `crossvs-perception` binary.
    pub perception_bin: PathBuf,
    /// The keypoint model (ONNX).
    pub model: PathBuf,
}

/// The vehicle of the `e2e` demo.
#[derive(Clone, Debug, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum E2eVehicle {
    /// The simulated vehicle inside the servo (no datagram: the figure ends at the command).
    Sim,
    /// The simulated vehicle as its own process (commands over iceoryx2).
    SimProcess,
    /// This `crossvs-bebop-emu` binary (built with its `iceoryx2` feature), flown over
    /// ARSDK3/UDP through the servo's Bebop link: the figure reaches the PCMD datagram.
    BebopEmulator(PathBuf),
}

/// Why the benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum E2eError {
    /// A binary is missing.
    #[error(
        "{0:?} not found: build the demo's processes first (`cargo build --release -p \
         crossvs-servo -p crossvs-sim -p crossvs-bebop -p crossvs-mavlink --features \
         crossvs-bebop/iceoryx2,crossvs-mavlink/iceoryx2 --bins`) or pass --servo-bin / \
         --sim-bin / --emulator-bin / --mavlink-emulator-bin"
    )]
    MissingBinary(PathBuf),
    /// The keypoint model of `--visual` is missing.
    #[error(
        "keypoint model {0:?} not found: the shipped one is \
         perception_proc/models/car_keypoints.onnx (run from the repository root), or pass --model"
    )]
    MissingModel(PathBuf),
    /// Writing the scenario failed.
    #[error("writing {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// The demo failed.
    #[error("demo at {rate_hz} Hz: {source}")]
    Demo {
        /// Servo rate.
        rate_hz: f64,
        /// The error.
        source: DemoError,
    },
    /// The flight log could not be read.
    #[error("flight log: {0}")]
    Log(#[from] LogError),
}

/// Latency components of one demo.
#[derive(Clone, Debug, Default)]
pub struct E2eRun {
    /// Servo rate, Hz.
    pub rate_hz: f64,
    /// The Bebop link also sent a PCMD on each new set-point.
    pub pcmd_on_new_setpoint: bool,
    /// Flown through the MAVLink link (the deliveries are set-point datagrams).
    pub mavlink: bool,
    /// Keypoints from rendered frames through the network (else the synthetic perception).
    pub visual: bool,
    /// Ticks in the log.
    pub ticks: u64,
    /// Frames that reached the core.
    pub frames: u64,
    /// capture -> publish.
    pub capture_to_publish: LatencyHistogram,
    /// publish -> tick.
    pub publish_to_tick: LatencyHistogram,
    /// tick -> command (core).
    pub tick_to_command: LatencyHistogram,
    /// capture -> command.
    pub capture_to_command: LatencyHistogram,
    /// Frames whose command reached a PCMD.
    pub frames_delivered: u64,
    /// command -> PCMD datagram sent.
    pub command_to_pcmd: LatencyHistogram,
    /// capture -> PCMD datagram sent.
    pub capture_to_pcmd: LatencyHistogram,
    /// Whether the servo converged.
    pub converged: bool,
}

/// Collects the latency components of the frames in `records` (first use of each frame).
pub fn components(rate_hz: f64, records: &[TickRecord]) -> E2eRun {
    let mut run = E2eRun {
        rate_hz,
        ticks: records.len() as u64,
        ..E2eRun::default()
    };
    let mut last_sequence: Option<u64> = None;
    for (i, r) in records.iter().enumerate() {
        if r.has_frame != 1 || last_sequence == Some(r.frame.sequence) {
            continue;
        }
        last_sequence = Some(r.frame.sequence);
        let f = &r.frame;
        run.frames += 1;
        let command_ns = r.now_ns + r.core_ns;
        run.capture_to_publish
            .record(f.publish_time_ns.saturating_sub(f.capture_time_ns));
        run.publish_to_tick
            .record(r.now_ns.saturating_sub(f.publish_time_ns));
        run.tick_to_command.record(r.core_ns);
        run.capture_to_command
            .record(command_ns.saturating_sub(f.capture_time_ns));
        if r.outputs.command.hold != 0 {
            continue;
        }
        if let Some(sent_ns) = first_delivery(records.get(i..).unwrap_or_default(), r) {
            run.frames_delivered += 1;
            run.command_to_pcmd
                .record(sent_ns.saturating_sub(command_ns));
            run.capture_to_pcmd
                .record(sent_ns.saturating_sub(f.capture_time_ns));
        }
    }
    run.converged = records
        .iter()
        .any(|r| r.outputs.state == firmware_core::servo::ServoState::Converged as u32);
    run
}

/// Longest wait for a command's PCMD (the link sends every 25 ms and holds a set-point for
/// its command timeout): anything later is not this command's delivery.
const MAX_DELIVERY_WAIT_NS: u64 = 500_000_000;

/// When the first PCMD carrying `at`'s command (or a newer one) left: the first record
/// from `at` on whose delivery is of a command at least as new.
fn first_delivery(from: &[TickRecord], at: &TickRecord) -> Option<u64> {
    let command_time = at.outputs.command.time_ns;
    from.iter()
        .take_while(|r| r.now_ns <= at.now_ns + MAX_DELIVERY_WAIT_NS)
        .find(|r| r.delivery.sent_ns != 0 && r.delivery.command_time_ns >= command_time)
        .map(|r| r.delivery.sent_ns)
}

/// The folder of one demo under `out`: `e2e-<rate>hz`, `-early-pcmd` appended for the
/// variant with `pcmd_on_new_setpoint`.
pub fn run_folder(rate_hz: f64, pcmd_on_new_setpoint: bool) -> String {
    if pcmd_on_new_setpoint {
        format!("e2e-{rate_hz}hz-early-pcmd")
    } else {
        format!("e2e-{rate_hz}hz")
    }
}

/// What one demo of the plan flies.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Planned {
    rate_hz: f64,
    early_pcmd: bool,
    from_pixels: bool,
    mavlink: bool,
}

/// Runs one demo per rate (two with the emulator) under `out/` ([`run_folder`]).
pub fn measure(config: &E2eConfig, out: &Path) -> Result<Vec<E2eRun>, E2eError> {
    let emulator = match &config.vehicle {
        E2eVehicle::BebopEmulator(p) => Some(p),
        _ => None,
    };
    let perception = config.visual.as_ref().map(|v| &v.perception_bin);
    for bin in [&config.servo_bin, &config.sim_bin]
        .into_iter()
        .chain(emulator)
        .chain(config.mavlink_emulator.as_ref())
        .chain(perception)
    {
        if !bin.is_file() {
            return Err(E2eError::MissingBinary(bin.clone()));
        }
    }
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| E2eError::Io { path, source }
    };
    std::fs::create_dir_all(out).map_err(io(out))?;
    // Private copies: a rebuild of the workspace's binaries during the run (another build
    // in the same target folder) must not swap them under the demo.
    let bin_dir = out.join("e2e-bin");
    std::fs::create_dir_all(&bin_dir).map_err(io(&bin_dir))?;
    let servo_bin = bin_dir.join("crossvs-servo");
    let sim_bin = bin_dir.join("crossvs-sim");
    std::fs::copy(&config.servo_bin, &servo_bin).map_err(io(&servo_bin))?;
    std::fs::copy(&config.sim_bin, &sim_bin).map_err(io(&sim_bin))?;
    let emulator_bin = match emulator {
        Some(p) => {
            let copy = bin_dir.join("crossvs-bebop-emu");
            std::fs::copy(p, &copy).map_err(io(&copy))?;
            Some(copy)
        }
        None => None,
    };
    let mavlink_bin = match &config.mavlink_emulator {
        Some(p) => {
            let copy = bin_dir.join("crossvs-mavlink-emu");
            std::fs::copy(p, &copy).map_err(io(&copy))?;
            Some(copy)
        }
        None => None,
    };
    let visual = match &config.visual {
        Some(v) => {
            if !v.model.is_file() {
                return Err(E2eError::MissingModel(v.model.clone()));
            }
            let copy = bin_dir.join("crossvs-perception");
            std::fs::copy(&v.perception_bin, &copy).map_err(io(&copy))?;
            Some(VisualOptions {
                perception_bin: copy,
                model: v.model.clone(),
            })
        }
        None => None,
    };
    let scenario = out.join("e2e_scenario.toml");
    std::fs::write(&scenario, SCENARIO).map_err(io(&scenario))?;
    let visual_scenario = out.join("e2e_visual_scenario.toml");
    if visual.is_some() {
        std::fs::write(&visual_scenario, VISUAL_SCENARIO).map_err(io(&visual_scenario))?;
    }
    let mut runs = Vec::new();
    // The emulator flies each rate with periodic PCMDs, then with early ones.
    let variants: &[bool] = if emulator_bin.is_some() {
        &[false, true]
    } else {
        &[false]
    };
    // Then the MAVLink link, then from pixels (periodic PCMDs only), after the synthetic
    // runs of the rate.
    let mut plan: Vec<Planned> = Vec::new();
    for &rate_hz in &config.rates_hz {
        let planned = |early_pcmd, from_pixels, mavlink| Planned {
            rate_hz,
            early_pcmd,
            from_pixels,
            mavlink,
        };
        plan.extend(variants.iter().map(|&early| planned(early, false, false)));
        if mavlink_bin.is_some() {
            plan.push(planned(false, false, true));
        }
        if visual.is_some() {
            plan.push(planned(false, true, false));
        }
    }
    for p in plan {
        let Planned {
            rate_hz,
            early_pcmd: early,
            from_pixels,
            mavlink,
        } = p;
        let mut dir = out.join(run_folder(rate_hz, early));
        if from_pixels {
            dir = out.join(format!("{}-visual", run_folder(rate_hz, early)));
        }
        if mavlink {
            dir = out.join(format!("{}-mavlink", run_folder(rate_hz, false)));
        }
        let scenario = if from_pixels {
            visual_scenario.clone()
        } else {
            scenario.clone()
        };
        let prefix = format!(
            "crossvs-timing/e2e/{}-{}",
            std::process::id(),
            crossvs_clock::monotonic_ns()
        );
        let options = DemoOptions {
            rate_hz: Some(rate_hz),
            duration_s: Some(config.duration_s),
            vehicle_process: matches!(config.vehicle, E2eVehicle::SimProcess) && !mavlink,
            bebop_emulator: emulator_bin.clone().filter(|_| !mavlink),
            pcmd_on_new_setpoint: early,
            mavlink_emulator: mavlink_bin.clone().filter(|_| mavlink).map(|binary| {
                MavlinkEmulator {
                    binary,
                    autopilot: EmulatedAutopilot::Px4,
                }
            }),
            visual: if from_pixels { visual.clone() } else { None },
            ..DemoOptions::new(scenario, dir, prefix, servo_bin.clone(), sim_bin.clone())
        };
        let outcome = run_demo(&options).map_err(|source| E2eError::Demo { rate_hz, source })?;
        let log = read_log(&outcome.flight_log)?;
        let mut run = components(rate_hz, &log.records);
        run.pcmd_on_new_setpoint = early;
        run.visual = from_pixels;
        run.mavlink = mavlink;
        runs.push(run);
    }
    let _ = std::fs::remove_dir_all(&bin_dir);
    Ok(runs)
}

/// "50 Hz", "50 Hz, early PCMD" for the `pcmd_on_new_setpoint` variant, "50 Hz, MAVLink"
/// through the MAVLink link, "50 Hz, pixels" for a run from rendered frames.
pub fn run_label(r: &E2eRun) -> String {
    let mut label = format!("{} Hz", r.rate_hz);
    if r.mavlink {
        label.push_str(", MAVLink");
    }
    if r.pcmd_on_new_setpoint {
        label.push_str(", early PCMD");
    }
    if r.visual {
        label.push_str(", pixels");
    }
    label
}

#[derive(Serialize)]
struct RunJson {
    rate_hz: f64,
    pcmd_on_new_setpoint: bool,
    mavlink: bool,
    visual: bool,
    ticks: u64,
    frames: u64,
    converged: bool,
    capture_to_publish: Summary,
    publish_to_tick: Summary,
    tick_to_command: Summary,
    capture_to_command: Summary,
    frames_delivered: u64,
    command_to_pcmd: Summary,
    capture_to_pcmd: Summary,
}

fn emulated(config: &E2eConfig) -> bool {
    matches!(config.vehicle, E2eVehicle::BebopEmulator(_)) || config.mavlink_emulator.is_some()
}

/// The datagram a run's deliveries are: the Bebop's PCMD or MAVLink's set-point.
fn datagram(r: &E2eRun) -> &'static str {
    if r.mavlink {
        "SET_POSITION_TARGET"
    } else {
        "PCMD"
    }
}

/// Turns runs into the `e2e` section.
pub fn section(config: &E2eConfig, runs: &[E2eRun]) -> Section {
    let mut s = Section::new(
        "e2e",
        serde_json::to_value(config).unwrap_or(serde_json::Value::Null),
    );
    let vehicle = match &config.vehicle {
        E2eVehicle::Sim => "the simulated vehicle inside the servo",
        E2eVehicle::SimProcess => "the simulated vehicle process (iceoryx2)",
        E2eVehicle::BebopEmulator(_) => {
            "crossvs-bebop-emu over ARSDK3/UDP (Bebop link, PCMD every 25 ms)"
        }
    };
    let vehicle = if config.mavlink_emulator.is_some() {
        format!(
            "{vehicle}; MAVLink: crossvs-mavlink-emu as PX4 over MAVLink 2/UDP (MAVLink link, \
             SET_POSITION_TARGET_LOCAL_NED with each tick)"
        )
    } else {
        vehicle.to_string()
    };
    let mut t = Table::new(
        format!(
            "frame capture -> servo command{}, multi-process demo (crossvs-servo run + \
             crossvs-sim keypoints over iceoryx2, 25 Hz keypoints; vehicle: {vehicle}), {:.0} s \
             per servo rate, from the flight log",
            if emulated(config) {
                " -> set-point datagram (PCMD or SET_POSITION_TARGET_LOCAL_NED)"
            } else {
                ""
            },
            config.duration_s
        ),
        &[
            "servo rate",
            "frames",
            "component",
            "p50",
            "p99",
            "p99.9",
            "max",
        ],
    );
    let mut json = Vec::new();
    for r in runs {
        let mut rows = vec![
            (
                if r.visual {
                    "capture -> publish (render, frame transport, network)"
                } else {
                    "capture -> publish (perception)"
                },
                r.frames,
                &r.capture_to_publish,
            ),
            (
                "publish -> tick (IPC + wait for tick)",
                r.frames,
                &r.publish_to_tick,
            ),
            ("tick -> command (core)", r.frames, &r.tick_to_command),
            ("capture -> command", r.frames, &r.capture_to_command),
        ];
        let (command_to, capture_to) = (
            format!("command -> {} sent", datagram(r)),
            format!("capture -> {} sent", datagram(r)),
        );
        let emulated_run = r.mavlink || matches!(config.vehicle, E2eVehicle::BebopEmulator(_));
        if emulated_run {
            rows.push((command_to.as_str(), r.frames_delivered, &r.command_to_pcmd));
            rows.push((capture_to.as_str(), r.frames_delivered, &r.capture_to_pcmd));
        }
        for (name, frames, h) in rows {
            let sum = h.summary();
            t.push(vec![
                run_label(r),
                frames.to_string(),
                name.to_string(),
                format_ns(sum.p50_ns),
                format_ns(sum.p99_ns),
                format_ns(sum.p999_ns),
                format_ns(sum.max_ns),
            ]);
        }
        json.push(RunJson {
            rate_hz: r.rate_hz,
            pcmd_on_new_setpoint: r.pcmd_on_new_setpoint,
            mavlink: r.mavlink,
            visual: r.visual,
            ticks: r.ticks,
            frames: r.frames,
            converged: r.converged,
            capture_to_publish: r.capture_to_publish.summary(),
            publish_to_tick: r.publish_to_tick.summary(),
            tick_to_command: r.tick_to_command.summary(),
            capture_to_command: r.capture_to_command.summary(),
            frames_delivered: r.frames_delivered,
            command_to_pcmd: r.command_to_pcmd.summary(),
            capture_to_pcmd: r.capture_to_pcmd.summary(),
        });
        if emulated_run && r.frames_delivered == 0 {
            s.notes.push(format!(
                "{}: no frame's command reached a {} (the servo held throughout?)",
                run_label(r),
                datagram(r)
            ));
        }
    }
    s.tables.push(t);
    if emulated(config) {
        let mut ratios = Table::new(
            "capture -> PCMD sent, periodic PCMDs against early ones (same rate, same run; p50 \
             and p99 ratio)",
            &[
                "servo rate",
                "p50 periodic",
                "p50 early",
                "p50 ratio",
                "p99 ratio",
            ],
        );
        let bebop = |r: &&E2eRun| !r.visual && !r.mavlink;
        for base in runs
            .iter()
            .filter(bebop)
            .filter(|r| !r.pcmd_on_new_setpoint)
        {
            let Some(early) = runs
                .iter()
                .filter(bebop)
                .find(|r| r.pcmd_on_new_setpoint && r.rate_hz == base.rate_hz)
            else {
                continue;
            };
            let (b, e) = (
                base.capture_to_pcmd.summary(),
                early.capture_to_pcmd.summary(),
            );
            let ratio = |x: u64, y: u64| {
                if y == 0 {
                    "-".to_string()
                } else {
                    format!("{:.2}x", x as f64 / y as f64)
                }
            };
            ratios.push(vec![
                format!("{} Hz", base.rate_hz),
                format_ns(b.p50_ns),
                format_ns(e.p50_ns),
                ratio(b.p50_ns, e.p50_ns),
                ratio(b.p99_ns, e.p99_ns),
            ]);
        }
        if !ratios.rows.is_empty() {
            s.tables.push(ratios);
        }
    }
    if let Some(links) = link_table(runs) {
        s.tables.push(links);
    }
    if !emulated(config) {
        s.notes.push(
            "without the Bebop emulator the figure ends where the command is handed to the \
             vehicle link (`--vehicle bebop-emulator` reaches the PCMD datagram)"
                .into(),
        );
    }
    s.notes.push(
        "tick -> command is the core's time (the link's state read before it is not logged), \
         a lower bound; frames whose first command is a hold (take-off, stereo \
         initialisation, converged) have no PCMD figure"
            .into(),
    );
    s.results = serde_json::json!({ "runs": json });
    s
}

/// The two links side by side: capture -> set-point datagram through the Bebop link
/// (periodic PCMDs) and through the MAVLink link, for each rate flown through both.
fn link_table(runs: &[E2eRun]) -> Option<Table> {
    let mut t = Table::new(
        "capture -> set-point datagram sent: the Bebop link (a PCMD every 25 ms) against the \
         MAVLink link (SET_POSITION_TARGET_LOCAL_NED with each tick), same rate, same run",
        &[
            "servo rate",
            "Bebop p50",
            "Bebop p99",
            "MAVLink p50",
            "MAVLink p99",
            "command -> datagram p50, Bebop / MAVLink",
        ],
    );
    for m in runs.iter().filter(|r| r.mavlink && !r.visual) {
        let Some(b) = runs
            .iter()
            .find(|r| !r.mavlink && !r.visual && !r.pcmd_on_new_setpoint && r.rate_hz == m.rate_hz)
        else {
            continue;
        };
        let (bs, ms) = (b.capture_to_pcmd.summary(), m.capture_to_pcmd.summary());
        t.push(vec![
            format!("{} Hz", m.rate_hz),
            format_ns(bs.p50_ns),
            format_ns(bs.p99_ns),
            format_ns(ms.p50_ns),
            format_ns(ms.p99_ns),
            format!(
                "{} / {}",
                format_ns(b.command_to_pcmd.summary().p50_ns),
                format_ns(m.command_to_pcmd.summary().p50_ns)
            ),
        ]);
    }
    (!t.rows.is_empty()).then_some(t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use shm_schemas::KeypointFrame;

    fn record(now_ns: u64, core_ns: u64, frame: Option<(u64, u64, u64)>) -> TickRecord {
        let mut r = TickRecord {
            now_ns,
            core_ns,
            ..TickRecord::default()
        };
        if let Some((sequence, capture, publish)) = frame {
            r.has_frame = 1;
            r.frame = KeypointFrame {
                sequence,
                capture_time_ns: capture,
                publish_time_ns: publish,
                ..KeypointFrame::default()
            };
        }
        r
    }

    #[test]
    fn each_frame_counts_once_at_its_first_tick() {
        let records = [
            record(1_000, 10, None),
            record(2_000, 20, Some((0, 1_500, 1_600))),
            record(3_000, 30, Some((0, 1_500, 1_600))),
            record(4_000, 40, Some((1, 3_500, 3_700))),
        ];
        let r = components(50.0, &records);
        assert_eq!(r.ticks, 4);
        assert_eq!(r.frames, 2);
        // Frame 0: capture 1500 -> publish 1600 -> tick 2000 -> command 2020.
        // Frame 1: capture 3500 -> publish 3700 -> tick 4000 -> command 4040.
        assert_eq!(r.capture_to_publish.summary().min_ns, 100);
        assert_eq!(r.capture_to_publish.summary().max_ns, 200);
        assert_eq!(r.publish_to_tick.summary().min_ns, 300);
        assert_eq!(r.publish_to_tick.summary().max_ns, 400);
        assert_eq!(r.capture_to_command.summary().min_ns, 520);
        assert_eq!(r.capture_to_command.summary().max_ns, 540);
    }

    #[test]
    fn a_frame_reaches_the_first_pcmd_of_its_command_or_a_newer_one() {
        let mut records = [
            record(2_000, 20, Some((0, 1_500, 1_600))),
            record(3_000, 30, Some((0, 1_500, 1_600))),
            record(4_000, 40, Some((1, 3_500, 3_700))),
            record(5_000, 10, Some((1, 3_500, 3_700))),
            record(6_000, 10, Some((2, 5_500, 5_600))),
        ];
        for r in records.iter_mut() {
            r.outputs.command.time_ns = r.now_ns;
        }
        // The link's deliveries as the ticks saw them: none yet; tick 2000's command left
        // at 2500; tick 3000's command was replaced before a PCMD, tick 4000's left at 4600.
        records[1].delivery.command_time_ns = 2_000;
        records[1].delivery.sent_ns = 2_500;
        records[2].delivery = records[1].delivery;
        records[3].delivery.command_time_ns = 4_000;
        records[3].delivery.sent_ns = 4_600;
        records[4].delivery = records[3].delivery;
        // Frame 2's command is a hold: no set-point, no PCMD figure.
        records[4].outputs.command.hold = 1;
        let r = components(50.0, &records);
        assert_eq!(r.frames, 3);
        assert_eq!(r.frames_delivered, 2);
        // Frame 0: command at 2020, PCMD at 2500. Frame 1: command at 4040, PCMD at 4600.
        assert_eq!(r.command_to_pcmd.summary().min_ns, 480);
        assert_eq!(r.command_to_pcmd.summary().max_ns, 560);
        assert_eq!(r.capture_to_pcmd.summary().min_ns, 1_000);
        assert_eq!(r.capture_to_pcmd.summary().max_ns, 1_100);
    }

    #[test]
    fn the_mavlink_runs_stand_beside_the_bebop_runs_of_the_same_rate() {
        let run = |mavlink: bool, early: bool, sent: u64| {
            let mut r = E2eRun {
                rate_hz: 50.0,
                mavlink,
                pcmd_on_new_setpoint: early,
                frames_delivered: 1,
                ..E2eRun::default()
            };
            r.capture_to_pcmd.record(sent);
            r.command_to_pcmd.record(sent / 4);
            r
        };
        let runs = [
            run(false, false, 32_000_000),
            run(false, true, 24_000_000),
            run(true, false, 22_000_000),
        ];
        assert_eq!(run_label(&runs[2]), "50 Hz, MAVLink");
        let config = E2eConfig {
            rates_hz: vec![50.0],
            duration_s: 1.0,
            servo_bin: "s".into(),
            sim_bin: "m".into(),
            vehicle: E2eVehicle::BebopEmulator("b".into()),
            mavlink_emulator: Some("e".into()),
            visual: None,
        };
        let s = section(&config, &runs);
        let text = s.to_text();
        assert!(
            text.contains("capture -> SET_POSITION_TARGET sent"),
            "{text}"
        );
        assert!(text.contains("capture -> PCMD sent"), "{text}");
        // The periodic-against-early table compares Bebop runs only; the links' table puts
        // the periodic Bebop run beside the MAVLink one.
        let links = s.tables.last().unwrap();
        assert!(links.title.contains("MAVLink link"), "{}", links.title);
        assert_eq!(links.rows.len(), 1);
        assert_eq!(links.rows[0][0], "50 Hz");
        assert_eq!(
            links.rows[0][1],
            format_ns(runs[0].capture_to_pcmd.summary().p50_ns)
        );
        assert_eq!(
            links.rows[0][3],
            format_ns(runs[2].capture_to_pcmd.summary().p50_ns)
        );
    }

    #[test]
    fn a_command_never_delivered_has_no_pcmd_figure() {
        let mut records = [
            record(2_000, 20, Some((0, 1_500, 1_600))),
            record(3_000, 20, None),
        ];
        records[0].outputs.command.time_ns = 2_000;
        // An older command's delivery is not this one's.
        records[1].delivery.command_time_ns = 1_000;
        records[1].delivery.sent_ns = 2_900;
        let r = components(50.0, &records);
        assert_eq!((r.frames, r.frames_delivered), (1, 0));
    }
}
