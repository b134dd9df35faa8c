//! `core`: the servo core's tick latency in closed loop, PnP against OpenCV, and bundle
//! adjustment scaling, as one section.

use serde::Serialize;

use crate::babench::{self, SizeResult};
use crate::coretick::{self, LoopError, TickHistograms, STATE_NAMES};
use crate::pnpbench::{self, PnpBenchError, Solver, SolverResult};
use crate::report::{format_ratio, Goal, Section, Table};
use crate::stats::{format_ns, LatencyHistogram, Summary};

/// Settings of the `core` benchmark.
#[derive(Clone, Debug, Serialize)]
pub struct CoreConfig {
    /// Seeds per built-in scenario for the tick latency.
    pub runs: u32,
    /// PnP problems per noise level.
    pub pnp_problems: usize,
    /// Pixel noise levels of the PnP comparison.
    pub noise_px: Vec<f64>,
    /// Problems per bundle-adjustment size.
    pub ba_repeats: u32,
    /// Seed of the PnP and bundle problems.
    pub seed: u64,
    /// Recorded flight logs (crossvs-servo MCAP) whose inputs are replayed through the
    /// core, `runs` times each.
    pub logs: Vec<std::path::PathBuf>,
}

impl Default for CoreConfig {
    fn default() -> Self {
        Self {
            runs: 3,
            pnp_problems: 2000,
            noise_px: vec![0.5, 1.0, 2.0],
            ba_repeats: 100,
            seed: 1,
            logs: Vec::new(),
        }
    }
}

/// Why the core benchmark failed.
#[derive(Debug, thiserror::Error)]
pub enum CoreBenchError {
    /// The closed loop failed.
    #[error(transparent)]
    Loop(#[from] LoopError),
    /// The PnP comparison failed.
    #[error(transparent)]
    Pnp(#[from] PnpBenchError),
    /// The car model is missing.
    #[error("car model: {0}")]
    Car(String),
}

/// Everything `core` measured.
pub struct CoreResults {
    /// Per scenario name.
    pub ticks: Vec<(String, TickHistograms)>,
    /// Every scenario's ticks together.
    pub all_ticks: LatencyHistogram,
    /// The same, slow ticks timed again on identical inputs (least of five).
    pub all_ticks_rerun: LatencyHistogram,
    /// Per noise level.
    pub pnp: Vec<(f64, Vec<SolverResult>)>,
    /// Per size.
    pub bundle: Vec<SizeResult>,
}

/// The car of the PnP and bundle problems.
pub const BENCH_CAR: &str = "sedan_compact";

/// Runs the three parts.
pub fn measure(config: &CoreConfig) -> Result<CoreResults, CoreBenchError> {
    let mut ticks = Vec::new();
    let mut all_ticks = LatencyHistogram::new();
    let mut all_ticks_rerun = LatencyHistogram::new();
    for scenario in coretick::builtin_scenarios()? {
        let h = coretick::measure_ticks(&scenario, config.runs)?;
        all_ticks.merge(&h.all);
        all_ticks_rerun.merge(&h.all_rerun);
        ticks.push((scenario.name.clone(), h));
        // The same run with the map refined by bundle adjustment on each keyframe (keyframe
        // poses from PnP), as the core did before its map moved onto odometry: the baseline
        // of the bounded tick, side by side. Not merged into `all`.
        let mut with_ba = scenario.clone();
        with_ba.servo.reconstruction.keyframes_on_odometry = false;
        let h = coretick::measure_ticks(&with_ba, config.runs)?;
        ticks.push((format!("{} (baseline: BA per keyframe)", scenario.name), h));
    }
    for path in &config.logs {
        let h = coretick::measure_log(path, config.runs)?;
        all_ticks.merge(&h.all);
        all_ticks_rerun.merge(&h.all_rerun);
        // The file and its folder: logs are usually `<run>/flight.mcap`.
        let tail: Vec<String> = path
            .components()
            .rev()
            .take(2)
            .map(|c| c.as_os_str().to_string_lossy().into_owned())
            .collect();
        let name = tail.into_iter().rev().collect::<Vec<_>>().join("/");
        ticks.push((format!("log {name}"), h));
    }
    let car = crossvs_world::cars::builtin_car(BENCH_CAR)
        .map_err(|e| CoreBenchError::Car(e.to_string()))?
        .keypoints;
    let mut pnp = Vec::new();
    for (i, &noise) in config.noise_px.iter().enumerate() {
        let problems = pnpbench::problems(&car, noise, config.pnp_problems, config.seed + i as u64);
        pnp.push((noise, pnpbench::compare(&problems)?));
    }
    let bundle = babench::scaling(
        &car,
        &babench::default_sizes(),
        config.ba_repeats,
        config.seed,
    );
    Ok(CoreResults {
        ticks,
        all_ticks,
        all_ticks_rerun,
        pnp,
        bundle,
    })
}

#[derive(Serialize)]
struct TickJson {
    scenario: String,
    runs: u32,
    converged_runs: u32,
    all: Summary,
    with_new_frame: Summary,
    without_new_frame: Summary,
    by_state: Vec<(String, Summary)>,
}

#[derive(Serialize)]
struct BundleJson {
    views: usize,
    points: usize,
    observations: u32,
    time: Summary,
    median_cost_ratio: f64,
    mean_iterations: f64,
}

fn tick_row(t: &mut Table, name: &str, h: &LatencyHistogram) {
    let s = h.summary();
    t.push(vec![
        name.to_string(),
        s.count.to_string(),
        format_ns(s.p50_ns),
        format_ns(s.p99_ns),
        format_ns(s.p999_ns),
        format_ns(s.max_ns),
    ]);
}

/// Turns results into the `core` section.
pub fn section(config: &CoreConfig, r: &CoreResults) -> Section {
    let mut s = Section::new(
        "core",
        serde_json::to_value(config).unwrap_or(serde_json::Value::Null),
    );
    // Tick latency.
    let mut t = Table::new(
        format!(
            "core tick (Servo::tick) wall time in closed loop with crossvs-sim (50 Hz ticks, \
             25 Hz keypoints), {} seeds per scenario{}",
            config.runs,
            if config.logs.is_empty() {
                String::new()
            } else {
                format!(
                    "; and on the inputs of {} recorded flight log(s), replayed {} times each",
                    config.logs.len(),
                    config.runs
                )
            }
        ),
        &["ticks", "count", "p50", "p99", "p99.9", "max"],
    );
    tick_row(
        &mut t,
        if config.logs.is_empty() {
            "all scenarios"
        } else {
            "all scenarios and logs"
        },
        &r.all_ticks,
    );
    tick_row(
        &mut t,
        "all, slow ticks retimed (least of 5 calls on identical inputs)",
        &r.all_ticks_rerun,
    );
    let mut ticks_json = Vec::new();
    for (name, h) in &r.ticks {
        tick_row(&mut t, &format!("{name}: all"), &h.all);
        tick_row(
            &mut t,
            &format!("{name}: all, slow ticks retimed"),
            &h.all_rerun,
        );
        tick_row(&mut t, &format!("{name}: with a new frame"), &h.with_frame);
        tick_row(&mut t, &format!("{name}: without"), &h.without_frame);
        for (state, hs) in STATE_NAMES.iter().zip(&h.by_state) {
            if hs.count() > 0 {
                tick_row(&mut t, &format!("{name}: {state}"), hs);
            }
        }
        ticks_json.push(TickJson {
            scenario: name.clone(),
            runs: h.runs,
            converged_runs: h.converged_runs,
            all: h.all.summary(),
            with_new_frame: h.with_frame.summary(),
            without_new_frame: h.without_frame.summary(),
            by_state: STATE_NAMES
                .iter()
                .zip(&h.by_state)
                .map(|(n, hs)| ((*n).to_string(), hs.summary()))
                .collect(),
        });
        if let Some(tick) = h.replay_diverged_at {
            s.notes.push(format!(
                "{name}: the replayed core's outputs differ from the logged ones from tick \
                 {tick} on (a log from another build): the timings are of this build's core \
                 on the logged inputs"
            ));
        }
        if h.converged_runs < h.runs {
            s.notes.push(format!(
                "{name}: {} of {} runs converged (the tick mix of the others lacks the \
                 converged phase)",
                h.converged_runs, h.runs
            ));
        }
    }
    s.tables.push(t);
    let all = r.all_ticks.summary();
    s.goals.push(Goal::new(
        "core tick p99",
        "<= 60 us",
        format_ns(all.p99_ns),
        Some(all.p99_ns <= 60_000),
    ));
    // The largest tick, retimed: a VM pauses its guest for milliseconds now and then, and
    // that pause is the machine's, not the tick's.
    let rerun = r.all_ticks_rerun.summary();
    s.goals.push(Goal::new(
        "largest core tick (slow ticks retimed)",
        "<= 150 us",
        format!(
            "{} (as first timed: {})",
            format_ns(rerun.max_ns),
            format_ns(all.max_ns)
        ),
        Some(rerun.max_ns <= 150_000),
    ));
    s.goals.push(Goal::new(
        "core tick median",
        "<= 30 us",
        format_ns(all.p50_ns),
        Some(all.p50_ns <= 30_000),
    ));

    // PnP.
    let mut pt = Table::new(
        format!(
            "PnP on identical problems ({} per noise level, 14 car keypoints, camera 4-8 m, \
             normalised coordinates), time per call and error vs ground truth",
            config.pnp_problems
        ),
        &[
            "noise",
            "solver",
            "p50",
            "p99",
            "median rot err",
            "median trans err",
            "p90 rot err",
            "failures",
        ],
    );
    let mut ratio_table = Table::new(
        "PnP speed relative to the core's solver (p50 time ratio, same problems, same run)",
        &[
            "noise",
            "OpenCV SQPNP / core",
            "OpenCV ITERATIVE / core",
            "core rot err / SQPNP rot err",
        ],
    );
    let mut pnp_json = Vec::new();
    let mut speed_ok = Some(true);
    let mut accuracy_ok = Some(true);
    let mut worst_ratio = f64::INFINITY;
    let mut worst_accuracy = 0.0f64;
    for (noise, results) in &r.pnp {
        for res in results {
            let tm = res.time.summary();
            let a = res.accuracy();
            pt.push(vec![
                format!("{noise} px"),
                res.solver.name().to_string(),
                format_ns(tm.p50_ns),
                format_ns(tm.p99_ns),
                format!("{:.3} deg", a.median_rotation_deg),
                format!("{:.2} cm", a.median_translation_cm),
                format!("{:.3} deg", a.p90_rotation_deg),
                res.failures.to_string(),
            ]);
        }
        let find = |solver: Solver| results.iter().find(|x| x.solver == solver);
        let core = find(Solver::Core);
        let sq = find(Solver::OpencvSqpnp);
        let it = find(Solver::OpencvIterative);
        let time_ratio = |other: Option<&SolverResult>| match (core, other) {
            (Some(c), Some(o)) => {
                o.time.summary().p50_ns as f64 / c.time.summary().p50_ns.max(1) as f64
            }
            _ => f64::NAN,
        };
        let r_sq = time_ratio(sq);
        let r_it = time_ratio(it);
        let acc = match (core, sq) {
            (Some(c), Some(o)) => {
                let (ca, oa) = (c.accuracy(), o.accuracy());
                (ca.median_rotation_deg / oa.median_rotation_deg)
                    .max(ca.median_translation_cm / oa.median_translation_cm)
            }
            _ => f64::NAN,
        };
        ratio_table.push(vec![
            format!("{noise} px"),
            format_ratio(r_sq),
            format_ratio(r_it),
            if acc.is_finite() {
                format!("{acc:.2}")
            } else {
                "n/a".into()
            },
        ]);
        if r_sq.is_finite() {
            worst_ratio = worst_ratio.min(r_sq);
            if r_sq < 2.0 {
                speed_ok = Some(false);
            }
        } else {
            speed_ok = None;
        }
        if acc.is_finite() {
            worst_accuracy = worst_accuracy.max(acc);
            // "Equal accuracy": median errors at most 10 % above OpenCV SQPNP's.
            if acc > 1.1 {
                accuracy_ok = Some(false);
            }
        } else {
            accuracy_ok = None;
        }
        pnp_json.push(serde_json::json!({
            "noise_px": noise,
            "solvers": results.iter().map(|x| x.to_json()).collect::<Vec<_>>(),
            "sqpnp_over_core_time_p50": r_sq,
            "iterative_over_core_time_p50": r_it,
            "core_over_sqpnp_error": acc,
        }));
    }
    s.tables.push(pt);
    s.tables.push(ratio_table);
    let met = match (speed_ok, accuracy_ok) {
        (Some(a), Some(b)) => Some(a && b),
        _ => None,
    };
    s.goals.push(Goal::new(
        "PnP vs OpenCV SQPNP at equal accuracy (every noise level)",
        ">= 2x faster, median errors <= 1.1x",
        if worst_ratio.is_finite() {
            format!(
                "{} faster (worst level), errors {:.2}x (worst)",
                format_ratio(worst_ratio),
                worst_accuracy
            )
        } else {
            "OpenCV not built in (feature `opencv`)".into()
        },
        met,
    ));

    // Bundle adjustment.
    let mut bt = Table::new(
        format!(
            "bundle adjustment, one bundle_adjust call (default config: <= 4 LM steps), first two \
             views fixed, {} problems per size",
            config.ba_repeats
        ),
        &[
            "views",
            "points",
            "observations",
            "p50",
            "p99",
            "max",
            "mean steps",
            "cost after / before",
        ],
    );
    let mut ba_json = Vec::new();
    for b in &r.bundle {
        let tm = b.time.summary();
        bt.push(vec![
            b.views.to_string(),
            b.points.to_string(),
            b.observations.to_string(),
            format_ns(tm.p50_ns),
            format_ns(tm.p99_ns),
            format_ns(tm.max_ns),
            format!("{:.1}", b.mean_iterations),
            format!("{:.3}", b.median_cost_ratio),
        ]);
        ba_json.push(BundleJson {
            views: b.views,
            points: b.points,
            observations: b.observations,
            time: tm,
            median_cost_ratio: b.median_cost_ratio,
            mean_iterations: b.mean_iterations,
        });
    }
    s.tables.push(bt);
    s.results = serde_json::json!({
        "ticks": { "all": all, "scenarios": ticks_json },
        "pnp": pnp_json,
        "bundle": ba_json,
    });
    s
}
