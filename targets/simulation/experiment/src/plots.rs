//! PNG plots like the paper's Figures 6-8, drawn with plotters in the one plot style
//! (`crossvs-plot`: its palette, its font). Without a font the plots are skipped with
//! [`PlotError::NoFont`]; results and CSVs are unaffected.

use std::path::{Path, PathBuf};

use crossvs_plot::{
    draw_png, ensure_font, series_colour, DrawResult, PlotError, BLUE, CYAN, FONT_FAMILY, GREEN,
    GREY, ORANGE, PURPLE, RED,
};
use firmware_core::category::CAR;
use firmware_core::geometry::Pose;
use firmware_core::nalgebra::{Point3, Vector3};
use plotters::prelude::*;

use crate::run::RunOutput;
use crate::tick::RunTick;

fn range_of(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-9);
    (lo - pad, hi + pad)
}

fn centre(p: &Pose) -> Point3<f64> {
    Point3::from(p.translation.vector)
}

fn optical_axis(p: &Pose, length: f64) -> [Point3<f64>; 2] {
    let c = centre(p);
    [c, c + p.rotation * Vector3::z() * length]
}

/// Draws `trajectory.png`, `velocity.png` and `error.png` for a run into `dir`.
pub fn plot_run(dir: &Path, run: &RunOutput) -> Result<Vec<PathBuf>, PlotError> {
    ensure_font()?;
    let title = format!(
        "{}: {} -> {} ({:?})",
        run.result.scenario, run.result.source_car, run.result.target_car, run.result.mode
    );
    Ok(vec![
        draw_png(&dir.join("trajectory.png"), |p| trajectory(p, run, &title))?,
        draw_png(&dir.join("velocity.png"), |p| {
            velocity(p, &run.records, &title)
        })?,
        draw_png(&dir.join("error.png"), |p| errors(p, &run.records, &title))?,
    ])
}

fn trajectory(path: &Path, run: &RunOutput, title: &str) -> DrawResult {
    let root = BitMapBackend::new(path, (1600, 800)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, (FONT_FAMILY, 24))?;
    let (left, right) = root.split_horizontally(800);
    let cams: Vec<Point3<f64>> = run
        .records
        .iter()
        .map(|r| centre(&r.world_from_camera))
        .collect();
    let car = &run.truth.target_keypoints_world;
    let desired = &run.truth.world_from_desired_camera;
    let start = run
        .records
        .first()
        .map(|r| r.world_from_camera)
        .unwrap_or(*desired);
    let end = run
        .records
        .last()
        .map(|r| r.world_from_camera)
        .unwrap_or(*desired);
    let all: Vec<Point3<f64>> = cams
        .iter()
        .chain(car.iter())
        .copied()
        .chain([centre(desired)])
        .collect();
    // One span for every axis: equal aspect.
    let (xs, ys, zs) = (
        range_of(all.iter().map(|p| p.x)),
        range_of(all.iter().map(|p| p.y)),
        range_of(all.iter().map(|p| p.z)),
    );
    let span = (xs.1 - xs.0).max(ys.1 - ys.0).max(zs.1 - zs.0);
    let mid = |r: (f64, f64)| 0.5 * (r.0 + r.1);
    let r = |m: f64| (m - 0.5 * span)..(m + 0.5 * span);
    let axis_len = 0.08 * span;

    // 3D view (plotters' 3D y axis is up: plot (x, z, y) of the world).
    {
        let mut chart = ChartBuilder::on(&left)
            .caption("camera trajectory (3D)", (FONT_FAMILY, 20))
            .margin(20)
            .build_cartesian_3d(r(mid(xs)), r(mid(zs)), r(mid(ys)))?;
        chart.with_projection(|mut pb| {
            pb.yaw = 0.6;
            pb.pitch = 0.35;
            pb.scale = 0.85;
            pb.into_matrix()
        });
        chart
            .configure_axes()
            .light_grid_style(RGBColor(230, 230, 230))
            .max_light_lines(4)
            .draw()?;
        let p3 = |p: &Point3<f64>| (p.x, p.z, p.y);
        for &(a, b) in CAR.wireframe {
            chart.draw_series(LineSeries::new(
                [p3(&car[a as usize]), p3(&car[b as usize])],
                GREY.stroke_width(2),
            ))?;
        }
        chart
            .draw_series(LineSeries::new(cams.iter().map(p3), BLUE.stroke_width(2)))?
            .label("camera centre")
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE));
        for (pose, colour) in [(start, RED), (end, GREEN), (*desired, GREEN)] {
            let [a, b] = optical_axis(&pose, axis_len);
            chart.draw_series(LineSeries::new([p3(&a), p3(&b)], colour.stroke_width(3)))?;
        }
        chart
            .draw_series([Circle::new(p3(&centre(&start)), 7, RED.filled())])?
            .label("initial")
            .legend(move |(x, y)| Circle::new((x + 10, y), 5, RED.filled()));
        chart
            .draw_series([Circle::new(p3(&centre(&end)), 7, GREEN.filled())])?
            .label("final")
            .legend(move |(x, y)| Circle::new((x + 10, y), 5, GREEN.filled()));
        chart
            .draw_series([Cross::new(p3(&centre(desired)), 9, GREEN.stroke_width(3))])?
            .label("desired (ground truth)")
            .legend(move |(x, y)| Cross::new((x + 10, y), 5, GREEN.stroke_width(2)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font((FONT_FAMILY, 16))
            .draw()?;
    }
    // Top view.
    {
        let mut chart = ChartBuilder::on(&right)
            .caption("top view (world x-y)", (FONT_FAMILY, 20))
            .margin(20)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(r(mid(xs)), r(mid(ys)))?;
        chart
            .configure_mesh()
            .x_desc("x [m]")
            .y_desc("y [m]")
            .label_style((FONT_FAMILY, 15))
            .draw()?;
        let p2 = |p: &Point3<f64>| (p.x, p.y);
        for &(a, b) in CAR.wireframe {
            chart.draw_series(LineSeries::new(
                [p2(&car[a as usize]), p2(&car[b as usize])],
                GREY.stroke_width(2),
            ))?;
        }
        chart.draw_series(LineSeries::new(cams.iter().map(p2), BLUE.stroke_width(2)))?;
        for (pose, colour) in [(start, RED), (end, GREEN), (*desired, GREEN)] {
            let [a, b] = optical_axis(&pose, axis_len);
            chart.draw_series(LineSeries::new([p2(&a), p2(&b)], colour.stroke_width(3)))?;
        }
        chart.draw_series([Circle::new(p2(&centre(&start)), 7, RED.filled())])?;
        chart.draw_series([Circle::new(p2(&centre(&end)), 7, GREEN.filled())])?;
        chart.draw_series([Cross::new(p2(&centre(desired)), 9, GREEN.stroke_width(3))])?;
    }
    root.present()?;
    Ok(())
}

type Series<'a> = (&'a str, Vec<(f64, f64)>, RGBColor, bool);

fn line_panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    caption: &str,
    y_desc: &str,
    series: &[Series<'_>],
    log_y: bool,
) -> DrawResult {
    let t_max = series
        .iter()
        .flat_map(|s| s.1.iter().map(|p| p.0))
        .fold(1e-3, f64::max);
    let values = series.iter().flat_map(|s| s.1.iter().map(|p| p.1));
    let mut builder = ChartBuilder::on(area);
    let chart = builder
        .caption(caption, (FONT_FAMILY, 20))
        .margin(12)
        .x_label_area_size(38)
        .y_label_area_size(70);
    if log_y {
        let positive: Vec<f64> = values.filter(|v| v.is_finite() && *v > 0.0).collect();
        let lo = positive.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = positive.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let (lo, hi) = if lo.is_finite() && hi > lo {
            (lo * 0.5, hi * 2.0)
        } else {
            (1e-12, 1.0)
        };
        let mut c = chart.build_cartesian_2d(0.0..t_max, (lo..hi).log_scale())?;
        c.configure_mesh()
            .x_desc("time [s]")
            .y_desc(y_desc)
            .label_style((FONT_FAMILY, 15))
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .draw()?;
        draw_lines(&mut c, series, |v| v.is_finite() && v > 0.0)?;
    } else {
        let (lo, hi) = range_of(values);
        let mut c = chart.build_cartesian_2d(0.0..t_max, lo..hi)?;
        c.configure_mesh()
            .x_desc("time [s]")
            .y_desc(y_desc)
            .label_style((FONT_FAMILY, 15))
            .draw()?;
        draw_lines(&mut c, series, f64::is_finite)?;
    }
    Ok(())
}

/// The series of a panel as lines (dashed ones thin and faded; only the points whose value
/// `keep`s), with the legend.
fn draw_lines<'b, Y>(
    c: &mut ChartContext<
        'b,
        BitMapBackend<'b>,
        Cartesian2d<plotters::coord::types::RangedCoordf64, Y>,
    >,
    series: &[Series<'_>],
    keep: impl Fn(f64) -> bool,
) -> DrawResult
where
    Y: Ranged<ValueType = f64>,
{
    for (name, pts, colour, dashed) in series {
        let pts: Vec<(f64, f64)> = pts.iter().copied().filter(|p| keep(p.1)).collect();
        let colour = *colour;
        let style = if *dashed {
            colour.mix(0.6).stroke_width(1)
        } else {
            colour.stroke_width(2)
        };
        c.draw_series(LineSeries::new(pts, style))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT_FAMILY, 15))
        .draw()?;
    Ok(())
}

fn velocity(path: &Path, records: &[RunTick], title: &str) -> DrawResult {
    let root = BitMapBackend::new(path, (1200, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, (FONT_FAMILY, 24))?;
    let panels = root.split_evenly((2, 1));
    let body = records
        .first()
        .is_some_and(|r| r.outputs().command.frame == shm_schemas::CommandFrame::Body);
    let frame = if body {
        "level body frame (FLU)"
    } else {
        "camera frame"
    };
    let comp = |f: &dyn Fn(&RunTick) -> f64| -> Vec<(f64, f64)> {
        records.iter().map(|r| (r.time_s, f(r))).collect()
    };
    let linear: Vec<Series<'_>> = vec![
        (
            "vx",
            comp(&|r| r.outputs().command.linear_m_s[0]),
            RED,
            false,
        ),
        (
            "vy",
            comp(&|r| r.outputs().command.linear_m_s[1]),
            GREEN,
            false,
        ),
        (
            "vz",
            comp(&|r| r.outputs().command.linear_m_s[2]),
            BLUE,
            false,
        ),
    ];
    line_panel(
        &panels[0],
        &format!("commanded linear velocity, {frame}"),
        "m/s",
        &linear,
        false,
    )?;
    let angular: Vec<Series<'_>> = if body {
        vec![(
            "yaw rate",
            comp(&|r| r.outputs().command.angular_rad_s[2]),
            ORANGE,
            false,
        )]
    } else {
        vec![
            (
                "wx",
                comp(&|r| r.outputs().command.angular_rad_s[0]),
                ORANGE,
                false,
            ),
            (
                "wy",
                comp(&|r| r.outputs().command.angular_rad_s[1]),
                PURPLE,
                false,
            ),
            (
                "wz",
                comp(&|r| r.outputs().command.angular_rad_s[2]),
                CYAN,
                false,
            ),
        ]
    };
    line_panel(
        &panels[1],
        &format!("commanded angular velocity, {frame}"),
        "rad/s",
        &angular,
        false,
    )?;
    root.present()?;
    Ok(())
}

fn errors(path: &Path, records: &[RunTick], title: &str) -> DrawResult {
    let root = BitMapBackend::new(path, (1200, 1200)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, (FONT_FAMILY, 24))?;
    let panels = root.split_evenly((3, 1));
    let comp = |f: &dyn Fn(&RunTick) -> f64| -> Vec<(f64, f64)> {
        records.iter().map(|r| (r.time_s, f(r))).collect()
    };
    let deg = 180.0 / std::f64::consts::PI;
    let position: Vec<Series<'_>> = vec![
        ("true", comp(&|r| r.errors.position_m), RED, false),
        (
            "servo's estimate",
            comp(&|r| r.outputs().position_error_m),
            BLUE,
            true,
        ),
    ];
    line_panel(
        &panels[0],
        "position error to the ground-truth desired pose",
        "m",
        &position,
        false,
    )?;
    let rotation: Vec<Series<'_>> = vec![
        (
            "rotation (true)",
            comp(&|r| r.errors.rotation_deg),
            RED,
            false,
        ),
        ("yaw (true)", comp(&|r| r.errors.yaw_deg), GREEN, false),
        (
            "rotation (estimate)",
            comp(&|r| r.outputs().rotation_error_rad * deg),
            BLUE,
            true,
        ),
    ];
    line_panel(
        &panels[1],
        "rotation and yaw error",
        "degrees",
        &rotation,
        false,
    )?;
    let log: Vec<Series<'_>> = vec![
        ("position [m]", comp(&|r| r.errors.position_m), RED, false),
        (
            "rotation [deg]",
            comp(&|r| r.errors.rotation_deg),
            GREEN,
            false,
        ),
        (
            "keypoints [px]",
            comp(&|r| r.errors.keypoint_px),
            PURPLE,
            false,
        ),
    ];
    line_panel(&panels[2], "true errors, log scale", "error", &log, true)?;
    root.present()?;
    Ok(())
}

/// One curve of the sweep plot: x = noise sigma, y = (median, p90).
#[derive(Clone, Debug)]
pub struct SweepCurve {
    /// Legend.
    pub name: String,
    /// `(sigma_px, median, p90)`.
    pub points: Vec<(f64, f64, f64)>,
}

/// Draws a Figure 8-like plot: one panel per metric, median (solid) and p90 (dashed) per
/// curve, against the noise sigma.
pub fn plot_sweep(
    path: &Path,
    title: &str,
    panels: &[(&str, Vec<SweepCurve>)],
) -> Result<PathBuf, PlotError> {
    ensure_font()?;
    draw_png(path, |path| {
        let root =
            BitMapBackend::new(path, (600 * panels.len().max(1) as u32, 560)).into_drawing_area();
        root.fill(&WHITE)?;
        let root = root.titled(title, (FONT_FAMILY, 24))?;
        let areas = root.split_evenly((1, panels.len().max(1)));
        for (area, (y_desc, curves)) in areas.iter().zip(panels.iter()) {
            let xs = range_of(curves.iter().flat_map(|c| c.points.iter().map(|p| p.0)));
            // Log scale: the p90 of the worst noise levels is orders above the medians.
            let positive: Vec<f64> = curves
                .iter()
                .flat_map(|c| c.points.iter().flat_map(|p| [p.1, p.2]))
                .filter(|v| v.is_finite() && *v > 0.0)
                .collect();
            let lo = positive.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = positive.iter().copied().fold(0.0, f64::max);
            let (lo, hi) = if lo.is_finite() && hi > lo {
                (lo / 1.5, hi * 1.5)
            } else {
                (1e-3, 1.0)
            };
            let mut chart = ChartBuilder::on(area)
                .margin(15)
                .x_label_area_size(40)
                .y_label_area_size(70)
                .build_cartesian_2d(xs.0..xs.1, (lo..hi).log_scale())?;
            chart
                .configure_mesh()
                .x_desc("noise sigma [px]")
                .y_desc(*y_desc)
                .y_label_formatter(&|v| format!("{}", (v * 1e3).round() / 1e3))
                .label_style((FONT_FAMILY, 15))
                .draw()?;
            for (i, c) in curves.iter().enumerate() {
                let colour = series_colour(i);
                chart
                    .draw_series(LineSeries::new(
                        c.points.iter().map(|p| (p.0, p.1)),
                        colour.stroke_width(2),
                    ))?
                    .label(format!("{} median", c.name))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                    });
                chart.draw_series(
                    c.points
                        .iter()
                        .map(|p| Circle::new((p.0, p.1), 4, colour.filled())),
                )?;
                chart
                    .draw_series(LineSeries::new(
                        c.points.iter().map(|p| (p.0, p.2)),
                        colour.mix(0.5).stroke_width(1),
                    ))?
                    .label(format!("{} p90", c.name))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], colour.mix(0.5))
                    });
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .label_font((FONT_FAMILY, 15))
                .draw()?;
        }
        root.present()?;
        Ok(())
    })
}
