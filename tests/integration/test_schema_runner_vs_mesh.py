"""Issue 11 item 2: the same scenario through the in-process runner and a short 3-UAV mesh mission
(JSBSim autopilots, lockstep) gives runs that load with the one loader, conform to the one schema,
and summarize with the one function to the same keys and the same referee verdicts."""

import json
from argparse import Namespace

import numpy as np
import pytest

from companion.scenario import prepare_scenario
from sitl.mission import schema as S
from sitl.mission.launcher import run
from sitl.mission.mesh_record import MESH_ONLY_SUMMARY_KEYS
from sitl.mission.runner import run_mission
from sitl.mission.summary import MissionSummary, save_run, summarize

pytestmark = pytest.mark.sitl

ARGS = ["fixedwing", "--seed", "3", "--dt", "0.2", "--duration", "6", "--uavs", "3", "--follower", "deadbeat"]


def test_runner_and_mesh_runs_share_loader_schema_and_summary(tmp_path):
    # 3 UAVs cannot fuse a fix (4 reports): the obstacle is flown past untracked; its truth, the
    # referee and the summary are what this test compares
    mesh_summary = run([*ARGS, "--out", str(tmp_path / "mesh"), "--quiet", "--no-plots", "--allow-unobservable"])
    assert mesh_summary["status"] == "ok", mesh_summary["status"]
    scn = prepare_scenario(Namespace(scenario="fixedwing", seed=3, dt=0.2, duration=6.0, uavs=3,
                                     follower="deadbeat"))
    save_run(run_mission(scn), tmp_path / "runner", scn)
    mesh, runner = S.load_run(tmp_path / "mesh"), S.load_run(tmp_path / "runner")
    assert (mesh.kind, runner.kind) == ("mesh", "runner")
    for r in (mesh, runner):
        assert S.shape_problems(r.arrays) == [], r.kind
        np.testing.assert_array_equal(r["uav_ids"], scn.uav_ids)
    # one time axis: row k at k dt; the mesh flies cycles 0..T-1, the runner also keeps the end sample
    n = len(mesh["time_s"])
    assert n == 30 and len(runner["time_s"]) == n + 1
    np.testing.assert_allclose(runner["time_s"][:n], mesh["time_s"], atol=1e-9)
    # the same starting truth at cycle 0 (the formation's start), both producers, the same field
    np.testing.assert_allclose(mesh["uav_pos_enu_m"][0], runner["uav_pos_enu_m"][0], atol=0.5)
    sm, sr = summarize(mesh, scn), summarize(runner, scn)
    assert isinstance(sm, MissionSummary) and set(sm.as_dict()) == set(sr.as_dict())
    on_disk = json.loads((tmp_path / "mesh" / "summary.json").read_text())
    assert set(on_disk) == set(sm.as_dict()) | MESH_ONLY_SUMMARY_KEYS and set(json.loads((tmp_path / "runner" / "summary.json")
                                                                .read_text())) == set(sr.as_dict())
    # the world process's referee and the one referee over the mesh arrays agree
    assert on_disk["collision"] == sm.collision is False and sr.collision is False
    world = json.loads((tmp_path / "mesh" / "world.json").read_text())
    world_min = {o: min(d.values()) for o, d in world["min_obstacle_distance_m"].items()}
    assert set(world_min) == set(sm.min_obstacle_distance_m) and world_min
    for name, d in sm.min_obstacle_distance_m.items():
        assert d is not None and d == pytest.approx(world_min[name], abs=1e-9)
    assert set(sm.min_obstacle_distance_m) == set(sr.min_obstacle_distance_m)
