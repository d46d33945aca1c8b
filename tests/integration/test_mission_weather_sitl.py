"""Issue 15: a short multi-process JSBSim mission in fixedwing_wind (6 m/s crosswind, moderate
turbulence, 1 m GPS noise): it flies, the companions fly on the ESTIMATED state while the world's
truth (SIM_STATE via uav/<id>/truth) is the JSBSim state, and the two differ by the GPS noise."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.sitl
REPO = Path(__file__).resolve().parents[2]


def test_short_jsbsim_mission_in_wind(tmp_path):
    out = tmp_path / "run"
    env = dict(os.environ, JSBSIM_DEBUG="0", MAVLINK20="1", PYTHONPATH=str(REPO))
    p = subprocess.run([sys.executable, "-m", "sitl.mission.launcher", "run", "fixedwing_wind", "--out", str(out),
                        "--quiet", "--no-plots", "--uavs", "2", "--allow-unobservable", "--duration", "20"],
                       cwd=str(REPO), env=env, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, (p.stdout[-2000:], p.stderr[-3000:])
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "ok" and s["collision"] is False
    log = (out / "logs" / "sitl1.log").read_text()
    assert "weather: wind 6.0 m/s from 0 deg" in log and "turbulence milspec" in log
    world = np.load(out / "world.npz")
    est = np.load(out / "uav1.npz")["pos_enu_m"]
    d = est[4:] - world["uav_pos_enu_m"][4:len(est), 0]
    # horizontal estimate - truth: 1 m GPS noise per axis (5 Hz fixes seen at 2 Hz): sample std within 0.5..1.6 m
    sd = d[:, :2].std(axis=0)
    assert np.all((sd > 0.5) & (sd < 1.6)), sd
    # session 8: the world records the STATEs' air data (the air-mass leader's input, for the replay),
    # and the merged record carries it
    air = world["uav_airspeed_mps"]
    assert air.shape == (len(world["time_s"]), 2) and np.all((air > 15.0) & (air < 40.0)), air.min()
    yaw = world["uav_yaw_rad"]
    assert yaw.shape == air.shape and np.all(np.abs(yaw) <= np.pi + 1e-9)
    merged = np.load(out / "mission.npz")
    np.testing.assert_array_equal(merged["uav_airspeed_mps"], air)
