//! PPO, read top to bottom: the config, the victim's agent (actor, critic,
//! observation normaliser), collecting one rollout, and the update. It
//! follows raisimGymTorch's algo/ppo (the paper's victim was trained with
//! it); the points where raisim's code is specific are marked "raisim:".
//!
//! It is the one PPO of the crate: every learner (the victim, the AGMR
//! adversary of `adversary`, the defence) is a [`Head`] run by [`Ppo`], and
//! says what differs in its rollout through [`Hooks`].
//!
//! Per iteration: every env is reset (raisim's runner does `env.reset()` at
//! each update), `steps` steps are collected, GAE, then `epochs` passes over
//! `minibatches` shuffled minibatches with one Adam step each. The std floor
//! is applied after the update, as raisim's runner does ([`Head::after_update`]).

use super::gae::{gae, normalise_advantages};
use super::head::Head;
use super::normaliser::Normaliser;
use super::Rollout;
use super::TrainError;
use super::Transition;
use crate::error::{ensure, ConfigError};
use crate::nn::adam::{clip_grad_norm, Adam};
use crate::nn::io::FileError;
use crate::nn::mlp::{Act, GaussianPolicy, Mlp, MlpBuilder, Param};
use crate::nn::{dev, io, ops, Mat, Vec1};
use crate::seed::SeedKey;
use dfdx::prelude::*;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Every PPO setting; defaults are raisimGymTorch's ANYmal example with the
/// paper's gamma (docs/choices.md, "The victim: networks and PPO").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Number of parallel environments.
    pub num_envs: usize,
    /// Steps per env per iteration (the rollout length).
    pub steps: usize,
    /// Passes over the rollout per iteration.
    pub epochs: usize,
    /// Minibatches per pass (the rollout is split evenly, remainder dropped).
    pub minibatches: usize,
    /// Clip range of the probability ratio and of the value change.
    pub clip: f32,
    /// Discount factor (paper: 0.998; raisim's example runner: 0.996).
    pub gamma: f32,
    /// GAE lambda.
    pub lambda: f32,
    /// Initial Adam learning rate.
    pub lr: f64,
    /// Target KL of the adaptive learning-rate schedule; `None`: fixed lr.
    pub target_kl: Option<f32>,
    /// Factor by which the adaptive schedule changes the lr.
    pub lr_factor: f64,
    /// Lower bound of the adaptive lr.
    pub lr_min: f64,
    /// Upper bound of the adaptive lr.
    pub lr_max: f64,
    /// Weight of the value loss.
    pub value_coef: f32,
    /// Weight of the entropy bonus.
    pub entropy_coef: f32,
    /// Gradient-norm clip: of all parameters together (raisim), or see below.
    pub max_grad_norm: f32,
    /// Clip the actor's and the critic's gradients each on its own (AGMR's
    /// Algorithm 1 updates the mask and the value network separately);
    /// written only when set, so the victims' files keep their bytes.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub clip_grad_per_network: bool,
    /// Clip the value loss as raisim does (`max` of clipped and unclipped).
    pub clip_value_loss: bool,
    /// Reward added on the step of a fall (the env's terminal reward).
    pub fall_reward: f32,
    /// Initial action std.
    pub init_std: f32,
    /// Floor of the action std, applied after each update.
    pub min_std: f32,
    /// Hidden widths of the actor and of the critic.
    pub hidden: Vec<usize>,
    /// Negative slope of the LeakyReLU activations.
    pub leaky_slope: f32,
    /// Clamp of normalised observations (`None`: no clamp).
    pub obs_clip: Option<f32>,
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            num_envs: 100,
            steps: 400,
            epochs: 4,
            minibatches: 4,
            clip: 0.2,
            gamma: 0.998,
            lambda: 0.95,
            lr: 5e-4,
            target_kl: Some(0.01),
            lr_factor: 1.2,
            lr_min: 1e-5,
            lr_max: 1e-2,
            value_coef: 0.5,
            entropy_coef: 0.0,
            max_grad_norm: 0.5,
            clip_grad_per_network: false,
            clip_value_loss: true,
            fall_reward: -10.0,
            init_std: 1.0,
            min_std: 0.2,
            hidden: vec![128, 128],
            leaky_slope: 0.01,
            obs_clip: Some(10.0),
        }
    }
}

impl PpoConfig {
    /// Checks the settings; errors say which field is wrong.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        let positive = self.num_envs > 0 && self.steps > 0 && self.epochs > 0 && self.minibatches > 0;
        ensure!(positive, ConfigError, "ppo: num_envs, steps, epochs and minibatches must be positive");
        ensure!(
            self.num_envs * self.steps >= self.minibatches,
            ConfigError,
            "ppo: fewer samples ({}) than minibatches ({})",
            self.num_envs * self.steps,
            self.minibatches
        );
        ensure!(self.min_std > 0.0 && self.init_std >= self.min_std, ConfigError, "ppo: need 0 < min_std <= init_std");
        let lr = self.lr_min > 0.0 && self.lr_min <= self.lr && self.lr <= self.lr_max;
        ensure!(lr, ConfigError, "ppo: need 0 < lr_min <= lr <= lr_max");
        Ok(())
    }
}

// ------------------------------------------------------------------ agent

/// The learner's networks and its observation statistics.
#[derive(Clone, Debug)]
pub struct Agent {
    /// The actor: mean network `actor.*` and the `std` parameter.
    pub policy: GaussianPolicy,
    /// The critic `critic.*`, one output.
    pub(crate) critic: Mlp,
    /// Observation normaliser (both networks see normalised observations).
    pub norm: Normaliser,
}

impl Agent {
    /// Fresh networks drawn from `rng` (actor first, then critic).
    pub fn new(cfg: &PpoConfig, obs_dim: usize, act_dim: usize, rng: &mut ChaCha8Rng) -> Self {
        let act = Act::LeakyRelu(cfg.leaky_slope);
        let mean = MlpBuilder::new("actor", obs_dim, act_dim).hidden(&cfg.hidden).hidden_act(act).build(rng);
        let critic = MlpBuilder::new("critic", obs_dim, 1).hidden(&cfg.hidden).hidden_act(act).build(rng);
        Agent { policy: GaussianPolicy::new(mean, cfg.init_std), critic, norm: Normaliser::new(obs_dim, cfg.obs_clip) }
    }
    /// Observation width the networks take.
    pub(crate) fn obs_dim(&self) -> usize {
        self.norm.dim()
    }
    /// Action width the actor gives.
    pub(crate) fn act_dim(&self) -> usize {
        self.policy.act_dim()
    }
    /// All trained parameters: actor, std, critic (the optimiser's order).
    pub(crate) fn params(&self) -> Vec<&Param> {
        let mut p = self.policy.params();
        p.extend(self.critic.params());
        p
    }
    /// [`Agent::params`], mutable, in the same order.
    pub(crate) fn params_mut(&mut self) -> Vec<&mut Param> {
        let mut p = self.policy.params_mut();
        p.extend(self.critic.params_mut());
        p
    }
    /// The deterministic action (the Gaussian mean) for raw observations;
    /// the statistics are not updated (evaluation).
    pub fn act(&self, raw_obs: &[f32]) -> Vec<f32> {
        let n = raw_obs.len() / self.obs_dim();
        self.policy.mean.infer(&self.norm.normalise(raw_obs), n)
    }
    /// Hash of every parameter and the normaliser (the result of a run).
    pub fn hash(&self) -> String {
        let mut h = crate::hash::Hasher::new();
        for p in self.params() {
            h.bytes(p.name.as_bytes());
            h.f32s(&p.values());
        }
        for &x in self.norm.mean.iter().chain(&self.norm.var).chain([&self.norm.count]) {
            h.u64(x.to_bits());
        }
        h.finish()
    }
    /// Saves the networks for PyTorch and for [`Agent::load`]: `actor.*`,
    /// `std`, `critic.*`, `obs_mean`, `obs_var` (f32) and `obs_count` (f64,
    /// `[1]`), with the [`PpoConfig`] as RON metadata. Returns the sha256.
    pub fn save(&self, path: &Path, cfg: &PpoConfig) -> Result<String, TrainError> {
        let mut t: Vec<io::Named> = self.params().iter().map(|p| io::Named::from_param(p)).collect();
        let d = self.obs_dim();
        t.push(io::Named::f32("obs_mean", vec![d], self.norm.mean.iter().map(|&x| x as f32).collect()));
        t.push(io::Named::f32("obs_var", vec![d], self.norm.var.iter().map(|&x| x as f32).collect()));
        t.push(io::Named::f64("obs_mean_f64", vec![d], self.norm.mean.clone()));
        t.push(io::Named::f64("obs_var_f64", vec![d], self.norm.var.clone()));
        t.push(io::Named::f64("obs_count", vec![1], vec![self.norm.count]));
        let meta = ron::to_string(cfg).map_err(TrainError::serialise("the PPO config"))?;
        Ok(io::save(path, &t, Some(&meta))?)
    }
    /// Loads what [`Agent::save`] wrote (sha256, names and shapes checked).
    pub fn load(path: &Path) -> Result<(Agent, PpoConfig), TrainError> {
        let l = io::load(path)?;
        let what = "PPO config in the metadata";
        let meta = l.meta.as_deref().ok_or_else(|| TrainError::NoMetadata { path: path.to_path_buf(), what })?;
        let cfg: PpoConfig = ron::from_str(meta).map_err(TrainError::bad_metadata(path, what))?;
        let width = |name: &str| {
            let missing = || FileError::Missing { path: path.to_path_buf(), name: name.to_string() };
            l.tensors.get(name).map(|t| t.shape[0]).ok_or_else(missing)
        };
        let (obs_dim, act_dim) = (width("obs_mean_f64")?, width("std")?);
        // Structure from the config; values from the file.
        let mut rng = SeedKey::root(0).stream("unused");
        let mut a = Agent::new(&cfg, obs_dim, act_dim, &mut rng);
        l.into_params(&mut a.params_mut())?;
        a.norm.mean = l.f64("obs_mean_f64", &[obs_dim])?.to_vec();
        a.norm.var = l.f64("obs_var_f64", &[obs_dim])?.to_vec();
        a.norm.count = l.f64("obs_count", &[1])?[0];
        Ok((a, cfg))
    }
}

// ------------------------------------------------------------------ rollout

/// One iteration's samples, time-major (index t * num_envs + env).
#[derive(Clone, Debug, Default)]
pub struct Buffer {
    /// What the learner saw: normalised observations (after any [`Hooks::observe`]).
    pub obs: Vec<f32>,
    /// The learner's sampled actions (the victim's actions, the adversary's masks).
    pub actions: Vec<f32>,
    /// The actor's outputs (the Gaussian's means, the mask's logits).
    pub(crate) out: Vec<f32>,
    /// [`Head::frozen`] at collection (the Gaussian's std, the same for every sample).
    pub(crate) frozen: Vec<f32>,
    /// Log-probability of each sampled action under the policy at collection.
    pub log_prob: Vec<f32>,
    /// Critic value of each observation at collection.
    pub(crate) values: Vec<f32>,
    /// Learner reward: [`Hooks::reward`] + fall reward + gamma V(terminal) on a time-limit end.
    pub(crate) rewards: Vec<f32>,
    /// Whether the env's episode ended at that step (a fall or the time limit).
    pub(crate) dones: Vec<bool>,
    /// Critic values of the observations after the last step, one per env (GAE's bootstrap).
    pub(crate) last_values: Vec<f32>,
}

/// What one rollout saw of the env.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RolloutStats {
    /// Mean env reward per step (before [`Hooks::reward`], fall reward and bootstrap).
    pub(crate) reward_per_step: f64,
    /// Mean forward velocity per step.
    pub(crate) vx: f64,
    /// Episodes ended by a fall.
    pub(crate) falls: u64,
    /// Mean length of the episodes that ended (NaN if none).
    pub(crate) episode_len: f64,
    /// RMS joint torque (N m) over the steps and joints (0 for an env that reports no step details).
    pub(crate) torque_rms: f64,
}

/// What one update did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct UpdateStats {
    /// Mean over minibatches of the KL estimate.
    pub(crate) kl: f64,
    /// Learning rate after the update.
    pub(crate) lr: f64,
    /// Mean value loss over minibatches.
    pub(crate) value_loss: f64,
    /// Mean surrogate loss over minibatches.
    pub(crate) surrogate_loss: f64,
    /// Fraction of minibatch samples whose ratio was clipped.
    pub(crate) clip_frac: f64,
}

/// What one victim PPO iteration did, for the log.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct IterStats {
    /// Mean env reward per step (without fall reward and bootstrap).
    pub(crate) reward_per_step: f64,
    /// Mean forward velocity per step.
    pub(crate) vx: f64,
    /// Episodes ended by a fall.
    pub(crate) falls: u64,
    /// Mean length of the episodes that ended this iteration (NaN if none).
    pub(crate) episode_len: f64,
    /// Mean over minibatches of the KL estimate.
    pub(crate) kl: f64,
    /// Learning rate after the update.
    pub(crate) lr: f64,
    /// Mean action std after the update (and floor).
    pub(crate) std: f64,
    /// Mean value loss over minibatches.
    pub(crate) value_loss: f64,
    /// Mean surrogate loss over minibatches.
    pub(crate) surrogate_loss: f64,
    /// Fraction of minibatch samples whose ratio was clipped.
    #[serde(default)]
    pub(crate) clip_frac: f64,
    /// RMS joint torque (N m) over the rollout's steps and joints (0 for an
    /// env that reports no step details).
    pub(crate) torque_rms: f64,
}

impl IterStats {
    fn of(r: RolloutStats, u: UpdateStats, std: f64) -> Self {
        IterStats {
            reward_per_step: r.reward_per_step,
            vx: r.vx,
            falls: r.falls,
            episode_len: r.episode_len,
            kl: u.kl,
            lr: u.lr,
            std,
            value_loss: u.value_loss,
            surrogate_loss: u.surrogate_loss,
            clip_frac: u.clip_frac,
            torque_rms: r.torque_rms,
        }
    }
}

/// What a learner changes in PPO's rollout, each method doing nothing by
/// default: the defence attacks what the learner sees ([`Hooks::observe`]);
/// the AGMR adversary turns its mask into the victim's action
/// ([`Hooks::actuate`]) and is rewarded with the victim's loss
/// ([`Hooks::reward`]).
pub trait Hooks<A: Head> {
    /// Whether the normaliser keeps updating its statistics (on the clean raw
    /// observations) during this rollout; raisim's training does.
    fn update_normaliser(&self) -> bool {
        true
    }
    /// Replaces the normalised observations `obs` (n * obs_dim, one row per
    /// env) before the actor and the critic see them and they are stored.
    fn observe(&mut self, _agent: &A, obs: Vec<f32>) -> Result<Vec<f32>, TrainError> {
        Ok(obs)
    }
    /// The env's action width (the learner's own by default).
    fn env_act_dim(&self, agent: &A) -> usize {
        agent.act_dim()
    }
    /// The env's actions for the learner's sampled `action` on `obs` (actor
    /// outputs `out`; `raw`, the env's observations `obs` was normalised
    /// from); `rng` is the learner's action stream, right after the draws of
    /// the action.
    fn actuate(&mut self, _raw: &[f32], _obs: &[f32], _out: &[f32], action: &[f32], _rng: &mut ChaCha8Rng) -> Result<Vec<f32>, TrainError> {
        Ok(action.to_vec())
    }
    /// The learner's reward for a step (before its fall reward and bootstrap).
    fn reward(&mut self, step: &Transition) -> Vec<f32> {
        step.reward.clone()
    }
}

/// The rollout as PPO does it, unchanged.
pub struct Plain;
impl<A: Head> Hooks<A> for Plain {}

/// The PPO learner: the networks behind a [`Head`], the optimiser, the
/// adaptive lr and the random streams. `Ppo` alone is the victim's.
pub struct Ppo<A: Head = Agent> {
    /// The PPO settings, validated.
    pub(crate) cfg: PpoConfig,
    /// The networks being trained.
    pub agent: A,
    /// The optimiser and its moments, over [`Head::params`] in order.
    pub(crate) adam: Adam,
    /// Current learning rate of the adaptive schedule.
    pub(crate) lr: f64,
    /// Action draws ([`Head::sample`], then [`Hooks::actuate`]'s).
    pub(crate) act_rng: ChaCha8Rng,
    /// Minibatch shuffling.
    pub(crate) shuffle_rng: ChaCha8Rng,
}

impl Ppo {
    /// A fresh victim learner; streams `init`, `action`, `shuffle` of `key`.
    pub fn new(cfg: &PpoConfig, obs_dim: usize, act_dim: usize, key: &SeedKey) -> Result<Self, TrainError> {
        cfg.validate()?;
        let agent = Agent::new(cfg, obs_dim, act_dim, &mut key.stream("init"));
        Ppo::with(cfg, agent, key.stream("action"), key.stream("shuffle"))
    }

    /// One PPO iteration whose rollout goes through `hooks`: collect, then update.
    pub fn iterate_with<R: Rollout>(
        &mut self,
        env: &mut R,
        hooks: &mut dyn Hooks<Agent>,
        stop_at: Option<usize>,
    ) -> Result<IterStats, TrainError> {
        let (b, r) = self.rollout(env, hooks, stop_at)?;
        let u = self.learn(&b)?;
        Ok(IterStats::of(r, u, self.mean_std()))
    }

    /// The mean action std.
    fn mean_std(&self) -> f64 {
        let s = self.agent.policy.std.values();
        s.iter().map(|&x| x as f64).sum::<f64>() / s.len() as f64
    }
}

impl<A: Head> Ppo<A> {
    /// A learner around `agent` (its parameters as they are), with fresh Adam moments.
    pub(crate) fn with(cfg: &PpoConfig, agent: A, act_rng: ChaCha8Rng, shuffle_rng: ChaCha8Rng) -> Result<Self, TrainError> {
        cfg.validate()?;
        let sizes: Vec<usize> = agent.params().iter().map(|p| p.len()).collect();
        Ok(Ppo { cfg: cfg.clone(), adam: Adam::new(&sizes, cfg.lr), lr: cfg.lr, agent, act_rng, shuffle_rng })
    }

    /// Collects one rollout from `env`, which is reset first, through
    /// `hooks`. `stop_at` (tests only) fails after that many steps, as a
    /// kill would.
    pub fn rollout<R: Rollout>(
        &mut self,
        env: &mut R,
        hooks: &mut dyn Hooks<A>,
        stop_at: Option<usize>,
    ) -> Result<(Buffer, RolloutStats), TrainError> {
        let (n, od, ad) = (self.cfg.num_envs, self.agent.obs_dim(), hooks.env_act_dim(&self.agent));
        let got = (env.num_envs(), env.obs_dim(), env.act_dim());
        if got != (n, od, ad) {
            return Err(TrainError::EnvShape { got, want: (n, od, ad), expects: "PPO expects" });
        }
        let mut b = Buffer { frozen: self.agent.frozen(), ..Buffer::default() };
        let mut stats = RolloutStats::default();
        let mut raw = env.reset_all()?;
        let mut ep_len = vec![0u64; n];
        let (mut ended, mut ended_len) = (0u64, 0u64);
        let (mut rsum, mut vxsum, mut torque) = (0.0f64, 0.0f64, super::TorqueRms::default());
        for t in 0..self.cfg.steps {
            if stop_at == Some(t) {
                return Err(TrainError::Stopped { step: t });
            }
            // raisim: observe(update_statistics=True) before every action.
            let update = hooks.update_normaliser();
            let obs = self.agent.norm_mut().observe(&raw, update);
            let obs = hooks.observe(&self.agent, obs).map_err(|e| TrainError::Observing { step: t, source: Box::new(e) })?;
            if obs.len() != n * od {
                return Err(TrainError::Observed { got: obs.len(), want: n * od });
            }
            let out = self.agent.outputs(&obs, n);
            let (act, lp) = self.agent.sample(&out, n, &mut self.act_rng);
            let values = self.agent.critic().infer(&obs, n);
            let env_act = hooks.actuate(&raw, &obs, &out, &act, &mut self.act_rng)?;
            let s = env.step(&env_act)?;
            let mut r = hooks.reward(&s);
            // Time-limit ends are bootstrapped from the critic at the terminal observation.
            let trunc: Vec<usize> = (0..n).filter(|&e| s.done[e] && !s.fell[e]).collect();
            if !trunc.is_empty() {
                let mut tob = Vec::with_capacity(trunc.len() * od);
                for &e in &trunc {
                    tob.extend_from_slice(&s.terminal_obs[e * od..(e + 1) * od]);
                }
                let v = self.agent.critic().infer(&self.agent.norm().normalise(&tob), trunc.len());
                for (i, &e) in trunc.iter().enumerate() {
                    r[e] = r[e] + self.cfg.gamma * v[i];
                }
            }
            torque.add(&s);
            for e in 0..n {
                rsum += s.reward[e] as f64;
                vxsum += s.vx[e] as f64;
                ep_len[e] += 1;
                if s.fell[e] {
                    r[e] = r[e] + self.cfg.fall_reward;
                    stats.falls += 1;
                }
                if s.done[e] {
                    ended += 1;
                    ended_len += ep_len[e];
                    ep_len[e] = 0;
                }
            }
            b.obs.extend_from_slice(&obs);
            b.actions.extend_from_slice(&act);
            b.out.extend_from_slice(&out);
            b.log_prob.extend_from_slice(&lp);
            b.values.extend_from_slice(&values);
            b.rewards.extend_from_slice(&r);
            b.dones.extend_from_slice(&s.done);
            raw = s.obs;
        }
        // The bootstrap of unfinished episodes (statistics are not updated on it).
        b.last_values = self.agent.critic().infer(&self.agent.norm().normalise(&raw), n);
        let steps = (n * self.cfg.steps) as f64;
        stats.reward_per_step = rsum / steps;
        stats.vx = vxsum / steps;
        stats.torque_rms = torque.rms();
        stats.episode_len = if ended > 0 { ended_len as f64 / ended as f64 } else { f64::NAN };
        Ok((b, stats))
    }

    /// GAE, then `epochs` x `minibatches` Adam steps, then [`Head::after_update`].
    pub fn learn(&mut self, b: &Buffer) -> Result<UpdateStats, TrainError> {
        let cfg = self.cfg.clone();
        let (od, ad) = (self.agent.obs_dim(), self.agent.act_dim());
        let (mut adv, ret) = gae(&b.rewards, &b.values, &b.dones, &b.last_values, cfg.num_envs, cfg.gamma, cfg.lambda);
        normalise_advantages(&mut adv);
        let batch = b.rewards.len();
        let mb = batch / cfg.minibatches;
        let (mut kl_sum, mut vl_sum, mut sl_sum, mut clipped, mut count) = (0.0f64, 0.0f64, 0.0f64, 0usize, 0usize);
        let mut idx: Vec<usize> = (0..batch).collect();
        for _epoch in 0..cfg.epochs {
            // raisim: SubsetRandomSampler (a fresh permutation per epoch), drop_last.
            idx.sort_unstable();
            idx.shuffle(&mut self.shuffle_rng);
            for m in 0..cfg.minibatches {
                let ids = &idx[m * mb..(m + 1) * mb];
                let gather = |src: &[f32], w: usize| -> Vec<f32> {
                    let mut v = Vec::with_capacity(ids.len() * w);
                    for &i in ids {
                        v.extend_from_slice(&src[i * w..(i + 1) * w]);
                    }
                    v
                };
                let obs_t: Mat = dev().tensor_from_vec(gather(&b.obs, od), (mb, od));
                let old_out = gather(&b.out, ad);
                let old_lp: Vec1 = dev().tensor_from_vec(gather(&b.log_prob, 1), (mb,));
                let old_v: Vec1 = dev().tensor_from_vec(gather(&b.values, 1), (mb,));
                let neg_adv: Vec1 = dev().tensor_from_vec(gather(&adv, 1).iter().map(|a| -a).collect(), (mb,));
                let ret_t: Vec1 = dev().tensor_from_vec(gather(&ret, 1), (mb,));

                let (out_now, lp) = self.agent.log_prob_t(&obs_t, &gather(&b.actions, ad));
                let v = self.agent.critic().forward(obs_t.leaky_trace(), false).reshape_like(&(mb,));

                // raisim: the KL estimate of this minibatch adapts the lr before the step.
                let kl = self.agent.kl(&b.frozen, &old_out, &out_now);
                if let Some(target) = cfg.target_kl {
                    if kl > (target * 2.0) as f64 {
                        self.lr = (self.lr / cfg.lr_factor).max(cfg.lr_min);
                    } else if kl < (target / 2.0) as f64 && kl > 0.0 {
                        self.lr = (self.lr * cfg.lr_factor).min(cfg.lr_max);
                    }
                }

                // Clipped surrogate: mean(max(-A r, -A clamp(r, 1-c, 1+c))).
                let ratio = ops::exp(lp - old_lp);
                clipped += ops::data(&ratio).iter().filter(|&&r| (r - 1.0).abs() > cfg.clip).count();
                let ratio_c = ratio.with_empty_tape().clamp(1.0 - cfg.clip, 1.0 + cfg.clip);
                let surr = ratio * neg_adv.clone();
                let surr_c = ratio_c * neg_adv;
                let surrogate = surr.maximum(surr_c).mean::<(), _>();

                // Value loss, clipped as raisim: mean(max((v-R)^2, (v_clipped-R)^2)).
                let value_loss = if cfg.clip_value_loss {
                    let v_c = (v.with_empty_tape() - old_v.clone()).clamp(-cfg.clip, cfg.clip) + old_v;
                    let l1 = (v - ret_t.clone()).square();
                    let l2 = (v_c - ret_t).square();
                    l1.maximum(l2).mean::<(), _>()
                } else {
                    (v - ret_t).square().mean::<(), _>()
                };
                let (sl, vl) = (surrogate.as_vec()[0], value_loss.as_vec()[0]);
                let mut loss = surrogate + value_loss * cfg.value_coef;
                if cfg.entropy_coef != 0.0 {
                    let ent = self.agent.entropy_t().ok_or(TrainError::NoEntropy)?;
                    loss = loss - ent * cfg.entropy_coef;
                }
                let mut g = loss.backward();
                let mut grads: Vec<Vec<f32>> = self.agent.params().iter().map(|p| ops::grad_of(&mut g, &p.t)).collect();
                if cfg.clip_grad_per_network {
                    let (actor, critic) = grads.split_at_mut(self.agent.actor_params());
                    clip_grad_norm(actor, cfg.max_grad_norm);
                    clip_grad_norm(critic, cfg.max_grad_norm);
                } else {
                    clip_grad_norm(&mut grads, cfg.max_grad_norm);
                }
                self.adam.lr = self.lr;
                self.adam.step(&mut self.agent.params_mut(), &grads);

                kl_sum += kl;
                vl_sum += vl as f64;
                sl_sum += sl as f64;
                count += 1;
            }
        }
        self.agent.after_update(&cfg);
        Ok(UpdateStats {
            kl: kl_sum / count as f64,
            lr: self.lr,
            value_loss: vl_sum / count as f64,
            surrogate_loss: sl_sum / count as f64,
            clip_frac: clipped as f64 / (count * mb) as f64,
        })
    }
}
