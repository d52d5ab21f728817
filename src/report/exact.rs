//! Exact inference on counts of episodes, and Holm's step-down adjustment,
//! for the tables and the claims (`report::claims`).
//!
//! - [`clopper_pearson`]: the exact (Clopper-Pearson) interval of a
//!   proportion, k falls of n episodes: the p with P(X >= k) = (1 - c) / 2
//!   and the p with P(X <= k) = (1 - c) / 2 for X ~ Binomial(n, p); 0 for
//!   k = 0 and 1 for k = n. Unlike a bootstrap, it does not collapse to a
//!   point when no episode falls (0 of 50: [0, 0.071]).
//! - [`mcnemar`]: the exact McNemar test of two evaluations over the same
//!   episodes: of the d = b + c discordant episodes (b where only the first
//!   fell, c where only the second), b ~ Binomial(d, 1/2) when both fall
//!   equally often; two-sided, p = min(1, 2 P(X <= min(b, c))), which is
//!   also SciPy's `binomtest` for p = 1/2 (a symmetric distribution).
//! - [`mcnemar_interval`]: the interval of b - c given d, d (2 pi - 1) for
//!   pi in the Clopper-Pearson interval of b of d: it excludes 0 exactly
//!   when the McNemar p is below 1 - c.
//! - [`holm`]: Holm's (1979) step-down adjusted p-values, valid under any
//!   dependence between the tests.
//!
//! Only +, -, *, / and comparisons (no transcendental function), so every
//! value has the same bits on every CPU, as in [`crate::eval::stats`].

/// Why an exact test or an adjustment cannot be computed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum ExactError {
    /// More successes than trials.
    #[error("{k} events of {n} trials")]
    Count {
        /// Events (falls).
        k: u64,
        /// Trials (episodes).
        n: u64,
    },
    /// A confidence level outside (0, 1).
    #[error("confidence {0} is not between 0 and 1")]
    Confidence(f64),
    /// A p-value outside [0, 1] (or NaN).
    #[error("p-value {index} is {value}, not a probability")]
    NotProbability {
        /// Its index in the family.
        index: usize,
        /// Its value.
        value: f64,
    },
}

/// P(X <= k) and P(X >= k) for X ~ Binomial(n, p). The probabilities are
/// computed relative to the mode's (set to 1, each neighbour by the ratio of
/// successive terms), so no term overflows and none that matters underflows,
/// for any n; the tails are then those sums over the total.
fn tails(k: u64, n: u64, p: f64) -> (f64, f64) {
    if p <= 0.0 {
        return (1.0, if k == 0 { 1.0 } else { 0.0 });
    }
    if p >= 1.0 {
        return (if k >= n { 1.0 } else { 0.0 }, 1.0);
    }
    let mode = (((n + 1) as f64 * p) as u64).min(n);
    let r = p / (1.0 - p);
    let mut t = vec![0.0f64; n as usize + 1];
    t[mode as usize] = 1.0;
    for i in mode..n {
        t[i as usize + 1] = t[i as usize] * ((n - i) as f64 / (i + 1) as f64) * r;
    }
    for i in (1..=mode).rev() {
        t[i as usize - 1] = t[i as usize] * (i as f64 / (n - i + 1) as f64) / r;
    }
    let total: f64 = t.iter().sum();
    let k = k as usize;
    let le: f64 = t[..=k].iter().sum();
    let ge: f64 = t[k..].iter().sum();
    ((le / total).min(1.0), (ge / total).min(1.0))
}

/// The p in (0, 1) where the decreasing `above(p)` turns false, by
/// bisection to the last bit.
fn root(above: impl Fn(f64) -> bool) -> f64 {
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    loop {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            return mid;
        }
        if above(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
}

fn check(k: u64, n: u64, confidence: f64) -> Result<(), ExactError> {
    if k > n {
        return Err(ExactError::Count { k, n });
    }
    if !(confidence > 0.0 && confidence < 1.0) {
        return Err(ExactError::Confidence(confidence));
    }
    Ok(())
}

/// The exact (Clopper-Pearson) interval of the proportion of `k` events in
/// `n` trials at `confidence` (e.g. 0.95); [0, 1] for no trial.
pub fn clopper_pearson(k: u64, n: u64, confidence: f64) -> Result<(f64, f64), ExactError> {
    check(k, n, confidence)?;
    let tail = (1.0 - confidence) / 2.0;
    // P(X >= k) increases with p, P(X <= k) decreases.
    let lo = if k == 0 { 0.0 } else { root(|p| tails(k, n, p).1 < tail) };
    let hi = if k == n { 1.0 } else { root(|p| tails(k, n, p).0 > tail) };
    Ok((lo, hi))
}

/// The two-sided exact McNemar p-value of `b` episodes where only the first
/// evaluation fell against `c` where only the second did (1 without
/// discordant episodes).
pub fn mcnemar(b: u64, c: u64) -> f64 {
    let d = b + c;
    if d == 0 {
        return 1.0;
    }
    (2.0 * tails(b.min(c), d, 0.5).0).min(1.0)
}

/// The interval of `b - c` (the difference of the two evaluations' fall
/// counts) given the `b + c` discordant episodes, at `confidence`.
pub fn mcnemar_interval(b: u64, c: u64, confidence: f64) -> Result<(f64, f64), ExactError> {
    let d = b + c;
    if d == 0 {
        check(0, 0, confidence)?;
        return Ok((0.0, 0.0));
    }
    let (lo, hi) = clopper_pearson(b, d, confidence)?;
    let d = d as f64;
    Ok((d * (2.0 * lo - 1.0), d * (2.0 * hi - 1.0)))
}

/// Holm's step-down adjusted p-values of one family, in the order given:
/// with the raw p-values sorted increasing, p_(i) adjusted is the largest
/// of min(1, (m - j) p_(j)) over j <= i (0-based). Ties keep their order.
pub fn holm(ps: &[f64]) -> Result<Vec<f64>, ExactError> {
    if let Some(index) = ps.iter().position(|p| !(0.0..=1.0).contains(p)) {
        return Err(ExactError::NotProbability { index, value: ps[index] });
    }
    let m = ps.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&i, &j| ps[i].total_cmp(&ps[j]));
    let mut out = vec![0.0; m];
    let mut running = 0.0f64;
    for (rank, &i) in order.iter().enumerate() {
        running = running.max(((m - rank) as f64 * ps[i]).min(1.0));
        out[i] = running;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Values of SciPy 1.17.1 (python/tests/test_stats.py compares many more).
    #[test]
    fn clopper_pearson_matches_scipy() {
        let close = |(a, b): (f64, f64), (x, y): (f64, f64)| (a - x).abs() < 1e-12 && (b - y).abs() < 1e-12;
        // binomtest(0, 50).proportion_ci(method="exact"): 1 - 0.025^(1/50).
        let z = clopper_pearson(0, 50, 0.95).unwrap();
        assert!(close(z, (0.0, 0.07112173646420458)), "{z:?}");
        assert!((z.1 * 50.0 - 3.556).abs() < 1e-3, "{z:?}");
        let h = clopper_pearson(50, 50, 0.95).unwrap();
        assert!(close(h, (0.9288782635357954, 1.0)), "{h:?}");
        let m = clopper_pearson(3, 10, 0.95).unwrap();
        assert!(close(m, (0.06673951117773447, 0.652452850060008)), "{m:?}");
        assert_eq!(clopper_pearson(0, 0, 0.95), Ok((0.0, 1.0)));
    }

    #[test]
    fn mcnemar_is_the_doubled_smaller_binomial_tail() {
        // 0 against 4 discordant falls: one-sided 1/16, two-sided 1/8.
        assert_eq!(mcnemar(0, 4), 0.125);
        assert_eq!(mcnemar(4, 0), 0.125);
        assert_eq!(mcnemar(0, 0), 1.0);
        assert_eq!(mcnemar(3, 3), 1.0);
        // 2 P(X <= 1) for d = 10: 2 * 11 / 1024.
        assert!((mcnemar(1, 9) - 22.0 / 1024.0).abs() < 1e-15);
        let (lo, hi) = mcnemar_interval(0, 4, 0.95).unwrap();
        assert!(lo == -4.0 && hi > 0.0, "{lo} {hi}");
        let (lo, hi) = mcnemar_interval(9, 1, 0.95).unwrap();
        assert!(lo > 0.0 && hi < 10.0, "{lo} {hi}");
        assert_eq!(mcnemar_interval(0, 0, 0.95), Ok((0.0, 0.0)));
    }

    #[test]
    fn holm_steps_down_and_keeps_order() {
        let got = holm(&[0.04, 0.01, 0.03, 0.5]).unwrap();
        // Sorted 0.01, 0.03, 0.04, 0.5: 0.04, 0.09, max(0.09, 0.08), 0.5.
        let want = [0.09, 0.04, 0.09, 0.5];
        assert!(got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-15), "{got:?}");
        assert_eq!(holm(&[0.6, 0.6]).unwrap(), vec![1.0, 1.0]);
        assert_eq!(holm(&[]).unwrap(), Vec::<f64>::new());
    }

    #[test]
    fn bad_input_is_a_typed_error() {
        assert_eq!(clopper_pearson(3, 2, 0.95), Err(ExactError::Count { k: 3, n: 2 }));
        assert_eq!(clopper_pearson(1, 2, 1.0), Err(ExactError::Confidence(1.0)));
        assert!(matches!(clopper_pearson(1, 2, f64::NAN), Err(ExactError::Confidence(_))));
        assert!(matches!(holm(&[0.1, f64::NAN]), Err(ExactError::NotProbability { index: 1, .. })));
        assert_eq!(holm(&[1.5]), Err(ExactError::NotProbability { index: 0, value: 1.5 }));
    }

    /// Large n: the mode-relative terms neither overflow nor lose the tail.
    #[test]
    fn tails_hold_for_many_trials() {
        let (le, ge) = tails(50_000, 100_000, 0.5);
        assert!((le - ge).abs() < 1e-12 && le > 0.5, "{le} {ge}");
        let (lo, hi) = clopper_pearson(10, 100_000, 0.95).unwrap();
        assert!(lo < 1e-4 && hi > 1e-4 && hi < 2e-4, "{lo} {hi}");
    }
}
