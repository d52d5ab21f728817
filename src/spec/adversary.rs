//! The adversary and defence parts of a spec: how many iterations, and the
//! learners' settings. The stage code hands these to `rl::adversary` and
//! `defense` (the AGMR trainer and the adversarial fine-tuning).

use super::{apply_ppo, Plan, Scale, Spec};
use crate::rl::ppo::PpoConfig;
use crate::ronfile::{DataError, Parsed};
use serde::{Deserialize, Serialize};

/// AGMR adversary training (paper: 2e3 iterations, 3 x 64 mask and value
/// networks, lr 3e-4, GAE lambda 1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdversarySpec {
    /// PPO iterations of the adversary.
    pub iterations: u64,
    /// Checkpoint period (iterations).
    pub checkpoint_every: u64,
    /// The adversary's PPO settings (rollout sizes, lr, lambda, networks).
    pub ppo: PpoConfig,
}

/// The defence: the victim fine-tuned under AGMR (paper: 200 iterations at
/// lr 3e-4, everything else as victim training).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DefenseSpec {
    /// Fine-tuning iterations.
    pub iterations: u64,
    /// Checkpoint period (iterations).
    pub checkpoint_every: u64,
    /// The fine-tuning learning rate (initial lr of the adaptive schedule).
    pub lr: f64,
}

pub(super) fn validate(s: &Spec, p: &Parsed<Spec>) -> Result<(), DataError> {
    if let Err(e) = s.adversary.ppo.validate() {
        return Err(p.error_at(&["adversary", "ppo"], format!("{e:#}")));
    }
    if s.adversary.iterations == 0 || s.adversary.checkpoint_every == 0 {
        return Err(p.error_at(&["adversary", "iterations"], "adversary.iterations and checkpoint_every must be positive"));
    }
    if s.defense.iterations == 0 || s.defense.checkpoint_every == 0 {
        return Err(p.error_at(&["defense", "iterations"], "defense.iterations and checkpoint_every must be positive"));
    }
    if !(s.defense.lr.is_finite() && s.defense.lr > 0.0) {
        return Err(p.error_at(&["defense", "lr"], "defense.lr must be finite and > 0"));
    }
    Ok(())
}

pub(super) fn validate_plan(plan: &Plan) -> anyhow::Result<()> {
    plan.adversary.ppo.validate()
}

pub(super) fn apply_scale(adv: &mut AdversarySpec, def: &mut DefenseSpec, sc: &Scale) {
    if let Some(n) = sc.adversary_iterations {
        adv.iterations = n;
    }
    if let Some(n) = sc.defense_iterations {
        def.iterations = n;
    }
    if let Some(n) = sc.checkpoint_every {
        adv.checkpoint_every = n;
        def.checkpoint_every = n;
    }
    apply_ppo(&mut adv.ppo, sc);
}
