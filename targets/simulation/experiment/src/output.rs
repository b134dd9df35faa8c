//! A run's directory: `result.json`, `timeseries.csv` and the plots.

use std::path::{Path, PathBuf};

use crate::error::ExperimentError;
use crate::run::RunOutput;
use crate::timeseries::to_csv;

/// Files written by [`write_run`].
#[derive(Clone, Debug)]
pub struct WrittenRun {
    /// `result.json`.
    pub result_json: PathBuf,
    /// `timeseries.csv`.
    pub timeseries_csv: PathBuf,
    /// The PNG plots written.
    pub plots: Vec<PathBuf>,
    /// Why the plots were not drawn, if they were not.
    pub plot_error: Option<String>,
}

fn write_file(path: PathBuf, data: &[u8]) -> Result<PathBuf, ExperimentError> {
    std::fs::write(&path, data).map_err(|source| ExperimentError::Io {
        path: path.clone(),
        source,
    })?;
    Ok(path)
}

/// Writes `result.json`, `timeseries.csv` and (with `plots`) the PNG plots into `dir`.
pub fn write_run(
    dir: &Path,
    output: &RunOutput,
    plots: bool,
) -> Result<WrittenRun, ExperimentError> {
    std::fs::create_dir_all(dir).map_err(|source| ExperimentError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut json = serde_json::to_string_pretty(&output.result).unwrap_or_default();
    json.push('\n');
    let result_json = write_file(dir.join("result.json"), json.as_bytes())?;
    let timeseries_csv = write_file(
        dir.join("timeseries.csv"),
        to_csv(&output.records).as_bytes(),
    )?;
    let (plots, plot_error) = if plots {
        match crate::plots::plot_run(dir, output) {
            Ok(p) => (p, None),
            Err(e) => (Vec::new(), Some(e.to_string())),
        }
    } else {
        (Vec::new(), None)
    };
    Ok(WrittenRun {
        result_json,
        timeseries_csv,
        plots,
        plot_error,
    })
}
