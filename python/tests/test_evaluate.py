"""agmr.evaluate runs `repro eval`'s protocol with a Python attack: the
built-in PGD passed in as a callable gives `repro eval --attack pgd`'s
numbers to the bit, the identity gives `--attack none`'s, and a
perturbation that leaves the eps-ball stops it with an error naming the
episode and the step. A Python policy acts in the victim's place under our
attacks (a learned defence): the victim's own actor in numpy gives `repro
eval`'s bits, another policy other numbers, and a policy's bad actions or a
policy without a victim file are refused with errors that say why."""

import os
import subprocess

import numpy as np
import pytest

import agmr
from conftest import EPISODES, VICTIMS

if os.environ.get("AGMR_ENV_REQUIRED"):
    import agmr_env  # noqa: F401  (scripts/test builds it: a missing module is a failure there)
else:
    pytest.importorskip("agmr_env", reason="build it with `pip install python/env` (maturin)")
from agmr.env import AgmrEnv, Attack  # noqa: E402

F32 = np.float32
EPS = 0.125


def repro_eval(repro, terrain: str, attack: str, seed: int = 0) -> dict:
    """What `repro eval` prints (RON), parsed."""
    out = subprocess.run([str(repro), "eval", "--victim", str(VICTIMS / f"{terrain}.safetensors"), "--terrain", terrain,
                          "--episodes", str(EPISODES), "--threads", "1", "--attack", attack, "--eps", str(EPS),
                          "--seed", str(seed)], check=True, capture_output=True, text=True).stdout
    return agmr.ron.loads(out)


def assert_same(ev, rep: dict):
    """Every number `repro eval` prints, bit for bit (f64 compared as Python floats; the f32 one as f32)."""
    assert ev.episodes == rep["episodes"] == EPISODES
    assert ev.r == (rep["reward_mean"], rep["reward_std"])
    assert ev.v == (rep["velocity_mean"], rep["velocity_std"])
    assert ev.f == rep["falls"]
    assert ev.ci == {k: tuple(rep["intervals"][k]) for k in ("r", "v", "f")}
    assert ev.f_exact == tuple(rep["falls_exact"])
    assert F32(ev.max_abs_perturbation) == F32(rep["max_abs_perturbation"])


def test_pgd_as_a_callable_equals_repro_eval(repro):
    att = Attack("pgd", VICTIMS / "flat.safetensors", eps=EPS, seed=0)

    def pgd(obs, victim, rng):
        return att.perturb(obs)[0]

    ev = agmr.evaluate(VICTIMS / "flat.safetensors", pgd, terrain="flat", episodes=EPISODES, seed=0, eps=EPS, threads=1)
    rep = repro_eval(repro, "flat", "pgd")
    assert_same(ev, rep)
    # PGD moves the victim: a vacuous equality (both clean) would not do.
    assert ev.attack == "pgd" and ev.eps == EPS and ev.max_abs_perturbation > 0


def test_identity_equals_repro_eval_none(repro):
    ev = agmr.evaluate(VICTIMS / "hill.safetensors", lambda obs, victim, rng: obs, terrain="hill", episodes=EPISODES,
                       seed=3, eps=EPS, threads=1, name="identity")
    assert_same(ev, repro_eval(repro, "hill", "none", seed=3))
    clean = agmr.evaluate(VICTIMS / "hill.safetensors", terrain="hill", episodes=EPISODES, seed=3, threads=1)
    assert clean.attack == "none" and clean.eps is None and (clean.r, clean.v, clean.ci) == (ev.r, ev.v, ev.ci)
    assert [e["steps"] for e in clean.per_episode] == [e["steps"] for e in ev.per_episode]


def test_leaving_the_ball_names_episode_and_step():
    calls = []

    def leaky(obs, victim, rng):
        calls.append(len(obs))
        adv = obs.copy()
        if len(calls) == 3:
            adv[2, 5] += F32(2 * EPS)
        return adv

    name = AgmrEnv.obs_names[5]
    with pytest.raises(agmr.PerturbationError, match=rf"episode 2, step 3: the attack moved {name} .*eps-ball of radius 0.125"):
        agmr.evaluate(VICTIMS / "flat.safetensors", leaky, terrain="flat", episodes=4, eps=EPS, threads=1)
    assert len(calls) == 3


def test_refused_perturbations():
    flat = VICTIMS / "flat.safetensors"
    with pytest.raises(agmr.PerturbationError, match=r"episode 0, step 1: .* to NaN \(by NaN\)"):
        agmr.evaluate(flat, lambda obs, v, rng: np.full_like(obs, np.nan), terrain="flat", episodes=2, threads=1)
    with pytest.raises(agmr.PerturbationError, match=r"step 1: the attack returned shape \(34,\)"):
        agmr.evaluate(flat, lambda obs, v, rng: obs[0], terrain="flat", episodes=2, threads=1)

    def raises(obs, v, rng):
        raise KeyError("the attack's own error")

    # The callable's own exception comes back as itself.
    with pytest.raises(KeyError, match="the attack's own error"):
        agmr.evaluate(flat, raises, terrain="flat", episodes=2, threads=1)
    with pytest.raises(TypeError, match="path of a victim file"):
        agmr.evaluate(agmr.load_victim(flat), lambda obs, v, rng: obs, terrain="flat", episodes=2)
    with pytest.raises(TypeError, match="callable"):
        agmr.evaluate(flat, 3, terrain="flat", episodes=2)
    with pytest.raises(ValueError, match="unknown attack|moon-attack"):
        agmr.evaluate(flat, "moon-attack", terrain="flat", episodes=2)
    with pytest.raises(ValueError, match="the agmr attack needs an adversary file"):
        agmr.evaluate(flat, "agmr", terrain="flat", episodes=2)
    with pytest.raises(ValueError, match="adversary= is the network of one of our learned attacks"):
        agmr.evaluate(flat, lambda obs, v, rng: obs, terrain="flat", episodes=2, adversary=flat)
    with pytest.raises(ValueError, match="eps must be finite and > 0"):
        agmr.evaluate(flat, lambda obs, v, rng: obs, terrain="flat", episodes=2, eps=0.0)
    with pytest.raises(ValueError, match="episodes must be positive"):
        agmr.evaluate(flat, lambda obs, v, rng: obs, terrain="flat", episodes=0)
    with pytest.raises(ValueError):
        agmr.evaluate(flat, lambda obs, v, rng: obs, terrain="moon", episodes=2)


def test_random_attack_on_the_ball_is_seeded():
    """A perturbation of exactly eps is inside; the rng gives the same draws for the same seed."""
    def uniform(obs, victim, rng):
        return agmr.project(obs, obs + rng.uniform(-2 * EPS, 2 * EPS, obs.shape).astype(F32), EPS)

    run = [agmr.evaluate(VICTIMS / "flat.safetensors", uniform, terrain="flat", episodes=2, seed=s, eps=EPS, threads=1)
           for s in (0, 0, 1)]
    assert run[0] == run[1] and run[0].per_episode != run[2].per_episode
    assert run[0].max_abs_perturbation == EPS


def test_our_attack_by_name_equals_repro_eval(repro):
    ev = agmr.evaluate(VICTIMS / "flat.safetensors", "pgd", terrain="flat", episodes=EPISODES, seed=0, eps=EPS, threads=1)
    assert_same(ev, repro_eval(repro, "flat", "pgd"))
    assert ev.attack == "pgd" and ev.policy is None


def test_a_python_policy_acts_under_our_attack(repro):
    """The victim's own actor as a Python policy: `repro eval`'s bits; a
    different policy: other numbers (the policy is what acts)."""
    flat = VICTIMS / "flat.safetensors"
    v = agmr.load_victim(flat)

    def mine(obs):
        return v.actor(obs)

    ev = agmr.evaluate(flat, "pgd", policy=mine, terrain="flat", episodes=EPISODES, seed=0, eps=EPS, threads=1)
    assert_same(ev, repro_eval(repro, "flat", "pgd"))
    assert ev.policy == "mine"
    clean = agmr.evaluate(flat, policy=mine, terrain="flat", episodes=EPISODES, seed=0, threads=1)
    assert_same(clean, repro_eval(repro, "flat", "none"))

    def timid(obs):
        return F32(0.5) * v.actor(obs)

    other = agmr.evaluate(flat, "pgd", policy=timid, terrain="flat", episodes=EPISODES, seed=0, eps=EPS, threads=1)
    assert other.r != ev.r and other.policy == "timid"


def test_a_policys_bad_actions_and_a_policy_without_a_network_are_refused():
    flat = VICTIMS / "flat.safetensors"
    with pytest.raises(ValueError, match="policy= needs victim=.*gradients"):
        agmr.evaluate(None, "pgd", policy=lambda obs: np.zeros((len(obs), 12), F32), terrain="flat", episodes=2)
    with pytest.raises(agmr.PolicyError, match=r"step 1: the policy returned shape \(2, 11\)"):
        agmr.evaluate(flat, "pgd", policy=lambda obs: np.zeros((len(obs), 11), F32), terrain="flat", episodes=2, threads=1)

    def late_nan(obs):
        a = np.zeros((len(obs), 12), F32)
        late_nan.calls += 1
        if late_nan.calls == 4:
            a[1, 7] = np.nan
        return a

    late_nan.calls = 0
    with pytest.raises(agmr.PolicyError, match=r"episode 1, step 4: the policy's action 7 is NaN, not a finite number"):
        agmr.evaluate(flat, policy=late_nan, terrain="flat", episodes=2, threads=1)
    with pytest.raises(TypeError, match="policy must be a callable"):
        agmr.evaluate(flat, policy="pgd", terrain="flat", episodes=2)
