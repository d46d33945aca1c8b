"""Issue 14: label-free sensing in the multi-process mission. A 5-UAV lockstep mesh mission on the
kinematic stand-in vehicle (the identity scenario, 45 s, one head-on obstacle from 14 s) with
``--labels label-free``: the world sends each UAV ONE scene channel (every reflector: the obstacle
and the four other UAVs), each companion runs CFAR detection and sends its unlabelled DETECTIONS,
the MUAV's label-free tracker makes the tracks. Then the in-process pipeline
(``sitl.mission.replay``, the function ``run_mission`` calls) on the states the processes saw must
give the same tracks (ids, states, covariances, last fixes), VFTs and velocity commands, bitwise:
the scene channel is complex64 in both paths and every companion's detection is the same
per-UAV call as the in-process runner's."""

import dataclasses as dc
from pathlib import Path

import numpy as np
import pytest

from companion.scenario import load_scenario
from sitl.mission.labelfree_record import track_counts
from sitl.mission.launcher import run
from sitl.mission.mesh_record import load_run
from sitl.mission.replay import LABELFREE_COMPARED_FIELDS, differences, replay_arrays, replay_states

pytestmark = pytest.mark.sitl

SCENARIO = Path(__file__).parent / "scenarios" / "identity.toml"


@pytest.fixture(scope="module")
def lf_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("labelfree") / "run"
    summary = run([str(SCENARIO), "--out", str(out), "--quiet", "--no-plots", "--model", "kinematic",
                   "--labels", "label-free"])
    assert summary["status"] == "ok", summary["status"]
    scn = load_scenario(SCENARIO)
    return load_run(out), scn.replace(sensing=dc.replace(scn.sensing, labels="label-free"))


def test_label_free_mesh_mission_confirms_the_obstacle_and_no_friend(lf_run):
    r, scn = lf_run
    assert len(r["time_s"]) == scn.n_steps == 90 and r["present"].all()
    assert not r.meta.get("collision", False)
    ev = r.meta["events"]
    assert not [e for e in ev if e["kind"] == "collision"]
    # every payload accepted (a drop would make the comparison vacuous) and DETECTIONS flowed
    for name, part in r.meta["mesh"].items():
        assert part["dropped"] == 0 and part["received"] > 0, (name, part)
    assert r.meta["mesh"]["muav"]["traffic"]["received"]["detections"]["messages"] == 5 * 45, r.meta["mesh"]["muav"]["traffic"]
    scans = [e for e in ev if e["kind"] == "labelfree-scan"]
    assert len(scans) == 45 and sum(e["friend_gated"] for e in scans) > 4 * 45      # friends are in the maps
    c = track_counts(r.arrays)
    assert c["confirmed_track_ids"] == 1 and c["false_confirmed_tracks"] == 0 and c["friend_track_cycles"] == 0, c
    # the obstacle (appears at 14 s) is confirmed by 3 of 4 scans and credited from then on
    conf = [e for e in ev if e["kind"] == "track-confirmed"]
    assert len(conf) == 1 and 15.0 <= conf[0]["time_s"] <= 17.0, conf
    cred = np.isfinite(r["obstacle_est_enu_m"][:, 0, 0])
    k0 = int(round(conf[0]["time_s"] / scn.dt_s))
    assert cred[k0:].all() and not cred[:k0].any()
    err = r["obstacle_error_m"][k0:, 0]
    assert np.nanmax(err) < 2.0 and np.nanmedian(err) < 0.5, (np.nanmedian(err), np.nanmax(err))


def test_in_process_pipeline_gives_the_same_label_free_tracks_bitwise(lf_run):
    r, scn = lf_run
    ra = replay_arrays(scn, replay_states(scn, r["uav_pos_enu_m"], r["uav_vel_enu_mps"]))
    diff = differences(r, ra, LABELFREE_COMPARED_FIELDS)
    assert diff == {}, {f: c[:5] for f, c in diff.items()}
    assert np.isfinite(ra.lf_track_id).any() and np.isfinite(r["lf_track_state_enu"]).any()   # not vacuous
    assert r["avoid_active"][:, 0].any()             # the label-free track drove avoidance


def test_the_label_free_comparison_fails_on_a_1_mm_state_difference(lf_run):
    # positive control: u_3 moved 1 mm east at the sensing cycle k = 40 changes its scene channel,
    # its detections, the track and the guidance from that cycle on, never before
    r, scn = lf_run
    k = 40
    pos = np.array(r["uav_pos_enu_m"][:k + 2])
    pos[k, 2, 0] += 1e-3
    ra = replay_arrays(scn, replay_states(scn, pos, r["uav_vel_enu_mps"][:k + 2]))
    head = {f: np.asarray(r[f])[:k + 2] for f in LABELFREE_COMPARED_FIELDS}
    diff = differences(head, ra, LABELFREE_COMPARED_FIELDS)
    assert k in diff["lf_track_state_enu"] and k in diff["lf_track_cov"], diff
    assert all(c >= k for cs in diff.values() for c in cs)
