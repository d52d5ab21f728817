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
pub const LOCK_FILE: &str = "repro.lock";

/// The largest holder record read back from a lock file.
const MAX_HOLDER_BYTES: u64 = 4096;

/// Why a run folder could not be locked.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another process holds the lock.
    #[error("run folder {} is in use by another run (its lock {}: {holder}); wait for it to finish, or use another folder", dir.display(), lock.display())]
    Busy { dir: PathBuf, lock: PathBuf, holder: String },
    #[error("cannot lock {}: {source}", lock.display())]
    Io { lock: PathBuf, source: std::io::Error },
}

/// The held lock of a run folder; released on drop (or process exit).
#[derive(Debug)]
pub struct RunLock {
    file: File,
    path: PathBuf,
}

impl RunLock {
    /// Takes the lock of `dir` (created if missing) without waiting.
    pub fn acquire(dir: &Path) -> Result<RunLock, LockError> {
        let path = dir.join(LOCK_FILE);
        let io = |source| LockError::Io { lock: path.clone(), source };
        std::fs::create_dir_all(dir).map_err(io)?;
        if let Ok(m) = std::fs::symlink_metadata(&path) {
            if !m.file_type().is_file() {
                return Err(io(std::io::Error::other("the lock is not a regular file")));
            }
        }
        // Not truncated on open: the holder's record must survive a refused writer.
        let mut file = OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path).map_err(io)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                let mut text = String::new();
                let _ = (&mut file).take(MAX_HOLDER_BYTES).read_to_string(&mut text);
                let holder = text.trim().replace('\n', ", ");
                let holder = if holder.is_empty() { "a process that has not written its record yet".to_string() } else { holder };
                return Err(LockError::Busy { dir: dir.to_path_buf(), lock: path, holder });
            }
            Err(TryLockError::Error(e)) => return Err(io(e)),
        }
        let record = holder_record();
        file.set_len(0).map_err(io)?;
        file.seek(SeekFrom::Start(0)).map_err(io)?;
        file.write_all(record.as_bytes()).and_then(|_| file.flush()).map_err(io)?;
        Ok(RunLock { file, path })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        // The record of a finished holder would only mislead.
        let _ = self.file.set_len(0);
        let _ = self.file.unlock();
    }
}

/// `pid: N`, `command: ...`, `started: YYYY-MM-DD HH:MM:SS UTC`, one per line.
fn holder_record() -> String {
    let command: Vec<String> = std::env::args().collect();
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    format!("pid: {}\ncommand: {}\nstarted: {}\n", std::process::id(), command.join(" "), utc(secs))
}

/// A Unix time as `YYYY-MM-DD HH:MM:SS UTC` (proleptic Gregorian calendar).
pub fn utc(secs: u64) -> String {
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
}
