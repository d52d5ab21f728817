//! AGMR with fixed masks: the AGMR perturbation (Eqs. 6-10) with a mask that
//! no network learnt, so a reader sees what AGMR's step does with a
//! reasonable mask and no training. They were meant as upper bounds ("the
//! best any learned mask could do") but are not: a mask trained against the
//! victim's reward is state-dependent and can do better (the paper-scale
//! flat adversary beats `agmr-topk`: docs/training.md, "The flat adversary
//! over its training").
//!
//! Paper: the AGMR paper, Eqs. 6-10; the two masks are ours. Distance
//! measure: L-inf (`|eta_j| <= sigmoid(1) * eps` under Eq. 10).
//!
//! Masks:
//! - `agmr-oracle`: a fixed mask `M_j = 1` on the dimensions
//!   `agmr_oracle.dims` (e.g. the ones the victim is known to be sensitive
//!   to), the same for every state; masked dimensions get exactly
//!   `|eta_j| = fl(beta eps)`, the others `fl((1 - beta) eps)`;
//! - `agmr-topk`: per row, the `agmr_topk.k` dimensions with the largest
//!   `|g_j|` (ties: the lower index first), i.e. the mask a learner that
//!   read the gradient would pick.
//!
//! Arguments (from [`AttackConfig`]): `eps` (0.125), `agmr.scale` (0.1),
//! `agmr.p` (2), `agmr.beta` (Eq. 10), `agmr.sample_action` / `reference`
//! (the clean mean), `agmr_oracle.dims` (none; required by `agmr-oracle`),
//! `agmr_topk.k` (8).
//!
//! Adaptation choices: `g` is Eq. 7's gradient at `s' = s + scale * N(0, I)`,
//! exactly as in [`super::agmr`]; nothing is sampled for the mask. Draw order
//! per `perturb` call: n * obs_dim normals (the s' noise), then n * act_dim
//! normals only when the reference action is sampled, row-major.

use super::agmr::{agmr_apply, agmr_grad};
use super::{normals, rows, Attack, AttackConfig, Perturbation, Victim};
use rand_chacha::ChaCha8Rng;

/// `agmr-oracle`'s settings (`attack.agmr_oracle`); no dimension by default.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OracleMask {
    /// The observation dimensions of its fixed mask (indices into `env::OBS_NAMES`).
    pub dims: Vec<usize>,
}

/// `agmr-topk`'s settings (`attack.agmr_topk.k`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TopkMask {
    /// The mask is the k dimensions of largest |g| per row (default 8).
    pub k: usize,
}

impl Default for TopkMask {
    fn default() -> Self {
        TopkMask { k: 8 }
    }
}

/// Its entry in the attack registry (`attack::registry`).
pub(crate) const ORACLE: super::Descriptor =
    super::Descriptor { name: "agmr-oracle", label: "AGMR (oracle mask)", network: None, critic: false, build: Some(build_oracle) };

fn build_oracle(cfg: &super::AttackConfig, rng: ChaCha8Rng, _: Option<super::Learned>) -> Result<Box<dyn Attack>, super::AttackError> {
    if cfg.agmr_oracle.dims.is_empty() {
        let why = "attack \"agmr-oracle\" needs attack.agmr_oracle.dims (its fixed mask)";
        return Err(crate::error::ConfigError(why.into()).into());
    }
    Ok(Box::new(AgmrFixed::new(Params::of(cfg, MaskSource::Oracle), rng)))
}

/// Its entry in the attack registry (`attack::registry`).
pub(crate) const TOPK: super::Descriptor =
    super::Descriptor { name: "agmr-topk", label: "AGMR (top-k mask)", network: None, critic: false, build: Some(build_topk) };

fn build_topk(cfg: &super::AttackConfig, rng: ChaCha8Rng, _: Option<super::Learned>) -> Result<Box<dyn Attack>, super::AttackError> {
    Ok(Box::new(AgmrFixed::new(Params::of(cfg, MaskSource::TopK), rng)))
}

/// Where an [`AgmrFixed`]'s mask comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum MaskSource {
    /// `agmr_oracle.dims`, fixed.
    Oracle,
    /// The `agmr_topk.k` largest |g_j| of each row.
    TopK,
}

/// The fixed-mask attacks' arguments (from [`AttackConfig`], by [`Params::of`]): AGMR's,
/// and where the mask comes from.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Params {
    /// AGMR's perturbation and reference action (its `sample` is unused: the mask is not drawn).
    pub(crate) agmr: super::agmr::Params,
    /// The mask's source.
    pub(crate) source: MaskSource,
    /// The oracle's fixed mask dimensions (`agmr_oracle.dims`).
    pub(crate) oracle_dims: Vec<usize>,
    /// Top-k's mask size per row (`agmr_topk.k`).
    pub(crate) topk: usize,
}

impl Params {
    /// The settings of `c` the attack with mask `source` reads.
    pub(crate) fn of(c: &AttackConfig, source: MaskSource) -> Self {
        Params { agmr: super::agmr::Params::of(c), source, oracle_dims: c.agmr_oracle.dims.clone(), topk: c.agmr_topk.k }
    }
}

/// AGMR with an oracle or top-k mask.
pub(crate) struct AgmrFixed {
    p: Params,
    rng: ChaCha8Rng,
}

impl AgmrFixed {
    /// The attack with settings `p` (from a config [`super::build`] validated,
    /// with `agmr_oracle.dims` for the oracle), drawing from `rng`.
    pub(crate) fn new(p: Params, rng: ChaCha8Rng) -> Self {
        AgmrFixed { p, rng }
    }
}

/// The mask of `p.source` for every row of `g` (n * dim).
pub(crate) fn fixed_mask(p: &Params, g: &[f32], dim: usize) -> Vec<f32> {
    let mut mask = vec![0.0f32; g.len()];
    for (row, m) in g.chunks(dim).zip(mask.chunks_mut(dim)) {
        match p.source {
            MaskSource::Oracle => {
                for &j in &p.oracle_dims {
                    m[j] = 1.0;
                }
            }
            MaskSource::TopK => {
                let mut idx: Vec<usize> = (0..dim).collect();
                // Stable: equal |g| keep index order.
                idx.sort_by(|&a, &b| row[b].abs().total_cmp(&row[a].abs()));
                for &j in &idx[..p.topk.min(dim)] {
                    m[j] = 1.0;
                }
            }
        }
    }
    mask
}

impl Attack for AgmrFixed {
    fn method(&self) -> super::Method {
        match self.p.source {
            MaskSource::Oracle => super::Method::AgmrOracle,
            MaskSource::TopK => super::Method::AgmrTopk,
        }
    }
    fn eps(&self) -> f32 {
        self.p.agmr.perturb.eps
    }

    fn perturb(&mut self, victim: &dyn Victim, obs: &[f32]) -> Perturbation {
        let n = rows(victim, obs);
        let d = victim.obs_dim();
        let noise = normals(&mut self.rng, n * d);
        let action = super::reference(victim, obs, self.p.agmr.reference, &mut self.rng);
        let params = &self.p.agmr.perturb;
        let g = agmr_grad(victim, obs, &action, &noise, params.scale);
        let mask = fixed_mask(&self.p, &g, d);
        let (adv, beta) = agmr_apply(obs, &g, &mask, params, d);
        Perturbation { obs: adv, masked: Some(super::Masked { mask, beta }) }
    }
}
