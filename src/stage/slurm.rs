//! `repro run SPEC --executor slurm`: every stage that is not stored becomes
//! one Slurm batch job running `repro stage RUN_DIR NAME` on a run folder
//! that every node sees (a shared file system).
//!
//! A job depends (`--dependency=afterok:`) on the jobs of its inputs, and
//! `--kill-on-invalid-dep=yes` cancels it when one of them fails instead of
//! leaving it pending forever. The run polls the queue itself (`squeue`
//! every [`SlurmOptions::poll`]; `sbatch --wait` looks only every 32 s).
//! When every job has ended, the run verifies each stage here and writes
//! the manifest as a local run does ([`super::run`]), so a Slurm run's
//! manifest is a local run's (tested). Nothing a job computed is removed on
//! a failure: a rerun submits only the stages still missing, and adopts the
//! jobs of an earlier submission that are still queued or running.
//!
//! Files, in `<run>/jobs/` (outside every hash): `<stage>.sh`, the job's
//! script; `<stage>.out`, its log; `<stage>.job`, its job id.

use super::schedule::{run_local, Settled};
use super::{lock::RunLock, standing, Compute, Event, Execute, Result, RunOptions, StageDef, Standing};
use crate::nn::io::FileError;
use crate::spec::Plan;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// Why the Slurm executor failed: its job scripts, the Slurm commands, or
/// the jobs themselves.
#[derive(Debug, thiserror::Error)]
pub enum SlurmError {
    /// The Slurm executor cannot find this program's own path to put in its
    /// job scripts.
    #[error("cannot find this program's path for the jobs to run")]
    NoProgram(#[source] std::io::Error),
    /// A path with a line break, which a job script cannot quote.
    #[error("{path:?}: a path with a line break cannot go into a job script")]
    LineBreak {
        /// The path.
        path: String,
    },
    /// A Slurm command that could not be started; `what` names it.
    #[error("cannot run {what}")]
    CannotRun {
        /// The command ("sbatch ...", "squeue").
        what: &'static str,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// `sbatch` refused a stage's job.
    #[error("sbatch refused stage {stage} ({status}): {stderr}")]
    Sbatch {
        /// The stage's name.
        stage: String,
        /// sbatch's exit status.
        status: std::process::ExitStatus,
        /// What sbatch wrote to stderr.
        stderr: String,
    },
    /// `sbatch` accepted a stage's job but printed no numeric job id.
    #[error("sbatch printed no job id for stage {stage}: {stdout:?}")]
    NoJobId {
        /// The stage's name.
        stage: String,
        /// What sbatch printed.
        stdout: String,
    },
    /// `squeue` failed while the jobs were watched.
    #[error("squeue failed ({status}): {stderr}")]
    Squeue {
        /// squeue's exit status.
        status: std::process::ExitStatus,
        /// What squeue wrote to stderr.
        stderr: String,
    },
    /// Slurm jobs that did not complete, each named in `lines`.
    #[error(
        "{failed} of {jobs} Slurm jobs did not complete; every stage they stored is kept, and a rerun submits only the missing ones:\n{}",
        lines.join("\n")
    )]
    JobsFailed {
        /// Jobs that did not complete.
        failed: usize,
        /// Jobs submitted or waited for.
        jobs: usize,
        /// One entry per failed job that ran (its state and the end of its
        /// log), and one naming the jobs that never started.
        lines: Vec<String>,
    },
}

/// `repro run --executor slurm` flags.
#[derive(Clone, Debug)]
pub struct SlurmOptions {
    /// `--partition` of every job (default: the cluster's default partition).
    pub partition: Option<String>,
    /// More `sbatch` arguments, passed as given (e.g. `--time=02:00:00`).
    pub sbatch_args: Vec<String>,
    /// `--cpus-per-task` of every job, and the threads its stage uses.
    pub cpus_per_stage: usize,
    /// How often the queue is read.
    pub poll: Duration,
}

/// The lines of a job's log shown when it fails.
const LOG_TAIL: usize = 20;

/// A job's state in `squeue`, or gone from it.
#[derive(Clone, Debug, PartialEq)]
enum State {
    Active(String),
    Ended(String),
    /// No longer listed (Slurm forgets ended jobs after `MinJobAge`).
    Gone,
}

/// The states a job leaves no more.
const ENDED: [&str; 9] =
    ["COMPLETED", "FAILED", "CANCELLED", "TIMEOUT", "NODE_FAIL", "PREEMPTED", "BOOT_FAIL", "DEADLINE", "OUT_OF_MEMORY"];

struct Job {
    stage: String,
    id: String,
    state: State,
    /// When the poll first saw it running, and when it saw it end.
    running: Option<Instant>,
    seconds: f64,
}

/// The Slurm executor: one cluster job per stage not stored yet (`repro
/// stage`, [`super::one`]), each after the jobs of its inputs; then every
/// stage verified here. The run holds the folder's lock for its jobs.
pub(crate) struct Slurm<'a>(pub(crate) &'a SlurmOptions);

impl Execute for Slurm<'_> {
    fn lock(&self, out: &Path) -> Result<Vec<RunLock>> {
        Ok(RunLock::acquire_for_jobs(out)?)
    }
    fn settle_all(&self, plan: &Plan, defs: &[StageDef], out: &Path, opts: &RunOptions) -> Result<Vec<Settled>> {
        let jobs = run(plan, defs, out, opts, self.0)?;
        // Every stage is stored now: verified here, computed nowhere. The
        // ones a job stored count as computed, for as long as the job ran.
        let n = defs.len();
        let mut settled = run_local(defs, 1, |i, inputs| super::settle(&defs[i], (i, n), inputs, out, opts, Compute::Never))?;
        for s in &mut settled {
            if let Some(secs) = jobs.get(&s.record.name) {
                if let Some(e @ Event::Reused(_)) = s.events.last_mut() {
                    *e = Event::Computed(s.record.name.clone());
                }
                s.seconds = *secs;
            }
        }
        Ok(settled)
    }
}

/// Submits a job for every stage of `defs` not stored in `out`, waits for
/// them all, and fails naming each failed stage, its job and its log's tail.
/// Each job's stage with the seconds the job was seen running.
pub(crate) fn run(plan: &Plan, defs: &[StageDef], out: &Path, opts: &RunOptions, s: &SlurmOptions) -> Result<BTreeMap<String, f64>> {
    let out = std::path::absolute(out).map_err(FileError::io("resolve", out))?;
    let base = std::path::absolute(&opts.base).map_err(FileError::io("resolve", &opts.base))?;
    let repro = std::env::current_exe().map_err(SlurmError::NoProgram)?;
    let folder = out.join(super::lock::JOBS_DIR);
    std::fs::create_dir_all(&folder).map_err(FileError::io("create", &folder))?;
    let sub = Submission { repro: &repro, out: &out, base: &base, reuse: &opts.reuse, folder: &folder, slurm: s };
    let stored: Vec<bool> = standing(plan, &out, &[]).into_iter().map(|(_, at)| at == Standing::Stored).collect();
    let mut jobs: Vec<Job> = Vec::new();
    let mut ids: BTreeMap<&str, String> = BTreeMap::new();
    for (def, stored) in defs.iter().zip(stored) {
        if stored {
            continue;
        }
        let id = match adoptable(&folder, &def.name)? {
            Some(id) => {
                (opts.log)(&format!("[slurm] {}: job {id} of an earlier submission is still queued or running; waiting for it", def.name));
                id
            }
            None => {
                let after: Vec<&str> = def.inputs.iter().filter_map(|i| ids.get(i.as_str()).map(String::as_str)).collect();
                let id = submit(&sub, &def.name, &after)?;
                (opts.log)(&format!("[slurm] {}: submitted as job {id}", def.name));
                id
            }
        };
        ids.insert(&def.name, id.clone());
        jobs.push(Job { stage: def.name.clone(), id, state: State::Active("PENDING".into()), running: None, seconds: 0.0 });
    }
    wait(&mut jobs, s.poll, &*opts.log)?;
    let failed: Vec<&Job> =
        jobs.iter().filter(|j| !matches!(&j.state, State::Ended(st) if st == "COMPLETED") && j.state != State::Gone).collect();
    if !failed.is_empty() {
        // Jobs cancelled before they started (an input's job failed) in one line.
        let log = |j: &Job| folder.join(format!("{}.out", j.stage));
        let (unstarted, ran): (Vec<&Job>, Vec<&Job>) = failed.iter().partition(|j| !log(j).exists());
        let mut lines: Vec<String> = ran.iter().map(|j| failure(j, &log(j))).collect();
        if !unstarted.is_empty() {
            let names: Vec<String> = unstarted.iter().map(|j| format!("{} (job {})", j.stage, j.id)).collect();
            lines.push(format!("  never started (cancelled, or an input's job failed): {}", names.join(", ")));
        }
        return Err(SlurmError::JobsFailed { failed: failed.len(), jobs: jobs.len(), lines }.into());
    }
    Ok(jobs.into_iter().map(|j| (j.stage, j.seconds)).collect())
}

/// The job id in `<stage>.job` when that job is still queued or running.
fn adoptable(folder: &Path, stage: &str) -> Result<Option<String>, SlurmError> {
    let Ok(id) = crate::fsio::read_own_text(&folder.join(format!("{stage}.job")), crate::fsio::MAX_NAME_BYTES, "job id") else {
        return Ok(None);
    };
    let id = id.trim().to_string();
    if id.is_empty() || !id.bytes().all(|b| b.is_ascii_digit()) {
        return Ok(None);
    }
    Ok(match states(std::slice::from_ref(&id))?.remove(&id) {
        Some(State::Active(_)) => Some(id),
        _ => None,
    })
}

/// What every job of a run shares: the program it runs, the run's folders
/// and the flags of `repro run`.
struct Submission<'a> {
    /// This program's path, which each job runs as `repro stage`.
    repro: &'a Path,
    /// The run folder (absolute).
    out: &'a Path,
    /// The spec's folder (absolute), the jobs' `--base`.
    base: &'a Path,
    /// The run's `--reuse` folders.
    reuse: &'a [PathBuf],
    /// `<run>/jobs/`: each job's script, log and id.
    folder: &'a Path,
    /// The Slurm flags of every job.
    slurm: &'a SlurmOptions,
}

/// The job script: `repro stage` with this run's folder, base and threads.
fn script(sub: &Submission, stage: &str) -> Result<String> {
    let Submission { repro, out, base, reuse, slurm, .. } = *sub;
    let mut args = vec![
        quote(&repro.to_string_lossy())?,
        "stage".into(),
        quote(&out.to_string_lossy())?,
        quote(stage)?,
        "--threads".into(),
        slurm.cpus_per_stage.to_string(),
        "--base".into(),
        quote(&base.to_string_lossy())?,
    ];
    for r in reuse {
        args.push("--reuse".into());
        args.push(quote(&std::path::absolute(r).map_err(FileError::io("resolve", r))?.to_string_lossy())?);
    }
    Ok(format!(
        "#!/bin/sh\n# Written by repro run --executor slurm: computes stage {stage} of {}.\nexec {}\n",
        out.display(),
        args.join(" ")
    ))
}

/// A word for `/bin/sh` in single quotes.
fn quote(s: &str) -> Result<String, SlurmError> {
    if s.contains('\n') {
        return Err(SlurmError::LineBreak { path: s.to_string() });
    }
    Ok(format!("'{}'", s.replace('\'', r"'\''")))
}

/// `sbatch` of one stage's job; its id.
fn submit(sub: &Submission, stage: &str, after: &[&str]) -> Result<String> {
    let (folder, s) = (sub.folder, sub.slurm);
    let sh = folder.join(format!("{stage}.sh"));
    super::write(&sh, script(sub, stage)?.as_bytes())?;
    let log = folder.join(format!("{stage}.out"));
    let mut cmd = Command::new("sbatch");
    cmd.arg("--parsable")
        .arg(format!("--job-name=repro:{stage}"))
        .arg(format!("--output={}", log.display()))
        .arg(format!("--cpus-per-task={}", s.cpus_per_stage))
        .arg("--kill-on-invalid-dep=yes");
    if !after.is_empty() {
        cmd.arg(format!("--dependency=afterok:{}", after.join(":")));
    }
    if let Some(p) = &s.partition {
        cmd.arg(format!("--partition={p}"));
    }
    cmd.args(&s.sbatch_args).arg(&sh);
    let what = "sbatch (is this a Slurm cluster's login node, with sbatch on PATH?)";
    let o = cmd.output().map_err(|source| SlurmError::CannotRun { what, source })?;
    if !o.status.success() {
        let stderr = String::from_utf8_lossy(&o.stderr).trim().to_string();
        return Err(SlurmError::Sbatch { stage: stage.to_string(), status: o.status, stderr }.into());
    }
    // --parsable prints "ID" or "ID;CLUSTER".
    let text = String::from_utf8_lossy(&o.stdout);
    let id = text.trim().split(';').next().unwrap_or("").to_string();
    if id.is_empty() || !id.bytes().all(|b| b.is_ascii_digit()) {
        return Err(SlurmError::NoJobId { stage: stage.to_string(), stdout: text.into_owned() }.into());
    }
    super::write(&folder.join(format!("{stage}.job")), format!("{id}\n").as_bytes())?;
    Ok(id)
}

/// The state of each of `ids` that `squeue` still lists.
fn states(ids: &[String]) -> Result<BTreeMap<String, State>, SlurmError> {
    let o = Command::new("squeue")
        .args(["-h", "--states=all", "-o", "%i %T", "-j"])
        .arg(ids.join(","))
        .output()
        .map_err(|source| SlurmError::CannotRun { what: "squeue", source })?;
    let text = String::from_utf8_lossy(&o.stdout);
    if !o.status.success() {
        // Every id forgotten already: squeue calls that an error.
        let err = String::from_utf8_lossy(&o.stderr);
        if err.contains("Invalid job id") {
            return Ok(BTreeMap::new());
        }
        return Err(SlurmError::Squeue { status: o.status, stderr: err.trim().to_string() });
    }
    Ok(text
        .lines()
        .filter_map(|l| l.split_once(' '))
        .map(|(id, st)| {
            let st = st.trim().to_string();
            (id.to_string(), if ENDED.contains(&st.as_str()) { State::Ended(st) } else { State::Active(st) })
        })
        .collect())
}

/// Polls until every job has ended, logging each change of state.
fn wait(jobs: &mut [Job], poll: Duration, log: &(dyn Fn(&str) + Send + Sync)) -> Result<(), SlurmError> {
    let t0 = Instant::now();
    loop {
        let active: Vec<String> = jobs.iter().filter(|j| matches!(j.state, State::Active(_))).map(|j| j.id.clone()).collect();
        if active.is_empty() {
            return Ok(());
        }
        let now = states(&active)?;
        for j in jobs.iter_mut().filter(|j| matches!(j.state, State::Active(_))) {
            let new = now.get(&j.id).cloned().unwrap_or(State::Gone);
            if new != j.state {
                let st = match &new {
                    State::Active(s) | State::Ended(s) => s.as_str(),
                    State::Gone => "no longer listed",
                };
                log(&format!("[slurm] {} (job {}): {st} after {:.1} s", j.stage, j.id, t0.elapsed().as_secs_f64()));
                if matches!(&new, State::Active(s) if s == "RUNNING") {
                    j.running.get_or_insert_with(Instant::now);
                }
                if !matches!(new, State::Active(_)) {
                    j.seconds = j.running.map_or(0.0, |t| t.elapsed().as_secs_f64());
                }
                j.state = new;
            }
        }
        std::thread::sleep(poll);
    }
}

/// A failed job that started, its stage and the tail of its log.
fn failure(j: &Job, log: &Path) -> String {
    let state = match &j.state {
        State::Ended(s) | State::Active(s) => s.as_str(),
        State::Gone => "gone",
    };
    // Only its end is shown; a log that is no UTF-8 is still shown.
    let bytes = crate::fsio::read_own_tail(log, crate::fsio::MAX_LOG_TAIL_BYTES).unwrap_or_default();
    let text = String::from_utf8_lossy(&bytes);
    let mut lines: Vec<&str> = text.lines().collect();
    if bytes.len() as u64 == crate::fsio::MAX_LOG_TAIL_BYTES && lines.len() > 1 {
        // The first line read may be the end of a longer one.
        lines.remove(0);
    }
    let tail: Vec<String> = lines[lines.len().saturating_sub(LOG_TAIL)..].iter().map(|l| format!("    | {l}")).collect();
    format!("  stage {}: job {} {state}; the end of {}:\n{}", j.stage, j.id, log.display(), tail.join("\n"))
}
