//! `repro report RUN_DIR`: one self-contained HTML page of a run — its
//! claims and verdicts, every table with its intervals, the figures, each
//! stage's key, output hashes, time and audit verdict, the platform record
//! and the plan. The page is rendered from [`RunPage`] by the askama
//! template `templates/report.html` (HTML-escaped by askama); the stage
//! layer fills it from the run folder (`stage::page`).
//!
//! No network and no script: the page's Content-Security-Policy allows only
//! its own inline style and `data:` images, and each figure is the render
//! stage's recorded SVG as a `data:` image (an `<img>` runs no script an
//! altered SVG might hold).

use super::{ReportError, Table};
use crate::nn::io::FileError;
use askama::Template;
use base64::Engine;
use std::path::Path;

/// What the page shows of one run.
pub struct RunPage {
    /// The paper element and its title, e.g. "Table 2: robustness of ...".
    pub(crate) title: String,
    /// The spec's name, scale and master seed.
    pub(crate) spec: String,
    pub(crate) scale: String,
    pub(crate) seed: u64,
    /// sha256 of `manifest.ron`, `results.ron` and `plan.ron` as stored.
    pub(crate) manifest_sha256: String,
    pub(crate) results_sha256: String,
    pub(crate) plan_sha256: String,
    /// The code versions of this binary, per stage kind.
    pub(crate) code_version: String,
    /// The run's whole wall time, from its journal (`journal.csv`).
    pub(crate) wall: String,
    /// `repro run --plan`'s estimate of the whole plan's wall time.
    pub(crate) estimate: String,
    /// The audit run for the page.
    pub(crate) audit: AuditView,
    /// One row per claim and chain: the claim, the chain, the verdict, the counts.
    pub(crate) claims: Vec<[String; 4]>,
    /// Each claim's comparisons (raw and Holm-adjusted p, verdict).
    pub(crate) claim_tables: Vec<Table>,
    /// The render stages' tables.
    pub(crate) tables: Vec<Table>,
    /// The render stages' figures.
    pub(crate) figures: Vec<FigureView>,
    /// Every stage, in graph order.
    pub(crate) stages: Vec<StageView>,
    /// `platform.ron`'s fields, or none when the run has none.
    pub(crate) platform: Vec<(String, String)>,
    /// `plan.ron`: the resolved spec the keys hash.
    pub(crate) plan: String,
    /// The binary that wrote the page (crate version).
    pub(crate) generator: String,
}

/// The audit's outcome as the page tells it.
pub(crate) struct AuditView {
    /// Whether every check passed.
    pub(crate) ok: bool,
    /// What was re-executed, in words.
    pub(crate) scope: String,
    /// The counts of verdicts.
    pub(crate) summary: String,
    /// `results.ron` derived again: its verdict.
    pub(crate) results: String,
    /// Problems outside the stages.
    pub(crate) problems: Vec<String>,
}

/// One figure: its file, and the SVG as a `data:` URI.
pub(crate) struct FigureView {
    /// The render stage's file name, e.g. `fig5.svg`.
    pub(crate) file: String,
    /// `data:image/svg+xml;base64,...`.
    pub(crate) uri: String,
}

impl FigureView {
    /// The figure `file` from its SVG bytes.
    pub(crate) fn new(file: String, svg: &[u8]) -> Self {
        let uri = format!("data:image/svg+xml;base64,{}", base64::engine::general_purpose::STANDARD.encode(svg));
        FigureView { file, uri }
    }
}

/// One stage's row.
pub(crate) struct StageView {
    pub(crate) name: String,
    pub(crate) kind: String,
    pub(crate) key: String,
    /// The audit's verdict, and whether it passed.
    pub(crate) verdict: String,
    pub(crate) ok: bool,
    /// Wall-clock seconds in the run and whether it was computed or reused
    /// (`timings.ron`), or empty.
    pub(crate) time: String,
    /// (file, sha256) of each output.
    pub(crate) outputs: Vec<(String, String)>,
}

/// The first line of every page, by which `repro report` knows a file it
/// may overwrite.
pub const MARK: &str = "<!DOCTYPE html>\n<!-- written by repro report -->";

#[derive(Template)]
#[template(path = "report.html")]
struct Html<'a> {
    mark: &'a str,
    p: &'a RunPage,
}

/// The page as HTML.
pub fn html(p: &RunPage) -> Result<String, ReportError> {
    Html { mark: MARK, p }.render().map_err(|e| ReportError::Page(e.to_string()))
}

/// Writes `html` to `path` through a temporary file. A file already there
/// is replaced only when it is a page this command wrote (it starts with
/// [`MARK`]): any other file of the user's is kept, and so is a FIFO or a
/// folder of that name.
pub fn write(path: &Path, html: &str) -> Result<(), ReportError> {
    if std::fs::symlink_metadata(path).is_ok() {
        let head = crate::fsio::read_head(path, MARK.len() as u64).map_err(FileError::from)?;
        if head != MARK.as_bytes() {
            return Err(ReportError::NotAPage { path: path.to_path_buf() });
        }
    }
    Ok(crate::nn::io::write_atomic(path, html.as_bytes())?)
}
