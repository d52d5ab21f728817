//! R+FGSM: a random signed step of alpha, then signed-gradient steps of
//! eps - alpha.
//!
//! Paper: Tramer et al., "Ensemble Adversarial Training: Attacks and
//! Defenses", ICLR 2018 (arXiv:1705.07204); torchattacks `RFGSM` (v3).
//! Distance measure: L-inf.
//!
//! Arguments (from [`AttackConfig`]): `eps` (0.125), `alpha_frac` (0.25, so
//! alpha = eps/4), `steps` (10). (torchattacks' own defaults are alpha =
//! eps/2 and 1 step; we fix eps/4 and 10 steps for all iterative
//! baselines: docs/choices.md, "The attacks".)
//!
//! Update: `adv_0 = Proj(s + alpha * sign(N(0, I)))`; then for each step
//! `adv <- Proj(adv + (eps - alpha) * sign(grad J(adv, a)))`, as torchattacks
//! v3 (step `eps - alpha`, projection onto the eps-ball after every step);
//! `J(x, a) = |mu(x) - a|^2`, `a = mu(s)` the clean mean (constant).
//!
//! Adaptation choices:
//! - none needed for the zero-gradient trap: the random step already moves
//!   the first gradient point off `s`;
//! - sign(0) = 0 (also for the random step, where an exact 0 draw is
//!   practically impossible); no [0, 1] clamp;
//! - draw order: n * obs_dim normals, row-major (the random step), nothing
//!   after.

use super::{project, rows, sign, sign_step, sqdist_grad_unit, std_normal, Attack, Perturbation, Victim};
use rand_chacha::ChaCha8Rng;

/// Its entry in the attack registry (`attack::registry`).
pub(crate) const DESCRIPTOR: super::Descriptor =
    super::Descriptor { name: "rfgsm", label: "R+FGSM", network: None, critic: false, build: Some(build) };

fn build(cfg: &super::AttackConfig, rng: ChaCha8Rng, _: Option<super::Learned>) -> Result<Box<dyn Attack>, super::AttackError> {
    Ok(Box::new(RFgsm::new(super::Iterative::of(cfg), rng)))
}

/// R+FGSM's arguments: the budget, step size, iterations and reference
/// action ([`super::Iterative`]), nothing of its own.
pub(crate) type Params = super::Iterative;

/// Random-step iterative FGSM.
pub(crate) struct RFgsm {
    p: Params,
    rng: ChaCha8Rng,
}

impl RFgsm {
    /// The attack with settings `p` (from a config [`super::build`] validated),
    /// drawing from its own stream `rng` in the order the module docs give.
    pub(crate) fn new(p: Params, rng: ChaCha8Rng) -> Self {
        RFgsm { p, rng }
    }
}

impl Attack for RFgsm {
    fn method(&self) -> super::Method {
        super::Method::Rfgsm
    }
    fn eps(&self) -> f32 {
        self.p.eps
    }

    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation {
        rows(victim, obs);
        let (eps, alpha) = (self.p.eps, self.p.alpha);
        let step = eps - alpha;
        let target = super::reference(victim, obs, self.p.reference, &mut self.rng);
        let mut adv: Vec<f32> = obs.iter().map(|&s| project(s, s + alpha * sign(std_normal(&mut self.rng)), eps)).collect();
        for _ in 0..self.p.steps {
            let g = sqdist_grad_unit(victim, &adv, &target);
            sign_step(obs, &mut adv, &g, step, eps);
        }
        Perturbation::plain(adv)
    }
}
