//! AGMR: Adaptive Gradient-Masked Reinforcement attack (the paper's method).
//!
//! Paper: the AGMR paper (Zhang et al.), Methodology, Eq. 6-10 and
//! Algorithm 1. Distance measure: L-inf (`|eta_j| <= eps`; in fact
//! `|eta_j| <= sigmoid(1) * eps ~ 0.731 eps`).
//!
//! The adversarial policy (Eq. 6):
//! `nu(.|s, mu) = eps * M_soft(s) * sign(grad_s J(s', a))`, with
//! - `M(s) ~ Bernoulli(p(s))` per dimension, `p(s) = sigmoid(f(s))`, `f` the
//!   mask network 34 -> 64 -> 64 -> 64 -> 34 (Table "Hyperparameters":
//!   3 x 64 FC layers);
//! - `s' = s + scale * N(0, I)`, `scale` in (0, 1];
//! - `J(x, a) = |mu(x) - a|^2`, `a` the victim's action at the clean state;
//! - `g = grad_s J(s', a)` (Eq. 7), split into `M g` and `(1 - M) g` (Eq. 8);
//! - `gc = |M g|_p / |M|_p`, `gr = |(1 - M) g|_p / |1 - M|_p` (Eq. 9);
//! - `beta = sigmoid(gc / (gc + gr))` (Eq. 10);
//! - `M_soft = beta M + (1 - beta)(1 - M)`, `eta = eps * M_soft * sign(g)`.
//!
//! The adversary's action (whose log-probability PPO uses) is the mask `M`;
//! given `M` and the noise draw, `eta` is a deterministic function.
//!
//! Arguments (from [`AttackConfig`]): `eps` (0.125), `agmr.scale` (0.1),
//! `agmr.p` (2), `agmr.sample` (true), `agmr.sample_action` (false),
//! `agmr.beta` ([`BetaRule::Paper`]).
//!
//! Adaptation choices (the paper does not say):
//! - hidden activation LeakyReLU(0.01), output sigmoid: the victim's
//!   raisimGymTorch MLP uses LeakyReLU, and the adversary's 3 x 64 network
//!   was presumably built with the same module; LeakyReLU also keeps the
//!   forward pass free of transcendentals (only the output sigmoid uses
//!   `libm::expf`);
//! - weights are stored PyTorch-style, `w` [out, in] row-major, and each
//!   output is `acc = b_j; acc = acc + x_k * w_jk` for k = 0, 1, ... with
//!   separate multiply and add — the same order as src/nn's kernel, so a
//!   mask network trained with src/nn gives the same bits here;
//! - `scale` default 0.1: Eq. 6 asks for a "small" value in (0, 1]; in
//!   normalised units (unit running variance) 0.1 is small against the state's
//!   spread and of the order of eps = 0.125, so the gradient is probed where
//!   the attack actually lands. In the locally linear regime `g ~ 2 J^T J
//!   (s' - s)` and `sign(g)` does not depend on the scale at all, so the value
//!   matters only through the policy's curvature. `s'` is only the point the
//!   gradient is taken at; it is not projected and never fed to the victim;
//! - `a` = the clean MEAN action `mu(s)` by default (deterministic, like every
//!   baseline's label); `agmr.sample_action = true` uses `a ~ N(mu(s), std^2)`,
//!   the literal `a ~ mu(.|s)` of Eq. 6. `a` is a constant (not differentiated);
//! - `p` default 2: Eq. 9's `|x|_p / |M|_p` is the order-p power mean of |g|
//!   over the selected dimensions for every p (|M|_p = k^(1/p)), so the text's
//!   "normalised by the number of dimensions" holds for any p; 2 is
//!   `torch.norm`'s default and the RMS gradient per dimension. p = 1 (mean
//!   |g|) and p = inf (max |g|) are supported; other p use `libm::powf`;
//! - the mask is SAMPLED by default (the paper's policy is stochastic, and
//!   training needs samples); `agmr.sample = false` takes the mode
//!   `M_j = [p_j(s) > 0.5]`, a deterministic evaluation mode;
//! - Bernoulli sampling: `M_j = [u_j < p_j]`, `u_j` a 24-bit uniform in [0, 1);
//! - degenerate cases: an empty selection (`M` all zeros gives `|M|_p = 0`, or
//!   all ones gives `|1 - M|_p = 0`) has norm ratio 0, so M all ones gives
//!   `beta = sigmoid(1)` when `g != 0` and M all zeros gives
//!   `beta = sigmoid(0) = 0.5`; when `gc + gr = 0` (g = 0 on every dimension)
//!   or the ratio is not finite, the ratio is defined as 1/2 (critical and
//!   redundant equally informative; the limit along gc = gr), so
//!   `beta = sigmoid(0.5)` — eta is 0 there anyway since sign(0) = 0;
//! - Eq. 10 is implemented as written, so `beta` lies in
//!   [0.5, sigmoid(1) ~ 0.731], never near 1 as the text after Eq. 10 claims.
//!   [`BetaRule::Centered`] (`beta = sigmoid(gain * (r - 1/2))`, range
//!   (0, 1) symmetric about 1/2) realises the described behaviour; it is
//!   offered behind the explicit config flag `agmr.beta` and is OFF by default;
//! - masked dimensions get exactly `|eta_j| = fl(eps * beta)` and unmasked
//!   ones `fl(eps * fl(1 - beta))` wherever `g_j != 0` (`M_soft` is computed
//!   literally, `beta*1 + (1-beta)*0 = beta` exactly); no [0, 1] clamp;
//! - draw order per `perturb` call: n * obs_dim uniforms (mask, only when
//!   sampling), then n * obs_dim normals (the s' noise), then n * act_dim
//!   normals (only when `agmr.sample_action`), all row-major.
//!
//! Log-probabilities (for the PPO trainer): with logits `z = f(s)`,
//! `log P(M | s) = sum_j -(m_j softplus(-z_j) + (1 - m_j) softplus(z_j))`,
//! summed in index order, `softplus(x) = max(x, 0) + log1pf(expf(-|x|))`
//! (libm); the entropy is `sum_j p_j softplus(-z_j) + (1 - p_j) softplus(z_j)`.

use super::{normals, project, rows, sign, uniform01, Attack, AttackConfig, AttackError, Perturbation, Victim};
use crate::error::ensure;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// AGMR's settings (`attack.agmr`), which its fixed-mask bounds read too.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgmrSettings {
    /// Noise scale of `s' = s + scale * N(0, I)` in Eq. 6, in (0, 1] (default 0.1).
    pub scale: f32,
    /// The p of the L_p norms in Eq. 9, >= 1 or inf (default 2).
    pub p: f32,
    /// Draw `M(s) ~ Bernoulli(p(s))` (true, default) or take the mode `p(s) > 0.5` (false).
    pub sample: bool,
    /// Reference action a = the clean mean mu(s) (false, default) or a sample `a ~ mu(.|s)` (true).
    pub sample_action: bool,
    /// How beta is computed from the gradient norms (default: Eq. 10 as written).
    pub beta: BetaRule,
}

impl Default for AgmrSettings {
    fn default() -> Self {
        AgmrSettings { scale: 0.1, p: 2.0, sample: true, sample_action: false, beta: BetaRule::Paper }
    }
}

/// Its entry in the attack registry (`attack::registry`).
pub(crate) const DESCRIPTOR: super::Descriptor =
    super::Descriptor { name: "agmr", label: "AGMR", network: Some(super::Network::Mask), critic: false, build: Some(build) };

fn build(cfg: &super::AttackConfig, rng: ChaCha8Rng, learned: Option<super::Learned>) -> Result<Box<dyn Attack>, super::AttackError> {
    match learned {
        Some(super::Learned::Mask(policy)) => Ok(Box::new(Agmr::new(Params::of(cfg), rng, policy))),
        other => Err(super::registry::no_network(super::Method::Agmr, other)),
    }
}

/// Hidden widths of the paper's mask network (3 x 64 FC layers).
pub(crate) const PAPER_HIDDEN: [usize; 3] = [64, 64, 64];
/// Negative slope of the hidden LeakyReLU (PyTorch's default).
pub(crate) const LEAKY_SLOPE: f32 = 0.01;

/// How beta is computed from the norm ratio `r = gc / (gc + gr)` in [0, 1].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum BetaRule {
    /// Eq. 10 as written: `beta = sigmoid(r)`, in [0.5, 0.731].
    Paper,
    /// Not the paper: `beta = sigmoid(gain * (r - 1/2))`, in (0, 1).
    Centered {
        /// Steepness of the sigmoid around r = 1/2 (> 0).
        gain: f32,
    },
}

/// The numeric parameters of one AGMR perturbation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AgmrParams {
    /// L-inf budget.
    pub eps: f32,
    /// Noise scale of s' = s + scale * N(0, I).
    pub scale: f32,
    /// p of the L_p norms of Eq. 9 (>= 1, or inf).
    pub p: f32,
    /// Eq. 10 or the optional alternative.
    pub beta: BetaRule,
}

/// One fully connected layer, PyTorch layout: `y = x W^T + b`.
#[derive(Clone, Debug, PartialEq)]
pub struct MaskLayer {
    /// Input width.
    pub in_dim: usize,
    /// Output width.
    pub out_dim: usize,
    /// `[out_dim, in_dim]`, row-major.
    pub w: Vec<f32>,
    /// `[out_dim]`.
    pub b: Vec<f32>,
}

/// The AGMR mask network: linear layers with LeakyReLU between them and a
/// sigmoid on the output, which gives the per-dimension Bernoulli
/// probabilities p(s). Its output width equals its input width (obs_dim).
#[derive(Clone, Debug, PartialEq)]
pub struct AgmrPolicy {
    /// The layers, input first; LeakyReLU between them, sigmoid after the last.
    pub layers: Vec<MaskLayer>,
    /// Negative slope of the hidden LeakyReLUs.
    pub(crate) slope: f32,
}

impl AgmrPolicy {
    /// A network from its layers (e.g. copied from a src/nn `Mlp`, whose
    /// weights have the same [out, in] layout); checks the shapes.
    pub fn new(layers: Vec<MaskLayer>, slope: f32) -> Result<Self, AttackError> {
        ensure!(!layers.is_empty(), AttackError::BadNetwork, "AGMR mask network has no layers");
        for (l, layer) in layers.iter().enumerate() {
            ensure!(
                layer.w.len() == layer.in_dim * layer.out_dim,
                AttackError::BadNetwork,
                "AGMR mask layer {l}: weight has {} values, expected {} x {}",
                layer.w.len(),
                layer.out_dim,
                layer.in_dim
            );
            ensure!(layer.b.len() == layer.out_dim, AttackError::BadNetwork, "AGMR mask layer {l}: bias has the wrong length");
            if l > 0 {
                ensure!(
                    layer.in_dim == layers[l - 1].out_dim,
                    AttackError::BadNetwork,
                    "AGMR mask layer {l}: input width {} does not match the previous output {}",
                    layer.in_dim,
                    layers[l - 1].out_dim
                );
            }
        }
        let (i, o) = (layers[0].in_dim, layers[layers.len() - 1].out_dim);
        ensure!(
            i == o,
            AttackError::BadNetwork,
            "AGMR mask network maps {i} to {o} values; it must output one probability per input dimension"
        );
        Ok(AgmrPolicy { layers, slope })
    }

    /// The paper's architecture obs_dim -> 64 -> 64 -> 64 -> obs_dim with
    /// PyTorch's `nn.Linear` default initialisation, weights and biases
    /// `U(-1/sqrt(in), 1/sqrt(in))` ([`super::uniform_sym`]), drawn layer by
    /// layer, weight (row-major) then bias. For tests and benchmarks; the
    /// trainer may initialise differently and pass its layers to [`Self::new`].
    pub fn init(obs_dim: usize, rng: &mut ChaCha8Rng) -> Self {
        let mut dims = vec![obs_dim];
        dims.extend(PAPER_HIDDEN);
        dims.push(obs_dim);
        let layers = dims
            .windows(2)
            .map(|w| {
                let (i, o) = (w[0], w[1]);
                let bound = 1.0 / (i as f32).sqrt();
                let w: Vec<f32> = (0..i * o).map(|_| super::uniform_sym(rng, bound)).collect();
                let b: Vec<f32> = (0..o).map(|_| super::uniform_sym(rng, bound)).collect();
                MaskLayer { in_dim: i, out_dim: o, w, b }
            })
            .collect();
        AgmrPolicy { layers, slope: LEAKY_SLOPE }
    }

    /// Input (= output) width.
    pub(crate) fn obs_dim(&self) -> usize {
        self.layers[0].in_dim
    }

    /// The output logits z = f(s), n * obs_dim.
    pub fn logits(&self, obs: &[f32]) -> Vec<f32> {
        let d = self.obs_dim();
        assert_eq!(obs.len() % d, 0, "AGMR policy: obs length is not a multiple of {d}");
        let n = obs.len() / d;
        let last = self.layers.len() - 1;
        let mut h = obs.to_vec();
        for (l, layer) in self.layers.iter().enumerate() {
            let (ni, no) = (layer.in_dim, layer.out_dim);
            let mut y = vec![0.0f32; n * no];
            for r in 0..n {
                let x = &h[r * ni..(r + 1) * ni];
                let yr = &mut y[r * no..(r + 1) * no];
                for j in 0..no {
                    let wj = &layer.w[j * ni..(j + 1) * ni];
                    let mut acc = layer.b[j];
                    for k in 0..ni {
                        acc = acc + x[k] * wj[k];
                    }
                    yr[j] = if l < last && acc < 0.0 { acc * self.slope } else { acc };
                }
            }
            h = y;
        }
        h
    }

    /// The Bernoulli probabilities p(s) = sigmoid(z), n * obs_dim.
    pub fn probs(&self, obs: &[f32]) -> Vec<f32> {
        self.logits(obs).into_iter().map(sigmoid).collect()
    }

    /// Per-row log P(M = mask | s) (see the module doc for the formula).
    pub fn log_prob(&self, obs: &[f32], mask: &[f32]) -> Vec<f32> {
        bernoulli_log_prob(&self.logits(obs), mask, self.obs_dim())
    }

    /// Per-row entropy of the mask distribution.
    pub fn entropy(&self, obs: &[f32]) -> Vec<f32> {
        bernoulli_entropy(&self.logits(obs), self.obs_dim())
    }
}

/// The logistic sigmoid `1 / (1 + expf(-x))` (libm; the same expression as
/// src/nn's `sigmoid_f32`).
#[inline]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + libm::expf(-x))
}

/// `(softplus(-z), softplus(z))`, with `softplus(x) = log(1 + e^x) =
/// max(x, 0) + log1pf(expf(-|x|))` (libm, stable). The two share the term
/// `log1pf(expf(-|z|))`, computed once: the mask's log-probabilities,
/// entropy and KL need both at every element, and libm's calls are a
/// visible part of an adversary iteration.
#[inline]
pub(crate) fn softplus_pair(z: f32) -> (f32, f32) {
    let tail = libm::log1pf(libm::expf(-z.abs()));
    let (neg, pos) = (if -z > 0.0 { -z } else { 0.0 }, if z > 0.0 { z } else { 0.0 });
    (neg + tail, pos + tail)
}

/// Per-row Bernoulli log-probabilities of `mask` under `logits`
/// (`log p = -softplus(-z)`, `log(1 - p) = -softplus(z)`), summed in index order.
pub fn bernoulli_log_prob(logits: &[f32], mask: &[f32], dim: usize) -> Vec<f32> {
    assert_eq!(logits.len(), mask.len(), "log_prob: mask and logits differ in length");
    crate::nn::ops::per_row(logits.len() / dim, dim, |i| {
        let (z, m) = (&logits[i * dim..(i + 1) * dim], &mask[i * dim..(i + 1) * dim]);
        let mut acc = 0.0f32;
        for j in 0..dim {
            let (neg, pos) = softplus_pair(z[j]);
            acc = acc - (m[j] * neg + (1.0 - m[j]) * pos);
        }
        acc
    })
}

/// Per-row entropy `sum_j p_j softplus(-z_j) + (1 - p_j) softplus(z_j)`.
pub fn bernoulli_entropy(logits: &[f32], dim: usize) -> Vec<f32> {
    logits
        .chunks(dim)
        .map(|z| {
            let mut acc = 0.0f32;
            for &zj in z {
                let (p, (neg, pos)) = (sigmoid(zj), softplus_pair(zj));
                acc = acc + (p * neg + (1.0 - p) * pos);
            }
            acc
        })
        .collect()
}

/// `M_j = 1.0` if `u_j < p_j` else `0.0`, one `uniform01` per element in order.
pub fn sample_mask(probs: &[f32], rng: &mut ChaCha8Rng) -> Vec<f32> {
    probs.iter().map(|&p| if uniform01(rng) < p { 1.0 } else { 0.0 }).collect()
}

/// The mode of the mask distribution: `M_j = [p_j > 0.5]`.
pub fn mode_mask(probs: &[f32]) -> Vec<f32> {
    probs.iter().map(|&p| if p > 0.5 { 1.0 } else { 0.0 }).collect()
}

/// The L_p norm of `x`, summed in index order: p = 1 and p = 2 exactly
/// (`sqrt` is IEEE-exact), p = inf as max |x|, other p via `libm::powf`.
pub fn lp_norm(x: &[f32], p: f32) -> f32 {
    if p == 1.0 {
        let mut s = 0.0f32;
        for &v in x {
            s = s + v.abs();
        }
        s
    } else if p == 2.0 {
        let mut s = 0.0f32;
        for &v in x {
            s = s + v * v;
        }
        s.sqrt()
    } else if p == f32::INFINITY {
        let mut m = 0.0f32;
        for &v in x {
            if v.abs() > m {
                m = v.abs();
            }
        }
        m
    } else {
        let mut s = 0.0f32;
        for &v in x {
            s = s + libm::powf(v.abs(), p);
        }
        libm::powf(s, 1.0 / p)
    }
}

/// Eq. 7: `g = grad_s J(s', a)` at `s' = s + scale * noise` (noise n * obs_dim,
/// normally N(0, I) draws), `J = |mu(s') - a|^2`; `action` is `a` (n * act_dim).
pub fn agmr_grad(victim: &dyn Victim, obs: &[f32], action: &[f32], noise: &[f32], scale: f32) -> Vec<f32> {
    assert_eq!(noise.len(), obs.len(), "AGMR: noise has the wrong length");
    let x: Vec<f32> = obs.iter().zip(noise).map(|(&s, &z)| s + scale * z).collect();
    super::sqdist_grad_unit(victim, &x, action)
}

/// Eqs. 8-10 for one row: beta from the gradient `g` and the 0/1 mask `m`
/// (degenerate cases as in the module doc).
pub fn agmr_beta(g: &[f32], m: &[f32], p: f32, rule: BetaRule) -> f32 {
    assert_eq!(g.len(), m.len());
    let crit: Vec<f32> = g.iter().zip(m).map(|(&gj, &mj)| mj * gj).collect();
    let red: Vec<f32> = g.iter().zip(m).map(|(&gj, &mj)| (1.0 - mj) * gj).collect();
    let inv: Vec<f32> = m.iter().map(|&mj| 1.0 - mj).collect();
    let ratio = |num: f32, den: f32| if den > 0.0 { num / den } else { 0.0 };
    let gc = ratio(lp_norm(&crit, p), lp_norm(m, p));
    let gr = ratio(lp_norm(&red, p), lp_norm(&inv, p));
    let total = gc + gr;
    let mut r = if total > 0.0 { gc / total } else { 0.5 };
    if !r.is_finite() {
        r = 0.5;
    }
    match rule {
        BetaRule::Paper => sigmoid(r),
        BetaRule::Centered { gain } => sigmoid(gain * (r - 0.5)),
    }
}

/// Eq. 6 given g, the mask and beta per row: `eta = eps * M_soft * sign(g)`,
/// `M_soft = beta M + (1 - beta)(1 - M)` computed literally.
pub fn agmr_eta(g: &[f32], mask: &[f32], beta: &[f32], eps: f32, dim: usize) -> Vec<f32> {
    assert_eq!(g.len(), mask.len());
    assert_eq!(g.len(), beta.len() * dim);
    let mut eta = vec![0.0f32; g.len()];
    for (i, &b) in beta.iter().enumerate() {
        let nb = 1.0 - b;
        for j in i * dim..(i + 1) * dim {
            let ms = b * mask[j] + nb * (1.0 - mask[j]);
            eta[j] = eps * ms * sign(g[j]);
        }
    }
    eta
}

/// The whole AGMR perturbation for a given mask and noise draw (no sampling
/// here, so tests can check magnitudes): returns `(s + eta, beta per row)`.
/// `action` is the reference action `a` (n * act_dim), `mask` n * obs_dim
/// 0/1 values, `noise` n * obs_dim N(0, I) draws.
pub fn agmr_perturb(
    victim: &dyn Victim,
    obs: &[f32],
    action: &[f32],
    mask: &[f32],
    noise: &[f32],
    params: &AgmrParams,
) -> (Vec<f32>, Vec<f32>) {
    let d = victim.obs_dim();
    rows(victim, obs);
    assert_eq!(mask.len(), obs.len(), "AGMR: mask has the wrong length");
    let g = agmr_grad(victim, obs, action, noise, params.scale);
    agmr_apply(obs, &g, mask, params, d)
}

/// Eqs. 8-10 and 6 from the gradient `g` (Eq. 7) and the 0/1 `mask`, both
/// n * dim: beta per row, then `s + eta` projected onto the ball.
pub(crate) fn agmr_apply(obs: &[f32], g: &[f32], mask: &[f32], params: &AgmrParams, dim: usize) -> (Vec<f32>, Vec<f32>) {
    let n = obs.len() / dim;
    let beta: Vec<f32> =
        (0..n).map(|i| agmr_beta(&g[i * dim..(i + 1) * dim], &mask[i * dim..(i + 1) * dim], params.p, params.beta)).collect();
    let eta = agmr_eta(g, mask, &beta, params.eps, dim);
    let adv = obs.iter().zip(&eta).map(|(&s, &e)| project(s, s + e, params.eps)).collect();
    (adv, beta)
}

/// One AGMR perturbation, its mask and beta.
#[derive(Clone, Debug, PartialEq)]
pub struct AgmrStep {
    /// The binary mask M, n * obs_dim (0.0 / 1.0).
    pub mask: Vec<f32>,
    /// `s + eta`, n * obs_dim.
    pub obs: Vec<f32>,
    /// beta per row.
    pub beta: Vec<f32>,
}

/// AGMR's arguments (from [`AttackConfig`], by [`Params::of`]): those of
/// its perturbation, how the mask is taken from p(s), and the reference action.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Params {
    /// Eqs. 6-10: the budget, the noise scale, the norms' p and the beta rule
    /// (`eps`, `agmr.scale`, `agmr.p`, `agmr.beta`).
    pub perturb: AgmrParams,
    /// Draw M(s) ~ Bernoulli(p(s)) (true) or take the mode p(s) > 0.5 (`agmr.sample`).
    pub sample: bool,
    /// The reference action a: a sample when `agmr.sample_action` asks for
    /// one, else `reference`.
    pub reference: super::Reference,
}

impl Params {
    /// The settings of `c` AGMR reads.
    pub fn of(c: &AttackConfig) -> Self {
        Params {
            perturb: AgmrParams { eps: c.eps, scale: c.agmr.scale, p: c.agmr.p, beta: c.agmr.beta },
            sample: c.agmr.sample,
            reference: if c.agmr.sample_action { super::Reference::Sample } else { c.reference },
        }
    }
}

/// The one AGMR step every user of the attack takes (evaluation, adversary
/// training, the defence): the mask from the probabilities `probs` (drawn
/// from `rng` when `p.sample`, else the mode), then [`step_masked`].
pub(crate) fn step(victim: &dyn Victim, probs: &[f32], obs: &[f32], p: &Params, rng: &mut ChaCha8Rng) -> AgmrStep {
    let mask = if p.sample { sample_mask(probs, rng) } else { mode_mask(probs) };
    step_masked(victim, mask, obs, p, rng)
}

/// The AGMR step after the mask: the s' noise, then the reference action
/// (its noise with a sampled reference), both from `rng` in that order,
/// then Eqs. 6-10. Adversary training draws the mask itself (its PPO
/// action) from the same stream just before.
pub fn step_masked(victim: &dyn Victim, mask: Vec<f32>, obs: &[f32], p: &Params, rng: &mut ChaCha8Rng) -> AgmrStep {
    let n = rows(victim, obs);
    let noise = normals(rng, n * victim.obs_dim());
    let action = super::reference(victim, obs, p.reference, rng);
    let (obs, beta) = agmr_perturb(victim, obs, &action, &mask, &noise, &p.perturb);
    AgmrStep { mask, obs, beta }
}

/// The AGMR attack: a mask network plus its random stream.
pub(crate) struct Agmr {
    p: Params,
    rng: ChaCha8Rng,
    policy: AgmrPolicy,
}

impl Agmr {
    /// The attack with settings `p` (from a config [`super::build`] validated)
    /// and mask network `policy`, drawing from `rng`.
    pub(crate) fn new(p: Params, rng: ChaCha8Rng, policy: AgmrPolicy) -> Self {
        Agmr { p, rng, policy }
    }
}

impl Attack for Agmr {
    fn method(&self) -> super::Method {
        super::Method::Agmr
    }
    fn eps(&self) -> f32 {
        self.p.perturb.eps
    }

    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation {
        rows(victim, obs);
        assert_eq!(self.policy.obs_dim(), victim.obs_dim(), "AGMR mask network width does not match the victim's obs_dim");
        // The mask network sees the observation as the victim's networks do
        // (normalised), whatever units the attack works in.
        let probs = self.policy.probs(&victim.features(obs));
        let st = step(victim, &probs, obs, &self.p, &mut self.rng);
        Perturbation { obs: st.obs, masked: Some(super::Masked { mask: st.mask, beta: st.beta }) }
    }
}

#[cfg(test)]
mod tests {
    /// softplus as each of the pair's two halves was computed on its own.
    fn softplus(x: f32) -> f32 {
        let m = if x > 0.0 { x } else { 0.0 };
        m + libm::log1pf(libm::expf(-x.abs()))
    }

    /// Sharing the libm term keeps every bit, at zeros, the extremes and
    /// NaN too: the stored adversaries were trained with softplus computed
    /// twice.
    #[test]
    fn the_softplus_pair_is_softplus_at_minus_z_and_z() {
        let mut zs = vec![0.0f32, -0.0, 1e-30, -1e-30, 88.0, -88.0, 104.0, -104.0, f32::MAX, f32::MIN, f32::INFINITY, f32::NEG_INFINITY];
        zs.extend((0..20_000).map(|i| (i as f32 - 10_000.0) * 1.7e-3));
        zs.extend((0..2_000).map(|i| f32::from_bits(0x3000_0000 + i * 0x0007_1c71)));
        zs.extend(zs.clone().iter().map(|z| -z));
        for z in zs {
            let (neg, pos) = super::softplus_pair(z);
            assert_eq!((neg.to_bits(), pos.to_bits()), (softplus(-z).to_bits(), softplus(z).to_bits()), "z = {z:e}");
        }
        let (neg, pos) = super::softplus_pair(f32::NAN);
        assert!(neg.is_nan() && pos.is_nan());
    }
}
