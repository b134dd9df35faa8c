//! `crossvs-sim sweep`: the Figure 8 experiment (final errors against keypoint noise).

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use crossvs_experiment::plots::{plot_sweep, SweepCurve};
use crossvs_experiment::sweep::{
    run_trials, summarize, to_markdown, trial_specs, SweepConfig, SweepReport, SweepRow,
    Transformation,
};
use crossvs_world::cars::builtin_cars;
use crossvs_world::scenario::Mode;

/// Arguments of `crossvs-sim sweep`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Output folder: table.md, sweep.json, sweep.png.
    #[arg(long)]
    out: PathBuf,
    /// Trials per transformation class and noise level.
    #[arg(long, default_value_t = 20)]
    trials: usize,
    /// Noise levels, pixels, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "0.5,1,2,3,4,5")]
    sigmas: Vec<f64>,
    /// Seed of every draw.
    #[arg(long, default_value_t = 8)]
    seed: u64,
    /// `6dof` or `4dof`.
    #[arg(long, default_value = "4dof", value_parser = parse_mode)]
    mode: Mode,
    /// Quadcopter velocity time constant, seconds (4dof).
    #[arg(long, default_value_t = 0.3)]
    time_constant: f64,
    /// Sideways move of the servo's stereo initialisation, metres (default: the servo's).
    #[arg(long)]
    stereo_baseline: Option<f64>,
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Longest run, seconds.
    #[arg(long, default_value_t = 60.0)]
    duration: f64,
    /// Skip the PNG plot.
    #[arg(long)]
    no_plots: bool,
    /// Transformation classes, comma separated: small, large (Figure 8), side-front,
    /// side-back, quarter, front-back (the paper's cases fixed to the car's sides).
    #[arg(long, value_delimiter = ',', default_value = "small,large", value_parser = parse_case)]
    cases: Vec<Transformation>,
    /// Real viewing conditions: self-occlusion, 2 % outliers, 2 % dropouts (override the
    /// rates with --outliers and --dropouts).
    #[arg(long)]
    real_views: bool,
    /// Probability that a reported keypoint is an outlier (default 0.02 with --real-views).
    #[arg(long)]
    outliers: Option<f64>,
    /// Probability that a visible keypoint is not reported (default 0.02 with --real-views).
    #[arg(long)]
    dropouts: Option<f64>,
    /// Also write every trial's result.json, timeseries.csv and scenario.toml under
    /// OUT/trials/.
    #[arg(long)]
    keep_runs: bool,
}

fn parse_mode(s: &str) -> Result<Mode, String> {
    match s {
        "6dof" => Ok(Mode::SixDof),
        "4dof" => Ok(Mode::FourDof),
        other => Err(format!("unknown mode `{other}` (6dof or 4dof)")),
    }
}

/// Parses a `--cases` entry.
pub(super) fn parse_case(s: &str) -> Result<Transformation, String> {
    Transformation::parse(s).ok_or_else(|| {
        format!("unknown case `{s}` (small, large, side-front, side-back, quarter, front-back)")
    })
}

fn curves(rows: &[SweepRow], f: &dyn Fn(&SweepRow) -> (f64, f64)) -> Vec<SweepCurve> {
    let mut classes: Vec<Transformation> = rows.iter().map(|r| r.transformation).collect();
    classes.dedup();
    classes
        .iter()
        .map(|t| SweepCurve {
            name: format!("{t:?}").to_lowercase(),
            points: rows
                .iter()
                .filter(|r| r.transformation == *t)
                .map(|r| {
                    let (m, p) = f(r);
                    (r.sigma_px, m, p)
                })
                .collect(),
        })
        .filter(|c| !c.points.is_empty())
        .collect()
}

/// Runs `crossvs-sim sweep`.
pub fn main(args: Args) -> anyhow::Result<()> {
    if args.sigmas.is_empty() || args.sigmas.iter().any(|s| !(s.is_finite() && *s >= 0.0)) {
        anyhow::bail!("--sigmas: give non-negative noise levels in pixels");
    }
    if args.trials == 0 {
        anyhow::bail!("--trials must be at least 1");
    }
    let config = SweepConfig {
        sigmas_px: args.sigmas,
        trials: args.trials,
        seed: args.seed,
        mode: args.mode,
        time_constant_s: args.time_constant,
        duration_s: args.duration,
        threads: args.threads,
        stereo_baseline_m: args.stereo_baseline,
        transformations: args.cases,
        self_occlusion: args.real_views,
        outlier_probability: args
            .outliers
            .unwrap_or(if args.real_views { 0.02 } else { 0.0 }),
        dropout_probability: args
            .dropouts
            .unwrap_or(if args.real_views { 0.02 } else { 0.0 }),
        ..SweepConfig::default()
    };
    for (name, p) in [
        ("--outliers", config.outlier_probability),
        ("--dropouts", config.dropout_probability),
    ] {
        if !(0.0..=1.0).contains(&p) {
            anyhow::bail!("{name}: give a probability in [0, 1] (got {p})");
        }
    }
    let cars = builtin_cars()?;
    let specs = trial_specs(&config, cars.len());
    let started = std::time::Instant::now();
    let keep = args.keep_runs.then(|| args.out.join("trials"));
    let outcomes = run_trials(&config, &specs, &cars, keep.as_deref(), &|done, total| {
        if done % 10 == 0 || done == total {
            let elapsed = started.elapsed().as_secs_f64();
            let left = elapsed / done as f64 * (total - done) as f64;
            eprint!("\r{done}/{total} trials, {elapsed:.0} s, about {left:.0} s left ");
            let _ = std::io::stderr().flush();
        }
    });
    eprintln!(" in {:.1} s", started.elapsed().as_secs_f64());
    let rows = summarize(&config, &outcomes);
    let table = to_markdown(&config, &rows);
    println!("{table}");
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let md = args.out.join("table.md");
    std::fs::write(&md, &table).with_context(|| format!("writing {}", md.display()))?;
    let report = SweepReport {
        config: config.clone(),
        rows: rows.clone(),
        trials: outcomes,
    };
    let json = args.out.join("sweep.json");
    std::fs::write(&json, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("writing {}", json.display()))?;
    println!("table: {}\nall trials: {}", md.display(), json.display());
    if !args.no_plots {
        let panels = [
            (
                "mean keypoint error [px]",
                curves(&rows, &|r| (r.keypoint_px.median, r.keypoint_px.p90)),
            ),
            (
                "position error [% of camera-target distance]",
                curves(&rows, &|r| {
                    (r.position_percent.median, r.position_percent.p90)
                }),
            ),
            (
                "|yaw error| [deg]",
                curves(&rows, &|r| (r.yaw_deg.median, r.yaw_deg.p90)),
            ),
        ];
        let png = args.out.join("sweep.png");
        match plot_sweep(
            &png,
            "final error against keypoint noise (median solid, p90 faint)",
            &panels,
        ) {
            Ok(p) => println!("plot: {}", p.display()),
            Err(e) => println!("plot skipped: {e}"),
        }
    }
    Ok(())
}
