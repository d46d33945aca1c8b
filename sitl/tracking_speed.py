"""The speed row of issue 14 (must-show: "detection of 5 UAVs batched <= 10 ms and association plus
fusion <= 5 ms at P = 5 with 3 obstacles"), measured against a baseline source tree in the same run.

Per round, each tree runs :func:`probe` in its own process (``PYTHONPATH`` = that tree, so its own
``companion``/``sitl`` code), trees alternating within the round: the tracking bench's P = 5
formation with 3 obstacles (:func:`sitl.tracking_bench.formation` / ``obstacles``), 20 dB per
reflector, ``seeds`` x 12 scans, one scan per second. Per scan: thread CPU of the batched
``detect`` of the 5 channels, and the MUAV's ``association_cpu_s`` (friend gating, association,
fusion, track update: the bench's "assoc+fusion CPU ms"). Steady state: scans from
:data:`STEADY_FROM_SCAN` on (3 of 4 confirmation: every track confirmed by then). The probe uses
only names both trees have (``detect``, ``detection_lists``, ``track_labelfree``,
``synthesize_scene``), so a tree from before this module runs it unchanged.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import sitl.tracking_bench as tb
from companion.isac.detection import detect
from companion.isac.dmrs import DmrsConfig
from companion.pipeline.track_labelfree import LabelFreeConfig, TrackerMemory, detection_lists, track_labelfree
from sitl.docs_page import describe_tree
from sitl.echo import EchoOptions, synthesize_scene

#: First scan counted as steady state (3-of-4 confirmation: every track confirmed by scan 3).
STEADY_FROM_SCAN: int = 4
N_UAVS: int = 5
N_OBSTACLES: int = 3
N_SCANS: int = 12


def probe(seeds: int) -> dict:
    """Per-scan thread CPU ms of detection and of association + fusion in this process's code (the
    tree on its path: :func:`run_tree` runs this module there by path)."""
    config = DmrsConfig.paper_table1()
    det_ms, assoc_ms, scan = [], [], []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        pos0, vel = tb.formation(N_UAVS)
        op0, ov = tb.obstacles(N_OBSTACLES, rng)
        cfg = LabelFreeConfig(max_range_m=config.max_range_m)
        mem = TrackerMemory()
        for k in range(N_SCANS):
            t = float(k)
            pos, op = pos0 + vel * t, op0 + ov * t
            sc = synthesize_scene(pos, vel, op, ov, np.random.default_rng([seed, k]), snr_db=20.0, config=config,
                                  options=EchoOptions())
            c0 = time.thread_time()
            batch = detect(sc.channels, config)
            det_ms.append(1e3 * (time.thread_time() - c0))
            out = track_labelfree(detection_lists(batch, range(1, N_UAVS + 1), t, pos, vel), mem, t, cfg, 1)
            assoc_ms.append(1e3 * out.association_cpu_s)
            scan.append(k)
            mem = out.memory
    return {"detect_ms": det_ms, "assoc_ms": assoc_ms, "scan": scan}


@dataclass(frozen=True)
class SpeedRow:
    label: str
    scans: int
    detect_ms: tuple[float, float, float]       #: median, p10, p90
    assoc_ms: tuple[float, float, float]        #: steady-state median, p10, p90


def _q(x) -> tuple[float, float, float]:
    a = np.asarray(x, dtype=np.float64)
    return (float(np.median(a)), float(np.percentile(a, 10)), float(np.percentile(a, 90))) if a.size else \
        (float("nan"),) * 3


def run_tree(tree: Path, seeds: int, python: str = sys.executable) -> dict:
    """:func:`probe` in a fresh process on the code of ``tree`` (a source tree's root)."""
    code = ("import json, runpy, sys; m = runpy.run_path(sys.argv[1]); "
            "print('PROBE ' + json.dumps(m['probe'](int(sys.argv[2]))))")
    env = dict(os.environ, PYTHONPATH=str(tree), PYTHONDONTWRITEBYTECODE="1")   # leave the tree as it is
    out = subprocess.run([python, "-c", code, str(Path(__file__).resolve()), str(seeds)], cwd=str(tree), env=env,
                         capture_output=True, text=True, timeout=1800, check=True)
    line = next(x for x in out.stdout.splitlines() if x.startswith("PROBE "))
    return json.loads(line[len("PROBE "):])


def measure(trees: list[tuple[str, Path]], rounds: int, seeds: int) -> list[SpeedRow]:
    """``rounds`` rounds, each tree once per round in its own process, trees alternating."""
    acc = {label: {"detect_ms": [], "assoc_ms": [], "scan": []} for label, _ in trees}
    for i in range(rounds):
        order = trees if i % 2 == 0 else trees[::-1]
        for label, tree in order:
            r = run_tree(tree, seeds)
            for k in acc[label]:
                acc[label][k] += r[k]
    rows = []
    for label, _ in trees:
        a = acc[label]
        steady = [x for x, k in zip(a["assoc_ms"], a["scan"]) if k >= STEADY_FROM_SCAN]
        rows.append(SpeedRow(label, len(a["detect_ms"]), _q(a["detect_ms"]), _q(steady)))
    return rows


def speed_table(rows: list[SpeedRow], load_before: str, load_after: str, rounds: int, seeds: int) -> str:
    """Markdown table of the must-show item (module doc), thread CPU ms."""
    lines = [f"Speed, P = {N_UAVS}, {N_OBSTACLES} obstacles, 20 dB, {seeds} seeds x {N_SCANS} scans x {rounds} rounds "
             f"per tree (one process per tree and round, trees alternating); thread CPU ms, median (p10-p90); "
             f"association + fusion from scan {STEADY_FROM_SCAN} on (steady state). Load (uptime): "
             f"{load_before} before, {load_after} after.", "",
             "| code | scans | detect ms per 5-UAV scan (target <= 10) | assoc + fusion ms, steady (target <= 5) |",
             "|---|---:|---:|---:|"]
    for r in rows:
        d, a = r.detect_ms, r.assoc_ms
        lines.append(f"| {r.label} | {r.scans} | {d[0]:.1f} ({d[1]:.1f}-{d[2]:.1f}) | {a[0]:.2f} ({a[1]:.2f}-{a[2]:.2f}) |")
    if len(rows) == 2:
        lines.append("")
        lines.append(f"Ratio {rows[0].label} / {rows[1].label} of the medians: detection "
                     f"{rows[0].detect_ms[0] / rows[1].detect_ms[0]:.2f}, association + fusion "
                     f"{rows[0].assoc_ms[0] / rows[1].assoc_ms[0]:.2f}.")
    return "\n".join(lines)


def load_text() -> str:
    return "%.2f / %.2f / %.2f" % os.getloadavg()


def tree_label(tree: Path) -> str:
    """The tree as a page names it: ``<checkout of COMMIT>`` (``<another checkout>`` outside git), never a
    machine path (:func:`sitl.docs_page.describe_tree`)."""
    return describe_tree(tree)
