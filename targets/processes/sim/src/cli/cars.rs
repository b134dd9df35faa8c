//! `crossvs-sim cars`: list the built-in cars, check a car file, or write the generated files.

use std::path::PathBuf;

use anyhow::Context;
use crossvs_world::cars::{builtin_cars, write_builtin_files, CarModel};
use crossvs_world::procedural::{random_cars, ShapeRanges};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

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
    /// Write procedurally varied car files (`crossvs_world::procedural`) into a folder.
    Procedural {
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// How many cars.
        #[arg(long, default_value_t = 10)]
        count: usize,
        /// Seed of the shapes.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Name prefix (`<prefix>_000`, ...; `[a-z0-9_]+`).
        #[arg(long, default_value = "gen")]
        prefix: String,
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
        Action::Procedural {
            out,
            count,
            seed,
            prefix,
        } => {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let cars = random_cars(&prefix, count, &[], &ShapeRanges::default(), &mut rng)?;
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            for c in cars {
                let path = out.join(format!("{}.toml", c.name));
                std::fs::write(&path, c.to_toml())
                    .with_context(|| format!("writing {}", path.display()))?;
                let d = c.dimensions;
                println!(
                    "wrote {} ({}, {:.2} x {:.2} x {:.2} m)",
                    path.display(),
                    c.description,
                    d.length_m,
                    d.width_m,
                    d.height_m
                );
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
