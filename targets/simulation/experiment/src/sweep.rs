//! The paper's Figure 8 experiment: final errors against keypoint noise, for small and
//! large desired transformations, over random cross-instance trials.
//!
//! Trials are paired: for one transformation class and trial index the cars and views are
//! the same at every noise level, only the noise differs. Every draw comes from the sweep's
//! seed, so a sweep is reproducible whatever the number of threads.

use std::fmt::Write as _;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::error::ExperimentError;
use crate::result::RunResult;
use crate::run::run;
use crossvs_world::cars::CarModel;
use crossvs_world::scenario::{
    CameraToml, Mode, ScenarioError, ScenarioFile, ServoToml, SourceToml, TargetToml, VehicleToml,
    ViewToml,
};

/// Size of the desired transformation: azimuth change between the initial and the desired
/// view.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Transformation {
    /// 10 to 30 degrees of azimuth.
    Small,
    /// 70 to 110 degrees of azimuth (side view to front or back view).
    Large,
    /// The paper's case: from a side view (azimuth 80-100 degrees either side) to a front
    /// view (within 15 degrees of the car's axis).
    SideToFront,
    /// From a side view to a back view.
    SideToBack,
    /// From a front quarter view (35-55 degrees) to the rear quarter on the same side.
    Quarter,
    /// From a front view to a back view: the straight line goes through the car.
    FrontToBack,
}

impl Transformation {
    /// Azimuth change range, degrees (relative classes only).
    pub fn azimuth_range_deg(self) -> (f64, f64) {
        match self {
            Self::Small => (10.0, 30.0),
            Self::Large => (70.0, 110.0),
            Self::SideToFront | Self::SideToBack => (65.0, 115.0),
            Self::Quarter => (60.0, 120.0),
            Self::FrontToBack => (150.0, 210.0),
        }
    }

    /// Desired azimuth w.r.t. the source and initial azimuth w.r.t. the target, degrees,
    /// for the classes fixed to the car's sides; `None` for the relative classes.
    fn absolute_azimuths(self, rng: &mut ChaCha8Rng) -> Option<(f64, f64)> {
        let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
        let near =
            |rng: &mut ChaCha8Rng, centre: f64, half: f64| centre + rng.random_range(-half..half);
        Some(match self {
            Self::Small | Self::Large => return None,
            Self::SideToFront => (near(rng, 0.0, 15.0), side * near(rng, 90.0, 10.0)),
            Self::SideToBack => (near(rng, 180.0, 15.0), side * near(rng, 90.0, 10.0)),
            Self::Quarter => (side * near(rng, 135.0, 10.0), side * near(rng, 45.0, 10.0)),
            Self::FrontToBack => (near(rng, 180.0, 15.0), near(rng, 0.0, 15.0)),
        })
    }

    /// Parses a class name as the CLI writes it (`small`, `side-front`, ...).
    pub fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "small" => Self::Small,
            "large" => Self::Large,
            "side-front" => Self::SideToFront,
            "side-back" => Self::SideToBack,
            "quarter" => Self::Quarter,
            "front-back" => Self::FrontToBack,
            _ => return None,
        })
    }
}

/// What a sweep runs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepConfig {
    /// Noise levels, pixels.
    pub sigmas_px: Vec<f64>,
    /// Transformation classes.
    pub transformations: Vec<Transformation>,
    /// Trials per (class, noise level).
    pub trials: usize,
    /// Seed of every draw.
    pub seed: u64,
    /// 6dof or 4dof.
    pub mode: Mode,
    /// Quadcopter velocity time constant, seconds (4dof).
    pub time_constant_s: f64,
    /// Longest run, seconds.
    pub duration_s: f64,
    /// Servoing on after the first Converged before the errors are taken, seconds.
    pub settle_s: f64,
    /// Servo ticks per second.
    pub tick_rate_hz: f64,
    /// PBVS gain, 1/s.
    pub gain: f64,
    /// Linear speed limit, m/s.
    pub max_linear_m_s: f64,
    /// Angular speed limit, rad/s.
    pub max_angular_rad_s: f64,
    /// Sideways move of the stereo initialisation, metres (None: the servo's default).
    pub stereo_baseline_m: Option<f64>,
    /// Worker threads.
    pub threads: usize,
    /// The keypoint camera hides keypoints facing away (as a real view does).
    #[serde(default)]
    pub self_occlusion: bool,
    /// Probability that a reported keypoint is an outlier.
    #[serde(default)]
    pub outlier_probability: f64,
    /// Probability that a visible keypoint is not reported.
    #[serde(default)]
    pub dropout_probability: f64,
    /// Camera frames per second (None: one per servo tick).
    #[serde(default)]
    pub frame_rate_hz: Option<f64>,
    /// Capture-to-publish latency of the keypoints, milliseconds.
    #[serde(default)]
    pub latency_ms: f64,
    /// The servo ignores keypoints below this confidence (None: the servo's default).
    #[serde(default)]
    pub min_confidence: Option<f32>,
    /// Fewest usable keypoints the servo acts on (None: the servo's default).
    #[serde(default)]
    pub min_keypoints: Option<u32>,
}

impl Default for SweepConfig {
    fn default() -> Self {
        Self {
            sigmas_px: vec![0.5, 1.0, 2.0, 3.0, 4.0, 5.0],
            transformations: vec![Transformation::Small, Transformation::Large],
            trials: 20,
            seed: 8,
            mode: Mode::FourDof,
            time_constant_s: 0.3,
            duration_s: 60.0,
            settle_s: 5.0,
            tick_rate_hz: 30.0,
            gain: 0.3,
            max_linear_m_s: 3.5,
            max_angular_rad_s: 0.6,
            stereo_baseline_m: None,
            threads: 2,
            self_occlusion: false,
            outlier_probability: 0.0,
            dropout_probability: 0.0,
            frame_rate_hz: None,
            latency_ms: 0.0,
            min_confidence: None,
            min_keypoints: None,
        }
    }
}

/// One trial's geometry and noise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrialSpec {
    /// Transformation class.
    pub transformation: Transformation,
    /// Trial index within the class.
    pub index: usize,
    /// Noise, pixels.
    pub sigma_px: f64,
    /// Source car (index into the car list).
    pub source: usize,
    /// Target car (index into the car list).
    pub target: usize,
    /// Target heading in the world, degrees.
    pub target_yaw_deg: f64,
    /// Desired view w.r.t. the source: azimuth, elevation (degrees), distance (m).
    pub desired: [f64; 3],
    /// Initial view w.r.t. the target: azimuth, elevation (degrees), distance (m).
    pub initial: [f64; 3],
    /// Seed of the run's noise.
    pub seed: u64,
    /// The initial distance as drawn, metres (`initial[2]` is larger when the drawn view
    /// showed the target too little).
    #[serde(default)]
    pub drawn_initial_distance_m: Option<f64>,
}

impl TrialSpec {
    /// The initial distance as drawn, before any retreat, metres.
    pub fn drawn_initial_distance_m(&self) -> f64 {
        self.drawn_initial_distance_m.unwrap_or(self.initial[2])
    }
}

/// The trials of a sweep, in a fixed order (class, noise level, index).
pub fn trial_specs(config: &SweepConfig, car_count: usize) -> Vec<TrialSpec> {
    let mut out = Vec::new();
    for (ci, &transformation) in config.transformations.iter().enumerate() {
        // Geometry per (class, index), shared by every noise level.
        let geometry: Vec<_> = (0..config.trials)
            .map(|index| {
                let mut rng = ChaCha8Rng::seed_from_u64(
                    config.seed
                        ^ (0x9E37_79B9_7F4A_7C15u64
                            .wrapping_mul(1 + ci as u64 * 1000 + index as u64)),
                );
                let source = rng.random_range(0..car_count);
                let mut target = rng.random_range(0..car_count - 1);
                if target >= source {
                    target += 1;
                }
                let desired_az = rng.random_range(-180.0..180.0);
                let desired_el: f64 = rng.random_range(5.0..20.0);
                let desired_d = rng.random_range(5.0..8.0);
                let (lo, hi) = transformation.azimuth_range_deg();
                let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
                let relative_az = desired_az + sign * rng.random_range(lo..hi);
                let (desired_az, initial_az) = transformation
                    .absolute_azimuths(&mut rng)
                    .unwrap_or((desired_az, relative_az));
                let initial_el = (desired_el + rng.random_range(-5.0..5.0f64)).max(3.0);
                let initial_d = rng.random_range(5.0..9.0);
                let target_yaw = rng.random_range(-180.0..180.0);
                (
                    source,
                    target,
                    target_yaw,
                    [desired_az, desired_el, desired_d],
                    [initial_az, initial_el, initial_d],
                )
            })
            .collect();
        for (si, &sigma) in config.sigmas_px.iter().enumerate() {
            for (index, g) in geometry.iter().enumerate() {
                out.push(TrialSpec {
                    transformation,
                    index,
                    sigma_px: sigma,
                    source: g.0,
                    target: g.1,
                    target_yaw_deg: g.2,
                    desired: g.3,
                    initial: g.4,
                    seed: config
                        .seed
                        .wrapping_mul(1_000_003)
                        .wrapping_add((ci * 1_000_000 + si * 10_000 + index) as u64),
                    drawn_initial_distance_m: Some(g.4[2]),
                });
            }
        }
    }
    out
}

/// A trial's name (its scenario's `name`, its folder under `trials/`), e.g.
/// `sidetofront-3-sigma1`.
pub fn trial_name(spec: &TrialSpec) -> String {
    format!(
        "{:?}-{}-sigma{}",
        spec.transformation, spec.index, spec.sigma_px
    )
    .to_lowercase()
}

/// The scenario of one trial.
pub fn trial_scenario(config: &SweepConfig, spec: &TrialSpec, cars: &[CarModel]) -> ScenarioFile {
    ScenarioFile {
        name: trial_name(spec),
        seed: spec.seed,
        mode: config.mode,
        tick_rate_hz: config.tick_rate_hz,
        duration_s: config.duration_s,
        stop_on_converged: true,
        settle_after_converged_s: config.settle_s,
        source: SourceToml {
            car: cars[spec.source].name.clone(),
        },
        target: TargetToml {
            car: cars[spec.target].name.clone(),
            position_m: [0.0; 3],
            yaw_deg: spec.target_yaw_deg,
        },
        desired: ViewToml::spherical(spec.desired[0], spec.desired[1], spec.desired[2]),
        initial: ViewToml::spherical(spec.initial[0], spec.initial[1], spec.initial[2]),
        camera: CameraToml {
            noise_px: spec.sigma_px,
            self_occlusion: config.self_occlusion,
            outlier_probability: config.outlier_probability,
            dropout_probability: config.dropout_probability,
            frame_rate_hz: config.frame_rate_hz,
            latency_ms: config.latency_ms,
            ..CameraToml::default()
        },
        servo: ServoToml {
            gain: Some(config.gain),
            max_linear_m_s: Some(config.max_linear_m_s),
            max_angular_rad_s: Some(config.max_angular_rad_s),
            stereo_baseline_m: config.stereo_baseline_m,
            min_confidence: config.min_confidence,
            min_keypoints: config.min_keypoints,
            ..ServoToml::default()
        },
        vehicle: VehicleToml {
            time_constant_s: config.time_constant_s,
            ..VehicleToml::default()
        },
        disturbances: Vec::new(),
    }
}

/// Most times a drawn initial view is moved back when it shows the target too little.
const VIEW_RETREATS: usize = 4;
/// Distance added per retreat, metres.
const VIEW_RETREAT_M: f64 = 1.0;

/// The trial's scenario, resolved. A drawn initial view that shows fewer keypoints than the
/// servo needs (close up, the image cuts the car; self-occlusion hides the far side) is
/// moved [`VIEW_RETREAT_M`] further from the car, up to [`VIEW_RETREATS`] times; the spec
/// returned is the one run.
pub fn resolve_trial(
    config: &SweepConfig,
    spec: &TrialSpec,
    cars: &[CarModel],
) -> (
    TrialSpec,
    ScenarioFile,
    Result<crossvs_world::scenario::Scenario, ScenarioError>,
) {
    let mut spec = spec.clone();
    loop {
        let file = trial_scenario(config, &spec, cars);
        let resolved = file.resolve_with_cars(cars[spec.source].clone(), cars[spec.target].clone());
        let retreats =
            ((spec.initial[2] - spec.drawn_initial_distance_m()) / VIEW_RETREAT_M).round() as usize;
        match &resolved {
            Err(e) if e.field_name() == Some("initial") && retreats < VIEW_RETREATS => {
                spec.initial[2] += VIEW_RETREAT_M;
            }
            _ => return (spec, file, resolved),
        }
    }
}

/// Writes a trial's scenario to `dir/scenario.toml` (creating `dir`), the file that
/// `crossvs-sim run` flies again; returns its path.
pub fn write_scenario(
    dir: &std::path::Path,
    file: &ScenarioFile,
) -> Result<std::path::PathBuf, ExperimentError> {
    let path = dir.join("scenario.toml");
    let io = |source| ExperimentError::Io {
        path: path.clone(),
        source,
    };
    std::fs::create_dir_all(dir).map_err(io)?;
    let text = toml::to_string(file)
        .map_err(|e| io(std::io::Error::new(std::io::ErrorKind::InvalidData, e)))?;
    std::fs::write(&path, text).map_err(io)?;
    Ok(path)
}

/// Why a trial produced no result.
#[derive(Debug, thiserror::Error)]
pub enum TrialError {
    /// The drawn scenario is invalid.
    #[error("{0}")]
    Scenario(#[from] ScenarioError),
    /// The run failed.
    #[error("{0}")]
    Run(#[from] ExperimentError),
}

/// One trial's outcome.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrialOutcome {
    /// What was run.
    pub spec: TrialSpec,
    /// The result, or why there is none.
    pub result: Result<RunResult, String>,
}

/// Runs trials on `threads` worker threads; outcomes in the order of `specs`.
///
/// With `keep_runs`, each trial's result, time series and scenario (TOML) go to
/// `keep_runs/<trial name>/`.
pub fn run_trials(
    config: &SweepConfig,
    specs: &[TrialSpec],
    cars: &[CarModel],
    keep_runs: Option<&std::path::Path>,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Vec<TrialOutcome> {
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let slots: Mutex<Vec<Option<TrialOutcome>>> = Mutex::new(vec![None; specs.len()]);
    let threads = config.threads.clamp(1, 64);
    std::thread::scope(|scope| {
        for _ in 0..threads {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(spec) = specs.get(i) else { break };
                let (spec, file, resolved) = resolve_trial(config, spec, cars);
                let spec = &spec;
                let result = resolved
                    .map_err(TrialError::from)
                    .and_then(|s| run(&s).map_err(TrialError::from))
                    .and_then(|o| {
                        if let Some(dir) = keep_runs {
                            let dir = dir.join(&file.name);
                            crate::output::write_run(&dir, &o, false)?;
                            write_scenario(&dir, &file)?;
                        }
                        Ok(o.result)
                    })
                    .map_err(|e| e.to_string());
                let outcome = TrialOutcome {
                    spec: spec.clone(),
                    result,
                };
                if let Ok(mut s) = slots.lock() {
                    s[i] = Some(outcome);
                }
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, specs.len());
            });
        }
    });
    slots
        .into_inner()
        .unwrap_or_default()
        .into_iter()
        .flatten()
        .collect()
}

/// Median and 90th percentile.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    /// Median.
    pub median: f64,
    /// 90th percentile (nearest rank).
    pub p90: f64,
}

/// Median and p90 of finite values (NaN when there are none).
pub fn spread(values: &[f64]) -> Spread {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return Spread {
            median: f64::NAN,
            p90: f64::NAN,
        };
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    let median = if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    };
    let rank = ((0.9 * n as f64).ceil() as usize).clamp(1, n);
    Spread {
        median,
        p90: v[rank - 1],
    }
}

/// One row of the table: a class at a noise level.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepRow {
    /// Transformation class.
    pub transformation: Transformation,
    /// Noise, pixels.
    pub sigma_px: f64,
    /// Trials run.
    pub trials: usize,
    /// Trials that reported Converged.
    pub converged: usize,
    /// Trials without a result.
    pub failed: usize,
    /// Final mean keypoint error, pixels.
    pub keypoint_px: Spread,
    /// Final position error, metres.
    pub position_m: Spread,
    /// Final position error / camera-target distance, percent.
    pub position_percent: Spread,
    /// |final yaw error|, degrees.
    pub yaw_deg: Spread,
    /// Final rotation error, degrees.
    pub rotation_deg: Spread,
    /// Trials that ended within 2 % of the camera-target distance.
    #[serde(default)]
    pub within_2_percent: usize,
    /// Of those, the trials whose servo reported Converged.
    #[serde(default)]
    pub converged_within_2_percent: usize,
    /// Smallest closest approach of the camera to the car's centre over the trials, metres.
    #[serde(default)]
    pub closest_approach_m: f64,
    /// Smallest closest approach minus the servo's standoff radius over the trials, metres
    /// (negative: a camera came inside the disc it keeps out of).
    #[serde(default)]
    pub standoff_clearance_m: f64,
}

/// Counts and spreads over the results of a group of trials.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ResultStats {
    /// Results that reported Converged.
    pub converged: usize,
    /// Results that ended within 2 % of the camera-target distance.
    pub within_2_percent: usize,
    /// Of those, the ones that reported Converged.
    pub converged_within_2_percent: usize,
    /// Final mean keypoint error, pixels.
    pub keypoint_px: Spread,
    /// Final position error, metres.
    pub position_m: Spread,
    /// Final position error / camera-target distance, percent.
    pub position_percent: Spread,
    /// |final yaw error|, degrees.
    pub yaw_deg: Spread,
    /// Final rotation error, degrees.
    pub rotation_deg: Spread,
    /// Smallest closest approach of the camera to the car's centre, metres.
    pub closest_approach_m: f64,
    /// Smallest closest approach minus the servo's standoff radius, metres.
    pub standoff_clearance_m: f64,
}

impl ResultStats {
    /// The statistics of `results`.
    pub fn of(results: &[&RunResult]) -> Self {
        let col = |f: &dyn Fn(&RunResult) -> f64| {
            spread(&results.iter().map(|r| f(r)).collect::<Vec<_>>())
        };
        let within = |r: &&&RunResult| r.final_relative_position_error <= 0.02;
        Self {
            converged: results.iter().filter(|r| r.converged).count(),
            within_2_percent: results.iter().filter(within).count(),
            converged_within_2_percent: results.iter().filter(|r| within(r) && r.converged).count(),
            keypoint_px: col(&|r| r.final_keypoint_error_px),
            position_m: col(&|r| r.final_position_error_m),
            position_percent: col(&|r| 100.0 * r.final_relative_position_error),
            yaw_deg: col(&|r| r.final_yaw_error_deg.abs()),
            rotation_deg: col(&|r| r.final_rotation_error_deg),
            closest_approach_m: results
                .iter()
                .map(|r| r.closest_approach_m)
                .fold(f64::INFINITY, f64::min),
            standoff_clearance_m: results
                .iter()
                .filter_map(|r| r.standoff_radius_m.map(|s| r.closest_approach_m - s))
                .fold(f64::INFINITY, f64::min),
        }
    }
}

/// The table: one row per (class, noise level), over every trial with a result (converged
/// or not).
pub fn summarize(config: &SweepConfig, outcomes: &[TrialOutcome]) -> Vec<SweepRow> {
    let mut rows = Vec::new();
    for &t in &config.transformations {
        for &sigma in &config.sigmas_px {
            let group: Vec<&TrialOutcome> = outcomes
                .iter()
                .filter(|o| o.spec.transformation == t && o.spec.sigma_px == sigma)
                .collect();
            let ok: Vec<&RunResult> = group
                .iter()
                .filter_map(|o| o.result.as_ref().ok())
                .collect();
            let stats = ResultStats::of(&ok);
            rows.push(SweepRow {
                transformation: t,
                sigma_px: sigma,
                trials: group.len(),
                converged: stats.converged,
                failed: group.len() - ok.len(),
                keypoint_px: stats.keypoint_px,
                position_m: stats.position_m,
                position_percent: stats.position_percent,
                yaw_deg: stats.yaw_deg,
                rotation_deg: stats.rotation_deg,
                within_2_percent: stats.within_2_percent,
                converged_within_2_percent: stats.converged_within_2_percent,
                closest_approach_m: stats.closest_approach_m,
                standoff_clearance_m: stats.standoff_clearance_m,
            });
        }
    }
    rows
}

/// The table as Markdown.
pub fn to_markdown(config: &SweepConfig, rows: &[SweepRow]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Final errors against the ground-truth induced pose, {} mode, {} trials per row (seed {}); \
         median / p90 over all trials, converged or not.\n",
        match config.mode {
            Mode::SixDof => "6dof",
            Mode::FourDof => "4dof",
        },
        config.trials,
        config.seed
    );
    let _ = writeln!(
        s,
        "| transformation | sigma [px] | converged | within 2 % | converged of those | keypoints [px] | position [m] | position [% of distance] | yaw [deg] | rotation [deg] | closest approach [m] | standoff clearance [m] |"
    );
    let _ = writeln!(
        s,
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    for r in rows {
        let f = |x: &Spread, p: usize| format!("{:.p$} / {:.p$}", x.median, x.p90, p = p);
        let _ = writeln!(
            s,
            "| {:?} | {} | {}/{}{} | {}/{} | {}/{} | {} | {} | {} | {} | {} | {:.2} | {:.2} |",
            r.transformation,
            r.sigma_px,
            r.converged,
            r.trials,
            if r.failed > 0 {
                format!(" ({} failed)", r.failed)
            } else {
                String::new()
            },
            r.within_2_percent,
            r.trials,
            r.converged_within_2_percent,
            r.within_2_percent,
            f(&r.keypoint_px, 2),
            f(&r.position_m, 3),
            f(&r.position_percent, 2),
            f(&r.yaw_deg, 2),
            f(&r.rotation_deg, 2),
            r.closest_approach_m,
            r.standoff_clearance_m
        );
    }
    s
}

/// Everything a sweep writes to `sweep.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SweepReport {
    /// The configuration.
    pub config: SweepConfig,
    /// The table.
    pub rows: Vec<SweepRow>,
    /// Every trial.
    pub trials: Vec<TrialOutcome>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_is_median_and_nearest_rank_p90() {
        let v: Vec<f64> = (1..=10).map(f64::from).collect();
        let s = spread(&v);
        assert_eq!(s.median, 5.5);
        assert_eq!(s.p90, 9.0);
        let s = spread(&[3.0, f64::NAN, 1.0, 2.0]);
        assert_eq!(s.median, 2.0);
        assert_eq!(s.p90, 3.0);
        assert!(spread(&[]).median.is_nan());
    }

    #[test]
    fn trials_are_paired_across_noise_and_respect_the_classes() {
        let config = SweepConfig {
            trials: 20,
            ..SweepConfig::default()
        };
        let specs = trial_specs(&config, 10);
        assert_eq!(specs.len(), 2 * 6 * 20);
        for s in &specs {
            assert_ne!(s.source, s.target);
            let d = (s.initial[0] - s.desired[0]).abs();
            let (lo, hi) = s.transformation.azimuth_range_deg();
            assert!(d >= lo && d <= hi, "{d}");
            let twin = specs
                .iter()
                .find(|o| {
                    o.transformation == s.transformation && o.index == s.index && o.sigma_px == 0.5
                })
                .unwrap();
            assert_eq!(
                (twin.source, twin.target, twin.desired, twin.initial),
                (s.source, s.target, s.desired, s.initial)
            );
        }
        assert_eq!(specs, trial_specs(&config, 10));
        // not all the same pair
        let pairs: std::collections::BTreeSet<_> =
            specs.iter().map(|s| (s.source, s.target)).collect();
        assert!(pairs.len() > 10);
    }
}
