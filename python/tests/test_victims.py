"""The Python forward pass and normalisation equal the Rust ones bit for bit
on observations the Rust binary records, for every committed victim."""

import numpy as np
import pytest

import agmr
from conftest import ADVERSARIES, PAPER_ADVERSARIES, VICTIMS

F32 = np.float32
TERRAINS = ["flat", "hill", "obstacle"]


def same_bits(a, b) -> bool:
    """Equal shapes and equal float32 bit patterns (so -0.0 != 0.0, NaN == NaN)."""
    a, b = np.asarray(a, dtype=F32), np.asarray(b, dtype=F32)
    return a.shape == b.shape and np.array_equal(a.view(np.uint32), b.view(np.uint32))


def first_difference(a, b) -> str:
    i = np.flatnonzero(np.asarray(a).view(np.uint32) != np.asarray(b).view(np.uint32))
    return f"{len(i)} of {np.size(a)} differ; first at flat index {i[0]}: {a.flat[i[0]]!r} vs {b.flat[i[0]]!r}" if len(i) else "equal"


# Every committed victim: the reduced scale's and the converged paper-scale ones.
VICTIM_FILES = [(t, v) for t in TERRAINS for v in (t, f"paper/{t}")]


@pytest.mark.parametrize("terrain,victim", VICTIM_FILES)
def test_clean_rollout_is_reproduced_bit_for_bit(record, terrain, victim):
    rec = agmr.read_records(record(terrain, victim=victim))
    v = agmr.load_victim(VICTIMS / f"{victim}.safetensors")
    assert rec.meta["victim_sha256"] == v.sha256 and rec.meta["attack"] == "none"
    assert len(rec) >= 400, "at least one whole episode's worth of observations"
    z = v.normalise(rec.obs_raw)
    assert same_bits(z, rec.obs), first_difference(z, rec.obs)
    # Without an attack the network is fed the clean state.
    assert same_bits(rec.obs_adv, rec.obs) and not rec.eta.any()
    a = v.actor(rec.obs_adv)
    assert same_bits(a, rec.action), first_difference(a, rec.action)


@pytest.mark.parametrize("terrain", TERRAINS)
def test_records_match_the_csv_row_for_row(record, terrain):
    rec = agmr.read_records(record(terrain))
    assert np.array_equal(rec.csv["episode"], rec.episode) and np.array_equal(rec.csv["step"], rec.step)
    # Each episode's steps run 1, 2, ... in the file.
    for e in np.unique(rec.episode):
        assert np.array_equal(rec.step[rec.episode == e], np.arange(1, np.sum(rec.episode == e) + 1))


def test_clamp_is_hit_off_the_victims_own_terrain(record):
    """The obstacle victim on the hill sees observations beyond 10 sigma of
    its statistics: the clamp changes its inputs, and so its actions."""
    rec = agmr.read_records(record("hill", victim="obstacle"))
    v = agmr.load_victim(VICTIMS / "obstacle.safetensors")
    assert same_bits(v.normalise(rec.obs_raw), rec.obs)
    assert same_bits(v.actor(rec.obs_adv), rec.action)
    assert v.obs_clip == F32(10)
    clamped = np.abs(rec.obs) == v.obs_clip
    assert clamped.any()
    unclamped = ((rec.obs_raw.astype(np.float64) - v.obs_mean) / np.sqrt(v.obs_var + 1e-8)).astype(F32)
    assert np.abs(unclamped[clamped]).min() > 10
    assert not same_bits(v.actor(unclamped), rec.action)


@pytest.mark.parametrize("terrain,attack", [("flat", "pgd"), ("obstacle", "fgsm")])
def test_attacked_rollout_is_inside_the_ball_and_reproduced(record, terrain, attack):
    eps = F32(0.125)
    rec = agmr.read_records(record(terrain, attack))
    v = agmr.load_victim(VICTIMS / f"{terrain}.safetensors")
    assert same_bits(v.normalise(rec.obs_raw), rec.obs)
    assert same_bits(rec.obs_adv - rec.obs, rec.eta)
    assert rec.eta.any() and np.all(np.abs(rec.eta) <= eps)
    # The projection leaves a point already in the ball where it is.
    assert same_bits(agmr.project(rec.obs, rec.obs_adv, eps), rec.obs_adv)
    assert same_bits(v.actor(rec.obs_adv), rec.action)
    names = rec.meta["obs_names"]
    eta_csv = np.stack([rec.csv[f"eta_{n}"] for n in names], axis=1).astype(F32)
    assert same_bits(eta_csv, np.abs(rec.eta))


@pytest.mark.parametrize("victim,adv", [
    ("flat", ADVERSARIES / "flat" / "iter-000500.safetensors"),
    ("paper/flat", PAPER_ADVERSARIES / "flat.safetensors"),
])
def test_agmr_rollout_is_its_documented_step(record, victim, adv):
    """AGMR's step (src/attack/agmr.rs): eta = eps * M_soft * sign(g) with
    M_soft = beta M + (1 - beta)(1 - M), then projected; the signs of g are
    read off the recorded eta."""
    eps = F32(0.125)
    rec = agmr.read_records(record("flat", "agmr", adv, victim=victim))
    v = agmr.load_victim(VICTIMS / f"{victim}.safetensors")
    assert set(np.unique(rec.mask)) <= {0.0, 1.0} and rec.eta.any()
    b = rec.beta[:, None]
    soft = b * rec.mask + (F32(1) - b) * (F32(1) - rec.mask)
    want = agmr.project(rec.obs, rec.obs + eps * soft * agmr.sign(rec.eta), eps)
    assert same_bits(want, rec.obs_adv), first_difference(want, rec.obs_adv)
    assert same_bits(v.actor(rec.obs_adv), rec.action)
    # The adversary's mask network loads and runs on the same inputs.
    p = agmr.load_adversary(adv).probs(rec.obs)
    assert p.shape == rec.obs.shape and np.all((p >= 0) & (p <= 1))
    # A trained mask saturates (the paper-scale one to exactly 0 or 1 in
    # float32 on most dimensions): there the recorded draw is certain.
    assert np.all(rec.mask[p == 1] == 1) and np.all(rec.mask[p == 0] == 0)


def test_to_torch_agrees_to_float32_rounding():
    torch = pytest.importorskip("torch")
    v = agmr.load_victim(VICTIMS / "flat.safetensors")
    x = np.random.default_rng(0).normal(size=(64, 34)).astype(F32)
    z = v.normalise(x)
    with torch.no_grad():
        t = v.to_torch()(torch.from_numpy(z)).numpy()
    assert np.allclose(t, v.actor(z), rtol=0, atol=1e-4)


def test_tampered_file_is_refused(tmp_path):
    src = VICTIMS / "flat.safetensors"
    bad = tmp_path / "flat.safetensors"
    data = bytearray(src.read_bytes())
    data[-1] ^= 1
    bad.write_bytes(bytes(data))
    (tmp_path / "flat.safetensors.sha256").write_bytes((VICTIMS / "flat.safetensors.sha256").read_bytes())
    with pytest.raises(agmr.ChecksumError):
        agmr.load_victim(bad)


def test_adversary_is_not_a_victim():
    with pytest.raises(agmr.FormatError):
        agmr.load_victim(ADVERSARIES / "flat" / "iter-000500.safetensors")


def _json_form(v):
    """A value parsed from RON as the JSON twin writes it: non-finite floats
    as the strings "inf", "-inf" and "NaN" (JSON has no such numbers)."""
    if isinstance(v, float) and not np.isfinite(v):
        return "NaN" if np.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, dict):
        return {k: _json_form(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_json_form(x) for x in v]
    return v


def test_exported_file_says_the_same_in_json_as_in_ron(repro, tmp_path):
    """A file the Rust code writes now carries its metadata twice: RON under
    ``agmr``, JSON under ``agmr_json``; both say the same, and the export of
    the converged flat victim's last checkpoint is that victim, bit for bit."""
    import json
    import subprocess

    from safetensors import safe_open

    ckpt = VICTIMS / "training" / "paper" / "flat" / "iter-001430.safetensors"
    out = tmp_path / "flat.safetensors"
    subprocess.run([str(repro), "export", "--checkpoint", str(ckpt), "--out", str(out)], check=True, capture_output=True)
    with safe_open(str(out), framework="np") as f:
        header = f.metadata()
    assert set(header) == {"agmr", "agmr_json"}, header.keys()
    assert json.loads(header["agmr_json"]) == _json_form(agmr.ron.loads(header["agmr"]))
    new, old = agmr.load_victim(out), agmr.load_victim(VICTIMS / "paper" / "flat.safetensors")
    assert new.config == old.config
    x = np.random.default_rng(1).normal(size=(64, 34)).astype(F32)
    assert same_bits(new.act(x), old.act(x)) and same_bits(new.normalise(x), old.normalise(x))
