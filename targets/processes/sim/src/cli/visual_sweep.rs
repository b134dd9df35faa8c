//! `crossvs-sim visual-sweep`: the paper's cases flown from projected keypoints and from
//! pixels on the same scenarios and seeds, one table.

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use crossvs_experiment::sweep::{trial_name, SweepConfig, Transformation, TrialSpec};
use crossvs_sim::demo::{in_repository, DemoOptions, VisualOptions, MODEL};
use crossvs_sim::visual_sweep::{
    paired_markdown, run_visual_sweep, visual_trial_specs, PairedTrial, PixelRun,
};
use crossvs_world::cars::builtin_cars;

/// Arguments of `crossvs-sim visual-sweep`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Output folder: table.md, visual_sweep.json, trials/<name>/ (scenario.toml, and
    /// visual/ with the run's flight log, video and Figure 10).
    #[arg(long)]
    out: PathBuf,
    /// Trials per case (10: each built-in car the target once).
    #[arg(long, default_value_t = 10)]
    trials: usize,
    /// Cases, comma separated (side-front, side-back, large, small, quarter, front-back).
    #[arg(long, value_delimiter = ',', default_value = "side-front,side-back,large",
          value_parser = super::sweep::parse_case)]
    cases: Vec<Transformation>,
    /// Seed of every draw.
    #[arg(long, default_value_t = 8)]
    seed: u64,
    /// Longest run, seconds (simulated, or wall-clock with --realtime).
    #[arg(long, default_value_t = 60.0)]
    duration: f64,
    /// Camera frames per second, both ways of flying.
    #[arg(long, default_value_t = 15.0)]
    frame_rate_hz: f64,
    /// Capture-to-publish latency of the keypoints, milliseconds, both ways of flying
    /// (with --realtime, perception's own time comes on top).
    #[arg(long, default_value_t = 100.0)]
    latency_ms: f64,
    /// The servo ignores keypoints below this confidence, both ways of flying (default:
    /// the servo's 0.3; the network's calibrated visibility threshold, 0.2, lets in more
    /// keypoints, and less accurate ones: 5 of the first 11 trials within 2 % against 7).
    #[arg(long)]
    min_confidence: Option<f32>,
    /// Fewest usable keypoints the servo acts on, both ways of flying (default: the servo's
    /// 6; the README's "Servoing from pixels" says what 5 does to the trials that never
    /// start at 6).
    #[arg(long, value_parser = clap::value_parser!(u32).range(4..=14))]
    min_keypoints: Option<u32>,
    /// Fly only these trials, comma separated, by their folder names under trials/ (e.g.
    /// `sidetofront-3-sigma1`): the draws stay those of the whole sweep.
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
    /// Fly the runs from pixels in real time through the multi-process demo (frames,
    /// perception and servo as processes on the wall clock: the result then depends on
    /// this machine's speed) instead of in simulated time.
    #[arg(long)]
    realtime: bool,
    /// Longest wait for one frame's keypoints in simulated time, seconds.
    #[arg(long, default_value_t = 10.0)]
    frame_timeout_s: f64,
    /// Servoing on after the first Converged before the errors are taken, seconds.
    #[arg(long, default_value_t = 3.0)]
    settle: f64,
    /// Keypoint noise of the projected runs, pixels.
    #[arg(long, default_value_t = 1.0)]
    sigma: f64,
    /// The keypoint model (default: perception_proc/models/car_keypoints.onnx in the
    /// repository).
    #[arg(long)]
    model: Option<PathBuf>,
    /// The crossvs-perception binary (default: next to this one).
    #[arg(long)]
    perception_bin: Option<PathBuf>,
    /// The crossvs-servo binary (default: next to this one).
    #[arg(long)]
    servo_bin: Option<PathBuf>,
    /// Draw each visual run's PNG plots.
    #[arg(long)]
    plots: bool,
}

/// Runs `crossvs-sim visual-sweep`.
pub fn main(args: Args) -> anyhow::Result<()> {
    if args.trials == 0 {
        anyhow::bail!("--trials must be at least 1");
    }
    if !(args.sigma.is_finite() && args.sigma >= 0.0) {
        anyhow::bail!("--sigma: give a non-negative noise level in pixels");
    }
    if !(args.frame_rate_hz.is_finite() && args.frame_rate_hz > 0.0) {
        anyhow::bail!("--frame-rate-hz: give a positive rate");
    }
    if !(args.latency_ms.is_finite() && args.latency_ms >= 0.0) {
        anyhow::bail!("--latency-ms: give a non-negative latency");
    }
    if args
        .min_confidence
        .is_some_and(|c| !(0.0..=1.0).contains(&c))
    {
        anyhow::bail!("--min-confidence: give a confidence in [0, 1]");
    }
    if !(args.frame_timeout_s.is_finite() && args.frame_timeout_s > 0.0) {
        anyhow::bail!("--frame-timeout-s: give a positive time");
    }
    crossvs_servo::signals::install().context("installing the SIGINT/SIGTERM handler")?;
    let me = std::env::current_exe().context("locating this binary")?;
    let dir = me.parent().map(PathBuf::from).unwrap_or_default();
    let config = SweepConfig {
        sigmas_px: vec![args.sigma],
        transformations: args.cases,
        trials: args.trials,
        seed: args.seed,
        duration_s: args.duration,
        settle_s: args.settle,
        threads: 1,
        self_occlusion: true,
        outlier_probability: 0.02,
        dropout_probability: 0.02,
        frame_rate_hz: Some(args.frame_rate_hz),
        latency_ms: args.latency_ms,
        min_confidence: args.min_confidence,
        min_keypoints: args.min_keypoints,
        ..SweepConfig::default()
    };
    let visual = VisualOptions {
        perception_bin: args
            .perception_bin
            .unwrap_or_else(|| dir.join("crossvs-perception")),
        model: args.model.unwrap_or_else(|| in_repository(MODEL, &dir)),
    };
    let template = DemoOptions {
        plots: args.plots,
        restart_after_s: 0.0,
        // each visual run's live status, between the trials' lines
        progress: true,
        visual: Some(visual.clone()),
        ..DemoOptions::new(
            PathBuf::new(),
            PathBuf::new(),
            String::new(),
            args.servo_bin.unwrap_or_else(|| dir.join("crossvs-servo")),
            me.clone(),
        )
    };
    let pixels = if args.realtime {
        PixelRun::Realtime(Box::new(template))
    } else {
        PixelRun::Lockstep {
            visual,
            plots: args.plots,
            frame_timeout: std::time::Duration::from_secs_f64(args.frame_timeout_s),
        }
    };
    let cars = builtin_cars()?;
    let specs = chosen_trials(&config, cars.len(), &args.only)?;
    let started = std::time::Instant::now();
    let progress = |done: usize, total: usize, t: &PairedTrial| {
        let show = |r: &Result<crossvs_experiment::result::RunResult, String>| match r {
            Ok(r) => format!(
                "{:.2} % {:.2} deg{}",
                100.0 * r.final_relative_position_error,
                r.final_yaw_error_deg.abs(),
                if r.converged { "" } else { " (not converged)" }
            ),
            Err(e) => format!("failed: {}", e.lines().next().unwrap_or_default()),
        };
        let elapsed = started.elapsed().as_secs_f64();
        let left = elapsed / done as f64 * (total - done) as f64;
        eprintln!(
            "{done}/{total} {}: projected {}, pixels {} ({:.0} s); {elapsed:.0} s, about {left:.0} s left",
            t.name,
            show(&t.projected),
            show(&t.visual),
            t.visual_wall_s
        );
        let _ = std::io::stderr().flush();
    };
    let report = run_visual_sweep(&config, &specs, &cars, &args.out, &pixels, &progress);
    let table = paired_markdown(&config, &pixels, &report.rows);
    println!("{table}");
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let md = args.out.join("table.md");
    std::fs::write(&md, &table).with_context(|| format!("writing {}", md.display()))?;
    let json = args.out.join("visual_sweep.json");
    std::fs::write(&json, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("writing {}", json.display()))?;
    println!("table: {}\nall trials: {}", md.display(), json.display());
    Ok(())
}

/// The sweep's trials, or those named in `only` (every name must be one of them).
fn chosen_trials(
    config: &SweepConfig,
    car_count: usize,
    only: &[String],
) -> anyhow::Result<Vec<TrialSpec>> {
    let specs = visual_trial_specs(config, car_count);
    if let Some(unknown) = only
        .iter()
        .find(|n| !specs.iter().any(|s| trial_name(s) == **n))
    {
        let names: Vec<String> = specs.iter().map(trial_name).collect();
        anyhow::bail!(
            "--only: no trial {unknown} in this sweep (its trials: {})",
            names.join(", ")
        );
    }
    Ok(specs
        .into_iter()
        .filter(|s| only.is_empty() || only.contains(&trial_name(s)))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crossvs_experiment::sweep::trial_scenario;

    fn config() -> SweepConfig {
        SweepConfig {
            sigmas_px: vec![1.0],
            transformations: vec![Transformation::SideToFront, Transformation::Large],
            trials: 10,
            ..SweepConfig::default()
        }
    }

    #[test]
    fn only_keeps_the_named_trials_with_the_whole_sweeps_draws() {
        let cars = builtin_cars().unwrap();
        let all = chosen_trials(&config(), cars.len(), &[]).unwrap();
        assert_eq!(all.len(), 20);
        let only = [
            "large-2-sigma1".to_string(),
            "sidetofront-7-sigma1".to_string(),
        ];
        let some = chosen_trials(&config(), cars.len(), &only).unwrap();
        // In the sweep's order, not the list's, and drawn exactly as in the whole sweep.
        assert_eq!(some, vec![all[7].clone(), all[12].clone()]);
    }

    #[test]
    fn only_refuses_a_name_that_is_not_in_the_sweep() {
        let cars = builtin_cars().unwrap();
        let err = chosen_trials(&config(), cars.len(), &["sidetoback-1-sigma1".to_string()])
            .unwrap_err()
            .to_string();
        assert!(err.contains("no trial sidetoback-1-sigma1"), "{err}");
        assert!(err.contains("large-9-sigma1"), "{err}");
    }

    #[test]
    fn min_keypoints_reaches_the_trials_servo_section() {
        let cars = builtin_cars().unwrap();
        let default = config();
        let five = SweepConfig {
            min_keypoints: Some(5),
            ..config()
        };
        let spec = &chosen_trials(&five, cars.len(), &[]).unwrap()[0];
        assert_eq!(
            trial_scenario(&five, spec, &cars).servo.min_keypoints,
            Some(5)
        );
        let spec = &chosen_trials(&default, cars.len(), &[]).unwrap()[0];
        assert_eq!(
            trial_scenario(&default, spec, &cars).servo.min_keypoints,
            None
        );
    }
}
