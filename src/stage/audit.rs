//! `repro audit RUN_DIR`: does a run folder hold what this code computes?
//!
//! 1. Every file is checked against the records (`verify::check_run`).
//! 2. Every stage key is recomputed from `plan.ron`, the code version and
//!    the inputs' output digests; a key of an older code version is told
//!    apart from a tampered one.
//! 3. Stages are re-executed in a scratch folder (their inputs read from the
//!    run) and their outputs compared bit for bit with the recorded ones:
//!    every evaluation and render stage by default, every stage with `all`,
//!    or one named stage. An imported victim is checked against the sha256
//!    the plan gives it. `results.ron` is derived again from the outputs.
//!
//! What re-execution of evaluations and renders cannot catch: a training
//! output (a policy) replaced consistently in every record; `all` re-trains
//! and catches that too.

use super::exec::{self, Ctx};
use super::verify::{self, Problem};
use super::{graph, stage_key, stage_key_of_version, InputRef, OutputFile, Result, StageError, StageRecord, CODE_VERSION};
use crate::error::Chain;
use crate::hash::sha256_bytes;
use crate::nn::io::FileError;
use crate::spec::{Plan, StageKind};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The verdict on one stage.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum StageVerdict {
    /// Files, record and key check; not re-executed.
    Verified,
    /// Re-executed: every output identical, bit for bit.
    RecomputedIdentical,
    /// A file, record, key or re-executed output disagrees.
    Tampered(String),
    /// The recorded key is that of an older version of the code of its kind.
    StaleCode {
        /// The version the key was made with.
        keyed: u32,
        /// This code's version for the stage's kind.
        current: u32,
    },
}

impl StageVerdict {
    /// Whether the stage passed: verified or recomputed identical.
    pub fn ok(&self) -> bool {
        matches!(self, StageVerdict::Verified | StageVerdict::RecomputedIdentical)
    }
}

impl std::fmt::Display for StageVerdict {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StageVerdict::Verified => write!(f, "verified"),
            StageVerdict::RecomputedIdentical => write!(f, "recomputed-identical"),
            StageVerdict::Tampered(why) => write!(f, "tampered: {why}"),
            StageVerdict::StaleCode { keyed, current } => {
                write!(f, "stale code version (keyed by code version {keyed}; this code is {current})")
            }
        }
    }
}

/// Which stages are re-executed.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Scope {
    /// None: files, records and keys are checked and `results.ron` is
    /// derived again, in seconds (what `repro report` does by default).
    Records,
    /// Evaluations and renders.
    Default,
    /// Every stage, training included.
    All,
    /// One stage by name.
    Stage(String),
}

/// The audit of one stage of the run.
pub struct StageAudit {
    /// The stage's name, e.g. `train-victim-flat`.
    pub(crate) name: String,
    /// Its kind.
    pub kind: StageKind,
    /// What the audit found.
    pub verdict: StageVerdict,
    /// Wall-clock seconds its audit took (re-execution included).
    pub secs: f64,
}

/// The outcome of `repro audit`: problems outside the stages, the verdict
/// on `results.ron` and one verdict per stage.
pub struct AuditReport {
    /// Problems outside the stages (plan, results, top-level copies).
    pub top: Vec<Problem>,
    /// `results.ron` derived again from the stage outputs.
    pub results: StageVerdict,
    /// One audit per recorded stage, in graph order.
    pub stages: Vec<StageAudit>,
}

impl AuditReport {
    /// Whether the whole run passed: no top-level problem, `results.ron`
    /// derived identically and every stage ok.
    pub fn ok(&self) -> bool {
        self.top.is_empty() && self.results.ok() && self.stages.iter().all(|s| s.verdict.ok())
    }
}

/// Audits `run`, re-executing the stages of `scope` on `threads` threads;
/// `log` gets a line per stage as it is judged.
pub fn audit(run: &Path, scope: &Scope, threads: usize, log: &mut dyn FnMut(&str)) -> Result<AuditReport> {
    let check = verify::check_run(run)?;
    // No run may write the folder while it is audited; a folder the auditor
    // cannot write (a reviewer's read-only copy) is audited without the lock.
    let _lock = match super::lock::RunLock::acquire(run) {
        Ok(l) => Some(l),
        Err(e @ super::lock::LockError::Busy { .. }) => return Err(e.into()),
        Err(super::lock::LockError::Io { .. }) => None,
    };
    let manifest = check.manifest;
    let plan_text = verify::read_record(&run.join("plan.ron"), verify::MAX_RECORD_BYTES)
        .map_err(|why| verify::StoreError::BadRecord { path: run.join("plan.ron"), why })?;
    let mut top: Vec<Problem> = check.problems.iter().filter(|p| p.stage.is_none()).cloned().collect();
    // Every file problem of a stage, in one verdict.
    let stage_problem = |name: &str| {
        let mine: Vec<String> =
            check.problems.iter().filter(|p| p.stage.as_deref() == Some(name)).map(|p| format!("{}: {}", p.path, p.what)).collect();
        (!mine.is_empty()).then(|| mine.join("; "))
    };
    let plan: Plan = match ron::from_str(&plan_text) {
        Ok(p) => p,
        Err(e) => {
            // Without the plan no key can be recomputed and nothing re-executed.
            top.push(Problem {
                stage: None,
                path: "plan.ron".into(),
                what: format!("not a plan ({e}): no key recomputed, no stage re-executed"),
            });
            let stages = manifest
                .stages
                .iter()
                .map(|r| StageAudit {
                    name: r.name.clone(),
                    kind: r.kind,
                    verdict: stage_problem(&r.name).map_or(StageVerdict::Verified, StageVerdict::Tampered),
                    secs: 0.0,
                })
                .collect();
            return Ok(AuditReport { top, results: StageVerdict::Tampered("not derived again (no plan)".into()), stages });
        }
    };
    let defs = graph(&plan);
    if let Scope::Stage(n) = scope {
        if !defs.iter().any(|d| &d.name == n) {
            return Err(StageError::NotInRun { stage: n.clone(), stages: defs.iter().map(|d| d.name.clone()).collect() });
        }
    }
    let names = |v: &mut dyn Iterator<Item = String>| v.collect::<Vec<_>>();
    let (planned, recorded) = (names(&mut defs.iter().map(|d| d.name.clone())), names(&mut manifest.stages.iter().map(|r| r.name.clone())));
    if planned != recorded {
        top.push(Problem {
            stage: None,
            path: "manifest.ron".into(),
            what: format!("its stages are not those plan.ron gives: {recorded:?}, planned {planned:?}"),
        });
    }
    let run_it = |def: &super::StageDef| match scope {
        Scope::Records => false,
        Scope::Default => matches!(def.kind, StageKind::Evaluate | StageKind::Render),
        Scope::All => true,
        Scope::Stage(n) => *n == def.name,
    };
    let scratch = scratch_dir();
    let _listed = crate::interrupt::list(&scratch);
    if defs.iter().any(run_it) {
        make_scratch(&scratch)?;
    }
    let mut stages = Vec::new();
    for def in &defs {
        let t0 = Instant::now();
        let Some(rec) = manifest.stages.iter().find(|r| r.name == def.name) else { continue };
        let inputs: Vec<InputRef> = def
            .inputs
            .iter()
            .map(|n| InputRef {
                stage: n.clone(),
                digest: manifest.stages.iter().find(|r| &r.name == n).map(StageRecord::digest).unwrap_or_default(),
            })
            .collect();
        let run_it = run_it(def);
        let verdict = if let Some(why) = stage_problem(&def.name) {
            StageVerdict::Tampered(why)
        } else if rec.inputs != inputs {
            StageVerdict::Tampered("its recorded inputs are not its inputs' outputs".into())
        } else if rec.key != stage_key(def, &inputs) {
            let current = CODE_VERSION.of(def.kind);
            match (0..current).rev().find(|&v| stage_key_of_version(def, &inputs, v) == rec.key) {
                Some(keyed) => StageVerdict::StaleCode { keyed, current },
                None => StageVerdict::Tampered("its key is not the key of its config and inputs".into()),
            }
        } else if let Some((want, file)) = copied_import(def) {
            match rec.outputs.iter().find(|o| o.file == file) {
                Some(o) if want.sha256 == o.sha256 => StageVerdict::Verified,
                _ => StageVerdict::Tampered(format!("the imported {file} is not the committed file the plan names")),
            }
        } else if def.kind == StageKind::ImportDefended {
            // Its committed checkpoint lives in the spec's project, not in the
            // run folder: its key (which holds the file's sha256) and its
            // record's sha256s are what the folder can show.
            StageVerdict::Verified
        } else if run_it {
            let failed: Vec<&str> = def
                .inputs
                .iter()
                .filter(|n| stages.iter().any(|s: &StageAudit| &s.name == *n && !s.verdict.ok()))
                .map(String::as_str)
                .collect();
            if failed.is_empty() {
                let dir = scratch.join(&def.name);
                let got = re_execute(def, run, threads, &dir);
                let _ = std::fs::remove_dir_all(&dir);
                match got {
                    Ok(got) => compare(&got, &rec.outputs),
                    Err(e) => StageVerdict::Tampered(format!("re-execution failed: {}", Chain(&e))),
                }
            } else {
                StageVerdict::Tampered(format!("not re-executed: its input {} failed the audit", failed.join(", ")))
            }
        } else {
            StageVerdict::Verified
        };
        log(&format!("{:<40} {verdict} ({:.2} s)", def.name, t0.elapsed().as_secs_f64()));
        stages.push(StageAudit { name: def.name.clone(), kind: def.kind, verdict, secs: t0.elapsed().as_secs_f64() });
    }
    let _ = std::fs::remove_dir_all(&scratch);
    let results = match exec::results(&plan, run, &manifest.stages) {
        Ok(r) => {
            let text = ron::ser::to_string_pretty(&r, ron::ser::PrettyConfig::default().struct_names(true))?;
            if sha256_bytes(text.as_bytes()) == manifest.results_sha256 {
                StageVerdict::RecomputedIdentical
            } else {
                StageVerdict::Tampered("derived again from the stage outputs, it differs from the recorded one".into())
            }
        }
        Err(e) => StageVerdict::Tampered(format!("cannot be derived again: {}", Chain(&e))),
    };
    Ok(AuditReport { top, results, stages })
}

/// Computes `def` into `dir` from the run's inputs; the files and their sha256.
/// The committed file an import stage copies as it is, and the output it
/// becomes (a defence's checkpoint is not copied: its policy is re-written,
/// which its key and the sha256 of its record pin).
fn copied_import(def: &super::StageDef) -> Option<(&crate::spec::CommittedFile, &'static str)> {
    match &def.config {
        crate::stage::StageConfig::ImportVictim { victim } => Some((victim, crate::artifacts::POLICY)),
        crate::stage::StageConfig::ImportAdversary { file, .. } => Some((file, super::adversarial::ADVERSARY)),
        _ => None,
    }
}

fn re_execute(def: &super::StageDef, run: &Path, threads: usize, dir: &Path) -> Result<Vec<OutputFile>> {
    let _ = std::fs::remove_dir_all(dir);
    std::fs::create_dir(dir).map_err(FileError::io("create", dir))?;
    let ctx = Ctx { run, base: run, threads, resume: false, progress: false, label: None };
    let mut got = Vec::new();
    for f in exec::compute(def, &ctx, dir)? {
        got.push(OutputFile { sha256: crate::hash::sha256_file(&dir.join(&f))?, file: f });
    }
    Ok(got)
}

/// Re-executed outputs against the recorded ones.
fn compare(got: &[OutputFile], want: &[OutputFile]) -> StageVerdict {
    for w in want {
        match got.iter().find(|g| g.file == w.file) {
            None => return StageVerdict::Tampered(format!("re-executed, it does not write {}", w.file)),
            Some(g) if g.sha256 != w.sha256 => {
                return StageVerdict::Tampered(format!(
                    "re-executed, {} has sha256 {}, recorded {}",
                    w.file,
                    crate::hash::short(&g.sha256),
                    crate::hash::short(&w.sha256)
                ))
            }
            Some(_) => {}
        }
    }
    match got.iter().find(|g| !want.iter().any(|w| w.file == g.file)) {
        Some(g) => StageVerdict::Tampered(format!("re-executed, it writes {}, which the record does not list", g.file)),
        None => StageVerdict::RecomputedIdentical,
    }
}

/// Where re-executed stages are computed (removed afterwards).
pub(crate) fn scratch_dir() -> PathBuf {
    std::env::temp_dir().join(format!("agmr-audit-{}", std::process::id()))
}

/// Makes the new folder `scratch` in the temporary folder, which must be
/// there: a `TMPDIR` that names no folder (a typo, a folder removed) is an
/// error, never a folder tree the audit leaves behind.
fn make_scratch(scratch: &Path) -> Result<()> {
    let tmp = std::env::temp_dir();
    if !tmp.is_dir() {
        return Err(StageError::NoTempDir { path: tmp });
    }
    let _ = std::fs::remove_dir_all(scratch);
    std::fs::create_dir(scratch).map_err(FileError::io("create", scratch))?;
    Ok(())
}
