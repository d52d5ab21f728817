//! MI-FGSM: iterative FGSM with a momentum of L1-mean-normalised gradients.
//!
//! Paper: Dong et al., "Boosting Adversarial Attacks with Momentum", CVPR 2018
//! (arXiv:1710.06081); torchattacks `MIFGSM`. Distance measure: L-inf.
//!
//! Arguments (from [`AttackConfig`]): `eps` (0.125), `alpha_frac` (0.25, so
//! alpha = eps/4), `steps` (10), `decay` (1.0), `grad_start_std` (0.001).
//!
//! Update, from `adv_0` (below), for each step:
//! `g = grad J(adv, a)`, `g <- g / mean_j |g_j|` per row,
//! `m <- decay * m + g`, `adv <- Proj(adv + alpha * sign(m))`;
//! `J(x, a) = |mu(x) - a|^2`, `a = mu(s)` the clean mean (constant),
//! `Proj` the projection onto the L-inf ball of radius eps around `s`.
//!
//! Adaptation choices:
//! - zero gradient at the clean point: `adv_0 = Proj(s + grad_start_std *
//!   N(0, I))` (std 0.001) instead of `s`, or the first step would be
//!   `sign(0) = 0` and, with momentum 0, nothing would ever move;
//! - the normalisation is PER SAMPLE (per row over its obs_dim values, summed
//!   in index order), as torchattacks' `mean(dim=(1,2,3))`; a row whose mean
//!   |g| is 0 gets a zero normalised gradient (no 0/0 NaN);
//! - torchattacks writes `g + decay * m`, identical to `decay * m + g`;
//! - sign(0) = 0; no [0, 1] clamp;
//! - draw order: n * obs_dim normals, row-major (the start), nothing after.

use super::{gaussian_start, normalise_rows_l1mean, rows, sign_step, sqdist_grad_unit, Attack, AttackConfig, Perturbation, Victim};
use rand_chacha::ChaCha8Rng;

/// MI-FGSM's settings (`attack.mifgsm`), and NI-FGSM's (`attack.nifgsm`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Momentum {
    /// Momentum decay mu of `g = mu g + grad / |grad|_1` (torchattacks: 1.0).
    pub decay: f32,
}

impl Default for Momentum {
    fn default() -> Self {
        Momentum { decay: 1.0 }
    }
}

/// Its entry in the attack registry (`attack::registry`).
pub(crate) const DESCRIPTOR: super::Descriptor =
    super::Descriptor { name: "mifgsm", label: "MI-FGSM", network: None, critic: false, build: Some(build) };

fn build(cfg: &super::AttackConfig, rng: ChaCha8Rng, _: Option<super::Learned>) -> Result<Box<dyn Attack>, super::AttackError> {
    Ok(Box::new(MiFgsm::new(Params::of(cfg), rng)))
}

/// MiFgsm's arguments (from [`AttackConfig`], by [`Params::of`]).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Params {
    /// The budget, step size, iterations and reference action ([`super::Iterative`]).
    pub(crate) common: super::Iterative,
    /// Std of the Gaussian start, as a fraction of eps (`grad_start_std`).
    pub(crate) start_std: f32,
    /// Momentum decay (`decay`).
    pub(crate) decay: f32,
}

impl Params {
    /// The settings of `c` this attack reads.
    pub(crate) fn of(c: &AttackConfig) -> Self {
        Params { common: super::Iterative::of(c), start_std: c.grad_start_std, decay: c.mifgsm.decay }
    }
}

/// Momentum iterative FGSM.
pub(crate) struct MiFgsm {
    p: Params,
    rng: ChaCha8Rng,
}

impl MiFgsm {
    /// The attack with settings `p` (from a config [`super::build`] validated),
    /// drawing from its own stream `rng` in the order the module docs give.
    pub(crate) fn new(p: Params, rng: ChaCha8Rng) -> Self {
        MiFgsm { p, rng }
    }
}

impl Attack for MiFgsm {
    fn method(&self) -> super::Method {
        super::Method::Mifgsm
    }
    fn eps(&self) -> f32 {
        self.p.common.eps
    }

    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation {
        rows(victim, obs);
        let d = victim.obs_dim();
        let (eps, alpha, decay) = (self.p.common.eps, self.p.common.alpha, self.p.decay);
        let target = super::reference(victim, obs, self.p.common.reference, &mut self.rng);
        let mut adv = gaussian_start(&mut self.rng, obs, self.p.start_std, eps);
        let mut m = vec![0.0f32; obs.len()];
        for _ in 0..self.p.common.steps {
            let mut g = sqdist_grad_unit(victim, &adv, &target);
            normalise_rows_l1mean(&mut g, d);
            for (mi, gi) in m.iter_mut().zip(&g) {
                *mi = decay * *mi + *gi;
            }
            sign_step(obs, &mut adv, &m, alpha, eps);
        }
        Perturbation::plain(adv)
    }
}
