//! PGD: uniform random start in the ball, signed-gradient steps, projection.
//!
//! Paper: Madry et al., "Towards Deep Learning Models Resistant to
//! Adversarial Attacks", ICLR 2018 (arXiv:1706.06083); torchattacks `PGD`.
//! Distance measure: L-inf.
//!
//! Arguments (from [`AttackConfig`]): `eps` (0.125), `alpha_frac` (0.25, so
//! alpha = eps/4), `steps` (10); random start always on (torchattacks'
//! default `random_start=True`).
//!
//! Update: `adv_0 = Proj(s + U(-eps, eps))`; for each step
//! `adv <- Proj(adv + alpha * sign(grad J(adv, a)))`; `J(x, a) =
//! |mu(x) - a|^2`, `a = mu(s)` the clean mean (constant).
//!
//! Adaptation choices:
//! - the random start already avoids the zero gradient at `s`;
//! - sign(0) = 0; no [0, 1] clamp (only the eps-ball around the true state);
//! - draw order: n * obs_dim uniforms ([`super::uniform_sym`]), row-major,
//!   nothing after.

use super::{rows, sign_step, sqdist_grad_unit, uniform_start, Attack, Perturbation, Victim};
use rand_chacha::ChaCha8Rng;

/// Its entry in the attack registry (`attack::registry`).
pub(crate) const DESCRIPTOR: super::Descriptor =
    super::Descriptor { name: "pgd", label: "PGD", network: None, critic: false, build: Some(build) };

fn build(cfg: &super::AttackConfig, rng: ChaCha8Rng, _: Option<super::Learned>) -> Result<Box<dyn Attack>, super::AttackError> {
    Ok(Box::new(Pgd::new(super::Iterative::of(cfg), rng)))
}

/// PGD's arguments: the budget, step size, iterations and reference
/// action ([`super::Iterative`]), nothing of its own.
pub(crate) type Params = super::Iterative;

/// Projected gradient descent (ascent on the loss), L-inf.
pub(crate) struct Pgd {
    p: Params,
    rng: ChaCha8Rng,
}

impl Pgd {
    /// The attack with settings `p` (from a config [`super::build`] validated),
    /// drawing from its own stream `rng` in the order the module docs give.
    pub(crate) fn new(p: Params, rng: ChaCha8Rng) -> Self {
        Pgd { p, rng }
    }
}

impl Attack for Pgd {
    fn method(&self) -> super::Method {
        super::Method::Pgd
    }
    fn eps(&self) -> f32 {
        self.p.eps
    }

    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation {
        rows(victim, obs);
        let (eps, alpha) = (self.p.eps, self.p.alpha);
        let target = super::reference(victim, obs, self.p.reference, &mut self.rng);
        let mut adv = uniform_start(&mut self.rng, obs, eps);
        for _ in 0..self.p.steps {
            let g = sqdist_grad_unit(victim, &adv, &target);
            sign_step(obs, &mut adv, &g, alpha, eps);
        }
        Perturbation::plain(adv)
    }
}
