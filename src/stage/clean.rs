//! No data loss: a run writes only into an empty folder or a run folder, and
//! removes only files it wrote and listed — a stage's `stage.ron`, the
//! outputs it lists, a training stage's scratch (`verify::is_scratch`) and
//! its own temporary folders. A stage folder holding anything else is left
//! as it is and the run stops, naming the files.

use super::verify::{self, list_files};
use super::{lock::LOCK_FILE, StageRecord};
use std::path::{Path, PathBuf};

/// Why a folder may not be written or cleaned.
#[derive(Debug, thiserror::Error)]
pub enum CleanError {
    /// The run's output folder (`--out`) is neither empty nor a run folder.
    #[error("{} is not empty and is not a run folder (no {LOCK_FILE}, manifest.ron or plan.ron of a run in it); give --out a new or empty folder, or a run folder", dir.display())]
    NotARunFolder {
        /// The folder.
        dir: PathBuf,
    },
    /// The run's output folder (`--out`) exists but is not a folder.
    #[error("{} is not a folder", dir.display())]
    NotAFolder {
        /// The path given.
        dir: PathBuf,
    },
    /// A stage folder (or, for `--fresh`, `stages/`) holds files no stage
    /// record lists; nothing was removed.
    #[error("{} holds files this program did not write: {}; move them away and run again (nothing was removed)", dir.display(), files.join(", "))]
    ForeignFiles {
        /// The folder checked.
        dir: PathBuf,
        /// The foreign files, relative to `dir`.
        files: Vec<String>,
    },
    /// Removing a folder this program wrote failed.
    // The io error is the source, not part of the message, so that a
    // printed chain says it once.
    #[error("cannot remove {}", path.display())]
    Io {
        /// The folder being removed.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
}

/// Whether `dir` was made by `repro run`: it has the lock file, or a
/// manifest or plan that parse as a run's.
pub fn is_run_folder(dir: &Path) -> bool {
    let parses = |f: &str, ok: &dyn Fn(&str) -> bool| verify::read_record(&dir.join(f), verify::MAX_RECORD_BYTES).is_ok_and(|t| ok(&t));
    dir.join(LOCK_FILE).is_file()
        || parses("manifest.ron", &|t| ron::from_str::<super::Manifest>(t).is_ok())
        || parses("plan.ron", &|t| ron::from_str::<crate::spec::Plan>(t).is_ok())
}

/// `dir` may be a run's output folder: missing, empty, or a run folder.
pub(crate) fn check_out_folder(dir: &Path) -> Result<(), CleanError> {
    match std::fs::symlink_metadata(dir) {
        Err(_) => Ok(()),
        Ok(m) if !m.is_dir() => Err(CleanError::NotAFolder { dir: dir.to_path_buf() }),
        Ok(_) => {
            let empty = std::fs::read_dir(dir).map(|mut e| e.next().is_none()).unwrap_or(false);
            if empty || is_run_folder(dir) {
                Ok(())
            } else {
                Err(CleanError::NotARunFolder { dir: dir.to_path_buf() })
            }
        }
    }
}

/// The files of stage folder `dir` that this program did not write (by its
/// `stage.ron`; without a readable record, every file is foreign).
pub(crate) fn foreign_files(dir: &Path) -> Vec<String> {
    let rec =
        verify::read_record(&dir.join("stage.ron"), verify::MAX_RECORD_BYTES).ok().and_then(|t| ron::from_str::<StageRecord>(&t).ok());
    list_files(dir)
        .into_iter()
        .filter(|f| match &rec {
            Some(r) => !(f == "stage.ron" || r.outputs.iter().any(|o| &o.file == f) || verify::is_scratch(f, &r.outputs)),
            None => true,
        })
        .collect()
}

/// Removes stage folder `dir` (if there), refusing when it holds a file the
/// program did not write.
pub(crate) fn remove_stage(dir: &Path) -> Result<(), CleanError> {
    if std::fs::symlink_metadata(dir).is_err() {
        return Ok(());
    }
    let foreign = foreign_files(dir);
    if !foreign.is_empty() {
        return Err(CleanError::ForeignFiles { dir: dir.to_path_buf(), files: foreign });
    }
    std::fs::remove_dir_all(dir).map_err(|source| CleanError::Io { path: dir.to_path_buf(), source })
}

/// Whether `name` (an entry of `stages/`) is a temporary folder of this
/// program: `<stage>.tmp`, `<stage>.tmp-<pid>` or `<stage>.copy-<pid>`.
pub(crate) fn is_temporary(name: &str) -> bool {
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    name.ends_with(".tmp")
        || name.rsplit_once(".tmp-").is_some_and(|(_, p)| digits(p))
        || name.rsplit_once(".copy-").is_some_and(|(_, p)| digits(p))
}

/// `repro run --fresh`: removes every stage folder and temporary folder of
/// `stages` that this program wrote, after checking that none holds a
/// foreign file; folders without a stage record are left alone.
pub(crate) fn fresh(stages: &Path) -> Result<(), CleanError> {
    let Ok(entries) = std::fs::read_dir(stages) else { return Ok(()) };
    let mut ours = Vec::new();
    let mut foreign = Vec::new();
    for e in entries.flatten() {
        let p = e.path();
        let name = e.file_name().to_string_lossy().into_owned();
        if !e.file_type().is_ok_and(|t| t.is_dir()) {
            continue;
        }
        let temporary = is_temporary(&name) && (p.join("pending.key").is_file() || p.join("stage.ron").is_file());
        if temporary {
            ours.push(p);
        } else if p.join("stage.ron").is_file() {
            foreign.extend(foreign_files(&p).into_iter().map(|f| format!("{name}/{f}")));
            ours.push(p);
        }
    }
    if !foreign.is_empty() {
        foreign.sort();
        return Err(CleanError::ForeignFiles { dir: stages.to_path_buf(), files: foreign });
    }
    for p in ours {
        std::fs::remove_dir_all(&p).map_err(|source| CleanError::Io { path: p.clone(), source })?;
    }
    Ok(())
}
