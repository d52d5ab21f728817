"""Fixtures: the `repro` binary and evaluations it records into a temporary
folder, so that every comparison is against what the Rust code writes now."""

import json
import os
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
VICTIMS = ROOT / "assets" / "victims"
ADVERSARIES = ROOT / "assets" / "adversaries" / "training"
# The finished paper-scale AGMR adversaries (2000 iterations), by terrain.
PAPER_ADVERSARIES = ROOT / "assets" / "adversaries" / "paper"
# Episodes per recorded evaluation: up to 400 steps each.
EPISODES = int(os.environ.get("AGMR_TEST_EPISODES", "10"))


@pytest.fixture(scope="session")
def repro() -> Path:
    """The release binary, built (or found up to date) by cargo; $REPRO overrides."""
    if "REPRO" in os.environ:
        return Path(os.environ["REPRO"])
    subprocess.run(["cargo", "build", "--release", "--locked", "--bin", "repro"], cwd=ROOT, check=True)
    # Where cargo puts it ($CARGO_TARGET_DIR or a config may move target/).
    meta = subprocess.run(["cargo", "metadata", "--format-version", "1", "--no-deps", "--locked"], cwd=ROOT,
                          check=True, capture_output=True, text=True).stdout
    return Path(json.loads(meta)["target_directory"]) / "release" / "repro"


@pytest.fixture(scope="session")
def record(repro, tmp_path_factory):
    """``record(terrain, attack="none", adversary=None, victim=terrain)``: the
    folder of a ``repro eval --record`` of the committed victim ``victim`` on
    ``terrain`` (``victim="paper/flat"`` for a paper-scale one)."""
    done = {}

    def run(terrain: str, attack: str = "none", adversary=None, victim=None, eps: float = 0.125) -> Path:
        victim = victim or terrain
        key = (terrain, attack, adversary, victim, eps)
        if key not in done:
            out = tmp_path_factory.mktemp(f"{victim.replace('/', '-')}-on-{terrain}-{attack}")
            cmd = [str(repro), "eval", "--victim", str(VICTIMS / f"{victim}.safetensors"), "--terrain", terrain,
                   "--episodes", str(EPISODES), "--threads", "1", "--attack", attack, "--eps", str(eps),
                   "--record", str(out)]
            if adversary is not None:
                cmd += ["--adversary", str(adversary)]
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
            done[key] = out
        return done[key]

    return run
