//! The stages built on the AGMR adversary trainer (`rl::adversary`) and the
//! defence (`defense`). Until those exist in this build, these stages fail
//! with a clear error rather than produce anything.

use super::exec::Ctx;
use crate::attack::{AgmrPolicy, AttackConfig};
use crate::env::EnvConfig;
use crate::spec::{AdversarySpec, DefenseSpec, VictimSpec};
use crate::terrain::TerrainKind;
use anyhow::{bail, Result};
use std::path::Path;

const MISSING: &str = "not available in this build: the AGMR adversary trainer (src/rl/adversary.rs) and the defence (src/defense.rs) are not wired into the stage graph yet";

/// Trains the AGMR adversary against the victim at `victim` into `dir`
/// (log.csv and its result file); returns the result files.
#[allow(clippy::too_many_arguments)]
pub fn train_adversary(
    _seed: u64,
    _terrain: TerrainKind,
    _env: &EnvConfig,
    _attack: &AttackConfig,
    _adversary: &AdversarySpec,
    _victim: &Path,
    _dir: &Path,
    _ctx: &Ctx,
) -> Result<Vec<String>> {
    bail!("stage TrainAdversary is {MISSING}")
}

/// Fine-tunes the victim under AGMR into `dir` (log.csv, policy.safetensors).
#[allow(clippy::too_many_arguments)]
pub fn defend(
    _seed: u64,
    _terrain: TerrainKind,
    _victim: &VictimSpec,
    _attack: &AttackConfig,
    _defense: &DefenseSpec,
    _victim_path: &Path,
    _adversary_dir: &Path,
    _dir: &Path,
    _ctx: &Ctx,
) -> Result<()> {
    bail!("stage Defend is {MISSING}")
}

/// The trained mask network of a TrainAdversary stage folder.
pub fn load_adversary(_dir: &Path) -> Result<AgmrPolicy> {
    bail!("attack agmr in an evaluation stage is {MISSING}")
}
