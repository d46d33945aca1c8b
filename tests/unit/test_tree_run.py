"""sitl/mission/tree_run.py: a mission of another source tree (bench_mission / profile_mission --baseline)."""

from __future__ import annotations

import subprocess
from pathlib import Path

from sitl.mission import tree_run


def test_relative_out_is_resolved_before_the_process_runs_in_the_other_tree(tmp_path, monkeypatch):
    """The launcher runs with cwd = the baseline tree: a relative --out (and summary file) must not land
    inside that tree (session 8: `--out out/bench_mission_s8` wrote the baseline's run into wt-base)."""
    seen = {}

    class FakePopen:
        def __init__(self, cmd, cwd=None, **kw):
            seen["cmd"], seen["cwd"] = cmd, cwd

    monkeypatch.setattr(subprocess, "Popen", FakePopen)
    monkeypatch.setattr(tree_run, "warm_bytecode", lambda tree: None)
    monkeypatch.chdir(tmp_path)
    other = tmp_path / "other_tree"
    other.mkdir()
    _, summary = tree_run.start_mission(other, ["fixedwing"], Path("out/rel"), tmp_path / "l.log")
    out_arg = seen["cmd"][seen["cmd"].index("--out") + 1]
    assert seen["cwd"] == str(other)
    assert Path(out_arg).is_absolute() and Path(out_arg) == (tmp_path / "out/rel/run").resolve()
    assert summary.is_absolute() and summary.parent == (tmp_path / "out/rel").resolve()
    assert Path(seen["cmd"][3]).is_absolute()          # the summary file argument of the runner
