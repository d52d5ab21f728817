//! Stored evaluation rollouts: the raw observation the victim received at
//! every step of the first few episodes, so that `repro diff` can name the
//! first step and state dimension where two runs part.
//!
//! Format (`rollout.bin`, little-endian): magic `AGMRROLL`, u32 version (1),
//! u32 obs_dim, u32 episodes, then per episode u32 steps followed by
//! steps * obs_dim f32 (canonical bits: -0 as +0, one NaN).

use crate::hash::canonical_bits;
use crate::nn::io::FileError;
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"AGMRROLL";

/// Why a rollout file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum RolloutError {
    /// The bytes end before the counts in the header say they should.
    #[error("truncated rollout file")]
    Truncated,
    /// The file does not start with the magic `AGMRROLL`.
    #[error("not a rollout file")]
    NotRollout,
    /// A format version other than 1 (the only one this build reads).
    #[error("rollout format {0} (this build reads 1)")]
    Format(usize),
    /// The file could not be read.
    #[error(transparent)]
    File(#[from] FileError),
    /// The bytes of the file `path` are not a rollout.
    #[error("reading {}", path.display())]
    Reading {
        /// The rollout file.
        path: PathBuf,
        /// What is wrong with its bytes.
        #[source]
        source: Box<RolloutError>,
    },
}

type Result<T, E = RolloutError> = std::result::Result<T, E>;

/// Observations per episode, per step, per dimension.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct Rollouts {
    /// Observation dimensions per step (`env::OBS_DIM` for a stage's rollouts).
    pub(crate) obs_dim: usize,
    /// episodes[e][t * obs_dim + j].
    pub(crate) episodes: Vec<Vec<f32>>,
}

impl Rollouts {
    /// Stored steps of episode `e` (its reset observation included).
    pub(crate) fn steps(&self, e: usize) -> usize {
        self.episodes[e].len() / self.obs_dim.max(1)
    }

    /// The `rollout.bin` bytes (format in the module doc; values in canonical bits).
    pub(crate) fn to_bytes(&self) -> Vec<u8> {
        let mut b = Vec::new();
        b.extend_from_slice(MAGIC);
        b.extend_from_slice(&1u32.to_le_bytes());
        b.extend_from_slice(&(self.obs_dim as u32).to_le_bytes());
        b.extend_from_slice(&(self.episodes.len() as u32).to_le_bytes());
        for (e, ep) in self.episodes.iter().enumerate() {
            b.extend_from_slice(&(self.steps(e) as u32).to_le_bytes());
            for &x in ep {
                b.extend_from_slice(&canonical_bits(x).to_le_bytes());
            }
        }
        b
    }

    /// Parses `rollout.bin` bytes.
    pub(crate) fn from_bytes(b: &[u8]) -> Result<Self> {
        let mut at = 0usize;
        let mut take = |n: usize| -> Result<&[u8]> {
            if at + n > b.len() {
                return Err(RolloutError::Truncated);
            }
            let s = &b[at..at + n];
            at += n;
            Ok(s)
        };
        if take(8)? != MAGIC {
            return Err(RolloutError::NotRollout);
        }
        let u = |s: &[u8]| u32::from_le_bytes(s.try_into().unwrap()) as usize;
        let version = u(take(4)?);
        if version != 1 {
            return Err(RolloutError::Format(version));
        }
        let obs_dim = u(take(4)?);
        let n = u(take(4)?);
        let mut episodes = Vec::with_capacity(n);
        for _ in 0..n {
            let steps = u(take(4)?);
            let raw = take(steps * obs_dim * 4)?;
            episodes.push(raw.chunks_exact(4).map(|c| f32::from_bits(u32::from_le_bytes(c.try_into().unwrap()))).collect());
        }
        Ok(Rollouts { obs_dim, episodes })
    }

    /// Reads and parses the rollout file `path`.
    pub(crate) fn read(path: &Path) -> Result<Self> {
        let b = crate::fsio::read_own(path, crate::fsio::MAX_TENSORS_BYTES, "rollout file").map_err(FileError::from)?;
        Self::from_bytes(&b).map_err(|e| RolloutError::Reading { path: path.to_path_buf(), source: Box::new(e) })
    }
}

/// Where two rollouts first differ.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum RolloutDiff {
    /// Different numbers of stored episodes (the two counts), or rollouts
    /// of different observation sizes.
    Episodes(usize, usize),
    /// Episode `episode` ended after different numbers of steps (values equal before).
    Length {
        /// The episode (0-based).
        episode: usize,
        /// Its stored steps in the first rollout.
        a: usize,
        /// Its stored steps in the second rollout.
        b: usize,
    },
    /// The first differing value: episode, stored step (0 = the reset
    /// observation, k = the observation after control step k), dimension.
    Value {
        /// The episode (0-based).
        episode: usize,
        /// The stored step (0: the reset observation).
        step: usize,
        /// The observation dimension (0-based).
        dim: usize,
        /// The value in the first rollout.
        a: f32,
        /// The value in the second rollout.
        b: f32,
    },
}

/// The first difference, scanning step by step across episodes (the
/// earliest step of any episode wins; ties go to the lower episode).
pub(crate) fn first_difference(a: &Rollouts, b: &Rollouts) -> Option<RolloutDiff> {
    if a.episodes.len() != b.episodes.len() || a.obs_dim != b.obs_dim {
        return Some(RolloutDiff::Episodes(a.episodes.len(), b.episodes.len()));
    }
    let d = a.obs_dim;
    let max_t = (0..a.episodes.len()).map(|e| a.steps(e).max(b.steps(e))).max().unwrap_or(0);
    for t in 0..max_t {
        for e in 0..a.episodes.len() {
            let (sa, sb) = (a.steps(e), b.steps(e));
            if t >= sa || t >= sb {
                if t < sa.max(sb) && sa != sb {
                    return Some(RolloutDiff::Length { episode: e, a: sa, b: sb });
                }
                continue;
            }
            for j in 0..d {
                let (x, y) = (a.episodes[e][t * d + j], b.episodes[e][t * d + j]);
                if canonical_bits(x) != canonical_bits(y) {
                    return Some(RolloutDiff::Value { episode: e, step: t, dim: j, a: x, b: y });
                }
            }
        }
    }
    None
}
