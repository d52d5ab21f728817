//! `repro diff DIR_A DIR_B`: are two runs identical, and if not, where do
//! they first part? Each side is first checked against its own records
//! (`crate::stage::verify::check_run`: every listed file rehashed, every
//! `stage.ron` compared with the manifest, files the run did not write
//! named), so a deleted, edited or truncated file is reported by stage and
//! path even where the two manifests agree. Then The stages are compared in the manifest's (dependency)
//! order; for the first stage whose outputs differ every differing file is
//! explained: a rollout by the first step, episode and state dimension with
//! both values, a weights file by the first differing tensor element, a text
//! file by its first differing line.

use crate::env::OBS_NAMES;
use crate::error::Chain;
use crate::nn::io::FileError;
use crate::nn::io::{self, Data};
use crate::spec::StageKind;
use crate::stage::rollout::{first_difference, RolloutDiff, Rollouts};
use crate::stage::verify::check_run;
use crate::stage::verify::StoreError;
use crate::stage::StageError;
use crate::stage::{stage_dir, Manifest, StageRecord};
use std::fmt::Write;
use std::path::Path;

/// The verdict of a comparison.
#[derive(Clone, Debug, PartialEq)]
pub enum DiffVerdict {
    /// Every stage's outputs are the same on both sides.
    Identical,
    /// A readable account of the first divergence.
    Differ(String),
}

/// The first differing line of two texts (1-based), with both lines.
pub(crate) fn first_line_difference(a: &str, b: &str) -> Option<(usize, String, String)> {
    let (mut la, mut lb) = (a.lines(), b.lines());
    let mut n = 0;
    loop {
        n += 1;
        match (la.next(), lb.next()) {
            (None, None) => return None,
            (x, y) if x == y => continue,
            (x, y) => return Some((n, x.unwrap_or("<end of file>").to_string(), y.unwrap_or("<end of file>").to_string())),
        }
    }
}

/// A record of a run folder as text, to show where two differ; empty when
/// it cannot be read (the check of the folder has said why).
fn record(path: &Path) -> String {
    crate::fsio::read_own_text(path, crate::stage::verify::MAX_RECORD_BYTES, "record").unwrap_or_default()
}

/// Compares two run folders, telling `note` of what does not make the runs differ:
/// stage folders a manifest does not list (left by runs of other plans).
pub fn diff_dirs_noting(a: &Path, b: &Path, note: &mut dyn FnMut(&str)) -> Result<DiffVerdict, StoreError> {
    let (ca, cb) = (check_run(a)?, check_run(b)?);
    for (side, c) in [("A", &ca), ("B", &cb)] {
        if !c.unlisted_stages.is_empty() {
            note(&format!("{side} has stage folders its manifest does not list (not compared): {}", c.unlisted_stages.join(", ")));
        }
    }
    let mut s = String::new();
    for (side, dir, c) in [("A", a, &ca), ("B", b, &cb)] {
        if !c.problems.is_empty() {
            let _ = writeln!(s, "{side} ({}) does not match its own records ({} problem(s)):", dir.display(), c.problems.len());
            for p in &c.problems {
                let _ = writeln!(s, "  {p}");
            }
        }
    }
    let damaged = !s.is_empty();
    let (ma, mb): (Manifest, Manifest) = (ca.manifest, cb.manifest);
    if ma.plan_sha256 != mb.plan_sha256 {
        let pa = record(&a.join("plan.ron"));
        let pb = record(&b.join("plan.ron"));
        match first_line_difference(&pa, &pb) {
            Some((n, x, y)) => {
                let _ = writeln!(s, "the resolved specs differ (plan.ron line {n}):\n  A: {}\n  B: {}", x.trim(), y.trim());
            }
            None => {
                let _ = writeln!(s, "the resolved specs differ (plan sha256 {} vs {})", ma.plan_sha256, mb.plan_sha256);
            }
        }
    }
    for ra in &ma.stages {
        let Some(rb) = mb.stages.iter().find(|r| r.name == ra.name) else {
            let _ = writeln!(s, "first divergence: stage {} is in A only", ra.name);
            return Ok(DiffVerdict::Differ(s));
        };
        if ra.outputs == rb.outputs {
            continue;
        }
        let _ = writeln!(s, "first stage whose outputs differ: {} ({:?})", ra.name, ra.kind);
        if ra.key != rb.key {
            let _ = writeln!(
                s,
                "  its keys differ too (its config or its inputs differ): {} vs {}",
                crate::hash::short(&ra.key),
                crate::hash::short(&rb.key)
            );
        }
        explain_or_say(&mut s, a, b, ra, rb);
        // Every later stage that differs, and the first differing rollout.
        let later: Vec<(&StageRecord, &StageRecord)> = ma
            .stages
            .iter()
            .skip_while(|r| r.name != ra.name)
            .skip(1)
            .filter_map(|x| mb.stages.iter().find(|y| y.name == x.name).map(|y| (x, y)))
            .filter(|(x, y)| x.outputs != y.outputs)
            .collect();
        if ra.kind != StageKind::Evaluate {
            if let Some((x, y)) = later.iter().find(|(x, _)| x.kind == StageKind::Evaluate) {
                let _ = writeln!(s, "first evaluation whose outputs differ: {}", x.name);
                explain_or_say(&mut s, a, b, x, y);
            }
        }
        if !later.is_empty() {
            let names: Vec<&str> = later.iter().map(|(x, _)| x.name.as_str()).collect();
            let _ = writeln!(s, "{} later stage(s) differ as well: {}", names.len(), names.join(", "));
        }
        return Ok(DiffVerdict::Differ(s));
    }
    if let Some(rb) = mb.stages.iter().find(|r| !ma.stages.iter().any(|x| x.name == r.name)) {
        let _ = writeln!(s, "first divergence: stage {} is in B only", rb.name);
        return Ok(DiffVerdict::Differ(s));
    }
    if ma.results_sha256 != mb.results_sha256 {
        let ta = record(&a.join("results.ron"));
        let tb = record(&b.join("results.ron"));
        let _ = writeln!(s, "every stage output is identical, but results.ron differs");
        if let Some((n, x, y)) = first_line_difference(&ta, &tb) {
            let _ = writeln!(s, "  line {n}:\n  A: {}\n  B: {}", x.trim(), y.trim());
        }
        return Ok(DiffVerdict::Differ(s));
    }
    if damaged {
        return Ok(DiffVerdict::Differ(s));
    }
    if !s.is_empty() {
        let _ = writeln!(s, "yet every stage output is identical");
        return Ok(DiffVerdict::Differ(s));
    }
    Ok(DiffVerdict::Identical)
}

/// [`explain`], or why the files cannot be compared (one side damaged).
fn explain_or_say(s: &mut String, a: &Path, b: &Path, ra: &StageRecord, rb: &StageRecord) {
    if let Err(e) = explain(s, a, b, ra, rb) {
        let _ = writeln!(s, "  (cannot show how they differ: {})", Chain(&e));
    }
}

fn explain(s: &mut String, a: &Path, b: &Path, ra: &StageRecord, rb: &StageRecord) -> Result<(), StageError> {
    let read = |p: &Path| crate::fsio::read_own(p, crate::fsio::MAX_TENSORS_BYTES, "stage output").map_err(FileError::from);
    let (da, db) = (stage_dir(a, &ra.name), stage_dir(b, &rb.name));
    for oa in &ra.outputs {
        let Some(ob) = rb.outputs.iter().find(|o| o.file == oa.file) else {
            let _ = writeln!(s, "  {} is in A only", oa.file);
            continue;
        };
        if oa.sha256 == ob.sha256 {
            continue;
        }
        let (pa, pb) = (da.join(&oa.file), db.join(&ob.file));
        let _ = writeln!(s, "  {} differs (sha256 {} vs {})", oa.file, crate::hash::short(&oa.sha256), crate::hash::short(&ob.sha256));
        if oa.file.ends_with("rollout.bin") {
            let (x, y) = (Rollouts::read(&pa)?, Rollouts::read(&pb)?);
            match first_difference(&x, &y) {
                Some(RolloutDiff::Value { episode, step, dim, a, b }) => {
                    let name = OBS_NAMES.get(dim).copied().unwrap_or("?");
                    let _ = writeln!(
                        s,
                        "    first divergence: step {step} (0 = the reset observation) of episode {episode}, state dimension {dim} ({name}): A = {a:?} (bits {:#010x}), B = {b:?} (bits {:#010x})",
                        a.to_bits(),
                        b.to_bits()
                    );
                }
                Some(RolloutDiff::Length { episode, a, b }) => {
                    let _ = writeln!(s, "    episode {episode} has {a} steps in A and {b} in B (equal before that)");
                }
                Some(RolloutDiff::Episodes(x, y)) => {
                    let _ = writeln!(s, "    {x} stored episodes in A, {y} in B");
                }
                None => {
                    let _ = writeln!(s, "    (the observations are equal; the files differ in layout)");
                }
            }
        } else if oa.file.ends_with(".safetensors") {
            let la = io::from_bytes(&pa, &read(&pa)?)?;
            let lb = io::from_bytes(&pb, &read(&pb)?)?;
            let mut found = false;
            for (name, ta) in &la.tensors {
                let Some(tb) = lb.tensors.get(name) else {
                    let _ = writeln!(s, "    tensor {name} is in A only");
                    found = true;
                    break;
                };
                let diff = match (&ta.data, &tb.data) {
                    (Data::F32(x), Data::F32(y)) => x
                        .iter()
                        .zip(y)
                        .position(|(p, q)| p.to_bits() != q.to_bits())
                        .map(|i| (i, format!("{:?}", x[i]), format!("{:?}", y[i]))),
                    (Data::F64(x), Data::F64(y)) => x
                        .iter()
                        .zip(y)
                        .position(|(p, q)| p.to_bits() != q.to_bits())
                        .map(|i| (i, format!("{:?}", x[i]), format!("{:?}", y[i]))),
                    (Data::U32(x), Data::U32(y)) => {
                        x.iter().zip(y).position(|(p, q)| p != q).map(|i| (i, x[i].to_string(), y[i].to_string()))
                    }
                    _ => Some((0, "dtype".into(), "other dtype".into())),
                };
                if ta.shape != tb.shape {
                    let _ = writeln!(s, "    tensor {name}: shape {:?} vs {:?}", ta.shape, tb.shape);
                    found = true;
                    break;
                }
                if let Some((i, x, y)) = diff {
                    let _ = writeln!(s, "    first differing tensor (by name): {name}, element {i}: A = {x}, B = {y}");
                    found = true;
                    break;
                }
            }
            if !found && la.meta != lb.meta {
                let _ = writeln!(s, "    the tensors are equal; the metadata differs");
            }
        } else {
            let (x, y) = (read(&pa)?, read(&pb)?);
            match (std::str::from_utf8(&x), std::str::from_utf8(&y)) {
                (Ok(tx), Ok(ty)) => {
                    if let Some((n, l1, l2)) = first_line_difference(tx, ty) {
                        let _ = writeln!(s, "    first differing line {n}:\n    A: {}\n    B: {}", l1.trim(), l2.trim());
                    }
                }
                _ => {
                    let at = x.iter().zip(&y).position(|(p, q)| p != q).unwrap_or(x.len().min(y.len()));
                    let _ = writeln!(s, "    first differing byte at offset {at} ({} vs {} bytes)", x.len(), y.len());
                }
            }
        }
    }
    for ob in &rb.outputs {
        if !ra.outputs.iter().any(|o| o.file == ob.file) {
            let _ = writeln!(s, "  {} is in B only", ob.file);
        }
    }
    Ok(())
}
