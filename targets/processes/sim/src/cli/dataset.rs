//! `crossvs-sim dataset`: a keypoint training set of rendered images (PNG) with COCO
//! keypoint annotations, in train / val / test splits.

use std::io::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use crossvs_render::dataset::realism::RealismRanges;
use crossvs_render::dataset::sample::ViewRanges;
use crossvs_render::dataset::{write_dataset, DatasetConfig, Progress};
use firmware_core::camera::CameraIntrinsics;

/// Arguments of `crossvs-sim dataset`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Output folder (manifest.json, <split>/images, <split>/annotations.json, cars/).
    #[arg(long)]
    out: PathBuf,
    /// Training images.
    #[arg(long)]
    train: usize,
    /// Validation images.
    #[arg(long)]
    val: usize,
    /// Test images.
    #[arg(long)]
    test: usize,
    /// Data set seed (image k of a split is a function of it, the split and k).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Rendering threads (the output does not depend on it).
    #[arg(long, default_value_t = 1)]
    jobs: usize,
    /// Camera realism per image: `random` (each effect and the H.264 round trip on or off
    /// at random, levels drawn per image), `all` (every effect in every image), `none`
    /// (an ideal camera, no compression).
    #[arg(long, default_value = "random", value_parser = ["random", "all", "none"])]
    realism: String,
    /// Folder of scikit-image's sample photos (`skimage/data` of the `scikit-image`
    /// package) for backdrops and ground textures; default: `$CROSSVS_PHOTOS`. Without it
    /// the images are procedural only.
    #[arg(long)]
    photos: Option<PathBuf>,
}

/// The photo library of `--photos` (or `$CROSSVS_PHOTOS`), saying what was found.
fn load_photos(
    arg: Option<PathBuf>,
) -> anyhow::Result<Option<std::sync::Arc<crossvs_render::photos::PhotoLibrary>>> {
    let Some(dir) = arg.or_else(|| std::env::var_os("CROSSVS_PHOTOS").map(PathBuf::from)) else {
        println!(
            "crossvs-sim dataset: no photographs (neither --photos nor CROSSVS_PHOTOS): backdrops and ground textures are procedural only; `pip install scikit-image` and pass --photos <site-packages>/skimage/data to add them"
        );
        return Ok(None);
    };
    let library = crossvs_render::photos::PhotoLibrary::load(&dir)?;
    if library.is_empty() {
        println!(
            "crossvs-sim dataset: no photographs in {} (looked for {}): backdrops and ground textures are procedural only",
            dir.display(),
            library.missing.join(", ")
        );
        return Ok(None);
    }
    println!(
        "crossvs-sim dataset: photographs from {}: {}{}",
        dir.display(),
        library.files.join(", "),
        if library.missing.is_empty() {
            String::new()
        } else {
            format!(" (missing: {})", library.missing.join(", "))
        }
    );
    Ok(Some(std::sync::Arc::new(library)))
}

fn hms(seconds: f64) -> String {
    let s = seconds.max(0.0).round() as u64;
    format!("{}:{:02}:{:02}", s / 3600, (s / 60) % 60, s % 60)
}

/// Runs `crossvs-sim dataset`.
pub fn main(args: Args) -> anyhow::Result<()> {
    let config = DatasetConfig {
        out: args.out.clone(),
        counts: [args.train, args.val, args.test],
        seed: args.seed,
        jobs: args.jobs,
        camera: CameraIntrinsics::bebop2(),
        views: ViewRanges::default(),
        realism: match args.realism.as_str() {
            "all" => RealismRanges::everything(),
            "none" => RealismRanges::none(),
            _ => RealismRanges::default(),
        },
        photos: load_photos(args.photos.clone())?,
    };
    let total: usize = config.counts.iter().sum();
    println!(
        "crossvs-sim dataset: {} train, {} val, {} test images into {} (seed {}, {} thread(s), camera realism {})",
        args.train,
        args.val,
        args.test,
        args.out.display(),
        args.seed,
        args.jobs,
        args.realism
    );
    let started = Instant::now();
    let mut last = Instant::now();
    write_dataset(&config, |p: &Progress| {
        let now = Instant::now();
        let finished = p.done == p.total;
        if now.duration_since(last).as_secs_f64() < 5.0 && !finished {
            return;
        }
        last = now;
        let elapsed = started.elapsed().as_secs_f64();
        let rate = p.done_all as f64 / elapsed.max(1e-9);
        let left = (p.total_all - p.done_all) as f64 / rate.max(1e-9);
        println!(
            "{:<5} {:>7}/{:<7} all {:>7}/{:<7} ({:5.1} %)  {:6.1} img/s  elapsed {}  left {}",
            p.split.name(),
            p.done,
            p.total,
            p.done_all,
            p.total_all,
            100.0 * p.done_all as f64 / total.max(1) as f64,
            rate,
            hms(elapsed),
            hms(left)
        );
        let _ = std::io::stdout().flush();
    })?;
    println!(
        "done: {total} images in {} ({:.1} ms per image per thread)",
        hms(started.elapsed().as_secs_f64()),
        started.elapsed().as_secs_f64() * 1e3 * args.jobs as f64 / total.max(1) as f64
    );
    Ok(())
}
