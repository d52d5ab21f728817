//! Training the robust Sarsa attack's Q function (SA-PPO's "RS" attack:
//! Zhang et al., NeurIPS 2020, arXiv:2003.08938, appendix on the robust
//! Sarsa attack). Read top to bottom: the config, the frozen victim's
//! rollout, the TD update with its robustness term, the learner with its
//! checkpoints and files, and the entry point behind `repro train-sarsa`.
//! The evaluation attack is `attack::sarsa`.
//!
//! The attack needs a value of the victim's own behaviour that is a function
//! of the action: `Q(s, a)`, the victim's return after taking `a` at `s` and
//! then following its policy. The victim's critic `V(s)` has no action
//! input, so the attack learns Q by on-policy TD (Sarsa) from rollouts of
//! the frozen victim, with a term that makes Q smooth in the action (so its
//! gradient in `a` means something away from the sampled actions).
//!
//! Per iteration (every env reset at its start):
//! 1. rollout: `s` = the victim-normalised observation (its statistics
//!    frozen); the victim SAMPLES its action `a ~ N(mu(s), std)` (stream
//!    `action`; SA-PPO collects with the stochastic policy), the env steps;
//!    the transition's target input is the next row's `(s', a')`; at a
//!    time-limit end `(s_T, mu(s_T))` at the terminal observation; a fall
//!    ends the return (the victim's `fall_reward` added, no bootstrap); after
//!    the last step the action at the last observation is drawn too;
//! 2. update: `epochs` x `minibatches` shuffled minibatches (stream
//!    `shuffle`), one Adam step each, on
//!    `SmoothL1(Q(s, a), r + gamma * Q(s', a'))` (the target from the
//!    current Q, detached, as SA-PPO's) `+ reg * mean((Q(s, a + delta) - Q(s, a))^2)`.
//!
//! The robustness term is SA-PPO's `max(ub - q, q - lb)^2` over the action
//! box `|delta_j| <= reg_eps * std_j`, with the bounds there from CROWN-IBP;
//! here `delta` is one FGSM step to the box's corner along `sign(dQ/da)`
//! (held fixed in the update), a first-order stand-in for the bound (our
//! choice; docs/choices.md, "Robust Sarsa training"). Each transition's target is its own
//! successor; SA-PPO pairs each row of a SHUFFLED minibatch with the row
//! after it, which is not its successor, and that is not copied.
//!
//! Seed tree of a run with master seed `s`: terrain `root(s)/terrain`, envs
//! `root(s)/env`, learner `root(s)/sarsa` with streams `init` (Q), `action`
//! (the victim's draws) and `shuffle`.

use crate::attack::sarsa::q_input;
use crate::attack::sign;
use crate::env::EnvError;
use crate::env::{EnvConfig, VecEnv};
use crate::error::{ensure, ConfigError};
use crate::nn::adam::Adam;
use crate::nn::io::{self, Named};
use crate::nn::mlp::{Act, Mlp, MlpBuilder};
use crate::nn::{dev, ops, Mat, Vec1};
use crate::rl::checkpoint::{self, ResumeError, RngState};
use crate::rl::head::Head;
use crate::rl::ppo::Agent;
use crate::rl::train::{on_threads, run_loop, Column, Learner, LoopSummary, RunOpts};
use crate::rl::Rollout;
use crate::rl::TrainError;
use crate::seed::SeedKey;
use crate::terrain::TerrainKind;
use dfdx::prelude::*;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// What a Q network file holds, in errors.
const Q_NETWORK: &str = "a robust Sarsa Q network";

// ------------------------------------------------------------------ config

/// The training of the Q function: the spec's `sarsa` section as it is.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SarsaTrain {
    /// Iterations (as the AGMR adversary's: 2000).
    pub iterations: u64,
    /// Checkpoint every this many iterations (and after the last).
    pub checkpoint_every: u64,
    /// Parallel envs and steps per env per iteration.
    pub num_envs: usize,
    /// Steps per env per iteration (see `num_envs`).
    pub steps: usize,
    /// Passes over an iteration's samples, and minibatches per pass.
    pub(crate) epochs: usize,
    /// Minibatches per pass (see `epochs`).
    pub(crate) minibatches: usize,
    /// Adam's learning rate (fixed).
    pub lr: f64,
    /// Discount of the victim's return (the victim's training gamma).
    pub gamma: f32,
    /// Reward of a fall (the victim's), at the transition that falls.
    pub(crate) fall_reward: f32,
    /// Weight of the robustness term (SA-PPO's `sarsa_reg`).
    pub reg: f32,
    /// Half-width of the action box of the robustness term, in units of the
    /// victim's action std (SA-PPO's `sarsa_eps`).
    pub reg_eps: f32,
    /// Q's hidden widths and LeakyReLU slope.
    pub(crate) hidden: Vec<usize>,
    /// Negative slope of Q's hidden LeakyReLUs (see `hidden`).
    pub(crate) leaky_slope: f32,
}

impl Default for SarsaTrain {
    fn default() -> Self {
        SarsaTrain {
            iterations: 2000,
            checkpoint_every: 10,
            num_envs: 100,
            steps: 400,
            epochs: 4,
            minibatches: 4,
            lr: 3e-4,
            gamma: 0.998,
            fall_reward: -10.0,
            reg: 1.0,
            reg_eps: 0.1,
            hidden: vec![64, 64, 64],
            leaky_slope: 0.01,
        }
    }
}

/// Every setting of a robust Sarsa training run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SarsaConfig {
    /// Master seed of the run (terrain, envs and the learner's streams).
    pub seed: u64,
    /// Terrain the victim walks on.
    pub terrain: TerrainKind,
    /// Environment settings (as the victim's training).
    pub env: EnvConfig,
    /// The learner's settings.
    pub train: SarsaTrain,
}

impl Default for SarsaConfig {
    fn default() -> Self {
        SarsaConfig { seed: 0, terrain: TerrainKind::Flat, env: EnvConfig::default(), train: SarsaTrain::default() }
    }
}

impl SarsaTrain {
    /// Checks the settings; errors name the field.
    pub(crate) fn validate(&self) -> Result<(), ConfigError> {
        ensure!(self.iterations > 0, ConfigError, "sarsa.iterations must be positive");
        ensure!(self.checkpoint_every > 0, ConfigError, "sarsa.checkpoint_every must be positive");
        ensure!(self.num_envs > 0 && self.steps > 0, ConfigError, "sarsa.num_envs and sarsa.steps must be positive");
        ensure!(self.epochs > 0, ConfigError, "sarsa.epochs must be positive");
        ensure!(
            self.minibatches > 0 && self.minibatches <= self.num_envs * self.steps,
            ConfigError,
            "sarsa.minibatches must be between 1 and the {} samples of an iteration",
            self.num_envs * self.steps
        );
        ensure!(self.lr.is_finite() && self.lr > 0.0, ConfigError, "sarsa.lr must be finite and > 0, got {}", self.lr);
        ensure!(
            self.gamma.is_finite() && (0.0..=1.0).contains(&self.gamma),
            ConfigError,
            "sarsa.gamma must be in [0, 1], got {}",
            self.gamma
        );
        ensure!(self.fall_reward.is_finite(), ConfigError, "sarsa.fall_reward must be finite");
        ensure!(self.reg.is_finite() && self.reg >= 0.0, ConfigError, "sarsa.reg must be finite and >= 0, got {}", self.reg);
        ensure!(
            self.reg_eps.is_finite() && self.reg_eps >= 0.0,
            ConfigError,
            "sarsa.reg_eps must be finite and >= 0, got {}",
            self.reg_eps
        );
        ensure!(!self.hidden.is_empty() && self.hidden.iter().all(|&h| h > 0), ConfigError, "sarsa.hidden must be positive widths");
        ensure!(self.leaky_slope.is_finite(), ConfigError, "sarsa.leaky_slope must be finite");
        Ok(())
    }
}

impl SarsaConfig {
    /// The settings a resume must match: all but `iterations` and `checkpoint_every`.
    pub(crate) fn resumable(&self) -> Self {
        let mut c = self.clone();
        (c.train.iterations, c.train.checkpoint_every) = (0, 0);
        c
    }

    /// The vector of envs this run trains on (`threads` for stepping).
    pub(crate) fn build_env(&self, threads: usize) -> Result<VecEnv, EnvError> {
        crate::rl::vecenv::build_env(self.seed, self.terrain, &self.env, self.train.num_envs, threads)
    }
}

/// The seed-tree node of the learner of run `seed`.
pub(crate) fn learner_key(seed: u64) -> SeedKey {
    SeedKey::root(seed).child("sarsa")
}

/// A fresh Q network `(s, a) -> Q`: input the victim's normalised
/// observation and then its action, one output.
fn q_net(t: &SarsaTrain, obs_dim: usize, act_dim: usize, rng: &mut ChaCha8Rng) -> Mlp {
    MlpBuilder::new("q", obs_dim + act_dim, 1).hidden(&t.hidden).hidden_act(Act::LeakyRelu(t.leaky_slope)).build(rng)
}

// ------------------------------------------------------------------ the victim's rollout

/// One iteration's transitions, row `t * num_envs + e`: the input `(s, a)`,
/// the target's input `(s', a')`, whether the target bootstraps from it, and
/// the reward (the fall reward included).
#[derive(Default)]
struct Batch {
    x: Vec<f32>,
    next: Vec<f32>,
    cont: Vec<f32>,
    reward: Vec<f32>,
}

/// The victim's side of a rollout's statistics.
#[derive(Default)]
struct Walk {
    reward_sum: f64,
    vx_sum: f64,
    falls: u64,
    torque: crate::rl::TorqueRms,
}

// ------------------------------------------------------------------ the learner

/// What one iteration did: the victim's walk and the TD fit.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct SarsaStats {
    /// The victim's mean env reward per step, mean forward velocity and falls.
    pub(crate) reward_per_step: f64,
    /// The victim's mean forward velocity per step (m/s).
    pub(crate) vx: f64,
    /// The victim's episodes ended by a fall.
    pub(crate) falls: u64,
    /// Mean over minibatches of the SmoothL1 TD loss and of the robustness term (before `reg`).
    pub(crate) td_loss: f64,
    /// Mean over minibatches of the robustness term, before `reg` (see `td_loss`).
    pub(crate) reg_loss: f64,
    /// Mean Q of the iteration's sampled pairs, before the update.
    pub(crate) q_mean: f64,
    /// RMS joint torque (N m) of the victim's rollout.
    #[serde(default)]
    pub(crate) torque_rms: f64,
}

/// The robust Sarsa learner: Q, its optimiser and streams, and the frozen victim.
pub(crate) struct SarsaLearner {
    /// The run's settings (validated by [`SarsaLearner::new`]).
    pub(crate) cfg: SarsaConfig,
    /// The Q network being fitted: victim-normalised observation and action in, one value out.
    pub(crate) q: Mlp,
    /// Q's optimiser and its moments.
    pub(crate) adam: Adam,
    /// The frozen victim, whose behaviour Q describes.
    pub(crate) victim: Agent,
    /// [`Agent::hash`] of the victim (checked on resume).
    pub(crate) victim_hash: String,
    act_rng: ChaCha8Rng,
    shuffle_rng: ChaCha8Rng,
}

/// The metadata of a result file: the victim it was fitted to and the settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct SarsaMeta {
    /// [`Agent::hash`] of the victim.
    pub(crate) victim_hash: String,
    /// The settings Q was trained with.
    pub(crate) config: SarsaConfig,
}

/// The metadata of a checkpoint: [`SarsaMeta`] and the learner's state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct SarsaCheckpoint {
    /// Checkpoint format number; this build reads only its own.
    pub(crate) format: u32,
    /// Iterations completed.
    pub(crate) iteration: u64,
    /// The victim and the settings (resume refuses others, but for `iterations` and `checkpoint_every`).
    pub(crate) meta: SarsaMeta,
    /// Adam's step count.
    pub(crate) adam_t: u64,
    /// Bits of Adam's beta1^t (f64).
    pub(crate) beta1_pow_bits: u64,
    /// Bits of Adam's beta2^t (f64).
    pub(crate) beta2_pow_bits: u64,
    /// Position of the victim's action stream.
    pub(crate) act_rng: RngState,
    /// Position of the minibatch shuffle stream.
    pub(crate) shuffle_rng: RngState,
    /// The envs' own state (episode counters).
    pub(crate) env_state: Vec<u64>,
}

const FORMAT: u32 = 1;

impl SarsaLearner {
    /// A fresh Q for `victim` (frozen, its normaliser included).
    pub(crate) fn new(cfg: &SarsaConfig, victim: Agent) -> Result<Self, TrainError> {
        cfg.train.validate()?;
        let key = learner_key(cfg.seed);
        let q = q_net(&cfg.train, victim.obs_dim(), victim.act_dim(), &mut key.stream("init"));
        let sizes: Vec<usize> = q.params().iter().map(|p| p.len()).collect();
        Ok(SarsaLearner {
            cfg: cfg.clone(),
            adam: Adam::new(&sizes, cfg.train.lr),
            q,
            victim_hash: victim.hash(),
            victim,
            act_rng: key.stream("action"),
            shuffle_rng: key.stream("shuffle"),
        })
    }

    fn meta(&self) -> SarsaMeta {
        SarsaMeta { victim_hash: self.victim_hash.clone(), config: self.cfg.clone() }
    }

    /// The victim's normalised observations of raw ones, and its sampled actions on them.
    fn act(&mut self, raw: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let v = &self.victim;
        let n = raw.len() / v.obs_dim();
        let s = v.norm.normalise(raw);
        let (a, _) = v.sample(&v.outputs(&s, n), n, &mut self.act_rng);
        (s, a)
    }

    /// 1. The frozen victim's rollout of `steps` steps per env.
    fn rollout<R: Rollout>(&mut self, env: &mut R, stop_at: Option<usize>) -> Result<(Batch, Walk), TrainError> {
        let t = self.cfg.train.clone();
        let (n, od, ad) = (t.num_envs, self.victim.obs_dim(), self.victim.act_dim());
        let got = (env.num_envs(), env.obs_dim(), env.act_dim());
        if got != (n, od, ad) {
            return Err(TrainError::EnvShape { got, want: (n, od, ad), expects: "the victim and sarsa expect" });
        }
        let w = od + ad;
        let (mut b, mut walk) = (Batch::default(), Walk::default());
        let (mut s, mut a) = self.act(&env.reset_all()?);
        for step in 0..t.steps {
            if stop_at == Some(step) {
                return Err(TrainError::Stopped { step });
            }
            let tr = env.step(&a)?;
            walk.torque.add(&tr);
            let (s2, a2) = self.act(&tr.obs);
            let x = q_input(&s, &a, od, ad);
            let mut next = q_input(&s2, &a2, od, ad);
            // A time-limit end: the target's input is at the terminal observation, with the mean action.
            let trunc: Vec<usize> = (0..n).filter(|&e| tr.done[e] && !tr.fell[e]).collect();
            if !trunc.is_empty() {
                let raw: Vec<f32> = trunc.iter().flat_map(|&e| tr.terminal_obs[e * od..(e + 1) * od].iter().copied()).collect();
                let st = self.victim.norm.normalise(&raw);
                let xt = q_input(&st, &self.victim.outputs(&st, trunc.len()), od, ad);
                for (i, &e) in trunc.iter().enumerate() {
                    next[e * w..(e + 1) * w].copy_from_slice(&xt[i * w..(i + 1) * w]);
                }
            }
            for e in 0..n {
                let mut r = tr.reward[e];
                if tr.fell[e] {
                    r += t.fall_reward;
                    walk.falls += 1;
                }
                b.reward.push(r);
                b.cont.push(if tr.fell[e] { 0.0 } else { 1.0 });
                walk.reward_sum += tr.reward[e] as f64;
                walk.vx_sum += tr.vx[e] as f64;
            }
            b.x.extend_from_slice(&x);
            b.next.extend_from_slice(&next);
            (s, a) = (s2, a2);
        }
        Ok((b, walk))
    }

    /// 2. The TD update with the robustness term; returns the mean TD and robustness losses.
    fn learn(&mut self, b: &Batch) -> (f64, f64) {
        let t = self.cfg.train.clone();
        let (od, ad) = (self.victim.obs_dim(), self.victim.act_dim());
        let w = od + ad;
        let rows = b.reward.len();
        let mb = rows / t.minibatches;
        // The box of the robustness term, per action dimension.
        let radius: Vec<f32> = self.victim.policy.std.values().iter().map(|&s| t.reg_eps * s).collect();
        let (mut td_sum, mut reg_sum) = (0.0f64, 0.0f64);
        let mut idx: Vec<usize> = (0..rows).collect();
        for _epoch in 0..t.epochs {
            idx.sort_unstable();
            idx.shuffle(&mut self.shuffle_rng);
            for m in 0..t.minibatches {
                let ids = &idx[m * mb..(m + 1) * mb];
                let gather =
                    |src: &[f32], k: usize| -> Vec<f32> { ids.iter().flat_map(|&i| src[i * k..(i + 1) * k].iter().copied()).collect() };
                let x = gather(&b.x, w);
                // The target from the current Q, off the tape.
                let qn = self.q.infer(&gather(&b.next, w), mb);
                let (r, cont) = (gather(&b.reward, 1), gather(&b.cont, 1));
                let y: Vec<f32> = (0..mb).map(|i| r[i] + t.gamma * (cont[i] * qn[i])).collect();
                // delta: to the box's corner along sign(dQ/da), held fixed.
                let g = self.q.input_grad(&x, mb, &vec![1.0; mb]);
                let mut x_delta = x.clone();
                for i in 0..mb {
                    for (j, &rad) in radius.iter().enumerate() {
                        let k = i * w + od + j;
                        x_delta[k] = x[k] + sign(g[k]) * rad;
                    }
                }
                let x_t: Mat = dev().tensor_from_vec(x, (mb, w));
                let x_delta_t: Mat = dev().tensor_from_vec(x_delta, (mb, w));
                let q = self.q.forward(x_t.leaky_trace(), false).reshape_like(&(mb,));
                // SmoothL1 (beta 1) of e = q - y as e * c - c^2 / 2 with c = clamp(e, -1, 1)
                // held constant: its value and its gradient (c) are SmoothL1's exactly.
                let y_t: Vec1 = dev().tensor_from_vec(y, (mb,));
                let e = q - y_t;
                let c: Vec<f32> = ops::data(&e).iter().map(|&v| v.clamp(-1.0, 1.0)).collect();
                let half_c2: Vec1 = dev().tensor_from_vec(c.iter().map(|&v| 0.5 * (v * v)).collect(), (mb,));
                let c_t: Vec1 = dev().tensor_from_vec(c, (mb,));
                let td = (e * c_t - half_c2).mean::<(), _>();
                // The robustness term, on a second pass of Q at (s, a) (a tape of its own).
                let q_again = self.q.forward(x_t.leaky_trace(), false).reshape_like(&(mb,));
                let q_delta = self.q.forward(x_delta_t.leaky_trace(), false).reshape_like(&(mb,));
                let rob = (q_delta - q_again).square().mean::<(), _>();
                let (tl, rl) = (td.as_vec()[0], rob.as_vec()[0]);
                let loss = td + rob * t.reg;
                let mut grads = loss.backward();
                let gs: Vec<Vec<f32>> = self.q.params().iter().map(|p| ops::grad_of(&mut grads, &p.t)).collect();
                self.adam.step(&mut self.q.params_mut(), &gs);
                td_sum += tl as f64;
                reg_sum += rl as f64;
            }
        }
        let count = (t.epochs * t.minibatches) as f64;
        (td_sum / count, reg_sum / count)
    }

    /// Saves Q: `q.0.weight`, `q.0.bias`, ... (PyTorch `nn.Sequential` names,
    /// weights [out, in]) with a [`SarsaMeta`] as RON metadata; [`load_q`] reads it.
    pub(crate) fn save(&self, path: &Path) -> Result<String, TrainError> {
        let t: Vec<Named> = self.q.params().iter().map(|p| Named::from_param(p)).collect();
        let meta = ron::to_string(&self.meta()).map_err(TrainError::serialise("the robust Sarsa metadata"))?;
        Ok(io::save(path, &t, Some(&meta))?)
    }
}

impl Learner for SarsaLearner {
    type Stats = SarsaStats;
    /// The victim's torque RMS, as every learner logs it (no PPO here, so no clip fraction).
    fn diagnostics(&self, s: &SarsaStats) -> Vec<(String, String)> {
        vec![(crate::rl::train::TORQUE_RMS.into(), format!("{:.4}", s.torque_rms))]
    }
    fn log_row(&self, s: &SarsaStats) -> Vec<Column> {
        vec![
            ("victim_reward_per_step", format!("{:.6}", s.reward_per_step)),
            ("vx", format!("{:.6}", s.vx)),
            ("falls", format!("{}", s.falls)),
            ("td_loss", format!("{:.6e}", s.td_loss)),
            ("reg_loss", format!("{:.6e}", s.reg_loss)),
            ("q_mean", format!("{:.6}", s.q_mean)),
        ]
    }
    fn progress(&self, s: &SarsaStats) -> String {
        format!("victim r/step {:.3}  falls {}  td {:.4}  Q {:.2}", s.reward_per_step, s.falls, s.td_loss, s.q_mean)
    }
    fn samples_per_iteration(&self) -> usize {
        self.cfg.train.num_envs * self.cfg.train.steps
    }
    fn iterate<R: Rollout>(&mut self, env: &mut R, stop_at: Option<usize>) -> Result<SarsaStats, TrainError> {
        let (b, walk) = self.rollout(env, stop_at)?;
        let rows = b.reward.len();
        let q_mean = self.q.infer(&b.x, rows).iter().map(|&v| v as f64).sum::<f64>() / rows as f64;
        let (td_loss, reg_loss) = self.learn(&b);
        Ok(SarsaStats {
            reward_per_step: walk.reward_sum / rows as f64,
            vx: walk.vx_sum / rows as f64,
            falls: walk.falls,
            td_loss,
            reg_loss,
            q_mean,
            torque_rms: walk.torque.rms(),
        })
    }
    fn save_checkpoint(&self, path: &Path, iteration: u64, env_state: Vec<u64>) -> Result<String, TrainError> {
        let meta = SarsaCheckpoint {
            format: FORMAT,
            iteration,
            meta: self.meta(),
            adam_t: self.adam.state.t,
            beta1_pow_bits: self.adam.state.beta1_pow.to_bits(),
            beta2_pow_bits: self.adam.state.beta2_pow.to_bits(),
            act_rng: RngState::of(&self.act_rng),
            shuffle_rng: RngState::of(&self.shuffle_rng),
            env_state,
        };
        let meta = ron::to_string(&meta).map_err(TrainError::serialise("the robust Sarsa checkpoint"))?;
        Ok(io::save(path, &checkpoint::learner_tensors(&self.q.params(), &self.adam), Some(&meta))?)
    }
    fn load_checkpoint(&mut self, path: &Path) -> Result<(u64, Vec<u64>), TrainError> {
        let l = io::load(path)?;
        let m: SarsaCheckpoint = checkpoint::read_meta(path, l.meta.as_deref(), "robust Sarsa")?;
        ResumeError::same_format(path, m.format, FORMAT)?;
        ResumeError::same_settings(path, "robust Sarsa", &m.meta.config.resumable(), &self.cfg.resumable())?;
        ResumeError::same_input(path, "victim", &m.meta.victim_hash, &self.victim_hash)?;
        let state = (m.adam_t, m.beta1_pow_bits, m.beta2_pow_bits);
        checkpoint::restore_learner(&l, &mut self.q.params_mut(), &mut self.adam, state)
            .map_err(TrainError::not_network(path, Q_NETWORK))?;
        m.act_rng.restore(&mut self.act_rng, "action")?;
        m.shuffle_rng.restore(&mut self.shuffle_rng, "shuffle")?;
        Ok((m.iteration, m.env_state))
    }
    fn result_file(&self) -> &'static str {
        SARSA
    }
    fn save_result(&self, path: &Path) -> Result<String, TrainError> {
        self.save(path)
    }
    fn hash(&self) -> String {
        let mut h = crate::hash::Hasher::new();
        for p in self.q.params() {
            h.bytes(p.name.as_bytes());
            h.f32s(&p.values());
        }
        h.finish()
    }
}

// ------------------------------------------------------------------ files

/// The Q network of a robust Sarsa training (its result file or one of its
/// checkpoints) and its settings: the tensors `q.0.weight`, `q.0.bias`, ...
/// mapping a normalised observation and an action to one value.
pub fn load_q(path: &Path) -> Result<(Mlp, SarsaConfig), TrainError> {
    let l = io::load(path)?;
    let not = |why: String| io::FileError::NotOfKind { path: path.to_path_buf(), expected: "a robust Sarsa file", why };
    let text = l.meta.as_deref().ok_or_else(|| not("no metadata".into()))?;
    let cfg = match ron::from_str::<SarsaMeta>(text) {
        Ok(m) => m.config,
        Err(_) => ron::from_str::<SarsaCheckpoint>(text).map_err(|e| not(e.to_string()))?.meta.config,
    };
    let width = l.tensors.get("q.0.weight").and_then(|t| t.shape.get(1).copied());
    let width = width.ok_or_else(|| io::FileError::Missing { path: path.to_path_buf(), name: "q.0.weight".into() })?;
    let mut rng = SeedKey::root(0).stream("unused");
    // Structure from the config; values from the file.
    let mut q = MlpBuilder::new("q", width, 1).hidden(&cfg.train.hidden).hidden_act(Act::LeakyRelu(cfg.train.leaky_slope)).build(&mut rng);
    l.into_params(&mut q.params_mut()).map_err(TrainError::not_network(path, Q_NETWORK))?;
    Ok((q, cfg))
}

// ------------------------------------------------------------------ entry points

/// The result file of a robust Sarsa training.
pub const SARSA: &str = crate::attack::Network::Q.file();

/// Fits Q to `victim` on `env` into `out` (log.csv, ckpt/, sarsa.safetensors);
/// with `resume`, continues from the newest checkpoint.
pub fn run_sarsa<R: Rollout>(
    env: &mut R,
    cfg: &SarsaConfig,
    victim: Agent,
    out: &Path,
    resume: bool,
    opts: &RunOpts,
) -> Result<LoopSummary<SarsaStats>, TrainError> {
    let mut s = SarsaLearner::new(cfg, victim)?;
    run_loop(&mut s, env, cfg.train.iterations, cfg.train.checkpoint_every, out, resume, opts)
}

/// `repro train-sarsa`: the envs of `cfg`, `threads` threads for them and
/// for the learner's matmuls; the bits do not depend on `threads`.
pub fn train_sarsa(
    cfg: &SarsaConfig,
    victim: Agent,
    out: &Path,
    resume: bool,
    threads: usize,
    opts: &RunOpts,
) -> Result<LoopSummary<SarsaStats>, TrainError> {
    let mut env = cfg.build_env(threads)?;
    on_threads(threads, || run_sarsa(&mut env, cfg, victim, out, resume, opts))
}
