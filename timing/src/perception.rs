//! `perception`: latency of keypoint models (and an optional detector) through
//! perception_proc's own benchmark (`perception_proc::bench`: the real pipeline, per stage),
//! with 1 and 2 ONNX Runtime intra-op threads, side by side in one run: by default the
//! shipped model and the paper-size 8-stack hourglass.
//!
//! The frames are rendered views of held-out cars (the test split of the shipped model's
//! data set, 4-15 m, as `crossvs-sim dataset` makes them), written as PNGs into a scratch
//! folder. Each model runs in two modes: a tracked frame (one pass on the frame's box) and
//! a first frame without a detector (the letterboxed frame, then the crop of the box of its
//! keypoints: the crop finder, both passes timed together).
//!
//! Rows alternate round by round (each round a fresh `bench::run` call with its share of
//! the frames), so that background load falls on every row alike.

use std::path::{Path, PathBuf};

use crossvs_render::dataset::sample::ViewRanges;
use crossvs_render::dataset::{render_split_images, Split};
use crossvs_render::{Renderer, SUPERSAMPLING};
use firmware_core::camera::CameraIntrinsics;
use perception_proc::bench::{self, BenchOptions, STAGES};
use perception_proc::{Runtime, SourceSpec};
use serde::Serialize;

use crate::report::{format_ratio, Section, Table};
use crate::stats::{format_ns, LatencyHistogram, Summary};

/// The shipped keypoint model.
pub const SHIPPED_MODEL: &str = "perception_proc/models/car_keypoints.onnx";
/// The paper-size model perception_proc's README benchmarks (8-stack hourglass).
pub const PAPER_MODEL: &str = "target/perception-bench/hourglass8.onnx";
/// The data set seed of the shipped model's training data (its held-out cars are drawn).
pub const DATASET_SEED: u64 = 1;
/// Rendered views the benchmark cycles through.
pub const VIEWS: usize = 16;

/// Settings of the `perception` benchmark.
#[derive(Clone, Debug, Serialize)]
pub struct PerceptionConfig {
    /// Keypoint models (ONNX), each timed in both modes.
    pub models: Vec<PathBuf>,
    /// Optional detector (ONNX).
    pub detector: Option<PathBuf>,
    /// Intra-op thread counts.
    pub threads: Vec<usize>,
    /// Timed frames per row (all rounds together).
    pub frames: usize,
    /// Untimed frames per round.
    pub warmup: usize,
    /// Rounds.
    pub rounds: u32,
    /// ONNX Runtime intra-op spinning.
    pub spinning: bool,
    /// The keypoint models run the flip test (two inferences per crop), as in flight.
    pub flip_test: bool,
    /// ONNX Runtime library (default: perception_proc's search).
    pub ort_lib: Option<PathBuf>,
}

impl Default for PerceptionConfig {
    fn default() -> Self {
        Self {
            models: vec![PathBuf::from(SHIPPED_MODEL), PathBuf::from(PAPER_MODEL)],
            detector: None,
            threads: vec![1, 2],
            frames: 20,
            warmup: 2,
            rounds: 2,
            spinning: true,
            flip_test: true,
            ort_lib: None,
        }
    }
}

/// Why the benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum PerceptionBenchError {
    /// The model file is missing.
    #[error(
        "keypoint model {0:?} not found; the shipped model is {SHIPPED_MODEL} (run from the \
         repository root), the paper-size benchmark model is made by \
         `target/perception-venv/bin/python perception_proc/models/make_hourglass_model.py \
         target/perception-bench/hourglass8.onnx` (see perception_proc's README); or pass --model"
    )]
    NoModel(PathBuf),
    /// Rendering the benchmark's views failed.
    #[error("rendering the benchmark's views: {0}")]
    Render(String),
    /// ONNX Runtime could not be loaded.
    #[error("ONNX Runtime: {0}")]
    Runtime(#[from] perception_proc::RuntimeError),
    /// perception_proc's benchmark failed.
    #[error("perception benchmark: {0}")]
    Bench(#[from] bench::BenchError),
}

/// The two ways a frame is processed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// One keypoint pass on the frame's box.
    Tracked,
    /// No box yet, no detector: the letterboxed frame, then the crop of its keypoints.
    FirstFrame,
}

impl Mode {
    /// The mode in words.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Tracked => "tracked frame",
            Mode::FirstFrame => "first frame (crop finder)",
        }
    }
}

/// Stage histograms of one model, mode and thread count.
pub struct Row {
    /// Keypoint model.
    pub model: PathBuf,
    /// How each frame was processed.
    pub mode: Mode,
    /// Intra-op threads.
    pub threads: usize,
    /// One histogram (ns) per entry of perception_proc's `STAGES`.
    pub stages: Vec<LatencyHistogram>,
    /// First-frame mode: timed frames that took the second pass.
    pub two_pass_frames: usize,
    /// Timed frames.
    pub frames: usize,
}

impl Row {
    /// The median inference time (ns).
    pub fn inference_p50_ns(&self) -> u64 {
        self.stages.get(3).map_or(0, |h| h.summary().p50_ns)
    }

    /// The median time of the whole frame (ns).
    pub fn total_p50_ns(&self) -> u64 {
        self.stages.last().map_or(0, |h| h.summary().p50_ns)
    }
}

/// What was measured, with the runtime's version.
pub struct PerceptionResults {
    /// ONNX Runtime version.
    pub runtime_version: String,
    /// Per model, mode and thread count, in config order.
    pub rows: Vec<Row>,
}

/// Renders the benchmark's views (held-out cars of the shipped model's data set, 4-15 m)
/// as PNGs into `dir`.
pub fn render_views(dir: &Path, count: usize) -> Result<(), PerceptionBenchError> {
    let err = |e: &dyn std::fmt::Display| PerceptionBenchError::Render(e.to_string());
    std::fs::create_dir_all(dir).map_err(|e| err(&e))?;
    let mut renderer =
        Renderer::new(CameraIntrinsics::bebop2(), SUPERSAMPLING).map_err(|e| err(&e))?;
    let images = render_split_images(
        &mut renderer,
        DATASET_SEED,
        Split::Test,
        &ViewRanges::default(),
        count,
    )
    .map_err(|e| err(&e))?;
    for (k, image) in images.iter().enumerate() {
        image
            .frame
            .image
            .write_png(&dir.join(format!("view_{k:03}.png")))
            .map_err(|e| err(&e))?;
    }
    Ok(())
}

/// Runs the benchmark.
pub fn measure(config: &PerceptionConfig) -> Result<PerceptionResults, PerceptionBenchError> {
    if let Some(missing) = config.models.iter().find(|m| !m.is_file()) {
        return Err(PerceptionBenchError::NoModel(missing.clone()));
    }
    let runtime = Runtime::load(config.ort_lib.as_deref())?;
    let views =
        std::env::temp_dir().join(format!("crossvs-timing-perception-{}", std::process::id()));
    render_views(&views, VIEWS)?;
    let result = measure_on(config, &runtime, &views);
    let _ = std::fs::remove_dir_all(&views);
    result
}

fn measure_on(
    config: &PerceptionConfig,
    runtime: &Runtime,
    views: &Path,
) -> Result<PerceptionResults, PerceptionBenchError> {
    let rounds = config.rounds.max(1) as usize;
    let mut rows = Vec::new();
    for model in &config.models {
        for mode in [Mode::Tracked, Mode::FirstFrame] {
            for &threads in &config.threads {
                rows.push(Row {
                    model: model.clone(),
                    mode,
                    threads,
                    stages: (0..STAGES.len()).map(|_| LatencyHistogram::new()).collect(),
                    two_pass_frames: 0,
                    frames: 0,
                });
            }
        }
    }
    for round in 0..rounds {
        let frames = config.frames / rounds + usize::from(round < config.frames % rounds);
        if frames == 0 {
            continue;
        }
        for row in rows.iter_mut() {
            let options = BenchOptions {
                model: row.model.clone(),
                detector: config.detector.clone(),
                threads: vec![row.threads],
                frames,
                warmup: config.warmup,
                width: 856,
                height: 480,
                service: format!(
                    "crossvs-timing/perception/{}-{}",
                    std::process::id(),
                    crossvs_clock::monotonic_ns()
                ),
                spinning: config.spinning,
                flip_test: config.flip_test,
                source: Some(SourceSpec::Folder(views.to_path_buf())),
                still: row.mode == Mode::FirstFrame,
            };
            let report = bench::run(runtime, &options)?;
            for r in &report.results {
                for (mine, theirs) in row.stages.iter_mut().zip(&r.stages) {
                    // perception_proc records microseconds.
                    mine.merge(&LatencyHistogram::from_scaled(theirs, 1_000));
                }
                row.two_pass_frames += r.two_pass_frames;
                row.frames += frames;
            }
        }
    }
    Ok(PerceptionResults {
        runtime_version: runtime.version().to_string(),
        rows,
    })
}

#[derive(Serialize)]
struct RowJson {
    model: String,
    mode: Mode,
    threads: usize,
    two_pass_frames: usize,
    frames: usize,
    stages: Vec<(String, Summary)>,
}

fn model_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| p.display().to_string())
}

/// Turns results into the `perception` section.
pub fn section(config: &PerceptionConfig, r: &PerceptionResults) -> Section {
    let mut s = Section::new(
        "perception",
        serde_json::to_value(config).unwrap_or(serde_json::Value::Null),
    );
    let mut t = Table::new(
        format!(
            "perception pipeline per frame ({} rendered 856x480 views of held-out cars at \
             4-15 m{}, ONNX Runtime {} CPU, spinning {}, flip test {}), {} timed frames per row in {} \
             interleaved rounds",
            VIEWS,
            config
                .detector
                .as_ref()
                .map(|d| format!(", detector {}", d.display()))
                .unwrap_or_default(),
            r.runtime_version,
            if config.spinning { "on" } else { "off" },
            if config.flip_test { "on" } else { "off" },
            config.frames,
            config.rounds
        ),
        &["model", "mode", "threads", "stage", "p50", "p99", "max"],
    );
    let mut json = Vec::new();
    for row in &r.rows {
        let mut stages = Vec::new();
        for (name, h) in STAGES.iter().zip(&row.stages) {
            if *name == "detect" && config.detector.is_none() {
                continue;
            }
            let sum = h.summary();
            t.push(vec![
                model_name(&row.model),
                row.mode.name().to_string(),
                row.threads.to_string(),
                (*name).to_string(),
                format_ns(sum.p50_ns),
                format_ns(sum.p99_ns),
                format_ns(sum.max_ns),
            ]);
            stages.push(((*name).to_string(), sum));
        }
        json.push(RowJson {
            model: model_name(&row.model),
            mode: row.mode,
            threads: row.threads,
            two_pass_frames: row.two_pass_frames,
            frames: row.frames,
            stages,
        });
    }
    s.tables.push(t);

    let find = |model: &Path, mode: Mode, threads: usize| {
        r.rows
            .iter()
            .find(|x| x.model == model && x.mode == mode && x.threads == threads)
    };
    let mut threads_table = Table::new(
        "inference p50, 1 thread / 2 threads (same run)",
        &["model", "mode", "ratio"],
    );
    let mut passes = Table::new(
        "first frames that took the second pass (the first found a box)",
        &["model", "threads", "frames"],
    );
    for model in &config.models {
        for mode in [Mode::Tracked, Mode::FirstFrame] {
            if let (Some(one), Some(two)) = (find(model, mode, 1), find(model, mode, 2)) {
                threads_table.push(vec![
                    model_name(model),
                    mode.name().to_string(),
                    format_ratio(
                        one.inference_p50_ns() as f64 / two.inference_p50_ns().max(1) as f64,
                    ),
                ]);
            }
        }
        for row in r
            .rows
            .iter()
            .filter(|x| &x.model == model && x.mode == Mode::FirstFrame)
        {
            passes.push(vec![
                model_name(model),
                row.threads.to_string(),
                format!("{} of {}", row.two_pass_frames, row.frames),
            ]);
        }
    }
    s.tables.push(threads_table);
    s.tables.push(passes);
    if let [base, others @ ..] = config.models.as_slice() {
        let mut side = Table::new(
            format!(
                "whole frame p50 against {} (same run, same frames)",
                model_name(base)
            ),
            &["model", "mode", "threads", "ratio"],
        );
        for other in others {
            for mode in [Mode::Tracked, Mode::FirstFrame] {
                for &threads in &config.threads {
                    if let (Some(b), Some(o)) =
                        (find(base, mode, threads), find(other, mode, threads))
                    {
                        side.push(vec![
                            model_name(other),
                            mode.name().to_string(),
                            threads.to_string(),
                            format_ratio(o.total_p50_ns() as f64 / b.total_p50_ns().max(1) as f64),
                        ]);
                    }
                }
            }
        }
        s.tables.push(side);
    }
    s.notes.push(
        "the paper-size benchmark model carries random weights: its figures are the cost of \
         the network's size, not of a trained model's accuracy; capture is the PNG decode of \
         the rendered views"
            .into(),
    );
    s.results = serde_json::json!({ "runtime_version": r.runtime_version, "rows": json });
    s
}
