//! The per-stage latency benchmark behind `crossvs-perception bench`.
//!
//! It runs the real pipeline on a source (by default a short synthetic MJPG video, a drawn
//! car-like shape moving across the frame, written into a temporary folder; or any
//! [`SourceSpec`], e.g. a folder of rendered car views), for each intra-op thread count:
//! capture (OpenCV decode of the next frame), detection (if a detector is given),
//! preprocess (crop warp + normalisation), inference, decode, publish (iceoryx2 loan + send
//! on a benchmark service). Each stage's latency goes into an HDR histogram; the report
//! gives p50, p99 and max per stage and for the whole frame.
//!
//! Two modes: every frame as a tracked frame (one keypoint pass on the frame's box), or
//! every frame as a first frame without a detector ([`Perception::process_still`]: the
//! letterboxed frame, then the crop of the box of its keypoints: the crop finder), where a
//! stage's figure is the sum of both passes.

use std::fmt;
use std::path::PathBuf;

use hdrhistogram::Histogram;
use opencv::core::{Mat, Point, Scalar, Size, Vector};
use opencv::prelude::*;
use opencv::{imgproc, videoio};

use crate::detector::{Detector, DetectorConfig};
use crate::keypoint::KeypointModel;
use crate::model::SessionOptions;
use crate::pipeline::{Perception, PipelineConfig};
use crate::publish::KeypointPublisher;
use crate::runtime::Runtime;
use crate::source::{FrameSource, SourceSpec};
use crossvs_clock::monotonic_ns;

/// What to benchmark.
#[derive(Clone, Debug)]
pub struct BenchOptions {
    /// Keypoint model.
    pub model: PathBuf,
    /// Optional detector.
    pub detector: Option<PathBuf>,
    /// Intra-op thread counts to compare.
    pub threads: Vec<usize>,
    /// Timed frames per thread count.
    pub frames: usize,
    /// Untimed frames first.
    pub warmup: usize,
    /// Video width.
    pub width: u32,
    /// Video height.
    pub height: u32,
    /// iceoryx2 service to publish on.
    pub service: String,
    /// ONNX Runtime intra-op spinning.
    pub spinning: bool,
    /// The keypoint model runs the flip test (twice per crop), as `run` does by default.
    pub flip_test: bool,
    /// Frames to run on (`None`: the synthetic video, at `width` x `height`).
    pub source: Option<SourceSpec>,
    /// Every frame as a first frame: the letterbox pass, then the crop of its keypoints.
    pub still: bool,
}

/// Why the benchmark failed.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// Setting up or running a stage failed.
    #[error("{0}")]
    Stage(String),
}

fn stage_err(e: impl fmt::Display) -> BenchError {
    BenchError::Stage(e.to_string())
}

/// Stage names, in order.
pub const STAGES: [&str; 7] = [
    "capture",
    "detect",
    "preprocess",
    "inference",
    "decode",
    "publish",
    "total",
];

/// Latency histograms (microseconds) of one thread count.
pub struct ThreadResult {
    /// Intra-op threads.
    pub threads: usize,
    /// The machine's 1-minute load average after the row (other processes' load skews timings).
    pub load_after: String,
    /// One histogram per entry of [`STAGES`].
    pub stages: Vec<Histogram<u64>>,
    /// Timed frames that took two keypoint passes (first-frame mode only).
    pub two_pass_frames: usize,
}

/// The benchmark's results.
pub struct BenchReport {
    /// Model file.
    pub model: PathBuf,
    /// Detector file.
    pub detector: Option<PathBuf>,
    /// Frame size.
    pub size: (u32, u32),
    /// ONNX Runtime version.
    pub runtime_version: String,
    /// Timed frames per thread count.
    pub frames: usize,
    /// ONNX Runtime intra-op spinning.
    pub spinning: bool,
    /// Every frame as a first frame (both passes timed together).
    pub still: bool,
    /// Per thread count.
    pub results: Vec<ThreadResult>,
}

impl fmt::Display for BenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "model {:?}{}, frames {}x{}, ONNX Runtime {} (CPU, spinning {}), {} timed frames per row{}",
            self.model,
            self.detector
                .as_ref()
                .map(|d| format!(" + detector {d:?}"))
                .unwrap_or_default(),
            self.size.0,
            self.size.1,
            self.runtime_version,
            if self.spinning { "on" } else { "off" },
            self.frames,
            if self.still {
                ", each frame as a first frame (letterbox pass + crop pass)"
            } else {
                ""
            }
        )?;
        writeln!(f, "| threads | stage | p50 ms | p99 ms | max ms |")?;
        writeln!(f, "|---|---|---|---|---|")?;
        for r in &self.results {
            for (name, h) in STAGES.iter().zip(&r.stages) {
                if *name == "detect" && self.detector.is_none() {
                    continue;
                }
                writeln!(
                    f,
                    "| {} | {} | {:.3} | {:.3} | {:.3} |",
                    r.threads,
                    name,
                    h.value_at_quantile(0.5) as f64 / 1000.0,
                    h.value_at_quantile(0.99) as f64 / 1000.0,
                    h.max() as f64 / 1000.0
                )?;
            }
        }
        for r in &self.results {
            writeln!(f, "threads {}: {}", r.threads, r.load_after)?;
            if self.still {
                writeln!(
                    f,
                    "threads {}: {} of {} frames took the second pass",
                    r.threads, r.two_pass_frames, self.frames
                )?;
            }
        }
        Ok(())
    }
}

/// Writes `frames` frames of a synthetic scene as an MJPG AVI.
pub fn write_synthetic_video(
    path: &std::path::Path,
    width: u32,
    height: u32,
    frames: usize,
) -> Result<(), BenchError> {
    let fourcc = videoio::VideoWriter::fourcc('M', 'J', 'P', 'G').map_err(stage_err)?;
    let mut writer = videoio::VideoWriter::new(
        path.to_str().ok_or_else(|| stage_err("non-UTF-8 path"))?,
        fourcc,
        30.0,
        Size::new(width as i32, height as i32),
        true,
    )
    .map_err(stage_err)?;
    if !writer.is_opened().map_err(stage_err)? {
        return Err(stage_err(format!(
            "OpenCV cannot write MJPG video {path:?}"
        )));
    }
    let (w, h) = (width as i32, height as i32);
    for i in 0..frames {
        let mut img = Mat::new_rows_cols_with_default(
            h,
            w,
            opencv::core::CV_8UC3,
            Scalar::new(90.0, 110.0, 100.0, 0.0),
        )
        .map_err(stage_err)?;
        let dx = (i as i32 * 7) % (w / 3).max(1);
        let (x0, y0) = (w / 4 + dx, h / 2);
        let body: Vector<Point> = Vector::from_iter([
            Point::new(x0, y0),
            Point::new(x0 + w / 3, y0),
            Point::new(x0 + w / 3, y0 - h / 8),
            Point::new(x0 + w / 4, y0 - h / 5),
            Point::new(x0 + w / 12, y0 - h / 5),
            Point::new(x0, y0 - h / 8),
        ]);
        let polys: Vector<Vector<Point>> = Vector::from_iter([body]);
        imgproc::fill_poly_def(&mut img, &polys, Scalar::new(40.0, 40.0, 200.0, 0.0))
            .map_err(stage_err)?;
        for cx in [x0 + w / 15, x0 + w / 3 - w / 15] {
            imgproc::circle(
                &mut img,
                Point::new(cx, y0),
                h / 20,
                Scalar::all(20.0),
                -1,
                imgproc::LINE_8,
                0,
            )
            .map_err(stage_err)?;
        }
        writer.write(&img).map_err(stage_err)?;
    }
    writer.release().map_err(stage_err)?;
    Ok(())
}

/// The 1-minute load average and the number of CPUs, in words.
fn load_average() -> String {
    let load = std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().map(str::to_string))
        .unwrap_or_else(|| "?".into());
    let cpus = std::thread::available_parallelism().map_or(0, |n| n.get());
    format!("load {load} on {cpus} CPUs")
}

fn histogram() -> Result<Histogram<u64>, BenchError> {
    Histogram::<u64>::new_with_bounds(1, 600_000_000, 3).map_err(stage_err)
}

/// Runs the benchmark.
pub fn run(runtime: &Runtime, options: &BenchOptions) -> Result<BenchReport, BenchError> {
    if options.threads.is_empty() || options.frames == 0 {
        return Err(stage_err("need at least one thread count and one frame"));
    }
    if let Some(source) = &options.source {
        return run_on_source(runtime, options, source);
    }
    let dir = std::env::temp_dir().join(format!("crossvs-perception-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(stage_err)?;
    let video = dir.join("synthetic.avi");
    let total_frames = options.frames + options.warmup;
    write_synthetic_video(&video, options.width, options.height, total_frames.min(300))
        .inspect_err(|_| {
            let _ = std::fs::remove_dir_all(&dir);
        })?;
    let result = run_on_source(runtime, options, &SourceSpec::Video(video));
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn run_on_source(
    runtime: &Runtime,
    options: &BenchOptions,
    spec: &SourceSpec,
) -> Result<BenchReport, BenchError> {
    let mut publisher = KeypointPublisher::new(&options.service).map_err(stage_err)?;
    let mut results = Vec::new();
    let mut size = (options.width, options.height);
    for &threads in &options.threads {
        let session = SessionOptions {
            intra_threads: threads,
            intra_spinning: options.spinning,
        };
        let mut keypoints =
            KeypointModel::load(runtime, &options.model, session).map_err(stage_err)?;
        keypoints.set_flip_test(options.flip_test);
        let detector = match &options.detector {
            Some(p) => Some(
                Detector::load(runtime, p, session, DetectorConfig::default())
                    .map_err(stage_err)?,
            ),
            None => None,
        };
        let mut perception = Perception::new(
            keypoints,
            detector,
            PipelineConfig {
                // a first frame boxes its own keypoints for the second pass
                tracking: options.still,
                // what a first frame of `run` does: the crop finder, one crop
                still_crops: false,
                ..PipelineConfig::default()
            },
        )
        .map_err(stage_err)?;
        let mut stages = (0..STAGES.len())
            .map(|_| histogram())
            .collect::<Result<Vec<_>, _>>()?;
        let mut source = FrameSource::open(spec).map_err(stage_err)?;
        let mut two_pass_frames = 0;
        for i in 0..options.frames + options.warmup {
            let t0 = monotonic_ns();
            let frame = match source.next_frame().map_err(stage_err)? {
                Some(f) => f,
                None => {
                    source = FrameSource::open(spec).map_err(stage_err)?;
                    source
                        .next_frame()
                        .map_err(stage_err)?
                        .ok_or_else(|| stage_err("the benchmark source has no frame"))?
                }
            };
            let t1 = monotonic_ns();
            size = (frame.width(), frame.height());
            let result = if options.still {
                perception.process_still(&frame)
            } else {
                perception.process(&frame)
            }
            .map_err(stage_err)?;
            let t2 = monotonic_ns();
            publisher.publish(result.frame).map_err(stage_err)?;
            let t3 = monotonic_ns();
            if i < options.warmup {
                continue;
            }
            two_pass_frames += usize::from(result.passes > 1);
            let us = |ns: u64| (ns / 1000).max(1);
            let times = result.times;
            let values = [
                t1 - t0,
                times.detect_ns,
                times.preprocess_ns,
                times.inference_ns,
                times.decode_ns,
                t3 - t2,
                t3 - t0,
            ];
            for (h, v) in stages.iter_mut().zip(values) {
                h.record(us(v)).map_err(stage_err)?;
            }
        }
        results.push(ThreadResult {
            threads,
            load_after: load_average(),
            stages,
            two_pass_frames,
        });
    }
    Ok(BenchReport {
        model: options.model.clone(),
        detector: options.detector.clone(),
        size,
        runtime_version: runtime.version().to_string(),
        frames: options.frames,
        spinning: options.spinning,
        still: options.still,
        results,
    })
}
