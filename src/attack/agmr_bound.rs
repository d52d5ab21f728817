//! AGMR's upper bounds: the AGMR perturbation (Eqs. 6-10) with a mask that
//! no network learnt, so a reader sees the best any learned mask could do.
//!
//! Paper: the AGMR paper, Eqs. 6-10; the two masks are ours. Distance
//! measure: L-inf (`|eta_j| <= sigmoid(1) * eps` under Eq. 10).
//!
//! Masks:
//! - `agmr-oracle`: a fixed mask `M_j = 1` on the dimensions
//!   `agmr_oracle_dims` (e.g. the ones the victim is known to be sensitive
//!   to), the same for every state; masked dimensions get exactly
//!   `|eta_j| = fl(beta eps)`, the others `fl((1 - beta) eps)`;
//! - `agmr-topk`: per row, the `agmr_topk` dimensions with the largest
//!   `|g_j|` (ties: the lower index first), i.e. the mask a learner that
//!   read the gradient would pick.
//!
//! Arguments (from [`AttackConfig`]): `eps` (0.125), `agmr_scale` (0.1),
//! `agmr_p` (2), `agmr_beta` (Eq. 10), `agmr_sample_action` / `reference`
//! (the clean mean), `agmr_oracle_dims` (none; required by `agmr-oracle`),
//! `agmr_topk` (8).
//!
//! Adaptation choices: `g` is Eq. 7's gradient at `s' = s + scale * N(0, I)`,
//! exactly as in [`super::agmr`]; nothing is sampled for the mask. Draw order
//! per `perturb` call: n * obs_dim normals (the s' noise), then n * act_dim
//! normals only when the reference action is sampled, row-major.

use super::agmr::{agmr_apply, agmr_grad};
use super::{normals, rows, Attack, AttackConfig, Perturbation, Victim};
use rand_chacha::ChaCha8Rng;

/// Where an [`AgmrBound`]'s mask comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum MaskSource {
    /// `agmr_oracle_dims`, fixed.
    Oracle,
    /// The `agmr_topk` largest |g_j| of each row.
    TopK,
}

/// AGMR with an oracle or top-k mask.
pub(crate) struct AgmrBound {
    cfg: AttackConfig,
    rng: ChaCha8Rng,
    source: MaskSource,
}

impl AgmrBound {
    /// The bound with mask `source` and settings `cfg` (unchecked; [`super::build`]
    /// validates them and requires `agmr_oracle_dims` for the oracle), drawing from `rng`.
    pub(crate) fn new(cfg: AttackConfig, rng: ChaCha8Rng, source: MaskSource) -> Self {
        AgmrBound { cfg, rng, source }
    }
}

/// The mask of `source` for every row of `g` (n * dim).
pub(crate) fn bound_mask(source: MaskSource, g: &[f32], dim: usize, cfg: &AttackConfig) -> Vec<f32> {
    let mut mask = vec![0.0f32; g.len()];
    for (row, m) in g.chunks(dim).zip(mask.chunks_mut(dim)) {
        match source {
            MaskSource::Oracle => {
                for &j in &cfg.agmr_oracle_dims {
                    m[j] = 1.0;
                }
            }
            MaskSource::TopK => {
                let mut idx: Vec<usize> = (0..dim).collect();
                // Stable: equal |g| keep index order.
                idx.sort_by(|&a, &b| row[b].abs().total_cmp(&row[a].abs()));
                for &j in &idx[..cfg.agmr_topk.min(dim)] {
                    m[j] = 1.0;
                }
            }
        }
    }
    mask
}

impl Attack for AgmrBound {
    fn method(&self) -> super::Method {
        match self.source {
            MaskSource::Oracle => super::Method::AgmrOracle,
            MaskSource::TopK => super::Method::AgmrTopk,
        }
    }
    fn config(&self) -> &AttackConfig {
        &self.cfg
    }

    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation {
        let n = rows(victim, obs);
        let d = victim.obs_dim();
        let noise = normals(&mut self.rng, n * d);
        let action = super::reference(victim, obs, self.cfg.agmr_reference(), &mut self.rng);
        let params = self.cfg.agmr_params();
        let g = agmr_grad(victim, obs, &action, &noise, params.scale);
        let mask = bound_mask(self.source, &g, d, &self.cfg);
        let (adv, beta) = agmr_apply(obs, &g, &mask, &params, d);
        Perturbation { obs: adv, beta: Some(beta), mask: Some(mask) }
    }
}
