"""Label-free tracking benchmark (issue 14, item 6): the scene echo of every reflector -> batched
CFAR detection -> friend gating -> cross-sensor association -> M-of-N tracks, scored on truth.

Per case (``P`` UAVs, ``n`` obstacles, seed) the formation flies straight and level east at
25 m/s: ``P`` UAVs on a horizontal circle of radius ``20 sqrt(P / 5)`` m with altitude offsets
alternating +-1.5 m (the near-planar ``fixedwing.toml`` shape). Obstacles: 250-550 m from the
formation centre, azimuth within +-60 deg of the flight direction, elevation +-6 deg, speed up to
8 m/s in a random direction (seeded). Every reflector (obstacles and friends, 0.5 m^2 airframes)
at the same per-RE SNR (``--snr``, the paper's fixed-SNR model), no clutter. One scan per second.

Truth only in the scoring: each detection is labelled with the reflector it came from (nearest
true range / rate of that sensor within half a resolution cell, else a false alarm), and each
track with the labels of the detections it was fed.

Metrics: GOSPA (``alpha = 2``, ``c = GOSPA_C_M``, ``p = GOSPA_P``) of the confirmed tracks per scan;
track purity (share of a confirmed track's detections from its dominant reflector); false
confirmed tracks (dominant reflector not an obstacle, or a second confirmed track on an obstacle);
friend leakage (confirmed tracks whose dominant reflector is a friend); missed obstacles (in view
for >= ``n_confirm`` scans, never the dominant reflector of a confirmed track); Pd (sensor,
obstacle pairs detected) against the true SNR; CPU (thread) and wall time of the batched
detection (whole formation, and per UAV) and of association + fusion + tracking at the MUAV.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from companion.isac.detection import DETECT_METHODS, detect
from companion.isac.dmrs import DmrsConfig
from companion.pipeline.track_labelfree import LabelFreeConfig, TrackerMemory, detection_lists, track_labelfree
from companion.tracking.gospa import gospa
from companion.tracking.records import Scan
from sitl.docs_page import add_docs_flag, bench_page_path, command_line, write_bench_page
from sitl.echo import KIND_FRIEND, KIND_OBSTACLE, EchoOptions, SceneEcho, synthesize_scene
from sitl.tracking_speed import load_text, measure, speed_table, tree_label

log = logging.getLogger(__name__)

DEFAULT_OUT = Path("out/bench_tracking")
GOSPA_C_M: float = 10.0
GOSPA_P: float = 2.0
FALSE_LABEL: int = -99
CLUTTER_LABEL: int = -100
SPEED_MPS: float = 25.0


@dataclass(frozen=True)
class Case:
    n_uavs: int
    n_obstacles: int
    seed: int
    n_scans: int = 12
    snr_db: float = 20.0


@dataclass
class CaseResult:
    case: Case
    gospa_m: list = field(default_factory=list)          #: per scan
    n_confirmed: list = field(default_factory=list)      #: per scan
    n_truth: list = field(default_factory=list)
    loc_error_m: list = field(default_factory=list)      #: matched (GOSPA) track-to-truth errors
    purity: list = field(default_factory=list)           #: per ever-confirmed track
    false_tracks: int = 0
    friend_tracks: int = 0
    missed: int = 0
    obstacles_seen: int = 0
    pd_pairs: list = field(default_factory=list)         #: (true snr dB, detected)
    friend_gated: int = 0
    friend_echoes: int = 0
    friend_leaked: int = 0                               #: friend detections not gated
    detect_cpu_ms: list = field(default_factory=list)
    detect_wall_ms: list = field(default_factory=list)
    assoc_cpu_ms: list = field(default_factory=list)
    assoc_wall_ms: list = field(default_factory=list)
    tracks_xy: list = field(default_factory=list)        #: (scan, track id, x, y) confirmed
    truth_xy: list = field(default_factory=list)         #: (scan, obstacle, x, y)


def formation(p: int) -> tuple[np.ndarray, np.ndarray]:
    """``(pos [P, 3], vel [P, 3])`` at t = 0 (module doc)."""
    r = 20.0 * np.sqrt(p / 5.0)
    a = 2.0 * np.pi * np.arange(p) / p
    z = 100.0 + np.where(np.arange(p) % 2 == 0, 0.0, 1.5) * np.where(np.arange(p) % 4 == 3, -1.0, 1.0)
    z[0] = 100.0
    pos = np.column_stack([r * np.cos(a), r * np.sin(a), z])
    return pos, np.tile([SPEED_MPS, 0.0, 0.0], (p, 1))


def obstacles(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    rng_m = rng.uniform(250.0, 550.0, n)
    az = np.deg2rad(rng.uniform(-60.0, 60.0, n))
    el = np.deg2rad(rng.uniform(-6.0, 6.0, n))
    pos = np.column_stack([rng_m * np.cos(el) * np.cos(az), rng_m * np.cos(el) * np.sin(az),
                           100.0 + rng_m * np.sin(el)])
    d = rng.standard_normal((n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return pos, d * rng.uniform(0.0, 8.0, (n, 1))


def detection_truth(scene: SceneEcho, scan: Scan, config: DmrsConfig) -> np.ndarray:
    """``[K]`` label of each detection of ``scan`` (rows = scene sensors): obstacle index ``j >= 0``,
    friend ``-1 - q``, clutter :data:`CLUTTER_LABEL`, else :data:`FALSE_LABEL` (truth side only)."""
    out = np.full(len(scan), FALSE_LABEL, dtype=np.int64)
    rb, vb = config.range_bin_m, config.range_rate_bin_mps
    for i in range(len(scan)):
        s = int(scan.sensor[i])
        ok = scene.present[s]
        if not ok.any():
            continue
        rr = np.mod(scene.range_m[s], config.max_range_m)
        d = ((rr - scan.range_m[i]) / rb) ** 2 + ((scene.range_rate_mps[s] - scan.range_rate_mps[i]) / vb) ** 2
        d = np.where(ok, d, np.inf)
        k = int(np.argmin(d))
        if d[k] > 0.5:                      # farther than ~0.7 of a resolution cell: a false alarm
            continue
        kind, src = int(scene.kind[s, k]), int(scene.source_index[s, k])
        out[i] = src if kind == KIND_OBSTACLE else (-1 - src if kind == KIND_FRIEND else CLUTTER_LABEL)
    return out


def run_case(case: Case, config: DmrsConfig, detect_method: str = "fast") -> CaseResult:
    rng = np.random.default_rng(case.seed)
    pos0, vel = formation(case.n_uavs)
    op0, ov = obstacles(case.n_obstacles, rng)
    cfg = LabelFreeConfig(max_range_m=config.max_range_m)
    mem = TrackerMemory()
    res = CaseResult(case)
    labels_of: dict[int, Counter] = {}
    ever_confirmed: set[int] = set()
    seen = Counter()
    for k in range(case.n_scans):
        t = float(k)
        pos, op = pos0 + vel * t, op0 + ov * t
        scene = synthesize_scene(pos, vel, op, ov, np.random.default_rng([case.seed, k]), snr_db=case.snr_db,
                                 config=config, options=EchoOptions())
        c0, w0 = time.thread_time(), time.perf_counter()
        batch = detect(scene.channels, config, method=detect_method)
        res.detect_cpu_ms.append(1e3 * (time.thread_time() - c0))
        res.detect_wall_ms.append(1e3 * (time.perf_counter() - w0))
        lists = detection_lists(batch, range(1, case.n_uavs + 1), t, pos, vel)
        full = Scan.from_lists(lists, t)
        lab_full = detection_truth(scene, full, config)
        w0 = time.perf_counter()
        out = track_labelfree(lists, mem, t, cfg, 1)
        res.assoc_wall_ms.append(1e3 * (time.perf_counter() - w0))
        res.assoc_cpu_ms.append(1e3 * out.association_cpu_s)
        # friend gating and Pd (truth side)
        is_friend_truth = (lab_full < 0) & (lab_full > FALSE_LABEL)
        res.friend_echoes += int(is_friend_truth.sum())
        res.friend_gated += int((out.friend_mask & is_friend_truth).sum())
        res.friend_leaked += int((~out.friend_mask & is_friend_truth).sum())
        for s in range(case.n_uavs):
            for j in range(case.n_obstacles):
                sl = (scene.kind[s] == KIND_OBSTACLE) & (scene.source_index[s] == j) & scene.present[s]
                if sl.any():
                    hit = bool(np.any((full.sensor == s) & (lab_full == j)))
                    res.pd_pairs.append((float(scene.snr_db[s][sl][0]), hit))
        # track labels (births get ids in order from the old next_id)
        lab_rest = detection_truth(scene, out.scan, config)
        nid = mem.next_id
        for c in out.candidates:
            tid = c.track_id
            if tid < 0:
                tid, nid = nid, nid + 1
            labels_of.setdefault(tid, Counter()).update(int(lab_rest[d]) for d in c.detections)
        mem = out.memory
        conf = [tr for tr in mem.tracks if tr.status == "confirmed"]
        ever_confirmed |= {tr.track_id for tr in conf}
        for j in range(case.n_obstacles):
            if np.any((scene.kind == KIND_OBSTACLE) & (scene.source_index == j) & scene.present):
                seen[j] += 1
        est = np.array([tr.estimate.position_enu_m for tr in conf]).reshape(-1, 3)
        g = gospa(op, est, GOSPA_C_M, GOSPA_P)
        res.gospa_m.append(g.distance)
        res.n_confirmed.append(len(conf))
        res.n_truth.append(case.n_obstacles)
        res.loc_error_m += [float(np.linalg.norm(op[i] - est[j])) for i, j in g.assignment]
        res.tracks_xy += [(k, tr.track_id, float(tr.estimate.position_enu_m[0]), float(tr.estimate.position_enu_m[1]))
                          for tr in conf]
        res.truth_xy += [(k, j, float(op[j, 0]), float(op[j, 1])) for j in range(case.n_obstacles)]
    # track-level accounting
    owners: Counter = Counter()
    for tid in sorted(ever_confirmed):
        cnt = labels_of.get(tid, Counter())
        if not cnt:
            continue
        lab, n = cnt.most_common(1)[0]
        res.purity.append(n / sum(cnt.values()))
        if lab >= 0:
            owners[lab] += 1
        else:
            res.false_tracks += 1
            res.friend_tracks += int(lab > FALSE_LABEL and lab != CLUTTER_LABEL)
    res.false_tracks += sum(n - 1 for n in owners.values())              # duplicate tracks
    res.obstacles_seen = sum(1 for j in seen if seen[j] >= cfg.tracker.n_confirm)
    res.missed = sum(1 for j in seen if seen[j] >= cfg.tracker.n_confirm and owners[j] == 0)
    return res


def _q(x, q):
    return float(np.percentile(x, q)) if len(x) else float("nan")


def summary_table(results: list[CaseResult], load: str) -> str:
    lines = [f"Label-free tracking, {load}. GOSPA alpha=2, c={GOSPA_C_M:g} m, p={GOSPA_P:g}; "
             "M-of-N 3 of 4; times = median (p90) ms, thread CPU / wall.", "",
             "| P | obstacles | seeds | scans | GOSPA mean m | GOSPA last m | loc. error median m | purity min | "
             "false conf. tracks | friend tracks | missed / seen | friend echoes gated | "
             "detect batch CPU ms | detect per UAV CPU ms | detect wall ms | assoc+fusion CPU ms | assoc wall ms |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    groups: dict[tuple, list[CaseResult]] = {}
    for r in results:
        if r.case.snr_db == 20.0:
            groups.setdefault((r.case.n_uavs, r.case.n_obstacles), []).append(r)
    for (p, n), rs in sorted(groups.items()):
        cat = lambda name: sum((getattr(r, name) for r in rs), [])  # noqa: E731
        gl = [r.gospa_m[-1] for r in rs]
        fe = sum(r.friend_echoes for r in rs)
        lines.append(
            f"| {p} | {n} | {len(rs)} | {rs[0].case.n_scans} | {np.mean(cat('gospa_m')):.2f} | {np.mean(gl):.2f} | "
            f"{_q(cat('loc_error_m'), 50):.3f} | {min(cat('purity'), default=float('nan')):.2f} | "
            f"{sum(r.false_tracks for r in rs)} | {sum(r.friend_tracks for r in rs)} | "
            f"{sum(r.missed for r in rs)} / {sum(r.obstacles_seen for r in rs)} | "
            f"{sum(r.friend_gated for r in rs)} / {fe} | "
            f"{_q(cat('detect_cpu_ms'), 50):.0f} ({_q(cat('detect_cpu_ms'), 90):.0f}) | "
            f"{_q(cat('detect_cpu_ms'), 50) / p:.0f} | {_q(cat('detect_wall_ms'), 50):.0f} | "
            f"{_q(cat('assoc_cpu_ms'), 50):.1f} ({_q(cat('assoc_cpu_ms'), 90):.1f}) | "
            f"{_q(cat('assoc_wall_ms'), 50):.1f} |")
    pd_rows = [(r.case.snr_db, r) for r in results if r.case.n_uavs == 5 and r.case.n_obstacles == 3]
    if pd_rows:
        lines += ["", "Pd of (sensor, obstacle) pairs against the per-RE SNR (P = 5, 3 obstacles), and the "
                  "track outcome:", "",
                  "| SNR dB | pairs | Pd | GOSPA mean m | false conf. tracks | missed / seen |", "|---:|---:|---:|---:|---:|---:|"]
        by: dict[float, list[CaseResult]] = {}
        for s, r in pd_rows:
            by.setdefault(s, []).append(r)
        for s, rs in sorted(by.items()):
            pairs = sum((r.pd_pairs for r in rs), [])
            pd = np.mean([h for _, h in pairs]) if pairs else float("nan")
            lines.append(f"| {s:g} | {len(pairs)} | {pd:.3f} | {np.mean(sum((r.gospa_m for r in rs), [])):.2f} | "
                         f"{sum(r.false_tracks for r in rs)} | {sum(r.missed for r in rs)} / "
                         f"{sum(r.obstacles_seen for r in rs)} |")
    return "\n".join(lines)


def plot(results: list[CaseResult], path_gospa: Path, path_tracks: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for r in results:
        if r.case.snr_db == 20.0:
            ax.plot(r.gospa_m, label=f"P={r.case.n_uavs}, {r.case.n_obstacles} obst., seed {r.case.seed}", alpha=0.8)
    ax.set_xlabel("scan (1 s)")
    ax.set_ylabel(f"GOSPA m (c={GOSPA_C_M:g}, p={GOSPA_P:g})")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path_gospa, dpi=110)
    plt.close(fig)
    pick = next((r for r in results if r.case.n_uavs == 5 and r.case.n_obstacles == 3 and r.case.snr_db == 20.0),
                results[0])
    fig, ax = plt.subplots(figsize=(6, 5))
    tx = np.array(pick.truth_xy).reshape(-1, 4)
    for j in np.unique(tx[:, 1]):
        m = tx[:, 1] == j
        ax.plot(tx[m, 2], tx[m, 3], "k-", lw=3, alpha=0.3)
    tr = np.array(pick.tracks_xy).reshape(-1, 4)
    for tid in np.unique(tr[:, 1]):
        m = tr[:, 1] == tid
        ax.plot(tr[m, 2], tr[m, 3], "o-", ms=3, label=f"track T{int(tid)}")
    ax.set_xlabel("east m")
    ax.set_ylabel("north m")
    ax.set_title(f"confirmed tracks (dots) over truth (grey), P={pick.case.n_uavs}, seed {pick.case.seed}")
    ax.legend(fontsize=7)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path_tracks, dpi=110)
    plt.close(fig)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="bench_tracking", description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT})")
    p.add_argument("--uavs", type=int, nargs="+", default=[5, 10, 20])
    p.add_argument("--obstacles", type=int, nargs="+", default=[1, 3, 5])
    p.add_argument("--seeds", type=int, default=1, help="seeds per (P, obstacles) case (default 1)")
    p.add_argument("--scans", type=int, default=12, help="scans (1 s) per case (default 12)")
    p.add_argument("--scans-large", type=int, default=5,
                   help="scans per case for P >= 20 (detection of 20 maps with 19 friends each takes a few s "
                        "of CPU per scan; default 5)")
    p.add_argument("--snr-sweep", type=float, nargs="*", default=[-30.0, -27.0, -24.0, 0.0, 10.0],
                   help="extra per-RE SNRs (dB) for P=5 with 3 obstacles (Pd vs SNR; 20 dB always; the default "
                        "spans the detector's knee near -27 dB per RE)")
    p.add_argument("--detect-method", choices=DETECT_METHODS, default="fast",
                   help="detector path (default fast; 'reference' = the session-5 loop, for comparison)")
    p.add_argument("--baseline", type=Path, default=None, metavar="TREE",
                   help="source tree to time against in the speed table (e.g. a checkout of the previous code): "
                        "each tree in its own process, alternating (sitl/tracking_speed.py)")
    p.add_argument("--speed-rounds", type=int, default=3, help="rounds of the speed table (default 3)")
    p.add_argument("--speed-seeds", type=int, default=2, help="seeds (x 12 scans) per tree and round (default 2)")
    p.add_argument("--speed-only", action="store_true", help="only the speed table (no cases, plots or json)")
    add_docs_flag(p)
    return p


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    args = _parser().parse_args(argv)
    if any(p < 4 for p in args.uavs) or any(n < 0 for n in args.obstacles):
        print("error: uavs: need >= 4 UAVs and >= 0 obstacles", file=sys.stderr)
        return 2
    if args.seeds < 1 or args.scans < 4 or args.scans_large < 4:
        print("error: seeds: need >= 1 seed and >= 4 scans", file=sys.stderr)
        return 2
    if args.speed_rounds < 1 or args.speed_seeds < 1:
        print("error: speed-rounds: need >= 1 round and >= 1 seed", file=sys.stderr)
        return 2
    if args.baseline is not None and not (args.baseline / "companion" / "isac" / "detection.py").is_file():
        print(f"error: baseline: {args.baseline} is not a source tree (no companion/isac/detection.py)", file=sys.stderr)
        return 2
    here = Path(__file__).resolve().parents[1]
    trees = [(f"this tree ({tree_label(here)})", here)]
    if args.baseline is not None:
        trees.append((f"baseline ({tree_label(args.baseline.resolve())})", args.baseline.resolve()))
    l0 = load_text()
    speed = speed_table(measure(trees, args.speed_rounds, args.speed_seeds), l0, load_text(), args.speed_rounds,
                        args.speed_seeds)
    print(speed)
    if args.speed_only:
        return 0
    config = DmrsConfig.paper_table1()
    cases = [Case(p, n, s, args.scans if p < 20 else args.scans_large)
             for p in args.uavs for n in args.obstacles for s in range(args.seeds)]
    cases += [Case(5, 3, s, args.scans, snr) for snr in args.snr_sweep for s in range(args.seeds)]
    results = []
    for c in cases:
        log.info("case %s", c)
        results.append(run_case(c, config, args.detect_method))
    load = "loadavg %.2f %.2f %.2f, %d cpus" % (os.getloadavg() + (os.cpu_count() or 0,))
    table = summary_table(results, load)
    print(table)
    table = speed + "\n\n" + table
    args.out.mkdir(parents=True, exist_ok=True)
    pg, pt = args.out / "gospa_over_time.png", args.out / "tracks_over_time.png"
    plot(results, pg, pt)
    (args.out / "results.json").write_text(json.dumps([
        {"case": asdict(r.case), "gospa_m": r.gospa_m, "n_confirmed": r.n_confirmed, "purity": r.purity,
         "false_tracks": r.false_tracks, "friend_tracks": r.friend_tracks, "missed": r.missed,
         "friend_gated": r.friend_gated, "friend_echoes": r.friend_echoes, "detect_cpu_ms": r.detect_cpu_ms,
         "assoc_cpu_ms": r.assoc_cpu_ms} for r in results], indent=1))
    (args.out / "table.txt").write_text(table + "\n")
    if args.docs:
        write_bench_page(bench_page_path("tracking"), "Label-free tracking (issue 14)",
                         command_line(".venv/bin/python scripts/bench_tracking.py", argv), table, plots=[pg, pt],
                         notes="Method, gates and limits: [docs/tracking.md](../tracking.md).")
    return 0
