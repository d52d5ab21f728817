//! What `repro report` shows of a run folder ([`crate::report::page::RunPage`]),
//! read from the folder and its audit. The tables are rendered again from
//! the evaluation stages' stored summaries, as the render stages made them;
//! the figures are the render stages' recorded SVG files.

use super::audit::{AuditReport, Scope, StageVerdict};
use super::platform::Platform;
use super::verify::{self, MAX_RECORD_BYTES};
use super::{estimate, graph, stage_dir, Manifest, Result, StageConfig, StageError, Timings, CODE_VERSION};
use crate::artifacts::{Results, StageInput};
use crate::hash::sha256_bytes;
use crate::nn::io::FileError;
use crate::report::page::{AuditView, FigureView, RunPage, StageView};
use crate::spec::{Plan, StageKind};
use std::path::Path;

/// The largest figure embedded (a real one is about 100 KB).
const MAX_FIGURE_BYTES: u64 = 16 << 20;

/// The record file `name` of `run`, bounded.
fn record(run: &Path, name: &str) -> Result<String> {
    let path = run.join(name);
    verify::read_record(&path, MAX_RECORD_BYTES).map_err(|why| verify::StoreError::BadRecord { path, why }.into())
}

/// A record file parsed as `T`.
fn parsed<T: serde::de::DeserializeOwned>(run: &Path, name: &str, text: &str) -> Result<T> {
    ron::from_str(text).map_err(|e| verify::StoreError::BadRecord { path: run.join(name), why: e.to_string() }.into())
}

/// The page of `run`, given its audit `audit` of `scope`.
pub fn of_run(run: &Path, audit: &AuditReport, scope: &Scope) -> Result<RunPage> {
    let manifest_text = record(run, "manifest.ron")?;
    let manifest: Manifest = parsed(run, "manifest.ron", &manifest_text)?;
    let plan_text = record(run, "plan.ron")?;
    let plan: Plan = parsed(run, "plan.ron", &plan_text)?;
    let results: Results = parsed(run, "results.ron", &record(run, "results.ron")?)?;
    // Timings are kept out of every hash: a folder without them still has a page.
    let timings: Option<Timings> = record(run, "timings.ron").ok().and_then(|t| ron::from_str(&t).ok());

    let claims = results
        .claims
        .iter()
        .map(|c| [c.claim.clone(), crate::report::chain_label(c), c.verdict.name().to_string(), c.detail.clone()])
        .collect();
    // The journal, like the timings, is in no hash: a page shows what it can of it.
    let wall = match super::journal::wall(run) {
        Ok(Some(w)) => w.to_string(),
        Ok(None) => "no invocation has left a row in journal.csv".into(),
        Err(e) => format!("unknown: {e}"),
    };
    let defs = graph(&plan);
    let estimate = format!(
        "{} at 2 jobs of 1 thread, {} at 1 job of 2 threads: repro run --plan's estimate of the whole plan on a 2-core machine",
        estimate::human(estimate::wall(&defs, 1, 2)),
        estimate::human(estimate::wall(&defs, 2, 1))
    );
    let claim_tables = results.claims.iter().map(|c| crate::report::claim_table(&plan, c)).collect();

    let (mut tables, mut figures) = (Vec::new(), Vec::new());
    for def in &defs {
        let StageConfig::Render { kind, .. } = &def.config else { continue };
        let Some(rec) = manifest.stages.iter().find(|r| r.name == def.name) else { continue };
        let inputs = def
            .inputs
            .iter()
            .map(|n| {
                let kind = manifest.stages.iter().find(|r| &r.name == n).map(|r| r.kind).ok_or_else(|| {
                    let why = format!("{} reads {n}, which it does not record", def.name);
                    StageError::from(verify::StoreError::BadRecord { path: run.join("manifest.ron"), why })
                })?;
                Ok(StageInput { name: n.clone(), kind, dir: stage_dir(run, n) })
            })
            .collect::<Result<Vec<_>>>()?;
        // Drawn again rather than read from the render's Markdown; without
        // the claim tables, which the page shows for every chain above.
        let (t, _) = crate::report::contents(*kind, &plan, &inputs, false)?;
        tables.extend(t);
        for o in rec.outputs.iter().filter(|o| o.file.ends_with(".svg")) {
            let path = verify::output_path(&stage_dir(run, &rec.name), &o.file)
                .map_err(|why| verify::StoreError::BadRecord { path: run.join("manifest.ron"), why })?;
            let svg = crate::fsio::read_own(&path, MAX_FIGURE_BYTES, "figure").map_err(FileError::from)?;
            figures.push(FigureView::new(o.file.clone(), &svg));
        }
    }

    let stages = manifest
        .stages
        .iter()
        .map(|r| {
            let verdict = audit.stages.iter().find(|s| s.name == r.name).map(|s| &s.verdict);
            let time = timings
                .as_ref()
                .and_then(|t| t.stages.iter().find(|(n, _, _)| n == &r.name))
                .map(|(_, s, how)| format!("{s:.1} s, {how}"))
                .unwrap_or_default();
            StageView {
                name: r.name.clone(),
                kind: format!("{:?}", r.kind),
                key: r.key.clone(),
                verdict: verdict.map_or("not audited".into(), |v| v.to_string()),
                ok: verdict.is_some_and(StageVerdict::ok),
                time,
                outputs: r.outputs.iter().map(|o| (o.file.clone(), o.sha256.clone())).collect(),
            }
        })
        .collect();

    let count = |f: &dyn Fn(&StageVerdict) -> bool| audit.stages.iter().filter(|s| f(&s.verdict)).count();
    let summary = format!(
        "{} stages: {} verified, {} recomputed identical, {} tampered, {} of an older code version; {} other problem(s)",
        audit.stages.len(),
        count(&|v| *v == StageVerdict::Verified),
        count(&|v| *v == StageVerdict::RecomputedIdentical),
        count(&|v| matches!(v, StageVerdict::Tampered(_))),
        count(&|v| matches!(v, StageVerdict::StaleCode { .. })),
        audit.top.len() + usize::from(!audit.results.ok()),
    );
    let scope = match scope {
        Scope::Records => "Every file hashed against its record and every stage key recomputed; no stage re-executed (repro report --audit default re-executes the evaluations and renders).".to_string(),
        Scope::Default => "Every file hashed, every key recomputed, and every evaluation and render stage re-executed and compared bit for bit.".to_string(),
        Scope::All => "Every file hashed, every key recomputed, and every stage, training included, re-executed and compared bit for bit.".to_string(),
        Scope::Stage(n) => format!("Every file hashed, every key recomputed, and the stage {n} re-executed and compared bit for bit."),
    };

    Ok(RunPage {
        title: format!("{}: {}", plan.element, plan.title),
        spec: plan.spec.clone(),
        scale: plan.scale.clone(),
        seed: plan.seed,
        manifest_sha256: sha256_bytes(manifest_text.as_bytes()),
        results_sha256: manifest.results_sha256.clone(),
        plan_sha256: manifest.plan_sha256.clone(),
        code_version: format!(
            "train {}, eval {}, render {}",
            CODE_VERSION.of(StageKind::TrainVictim),
            CODE_VERSION.of(StageKind::Evaluate),
            CODE_VERSION.of(StageKind::Render)
        ),
        audit: AuditView {
            ok: audit.ok(),
            scope,
            summary,
            results: audit.results.to_string(),
            problems: audit.top.iter().map(|p| p.to_string()).collect(),
        },
        wall,
        estimate,
        claims,
        claim_tables,
        tables,
        figures,
        stages,
        platform: Platform::read(run).map(|p| p.rows()).unwrap_or_default(),
        plan: plan_text,
        generator: env!("CARGO_PKG_VERSION").to_string(),
    })
}
