//! `crossvs-perception`: frames through the keypoint model to `crossvs/keypoints`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::{bail, Context};
use clap::{Args, Parser, Subcommand};
use perception_proc::bench::{self, BenchOptions};
use perception_proc::desired;
use perception_proc::{
    Detector, DetectorConfig, FrameLog, FrameSource, KeypointModel, KeypointPublisher, Perception,
    PipelineConfig, Runtime, SessionOptions, SourceSpec, YoloLayout,
};
use shm_schemas::KeypointFrame;

#[derive(Parser)]
#[command(
    name = "crossvs-perception",
    version,
    about = "Car keypoints from camera frames, published on iceoryx2"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the pipeline on a source and publish every frame's keypoints.
    Run(RunArgs),
    /// Detect the keypoints of the desired image and write them as JSON for the servo.
    Desired(DesiredArgs),
    /// Measure per-stage latency (capture, preprocess, inference, decode, publish).
    Bench(BenchArgs),
    /// Load a model and print what was read from it.
    Info(InfoArgs),
}

#[derive(Args, Clone)]
struct ModelArgs {
    /// Keypoint model (stacked-hourglass contract, see the README).
    #[arg(long)]
    model: PathBuf,
    /// YOLO car detector; without one the box comes from tracking or the full frame.
    #[arg(long)]
    detector: Option<PathBuf>,
    /// Detector output layout (v5, v8, e2e); detected from the output shape when omitted.
    #[arg(long)]
    detector_layout: Option<YoloLayout>,
    /// Detector class index of cars (default: `car` in the model's names, else 2).
    #[arg(long)]
    car_class: Option<usize>,
    /// Detector score threshold.
    #[arg(long, default_value_t = 0.25)]
    detector_score: f32,
    /// ONNX Runtime library (default: ORT_DYLIB_PATH, then .cache/onnxruntime/).
    #[arg(long)]
    ort_lib: Option<PathBuf>,
    /// ONNX Runtime intra-op threads per model (0: one per core).
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Idle ONNX Runtime threads sleep instead of spinning (frees cores for other processes).
    #[arg(long)]
    no_spin: bool,
    /// Run the keypoint model once per crop, without the flip test (the crop and its
    /// mirror image averaged: half the inference time, a larger keypoint error).
    #[arg(long)]
    no_flip_test: bool,
    /// Keypoints below this confidence are flagged LOW_CONFIDENCE (default: calibrated for
    /// the shipped model, 0.15 with the flip test, 0.2 without:
    /// `pipeline::default_confidence_threshold`).
    #[arg(long)]
    threshold: Option<f32>,
    /// Do not use the previous frame's keypoints as the next box.
    #[arg(long)]
    no_tracking: bool,
}

impl ModelArgs {
    /// `--threshold`, else the calibrated default for the flip test's setting.
    fn confidence_threshold(&self) -> f32 {
        self.threshold.unwrap_or_else(|| {
            perception_proc::pipeline::default_confidence_threshold(!self.no_flip_test)
        })
    }
}

#[derive(Args)]
struct RunArgs {
    #[command(flatten)]
    models: ModelArgs,
    /// Frame source: image, folder, video file, `camera:N`, an .sdp file (RTP/H.264), or
    /// `iceoryx2:SERVICE` (CameraFrames, e.g. `iceoryx2:crossvs/frames`).
    #[arg(long)]
    source: String,
    /// iceoryx2 service to publish on.
    #[arg(long, default_value = shm_schemas::KEYPOINTS_SERVICE)]
    service: String,
    /// Camera id written into every frame (an iceoryx2 source's frames carry their own).
    #[arg(long, default_value_t = 0)]
    camera_id: u32,
    /// Stop after this many frames.
    #[arg(long)]
    max_frames: Option<u64>,
    /// How long a camera or stream may take to deliver its first frame, seconds.
    #[arg(long, default_value_t = 15.0)]
    open_timeout_s: f64,
    /// Wait until a subscriber is connected before the first frame (at most this many seconds).
    #[arg(long)]
    wait_subscriber_s: Option<f64>,
    /// Also write every processed frame with its detected keypoints and crop box drawn on
    /// it to this MJPG AVI (after publishing; a failing writer is reported and dropped,
    /// perception goes on).
    #[arg(long)]
    video_out: Option<PathBuf>,
    /// Frame rate written into the annotated video's header.
    #[arg(long, default_value_t = 10.0)]
    video_fps: f64,
    /// Log every processed frame (JPEG) and its keypoints to this new MCAP file, in
    /// Foxglove's schemas, stamped with the capture time (opens beside the servo's flight
    /// log); refused if the file exists.
    #[arg(long)]
    log_frames: Option<PathBuf>,
}

#[derive(Args)]
struct DesiredArgs {
    #[command(flatten)]
    models: ModelArgs,
    /// The desired image of the source car.
    #[arg(long)]
    image: PathBuf,
    /// Where to write the desired keypoints (JSON).
    #[arg(long)]
    out: PathBuf,
    /// One crop of the car's box instead of the median over shifted and scaled crops
    /// (`PipelineConfig::still_crops`).
    #[arg(long)]
    single_crop: bool,
}

#[derive(Args)]
struct BenchArgs {
    /// Keypoint model to time (e.g. the 8-stack hourglass from models/make_hourglass_model.py).
    #[arg(long)]
    model: PathBuf,
    /// Optional detector to time as well.
    #[arg(long)]
    detector: Option<PathBuf>,
    /// ONNX Runtime library.
    #[arg(long)]
    ort_lib: Option<PathBuf>,
    /// Intra-op thread counts to compare, comma-separated.
    #[arg(long, default_value = "1,2", value_delimiter = ',')]
    threads: Vec<usize>,
    /// Frames timed per thread count (after the warm-up frames).
    #[arg(long, default_value_t = 30)]
    frames: usize,
    /// Untimed warm-up frames per thread count.
    #[arg(long, default_value_t = 3)]
    warmup: usize,
    /// Video frame size, `WIDTHxHEIGHT` (the Bebop 2 streams 856x480).
    #[arg(long, default_value = "856x480")]
    size: String,
    /// Idle ONNX Runtime threads sleep instead of spinning.
    #[arg(long)]
    no_spin: bool,
    /// Time the keypoint model without the flip test (one inference per crop).
    #[arg(long)]
    no_flip_test: bool,
    /// iceoryx2 service the benchmark publishes on (not the live one by default).
    #[arg(long, default_value = "crossvs/bench/keypoints")]
    service: String,
    /// Frames to run on, as `run --source` takes them (e.g. a folder of rendered views;
    /// default: a synthetic video of `--size`).
    #[arg(long)]
    source: Option<String>,
    /// Every frame as a first frame without a detector: the letterboxed frame, then the
    /// crop of the box of its keypoints (the crop finder); stage times sum both passes.
    #[arg(long)]
    still: bool,
}

#[derive(Args)]
struct InfoArgs {
    /// Keypoint model.
    #[arg(long)]
    model: PathBuf,
    /// ONNX Runtime library.
    #[arg(long)]
    ort_lib: Option<PathBuf>,
}

fn load_pipeline(
    args: &ModelArgs,
    camera_id: u32,
    still_crops: bool,
) -> anyhow::Result<(Runtime, Perception)> {
    let runtime = Runtime::load(args.ort_lib.as_deref())?;
    tracing::info!(path = ?runtime.path(), version = runtime.version(), "ONNX Runtime loaded");
    let options = SessionOptions {
        intra_threads: args.threads,
        intra_spinning: !args.no_spin,
    };
    let mut keypoints = KeypointModel::load(&runtime, &args.model, options)?;
    keypoints.set_flip_test(!args.no_flip_test);
    let detector = match &args.detector {
        Some(p) => Some(Detector::load(
            &runtime,
            p,
            options,
            DetectorConfig {
                layout: args.detector_layout,
                car_class: args.car_class,
                score_threshold: args.detector_score,
                ..DetectorConfig::default()
            },
        )?),
        None => None,
    };
    let perception = Perception::new(
        keypoints,
        detector,
        PipelineConfig {
            confidence_threshold: args.confidence_threshold(),
            tracking: !args.no_tracking,
            camera_id,
            still_crops,
            ..PipelineConfig::default()
        },
    )?;
    Ok((runtime, perception))
}

fn run(args: RunArgs) -> anyhow::Result<()> {
    let spec = SourceSpec::parse(&args.source)?;
    // Opened before any other thread starts: an SDP source sets FFmpeg's options variable.
    if !(args.open_timeout_s > 0.0 && args.open_timeout_s.is_finite()) {
        bail!("--open-timeout-s must be a positive number of seconds");
    }
    let mut source = FrameSource::open_with_timeout(
        &spec,
        std::time::Duration::from_secs_f64(args.open_timeout_s),
    )?;
    let (_runtime, mut perception) = load_pipeline(&args.models, args.camera_id, false)?;
    let mut publisher = KeypointPublisher::new(&args.service)?;
    let mut frame_log = args
        .log_frames
        .as_deref()
        .map(FrameLog::create)
        .transpose()?;
    let mut log_ns = 0u64;
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = Arc::clone(&stop);
        // SIGINT/SIGTERM end the loop cleanly (the counters below get printed).
        install_stop_handler(stop);
    }
    if let Some(limit_s) = args.wait_subscriber_s {
        if !publisher.wait_for_subscribers(std::time::Duration::from_secs_f64(limit_s.max(0.0))) {
            bail!(
                "no subscriber connected to {} within {limit_s} s",
                args.service
            );
        }
    }
    let mut video = args
        .video_out
        .as_deref()
        .map(|p| perception_proc::video::AnnotatedVideo::new(p, args.video_fps));
    tracing::info!(source = source.description(), service = %args.service, "publishing");
    let mut processed = 0u64;
    let mut failed = 0u64;
    let mut window = Window::default();
    let mut window_start = std::time::Instant::now();
    while !stop.load(Ordering::Relaxed) {
        if window_start.elapsed() >= std::time::Duration::from_secs(5) && window.frames > 0 {
            let secs = window_start.elapsed().as_secs_f64();
            tracing::info!(
                fps = format!("{:.1}", window.frames as f64 / secs),
                latency_mean_ms = format!(
                    "{:.1}",
                    window.latency_ns_sum as f64 / window.frames as f64 / 1e6
                ),
                latency_max_ms = format!("{:.1}", window.latency_ns_max as f64 / 1e6),
                usable_keypoints_mean =
                    format!("{:.1}", window.usable as f64 / window.frames as f64),
                dropped_total = source.dropped(),
                "capture-to-publish over the last {secs:.0} s"
            );
            window = Window::default();
            window_start = std::time::Instant::now();
        }
        if args.max_frames.is_some_and(|m| processed >= m) {
            break;
        }
        let frame = match source.next_frame() {
            Ok(Some(frame)) => frame,
            Ok(None) => break,
            Err(e) if e.is_frame_local() => {
                failed += 1;
                tracing::warn!(error = %e, "frame refused");
                continue;
            }
            Err(e) => return Err(e.into()),
        };
        match perception.process(&frame) {
            Ok(result) => {
                let sequence = publisher.publish(result.frame)?;
                processed += 1;
                let latency_ns =
                    crossvs_clock::monotonic_ns().saturating_sub(frame.capture_time_ns);
                window.frames += 1;
                window.latency_ns_sum += latency_ns;
                window.latency_ns_max = window.latency_ns_max.max(latency_ns);
                window.usable += result
                    .frame
                    .keypoints()
                    .iter()
                    .filter(|k| k.is_usable())
                    .count() as u64;
                if let Some(log) = frame_log.as_mut() {
                    let t0 = std::time::Instant::now();
                    let logged = KeypointFrame {
                        sequence,
                        ..result.frame
                    };
                    if let Err(e) = log.write(&frame.image, &logged) {
                        // The keypoints matter more than their record: keep publishing.
                        tracing::error!(error = %e, "frame log stopped");
                        frame_log = None;
                    }
                    log_ns += t0.elapsed().as_nanos() as u64;
                }
                if let Some(v) = video.as_mut() {
                    if let Err(e) = v.write(&frame, &result) {
                        tracing::warn!(error = %e, "annotated video stopped");
                        video = None;
                    }
                }
            }
            Err(e) => {
                failed += 1;
                tracing::warn!(frame = frame.index, error = %e, "frame not processed");
            }
        }
    }
    if let Some(mut v) = video {
        match v.finish() {
            Ok(()) => eprintln!(
                "annotated video: {} frames in {}",
                v.frames(),
                args.video_out
                    .as_deref()
                    .unwrap_or(Path::new("?"))
                    .display()
            ),
            Err(e) => tracing::warn!(error = %e, "annotated video"),
        }
    }
    let stats = publisher.stats();
    eprintln!(
        "frames published {} (to no subscriber {}), dropped by the capture {} (latest wins), failed {}",
        stats.published,
        stats.unheard,
        source.dropped(),
        failed
    );
    if let Some(log) = frame_log {
        let path = log.path().to_path_buf();
        let frames = log.finish()?;
        eprintln!(
            "frame log {}: {frames} frames ({:.1} ms a frame to encode and write)",
            path.display(),
            log_ns as f64 / frames.max(1) as f64 / 1e6
        );
    }
    Ok(())
}

/// Counters of the periodic status line.
#[derive(Default)]
struct Window {
    frames: u64,
    latency_ns_sum: u64,
    latency_ns_max: u64,
    usable: u64,
}

fn install_stop_handler(stop: Arc<AtomicBool>) {
    static STOP: std::sync::OnceLock<Arc<AtomicBool>> = std::sync::OnceLock::new();
    let _ = STOP.set(stop);
    extern "C" fn on_signal(_: libc::c_int) {
        if let Some(s) = STOP.get() {
            s.store(true, Ordering::Relaxed);
        }
    }
    let handler: extern "C" fn(libc::c_int) = on_signal;
    // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, handler as libc::sighandler_t);
        libc::signal(libc::SIGTERM, handler as libc::sighandler_t);
    }
}

fn desired(args: DesiredArgs) -> anyhow::Result<()> {
    let mut source = FrameSource::open(&SourceSpec::Image(args.image.clone()))?;
    let (_runtime, mut perception) = load_pipeline(&args.models, 0, !args.single_crop)?;
    let Some(frame) = source.next_frame()? else {
        bail!("could not read {:?}", args.image);
    };
    let result = perception.process_still(&frame)?;
    let names = perception.keypoint_model().spec().names.clone();
    let d = desired::from_result(
        &result,
        &names,
        &args.image.to_string_lossy(),
        &args.models.model.to_string_lossy(),
        args.models.confidence_threshold(),
    );
    d.save(&args.out)?;
    let usable = d.keypoints.iter().filter(|k| k.detected).count();
    eprintln!(
        "{} keypoints ({} usable) from {:?} ({:?} box) written to {:?}",
        d.keypoints.len(),
        usable,
        args.image,
        result.box_source,
        args.out
    );
    Ok(())
}

fn info(args: InfoArgs) -> anyhow::Result<()> {
    let runtime = Runtime::load(args.ort_lib.as_deref())?;
    let model = KeypointModel::load(&runtime, &args.model, SessionOptions::default())?;
    println!(
        "ONNX Runtime {} from {:?}",
        runtime.version(),
        runtime.path()
    );
    println!("{:#?}", model.spec());
    Ok(())
}

fn bench_cmd(args: BenchArgs) -> anyhow::Result<()> {
    let (w, h) = args
        .size
        .split_once('x')
        .and_then(|(w, h)| Some((w.parse::<u32>().ok()?, h.parse::<u32>().ok()?)))
        .with_context(|| format!("--size {:?} is not WIDTHxHEIGHT", args.size))?;
    let runtime = Runtime::load(args.ort_lib.as_deref())?;
    let options = BenchOptions {
        model: args.model,
        detector: args.detector,
        threads: args.threads,
        frames: args.frames,
        warmup: args.warmup,
        width: w,
        height: h,
        service: args.service,
        spinning: !args.no_spin,
        flip_test: !args.no_flip_test,
        source: args.source.as_deref().map(SourceSpec::parse).transpose()?,
        still: args.still,
    };
    let report = bench::run(&runtime, &options)?;
    print!("{report}");
    Ok(())
}

fn main() -> ExitCode {
    crossvs_log::init();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(a) => run(a),
        Command::Desired(a) => desired(a),
        Command::Bench(a) => bench_cmd(a),
        Command::Info(a) => info(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("crossvs-perception: error: {e:#}");
            ExitCode::from(2)
        }
    }
}
