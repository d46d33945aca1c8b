"""Each benchmark's ``--docs`` rewrites its page, and without ``--docs`` leaves it alone.

The benchmarks' heavy parts (missions, Monte Carlo, fuzzing) are replaced by stubs that return a
fixed table, so what is tested is the wiring at the end of each ``main``: the flag, the page path,
the command on the page and the table on it. The sensing and fusion benchmarks run for real (tiny
sizes) because they are cheap.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import pytest

import sitl.docs_page as docs_page
from sitl.docs_page import REGENERATE_PREFIX

TABLE = "| row | value |\n|---|---|\n| stub | 42 |"


@pytest.fixture
def pages(tmp_path, monkeypatch):
    """Redirect every ``bench_page_path(name)`` to ``tmp_path/docs/bench/<name>.md``."""
    def fake(name: str) -> Path:
        return tmp_path / "docs" / "bench" / f"{name}.md"
    for mod in ("sitl.bench_sensing", "sitl.mission.bench", "sitl.mission.bench_faults",
                "sitl.mission.fuzz", "sitl.reproduce.cli", "sitl.bench_fusion_docs", "sitl.mission.profile",
                "sitl.mission.bench_signing"):
        monkeypatch.setattr(f"{mod}.bench_page_path", fake)
    monkeypatch.setattr(docs_page, "bench_page_path", fake)
    return fake


def _command(page: Path) -> str:
    line = next(ln for ln in page.read_text().splitlines() if ln.startswith(REGENERATE_PREFIX))
    return line[len(REGENERATE_PREFIX):].strip("`")


def test_sensing_docs_flag(pages, tmp_path):
    from sitl import bench_sensing as bench

    args = ["--trials", "2", "--snr-db", "20", "--timing-reps", "1", "--no-progress", "--out", str(tmp_path / "o")]
    assert bench.main(args) == 0
    assert not pages("sensing").exists()                   # default off
    assert bench.main(args + ["--docs"]) == 0
    text = pages("sensing").read_text()
    assert _command(pages("sensing")) == "scripts/skyweave bench-sensing " + " ".join(args) + " --docs"
    assert "trials per point 2" in text and "![rmse_vs_snr](sensing/rmse_vs_snr.png)" in text
    assert (pages("sensing").parent / "sensing" / "rmse_vs_snr.png").stat().st_size > 1000


def test_fusion_docs_flag(pages, tmp_path, monkeypatch):
    from sitl import bench_fusion_docs

    def fake_main(argv):
        out = Path(argv[argv.index("--out") + 1])
        out.mkdir(parents=True, exist_ok=True)
        (out / "bench_fusion.txt").write_text("bench_fusion stub\n" + TABLE + "\n")
        (out / "bench_fusion.png").write_bytes(b"png")
        assert "--docs" not in argv                        # the fusion bench never sees the flag
        return 0

    monkeypatch.setattr(bench_fusion_docs.fusion_bench, "main", fake_main)
    args = ["--quick", "--out", str(tmp_path / "o")]
    assert bench_fusion_docs.main(args) == 0 and not pages("fusion").exists()
    assert bench_fusion_docs.main(args + ["--docs"]) == 0
    assert _command(pages("fusion")) == "scripts/skyweave bench-fusion --quick --out " + str(tmp_path / "o") + " --docs"
    assert "bench_fusion stub" in pages("fusion").read_text()


def test_mission_bench_docs_flag(pages, tmp_path, monkeypatch):
    from sitl.mission import bench

    summary = {"status": "ok", "real_time_factor": 10.0, "fly_wall_s": 6.0, "startup_s": 2.0, "collision": False,
               "late_cycles": 0}
    monkeypatch.setattr("sitl.mission.bench.run_mission", lambda tree, argv, out: bench.MissionCpu(summary, 3.0, 9.0))
    monkeypatch.setattr("sitl.mission.bench.raw_step_cpu_rate", lambda: 120_000.0)
    args = ["--uavs", "1", "--duration", "60", "--realtime", "0", "--out", str(tmp_path / "o")]
    assert bench.main(args) == 0 and not pages("mission").exists()
    assert bench.main(args + ["--docs"]) == 0
    text = pages("mission").read_text()
    assert "| 1 | 4 | 10.00 | 6.0 | 2.0 | 3.0 | 0.050 | 0.0010 | 50 |" in text and "![bench_mission](mission/bench_mission.png)" in text


def test_profile_docs_flag(pages, tmp_path, monkeypatch):
    from sitl.mission import profile

    def fake_profile(tree, mission_args, out, rate_hz):
        d = out / "profile"
        d.mkdir(parents=True, exist_ok=True)
        (d / "kind-sitl.svg").write_text("<svg/>")
        top = [("step (sitl/jsbsim_sim.py)", 0.5)]
        return {"tree": str(tree), "sim_s": 10.0, "fly_wall_s": 1.0, "startup_s": 2.0, "status": "ok",
                "total_cpu_s": 4.0, "flight_cpu_s": 3.0, "uavs": 1, "rate_hz": rate_hz,
                "kinds": [{"kind": "sitl", "processes": 1, "cpu_s": 4.0, "flight_cpu_s": 3.0, "startup_cpu_s": 1.0,
                           "share": 1.0, "flight_cpu_per_sim_s": 0.3, "top": top, "top_startup": top}],
                "processes": [{"name": "sitl0", "kind": "sitl", "cpu_s": 4.0, "startup_cpu_s": 1.0,
                               "flight_cpu_s": 3.0, "samples": 10, "top": top, "top_startup": top}]}

    monkeypatch.setattr(profile, "profile_tree", fake_profile)
    monkeypatch.setattr(profile, "raw_step_cpu_rate", lambda: 120_000.0)
    args = ["--uavs", "1", "--duration", "10", "--baseline", str(tmp_path), "--out", str(tmp_path / "o")]
    assert profile.main(args) == 0 and not pages("profile").exists()
    assert profile.main(args + ["--docs"]) == 0
    text = pages("profile").read_text()
    assert "### before" in text and "### after" in text and "| sitl0 | 4.00 | 1.00 | 3.00 |" in text
    assert "300.0x raw JSBSim" in text                  # 0.3 CPU-s per sim s / (120 / 120 000)
    assert "![before-sitl](profile/before-sitl.svg)" in text


def test_faults_bench_docs_flag(pages, tmp_path, monkeypatch):
    from sitl.mission import bench_faults

    png = tmp_path / "f.png"
    png.write_bytes(b"png")
    monkeypatch.setattr(bench_faults, "run_rows", lambda *a, **k: [{"status": "ok"}])
    monkeypatch.setattr(bench_faults, "table", lambda res: TABLE)
    monkeypatch.setattr(bench_faults, "plot", lambda res, out: png)
    assert bench_faults.main(["--quiet"]) == 0 and not pages("faults").exists()
    assert bench_faults.main(["--quiet", "--docs"]) == 0
    assert TABLE in pages("faults").read_text()
    assert _command(pages("faults")) == ".venv/bin/python scripts/bench_faults.py --quiet --docs"


def test_fuzz_docs_flag(pages, tmp_path, monkeypatch):
    from sitl.mission import fuzz
    from sitl.fuzz import FuzzResult

    row = FuzzResult(target="t", sent=3, received=3, dropped=3, accepted=0, crashes=0)
    monkeypatch.setattr("sitl.mission.fuzz.fuzz_sitl", lambda *a, **k: row)
    args = ["--zenoh", "0", "--link", "0", "--mavlink", "3", "--live-mavlink", "0", "--lockstep", "0",
            "--out", str(tmp_path / "o"), "--quiet"]
    assert fuzz.main(args) == 0 and not pages("fuzz").exists()
    assert fuzz.main(args + ["--docs"]) == 0
    text = pages("fuzz").read_text()
    assert "| t | 3 | 3 | 0 | 0 | yes |" in text and "FAILED" not in text


def test_reproduce_docs_flag(pages, tmp_path, monkeypatch):
    from sitl.reproduce import cli as reproduce
    from sitl.reproduce.plotting import FigureInfo

    written = []
    png = tmp_path / "f.png"
    png.write_bytes(b"png")
    info = FigureInfo(png, "6", "stub", 1, False)
    monkeypatch.setattr(reproduce, "run_all", lambda *a, **k: {"VF": None, "FF": None, "no-avoid": None})
    monkeypatch.setattr(reproduce, "save_run", lambda *a, **k: None)
    monkeypatch.setattr(reproduce.A, "compare_policies", lambda *a, **k: None)
    for name in ("fig06", "fig07", "figv", "fig14", "fig16"):
        monkeypatch.setattr(reproduce.FM, name, lambda *a, **k: info)
    monkeypatch.setattr(reproduce.FM, "fig_error", lambda *a, **k: info)
    monkeypatch.setattr(reproduce.FA, "fig08_09", lambda *a, **k: [])
    monkeypatch.setattr(reproduce.T, "awpf_rows", lambda *a, **k: [])
    monkeypatch.setattr(reproduce.T, "vfeo_rows", lambda *a, **k: [])
    monkeypatch.setattr(reproduce.T, "avoidance_rows", lambda *a, **k: [])
    monkeypatch.setattr(reproduce.T, "cost_rows", lambda *a, **k: [])
    monkeypatch.setattr(reproduce.T, "render", lambda rows: TABLE)
    monkeypatch.setattr(reproduce.T, "figure_table", lambda infos: "")
    monkeypatch.setattr(reproduce, "write_reproduction_page", lambda *a, **k: written.append(a))
    args = ["--seeds", "0", "--avoid-seeds", "0", "--awpf-seeds", "0", "--sizes", "", "--sensing-scenario", "",
            "--vfeo-avoid-scenario", "", "--out", str(tmp_path / "o"), "--no-progress"]
    assert reproduce.main(args) == 0 and not pages("reproduction").exists() and not written
    assert reproduce.main(args + ["--docs"]) == 0
    text = pages("reproduction").read_text()
    assert TABLE in text and "single missions" in text and len(written) == 1
    assert _command(pages("reproduction")).startswith("scripts/skyweave reproduce --seeds 0 --avoid-seeds 0 ")


def test_signing_docs_flag(pages, tmp_path, monkeypatch):
    from sitl.mission import bench_signing

    def fake_pair(i, out, **kw):
        run = {"status": "ok", "digest": "d" * 16, "fe_mean_m": 0.9, "fly_wall_s": 10.0 + i, "rtf": 20.0,
               "signing": True, "load1": 1.0, "run_dir": "x"}
        return {"pair": i, "on": run, "off": dict(run, fly_wall_s=10.0), "identical": True,
                "ratio": (10.0 + i) / 10.0, "order": "on/off"}

    monkeypatch.setattr(bench_signing, "fly_pair", fake_pair)
    args = ["--pairs", "2", "--out", str(tmp_path / "o")]
    assert bench_signing.main(args) == 0 and not pages("signing").exists()
    assert bench_signing.main(args + ["--docs"]) == 0
    text = pages("signing").read_text()
    assert "| 1 | on/off | yes (dddddddddddddddd) |" in text and "2 of 2 identical" in text
    assert _command(pages("signing")) == ".venv/bin/python scripts/bench_signing.py --pairs 2 --out " \
        f"{tmp_path / 'o'} --docs"
    # --resume keeps the pairs flown and flies only the missing ones (a benchmark split over lock holds)
    flown = []
    monkeypatch.setattr(bench_signing, "fly_pair", lambda i, out, **kw: flown.append(i) or fake_pair(i, out))
    assert bench_signing.main(["--pairs", "3", "--out", str(tmp_path / "o"), "--resume", "--docs"]) == 0
    assert flown == [2] and "3 of 3 identical" in pages("signing").read_text()
    assert "--resume" not in _command(pages("signing"))
