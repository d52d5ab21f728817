//! Training curves from `log.csv` files, as a figure: one panel per column,
//! one line per log, each point the mean of a window of iterations (the
//! paper-scale trainings' curves in docs/training.md are drawn this way).

use super::figures::{self, Figure, Panel, PanelKind, Series};
use super::{ReportError, Result};
use crate::artifacts::Curve;
use std::path::{Path, PathBuf};

/// Draws `columns` of every log (legend label, `log.csv` path) into `out`,
/// an SVG or PNG file by its extension. Each point is the mean of `window`
/// consecutive iterations (the last window may be shorter), drawn at the
/// number of iterations completed at the window's end.
pub fn draw(logs: &[(String, PathBuf)], columns: &[String], window: usize, out: &Path) -> Result<()> {
    let png = match out.extension().and_then(|e| e.to_str()) {
        Some("svg") => false,
        Some("png") => true,
        _ => return Err(ReportError::FigureFormat { path: out.to_path_buf() }),
    };
    let window = window.max(1);
    let curves = logs.iter().map(|(label, path)| Ok((label, path, Curve::read(path)?))).collect::<Result<Vec<_>>>()?;
    let mut panels = Vec::new();
    for column in columns {
        let mut series = Vec::new();
        for (label, path, c) in &curves {
            let ys = c.column(column).ok_or_else(|| ReportError::NoColumn { path: path.to_path_buf(), column: column.clone() })?;
            // A header-only log, or a column of NaN or infinities (a diverged
            // training, text that is no number), would draw an empty panel
            // that looks like a figure.
            if !ys.iter().any(|y| y.is_finite()) {
                return Err(ReportError::NoValues { path: path.to_path_buf(), column: column.clone(), rows: ys.len() });
            }
            let points = ys
                .chunks(window)
                .scan(0, |done, w| {
                    *done += w.len();
                    Some((*done as f64, w.iter().sum::<f64>() / w.len() as f64))
                })
                .collect();
            series.push(Series::line(label.as_str(), points));
        }
        panels.push(Panel {
            title: format!("{column}, means over {window} iterations"),
            x_label: "iterations".into(),
            y_label: column.clone(),
            kind: PanelKind::Lines(series),
        });
    }
    let fig = Figure { title: "Training curves".into(), cols: columns.len().min(3), panels };
    if png {
        figures::write_png(&fig, out)
    } else {
        figures::write_svg(&fig, out)
    }
}
