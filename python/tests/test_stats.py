"""The report's exact inference (src/report/exact.rs, through agmr_env)
against SciPy: the Clopper-Pearson interval of a fall proportion, the exact
McNemar test on discordant episodes, and Holm's step-down written out here.

The bootstrap intervals are not compared: SciPy's `bootstrap` draws its own
resamples, so its percentiles differ by Monte Carlo error; the Rust
bootstrap is checked bit for bit against scripts/bootstrap.py instead."""

import os

import pytest
from scipy.stats import binomtest

if os.environ.get("AGMR_ENV_REQUIRED"):
    import agmr_env
else:
    agmr_env = pytest.importorskip("agmr_env", reason="build it with `pip install python/env` (maturin)")

# SciPy inverts the binomial CDF with its beta quantile (boost), the Rust
# code by bisection on a mode-relative CDF: both near full double precision,
# so a few hundred ulps of a value near 1 is far more than either's error.
TOL = 1e-12

# (events, trials): no fall, every episode, the tracker's 4 of 4, small and
# large counts, and confidences other than 95%.
CASES = [(0, 50), (50, 50), (4, 4), (0, 4), (1, 50), (3, 10), (25, 50), (0, 1), (1, 1), (7, 400), (199, 400), (12, 1000)]


@pytest.mark.parametrize("k,n", CASES)
@pytest.mark.parametrize("confidence", [0.95, 0.9, 0.99])
def test_clopper_pearson_is_scipys_exact_interval(k, n, confidence):
    want = binomtest(k, n).proportion_ci(confidence_level=confidence, method="exact")
    lo, hi = agmr_env.clopper_pearson(k, n, confidence)
    assert lo == pytest.approx(want.low, abs=TOL) and hi == pytest.approx(want.high, abs=TOL)


def test_no_fall_of_50_has_a_real_upper_bound():
    lo, hi = agmr_env.clopper_pearson(0, 50)
    assert lo == 0.0 and 50 * hi == pytest.approx(3.556, abs=1e-3)


# (only a fell, only b fell): no discordant pair is p = 1 (SciPy needs n >= 1).
DISCORDANT = [(0, 4), (4, 0), (1, 9), (9, 1), (3, 3), (2, 5), (0, 1), (10, 30), (0, 12), (17, 18)]


@pytest.mark.parametrize("b,c", DISCORDANT)
def test_mcnemar_is_scipys_binomial_test_on_discordant_pairs(b, c):
    want = binomtest(b, b + c, 0.5, alternative="two-sided").pvalue
    assert agmr_env.mcnemar(b, c) == pytest.approx(want, rel=1e-12, abs=1e-300)


def test_mcnemar_of_the_tracker_case():
    assert agmr_env.mcnemar(0, 4) == 0.125
    assert binomtest(0, 4, 0.5, alternative="less").pvalue == 0.0625
    assert agmr_env.mcnemar(0, 0) == 1.0


def holm(ps):
    """Holm (1979): sort increasing, multiply the i-th (0-based) by m - i,
    cap at 1, and carry the running maximum."""
    m = len(ps)
    out, running = [0.0] * m, 0.0
    for rank, i in enumerate(sorted(range(m), key=lambda i: ps[i])):
        running = max(running, min(1.0, (m - rank) * ps[i]))
        out[i] = running
    return out


@pytest.mark.parametrize("ps", [
    [0.04, 0.01, 0.03, 0.5],
    [0.125, 1e-4, 1e-4, 0.0039, 1.0],
    [0.2, 0.2, 0.2],
    [0.001],
    [],
])
def test_holm_is_the_step_down_by_hand(ps):
    assert agmr_env.holm(ps) == pytest.approx(holm(ps), rel=1e-15, abs=0)


def test_bad_input_is_a_value_error():
    with pytest.raises(ValueError, match="5 events of 4 trials"):
        agmr_env.clopper_pearson(5, 4)
    with pytest.raises(ValueError, match="not a probability"):
        agmr_env.holm([0.5, 2.0])
