//! `crossvs-sim`: the synthetic servo experiments. Subcommands live in `cli/`.

mod cli;

use clap::Parser;

fn main() -> anyhow::Result<()> {
    cli::Cli::parse().run()
}
