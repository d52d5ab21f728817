//! The content-addressed stage graph of a run.
//!
//! A [`Plan`] becomes a list of [`StageDef`]s in dependency order: victim
//! training (or the import of a committed victim) per terrain, adversary
//! training, defence, one evaluation per (terrain, victim, attack, eps), and
//! the renders. A stage's key is
//!
//! `sha256("agmr-repro/stage/v1" || CODE_VERSION || len || canonical RON of its config || for each input: len || name || len || output digest)`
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
//! A run holds the folder's lock ([`lock::RunLock`]) from start to end: one
//! writer per run folder (a Slurm run shares it with its own jobs, each of
//! which holds its stage's lock). Where stages are computed is the
//! [`Executor`]'s business: [`schedule`] runs them in this process, up to
//! `--jobs` at once; [`slurm`] makes each a cluster job running [`one`]. A stage is computed in `<name>.tmp-<pid>/` (a
//! folder of this process alone) and renamed into place once its record is
//! written, so a killed run never leaves a half stage that looks whole; a
//! training stage killed midway resumes from its newest checkpoint when the
//! rerun has the same key (the rerun, holding the lock, adopts the dead
//! run's temporary folder).

pub mod audit;
pub mod clean;
pub mod estimate;
pub mod exec;
pub mod ext;
pub mod lock;
pub mod platform;
pub mod rollout;
pub mod schedule;
pub mod slurm;
pub mod verify;

use crate::attack::Method;
use crate::hash::{sha256_bytes, sha256_file};
use crate::spec::{Plan, RenderKind, StageKind, VictimKind};
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The configuration of one stage: exactly what its outputs depend on
/// (together with its inputs' outputs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum StageConfig {
    TrainVictim {
        train: crate::rl::vecenv::TrainConfig,
    },
    /// A committed victim, copied in after its sha256 is checked.
    ImportVictim {
        victim: crate::spec::VictimFile,
    },
    TrainAdversary {
        seed: u64,
        terrain: crate::terrain::TerrainKind,
        env: crate::env::EnvConfig,
        attack: crate::attack::AttackConfig,
        adversary: crate::spec::AdversarySpec,
    },
    TrainSarl {
        sarl: crate::sarl::SarlConfig,
    },
    /// PA-AD's director: the same trainer with an actor.
    TrainPaad {
        paad: crate::sarl::SarlConfig,
    },
    /// Robust Sarsa's Q function of the victim.
    TrainSarsa {
        sarsa: crate::sarsa::SarsaConfig,
    },
    Defend {
        seed: u64,
        terrain: crate::terrain::TerrainKind,
        victim: crate::spec::VictimSpec,
        attack: crate::attack::AttackConfig,
        defense: crate::spec::DefenseSpec,
    },
    Evaluate {
        seed: u64,
        terrain: crate::terrain::TerrainKind,
        env: crate::env::EnvConfig,
        victim: VictimKind,
        /// No attack, or one.
        attack: Method,
        /// The attack's settings with its eps (None for "none").
        config: Option<crate::attack::AttackConfig>,
        episodes: usize,
        /// Bootstrap resamples of the intervals.
        resamples: usize,
        record: bool,
        rollout_episodes: usize,
        /// `evaluate.diagnostics` (not written when off, so older keys stay).
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        diagnostics: bool,
    },
    Render {
        kind: RenderKind,
        plan: Box<Plan>,
    },
}

/// One node of the graph.
#[derive(Clone, Debug)]
pub struct StageDef {
    /// Unique within a run, e.g. `eval-flat-original-pgd-0.125`.
    pub name: String,
    pub kind: StageKind,
    pub config: StageConfig,
    /// Names of the stages whose outputs this one reads: a training, defence
    /// or evaluation stage reads its victim first ([`StageDef::victim`]),
    /// then the trained attacker it needs ([`StageDef::attacker`]); a render
    /// reads every stage before it.
    pub inputs: Vec<String>,
}

impl StageDef {
    /// The stage whose `policy.safetensors` is the victim this stage trains
    /// against, fine-tunes or evaluates.
    pub fn victim(&self) -> anyhow::Result<&str> {
        self.input_at(0, "victim")
    }

    /// The stage that trained the attacker this one reads: AGMR's adversary
    /// for a defence, the learned attack's training for its evaluation.
    pub fn attacker(&self) -> anyhow::Result<&str> {
        self.input_at(1, "trained attacker")
    }

    fn input_at(&self, i: usize, role: &str) -> anyhow::Result<&str> {
        self.inputs.get(i).map(String::as_str).ok_or_else(|| anyhow::anyhow!("stage {} has no {role} input", self.name))
    }
}

/// A stored output file.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct OutputFile {
    /// Path relative to the stage folder.
    pub file: String,
    pub sha256: String,
}

/// An input of a stage: the stage's name and its output digest.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct InputRef {
    pub stage: String,
    pub digest: String,
}

/// What `stage.ron` and the manifest record of a stage.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct StageRecord {
    pub name: String,
    pub kind: StageKind,
    pub key: String,
    pub inputs: Vec<InputRef>,
    pub outputs: Vec<OutputFile>,
}

impl StageRecord {
    /// sha256 over the (file, sha256) pairs, in order.
    pub fn digest(&self) -> String {
        output_digest(&self.outputs)
    }
}

pub fn output_digest(outputs: &[OutputFile]) -> String {
    let mut h = crate::hash::Hasher::new();
    for o in outputs {
        h.bytes(o.file.as_bytes()).bytes(o.sha256.as_bytes());
    }
    h.finish()
}

/// `<run>/manifest.ron`: the plan's hash and every stage. No times.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: u32,
    pub spec: String,
    pub element: String,
    pub scale: String,
    /// sha256 of `<run>/plan.ron` (the canonical resolved spec).
    pub plan_sha256: String,
    pub stages: Vec<StageRecord>,
    /// sha256 of `<run>/results.ron`.
    pub results_sha256: String,
}

/// `<run>/timings.ron`: wall time per stage, kept out of every hash.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct Timings {
    pub threads: usize,
    pub total_s: f64,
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
    Corrupted { stage: String, file: String, why: String },
    /// Taken, verified, from another run folder (`RunOptions::reuse`).
    Copied { stage: String, from: PathBuf },
    /// Another run folder had this stage with the same key, but it failed
    /// verification there, so it was not taken.
    Rejected { stage: String, from: PathBuf, file: String, why: String },
}

/// Where the stages of a run are computed. No choice changes a result.
#[derive(Clone, Debug)]
pub enum Executor {
    /// In this process, up to `jobs` stages at once (`repro run --jobs`).
    Local { jobs: usize },
    /// One Slurm job per stage (`repro run --executor slurm`).
    Slurm(slurm::SlurmOptions),
}

/// Options of a run that never change a result.
pub struct RunOptions {
    /// Threads of each stage.
    pub threads: usize,
    pub executor: Executor,
    /// The spec file's folder: `victim_files` paths are relative to it.
    pub base: PathBuf,
    /// Other run folders whose verified stages with the same key are copied
    /// in instead of being recomputed.
    pub reuse: Vec<PathBuf>,
    /// Delete the run folder's stages first (only what this program wrote:
    /// [`clean::fresh`]).
    pub fresh: bool,
    /// Progress lines (stage started/finished), from any stage's thread.
    pub log: Box<dyn Fn(&str) + Send + Sync>,
    /// Report the progress of training stages (a bar on a terminal, else a line at a steady interval).
    pub progress: bool,
}

/// What a run produced.
pub struct RunOutcome {
    pub manifest: Manifest,
    pub manifest_text: String,
    pub results_text: String,
    pub events: Vec<Event>,
    pub timings: Timings,
}

/// The stage graph of a plan, in dependency order.
pub fn graph(plan: &Plan) -> Vec<StageDef> {
    let mut out = Vec::new();
    let t = |k: crate::terrain::TerrainKind| k.name();
    for &terrain in &plan.terrains {
        if plan.has(StageKind::TrainVictim) {
            let (kind, config) = match plan.victim_file(terrain) {
                Some(f) => (StageKind::ImportVictim, StageConfig::ImportVictim { victim: f.clone() }),
                None => (StageKind::TrainVictim, StageConfig::TrainVictim { train: plan.victim.train_config(plan.seed, terrain) }),
            };
            out.push(StageDef { name: victim_stage(plan, terrain), kind, config, inputs: vec![] });
        }
    }
    for &terrain in &plan.terrains {
        if plan.has(StageKind::TrainAdversary) {
            out.push(StageDef {
                name: format!("train-adversary-{}", t(terrain)),
                kind: StageKind::TrainAdversary,
                config: StageConfig::TrainAdversary {
                    seed: plan.seed,
                    terrain,
                    env: plan.victim.env.clone(),
                    attack: plan.attack.clone(),
                    adversary: plan.adversary.clone(),
                },
                inputs: vec![victim_stage(plan, terrain)],
            });
        }
    }
    for (method, kind, spec) in [(Method::Sarl, StageKind::TrainSarl, &plan.sarl), (Method::Paad, StageKind::TrainPaad, &plan.paad)] {
        for &terrain in plan.terrains.iter().filter(|_| plan.has(kind)) {
            let Some(spec) = spec else { continue };
            let cfg = spec.config(plan.seed, terrain, &plan.victim.env, &plan.attack, method == Method::Paad);
            let config = if method == Method::Sarl { StageConfig::TrainSarl { sarl: cfg } } else { StageConfig::TrainPaad { paad: cfg } };
            out.push(StageDef { name: learned_stage(method, terrain), kind, config, inputs: vec![victim_stage(plan, terrain)] });
        }
    }
    for &terrain in plan.terrains.iter().filter(|_| plan.has(StageKind::TrainSarsa)) {
        let Some(train) = &plan.sarsa else { continue };
        let sarsa = crate::sarsa::SarsaConfig { seed: plan.seed, terrain, env: plan.victim.env.clone(), train: train.clone() };
        out.push(StageDef {
            name: learned_stage(Method::Sarsa, terrain),
            kind: StageKind::TrainSarsa,
            config: StageConfig::TrainSarsa { sarsa },
            inputs: vec![victim_stage(plan, terrain)],
        });
    }
    for &terrain in &plan.terrains {
        if plan.has(StageKind::Defend) {
            out.push(StageDef {
                name: format!("defend-{}", t(terrain)),
                kind: StageKind::Defend,
                config: StageConfig::Defend {
                    seed: plan.seed,
                    terrain,
                    victim: plan.victim.clone(),
                    attack: plan.attack.clone(),
                    defense: plan.defense.clone(),
                },
                inputs: vec![victim_stage(plan, terrain), format!("train-adversary-{}", t(terrain))],
            });
        }
    }
    if plan.has(StageKind::Evaluate) {
        for &terrain in &plan.terrains {
            for &victim in &plan.evaluate.victims {
                for &attack in &plan.evaluate.attacks {
                    for (eps, units) in budgets(attack, &plan.evaluate.eps, &plan.evaluate.units) {
                        let mut inputs = vec![match victim {
                            VictimKind::Original => victim_stage(plan, terrain),
                            VictimKind::Defended => format!("defend-{}", t(terrain)),
                            VictimKind::Snapshot(it) => snapshot_stage(terrain, it),
                        }];
                        match attack {
                            Method::Agmr => inputs.push(format!("train-adversary-{}", t(terrain))),
                            Method::Sarl | Method::Paad | Method::Sarsa => inputs.push(learned_stage(attack, terrain)),
                            _ => {}
                        }
                        out.push(eval_stage(plan, terrain, victim, attack, eps, units, inputs));
                    }
                }
            }
        }
        // Victims at several training lengths: every attack but the learned ones
        // (their networks were trained against the final victim).
        for snap in plan.evaluate.maturity.iter().flat_map(|m| &m.victims).filter(|s| plan.terrains.contains(&s.terrain)) {
            let import = snapshot_stage(snap.terrain, snap.iteration);
            out.push(StageDef {
                name: import.clone(),
                kind: StageKind::ImportVictim,
                config: StageConfig::ImportVictim { victim: snap.file() },
                inputs: vec![],
            });
            let eps = &plan.evaluate.maturity.as_ref().expect("a snapshot comes from maturity").eps;
            for &attack in plan.evaluate.attacks.iter().filter(|a| !a.is_learned()) {
                for (e, units) in budgets(attack, eps, &plan.evaluate.units) {
                    out.push(eval_stage(plan, snap.terrain, VictimKind::Snapshot(snap.iteration), attack, e, units, vec![import.clone()]));
                }
            }
        }
    }
    if plan.has(StageKind::Render) {
        let computed: Vec<String> = out.iter().map(|s| s.name.clone()).collect();
        for &kind in &plan.render {
            out.push(StageDef {
                name: format!("render-{}", kind.name()),
                kind: StageKind::Render,
                config: StageConfig::Render { kind, plan: Box::new(plan.clone()) },
                inputs: computed.clone(),
            });
        }
    }
    out
}

/// The name of the SA-RL (`train-sarl-T`), PA-AD (`train-paad-T`) or robust Sarsa (`train-sarsa-T`) training stage of `terrain`.
pub fn learned_stage(method: Method, terrain: crate::terrain::TerrainKind) -> String {
    format!("train-{}-{}", method.name(), terrain.name())
}

/// The name of the stage that imports the snapshot of `terrain`'s victim after `iteration` iterations.
pub fn snapshot_stage(terrain: crate::terrain::TerrainKind, iteration: u64) -> String {
    format!("import-snapshot-{}-{iteration}", terrain.name())
}

/// The budgets `attack` is evaluated at: every eps in every unit, or none
/// for the clean victim ([`Method::None`]).
fn budgets<'a>(attack: Method, eps: &[f32], units: &'a [crate::attack::EpsUnits]) -> Vec<(Option<f32>, &'a crate::attack::EpsUnits)> {
    if !attack.is_attack() {
        return vec![(None, &crate::attack::EpsUnits::Normalised)];
    }
    units.iter().flat_map(|u| eps.iter().map(move |&e| (Some(e), u))).collect()
}

/// One evaluation stage of `plan`.
fn eval_stage(
    plan: &Plan,
    terrain: crate::terrain::TerrainKind,
    victim: VictimKind,
    attack: Method,
    eps: Option<f32>,
    units: &crate::attack::EpsUnits,
    inputs: Vec<String>,
) -> StageDef {
    StageDef {
        name: crate::artifacts::eval_name(terrain, victim, attack, eps, units),
        kind: StageKind::Evaluate,
        config: StageConfig::Evaluate {
            seed: plan.seed,
            terrain,
            env: plan.victim.env.clone(),
            victim,
            attack,
            config: eps.map(|e| crate::attack::AttackConfig { eps: e, eps_units: units.clone(), ..plan.attack.clone() }),
            episodes: plan.evaluate.episodes,
            resamples: plan.evaluate.resamples,
            record: plan.evaluate.record,
            rollout_episodes: plan.evaluate.rollout_episodes,
            diagnostics: plan.evaluate.diagnostics,
        },
        inputs,
    }
}

/// The name of the stage that provides the original victim on `terrain`.
pub fn victim_stage(plan: &Plan, terrain: crate::terrain::TerrainKind) -> String {
    match plan.victim_file(terrain) {
        Some(_) => format!("import-victim-{}", terrain.name()),
        None => format!("train-victim-{}", terrain.name()),
    }
}

/// The version of the result-bearing code, part of every key: bump it when
/// a change of the code (not of a spec) changes any stage's outputs, so that
/// stored stages of older code are never reused. (`cargo test` catches a
/// forgotten bump: the golden manifests then differ.)
pub const CODE_VERSION: u32 = 2;

/// The key of a stage with the given inputs.
pub fn stage_key(def: &StageDef, inputs: &[InputRef]) -> String {
    stage_key_of_version(def, inputs, CODE_VERSION)
}

/// The key the code of version `code_version` gave the stage (for telling a
/// stage of older code from a tampered one).
pub fn stage_key_of_version(def: &StageDef, inputs: &[InputRef], code_version: u32) -> String {
    let cfg = ron::ser::to_string(&def.config).expect("stage configs serialise");
    let mut h = crate::hash::Hasher::new();
    h.bytes(b"agmr-repro/stage/v1");
    h.u64(code_version as u64);
    h.bytes(cfg.as_bytes());
    for i in inputs {
        h.bytes(i.stage.as_bytes()).bytes(i.digest.as_bytes());
    }
    h.finish()
}

/// `<run>/stages/<name>`.
pub fn stage_dir(run: &Path, name: &str) -> PathBuf {
    run.join("stages").join(name)
}

/// Checks a stored stage against `key`; Ok(Some(record)) when it can be
/// reused. Its record and outputs must be regular files inside the stage
/// folder (no `..`, no absolute path, no symbolic link), every output must
/// have its recorded sha256, and where the run folder's `manifest.ron` lists
/// the stage with this key it must list the same outputs: an output edited
/// together with its `stage.ron` is caught there, unless the manifest was
/// edited too, which only re-execution (`repro audit`) can catch.
fn verify(dir: &Path, name: &str, key: &str) -> std::result::Result<Option<StageRecord>, (String, String)> {
    let rec_path = dir.join("stage.ron");
    if !dir.is_dir() || std::fs::symlink_metadata(dir).is_ok_and(|m| m.file_type().is_symlink()) {
        return Ok(None);
    }
    let Ok(m) = std::fs::symlink_metadata(&rec_path) else { return Ok(None) };
    if !m.file_type().is_file() {
        return Err(("stage.ron".into(), "not a regular file".into()));
    }
    let text = verify::read_record(&rec_path, verify::MAX_RECORD_BYTES).map_err(|e| ("stage.ron".to_string(), e))?;
    let rec: StageRecord = match ron::from_str(&text) {
        Ok(r) => r,
        Err(e) => return Err(("stage.ron".into(), format!("unreadable record: {e}"))),
    };
    if rec.key != key || rec.name != name {
        return Ok(None);
    }
    for o in &rec.outputs {
        verify::check_output(dir, o).map_err(|e| (o.file.clone(), e))?;
    }
    let run = dir.parent().and_then(Path::parent).unwrap_or(Path::new("."));
    if let Ok(m) = verify::read_manifest(run) {
        if let Some(listed) = m.stages.iter().find(|r| r.name == name && r.key == key) {
            if listed.outputs != rec.outputs {
                return Err(("stage.ron".into(), "its outputs are not the ones manifest.ron lists for this key (edited?)".into()));
            }
        }
    }
    Ok(Some(rec))
}

/// Where a stage of a plan stands before a run.
#[derive(Clone, Debug, PartialEq)]
pub enum Standing {
    /// Stored in the run folder with its key and every sha256 verified.
    Stored,
    /// Stored with its key in this other run folder (`--reuse`).
    In(PathBuf),
    /// To be computed (or its inputs are, so its key is not known yet).
    ToRun,
}

/// What `run` would do with each stage of `plan` into `out` (reusing
/// `reuse`), without writing anything: the stages whose inputs are all
/// stored get their keys and are looked up; the others are to run.
pub fn standing(plan: &Plan, out: &Path, reuse: &[PathBuf]) -> Vec<(StageDef, Standing)> {
    let mut records: Vec<StageRecord> = Vec::new();
    let mut rows = Vec::new();
    for def in graph(plan) {
        let inputs: Option<Vec<InputRef>> = def
            .inputs
            .iter()
            .map(|name| records.iter().find(|r| &r.name == name).map(|r| InputRef { stage: name.clone(), digest: r.digest() }))
            .collect();
        let mut at = Standing::ToRun;
        if let Some(inputs) = inputs {
            let key = stage_key(&def, &inputs);
            let places = std::iter::once(out).chain(reuse.iter().map(PathBuf::as_path));
            for (i, run) in places.enumerate() {
                if let Ok(Some(rec)) = verify(&stage_dir(run, &def.name), &def.name, &key) {
                    records.push(rec);
                    at = if i == 0 { Standing::Stored } else { Standing::In(run.to_path_buf()) };
                    break;
                }
            }
        }
        rows.push((def, at));
    }
    rows
}

/// Runs `plan` into `out`: every stage (reused or computed, by
/// [`RunOptions::executor`]), then `results.ron`, the tables and figures,
/// `manifest.ron` and `timings.ron`.
pub fn run(plan: &Plan, out: &Path, opts: RunOptions) -> Result<RunOutcome> {
    let t_run = Instant::now();
    clean::check_out_folder(out)?;
    let _lock = match &opts.executor {
        Executor::Local { .. } => vec![lock::RunLock::acquire(out)?],
        Executor::Slurm(_) => lock::RunLock::acquire_for_jobs(out)?,
    };
    if opts.fresh {
        clean::fresh(&out.join("stages"))?;
    }
    std::fs::create_dir_all(out.join("stages")).with_context(|| format!("cannot create {}", out.display()))?;
    let plan_text = plan.canonical();
    write(&out.join("plan.ron"), plan_text.as_bytes())?;
    let defs = graph(plan);
    let n = defs.len();
    let settled = match &opts.executor {
        Executor::Local { jobs } => {
            let label = *jobs > 1;
            schedule::run_local(&defs, *jobs, |i, inputs| settle(&defs[i], (i, n), inputs, out, &opts, Compute::Here { label }))?
        }
        Executor::Slurm(s) => {
            let jobs = slurm::run(plan, &defs, out, &opts, s)?;
            // Every stage is stored now: verified here, computed nowhere. The
            // ones a job stored count as computed, for as long as the job ran.
            let mut settled = schedule::run_local(&defs, 1, |i, inputs| settle(&defs[i], (i, n), inputs, out, &opts, Compute::Never))?;
            for s in &mut settled {
                if let Some(secs) = jobs.get(&s.record.name) {
                    if let Some(e @ Event::Reused(_)) = s.events.last_mut() {
                        *e = Event::Computed(s.record.name.clone());
                    }
                    s.seconds = *secs;
                }
            }
            settled
        }
    };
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
    let mut md = String::new();
    let mut tex = String::new();
    for r in records.iter().filter(|r| r.kind == StageKind::Render) {
        let dir = stage_dir(out, &r.name);
        for o in &r.outputs {
            let bytes = std::fs::read(dir.join(&o.file)).with_context(|| format!("copying {} to {}", o.file, out.display()))?;
            write(&out.join(&o.file), &bytes)?;
            if o.file.ends_with(".md") {
                md.push_str(&std::fs::read_to_string(dir.join(&o.file))?);
                md.push('\n');
            } else if o.file.ends_with(".tex") {
                tex.push_str(&std::fs::read_to_string(dir.join(&o.file))?);
                tex.push('\n');
            }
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
pub fn read_plan(run: &Path) -> Result<Plan> {
    let path = run.join("plan.ron");
    let text = verify::read_record(&path, verify::MAX_RECORD_BYTES).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let plan: Plan = ron::from_str(&text).map_err(|e| anyhow::anyhow!("{}: not a plan of this version: {e}", path.display()))?;
    if plan.canonical() != text {
        bail!("{}: not in the canonical form a run writes (edited?)", path.display());
    }
    Ok(plan)
}

/// Computes exactly one stage, `name`, of the planned run folder `out`
/// (`repro stage`, what each cluster job runs): its plan is `plan.ron`, and
/// every stage it reads must be stored there and verify. Under the run
/// folder's rules (key, temporary folder, atomic rename, record) and locks
/// ([`lock::RunLock::for_stage`]); a stage already stored with its key is
/// only verified.
pub fn one(out: &Path, name: &str, opts: &RunOptions) -> Result<(StageRecord, Vec<Event>)> {
    let plan = read_plan(out)?;
    let defs = graph(&plan);
    let Some(at) = defs.iter().position(|d| d.name == name) else {
        let names: Vec<&str> = defs.iter().map(|d| d.name.as_str()).collect();
        bail!("{}: the plan has no stage {name}; its stages: {}", out.join("plan.ron").display(), names.join(", "));
    };
    let _locks = lock::RunLock::for_stage(out, name)?;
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
        match verify(&stage_dir(out, &def.name), &def.name, &key) {
            Ok(Some(rec)) => records.push(rec),
            Ok(None) => bail!("stage {name} reads {}, which is not stored in {} with its key: compute it first", def.name, out.display()),
            Err((file, why)) => bail!("stage {name} reads {}, whose {file} fails verification: {why}", def.name),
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
                .with_context(|| format!("stage {} needs {name}, which is not before it in the graph", def.name))?;
            Ok(InputRef { stage: name.clone(), digest: r.digest() })
        })
        .collect()
}

/// Whether [`settle`] may compute a stage that is neither stored nor in a
/// `--reuse` folder.
#[derive(Clone, Copy)]
enum Compute {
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
fn settle(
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
    let reused = match verify(&dir, &def.name, &key) {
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
        None => copy_from(&opts.reuse, &dir, &def.name, &key, &mut events)?,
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
            let rec = compute_stage(def, &key, inputs, out, opts, label).with_context(|| format!("stage {}", def.name))?;
            (opts.log)(&format!("[{i}/{n}] {} done in {:.2} s", def.name, t0.elapsed().as_secs_f64()));
            events.push(Event::Computed(def.name.clone()));
            rec
        }
        (None, None, Compute::Never) => {
            bail!("stage {}: not stored in {} with its key after its job finished", def.name, out.display())
        }
    };
    Ok(schedule::Settled { record, events, seconds: t0.elapsed().as_secs_f64() })
}

/// The first of `runs` holding a verified stage `name` with `key`, copied
/// to `dir` (through `<name>.copy`, so a killed copy never looks whole). A
/// stage there that fails verification is passed over (an [`Event::Rejected`]).
fn copy_from(runs: &[PathBuf], dir: &Path, name: &str, key: &str, events: &mut Vec<Event>) -> Result<Option<(StageRecord, PathBuf)>> {
    for r in runs {
        let src = stage_dir(r, name);
        let rec = match verify(&src, name, key) {
            Ok(Some(rec)) => rec,
            Ok(None) => continue,
            Err((file, why)) => {
                events.push(Event::Rejected { stage: name.to_string(), from: r.clone(), file, why });
                continue;
            }
        };
        // Not with_extension: stage names contain dots (eps values).
        let tmp = dir.with_file_name(format!("{name}.copy-{}", std::process::id()));
        if tmp.exists() {
            std::fs::remove_dir_all(&tmp).with_context(|| format!("cannot remove {}", tmp.display()))?;
        }
        clean::remove_stage(dir)?;
        copy_dir(&src, &tmp)?;
        std::fs::rename(&tmp, dir).with_context(|| format!("cannot move {} to {}", tmp.display(), dir.display()))?;
        return Ok(Some((rec, r.clone())));
    }
    Ok(None)
}

fn copy_dir(src: &Path, dst: &Path) -> Result<()> {
    std::fs::create_dir_all(dst).with_context(|| format!("cannot create {}", dst.display()))?;
    for e in std::fs::read_dir(src).with_context(|| format!("cannot read {}", src.display()))? {
        let e = e?;
        let to = dst.join(e.file_name());
        if e.file_type()?.is_dir() {
            copy_dir(&e.path(), &to)?;
        } else {
            std::fs::copy(e.path(), &to).with_context(|| format!("cannot copy {} to {}", e.path().display(), to.display()))?;
        }
    }
    Ok(())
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
    let pending = tmp.join("pending.key");
    // The outputs of another key, or corrupted ones; never a file of the user's.
    clean::remove_stage(&dir)?;
    // A killed training stage with the same key resumes from its checkpoints.
    let resume = adopt_leftovers(&run.join("stages"), &def.name, key, &tmp)?;
    std::fs::create_dir_all(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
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
    let mut outputs = Vec::with_capacity(files.len());
    for f in files {
        let sha256 = sha256_file(&tmp.join(&f))?;
        outputs.push(OutputFile { file: f, sha256 });
    }
    let rec = StageRecord { name: def.name.clone(), kind: def.kind, key: key.to_string(), inputs, outputs };
    let text = ron::ser::to_string_pretty(&rec, ron::ser::PrettyConfig::default().struct_names(true))?;
    write(&tmp.join("stage.ron"), text.as_bytes())?;
    let _ = std::fs::remove_file(&pending);
    std::fs::rename(&tmp, &dir).with_context(|| format!("cannot move {} to {}", tmp.display(), dir.display()))?;
    Ok(rec)
}

/// The temporary folders of stage `name` that killed runs left in `stages`
/// (`<name>.tmp-<pid>`, `<name>.copy-<pid>`, and `<name>.tmp` of older
/// versions). The caller
/// holds the run's lock, so no live process writes them. The first one whose
/// pending key is `key` becomes `tmp` (true: resume from it); the others are
/// removed when they carry this program's marks (a `pending.key` or a
/// `stage.ron`), and left alone otherwise.
fn adopt_leftovers(stages: &Path, name: &str, key: &str, tmp: &Path) -> Result<bool> {
    let mut resume = false;
    let Ok(entries) = std::fs::read_dir(stages) else { return Ok(false) };
    for e in entries.flatten() {
        let file_name = e.file_name();
        let Some(n) = file_name.to_str() else { continue };
        if !n.strip_prefix(name).is_some_and(|rest| [".tmp", ".copy-"].iter().any(|p| rest.starts_with(p)) && clean::is_temporary(rest)) {
            continue;
        }
        let old = e.path();
        if !e.file_type().is_ok_and(|t| t.is_dir()) {
            continue;
        }
        let pending = std::fs::read_to_string(old.join("pending.key")).ok();
        if !resume && pending.as_deref().map(str::trim) == Some(key) {
            if old != tmp {
                std::fs::rename(&old, tmp).with_context(|| format!("cannot move {} to {}", old.display(), tmp.display()))?;
            }
            resume = true;
        } else if pending.is_some() || old.join("stage.ron").is_file() {
            std::fs::remove_dir_all(&old).with_context(|| format!("cannot remove {}", old.display()))?;
        }
    }
    Ok(resume)
}

/// Writes `bytes` to `path` whole or not at all, creating its folder
/// ([`crate::nn::io::write_atomic`]: a full disk or a kill never leaves a
/// truncated file under the real name, and a symbolic link there is
/// replaced, not followed).
pub fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    Ok(crate::nn::io::write_atomic(path, bytes)?)
}
