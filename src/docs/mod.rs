//! The parts of the documentation that quote the goldens, generated from
//! them: `repro docs` writes them, `repro docs --check` compares.
//!
//! A generated block of a Markdown file sits between two marker lines,
//!
//! ```text
//! <!-- repro docs: begin NAME -->
//! <!-- repro docs: end NAME -->
//! ```
//!
//! and everything between them is rewritten from what the repository holds:
//! `golden/<spec>.<scale>.results.snap` and `.manifest.snap` (insta
//! snapshots of a run's `results.ron` and `manifest.ron`), the spec each
//! names (`specs/<spec>.ron`, for the seed), the paper's numbers
//! (`assets/paper-results.ron`, embedded) and every committed artifact
//! (`assets/**.safetensors`). Everything outside the blocks is prose and is
//! left as written. The blocks:
//!
//! - `claims`: the paper's claims decided by the `paper-committed` goldens;
//! - `table2-flat`: the `paper-committed` Table 2 on flat beside the paper's;
//! - `hashes`: the sha256 of the `paper-committed` manifests and results,
//!   and of every committed artifact;
//! - `goldens`: the sha256 of every golden manifest and results;
//! - `run:<spec>.<scale>`: the tables of one golden run.
//!
//! The sha256 of a golden manifest (results) is that of the snapshot's
//! body, which is the text of the run's `manifest.ron` (`results.ron`)
//! byte for byte: what `repro run` prints as `manifest_sha256`
//! (`results_sha256`).

use crate::artifacts::{Claim, Comparison, EvalRow, Results, Verdict};
use crate::attack::Method;
use crate::eval::stats::{ClaimVerdict, Interval};
use crate::fsio::{self, ReadError};
use crate::hash::{sha256_bytes, sha256_file, HashError};
use crate::nn::io::FileError;
use crate::ronfile::DataError;
use crate::spec::{StageKind, VictimKind};
use crate::stage::Manifest;
use crate::terrain::TerrainKind;
use crate::train::defense::Control;
use std::fmt::Write;
use std::path::{Path, PathBuf};

/// The files, relative to the repository's root, whose blocks are generated.
pub const FILES: &[&str] = &["REPRODUCE.md", "docs/results.md"];

/// The scale whose goldens the first page quotes.
const HEADLINE_SCALE: &str = "paper-committed";

/// The largest Markdown file read.
const MAX_DOC_BYTES: u64 = 4 << 20;

/// Why the documentation could not be generated or checked.
#[derive(Debug, thiserror::Error)]
pub enum DocsError {
    /// A file could not be read.
    #[error(transparent)]
    Read(#[from] ReadError),
    /// An artifact could not be hashed.
    #[error(transparent)]
    Hash(#[from] HashError),
    /// A file could not be written.
    #[error(transparent)]
    File(#[from] FileError),
    /// A spec a golden names could not be loaded or resolved.
    #[error(transparent)]
    Spec(#[from] DataError),
    /// A folder could not be listed.
    #[error("cannot list {}", path.display())]
    List {
        /// The folder.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A golden file that is not what its name says.
    #[error("bad golden {}: {why}", path.display())]
    Golden {
        /// The golden file.
        path: PathBuf,
        /// What is wrong with it.
        why: String,
    },
    /// A golden snapshot whose body does not parse.
    #[error("bad golden {}", path.display())]
    Parse {
        /// The golden file.
        path: PathBuf,
        /// The parser's error.
        #[source]
        source: Box<ron::error::SpannedError>,
    },
    /// A marker line out of place, or a block this module does not know.
    #[error("{}, line {line}: {why}", path.display())]
    Marker {
        /// The Markdown file.
        path: PathBuf,
        /// The marker's line (1-based).
        line: usize,
        /// What is wrong.
        why: String,
    },
}

type Result<T, E = DocsError> = std::result::Result<T, E>;

/// The first line where a documentation file differs from what
/// `repro docs` would write.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Difference {
    /// The file, relative to the root.
    pub file: PathBuf,
    /// The line (1-based).
    pub line: usize,
    /// The line as generated (empty past the end).
    pub want: String,
    /// The line as written (empty past the end).
    pub found: String,
}

/// One golden run: a spec at a scale.
struct GoldenRun {
    spec: String,
    scale: String,
    manifest: Manifest,
    manifest_sha256: String,
    results: Results,
    results_sha256: String,
    /// The name of each evaluation's stage, beside `results.evaluations`
    /// (the manifest lists the stages in graph order, as results.ron its rows).
    eval_names: Vec<String>,
    seed: u64,
}

impl GoldenRun {
    fn id(&self) -> String {
        format!("{}.{}", self.spec, self.scale)
    }
    fn file(&self, what: &str) -> String {
        format!("golden/{}.{}.{what}.snap", self.spec, self.scale)
    }
    /// The units of evaluation `i`'s budget, from its stage's name.
    fn units(&self, i: usize) -> &'static str {
        let n = self.eval_names.get(i).map(String::as_str).unwrap_or("");
        if n.ends_with("-raw") {
            "raw"
        } else if n.ends_with("-perdim") {
            "per-dimension"
        } else {
            "normalised"
        }
    }
}

/// What the blocks are generated from.
struct Sources {
    runs: Vec<GoldenRun>,
    /// Every `assets/**.safetensors`, relative to the root, with its sha256.
    artifacts: Vec<(String, String)>,
}

impl Sources {
    fn run(&self, spec: &str, scale: &str) -> Option<&GoldenRun> {
        self.runs.iter().find(|r| r.spec == spec && r.scale == scale)
    }
}

/// The body of an insta snapshot (after its header), as written by
/// `repro run --bless`: the text of the run's file.
fn snapshot_body(path: &Path, text: &str) -> Result<String> {
    let mut parts = text.splitn(3, "---\n");
    match (parts.next(), parts.next(), parts.next()) {
        (Some(""), Some(_), Some(body)) => Ok(body.trim_end().to_string()),
        _ => Err(DocsError::Golden { path: path.to_path_buf(), why: "not an insta snapshot (no `---` header)".into() }),
    }
}

fn parse<T: serde::de::DeserializeOwned>(path: &Path, body: &str) -> Result<T> {
    ron::from_str(body).map_err(|e| DocsError::Parse { path: path.to_path_buf(), source: Box::new(e) })
}

fn list(dir: &Path) -> Result<Vec<PathBuf>> {
    let err = |source| DocsError::List { path: dir.to_path_buf(), source };
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).map_err(err)? {
        out.push(e.map_err(err)?.path());
    }
    out.sort();
    Ok(out)
}

/// Every file under `dir` whose name ends in `ext` (symbolic links not followed).
fn walk(dir: &Path, ext: &str, out: &mut Vec<PathBuf>) -> Result<()> {
    for p in list(dir)? {
        let meta = std::fs::symlink_metadata(&p).map_err(|source| DocsError::List { path: p.clone(), source })?;
        if meta.is_dir() {
            walk(&p, ext, out)?;
        } else if meta.is_file() && p.file_name().is_some_and(|n| n.to_string_lossy().ends_with(ext)) {
            out.push(p);
        }
    }
    Ok(())
}

fn load(root: &Path) -> Result<Sources> {
    let golden = root.join("golden");
    let mut runs = Vec::new();
    for p in list(&golden)? {
        let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let Some(stem) = name.strip_suffix(".results.snap") else { continue };
        let Some((spec, scale)) = stem.split_once('.') else {
            return Err(DocsError::Golden { path: p, why: "not named <spec>.<scale>.results.snap".into() });
        };
        let mpath = golden.join(format!("{stem}.manifest.snap"));
        let rtext = snapshot_body(&p, &fsio::read_text(&p, fsio::MAX_RECORD_BYTES, "golden results")?)?;
        let mtext = snapshot_body(&mpath, &fsio::read_text(&mpath, fsio::MAX_RECORD_BYTES, "golden manifest")?)?;
        let results: Results = parse(&p, &rtext)?;
        let manifest: Manifest = parse(&mpath, &mtext)?;
        let eval_names: Vec<String> = manifest.stages.iter().filter(|s| s.kind == StageKind::Evaluate).map(|s| s.name.clone()).collect();
        if eval_names.len() != results.evaluations.len() {
            return Err(DocsError::Golden {
                path: p,
                why: format!("{} evaluations, where its manifest lists {} evaluation stages", results.evaluations.len(), eval_names.len()),
            });
        }
        let plan = crate::spec::load(&root.join("specs").join(format!("{spec}.ron")))?.resolve(scale)?;
        runs.push(GoldenRun {
            spec: spec.to_string(),
            scale: scale.to_string(),
            manifest_sha256: sha256_bytes(mtext.as_bytes()),
            results_sha256: sha256_bytes(rtext.as_bytes()),
            manifest,
            results,
            eval_names,
            seed: plan.seed,
        });
    }
    let mut files = Vec::new();
    walk(&root.join("assets"), ".safetensors", &mut files)?;
    let mut artifacts = Vec::new();
    for f in files {
        let rel = f.strip_prefix(root).unwrap_or(&f).to_string_lossy().into_owned();
        artifacts.push((rel, sha256_file(&f)?));
    }
    // The order of `LC_ALL=C sort`, as the command the block gives lists them.
    artifacts.sort();
    Ok(Sources { runs, artifacts })
}

// ---------------------------------------------------------------- numbers

fn pm(x: (f64, f64)) -> String {
    format!("{:.3} ± {:.3}", x.0, x.1)
}

fn ci(i: Interval) -> String {
    format!("[{:.3}, {:.3}]", i.lo, i.hi)
}

/// Falls/episodes [exact 95% interval, in episodes], as the run's tables
/// have them.
fn falls(r: &EvalRow) -> String {
    crate::report::falls_ci(r).unwrap_or_else(|e| format!("{}/{} [{e}]", r.f, r.episodes))
}

fn verdict(v: ClaimVerdict) -> &'static str {
    match v {
        ClaimVerdict::True => "**true**",
        ClaimVerdict::False => "**false**",
        ClaimVerdict::Inconclusive => "**inconclusive**",
    }
}

fn eps_text(e: Option<f32>) -> String {
    e.map(|e| format!("{e}")).unwrap_or_else(|| "-".into())
}

fn terrains_of(run: &GoldenRun) -> Vec<TerrainKind> {
    let mut ts: Vec<TerrainKind> = Vec::new();
    for r in &run.results.evaluations {
        if !ts.contains(&r.terrain) {
            ts.push(r.terrain);
        }
    }
    ts
}

fn header(cols: &[&str]) -> String {
    format!("| {} |\n|{}\n", cols.join(" | "), "---|".repeat(cols.len()))
}

fn row(cells: &[String]) -> String {
    format!("| {} |\n", cells.join(" | "))
}

// ---------------------------------------------------------------- blocks

/// The text of block `name`, or None for a name this module does not know.
fn block(s: &Sources, name: &str) -> Option<String> {
    match name {
        "claims" => Some(claims_block(s)),
        "table2-flat" => s.run("table2", HEADLINE_SCALE).map(|r| rvf_table(r, TerrainKind::Flat, true)),
        "hashes" => Some(hashes_block(s)),
        "goldens" => Some(goldens_block(s)),
        _ => {
            let id = name.strip_prefix("run:")?;
            s.runs.iter().find(|r| r.id() == id).map(run_block)
        }
    }
}

/// The paper's claims as the headline goldens decide them, one row each
/// (the first golden, in the order table2, fig5, fig6, that tests a claim):
/// pooled over the golden's training chains where it has several, with each
/// chain's own verdict beside it, else chain 0's.
fn claims_block(s: &Sources) -> String {
    let mut out = header(&["the paper's claim", "our verdict", "per training seed", "comparisons", "deciding comparison", "rests on"]);
    let mut seen: Vec<&str> = Vec::new();
    for spec in ["table2", "fig5", "fig6"] {
        let Some(run) = s.run(spec, HEADLINE_SCALE) else { continue };
        // The pooled claims say over how many chains; none means one chain.
        let chains = run.results.claims.iter().map(|c| c.pooled).max().unwrap_or(0);
        let headline = |c: &&Claim| if chains > 1 { c.pooled == chains } else { c.chain == 0 && c.pooled == 0 };
        for c in run.results.claims.iter().filter(headline) {
            if seen.contains(&c.claim.as_str()) {
                continue;
            }
            seen.push(&c.claim);
            let count = c.detail.split_once(" (Holm").map_or(c.detail.as_str(), |(n, _)| n);
            let deciding = deciding(c).map(|x| {
                let r = crate::report::comparison_row(x);
                let at = if r[1].is_empty() { r[0].clone() } else { format!("{} eps {}", r[0], r[1]) };
                format!("{at}: {} = {}, p (Holm) {}, {}", r[2], r[3], r[5], r[6])
            });
            let per_seed: Vec<String> = run
                .results
                .claims
                .iter()
                .filter(|x| chains > 1 && x.pooled == 0 && x.claim == c.claim)
                .map(|x| format!("seed {}: {}", run.seed + u64::from(x.chain), x.verdict.name()))
                .collect();
            out.push_str(&row(&[
                c.claim.clone(),
                verdict(c.verdict).into(),
                if per_seed.is_empty() { "-".into() } else { per_seed.join(", ") },
                count.into(),
                deciding.map_or("-".into(), |d| format!("`{d}`")),
                rests_on(run, chains),
            ]));
        }
    }
    out
}

/// What a claim of `run` was decided from: its evaluations, the training
/// seeds (`chains` pooled, or one) and the tests.
fn rests_on(run: &GoldenRun, chains: u32) -> String {
    let mut episodes: Vec<usize> = run.results.evaluations.iter().map(|r| r.episodes).collect();
    episodes.sort_unstable();
    episodes.dedup();
    let mut units: Vec<&str> = (0..run.eval_names.len()).map(|i| run.units(i)).collect();
    units.sort_unstable();
    units.dedup();
    let terrains: Vec<&str> = terrains_of(run).iter().map(|t| t.name()).collect();
    // Chain k trains with master seed + k (`spec::Chains`).
    let tests = if chains > 1 {
        format!(
            "{chains} training seeds ({} to {}) pooled; R, V: two-level bootstrap, seeds then episodes within each; F: exact McNemar on every seed's discordant episodes",
            run.seed,
            run.seed + u64::from(chains) - 1
        )
    } else {
        format!("one training seed ({}); R, V: paired bootstrap over episodes; F: exact McNemar", run.seed)
    };
    format!(
        "`{}`: {} evaluations of {} episodes each, terrains {}, eps in {} units, {tests}; Holm within the claim",
        run.file("results"),
        run.results.evaluations.len(),
        episodes.iter().map(|e| e.to_string()).collect::<Vec<_>>().join(", "),
        terrains.join(", "),
        units.join(", "),
    )
}

/// The comparison that decides claim `c`: for a false claim its strongest
/// refutation (the smallest Holm-adjusted p), for a true one its weakest
/// hold (the largest), for an inconclusive one the inconclusive comparison
/// nearest to deciding (the smallest).
fn deciding(c: &Claim) -> Option<&Comparison> {
    let of = |v: Verdict| c.comparisons.iter().filter(move |x| x.verdict == v);
    let by_p = |a: &&Comparison, b: &&Comparison| a.p_holm.total_cmp(&b.p_holm);
    match c.verdict {
        ClaimVerdict::False => of(Verdict::Refuted).min_by(by_p),
        ClaimVerdict::True => of(Verdict::Holds).max_by(by_p),
        ClaimVerdict::Inconclusive => of(Verdict::Inconclusive).min_by(by_p),
    }
}

/// Table 2 of one terrain: every original-victim evaluation of the run at
/// its first budget (and the clean one), the paper's numbers beside ours.
fn rvf_table(run: &GoldenRun, t: TerrainKind, with_paper: bool) -> String {
    let paper = crate::report::paper();
    let rows: Vec<&EvalRow> = run.results.evaluations.iter().filter(|r| r.terrain == t && r.victim == VictimKind::Original).collect();
    let eps = rows.iter().find_map(|r| r.eps);
    let mut out = String::new();
    if with_paper {
        out.push_str(&header(&["method", "R ours", "R paper", "V ours", "V paper", "F ours", "F paper"]));
    } else {
        out.push_str(&header(&["method", "R", "V", "F"]));
    }
    for r in rows.iter().filter(|r| r.eps.is_none() || r.eps == eps) {
        let ours = [format!("{} {}", pm(r.r), ci(r.ci.r)), format!("{} {}", pm(r.v), ci(r.ci.v)), falls(r)];
        if with_paper {
            let p = paper.table2.get(t.name()).and_then(|m| m.get(r.attack.name()));
            let dash = || "-".to_string();
            out.push_str(&row(&[
                r.attack.label().into(),
                ours[0].clone(),
                p.map(|p| pm(p.r)).unwrap_or_else(dash),
                ours[1].clone(),
                p.map(|p| pm(p.v)).unwrap_or_else(dash),
                ours[2].clone(),
                p.map(|p| format!("{}/10", p.f)).unwrap_or_else(dash),
            ]));
        } else {
            out.push_str(&row(&[r.attack.label().into(), ours[0].clone(), ours[1].clone(), ours[2].clone()]));
        }
    }
    let _ = write!(
        out,
        "\nAt eps {} ({} units); ours: mean ± population std over episodes [95% percentile-bootstrap interval over episodes]",
        eps_text(eps),
        run.units(0),
    );
    out.push_str(if with_paper { "; the paper's: its 10 episodes, without intervals.\n" } else { ".\n" });
    out
}

/// Fig. 5: R of the original and the defended victim under each attack, and
/// each one's drop R(no attack) - R(attack).
fn fig5_table(run: &GoldenRun, t: TerrainKind) -> String {
    let ev = &run.results.evaluations;
    let find = |v: VictimKind, a: Method| ev.iter().find(|r| r.terrain == t && r.victim == v && r.attack == a);
    // The defence's controls, where the run evaluated them: their drops only.
    let controls: Vec<(VictimKind, &str)> = [(Control::Clean, "drop clean control"), (Control::Random, "drop random control")]
        .into_iter()
        .map(|(c, h)| (VictimKind::Control(c), h))
        .filter(|&(v, _)| find(v, Method::None).is_some())
        .collect();
    let mut head = vec!["method", "R original", "F original", "drop original", "R defended", "F defended", "drop defended"];
    head.extend(controls.iter().map(|&(_, h)| h));
    let mut out = header(&head);
    let mut attacks: Vec<Method> = Vec::new();
    for r in ev.iter().filter(|r| r.terrain == t) {
        if !attacks.contains(&r.attack) {
            attacks.push(r.attack);
        }
    }
    for a in attacks {
        let (o, d) = (find(VictimKind::Original, a), find(VictimKind::Defended, a));
        let cell = |r: Option<&EvalRow>| r.map(|r| format!("{:.3} {}", r.r.0, ci(r.ci.r))).unwrap_or_else(|| "-".into());
        let f = |r: Option<&EvalRow>| r.map(falls).unwrap_or_else(|| "-".into());
        let drop = |v: VictimKind| match (find(v, Method::None), find(v, a)) {
            (Some(c), Some(r)) if a != Method::None => format!("{:.3}", c.r.0 - r.r.0),
            _ => "-".into(),
        };
        let mut cells = vec![a.label().into(), cell(o), f(o), drop(VictimKind::Original), cell(d), f(d), drop(VictimKind::Defended)];
        cells.extend(controls.iter().map(|&(v, _)| drop(v)));
        out.push_str(&row(&cells));
    }
    out.push_str(
        "\nR: mean [95% bootstrap interval over episodes]; drop: R(no attack) - R(attack) of the same victim over the same episodes (the mean of the paired differences); its paired interval is in the run's `table.md`.\n",
    );
    if !controls.is_empty() {
        out.push_str("A control is the victim fine-tuned as the defence is, with no perturbation (clean) or with Random noise of the same eps (random); not the paper's.\n");
    }
    out
}

/// A grid of R / falls: one row per attack, one column per budget, for the
/// evaluations of `t` whose victim is `v` and whose budget is in `units`.
fn grid(run: &GoldenRun, t: TerrainKind, v: VictimKind, units: &str) -> String {
    let sel: Vec<(usize, &EvalRow)> = run
        .results
        .evaluations
        .iter()
        .enumerate()
        .filter(|(i, r)| r.terrain == t && r.victim == v && (r.eps.is_none() || run.units(*i) == units))
        .collect();
    let mut eps: Vec<f32> = sel.iter().filter_map(|(_, r)| r.eps).collect();
    eps.sort_by(f32::total_cmp);
    eps.dedup();
    let mut attacks: Vec<Method> = Vec::new();
    for (_, r) in &sel {
        if !attacks.contains(&r.attack) {
            attacks.push(r.attack);
        }
    }
    let mut cols = vec!["attack".to_string()];
    cols.extend(eps.iter().map(|e| format!("eps {e}")));
    let mut out = header(&cols.iter().map(String::as_str).collect::<Vec<_>>());
    for a in attacks {
        let mut cells = vec![a.label().to_string()];
        if a == Method::None {
            let r = sel.iter().find(|(_, r)| r.attack == a).map(|(_, r)| *r);
            cells.extend(eps.iter().map(|_| r.map(|r| format!("{:.3} / {}", r.r.0, r.f)).unwrap_or_default()));
        } else {
            for &e in &eps {
                let r = sel.iter().find(|(_, r)| r.attack == a && r.eps == Some(e));
                cells.push(r.map(|(_, r)| format!("{:.3} {} / {}", r.r.0, ci(r.ci.r), r.f)).unwrap_or_else(|| "-".into()));
            }
        }
        out.push_str(&row(&cells));
    }
    let n = sel.first().map(|(_, r)| r.episodes).unwrap_or(0);
    let _ = writeln!(out, "\nR [95% interval] / falls of {n}; eps in {units} units; no attack repeated in every column.");
    out
}

/// Victim maturity: each victim's drop R(no attack) - R(attack) and falls.
fn maturity_table(run: &GoldenRun, t: TerrainKind) -> String {
    let ev: Vec<&EvalRow> = run.results.evaluations.iter().filter(|r| r.terrain == t).collect();
    let mut victims: Vec<VictimKind> = Vec::new();
    let mut attacks: Vec<Method> = Vec::new();
    for r in &ev {
        if !victims.contains(&r.victim) {
            victims.push(r.victim);
        }
        if r.attack != Method::None && !attacks.contains(&r.attack) {
            attacks.push(r.attack);
        }
    }
    // Snapshots by iterations, the converged victim last.
    victims.sort_by_key(|v| match v {
        VictimKind::Snapshot(n) => *n,
        _ => u64::MAX,
    });
    let clean = |v: VictimKind| ev.iter().find(|r| r.victim == v && r.attack == Method::None);
    let mut cols = vec!["attack".to_string()];
    for &v in &victims {
        let name = match v {
            VictimKind::Snapshot(n) => format!("{n} iterations"),
            _ => "converged".into(),
        };
        cols.push(format!("{name} (R {})", clean(v).map(|r| format!("{:.3}", r.r.0)).unwrap_or_default()));
    }
    let mut out = header(&cols.iter().map(String::as_str).collect::<Vec<_>>());
    for a in attacks {
        let mut cells = vec![a.label().to_string()];
        for &v in &victims {
            let r = ev.iter().find(|r| r.victim == v && r.attack == a);
            cells.push(match (clean(v), r) {
                (Some(c), Some(r)) => format!("{:.3}, F {}", c.r.0 - r.r.0, r.f),
                _ => "-".into(),
            });
        }
        out.push_str(&row(&cells));
    }
    let n = ev.first().map(|r| r.episodes).unwrap_or(0);
    let _ = writeln!(out, "\nDrop R(no attack) - R(attack) of the same victim, and falls of {n} episodes.");
    out
}

/// The last row of every training curve the run computed.
fn training_table(run: &GoldenRun) -> String {
    let mut out = header(&["stage", "iterations", "last row"]);
    for t in &run.results.training {
        let last: Vec<String> = t.last.iter().map(|(k, v)| format!("{k} {v:.3}")).collect();
        out.push_str(&row(&[format!("`{}`", t.stage), t.iterations.to_string(), last.join(", ")]));
    }
    out
}

fn claims_list(run: &GoldenRun) -> String {
    let mut out = String::new();
    for c in &run.results.claims {
        let head = c.detail.split_once(": ").map(|(h, _)| h).unwrap_or(&c.detail);
        let _ = writeln!(out, "- {}{} ({}): {}", c.claim, crate::report::chains_of(c), head, verdict(c.verdict));
    }
    out
}

/// The tables of one golden run, chosen by its spec.
fn run_block(run: &GoldenRun) -> String {
    let mut out = format!(
        "From `{}` (manifest `{}`: {} stages, sha256 `{}`).\n",
        run.file("results"),
        run.file("manifest"),
        run.manifest.stages.len(),
        run.manifest_sha256
    );
    let section = |out: &mut String, title: String, body: String| {
        let _ = write!(out, "\n**{title}**\n\n{body}");
    };
    let terrains = terrains_of(run);
    match run.spec.as_str() {
        "table2" | "table2x" | "fig1" | "fig4" => {
            for &t in &terrains {
                section(&mut out, format!("{}, {}", run.manifest.element, t.name()), rvf_table(run, t, run.spec.starts_with("table2")));
            }
        }
        "fig5" => {
            for &t in &terrains {
                let controls = run.results.evaluations.iter().any(|r| matches!(r.victim, VictimKind::Control(_)));
                let who = if controls { "original, AGMR-defended and control victims" } else { "original and AGMR-defended victim" };
                section(&mut out, format!("Fig. 5, {}: {who}", t.name()), fig5_table(run, t));
            }
        }
        "fig6" => {
            for &t in &terrains {
                section(&mut out, format!("Fig. 6, {}: R over eps", t.name()), grid(run, t, VictimKind::Original, "normalised"));
            }
        }
        "sensitivity" => {
            let mut kinds: Vec<(VictimKind, &'static str)> = Vec::new();
            for (i, r) in run.results.evaluations.iter().enumerate() {
                if r.eps.is_some() && !kinds.contains(&(r.victim, run.units(i))) {
                    kinds.push((r.victim, run.units(i)));
                }
            }
            for &t in &terrains {
                for &(v, u) in &kinds {
                    let who = match v {
                        VictimKind::Snapshot(n) => format!("the {n}-iteration snapshot"),
                        _ => "the committed victim".into(),
                    };
                    section(&mut out, format!("Sensitivity, {}, {who}, {u} units", t.name()), grid(run, t, v, u));
                }
            }
        }
        "maturity" => {
            for &t in &terrains {
                section(&mut out, format!("Victim maturity, {}", t.name()), maturity_table(run, t));
            }
        }
        _ => {}
    }
    if !run.results.training.is_empty() {
        section(&mut out, "Training curves: last rows".into(), training_table(run));
    }
    if !run.results.claims.is_empty() {
        section(&mut out, "The paper's claims on these numbers".into(), claims_list(run));
    }
    out
}

/// How each hash below is computed, and the commands that recompute them.
const HASH_HOW: &str = "\
How each hash is computed: a golden's is the sha256 of the snapshot's body \
(the file after its four-line `---` header, without the final newline), which \
is byte for byte the `manifest.ron` or `results.ron` a run writes, and what \
`repro run` prints as `manifest_sha256` and `results_sha256`; the manifest \
in turn holds `results_sha256`, the `plan_sha256` of the resolved spec, and \
every stage's key and the sha256 of each of its output files. An artifact's \
is the sha256 of the file's bytes, also in the `.sha256` file beside it, \
which the code checks before it loads the file. To recompute them all \
(GNU coreutils; the output is these lines):

    for f in golden/*.paper-committed.manifest.snap golden/*.paper-committed.results.snap; do
        printf '%s  %s\\n' \"$(tail -n +5 \"$f\" | head -c -1 | sha256sum | cut -d' ' -f1)\" \"$f\"
    done
    find assets -name '*.safetensors' | LC_ALL=C sort | xargs sha256sum

and `repro docs --check` compares every generated block of the documentation, \
these hashes included, with the files.
";

fn hashes_block(s: &Sources) -> String {
    let mut out = String::from(HASH_HOW);
    out.push_str("\nGoldens at the `paper-committed` scale:\n\n");
    let mut lines = String::new();
    for what in ["manifest", "results"] {
        for r in s.runs.iter().filter(|r| r.scale == HEADLINE_SCALE) {
            let h = if what == "manifest" { &r.manifest_sha256 } else { &r.results_sha256 };
            let _ = writeln!(lines, "    {h}  {}", r.file(what));
        }
    }
    out.push_str(&lines);
    let _ = write!(out, "\nThe {} committed artifacts:\n\n", s.artifacts.len());
    for (p, h) in &s.artifacts {
        let _ = writeln!(out, "    {h}  {p}");
    }
    out
}

fn goldens_block(s: &Sources) -> String {
    let mut out = header(&["spec", "scale", "stages", "manifest sha256", "results sha256"]);
    for r in &s.runs {
        out.push_str(&row(&[
            r.spec.clone(),
            r.scale.clone(),
            r.manifest.stages.len().to_string(),
            format!("`{}`", r.manifest_sha256),
            format!("`{}`", r.results_sha256),
        ]));
    }
    out
}

// ---------------------------------------------------------------- files

const BEGIN: &str = "<!-- repro docs: begin ";
const END: &str = "<!-- repro docs: end ";
const CLOSE: &str = " -->";

/// `text` with every block rewritten from `s`.
fn regenerate(path: &Path, text: &str, s: &Sources) -> Result<String> {
    let marker = |line: usize, why: String| DocsError::Marker { path: path.to_path_buf(), line, why };
    let mut out = String::with_capacity(text.len());
    let mut open: Option<(usize, String)> = None;
    for (i, line) in text.split_inclusive('\n').enumerate() {
        let bare = line.trim_end();
        if let Some(name) = bare.strip_prefix(BEGIN).and_then(|r| r.strip_suffix(CLOSE)) {
            if let Some((at, n)) = &open {
                return Err(marker(i + 1, format!("block {name} begins inside block {n} (begun on line {at})")));
            }
            let body = block(s, name).ok_or_else(|| marker(i + 1, format!("no block is called {name:?}")))?;
            out.push_str(line);
            out.push_str(&body);
            open = Some((i + 1, name.to_string()));
        } else if let Some(name) = bare.strip_prefix(END).and_then(|r| r.strip_suffix(CLOSE)) {
            match open.take() {
                Some((_, n)) if n == name => out.push_str(line),
                Some((at, n)) => return Err(marker(i + 1, format!("end of block {name}, where block {n} (line {at}) is open"))),
                None => return Err(marker(i + 1, format!("end of block {name}, which was not begun"))),
            }
        } else if open.is_none() {
            out.push_str(line);
        }
    }
    if let Some((at, n)) = open {
        return Err(marker(at, format!("block {n} has no end marker")));
    }
    Ok(out)
}

/// Every file of [`FILES`] under `root`, as written and as generated.
fn generated(root: &Path) -> Result<Vec<(PathBuf, String, String)>> {
    let s = load(root)?;
    let mut out = Vec::new();
    for f in FILES {
        let path = root.join(f);
        let text = fsio::read_text(&path, MAX_DOC_BYTES, "documentation file")?;
        let want = regenerate(&path, &text, &s)?;
        out.push((PathBuf::from(f), text, want));
    }
    Ok(out)
}

/// The first line where `found` differs from `want`.
fn first_difference(file: &Path, want: &str, found: &str) -> Option<Difference> {
    let (mut w, mut f) = (want.split('\n'), found.split('\n'));
    let mut line = 0;
    loop {
        line += 1;
        match (w.next(), f.next()) {
            (None, None) => return None,
            (a, b) if a == b => continue,
            (a, b) => {
                return Some(Difference {
                    file: file.to_path_buf(),
                    line,
                    want: a.unwrap_or("").to_string(),
                    found: b.unwrap_or("").to_string(),
                })
            }
        }
    }
}

/// The first line of the documentation under `root` that differs from what
/// [`write()`] would make of it; None when every block is as generated.
pub fn check(root: &Path) -> Result<Option<Difference>> {
    for (file, found, want) in generated(root)? {
        if let Some(d) = first_difference(&file, &want, &found) {
            return Ok(Some(d));
        }
    }
    Ok(None)
}

/// Rewrites every block of the documentation under `root`; returns the
/// files that changed.
pub fn write(root: &Path) -> Result<Vec<PathBuf>> {
    let mut changed = Vec::new();
    for (file, found, want) in generated(root)? {
        if found != want {
            crate::stage::write(&root.join(&file), want.as_bytes())?;
            changed.push(file);
        }
    }
    Ok(changed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_differing_line_is_named() {
        let d = first_difference(Path::new("x.md"), "a\nb\nc\n", "a\nB\nc\n").unwrap();
        assert_eq!((d.line, d.want.as_str(), d.found.as_str()), (2, "b", "B"));
        assert_eq!(first_difference(Path::new("x.md"), "a\n", "a\n"), None);
        assert_eq!(first_difference(Path::new("x.md"), "a\nb\n", "a\n").unwrap().line, 2);
    }

    #[test]
    fn the_claims_block_shows_the_pooled_verdict_with_each_seeds_beside_it() {
        let mut s = load(Path::new(env!("CARGO_MANIFEST_DIR"))).unwrap();
        let one = claims_block(&s);
        assert!(one.contains("one training seed (0)") && !one.contains("pooled"), "{one}");
        // Table2's headline golden given three chains: chain 0's claim again
        // as chains 1 and 2 and pooled, each with a verdict of its own.
        let run = s.runs.iter_mut().find(|r| r.spec == "table2" && r.scale == HEADLINE_SCALE).unwrap();
        let first = run.results.claims[0].clone();
        assert_eq!((first.chain, first.pooled, first.verdict), (0, 0, ClaimVerdict::False));
        for (chain, pooled, verdict) in [(1, 0, ClaimVerdict::Inconclusive), (2, 0, ClaimVerdict::True), (0, 3, ClaimVerdict::Inconclusive)]
        {
            run.results.claims.push(Claim { chain, pooled, verdict, ..first.clone() });
        }
        let three = claims_block(&s);
        let line = three.lines().find(|l| l.starts_with(&format!("| {} |", first.claim))).unwrap();
        assert!(line.contains("| **inconclusive** | seed 0: false, seed 1: inconclusive, seed 2: true |"), "{line}");
        assert!(line.contains("3 training seeds (0 to 2) pooled; R, V: two-level bootstrap"), "{line}");
    }

    #[test]
    fn text_outside_the_blocks_is_kept() {
        let s = Sources { runs: Vec::new(), artifacts: vec![("assets/a.safetensors".into(), "ab".repeat(32))] };
        let text = "before\n<!-- repro docs: begin goldens -->\nstale\n<!-- repro docs: end goldens -->\nafter\n";
        let out = regenerate(Path::new("x.md"), text, &s).unwrap();
        assert!(out.starts_with("before\n<!-- repro docs: begin goldens -->\n| spec |"), "{out}");
        assert!(out.ends_with("<!-- repro docs: end goldens -->\nafter\n"), "{out}");
        assert!(!out.contains("stale"));
        assert!(regenerate(Path::new("x.md"), "<!-- repro docs: begin nothing -->\n", &s).is_err());
        assert!(regenerate(Path::new("x.md"), "<!-- repro docs: begin goldens -->\n", &s).is_err());
    }
}
