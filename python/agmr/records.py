"""The per-step records of ``repro eval --record DIR``.

``DIR/records.safetensors`` holds one row per control step of one episode,
in the row order of ``DIR/records.csv`` (steps in time order; within a step,
the episodes still running in increasing order):

====================  ==========  =============================================
tensor                shape       meaning
====================  ==========  =============================================
``episode``           [n] u32     evaluation episode (0-based)
``step``              [n] u32     1 for the episode's first action
``obs_raw``           [n, 34] f32 the env's observation
``obs``               [n, 34] f32 normalised and clamped: the true state s
``obs_adv``           [n, 34] f32 what the victim's network was fed (s + eta)
``eta``               [n, 34] f32 signed perturbation ``obs_adv - obs``
``action``            [n, 12] f32 the victim's mean action on ``obs_adv``
``mask``              [n, 34] f32 AGMR only: its binary mask M(s)
``beta``              [n] f32     AGMR only: its interpolation factor
====================  ==========  =============================================

The header's metadata ``agmr_json`` is JSON: ``format``, ``victim_sha256``,
``terrain``, ``attack``, ``eps``, ``seed``, ``episodes``, ``obs_names``.
"""

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .nn import FormatError, load_tensors
from .ron import RonError

__all__ = ["Records", "read_records"]

FORMAT = "agmr-records/2"


@dataclass
class Records:
    """One evaluation's records: the tensors above by name, the metadata,
    and ``records.csv`` as float64 columns (empty fields are NaN)."""

    tensors: dict
    meta: dict
    csv: dict

    def __getattr__(self, name):
        # Tensors read as attributes: records.obs, records.action, ...
        try:
            return self.__dict__["tensors"][name]
        except KeyError:
            raise AttributeError(name) from None

    def __len__(self) -> int:
        return len(self.tensors["episode"])


def _read_csv(path: Path) -> dict:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    head, body = rows[0], rows[1:]
    cols = {}
    for j, name in enumerate(head):
        cols[name] = np.array([float(r[j]) if r[j] != "" else np.nan for r in body], dtype=np.float64)
    return cols


def read_records(folder, check: bool = True) -> Records:
    """The records written by ``repro eval --record folder``."""
    folder = Path(folder)
    try:
        tensors, info = load_tensors(folder / "records.safetensors", check)
    except RonError:
        # Format 1 kept its JSON under the RON key `agmr`.
        raise FormatError(f"{folder}/records.safetensors: not records of format {FORMAT!r} (rerun `repro eval --record`)") from None
    info = info or {}
    if info.get("format") != FORMAT:
        raise FormatError(f"{folder}/records.safetensors: format {info.get('format')!r}, expected {FORMAT!r}")
    return Records(tensors, info, _read_csv(folder / "records.csv"))
