//! Training the learned observation attacks whose policy acts against a
//! frozen victim: SA-RL (Zhang et al., ICLR 2021, the "optimal attack" of
//! the state-adversarial MDP that ATLA trains against) and PA-AD's director
//! (Sun et al., ICLR 2022). Read top to bottom: the config, the attacked
//! world of the frozen victim as the PPO core's hooks, the learner with its
//! checkpoints and files, and the entry point behind `repro train-sarl` and
//! `repro train-paad`. The evaluation attacks are `attack::sarl` and
//! `attack::paad`; the rollout and the update are the PPO core's.
//!
//! The adversary is a PPO agent with the victim's Gaussian head
//! ([`Agent`]). For SA-RL its ACTION is the perturbation: `a ~ N(f(s), std)`
//! over the 34 observation dimensions, applied as `s' = s + eps *
//! hardtanh(a)` (`attack::sarl::apply`, projected onto the ball), as ATLA's
//! training does. For PA-AD (`actor: Some(..)`) its action is a direction in
//! the victim's 12-dimensional action space, `d ~ N(f(s), std)`, which the
//! actor realises in the ball (`attack::paad::realise`), as PA-AD's
//! training does. The victim, its normaliser included, is frozen and is part
//! of the adversary's environment; the adversary sees what the victim sees.
//!
//! Per env step (every env reset at the start of each iteration):
//! 1. `s` = the victim-normalised observation (its statistics frozen);
//! 2. `a ~ N(f(s), std)` from the stream `action`, its log-probability and `V(s)`;
//! 3. `s'` = `s + eps * hardtanh(a)` (SA-RL) or the actor's `s'` for the
//!    direction `a` (PA-AD); the victim acts with its mean on `s'`
//!    ([`VictimAction::Mean`], default) or samples (stream `victim`);
//! 4. the env steps; the adversary's reward is `-r`, and a fall is worth
//!    `ppo.fall_reward` (+10, minus the victim's -10) to it. Time-limit ends
//!    are bootstrapped from the adversary's critic, as everywhere.
//!
//! PPO settings (our choice, where ATLA's MuJoCo settings do not carry
//! over): those of the AGMR adversary (`AdversaryTrain::ppo`: 100 envs x
//! 400 steps, 4 epochs x 4 minibatches, fixed lr 3e-4, gamma 0.998, GAE
//! lambda 1, per-network gradient clip 0.5, plain MSE value loss, no entropy
//! bonus, 3 x 64 LeakyReLU networks) with the Gaussian's initial std 1
//! (ATLA's log-std 0) and the victim's std floor 0.2, so the two learned
//! attacks get the same budget of samples and the same optimiser. PA-AD's
//! director gets the same settings.
//!
//! Seed tree of a run with master seed `s`: terrain `root(s)/terrain`, envs
//! `root(s)/env`, learner `root(s)/sarl` (PA-AD: `root(s)/paad`) with streams
//! `init` (actor, then critic), `action`, `shuffle` and `victim`.

use crate::attack::{paad, sarl::apply, AttackConfig};
use crate::env::EnvError;
use crate::env::{EnvConfig, VecEnv};
use crate::error::{ensure, ConfigError};
use crate::nn::io::{self, Named};
use crate::nn::mlp::{Act, Mlp, MlpBuilder};
use crate::rl::checkpoint::{self, ResumeError, RngState};
use crate::rl::ppo::{Agent, Hooks, IterStats, Ppo, PpoConfig};
use crate::rl::train::{on_threads, ppo_columns, ppo_diagnostics, run_loop, Column, Learner, LoopSummary, RunOpts};
use crate::rl::TrainError;
use crate::rl::{Rollout, Transition};
use crate::seed::SeedKey;
use crate::terrain::TerrainKind;
use crate::train::adversary::VictimAction;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

// ------------------------------------------------------------------ config

/// An SA-RL or PA-AD training's own settings: the spec's `sarl` or `paad`
/// section as it is (its PPO is the AGMR adversary's by default). The seed,
/// terrain, env and budget come from the spec once for all stages
/// ([`SarlConfig`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SarlTrain {
    /// PPO iterations (as the AGMR adversary's: 2000).
    pub iterations: u64,
    /// Checkpoint every this many iterations (and after the last); a killed run resumes from the newest.
    pub checkpoint_every: u64,
    /// The victim's action on the perturbed observation (default: its mean).
    pub victim_action: VictimAction,
    /// The adversary's PPO (defaults: the AGMR adversary's, see the file's head).
    pub ppo: PpoConfig,
}

impl Default for SarlTrain {
    fn default() -> Self {
        SarlTrain {
            iterations: 2000,
            checkpoint_every: 10,
            victim_action: VictimAction::Mean,
            ppo: crate::train::adversary::AdversaryTrain::default().ppo,
        }
    }
}

impl SarlTrain {
    /// The whole run's settings: these on one terrain of a spec, at the
    /// budget of `attack`; PA-AD (`paad`) with an actor of `attack.steps`
    /// and `attack.alpha_frac`.
    pub fn config(&self, seed: u64, terrain: TerrainKind, env: &EnvConfig, attack: &AttackConfig, paad: bool) -> SarlConfig {
        let actor = paad.then_some(Actor { steps: attack.steps, alpha_frac: attack.alpha_frac });
        SarlConfig { seed, terrain, env: env.clone(), eps: attack.eps, actor, train: self.clone() }
    }
}

/// Every setting of an SA-RL or PA-AD training run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SarlConfig {
    /// Master seed of the run (terrain, envs and the adversary's streams).
    pub seed: u64,
    /// Terrain the adversary is trained on.
    pub terrain: TerrainKind,
    /// Environment settings (as the victim's training).
    pub env: EnvConfig,
    /// L-inf budget in the victim's normalised units (the paper's 0.125).
    pub eps: f32,
    /// PA-AD instead of SA-RL: the adversary's action is a direction in the
    /// victim's action space, realised by this actor. None: SA-RL.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub actor: Option<Actor>,
    /// The training's own settings.
    pub train: SarlTrain,
}

/// PA-AD's actor: sign-gradient steps on `cos(mu(s') - mu(s), d) + |mu(s') - mu(s)|`
/// (`attack::paad::realise`); the attack's `steps` and `alpha_frac`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Actor {
    /// Ascent steps (10).
    pub steps: usize,
    /// The step as a fraction of eps (0.25).
    pub alpha_frac: f32,
}

impl Default for Actor {
    fn default() -> Self {
        let a = crate::attack::AttackConfig::default();
        Actor { steps: a.steps, alpha_frac: a.alpha_frac }
    }
}

impl Default for SarlConfig {
    fn default() -> Self {
        SarlConfig { seed: 0, terrain: TerrainKind::Flat, env: EnvConfig::default(), eps: 0.125, actor: None, train: SarlTrain::default() }
    }
}

impl SarlConfig {
    /// Checks the settings; errors name the field.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let f = self.field();
        ensure!(self.eps.is_finite() && self.eps > 0.0, ConfigError, "{f}.eps must be finite and > 0, got {}", self.eps);
        ensure!(self.train.checkpoint_every > 0, ConfigError, "{f}.checkpoint_every must be positive");
        ensure!(self.train.ppo.lr.is_finite() && self.train.ppo.lr > 0.0, ConfigError, "{f}.ppo.lr must be finite and > 0");
        ensure!(self.train.ppo.fall_reward.is_finite(), ConfigError, "{f}.ppo.fall_reward must be finite");
        if let Some(a) = self.actor {
            ensure!(a.steps > 0, ConfigError, "{f}.actor.steps must be positive");
            ensure!(a.alpha_frac.is_finite() && a.alpha_frac > 0.0, ConfigError, "{f}.actor.alpha_frac must be finite and > 0");
        }
        // One sentence, as every settings error: a spec error quotes it whole.
        self.train.ppo.validate().map_err(|e| ConfigError(format!("{f}.ppo: {e}")))
    }

    /// The attack trained: SA-RL, or PA-AD with an actor.
    pub fn method(&self) -> crate::attack::Method {
        if self.actor.is_some() {
            crate::attack::Method::Paad
        } else {
            crate::attack::Method::Sarl
        }
    }

    /// The settings' name in specs and errors (`sarl`, `paad`).
    fn field(&self) -> &'static str {
        self.method().name()
    }

    /// The result file of a training ([`SARL`] or [`PAAD`]).
    pub fn result_file(&self) -> &'static str {
        if self.method() == crate::attack::Method::Paad {
            PAAD
        } else {
            SARL
        }
    }

    /// The settings a resume must match: all but `iterations` and `checkpoint_every`.
    pub(crate) fn resumable(&self) -> Self {
        let train = SarlTrain { iterations: 0, checkpoint_every: 0, ..self.train.clone() };
        SarlConfig { train, ..self.clone() }
    }

    /// The vector of envs this run trains on (`threads` for stepping).
    pub(crate) fn build_env(&self, threads: usize) -> Result<VecEnv, EnvError> {
        crate::rl::vecenv::build_env(self.seed, self.terrain, &self.env, self.train.ppo.num_envs, threads)
    }
}

/// The seed-tree node of the adversary of run `seed`: `sarl` or `paad`.
pub(crate) fn adversary_key(cfg: &SarlConfig) -> SeedKey {
    SeedKey::root(cfg.seed).child(cfg.field())
}

// ------------------------------------------------------------------ the attacked world

/// The adversary's world in PPO's rollout: its sampled action becomes the
/// perturbation and the frozen victim's action on it; its reward is the
/// victim's loss. Also sums the attack's statistics.
struct Perturbed<'a> {
    victim: &'a Agent,
    cfg: &'a SarlConfig,
    victim_rng: &'a mut ChaCha8Rng,
    adv_sum: f64,
    eta_sum: f64,
    saturated: u64,
}

impl Hooks<Agent> for Perturbed<'_> {
    /// 1. The adversary sees the victim-normalised observation; the victim's statistics are frozen.
    fn update_normaliser(&self) -> bool {
        false
    }
    fn env_act_dim(&self, _: &Agent) -> usize {
        self.victim.act_dim()
    }
    /// 3. `s + eps * hardtanh(a)` or PA-AD's actor for the direction `a`, then the victim's action on it.
    fn actuate(&mut self, _raw: &[f32], s: &[f32], _mu: &[f32], a: &[f32], _rng: &mut ChaCha8Rng) -> Result<Vec<f32>, TrainError> {
        let n = s.len() / self.victim.obs_dim();
        let eps = self.cfg.eps;
        let adv = match self.cfg.actor {
            None => apply(s, a, eps),
            Some(ac) => paad::realise(self.victim, s, a, eps, ac.alpha_frac * eps, ac.steps),
        };
        let act = self.cfg.train.victim_action.act(self.victim, &adv, n, self.victim_rng);
        for (&x, &y) in adv.iter().zip(s) {
            self.eta_sum += (x - y).abs() as f64;
        }
        self.saturated += a.iter().filter(|x| x.abs() >= 1.0).count() as u64;
        Ok(act)
    }
    /// 4. `-r`; PPO adds the adversary's fall reward and the bootstrap.
    fn reward(&mut self, tr: &Transition) -> Vec<f32> {
        let r: Vec<f32> = tr.reward.iter().map(|&x| -x).collect();
        for (e, &x) in r.iter().enumerate() {
            self.adv_sum += if tr.fell[e] { x + self.cfg.train.ppo.fall_reward } else { x } as f64;
        }
        r
    }
}

// ------------------------------------------------------------------ the learner

/// What one SA-RL iteration did: the PPO statistics (the victim's reward,
/// velocity and falls among them) and the attack's.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SarlStats {
    /// The adversary's PPO statistics (the env's reward, velocity and falls are the victim's).
    pub(crate) ppo: IterStats,
    /// The adversary's mean reward per step (its fall reward included).
    pub(crate) adv_reward_per_step: f64,
    /// Mean |eta| per observation value.
    pub(crate) eta_abs: f64,
    /// Share of sampled action values at or past the squash (|a| >= 1; for
    /// PA-AD's direction, which is not squashed, a measure of its spread).
    pub(crate) saturated: f64,
}

/// The SA-RL learner: the adversary's PPO and the frozen victim.
pub(crate) struct SarlLearner {
    /// The run's settings (validated by [`SarlLearner::new`]).
    pub(crate) cfg: SarlConfig,
    /// The adversary's PPO learner: actor (perturbation or director), std, critic, with the victim's normaliser.
    pub(crate) ppo: Ppo,
    /// The frozen victim.
    pub(crate) victim: Agent,
    /// [`Agent::hash`] of the victim (checked on resume).
    pub(crate) victim_hash: String,
    victim_rng: ChaCha8Rng,
}

/// What a checkpoint carries beside the PPO learner's state, and the metadata of a result file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct SarlMeta {
    /// [`Agent::hash`] of the victim it attacks.
    pub(crate) victim_hash: String,
    /// The settings it was trained with.
    pub(crate) config: SarlConfig,
    /// The victim stream's position (checkpoints only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) victim_rng: Option<RngState>,
}

impl SarlLearner {
    /// A fresh adversary against `victim` (frozen), with the victim's normaliser.
    pub(crate) fn new(cfg: &SarlConfig, victim: Agent) -> Result<Self, TrainError> {
        cfg.validate()?;
        let key = adversary_key(cfg);
        let d = victim.obs_dim();
        let out = if cfg.actor.is_some() { victim.act_dim() } else { d };
        let mut ppo = Ppo::new(&cfg.train.ppo, d, out, &key)?;
        ppo.agent.norm = victim.norm.clone();
        Ok(SarlLearner { cfg: cfg.clone(), ppo, victim_hash: victim.hash(), victim, victim_rng: key.stream("victim") })
    }

    fn meta(&self, with_rng: bool) -> SarlMeta {
        SarlMeta {
            victim_hash: self.victim_hash.clone(),
            config: self.cfg.clone(),
            victim_rng: with_rng.then(|| RngState::of(&self.victim_rng)),
        }
    }

    /// Saves the trained adversary: `actor.*` (the perturbation or director
    /// network), `std`, `critic.*` (PyTorch `nn.Sequential` names, weights
    /// [out, in]) with a [`SarlMeta`] as RON metadata; [`load_perturbation`] reads it.
    pub(crate) fn save(&self, path: &Path) -> Result<String, TrainError> {
        let t: Vec<Named> = self.ppo.agent.params().iter().map(|p| Named::from_param(p)).collect();
        let meta =
            ron::to_string(&self.meta(false)).map_err(TrainError::serialise(format!("the {} metadata", self.cfg.method().label())))?;
        Ok(io::save(path, &t, Some(&meta))?)
    }
}

impl Learner for SarlLearner {
    type Stats = SarlStats;
    fn log_row(&self, s: &SarlStats) -> Vec<Column> {
        let mut c = ppo_columns(&s.ppo);
        // The PPO core's reward here is the victim's, which the adversary lowers.
        c[0].0 = "victim_reward_per_step";
        c.extend([
            ("adv_reward_per_step", format!("{:.6}", s.adv_reward_per_step)),
            ("eta_abs", format!("{:.6e}", s.eta_abs)),
            ("saturated", format!("{:.6}", s.saturated)),
        ]);
        c
    }
    fn diagnostics(&self, s: &SarlStats) -> Vec<(String, String)> {
        ppo_diagnostics(&s.ppo)
    }
    fn progress(&self, s: &SarlStats) -> String {
        format!("victim r/step {:.3}  vx {:.2}  falls {}  |eta| {:.3}", s.ppo.reward_per_step, s.ppo.vx, s.ppo.falls, s.eta_abs)
    }
    fn samples_per_iteration(&self) -> usize {
        self.cfg.train.ppo.num_envs * self.cfg.train.ppo.steps
    }
    fn iterate<R: Rollout>(&mut self, env: &mut R, stop_at: Option<usize>) -> Result<SarlStats, TrainError> {
        let mut hooks =
            Perturbed { victim: &self.victim, cfg: &self.cfg, victim_rng: &mut self.victim_rng, adv_sum: 0.0, eta_sum: 0.0, saturated: 0 };
        let ppo = self.ppo.iterate_with(env, &mut hooks, stop_at)?;
        let values = (self.cfg.train.ppo.num_envs * self.cfg.train.ppo.steps) as f64;
        let d = self.victim.obs_dim() as f64;
        let out = self.ppo.agent.act_dim() as f64;
        Ok(SarlStats {
            ppo,
            adv_reward_per_step: hooks.adv_sum / values,
            eta_abs: hooks.eta_sum / (values * d),
            saturated: hooks.saturated as f64 / (values * out),
        })
    }
    fn save_checkpoint(&self, path: &Path, iteration: u64, env_state: Vec<u64>) -> Result<String, TrainError> {
        let extra = ron::to_string(&self.meta(true)).map_err(TrainError::serialise(format!("the {} state", self.cfg.method().label())))?;
        checkpoint::save_with(path, &self.ppo, iteration, env_state, Some(extra))
    }
    fn load_checkpoint(&mut self, path: &Path) -> Result<(u64, Vec<u64>), TrainError> {
        let what = self.cfg.method().label();
        let (it, env, extra) = checkpoint::load_into_with(path, &mut self.ppo)?;
        let m: SarlMeta = checkpoint::read_stage_state(path, extra.as_deref(), what)?;
        ResumeError::same_settings(path, what, &m.config.resumable(), &self.cfg.resumable())?;
        ResumeError::same_input(path, "victim", &m.victim_hash, &self.victim_hash)?;
        let rng = m.victim_rng.ok_or_else(|| ResumeError::NoStream { path: path.to_path_buf(), stream: "victim", learner: what })?;
        rng.restore(&mut self.victim_rng, "victim")?;
        Ok((it, env))
    }
    fn result_file(&self) -> &'static str {
        self.cfg.result_file()
    }
    fn save_result(&self, path: &Path) -> Result<String, TrainError> {
        self.save(path)
    }
    fn hash(&self) -> String {
        self.ppo.agent.hash()
    }
}

// ------------------------------------------------------------------ files

/// The network of a trained SA-RL or PA-AD adversary (written by `repro
/// train-sarl` / `train-paad`, or one of their checkpoints) and its
/// settings: the tensors `actor.0.weight`, `actor.0.bias`, ... shaped by the
/// file's PPO config; SA-RL's maps 34 values to 34, PA-AD's to the victim's 12
/// (the width of `std`). `cfg.method()` says which it is.
pub fn load_perturbation(path: &Path) -> Result<(Mlp, SarlConfig), TrainError> {
    let l = io::load(path)?;
    let not = |why: String| io::FileError::NotOfKind { path: path.to_path_buf(), expected: "an SA-RL or PA-AD file", why };
    let text = l.meta.as_deref().ok_or_else(|| not("no metadata".into()))?;
    let cfg = match ron::from_str::<SarlMeta>(text) {
        Ok(m) => m.config,
        // A checkpoint: the learner's metadata with the adversary's state inside.
        Err(_) => {
            let c: checkpoint::Meta = ron::from_str(text).map_err(|e| not(e.to_string()))?;
            let extra = c.extra.ok_or_else(|| not("a victim checkpoint".into()))?;
            ron::from_str::<SarlMeta>(&extra).map_err(|e| not(format!("another learner's checkpoint: {e}")))?.config
        }
    };
    let width = |name: &str, axis: usize| {
        let missing = || io::FileError::Missing { path: path.to_path_buf(), name: name.to_string() };
        l.tensors.get(name).and_then(|t| t.shape.get(axis).copied()).ok_or_else(missing)
    };
    let (d, out) = (width("actor.0.weight", 1)?, width("std", 0)?);
    let mut rng = SeedKey::root(0).stream("unused");
    // Structure from the config; values from the file.
    let mut net = MlpBuilder::new("actor", d, out)
        .hidden(&cfg.train.ppo.hidden)
        .hidden_act(Act::LeakyRelu(cfg.train.ppo.leaky_slope))
        .build(&mut rng);
    let what = format!("an {} network", cfg.method().label());
    l.into_params(&mut net.params_mut()).map_err(TrainError::not_network(path, what))?;
    Ok((net, cfg))
}

// ------------------------------------------------------------------ entry points

/// Trains an SA-RL or PA-AD adversary against `victim` on `env` into `out`
/// (log.csv, ckpt/, sarl.safetensors or paad.safetensors); with `resume`,
/// continues from the newest checkpoint.
pub fn run_sarl<R: Rollout>(
    env: &mut R,
    cfg: &SarlConfig,
    victim: Agent,
    out: &Path,
    resume: bool,
    opts: &RunOpts,
) -> Result<LoopSummary<SarlStats>, TrainError> {
    let mut s = SarlLearner::new(cfg, victim)?;
    run_loop(&mut s, env, cfg.train.iterations, cfg.train.checkpoint_every, out, resume, opts)
}

/// The result file of an SA-RL training.
pub const SARL: &str = crate::attack::Network::Perturbation.file();
/// The result file of a PA-AD training.
pub const PAAD: &str = crate::attack::Network::Director.file();

/// `repro train-sarl` and `repro train-paad`: the envs of `cfg`, `threads` threads for them and
/// for the learner's matmuls; the bits do not depend on `threads`.
pub fn train_sarl(
    cfg: &SarlConfig,
    victim: Agent,
    out: &Path,
    resume: bool,
    threads: usize,
    opts: &RunOpts,
) -> Result<LoopSummary<SarlStats>, TrainError> {
    let mut env = cfg.build_env(threads)?;
    on_threads(threads, || run_sarl(&mut env, cfg, victim, out, resume, opts))
}
