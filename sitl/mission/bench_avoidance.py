"""Avoidance margin benchmark (issue 15 item 5): minimum obstacle distance against r_s, over seeds.

Flies the same scenario with three avoidance laws and reports, per law, the minimum distance of any
UAV to each obstacle (the referee's figure, between samples too) against the safety radius r_s:

* ``envelope``: Skyweave's default for fixed wings (``[avoidance] reach = "envelope"``: the trigger and
  the command use the path the aircraft can fly; companion/guidance/reach.py);
* ``instant``: the same predictive trigger and cone-edge command assuming the command is flown at once
  (the default before issue 15);
* ``paper``: the paper's law as printed (trigger ``r_i < r_s``, projector ``I - r_hat r_hat^T`` on the
  absolute velocity, no margin): the reference row.

``--mission jsbsim`` (default) flies each run as the multi-process lockstep JSBSim mission (the launcher);
``--mission inprocess`` the in-process runner (fast; the scenario's own follower dynamics).
Prints the table; ``--docs`` rewrites docs/bench/avoidance.md. Each run's rows are kept per scenario in
``docs/bench/avoidance/<scenario>.json`` (with the command, date and load that measured them); the page
shows every scenario's rows found there, so ``--scenario fixedwing_wind --docs`` keeps the calm rows of an
earlier ``--scenario fixedwing`` run (``--merge-previous``, the default with ``--docs``; ``--no-merge``: this
run's scenario only).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import math
import time
from pathlib import Path

import numpy as np
from scipy import stats

from companion.scenario import load_scenario
from sitl.docs_page import add_docs_flag, bench_page_path, command_line, write_bench_page
from sitl.mission import launcher
from sitl.mission import metrics as M
from sitl.mission.runner import run_mission
from sitl.scenario_toml import scenario_to_toml

log = logging.getLogger(__name__)

#: law name -> [avoidance] overrides
LAWS: dict[str, dict] = {
    "envelope": dict(reach="envelope"),
    "instant": dict(reach="instant"),
    "paper": dict(trigger="paper", projection="paper", obstacle_feedforward=False, margin_sigma=0.0,
                  reach="instant", deconflict=False),
}


def with_law(scn, law: str, seed: int):
    """The scenario flown with avoidance law ``law`` (a :data:`LAWS` key) and ``seed``."""
    return dataclasses.replace(scn, seed=seed, avoidance=dataclasses.replace(scn.avoidance, **LAWS[law]))


def fly_jsbsim(scn, out_dir: Path, duration_s: float | None) -> dict:
    """One lockstep JSBSim mission of ``scn`` through the launcher; returns its summary dict."""
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    path = out_dir.parent / f"{out_dir.name}.toml"
    path.write_text(scenario_to_toml(scn, header_comment="bench_avoidance"))
    argv = [str(path), "--out", str(out_dir), "--overwrite", "--quiet", "--no-plots"]
    if duration_s is not None:
        argv += ["--duration", str(duration_s)]
    return launcher.run(argv)


def fly_inprocess(scn, duration_s: float | None) -> dict:
    """One in-process mission; the same summary fields the launcher reports (subset)."""
    if duration_s is not None:
        scn = dataclasses.replace(scn, duration_s=duration_s)
    s = M.summarize(run_mission(scn))
    names = [o.name for o in scn.obstacles]
    return {"min_obstacle_distance_m": {n: float(np.min(s.min_obstacle_distance_m[j])) for j, n in enumerate(names)},
            "collision": bool(s.collision), "following_error_mean_m": None}


def t_interval(x) -> tuple[float, float]:
    """Mean and the half-width of its two-sided 95 % Student-t interval (nan half-width for n < 2)."""
    a = np.asarray(x, dtype=np.float64)
    if a.size < 2:
        return float(a.mean()) if a.size else math.nan, math.nan
    return float(a.mean()), float(stats.t.ppf(0.975, a.size - 1) * a.std(ddof=1) / math.sqrt(a.size))


def table(rows: list[dict], r_s_m: float) -> str:
    """Markdown: per law and obstacle, min over seeds, mean +- 95 % CI, seeds with min >= r_s, collisions."""
    lines = [f"| law | obstacle | min over seeds (m) | mean +- 95 % CI (m) | seeds >= r_s = {r_s_m:g} m | "
             "runs with a collision | per seed (m) |", "|---|---|---:|---:|---:|---:|---|"]
    laws = list(dict.fromkeys(r["law"] for r in rows))
    for law in laws:
        mine = [r for r in rows if r["law"] == law]
        obstacles = list(mine[0]["min_obstacle_distance_m"]) if mine else []
        for ob in obstacles:
            d = [r["min_obstacle_distance_m"][ob] for r in mine if r["min_obstacle_distance_m"][ob] is not None]
            if not d:
                continue
            m, h = t_interval(d)
            lines.append(f"| {law} | {ob} | {min(d):.2f} | {m:.2f} +- {h:.2f} | {sum(x >= r_s_m for x in d)}/{len(d)} | "
                         f"{sum(r['collision'] for r in mine)}/{len(mine)} | {', '.join(f'{x:.2f}' for x in d)} |")
    return "\n".join(lines)


def rows_path(scenario_name: str) -> Path:
    """``docs/bench/avoidance/<scenario>.json``: the last measured rows of one scenario."""
    return bench_page_path("avoidance").with_suffix("") / f"{scenario_name}.json"


def save_rows(scenario_name: str, rows: list[dict], command: str, r_s_m: float, notes: str) -> Path:
    """Write one scenario's rows (with what measured them) for later pages."""
    p = rows_path(scenario_name)
    p.parent.mkdir(parents=True, exist_ok=True)
    keep = [{k: r[k] for k in ("law", "seed", "min_obstacle_distance_m", "collision", "following_error_mean_m")
             if k in r} for r in rows]
    p.write_text(json.dumps(dict(scenario=scenario_name, command=command, r_s_m=r_s_m, notes=notes,
                                 measured=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
                                 load="%.2f / %.2f / %.2f" % os.getloadavg(), rows=keep), indent=1) + "\n")
    return p


def page_sections(current: str) -> str:
    """Every scenario's table from ``docs/bench/avoidance/*.json``, the current scenario first."""
    d = rows_path(current).parent
    files = sorted(d.glob("*.json"), key=lambda f: (f.stem != current, f.stem))
    out = []
    for f in files:
        m = json.loads(f.read_text())
        out.append(f"### Scenario `{m['scenario']}`\n\n{table(m['rows'], m['r_s_m'])}\n\n{m['notes']}\n\n"
                   f"Measured {m['measured']}, load average {m['load']} at the end, by `{m['command']}`"
                   f"{'' if m['scenario'] == current else ' (an earlier run, merged)'}.")
    return "\n\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="fixedwing", help="scenario name or TOML path (default fixedwing)")
    ap.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 per law (default 5)")
    ap.add_argument("--laws", nargs="+", default=list(LAWS), choices=list(LAWS))
    ap.add_argument("--mission", choices=("jsbsim", "inprocess"), default="jsbsim")
    ap.add_argument("--duration", type=float, default=None, help="fly only this many seconds")
    ap.add_argument("--out", type=Path, default=Path("out/bench_avoidance"))
    ap.add_argument("--resume", action="store_true",
                    help="reuse OUT/<law>-seed<N>/summary.json of an earlier complete run (status ok, collision or degraded) of this command")
    ap.add_argument("--budget", type=float, default=None,
                    help="start no new mission after this many wall s; then exit 3 without a table (rerun with --resume)")
    ap.add_argument("--no-merge", action="store_true",
                    help="--docs: show only this run's scenario (default: also the other scenarios' last rows)")
    add_docs_flag(ap)
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    scn0 = load_scenario(a.scenario)
    rows = []
    t0 = time.perf_counter()
    for law in a.laws:
        for seed in range(a.seeds):
            scn = with_law(scn0, law, seed)
            done = a.out / f"{law}-seed{seed}" / "summary.json"
            if a.mission == "jsbsim" and a.resume and done.is_file() and json.loads(done.read_text()).get("status") in ("ok", "collision", "degraded"):
                s = json.loads(done.read_text())       # flown by an earlier invocation (another heavy-lock hold)
            elif a.budget is not None and time.perf_counter() - t0 > a.budget:
                log.info("budget of %.0f s spent: %s seed %d not flown; rerun with --resume", a.budget, law, seed)
                return 3
            elif a.mission == "jsbsim":
                s = fly_jsbsim(scn, a.out / f"{law}-seed{seed}", a.duration)
            else:
                s = fly_inprocess(scn, a.duration)
            rows.append({"law": law, "seed": seed, **s})
            d = s["min_obstacle_distance_m"]
            log.info("%s seed %d: %s collision=%s (%.0f s)", law, seed,
                     {k: (round(v, 2) if v is not None else None) for k, v in d.items()}, s["collision"],
                     time.perf_counter() - t0)
    text = table(rows, scn0.r_s_m)
    print(text)
    if a.docs:
        notes = (f"{a.mission} mission, seeds 0-{a.seeds - 1}"
                 f"{'' if a.duration is None else f', first {a.duration:g} s'}; minimum distance of any UAV to "
                 "the obstacle centre (the referee's figure, between samples too). Laws: see "
                 "`sitl/mission/bench_avoidance.py` and [avoidance.md](../avoidance.md).")
        cmd = command_line("scripts/bench_avoidance.py", argv)
        save_rows(scn0.name, rows, cmd, scn0.r_s_m, notes)
        body = table(rows, scn0.r_s_m) + "\n\n" + notes if a.no_merge else page_sections(scn0.name)
        write_bench_page(bench_page_path("avoidance"), "Avoidance margin over seeds", cmd, body,
                         notes="Per-scenario rows: `docs/bench/avoidance/<scenario>.json` (the page is rebuilt "
                               "from them; each table says which command and load measured it).",
                         markdown=not a.no_merge)
    return 0
