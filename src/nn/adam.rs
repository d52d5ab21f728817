//! Adam, as PyTorch's single-tensor `torch.optim.Adam` computes it, and
//! gradient-norm clipping as `clip_grad_norm_`. Our own rather than dfdx's:
//! dfdx keeps its moments private (no bit-exact checkpoint) and takes
//! `beta^t` with `powi`; here `beta^t` is a running f64 product (exact IEEE
//! multiplies, no transcendental), so resume from a checkpoint is bit-exact.
//! Element update (f32, each operation separately rounded, fixed order):
//! `m += (g - m) * (1 - b1)`; `v = v * b2 + (1 - b2) * g * g`;
//! `p -= (lr / (1 - b1^t)) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)`.

use super::mlp::Param;
use serde::{Deserialize, Serialize};

/// Everything Adam carries between steps (checkpointed).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamState {
    /// Steps taken.
    pub(crate) t: u64,
    /// beta1^t as a running f64 product.
    pub(crate) beta1_pow: f64,
    /// beta2^t as a running f64 product.
    pub(crate) beta2_pow: f64,
    /// First moments, one vector per parameter, in parameter order.
    pub m: Vec<Vec<f32>>,
    /// Second moments, likewise.
    pub(crate) v: Vec<Vec<f32>>,
}

/// The Adam optimiser over a fixed, ordered list of parameters.
#[derive(Clone, Debug)]
pub struct Adam {
    /// Learning rate (f64, as PyTorch keeps it; only used in exact IEEE ops).
    pub(crate) lr: f64,
    /// Decay rate of the first moments (PyTorch default 0.9).
    pub(crate) beta1: f32,
    /// Decay rate of the second moments (PyTorch default 0.999).
    pub(crate) beta2: f32,
    /// Added to the bias-corrected sqrt(v) in the denominator (PyTorch default 1e-8).
    pub(crate) eps: f32,
    /// Step count, bias-correction products and moments (checkpointed).
    pub state: AdamState,
}

impl Adam {
    /// PyTorch defaults (betas 0.9, 0.999; eps 1e-8) for parameters of these sizes.
    pub fn new(sizes: &[usize], lr: f64) -> Self {
        Adam {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            state: AdamState {
                t: 0,
                beta1_pow: 1.0,
                beta2_pow: 1.0,
                m: sizes.iter().map(|&n| vec![0.0; n]).collect(),
                v: sizes.iter().map(|&n| vec![0.0; n]).collect(),
            },
        }
    }

    /// One update of `params` with `grads` (same order and sizes).
    pub fn step(&mut self, params: &mut [&mut Param], grads: &[Vec<f32>]) {
        let s = &mut self.state;
        assert_eq!(params.len(), s.m.len(), "Adam: parameter count changed");
        assert_eq!(grads.len(), s.m.len(), "Adam: gradient count mismatch");
        s.t += 1;
        s.beta1_pow *= self.beta1 as f64;
        s.beta2_pow *= self.beta2 as f64;
        let step_size = (self.lr / (1.0 - s.beta1_pow)) as f32;
        let bc2_sqrt = (1.0 - s.beta2_pow).sqrt() as f32;
        let (b1, b2, eps) = (self.beta1, self.beta2, self.eps);
        let (one_b1, one_b2) = (1.0 - b1, 1.0 - b2);
        for (k, p) in params.iter_mut().enumerate() {
            let g = &grads[k];
            let mut pv = p.values();
            assert_eq!(g.len(), pv.len(), "Adam: gradient of {} has the wrong size", p.name);
            let (m, v) = (&mut s.m[k], &mut s.v[k]);
            for i in 0..pv.len() {
                m[i] = m[i] + (g[i] - m[i]) * one_b1;
                v[i] = v[i] * b2 + one_b2 * g[i] * g[i];
                let denom = v[i].sqrt() / bc2_sqrt + eps;
                pv[i] = pv[i] - step_size * (m[i] / denom);
            }
            p.set(&pv);
        }
    }
}

/// Scales `grads` so that their joint 2-norm is at most `max_norm`, as
/// `torch.nn.utils.clip_grad_norm_` (per-parameter norms, then the norm of
/// those; coefficient `max_norm / (norm + 1e-6)` clamped to 1). Sums are f32
/// in index order; returns the norm before clipping.
pub fn clip_grad_norm(grads: &mut [Vec<f32>], max_norm: f32) -> f32 {
    let mut tot = 0.0f32;
    for g in grads.iter() {
        let mut ss = 0.0f32;
        for &x in g {
            ss = ss + x * x;
        }
        let n = ss.sqrt();
        tot = tot + n * n;
    }
    let total = tot.sqrt();
    let coef = (max_norm / (total + 1e-6)).min(1.0);
    for g in grads.iter_mut() {
        for x in g.iter_mut() {
            *x = *x * coef;
        }
    }
    total
}
