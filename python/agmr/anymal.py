"""``agmr/Anymal-v0``: the Rust simulator as a registered Gymnasium env.

``gymnasium.make("agmr/Anymal-v0", terrain="hill")`` (after ``import agmr``)
or ``gymnasium.make_vec("agmr/Anymal-v0", num_envs=4, terrain="hill")``.

Seeding follows Gymnasium: ``reset(seed=s)`` seeds ``self.np_random`` with
``s``, and an unseeded reset draws the episode's reset seed from
``self.np_random``. A given seed is also the Rust env's reset seed, so
``reset(seed=agmr.env.eval_seed(0, k))`` starts episode k of ``repro eval
--seed 0`` (its robot perturbation and, on hill and obstacle, its terrain
instance) with the same bits.

Observations are the raw float32 34-vectors (normalise them with
:meth:`agmr.Victim.normalise`); actions are 12 finite values, PD targets
relative to the standing pose (the torques are clamped, the actions are
not, hence the unbounded spaces). ``terminated`` is a fall; ``truncated``
the env's own step limit (400), so the spec adds no TimeLimit.
"""

import gymnasium
import numpy as np
from gymnasium import spaces

from .env import _native

__all__ = ["AnymalEnv", "ID"]

ID = "agmr/Anymal-v0"
F32 = np.float32


class AnymalEnv(gymnasium.Env):
    """The robot on ``terrain`` ("flat", "hill" or "obstacle"). ``info`` of
    ``reset``: ``reset_seed``; of ``step``: ``vx`` (forward velocity, m/s),
    ``base_height`` (m) and ``steps`` (control steps of the episode)."""

    metadata = {"render_modes": []}

    def __init__(self, terrain: str = "flat", render_mode=None):
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r}: this env renders nothing (render_modes is empty)")
        self.render_mode = None
        self.terrain = terrain
        # The instance built here is replaced at every reset (terrains are
        # drawn per episode from the reset seed), so its seed does not matter.
        self._env = _native.Env(terrain, 0)
        self._reset = False
        self.observation_space = spaces.Box(-np.inf, np.inf, (_native.Env.OBS_DIM,), F32)
        self.action_space = spaces.Box(-np.inf, np.inf, (_native.Env.ACT_DIM,), F32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is None:
            seed = self.np_random.integers(0, 2**64, dtype=np.uint64)
        seed = int(seed)
        if seed >= 2**64:
            raise ValueError(f"seed {seed}: the env's reset seed is a u64, below 2**64")
        obs = np.array(self._env.reset(seed), dtype=F32)
        self._reset = True
        return obs, {"reset_seed": seed}

    def step(self, action):
        if not self._reset:
            raise gymnasium.error.ResetNeeded("call reset before step")
        a = np.asarray(action, dtype=F32)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action has shape {a.shape}, expected {self.action_space.shape}")
        obs, reward, _, fell, truncated, vx, height = self._env.step(a.tolist())
        info = {"vx": vx, "base_height": height, "steps": self._env.steps_taken()}
        return np.array(obs, dtype=F32), reward, fell, truncated and not fell, info
