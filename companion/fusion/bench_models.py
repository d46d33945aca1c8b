"""Part (d) of ``scripts/bench_fusion.py``: the two fusion models on planar, near-planar, tilted and
3-D formations (bound, RMSE, latency), and the latency of another checkout's ``fuse_reports``
(``--baseline-tree``) measured in the same run.

Latency is reported as the median thread CPU time (``time.thread_time``) and the median wall time
of one ``fuse_reports`` call with a prior (P = 5, 20 dB): on a shared, oversubscribed machine the
CPU time is the steadier figure; both are inflated by the load printed with the table.
"""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

import numpy as np

from companion.fusion import formation_crlb as fc
from companion.fusion import twls
from companion.records import ObstacleEstimate, RangeDopplerReport

#: (label, flatness of the sensor offsets): the rows of part (d).
GEOMETRIES = (("planar", 0.0), ("near-planar", 0.05), ("tilted", 0.2), ("3-D", 0.4))
S_OBS = np.array([60.0, 40.0, 240.0])
SD_OBS = np.array([-5.0, 3.0, 0.0])


def formation(flatness: float, p: int = 5, radius_m: float = 20.0):
    """Ring of radius ``radius_m`` at 100 m, altitude offsets scaled to the given flatness; 25 m/s east."""
    ang = np.arange(p) * 2 * np.pi / p
    u = np.stack([radius_m * np.cos(ang), radius_m * np.sin(ang), np.zeros(p)], 1)
    pat = np.cos(2.0 * ang + 0.3)     # a saddle: orthogonal to every plane tilt of the ring

    def flat(k):
        v = u.copy()
        v[:, 2] = k * pat
        s = np.linalg.svd(v[1:] - v[0], compute_uv=False)
        return s[2] / s[0]

    if flatness > 0:
        ks = np.linspace(0.0, 200.0, 2001)
        lo, hi = 0.0, float(ks[int(np.argmax([flat(k) for k in ks]))])   # flatness rises on [0, hi]
        for _ in range(60):
            m = 0.5 * (lo + hi)
            lo, hi = (m, hi) if flat(m) < flatness else (lo, m)
        u[:, 2] = lo * pat
    return u + np.array([0.0, 0.0, 100.0]), np.tile([25.0, 0.0, 0.0], (p, 1))


def _reports(u, ud, rv, vv, rng):
    r, rd = fc.ranges_and_rates(S_OBS, SD_OBS, u, ud)
    r = r + rng.normal(size=len(r)) * np.sqrt(rv)
    rd = rd + rng.normal(size=len(r)) * np.sqrt(vv)
    return [RangeDopplerReport(uav_id=i, time_s=0.0, range_m=float(r[i]), range_rate_mps=float(rd[i]),
                               range_var_m2=rv, range_rate_var_m2ps2=vv, snr_db=20.0, sensor_position_enu_m=u[i],
                               sensor_velocity_enu_mps=ud[i]) for i in range(len(u))]


def load_baseline(tree: Path):
    """``fuse_reports`` of another checkout's ``companion/fusion/twls.py`` (imported under a private
    name; its own imports resolve to this tree, which keeps their signatures)."""
    path = Path(tree) / "companion" / "fusion" / "twls.py"
    spec = importlib.util.spec_from_file_location("_bench_baseline_twls", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod.fuse_reports


def _times(fn, reps: int):
    fn()
    cpu, wall = [], []
    for _ in range(reps):
        c0, w0 = time.thread_time(), time.perf_counter()
        fn()
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - w0)
    return float(np.median(cpu)), float(np.median(wall))


def part_d(rng, rv: float, vv: float, n_draws: int, reps: int, baseline=None, p: int = 5):
    """Rows per geometry: flatness, eps_P of both models (CRLB at the truth), RMSE / eps_P of each
    model's ``fuse_reports`` over ``n_draws`` (prior 2 m / 1 m/s drawn from its covariance), status
    counts, latency (CPU, wall) of each model and of ``baseline``."""
    rows = []
    pc = np.diag([4.0] * 3 + [1.0] * 3)
    for label, flat in GEOMETRIES:
        u, ud = formation(flat, p)
        rvp, vvp = np.full(p, rv), np.full(p, vv)
        eps = {"difference": float(fc.eps_p(fc.crlb(S_OBS, SD_OBS, u, ud, rvp, vvp))),
               "absolute": float(fc.eps_p(fc.crlb_absolute(S_OBS, SD_OBS, u, ud, rvp, vvp)))}
        row = dict(geometry=label, flatness=flat, eps=eps, rmse={}, ok={}, cpu={}, wall={})
        for model in ("difference", "absolute"):
            se, n_ok = [], 0
            for _ in range(n_draws):
                x = np.concatenate([S_OBS, SD_OBS]) + rng.multivariate_normal(np.zeros(6), pc)
                prior = ObstacleEstimate(time_s=0.0, position_enu_m=x[:3], velocity_enu_mps=x[3:], covariance=pc)
                est, _ = twls.fuse_reports(_reports(u, ud, rv, vv, rng), prior, model=model)
                se.append(float(np.sum((est.position_enu_m - S_OBS) ** 2)))
                n_ok += est.status == "ok"
            row["rmse"][model] = float(np.sqrt(np.mean(se)))
            row["ok"][model] = n_ok
        reps_in = _reports(u, ud, rv, vv, rng)
        prior = ObstacleEstimate(time_s=0.0, position_enu_m=S_OBS + 0.5, velocity_enu_mps=SD_OBS, covariance=pc)
        for model in ("difference", "absolute"):
            row["cpu"][model], row["wall"][model] = _times(
                lambda m=model: twls.fuse_reports(reps_in, prior, model=m), reps)
        if baseline is not None:
            row["cpu"]["baseline"], row["wall"]["baseline"] = _times(lambda: baseline(reps_in, prior), reps)
        rows.append(row)
    return rows


def report_d(rows, n_draws: int, load: float) -> str:
    has_base = "baseline" in rows[0]["cpu"]
    head = ("geometry", "flatness", "eps_P diff (m)", "eps_P abs (m)", "bound ratio", "RMSE/eps diff",
            "RMSE/eps abs", "ok diff/abs", "CPU ms diff", "CPU ms abs", "wall ms diff", "wall ms abs")
    if has_base:
        head += ("CPU ms base", "diff/base", "abs/base")
    lines = ["(d) fusion models (P = 5, obstacle 180 m away at 51 deg over the formation plane, 20 dB; "
             f"{n_draws} draws per model, prior 2 m / 1 m/s; latency = median of one fuse_reports call "
             f"with a prior; load avg {load:.1f})",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        e, m, c, w = r["eps"], r["rmse"], r["cpu"], r["wall"]
        cells = [r["geometry"], f"{r['flatness']:.2f}", f"{e['difference']:.4g}", f"{e['absolute']:.4g}",
                 f"{e['difference'] / e['absolute']:.1f}x", f"{m['difference'] / e['difference']:.3f}",
                 f"{m['absolute'] / e['absolute']:.3f}", f"{r['ok']['difference']}/{r['ok']['absolute']}",
                 f"{1e3 * c['difference']:.3f}", f"{1e3 * c['absolute']:.3f}", f"{1e3 * w['difference']:.3f}",
                 f"{1e3 * w['absolute']:.3f}"]
        if has_base:
            cells += [f"{1e3 * c['baseline']:.3f}", f"{c['difference'] / c['baseline']:.2f}",
                      f"{c['absolute'] / c['baseline']:.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
