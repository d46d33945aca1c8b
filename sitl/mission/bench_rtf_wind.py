"""Real-time factor of the weather mission against the calm one (issue 15 must-show;
``scripts/bench_rtf_wind.py``).

"The default 5-UAV JSBSim mission in ``fixedwing_wind``: ... the real-time factor within 20 % of the
calm mission." The machine is shared, so one wind run against one calm run measures the load. The
benchmark flies INTERLEAVED pairs, as :mod:`sitl.mission.bench_signing` does (whose helpers it uses):
pair i flies ``fixedwing_wind`` (``wind``: 6 m/s wind, moderate Milspec turbulence, 1 m GPS noise, the
air-mass leader) and ``fixedwing`` (``calm``) with the same seed, duration and UAV count, alternating
which goes first, through the launcher (lockstep, JSBSim).

Per run: the flying wall time (``summary.json`` ``fly_wall_s``, first TICK to last DONE), the real-time
factor ``RTF = duration / fly_wall_s``, the mission's CPU seconds (:func:`bench_signing.mission_cpu_s`:
the launcher and every child it reaped) and the 1-minute load after it. Per pair: ``RTF wind / RTF calm``
(= calm wall / wind wall; < 1: the weather mission is slower) and ``CPU wind / CPU calm``. Over the pairs:
the median with a 95 % bootstrap CI and the geometric mean with a paired-t CI
(:func:`bench_signing.ratio_stats`). The claim "within 20 %" is made when the RTF ratio's median CI lies
inside 0.8-1.2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

from sitl.docs_page import add_docs_flag, bench_page_path, command_line, write_bench_page
from sitl.mission.bench_signing import bootstrap_median_ci, cpu_times_s, mission_cpu_s, process_cpu_s, ratio_stats
from sitl.mission.launcher import run

REPO_ROOT = Path(__file__).resolve().parents[2]
ARMS: tuple[str, str] = ("wind", "calm")


def mission_argv(scenario: str, d: Path, *, duration_s, seed: int, uavs) -> list[str]:
    """The launcher's argv of one run of ``scenario`` into ``d``."""
    argv = [scenario, "--out", str(d), "--overwrite", "--quiet", "--no-plots", "--seed", str(seed)]
    if duration_s is not None:
        argv += ["--duration", f"{duration_s:g}"]
    if uavs is not None:
        argv += ["--uavs", str(uavs)]
    return argv


def pair_ratios(row: dict) -> dict:
    """Add ``rtf_ratio`` (wind / calm RTF = calm / wind fly wall; None when a run has no wall time) and
    ``cpu_ratio`` (wind / calm CPU s) to a pair's row (pure)."""
    w, c = row["wind"], row["calm"]
    ok = bool(w["fly_wall_s"] and c["fly_wall_s"]) and w["status"] == c["status"] == "ok"
    row["rtf_ratio"] = c["fly_wall_s"] / w["fly_wall_s"] if ok else None
    row["cpu_ratio"] = w["cpu_s"] / c["cpu_s"] if ok and w["cpu_s"] and c["cpu_s"] else None
    return row


def fly_pair(i: int, out: Path, *, scenarios: dict[str, str], duration_s, seed: int, uavs) -> dict:
    """Pair ``i``: the ``wind`` and ``calm`` runs (``calm`` first when ``i`` is even). Returns its row."""
    order = ("calm", "wind") if i % 2 == 0 else ("wind", "calm")
    row: dict = {"pair": i, "order": "/".join(order)}
    for arm in order:
        d = out / f"pair{i}-{arm}"
        c0 = cpu_times_s()
        s = run(mission_argv(scenarios[arm], d, duration_s=duration_s, seed=seed, uavs=uavs))
        row[arm] = {"status": s["status"], "fe_mean_m": s.get("following_error_mean_m"),
                    "fly_wall_s": s.get("fly_wall_s"), "rtf": s.get("real_time_factor"),
                    "cpu_s": mission_cpu_s(c0, cpu_times_s()), "load1": os.getloadavg()[0], "run_dir": str(d)}
    return pair_ratios(row)


def table(rows: list[dict]) -> str:
    """Markdown: one line per pair, then the ratios' statistics over the pairs."""
    f = lambda x, p=3: "-" if x is None else f"{x:.{p}f}"    # noqa: E731
    lines = ["| pair | order | status wind / calm | following error m wind / calm | fly wall s wind / calm | "
             "RTF wind / calm | RTF wind/calm | CPU s wind / calm | CPU wind/calm | load (1 min) wind / calm |",
             "|---:|---|---|---|---|---|---:|---|---:|---|"]
    for r in rows:
        w, c = r["wind"], r["calm"]
        lines.append(f"| {r['pair']} | {r['order']} | {w['status']} / {c['status']} | {f(w['fe_mean_m'])} / "
                     f"{f(c['fe_mean_m'])} | {f(w['fly_wall_s'], 1)} / {f(c['fly_wall_s'], 1)} | "
                     f"{f(w['rtf'], 2)} / {f(c['rtf'], 2)} | {f(r['rtf_ratio'])} | {f(w['cpu_s'], 1)} / "
                     f"{f(c['cpu_s'], 1)} | {f(r['cpu_ratio'])} | {f(w['load1'], 1)} / {f(c['load1'], 1)} |")
    rtf = [r["rtf_ratio"] for r in rows if r["rtf_ratio"] is not None]
    cpu = [r["cpu_ratio"] for r in rows if r["cpu_ratio"] is not None]
    if len(rtf) >= 2:
        lines.append(f"| all | - | - | - | - | - | {ratio_stats(rtf)} | - | "
                     f"{ratio_stats(cpu) if len(cpu) >= 2 else '-'} | - |")
    return "\n".join(lines)


def process_table(rows: list[dict]) -> str:
    """Per pair, each process role's own CPU seconds (``bench_signing.process_cpu_s``: companions,
    autopilots, world + MUAV) wind / calm ("" when no run folder has them)."""
    lines = ["| pair | companions CPU s wind / calm | ratio | autopilots CPU s wind / calm | ratio | "
             "world + MUAV CPU s wind / calm | ratio |", "|---:|---|---:|---|---:|---|---:|"]
    for r in rows:
        w, c = process_cpu_s(r["wind"]["run_dir"]), process_cpu_s(r["calm"]["run_dir"])
        if not all(w.values()) or not all(c.values()):
            continue
        lines.append(f"| {r['pair']} | " + " | ".join(f"{w[k]:.1f} / {c[k]:.1f} | {w[k] / c[k]:.3f}"
                                                      for k in ("companions", "sitls", "control")) + " |")
    return "\n".join(lines) if len(lines) > 2 else ""


PHASES: tuple[str, ...] = ("state_sense", "wait_mesh", "guidance", "grant")


def phase_seconds(run_dir: str | Path) -> dict[str, float] | None:
    """Where one run's flying wall time goes (None when its records lack it): each companion's own cycle
    phases (``uav<i>.json`` ``timing_s``: ``state_sense`` = telemetry + STATE + ISAC sensing,
    ``wait_mesh`` = waiting for the other UAVs' STATEs and the MUAV's VFTs / track, ``guidance`` = the
    follower + avoidance + setpoint, ``grant`` = stepping its autopilot through the cycle, lockstep),
    meaned over the companions, wall s; and the autopilots' mean ``physics_wall_s`` (wall s inside
    their physics loop) and ``cpu_s`` (``logs/sitl<i>.json``)."""
    d = Path(run_dir)
    comps = sorted(d.glob("uav*.json"))
    sitls = sorted((d / "logs").glob("sitl*.json"))
    try:
        timing = [json.loads(f.read_text())["timing_s"] for f in comps]
        stats = [json.loads(f.read_text()) for f in sitls]
    except (OSError, ValueError, KeyError):
        return None
    if not timing or not stats:
        return None
    out = {k: sum(t.get(k, 0.0) for t in timing) / len(timing) for k in PHASES}
    out["ap_physics_wall"] = sum(s["physics_wall_s"] for s in stats) / len(stats)
    out["ap_cpu"] = sum(s["cpu_s"] for s in stats) / len(stats)
    return out


def phase_table(rows: list[dict]) -> str:
    """Markdown: per pair, the companions' mean cycle phases and the autopilots' physics wall and CPU,
    wind / calm (s); "" when no pair's run folders have them."""
    lines = ["| pair | " + " | ".join(f"{k} s wind / calm" for k in PHASES) +
             " | autopilot physics wall s wind / calm | autopilot CPU s wind / calm |",
             "|---:|" + "---|" * (len(PHASES) + 2)]
    for r in rows:
        w, c = phase_seconds(r["wind"]["run_dir"]), phase_seconds(r["calm"]["run_dir"])
        if w is None or c is None:
            continue
        lines.append(f"| {r['pair']} | " + " | ".join(f"{w[k]:.1f} / {c[k]:.1f}" for k in
                                                      (*PHASES, "ap_physics_wall", "ap_cpu")) + " |")
    return "\n".join(lines) if len(lines) > 2 else ""


def claim(rows: list[dict], tol: float = 0.20) -> str:
    """What the pairs show for "the real-time factor within 20 % of the calm mission" ("" for < 2 pairs)."""
    rtf = [r["rtf_ratio"] for r in rows if r["rtf_ratio"] is not None]
    if len(rtf) < 2:
        return ""
    lo, hi = bootstrap_median_ci(rtf)
    cpu = [r["cpu_ratio"] for r in rows if r["cpu_ratio"] is not None]
    clo, chi = bootstrap_median_ci(cpu) if len(cpu) >= 2 else (math.nan, math.nan)
    inside = 1 - tol <= lo and hi <= 1 + tol
    return (f"Claim ({len(rtf)} pairs): RTF wind / calm median CI {lo:.3f}-{hi:.3f}: "
            f"{'inside' if inside else 'NOT inside'} {1 - tol:.2f}-{1 + tol:.2f}, so the real-time factor within "
            f"{tol:.0%} of the calm mission is {'shown' if inside else 'NOT shown'} on wall time. CPU wind / calm "
            f"median CI {clo:.3f}-{chi:.3f} (the weather's cost itself: turbulence in JSBSim, the navigation "
            f"model, the air-mass leader; insensitive to waiting for a core).")


NOTES = """\
`wind`: `fixedwing_wind` (6 m/s wind from the north, moderate Milspec turbulence, 1 m GPS noise at 5 Hz
with 0.9 of it common, the air-mass leader); `calm`: `fixedwing`. Same seed, duration and UAV count;
JSBSim lockstep missions through the launcher; pairs alternate which run goes first. "RTF" =
duration / fly wall (`fly_wall_s`, first TICK to last DONE); "RTF wind/calm" = calm fly wall / wind
fly wall (< 1: the weather mission is slower). "CPU s": user + system CPU seconds of the whole
mission (`getrusage` of the launcher and its reaped children), start-up and shutdown included. The
machine is shared (2 cores): the load column is `os.getloadavg()` after each run. "Where the flying
wall time goes": each companion's cycle is telemetry + STATE + sensing (`state_sense`), waiting for the
mesh (`wait_mesh`: the other STATEs, the MUAV's VFTs and track), the follower and avoidance
(`guidance`) and stepping its own autopilot through the cycle (`grant`, lockstep); the autopilots'
`physics_wall_s` is the wall time inside their physics loop, their CPU s their own.
What each weather feature costs in the autopilot's flight model: `python -m sitl.weather_cost`.
Logic: `sitl/mission/bench_rtf_wind.py` (pairing and statistics from `sitl/mission/bench_signing.py`)."""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="bench_rtf_wind.py", description="Interleaved pairs of the weather mission "
                                 "(fixedwing_wind) and the calm one (fixedwing): real-time factor and CPU.")
    ap.add_argument("--wind-scenario", default="fixedwing_wind")
    ap.add_argument("--calm-scenario", default="fixedwing")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=None, help="fly this much of the scenarios (default: all, 400 s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--uavs", type=int, default=None)
    ap.add_argument("--out", type=Path, default=REPO_ROOT / "out" / "bench_rtf_wind")
    ap.add_argument("--budget", type=float, default=None,
                    help="wall seconds: start no pair once the elapsed time plus the last pair's exceeds it")
    ap.add_argument("--resume", action="store_true",
                    help="keep the pairs in OUT/results.json and fly only the missing ones up to --pairs")
    ap.add_argument("--from-results", action="store_true", help="fly nothing: tabulate OUT/results.json")
    add_docs_flag(ap)
    a = ap.parse_args(argv)
    if a.pairs < 1:
        ap.error("--pairs: must be >= 1")
    a.out.mkdir(parents=True, exist_ok=True)
    res = a.out / "results.json"
    rows = json.loads(res.read_text()) if (a.resume or a.from_results) and res.exists() else []
    scen = {"wind": a.wind_scenario, "calm": a.calm_scenario}
    t0, last = time.perf_counter(), 0.0
    for i in range(len(rows), 0 if a.from_results else a.pairs):
        if a.budget is not None and time.perf_counter() - t0 + last > a.budget:
            print(f"budget: {len(rows)} of {a.pairs} pairs flown; rerun with --resume", flush=True)
            break
        p0 = time.perf_counter()
        rows.append(fly_pair(i, a.out, scenarios=scen, duration_s=a.duration, seed=a.seed, uavs=a.uavs))
        last = time.perf_counter() - p0
        res.write_text(json.dumps(rows, indent=1, default=float))
        print(table(rows).splitlines()[2 + i], flush=True)
    text = table(rows)
    verdict = claim(rows)
    text += "\n\n" + verdict if verdict else ""
    per = process_table(rows)
    text += "\n\nPer process (each process's own CPU seconds from its record part):\n\n" + per if per else ""
    ph = phase_table(rows)
    text += ("\n\nWhere the flying wall time goes (mean over the 5 companions of each cycle phase's wall s; "
             "mean over the 5 autopilots):\n\n" + ph) if ph else ""
    print(text)
    if a.docs:
        argv = [x for x in (sys.argv[1:] if argv is None else argv) if x not in ("--from-results", "--resume")]
        argv = [x for j, x in enumerate(argv) if x != "--budget" and (j == 0 or argv[j - 1] != "--budget")]
        cut = "" if len(rows) >= a.pairs else f"\n\n**Cut short: {len(rows)} of the {a.pairs} pairs asked for.**"
        write_bench_page(bench_page_path("rtf_wind"), "Real-time factor: fixedwing_wind against the calm fixedwing",
                         command_line(".venv/bin/python scripts/bench_rtf_wind.py", argv), text, notes=NOTES + cut)
    return 0 if rows and all(r["rtf_ratio"] is not None for r in rows) else 1


__all__ = ["claim", "fly_pair", "main", "mission_argv", "pair_ratios", "phase_seconds", "phase_table", "table"]
