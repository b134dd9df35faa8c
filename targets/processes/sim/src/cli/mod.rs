//! Command-line interface: one module per subcommand.

mod camera_loop;
mod cars;
mod config_from_scenario;
mod dataset;
mod demo;
mod frames;
mod host;
mod keypoints;
mod render;
mod run;
mod sweep;
mod visual_sweep;

use clap::{Parser, Subcommand};

/// The crossvs synthetic world and experiments.
#[derive(Parser, Debug)]
#[command(name = "crossvs-sim", version, about)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// List, check or regenerate car files.
    Cars(cars::Args),
    /// Publish synthetic KeypointFrames over iceoryx2.
    Keypoints(keypoints::Args),
    /// Render the drone camera's images and publish them as CameraFrames over iceoryx2.
    Frames(frames::Args),
    /// One servo run from a scenario file.
    Run(run::Args),
    /// The Figure 8 experiment: final errors against keypoint noise.
    Sweep(sweep::Args),
    /// The multi-process closed loop: the servo, perception and the simulated vehicle (or
    /// the emulated Bebop) as separate processes over iceoryx2.
    Demo(demo::Args),
    /// The servo loop of a `link.kind = "sim"` config with its simulated vehicle in this
    /// process.
    Servo(crossvs_servo::run::RunArgs),
    /// The simulated vehicle of a config as its own process, for `link.kind =
    /// "sim_process"`.
    Vehicle(host::VehicleArgs),
    /// The paper's cases flown from projected keypoints and from pixels on the same
    /// scenarios and seeds, one table.
    VisualSweep(visual_sweep::Args),
    /// Write the servo config equivalent to a scenario (camera, mount, `[servo]`, source,
    /// desired view, the simulated vehicle's initial state).
    ConfigFromScenario(config_from_scenario::Args),
    /// Render one view of a car to a PNG file.
    Render(render::Args),
    /// Write a keypoint data set: rendered PNG images with COCO keypoint annotations.
    Dataset(dataset::Args),
}

impl Cli {
    /// Runs the chosen subcommand; its exit code.
    pub fn run(self) -> anyhow::Result<std::process::ExitCode> {
        let ok = |r: anyhow::Result<()>| r.map(|()| std::process::ExitCode::SUCCESS);
        match self.command {
            Command::Cars(a) => ok(cars::run(a)),
            Command::Keypoints(a) => ok(keypoints::main(a)),
            Command::Frames(a) => ok(frames::main(a)),
            Command::Demo(a) => demo::main(a),
            Command::Servo(a) => ok(host::servo(a)),
            Command::Vehicle(a) => ok(host::vehicle(a)),
            Command::VisualSweep(a) => ok(visual_sweep::main(a)),
            Command::ConfigFromScenario(a) => ok(config_from_scenario::main(a)),
            Command::Run(a) => ok(run::main(a)),
            Command::Sweep(a) => ok(sweep::main(a)),
            Command::Render(a) => ok(render::main(a)),
            Command::Dataset(a) => ok(dataset::main(a)),
        }
    }
}
