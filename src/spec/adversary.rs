//! The adversary, SA-RL and defence parts of a spec. They hold every field
//! of `adversary::AdversaryConfig`, `sarl::SarlConfig` and
//! `defense::DefenseConfig` except the seed, the terrain, the env settings
//! and the attack (SA-RL: its budget), which the spec gives once for all
//! stages (the spec's `seed`, each terrain, `victim.env` and `attack`). The
//! conversions list every field, so a new field of those configs is a
//! compile error here until the spec carries it.

use super::{Plan, Scale, Spec};
use crate::adversary::{AdversaryConfig, VictimAction};
use crate::attack::AttackConfig;
use crate::defense::DefenseConfig;
use crate::env::EnvConfig;
use crate::rl::ppo::PpoConfig;
use crate::ronfile::{DataError, Parsed};
use crate::sarl::{Actor, SarlConfig};
use crate::sarsa::SarsaTrain;
use crate::terrain::TerrainKind;
use serde::{Deserialize, Serialize};

/// AGMR adversary training (paper: 2e3 iterations, 3 x 64 mask and value
/// networks, lr 3e-4, GAE lambda 1). Fields as `AdversaryConfig`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdversarySpec {
    /// PPO iterations (paper: "2x10^3 steps", read as 2000 iterations).
    pub iterations: u64,
    /// Checkpoint period (iterations); a killed run resumes from the newest.
    pub(crate) checkpoint_every: u64,
    /// Parallel environments (as the victim's training: 100).
    pub(crate) num_envs: usize,
    /// Steps per env per iteration (as the victim's training: 400, one episode).
    pub(crate) steps: usize,
    /// Passes over the rollout per iteration.
    pub(crate) epochs: usize,
    /// Minibatches per pass (remainder dropped).
    pub(crate) minibatches: usize,
    /// Clip range of the PPO ratio of mask log-probabilities.
    pub(crate) clip: f32,
    /// Discount factor (the victim's: 0.998).
    pub(crate) gamma: f32,
    /// GAE lambda (paper: 1).
    pub(crate) lambda: f32,
    /// Adam learning rate, fixed (paper: 3e-4).
    pub(crate) lr: f64,
    /// Gradient-norm clip, per network.
    pub(crate) max_grad_norm: f32,
    /// Hidden widths of the mask and of the value network (paper: 3 x 64).
    pub(crate) hidden: Vec<usize>,
    /// Negative slope of the hidden LeakyReLUs.
    pub(crate) leaky_slope: f32,
    /// Orthogonal gain of the mask head (0.01: initial p(s) near 0.5).
    pub(crate) mask_out_gain: f64,
    /// Orthogonal gain of the value head.
    pub(crate) value_out_gain: f64,
    /// The victim's learner reward on a fall (-10); the adversary gets minus it.
    pub(crate) fall_reward: f32,
    /// The victim's action on the perturbed observation (its mean, or a sample).
    pub(crate) victim_action: VictimAction,
}

impl AdversarySpec {
    /// The trainer's config for one terrain.
    pub fn config(&self, seed: u64, terrain: TerrainKind, env: &EnvConfig, attack: &AttackConfig) -> AdversaryConfig {
        AdversaryConfig {
            seed,
            terrain,
            env: env.clone(),
            iterations: self.iterations,
            checkpoint_every: self.checkpoint_every,
            num_envs: self.num_envs,
            steps: self.steps,
            epochs: self.epochs,
            minibatches: self.minibatches,
            clip: self.clip,
            gamma: self.gamma,
            lambda: self.lambda,
            lr: self.lr,
            max_grad_norm: self.max_grad_norm,
            hidden: self.hidden.clone(),
            leaky_slope: self.leaky_slope,
            mask_out_gain: self.mask_out_gain,
            value_out_gain: self.value_out_gain,
            fall_reward: self.fall_reward,
            victim_action: self.victim_action,
            attack: attack.clone(),
        }
    }
}

/// SA-RL adversary or PA-AD director training (beyond the paper; its PPO is
/// the AGMR adversary's by default, `sarl::SarlConfig`). Fields as `SarlConfig`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SarlSpec {
    /// PPO iterations (as the AGMR adversary's: 2000).
    pub(crate) iterations: u64,
    /// Checkpoint period (iterations); a killed run resumes from the newest.
    pub(crate) checkpoint_every: u64,
    /// The victim's action on the perturbed observation (its mean, or a sample).
    pub(crate) victim_action: VictimAction,
    /// The adversary's PPO settings.
    pub(crate) ppo: PpoConfig,
}

impl SarlSpec {
    /// The trainer's config for one terrain, at the budget of `attack`; PA-AD
    /// (`paad`) with an actor of `attack.steps` and `attack.alpha_frac`.
    pub fn config(&self, seed: u64, terrain: TerrainKind, env: &EnvConfig, attack: &AttackConfig, paad: bool) -> SarlConfig {
        SarlConfig {
            seed,
            terrain,
            env: env.clone(),
            iterations: self.iterations,
            checkpoint_every: self.checkpoint_every,
            eps: attack.eps,
            victim_action: self.victim_action,
            ppo: self.ppo.clone(),
            actor: paad.then_some(Actor { steps: attack.steps, alpha_frac: attack.alpha_frac }),
        }
    }
}

/// The defence (paper: 200 iterations at lr 3e-4, everything else as the
/// victim's training). Fields as `DefenseConfig`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DefenseSpec {
    /// PPO fine-tuning iterations (paper: "2x10^2 steps", read as 200 iterations).
    pub iterations: u64,
    /// Checkpoint period (iterations); a killed run resumes from the newest.
    pub(crate) checkpoint_every: u64,
    /// Initial lr of the victim's adaptive schedule.
    pub(crate) lr: f64,
    /// Parallel envs; None: the victim's.
    pub(crate) num_envs: Option<usize>,
    /// Steps per env per iteration; None: the victim's.
    pub(crate) steps: Option<usize>,
    /// Keep updating the victim's observation normaliser on clean
    /// observations during fine-tuning.
    pub(crate) update_normaliser: bool,
}

impl DefenseSpec {
    /// The defence's config for one terrain.
    pub fn config(&self, seed: u64, terrain: TerrainKind, env: &EnvConfig, attack: &AttackConfig) -> DefenseConfig {
        DefenseConfig {
            seed,
            terrain,
            env: env.clone(),
            iterations: self.iterations,
            checkpoint_every: self.checkpoint_every,
            lr: self.lr,
            num_envs: self.num_envs,
            steps: self.steps,
            update_normaliser: self.update_normaliser,
            attack: attack.clone(),
        }
    }
}

pub(super) fn validate(s: &Spec, p: &Parsed<Spec>) -> Result<(), DataError> {
    let t = s.terrains.first().copied().unwrap_or(TerrainKind::Flat);
    if let Err(e) = s.adversary.config(s.seed, t, &s.victim.env, &s.attack).validate() {
        return Err(p.error_at(&["adversary"], e.to_string()));
    }
    if s.adversary.iterations == 0 {
        return Err(p.error_at(&["adversary", "iterations"], "adversary.iterations must be positive"));
    }
    if s.defense.iterations == 0 || s.defense.checkpoint_every == 0 {
        return Err(p.error_at(&["defense", "iterations"], "defense.iterations and checkpoint_every must be positive"));
    }
    if !(s.defense.lr.is_finite() && s.defense.lr > 0.0) {
        return Err(p.error_at(&["defense", "lr"], "defense.lr must be finite and > 0"));
    }
    for (f, spec, stage) in [("sarl", &s.sarl, super::StageKind::TrainSarl), ("paad", &s.paad, super::StageKind::TrainPaad)] {
        match spec {
            Some(x) => {
                if let Err(e) = x.config(s.seed, t, &s.victim.env, &s.attack, f == "paad").validate() {
                    return Err(p.error_at(&[f], e.to_string()));
                }
                if x.iterations == 0 {
                    return Err(p.error_at(&[f, "iterations"], format!("{f}.iterations must be positive")));
                }
            }
            None if s.stages.contains(&stage) => {
                return Err(p.error_at(&["stages"], format!("{stage:?} needs the spec's {f} settings")));
            }
            None => {}
        }
    }
    match &s.sarsa {
        Some(x) => {
            if let Err(e) = x.validate() {
                return Err(p.error_at(&["sarsa"], e.to_string()));
            }
        }
        None if s.stages.contains(&super::StageKind::TrainSarsa) => {
            return Err(p.error_at(&["stages"], "TrainSarsa needs the spec's sarsa settings"));
        }
        None => {}
    }
    Ok(())
}

pub(super) fn validate_plan(plan: &Plan) -> Result<(), crate::error::ConfigError> {
    let t = plan.terrains.first().copied().unwrap_or(TerrainKind::Flat);
    plan.adversary.config(plan.seed, t, &plan.victim.env, &plan.attack).validate()?;
    if let Some(s) = &plan.sarl {
        s.config(plan.seed, t, &plan.victim.env, &plan.attack, false).validate()?;
    }
    if let Some(s) = &plan.paad {
        s.config(plan.seed, t, &plan.victim.env, &plan.attack, true).validate()?;
    }
    if let Some(s) = &plan.sarsa {
        s.validate()?;
    }
    let d = plan.defense.config(plan.seed, t, &plan.victim.env, &plan.attack);
    d.ppo_config(&plan.victim.ppo).validate()
}

/// The scale's overrides of an SA-RL or PA-AD training: its iterations
/// (`iterations`, the scale's field for it), checkpoint period and rollout
/// sizes, as for the other training stages.
pub(super) fn apply_sarl_scale(sarl: &mut SarlSpec, iterations: Option<u64>, sc: &Scale) {
    if let Some(n) = iterations {
        sarl.iterations = n;
    }
    if let Some(n) = sc.checkpoint_every {
        sarl.checkpoint_every = n;
    }
    super::apply_ppo(&mut sarl.ppo, sc);
}

/// The scale's overrides of robust Sarsa's Q training: iterations,
/// checkpoint period and rollout sizes, as for the other training stages.
pub(super) fn apply_sarsa_scale(t: &mut SarsaTrain, sc: &Scale) {
    if let Some(n) = sc.sarsa_iterations {
        t.iterations = n;
    }
    if let Some(n) = sc.checkpoint_every {
        t.checkpoint_every = n;
    }
    super::apply_rollout(sc, &mut t.num_envs, &mut t.steps, &mut t.minibatches);
}

pub(super) fn apply_scale(adv: &mut AdversarySpec, def: &mut DefenseSpec, sc: &Scale) {
    if let Some(n) = sc.adversary_iterations {
        adv.iterations = n;
    }
    if let Some(n) = sc.defense_iterations {
        def.iterations = n;
    }
    if let Some(n) = sc.checkpoint_every {
        adv.checkpoint_every = n;
        def.checkpoint_every = n;
    }
    if let Some(n) = sc.num_envs {
        adv.num_envs = n;
        def.num_envs = Some(n);
    }
    if let Some(n) = sc.steps {
        adv.steps = n;
        def.steps = Some(n);
    }
    if let Some(n) = sc.minibatches {
        adv.minibatches = n;
    }
}
