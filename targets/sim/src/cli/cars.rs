//! `crossvs-sim cars`: list the built-in cars, check a car file, or write the generated files.

use std::path::PathBuf;

use anyhow::Context;
use crossvs_sim::cars::{builtin_cars, write_builtin_files, CarModel};

/// Arguments of `crossvs-sim cars`.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    action: Action,
}

#[derive(clap::Subcommand, Debug)]
enum Action {
    /// Print the built-in cars and their dimensions.
    List,
    /// Load car files and report whether they are valid.
    Check {
        /// Car files (TOML).
        files: Vec<PathBuf>,
    },
    /// Write the ten generated built-in car files into a folder.
    Generate {
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
}

/// Runs `crossvs-sim cars`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.action {
        Action::List => {
            println!(
                "{:<14} {:<10} {:>8} {:>7} {:>8} {:>11}",
                "name", "class", "length", "width", "height", "wheelbase"
            );
            for c in builtin_cars()? {
                let d = c.dimensions;
                println!(
                    "{:<14} {:<10} {:>8.2} {:>7.2} {:>8.2} {:>11.2}",
                    c.name, c.class, d.length_m, d.width_m, d.height_m, d.wheelbase_m
                );
            }
        }
        Action::Check { files } => {
            for f in files {
                let c = CarModel::load(&f)?;
                println!("{}: ok ({}, {})", f.display(), c.name, c.class);
            }
        }
        Action::Generate { out } => {
            for p in
                write_builtin_files(&out).with_context(|| format!("writing {}", out.display()))?
            {
                println!("wrote {}", p.display());
            }
        }
    }
    Ok(())
}
