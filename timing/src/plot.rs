//! Histogram and line plots (PNG) through plotters, in the one plot style (`crossvs-plot`:
//! its palette, its font). The binary registers the font of `--font` once
//! ([`crossvs_plot::register_font`]); without one no plot can carry text, so the plots are
//! then refused with [`PlotError::NoFont`] and the benchmark notes that its plot was
//! skipped.

use std::path::Path;

use crossvs_plot::{draw_png, font_ready, series_colour, PlotError, FONT_FAMILY};
use plotters::prelude::*;

use crate::stats::LatencyHistogram;

/// Draws the series' legend in the chart's corner and writes the picture.
fn legend_and_write<'a, CT: CoordTranslate>(
    chart: &mut ChartContext<'a, BitMapBackend<'a>, CT>,
    root: &DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>,
) -> Result<(), DrawingAreaErrorKind<<BitMapBackend<'a> as DrawingBackend>::ErrorType>> {
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font((FONT_FAMILY, 14))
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
    draw_png(path, |path| {
        let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FONT_FAMILY, 22))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(60)
            .build_cartesian_2d(
                (x_lo..x_hi).log_scale(),
                (0.8f64..(top as f64 * 2.0)).log_scale(),
            )?;
        chart
            .configure_mesh()
            .x_desc("latency (us, log scale)")
            .y_desc("samples per bin (log scale)")
            .label_style((FONT_FAMILY, 14))
            .draw()?;
        for (i, (name, bins)) in binned.iter().enumerate() {
            let color = series_colour(i);
            let mut points = Vec::with_capacity(bins.len() * 2);
            for (a, b, c) in bins {
                let y = (*c as f64).max(0.8);
                points.push((a / 1e3, y));
                points.push((b / 1e3, y));
            }
            chart
                .draw_series(LineSeries::new(points, color.stroke_width(2)))?
                .label(name.as_str())
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        legend_and_write(&mut chart, &root)?;
        Ok(())
    })
    .map(|_| ())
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
    let (mut x_hi, mut y_hi) = (1.0f64, 1e-9f64);
    for (_, pts) in series {
        for (x, y) in pts {
            x_hi = x_hi.max(*x);
            y_hi = y_hi.max(*y);
        }
    }
    draw_png(path, |path| {
        let root = BitMapBackend::new(path, (1000, 600)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, (FONT_FAMILY, 22))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..x_hi * 1.05, 0.0..y_hi * 1.1)?;
        chart
            .configure_mesh()
            .x_desc(x_desc)
            .y_desc(y_desc)
            .label_style((FONT_FAMILY, 14))
            .draw()?;
        for (i, (name, pts)) in series.iter().enumerate() {
            let color = series_colour(i);
            chart
                .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))?
                .label(name.as_str())
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2))
                });
            chart.draw_series(pts.iter().map(|p| Circle::new(*p, 4, color.filled())))?;
        }
        legend_and_write(&mut chart, &root)?;
        Ok(())
    })
    .map(|_| ())
}
