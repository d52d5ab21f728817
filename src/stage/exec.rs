//! What each stage kind computes, and the run's `results.ron`.
//!
//! Seeds (the same tree as `repro train` / `repro eval`): a stage of a run
//! with master seed `s` on terrain `t` builds the terrain from
//! `root(s)/terrain`, trains the victim with `TrainConfig { seed: s, terrain: t }`,
//! runs evaluation episode `k` from `root(s)/eval/episode/<k>` (the same
//! episodes for every attack, so the rows of a table are paired), draws
//! every bootstrap interval from `root(s)/eval/bootstrap`, and gives attack
//! `a` the stream `root(s)/attack/<a>`.

use super::rollout::Rollouts;
use super::{stage_dir, Result, StageConfig, StageDef, StageError, StageRecord};
use crate::artifacts::{read_summary, Curve, EvalOutput, EvalRow, Results, StageInput, TrainingEnd, CURVE, POLICY, SUMMARY};
use crate::attack;
use crate::env::OBS_DIM;
use crate::eval::{self, Attacked, Controller, EvalError};
use crate::nn::io::FileError;
use crate::rl::ppo::Agent;
use crate::rl::TrainError;
use crate::spec::{Plan, StageKind};
use std::path::Path;

/// Where a stage runs.
pub struct Ctx<'a> {
    /// The run folder; stage `n`'s outputs are in `<run>/stages/<n>`.
    pub run: &'a Path,
    /// The spec's folder (committed victim paths are relative to it).
    pub base: &'a Path,
    /// Worker threads of the stage (results do not depend on it).
    pub threads: usize,
    /// A killed stage with the same key left checkpoints to resume from.
    pub resume: bool,
    /// Report training progress.
    pub progress: bool,
    /// Several stages run at once: training progress as lines that start with this name.
    pub label: Option<String>,
}

impl Ctx<'_> {
    /// The folder of the stored stage `name` (an input of this one).
    pub(crate) fn input(&self, name: &str) -> std::path::PathBuf {
        stage_dir(self.run, name)
    }
}

/// The trained network of the learned attack `method` from its training stage's folder.
fn load_learned(method: attack::Method, dir: &Path) -> Result<attack::Learned> {
    let network = method.descriptor().network.ok_or(StageError::NotLearned { attack: method })?;
    Ok(crate::eval::load_network(method, &dir.join(network.file()))?.0)
}

/// Computes `def` into `dir`; returns the output files (relative to `dir`).
pub fn compute(def: &StageDef, ctx: &Ctx, dir: &Path) -> Result<Vec<String>> {
    match &def.config {
        StageConfig::TrainVictim { train } => {
            crate::rl::vecenv::train(train, dir, ctx.resume, ctx.threads, &super::adversarial::opts(ctx))?;
            write_curve(dir, def.kind)?;
            Ok(vec![POLICY.into(), CURVE.into()])
        }
        StageConfig::ImportVictim { victim } => {
            super::import::victim(victim, ctx.base, dir)?;
            Ok(vec![POLICY.into()])
        }
        StageConfig::ImportAdversary { file, seed, terrain, env, attack, adversary } => {
            let victim = ctx.input(def.victim()?).join(POLICY);
            super::import::adversary(file, &adversary.config(*seed, *terrain, env, attack), &victim, ctx.base, dir)?;
            Ok(vec![super::adversarial::ADVERSARY.into()])
        }
        StageConfig::ImportDefended { file, seed, terrain, victim, attack, defense } => {
            let victim_path = ctx.input(def.victim()?).join(POLICY);
            let want = defense.config(*seed, *terrain, &victim.env, attack);
            // A control's fine-tuning has no adversary.
            let adversary = if defense.control.is_none() { Some(ctx.input(def.attacker()?)) } else { None };
            super::import::defended(file, &want, &victim_path, adversary.as_deref(), ctx.base, dir)?;
            Ok(vec![POLICY.into()])
        }
        StageConfig::TrainAdversary { seed, terrain, env, attack, adversary } => {
            let victim = ctx.input(def.victim()?).join(POLICY);
            let files = super::adversarial::train_adversary(&adversary.config(*seed, *terrain, env, attack), &victim, dir, ctx)?;
            write_curve(dir, def.kind)?;
            Ok(files.into_iter().chain([CURVE.to_string()]).collect())
        }
        StageConfig::TrainSarl { sarl: cfg } | StageConfig::TrainPaad { paad: cfg } => {
            let victim = ctx.input(def.victim()?).join(POLICY);
            let agent = Agent::load(&victim).map_err(TrainError::loading("victim", &victim))?.0;
            crate::train::sarl::train_sarl(cfg, agent, dir, ctx.resume, ctx.threads, &super::adversarial::opts(ctx))?;
            write_curve(dir, def.kind)?;
            Ok(vec![cfg.result_file().into(), CURVE.into()])
        }
        StageConfig::TrainSarsa { sarsa } => {
            let victim = ctx.input(def.victim()?).join(POLICY);
            let agent = Agent::load(&victim).map_err(TrainError::loading("victim", &victim))?.0;
            crate::train::sarsa::train_sarsa(sarsa, agent, dir, ctx.resume, ctx.threads, &super::adversarial::opts(ctx))?;
            write_curve(dir, def.kind)?;
            Ok(vec![crate::train::sarsa::SARSA.into(), CURVE.into()])
        }
        StageConfig::Defend { seed, terrain, victim, attack, defense } => {
            let victim_path = ctx.input(def.victim()?).join(POLICY);
            // A control fine-tunes without the adversary; it has no such input.
            let adversary_dir = match defense.control {
                None => Some(ctx.input(def.attacker()?)),
                Some(_) => None,
            };
            let cfg = defense.config(*seed, *terrain, &victim.env, attack);
            super::adversarial::defend(&cfg, &victim_path, adversary_dir.as_deref(), dir, ctx)?;
            write_curve(dir, def.kind)?;
            Ok(vec![POLICY.into(), CURVE.into()])
        }
        StageConfig::Evaluate {
            seed,
            terrain,
            env,
            victim,
            attack,
            config,
            episodes,
            resamples,
            record,
            rollout_episodes,
            diagnostics,
            chain,
        } => {
            let agent = Agent::load(&ctx.input(def.victim()?).join(POLICY))?.0;
            let learned = match config {
                Some(_) if attack.is_learned() => Some(load_learned(*attack, &ctx.input(def.attacker()?))?),
                _ => None,
            };
            let inner = eval::attacked(&agent, *attack, config.as_ref(), learned, *seed, *record, *diagnostics)?;
            let mut ctrl = Recording { inner, keep: *rollout_episodes, obs: vec![Vec::new(); *rollout_episodes] };
            let mut steps = Vec::new();
            let e =
                eval::Evaluation { seed: *seed, terrain: *terrain, env, episodes: *episodes, resamples: *resamples, threads: ctx.threads };
            let s = eval::run_episodes(&e, &mut ctrl, record.then_some(&mut steps))?;
            let row = EvalRow {
                terrain: *terrain,
                victim: *victim,
                attack: *attack,
                eps: config.as_ref().map(|c| c.eps),
                r: (s.reward_mean, s.reward_std),
                v: (s.velocity_mean, s.velocity_std),
                f: s.falls,
                ci: s.intervals,
                episodes: s.episodes,
                max_abs_perturbation: ctrl.inner.max_abs_perturbation,
                realised: ctrl.inner.realised(),
                chain: *chain,
            };
            let out = EvalOutput {
                row,
                per_episode: s.per_episode,
                units: config.as_ref().map(|c| c.eps_units.clone()).unwrap_or_default(),
                diagnostics: ctrl.inner.diagnostic_summary(),
            };
            super::write(&dir.join(SUMMARY), ron::ser::to_string_pretty(&out, Default::default())?.as_bytes())?;
            let ro = Rollouts { obs_dim: OBS_DIM, episodes: ctrl.obs.iter().map(|e| e.concat()).collect() };
            super::write(&dir.join("rollout.bin"), &ro.to_bytes())?;
            let mut files = vec![SUMMARY.to_string(), "rollout.bin".to_string()];
            if *record {
                eval::write_records_csv(&dir.join("records.csv"), &steps, ctrl.inner.records.as_deref().unwrap_or(&[]))?;
                files.push("records.csv".into());
            }
            Ok(files)
        }
        StageConfig::Render { kind, plan } => Ok(crate::report::render(*kind, plan, &render_inputs(ctx, &def.inputs)?, dir)?),
    }
}

/// The victim's controller, storing the raw observations of the first
/// `keep` episodes on the way.
struct Recording<'a> {
    inner: Attacked<'a>,
    keep: usize,
    obs: Vec<Vec<[f32; OBS_DIM]>>,
}

impl Controller for Recording<'_> {
    fn act(&mut self, obs: &[f32], active: &[usize]) -> Result<Vec<f32>, EvalError> {
        for (row, &k) in active.iter().enumerate() {
            if k < self.keep {
                let mut o = [0f32; OBS_DIM];
                o.copy_from_slice(&obs[row * OBS_DIM..(row + 1) * OBS_DIM]);
                self.obs[k].push(o);
            }
        }
        self.inner.act(obs, active)
    }
}

/// Writes `curve.csv` for a training stage of `kind`: `log.csv` without its
/// diagnostic columns (`rl::train::is_diagnostic`: torque RMS, the clip
/// fraction, mask probabilities and the wall-clock `samples_per_s`, always
/// last), so the stage pins the learning curve only. The AGMR adversary
/// keeps its `clip_frac`: that column has been in its row, and so in its
/// pinned curve, since its first stage keys, while the other PPO learners
/// log theirs as a diagnostic.
pub fn write_curve(dir: &Path, kind: StageKind) -> Result<()> {
    let path = dir.join("log.csv");
    let log = crate::fsio::read_own_text(&path, crate::fsio::MAX_CSV_BYTES, "training log").map_err(FileError::from)?;
    let header: Vec<&str> = log.lines().next().unwrap_or("").split(',').collect();
    if header.last() != Some(&"samples_per_s") {
        return Err(StageError::BadLog { path });
    }
    let pinned = |c: &str| kind == StageKind::TrainAdversary && c == crate::rl::train::CLIP_FRAC;
    let keep: Vec<bool> = header.iter().map(|c| pinned(c) || !crate::rl::train::is_diagnostic(c)).collect();
    let mut out = String::new();
    for line in log.lines() {
        let cells: Vec<&str> = line.split(',').zip(&keep).filter(|(_, k)| **k).map(|(c, _)| c).collect();
        out.push_str(&cells.join(","));
        out.push('\n');
    }
    Ok(super::write(&dir.join(CURVE), out.as_bytes())?)
}

/// The stages a render reads, from their stored records.
fn render_inputs(ctx: &Ctx, names: &[String]) -> Result<Vec<StageInput>> {
    names
        .iter()
        .map(|n| {
            let dir = ctx.input(n);
            let p = dir.join("stage.ron");
            let t = crate::fsio::read_own_text(&p, super::verify::MAX_RECORD_BYTES, "record").map_err(FileError::from)?;
            let r: StageRecord = ron::from_str(&t).map_err(FileError::parse(&p))?;
            Ok(StageInput { name: r.name, kind: r.kind, dir })
        })
        .collect()
}

/// The evaluation summaries of a run's records (graph order).
pub(crate) fn eval_outputs(run: &Path, records: &[StageRecord]) -> Result<Vec<EvalOutput>> {
    records.iter().filter(|r| r.kind == StageKind::Evaluate).map(|r| Ok(read_summary(&stage_dir(run, &r.name))?)).collect()
}

/// Builds `results.ron` from the stored outputs.
pub(crate) fn results(plan: &Plan, run: &Path, records: &[StageRecord]) -> Result<Results> {
    let mut training = Vec::new();
    for r in records.iter().filter(|r| r.kind.is_training()) {
        let c = Curve::read(&stage_dir(run, &r.name).join(CURVE))?;
        let last = c.rows.last().cloned().unwrap_or_default();
        let keep: Vec<(String, f64)> =
            c.columns.iter().zip(last.iter()).filter(|(n, _)| n.as_str() != "iteration").map(|(n, v)| (n.clone(), *v)).collect();
        training.push(TrainingEnd { stage: r.name.clone(), iterations: c.rows.len(), last: keep });
    }
    let evals = eval_outputs(run, records)?;
    let evaluations: Vec<EvalRow> = evals.iter().map(|e| e.row.clone()).collect();
    // Each chain's claims from its own evaluations (chain 0 first), for the
    // chains every terrain has (a claim spans the terrains), then, with
    // several chains, the claims decided from all of them together.
    let chains = plan.terrains.iter().map(|&t| plan.chains(t)).min().unwrap_or(1);
    let per_chain: Vec<Vec<_>> = (0..chains).map(|k| crate::report::of_chain(plan, evals.clone(), k)).collect();
    let mut claims = Vec::new();
    for (k, mine) in (0..).zip(&per_chain) {
        claims.extend(crate::report::claims::decide(plan, &[mine])?.into_iter().map(|c| crate::artifacts::Claim { chain: k, ..c }));
    }
    if chains > 1 {
        let all: Vec<&[_]> = per_chain.iter().map(Vec::as_slice).collect();
        claims.extend(crate::report::claims::decide(plan, &all)?.into_iter().map(|c| crate::artifacts::Claim { pooled: chains, ..c }));
    }
    Ok(Results { spec: plan.spec.clone(), element: plan.element.clone(), scale: plan.scale.clone(), training, evaluations, claims })
}
