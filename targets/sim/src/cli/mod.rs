//! Command-line interface: one module per subcommand.

#[cfg(feature = "ipc")]
mod camera_loop;
mod cars;
mod dataset;
mod demo;
#[cfg(feature = "ipc")]
mod frames;
#[cfg(feature = "ipc")]
mod keypoints;
mod render;
mod run;
mod sweep;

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
    /// The main demo: side view to front view across car instances.
    Demo(demo::Args),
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

impl Cli {
    /// Runs the chosen subcommand.
    pub fn run(self) -> anyhow::Result<()> {
        match self.command {
            Command::Cars(a) => cars::run(a),
            #[cfg(feature = "ipc")]
            Command::Keypoints(a) => keypoints::main(a),
            #[cfg(not(feature = "ipc"))]
            Command::Keypoints(_) => anyhow::bail!(
                "this crossvs-sim was built without the `ipc` feature, which `keypoints` needs \
                 (it publishes over iceoryx2): build it with \
                 `cargo build --release -p crossvs-sim --features ipc` (needs libclang), \
                 as ./scripts/demo.sh does"
            ),
            #[cfg(feature = "ipc")]
            Command::Frames(a) => frames::main(a),
            #[cfg(not(feature = "ipc"))]
            Command::Frames(_) => anyhow::bail!(
                "this crossvs-sim was built without the `ipc` feature, which `frames` needs \
                 (it publishes over iceoryx2): build it with \
                 `cargo build --release -p crossvs-sim --features ipc` (needs libclang)"
            ),
            Command::Run(a) => run::main(a),
            Command::Sweep(a) => sweep::main(a),
            Command::Demo(a) => demo::main(a),
            Command::Render(a) => render::main(a),
            Command::Dataset(a) => dataset::main(a),
        }
    }
}
