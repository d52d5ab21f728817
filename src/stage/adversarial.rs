//! The stages built on the AGMR adversary trainer (`adversary`) and the
//! defence (`defense`).

use super::exec::Ctx;
use crate::attack::{AgmrPolicy, AttackConfig};
use crate::env::EnvConfig;
use crate::rl::ppo::Agent;
use crate::rl::train::RunOpts;
use crate::rl::TrainError;
use crate::spec::VictimSpec;
use crate::terrain::TerrainKind;
use crate::train::adversary::AdversaryTrain;
use crate::train::defense::DefenseTrain;
use std::path::Path;

/// The file a TrainAdversary stage leaves the trained adversary in.
pub(crate) const ADVERSARY: &str = "adversary.safetensors";

/// The training options of a stage: progress reporting and its label from `ctx`.
pub(crate) fn opts(ctx: &Ctx) -> RunOpts {
    RunOpts { progress: ctx.progress, label: ctx.label.clone(), ..Default::default() }
}

/// Trains the AGMR adversary against the victim at `victim` into `dir`
/// (log.csv, ckpt/, adversary.safetensors); returns the result files.
#[allow(clippy::too_many_arguments)]
pub(crate) fn train_adversary(
    seed: u64,
    terrain: TerrainKind,
    env: &EnvConfig,
    attack: &AttackConfig,
    adversary: &AdversaryTrain,
    victim: &Path,
    dir: &Path,
    ctx: &Ctx,
) -> Result<Vec<String>, TrainError> {
    let agent = Agent::load(victim).map_err(TrainError::loading("victim", victim))?.0;
    let cfg = adversary.config(seed, terrain, env, attack);
    crate::train::adversary::train_adversary(&cfg, agent, dir, ctx.resume, ctx.threads, &opts(ctx))?;
    Ok(vec![ADVERSARY.into()])
}

/// Fine-tunes the victim under AGMR into `dir` (log.csv, ckpt/, policy.safetensors).
#[allow(clippy::too_many_arguments)]
pub(crate) fn defend(
    seed: u64,
    terrain: TerrainKind,
    victim: &VictimSpec,
    attack: &AttackConfig,
    defense: &DefenseTrain,
    victim_path: &Path,
    adversary_dir: Option<&Path>,
    dir: &Path,
    ctx: &Ctx,
) -> Result<(), TrainError> {
    let cfg = defense.config(seed, terrain, &victim.env, attack);
    let adversary = adversary_dir.map(|d| d.join(ADVERSARY));
    crate::train::defense::defend(&cfg, victim_path, adversary.as_deref(), dir, ctx.resume, ctx.threads, &opts(ctx))?;
    Ok(())
}

/// The trained mask network of a TrainAdversary stage folder.
pub(crate) fn load_adversary(dir: &Path) -> Result<AgmrPolicy, TrainError> {
    crate::train::adversary::load_agmr_policy(&dir.join(ADVERSARY))
}
