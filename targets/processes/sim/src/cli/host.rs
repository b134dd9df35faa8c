//! `crossvs-sim servo` and `crossvs-sim vehicle`: the simulator hosting the servo
//! ([`crossvs_sim::host`]).

use std::path::{Path, PathBuf};

use anyhow::Context;
use crossvs_clock::Monotonic;
use crossvs_config::servo_config::ConfigFile;
use crossvs_servo::run::RunArgs;

/// Arguments of `crossvs-sim vehicle`.
#[derive(clap::Args, Debug)]
pub struct VehicleArgs {
    /// The servo config (its `[link.sim]`, control mode, mount and prefix).
    #[arg(long)]
    config: PathBuf,
    /// iceoryx2 service prefix; overrides `ipc.prefix`.
    #[arg(long)]
    prefix: Option<String>,
    /// Integration and publishing rate, Hz.
    #[arg(long, default_value_t = 200.0)]
    rate_hz: f64,
    /// iceoryx2 node name.
    #[arg(long, default_value = "crossvs-sim-vehicle")]
    node_name: String,
}

/// What every process that hosts servo code sets up: its log lines on stderr (`RUST_LOG`,
/// default info) and iceoryx2's logger quietened.
pub fn init_logging() {
    crossvs_log::init();
    crossvs_servo::ipc::quiet_iceoryx2();
}

fn load(config: &Path, prefix: Option<String>) -> anyhow::Result<(ConfigFile, PathBuf)> {
    let (mut file, _) = ConfigFile::load(config)?;
    if let Some(p) = prefix {
        file.ipc.prefix = p;
    }
    Ok((
        file,
        config.parent().unwrap_or(Path::new(".")).to_path_buf(),
    ))
}

/// Runs `crossvs-sim servo`.
pub fn servo(a: RunArgs) -> anyhow::Result<()> {
    init_logging();
    crossvs_servo::signals::install().context("installing the SIGINT/SIGTERM handler")?;
    let (resolved, options) = a.load()?;
    let summary = crossvs_sim::host::run_servo(&resolved, &options, &Monotonic)?;
    eprintln!("crossvs-sim servo: {}", summary.report_line());
    summary.log_result().map_err(anyhow::Error::msg)?;
    Ok(())
}

/// Runs `crossvs-sim vehicle`.
pub fn vehicle(a: VehicleArgs) -> anyhow::Result<()> {
    init_logging();
    crossvs_servo::signals::install().context("installing the SIGINT/SIGTERM handler")?;
    let (file, base) = load(&a.config, a.prefix)?;
    let resolved = file.resolve(&base)?;
    let refused = crossvs_sim::host::run_vehicle(&resolved, &a.node_name, a.rate_hz, &Monotonic)?;
    eprintln!("crossvs-sim vehicle: stopped ({refused} commands refused)");
    Ok(())
}
