"""Issue 12: the formation is flown in the mission's geodetic frame and with PX4's offboard rules.

``scripts/bench_autopilots.py`` (sitl/mission/bench_autopilots.py) on a shortened default mission:
120 s, 4 UAVs (enough for obstacle fusion: no ``--allow-unobservable``), seed 3, lockstep.

* Four UAVs whose SITL autopilots each have their own EKF origin (the launcher's
  ``--ekf-origin-spread 250``: on a 250 m ring, here 500 m apart) fly with the same following
  error (the summary's mean and p95 over the following phase, within 10 %) as with one common
  origin, each companion building its ENU state from GLOBAL_POSITION_INT about the scenario's
  ``[origin]`` (with the common origin: LOCAL_POSITION_NED).
* The PX4-dialect SITL (PX4's documented fixed-wing offboard rules emulated, not PX4) flies the
  same mission with no collision and a following error within 10 % of the ArduPlane run, OFFBOARD
  entered only after the setpoint pre-stream.

The full-length comparison (400 s, 6 and 5 UAVs) is docs/bench/autopilots.md.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.sitl, pytest.mark.slow]
log = logging.getLogger(__name__)
ROOT = Path(__file__).resolve().parents[2]
DURATION_S = 120.0
UAVS = 4


def test_own_ekf_origins_and_the_px4_dialect_fly_like_the_reference(tmp_path):
    out = tmp_path / "bench"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_autopilots.py"), "--out", str(out),
                        "--duration", str(DURATION_S), "--seed", "3", "--uavs-origins", str(UAVS),
                        "--uavs-dialect", str(UAVS)], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=3000)
    log.info("bench_autopilots:\n%s", r.stdout)
    rows = {x["flight"]: x for x in json.loads((out / "results.json").read_text())}
    assert set(rows) == {"origins-common", "origins-500m", "ardupilot", "px4"}, r.stderr[-2000:]
    for name, x in rows.items():
        assert x["status"] == "ok" and x["collisions"] == 0, (name, x["status"], r.stderr[-1500:])
        assert x["uavs"] == UAVS and x["following_error_mean_m"] is not None
    assert rows["origins-common"]["origins_apart_m"] == 0.0
    # 500 m by construction (a 250 m ring); 1 cm for the geodetic round trip of the drawn origins
    assert 300.0 < rows["origins-500m"]["origins_apart_m"] <= 500.0 + 0.01
    for name in ("origins-500m", "px4"):
        assert rows[name]["ok"], (name, rows[name]["mean_ratio"], rows[name]["p95_ratio"])
    assert r.returncode == 0, r.stdout[-1500:]
    # the position source of each companion: GLOBAL_POSITION_INT with its own EKF origin, else the local frame
    for flight, want in (("origins-500m", {"GLOBAL_POSITION_INT"}), ("origins-common", {"LOCAL_POSITION_NED"})):
        u1 = json.loads((out / flight / "uav1.json").read_text())
        assert {e["message"] for e in u1["events"] if e["kind"] == "position-source"} == want, flight
    up = json.loads((out / "px4" / "uav1.json").read_text())
    modes = [e["mode"] for e in up["events"] if e["kind"] == "autopilot-mode"]
    assert modes[-1] == "OFFBOARD" and "OFFBOARD" not in modes[:1]     # entered after the pre-stream
    assert up["authority"]["dialect"] == "px4" and up["authority"]["state"] == "engaged"
