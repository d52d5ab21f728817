//! One writer per run folder.
//!
//! A run holds an exclusive lock on `<run>/repro.lock` (the operating
//! system's advisory file lock, `flock` on Unix) from before it touches the
//! folder until it returns: the lock goes away with the process, so a killed
//! run never leaves a folder locked. The holder writes its pid, command line
//! and start time into the file, so a second writer is told who is there.
//! The lock file is no output: no manifest, stage record or hash lists it.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

/// The lock file's name inside a run folder.
pub(crate) const LOCK_FILE: &str = "repro.lock";

/// The folder of a run folder that cluster jobs and `repro stage` use:
/// job scripts, logs and ids, and the locks of the submission and of each
/// stage. Outside every hash; nothing a result depends on.
pub(crate) const JOBS_DIR: &str = "jobs";

/// The largest holder record read back from a lock file.
const MAX_HOLDER_BYTES: u64 = 4096;

/// Why a run folder could not be locked.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another process holds the lock.
    #[error("run folder {} is in use by another run (its lock {}: {holder}); wait for it to finish, or use another folder", dir.display(), lock.display())]
    Busy {
        /// The run folder.
        dir: PathBuf,
        /// The lock file held (`repro.lock`, or one under `jobs/`).
        lock: PathBuf,
        /// Who holds it: the holder's pid, command and start time, one
        /// comma-separated line, or a guess when it wrote none.
        holder: String,
    },
    /// Creating, opening, locking or writing the lock file failed.
    // The io error is the source, not part of the message, so that a
    // printed chain says it once.
    #[error("cannot lock {}", lock.display())]
    Io {
        /// The lock file.
        lock: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
}

/// The held lock of a run folder; released on drop (or process exit).
#[derive(Debug)]
pub struct RunLock {
    file: File,
    shared: bool,
    left: Option<String>,
}

impl RunLock {
    /// Takes the lock of `dir` (created if missing) without waiting.
    pub fn acquire(dir: &Path) -> Result<RunLock, LockError> {
        Self::take(dir, &dir.join(LOCK_FILE), false)
    }

    /// The locks of a run whose stages are computed by cluster jobs
    /// (`--executor slurm`): the submission's own lock (`jobs/submit.lock`,
    /// one submitter at a time), and the run's lock shared with those jobs
    /// ([`Self::for_stage`]), so no local run writes the folder meanwhile.
    pub(crate) fn acquire_for_jobs(dir: &Path) -> Result<Vec<RunLock>, LockError> {
        let submit = Self::take(dir, &dir.join(JOBS_DIR).join("submit.lock"), false)?;
        Ok(vec![submit, Self::take(dir, &dir.join(LOCK_FILE), true)?])
    }

    /// The locks a process computing the single stage `name` of `dir`
    /// holds (`repro stage`, what each cluster job runs): the run's lock
    /// shared (with a Slurm submitter and the other jobs; a local run holds
    /// it alone and refuses them all), and that stage's own lock
    /// (`jobs/<name>.lock`), so two jobs of one stage never write at once.
    pub(crate) fn for_stage(dir: &Path, name: &str) -> Result<Vec<RunLock>, LockError> {
        let run = Self::take(dir, &dir.join(LOCK_FILE), true)?;
        Ok(vec![run, Self::take(dir, &dir.join(JOBS_DIR).join(format!("{name}.lock")), false)?])
    }

    /// Takes the lock file `path` of run folder `dir`, exclusive (writing
    /// the holder's record) or shared (with no record of its own).
    fn take(dir: &Path, path: &Path, shared: bool) -> Result<RunLock, LockError> {
        let path = path.to_path_buf();
        // Made before the file is, so that nothing between creating the
        // lock and writing its record can fail but the writes themselves.
        let record = if shared { String::new() } else { holder_record() };
        let io = |source| LockError::Io { lock: path.clone(), source };
        std::fs::create_dir_all(path.parent().unwrap_or(dir)).map_err(io)?;
        if let Ok(m) = std::fs::symlink_metadata(&path) {
            if !m.file_type().is_file() {
                return Err(io(std::io::Error::other("the lock is not a regular file")));
            }
        }
        // Not truncated on open: the holder's record must survive a refused writer.
        let mut file = OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path).map_err(io)?;
        match if shared { file.try_lock_shared() } else { file.try_lock() } {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut text = String::new();
                let _ = (&mut file).take(MAX_HOLDER_BYTES).read_to_string(&mut text);
                let holder = text.trim().replace('\n', ", ");
                let holder = if holder.is_empty() {
                    "a Slurm run's submitter or its jobs (repro stage), or a process that has not written its record yet".to_string()
                } else {
                    holder
                };
                return Err(LockError::Busy { dir: dir.to_path_buf(), lock: path, holder });
            }
            Err(TryLockError::Error(e)) => return Err(io(e)),
        }
        // A record no process holds: a run killed before it could clear it,
        // or the lock file of a run folder carried from another machine.
        let mut left = None;
        if !shared {
            let mut text = String::new();
            let _ = (&mut file).take(MAX_HOLDER_BYTES).read_to_string(&mut text);
            left = Some(text.trim().replace('\n', ", ")).filter(|t| !t.is_empty());
            file.set_len(0).map_err(io)?;
            file.seek(SeekFrom::Start(0)).map_err(io)?;
            file.write_all(record.as_bytes()).and_then(|_| file.flush()).map_err(io)?;
        }
        Ok(RunLock { file, shared, left })
    }

    /// The record of a holder that had gone when this lock was taken (it was
    /// killed, or held the folder on another machine), if the file kept one.
    pub fn left(&self) -> Option<&str> {
        self.left.as_deref()
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        // The record of a finished holder would only mislead.
        if !self.shared {
            let _ = self.file.set_len(0);
        }
        let _ = self.file.unlock();
    }
}

/// `pid: N`, `host: ...`, `command: ...`, `started: YYYY-MM-DD HH:MM:SS UTC`, one per line.
/// An argument that is no UTF-8 (a path may be any bytes) is written with
/// U+FFFD for its bad bytes: the record is for people, and `args()` panics.
fn holder_record() -> String {
    let command: Vec<String> = std::env::args_os().map(|a| a.to_string_lossy().into_owned()).collect();
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    format!("pid: {}\nhost: {}\ncommand: {}\nstarted: {}\n", std::process::id(), host(), command.join(" "), utc(secs))
}

/// The host name of the machine this process runs on: it tells a reader
/// of a folder carried between machines whose pid a record gives.
pub(crate) fn host() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname").map_or_else(|_| "unknown".into(), |h| h.trim().to_string())
}

/// A Unix time as `YYYY-MM-DD HH:MM:SS UTC` (proleptic Gregorian calendar).
pub(crate) fn utc(secs: u64) -> String {
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    // Howard Hinnant's days-to-civil.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02} {:02}:{:02}:{:02} UTC", rem / 3600, rem / 60 % 60, rem % 60)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_dates() {
        assert_eq!(utc(0), "1970-01-01 00:00:00 UTC");
        assert_eq!(utc(951_782_400), "2000-02-29 00:00:00 UTC");
        assert_eq!(utc(1_797_370_799), "2026-12-15 21:39:59 UTC");
    }

    #[test]
    fn a_second_lock_is_refused_and_names_the_holder() {
        let d = std::env::temp_dir().join(format!("agmr-lock-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let held = RunLock::acquire(&d).unwrap();
        let err = RunLock::acquire(&d).unwrap_err().to_string();
        assert!(err.contains(&format!("pid: {}", std::process::id())) && err.contains("started: "), "{err}");
        drop(held);
        RunLock::acquire(&d).unwrap();
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn stage_jobs_share_a_cluster_run_one_per_stage_and_never_a_local_run() {
        let d = std::env::temp_dir().join(format!("agmr-stage-lock-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        let busy = |r: Result<Vec<RunLock>, LockError>| matches!(r, Err(LockError::Busy { .. }));
        // A local run: no job enters, nor a submitter.
        let local = RunLock::acquire(&d).unwrap();
        assert!(busy(RunLock::for_stage(&d, "a")) && busy(RunLock::acquire_for_jobs(&d)));
        drop(local);
        // A submitter and its jobs together, one job per stage, one submitter.
        let jobs = RunLock::acquire_for_jobs(&d).unwrap();
        assert!(busy(RunLock::acquire_for_jobs(&d)));
        let a = RunLock::for_stage(&d, "a").unwrap();
        let err = RunLock::for_stage(&d, "a").unwrap_err().to_string();
        assert!(err.contains("a.lock"), "{err}");
        let b = RunLock::for_stage(&d, "b").unwrap();
        // A job outlives its killed submitter: a new submitter enters, a local run does not.
        drop(jobs);
        assert!(RunLock::acquire(&d).is_err());
        let again = RunLock::acquire_for_jobs(&d).unwrap();
        drop((a, b, again));
        RunLock::acquire(&d).unwrap();
        let _ = std::fs::remove_dir_all(&d);
    }
}
