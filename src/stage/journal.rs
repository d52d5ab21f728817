//! `<run>/journal.csv`: one row per `repro run` into the folder, written as
//! it ends: when it started and ended (UTC), its wall-clock seconds, the
//! host and pid, and how it ended (`finished`, `failed`, or the signal that
//! stopped it). A run that spans several invocations, days or machines
//! has its whole wall time as the sum of its rows; a process killed
//! outright (SIGKILL, a power cut) leaves no row. Wall time counts a
//! process stopped by SIGSTOP too. In no hash: like `timings.ron`, it
//! records the machine's time, not a result.

use super::lock::{host, utc};
use super::verify::StoreError;
use super::FileError;
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

/// The journal's name in a run folder.
pub const JOURNAL_FILE: &str = "journal.csv";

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

/// A run folder's journal summed: the wall time of every invocation that
/// left a row.
#[derive(Debug, PartialEq, Eq)]
pub struct Wall {
    /// The rows.
    pub invocations: usize,
    /// Their wall-clock seconds, summed.
    pub seconds: u64,
    /// The hosts they ran on, each once, in the order they first appear.
    pub hosts: Vec<String>,
    /// When the first row's invocation started, as written.
    pub first: String,
    /// When the last row's invocation ended, as written.
    pub last: String,
}

impl std::fmt::Display for Wall {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Exact seconds beside hours, not beside a count of seconds.
        let exact = if self.seconds < 90 { String::new() } else { format!(" ({} s)", self.seconds) };
        write!(
            f,
            "{}{exact} over {} invocation{} of repro run on {}, from {} to {}",
            super::estimate::human(self.seconds as f64),
            self.invocations,
            if self.invocations == 1 { "" } else { "s" },
            self.hosts.join(", "),
            self.first,
            self.last
        )
    }
}

/// `out`'s journal summed, or None where no invocation has left a row yet.
/// A row that is not the journal's own is an error naming its line.
pub fn wall(out: &Path) -> Result<Option<Wall>, StoreError> {
    let path = out.join(JOURNAL_FILE);
    let bad = |why: String| StoreError::BadRecord { path: path.clone(), why };
    let text = read(&path).map_err(|e| bad(e.to_string()))?;
    let mut lines = text.lines().enumerate();
    if lines.next().map(|(_, l)| l) != Some(HEADER) {
        return Err(bad(format!("line 1: not the header `{HEADER}`")));
    }
    let mut sum: Option<Wall> = None;
    for (i, line) in lines {
        let f: Vec<&str> = line.split(',').collect();
        let [started, ended, secs, host, _pid, _how] = f[..] else {
            return Err(bad(format!("line {}: {} fields, where a row has 6", i + 1, f.len())));
        };
        let secs: u64 = secs.parse().map_err(|_| bad(format!("line {}: wall_s `{secs}` is not a whole number of seconds", i + 1)))?;
        let w =
            sum.get_or_insert_with(|| Wall { invocations: 0, seconds: 0, hosts: Vec::new(), first: started.into(), last: String::new() });
        w.invocations += 1;
        w.seconds = w.seconds.saturating_add(secs);
        if !w.hosts.iter().any(|h| h == host) {
            w.hosts.push(host.into());
        }
        w.last = ended.into();
    }
    Ok(sum)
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_wall_time_is_the_sum_of_the_rows_and_a_bad_row_is_named_by_its_line() {
        let dir = std::env::temp_dir().join(format!("agmr-journal-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(wall(&dir).unwrap(), None, "no journal yet");
        let rows = "2026-12-24 18:43:15 UTC,2026-12-24 20:18:39 UTC,5723,vm,30328,SIGTERM\n\
                    2026-12-25 00:40:01 UTC,2026-12-25 03:00:23 UTC,8422,node7,15451,finished\n\
                    2026-12-25 03:07:41 UTC,2026-12-25 03:22:09 UTC,867,vm,15708,failed\n";
        std::fs::write(dir.join(JOURNAL_FILE), format!("{HEADER}\n{rows}")).unwrap();
        let w = wall(&dir).unwrap().unwrap();
        let want = Wall {
            invocations: 3,
            seconds: 5723 + 8422 + 867,
            hosts: vec!["vm".into(), "node7".into()],
            first: "2026-12-24 18:43:15 UTC".into(),
            last: "2026-12-25 03:22:09 UTC".into(),
        };
        assert_eq!(w, want);
        assert!(
            w.to_string().starts_with("4.2 h (15012 s) over 3 invocations of repro run on vm, node7, from 2026-12-24 18:43:15 UTC"),
            "{w}"
        );
        for (bad, why) in [
            (format!("{HEADER}\n{rows}x,y,12.5,vm,1,finished\n"), "line 5: wall_s `12.5` is not a whole number of seconds"),
            (format!("{HEADER}\nx,y,1,vm,finished\n"), "line 2: 5 fields, where a row has 6"),
            (rows.to_string(), "line 1: not the header"),
        ] {
            std::fs::write(dir.join(JOURNAL_FILE), bad).unwrap();
            let e = wall(&dir).unwrap_err().to_string();
            assert!(e.contains("journal.csv") && e.contains(why), "{e}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
