#!/usr/bin/env python3
"""Lockstep speed: one SITL process (JSBSim + autopilot + MAVLink) driven by a scripted client.

Prints the realtime factor per grant size and the raw JSBSim step rate measured
in the same run (the physical ceiling), and writes a bar plot.
Run ``.venv/bin/python scripts/bench_lockstep.py --help``.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("JSBSIM_DEBUG", "0")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sim-s", type=float, default=60.0, help="simulated seconds per run (default 60)")
    ap.add_argument("--chunks", type=int, nargs="+", default=[1, 6, 12, 60],
                    help="physics steps per lockstep grant to compare (default 1 6 12 60)")
    ap.add_argument("--repeats", type=int, default=3, help="runs per configuration; the median is shown")
    ap.add_argument("--realtime-speeds", type=float, nargs="*", default=[1.0, 10.0],
                    help="also run --clock realtime at these speed factors (default 1 10; none to skip)")
    ap.add_argument("--instances", type=int, nargs="*", default=[2, 4],
                    help="also run N SITL processes under one coordinator, 12 steps/grant (default 2 4)")
    ap.add_argument("--out", type=Path, default=Path("out/bench_lockstep"), help="output folder for the plot")
    args = ap.parse_args(argv)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tqdm import tqdm

    from sitl.mavlink_bench import RATE_HZ, lockstep_speed, realtime_speed

    import gc

    gc.freeze()  # the scripted client, like the autopilot process, collects rarely
    gc.set_threshold(100_000, 50, 50)
    with tqdm(total=(len(args.chunks) + 1) * args.repeats, desc="lockstep runs") as bar:
        raw, rows, stats = lockstep_speed(args.sim_s, tuple(args.chunks), args.repeats, progress=bar)
    load = os.getloadavg()
    print(f"\nraw JSBSim step rate (same run, median of 3 x 20000 steps): {raw:,.0f} steps/s "
          f"= {raw / RATE_HZ:,.0f}x real time at {RATE_HZ:.0f} Hz")
    print(f"load average during the run: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (2 cores)\n")
    print(f"| configuration | sim s | wall s (median of {args.repeats}) | realtime factor | steps/s | fraction of raw JSBSim |")
    print("|---|---|---|---|---|---|")
    print(f"| raw JSBSim FGFDMExec.run(), no autopilot, no MAVLink | - | - | {raw / RATE_HZ:,.0f}x | {raw:,.0f} | 1.00 |")
    for r in rows:
        sim = f"{r.sim_s:.0f}" if r.sim_s else "-"
        wall = f"{r.wall_s:.2f}" if r.wall_s else "-"
        print(f"| {r.config} | {sim} | {wall} | {r.factor:.1f}x | {r.steps_per_s:,.0f} | {r.frac_of_raw:.2f} |")
    from sitl.mavlink_bench import multi_instance_run

    for n in args.instances:
        w = multi_instance_run(n, args.sim_s, 12)
        print(f"| lockstep, {n} SITL processes, one coordinator, 12 steps/grant, a setpoint to each per grant "
              f"| {args.sim_s:.0f} | {w:.2f} | {args.sim_s / w:.1f}x | {n * args.sim_s * RATE_HZ / w:,.0f} (all) | "
              f"{n * args.sim_s * RATE_HZ / w / raw:.2f} |")
    for sp in args.realtime_speeds:
        got = realtime_speed(sp)
        print(f"| realtime clock, --speed {sp:g} (4 s of wall time) | - | - | {got:.2f}x | "
              f"{got * RATE_HZ:,.0f} | {got * RATE_HZ / raw:.3f} |")
    c = stats.get("counters", {})
    print(f"\nlast run: {stats.get('steps')} steps, {stats.get('sent')} MAVLink datagrams sent, "
          f"{c.get('setpoints')} setpoints taken, lockstep duplicates {stats.get('lockstep_duplicates')}, "
          f"autopilot physics-loop share of its wall time {stats.get('physics_wall_s', 0) / max(stats.get('wall_s', 1), 1e-9):.2f}")

    args.out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    labels = (["raw JSBSim", "loop in-process"] + [f"{ch} step/grant" for ch in args.chunks]
              + [f"{args.chunks[-1]}/grant, decode all"])
    vals = [raw / RATE_HZ] + [r.factor for r in rows]
    ax.bar(labels, vals, color=["grey", "tab:orange"] + ["tab:blue"] * (len(rows) - 1))
    ax.axhline(50, color="tab:red", ls="--", label="50x target")
    ax.set_yscale("log")
    ax.tick_params(axis="x", labelrotation=30)
    for lbl in ax.get_xticklabels():
        lbl.set_horizontalalignment("right")
    ax.set_ylabel("realtime factor")
    ax.set_title("SITL lockstep speed (one process + scripted MAVLink client)")
    ax.legend()
    fig.tight_layout()
    path = args.out / "lockstep_speed.png"
    fig.savefig(path, dpi=120)
    print(f"plot: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
