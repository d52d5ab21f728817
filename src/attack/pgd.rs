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

use super::{rows, sign_step, sqdist_grad_unit, uniform_start, Attack, AttackConfig, Perturbation, Victim};
use rand_chacha::ChaCha8Rng;

/// Projected gradient descent (ascent on the loss), L-inf.
pub(crate) struct Pgd {
    cfg: AttackConfig,
    rng: ChaCha8Rng,
}

impl Pgd {
    /// The attack with settings `cfg` (unchecked; [`super::build`] validates them),
    /// drawing from its own stream `rng` in the order the module docs give.
    pub(crate) fn new(cfg: AttackConfig, rng: ChaCha8Rng) -> Self {
        Pgd { cfg, rng }
    }
}

impl Attack for Pgd {
    fn method(&self) -> super::Method {
        super::Method::Pgd
    }
    fn config(&self) -> &AttackConfig {
        &self.cfg
    }

    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation {
        rows(victim, obs);
        let (eps, alpha) = (self.cfg.eps, self.cfg.alpha());
        let target = super::reference(victim, obs, self.cfg.reference, &mut self.rng);
        let mut adv = uniform_start(&mut self.rng, obs, eps);
        for _ in 0..self.cfg.steps {
            let g = sqdist_grad_unit(victim, &adv, &target);
            sign_step(obs, &mut adv, &g, alpha, eps);
        }
        Perturbation::plain(adv)
    }
}
