//! `crossvs-sim demo`: the main demo, side view to front view across instances.

use std::path::{Path, PathBuf};

use super::run::{print_summary, run_scenario_text};

/// The demo's scenario (also at `targets/sim/scenarios/demo_side_to_front.toml`).
pub const DEMO_SCENARIO: &str = include_str!("../../scenarios/demo_side_to_front.toml");

/// Arguments of `crossvs-sim demo`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Output folder.
    #[arg(long, default_value = "crossvs-sim-demo")]
    out: PathBuf,
    /// Skip the PNG plots.
    #[arg(long)]
    no_plots: bool,
}

/// Runs `crossvs-sim demo`.
pub fn main(args: Args) -> anyhow::Result<()> {
    println!(
        "crossvs demo: a quadcopter (4-DOF, 1 px keypoint noise) servos from the side of a large \
         SUV to the front view given on a compact sedan."
    );
    let (r, w) = run_scenario_text(
        DEMO_SCENARIO,
        "built-in demo scenario",
        "demo_side_to_front",
        Path::new("."),
        &args.out,
        !args.no_plots,
    )?;
    print_summary(&r, &w);
    Ok(())
}
