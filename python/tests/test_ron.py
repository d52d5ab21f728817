"""The RON metadata reader on the committed files and on the syntax it covers,
and which header entry `load_tensors` reads."""

import hashlib

import pytest

import agmr
from agmr import ron
from conftest import ADVERSARIES, ROOT, VICTIMS


def test_reads_every_committed_config():
    for t in ["flat", "hill", "obstacle"]:
        cfg = agmr.load_tensors(VICTIMS / f"{t}.safetensors")[1]
        assert cfg["hidden"] == [128, 128] and cfg["obs_clip"] == 10.0 and cfg["target_kl"] == 0.01
    meta = agmr.load_tensors(ADVERSARIES / "flat" / "iter-000500.safetensors")[1]
    assert meta["config"]["train"]["hidden"] == [64, 64, 64] and meta["config"]["terrain"] == "flat"


def test_syntax():
    v = ron.loads('(a:Some(1.5e-3), b:None, c:[1,2,], d:Centered(gain:10.0), e:(1,"x\\"y"), f:Mean, g:-inf, h:true)')
    assert v == {"a": 1.5e-3, "b": None, "c": [1, 2], "d": {"Centered": {"gain": 10.0}}, "e": [1, 'x"y'],
                 "f": "Mean", "g": float("-inf"), "h": True}
    assert ron.loads('{"x": (r: (1.0, 2)), 3: [], }') == {"x": {"r": [1.0, 2]}, 3: []}
    with pytest.raises(agmr.RonError):
        ron.loads('{"x": 1 "y": 2}')
    with pytest.raises(agmr.RonError):
        ron.loads("(a:1")
    with pytest.raises(agmr.RonError):
        ron.loads("(a:1) x")


def test_reads_the_papers_numbers():
    paper = ron.loads((ROOT / "assets" / "paper-results.ron").read_text())
    assert paper["table2"]["flat"]["none"] == {"r": [0.975, 0.001], "v": [3.700, 0.004], "f": 0}
    assert set(paper["table2"]) == {"flat", "hill", "obstacle"}


def _with_header(tmp_path, name, metadata):
    """A copy of the committed flat victim's tensors under other metadata."""
    from safetensors.numpy import save_file
    tensors, _ = agmr.load_tensors(VICTIMS / "flat.safetensors")
    path = tmp_path / name
    save_file(tensors, str(path), metadata=metadata)
    return path


def test_metadata_is_the_ron_where_there_is_one_else_the_json(tmp_path):
    ron_text = '(hidden:[128,128],obs_clip:10.0,agmr_p:inf)'
    both = _with_header(tmp_path, "both.safetensors", {"agmr": ron_text, "agmr_json": '{"hidden":[1],"agmr_p":"inf"}'})
    # The RON is exact (inf a float); its JSON twin is for readers without a RON parser.
    assert agmr.load_tensors(both, check=False)[1] == {"hidden": [128, 128], "obs_clip": 10.0, "agmr_p": float("inf")}
    json_only = _with_header(tmp_path, "json.safetensors", {"agmr_json": '{"format":"agmr-records/2"}'})
    assert agmr.load_tensors(json_only, check=False)[1] == {"format": "agmr-records/2"}
    assert agmr.load_tensors(_with_header(tmp_path, "none.safetensors", None), check=False)[1] is None


def test_records_of_format_1_are_refused_by_name(tmp_path):
    folder = tmp_path / "old"
    folder.mkdir()
    path = _with_header(folder, "records.safetensors", {"agmr": '{"format":"agmr-records/1"}'})
    (folder / "records.safetensors.sha256").write_text(hashlib.sha256(path.read_bytes()).hexdigest() + "  records.safetensors\n")
    with pytest.raises(agmr.FormatError, match="agmr-records/2"):
        agmr.read_records(folder)
