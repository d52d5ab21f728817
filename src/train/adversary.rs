//! Training the AGMR adversary (paper: Methodology, Eqs. 6-10 and
//! Algorithm 1; Evaluation, "Training"), read top to bottom: the config, the
//! mask head ([`MaskAgent`], the Bernoulli policy head of the one PPO core
//! `rl::ppo::Ppo`), the learner with its rollout hooks (the attacked world
//! of the frozen victim), then checkpoints, export and the entry point behind
//! `repro train-adversary`. The rollout and the update themselves are the
//! PPO core's; this file says only what differs for AGMR.
//!
//! The adversary is a PPO agent whose ACTION is the binary mask
//! `M ~ Bernoulli(sigmoid(f(s)))` over the 34 observation dimensions; given
//! `M` and the noise draw, the perturbation `eta` is the deterministic
//! function `attack::agmr::step_masked` (Eqs. 6-10). The victim, its
//! normaliser included, is frozen and is part of the adversary's environment.
//!
//! Per env step (every env reset at the start of each iteration, as the
//! victim's training does):
//! 1. `s` = the victim-normalised observation (its statistics frozen);
//! 2. logits `z = f(s)`, `M ~ Bernoulli(sigmoid(z))`, `log P(M | s)` by
//!    `attack::agmr::bernoulli_log_prob` (softplus via libm), the value `V(s)`;
//! 3. `s + eta` by the AGMR attack with the reference action `a` = the
//!    victim's clean mean `mu(s)` (AttackConfig `agmr.sample_action` = false,
//!    the default) — draws in exactly the order of `attack::agmr::Agmr::perturb`
//!    from the stream `attack` (mask uniforms, then s' noise, then action noise);
//!    the budget eps in `attack.eps_units`, as the evaluation measures it
//!    (normalised by default; in raw units the attack works on the raw
//!    observation and is projected onto the raw ball, [`masked_step`]);
//! 4. the victim acts with its deterministic mean on `s + eta`
//!    ([`VictimAction::Mean`], as the deployed victim and our evaluation do;
//!    the paper writes `a ~ mu(.|s + eta)`, which [`VictimAction::Sample`] gives,
//!    drawing from the stream `victim`);
//! 5. the env steps; the adversary's reward is `-r`, plus its own
//!    `ppo.fall_reward` (+10) on a fall: the paper's `R_adv = -R_vic` with
//!    the victim's learner reward, whose -10 fall penalty makes a fall worth
//!    +10 to the adversary (a fall also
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

// Index loops and `acc = acc + x` show the one fixed order of every result-bearing sum.
#![allow(clippy::needless_range_loop, clippy::assign_op_pattern)]

use crate::attack::agmr::{self, bernoulli_log_prob, sample_mask, AgmrPolicy, MaskLayer};
use crate::attack::units::RawView;
use crate::attack::{AttackConfig, Reference};
use crate::env::EnvError;
use crate::env::{EnvConfig, VecEnv};
use crate::error::{ensure, ConfigError};
use crate::nn::io::{self, Named};
use crate::nn::mlp::{Act, Mlp, MlpBuilder, Param};
use crate::nn::{ops, Dev, Mat, Tp, Vec1};
use crate::rl::checkpoint::{self, ResumeError, RngState};
use crate::rl::head::Head;
use crate::rl::normaliser::Normaliser;
use crate::rl::ppo::{Agent, Buffer, Hooks, Ppo, PpoConfig};
use crate::rl::train::{on_threads, run_loop, Column, Learner, LoopSummary, RunOpts};
use crate::rl::TrainError;
use crate::rl::{Rollout, Transition};
use crate::seed::SeedKey;
use crate::terrain::TerrainKind;
use dfdx::prelude::*;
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

impl VictimAction {
    /// The victim's actions on the `n` rows of `obs` (its normalised, perturbed
    /// observations): the policy's mean, plus, with `Sample`, its std times a
    /// standard normal per element from `rng`, row by row (none drawn with `Mean`).
    pub(crate) fn act(self, victim: &Agent, obs: &[f32], n: usize, rng: &mut ChaCha8Rng) -> Vec<f32> {
        let policy = &victim.policy;
        let mut act = policy.mean.infer(obs, n);
        if self == VictimAction::Sample {
            let (std, ad) = (policy.std.values(), victim.act_dim());
            for k in 0..n * ad {
                let z: f32 = rng.sample(StandardNormal);
                act[k] = act[k] + z * std[k % ad];
            }
        }
        act
    }
}

/// The adversary's training: the spec's `adversary` section as it is (the
/// paper: 2e3 iterations, 3 x 64 mask and value networks, lr 3e-4, GAE
/// lambda 1). Its PPO settings are the core's, as every learner's; its
/// `ppo.fall_reward` is the adversary's own reward on a fall (+10, the
/// victim's -10 negated), the sign every learner's settings use. The seed,
/// terrain, env and attack come from the spec once for all stages
/// ([`AdversaryConfig`]). Keys, `plan.ron` and adversary files record it in
/// the flat form it was first written in ([`wire`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdversaryTrain {
    /// PPO iterations; the paper's "2x10^3 steps" read as 2000 iterations of num_envs x steps.
    pub iterations: u64,
    /// Checkpoint every this many iterations (and after the last); a killed run resumes from the newest.
    pub checkpoint_every: u64,
    /// The PPO core's settings (AGMR's: a fixed lr, a plain MSE value loss
    /// of weight 1, a gradient clip per network, no entropy bonus; the
    /// Gaussian head's `init_std`, `min_std` and `obs_clip` are unused).
    pub ppo: PpoConfig,
    /// Orthogonal gain of the mask head (CleanRL's 0.01: initial p(s) ~ 0.5, maximal entropy).
    pub mask_out_gain: f64,
    /// Orthogonal gain of the value head (CleanRL's 1.0).
    pub value_out_gain: f64,
    /// The victim's action on the perturbed observation (default: its mean).
    pub victim_action: VictimAction,
}

impl Default for AdversaryTrain {
    fn default() -> Self {
        AdversaryTrain {
            iterations: 2000,
            checkpoint_every: 10,
            ppo: PpoConfig {
                num_envs: 100,
                steps: 400,
                epochs: 4,
                minibatches: 4,
                clip: 0.2,
                gamma: 0.998,
                lambda: 1.0,
                lr: 3e-4,
                target_kl: None,
                lr_min: 3e-4,
                lr_max: 3e-4,
                value_coef: 1.0,
                entropy_coef: 0.0,
                max_grad_norm: 0.5,
                clip_grad_per_network: true,
                clip_value_loss: false,
                fall_reward: 10.0,
                hidden: agmr::PAPER_HIDDEN.to_vec(),
                leaky_slope: agmr::LEAKY_SLOPE,
                ..PpoConfig::default()
            },
            mask_out_gain: 0.01,
            value_out_gain: 1.0,
            victim_action: VictimAction::Mean,
        }
    }
}

/// [`AdversaryTrain`] as stage keys, `plan.ron` and adversary files record
/// it: the flat record it was first written as, its PPO fields beside the
/// others and `fall_reward` the victim's (-10, the adversary's negated).
/// Why a second form: see `crate::attack::wire`; a key or a committed
/// adversary written before the settings embedded the PPO core's stays
/// valid. A PPO setting the flat record had no field for (it was fixed:
/// no target KL, lr bounds at lr, value weight 1, ...) is written only when
/// it is not that fixed value.
pub mod wire {
    use super::{AdversaryTrain, VictimAction};
    use crate::rl::ppo::PpoConfig;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    /// The flat record; named as the struct it was, for `plan.ron`'s struct names.
    #[derive(Serialize, Deserialize)]
    #[serde(rename = "AdversaryTrain", deny_unknown_fields)]
    struct FlatTrain {
        iterations: u64,
        checkpoint_every: u64,
        num_envs: usize,
        steps: usize,
        epochs: usize,
        minibatches: usize,
        clip: f32,
        gamma: f32,
        lambda: f32,
        lr: f64,
        max_grad_norm: f32,
        hidden: Vec<usize>,
        leaky_slope: f32,
        mask_out_gain: f64,
        value_out_gain: f64,
        fall_reward: f32,
        victim_action: VictimAction,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        target_kl: Option<Option<f32>>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        lr_factor: Option<f64>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        lr_min: Option<f64>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        lr_max: Option<f64>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        value_coef: Option<f32>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        entropy_coef: Option<f32>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        clip_grad_per_network: Option<bool>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        clip_value_loss: Option<bool>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        init_std: Option<f32>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        min_std: Option<f32>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        obs_clip: Option<Option<f32>>,
    }

    /// The PPO settings the flat record's fields stood for, before any extra.
    /// Written out rather than taken from [`AdversaryTrain::default`]: these
    /// are what stored keys and files mean, and must not follow a later
    /// change of the spec's defaults.
    fn fixed(r: &FlatTrain) -> PpoConfig {
        PpoConfig {
            num_envs: r.num_envs,
            steps: r.steps,
            epochs: r.epochs,
            minibatches: r.minibatches,
            clip: r.clip,
            gamma: r.gamma,
            lambda: r.lambda,
            lr: r.lr,
            target_kl: None,
            lr_min: r.lr,
            lr_max: r.lr,
            value_coef: 1.0,
            entropy_coef: 0.0,
            max_grad_norm: r.max_grad_norm,
            clip_grad_per_network: true,
            clip_value_loss: false,
            fall_reward: -r.fall_reward,
            hidden: r.hidden.clone(),
            leaky_slope: r.leaky_slope,
            ..PpoConfig::default()
        }
    }

    /// `Some(x)` where `x` is not the fixed value.
    fn unless<T: PartialEq + Copy>(x: T, fixed: T) -> Option<T> {
        (x != fixed).then_some(x)
    }

    impl From<&AdversaryTrain> for FlatTrain {
        fn from(t: &AdversaryTrain) -> Self {
            let p = &t.ppo;
            let mut r = FlatTrain {
                iterations: t.iterations,
                checkpoint_every: t.checkpoint_every,
                num_envs: p.num_envs,
                steps: p.steps,
                epochs: p.epochs,
                minibatches: p.minibatches,
                clip: p.clip,
                gamma: p.gamma,
                lambda: p.lambda,
                lr: p.lr,
                max_grad_norm: p.max_grad_norm,
                hidden: p.hidden.clone(),
                leaky_slope: p.leaky_slope,
                mask_out_gain: t.mask_out_gain,
                value_out_gain: t.value_out_gain,
                fall_reward: -p.fall_reward,
                victim_action: t.victim_action,
                target_kl: None,
                lr_factor: None,
                lr_min: None,
                lr_max: None,
                value_coef: None,
                entropy_coef: None,
                clip_grad_per_network: None,
                clip_value_loss: None,
                init_std: None,
                min_std: None,
                obs_clip: None,
            };
            let f = fixed(&r);
            r.target_kl = unless(p.target_kl, f.target_kl);
            r.lr_factor = unless(p.lr_factor, f.lr_factor);
            r.lr_min = unless(p.lr_min, f.lr_min);
            r.lr_max = unless(p.lr_max, f.lr_max);
            r.value_coef = unless(p.value_coef, f.value_coef);
            r.entropy_coef = unless(p.entropy_coef, f.entropy_coef);
            r.clip_grad_per_network = unless(p.clip_grad_per_network, f.clip_grad_per_network);
            r.clip_value_loss = unless(p.clip_value_loss, f.clip_value_loss);
            r.init_std = unless(p.init_std, f.init_std);
            r.min_std = unless(p.min_std, f.min_std);
            r.obs_clip = unless(p.obs_clip, f.obs_clip);
            r
        }
    }

    impl From<FlatTrain> for AdversaryTrain {
        fn from(r: FlatTrain) -> Self {
            let f = fixed(&r);
            let ppo = PpoConfig {
                target_kl: r.target_kl.unwrap_or(f.target_kl),
                lr_factor: r.lr_factor.unwrap_or(f.lr_factor),
                lr_min: r.lr_min.unwrap_or(f.lr_min),
                lr_max: r.lr_max.unwrap_or(f.lr_max),
                value_coef: r.value_coef.unwrap_or(f.value_coef),
                entropy_coef: r.entropy_coef.unwrap_or(f.entropy_coef),
                clip_grad_per_network: r.clip_grad_per_network.unwrap_or(f.clip_grad_per_network),
                clip_value_loss: r.clip_value_loss.unwrap_or(f.clip_value_loss),
                init_std: r.init_std.unwrap_or(f.init_std),
                min_std: r.min_std.unwrap_or(f.min_std),
                obs_clip: r.obs_clip.unwrap_or(f.obs_clip),
                ..f
            };
            AdversaryTrain {
                iterations: r.iterations,
                checkpoint_every: r.checkpoint_every,
                ppo,
                mask_out_gain: r.mask_out_gain,
                value_out_gain: r.value_out_gain,
                victim_action: r.victim_action,
            }
        }
    }

    /// Writes `t` in the flat form (`#[serde(with = "crate::train::adversary::wire")]`).
    pub fn serialize<S: Serializer>(t: &AdversaryTrain, s: S) -> Result<S::Ok, S::Error> {
        FlatTrain::from(t).serialize(s)
    }

    /// Reads the flat form.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<AdversaryTrain, D::Error> {
        FlatTrain::deserialize(d).map(AdversaryTrain::from)
    }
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
    /// The AGMR attack's settings (eps 0.125, `agmr.scale`, `agmr.p`, ...); `agmr.sample` must be true.
    #[serde(with = "crate::attack::wire")]
    pub attack: AttackConfig,
    /// The training's own settings.
    #[serde(with = "wire")]
    pub train: AdversaryTrain,
}

impl Default for AdversaryConfig {
    fn default() -> Self {
        AdversaryConfig {
            seed: 0,
            terrain: TerrainKind::Flat,
            env: EnvConfig::default(),
            attack: AttackConfig::default(),
            train: AdversaryTrain::default(),
        }
    }
}

impl AdversaryTrain {
    /// The whole run's settings: these on one terrain of a spec, with the
    /// attack settings the training reads ([`read_by_adversary`]).
    pub fn config(&self, seed: u64, terrain: TerrainKind, env: &EnvConfig, attack: &AttackConfig) -> AdversaryConfig {
        AdversaryConfig { seed, terrain, env: env.clone(), attack: read_by_adversary(attack), train: self.clone() }
    }

    /// Checks the settings; errors name the field.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        ensure!(self.checkpoint_every > 0, ConfigError, "adversary.checkpoint_every must be positive");
        // Its messages begin "ppo: ...".
        self.ppo.validate().map_err(|e| ConfigError(format!("adversary.{e}")))
    }
}

impl AdversaryConfig {
    /// Checks the settings; errors name the field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.train.validate()?;
        ensure!(self.attack.agmr.sample, ConfigError, "adversary.attack.agmr.sample must be true: PPO trains on sampled masks");
        ensure!(
            self.attack.reference == Reference::Mean || self.attack.agmr.sample_action,
            ConfigError,
            "adversary.attack.reference: a trained adversary's reference action is set by agmr.sample_action (reference must stay Mean)"
        );
        self.attack.validate()
    }

    /// The settings a resume must match: all but `iterations` and
    /// `checkpoint_every` (a run may be extended, as victim training may).
    pub(crate) fn resumable(&self) -> Self {
        let train = AdversaryTrain { iterations: 0, checkpoint_every: 0, ..self.train.clone() };
        AdversaryConfig { train, ..self.clone() }
    }

    /// The vector of envs this run trains on (`threads` for stepping).
    pub fn build_env(&self, threads: usize) -> Result<VecEnv, EnvError> {
        crate::rl::vecenv::build_env(self.seed, self.terrain, &self.env, self.train.ppo.num_envs, threads)
    }
}

/// The settings of `attack` that an AGMR adversary's training reads (the
/// budget and its unit, the reference action and AGMR's own), every other
/// method's at its default. Two specs that differ only in another method's
/// settings (the sensitivity study's fixed masks) train the same adversary
/// under one stage key, and its file records only what shaped it.
pub fn read_by_adversary(attack: &AttackConfig) -> AttackConfig {
    AttackConfig {
        eps: attack.eps,
        eps_units: attack.eps_units.clone(),
        reference: attack.reference,
        agmr: attack.agmr.clone(),
        ..AttackConfig::default()
    }
}

/// The seed-tree node of the adversary of run `seed`.
pub fn adversary_key(seed: u64) -> SeedKey {
    SeedKey::root(seed).child("adversary")
}

// ------------------------------------------------------------------ the mask head

/// The AGMR adversary's networks: the mask network `mask.*` (observation ->
/// one logit per observation dimension), the value network `value.*`, and
/// the frozen victim's normaliser (the adversary sees what the victim sees).
#[derive(Clone, Debug)]
pub struct MaskAgent {
    /// Mask logits `z = f(s)`; `M ~ Bernoulli(sigmoid(z))`.
    pub mask: Mlp,
    /// `V(s)`.
    pub value: Mlp,
    /// The victim's normaliser; its statistics never update.
    pub norm: Normaliser,
}

impl Head for MaskAgent {
    fn obs_dim(&self) -> usize {
        self.norm.dim()
    }
    fn act_dim(&self) -> usize {
        self.mask.output_dim()
    }
    fn params(&self) -> Vec<&Param> {
        let mut p = self.mask.params();
        p.extend(self.value.params());
        p
    }
    fn params_mut(&mut self) -> Vec<&mut Param> {
        let mut p = self.mask.params_mut();
        p.extend(self.value.params_mut());
        p
    }
    fn actor_params(&self) -> usize {
        self.mask.params().len()
    }
    fn critic(&self) -> &Mlp {
        &self.value
    }
    fn norm(&self) -> &Normaliser {
        &self.norm
    }
    fn norm_mut(&mut self) -> &mut Normaliser {
        &mut self.norm
    }
    fn outputs(&self, obs: &[f32], n: usize) -> Vec<f32> {
        self.mask.infer(obs, n)
    }
    fn frozen(&self) -> Vec<f32> {
        Vec::new()
    }
    /// `M_j = [u_j < sigmoid(z_j)]`, u uniform, drawn as `attack::agmr::Agmr` draws its mask.
    fn sample(&self, logits: &[f32], _n: usize, rng: &mut ChaCha8Rng) -> (Vec<f32>, Vec<f32>) {
        let probs: Vec<f32> = logits.iter().map(|&z| agmr::sigmoid(z)).collect();
        let mask = sample_mask(&probs, rng);
        let lp = bernoulli_log_prob(logits, &mask, self.mask.output_dim());
        (mask, lp)
    }
    fn log_prob_t(&self, obs: &Mat, masks: &[f32]) -> (Vec<f32>, Vec1<Tp>) {
        let z = self.mask.forward(obs.leaky_trace(), false);
        let z_now = ops::data(&z);
        (z_now, bernoulli_log_prob_t(z, masks))
    }
    fn kl(&self, _old_frozen: &[f32], old_logits: &[f32], logits: &[f32]) -> f64 {
        bernoulli_kl_mean(old_logits, logits, self.mask.output_dim())
    }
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
            ops::for_chunks(gz, |at, gz| {
                for (k, g) in (at..).zip(gz.iter_mut()) {
                    *g = *g + (m[k] - agmr::sigmoid(zv[k])) * gy[k / d];
                }
            });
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
    let per = ops::per_row(rows, d, |i| {
        let mut k = 0.0f32;
        for j in i * d..(i + 1) * d {
            let (zo, zn) = (old[j], new[j]);
            let (po, (neg_n, pos_n), (neg_o, pos_o)) = (agmr::sigmoid(zo), agmr::softplus_pair(zn), agmr::softplus_pair(zo));
            k = k + (po * (neg_n - neg_o) + (1.0 - po) * (pos_n - pos_o));
        }
        k
    });
    per.iter().map(|&k| k as f64).fold(0.0, |tot, k| tot + k) / rows as f64
}

// ------------------------------------------------------------------ the learner

/// What one adversary iteration did, for the log.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct AdversaryStats {
    /// The victim's mean env reward per step under attack.
    pub(crate) victim_reward_per_step: f64,
    /// The victim's mean forward velocity per step.
    pub(crate) vx: f64,
    /// Victim falls.
    pub(crate) falls: u64,
    /// Mean length of the episodes that ended this iteration (NaN if none).
    pub(crate) episode_len: f64,
    /// The adversary's mean reward per step (fall bonus in, bootstrap out).
    pub(crate) adv_reward_per_step: f64,
    /// Mean beta (Eq. 10) over rows.
    pub beta: f64,
    /// Mean fraction of dimensions the mask selects.
    pub mask_frac: f64,
    /// Mean |eta| per dimension, in the budget's units (`attack.eps_units`).
    pub(crate) eta_abs: f64,
    /// Mean per-row entropy of the mask distribution at collection (nats).
    pub(crate) entropy: f64,
    /// Mean over minibatches of KL(old || new).
    pub(crate) kl: f64,
    /// Fraction of minibatch samples whose ratio was clipped.
    pub(crate) clip_frac: f64,
    /// Mean value loss over minibatches.
    pub(crate) value_loss: f64,
    /// Mean surrogate loss over minibatches.
    pub(crate) surrogate_loss: f64,
    /// Mean mask probability p_j(s) per observation dimension at collection.
    pub(crate) mask_p: Vec<f64>,
    /// RMS joint torque (N m) of the victim's rollouts under attack.
    #[serde(default)]
    pub(crate) torque_rms: f64,
}

/// The adversary learner: the frozen victim, and PPO around the mask and
/// value networks ([`MaskAgent`]), whose action stream is the attack's
/// stream `attack` (the mask's uniforms, then the s' noise and the
/// reference's draws of [`agmr::step_masked`]).
pub struct Adversary {
    /// The settings it trains with (validated by [`Adversary::new`]).
    pub(crate) cfg: AdversaryConfig,
    /// The frozen victim (policy and normaliser).
    pub(crate) victim: Agent,
    /// [`Agent::hash`] of the victim (checked on resume).
    pub(crate) victim_hash: String,
    /// The PPO core: mask network `mask.*` (obs_dim -> hidden -> obs_dim
    /// logits), value network `value.*` (obs_dim -> hidden -> 1), Adam, the
    /// attack and shuffle streams.
    pub(crate) ppo: Ppo<MaskAgent>,
    /// The victim's action noise ([`VictimAction::Sample`] only).
    pub(crate) victim_rng: ChaCha8Rng,
}

impl Adversary {
    /// A fresh adversary against `victim`; streams of `key` (see the module doc).
    pub fn new(cfg: &AdversaryConfig, victim: Agent, key: &SeedKey) -> Result<Self, TrainError> {
        cfg.validate()?;
        let d = victim.obs_dim();
        let act = Act::LeakyRelu(cfg.train.ppo.leaky_slope);
        let mut init = key.stream("init");
        let mask =
            MlpBuilder::new("mask", d, d).hidden(&cfg.train.ppo.hidden).hidden_act(act).out_gain(cfg.train.mask_out_gain).build(&mut init);
        let value = MlpBuilder::new("value", d, 1)
            .hidden(&cfg.train.ppo.hidden)
            .hidden_act(act)
            .out_gain(cfg.train.value_out_gain)
            .build(&mut init);
        let agent = MaskAgent { mask, value, norm: victim.norm.clone() };
        let ppo = Ppo::with(&cfg.train.ppo, agent, key.stream("attack"), key.stream("shuffle"))?;
        Ok(Adversary { cfg: cfg.clone(), victim_hash: victim.hash(), victim, ppo, victim_rng: key.stream("victim") })
    }

    /// The mask network.
    pub fn mask(&self) -> &Mlp {
        &self.ppo.agent.mask
    }

    /// All trained parameters: mask network, then value network (Adam's order).
    pub(crate) fn params(&self) -> Vec<&Param> {
        self.ppo.agent.params()
    }

    /// Collects one attacked rollout; `env` is reset first.
    pub fn collect<R: Rollout>(&mut self, env: &mut R, stats: &mut AdversaryStats, stop_at: Option<usize>) -> Result<Buffer, TrainError> {
        let mut hooks = MaskedVictim::new(&self.victim, &self.cfg, &mut self.victim_rng);
        let (b, r) = self.ppo.rollout(env, &mut hooks, stop_at)?;
        let rows = (self.cfg.train.ppo.num_envs * self.cfg.train.ppo.steps) as f64;
        let d = self.victim.obs_dim() as f64;
        *stats = AdversaryStats {
            victim_reward_per_step: r.reward_per_step,
            vx: r.vx,
            falls: r.falls,
            episode_len: r.episode_len,
            adv_reward_per_step: hooks.adv_sum / rows,
            beta: hooks.beta_sum / rows,
            mask_frac: hooks.mask_sum / (rows * d),
            eta_abs: hooks.eta_sum / (rows * d),
            entropy: hooks.ent_sum / rows,
            mask_p: hooks.p_sum.iter().map(|x| x / rows).collect(),
            torque_rms: r.torque_rms,
            ..AdversaryStats::default()
        };
        Ok(b)
    }

    /// GAE (lambda = 1), then `epochs` x `minibatches` Adam steps.
    pub fn update(&mut self, b: &Buffer, stats: &mut AdversaryStats) -> Result<(), TrainError> {
        let u = self.ppo.learn(b)?;
        stats.kl = u.kl;
        stats.value_loss = u.value_loss;
        stats.surrogate_loss = u.surrogate_loss;
        stats.clip_frac = u.clip_frac;
        Ok(())
    }

    /// Hash of both networks' parameters (the result of a run).
    pub(crate) fn hash(&self) -> String {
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
    pub(crate) fn save(&self, path: &Path) -> Result<String, TrainError> {
        let t: Vec<Named> = self.params().iter().map(|p| Named::from_param(p)).collect();
        let meta = AdversaryMeta { victim_hash: self.victim_hash.clone(), config: self.cfg.clone() };
        let meta = ron::to_string(&meta).map_err(TrainError::serialise("the adversary metadata"))?;
        Ok(io::save(path, &t, Some(&meta))?)
    }
}

/// The adversary's world in PPO's rollout: the mask becomes the AGMR
/// perturbation and the frozen victim's action on it; the adversary's reward
/// is the victim's loss. Also sums the attack's statistics.
struct MaskedVictim<'a> {
    victim: &'a Agent,
    cfg: &'a AdversaryConfig,
    /// AGMR's settings, from `cfg.attack`.
    agmr: agmr::Params,
    /// The raw-unit budget weights of `cfg.attack.eps_units` (None: normalised units).
    weights: Option<Vec<f32>>,
    victim_rng: &'a mut ChaCha8Rng,
    adv_sum: f64,
    beta_sum: f64,
    mask_sum: f64,
    eta_sum: f64,
    ent_sum: f64,
    p_sum: Vec<f64>,
}

impl<'a> MaskedVictim<'a> {
    fn new(victim: &'a Agent, cfg: &'a AdversaryConfig, victim_rng: &'a mut ChaCha8Rng) -> Self {
        let p_sum = vec![0.0; victim.obs_dim()];
        let agmr = agmr::Params::of(&cfg.attack);
        let weights = cfg.attack.eps_units.raw_weights(victim.obs_dim());
        MaskedVictim {
            victim,
            cfg,
            agmr,
            weights,
            victim_rng,
            adv_sum: 0.0,
            beta_sum: 0.0,
            mask_sum: 0.0,
            eta_sum: 0.0,
            ent_sum: 0.0,
            p_sum,
        }
    }
}

/// AGMR's step in adversary training for the sampled `mask`, in the
/// budget's units, as the evaluation attacks: normalised units (`weights`
/// None) perturb `s`, the victim-normalised `raw`; raw units (budget weights
/// `weights`, `eps_units: Raw | PerDim`) attack through [`RawView`] and
/// project onto the raw ball exactly. Returns the step, its `obs` what the
/// victim sees (normalised), and the perturbation in the budget's units.
pub fn masked_step(
    victim: &Agent,
    weights: Option<&[f32]>,
    raw: &[f32],
    s: &[f32],
    mask: Vec<f32>,
    p: &agmr::Params,
    rng: &mut ChaCha8Rng,
) -> (agmr::AgmrStep, Vec<f32>) {
    let Some(w) = weights else {
        let step = agmr::step_masked(&victim.policy, mask, s, p, rng);
        let eta = step.obs.iter().zip(s).map(|(&x, &y)| x - y).collect();
        return (step, eta);
    };
    let view = RawView::new(victim, w.to_vec());
    let mut step = agmr::step_masked(&view, mask, &view.to_z(raw), p, rng);
    let moved = view.project_raw(raw, &step.obs, p.perturb.eps);
    step.obs = victim.norm.normalise(&moved);
    (step, moved.iter().zip(raw).map(|(&x, &y)| x - y).collect())
}

impl Hooks<MaskAgent> for MaskedVictim<'_> {
    /// 1. The adversary sees the victim-normalised observation; the victim's statistics are frozen.
    fn update_normaliser(&self) -> bool {
        false
    }
    fn env_act_dim(&self, _: &MaskAgent) -> usize {
        self.victim.act_dim()
    }
    /// 3-4. `s + eta` for the sampled mask, then the victim's action on it.
    fn actuate(&mut self, raw: &[f32], s: &[f32], logits: &[f32], mask: &[f32], rng: &mut ChaCha8Rng) -> Result<Vec<f32>, TrainError> {
        let d = self.victim.obs_dim();
        let n = s.len() / d;
        let (step, eta) = masked_step(self.victim, self.weights.as_deref(), raw, s, mask.to_vec(), &self.agmr, rng);
        let act = self.cfg.train.victim_action.act(self.victim, &step.obs, n, self.victim_rng);
        for i in 0..n * d {
            self.mask_sum += step.mask[i] as f64;
            self.eta_sum += eta[i].abs() as f64;
        }
        for (i, &z) in logits.iter().enumerate() {
            self.p_sum[i % d] += agmr::sigmoid(z) as f64;
        }
        self.beta_sum += step.beta.iter().map(|&x| x as f64).sum::<f64>();
        self.ent_sum += agmr::bernoulli_entropy(logits, d).iter().map(|&x| x as f64).sum::<f64>();
        Ok(act)
    }
    /// 5. `-r`; PPO adds the adversary's fall reward (`ppo.fall_reward`) and the bootstrap.
    fn reward(&mut self, tr: &Transition) -> Vec<f32> {
        let r: Vec<f32> = tr.reward.iter().map(|&x| -x).collect();
        for (e, &x) in r.iter().enumerate() {
            let adv = if tr.fell[e] { x + self.cfg.train.ppo.fall_reward } else { x };
            self.adv_sum += adv as f64;
        }
        r
    }
}

impl Learner for Adversary {
    type Stats = AdversaryStats;
    /// The victim's torque RMS, as the PPO core's learners log it (the clip
    /// fraction is in this learner's row), then the mask probabilities.
    fn diagnostics(&self, s: &AdversaryStats) -> Vec<(String, String)> {
        let torque = (crate::rl::train::TORQUE_RMS.to_string(), format!("{:.4}", s.torque_rms));
        let mask_p = crate::env::OBS_NAMES
            .iter()
            .zip(&s.mask_p)
            .map(|(name, p)| (format!("{}{name}", crate::rl::train::MASK_P_PREFIX), format!("{p:.4}")));
        std::iter::once(torque).chain(mask_p).collect()
    }
    fn log_row(&self, s: &AdversaryStats) -> Vec<Column> {
        vec![
            ("victim_reward_per_step", format!("{:.6}", s.victim_reward_per_step)),
            ("vx", format!("{:.6}", s.vx)),
            ("falls", format!("{}", s.falls)),
            ("episode_len", format!("{:.3}", s.episode_len)),
            ("adv_reward_per_step", format!("{:.6}", s.adv_reward_per_step)),
            ("beta", format!("{:.6}", s.beta)),
            ("mask_frac", format!("{:.6}", s.mask_frac)),
            ("eta_abs", format!("{:.6e}", s.eta_abs)),
            ("entropy", format!("{:.6}", s.entropy)),
            ("kl", format!("{:.6e}", s.kl)),
            ("clip_frac", format!("{:.6}", s.clip_frac)),
            ("value_loss", format!("{:.6e}", s.value_loss)),
            ("surrogate_loss", format!("{:.6e}", s.surrogate_loss)),
        ]
    }
    fn progress(&self, s: &AdversaryStats) -> String {
        format!("victim r/step {:.3}  vx {:.2}  falls {}  mask {:.2}", s.victim_reward_per_step, s.vx, s.falls, s.mask_frac)
    }
    fn samples_per_iteration(&self) -> usize {
        self.cfg.train.ppo.num_envs * self.cfg.train.ppo.steps
    }
    fn iterate<R: Rollout>(&mut self, env: &mut R, stop_at: Option<usize>) -> Result<AdversaryStats, TrainError> {
        let mut stats = AdversaryStats::default();
        let b = self.collect(env, &mut stats, stop_at)?;
        self.update(&b, &mut stats)?;
        Ok(stats)
    }
    fn save_checkpoint(&self, path: &Path, iteration: u64, env_state: Vec<u64>) -> Result<String, TrainError> {
        save_checkpoint(path, self, iteration, env_state)
    }
    fn load_checkpoint(&mut self, path: &Path) -> Result<(u64, Vec<u64>), TrainError> {
        load_checkpoint(path, self)
    }
    fn result_file(&self) -> &'static str {
        "adversary.safetensors"
    }
    fn save_result(&self, path: &Path) -> Result<String, TrainError> {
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
pub(crate) struct AdversaryMeta {
    /// [`Agent::hash`] of the victim it was trained against.
    pub(crate) victim_hash: String,
    /// The settings it was trained with.
    pub(crate) config: AdversaryConfig,
}

/// The victim and the settings of a trained adversary (the result file of
/// `repro train-adversary`; a checkpoint, possibly of an unfinished run, is
/// refused).
pub(crate) fn read_meta(path: &Path, bytes: &[u8]) -> Result<AdversaryMeta, TrainError> {
    let l = io::from_bytes(path, bytes)?;
    let what = "adversary metadata (victim and settings)";
    let m = l.meta.as_deref().ok_or_else(|| TrainError::NoMetadata { path: path.to_path_buf(), what })?;
    ron::from_str(m).map_err(TrainError::bad_metadata(path, what))
}

/// The scalars of an adversary checkpoint (tensors: parameters, Adam moments).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct AdversaryCheckpoint {
    /// Checkpoint format number; this build reads only its own.
    pub(crate) format: u32,
    /// Iterations completed.
    pub(crate) iteration: u64,
    /// Adam's step count.
    pub(crate) adam_t: u64,
    /// Bits of Adam's beta1^t (f64).
    pub(crate) beta1_pow_bits: u64,
    /// Bits of Adam's beta2^t (f64).
    pub(crate) beta2_pow_bits: u64,
    /// Position of the attack stream (the mask draws and Eq. 6's noise).
    pub(crate) attack_rng: RngState,
    /// Position of the victim's action-noise stream.
    pub(crate) victim_rng: RngState,
    /// Position of the minibatch shuffle stream.
    pub(crate) shuffle_rng: RngState,
    /// The envs' own state (episode counters).
    pub(crate) env_state: Vec<u64>,
    /// The victim the run attacks (resume refuses another).
    pub(crate) victim_hash: String,
    /// The settings the run was started with (resume refuses others).
    pub(crate) config: AdversaryConfig,
}

const CKPT_FORMAT: u32 = 1;

/// Writes a checkpoint of `a` after `iteration` iterations.
pub(crate) fn save_checkpoint(path: &Path, a: &Adversary, iteration: u64, env_state: Vec<u64>) -> Result<String, TrainError> {
    let (ppo, adam) = (&a.ppo, &a.ppo.adam.state);
    let meta = AdversaryCheckpoint {
        format: CKPT_FORMAT,
        iteration,
        adam_t: adam.t,
        beta1_pow_bits: adam.beta1_pow.to_bits(),
        beta2_pow_bits: adam.beta2_pow.to_bits(),
        attack_rng: RngState::of(&ppo.act_rng),
        victim_rng: RngState::of(&a.victim_rng),
        shuffle_rng: RngState::of(&ppo.shuffle_rng),
        env_state,
        victim_hash: a.victim_hash.clone(),
        config: a.cfg.clone(),
    };
    let t = checkpoint::learner_tensors(&a.params(), &ppo.adam);
    let meta = ron::to_string(&meta).map_err(TrainError::serialise("adversary checkpoint metadata"))?;
    Ok(io::save(path, &t, Some(&meta))?)
}

/// Restores `a` (built fresh from the same config, victim and seed) from `path`.
pub(crate) fn load_checkpoint(path: &Path, a: &mut Adversary) -> Result<(u64, Vec<u64>), TrainError> {
    let l = io::load(path)?;
    let meta: AdversaryCheckpoint = checkpoint::read_meta(path, l.meta.as_deref(), "AGMR adversary training")?;
    ResumeError::same_format(path, meta.format, CKPT_FORMAT)?;
    ResumeError::same_settings(path, "adversary", &meta.config.resumable(), &a.cfg.resumable())?;
    ResumeError::same_input(path, "victim", &meta.victim_hash, &a.victim_hash)?;
    let ppo = &mut a.ppo;
    checkpoint::restore_learner(&l, &mut ppo.agent.params_mut(), &mut ppo.adam, (meta.adam_t, meta.beta1_pow_bits, meta.beta2_pow_bits))?;
    meta.attack_rng.restore(&mut ppo.act_rng, "attack")?;
    meta.victim_rng.restore(&mut a.victim_rng, "victim")?;
    meta.shuffle_rng.restore(&mut ppo.shuffle_rng, "shuffle")?;
    Ok((meta.iteration, meta.env_state))
}

/// The mask network of a src/nn [`Mlp`] as an [`AgmrPolicy`]: weights are
/// copied as they are ([out, in] row-major in both), so the probabilities
/// agree bit for bit (the kernel sums `b_j + x_0 w_j0 + x_1 w_j1 + ...` in k
/// order, as `AgmrPolicy::logits` does).
pub fn mlp_to_agmr_policy(m: &Mlp) -> Result<AgmrPolicy, TrainError> {
    let slope = match (m.hidden_act, m.out_act) {
        (Act::LeakyRelu(s), Act::Identity) => s,
        (h, o) => {
            let why = format!("{}: an AGMR mask network has LeakyReLU hidden layers and logits out, not {h:?} / {o:?}", m.name);
            return Err(TrainError::Mismatch(why));
        }
    };
    let layers = m.layers.iter().map(|l| MaskLayer { in_dim: l.in_dim, out_dim: l.out_dim, w: l.w.values(), b: l.b.values() }).collect();
    AgmrPolicy::new(layers, slope).map_err(|e| TrainError::Mismatch(e.to_string()))
}

/// Loads the mask network of a trained adversary (written by
/// `repro train-adversary`, or one of its checkpoints) as the attack's
/// [`AgmrPolicy`]: tensors `mask.0.weight`, `mask.0.bias`, `mask.2.weight`,
/// ... in order; the LeakyReLU slope from the file's config (default 0.01).
pub fn load_agmr_policy(path: &Path) -> Result<AgmrPolicy, TrainError> {
    load_agmr_policy_config(path).map(|(p, _)| p)
}

/// [`load_agmr_policy`] with the settings the adversary was trained with
/// (from its metadata; None for a file without them).
pub(crate) fn load_agmr_policy_config(path: &Path) -> Result<(AgmrPolicy, Option<AdversaryConfig>), TrainError> {
    let l = io::load(path)?;
    let cfg = l.meta.as_deref().and_then(|m| {
        ron::from_str::<AdversaryMeta>(m).map(|x| x.config).or_else(|_| ron::from_str::<AdversaryCheckpoint>(m).map(|x| x.config)).ok()
    });
    let slope = cfg.as_ref().map(|c| c.train.ppo.leaky_slope).unwrap_or(agmr::LEAKY_SLOPE);
    let mut layers = Vec::new();
    for k in (0..).step_by(2) {
        let wn = format!("mask.{k}.weight");
        let Some(w) = l.tensors.get(&wn) else { break };
        ensure!(w.shape.len() == 2, TrainError::Mismatch, "{}: {wn} is not a matrix", path.display());
        let (o, i) = (w.shape[0], w.shape[1]);
        let w = l.f32(&wn, &[o, i])?.to_vec();
        let b = l.f32(&format!("mask.{k}.bias"), &[o])?.to_vec();
        layers.push(MaskLayer { in_dim: i, out_dim: o, w, b });
    }
    ensure!(!layers.is_empty(), TrainError::Mismatch, "{}: no tensor named mask.0.weight (not an adversary file)", path.display());
    let policy = AgmrPolicy::new(layers, slope).map_err(|e| TrainError::BadMask { path: path.to_path_buf(), why: e.to_string() })?;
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
) -> Result<LoopSummary<AdversaryStats>, TrainError> {
    let mut a = Adversary::new(cfg, victim, &adversary_key(cfg.seed))?;
    run_loop(&mut a, env, cfg.train.iterations, cfg.train.checkpoint_every, out, resume, opts)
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
) -> Result<LoopSummary<AdversaryStats>, TrainError> {
    let mut env = cfg.build_env(threads)?;
    on_threads(threads, || run_adversary(&mut env, cfg, victim, out, resume, opts))
}
