"""Autopilot-side comparisons of issue 12 (``scripts/bench_autopilots.py``), on the default mission.

Two pairs of ``skyweave mission run`` flights of the same scenario, seed, duration and follower
(lockstep; only the autopilot side differs):

* ``origins``: 6 UAVs whose SITL autopilots all have their EKF origin at the mission origin
  (``--ekf-origin-spread 0``: the companions use LOCAL_POSITION_NED) against the same 6 UAVs with
  their own EKF origins on a 250 m ring (``--ekf-origin-spread 250``: up to 500 m apart; the
  companions build their ENU state from GLOBAL_POSITION_INT about the scenario's ``[origin]``);
* ``dialect``: the scenario's UAVs with the ArduPlane-dialect SITL against the PX4-dialect SITL
  (``--dialect px4``: PX4's documented fixed-wing offboard rules emulated, not PX4 itself).

The property (issue 12, "What it must show"): the second flight of a pair has no collision and its
following error (the summary's ``following_error_mean_m`` and ``following_error_p95_m``: truth
distance to the VFT over every UAV and cycle of the following phase) is within :data:`TOLERANCE`
of the first's. :func:`compare` is the pure check; :func:`run_pairs` flies the missions.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.geodetic import GeodeticOrigin, geodetic_to_enu
from sitl.docs_page import add_docs_flag, bench_page_path, command_line, write_bench_page
from sitl.mission.launcher import run

REPO_ROOT = Path(__file__).resolve().parents[2]
#: relative tolerance of the following error (mean and p95) of a pair's second flight vs its first
TOLERANCE: float = 0.10
#: EKF-origin ring radius of the ``origins`` pair (m): origins up to twice this apart
SPREAD_M: float = 250.0


@dataclass(frozen=True)
class Flight:
    name: str
    pair: str
    baseline: bool           #: the pair's reference flight
    args: tuple[str, ...]    #: extra launcher arguments


def flights(uavs_origins: int = 6, uavs_dialect: int | None = None) -> list[Flight]:
    """The four flights: ``origins`` (``uavs_origins`` UAVs) and ``dialect`` (``uavs_dialect``; None:
    the scenario's own number)."""
    u = () if uavs_dialect is None else ("--uavs", str(uavs_dialect))
    n = ("--uavs", str(uavs_origins))
    return [
        Flight("origins-common", "origins", True, n + ("--ekf-origin-spread", "0")),
        Flight("origins-500m", "origins", False, n + ("--ekf-origin-spread", f"{SPREAD_M:g}")),
        Flight("ardupilot", "dialect", True, u),
        Flight("px4", "dialect", False, u + ("--dialect", "px4")),
    ]


def max_origin_distance_m(run_dir: Path) -> float:
    """Largest horizontal distance between two autopilots' EKF origins (m; from ``gcs.json``; 0 when
    every origin is the mission origin)."""
    eps = json.loads((Path(run_dir) / "gcs.json").read_text())
    ll = [e["ekf_origin"] for e in eps if e.get("ekf_origin") is not None]
    if len(ll) < 2:
        return 0.0
    o = GeodeticOrigin(*ll[0])
    enu = np.array([np.asarray(geodetic_to_enu(g[0], g[1], g[2], o), dtype=float) for g in ll])
    return float(np.max(np.linalg.norm(enu[:, None, :2] - enu[None, :, :2], axis=2)))


def compare(base: dict, other: dict, tol: float = TOLERANCE) -> dict:
    """Pure check of one pair: ``{"mean_ratio", "p95_ratio", "ok"}`` from two result rows (their
    ``following_error_mean_m`` / ``following_error_p95_m`` / ``collisions``). ``ok``: no collision in
    ``other``, both flights' status ``ok`` (flown to the end) and both ratios within ``1 +- tol``."""
    def ratio(k):
        a, b = base.get(k), other.get(k)
        return None if a is None or b is None or not a else float(b) / float(a)

    rm, rp = ratio("following_error_mean_m"), ratio("following_error_p95_m")
    ok = (other.get("collisions", 1) == 0 and base.get("status") == "ok" and other.get("status") == "ok"
          and rm is not None and rp is not None
          and abs(rm - 1.0) <= tol and abs(rp - 1.0) <= tol)
    return {"mean_ratio": rm, "p95_ratio": rp, "ok": bool(ok)}


def run_pairs(scenario: str, out: Path, *, seed: int, duration_s: float | None = None, uavs_origins: int = 6,
              uavs_dialect: int | None = None, only: list[str] | None = None, extra: tuple[str, ...] = (),
              resume: bool = False, no_fly: bool = False) -> list[dict]:
    """Fly :func:`flights` (``only``: those pairs) in lockstep; one result row per flight, with the
    pair's :func:`compare` on the non-baseline row. Writes ``out/results.json``. ``resume``: a flight
    whose row in an earlier ``out/results.json`` has status ``ok`` is not flown again (its row is
    kept, with its own wall time and load). ``no_fly``: fly nothing; each flight's row from its run
    folder's ``summary.json`` (whatever its status; wall time from the summary, load not known),
    flights without one left out."""
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    old = {}
    if resume and (out / "results.json").is_file():
        old = {r["flight"]: r for r in json.loads((out / "results.json").read_text()) if r.get("status") == "ok"}
    for f in flights(uavs_origins, uavs_dialect):
        if only and f.pair not in only:
            continue
        if f.name in old:
            rows.append({k: v for k, v in old[f.name].items() if k not in ("mean_ratio", "p95_ratio", "ok")})
            continue
        d = out / f.name
        if no_fly:
            if (d / "summary.json").is_file():
                s = json.loads((d / "summary.json").read_text())
                rows.append(_row(f, s, d, float(s.get("wall_s") or 0.0), None))
            continue
        argv = [scenario, "--out", str(d), "--overwrite", "--quiet", "--no-plots", "--seed", str(seed),
                "--clock", "lockstep", *f.args, *extra]
        if duration_s is not None:
            argv += ["--duration", str(duration_s)]
        load0 = os.getloadavg()[0]
        t0 = time.monotonic()
        s = run(argv)
        wall = time.monotonic() - t0
        rows.append(_row(f, s, d, wall, (load0 + os.getloadavg()[0]) / 2.0))
    for r in rows:
        if not r["baseline"]:
            b = next((x for x in rows if x["pair"] == r["pair"] and x["baseline"]), None)
            if b is not None:
                r.update(compare(b, r))
    (out / "results.json").write_text(json.dumps(rows, indent=1, default=float))
    return rows


def _row(f: Flight, s: dict, d: Path, wall_s: float, load: float | None) -> dict:
    """One result row from a flight's mission summary ``s`` (run folder ``d``)."""
    return {"flight": f.name, "pair": f.pair, "baseline": f.baseline, "status": s["status"],
            "uavs": s["uavs"], "duration_s": s["duration_s"], "origins_apart_m": max_origin_distance_m(d),
            "following_error_mean_m": s["following_error_mean_m"], "following_error_p95_m": s["following_error_p95_m"],
            "min_separation_m": s.get("min_inter_uav_distance_m"), "collisions": len(s["collisions"]),
            "flown_s": _flown_s(d), "wall_s": wall_s, "load_1min": load, "run_dir": str(d)}


def _flown_s(d: Path) -> float | None:
    """Mission time of the last recorded cycle (s; from ``mission.npz``), None without one."""
    try:
        with np.load(Path(d) / "mission.npz") as a:
            return float(a["time_s"][-1]) if len(a["time_s"]) else None
    except (OSError, KeyError, ValueError):
        return None


def table(rows: list[dict]) -> str:
    def f(x, fmt="{:.3f}"):
        return "-" if x is None else fmt.format(x)

    lines = ["| mission | status | UAVs | EKF origins apart m | following error m (mean / p95) | vs baseline (mean / p95) | "
             "within 10 % | min separation m | collisions | wall s | load (1 min) |",
             "|---|---|---:|---:|---|---|---|---:|---:|---:|---:|"]
    for r in rows:
        vs = "baseline" if r["baseline"] else f"{f(r.get('mean_ratio'), '{:.3f}x')} / {f(r.get('p95_ratio'), '{:.3f}x')}"
        ok = "-" if r["baseline"] else ("yes" if r.get("ok") else "NO")
        st = r["status"] if r["status"] == "ok" else r["status"].split(":")[0]
        flown = r.get("flown_s")
        span = f"{r['duration_s']:.0f} s" if flown is None or st == "ok" else f"{flown:.0f} of {r['duration_s']:.0f} s"
        lines.append(f"| {r['flight']} ({span}) | {st} | {r['uavs']} | {r['origins_apart_m']:.0f} | "
                     f"{f(r['following_error_mean_m'])} / {f(r['following_error_p95_m'])} | {vs} | {ok} | "
                     f"{f(r['min_separation_m'], '{:.2f}')} | {r['collisions']} | {r['wall_s']:.1f} | "
                     f"{f(r['load_1min'], '{:.1f}')} |")
    return "\n".join(lines)


NOTES = """Pairs: `origins-common` vs `origins-500m` (every EKF origin at the mission origin, vs each autopilot's
own EKF origin on a 250 m ring about it: the companions then build their ENU state from GLOBAL_POSITION_INT),
and `ardupilot` vs `px4` (the SITL autopilot with PX4's documented fixed-wing offboard rules emulated: custom-mode
encoding, OFFBOARD only after a >2 Hz setpoint pre-stream, fallback after COM_OF_LOSS_T; not PX4 itself). Following
error: the summary's truth distance to the VFT over every UAV and cycle of the following phase. Wall time and load
are those of this machine (2 cores shared with other work): load-inflated. A flight whose status is not `ok` is
not a result (its error covers only the part flown): at load 60-100 on 2 cores, 400 s flights stopped on the
lockstep cycle budget (no DONE within 20 s) or were interrupted; `--resume` flies only those again, `--no-fly`
rebuilds this table from the run folders. Explained in docs/authority.md."""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_autopilots.py", description="Issue 12 comparisons on the default "
                                 "mission: 6 UAVs with EKF origins 500 m apart vs one origin; PX4 vs ArduPlane dialect.")
    ap.add_argument("--scenario", default="fixedwing", help="scenario name or TOML (default %(default)s)")
    ap.add_argument("--out", type=Path, default=REPO_ROOT / "out" / "bench_autopilots", help="output folder")
    ap.add_argument("--duration", type=float, default=None, help="fly this much of the scenario (default: all)")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--uavs-origins", type=int, default=6, help="UAVs of the origins pair (default %(default)s)")
    ap.add_argument("--uavs-dialect", type=int, default=None, help="UAVs of the dialect pair (default: the scenario's)")
    ap.add_argument("--only", nargs="+", choices=("origins", "dialect"), default=None)
    ap.add_argument("--no-fly", action="store_true",
                    help="fly nothing: the table of the flights' run folders under --out (their summary.json)")
    ap.add_argument("--resume", action="store_true",
                    help="keep the flights of an earlier --out/results.json that ended ok (fly only the others)")
    add_docs_flag(ap)
    args = ap.parse_args(argv)
    rows = run_pairs(args.scenario, args.out, seed=args.seed, duration_s=args.duration,
                     uavs_origins=args.uavs_origins, uavs_dialect=args.uavs_dialect, only=args.only,
                     resume=args.resume, no_fly=args.no_fly)
    text = table(rows)
    print(text)
    if args.docs:
        write_bench_page(bench_page_path("autopilots"), "Autopilot benchmark: own EKF origins and the PX4 dialect",
                         command_line(".venv/bin/python scripts/bench_autopilots.py", argv), text, notes=NOTES)
    return 0 if all(r.get("ok", True) and r["status"] == "ok" for r in rows) else 1
