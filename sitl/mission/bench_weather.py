"""Weather / navigation-error benchmark (issue 15 item 4; ``scripts/bench_weather.py``).

Two tables, both on the in-process runner's pure pipeline (:mod:`sitl.mission.runner`, the same
stage functions as the processes):

1. following error (eq. 13, following phase, outside avoidance / VFEO) per condition x follower
   over seeds, mean with a 95 % Student-t confidence interval. Conditions: calm, 6 m/s crosswind
   (to the scenario's first leader leg), 1 m GPS noise (5 Hz fixes), and both. Turbulence needs
   JSBSim's Dryden models: the runner's point mass has none, so the turbulence rows come from the
   multi-process JSBSim mission (``--mission``, slow: the default 5-UAV mission per seed).
2. obstacle fix error versus navigation noise (0, 0.5, 1, 2 m, 1 sigma per horizontal axis and
   1.5 sigma vertically): Monte-Carlo single fixes (no prior) of the pipeline's sense + TWLS
   fusion, echoes from the TRUE UAV positions, reports carrying the ESTIMATED ones, on the
   scenario's formation at its first obstacle; RMSE with a 95 % CI against the CRLB (eq. 48) and
   the CRLB with the navigation term: each UAV's range variance plus its position-error variance
   projected on its line of sight, ``sigma_r^2 + a_i^T Sigma_nav a_i`` (first order; the
   errors are independent between UAVs at one instant).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
from dataclasses import replace
from pathlib import Path

import numpy as np

from companion.environment import EnvironmentSpec
from companion.fusion.formation_crlb import crlb, eps_p
from companion.isac.dmrs import DmrsConfig
from companion.pipeline.plan import nominal_targets
from companion.scenario import load_scenario
from companion.usage import UsageParser, add_log_level_arg, guarded, setup_logging
from sitl.docs_page import REGENERATE_PREFIX, command_line, measured_on_here
from sitl.mission.cycle import sense_and_track
from sitl.mission.metrics import summarize
from sitl.mission.runner import run_mission
from sitl.scene import obstacle_truth

log = logging.getLogger("skyweave.bench.weather")

FOLLOWERS: tuple[str, ...] = ("policy", "deadbeat")
NAV_SIGMAS_M: tuple[float, ...] = (0.0, 0.5, 1.0, 2.0)
DOCS_PAGE = Path(__file__).resolve().parents[2] / "docs" / "bench" / "weather.md"
PLOT = DOCS_PAGE.with_suffix(".png")


def t95(n: int) -> float:
    """Two-sided 95 % Student-t quantile for n - 1 degrees of freedom (table, n >= 2)."""
    table = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262,
             10: 2.228, 15: 2.131, 20: 2.086, 30: 2.042}
    df = n - 1
    if df in table:
        return table[df]
    return table[max(k for k in table if k <= df)] if df < 30 else 1.96


def mean_ci(x) -> tuple[float, float]:
    """(mean, 95 % half width) of the finite values of ``x``."""
    x = np.asarray([v for v in x if math.isfinite(v)], dtype=np.float64)
    if x.size == 0:
        return float("nan"), float("nan")
    if x.size == 1:
        return float(x[0]), float("nan")
    return float(x.mean()), float(t95(x.size) * x.std(ddof=1) / math.sqrt(x.size))


def conditions(scn) -> dict[str, EnvironmentSpec]:
    """The in-process conditions; the crosswind is perpendicular to the leader's first leg
    (blowing from its left)."""
    track_deg = math.degrees(scn.leader.track_rad)               # ENU, from east CCW
    left_deg = (90.0 - (track_deg + 90.0)) % 360.0               # compass direction of the leg's left side
    wind = dict(wind_speed_mps=6.0, wind_from_deg=left_deg)
    gps = dict(gps_noise_m=1.0, gps_hz=5.0)
    return {"calm": EnvironmentSpec(), "crosswind 6 m/s": EnvironmentSpec(**wind),
            "GPS noise 1 m": EnvironmentSpec(**gps), "crosswind + GPS": EnvironmentSpec(**wind, **gps)}


def _load_cache(path: Path | None) -> dict:
    if path is None or not path.is_file():
        return {}
    return json.loads(path.read_text())


def _save_cache(path: Path | None, key: str, value: float) -> None:
    """Merge one result into the cache file (parallel invocations share it; last writer merges)."""
    if path is None:
        return
    c = _load_cache(path)
    c[key] = value
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps(c, indent=0, sort_keys=True))
    os.replace(tmp, path)


def following_table(scn, seeds, duration_s: float | None, followers=FOLLOWERS, only=None,
                    cache: Path | None = None) -> list[dict]:
    """One row per (condition, follower): the per-seed following errors and their mean / CI.
    ``only``: condition names to fly (others only from ``cache``); ``cache``: a JSON file of results
    keyed by scenario / condition / follower / seed / duration (reused, extended)."""
    base = scn.replace(duration_s=duration_s, obstacles=()) if duration_s else scn
    rows = []
    for cname, env in conditions(scn).items():
        for fk in followers:
            errs = []
            # without navigation errors the runner's mission has no random input that reaches the
            # following error (the echo noise only moves the obstacle tracks; measured: identical
            # errors for seeds 0-4): one seed
            for s in (seeds if env.has_navigation_error else seeds[:1]):
                key = f"{scn.name}|{cname}|{fk}|{int(s)}|{duration_s or 0:g}"
                got = _load_cache(cache).get(key)
                if got is None and (only is None or cname in only):
                    sc = base.replace(seed=int(s), environment=env, follower=replace(base.follower, kind=fk))
                    got = summarize(run_mission(sc)).following_error_mean_m
                    _save_cache(cache, key, got)
                    log.info("%s / %s / seed %d: %.3f m", cname, fk, s, got)
                if got is not None:
                    errs.append(float(got))
            if errs:
                m, h = mean_ci(errs)
                rows.append(dict(condition=cname, follower=fk, mean_m=m, ci95_m=h, per_seed_m=errs))
    return rows


def nav_cov(sigma_m: float) -> np.ndarray:
    return np.diag([sigma_m ** 2, sigma_m ** 2, (1.5 * sigma_m) ** 2])


def fix_table(scn, sigmas=NAV_SIGMAS_M, trials: int = 200, seed: int = 0) -> list[dict]:
    """Monte-Carlo single-fix error versus navigation noise (module docstring)."""
    ob = min(scn.obstacles, key=lambda o: o.appear_s)
    t = max(ob.appear_s, 0.0) + scn.sensing.period_s
    t = math.ceil(t / scn.sensing.period_s) * scn.sensing.period_s
    k = int(round(t / scn.dt_s))
    path = scn.leader.path(scn.duration_s + 5.0)
    tg = nominal_targets(scn, path, t)
    pos = np.array(tg.targets_enu_m, dtype=np.float64)
    vel = np.repeat(np.asarray(tg.leader_velocity_enu_mps, dtype=np.float64)[None], len(pos), axis=0)
    truths = obstacle_truth(scn, t)
    truth = next(tr for tr in truths if tr.name == ob.name)
    config = DmrsConfig.paper_table1()
    rng = np.random.default_rng(seed)
    rows = []
    for sig in sigmas:
        sq = []
        variances: dict = {}
        for n in range(trials):
            est = pos + rng.standard_normal(pos.shape) * np.array([sig, sig, 1.5 * sig])
            sc = scn.replace(seed=int(seed * 100000 + n))
            _, tracks, _ = sense_and_track(sc, config, k, t, pos, vel, truths, (), variances, nav=(est, vel))
            tr = [x for x in tracks if x.index == truth.index]
            if tr:
                sq.append(float(np.sum((tr[0].estimate.position_enu_m - truth.position_enu_m) ** 2)))
        rv = np.array([variances[u][0] for u in scn.uav_ids])
        vv = np.array([variances[u][1] for u in scn.uav_ids])
        a = truth.position_enu_m[None] - pos
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        nav_r = np.einsum("pi,ij,pj->p", a, nav_cov(sig), a)
        c0 = float(eps_p(crlb(truth.position_enu_m, truth.velocity_enu_mps, pos, vel, rv, vv)))
        c1 = float(eps_p(crlb(truth.position_enu_m, truth.velocity_enu_mps, pos, vel, rv + nav_r, vv)))
        m, h = mean_ci(sq)
        rows.append(dict(nav_sigma_m=sig, fixes=len(sq), trials=trials, rmse_m=math.sqrt(m),
                         rmse_lo_m=math.sqrt(max(m - h, 0.0)), rmse_hi_m=math.sqrt(m + h),
                         crlb_m=c0, crlb_nav_m=c1, nav_range_sigma_m=float(np.sqrt(nav_r.mean())),
                         range_sigma_m=float(np.sqrt(rv.mean()))))
    return rows


def format_tables(scn_name: str, follow: list[dict], fixes: list[dict], seeds, duration_s, load: str) -> str:
    L = [f"Scenario `{scn_name}`, seeds {list(seeds)}, in-process runner (point mass in the envelope, "
         f"air-mass wind), {'missions cut to ' + format(duration_s, 'g') + ' s without obstacles' if duration_s else 'full missions'}; "
         f"load: {load}.", "",
         "| condition | follower | following error mean (m) | 95 % CI (m) | per seed (m) |",
         "|---|---|---|---|---|"]
    for r in follow:
        ci = f"±{r['ci95_m']:.3f}" if math.isfinite(r["ci95_m"]) else ("deterministic" if len(r["per_seed_m"]) == 1 else "n/a")
        L.append(f"| {r['condition']} | {r['follower']} | {r['mean_m']:.3f} | {ci} | "
                 + ", ".join(f"{v:.3f}" for v in r["per_seed_m"]) + " |")
    L += ["", "Obstacle fix error versus navigation noise (single TWLS fixes, no prior, "
          f"{fixes[0]['trials'] if fixes else 0} trials per row):", "",
          "| nav sigma (m, horiz.) | fixes | RMSE (m) | 95 % CI (m) | sqrt tr CRLB (m) | with nav term (m) | "
          "nav range sigma (m) | radar range sigma (m) |", "|---|---|---|---|---|---|---|---|"]
    for r in fixes:
        L.append(f"| {r['nav_sigma_m']:g} | {r['fixes']} | {r['rmse_m']:.3f} | {r['rmse_lo_m']:.3f}-{r['rmse_hi_m']:.3f} | "
                 f"{r['crlb_m']:.3f} | {r['crlb_nav_m']:.3f} | {r['nav_range_sigma_m']:.3f} | {r['range_sigma_m']:.3f} |")
    return "\n".join(L) + "\n"


def plot(follow: list[dict], fixes: list[dict], path: Path) -> None:
    import matplotlib  # noqa: PLC0415
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    conds = list(dict.fromkeys(r["condition"] for r in follow))
    fol = list(dict.fromkeys(r["follower"] for r in follow))
    w = 0.8 / max(len(fol), 1)
    for j, f in enumerate(fol):
        rs = [next(r for r in follow if r["condition"] == c and r["follower"] == f) for c in conds]
        ax[0].bar(np.arange(len(conds)) + j * w, [r["mean_m"] for r in rs], w,
                  yerr=[0 if not math.isfinite(r["ci95_m"]) else r["ci95_m"] for r in rs], label=f, capsize=3)
    ax[0].set_xticks(np.arange(len(conds)) + w * (len(fol) - 1) / 2, conds, rotation=15)
    ax[0].set_ylabel("following error (m)")
    ax[0].legend()
    s = [r["nav_sigma_m"] for r in fixes]
    ax[1].errorbar(s, [r["rmse_m"] for r in fixes],
                   yerr=[[r["rmse_m"] - r["rmse_lo_m"] for r in fixes], [r["rmse_hi_m"] - r["rmse_m"] for r in fixes]],
                   fmt="o-", label="fix RMSE (MC)", capsize=3)
    ax[1].plot(s, [r["crlb_m"] for r in fixes], "k--", label="sqrt tr CRLB (radar only)")
    ax[1].plot(s, [r["crlb_nav_m"] for r in fixes], "r:", label="CRLB + navigation term")
    ax[1].set_xlabel("navigation noise, 1 sigma horizontal (m)")
    ax[1].set_ylabel("obstacle position error (m)")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    ap = UsageParser(prog="scripts/bench_weather.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="fixedwing", help="scenario NAME or TOML PATH (default %(default)s)")
    ap.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 (default %(default)s)")
    ap.add_argument("--duration", type=float, default=80.0,
                    help="cut each following-error mission to this many s, obstacles removed (0: full; default %(default)s)")
    ap.add_argument("--trials", type=int, default=200, help="Monte-Carlo fixes per navigation noise (default %(default)s)")
    ap.add_argument("--followers", default=",".join(FOLLOWERS), help="comma-separated (default %(default)s)")
    ap.add_argument("--conditions", default="", help="comma-separated condition names to fly (default: all; "
                    "the others are taken from --cache)")
    ap.add_argument("--cache", type=Path, default=None, help="JSON cache of per-seed results (shared by parallel runs)")
    ap.add_argument("--no-fixes", action="store_true", help="skip the fix-error table")
    ap.add_argument("--docs", action="store_true", help=f"write {DOCS_PAGE.relative_to(DOCS_PAGE.parents[2])} and the plot")
    ap.add_argument("--json", type=Path, default=None, help="also write the rows as JSON")
    add_log_level_arg(ap)
    return ap


def main(argv=None) -> int:
    return guarded(lambda: _main(argv))


def _main(argv) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level)
    scn = load_scenario(args.scenario)
    seeds = list(range(args.seeds))
    load = "load average %.1f / %.1f / %.1f" % os.getloadavg()
    only = set(c.strip() for c in args.conditions.split(",") if c.strip()) or None
    follow = following_table(scn, seeds, args.duration or None, tuple(args.followers.split(",")), only, args.cache)
    fkey = f"fixes|{scn.name}|{args.trials}"
    fixes = [] if args.no_fixes else _load_cache(args.cache).get(fkey) or fix_table(scn, trials=args.trials)
    if fixes:
        _save_cache(args.cache, fkey, fixes)
    text = format_tables(scn.name, follow, fixes, seeds, args.duration, load)
    print(text)
    if args.json is not None:
        args.json.write_text(json.dumps(dict(following=follow, fixes=fixes), indent=1))
    if args.docs:
        DOCS_PAGE.write_text("# Weather and navigation errors\n\n"
                             "<!-- Generated by scripts/bench_weather.py --docs: do not edit by hand. -->\n\n"
                             f"{REGENERATE_PREFIX}`{command_line('.venv/bin/python scripts/bench_weather.py', argv)}`\n\n"
                             f"Measured: {measured_on_here()}\n\n"
                             + (__doc__.split("\n\n", 1)[1]) + "\n" + text + f"\n![following and fix error]({PLOT.name})\n")
        plot(follow, fixes, PLOT)
    return 0


__all__ = ["conditions", "fix_table", "following_table", "main", "mean_ci"]
