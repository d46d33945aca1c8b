"""The one record schema, loader and summarize (issue 11 item 2): a runner record converts to the
schema, round-trips through a run folder, and summarizes with the same function and keys as a mesh
run; the referee gives the same collision verdict from either producer's record."""

import json
from pathlib import Path
from dataclasses import fields, replace

import numpy as np
import pytest

from sitl.mission import metrics as M
from sitl.mission import schema as S
from sitl.mission.mesh_record import COMPANION_FIELDS
from sitl.mission.record import load_record
from sitl.mission.runner import run_mission
from sitl.mission.summary import MissionSummary, save_run, summarize
from tests.unit.test_mission_runner import _short

#: the keys summary.json had before the one summarize (write_run); every one must still be there
MESH_SUMMARY_KEYS = {
    "status", "run_dir", "scenario", "seed", "clock", "uavs", "cycles", "duration_s", "collision", "collisions",
    "min_obstacle_distance_m", "min_inter_uav_distance_m", "following_start_s", "following_error_mean_m",
    "following_error_p95_m", "following_error_max_all_m", "events", "lost_uavs", "presence_events", "startup_s",
    "fly_wall_s", "real_time_factor", "late_cycles", "wall_s", "kill", "mesh_dropped", "mesh_absent", "faults",
    "failsafe_events"}


@pytest.fixture(scope="module")
def rec():
    return run_mission(_short())


def test_runner_record_conforms_to_the_schema(rec):
    run = S.run_from_record(rec)
    assert run.kind == "runner" and S.shape_problems(run.arrays) == []
    T = len(run["time_s"])
    assert T == len(rec["time_s"]) == rec["v_cmd_enu_mps"].shape[0] + 1
    # one time axis: a command row per sample, none issued at the last one
    assert np.isnan(run["v_cmd_enu_mps"][-1]).all() and not run["avoid_active"][-1].any()
    np.testing.assert_array_equal(run["v_cmd_enu_mps"][:-1], rec["v_cmd_enu_mps"])
    np.testing.assert_array_equal(run["vft_enu_m"], rec["vft_assigned_enu_m"])
    np.testing.assert_array_equal(run["obstacle_eps_p_m"], rec["est_sigma_p_m"])
    # NaN conventions: truth NaN before the obstacle appears (2 s), estimate NaN without a track
    assert np.isnan(run["obstacle_pos_enu_m"][0]).all() and np.isnan(run["obstacle_dist_m"][0]).all()
    assert np.isnan(run["obstacle_error_m"][~np.isfinite(run["obstacle_eps_p_m"])]).all()
    assert run["present"].all()


def test_schema_lists_every_array_of_both_producers(rec):
    run = S.run_from_record(rec)
    assert set(run.arrays) <= set(S.FIELD), set(run.arrays) - set(S.FIELD)
    mesh = {"time_s", "uav_ids", "obstacle_names", "uav_pos_enu_m", "uav_vel_enu_mps", "obstacle_pos_enu_m",
            "obstacle_dist_m", "vft_enu_m", "following_error_m", "obstacle_est_enu_m", "obstacle_eps_p_m",
            "present", "obstacle_error_m", "following_error_muav_m", *COMPANION_FIELDS}
    assert mesh <= set(S.FIELD) and set(S.REQUIRED) <= mesh


def test_run_folder_round_trip_and_old_prefix(rec, tmp_path):
    d = save_run(rec, tmp_path / "run")
    run = S.load_run(d)
    assert run.kind == "runner"
    back = S.record_from_run(run)
    assert set(back.arrays) == set(rec.arrays)
    for k in rec.arrays:
        np.testing.assert_array_equal(back[k], rec[k], err_msg=k)
    assert list(back.events) == sorted(rec.events, key=lambda e: (e["time_s"], e["kind"]))   # time-sorted
    summ = json.loads((d / "summary.json").read_text())
    assert summ["kind"] == "runner" and summ["cycles"] == len(rec["time_s"]) and summ["run_dir"] == str(d)
    # an old prefix record loads with the same loader; load_record refuses a folder clearly
    rec.save(tmp_path / "old")
    old = S.load_run(tmp_path / "old")
    np.testing.assert_array_equal(old["vft_enu_m"], run["vft_enu_m"])
    with pytest.raises(ValueError, match="run folder"):
        load_record(d)
    with pytest.raises(ValueError, match="not a run folder"):
        S.load_run(tmp_path / "nothing")


def test_one_summarize_same_keys_for_runner_and_mesh_shaped_runs(rec):
    s = summarize(rec)
    assert isinstance(s, MissionSummary)
    keys = set(s.as_dict())
    assert MESH_SUMMARY_KEYS <= keys and keys == {f.name for f in fields(MissionSummary)}
    assert s.kind == "runner" and s.cycles == len(rec["time_s"]) and s.status == "ok"
    assert s.following_error_mean_m is not None and s.following_start_s is not None
    # the same arrays presented as a mesh run (no scenario, no record meta): same referee distances
    run = S.run_from_record(rec)
    mesh = S.Run({k: v for k, v in run.arrays.items()}, {"events": run.events, "info": {}, "mesh": {}}, "mesh")
    sm = summarize(mesh)
    assert sm.min_obstacle_distance_m == s.min_obstacle_distance_m
    assert sm.min_inter_uav_distance_m == s.min_inter_uav_distance_m
    assert sm.following_error_mean_m == s.following_error_mean_m


def test_referee_same_collision_verdict_from_either_record():
    scn = _short()
    scn = scn.replace(avoidance=replace(scn.avoidance, enabled=False), vfeo=replace(scn.vfeo, enabled=False))
    rec = run_mission(scn)
    paper = M.summarize(rec)
    one = summarize(rec)
    assert paper.collision and one.collision            # the head-on crossing without avoidance
    hit = {(c["obstacle"], c["uav_id"]) for c in one.collisions}
    assert hit == {("head-on", int(scn.uav_ids[p])) for o, p in np.argwhere(
        paper.min_obstacle_distance_m <= paper.collision_distance_m)}
    # a mesh-shaped run of the same truth, judged with the scenario's geometry, agrees event by event
    run = S.run_from_record(rec)
    mesh = S.Run(dict(run.arrays), {"events": [], "info": {}, "mesh": {}}, "mesh")
    assert summarize(mesh, scn).collisions == one.collisions
    # without geometry a mesh run takes the world process's collision events
    mesh_ev = S.Run(dict(run.arrays), {"events": one.collisions, "info": {}, "mesh": {}}, "mesh")
    assert summarize(mesh_ev).collision and summarize(mesh_ev).collisions == one.collisions
    assert np.min(paper.min_obstacle_distance_m) == pytest.approx(one.min_obstacle_distance_m["head-on"], abs=1e-12)


def test_docs_records_page_lists_the_schema():
    page = (Path(__file__).resolve().parents[2] / "docs" / "records.md").read_text()
    assert S.markdown_table() in page


def test_summarize_an_empty_failed_mesh_run():
    # what merge makes of a run whose world wrote nothing: T = 0, truth arrays shape (0,)
    P, O = 3, 1
    a = {"time_s": np.zeros(0), "uav_ids": np.array([1, 2, 3]), "obstacle_names": np.array(["s2"]),
         "uav_pos_enu_m": np.zeros((0,)), "uav_vel_enu_mps": np.zeros((0,)), "obstacle_pos_enu_m": np.zeros((0,)),
         "obstacle_dist_m": np.zeros((0,)), "vft_enu_m": np.full((0, P, 3), np.nan),
         "following_error_m": np.full((0, P), np.nan), "obstacle_est_enu_m": np.full((0, O, 3), np.nan),
         "obstacle_eps_p_m": np.full((0, O), np.nan), "present": np.zeros((0, P), bool),
         "obstacle_error_m": np.zeros((0, O)), "avoid_active": np.zeros((0, P), bool)}
    run = S.Run(a, {"events": [], "info": {"status": "failed: world exited with 1"}, "mesh": {}}, "mesh")
    s = summarize(run, _short(uavs=_short().uavs[:3]))
    assert s.cycles == 0 and not s.collision and s.status.startswith("failed")
    assert s.min_obstacle_distance_m == {"s2": None} and s.min_inter_uav_distance_m is None
    assert s.following_error_mean_m is None and s.following_start_s is None
