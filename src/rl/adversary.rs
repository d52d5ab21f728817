//! Training the AGMR adversary (paper: Methodology, Eqs. 6-10 and
//! Algorithm 1; Evaluation, "Training"), read top to bottom like CleanRL:
//! the config, the networks, one attacked rollout against the frozen victim,
//! the update, then checkpoints, export and the entry point behind
//! `repro train-adversary`.
//!
//! The adversary is a PPO agent whose ACTION is the binary mask
//! `M ~ Bernoulli(sigmoid(f(s)))` over the 34 observation dimensions; given
//! `M` and the noise draw, the perturbation `eta` is the deterministic
//! function `attack::agmr::agmr_perturb` (Eqs. 6-10). The victim, its
//! normaliser included, is frozen and is part of the adversary's environment.
//!
//! Per env step (every env reset at the start of each iteration, as the
//! victim's training does):
//! 1. `s` = the victim-normalised observation (its statistics frozen);
//! 2. logits `z = f(s)`, `M ~ Bernoulli(sigmoid(z))`, `log P(M | s)` by
//!    `attack::agmr::bernoulli_log_prob` (softplus via libm), the value `V(s)`;
//! 3. `s + eta` by the AGMR attack with the reference action `a` = the
//!    victim's clean mean `mu(s)` (AttackConfig `agmr_sample_action` = false,
//!    the default) — draws in exactly the order of `attack::agmr::Agmr::perturb`
//!    from the stream `attack` (mask uniforms, then s' noise, then action noise);
//! 4. the victim acts with its deterministic mean on `s + eta`
//!    ([`VictimAction::Mean`], as the deployed victim and our evaluation do;
//!    the paper writes `a ~ mu(.|s + eta)`, which [`VictimAction::Sample`] gives,
//!    drawing from the stream `victim`);
//! 5. the env steps; the adversary's reward is `-(r + fall_reward on a fall)`:
//!    the paper's `R_adv = -R_vic` with the victim's learner reward, whose
//!    -10 fall penalty makes a fall worth +10 to the adversary (a fall also
//!    ends the episode, which alone would cut the adversary's positive
//!    returns short). Time-limit ends are bootstrapped from the adversary's
//!    critic at the terminal state, as the victim's PPO does.
//!
//! Update (one PPO iteration): GAE with lambda = 1 (paper), advantages
//! normalised per batch, `epochs` x `minibatches` shuffled minibatches. The
//! paper's "minimise J(nu) = mean advantage" is realised as PPO's clipped
//! surrogate on the mask log-probability (clip 0.2, our choice: the plain
//! mean advantage has no gradient without a likelihood ratio); the value
//! loss is the plain MSE of Algorithm 1 (no value clipping). The two
//! networks are disjoint, each gradient is clipped to norm `max_grad_norm`
//! on its own (Algorithm 1 updates V and M separately), and one Adam step at
//! the fixed lr 3e-4 (paper; no adaptive schedule) updates both (Adam is
//! element-wise, so this equals two optimisers).
//!
//! Seed tree of a run with master seed `s`: terrain `root(s)/terrain`, envs
//! `root(s)/env`, learner `root(s)/adversary` with streams `init` (mask then
//! value network), `attack`, `victim`, `shuffle`.

#![allow(clippy::needless_range_loop)] // index loops show the fixed order

use super::checkpoint::RngState;
use super::gae::{gae, normalise_advantages};
use super::ppo::Agent;
use super::train::{run_loop, Learner, LoopSummary, RunOpts};
use super::Rollout;
use crate::attack::agmr::{self, agmr_perturb, bernoulli_log_prob, mode_mask, sample_mask, AgmrPolicy, MaskLayer};
use crate::attack::{normals, AttackConfig, Victim};
use crate::env::{EnvBuilder, EnvConfig, VecEnv, VecEnvBuilder};
use crate::nn::adam::{clip_grad_norm, Adam};
use crate::nn::io::{self, Named};
use crate::nn::mlp::{Act, Mlp, MlpBuilder, Param};
use crate::nn::{dev, ops, Dev, Mat, Vec1};
use crate::seed::SeedKey;
use crate::terrain::TerrainKind;
use anyhow::{bail, ensure, Context, Result};
use dfdx::prelude::*;
use rand::seq::SliceRandom;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use std::path::Path;

// ------------------------------------------------------------------ config

/// How the victim picks its action on the perturbed observation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum VictimAction {
    /// The Gaussian mean mu(s + eta) (default: the deployed victim).
    Mean,
    /// A sample mu(s + eta) + std * N(0, I) (the paper's literal a ~ mu).
    Sample,
}

/// Every setting of an adversary training run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdversaryConfig {
    /// Master seed of the run (terrain, envs and the adversary's streams).
    pub seed: u64,
    /// Terrain the adversary is trained on.
    pub terrain: TerrainKind,
    /// Environment settings (as the victim's training).
    pub env: EnvConfig,
    /// PPO iterations; the paper's "2x10^3 steps" read as 2000 iterations of num_envs x steps.
    pub iterations: u64,
    /// Checkpoint every this many iterations (and after the last).
    pub checkpoint_every: u64,
    /// Parallel environments (as the victim's training: 100).
    pub num_envs: usize,
    /// Steps per env per iteration (as the victim's training: 400, one episode).
    pub steps: usize,
    /// Passes over the rollout per iteration (as the victim's PPO: 4).
    pub epochs: usize,
    /// Minibatches per pass (as the victim's PPO: 4; remainder dropped).
    pub minibatches: usize,
    /// Clip range of the PPO ratio of mask log-probabilities (our choice, PPO's 0.2).
    pub clip: f32,
    /// Discount factor (the victim's, paper: 0.998).
    pub gamma: f32,
    /// GAE lambda (paper: 1).
    pub lambda: f32,
    /// Adam learning rate, fixed (paper: 3e-4).
    pub lr: f64,
    /// Gradient-norm clip, per network (as the victim's PPO: 0.5).
    pub max_grad_norm: f32,
    /// Hidden widths of the mask and of the value network (paper: 3 x 64).
    pub hidden: Vec<usize>,
    /// Negative slope of the hidden LeakyReLUs (as the victim: 0.01).
    pub leaky_slope: f32,
    /// Orthogonal gain of the mask head (CleanRL's 0.01: initial p(s) ~ 0.5, maximal entropy).
    pub mask_out_gain: f64,
    /// Orthogonal gain of the value head (CleanRL's 1.0).
    pub value_out_gain: f64,
    /// The victim's learner reward on a fall (-10); the adversary gets minus it.
    pub fall_reward: f32,
    /// The victim's action on the perturbed observation (default: its mean).
    pub victim_action: VictimAction,
    /// The AGMR attack's settings (eps 0.125, agmr_scale, agmr_p, ...); agmr_sample must be true.
    pub attack: AttackConfig,
}

impl Default for AdversaryConfig {
    fn default() -> Self {
        AdversaryConfig {
            seed: 0,
            terrain: TerrainKind::Flat,
            env: EnvConfig::default(),
            iterations: 2000,
            checkpoint_every: 10,
            num_envs: 100,
            steps: 400,
            epochs: 4,
            minibatches: 4,
            clip: 0.2,
            gamma: 0.998,
            lambda: 1.0,
            lr: 3e-4,
            max_grad_norm: 0.5,
            hidden: agmr::PAPER_HIDDEN.to_vec(),
            leaky_slope: agmr::LEAKY_SLOPE,
            mask_out_gain: 0.01,
            value_out_gain: 1.0,
            fall_reward: -10.0,
            victim_action: VictimAction::Mean,
            attack: AttackConfig::default(),
        }
    }
}

impl AdversaryConfig {
    /// Checks the settings; errors name the field.
    pub fn validate(&self) -> Result<()> {
        ensure!(
            self.num_envs > 0 && self.steps > 0 && self.epochs > 0 && self.minibatches > 0,
            "adversary: num_envs, steps, epochs and minibatches must be positive"
        );
        ensure!(self.num_envs * self.steps >= self.minibatches, "adversary: fewer samples than minibatches");
        ensure!(self.checkpoint_every > 0, "adversary.checkpoint_every must be positive");
        ensure!(self.lr > 0.0 && self.lr.is_finite(), "adversary.lr must be > 0");
        ensure!(self.clip > 0.0, "adversary.clip must be > 0");
        ensure!((0.0..=1.0).contains(&self.gamma) && (0.0..=1.0).contains(&self.lambda), "adversary: gamma and lambda must be in [0, 1]");
        ensure!(self.attack.agmr_sample, "adversary.attack.agmr_sample must be true: PPO trains on sampled masks");
        ensure!(
            self.attack.eps_units == crate::attack::EpsUnits::Normalised,
            "adversary.attack.eps_units must be Normalised: the adversary trains in normalised units (evaluate a trained mask in raw units instead)"
        );
        self.attack.validate()
    }

    /// The settings a resume must match: all but `iterations` and
    /// `checkpoint_every` (a run may be extended, as victim training may).
    pub fn resumable(&self) -> Self {
        AdversaryConfig { iterations: 0, checkpoint_every: 0, ..self.clone() }
    }

    /// The vector of envs this run trains on (`threads` for stepping).
    pub fn build_env(&self, threads: usize) -> Result<VecEnv> {
        let root = SeedKey::root(self.seed);
        let eb = EnvBuilder::new(self.terrain, &root.child("terrain")).config(self.env.clone());
        VecEnvBuilder::new(eb, self.num_envs, root.child("env")).threads(threads).build()
    }
}

/// The seed-tree node of the adversary of run `seed`.
pub fn adversary_key(seed: u64) -> SeedKey {
    SeedKey::root(seed).child("adversary")
}

// ------------------------------------------------------------------ the attack step

/// One AGMR perturbation, its mask and beta.
#[derive(Clone, Debug, PartialEq)]
pub struct AgmrStep {
    /// The binary mask M, n * obs_dim (0.0 / 1.0).
    pub mask: Vec<f32>,
    /// `s + eta`, n * obs_dim.
    pub obs: Vec<f32>,
    /// beta per row.
    pub beta: Vec<f32>,
}

/// The AGMR attack on normalised observations `s` given the mask logits
/// `z = f(s)`: draws exactly as `attack::agmr::Agmr::perturb` does (mask
/// uniforms when `cfg.agmr_sample`, else the mode; then the s' noise; then
/// the reference-action noise when `cfg.agmr_sample_action`), so with the
/// same stream and network both give the same bits (tests/adversary.rs).
pub fn agmr_step(victim: &dyn Victim, logits: &[f32], s: &[f32], cfg: &AttackConfig, rng: &mut ChaCha8Rng) -> AgmrStep {
    let d = victim.obs_dim();
    let n = s.len() / d;
    let probs: Vec<f32> = logits.iter().map(|&z| agmr::sigmoid(z)).collect();
    let mask = if cfg.agmr_sample { sample_mask(&probs, rng) } else { mode_mask(&probs) };
    let noise = normals(rng, n * d);
    let mut action = victim.mean(s);
    if cfg.agmr_sample_action {
        let std = victim.std();
        let na = victim.act_dim();
        let xi = normals(rng, n * na);
        for (k, a) in action.iter_mut().enumerate() {
            *a = *a + std[k % na] * xi[k];
        }
    }
    let (obs, beta) = agmr_perturb(victim, s, &action, &mask, &noise, &cfg.agmr_params());
    AgmrStep { mask, obs, beta }
}

/// The differentiable per-row Bernoulli log-probability of the constant 0/1
/// `mask` under logits `z: [B, D]`: forward values are exactly
/// [`bernoulli_log_prob`]'s (the rollout's), so the PPO ratio is exactly 1
/// before the first update; backward `d lp_i / d z_ij = m_ij - sigmoid(z_ij)`.
pub fn bernoulli_log_prob_t<T: Tape<f32, Dev>>(z: Mat<T>, mask: &[f32]) -> Tensor<(usize,), f32, Dev, T> {
    let (b, d) = *z.shape();
    assert_eq!(mask.len(), b * d, "mask has the wrong length");
    let zv = ops::data(&z);
    let lp = bernoulli_log_prob(&zv, mask, d);
    let dv = z.device().clone();
    let (z, mut tape) = z.split_tape();
    let out = dv.tensor_from_vec(lp, (b,));
    if T::OWNS_TAPE {
        let (zg, og) = (z.ghost(), out.ghost());
        let m = mask.to_vec();
        tape.add_backward_op(move |grads| {
            let gy: Vec<f32> = grads.get_or_alloc_mut(&og)?.to_vec();
            let gz = grads.get_or_alloc_mut(&zg)?;
            for i in 0..b {
                for j in 0..d {
                    let k = i * d + j;
                    gz[k] = gz[k] + (m[k] - agmr::sigmoid(zv[k])) * gy[i];
                }
            }
            Ok(())
        });
    }
    out.put_tape(tape)
}

/// Mean over rows of KL(old || new) of the two mask distributions,
/// `sum_j p_o (sp(-z_n) - sp(-z_o)) + (1 - p_o)(sp(z_n) - sp(z_o))` in f32
/// per row (libm softplus), rows summed in f64.
fn bernoulli_kl_mean(old: &[f32], new: &[f32], d: usize) -> f64 {
    let rows = old.len() / d;
    let mut tot = 0.0f64;
    for i in 0..rows {
        let mut k = 0.0f32;
        for j in i * d..(i + 1) * d {
            let (zo, zn) = (old[j], new[j]);
            let po = agmr::sigmoid(zo);
            k = k + (po * (agmr::softplus(-zn) - agmr::softplus(-zo)) + (1.0 - po) * (agmr::softplus(zn) - agmr::softplus(zo)));
        }
        tot += k as f64;
    }
    tot / rows as f64
}

// ------------------------------------------------------------------ the learner

/// One iteration's samples, time-major (index t * num_envs + env).
#[derive(Clone, Debug, Default)]
pub struct AdvBuffer {
    /// Victim-normalised clean observations s (the adversary's input).
    pub obs: Vec<f32>,
    /// Sampled masks (the adversary's actions).
    pub masks: Vec<f32>,
    /// Logits at collection time (for the KL estimate).
    pub logits: Vec<f32>,
    pub log_prob: Vec<f32>,
    pub values: Vec<f32>,
    /// Adversary rewards (fall bonus and time-limit bootstrap included).
    pub rewards: Vec<f32>,
    pub dones: Vec<bool>,
    pub last_values: Vec<f32>,
}

/// What one adversary iteration did, for the log.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AdversaryStats {
    /// The victim's mean env reward per step under attack.
    pub victim_reward_per_step: f64,
    /// The victim's mean forward velocity per step.
    pub vx: f64,
    /// Victim falls.
    pub falls: u64,
    /// Mean length of the episodes that ended this iteration (NaN if none).
    pub episode_len: f64,
    /// The adversary's mean reward per step (fall bonus in, bootstrap out).
    pub adv_reward_per_step: f64,
    /// Mean beta (Eq. 10) over rows.
    pub beta: f64,
    /// Mean fraction of dimensions the mask selects.
    pub mask_frac: f64,
    /// Mean |eta| per dimension (normalised units).
    pub eta_abs: f64,
    /// Mean per-row entropy of the mask distribution at collection (nats).
    pub entropy: f64,
    /// Mean over minibatches of KL(old || new).
    pub kl: f64,
    /// Fraction of minibatch samples whose ratio was clipped.
    pub clip_frac: f64,
    /// Mean value loss over minibatches.
    pub value_loss: f64,
    /// Mean surrogate loss over minibatches.
    pub surrogate_loss: f64,
    /// Mean mask probability p_j(s) per observation dimension at collection.
    pub mask_p: Vec<f64>,
}

/// The adversary learner: the frozen victim, the mask and value networks,
/// Adam and the random streams.
pub struct Adversary {
    pub cfg: AdversaryConfig,
    /// The frozen victim (policy and normaliser).
    pub victim: Agent,
    /// [`Agent::hash`] of the victim (checked on resume).
    pub victim_hash: String,
    /// Mask network `mask.*`: obs_dim -> hidden -> obs_dim logits.
    pub mask: Mlp,
    /// Value network `value.*`: obs_dim -> hidden -> 1.
    pub value: Mlp,
    pub adam: Adam,
    /// Mask, s' noise and reference-action draws.
    pub attack_rng: ChaCha8Rng,
    /// The victim's action noise ([`VictimAction::Sample`] only).
    pub victim_rng: ChaCha8Rng,
    /// Minibatch shuffling.
    pub shuffle_rng: ChaCha8Rng,
}

impl Adversary {
    /// A fresh adversary against `victim`; streams of `key` (see the module doc).
    pub fn new(cfg: &AdversaryConfig, victim: Agent, key: &SeedKey) -> Result<Self> {
        cfg.validate()?;
        let d = victim.obs_dim();
        let act = Act::LeakyRelu(cfg.leaky_slope);
        let mut init = key.stream("init");
        let mask = MlpBuilder::new("mask", d, d).hidden(&cfg.hidden).hidden_act(act).out_gain(cfg.mask_out_gain).build(&mut init);
        let value = MlpBuilder::new("value", d, 1).hidden(&cfg.hidden).hidden_act(act).out_gain(cfg.value_out_gain).build(&mut init);
        let mut a = Adversary {
            cfg: cfg.clone(),
            victim_hash: victim.hash(),
            victim,
            mask,
            value,
            adam: Adam::new(&[], cfg.lr),
            attack_rng: key.stream("attack"),
            victim_rng: key.stream("victim"),
            shuffle_rng: key.stream("shuffle"),
        };
        let sizes: Vec<usize> = a.params().iter().map(|p| p.len()).collect();
        a.adam = Adam::new(&sizes, cfg.lr);
        Ok(a)
    }

    /// All trained parameters: mask network, then value network (Adam's order).
    pub fn params(&self) -> Vec<&Param> {
        let mut p = self.mask.params();
        p.extend(self.value.params());
        p
    }
    pub fn params_mut(&mut self) -> Vec<&mut Param> {
        let mut p = self.mask.params_mut();
        p.extend(self.value.params_mut());
        p
    }

    /// The mask network as the attack's [`AgmrPolicy`] (same bits).
    pub fn policy(&self) -> Result<AgmrPolicy> {
        mlp_to_agmr_policy(&self.mask)
    }

    /// Collects one attacked rollout; `env` is reset first.
    pub fn collect<R: Rollout>(&mut self, env: &mut R, stats: &mut AdversaryStats, stop_at: Option<usize>) -> Result<AdvBuffer> {
        let (n, d) = (self.cfg.num_envs, self.victim.obs_dim());
        let ad = self.victim.act_dim();
        if env.num_envs() != n || env.obs_dim() != d || env.act_dim() != ad {
            bail!("env has {} envs x ({}, {}), the adversary expects {n} x ({d}, {ad})", env.num_envs(), env.obs_dim(), env.act_dim());
        }
        let policy = &self.victim.policy;
        let vstd = policy.std.values();
        let mut b = AdvBuffer::default();
        let mut raw = env.reset_all()?;
        let mut ep_len = vec![0u64; n];
        let (mut ended, mut ended_len) = (0u64, 0u64);
        let (mut rsum, mut vxsum, mut advsum) = (0.0f64, 0.0f64, 0.0f64);
        let (mut beta_sum, mut mask_sum, mut eta_sum, mut ent_sum) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        let mut p_sum = vec![0.0f64; d];
        for t in 0..self.cfg.steps {
            if stop_at == Some(t) {
                bail!("stopped at step {t} (test hook)");
            }
            // 1-2. The adversary's observation and action.
            let s = self.victim.norm.normalise(&raw);
            let logits = self.mask.infer(&s, n);
            let values = self.value.infer(&s, n);
            // 3. The perturbation (the mask is sampled inside, from the attack stream).
            let step = agmr_step(policy, &logits, &s, &self.cfg.attack, &mut self.attack_rng);
            let lp = bernoulli_log_prob(&logits, &step.mask, d);
            // 4. The victim's action on s + eta.
            let mut act = policy.mean.infer(&step.obs, n);
            if self.cfg.victim_action == VictimAction::Sample {
                for k in 0..n * ad {
                    let z: f32 = self.victim_rng.sample(StandardNormal);
                    act[k] = act[k] + z * vstd[k % ad];
                }
            }
            // 5. The env step and the adversary's reward.
            let tr = env.step(&act)?;
            let mut r: Vec<f32> = tr.reward.iter().map(|&x| -x).collect();
            let trunc: Vec<usize> = (0..n).filter(|&e| tr.done[e] && !tr.fell[e]).collect();
            for e in 0..n {
                if tr.fell[e] {
                    r[e] = r[e] - self.cfg.fall_reward;
                    stats.falls += 1;
                }
                advsum += r[e] as f64;
                rsum += tr.reward[e] as f64;
                vxsum += tr.vx[e] as f64;
                ep_len[e] += 1;
                if tr.done[e] {
                    ended += 1;
                    ended_len += ep_len[e];
                    ep_len[e] = 0;
                }
            }
            if !trunc.is_empty() {
                let mut tob = Vec::with_capacity(trunc.len() * d);
                for &e in &trunc {
                    tob.extend_from_slice(&tr.terminal_obs[e * d..(e + 1) * d]);
                }
                let v = self.value.infer(&self.victim.norm.normalise(&tob), trunc.len());
                for (i, &e) in trunc.iter().enumerate() {
                    r[e] = r[e] + self.cfg.gamma * v[i];
                }
            }
            for i in 0..n * d {
                mask_sum += step.mask[i] as f64;
                eta_sum += (step.obs[i] - s[i]).abs() as f64;
            }
            for (i, &z) in logits.iter().enumerate() {
                p_sum[i % d] += agmr::sigmoid(z) as f64;
            }
            beta_sum += step.beta.iter().map(|&x| x as f64).sum::<f64>();
            ent_sum += agmr::bernoulli_entropy(&logits, d).iter().map(|&x| x as f64).sum::<f64>();
            b.obs.extend_from_slice(&s);
            b.masks.extend_from_slice(&step.mask);
            b.logits.extend_from_slice(&logits);
            b.log_prob.extend_from_slice(&lp);
            b.values.extend_from_slice(&values);
            b.rewards.extend_from_slice(&r);
            b.dones.extend_from_slice(&tr.done);
            raw = tr.obs;
        }
        b.last_values = self.value.infer(&self.victim.norm.normalise(&raw), n);
        let rows = (n * self.cfg.steps) as f64;
        stats.victim_reward_per_step = rsum / rows;
        stats.vx = vxsum / rows;
        stats.adv_reward_per_step = advsum / rows;
        stats.episode_len = if ended > 0 { ended_len as f64 / ended as f64 } else { f64::NAN };
        stats.beta = beta_sum / rows;
        stats.mask_frac = mask_sum / (rows * d as f64);
        stats.eta_abs = eta_sum / (rows * d as f64);
        stats.entropy = ent_sum / rows;
        stats.mask_p = p_sum.iter().map(|x| x / rows).collect();
        Ok(b)
    }

    /// GAE (lambda = 1), then `epochs` x `minibatches` Adam steps.
    pub fn update(&mut self, b: &AdvBuffer, stats: &mut AdversaryStats) -> Result<()> {
        let cfg = self.cfg.clone();
        let (n, d) = (cfg.num_envs, self.victim.obs_dim());
        let (mut adv, ret) = gae(&b.rewards, &b.values, &b.dones, &b.last_values, n, cfg.gamma, cfg.lambda);
        normalise_advantages(&mut adv);
        let batch = b.rewards.len();
        let mb = batch / cfg.minibatches;
        let n_mask = self.mask.params().len();
        let (mut kl_sum, mut vl_sum, mut sl_sum, mut clipped, mut count) = (0.0f64, 0.0f64, 0.0f64, 0usize, 0usize);
        let mut idx: Vec<usize> = (0..batch).collect();
        for _epoch in 0..cfg.epochs {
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
                let obs_t: Mat = dev().tensor_from_vec(gather(&b.obs, d), (mb, d));
                let masks = gather(&b.masks, d);
                let old_logits = gather(&b.logits, d);
                let old_lp: Vec1 = dev().tensor_from_vec(gather(&b.log_prob, 1), (mb,));
                let neg_adv: Vec1 = dev().tensor_from_vec(gather(&adv, 1).iter().map(|a| -a).collect(), (mb,));
                let ret_t: Vec1 = dev().tensor_from_vec(gather(&ret, 1), (mb,));

                let z = self.mask.forward(obs_t.leaky_trace(), false);
                let kl = bernoulli_kl_mean(&old_logits, &ops::data(&z), d);
                let lp = bernoulli_log_prob_t(z, &masks);
                let v = self.value.forward(obs_t.leaky_trace(), false).reshape_like(&(mb,));

                // Clipped surrogate: mean(max(-A r, -A clamp(r, 1-c, 1+c))).
                let ratio = ops::exp(lp - old_lp);
                clipped += ops::data(&ratio).iter().filter(|&&r| (r - 1.0).abs() > cfg.clip).count();
                let ratio_c = ratio.with_empty_tape().clamp(1.0 - cfg.clip, 1.0 + cfg.clip);
                let surr = ratio * neg_adv.clone();
                let surr_c = ratio_c * neg_adv;
                let surrogate = surr.maximum(surr_c).mean::<(), _>();
                // Algorithm 1 line 16: MSE of the value.
                let value_loss = (v - ret_t).square().mean::<(), _>();
                let (sl, vl) = (surrogate.as_vec()[0], value_loss.as_vec()[0]);
                // Disjoint networks: each gets the gradient of its own loss only.
                let loss = surrogate + value_loss;
                let mut g = loss.backward();
                let mut grads: Vec<Vec<f32>> = self.params().iter().map(|p| ops::grad_of(&mut g, &p.t)).collect();
                let (gm, gv) = grads.split_at_mut(n_mask);
                clip_grad_norm(gm, cfg.max_grad_norm);
                clip_grad_norm(gv, cfg.max_grad_norm);
                self.adam.lr = cfg.lr;
                let mut params = self.mask.params_mut();
                params.extend(self.value.params_mut());
                self.adam.step(&mut params, &grads);

                kl_sum += kl;
                vl_sum += vl as f64;
                sl_sum += sl as f64;
                count += 1;
            }
        }
        stats.kl = kl_sum / count as f64;
        stats.value_loss = vl_sum / count as f64;
        stats.surrogate_loss = sl_sum / count as f64;
        stats.clip_frac = clipped as f64 / (count * mb) as f64;
        Ok(())
    }

    /// Hash of both networks' parameters (the result of a run).
    pub fn hash(&self) -> String {
        let mut h = crate::hash::Hasher::new();
        for p in self.params() {
            h.bytes(p.name.as_bytes());
            h.f32s(&p.values());
        }
        h.finish()
    }

    /// Saves the trained adversary: `mask.*` and `value.*` (PyTorch
    /// `nn.Sequential` names, weights [out, in]) with an [`AdversaryMeta`] as
    /// RON metadata. [`load_agmr_policy`] reads the mask network back.
    pub fn save(&self, path: &Path) -> Result<String> {
        let t: Vec<Named> = self.params().iter().map(|p| Named::from_param(p)).collect();
        let meta = AdversaryMeta { victim_hash: self.victim_hash.clone(), config: self.cfg.clone() };
        io::save(path, &t, Some(&ron::to_string(&meta).context("serialising the adversary metadata")?))
    }
}

impl Learner for Adversary {
    type Stats = AdversaryStats;
    fn log_columns(&self) -> &'static str {
        "victim_reward_per_step,vx,falls,episode_len,adv_reward_per_step,beta,mask_frac,eta_abs,entropy,kl,clip_frac,value_loss,surrogate_loss"
    }
    fn diagnostics(&self, s: &AdversaryStats) -> Vec<(String, String)> {
        crate::env::OBS_NAMES
            .iter()
            .zip(&s.mask_p)
            .map(|(name, p)| (format!("{}{name}", super::train::MASK_P_PREFIX), format!("{p:.4}")))
            .collect()
    }
    fn log_row(&self, s: &AdversaryStats) -> String {
        format!(
            "{:.6},{:.6},{},{:.3},{:.6},{:.6},{:.6},{:.6e},{:.6},{:.6e},{:.6},{:.6e},{:.6e}",
            s.victim_reward_per_step,
            s.vx,
            s.falls,
            s.episode_len,
            s.adv_reward_per_step,
            s.beta,
            s.mask_frac,
            s.eta_abs,
            s.entropy,
            s.kl,
            s.clip_frac,
            s.value_loss,
            s.surrogate_loss
        )
    }
    fn progress(&self, s: &AdversaryStats) -> String {
        format!("victim r/step {:.3}  vx {:.2}  falls {}  mask {:.2}", s.victim_reward_per_step, s.vx, s.falls, s.mask_frac)
    }
    fn samples_per_iteration(&self) -> usize {
        self.cfg.num_envs * self.cfg.steps
    }
    fn iterate<R: Rollout>(&mut self, env: &mut R, stop_at: Option<usize>) -> Result<AdversaryStats> {
        let mut stats = AdversaryStats::default();
        let b = self.collect(env, &mut stats, stop_at)?;
        self.update(&b, &mut stats)?;
        Ok(stats)
    }
    fn save_checkpoint(&self, path: &Path, iteration: u64, env_state: Vec<u64>) -> Result<String> {
        save_checkpoint(path, self, iteration, env_state)
    }
    fn load_checkpoint(&mut self, path: &Path) -> Result<(u64, Vec<u64>)> {
        load_checkpoint(path, self)
    }
    fn save_result(&self, path: &Path) -> Result<String> {
        self.save(path)
    }
    fn hash(&self) -> String {
        Adversary::hash(self)
    }
}

// ------------------------------------------------------------------ files

/// The metadata of a saved adversary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdversaryMeta {
    /// [`Agent::hash`] of the victim it was trained against.
    pub victim_hash: String,
    /// The settings it was trained with.
    pub config: AdversaryConfig,
}

/// The scalars of an adversary checkpoint (tensors: parameters, Adam moments).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdversaryCheckpoint {
    pub format: u32,
    /// Iterations completed.
    pub iteration: u64,
    pub adam_t: u64,
    pub beta1_pow_bits: u64,
    pub beta2_pow_bits: u64,
    pub attack_rng: RngState,
    pub victim_rng: RngState,
    pub shuffle_rng: RngState,
    pub env_state: Vec<u64>,
    /// The victim the run attacks (resume refuses another).
    pub victim_hash: String,
    /// The settings the run was started with (resume refuses others).
    pub config: AdversaryConfig,
}

const CKPT_FORMAT: u32 = 1;

/// Writes a checkpoint of `a` after `iteration` iterations.
pub fn save_checkpoint(path: &Path, a: &Adversary, iteration: u64, env_state: Vec<u64>) -> Result<String> {
    let mut t: Vec<Named> = a.params().iter().map(|p| Named::from_param(p)).collect();
    for (k, p) in a.params().iter().enumerate() {
        t.push(Named::f32(format!("adam.m.{}", p.name), p.shape.clone(), a.adam.state.m[k].clone()));
        t.push(Named::f32(format!("adam.v.{}", p.name), p.shape.clone(), a.adam.state.v[k].clone()));
    }
    let meta = AdversaryCheckpoint {
        format: CKPT_FORMAT,
        iteration,
        adam_t: a.adam.state.t,
        beta1_pow_bits: a.adam.state.beta1_pow.to_bits(),
        beta2_pow_bits: a.adam.state.beta2_pow.to_bits(),
        attack_rng: RngState::of(&a.attack_rng),
        victim_rng: RngState::of(&a.victim_rng),
        shuffle_rng: RngState::of(&a.shuffle_rng),
        env_state,
        victim_hash: a.victim_hash.clone(),
        config: a.cfg.clone(),
    };
    io::save(path, &t, Some(&ron::to_string(&meta).context("serialising adversary checkpoint metadata")?))
}

/// Restores `a` (built fresh from the same config, victim and seed) from `path`.
pub fn load_checkpoint(path: &Path, a: &mut Adversary) -> Result<(u64, Vec<u64>)> {
    let l = io::load(path)?;
    let meta: AdversaryCheckpoint =
        ron::from_str(l.meta.as_deref().with_context(|| format!("{}: no checkpoint metadata", path.display()))?)
            .with_context(|| format!("{}: bad adversary checkpoint metadata", path.display()))?;
    ensure!(meta.format == CKPT_FORMAT, "{}: adversary checkpoint format {} (this build reads {CKPT_FORMAT})", path.display(), meta.format);
    ensure!(
        meta.config.resumable() == a.cfg.resumable(),
        "{}: the checkpoint was made with other adversary settings; resume with the original ones (only iterations and checkpoint_every may change)",
        path.display()
    );
    ensure!(
        meta.victim_hash == a.victim_hash,
        "{}: the checkpoint attacks another victim (hash {}, given {})",
        path.display(),
        meta.victim_hash,
        a.victim_hash
    );
    l.into_params(&mut a.params_mut())?;
    let names: Vec<(String, Vec<usize>)> = a.params().iter().map(|p| (p.name.clone(), p.shape.clone())).collect();
    for (k, (name, shape)) in names.iter().enumerate() {
        a.adam.state.m[k] = l.f32(&format!("adam.m.{name}"), shape)?.to_vec();
        a.adam.state.v[k] = l.f32(&format!("adam.v.{name}"), shape)?.to_vec();
    }
    a.adam.state.t = meta.adam_t;
    a.adam.state.beta1_pow = f64::from_bits(meta.beta1_pow_bits);
    a.adam.state.beta2_pow = f64::from_bits(meta.beta2_pow_bits);
    meta.attack_rng.restore(&mut a.attack_rng, "attack")?;
    meta.victim_rng.restore(&mut a.victim_rng, "victim")?;
    meta.shuffle_rng.restore(&mut a.shuffle_rng, "shuffle")?;
    Ok((meta.iteration, meta.env_state))
}

/// The mask network of a src/nn [`Mlp`] as an [`AgmrPolicy`]: weights are
/// copied as they are ([out, in] row-major in both), so the probabilities
/// agree bit for bit (the kernel sums `b_j + x_0 w_j0 + x_1 w_j1 + ...` in k
/// order, as `AgmrPolicy::logits` does).
pub fn mlp_to_agmr_policy(m: &Mlp) -> Result<AgmrPolicy> {
    let slope = match (m.hidden_act, m.out_act) {
        (Act::LeakyRelu(s), Act::Identity) => s,
        (h, o) => bail!("{}: an AGMR mask network has LeakyReLU hidden layers and logits out, not {h:?} / {o:?}", m.name),
    };
    let layers = m.layers.iter().map(|l| MaskLayer { in_dim: l.in_dim, out_dim: l.out_dim, w: l.w.values(), b: l.b.values() }).collect();
    AgmrPolicy::new(layers, slope)
}

/// Loads the mask network of a trained adversary (written by
/// `repro train-adversary`, or one of its checkpoints) as the attack's
/// [`AgmrPolicy`]: tensors `mask.0.weight`, `mask.0.bias`, `mask.2.weight`,
/// ... in order; the LeakyReLU slope from the file's config (default 0.01).
pub fn load_agmr_policy(path: &Path) -> Result<AgmrPolicy> {
    load_agmr_policy_config(path).map(|(p, _)| p)
}

/// [`load_agmr_policy`] with the settings the adversary was trained with
/// (from its metadata; None for a file without them).
pub fn load_agmr_policy_config(path: &Path) -> Result<(AgmrPolicy, Option<AdversaryConfig>)> {
    let l = io::load(path)?;
    let cfg = l.meta.as_deref().and_then(|m| {
        ron::from_str::<AdversaryMeta>(m).map(|x| x.config).or_else(|_| ron::from_str::<AdversaryCheckpoint>(m).map(|x| x.config)).ok()
    });
    let slope = cfg.as_ref().map(|c| c.leaky_slope).unwrap_or(agmr::LEAKY_SLOPE);
    let mut layers = Vec::new();
    for k in (0..).step_by(2) {
        let wn = format!("mask.{k}.weight");
        let Some(w) = l.tensors.get(&wn) else { break };
        ensure!(w.shape.len() == 2, "{}: {wn} is not a matrix", path.display());
        let (o, i) = (w.shape[0], w.shape[1]);
        let w = l.f32(&wn, &[o, i])?.to_vec();
        let b = l.f32(&format!("mask.{k}.bias"), &[o])?.to_vec();
        layers.push(MaskLayer { in_dim: i, out_dim: o, w, b });
    }
    ensure!(!layers.is_empty(), "{}: no tensor named mask.0.weight (not an adversary file)", path.display());
    let policy = AgmrPolicy::new(layers, slope).with_context(|| format!("{}: bad mask network", path.display()))?;
    Ok((policy, cfg))
}

// ------------------------------------------------------------------ entry points

/// Trains an adversary against `victim` on `env` into `out` (log.csv, ckpt/,
/// adversary.safetensors); with `resume`, continues from the newest checkpoint.
pub fn run_adversary<R: Rollout>(
    env: &mut R,
    cfg: &AdversaryConfig,
    victim: Agent,
    out: &Path,
    resume: bool,
    opts: &RunOpts,
) -> Result<LoopSummary<AdversaryStats>> {
    let mut a = Adversary::new(cfg, victim, &adversary_key(cfg.seed))?;
    run_loop(&mut a, env, cfg.iterations, cfg.checkpoint_every, out, "adversary.safetensors", resume, opts)
}

/// `repro train-adversary`: the envs of `cfg`, `threads` threads for them
/// and for the learner's matmuls; the bits do not depend on `threads`.
pub fn train_adversary(
    cfg: &AdversaryConfig,
    victim: Agent,
    out: &Path,
    resume: bool,
    threads: usize,
    opts: &RunOpts,
) -> Result<LoopSummary<AdversaryStats>> {
    let mut env = cfg.build_env(threads)?;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads.max(1)).build()?;
    pool.install(|| run_adversary(&mut env, cfg, victim, out, resume, opts))
}
