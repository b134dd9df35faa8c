//! `crossvs-timing`: latency, jitter, allocation and IPC benchmarks (see the README).

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use crossvs_timing::alloc_count::CountingAllocator;
use crossvs_timing::report::Section;
use crossvs_timing::stats::LatencyHistogram;
use crossvs_timing::{add_plot, allocbench, corebench, coretick, ipc, jitter, plot};

// Counts allocations per thread for `alloc`; forwards everything to the system allocator.
#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

#[derive(Parser)]
#[command(
    name = "crossvs-timing",
    version,
    about = "crossvs latency, jitter, allocation and IPC benchmarks"
)]
struct Cli {
    /// Folder for the JSON results, plots and report.md.
    #[arg(long, global = true, default_value = "target/timing")]
    out: PathBuf,
    /// TrueType font for plot text (plotters' ab_glyph backend loads no system fonts).
    #[arg(long, global = true, default_value = crossvs_plot::DEFAULT_FONT_PATH)]
    font: PathBuf,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// KeypointFrame one-way latency between two processes: iceoryx2, UDP, Unix socket.
    Ipc(IpcArgs),
    /// Fixed-rate loop wake-up latency, with and without real-time settings.
    Jitter(JitterArgs),
    /// Core tick latency in closed loop, PnP vs OpenCV, bundle adjustment scaling.
    Core(CoreArgs),
    /// Allocations per tick: the core tick and the servo process's loop body.
    Alloc(AllocArgs),
    /// Keypoint-model inference latency, 1 and 2 intra-op threads.
    Perception(PerceptionArgs),
    /// Frame capture to servo command in the multi-process demo (from the flight log).
    E2e(E2eArgs),
    /// The simulator's renderer: ms per 856x480 frame on one thread, near, mid and far views.
    Render(RenderArgs),
    /// Everything with short durations, plus report.md.
    All(AllArgs),
    /// Peer side of `ipc` (spawned by it).
    #[command(hide = true)]
    IpcPeer {
        /// Transport.
        #[arg(long)]
        transport: ipc::Transport,
        /// The parent's endpoint (UDP address, socket path or iceoryx2 service prefix).
        #[arg(long)]
        endpoint: String,
        /// Exit with an error after this long without a frame, seconds.
        #[arg(long, default_value_t = 20.0)]
        idle_timeout_s: f64,
    },
}

#[derive(Args, Clone)]
struct IpcArgs {
    /// Measured round trips per transport.
    #[arg(long, default_value_t = 20_000)]
    samples: u32,
    /// Unmeasured round trips before each chunk.
    #[arg(long, default_value_t = 1_000)]
    warmup: u32,
    /// Interleaved chunks per transport.
    #[arg(long, default_value_t = 4)]
    rounds: u32,
    /// Transports to compare (default: all).
    #[arg(long, value_delimiter = ',')]
    transports: Vec<ipc::Transport>,
    /// Leave both ends to the scheduler (default: parent on CPU 0, peer on CPU 1).
    #[arg(long)]
    no_pin: bool,
}

#[derive(Args, Clone)]
struct JitterArgs {
    /// Loop rates, Hz.
    #[arg(long, value_delimiter = ',', default_values_t = [50.0, 200.0, 1000.0])]
    rates: Vec<f64>,
    /// Seconds per rate and mode.
    #[arg(long, default_value_t = 3.0)]
    duration_s: f64,
    /// Interleaved chunks per rate and mode.
    #[arg(long, default_value_t = 3)]
    rounds: u32,
    /// Only the default scheduler (skip the real-time mode).
    #[arg(long)]
    no_realtime: bool,
    /// SCHED_FIFO priority of the real-time mode.
    #[arg(long, default_value_t = 80)]
    fifo_priority: u8,
    /// CPU of the real-time mode (default: the last one).
    #[arg(long)]
    cpu: Option<u16>,
    /// Spin margin of the `slack 1 ns + spin` mode, us.
    #[arg(long, default_value_t = 200)]
    spin_margin_us: u32,
}

#[derive(Args, Clone)]
struct CoreArgs {
    /// Seeds per built-in scenario for the tick latency.
    #[arg(long, default_value_t = 3)]
    runs: u32,
    /// PnP problems per noise level.
    #[arg(long, default_value_t = 2000)]
    pnp_problems: usize,
    /// Pixel noise levels of the PnP comparison.
    #[arg(long, value_delimiter = ',', default_values_t = [0.5, 1.0, 2.0])]
    noise_px: Vec<f64>,
    /// Problems per bundle-adjustment size.
    #[arg(long, default_value_t = 100)]
    ba_repeats: u32,
    /// A recorded flight log (crossvs-servo MCAP) to replay through the core, timed tick
    /// by tick (repeatable).
    #[arg(long = "log")]
    logs: Vec<PathBuf>,
}

#[derive(Args, Clone)]
struct AllocArgs {
    /// Seeds per built-in scenario for the core tick count.
    #[arg(long, default_value_t = 1)]
    runs: u32,
}

#[derive(Args, Clone)]
struct PerceptionArgs {
    /// Keypoint models (ONNX), comma-separated, each timed as a tracked frame and as a
    /// first frame; figures are given against the first (default: the shipped model, then
    /// the paper-size 8-stack hourglass).
    #[arg(
        long = "model",
        value_delimiter = ',',
        default_values = ["perception_proc/models/car_keypoints.onnx", "target/perception-bench/hourglass8.onnx"]
    )]
    models: Vec<PathBuf>,
    /// Detector model (ONNX), run before the keypoint model.
    #[arg(long)]
    detector: Option<PathBuf>,
    /// Intra-op thread counts.
    #[arg(long, value_delimiter = ',', default_values_t = [1usize, 2])]
    threads: Vec<usize>,
    /// Timed frames per thread count.
    #[arg(long, default_value_t = 20)]
    frames: usize,
    /// Interleaved rounds.
    #[arg(long, default_value_t = 2)]
    rounds: u32,
    /// Turn ONNX Runtime's intra-op spinning off.
    #[arg(long)]
    no_spin: bool,
    /// One inference per crop, without the flip test that flights run.
    #[arg(long)]
    no_flip_test: bool,
    /// ONNX Runtime library (default: perception_proc's search: ORT_DYLIB_PATH, .venv, ...).
    #[arg(long)]
    ort_lib: Option<PathBuf>,
}

#[derive(Args, Clone)]
struct RenderArgs {
    /// Views per class (near, mid, far).
    #[arg(long, default_value_t = 10)]
    views: usize,
    /// Renders of each view.
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Seed of the views and looks.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

#[derive(Args, Clone)]
struct E2eArgs {
    /// Servo loop rates, Hz (one demo each).
    #[arg(long, value_delimiter = ',', default_values_t = [50.0, 200.0])]
    rates: Vec<f64>,
    /// Seconds per demo.
    #[arg(long, default_value_t = 25.0)]
    duration_s: f64,
    /// The crossvs-servo binary (default: next to this one).
    #[arg(long)]
    servo_bin: Option<PathBuf>,
    /// The crossvs-sim binary (default: next to this one).
    #[arg(long)]
    sim_bin: Option<PathBuf>,
    /// The vehicle: the Bebop emulator over ARSDK3 (the figure reaches the PCMD datagram),
    /// or the simulated vehicle inside the servo or as its own process.
    #[arg(long, value_enum, default_value_t = E2eVehicleArg::BebopEmulator)]
    vehicle: E2eVehicleArg,
    /// The crossvs-bebop-emu binary, built with `--features iceoryx2` (default: next to
    /// this one).
    #[arg(long)]
    emulator_bin: Option<PathBuf>,
    /// The crossvs-mavlink-emu binary, built with `--features iceoryx2` (default: next to
    /// this one): with the Bebop emulator, each rate also flies it (as PX4) through the
    /// MAVLink link, beside the Bebop link's runs.
    #[arg(long)]
    mavlink_emulator_bin: Option<PathBuf>,
    /// Leave the MAVLink link's runs out.
    #[arg(long)]
    no_mavlink: bool,
    /// Also fly every rate from pixels (rendered frames, `crossvs-perception run` with the
    /// keypoint network), beside the synthetic-perception runs of the same invocation.
    #[arg(long)]
    visual: bool,
    /// The crossvs-perception binary for `--visual` (default: next to this one).
    #[arg(long)]
    perception_bin: Option<PathBuf>,
    /// The keypoint model for `--visual`.
    #[arg(long, default_value = "perception_proc/models/car_keypoints.onnx")]
    model: PathBuf,
}

/// `e2e --vehicle`.
#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum E2eVehicleArg {
    /// crossvs-bebop-emu through the Bebop link.
    BebopEmulator,
    /// The simulated vehicle inside the servo.
    Sim,
    /// The simulated vehicle as its own process.
    SimProcess,
}

#[derive(Args, Clone)]
struct AllArgs {
    /// Seconds per rate and mode for `jitter`.
    #[arg(long, default_value_t = 2.0)]
    jitter_duration_s: f64,
    /// Round trips per transport for `ipc`.
    #[arg(long, default_value_t = 10_000)]
    ipc_samples: u32,
    /// PnP problems per noise level for `core`.
    #[arg(long, default_value_t = 1000)]
    pnp_problems: usize,
    /// Timed frames per thread count for `perception`.
    #[arg(long, default_value_t = 10)]
    perception_frames: usize,
    /// Seconds per servo rate for `e2e` (take-off and the stereo initialisation take the
    /// first 10 or so).
    #[arg(long, default_value_t = 25.0)]
    e2e_duration_s: f64,
    /// The crossvs-servo binary for `e2e` (default: next to this one).
    #[arg(long)]
    servo_bin: Option<PathBuf>,
    /// The crossvs-sim binary for `e2e` (default: next to this one).
    #[arg(long)]
    sim_bin: Option<PathBuf>,
    /// The crossvs-bebop-emu binary for `e2e`, built with `--features iceoryx2` (default:
    /// next to this one).
    #[arg(long)]
    emulator_bin: Option<PathBuf>,
    /// The crossvs-mavlink-emu binary for `e2e`, built with `--features iceoryx2`
    /// (default: next to this one).
    #[arg(long)]
    mavlink_emulator_bin: Option<PathBuf>,
    /// More recorded flight logs for `core` to replay (besides the ones `e2e` records).
    #[arg(long = "log")]
    logs: Vec<PathBuf>,
}

fn emit(mut section: Section, out: &Path) -> anyhow::Result<Section> {
    section.finish();
    let path = section
        .write_json(out)
        .with_context(|| format!("writing JSON into {}", out.display()))?;
    print!("{}", section.to_text());
    println!("wrote {}", path.display());
    for p in &section.plots {
        println!("wrote {}", out.join(p).display());
    }
    println!();
    Ok(section)
}

fn run_ipc(args: &IpcArgs, out: &Path) -> anyhow::Result<Section> {
    let exe = std::env::current_exe().context("finding this executable to spawn the peer")?;
    let config = ipc::IpcConfig {
        samples: args.samples,
        warmup: args.warmup,
        rounds: args.rounds,
        transports: if args.transports.is_empty() {
            ipc::Transport::ALL.to_vec()
        } else {
            args.transports.clone()
        },
        pin: !args.no_pin,
    };
    let results = ipc::measure(&exe, &config)?;
    let mut section = ipc::section(&config, &results);
    add_plot(&mut section, out, "ipc.png", |path| {
        let series: Vec<(String, &crossvs_timing::stats::LatencyHistogram)> = results
            .transports
            .iter()
            .map(|(t, h)| (t.name().to_string(), &h.one_way))
            .collect();
        plot::plot_distributions(path, "KeypointFrame one-way latency", &series)
    });
    emit(section, out)
}

fn run_jitter(args: &JitterArgs, out: &Path) -> anyhow::Result<Section> {
    let mut config = jitter::JitterConfig {
        rates_hz: args.rates.clone(),
        duration_s: args.duration_s,
        rounds: args.rounds,
        fifo_priority: args.fifo_priority,
        spin_margin_us: args.spin_margin_us,
        ..jitter::JitterConfig::default()
    };
    if let Some(cpu) = args.cpu {
        config.cpu = cpu;
    }
    if args.no_realtime {
        config.modes = vec![
            jitter::Mode::Default,
            jitter::Mode::LowSlack,
            jitter::Mode::Spin,
        ];
    }
    let runs = jitter::measure(&config)?;
    let mut section = jitter::section(&config, &runs);
    add_plot(&mut section, out, "jitter.png", |path| {
        let series: Vec<(String, &crossvs_timing::stats::LatencyHistogram)> = runs
            .iter()
            .map(|r| (format!("{} Hz {}", r.rate_hz, r.mode.name()), &r.latency))
            .collect();
        plot::plot_distributions(path, "fixed-rate loop wake-up latency", &series)
    });
    emit(section, out)
}

fn run_core(args: &CoreArgs, out: &Path) -> anyhow::Result<Section> {
    let config = corebench::CoreConfig {
        runs: args.runs,
        pnp_problems: args.pnp_problems,
        noise_px: args.noise_px.clone(),
        ba_repeats: args.ba_repeats,
        logs: args.logs.clone(),
        ..corebench::CoreConfig::default()
    };
    let results = corebench::measure(&config)?;
    let mut section = corebench::section(&config, &results);
    add_plot(&mut section, out, "core_tick.png", |path| {
        let mut series: Vec<(String, &LatencyHistogram)> = Vec::new();
        for (name, h) in &results.ticks {
            series.push((format!("{name}: with a new frame"), &h.with_frame));
            series.push((format!("{name}: without"), &h.without_frame));
        }
        plot::plot_distributions(path, "core tick wall time", &series)
    });
    add_plot(&mut section, out, "core_pnp.png", |path| {
        let mut series: Vec<(String, &LatencyHistogram)> = Vec::new();
        if let Some((noise, rs)) = results
            .pnp
            .iter()
            .find(|(n, _)| (*n - 1.0).abs() < 1e-9)
            .or(results.pnp.first())
        {
            for r in rs {
                series.push((format!("{} ({noise} px)", r.solver.name()), &r.time));
            }
        }
        plot::plot_distributions(path, "PnP time per call, same problems", &series)
    });
    add_plot(&mut section, out, "core_bundle.png", |path| {
        let mut by_points: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
        for b in &results.bundle {
            let name = format!("{} points", b.points);
            let p = (b.views as f64, b.time.summary().p50_ns as f64 / 1e3);
            match by_points.iter_mut().find(|(n, _)| *n == name) {
                Some((_, v)) => v.push(p),
                None => by_points.push((name, vec![p])),
            }
        }
        plot::plot_lines(
            path,
            "bundle_adjust p50 time",
            "views in the window",
            "p50 time per call (us)",
            &by_points,
        )
    });
    emit(section, out)
}

fn run_alloc(args: &AllocArgs, out: &Path) -> anyhow::Result<Section> {
    let installed = crossvs_timing::alloc_count::counting_installed();
    let scenarios = coretick::builtin_scenarios()?;
    let mut results = Vec::new();
    for s in &scenarios {
        results.push(allocbench::core_tick(s, args.runs)?);
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    for s in &scenarios {
        let log = out.join(format!("alloc-{}.mcap", s.name));
        results.push(allocbench::host_loop(s, &log)?);
    }
    emit(allocbench::section(&results, installed, args.runs), out)
}

#[cfg(feature = "perception")]
fn run_perception(args: &PerceptionArgs, out: &Path) -> anyhow::Result<Section> {
    use crossvs_timing::perception;
    let config = perception::PerceptionConfig {
        models: args.models.clone(),
        detector: args.detector.clone(),
        threads: args.threads.clone(),
        frames: args.frames,
        rounds: args.rounds,
        spinning: !args.no_spin,
        flip_test: !args.no_flip_test,
        ort_lib: args.ort_lib.clone(),
        ..perception::PerceptionConfig::default()
    };
    let results = perception::measure(&config)?;
    let mut section = perception::section(&config, &results);
    add_plot(&mut section, out, "perception.png", |path| {
        let series: Vec<(String, &LatencyHistogram)> = results
            .rows
            .iter()
            .filter_map(|r| {
                r.stages.last().map(|h| {
                    let model = r
                        .model
                        .file_stem()
                        .map(|s| s.to_string_lossy())
                        .unwrap_or_default();
                    (
                        format!("{model}, {}, {} thread(s)", r.mode.name(), r.threads),
                        h,
                    )
                })
            })
            .collect();
        plot::plot_distributions(path, "perception time per frame", &series)
    });
    emit(section, out)
}

#[cfg(not(feature = "perception"))]
fn run_perception(_: &PerceptionArgs, _: &Path) -> anyhow::Result<Section> {
    anyhow::bail!("this build has no `perception` feature (perception_proc, ONNX Runtime)")
}

fn run_render(args: &RenderArgs, out: &Path) -> anyhow::Result<Section> {
    use crossvs_timing::renderbench;
    let config = renderbench::RenderBenchConfig {
        views: args.views,
        repeats: args.repeats,
        seed: args.seed,
    };
    let results = renderbench::measure(&config)?;
    emit(renderbench::section(&config, &results), out)
}

fn run_e2e(args: &E2eArgs, out: &Path) -> anyhow::Result<Section> {
    use crossvs_timing::e2e;
    let exe = std::env::current_exe().context("finding this executable")?;
    let dir = exe.parent().unwrap_or(Path::new("."));
    let config = e2e::E2eConfig {
        rates_hz: args.rates.clone(),
        duration_s: args.duration_s,
        servo_bin: args
            .servo_bin
            .clone()
            .unwrap_or_else(|| dir.join("crossvs-servo")),
        sim_bin: args
            .sim_bin
            .clone()
            .unwrap_or_else(|| dir.join("crossvs-sim")),
        vehicle: match args.vehicle {
            E2eVehicleArg::Sim => e2e::E2eVehicle::Sim,
            E2eVehicleArg::SimProcess => e2e::E2eVehicle::SimProcess,
            E2eVehicleArg::BebopEmulator => e2e::E2eVehicle::BebopEmulator(
                args.emulator_bin
                    .clone()
                    .unwrap_or_else(|| dir.join("crossvs-bebop-emu")),
            ),
        },
        mavlink_emulator: (matches!(args.vehicle, E2eVehicleArg::BebopEmulator)
            && !args.no_mavlink)
            .then(|| {
                args.mavlink_emulator_bin
                    .clone()
                    .unwrap_or_else(|| dir.join("crossvs-mavlink-emu"))
            }),
        visual: args.visual.then(|| e2e::E2eVisual {
            perception_bin: args
                .perception_bin
                .clone()
                .unwrap_or_else(|| dir.join("crossvs-perception")),
            model: args.model.clone(),
        }),
    };
    let runs = e2e::measure(&config, out)?;
    let mut section = e2e::section(&config, &runs);
    add_plot(&mut section, out, "e2e.png", |path| {
        let mut series: Vec<(String, &LatencyHistogram)> = Vec::new();
        for r in &runs {
            let label = e2e::run_label(r);
            if !r.pcmd_on_new_setpoint {
                series.push((
                    format!("{label} servo: capture -> command"),
                    &r.capture_to_command,
                ));
            }
            if r.frames_delivered > 0 {
                let datagram = if r.mavlink { "set-point" } else { "PCMD" };
                series.push((
                    format!("{label}: capture -> {datagram}"),
                    &r.capture_to_pcmd,
                ));
            }
        }
        plot::plot_distributions(
            path,
            "frame capture -> servo command -> PCMD / MAVLink set-point",
            &series,
        )
    });
    emit(section, out)
}

fn run_all(args: &AllArgs, out: &Path) -> anyhow::Result<()> {
    let started = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let mut sections: Vec<(&str, anyhow::Result<Section>)> = Vec::new();
    let ipc_args = IpcArgs {
        samples: args.ipc_samples,
        warmup: 1_000,
        rounds: 4,
        transports: Vec::new(),
        no_pin: false,
    };
    sections.push(("ipc", run_ipc(&ipc_args, out)));
    let jitter_args = JitterArgs {
        rates: vec![50.0, 200.0, 1000.0],
        duration_s: args.jitter_duration_s,
        rounds: 2,
        no_realtime: false,
        fifo_priority: 80,
        cpu: None,
        spin_margin_us: 200,
    };
    sections.push(("jitter", run_jitter(&jitter_args, out)));
    // The core also replays the flight logs the e2e demos just recorded (real inputs).
    let e2e_rates = [50.0, 200.0];
    let e2e_args = E2eArgs {
        rates: e2e_rates.to_vec(),
        duration_s: args.e2e_duration_s,
        servo_bin: args.servo_bin.clone(),
        sim_bin: args.sim_bin.clone(),
        vehicle: E2eVehicleArg::BebopEmulator,
        emulator_bin: args.emulator_bin.clone(),
        mavlink_emulator_bin: args.mavlink_emulator_bin.clone(),
        no_mavlink: false,
        visual: false,
        perception_bin: None,
        model: PathBuf::from("perception_proc/models/car_keypoints.onnx"),
    };
    let e2e = run_e2e(&e2e_args, out);
    let mut logs: Vec<PathBuf> = e2e_rates
        .iter()
        .map(|r| {
            out.join(crossvs_timing::e2e::run_folder(*r, false))
                .join("flight.mcap")
        })
        .filter(|p| p.is_file())
        .collect();
    logs.extend(args.logs.iter().cloned());
    let core_args = CoreArgs {
        runs: 2,
        pnp_problems: args.pnp_problems,
        noise_px: vec![0.5, 1.0, 2.0],
        ba_repeats: 50,
        logs,
    };
    sections.push(("core", run_core(&core_args, out)));
    sections.push(("alloc", run_alloc(&AllocArgs { runs: 1 }, out)));
    let perception_args = PerceptionArgs {
        models: vec![
            PathBuf::from("perception_proc/models/car_keypoints.onnx"),
            PathBuf::from("target/perception-bench/hourglass8.onnx"),
        ],
        detector: None,
        threads: vec![1, 2],
        frames: args.perception_frames,
        rounds: 2,
        no_spin: false,
        no_flip_test: false,
        ort_lib: None,
    };
    sections.push(("perception", run_perception(&perception_args, out)));
    sections.push(("e2e", e2e));
    let machine = crossvs_timing::report::MachineInfo::probe();
    let mut md = format!(
        "# crossvs timing report\n\nMachine: {} CPUs, {}, Linux {}. Started at Unix time {started}. \
         Command: `crossvs-timing --out {} all`. Every comparison below was measured side by \
         side in this run.\n\n",
        machine.cpus,
        machine.cpu_model,
        machine.kernel,
        out.display()
    );
    let mut goals = crossvs_timing::report::Table::new(
        "all goals",
        &["benchmark", "goal", "target", "measured", "verdict"],
    );
    let mut failed = Vec::new();
    for (name, s) in &sections {
        match s {
            Ok(s) => {
                for g in &s.goals {
                    goals.push(vec![
                        name.to_string(),
                        g.name.clone(),
                        g.target.clone(),
                        g.measured.clone(),
                        g.verdict().to_string(),
                    ]);
                }
            }
            Err(e) => {
                goals.push(vec![
                    name.to_string(),
                    "(benchmark failed)".into(),
                    String::new(),
                    format!("{e:#}"),
                    "not measured".into(),
                ]);
                failed.push(*name);
            }
        }
    }
    md.push_str(&goals.to_markdown());
    md.push('\n');
    for (name, s) in &sections {
        match s {
            Ok(s) => md.push_str(&s.to_markdown()),
            Err(e) => md.push_str(&format!("## {name}\n\nfailed: {e:#}\n\n")),
        }
    }
    let path = out.join("report.md");
    std::fs::write(&path, md).with_context(|| format!("writing {}", path.display()))?;
    print!("{}", goals.to_text());
    println!("wrote {}", path.display());
    if failed.is_empty() {
        Ok(())
    } else {
        anyhow::bail!("benchmarks failed: {}", failed.join(", "))
    }
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Error);
    if let Command::IpcPeer {
        transport,
        endpoint,
        idle_timeout_s,
    } = &cli.command
    {
        let idle = Duration::try_from_secs_f64(*idle_timeout_s)
            .context("--idle-timeout-s must be a non-negative number of seconds")?;
        let mut stdout = std::io::stdout();
        ipc::run_peer(*transport, endpoint, idle, &mut stdout)?;
        return Ok(());
    }
    // Without a font, plots are skipped with a note; the figures are still written.
    let _ = crossvs_plot::register_font(&cli.font);
    match &cli.command {
        Command::Ipc(args) => run_ipc(args, &cli.out).map(|_| ()),
        Command::Jitter(args) => run_jitter(args, &cli.out).map(|_| ()),
        Command::Core(args) => run_core(args, &cli.out).map(|_| ()),
        Command::Alloc(args) => run_alloc(args, &cli.out).map(|_| ()),
        Command::Perception(args) => run_perception(args, &cli.out).map(|_| ()),
        Command::E2e(args) => run_e2e(args, &cli.out).map(|_| ()),
        Command::Render(args) => run_render(args, &cli.out).map(|_| ()),
        Command::All(args) => run_all(args, &cli.out),
        Command::IpcPeer { .. } => Ok(()),
    }
}
