//! Runs the stages of a graph on this machine: one after another
//! (`--jobs 1`), or up to N at once (`repro run --jobs N`), each stage as
//! soon as every stage it reads is settled.
//!
//! The order stages finish in never reaches a result: a stage's key depends
//! only on its config and its inputs' records, and the records come back in
//! graph order whatever the order they were settled in, so the manifest of
//! `--jobs 2` is the manifest of `--jobs 1` (tested).

use super::{lock::RunLock, Compute, Execute, InputRef, Result, RunOptions, StageDef, StageError, StageRecord};
use crate::spec::Plan;
use std::path::Path;
use std::sync::{Condvar, Mutex};

/// The local executor: every stage in this process, up to `jobs` at once,
/// under the run folder's one lock.
pub(crate) struct Local {
    /// The most stages computed at once (`--jobs`; 1: one after another).
    pub(crate) jobs: usize,
}

impl Execute for Local {
    fn lock(&self, out: &Path) -> Result<Vec<RunLock>> {
        Ok(vec![RunLock::acquire(out)?])
    }
    fn settle_all(&self, _plan: &Plan, defs: &[StageDef], out: &Path, opts: &RunOptions) -> Result<Vec<Settled>> {
        let (n, label) = (defs.len(), self.jobs > 1);
        run_local(defs, self.jobs, |i, inputs| super::settle(&defs[i], (i, n), inputs, out, opts, Compute::Here { label }))
    }
}

/// One settled stage: its record, what happened to it and how long it took.
pub(crate) struct Settled {
    /// The stage's record, as written to its `stage.ron`.
    pub(crate) record: StageRecord,
    /// What happened to it (reused, computed, copied, ...), in order.
    pub(crate) events: Vec<super::Event>,
    /// Wall-clock seconds settling it took (for `timings.ron` only).
    pub(crate) seconds: f64,
}

/// The input stages of each stage, as indices into `defs`.
pub(super) fn dependencies(defs: &[StageDef]) -> Result<Vec<Vec<usize>>> {
    defs.iter()
        .enumerate()
        .map(|(i, def)| {
            def.inputs
                .iter()
                .map(|name| {
                    defs[..i]
                        .iter()
                        .position(|d| &d.name == name)
                        .ok_or_else(|| StageError::Order { stage: def.name.clone(), input: name.clone() })
                })
                .collect()
        })
        .collect()
}

struct Board {
    settled: Vec<Option<Settled>>,
    started: Vec<bool>,
    /// The first failure: no stage starts after it.
    failed: Option<StageError>,
}

impl Board {
    /// The first stage in graph order that has not started and whose
    /// inputs are all settled, with its input references.
    fn next_ready(&self, deps: &[Vec<usize>], defs: &[StageDef]) -> Option<(usize, Vec<InputRef>)> {
        (0..defs.len()).find(|&i| !self.started[i] && deps[i].iter().all(|&d| self.settled[d].is_some())).map(|i| {
            let inputs = deps[i]
                .iter()
                .map(|&d| {
                    let rec = &self.settled[d].as_ref().expect("an input is settled before its reader starts").record;
                    InputRef { stage: rec.name.clone(), digest: rec.digest() }
                })
                .collect();
            (i, inputs)
        })
    }
}

/// Settles every stage of `defs` with `settle(index, inputs)`, at most
/// `jobs` at once; the results in graph order. On a failure no further
/// stage starts, the running ones finish, and the first error is returned.
pub(crate) fn run_local<F>(defs: &[StageDef], jobs: usize, settle: F) -> Result<Vec<Settled>>
where
    F: Fn(usize, Vec<InputRef>) -> Result<Settled> + Sync,
{
    let deps = dependencies(defs)?;
    let n = defs.len();
    let board = Mutex::new(Board { settled: (0..n).map(|_| None).collect(), started: vec![false; n], failed: None });
    let wake = Condvar::new();
    let worker = || loop {
        let (i, inputs) = {
            let mut b = board.lock().unwrap_or_else(|p| p.into_inner());
            loop {
                if b.failed.is_some() || b.started.iter().all(|&s| s) {
                    return;
                }
                if let Some(next) = b.next_ready(&deps, defs) {
                    b.started[next.0] = true;
                    break next;
                }
                b = wake.wait(b).unwrap_or_else(|p| p.into_inner());
            }
        };
        // A panic must still settle the board, or the other jobs would wait for this stage forever.
        let out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| settle(i, inputs)))
            .unwrap_or_else(|_| Err(StageError::Panicked { stage: defs[i].name.clone() }));
        let mut b = board.lock().unwrap_or_else(|p| p.into_inner());
        match out {
            Ok(s) => b.settled[i] = Some(s),
            Err(e) => {
                if b.failed.is_none() {
                    b.failed = Some(e);
                }
            }
        }
        wake.notify_all();
    };
    std::thread::scope(|s| {
        for _ in 0..jobs.clamp(1, n.max(1)) {
            s.spawn(worker);
        }
    });
    let b = board.into_inner().unwrap_or_else(|p| p.into_inner());
    if let Some(e) = b.failed {
        return Err(e);
    }
    b.settled.into_iter().enumerate().map(|(i, s)| s.ok_or_else(|| StageError::NeverSettled { stage: defs[i].name.clone() })).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::StageKind;
    use std::sync::atomic::{AtomicUsize, Ordering};

    /// A stage of the smoke spec renamed, with these inputs (the config is never read).
    fn def(name: &str, inputs: &[&str]) -> StageDef {
        let plan = crate::spec::load(std::path::Path::new("specs/smoke.ron")).unwrap().resolve("smoke").unwrap();
        let mut d = super::super::graph(&plan).remove(0);
        d.name = name.into();
        d.inputs = inputs.iter().map(|s| s.to_string()).collect();
        d
    }

    fn settled(name: &str, inputs: Vec<InputRef>) -> Settled {
        let record = StageRecord { name: name.into(), kind: StageKind::Render, key: String::new(), inputs, outputs: vec![] };
        Settled { record, events: vec![], seconds: 0.0 }
    }

    #[test]
    fn readers_start_after_their_inputs_and_results_keep_graph_order() {
        let defs = [def("a", &[]), def("b", &[]), def("c", &["a", "b"]), def("d", &["a"])];
        let done = Mutex::new(Vec::new());
        let out = run_local(&defs, 3, |i, inputs| {
            let done_now = done.lock().unwrap().clone();
            for inp in &inputs {
                assert!(done_now.contains(&inp.stage), "{} started before its input {}", defs[i].name, inp.stage);
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
            done.lock().unwrap().push(defs[i].name.clone());
            Ok(settled(&defs[i].name, inputs))
        })
        .unwrap();
        let names: Vec<_> = out.iter().map(|s| s.record.name.as_str()).collect();
        assert_eq!(names, ["a", "b", "c", "d"]);
        assert_eq!(out[2].record.inputs.iter().map(|i| i.stage.as_str()).collect::<Vec<_>>(), ["a", "b"]);
    }

    #[test]
    fn a_panicking_stage_is_an_error_not_a_hang() {
        let defs = [def("a", &[]), def("b", &["a"]), def("c", &[])];
        let err = run_local(&defs, 2, |i, inputs| {
            if defs[i].name == "a" {
                panic!("bug");
            }
            Ok(settled(&defs[i].name, inputs))
        })
        .err()
        .unwrap();
        assert!(matches!(&err, StageError::Panicked { stage } if stage == "a"), "{err}");
    }

    #[test]
    fn independent_stages_overlap_and_a_failure_stops_new_starts() {
        let defs = [def("a", &[]), def("b", &[]), def("c", &["a"]), def("e", &[])];
        let (running, most, calls) = (AtomicUsize::new(0), AtomicUsize::new(0), AtomicUsize::new(0));
        let a_returned = std::sync::atomic::AtomicBool::new(false);
        let t0 = std::time::Instant::now();
        let wait = |what: &str, done: &dyn Fn() -> bool| {
            while !done() {
                assert!(t0.elapsed().as_secs() < 20, "{what} never happened");
                std::thread::yield_now();
            }
        };
        let err = run_local(&defs, 2, |i, inputs| {
            calls.fetch_add(1, Ordering::SeqCst);
            let now = running.fetch_add(1, Ordering::SeqCst) + 1;
            most.fetch_max(now, Ordering::SeqCst);
            if defs[i].name == "a" {
                // Until b has started, so that the two overlap however the threads are scheduled.
                wait("b starting beside a", &|| running.load(Ordering::SeqCst) >= 2);
                // A failure of a's own (not a panic), which run_local must return.
                let e = StageError::NotStored { stage: "a".into(), out: "a failed".into() };
                running.fetch_sub(1, Ordering::SeqCst);
                a_returned.store(true, Ordering::SeqCst);
                return Err(e);
            }
            // b outlasts a by far more than a's thread needs to put its failure on
            // the board, so the failure is seen before b's thread looks for more.
            wait("a returning", &|| a_returned.load(Ordering::SeqCst));
            std::thread::sleep(std::time::Duration::from_millis(200));
            running.fetch_sub(1, Ordering::SeqCst);
            Ok(settled(&defs[i].name, inputs))
        })
        .err()
        .unwrap();
        assert!(matches!(&err, StageError::NotStored { stage, .. } if stage == "a"), "{err}");
        assert_eq!(most.load(Ordering::SeqCst), 2, "a and b ran at once");
        // a and b ran; c (a's reader) never started; e may not start after a failed.
        assert_eq!(calls.load(Ordering::SeqCst), 2);
    }
}
