//! `repro docs`: the documentation's generated blocks, from the goldens.

use clap::Args;
use std::path::PathBuf;

#[derive(Args)]
pub struct DocsArgs {
    /// Write nothing: exit 1 naming the first line that differs from what `repro docs` would write.
    #[arg(long)]
    check: bool,
    /// The repository's root (golden/, specs/, assets/, REPRODUCE.md, docs/).
    #[arg(long, default_value = ".")]
    root: PathBuf,
}

/// Rewrites (or with `--check` compares) every block of REPRODUCE.md and
/// docs/results.md between `<!-- repro docs: begin NAME -->` and its end.
pub fn docs_cmd(a: DocsArgs) -> anyhow::Result<i32> {
    if a.check {
        return Ok(match agmr_repro::docs::check(&a.root)? {
            None => {
                eprintln!("repro docs --check: {} as generated", agmr_repro::docs::FILES.join(" and "));
                0
            }
            Some(d) => {
                eprintln!(
                    "repro docs --check: {} differs from the goldens at line {}:\n  generated: {}\n  written:   {}\nRun `repro docs` to regenerate.",
                    d.file.display(),
                    d.line,
                    d.want,
                    d.found
                );
                1
            }
        });
    }
    let changed = agmr_repro::docs::write(&a.root)?;
    if changed.is_empty() {
        eprintln!("repro docs: nothing to change");
    }
    for f in changed {
        outln!("{}", f.display());
    }
    Ok(0)
}
