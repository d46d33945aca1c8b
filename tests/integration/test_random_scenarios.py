"""Randomised scenario tier (issue 11 item 5): generated scenarios (sitl.scenario_gen, one seed each)
through the in-process runner (slow) and the JSBSim mesh mission (sitl).

Pass: the mission ends without exception (mesh: status ok and a complete run folder) and no UAV
collides with an obstacle, except with an obstacle the generator itself predicted unavoidable
(sitl.scenario_risk states the rule). A failing seed stays in REGRESSION_* with a one-line reason.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

# the in-process runner and the launcher (the lead moves them to sitl.mission.*: change here only)
from sitl.mission.launcher import run as run_mesh_mission
from sitl.mission.metrics import collision_distances, obstacle_min_distances
from sitl.mission.runner import run_mission
from sitl.scenario_gen import GenOptions, generate
from sitl.scenario_toml import scenario_to_toml

#: In-process tier: the generator's defaults (25-45 s missions, dt 0.5 s).
INPROCESS_OPTIONS = GenOptions()
INPROCESS_SEEDS = range(200)
#: Seeds that failed once, kept as regression cases (seed: one-line reason). The options are
#: INPROCESS_OPTIONS; they run in the same test as the range above (and stay if it changes).
REGRESSION_INPROCESS: dict[int, str] = {
    32: "4 UAVs, pop-up predicted avoidable but hit: generator rule fixed (a first fix needs 5 reports, not 4)",
}

#: Mesh tier: JSBSim-flyable scenarios, short (the start-up of 2 processes per UAV dominates).
MESH_OPTIONS = GenOptions(jsbsim=True, min_uavs=3, max_uavs=5, duration_s=(15.0, 20.0))
MESH_SEEDS = range(10)
#: Seeds of MESH_OPTIONS that failed once (seed: one-line reason), kept.
REGRESSION_MESH: dict[int, str] = {
    0: "generator raised on a 15-20 s mission (receding: numpy uniform high < low); fixed in sitl.scenario_gen",
    5: "generator raised on a 15-20 s mission (t_cpa draw bounds crossed); fixed in sitl.scenario_gen",
}
#: Seeds of MESH_OPTIONS that fail on a known, not yet fixed cause (seed: reason): xfail.
XFAIL_MESH: dict[int, str] = {}


def _unexpected_collisions(g, rec) -> list[str]:
    """Obstacles a UAV collided with (referee: sitl.mission.metrics) that were not predicted unavoidable."""
    dmin = obstacle_min_distances(rec)
    cd = collision_distances(rec)
    scn = g.scenario
    hit = [scn.obstacles[o].name for o in range(len(scn.obstacles)) if np.any(dmin[o] <= cd[o])]
    return [h for h in hit if h not in g.unavoidable]


@pytest.mark.slow
@pytest.mark.parametrize("seed", sorted(set(INPROCESS_SEEDS) | set(REGRESSION_INPROCESS)))
def test_generated_scenario_in_process(seed):
    g = generate(seed, INPROCESS_OPTIONS)
    rec = run_mission(g.scenario)
    assert len(rec["time_s"]) == g.scenario.n_steps + 1
    assert np.all(np.isfinite(rec["uav_pos_enu_m"]))
    bad = _unexpected_collisions(g, rec)
    assert not bad, f"seed {seed}: collision with {bad} not predicted unavoidable ({g.scenario.description})"


def _mesh_params():
    out = []
    for s in sorted(set(MESH_SEEDS) | set(REGRESSION_MESH) | set(XFAIL_MESH)):
        marks = [pytest.mark.xfail(reason=XFAIL_MESH[s], strict=False)] if s in XFAIL_MESH else []
        out.append(pytest.param(s, marks=marks))
    return out


@pytest.mark.sitl
@pytest.mark.parametrize("seed", _mesh_params())
def test_generated_scenario_mesh_mission(seed, tmp_path):
    g = generate(seed, MESH_OPTIONS)
    path = tmp_path / f"gen{seed}.toml"
    path.write_text(scenario_to_toml(g.scenario, f"sitl.scenario_gen seed {seed} (MESH_OPTIONS)"))
    out = tmp_path / "run"
    # --allow-unobservable: formations of 3-4 UAVs cannot start a track (the generator predicts their
    # collision-course obstacles unavoidable); a collision is then status "collision" (exit 3), allowed below
    summary = run_mesh_mission([str(path), "--out", str(out), "--no-plots", "--quiet", "--allow-unobservable"])
    assert summary["status"] in ("ok", "collision"), summary["status"]
    names = {p.name for p in out.iterdir()}
    want = {"mission.npz", "mission.json", "summary.json"} | {f"uav{u}.{x}" for u in g.scenario.uav_ids
                                                             for x in ("npz", "json")}
    assert want <= names, sorted(want - names)
    s = json.loads((out / "summary.json").read_text())
    hits = {c["obstacle"] for c in s.get("collisions", [])} if s.get("collision") else set()
    assert hits <= set(g.unavoidable), (hits, g.unavoidable)


@pytest.mark.sitl
@pytest.mark.slow
def test_regress_7uav_receding_completes_with_every_record(tmp_path):
    # issue 11 "What it must show": 7 UAVs, a small obstacle left behind receding past 600 m (~95 s wall)
    out = tmp_path / "run"
    summary = run_mesh_mission(["regress_7uav_receding", "--out", str(out), "--no-plots", "--quiet",
                                "--follower", "deadbeat"])
    assert summary["status"] == "ok", summary["status"]
    names = {p.name for p in out.iterdir()}
    assert {f"uav{u}.{x}" for u in range(1, 8) for x in ("npz", "json")} <= names
    assert not summary["collision"]
