"""The run folder of ``skyweave mission run``: refuse to mix runs, remember how the run was launched,
and re-merge a folder afterwards (``skyweave mission merge RUN``; issue 13 items 5 and 8).

* :func:`prepare_run_dir`: an existing, non-empty ``--out`` is refused unless ``--overwrite``;
  with ``--overwrite`` only the files a run writes are removed (never anything else there).
* :func:`write_launch`: ``launch.json`` (atomic) at start-up: the scenario and its overrides, so
  that a run whose launcher died can still be merged.
* :func:`merge_main`: ``skyweave mission merge RUN [--no-plots]`` merges whatever process records
  exist (complete or partial chunks) into ``mission.npz`` / ``mission.json`` / ``summary.json``.
  A run whose launcher never wrote a summary gets the status ``failed: launcher died``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path
from types import SimpleNamespace

from companion.recorder import DiskFull, atomic_write_text
from companion.scenario import prepare_scenario
from sitl.mission.mesh_record import write_run
from sitl.mission.status import exit_code

#: what a run writes into its folder (``--overwrite`` removes exactly these)
RUN_FILE_PATTERNS: tuple[str, ...] = ("*.npz", "*.json", "*.jsonl", "*.tlog", ".*.tmp", ".reserve")
RUN_SUBDIRS: tuple[str, ...] = ("logs", "plots", "keys", "security")
#: the overrides of a run that define its scenario (``prepare_scenario`` arguments)
SCENARIO_ARGS: tuple[str, ...] = ("scenario", "seed", "duration", "uavs", "dt", "follower")


class RunFolderError(ValueError):
    """``--out`` cannot be used (``field``: the option; the message is one line)."""

    def __init__(self, field: str, problem: str) -> None:
        super().__init__(f"{field}: {problem}")
        self.field, self.problem = field, problem


def prepare_run_dir(run_dir: Path, overwrite: bool) -> Path:
    """Create ``run_dir``; refuse it when it already holds files unless ``overwrite``, which removes
    the files of a previous run (:data:`RUN_FILE_PATTERNS`, :data:`RUN_SUBDIRS`) and nothing else."""
    d = Path(run_dir)
    if d.exists() and not d.is_dir():
        raise RunFolderError("--out", f"{d} exists and is not a folder")
    if d.exists() and any(d.iterdir()):
        if not overwrite:
            raise RunFolderError("--out", f"{d} is not empty (a previous run?); pass --overwrite to replace it")
        for pat in RUN_FILE_PATTERNS:
            for p in d.glob(pat):
                if p.is_file():
                    p.unlink()
        for sub in RUN_SUBDIRS:
            if (d / sub).is_dir():
                shutil.rmtree(d / sub)
    d.mkdir(parents=True, exist_ok=True)
    return d


#: Space the launcher holds back in the run folder (``.reserve``) and frees before it writes the merged
#: record and summary: a run that filled its disk still ends with a valid summary, bytes.
RESERVE_BYTES: int = 256 * 1024


def reserve_space(run_dir: Path, nbytes: int = RESERVE_BYTES) -> Path | None:
    """Hold ``nbytes`` in ``<run_dir>/.reserve`` (None when even that does not fit)."""
    p = Path(run_dir) / ".reserve"
    try:
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            os.write(fd, bytes(nbytes))
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        release_space(p)
        return None
    return p


def release_space(p: Path | None) -> None:
    if p is not None:
        try:
            os.unlink(p)
        except OSError:
            pass


def write_launch(run_dir: Path, args, extra: dict) -> Path:
    """``launch.json``: the scenario arguments of the run plus ``extra`` (clock, mission, pid)."""
    doc = {"scenario_args": {k: (str(getattr(args, k)) if k == "scenario" else getattr(args, k))
                             for k in SCENARIO_ARGS}, **extra}
    return atomic_write_text(Path(run_dir) / "launch.json", json.dumps(doc, indent=1, default=str))


def scenario_of(run_dir: Path):
    """The scenario a run folder was launched with (from ``launch.json``)."""
    p = Path(run_dir) / "launch.json"
    if not p.exists():
        raise RunFolderError("RUN", f"{run_dir} has no launch.json (not a mission run folder)")
    doc = json.loads(p.read_text())
    return prepare_scenario(SimpleNamespace(**doc["scenario_args"])), doc


def remerge(run_dir: Path, *, plots: bool = False) -> dict:
    """Merge ``run_dir`` again from what exists; keeps the launcher's info when it wrote one."""
    d = Path(run_dir)
    scn, doc = scenario_of(d)
    info = {}
    mj = d / "mission.json"
    if mj.exists():
        try:
            info = json.loads(mj.read_text()).get("info", {})
        except (OSError, json.JSONDecodeError):
            info = {}
    if not info:
        info = {"run_dir": str(d), "scenario": scn.name, "clock": doc.get("clock"), "uavs": len(scn.uavs),
                "duration_s": scn.duration_s, "seed": scn.seed, "mission": doc.get("mission"),
                "status": "failed: launcher died (merged afterwards by `skyweave mission merge`)"}
    info["merged_afterwards"] = True
    return write_run(d, scn, info, plots=plots)


def merge_main(argv: list[str]) -> int:
    """``skyweave mission merge RUN [--plots]``: exits with the merged status's code, as ``mission run``
    does (:func:`sitl.mission.status.exit_code`: 0 ok, 1 failed, 3 collision, 4 uav-lost, 5
    ground-impact, 6 degraded, 130 interrupted), 2 with a one-line error when RUN is not a run folder
    or the disk is full."""
    ap = argparse.ArgumentParser(prog="skyweave mission merge", description=merge_main.__doc__.split("\n")[0])
    ap.add_argument("run", type=Path, help="a run folder of `skyweave mission run`")
    ap.add_argument("--plots", action="store_true", help="also draw plots/*.png")
    a = ap.parse_args(argv)
    try:
        s = remerge(a.run, plots=a.plots)
    except RunFolderError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except DiskFull as exc:
        print(f"error: RUN: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({k: s.get(k) for k in ("status", "run_dir", "parts", "partial", "cycles")}, indent=1))
    return exit_code(s.get("status"))
