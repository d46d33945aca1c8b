"""scripts/profile_mission.py end to end: a short kinematic lockstep mission under py-spy gives one
row, one collapsed-stack file and one flame graph per process, and its CPU adds up (issue 16)."""

from __future__ import annotations

import json
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from sitl.mission.profile import main

pytestmark = pytest.mark.sitl
REPO = Path(__file__).resolve().parents[2]


@pytest.mark.skipif(shutil.which("py-spy") is None and not (Path(__import__("sys").executable).parent / "py-spy").exists(),
                    reason="py-spy (test extra) not installed")
def test_profile_of_a_short_mission(tmp_path):
    out = tmp_path / "prof"
    assert main(["--uavs", "2", "--duration", "4", "--model", "kinematic", "--rate", "50", "--out", str(out)]) == 0
    p = json.loads((out / "profile.json").read_text())["runs"]["profile"]
    assert p["status"] == "ok" and p["uavs"] == 2 and p["sim_s"] == pytest.approx(4.0)
    names = {r["name"] for r in p["processes"]}
    assert names == {"launcher", "world", "muav", "sitl0", "sitl1", "companion1", "companion2"}, names
    # every process ran and used CPU; the per-process CPU sums to the wait4 total (launcher = the rest)
    assert all(r["cpu_s"] > 0 for r in p["processes"])
    assert sum(r["cpu_s"] for r in p["processes"]) == pytest.approx(p["total_cpu_s"], rel=1e-6)
    assert sum(r["samples"] for r in p["processes"]) > 0
    for name in names:
        svg = out / "profile" / "profile" / f"{name}.flight.svg"
        assert ET.parse(svg).getroot().tag.endswith("svg")
    assert "| companion | 2 |" in (out / "profile.md").read_text()
