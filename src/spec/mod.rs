//! Specs: one RON file per paper table or figure that fully determines its
//! run — the paper element it reproduces, the stages it runs, every
//! hyper-parameter of every stage, the seeds, and named scales.
//!
//! A spec is read with [`load`] (unknown fields and bad values are errors
//! with file:line:col) and resolved at one scale with [`LoadedSpec::resolve`] into
//! a [`Plan`]: the spec with the scale's overrides applied. The plan, not the
//! spec file, is what is hashed: comments and layout of the file never change
//! a key, every value does.
//!
//! Scales: `paper` (the paper's sizes), `reduced` (what fits a 2-core machine
//! in about an hour) and `smoke` (seconds; checked by `cargo test`). A scale
//! is a set of overrides ([`Scale`]); a field it leaves out keeps the spec's
//! value.

use crate::attack::{self, AttackConfig};
use crate::env::EnvConfig;
use crate::rl::ppo::PpoConfig;
use crate::rl::vecenv::TrainConfig;
use crate::ronfile::{self, DataError, Parsed};
use crate::terrain::TerrainKind;
use crate::train::adversary::AdversaryTrain;
use crate::train::defense::DefenseTrain;
use crate::train::sarl::SarlTrain;
use crate::train::sarsa::SarsaTrain;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

pub(crate) mod adversary;
pub mod limits;

/// The stage kinds a run is made of, in pipeline order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub enum StageKind {
    /// PPO training of the victim, one per terrain.
    TrainVictim,
    /// A committed victim file instead of training (a scale's
    /// `victim_files`); never listed in a spec's `stages`.
    ImportVictim,
    /// AGMR adversary training against the victim, one per terrain.
    TrainAdversary,
    /// A committed adversary instead of training (a scale's
    /// `adversary_files`); never listed in a spec's `stages`.
    ImportAdversary,
    /// SA-RL adversary training against the victim, one per terrain.
    TrainSarl,
    /// PA-AD director training against the victim, one per terrain.
    TrainPaad,
    /// Robust Sarsa's Q function of the victim, one per terrain.
    TrainSarsa,
    /// Adversarial fine-tuning of the victim under AGMR, one per terrain.
    Defend,
    /// A committed defence instead of fine-tuning (a scale's
    /// `defended_files`); never listed in a spec's `stages`.
    ImportDefended,
    /// One evaluation per (terrain, victim, attack, eps).
    Evaluate,
    /// Tables and figures from the evaluations and training curves.
    Render,
}

impl StageKind {
    /// A training stage: it checkpoints, resumes, and leaves a learning curve.
    pub(crate) fn is_training(self) -> bool {
        matches!(
            self,
            StageKind::TrainVictim
                | StageKind::TrainAdversary
                | StageKind::TrainSarl
                | StageKind::TrainPaad
                | StageKind::TrainSarsa
                | StageKind::Defend
        )
    }
}

/// Which victim an evaluation attacks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub enum VictimKind {
    /// The PPO victim as trained.
    Original,
    /// The victim after AGMR adversarial fine-tuning (stage Defend).
    Defended,
    /// A snapshot of the original victim's training after this many
    /// iterations (`evaluate.maturity`).
    Snapshot(u64),
    /// The victim fine-tuned as the defence is, but under a control's
    /// perturbation instead of AGMR's (stage Defend, `control-<kind>-<terrain>`).
    Control(crate::train::defense::Control),
}

impl VictimKind {
    /// The name used in stage names and reports: `original`, `defended`
    /// or `snapshot<iterations>`.
    pub(crate) fn name(self) -> String {
        match self {
            VictimKind::Original => "original".into(),
            VictimKind::Defended => "defended".into(),
            VictimKind::Snapshot(it) => format!("snapshot{it}"),
            VictimKind::Control(c) => format!("control-{}", c.name()),
        }
    }
}

/// Victims at several training lengths, each attacked by every attack
/// (but the learned AGMR, whose mask was trained against the final victim)
/// at the budgets `eps`, in every unit of `evaluate.units`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Maturity {
    /// Budgets every snapshot is attacked at (replaces `evaluate.eps` for them).
    pub(crate) eps: Vec<f32>,
    /// The committed snapshots, each imported by its own stage.
    pub(crate) victims: Vec<Snapshot>,
}

/// A committed checkpoint of a victim's training, addressed by its content.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct Snapshot {
    /// The terrain the victim was trained on (one of the spec's terrains).
    pub(crate) terrain: TerrainKind,
    /// Training iterations completed.
    pub(crate) iteration: u64,
    /// Path relative to the spec file's folder.
    pub(crate) file: String,
    /// Its sha256 (64 hex digits); the import refuses any other content.
    pub(crate) sha256: String,
}

impl Snapshot {
    /// The file as an import.
    pub(crate) fn file(&self) -> CommittedFile {
        CommittedFile { terrain: self.terrain, chain: 0, control: None, file: self.file.clone(), sha256: self.sha256.clone() }
    }
}

/// What a Render stage produces.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub enum RenderKind {
    /// Table 1: the hyper-parameters, rendered from this plan.
    Table1,
    /// Table 2: R, V, F per terrain and method, the paper's beside ours.
    Table2,
    /// Fig. 1: AGMR's |eta| per state dimension over time (heatmap).
    Fig1,
    /// Fig. 3: training curves of the victim and the adversary.
    Fig3,
    /// Fig. 4: base height and FL/FR calf speed over time per attack.
    Fig4,
    /// Fig. 5: reward drop of the original and the defended victim per attack and terrain.
    Fig5,
    /// Fig. 6: reward per attack over the eps grid.
    Fig6,
    /// Not in the paper: R and falls of every attack over the eps grid per
    /// terrain and budget unit, with the attacks' diagnostics.
    Sensitivity,
}

impl RenderKind {
    /// The lowercase name (`table2`, `fig3`, ...): the render stage is
    /// `render-<name>`.
    pub(crate) fn name(self) -> &'static str {
        match self {
            RenderKind::Table1 => "table1",
            RenderKind::Table2 => "table2",
            RenderKind::Fig1 => "fig1",
            RenderKind::Fig3 => "fig3",
            RenderKind::Fig4 => "fig4",
            RenderKind::Fig5 => "fig5",
            RenderKind::Fig6 => "fig6",
            RenderKind::Sensitivity => "sensitivity",
        }
    }
}

/// Victim training: everything of [`TrainConfig`] but the seed and the
/// terrain, which come from the spec (one victim per terrain).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VictimSpec {
    /// PPO iterations.
    pub iterations: u64,
    /// Checkpoint period (iterations); a killed run resumes from the newest.
    pub(crate) checkpoint_every: u64,
    /// Environment settings (also used by every evaluation).
    pub env: EnvConfig,
    /// PPO settings.
    pub ppo: PpoConfig,
    /// Terrains whose training converged (docs/training.md, "Paper-scale
    /// victims") and the iteration it converged at, which replaces
    /// `iterations` there; set by a scale (`converged`), empty otherwise.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub converged: Vec<Converged>,
}

/// A victim training that met the convergence criterion after `iterations`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Converged {
    /// The terrain whose victim training converged.
    pub terrain: TerrainKind,
    /// PPO iterations it took; the victim on this terrain trains this long.
    pub(crate) iterations: u64,
}

impl VictimSpec {
    /// The training config of the victim on `terrain` with master seed `seed`.
    pub fn train_config(&self, seed: u64, terrain: TerrainKind) -> TrainConfig {
        TrainConfig {
            seed,
            terrain,
            env: self.env.clone(),
            iterations: self.converged.iter().find(|c| c.terrain == terrain).map_or(self.iterations, |c| c.iterations),
            checkpoint_every: self.checkpoint_every,
            ppo: self.ppo.clone(),
        }
    }
}

/// The evaluation protocol (paper: 10 episodes, eps 0.125).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalSpec {
    /// Episodes per evaluation (paper: 10).
    pub(crate) episodes: usize,
    /// Bootstrap resamples of every 95% interval (see `stats::RESAMPLES`).
    pub(crate) resamples: usize,
    /// Which victims are evaluated.
    pub(crate) victims: Vec<VictimKind>,
    /// "none" and attack names ([`attack::Method`]), in table order.
    pub(crate) attacks: Vec<attack::Method>,
    /// Budgets; every attack but "none" is run at each (paper: [0.125]).
    pub(crate) eps: Vec<f32>,
    /// Keep the per-step records (gait, |eta|, mask) as records.csv.
    pub(crate) record: bool,
    /// Episodes whose per-step observations are stored (for `repro diff`).
    pub(crate) rollout_episodes: usize,
    /// The units every attack's budget is measured in, each evaluated over the
    /// whole eps grid (default: normalised only). Not written at its default,
    /// like every setting added after the paper's specs, so their keys stay.
    #[serde(default = "normalised_only", skip_serializing_if = "is_normalised_only")]
    pub units: Vec<crate::attack::EpsUnits>,
    /// Also measure each attack's sign agreement between two independent
    /// draws and the action shift it causes (`eval::AttackDiagnostics`).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub diagnostics: bool,
    /// Victims at several training lengths (the sensitivity study).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) maturity: Option<Maturity>,
    /// The practical margins of the claims' comparisons (not written at
    /// the defaults, so the keys of earlier plans stay).
    #[serde(default, skip_serializing_if = "Margins::is_default")]
    pub(crate) margins: Margins,
}

/// The smallest differences that matter, per quantity: a claim's comparison
/// whose whole 95% interval lies within +-margin is "equivalent", and it
/// holds or is refuted only by an interval entirely beyond the margin
/// (`report::claims`). The defaults are about 1% of the clean victim's R
/// (about 0.9-1.0 per step in the paper) and V (about 3.6-3.7 m/s), and no
/// fall at all.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Margins {
    /// Of R, reward per step (also of reward drops).
    pub r: f64,
    /// Of V, forward velocity (m/s).
    pub v: f64,
    /// Of F, as a share of the episodes (0.1 of 50 episodes: 5 falls).
    pub f: f64,
}

impl Default for Margins {
    fn default() -> Self {
        Margins { r: 0.01, v: 0.05, f: 0.0 }
    }
}

impl Margins {
    fn is_default(&self) -> bool {
        *self == Margins::default()
    }
}

fn normalised_only() -> Vec<crate::attack::EpsUnits> {
    vec![crate::attack::EpsUnits::Normalised]
}

fn is_normalised_only(u: &[crate::attack::EpsUnits]) -> bool {
    u == [crate::attack::EpsUnits::Normalised]
}

/// A named scale: overrides of the spec's sizes. Every field is optional.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scale {
    /// What this scale is and what it cuts (shown in reports).
    pub(crate) about: String,
    /// Terrains (default: the spec's).
    pub(crate) terrains: Option<Vec<TerrainKind>>,
    /// Victim PPO iterations.
    pub(crate) victim_iterations: Option<u64>,
    /// Per terrain, the iteration its victim's training converged at
    /// (replacing the victim's `iterations` on that terrain).
    pub(crate) converged: Option<Vec<Converged>>,
    /// Adversary PPO iterations.
    pub(crate) adversary_iterations: Option<u64>,
    /// SA-RL adversary PPO iterations.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) sarl_iterations: Option<u64>,
    /// PA-AD director PPO iterations.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) paad_iterations: Option<u64>,
    /// Robust Sarsa TD iterations.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) sarsa_iterations: Option<u64>,
    /// Defence fine-tuning iterations.
    pub(crate) defense_iterations: Option<u64>,
    /// Parallel envs of every training stage.
    pub(crate) num_envs: Option<usize>,
    /// Rollout steps per env per iteration of every training stage.
    pub(crate) steps: Option<usize>,
    /// Minibatches per epoch of every training stage.
    pub(crate) minibatches: Option<usize>,
    /// Checkpoint period of every training stage.
    pub(crate) checkpoint_every: Option<u64>,
    /// Episode length in control steps (training and evaluation).
    pub(crate) max_steps: Option<u32>,
    /// Evaluation episodes.
    pub(crate) episodes: Option<usize>,
    /// Victims evaluated (e.g. without the defence's controls where they
    /// would have to be trained at a scale that imports the rest).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) victims: Option<Vec<VictimKind>>,
    /// Attacks evaluated.
    pub(crate) attacks: Option<Vec<attack::Method>>,
    /// The eps grid.
    pub(crate) eps: Option<Vec<f32>>,
    /// Stored rollout episodes per evaluation.
    pub(crate) rollout_episodes: Option<usize>,
    /// Training seeds: the chains of trainings per terrain (default: one).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) seeds: Option<Vec<Chains>>,
    /// The terrains on which the learned attacks other than the
    /// normalised-unit AGMR adversary (which the defence needs) are trained
    /// and evaluated: AGMR adversaries of the other budget units, SA-RL,
    /// PA-AD, robust Sarsa (default: every terrain of the scale).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) learned_terrains: Option<Vec<TerrainKind>>,
    /// Committed victims to use instead of training them (one per terrain
    /// of the scale, and one per other chain it replaces): the TrainVictim
    /// stages become ImportVictim stages.
    pub(crate) victim_files: Option<Vec<CommittedFile>>,
    /// Committed AGMR adversaries (the `adversary.safetensors` of
    /// `repro train-adversary`, per terrain and chain as `victim_files`): the
    /// TrainAdversary stages become ImportAdversary stages, which also check
    /// that each was trained against the plan's victim with the plan's settings.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) adversary_files: Option<Vec<CommittedFile>>,
    /// Committed defences and controls (the final checkpoint of `repro
    /// defend`, per terrain and chain as `victim_files`, and per control it
    /// replaces): the Defend stages become ImportDefended stages,
    /// which check the checkpoint's victim, adversary and settings against
    /// the plan's and write its policy, byte for byte the Defend stage's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) defended_files: Option<Vec<CommittedFile>>,
}

/// A committed file (a victim, an adversary, a defence or a control), addressed by its
/// content: the run refuses a file whose sha256 is not the one written here.
// Serialised under its first name, so the plans that import victims keep their text.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename = "VictimFile")]
pub struct CommittedFile {
    /// The terrain whose training this file replaces.
    pub(crate) terrain: TerrainKind,
    /// The training chain whose stage it replaces (`seeds`; default 0).
    #[serde(default, skip_serializing_if = "crate::ronfile::is_zero")]
    pub(crate) chain: u32,
    /// In `defended_files`: the control fine-tuning it replaces (absent:
    /// the defence).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) control: Option<crate::train::defense::Control>,
    /// Path relative to the spec file's folder, e.g. "../assets/victims/flat.safetensors".
    pub(crate) file: String,
    /// Its sha256 (hex), as in the `.sha256` file beside it.
    pub(crate) sha256: String,
}

/// The training chains of one terrain. Chain `k` trains with master seed
/// `seed + k`: its AGMR adversary (and every other learned attack), its
/// defence, and its own victim where there are as many victims as chains;
/// with one victim, every chain attacks and defends that one. Chain 0 is
/// the chain of a spec without `seeds`: the same stages under the same keys,
/// so adding seeds leaves every stored stage of chain 0 valid. Every chain
/// is evaluated on the same episodes (the evaluation seed is the master
/// seed), so chains compare episode by episode.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Chains {
    /// The terrain.
    pub(crate) terrain: TerrainKind,
    /// Chains: training seeds of the adversary and the defence.
    pub(crate) chains: u32,
    /// Victims: 1 (shared by every chain) or `chains` (one per chain).
    pub(crate) victims: u32,
}

/// A spec file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    /// The paper element reproduced, e.g. "Table 2".
    pub(crate) element: String,
    /// One line on what is reproduced.
    pub(crate) title: String,
    /// The scale `repro run` uses without `--scale`.
    pub default_scale: String,
    /// Master seed of every stage.
    pub(crate) seed: u64,
    /// Terrains (one victim, adversary and defended victim per terrain).
    pub(crate) terrains: Vec<TerrainKind>,
    /// The stage kinds this spec runs.
    pub(crate) stages: Vec<StageKind>,
    /// Victim training.
    pub(crate) victim: VictimSpec,
    /// AGMR adversary training.
    pub(crate) adversary: AdversaryTrain,
    /// SA-RL adversary training (needed by stage TrainSarl).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) sarl: Option<SarlTrain>,
    /// PA-AD director training (needed by stage TrainPaad); its actor takes
    /// `attack.steps` and `attack.alpha_frac`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) paad: Option<SarlTrain>,
    /// Robust Sarsa's Q training (needed by stage TrainSarsa).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) sarsa: Option<SarsaTrain>,
    /// The defence (adversarial fine-tuning).
    pub(crate) defense: DefenseTrain,
    /// Every attack's hyper-parameters (eps is replaced by each grid value).
    pub(crate) attack: AttackConfig,
    /// The evaluation protocol.
    pub(crate) evaluate: EvalSpec,
    /// Tables and figures produced.
    pub(crate) render: Vec<RenderKind>,
    /// Named scales; `paper`, `reduced` and `smoke` are required.
    pub scales: BTreeMap<String, Scale>,
}

/// A spec resolved at one scale: what is run and hashed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plan {
    /// The spec's name (its file stem, e.g. "table2").
    pub(crate) spec: String,
    /// The paper element reproduced ([`Spec::element`]).
    pub(crate) element: String,
    /// One line on what is reproduced ([`Spec::title`]).
    pub(crate) title: String,
    /// The scale's name and description.
    pub(crate) scale: String,
    /// The scale's `about` text (shown in reports).
    pub(crate) scale_about: String,
    /// Master seed of every stage (`Spec::seed`).
    pub seed: u64,
    /// Terrains: the scale's, else the spec's.
    pub terrains: Vec<TerrainKind>,
    /// The stage kinds run ([`Spec::stages`]).
    pub(crate) stages: Vec<StageKind>,
    /// Victim training, with the scale's iterations, convergence, rollout
    /// sizes, checkpoint period and episode length applied.
    pub victim: VictimSpec,
    /// AGMR adversary training, with the scale's overrides applied.
    #[serde(with = "crate::train::adversary::wire")]
    pub adversary: AdversaryTrain,
    /// SA-RL adversary training, with the scale's overrides applied.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sarl: Option<SarlTrain>,
    /// PA-AD director training, with the scale's overrides applied.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub paad: Option<SarlTrain>,
    /// Robust Sarsa's Q training, with the scale's overrides applied.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) sarsa: Option<SarsaTrain>,
    /// The defence, with the scale's overrides applied.
    pub defense: DefenseTrain,
    /// Every attack's hyper-parameters (`Spec::attack`), written in the flat form of stage keys.
    #[serde(with = "crate::attack::wire")]
    pub attack: AttackConfig,
    /// The evaluation protocol, with the scale's episodes, attacks, eps grid
    /// and rollout episodes applied.
    pub evaluate: EvalSpec,
    /// Tables and figures produced ([`Spec::render`]).
    pub(crate) render: Vec<RenderKind>,
    /// The training chains per terrain (empty: one chain on every terrain).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub seeds: Vec<Chains>,
    /// The scale's `learned_terrains` (absent: every terrain).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) learned_terrains: Option<Vec<TerrainKind>>,
    /// Committed victims replacing victim training (absent: train them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub victim_files: Option<Vec<CommittedFile>>,
    /// Committed adversaries replacing adversary training (absent: train them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub adversary_files: Option<Vec<CommittedFile>>,
    /// Committed defences replacing the Defend stages (absent: run them).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub defended_files: Option<Vec<CommittedFile>>,
}

/// The scales every spec must define.
pub const REQUIRED_SCALES: [&str; 3] = ["paper", "reduced", "smoke"];

/// A loaded spec with its source (for located errors).
pub struct LoadedSpec {
    /// The spec's name: its file stem (e.g. "table2"), `spec` when it has none.
    pub name: String,
    /// The parsed spec with its file and source text.
    pub(crate) parsed: Parsed<Spec>,
}

/// Reads and validates a spec file.
pub fn load(path: &Path) -> Result<LoadedSpec, DataError> {
    let parsed: Parsed<Spec> = ronfile::load(path)?;
    let name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "spec".into());
    let l = LoadedSpec { name, parsed };
    l.validate()?;
    Ok(l)
}

impl LoadedSpec {
    /// The spec as read (no scale applied).
    pub fn spec(&self) -> &Spec {
        &self.parsed.value
    }

    /// Checks values the types cannot: every error names its field's position.
    fn validate(&self) -> Result<(), DataError> {
        let s = self.spec();
        let p = &self.parsed;
        // Sizes first: nothing below may allocate or multiply an unchecked one.
        for (scale, plan) in limits::plans(s, &self.name) {
            if let Err(b) = limits::check_plan(&plan) {
                return Err(self.locate(scale.as_deref(), b));
            }
        }
        for req in REQUIRED_SCALES {
            if !s.scales.contains_key(req) {
                return Err(p.error_at(&["scales"], format!("scale {req:?} is missing (every spec needs paper, reduced and smoke)")));
            }
        }
        if !s.scales.contains_key(&s.default_scale) {
            return Err(p.error_at(&["default_scale"], format!("default_scale {:?} is not one of the spec's scales", s.default_scale)));
        }
        if s.stages.is_empty() {
            return Err(p.error_at(&["stages"], "no stages"));
        }
        for (import, stage, field) in [
            (StageKind::ImportVictim, "TrainVictim", "victim_files"),
            (StageKind::ImportAdversary, "TrainAdversary", "adversary_files"),
            (StageKind::ImportDefended, "Defend", "defended_files"),
        ] {
            if s.stages.contains(&import) {
                return Err(p.error_at(&["stages"], format!("{import:?} is not listed in stages: list {stage} and give a scale {field}")));
            }
        }
        let mut sorted = s.stages.clone();
        sorted.sort();
        sorted.dedup();
        if sorted != s.stages {
            return Err(p.error_at(
                &["stages"],
                "stages must be listed once each, in pipeline order (TrainVictim, TrainAdversary, TrainSarl, TrainPaad, TrainSarsa, Defend, Evaluate, Render)",
            ));
        }
        let has = |k: StageKind| s.stages.contains(&k);
        if has(StageKind::Evaluate) && !has(StageKind::TrainVictim) {
            return Err(p.error_at(&["stages"], "Evaluate needs TrainVictim"));
        }
        if has(StageKind::TrainAdversary) && !has(StageKind::TrainVictim) {
            return Err(p.error_at(&["stages"], "TrainAdversary needs TrainVictim"));
        }
        for k in [StageKind::TrainSarl, StageKind::TrainPaad, StageKind::TrainSarsa] {
            if has(k) && !has(StageKind::TrainVictim) {
                return Err(p.error_at(&["stages"], format!("{k:?} needs TrainVictim")));
            }
        }
        if has(StageKind::Defend) && !has(StageKind::TrainAdversary) {
            return Err(p.error_at(&["stages"], "Defend needs TrainAdversary"));
        }
        if !s.render.is_empty() && !has(StageKind::Render) {
            return Err(p.error_at(&["render"], "render lists outputs but stages has no Render"));
        }
        self.check_terrains(&s.terrains, &["terrains"])?;
        if let Err(e) = s.victim.ppo.validate() {
            return Err(p.error_at(&["victim", "ppo"], e.to_string()));
        }
        if s.victim.iterations == 0 || s.victim.checkpoint_every == 0 {
            return Err(p.error_at(&["victim", "iterations"], "victim.iterations and victim.checkpoint_every must be positive"));
        }
        if let Err(e) = s.attack.validate() {
            return Err(p.error_at(&["attack"], e.to_string()));
        }
        if !s.attack.eps_units.is_normalised() {
            return Err(p.error_at(
                &["attack", "eps_units"],
                "eps_units is set per evaluation by evaluate.units; attack.eps_units must stay Normalised",
            ));
        }
        adversary::validate(s, p)?;
        self.check_eval(&s.evaluate.attacks, &s.evaluate.eps, s.evaluate.episodes, &["evaluate"])?;
        if s.evaluate.resamples == 0 {
            return Err(p.error_at(&["evaluate", "resamples"], "resamples must be positive"));
        }
        let m = s.evaluate.margins;
        if ![m.r, m.v].iter().all(|x| x.is_finite() && *x >= 0.0) || !(0.0..=1.0).contains(&m.f) {
            return Err(
                p.error_at(&["evaluate", "margins"], "margins must be finite and at least 0 (f, a share of the episodes, at most 1)")
            );
        }
        let u = &s.evaluate.units;
        // One of each kind: the kind names the evaluation stages (`-raw`, `-perdim`).
        let kinds: Vec<_> = u.iter().map(std::mem::discriminant).collect();
        if u.is_empty() || (1..kinds.len()).any(|i| kinds[..i].contains(&kinds[i])) {
            return Err(p.error_at(&["evaluate", "units"], "units must list each of Normalised, Raw and one PerDim at most once"));
        }
        for x in u {
            let c = AttackConfig { eps_units: x.clone(), ..s.attack.clone() };
            if let Err(e) = c.validate() {
                return Err(p.error_at(&["evaluate", "units"], e.to_string()));
            }
        }
        if let Some(m) = &s.evaluate.maturity {
            let at = ["evaluate", "maturity"];
            check_eps(&m.eps).map_err(|e| p.error_at(&at, format!("eps: {e}")))?;
            for (i, v) in m.victims.iter().enumerate() {
                if !s.terrains.contains(&v.terrain) {
                    return Err(p.error_at(&at, format!("victims[{i}]: terrain {} is not one of the spec's terrains", v.terrain.name())));
                }
                if v.sha256.len() != 64 || !v.sha256.bytes().all(|b| b.is_ascii_hexdigit()) {
                    return Err(p.error_at(&at, format!("victims[{i}]: sha256 must be 64 hex digits")));
                }
                if m.victims[..i].iter().any(|w| w.terrain == v.terrain && w.iteration == v.iteration) {
                    return Err(
                        p.error_at(&at, format!("victims[{i}]: {} after {} iterations is listed twice", v.terrain.name(), v.iteration))
                    );
                }
            }
        }
        check_victims(&s.evaluate.victims, has(StageKind::Defend)).map_err(|e| p.error_at(&["evaluate", "victims"], e))?;
        let agmr = s.evaluate.attacks.contains(&attack::Method::Agmr);
        if agmr && has(StageKind::Evaluate) && !has(StageKind::TrainAdversary) {
            return Err(p.error_at(&["evaluate", "attacks"], "attack \"agmr\" needs the TrainAdversary stage"));
        }
        for (m, k) in [
            (attack::Method::Sarl, StageKind::TrainSarl),
            (attack::Method::Paad, StageKind::TrainPaad),
            (attack::Method::Sarsa, StageKind::TrainSarsa),
        ] {
            if s.evaluate.attacks.contains(&m) && has(StageKind::Evaluate) && !has(k) {
                return Err(p.error_at(&["evaluate", "attacks"], format!("attack \"{m}\" needs the {k:?} stage")));
            }
        }
        for (name, sc) in &s.scales {
            let at = |f: &str| -> Vec<String> { vec!["scales".into(), format!("{name}"), f.into()] };
            let loc = |f: &str, msg: String| {
                let path = at(f);
                let refs: Vec<&str> = path.iter().map(|x| x.as_str()).collect();
                let mut e = p.error_at(&refs, msg.clone());
                if e.pos.is_none() {
                    e = p.error_at(&["scales", name.as_str()], msg);
                }
                e
            };
            if let Some(t) = &sc.terrains {
                if t.is_empty() {
                    return Err(loc("terrains", format!("scale {name}: no terrains")));
                }
            }
            for (f, v) in [
                ("victim_iterations", sc.victim_iterations),
                ("adversary_iterations", sc.adversary_iterations),
                ("sarl_iterations", sc.sarl_iterations),
                ("paad_iterations", sc.paad_iterations),
                ("sarsa_iterations", sc.sarsa_iterations),
                ("defense_iterations", sc.defense_iterations),
                ("checkpoint_every", sc.checkpoint_every),
            ] {
                if v == Some(0) {
                    return Err(loc(f, format!("scale {name}: {f} must be positive")));
                }
            }
            for (f, v) in [("num_envs", sc.num_envs), ("steps", sc.steps), ("minibatches", sc.minibatches), ("episodes", sc.episodes)] {
                if v == Some(0) {
                    return Err(loc(f, format!("scale {name}: {f} must be positive")));
                }
            }
            if sc.max_steps == Some(0) {
                return Err(loc("max_steps", format!("scale {name}: max_steps must be positive")));
            }
            if let Some(c) = &sc.converged {
                let terrains = sc.terrains.as_ref().unwrap_or(&s.terrains);
                if let Err(e) = check_converged(c, terrains, sc.victim_iterations.is_some()) {
                    return Err(loc("converged", format!("scale {name}: converged: {e}")));
                }
            }
            if let Some(c) = &sc.seeds {
                let terrains = sc.terrains.as_ref().unwrap_or(&s.terrains);
                if let Err(e) = check_chains(c, terrains, has(StageKind::TrainVictim)) {
                    return Err(loc("seeds", format!("scale {name}: seeds: {e}")));
                }
            }
            if let Some(l) = &sc.learned_terrains {
                let terrains = sc.terrains.as_ref().unwrap_or(&s.terrains);
                if let Err(e) = check_learned(l, terrains) {
                    return Err(loc("learned_terrains", format!("scale {name}: learned_terrains: {e}")));
                }
            }
            // The resolved plan must be valid too.
            let plan = s.resolve_unchecked(&self.name, name);
            for (field, files, stage) in [
                ("victim_files", &sc.victim_files, StageKind::TrainVictim),
                ("adversary_files", &sc.adversary_files, StageKind::TrainAdversary),
                ("defended_files", &sc.defended_files, StageKind::Defend),
            ] {
                let Some(files) = files else { continue };
                if let Err(e) = check_files(files, &plan, stage) {
                    return Err(loc(field, format!("scale {name}: {field}: {e}")));
                }
            }
            if let Err(e) = plan.victim.ppo.validate() {
                return Err(loc("steps", format!("scale {name}: victim ppo: {e}")));
            }
            if let Err(e) = adversary::validate_plan(&plan) {
                return Err(loc("adversary_iterations", format!("scale {name}: {e}")));
            }
            if let Some(a) = &sc.attacks {
                if let Err(e) = check_attacks(a) {
                    return Err(loc("attacks", format!("scale {name}: {e}")));
                }
            }
            if let Some(v) = &sc.victims {
                if let Err(e) = check_victims(v, has(StageKind::Defend)) {
                    return Err(loc("victims", format!("scale {name}: victims: {e}")));
                }
            }
            if let Some(eps) = &sc.eps {
                if let Err(e) = check_eps(eps) {
                    return Err(loc("eps", format!("scale {name}: {e}")));
                }
            }
        }
        Ok(())
    }

    /// A limit error at the field it names: the scale's override of it when
    /// `scale` sets one, else the spec's field, else the scale.
    fn locate(&self, scale: Option<&str>, b: limits::Bad) -> DataError {
        let p = &self.parsed;
        let Some(name) = scale else { return p.error_at(&b.field, b.msg) };
        let sc = &self.spec().scales[name];
        let msg = format!("scale {name}: {}", b.msg);
        match limits::scale_field(&b.field).filter(|f| limits::scale_sets(sc, f)) {
            Some(f) => p.error_at(&["scales", name, f], msg),
            None => p.error_at(&["scales", name], msg),
        }
    }

    fn check_terrains(&self, t: &[TerrainKind], at: &[&str]) -> Result<(), DataError> {
        if t.is_empty() {
            return Err(self.parsed.error_at(at, "no terrains"));
        }
        let mut s = t.to_vec();
        s.sort_by_key(|k| k.name());
        s.dedup();
        if s.len() != t.len() {
            return Err(self.parsed.error_at(at, "a terrain is listed twice"));
        }
        Ok(())
    }

    fn check_eval(&self, attacks: &[attack::Method], eps: &[f32], episodes: usize, at: &[&str]) -> Result<(), DataError> {
        let p = &self.parsed;
        let with = |f: &str| -> Vec<&str> {
            let mut v = at.to_vec();
            v.push(if f == "eps" {
                "eps"
            } else if f == "attacks" {
                "attacks"
            } else {
                "episodes"
            });
            v
        };
        check_attacks(attacks).map_err(|e| p.error_at(&with("attacks"), e))?;
        check_eps(eps).map_err(|e| p.error_at(&with("eps"), e))?;
        if episodes == 0 {
            return Err(p.error_at(&with("episodes"), "episodes must be positive"));
        }
        Ok(())
    }

    /// The plan at scale `scale`; the error lists the scales there are.
    pub fn resolve(&self, scale: &str) -> Result<Plan, DataError> {
        let s = self.spec();
        if !s.scales.contains_key(scale) {
            let scales = s.scales.keys().cloned().collect::<Vec<_>>().join(", ");
            let msg = format!("no scale {scale:?}; the spec has: {scales}");
            return Err(DataError { file: self.parsed.file.clone(), pos: None, msg });
        }
        Ok(s.resolve_unchecked(&self.name, scale))
    }
}

/// The victims an evaluation lists: some, each one the stages make.
fn check_victims(victims: &[VictimKind], defends: bool) -> Result<(), &'static str> {
    if victims.is_empty() {
        return Err("no victims");
    }
    if victims.iter().any(|v| matches!(v, VictimKind::Defended | VictimKind::Control(_))) && !defends {
        return Err("the Defended and Control victims need the Defend stage");
    }
    if victims.iter().any(|v| matches!(v, VictimKind::Snapshot(_))) {
        return Err("snapshots are evaluated through evaluate.maturity");
    }
    Ok(())
}

fn check_attacks(attacks: &[attack::Method]) -> Result<(), String> {
    if attacks.is_empty() {
        return Err("no attacks (use \"none\" for the clean victim)".into());
    }
    let mut s = attacks.to_vec();
    s.sort();
    s.dedup();
    if s.len() != attacks.len() {
        return Err("an attack is listed twice".into());
    }
    Ok(())
}

/// Well-formed entries for a spec that runs the `stage` the files
/// replace: one for chain 0 of every terrain of the plan, and at most one
/// for each other chain (a chain without one trains), each for a chain the
/// plan has (of a victim file, one with its own victim), `control` only
/// among the defences and only for a control the plan evaluates.
fn check_files(files: &[CommittedFile], plan: &Plan, stage: StageKind) -> Result<(), String> {
    if !plan.has(stage) {
        return Err(format!("the spec has no {stage:?} stage to replace"));
    }
    let terrains = &plan.terrains;
    for (i, f) in files.iter().enumerate() {
        let t = f.terrain.name();
        if !terrains.contains(&f.terrain) {
            return Err(format!("terrain {t} is not one of the scale's terrains"));
        }
        let chains = plan.chains(f.terrain);
        if f.chain >= chains {
            return Err(format!("{t} chain {}: the scale has {chains} chain(s) on {t} (seeds)", f.chain));
        }
        if stage == StageKind::TrainVictim && plan.victim_of(f.terrain, f.chain) != f.chain {
            return Err(format!("{t} chain {}: the chain attacks chain 0's victim (seeds: victims = 1)", f.chain));
        }
        if let Some(c) = f.control {
            if stage != StageKind::Defend {
                return Err(format!("{t}: control {} names a control fine-tuning, which only defended_files replace", c.name()));
            }
            if !plan.evaluate.victims.contains(&VictimKind::Control(c)) {
                return Err(format!("{t}: control {}: the scale evaluates no Control({c:?}) victim", c.name()));
            }
        }
        if files[..i].iter().any(|g| (g.terrain, g.chain, g.control) == (f.terrain, f.chain, f.control)) {
            return Err(format!("terrain {t}{} is listed twice", chain_words(f.chain, f.control)));
        }
        if f.sha256.len() != 64 || !f.sha256.bytes().all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b)) {
            return Err(format!("{}: sha256 must be 64 lowercase hex digits", f.file));
        }
        if f.file.is_empty() || Path::new(&f.file).is_absolute() {
            return Err(format!("{:?}: give a path relative to the spec's folder", f.file));
        }
        if !within_project(&f.file) {
            return Err(format!(
                "{:?} leaves the spec's project (the folder above the spec's folder, which holds specs/, golden/ and assets/)",
                f.file
            ));
        }
    }
    if let Some(t) = terrains.iter().find(|&&t| !files.iter().any(|f| (f.terrain, f.chain, f.control) == (t, 0, None))) {
        return Err(format!("no file for terrain {}", t.name()));
    }
    Ok(())
}

/// " chain k" and " control c" where they are not the defaults, for errors.
fn chain_words(chain: u32, control: Option<crate::train::defense::Control>) -> String {
    let mut s = String::new();
    if chain > 0 {
        s += &format!(" chain {chain}");
    }
    if let Some(c) = control {
        s += &format!(" control {}", c.name());
    }
    s
}

/// Whether `file`, relative to the spec's folder, stays inside the folder
/// above it (the project: specs/, golden/, assets/), read lexically; the
/// import checks the real path too (symbolic links).
pub(crate) fn within_project(file: &str) -> bool {
    let mut depth: i64 = 1;
    for c in Path::new(file).components() {
        match c {
            std::path::Component::Normal(_) => depth += 1,
            std::path::Component::CurDir => {}
            std::path::Component::ParentDir => depth -= 1,
            _ => return false,
        }
        if depth < 0 {
            return false;
        }
    }
    true
}

/// A scale's `seeds`: each terrain of the scale at most once, between 1
/// and [`limits::MAX_CHAINS`] chains, and one victim or one per chain.
fn check_chains(c: &[Chains], terrains: &[TerrainKind], trains_victims: bool) -> Result<(), String> {
    if !trains_victims {
        return Err("the spec has no TrainVictim stage to seed".into());
    }
    for (i, x) in c.iter().enumerate() {
        let t = x.terrain.name();
        if !terrains.contains(&x.terrain) {
            return Err(format!("{t} is not a terrain of the scale"));
        }
        if c[..i].iter().any(|y| y.terrain == x.terrain) {
            return Err(format!("{t} is listed twice"));
        }
        if x.chains == 0 || x.chains > limits::MAX_CHAINS {
            return Err(format!("{t}: chains = {} (1 to {})", x.chains, limits::MAX_CHAINS));
        }
        if x.victims != 1 && x.victims != x.chains {
            return Err(format!("{t}: victims = {} (1, or one per chain: {})", x.victims, x.chains));
        }
    }
    Ok(())
}

/// A scale's `learned_terrains`: some of the scale's terrains, each once.
fn check_learned(l: &[TerrainKind], terrains: &[TerrainKind]) -> Result<(), String> {
    if l.is_empty() {
        return Err("no terrains (leave the setting out for every terrain)".into());
    }
    for (i, t) in l.iter().enumerate() {
        if !terrains.contains(t) {
            return Err(format!("{} is not a terrain of the scale", t.name()));
        }
        if l[..i].contains(t) {
            return Err(format!("{} is listed twice", t.name()));
        }
    }
    Ok(())
}

fn check_eps(eps: &[f32]) -> Result<(), String> {
    if eps.is_empty() {
        return Err("the eps grid is empty".into());
    }
    for &e in eps {
        if !(e.is_finite() && e > 0.0) {
            return Err(format!("eps {e} must be finite and > 0"));
        }
    }
    for w in eps.windows(2) {
        if w[0] >= w[1] {
            return Err("the eps grid must be strictly increasing".into());
        }
    }
    Ok(())
}

/// A scale's `converged` list: each terrain of the scale at most once, each
/// after at least one iteration, and not beside `victim_iterations` (which
/// sets every terrain's length).
fn check_converged(c: &[Converged], terrains: &[TerrainKind], victim_iterations: bool) -> Result<(), String> {
    if victim_iterations {
        return Err("victim_iterations already sets every terrain's training length".into());
    }
    for (i, x) in c.iter().enumerate() {
        if !terrains.contains(&x.terrain) {
            return Err(format!("{} is not a terrain of the scale", x.terrain.name()));
        }
        if c[..i].iter().any(|y| y.terrain == x.terrain) {
            return Err(format!("{} is listed twice", x.terrain.name()));
        }
        if x.iterations == 0 {
            return Err(format!("{}: iterations must be positive", x.terrain.name()));
        }
    }
    Ok(())
}

impl Spec {
    /// Applies the overrides of scale `name` (which must exist).
    pub(crate) fn resolve_unchecked(&self, spec: &str, name: &str) -> Plan {
        let sc = self.scales.get(name).cloned().unwrap_or_default();
        let mut victim = self.victim.clone();
        if let Some(n) = sc.victim_iterations {
            victim.iterations = n;
        }
        victim.converged = sc.converged.clone().unwrap_or_default();
        apply_ppo(&mut victim.ppo, &sc);
        if let Some(n) = sc.checkpoint_every {
            victim.checkpoint_every = n;
        }
        if let Some(n) = sc.max_steps {
            victim.env.max_steps = n;
        }
        let mut adversary = self.adversary.clone();
        let mut defense = self.defense.clone();
        adversary::apply_scale(&mut adversary, &mut defense, &sc);
        let mut sarl = self.sarl.clone();
        if let Some(s) = sarl.as_mut() {
            adversary::apply_sarl_scale(s, sc.sarl_iterations, &sc);
        }
        let mut paad = self.paad.clone();
        if let Some(s) = paad.as_mut() {
            adversary::apply_sarl_scale(s, sc.paad_iterations, &sc);
        }
        let mut sarsa = self.sarsa.clone();
        if let Some(s) = sarsa.as_mut() {
            adversary::apply_sarsa_scale(s, &sc);
        }
        let mut evaluate = self.evaluate.clone();
        if let Some(n) = sc.episodes {
            evaluate.episodes = n;
        }
        if let Some(v) = &sc.victims {
            evaluate.victims = v.clone();
        }
        if let Some(a) = &sc.attacks {
            evaluate.attacks = a.clone();
        }
        if let Some(e) = &sc.eps {
            evaluate.eps = e.clone();
        }
        if let Some(n) = sc.rollout_episodes {
            evaluate.rollout_episodes = n;
        }
        Plan {
            spec: spec.to_string(),
            element: self.element.clone(),
            title: self.title.clone(),
            scale: name.to_string(),
            scale_about: sc.about.clone(),
            seed: self.seed,
            terrains: sc.terrains.clone().unwrap_or_else(|| self.terrains.clone()),
            stages: self.stages.clone(),
            victim,
            adversary,
            sarl,
            paad,
            sarsa,
            defense,
            attack: self.attack.clone(),
            evaluate,
            render: self.render.clone(),
            seeds: sc.seeds.clone().unwrap_or_default(),
            learned_terrains: sc.learned_terrains.clone(),
            victim_files: sc.victim_files.clone(),
            adversary_files: sc.adversary_files.clone(),
            defended_files: sc.defended_files.clone(),
        }
    }
}

/// The scale's rollout-size overrides applied to one PPO config.
pub(crate) fn apply_ppo(ppo: &mut PpoConfig, sc: &Scale) {
    apply_rollout(sc, &mut ppo.num_envs, &mut ppo.steps, &mut ppo.minibatches);
}

/// The scale's `num_envs`, `steps` and `minibatches`, where it sets them.
pub(crate) fn apply_rollout(sc: &Scale, num_envs: &mut usize, steps: &mut usize, minibatches: &mut usize) {
    *num_envs = sc.num_envs.unwrap_or(*num_envs);
    *steps = sc.steps.unwrap_or(*steps);
    *minibatches = sc.minibatches.unwrap_or(*minibatches);
}

fn find_file(
    files: &Option<Vec<CommittedFile>>,
    terrain: TerrainKind,
    chain: u32,
    control: Option<crate::train::defense::Control>,
) -> Option<&CommittedFile> {
    files.as_ref()?.iter().find(|f| (f.terrain, f.chain, f.control) == (terrain, chain, control))
}

impl Plan {
    /// The spec's name, e.g. "table2" (`specs/table2.ron`).
    pub fn spec(&self) -> &str {
        &self.spec
    }

    /// The scale's name, e.g. "paper".
    pub fn scale(&self) -> &str {
        &self.scale
    }

    /// Whether the plan runs stages of kind `k`.
    pub fn has(&self, k: StageKind) -> bool {
        self.stages.contains(&k)
    }

    /// Whether the learned attacks beyond the normalised-unit AGMR adversary
    /// train on `terrain` (the scale's `learned_terrains`).
    pub(crate) fn learns_on(&self, terrain: TerrainKind) -> bool {
        self.learned_terrains.as_ref().is_none_or(|l| l.contains(&terrain))
    }

    /// Whether `attack` with its budget in `units` is evaluated on
    /// `terrain`: not where the network it needs is not trained.
    pub(crate) fn evaluates(&self, terrain: TerrainKind, attack: attack::Method, units: &attack::EpsUnits) -> bool {
        match attack {
            attack::Method::Agmr => units.is_normalised() || self.learns_on(terrain),
            attack::Method::Sarl | attack::Method::Paad | attack::Method::Sarsa => self.learns_on(terrain),
            _ => true,
        }
    }

    /// The training chains on `terrain`: 1 where `seeds` names none.
    pub(crate) fn chains(&self, terrain: TerrainKind) -> u32 {
        self.seeds.iter().find(|c| c.terrain == terrain).map_or(1, |c| c.chains)
    }

    /// The victim chain `k` attacks and defends on `terrain`: its own, or
    /// chain 0's where the terrain has one victim.
    pub(crate) fn victim_of(&self, terrain: TerrainKind, k: u32) -> u32 {
        match self.seeds.iter().find(|c| c.terrain == terrain) {
            Some(c) if c.victims == c.chains => k,
            _ => 0,
        }
    }

    /// The committed victim that replaces chain `chain`'s training on `terrain`, if any.
    pub(crate) fn victim_file(&self, terrain: TerrainKind, chain: u32) -> Option<&CommittedFile> {
        find_file(&self.victim_files, terrain, chain, None)
    }

    /// The committed adversary that replaces chain `chain`'s training on `terrain`, if any.
    pub(crate) fn adversary_file(&self, terrain: TerrainKind, chain: u32) -> Option<&CommittedFile> {
        find_file(&self.adversary_files, terrain, chain, None)
    }

    /// The committed defence (or, with `control`, control fine-tuning) that
    /// replaces chain `chain`'s Defend stage on `terrain`, if any.
    pub(crate) fn defended_file(
        &self,
        terrain: TerrainKind,
        chain: u32,
        control: Option<crate::train::defense::Control>,
    ) -> Option<&CommittedFile> {
        find_file(&self.defended_files, terrain, chain, control)
    }

    /// The canonical text of the plan (what is hashed).
    pub fn canonical(&self) -> String {
        ron::ser::to_string_pretty(self, ron::ser::PrettyConfig::default().struct_names(true)).expect("a plan always serialises")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// specs/table2.ron with `evaluate` ending in `extra`, loaded from a temp file.
    fn table2_with(name: &str, extra: &str) -> Result<LoadedSpec, DataError> {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("specs/table2.ron");
        let text = std::fs::read_to_string(&path).unwrap();
        let at = "        rollout_episodes: 1,";
        assert!(text.contains(at));
        let d = std::env::temp_dir().join(format!("agmr-margins-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let p = d.join("table2.ron");
        std::fs::write(&p, text.replacen(at, &format!("{at}\n        {extra}"), 1)).unwrap();
        let l = load(&p);
        std::fs::remove_dir_all(&d).unwrap();
        l
    }

    /// Margins at their defaults are not written, so the plans (and the
    /// keys) of specs without them stay; others are, and bad ones refused.
    #[test]
    fn margins_are_written_only_off_their_defaults() {
        let plan = |l: LoadedSpec| ron::to_string(&l.resolve("smoke").unwrap().evaluate).unwrap();
        let plain = plan(table2_with("plain", "").unwrap());
        assert!(!plain.contains("margins"), "{plain}");
        assert_eq!(plan(table2_with("default", "margins: (r: 0.01, v: 0.05, f: 0.0),").unwrap()), plain);
        let l = table2_with("set", "margins: (r: 0.02),").unwrap();
        assert_eq!(l.spec().evaluate.margins, Margins { r: 0.02, ..Margins::default() });
        assert!(plan(l).contains("margins:(r:0.02,v:0.05,f:0.0)"));
        for bad in ["margins: (r: -0.01),", "margins: (v: inf),", "margins: (f: 1.5),"] {
            let e = table2_with("bad", bad).err().map(|e| e.to_string()).unwrap_or_default();
            assert!(e.contains("margins must be finite"), "{bad}: {e}");
        }
    }
}
