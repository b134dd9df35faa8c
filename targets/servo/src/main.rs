//! `crossvs-servo`: the servo process and its tools (replay, demo, benchmarks).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};

use crossvs_servo::config::load_config;
use crossvs_servo::run::{run, RunOptions};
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
    Run {
        /// The TOML config.
        #[arg(long)]
        config: PathBuf,
        /// Flight log (MCAP); overrides `log.path`.
        #[arg(long)]
        log: Option<PathBuf>,
        /// iceoryx2 service prefix; overrides `ipc.prefix`.
        #[arg(long)]
        prefix: Option<String>,
        /// Stop after this many seconds; overrides `duration_s`.
        #[arg(long)]
        duration_s: Option<f64>,
        /// iceoryx2 node name.
        #[arg(long, default_value = "crossvs-servo")]
        node_name: String,
    },
    /// Rerun the core on a flight log and check the outputs are bit-identical.
    Replay {
        /// The flight log (MCAP).
        log: PathBuf,
    },
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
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
            Command::Run {
                config,
                log,
                prefix,
                duration_s,
                node_name,
            } => {
                signals::install().context("installing the SIGINT/SIGTERM handler")?;
                let (file, _text) = crossvs_servo::config::ConfigFile::load(&config)?;
                let mut file = file;
                if let Some(p) = prefix {
                    file.ipc.prefix = p;
                }
                if let Some(d) = duration_s {
                    file.duration_s = d;
                }
                let base = config.parent().unwrap_or(std::path::Path::new("."));
                let resolved = file.resolve(base)?;
                let _ = load_config; // the one-call loader, for library users
                let summary = run(
                    &resolved,
                    &RunOptions {
                        log_path: log,
                        config_text: file.to_toml()?,
                        config_path: config.display().to_string(),
                        node_name,
                    },
                )?;
                eprintln!(
                    "crossvs-servo: stopped after {} ticks ({} overruns, {} skipped deadlines, {} frames rejected, state {}){}",
                    summary.ticks,
                    summary.overruns,
                    summary.skipped,
                    summary.frames_rejected_host,
                    crossvs_servo::flightlog::state_name(summary.final_state),
                    summary
                        .log
                        .map(|l| format!("; flight log: {} records, {} dropped", l.records, l.dropped))
                        .unwrap_or_default()
                );
                Ok(ExitCode::SUCCESS)
            }
            Command::Replay { log } => {
                let report = replay::replay(&log)?;
                if let Some(b) = &report.other_build {
                    eprintln!(
                        "note: the log was written by `{b}`, this is `{}`",
                        crossvs_servo::flightlog::BUILD_ID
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
                        Ok(ExitCode::from(2))
                    }
                }
            }
        }
    }
}
