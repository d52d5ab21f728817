//! Random attack: uniform noise in the L-inf ball, the paper's naive baseline.
//!
//! Paper: AGMR, "Baselines" ("a baseline applying uniform random noise as
//! perturbations"). Distance measure: L-inf.
//!
//! Arguments (from [`AttackConfig`](super::AttackConfig)): `eps` (default 0.125).
//!
//! Update: `s' = s + U(-eps, eps)` per dimension, independently.
//!
//! Adaptation choices:
//! - the uniform is [`uniform_sym`]: `eps * (2u - 1)`, `u` the top 24 bits of
//!   one ChaCha8 `next_u32` times 2^-24, so the range is [-eps, eps) and the
//!   draw does not depend on rand's float conversion;
//! - draw order: one uniform per element, row-major (n * obs_dim draws);
//! - no [0, 1] clamp; the result goes through [`project`] (a no-op here
//!   except for rounding of `s + eta`).

use super::{project, rows, uniform_sym, Attack, Perturbation, Victim};
use rand_chacha::ChaCha8Rng;

/// Its entry in the attack registry (`attack::registry`).
pub(crate) const DESCRIPTOR: super::Descriptor =
    super::Descriptor { name: "random", label: "Random", network: None, critic: false, build: Some(build) };

fn build(cfg: &super::AttackConfig, rng: ChaCha8Rng, _: Option<super::Learned>) -> Result<Box<dyn Attack>, super::AttackError> {
    Ok(Box::new(RandomAttack::new(super::Budget::of(cfg), rng)))
}

/// Random noise takes only its budget.
pub(crate) type Params = super::Budget;

/// Uniform noise in the ball.
pub(crate) struct RandomAttack {
    p: Params,
    rng: ChaCha8Rng,
}

impl RandomAttack {
    /// The attack with settings `p` (from a config [`super::build`] validated),
    /// drawing from its own stream `rng` in the order the module docs give.
    pub(crate) fn new(p: Params, rng: ChaCha8Rng) -> Self {
        RandomAttack { p, rng }
    }
}

impl Attack for RandomAttack {
    fn method(&self) -> super::Method {
        super::Method::Random
    }
    fn eps(&self) -> f32 {
        self.p.eps
    }

    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation {
        rows(victim, obs);
        let eps = self.p.eps;
        let out = obs.iter().map(|&s| project(s, s + uniform_sym(&mut self.rng, eps), eps)).collect();
        Perturbation::plain(out)
    }
}
