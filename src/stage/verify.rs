//! Checking a run folder against its own records: every file `manifest.ron`
//! lists (through the stage records) is rehashed, every stage's `stage.ron`
//! is compared with the manifest, and files the run did not write are named.
//!
//! What a run folder holds: `manifest.ron`, `plan.ron`, `results.ron` (and
//! its JSON twin `results.json`, checked against it where present),
//! `timings.ron`, `journal.csv`, `platform.ron` and `repro.lock`; the render stages' outputs, copied to the
//! top level, with `table.md` / `table.tex` (their Markdown and LaTeX outputs
//! joined); `stages/<name>/` per stage with `stage.ron`, the listed outputs
//! and a training stage's scratch (`is_scratch`: `log.csv`, `ckpt/`,
//! `.sha256` sidecars), which no hash covers.

use super::{stage_dir, Manifest, OutputFile, StageRecord};
use crate::error::Chain;
use crate::hash::{sha256_bytes, sha256_file};
use std::fmt;
use std::path::{Component, Path, PathBuf};

/// The largest `manifest.ron` or `stage.ron` read (a real one is a few KB).
pub(crate) const MAX_RECORD_BYTES: u64 = crate::fsio::MAX_RECORD_BYTES;

/// The files of a run folder's top level that are not render outputs.
pub(crate) const TOP_LEVEL: [&str; 11] = [
    "manifest.ron",
    "plan.ron",
    "results.ron",
    crate::artifacts::RESULTS_JSON,
    "timings.ron",
    super::journal::JOURNAL_FILE,
    "table.md",
    "table.tex",
    super::lock::LOCK_FILE,
    super::lock::JOBS_DIR,
    super::platform::PLATFORM_FILE,
];

/// A run folder that cannot be checked at all.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The folder is missing or has no readable `manifest.ron`.
    #[error("{}: not a run folder ({why})", dir.display())]
    NotARun {
        /// The folder given as a run.
        dir: PathBuf,
        /// Why it is not one.
        why: String,
    },
    /// A record of the run (`manifest.ron`, `plan.ron`, ...) is unreadable
    /// or does not parse.
    #[error("{}: {why}", path.display())]
    BadRecord {
        /// The record file.
        path: PathBuf,
        /// What is wrong with it.
        why: String,
    },
    /// `stages/`, or a folder in it, is no folder of the run's own (a
    /// symbolic link, a file): a run would write there, and diff and audit
    /// would read, files that may lie outside the run folder.
    #[error("{}: {what}; stages/ and each stage folder in it must be folders inside the run folder", path.display())]
    Layout {
        /// `stages/` or the stage folder.
        path: PathBuf,
        /// What it is instead, e.g. "a symbolic link".
        what: &'static str,
    },
}

/// One way a run folder departs from its records.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Problem {
    /// The stage, or None for the folder's top level.
    pub(crate) stage: Option<String>,
    /// The path relative to the run folder.
    pub(crate) path: String,
    /// What is wrong: missing, altered (with both hashes), extra, ...
    pub(crate) what: String,
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.stage {
            Some(s) => write!(f, "stage {s}: {}: {}", self.path, self.what),
            None => write!(f, "{}: {}", self.path, self.what),
        }
    }
}

/// The result of [`check_run`].
pub(crate) struct RunCheck {
    /// The run's `manifest.ron`, as read.
    pub(crate) manifest: Manifest,
    /// Missing, altered and extra files, in manifest order.
    pub(crate) problems: Vec<Problem>,
    /// Stage folders the manifest does not list (left by runs of other plans
    /// into this folder; not part of this run).
    pub(crate) unlisted_stages: Vec<String>,
}

/// Reads a small file of this program's (a record), refusing anything that
/// is not a regular file or is larger than `max` bytes.
pub(crate) fn read_record(path: &Path, max: u64) -> Result<String, String> {
    crate::fsio::read_own_text(path, max, "record").map_err(|e| e.why())
}

/// `<run>/stages` (when there) and every folder in it are real folders: no
/// symbolic link, which would take a stage's files out of the run folder.
/// Files in `stages/` are left to the checks of stage folders.
pub(crate) fn check_layout(run: &Path) -> Result<(), StoreError> {
    let stages = run.join("stages");
    let bad = |path: PathBuf, what| Err(StoreError::Layout { path, what });
    match std::fs::symlink_metadata(&stages) {
        Err(_) => return Ok(()),
        Ok(m) if m.file_type().is_symlink() => return bad(stages, "a symbolic link"),
        Ok(m) if !m.is_dir() => return bad(stages, "not a folder"),
        Ok(_) => {}
    }
    let entries =
        std::fs::read_dir(&stages).map_err(|e| StoreError::BadRecord { path: stages.clone(), why: format!("cannot list: {e}") })?;
    for e in entries.flatten() {
        if e.file_type().is_ok_and(|t| t.is_symlink()) {
            return bad(e.path(), "a symbolic link");
        }
    }
    Ok(())
}

/// Reads and parses `<dir>/manifest.ron`.
pub(crate) fn read_manifest(dir: &Path) -> Result<Manifest, StoreError> {
    let p = dir.join("manifest.ron");
    if !dir.is_dir() {
        return Err(StoreError::NotARun { dir: dir.to_path_buf(), why: "no such folder".into() });
    }
    let text = read_record(&p, MAX_RECORD_BYTES)
        .map_err(|why| StoreError::NotARun { dir: dir.to_path_buf(), why: format!("manifest.ron: {why}") })?;
    ron::from_str(&text).map_err(|e| StoreError::BadRecord { path: p, why: format!("not a manifest: {e}") })
}

/// `file` (a stage record's output path) inside `dir`, or why it may not be
/// used: it must be relative, without `..`, and no part of it may be a
/// symbolic link or anything but a folder (a file at the end).
pub(crate) fn output_path(dir: &Path, file: &str) -> Result<PathBuf, String> {
    let rel = Path::new(file);
    if file.is_empty() || rel.is_absolute() || !rel.components().all(|c| matches!(c, Component::Normal(_))) {
        return Err(format!("output path {file:?} leaves the stage folder (only plain relative paths are allowed)"));
    }
    let mut at = dir.to_path_buf();
    let n = rel.components().count();
    for (i, c) in rel.components().enumerate() {
        at.push(c);
        match std::fs::symlink_metadata(&at) {
            Ok(m) if m.file_type().is_symlink() => return Err(format!("{} is a symbolic link", at.display())),
            Ok(m) if i + 1 < n && !m.is_dir() => return Err(format!("{} is not a folder", at.display())),
            Ok(m) if i + 1 == n && !m.is_file() => return Err("not a regular file".into()),
            Ok(_) => {}
            Err(e) => return Err(format!("missing ({e})")),
        }
    }
    Ok(at)
}

/// Rehashes one listed output: Ok, or what is wrong with it.
pub(crate) fn check_output(dir: &Path, o: &OutputFile) -> Result<(), String> {
    let p = output_path(dir, &o.file)?;
    match sha256_file(&p) {
        Ok(h) if h == o.sha256 => Ok(()),
        Ok(h) => Err(format!("altered: sha256 {h}, recorded {}", o.sha256)),
        Err(e) => Err(Chain(&e).to_string()),
    }
}

/// A file a stage leaves beside its outputs that no hash covers: a training
/// log, checkpoints, `.sha256` sidecars of outputs, an unfinished key.
pub(crate) fn is_scratch(file: &str, outputs: &[OutputFile]) -> bool {
    let iter_ckpt = |n: &str| {
        n.strip_prefix("iter-")
            .and_then(|r| r.strip_suffix(".safetensors.sha256").or_else(|| r.strip_suffix(".safetensors")))
            .is_some_and(|d| !d.is_empty() && d.bytes().all(|b| b.is_ascii_digit()))
    };
    match file {
        "log.csv" | "pending.key" | "ckpt/latest" => true,
        _ => {
            file.strip_prefix("ckpt/").is_some_and(iter_ckpt)
                || file.strip_suffix(".sha256").is_some_and(|o| outputs.iter().any(|x| x.file == o))
        }
    }
}

/// Every file under `dir` (relative paths with `/`), symbolic links
/// included as files, not followed.
pub(crate) fn list_files(dir: &Path) -> Vec<String> {
    fn walk(root: &Path, at: &Path, out: &mut Vec<String>) {
        let Ok(entries) = std::fs::read_dir(at) else { return };
        for e in entries.flatten() {
            let p = e.path();
            if e.file_type().is_ok_and(|t| t.is_dir()) {
                walk(root, &p, out);
            } else if let Ok(r) = p.strip_prefix(root) {
                out.push(r.to_string_lossy().replace('\\', "/"));
            }
        }
    }
    let mut out = Vec::new();
    walk(dir, dir, &mut out);
    out.sort();
    out
}

/// Checks a stage folder against `rec` (the manifest's record of it).
pub(crate) fn check_stage(run: &Path, rec: &StageRecord, problems: &mut Vec<Problem>) {
    let dir = stage_dir(run, &rec.name);
    let rel = |f: &str| format!("stages/{}/{f}", rec.name);
    let mut push = |path: String, what: String| problems.push(Problem { stage: Some(rec.name.clone()), path, what });
    if !dir.is_dir() {
        push(format!("stages/{}", rec.name), "missing (the whole stage folder)".into());
        return;
    }
    match read_record(&dir.join("stage.ron"), MAX_RECORD_BYTES)
        .and_then(|t| ron::from_str::<StageRecord>(&t).map_err(|e| format!("unreadable: {e}")))
    {
        Ok(r) if r == *rec => {}
        Ok(_) => push(rel("stage.ron"), "differs from the manifest's record of the stage".into()),
        Err(e) => push(rel("stage.ron"), e),
    }
    for o in &rec.outputs {
        if let Err(e) = check_output(&dir, o) {
            push(rel(&o.file), e);
        }
    }
    for f in list_files(&dir) {
        if f != "stage.ron" && !rec.outputs.iter().any(|o| o.file == f) && !is_scratch(&f, &rec.outputs) {
            push(rel(&f), "extra: not written by the run".into());
        }
    }
}

/// Checks a whole run folder against its manifest.
pub(crate) fn check_run(run: &Path) -> Result<RunCheck, StoreError> {
    let manifest = read_manifest(run)?;
    check_layout(run)?;
    let mut problems = Vec::new();
    // results.json, where the run wrote one (older code did not): the JSON
    // of results.ron, which is checked against its sha256 below.
    let json = std::fs::symlink_metadata(run.join(crate::artifacts::RESULTS_JSON)).is_ok().then(|| {
        let text = read_record(&run.join("results.ron"), crate::fsio::MAX_SUMMARY_BYTES).ok();
        let json = text.and_then(|t| ron::from_str::<crate::artifacts::Results>(&t).ok()).and_then(|r| super::results_json(&r).ok());
        json.map(|j| sha256_bytes(j.as_bytes())).ok_or(())
    });
    let mut top = |path: &str, want: &str| {
        let got = output_path(run, path).and_then(|p| sha256_file(&p).map_err(|e| Chain(&e).to_string()));
        match got {
            Ok(h) if h == want => {}
            Ok(h) => problems.push(Problem { stage: None, path: path.into(), what: format!("altered: sha256 {h}, recorded {want}") }),
            Err(e) => problems.push(Problem { stage: None, path: path.into(), what: e }),
        }
    };
    top("plan.ron", &manifest.plan_sha256);
    top("results.ron", &manifest.results_sha256);
    if let Some(Ok(h)) = &json {
        top(crate::artifacts::RESULTS_JSON, h);
    }
    // The render outputs' top-level copies, and the joined tables.
    let (mut md, mut tex) = (String::new(), String::new());
    let mut expected: Vec<String> = TOP_LEVEL.iter().map(|s| s.to_string()).collect();
    for r in manifest.stages.iter().filter(|r| r.kind == crate::spec::StageKind::Render) {
        for o in &r.outputs {
            top(&o.file, &o.sha256);
            expected.push(o.file.clone());
            let text = || {
                let p = output_path(&stage_dir(run, &r.name), &o.file).ok();
                p.and_then(|p| crate::fsio::read_own_text(&p, MAX_RECORD_BYTES, "table").ok()).unwrap_or_default()
            };
            if o.file.ends_with(".md") {
                md.push_str(&text());
                md.push('\n');
            } else if o.file.ends_with(".tex") {
                tex.push_str(&text());
                tex.push('\n');
            }
        }
    }
    if !md.is_empty() {
        top("table.md", &sha256_bytes(md.as_bytes()));
        top("table.tex", &sha256_bytes(tex.as_bytes()));
    }
    if let Some(Err(())) = json {
        let what = "not checked: results.ron does not read back as results".into();
        problems.push(Problem { stage: None, path: crate::artifacts::RESULTS_JSON.into(), what });
    }
    for rec in &manifest.stages {
        check_stage(run, rec, &mut problems);
    }
    let mut unlisted_stages = Vec::new();
    if let Ok(entries) = std::fs::read_dir(run) {
        for e in entries.flatten() {
            let n = e.file_name().to_string_lossy().into_owned();
            if n != "stages" && !expected.contains(&n) {
                problems.push(Problem { stage: None, path: n, what: "extra: not written by the run".into() });
            }
        }
    }
    if let Ok(entries) = std::fs::read_dir(run.join("stages")) {
        for e in entries.flatten() {
            let n = e.file_name().to_string_lossy().into_owned();
            if !manifest.stages.iter().any(|r| r.name == n) {
                unlisted_stages.push(n);
            }
        }
    }
    problems.sort_by_key(|p| p.stage.is_some());
    unlisted_stages.sort();
    Ok(RunCheck { manifest, problems, unlisted_stages })
}
