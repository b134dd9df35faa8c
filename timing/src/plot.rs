//! Histogram plots (PNG) through plotters with the `ab_glyph` text backend.
//!
//! plotters' `ab_glyph` backend loads no system fonts: a TrueType file is read once and
//! registered as "sans-serif" ([`register_font`]). Without a font no plot can carry text,
//! so [`plot_distributions`] then refuses with [`PlotError::NoFont`] and the benchmark
//! notes that its plot was skipped.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::FontStyle;

use crate::stats::LatencyHistogram;

/// Where Debian's fonts-dejavu-core puts its sans-serif font.
pub const DEFAULT_FONT_PATH: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

/// Why a plot was not written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// No font was registered (see [`register_font`]).
    #[error("no font registered for plot text ({0})")]
    NoFont(String),
    /// plotters failed while drawing or encoding.
    #[error("drawing {path}: {message}")]
    Draw {
        /// The PNG being written.
        path: PathBuf,
        /// plotters' error.
        message: String,
    },
}

static FONT: OnceLock<Result<(), String>> = OnceLock::new();

/// Registers the TrueType font at `path` as plotters' "sans-serif", once per process.
/// Later calls return the first call's outcome.
pub fn register_font(path: &Path) -> Result<(), PlotError> {
    FONT.get_or_init(|| {
        let bytes = std::fs::read(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
        // plotters keeps a `&'static` reference to the font: the bytes live for the process.
        let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
            .map_err(|_| format!("{} is not a TrueType/OpenType font", path.display()))
    })
    .clone()
    .map_err(PlotError::NoFont)
}

fn font_ready() -> Result<(), PlotError> {
    match FONT.get() {
        Some(Ok(())) => Ok(()),
        Some(Err(e)) => Err(PlotError::NoFont(e.clone())),
        None => Err(PlotError::NoFont(
            "register_font was not called".to_string(),
        )),
    }
}

const PALETTE: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(23, 190, 207),
];

/// Draws the series' legend in the chart's corner and writes the picture.
fn legend_and_write<'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'a>, CT>,
    root: &DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>,
) -> Result<(), DrawingAreaErrorKind<<BitMapBackend<'a> as DrawingBackend>::ErrorType>> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()?;
    root.present()
}

/// A histogram bin: (low ns, high ns, count).
type Bin = (f64, f64, u64);

/// Plots several latency distributions on one chart (log latency in us against log count,
/// one step line per series) and writes it as a PNG at `path`.
pub fn plot_distributions(
    path: &Path,
    title: &str,
    series: &[(String, &LatencyHistogram)],
) -> Result<(), PlotError> {
    font_ready()?;
    let draw_err = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let mut lo = f64::INFINITY;
    let mut hi = 0.0f64;
    let mut top = 1u64;
    let binned: Vec<(String, Vec<Bin>)> = series
        .iter()
        .map(|(name, h)| {
            let bins = h.log_bins(80);
            for (a, b, c) in &bins {
                lo = lo.min(*a);
                hi = hi.max(*b);
                top = top.max(*c);
            }
            (name.clone(), bins)
        })
        .collect();
    if !lo.is_finite() || hi <= lo {
        lo = 1.0;
        hi = 1_000.0;
    }
    let (x_lo, x_hi) = (lo / 1e3 * 0.9, hi / 1e3 * 1.1);
    let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(
            (x_lo..x_hi).log_scale(),
            (0.8f64..(top as f64 * 2.0)).log_scale(),
        )
        .map_err(|e| draw_err(&e))?;
    chart
        .configure_mesh()
        .x_desc("latency (us, log scale)")
        .y_desc("samples per bin (log scale)")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| draw_err(&e))?;
    for (i, (name, bins)) in binned.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        let mut points = Vec::with_capacity(bins.len() * 2);
        for (a, b, c) in bins {
            let y = (*c as f64).max(0.8);
            points.push((a / 1e3, y));
            points.push((b / 1e3, y));
        }
        chart
            .draw_series(LineSeries::new(points, color.stroke_width(2)))
            .map_err(|e| draw_err(&e))?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
    }
    legend_and_write(&mut chart, &root).map_err(|e| draw_err(&e))
}

/// Plots `(x, y)` series as lines with points (linear axes), for scaling tables.
pub fn plot_lines(
    path: &Path,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    series: &[(String, Vec<(f64, f64)>)],
) -> Result<(), PlotError> {
    font_ready()?;
    let draw_err = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let (mut x_hi, mut y_hi) = (1.0f64, 1e-9f64);
    for (_, pts) in series {
        for (x, y) in pts {
            x_hi = x_hi.max(*x);
            y_hi = y_hi.max(*y);
        }
    }
    let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..x_hi * 1.05, 0.0..y_hi * 1.1)
        .map_err(|e| draw_err(&e))?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| draw_err(&e))?;
    for (i, (name, pts)) in series.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
            .map_err(|e| draw_err(&e))?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
        chart
            .draw_series(pts.iter().map(|p| Circle::new(*p, 4, color.filled())))
            .map_err(|e| draw_err(&e))?;
    }
    legend_and_write(&mut chart, &root).map_err(|e| draw_err(&e))
}
