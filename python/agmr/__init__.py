"""The victims, adversaries and records of agmr-repro, from Python, with the
Rust code's bits (see README.md, "From Python")."""

from .attack import project, sign, sign_step
from .nn import (Adversary, ChecksumError, FormatError, Mlp, Victim, linear,
                 load_adversary, load_tensors, load_victim)
from .records import Records, read_records
from .ron import RonError
from . import ron

__all__ = [
    "Adversary", "ChecksumError", "FormatError", "Mlp", "Records", "RonError", "Victim",
    "linear", "load_adversary", "load_tensors", "load_victim", "project", "read_records",
    "ron", "sign", "sign_step",
]

# Not in __all__: a star import must not need the compiled module.
_EVALUATION = ("Evaluation", "PerturbationError", "PolicyError", "evaluate")


def __getattr__(name):
    # agmr.evaluate needs the compiled module agmr_env: imported on first
    # use, so that the numpy-only parts load without it.
    if name in _EVALUATION:
        from . import evaluation
        return getattr(evaluation, name)
    raise AttributeError(f"module 'agmr' has no attribute {name!r}")


# `agmr/Anymal-v0` for gymnasium.make. The entry point is a string, so
# neither agmr.anymal nor the compiled module is imported before a make; the
# numpy-only parts need neither gymnasium nor agmr_env.
try:
    import gymnasium as _gym
except ImportError:
    pass
else:
    if "agmr/Anymal-v0" not in _gym.registry:
        _gym.register(id="agmr/Anymal-v0", entry_point="agmr.anymal:AnymalEnv")
    del _gym
