//! EOT-PGD: PGD whose gradient is summed over several stochastic passes
//! (Expectation over Transformation).
//!
//! Paper: Liu et al., "Adv-BNN: Improved Adversarial Defense through Robust
//! Bayesian Neural Network", ICLR 2019 (arXiv:1810.01279), and the comment on
//! it (arXiv:1907.00895) that torchattacks `EOTPGD` implements; EOT itself is
//! Athalye et al., "Synthesizing Robust Adversarial Examples", ICML 2018.
//! Distance measure: L-inf.
//!
//! Arguments (from [`AttackConfig`]): `eps` (0.125), `alpha_frac` (0.25, so
//! alpha = eps/4), `steps` (10), `eotpgd.iter` (2), `eotpgd.noise` (Observation),
//! `eotpgd.std` (0.25, as a fraction of eps); random start always on
//! (torchattacks' default).
//!
//! Update: `adv_0 = Proj(s + U(-eps, eps))`; for each step
//! `G = sum_{k < eot_iter} grad J_k(adv)`, `adv <- Proj(adv + alpha *
//! sign(G))` (the sum and the mean have the same sign, as torchattacks notes).
//!
//! Adaptation choices (notes: "with a deterministic victim EOT-PGD equals PGD
//! unless the expectation is over something random"):
//! - default `eotpgd.noise = Observation`: `J_k(adv) = |mu(adv + sigma z_k) -
//!   a|^2`, `z_k ~ N(0, I)`, `sigma = eot_std * eps` (default eps/4 =
//!   0.03125, one PGD step, so the gradient is smoothed over the scale a step
//!   moves). The noisy point is not projected (it is the victim's input
//!   transformation, not an iterate); the gradient with respect to `adv`
//!   equals the gradient at the noisy point;
//! - alternative `eotpgd.noise = Policy`: `J_k(adv) = |mu(adv) + std * xi_k -
//!   a|^2`, `xi_k ~ N(0, I)` (a sampled perturbed action, the Gaussian
//!   policy's own randomness), computed as a squared distance to the target
//!   `a - std * xi_k`;
//! - `a = mu(s)`, the clean mean action (constant), in both modes;
//! - gradients of the passes are added in pass order; sign(0) = 0; no [0, 1]
//!   clamp;
//! - draw order: n * obs_dim uniforms, row-major (the start); then per step,
//!   per pass: n * obs_dim normals (Observation; none if sigma = 0) or
//!   n * act_dim normals (Policy), row-major.

use super::{normals, rows, sign_step, sqdist_grad_unit, uniform_start, Attack, AttackConfig, EotNoise, Perturbation, Victim};
use rand_chacha::ChaCha8Rng;

/// EOT-PGD's settings (`attack.eotpgd`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Expectation {
    /// Stochastic gradient passes averaged per step (torchattacks eot_iter: 2).
    pub iter: usize,
    /// What the expectation is over (default: observation noise).
    pub noise: EotNoise,
    /// Observation-noise std as a fraction of eps (default 0.25, one step alpha).
    pub std: f32,
}

impl Default for Expectation {
    fn default() -> Self {
        Expectation { iter: 2, noise: EotNoise::Observation, std: 0.25 }
    }
}

/// Its entry in the attack registry (`attack::registry`).
pub(crate) const DESCRIPTOR: super::Descriptor =
    super::Descriptor { name: "eotpgd", label: "EOT-PGD", network: None, critic: false, build: Some(build) };

fn build(cfg: &super::AttackConfig, rng: ChaCha8Rng, _: Option<super::Learned>) -> Result<Box<dyn Attack>, super::AttackError> {
    Ok(Box::new(EotPgd::new(Params::of(cfg), rng)))
}

/// EotPgd's arguments (from [`AttackConfig`], by [`Params::of`]).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Params {
    /// The budget, step size, iterations and reference action ([`super::Iterative`]).
    pub(crate) common: super::Iterative,
    /// Stochastic gradient passes per step (`eotpgd.iter`).
    pub(crate) iter: usize,
    /// What the expectation is over (`eotpgd.noise`).
    pub(crate) noise: EotNoise,
    /// Observation-noise std as a fraction of eps (`eotpgd.std`).
    pub(crate) std: f32,
}

impl Params {
    /// The settings of `c` this attack reads.
    pub(crate) fn of(c: &AttackConfig) -> Self {
        Params { common: super::Iterative::of(c), iter: c.eotpgd.iter, noise: c.eotpgd.noise, std: c.eotpgd.std }
    }
}

/// PGD with an expectation over random passes.
pub(crate) struct EotPgd {
    p: Params,
    rng: ChaCha8Rng,
}

impl EotPgd {
    /// The attack with settings `p` (from a config [`super::build`] validated),
    /// drawing from its own stream `rng` in the order the module docs give.
    pub(crate) fn new(p: Params, rng: ChaCha8Rng) -> Self {
        EotPgd { p, rng }
    }
}

impl Attack for EotPgd {
    fn method(&self) -> super::Method {
        super::Method::Eotpgd
    }
    fn eps(&self) -> f32 {
        self.p.common.eps
    }

    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation {
        let n = rows(victim, obs);
        let na = victim.act_dim();
        let (eps, alpha) = (self.p.common.eps, self.p.common.alpha);
        let sigma = self.p.std * eps;
        let target = super::reference(victim, obs, self.p.common.reference, &mut self.rng);
        let std = match self.p.noise {
            EotNoise::Policy => {
                let s = victim.std();
                assert_eq!(s.len(), na, "victim std has the wrong length");
                s
            }
            EotNoise::Observation => vec![],
        };
        let mut adv = uniform_start(&mut self.rng, obs, eps);
        let mut sum = vec![0.0f32; obs.len()];
        for _ in 0..self.p.common.steps {
            sum.iter_mut().for_each(|v| *v = 0.0);
            for _ in 0..self.p.iter {
                let g = match self.p.noise {
                    EotNoise::Observation => {
                        if sigma == 0.0 {
                            sqdist_grad_unit(victim, &adv, &target)
                        } else {
                            let z = normals(&mut self.rng, obs.len());
                            let x: Vec<f32> = adv.iter().zip(&z).map(|(&a, &zi)| a + sigma * zi).collect();
                            sqdist_grad_unit(victim, &x, &target)
                        }
                    }
                    EotNoise::Policy => {
                        let xi = normals(&mut self.rng, n * na);
                        let t: Vec<f32> = target.iter().zip(&xi).enumerate().map(|(k, (&a, &x))| a - std[k % na] * x).collect();
                        sqdist_grad_unit(victim, &adv, &t)
                    }
                };
                for (s, gi) in sum.iter_mut().zip(&g) {
                    *s = *s + *gi;
                }
            }
            sign_step(obs, &mut adv, &sum, alpha, eps);
        }
        Perturbation::plain(adv)
    }
}
