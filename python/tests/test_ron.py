"""The RON metadata reader on the committed files and on the syntax it covers."""

import pytest

import agmr
from agmr import ron
from conftest import ADVERSARIES, VICTIMS


def test_reads_every_committed_config():
    for t in ["flat", "hill", "obstacle"]:
        cfg = ron.loads(agmr.load_tensors(VICTIMS / f"{t}.safetensors")[1])
        assert cfg["hidden"] == [128, 128] and cfg["obs_clip"] == 10.0 and cfg["target_kl"] == 0.01
    meta = ron.loads(agmr.load_tensors(ADVERSARIES / "flat" / "iter-000500.safetensors")[1])
    assert meta["config"]["hidden"] == [64, 64, 64] and meta["config"]["terrain"] == "flat"


def test_syntax():
    v = ron.loads('(a:Some(1.5e-3), b:None, c:[1,2,], d:Centered(gain:10.0), e:(1,"x\\"y"), f:Mean, g:-inf, h:true)')
    assert v == {"a": 1.5e-3, "b": None, "c": [1, 2], "d": {"Centered": {"gain": 10.0}}, "e": [1, 'x"y'],
                 "f": "Mean", "g": float("-inf"), "h": True}
    with pytest.raises(agmr.RonError):
        ron.loads("(a:1")
    with pytest.raises(agmr.RonError):
        ron.loads("(a:1) x")
