"""Issue 12: the formation is flown in the mission's geodetic frame and with PX4's offboard rules.

* Six UAVs whose SITL autopilots each have their own EKF origin (up to 500 m apart: the launcher's
  ``--ekf-origin-spread 250``) fly the default mission (shortened) with the same following error
  as with one common origin (within 10 %): each companion builds its ENU state from
  GLOBAL_POSITION_INT about the scenario's ``[origin]``.
* The PX4-dialect SITL (PX4's documented fixed-wing offboard rules emulated, not PX4) flies the
  same mission with no collision and a following error within 10 % of the ArduPlane run.

Following error: the referee's (truth) distance to the VFT, mean over every UAV and cycle after
``SETTLE_S`` (the shortened flight ends before the summary's own "following" window starts).
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.sitl, pytest.mark.slow]
log = logging.getLogger(__name__)
ROOT = Path(__file__).resolve().parents[2]
DURATION_S = 30.0
SETTLE_S = 10.0
#: PX4: OFFBOARD is entered only after 1 s of pre-streamed setpoints (the autopilot flies POSCTL
#: until then), so its formation converges ~1 s later: compared once both have converged
PX4_SETTLE_S = 25.0
TOL = 0.10


def _fly(out: Path, *extra: str, settle_s: float = SETTLE_S) -> tuple[dict, float, dict]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-m", "sitl.cli", "mission", "run", "fixedwing", "--duration", str(DURATION_S),
                        "--out", str(out), "--no-plots", "--quiet", *extra], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=400)
    assert r.returncode == 0, r.stdout[-1500:] + r.stderr[-1500:]
    summary = json.loads((out / "summary.json").read_text())
    a = np.load(out / "mission.npz")
    fe = a["following_error_m"][a["time_s"] >= settle_s]
    u1 = json.loads((out / "uav1.json").read_text())
    return summary, float(np.nanmean(fe)), u1


def test_six_uavs_with_their_own_ekf_origins_follow_as_with_one_origin(tmp_path):
    s0, fe0, u0 = _fly(tmp_path / "common", "--uavs", "6", "--ekf-origin-spread", "0")
    s1, fe1, u1 = _fly(tmp_path / "spread", "--uavs", "6", "--ekf-origin-spread", "250")
    eps = json.loads((tmp_path / "spread" / "gcs.json").read_text())
    ll = np.array([e["ekf_origin"] for e in eps])
    apart_m = np.max(np.linalg.norm((ll[:, None, :2] - ll[None, :, :2]) * [111_200.0, 75_300.0], axis=2))
    log.info("following error after %g s: common origin %.3f m, own EKF origins (max %.0f m apart) %.3f m",
             SETTLE_S, fe0, apart_m, fe1)
    assert 100.0 < apart_m <= 500.0
    src = {e["message"] for e in u1["events"] if e["kind"] == "position-source"}
    assert src == {"GLOBAL_POSITION_INT"}
    assert {e["message"] for e in u0["events"] if e["kind"] == "position-source"} == {"LOCAL_POSITION_NED"}
    assert not s0["collision"] and not s1["collision"]
    assert abs(fe1 - fe0) <= TOL * fe0, (fe0, fe1)


def test_px4_dialect_mission_flies_like_the_ardupilot_one(tmp_path):
    sa, fea, _ = _fly(tmp_path / "ardupilot", "--uavs", "3", settle_s=PX4_SETTLE_S)
    sp, fep, up = _fly(tmp_path / "px4", "--uavs", "3", "--dialect", "px4", settle_s=PX4_SETTLE_S)
    log.info("following error after %g s: ArduPlane %.3f m, PX4 dialect %.3f m", PX4_SETTLE_S, fea, fep)
    modes = [e["mode"] for e in up["events"] if e["kind"] == "autopilot-mode"]
    assert modes[-1] == "OFFBOARD" and "OFFBOARD" not in modes[:1]     # entered after the pre-stream
    assert not sp["collision"]
    assert up["authority"]["dialect"] == "px4" and up["authority"]["state"] == "engaged"
    assert abs(fep - fea) <= TOL * fea, (fea, fep)
