"""Speed of the multi-process mission (``scripts/bench_mission.py``): real-time factor for
1, 5, 10, 20 UAVs in lockstep, with the raw JSBSim step rate measured in the same run.

The real-time factor is simulated seconds / wall seconds of the flying phase (start-up of
the processes excluded, reported separately). The ceiling row: raw JSBSim steps/s on one
core / 120 Hz x min(cores, N) / N, i.e. what the physics alone would allow for N UAVs on
this machine's cores (no autopilot logic, no MAVLink, no companions)."""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

from sitl.mission.launcher import run
from sitl.physics_bench import raw_step_rate
from sitl.docs_page import add_docs_flag, bench_page_path, command_line, write_bench_page

REPO_ROOT = Path(__file__).resolve().parents[2]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_mission", description=__doc__.split("\n\n")[0])
    ap.add_argument("--uavs", type=int, nargs="+", default=[1, 5, 10, 20])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds per run (default %(default)s)")
    ap.add_argument("--scenario", default="fixedwing")
    ap.add_argument("--realtime", type=float, default=30.0,
                    help="also fly this many seconds on the wall clock (5 UAVs) and report the timing (0: skip)")
    ap.add_argument("--out", type=Path, default=REPO_ROOT / "out" / "bench_mission")
    add_docs_flag(ap)
    args = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tqdm import tqdm


    args.out.mkdir(parents=True, exist_ok=True)
    cores = len(os.sched_getaffinity(0))
    raw = raw_step_rate()
    rows = []
    for n in tqdm(args.uavs, desc="bench_mission", unit="run"):
        s = run([args.scenario, "--uavs", str(n), "--duration", str(args.duration), "--quiet", "--no-plots",
                 "--allow-unobservable", "--out", str(args.out / f"uavs{n}")])   # timing, not sensing
        ceiling = raw / 120.0 * min(cores, n) / n
        rows.append({"uavs": n, "status": s["status"], "rtf": s["real_time_factor"], "fly_wall_s": s["fly_wall_s"],
                     "startup_s": s["startup_s"], "ceiling_rtf": ceiling, "collision": s["collision"]})
    rt = None
    if args.realtime > 0:
        s = run([args.scenario, "--clock", "realtime", "--duration", str(args.realtime), "--quiet", "--no-plots",
                 "--out", str(args.out / "realtime")])
        rt = {"duration_s": args.realtime, "fly_wall_s": s["fly_wall_s"], "late_cycles": s["late_cycles"],
              "status": s["status"], "error_pct": 100.0 * (s["fly_wall_s"] / args.realtime - 1.0)}
    load = os.getloadavg()
    lines = [f"raw JSBSim step rate: {raw:,.0f} steps/s on one core ({raw / 120:.0f}x real time at 120 Hz); "
             f"{cores} cores; load average {load[0]:.1f} at the end",
             f"| UAVs | processes | real-time factor | fly wall s ({args.duration:.0f} s sim) | start-up s | "
             f"JSBSim ceiling (x RT) | fraction of ceiling | status |",
             "|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        lines.append(f"| {r['uavs']} | {2 * r['uavs'] + 2} | {r['rtf']:.2f} | {r['fly_wall_s']:.1f} | "
                     f"{r['startup_s']:.1f} | {r['ceiling_rtf']:.1f} | {r['rtf'] / r['ceiling_rtf']:.2f} | "
                     f"{r['status']} |")
    if rt is not None:
        lines.append(f"\nreal time, 5 UAVs: {rt['duration_s']:.0f} s scenario flew in {rt['fly_wall_s']:.3f} s wall "
                     f"({rt['error_pct']:+.2f} %, bar +-5 %), {rt['late_cycles']} late cycles, {rt['status']}")
    table = "\n".join(lines)
    print(table)
    (args.out / "table.md").write_text(table + "\n")
    (args.out / "results.json").write_text(json.dumps({"raw_steps_per_s": raw, "cores": cores, "rows": rows, "realtime": rt,
                                                       "time": time.time()}, indent=1))
    fig, ax = plt.subplots(figsize=(6, 4))
    n = [r["uavs"] for r in rows]
    ax.plot(n, [r["rtf"] for r in rows], "o-", label="multi-process mission (lockstep)")
    ax.plot(n, [r["ceiling_rtf"] for r in rows], "k--", label="raw JSBSim ceiling")
    ax.axhline(10, color="r", lw=0.8, label="10x bar")
    ax.set_xlabel("UAVs"), ax.set_ylabel("real-time factor"), ax.set_yscale("log"), ax.grid(alpha=0.3)
    ax.legend()
    fig.savefig(args.out / "bench_mission.png", dpi=110)
    if args.docs:
        write_bench_page(bench_page_path("mission"), "Mission benchmark: real-time factor of the multi-process mission",
                         command_line(".venv/bin/python scripts/bench_mission.py", argv), table,
                         plots=[args.out / "bench_mission.png"])
    return 0
