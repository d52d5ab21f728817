//! NI-FGSM: MI-FGSM with the gradient taken at the Nesterov look-ahead point.
//!
//! Paper: Lin et al., "Nesterov Accelerated Gradient and Scale Invariance for
//! Adversarial Attacks", ICLR 2020 (arXiv:1908.06281); torchattacks `NIFGSM`.
//! Distance measure: L-inf.
//!
//! Arguments (from [`AttackConfig`](super::AttackConfig)): `eps` (0.125), `alpha_frac` (0.25, so
//! alpha = eps/4), `steps` (10), `decay` (1.0), `grad_start_std` (0.001).
//!
//! Update, from `adv_0` (below), for each step:
//! `x_nes = adv + decay * alpha * m` (the raw momentum, not its sign, as in
//! torchattacks), `g = grad J(x_nes, a)`, `m <- decay * m + g / mean_j |g_j|`
//! per row, `adv <- Proj(adv + alpha * sign(m))`; `J(x, a) = |mu(x) - a|^2`,
//! `a = mu(s)` the clean mean (constant). The look-ahead point is not
//! projected (torchattacks does not project it either); only `adv` is.
//!
//! Adaptation choices:
//! - zero gradient at the clean point: the first look-ahead point equals
//!   `adv_0` (momentum 0), so `adv_0 = Proj(s + grad_start_std * N(0, I))`
//!   (std 0.001) instead of `s`;
//! - the gradient with respect to `adv` at `x_nes` equals the gradient at
//!   `x_nes` (the shift is constant);
//! - per-sample normalisation by the row's mean |g|; zero mean -> zero
//!   normalised gradient; sign(0) = 0; no [0, 1] clamp;
//! - draw order: n * obs_dim normals, row-major (the start), nothing after.

use super::{gaussian_start, normalise_rows_l1mean, rows, sign_step, sqdist_grad_unit, Attack, Perturbation, Victim};
use rand_chacha::ChaCha8Rng;

/// Its entry in the attack registry (`attack::registry`).
pub(crate) const DESCRIPTOR: super::Descriptor =
    super::Descriptor { name: "nifgsm", label: "NI-FGSM", network: None, critic: false, build: Some(build) };

fn build(cfg: &super::AttackConfig, rng: ChaCha8Rng, _: Option<super::Learned>) -> Result<Box<dyn Attack>, super::AttackError> {
    // NI-FGSM reads its own decay, and the rest as MI-FGSM does.
    let p = super::mifgsm::Params { decay: cfg.nifgsm.decay, ..super::mifgsm::Params::of(cfg) };
    Ok(Box::new(NiFgsm::new(p, rng)))
}

/// NI-FGSM's arguments are MI-FGSM's: the Nesterov look-ahead is its only change.
pub(crate) type Params = super::mifgsm::Params;

/// Nesterov iterative FGSM.
pub(crate) struct NiFgsm {
    p: Params,
    rng: ChaCha8Rng,
}

impl NiFgsm {
    /// The attack with settings `p` (from a config [`super::build`] validated),
    /// drawing from its own stream `rng` in the order the module docs give.
    pub(crate) fn new(p: Params, rng: ChaCha8Rng) -> Self {
        NiFgsm { p, rng }
    }
}

impl Attack for NiFgsm {
    fn method(&self) -> super::Method {
        super::Method::Nifgsm
    }
    fn eps(&self) -> f32 {
        self.p.common.eps
    }

    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation {
        rows(victim, obs);
        let d = victim.obs_dim();
        let (eps, alpha, decay) = (self.p.common.eps, self.p.common.alpha, self.p.decay);
        let la = decay * alpha;
        let target = super::reference(victim, obs, self.p.common.reference, &mut self.rng);
        let mut adv = gaussian_start(&mut self.rng, obs, self.p.start_std, eps);
        let mut m = vec![0.0f32; obs.len()];
        for _ in 0..self.p.common.steps {
            let nes: Vec<f32> = adv.iter().zip(&m).map(|(&x, &mi)| x + la * mi).collect();
            let mut g = sqdist_grad_unit(victim, &nes, &target);
            normalise_rows_l1mean(&mut g, d);
            for (mi, gi) in m.iter_mut().zip(&g) {
                *mi = decay * *mi + *gi;
            }
            sign_step(obs, &mut adv, &m, alpha, eps);
        }
        Perturbation::plain(adv)
    }
}
