//! The adversary, SA-RL and defence parts of a spec: checks and scale
//! overrides. Their settings are the trainers' own (`adversary::AdversaryTrain`,
//! `sarl::SarlTrain`, `defense::DefenseTrain`), embedded as they are; the
//! seed, the terrain, the env settings and the attack (SA-RL: its budget)
//! the spec gives once for all stages (the spec's `seed`, each terrain,
//! `victim.env` and `attack`).

use super::{Plan, Scale, Spec};
use crate::ronfile::{DataError, Parsed};
use crate::terrain::TerrainKind;
use crate::train::adversary::AdversaryTrain;
use crate::train::defense::DefenseTrain;
use crate::train::sarl::SarlTrain;
use crate::train::sarsa::SarsaTrain;

pub(super) fn validate(s: &Spec, p: &Parsed<Spec>) -> Result<(), DataError> {
    let t = s.terrains.first().copied().unwrap_or(TerrainKind::Flat);
    if let Err(e) = s.adversary.config(s.seed, t, &s.victim.env, &s.attack).validate() {
        return Err(p.error_at(&["adversary"], e.to_string()));
    }
    if s.adversary.iterations == 0 {
        return Err(p.error_at(&["adversary", "iterations"], "adversary.iterations must be positive"));
    }
    if s.defense.iterations == 0 || s.defense.checkpoint_every == 0 {
        return Err(p.error_at(&["defense", "iterations"], "defense.iterations and checkpoint_every must be positive"));
    }
    if !(s.defense.lr.is_finite() && s.defense.lr > 0.0) {
        return Err(p.error_at(&["defense", "lr"], "defense.lr must be finite and > 0"));
    }
    for (f, spec, stage) in [("sarl", &s.sarl, super::StageKind::TrainSarl), ("paad", &s.paad, super::StageKind::TrainPaad)] {
        match spec {
            Some(x) => {
                if let Err(e) = x.config(s.seed, t, &s.victim.env, &s.attack, f == "paad").validate() {
                    return Err(p.error_at(&[f], e.to_string()));
                }
                if x.iterations == 0 {
                    return Err(p.error_at(&[f, "iterations"], format!("{f}.iterations must be positive")));
                }
            }
            None if s.stages.contains(&stage) => {
                return Err(p.error_at(&["stages"], format!("{stage:?} needs the spec's {f} settings")));
            }
            None => {}
        }
    }
    match &s.sarsa {
        Some(x) => {
            if let Err(e) = x.validate() {
                return Err(p.error_at(&["sarsa"], e.to_string()));
            }
        }
        None if s.stages.contains(&super::StageKind::TrainSarsa) => {
            return Err(p.error_at(&["stages"], "TrainSarsa needs the spec's sarsa settings"));
        }
        None => {}
    }
    Ok(())
}

pub(super) fn validate_plan(plan: &Plan) -> Result<(), crate::error::ConfigError> {
    let t = plan.terrains.first().copied().unwrap_or(TerrainKind::Flat);
    plan.adversary.config(plan.seed, t, &plan.victim.env, &plan.attack).validate()?;
    if let Some(s) = &plan.sarl {
        s.config(plan.seed, t, &plan.victim.env, &plan.attack, false).validate()?;
    }
    if let Some(s) = &plan.paad {
        s.config(plan.seed, t, &plan.victim.env, &plan.attack, true).validate()?;
    }
    if let Some(s) = &plan.sarsa {
        s.validate()?;
    }
    plan.defense.ppo_config(&plan.victim.ppo).validate()
}

/// The scale's overrides of an SA-RL or PA-AD training: its iterations
/// (`iterations`, the scale's field for it), checkpoint period and rollout
/// sizes, as for the other training stages.
pub(super) fn apply_sarl_scale(sarl: &mut SarlTrain, iterations: Option<u64>, sc: &Scale) {
    if let Some(n) = iterations {
        sarl.iterations = n;
    }
    if let Some(n) = sc.checkpoint_every {
        sarl.checkpoint_every = n;
    }
    super::apply_ppo(&mut sarl.ppo, sc);
}

/// The scale's overrides of robust Sarsa's Q training: iterations,
/// checkpoint period and rollout sizes, as for the other training stages.
pub(super) fn apply_sarsa_scale(t: &mut SarsaTrain, sc: &Scale) {
    if let Some(n) = sc.sarsa_iterations {
        t.iterations = n;
    }
    if let Some(n) = sc.checkpoint_every {
        t.checkpoint_every = n;
    }
    super::apply_rollout(sc, &mut t.num_envs, &mut t.steps, &mut t.minibatches);
}

pub(super) fn apply_scale(adv: &mut AdversaryTrain, def: &mut DefenseTrain, sc: &Scale) {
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
    super::apply_ppo(&mut adv.ppo, sc);
    if let Some(n) = sc.num_envs {
        def.num_envs = Some(n);
    }
    if let Some(n) = sc.steps {
        def.steps = Some(n);
    }
}
