//! Figures through plotters, written as SVG and PNG from one description.
//! Text in PNGs is drawn with the embedded DejaVu Sans (assets/fonts), so the
//! pixels do not depend on the fonts of the machine.

use super::ReportError;
use crate::nn::io::FileError;
use plotters::coord::Shift;
use plotters::element::ErrorBarOrientV;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// A figure: panels on a grid of `cols` columns.
pub(crate) struct Figure {
    /// Title drawn above every panel.
    pub(crate) title: String,
    /// Panels per row (0 counts as 1); rows follow from the panel count.
    pub(crate) cols: usize,
    /// The panels, row by row; each gets a 640 x 400 cell.
    pub(crate) panels: Vec<Panel>,
}

/// One panel of a [`Figure`]: a line plot, grouped bars or a heatmap.
pub(crate) struct Panel {
    /// Caption above the panel.
    pub(crate) title: String,
    /// Label of the x axis (unused by bars, whose axis shows their labels).
    pub(crate) x_label: String,
    /// Label of the y axis (unused by heatmaps, whose axis shows their row labels).
    pub(crate) y_label: String,
    /// What the panel draws.
    pub(crate) kind: PanelKind,
}

/// What a [`Panel`] draws.
pub(crate) enum PanelKind {
    /// Line series.
    Lines(Vec<Series>),
    /// Grouped bars: one value per label per group.
    Bars {
        /// One label per bar position, written under the x axis.
        labels: Vec<String>,
        /// The groups, one colour each, side by side at every label.
        groups: Vec<Group>,
    },
    /// `cells[row][col]`, drawn with row 0 at the bottom; colour relative to
    /// the largest cell, named `colour` in the caption; `col_labels` empty:
    /// the column index.
    Heatmap {
        /// The values, `cells[row][col]`; non-finite ones do not set the scale.
        cells: Vec<Vec<f64>>,
        /// One label per row, on the y axis.
        row_labels: Vec<String>,
        /// One label per column, on the x axis; empty: the column index.
        col_labels: Vec<String>,
        /// What the colour shows, named in the caption.
        colour: String,
    },
}

/// One line of a [`PanelKind::Lines`] panel.
pub(crate) struct Series {
    /// Legend entry.
    pub(crate) label: String,
    /// The (x, y) points, joined in order; non-finite points are skipped.
    pub(crate) points: Vec<(f64, f64)>,
    /// An error bar (lo, hi) per point, or none.
    pub(crate) errors: Vec<(f64, f64)>,
}

impl Series {
    /// A series without error bars.
    pub(crate) fn line(label: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Series { label: label.into(), points, errors: Vec::new() }
    }
}

/// One group of bars: a value per label, with an error bar (lo, hi) per
/// value or none.
pub(crate) struct Group {
    /// Legend entry.
    pub(crate) name: String,
    /// One bar height per label of the panel.
    pub(crate) values: Vec<f64>,
    /// Error bar (lo, hi) per value, or empty for none.
    pub(crate) errors: Vec<(f64, f64)>,
}

const FONT: &str = "sans-serif";

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let bytes: &'static [u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, bytes);
    });
}

fn size(fig: &Figure) -> (u32, u32) {
    let cols = fig.cols.max(1);
    let rows = fig.panels.len().div_ceil(cols).max(1);
    (640 * cols as u32, 400 * rows as u32 + 40)
}

/// The [`ReportError::Figure`] of `what` ("drawing", "writing") `path`.
fn failed<E: std::fmt::Debug>(what: &'static str, path: &Path) -> impl FnOnce(E) -> ReportError {
    let path = path.to_path_buf();
    move |e| ReportError::Figure { what, path, detail: format!("{e:?}") }
}

/// Draws `fig` as an SVG file at `path`.
pub(crate) fn write_svg(fig: &Figure, path: &Path) -> Result<(), ReportError> {
    register_font();
    via_temp(path, |tmp| {
        let root = SVGBackend::new(tmp, size(fig)).into_drawing_area();
        draw(fig, &root).map_err(failed("drawing", path))?;
        root.present().map_err(failed("writing", path))
    })
}

/// Draws `fig` as a PNG file at `path` (text in the embedded DejaVu Sans).
pub(crate) fn write_png(fig: &Figure, path: &Path) -> Result<(), ReportError> {
    register_font();
    via_temp(path, |tmp| {
        let root = BitMapBackend::new(tmp, size(fig)).into_drawing_area();
        draw(fig, &root).map_err(failed("drawing", path))?;
        root.present().map_err(failed("writing", path))
    })
}

/// Has `write` draw into a temporary file beside `path`, then renames it
/// into place, as every other file is written: a link at `path` is
/// replaced, never written through, and a failed drawing leaves neither a
/// partial figure nor its temporary file.
fn via_temp(path: &Path, write: impl FnOnce(&Path) -> Result<(), ReportError>) -> Result<(), ReportError> {
    // The name ends as the figure's does: the PNG encoder goes by it.
    let mut name = std::ffi::OsString::from(format!("tmp-{}-", std::process::id()));
    name.push(path.file_name().unwrap_or_default());
    let tmp: PathBuf = path.with_file_name(name);
    // A leftover of a killed writer that had this pid, or a planted link.
    let _ = std::fs::remove_file(&tmp);
    let done = write(&tmp).and_then(|()| std::fs::rename(&tmp, path).map_err(|e| FileError::transfer("rename", &tmp, path)(e).into()));
    if done.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    done
}

type DrawResult<DB> = std::result::Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

fn color(i: usize) -> RGBColor {
    const C: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(255, 127, 14),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
        RGBColor(227, 119, 194),
        RGBColor(127, 127, 127),
    ];
    C[i % C.len()]
}

/// [lo, hi] padded; a degenerate or empty range becomes a unit one.
fn range(vals: impl Iterator<Item = f64>, pad: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        return (lo - 0.5, hi + 0.5);
    }
    let p = (hi - lo) * pad;
    (lo - p, hi + p)
}

fn draw<DB: DrawingBackend>(fig: &Figure, root: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let body = root.titled(&fig.title, (FONT, 22))?;
    let cols = fig.cols.max(1);
    let rows = fig.panels.len().div_ceil(cols).max(1);
    let areas = body.split_evenly((rows, cols));
    for (panel, area) in fig.panels.iter().zip(areas.iter()) {
        match &panel.kind {
            PanelKind::Lines(series) => lines(panel, series, area)?,
            PanelKind::Bars { labels, groups } => bars(panel, labels, groups, area)?,
            PanelKind::Heatmap { cells, row_labels, col_labels, colour } => heatmap(panel, cells, row_labels, col_labels, colour, area)?,
        }
    }
    Ok(())
}

fn lines<DB: DrawingBackend>(p: &Panel, series: &[Series], area: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
    // Series with error bars are set apart in x by `dodge`, so bars at the
    // same x do not cover each other (and the x range padded to keep the
    // outer ones inside the panel).
    let bars = series.iter().any(|s| !s.errors.is_empty());
    let (x0, x1) = range(series.iter().flat_map(|s| s.points.iter().map(|q| q.0)), if bars { 0.04 } else { 0.0 });
    let ends = series.iter().flat_map(|s| s.errors.iter().flat_map(|e| [e.0, e.1]));
    let (y0, y1) = range(series.iter().flat_map(|s| s.points.iter().map(|q| q.1)).chain(ends), 0.05);
    let y0 = y0 - legend_room(y0, y1, series.len());
    let dodge = if bars { (x1 - x0) * 0.01 } else { 0.0 };
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, (FONT, 16))
        .margin(8)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart.configure_mesh().x_desc(p.x_label.as_str()).y_desc(p.y_label.as_str()).label_style((FONT, 11)).draw()?;
    for (i, s) in series.iter().enumerate() {
        let c = color(i);
        let off = dodge * (i as f64 - (series.len() - 1) as f64 / 2.0);
        let points = || s.points.iter().map(move |q| (q.0 + off, q.1));
        chart
            .draw_series(LineSeries::new(points().filter(|q| q.0.is_finite() && q.1.is_finite()), c.stroke_width(2)))?
            .label(s.label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
        chart.draw_series(error_bars(points(), &s.errors, c, 8))?;
    }
    if !series.is_empty() {
        legend(&mut chart, SeriesLabelPosition::LowerLeft)?;
    }
    Ok(())
}

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>>;

/// The legend at `pos` (the side [`legend_room`] keeps free).
fn legend<'a, DB: DrawingBackend + 'a>(chart: &mut Chart<'a, DB>, pos: SeriesLabelPosition) -> DrawResult<DB> {
    chart.configure_series_labels().label_font((FONT, 11)).background_style(WHITE.mix(0.8)).border_style(BLACK).position(pos).draw()
}

/// The part of the y range [lo, hi] to add on the legend's side so that a
/// legend of `rows` entries covers no data (about 7% of the height a row).
fn legend_room(lo: f64, hi: f64, rows: usize) -> f64 {
    (hi - lo) * 0.07 * rows as f64
}

/// Vertical error bars (lo, hi) at `points`, skipping non-finite ones.
fn error_bars<'a>(
    points: impl Iterator<Item = (f64, f64)> + 'a,
    errors: &'a [(f64, f64)],
    c: RGBColor,
    width: u32,
) -> impl Iterator<Item = ErrorBar<f64, f64, ErrorBarOrientV<f64, f64>>> + 'a {
    points
        .zip(errors)
        .filter(|((x, y), (lo, hi))| [*x, *y, *lo, *hi].iter().all(|v| v.is_finite()))
        .map(move |((x, y), &(lo, hi))| ErrorBar::new_vertical(x, lo, y, hi, c.stroke_width(1), width))
}

fn bars<DB: DrawingBackend>(p: &Panel, labels: &[String], groups: &[Group], area: &DrawingArea<DB, Shift>) -> DrawResult<DB> {
    let n = labels.len().max(1);
    let ends = groups.iter().flat_map(|g| g.errors.iter().flat_map(|e| [e.0, e.1]));
    let (mut y0, y1) = range(groups.iter().flat_map(|g| g.values.iter().copied()).chain(ends).chain([0.0]), 0.08);
    if y0 > 0.0 {
        y0 = 0.0;
    }
    let y1 = y1 + legend_room(y0, y1, groups.len());
    let mut chart = ChartBuilder::on(area)
        .caption(&p.title, (FONT, 16))
        .margin(8)
        .x_label_area_size(70)
        .y_label_area_size(56)
        .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), y0..y1)?;
    let lab = labels.to_vec();
    chart
        .configure_mesh()
        .disable_x_mesh()
        .x_labels(n)
        .x_label_formatter(&move |x| {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < lab.len() {
                lab[i as usize].clone()
            } else {
                String::new()
            }
        })
        .x_label_style((FONT, 10).into_font().transform(FontTransform::Rotate90))
        .y_desc(p.y_label.as_str())
        .label_style((FONT, 11))
        .draw()?;
    let g = groups.len().max(1) as f64;
    let left = |i: usize, k: usize| i as f64 - 0.4 + k as f64 * 0.8 / g;
    for (k, grp) in groups.iter().enumerate() {
        let c = color(k);
        chart
            .draw_series(
                grp.values.iter().enumerate().map(|(i, &v)| Rectangle::new([(left(i, k), 0.0), (left(i, k) + 0.8 / g, v)], c.filled())),
            )?
            .label(grp.name.as_str())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], c.filled()));
    }
    // Drawn after every bar, so no neighbouring bar covers an error bar.
    for (k, grp) in groups.iter().enumerate() {
        let centre = grp.values.iter().enumerate().map(|(i, &v)| (left(i, k) + 0.4 / g, v));
        chart.draw_series(error_bars(centre, &grp.errors, BLACK, 6))?;
    }
    if !groups.is_empty() {
        legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    }
    Ok(())
}

fn heat(v: f64) -> RGBColor {
    // white -> orange -> dark red over [0, 1]
    let v = v.clamp(0.0, 1.0);
    let lerp = |a: f64, b: f64, t: f64| (a + (b - a) * t).round() as u8;
    if v < 0.5 {
        let t = v * 2.0;
        RGBColor(lerp(255.0, 253.0, t), lerp(255.0, 141.0, t), lerp(255.0, 60.0, t))
    } else {
        let t = (v - 0.5) * 2.0;
        RGBColor(lerp(253.0, 128.0, t), lerp(141.0, 0.0, t), lerp(60.0, 38.0, t))
    }
}

fn heatmap<DB: DrawingBackend>(
    p: &Panel,
    cells: &[Vec<f64>],
    row_labels: &[String],
    col_labels: &[String],
    colour: &str,
    area: &DrawingArea<DB, Shift>,
) -> DrawResult<DB> {
    let rows = cells.len().max(1) as i32;
    let cols = cells.first().map_or(1, |r| r.len().max(1)) as i32;
    let vmax = cells.iter().flatten().copied().filter(|v| v.is_finite()).fold(0.0f64, f64::max).max(1e-12);
    let mut chart = ChartBuilder::on(area)
        .caption(format!("{} (colour: {colour}, max {:.3})", p.title, vmax), (FONT, 16))
        .margin(8)
        .x_label_area_size(36)
        .y_label_area_size(80)
        .build_cartesian_2d(0i32..cols, 0i32..rows)?;
    let names = row_labels.to_vec();
    let y_name = move |y: &i32| names.get(*y as usize).cloned().unwrap_or_default();
    let col_names = col_labels.to_vec();
    let x_name = move |x: &i32| col_names.get(*x as usize).cloned().unwrap_or_default();
    let mut mesh = chart.configure_mesh();
    mesh.disable_mesh().y_labels(rows as usize).y_label_formatter(&y_name).x_desc(p.x_label.as_str()).label_style((FONT, 9));
    if !col_labels.is_empty() {
        mesh.x_labels(cols as usize).x_label_formatter(&x_name);
    }
    mesh.draw()?;
    chart.draw_series(cells.iter().enumerate().flat_map(|(r, row)| {
        row.iter()
            .enumerate()
            .map(move |(c, &v)| Rectangle::new([(c as i32, r as i32), (c as i32 + 1, r as i32 + 1)], heat(v / vmax).filled()))
    }))?;
    Ok(())
}
