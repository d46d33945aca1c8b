"""Honest status (issue 13 item 3, row 13): a JSBSim mission with a collision ends with status
``collision`` in ``summary.json`` and exit status 3, not ``ok`` / 0."""

from __future__ import annotations

import json

import numpy as np
import pytest

from companion.scenario import SCENARIO_DIR, load_scenario
from sitl.mission.launcher import main
from sitl.mission.status import EXIT_CODES

pytestmark = pytest.mark.sitl


def test_collision_exits_non_zero_with_status_collision(tmp_path):
    fw = load_scenario("fixedwing")
    u = fw.uavs[0]
    p = np.asarray(u.start_enu_m) + np.asarray(u.start_vel_enu_mps) * 1.0     # where UAV 1 is at t = 1 s
    v = u.start_vel_enu_mps
    scn = tmp_path / "hit.toml"
    # an obstacle that appears at t = 1 s on UAV 1 and flies with it: not refused at load (absent at
    # t = 0), one UAV cannot fuse it (--allow-unobservable), so it is hit
    scn.write_text((SCENARIO_DIR / "fixedwing.toml").read_text()
                   + f'\n[[obstacle]]\nname = "hit"\nposition_enu_m = [{p[0]}, {p[1]}, {p[2]}]\n'
                     f"velocity_enu_mps = [{v[0]}, {v[1]}, {v[2]}]\nappear_s = 1.0\nradius_m = 4.0\n")
    out = tmp_path / "run"
    rc = main(["run", str(scn), "--out", str(out), "--quiet", "--no-plots", "--uavs", "1", "--allow-unobservable",
               "--duration", "3", "--seed", "1", "--mission", "hit1"])
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "collision" and s["collision"], s["status"]
    assert rc == EXIT_CODES["collision"] == 3
    hit = [e for e in s["collisions"] if e["obstacle"] == "hit"]
    assert hit and hit[0]["uav_id"] == 1 and hit[0]["time_s"] == pytest.approx(1.0)
