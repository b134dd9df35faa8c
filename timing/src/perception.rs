//! `perception`: latency of the keypoint model (and optional detector) through
//! perception_proc's own benchmark (`perception_proc::bench`: the real pipeline on a
//! synthetic MJPG video, per stage), with 1 and 2 ONNX Runtime intra-op threads.
//!
//! The thread counts alternate round by round (each round a fresh `bench::run` call with
//! its share of the frames), so that background load falls on both alike.

use std::path::PathBuf;

use perception_proc::bench::{self, BenchOptions, STAGES};
use perception_proc::Runtime;
use serde::Serialize;

use crate::report::{format_ratio, Section, Table};
use crate::stats::{format_ns, LatencyHistogram, Summary};

/// The paper-size model perception_proc's README benchmarks (8-stack hourglass).
pub const DEFAULT_MODEL: &str = "target/perception-bench/hourglass8.onnx";

/// Settings of the `perception` benchmark.
#[derive(Clone, Debug, Serialize)]
pub struct PerceptionConfig {
    /// Keypoint model (ONNX).
    pub model: PathBuf,
    /// Optional detector (ONNX).
    pub detector: Option<PathBuf>,
    /// Intra-op thread counts.
    pub threads: Vec<usize>,
    /// Timed frames per thread count (all rounds together).
    pub frames: usize,
    /// Untimed frames per round.
    pub warmup: usize,
    /// Rounds.
    pub rounds: u32,
    /// ONNX Runtime intra-op spinning.
    pub spinning: bool,
    /// ONNX Runtime library (default: perception_proc's search).
    pub ort_lib: Option<PathBuf>,
}

impl Default for PerceptionConfig {
    fn default() -> Self {
        Self {
            model: PathBuf::from(DEFAULT_MODEL),
            detector: None,
            threads: vec![1, 2],
            frames: 20,
            warmup: 2,
            rounds: 2,
            spinning: true,
            ort_lib: None,
        }
    }
}

/// Why the benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum PerceptionBenchError {
    /// The model file is missing.
    #[error(
        "keypoint model {0:?} not found; the paper-size benchmark model is made by \
         `target/perception-venv/bin/python perception_proc/models/make_hourglass_model.py \
         target/perception-bench/hourglass8.onnx` (see perception_proc's README), or pass --model"
    )]
    NoModel(PathBuf),
    /// ONNX Runtime could not be loaded.
    #[error("ONNX Runtime: {0}")]
    Runtime(#[from] perception_proc::RuntimeError),
    /// perception_proc's benchmark failed.
    #[error("perception benchmark: {0}")]
    Bench(#[from] bench::BenchError),
}

/// Stage histograms of one thread count.
pub struct ThreadStages {
    /// Intra-op threads.
    pub threads: usize,
    /// One histogram (ns) per entry of perception_proc's `STAGES`.
    pub stages: Vec<LatencyHistogram>,
}

/// What was measured, with the runtime's version.
pub struct PerceptionResults {
    /// ONNX Runtime version.
    pub runtime_version: String,
    /// Per thread count, in config order.
    pub rows: Vec<ThreadStages>,
}

/// Runs the benchmark.
pub fn measure(config: &PerceptionConfig) -> Result<PerceptionResults, PerceptionBenchError> {
    if !config.model.is_file() {
        return Err(PerceptionBenchError::NoModel(config.model.clone()));
    }
    let runtime = Runtime::load(config.ort_lib.as_deref())?;
    let rounds = config.rounds.max(1) as usize;
    let mut rows: Vec<ThreadStages> = config
        .threads
        .iter()
        .map(|&threads| ThreadStages {
            threads,
            stages: (0..STAGES.len()).map(|_| LatencyHistogram::new()).collect(),
        })
        .collect();
    for round in 0..rounds {
        let frames = config.frames / rounds + usize::from(round < config.frames % rounds);
        if frames == 0 {
            continue;
        }
        for row in rows.iter_mut() {
            let options = BenchOptions {
                model: config.model.clone(),
                detector: config.detector.clone(),
                threads: vec![row.threads],
                frames,
                warmup: config.warmup,
                width: 856,
                height: 480,
                service: format!(
                    "crossvs-timing/perception/{}-{}",
                    std::process::id(),
                    crate::clock::monotonic_ns()
                ),
                spinning: config.spinning,
            };
            let report = bench::run(&runtime, &options)?;
            for r in &report.results {
                for (mine, theirs) in row.stages.iter_mut().zip(&r.stages) {
                    // perception_proc records microseconds.
                    mine.merge(&LatencyHistogram::from_scaled(theirs, 1_000));
                }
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
    threads: usize,
    stages: Vec<(String, Summary)>,
}

/// Turns results into the `perception` section.
pub fn section(config: &PerceptionConfig, r: &PerceptionResults) -> Section {
    let mut s = Section::new(
        "perception",
        serde_json::to_value(config).unwrap_or(serde_json::Value::Null),
    );
    let mut t = Table::new(
        format!(
            "perception pipeline per frame ({}{}, 856x480 MJPG, ONNX Runtime {} CPU, spinning \
             {}), {} timed frames per thread count in {} interleaved rounds",
            config.model.display(),
            config
                .detector
                .as_ref()
                .map(|d| format!(" + detector {}", d.display()))
                .unwrap_or_default(),
            r.runtime_version,
            if config.spinning { "on" } else { "off" },
            config.frames,
            config.rounds
        ),
        &["threads", "stage", "p50", "p99", "max"],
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
                row.threads.to_string(),
                (*name).to_string(),
                format_ns(sum.p50_ns),
                format_ns(sum.p99_ns),
                format_ns(sum.max_ns),
            ]);
            stages.push(((*name).to_string(), sum));
        }
        json.push(RowJson {
            threads: row.threads,
            stages,
        });
    }
    s.tables.push(t);
    let inference = |threads: usize| {
        r.rows
            .iter()
            .find(|x| x.threads == threads)
            .and_then(|x| x.stages.get(3))
            .map(|h| h.summary().p50_ns)
    };
    if let (Some(one), Some(two)) = (inference(1), inference(2)) {
        let mut rt = Table::new("inference p50, 1 thread / 2 threads (same run)", &["ratio"]);
        rt.push(vec![format_ratio(one as f64 / two.max(1) as f64)]);
        s.tables.push(rt);
    }
    s.notes.push(
        "the benchmark models carry random weights (perception_proc ships none): the figures \
         are the cost of the network's size, not of a trained model's accuracy"
            .into(),
    );
    s.results = serde_json::json!({ "runtime_version": r.runtime_version, "rows": json });
    s
}
