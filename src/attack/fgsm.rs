//! FGSM: one signed-gradient step of size eps.
//!
//! Paper: Goodfellow, Shlens, Szegedy, "Explaining and Harnessing Adversarial
//! Examples", ICLR 2015 (arXiv:1412.6572); torchattacks `FGSM`.
//! Distance measure: L-inf.
//!
//! Arguments (from [`AttackConfig`]): `eps` (0.125), `grad_start_std`
//! (0.001).
//!
//! Update: `s_adv = s + eps * sign(grad_s J(s0, a))`, `J(x, a) =
//! |mu(x) - a|^2`, `a = mu(s)` the clean mean action (constant).
//!
//! Adaptation choices:
//! - zero gradient at the clean point: `J` is a squared distance to `mu(s)`,
//!   so its gradient at `x = s` is exactly 0 and plain FGSM would not move.
//!   The gradient is therefore taken at the small random point
//!   `s0 = s + grad_start_std * N(0, I)` (default std 0.001, TPGD's
//!   torchattacks start, far below eps); the step itself is taken from the
//!   TRUE state `s`, so |eta| = eps on every dimension whose gradient is
//!   non-zero. In the locally linear regime `grad J(s0) ~ 2 J^T J (s0 - s)`,
//!   whose sign does not depend on the start's size, so the size is not a
//!   tuning knob (any small value gives the same attack);
//! - sign(0) = 0 (a dimension with zero gradient is not perturbed);
//! - draw order: n * obs_dim normals, row-major (the start);
//! - no [0, 1] clamp; [`project`] keeps `s_adv - s` in [-eps, eps] exactly.

use super::{gaussian_start, project, rows, sign, sqdist_grad_unit, Attack, AttackConfig, Perturbation, Victim};
use rand_chacha::ChaCha8Rng;

/// Its entry in the attack registry (`attack::registry`).
pub(crate) const DESCRIPTOR: super::Descriptor =
    super::Descriptor { name: "fgsm", label: "FGSM", network: None, critic: false, build: Some(build) };

fn build(cfg: &super::AttackConfig, rng: ChaCha8Rng, _: Option<super::Learned>) -> Result<Box<dyn Attack>, super::AttackError> {
    Ok(Box::new(Fgsm::new(Params::of(cfg), rng)))
}

/// Fgsm's arguments (from [`AttackConfig`], by [`Params::of`]).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Params {
    /// L-inf budget, the step size too (`eps`).
    pub(crate) eps: f32,
    /// The loss's reference action (`reference`).
    pub(crate) reference: super::Reference,
    /// Std of the Gaussian point the gradient is taken at, as a fraction of eps (`grad_start_std`).
    pub(crate) start_std: f32,
}

impl Params {
    /// The settings of `c` this attack reads.
    pub(crate) fn of(c: &AttackConfig) -> Self {
        Params { eps: c.eps, reference: c.reference, start_std: c.grad_start_std }
    }
}

/// Single-step FGSM.
pub(crate) struct Fgsm {
    p: Params,
    rng: ChaCha8Rng,
}

impl Fgsm {
    /// The attack with settings `p` (from a config [`super::build`] validated),
    /// drawing from its own stream `rng` in the order the module docs give.
    pub(crate) fn new(p: Params, rng: ChaCha8Rng) -> Self {
        Fgsm { p, rng }
    }
}

impl Attack for Fgsm {
    fn method(&self) -> super::Method {
        super::Method::Fgsm
    }
    fn eps(&self) -> f32 {
        self.p.eps
    }

    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation {
        rows(victim, obs);
        let eps = self.p.eps;
        let target = super::reference(victim, obs, self.p.reference, &mut self.rng);
        let s0 = gaussian_start(&mut self.rng, obs, self.p.start_std, eps);
        let g = sqdist_grad_unit(victim, &s0, &target);
        let out = obs.iter().zip(&g).map(|(&s, &gi)| project(s, s + eps * sign(gi), eps)).collect();
        Perturbation::plain(out)
    }
}
