"""The in-process default mission (``fixedwing``) label-free vs labelled (issue 14, item 6 of the
brief; the issue's "what it must show", in-process instead of JSBSim).

Per seed: the same scenario run twice by :func:`sitl.mission.runner.run_mission`, with
``[sensing] labels = "truth-index"`` and ``"label-free"`` (absolute fusion model, 20 dB, friends at
0.5 m^2, 1 m^2 obstacles, no clutter, unless changed by flags). Reported: collisions (referee),
minimum UAV-obstacle distance, mean obstacle position error of the fresh and coasting tracks in
the following phase (the record's obstacle-indexed estimate, credited to the nearest true
obstacle within 10 m for the label-free run: truth side only), confirmed tracks on a friend (over
all scans), false confirmed tracks (confirmed tracks that never matched an obstacle, counted once
per track id), detection and association CPU per scan.
"""

from __future__ import annotations

import argparse
import dataclasses as dc
import json
import logging
import os
import sys
from pathlib import Path

import numpy as np

from companion.scenario import load_scenario
from sitl.mission.metrics import following_phase_start, obstacle_errors, summarize
from sitl.mission.runner import run_mission

log = logging.getLogger(__name__)


def run_pair(scenario: str, seed: int, duration_s: float | None = None, clutter: bool = False,
             labels_modes=("truth-index", "label-free"), out_dir: Path | None = None) -> dict:
    scn = load_scenario(scenario)
    kw = {"seed": seed}
    if duration_s is not None:
        kw.update(duration_s=duration_s, obstacles=tuple(o for o in scn.obstacles if o.appear_s < duration_s))
    out = {}
    for labels in labels_modes:
        s = dc.replace(scn, **kw, sensing=dc.replace(scn.sensing, labels=labels, clutter=clutter))
        rec = run_mission(s)
        if out_dir is not None:                 # every event (track life, labelfree-scan counts) for diagnosis
            out_dir.mkdir(parents=True, exist_ok=True)
            (out_dir / f"events_{labels}_seed{seed}.json").write_text(json.dumps(rec.events, default=float))
        summ = summarize(rec)
        err = obstacle_errors(rec)
        k0 = following_phase_start(rec)
        fe = err[k0:] if k0 is not None else err[:0]
        scans = [e for e in rec.events if e["kind"] == "labelfree-scan"]
        ever = {i for e in scans for i in e["confirmed_ids"]}
        matched = {i for e in scans for i in e["matched_ids"]}
        out[labels] = {
            "collision": bool(summ.collision),
            "min_distance_m": float(np.min(summ.min_obstacle_distance_m)),
            "err_mean_m": float(np.nanmean(fe)) if np.isfinite(fe).any() else float("nan"),
            "err_samples": int(np.isfinite(fe).sum()),
            "friend_confirmed_scans": int(sum(e["friend_confirmed"] > 0 for e in scans)),
            "unmatched_confirmed_scans": int(sum(e["unmatched_confirmed"] > 0 for e in scans)),
            "confirmed_track_ids": len(ever) if scans else -1,
            "false_confirmed_tracks": len(ever - matched),
            "detect_cpu_ms_median": float(np.median([e["detect_cpu_ms"] for e in scans])) if scans else float("nan"),
            "assoc_cpu_ms_median": float(np.median([e["association_cpu_ms"] for e in scans])) if scans else float("nan"),
            "wall_s": float(rec.meta.get("wall_s", float("nan"))) if hasattr(rec, "meta") else float("nan"),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    ap = argparse.ArgumentParser(prog="labelfree_mission_bench", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="fixedwing")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--duration", type=float, default=None, help="seconds (default: the scenario's)")
    ap.add_argument("--clutter", action="store_true", help="ground clutter at sensing.clutter_cnr_db")
    ap.add_argument("--out", type=Path, default=Path("out/labelfree_mission"), help="events JSON per run")
    ap.add_argument("--labels", nargs="+", default=["truth-index", "label-free"], choices=["truth-index", "label-free"])
    args = ap.parse_args(argv)
    rows = ["| seed | labels | collision | min dist m | obstacle error mean m (samples) | scans with a friend track | "
            "scans with an unmatched confirmed track | confirmed track ids | false confirmed tracks | detect CPU ms | "
            "assoc CPU ms |", "|---:|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for s in args.seeds:
        r = run_pair(args.scenario, s, args.duration, args.clutter, tuple(args.labels), args.out)
        for lab, v in r.items():
            rows.append(f"| {s} | {lab} | {v['collision']} | {v['min_distance_m']:.2f} | {v['err_mean_m']:.3f} "
                        f"({v['err_samples']}) | {v['friend_confirmed_scans']} | {v['unmatched_confirmed_scans']} | "
                        f"{v['confirmed_track_ids']} | {v.get('false_confirmed_tracks', 0)} | {v['detect_cpu_ms_median']:.0f} | {v['assoc_cpu_ms_median']:.1f} |")
        print("\n".join(rows), flush=True)
    print("loadavg %.2f %.2f %.2f" % os.getloadavg())
    return 0


if __name__ == "__main__":
    sys.exit(main())
