#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

pub mod alloc_count;
pub mod allocbench;
pub mod babench;
pub mod corebench;
pub mod coretick;
pub mod e2e;
pub mod ipc;
pub mod jitter;
#[cfg(feature = "perception")]
pub mod perception;
pub mod plot;
pub mod pnpbench;
pub mod renderbench;
pub mod report;
pub mod stats;
pub mod wire;

use std::path::Path;

use report::Section;

/// Draws one plot into `dir/file` with `draw`, and records it in `section` (or, when it
/// cannot be drawn, a note saying why).
pub fn add_plot(
    section: &mut Section,
    dir: &Path,
    file: &str,
    draw: impl FnOnce(&Path) -> Result<(), crossvs_plot::PlotError>,
) {
    if let Err(e) = std::fs::create_dir_all(dir) {
        section.notes.push(format!(
            "plot {file} skipped: creating {}: {e}",
            dir.display()
        ));
        return;
    }
    match draw(&dir.join(file)) {
        Ok(()) => section.plots.push(file.to_string()),
        Err(e) => section.notes.push(format!("plot {file} skipped: {e}")),
    }
}
