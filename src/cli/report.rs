//! `repro report RUN_DIR`: the run's HTML page, after an audit of the folder.

use clap::{Args, ValueEnum};
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct ReportArgs {
    /// The run folder.
    dir: PathBuf,
    /// The page to write (default: RUN_DIR.html beside the folder; never inside it, where the audit would find a file the run did not write).
    #[arg(long, short)]
    out: Option<PathBuf>,
    /// What the page's audit re-executes: records (nothing: files, records and keys only; seconds), default (evaluations and renders, as `repro audit`), all (every stage).
    #[arg(long, value_enum, default_value_t = AuditScope::Records)]
    audit: AuditScope,
    /// Threads of a re-executing audit (default: all cores).
    #[arg(long, value_parser = super::bounds::threads())]
    threads: Option<usize>,
}

#[derive(Clone, Copy, ValueEnum)]
enum AuditScope {
    Records,
    Default,
    All,
}

/// `RUN_DIR.html` beside the folder: its name, in its parent.
fn beside(dir: &Path) -> anyhow::Result<PathBuf> {
    let abs = std::fs::canonicalize(dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
    let name = abs.file_name().ok_or_else(|| anyhow::anyhow!("{}: a run folder has a name; give --out", dir.display()))?;
    let mut file = name.to_owned();
    file.push(".html");
    Ok(abs.parent().unwrap_or(&abs).join(file))
}

/// Writes the page; exit 0 when the audit passed, 1 when it found a problem
/// (the page says which), 2 on an error.
pub fn report_cmd(a: ReportArgs) -> anyhow::Result<i32> {
    use agmr_repro::stage::audit::{audit, Scope};
    let scope = match a.audit {
        AuditScope::Records => Scope::Records,
        AuditScope::Default => Scope::Default,
        AuditScope::All => Scope::All,
    };
    let out = match a.out {
        Some(o) => o,
        None => beside(&a.dir)?,
    };
    let r = audit(&a.dir, &scope, super::threads(a.threads), &mut |_: &str| {})?;
    let page = agmr_repro::stage::page::of_run(&a.dir, &r, &scope)?;
    let html = agmr_repro::report::page::html(&page)?;
    agmr_repro::report::page::write(&out, &html)?;
    outln!("{}", out.display());
    if !r.ok() {
        eprintln!("repro report: the audit of {} found problems; the page lists them", a.dir.display());
    }
    Ok(if r.ok() { 0 } else { 1 })
}
