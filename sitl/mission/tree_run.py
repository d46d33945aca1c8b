"""Run the mission launcher of a given source tree in a subprocess and measure its CPU (issue 16).

The benchmarks compare two checkouts in one run (before = a baseline worktree, after = this one):
each mission runs ``sitl.mission.launcher.run`` of ``tree`` (``PYTHONPATH=tree``, cwd ``tree``)
in a fresh interpreter, and ``os.wait4`` gives the CPU time (user + system) of that launcher and
every process it started and reaped: the whole mission, Zenoh router and native threads included.

Both trees run with byte-code caching on in a per-tree cache folder (:func:`mission_env`):
``PYTHONDONTWRITEBYTECODE`` (set in some sandboxes) would make every process recompile every
first-party module at each start, which is not what an installed system does.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

#: where each tree's byte-code cache goes (PYTHONPYCACHEPREFIX), one sub-folder per tree
PYCACHE_ROOT = Path("/tmp") / "skyweave-pycache"
RUNNER = ("import json, sys\nfrom sitl.mission.launcher import run\n"
          "s = run(sys.argv[2:])\nopen(sys.argv[1], 'w').write(json.dumps(s, default=str))\n")


def mission_env(tree: Path, base: dict | None = None) -> dict:
    """The environment of a mission of ``tree``: its sources first on the path, byte-code cached
    under :data:`PYCACHE_ROOT` / <tree path> (never in the tree itself)."""
    env = dict(os.environ if base is None else base)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    env["PYTHONPATH"] = str(tree)
    env["PYTHONPYCACHEPREFIX"] = str(PYCACHE_ROOT / str(Path(tree).resolve()).strip("/").replace("/", "+"))
    return env


#: the entry modules of a mission's processes: importing them compiles (and caches) their byte code
ENTRY_MODULES = ("sitl.mission.launcher", "sitl.autopilot", "sitl.lockstep_companion", "sitl.world",
                 "companion.muav", "companion.companion_proc")


_WARMED: set[str] = set()


def warm_bytecode(tree: Path) -> None:
    """Import every entry module of ``tree`` once in its :func:`mission_env` (once per tree and
    interpreter), so that the first measured mission does not pay for compiling."""
    if str(Path(tree).resolve()) in _WARMED:
        return
    _WARMED.add(str(Path(tree).resolve()))
    subprocess.run([sys.executable, "-c", "import importlib, sys\nfor m in sys.argv[1:]: importlib.import_module(m)",
                    *ENTRY_MODULES], cwd=str(tree), env=mission_env(tree), check=False,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=600)


def start_mission(tree: Path, mission_args: list[str], out: Path, log_file: Path) -> tuple[subprocess.Popen, Path]:
    """Start ``launcher.run(mission_args + --out out/run --overwrite)`` of ``tree``; returns the
    process and the file its summary (JSON) will be written to. ``out`` is resolved here: the
    process runs in ``tree``, so a relative path would land inside the other tree."""
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    warm_bytecode(tree)
    summary_file = out / "launcher_summary.json"
    summary_file.unlink(missing_ok=True)
    with open(log_file, "wb") as fh:
        proc = subprocess.Popen([sys.executable, "-c", RUNNER, str(summary_file), *mission_args,
                                 "--out", str(out / "run"), "--overwrite"],
                                cwd=str(tree), env=mission_env(tree), stdout=subprocess.DEVNULL, stderr=fh)
    return proc, summary_file


@dataclass(frozen=True)
class MissionCpu:
    """One mission of one tree: its launcher summary, CPU seconds (user + system of the launcher and
    all its reaped children) and the wall seconds of the whole subprocess."""

    summary: dict
    cpu_s: float
    wall_s: float


def wait_mission(proc: subprocess.Popen, summary_file: Path, tree: Path, log_file: Path) -> MissionCpu:
    """Reap ``proc`` with ``os.wait4`` (its exact CPU) and read its summary; RuntimeError if it failed."""
    t0 = time.perf_counter()
    _, status, ru = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0 or not summary_file.is_file():
        raise RuntimeError(f"mission of {tree} failed (exit {proc.returncode}): see {log_file}")
    return MissionCpu(json.loads(summary_file.read_text()), ru.ru_utime + ru.ru_stime, time.perf_counter() - t0)


def run_mission(tree: Path, mission_args: list[str], out: Path) -> MissionCpu:
    """:func:`start_mission` + :func:`wait_mission` (``out/launcher.log`` keeps its output,
    ``out/cpu.json`` the CPU and wall seconds: an interrupted benchmark keeps what it measured)."""
    t0 = time.perf_counter()
    proc, summary_file = start_mission(tree, mission_args, out, out / "launcher.log")
    m = wait_mission(proc, summary_file, tree, out / "launcher.log")
    m = MissionCpu(m.summary, m.cpu_s, time.perf_counter() - t0)
    (out / "cpu.json").write_text(json.dumps({"tree": str(tree), "cpu_s": m.cpu_s, "wall_s": m.wall_s}))
    return m
