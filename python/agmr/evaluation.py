"""``agmr.evaluate``: your attack, a Python callable, or your defence, a
Python policy under our attacks, with the evaluation protocol of ``repro
eval`` (src/eval/mod.rs ``run_episodes``), run by the Rust code itself
through the compiled module ``agmr_env``.

The protocol: ``episodes`` episodes side by side, episode k reset from
``agmr.env.eval_seed(seed, k)`` (its robot perturbation and, on hill and
obstacle, its terrain instance); at every control step the running
episodes' observations, normalised by the victim and in episode order, go
to the attack as one batch; the victim acts with its deterministic mean on
what the attack returns; an episode ends on a fall (no penalty counted) or
at 400 steps. R is the mean reward per step and V the mean forward velocity
of an episode; their means and population stds over episodes, F the number
of falls, the 95% bootstrap intervals of the three, and F's exact
(Clopper-Pearson) 95% interval are ``repro eval``'s.

Every value the attack returns is checked, in float32, against the
L-inf ball of radius ``eps`` around the true normalised state (as the Rust
attacks' ``perturb_checked``): ``adv - s`` must lie in ``[-eps, eps]``
exactly (:func:`agmr.project` puts a value there), or the evaluation stops
with a :class:`PerturbationError` naming the episode, the step and the
observation dimension.

A learned defence is a ``policy(obs) -> actions`` callable that acts in
the victim's place: it gets the same [n, 34] float32 observations the
victim would (normalised by the victim file's statistics, after the
attack) and returns [n, 12] actions. The attacks still see the victim
file: a Rust attack named by a string takes its gradients through that
file's network, so to attack your own network, give it as the victim file
(``repro export`` writes one; :func:`agmr.load_victim` reads it). A
policy's gradients cannot be taken from a Python callable: without the
network, a gradient attack would attack another network than the one that
acts (a transfer attack), which is what this is when the victim file is
not the policy's.
"""

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .env import _native
from .nn import load_victim

__all__ = ["Evaluation", "PerturbationError", "PolicyError", "evaluate"]

F32 = np.float32
PerturbationError = _native.PerturbationError
PolicyError = _native.PolicyError
RESAMPLES = _native.RESAMPLES


@dataclass(frozen=True)
class Evaluation:
    """One evaluation, with the fields of a row of ``results.ron``
    (``EvalRow``): ``r`` and ``v`` are (mean, std) over episodes, ``f`` the
    falls, ``ci`` the 95% bootstrap intervals ``{"r": (lo, hi), "v": ..,
    "f": ..}``, ``f_exact`` the exact (Clopper-Pearson) 95% interval of the
    falls in episodes, as the tables give it (the bootstrap's puts no fall
    at (0, 0));
    ``eps`` and ``max_abs_perturbation`` are float32 values (None and 0 for
    the clean victim). ``per_episode``: each episode's ``steps``, ``fell``,
    ``fall`` (its cause, or None), ``reward_per_step`` and ``mean_vx``.
    ``policy``: the name of the Python policy that acted, None when the
    victim did."""

    terrain: str
    attack: str
    eps: object
    r: tuple
    v: tuple
    f: int
    ci: dict
    f_exact: tuple
    episodes: int
    max_abs_perturbation: float
    seed: int
    victim_sha256: str
    per_episode: tuple
    policy: object = None

    def row(self) -> str:
        """One line as Table 2 reads: R and V as mean ± std, F of the
        episodes with its exact interval."""
        eps = "-" if self.eps is None else f"{self.eps:g}"
        lo, hi = self.f_exact
        return (f"{self.terrain:<8} {self.attack:<12} eps {eps:<6} R {self.r[0]:.3f} ± {self.r[1]:.3f}  "
                f"V {self.v[0]:.3f} ± {self.v[1]:.3f}  F {self.f}/{self.episodes} [{lo:.1f}, {hi:.1f}]")


def _rows(fn, d_in: int, d_out: int, error, who: str):
    """What the Rust evaluation calls with a flat list of observations and
    the control step: ``fn`` on them as float32 [n, d_in] (a copy), its
    [n, d_out] result back as a flat list; another shape raises ``error``."""
    def call(obs, step):
        z = np.array(obs, dtype=F32).reshape(-1, d_in)
        out = np.asarray(fn(z.copy()), dtype=F32)
        if out.shape != (len(z), d_out):
            raise error(f"step {step}: {who} returned shape {out.shape} for observations of shape {z.shape}; "
                        f"it gives {d_out} values per observation")
        return out.ravel().tolist()
    return call


def evaluate(victim, attack=None, *, terrain: str, episodes: int = 50, seed: int = 0, eps: float = 0.125,
             resamples: int = RESAMPLES, threads=None, name=None, policy=None, adversary=None) -> Evaluation:
    """The victim file ``victim`` on ``terrain`` under ``attack``: a callable
    ``attack(obs, victim, rng) -> obs_adv``, the name of one of our attacks
    (``"pgd"``, ``"fgsm"``, ... as ``repro eval --attack``; ``adversary`` the
    trained network of a learned one such as ``"agmr"``), or None for the
    clean victim. A callable gets ``obs``, the float32 [n, 34] normalised
    observations of the running episodes, ``victim``, the
    :class:`agmr.Victim` of the file, and ``rng``, a
    ``numpy.random.Generator`` seeded from ``seed`` (the same draws every
    run), and returns [n, 34] values, taken as float32 (what the victim
    sees). ``policy(obs) -> actions``, when given, acts instead of the
    victim's mean on what the attack leaves ([n, 34] in, [n, 12] out): a
    learned defence under our attacks. ``eps`` is the budget in normalised
    units; ``threads`` (default: every core) does not change the results;
    ``name`` names the attack in the record (default: the callable's
    ``__name__``, or the attack's name)."""
    if victim is None and policy is not None:
        raise ValueError("policy= needs victim=: the victim file whose statistics normalise the observations the "
                         "policy gets, and through whose network our attacks take their gradients (a Python "
                         "callable has none); give your policy's own network as a victim file to attack it directly")
    if not isinstance(victim, (str, os.PathLike)):
        raise TypeError(f"victim must be the path of a victim file, not {type(victim).__name__}")
    path = Path(victim)
    v = load_victim(path)
    if isinstance(attack, str):
        name = name or attack
        if attack == "none":
            attack = None
        else:
            from .env import Attack
            rust = Attack(attack, path, eps=eps, seed=seed, adversary=adversary)

            def attack(obs, victim, rng):
                return rust.perturb(obs)[0]
    elif adversary is not None:
        raise ValueError("adversary= is the network of one of our learned attacks: name it, e.g. attack=\"agmr\"")
    rng = np.random.default_rng(_native.derive_seed(seed, ["attack"], "python"))
    perturb = None
    if attack is not None:
        if not callable(attack):
            raise TypeError(f"attack must be a callable (obs, victim, rng) -> obs_adv or an attack's name, not {type(attack).__name__}")
        perturb = _rows(lambda z: attack(z, v, rng), v.actor.input_dim, v.actor.input_dim, PerturbationError, "the attack")
    act = None
    if policy is not None:
        if not callable(policy):
            raise TypeError(f"policy must be a callable (obs) -> actions, not {type(policy).__name__}")
        act = _rows(policy, v.actor.input_dim, v.actor.output_dim, PolicyError, "the policy")

    out = json.loads(_native.evaluate(str(path), perturb, terrain, episodes, seed, float(F32(eps)), resamples, threads, act))
    s = out["summary"]
    if name is None:
        name = "none" if attack is None else getattr(attack, "__name__", type(attack).__name__)
    ci = {k: tuple(s["intervals"][k]) for k in ("r", "v", "f")}
    return Evaluation(
        terrain=terrain, attack=name, eps=None if attack is None else float(F32(eps)),
        r=(s["reward_mean"], s["reward_std"]), v=(s["velocity_mean"], s["velocity_std"]), f=s["falls"], ci=ci,
        f_exact=tuple(out["falls_exact"]),
        episodes=s["episodes"], max_abs_perturbation=out["max_abs_perturbation"], seed=seed, victim_sha256=v.sha256,
        per_episode=tuple(s["per_episode"]),
        policy=None if policy is None else getattr(policy, "__name__", type(policy).__name__))
