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

use crate::env::EnvError;
use crate::error::ConfigError;
use crate::nn::io::FileError;
use checkpoint::ResumeError;
use std::path::PathBuf;

/// Why a training (of the victim, an adversary, the defence, SA-RL, PA-AD or
/// robust Sarsa) or the loading of what one wrote failed. A wrapping variant
/// keeps the error it wraps as its source, not in its own message.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    File(#[from] FileError),
    /// A checkpoint this learner refuses to resume from.
    #[error(transparent)]
    Resume(#[from] ResumeError),
    #[error(transparent)]
    Threads(#[from] rayon::ThreadPoolBuildError),
    /// A setting out of its range.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Two inputs that do not fit each other (a network and a config, an
    /// adversary and a victim), or a network file of the wrong make.
    #[error("{0}")]
    Mismatch(String),
    #[error("serialising {what}")]
    Serialise {
        what: String,
        #[source]
        source: ron::Error,
    },
    /// A file of networks without the metadata `what`.
    #[error("{}: no {what}", path.display())]
    NoMetadata { path: PathBuf, what: &'static str },
    #[error("{}: bad {what}", path.display())]
    BadMetadata {
        path: PathBuf,
        what: &'static str,
        // Boxed, as every large cause, to keep the error small to return.
        #[source]
        source: Box<ron::error::SpannedError>,
    },
    /// A file whose tensors are not the network `what` ("a robust Sarsa Q network").
    #[error("{}: not {what}", path.display())]
    NotNetwork {
        path: PathBuf,
        what: String,
        #[source]
        source: Box<FileError>,
    },
    /// An adversary file whose mask layers do not make a mask network
    /// (`why`, the attack's own words: it has no cause of its own).
    #[error("{}: bad mask network: {why}", path.display())]
    BadMask { path: PathBuf, why: String },
    /// Envs of other sizes than the learner's; `expects` names the learner.
    #[error(
        "env has {} envs x ({}, {}), {expects} {} x ({}, {})",
        got.0, got.1, got.2, want.0, want.1, want.2
    )]
    EnvShape { got: (usize, usize, usize), want: (usize, usize, usize), expects: &'static str },
    /// The kill of a test (`RunOpts::stop_at`).
    #[error("stopped at step {step} (test hook)")]
    Stopped { step: usize },
    #[error("observation hook at step {step}")]
    Observing {
        step: usize,
        #[source]
        source: Box<TrainError>,
    },
    #[error("observation hook returned {got} values, expected {want}")]
    Observed { got: usize, want: usize },
    #[error("ppo: entropy_coef is set but this policy head has no entropy")]
    NoEntropy,
    #[error("iteration {iteration}")]
    Iteration {
        iteration: u64,
        #[source]
        source: Box<TrainError>,
    },
    #[error("restoring the envs from {}", checkpoint.display())]
    RestoringEnvs {
        checkpoint: PathBuf,
        #[source]
        source: EnvError,
    },
    /// A fresh training into a folder that holds one already.
    #[error("{} already holds a run (checkpoint {}); resume it or use another folder", out.display(), checkpoint.display())]
    AlreadyRun { out: PathBuf, checkpoint: PathBuf },
    #[error("a checkpoint path without a file name")]
    NoFileName { path: PathBuf },
    /// Loading an input of a stage or a command: `what` is "victim",
    /// "adversary", "SA-RL adversary", "robust Sarsa Q", ...
    #[error("loading the {what} {}", path.display())]
    Loading {
        what: String,
        path: PathBuf,
        #[source]
        source: Box<TrainError>,
    },
}

impl TrainError {
    /// [`TrainError::Loading`] of `what` from `path`, for `map_err`.
    pub fn loading(what: impl Into<String>, path: &std::path::Path) -> impl FnOnce(TrainError) -> TrainError {
        let (what, path) = (what.into(), path.to_path_buf());
        move |e| TrainError::Loading { what, path, source: Box::new(e) }
    }

    /// [`TrainError::Serialise`] of `what`, for `map_err`.
    pub fn serialise(what: impl Into<String>) -> impl FnOnce(ron::Error) -> TrainError {
        let what = what.into();
        move |source| TrainError::Serialise { what, source }
    }
}

/// What the learner needs from a vector of environments.
pub trait Rollout {
    /// Number of environments.
    fn num_envs(&self) -> usize;
    /// Observation size per env.
    fn obs_dim(&self) -> usize;
    /// Action size per env.
    fn act_dim(&self) -> usize;
    /// Resets every env to a fresh episode; raw observations, num_envs*obs_dim.
    fn reset_all(&mut self) -> Result<Vec<f32>, EnvError>;
    /// Steps every env (actions num_envs*act_dim); ended envs auto-reset.
    fn step(&mut self, actions: &[f32]) -> Result<Transition, EnvError>;
    /// The envs' own random state (e.g. episode counters), for checkpoints.
    fn save_state(&self) -> Vec<u64>;
    /// Restores what [`Rollout::save_state`] returned.
    fn restore_state(&mut self, state: &[u64]) -> Result<(), EnvError>;
}

/// One step of all envs, in env order: the simulator's batch (a [`Rollout`]
/// other than [`crate::env::VecEnv`], such as a test env, leaves `info` empty).
pub type Transition = crate::env::StepBatch;
