//! TPGD: PGD on the KL divergence between the perturbed and the clean policy.
//!
//! Paper: Zhang et al., "Theoretically Principled Trade-off between
//! Robustness and Accuracy" (TRADES), ICML 2019 (arXiv:1901.08573);
//! torchattacks `TPGD`. Distance measure: L-inf.
//!
//! Arguments (from [`AttackConfig`]): `eps` (0.125), `alpha_frac` (0.25, so
//! alpha = eps/4), `steps` (10; torchattacks' own default is 7, the notes fix
//! 10 for all iterative baselines), `tpgd.start_std` (0.001, torchattacks).
//!
//! Update: `adv_0 = Proj(s + 0.001 * N(0, I))`; for each step
//! `adv <- Proj(adv + alpha * sign(grad KL(pi(.|s) || pi(.|adv))))`.
//!
//! Adaptation choices:
//! - the distribution: torchattacks compares softmax outputs of a classifier;
//!   here the victim is the Gaussian policy `N(mu(x), diag(std^2))` with a
//!   state-independent std, for which `KL(pi(.|s) || pi(.|x)) = sum_j
//!   (mu_j(x) - mu_j(s))^2 / (2 std_j^2)` (the log-std and variance-ratio
//!   terms cancel; the KL is symmetric here). It is computed by
//!   `Victim::sqdist_grad` with `w_j = 1 / (2 std_j^2)`; `std` is read once per
//!   call;
//! - torchattacks does not project the start; it is projected here (a no-op
//!   unless a draw exceeds eps / 0.001 = 125 sigma);
//! - sign(0) = 0; no [0, 1] clamp;
//! - draw order: n * obs_dim normals, row-major (the start), nothing after.

use super::{gaussian_start, rows, sign_step, Attack, AttackConfig, Perturbation, Victim};
use rand_chacha::ChaCha8Rng;

/// TPGD's settings (`attack.tpgd`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Start {
    /// Std of the Gaussian start `s + std * N(0, I)` (torchattacks: 0.001).
    pub start_std: f32,
}

impl Default for Start {
    fn default() -> Self {
        Start { start_std: 0.001 }
    }
}

/// Its entry in the attack registry (`attack::registry`).
pub(crate) const DESCRIPTOR: super::Descriptor =
    super::Descriptor { name: "tpgd", label: "TPGD", network: None, critic: false, build: Some(build) };

fn build(cfg: &super::AttackConfig, rng: ChaCha8Rng, _: Option<super::Learned>) -> Result<Box<dyn Attack>, super::AttackError> {
    Ok(Box::new(Tpgd::new(Params::of(cfg), rng)))
}

/// Tpgd's arguments (from [`AttackConfig`], by [`Params::of`]).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Params {
    /// The budget, step size, iterations and reference action ([`super::Iterative`]).
    pub(crate) common: super::Iterative,
    /// Std of the Gaussian start s + std * N(0, I) (`tpgd.start_std`).
    pub(crate) start_std: f32,
}

impl Params {
    /// The settings of `c` this attack reads.
    pub(crate) fn of(c: &AttackConfig) -> Self {
        Params { common: super::Iterative::of(c), start_std: c.tpgd.start_std }
    }
}

/// KL-loss PGD.
pub(crate) struct Tpgd {
    p: Params,
    rng: ChaCha8Rng,
}

impl Tpgd {
    /// The attack with settings `p` (from a config [`super::build`] validated),
    /// drawing from its own stream `rng` in the order the module docs give.
    pub(crate) fn new(p: Params, rng: ChaCha8Rng) -> Self {
        Tpgd { p, rng }
    }
}

/// The KL weights `1 / (2 std_j^2)` of a Gaussian policy with std `std`.
pub(crate) fn kl_weights(std: &[f32]) -> Vec<f32> {
    std.iter().map(|&s| 1.0 / (2.0 * (s * s))).collect()
}

impl Attack for Tpgd {
    fn method(&self) -> super::Method {
        super::Method::Tpgd
    }
    fn eps(&self) -> f32 {
        self.p.common.eps
    }

    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation {
        rows(victim, obs);
        let (eps, alpha) = (self.p.common.eps, self.p.common.alpha);
        let target = super::reference(victim, obs, self.p.common.reference, &mut self.rng);
        let w = kl_weights(&victim.std());
        assert_eq!(w.len(), victim.act_dim(), "victim std has the wrong length");
        let mut adv = gaussian_start(&mut self.rng, obs, self.p.start_std, eps);
        for _ in 0..self.p.common.steps {
            let g = victim.sqdist_grad(&adv, &target, &w).1;
            sign_step(obs, &mut adv, &g, alpha, eps);
        }
        Perturbation::plain(adv)
    }
}
