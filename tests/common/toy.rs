//! The toy env of tests/ppo.rs and tests/adversary.rs.
#![allow(clippy::assign_op_pattern)] // the written-out order is the point

use agmr_repro::env::EnvError;
use agmr_repro::rl::{Rollout, Transition};
use agmr_repro::seed::SeedKey;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A point mass in the plane pushed by the action: obs (x, y, vx, vy),
/// reward for being near the origin, a "fall" beyond radius 2, a time limit.
/// Its random state is per-env episode counters, like the real VecEnv's.
pub struct PointMass {
    n: usize,
    limit: u32,
    state: Vec<[f32; 4]>,
    t: Vec<u32>,
    episodes: Vec<u64>,
    key: SeedKey,
}

impl PointMass {
    pub fn new(n: usize, limit: u32, seed: u64) -> Self {
        PointMass { n, limit, state: vec![[0.0; 4]; n], t: vec![0; n], episodes: vec![0; n], key: SeedKey::root(seed).child("toy") }
    }
    fn reset_one(&mut self, i: usize) {
        let mut r: ChaCha8Rng = self.key.stream(&format!("{i}/{}", self.episodes[i]));
        self.episodes[i] += 1;
        self.state[i] = [r.gen_range(-1.0..1.0), r.gen_range(-1.0..1.0), 0.0, 0.0];
        self.t[i] = 0;
    }
}

impl Rollout for PointMass {
    fn num_envs(&self) -> usize {
        self.n
    }
    fn obs_dim(&self) -> usize {
        4
    }
    fn act_dim(&self) -> usize {
        2
    }
    fn reset_all(&mut self) -> Result<Vec<f32>, EnvError> {
        for i in 0..self.n {
            self.reset_one(i);
        }
        Ok(self.state.concat())
    }
    fn step(&mut self, a: &[f32]) -> Result<Transition, EnvError> {
        let mut tr = Transition::default();
        for i in 0..self.n {
            let s = &mut self.state[i];
            let (ax, ay) = (a[2 * i].clamp(-1.0, 1.0), a[2 * i + 1].clamp(-1.0, 1.0));
            s[2] = 0.9 * s[2] + 0.1 * ax;
            s[3] = 0.9 * s[3] + 0.1 * ay;
            s[0] = s[0] + 0.1 * s[2];
            s[1] = s[1] + 0.1 * s[3];
            self.t[i] += 1;
            let d2 = s[0] * s[0] + s[1] * s[1];
            let fell = d2 > 4.0;
            let done = fell || self.t[i] >= self.limit;
            tr.reward.push(1.0 - d2 - 0.01 * (ax * ax + ay * ay));
            tr.vx.push(s[2]);
            tr.terminal_obs.extend_from_slice(&self.state[i]);
            tr.done.push(done);
            tr.fell.push(fell);
            if done {
                self.reset_one(i);
            }
            tr.obs.extend_from_slice(&self.state[i]);
        }
        Ok(tr)
    }
    fn save_state(&self) -> Vec<u64> {
        self.episodes.clone()
    }
    fn restore_state(&mut self, s: &[u64]) -> Result<(), EnvError> {
        if s.len() != self.n {
            return Err(EnvError::State { got: s.len(), envs: self.n });
        }
        self.episodes = s.to_vec();
        Ok(())
    }
}

/// A world of fixed observations (4 values U(-1, 1) per episode, from a
/// seeded stream), 2 actions, episodes of `limit` steps, whose reward is
/// `reward(observation, action)` of the row: a world whose best attack is
/// known (tests/adversary.rs, tests/sarl.rs).
pub struct FixedObs {
    obs: Vec<[f32; 4]>,
    t: Vec<u32>,
    episodes: Vec<u64>,
    limit: u32,
    key: SeedKey,
    reward: Reward,
}

/// The reward of a row of [`FixedObs`]: of its observation and its action.
type Reward = Box<dyn Fn(&[f32], &[f32]) -> f32>;

impl FixedObs {
    pub fn new(n: usize, limit: u32, seed: u64, reward: impl Fn(&[f32], &[f32]) -> f32 + 'static) -> Self {
        let mut w = FixedObs {
            obs: vec![[0.0; 4]; n],
            t: vec![0; n],
            episodes: vec![0; n],
            limit,
            key: SeedKey::root(seed).child("fixed"),
            reward: Box::new(reward),
        };
        for i in 0..n {
            w.reset_one(i);
        }
        w
    }
    fn reset_one(&mut self, i: usize) {
        let mut r: ChaCha8Rng = self.key.stream(&format!("{i}/{}", self.episodes[i]));
        self.episodes[i] += 1;
        self.obs[i] = [r.gen_range(-1.0..1.0), r.gen_range(-1.0..1.0), r.gen_range(-1.0..1.0), r.gen_range(-1.0..1.0)];
        self.t[i] = 0;
    }
}

impl Rollout for FixedObs {
    fn num_envs(&self) -> usize {
        self.obs.len()
    }
    fn obs_dim(&self) -> usize {
        4
    }
    fn act_dim(&self) -> usize {
        2
    }
    fn reset_all(&mut self) -> Result<Vec<f32>, EnvError> {
        for i in 0..self.obs.len() {
            self.reset_one(i);
        }
        Ok(self.obs.concat())
    }
    fn step(&mut self, a: &[f32]) -> Result<Transition, EnvError> {
        let mut tr = Transition::default();
        for i in 0..self.obs.len() {
            tr.reward.push((self.reward)(&self.obs[i], &a[2 * i..2 * i + 2]));
            tr.vx.push(0.0);
            tr.terminal_obs.extend_from_slice(&self.obs[i]);
            self.t[i] += 1;
            let done = self.t[i] >= self.limit;
            tr.done.push(done);
            tr.fell.push(false);
            if done {
                self.reset_one(i);
            }
            tr.obs.extend_from_slice(&self.obs[i]);
        }
        Ok(tr)
    }
    fn save_state(&self) -> Vec<u64> {
        self.episodes.clone()
    }
    fn restore_state(&mut self, s: &[u64]) -> Result<(), EnvError> {
        if s.len() != self.obs.len() {
            return Err(EnvError::State { got: s.len(), envs: self.obs.len() });
        }
        self.episodes = s.to_vec();
        Ok(())
    }
}
