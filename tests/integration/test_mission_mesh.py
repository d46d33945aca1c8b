"""The multi-process SITL mission (real JSBSim autopilots, pymavlink over UDP, real zenoh, lockstep):
determinism, the run folder, and a lost UAV."""

import json

import numpy as np
import pytest
from pymavlink import mavutil

from sitl.mission.launcher import run
from sitl.mission.mesh_record import load_run

pytestmark = pytest.mark.sitl


def _fly(tmp_path, name, *extra, status="ok"):
    out = tmp_path / name
    summary = run(["fixedwing", "--out", str(out), "--quiet", "--no-plots", "--seed", "3", "--dt", "0.2", *extra])
    assert summary["status"] == status, summary["status"]
    return out, summary


def test_lockstep_mission_is_deterministic_and_writes_the_run_folder(tmp_path):
    # 6 s of the fixedwing scenario: obstacle s2 is sensed, fused and tracked (3-6 s)
    a_dir, a = _fly(tmp_path, "a", "--duration", "6")
    b_dir, _ = _fly(tmp_path, "b", "--duration", "6")
    ra, rb = load_run(a_dir), load_run(b_dir)
    assert set(ra.arrays) == set(rb.arrays)
    for k in ra.arrays:
        np.testing.assert_array_equal(ra[k], rb[k], err_msg=k)
    assert ra.events == rb.events
    assert len(ra["time_s"]) == 30
    # s2 was tracked by the MUAV from the companions' reports, close to the truth
    # tracked from the first fix (3 s, cycle 15) to the end; from the first prior-aided fix (4 s, cycle 20)
    # within 5 m. The first fix has no prior: with this noise draw (seeds.stream "echo") its TWLS velocity is
    # 13 m/s off while claiming 1.8 m/s (a known overconfidence of the no-prior fix, issue 14 item 5), so the
    # 0.8 s of coasting before the second fix drift up to 9 m.
    err = ra["obstacle_error_m"][:, 0]
    assert np.isfinite(err[15:]).all() and np.nanmax(err[20:]) < 5.0
    assert not a["collision"]
    assert all(v == 0 for v in a["mesh_dropped"].values())
    # per-UAV tlogs readable by pymavlink, with the autopilot's telemetry and our setpoints
    m = mavutil.mavlink_connection(str(a_dir / "uav1.tlog"))
    kinds = set()
    while (msg := m.recv_match()) is not None:
        kinds.add(msg.get_type())
    assert {"LOCAL_POSITION_NED", "ATTITUDE", "SET_ATTITUDE_TARGET"} <= kinds
    assert json.loads((a_dir / "summary.json").read_text())["cycles"] == 30


def test_losing_a_uav_is_seen_within_one_second_and_vfts_are_reallocated(tmp_path):
    out, s = _fly(tmp_path, "lose", "--duration", "8", "--kill-companion", "3@4", status="uav-lost")
    muav = json.loads((out / "muav.json").read_text())
    t_kill = s["kill"]["wall_monotonic"]
    leave = [e for e in muav["presence"] if e[0] == "leave" and e[1] == "companion" and e[2] == 3]
    assert leave, muav["presence"]
    assert leave[0][3] - t_kill < 1.0
    re = [e for e in muav["events"] if e["kind"] == "reallocate"]
    assert re and re[0]["lost"] == [3] and re[0]["uav_ids"] == [1, 2, 4, 5]
    r = load_run(out)
    pres = r["present"]
    k = int(np.searchsorted(r["time_s"], re[0]["time_s"]))
    assert pres[:20].all() and not pres[k:, 2].any() and pres[k:, [0, 1, 3, 4]].all()
    # the four remaining VFTs are spread uniformly on the circle (90 deg apart)
    v = r["vft_enu_m"][-1][[0, 1, 3, 4]]
    c = v.mean(axis=0)
    ang = np.sort(np.degrees(np.arctan2(v[:, 1] - c[1], v[:, 0] - c[0])) % 360)
    gaps = np.diff(np.concatenate([ang, ang[:1] + 360]))
    np.testing.assert_allclose(gaps, 90.0, atol=2.0)
    assert len(r["time_s"]) == 40 and not s["collision"]
