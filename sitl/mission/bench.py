"""Speed of the multi-process mission (``scripts/bench_mission.py``): real-time factor for
1, 5, 10, 20 UAVs in lockstep, with the raw JSBSim step rate measured in the same run.

The real-time factor is simulated seconds / wall seconds of the flying phase (start-up of
the processes excluded, reported separately). The ceiling row: raw JSBSim steps/s on one
core / 120 Hz x min(cores, N) / N, i.e. what the physics alone would allow for N UAVs on
this machine's cores (no autopilot logic, no MAVLink, no companions).

Each mission runs in a subprocess (:mod:`sitl.mission.tree_run`), so its CPU (user + system of
every mission process) is exact, and ``--baseline TREE`` runs another checkout's launcher at each
size just before this tree's (before / after in one run, the same machine load)."""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from companion.constants import PHYSICS_RATE_HZ
from sitl.mission.tree_run import MissionCpu, run_mission
from sitl.physics_bench import raw_step_cpu_rate
from sitl.docs_page import add_docs_flag, bench_page_path, command_line, write_bench_page

REPO_ROOT = Path(__file__).resolve().parents[2]


def _row(label: str, n: int, m: MissionCpu, raw_cpu: float, cores: int, duration_s: float) -> dict:
    s = m.summary
    raw_cpu_per_sim_s = n * PHYSICS_RATE_HZ / raw_cpu          # the physics alone, CPU-s per simulated s
    cpu_per_sim_s = m.cpu_s / duration_s
    return {"tree": label, "uavs": n, "status": s["status"], "rtf": s["real_time_factor"], "fly_wall_s": s["fly_wall_s"],
            "startup_s": s["startup_s"], "cpu_s": m.cpu_s, "cpu_per_sim_s": cpu_per_sim_s,
            "raw_cpu_per_sim_s": raw_cpu_per_sim_s, "ratio_raw": cpu_per_sim_s / raw_cpu_per_sim_s,
            "ceiling_rtf": raw_cpu / PHYSICS_RATE_HZ * min(cores, n) / n, "collision": s["collision"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_mission", description=__doc__.split("\n\n")[0])
    ap.add_argument("--uavs", type=int, nargs="+", default=[1, 5, 10, 20])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds per run (default %(default)s)")
    ap.add_argument("--scenario", default="fixedwing")
    ap.add_argument("--realtime", type=float, default=30.0,
                    help="also fly this many seconds on the wall clock (--realtime-uavs UAVs, this tree) and report the "
                         "timing (0: skip)")
    ap.add_argument("--realtime-uavs", type=int, default=5)
    ap.add_argument("--baseline", type=Path, default=None,
                    help="another checkout (e.g. a worktree of main) to run first at each size: before / after in one run")
    ap.add_argument("--out", type=Path, default=REPO_ROOT / "out" / "bench_mission")
    add_docs_flag(ap)
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tqdm import tqdm

    args.out.mkdir(parents=True, exist_ok=True)
    cores = len(os.sched_getaffinity(0))
    raw = raw_step_cpu_rate()
    trees = ([("before", args.baseline.resolve())] if args.baseline is not None else []) + [("after", REPO_ROOT)]
    rows = []
    for n in tqdm(args.uavs, desc="bench_mission", unit="size"):
        for label, tree in trees:       # interleaved: both trees see the same machine load
            m = run_mission(tree, [args.scenario, "--uavs", str(n), "--duration", str(args.duration), "--quiet",
                                   "--no-plots", "--allow-unobservable"],   # timing, not sensing
                            args.out / f"{label}-uavs{n}")
            rows.append(_row(label, n, m, raw, cores, args.duration))
    rts = []
    if args.realtime > 0:
        for label, tree in trees[-1:]:      # this tree only: a timing check, not a comparison
            m = run_mission(tree, [args.scenario, "--clock", "realtime", "--uavs", str(args.realtime_uavs),
                                   "--duration", str(args.realtime), "--quiet", "--no-plots", "--allow-unobservable"],
                            args.out / f"{label}-realtime")
            s = m.summary
            rts.append({"tree": label, "uavs": args.realtime_uavs, "duration_s": args.realtime,
                        "fly_wall_s": s["fly_wall_s"], "late_cycles": s["late_cycles"], "status": s["status"],
                        "error_pct": 100.0 * (s["fly_wall_s"] / args.realtime - 1.0)})
    load = os.getloadavg()
    names = {label: f"{label} ({tree.name})" for label, tree in trees}
    lines = [f"raw JSBSim: {raw:,.0f} steps per CPU-s ({raw / PHYSICS_RATE_HZ:.0f}x real time per core at "
             f"{PHYSICS_RATE_HZ:.0f} Hz); {cores} cores; load average {load[0]:.1f} at the end; CPU-s = user + system "
             f"of the launcher and every mission process (os.wait4)",
             f"| tree | UAVs | processes | real-time factor | fly wall s ({args.duration:.0f} s sim) | start-up s | "
             f"CPU-s | CPU-s per sim s | raw JSBSim CPU-s per sim s | ratio to raw JSBSim | "
             f"JSBSim ceiling (x RT) | status |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        lines.append(f"| {names[r['tree']]} | {r['uavs']} | {2 * r['uavs'] + 2} | {r['rtf']:.2f} | "
                     f"{r['fly_wall_s']:.1f} | {r['startup_s']:.1f} | {r['cpu_s']:.1f} | {r['cpu_per_sim_s']:.3f} | "
                     f"{r['raw_cpu_per_sim_s']:.4f} | {r['ratio_raw']:.0f} | {r['ceiling_rtf']:.0f} | {r['status']} |")
    for rt in rts:
        lines.append(f"\nreal time, {names[rt['tree']]}, {rt['uavs']} UAVs: {rt['duration_s']:.0f} s scenario flew in "
                     f"{rt['fly_wall_s']:.3f} s wall ({rt['error_pct']:+.2f} %, bar +-5 %), {rt['late_cycles']} late "
                     f"cycles, {rt['status']}")
    table = "\n".join(lines)
    print(table)
    (args.out / "table.md").write_text(table + "\n")
    (args.out / "results.json").write_text(json.dumps({"raw_steps_per_cpu_s": raw, "cores": cores, "rows": rows,
                                                       "realtime": rts, "time": time.time()}, indent=1))
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, _ in trees:
        rr = [r for r in rows if r["tree"] == label]
        ax.plot([r["uavs"] for r in rr], [r["rtf"] for r in rr], "o-", label=f"mission, {names[label]}")
    rr = [r for r in rows if r["tree"] == "after"]
    ax.plot([r["uavs"] for r in rr], [r["ceiling_rtf"] for r in rr], "k--", label="raw JSBSim ceiling")
    ax.axhline(10, color="r", lw=0.8, label="10x bar")
    ax.set_xlabel("UAVs"), ax.set_ylabel("real-time factor (lockstep)"), ax.set_yscale("log"), ax.grid(alpha=0.3)
    ax.legend()
    fig.savefig(args.out / "bench_mission.png", dpi=110)
    if args.docs:
        write_bench_page(bench_page_path("mission"), "Mission benchmark: real-time factor and CPU of the multi-process mission",
                         command_line(".venv/bin/python scripts/bench_mission.py", argv), table,
                         plots=[args.out / "bench_mission.png"])
    return 0
