//! The policy heads of the one PPO core ([`super::ppo::Ppo`]): what PPO
//! needs to know of the learner's networks — how an action is drawn from the
//! actor's outputs, its log-probability on the tape, the KL estimate of an
//! update and what happens after one. Here the victim's head, [`Agent`]: a
//! diagonal Gaussian whose mean is the actor's output and whose std is a
//! state-independent parameter (raisim's). A learned attack brings its own
//! head beside its training (the AGMR adversary's Bernoulli mask,
//! `adversary::MaskAgent`), so `rl` knows nothing of attacks.
//!
//! Every learner owns its critic and the observation normaliser through its
//! head, so the rollout and the update are written once.

use super::normaliser::Normaliser;
use super::ppo::{Agent, PpoConfig};
use crate::nn::mlp::{Mlp, Param};
use crate::nn::{dev, ops, Dev, Mat, Tp, Vec1};
use dfdx::prelude::*;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// A learner's networks as PPO sees them: an actor head, the critic and the
/// observation normaliser.
pub trait Head {
    /// Observation width.
    fn obs_dim(&self) -> usize;
    /// Action width (the actor's output width).
    fn act_dim(&self) -> usize;
    /// Every trained parameter, the actor's first, then the critic's (the optimiser's order).
    fn params(&self) -> Vec<&Param>;
    /// [`Head::params`], mutable, in the same order.
    fn params_mut(&mut self) -> Vec<&mut Param>;
    /// How many of [`Head::params`] are the actor's.
    fn actor_params(&self) -> usize;
    /// The critic (one output).
    fn critic(&self) -> &Mlp;
    /// The observation normaliser the actor and the critic see through.
    fn norm(&self) -> &Normaliser;
    /// [`Head::norm`], mutable (its statistics update during a rollout).
    fn norm_mut(&mut self) -> &mut Normaliser;
    /// The actor's outputs for `n` rows of normalised observations (no tape).
    fn outputs(&self, obs: &[f32], n: usize) -> Vec<f32>;
    /// The distribution's parameters that are not outputs (the Gaussian's
    /// std), as the rollout saw them; the KL estimate compares with them.
    fn frozen(&self) -> Vec<f32>;
    /// Actions drawn from `rng` for the outputs `out` of `n` rows, and their log-probabilities.
    fn sample(&self, out: &[f32], n: usize, rng: &mut ChaCha8Rng) -> (Vec<f32>, Vec<f32>);
    /// On the tape: the actor's outputs for a minibatch (their values) and
    /// the log-probabilities of `actions` under them.
    fn log_prob_t(&self, obs: &Mat, actions: &[f32]) -> (Vec<f32>, Vec1<Tp>);
    /// The mean over rows of the KL estimate between the rollout's
    /// distribution (`old_frozen`, `old_out`) and the current one (`out`).
    fn kl(&self, old_frozen: &[f32], old_out: &[f32], out: &[f32]) -> f64;
    /// The entropy per sample on the tape, for an entropy bonus (None: this head has none).
    fn entropy_t(&self) -> Option<Tensor<(), f32, Dev, Tp>> {
        None
    }
    /// After every update (the Gaussian's std floor); nothing by default.
    fn after_update(&mut self, _cfg: &PpoConfig) {}
}

// ------------------------------------------------------------------ Gaussian (victim)

impl Head for Agent {
    fn obs_dim(&self) -> usize {
        self.norm.dim()
    }
    fn act_dim(&self) -> usize {
        self.policy.act_dim()
    }
    fn params(&self) -> Vec<&Param> {
        Agent::params(self)
    }
    fn params_mut(&mut self) -> Vec<&mut Param> {
        Agent::params_mut(self)
    }
    fn actor_params(&self) -> usize {
        self.policy.params().len()
    }
    fn critic(&self) -> &Mlp {
        &self.critic
    }
    fn norm(&self) -> &Normaliser {
        &self.norm
    }
    fn norm_mut(&mut self) -> &mut Normaliser {
        &mut self.norm
    }
    fn outputs(&self, obs: &[f32], n: usize) -> Vec<f32> {
        self.policy.mean.infer(obs, n)
    }
    fn frozen(&self) -> Vec<f32> {
        self.policy.std.values()
    }
    /// `mu + std * z`, z ~ N(0, 1) drawn row-major.
    fn sample(&self, mu: &[f32], n: usize, rng: &mut ChaCha8Rng) -> (Vec<f32>, Vec<f32>) {
        let ad = self.policy.act_dim();
        let std = self.policy.std.values();
        let mut act = vec![0.0f32; n * ad];
        for k in 0..n * ad {
            let z: f32 = rng.sample(StandardNormal);
            act[k] = mu[k] + z * std[k % ad];
        }
        let mu_t: Mat = dev().tensor_from_vec(mu.to_vec(), (n, ad));
        let a_t: Mat = dev().tensor_from_vec(act.clone(), (n, ad));
        let lp = ops::data(&self.policy.log_prob(mu_t, &a_t));
        (act, lp)
    }
    fn log_prob_t(&self, obs: &Mat, actions: &[f32]) -> (Vec<f32>, Vec1<Tp>) {
        let (rows, ad) = (obs.shape().0, self.policy.act_dim());
        let act_t: Mat = dev().tensor_from_vec(actions.to_vec(), (rows, ad));
        let mu = self.policy.mean.forward(obs.leaky_trace(), false);
        let mu_now = ops::data(&mu);
        (mu_now, self.policy.log_prob(mu, &act_t))
    }
    fn kl(&self, old_sigma: &[f32], old_mu: &[f32], mu: &[f32]) -> f64 {
        gaussian_kl_mean(old_sigma, old_mu, &self.policy.std.values(), mu, self.policy.act_dim())
    }
    /// `sum_j ln std_j` (+ a constant), the same for every sample.
    fn entropy_t(&self) -> Option<Tensor<(), f32, Dev, Tp>> {
        Some(ops::ln(self.policy.std.t.retaped::<Tp>()).sum::<(), _>())
    }
    /// raisim's runner: enforce_minimum_std after each update.
    fn after_update(&mut self, cfg: &PpoConfig) {
        self.policy.enforce_min_std(cfg.min_std);
    }
}

/// raisim's KL estimate between the old and the new diagonal Gaussians, mean
/// over rows: `sum_j ln(s/s_old + 1e-5) + (s_old^2 + (mu_old - mu)^2) / (2 s^2) - 0.5`
/// (f32 per row with libm's log; rows summed in f64).
fn gaussian_kl_mean(old_sigma: &[f32], old_mu: &[f32], sigma: &[f32], mu: &[f32], ad: usize) -> f64 {
    let rows = mu.len() / ad;
    let per = ops::per_row(rows, ad, |i| {
        let mut k = 0.0f32;
        for j in 0..ad {
            let (s, so) = (sigma[j], old_sigma[j]);
            let d = old_mu[i * ad + j] - mu[i * ad + j];
            k = k + (libm::logf(s / so + 1e-5) + (so * so + d * d) / (2.0 * (s * s)) - 0.5);
        }
        k
    });
    per.iter().map(|&k| k as f64).fold(0.0, |tot, k| tot + k) / rows as f64
}
