"""The compiled environment and attacks (python/env) give the CLI's bits: a
Python rollout hashes as `repro sim`'s, and a Python evaluation loop with
the numpy victim reproduces `repro eval --record`."""

import hashlib
import os
import re
import subprocess

import numpy as np
import pytest

import agmr
from conftest import ADVERSARIES, VICTIMS

if os.environ.get("AGMR_ENV_REQUIRED"):
    import agmr_env  # noqa: F401  (scripts/test builds it: a missing module is a failure there)
else:
    pytest.importorskip("agmr_env", reason="build it with `pip install python/env` (maturin)")
from agmr.env import AgmrEnv, Attack, eval_seed, sim_seed  # noqa: E402

F32 = np.float32


def canonical(x) -> bytes:
    """src/hash.rs: little-endian f32 bits, -0.0 as +0.0, every NaN as 0x7fc00000."""
    b = np.asarray(x, dtype=F32).ravel().view(np.uint32).copy()
    v = np.asarray(x, dtype=F32).ravel()
    b[v == 0] = 0
    b[np.isnan(v)] = 0x7FC00000
    return b.astype("<u4").tobytes()


def sim_hash(repro, terrain: str, envs: int, steps: int) -> str:
    out = subprocess.run([str(repro), "sim", "--terrain", terrain, "--seed", "0", "--steps", str(steps),
                          "--policy", "zero", "--envs", str(envs), "--threads", "1"],
                         check=True, capture_output=True, text=True).stdout
    return re.search(r'hash: "([0-9a-f]{64})"', out).group(1)


@pytest.mark.parametrize("terrain", ["flat", "hill", "obstacle"])
def test_rollout_hash_equals_repro_sim(repro, terrain):
    """Two envs, 500 steps: every env resets once at the step limit (or on a fall)."""
    envs, steps = 2, 500
    sims = [AgmrEnv(terrain, seed=0) for _ in range(envs)]
    episodes = [0] * envs
    h = hashlib.sha256()
    for i, e in enumerate(sims):
        obs, _ = e.reset(seed=sim_seed(0, 0, env=i))
        episodes[i] = 1
        h.update(canonical(obs))
    zero = np.zeros(12, F32)
    resets = 0
    for _ in range(steps):
        out = [e.step(zero) for e in sims]
        for i, (obs, reward, terminated, truncated, info) in enumerate(out):
            if terminated or truncated:
                obs, _ = sims[i].reset(seed=sim_seed(0, episodes[i], env=i))
                episodes[i] += 1
                resets += 1
            h.update(canonical(obs))
        h.update(canonical([o[1] for o in out]))
        h.update(bytes(int(o[2] or o[3]) for o in out))
    assert resets >= envs
    assert h.hexdigest() == sim_hash(repro, terrain, envs, steps)


def evaluate(terrain: str, episodes: int, victim, attack=None):
    """`repro eval`'s loop (src/eval/mod.rs): all episodes side by side, the
    running ones batched in episode order at every step."""
    envs = [AgmrEnv(terrain, seed=0) for _ in range(episodes)]
    obs = [e.reset(seed=eval_seed(0, k))[0] for k, e in enumerate(envs)]
    active = list(range(episodes))
    rows = {"obs_raw": [], "obs_adv": [], "action": []}
    while active:
        raw = np.stack([obs[k] for k in active])
        z = victim.normalise(raw)
        adv = z if attack is None else attack.perturb(z)[0]
        act = victim.actor(adv)
        for name, x in zip(rows, (raw, adv, act)):
            rows[name].append(x)
        still = []
        for k, a in zip(active, act):
            obs[k], _, terminated, truncated, _ = envs[k].step(a)
            if not (terminated or truncated):
                still.append(k)
        active = still
    return {k: np.concatenate(v) for k, v in rows.items()}


@pytest.fixture(scope="session")
def learned_files(repro, tmp_path_factory):
    """Small SA-RL, PA-AD and robust Sarsa networks for the committed flat victim (`repro train-sarl` / `train-paad` / `train-sarsa`)."""
    files = {}
    for method in ["sarl", "paad", "sarsa"]:
        out = tmp_path_factory.mktemp(method)
        subprocess.run([str(repro), f"train-{method}", "--victim", str(VICTIMS / "flat.safetensors"), "--terrain", "flat",
                        "--iterations", "2", "--envs", "4", "--steps", "40", "--threads", "1", "--out", str(out)],
                       check=True, capture_output=True)
        files[method] = out / f"{method}.safetensors"
    return files


@pytest.mark.parametrize("terrain,attack", [("hill", "none"), ("flat", "pgd"), ("obstacle", "agmr"), ("flat", "critic"),
                                            ("flat", "sarl"), ("flat", "paad"), ("flat", "sarsa")])
def test_python_evaluation_equals_repro_eval(record, learned_files, terrain, attack):
    episodes = int(os.environ.get("AGMR_TEST_EPISODES", "10"))
    v = agmr.load_victim(VICTIMS / f"{terrain}.safetensors")
    adversary = {"agmr": ADVERSARIES / terrain / "iter-000075.safetensors", **learned_files}.get(attack)
    att = None if attack == "none" else Attack(attack, VICTIMS / f"{terrain}.safetensors", adversary=adversary)
    got = evaluate(terrain, episodes, v, att)
    rec = agmr.read_records(record(terrain, attack, adversary))
    for name, x in got.items():
        want = rec.tensors[name]
        assert x.shape == want.shape and np.array_equal(x.view(np.uint32), want.view(np.uint32)), name


def test_spaces_and_errors():
    e = AgmrEnv("flat")
    obs, info = e.reset()
    assert e.observation_space.contains(obs) and obs.dtype == F32 and info["reset_seed"] == sim_seed(0, 0)
    with pytest.raises(ValueError):
        e.step(np.zeros(11, F32))
    with pytest.raises(ValueError):
        e.step(np.full(12, np.nan, F32))
    with pytest.raises(ValueError):
        AgmrEnv("moon")
    with pytest.raises(ValueError):
        Attack("agmr", VICTIMS / "flat.safetensors")
