//! Reinforcement learning: PPO as raisimGymTorch does it (algo/ppo/ppo.py,
//! storage.py, VectorizedEnvironment.hpp), laid out like CleanRL's
//! ppo_continuous_action.py. The learner talks to environments only through
//! [`Rollout`], so tests can use a toy env and [`vecenv`] wires in ours.

// `acc = acc + a * b` is written out on purpose: it shows the one fixed
// order of every result-bearing sum.
#![allow(clippy::assign_op_pattern)]

pub mod checkpoint;
pub mod gae;
pub mod head;
pub mod normaliser;
pub mod ppo;
pub mod train;
pub mod vecenv;

/// What the learner needs from a vector of environments.
pub trait Rollout {
    /// Number of environments.
    fn num_envs(&self) -> usize;
    /// Observation size per env.
    fn obs_dim(&self) -> usize;
    /// Action size per env.
    fn act_dim(&self) -> usize;
    /// Resets every env to a fresh episode; raw observations, num_envs*obs_dim.
    fn reset_all(&mut self) -> anyhow::Result<Vec<f32>>;
    /// Steps every env (actions num_envs*act_dim); ended envs auto-reset.
    fn step(&mut self, actions: &[f32]) -> anyhow::Result<Transition>;
    /// The envs' own random state (e.g. episode counters), for checkpoints.
    fn save_state(&self) -> Vec<u64>;
    /// Restores what [`Rollout::save_state`] returned.
    fn restore_state(&mut self, state: &[u64]) -> anyhow::Result<()>;
}

/// One step of all envs, in env order: the simulator's batch (a [`Rollout`]
/// other than [`crate::env::VecEnv`], such as a test env, leaves `info` empty).
pub type Transition = crate::env::StepBatch;
