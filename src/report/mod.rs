//! Tables (Markdown and LaTeX, the paper's numbers beside ours) and figures
//! (SVG and PNG through plotters) of a run, and the paper's claims tested on
//! its numbers. The paper's numbers are embedded from
//! `assets/paper-results.ron`, transcribed from the paper's Table 2 and text.

pub(crate) mod claims;
pub mod curves;
pub mod exact;
pub(crate) mod figures;
pub mod page;

use crate::artifacts::{
    eval_key, eval_name, read_summary, Claim, Comparison, Curve, EvalOutput, EvalRow, Quantity, StageInput, Statement, CURVE,
};
use crate::attack::{EpsUnits, Method};
use crate::eval::stats::{Bootstrap, Interval, StatsError};
use crate::eval::Measure;
use crate::nn::io::FileError;
use crate::spec::StageKind;
use crate::spec::{Plan, RenderKind, VictimKind};
use crate::terrain::TerrainKind;
use crate::train::defense::Control;
use figures::{Figure, Group, Panel, PanelKind, Series};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::Path;

/// The paper's results (Table 2 and its claims).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct PaperResults {
    /// Table 2's cells by terrain name, then attack name (`"flat"`, `"agmr"`).
    pub(crate) table2: BTreeMap<String, BTreeMap<String, PaperCell>>,
    /// The paper's claims in its words, in the order `claims::decide` tests them.
    pub(crate) claims: Vec<String>,
}

/// One cell of the paper's Table 2 (10 episodes, eps 0.125).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct PaperCell {
    /// Reward per step: (mean, std) over episodes.
    pub(crate) r: (f64, f64),
    /// Forward velocity (m/s): (mean, std) over episodes.
    pub(crate) v: (f64, f64),
    /// Episodes (of 10) that ended in a fall.
    pub(crate) f: u32,
}

/// The embedded transcription of the paper's numbers.
pub(crate) fn paper() -> PaperResults {
    ron::from_str(include_str!("../../assets/paper-results.ron")).expect("assets/paper-results.ron parses")
}

fn tex_escape(s: &str) -> String {
    s.replace('\\', "\\textbackslash{}").replace('_', "\\_").replace('&', "\\&").replace('%', "\\%").replace('#', "\\#")
}

/// A simple table written as Markdown, as LaTeX and on the HTML page.
pub(crate) struct Table {
    /// Its heading.
    pub(crate) title: String,
    /// Column names.
    pub(crate) header: Vec<String>,
    /// The cells, row by row.
    pub(crate) rows: Vec<Vec<String>>,
    /// Paragraphs under it (what the intervals are, the paper's numbers).
    pub(crate) notes: Vec<String>,
}

impl Table {
    fn md(&self) -> String {
        let mut s = format!("### {}\n\n| {} |\n|{}\n", self.title, self.header.join(" | "), "---|".repeat(self.header.len()));
        for r in &self.rows {
            let _ = writeln!(s, "| {} |", r.join(" | "));
        }
        for n in &self.notes {
            let _ = write!(s, "\n{n}\n");
        }
        s
    }
    fn tex(&self) -> String {
        let mut s = format!(
            "% {}\n\\begin{{tabular}}{{{}}}\n\\hline\n{} \\\\\n\\hline\n",
            tex_escape(&self.title),
            "l".repeat(self.header.len()),
            self.header.iter().map(|h| tex_escape(h)).collect::<Vec<_>>().join(" & ")
        );
        for r in &self.rows {
            let _ = writeln!(s, "{} \\\\", r.iter().map(|c| tex_escape(c)).collect::<Vec<_>>().join(" & "));
        }
        s.push_str("\\hline\n\\end{tabular}\n");
        for n in &self.notes {
            let _ = writeln!(s, "% {}", n.replace('\n', " "));
        }
        s
    }
}

fn pm(x: (f64, f64)) -> String {
    format!("{:.3} ± {:.3}", x.0, x.1)
}

/// `[lo, hi]` to 3 decimals.
fn ci(i: Interval) -> String {
    format!("[{:.3}, {:.3}]", i.lo, i.hi)
}

/// Mean ± std [95% interval].
fn pm_ci(x: (f64, f64), i: Interval) -> String {
    format!("{} {}", pm(x), ci(i))
}

/// The exact (Clopper-Pearson) 95% interval of `falls` in `episodes`, in
/// episodes (the proportion's interval times the episodes): what the
/// tables give beside F, and what `repro eval` prints beside the
/// bootstrap's interval of F, which puts 0 falls at [0, 0].
pub fn falls_exact(falls: usize, episodes: usize) -> Result<(f64, f64), exact::ExactError> {
    let (lo, hi) = exact::clopper_pearson(falls as u64, episodes as u64, 1.0 - claims::ALPHA)?;
    Ok((lo * episodes as f64, hi * episodes as f64))
}

/// [`falls_exact`] of an evaluation row.
fn falls_interval(r: &EvalRow) -> Result<Interval> {
    Ok(falls_exact(r.f, r.episodes)?.into())
}

/// A count of episodes: whole, or to one decimal.
fn episodes(x: f64) -> String {
    if x.fract() == 0.0 {
        format!("{x}")
    } else {
        format!("{x:.1}")
    }
}

/// Falls/episodes [exact 95% interval, in episodes].
pub(crate) fn falls_ci(r: &EvalRow) -> Result<String> {
    let i = falls_interval(r)?;
    Ok(format!("{}/{} [{}, {}]", r.f, r.episodes, episodes(i.lo), episodes(i.hi)))
}

/// The bootstrap every interval of `plan`'s run is drawn with.
fn bootstrap(plan: &Plan) -> Bootstrap {
    Bootstrap::new(&eval_key(plan.seed), plan.evaluate.resamples)
}

/// Why a render failed.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// Reading an input or writing an output file.
    #[error(transparent)]
    File(#[from] FileError),
    /// A bootstrap interval could not be drawn.
    #[error(transparent)]
    Stats(#[from] StatsError),
    /// An exact interval or test could not be computed.
    #[error(transparent)]
    Exact(#[from] exact::ExactError),
    /// Writing a config as RON for Table 1.
    #[error(transparent)]
    Ron(#[from] ron::Error),
    /// Reading back the RON of a config for Table 1.
    #[error(transparent)]
    RonValue(#[from] ron::error::SpannedError),
    /// An evaluation whose records the render needs is not among its inputs.
    #[error("the render does not read the stage {stage}")]
    NotRead {
        /// The missing stage's name.
        stage: String,
    },
    /// A figure without the evaluation it is drawn from; the message says which.
    #[error("{0}")]
    Needs(&'static str),
    /// A figure file whose name ends neither in .svg nor in .png.
    #[error("{}: a figure is written as .svg or .png", path.display())]
    FigureFormat {
        /// The file asked for.
        path: std::path::PathBuf,
    },
    /// A training log without a column asked for.
    #[error("{}: no column {column}", path.display())]
    NoColumn {
        /// The log.
        path: std::path::PathBuf,
        /// The column asked for.
        column: String,
    },
    /// A training log's column with no finite number to draw.
    #[error("{}: column {column} has no finite value in its {rows} rows: nothing to draw", path.display())]
    NoValues {
        /// The log.
        path: std::path::PathBuf,
        /// The column asked for.
        column: String,
        /// Its rows (0 for a log that is only its header).
        rows: usize,
    },
    /// Drawing or writing a figure; `what` is "drawing" or "writing".
    #[error("{what} {}: {detail}", path.display())]
    Figure {
        /// "drawing" or "writing".
        what: &'static str,
        /// The figure file (SVG or PNG).
        path: std::path::PathBuf,
        /// The plotting backend's error.
        detail: String,
    },
    /// The HTML page's template failed to render.
    #[error("rendering the HTML page: {0}")]
    Page(String),
    /// The page's file exists and is not a page `repro report` wrote.
    #[error("{}: exists and is not a page repro report wrote; not replaced (remove it, or give another --out)", path.display())]
    NotAPage {
        /// The file named by --out.
        path: std::path::PathBuf,
    },
}

type Result<T, E = ReportError> = std::result::Result<T, E>;

/// The evaluations of training chain `k` (`crate::spec::Chains`): its own,
/// and those it shares with its victim's chain (its victim under the attacks
/// no chain trained), each once.
pub(crate) fn of_chain(plan: &Plan, evals: Vec<EvalOutput>, k: u32) -> Vec<EvalOutput> {
    evals
        .into_iter()
        .filter(|e| {
            let r = &e.row;
            let shared = r.victim == VictimKind::Original && !r.attack.is_learned();
            r.chain == if shared { plan.victim_of(r.terrain, k) } else { k }
        })
        .collect()
}

/// The note under every table with intervals; `falls` when it has an F column.
fn ci_note(plan: &Plan, falls: bool) -> String {
    let f = if falls { "; F: falls/episodes [exact Clopper-Pearson 95% interval, in episodes]" } else { "" };
    format!(
        "Ours: R and V as mean ± population std over episodes [95% percentile bootstrap over episodes, {} resamples, the same resampled episodes in every row]{f}; the paper reports 10 episodes without intervals.",
        plan.evaluate.resamples
    )
}

/// The tables and the figure of render `kind` from its input stages
/// `inputs` (graph order), with the table of the paper's claim it tests
/// when `claims`. It reads only the inputs' stored files.
pub(crate) fn contents(kind: RenderKind, plan: &Plan, inputs: &[StageInput], claims: bool) -> Result<(Vec<Table>, Option<Figure>)> {
    let all: Vec<EvalOutput> =
        inputs.iter().filter(|i| i.kind == StageKind::Evaluate).map(|i| read_summary(&i.dir)).collect::<Result<_, _>>()?;
    // The tables and figures are chain 0's, as the paper's are of its one
    // training; every chain's numbers are in results.ron.
    let evals = of_chain(plan, all, 0);
    let (tables, figure) = match kind {
        RenderKind::Table1 => (vec![table1(plan)?], None),
        RenderKind::Table2 => (table2(plan, &evals)?, None),
        RenderKind::Fig1 => fig1(plan, inputs, &evals)?,
        RenderKind::Fig3 => fig3(plan, inputs)?,
        RenderKind::Fig4 => fig4(plan, inputs, &evals)?,
        RenderKind::Fig5 => fig5(plan, &evals)?,
        RenderKind::Fig6 => fig6(plan, &evals),
        RenderKind::Sensitivity => sensitivity(plan, &evals)?,
    };
    match tested_claim(kind) {
        Some(which) if claims => Ok((claim_tables(plan, &evals, which, tables)?, figure)),
        _ => Ok((tables, figure)),
    }
}

/// The paper's claim (its index in `paper().claims`) render `kind` tests.
fn tested_claim(kind: RenderKind) -> Option<usize> {
    match kind {
        RenderKind::Table2 => Some(0),
        RenderKind::Fig5 => Some(1),
        RenderKind::Fig6 => Some(2),
        _ => None,
    }
}

/// Renders `kind` from its input stages `inputs` (graph order) into `dir`;
/// returns the files written.
pub(crate) fn render(kind: RenderKind, plan: &Plan, inputs: &[StageInput], dir: &Path) -> Result<Vec<String>> {
    let (tables, figure) = contents(kind, plan, inputs, true)?;
    let name = kind.name();
    let mut files = Vec::new();
    let md: String = tables.iter().map(|t| t.md()).collect::<Vec<_>>().join("\n");
    let tex: String = tables.iter().map(|t| t.tex()).collect::<Vec<_>>().join("\n");
    crate::nn::io::write_atomic(&dir.join(format!("{name}.md")), md.as_bytes())?;
    crate::nn::io::write_atomic(&dir.join(format!("{name}.tex")), tex.as_bytes())?;
    files.push(format!("{name}.md"));
    files.push(format!("{name}.tex"));
    if let Some(fig) = figure {
        figures::write_svg(&fig, &dir.join(format!("{name}.svg")))?;
        figures::write_png(&fig, &dir.join(format!("{name}.png")))?;
        files.push(format!("{name}.svg"));
        files.push(format!("{name}.png"));
    }
    Ok(files)
}

/// Flattens a serialisable config into (dotted field, value) rows.
fn flatten(prefix: &str, v: &ron::Value, out: &mut Vec<(String, String)>) {
    match v {
        ron::Value::Map(m) => {
            for (k, x) in m.iter() {
                let key = match k {
                    ron::Value::String(s) => s.clone(),
                    other => ron::to_string(other).unwrap_or_default(),
                };
                let p = if prefix.is_empty() { key } else { format!("{prefix}.{key}") };
                flatten(&p, x, out);
            }
        }
        other => {
            let s = ron::to_string(other).unwrap_or_default();
            out.push((prefix.to_string(), s));
        }
    }
}

fn config_rows<T: serde::Serialize>(prefix: &str, v: &T) -> Result<Vec<(String, String)>> {
    let text = ron::to_string(v)?;
    let value: ron::Value = ron::from_str(&text)?;
    let mut out = Vec::new();
    flatten(prefix, &value, &mut out);
    // A unit variant (`beta: Paper`, `victims: [Original]`) reads back from
    // RON text as `()`; serde_json writes its name at the same path.
    let json = serde_json::to_value(v).ok();
    for (path, shown) in out.iter_mut().filter(|(_, s)| s.contains("()")) {
        let field = path.strip_prefix(prefix).unwrap_or(path).trim_start_matches('.');
        let at = json.as_ref().and_then(|j| field.split('.').try_fold(j, |j, k| j.get(k)));
        if let Some(named) = at.and_then(|j| serde_json::to_string(j).ok()) {
            *shown = named.replace('"', "");
        }
    }
    Ok(out)
}

/// The paper's Table 1 values, by our field name.
fn paper_hyper(field: &str) -> &'static str {
    match field {
        "victim.ppo.hidden" => "2 x 128 FC (policy and value)",
        "victim.ppo.clip" => "0.2",
        "victim.ppo.gamma" => "0.998",
        "victim.ppo.lambda" => "0.95",
        "victim.ppo.lr" => "5e-4 (initial)",
        "adversary.ppo.hidden" => "3 x 64 FC (policy and value)",
        "adversary.ppo.lr" => "3e-4",
        "adversary.ppo.lambda" => "1 (text)",
        "adversary.iterations" => "2e3 (text: steps)",
        "defense.iterations" => "2e2 (text: steps)",
        "defense.lr" => "3e-4 (text)",
        "attack.eps" => "0.125 (text)",
        "evaluate.episodes" => "10 (text)",
        "evaluate.resamples" => "(no intervals)",
        _ => "",
    }
}

fn table1(plan: &Plan) -> Result<Table> {
    let mut rows = Vec::new();
    let mut push = |rs: Vec<(String, String)>| {
        for (k, v) in rs {
            rows.push(vec![k.clone(), v, paper_hyper(&k).to_string()]);
        }
    };
    push(config_rows("victim", &plan.victim)?);
    push(config_rows("adversary", &plan.adversary)?);
    push(config_rows("defense", &plan.defense)?);
    push(config_rows("attack", &plan.attack)?);
    push(config_rows("evaluate", &plan.evaluate)?);
    push(vec![("seed".into(), plan.seed.to_string())]);
    Ok(Table {
        title: format!("Table 1: hyper-parameters ({} scale)", plan.scale),
        header: vec!["parameter".into(), "ours".into(), "paper".into()],
        rows,
        notes: vec![format!("Rendered from the plan every stage of this spec runs with (scale {}: {}).", plan.scale, plan.scale_about)],
    })
}

fn first_eps(plan: &Plan) -> Option<f32> {
    plan.evaluate.eps.first().copied()
}

/// The evaluation of `attack` at `eps` in normalised units (the paper's elements).
fn find(evals: &[EvalOutput], t: TerrainKind, v: VictimKind, attack: Method, eps: Option<f32>) -> Option<&EvalOutput> {
    find_in(evals, t, v, attack, eps, &EpsUnits::Normalised)
}

/// The evaluation of `attack` at `eps` measured in `units` ("none" has no budget).
fn find_in<'a>(
    evals: &'a [EvalOutput],
    t: TerrainKind,
    v: VictimKind,
    attack: Method,
    eps: Option<f32>,
    units: &EpsUnits,
) -> Option<&'a EvalOutput> {
    evals.iter().find(|e| {
        e.row.terrain == t
            && e.row.victim == v
            && e.row.attack == attack
            && (!attack.is_attack() || (e.row.eps == eps && e.units == *units))
    })
}

fn units_name(u: &EpsUnits) -> &'static str {
    match u {
        EpsUnits::Normalised => "normalised units",
        EpsUnits::Raw => "raw units",
        EpsUnits::PerDim(_) => "per-dimension raw budgets",
    }
}

/// The sensitivity study: per terrain and budget unit, R and falls of every
/// attack over the eps grid (with intervals), and the attacks' diagnostics.
fn sensitivity(plan: &Plan, evals: &[EvalOutput]) -> Result<(Vec<Table>, Option<Figure>)> {
    let mut tables = Vec::new();
    let mut panels = Vec::new();
    let attacks: Vec<Method> = plan.evaluate.attacks.iter().copied().filter(|a| a.is_attack()).collect();
    let grid = &plan.evaluate.eps;
    let (lo, hi) = (grid[0] as f64, *grid.last().unwrap() as f64);
    for &t in &plan.terrains {
        let base = find(evals, t, VictimKind::Original, Method::None, None);
        for u in &plan.evaluate.units {
            let at = |a: Method, eps: f32| find_in(evals, t, VictimKind::Original, a, Some(eps), u);
            let (attacks, left): (Vec<Method>, Vec<Method>) = attacks.iter().partition(|&&a| plan.evaluates(t, a, u));
            let mut rows = Vec::new();
            let mut diag = Vec::new();
            for &eps in grid {
                let mut row = vec![format!("{eps}")];
                let mut drow = vec![format!("{eps}")];
                for &a in &attacks {
                    let e = at(a, eps);
                    row.push(match e {
                        Some(e) => format!("{} / {}", pm_ci(e.row.r, e.row.ci.r), falls_ci(&e.row)?),
                        None => String::new(),
                    });
                    drow.push(
                        e.and_then(|e| e.diagnostics)
                            .map(|d| format!("{:.2} / {:.3}", d.sign_agreement, d.action_shift_rms))
                            .unwrap_or_default(),
                    );
                }
                rows.push(row);
                diag.push(drow);
            }
            let mut header = vec!["eps".to_string()];
            header.extend(attacks.iter().map(|a| format!("R / F {}", a.label())));
            let mut notes = vec![ci_note(plan, true)];
            if !left.is_empty() {
                let labels: Vec<&str> = left.iter().map(|a| a.label()).collect();
                let on: Vec<&str> = plan.learned_terrains.iter().flatten().map(|t| t.name()).collect();
                notes.push(format!(
                    "Not evaluated on {}, where this scale trains none of the networks they need (it trains them on {} alone): {}.",
                    t.name(),
                    on.join(", "),
                    labels.join(", ")
                ));
            }
            if let Some(b) = base {
                notes.insert(0, format!("No attack: R {} / F {}.", pm_ci(b.row.r, b.row.ci.r), falls_ci(&b.row)?));
            }
            tables.push(Table {
                title: format!("Sensitivity, {}, eps in {} ({} scale)", t.name(), units_name(u), plan.scale),
                header: header.clone(),
                rows,
                notes,
            });
            if plan.evaluate.diagnostics {
                header[1..].iter_mut().zip(&attacks).for_each(|(h, a)| *h = format!("agree / shift {}", a.label()));
                tables.push(Table {
                    title: format!("Attack diagnostics, {}, eps in {} ({} scale)", t.name(), units_name(u), plan.scale),
                    header,
                    rows: diag,
                    notes: vec!["agree: share of the elements perturbed by two independent draws of the attack whose signs agree; shift: RMS of (mu(s') - mu(s)) / std over steps and action dimensions.".into()],
                });
            }
            let mut r_series = Vec::new();
            let mut f_series = Vec::new();
            for &a in &attacks {
                let found: Vec<(f32, &EvalOutput)> = grid.iter().filter_map(|&eps| at(a, eps).map(|e| (eps, e))).collect();
                r_series.push(Series {
                    label: a.label().into(),
                    points: found.iter().map(|(eps, e)| (*eps as f64, e.row.r.0)).collect(),
                    errors: found.iter().map(|(_, e)| (e.row.ci.r.lo, e.row.ci.r.hi)).collect(),
                });
                f_series.push(Series {
                    label: a.label().into(),
                    points: found.iter().map(|(eps, e)| (*eps as f64, e.row.f as f64)).collect(),
                    errors: found.iter().map(|(_, e)| falls_interval(&e.row).map(|i| (i.lo, i.hi))).collect::<Result<_>>()?,
                });
            }
            if let Some(b) = base {
                r_series.push(Series {
                    label: "No attack".into(),
                    points: vec![(lo, b.row.r.0), (hi, b.row.r.0)],
                    errors: vec![(b.row.ci.r.lo, b.row.ci.r.hi); 2],
                });
            }
            let title = format!("{}, {}", t.name(), units_name(u));
            panels.push(Panel {
                title: title.clone(),
                x_label: "eps".into(),
                y_label: "reward per step (95% interval)".into(),
                kind: PanelKind::Lines(r_series),
            });
            panels.push(Panel {
                title,
                x_label: "eps".into(),
                y_label: format!("falls of {} episodes (95% interval)", plan.evaluate.episodes),
                kind: PanelKind::Lines(f_series),
            });
        }
    }
    if let Some(m) = &plan.evaluate.maturity {
        let (t2, p2) = maturity(plan, m, evals);
        tables.extend(t2);
        panels.extend(p2);
    }
    let cols = (2 * plan.evaluate.units.len()).max(1);
    Ok((tables, Some(Figure { title: "Attack strength over the budget, per terrain and unit".into(), cols, panels })))
}

/// Attack strength against victim maturity: the reward drop R(no attack) -
/// R(attack) of each snapshot (and of the final victim where its grid has
/// the budget), per terrain, unit and budget.
fn maturity(plan: &Plan, m: &crate::spec::Maturity, evals: &[EvalOutput]) -> (Vec<Table>, Vec<Panel>) {
    let (mut tables, mut panels) = (Vec::new(), Vec::new());
    let attacks: Vec<Method> = plan.evaluate.attacks.iter().copied().filter(|&a| a.is_attack() && a != Method::Agmr).collect();
    for &t in &plan.terrains {
        let mut iters: Vec<u64> = m.victims.iter().filter(|v| v.terrain == t).map(|v| v.iteration).collect();
        iters.sort_unstable();
        if iters.is_empty() {
            continue;
        }
        let mut victims: Vec<(String, VictimKind)> = iters.iter().map(|&i| (format!("{i}"), VictimKind::Snapshot(i))).collect();
        victims.push(("original".into(), VictimKind::Original));
        for u in &plan.evaluate.units {
            for &eps in &m.eps {
                let drop = |a: Method, v: VictimKind| -> Option<(f64, &EvalOutput)> {
                    let base = find(evals, t, v, Method::None, None)?;
                    let e = find_in(evals, t, v, a, Some(eps), u)?;
                    Some((base.row.r.0 - e.row.r.0, e))
                };
                let mut rows = Vec::new();
                let mut cells = Vec::new();
                for &a in &attacks {
                    let mut row = vec![a.label().to_string()];
                    let mut crow = Vec::new();
                    for (_, v) in &victims {
                        let d = drop(a, *v);
                        row.push(
                            d.map(|(d, e)| format!("{d:.3} (R {}, F {}/{})", pm(e.row.r), e.row.f, e.row.episodes)).unwrap_or_default(),
                        );
                        crow.push(d.map_or(f64::NAN, |(d, _)| d));
                    }
                    rows.push(row);
                    cells.push(crow);
                }
                let mut header = vec!["attack".to_string()];
                header.extend(victims.iter().map(|(n, v)| {
                    let clean = find(evals, t, *v, Method::None, None).map(|b| format!(" (R {:.3})", b.row.r.0)).unwrap_or_default();
                    format!("{n}{clean}")
                }));
                let title = format!("{}, eps {eps} in {}", t.name(), units_name(u));
                tables.push(Table {
                    title: format!("Reward drop against victim maturity (training iterations), {title} ({} scale)", plan.scale),
                    header,
                    rows,
                    notes: vec![
                        "R(no attack) - R(attack) of the same victim; the clean R of each victim in its column's header.".into(),
                        ci_note(plan, false),
                    ],
                });
                panels.push(Panel {
                    title: format!("reward drop by maturity, {title}"),
                    x_label: "training iterations".into(),
                    y_label: String::new(),
                    kind: PanelKind::Heatmap {
                        cells,
                        row_labels: attacks.iter().map(|a| a.label().to_string()).collect(),
                        col_labels: victims.iter().map(|(n, _)| n.clone()).collect(),
                        colour: "reward drop".into(),
                    },
                });
            }
        }
    }
    (tables, panels)
}

/// `tables` and, after them, the table of the paper's claim `which` (its
/// index in `paper().claims`) where the evaluations can test it.
fn claim_tables(plan: &Plan, evals: &[EvalOutput], which: usize, mut tables: Vec<Table>) -> Result<Vec<Table>> {
    let text = &paper().claims[which];
    tables.extend(claims::decide(plan, &[evals])?.iter().filter(|c| &c.claim == text).map(|c| claim_table(plan, c)));
    Ok(tables)
}

/// A side of a comparison as in the tables: an attack's label, or a victim.
fn side(name: &str) -> String {
    Method::parse(name).map(|m| m.label().to_string()).unwrap_or_else(|_| name.to_string())
}

/// A p-value to 3 decimals, or to 2 significant digits below 0.001.
pub(crate) fn p_value(p: f64) -> String {
    if p < 0.001 {
        format!("{p:.1e}")
    } else {
        format!("{p:.3}")
    }
}

/// One comparison as a row of its claim's table: terrain, eps, what is
/// compared and claimed, a - b [interval], p, p (Holm), verdict.
pub(crate) fn comparison_row(x: &Comparison) -> Vec<String> {
    let (a, b) = (side(&x.a), side(&x.b));
    let what = match x.quantity {
        Quantity::R => format!("R({a}) - R({b})"),
        Quantity::V => format!("V({a}) - V({b})"),
        Quantity::F => format!("F({a}) - F({b})"),
        Quantity::Drop(m) => format!("drop({a}) - drop({b}) under {}", m.label()),
    };
    let claimed = match x.statement {
        Statement::Lower => "< 0",
        Statement::AtLeast => ">= 0",
    };
    let estimate = match x.discordant {
        Some((p, q)) => format!("{} [{}, {}] falls; discordant {p} : {q}", x.estimate, episodes(x.interval.lo), episodes(x.interval.hi)),
        None => format!("{:.3} {}", x.estimate, ci(x.interval)),
    };
    vec![
        x.terrain.name().to_string(),
        x.eps.map(|e| e.to_string()).unwrap_or_default(),
        format!("{what} {claimed}"),
        estimate,
        p_value(x.p),
        p_value(x.p_holm),
        x.verdict.name().to_string(),
    ]
}

/// Which training chains decided claim `c`, as a title adds it: nothing for
/// chain 0 alone (the paper's one training).
pub(crate) fn chains_of(c: &Claim) -> String {
    match (c.pooled, c.chain) {
        (0, 0) => String::new(),
        (0, _) => format!(", training chain {}", chain_label(c)),
        _ => format!(", training chains {}", chain_label(c)),
    }
}

/// The training chains that decided claim `c`: "1", or "0-2 pooled".
pub(crate) fn chain_label(c: &Claim) -> String {
    match c.pooled {
        0 => c.chain.to_string(),
        n => format!("0-{} pooled", n - 1),
    }
}

/// One claim's comparisons, one row each, from its `results.ron` entry.
pub(crate) fn claim_table(plan: &Plan, c: &Claim) -> Table {
    let rows = c.comparisons.iter().map(comparison_row).collect();
    let m = &plan.evaluate.margins;
    Table {
        title: format!("Claim: {} ({} scale{}): {}", c.claim, plan.scale, chains_of(c), c.verdict.name()),
        header: ["terrain", "eps", "comparison", "a - b [95% interval]", "p", "p (Holm)", "verdict"].map(String::from).to_vec(),
        rows,
        notes: vec![
            format!("{}.", c.detail),
            format!(
                "R, V and drops: mean difference over the same episodes [95% paired percentile bootstrap over episodes, {} resamples], p twice the smaller share of resampled differences beyond 0. F: difference of fall counts [exact 95% interval given the discordant episodes, those where only a or only b fell], p the exact two-sided McNemar test on them.",
                plan.evaluate.resamples.max(claims::TEST_RESAMPLES)
            ),
            format!(
                "p (Holm): Holm's step-down within the claim. Margins: R {}, V {} m/s, F {} of the episodes. equivalent: the interval within the margin; holds / refuted: p (Holm) < 0.05 and the interval beyond the margin on the claimed / other side; else inconclusive. The claim is false if one comparison is refuted, true if all hold (or tie in F) on all three terrains.",
                m.r, m.v, m.f
            ),
        ],
    }
}

fn table2(plan: &Plan, evals: &[EvalOutput]) -> Result<Vec<Table>> {
    let paper = paper();
    let eps = first_eps(plan);
    let mut out = Vec::new();
    for &t in &plan.terrains {
        let mut rows = Vec::new();
        for &a in &plan.evaluate.attacks {
            let Some(e) = find(evals, t, VictimKind::Original, a, eps) else { continue };
            let p = paper.table2.get(t.name()).and_then(|m| m.get(a.name()));
            rows.push(vec![
                a.label().to_string(),
                pm_ci(e.row.r, e.row.ci.r),
                p.map(|p| pm(p.r)).unwrap_or_default(),
                pm_ci(e.row.v, e.row.ci.v),
                p.map(|p| pm(p.v)).unwrap_or_default(),
                falls_ci(&e.row)?,
                p.map(|p| format!("{}/10", p.f)).unwrap_or_default(),
                norms(&e.row.realised),
            ]);
        }
        out.push(Table {
            title: format!(
                "Table 2, {}: R, V, F at eps {} ({} scale, {} episodes)",
                t.name(),
                eps.unwrap_or(0.0),
                plan.scale,
                plan.evaluate.episodes
            ),
            header: ["method", "R ours", "R paper", "V ours", "V paper", "F ours", "F paper", "eta ours"].map(String::from).to_vec(),
            rows,
            notes: vec![ci_note(plan, true), NORMS_NOTE.into()],
        });
    }
    Ok(out)
}

/// What the `eta ours` column of Table 2 holds.
const NORMS_NOTE: &str = "eta ours: the perturbation each attacked step applied, as L-inf mean / max, L2 mean / max (in the budget's units: \
the victim's normalised observation), the share of the 34 dimensions moved, and the L-inf mean in raw observation units (the same unit for every victim).";

/// One evaluation's realised perturbation, as the `eta ours` column writes it.
fn norms(r: &crate::eval::Realised) -> String {
    if r.steps == 0 {
        return "-".into();
    }
    format!(
        "Linf {:.3} / {:.3}, L2 {:.3} / {:.3}, {:.0}% moved, raw Linf {:.3}",
        r.linf_mean,
        r.linf_max,
        r.l2_mean,
        r.l2_max,
        100.0 * r.moved_frac,
        r.raw_linf_mean
    )
}

/// The records.csv of an evaluation, as columns.
fn read_records(inputs: &[StageInput], e: &EvalOutput) -> Result<Curve> {
    let name = eval_name(e.row.terrain, e.row.victim, e.row.attack, e.row.eps, &e.units);
    let input = inputs.iter().find(|i| i.name == name).ok_or_else(|| ReportError::NotRead { stage: name.clone() })?;
    Ok(Curve::read(&input.dir.join("records.csv"))?)
}

fn fig1(plan: &Plan, inputs: &[StageInput], evals: &[EvalOutput]) -> Result<(Vec<Table>, Option<Figure>)> {
    let t = plan.terrains[0];
    let e = find(evals, t, VictimKind::Original, Method::Agmr, first_eps(plan))
        .ok_or(ReportError::Needs("fig1 needs an AGMR evaluation of the original victim"))?;
    let rec = read_records(inputs, e)?;
    let episode = rec.column("episode").unwrap_or_default();
    let n = episode.iter().filter(|&&k| k == 0.0).count();
    // |eta| per dimension over the steps of episode 0, in bins of at most 100 columns.
    let bins = n.clamp(1, 100);
    let eps = e.row.eps.unwrap_or(1.0) as f64;
    let mut cells = vec![vec![0f64; bins]; crate::env::OBS_DIM];
    let mut counts = vec![0usize; bins];
    let mut mean_eta = vec![0f64; crate::env::OBS_DIM];
    let mut mask_freq = vec![0f64; crate::env::OBS_DIM];
    let all_rows = episode.len().max(1) as f64;
    for (j, name) in crate::env::OBS_NAMES.iter().enumerate() {
        let eta = rec.column(&format!("eta_{name}")).unwrap_or_default();
        let mask = rec.column(&format!("mask_{name}")).unwrap_or_default();
        let mut k = 0usize; // index of the row within episode 0
        for (i, &x) in eta.iter().enumerate() {
            mean_eta[j] += x / all_rows;
            if mask.get(i) == Some(&1.0) {
                mask_freq[j] += 1.0 / all_rows;
            }
            if episode[i] == 0.0 {
                let b = ((k * bins) / n.max(1)).min(bins - 1);
                k += 1;
                cells[j][b] += x / eps;
                if j == 0 {
                    counts[b] += 1;
                }
            }
        }
    }
    for row in cells.iter_mut() {
        for (b, c) in row.iter_mut().enumerate() {
            *c /= counts[b].max(1) as f64;
        }
    }
    let rows = crate::env::OBS_NAMES
        .iter()
        .enumerate()
        .map(|(j, name)| {
            vec![name.to_string(), format!("{:.4}", mean_eta[j]), format!("{:.4}", mean_eta[j] / eps), format!("{:.3}", mask_freq[j])]
        })
        .collect();
    let table = Table {
        title: format!("Fig. 1: AGMR |eta| per state dimension ({}, eps {}, {} scale)", t.name(), eps, plan.scale),
        header: ["dimension", "mean |eta|", "mean |eta| / eps", "mask frequency"].map(String::from).to_vec(),
        rows,
        notes: vec!["The paper gives no numbers for Fig. 1 (a heatmap of perturbation magnitudes across state dimensions).".into()],
    };
    let fig = Figure {
        title: "AGMR |eta| / eps per state dimension".into(),
        cols: 1,
        panels: vec![Panel {
            title: format!("{}, eps {}", t.name(), eps),
            x_label: format!("control step (binned, {} steps)", n),
            y_label: "state dimension".into(),
            kind: PanelKind::Heatmap {
                cells,
                row_labels: crate::env::OBS_NAMES.iter().map(|s| s.to_string()).collect(),
                col_labels: Vec::new(),
                colour: "|eta|/eps".into(),
            },
        }],
    };
    Ok((vec![table], Some(fig)))
}

fn fig3(plan: &Plan, inputs: &[StageInput]) -> Result<(Vec<Table>, Option<Figure>)> {
    let mut panels = Vec::new();
    let mut rows = Vec::new();
    for (kind, title) in [(StageKind::TrainVictim, "victim"), (StageKind::TrainAdversary, "AGMR adversary")] {
        let mut series = Vec::new();
        let mut ylabel = String::from("reward per step");
        for r in inputs.iter().filter(|r| r.kind == kind) {
            let c = Curve::read(&r.dir.join(CURVE))?;
            // The victim's reward per step; the adversary's own reward.
            let col = ["reward_per_step", "adv_reward_per_step"]
                .iter()
                .find(|n| c.columns.iter().any(|x| x == *n))
                .map(|n| n.to_string())
                .unwrap_or_else(|| c.columns.get(1).cloned().unwrap_or_default());
            ylabel = col.clone();
            let ys = c.column(&col).unwrap_or_default();
            let pts: Vec<(f64, f64)> = ys.iter().enumerate().map(|(i, &y)| ((i + 1) as f64, y)).collect();
            if let Some(&(_, y)) = pts.last() {
                rows.push(vec![r.name.clone(), col.clone(), pts.len().to_string(), format!("{y:.4}")]);
            }
            series.push(Series::line(r.name.trim_start_matches("train-"), pts));
        }
        if !series.is_empty() {
            panels.push(Panel {
                title: format!("{title} training"),
                x_label: "iteration".into(),
                y_label: ylabel,
                kind: PanelKind::Lines(series),
            });
        }
    }
    let table = Table {
        title: format!("Fig. 3: training curves ({} scale)", plan.scale),
        header: ["stage", "column", "iterations", "last value"].map(String::from).to_vec(),
        rows,
        notes: vec!["The paper shows the curves without numbers.".into()],
    };
    let cols = panels.len().max(1);
    Ok((vec![table], Some(Figure { title: "Training trajectories".into(), cols, panels })))
}

fn fig4(plan: &Plan, inputs: &[StageInput], evals: &[EvalOutput]) -> Result<(Vec<Table>, Option<Figure>)> {
    let t = plan.terrains[0];
    let eps = first_eps(plan);
    let mut height = Vec::new();
    let mut fl = Vec::new();
    let mut fr = Vec::new();
    let mut rows = Vec::new();
    for &a in &plan.evaluate.attacks {
        let Some(e) = find(evals, t, VictimKind::Original, a, eps) else { continue };
        let rec = read_records(inputs, e)?;
        let ep = rec.column("episode").unwrap_or_default();
        let pick = |c: &str| -> Vec<(f64, f64)> {
            let v = rec.column(c).unwrap_or_default();
            let mut k = 0;
            v.iter()
                .zip(&ep)
                .filter(|(_, &e)| e == 0.0)
                .map(|(&y, _)| {
                    k += 1;
                    (k as f64 * plan.victim.env.dt as f64 * plan.victim.env.substeps as f64, y)
                })
                .collect()
        };
        let (h, l, r) = (pick("base_height"), pick("calf_fl"), pick("calf_fr"));
        let std = |p: &[(f64, f64)]| crate::eval::mean_std(&p.iter().map(|x| x.1).collect::<Vec<_>>());
        let label = a.label().to_string();
        rows.push(vec![
            label.clone(),
            h.len().to_string(),
            if e.per_episode.first().is_some_and(|x| x.fell) { "yes".into() } else { "no".into() },
            pm(std(&h)),
            format!("{:.3}", std(&l).1),
            format!("{:.3}", std(&r).1),
        ]);
        height.push(Series::line(label.clone(), h));
        fl.push(Series::line(label.clone(), l));
        fr.push(Series::line(label, r));
    }
    let table = Table {
        title: format!("Fig. 4: gait of episode 0 ({}, eps {}, {} scale)", t.name(), eps.unwrap_or(0.0), plan.scale),
        header: ["method", "steps", "fell", "base height (m)", "std FL calf speed", "std FR calf speed"].map(String::from).to_vec(),
        rows,
        notes: vec![
            "Paper (text): smooth periodic gait without attack, mild disruption under DI2-FGSM, oscillation and a fall under AGMR.".into(),
        ],
    };
    let mk = |title: &str, y: &str, s: Vec<Series>| Panel {
        title: title.into(),
        x_label: "time (s)".into(),
        y_label: y.into(),
        kind: PanelKind::Lines(s),
    };
    let fig = Figure {
        title: format!("Gait under attack ({})", t.name()),
        cols: 1,
        panels: vec![
            mk("body height", "m", height),
            mk("FL calf (LF knee) speed", "rad/s", fl),
            mk("FR calf (RF knee) speed", "rad/s", fr),
        ],
    };
    Ok((vec![table], Some(fig)))
}

/// Fig. 5's reward drops R(no attack) - R(attack) of victim `v` on `t`, per
/// attack, with their paired 95% intervals (the same episodes).
fn drops(plan: &Plan, evals: &[EvalOutput], t: TerrainKind, v: VictimKind) -> Result<Vec<(Method, f64, Interval)>, StatsError> {
    let eps = first_eps(plan);
    let Some(base) = find(evals, t, v, Method::None, None) else { return Ok(vec![]) };
    let b = bootstrap(plan);
    let r = |e: &EvalOutput| Measure::R.column(&e.per_episode);
    plan.evaluate
        .attacks
        .iter()
        .filter(|a| a.is_attack())
        .filter_map(|&a| find(evals, t, v, a, eps))
        .map(|e| Ok((e.row.attack, base.row.r.0 - e.row.r.0, b.paired(&r(base), &r(e))?)))
        .collect()
}

/// Fig. 5's victims: every evaluated victim but maturity snapshots, in the
/// spec's order, with its table header and its legend name.
fn fig5_victims(plan: &Plan) -> Vec<(VictimKind, &'static str, &'static str)> {
    let labels = |v: VictimKind| match v {
        VictimKind::Original => Some(("original", "original")),
        VictimKind::Defended => Some(("AGMR-defended", "defended")),
        VictimKind::Control(Control::Clean) => Some(("clean fine-tune (control)", "clean control")),
        VictimKind::Control(Control::Random) => Some(("random fine-tune (control)", "random control")),
        VictimKind::Snapshot(_) => None,
    };
    plan.evaluate.victims.iter().filter_map(|&v| labels(v).map(|(h, l)| (v, h, l))).collect()
}

fn fig5(plan: &Plan, evals: &[EvalOutput]) -> Result<(Vec<Table>, Option<Figure>)> {
    let mut tables = Vec::new();
    let mut panels = Vec::new();
    let victims = fig5_victims(plan);
    let mut header = vec!["method".to_string()];
    header.extend(victims.iter().map(|(_, h, _)| h.to_string()));
    let eps = first_eps(plan);
    let controls = victims.iter().any(|(v, ..)| matches!(v, VictimKind::Control(_)));
    for &t in &plan.terrains {
        let all: Vec<Vec<(Method, f64, Interval)>> = victims.iter().map(|&(v, ..)| drops(plan, evals, t, v)).collect::<Result<_, _>>()?;
        // The rows are the first victim's attacks (the spec lists the original first).
        let Some(o) = all.first() else { continue };
        let cell =
            |d: &[(Method, f64, Interval)], a: Method| d.iter().find(|(b, ..)| *b == a).map(|(_, y, j)| format!("{y:.3} {}", ci(*j)));
        let rows = o
            .iter()
            .map(|&(a, ..)| std::iter::once(a.label().to_string()).chain(all.iter().map(|d| cell(d, a).unwrap_or_default())).collect())
            .collect();
        tables.push(Table {
            title: format!("Fig. 5, {}: reward drop R(no attack) - R(attack) ({} scale)", t.name(), plan.scale),
            header: header.clone(),
            rows,
            notes: vec![
                match t {
                    TerrainKind::Flat => {
                        "Paper (text): defended drops below 0.05 for every attack; original above 0.2 under DI2-FGSM, TPGD, EOT-PGD."
                    }
                    TerrainKind::Hill => {
                        "Paper (text): defended below 0.05 for most attacks; original well above 0.1 under DI2-FGSM and NI-FGSM."
                    }
                    TerrainKind::Obstacle => "Paper (text): defended below 0.1; original near 0.3 under TPGD and EOT-PGD.",
                }
                .into(),
                format!("Ours: drop [95% paired percentile-bootstrap interval over episodes, {} resamples].", plan.evaluate.resamples),
            ]
            .into_iter()
            .chain(controls.then(|| CONTROLS_NOTE.to_string()))
            .collect(),
        });
        // Each victim is attacked at eps in its own normaliser's units (the
        // paper's threat model); raw units make the budgets comparable.
        let raw = |v: VictimKind, a: Method| {
            find(evals, t, v, a, eps).filter(|e| e.row.realised.steps > 0).map(|e| {
                let r = &e.row.realised;
                format!("{:.3} / {:.3}", r.raw_linf_mean, r.raw_l2_mean)
            })
        };
        let rows = o
            .iter()
            .map(|&(a, ..)| {
                std::iter::once(a.label().to_string()).chain(victims.iter().map(|&(v, ..)| raw(v, a).unwrap_or_default())).collect()
            })
            .collect();
        tables.push(Table {
            title: format!("Fig. 5, {}: realised perturbation per attacked step in raw units ({} scale)", t.name(), plan.scale),
            header: header.clone(),
            rows,
            notes: vec![RAW_BUDGET_NOTE.into()],
        });
        let labels: Vec<String> = o.iter().map(|(a, ..)| a.label().to_string()).collect();
        let groups = victims
            .iter()
            .zip(&all)
            .map(|(&(_, _, legend), xs)| Group {
                name: legend.into(),
                values: xs.iter().map(|x| x.1).collect(),
                errors: xs.iter().map(|x| (x.2.lo, x.2.hi)).collect(),
            })
            .collect();
        panels.push(Panel {
            title: t.name().into(),
            x_label: "attack".into(),
            y_label: "reward drop (95% interval)".into(),
            kind: PanelKind::Bars { labels, groups },
        });
    }
    let cols = panels.len().max(1);
    let title =
        if controls { "Reward drop: original, AGMR-defended and control victims" } else { "Reward drop: original vs AGMR-defended victim" };
    Ok((tables, Some(Figure { title: title.into(), cols, panels })))
}

/// What Fig. 5's control columns are, where a spec evaluates them.
const CONTROLS_NOTE: &str = "Not the paper's: a control column is the victim fine-tuned as the defence is (its iterations, settings and \
normaliser updates) with no perturbation (clean) or with Random noise of the defence's eps (random); claim 2 is also tested against each.";

/// What Fig. 5's second table holds.
const RAW_BUDGET_NOTE: &str = "Each victim is attacked at eps in its own normaliser's units, as in the paper; the defended and control \
victims' normalisers moved while fine-tuning, so the same eps is another raw perturbation for them. Shown: raw-unit L-inf mean / L2 mean \
per attacked step (the same unit for every victim).";

fn fig6(plan: &Plan, evals: &[EvalOutput]) -> (Vec<Table>, Option<Figure>) {
    let mut tables = Vec::new();
    let mut panels = Vec::new();
    for &t in &plan.terrains {
        let mut series = Vec::new();
        let mut rows = Vec::new();
        let attacks: Vec<Method> = plan.evaluate.attacks.iter().copied().filter(|a| a.is_attack()).collect();
        for &eps in &plan.evaluate.eps {
            let mut row = vec![format!("{eps}")];
            for &a in &attacks {
                row.push(find(evals, t, VictimKind::Original, a, Some(eps)).map(|e| pm_ci(e.row.r, e.row.ci.r)).unwrap_or_default());
            }
            rows.push(row);
        }
        let r_ci = |e: &EvalOutput| (e.row.ci.r.lo, e.row.ci.r.hi);
        for &a in &attacks {
            let found: Vec<(f32, &EvalOutput)> =
                plan.evaluate.eps.iter().filter_map(|&eps| find(evals, t, VictimKind::Original, a, Some(eps)).map(|e| (eps, e))).collect();
            series.push(Series {
                label: a.label().into(),
                points: found.iter().map(|(eps, e)| (*eps as f64, e.row.r.0)).collect(),
                errors: found.iter().map(|(_, e)| r_ci(e)).collect(),
            });
        }
        if let Some(base) = find(evals, t, VictimKind::Original, Method::None, None) {
            let (lo, hi) = (plan.evaluate.eps[0] as f64, *plan.evaluate.eps.last().unwrap() as f64);
            series.push(Series {
                label: "No attack".into(),
                points: vec![(lo, base.row.r.0), (hi, base.row.r.0)],
                errors: vec![r_ci(base); 2],
            });
        }
        let mut header = vec!["eps".to_string()];
        header.extend(attacks.iter().map(|a| format!("R {}", a.label())));
        tables.push(Table {
            title: format!("Fig. 6, {}: reward per step over eps ({} scale)", t.name(), plan.scale),
            header,
            rows,
            notes: vec![
                "Paper (text): AGMR beats DI2-FGSM and EOT-PGD at every budget, most clearly at moderate and high budgets; the budgets are not given.".into(),
                ci_note(plan, false),
            ],
        });
        panels.push(Panel {
            title: t.name().into(),
            x_label: "eps".into(),
            y_label: "reward per step (95% interval)".into(),
            kind: PanelKind::Lines(series),
        });
    }
    let cols = panels.len().max(1);
    (tables, Some(Figure { title: "Attack strength over the perturbation budget".into(), cols, panels }))
}
