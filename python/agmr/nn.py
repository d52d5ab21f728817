"""Victims and adversaries from their safetensors files, run with the Rust
code's bits.

Why this is bit-exact (src/nn/kernel.rs, src/rl/normaliser.rs):

- a linear layer computes every output as one float32 accumulator that
  starts at the bias and takes ``acc = acc + x[k] * w[j, k]`` for k = 0, 1,
  ... in order, the multiply and the add rounded separately (never fused);
  :func:`linear` does exactly that, one numpy ufunc per operation;
- LeakyReLU is ``x if x > 0 else slope * x`` in float32;
- normalisation uses the float64 statistics ``obs_mean_f64`` and
  ``obs_var_f64``: ``z = float32((float64(raw) - mean) / sqrt(var + 1e-8))``,
  then the float32 clamp to ``[-obs_clip, obs_clip]``. The float32 copies
  ``obs_mean`` / ``obs_var`` in the file are for PyTorch users; they do not
  give the same bits. ``obs_var`` is the variance, not a log.

A BLAS matrix product (numpy's ``@``, PyTorch) sums in another order and
agrees only to a few 1e-6; :meth:`Mlp.to_torch` is for convenience
(autograd), not for bits.
"""

import hashlib
import itertools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from safetensors import safe_open

from . import ron

__all__ = [
    "ChecksumError", "FormatError", "Mlp", "Victim", "Adversary",
    "linear", "load_tensors", "load_victim", "load_adversary",
]

F32 = np.float32


class FormatError(ValueError):
    """A file lacks a tensor or metadata field we need, or has the wrong shape."""


class ChecksumError(ValueError):
    """A file does not match its ``.sha256`` sidecar."""


def check_sha256(path) -> str:
    """The sha256 of ``path``, checked against the sidecar ``path.sha256``."""
    path = Path(path)
    side = Path(str(path) + ".sha256")
    got = hashlib.sha256(path.read_bytes()).hexdigest()
    words = side.read_text().split()
    want = words[0].lower() if words else ""
    if got != want:
        raise ChecksumError(f"{path} is corrupt or was changed: its sha256 is {got}, but {side} says {want}")
    return got


def load_tensors(path, check: bool = True):
    """``(tensors, metadata)`` of a safetensors file: a dict of numpy arrays and
    the header's metadata parsed (None without any). That is the RON entry
    ``agmr`` where there is one (read exactly, ``inf`` as a float), else the
    JSON entry ``agmr_json`` (records). With ``check`` the ``.sha256``
    sidecar is verified first, as the Rust loader does."""
    if check:
        check_sha256(path)
    with safe_open(str(path), framework="np") as f:
        tensors = {k: f.get_tensor(k) for k in f.keys()}
        header = f.metadata() or {}
    if "agmr" in header:
        return tensors, ron.loads(header["agmr"])
    if "agmr_json" in header:
        return tensors, json.loads(header["agmr_json"])
    return tensors, None


def linear(x: np.ndarray, w: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``x W^T + b`` summed in the Rust kernel's order: bias first, then k in
    order, multiply and add rounded separately (float32)."""
    acc = np.repeat(b[None, :], x.shape[0], axis=0)
    for k in range(w.shape[1]):
        acc = acc + x[:, k:k + 1] * w[:, k]
    return acc


def leaky_relu(x: np.ndarray, slope: np.float32) -> np.ndarray:
    return np.where(x > 0, x, slope * x)


@dataclass
class Mlp:
    """Linear layers ``(weight [out, in], bias [out])`` with LeakyReLU between
    them and identity after the last, as src/nn/mlp.rs with our victims' and
    adversaries' activations."""

    layers: list
    slope: np.float32

    @classmethod
    def from_tensors(cls, tensors: dict, prefix: str, slope) -> "Mlp":
        """The layers ``{prefix}.0``, ``{prefix}.2``, ... (PyTorch ``nn.Sequential`` names)."""
        layers = []
        for k in itertools.count(0, 2):
            w = tensors.get(f"{prefix}.{k}.weight")
            if w is None:
                break
            b = tensors.get(f"{prefix}.{k}.bias")
            if w.ndim != 2 or w.dtype != F32 or b is None or b.shape != (w.shape[0],) or b.dtype != F32:
                raise FormatError(f"{prefix}.{k}: expected float32 weight [out, in] and bias [out]")
            if layers and layers[-1][0].shape[0] != w.shape[1]:
                raise FormatError(f"{prefix}.{k}.weight takes {w.shape[1]} inputs, the layer before gives {layers[-1][0].shape[0]}")
            layers.append((w, b))
        if not layers:
            raise FormatError(f"no tensor named {prefix}.0.weight")
        return cls(layers, F32(slope))

    @property
    def input_dim(self) -> int:
        return self.layers[0][0].shape[1]

    @property
    def output_dim(self) -> int:
        return self.layers[-1][0].shape[0]

    def __call__(self, x) -> np.ndarray:
        """The outputs for float32 inputs ``x`` ([n, in] or one row [in])."""
        x = np.asarray(x, dtype=F32)
        one = x.ndim == 1
        h = np.atleast_2d(x)
        if h.shape[1] != self.input_dim:
            raise ValueError(f"input has {h.shape[1]} columns, the network takes {self.input_dim}")
        for i, (w, b) in enumerate(self.layers):
            h = linear(h, w, b)
            if i + 1 < len(self.layers):
                h = leaky_relu(h, self.slope)
        return h[0] if one else h

    def to_torch(self):
        """The same network as ``torch.nn.Sequential(Linear, LeakyReLU, ...)``
        (needs torch; its outputs agree to a few 1e-6, not bit for bit)."""
        import torch

        mods = []
        for i, (w, b) in enumerate(self.layers):
            lin = torch.nn.Linear(w.shape[1], w.shape[0])
            with torch.no_grad():
                lin.weight.copy_(torch.from_numpy(w.copy()))
                lin.bias.copy_(torch.from_numpy(b.copy()))
            mods.append(lin)
            if i + 1 < len(self.layers):
                mods.append(torch.nn.LeakyReLU(float(self.slope)))
        return torch.nn.Sequential(*mods)


def _f64(tensors: dict, name: str, shape) -> np.ndarray:
    t = tensors.get(name)
    if t is None or t.dtype != np.float64 or t.shape != shape:
        raise FormatError(f"expected a float64 tensor {name} of shape {shape}")
    return t


@dataclass
class Victim:
    """A PPO victim written by ``repro train`` / ``repro export``: the actor
    (Gaussian mean), its state-independent ``std`` (the standard deviation
    itself, not a log), the critic and the observation statistics."""

    actor: Mlp
    critic: Mlp
    std: np.ndarray
    obs_mean: np.ndarray
    obs_var: np.ndarray
    obs_clip: object
    config: dict
    sha256: str

    def normalise(self, raw) -> np.ndarray:
        """Raw float32 observations [n, 34] (or [34]) as the network sees them."""
        raw = np.asarray(raw, dtype=F32)
        z = ((raw.astype(np.float64) - self.obs_mean) / np.sqrt(self.obs_var + 1e-8)).astype(F32)
        if self.obs_clip is not None:
            c = F32(self.obs_clip)
            z = np.clip(z, -c, c)
        return z

    def act(self, raw) -> np.ndarray:
        """The deterministic action (the Gaussian mean) for raw observations."""
        return self.actor(self.normalise(raw))

    def value(self, raw) -> np.ndarray:
        """Critic values of raw observations, [n, 1]."""
        return self.critic(self.normalise(raw))

    def to_torch(self):
        """The actor as ``torch.nn.Sequential`` (feed it :meth:`normalise`'s output)."""
        return self.actor.to_torch()


def load_victim(path, check: bool = True) -> Victim:
    """A victim file (``assets/victims/*.safetensors``, a stage's ``policy.safetensors``)."""
    sha = check_sha256(path) if check else hashlib.sha256(Path(path).read_bytes()).hexdigest()
    tensors, cfg = load_tensors(path, check=False)
    if cfg is None:
        raise FormatError(f"{path}: no PPO config in the metadata (a checkpoint? write a policy file with `repro export`)")
    if not isinstance(cfg, dict) or "leaky_slope" not in cfg or "obs_clip" not in cfg:
        raise FormatError(f"{path}: the metadata is not a PPO config (a checkpoint? write a policy file with `repro export`)")
    try:
        actor = Mlp.from_tensors(tensors, "actor", cfg["leaky_slope"])
        critic = Mlp.from_tensors(tensors, "critic", cfg["leaky_slope"])
        d, a = actor.input_dim, actor.output_dim
        std = tensors.get("std")
        if std is None or std.shape != (a,) or std.dtype != F32:
            raise FormatError(f"expected a float32 tensor std of shape ({a},)")
        mean = _f64(tensors, "obs_mean_f64", (d,))
        var = _f64(tensors, "obs_var_f64", (d,))
    except FormatError as e:
        raise FormatError(f"{path}: {e}") from None
    clip = None if cfg["obs_clip"] is None else F32(cfg["obs_clip"])
    return Victim(actor, critic, std, mean, var, clip, cfg, sha)


@dataclass
class Adversary:
    """A trained AGMR adversary (``repro train-adversary``, or one of its
    checkpoints): the mask network f(s) on normalised observations, whose
    logits give p(s) = sigmoid(f(s)) per dimension."""

    mask: Mlp
    config: dict

    def logits(self, obs) -> np.ndarray:
        """f(s) for normalised observations, with the Rust code's bits."""
        return self.mask(obs)

    def probs(self, obs) -> np.ndarray:
        """p(s) = 1 / (1 + exp(-f(s))). Rust takes exp from libm's expf and
        numpy from its own float32 exp, so these may differ in the last bit."""
        z = self.logits(obs)
        # exp(-z) overflows to inf for z below about -88, giving p = 0
        # exactly, as Rust's expf does: the overflow is the answer, not an error.
        with np.errstate(over="ignore"):
            return F32(1) / (F32(1) + np.exp(-z))


def load_adversary(path, check: bool = True) -> Adversary:
    tensors, info = load_tensors(path, check)
    info = info or {}
    cfg = info.get("config", {}) if isinstance(info, dict) else {}
    try:
        # The training's settings are under `train` (AdversaryConfig); files
        # from before that fold kept them at the top level.
        train = cfg.get("train", cfg)
        mask = Mlp.from_tensors(tensors, "mask", train.get("leaky_slope", 0.01))
    except FormatError as e:
        raise FormatError(f"{path}: {e} (not an adversary file)") from None
    return Adversary(mask, cfg)
