//! The stages that take a committed file instead of computing it: a victim
//! (a scale's `victim_files`, or a maturity snapshot), an AGMR adversary
//! (`adversary_files`) or a defence (`defended_files`).
//!
//! Every file is addressed by its content: its real path must stay inside
//! the spec's project and its sha256 must be the one the spec gives. An
//! adversary or a defence must also record the inputs this plan gives it
//! (the victim's weights hash; the defence's adversary too) and exactly the
//! settings the stage it replaces would train with, so an import is that
//! stage's result or an error, never a file trained otherwise.

use super::adversarial::ADVERSARY;
use super::Result;
use crate::artifacts::POLICY;
use crate::rl::ppo::Agent;
use crate::rl::TrainError;
use crate::spec::CommittedFile;
use crate::train::adversary::AdversaryConfig;
use crate::train::defense::DefenseConfig;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Why a committed file (a victim, an AGMR adversary, a defence) cannot be
/// imported: its path, its content, or what it was trained from and with.
#[derive(Debug, thiserror::Error)]
pub enum ImportError {
    /// A committed file's path (a scale's `field`: `victim_files`, ...)
    /// that cannot be resolved or read.
    #[error("{field}: cannot {op} {}", path.display())]
    Io {
        /// The scale's field that names the file.
        field: &'static str,
        /// What failed: "resolve" or "read".
        op: &'static str,
        /// The path.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A spec whose folder is at the top of the file system (`/tmp`, `/`),
    /// so that the project above it would be the whole file system.
    #[error("{field}: the spec's folder {} has no project folder above it, so no committed file can be confined to one: put the spec in a project's specs/ folder", base.display())]
    NoProject {
        /// The scale's field that names a committed file.
        field: &'static str,
        /// The spec's folder.
        base: PathBuf,
    },
    /// A committed file whose real path (links resolved) leaves the
    /// spec's project (the folder above the spec's folder).
    #[error("{field}: {} is {}, outside the spec's project {}", file.display(), real.display(), project.display())]
    Outside {
        /// The scale's field that names the file.
        field: &'static str,
        /// The path as the spec gives it (joined to the spec's folder).
        file: PathBuf,
        /// Its real path.
        real: PathBuf,
        /// The project folder.
        project: PathBuf,
    },
    /// A committed file that cannot be read (too large, not a regular file, ...).
    #[error("{field}: {}: {why}", file.display())]
    Unreadable {
        /// The scale's field that names the file.
        field: &'static str,
        /// The committed file.
        file: PathBuf,
        /// Why it cannot be read.
        why: String,
    },
    /// A committed file whose sha256 is not the one the spec gives.
    #[error("{field}: {} has sha256 {got}, the spec says {want}; refusing a changed {what}", file.display())]
    Changed {
        /// The scale's field that names the file.
        field: &'static str,
        /// What the file holds: "victim", "adversary", "defence".
        what: &'static str,
        /// The committed file.
        file: PathBuf,
        /// Its sha256 (hex).
        got: String,
        /// The sha256 the spec gives (hex).
        want: String,
    },
    /// A committed file with the right sha256 that does not load as what it should hold.
    #[error("{field}: {} is not {what}", file.display())]
    NotA {
        /// The scale's field that names the file.
        field: &'static str,
        /// What it should hold: "a victim policy", "an AGMR adversary", ...
        what: &'static str,
        /// The committed file.
        file: PathBuf,
        /// Why it does not load.
        #[source]
        source: Box<TrainError>,
    },
    /// A committed adversary or defence that was trained from another input
    /// than the plan's (another victim, another adversary).
    #[error("{field}: {} was trained against the {input} of hash {found}, not the plan's ({given}); refusing it", file.display())]
    OtherInput {
        /// The scale's field that names the file.
        field: &'static str,
        /// The committed file.
        file: PathBuf,
        /// Which input: "victim" or "adversary".
        input: &'static str,
        /// The input's hash the file records.
        found: String,
        /// The hash of the plan's input.
        given: String,
    },
    /// A committed defence checkpoint that is not its run's last.
    #[error("{field}: {} is a checkpoint after {iteration} of its {iterations} iterations, not the final one; refusing it", file.display())]
    Unfinished {
        /// The scale's field that names the file.
        field: &'static str,
        /// The committed file.
        file: PathBuf,
        /// Iterations it completed.
        iteration: u64,
        /// Iterations of the run.
        iterations: u64,
    },
    /// A committed adversary or defence that was trained with other settings
    /// than the plan's stage would use.
    #[error("{field}: {} was trained with other settings than the plan's {stage} stage ({why}); refusing it", file.display())]
    OtherSettings {
        /// The scale's field that names the file.
        field: &'static str,
        /// The committed file.
        file: PathBuf,
        /// The stage kind it replaces.
        stage: &'static str,
        /// The first setting that differs, or what the file lacks.
        why: String,
    },
}

/// The bytes of committed file `f` (relative to the spec's folder `base`),
/// named in errors by the scale's `field`, holding a `what`.
fn read(f: &CommittedFile, field: &'static str, what: &'static str, base: &Path) -> Result<(PathBuf, Vec<u8>), ImportError> {
    let src = base.join(&f.file);
    let io = |op, path: &Path| {
        let path = path.to_path_buf();
        move |source| ImportError::Io { field, op, path, source }
    };
    // The real path (symbolic links resolved) must stay in the spec's project too.
    let project = base.join("..").canonicalize().map_err(io("resolve", &base.join("..")))?;
    // A spec in a folder just below the root (/tmp/x.ron) would make the
    // whole file system its project. Refused rather than confined to the
    // spec's own folder: the paths a spec gives are relative to its folder
    // and lead through `..` into the project (`../assets/...`), so a
    // narrower boundary would only refuse them later, less clearly.
    if project.parent().is_none() {
        return Err(ImportError::NoProject { field, base: base.to_path_buf() });
    }
    let real = src.canonicalize().map_err(io("read", &src))?;
    if !real.starts_with(&project) {
        return Err(ImportError::Outside { field, file: src, real, project });
    }
    let bytes = crate::ronfile::read_input(&real, crate::spec::limits::MAX_WEIGHTS_BYTES, "weights file")
        .map_err(|why| ImportError::Unreadable { field, file: src.clone(), why })?;
    let got = crate::hash::sha256_bytes(&bytes);
    if got != f.sha256 {
        return Err(ImportError::Changed { field, what, file: src, got, want: f.sha256.clone() });
    }
    Ok((src, bytes))
}

/// Copies a committed victim into `dir` as its policy, after checking its
/// sha256 and that it loads as a policy.
pub(crate) fn victim(v: &CommittedFile, base: &Path, dir: &Path) -> Result<()> {
    let field = "victim_files";
    let (src, bytes) = read(v, field, "victim", base)?;
    let dst = dir.join(POLICY);
    crate::nn::io::save_bytes(&dst, &bytes)?;
    Agent::load(&dst).map_err(|e| ImportError::NotA { field, what: "a victim policy", file: src, source: Box::new(e) })?;
    Ok(())
}

/// Copies a committed AGMR adversary into `dir`, after checking its sha256,
/// that it loads as a mask network, that it was trained against the victim
/// at `victim` and with exactly the settings `want`.
pub(crate) fn adversary(f: &CommittedFile, want: &AdversaryConfig, victim: &Path, base: &Path, dir: &Path) -> Result<()> {
    let field = "adversary_files";
    let (src, bytes) = read(f, field, "adversary", base)?;
    let not_a = |e: TrainError| ImportError::NotA { field, what: "an AGMR adversary", file: src.clone(), source: Box::new(e) };
    let meta = crate::train::adversary::read_meta(&src, &bytes).map_err(not_a)?;
    let victim_hash = Agent::load(victim).map_err(TrainError::loading("victim", victim))?.0.hash();
    same_input(field, &src, "victim", &meta.victim_hash, &victim_hash)?;
    same_settings(field, &src, "TrainAdversary", &meta.config, want)?;
    let dst = dir.join(ADVERSARY);
    crate::nn::io::save_bytes(&dst, &bytes)?;
    crate::train::adversary::load_agmr_policy(&dst).map_err(not_a)?;
    Ok(())
}

/// Writes the policy of a committed defence or control fine-tuning (its
/// final checkpoint) into `dir`, after checking its sha256, that it
/// completed `want.iterations` with exactly the settings `want`, and that it
/// started from the victim at `victim` under the adversary in
/// `adversary_dir` (a control: none). The policy is the one `repro export`
/// writes from that checkpoint: byte for byte the Defend stage's.
pub(crate) fn defended(
    f: &CommittedFile,
    want: &DefenseConfig,
    victim: &Path,
    adversary_dir: Option<&Path>,
    base: &Path,
    dir: &Path,
) -> Result<()> {
    let field = "defended_files";
    let (src, bytes) = read(f, field, "defence", base)?;
    let not_a = |e: TrainError| ImportError::NotA { field, what: "a defence checkpoint", file: src.clone(), source: Box::new(e) };
    let (iteration, run, agent, ppo) = crate::train::defense::read_checkpoint(&src, &bytes).map_err(not_a)?;
    let victim_hash = Agent::load(victim).map_err(TrainError::loading("victim", victim))?.0.hash();
    same_input(field, &src, "victim", &run.victim_hash, &victim_hash)?;
    // The settings say which it is: a control records no adversary.
    let adversary_hash = match (want.train.control, adversary_dir) {
        (Some(c), _) => crate::train::defense::no_adversary(c),
        (None, Some(d)) => {
            let adversary = d.join(ADVERSARY);
            let mask = crate::train::adversary::load_agmr_policy(&adversary).map_err(TrainError::loading("adversary", &adversary))?;
            crate::train::defense::policy_hash(&mask)
        }
        (None, None) => return Err(TrainError::Config(crate::error::ConfigError("a defence's import needs its adversary".into())).into()),
    };
    same_input(field, &src, "adversary", &run.adversary_hash, &adversary_hash)?;
    same_settings(field, &src, "Defend", &run.config, want)?;
    if iteration != want.train.iterations {
        return Err(ImportError::Unfinished { field, file: src, iteration, iterations: want.train.iterations }.into());
    }
    agent.save(&dir.join(POLICY), &ppo)?;
    Ok(())
}

/// [`ImportError::OtherInput`] unless the recorded hash is the plan's.
fn same_input(field: &'static str, file: &Path, input: &'static str, found: &str, given: &str) -> Result<(), ImportError> {
    if found == given {
        return Ok(());
    }
    Err(ImportError::OtherInput { field, file: file.to_path_buf(), input, found: found.into(), given: given.into() })
}

/// [`ImportError::OtherSettings`] naming the first setting that
/// differs, unless `found` equals `want`.
fn same_settings<T: Serialize + PartialEq>(
    field: &'static str,
    file: &Path,
    stage: &'static str,
    found: &T,
    want: &T,
) -> Result<(), ImportError> {
    if found == want {
        return Ok(());
    }
    let pretty = |x: &T| ron::ser::to_string_pretty(x, Default::default()).unwrap_or_default();
    let (a, b) = (pretty(found), pretty(want));
    let why = match a.lines().zip(b.lines()).find(|(x, y)| x != y) {
        Some((x, y)) => format!("the file has `{}`, the plan `{}`", x.trim(), y.trim()),
        None => "their settings differ".into(),
    };
    Err(ImportError::OtherSettings { field, file: file.to_path_buf(), stage, why })
}
