//! The planner: a [`Plan`] becomes its stage graph, in dependency order, and
//! each stage its key. Pure: nothing here reads or writes a file, so the
//! graph and the keys are a function of the plan (and of [`CODE_VERSION`])
//! alone.

use super::{InputRef, StageConfig, StageDef};
use crate::attack::Method;
use crate::spec::{Plan, StageKind, VictimKind};

/// The stage graph of a plan, in dependency order. Every terrain has one
/// chain of trainings per training seed (`Plan::seeds`, [`crate::spec::Chains`]);
/// chain 0's stages are named and keyed as in a plan without seeds, chain
/// `k`'s carry the suffix `-s<k>` (`chain_suffix`).
pub fn graph(plan: &Plan) -> Vec<StageDef> {
    let mut out = Vec::new();
    let chains = |t: crate::terrain::TerrainKind| 0..plan.chains(t);
    let victims = |t: crate::terrain::TerrainKind| chains(t).filter(move |&k| plan.victim_of(t, k) == k);
    for &terrain in plan.terrains.iter().filter(|_| plan.has(StageKind::TrainVictim)) {
        for v in victims(terrain) {
            let (kind, config) = match plan.victim_file(terrain, v) {
                Some(f) => (StageKind::ImportVictim, StageConfig::ImportVictim { victim: f.clone() }),
                None => (StageKind::TrainVictim, StageConfig::TrainVictim { train: plan.victim.train_config(seed_of(plan, v), terrain) }),
            };
            out.push(StageDef { name: victim_stage(plan, terrain, v), kind, config, inputs: vec![] });
        }
    }
    for &terrain in plan.terrains.iter().filter(|_| plan.has(StageKind::TrainAdversary)) {
        for k in chains(terrain) {
            for units in adversary_units(plan, terrain) {
                let (seed, env, adversary) = (seed_of(plan, k), plan.victim.env.clone(), plan.adversary.clone());
                let attack = crate::attack::AttackConfig { eps_units: units.clone(), ..plan.attack.clone() };
                // The key holds only what the training reads, as its file does.
                let attack = crate::train::adversary::read_by_adversary(&attack);
                let (kind, config) = match plan.adversary_file(terrain, k).filter(|_| units.is_normalised()) {
                    Some(f) => (
                        StageKind::ImportAdversary,
                        StageConfig::ImportAdversary { file: f.clone(), seed, terrain, env, attack, adversary },
                    ),
                    None => (StageKind::TrainAdversary, StageConfig::TrainAdversary { seed, terrain, env, attack, adversary }),
                };
                let inputs = vec![victim_stage(plan, terrain, plan.victim_of(terrain, k))];
                out.push(StageDef { name: adversary_stage(plan, terrain, k, units), kind, config, inputs });
            }
        }
    }
    // A learned attack is trained where its evaluations need it: on the
    // learned terrains, and not at a scale that evaluates it nowhere.
    let trains = |m: Method, kind: StageKind| plan.has(kind) && (!plan.has(StageKind::Evaluate) || plan.evaluate.attacks.contains(&m));
    let learned = || plan.terrains.iter().copied().filter(|&t| plan.learns_on(t));
    for (method, kind, spec) in [(Method::Sarl, StageKind::TrainSarl, &plan.sarl), (Method::Paad, StageKind::TrainPaad, &plan.paad)] {
        let Some(spec) = spec.as_ref().filter(|_| trains(method, kind)) else { continue };
        for terrain in learned() {
            for k in chains(terrain) {
                let cfg = spec.config(seed_of(plan, k), terrain, &plan.victim.env, &plan.attack, method == Method::Paad);
                let config =
                    if method == Method::Sarl { StageConfig::TrainSarl { sarl: cfg } } else { StageConfig::TrainPaad { paad: cfg } };
                let inputs = vec![victim_stage(plan, terrain, plan.victim_of(terrain, k))];
                out.push(StageDef { name: learned_stage_of(method, terrain, k), kind, config, inputs });
            }
        }
    }
    if let Some(train) = plan.sarsa.as_ref().filter(|_| trains(Method::Sarsa, StageKind::TrainSarsa)) {
        for terrain in learned() {
            for k in chains(terrain) {
                let sarsa = crate::train::sarsa::SarsaConfig {
                    seed: seed_of(plan, k),
                    terrain,
                    env: plan.victim.env.clone(),
                    train: train.clone(),
                };
                out.push(StageDef {
                    name: learned_stage_of(Method::Sarsa, terrain, k),
                    kind: StageKind::TrainSarsa,
                    config: StageConfig::TrainSarsa { sarsa },
                    inputs: vec![victim_stage(plan, terrain, plan.victim_of(terrain, k))],
                });
            }
        }
    }
    for &terrain in plan.terrains.iter().filter(|_| plan.has(StageKind::Defend)) {
        for k in chains(terrain) {
            let (kind, config) = defend_config(plan, terrain, k, plan.defense.clone());
            let normalised = &crate::attack::EpsUnits::Normalised;
            let inputs = vec![victim_stage(plan, terrain, plan.victim_of(terrain, k)), adversary_stage(plan, terrain, k, normalised)];
            out.push(StageDef { name: defended_stage(plan, terrain, k), kind, config, inputs });
            // The controls of chain k's defence: its fine-tuning without the adversary.
            for control in plan.evaluate.victims.iter().filter_map(|v| match v {
                VictimKind::Control(c) => Some(*c),
                _ => None,
            }) {
                let defense = crate::train::defense::DefenseTrain { control: Some(control), ..plan.defense.clone() };
                let (kind, config) = defend_config(plan, terrain, k, defense);
                let inputs = vec![victim_stage(plan, terrain, plan.victim_of(terrain, k))];
                out.push(StageDef { name: control_stage(plan, terrain, control, k), kind, config, inputs });
            }
        }
    }
    if plan.has(StageKind::Evaluate) {
        for &terrain in &plan.terrains {
            for k in chains(terrain) {
                let v = plan.victim_of(terrain, k);
                for &victim in &plan.evaluate.victims {
                    for &attack in &plan.evaluate.attacks {
                        // An evaluation of chain k's victim under an attack no
                        // chain trained is its victim's chain's: one stage.
                        let chain = if victim == VictimKind::Original && !attack.is_learned() { v } else { k };
                        for (eps, units) in budgets(attack, &plan.evaluate.eps, &plan.evaluate.units) {
                            if !plan.evaluates(terrain, attack, units) {
                                continue;
                            }
                            let mut inputs = vec![match victim {
                                VictimKind::Original => victim_stage(plan, terrain, v),
                                VictimKind::Defended => defended_stage(plan, terrain, k),
                                VictimKind::Control(c) => control_stage(plan, terrain, c, k),
                                VictimKind::Snapshot(it) => snapshot_stage(terrain, it),
                            }];
                            match attack {
                                Method::Agmr => inputs.push(adversary_stage(plan, terrain, k, units)),
                                Method::Sarl | Method::Paad | Method::Sarsa => inputs.push(learned_stage_of(attack, terrain, k)),
                                _ => {}
                            }
                            let def = eval_stage(plan, terrain, victim, attack, (eps, units), chain, inputs);
                            if !out.iter().any(|d: &StageDef| d.name == def.name) {
                                out.push(def);
                            }
                        }
                    }
                }
            }
        }
        // Victims at several training lengths: every attack but the learned ones
        // (their networks were trained against the final victim); chain 0 alone.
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
                for budget in budgets(attack, eps, &plan.evaluate.units) {
                    out.push(eval_stage(plan, snap.terrain, VictimKind::Snapshot(snap.iteration), attack, budget, 0, vec![import.clone()]));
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

/// Chain `k`'s fine-tuning on `terrain` with `defense` (the defence, or
/// with its `control` set a control): a Defend stage, or the import of the
/// scale's committed file for it.
fn defend_config(
    plan: &Plan,
    terrain: crate::terrain::TerrainKind,
    k: u32,
    defense: crate::train::defense::DefenseTrain,
) -> (StageKind, StageConfig) {
    let (seed, victim, attack) = (seed_of(plan, k), plan.victim.clone(), plan.attack.clone());
    match plan.defended_file(terrain, k, defense.control) {
        Some(f) => (StageKind::ImportDefended, StageConfig::ImportDefended { file: f.clone(), seed, terrain, victim, attack, defense }),
        None => (StageKind::Defend, StageConfig::Defend { seed, terrain, victim, attack, defense }),
    }
}

/// The name of the stage that provides chain `k`'s `control` fine-tuning on `terrain`.
pub(crate) fn control_stage(plan: &Plan, terrain: crate::terrain::TerrainKind, control: crate::train::defense::Control, k: u32) -> String {
    let name = format!("control-{}-{}{}", control.name(), terrain.name(), chain_suffix(k));
    match plan.defended_file(terrain, k, Some(control)) {
        Some(_) => format!("import-{name}"),
        None => name,
    }
}

/// The master seed of chain `k`'s trainings.
fn seed_of(plan: &Plan, k: u32) -> u64 {
    plan.seed.wrapping_add(u64::from(k))
}

/// What chain `k`'s stage names end with: nothing for chain 0, `-s<k>` otherwise.
pub(crate) fn chain_suffix(k: u32) -> String {
    if k == 0 {
        String::new()
    } else {
        format!("-s{k}")
    }
}

/// The name of chain `k`'s SA-RL, PA-AD or robust Sarsa training stage on `terrain`.
fn learned_stage_of(method: Method, terrain: crate::terrain::TerrainKind, k: u32) -> String {
    learned_stage(method, terrain) + &chain_suffix(k)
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

/// One evaluation stage of `plan`, of chain `chain`, at budget `(eps, units)`.
fn eval_stage(
    plan: &Plan,
    terrain: crate::terrain::TerrainKind,
    victim: VictimKind,
    attack: Method,
    (eps, units): (Option<f32>, &crate::attack::EpsUnits),
    chain: u32,
    inputs: Vec<String>,
) -> StageDef {
    StageDef {
        name: crate::artifacts::eval_name(terrain, victim, attack, eps, units) + &chain_suffix(chain),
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
            chain,
        },
        inputs,
    }
}

/// The name of the stage that provides victim `v` (its chain) on `terrain`.
pub(crate) fn victim_stage(plan: &Plan, terrain: crate::terrain::TerrainKind, v: u32) -> String {
    match plan.victim_file(terrain, v) {
        Some(_) => format!("import-victim-{}{}", terrain.name(), chain_suffix(v)),
        None => format!("train-victim-{}{}", terrain.name(), chain_suffix(v)),
    }
}

/// The budget units the AGMR adversaries on `terrain` train in: normalised
/// (the defence's, and every figure's), then, on a learned terrain, each
/// other unit "agmr" is evaluated in, so that every mask attacks in the
/// units it was trained in.
fn adversary_units(plan: &Plan, terrain: crate::terrain::TerrainKind) -> Vec<&crate::attack::EpsUnits> {
    let mut units = vec![&crate::attack::EpsUnits::Normalised];
    if plan.has(StageKind::Evaluate) && plan.evaluate.attacks.contains(&Method::Agmr) && plan.learns_on(terrain) {
        units.extend(plan.evaluate.units.iter().filter(|u| !u.is_normalised()));
    }
    units
}

/// The name of the stage that provides chain `k`'s AGMR adversary on
/// `terrain`, trained with its budget in `units`.
pub(crate) fn adversary_stage(plan: &Plan, terrain: crate::terrain::TerrainKind, k: u32, units: &crate::attack::EpsUnits) -> String {
    match plan.adversary_file(terrain, k).filter(|_| units.is_normalised()) {
        Some(_) => format!("import-adversary-{}{}", terrain.name(), chain_suffix(k)),
        None => format!("train-adversary-{}{}{}", terrain.name(), units.suffix(), chain_suffix(k)),
    }
}

/// The name of the stage that provides chain `k`'s defended victim on `terrain`.
pub(crate) fn defended_stage(plan: &Plan, terrain: crate::terrain::TerrainKind, k: u32) -> String {
    match plan.defended_file(terrain, k, None) {
        Some(_) => format!("import-defended-{}{}", terrain.name(), chain_suffix(k)),
        None => format!("defend-{}{}", terrain.name(), chain_suffix(k)),
    }
}

/// The version of the result-bearing code, part of every stage's key: bump
/// the part whose code changed some stage's outputs, so that stored stages of
/// older code are never reused. (`cargo test` catches a forgotten bump: the
/// golden manifests then differ.) It has one part per side of the pipeline
/// because the sides cost so differently: a change to how evaluations are
/// computed or summarised must not make a paper-scale training, days of
/// compute, look stale when its own code did not change.
pub const CODE_VERSION: CodeVersion = CodeVersion { train: 3, eval: 4, render: 6 };

/// [`CODE_VERSION`]'s parts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CodeVersion {
    /// Trainings, and the imports that stand in for them.
    pub train: u32,
    /// Evaluations.
    pub eval: u32,
    /// Tables and figures.
    pub render: u32,
}

impl CodeVersion {
    /// The part that keys stages of `kind`.
    pub const fn of(self, kind: StageKind) -> u32 {
        match kind {
            StageKind::Evaluate => self.eval,
            StageKind::Render => self.render,
            _ => self.train,
        }
    }
}

/// The key of a stage with the given inputs.
pub fn stage_key(def: &StageDef, inputs: &[InputRef]) -> String {
    stage_key_of_version(def, inputs, CODE_VERSION.of(def.kind))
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
