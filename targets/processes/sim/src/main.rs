//! `crossvs-sim`: the synthetic servo experiments. Subcommands live in `cli/`.

mod cli;

use clap::Parser;

fn main() -> std::process::ExitCode {
    match cli::Cli::parse().run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("crossvs-sim: error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
