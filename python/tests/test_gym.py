"""agmr/Anymal-v0: a registered gymnasium.Env that Gymnasium's own checker
passes, whose seeded episodes are `repro eval`'s, and which vectorises."""

import os
import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import agmr
from conftest import ROOT, VICTIMS

if os.environ.get("AGMR_ENV_REQUIRED"):
    import agmr_env  # noqa: F401  (scripts/test builds it: a missing module is a failure there)
else:
    pytest.importorskip("agmr_env", reason="build it with `pip install python/env` (maturin)")
from agmr.anymal import ID, AnymalEnv  # noqa: E402
from agmr.env import AgmrEnv, eval_seed  # noqa: E402

F32 = np.float32
# What the checker says of unbounded Box spaces: the raw observations and
# the PD-target actions have no bounds, so these are the only warnings.
UNBOUNDED = ("minimum value is -infinity", "maximum value is infinity", "symmetric and normalized space")


@pytest.mark.parametrize("terrain", ["flat", "hill", "obstacle"])
def test_gymnasium_checker_passes(terrain):
    env = gymnasium.make(ID, terrain=terrain)
    assert isinstance(env.unwrapped, AnymalEnv) and isinstance(env.unwrapped, gymnasium.Env)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    others = [str(w.message) for w in caught if not any(u in str(w.message) for u in UNBOUNDED)]
    assert not others
    env.close()


def test_seeded_episode_is_repro_eval_episode(record):
    """The victim on hill from reset(seed=eval_seed(0, k)) sees the raw
    observations `repro eval` recorded for its episode k, to the bit."""
    rec = agmr.read_records(record("hill"))
    v = agmr.load_victim(VICTIMS / "hill.safetensors")
    env = gymnasium.make(ID, terrain="hill")
    k = 1
    obs, info = env.reset(seed=eval_seed(0, k))
    assert info["reset_seed"] == eval_seed(0, k)
    seen, done = [obs], False
    while not done:
        obs, reward, terminated, truncated, info = env.step(v.actor(v.normalise(obs[None]))[0])
        done = terminated or truncated
        if not done:
            seen.append(obs)
    want = rec.obs_raw[rec.episode == k]
    got = np.stack(seen)
    assert got.shape == want.shape and np.array_equal(got.view(np.uint32), want.view(np.uint32))
    assert info["steps"] == len(want)


def test_unseeded_reset_draws_from_np_random():
    env = AnymalEnv("flat")
    _, info = env.reset(seed=5)
    assert info["reset_seed"] == 5
    rng = np.random.default_rng(5)
    for _ in range(2):
        want = int(rng.integers(0, 2**64, dtype=np.uint64))
        obs, info = env.reset()
        assert info["reset_seed"] == want
        assert np.array_equal(obs, AgmrEnv("flat").reset(seed=want)[0])


@pytest.mark.parametrize("mode", ["sync", "make_vec"])
def test_vector_env(mode):
    n = 3
    if mode == "sync":
        vec = gymnasium.vector.SyncVectorEnv([lambda: gymnasium.make(ID, terrain="hill") for _ in range(n)])
    else:
        vec = gymnasium.make_vec(ID, num_envs=n, vectorization_mode="sync", terrain="hill")
    obs, info = vec.reset(seed=7)
    # Gymnasium seeds sub-env i with seed + i.
    assert obs.shape == (n, 34) and obs.dtype == F32 and list(info["reset_seed"]) == [7, 8, 9]
    for i in range(n):
        assert np.array_equal(obs[i], AgmrEnv("hill").reset(seed=7 + i)[0])
    obs, reward, terminated, truncated, info = vec.step(np.zeros((n, 12), F32))
    assert obs.shape == (n, 34) and reward.shape == (n,) and not terminated.any() and not truncated.any()
    assert list(info["steps"]) == [1] * n
    vec.close()


def test_refusals():
    with pytest.raises(ValueError, match="renders nothing"):
        AnymalEnv("flat", render_mode="human")
    with pytest.raises(ValueError):
        gymnasium.make(ID, terrain="moon")
    env = AnymalEnv("flat")
    with pytest.raises(gymnasium.error.ResetNeeded):
        env.step(np.zeros(12, F32))
    with pytest.raises(ValueError, match="below 2\\*\\*64"):
        env.reset(seed=2**64)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(11, F32))


def test_import_agmr_registers_and_needs_neither_gymnasium_nor_agmr_env():
    assert ID in gymnasium.registry
    # With both modules unimportable the numpy-only parts still load a victim.
    code = ("import sys; sys.modules['gymnasium'] = None; sys.modules['agmr_env'] = None\n"
            "import agmr; v = agmr.load_victim(sys.argv[1]); print(v.actor.input_dim)")
    out = subprocess.run([sys.executable, "-c", code, str(VICTIMS / "flat.safetensors")], cwd=ROOT / "python",
                         check=True, capture_output=True, text=True).stdout
    assert out.strip() == "34"
