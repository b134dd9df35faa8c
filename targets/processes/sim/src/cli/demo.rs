//! `crossvs-sim demo`: the multi-process closed loop ([`crossvs_sim::demo`]): the servo
//! hosted with the simulated vehicle (or the flight binary against a vehicle process or the
//! emulated Bebop), the synthetic or visual perception, judged against the simulator's
//! ground truth.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

/// Arguments of `crossvs-sim demo`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Sim scenario (TOML), e.g. targets/processes/sim/scenarios/demo_side_to_front.toml (with
    /// --visual, default targets/processes/sim/scenarios/demo_visual.toml in the repository).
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
    /// Longest run, seconds (simulated with --lockstep; default: the scenario's duration).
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
    /// The crossvs-sim binary whose `servo`, `vehicle`, `keypoints` and `frames` the demo
    /// starts (default: this one).
    #[arg(long)]
    sim_bin: Option<PathBuf>,
    /// The crossvs-servo binary (default: next to this one).
    #[arg(long)]
    servo_bin: Option<PathBuf>,
    /// SCHED_FIFO priority for the servo loop.
    #[arg(long)]
    fifo_priority: Option<u8>,
    /// Fly the flight binary (`crossvs-servo run`) against the simulated vehicle in its own
    /// process (`crossvs-sim vehicle`, over iceoryx2) instead of the servo hosted with the
    /// vehicle in one process (`crossvs-sim servo`).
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
    /// Fly an emulated PX4 (or, with --autopilot ardupilot, ArduPilot) autopilot
    /// (`crossvs-mavlink-emu`, built with its `iceoryx2` feature) over MAVLink 2/UDP through
    /// the MAVLink link instead of the simulated vehicle.
    #[arg(long, conflicts_with_all = ["vehicle_process", "bebop_emulator"])]
    mavlink_emulator: bool,
    /// With --mavlink-emulator: which autopilot it behaves as.
    #[arg(long, value_enum, default_value_t = AutopilotArg::Px4, requires = "mavlink_emulator")]
    autopilot: AutopilotArg,
    /// The crossvs-mavlink-emu binary (default: next to this one).
    #[arg(long, requires = "mavlink_emulator")]
    mavlink_emulator_bin: Option<PathBuf>,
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
    /// With --visual: fly in simulated time, every frame rendered and detected by
    /// `crossvs-perception run` before the clock moves on (the servo and the vehicle in this
    /// process), so the flight does not depend on this machine's speed.
    #[arg(long, requires = "visual", conflicts_with_all = ["vehicle_process", "bebop_emulator", "mavlink_emulator"])]
    lockstep: bool,
}

/// `--autopilot`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum AutopilotArg {
    /// PX4: OFFBOARD.
    Px4,
    /// ArduCopter: GUIDED.
    Ardupilot,
}

/// Runs `crossvs-sim demo`; the exit code is 3 when the run did not converge.
pub fn main(args: Args) -> anyhow::Result<ExitCode> {
    super::host::init_logging();
    let Args {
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
        mavlink_emulator,
        autopilot,
        mavlink_emulator_bin,
        visual,
        model,
        perception_bin,
        servo_bin,
        lockstep,
    } = args;
    crossvs_servo::signals::install().context("installing the SIGINT/SIGTERM handler")?;
    let me = std::env::current_exe().context("locating this binary")?;
    let dir = me.parent().map(PathBuf::from).unwrap_or_default();
    let scenario = scenario.unwrap_or_else(|| {
        crossvs_sim::demo::in_repository(crossvs_sim::demo::VISUAL_SCENARIO, &dir)
    });
    let options = crossvs_sim::demo::DemoOptions {
        rate_hz,
        duration_s,
        plots: !no_plots,
        kill_perception_at_s,
        restart_after_s,
        vehicle_process,
        bebop_emulator: bebop_emulator
            .then(|| emulator_bin.unwrap_or_else(|| dir.join("crossvs-bebop-emu"))),
        pcmd_on_new_setpoint,
        mavlink_emulator: mavlink_emulator.then(|| crossvs_sim::demo::MavlinkEmulator {
            binary: mavlink_emulator_bin.unwrap_or_else(|| dir.join("crossvs-mavlink-emu")),
            autopilot: match autopilot {
                AutopilotArg::Px4 => crossvs_sim::demo::EmulatedAutopilot::Px4,
                AutopilotArg::Ardupilot => crossvs_sim::demo::EmulatedAutopilot::ArduPilot,
            },
        }),
        visual: visual.then(|| crossvs_sim::demo::VisualOptions {
            perception_bin: perception_bin.unwrap_or_else(|| dir.join("crossvs-perception")),
            model: model.unwrap_or_else(|| {
                crossvs_sim::demo::in_repository(crossvs_sim::demo::MODEL, &dir)
            }),
        }),
        progress: true,
        realtime: crossvs_config::realtime::RealtimeOptions {
            fifo_priority,
            ..Default::default()
        },
        ..crossvs_sim::demo::DemoOptions::new(
            scenario,
            out,
            prefix.unwrap_or_else(|| format!("crossvs/demo-{}", std::process::id())),
            servo_bin.unwrap_or_else(|| dir.join("crossvs-servo")),
            sim_bin.unwrap_or_else(|| me.clone()),
        )
    };
    if let (true, Some(visual)) = (lockstep, &options.visual) {
        let o = crossvs_sim::lockstep::run_lockstep(&crossvs_sim::lockstep::LockstepOptions {
            scenario: options.scenario.clone(),
            out: options.out.clone(),
            prefix: options.prefix.clone(),
            visual: visual.clone(),
            plots: options.plots,
            duration_s: options.duration_s,
            rate_hz: options.rate_hz,
            frame_timeout: std::time::Duration::from_secs(10),
        })?;
        let r = &o.result;
        super::run::print_headline(r);
        let c = &o.counts;
        println!(
            "  {} frames in {:.0} s: render {:.1} ms, perception {:.1} ms a frame; {} not \
             rendered, {} unanswered",
            c.frames,
            o.wall_s,
            1e3 * c.render_s / c.frames.max(1) as f64,
            1e3 * c.perception_s / c.frames.max(1) as f64,
            c.not_rendered,
            c.unanswered
        );
        println!("  result: {}", o.written.result_json.display());
        if let Some(f) = &o.figure10 {
            println!("  figure 10: {}", f.display());
        }
        for p in &o.written.plots {
            println!("  plot: {}", p.display());
        }
        return Ok(if r.converged {
            ExitCode::SUCCESS
        } else {
            ExitCode::from(3)
        });
    }
    let o = crossvs_sim::demo::run_demo(&options)?;
    let r = &o.result;
    super::run::print_headline(r);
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
