"""``skyweave campaign`` pure cores (issue 16 item 3): spec parsing and validation, grid / sweeps /
random expansion, dotted scenario paths, Wilson intervals, mean CI, aggregation, resume logic,
rows, Parquet tables; and the command's spec errors and ``--report`` (no mission process)."""

from __future__ import annotations

import json
import math
import tomllib

import numpy as np
import pytest

from companion.scenario import SCENARIO_DIR
from companion.usage import UsageError
from sitl import cli
from sitl.campaign import execute
from sitl.campaign import rows as R
from sitl.campaign.cli import subset
from sitl.campaign.patch import apply_overrides, parse_path, set_path
from sitl.campaign.spec import MissionOptions, expand_range, parse_spec, point_id
from sitl.campaign.stats import aggregate, mean_ci, wilson_interval
from sitl.campaign.tables import markdown_points, read_parquet, series, write_parquet

pytest.importorskip("pyarrow")


def spec(design="grid", params=None, seeds=2, mission=None, **camp):
    d = {"campaign": {"name": "t", "scenario": "fixedwing", "design": design, "seeds": seeds, **camp},
         "mission": mission or {"model": "kinematic", "uavs": 2, "duration_s": 4.0}}
    d["param"] = params if params is not None else [
        {"path": "links.zenoh.all.loss_prob", "values": [0.0, 0.2]},
        {"path": "links.mavlink.loss_prob", "range": [0.0, 0.2, 0.1]}]
    return d


# ---- dotted paths

def test_paths_set_nested_tables_and_arrays_of_tables_without_touching_the_input():
    doc = {"a": 1, "uav": [{"id": 1}, {"id": 2}]}
    out = set_path(doc, "links.zenoh.all.loss_prob", 0.3)
    assert out["links"] == {"zenoh": {"all": {"loss_prob": 0.3}}} and "links" not in doc
    assert set_path(doc, "uav[1].id", 7)["uav"] == [{"id": 1}, {"id": 7}] and doc["uav"][1]["id"] == 2
    assert parse_path("uav[2].start_enu_m") == [("uav", 2), ("start_enu_m", None)]
    assert apply_overrides(doc, {"b.c": 1, "a": 5}) == {"a": 5, "b": {"c": 1}, "uav": doc["uav"]}
    for bad in ("", "a..b", "a[x]", "1a"):
        with pytest.raises(ValueError):
            parse_path(bad)
    with pytest.raises(ValueError, match="out of range"):
        set_path(doc, "uav[5].id", 1)
    with pytest.raises(ValueError, match="not a table"):
        set_path(doc, "a.b", 1)


def test_range_includes_stop_and_rounds_float_steps():
    assert expand_range([0.0, 0.5, 0.1], "r") == (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)
    assert expand_range([0, 30, 10], "r") == (0, 10, 20, 30)
    assert expand_range([1.0, 1.0, 0.5], "r") == (1.0,)
    for bad in ([0, 1], [0, 1, 0], [1, 0, 0.1], [0, float("nan"), 1]):
        with pytest.raises(UsageError, match="^r: "):
            expand_range(bad, "r")


# ---- designs

def test_grid_is_the_cartesian_product_and_runs_are_seed_major():
    c = parse_spec(spec())
    assert len(c.points) == 2 * 3 and c.seeds == (0, 1)
    assert [p.params for p in c.points[:3]] == [
        {"links.zenoh.all.loss_prob": 0.0, "links.mavlink.loss_prob": 0.0},
        {"links.zenoh.all.loss_prob": 0.0, "links.mavlink.loss_prob": 0.1},
        {"links.zenoh.all.loss_prob": 0.0, "links.mavlink.loss_prob": 0.2}]
    runs = c.runs
    assert len(runs) == 12 and len({r.run_id for r in runs}) == 12
    assert [r.seed for r in runs] == [0] * 6 + [1] * 6
    assert len({p.point_id for p in c.points}) == 6


def test_sweeps_share_one_baseline_point():
    params = [{"path": "links.zenoh.all.loss_prob", "range": [0.0, 0.5, 0.1], "baseline": 0.0},
              {"path": "links.mavlink.loss_prob", "range": [0.0, 0.3, 0.1], "baseline": 0.0}]
    c = parse_spec(spec("sweeps", params, seeds=5))
    assert len(c.points) == 1 + 5 + 3 and len(c.runs) == 45
    assert c.points[0].params == {} and c.points[0].sweep is None
    assert [p.sweep for p in c.points[1:]] == ["links.zenoh.all.loss_prob"] * 5 + ["links.mavlink.loss_prob"] * 3
    # without a baseline each sweep keeps its own zero point
    params = [dict(p, baseline=None) for p in params]
    for p in params:
        p.pop("baseline")
    assert len(parse_spec(spec("sweeps", params)).points) == 1 + 6 + 4


def test_random_design_is_reproducible_from_its_sample_seed():
    params = [{"path": "links.zenoh.all.loss_prob", "uniform": [0.0, 0.5]},
              {"path": "follower.kind", "choice": ["policy", "deadbeat"]},
              {"path": "links.mavlink.reorder_depth", "integers": [1, 3]}]
    a = parse_spec(spec("random", params, samples=8, sample_seed=3))
    b = parse_spec(spec("random", params, samples=8, sample_seed=3))
    c = parse_spec(spec("random", params, samples=8, sample_seed=4))
    assert [p.params for p in a.points] == [p.params for p in b.points]
    assert [p.params for p in a.points] != [p.params for p in c.points]
    for p in a.points:
        assert 0.0 <= p.params["links.zenoh.all.loss_prob"] <= 0.5
        assert p.params["follower.kind"] in ("policy", "deadbeat")
        assert p.params["links.mavlink.reorder_depth"] in (1, 2, 3)


def test_point_ids_depend_on_params_scenario_and_mission_options():
    m = MissionOptions()
    base = point_id(0, "fixedwing", m, {"a": 1})
    assert base == point_id(0, "fixedwing", m, {"a": 1})
    assert base != point_id(0, "fixedwing", m, {"a": 2})
    assert base != point_id(0, "paper", m, {"a": 1})
    assert base != point_id(0, "fixedwing", MissionOptions(duration_s=10.0), {"a": 1})
    a = parse_spec(spec(), duration_s=250.0)
    assert a.mission.duration_s == 250.0 and a.points[0].point_id != parse_spec(spec()).points[0].point_id


@pytest.mark.parametrize("mutate,field", [
    (lambda d: d["campaign"].update(design="latin"), "campaign.design"),
    (lambda d: d["campaign"].update(colour=1), "campaign.colour"),
    (lambda d: d["campaign"].update(seeds=[1, 1]), "campaign.seeds"),
    (lambda d: d["campaign"].update(seeds=-2), "campaign.seeds"),
    (lambda d: d["campaign"].pop("name"), "campaign.name"),
    (lambda d: d["campaign"].update(scenario="nope"), "campaign.scenario"),
    (lambda d: d["mission"].update(model="x"), "mission.model"),
    (lambda d: d["mission"].update(duration_s=-1), "mission.duration_s"),
    (lambda d: d["param"][0].update(path="a..b"), "param[0].path"),
    (lambda d: d["param"][1].update(range=[0, 1]), "param[1].range"),
    (lambda d: d["param"][0].update(values=[0.1, 0.1]), "param[0].values"),
    (lambda d: d["param"][0].update(uniform=[0, 1]), "param[0].uniform"),
    (lambda d: d["param"][0].update(baseline=0.0), "param[0].baseline"),
    (lambda d: d["param"].append({"path": "links.mavlink.loss_prob", "values": [1]}), "param"),
    # the scenario validator names the scenario field, and the point
    (lambda d: d["param"][0].update(values=[0.0, 1.5]), "links.zenoh.all"),
    (lambda d: d["param"][0].update(path="links.zenoh.all.colour"), "links.zenoh.all"),
])
def test_spec_errors_name_the_field(mutate, field):
    d = spec()
    mutate(d)
    with pytest.raises(UsageError) as e:
        parse_spec(d)
    assert e.value.field == field or (field == "links.zenoh.all" and e.value.field.startswith(field)), str(e.value)


def test_a_bad_spec_is_one_line_on_stderr_and_exit_2(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text('[campaign]\nname = "t"\nscenario = "fixedwing"\n[[param]]\npath = "links.zenoh.all.loss_prob"\n'
                 'values = [2.0]\n')
    assert cli.main(["campaign", str(f), "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: links.zenoh.all: ") and "point p000-" in err[0]
    assert not (tmp_path / "c").exists()
    assert cli.main(["campaign", str(tmp_path / "missing.toml")]) == 2


def test_shipped_faults_campaign_parses():
    c = parse_spec(tomllib.loads((SCENARIO_DIR.parents[1] / "campaigns" / "faults.toml").read_text()))
    zen = [p.params["links.zenoh.all.loss_prob"] for p in c.points if p.sweep == "links.zenoh.all.loss_prob"]
    mav = [p.params["links.mavlink.loss_prob"] for p in c.points if p.sweep == "links.mavlink.loss_prob"]
    assert zen == [0.1, 0.2, 0.3, 0.4, 0.5] and mav == [0.1, 0.2, 0.3] and c.seeds == (0, 1, 2, 3, 4)


# ---- statistics

@pytest.mark.parametrize("k,n,lo,hi", [   # Newcombe (1998), Stat. Med. 17:857, Table I, method 3 (Wilson)
    (81, 263, 0.2553, 0.3662), (15, 148, 0.0624, 0.1605), (0, 20, 0.0, 0.1611), (1, 29, 0.0061, 0.1718),
    (0, 10, 0.0, 0.2775), (5, 10, 0.2366, 0.7634)])
def test_wilson_matches_published_values(k, n, lo, hi):
    a, b = wilson_interval(k, n)
    assert a == pytest.approx(lo, abs=5e-5) and b == pytest.approx(hi, abs=5e-5)


def test_wilson_is_symmetric_contains_p_and_rejects_bad_counts():
    for n in (1, 7, 50):
        for k in range(n + 1):
            lo, hi = wilson_interval(k, n)
            lo2, hi2 = wilson_interval(n - k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0
            assert lo == pytest.approx(1 - hi2, abs=1e-12) and hi == pytest.approx(1 - lo2, abs=1e-12)
    assert all(math.isnan(x) for x in wilson_interval(0, 0))
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_mean_ci_uses_student_t_and_ignores_nan():
    m, h, n = mean_ci([1, 2, 3, 4, 5, float("nan")])
    assert (m, n) == (3.0, 5) and h == pytest.approx(2.776445 * math.sqrt(2.5) / math.sqrt(5), rel=1e-6)
    assert mean_ci([2.0])[0] == 2.0 and math.isnan(mean_ci([2.0])[1])
    assert math.isnan(mean_ci([])[0]) and mean_ci([])[2] == 0


def _row(pid, idx, status="ok", collision=False, lost=False, fe=1.0, seed=0, x=0.0):
    return {"run_id": f"{pid}-s{seed}", "point_id": pid, "point_index": idx, "sweep": "", "seed": seed,
            "status": status, "collision": collision, "uav_lost": lost, "following_error_mean_m": fe,
            "min_obstacle_distance_m": 10.0 + seed, "min_inter_uav_distance_m": 5.0, "wall_s": 20.0, "param.x": x}


def test_aggregate_counts_trials_and_excludes_failed_missions():
    rows = [_row("a", 0, seed=0), _row("a", 0, "collision", True, seed=1, fe=3.0),
            _row("a", 0, "failed: world died", seed=2, fe=float("nan")),
            _row("b", 1, "uav-lost", lost=True, x=0.5), _row("b", 1, seed=1, x=0.5)]
    a, b = aggregate(rows[::-1], ["param.x"])
    assert (a["point_id"], a["missions"], a["trials"], a["failed"], a["collisions"]) == ("a", 3, 2, 1, 1)
    assert a["p_collision"] == 0.5 and (a["p_collision_lo"], a["p_collision_hi"]) == wilson_interval(1, 2)
    assert a["following_error_mean_m"] == 2.0 and a["following_n"] == 2 and a["min_obstacle_distance_m"] == 10.0
    assert (b["losses"], b["p_loss"], b["param.x"]) == (1, 0.5, 0.5)
    c = parse_spec(spec(params=[{"path": "links.zenoh.all.loss_prob", "values": [0.0, 0.5], "label": "x"}]))
    md = markdown_points(c, [dict(a, **{"param.links.zenoh.all.loss_prob": 0.0}),
                             dict(b, **{"param.links.zenoh.all.loss_prob": 0.5})]).splitlines()
    assert len(md) == 4 and md[0].startswith("| x | missions (trials)")
    assert "| 0.000 | 3 (2) | 1 | 0.50 [0.09, 0.91] |" in md[2]


# ---- rows, resume, tables

def test_mission_args_carry_seed_and_options(tmp_path):
    c = parse_spec(spec(mission={"model": "kinematic", "uavs": 2, "duration_s": 4.0, "allow_unobservable": True}))
    r = c.runs[7]
    a = R.mission_args(r, tmp_path / "s.toml", tmp_path / "run", c.mission)
    assert a[:3] == ["mission", "run", str(tmp_path / "s.toml")]
    for flag, v in (("--seed", str(r.seed)), ("--model", "kinematic"), ("--uavs", "2"), ("--duration", "4.0"),
                    ("--out", str(tmp_path / "run")), ("--clock", "lockstep")):
        assert a[a.index(flag) + 1] == v
    assert "--allow-unobservable" in a and "--stop-on-uav-loss" not in a


def _fake_run(d, status="ok", arrays=None, compressed=True):
    d.mkdir(parents=True, exist_ok=True)
    (d / "summary.json").write_text(json.dumps({
        "status": status, "collision": status == "collision", "collisions": [{}] if status == "collision" else [],
        "lost_uavs": [3] if status == "uav-lost" else [], "min_obstacle_distance_m": {"s1": 4.0, "s2": None},
        "min_inter_uav_distance_m": 6.5, "following_error_mean_m": None, "faults": {"zenoh.all loss": 12},
        "cycles": 8, "duration_s": 4.0, "wall_s": 9.0}))
    arrays = arrays or {"time_s": np.arange(3.0), "uav_ids": np.array([1, 2])}
    (np.savez_compressed if compressed else np.savez)(d / "mission.npz", **arrays)


def test_resume_skips_complete_runs_only(tmp_path):
    c = parse_spec(spec())
    r0, r1, r2 = c.runs[:3]
    _fake_run(R.run_dir(tmp_path, r0))
    _fake_run(R.run_dir(tmp_path, r1), status="interrupted")
    _fake_run(R.run_dir(tmp_path, r2), status="failed: sitl1 exited 1")
    assert R.read_row(tmp_path, r0, c)["status"] == "ok"
    assert R.read_row(tmp_path, r1, c) is None              # interrupted: rerun
    assert R.read_row(tmp_path, c.runs[3], c) is None       # never run
    s2 = R.read_summary(R.run_dir(tmp_path, r2))
    assert R.is_complete(s2) and not R.needs_run(s2) and R.needs_run(s2, retry_failed=True)
    (R.run_dir(tmp_path, c.runs[4])).mkdir(parents=True)
    (R.run_dir(tmp_path, c.runs[4]) / "summary.json").write_text("{trunc")
    assert R.read_row(tmp_path, c.runs[4], c) is None       # a torn summary: rerun


def test_row_fields_and_record_hash(tmp_path):
    c = parse_spec(spec())
    r = c.runs[1]
    a = {"time_s": np.arange(3.0), "uav_pos_enu_m": np.ones((3, 2, 3))}
    _fake_run(tmp_path / "x", arrays=a)
    _fake_run(tmp_path / "y", arrays=a, compressed=False)
    _fake_run(tmp_path / "z", arrays={**a, "time_s": np.arange(3.0) + 1e-12})
    h = R.record_sha256(tmp_path / "x")
    assert h == R.record_sha256(tmp_path / "y") != R.record_sha256(tmp_path / "z")
    assert R.record_sha256(tmp_path / "none") is None
    info = {"exit_code": 0, "wall_s": 11.0, "command": ["python", "-m", "sitl.cli", "mission", "run"]}
    row = R.summary_row(r, R.read_summary(tmp_path / "x"), info, h, c)
    assert set(R.ROW_FIELDS) <= set(row) and row["param.links.mavlink.loss_prob"] == 0.1
    assert (row["min_obstacle_distance_m"], row["faults"], row["record_sha256"]) == (4.0, 12, h)
    assert math.isnan(row["following_error_mean_m"]) and row["command"] == "python -m sitl.cli mission run"
    none = R.summary_row(r, None, {"exit_code": 1}, None, c)
    assert none["status"].startswith("failed") and none["exit_code"] == 1 and not R.verdict(none)


def test_parquet_round_trip_with_a_mixed_int_float_param(tmp_path):
    rows = [{"a": 1, "param.x": 0}, {"a": 2, "param.x": 0.1}, {"a": 3, "param.x": None}]
    back = read_parquet(write_parquet(tmp_path / "t.parquet", rows, ["a", "param.x"]))
    assert back == [{"a": 1, "param.x": 0.0}, {"a": 2, "param.x": 0.1}, {"a": 3, "param.x": None}]
    assert not (tmp_path / "t.parquet.tmp").exists()


def test_report_rewrites_tables_and_plots_from_run_folders_without_running(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text('[campaign]\nname = "t"\nscenario = "fixedwing"\ndesign = "sweeps"\nseeds = 2\n'
                 '[mission]\nmodel = "kinematic"\nuavs = 2\nduration_s = 4.0\n'
                 '[[param]]\npath = "links.zenoh.all.loss_prob"\nvalues = [0.0, 0.3]\nbaseline = 0.0\n')
    out = tmp_path / "c"
    assert cli.main(["campaign", str(f), "--out", str(out), "--dry-run"]) == 0
    c = parse_spec(tomllib.loads(f.read_text()))
    assert len(c.runs) == 4 and (out / "campaign.json").is_file()
    meta = json.loads((out / "campaign.json").read_text())
    assert [r["seed"] for r in meta["runs"]] == [0, 0, 1, 1] and all("--seed" in r["command"] for r in meta["runs"])
    for r, st in zip(c.runs, ("ok", "collision", "ok")):        # the 4th never ran
        _fake_run(R.run_dir(out, r), status=st)
    assert cli.main(["campaign", str(f), "--out", str(out), "--report", "--quiet"]) == 0
    missions = read_parquet(out / "missions.parquet")
    points = read_parquet(out / "points.parquet")
    assert [m["status"] for m in missions] == ["ok", "collision", "ok"]
    assert [(p["missions"], p["collisions"]) for p in points] == [(2, 0), (1, 1)]
    assert [p["param.links.zenoh.all.loss_prob"] for p in points] == [0.0, 0.3]
    assert (out / "plots" / "t-links_zenoh_all_loss_prob.png").stat().st_size > 1000
    assert [len(g) for _, g in series(c, points, "links.zenoh.all.loss_prob")] == [2]
    assert "P(collision)" in capsys.readouterr().out


def test_a_points_subset_keeps_the_whole_campaigns_tables(tmp_path):
    """``--points`` / ``--seeds`` restrict what runs, not what the tables hold: every finished mission
    of the campaign stays in missions.parquet (session 8: `--points 5,6,7,8` rewrote the faults
    campaign's table with 20 of its 45 finished missions)."""
    f = tmp_path / "s.toml"
    f.write_text('[campaign]\nname = "t"\nscenario = "fixedwing"\ndesign = "sweeps"\nseeds = 2\n'
                 '[mission]\nmodel = "kinematic"\nuavs = 2\nduration_s = 4.0\n'
                 '[[param]]\npath = "links.zenoh.all.loss_prob"\nvalues = [0.0, 0.3]\nbaseline = 0.0\n')
    out = tmp_path / "c"
    assert cli.main(["campaign", str(f), "--out", str(out), "--points", "1", "--seeds", "1", "--dry-run"]) == 0
    assert len(json.loads((out / "campaign.json").read_text())["runs"]) == 4      # the whole campaign
    c = parse_spec(tomllib.loads(f.read_text()))
    for r in c.runs:
        _fake_run(R.run_dir(out, r), status="ok")
    assert cli.main(["campaign", str(f), "--out", str(out), "--points", "1", "--report", "--quiet"]) == 0
    assert sorted(m["run_id"] for m in read_parquet(out / "missions.parquet")) == sorted(r.run_id for r in c.runs)
    assert [p["missions"] for p in read_parquet(out / "points.parquet")] == [2, 2]


def test_subset_keeps_point_ids_and_rejects_bad_indices():
    c = parse_spec(spec(seeds=3))
    s = subset(c, "4,1", 2)
    assert [p.point_id for p in s.points] == [c.points[1].point_id, c.points[4].point_id] and s.seeds == (0, 1)
    assert {r.run_id for r in s.runs} <= {r.run_id for r in c.runs}
    for bad in ("9", "x", ""):
        with pytest.raises(UsageError, match="--points"):
            subset(c, bad, None)


def test_ray_without_the_cluster_extra_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(execute, "ray_available", lambda: False)
    f = tmp_path / "s.toml"
    f.write_text('[campaign]\nname = "t"\nscenario = "fixedwing"\n')
    assert cli.main(["campaign", str(f), "--out", str(tmp_path / "c"), "--ray", "auto"]) == 2
    assert capsys.readouterr().err.strip() == "error: --ray: ray is not installed: pip install 'skyweave[cluster]'"


def test_plot_skips_a_sweep_with_no_finished_point(tmp_path):
    """A ``--points`` subset can leave a sweep with no finished point: the plot of the other
    sweep is still written (the faults campaign crashed in np.ptp of an empty axis)."""
    from sitl.campaign.tables import plot_campaign

    c = parse_spec(spec(design="sweeps", params=[
        {"path": "links.zenoh.all.loss_prob", "values": [0.0, 0.5], "baseline": 0.0, "label": "zenoh"},
        {"path": "links.mavlink.loss_prob", "values": [0.0, 0.3], "baseline": 0.0, "label": "mavlink"}]))
    zen = [dict(_row(f"p{i}", i, x=x), sweep="links.zenoh.all.loss_prob",
                **{"param.links.zenoh.all.loss_prob": x}) for i, x in ((1, 0.5),)]
    rows = [dict(r, seed=s, run_id=f"{r['run_id']}{s}") for r in zen for s in (0, 1)]
    aggs = aggregate(rows, ["param.links.zenoh.all.loss_prob", "param.links.mavlink.loss_prob"])
    files = plot_campaign(c, aggs, tmp_path)
    assert len(files) == 2 and all(f.is_file() and f.stat().st_size > 1000 for f in files)
