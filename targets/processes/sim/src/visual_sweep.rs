//! The visual sweep: the paper's cases over the built-in cars, each trial flown twice on
//! the same scenario and seed, once from projected keypoints (in process, real viewing
//! conditions) and once from pixels (the multi-process visual loop: rendered frames,
//! `crossvs-perception` with the shipped model, the servo, the simulated vehicle).
//!
//! The runs from pixels fly in simulated time by default ([`crate::lockstep`]: every frame
//! rendered and detected before the clock moves on, so the result does not depend on the
//! machine's speed), or in real time through the multi-process demo
//! ([`PixelRun::Realtime`]). Either uses both cores, so trials run one after another.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::demo::{run_demo, DemoOptions, VisualOptions};
use crate::lockstep::{run_lockstep, LockstepOptions};
use crossvs_experiment::result::RunResult;
use crossvs_experiment::run::run;
use crossvs_experiment::sweep::{
    resolve_trial, trial_specs, write_scenario, ResultStats, Spread, SweepConfig, Transformation,
    TrialSpec,
};
use crossvs_world::cars::CarModel;
use crossvs_world::scenario::Mode;

/// How the runs from pixels are flown.
#[derive(Clone, Debug)]
pub enum PixelRun {
    /// In simulated time, one frame rendered and detected at a time ([`run_lockstep`]).
    Lockstep {
        /// The perception binary and the model.
        visual: VisualOptions,
        /// Draw each run's PNG plots.
        plots: bool,
        /// Longest wait for one frame's keypoints.
        frame_timeout: std::time::Duration,
    },
    /// In real time through the multi-process demo ([`run_demo`]); the options' scenario,
    /// folder and prefix are replaced per trial.
    Realtime(Box<DemoOptions>),
}

/// One trial flown both ways.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PairedTrial {
    /// What was run (after any retreat of the initial view).
    pub spec: TrialSpec,
    /// The trial's folder name under `trials/`.
    pub name: String,
    /// From projected keypoints, or why there is no result.
    pub projected: Result<RunResult, String>,
    /// From pixels, or why there is no result.
    pub visual: Result<RunResult, String>,
    /// Wall time of the visual run, seconds.
    pub visual_wall_s: f64,
}

/// One way of flying summarised over a group of trials.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ColumnSummary {
    /// Trials with a result.
    pub results: usize,
    /// Of those, the ones that reported Converged.
    pub converged: usize,
    /// Trials that ended within 2 % of the camera-target distance (a failed run counts as
    /// not within).
    pub within_2_percent: usize,
    /// Final position error / camera-target distance, percent.
    pub position_percent: Spread,
    /// |final yaw error|, degrees.
    pub yaw_deg: Spread,
    /// Final mean keypoint error against the ground truth, pixels.
    pub keypoint_px: Spread,
}

/// One row of the table: a case (or every case) flown both ways.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairedRow {
    /// The case; `None` for the row over every case.
    pub transformation: Option<Transformation>,
    /// Trials in the row.
    pub trials: usize,
    /// From projected keypoints.
    pub projected: ColumnSummary,
    /// From pixels.
    pub visual: ColumnSummary,
}

/// Everything a visual sweep writes to `visual_sweep.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct VisualSweepReport {
    /// The sweep's draws and the projected runs' settings.
    pub config: SweepConfig,
    /// The table.
    pub rows: Vec<PairedRow>,
    /// Every trial.
    pub trials: Vec<PairedTrial>,
}

/// The trials of a visual sweep: one noise level (the projected runs'), every built-in car
/// the target of one trial per case when `config.trials` is a multiple of the car count.
pub fn visual_trial_specs(config: &SweepConfig, car_count: usize) -> Vec<TrialSpec> {
    trial_specs(config, car_count)
        .into_iter()
        .map(|mut spec| {
            // Each car in turn is the target; the drawn source stays unless it is that car.
            spec.target = spec.index % car_count;
            if spec.source == spec.target {
                spec.source = (spec.source + 1) % car_count;
            }
            spec
        })
        .collect()
}

/// Flies one trial from projected keypoints and from pixels; the run from pixels writes
/// its files to `dir/<trial>/visual/`, the scenario both flew to `dir/<trial>/scenario.toml`.
pub fn run_paired_trial(
    config: &SweepConfig,
    spec: &TrialSpec,
    cars: &[CarModel],
    dir: &Path,
    pixels: &PixelRun,
) -> PairedTrial {
    let (spec, file, resolved) = resolve_trial(config, spec, cars);
    let name = file.name.clone();
    let dir = dir.join(&name);
    let fail = |e: &dyn std::fmt::Display| Err::<RunResult, String>(e.to_string());
    let written = write_scenario(&dir, &file);
    let (projected, visual, visual_wall_s) = match (resolved, written) {
        (Err(e), _) => (fail(&e), fail(&e), 0.0),
        (_, Err(e)) => (fail(&e), fail(&e), 0.0),
        (Ok(scenario), Ok(scenario_path)) => {
            let projected = run(&scenario).map(|o| o.result).map_err(|e| e.to_string());
            let out = dir.join("visual");
            let prefix = format!("crossvs/vsweep-{}-{name}", std::process::id());
            let started = Instant::now();
            let visual = match pixels {
                PixelRun::Lockstep {
                    visual,
                    plots,
                    frame_timeout,
                } => run_lockstep(&LockstepOptions {
                    scenario: scenario_path,
                    out,
                    prefix,
                    visual: visual.clone(),
                    plots: *plots,
                    duration_s: None,
                    rate_hz: None,
                    frame_timeout: *frame_timeout,
                })
                .map(|o| o.result),
                PixelRun::Realtime(template) => run_demo(&DemoOptions {
                    scenario: scenario_path,
                    out,
                    prefix,
                    ..(**template).clone()
                })
                .map(|o| o.result),
            };
            (
                projected,
                visual.map_err(|e| e.to_string()),
                started.elapsed().as_secs_f64(),
            )
        }
    };
    PairedTrial {
        spec,
        name,
        projected,
        visual,
        visual_wall_s,
    }
}

fn column(
    trials: &[&PairedTrial],
    pick: &dyn Fn(&PairedTrial) -> &Result<RunResult, String>,
) -> ColumnSummary {
    let ok: Vec<&RunResult> = trials
        .iter()
        .filter_map(|t| pick(t).as_ref().ok())
        .collect();
    let stats = ResultStats::of(&ok);
    ColumnSummary {
        results: ok.len(),
        converged: stats.converged,
        within_2_percent: stats.within_2_percent,
        position_percent: stats.position_percent,
        yaw_deg: stats.yaw_deg,
        keypoint_px: stats.keypoint_px,
    }
}

/// The table: one row per case and one over every case.
pub fn summarize_paired(cases: &[Transformation], trials: &[PairedTrial]) -> Vec<PairedRow> {
    let row = |transformation: Option<Transformation>| {
        let group: Vec<&PairedTrial> = trials
            .iter()
            .filter(|t| transformation.is_none_or(|c| t.spec.transformation == c))
            .collect();
        PairedRow {
            transformation,
            trials: group.len(),
            projected: column(&group, &|t| &t.projected),
            visual: column(&group, &|t| &t.visual),
        }
    };
    cases
        .iter()
        .map(|&c| row(Some(c)))
        .chain([row(None)])
        .collect()
}

/// The table as Markdown.
pub fn paired_markdown(config: &SweepConfig, pixels: &PixelRun, rows: &[PairedRow]) -> String {
    let mut s = String::new();
    let camera = match config.frame_rate_hz {
        Some(hz) => format!("{hz} Hz camera"),
        None => format!("{} Hz camera", config.tick_rate_hz),
    };
    let confidence = config.min_confidence.map_or_else(String::new, |c| {
        format!(", keypoints under confidence {c} ignored")
    });
    let how = match pixels {
        PixelRun::Lockstep { .. } => "in simulated time, every frame rendered and detected",
        PixelRun::Realtime(_) => "in real time, through the multi-process loop",
    };
    let _ = writeln!(
        s,
        "Each trial flown twice on the same scenario and seed ({} mode, seed {}, {} trials per \
         case, each built-in car the target in turn, {camera}, {} ms latency{confidence}): from projected \
         keypoints (self-occlusion, {} px noise, {:.0} % outliers, {:.0} % dropouts) and from \
         pixels (rendered frames through the shipped keypoint model, {how}). Final errors \
         against the ground-truth induced pose, median / p90 over the runs with a result; \
         \"within 2 %\" counts every trial.\n",
        match config.mode {
            Mode::SixDof => "6dof",
            Mode::FourDof => "4dof",
        },
        config.seed,
        config.trials,
        config.latency_ms,
        config.sigmas_px.first().copied().unwrap_or(0.0),
        100.0 * config.outlier_probability,
        100.0 * config.dropout_probability,
    );
    let _ = writeln!(
        s,
        "| case | keypoints | within 2 % | converged | position [% of distance] | yaw [deg] | keypoints [px] |"
    );
    let _ = writeln!(s, "|---|---|---:|---:|---:|---:|---:|");
    for r in rows {
        let case = r
            .transformation
            .map_or_else(|| "all".to_string(), |t| format!("{t:?}"));
        for (kind, c) in [("projected", &r.projected), ("pixels", &r.visual)] {
            let f = |x: &Spread, p: usize| format!("{:.p$} / {:.p$}", x.median, x.p90, p = p);
            let _ = writeln!(
                s,
                "| {case} | {kind} | {}/{} ({:.0} %) | {}/{} | {} | {} | {} |",
                c.within_2_percent,
                r.trials,
                100.0 * c.within_2_percent as f64 / r.trials.max(1) as f64,
                c.converged,
                c.results,
                f(&c.position_percent, 2),
                f(&c.yaw_deg, 2),
                f(&c.keypoint_px, 2),
            );
        }
    }
    s
}

/// Runs `specs` (from [`visual_trial_specs`], or some of them) in order;
/// `progress(done, total, last)` after each.
pub fn run_visual_sweep(
    config: &SweepConfig,
    specs: &[TrialSpec],
    cars: &[CarModel],
    out: &Path,
    pixels: &PixelRun,
    progress: &dyn Fn(usize, usize, &PairedTrial),
) -> VisualSweepReport {
    let dir: PathBuf = out.join("trials");
    let mut trials = Vec::with_capacity(specs.len());
    for spec in specs {
        let t = run_paired_trial(config, spec, cars, &dir, pixels);
        progress(trials.len() + 1, specs.len(), &t);
        trials.push(t);
    }
    VisualSweepReport {
        config: config.clone(),
        rows: summarize_paired(&config.transformations, &trials),
        trials,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_car_is_a_target_once_per_case_and_never_its_own_source() {
        let config = SweepConfig {
            trials: 10,
            sigmas_px: vec![1.0],
            transformations: vec![Transformation::SideToFront, Transformation::Large],
            ..SweepConfig::default()
        };
        let specs = visual_trial_specs(&config, 10);
        assert_eq!(specs.len(), 20);
        for case in &config.transformations {
            let mut targets: Vec<usize> = specs
                .iter()
                .filter(|s| s.transformation == *case)
                .map(|s| s.target)
                .collect();
            targets.sort_unstable();
            assert_eq!(targets, (0..10).collect::<Vec<_>>());
        }
        assert!(specs.iter().all(|s| s.source != s.target && s.source < 10));
        // the views are the sweep's draws
        let plain = trial_specs(&config, 10);
        for (a, b) in specs.iter().zip(&plain) {
            assert_eq!(
                (a.desired, a.initial, a.seed),
                (b.desired, b.initial, b.seed)
            );
        }
    }

    #[test]
    fn a_failed_run_counts_against_within_2_percent() {
        let spec = trial_specs(
            &SweepConfig {
                trials: 1,
                sigmas_px: vec![1.0],
                ..SweepConfig::default()
            },
            10,
        )
        .remove(0);
        let trial = PairedTrial {
            spec,
            name: "t".into(),
            projected: Err("no".into()),
            visual: Err("no".into()),
            visual_wall_s: 0.0,
        };
        let rows = summarize_paired(&[Transformation::Small], &[trial]);
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].trials, 1);
        assert_eq!(rows[0].visual.results, 0);
        assert_eq!(rows[0].visual.within_2_percent, 0);
        let pixels = PixelRun::Lockstep {
            visual: VisualOptions {
                perception_bin: "p".into(),
                model: "m".into(),
            },
            plots: false,
            frame_timeout: std::time::Duration::from_secs(1),
        };
        let table = paired_markdown(&SweepConfig::default(), &pixels, &rows);
        assert!(table.contains("| Small | pixels | 0/1 (0 %)"), "{table}");
        assert!(table.contains("in simulated time"), "{table}");
    }
}
