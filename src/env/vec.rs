//! N environments stepped over a thread pool. Each env is stepped by exactly
//! one task and results are gathered in env order, so the bits are the same
//! for any thread count. Ended episodes are reset at once with the env's next
//! episode seed, derived from the run's seed tree (`env/<i>`, `episode/<k>`).

use super::{Env, EnvBuilder, EnvError, StepInfo, ACT_DIM, OBS_DIM};
use crate::seed::SeedKey;
use rayon::prelude::*;

/// The result of stepping all envs, in env order.
#[derive(Clone, Debug, Default)]
pub struct StepBatch {
    /// len*34: next observation (after the auto-reset where done).
    pub obs: Vec<f32>,
    /// Env reward (without any fall penalty, which is the learner's business).
    pub reward: Vec<f32>,
    /// Whether the env's episode ended this step (a fall or the step limit).
    pub done: Vec<bool>,
    /// Whether the env's episode ended as a fall.
    pub fell: Vec<bool>,
    /// len*34: the observation at the step's end, before any auto-reset.
    pub terminal_obs: Vec<f32>,
    /// Forward base velocity at the step's end (m/s).
    pub vx: Vec<f32>,
    /// Per-env step details.
    pub info: Vec<StepInfo>,
}

/// Builder of a [`VecEnv`]: the env builder, the number of envs, threads and the seed key.
///
/// ```
/// use agmr_repro::env::{EnvBuilder, VecEnvBuilder, ACT_DIM, OBS_DIM};
/// use agmr_repro::seed::SeedKey;
/// use agmr_repro::terrain::TerrainKind;
///
/// let root = SeedKey::root(0);
/// let env = EnvBuilder::new(TerrainKind::Flat, &root.child("terrain"));
/// let mut envs = VecEnvBuilder::new(env, 2, root.child("sim")).threads(2).build()?;
/// assert_eq!(envs.reset_all()?.len(), 2 * OBS_DIM);
/// // Zero actions hold the standing pose; the bits do not depend on the threads.
/// let step = envs.step(&[0.0; 2 * ACT_DIM])?;
/// assert!(!step.fell.iter().any(|&f| f));
/// # Ok::<(), agmr_repro::env::EnvError>(())
/// ```
#[must_use]
pub struct VecEnvBuilder {
    env: EnvBuilder,
    num_envs: usize,
    threads: usize,
    seed: SeedKey,
}

impl VecEnvBuilder {
    /// `num_envs` copies of `env`, one thread; env `i`'s episode seeds derive from `seed`'s child `env/<i>`.
    pub fn new(env: EnvBuilder, num_envs: usize, seed: SeedKey) -> Self {
        Self { env, num_envs, threads: 1, seed }
    }

    /// Threads of the pool (at least 1); the results do not depend on it.
    pub fn threads(mut self, threads: usize) -> Self {
        self.threads = threads.max(1);
        self
    }

    /// Builds the envs and the thread pool; fails on zero envs or a pool error.
    pub fn build(self) -> Result<VecEnv, EnvError> {
        if self.num_envs == 0 {
            return Err(EnvError::NoEnvs);
        }
        let pool = rayon::ThreadPoolBuilder::new().num_threads(self.threads).build()?;
        let envs = (0..self.num_envs).map(|_| self.env.build()).collect();
        Ok(VecEnv {
            envs,
            episodes: vec![0; self.num_envs],
            keys: (0..self.num_envs).map(|i| self.seed.child(&format!("env/{i}"))).collect(),
            pool,
        })
    }
}

/// N environments stepped together, with auto-reset (see the module docs).
pub struct VecEnv {
    envs: Vec<Env>,
    /// Episodes started so far, per env (indexes the episode seeds).
    episodes: Vec<u64>,
    keys: Vec<SeedKey>,
    pool: rayon::ThreadPool,
}

impl VecEnv {
    /// Number of envs.
    pub(crate) fn len(&self) -> usize {
        self.envs.len()
    }

    /// The envs themselves, e.g. to change one's PD gains.
    pub fn envs_mut(&mut self) -> &mut [Env] {
        &mut self.envs
    }

    /// Episodes started so far, per env: with the seed tree, the whole random
    /// state of the vector (what a checkpoint must keep).
    pub(crate) fn episodes(&self) -> &[u64] {
        &self.episodes
    }

    /// Restores episode counters saved by [`VecEnv::episodes`]; the envs must
    /// then be reset (`reset_all`) before stepping, as at an iteration start.
    pub(crate) fn set_episodes(&mut self, episodes: &[u64]) -> Result<(), EnvError> {
        if episodes.len() != self.len() {
            return Err(EnvError::State { got: episodes.len(), envs: self.len() });
        }
        self.episodes.copy_from_slice(episodes);
        Ok(())
    }

    /// The seed of env `i`'s episode `k`.
    pub(crate) fn episode_seed(&self, i: usize, k: u64) -> u64 {
        seed_of(&self.keys[i], k)
    }

    /// Resets every env to a fresh episode; returns raw observations, len*34.
    pub fn reset_all(&mut self) -> Result<Vec<f32>, EnvError> {
        let seeds: Vec<u64> = (0..self.len()).map(|i| self.episode_seed(i, self.episodes[i])).collect();
        for e in &mut self.episodes {
            *e += 1;
        }
        let obs = self.map_envs(seeds, |e, s| e.reset(s));
        Ok(obs.concat())
    }

    /// Applies `f` to every env with its own input, in parallel on the pool
    /// (inline when it has one thread: no hand-off between threads), and
    /// returns the results in env order.
    fn map_envs<I: Send, R: Send>(&mut self, inputs: Vec<I>, f: impl Fn(&mut Env, I) -> R + Sync) -> Vec<R> {
        let envs = &mut self.envs;
        if self.pool.current_num_threads() == 1 {
            return envs.iter_mut().zip(inputs).map(|(e, i)| f(e, i)).collect();
        }
        self.pool.install(|| envs.par_iter_mut().zip(inputs).map(|(e, i)| f(e, i)).collect())
    }

    /// Steps every env with its action (len*12); ended episodes are reset.
    pub fn step(&mut self, actions: &[f32]) -> Result<StepBatch, EnvError> {
        let n = self.len();
        if actions.len() != n * ACT_DIM {
            return Err(EnvError::Actions { got: actions.len(), want: n * ACT_DIM });
        }
        // The next episode's seed is derived (a sha256) only for envs that end.
        let work: Vec<(&[f32], SeedKey, u64)> =
            actions.chunks(ACT_DIM).zip(&self.keys).zip(&self.episodes).map(|((a, k), &e)| (a, *k, e)).collect();
        let results = self.map_envs(work, |env, (a, key, episode)| -> Result<_, EnvError> {
            let s = env.step(a)?;
            let next = if s.done { Some(env.reset(seed_of(&key, episode))) } else { None };
            Ok((s, next))
        });
        let mut b = StepBatch { obs: Vec::with_capacity(n * OBS_DIM), terminal_obs: Vec::with_capacity(n * OBS_DIM), ..Default::default() };
        for (i, r) in results.into_iter().enumerate() {
            let (s, next) = r.map_err(|e| EnvError::InEnv { env: i, episode: self.episodes[i], source: Box::new(e) })?;
            if next.is_some() {
                self.episodes[i] += 1;
            }
            b.obs.extend_from_slice(next.as_ref().unwrap_or(&s.obs));
            b.terminal_obs.extend_from_slice(&s.obs);
            b.reward.push(s.reward);
            b.done.push(s.done);
            b.fell.push(s.info.fell());
            b.vx.push(s.info.vx);
            b.info.push(s.info);
        }
        Ok(b)
    }
}

/// The reset seed of episode `k` of the env whose key is `key`.
fn seed_of(key: &SeedKey, k: u64) -> u64 {
    key.derive_u64(&format!("episode/{k}"))
}
