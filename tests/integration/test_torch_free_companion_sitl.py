"""Issue 12 item 7: the companion flies without torch and gymnasium. Variant chosen (offline,
reliable here): import isolation. Every process of a short lockstep SITL mission starts with a
``sitecustomize`` that makes ``import torch`` / ``import gymnasium`` fail (and notes the attempt in
a file), so a companion that needed them would crash; the mission must fly and nothing may try.
(A fresh venv with ``pip install --no-deps`` needs wheels of every runtime dependency offline,
which this machine does not keep; ``--system-site-packages`` would not be torch-free.)"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.sitl, pytest.mark.slow]
ROOT = Path(__file__).resolve().parents[2]

_SITECUSTOMIZE = '''
import importlib.abc, os, sys

class _NoTrain(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("torch", "gymnasium"):
            with open(os.environ["SKYWEAVE_BLOCKED_LOG"], "a") as f:
                f.write(f"{os.getpid()} {name} {' '.join(sys.argv[:3])}\\n")
            raise ImportError(f"{name} is blocked: the companion runtime must not need it")
        return None

sys.meta_path.insert(0, _NoTrain())
'''


def test_a_companion_flies_a_sitl_mission_without_torch_or_gymnasium(tmp_path):
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(_SITECUSTOMIZE)
    blocked = tmp_path / "blocked.log"
    env = {**os.environ, "PYTHONPATH": f"{site}{os.pathsep}{ROOT}", "SKYWEAVE_BLOCKED_LOG": str(blocked)}
    probe = subprocess.run([sys.executable, "-c", "import torch"], env=env, capture_output=True, text=True)
    assert probe.returncode != 0 and "blocked" in probe.stderr       # the blocker is active
    blocked.unlink()
    run = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "sitl.cli", "mission", "run", "fixedwing", "--uavs", "2",
                        "--duration", "6", "--model", "kinematic", "--out", str(run), "--no-plots", "--quiet"],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stdout[-1500:] + r.stderr[-1500:]
    assert json.loads((run / "summary.json").read_text())["status"] == "ok"
    for u in (1, 2):
        rows = np.load(run / f"uav{u}.npz")
        assert len(rows["time_s"]) == 12 and rows["setpoint_sent"].all()
    assert not blocked.exists(), blocked.read_text()
    # the start-up checks of each companion (sitl profile: in the record)
    chk = [e for e in json.loads((run / "uav1.json").read_text())["events"] if e["kind"] == "startup-checks"][0]
    assert chk["autopilot_found"] and chk["armed"] and chk["mode"] == "GUIDED" and chk["gps_fix_type"] >= 3
    assert chk["ekf_origin"] is not None and chk["position_source"] == "GLOBAL_POSITION_INT"
    assert set(chk["stream_method"].values()) == {"interval"}
