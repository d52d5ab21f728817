"""The projection onto the eps-ball: the vectorised recipe equals a scalar
transcription of the Rust `project`, and its differences are inside exactly."""

import numpy as np

import agmr

F32 = np.float32


def project_scalar(s, x, eps):
    """src/attack/mod.rs `project`, line by line, on numpy float32 scalars."""
    d = x - s
    if d <= eps and d >= -eps:
        return x
    d = eps if d > eps else (-eps if d < -eps else F32(0))
    y = s + d
    while y - s > eps:
        y = np.nextafter(y, F32(-np.inf))
    while y - s < -eps:
        y = np.nextafter(y, F32(np.inf))
    return y


def cases(n=20000, seed=0):
    rng = np.random.default_rng(seed)
    s = (rng.normal(size=n) * np.exp(rng.uniform(-3, 3, size=n))).astype(F32)
    x = (s + rng.uniform(-0.5, 0.5, size=n)).astype(F32)
    return s, x


def test_vectorised_equals_the_scalar_recipe():
    eps = F32(0.125)
    s, x = cases()
    s[:3], x[:3] = F32(1), [F32(np.nan), F32(np.inf), F32(-np.inf)]
    y = agmr.project(s, x, eps)
    want = np.array([project_scalar(a, b, eps) for a, b in zip(s, x)], dtype=F32)
    assert np.array_equal(y.view(np.uint32), want.view(np.uint32))
    assert y[0] == s[0], "a NaN step stays at the true state"


def test_differences_are_inside_exactly_where_a_plain_clamp_is_not():
    eps = F32(0.125)
    s, x = cases(seed=1)
    y = agmr.project(s, x, eps)
    assert np.all(np.abs(y - s) <= eps)
    naive = s + np.clip(x - s, -eps, eps)
    assert np.any(np.abs(naive - s) > eps), "the test cases exercise the rounding the recipe corrects"
    inside = np.abs(x - s) <= eps
    assert np.array_equal(y[inside], x[inside])


def test_sign_and_sign_step():
    assert np.array_equal(agmr.sign([2, -0.5, 0, np.nan]), F32([1, -1, 0, 0]))
    s = F32([0, 0, 0])
    adv = agmr.sign_step(s, s, F32([1, -1, 0]), 0.2, 0.125)
    assert np.array_equal(adv, F32([0.125, -0.125, 0]))
