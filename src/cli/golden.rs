//! The golden files of `repro run --bless` and `--check`:
//! `golden/<spec>.<scale>.{manifest,results}.snap` (insta's snapshot
//! format, so `cargo insta` reads them too) and `<spec>.<scale>.timings.ron`,
//! in `golden/` beside the folder the spec lives in.

use agmr_repro::stage::{self, RunOutcome, Timings};
use anyhow::Context;
use std::path::{Path, PathBuf};

/// The golden files of one spec at one scale.
pub struct Golden {
    manifest: PathBuf,
    results: PathBuf,
    timings: PathBuf,
    /// `<spec> at scale <scale>`, for messages.
    what: String,
}

impl Golden {
    /// The golden files of the spec file `spec` (named `name`) at `scale`.
    pub fn new(spec: &Path, name: &str, scale: &str) -> Golden {
        let dir = spec.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new(".")).join("..").join("golden");
        let file = |what: &str, ext: &str| dir.join(format!("{name}.{scale}.{what}.{ext}"));
        Golden {
            manifest: file("manifest", "snap"),
            results: file("results", "snap"),
            timings: file("timings", "ron"),
            what: format!("{name} at scale {scale}"),
        }
    }

    /// Writes the run as the golden files. The timings are those of the
    /// runs that computed the stages: blessing a run whose every stage was
    /// stored keeps the golden timings, and a stage this run reused keeps
    /// the golden's entry where that says it was computed.
    pub fn bless(&self, o: &RunOutcome) -> anyhow::Result<()> {
        stage::write(&self.manifest, snapshot_file(&o.manifest_text, "manifest").as_bytes())?;
        stage::write(&self.results, snapshot_file(&o.results_text, "results").as_bytes())?;
        if o.timings.stages.iter().any(|(_, _, how)| how == COMPUTED) {
            let t = merged(&o.timings, self.golden_timings().as_ref());
            let text = ron::ser::to_string_pretty(&t, ron::ser::PrettyConfig::default())?;
            stage::write(&self.timings, text.as_bytes()).with_context(|| format!("cannot write {}", self.timings.display()))?;
        } else {
            eprintln!("every stage was stored: {} keeps the timings of the run that computed them", self.timings.display());
        }
        eprintln!("blessed {} and {}", self.manifest.display(), self.results.display());
        Ok(())
    }

    /// The golden timings, if there are readable ones: they are kept out of
    /// every hash, so a missing or unreadable file only loses old times.
    fn golden_timings(&self) -> Option<Timings> {
        let text = agmr_repro::fsio::read_text(&self.timings, agmr_repro::ronfile::MAX_DATA_BYTES, "golden timings").ok()?;
        ron::from_str(&text).ok()
    }

    /// Compares the run with the golden files: None when both are equal,
    /// else a unified diff of each that differs.
    pub fn check(&self, o: &RunOutcome) -> anyhow::Result<Option<String>> {
        let mut report = String::new();
        for (path, ours, what) in [(&self.manifest, &o.manifest_text, "manifest"), (&self.results, &o.results_text, "results")] {
            let want = agmr_repro::fsio::read_text(path, agmr_repro::fsio::MAX_RECORD_BYTES, "golden file")
                .with_context(|| format!("--check: no golden {what} for spec {} ({})", self.what, path.display()))?;
            let want = snapshot_body(&want);
            let ours = ours.trim_end();
            if want != ours {
                let d = similar::TextDiff::from_lines(want.as_str(), ours);
                report.push_str(&format!("{what} differs from {} (- golden, + this run):\n", path.display()));
                report.push_str(&d.unified_diff().context_radius(2).to_string());
            }
        }
        Ok((!report.is_empty()).then_some(report))
    }
}

/// How a stage computed in its run is marked in `timings.ron`.
const COMPUTED: &str = "computed";

/// The run's timings with each stage it reused timed as `golden` has it,
/// where `golden` says it was computed. The total is this run's wall time
/// plus those stages' seconds: a bless runs its stages one at a time, so
/// that is about what a run computing them all takes.
fn merged(run: &Timings, golden: Option<&Timings>) -> Timings {
    let mut t = run.clone();
    let Some(golden) = golden else { return t };
    for (name, secs, how) in t.stages.iter_mut().filter(|(_, _, how)| how != COMPUTED) {
        if let Some((_, s, _)) = golden.stages.iter().find(|(n, _, h)| n == name && h == COMPUTED) {
            t.total_s += s;
            (*secs, *how) = (*s, COMPUTED.to_string());
        }
    }
    t
}

/// The content of an insta snapshot file (after its metadata header).
fn snapshot_body(text: &str) -> String {
    let mut parts = text.splitn(3, "---\n");
    let (_, _, body) = (parts.next(), parts.next(), parts.next());
    body.unwrap_or(text).trim_end().to_string()
}

fn snapshot_file(body: &str, expr: &str) -> String {
    format!("---\nsource: repro run --bless\nexpression: {expr}\n---\n{}\n", body.trim_end())
}
