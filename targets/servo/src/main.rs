//! `crossvs-servo`: the servo process and its tools (replay, demo, benchmarks).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};

use crossvs_servo::config::load_config;
use crossvs_servo::run::{run, RunOptions};
use crossvs_servo::{ipc, replay, signals};

/// The crossvs servo process.
#[derive(Parser, Debug)]
#[command(name = "crossvs-servo", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the servo loop until SIGINT/SIGTERM (or the config's duration).
    Run {
        /// The TOML config.
        #[arg(long)]
        config: PathBuf,
        /// Flight log (MCAP); overrides `log.path`. Refused if the file exists (a log is never
        /// overwritten); `log.path` is a default name: a free one beside it is taken.
        #[arg(long)]
        log: Option<PathBuf>,
        /// iceoryx2 service prefix; overrides `ipc.prefix`.
        #[arg(long)]
        prefix: Option<String>,
        /// Stop after this many seconds; overrides `duration_s`.
        #[arg(long)]
        duration_s: Option<f64>,
        /// iceoryx2 node name.
        #[arg(long, default_value = "crossvs-servo")]
        node_name: String,
    },
    /// The multi-process closed loop from a sim scenario: servo + synthetic perception,
    /// judged against the simulator's ground truth (result.json, plots, flight log).
    Demo {
        /// Sim scenario (TOML), e.g. targets/sim/scenarios/demo_side_to_front.toml (with
        /// --visual, default targets/sim/scenarios/demo_visual.toml in the repository).
        #[arg(long, required_unless_present = "visual")]
        scenario: Option<PathBuf>,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// iceoryx2 service prefix (default: crossvs/demo-<pid>).
        #[arg(long)]
        prefix: Option<String>,
        /// Servo loop rate, Hz (default: the scenario's tick rate).
        #[arg(long)]
        rate_hz: Option<f64>,
        /// Longest run, seconds (default: the scenario's duration).
        #[arg(long)]
        duration_s: Option<f64>,
        /// Skip the PNG plots.
        #[arg(long)]
        no_plots: bool,
        /// Kill the perception process this many seconds after the start (fault injection).
        #[arg(long)]
        kill_perception_at_s: Option<f64>,
        /// ... and restart it this many seconds later.
        #[arg(long, default_value_t = 2.0)]
        restart_after_s: f64,
        /// The crossvs-sim binary (default: next to this one).
        #[arg(long)]
        sim_bin: Option<PathBuf>,
        /// SCHED_FIFO priority for the servo loop.
        #[arg(long)]
        fifo_priority: Option<u8>,
        /// Run the simulated vehicle as its own process (`sim-vehicle`, over iceoryx2)
        /// instead of inside the servo.
        #[arg(long)]
        vehicle_process: bool,
        /// Fly the emulated Bebop 2 (`crossvs-bebop-emu`, built with its `iceoryx2`
        /// feature) over ARSDK3/UDP through the Bebop link instead of the simulated vehicle.
        #[arg(long, conflicts_with = "vehicle_process")]
        bebop_emulator: bool,
        /// The crossvs-bebop-emu binary (default: next to this one).
        #[arg(long)]
        emulator_bin: Option<PathBuf>,
        /// With --bebop-emulator: send a PCMD as soon as a new set-point arrives, not
        /// only every 25 ms (`[link.bebop.arsdk] pcmd_on_new_setpoint`).
        #[arg(long, requires = "bebop_emulator")]
        pcmd_on_new_setpoint: bool,
        /// Servo from pixels: `crossvs-sim frames` renders the camera's images and
        /// `crossvs-perception run` detects the keypoints (instead of `crossvs-sim
        /// keypoints`); the desired keypoints are detected on the source car's rendered
        /// desired view; writes figure10.png.
        #[arg(long)]
        visual: bool,
        /// With --visual: the keypoint model (default:
        /// perception_proc/models/car_keypoints.onnx in the repository).
        #[arg(long, requires = "visual")]
        model: Option<PathBuf>,
        /// With --visual: the crossvs-perception binary (default: next to this one).
        #[arg(long, requires = "visual")]
        perception_bin: Option<PathBuf>,
    },
    /// Loop wake-up jitter of the fixed-rate loop (p50, p99, p99.9, max, misses).
    BenchJitter {
        /// Rates to measure, Hz.
        #[arg(long, default_values_t = [50.0, 200.0])]
        rate_hz: Vec<f64>,
        /// Seconds per rate.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// SCHED_FIFO priority (a warning when refused).
        #[arg(long)]
        fifo_priority: Option<u8>,
        /// Pin to this CPU.
        #[arg(long)]
        cpu: Option<u16>,
        /// Timer slack of the loop thread, ns (0: the OS default, 50 us).
        #[arg(long, default_value_t = 1)]
        timer_slack_ns: u64,
        /// Spin on the clock for this long before each deadline, us.
        #[arg(long, default_value_t = 0)]
        spin_margin_us: u32,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Latency from KeypointFrame publish to the command leaving the servo (p50, p99).
    BenchLatency {
        /// The servo config (its source car and desired view make the frames).
        #[arg(long)]
        config: PathBuf,
        /// Servo loop rates, Hz.
        #[arg(long, default_values_t = [50.0, 200.0])]
        rate_hz: Vec<f64>,
        /// Frame rate of the publisher, Hz.
        #[arg(long, default_value_t = 30.0)]
        frame_rate_hz: f64,
        /// Seconds per rate.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Write the servo config equivalent to a sim scenario (camera, mount, gains, source,
    /// desired view, the simulated vehicle's initial state).
    ConfigFromScenario {
        /// Sim scenario (TOML).
        #[arg(long)]
        scenario: PathBuf,
        /// Where to write the config.
        #[arg(long)]
        out: PathBuf,
        /// iceoryx2 service prefix.
        #[arg(long, default_value = "crossvs")]
        prefix: String,
    },
    /// Timing statistics of a flight log (wake-up latency, core time, frame to command).
    LogStats {
        /// The flight log (MCAP).
        log: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// The simulated vehicle of a config (`[link.sim]`) as its own process, for
    /// `link.kind = "sim_process"`: commands in, state and ground truth out over iceoryx2.
    SimVehicle {
        /// The servo config (its `[link.sim]`, control mode, mount and prefix).
        #[arg(long)]
        config: PathBuf,
        /// iceoryx2 service prefix; overrides `ipc.prefix`.
        #[arg(long)]
        prefix: Option<String>,
        /// Integration and publishing rate, Hz.
        #[arg(long, default_value_t = 200.0)]
        rate_hz: f64,
        /// iceoryx2 node name.
        #[arg(long, default_value = "crossvs-sim-vehicle")]
        node_name: String,
    },
    /// Rerun the core on a flight log and check the outputs are bit-identical.
    Replay {
        /// The flight log (MCAP).
        log: PathBuf,
    },
}

/// A valid frame for the latency benchmark: the source car seen from the desired view.
fn bench_frame(
    file: &crossvs_servo::config::ConfigFile,
    base: &std::path::Path,
) -> anyhow::Result<shm_schemas::KeypointFrame> {
    let car = crossvs_sim::cars::resolve_car(&file.source.car, base)?;
    let (_, desired) = file.load_inputs(base)?;
    let intrinsics = file
        .camera
        .resolve()
        .map_err(|e| anyhow::anyhow!("camera: {e}"))?;
    let camera = crossvs_sim::world::KeypointCamera::ideal(intrinsics);
    let placed = crossvs_sim::world::PlacedCar {
        model: car,
        world_from_car: firmware_core::geometry::Pose::identity(),
    };
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(0);
    Ok(camera.observe(&desired.source_from_camera, &placed, &mut rng, 0, 0, 0))
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    ipc::quiet_iceoryx2();
    match Cli::parse().command.execute() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("crossvs-servo: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

impl Command {
    fn execute(self) -> anyhow::Result<ExitCode> {
        match self {
            Command::Run {
                config,
                log,
                prefix,
                duration_s,
                node_name,
            } => {
                signals::install().context("installing the SIGINT/SIGTERM handler")?;
                let (file, _text) = crossvs_servo::config::ConfigFile::load(&config)?;
                let mut file = file;
                if let Some(p) = prefix {
                    file.ipc.prefix = p;
                }
                if let Some(d) = duration_s {
                    file.duration_s = d;
                }
                let base = config.parent().unwrap_or(std::path::Path::new("."));
                let resolved = file.resolve(base)?;
                let _ = load_config; // the one-call loader, for library users
                let summary = run(
                    &resolved,
                    &RunOptions {
                        log_path: log,
                        config_text: file.to_toml()?,
                        config_path: config.display().to_string(),
                        node_name,
                    },
                )?;
                let log_line = match (&summary.log, &summary.log_path) {
                    (Some(l), Some(p)) => format!(
                        "; flight log {}: {} records, {} dropped{}",
                        p.display(),
                        l.records,
                        l.dropped,
                        if summary.log_error.is_some() {
                            " (the writer failed)"
                        } else {
                            ""
                        }
                    ),
                    _ => String::new(),
                };
                eprintln!(
                    "crossvs-servo: stopped after {} ticks ({} overruns, {} skipped deadlines, {} frames received, {} rejected, state {}){}",
                    summary.ticks,
                    summary.overruns,
                    summary.skipped,
                    summary.frames_received,
                    summary.frames_rejected_host,
                    crossvs_servo::flightlog::state_name(summary.final_state),
                    log_line
                );
                if let Some(e) = summary.log_error {
                    // The flight went on; the record of it did not: not a success.
                    anyhow::bail!(
                        "{e}; the log holds the records before the failure (crossvs-servo \
                         log-stats reads it)"
                    );
                }
                Ok(ExitCode::SUCCESS)
            }
            Command::Demo {
                scenario,
                out,
                prefix,
                rate_hz,
                duration_s,
                no_plots,
                kill_perception_at_s,
                restart_after_s,
                sim_bin,
                fifo_priority,
                vehicle_process,
                bebop_emulator,
                emulator_bin,
                pcmd_on_new_setpoint,
                visual,
                model,
                perception_bin,
            } => {
                signals::install().context("installing the SIGINT/SIGTERM handler")?;
                let me = std::env::current_exe().context("locating this binary")?;
                let dir = me.parent().map(PathBuf::from).unwrap_or_default();
                let scenario = scenario.unwrap_or_else(|| {
                    crossvs_servo::demo::in_repository(crossvs_servo::demo::VISUAL_SCENARIO, &dir)
                });
                let options = crossvs_servo::demo::DemoOptions {
                    scenario,
                    out,
                    prefix: prefix
                        .unwrap_or_else(|| format!("crossvs/demo-{}", std::process::id())),
                    servo_bin: me.clone(),
                    sim_bin: sim_bin.unwrap_or_else(|| dir.join("crossvs-sim")),
                    rate_hz,
                    duration_s,
                    plots: !no_plots,
                    kill_perception_at_s,
                    restart_after_s,
                    perception_args: Vec::new(),
                    vehicle_process,
                    bebop_emulator: bebop_emulator
                        .then(|| emulator_bin.unwrap_or_else(|| dir.join("crossvs-bebop-emu"))),
                    pcmd_on_new_setpoint,
                    visual: visual.then(|| crossvs_servo::demo::VisualOptions {
                        perception_bin: perception_bin
                            .unwrap_or_else(|| dir.join("crossvs-perception")),
                        model: model.unwrap_or_else(|| {
                            crossvs_servo::demo::in_repository(crossvs_servo::demo::MODEL, &dir)
                        }),
                    }),
                    realtime: crossvs_servo::rate::RealtimeOptions {
                        fifo_priority,
                        ..Default::default()
                    },
                };
                let o = crossvs_servo::demo::run_demo(&options)?;
                let r = &o.result;
                println!(
                    "{} ({:?}, {} -> {}): {} after {} ticks ({:.1} s), final state {}",
                    r.scenario,
                    r.mode,
                    r.source_car,
                    r.target_car,
                    if r.converged {
                        "converged"
                    } else {
                        "NOT converged"
                    },
                    r.iterations,
                    r.duration_s,
                    r.final_state
                );
                println!(
                    "  final error vs ground truth: position {:.4} m ({:.3} % of {:.2} m), rotation {:.3} deg, yaw {:.3} deg, keypoints {:.2} px",
                    r.final_position_error_m, 100.0 * r.final_relative_position_error,
                    r.camera_target_distance_m, r.final_rotation_error_deg, r.final_yaw_error_deg,
                    r.final_keypoint_error_px
                );
                println!("  result: {}", o.written.result_json.display());
                println!("  flight log: {}", o.flight_log.display());
                if let Some(f) = &o.figure10 {
                    println!("  figure 10: {}", f.display());
                }
                for p in &o.written.plots {
                    println!("  plot: {}", p.display());
                }
                if let Some(e) = &o.written.plot_error {
                    println!("  plots skipped: {e}");
                }
                Ok(if r.converged {
                    ExitCode::SUCCESS
                } else {
                    ExitCode::from(3)
                })
            }
            Command::BenchJitter {
                rate_hz,
                seconds,
                fifo_priority,
                cpu,
                timer_slack_ns,
                spin_margin_us,
                json,
            } => {
                let rt = crossvs_servo::rate::RealtimeOptions {
                    fifo_priority,
                    cpu,
                    lock_memory: fifo_priority.is_some(),
                    timer_slack_ns,
                    spin_margin_us,
                };
                for r in rate_hz {
                    let ticks = (r * seconds).round().max(1.0) as u64;
                    let rep = crossvs_servo::bench::jitter(r, ticks, &rt)?;
                    if json {
                        println!("{}", serde_json::to_string(&rep)?);
                    } else {
                        let w = &rep.wake_latency;
                        println!(
                            "jitter {:>6.1} Hz, {} ticks: wake-up latency p50 {:.1} us, p99 {:.1} us, p99.9 {:.1} us, max {:.1} us; overruns {}, misses {} [{}]",
                            rep.rate_hz, w.samples, w.p50_us, w.p99_us, w.p999_us, w.max_us, rep.overruns, rep.misses, rep.realtime
                        );
                    }
                }
                Ok(ExitCode::SUCCESS)
            }
            Command::BenchLatency {
                config,
                rate_hz,
                frame_rate_hz,
                seconds,
                json,
            } => {
                let (file, _) = crossvs_servo::config::ConfigFile::load(&config)?;
                let base = config.parent().unwrap_or(std::path::Path::new("."));
                let frame = bench_frame(&file, base)?;
                for r in rate_hz {
                    let mut f = file.clone();
                    f.rate_hz = r;
                    let resolved = f.resolve(base)?;
                    let rep = crossvs_servo::bench::publish_to_command(
                        &resolved,
                        frame,
                        frame_rate_hz,
                        seconds,
                    )?;
                    if json {
                        println!("{}", serde_json::to_string(&rep)?);
                    } else {
                        let c = &rep.publish_to_command;
                        let v = &rep.publish_to_receive;
                        println!(
                            "latency at {:>6.1} Hz, frames at {:.1} Hz, {} frames: publish -> command p50 {:.1} us, p99 {:.1} us, max {:.1} us (publish -> receive p50 {:.1} us, p99 {:.1} us)",
                            rep.rate_hz, rep.frame_rate_hz, c.samples, c.p50_us, c.p99_us, c.max_us, v.p50_us, v.p99_us
                        );
                    }
                }
                Ok(ExitCode::SUCCESS)
            }
            Command::ConfigFromScenario {
                scenario,
                out,
                prefix,
            } => {
                let file = crossvs_sim::scenario::ScenarioFile::load(&scenario)?;
                let dir = scenario.parent().unwrap_or(std::path::Path::new("."));
                let resolved = file.resolve(dir)?;
                let config =
                    crossvs_servo::demo::config_from_scenario(&file, &resolved, dir, &prefix, None);
                let text = format!(
                    "# crossvs-servo config generated by `crossvs-servo config-from-scenario` from\n# {}\n# (the synthetic perception: crossvs-sim keypoints --scenario <that file>).\n\n{}",
                    scenario.display(),
                    config.to_toml()?
                );
                config.resolve(out.parent().unwrap_or(std::path::Path::new(".")))?;
                std::fs::write(&out, text).with_context(|| format!("writing {}", out.display()))?;
                println!("wrote {}", out.display());
                Ok(ExitCode::SUCCESS)
            }
            Command::LogStats { log, json } => {
                let contents = crossvs_servo::flightlog::read_log(&log)?;
                if !contents.end.is_complete() {
                    eprintln!("{}: {}", log.display(), contents.end);
                }
                let st = crossvs_servo::bench::log_stats(&contents.records);
                if json {
                    println!("{}", serde_json::to_string(&st)?);
                } else {
                    let p = |n: &str, x: &crossvs_servo::bench::Percentiles| {
                        println!(
                            "  {n:<22} p50 {:>9.1} us  p99 {:>9.1} us  p99.9 {:>9.1} us  max {:>9.1} us  ({} samples)",
                            x.p50_us, x.p99_us, x.p999_us, x.max_us, x.samples
                        )
                    };
                    println!(
                        "{}: {} ticks, {} overruns, {} skipped deadlines",
                        log.display(),
                        st.ticks,
                        st.overruns,
                        st.skipped
                    );
                    p("wake-up latency", &st.wake_latency);
                    p("core tick", &st.core);
                    p("loop body", &st.loop_work);
                    p("publish -> command", &st.publish_to_command);
                    p("capture -> command", &st.capture_to_command);
                    if st.command_to_datagram.samples > 0 {
                        p("command -> PCMD sent", &st.command_to_datagram);
                    }
                }
                Ok(ExitCode::SUCCESS)
            }
            Command::SimVehicle {
                config,
                prefix,
                rate_hz,
                node_name,
            } => {
                signals::install().context("installing the SIGINT/SIGTERM handler")?;
                let (mut file, _) = crossvs_servo::config::ConfigFile::load(&config)?;
                if let Some(p) = prefix {
                    file.ipc.prefix = p;
                }
                let base = config.parent().unwrap_or(std::path::Path::new("."));
                let resolved = file.resolve(base)?;
                let refused = crossvs_servo::run::run_sim_vehicle(&resolved, &node_name, rate_hz)?;
                eprintln!("crossvs-servo sim-vehicle: stopped ({refused} commands refused)");
                Ok(ExitCode::SUCCESS)
            }
            Command::Replay { log } => {
                let report = replay::replay(&log)?;
                if !report.log_end.is_complete() {
                    eprintln!(
                        "{}: {}; replaying the records before the cut",
                        log.display(),
                        report.log_end
                    );
                }
                if let Some(b) = &report.other_build {
                    eprintln!(
                        "note: the log was written by `{b}`, this is `{}`",
                        crossvs_servo::flightlog::BUILD_ID
                    );
                }
                match report.divergence {
                    None => {
                        println!(
                            "{}: {} ticks replayed, outputs bit-identical",
                            log.display(),
                            report.ticks
                        );
                        Ok(ExitCode::SUCCESS)
                    }
                    Some(d) => {
                        println!("{}: DIVERGED at {d}", log.display());
                        Ok(ExitCode::from(2))
                    }
                }
            }
        }
    }
}
