//! Temporary files and folders this process is writing, removed when a
//! signal ends it (SIGINT from Ctrl-C, SIGTERM, SIGHUP): an audit's scratch
//! folder, a file's `NAME.tmp-PID` before its rename, a stage's
//! `NAME.copy-PID` from another run folder. Each is named for this process,
//! so no later run would remove it. A stage's own `NAME.tmp-PID` folder is
//! not listed: a killed training resumes from it.
//!
//! Also what a process records as it ends: a run's row of its journal
//! (`at_signal`).
//!
//! The signals are taken by a thread (`install`, called once by the
//! command line), not by a handler that interrupts the program: removing
//! files is no work for a signal handler. The thread runs the hooks, removes
//! what is listed, then ends the process as the signal would have, so a
//! shell still sees it ended by Ctrl-C.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// The paths being written, one entry per guard.
static LISTED: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

/// What to do at a signal, given its name, one entry per guard.
type Hook = Box<dyn Fn(&str) + Send>;
static HOOKS: Mutex<Vec<(u64, Hook)>> = Mutex::new(Vec::new());
static NEXT_HOOK: AtomicU64 = AtomicU64::new(0);

/// A hook run if a signal ends the process while the guard lives.
#[must_use = "the hook runs only while the guard lives"]
pub struct AtSignal(u64);

/// Runs `hook` with the signal's name (`SIGTERM`, ...) if a signal ends the
/// process before the guard is dropped. The hooks run before the listed
/// paths are removed, so a hook may write files as every writer does.
pub fn at_signal(hook: impl Fn(&str) + Send + 'static) -> AtSignal {
    let id = NEXT_HOOK.fetch_add(1, Ordering::Relaxed);
    HOOKS.lock().unwrap_or_else(|e| e.into_inner()).push((id, Box::new(hook)));
    AtSignal(id)
}

impl Drop for AtSignal {
    fn drop(&mut self) {
        HOOKS.lock().unwrap_or_else(|e| e.into_inner()).retain(|(id, _)| *id != self.0);
    }
}

/// Runs every hook; the hooks' lock is kept, so that none is dropped or
/// added while the process ends.
fn run_hooks(signal: &str) -> std::sync::MutexGuard<'static, Vec<(u64, Hook)>> {
    let hooks = HOOKS.lock().unwrap_or_else(|e| e.into_inner());
    for (_, hook) in hooks.iter() {
        hook(signal);
    }
    hooks
}

/// A path listed for removal at a signal while the guard lives; dropping it
/// takes the path off the list and removes nothing (its writer removes it
/// or renames it).
#[must_use = "the path is listed only while the guard lives"]
pub struct Listed(PathBuf);

/// Lists `path` (a file or a folder, which need not exist yet) for removal
/// if a signal ends the process before the guard is dropped.
pub fn list(path: &Path) -> Listed {
    LISTED.lock().unwrap_or_else(|e| e.into_inner()).push(path.to_path_buf());
    Listed(path.to_path_buf())
}

impl Drop for Listed {
    fn drop(&mut self) {
        let mut l = LISTED.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(i) = l.iter().rposition(|p| *p == self.0) {
            l.swap_remove(i);
        }
    }
}

/// Removes every listed path; the list's lock is kept, so that no writer
/// lists another one while the process ends.
fn remove_listed() -> std::sync::MutexGuard<'static, Vec<PathBuf>> {
    let l = LISTED.lock().unwrap_or_else(|e| e.into_inner());
    for p in l.iter() {
        match std::fs::symlink_metadata(p) {
            Ok(m) if m.is_dir() => {
                // Renamed first: a thread still writing into the folder then
                // finds no path to write to, where removing it in place can
                // lose the race to a file created meanwhile (the folder is
                // left, not empty).
                let mut gone = p.as_os_str().to_owned();
                gone.push(format!(".removing-{}", std::process::id()));
                let gone = PathBuf::from(gone);
                let at = if std::fs::rename(p, &gone).is_ok() { &gone } else { p };
                for _ in 0..3 {
                    if std::fs::remove_dir_all(at).is_ok() {
                        break;
                    }
                }
            }
            Ok(_) => {
                let _ = std::fs::remove_file(p);
            }
            Err(_) => {}
        }
    }
    l
}

/// Starts the thread that, at SIGINT, SIGTERM or SIGHUP, runs the hooks,
/// removes the listed paths and ends the process as that signal does by default.
#[cfg(unix)]
pub fn install() -> std::io::Result<()> {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM, SIGHUP])?;
    std::thread::Builder::new().name("interrupt".into()).spawn(move || {
        if let Some(sig) = signals.forever().next() {
            let name = match sig {
                SIGINT => "SIGINT",
                SIGTERM => "SIGTERM",
                _ => "SIGHUP",
            };
            let _hooks = run_hooks(name);
            let _held = remove_listed();
            // Unregisters this thread's hook and raises the signal again.
            let _ = signal_hook::low_level::emulate_default_handler(sig);
            std::process::exit(128 + sig);
        }
    })?;
    Ok(())
}

/// Without Unix signals there is nothing to install.
#[cfg(not(unix))]
pub fn install() -> std::io::Result<()> {
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_path_is_listed_while_its_guard_lives() {
        let p = std::env::temp_dir().join(format!("agmr-interrupt-{}", std::process::id()));
        let listed = || LISTED.lock().unwrap().iter().filter(|q| **q == p).count();
        let a = list(&p);
        let b = list(&p);
        assert_eq!(listed(), 2);
        drop(a);
        assert_eq!(listed(), 1);
        drop(b);
        assert_eq!(listed(), 0);
    }

    #[test]
    fn a_hook_runs_at_a_signal_while_its_guard_lives() {
        let ran = std::sync::Arc::new(Mutex::new(Vec::new()));
        let seen = ran.clone();
        let guard = at_signal(move |s| seen.lock().unwrap().push(s.to_string()));
        drop(run_hooks("SIGTERM"));
        drop(guard);
        drop(run_hooks("SIGINT"));
        assert_eq!(*ran.lock().unwrap(), ["SIGTERM"]);
    }
}
