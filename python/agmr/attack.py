"""The attacks' shared numerics (src/attack/mod.rs), for your own attacks.

Observations are NORMALISED (what :meth:`agmr.Victim.normalise` returns) and
the budget ``eps`` is in those units; the ball is the L-inf ball around the
true state ``s``, with no [0, 1] clamp.
"""

import numpy as np

__all__ = ["project", "sign", "sign_step"]

F32 = np.float32


def project(s, x, eps) -> np.ndarray:
    """``x`` projected onto the L-inf ball of radius ``eps`` around ``s`` so
    that the float32 difference ``y - s`` lies in ``[-eps, eps]`` EXACTLY.

    The recipe (bit for bit the Rust ``project``): values with ``x - s``
    already inside are returned unchanged; otherwise ``y = s + clamp(x - s,
    -eps, eps)`` (a NaN difference gives ``y = s``), and because ``s + d``
    rounds, ``y`` is moved one ulp towards ``s`` while ``y - s`` is still
    outside. A plain ``s + clip(x - s, -eps, eps)`` lands one ulp outside on
    a few percent of elements.
    """
    s = np.asarray(s, dtype=F32)
    x = np.asarray(x, dtype=F32)
    eps = F32(eps)
    d = x - s
    inside = (d <= eps) & (d >= -eps)
    y = s + np.where(d > eps, eps, np.where(d < -eps, -eps, F32(0)))
    while True:
        over = ~inside & (y - s > eps)
        if not over.any():
            break
        y = np.where(over, np.nextafter(y, F32(-np.inf)), y)
    while True:
        under = ~inside & (y - s < -eps)
        if not under.any():
            break
        y = np.where(under, np.nextafter(y, F32(np.inf)), y)
    return np.where(inside, x, y)


def sign(x) -> np.ndarray:
    """1 for x > 0, -1 for x < 0, 0 for 0 and NaN (numpy's sign gives NaN for NaN)."""
    x = np.asarray(x, dtype=F32)
    return np.where(x > 0, F32(1), np.where(x < 0, F32(-1), F32(0)))


def sign_step(s, adv, direction, step, eps) -> np.ndarray:
    """One FGSM/PGD step: ``project(s, adv + step * sign(direction), eps)``."""
    adv = np.asarray(adv, dtype=F32)
    return project(s, adv + F32(step) * sign(direction), eps)
