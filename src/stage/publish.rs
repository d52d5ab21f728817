//! `repro publish`: a finished run's trainings as committed files, for a
//! scale that evaluates from them instead of training them again
//! (`victim_files`, `adversary_files`, `defended_files`). Each trained
//! victim, normalised-unit AGMR adversary, defence and control fine-tuning
//! of every chain is copied out under `<assets>/{victims,adversaries,defences}/<set>/`
//! as `<terrain>[-s<k>]` (a control as `control-<name>-<terrain>[-s<k>]`),
//! after checking it against the run's manifest, and the entries that import
//! it are returned with their sha256 for the spec.
//!
//! A defence is committed as its final checkpoint, which the import checks
//! for its victim, adversary and settings; the manifest records only its
//! policy, so the checkpoint is taken only when its network and normaliser
//! are that recorded policy's.

use super::plan::{adversary_stage, chain_suffix, control_stage, defended_stage, victim_stage};
use super::verify::{self, StoreError, MAX_RECORD_BYTES};
use super::{stage_dir, Manifest};
use crate::artifacts::POLICY;
use crate::attack::EpsUnits;
use crate::fsio::{self, ReadError, MAX_TENSORS_BYTES};
use crate::nn::io::FileError;
use crate::rl::ppo::Agent;
use crate::rl::TrainError;
use crate::spec::{Plan, VictimKind};
use crate::terrain::TerrainKind;
use crate::train::defense::Control;
use std::path::{Path, PathBuf};

/// Why a run's trainings cannot be published.
#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    /// The folder is no finished run, or a record of it is unreadable.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A stage's file differs from the run's record of it.
    #[error("stage {stage}: {} is not what the run recorded ({why}); run `repro audit` on the folder", file.display())]
    Altered {
        /// The stage.
        stage: String,
        /// The file in its folder.
        file: PathBuf,
        /// How it differs.
        why: String,
    },
    /// A file already at a destination, with other bytes.
    #[error("{} exists with other contents (sha256 {found}, this run's is {want}); --force replaces it", path.display())]
    Exists {
        /// The destination.
        path: PathBuf,
        /// Its sha256.
        found: String,
        /// The sha256 of the file that would replace it.
        want: String,
    },
    /// Reading or writing a file.
    #[error(transparent)]
    File(#[from] FileError),
    /// Loading a trained network to check it.
    #[error(transparent)]
    Train(#[from] TrainError),
}

/// One committed file written, as a scale's file list names it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Entry {
    /// The scale's field: `victim_files`, `adversary_files` or `defended_files`.
    pub field: &'static str,
    /// The stage whose output it is.
    pub stage: String,
    /// Its terrain.
    pub terrain: TerrainKind,
    /// The training chain.
    pub chain: u32,
    /// The control fine-tuning it is, if one.
    pub control: Option<Control>,
    /// Where it was written.
    pub file: PathBuf,
    /// Its sha256.
    pub sha256: String,
    /// False when the destination already held these bytes.
    pub written: bool,
}

impl Entry {
    /// The entry as a scale's list holds it, `file` written as `path`
    /// (relative to the spec's folder).
    pub fn ron(&self, path: &str) -> String {
        let chain = if self.chain == 0 { String::new() } else { format!(", chain: {}", self.chain) };
        let control = self.control.map_or(String::new(), |c| format!(", control: Some({c:?})"));
        format!("(terrain: {}{chain}{control}, file: {path:?}, sha256: {:?}),", self.terrain.name(), self.sha256)
    }
}

/// What [`publish`] did.
#[derive(Debug)]
pub struct Published {
    /// Every file, in the order of the scale's lists: victims, adversaries, defences.
    pub entries: Vec<Entry>,
    /// Trainings no committed file can stand in for (SA-RL, PA-AD, robust
    /// Sarsa, AGMR in raw units) and stages that were imports already:
    /// a scale that imports the entries still trains or imports these.
    pub left: Vec<String>,
}

/// What a committed file stands in for.
#[derive(Clone, Copy, PartialEq, Eq)]
enum What {
    Victim,
    Adversary,
    Defence,
}

impl What {
    /// The scale's list that names it.
    fn field(self) -> &'static str {
        match self {
            What::Victim => "victim_files",
            What::Adversary => "adversary_files",
            What::Defence => "defended_files",
        }
    }
    /// Its folder under the assets.
    fn folder(self) -> &'static str {
        match self {
            What::Victim => "victims",
            What::Adversary => "adversaries",
            What::Defence => "defences",
        }
    }
    /// The stage output the manifest records for it.
    fn output(self) -> &'static str {
        match self {
            What::Adversary => super::adversarial::ADVERSARY,
            What::Victim | What::Defence => POLICY,
        }
    }
}

/// One trained stage whose file is to be published.
struct Trained {
    what: What,
    stage: String,
    terrain: TerrainKind,
    chain: u32,
    control: Option<Control>,
}

impl Trained {
    /// Its file's name: `<terrain>[-s<k>]`, a control's `control-<name>-<terrain>[-s<k>]`.
    fn name(&self) -> String {
        let base = format!("{}{}", self.terrain.name(), chain_suffix(self.chain));
        self.control.map_or(base.clone(), |c| format!("control-{}-{base}", c.name()))
    }

    /// The bytes to commit, checked against the run's record: the recorded
    /// output itself, or for a defence its final checkpoint, whose policy
    /// must be the recorded one.
    fn source(&self, run: &Path, manifest: &Manifest, plan: &Plan) -> Result<Vec<u8>, PublishError> {
        let recorded = recorded(run, manifest, &self.stage, self.what.output())?;
        if self.what != What::Defence {
            return Ok(recorded);
        }
        let dir = stage_dir(run, &self.stage);
        let ckpt = crate::rl::checkpoint::path_for(&dir, plan.defense.iterations);
        let bytes = fsio::read_own(&ckpt, MAX_TENSORS_BYTES, "defence checkpoint").map_err(FileError::from)?;
        let (iteration, _, agent, _) = crate::train::defense::read_checkpoint(&ckpt, &bytes)?;
        let (want, _) = Agent::load(&dir.join(POLICY))?;
        if iteration != plan.defense.iterations || agent.hash() != want.hash() {
            let why = format!("iteration {iteration}, its network and normaliser not those of the recorded {POLICY}");
            return Err(PublishError::Altered { stage: self.stage.clone(), file: ckpt, why });
        }
        Ok(bytes)
    }
}

/// Publishes the trainings of the finished run `run` under `assets`, as the
/// set `set` (the module doc gives the layout). A destination holding other
/// bytes is an error unless `force`.
pub fn publish(run: &Path, assets: &Path, set: &str, force: bool) -> Result<Published, PublishError> {
    let manifest = verify::read_manifest(run)?;
    let plan_path = run.join("plan.ron");
    let text = verify::read_record(&plan_path, MAX_RECORD_BYTES).map_err(|why| StoreError::BadRecord { path: plan_path.clone(), why })?;
    let plan: Plan = ron::from_str(&text).map_err(|e| StoreError::BadRecord { path: plan_path, why: e.to_string() })?;

    // In the order of the scale's lists: victims, adversaries, defences.
    let job = |what, stage, terrain, chain, control| Trained { what, stage, terrain, chain, control };
    let chains = |t| 0..plan.chains(t);
    let mut jobs = Vec::new();
    for &t in &plan.terrains {
        for k in chains(t).filter(|&k| plan.victim_of(t, k) == k) {
            jobs.push(job(What::Victim, victim_stage(&plan, t, k), t, k, None));
        }
    }
    for &t in &plan.terrains {
        for k in chains(t) {
            jobs.push(job(What::Adversary, adversary_stage(&plan, t, k, &EpsUnits::Normalised), t, k, None));
        }
    }
    let controls: Vec<Control> =
        plan.evaluate.victims.iter().filter_map(|v| if let VictimKind::Control(c) = v { Some(*c) } else { None }).collect();
    for &t in &plan.terrains {
        for k in chains(t) {
            jobs.push(job(What::Defence, defended_stage(&plan, t, k), t, k, None));
            for &c in &controls {
                jobs.push(job(What::Defence, control_stage(&plan, t, c, k), t, k, Some(c)));
            }
        }
    }

    let mut out = Published { entries: Vec::new(), left: Vec::new() };
    for job in jobs {
        let Some(rec) = manifest.stages.iter().find(|r| r.name == job.stage) else { continue };
        if !rec.kind.is_training() {
            out.left.push(format!("{} (an import already)", rec.name));
            continue;
        }
        let bytes = job.source(run, &manifest, &plan)?;
        let to = assets.join(job.what.folder()).join(set).join(format!("{}.safetensors", job.name()));
        let sha256 = crate::hash::sha256_bytes(&bytes);
        let written = place(&to, &bytes, &sha256, force)?;
        let Trained { what, stage, terrain, chain, control } = job;
        out.entries.push(Entry { field: what.field(), stage, terrain, chain, control, file: to, sha256, written });
    }
    for r in manifest.stages.iter().filter(|r| r.kind.is_training() && !out.entries.iter().any(|e| e.stage == r.name)) {
        out.left.push(format!("{} (no committed file stands in for it)", r.name));
    }
    Ok(out)
}

/// The bytes of output `file` of `stage`, which must be the ones the manifest records.
fn recorded(run: &Path, manifest: &Manifest, stage: &str, file: &str) -> Result<Vec<u8>, PublishError> {
    let path = stage_dir(run, stage).join(file);
    let altered = |why: String| PublishError::Altered { stage: stage.into(), file: path.clone(), why };
    let rec = manifest.stages.iter().find(|r| r.name == stage).and_then(|r| r.outputs.iter().find(|o| o.file == file));
    let Some(rec) = rec else { return Err(altered("the manifest records no such output".into())) };
    let bytes = fsio::read_own(&path, MAX_TENSORS_BYTES, "stage output").map_err(FileError::from)?;
    let found = crate::hash::sha256_bytes(&bytes);
    if found != rec.sha256 {
        return Err(altered(format!("sha256 {found}, recorded {}", rec.sha256)));
    }
    Ok(bytes)
}

/// Writes `bytes` (sha256 `sha256`) with its sidecar at `to`, unless `to`
/// holds them already (false). Other bytes there are kept unless `force`.
fn place(to: &Path, bytes: &[u8], sha256: &str, force: bool) -> Result<bool, PublishError> {
    match fsio::read_own(to, MAX_TENSORS_BYTES, "committed file") {
        Ok(old) => {
            let found = crate::hash::sha256_bytes(&old);
            if found == sha256 {
                return Ok(false);
            }
            if !force {
                return Err(PublishError::Exists { path: to.to_path_buf(), found, want: sha256.into() });
            }
        }
        Err(ReadError::Io { source, .. }) if source.kind() == std::io::ErrorKind::NotFound => {}
        // A link, a FIFO, a folder: never written through, even with --force.
        Err(e) => return Err(FileError::from(e).into()),
    }
    if let Some(parent) = to.parent() {
        std::fs::create_dir_all(parent).map_err(|source| FileError::Io { op: "create", path: parent.to_path_buf(), source })?;
    }
    crate::nn::io::save_bytes(to, bytes)?;
    Ok(true)
}

/// `to` relative to the folder `from` (both resolved), as a spec names a
/// committed file; None when either cannot be resolved.
pub fn relative(from: &Path, to: &Path) -> Option<String> {
    let (from, to) = (from.canonicalize().ok()?, to.canonicalize().ok()?);
    let common = from.components().zip(to.components()).take_while(|(a, b)| a == b).count();
    let mut rel = PathBuf::new();
    for _ in from.components().skip(common) {
        rel.push("..");
    }
    for c in to.components().skip(common) {
        rel.push(c);
    }
    Some(rel.to_string_lossy().into_owned())
}
