//! Command-line interface: one module per subcommand.

#[cfg(feature = "ipc")]
mod camera_loop;
mod cars;
mod config_from_scenario;
mod dataset;
#[cfg(feature = "ipc")]
mod demo;
#[cfg(feature = "ipc")]
mod frames;
#[cfg(feature = "ipc")]
mod host;
#[cfg(feature = "ipc")]
mod keypoints;
mod render;
mod run;
mod sweep;
#[cfg(feature = "ipc")]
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
    /// Publish synthetic KeypointFrames over iceoryx2 (feature `ipc`).
    #[cfg(feature = "ipc")]
    Keypoints(keypoints::Args),
    /// Publish synthetic KeypointFrames over iceoryx2 (this build lacks feature `ipc`).
    #[cfg(not(feature = "ipc"))]
    Keypoints(MissingFeature),
    /// Render the drone camera's images and publish them as CameraFrames over iceoryx2
    /// (feature `ipc`).
    #[cfg(feature = "ipc")]
    Frames(frames::Args),
    /// Render the drone camera's images over iceoryx2 (this build lacks feature `ipc`).
    #[cfg(not(feature = "ipc"))]
    Frames(MissingFeature),
    /// One servo run from a scenario file.
    Run(run::Args),
    /// The Figure 8 experiment: final errors against keypoint noise.
    Sweep(sweep::Args),
    /// The multi-process closed loop: the servo, perception and the simulated vehicle (or
    /// the emulated Bebop) as separate processes over iceoryx2 (feature `ipc`).
    #[cfg(feature = "ipc")]
    Demo(demo::Args),
    /// The multi-process closed loop (this build lacks feature `ipc`).
    #[cfg(not(feature = "ipc"))]
    Demo(MissingFeature),
    /// The servo loop of a `link.kind = "sim"` config with its simulated vehicle in this
    /// process (feature `ipc`).
    #[cfg(feature = "ipc")]
    Servo(crossvs_servo::run::RunArgs),
    /// The servo hosted with its simulated vehicle (this build lacks feature `ipc`).
    #[cfg(not(feature = "ipc"))]
    Servo(MissingFeature),
    /// The simulated vehicle of a config as its own process, for `link.kind =
    /// "sim_process"` (feature `ipc`).
    #[cfg(feature = "ipc")]
    Vehicle(host::VehicleArgs),
    /// The simulated vehicle process (this build lacks feature `ipc`).
    #[cfg(not(feature = "ipc"))]
    Vehicle(MissingFeature),
    /// The paper's cases flown from projected keypoints and from pixels on the same
    /// scenarios and seeds, one table (feature `ipc`).
    #[cfg(feature = "ipc")]
    VisualSweep(visual_sweep::Args),
    /// The visual sweep (this build lacks feature `ipc`).
    #[cfg(not(feature = "ipc"))]
    VisualSweep(MissingFeature),
    /// Write the servo config equivalent to a scenario (camera, mount, `[servo]`, source,
    /// desired view, the simulated vehicle's initial state).
    ConfigFromScenario(config_from_scenario::Args),
    /// Render one view of a car to a PNG file.
    Render(render::Args),
    /// Write a keypoint data set: rendered PNG images with COCO keypoint annotations.
    Dataset(dataset::Args),
}

/// The arguments of a subcommand this build does not have: taken as they come, so that the
/// error says which feature is missing instead of which argument is unknown.
#[cfg(not(feature = "ipc"))]
#[derive(clap::Args, Debug)]
struct MissingFeature {
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
    args: Vec<String>,
}

/// The error of a subcommand this build lacks: which feature, and how to build it.
#[cfg(not(feature = "ipc"))]
fn missing_ipc(subcommand: &str) -> anyhow::Error {
    anyhow::anyhow!(
        "this crossvs-sim was built without the `ipc` feature, which `{subcommand}` needs (it \
         talks iceoryx2): build it with `cargo build --release -p crossvs-sim --features ipc` \
         (needs libclang), as ./scripts/demo.sh does"
    )
}

impl Cli {
    /// Runs the chosen subcommand; its exit code.
    pub fn run(self) -> anyhow::Result<std::process::ExitCode> {
        let ok = |r: anyhow::Result<()>| r.map(|()| std::process::ExitCode::SUCCESS);
        match self.command {
            Command::Cars(a) => ok(cars::run(a)),
            #[cfg(feature = "ipc")]
            Command::Keypoints(a) => ok(keypoints::main(a)),
            #[cfg(not(feature = "ipc"))]
            Command::Keypoints(_) => Err(missing_ipc("keypoints")),
            #[cfg(feature = "ipc")]
            Command::Frames(a) => ok(frames::main(a)),
            #[cfg(not(feature = "ipc"))]
            Command::Frames(_) => Err(missing_ipc("frames")),
            #[cfg(feature = "ipc")]
            Command::Demo(a) => demo::main(a),
            #[cfg(not(feature = "ipc"))]
            Command::Demo(_) => Err(missing_ipc("demo")),
            #[cfg(feature = "ipc")]
            Command::Servo(a) => ok(host::servo(a)),
            #[cfg(not(feature = "ipc"))]
            Command::Servo(_) => Err(missing_ipc("servo")),
            #[cfg(feature = "ipc")]
            Command::Vehicle(a) => ok(host::vehicle(a)),
            #[cfg(not(feature = "ipc"))]
            Command::Vehicle(_) => Err(missing_ipc("vehicle")),
            #[cfg(feature = "ipc")]
            Command::VisualSweep(a) => ok(visual_sweep::main(a)),
            #[cfg(not(feature = "ipc"))]
            Command::VisualSweep(_) => Err(missing_ipc("visual-sweep")),
            Command::ConfigFromScenario(a) => ok(config_from_scenario::main(a)),
            Command::Run(a) => ok(run::main(a)),
            Command::Sweep(a) => ok(sweep::main(a)),
            Command::Render(a) => ok(render::main(a)),
            Command::Dataset(a) => ok(dataset::main(a)),
        }
    }
}
