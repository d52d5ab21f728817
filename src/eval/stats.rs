//! 95% percentile-bootstrap intervals over evaluation episodes, with the same
//! bits on every CPU, and the three-valued verdict of a claim.
//!
//! Definition (a reviewer can recompute every interval from it; see
//! `scripts/bootstrap.py`). Given n per-episode values x[0..n], B resamples
//! and an evaluation key k (the seed-tree node `root(seed)/eval`):
//!
//! 1. The stream is `ChaCha8Rng::from_seed(child(k, "bootstrap"))`, read as
//!    u64 words (`next_u64`: two consecutive 32-bit ChaCha outputs, the first
//!    as the low half).
//! 2. Resample b = 0..B draws n indices in turn, each by Lemire's
//!    multiply-shift with rejection: draw a word w, let m = w * n as a 128-bit
//!    product; if the low 64 bits of m are below 2^64 mod n, draw again;
//!    else the index is m >> 64. (Written here, not `gen_range`, whose method
//!    may change between rand versions.)
//! 3. Its statistic is `s = x[i_0] + x[i_1] + ... + x[i_{n-1}]` summed in draw
//!    order in f64, and s / n for a mean.
//! 4. The B statistics are sorted by `f64::total_cmp`; with sorted values
//!    `y[0..B]`, the percentile p is Hyndman and Fan's type 7 (numpy's default
//!    "linear"): `h = (B - 1) p, j = floor(h), y[j] + (h - j) (y[j+1] - y[j])`,
//!    with j and h - j computed exactly from integers (p = 1/40 and 39/40).
//! 5. The interval is [percentile 2.5, percentile 97.5].
//!
//! A paired interval of a difference bootstraps `d[k] = a[k] - b[k]`: the
//! evaluations of one run share their episode seeds, so episode k of two
//! evaluations differs only in what is compared. Every interval of a run
//! draws the same index stream (the same key, the same n and B), so all of
//! them see the same resampled sets of episodes.
//!
//! No transcendental function is used, only +, -, *, / and sorting, which
//! IEEE 754 fixes bit for bit.

use crate::seed::SeedKey;
use rand_chacha::rand_core::RngCore;
use serde::{Deserialize, Serialize};

/// The resamples per interval unless a spec says otherwise. 2000 is where
/// Efron and Tibshirani's advice for percentile intervals (1000-2000) ends:
/// the Monte Carlo error of a 2.5% percentile is then about
/// sqrt(0.025 * 0.975 / 2000) = 0.35 percentage points of the bootstrap
/// distribution, far below the sampling error of 10-50 episodes, and the
/// cost (B * n index draws) is negligible beside one episode.
pub const RESAMPLES: usize = 2000;

/// A closed interval [lo, hi]; written as the pair `(lo, hi)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "(f64, f64)", into = "(f64, f64)")]
pub(crate) struct Interval {
    /// Lower end (percentile 2.5 for a bootstrap interval).
    pub(crate) lo: f64,
    /// Upper end (percentile 97.5 for a bootstrap interval).
    pub(crate) hi: f64,
}

impl From<(f64, f64)> for Interval {
    fn from((lo, hi): (f64, f64)) -> Self {
        Interval { lo, hi }
    }
}

impl From<Interval> for (f64, f64) {
    fn from(i: Interval) -> Self {
        (i.lo, i.hi)
    }
}

/// Why an interval cannot be computed.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum StatsError {
    /// No per-episode values were given.
    #[error("a bootstrap needs at least one episode")]
    Empty,
    /// The number of resamples is zero.
    #[error("a bootstrap needs at least one resample")]
    NoResamples,
    /// A per-episode value is NaN or infinite.
    #[error("episode {index} has the non-finite value {value}")]
    NotFinite {
        /// The episode (0-based).
        index: usize,
        /// Its value.
        value: f64,
    },
    /// The two sides of a paired interval have different numbers of episodes.
    #[error("a paired bootstrap needs as many episodes on each side ({a} and {b})")]
    Unpaired {
        /// Episodes of the first side.
        a: usize,
        /// Episodes of the second side.
        b: usize,
    },
}

/// A seeded percentile bootstrap (the module doc defines it).
#[derive(Clone, Debug)]
pub(crate) struct Bootstrap {
    key: SeedKey,
    resamples: usize,
}

impl Bootstrap {
    /// The bootstrap of the evaluation with key `key` (its stream is the
    /// child `bootstrap` of that key).
    pub(crate) fn new(key: &SeedKey, resamples: usize) -> Self {
        Bootstrap { key: *key, resamples }
    }

    /// The interval of the mean of `xs`.
    pub(crate) fn mean(&self, xs: &[f64]) -> Result<Interval, StatsError> {
        self.interval(xs, true)
    }

    /// The interval of the sum of `xs` (of 0/1 fall indicators: the fall count).
    pub(crate) fn sum(&self, xs: &[f64]) -> Result<Interval, StatsError> {
        self.interval(xs, false)
    }

    /// The paired interval of mean(a) - mean(b): the mean of `a[k] - b[k]`.
    pub(crate) fn paired(&self, a: &[f64], b: &[f64]) -> Result<Interval, StatsError> {
        self.mean(&differences(a, b)?)
    }

    /// The interval of the mean of `xs` and the two-sided p-value of "the
    /// mean is 0": twice the smaller count of resampled means on either side
    /// of 0 (0 counting on both), as (count + 1) / (B + 1), the Monte Carlo
    /// p-value of Davison and Hinkley (1997, eq. 4.11), which is never 0.
    /// It inverts the percentile interval: p < 0.05 about when the 95%
    /// interval excludes 0.
    pub(crate) fn mean_test(&self, xs: &[f64]) -> Result<(Interval, f64), StatsError> {
        Ok(test_of(&self.statistics(xs, true)?))
    }

    /// [`Bootstrap::mean_test`] of values in groups (the episodes of each
    /// training chain): each resample draws as many groups as there are,
    /// with replacement, then each drawn group's values, with replacement;
    /// its statistic is the mean of the drawn groups' means. A two-level
    /// bootstrap: the spread between trainings and between episodes both
    /// enter the interval. With one group it is `mean_test`, draw for draw.
    pub(crate) fn grouped_mean_test(&self, groups: &[Vec<f64>]) -> Result<(Interval, f64), StatsError> {
        match groups {
            [] => return Err(StatsError::Empty),
            [one] => return self.mean_test(one),
            _ => {}
        }
        for g in groups {
            check(g)?;
        }
        if self.resamples == 0 {
            return Err(StatsError::NoResamples);
        }
        let k = groups.len() as u64;
        let mut rng = self.key.stream("bootstrap");
        let mut stats: Vec<f64> = (0..self.resamples)
            .map(|_| {
                let mut total = 0.0f64;
                for _ in 0..k {
                    let g = &groups[index_below(&mut rng, k) as usize];
                    let mut s = 0.0f64;
                    for _ in 0..g.len() {
                        s += g[index_below(&mut rng, g.len() as u64) as usize];
                    }
                    total += s / g.len() as f64;
                }
                total / k as f64
            })
            .collect();
        stats.sort_by(f64::total_cmp);
        Ok(test_of(&stats))
    }

    /// The B resampled statistics (sums, or means when `mean`), sorted.
    fn statistics(&self, xs: &[f64], mean: bool) -> Result<Vec<f64>, StatsError> {
        check(xs)?;
        if self.resamples == 0 {
            return Err(StatsError::NoResamples);
        }
        let n = xs.len();
        let mut rng = self.key.stream("bootstrap");
        let mut stats: Vec<f64> = (0..self.resamples)
            .map(|_| {
                let mut s = 0.0f64;
                for _ in 0..n {
                    s += xs[index_below(&mut rng, n as u64) as usize];
                }
                if mean {
                    s / n as f64
                } else {
                    s
                }
            })
            .collect();
        stats.sort_by(f64::total_cmp);
        Ok(stats)
    }

    fn interval(&self, xs: &[f64], mean: bool) -> Result<Interval, StatsError> {
        let s = self.statistics(xs, mean)?;
        Ok(Interval { lo: percentile(&s, 1, 40), hi: percentile(&s, 39, 40) })
    }
}

/// The 95% percentile interval of sorted resampled means `s` and the
/// two-sided p of "the mean is 0" (`Bootstrap::mean_test`'s rule).
fn test_of(s: &[f64]) -> (Interval, f64) {
    let below = s.partition_point(|&x| x <= 0.0);
    let above = s.len() - s.partition_point(|&x| x < 0.0);
    let p = (2.0 * (below.min(above) + 1) as f64 / (s.len() + 1) as f64).min(1.0);
    (Interval { lo: percentile(s, 1, 40), hi: percentile(s, 39, 40) }, p)
}

/// `a[k] - b[k]` of two evaluations over the same episodes (the values a
/// paired bootstrap resamples).
pub(crate) fn differences(a: &[f64], b: &[f64]) -> Result<Vec<f64>, StatsError> {
    if a.len() != b.len() {
        return Err(StatsError::Unpaired { a: a.len(), b: b.len() });
    }
    // A non-finite difference comes from a non-finite side: name that one.
    check(a)?;
    check(b)?;
    Ok(a.iter().zip(b).map(|(x, y)| x - y).collect())
}

fn check(xs: &[f64]) -> Result<(), StatsError> {
    if xs.is_empty() {
        return Err(StatsError::Empty);
    }
    match xs.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(StatsError::NotFinite { index, value: xs[index] }),
        None => Ok(()),
    }
}

/// An index in 0..n (n > 0) by Lemire's multiply-shift with rejection
/// ("Fast random integer generation in an interval", 2019): unbiased, and
/// defined here so the draws do not depend on the rand crate's version.
pub(crate) fn index_below(rng: &mut impl RngCore, n: u64) -> u64 {
    // 2^64 mod n: the low words below it would over-represent some indices.
    let reject = n.wrapping_neg() % n;
    loop {
        let m = rng.next_u64() as u128 * n as u128;
        if m as u64 >= reject {
            return (m >> 64) as u64;
        }
    }
}

/// The percentile num/den of `sorted` (non-empty, increasing) by type 7:
/// h = (len - 1) num / den, linear between the order statistics around h.
pub(crate) fn percentile(sorted: &[f64], num: usize, den: usize) -> f64 {
    let h = (sorted.len() - 1) * num;
    let (j, rem) = (h / den, h % den);
    if rem == 0 {
        return sorted[j];
    }
    let g = rem as f64 / den as f64;
    sorted[j] + g * (sorted[j + 1] - sorted[j])
}

/// The verdict of one of the paper's claims on a run (`report::claims`
/// decides it from the claim's comparisons).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) enum ClaimVerdict {
    /// The run's episodes bear the claim out.
    True,
    /// The run's episodes refute it.
    False,
    /// The episodes cannot decide.
    Inconclusive,
}

impl ClaimVerdict {
    /// Lower-case name, as in reports: "true", "false" or "inconclusive".
    pub(crate) fn name(self) -> &'static str {
        match self {
            ClaimVerdict::True => "true",
            ClaimVerdict::False => "false",
            ClaimVerdict::Inconclusive => "inconclusive",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Run seed 0's evaluation key, as a run with master seed 0 uses it.
    fn key() -> SeedKey {
        SeedKey::root(0).child("eval")
    }

    const R: [f64; 10] = [0.31, 0.27, 0.35, 0.12, 0.44, 0.29, 0.38, 0.05, 0.41, 0.33];
    const R2: [f64; 10] = [0.22, 0.30, 0.18, 0.10, 0.35, 0.31, 0.20, 0.02, 0.30, 0.29];
    /// A mean a little above 0: some resampled means below it.
    const NEAR: [f64; 10] = [0.3, -0.2, 0.25, -0.1, 0.05, -0.3, 0.2, 0.1, -0.15, 0.05];
    const FELL: [f64; 10] = [0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0];

    fn bits(i: Interval) -> (u64, u64) {
        (i.lo.to_bits(), i.hi.to_bits())
    }

    /// One group is the one-level test, draw for draw; with groups whose
    /// means differ, the spread between them widens the interval far past
    /// the one-level interval of all values together.
    #[test]
    fn the_grouped_test_resamples_groups_then_values() {
        let b = Bootstrap::new(&key(), 2000);
        let (i, p) = b.mean_test(&NEAR).unwrap();
        let (g, q) = b.grouped_mean_test(&[NEAR.to_vec()]).unwrap();
        assert_eq!((bits(i), p.to_bits()), (bits(g), q.to_bits()));

        let low: Vec<f64> = R.iter().map(|x| x * 0.01 + 0.1).collect();
        let high: Vec<f64> = R.iter().map(|x| x * 0.01 + 0.3).collect();
        let (g, q) = b.grouped_mean_test(&[low.clone(), high.clone()]).unwrap();
        let (i, _) = b.mean_test(&[low, high].concat()).unwrap();
        assert!(g.lo < 0.11 && g.hi > 0.29, "two groups drawn: {g:?}");
        assert!(i.hi - i.lo < 0.1, "values drawn alone: {i:?}");
        assert!(q < 0.01, "every resample is above 0: {q}");
        assert_eq!(b.grouped_mean_test(&[]), Err(StatsError::Empty));
        assert!(matches!(b.grouped_mean_test(&[vec![0.1], vec![f64::NAN]]), Err(StatsError::NotFinite { index: 0, .. })));
    }

    /// The bits `python3 scripts/bootstrap.py` computes from the module's
    /// definition (its own ChaCha8, seed tree, index rule and percentile).
    #[test]
    fn matches_the_independent_python_values() {
        let b = Bootstrap::new(&key(), RESAMPLES);
        assert_eq!(bits(b.mean(&R).unwrap()), (0x3fcc6a7ef9db22d2, 0x3fd73b645a1cac08));
        assert_eq!(bits(b.sum(&FELL).unwrap()), (0x0000000000000000, 0x4018000000000000));
        assert_eq!(bits(b.paired(&R, &R2).unwrap()), (0x3f9ba5e353f7ceda, 0x3fbc2a9930be0dee));
    }

    /// The exact bootstrap quantile of the sum over all n^n resamples (all
    /// equally likely): the smallest v with P(S <= v) >= p, and P(S < v),
    /// P(S <= v) to check that v is far from a jump's edge.
    fn exact(xs: &[i64], p: f64) -> (i64, f64, f64) {
        let n = xs.len();
        let mut sums = Vec::new();
        for mut t in 0..n.pow(n as u32) {
            let mut s = 0;
            for _ in 0..n {
                s += xs[t % n];
                t /= n;
            }
            sums.push(s);
        }
        sums.sort();
        let total = sums.len() as f64;
        let v = sums[(p * total).ceil() as usize - 1];
        let lt = sums.iter().filter(|&&s| s < v).count() as f64 / total;
        let le = sums.iter().filter(|&&s| s <= v).count() as f64 / total;
        (v, lt, le)
    }

    /// With many resamples the seeded bootstrap's percentiles are the exact
    /// bootstrap distribution's quantiles (integer data: every sum is exact,
    /// so equal resamples give equal bits).
    #[test]
    fn agrees_with_exact_enumeration() {
        let b = Bootstrap::new(&key(), 100_000);
        let a = [3i64, 1, 4, 1, 5];
        let d: Vec<i64> = a.iter().zip([0i64, 2, 3, 1, 2]).map(|(x, y)| x - y).collect();
        let f = |xs: &[i64]| xs.iter().map(|&x| x as f64).collect::<Vec<_>>();
        let cases = [
            (a.to_vec(), b.mean(&f(&a)).unwrap(), 5.0),
            (vec![0, 1, 0, 0, 1], b.sum(&[0.0, 1.0, 0.0, 0.0, 1.0]).unwrap(), 1.0),
            (d, b.paired(&f(&a), &[0.0, 2.0, 3.0, 1.0, 2.0]).unwrap(), 5.0),
        ];
        for (xs, got, div) in cases {
            for (p, end) in [(0.025, got.lo), (0.975, got.hi)] {
                let (v, lt, le) = exact(&xs, p);
                // 0.005 is 10 Monte Carlo standard deviations at 100,000 resamples.
                assert!(lt < p - 0.005 && le > p + 0.005, "{xs:?} p {p}: v {v} sits at a jump ({lt}, {le})");
                assert_eq!(end, v as f64 / div, "{xs:?} p {p}");
            }
        }
    }

    #[test]
    fn same_key_same_bits_other_key_other_interval() {
        let b = Bootstrap::new(&key(), RESAMPLES);
        assert_eq!(bits(b.mean(&R).unwrap()), bits(b.clone().mean(&R).unwrap()));
        let other = Bootstrap::new(&SeedKey::root(1).child("eval"), RESAMPLES).mean(&R).unwrap();
        assert_ne!(bits(b.mean(&R).unwrap()), bits(other));
        // The interval brackets the mean, and fewer resamples change it.
        let m = R.iter().sum::<f64>() / 10.0;
        let i = b.mean(&R).unwrap();
        assert!(i.lo < m && m < i.hi, "{i:?} vs {m}");
        assert_ne!(bits(Bootstrap::new(&key(), 500).mean(&R).unwrap()), bits(i));
    }

    #[test]
    fn bad_input_is_a_typed_error() {
        let b = Bootstrap::new(&key(), RESAMPLES);
        assert_eq!(b.mean(&[]), Err(StatsError::Empty));
        assert_eq!(b.sum(&[]), Err(StatsError::Empty));
        let e = b.mean(&[1.0, 2.0, f64::NAN]).unwrap_err();
        assert!(matches!(e, StatsError::NotFinite { index: 2, value } if value.is_nan()), "{e:?}");
        assert!(e.to_string().contains("episode 2"), "{e}");
        assert_eq!(b.sum(&[f64::INFINITY]), Err(StatsError::NotFinite { index: 0, value: f64::INFINITY }));
        assert_eq!(b.paired(&[1.0], &[1.0, 2.0]), Err(StatsError::Unpaired { a: 1, b: 2 }));
        assert_eq!(b.paired(&[1.0, 2.0], &[1.0, f64::NAN]).map_err(|e| matches!(e, StatsError::NotFinite { index: 1, .. })), Err(true));
        assert_eq!(Bootstrap::new(&key(), 0).mean(&[1.0]), Err(StatsError::NoResamples));
        // One episode: nothing to resample, the interval is the point.
        assert_eq!(b.mean(&[0.5]), Ok(Interval { lo: 0.5, hi: 0.5 }));
    }

    /// The test's interval is [`Bootstrap::mean`]'s; its p counts the
    /// resampled means on the far side of 0.
    #[test]
    fn the_test_counts_resamples_beyond_zero() {
        let b = Bootstrap::new(&key(), RESAMPLES);
        let (i, p) = b.mean_test(&R).unwrap();
        assert_eq!(bits(i), bits(b.mean(&R).unwrap()));
        // Every R is positive: no resampled mean reaches 0.
        assert_eq!(p, 2.0 / 2001.0);
        // Identical sides: every resampled difference is 0.
        assert_eq!(b.mean_test(&[0.0; 5]).unwrap().1, 1.0);
        // Centred values: both sides about half the resamples.
        let (_, p) = b.mean_test(&[-1.0, 1.0, -2.0, 2.0, -0.5, 0.5]).unwrap();
        assert!(p > 0.8, "{p}");
        let s = b.statistics(&NEAR, true).unwrap();
        let (_, p) = b.mean_test(&NEAR).unwrap();
        let below = s.iter().filter(|&&x| x <= 0.0).count();
        assert!(below > 0 && below < 1000, "{below}");
        assert_eq!(p, 2.0 * (below + 1) as f64 / 2001.0);
    }

    #[test]
    fn index_draws_are_in_range_and_cover_it() {
        let mut rng = key().stream("bootstrap");
        let mut seen = [0usize; 7];
        for _ in 0..7000 {
            seen[index_below(&mut rng, 7) as usize] += 1;
        }
        assert!(seen.iter().all(|&c| (850..1150).contains(&c)), "{seen:?}");
        assert_eq!(index_below(&mut rng, 1), 0);
    }

    #[test]
    fn percentile_is_type_7() {
        // numpy.percentile([1, 2, 4, 8], [2.5, 97.5]) = [1.075, 7.7].
        let y = [1.0, 2.0, 4.0, 8.0];
        assert!((percentile(&y, 1, 40) - 1.075).abs() < 1e-15 && (percentile(&y, 39, 40) - 7.7).abs() < 1e-15);
        assert_eq!(percentile(&[3.0], 1, 40), 3.0);
    }
}
