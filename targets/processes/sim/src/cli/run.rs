//! `crossvs-sim run`: one servo run from a scenario file.

use std::path::{Path, PathBuf};

use anyhow::Context;
use crossvs_experiment::output::{write_run, WrittenRun};
use crossvs_experiment::result::RunResult;
use crossvs_experiment::run::run;
use crossvs_world::scenario::ScenarioFile;

/// Arguments of `crossvs-sim run`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scenario file (TOML; format in crossvs-world's README).
    #[arg(long)]
    scenario: PathBuf,
    /// Output folder: result.json, timeseries.csv, scenario.toml and the PNG plots.
    #[arg(long)]
    out: PathBuf,
    /// Skip the PNG plots.
    #[arg(long)]
    no_plots: bool,
}

/// Runs one scenario given as TOML text (`origin` names it in errors, car paths are
/// relative to `base_dir`) and writes its outputs, the scenario included, into `out`.
pub fn run_scenario_text(
    text: &str,
    origin: &str,
    default_name: &str,
    base_dir: &Path,
    out: &Path,
    plots: bool,
) -> anyhow::Result<(RunResult, WrittenRun)> {
    let mut file = ScenarioFile::from_toml_str(text, origin)?;
    if file.name.is_empty() {
        file.name = default_name.to_string();
    }
    let s = file.resolve(base_dir)?;
    let output = run(&s)?;
    let written = write_run(out, &output, plots)?;
    let copy = out.join("scenario.toml");
    std::fs::write(&copy, text).with_context(|| format!("writing {}", copy.display()))?;
    Ok((output.result, written))
}

/// Runs one scenario file and writes its outputs into `out`.
pub fn run_scenario_file(
    scenario: &Path,
    out: &Path,
    plots: bool,
) -> anyhow::Result<(RunResult, WrittenRun)> {
    let text = std::fs::read_to_string(scenario)
        .with_context(|| format!("reading {}", scenario.display()))?;
    let name = scenario
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let base = scenario.parent().unwrap_or(Path::new("."));
    run_scenario_text(
        &text,
        &scenario.display().to_string(),
        &name,
        base,
        out,
        plots,
    )
}

/// Four significant digits, scientific for tiny values.
fn short(v: f64) -> String {
    if v != 0.0 && v.abs() < 1e-3 {
        format!("{v:.3e}")
    } else {
        format!("{v:.4}")
    }
}

/// Prints a result's headline: cars, convergence, the final errors against ground truth.
pub fn print_headline(r: &RunResult) {
    println!(
        "{} ({:?}, {} -> {}): {} after {} ticks ({:.1} s), final state {}",
        r.scenario,
        r.mode,
        r.source_car,
        r.target_car,
        if r.converged {
            "converged"
        } else {
            "NOT converged"
        },
        r.iterations,
        r.duration_s,
        r.final_state
    );
    println!(
        "  final error vs ground truth: position {} m ({} % of {:.2} m), rotation {} deg, yaw {} deg, keypoints {} px",
        short(r.final_position_error_m),
        short(100.0 * r.final_relative_position_error),
        r.camera_target_distance_m,
        short(r.final_rotation_error_deg),
        short(r.final_yaw_error_deg),
        short(r.final_keypoint_error_px)
    );
}

/// Prints a result's headline figures and where the files are.
pub fn print_summary(r: &RunResult, w: &WrittenRun) {
    print_headline(r);
    println!(
        "  view of the target: initial az {:.1} el {:.1} d {:.2} m -> achieved az {:.1} el {:.1} d {:.2} m (desired az {:.1} el {:.1} d {:.2} m)",
        r.initial_view.azimuth_deg,
        r.initial_view.elevation_deg,
        r.initial_view.distance_m,
        r.achieved_view.azimuth_deg,
        r.achieved_view.elevation_deg,
        r.achieved_view.distance_m,
        r.desired_view_target.azimuth_deg,
        r.desired_view_target.elevation_deg,
        r.desired_view_target.distance_m
    );
    println!(
        "  closest approach of the camera to the car's centre: {:.2} m (the car's footprint radius {:.2} m, the servo's standoff radius {})",
        r.closest_approach_m,
        r.target_extent_m,
        r.standoff_radius_m
            .map_or("none".to_string(), |s| format!("{s:.2} m"))
    );
    println!("  result: {}", w.result_json.display());
    println!("  time series: {}", w.timeseries_csv.display());
    for p in &w.plots {
        println!("  plot: {}", p.display());
    }
    if let Some(e) = &w.plot_error {
        println!("  plots skipped: {e}");
    }
}

/// Runs `crossvs-sim run`.
pub fn main(args: Args) -> anyhow::Result<()> {
    let (r, w) = run_scenario_file(&args.scenario, &args.out, !args.no_plots)?;
    print_summary(&r, &w);
    Ok(())
}
