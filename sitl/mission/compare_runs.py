"""Compare two mission run folders: are their records bit-identical? (issue 16, determinism check).

``python -m sitl.mission.compare_runs RUN_A RUN_B`` (also ``scripts/compare_runs.py``) compares

* every array of every ``*.npz`` record the two folders share (``mission.npz``, the per-process
  ``uav<i>.npz`` / ``world.npz`` / ``muav.npz``): same names, dtypes, shapes and bytes
  (``np.array_equal`` with NaN equal to NaN, so a NaN in the same place is identical);
* the numbers, strings and flags of ``summary.json``, leaf by leaf, except the wall-clock ones
  (:data:`WALL_CLOCK_KEYS`: start-up, wall and real-time factor, presence event times, run folder),
  which differ between any two runs.

Exit 0 when identical, 1 when something differs (each difference one line), 2 on a usage error
(``error: <field>: <problem>``). Pure comparison: it never changes either folder.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

log = logging.getLogger("skyweave.compare_runs")

#: summary.json leaves that hold wall-clock measurements or paths, not the simulated mission
WALL_CLOCK_KEYS: frozenset[str] = frozenset({"run_dir", "startup_s", "fly_wall_s", "real_time_factor", "wall_s",
                                             "presence_events", "stop", "timing", "cpu", "cpu_s", "late_cycles"})


@dataclass
class Comparison:
    """What differs between two run folders (empty lists: bit-identical records)."""

    arrays_compared: int = 0
    summary_leaves_compared: int = 0
    differences: list[str] = field(default_factory=list)
    only_in_one: list[str] = field(default_factory=list)

    @property
    def identical(self) -> bool:
        return not self.differences and not self.only_in_one


def _first_diff(a: np.ndarray, b: np.ndarray) -> str:
    """Where and by how much two same-shape arrays first differ (for the report line)."""
    if a.dtype.kind in "fc" and b.dtype.kind in "fc":
        neq = ~((a == b) | (np.isnan(a) & np.isnan(b)))
        idx = np.argwhere(neq)
        if idx.size:
            i = tuple(int(v) for v in idx[0])
            d = np.abs(a[neq].astype(np.float64) - b[neq].astype(np.float64))
            worst = float(np.nanmax(d)) if d.size and not np.all(np.isnan(d)) else float("nan")
            return (f"{int(neq.sum())} of {a.size} elements differ, first at {i}: {a[i]!r} vs {b[i]!r}, "
                    f"max |diff| {worst:.3g}")
    neq = a != b
    idx = np.argwhere(neq)
    if idx.size:
        i = tuple(int(v) for v in idx[0])
        return f"{int(neq.sum())} of {a.size} elements differ, first at {i}: {a[i]!r} vs {b[i]!r}"
    return "differ"


def compare_npz(path_a: Path, path_b: Path, out: Comparison) -> None:
    """Compare every array of two ``.npz`` files into ``out`` (names, dtypes, shapes, values)."""
    with np.load(path_a, allow_pickle=False) as za, np.load(path_b, allow_pickle=False) as zb:
        names_a, names_b = set(za.files), set(zb.files)
        for n in sorted(names_a ^ names_b):
            out.only_in_one.append(f"{path_a.name}:{n} only in {'A' if n in names_a else 'B'}")
        for n in sorted(names_a & names_b):
            a, b = za[n], zb[n]
            out.arrays_compared += 1
            where = f"{path_a.name}:{n}"
            if a.dtype != b.dtype or a.shape != b.shape:
                out.differences.append(f"{where}: dtype/shape {a.dtype}{a.shape} vs {b.dtype}{b.shape}")
                continue
            nan_ok = a.dtype.kind in "fc"
            if not np.array_equal(a, b, equal_nan=nan_ok):
                out.differences.append(f"{where}: {_first_diff(a, b)}")


def compare_summary(a, b, out: Comparison, path: str = "summary") -> None:
    """Compare two ``summary.json`` trees leaf by leaf (floats exactly; NaN equals NaN), skipping
    the keys of :data:`WALL_CLOCK_KEYS`."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b), key=str):
            if k in WALL_CLOCK_KEYS:
                continue
            if k not in a or k not in b:
                out.only_in_one.append(f"{path}.{k} only in {'A' if k in a else 'B'}")
                continue
            compare_summary(a[k], b[k], out, f"{path}.{k}")
        return
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.differences.append(f"{path}: length {len(a)} vs {len(b)}")
            return
        for i, (x, y) in enumerate(zip(a, b)):
            compare_summary(x, y, out, f"{path}[{i}]")
        return
    out.summary_leaves_compared += 1
    same = a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))
    if not same or type(a) is not type(b):
        out.differences.append(f"{path}: {a!r} vs {b!r}")


def compare_runs(run_a: Path, run_b: Path) -> Comparison:
    """Compare the records of two run folders (see module doc). ``ValueError`` naming the folder
    when one is missing its ``mission.npz``."""
    out = Comparison()
    run_a, run_b = Path(run_a), Path(run_b)
    for r in (run_a, run_b):
        if not (r / "mission.npz").is_file():
            raise ValueError(f"{r}: no mission.npz (not a finished run folder)")
    npz_a = {p.name for p in run_a.glob("*.npz")}
    npz_b = {p.name for p in run_b.glob("*.npz")}
    for n in sorted(npz_a ^ npz_b):
        out.only_in_one.append(f"{n} only in {'A' if n in npz_a else 'B'}")
    for n in sorted(npz_a & npz_b):
        compare_npz(run_a / n, run_b / n, out)
    sa, sb = run_a / "summary.json", run_b / "summary.json"
    if sa.is_file() and sb.is_file():
        compare_summary(json.loads(sa.read_text()), json.loads(sb.read_text()), out)
    elif sa.is_file() != sb.is_file():
        out.only_in_one.append(f"summary.json only in {'A' if sa.is_file() else 'B'}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="compare_runs", description=__doc__.split("\n\n")[0])
    ap.add_argument("run_a", type=Path)
    ap.add_argument("run_b", type=Path)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        c = compare_runs(args.run_a, args.run_b)
    except ValueError as exc:
        print(f"error: run folder: {exc}", file=sys.stderr)
        return 2
    for line in c.only_in_one + c.differences:
        log.info("DIFF %s", line)
    log.info("%s: %d arrays and %d summary values compared, %d differences, %d only in one folder",
             "IDENTICAL" if c.identical else "DIFFERENT", c.arrays_compared, c.summary_leaves_compared,
             len(c.differences), len(c.only_in_one))
    return 0 if c.identical else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
