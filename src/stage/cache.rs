//! The stage cache of a run folder: a stored stage is found only under its
//! key with every output's sha256 verified ([`standing`] before a run,
//! `lookup` during one); a stage is taken from another run folder under the
//! same rule, and only where another record of that folder vouches for its
//! outputs (`copy_from`, `vouched`); a computed stage is stored through a temporary
//! folder and one rename (`store`), and a killed stage's temporary folder is
//! adopted by the rerun of the same key (`adopt_leftovers`).

use super::{clean, graph, stage_key, verify, Event, InputRef, OutputFile, Result, StageDef, StageRecord};
use crate::hash::sha256_file;
use crate::nn::io::FileError;
use crate::spec::Plan;
use std::io::Write;
use std::path::{Path, PathBuf};

/// `<run>/stages/<name>`.
pub fn stage_dir(run: &Path, name: &str) -> PathBuf {
    run.join("stages").join(name)
}

/// Checks a stored stage against `key`; Ok(Some(record)) when it can be
/// reused. Its record and outputs must be regular files inside the stage
/// folder (no `..`, no absolute path, no symbolic link), every output must
/// have its recorded sha256, and where the run folder's `manifest.ron` lists
/// the stage with this key it must list the same outputs: an output edited
/// together with its `stage.ron` is caught there, unless the manifest was
/// edited too, which only re-execution (`repro audit`) can catch.
pub(super) fn lookup(dir: &Path, name: &str, key: &str) -> std::result::Result<Option<StageRecord>, (String, String)> {
    let rec_path = dir.join("stage.ron");
    if !dir.is_dir() || std::fs::symlink_metadata(dir).is_ok_and(|m| m.file_type().is_symlink()) {
        return Ok(None);
    }
    let Ok(m) = std::fs::symlink_metadata(&rec_path) else { return Ok(None) };
    if !m.file_type().is_file() {
        return Err(("stage.ron".into(), "not a regular file".into()));
    }
    let text = verify::read_record(&rec_path, verify::MAX_RECORD_BYTES).map_err(|e| ("stage.ron".to_string(), e))?;
    let rec: StageRecord = match ron::from_str(&text) {
        Ok(r) => r,
        Err(e) => return Err(("stage.ron".into(), format!("unreadable record: {e}"))),
    };
    if rec.key != key || rec.name != name {
        return Ok(None);
    }
    for o in &rec.outputs {
        verify::check_output(dir, o).map_err(|e| (o.file.clone(), e))?;
    }
    let run = dir.parent().and_then(Path::parent).unwrap_or(Path::new("."));
    if let Ok(m) = verify::read_manifest(run) {
        if let Some(listed) = m.stages.iter().find(|r| r.name == name && r.key == key) {
            if listed.outputs != rec.outputs {
                return Err(("stage.ron".into(), "its outputs are not the ones manifest.ron lists for this key (edited?)".into()));
            }
        }
    }
    Ok(Some(rec))
}

/// Where a stage of a plan stands before a run.
#[derive(Clone, Debug, PartialEq)]
pub enum Standing {
    /// Stored in the run folder with its key and every sha256 verified.
    Stored,
    /// Stored with its key in this other run folder (`--reuse`).
    In(PathBuf),
    /// A training begun under its key in the run folder and stopped: it
    /// resumes after `done` of its `of` iterations (its newest checkpoint).
    Resumes {
        /// Iterations done.
        done: u64,
        /// Iterations in all.
        of: u64,
    },
    /// To be computed (or its inputs are, so its key is not known yet).
    ToRun,
}

/// Whether a record of the other run folder `run`, besides the stage's own
/// `stage.ron`, pins the outputs of `rec` (found there by [`lookup`] under
/// the key this run computes from the stage's config and its inputs'
/// digests, and with the inputs this run gives it).
///
/// Why this is needed: a stage's key covers its config and inputs, never its
/// own outputs, and its `stage.ron` is the one record that lists their
/// sha256s; an output edited with its `stage.ron` still hashes as recorded
/// and still has its key, so the stage's folder alone cannot show the
/// edit. Every later record of the run can: the manifest lists each stage's
/// outputs, and the record of each stage computed from this one lists the
/// output digest it read. So a stage is taken only when one of them agrees:
/// `manifest.ron` lists it under this key (its outputs were compared in
/// [`lookup`]), or a stage stored in `run` names its digest as an input. An
/// edit must then reach a second record too: a consumer's, whose own key
/// covers the digest it names, or the manifest, whose `results_sha256`
/// covers the results; only re-execution (`repro audit`) catches edits
/// carried through every record. What nothing vouches for (the stage a
/// stopped run computed last, a render: only the manifest follows those) is
/// computed again here; a stopped run is resumed in its own folder instead.
fn vouched(run: &Path, rec: &StageRecord) -> std::result::Result<(), (String, String)> {
    if verify::read_manifest(run).is_ok_and(|m| m.stages.iter().any(|r| r.name == rec.name && r.key == rec.key)) {
        return Ok(());
    }
    let digest = rec.digest();
    let mut other = None;
    for e in std::fs::read_dir(run.join("stages")).into_iter().flatten().flatten() {
        if e.file_name() == rec.name.as_str() || !e.file_type().is_ok_and(|t| t.is_dir()) {
            continue;
        }
        let path = e.path().join("stage.ron");
        let Ok(text) = verify::read_record(&path, verify::MAX_RECORD_BYTES) else { continue };
        let Ok(r) = ron::from_str::<StageRecord>(&text) else { continue };
        for i in r.inputs.iter().filter(|i| i.stage == rec.name) {
            if i.digest == digest {
                return Ok(());
            }
            other.get_or_insert(r.name.clone());
        }
    }
    let why = match other {
        Some(by) => format!("stages/{by}/stage.ron names another output digest for it (edited?)"),
        None => "no other record of the run vouches for its outputs: manifest.ron does not list it with this key, \
                 and no stage stored there was computed from it"
            .into(),
    };
    Err(("stage.ron".into(), why))
}

/// [`lookup`] of stage `name` with `key` and `inputs` in the other run
/// folder `run`, and [`vouched`] there.
fn lookup_other(run: &Path, name: &str, key: &str, inputs: &[InputRef]) -> std::result::Result<Option<StageRecord>, (String, String)> {
    let Some(rec) = lookup(&stage_dir(run, name), name, key)? else { return Ok(None) };
    if rec.inputs != inputs {
        return Err(("stage.ron".into(), "its recorded inputs are not the ones its key is computed from here (edited?)".into()));
    }
    vouched(run, &rec)?;
    Ok(Some(rec))
}

/// What `run` would do with each stage of `plan` into `out` (reusing
/// `reuse`), without writing anything: the stages whose inputs are all
/// stored get their keys and are looked up; the others are to run.
pub fn standing(plan: &Plan, out: &Path, reuse: &[PathBuf]) -> Vec<(StageDef, Standing)> {
    let mut records: Vec<StageRecord> = Vec::new();
    let mut rows = Vec::new();
    for def in graph(plan) {
        let inputs: Option<Vec<InputRef>> = def
            .inputs
            .iter()
            .map(|name| records.iter().find(|r| &r.name == name).map(|r| InputRef { stage: name.clone(), digest: r.digest() }))
            .collect();
        let mut at = Standing::ToRun;
        if let Some(inputs) = inputs {
            let key = stage_key(&def, &inputs);
            let places = std::iter::once(out).chain(reuse.iter().map(PathBuf::as_path));
            for (i, run) in places.enumerate() {
                let found =
                    if i == 0 { lookup(&stage_dir(run, &def.name), &def.name, &key) } else { lookup_other(run, &def.name, &key, &inputs) };
                if let Ok(Some(rec)) = found {
                    records.push(rec);
                    at = if i == 0 { Standing::Stored } else { Standing::In(run.to_path_buf()) };
                    break;
                }
            }
            // A stopped training under this key is adopted and resumed.
            if let (Standing::ToRun, Some(of)) = (&at, super::estimate::iterations(&def)) {
                if let Some(done) = resumes_after(&out.join("stages"), &def.name, &key) {
                    at = Standing::Resumes { done, of };
                }
            }
        }
        rows.push((def, at));
    }
    rows
}

/// The iteration of the newest checkpoint in a temporary folder of stage
/// `name` under `stages` that records `key`: where [`adopt_leftovers`]
/// would resume it.
fn resumes_after(stages: &Path, name: &str, key: &str) -> Option<u64> {
    for e in std::fs::read_dir(stages).ok()?.flatten() {
        if !leftover_of(&e, name, &[".tmp"]) {
            continue;
        }
        let pending = crate::fsio::read_own_text(&e.path().join(PENDING), verify::MAX_RECORD_BYTES, "record").ok();
        if pending.as_deref().map(str::trim) != Some(key) {
            continue;
        }
        let latest = crate::rl::checkpoint::latest(&e.path()).ok().flatten()?;
        let file = latest.file_name()?.to_str()?;
        return file.strip_prefix("iter-")?.strip_suffix(".safetensors")?.parse().ok();
    }
    None
}

/// The first of `runs` holding a verified and vouched-for stage `name` with
/// `key` and `inputs` ([`lookup_other`]), copied to `dir` (through
/// `<name>.copy`, so a killed copy never looks whole). A stage there that
/// fails either is passed over (an [`Event::Rejected`]).
pub(super) fn copy_from(
    runs: &[PathBuf],
    dir: &Path,
    name: &str,
    key: &str,
    inputs: &[InputRef],
    events: &mut Vec<Event>,
) -> Result<Option<(StageRecord, PathBuf)>> {
    for r in runs {
        let reject = |events: &mut Vec<Event>, (file, why): (String, String)| {
            events.push(Event::Rejected { stage: name.to_string(), from: r.clone(), file, why });
        };
        if let Err(e) = verify::check_layout(r) {
            reject(events, ("stages".into(), e.to_string()));
            continue;
        }
        let src = stage_dir(r, name);
        let rec = match lookup_other(r, name, key, inputs) {
            Ok(Some(rec)) => rec,
            Ok(None) => continue,
            Err(e) => {
                reject(events, e);
                continue;
            }
        };
        // Not with_extension: stage names contain dots (eps values).
        let tmp = dir.with_file_name(format!("{name}.copy-{}", std::process::id()));
        let _listed = crate::interrupt::list(&tmp);
        if std::fs::symlink_metadata(&tmp).is_ok() {
            std::fs::remove_dir_all(&tmp).map_err(FileError::io("remove", &tmp))?;
        }
        if let Some(e) = copy_stage(&src, &tmp, &rec)? {
            // The other run's folder changed since it was verified.
            std::fs::remove_dir_all(&tmp).map_err(FileError::io("remove", &tmp))?;
            reject(events, e);
            continue;
        }
        clean::remove_stage(dir)?;
        std::fs::rename(&tmp, dir).map_err(FileError::transfer("move", &tmp, dir))?;
        return Ok(Some((rec, r.clone())));
    }
    Ok(None)
}

/// Copies stage `rec`, verified in `src`, into the new folder `dst`: its
/// record and each output it lists, as new regular files, each hashed
/// again as it is copied (the other run's folder may change between its
/// verification and the copy), and the `.sha256` sidecar of each output
/// that has one, written from that hash as every writer writes it. Nothing
/// else: no hash covers a training's log or checkpoints, which stay in the
/// run that computed them, and a FIFO there would hang the copy, a link
/// bring in a file from outside. Some((file, why)) when a file of `src` is
/// not the one verified; an error when `dst` cannot be written.
fn copy_stage(src: &Path, dst: &Path, rec: &StageRecord) -> Result<Option<(String, String)>, FileError> {
    std::fs::create_dir_all(dst).map_err(FileError::io("create", dst))?;
    let record = src.join("stage.ron");
    let text = match crate::fsio::read_own_text(&record, verify::MAX_RECORD_BYTES, "record") {
        Ok(t) if ron::from_str::<StageRecord>(&t).is_ok_and(|r| r == *rec) => t,
        Ok(_) => return Ok(Some(("stage.ron".into(), "changed since it was verified".into()))),
        Err(e) => return Ok(Some(("stage.ron".into(), e.why()))),
    };
    new_file(&dst.join("stage.ron"), |f| f.write_all(text.as_bytes()))?;
    for o in &rec.outputs {
        let from = match verify::output_path(src, &o.file) {
            Ok(p) => p,
            Err(why) => return Ok(Some((o.file.clone(), why))),
        };
        let to = dst.join(&o.file);
        if let Some(parent) = to.parent() {
            std::fs::create_dir_all(parent).map_err(FileError::io("create", parent))?;
        }
        match copy_hashed(&from, &to)? {
            Ok(got) if got == o.sha256 => {}
            Ok(got) => return Ok(Some((o.file.clone(), format!("sha256 {got} as it was copied, recorded {}", o.sha256)))),
            Err(why) => return Ok(Some((o.file.clone(), why))),
        }
        if std::fs::symlink_metadata(crate::nn::io::sha_path(&from)).is_ok() {
            let fname = to.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
            new_file(&crate::nn::io::sha_path(&to), |f| f.write_all(format!("{}  {fname}\n", o.sha256).as_bytes()))?;
        }
    }
    Ok(None)
}

/// Creates the new file `path` (never through a link, never over a file)
/// and has `fill` write it.
fn new_file(path: &Path, fill: impl FnOnce(&mut std::fs::File) -> std::io::Result<()>) -> Result<(), FileError> {
    let mut f = std::fs::OpenOptions::new().write(true).create_new(true).open(path).map_err(FileError::io("create", path))?;
    fill(&mut f).map_err(FileError::io("write", path))
}

/// Copies the regular file `from` (at most `fsio::MAX_TENSORS_BYTES`) to the
/// new file `to`; Ok(Ok(sha256)) of the bytes copied, Ok(Err(why)) when
/// `from` cannot be read as such.
fn copy_hashed(from: &Path, to: &Path) -> Result<Result<String, String>, FileError> {
    use sha2::{Digest, Sha256};
    use std::io::Read;
    let bound = crate::fsio::MAX_TENSORS_BYTES;
    let mut r = match crate::fsio::open_own(from, bound, "stage output") {
        Ok(r) => r,
        Err(e) => return Ok(Err(e.why())),
    };
    let mut h = Sha256::new();
    let (mut n, mut buf) = (0u64, vec![0u8; 1 << 16]);
    let mut read = Ok(());
    new_file(to, |f| loop {
        match r.read(&mut buf) {
            Ok(0) => return Ok(()),
            Ok(k) => {
                n += k as u64;
                h.update(&buf[..k]);
                f.write_all(&buf[..k])?;
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => {
                read = Err(format!("cannot read: {e}"));
                return Ok(());
            }
        }
    })?;
    if n > bound {
        read = Err(format!("more than the {bound} bytes a stage output may have"));
    }
    Ok(read.map(|()| crate::hash::hex(&h.finalize())))
}

/// Whether `e` is a temporary folder of stage `name`: `<name>` then one
/// of `kinds` (`.tmp`, `.copy-`) and a process id.
fn leftover_of(e: &std::fs::DirEntry, name: &str, kinds: &[&str]) -> bool {
    let file_name = e.file_name();
    let Some(rest) = file_name.to_str().and_then(|n| n.strip_prefix(name)) else { return false };
    kinds.iter().any(|k| rest.starts_with(k)) && clean::is_temporary(rest) && e.file_type().is_ok_and(|t| t.is_dir())
}

/// The temporary folders of stage `name` that killed runs left in `stages`
/// (`<name>.tmp-<pid>`, `<name>.copy-<pid>`, and `<name>.tmp` of older
/// versions). The caller
/// holds the run's lock, so no live process writes them. The first one whose
/// pending key is `key` becomes `tmp` (true: resume from it); the others are
/// removed when they carry this program's marks (a `pending.key` or a
/// `stage.ron`), and left alone otherwise.
pub(super) fn adopt_leftovers(stages: &Path, name: &str, key: &str, tmp: &Path) -> Result<bool, FileError> {
    let mut resume = false;
    let Ok(entries) = std::fs::read_dir(stages) else { return Ok(false) };
    for e in entries.flatten() {
        if !leftover_of(&e, name, &[".tmp", ".copy-"]) {
            continue;
        }
        let old = e.path();
        let pending = crate::fsio::read_own_text(&old.join(PENDING), verify::MAX_RECORD_BYTES, "record").ok();
        if !resume && pending.as_deref().map(str::trim) == Some(key) {
            if old != tmp {
                std::fs::rename(&old, tmp).map_err(FileError::transfer("move", &old, tmp))?;
            }
            resume = true;
        } else if pending.is_some() || old.join("stage.ron").is_file() {
            std::fs::remove_dir_all(&old).map_err(FileError::io("remove", &old))?;
        }
    }
    Ok(resume)
}

/// Writes `bytes` to `path` whole or not at all, creating its folder
/// (`crate::nn::io::write_atomic`: a full disk or a kill never leaves a
/// truncated file under the real name, and a symbolic link there is
/// replaced, not followed).
pub fn write(path: &Path, bytes: &[u8]) -> Result<(), FileError> {
    if let Some(d) = path.parent() {
        std::fs::create_dir_all(d).map_err(FileError::io("create", d))?;
    }
    crate::nn::io::write_atomic(path, bytes)
}

/// Stores the stage computed into `tmp` (its files `files`, relative to
/// `tmp`): their sha256 in its record `stage.ron`, then `tmp` renamed to the
/// stage's folder of `run`, so the stage appears whole or not at all.
pub(super) fn store(run: &Path, def: &StageDef, key: &str, inputs: Vec<InputRef>, tmp: &Path, files: Vec<String>) -> Result<StageRecord> {
    let mut outputs = Vec::with_capacity(files.len());
    for f in files {
        let sha256 = sha256_file(&tmp.join(&f))?;
        outputs.push(OutputFile { file: f, sha256 });
    }
    let rec = StageRecord { name: def.name.clone(), kind: def.kind, key: key.to_string(), inputs, outputs };
    let text = ron::ser::to_string_pretty(&rec, ron::ser::PrettyConfig::default().struct_names(true))?;
    write(&tmp.join("stage.ron"), text.as_bytes())?;
    let _ = std::fs::remove_file(tmp.join(PENDING));
    let dir = stage_dir(run, &def.name);
    std::fs::rename(tmp, &dir).map_err(FileError::transfer("move", tmp, &dir))?;
    Ok(rec)
}

/// The file of a stage's temporary folder that holds the key it is computed under.
pub(super) const PENDING: &str = "pending.key";
