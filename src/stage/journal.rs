//! `<run>/journal.csv`: one row per `repro run` into the folder, written as
//! it ends: when it started and ended (UTC), its wall-clock seconds, the
//! host and pid, and how it ended (`finished`, `failed`, or the signal that
//! stopped it). A run that spans several invocations, days or machines
//! has its whole wall time as the sum of its rows; a process killed
//! outright (SIGKILL, a power cut) leaves no row. Wall time counts a
//! process stopped by SIGSTOP too. In no hash: like `timings.ron`, it
//! records the machine's time, not a result.

use super::lock::{host, utc};
use super::FileError;
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

/// The journal's name in a run folder.
pub(crate) const JOURNAL_FILE: &str = "journal.csv";

/// The journal's first line.
const HEADER: &str = "started,ended,wall_s,host,pid,how";

/// The largest journal read: a row is under 100 bytes, so some 10,000 runs.
const MAX_JOURNAL_BYTES: u64 = 1 << 20;

/// This invocation's row, written when it ends.
pub(crate) struct Journal {
    path: PathBuf,
    started: u64,
    clock: Instant,
    at_signal: crate::interrupt::AtSignal,
}

impl Journal {
    /// Starts this invocation's row of `out`'s journal; a signal that ends
    /// the process first writes it, ended by that signal. A journal that
    /// cannot be read (a link, a FIFO, too large) is refused here, before
    /// the run computes anything, not when it ends.
    pub(crate) fn start(out: &Path) -> Result<Journal, FileError> {
        let (path, started, clock) = (out.join(JOURNAL_FILE), now(), Instant::now());
        read(&path)?;
        let at = path.clone();
        // At a signal nothing is left to report an error to.
        let at_signal = crate::interrupt::at_signal(move |signal| drop(append(&at, started, clock, signal)));
        Ok(Journal { path, started, clock, at_signal })
    }

    /// Writes the row, ended `how`.
    pub(crate) fn end(self, how: &str) -> Result<(), FileError> {
        drop(self.at_signal);
        append(&self.path, self.started, self.clock, how)
    }
}

fn now() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs())
}

/// The journal at `path` as it stands, or its header alone where there is none yet.
fn read(path: &Path) -> Result<String, FileError> {
    match crate::fsio::read_own_text(path, MAX_JOURNAL_BYTES, "run journal") {
        Ok(t) => Ok(t),
        Err(crate::fsio::ReadError::Io { source, .. }) if source.kind() == std::io::ErrorKind::NotFound => Ok(format!("{HEADER}\n")),
        Err(e) => Err(e.into()),
    }
}

/// Appends a row to the journal at `path` (written whole, as every record
/// of a run is; a journal that is not a file of the run's own is refused).
fn append(path: &Path, started: u64, clock: Instant, how: &str) -> Result<(), FileError> {
    let mut text = read(path)?;
    if !text.ends_with('\n') {
        text.push('\n');
    }
    let wall = clock.elapsed().as_secs_f64();
    text.push_str(&format!("{},{},{wall:.0},{},{},{how}\n", utc(started), utc(now()), host(), std::process::id()));
    super::write(path, text.as_bytes())
}
