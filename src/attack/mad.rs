//! MAD: the maximal action difference attack, SGLD on the policy's KL.
//!
//! Paper: Zhang et al., "Robust Deep Reinforcement Learning against
//! Adversarial Perturbations on State Observations" (SA-PPO), NeurIPS 2020
//! (arXiv:2003.08938), Sec. 3.5 and its evaluation attack "action". Distance
//! measure: L-inf.
//!
//! Objective: maximise `D(s') = sum_j ((mu_j(s') - mu_j(s)) / sd_j)^2`, with
//! `sd_j = std_j / mean_k std_k`: twice `KL(pi(.|s) || pi(.|s'))` for the
//! Gaussian policy with a state-independent std, with the std scaled to mean
//! 1 as SA-PPO's attack does (only the weights' ratios matter to the
//! gradient's direction; the scale sets how loud the noise below is).
//!
//! Arguments (from [`AttackConfig`]): `eps` (0.125), `steps` (10, SA-PPO's
//! evaluation setting), `mad.temperature` (T = 1, SA-PPO's evaluation
//! setting). The step is `eps / steps` (SA-PPO's "auto" step); `alpha_frac`
//! is not used.
//!
//! Update (SGLD with the noise shrinking each step, as SA-PPO):
//! `adv_0 = Proj(s + step * sign(xi_0))`, since the KL's gradient at `s` is 0;
//! for step `i = 0..steps`:
//! `adv <- Proj(adv + step * sign(grad D(adv) + sqrt(2 step T) / (i + 2) * xi_i))`,
//! `xi_i ~ N(0, I)`.
//!
//! Adaptation choices:
//! - the loss is per row, so each row's perturbation does not depend on the
//!   batch it comes in (SA-PPO's regulariser averages over the batch, which
//!   shrinks each row's gradient against the same noise);
//! - the reference action is the clean mean (with `reference: Sample`, a
//!   sample of the policy, as for every baseline);
//! - sign(0) = 0; no [0, 1] clamp;
//! - draw order: the reference's normals (`reference: Sample` only), then
//!   n * obs_dim normals for the start, then n * obs_dim normals per step,
//!   each row-major.

use super::{normals, rows, sign_step, Attack, AttackConfig, Method, Perturbation, Victim};
use rand_chacha::ChaCha8Rng;

/// MAD's settings (`attack.mad`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Sgld {
    /// The SGLD temperature T of its noise `sqrt(2 step T) / (i + 2)` (SA-PPO's evaluation: 1).
    pub temperature: f32,
}

impl Default for Sgld {
    fn default() -> Self {
        Sgld { temperature: 1.0 }
    }
}

/// Its entry in the attack registry (`attack::registry`).
pub(crate) const DESCRIPTOR: super::Descriptor =
    super::Descriptor { name: "mad", label: "MAD", network: None, critic: false, build: Some(build) };

fn build(cfg: &super::AttackConfig, rng: ChaCha8Rng, _: Option<super::Learned>) -> Result<Box<dyn Attack>, super::AttackError> {
    Ok(Box::new(Mad::new(Params::of(cfg), rng)))
}

/// Mad's arguments (from [`AttackConfig`], by [`Params::of`]).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Params {
    /// The budget, step size, iterations and reference action ([`super::Iterative`]).
    pub(crate) common: super::Iterative,
    /// The SGLD temperature of its noise (`mad.temperature`).
    pub(crate) temperature: f32,
}

impl Params {
    /// The settings of `c` this attack reads.
    pub(crate) fn of(c: &AttackConfig) -> Self {
        Params { common: super::Iterative::of(c), temperature: c.mad.temperature }
    }
}

/// SA-PPO's maximal action difference attack.
pub(crate) struct Mad {
    p: Params,
    rng: ChaCha8Rng,
}

impl Mad {
    /// The attack with settings `p` (from a config [`super::build`] validated),
    /// drawing from its own stream `rng` in the order the module docs give.
    pub(crate) fn new(p: Params, rng: ChaCha8Rng) -> Self {
        Mad { p, rng }
    }
}

/// The loss weights `1 / sd_j^2`, `sd_j = std_j / mean(std)` (mean summed in index order).
pub fn weights(std: &[f32]) -> Vec<f32> {
    let mut sum = 0.0f32;
    for &s in std {
        sum = sum + s;
    }
    let mean = sum / std.len() as f32;
    std.iter()
        .map(|&s| {
            let sd = s / mean;
            1.0 / (sd * sd)
        })
        .collect()
}

impl Attack for Mad {
    fn method(&self) -> Method {
        Method::Mad
    }
    fn eps(&self) -> f32 {
        self.p.common.eps
    }

    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation {
        rows(victim, obs);
        let eps = self.p.common.eps;
        let step = eps / self.p.common.steps as f32;
        let target = super::reference(victim, obs, self.p.common.reference, &mut self.rng);
        let w = weights(&victim.std());
        let start = normals(&mut self.rng, obs.len());
        let mut adv = obs.to_vec();
        sign_step(obs, &mut adv, &start, step, eps);
        let noise = (2.0 * step * self.p.temperature).sqrt();
        for i in 0..self.p.common.steps {
            let scale = noise / (i + 2) as f32;
            let (_, g) = victim.sqdist_grad(&adv, &target, &w);
            let xi = normals(&mut self.rng, obs.len());
            let dir: Vec<f32> = g.iter().zip(&xi).map(|(&g, &x)| g + scale * x).collect();
            sign_step(obs, &mut adv, &dir, step, eps);
        }
        Perturbation::plain(adv)
    }
}
