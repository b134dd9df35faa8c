//! Command-line interface: one module per subcommand.

mod cars;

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
}

impl Cli {
    /// Runs the chosen subcommand.
    pub fn run(self) -> anyhow::Result<()> {
        match self.command {
            Command::Cars(a) => cars::run(a),
        }
    }
}
