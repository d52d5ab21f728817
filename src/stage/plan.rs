//! The planner: a [`Plan`] becomes its stage graph, in dependency order, and
//! each stage its key. Pure: nothing here reads or writes a file, so the
//! graph and the keys are a function of the plan (and of [`CODE_VERSION`])
//! alone.

use super::{InputRef, StageConfig, StageDef};
use crate::attack::Method;
use crate::spec::{Plan, StageKind, VictimKind};

/// The stage graph of a plan, in dependency order.
pub fn graph(plan: &Plan) -> Vec<StageDef> {
    let mut out = Vec::new();
    for &terrain in &plan.terrains {
        if plan.has(StageKind::TrainVictim) {
            let (kind, config) = match plan.victim_file(terrain) {
                Some(f) => (StageKind::ImportVictim, StageConfig::ImportVictim { victim: f.clone() }),
                None => (StageKind::TrainVictim, StageConfig::TrainVictim { train: plan.victim.train_config(plan.seed, terrain) }),
            };
            out.push(StageDef { name: victim_stage(plan, terrain), kind, config, inputs: vec![] });
        }
    }
    for &terrain in &plan.terrains {
        if plan.has(StageKind::TrainAdversary) {
            let (seed, env, attack, adversary) = (plan.seed, plan.victim.env.clone(), plan.attack.clone(), plan.adversary.clone());
            let (kind, config) = match plan.adversary_file(terrain) {
                Some(f) => {
                    (StageKind::ImportAdversary, StageConfig::ImportAdversary { file: f.clone(), seed, terrain, env, attack, adversary })
                }
                None => (StageKind::TrainAdversary, StageConfig::TrainAdversary { seed, terrain, env, attack, adversary }),
            };
            out.push(StageDef { name: adversary_stage(plan, terrain), kind, config, inputs: vec![victim_stage(plan, terrain)] });
        }
    }
    for (method, kind, spec) in [(Method::Sarl, StageKind::TrainSarl, &plan.sarl), (Method::Paad, StageKind::TrainPaad, &plan.paad)] {
        for &terrain in plan.terrains.iter().filter(|_| plan.has(kind)) {
            let Some(spec) = spec else { continue };
            let cfg = spec.config(plan.seed, terrain, &plan.victim.env, &plan.attack, method == Method::Paad);
            let config = if method == Method::Sarl { StageConfig::TrainSarl { sarl: cfg } } else { StageConfig::TrainPaad { paad: cfg } };
            out.push(StageDef { name: learned_stage(method, terrain), kind, config, inputs: vec![victim_stage(plan, terrain)] });
        }
    }
    for &terrain in plan.terrains.iter().filter(|_| plan.has(StageKind::TrainSarsa)) {
        let Some(train) = &plan.sarsa else { continue };
        let sarsa = crate::train::sarsa::SarsaConfig { seed: plan.seed, terrain, env: plan.victim.env.clone(), train: train.clone() };
        out.push(StageDef {
            name: learned_stage(Method::Sarsa, terrain),
            kind: StageKind::TrainSarsa,
            config: StageConfig::TrainSarsa { sarsa },
            inputs: vec![victim_stage(plan, terrain)],
        });
    }
    for &terrain in &plan.terrains {
        if plan.has(StageKind::Defend) {
            let (seed, victim, attack, defense) = (plan.seed, plan.victim.clone(), plan.attack.clone(), plan.defense.clone());
            let (kind, config) = match plan.defended_file(terrain) {
                Some(f) => {
                    (StageKind::ImportDefended, StageConfig::ImportDefended { file: f.clone(), seed, terrain, victim, attack, defense })
                }
                None => (StageKind::Defend, StageConfig::Defend { seed, terrain, victim, attack, defense }),
            };
            let inputs = vec![victim_stage(plan, terrain), adversary_stage(plan, terrain)];
            out.push(StageDef { name: defended_stage(plan, terrain), kind, config, inputs });
        }
    }
    if plan.has(StageKind::Evaluate) {
        for &terrain in &plan.terrains {
            for &victim in &plan.evaluate.victims {
                for &attack in &plan.evaluate.attacks {
                    for (eps, units) in budgets(attack, &plan.evaluate.eps, &plan.evaluate.units) {
                        let mut inputs = vec![match victim {
                            VictimKind::Original => victim_stage(plan, terrain),
                            VictimKind::Defended => defended_stage(plan, terrain),
                            VictimKind::Snapshot(it) => snapshot_stage(terrain, it),
                        }];
                        match attack {
                            Method::Agmr => inputs.push(adversary_stage(plan, terrain)),
                            Method::Sarl | Method::Paad | Method::Sarsa => inputs.push(learned_stage(attack, terrain)),
                            _ => {}
                        }
                        out.push(eval_stage(plan, terrain, victim, attack, eps, units, inputs));
                    }
                }
            }
        }
        // Victims at several training lengths: every attack but the learned ones
        // (their networks were trained against the final victim).
        for snap in plan.evaluate.maturity.iter().flat_map(|m| &m.victims).filter(|s| plan.terrains.contains(&s.terrain)) {
            let import = snapshot_stage(snap.terrain, snap.iteration);
            out.push(StageDef {
                name: import.clone(),
                kind: StageKind::ImportVictim,
                config: StageConfig::ImportVictim { victim: snap.file() },
                inputs: vec![],
            });
            let eps = &plan.evaluate.maturity.as_ref().expect("a snapshot comes from maturity").eps;
            for &attack in plan.evaluate.attacks.iter().filter(|a| !a.is_learned()) {
                for (e, units) in budgets(attack, eps, &plan.evaluate.units) {
                    out.push(eval_stage(plan, snap.terrain, VictimKind::Snapshot(snap.iteration), attack, e, units, vec![import.clone()]));
                }
            }
        }
    }
    if plan.has(StageKind::Render) {
        let computed: Vec<String> = out.iter().map(|s| s.name.clone()).collect();
        for &kind in &plan.render {
            out.push(StageDef {
                name: format!("render-{}", kind.name()),
                kind: StageKind::Render,
                config: StageConfig::Render { kind, plan: Box::new(plan.clone()) },
                inputs: computed.clone(),
            });
        }
    }
    out
}

/// The name of the SA-RL (`train-sarl-T`), PA-AD (`train-paad-T`) or robust Sarsa (`train-sarsa-T`) training stage of `terrain`.
pub fn learned_stage(method: Method, terrain: crate::terrain::TerrainKind) -> String {
    format!("train-{}-{}", method.name(), terrain.name())
}

/// The name of the stage that imports the snapshot of `terrain`'s victim after `iteration` iterations.
pub(crate) fn snapshot_stage(terrain: crate::terrain::TerrainKind, iteration: u64) -> String {
    format!("import-snapshot-{}-{iteration}", terrain.name())
}

/// The budgets `attack` is evaluated at: every eps in every unit, or none
/// for the clean victim ([`Method::None`]).
fn budgets<'a>(attack: Method, eps: &[f32], units: &'a [crate::attack::EpsUnits]) -> Vec<(Option<f32>, &'a crate::attack::EpsUnits)> {
    if !attack.is_attack() {
        return vec![(None, &crate::attack::EpsUnits::Normalised)];
    }
    units.iter().flat_map(|u| eps.iter().map(move |&e| (Some(e), u))).collect()
}

/// One evaluation stage of `plan`.
fn eval_stage(
    plan: &Plan,
    terrain: crate::terrain::TerrainKind,
    victim: VictimKind,
    attack: Method,
    eps: Option<f32>,
    units: &crate::attack::EpsUnits,
    inputs: Vec<String>,
) -> StageDef {
    StageDef {
        name: crate::artifacts::eval_name(terrain, victim, attack, eps, units),
        kind: StageKind::Evaluate,
        config: StageConfig::Evaluate {
            seed: plan.seed,
            terrain,
            env: plan.victim.env.clone(),
            victim,
            attack,
            config: eps.map(|e| crate::attack::AttackConfig { eps: e, eps_units: units.clone(), ..plan.attack.clone() }),
            episodes: plan.evaluate.episodes,
            resamples: plan.evaluate.resamples,
            record: plan.evaluate.record,
            rollout_episodes: plan.evaluate.rollout_episodes,
            diagnostics: plan.evaluate.diagnostics,
        },
        inputs,
    }
}

/// The name of the stage that provides the original victim on `terrain`.
pub(crate) fn victim_stage(plan: &Plan, terrain: crate::terrain::TerrainKind) -> String {
    match plan.victim_file(terrain) {
        Some(_) => format!("import-victim-{}", terrain.name()),
        None => format!("train-victim-{}", terrain.name()),
    }
}

/// The name of the stage that provides the AGMR adversary on `terrain`.
pub(crate) fn adversary_stage(plan: &Plan, terrain: crate::terrain::TerrainKind) -> String {
    match plan.adversary_file(terrain) {
        Some(_) => format!("import-adversary-{}", terrain.name()),
        None => format!("train-adversary-{}", terrain.name()),
    }
}

/// The name of the stage that provides the defended victim on `terrain`.
pub(crate) fn defended_stage(plan: &Plan, terrain: crate::terrain::TerrainKind) -> String {
    match plan.defended_file(terrain) {
        Some(_) => format!("import-defended-{}", terrain.name()),
        None => format!("defend-{}", terrain.name()),
    }
}

/// The version of the result-bearing code, part of every key: bump it when
/// a change of the code (not of a spec) changes any stage's outputs, so that
/// stored stages of older code are never reused. (`cargo test` catches a
/// forgotten bump: the golden manifests then differ.)
pub const CODE_VERSION: u32 = 3;

/// The key of a stage with the given inputs.
pub fn stage_key(def: &StageDef, inputs: &[InputRef]) -> String {
    stage_key_of_version(def, inputs, CODE_VERSION)
}

/// The key the code of version `code_version` gave the stage (for telling a
/// stage of older code from a tampered one).
pub fn stage_key_of_version(def: &StageDef, inputs: &[InputRef], code_version: u32) -> String {
    let cfg = ron::ser::to_string(&def.config).expect("stage configs serialise");
    let mut h = crate::hash::Hasher::new();
    h.bytes(b"agmr-repro/stage/v1");
    h.u64(code_version as u64);
    h.bytes(cfg.as_bytes());
    for i in inputs {
        h.bytes(i.stage.as_bytes()).bytes(i.digest.as_bytes());
    }
    h.finish()
}
