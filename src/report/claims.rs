//! The paper's claims a run can test, decided from paired 95% bootstrap
//! intervals over the run's shared episodes (never from two means alone):
//! true when every comparison's interval lies on the claimed side of 0,
//! false when one lies on the other side, inconclusive otherwise.

use super::{bootstrap, ci, find, first_eps, paper};
use crate::artifacts::{Claim, EvalOutput};
use crate::attack::Method;
use crate::eval::stats::{self, Bootstrap, ClaimVerdict, Interval, StatsError};
use crate::eval::Measure;
use crate::spec::{Plan, VictimKind};
use crate::terrain::TerrainKind;

/// One comparison of a claim: the statement tested, the interval of its
/// paired difference, and the verdict.
struct Check {
    terrain: TerrainKind,
    what: String,
    diff: Interval,
    verdict: ClaimVerdict,
}

/// The paired comparison of measure `m` of `a` against `b` (the same
/// episodes): the interval of m(a) - m(b) per episode (a difference of means
/// for R and V, of fall counts for F), tested for "a lower than b" when
/// `lower`, else for "a at least b".
fn compare(boot: &Bootstrap, m: Measure, a: &EvalOutput, b: &EvalOutput, lower: bool, what: String) -> Result<Check, StatsError> {
    let diff = m.interval(boot, &stats::differences(&m.column(&a.per_episode), &m.column(&b.per_episode))?)?;
    let v = ClaimVerdict::negative(diff);
    Ok(Check { terrain: a.row.terrain, what, diff, verdict: if lower { v } else { !v } })
}

/// A claim decided by all its checks together; the detail names every
/// check that was false or inconclusive, with its interval. None without
/// checks: the run cannot test the claim.
///
/// The paper makes each claim on all three terrains (Table 2, Fig. 5 and
/// Fig. 6 each show the three), so checks on fewer can refute a claim (a
/// false comparison stays false) but not establish it: "true" on the
/// terrains checked is inconclusive, and the detail names those missing.
fn settle(claim: &str, checks: &[Check], all_true: &str) -> Option<Claim> {
    if checks.is_empty() {
        return None;
    }
    let missing: Vec<&str> = TerrainKind::ALL.iter().filter(|&&t| checks.iter().all(|c| c.terrain != t)).map(|t| t.name()).collect();
    let mut verdict = ClaimVerdict::all(checks.iter().map(|c| c.verdict));
    if !missing.is_empty() && verdict == ClaimVerdict::True {
        verdict = ClaimVerdict::Inconclusive;
    }
    let parts: Vec<String> = [ClaimVerdict::False, ClaimVerdict::Inconclusive]
        .into_iter()
        .filter_map(|v| {
            let these: Vec<String> = checks.iter().filter(|c| c.verdict == v).map(|c| format!("{} {}", c.what, ci(c.diff))).collect();
            (!these.is_empty()).then(|| format!("{} ({} of {}): {}", v.name(), these.len(), checks.len(), these.join("; ")))
        })
        .collect();
    let mut detail = if parts.is_empty() { format!("{all_true}: all {} paired 95% intervals", checks.len()) } else { parts.join(" | ") };
    if !missing.is_empty() {
        detail.push_str(&format!(" | untested: the run has no {} terrain", missing.join(" or ")));
    }
    Some(Claim { claim: claim.into(), verdict, detail, chain: 0 })
}

/// The paper's claims that the run's evaluations can test, each decided
/// from paired 95% bootstrap intervals over the run's shared episodes, never
/// from two means alone: a comparison is true when its interval lies
/// entirely on the claimed side of 0, false when entirely on the other,
/// inconclusive when it contains 0.
pub(crate) fn decide(plan: &Plan, evals: &[EvalOutput]) -> Result<Vec<Claim>, StatsError> {
    let paper = paper();
    let boot = bootstrap(plan);
    let get = |t: TerrainKind, v: VictimKind, a: Method, eps: Option<f32>| find(evals, t, v, a, eps);
    let mut out = Vec::new();
    let eps0 = first_eps(plan);
    // The claims are the paper's, about its ten attacks; a run that adds
    // others (the RL attacks, AGMR's bounds) reports them without testing them.
    let attacks: Vec<Method> = plan.evaluate.attacks.iter().copied().filter(|a| Method::PAPER.contains(a)).collect();
    // 1. Table 2's claim: AGMR lowest R and V, highest (or tied) F, on every
    // terrain, among all ten methods at the spec's budget (attack.eps). A run
    // with fewer methods or without that budget cannot test it.
    let all_methods = Method::PAPER.iter().all(|a| attacks.contains(a));
    let eps_t2 = plan.evaluate.eps.iter().copied().find(|&e| e == plan.attack.eps);
    if all_methods && eps_t2.is_some() {
        let mut checks = Vec::new();
        for &t in &plan.terrains {
            let Some(g) = get(t, VictimKind::Original, Method::Agmr, eps_t2) else { continue };
            for &a in attacks.iter().filter(|&&a| a != Method::Agmr) {
                let Some(o) = get(t, VictimKind::Original, a, eps_t2) else { continue };
                for m in Measure::ALL {
                    let what = format!("{}: {m}(AGMR) - {m}({a})", t.name(), m = m.name());
                    checks.push(compare(&boot, m, g, o, m != Measure::F, what)?);
                }
            }
        }
        out.extend(settle(&paper.claims[0], &checks, "AGMR lower R and V and at least as many falls"));
    }
    // 2. Defended reward drop smaller than the original's under every attack:
    // per episode, (Rd(none) - Rd(a)) - (Ro(none) - Ro(a)) < 0.
    if plan.evaluate.victims.contains(&VictimKind::Defended) && plan.evaluate.victims.contains(&VictimKind::Original) {
        let mut checks = Vec::new();
        let r = |e: &EvalOutput| Measure::R.column(&e.per_episode);
        for &t in &plan.terrains {
            let (Some(bo), Some(bd)) = (get(t, VictimKind::Original, Method::None, None), get(t, VictimKind::Defended, Method::None, None))
            else {
                continue;
            };
            for &a in &attacks {
                let (Some(o), Some(d)) = (get(t, VictimKind::Original, a, eps0), get(t, VictimKind::Defended, a, eps0)) else { continue };
                let drop = |base, e| stats::differences(&r(base), &r(e));
                let diff = boot.mean(&stats::differences(&drop(bd, d)?, &drop(bo, o)?)?)?;
                let what = format!("{}: {a} drop(defended) - drop(original)", t.name());
                checks.push(Check { terrain: t, what, diff, verdict: ClaimVerdict::negative(diff) });
            }
        }
        out.extend(settle(&paper.claims[1], &checks, "defended drop smaller"));
    }
    // 3. AGMR beats DI2-FGSM and EOT-PGD at every budget.
    if plan.evaluate.eps.len() > 1
        && attacks.contains(&Method::Agmr)
        && (attacks.contains(&Method::Di2fgsm) || attacks.contains(&Method::Eotpgd))
    {
        let mut checks = Vec::new();
        for &t in &plan.terrains {
            for &eps in &plan.evaluate.eps {
                let Some(g) = get(t, VictimKind::Original, Method::Agmr, Some(eps)) else { continue };
                for a in [Method::Di2fgsm, Method::Eotpgd] {
                    let Some(o) = get(t, VictimKind::Original, a, Some(eps)) else { continue };
                    checks.push(compare(&boot, Measure::R, g, o, true, format!("{} eps {eps}: R(AGMR) - R({a})", t.name()))?);
                }
            }
        }
        out.extend(settle(&paper.claims[2], &checks, "AGMR lower R at every budget"));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::artifacts::{EvalOutput, EvalRow};
    use crate::attack::EpsUnits;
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
        let c = decide(&p, &evals).unwrap();
        assert_eq!(c.len(), 1, "{c:?}");
        c.into_iter().next().unwrap()
    }

    #[test]
    fn a_claim_is_true_false_or_inconclusive_by_its_paired_intervals() {
        let c = claim3(-0.1, 0.0);
        assert_eq!(c.verdict, ClaimVerdict::True, "{c:?}");
        assert!(c.detail.contains("all 12 paired 95% intervals"), "{}", c.detail);
        let c = claim3(0.1, 0.0);
        assert_eq!(c.verdict, ClaimVerdict::False, "{c:?}");
        assert!(c.detail.starts_with("false (12 of 12): flat eps 0.1: R(AGMR) - R(di2fgsm) [0.100, 0.100]"), "{}", c.detail);
        // AGMR's mean is lower (by 0.02), but its episodes scatter around
        // the others' by up to 0.2: the intervals contain 0.
        let c = claim3(-0.02, 1.0);
        assert_eq!(c.verdict, ClaimVerdict::Inconclusive, "{c:?}");
        assert!(c.detail.starts_with("inconclusive (12 of 12): flat eps 0.1: R(AGMR) - R(di2fgsm) [-"), "{}", c.detail);
        assert!(!c.detail.contains("false"), "{}", c.detail);
    }

    #[test]
    fn attacks_beyond_the_papers_are_reported_but_do_not_decide_its_claims() {
        // AGMR 0.1 below every paper attack; MAD and the critic attack 0.1
        // below AGMR. The paper's claim 1 is about its ten attacks: still true.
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
        let c = decide(&p, &evals).unwrap();
        assert_eq!(c[0].verdict, ClaimVerdict::True, "{c:?}");
        assert!(c[0].detail.contains("all 81 paired 95% intervals"), "{}", c[0].detail);
        assert!(!c[0].detail.contains("mad") && !c[0].detail.contains("critic"), "{}", c[0].detail);

        // The same evaluations on flat alone cannot establish a claim the
        // paper makes on all three terrains; a false comparison on flat
        // would still refute it (the next test).
        p.terrains = vec![TerrainKind::Flat];
        let c = decide(&p, &evals).unwrap();
        assert_eq!(c[0].verdict, ClaimVerdict::Inconclusive, "{c:?}");
        assert!(
            c[0].detail.ends_with("all 27 paired 95% intervals | untested: the run has no hill or obstacle terrain"),
            "{}",
            c[0].detail
        );
    }

    #[test]
    fn one_false_comparison_makes_the_claim_false_and_ties_in_falls_count_as_highest() {
        // Claim 1 over all ten methods: AGMR 0.1 lower in R and V everywhere;
        // its falls tie with every method but FGSM, which falls more.
        let mut attacks = vec!["none"];
        attacks.extend(Method::PAPER.map(Method::name));
        let p = plan(&attacks, &[0.125], &[VictimKind::Original]);
        let mut fell = [false; 10];
        fell[3] = true;
        let mut evals = vec![eval(VictimKind::Original, "none", None, &BASE, &[false; 10])];
        for a in Method::PAPER.map(Method::name) {
            let (r, f) = match a {
                "agmr" => (shifted(-0.1, 0.0), fell),
                "fgsm" => (BASE.to_vec(), [true; 10]),
                _ => (BASE.to_vec(), fell),
            };
            evals.push(eval(VictimKind::Original, a, Some(0.125), &r, &f));
        }
        let c = decide(&p, &evals).unwrap();
        assert_eq!(c[0].verdict, ClaimVerdict::False, "{c:?}");
        // FGSM falls in 9 more episodes of 10: the difference's interval is negative.
        assert!(c[0].detail.starts_with("false (1 of 27): flat: F(AGMR) - F(fgsm) [-"), "{}", c[0].detail);
        assert!(!c[0].detail.contains(';') && !c[0].detail.contains("inconclusive"), "{}", c[0].detail);
        assert!(c[0].detail.ends_with("untested: the run has no hill or obstacle terrain"), "{}", c[0].detail);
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
        let c = decide(&p, &flat).unwrap();
        assert_eq!(c[0].verdict, ClaimVerdict::Inconclusive, "flat alone: {c:?}");
        assert_eq!(c[0].detail, "defended drop smaller: all 1 paired 95% intervals | untested: the run has no hill or obstacle terrain");
        let evals = everywhere(&mut p, &flat);
        let c = decide(&p, &evals).unwrap();
        assert_eq!(c[0].verdict, ClaimVerdict::True, "{c:?}");
        // Fewer episodes in one evaluation cannot be paired: an error, not a verdict.
        let mut short = evals.clone();
        short[3].per_episode.pop();
        assert!(matches!(decide(&p, &short), Err(StatsError::Unpaired { a: 10, b: 9 })), "{:?}", decide(&p, &short));
    }
}
