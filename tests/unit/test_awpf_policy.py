"""Shipped AWPF policies: manifest/checksum validation, corrupt or mismatched files refused, and the
shipped checkpoint reproduces its manifest's evaluation figure."""

import json
import shutil

import numpy as np
import pytest
import torch

from companion.awpf import evaluate as E
from companion.awpf import policy as pol
from companion.awpf.networks import Actor
from companion.awpf.train import save_actor


def _make(tmp_path, meta=None, name="paper"):
    actor = Actor(13, 3, [-78.0] * 3, [78.0] * 3, (8, 8))
    f = tmp_path / "awpf_x.pt"
    save_actor(actor, f, meta or {"variant": "awpf", "dynamics": "paper", "seed": 0, "episodes": 1})
    entry = {"file": f.name, "sha256": pol.sha256_file(f), "variant": "awpf", "dynamics": "paper", "obs_dim": 13,
             "act_dim": 3, "hidden": [8, 8]}
    m = tmp_path / "manifest.json"
    m.write_text(json.dumps({"format": pol.MANIFEST_FORMAT, "policies": {name: entry}}))
    return actor, f, m


def test_valid_file_loads_and_commands(tmp_path):
    actor, f, m = _make(tmp_path)
    p = pol.load_policy("paper", m)
    v = p.command([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [5.0, 0.0, 0.0])
    assert v.shape == (3,) and np.all(np.abs(v) <= 78.0)
    with torch.no_grad():
        ref = actor(torch.as_tensor(np.zeros((1, 13), np.float32)))[0].numpy()
    np.testing.assert_allclose(p.act(np.zeros(13)), ref, rtol=1e-6)


def test_corrupt_file_refused(tmp_path):
    _, f, m = _make(tmp_path)
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0xFF
    f.write_bytes(bytes(data))
    with pytest.raises(pol.PolicyError, match="SHA-256 .* does not match"):
        pol.load_policy("paper", m)


def test_truncated_file_with_matching_checksum_refused(tmp_path):
    # even if someone updates the checksum, a file that is not a torch actor is refused
    _, f, m = _make(tmp_path)
    f.write_bytes(f.read_bytes()[:100])
    man = json.loads(m.read_text())
    man["policies"]["paper"]["sha256"] = pol.sha256_file(f)
    m.write_text(json.dumps(man))
    with pytest.raises(pol.PolicyError, match="corrupt or not a torch file"):
        pol.load_policy("paper", m)


def test_mismatched_dynamics_refused(tmp_path):
    _, f, m = _make(tmp_path, meta={"variant": "awpf", "dynamics": "fixedwing", "seed": 0, "episodes": 1})
    with pytest.raises(pol.PolicyError, match="dynamics is 'fixedwing', the manifest says 'paper'"):
        pol.load_policy("paper", m)


def test_mismatched_architecture_refused(tmp_path):
    _, f, m = _make(tmp_path)
    man = json.loads(m.read_text())
    man["policies"]["paper"]["hidden"] = [16, 16]
    m.write_text(json.dumps(man))
    with pytest.raises(pol.PolicyError, match="hidden"):
        pol.load_policy("paper", m)


def test_missing_entry_and_file_refused(tmp_path):
    _, f, m = _make(tmp_path)
    with pytest.raises(pol.PolicyError, match="no policy 'fixedwing'"):
        pol.load_policy("fixedwing", m)
    f.unlink()
    with pytest.raises(pol.PolicyError, match="not found"):
        pol.load_policy("paper", m)
    with pytest.raises(pol.PolicyError, match="not found"):
        pol.load_policy("paper", tmp_path / "nope.json")


@pytest.mark.parametrize("name", ["paper", pytest.param("fixedwing", marks=pytest.mark.slow)])
def test_shipped_policy_reproduces_manifest(name):
    # the shipped checkpoint re-run on the manifest's short evaluation gives its figures within 10 %
    man = pol.read_manifest()
    assert name in man["policies"], f"shipped policy {name!r} missing from the manifest"
    p = pol.load_policy(name)
    short = p.entry["evaluation"]["short"]
    got = E.short_evaluation(p.act, p.dynamics, p.lookahead_s)
    assert got["duration_s"] == short["duration_s"] and got["n_uav"] == short["n_uav"]
    assert np.isfinite(short["following_error_m"])
    assert got["following_error_m"] == pytest.approx(short["following_error_m"], rel=0.10)
    assert got["mean_e_d_m"] == pytest.approx(short["mean_e_d_m"], rel=0.10)
