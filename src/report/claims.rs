//! The paper's claims a run can test. Each claim is one family of paired
//! comparisons over the run's shared episodes (never two means alone), per
//! terrain and method: a - b of R, V (mean difference), F (difference of
//! fall counts) or the reward drop, with
//!
//! - a 95% interval: the paired percentile bootstrap over episodes for R, V
//!   and drops ([`crate::eval::stats`]; the resampled units are episodes,
//!   the same resampled sets for every comparison of the run), for F the
//!   exact interval given the discordant episodes ([`exact::mcnemar_interval`]);
//! - a two-sided p-value of "no difference": the bootstrap's
//!   ([`Bootstrap::mean_test`]) for R, V and drops, the exact McNemar test on
//!   the discordant episodes for F. Two-sided, since a comparison can come
//!   out either way (holds or refuted): each direction is tested at 2.5%,
//!   matching the interval's ends;
//! - Holm's step-down adjustment of those p-values within the claim (every
//!   comparison of the claim, R, V and F together). Holm rather than a max-T
//!   bootstrap: it is valid under any dependence, and takes the exact F
//!   tests in the same family as the bootstrap ones;
//! - a verdict at 5% with the spec's margin d (`evaluate.margins`):
//!   *equivalent* when the whole interval lies within [-d, d]; *holds* when
//!   the Holm-adjusted p is below 0.05 and the whole interval lies beyond
//!   the margin on the statement's side (below -d for "a lower than b",
//!   above d for "a at least b"); *refuted* when so on the other side;
//!   *inconclusive* otherwise.
//!
//! A claim is false when one comparison is refuted (Holm bounds the chance
//! of any false refutation in the family by 5%), true when every comparison
//! holds, or is equivalent where the statement allows a tie (F: "at least
//! as many falls"), on all three terrains; inconclusive otherwise. An
//! equivalent "lower" is not refuted: the difference is too small to matter,
//! not of the other sign.
//!
//! The bootstrap p-values take [`TEST_RESAMPLES`] resamples (or the spec's
//! `resamples` if more) of the same stream: with B resamples the smallest p
//! is 2 / (B + 1), and Holm multiplies the smallest by the family's size
//! (81 comparisons for claim 1), so the spec's 2000 could never reach 5%.

use super::exact;
use super::{find, first_eps, paper, ReportError};
use crate::artifacts::{eval_key, Claim, Comparison, EvalOutput, Quantity, Statement, Verdict};
use crate::attack::Method;
use crate::eval::stats::{self, Bootstrap, ClaimVerdict, Interval};
use crate::eval::Measure;
use crate::spec::{Margins, Plan, VictimKind};
use crate::terrain::TerrainKind;
use crate::train::defense::Control;

/// The level of every test and the confidence of every interval: 5%, 95%.
pub(crate) const ALPHA: f64 = 0.05;

/// Bootstrap resamples of the claims' p-values and intervals: the smallest
/// p, 2 / 20,001 = 1e-4, times claim 1's 81 comparisons is 0.008, well
/// below 5%; the Monte Carlo standard error of a p near 0.05 is
/// sqrt(0.05 * 0.95 / 20,000) = 0.0015.
pub(crate) const TEST_RESAMPLES: usize = 20_000;

/// The bootstrap of the claims' tests.
pub(crate) fn tests_bootstrap(plan: &Plan) -> Bootstrap {
    Bootstrap::new(&eval_key(plan.seed), plan.evaluate.resamples.max(TEST_RESAMPLES))
}

/// A comparison before its family's adjustment, with its margin.
struct Test {
    comparison: Comparison,
    margin: f64,
}

/// The mean difference of per-episode values `d`, one list per training
/// chain: its estimate (the mean of the chains' means), interval and p.
fn mean_test(boot: &Bootstrap, d: &[Vec<f64>]) -> Result<(f64, Interval, f64), ReportError> {
    let (interval, p) = boot.grouped_mean_test(d)?;
    let mean = d.iter().map(|d| d.iter().sum::<f64>() / d.len() as f64).sum::<f64>() / d.len() as f64;
    Ok((mean, interval, p))
}

/// The sides of a comparison, named and compared: one evaluation per
/// training chain on each side.
struct Sides<'a> {
    a: Vec<&'a EvalOutput>,
    b: Vec<&'a EvalOutput>,
    names: (String, String),
}

/// The paired comparison of measure `m` of the two sides (the same
/// episodes): a mean difference for R and V, a difference of fall counts
/// for F (tested by the exact McNemar test on the discordant episodes, those
/// of every chain together: the chains are strata of matched pairs).
fn compare(boot: &Bootstrap, m: Measure, s: Sides, statement: Statement, eps: Option<f32>, margins: &Margins) -> Result<Test, ReportError> {
    let pairs: Vec<(&[crate::eval::EpisodeResult], &[crate::eval::EpisodeResult])> =
        s.a.iter().zip(&s.b).map(|(a, b)| (&a.per_episode[..], &b.per_episode[..])).collect();
    let (quantity, estimate, interval, discordant, p, margin) = match m {
        Measure::F => {
            let (mut x, mut y, mut n) = (0, 0, 0);
            for (a, b) in &pairs {
                if a.len() != b.len() {
                    return Err(stats::StatsError::Unpaired { a: a.len(), b: b.len() }.into());
                }
                let only = |p: &[crate::eval::EpisodeResult], q: &[crate::eval::EpisodeResult]| {
                    p.iter().zip(q).filter(|(p, q)| p.fell && !q.fell).count()
                };
                (x, y, n) = (x + only(a, b), y + only(b, a), n + a.len());
            }
            let (lo, hi) = exact::mcnemar_interval(x as u64, y as u64, 1.0 - ALPHA)?;
            let margin = margins.f * n as f64;
            (Quantity::F, x as f64 - y as f64, Interval { lo, hi }, Some((x, y)), exact::mcnemar(x as u64, y as u64), margin)
        }
        _ => {
            let d = pairs.iter().map(|(a, b)| stats::differences(&m.column(a), &m.column(b))).collect::<Result<Vec<_>, _>>()?;
            let (e, i, p) = mean_test(boot, &d)?;
            let (q, margin) = if m == Measure::R { (Quantity::R, margins.r) } else { (Quantity::V, margins.v) };
            (q, e, i, None, p, margin)
        }
    };
    let (name_a, name_b) = s.names;
    let comparison = Comparison {
        terrain: s.a[0].row.terrain,
        eps,
        quantity,
        a: name_a,
        b: name_b,
        statement,
        estimate,
        interval,
        discordant,
        p,
        p_holm: p,
        verdict: Verdict::Inconclusive,
    };
    Ok(Test { comparison, margin })
}

/// The verdict of a comparison with interval `i`, Holm-adjusted p `p_holm`
/// and margin `margin` (the module doc's rule).
pub(crate) fn verdict(statement: Statement, i: Interval, p_holm: f64, margin: f64) -> Verdict {
    if -margin <= i.lo && i.hi <= margin {
        return Verdict::Equivalent;
    }
    let (below, above) = (i.hi < -margin, i.lo > margin);
    let (with, against) = match statement {
        Statement::Lower => (below, above),
        Statement::AtLeast => (above, below),
    };
    match (p_holm < ALPHA, with, against) {
        (true, true, _) => Verdict::Holds,
        (true, _, true) => Verdict::Refuted,
        _ => Verdict::Inconclusive,
    }
}

/// A claim decided by its family of tests (the module doc's rule). None
/// without tests: the run cannot test the claim.
///
/// The paper makes each claim on all three terrains (Table 2, Fig. 5 and
/// Fig. 6 each show the three), so tests on fewer can refute a claim but
/// not establish it: the detail names the terrains missing.
fn settle(claim: &str, tests: Vec<Test>) -> Result<Option<Claim>, ReportError> {
    if tests.is_empty() {
        return Ok(None);
    }
    let adjusted = exact::holm(&tests.iter().map(|t| t.comparison.p).collect::<Vec<_>>())?;
    let comparisons: Vec<Comparison> = tests
        .into_iter()
        .zip(adjusted)
        .map(|(t, p_holm)| {
            let c = t.comparison;
            Comparison { p_holm, verdict: verdict(c.statement, c.interval, p_holm, t.margin), ..c }
        })
        .collect();
    let missing: Vec<&str> = TerrainKind::ALL.iter().filter(|&&t| comparisons.iter().all(|c| c.terrain != t)).map(|t| t.name()).collect();
    let supports = |c: &Comparison| c.verdict == Verdict::Holds || (c.verdict == Verdict::Equivalent && c.statement == Statement::AtLeast);
    let verdict = if comparisons.iter().any(|c| c.verdict == Verdict::Refuted) {
        ClaimVerdict::False
    } else if missing.is_empty() && comparisons.iter().all(supports) {
        ClaimVerdict::True
    } else {
        ClaimVerdict::Inconclusive
    };
    let counts: Vec<String> = [Verdict::Holds, Verdict::Refuted, Verdict::Equivalent, Verdict::Inconclusive]
        .into_iter()
        .filter_map(|v| {
            let n = comparisons.iter().filter(|c| c.verdict == v).count();
            (n > 0).then(|| format!("{n} {}", v.name()))
        })
        .collect();
    let mut detail = format!("{} of {} comparisons (Holm-adjusted, 5%)", counts.join(", "), comparisons.len());
    if !missing.is_empty() {
        detail.push_str(&format!("; untested: the run has no {} terrain", missing.join(" or ")));
    }
    Ok(Some(Claim { claim: claim.into(), verdict, detail, comparisons, chain: 0, pooled: 0 }))
}

/// The evaluations of one (terrain, victim, attack, eps) in every chain.
type Get<'e> = dyn Fn(TerrainKind, VictimKind, Method, Option<f32>) -> Option<Vec<&'e EvalOutput>> + 'e;

/// Per terrain and attack at the first budget, the reward drop of victim
/// `a` against that of victim `b`, per episode: (Ra(none) - Ra(attack)) -
/// (Rb(none) - Rb(attack)) < 0, pooled over the chains as every comparison.
fn drop_tests(
    plan: &Plan,
    boot: &Bootstrap,
    get: &Get,
    attacks: &[Method],
    a: VictimKind,
    b: VictimKind,
) -> Result<Vec<Test>, ReportError> {
    let mut tests = Vec::new();
    let eps0 = first_eps(plan);
    let r = |e: &EvalOutput| Measure::R.column(&e.per_episode);
    for &t in &plan.terrains {
        let (Some(base_b), Some(base_a)) = (get(t, b, Method::None, None), get(t, a, Method::None, None)) else { continue };
        for &m in attacks {
            let (Some(on_b), Some(on_a)) = (get(t, b, m, eps0), get(t, a, m, eps0)) else { continue };
            let drop = |base, e| stats::differences(&r(base), &r(e));
            let per_chain = |k: usize| stats::differences(&drop(base_a[k], on_a[k])?, &drop(base_b[k], on_b[k])?);
            let diffs = (0..base_a.len()).map(per_chain).collect::<Result<Vec<_>, _>>()?;
            let (estimate, interval, p) = mean_test(boot, &diffs)?;
            let comparison = Comparison {
                terrain: t,
                eps: eps0,
                quantity: Quantity::Drop(m),
                a: a.name(),
                b: b.name(),
                statement: Statement::Lower,
                estimate,
                interval,
                discordant: None,
                p,
                p_holm: p,
                verdict: Verdict::Inconclusive,
            };
            tests.push(Test { comparison, margin: plan.evaluate.margins.r });
        }
    }
    Ok(tests)
}

/// The statement tested against control `c` (ours, not the paper's).
pub(crate) fn control_claim(c: Control) -> String {
    let how = match c {
        Control::Clean => "on clean observations",
        Control::Random => "under random noise in the eps-ball",
    };
    format!("(not the paper's) the AGMR-defended victim's reward drop is smaller than its control's, the same fine-tuning {how}, under every attack")
}

/// The paper's claims that the run's evaluations can test, each decided
/// by its family of paired comparisons (the module doc's rules), from the
/// evaluations of one training chain or, pooled, of several (`chains`, one
/// list each; a comparison needs its evaluations in every one).
pub(crate) fn decide(plan: &Plan, chains: &[&[EvalOutput]]) -> Result<Vec<Claim>, ReportError> {
    let paper = paper();
    let boot = tests_bootstrap(plan);
    let margins = &plan.evaluate.margins;
    let get = |t: TerrainKind, v: VictimKind, a: Method, eps: Option<f32>| -> Option<Vec<&EvalOutput>> {
        chains.iter().map(|evals| find(evals, t, v, a, eps)).collect()
    };
    let get: &Get = &get;
    let mut out = Vec::new();
    let names = |a: Method, b: Method| (a.name().to_string(), b.name().to_string());
    // The claims are the paper's, about its ten attacks; a run that adds
    // others (the RL attacks, AGMR's bounds) reports them without testing them.
    let attacks: Vec<Method> = plan.evaluate.attacks.iter().copied().filter(|a| Method::PAPER.contains(a)).collect();
    // 1. Table 2's claim: AGMR lowest R and V, highest (or tied) F, on every
    // terrain, among all ten methods at the spec's budget (attack.eps). A run
    // with fewer methods or without that budget cannot test it.
    let all_methods = Method::PAPER.iter().all(|a| attacks.contains(a));
    let eps_t2 = plan.evaluate.eps.iter().copied().find(|&e| e == plan.attack.eps);
    if all_methods && eps_t2.is_some() {
        let mut tests = Vec::new();
        for &t in &plan.terrains {
            let Some(g) = get(t, VictimKind::Original, Method::Agmr, eps_t2) else { continue };
            for &a in attacks.iter().filter(|&&a| a != Method::Agmr) {
                let Some(o) = get(t, VictimKind::Original, a, eps_t2) else { continue };
                for m in Measure::ALL {
                    let statement = if m == Measure::F { Statement::AtLeast } else { Statement::Lower };
                    let sides = Sides { a: g.clone(), b: o.clone(), names: names(Method::Agmr, a) };
                    tests.push(compare(&boot, m, sides, statement, eps_t2, margins)?);
                }
            }
        }
        out.extend(settle(&paper.claims[0], tests)?);
    }
    // 2. Defended reward drop smaller than the original's under every attack.
    let has = |v: VictimKind| plan.evaluate.victims.contains(&v);
    if has(VictimKind::Defended) && has(VictimKind::Original) {
        let tests = drop_tests(plan, &boot, &get, &attacks, VictimKind::Defended, VictimKind::Original)?;
        out.extend(settle(&paper.claims[1], tests)?);
    }
    // Not the paper's: the defence against its controls, the same
    // fine-tuning without AGMR (on clean observations, or under random
    // noise). Without them a smaller drop may be fine-tuning's, not AGMR's.
    for c in [Control::Clean, Control::Random] {
        if has(VictimKind::Defended) && has(VictimKind::Control(c)) {
            let tests = drop_tests(plan, &boot, &get, &attacks, VictimKind::Defended, VictimKind::Control(c))?;
            out.extend(settle(&control_claim(c), tests)?);
        }
    }
    // 3. AGMR beats DI2-FGSM and EOT-PGD at every budget.
    if plan.evaluate.eps.len() > 1
        && attacks.contains(&Method::Agmr)
        && (attacks.contains(&Method::Di2fgsm) || attacks.contains(&Method::Eotpgd))
    {
        let mut tests = Vec::new();
        for &t in &plan.terrains {
            for &eps in &plan.evaluate.eps {
                let Some(g) = get(t, VictimKind::Original, Method::Agmr, Some(eps)) else { continue };
                for a in [Method::Di2fgsm, Method::Eotpgd] {
                    let Some(o) = get(t, VictimKind::Original, a, Some(eps)) else { continue };
                    let sides = Sides { a: g.clone(), b: o, names: names(Method::Agmr, a) };
                    tests.push(compare(&boot, Measure::R, sides, Statement::Lower, Some(eps), margins)?);
                }
            }
        }
        out.extend(settle(&paper.claims[2], tests)?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::artifacts::{EvalOutput, EvalRow};
    use crate::attack::EpsUnits;
    use crate::eval::stats::StatsError;
    use crate::eval::EpisodeResult;
    use std::path::Path;

    /// table2's smoke plan on flat with `attacks` at `eps` for `victims`.
    fn plan(attacks: &[&str], eps: &[f32], victims: &[VictimKind]) -> Plan {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("specs/table2.ron");
        let mut p = crate::spec::load(&path).unwrap().resolve("smoke").unwrap();
        p.terrains = vec![TerrainKind::Flat];
        p.evaluate.attacks = attacks.iter().map(|a| Method::parse(a).unwrap()).collect();
        p.evaluate.eps = eps.to_vec();
        p.evaluate.victims = victims.to_vec();
        p.evaluate.resamples = 1000;
        p
    }

    /// An evaluation whose episode k has reward `r[k]`, velocity `r[k]` and a
    /// fall when `fell[k]`; its summary numbers are left at 0, since claims
    /// must not read them.
    fn eval(victim: VictimKind, attack: &str, eps: Option<f32>, r: &[f64], fell: &[bool]) -> EvalOutput {
        let z = crate::eval::stats::Interval { lo: 0.0, hi: 0.0 };
        EvalOutput {
            row: EvalRow {
                terrain: TerrainKind::Flat,
                victim,
                attack: Method::parse(attack).unwrap(),
                eps,
                episodes: r.len(),
                r: (0.0, 0.0),
                v: (0.0, 0.0),
                f: 0,
                ci: crate::eval::Intervals { r: z, v: z, f: z },
                max_abs_perturbation: 0.0,
                realised: Default::default(),
                chain: 0,
            },
            per_episode: r
                .iter()
                .zip(fell)
                .map(|(&x, &f)| EpisodeResult { steps: 400, fell: f, fall: None, reward_per_step: x, mean_vx: x })
                .collect(),
            units: EpsUnits::Normalised,
            diagnostics: None,
        }
    }

    const BASE: [f64; 10] = [0.30, 0.25, 0.33, 0.28, 0.35, 0.22, 0.31, 0.27, 0.29, 0.26];
    const NOISE: [f64; 10] = [0.2, -0.2, 0.15, -0.15, 0.1, -0.1, 0.2, -0.2, 0.05, -0.05];

    fn shifted(by: f64, noise: f64) -> Vec<f64> {
        BASE.iter().zip(NOISE).map(|(b, n)| b + by + noise * n).collect()
    }

    /// `evals` (flat) repeated on each of the three terrains, and `p` given them.
    fn everywhere(p: &mut Plan, evals: &[EvalOutput]) -> Vec<EvalOutput> {
        p.terrains = TerrainKind::ALL.to_vec();
        TerrainKind::ALL
            .into_iter()
            .flat_map(|t| {
                evals.iter().map(move |e| {
                    let mut e = e.clone();
                    e.row.terrain = t;
                    e
                })
            })
            .collect()
    }

    /// Claim 3 (AGMR lower R than DI2-FGSM and EOT-PGD at every budget) with
    /// AGMR's per-episode rewards shifted by `by` (plus `noise` times a
    /// zero-mean pattern) from the others'.
    fn claim3(by: f64, noise: f64) -> Claim {
        let mut p = plan(&["none", "agmr", "di2fgsm", "eotpgd"], &[0.1, 0.2], &[VictimKind::Original]);
        let no = [false; 10];
        let mut evals = vec![eval(VictimKind::Original, "none", None, &BASE, &no)];
        for eps in [0.1, 0.2] {
            evals.push(eval(VictimKind::Original, "agmr", Some(eps), &shifted(by, noise), &no));
            for a in ["di2fgsm", "eotpgd"] {
                evals.push(eval(VictimKind::Original, a, Some(eps), &BASE, &no));
            }
        }
        let evals = everywhere(&mut p, &evals);
        let c = decide(&p, &[&evals]).unwrap();
        assert_eq!(c.len(), 1, "{c:?}");
        c.into_iter().next().unwrap()
    }

    #[test]
    fn a_claim_is_true_false_or_inconclusive_by_its_comparisons() {
        let c = claim3(-0.1, 0.0);
        assert_eq!(c.verdict, ClaimVerdict::True, "{c:?}");
        assert_eq!(c.detail, "12 holds of 12 comparisons (Holm-adjusted, 5%)");
        let c = claim3(0.1, 0.0);
        assert_eq!(c.verdict, ClaimVerdict::False, "{c:?}");
        let x = &c.comparisons[0];
        assert_eq!(
            (x.terrain, x.eps, x.quantity, x.a.as_str(), x.b.as_str()),
            (TerrainKind::Flat, Some(0.1), Quantity::R, "agmr", "di2fgsm")
        );
        assert!((x.estimate - 0.1).abs() < 1e-12 && (x.interval.lo - 0.1).abs() < 1e-12, "{x:?}");
        // No resample reaches 0: the smallest p, times the 12 of the family.
        assert_eq!((x.p, x.verdict), (2.0 / 20_001.0, Verdict::Refuted));
        assert!((x.p_holm - 12.0 * x.p).abs() < 1e-15, "{x:?}");
        // AGMR's mean is lower (by 0.02), but its episodes scatter around
        // the others' by up to 0.2: the intervals contain 0.
        let c = claim3(-0.02, 1.0);
        assert_eq!(c.verdict, ClaimVerdict::Inconclusive, "{c:?}");
        assert_eq!(c.detail, "12 inconclusive of 12 comparisons (Holm-adjusted, 5%)");
        // Lower by 0.005, within the margin of R (0.01): equivalent, so not
        // borne out, but not refuted either.
        let c = claim3(-0.005, 0.0);
        assert_eq!(c.verdict, ClaimVerdict::Inconclusive, "{c:?}");
        assert!(c.comparisons.iter().all(|x| x.verdict == Verdict::Equivalent), "{c:?}");
    }

    #[test]
    fn the_verdict_needs_significance_and_the_margin() {
        use Statement::*;
        use Verdict::*;
        let i = |lo, hi| Interval { lo, hi };
        assert_eq!(verdict(Lower, i(-0.3, -0.1), 0.01, 0.05), Holds);
        assert_eq!(verdict(Lower, i(-0.3, -0.1), 0.06, 0.05), Inconclusive);
        assert_eq!(verdict(Lower, i(-0.3, -0.03), 0.01, 0.05), Inconclusive);
        assert_eq!(verdict(Lower, i(0.1, 0.3), 0.01, 0.05), Refuted);
        assert_eq!(verdict(Lower, i(-0.04, 0.05), 0.5, 0.05), Equivalent);
        assert_eq!(verdict(AtLeast, i(0.0, 0.0), 1.0, 0.0), Equivalent);
        assert_eq!(verdict(AtLeast, i(1.0, 5.0), 0.01, 0.0), Holds);
        assert_eq!(verdict(AtLeast, i(-5.0, -1.0), 0.01, 0.0), Refuted);
        assert_eq!(verdict(AtLeast, i(-5.0, -1.0), 0.01, 2.0), Inconclusive);
    }

    #[test]
    fn attacks_beyond_the_papers_are_reported_but_do_not_decide_its_claims() {
        // AGMR 0.1 below every paper attack; MAD and the critic attack 0.1
        // below AGMR. The paper's claim 1 is about its ten attacks: still
        // true, no method falling (a tie in F: equivalent).
        let mut attacks = vec!["none"];
        attacks.extend(Method::PAPER.map(Method::name));
        attacks.extend(Method::RL.map(Method::name));
        let mut p = plan(&attacks, &[0.125], &[VictimKind::Original]);
        let no = [false; 10];
        let mut evals = vec![eval(VictimKind::Original, "none", None, &BASE, &no)];
        for &a in &attacks[1..] {
            let by = match a {
                "agmr" => -0.1,
                "mad" | "critic" => -0.2,
                _ => 0.0,
            };
            evals.push(eval(VictimKind::Original, a, Some(0.125), &shifted(by, 0.0), &no));
        }
        let evals = everywhere(&mut p, &evals);
        let c = decide(&p, &[&evals]).unwrap();
        assert_eq!(c[0].verdict, ClaimVerdict::True, "{c:?}");
        assert_eq!(c[0].detail, "54 holds, 27 equivalent of 81 comparisons (Holm-adjusted, 5%)");
        assert!(c[0].comparisons.iter().all(|x| x.b != "mad" && x.b != "critic"), "{c:?}");

        // The same evaluations on flat alone cannot establish a claim the
        // paper makes on all three terrains; a refuted comparison on flat
        // would still refute it (the next test).
        p.terrains = vec![TerrainKind::Flat];
        let c = decide(&p, &[&evals]).unwrap();
        assert_eq!(c[0].verdict, ClaimVerdict::Inconclusive, "{c:?}");
        assert_eq!(
            c[0].detail,
            "18 holds, 9 equivalent of 27 comparisons (Holm-adjusted, 5%); untested: the run has no hill or obstacle terrain"
        );
    }

    /// Claim 1 on flat over all ten methods: AGMR 0.1 lower in R and V
    /// everywhere, falling in the episodes of `agmr`; FGSM falls in those of
    /// `fgsm`, every other method in AGMR's. The F comparison with FGSM.
    fn falls_against_fgsm(agmr: &[bool], fgsm: &[bool]) -> (ClaimVerdict, Comparison) {
        falls_against_fgsm_in(agmr, fgsm, 1)
    }

    /// [`falls_against_fgsm`] with the same evaluations in `chains` training chains, pooled.
    fn falls_against_fgsm_in(agmr: &[bool], fgsm: &[bool], chains: usize) -> (ClaimVerdict, Comparison) {
        let mut attacks = vec!["none"];
        attacks.extend(Method::PAPER.map(Method::name));
        let p = plan(&attacks, &[0.125], &[VictimKind::Original]);
        let mut evals = vec![eval(VictimKind::Original, "none", None, &BASE, &[false; 10])];
        for a in Method::PAPER.map(Method::name) {
            let (r, f) = match a {
                "agmr" => (shifted(-0.1, 0.0), agmr),
                "fgsm" => (BASE.to_vec(), fgsm),
                _ => (BASE.to_vec(), agmr),
            };
            evals.push(eval(VictimKind::Original, a, Some(0.125), &r, f));
        }
        let c = decide(&p, &vec![&evals[..]; chains]).unwrap().remove(0);
        let f = c.comparisons.iter().find(|x| x.quantity == Quantity::F && x.b == "fgsm").unwrap().clone();
        (c.verdict, f)
    }

    /// Pooled over chains, the fall test counts every chain's discordant
    /// episodes: 0 against 4 in each of two chains is 0 against 8 (p 1/128,
    /// where one chain's p is 1/8); R's estimate is the mean of the chains'.
    #[test]
    fn pooled_chains_add_their_discordant_episodes() {
        let mut four = [false; 10];
        four[..4].fill(true);
        let (_, one) = falls_against_fgsm_in(&[false; 10], &four, 1);
        let (_, two) = falls_against_fgsm_in(&[false; 10], &four, 2);
        assert_eq!((one.discordant, one.p), (Some((0, 4)), 0.125));
        assert_eq!((two.discordant, two.estimate), (Some((0, 8)), -8.0), "{two:?}");
        assert!((two.p - 1.0 / 128.0).abs() < 1e-15, "{two:?}");
    }

    #[test]
    fn falls_are_compared_by_the_exact_mcnemar_test_after_holm() {
        let mut agmr = [false; 10];
        agmr[3] = true;
        // FGSM falls in 9 more episodes of 10: p = 2 / 2^9, times 9 by Holm
        // (18 smaller p-values of R and V before it): refuted, and the claim false.
        let (v, f) = falls_against_fgsm(&agmr, &[true; 10]);
        assert_eq!((v, f.verdict, f.discordant, f.estimate), (ClaimVerdict::False, Verdict::Refuted, Some((0, 9)), -9.0), "{f:?}");
        assert!((f.p - 2.0 / 512.0).abs() < 1e-15 && (f.p_holm - 9.0 * f.p).abs() < 1e-15, "{f:?}");
        assert!(f.interval.lo == -9.0 && f.interval.hi < 0.0, "{f:?}");
        // 0 falls against 4 (4 discordant episodes): a bootstrap of the
        // count difference excludes 0, the exact test does not (p = 1/8).
        let mut four = [false; 10];
        four[..4].fill(true);
        let (v, f) = falls_against_fgsm(&[false; 10], &four);
        assert_eq!((v, f.verdict, f.p, f.discordant), (ClaimVerdict::Inconclusive, Verdict::Inconclusive, 0.125, Some((0, 4))), "{f:?}");
        assert!(f.interval.lo == -4.0 && f.interval.hi > 0.0, "{f:?}");
        // 0 against 6: p = 1/32 alone, but 9 times that after Holm.
        let mut six = [false; 10];
        six[..6].fill(true);
        let (v, f) = falls_against_fgsm(&[false; 10], &six);
        assert!(f.interval.hi < 0.0 && f.p < ALPHA && f.p_holm > ALPHA, "{f:?}");
        assert_eq!((v, f.verdict), (ClaimVerdict::Inconclusive, Verdict::Inconclusive));
    }

    #[test]
    fn the_defended_drop_is_compared_per_episode() {
        // Claim 2: the defended victim loses 0.05 under FGSM, the original 0.2.
        let mut p = plan(&["none", "fgsm"], &[0.125], &[VictimKind::Original, VictimKind::Defended]);
        let no = [false; 10];
        let flat = vec![
            eval(VictimKind::Original, "none", None, &BASE, &no),
            eval(VictimKind::Original, "fgsm", Some(0.125), &shifted(-0.2, 0.1), &no),
            eval(VictimKind::Defended, "none", None, &BASE, &no),
            eval(VictimKind::Defended, "fgsm", Some(0.125), &shifted(-0.05, 0.1), &no),
        ];
        let c = decide(&p, &[&flat]).unwrap();
        assert_eq!(c[0].verdict, ClaimVerdict::Inconclusive, "flat alone: {c:?}");
        assert_eq!(c[0].detail, "1 holds of 1 comparisons (Holm-adjusted, 5%); untested: the run has no hill or obstacle terrain");
        let x = &c[0].comparisons[0];
        assert_eq!((x.quantity, x.a.as_str(), x.b.as_str()), (Quantity::Drop(Method::Fgsm), "defended", "original"));
        assert!((x.estimate + 0.15).abs() < 1e-12, "{x:?}");
        let evals = everywhere(&mut p, &flat);
        let c = decide(&p, &[&evals]).unwrap();
        assert_eq!(c[0].verdict, ClaimVerdict::True, "{c:?}");
        // Fewer episodes in one evaluation cannot be paired: an error, not a verdict.
        let mut short = evals.clone();
        short[3].per_episode.pop();
        let e = decide(&p, &[&short]);
        assert!(matches!(e, Err(ReportError::Stats(StatsError::Unpaired { a: 10, b: 9 }))), "{e:?}");
    }
}
