//! The content-addressed stage graph of a run.
//!
//! A [`Plan`] becomes a list of [`StageDef`]s in dependency order: victim
//! training (or the import of a committed victim) per terrain, adversary
//! training, defence, one evaluation per (terrain, victim, attack, eps), and
//! the renders. A stage's key is
//!
//! `sha256("agmr-repro/stage/v1" || the CODE_VERSION part of its kind || len || canonical RON of its config || for each input: len || name || len || output digest)`
//!
//! where an input's output digest is the sha256 over its `(file, sha256)`
//! pairs. Nothing else enters a key: no wall-clock time, no thread count, no
//! path. Outputs live in `<run>/stages/<name>/`, listed with their sha256 in
//! `<run>/stages/<name>/stage.ron`; a stage is reused only when that record's
//! key equals the new key AND every listed file still has its sha256. A
//! corrupted or missing output is reported and the stage recomputed. Under
//! the same rule a stage may be taken from another run folder
//! ([`RunOptions::reuse`], `repro run --reuse`).
//!
//! The pieces, each in its own module: `plan`, the pure planner (the graph
//! and the keys); `cache`, which finds a stored stage under its key,
//! copies one from another run folder, and stores a computed one; the
//! executors behind `Execute` (`schedule::Local` in this process, up to
//! `--jobs` at once; `slurm::Slurm`, a cluster job per stage running
//! [`one`]); [`exec`], what each kind of stage computes. This module ties
//! them together ([`run`], [`one`]) and writes the run's top-level files.
//!
//! A run holds the folder's lock ([`lock::RunLock`]) from start to end: one
//! writer per run folder (a Slurm run shares it with its own jobs, each of
//! which holds its stage's lock). A stage is computed in `<name>.tmp-<pid>/` (a
//! folder of this process alone) and renamed into place once its record is
//! written, so a killed run never leaves a half stage that looks whole; a
//! training stage killed midway resumes from its newest checkpoint when the
//! rerun has the same key (the rerun, holding the lock, adopts the dead
//! run's temporary folder).

pub(crate) mod adversarial;
pub mod audit;
pub(crate) mod cache;
pub mod clean;
pub mod diff;
pub mod estimate;
pub mod exec;
pub(crate) mod import;
pub mod journal;
pub mod lock;
pub mod page;
pub(crate) mod plan;
pub mod platform;
pub mod publish;
pub mod rollout;
pub(crate) mod schedule;
pub mod slurm;
pub mod verify;

pub use cache::{stage_dir, standing, write, Standing};
pub use import::ImportError;
pub use plan::{graph, learned_stage, stage_key, stage_key_of_version, CodeVersion, CODE_VERSION};

use crate::attack::Method;
use crate::eval::stats::StatsError;
use crate::eval::EvalError;
use crate::hash::sha256_bytes;
use crate::nn::io::FileError;
use crate::report::ReportError;
use crate::rl::TrainError;
use crate::spec::{Plan, RenderKind, StageKind, VictimKind};
use cache::{adopt_leftovers, copy_from, lookup};
use clean::CleanError;
use lock::LockError;
use rollout::RolloutError;
use serde::{Deserialize, Serialize};
use slurm::SlurmError;
use std::path::{Path, PathBuf};
use std::time::Instant;
use verify::StoreError;

/// Why a run, one of its stages, or a look at a run folder failed. The
/// failure of computing a stage is wrapped in [`StageError::Stage`], which
/// names the stage; a wrapping variant keeps what it wraps as its source.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// Computing stage `stage` failed.
    #[error("stage {stage}")]
    Stage {
        /// The stage's name.
        stage: String,
        /// Why computing it failed.
        #[source]
        source: Box<StageError>,
    },
    /// Reading or writing a file of the run.
    #[error(transparent)]
    File(#[from] FileError),
    /// Reading a file to hash it.
    #[error(transparent)]
    Hash(#[from] crate::hash::HashError),
    /// A training stage, or the loading of a trained network.
    #[error(transparent)]
    Train(#[from] TrainError),
    /// An evaluation stage.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// A render stage.
    #[error(transparent)]
    Report(#[from] ReportError),
    /// A bootstrap interval of a claim in `results.ron` could not be drawn.
    #[error(transparent)]
    Stats(#[from] StatsError),
    /// A run folder that cannot be read as one, or a bad record in it.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The output folder may not be written, or a stage folder not removed.
    #[error(transparent)]
    Clean(#[from] CleanError),
    /// The run folder (or a stage of it) is locked by another process.
    #[error(transparent)]
    Lock(#[from] LockError),
    /// A stored rollout could not be read.
    #[error(transparent)]
    Rollout(#[from] RolloutError),
    /// Serialising a record (summary, results, manifest, timings) as RON.
    #[error(transparent)]
    Ron(#[from] ron::Error),
    /// Translating `results.ron` into its JSON twin.
    #[error("results.json: {0}")]
    Json(#[from] crate::nn::json::JsonError),
    /// A stage lacks the input its kind reads (a bug in the planner).
    #[error("stage {stage} has no {role} input")]
    NoInput {
        /// The stage's name.
        stage: String,
        /// The input missing: "victim" or "trained attacker".
        role: &'static str,
    },
    /// A stage reads a stage that is not listed before it (a bug in the planner).
    #[error("stage {stage} needs {input}, which is not before it in the graph")]
    Order {
        /// The reading stage.
        stage: String,
        /// The stage it reads.
        input: String,
    },
    /// `repro stage` of a stage the run's plan does not have.
    #[error("{}: the plan has no stage {stage}; its stages: {}", plan.display(), stages.join(", "))]
    NoStage {
        /// The run's `plan.ron`.
        plan: PathBuf,
        /// The stage asked for.
        stage: String,
        /// Every stage of the plan, in graph order.
        stages: Vec<String>,
    },
    /// `repro audit --stage` of a stage the run does not have.
    #[error("--stage {stage}: no such stage in this run (it has: {})", stages.join(", "))]
    NotInRun {
        /// The stage asked for.
        stage: String,
        /// Every stage of the run's plan, in graph order.
        stages: Vec<String>,
    },
    /// `repro stage` of a stage whose input is not stored under its key yet.
    #[error("stage {stage} reads {input}, which is not stored in {} with its key: compute it first", out.display())]
    InputMissing {
        /// The stage asked for.
        stage: String,
        /// The input stage (direct or not) that is missing.
        input: String,
        /// The run folder.
        out: PathBuf,
    },
    /// `repro stage` of a stage whose stored input fails verification.
    #[error("stage {stage} reads {input}, whose {file} fails verification: {why}")]
    InputCorrupt {
        /// The stage asked for.
        stage: String,
        /// The input stage whose outputs fail.
        input: String,
        /// The failing file, relative to the input's folder.
        file: String,
        /// What is wrong with it (missing, another sha256, ...).
        why: String,
    },
    /// A stage a cluster job should have computed is not stored under its key.
    #[error("stage {stage}: not stored in {} with its key after its job finished", out.display())]
    NotStored {
        /// The stage's name.
        stage: String,
        /// The run folder.
        out: PathBuf,
    },
    /// Computing a stage panicked in the local executor (a bug); the run
    /// stops with this error instead of waiting for the stage.
    #[error("stage {stage}: panicked (a bug; please report it)")]
    Panicked {
        /// The stage's name.
        stage: String,
    },
    /// The local scheduler finished without settling a stage (a bug).
    #[error("stage {stage} was never settled")]
    NeverSettled {
        /// The stage's name.
        stage: String,
    },
    /// Copying a render's output `file` to the run folder's top level.
    #[error("copying {file} to {}", out.display())]
    CopyingOut {
        /// The output file, e.g. `table2.md`.
        file: String,
        /// The run folder.
        out: PathBuf,
        /// Why it could not be read.
        #[source]
        source: crate::fsio::ReadError,
    },
    /// A trained network was asked for an attack that has none (a bug).
    #[error("attack {attack} runs no trained network")]
    NotLearned {
        /// The attack.
        attack: Method,
    },
    /// A training's `log.csv` does not end with its wall-clock column, so
    /// its curve cannot be cut from it.
    #[error("{}: the log's last column is not samples_per_s", path.display())]
    BadLog {
        /// The `log.csv`.
        path: PathBuf,
    },
    /// The temporary folder (`TMPDIR`, else /tmp) is no folder.
    #[error("the temporary folder {} (TMPDIR) is no folder: set TMPDIR to an existing folder", path.display())]
    NoTempDir {
        /// The folder.
        path: PathBuf,
    },
    /// Importing a committed file (a victim, an adversary, a defence).
    #[error(transparent)]
    Import(#[from] ImportError),
    /// The Slurm executor.
    #[error(transparent)]
    Slurm(#[from] SlurmError),
}

type Result<T, E = StageError> = std::result::Result<T, E>;

/// The configuration of one stage: exactly what its outputs depend on
/// (together with its inputs' outputs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum StageConfig {
    /// PPO training of the victim on one terrain.
    TrainVictim {
        /// The whole training config (seed, terrain, env, PPO, iterations).
        train: crate::rl::vecenv::TrainConfig,
    },
    /// A committed victim, copied in after its sha256 is checked.
    ImportVictim {
        /// The committed file and its sha256 (a scale's `victim_files`, or a
        /// maturity snapshot).
        victim: crate::spec::CommittedFile,
    },
    /// AGMR adversary training against the victim on one terrain.
    TrainAdversary {
        /// Master seed of the run.
        seed: u64,
        /// The terrain.
        terrain: crate::terrain::TerrainKind,
        /// Environment settings (the victim's, `victim.env`).
        env: crate::env::EnvConfig,
        /// The attack's settings (the spec's `attack`).
        #[serde(with = "crate::attack::wire")]
        attack: crate::attack::AttackConfig,
        /// The adversary's training (the plan's `adversary`).
        #[serde(with = "crate::train::adversary::wire")]
        adversary: crate::train::adversary::AdversaryTrain,
    },
    /// A committed AGMR adversary, copied in after its sha256, its victim
    /// and its settings (those TrainAdversary would train with) are checked.
    ImportAdversary {
        /// The committed file and its sha256 (a scale's `adversary_files`).
        file: crate::spec::CommittedFile,
        /// Master seed of the run.
        seed: u64,
        /// The terrain.
        terrain: crate::terrain::TerrainKind,
        /// Environment settings (the victim's, `victim.env`).
        env: crate::env::EnvConfig,
        /// The attack's settings (the spec's `attack`).
        #[serde(with = "crate::attack::wire")]
        attack: crate::attack::AttackConfig,
        /// The adversary's training (the plan's `adversary`).
        #[serde(with = "crate::train::adversary::wire")]
        adversary: crate::train::adversary::AdversaryTrain,
    },
    /// SA-RL adversary training against the victim on one terrain.
    TrainSarl {
        /// The whole training config.
        sarl: crate::train::sarl::SarlConfig,
    },
    /// PA-AD's director: the same trainer with an actor.
    TrainPaad {
        /// The whole training config (with its actor).
        paad: crate::train::sarl::SarlConfig,
    },
    /// Robust Sarsa's Q function of the victim.
    TrainSarsa {
        /// The whole training config.
        sarsa: crate::train::sarsa::SarsaConfig,
    },
    /// Adversarial fine-tuning of the victim under AGMR on one terrain.
    Defend {
        /// Master seed of the run.
        seed: u64,
        /// The terrain.
        terrain: crate::terrain::TerrainKind,
        /// The victim's training settings (its env is the defence's).
        victim: crate::spec::VictimSpec,
        /// The AGMR attack's settings (the spec's `attack`).
        #[serde(with = "crate::attack::wire")]
        attack: crate::attack::AttackConfig,
        /// The defence (the plan's `defense`).
        defense: crate::train::defense::DefenseTrain,
    },
    /// A committed defence (the final checkpoint of the fine-tuning): its
    /// sha256, victim, adversary and settings (those Defend would run with)
    /// are checked, and its policy written.
    ImportDefended {
        /// The committed checkpoint and its sha256 (a scale's `defended_files`).
        file: crate::spec::CommittedFile,
        /// Master seed of the run.
        seed: u64,
        /// The terrain.
        terrain: crate::terrain::TerrainKind,
        /// The victim's training settings (its env is the defence's).
        victim: crate::spec::VictimSpec,
        /// The AGMR attack's settings (the spec's `attack`).
        #[serde(with = "crate::attack::wire")]
        attack: crate::attack::AttackConfig,
        /// The defence (the plan's `defense`).
        defense: crate::train::defense::DefenseTrain,
    },
    /// One evaluation: a victim under one attack at one budget.
    Evaluate {
        /// Master seed of the run (episode seeds, bootstrap, attack streams).
        seed: u64,
        /// The terrain.
        terrain: crate::terrain::TerrainKind,
        /// Environment settings (the victim's, `victim.env`).
        env: crate::env::EnvConfig,
        /// Which victim is attacked.
        victim: VictimKind,
        /// No attack, or one.
        attack: Method,
        /// The attack's settings with its eps (None for "none").
        #[serde(with = "crate::attack::wire::option")]
        config: Option<crate::attack::AttackConfig>,
        /// Episodes run (`evaluate.episodes`).
        episodes: usize,
        /// Bootstrap resamples of the intervals.
        resamples: usize,
        /// Also write the per-step records as `records.csv` (`evaluate.record`).
        record: bool,
        /// Episodes whose observations are stored in `rollout.bin`.
        rollout_episodes: usize,
        /// `evaluate.diagnostics` (not written when off, so older keys stay).
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        diagnostics: bool,
        /// The training chain whose victim and attacker are evaluated
        /// (`crate::spec::Chains`); not written for chain 0, so its keys stay.
        #[serde(default, skip_serializing_if = "crate::ronfile::is_zero")]
        chain: u32,
    },
    /// One table or figure of the run.
    Render {
        /// What is rendered.
        kind: RenderKind,
        /// The whole plan: titles, scale, seeds, and Table 1's hyper-parameters.
        plan: Box<Plan>,
    },
}

/// One node of the graph.
#[derive(Clone, Debug)]
pub struct StageDef {
    /// Unique within a run, e.g. `eval-flat-original-pgd-0.125`.
    pub name: String,
    /// What kind of stage it is.
    pub(crate) kind: StageKind,
    /// Everything its outputs depend on besides its inputs (hashed into its key).
    pub config: StageConfig,
    /// Names of the stages whose outputs this one reads: a training, defence
    /// or evaluation stage reads its victim first ([`StageDef::victim`]),
    /// then the trained attacker it needs ([`StageDef::attacker`]); a render
    /// reads every stage before it.
    pub(crate) inputs: Vec<String>,
}

impl StageDef {
    /// The stage whose `policy.safetensors` is the victim this stage trains
    /// against, fine-tunes or evaluates.
    pub fn victim(&self) -> Result<&str> {
        self.input_at(0, "victim")
    }

    /// The stage that trained the attacker this one reads: AGMR's adversary
    /// for a defence, the learned attack's training for its evaluation.
    pub fn attacker(&self) -> Result<&str> {
        self.input_at(1, "trained attacker")
    }

    fn input_at(&self, i: usize, role: &'static str) -> Result<&str> {
        self.inputs.get(i).map(String::as_str).ok_or_else(|| StageError::NoInput { stage: self.name.clone(), role })
    }
}

/// A stored output file.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct OutputFile {
    /// Path relative to the stage folder.
    pub(crate) file: String,
    /// sha256 of its bytes (hex).
    pub sha256: String,
}

/// An input of a stage: the stage's name and its output digest.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct InputRef {
    /// The input stage's name.
    pub stage: String,
    /// Its output digest ([`StageRecord::digest`]).
    pub(crate) digest: String,
}

/// What `stage.ron` and the manifest record of a stage.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct StageRecord {
    /// The stage's name.
    pub name: String,
    /// Its kind.
    pub(crate) kind: StageKind,
    /// Its key (hex; the module doc gives the formula).
    pub key: String,
    /// Its inputs with the output digests they had when it was computed.
    pub inputs: Vec<InputRef>,
    /// Its output files with their sha256, in the order the stage wrote them.
    pub outputs: Vec<OutputFile>,
}

impl StageRecord {
    /// sha256 over the (file, sha256) pairs, in order.
    pub fn digest(&self) -> String {
        output_digest(&self.outputs)
    }
}

/// The output digest of a stage with these outputs: sha256 over the
/// (file, sha256) pairs, in order.
pub(crate) fn output_digest(outputs: &[OutputFile]) -> String {
    let mut h = crate::hash::Hasher::new();
    for o in outputs {
        h.bytes(o.file.as_bytes()).bytes(o.sha256.as_bytes());
    }
    h.finish()
}

/// `<run>/manifest.ron`: the plan's hash and every stage. No times.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Format version of the manifest (1).
    pub(crate) format: u32,
    /// The spec's name (its file stem, e.g. "table2").
    pub(crate) spec: String,
    /// The paper element reproduced, e.g. "Table 2".
    pub(crate) element: String,
    /// The scale the run used.
    pub(crate) scale: String,
    /// sha256 of `<run>/plan.ron` (the canonical resolved spec).
    pub(crate) plan_sha256: String,
    /// Every stage's record, in graph order.
    pub stages: Vec<StageRecord>,
    /// sha256 of `<run>/results.ron`.
    pub results_sha256: String,
}

/// `<run>/timings.ron`: wall time per stage, kept out of every hash.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Timings {
    /// Threads of each stage (`--threads`).
    pub(crate) threads: usize,
    /// Wall-clock seconds of the whole run.
    pub total_s: f64,
    /// Per stage, in graph order: (name, seconds, "reused" or "computed").
    pub stages: Vec<(String, f64, String)>,
}

/// What happened to a stage in this run.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Event {
    /// Outputs present, key equal, hashes verified.
    Reused(String),
    /// Computed (no previous outputs, or another key).
    Computed(String),
    /// Previous outputs had the same key but failed verification.
    Corrupted {
        /// The stage's name.
        stage: String,
        /// The output that failed, relative to the stage folder.
        file: String,
        /// What is wrong with it.
        why: String,
    },
    /// Taken, verified, from another run folder (`RunOptions::reuse`).
    Copied {
        /// The stage's name.
        stage: String,
        /// The run folder it was copied from.
        from: PathBuf,
    },
    /// Another run folder had this stage with the same key, but it failed
    /// verification there, so it was not taken.
    Rejected {
        /// The stage's name.
        stage: String,
        /// The other run folder.
        from: PathBuf,
        /// The output that failed there, relative to the stage folder.
        file: String,
        /// What is wrong with it.
        why: String,
    },
}

/// Where the stages of a run are computed. No choice changes a result.
#[derive(Clone, Debug)]
pub enum Executor {
    /// In this process, up to `jobs` stages at once (`repro run --jobs`).
    Local {
        /// The most stages computed at once.
        jobs: usize,
    },
    /// One Slurm job per stage (`repro run --executor slurm`).
    Slurm(slurm::SlurmOptions),
}

impl Executor {
    /// The executor that runs this choice.
    fn execute(&self) -> Box<dyn Execute + '_> {
        match self {
            Executor::Local { jobs } => Box::new(schedule::Local { jobs: *jobs }),
            Executor::Slurm(s) => Box::new(slurm::Slurm(s)),
        }
    }
}

/// Runs the stages of a run: settles every stage of the graph (reused,
/// copied from a `--reuse` folder, or computed), the records in graph
/// order. The local executor ([`schedule::Local`]) computes in this
/// process; the Slurm executor ([`slurm::Slurm`]) as one cluster job per
/// stage, each running [`one`]. The planner ([`plan`]) and the cache
/// ([`cache`]) are the same for every executor, so no executor changes a
/// key, a record or a manifest.
pub(crate) trait Execute {
    /// The locks on `out` the run holds from its start to its end.
    fn lock(&self, out: &Path) -> Result<Vec<lock::RunLock>>;
    /// Settles every stage of `defs` (the graph of `plan`) in the run folder `out`.
    fn settle_all(&self, plan: &Plan, defs: &[StageDef], out: &Path, opts: &RunOptions) -> Result<Vec<schedule::Settled>>;
}

/// Options of a run that never change a result.
pub struct RunOptions {
    /// Threads of each stage.
    pub threads: usize,
    /// Where the stages are computed (here, or as Slurm jobs).
    pub executor: Executor,
    /// The spec file's folder: `victim_files` paths are relative to it.
    pub base: PathBuf,
    /// Other run folders whose verified stages with the same key are copied
    /// in instead of being recomputed.
    pub reuse: Vec<PathBuf>,
    /// Delete the run folder's stages first (only what this program wrote:
    /// `clean::fresh`).
    pub fresh: bool,
    /// Progress lines (stage started/finished), from any stage's thread.
    pub log: Box<dyn Fn(&str) + Send + Sync>,
    /// Report the progress of training stages (a bar on a terminal, else a line at a steady interval).
    pub progress: bool,
}

/// What a run produced.
pub struct RunOutcome {
    /// The run's manifest, as written.
    pub manifest: Manifest,
    /// The text of `manifest.ron`.
    pub manifest_text: String,
    /// The text of `results.ron`.
    pub results_text: String,
    /// What happened to every stage, in graph order.
    pub events: Vec<Event>,
    /// Wall-clock times, as written to `timings.ron`.
    pub timings: Timings,
}

/// `results.json`: `results` as JSON (`nn::json`'s mapping of the compact
/// RON, without struct names: objects, arrays, strings).
pub(crate) fn results_json(results: &crate::artifacts::Results) -> Result<String> {
    Ok(crate::nn::json::from_ron(&ron::to_string(results)?)?)
}

/// Runs `plan` into `out`: every stage (reused or computed, by
/// [`RunOptions::executor`]), then `results.ron`, the tables and figures,
/// `manifest.ron` and `timings.ron`.
///
/// The smoke spec's whole pipeline, twice: the second run reuses every stage.
///
/// ```
/// use agmr_repro::stage::{run, Event, Executor, RunOptions};
/// let spec = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("specs/smoke.ron");
/// let plan = agmr_repro::spec::load(&spec)?.resolve("smoke")?;
/// let out = std::env::temp_dir().join(format!("agmr-doc-run-{}", std::process::id()));
/// let opts = || RunOptions {
///     threads: 1,
///     executor: Executor::Local { jobs: 1 },
///     base: spec.parent().unwrap().to_path_buf(),
///     reuse: Vec::new(),
///     fresh: false,
///     log: Box::new(|_| {}),
///     progress: false,
/// };
/// let first = run(&plan, &out, opts())?;
/// let again = run(&plan, &out, opts())?;
/// assert_eq!(first.manifest_text, again.manifest_text);
/// assert!(again.events.iter().all(|e| matches!(e, Event::Reused(_))));
/// std::fs::remove_dir_all(&out)?;
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn run(plan: &Plan, out: &Path, opts: RunOptions) -> Result<RunOutcome> {
    let t_run = Instant::now();
    clean::check_out_folder(out)?;
    let executor = opts.executor.execute();
    let locks = executor.lock(out)?;
    for left in locks.iter().filter_map(|l| l.left()).filter(|_| opts.progress) {
        eprintln!(
            "note: {} was left by a run that no longer holds it ({left}): killed, or run on another machine; \
             its unfinished stages resume from their newest checkpoints",
            out.join(lock::LOCK_FILE).display()
        );
    }
    verify::check_layout(out)?;
    // Written while the lock is held, however the run ends.
    let journal = journal::Journal::start(out)?;
    let outcome = run_held(plan, out, &opts, executor.as_ref(), t_run);
    let ended = journal.end(if outcome.is_ok() { "finished" } else { "failed" });
    let outcome = outcome?;
    ended?;
    drop(locks);
    Ok(outcome)
}

/// [`run`] once the folder's lock is held and its layout checked.
fn run_held(plan: &Plan, out: &Path, opts: &RunOptions, executor: &dyn Execute, t_run: Instant) -> Result<RunOutcome> {
    if opts.fresh {
        clean::fresh(&out.join("stages"))?;
    }
    std::fs::create_dir_all(out.join("stages")).map_err(FileError::io("create", out))?;
    let plan_text = plan.canonical();
    write(&out.join("plan.ron"), plan_text.as_bytes())?;
    let defs = graph(plan);
    let n = defs.len();
    let settled = executor.settle_all(plan, &defs, out, opts)?;
    let mut records: Vec<StageRecord> = Vec::with_capacity(n);
    let mut events = Vec::new();
    let mut timings = Timings { threads: opts.threads, ..Timings::default() };
    for s in settled {
        let how = if matches!(s.events.last(), Some(Event::Reused(_) | Event::Copied { .. })) { "reused" } else { "computed" };
        timings.stages.push((s.record.name.clone(), s.seconds, how.into()));
        events.extend(s.events);
        records.push(s.record);
    }
    // The run folder's top level: results, tables and figures.
    let results = exec::results(plan, out, &records)?;
    let results_text = ron::ser::to_string_pretty(&results, ron::ser::PrettyConfig::default().struct_names(true))?;
    write(&out.join("results.ron"), results_text.as_bytes())?;
    // Its JSON twin, for readers without RON (jq, Python's json): derived,
    // in no hash; the audit checks it against results.ron.
    write(&out.join(crate::artifacts::RESULTS_JSON), results_json(&results)?.as_bytes())?;
    let mut md = String::new();
    let mut tex = String::new();
    for r in records.iter().filter(|r| r.kind == StageKind::Render) {
        let dir = stage_dir(out, &r.name);
        for o in &r.outputs {
            let from = dir.join(&o.file);
            let bytes = crate::fsio::read_own(&from, crate::fsio::MAX_TENSORS_BYTES, "render output")
                .map_err(|source| StageError::CopyingOut { file: o.file.clone(), out: out.to_path_buf(), source })?;
            write(&out.join(&o.file), &bytes)?;
            let all = if o.file.ends_with(".md") {
                &mut md
            } else if o.file.ends_with(".tex") {
                &mut tex
            } else {
                continue;
            };
            let text =
                String::from_utf8(bytes).map_err(|source| FileError::from(crate::fsio::ReadError::NotText { path: from, source }))?;
            all.push_str(&text);
            all.push('\n');
        }
    }
    if !md.is_empty() {
        write(&out.join("table.md"), md.as_bytes())?;
        write(&out.join("table.tex"), tex.as_bytes())?;
    }
    let manifest = Manifest {
        format: 1,
        spec: plan.spec.clone(),
        element: plan.element.clone(),
        scale: plan.scale.clone(),
        plan_sha256: sha256_bytes(plan_text.as_bytes()),
        stages: records,
        results_sha256: sha256_bytes(results_text.as_bytes()),
    };
    let manifest_text = ron::ser::to_string_pretty(&manifest, ron::ser::PrettyConfig::default().struct_names(true))?;
    write(&out.join("manifest.ron"), manifest_text.as_bytes())?;
    timings.total_s = t_run.elapsed().as_secs_f64();
    let tt = ron::ser::to_string_pretty(&timings, ron::ser::PrettyConfig::default())?;
    write(&out.join("timings.ron"), tt.as_bytes())?;
    platform::Platform::here().write(out)?;
    Ok(RunOutcome { manifest, manifest_text, results_text, events, timings })
}

/// `<run>/plan.ron`, which must read back as a plan whose canonical text it
/// is (the plan a run wrote, unedited).
pub(crate) fn read_plan(run: &Path) -> Result<Plan> {
    let path = run.join("plan.ron");
    let bad = |why: String| StoreError::BadRecord { path: path.clone(), why };
    let text = verify::read_record(&path, verify::MAX_RECORD_BYTES).map_err(bad)?;
    let plan: Plan = ron::from_str(&text).map_err(|e| bad(format!("not a plan of this version: {e}")))?;
    if plan.canonical() != text {
        return Err(bad("not in the canonical form a run writes (edited?)".into()).into());
    }
    Ok(plan)
}

/// Computes exactly one stage, `name`, of the planned run folder `out`
/// (`repro stage`, what each cluster job runs): its plan is `plan.ron`, and
/// every stage it reads must be stored there and verify. Under the run
/// folder's rules (key, temporary folder, atomic rename, record) and locks
/// (`lock::RunLock::for_stage`); a stage already stored with its key is
/// only verified.
pub fn one(out: &Path, name: &str, opts: &RunOptions) -> Result<(StageRecord, Vec<Event>)> {
    let plan = read_plan(out)?;
    let defs = graph(&plan);
    let Some(at) = defs.iter().position(|d| d.name == name) else {
        let stages = defs.iter().map(|d| d.name.clone()).collect();
        return Err(StageError::NoStage { plan: out.join("plan.ron"), stage: name.to_string(), stages });
    };
    let _locks = lock::RunLock::for_stage(out, name)?;
    verify::check_layout(out)?;
    // The stages `name` reads, directly or not: inputs come before their readers.
    let mut needed: std::collections::BTreeSet<&str> = defs[at].inputs.iter().map(String::as_str).collect();
    for d in defs[..at].iter().rev() {
        if needed.contains(d.name.as_str()) {
            needed.extend(d.inputs.iter().map(String::as_str));
        }
    }
    let mut records: Vec<StageRecord> = Vec::new();
    for def in defs[..at].iter().filter(|d| needed.contains(d.name.as_str())) {
        let inputs = references(def, &records)?;
        let key = stage_key(def, &inputs);
        match lookup(&stage_dir(out, &def.name), &def.name, &key) {
            Ok(Some(rec)) => records.push(rec),
            Ok(None) => {
                return Err(StageError::InputMissing { stage: name.to_string(), input: def.name.clone(), out: out.to_path_buf() });
            }
            Err((file, why)) => return Err(StageError::InputCorrupt { stage: name.to_string(), input: def.name.clone(), file, why }),
        }
    }
    let inputs = references(&defs[at], &records)?;
    let s = settle(&defs[at], (at, defs.len()), inputs, out, opts, Compute::Here { label: false })?;
    Ok((s.record, s.events))
}

/// The references to the inputs of `def` among `records`.
fn references(def: &StageDef, records: &[StageRecord]) -> Result<Vec<InputRef>> {
    def.inputs
        .iter()
        .map(|name| {
            let r = records
                .iter()
                .find(|r| &r.name == name)
                .ok_or_else(|| StageError::Order { stage: def.name.clone(), input: name.clone() })?;
            Ok(InputRef { stage: name.clone(), digest: r.digest() })
        })
        .collect()
}

/// Whether [`settle`] may compute a stage that is neither stored nor in a
/// `--reuse` folder.
#[derive(Clone, Copy)]
pub(super) enum Compute {
    /// Here, in this process; `label`: several stages run at once, so
    /// their progress lines name the stage.
    Here { label: bool },
    /// Never: the stages were computed elsewhere (the jobs of a cluster),
    /// and one that is missing is an error.
    Never,
}

/// Settles stage `def` (number `at.0` of `at.1`) of the run in `out`, given
/// its inputs' references: reused when stored under its key with every
/// sha256, else copied from a `--reuse` folder, else computed.
pub(super) fn settle(
    def: &StageDef,
    at: (usize, usize),
    inputs: Vec<InputRef>,
    out: &Path,
    opts: &RunOptions,
    compute: Compute,
) -> Result<schedule::Settled> {
    let (i, n) = (at.0 + 1, at.1);
    let key = stage_key(def, &inputs);
    let dir = stage_dir(out, &def.name);
    let t0 = Instant::now();
    let mut events = Vec::new();
    let reused = match lookup(&dir, &def.name, &key) {
        Ok(Some(rec)) => Some(rec),
        Ok(None) => None,
        Err((file, why)) => {
            (opts.log)(&format!("stage {}: stored output {file} failed verification ({why}); recomputing", def.name));
            events.push(Event::Corrupted { stage: def.name.clone(), file, why });
            None
        }
    };
    let copied = match reused {
        Some(_) => None,
        None => copy_from(&opts.reuse, &dir, &def.name, &key, &inputs, &mut events)?,
    };
    let record = match (reused, copied, compute) {
        (Some(rec), _, _) => {
            let how = if matches!(compute, Compute::Never) { "verified" } else { "reused" };
            (opts.log)(&format!("[{i}/{n}] {} {how}", def.name));
            events.push(Event::Reused(def.name.clone()));
            rec
        }
        (None, Some((rec, from)), _) => {
            (opts.log)(&format!("[{i}/{n}] {} reused from {}", def.name, from.display()));
            events.push(Event::Copied { stage: def.name.clone(), from });
            rec
        }
        (None, None, Compute::Here { label }) => {
            (opts.log)(&format!("[{i}/{n}] {} ...", def.name));
            let label = label.then(|| def.name.clone());
            let rec = compute_stage(def, &key, inputs, out, opts, label)
                .map_err(|e| StageError::Stage { stage: def.name.clone(), source: Box::new(e) })?;
            (opts.log)(&format!("[{i}/{n}] {} done in {:.2} s", def.name, t0.elapsed().as_secs_f64()));
            events.push(Event::Computed(def.name.clone()));
            rec
        }
        (None, None, Compute::Never) => return Err(StageError::NotStored { stage: def.name.clone(), out: out.to_path_buf() }),
    };
    Ok(schedule::Settled { record, events, seconds: t0.elapsed().as_secs_f64() })
}

/// Computes one stage into `<name>.tmp-<pid>/` and moves it into place.
fn compute_stage(
    def: &StageDef,
    key: &str,
    inputs: Vec<InputRef>,
    run: &Path,
    opts: &RunOptions,
    label: Option<String>,
) -> Result<StageRecord> {
    let dir = stage_dir(run, &def.name);
    let tmp = run.join("stages").join(format!("{}.tmp-{}", def.name, std::process::id()));
    let pending = tmp.join(cache::PENDING);
    // The outputs of another key, or corrupted ones; never a file of the user's.
    clean::remove_stage(&dir)?;
    // A killed training stage with the same key resumes from its checkpoints.
    let resume = adopt_leftovers(&run.join("stages"), &def.name, key, &tmp)?;
    std::fs::create_dir_all(&tmp).map_err(FileError::io("create", &tmp))?;
    write(&pending, key.as_bytes())?;
    let ctx = exec::Ctx { run, base: &opts.base, threads: opts.threads, resume, progress: opts.progress, label };
    let files = match exec::compute(def, &ctx, &tmp) {
        Ok(f) => f,
        Err(e) => {
            // A training stage keeps its checkpoints to resume from; any other
            // failed stage leaves nothing behind.
            if !def.kind.is_training() {
                let _ = std::fs::remove_dir_all(&tmp);
            }
            return Err(e);
        }
    };
    cache::store(run, def, key, inputs, &tmp, files)
}
