//! The schemas of the files stages write and read (summaries, curves,
//! results), their names and the run's naming rules: the leaf that both the
//! stages (`stage`) and the renders (`report`) use, so neither imports the
//! other's internals.

use crate::attack::Method;
use crate::eval::stats::ClaimVerdict;
use crate::eval::{AttackDiagnostics, EpisodeResult, Intervals};
use crate::nn::io::FileError;
use crate::seed::SeedKey;
use crate::spec::{StageKind, VictimKind};
use crate::terrain::TerrainKind;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The key of every evaluation of a run with master seed `seed`: its
/// episode seeds and its bootstrap stream.
pub(crate) fn eval_key(seed: u64) -> SeedKey {
    SeedKey::root(seed).child("eval")
}

/// The file a victim stage (TrainVictim or Defend) leaves its policy in.
pub(crate) const POLICY: &str = "policy.safetensors";
/// The training curve: log.csv without its wall-clock column.
pub(crate) const CURVE: &str = "curve.csv";

/// `summary.ron` of an evaluation stage: its row of `results.ron` and every
/// episode's own numbers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalOutput {
    /// What was evaluated, and its R, V and F with their intervals.
    pub row: EvalRow,
    /// Every episode's own numbers, in episode order.
    pub(crate) per_episode: Vec<EpisodeResult>,
    /// The budget's units (written only when not normalised).
    #[serde(default, skip_serializing_if = "crate::attack::EpsUnits::is_normalised")]
    pub(crate) units: crate::attack::EpsUnits,
    /// `evaluate.diagnostics` (written only when asked for).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) diagnostics: Option<AttackDiagnostics>,
}

/// A training curve: column names and rows.
#[derive(Clone, Debug, Default)]
pub(crate) struct Curve {
    /// The header's column names, e.g. `iteration`, `reward_per_step`.
    pub(crate) columns: Vec<String>,
    /// One row per line after the header; a cell that does not parse is NaN.
    pub(crate) rows: Vec<Vec<f64>>,
}

impl Curve {
    /// Reads a CSV file of numbers (`curve.csv`, an evaluation's
    /// `records.csv`): a header line, then one row per line.
    pub(crate) fn read(path: &Path) -> Result<Curve, FileError> {
        let text = crate::fsio::read_text(path, crate::fsio::MAX_CSV_BYTES, "CSV file")?;
        let mut lines = text.lines();
        let columns = lines.next().unwrap_or("").split(',').map(String::from).collect();
        let rows = lines.map(|l| l.split(',').map(|x| x.parse::<f64>().unwrap_or(f64::NAN)).collect()).collect();
        Ok(Curve { columns, rows })
    }
    /// The values of column `name`, one per row (NaN where a row is short);
    /// None without such a column.
    pub(crate) fn column(&self, name: &str) -> Option<Vec<f64>> {
        let i = self.columns.iter().position(|c| c == name)?;
        Some(self.rows.iter().map(|r| r.get(i).copied().unwrap_or(f64::NAN)).collect())
    }
}

/// `results.ron`: every number the run produced, compactly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Results {
    /// The spec's name (its file stem, e.g. "table2").
    pub(crate) spec: String,
    /// The paper element reproduced, e.g. "Table 2".
    pub(crate) element: String,
    /// The scale the run used.
    pub(crate) scale: String,
    /// The last row of every training curve.
    pub(crate) training: Vec<TrainingEnd>,
    /// One row per evaluation stage, in graph order.
    pub evaluations: Vec<EvalRow>,
    /// The paper's claims this run can test, and whether each holds here
    /// (true, false or inconclusive).
    pub(crate) claims: Vec<Claim>,
}

/// The JSON twin of `results.ron` in a run folder.
pub(crate) const RESULTS_JSON: &str = "results.json";

/// The end of one training stage's curve, in `results.ron`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct TrainingEnd {
    /// The training stage's name, e.g. `train-victim-flat`.
    pub(crate) stage: String,
    /// Rows of its curve (iterations logged).
    pub(crate) iterations: usize,
    /// The curve's last reward column (reward_per_step, or the adversary's own).
    pub(crate) last: Vec<(String, f64)>,
}

/// One evaluation: what was evaluated and its summary numbers (a row of
/// `results.ron`; with the per-episode numbers, [`EvalOutput`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalRow {
    /// The terrain evaluated on.
    pub terrain: TerrainKind,
    /// Which victim was attacked.
    pub(crate) victim: VictimKind,
    /// The attack ("none" for the clean victim).
    pub attack: Method,
    /// The budget; None for "none".
    pub(crate) eps: Option<f32>,
    /// Reward per step: mean and population std over episodes.
    pub r: (f64, f64),
    /// Forward velocity: mean and std.
    pub v: (f64, f64),
    /// Falls.
    pub f: usize,
    /// 95% bootstrap intervals of R, V and F.
    pub ci: Intervals,
    /// Episodes run.
    pub(crate) episodes: usize,
    /// The largest |eta_j| applied.
    pub(crate) max_abs_perturbation: f32,
    /// The norms of the perturbations applied (none for the clean victim).
    #[serde(default)]
    pub(crate) realised: crate::eval::Realised,
    /// The training chain evaluated (not written for chain 0).
    #[serde(default, skip_serializing_if = "crate::ronfile::is_zero")]
    pub(crate) chain: u32,
}

/// One of the paper's claims tested on the run's numbers: one family of
/// comparisons (`report::claims` gives the rules).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Claim {
    /// The claim in the paper's words (`assets/paper-results.ron`).
    pub(crate) claim: String,
    /// True when every comparison holds (or is equivalent where the
    /// statement allows a tie) on all three terrains, False when one is
    /// refuted, else Inconclusive.
    pub(crate) verdict: ClaimVerdict,
    /// The verdicts counted, and the terrains the run could not test.
    pub(crate) detail: String,
    /// The training chain whose evaluations decided it (not written for chain 0).
    #[serde(default, skip_serializing_if = "crate::ronfile::is_zero")]
    pub(crate) chain: u32,
    /// When not 0: decided from chains 0 to pooled - 1 together (two-level
    /// bootstrap over chains then episodes; falls by McNemar over every
    /// chain's discordant episodes), not from `chain` alone. Not written for 0.
    #[serde(default, skip_serializing_if = "crate::ronfile::is_zero")]
    pub(crate) pooled: u32,
    /// Every comparison, in the order tested.
    pub(crate) comparisons: Vec<Comparison>,
}

/// What a comparison compares, a - b per episode.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) enum Quantity {
    /// Reward per step: the mean difference.
    R,
    /// Forward velocity: the mean difference.
    V,
    /// Falls: the difference of the fall counts.
    F,
    /// The reward drop R(no attack) - R(attack) under this attack: the mean
    /// difference of the two victims' drops.
    Drop(Method),
}

/// The statement a comparison tests about a - b.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) enum Statement {
    /// a lower than b (a - b < 0).
    Lower,
    /// a at least b (a - b >= 0: a tie holds).
    AtLeast,
}

/// The outcome of one comparison, at 5% and the spec's margin.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) enum Verdict {
    /// Significant after Holm, and the interval beyond the margin on the
    /// statement's side.
    Holds,
    /// Significant after Holm, and the interval beyond the margin on the
    /// other side.
    Refuted,
    /// The whole interval within the margin.
    Equivalent,
    /// None of these.
    Inconclusive,
}

impl Verdict {
    /// Lower-case name, as in reports.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Verdict::Holds => "holds",
            Verdict::Refuted => "refuted",
            Verdict::Equivalent => "equivalent",
            Verdict::Inconclusive => "inconclusive",
        }
    }
}

/// One comparison of a claim: a row of its table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(crate) struct Comparison {
    /// The terrain of both evaluations.
    pub(crate) terrain: TerrainKind,
    /// The budget of both (None: the claim's attacks at several budgets
    /// are not compared here, or it has none).
    pub(crate) eps: Option<f32>,
    /// What is compared.
    pub(crate) quantity: Quantity,
    /// The first side: an attack (claims 1 and 3) or a victim (claim 2).
    pub(crate) a: String,
    /// The second side.
    pub(crate) b: String,
    /// The statement tested about a - b.
    pub(crate) statement: Statement,
    /// a - b: the mean per episode, or the difference of fall counts.
    pub(crate) estimate: f64,
    /// Its 95% interval: paired percentile bootstrap over episodes, or for
    /// F exact given the discordant episodes.
    pub(crate) interval: crate::eval::stats::Interval,
    /// F: the episodes where only a fell, and where only b fell.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub(crate) discordant: Option<(usize, usize)>,
    /// Two-sided p of "no difference": bootstrap, or exact McNemar for F.
    pub(crate) p: f64,
    /// `p` adjusted by Holm's step-down within the claim.
    pub(crate) p_holm: f64,
    /// The outcome.
    pub(crate) verdict: Verdict,
}

/// The `summary.ron` of the evaluation stage stored in `dir`.
pub(crate) fn read_summary(dir: &Path) -> Result<EvalOutput, FileError> {
    let p = dir.join(SUMMARY);
    let t = crate::fsio::read_own_text(&p, crate::fsio::MAX_SUMMARY_BYTES, "summary")?;
    ron::from_str(&t).map_err(FileError::parse(&p))
}

/// The summary file of an evaluation stage.
pub(crate) const SUMMARY: &str = "summary.ron";

/// The name of an evaluation stage (a budget in other than normalised
/// units adds its units: `-raw`, `-perdim`).
pub(crate) fn eval_name(
    terrain: TerrainKind,
    victim: VictimKind,
    attack: Method,
    eps: Option<f32>,
    units: &crate::attack::EpsUnits,
) -> String {
    let suffix = units.suffix();
    match eps {
        Some(e) => format!("eval-{}-{}-{attack}-{e}{suffix}", terrain.name(), victim.name()),
        None => format!("eval-{}-{}-{attack}", terrain.name(), victim.name()),
    }
}

/// A stage another stage reads: its name, kind and stored folder.
#[derive(Clone, Debug)]
pub(crate) struct StageInput {
    /// The stage's name.
    pub(crate) name: String,
    /// Its kind (from its `stage.ron`).
    pub(crate) kind: StageKind,
    /// Its folder, `<run>/stages/<name>`.
    pub(crate) dir: PathBuf,
}
