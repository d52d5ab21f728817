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
    /// The environments failed (see [`EnvError`]).
    #[error(transparent)]
    Env(#[from] EnvError),
    /// A file could not be read or written, or does not hold what it should
    /// (see [`FileError`]).
    #[error(transparent)]
    File(#[from] FileError),
    /// A checkpoint this learner refuses to resume from.
    #[error(transparent)]
    Resume(#[from] ResumeError),
    /// The thread pool could not be built.
    #[error(transparent)]
    Threads(#[from] rayon::ThreadPoolBuildError),
    /// A setting out of its range.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Two inputs that do not fit each other (a network and a config, an
    /// adversary and a victim), or a network file of the wrong make.
    #[error("{0}")]
    Mismatch(String),
    /// A config or metadata could not be written as RON.
    #[error("serialising {what}")]
    Serialise {
        /// What was being written ("checkpoint metadata", "the PPO config").
        what: String,
        /// The RON error.
        #[source]
        source: ron::Error,
    },
    /// A file of networks without the metadata `what`.
    #[error("{}: no {what}", path.display())]
    NoMetadata {
        /// The file read.
        path: PathBuf,
        /// The metadata expected ("PPO config in the metadata", ...).
        what: &'static str,
    },
    /// A file of networks whose metadata `what` does not parse.
    #[error("{}: bad {what}", path.display())]
    BadMetadata {
        /// The file read.
        path: PathBuf,
        /// The metadata expected.
        what: &'static str,
        /// The RON parse error, with its position.
        // Boxed, as every large cause, to keep the error small to return.
        #[source]
        source: Box<ron::error::SpannedError>,
    },
    /// A file whose tensors are not the network `what` ("a robust Sarsa Q network").
    #[error("{}: not {what}", path.display())]
    NotNetwork {
        /// The file read.
        path: PathBuf,
        /// The network expected.
        what: String,
        /// Which tensor is missing or of the wrong shape.
        #[source]
        source: Box<FileError>,
    },
    /// An adversary file whose mask layers do not make a mask network
    /// (`why`, the attack's own words: it has no cause of its own).
    #[error("{}: bad mask network: {why}", path.display())]
    BadMask {
        /// The adversary file read.
        path: PathBuf,
        /// What is wrong with its layers.
        why: String,
    },
    /// Envs of other sizes than the learner's; `expects` names the learner.
    #[error(
        "env has {} envs x ({}, {}), {expects} {} x ({}, {})",
        got.0, got.1, got.2, want.0, want.1, want.2
    )]
    EnvShape {
        /// The envs' (number of envs, observation size, action size).
        got: (usize, usize, usize),
        /// The learner's (number of envs, observation size, action size).
        want: (usize, usize, usize),
        /// Who expects `want`, for the message ("PPO expects").
        expects: &'static str,
    },
    /// The kill of a test (`RunOpts::stop_at`).
    #[error("stopped at step {step} (test hook)")]
    Stopped {
        /// Rollout step at which the test stopped the run.
        step: usize,
    },
    /// The rollout's observation hook (the defence's attack) failed.
    #[error("observation hook at step {step}")]
    Observing {
        /// Rollout step at which it failed.
        step: usize,
        /// The hook's error.
        #[source]
        source: Box<TrainError>,
    },
    /// The rollout's observation hook returned the wrong number of values.
    #[error("observation hook returned {got} values, expected {want}")]
    Observed {
        /// Values returned.
        got: usize,
        /// Values expected: envs x observation size.
        want: usize,
    },
    /// `entropy_coef` is non-zero for a policy head that has no entropy term.
    #[error("ppo: entropy_coef is set but this policy head has no entropy")]
    NoEntropy,
    /// A training iteration failed.
    #[error("iteration {iteration}")]
    Iteration {
        /// The iteration (0-based) that failed.
        iteration: u64,
        /// What went wrong in it.
        #[source]
        source: Box<TrainError>,
    },
    /// The envs' saved state in a checkpoint did not fit the envs on resume.
    #[error("restoring the envs from {}", checkpoint.display())]
    RestoringEnvs {
        /// The checkpoint resumed from.
        checkpoint: PathBuf,
        /// The envs' error.
        #[source]
        source: EnvError,
    },
    /// A fresh training into a folder that holds one already.
    #[error("{} already holds a run (checkpoint {}); resume it or use another folder", out.display(), checkpoint.display())]
    AlreadyRun {
        /// The run folder.
        out: PathBuf,
        /// Its newest checkpoint.
        checkpoint: PathBuf,
    },
    /// A checkpoint to keep whose path has no file name.
    #[error("a checkpoint path without a file name")]
    NoFileName {
        /// The path given.
        path: PathBuf,
    },
    /// Loading an input of a stage or a command: `what` is "victim",
    /// "adversary", "SA-RL adversary", "robust Sarsa Q", ...
    #[error("loading the {what} {}", path.display())]
    Loading {
        /// What was being loaded ("victim", "adversary", ...).
        what: String,
        /// The file it was loaded from.
        path: PathBuf,
        /// Why loading it failed.
        #[source]
        source: Box<TrainError>,
    },
}

impl TrainError {
    /// [`TrainError::Loading`] of `what` from `path`, for `map_err`.
    pub(crate) fn loading(what: impl Into<String>, path: &std::path::Path) -> impl FnOnce(TrainError) -> TrainError {
        let (what, path) = (what.into(), path.to_path_buf());
        move |e| TrainError::Loading { what, path, source: Box::new(e) }
    }

    /// [`TrainError::NotNetwork`]: `path` does not hold the network `what`, for `map_err`.
    pub(crate) fn not_network(path: &std::path::Path, what: impl Into<String>) -> impl FnOnce(FileError) -> TrainError {
        let (what, path) = (what.into(), path.to_path_buf());
        move |e| TrainError::NotNetwork { path, what, source: Box::new(e) }
    }

    /// [`TrainError::BadMetadata`]: the metadata `what` of `path` does not parse, for `map_err`.
    pub(crate) fn bad_metadata(path: &std::path::Path, what: &'static str) -> impl FnOnce(ron::error::SpannedError) -> TrainError {
        let path = path.to_path_buf();
        move |e| TrainError::BadMetadata { path, what, source: Box::new(e) }
    }

    /// [`TrainError::Serialise`] of `what`, for `map_err`.
    pub(crate) fn serialise(what: impl Into<String>) -> impl FnOnce(ron::Error) -> TrainError {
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

/// The RMS joint torque of a rollout, summed step by step: every learner's
/// `torque_rms` diagnostic (0 for an env that reports no step details).
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct TorqueRms {
    sum_sq: f64,
    count: usize,
}

impl TorqueRms {
    /// Adds one step's torques of every env.
    pub(crate) fn add(&mut self, tr: &Transition) {
        for i in &tr.info {
            self.sum_sq += i.torques.iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>();
            self.count += i.torques.len();
        }
    }

    /// sqrt(mean tau^2) over the steps added (N m).
    pub(crate) fn rms(&self) -> f64 {
        if self.count > 0 {
            (self.sum_sq / self.count as f64).sqrt()
        } else {
            0.0
        }
    }
}

/// One step of all envs, in env order: the simulator's batch (a [`Rollout`]
/// other than [`crate::env::VecEnv`], such as a test env, leaves `info` empty).
pub type Transition = crate::env::StepBatch;
