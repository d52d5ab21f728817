"""A Gymnasium-style environment and the attacks, from the compiled module
``agmr_env`` (python/env, built with maturin): the Rust simulator itself, so
rollouts have the bits of ``repro sim`` and ``repro eval``.

``reset(seed=k)`` takes a reset seed as the Rust env does; without one, the
env's own seeds are used: episode k of env 0 of ``repro sim --seed SEED``
(``derive_seed(SEED, ["sim", "env/0"], f"episode/{k}")``).
"""

import numpy as np

try:
    import agmr_env as _native
except ImportError as e:  # pragma: no cover - depends on the install
    raise ImportError("agmr.env needs the compiled module agmr_env: `pip install python/env` (maturin)") from e

__all__ = ["AgmrEnv", "Attack", "Box", "derive_seed", "eval_seed", "sim_seed"]

F32 = np.float32
derive_seed = _native.derive_seed


def sim_seed(seed: int, k: int, env: int = 0) -> int:
    """The reset seed of episode ``k`` of env ``env`` in ``repro sim --seed seed``."""
    return derive_seed(seed, ["sim", f"env/{env}"], f"episode/{k}")


def eval_seed(seed: int, k: int) -> int:
    """The reset seed of episode ``k`` of ``repro eval --seed seed``."""
    return derive_seed(seed, ["eval"], f"episode/{k}")


try:
    from gymnasium.spaces import Box
except ImportError:
    class Box:
        """The part of ``gymnasium.spaces.Box`` this env needs (used without gymnasium)."""

        def __init__(self, low, high, shape, dtype):
            self.low = np.full(shape, low, dtype=dtype)
            self.high = np.full(shape, high, dtype=dtype)
            self.shape, self.dtype = tuple(shape), np.dtype(dtype)

        def contains(self, x) -> bool:
            x = np.asarray(x)
            return x.shape == self.shape and bool(np.all((x >= self.low) & (x <= self.high)))


class AgmrEnv:
    """``reset(seed) -> (obs, info)`` and ``step(action) -> (obs, reward,
    terminated, truncated, info)``: terminated on a fall, truncated at the
    step limit. Observations are the raw float32 34-vectors (normalise them
    with :meth:`agmr.Victim.normalise`); actions are 12 finite values, PD
    targets relative to the standing pose."""

    observation_space = Box(-np.inf, np.inf, (_native.Env.OBS_DIM,), F32)
    action_space = Box(-np.inf, np.inf, (_native.Env.ACT_DIM,), F32)
    obs_names = tuple(_native.obs_names())

    def __init__(self, terrain: str, seed: int = 0):
        self.env = _native.Env(terrain, seed)
        self.seed = seed
        self.episodes = 0

    def reset(self, seed=None, options=None):
        if seed is None:
            seed = sim_seed(self.seed, self.episodes)
        self.episodes += 1
        return np.array(self.env.reset(int(seed)), dtype=F32), {"reset_seed": int(seed)}

    def step(self, action):
        a = np.asarray(action, dtype=F32)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action has shape {a.shape}, expected {self.action_space.shape}")
        obs, reward, done, fell, truncated, vx, height = self.env.step(a.tolist())
        info = {"done": done, "vx": F32(vx), "base_height": F32(height)}
        return np.array(obs, dtype=F32), F32(reward), fell, truncated and not fell, info


class Attack:
    """The attack of ``repro eval --attack name --eps eps --seed seed`` on the
    victim file ``victim`` (``adversary``: AGMR's mask network file).
    ``perturb(obs)`` takes normalised observations [n, 34] and returns
    ``(obs_adv, mask, beta)`` (mask and beta None except for AGMR); its random
    stream advances per call, so calls in ``repro eval``'s batches (all
    running episodes of a step, in episode order) give its bits."""

    def __init__(self, name: str, victim, eps: float = 0.125, seed: int = 0, adversary=None):
        self.attack = _native.Attack(name, str(victim), float(F32(eps)), seed, None if adversary is None else str(adversary))

    def perturb(self, obs):
        obs = np.atleast_2d(np.asarray(obs, dtype=F32))
        adv, mask, beta = self.attack.perturb(obs.ravel().tolist())
        shape = obs.shape
        return (np.array(adv, dtype=F32).reshape(shape),
                None if mask is None else np.array(mask, dtype=F32).reshape(shape),
                None if beta is None else np.array(beta, dtype=F32))
