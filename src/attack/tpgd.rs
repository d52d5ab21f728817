//! TPGD: PGD on the KL divergence between the perturbed and the clean policy.
//!
//! Paper: Zhang et al., "Theoretically Principled Trade-off between
//! Robustness and Accuracy" (TRADES), ICML 2019 (arXiv:1901.08573);
//! torchattacks `TPGD`. Distance measure: L-inf.
//!
//! Arguments (from [`AttackConfig`]): `eps` (0.125), `alpha_frac` (0.25, so
//! alpha = eps/4), `steps` (10; torchattacks' own default is 7, the notes fix
//! 10 for all iterative baselines), `tpgd_start_std` (0.001, torchattacks).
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

/// KL-loss PGD.
pub(crate) struct Tpgd {
    cfg: AttackConfig,
    rng: ChaCha8Rng,
}

impl Tpgd {
    /// The attack with settings `cfg` (unchecked; [`super::build`] validates them),
    /// drawing from its own stream `rng` in the order the module docs give.
    pub(crate) fn new(cfg: AttackConfig, rng: ChaCha8Rng) -> Self {
        Tpgd { cfg, rng }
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
    fn config(&self) -> &AttackConfig {
        &self.cfg
    }

    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation {
        rows(victim, obs);
        let (eps, alpha) = (self.cfg.eps, self.cfg.alpha());
        let target = super::reference(victim, obs, self.cfg.reference, &mut self.rng);
        let w = kl_weights(&victim.std());
        assert_eq!(w.len(), victim.act_dim(), "victim std has the wrong length");
        let mut adv = gaussian_start(&mut self.rng, obs, self.cfg.tpgd_start_std, eps);
        for _ in 0..self.cfg.steps {
            let g = victim.sqdist_grad(&adv, &target, &w).1;
            sign_step(obs, &mut adv, &g, alpha, eps);
        }
        Perturbation::plain(adv)
    }
}
