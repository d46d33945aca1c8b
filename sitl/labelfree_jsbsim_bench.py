"""The default JSBSim mission, multi-process, label-free against labelled (issue 14's first "must
show"): ``skyweave mission run fixedwing --seed S --labels L`` (lockstep, JSBSim, 400 s, 20 dB,
friends at 0.5 m^2, 1 m^2 obstacles, no clutter), one run per (seed, labels), each saved to
``--out/<labels>_seed<S>/`` with its metrics in ``result.json``, so the runs can be flown one per
heavy-lock hold and the page (``--docs``: docs/bench/tracking_jsbsim.md) built from every saved result.

Per run: collision (the world's referee), the minimum UAV-obstacle distance, the mean obstacle
position error in the following phase (from the first cycle at which every UAV is within the
following threshold of its VFT; label-free tracks credited to the nearest obstacle within 10 m
at the merge, truth side only), confirmed track ids, false confirmed tracks (ids never credited to
an obstacle), cycles with a confirmed track on a friend, and for each false track its diagnosis
(:func:`diagnose`).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time
from pathlib import Path

import numpy as np

from companion.isac.dmrs import DmrsConfig
from sitl.campaign.stats import mean_ci
from sitl.docs_page import add_docs_flag, bench_page_path, command_line, write_bench_page
from sitl.mission.labelfree_record import track_counts
from sitl.mission.launcher import run
from sitl.mission.mesh_record import load_run
from sitl.mission.summary import FOLLOWING_THRESHOLD_M

log = logging.getLogger(__name__)
#: the DM-RS map's unambiguous range c / (4 df), m (paper Table 1)
DMRS_MAX_RANGE_M: float = DmrsConfig.paper_table1().max_range_m

#: a false track within this distance (m) of an obstacle while an other track is credited to it is a
#: split track of that obstacle; within RECORD_MATCH_M of a UAV (and credited to nothing) a friend
SPLIT_M: float = 50.0


def diagnose(a: dict, track_id: int, dt_s: float) -> dict:
    """Where false track ``track_id`` lived: first / last time published, its closest distance to any
    active obstacle and to any UAV (m), its range from the formation's centre (m) and the class:
    ``friend`` (within 10 m of a UAV), ``range-alias xn`` (``n`` unambiguous ranges of 624.6 m
    nearer than an obstacle, within 10 m), ``split`` (within :data:`SPLIT_M` of an obstacle another track
    was credited to at the same cycle), ``ghost`` (elsewhere)."""
    ids = a["lf_track_id"]
    ks, ss = np.nonzero(ids == track_id)
    tp = a["lf_track_state_enu"][ks, ss, :3]
    op, up = a["obstacle_pos_enu_m"][ks], a["uav_pos_enu_m"][ks]
    do = np.linalg.norm(op - tp[:, None], axis=-1)
    du = np.linalg.norm(up - tp[:, None], axis=-1)
    d_obs = float(np.nanmin(do)) if np.isfinite(do).any() else float("inf")
    d_uav = float(np.nanmin(du))
    rng = float(np.nanmedian(np.linalg.norm(tp - np.nanmean(up, axis=1), axis=-1)))
    split = False
    for i, k in enumerate(ks):
        if np.isfinite(do[i]).any():
            j = int(np.nanargmin(do[i]))
            if do[i, j] < SPLIT_M and np.any(a["lf_track_obstacle"][k] == j):
                split = True
    # a range alias of obstacle j: |track - obstacle| = n R (n >= 1) along the line of sight
    fold = np.nanmin(np.abs(do[..., None] - DMRS_MAX_RANGE_M * np.arange(1, 9)), axis=(0, 1)) \
        if np.isfinite(do).any() else np.full(8, np.inf)
    n_fold = int(np.argmin(fold)) + 1
    kind = "friend" if d_uav < 10.0 else f"range-alias x{n_fold}" if fold.min() < 10.0 else \
        "split" if split else "ghost"
    return {"track": f"T{track_id}", "first_s": float(ks.min() * dt_s), "last_s": float(ks.max() * dt_s),
            "cycles": int(ks.size), "min_obstacle_distance_m": d_obs, "min_uav_distance_m": d_uav,
            "range_from_formation_m": rng, "class": kind}


def metrics(run_dir: Path, dt_s: float) -> dict:
    r = load_run(run_dir)
    a = r.arrays
    summ = json.loads((run_dir / "summary.json").read_text())
    fe = np.nanmax(a["following_error_m"], axis=1)
    hit = np.flatnonzero(fe < FOLLOWING_THRESHOLD_M)
    k0 = int(hit[0]) if hit.size else None
    err = a["obstacle_error_m"][k0:] if k0 is not None else a["obstacle_error_m"][:0]
    # the same error where the obstacle is inside the DM-RS map's unambiguous range of the formation's
    # centre (beyond it neither pipeline measures it: both coast until deletion)
    op = a["obstacle_pos_enu_m"][k0:] if k0 is not None else a["obstacle_pos_enu_m"][:0]
    uc = np.nanmean(a["uav_pos_enu_m"], axis=1)[k0:, None] if k0 is not None else np.zeros((0, 1, 3))
    near = np.linalg.norm(op - uc, axis=-1) < DMRS_MAX_RANGE_M
    err_in = np.where(near, err, np.nan)
    out = {"status": summ["status"], "collision": bool(summ["collision"]),
           "err_in_range_mean_m": float(np.nanmean(err_in)) if np.isfinite(err_in).any() else float("nan"),
           "min_distance_m": float(min(summ["min_obstacle_distance_m"].values())),
           "following_start_s": None if k0 is None else float(a["time_s"][k0]),
           "err_mean_m": float(np.nanmean(err)) if np.isfinite(err).any() else float("nan"),
           "err_samples": int(np.isfinite(err).sum()), "wall_s": summ.get("wall_s"),
           "real_time_factor": summ.get("real_time_factor")}
    c = track_counts(a)
    if c:
        out.update(c)
        out["false_tracks"] = [diagnose(a, int(t[1:]) if isinstance(t, str) else int(t), dt_s)
                               for t in c["false_track_ids"]]
        ev = r.meta["events"]
        scans = [e for e in ev if e["kind"] == "labelfree-scan"]
        out["assoc_cpu_ms_median"] = float(np.median([e["association_cpu_ms"] for e in scans])) if scans else None
        out["track_events"] = [e for e in ev if e["kind"].startswith("track-")]
    return out


def fly(seed: int, labels: str, out: Path, scenario: str, duration: float | None) -> dict:
    d = out / f"{labels}_seed{seed}"
    argv = [scenario, "--seed", str(seed), "--labels", labels, "--out", str(d), "--overwrite", "--quiet", "--no-plots"]
    if duration is not None:
        argv += ["--duration", str(duration)]
    load0 = os.getloadavg()
    t0 = time.time()
    run(argv)
    res = {"seed": seed, "labels": labels, "scenario": scenario, "started_utc": time.strftime("%H:%M", time.gmtime(t0)),
           "load_before": load0, "load_after": os.getloadavg(), **metrics(d, 0.5)}
    (d / "result.json").write_text(json.dumps(res, indent=1, default=float))
    return res


def _saved(folder: Path) -> list[dict]:
    """Every result.json under ``folder``, its metrics recomputed from its run folder (this tree's
    metrics and classes; the flight's own figures, wall time and load, kept)."""
    out = []
    for p in sorted(folder.glob("*/result.json")):
        r = json.loads(p.read_text())
        r.update({k: v for k, v in metrics(p.parent, 0.5).items() if k not in ("wall_s", "real_time_factor")})
        out.append(r)
    return out


def table(results: list[dict], baselines: list[dict] = ()) -> str:
    rows = ["| seed | labels | collision | min dist m | obstacle error mean m, following phase (samples) | ratio | "
            "confirmed ids | false confirmed | friend-track cycles | false tracks (class, life s) | wall s | load |",
            "|---:|---|---|---:|---:|---:|---:|---:|---:|---|---:|---|"]
    by = {(r["seed"], r["labels"]): r for r in results}
    base_by = {**{(r["seed"], r["labels"]): r for r in baselines}, **by}
    for (s, lab), r in sorted(by.items()):
        base = base_by.get((s, "truth-index"))
        ratio = r["err_mean_m"] / base["err_mean_m"] if base and lab == "label-free" else float("nan")
        ft = ", ".join(f"{f['track']} {f['class']} {f['first_s']:.0f}-{f['last_s']:.0f}" for f in r.get("false_tracks", []))
        rows.append(f"| {s} | {lab} | {'yes' if r['collision'] else 'no'} | {r['min_distance_m']:.2f} | "
                    f"{r['err_mean_m']:.3f} ({r['err_samples']}) | {ratio:.2f} | {r.get('confirmed_track_ids', '-')} | "
                    f"{r.get('false_confirmed_tracks', '-')} | {r.get('friend_track_cycles', '-')} | {ft or '-'} | "
                    f"{r.get('wall_s') or float('nan'):.0f} | {r['load_before'][0]:.1f} -> {r['load_after'][0]:.1f} |")
    lf = [r for r in results if r["labels"] == "label-free"]
    if lf:
        rows.append("")
        rows.append(f"label-free, {len(lf)} seeds: collisions {sum(r['collision'] for r in lf)}, friend-track cycles "
                    f"{sum(r.get('friend_track_cycles', 0) for r in lf)}, false confirmed tracks "
                    f"{sum(r.get('false_confirmed_tracks', 0) for r in lf)} "
                    f"(max {max(r.get('false_confirmed_tracks', 0) for r in lf)} per mission)")
    return "\n".join(rows)


def _ci(x, d: int = 3) -> str:
    m, h, n = mean_ci(x)
    return "-" if n == 0 else f"{m:.{d}f}" if n < 2 else f"{m:.{d}f} ({m - h:.{d}f} to {m + h:.{d}f})"


def summary(results: list[dict], baselines: list[dict] = (), scenario: str = "fixedwing") -> str:
    """The must-show view over the label-free seeds of ``scenario``: per seed collision, minimum
    distance, confirmed tracks on a friend (ids classed ``friend`` and cycles), false confirmed
    tracks, obstacle error in the following phase label-free vs labelled (``baselines`` and
    ``results``, truth-index rows of the same seed) and their ratio; then the mean with its 95 %
    Student-t interval over the seeds."""
    base = {r["seed"]: r for r in [*baselines, *results] if r["labels"] == "truth-index"}
    lf = sorted((r for r in results if r["labels"] == "label-free" and r.get("scenario", "fixedwing") == scenario),
                key=lambda r: r["seed"])
    if not lf:
        return ""
    rows = ["| seed | collision | min dist m | friend tracks (cycles) | false confirmed | obstacle error label-free m | "
            "labelled m | ratio | within 624.6 m: label-free / labelled m, ratio |", "|---:|---|---:|---|---:|---:|---:|---:|---|"]
    cols: dict[str, list] = {k: [] for k in ("col", "dmin", "friend", "false", "lf", "lab", "ratio", "ratio_in")}
    for r in lf:
        b = base.get(r["seed"])
        lab = b["err_mean_m"] if b else float("nan")
        nf = sum(1 for f in r.get("false_tracks", []) if f["class"] == "friend")
        ratio = r["err_mean_m"] / lab if b else float("nan")
        lf_in, lab_in = r.get("err_in_range_mean_m", float("nan")), b.get("err_in_range_mean_m", float("nan")) if b else float("nan")
        for k, v in zip(cols, (float(r["collision"]), r["min_distance_m"], nf, r.get("false_confirmed_tracks", 0),
                                r["err_mean_m"], lab, ratio, lf_in / lab_in)):
            cols[k].append(v)
        rows.append(f"| {r['seed']} | {'yes' if r['collision'] else 'no'} | {r['min_distance_m']:.2f} | "
                    f"{nf} ({r.get('friend_track_cycles', 0)}) | {r.get('false_confirmed_tracks', 0)} | "
                    f"{r['err_mean_m']:.3f} | {lab:.3f} | {ratio:.2f} | {lf_in:.3f} / {lab_in:.3f}, {lf_in / lab_in:.2f} |")
    rows.append(f"| mean (95 % t CI), {len(lf)} seeds | {int(sum(cols['col']))} of {len(lf)} | {_ci(cols['dmin'], 2)} | "
                f"{int(sum(cols['friend']))} total | {_ci(cols['false'], 2)} (max {max(cols['false'])}) | "
                f"{_ci(cols['lf'])} | {_ci(cols['lab'])} | {_ci(cols['ratio'], 2)} | ratio {_ci(cols['ratio_in'], 2)} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    ap = argparse.ArgumentParser(prog="bench_tracking --mission jsbsim", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="fixedwing")
    ap.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2, 3, 4])
    ap.add_argument("--labels", nargs="+", default=["truth-index", "label-free"], choices=["truth-index", "label-free"])
    ap.add_argument("--duration", type=float, default=None, help="s (default: the scenario's)")
    ap.add_argument("--out", type=Path, default=Path("out/bench_tracking_jsbsim"))
    ap.add_argument("--table-only", action="store_true", help="fly nothing: the table of the saved results")
    ap.add_argument("--clutter", type=Path, default=None,
                    help="a folder of label-free results flown with --scenario fixedwing_clutter (the second "
                         "must-show row: clutter CNR 20 dB, radar-equation SNR, 0.1 m^2 obstacles)")
    ap.add_argument("--labelled-from", type=Path, default=None, metavar="DIR",
                    help="labelled (truth-index) results flown earlier, used for the ratio of a seed this "
                         "folder has no labelled run of (listed in their own table)")
    ap.add_argument("--before", type=Path, default=None,
                    help="a folder of results flown before the range-alias fix (a second table, for the diagnosis)")
    add_docs_flag(ap)
    args = ap.parse_args(argv)
    if not args.table_only:
        for s in args.seeds:
            for lab in args.labels:
                r = fly(s, lab, args.out, args.scenario, args.duration)
                log.info("seed %d %s: %s", s, lab, {k: v for k, v in r.items() if k not in ("track_events",)})
    results = _saved(args.out)
    have = {r["seed"] for r in results if r["labels"] == "truth-index"}
    earlier = [r for r in _saved(args.labelled_from) if r["labels"] == "truth-index" and r["seed"] not in have] \
        if args.labelled_from is not None else []
    text = table(results, earlier)
    if earlier:
        text += (f"\n\nLabelled runs from `{args.labelled_from}` (an earlier tree), for the seeds above without "
                 "a labelled run of this tree:\n\n" + table(earlier))
    if any(r["labels"] == "label-free" for r in results):
        text += "\n\nMust-show row 1 (label-free against labelled, same seed):\n\n" + summary(results, earlier)
    if args.clutter is not None:
        clutter = _saved(args.clutter)
        if clutter:
            text += ("\n\nMust-show row 2: `fixedwing_clutter` (label-free; ground clutter CNR 20 dB; radar-equation "
                     "SNR; obstacles 0.1 m^2, airframes 0.5 m^2). Ratio against the labelled row 1 (20 dB fixed SNR, "
                     "no clutter) of the same seed:\n\n" + table(clutter) + "\n\n"
                     + summary(clutter, [*earlier, *results], scenario="fixedwing_clutter"))
    if args.before is not None:
        before = _saved(args.before)
        if before:
            text += "\n\nBefore the range-alias fix (same command, tree without `associate.range_ambiguous`):\n\n" + table(before, results)
    print(text)
    if args.docs:
        write_bench_page(bench_page_path("tracking_jsbsim"), "Label-free tracking in the default JSBSim mission (issue 14)",
                         command_line("scripts/bench_tracking.py --mission jsbsim", argv), text, markdown=True,
                         notes="Multi-process lockstep missions (`skyweave mission run fixedwing --labels ...`), one "
                               "run per heavy-lock hold; each row's start time and load are in its result.json (trees, "
                               "session 9: row 1 on "
                               "8cf7d32, main's detector; row 2 on 24f68c9, the same plus the ground-band seed "
                               "gate, 280 s of the 400 s mission: s2 and s1's pass at ~230 s; 400 s takes longer "
                               "than one 10-min lock hold). Method: [docs/tracking.md](../tracking.md).")
    return 0
