"""The weather-vs-calm real-time-factor benchmark (issue 15, sitl/mission/bench_rtf_wind.py) on stub
pairs (no mission flown): ratios, the 20 % claim, --resume / --budget, and the page it writes."""

from __future__ import annotations

import json

import pytest

from sitl.mission import bench_rtf_wind as B


def _run(wall, cpu, status="ok"):
    return {"status": status, "fe_mean_m": 3.0, "fly_wall_s": wall, "rtf": 400.0 / wall, "cpu_s": cpu,
            "load1": 2.0, "run_dir": "x"}


def test_pair_ratios_are_rtf_and_cpu_wind_over_calm():
    r = B.pair_ratios({"pair": 0, "order": "calm/wind", "wind": _run(80.0, 300.0), "calm": _run(64.0, 250.0)})
    assert r["rtf_ratio"] == pytest.approx(64.0 / 80.0) and r["cpu_ratio"] == pytest.approx(1.2)
    bad = B.pair_ratios({"pair": 1, "order": "wind/calm", "wind": _run(80.0, 300.0, "failed"), "calm": _run(64.0, 1.0)})
    assert bad["rtf_ratio"] is None and bad["cpu_ratio"] is None


def test_claim_inside_and_outside_the_bound():
    near = [B.pair_ratios({"pair": i, "order": "-", "wind": _run(66.0 + i, 300.0), "calm": _run(64.0, 290.0)})
            for i in range(4)]
    assert "is shown" in B.claim(near) and "NOT" not in B.claim(near)
    slow = [B.pair_ratios({"pair": i, "order": "-", "wind": _run(100.0 + i, 300.0), "calm": _run(64.0, 290.0)})
            for i in range(4)]
    assert "NOT shown" in B.claim(slow)
    assert B.claim(near[:1]) == ""


def test_main_resumes_budgets_and_writes_the_page(tmp_path, monkeypatch):
    flown = []

    def fake(i, out, **kw):
        flown.append(i)
        assert kw["scenarios"] == {"wind": "fixedwing_wind", "calm": "fixedwing"}
        return B.pair_ratios({"pair": i, "order": "calm/wind" if i % 2 == 0 else "wind/calm",
                              "wind": _run(70.0 + i, 300.0), "calm": _run(64.0, 280.0)})

    monkeypatch.setattr(B, "fly_pair", fake)
    page = tmp_path / "rtf_wind.md"
    monkeypatch.setattr(B, "bench_page_path", lambda name: page)
    out = tmp_path / "o"
    assert B.main(["--pairs", "2", "--out", str(out)]) == 0 and flown == [0, 1] and not page.exists()
    assert B.main(["--pairs", "3", "--out", str(out), "--resume", "--docs"]) == 0 and flown == [0, 1, 2]
    assert len(json.loads((out / "results.json").read_text())) == 3
    text = page.read_text()
    assert "| 2 | calm/wind | ok / ok |" in text and "Claim (3 pairs)" in text and "--resume" not in text
    assert B.main(["--pairs", "5", "--out", str(out), "--resume", "--budget", "0"]) == 0 and flown == [0, 1, 2]


def _write_run(d, timing, physics_wall_s, cpu_s, n=2):
    (d / "logs").mkdir(parents=True)
    for i in range(1, n + 1):
        (d / f"uav{i}.json").write_text(json.dumps({"timing_s": {k: v * i for k, v in timing.items()}}))
        (d / "logs" / f"sitl{i}.json").write_text(json.dumps({"physics_wall_s": physics_wall_s * i, "cpu_s": cpu_s}))


def test_phase_seconds_means_the_companions_and_autopilots(tmp_path):
    _write_run(tmp_path / "w", {"state_sense": 2.0, "wait_mesh": 4.0, "guidance": 1.0, "grant": 6.0}, 5.0, 3.0)
    got = B.phase_seconds(tmp_path / "w")
    assert got == pytest.approx({"state_sense": 3.0, "wait_mesh": 6.0, "guidance": 1.5, "grant": 9.0,
                                 "ap_physics_wall": 7.5, "ap_cpu": 3.0})
    assert B.phase_seconds(tmp_path / "missing") is None
    _write_run(tmp_path / "c", {"state_sense": 1.0, "wait_mesh": 4.0, "guidance": 1.0, "grant": 3.0}, 2.0, 2.0)
    rows = [{"pair": 0, "wind": {"run_dir": str(tmp_path / "w")}, "calm": {"run_dir": str(tmp_path / "c")}}]
    t = B.phase_table(rows)
    assert "| 0 | 3.0 / 1.5 | 6.0 / 6.0 | 1.5 / 1.5 | 9.0 / 4.5 | 7.5 / 3.0 | 3.0 / 2.0 |" in t
    assert B.phase_table([{"pair": 0, "wind": {"run_dir": "nope"}, "calm": {"run_dir": "nope"}}]) == ""
