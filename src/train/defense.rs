//! The defence (paper: "Post-Defense Robustness of AGMR"): the victim
//! fine-tuned by its own PPO while a trained, frozen AGMR adversary attacks
//! its observations — "exposing the victim agent to AGMR adversarial attacks
//! (eps = 0.125) and training it for 2x10^2 steps at a learning rate of
//! 3x10^-4, while keeping all other hyperparameters constant".
//!
//! Reading and choices:
//! - "2x10^2 steps" = 200 PPO iterations (the same reading as the
//!   adversary's "2x10^3 steps"); "learning rate 3e-4" = the INITIAL lr of
//!   the victim's unchanged adaptive-KL schedule ("all other hyperparameters
//!   constant"); every other PPO setting (envs, steps, epochs, clip, gamma,
//!   lambda, std floor, ...) is the victim's own, read from its file, unless
//!   [`DefenseTrain::num_envs`] / [`DefenseTrain::steps`] override them;
//! - the fine-tuning starts from the victim's weights, action std and
//!   normaliser, with a fresh Adam (a policy file has no optimiser state);
//! - at every rollout step the victim-normalised observation `s` is replaced
//!   by `s + eta`, `eta` from the AGMR attack with the adversary's mask
//!   network against the CURRENT victim policy (white-box, as at evaluation),
//!   mask sampled (AttackConfig `agmr.sample`, default) from the stream
//!   `root(seed)/defense/attack`, draws in the order of
//!   `attack::agmr::Agmr::perturb`; the perturbed observation is what the
//!   actor and the critic see and what PPO stores and trains on (the attack
//!   acts on the observation, as if the sensors lied); the critic's bootstrap
//!   at time-limit ends and at the rollout's end uses clean observations;
//! - the normaliser keeps updating during the fine-tuning, on the CLEAN raw
//!   observations (raisim updates it during training; the attack sits after
//!   normalisation, so the statistics keep describing the true states);
//!   [`DefenseTrain::update_normaliser`] = false freezes it.
//!
//! The controls ([`DefenseTrain::control`]) are the same fine-tuning with
//! the adversary replaced: by nothing (the victim trained on for as long,
//! clean) or by uniform noise of the attack's eps on every dimension (the
//! Random attack's draws, in its order). They tell what the defence owes to
//! AGMR from what any further training, or any noise, would give.
//!
//! Seed tree of a run with master seed `s`: terrain `root(s)/terrain`, envs
//! `root(s)/env`, learner `root(s)/defense` (streams `action`, `shuffle`;
//! `init` is drawn and then replaced by the victim) and `attack`.

#![allow(clippy::needless_range_loop)] // index loops show the fixed order

use crate::attack::agmr::{self, AgmrPolicy};
use crate::attack::{AttackConfig, Reference};
use crate::env::EnvError;
use crate::env::{EnvConfig, VecEnv};
use crate::error::{ensure, ConfigError};
use crate::rl::checkpoint::{self, ResumeError, RngState};
use crate::rl::ppo::{Agent, Hooks, IterStats, Ppo, PpoConfig};
use crate::rl::train::{on_threads, ppo_columns, ppo_diagnostics, run_loop, Column, Learner, LoopSummary, RunOpts};
use crate::rl::Rollout;
use crate::rl::TrainError;
use crate::seed::SeedKey;
use crate::terrain::TerrainKind;
use crate::train::adversary::load_agmr_policy_config;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The defence's own settings: the spec's `defense` section as it is
/// (paper: 200 iterations at lr 3e-4, everything else as the victim's
/// training). The seed, terrain, env and attack come from the spec once for
/// all stages ([`DefenseConfig`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DefenseTrain {
    /// PPO fine-tuning iterations (paper: "2x10^2 steps", read as 200 iterations).
    pub iterations: u64,
    /// Checkpoint every this many iterations (and after the last); a killed run resumes from the newest.
    pub checkpoint_every: u64,
    /// Initial lr of the victim's adaptive schedule (paper: 3e-4).
    pub lr: f64,
    /// Parallel envs; None: the victim's own (100).
    pub num_envs: Option<usize>,
    /// Steps per env per iteration; None: the victim's own (400).
    pub steps: Option<usize>,
    /// Keep updating the victim's observation normaliser on clean
    /// observations during fine-tuning (raisim's training does).
    pub update_normaliser: bool,
    /// A control instead of the defence: the same fine-tuning without the
    /// AGMR adversary (None: the defence). Not written for the defence, so
    /// its keys stay.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub control: Option<Control>,
}

/// What a control's record holds where a defence's holds its adversary's hash.
pub(crate) fn no_adversary(control: Control) -> String {
    format!("none ({} control)", control.name())
}

/// What a control fine-tuning perturbs the victim's observations with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Control {
    /// Nothing: plain PPO fine-tuning.
    Clean,
    /// Uniform noise in the eps ball, as the Random attack draws it.
    Random,
}

impl Control {
    /// `clean` or `random`, as in stage names.
    pub fn name(self) -> &'static str {
        match self {
            Control::Clean => "clean",
            Control::Random => "random",
        }
    }
}

impl Default for DefenseTrain {
    fn default() -> Self {
        DefenseTrain {
            iterations: 200,
            checkpoint_every: 10,
            lr: 3e-4,
            num_envs: None,
            steps: None,
            update_normaliser: true,
            control: None,
        }
    }
}

impl DefenseTrain {
    /// The whole run's settings: these on one terrain of a spec.
    pub fn config(&self, seed: u64, terrain: TerrainKind, env: &EnvConfig, attack: &AttackConfig) -> DefenseConfig {
        DefenseConfig { seed, terrain, env: env.clone(), attack: attack.clone(), train: self.clone() }
    }

    /// The PPO settings of the fine-tuning: the victim's, with this lr and
    /// the optional env/step overrides.
    pub(crate) fn ppo_config(&self, victim: &PpoConfig) -> PpoConfig {
        PpoConfig {
            lr: self.lr,
            num_envs: self.num_envs.unwrap_or(victim.num_envs),
            steps: self.steps.unwrap_or(victim.steps),
            ..victim.clone()
        }
    }
}

/// Every setting of a defence run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DefenseConfig {
    /// Master seed of the run (terrain, envs, PPO and attack streams).
    pub seed: u64,
    /// Terrain the victim is fine-tuned on.
    pub terrain: TerrainKind,
    /// Environment settings (as the victim's training).
    pub env: EnvConfig,
    /// The AGMR attack (paper: eps 0.125; the mask network comes from the adversary file).
    #[serde(with = "crate::attack::wire")]
    pub attack: AttackConfig,
    /// The fine-tuning's own settings.
    pub train: DefenseTrain,
}

impl Default for DefenseConfig {
    fn default() -> Self {
        DefenseConfig {
            seed: 0,
            terrain: TerrainKind::Flat,
            env: EnvConfig::default(),
            attack: AttackConfig::default(),
            train: DefenseTrain::default(),
        }
    }
}

impl DefenseConfig {
    /// The settings a resume must match: all but `iterations` and `checkpoint_every`.
    pub(crate) fn resumable(&self) -> Self {
        let train = DefenseTrain { iterations: 0, checkpoint_every: 0, ..self.train.clone() };
        DefenseConfig { train, ..self.clone() }
    }

    /// The vector of `num_envs` envs this run trains on.
    pub fn build_env(&self, num_envs: usize, threads: usize) -> Result<VecEnv, EnvError> {
        crate::rl::vecenv::build_env(self.seed, self.terrain, &self.env, num_envs, threads)
    }
}

/// The AGMR attack on the learner's normalised observations, with the
/// perturbation statistics of the current iteration.
pub struct AgmrHook {
    /// The adversary's trained mask network, frozen.
    pub(crate) policy: AgmrPolicy,
    /// The attack's settings (budget eps, AGMR options), from a validated config.
    pub(crate) attack: agmr::Params,
    /// The attack's stream (`root(seed)/defense/attack`): mask draws and Eq. 6's noise.
    pub(crate) rng: ChaCha8Rng,
    /// Whether the victim's normaliser keeps updating on the clean observations.
    pub(crate) update_normaliser: bool,
    rows: u64,
    beta_sum: f64,
    mask_sum: f64,
    eta_sum: f64,
}

impl AgmrHook {
    /// The attack of mask network `policy` with settings `attack` on stream `rng`;
    /// fails if `attack` is out of range or sets `reference` other than `Mean`.
    pub fn new(policy: AgmrPolicy, attack: AttackConfig, rng: ChaCha8Rng, update_normaliser: bool) -> Result<Self, TrainError> {
        attack.validate()?;
        ensure!(
            attack.eps_units.is_normalised(),
            ConfigError,
            "defense.attack.eps_units must be Normalised: the defence perturbs the victim's normalised observations"
        );
        ensure!(
            attack.reference == Reference::Mean || attack.agmr.sample_action,
            ConfigError,
            "defense.attack.reference: the defence's reference action is set by agmr.sample_action (reference must stay Mean)"
        );
        let attack = agmr::Params::of(&attack);
        Ok(AgmrHook { policy, attack, rng, update_normaliser, rows: 0, beta_sum: 0.0, mask_sum: 0.0, eta_sum: 0.0 })
    }

    /// Mean beta, mask fraction and |eta| since the last call, and a reset.
    pub(crate) fn take_stats(&mut self) -> (f64, f64, f64) {
        let d = self.policy.obs_dim() as f64;
        let r = self.rows.max(1) as f64;
        let s = (self.beta_sum / r, self.mask_sum / (r * d), self.eta_sum / (r * d));
        self.rows = 0;
        self.beta_sum = 0.0;
        self.mask_sum = 0.0;
        self.eta_sum = 0.0;
        s
    }
}

impl Hooks<Agent> for AgmrHook {
    fn observe(&mut self, learner: &Agent, obs: Vec<f32>) -> Result<Vec<f32>, TrainError> {
        let (d, policy) = (self.policy.obs_dim(), &learner.policy);
        ensure!(
            d == policy.mean.input_dim(),
            TrainError::Mismatch,
            "the adversary's mask network has width {d}, the victim observes {}",
            policy.mean.input_dim()
        );
        let st = agmr::step(policy, &self.policy.probs(&obs), &obs, &self.attack, &mut self.rng);
        self.rows += st.beta.len() as u64;
        self.beta_sum += st.beta.iter().map(|&b| b as f64).sum::<f64>();
        for i in 0..obs.len() {
            self.mask_sum += st.mask[i] as f64;
            self.eta_sum += (st.obs[i] - obs[i]).abs() as f64;
        }
        Ok(st.obs)
    }
    fn update_normaliser(&self) -> bool {
        self.update_normaliser
    }
}

/// A control's perturbation of the learner's normalised observations.
pub(crate) struct ControlHook {
    control: Control,
    eps: f32,
    /// The noise stream (`root(seed)/defense/attack`, as the defence's attack).
    rng: ChaCha8Rng,
    update_normaliser: bool,
    rows: u64,
    moved_sum: f64,
    eta_sum: f64,
}

impl Hooks<Agent> for ControlHook {
    fn observe(&mut self, learner: &Agent, obs: Vec<f32>) -> Result<Vec<f32>, TrainError> {
        let out: Vec<f32> = match self.control {
            Control::Clean => obs.clone(),
            Control::Random => {
                obs.iter().map(|&s| crate::attack::project(s, s + crate::attack::uniform_sym(&mut self.rng, self.eps), self.eps)).collect()
            }
        };
        for (&a, &b) in out.iter().zip(&obs) {
            self.eta_sum += f64::from((a - b).abs());
            self.moved_sum += f64::from(u8::from(a != b));
        }
        // Counted per row, as AGMR's statistics are.
        self.rows += (obs.len() / learner.obs_dim().max(1)) as u64;
        Ok(out)
    }
    fn update_normaliser(&self) -> bool {
        self.update_normaliser
    }
}

/// What perturbs the learner's observations: the defence's AGMR or a control's.
pub(crate) enum Hook {
    /// The defence.
    Agmr(AgmrHook),
    /// A control.
    Control(ControlHook),
}

impl Hook {
    /// The attack or noise stream (checkpointed with the learner).
    fn rng(&self) -> &ChaCha8Rng {
        match self {
            Hook::Agmr(h) => &h.rng,
            Hook::Control(h) => &h.rng,
        }
    }

    fn rng_mut(&mut self) -> &mut ChaCha8Rng {
        match self {
            Hook::Agmr(h) => &mut h.rng,
            Hook::Control(h) => &mut h.rng,
        }
    }

    /// Mean beta, share of dimensions perturbed and mean |eta| per dimension
    /// since the last call, and a reset (beta is 0 for a control).
    fn take_stats(&mut self, obs_dim: usize) -> (f64, f64, f64) {
        match self {
            Hook::Agmr(h) => h.take_stats(),
            Hook::Control(h) => {
                let cells = (h.rows.max(1) as f64) * obs_dim as f64;
                let s = (0.0, h.moved_sum / cells, h.eta_sum / cells);
                (h.rows, h.moved_sum, h.eta_sum) = (0, 0.0, 0.0);
                s
            }
        }
    }
}

impl Hooks<Agent> for Hook {
    fn observe(&mut self, learner: &Agent, obs: Vec<f32>) -> Result<Vec<f32>, TrainError> {
        match self {
            Hook::Agmr(h) => h.observe(learner, obs),
            Hook::Control(h) => h.observe(learner, obs),
        }
    }
    fn update_normaliser(&self) -> bool {
        match self {
            Hook::Agmr(h) => h.update_normaliser,
            Hook::Control(h) => h.update_normaliser,
        }
    }
}

/// What one defence iteration did: the PPO statistics and the attack's.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DefenseStats {
    /// The victim's PPO statistics of the iteration.
    pub(crate) ppo: IterStats,
    /// Mean beta of the attack.
    pub(crate) beta: f64,
    /// Mean fraction of dimensions masked.
    pub(crate) mask_frac: f64,
    /// Mean |eta| per dimension.
    pub(crate) eta_abs: f64,
}

/// The stage state a defence checkpoint carries beside the PPO learner's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct DefenseExtra {
    /// Position of the attack stream.
    pub(crate) attack_rng: RngState,
    /// The settings the run was started with (resume refuses others, but for `iterations` and `checkpoint_every`).
    pub(crate) config: DefenseConfig,
    /// [`Agent::hash`] of the victim the run started from.
    pub(crate) victim_hash: String,
    /// Hash of the adversary's mask network.
    pub(crate) adversary_hash: String,
}

/// The defence learner: the victim's PPO plus the frozen attack.
pub(crate) struct Defense {
    /// The defence's settings.
    pub(crate) cfg: DefenseConfig,
    /// The victim's PPO learner, started from the victim's weights with a fresh Adam.
    pub(crate) ppo: Ppo,
    /// The frozen AGMR attack on the learner's observations (or a control's perturbation).
    pub(crate) hook: Hook,
    /// [`Agent::hash`] of the victim the run started from (checked on resume).
    pub(crate) victim_hash: String,
    /// [`policy_hash`] of the adversary's mask network (checked on resume).
    pub(crate) adversary_hash: String,
}

/// Hash of a mask network's layers.
pub(crate) fn policy_hash(p: &AgmrPolicy) -> String {
    let mut h = crate::hash::Hasher::new();
    for l in &p.layers {
        h.u64(l.in_dim as u64).u64(l.out_dim as u64).f32s(&l.w).f32s(&l.b);
    }
    h.f32(p.slope);
    h.finish()
}

/// A defence's checkpoint read from its bytes (`path` names it in errors):
/// the iterations it completed, the run's state (settings, victim,
/// adversary), and the fine-tuned agent with its PPO settings.
pub(crate) fn read_checkpoint(path: &Path, bytes: &[u8]) -> Result<(u64, DefenseExtra, Agent, PpoConfig), TrainError> {
    let l = crate::nn::io::from_bytes(path, bytes)?;
    let meta: checkpoint::Meta = checkpoint::read_meta(path, l.meta.as_deref(), "defence")?;
    let extra: DefenseExtra = checkpoint::read_stage_state(path, meta.extra.as_deref(), "the defence")?;
    let (agent, ppo) = checkpoint::agent_of(path, &l)?;
    Ok((meta.iteration, extra, agent, ppo))
}

impl Defense {
    /// Starts from `victim` (trained with `victim_cfg`) and the adversary's
    /// mask network (None for a control, which has none).
    pub(crate) fn new(
        cfg: &DefenseConfig,
        victim: Agent,
        victim_cfg: &PpoConfig,
        adversary: Option<AgmrPolicy>,
    ) -> Result<Self, TrainError> {
        let pcfg = cfg.train.ppo_config(victim_cfg);
        let key = SeedKey::root(cfg.seed).child("defense");
        let mut ppo = Ppo::new(&pcfg, victim.obs_dim(), victim.act_dim(), &key)?;
        let fresh: Vec<(String, Vec<usize>)> = ppo.agent.params().iter().map(|p| (p.name.clone(), p.shape.clone())).collect();
        let given: Vec<(String, Vec<usize>)> = victim.params().iter().map(|p| (p.name.clone(), p.shape.clone())).collect();
        ensure!(fresh == given, TrainError::Mismatch, "the victim's networks do not match its own PPO config");
        let victim_hash = victim.hash();
        ppo.agent = victim;
        let (rng, update_normaliser) = (key.stream("attack"), cfg.train.update_normaliser);
        let (hook, adversary_hash) = match (cfg.train.control, adversary) {
            (None, Some(a)) => {
                let hash = policy_hash(&a);
                (Hook::Agmr(AgmrHook::new(a, cfg.attack.clone(), rng, update_normaliser)?), hash)
            }
            (Some(control), None) => {
                cfg.attack.validate()?;
                let h = ControlHook { control, eps: cfg.attack.eps, rng, update_normaliser, rows: 0, moved_sum: 0.0, eta_sum: 0.0 };
                (Hook::Control(h), no_adversary(control))
            }
            (None, None) => return Err(ConfigError("the defence needs the AGMR adversary's mask network".into()).into()),
            (Some(c), Some(_)) => return Err(ConfigError(format!("the {} control takes no adversary", c.name())).into()),
        };
        Ok(Defense { cfg: cfg.clone(), ppo, hook, victim_hash, adversary_hash })
    }

    fn extra(&self) -> DefenseExtra {
        DefenseExtra {
            attack_rng: RngState::of(self.hook.rng()),
            config: self.cfg.clone(),
            victim_hash: self.victim_hash.clone(),
            adversary_hash: self.adversary_hash.clone(),
        }
    }
}

impl Learner for Defense {
    type Stats = DefenseStats;
    fn log_row(&self, s: &DefenseStats) -> Vec<Column> {
        let mut c = ppo_columns(&s.ppo);
        c.extend([
            ("beta", format!("{:.6}", s.beta)),
            ("mask_frac", format!("{:.6}", s.mask_frac)),
            ("eta_abs", format!("{:.6e}", s.eta_abs)),
        ]);
        c
    }
    fn diagnostics(&self, s: &DefenseStats) -> Vec<(String, String)> {
        ppo_diagnostics(&s.ppo)
    }
    fn progress(&self, s: &DefenseStats) -> String {
        self.ppo.progress(&s.ppo)
    }
    fn samples_per_iteration(&self) -> usize {
        self.ppo.cfg.num_envs * self.ppo.cfg.steps
    }
    fn iterate<R: Rollout>(&mut self, env: &mut R, stop_at: Option<usize>) -> Result<DefenseStats, TrainError> {
        let d = self.ppo.agent.obs_dim();
        self.hook.take_stats(d);
        let ppo = self.ppo.iterate_with(env, &mut self.hook, stop_at)?;
        let (beta, mask_frac, eta_abs) = self.hook.take_stats(d);
        Ok(DefenseStats { ppo, beta, mask_frac, eta_abs })
    }
    fn save_checkpoint(&self, path: &Path, iteration: u64, env_state: Vec<u64>) -> Result<String, TrainError> {
        let extra = ron::to_string(&self.extra()).map_err(TrainError::serialise("the defence state"))?;
        checkpoint::save_with(path, &self.ppo, iteration, env_state, Some(extra))
    }
    fn load_checkpoint(&mut self, path: &Path) -> Result<(u64, Vec<u64>), TrainError> {
        let (it, env, extra) = checkpoint::load_into_with(path, &mut self.ppo)?;
        let e: DefenseExtra = checkpoint::read_stage_state(path, extra.as_deref(), "the defence")?;
        ResumeError::same_settings(path, "defence", &e.config.resumable(), &self.cfg.resumable())?;
        ResumeError::same_input(path, "victim", &e.victim_hash, &self.victim_hash)?;
        ResumeError::same_input(path, "adversary", &e.adversary_hash, &self.adversary_hash)?;
        e.attack_rng.restore(self.hook.rng_mut(), "attack")?;
        Ok((it, env))
    }
    fn result_file(&self) -> &'static str {
        "policy.safetensors"
    }
    fn save_result(&self, path: &Path) -> Result<String, TrainError> {
        self.ppo.agent.save(path, &self.ppo.cfg)
    }
    fn hash(&self) -> String {
        self.ppo.agent.hash()
    }
}

/// Fine-tunes `victim` under attack on `env` into `out` (log.csv, ckpt/,
/// policy.safetensors, loadable by [`Agent::load`]); `victim` is the agent
/// and its PPO settings, as [`Agent::load`] gives them.
pub fn run_defense<R: Rollout>(
    env: &mut R,
    cfg: &DefenseConfig,
    victim: (Agent, PpoConfig),
    adversary: Option<AgmrPolicy>,
    out: &Path,
    resume: bool,
    opts: &RunOpts,
) -> Result<LoopSummary<DefenseStats>, TrainError> {
    let mut d = Defense::new(cfg, victim.0, &victim.1, adversary)?;
    run_loop(&mut d, env, cfg.train.iterations, cfg.train.checkpoint_every, out, resume, opts)
}

/// `repro defend`: loads the victim (a policy file of `repro train`) and the
/// adversary (a file of `repro train-adversary`; None for a control), builds
/// the envs, and runs with `threads` threads; the bits do not depend on `threads`.
pub fn defend(
    cfg: &DefenseConfig,
    victim: &Path,
    adversary: Option<&Path>,
    out: &Path,
    resume: bool,
    threads: usize,
    opts: &RunOpts,
) -> Result<LoopSummary<DefenseStats>, TrainError> {
    let victim = Agent::load(victim).map_err(TrainError::loading("victim", victim))?;
    let policy = adversary.map(load_mask).transpose()?;
    let pcfg = cfg.train.ppo_config(&victim.1);
    let mut env = cfg.build_env(pcfg.num_envs, threads)?;
    on_threads(threads, || run_defense(&mut env, cfg, victim, policy, out, resume, opts))
}

/// The mask network of the adversary file `path`, refused unless it was
/// trained in normalised units: the defence perturbs the victim's
/// normalised observations, and a mask trained against raw-unit budgets
/// would be applied to another ball than its own.
fn load_mask(path: &Path) -> Result<AgmrPolicy, TrainError> {
    let (policy, trained) = load_agmr_policy_config(path).map_err(TrainError::loading("adversary", path))?;
    if let Some(u) = trained.map(|c| c.attack.eps_units).filter(|u| !u.is_normalised()) {
        let why = format!("{}: the adversary was trained with eps in {u:?} units; the defence attacks in normalised units", path.display());
        return Err(TrainError::Mismatch(why));
    }
    Ok(policy)
}
