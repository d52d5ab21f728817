//! Our environment ([`crate::env::VecEnv`]) as a [`Rollout`], and
//! `train`, the entry point behind `repro train`.
//!
//! Seed tree of a training run with master seed `s`: terrain from
//! `root(s)/terrain`, the envs from `root(s)/env`, the learner from
//! `root(s)/ppo` (streams `init`, `action`, `shuffle`).

use super::ppo::PpoConfig;
use super::train::{run_from, RunOpts, TrainSummary};
use super::TrainError;
use super::{Rollout, Transition};
use crate::env::{EnvBuilder, EnvConfig, EnvError, VecEnv, VecEnvBuilder, ACT_DIM, OBS_DIM};
use crate::seed::SeedKey;
use crate::terrain::TerrainKind;
use serde::{Deserialize, Serialize};
use std::path::Path;

impl Rollout for VecEnv {
    fn num_envs(&self) -> usize {
        self.len()
    }
    fn obs_dim(&self) -> usize {
        OBS_DIM
    }
    fn act_dim(&self) -> usize {
        ACT_DIM
    }
    fn reset_all(&mut self) -> Result<Vec<f32>, EnvError> {
        VecEnv::reset_all(self)
    }
    fn step(&mut self, actions: &[f32]) -> Result<Transition, EnvError> {
        VecEnv::step(self, actions)
    }
    // The envs' random state is their per-env episode counters (episode
    // seeds come from the seed tree); every iteration starts with reset_all.
    fn save_state(&self) -> Vec<u64> {
        self.episodes().to_vec()
    }
    fn restore_state(&mut self, state: &[u64]) -> Result<(), EnvError> {
        self.set_episodes(state)
    }
}

/// The `num_envs` envs every training stage of run `seed` steps (victim,
/// adversary, defence): terrain from `root(seed)/terrain`, envs from
/// `root(seed)/env`, `threads` for stepping.
pub(crate) fn build_env(seed: u64, terrain: TerrainKind, env: &EnvConfig, num_envs: usize, threads: usize) -> Result<VecEnv, EnvError> {
    let root = SeedKey::root(seed);
    let eb = EnvBuilder::new(terrain, &root.child("terrain")).config(env.clone());
    VecEnvBuilder::new(eb, num_envs, root.child("env")).threads(threads).build()
}

/// A victim training run: the env, the terrain and the learner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Master seed of the run.
    pub seed: u64,
    /// Terrain trained on.
    pub terrain: TerrainKind,
    /// Environment settings.
    pub env: EnvConfig,
    /// PPO iterations in total.
    pub iterations: u64,
    /// Checkpoint every this many iterations (and after the last).
    pub checkpoint_every: u64,
    /// PPO settings.
    pub ppo: PpoConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            seed: 0,
            terrain: TerrainKind::Flat,
            env: EnvConfig::default(),
            iterations: 1000,
            checkpoint_every: 10,
            ppo: PpoConfig::default(),
        }
    }
}

impl TrainConfig {
    /// The vector of envs this run trains on (`threads` for stepping).
    pub fn build_env(&self, threads: usize) -> Result<VecEnv, EnvError> {
        build_env(self.seed, self.terrain, &self.env, self.ppo.num_envs, threads)
    }
}

/// Trains a victim into `out` (log.csv, ckpt/, policy.safetensors) with
/// `threads` threads for the envs and for the learner's matmuls; the bits do
/// not depend on `threads`.
pub fn train(cfg: &TrainConfig, out: &Path, resume: bool, threads: usize, opts: &RunOpts) -> Result<TrainSummary, TrainError> {
    train_from(cfg, None, out, resume, threads, opts)
}

/// [`train`] starting from the weights and normaliser of `init` (e.g. the
/// flat victim as the start of the hill and obstacle victims).
pub fn train_from(
    cfg: &TrainConfig,
    init: Option<&super::ppo::Agent>,
    out: &Path,
    resume: bool,
    threads: usize,
    opts: &RunOpts,
) -> Result<TrainSummary, TrainError> {
    let mut env = cfg.build_env(threads)?;
    super::train::on_threads(threads, || run_from(&mut env, cfg, init, out, resume, opts))
}
