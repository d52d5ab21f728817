//! The stages built on the AGMR adversary trainer (`adversary`) and the
//! defence (`defense`).

use super::exec::Ctx;
use crate::rl::ppo::Agent;
use crate::rl::train::RunOpts;
use crate::rl::TrainError;
use crate::train::adversary::AdversaryConfig;
use crate::train::defense::DefenseConfig;
use std::path::Path;

/// The file a TrainAdversary stage leaves the trained adversary in.
pub(crate) const ADVERSARY: &str = crate::attack::Network::Mask.file();

/// The training options of a stage: progress reporting and its label from `ctx`.
pub(crate) fn opts(ctx: &Ctx) -> RunOpts {
    RunOpts { progress: ctx.progress, label: ctx.label.clone(), ..Default::default() }
}

/// Trains the AGMR adversary `cfg` against the victim at `victim` into
/// `dir` (log.csv, ckpt/, adversary.safetensors); returns the result files.
pub(crate) fn train_adversary(cfg: &AdversaryConfig, victim: &Path, dir: &Path, ctx: &Ctx) -> Result<Vec<String>, TrainError> {
    let agent = Agent::load(victim).map_err(TrainError::loading("victim", victim))?.0;
    crate::train::adversary::train_adversary(cfg, agent, dir, ctx.resume, ctx.threads, &opts(ctx))?;
    Ok(vec![ADVERSARY.into()])
}

/// Fine-tunes the victim at `victim` under the adversary in `adversary_dir`
/// (None for a control) with the defence `cfg` into `dir` (log.csv, ckpt/,
/// policy.safetensors).
pub(crate) fn defend(cfg: &DefenseConfig, victim: &Path, adversary_dir: Option<&Path>, dir: &Path, ctx: &Ctx) -> Result<(), TrainError> {
    let adversary = adversary_dir.map(|d| d.join(ADVERSARY));
    crate::train::defense::defend(cfg, victim, adversary.as_deref(), dir, ctx.resume, ctx.threads, &opts(ctx))?;
    Ok(())
}
