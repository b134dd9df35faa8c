//! `crossvs-servo`: the flight binary: the servo process (`run`), bit-exact `replay` of a
//! flight log, its `log-stats`, and a `check` of a config. The demos, the simulated vehicle
//! and `config-from-scenario` are `crossvs-sim`'s; benchmarks are `crossvs-timing`'s.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};

use crossvs_config::servo_config::load_config;
use crossvs_servo::preflight::{preflight, DeploymentArgs, ThisMachine, Verdict};
use crossvs_servo::run::{run, RunArgs};
use crossvs_servo::{ipc, replay, signals};

/// The crossvs servo process.
#[derive(Parser, Debug)]
#[command(name = "crossvs-servo", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the servo loop until SIGINT/SIGTERM (or the config's duration).
    Run(RunArgs),
    /// Check a config without flying: parse, every range, the source car and the desired
    /// view (a keypoints file is solved by PnP); prints what it resolves to. With
    /// `--deployment`, also what this machine gives the flight (real-time priority, memory
    /// locking, CPU governor, clock source, shared memory, log disk, the model, the camera,
    /// the vehicle): a line per item, each a pass or a failure with its fix; exit 1 on any.
    Check {
        /// The TOML config.
        #[arg(long)]
        config: PathBuf,
        /// Check the machine too (the preflight).
        #[arg(long)]
        deployment: bool,
        /// The keypoint model perception loads (preflight).
        #[arg(long)]
        model: Option<PathBuf>,
        /// The frame source perception opens, e.g. `camera:0` or an .sdp file (preflight).
        #[arg(long)]
        source: Option<String>,
        /// The `crossvs-perception` binary (default: next to this one).
        #[arg(long)]
        perception_bin: Option<PathBuf>,
        /// Where flight logs are written (default: the config's log folder, else here).
        #[arg(long)]
        log_dir: Option<PathBuf>,
    },
    /// Timing statistics of a flight log (wake-up latency, core time, frame to command).
    LogStats {
        /// The flight log (MCAP).
        log: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Rerun the core on a flight log and check the outputs are bit-identical.
    Replay {
        /// The flight log (MCAP).
        log: PathBuf,
    },
}

fn main() -> ExitCode {
    crossvs_log::init();
    ipc::quiet_iceoryx2();
    match Cli::parse().command.execute() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("crossvs-servo: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

impl Command {
    fn execute(self) -> anyhow::Result<ExitCode> {
        match self {
            Command::Run(args) => {
                signals::install().context("installing the SIGINT/SIGTERM handler")?;
                let (resolved, options) = args.load()?;
                let summary = run(
                    &resolved,
                    &options,
                    std::sync::Arc::new(crossvs_clock::Monotonic),
                )?;
                eprintln!("crossvs-servo: {}", summary.report_line());
                summary.log_result().map_err(anyhow::Error::msg)?;
                Ok(ExitCode::SUCCESS)
            }
            Command::Check {
                config,
                deployment,
                model,
                source,
                perception_bin,
                log_dir,
            } => {
                let (resolved, _) = load_config(&config)?;
                println!(
                    "{}: ok: {:.1} Hz, {:?}, link {:?}, source car `{}`, keypoints on `{}`",
                    config.display(),
                    1e9 / resolved.period_ns as f64,
                    resolved.servo.mode,
                    resolved.link_kind,
                    resolved.file.source.car,
                    resolved.services.keypoints
                );
                if resolved.link_kind == crossvs_config::servo_config::LinkKind::Sim {
                    println!(
                        "  link.kind = \"sim\": the simulated vehicle in the servo's process; \
                         fly it with `crossvs-sim servo --config {}`",
                        config.display()
                    );
                }
                if deployment {
                    let args = DeploymentArgs {
                        model,
                        source,
                        perception_bin: perception_bin
                            .unwrap_or_else(|| sibling("crossvs-perception")),
                        log_dir: log_dir.unwrap_or_else(|| default_log_dir(&resolved)),
                    };
                    let findings = preflight(&resolved, &args, &ThisMachine);
                    for f in &findings {
                        println!("{f}");
                    }
                    let failed = findings
                        .iter()
                        .filter(|f| f.verdict == Verdict::Fail)
                        .count();
                    println!("preflight: {} of {} items failed", failed, findings.len());
                    if failed > 0 {
                        return Ok(ExitCode::FAILURE);
                    }
                }
                Ok(ExitCode::SUCCESS)
            }
            Command::LogStats { log, json } => {
                let contents = crossvs_servo::flightlog::read_log(&log)?;
                if !contents.end.is_complete() {
                    eprintln!("{}: {}", log.display(), contents.end);
                }
                let st = crossvs_servo::log_stats::log_stats(&contents.records);
                if json {
                    println!("{}", serde_json::to_string(&st)?);
                } else {
                    let p = |n: &str, x: &crossvs_servo::log_stats::Percentiles| {
                        println!(
                            "  {n:<22} p50 {:>9.1} us  p99 {:>9.1} us  p99.9 {:>9.1} us  max {:>9.1} us  ({} samples)",
                            x.p50_us, x.p99_us, x.p999_us, x.max_us, x.samples
                        )
                    };
                    println!(
                        "{}: {} ticks, {} overruns, {} skipped deadlines",
                        log.display(),
                        st.ticks,
                        st.overruns,
                        st.skipped
                    );
                    p("wake-up latency", &st.wake_latency);
                    p("core tick", &st.core);
                    p("loop body", &st.loop_work);
                    p("publish -> command", &st.publish_to_command);
                    p("capture -> command", &st.capture_to_command);
                    if st.command_to_datagram.samples > 0 {
                        p("command -> set-point sent", &st.command_to_datagram);
                    }
                }
                Ok(ExitCode::SUCCESS)
            }
            Command::Replay { log } => {
                let report = replay::replay(&log)?;
                if !report.log_end.is_complete() {
                    eprintln!(
                        "{}: {}; replaying the records before the cut",
                        log.display(),
                        report.log_end
                    );
                }
                if let Some(b) = &report.other_build {
                    eprintln!(
                        "note: the log was written by `{b}`, this is `{}`",
                        crossvs_servo::flightlog::BUILD_ID
                    );
                }
                if let Some(core) = &report.other_core {
                    eprintln!(
                        "note: the log was recorded by core `{core}`, this build's core is `{}`: \
                         firmware_core's code differs, so its outputs may too",
                        firmware_core::CORE_ID
                    );
                }
                match report.divergence {
                    None => {
                        println!(
                            "{}: {} ticks replayed, outputs bit-identical",
                            log.display(),
                            report.ticks
                        );
                        Ok(ExitCode::SUCCESS)
                    }
                    Some(d) => {
                        println!("{}: DIVERGED at {d}", log.display());
                        if let Some(core) = &report.other_core {
                            println!(
                                "{}: recorded by another core (`{core}`, this is `{}`)",
                                log.display(),
                                firmware_core::CORE_ID
                            );
                        }
                        Ok(ExitCode::from(2))
                    }
                }
            }
        }
    }
}

/// A binary installed beside this one.
fn sibling(name: &str) -> PathBuf {
    std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(|d| d.join(name)))
        .unwrap_or_else(|| PathBuf::from(name))
}

/// The folder of the config's flight log, else the working directory.
fn default_log_dir(resolved: &crossvs_config::servo_config::Resolved) -> PathBuf {
    resolved
        .file
        .log
        .path
        .as_deref()
        .map(std::path::Path::new)
        .and_then(|p| p.parent())
        .filter(|d| !d.as_os_str().is_empty())
        .map_or_else(|| PathBuf::from("."), std::path::Path::to_path_buf)
}
