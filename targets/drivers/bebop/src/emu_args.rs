//! The command-line arguments both vehicle emulators take (`crossvs-bebop-emu` and
//! `crossvs-mavlink-emu`): where the vehicle starts, its flight model, and its true pose on
//! iceoryx2.

use std::path::PathBuf;

use crate::emu::ModelParams;
use crate::truth::{TruthError, TruthPublisher};

/// The simulated vehicle's start, model and ground-truth publishing (`#[command(flatten)]`).
#[derive(Debug, clap::Args)]
pub struct VehicleArgs {
    /// Start position in the world frame (x north, y west, z up), m (the MAVLink emulator's
    /// local frame has its origin there).
    #[arg(long, num_args = 3, value_names = ["X", "Y", "Z"], default_values_t = [0.0, 0.0, 0.0], allow_negative_numbers = true)]
    pub start: Vec<f64>,
    /// Start heading in the world frame, degrees counter-clockwise from north (x).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub start_yaw_deg: f64,
    /// Battery at start, percent.
    #[arg(long, default_value_t = 100.0)]
    pub battery: f64,
    /// Flight model constants as TOML (fields of `crossvs_bebop::emu::ModelParams`; missing
    /// ones default).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Publish the true pose as `GroundTruthPose` on iceoryx2 (needs the `iceoryx2` feature).
    #[cfg_attr(
        not(feature = "iceoryx2"),
        doc = "This build lacks feature `iceoryx2`."
    )]
    #[arg(long)]
    pub iceoryx2: bool,
    /// iceoryx2 service of the true pose (a run's `<prefix>/sim/ground_truth`).
    #[arg(long, default_value = shm_schemas::GROUND_TRUTH_SERVICE)]
    pub ground_truth_service: String,
}

impl VehicleArgs {
    /// The start position, m (clap gives exactly three values).
    pub fn start_m(&self) -> [f64; 3] {
        [self.start[0], self.start[1], self.start[2]]
    }

    /// The flight model: `--model`'s file, else the defaults.
    pub fn model_params(&self) -> Result<ModelParams, String> {
        let Some(path) = &self.model else {
            return Ok(ModelParams::default());
        };
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// The true-pose publisher when `--iceoryx2` asks for one.
    pub fn truth_publisher(&self) -> Result<Option<TruthPublisher>, TruthError> {
        TruthPublisher::open_if(self.iceoryx2, &self.ground_truth_service)
    }
}
