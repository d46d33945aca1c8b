"""``skyweave campaign`` with real missions (issue 16 item 3): a 3-point toy campaign (2 kinematic UAVs,
4 s lockstep missions) through the local pool, resumed, and through a local Ray with identical
per-mission records; a SIGINT keeps every finished row.

``sitl``: every mission starts the launcher's OS processes (world, MUAV, 2 SITL, 2 companions),
about 10 s of start-up each on an idle 2-core machine, so even the toy cannot be in the fast tier.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sitl.campaign import rows as R
from sitl.campaign.cli import main as campaign_main
from sitl.campaign.spec import load_spec

pytest.importorskip("pyarrow")
from sitl.campaign.tables import read_parquet  # noqa: E402

REPO = Path(__file__).resolve().parents[2]

TOY = """
[campaign]
name = "toy"
scenario = "fixedwing"
design = "grid"
seeds = [3]

[mission]
model = "kinematic"
uavs = 2
duration_s = 4.0
allow_unobservable = true
timeout_s = 300.0

[[param]]
path = "links.zenoh.all.loss_prob"
values = [0.0, 0.2, 0.4]
"""


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    d = tmp_path_factory.mktemp("campaign")
    spec = d / "toy.toml"
    spec.write_text(TOY)
    out = d / "local"
    assert campaign_main([str(spec), "--out", str(out), "--jobs", "2", "--quiet"]) == 0
    return spec, out, read_parquet(out / "missions.parquet")


def _hashes(rows):
    return {r["run_id"]: r["record_sha256"] for r in rows}


@pytest.mark.sitl
def test_local_pool_runs_every_point_once_and_records_seed_and_command(toy):
    spec, out, rows = toy
    c = load_spec(spec)
    assert [r["run_id"] for r in rows] == [r.run_id for r in c.runs]
    for r in rows:
        assert r["status"] == "ok" and r["exit_code"] == 0 and r["seed"] == 3, r
        assert len(r["record_sha256"]) == 64 and r["cycles"] == 8
        assert "--seed 3" in r["command"] and "--model kinematic" in r["command"]
    assert [r["param.links.zenoh.all.loss_prob"] for r in rows] == [0.0, 0.2, 0.4]
    assert rows[0]["faults"] == 0 < rows[2]["faults"]          # the swept loss reaches the mesh
    points = read_parquet(out / "points.parquet")
    assert [p["missions"] for p in points] == [1, 1, 1] and all(p["p_collision_hi"] > 0 for p in points)
    assert list((out / "plots").glob("*.png"))


@pytest.mark.sitl
def test_a_rerun_skips_complete_points_and_reruns_a_deleted_one_identically(toy, caplog):
    spec, out, rows = toy
    c = load_spec(spec)
    victim = R.run_dir(out, c.runs[1])
    keep = R.run_dir(out, c.runs[0]) / "summary.json"
    mtime = keep.stat().st_mtime_ns
    (victim / "summary.json").unlink()
    caplog.set_level("INFO", logger="skyweave.campaign")
    assert campaign_main([str(spec), "--out", str(out), "--jobs", "2", "--quiet"]) == 0
    assert "2 complete (skipped), 1 to run" in caplog.text
    assert keep.stat().st_mtime_ns == mtime
    again = read_parquet(out / "missions.parquet")
    assert _hashes(again) == _hashes(rows)          # same spec + seed: the same record, bit for bit


@pytest.mark.sitl
@pytest.mark.slow
def test_local_ray_gives_identical_per_mission_records(toy):
    pytest.importorskip("ray")
    spec, _, rows = toy
    out = spec.parent / "ray"
    assert campaign_main([str(spec), "--out", str(out), "--ray", "local", "--jobs", "2", "--quiet"]) == 0
    ray_rows = read_parquet(out / "missions.parquet")
    assert [r["status"] for r in ray_rows] == ["ok"] * 3
    assert _hashes(ray_rows) == _hashes(rows)


@pytest.mark.sitl
@pytest.mark.slow
def test_sigint_keeps_every_finished_row(tmp_path):
    spec = tmp_path / "toy.toml"
    spec.write_text(TOY.replace("seeds = [3]", "seeds = [3, 4]"))
    out = tmp_path / "c"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.Popen([sys.executable, "-m", "sitl.cli", "campaign", str(spec), "--out", str(out), "--jobs", "1",
                          "--quiet"], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 400
    while time.monotonic() < deadline and not (out / "missions.parquet").exists():
        time.sleep(0.5)
    assert (out / "missions.parquet").exists(), "no mission finished in 400 s"
    p.send_signal(signal.SIGINT)
    assert p.wait(timeout=200) == 130
    rows = read_parquet(out / "missions.parquet")
    assert 1 <= len(rows) < 6 and all(r["status"] == "ok" for r in rows)
    c = load_spec(spec)
    done = {r["run_id"] for r in rows}
    for run in c.runs:     # every run is either a finished row or will be rerun (never half-counted)
        assert (run.run_id in done) == (R.read_row(out, run, c) is not None)
