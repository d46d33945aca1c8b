"""Weather / navigation-error benchmark (issue 15 item 4; ``scripts/bench_weather.py``).

Two tables:

1. following error (eq. 13, following phase, outside avoidance / VFEO) per condition x follower
   over seeds, mean with a 95 % Student-t confidence interval. ``--mission inprocess`` (default): the
   in-process runner's pure pipeline (:mod:`sitl.mission.runner`, the same stage functions as the
   processes; point mass, air-mass wind, no turbulence): calm, 6 m/s crosswind (to the scenario's
   first leader leg), 1 m GPS noise (5 Hz fixes), and both. ``--mission jsbsim``: JSBSim lockstep
   missions, where turbulence exists (JSBSim's Milspec model), adding the turbulence and the
   all-together rows (:mod:`sitl.mission.bench_weather_jsbsim`).
2. obstacle fix error versus navigation noise (0, 0.5, 1, 2 m, 1 sigma per horizontal axis and
   1.5 sigma vertically): Monte-Carlo single fixes (no prior) of the pipeline's sense + TWLS
   fusion, echoes from the TRUE UAV positions, reports carrying the ESTIMATED ones, on the
   scenario's formation at its first obstacle; RMSE with a 95 % CI against the CRLB (eq. 48) and
   the CRLB with the navigation term: each UAV's range variance plus its position-error variance
   projected on its line of sight, ``sigma_r^2 + a_i^T Sigma_nav a_i`` (first order; the
   errors are independent between UAVs at one instant). One table per ``--fusion-models`` entry;
   the navigation share of the error budget: ``1 - CRLB^2 / (CRLB with nav)^2`` (bound) and
   ``1 - RMSE(0)^2 / RMSE^2`` (measured).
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
from sitl.mission.bench_weather_jsbsim import jsbsim_conditions, jsbsim_following_table
from sitl.mission.runner import run_mission
from sitl.scene import obstacle_truth

log = logging.getLogger("skyweave.bench.weather")

FOLLOWERS: tuple[str, ...] = ("policy", "deadbeat", "pd")     # pd: issue 15 (companion/guidance/pd_follower.py)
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


def crosswind(scn) -> dict:
    """6 m/s perpendicular to the leader's first leg, blowing from its left (EnvironmentSpec fields)."""
    track_deg = math.degrees(scn.leader.track_rad)               # ENU, from east CCW
    left_deg = (90.0 - (track_deg + 90.0)) % 360.0               # compass direction of the leg's left side
    return dict(wind_speed_mps=6.0, wind_from_deg=left_deg)


def conditions(scn) -> dict[str, EnvironmentSpec]:
    """The in-process conditions; the crosswind is perpendicular to the leader's first leg
    (blowing from its left)."""
    wind = crosswind(scn)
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
                rows.append(dict(condition=cname, follower=fk, mean_m=m, ci95_m=h, per_seed_m=errs,
                                 deterministic=not env.has_navigation_error))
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


def following_lines(title: str, follow: list[dict]) -> list[str]:
    """A following-error table (markdown lines) under ``title``."""
    L = [title, "", "| condition | follower | following error mean (m) | 95 % CI (m) | per seed (m) |",
         "|---|---|---|---|---|"]
    for r in follow:
        ci = f"±{r['ci95_m']:.3f}" if math.isfinite(r["ci95_m"]) else ("deterministic" if r.get("deterministic") else "n/a")
        L.append(f"| {r['condition']} | {r['follower']} | {r['mean_m']:.3f} | {ci} | "
                 + ", ".join(f"{v:.3f}" for v in r["per_seed_m"]) + " |")
    return L + [""]


def paired_lines(follow: list[dict], a: str = "policy", b: str = "deadbeat") -> list[str]:
    """Per condition, the paired difference ``a - b`` of the following errors over the same seeds
    (mean, 95 % Student-t half width; a condition flown with one seed per follower: that difference)."""
    L = [f"Paired difference `{a}` - `{b}` (same seeds; > 0: `{b}` follows closer):", "",
         "| condition | seeds | mean difference (m) | 95 % CI (m) | per seed (m) |", "|---|---|---|---|---|"]
    conds = list(dict.fromkeys(r["condition"] for r in follow))
    for c in conds:
        ra = next((r for r in follow if r["condition"] == c and r["follower"] == a), None)
        rb = next((r for r in follow if r["condition"] == c and r["follower"] == b), None)
        if ra is None or rb is None:
            continue
        n = min(len(ra["per_seed_m"]), len(rb["per_seed_m"]))
        d = [x - y for x, y in zip(ra["per_seed_m"][:n], rb["per_seed_m"][:n])]
        m, h = mean_ci(d)
        ci = f"±{h:.3f}" if math.isfinite(h) else ("deterministic" if ra.get("deterministic") else "n/a (1 seed)")
        L.append(f"| {c} | {n} | {m:+.3f} | {ci} | " + ", ".join(f"{x:+.3f}" for x in d) + " |")
    return L + [""]


def fix_lines(model: str, fixes: list[dict]) -> list[str]:
    """The fix-error table of one fusion model; the navigation share of the error budget is
    ``1 - CRLB^2 / (CRLB + nav)^2`` (bound) and ``1 - RMSE(0)^2 / RMSE^2`` (measured)."""
    L = [f"Obstacle fix error versus navigation noise, `sensing.fusion_model = \"{model}\"` (single TWLS "
         f"fixes, no prior, {fixes[0]['trials'] if fixes else 0} trials per row):", "",
         "| nav sigma (m, horiz.) | fixes | RMSE (m) | 95 % CI (m) | sqrt tr CRLB (m) | with nav term (m) | "
         "nav share of bound | nav share measured | nav range sigma (m) | radar range sigma (m) |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    r0 = fixes[0]["rmse_m"] if fixes and fixes[0]["nav_sigma_m"] == 0 else float("nan")
    for r in fixes:
        nb = 1.0 - (r["crlb_m"] / r["crlb_nav_m"]) ** 2 if r["crlb_nav_m"] > 0 else float("nan")
        nm = 1.0 - (r0 / r["rmse_m"]) ** 2 if r["rmse_m"] > 0 and math.isfinite(r0) else float("nan")
        L.append(f"| {r['nav_sigma_m']:g} | {r['fixes']} | {r['rmse_m']:.3f} | {r['rmse_lo_m']:.3f}-{r['rmse_hi_m']:.3f} | "
                 f"{r['crlb_m']:.3f} | {r['crlb_nav_m']:.3f} | {100 * nb:.2f} % | {100 * nm:.2f} % | "
                 f"{r['nav_range_sigma_m']:.3f} | {r['range_sigma_m']:.3f} |")
    return L + [""]


def plot(follow: list[dict], fixes: dict[str, list[dict]], path: Path) -> None:
    import matplotlib  # noqa: PLC0415
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415
    fig, ax = plt.subplots(1, 2, figsize=(12, 4))
    conds = list(dict.fromkeys(r["condition"] for r in follow))
    fol = list(dict.fromkeys(r["follower"] for r in follow))
    w = 0.8 / max(len(fol), 1)
    for j, f in enumerate(fol):
        rs = [next((r for r in follow if r["condition"] == c and r["follower"] == f), None) for c in conds]
        ax[0].bar(np.arange(len(conds)) + j * w, [r["mean_m"] if r else 0 for r in rs], w,
                  yerr=[0 if not r or not math.isfinite(r["ci95_m"]) else r["ci95_m"] for r in rs], label=f, capsize=3)
    ax[0].set_xticks(np.arange(len(conds)) + w * (len(fol) - 1) / 2, conds, rotation=15, fontsize=8)
    ax[0].set_ylabel("following error (m)")
    ax[0].legend()
    for model, fx in fixes.items():
        s = [r["nav_sigma_m"] for r in fx]
        ax[1].errorbar(s, [r["rmse_m"] for r in fx],
                       yerr=[[r["rmse_m"] - r["rmse_lo_m"] for r in fx], [r["rmse_hi_m"] - r["rmse_m"] for r in fx]],
                       fmt="o-", label=f"fix RMSE, {model}", capsize=3)
        ax[1].plot(s, [r["crlb_nav_m"] for r in fx], ":", label=f"CRLB + navigation term ({model})")
    if fixes:
        fx = next(iter(fixes.values()))
        ax[1].plot([r["nav_sigma_m"] for r in fx], [r["crlb_m"] for r in fx], "k--", label="sqrt tr CRLB (radar only)")
    ax[1].set_xlabel("navigation noise, 1 sigma horizontal (m)")
    ax[1].set_ylabel("obstacle position error (m)")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    ap = UsageParser(prog="scripts/bench_weather.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="fixedwing", help="scenario NAME or TOML PATH (default %(default)s)")
    ap.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 (default %(default)s)")
    ap.add_argument("--mission", choices=("inprocess", "jsbsim"), default="inprocess",
                    help="following table: the in-process runner (no turbulence) or JSBSim lockstep missions "
                         "(sitl/mission/bench_weather_jsbsim.py; default %(default)s)")
    ap.add_argument("--duration", type=float, default=80.0,
                    help="cut each following-error mission to this many s, obstacles removed (0: full; default %(default)s)")
    ap.add_argument("--uavs", type=int, default=3, help="--mission jsbsim: fly the first N UAVs (default %(default)s)")
    ap.add_argument("--budget", type=float, default=None,
                    help="--mission jsbsim: start no new mission after this many wall s (the rest from a later run's cache)")
    ap.add_argument("--trials", type=int, default=200, help="Monte-Carlo fixes per navigation noise (default %(default)s)")
    ap.add_argument("--fusion-models", default="absolute,difference",
                    help="fix table: comma-separated sensing.fusion_model values (default %(default)s)")
    ap.add_argument("--followers", default=",".join(FOLLOWERS), help="comma-separated (default %(default)s)")
    ap.add_argument("--conditions", default="", help="comma-separated condition names to fly (default: all; "
                    "the others are taken from --cache)")
    ap.add_argument("--cache", type=Path, default=None, help="JSON cache of per-seed results (shared by parallel runs)")
    ap.add_argument("--out", type=Path, default=Path("out/bench_weather"), help="--mission jsbsim run folders")
    ap.add_argument("--note", default="", help="a paragraph printed under the following table (e.g. the loads of "
                    "the holds that flew the cached runs)")
    ap.add_argument("--note-file", type=Path, default=None, help="the same paragraph read from a file (what a "
                    "--docs page names in its regenerate line: a long --note does not fit one)")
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
    followers = tuple(args.followers.split(","))
    if args.mission == "jsbsim":
        follow = jsbsim_following_table(
            scn, jsbsim_conditions(crosswind(scn)), seeds, followers, args.duration or scn.duration_s, args.uavs,
            args.out, lambda: _load_cache(args.cache), lambda k, v: _save_cache(args.cache, k, v), mean_ci,
            only, args.budget)
        title = (f"Following error, scenario `{scn.name}`, JSBSim lockstep missions (multi-process, the launcher): "
                 f"first {args.uavs} UAVs, {args.duration or scn.duration_s:g} s, obstacles removed, seeds {seeds} "
                 "(deterministic conditions: seed 0 only); load at the start: " + load + ".")
    else:
        follow = following_table(scn, seeds, args.duration or None, followers, only, args.cache)
        title = (f"Following error, scenario `{scn.name}`, seeds {seeds}, in-process runner (point mass in the "
                 "envelope, air-mass wind, no turbulence), "
                 f"{'missions cut to ' + format(args.duration, 'g') + ' s without obstacles' if args.duration else 'full missions'}"
                 f"; load: {load}.")
    fixes: dict[str, list[dict]] = {}
    if not args.no_fixes:
        for model in (m.strip() for m in args.fusion_models.split(",") if m.strip()):
            sc = scn.replace(sensing=replace(scn.sensing, fusion_model=model))
            fkey = f"fixes|{scn.name}|{model}|{args.trials}"
            fixes[model] = _load_cache(args.cache).get(fkey) or fix_table(sc, trials=args.trials)
            _save_cache(args.cache, fkey, fixes[model])
    lines = following_lines(title, follow)
    if {"policy", "deadbeat"} <= set(followers):
        lines += paired_lines(follow)
    if {"pd", "deadbeat"} <= set(followers):          # session 8: the PD follower flown in JSBSim
        lines += paired_lines(follow, "pd", "deadbeat")
    note = args.note_file.read_text().strip() if args.note_file is not None else args.note
    if note:
        lines += [note, ""]
    for model, fx in fixes.items():
        lines += fix_lines(model, fx)
    text = "\n".join(lines)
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


__all__ = ["conditions", "crosswind", "fix_table", "following_table", "main", "mean_ci"]
