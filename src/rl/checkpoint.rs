//! Checkpoints: everything a run needs to continue with the same bits as if
//! it had never stopped — parameters, Adam moments and step count, the
//! normaliser, the adaptive lr, the word positions of the action and
//! shuffle streams, the envs' own state, and the iteration. One safetensors
//! file (tensors exact: f32 parameters and moments, f64 statistics) whose
//! `agmr` metadata is a RON `Meta`; scalars are stored as bit patterns.
//!
//! Layout in a run folder: `ckpt/iter-000012.safetensors` (+ `.sha256`) and
//! `ckpt/latest`, a one-line file naming the newest complete checkpoint,
//! replaced atomically after the checkpoint is written, so a kill at any
//! moment leaves `latest` pointing at a whole file. The two newest are kept.

use super::ppo::{Ppo, PpoConfig};
use super::TrainError;
use crate::nn::adam::Adam;
use crate::nn::io::{self, FileError, Named};
use crate::nn::mlp::Param;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Why a checkpoint cannot be resumed by this learner. A learner's
/// `load_checkpoint` returns these inside its error, so a caller (and a
/// test) can tell a refusal from a failure to read the file.
#[derive(Debug, thiserror::Error)]
pub enum ResumeError {
    /// The file has no checkpoint metadata at all.
    #[error("{}: no checkpoint metadata", path.display())]
    NoMetadata {
        /// The checkpoint file.
        path: PathBuf,
    },
    /// The metadata is another learner's, or unreadable.
    #[error("{}: not a checkpoint of {learner} ({why})", path.display())]
    OtherKind {
        /// The checkpoint file.
        path: PathBuf,
        /// The learner that tried to resume ("PPO training", ...).
        learner: &'static str,
        /// Why its metadata was refused (the parse error, or what it is instead).
        why: String,
    },
    /// A checkpoint format other than the one this build reads.
    #[error("{}: checkpoint format {found} (this build reads {reads})", path.display())]
    Format {
        /// The checkpoint file.
        path: PathBuf,
        /// The format number in the file.
        found: u32,
        /// The format number this build reads.
        reads: u32,
    },
    /// The run is being resumed with other settings than it was started with.
    #[error("{}: the checkpoint was made with other {learner} settings; resume with the original ones (only iterations and checkpoint_every may change)", path.display())]
    OtherSettings {
        /// The checkpoint file.
        path: PathBuf,
        /// The learner whose settings differ ("PPO", ...).
        learner: &'static str,
    },
    /// The checkpoint was made against another input: `victim` or `adversary`.
    #[error("{}: the checkpoint was made against another {input} (hash {found}, given {given})", path.display())]
    OtherInput {
        /// The checkpoint file.
        path: PathBuf,
        /// Which input differs (`victim` or `adversary`).
        input: &'static str,
        /// The input's hash recorded in the checkpoint.
        found: String,
        /// The hash of the input given now.
        given: String,
    },
    /// A saved stream position is for a stream of another seed.
    #[error("checkpoint: the {stream} stream has another seed (was the run's seed changed?)")]
    StreamSeed {
        /// Which stream ("action", "shuffle", ...).
        stream: String,
    },
    /// A saved stream position that is not a u128 in decimal.
    #[error("checkpoint: bad {stream} word_pos {word_pos:?}")]
    StreamPosition {
        /// Which stream.
        stream: String,
        /// The text found.
        word_pos: String,
    },
    /// A stage's state without the position of one of its streams.
    #[error("{}: no {stream} stream in the {learner} state", path.display())]
    NoStream {
        /// The checkpoint file.
        path: PathBuf,
        /// The missing stream.
        stream: &'static str,
        /// The stage whose state it is.
        learner: &'static str,
    },
}

impl ResumeError {
    /// [`ResumeError::OtherInput`] unless `found` equals `given`.
    pub(crate) fn same_input(path: &Path, input: &'static str, found: &str, given: &str) -> Result<(), ResumeError> {
        if found == given {
            return Ok(());
        }
        Err(ResumeError::OtherInput { path: path.to_path_buf(), input, found: found.to_string(), given: given.to_string() })
    }

    /// [`ResumeError::OtherSettings`] unless the settings are equal.
    pub(crate) fn same_settings<T: PartialEq>(path: &Path, learner: &'static str, found: &T, given: &T) -> Result<(), ResumeError> {
        if found == given {
            return Ok(());
        }
        Err(ResumeError::OtherSettings { path: path.to_path_buf(), learner })
    }

    /// [`ResumeError::Format`] unless `found` is `reads`.
    pub(crate) fn same_format(path: &Path, found: u32, reads: u32) -> Result<(), ResumeError> {
        if found == reads {
            return Ok(());
        }
        Err(ResumeError::Format { path: path.to_path_buf(), found, reads })
    }
}

/// The RON metadata `T` of the checkpoint `path` of `learner`.
pub(crate) fn read_meta<T: serde::de::DeserializeOwned>(path: &Path, meta: Option<&str>, learner: &'static str) -> Result<T, ResumeError> {
    let text = meta.ok_or_else(|| ResumeError::NoMetadata { path: path.to_path_buf() })?;
    ron::from_str(text).map_err(|e| ResumeError::OtherKind { path: path.to_path_buf(), learner, why: e.to_string() })
}

/// The stage's own state `T` (RON, [`Meta::extra`]) of the victim-training
/// checkpoint `path`, which `learner` resumes from: a plain victim
/// checkpoint has none.
pub(crate) fn read_stage_state<T: serde::de::DeserializeOwned>(
    path: &Path,
    extra: Option<&str>,
    learner: &'static str,
) -> Result<T, ResumeError> {
    let why = || "a victim-training checkpoint".to_string();
    read_meta(path, Some(extra.ok_or_else(|| ResumeError::OtherKind { path: path.to_path_buf(), learner, why: why() })?), learner)
}

/// Position of a ChaCha8 stream: seed, stream id and word position.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct RngState {
    /// The stream's 32-byte seed, in hex.
    pub(crate) seed: String,
    /// ChaCha stream id.
    pub(crate) stream: u64,
    /// u128 in decimal (RON has no u128 everywhere).
    pub(crate) word_pos: String,
}

impl RngState {
    /// The current position of `r`.
    pub(crate) fn of(r: &ChaCha8Rng) -> Self {
        RngState { seed: crate::hash::hex(&r.get_seed()), stream: r.get_stream(), word_pos: r.get_word_pos().to_string() }
    }
    /// Moves `r` (created from the same seed) to this position.
    pub(crate) fn restore(&self, r: &mut ChaCha8Rng, what: &str) -> Result<(), ResumeError> {
        if crate::hash::hex(&r.get_seed()) != self.seed {
            return Err(ResumeError::StreamSeed { stream: what.to_string() });
        }
        let pos = self
            .word_pos
            .parse::<u128>()
            .map_err(|_| ResumeError::StreamPosition { stream: what.to_string(), word_pos: self.word_pos.clone() })?;
        r.set_stream(self.stream);
        r.set_word_pos(pos);
        Ok(())
    }
}

/// The scalars of a checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Meta {
    /// Checkpoint format number; this build reads only its own.
    pub(crate) format: u32,
    /// Iterations completed.
    pub(crate) iteration: u64,
    /// Bits of the adaptive learning rate (f64).
    pub(crate) lr_bits: u64,
    /// Adam's step count.
    pub(crate) adam_t: u64,
    /// Bits of Adam's beta1^t (f64).
    pub(crate) beta1_pow_bits: u64,
    /// Bits of Adam's beta2^t (f64).
    pub(crate) beta2_pow_bits: u64,
    /// Bits of the normaliser's observation count (f64).
    pub(crate) obs_count_bits: u64,
    /// Position of the action stream.
    pub(crate) act_rng: RngState,
    /// Position of the minibatch shuffle stream.
    pub(crate) shuffle_rng: RngState,
    /// The envs' own state ([`Rollout::save_state`](super::Rollout::save_state): episode counters).
    pub(crate) env_state: Vec<u64>,
    /// The PPO settings the run was started with (resume refuses others).
    pub(crate) config: PpoConfig,
    /// A stage's own state on top of the learner's, as RON (the defence's
    /// attack stream and settings); absent for plain victim training, whose
    /// checkpoint bytes it leaves unchanged.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) extra: Option<String>,
}

const FORMAT: u32 = 1;

/// Writes a checkpoint of `ppo` after `iteration` iterations to `path`.
pub(crate) fn save(path: &Path, ppo: &Ppo, iteration: u64, env_state: Vec<u64>) -> Result<String, TrainError> {
    save_with(path, ppo, iteration, env_state, None)
}

/// The tensors of every learner's checkpoint: the parameters, then Adam's
/// moments `adam.m.<name>` and `adam.v.<name>` of each in turn.
pub(crate) fn learner_tensors(params: &[&Param], adam: &Adam) -> Vec<Named> {
    let mut t: Vec<Named> = params.iter().map(|p| Named::from_param(p)).collect();
    for (k, p) in params.iter().enumerate() {
        t.push(Named::f32(format!("adam.m.{}", p.name), p.shape.clone(), adam.state.m[k].clone()));
        t.push(Named::f32(format!("adam.v.{}", p.name), p.shape.clone(), adam.state.v[k].clone()));
    }
    t
}

/// Restores what [`learner_tensors`] wrote into `params` and `adam`, with
/// Adam's step count and the bit patterns of its two beta powers.
pub(crate) fn restore_learner(
    l: &io::Loaded,
    params: &mut [&mut Param],
    adam: &mut Adam,
    (t, beta1_pow_bits, beta2_pow_bits): (u64, u64, u64),
) -> Result<(), FileError> {
    l.into_params(params)?;
    for (k, p) in params.iter().enumerate() {
        adam.state.m[k] = l.f32(&format!("adam.m.{}", p.name), &p.shape)?.to_vec();
        adam.state.v[k] = l.f32(&format!("adam.v.{}", p.name), &p.shape)?.to_vec();
    }
    adam.state.t = t;
    adam.state.beta1_pow = f64::from_bits(beta1_pow_bits);
    adam.state.beta2_pow = f64::from_bits(beta2_pow_bits);
    Ok(())
}

/// [`save`] with a stage's own state `extra` (RON) in the metadata.
pub(crate) fn save_with(path: &Path, ppo: &Ppo, iteration: u64, env_state: Vec<u64>, extra: Option<String>) -> Result<String, TrainError> {
    let a = &ppo.agent;
    let mut t = learner_tensors(&a.params(), &ppo.adam);
    let d = a.obs_dim();
    t.push(Named::f64("obs_mean", vec![d], a.norm.mean.clone()));
    t.push(Named::f64("obs_var", vec![d], a.norm.var.clone()));
    let meta = Meta {
        format: FORMAT,
        iteration,
        lr_bits: ppo.lr.to_bits(),
        adam_t: ppo.adam.state.t,
        beta1_pow_bits: ppo.adam.state.beta1_pow.to_bits(),
        beta2_pow_bits: ppo.adam.state.beta2_pow.to_bits(),
        obs_count_bits: a.norm.count.to_bits(),
        act_rng: RngState::of(&ppo.act_rng),
        shuffle_rng: RngState::of(&ppo.shuffle_rng),
        env_state,
        config: ppo.cfg.clone(),
        extra,
    };
    let meta = ron::to_string(&meta).map_err(TrainError::serialise("checkpoint metadata"))?;
    Ok(io::save(path, &t, Some(&meta))?)
}

/// Restores `ppo` (built fresh from the same config and seed) from `path`;
/// returns the iterations completed and the envs' state.
pub fn load_into(path: &Path, ppo: &mut Ppo) -> Result<(u64, Vec<u64>), TrainError> {
    let (it, env, _) = load_into_with(path, ppo)?;
    Ok((it, env))
}

/// [`load_into`] that also returns the stage's `extra` state, if any.
pub(crate) fn load_into_with(path: &Path, ppo: &mut Ppo) -> Result<(u64, Vec<u64>, Option<String>), TrainError> {
    let l = io::load(path)?;
    let meta: Meta = read_meta(path, l.meta.as_deref(), "PPO training")?;
    ResumeError::same_format(path, meta.format, FORMAT)?;
    ResumeError::same_settings(path, "PPO", &meta.config, &ppo.cfg)?;
    restore_learner(&l, &mut ppo.agent.params_mut(), &mut ppo.adam, (meta.adam_t, meta.beta1_pow_bits, meta.beta2_pow_bits))?;
    let d = ppo.agent.obs_dim();
    ppo.agent.norm.mean = l.f64("obs_mean", &[d])?.to_vec();
    ppo.agent.norm.var = l.f64("obs_var", &[d])?.to_vec();
    ppo.agent.norm.count = f64::from_bits(meta.obs_count_bits);
    ppo.lr = f64::from_bits(meta.lr_bits);
    ppo.adam.lr = ppo.lr;
    meta.act_rng.restore(&mut ppo.act_rng, "action")?;
    meta.shuffle_rng.restore(&mut ppo.shuffle_rng, "shuffle")?;
    Ok((meta.iteration, meta.env_state, meta.extra))
}

/// `<run>/ckpt`.
pub(crate) fn dir(run: &Path) -> PathBuf {
    run.join("ckpt")
}

/// Path of the checkpoint after `iteration` iterations.
pub(crate) fn path_for(run: &Path, iteration: u64) -> PathBuf {
    dir(run).join(format!("iter-{iteration:06}.safetensors"))
}

/// The newest complete checkpoint of a run, if any.
pub fn latest(run: &Path) -> Result<Option<PathBuf>, FileError> {
    let p = dir(run).join("latest");
    match crate::fsio::read_own_text(&p, crate::fsio::MAX_NAME_BYTES, "checkpoint pointer") {
        Ok(s) => Ok(Some(dir(run).join(s.trim()))),
        Err(crate::fsio::ReadError::Io { source, .. }) if source.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(e.into()),
    }
}

/// Commits a checkpoint of any learner: `save` writes the checkpoint file (with its
/// sidecar) at the path it is given; then `latest` is pointed at it and all
/// but the two newest are dropped.
pub(crate) fn commit_with(
    run: &Path,
    iteration: u64,
    save: impl FnOnce(&Path) -> Result<String, TrainError>,
) -> Result<PathBuf, TrainError> {
    let d = dir(run);
    std::fs::create_dir_all(&d).map_err(FileError::io("create", &d))?;
    let p = path_for(run, iteration);
    save(&p)?;
    let name = p.file_name().unwrap().to_string_lossy().into_owned();
    io::write_atomic(&d.join("latest"), format!("{name}\n").as_bytes())?;
    let mut old: Vec<PathBuf> = std::fs::read_dir(&d)
        .map_err(FileError::io("list", &d))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().map(|x| x == "safetensors").unwrap_or(false))
        .collect();
    old.sort();
    if old.len() > 2 {
        for q in &old[..old.len() - 2] {
            let _ = std::fs::remove_file(q);
            let _ = std::fs::remove_file(io::sha_path(q));
        }
    }
    Ok(p)
}

/// Copies checkpoint `p` (and its sidecar) to `<run>/snapshots/`, where
/// [`commit_with`] never removes it.
pub(crate) fn keep(run: &Path, p: &Path) -> Result<PathBuf, TrainError> {
    let d = run.join("snapshots");
    std::fs::create_dir_all(&d).map_err(FileError::io("create", &d))?;
    let q = d.join(p.file_name().ok_or_else(|| TrainError::NoFileName { path: p.to_path_buf() })?);
    let files = [
        (p.to_path_buf(), q.clone(), crate::fsio::MAX_TENSORS_BYTES, "checkpoint"),
        (io::sha_path(p), io::sha_path(&q), crate::fsio::MAX_SIDECAR_BYTES, "checksum file"),
    ];
    for (from, to, bound, what) in files {
        let bytes = crate::fsio::read_own(&from, bound, what).map_err(FileError::from)?;
        io::write_atomic(&to, &bytes)?;
    }
    Ok(q)
}

/// The agent (networks and normaliser) of a checkpoint, e.g. to evaluate a
/// run while it trains.
pub fn load_agent(path: &Path) -> Result<(crate::rl::ppo::Agent, PpoConfig), TrainError> {
    agent_of(path, &io::load(path)?)
}

/// The agent of the loaded checkpoint `l` (`path` names it in errors).
pub(crate) fn agent_of(path: &Path, l: &io::Loaded) -> Result<(crate::rl::ppo::Agent, PpoConfig), TrainError> {
    let what = "checkpoint metadata";
    let text = l.meta.as_deref().ok_or_else(|| TrainError::NoMetadata { path: path.to_path_buf(), what })?;
    let meta: Meta = ron::from_str(text).map_err(TrainError::bad_metadata(path, what))?;
    let width = |name: &str| {
        let missing = || FileError::Missing { path: path.to_path_buf(), name: name.to_string() };
        l.tensors.get(name).map(|t| t.shape[0]).ok_or_else(missing)
    };
    let (obs_dim, act_dim) = (width("obs_mean")?, width("std")?);
    let mut rng = crate::seed::SeedKey::root(0).stream("unused");
    let mut a = crate::rl::ppo::Agent::new(&meta.config, obs_dim, act_dim, &mut rng);
    l.into_params(&mut a.params_mut())?;
    a.norm.mean = l.f64("obs_mean", &[obs_dim])?.to_vec();
    a.norm.var = l.f64("obs_var", &[obs_dim])?.to_vec();
    a.norm.count = f64::from_bits(meta.obs_count_bits);
    Ok((a, meta.config))
}
