"""In-process versus mesh identity (issue 11 item 2): a 5-UAV lockstep mesh mission on the kinematic
stand-in vehicle, then the in-process pipeline (``sitl.mission.replay``, the very per-cycle function
``run_mission`` calls) on the states the mesh processes saw. Tracks (set, state, covariance, last fix),
VFTs (NOW, AHEAD, PLAN, VFEO flag) and every UAV's velocity command must be equal cycle by cycle,
bitwise: every message between the stages carries float64 (``companion.mesh.codec``) and the echo
is complex64 in both paths (``sitl.scene.formation_echoes``)."""

from pathlib import Path

import numpy as np
import pytest

from companion.scenario import load_scenario
from sitl.mission.launcher import run
from sitl.mission.mesh_record import load_run
from sitl.mission.replay import COMPARED_FIELDS, differences, replay_arrays, replay_states

pytestmark = pytest.mark.sitl

SCENARIO = Path(__file__).parent / "scenarios" / "identity.toml"


@pytest.fixture(scope="module")
def mesh_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("identity") / "run"
    summary = run([str(SCENARIO), "--out", str(out), "--quiet", "--no-plots", "--model", "kinematic"])
    assert summary["status"] == "ok", summary["status"]
    return load_run(out), load_scenario(SCENARIO)


def test_mesh_mission_and_in_process_pipeline_agree_cycle_by_cycle(mesh_run):
    r, scn = mesh_run
    T = len(r["time_s"])
    assert T == scn.n_steps == 90
    assert r["present"].all()                       # nobody lost: the full formation every cycle
    assert r.meta["info"]["model"] == "kinematic"
    # the mission exercises every branch that is compared: a track (created at its first sensing
    # instant, 14 s), VFEO's plan in force, avoidance (u_1 passes the head-on obstacle at ~30 s)
    tracked = np.isfinite(r["track_last_fix_s"][:, 0])
    assert tracked[28:].all() and not tracked[:28].any()
    assert r["vfeo_triggered"].sum() >= 5
    assert r["avoid_active"][:, 0].any()
    # every payload was accepted: a drop would make the comparison vacuous for that cycle
    mesh = r.meta["mesh"]
    assert set(mesh) == {"world", "muav", *(f"uav{u}" for u in scn.uav_ids)}
    assert all(part["dropped"] == 0 and part["received"] > 0 for part in mesh.values()), mesh
    for part in mesh.values():                      # and no lockstep wait ran out or went without a message
        ls = part.get("lockstep", {})
        assert ls.get("timed_out", 0) == 0 and not any(ls.get(f"absent_{w}") for w in ("missing", "rejected",
                                                                                         "skipped")), part
    ra = replay_arrays(scn, replay_states(scn, r["uav_pos_enu_m"], r["uav_vel_enu_mps"]))
    np.testing.assert_array_equal(ra.time_s, r["time_s"])
    diff = differences(r, ra)
    assert diff == {}, {f: c[:5] for f, c in diff.items()}
    for f in COMPARED_FIELDS:                       # the same, and not because both are empty
        assert np.asarray(r[f]).shape == np.asarray(getattr(ra, f)).shape, f
    assert np.isfinite(r["v_cmd_enu_mps"]).all() and np.isfinite(r["vft_plan_enu_m"][::2]).all()


def test_the_comparison_fails_on_a_1_mm_state_difference(mesh_run):
    # positive control: u_3's recorded position at the sensing cycle k = 40 (t = 20 s) moved by 1 mm
    # east changes its echo (so the fix and the track) and the formation's guidance from that cycle on
    r, scn = mesh_run
    k = 40
    pos = np.array(r["uav_pos_enu_m"][:k + 2])
    pos[k, 2, 0] += 1e-3
    ra = replay_arrays(scn, replay_states(scn, pos, r["uav_vel_enu_mps"][:k + 2]))
    head = {f: np.asarray(r[f])[:k + 2] for f in COMPARED_FIELDS}
    diff = differences(head, ra)
    assert k in diff["v_cmd_enu_mps"] and k in diff["track_state_enu"] and k in diff["track_cov"], diff
    assert all(c >= k for cs in diff.values() for c in cs)      # nothing before the perturbation
    dv = np.abs(ra.v_cmd_enu_mps[k, 2] - r["v_cmd_enu_mps"][k, 2]).max()
    assert 0 < dv < 1.0
