//! DI2-FGSM: iterative FGSM on randomly transformed inputs ("input diversity").
//!
//! Paper: Xie et al., "Improving Transferability of Adversarial Examples with
//! Input Diversity", CVPR 2019 (arXiv:1803.06978); torchattacks `DIFGSM`.
//! Distance measure: L-inf.
//!
//! Arguments (from [`AttackConfig`]): `eps` (0.125), `alpha_frac` (0.25, so
//! alpha = eps/4), `steps` (10), `di2fgsm.decay` (0.0: torchattacks' default, no
//! momentum), `di2fgsm.resize` (0.9), `di2fgsm.prob` (0.5), `grad_start_std` (0.001),
//! `di2fgsm.transform` (`State`).
//! torchattacks' `random_start` (default False) is not offered: the start
//! below replaces it.
//!
//! Update, from `adv_0` (below), for each step: `x = T(adv)` with probability
//! `di2fgsm.prob`, else `x = adv`; `g = dJ(x, a)/d adv` (the chain rule through
//! `T`), `g <- g / mean_j |g_j|` per row, `m <- di_decay * m + g`,
//! `adv <- Proj(adv + alpha * sign(m))`; `J(x, a) = |mu(x) - a|^2`,
//! `a = mu(s)` the clean mean (constant).
//!
//! Adaptation choices:
//! - the transform. torchattacks resizes the image to a random size
//!   `rnd in [0.9 W, W)` and zero-pads it back to `W` at a random offset: the
//!   content shrinks by a random factor and moves by a random amount into a
//!   blank border. A state vector has no spatial axis, so the analogue is
//!   `T(x) = r * x + (1 - r) * u`: a random rescale `r ~ U[di_resize, 1)` (one
//!   per row; in normalised units this shrinks the state towards the running
//!   mean, as resizing shrinks the content) plus a random shift `u_j ~
//!   U(-1, 1)` per dimension scaled by the removed share `1 - r` (the random
//!   "padding" offset; at most 0.1 normalised units with the default, below
//!   eps). Its Jacobian is `r * I`, so `g = r * grad J(T(adv))`;
//! - `di2fgsm.transform: Bounded` (not torchattacks') transforms the perturbation
//!   instead of the state, `T(x) = s + r (x - s) + (1 - r) eps u`, so the
//!   point the gradient is taken at stays in the eps-ball; the default
//!   shrinks the whole state by up to 10%, which in normalised units moves it
//!   by far more than eps (and towards the running mean, which is why this
//!   attack leads the gradient baselines). Same Jacobian `r I`, same draws;
//! - the coin is drawn per row (per sample, as in the paper's `T(X; p)`), not
//!   once per batch as torchattacks' implementation does;
//! - zero gradient at the clean point: untransformed rows at the first step
//!   would have zero gradient at `s`, so `adv_0 = Proj(s + grad_start_std *
//!   N(0, I))` (std 0.001);
//! - per-sample normalisation by the row's mean |g| (kept as in torchattacks,
//!   though with decay 0 it does not change the sign); zero mean -> zero;
//!   sign(0) = 0; no [0, 1] clamp;
//! - draw order: n * obs_dim normals, row-major (the start); then at each step,
//!   for each row in order: one uniform (the coin, transform if `< di_prob`),
//!   and only for transformed rows one uniform for `r` followed by obs_dim
//!   uniforms for `u`.

use super::{
    gaussian_start, normalise_rows_l1mean, rows, sign_step, sqdist_grad_unit, uniform01, uniform_sym, Attack, AttackConfig, DiTransform,
    Perturbation, Victim,
};
use rand_chacha::ChaCha8Rng;

/// DI2-FGSM's settings (`attack.di2fgsm`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Diversity {
    /// Momentum decay (torchattacks DIFGSM: 0.0, i.e. no momentum).
    pub decay: f32,
    /// Probability of transforming the input at each step (torchattacks: 0.5).
    pub prob: f32,
    /// Smallest rescale factor r in `[resize, 1)` (torchattacks resize_rate: 0.9).
    pub resize: f32,
    /// What the transform acts on (default: the state).
    #[serde(skip_serializing_if = "DiTransform::is_state")]
    pub transform: DiTransform,
}

impl Default for Diversity {
    fn default() -> Self {
        Diversity { decay: 0.0, prob: 0.5, resize: 0.9, transform: DiTransform::State }
    }
}

/// Its entry in the attack registry (`attack::registry`).
pub(crate) const DESCRIPTOR: super::Descriptor =
    super::Descriptor { name: "di2fgsm", label: "DI2-FGSM", network: None, critic: false, build: Some(build) };

fn build(cfg: &super::AttackConfig, rng: ChaCha8Rng, _: Option<super::Learned>) -> Result<Box<dyn Attack>, super::AttackError> {
    Ok(Box::new(Di2Fgsm::new(Params::of(cfg), rng)))
}

/// Di2Fgsm's arguments (from [`AttackConfig`], by [`Params::of`]).
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Params {
    /// The budget, step size, iterations and reference action ([`super::Iterative`]).
    pub(crate) common: super::Iterative,
    /// Std of the Gaussian start, as a fraction of eps (`grad_start_std`).
    pub(crate) start_std: f32,
    /// Momentum decay (`di2fgsm.decay`; torchattacks DIFGSM: 0, none).
    pub(crate) decay: f32,
    /// Probability of transforming the input at each step (`di2fgsm.prob`).
    pub(crate) prob: f32,
    /// Smallest rescale factor (`di2fgsm.resize`).
    pub(crate) resize: f32,
    /// What the transform acts on (`di2fgsm.transform`).
    pub(crate) transform: DiTransform,
}

impl Params {
    /// The settings of `c` this attack reads.
    pub(crate) fn of(c: &AttackConfig) -> Self {
        Params {
            common: super::Iterative::of(c),
            start_std: c.grad_start_std,
            decay: c.di2fgsm.decay,
            prob: c.di2fgsm.prob,
            resize: c.di2fgsm.resize,
            transform: c.di2fgsm.transform,
        }
    }
}

/// Diverse-input iterative FGSM.
pub(crate) struct Di2Fgsm {
    p: Params,
    rng: ChaCha8Rng,
}

impl Di2Fgsm {
    /// The attack with settings `p` (from a config [`super::build`] validated),
    /// drawing from its own stream `rng` in the order the module docs give.
    pub(crate) fn new(p: Params, rng: ChaCha8Rng) -> Self {
        Di2Fgsm { p, rng }
    }
}

impl Attack for Di2Fgsm {
    fn method(&self) -> super::Method {
        super::Method::Di2fgsm
    }
    fn eps(&self) -> f32 {
        self.p.common.eps
    }

    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation {
        let n = rows(victim, obs);
        let d = victim.obs_dim();
        let (eps, alpha, decay) = (self.p.common.eps, self.p.common.alpha, self.p.decay);
        let (prob, lo) = (self.p.prob, self.p.resize);
        let target = super::reference(victim, obs, self.p.common.reference, &mut self.rng);
        let mut adv = gaussian_start(&mut self.rng, obs, self.p.start_std, eps);
        let mut m = vec![0.0f32; obs.len()];
        let mut x = vec![0.0f32; obs.len()];
        let mut scale = vec![1.0f32; n];
        for _ in 0..self.p.common.steps {
            for i in 0..n {
                let (a, xi) = (&adv[i * d..(i + 1) * d], &mut x[i * d..(i + 1) * d]);
                if uniform01(&mut self.rng) < prob {
                    let r = lo + (1.0 - lo) * uniform01(&mut self.rng);
                    let share = 1.0 - r;
                    let si = &obs[i * d..(i + 1) * d];
                    for j in 0..d {
                        let u = uniform_sym(&mut self.rng, 1.0);
                        xi[j] = match self.p.transform {
                            DiTransform::State => r * a[j] + share * u,
                            DiTransform::Bounded => si[j] + r * (a[j] - si[j]) + share * (eps * u),
                        };
                    }
                    scale[i] = r;
                } else {
                    xi.copy_from_slice(a);
                    scale[i] = 1.0;
                }
            }
            let mut g = sqdist_grad_unit(victim, &x, &target);
            for i in 0..n {
                if scale[i] != 1.0 {
                    for v in &mut g[i * d..(i + 1) * d] {
                        *v = scale[i] * *v;
                    }
                }
            }
            normalise_rows_l1mean(&mut g, d);
            for (mi, gi) in m.iter_mut().zip(&g) {
                *mi = decay * *mi + *gi;
            }
            sign_step(obs, &mut adv, &m, alpha, eps);
        }
        Perturbation::plain(adv)
    }
}
